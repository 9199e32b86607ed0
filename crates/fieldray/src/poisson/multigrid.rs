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

use super::domain::{Domain, AIR, FLUID, FLUID_BIT, SOLID};
use super::kernels::{gs_pair, n_rows, par_rows, residual, Shared};
use super::precond::Preconditioner;
use super::Real;
use crate::{ensure_value, Result};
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
    // A level without FLUID cells cannot be built; the caller stops before.
    let coarse = Domain::build(&types, c, dom.planar, spacing, dom.outside, false)
        .unwrap_or_else(|_| dom.clone());
    // Keep the finest grid's Dirichlet position at the grid's faces (see
    // `with_dirichlet_scale`).
    let level = (spacing[0] / finest_spacing).log2().round() as i32;
    let coarse = coarse.with_dirichlet_scale(2.0 / (1.0 + 0.5f64.powi(level)));
    (coarse, maps, 0.5f64.powi(k as i32))
}

impl<T: Real> Multigrid<T> {
    /// Build the hierarchy for `dom`: `sweeps` red–black sweeps before and
    /// after each coarse correction.
    pub fn new(dom: &Domain, sweeps: usize) -> Result<Self> {
        ensure_value!(
            (1..=16).contains(&sweeps),
            "sweeps",
            "1 to 16 smoothing sweeps",
            sweeps
        );
        let mut levels = Vec::new();
        let mut cur = dom.clone();
        while cur.dims.iter().any(|&n| n > COARSEST) && levels.len() < 24 {
            let (coarse, maps, scale) = coarsen(&cur, dom.spacing[0]);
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

/// `bc = scale · Pᵀ r`, zero at coarse non-FLUID cells. Separable: the
/// fine rows under a coarse row are first combined with their z and y
/// weights (whole-row vector updates), then reduced along x.
fn restrict<T: Real>(level: &Level, coarse: &Domain, r: &[T], bc: &mut [T]) {
    let [mx, my, mz] = &level.maps;
    let f = level.dom.dims;
    let [cx, cy, _] = coarse.dims;
    let out = Shared::new(bc);
    assert_eq!(r.len(), level.dom.len());
    par_rows(coarse, 0..n_rows(coarse), |rows| {
        let mut acc = vec![T::ZERO; f[0]];
        for rw in rows {
            let (y, z) = (rw % cy, rw / cy);
            acc.iter_mut().for_each(|v| *v = T::ZERO);
            for &(fz, wz) in &mz.restrict[z] {
                for &(fy, wy) in &my.restrict[y] {
                    let w = wz * wy * level.scale;
                    if w != 0.0 {
                        axpy(
                            T::from_f64(w),
                            &r[(fz * f[1] + fy) * f[0]..][..f[0]],
                            &mut acc,
                        );
                    }
                }
            }
            let codes = &coarse.codes[rw * cx..][..cx];
            // SAFETY: chunks own disjoint coarse rows.
            let o = unsafe { out.row_mut(rw * cx, cx) };
            for (x, o) in o.iter_mut().enumerate() {
                let [a, b, c, d] = mx.restrict[x];
                let v = T::from_f64(a.1) * acc[a.0]
                    + T::from_f64(b.1) * acc[b.0]
                    + T::from_f64(c.1) * acc[c.0]
                    + T::from_f64(d.1) * acc[d.0];
                *o = if codes[x] != 0 { v } else { T::ZERO };
            }
        }
    });
}

/// `y += a x` on equal-length rows.
#[inline(always)]
fn axpy<T: Real>(a: T, x: &[T], y: &mut [T]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * *x;
    }
}

/// `x += P xc` at fine FLUID cells: the (up to four) coarse rows under a
/// fine row are combined first, then interpolated along x.
fn prolong_add<T: Real>(level: &Level, coarse: &Domain, xc: &[T], x: &mut [T]) {
    let [mx, my, mz] = &level.maps;
    let fine = &level.dom;
    let [fx, fy, _] = fine.dims;
    let [cx, cy, _] = coarse.dims;
    let out = Shared::new(x);
    assert_eq!(xc.len(), coarse.len());
    par_rows(fine, 0..n_rows(fine), |rows| {
        let mut acc = vec![T::ZERO; cx];
        for rw in rows {
            let (y, z) = (rw % fy, rw / fy);
            acc.iter_mut().for_each(|v| *v = T::ZERO);
            for (zc, wz) in mz.prolong[z] {
                for (yc, wy) in my.prolong[y] {
                    if wz * wy != 0.0 {
                        axpy(
                            T::from_f64(wz * wy),
                            &xc[(zc * cy + yc) * cx..][..cx],
                            &mut acc,
                        );
                    }
                }
            }
            let codes = &fine.codes[rw * fx..][..fx];
            // SAFETY: chunks own disjoint fine rows.
            let o = unsafe { out.row_mut(rw * fx, fx) };
            for (i, o) in o.iter_mut().enumerate() {
                let [(a, wa), (b, wb)] = mx.prolong[i];
                let v = T::from_f64(wa) * acc[a] + T::from_f64(wb) * acc[b];
                // Not FLUID, or walled in (left out of the hierarchy): no correction.
                let keep = codes[i] != 0 && codes[i] != FLUID_BIT;
                *o += if keep { v } else { T::ZERO };
            }
        }
    });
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
