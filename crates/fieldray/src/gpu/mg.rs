//! The multigrid V-cycle preconditioner on the GPU (`mg.wgsl`): the CPU's
//! hierarchy ([`crate::poisson::Multigrid`]: the same coarse domains,
//! transfer weights and sweeps) with its vectors on the device, a whole
//! cycle recorded into the PCG iteration's command buffer.

use super::volume::{as_bytes, put4};
use super::Gpu;
use crate::poisson::{Domain, Multigrid};
use crate::Result;

const SHADER: &str = include_str!("mg.wgsl");
const WG: usize = 256;

const ZERO: usize = 0;
const RED: usize = 1;
const BLACK: usize = 2;
const RESIDUAL: usize = 3;
const RESTRICT: usize = 4;
const PROLONG: usize = 5;
const ENTRIES: [&str; 6] = [
    "zero",
    "gs_red",
    "gs_black",
    "residual",
    "restrict_to_coarse",
    "prolong_add",
];
/// The bindings each entry point reads or writes (its derived layout).
const USES: [&[u32]; 6] = [
    &[0, 5],
    &[0, 4, 5, 6],
    &[0, 4, 5, 6],
    &[0, 1, 2, 3, 5, 6, 7],
    &[0, 7, 8, 9, 11],
    &[0, 1, 5, 10, 11],
];

/// Workgroups along x and y covering `n` cells in 256-wide groups.
pub(crate) fn groups(gpu: &Gpu, n: usize) -> (u32, u32) {
    let total = n.div_ceil(WG).max(1);
    let max = gpu.limits().max_compute_workgroups_per_dimension as usize;
    let gx = total.min(max);
    (gx as u32, total.div_ceil(gx) as u32)
}

/// A domain's cell codes, four to a word.
pub(crate) fn packed_codes(dom: &Domain) -> Vec<u32> {
    let mut codes = vec![0u32; dom.len().div_ceil(4).max(1)];
    for (c, &k) in dom.codes.iter().enumerate() {
        codes[c / 4] |= (k as u32) << ((c % 4) * 8);
    }
    codes
}

/// Per code: diagonal, 1 / diagonal, FLUID mask, coupled (in float32).
pub(crate) fn coefficients(dom: &Domain) -> Vec<[f32; 4]> {
    let tb = dom.tables::<f32>();
    (0..256)
        .map(|k| [tb.diag[k], tb.inv[k], tb.mask[k], tb.coupled[k]])
        .collect()
}

struct Level {
    /// Cells, and the dispatch over them.
    groups: (u32, u32),
    /// Per entry point (`None`: not used on this level).
    binds: Vec<Option<wgpu::BindGroup>>,
}

pub(crate) struct GpuMultigrid {
    pipelines: Vec<wgpu::ComputePipeline>,
    levels: Vec<Level>,
    /// Dispatches over the next coarser level's cells, per level.
    coarse_groups: Vec<(u32, u32)>,
    sweeps: usize,
    coarse_sweeps: usize,
}

impl GpuMultigrid {
    /// The hierarchy of `dom` with `sweeps` smoothing sweeps, its finest
    /// level reading `b` (the PCG residual) and writing `x` (the
    /// preconditioned residual).
    pub(crate) fn new(
        gpu: &Gpu,
        dom: &Domain,
        sweeps: usize,
        b: &wgpu::Buffer,
        x: &wgpu::Buffer,
    ) -> Result<Self> {
        let mg = Multigrid::<f32>::new(dom, sweeps)?;
        let h = mg.hierarchy();
        let doms: Vec<&Domain> = h.levels.iter().map(|l| l.dom).chain([h.coarsest]).collect();
        let dev = &gpu.device;
        let pipelines = gpu.entry_points("multigrid", SHADER, &ENTRIES)?;
        gpu.checked("multigrid", || {
            use wgpu::BufferUsages as U;
            let storage = |label, data: &[u8]| gpu.storage(label, data, U::empty());
            // Per level: codes, coefficients, extra diagonal, GS factors, x, b, r.
            struct Bufs {
                codes: wgpu::Buffer,
                coeff: wgpu::Buffer,
                extra: wgpu::Buffer,
                invd: wgpu::Buffer,
                x: Option<wgpu::Buffer>,
                b: Option<wgpu::Buffer>,
                r: wgpu::Buffer,
            }
            let bufs: Vec<Bufs> = doms
                .iter()
                .enumerate()
                .map(|(l, d)| {
                    let n = d.len();
                    let tb = d.tables::<f32>();
                    let extra: Vec<f32> = match &d.extra_diag {
                        Some(e) => e.iter().map(|&v| v as f32).collect(),
                        None => vec![0.0; n],
                    };
                    // The CPU's Gauss–Seidel factor per cell (0: left alone).
                    let invd: Vec<f32> = (0..n)
                        .map(|c| {
                            let k = d.codes[c] as usize;
                            match &d.extra_diag {
                                _ if k == 0 => 0.0,
                                None => tb.inv[k],
                                Some(e) => {
                                    let diag = tb.diag[k] as f64 + e[c];
                                    if diag > 0.0 {
                                        (1.0 / diag) as f32
                                    } else {
                                        0.0
                                    }
                                }
                            }
                        })
                        .collect();
                    let zeros = vec![0u8; n * 4];
                    Bufs {
                        codes: storage("codes", as_bytes(&packed_codes(d))),
                        coeff: storage("coefficients", as_bytes(&coefficients(d))),
                        extra: storage("extra diagonal", as_bytes(&extra)),
                        invd: storage("gauss-seidel factors", as_bytes(&invd)),
                        x: (l > 0).then(|| storage("mg x", &zeros)),
                        b: (l > 0).then(|| storage("mg b", &zeros)),
                        r: storage("mg r", &zeros),
                    }
                })
                .collect();
            let (xs, bs): (Vec<&wgpu::Buffer>, Vec<&wgpu::Buffer>) = bufs
                .iter()
                .map(|f| (f.x.as_ref().unwrap_or(x), f.b.as_ref().unwrap_or(b)))
                .unzip();
            let last = doms.len() - 1;
            let mut coarse_groups = Vec::new();
            let levels = (0..doms.len())
                .map(|l| {
                    let d = doms[l];
                    let n = d.len();
                    let g = groups(gpu, n);
                    let (cg, cdims, cn) = if l < last {
                        let c = doms[l + 1];
                        (groups(gpu, c.len()), c.dims, c.len())
                    } else {
                        ((1, 1), [1, 1, 1], 1)
                    };
                    coarse_groups.push(cg);
                    // The transfer weights to the next coarser level.
                    let mut maps: Vec<[f32; 2]> = Vec::new();
                    let mut offsets = [0u32; 6];
                    if l < last {
                        let hl = &h.levels[l];
                        for (a, list) in hl.restrict.iter().enumerate() {
                            offsets[a] = maps.len() as u32;
                            // (The restriction's scale rides on the z weights.)
                            let s = if a == 2 { hl.scale } else { 1.0 };
                            for e in list {
                                maps.extend(e.iter().map(|&(i, w)| [i as f32, (w * s) as f32]));
                            }
                        }
                        for (a, list) in hl.prolong.iter().enumerate() {
                            offsets[3 + a] = maps.len() as u32;
                            for e in list {
                                maps.extend(e.iter().map(|&(i, w)| [i as f32, w as f32]));
                            }
                        }
                    }
                    let maps_b = storage("transfer weights", as_bytes(&maps));
                    let a = d.tables::<f32>().a;
                    let mut p: Vec<u8> = Vec::with_capacity(80);
                    put4(
                        &mut p,
                        [
                            d.dims[0] as u32,
                            d.dims[1] as u32,
                            d.dims[2] as u32,
                            n as u32,
                        ],
                    );
                    put4(
                        &mut p,
                        [cdims[0] as u32, cdims[1] as u32, cdims[2] as u32, cn as u32],
                    );
                    a.iter()
                        .chain([&0.0])
                        .for_each(|x| p.extend(x.to_le_bytes()));
                    // restrict y, restrict z, prolong x, prolong y; prolong z.
                    put4(&mut p, [offsets[1], offsets[2], offsets[3], offsets[4]]);
                    let prolong_z = offsets[5];
                    put4(&mut p, [prolong_z, g.0, cg.0, 0]);
                    let uniform = dev.create_buffer(&wgpu::BufferDescriptor {
                        label: Some("level"),
                        size: p.len() as u64,
                        usage: U::UNIFORM | U::COPY_DST,
                        mapped_at_creation: false,
                    });
                    gpu.queue.write_buffer(&uniform, 0, &p);
                    let f = &bufs[l];
                    let next = (l < last).then(|| &bufs[l + 1]);
                    let binds = (0..ENTRIES.len())
                        .map(|e| {
                            let transfer = matches!(e, RESIDUAL | RESTRICT | PROLONG);
                            if transfer && l == last {
                                return None;
                            }
                            let res = |binding: u32| -> Option<&wgpu::Buffer> {
                                Some(match binding {
                                    0 => &uniform,
                                    1 => &f.codes,
                                    2 => &f.coeff,
                                    3 => &f.extra,
                                    4 => &f.invd,
                                    5 => xs[l],
                                    6 => bs[l],
                                    7 => &f.r,
                                    8 => &next?.codes,
                                    9 => bs[l + 1],
                                    10 => xs[l + 1],
                                    _ => &maps_b,
                                })
                            };
                            let entries: Vec<wgpu::BindGroupEntry> = USES[e]
                                .iter()
                                .filter_map(|&binding| {
                                    res(binding).map(|buf| wgpu::BindGroupEntry {
                                        binding,
                                        resource: buf.as_entire_binding(),
                                    })
                                })
                                .collect();
                            Some(dev.create_bind_group(&wgpu::BindGroupDescriptor {
                                label: Some(ENTRIES[e]),
                                layout: &pipelines[e].get_bind_group_layout(0),
                                entries: &entries,
                            }))
                        })
                        .collect();
                    Level { groups: g, binds }
                })
                .collect();
            GpuMultigrid {
                pipelines,
                levels,
                coarse_groups,
                sweeps: h.sweeps,
                coarse_sweeps: h.coarse_sweeps,
            }
        })
    }

    fn dispatch(&self, pass: &mut wgpu::ComputePass<'_>, l: usize, e: usize) {
        let Some(bind) = &self.levels[l].binds[e] else {
            return;
        };
        let (gx, gy) = if e == RESTRICT {
            self.coarse_groups[l]
        } else {
            self.levels[l].groups
        };
        pass.set_pipeline(&self.pipelines[e]);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(gx, gy, 1);
    }

    /// One V-cycle from a zero guess at level `l` (as `Multigrid::vcycle`).
    pub(crate) fn record(&self, pass: &mut wgpu::ComputePass<'_>, l: usize) {
        self.dispatch(pass, l, ZERO);
        if l + 1 == self.levels.len() {
            for order in [[RED, BLACK], [BLACK, RED]] {
                for _ in 0..self.coarse_sweeps {
                    self.dispatch(pass, l, order[0]);
                    self.dispatch(pass, l, order[1]);
                }
            }
            return;
        }
        for _ in 0..self.sweeps {
            self.dispatch(pass, l, RED);
            self.dispatch(pass, l, BLACK);
        }
        self.dispatch(pass, l, RESIDUAL);
        self.dispatch(pass, l, RESTRICT);
        self.record(pass, l + 1);
        self.dispatch(pass, l, PROLONG);
        for _ in 0..self.sweeps {
            self.dispatch(pass, l, BLACK);
            self.dispatch(pass, l, RED);
        }
    }
}
