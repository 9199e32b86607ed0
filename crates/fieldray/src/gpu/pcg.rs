//! PCG (Algorithm 8.1) on the GPU in float32 with the none, Jacobi,
//! incomplete-Poisson or multigrid preconditioner: the CPU solver's
//! iteration, passes and convergence decision ([`crate::poisson::pcg`]),
//! with the vectors and the scalars on the device (`pcg.wgsl`). The host
//! records `batch` iterations per submission and reads back only the
//! scalars and the residuals; the device stops updating once the
//! recursive residual meets the tolerance, so the iterate is that
//! iteration's. The true residual is then checked in f64, as on the CPU.

use super::mg::{coefficients, groups, packed_codes, GpuMultigrid};
use super::volume::{as_bytes, floats, put4};
use super::Gpu;
use crate::cancel::Cancel;
use crate::poisson::kernels::Fused;
use crate::poisson::pcg::{confirm, record, start};
use crate::poisson::{Domain, Reason, SolveInfo, SolveOptions};
use crate::{Error, Result};
use std::sync::Arc;

const SHADER: &str = include_str!("pcg.wgsl");

/// The passes (entry points of `pcg.wgsl`).
const PASSES: [&str; 8] = [
    "direction",
    "matvec",
    "update",
    "precondition",
    "dot_rh",
    "finish_rho",
    "finish_sigma",
    "finish_update",
];
const DIRECTION: usize = 0;
const MATVEC: usize = 1;
const UPDATE: usize = 2;
const PRECONDITION: usize = 3;
const DOT_RH: usize = 4;
const FINISH_RHO: usize = 5;
const FINISH_SIGMA: usize = 6;
const FINISH_UPDATE: usize = 7;
/// The bindings each pass uses (its derived layout).
const USES: [&[u32]; 8] = [
    &[0, 5, 6, 9],
    &[0, 1, 2, 6, 7, 8, 9],
    &[0, 3, 4, 6, 7, 8, 9],
    &[0, 1, 2, 4, 5, 8, 9],
    &[0, 4, 5, 8, 9],
    &[0, 8, 9],
    &[0, 8, 9],
    &[0, 8, 9, 10],
];

/// The device's solver states (`pcg.wgsl`).
const RUNNING: u32 = 0;
const SMALL_RESIDUAL: u32 = 1;
const BREAKDOWN: u32 = 2;
/// The residual history's ring (at least the largest batch).
const HISTORY: usize = 64;
/// Iterations per submission when nobody watches each one.
pub const BATCH: usize = 8;

/// A preconditioner the GPU solver applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GpuPrecond {
    /// None, Jacobi or incomplete Poisson: one stencil pass.
    Stencil(Fused),
    /// The multigrid V-cycle with this many smoothing sweeps.
    Multigrid { sweeps: usize },
}

struct Device {
    gpu: Arc<Gpu>,
    x: wgpu::Buffer,
    r: wgpu::Buffer,
    scalars: wgpu::Buffer,
    history: wgpu::Buffer,
    staging: wgpu::Buffer,
    /// Per pass.
    binds: Vec<wgpu::BindGroup>,
    pipelines: Vec<wgpu::ComputePipeline>,
    /// Workgroups along x and y of each cell pass.
    groups: (u32, u32),
    /// Replaces the stencil pass where the preconditioner is multigrid.
    mg: Option<GpuMultigrid>,
}

impl Device {
    fn new(
        dom: &Domain,
        pc: GpuPrecond,
        x: &[f32],
        r: &[f32],
        tol: f64,
        max_iterations: usize,
    ) -> Result<Self> {
        let gpu = Gpu::shared()?;
        let n = dom.len();
        let (gx, gy) = groups(&gpu, n);
        let total = (gx * gy) as usize;
        let bytes = (n * 4) as u64;
        let largest = gpu.largest_buffer();
        if bytes > largest {
            return Err(Error::Device(format!(
                "domain: {n} cells ({bytes} bytes per vector) exceed the GPU's largest \
                 buffer ({largest} bytes, {}); use device=\"cpu\"",
                gpu.info.name
            )));
        }
        let kind = match pc {
            GpuPrecond::Stencil(Fused::Identity) => 0u32,
            GpuPrecond::Stencil(Fused::Jacobi) => 1,
            GpuPrecond::Stencil(Fused::IncompletePoisson) => 2,
            GpuPrecond::Multigrid { .. } => 3,
        };
        let [nx, ny, nz] = dom.dims;
        let tb = dom.tables::<f32>();
        let mut params: Vec<u8> = Vec::with_capacity(80);
        let u = |v: usize| v as u32;
        put4(&mut params, [u(nx), u(ny), u(nz), u(n)]);
        put4(&mut params, [gx, kind, u(total), 0]);
        put4(&mut params, [tb.a[0], tb.a[1], tb.a[2], 0.0]);
        put4(&mut params, [tol as f32, 0.0, 0.0, 0.0]);
        put4(
            &mut params,
            [max_iterations.min(u32::MAX as usize) as u32, 0, 0, 0],
        );
        let pipelines = gpu.entry_points("pcg", SHADER, &PASSES)?;
        let (xb, rb, hb, scalars, history, staging, binds) = gpu.checked("pcg", || {
            use wgpu::BufferUsages as U;
            let storage = |label, data: &[u8], extra: U| gpu.storage(label, data, extra);
            let zeros = vec![0u8; n * 4];
            let uniform = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("pcg params"),
                size: params.len() as u64,
                usage: U::UNIFORM | U::COPY_DST,
                mapped_at_creation: false,
            });
            gpu.queue.write_buffer(&uniform, 0, &params);
            let codes = storage("codes", as_bytes(&packed_codes(dom)), U::empty());
            let coeff = storage("coefficients", as_bytes(&coefficients(dom)), U::empty());
            let xb = storage("x", as_bytes(x), U::COPY_SRC);
            let rb = storage("r", as_bytes(r), U::empty());
            let hb = storage("h", &zeros, U::empty());
            let db = storage("d", &zeros, U::empty());
            let tbuf = storage("t", &zeros, U::empty());
            let partial = storage("partial sums", &vec![0u8; 3 * total * 4], U::empty());
            let scalars = storage("scalars", &[0u8; 32], U::COPY_SRC);
            let history = storage("residuals", &[0u8; HISTORY * 4], U::COPY_SRC);
            let staging = gpu.staging((32 + HISTORY * 4) as u64);
            let all: [&wgpu::Buffer; 11] = [
                &uniform, &codes, &coeff, &xb, &rb, &hb, &db, &tbuf, &partial, &scalars, &history,
            ];
            let binds = pipelines
                .iter()
                .zip(USES)
                .map(|(p, used)| {
                    let entries: Vec<wgpu::BindGroupEntry> = used
                        .iter()
                        .map(|&binding| wgpu::BindGroupEntry {
                            binding,
                            resource: all[binding as usize].as_entire_binding(),
                        })
                        .collect();
                    gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some("pcg"),
                        layout: &p.get_bind_group_layout(0),
                        entries: &entries,
                    })
                })
                .collect::<Vec<_>>();
            (xb, rb, hb, scalars, history, staging, binds)
        })?;
        let mg = match pc {
            GpuPrecond::Multigrid { sweeps } => {
                Some(GpuMultigrid::new(&gpu, dom, sweeps, &rb, &hb)?)
            }
            GpuPrecond::Stencil(_) => None,
        };
        Ok(Self {
            gpu,
            x: xb,
            r: rb,
            scalars,
            history,
            staging,
            binds,
            pipelines,
            groups: (gx, gy),
            mg,
        })
    }

    fn pass(&self, pass: &mut wgpu::ComputePass<'_>, p: usize) {
        let p = match (&self.mg, p) {
            // A V-cycle takes the stencil's place, then r·h apart.
            (Some(mg), PRECONDITION) => {
                mg.record(pass, 0);
                DOT_RH
            }
            _ => p,
        };
        pass.set_pipeline(&self.pipelines[p]);
        pass.set_bind_group(0, &self.binds[p], &[]);
        let finish = matches!(p, FINISH_RHO | FINISH_SIGMA | FINISH_UPDATE);
        let (gx, gy) = if finish { (1, 1) } else { self.groups };
        pass.dispatch_workgroups(gx, gy, 1);
    }

    /// Start (or restart) from the residual `r` after `iterations`:
    /// h = M⁻¹ r, ρ = r·h, on the device.
    fn start(&self, r: Option<&[f32]>, iterations: usize) -> Result<()> {
        let gpu = &self.gpu;
        let mut s = [0u8; 32];
        s[16..20].copy_from_slice(&(iterations as u32).to_le_bytes());
        gpu.checked("pcg start", || {
            if let Some(r) = r {
                gpu.queue.write_buffer(&self.r, 0, as_bytes(r));
            }
            gpu.queue.write_buffer(&self.scalars, 0, &s);
            let mut enc = gpu
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                self.pass(&mut pass, PRECONDITION);
                self.pass(&mut pass, FINISH_RHO);
            }
            gpu.queue.submit([enc.finish()]);
        })
    }

    /// Record `batch` iterations and wait for them: the device's state,
    /// its iteration count and the last `HISTORY` squared residuals.
    fn iterate(&self, batch: usize) -> Result<(u32, usize, Vec<f32>)> {
        let gpu = &self.gpu;
        gpu.checked("pcg iteration", || {
            let mut enc = gpu
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                for _ in 0..batch {
                    for p in [
                        DIRECTION,
                        MATVEC,
                        FINISH_SIGMA,
                        UPDATE,
                        PRECONDITION,
                        FINISH_UPDATE,
                    ] {
                        self.pass(&mut pass, p);
                    }
                }
            }
            enc.copy_buffer_to_buffer(&self.scalars, 0, &self.staging, 0, 32);
            enc.copy_buffer_to_buffer(&self.history, 0, &self.staging, 32, (HISTORY * 4) as u64);
            gpu.queue.submit([enc.finish()]);
        })?;
        let raw = floats(&gpu.map_read(&self.staging, (32 + HISTORY * 4) as u64)?);
        let (iteration, state) = (raw[4].to_bits() as usize, raw[5].to_bits());
        Ok((state, iteration, raw[8..].to_vec()))
    }

    fn read_x(&self, n: usize) -> Result<Vec<f32>> {
        Ok(floats(&self.gpu.read_back(&self.x, 0, (n * 4) as u64)?))
    }
}

/// Solve `A x = b` (see [`crate::poisson::solve`]) in float32 on the GPU
/// with the preconditioner `pc`, `batch` iterations per submission (1
/// where `progress` may stop the solve: it then stops at exactly that
/// iteration; else [`BATCH`]). Domains with floating regions (no Dirichlet
/// contact) need the CPU's zero-mean projection.
#[allow(clippy::too_many_arguments)]
pub fn solve(
    dom: &Domain,
    b: &[f64],
    x0: Option<&[f64]>,
    pc: GpuPrecond,
    opts: &SolveOptions,
    batch: usize,
    progress: &mut dyn FnMut(usize, f64) -> bool,
    cancel: &Cancel,
) -> Result<(Vec<f32>, SolveInfo)> {
    let st = start::<f32>(dom, b, x0, opts)?;
    if st.done {
        return Ok((st.x, st.info));
    }
    if dom.n_floating() > 0 {
        return Err(Error::Device(
            "domain: regions without Dirichlet contact (floating) need the zero-mean \
             projection, which the GPU solver does not do; use device=\"cpu\""
                .into(),
        ));
    }
    let batch = batch.clamp(1, HISTORY);
    let (b, mut info, mut true_norm) = (st.b, st.info, st.true_norm);
    let n = dom.len();
    // Solved for s b with s a power of two that brings the residual near
    // 1: every operation is linear, so the iterates are the unscaled ones
    // times s exactly, but ‖r‖² stays in float32's range for data far from
    // 1 (|r| ~ 1e20 overflowed it, 1e-20 underflowed to a breakdown).
    let s = scale_for(&st.r64);
    let r0: Vec<f32> = st.r64.iter().map(|&v| (v * s) as f32).collect();
    let x0: Vec<f32> = st.x.iter().map(|&v| (v as f64 * s) as f32).collect();
    let g = Device::new(dom, pc, &x0, &r0, info.tolerance * s, opts.max_iterations)?;
    let read_x = || -> Result<Vec<f32>> {
        Ok(g.read_x(n)?
            .into_iter()
            .map(|v| (v as f64 / s) as f32)
            .collect())
    };
    let mut restart: Option<Vec<f32>> = None;
    'restart: loop {
        g.start(restart.as_deref(), info.iterations)?;
        loop {
            cancel.check()?;
            if info.iterations >= opts.max_iterations {
                info.reason = Reason::MaxIterations;
                break 'restart;
            }
            let (state, done, history) = g.iterate(batch)?;
            while info.iterations < done {
                let rr = history[(info.iterations + 1) % HISTORY] as f64 / (s * s);
                if !record(&mut info, rr.sqrt(), progress) {
                    break 'restart;
                }
            }
            match state {
                RUNNING => {}
                BREAKDOWN => {
                    info.reason = Reason::Breakdown;
                    break 'restart;
                }
                SMALL_RESIDUAL => {
                    let x = read_x()?;
                    match confirm(dom, &b, &x, &mut true_norm, &mut info, opts) {
                        Ok(()) | Err(None) => break 'restart,
                        Err(Some(r64)) => {
                            restart = Some(r64.iter().map(|&v| (v * s) as f32).collect());
                            continue 'restart;
                        }
                    }
                }
                // The iteration limit: the loop's check says so.
                _ => {}
            }
        }
    }
    let x = read_x()?;
    if info.reason != Reason::Converged {
        true_norm = crate::poisson::kernels::true_residual(dom, &b, &x).1;
    }
    info.true_residual = true_norm;
    Ok((x, info))
}

/// The power of two nearest to `1 / max |r|` (1 for a zero or non-finite
/// residual).
fn scale_for(r: &[f64]) -> f64 {
    let peak = r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if peak > 0.0 && peak.is_finite() {
        2f64.powi(-(peak.log2().round() as i32).clamp(-120, 120))
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poisson::{
        self, Identity, IncompletePoisson, Jacobi, Multigrid, Outside, Preconditioner, AIR, FLUID,
        SOLID,
    };

    /// A box of fluid with a solid obstacle, air on one face, unequal
    /// spacing; a 2D one too.
    fn domains() -> Vec<Domain> {
        let mut out = Vec::new();
        for (dims, planar) in [([23usize, 17, 12], false), ([40, 31, 1], true)] {
            let [nx, ny, nz] = dims;
            let mut t = vec![FLUID; nx * ny * nz];
            for z in 0..nz {
                for y in 0..ny {
                    for x in 0..nx {
                        let c = (z * ny + y) * nx + x;
                        if (6..11).contains(&x) && (4..9).contains(&y) {
                            t[c] = SOLID;
                        }
                        if y == ny - 1 {
                            t[c] = AIR;
                        }
                    }
                }
            }
            out.push(Domain::new(&t, dims, planar, [1.0, 0.8, 1.3], Outside::Solid).unwrap());
        }
        out
    }

    #[test]
    #[ignore = "needs a GPU adapter (CI installs lavapipe and runs it with --ignored)"]
    fn gpu_pcg_follows_the_cpu_float32_iterates() {
        for dom in domains() {
            let n = dom.len();
            let b: Vec<f64> = (0..n)
                .map(|c| ((c * 7919) % 101) as f64 / 50.0 - 1.0)
                .collect();
            let b = dom.rhs(&b);
            let opts = SolveOptions {
                rtol: 1e-5,
                ..Default::default()
            };
            let mg = Multigrid::<f32>::new(&dom, 2).unwrap();
            let pcs: [(GpuPrecond, &dyn Preconditioner<f32>); 4] = [
                (GpuPrecond::Stencil(Fused::Identity), &Identity),
                (GpuPrecond::Stencil(Fused::Jacobi), &Jacobi),
                (
                    GpuPrecond::Stencil(Fused::IncompletePoisson),
                    &IncompletePoisson,
                ),
                (GpuPrecond::Multigrid { sweeps: 2 }, &mg),
            ];
            for (kind, pc) in pcs {
                let cancel = Cancel::new();
                let (xc, ic) =
                    poisson::solve::<f32>(&dom, &b, None, pc, &opts, &mut |_, _| true, &cancel)
                        .unwrap();
                let (xg, ig) = solve(
                    &dom,
                    &b,
                    None,
                    kind,
                    &opts,
                    BATCH,
                    &mut |_, _| true,
                    &cancel,
                )
                .unwrap();
                // One iteration per submission: the same work, bit for bit,
                // and a callback that stops at iteration 3 stops there.
                let (x1, i1) =
                    solve(&dom, &b, None, kind, &opts, 1, &mut |_, _| true, &cancel).unwrap();
                assert_eq!(
                    (i1.iterations, &i1.residuals),
                    (ig.iterations, &ig.residuals)
                );
                assert!(x1 == xg, "{kind:?}: batches changed the iterate");
                let (x3, i3) =
                    solve(&dom, &b, None, kind, &opts, 1, &mut |k, _| k < 3, &cancel).unwrap();
                assert_eq!((i3.iterations, i3.reason), (3, Reason::Stopped));
                assert_eq!(i3.residuals[..], ig.residuals[..4]);
                assert!(x3 != xg);
                assert_eq!(ic.reason, Reason::Converged);
                assert_eq!(ig.reason, ic.reason, "{kind:?}");
                assert!(
                    ig.iterations.abs_diff(ic.iterations) <= 1,
                    "{kind:?}: {} vs {} iterations",
                    ig.iterations,
                    ic.iterations
                );
                assert!(ig.true_residual <= ig.tolerance);
                // Data far from 1 (‖r‖² would overflow or underflow
                // float32): the same iterations, the solution scaled exactly.
                for k in [70, -70] {
                    let f = 2f64.powi(k);
                    let bs: Vec<f64> = b.iter().map(|v| v * f).collect();
                    let (xs, is) = solve(
                        &dom,
                        &bs,
                        None,
                        kind,
                        &opts,
                        BATCH,
                        &mut |_, _| true,
                        &cancel,
                    )
                    .unwrap();
                    assert_eq!((is.iterations, is.reason), (ig.iterations, ig.reason));
                    assert!(
                        xs.iter().zip(&xg).all(|(a, c)| *a as f64 == *c as f64 * f),
                        "{kind:?}: b x 2^{k} changed the iterate"
                    );
                }
                // The iterates agree to float32 rounding (summation order
                // differs) while rounding has not yet been amplified.
                for k in 0..ic.iterations.min(ig.iterations).min(12) {
                    let (a, g) = (ic.residuals[k], ig.residuals[k]);
                    assert!(
                        (a - g).abs() <= 1e-4 * a,
                        "{kind:?} iteration {k}: {a} vs {g}"
                    );
                }
                let scale = xc.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                let diff = xc
                    .iter()
                    .zip(&xg)
                    .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
                assert!(
                    diff <= 1e-3 * scale,
                    "{kind:?}: solutions differ by {diff} of {scale}"
                );
            }
        }
    }
}
