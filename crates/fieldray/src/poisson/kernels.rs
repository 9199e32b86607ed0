//! Matrix-free stencil kernels over rows of the grid.
//!
//! A row is the run of `nx` cells at fixed `(y, z)`. Kernels split the rows
//! into fixed chunks (so reductions are summed in the same order for any
//! thread count; large planes in y-blocks swept along z, for the cache) and
//! evaluate stencils with per-row neighbour offsets whose weight is zero
//! where the neighbour lies outside the grid: the inner loop has no branches.
//! Every kernel is a function of one row; the operator also takes a row range
//! (`apply_rows`), so a slab decomposition can process inner and boundary
//! planes separately (the fused PCG passes still take the whole slab).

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
    pub(crate) len: usize,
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
    /// The base pointer, for kernels that read and write one array in place.
    #[inline(always)]
    pub fn as_ptr(&self) -> *mut T {
        self.ptr
    }
    /// # Safety
    /// The range is in bounds and no other task touches it concurrently.
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn row_mut(&self, start: usize, len: usize) -> &mut [T] {
        debug_assert!(start + len <= self.len);
        std::slice::from_raw_parts_mut(self.ptr.add(start), len)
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
    /// Wrap a slice a kernel entry point already checked.
    #[inline(always)]
    fn checked(s: &'a [T]) -> Self {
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
    /// The code shared by the interior cells of this row and of its lower
    /// neighbour rows, when they all share one (the fast path).
    pub uniform: Option<usize>,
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
            uniform: dom.uniform_code(row),
        }
    }
}

/// x-neighbour offsets and weights of one cell, and its code when the
/// row's fast path knows it (so the tables are read once per row).
#[derive(Clone, Copy)]
pub(crate) struct XGeo<T> {
    pub oxm: usize,
    pub oxp: usize,
    pub wxm: T,
    pub wxp: T,
    pub code: Option<usize>,
}

/// Run `$body` for every cell `$i` of a row with its [`XGeo`] `$x`. Interior
/// cells see constant weights and, in uniform rows, a constant code: that
/// loop compiles to straight vector code without gathers or branches. A
/// macro rather than a closure so the body is always inlined.
macro_rules! row_cells {
    ($nx:expr, $a:expr, $uniform:expr, |$i:ident, $x:ident| $body:block) => {{
        let (nx, a) = ($nx, $a);
        let z = a - a; // zero of the working type
        let geo = |oxm, oxp, wxm, wxp, code| XGeo {
            oxm,
            oxp,
            wxm,
            wxp,
            code,
        };
        if nx == 1 {
            let ($i, $x) = (0usize, geo(0, 0, z, z, None));
            $body
        } else {
            {
                let ($i, $x) = (0usize, geo(0, 1, z, a, None));
                $body
            }
            match $uniform {
                Some(k) if nx > 3 => {
                    // Cell 1's x- neighbour is cell 0, outside the uniform interior.
                    {
                        let ($i, $x) = (1usize, geo(1, 1, a, a, None));
                        $body
                    }
                    let mid = geo(1, 1, a, a, Some(k));
                    for $i in 2..nx - 1 {
                        let $x = mid;
                        $body
                    }
                }
                _ => {
                    let mid = geo(1, 1, a, a, None);
                    for $i in 1..nx - 1 {
                        let $x = mid;
                        $body
                    }
                }
            }
            let ($i, $x) = (nx - 1, geo(1, 0, a, z, None));
            $body
        }
    }};
}

/// Dot product of two row slices, in four f64 lanes (vectorizes; fixed order).
#[inline(always)]
pub(crate) fn dot_row<T: Real>(a: &[T], b: &[T]) -> f64 {
    let n4 = a.len() / 4 * 4;
    let mut acc = [0.0f64; 4];
    for (x, y) in a[..n4].chunks_exact(4).zip(b[..n4].chunks_exact(4)) {
        for k in 0..4 {
            acc[k] += (x[k] * y[k]).to_f64();
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in n4..a.len() {
        s += (a[i] * b[i]).to_f64();
    }
    s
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
    let k = x.code.unwrap_or_else(|| codes.at(c) as usize);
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
    let (k, kx, ky, kz) = match x.code {
        Some(k) => (k, k, k, k),
        None => (
            codes.at(c) as usize,
            codes.at(c - x.oxm) as usize,
            codes.at(c - r.oym) as usize,
            codes.at(c - r.ozm) as usize,
        ),
    };
    let mx = x.wxm * tb.inv[kx];
    let my = r.wym * tb.inv[ky];
    let mz = r.wzm * tb.inv[kz];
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

/// A chunk of rows: z-planes `z..z_end` of the y-range `y0..y1` (y
/// fastest), or, for grids with small planes, a run of consecutive rows.
#[derive(Clone, Debug)]
pub(crate) struct RowBlock {
    run: Range<usize>,
    y0: usize,
    y1: usize,
    y: usize,
    z: usize,
    z_end: usize,
    ny: usize,
}

impl Iterator for RowBlock {
    type Item = usize;
    #[inline]
    fn next(&mut self) -> Option<usize> {
        if let Some(r) = self.run.next() {
            return Some(r);
        }
        if self.z >= self.z_end || self.y0 >= self.y1 {
            return None;
        }
        let row = self.z * self.ny + self.y;
        self.y += 1;
        if self.y == self.y1 {
            self.y = self.y0;
            self.z += 1;
        }
        Some(row)
    }
}

/// Planes larger than this many cells are swept in y-blocks along z, so the
/// stencil's three planes of each input stay in a core's L2 cache.
const BLOCK_PLANE_CELLS: usize = 1 << 13;

/// Run `f` on fixed chunks of `rows` in parallel; results in chunk order
/// (the chunks depend only on the grid, so reductions do not depend on the
/// thread count).
pub(crate) fn par_rows<R: Send>(
    dom: &Domain,
    rows: Range<usize>,
    f: impl Fn(RowBlock) -> R + Sync,
) -> Vec<R> {
    let [nx, ny, nz] = dom.dims;
    let whole = rows.start == 0 && rows.end == ny * nz;
    if whole && nz > 1 && nx * ny > BLOCK_PLANE_CELLS {
        let by = (BLOCK_PLANE_CELLS / nx).clamp(1, ny);
        let bz = (CHUNK_CELLS * 8 / (by * nx)).clamp(1, nz);
        let (ky, kz) = (ny.div_ceil(by), nz.div_ceil(bz));
        return (0..ky * kz)
            .into_par_iter()
            .map(|k| {
                let (y0, z0) = ((k % ky) * by, (k / ky) * bz);
                f(RowBlock {
                    run: 0..0,
                    y0,
                    y1: (y0 + by).min(ny),
                    y: y0,
                    z: z0,
                    z_end: (z0 + bz).min(nz),
                    ny,
                })
            })
            .collect();
    }
    let per = (CHUNK_CELLS / nx.max(1)).max(1);
    let n = rows.len().div_ceil(per);
    (0..n)
        .into_par_iter()
        .map(|k| {
            let lo = rows.start + k * per;
            f(RowBlock {
                run: lo..(lo + per).min(rows.end),
                y0: 0,
                y1: 0,
                y: 0,
                z: 0,
                z_end: 0,
                ny,
            })
        })
        .collect()
}

fn sum2(parts: Vec<(f64, f64)>) -> (f64, f64) {
    parts
        .into_iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y))
}

/// Define `$best(args)`: calls the row kernel `$plain` compiled for AVX2 +
/// FMA where the CPU has them (the kernel is inlined into a function with
/// those target features, so its loops are vectorized 4 × f64 wide), else
/// the baseline build. `FIELDRAY_SIMD=baseline` forces the latter.
macro_rules! best_of {
    (fn $best:ident <$($g:ident),*> ($($a:ident : $t:ty),* $(,)?) -> $r:ty = $plain:ident) => {
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn $best<$($g: Real),*>($($a: $t),*) -> $r {
            #[cfg(fieldray_x86)]
            {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn wide<$($g: Real),*>($($a: $t),*) -> $r {
                    $plain($($a),*)
                }
                if crate::cpu::avx2() {
                    // SAFETY: the CPU has AVX2 and FMA (checked at run time).
                    return unsafe { wide($($a),*) };
                }
            }
            $plain($($a),*)
        }
    };
}

best_of!(fn apply_row_best<T>(tb: &Tables<T>, codes: &[u8], g: &RowGeo<T>, v: &[T],
                               out: &mut [T]) -> () = apply_row);
best_of!(fn residual_row_best<T, U>(tb: &Tables<U>, keep: &[U; 256], codes: &[u8],
                                     g: &RowGeo<U>, b: &[U], x: &[T], out: &mut [U])
                                     -> f64 = residual_row);
best_of!(fn direction_row_best<T>(tb: &Tables<T>, codes: &[u8], g: &RowGeo<T>, h: &[T],
                                   d: &[T], beta: T, dn: &mut [T], t: &mut [T])
                                   -> f64 = direction_row);
// One update kernel per preconditioner kind, so each loop is compiled with
// its stencil known (a run-time `match` inside it blocks vectorization).
macro_rules! update_row_for {
    ($name:ident, $best:ident, $kind:expr) => {
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn $name<T: Real>(
            tb: &Tables<T>,
            codes: &[u8],
            g: &RowGeo<T>,
            alpha: T,
            d: &[T],
            t: &[T],
            r: &[T],
            x: &mut [T],
            rn: &mut [T],
            h: &mut [T],
        ) -> (f64, f64) {
            update_row($kind, tb, codes, g, alpha, d, t, r, x, rn, h)
        }
        best_of!(fn $best<T>(tb: &Tables<T>, codes: &[u8], g: &RowGeo<T>, alpha: T,
                             d: &[T], t: &[T], r: &[T], x: &mut [T], rn: &mut [T],
                             h: &mut [T]) -> (f64, f64) = $name);
    };
}
update_row_for!(
    update_row_identity,
    update_row_identity_best,
    Fused::Identity
);
update_row_for!(update_row_jacobi, update_row_jacobi_best, Fused::Jacobi);
update_row_for!(update_row_ip, update_row_ip_best, Fused::IncompletePoisson);
best_of!(fn precondition_row_best<T>(kind: Fused, tb: &Tables<T>, codes: &[u8],
                                      g: &RowGeo<T>, r: &[T], h: &mut [T])
                                      -> () = precondition_row);

/// `out = A v` on all rows.
pub fn apply<T: Real>(dom: &Domain, v: &[T], out: &mut [T]) {
    apply_rows(dom, 0..n_rows(dom), v, out)
}

// Row kernels. Each takes its inputs as whole-grid slices and its outputs as
// the row's own `&mut` slices: as function parameters they carry no-alias
// information into the inlined loop, which then vectorizes. (Going through
// the `Shared` pointers directly makes the compiler reload every captured
// pointer after every store.)

#[inline(always)]
fn apply_row<T: Real>(tb: &Tables<T>, codes: &[u8], g: &RowGeo<T>, v: &[T], out: &mut [T]) {
    let nx = out.len();
    let (codes, v) = (Cells::checked(codes), Cells::checked(v));
    let val = |j: usize| v.at(j);
    row_cells!(nx, tb.a[0], g.uniform, |i, x| {
        out[i] = a_at(tb, codes, g.base + i, g, x, &val);
    });
}

/// `out = A v` on `rows` only (the rest of `out` is untouched).
pub fn apply_rows<T: Real>(dom: &Domain, rows: Range<usize>, v: &[T], out: &mut [T]) {
    let tb = &dom.tables::<T>();
    let codes = Cells::new(&dom.codes, dom).0;
    let v = Cells::new(v, dom).0;
    let o = Shared::new(out);
    assert_eq!(o.len, dom.len());
    let nx = dom.dims[0];
    par_rows(dom, rows, |rr| {
        for row in rr {
            let g = RowGeo::new(dom, tb, row);
            // SAFETY: chunks own disjoint rows of `out`.
            apply_row_best(tb, codes, &g, v, unsafe { o.row_mut(g.base, nx) });
        }
    });
}

#[inline(always)]
fn residual_row<T: Real, U: Real>(
    tb: &Tables<U>,
    keep: &[U; 256],
    codes: &[u8],
    g: &RowGeo<U>,
    b: &[U],
    x: &[T],
    out: &mut [U],
) -> f64 {
    let nx = out.len();
    let (codes, b, x) = (Cells::checked(codes), Cells::checked(b), Cells::checked(x));
    let val = |j: usize| U::from_f64(x.at(j).to_f64());
    row_cells!(nx, tb.a[0], g.uniform, |i, xg| {
        let c = g.base + i;
        let k = xg.code.unwrap_or_else(|| codes.at(c) as usize);
        out[i] = keep[k] * (b.at(c) - a_at(tb, codes, c, g, xg, &val));
    });
    dot_row(out, out)
}

/// [`residual_row`] with a per-cell diagonal addition (coarse levels).
#[allow(clippy::too_many_arguments)]
fn residual_row_extra<U: Real>(
    tb: &Tables<U>,
    keep: &[U; 256],
    codes: &[u8],
    g: &RowGeo<U>,
    b: &[U],
    x: &[U],
    extra: &[f64],
    out: &mut [U],
) -> f64 {
    let nx = out.len();
    let (codes, b, xs) = (Cells::checked(codes), Cells::checked(b), Cells::checked(x));
    let val = |j: usize| xs.at(j);
    row_cells!(nx, tb.a[0], None, |i, xg| {
        let c = g.base + i;
        let k = codes.at(c) as usize;
        let ax = a_at(tb, codes, c, g, xg, &val) + U::from_f64(extra[c]) * xs.at(c);
        out[i] = keep[k] * (b.at(c) - ax);
    });
    dot_row(out, out)
}

/// `r = b − A x` (zero at non-FLUID cells; at walled-in cells too when
/// `coupled_only`) into `r`; returns `‖r‖²` in f64.
fn residual_into<T: Real, U: Real>(
    dom: &Domain,
    rows: Range<usize>,
    b: &[U],
    x: &[T],
    r: &mut [U],
    coupled_only: bool,
) -> f64 {
    let tb = &dom.tables::<U>();
    let codes = Cells::new(&dom.codes, dom).0;
    let (x, b) = (Cells::new(x, dom).0, Cells::new(b, dom).0);
    let o = Shared::new(r);
    assert_eq!(o.len, dom.len());
    let keep = if coupled_only { &tb.coupled } else { &tb.mask };
    let nx = dom.dims[0];
    let parts = par_rows(dom, rows, |rr| {
        let mut s = 0.0;
        for row in rr {
            let g = RowGeo::new(dom, tb, row);
            // SAFETY: chunks own disjoint rows.
            s += residual_row_best(tb, keep, codes, &g, b, x, unsafe { o.row_mut(g.base, nx) });
        }
        s
    });
    parts.iter().sum()
}

/// `r = b − A x` and `‖r‖`, in f64 whatever the working precision.
pub fn true_residual<T: Real>(dom: &Domain, b: &[f64], x: &[T]) -> (Vec<f64>, f64) {
    let mut r = vec![0.0; dom.len()];
    let n2 = residual_into(dom, 0..n_rows(dom), b, x, &mut r, false);
    (r, n2.sqrt())
}

/// `r = b − A x` in the working precision (multigrid levels); zero at cells
/// without neighbours, which the multigrid hierarchy leaves out.
pub(crate) fn residual<T: Real>(dom: &Domain, b: &[T], x: &[T], r: &mut [T]) {
    residual_rows(dom, 0..n_rows(dom), b, x, r)
}

/// [`residual`] on `rows` only (the rest of `r` is untouched).
pub fn residual_rows<T: Real>(dom: &Domain, rows: Range<usize>, b: &[T], x: &[T], r: &mut [T]) {
    let Some(extra) = &dom.extra_diag else {
        residual_into(dom, rows, b, x, r, true);
        return;
    };
    let tb = &dom.tables::<T>();
    let codes = Cells::new(&dom.codes, dom).0;
    let (x, b) = (Cells::new(x, dom).0, Cells::new(b, dom).0);
    let o = Shared::new(r);
    assert_eq!(o.len, dom.len());
    let nx = dom.dims[0];
    par_rows(dom, rows, |rr| {
        for row in rr {
            let g = RowGeo::new(dom, tb, row);
            // SAFETY: chunks own disjoint rows.
            let out = unsafe { o.row_mut(g.base, nx) };
            residual_row_extra(tb, &tb.coupled, codes, &g, b, x, extra, out);
        }
    });
}

/// Deterministic parallel dot product, accumulated in f64.
pub fn dot<T: Real>(a: &[T], b: &[T]) -> f64 {
    a.par_chunks(CHUNK_CELLS)
        .zip(b.par_chunks(CHUNK_CELLS))
        .map(|(x, y)| dot_row(x, y))
        .collect::<Vec<_>>()
        .iter()
        .sum()
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn direction_row<T: Real>(
    tb: &Tables<T>,
    codes: &[u8],
    g: &RowGeo<T>,
    h: &[T],
    d: &[T],
    beta: T,
    dn: &mut [T],
    t: &mut [T],
) -> f64 {
    let nx = dn.len();
    assert_eq!(t.len(), nx);
    let (codes, h, d) = (Cells::checked(codes), Cells::checked(h), Cells::checked(d));
    let val = |j: usize| h.at(j) + beta * d.at(j);
    row_cells!(nx, tb.a[0], g.uniform, |i, x| {
        let c = g.base + i;
        dn[i] = val(c);
        t[i] = a_at(tb, codes, c, g, x, &val);
    });
    dot_row(dn, t)
}

/// PCG pass 1 (Algorithm 8.1, lines 14 and 7–8 fused): `d' = h + β d`,
/// `t = A d'`, returns `d'·t`. The stencil reads `h + β d` on the fly, so
/// rows can be processed in any order without a separate update pass.
pub fn direction_matvec<T: Real>(
    dom: &Domain,
    h: &[T],
    d: &[T],
    beta: T,
    d_new: &mut [T],
    t: &mut [T],
) -> f64 {
    direction_matvec_rows(dom, 0..n_rows(dom), h, d, beta, d_new, t, None)
}

/// [`direction_matvec`] on `rows` only (row = `z · ny + y`): one slab's
/// interior or boundary planes under a z-slab decomposition. With
/// `row_dots` (one per row of `rows`) each row's `d'·t` is written there,
/// so a caller can sum them in an order that does not depend on how the
/// rows were split between calls.
#[allow(clippy::too_many_arguments)]
pub fn direction_matvec_rows<T: Real>(
    dom: &Domain,
    rows: Range<usize>,
    h: &[T],
    d: &[T],
    beta: T,
    d_new: &mut [T],
    t: &mut [T],
    row_dots: Option<&mut [f64]>,
) -> f64 {
    let first = rows.start;
    let dots = row_dots.map(|r| {
        assert_eq!(r.len(), rows.len());
        Shared::new(r)
    });
    let tb = &dom.tables::<T>();
    let codes = Cells::new(&dom.codes, dom).0;
    let (od, ot) = (Shared::new(d_new), Shared::new(t));
    assert!(od.len == dom.len() && ot.len == dom.len());
    let (h, d) = (Cells::new(h, dom).0, Cells::new(d, dom).0);
    let nx = dom.dims[0];
    let parts = par_rows(dom, rows, |rr| {
        let mut s = 0.0;
        for row in rr {
            let g = RowGeo::new(dom, tb, row);
            // SAFETY: chunks own disjoint rows.
            let (dn, tn) = unsafe { (od.row_mut(g.base, nx), ot.row_mut(g.base, nx)) };
            let v = direction_row_best(tb, codes, &g, h, d, beta, dn, tn);
            if let Some(o) = &dots {
                // SAFETY: one entry per row, rows disjoint between chunks.
                unsafe { o.row_mut(row - first, 1)[0] = v };
            }
            s += v;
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

#[inline(always)]
fn fused_at<T: Real>(
    kind: Fused,
    tb: &Tables<T>,
    codes: Cells<u8>,
    c: usize,
    g: &RowGeo<T>,
    xg: XGeo<T>,
    val: &impl Fn(usize) -> T,
) -> T {
    let k = || xg.code.unwrap_or_else(|| codes.at(c) as usize);
    match kind {
        Fused::Identity => tb.mask[k()] * val(c),
        Fused::Jacobi => tb.inv[k()] * val(c),
        Fused::IncompletePoisson => ip_at(tb, codes, c, g, xg, val),
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn update_row<T: Real>(
    kind: Fused,
    tb: &Tables<T>,
    codes: &[u8],
    g: &RowGeo<T>,
    alpha: T,
    d: &[T],
    t: &[T],
    r: &[T],
    x: &mut [T],
    rn: &mut [T],
    h: &mut [T],
) -> (f64, f64) {
    let nx = x.len();
    assert!(rn.len() == nx && h.len() == nx);
    let codes = Cells::checked(codes);
    let (d, t, r) = (Cells::checked(d), Cells::checked(t), Cells::checked(r));
    let val = |j: usize| r.at(j) - alpha * t.at(j);
    row_cells!(nx, tb.a[0], g.uniform, |i, xg| {
        let c = g.base + i;
        x[i] += alpha * d.at(c);
        rn[i] = val(c);
        h[i] = fused_at(kind, tb, codes, c, g, xg, &val);
    });
    (dot_row(rn, h), dot_row(rn, rn))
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
    update_fused_rows(dom, 0..n_rows(dom), kind, alpha, d, t, x, r, r_new, h, None)
}

/// [`update_fused`] on `rows` only (see [`direction_matvec_rows`]);
/// `row_dots` gets each row's `(r'·h, r'·r')`, two per row.
#[allow(clippy::too_many_arguments)]
pub fn update_fused_rows<T: Real>(
    dom: &Domain,
    rows: Range<usize>,
    kind: Fused,
    alpha: T,
    d: &[T],
    t: &[T],
    x: &mut [T],
    r: &[T],
    r_new: &mut [T],
    h: &mut [T],
    row_dots: Option<&mut [f64]>,
) -> (f64, f64) {
    let first = rows.start;
    let dots = row_dots.map(|o| {
        assert_eq!(o.len(), 2 * rows.len());
        Shared::new(o)
    });
    let tb = &dom.tables::<T>();
    let codes = Cells::new(&dom.codes, dom).0;
    let (ox, or, oh) = (Shared::new(x), Shared::new(r_new), Shared::new(h));
    assert!([&ox, &or, &oh].iter().all(|o| o.len == dom.len()));
    let (r, t, d) = (
        Cells::new(r, dom).0,
        Cells::new(t, dom).0,
        Cells::new(d, dom).0,
    );
    let nx = dom.dims[0];
    let parts = par_rows(dom, rows, |rr| {
        let (mut rh, mut r2) = (0.0, 0.0);
        for row in rr {
            let g = RowGeo::new(dom, tb, row);
            // SAFETY: chunks own disjoint rows.
            let (xr, rn, hr) = unsafe {
                (
                    ox.row_mut(g.base, nx),
                    or.row_mut(g.base, nx),
                    oh.row_mut(g.base, nx),
                )
            };
            let (a, b) = match kind {
                Fused::Identity => {
                    update_row_identity_best(tb, codes, &g, alpha, d, t, r, xr, rn, hr)
                }
                Fused::Jacobi => update_row_jacobi_best(tb, codes, &g, alpha, d, t, r, xr, rn, hr),
                Fused::IncompletePoisson => {
                    update_row_ip_best(tb, codes, &g, alpha, d, t, r, xr, rn, hr)
                }
            };
            if let Some(o) = &dots {
                // SAFETY: two entries per row, rows disjoint between chunks.
                unsafe { o.row_mut(2 * (row - first), 2).copy_from_slice(&[a, b]) };
            }
            rh += a;
            r2 += b;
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
    #[inline(always)]
    fn chunk<T: Real>(alpha: T, d: &[T], t: &[T], r: &[T], x: &mut [T], rn: &mut [T]) -> f64 {
        for i in 0..x.len() {
            x[i] += alpha * d[i];
            rn[i] = r[i] - alpha * t[i];
        }
        dot_row(rn, rn)
    }
    let (ox, or) = (Shared::new(x), Shared::new(r_new));
    assert!(ox.len == dom.len() && or.len == dom.len());
    let nx = dom.dims[0];
    let per = (CHUNK_CELLS / nx.max(1)).max(1);
    let rows = n_rows(dom);
    let parts: Vec<f64> = (0..rows.div_ceil(per))
        .into_par_iter()
        .map(|k| {
            let (lo, hi) = (k * per * nx, ((k + 1) * per).min(rows) * nx);
            // SAFETY: chunks own disjoint rows.
            let (xr, rn) = unsafe { (ox.row_mut(lo, hi - lo), or.row_mut(lo, hi - lo)) };
            chunk(alpha, &d[lo..hi], &t[lo..hi], &r[lo..hi], xr, rn)
        })
        .collect();
    parts.iter().sum()
}

#[inline(always)]
fn precondition_row<T: Real>(
    kind: Fused,
    tb: &Tables<T>,
    codes: &[u8],
    g: &RowGeo<T>,
    r: &[T],
    h: &mut [T],
) {
    let nx = h.len();
    let (codes, r) = (Cells::checked(codes), Cells::checked(r));
    let val = |j: usize| r.at(j);
    row_cells!(nx, tb.a[0], g.uniform, |i, xg| {
        h[i] = fused_at(kind, tb, codes, g.base + i, g, xg, &val);
    });
}

/// `h = M⁻¹ r` for a stencil preconditioner, outside the solver.
pub fn apply_fused<T: Real>(dom: &Domain, kind: Fused, r: &[T], h: &mut [T]) {
    apply_fused_rows(dom, 0..n_rows(dom), kind, r, h)
}

/// [`apply_fused`] on `rows` only (the rest of `h` untouched).
pub fn apply_fused_rows<T: Real>(
    dom: &Domain,
    rows: Range<usize>,
    kind: Fused,
    r: &[T],
    h: &mut [T],
) {
    let tb = &dom.tables::<T>();
    let codes = Cells::new(&dom.codes, dom).0;
    let oh = Shared::new(h);
    assert_eq!(oh.len, dom.len());
    let r = Cells::new(r, dom).0;
    let nx = dom.dims[0];
    par_rows(dom, rows, |rr| {
        for row in rr {
            let g = RowGeo::new(dom, tb, row);
            // SAFETY: chunks own disjoint rows.
            precondition_row_best(kind, tb, codes, &g, r, unsafe { oh.row_mut(g.base, nx) });
        }
    });
}

/// One red–black Gauss–Seidel half sweep over the cells with
/// `(x + y + z) % 2 == colour`: `x_c = (b_c + Σ a_cj x_j) / A_cc`.
pub(crate) fn gs_colour<T: Real>(dom: &Domain, b: &[T], x: &mut [T], colour: usize) {
    gs_colour_rows(dom, 0..n_rows(dom), b, x, colour)
}

/// [`gs_colour`] on `rows` only (a slab's owned rows; the other rows of `x`
/// are read as they are).
pub fn gs_colour_rows<T: Real>(
    dom: &Domain,
    rows: Range<usize>,
    b: &[T],
    x: &mut [T],
    colour: usize,
) {
    let tb = &dom.tables::<T>();
    let codes = Cells::new(&dom.codes, dom).0;
    let b = Cells::new(b, dom).0;
    let ox = Shared::new(x);
    assert_eq!(ox.len, dom.len());
    let nx = dom.dims[0];
    par_rows(dom, rows, |rr| {
        let ptr = ox.as_ptr();
        for r in rr {
            let g = RowGeo::new(dom, tb, r);
            // SAFETY: cells of one colour are never neighbours, so each
            // task reads only cells no task writes during this half sweep.
            unsafe { gs_row(tb, codes, &g, b, ptr, nx, colour, dom.extra_diag.as_deref()) }
        }
    });
}

/// Two half sweeps, colour `first` then the other, in one pass over memory:
/// the second colour trails the first by one plane plus one row, so each of
/// its cells sees final first-colour neighbours. The result equals
/// `gs_colour(first)` followed by `gs_colour(1 - first)` exactly (cells of a
/// colour do not interact), for any chunking and thread count.
pub(crate) fn gs_pair<T: Real>(dom: &Domain, b: &[T], x: &mut [T], first: usize) {
    let [nx, ny, nz] = dom.dims;
    let rows = n_rows(dom);
    let lag = if nz > 1 { ny + 1 } else { 2 };
    let per = rows
        .div_ceil(rayon::current_num_threads().max(1))
        .max(4 * lag);
    if rows < 4 * lag {
        gs_colour(dom, b, x, first);
        gs_colour(dom, b, x, 1 - first);
        return;
    }
    let second = 1 - first;
    let tb = &dom.tables::<T>();
    let codes = Cells::new(&dom.codes, dom).0;
    let b = Cells::new(b, dom).0;
    let ox = Shared::new(x);
    assert_eq!(ox.len, dom.len());
    let chunks: Vec<(usize, usize)> = (0..rows.div_ceil(per))
        .map(|k| (k * per, ((k + 1) * per).min(rows)))
        .collect();
    let run = |r: usize, colour: usize| {
        let g = RowGeo::new(dom, tb, r);
        // SAFETY: see the phase comments below.
        unsafe {
            gs_row(
                tb,
                codes,
                &g,
                b,
                ox.as_ptr(),
                nx,
                colour,
                dom.extra_diag.as_deref(),
            )
        }
    };
    // Phase 1: per chunk, the first colour on every row and the second on
    // rows at least `lag` inside the chunk. A second-colour row q reads
    // first-colour rows within q ± ny, all in this chunk and final; a
    // first-colour row reads second-colour rows no task has updated yet.
    chunks.par_iter().for_each(|&(lo, hi)| {
        for r in lo..hi {
            run(r, first);
            if r >= lo + 2 * lag {
                run(r - lag, second);
            }
        }
    });
    // Phase 2: the second colour on the rows near chunk edges (the first
    // colour is final everywhere now).
    chunks.par_iter().for_each(|&(lo, hi)| {
        let head = lo..(lo + lag).min(hi);
        let tail = (hi.saturating_sub(lag)).max(lo + lag)..hi;
        for q in head.chain(tail) {
            run(q, second);
        }
    });
}

/// # Safety
/// `x` points at the whole grid; no other task writes this row's cells
/// of `colour` or reads them (they neighbour only the other colour).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn gs_row<T: Real>(
    tb: &Tables<T>,
    codes: &[u8],
    g: &RowGeo<T>,
    b: &[T],
    x: *mut T,
    nx: usize,
    colour: usize,
    extra: Option<&[f64]>,
) {
    /// # Safety
    /// As for `row`; `c` and its in-grid neighbours are in bounds.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn cell<T: Real>(
        x: *mut T,
        b: T,
        inv: T,
        c: usize,
        g: &RowGeo<T>,
        wxm: T,
        wxp: T,
        oxm: usize,
        oxp: usize,
    ) {
        let val = |j: usize| *x.add(j);
        let s = wxm * val(c - oxm)
            + wxp * val(c + oxp)
            + g.wym * val(c - g.oym)
            + g.wyp * val(c + g.oyp)
            + g.wzm * val(c - g.ozm)
            + g.wzp * val(c + g.ozp);
        *x.add(c) = (b + s) * inv;
    }
    let (codes, b) = (Cells::checked(codes), Cells::checked(b));
    let a = tb.a[0];
    let edge = |i: usize| {
        let c = g.base + i;
        let k = codes.at(c) as usize;
        if k != 0 {
            let (oxm, wxm) = if i > 0 { (1, a) } else { (0, T::ZERO) };
            let (oxp, wxp) = if i + 1 < nx { (1, a) } else { (0, T::ZERO) };
            cell(x, b.at(c), tb.inv[k], c, g, wxm, wxp, oxm, oxp);
        }
    };
    let first = (colour + g.y + g.z) % 2;
    if let Some(extra) = extra {
        // Coarse level with Dirichlet scaling: per-cell diagonals.
        let mut i = first;
        while i < nx {
            let c = g.base + i;
            let k = codes.at(c) as usize;
            let d = tb.diag[k].to_f64() + extra[c];
            if k != 0 && d > 0.0 {
                let (oxm, wxm) = if i > 0 { (1, a) } else { (0, T::ZERO) };
                let (oxp, wxp) = if i + 1 < nx { (1, a) } else { (0, T::ZERO) };
                cell(x, b.at(c), T::from_f64(1.0 / d), c, g, wxm, wxp, oxm, oxp);
            }
            i += 2;
        }
        return;
    }
    match g.uniform {
        // Interior of a uniform row: no type tests, constant weights.
        Some(k) if nx > 4 && k != 0 => {
            let inv = tb.inv[k];
            let mut i = first;
            while i < 2 {
                edge(i);
                i += 2;
            }
            while i < nx - 1 {
                let c = g.base + i;
                cell(x, b.at(c), inv, c, g, a, a, 1, 1);
                i += 2;
            }
            if i == nx - 1 {
                edge(i);
            }
        }
        _ => {
            let mut i = first;
            while i < nx {
                edge(i);
                i += 2;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poisson::domain::{Outside, FLUID, SOLID};
    use crate::rng::uniform;

    #[test]
    fn fused_pair_equals_two_half_sweeps() {
        for (dims, planar) in [([10, 6, 40], false), ([13, 90, 1], true)] {
            let n: usize = dims.iter().product();
            let types: Vec<i8> = (0..n)
                .map(|i| {
                    if uniform(4, i as u64) < 0.85 {
                        FLUID
                    } else {
                        SOLID
                    }
                })
                .collect();
            let dom = Domain::new(&types, dims, planar, [1.0, 0.8, 1.2], Outside::Air).unwrap();
            let b: Vec<f64> = (0..n).map(|i| uniform(5, i as u64) as f64).collect();
            let x0: Vec<f64> = (0..n)
                .map(|i| {
                    if types[i] == FLUID {
                        uniform(6, i as u64) as f64
                    } else {
                        0.0
                    }
                })
                .collect();
            for threads in [1, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                pool.install(|| {
                    for first in [0, 1] {
                        let mut a = x0.clone();
                        gs_colour(&dom, &b, &mut a, first);
                        gs_colour(&dom, &b, &mut a, 1 - first);
                        let mut p = x0.clone();
                        gs_pair(&dom, &b, &mut p, first);
                        assert_eq!(a, p, "dims {dims:?}, {threads} threads, first {first}");
                    }
                });
            }
        }
    }
}
