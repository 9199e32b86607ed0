//! PCG (Algorithm 8.1) on the GPU in float32 with a stencil preconditioner
//! (none, Jacobi, incomplete Poisson): the CPU solver's iteration, passes
//! and convergence decision ([`crate::poisson::pcg`]), with the vectors on
//! the device (`pcg.wgsl`). Dot products are summed per workgroup on the
//! device and across workgroups in f64 here; the true residual is checked
//! in f64 before convergence is reported, as on the CPU.

use super::mg::{coefficients, packed_codes, GpuMultigrid};
use super::volume::as_bytes;
use super::Gpu;
use crate::cancel::Cancel;
use crate::poisson::kernels::Fused;
use crate::poisson::pcg::{confirm, record, start};
use crate::poisson::{Domain, Reason, SolveInfo, SolveOptions};
use crate::{Error, Result};
use std::sync::Arc;

const SHADER: &str = include_str!("pcg.wgsl");

/// The passes of one iteration.
const PASSES: [&str; 5] = ["direction", "matvec", "update", "precondition", "dot_rh"];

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
    uniform: wgpu::Buffer,
    x: wgpu::Buffer,
    r: wgpu::Buffer,
    partial: wgpu::Buffer,
    /// Per pass (each entry point's derived layout holds only the
    /// bindings it uses).
    binds: Vec<wgpu::BindGroup>,
    pipelines: Vec<wgpu::ComputePipeline>,
    /// Workgroups along x and y of each dispatch, and their product.
    groups: (u32, u32, usize),
    params: [u8; 64],
    /// Replaces the stencil pass where the preconditioner is multigrid.
    mg: Option<GpuMultigrid>,
}

impl Device {
    fn new(dom: &Domain, pc: GpuPrecond, x: &[f32], r: &[f32]) -> Result<Self> {
        let gpu = Gpu::shared()?;
        let n = dom.len();
        let (gx, gy) = super::mg::groups(&gpu, n);
        let groups = (gx, gy, (gx * gy) as usize);
        let bytes = (n * 4) as u64;
        let limits = gpu.limits();
        let largest = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        if bytes > largest {
            return Err(Error::Device(format!(
                "domain: {n} cells ({bytes} bytes per vector) exceed the GPU's largest \
                 buffer ({largest} bytes, {}); use device=\"cpu\"",
                gpu.info.name
            )));
        }
        let codes = packed_codes(dom);
        let coeff = coefficients(dom);
        let tb = dom.tables::<f32>();
        let mut params = [0u8; 64];
        let kind = match pc {
            GpuPrecond::Stencil(Fused::Identity) => 0u32,
            GpuPrecond::Stencil(Fused::Jacobi) => 1,
            GpuPrecond::Stencil(Fused::IncompletePoisson) => 2,
            GpuPrecond::Multigrid { .. } => 3,
        };
        let [nx, ny, nz] = dom.dims;
        let words: [u32; 8] = [
            nx as u32,
            ny as u32,
            nz as u32,
            n as u32,
            groups.0,
            kind,
            groups.2 as u32,
            0,
        ];
        for (i, w) in words.iter().enumerate() {
            params[i * 4..i * 4 + 4].copy_from_slice(&w.to_le_bytes());
        }
        for (i, a) in tb.a.iter().enumerate() {
            params[32 + i * 4..36 + i * 4].copy_from_slice(&a.to_le_bytes());
        }
        let dev = &gpu.device;
        let (uniform, xb, rb, partial, bind, pipelines) = gpu.checked("pcg", || {
            use wgpu::BufferUsages as U;
            let storage = |label, data: &[u8], extra: U| gpu.storage(label, data, extra);
            let zeros = vec![0u8; n * 4];
            let uniform = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("pcg params"),
                size: 64,
                usage: U::UNIFORM | U::COPY_DST,
                mapped_at_creation: false,
            });
            gpu.queue.write_buffer(&uniform, 0, &params);
            let codes_b = storage("codes", as_bytes(&codes), U::empty());
            let coeff_b = storage("coefficients", as_bytes(&coeff), U::empty());
            let xb = storage("x", as_bytes(x), U::COPY_SRC);
            let rb = storage("r", as_bytes(r), U::empty());
            let hb = storage("h", &zeros, U::empty());
            let db = storage("d", &zeros, U::empty());
            let tb = storage("t", &zeros, U::empty());
            let partial = storage("partial sums", &vec![0u8; 3 * groups.2 * 4], U::COPY_SRC);
            let pipelines = gpu.entry_points("pcg", SHADER, &PASSES);
            (
                uniform,
                xb,
                rb,
                partial,
                [codes_b, coeff_b, hb, db, tb],
                pipelines,
            )
        })?;
        let [codes_b, coeff_b, hb, db, tb] = &bind;
        let all: [(u32, &wgpu::Buffer); 9] = [
            (0, &uniform),
            (1, codes_b),
            (2, coeff_b),
            (3, &xb),
            (4, &rb),
            (5, hb),
            (6, db),
            (7, tb),
            (8, &partial),
        ];
        let used: [&[u32]; 5] = [
            &[0, 5, 6],
            &[0, 1, 2, 6, 7, 8],
            &[0, 3, 4, 6, 7, 8],
            &[0, 1, 2, 4, 5, 8],
            &[0, 4, 5, 8],
        ];
        let binds = gpu.checked("pcg bind groups", || {
            pipelines
                .iter()
                .zip(used)
                .map(|(p, used)| {
                    let entries: Vec<wgpu::BindGroupEntry> = all
                        .iter()
                        .filter(|(b, _)| used.contains(b))
                        .map(|&(binding, buf)| wgpu::BindGroupEntry {
                            binding,
                            resource: buf.as_entire_binding(),
                        })
                        .collect();
                    dev.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some("pcg"),
                        layout: &p.get_bind_group_layout(0),
                        entries: &entries,
                    })
                })
                .collect::<Vec<_>>()
        })?;
        let mg = match pc {
            GpuPrecond::Multigrid { sweeps } => {
                Some(GpuMultigrid::new(&gpu, dom, sweeps, &rb, hb)?)
            }
            GpuPrecond::Stencil(_) => None,
        };
        Ok(Self {
            mg,
            gpu: gpu.clone(),
            uniform,
            x: xb,
            r: rb,
            partial,
            binds,
            pipelines,
            groups,
            params,
        })
    }

    /// Run `passes` (indices into [`PASSES`]) with `alpha`, `beta`, then
    /// return the f64 sums of the partial-sum `slots` they filled.
    fn run(
        &mut self,
        passes: &[usize],
        alpha: f32,
        beta: f32,
        slots: &[usize],
    ) -> Result<Vec<f64>> {
        let gpu = &self.gpu;
        self.params[48..52].copy_from_slice(&alpha.to_le_bytes());
        self.params[52..56].copy_from_slice(&beta.to_le_bytes());
        gpu.checked("pcg iteration", || {
            gpu.queue.write_buffer(&self.uniform, 0, &self.params);
            let mut enc = gpu
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                for &p in passes {
                    // A V-cycle takes the stencil's place, then r·h apart.
                    let p = match (&self.mg, p) {
                        (Some(mg), PRECONDITION) => {
                            mg.record(&mut pass, 0);
                            DOT_RH
                        }
                        _ => p,
                    };
                    pass.set_pipeline(&self.pipelines[p]);
                    pass.set_bind_group(0, &self.binds[p], &[]);
                    pass.dispatch_workgroups(self.groups.0, self.groups.1, 1);
                }
            }
            gpu.queue.submit([enc.finish()]);
        })?;
        let Some((&first, &last)) = slots.first().zip(slots.last()) else {
            return Ok(Vec::new());
        };
        let per = self.groups.2;
        let raw = gpu.read_back(
            &self.partial,
            (first * per * 4) as u64,
            ((last + 1 - first) * per * 4) as u64,
        )?;
        let vals = floats(&raw);
        Ok(slots
            .iter()
            .map(|&s| {
                vals[(s - first) * per..(s - first + 1) * per]
                    .iter()
                    .map(|&v| v as f64)
                    .sum()
            })
            .collect())
    }

    fn read_x(&self, n: usize) -> Result<Vec<f32>> {
        Ok(floats(&self.gpu.read_back(&self.x, 0, (n * 4) as u64)?))
    }

    fn write_r(&self, r: &[f32]) -> Result<()> {
        self.gpu.checked("pcg restart", || {
            self.gpu.queue.write_buffer(&self.r, 0, as_bytes(r))
        })
    }
}

fn floats(raw: &[u8]) -> Vec<f32> {
    raw.chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

const DIRECTION: usize = 0;
const MATVEC: usize = 1;
const UPDATE: usize = 2;
const PRECONDITION: usize = 3;
const DOT_RH: usize = 4;

/// Solve `A x = b` (see [`crate::poisson::solve`]) in float32 on the GPU
/// with the preconditioner `pc`. Domains with floating regions
/// (no Dirichlet contact) need the CPU's zero-mean projection.
pub fn solve(
    dom: &Domain,
    b: &[f64],
    x0: Option<&[f64]>,
    pc: GpuPrecond,
    opts: &SolveOptions,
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
    let (b, mut info, mut true_norm) = (st.b, st.info, st.true_norm);
    let tol = info.tolerance;
    let n = dom.len();
    let r0: Vec<f32> = st.r64.iter().map(|&v| v as f32).collect();
    let mut g = Device::new(dom, pc, &st.x, &r0)?;
    let mut x: Vec<f32>;
    'restart: loop {
        let mut rho = g.run(&[PRECONDITION], 0.0, 0.0, &[2])?[0];
        let mut beta = 0.0f32;
        loop {
            cancel.check()?;
            if info.iterations >= opts.max_iterations {
                info.reason = Reason::MaxIterations;
                break 'restart;
            }
            let sigma = g.run(&[DIRECTION, MATVEC], 0.0, beta, &[0])?[0];
            if !(sigma > 0.0 && sigma.is_finite() && rho.is_finite()) {
                info.reason = Reason::Breakdown;
                break 'restart;
            }
            let alpha = (rho / sigma) as f32;
            let sums = g.run(&[UPDATE, PRECONDITION], alpha, beta, &[1, 2])?;
            let (rr, rho_new) = (sums[0], sums[1]);
            let res = rr.sqrt();
            if !record(&mut info, res, progress) {
                break 'restart;
            }
            if res <= tol {
                x = g.read_x(n)?;
                match confirm(dom, &b, &x, &mut true_norm, &mut info, opts) {
                    Ok(()) | Err(None) => break 'restart,
                    Err(Some(r64)) => {
                        let r: Vec<f32> = r64.iter().map(|&v| v as f32).collect();
                        g.write_r(&r)?;
                        continue 'restart;
                    }
                }
            }
            beta = (rho_new / rho) as f32;
            rho = rho_new;
        }
    }
    x = g.read_x(n)?;
    if info.reason != Reason::Converged {
        true_norm = crate::poisson::kernels::true_residual(dom, &b, &x).1;
    }
    info.true_residual = true_norm;
    Ok((x, info))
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
                let (xg, ig) =
                    solve(&dom, &b, None, kind, &opts, &mut |_, _| true, &cancel).unwrap();
                assert_eq!(ic.reason, Reason::Converged);
                assert_eq!(ig.reason, ic.reason, "{kind:?}");
                assert!(
                    ig.iterations.abs_diff(ic.iterations) <= 1,
                    "{kind:?}: {} vs {} iterations",
                    ig.iterations,
                    ic.iterations
                );
                assert!(ig.true_residual <= ig.tolerance);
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
