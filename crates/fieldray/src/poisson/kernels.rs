//! Matrix-free stencil kernels over rows of the grid.
//!
//! A row is the run of `nx` cells at fixed `(y, z)`. Kernels split the rows
//! into fixed chunks (so reductions are summed in the same order for any
//! thread count) and evaluate stencils with per-row neighbour offsets whose
//! weight is zero where the neighbour lies outside the grid: the inner loop
//! has no branches. Every kernel takes its row range, so a slab decomposition
//! can process inner and boundary planes separately.

use super::domain::{Domain, Tables};
use super::Real;
use rayon::prelude::*;
use std::ops::Range;

/// Cells per parallel chunk: large enough to amortize scheduling, small
/// enough to balance two to sixteen threads.
const CHUNK_CELLS: usize = 1 << 15;

/// A slice shared between tasks that write disjoint cells (and, for
/// red–black sweeps, read cells of the other colour only).
#[derive(Clone, Copy)]
pub(crate) struct Shared<T> {
    ptr: *mut T,
    len: usize,
}
// SAFETY: every user writes a set of cells no other task reads or writes
// concurrently (disjoint row chunks, or one colour of a red–black sweep).
unsafe impl<T: Send> Send for Shared<T> {}
unsafe impl<T: Send> Sync for Shared<T> {}

impl<T: Copy> Shared<T> {
    pub fn new(s: &mut [T]) -> Self {
        Self {
            ptr: s.as_mut_ptr(),
            len: s.len(),
        }
    }
    /// # Safety
    /// `i < len`, and no other task writes cell `i` concurrently.
    #[inline(always)]
    pub unsafe fn get(&self, i: usize) -> T {
        debug_assert!(i < self.len);
        *self.ptr.add(i)
    }
    /// # Safety
    /// `i < len`, and no other task reads or writes cell `i` concurrently.
    #[inline(always)]
    pub unsafe fn set(&self, i: usize, v: T) {
        debug_assert!(i < self.len);
        *self.ptr.add(i) = v;
    }
}

/// A read-only full-grid vector indexed without bounds checks: it is only
/// built for slices of the domain's length, and the kernels index it with
/// cell indices and their in-grid neighbours (offsets are zero where a
/// neighbour would leave the grid), so every index is in range.
#[derive(Clone, Copy)]
pub(crate) struct Cells<'a, T>(&'a [T]);

impl<'a, T: Copy> Cells<'a, T> {
    #[inline(always)]
    pub fn new(s: &'a [T], dom: &Domain) -> Self {
        assert_eq!(
            s.len(),
            dom.len(),
            "vector length must equal the number of cells"
        );
        Cells(s)
    }
    #[inline(always)]
    pub fn at(self, i: usize) -> T {
        debug_assert!(i < self.0.len());
        // SAFETY: see the type's documentation.
        unsafe { *self.0.get_unchecked(i) }
    }
}

/// Neighbour offsets and weights of one row (zero weight, zero offset where
/// the neighbour row does not exist).
#[derive(Clone, Copy)]
pub(crate) struct RowGeo<T> {
    pub base: usize,
    pub y: usize,
    pub z: usize,
    pub oym: usize,
    pub oyp: usize,
    pub ozm: usize,
    pub ozp: usize,
    pub wym: T,
    pub wyp: T,
    pub wzm: T,
    pub wzp: T,
}

impl<T: Real> RowGeo<T> {
    #[inline(always)]
    pub fn new(dom: &Domain, tb: &Tables<T>, row: usize) -> Self {
        let [nx, ny, nz] = dom.dims;
        let (y, z) = (row % ny, row / ny);
        let sz = nx * ny;
        let pick = |cond: bool, off: usize, w: T| if cond { (off, w) } else { (0, T::ZERO) };
        let (oym, wym) = pick(y > 0, nx, tb.a[1]);
        let (oyp, wyp) = pick(y + 1 < ny, nx, tb.a[1]);
        let (ozm, wzm) = pick(z > 0, sz, tb.a[2]);
        let (ozp, wzp) = pick(z + 1 < nz, sz, tb.a[2]);
        RowGeo {
            base: row * nx,
            y,
            z,
            oym,
            oyp,
            ozm,
            ozp,
            wym,
            wyp,
            wzm,
            wzp,
        }
    }
}

/// x-neighbour offsets and weights of one cell.
#[derive(Clone, Copy)]
pub(crate) struct XGeo<T> {
    pub oxm: usize,
    pub oxp: usize,
    pub wxm: T,
    pub wxp: T,
}

/// Call `f(i, xgeo)` for every cell of a row; the interior loop sees
/// constant weights, so it compiles without branches.
#[inline(always)]
pub(crate) fn row_cells<T: Real>(nx: usize, a: T, mut f: impl FnMut(usize, XGeo<T>)) {
    let z = T::ZERO;
    if nx == 1 {
        f(
            0,
            XGeo {
                oxm: 0,
                oxp: 0,
                wxm: z,
                wxp: z,
            },
        );
        return;
    }
    f(
        0,
        XGeo {
            oxm: 0,
            oxp: 1,
            wxm: z,
            wxp: a,
        },
    );
    let mid = XGeo {
        oxm: 1,
        oxp: 1,
        wxm: a,
        wxp: a,
    };
    for i in 1..nx - 1 {
        f(i, mid);
    }
    f(
        nx - 1,
        XGeo {
            oxm: 1,
            oxp: 0,
            wxm: a,
            wxp: z,
        },
    );
}

/// `(A v)_c` for `v_j = val(j)`.
#[inline(always)]
pub(crate) fn a_at<T: Real>(
    tb: &Tables<T>,
    codes: Cells<u8>,
    c: usize,
    r: &RowGeo<T>,
    x: XGeo<T>,
    val: &impl Fn(usize) -> T,
) -> T {
    let k = codes.at(c) as usize;
    let s = x.wxm * val(c - x.oxm)
        + x.wxp * val(c + x.oxp)
        + r.wym * val(c - r.oym)
        + r.wyp * val(c + r.oyp)
        + r.wzm * val(c - r.ozm)
        + r.wzp * val(c + r.ozp);
    tb.diag[k] * val(c) - tb.mask[k] * s
}

/// `(M⁻¹ v)_c` for the incomplete Poisson preconditioner in its symmetric
/// form: `m_ij = a_ij / A_jj` for a lower neighbour j, `a_ij / A_ii` for an
/// upper one, `m_ii = 1 + Σ_lower (a_ij / A_jj)²` (Eqs. 8.44–8.48).
#[inline(always)]
pub(crate) fn ip_at<T: Real>(
    tb: &Tables<T>,
    codes: Cells<u8>,
    c: usize,
    r: &RowGeo<T>,
    x: XGeo<T>,
    val: &impl Fn(usize) -> T,
) -> T {
    let k = codes.at(c) as usize;
    let mx = x.wxm * tb.inv[codes.at(c - x.oxm) as usize];
    let my = r.wym * tb.inv[codes.at(c - r.oym) as usize];
    let mz = r.wzm * tb.inv[codes.at(c - r.ozm) as usize];
    let mii = T::ONE + mx * mx + my * my + mz * mz;
    let up = x.wxp * val(c + x.oxp) + r.wyp * val(c + r.oyp) + r.wzp * val(c + r.ozp);
    let lo = mx * val(c - x.oxm) + my * val(c - r.oym) + mz * val(c - r.ozm);
    tb.mask[k] * (mii * val(c) + lo + tb.inv[k] * up)
}

/// Number of rows of the domain.
#[inline]
pub(crate) fn n_rows(dom: &Domain) -> usize {
    dom.dims[1] * dom.dims[2]
}

/// Run `f` on fixed chunks of `rows` in parallel; results in chunk order.
pub(crate) fn par_rows<R: Send>(
    dom: &Domain,
    rows: Range<usize>,
    f: impl Fn(Range<usize>) -> R + Sync,
) -> Vec<R> {
    let per = (CHUNK_CELLS / dom.dims[0].max(1)).max(1);
    let n = rows.len().div_ceil(per);
    (0..n)
        .into_par_iter()
        .map(|k| {
            let lo = rows.start + k * per;
            f(lo..(lo + per).min(rows.end))
        })
        .collect()
}

fn sum2(parts: Vec<(f64, f64)>) -> (f64, f64) {
    parts
        .into_iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y))
}

/// `out = A v` on all rows.
pub fn apply<T: Real>(dom: &Domain, v: &[T], out: &mut [T]) {
    apply_rows(dom, 0..n_rows(dom), v, out)
}

/// `out = A v` on `rows` only (the rest of `out` is untouched).
pub fn apply_rows<T: Real>(dom: &Domain, rows: Range<usize>, v: &[T], out: &mut [T]) {
    assert!(v.len() == dom.len() && out.len() == dom.len());
    let tb = dom.tables::<T>();
    let (codes, nx) = (Cells::new(&dom.codes, dom), dom.dims[0]);
    let o = Shared::new(out);
    let v = Cells::new(v, dom);
    let val = |j: usize| v.at(j);
    par_rows(dom, rows, |rr| {
        for row in rr {
            let g = RowGeo::new(dom, &tb, row);
            row_cells(nx, tb.a[0], |i, x| {
                let c = g.base + i;
                // SAFETY: chunks own disjoint rows of `out`.
                unsafe { o.set(c, a_at(&tb, codes, c, &g, x, &val)) }
            });
        }
    });
}

/// `r = b − A x` and `‖r‖`, in f64 whatever the working precision.
pub fn true_residual<T: Real>(dom: &Domain, b: &[f64], x: &[T]) -> (Vec<f64>, f64) {
    let tb = dom.tables::<f64>();
    let (codes, nx) = (Cells::new(&dom.codes, dom), dom.dims[0]);
    let mut r = vec![0.0; dom.len()];
    let o = Shared::new(&mut r);
    let (x, b) = (Cells::new(x, dom), Cells::new(b, dom));
    let val = |j: usize| x.at(j).to_f64();
    let parts = par_rows(dom, 0..n_rows(dom), |rr| {
        let mut s = 0.0;
        for row in rr {
            let g = RowGeo::new(dom, &tb, row);
            row_cells(nx, tb.a[0], |i, xg| {
                let c = g.base + i;
                let v =
                    tb.mask[codes.at(c) as usize] * (b.at(c) - a_at(&tb, codes, c, &g, xg, &val));
                s += v * v;
                // SAFETY: chunks own disjoint rows.
                unsafe { o.set(c, v) }
            });
        }
        s
    });
    let n = parts.iter().sum::<f64>().sqrt();
    (r, n)
}

/// `r = b − A x` in the working precision (multigrid levels); zero at cells
/// without neighbours, which the multigrid hierarchy leaves out.
pub(crate) fn residual<T: Real>(dom: &Domain, b: &[T], x: &[T], r: &mut [T]) {
    let tb = dom.tables::<T>();
    let (codes, nx) = (Cells::new(&dom.codes, dom), dom.dims[0]);
    let o = Shared::new(r);
    let (x, b) = (Cells::new(x, dom), Cells::new(b, dom));
    let val = |j: usize| x.at(j);
    par_rows(dom, 0..n_rows(dom), |rr| {
        for row in rr {
            let g = RowGeo::new(dom, &tb, row);
            row_cells(nx, tb.a[0], |i, xg| {
                let c = g.base + i;
                let v = tb.coupled[codes.at(c) as usize]
                    * (b.at(c) - a_at(&tb, codes, c, &g, xg, &val));
                // SAFETY: chunks own disjoint rows.
                unsafe { o.set(c, v) }
            });
        }
    });
}

/// Deterministic parallel dot product, accumulated in f64.
pub fn dot<T: Real>(a: &[T], b: &[T]) -> f64 {
    a.par_chunks(CHUNK_CELLS)
        .zip(b.par_chunks(CHUNK_CELLS))
        .map(|(x, y)| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (*p * *q).to_f64())
                .sum::<f64>()
        })
        .collect::<Vec<_>>()
        .iter()
        .sum()
}

/// PCG pass 1 (Algorithm 8.1, lines 14 and 7–8 fused): `d' = h + β d`,
/// `t = A d'`, returns `d'·t`. The stencil reads `h + β d` on the fly, so the
/// new direction never has to be re-read.
pub fn direction_matvec<T: Real>(
    dom: &Domain,
    h: &[T],
    d: &[T],
    beta: T,
    d_new: &mut [T],
    t: &mut [T],
) -> f64 {
    let tb = dom.tables::<T>();
    let (codes, nx) = (Cells::new(&dom.codes, dom), dom.dims[0]);
    let (od, ot) = (Shared::new(d_new), Shared::new(t));
    let (h, d) = (Cells::new(h, dom), Cells::new(d, dom));
    let val = |j: usize| h.at(j) + beta * d.at(j);
    let parts = par_rows(dom, 0..n_rows(dom), |rr| {
        let mut s = 0.0;
        for row in rr {
            let g = RowGeo::new(dom, &tb, row);
            row_cells(nx, tb.a[0], |i, x| {
                let c = g.base + i;
                let dc = val(c);
                let tc = a_at(&tb, codes, c, &g, x, &val);
                s += (dc * tc).to_f64();
                // SAFETY: chunks own disjoint rows.
                unsafe {
                    od.set(c, dc);
                    ot.set(c, tc);
                }
            });
        }
        s
    });
    parts.iter().sum()
}

/// How a preconditioner can be evaluated inside the residual update pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fused {
    Identity,
    Jacobi,
    IncompletePoisson,
}

/// PCG pass 2 (lines 9–12 fused): `x += α d`, `r' = r − α t`, `h = M⁻¹ r'`
/// with `M⁻¹` a pointwise or 7-point stencil evaluated on `r − α t` on the
/// fly; returns `(r'·h, r'·r')`.
#[allow(clippy::too_many_arguments)]
pub fn update_fused<T: Real>(
    dom: &Domain,
    kind: Fused,
    alpha: T,
    d: &[T],
    t: &[T],
    x: &mut [T],
    r: &[T],
    r_new: &mut [T],
    h: &mut [T],
) -> (f64, f64) {
    let tb = dom.tables::<T>();
    let (codes, nx) = (Cells::new(&dom.codes, dom), dom.dims[0]);
    let (ox, or, oh) = (Shared::new(x), Shared::new(r_new), Shared::new(h));
    let (r, t, d) = (Cells::new(r, dom), Cells::new(t, dom), Cells::new(d, dom));
    let val = |j: usize| r.at(j) - alpha * t.at(j);
    let parts = par_rows(dom, 0..n_rows(dom), |rr| {
        let (mut rh, mut r2) = (0.0, 0.0);
        for row in rr {
            let g = RowGeo::new(dom, &tb, row);
            row_cells(nx, tb.a[0], |i, xg| {
                let c = g.base + i;
                let rc = val(c);
                let hc = match kind {
                    Fused::Identity => rc,
                    Fused::Jacobi => tb.inv[codes.at(c) as usize] * rc,
                    Fused::IncompletePoisson => ip_at(&tb, codes, c, &g, xg, &val),
                };
                rh += (rc * hc).to_f64();
                r2 += (rc * rc).to_f64();
                // SAFETY: chunks own disjoint rows; `x` is read only at `c`.
                unsafe {
                    ox.set(c, ox.get(c) + alpha * d.at(c));
                    or.set(c, rc);
                    oh.set(c, hc);
                }
            });
        }
        (rh, r2)
    });
    sum2(parts)
}

/// PCG pass 2 without a fusable preconditioner: `x += α d`, `r' = r − α t`;
/// returns `r'·r'`.
pub fn update<T: Real>(
    dom: &Domain,
    alpha: T,
    d: &[T],
    t: &[T],
    x: &mut [T],
    r: &[T],
    r_new: &mut [T],
) -> f64 {
    let (ox, or) = (Shared::new(x), Shared::new(r_new));
    let nx = dom.dims[0];
    let (r, t, d) = (Cells::new(r, dom), Cells::new(t, dom), Cells::new(d, dom));
    let parts = par_rows(dom, 0..n_rows(dom), |rr| {
        let mut r2 = 0.0;
        for c in rr.start * nx..rr.end * nx {
            let rc = r.at(c) - alpha * t.at(c);
            r2 += (rc * rc).to_f64();
            // SAFETY: chunks own disjoint rows.
            unsafe {
                ox.set(c, ox.get(c) + alpha * d.at(c));
                or.set(c, rc);
            }
        }
        r2
    });
    parts.iter().sum()
}

/// `h = M⁻¹ r` for a stencil preconditioner, outside the solver.
pub fn apply_fused<T: Real>(dom: &Domain, kind: Fused, r: &[T], h: &mut [T]) {
    let tb = dom.tables::<T>();
    let (codes, nx) = (Cells::new(&dom.codes, dom), dom.dims[0]);
    let oh = Shared::new(h);
    let r = Cells::new(r, dom);
    let val = |j: usize| r.at(j);
    par_rows(dom, 0..n_rows(dom), |rr| {
        for row in rr {
            let g = RowGeo::new(dom, &tb, row);
            row_cells(nx, tb.a[0], |i, xg| {
                let c = g.base + i;
                let hc = match kind {
                    Fused::Identity => tb.mask[codes.at(c) as usize] * r.at(c),
                    Fused::Jacobi => tb.inv[codes.at(c) as usize] * r.at(c),
                    Fused::IncompletePoisson => ip_at(&tb, codes, c, &g, xg, &val),
                };
                // SAFETY: chunks own disjoint rows.
                unsafe { oh.set(c, hc) }
            });
        }
    });
}

/// One red–black Gauss–Seidel half sweep over the cells with
/// `(x + y + z) % 2 == colour`: `x_c = (b_c + Σ a_cj x_j) / A_cc`.
pub(crate) fn gs_colour<T: Real>(dom: &Domain, b: &[T], x: &mut [T], colour: usize) {
    let tb = dom.tables::<T>();
    let (codes, nx) = (Cells::new(&dom.codes, dom), dom.dims[0]);
    let ox = Shared::new(x);
    let b = Cells::new(b, dom);
    // SAFETY: cells of one colour are never neighbours, so each task reads
    // only cells no task writes during this half sweep.
    let val = |j: usize| unsafe { ox.get(j) };
    par_rows(dom, 0..n_rows(dom), |rr| {
        for row in rr {
            let g = RowGeo::new(dom, &tb, row);
            let first = (colour + g.y + g.z) % 2;
            let mut i = first;
            while i < nx {
                let c = g.base + i;
                let k = codes.at(c) as usize;
                if k != 0 {
                    let xg = XGeo {
                        oxm: (i > 0) as usize,
                        oxp: (i + 1 < nx) as usize,
                        wxm: if i > 0 { tb.a[0] } else { T::ZERO },
                        wxp: if i + 1 < nx { tb.a[0] } else { T::ZERO },
                    };
                    let s = xg.wxm * val(c - xg.oxm)
                        + xg.wxp * val(c + xg.oxp)
                        + g.wym * val(c - g.oym)
                        + g.wyp * val(c + g.oyp)
                        + g.wzm * val(c - g.ozm)
                        + g.wzp * val(c + g.ozp);
                    // SAFETY: see above.
                    unsafe { ox.set(c, (b.at(c) + s) * tb.inv[k]) }
                }
                i += 2;
            }
        }
    });
}
