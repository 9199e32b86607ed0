//! Geometric multigrid V-cycle preconditioner for the cell-typed Poisson
//! operator (beyond the thesis; what a user would otherwise get from AMG).
//!
//! Coarse levels are re-discretized: a coarse cell is AIR if any child is
//! AIR, else FLUID if any child is FLUID, else SOLID; its size doubles along
//! every coarsened axis. Prolongation is cell-centred (bi/tri)linear
//! interpolation (weights 3/4, 1/4 per axis), restriction its transpose
//! scaled by 2⁻ᵏ, the smoother red–black Gauss–Seidel, red then black before
//! the coarse correction and black then red after it, so the cycle is a
//! symmetric operator and PCG may use it.

use super::domain::{Domain, Outside, AIR, FLUID, FLUID_BIT, SOLID};
use super::kernels::{gs_pair, residual};
use super::precond::Preconditioner;
use super::Real;
use crate::{ensure_shape, ensure_value, Result};
use rayon::prelude::*;
use std::sync::Mutex;

/// Coarsening stops when every axis has at most this many cells.
const COARSEST: usize = 8;

/// Interpolation weights along one axis: for each fine index, up to two
/// coarse (index, weight) pairs; for each coarse index, up to four fine ones.
#[derive(Clone, Debug)]
struct AxisMap {
    prolong: Vec<[(usize, f64); 2]>,
    restrict: Vec<[(usize, f64); 4]>,
}

impl AxisMap {
    fn new(n_fine: usize, n_coarse: usize, coarsened: bool) -> Self {
        let mut prolong = vec![[(0, 0.0); 2]; n_fine];
        let mut lists: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n_coarse];
        for (i, p) in prolong.iter_mut().enumerate() {
            let pairs: Vec<(usize, f64)> = if !coarsened {
                vec![(i, 1.0)]
            } else {
                let parent = i / 2;
                let other = if i % 2 == 0 {
                    parent.checked_sub(1)
                } else {
                    Some(parent + 1).filter(|&o| o < n_coarse)
                };
                match other {
                    Some(o) => vec![(parent, 0.75), (o, 0.25)],
                    None => vec![(parent, 1.0)],
                }
            };
            for (k, &(j, w)) in pairs.iter().enumerate() {
                p[k] = (j, w);
                lists[j].push((i, w));
            }
            if pairs.len() == 1 {
                p[1] = (pairs[0].0, 0.0);
            }
        }
        let restrict = lists
            .into_iter()
            .map(|l| {
                let mut a = [(l[0].0, 0.0); 4];
                for (k, e) in l.into_iter().enumerate() {
                    a[k] = e;
                }
                a
            })
            .collect();
        AxisMap { prolong, restrict }
    }
}

struct Level {
    dom: Domain,
    /// Maps from this level to the next coarser one.
    maps: [AxisMap; 3],
    /// 2^-k for k coarsened axes.
    scale: f64,
}

struct Scratch<T> {
    b: Vec<Vec<T>>,
    x: Vec<Vec<T>>,
    r: Vec<Vec<T>>,
}

/// A level of [`Multigrid::hierarchy`]: per axis, for each coarse index up
/// to four (fine index, weight) pairs of the restriction, for each fine
/// index two (coarse index, weight) pairs of the prolongation.
#[cfg_attr(not(feature = "gpu"), allow(dead_code))]
pub(crate) struct HierarchyLevel<'a> {
    pub dom: &'a Domain,
    pub restrict: [Vec<[(usize, f64); 4]>; 3],
    pub prolong: [Vec<[(usize, f64); 2]>; 3],
    pub scale: f64,
}

#[cfg_attr(not(feature = "gpu"), allow(dead_code))]
pub(crate) struct Hierarchy<'a> {
    pub levels: Vec<HierarchyLevel<'a>>,
    pub coarsest: &'a Domain,
    pub sweeps: usize,
    pub coarse_sweeps: usize,
}

/// The V-cycle preconditioner.
pub struct Multigrid<T: Real> {
    levels: Vec<Level>,
    coarsest: Domain,
    sweeps: usize,
    coarse_sweeps: usize,
    scratch: Mutex<Scratch<T>>,
}

fn coarsen(dom: &Domain, finest_spacing: f64) -> (Domain, [AxisMap; 3], f64) {
    let f = dom.dims;
    let coarsened = [0, 1, 2].map(|a| f[a] > 2 && !(a == 2 && dom.planar));
    let c = [0, 1, 2].map(|a| if coarsened[a] { f[a].div_ceil(2) } else { f[a] });
    let mut types = vec![SOLID; c[0] * c[1] * c[2]];
    for z in 0..f[2] {
        for y in 0..f[1] {
            for x in 0..f[0] {
                let t = dom.types[dom.index(x, y, z)];
                let p = [x, y, z];
                let q = [0, 1, 2].map(|a| if coarsened[a] { p[a] / 2 } else { p[a] });
                let ci = (q[2] * c[1] + q[1]) * c[0] + q[0];
                let cur = &mut types[ci];
                if t == AIR || (t == FLUID && *cur == SOLID) {
                    *cur = t;
                }
            }
        }
    }
    let mut spacing = dom.spacing;
    for a in 0..3 {
        if coarsened[a] {
            spacing[a] *= 2.0;
        }
    }
    let maps = [0, 1, 2].map(|a| AxisMap::new(f[a], c[a], coarsened[a]));
    let k = coarsened.iter().filter(|&&b| b).count();
    let level = (spacing[0] / finest_spacing).log2().round() as u32;
    // A level without FLUID cells cannot be built; the caller stops before.
    let coarse = level_domain(&types, c, dom.planar, spacing, dom.outside, level)
        .unwrap_or_else(|_| dom.clone());
    (coarse, maps, 0.5f64.powi(k as i32))
}

/// The domain of a coarse level (or of a slab of one) from its cell types:
/// `level` is how often x was coarsened. Its Dirichlet couplings through the
/// grid's faces keep the finest grid's position (see `with_dirichlet_scale`).
pub fn level_domain(
    types: &[i8],
    dims: [usize; 3],
    planar: bool,
    spacing: [f64; 3],
    outside: Outside,
    level: u32,
) -> Result<Domain> {
    let dom = Domain::build(types, dims, planar, spacing, outside, false)?;
    Ok(dom.with_dirichlet_scale(2.0 / (1.0 + 0.5f64.powi(level as i32))))
}

/// Per cell: 1 where the prolongation adds its correction (FLUID cells with
/// a neighbour that is not SOLID), else 0.
pub fn corrected_cells(dom: &Domain) -> Vec<u8> {
    dom.codes
        .iter()
        .map(|&c| u8::from(c != 0 && c != FLUID_BIT))
        .collect()
}

impl<T: Real> Multigrid<T> {
    /// Build the hierarchy for `dom`: `sweeps` red–black sweeps before and
    /// after each coarse correction.
    pub fn new(dom: &Domain, sweeps: usize) -> Result<Self> {
        Self::from_level(dom, sweeps, dom.spacing[0])
    }

    /// The hierarchy below a coarse level `dom` (built by [`level_domain`])
    /// of a grid whose finest x spacing is `finest_spacing`: the same levels
    /// and cycle as the finest grid's hierarchy has from there down (a solver
    /// over ranks gathers its coarse levels and runs this on each rank).
    pub fn from_level(dom: &Domain, sweeps: usize, finest_spacing: f64) -> Result<Self> {
        ensure_value!(
            (1..=16).contains(&sweeps),
            "sweeps",
            "1 to 16 smoothing sweeps",
            sweeps
        );
        let mut levels = Vec::new();
        let mut cur = dom.clone();
        while cur.dims.iter().any(|&n| n > COARSEST) && levels.len() < 24 {
            let (coarse, maps, scale) = coarsen(&cur, finest_spacing);
            if coarse.dims == cur.dims || coarse.n_fluid() == 0 {
                break;
            }
            levels.push(Level {
                dom: cur,
                maps,
                scale,
            });
            cur = coarse;
        }
        let mut all: Vec<usize> = levels.iter().map(|l| l.dom.len()).collect();
        all.push(cur.len());
        let alloc = || all.iter().map(|&n| vec![T::ZERO; n]).collect::<Vec<_>>();
        let coarse_sweeps = 4 * cur.dims.iter().max().copied().unwrap_or(1).max(2);
        Ok(Multigrid {
            levels,
            coarsest: cur,
            sweeps,
            coarse_sweeps,
            scratch: Mutex::new(Scratch {
                b: alloc(),
                x: alloc(),
                r: alloc(),
            }),
        })
    }

    /// The hierarchy as plain data (what the GPU's V-cycle takes): per
    /// level above the coarsest its domain, its transfer weights to the
    /// next coarser level and the restriction's scale; the coarsest
    /// domain; the smoothing sweeps per level and on the coarsest.
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    pub(crate) fn hierarchy(&self) -> Hierarchy<'_> {
        Hierarchy {
            levels: self
                .levels
                .iter()
                .map(|l| HierarchyLevel {
                    dom: &l.dom,
                    restrict: [0, 1, 2].map(|a| l.maps[a].restrict.clone()),
                    prolong: [0, 1, 2].map(|a| l.maps[a].prolong.clone()),
                    scale: l.scale,
                })
                .collect(),
            coarsest: &self.coarsest,
            sweeps: self.sweeps,
            coarse_sweeps: self.coarse_sweeps,
        }
    }

    /// Number of grids, the finest included.
    pub fn n_levels(&self) -> usize {
        self.levels.len() + 1
    }

    fn dom(&self, l: usize) -> &Domain {
        if l < self.levels.len() {
            &self.levels[l].dom
        } else {
            &self.coarsest
        }
    }

    /// One V-cycle from a zero guess: x ≈ A_l⁻¹ b at level `l`.
    fn vcycle(&self, l: usize, s: &mut Scratch<T>, b: &[T], x: &mut [T]) {
        let dom = self.dom(l);
        x.iter_mut().for_each(|v| *v = T::ZERO);
        if l == self.levels.len() {
            for _ in 0..self.coarse_sweeps {
                gs_pair(dom, b, x, 0);
            }
            for _ in 0..self.coarse_sweeps {
                gs_pair(dom, b, x, 1);
            }
            return;
        }
        for _ in 0..self.sweeps {
            gs_pair(dom, b, x, 0); // red, then black
        }
        let mut r = std::mem::take(&mut s.r[l]);
        residual(dom, b, x, &mut r);
        let mut bc = std::mem::take(&mut s.b[l + 1]);
        let mut xc = std::mem::take(&mut s.x[l + 1]);
        let level = &self.levels[l];
        restrict(level, self.dom(l + 1), &r, &mut bc);
        self.vcycle(l + 1, s, &bc, &mut xc);
        prolong_add(level, self.dom(l + 1), &xc, x);
        for _ in 0..self.sweeps {
            gs_pair(dom, b, x, 1); // black, then red: the adjoint order
        }
        s.r[l] = r;
        s.b[l + 1] = bc;
        s.x[l + 1] = xc;
    }
}

/// `bc = scale · Pᵀ r`, zero at coarse non-FLUID cells.
fn restrict<T: Real>(level: &Level, coarse: &Domain, r: &[T], bc: &mut [T]) {
    let (f, c) = (level.dom.dims, coarse.dims);
    let slab = slab_axis(level.dom.planar);
    let (fw, cw) = (Window::whole(f, slab), Window::whole(c, slab));
    let codes = &coarse.codes;
    restrict_rows(
        f,
        c,
        slab,
        &level.maps,
        level.scale,
        fw,
        r,
        cw,
        |i| codes[i] != 0,
        bc,
    );
}

/// `x += P xc` at fine FLUID cells with a neighbour that is not SOLID (the
/// walled-in ones are left out of the hierarchy).
fn prolong_add<T: Real>(level: &Level, coarse: &Domain, xc: &[T], x: &mut [T]) {
    let (f, c) = (level.dom.dims, coarse.dims);
    let slab = slab_axis(level.dom.planar);
    let (fw, cw) = (Window::whole(f, slab), Window::whole(c, slab));
    let codes = &level.dom.codes;
    let keep = |i: usize| codes[i] != 0 && codes[i] != FLUID_BIT;
    prolong_rows(f, c, slab, &level.maps, cw, xc, fw, keep, x);
}

/// The axis a solver over ranks splits into slabs: z, or y of a 2D grid.
fn slab_axis(planar: bool) -> usize {
    if planar {
        1
    } else {
        2
    }
}

/// Planes `first .. first + planes` of a grid along its slab axis.
#[derive(Clone, Copy, Debug)]
pub struct Window {
    pub first: usize,
    pub planes: usize,
}

impl Window {
    fn whole(dims: [usize; 3], slab: usize) -> Self {
        Window {
            first: 0,
            planes: dims[slab],
        }
    }

    fn dims(self, dims: [usize; 3], slab: usize) -> [usize; 3] {
        let mut d = dims;
        d[slab] = self.planes;
        d
    }

    /// The window row of the grid's row `(y, z)`.
    #[inline]
    fn row(self, dims: [usize; 3], slab: usize, y: usize, z: usize) -> usize {
        let (ny, y, z) = if slab == 1 {
            (self.planes, y - self.first, z)
        } else {
            (dims[1], y, z - self.first)
        };
        z * ny + y
    }

    /// The grid's `(y, z)` of window row `row`.
    #[inline]
    fn yz(self, dims: [usize; 3], slab: usize, row: usize) -> (usize, usize) {
        let ny = self.dims(dims, slab)[1];
        let (y, z) = (row % ny, row / ny);
        if slab == 1 {
            (y + self.first, z)
        } else {
            (y, z + self.first)
        }
    }
}

/// Rows of `cells` cells per parallel task (the transfers' work units).
fn rows_per_task(nx: usize) -> usize {
    (16384 / nx.max(1)).max(1)
}

/// The restriction on windows: the coarse planes `cw` (`out`, zero where
/// `keep` of the window cell is false) from the fine planes `fw` (`r`),
/// which hold every fine plane the coarse ones gather from. Separable: the
/// fine rows under a coarse row are combined with their z and y weights
/// (whole-row vector updates), then reduced along x.
#[allow(clippy::too_many_arguments)]
fn restrict_rows<T: Real>(
    f: [usize; 3],
    c: [usize; 3],
    slab: usize,
    maps: &[AxisMap; 3],
    scale: f64,
    fw: Window,
    r: &[T],
    cw: Window,
    keep: impl Fn(usize) -> bool + Sync,
    out: &mut [T],
) {
    let [mx, my, mz] = maps;
    let (fx, cx) = (f[0], c[0]);
    assert_eq!(r.len(), fw.dims(f, slab).iter().product::<usize>());
    assert_eq!(out.len(), cw.dims(c, slab).iter().product::<usize>());
    let per = rows_per_task(cx);
    out.par_chunks_mut(cx * per).enumerate().for_each_init(
        || vec![T::ZERO; fx],
        |acc, (k, rows)| {
            for (j, o) in rows.chunks_mut(cx).enumerate() {
                let rw = k * per + j;
                let (y, z) = cw.yz(c, slab, rw);
                acc.iter_mut().for_each(|v| *v = T::ZERO);
                for &(fz, wz) in &mz.restrict[z] {
                    for &(fy, wy) in &my.restrict[y] {
                        let w = wz * wy * scale;
                        if w != 0.0 {
                            let src = fw.row(f, slab, fy, fz) * fx;
                            axpy(T::from_f64(w), &r[src..][..fx], acc);
                        }
                    }
                }
                for (x, o) in o.iter_mut().enumerate() {
                    let [a, b, c, d] = mx.restrict[x];
                    let v = T::from_f64(a.1) * acc[a.0]
                        + T::from_f64(b.1) * acc[b.0]
                        + T::from_f64(c.1) * acc[c.0]
                        + T::from_f64(d.1) * acc[d.0];
                    *o = if keep(rw * cx + x) { v } else { T::ZERO };
                }
            }
        },
    );
}

/// The prolongation on windows: `x += P xc` on the fine planes `fw` (`x`,
/// where `keep` of the window cell) from the coarse planes `cw` (`xc`),
/// which hold every coarse plane the fine ones interpolate from.
#[allow(clippy::too_many_arguments)]
fn prolong_rows<T: Real>(
    f: [usize; 3],
    c: [usize; 3],
    slab: usize,
    maps: &[AxisMap; 3],
    cw: Window,
    xc: &[T],
    fw: Window,
    keep: impl Fn(usize) -> bool + Sync,
    x: &mut [T],
) {
    let [mx, my, mz] = maps;
    let (fx, cx) = (f[0], c[0]);
    assert_eq!(xc.len(), cw.dims(c, slab).iter().product::<usize>());
    assert_eq!(x.len(), fw.dims(f, slab).iter().product::<usize>());
    let per = rows_per_task(fx);
    x.par_chunks_mut(fx * per).enumerate().for_each_init(
        || vec![T::ZERO; cx],
        |acc, (k, rows)| {
            for (j, o) in rows.chunks_mut(fx).enumerate() {
                let rw = k * per + j;
                let (y, z) = fw.yz(f, slab, rw);
                acc.iter_mut().for_each(|v| *v = T::ZERO);
                for (zc, wz) in mz.prolong[z] {
                    for (yc, wy) in my.prolong[y] {
                        if wz * wy != 0.0 {
                            let src = cw.row(c, slab, yc, zc) * cx;
                            axpy(T::from_f64(wz * wy), &xc[src..][..cx], acc);
                        }
                    }
                }
                for (i, o) in o.iter_mut().enumerate() {
                    let [(a, wa), (b, wb)] = mx.prolong[i];
                    let v = T::from_f64(wa) * acc[a] + T::from_f64(wb) * acc[b];
                    *o += if keep(rw * fx + i) { v } else { T::ZERO };
                }
            }
        },
    );
}

/// The transfers between two levels of a grid split into slabs (a solver
/// over ranks: each rank restricts to its coarse planes and prolongs to its
/// fine ones); the same arithmetic as the V-cycle's on the whole grid.
pub struct SlabTransfer {
    fine: [usize; 3],
    coarse: [usize; 3],
    slab: usize,
    maps: [AxisMap; 3],
    scale: f64,
}

impl SlabTransfer {
    /// Between the fine grid of `fine` cells and its coarse level of
    /// `coarse` cells (each axis halved, rounding up, or kept).
    pub fn new(fine: [usize; 3], coarse: [usize; 3], planar: bool) -> Result<Self> {
        for a in 0..3 {
            let ok = coarse[a] == fine[a] || (fine[a] > 2 && coarse[a] == fine[a].div_ceil(2));
            ensure_value!(
                ok && !(planar && a == 2 && coarse[a] != fine[a]),
                "coarse",
                format!("{} or half of {} cells along axis {a}", fine[a], fine[a]),
                coarse[a]
            );
        }
        let coarsened = [0, 1, 2].map(|a| coarse[a] != fine[a]);
        let k = coarsened.iter().filter(|&&b| b).count();
        Ok(SlabTransfer {
            fine,
            coarse,
            slab: slab_axis(planar),
            maps: [0, 1, 2].map(|a| AxisMap::new(fine[a], coarse[a], coarsened[a])),
            scale: 0.5f64.powi(k as i32),
        })
    }

    /// The slab axis's planes of the coarse level plane `j` gathers from
    /// (restriction) and of the fine level plane `i` reads (prolongation).
    fn check(&self, fw: Window, cw: Window, restrict: bool) -> Result<()> {
        let ax = &self.maps[self.slab];
        let (nf, nc) = (self.fine[self.slab], self.coarse[self.slab]);
        let inside = |w: Window, n: usize| w.first + w.planes <= n;
        ensure_value!(
            inside(fw, nf) && inside(cw, nc),
            "window",
            format!("planes within the {nf} fine and {nc} coarse ones"),
            format!("{fw:?}, {cw:?}")
        );
        let covers = if restrict {
            (cw.first..cw.first + cw.planes).all(|j| {
                ax.restrict[j]
                    .iter()
                    .all(|&(i, w)| w == 0.0 || (fw.first..fw.first + fw.planes).contains(&i))
            })
        } else {
            (fw.first..fw.first + fw.planes).all(|i| {
                ax.prolong[i]
                    .iter()
                    .all(|&(j, w)| w == 0.0 || (cw.first..cw.first + cw.planes).contains(&j))
            })
        };
        ensure_value!(
            covers,
            "window",
            "source planes covering every plane the transfer reads",
            format!("{fw:?}, {cw:?}")
        );
        Ok(())
    }

    /// `out = scale · Pᵀ r` on the coarse planes `cw` (zero where `keep` is
    /// 0) from the fine planes `fw` of `r`.
    pub fn restrict<T: Real>(
        &self,
        fw: Window,
        r: &[T],
        cw: Window,
        keep: &[u8],
        out: &mut [T],
    ) -> Result<()> {
        self.check(fw, cw, true)?;
        self.lengths(fw, r.len(), cw, out.len())?;
        ensure_value!(
            keep.len() == out.len(),
            "keep",
            format!("{} cells", out.len()),
            keep.len()
        );
        let (f, c, s) = (self.fine, self.coarse, self.slab);
        restrict_rows(
            f,
            c,
            s,
            &self.maps,
            self.scale,
            fw,
            r,
            cw,
            |i| keep[i] != 0,
            out,
        );
        Ok(())
    }

    /// `x += P xc` on the fine planes `fw` (where `keep` is not 0) from the
    /// coarse planes `cw` of `xc`.
    pub fn prolong_add<T: Real>(
        &self,
        cw: Window,
        xc: &[T],
        fw: Window,
        keep: &[u8],
        x: &mut [T],
    ) -> Result<()> {
        self.check(fw, cw, false)?;
        self.lengths(fw, x.len(), cw, xc.len())?;
        ensure_value!(
            keep.len() == x.len(),
            "keep",
            format!("{} cells", x.len()),
            keep.len()
        );
        let (f, c, s) = (self.fine, self.coarse, self.slab);
        prolong_rows(f, c, s, &self.maps, cw, xc, fw, |i| keep[i] != 0, x);
        Ok(())
    }

    /// The window of `cells` values starting at plane `first` of the fine
    /// (or coarse) level: whole planes.
    pub fn window(&self, first: usize, cells: usize, fine: bool) -> Result<Window> {
        let dims = if fine { self.fine } else { self.coarse };
        let plane: usize = dims.iter().product::<usize>() / dims[self.slab];
        ensure_shape!(
            cells.is_multiple_of(plane),
            if fine { "fine" } else { "coarse" },
            format!("whole planes of {plane} cells"),
            cells
        );
        Ok(Window {
            first,
            planes: cells / plane,
        })
    }

    fn lengths(&self, fw: Window, nf: usize, cw: Window, nc: usize) -> Result<()> {
        let want_f: usize = fw.dims(self.fine, self.slab).iter().product();
        let want_c: usize = cw.dims(self.coarse, self.slab).iter().product();
        ensure_shape!(nf == want_f, "fine", format!("{want_f} values"), nf);
        ensure_shape!(nc == want_c, "coarse", format!("{want_c} values"), nc);
        Ok(())
    }
}

/// `y += a x` on equal-length rows.
#[inline(always)]
fn axpy<T: Real>(a: T, x: &[T], y: &mut [T]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * *x;
    }
}

impl<T: Real> Preconditioner<T> for Multigrid<T> {
    fn apply(&self, _dom: &Domain, r: &[T], h: &mut [T]) {
        let mut s = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        self.vcycle(0, &mut s, r, h);
    }
    fn name(&self) -> &'static str {
        "mg"
    }
}
