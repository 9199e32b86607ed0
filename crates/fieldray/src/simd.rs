//! AVX2 + FMA kernels for the renderers: eight samples per call (eight rays
//! of a packet in `render::packet`, eight consecutive samples of one ray in the
//! illumination models), with the corner loads as hardware gathers. Used
//! only after a run-time feature check; results equal the scalar path's up
//! to rounding (FMA).

#![cfg(fieldray_x86)]
#![allow(clippy::missing_safety_doc)]

use crate::grid::{Grid, Scalar};
use std::arch::x86_64::*;

/// Eight lanes of `f32`.
pub type F8 = __m256;

/// Largest number of samples whose indices fit the gathers' `i32` offsets.
pub const MAX_SAMPLES: usize = i32::MAX as usize;

/// Index of each lane's cell, its integer coordinates and its fractions
/// (see `grid::cell_at`).
pub struct Cells {
    pub base: __m256i,
    pub ijk: [__m256i; 3],
    pub ax: F8,
    pub ay: F8,
    pub az: F8,
}

#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn splat(v: f32) -> F8 {
    _mm256_set1_ps(v)
}

#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn to_array(v: F8) -> [f32; 8] {
    let mut out = [0.0f32; 8];
    _mm256_storeu_ps(out.as_mut_ptr(), v);
    out
}

/// Clamp voxel coordinates to the grid and locate their cells. `max`/`min`
/// with the coordinate first return the bound for NaN lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn cells(dims: [usize; 3], off: [usize; 3], ux: F8, uy: F8, uz: F8) -> Cells {
    let [nx, ny, nz] = dims;
    // As `grid::cell_in`: the cell and fractions at the whole grid's
    // coordinates, the index (and `ijk`) in the window from `off`.
    let clamp = |u: F8, o: usize, n: usize| {
        _mm256_min_ps(_mm256_max_ps(u, splat(o as f32)), splat((o + n - 1) as f32))
    };
    let (fx, fy, fz) = (
        clamp(ux, off[0], nx),
        clamp(uy, off[1], ny),
        clamp(uz, off[2], nz),
    );
    let idx = |f: F8, o: usize, n: usize| {
        _mm256_min_epi32(
            _mm256_cvttps_epi32(f),
            _mm256_set1_epi32((o + n) as i32 - 2),
        )
    };
    let (i, j, k) = (
        idx(fx, off[0], nx),
        idx(fy, off[1], ny),
        idx(fz, off[2], nz),
    );
    let local = |v: __m256i, o: usize| _mm256_sub_epi32(v, _mm256_set1_epi32(o as i32));
    let (li, lj, lk) = (local(i, off[0]), local(j, off[1]), local(k, off[2]));
    let base = _mm256_add_epi32(
        _mm256_mullo_epi32(
            _mm256_add_epi32(_mm256_mullo_epi32(lk, _mm256_set1_epi32(ny as i32)), lj),
            _mm256_set1_epi32(nx as i32),
        ),
        li,
    );
    Cells {
        base,
        ijk: [li, lj, lk],
        ax: _mm256_sub_ps(fx, _mm256_cvtepi32_ps(i)),
        ay: _mm256_sub_ps(fy, _mm256_cvtepi32_ps(j)),
        az: _mm256_sub_ps(fz, _mm256_cvtepi32_ps(k)),
    }
}

/// [`grid::prefetch_cell`](crate::grid::prefetch_cell) for the cells in the
/// given lanes of `base`.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn prefetch_lanes<E, const N: usize>(
    data: &[E],
    base: __m256i,
    dims: [usize; 3],
    lanes: [usize; N],
) {
    let ix = to_array_i32(base);
    for l in lanes {
        crate::grid::prefetch_cell(data, ix[l] as usize, dims);
    }
}

/// The macro-cell blocks (of `block³` cells, `mdims` of them) holding the
/// cells `c`: coordinates as floats and row-major indices.
pub struct Blocks {
    pub coord: [F8; 3],
    pub index: __m256i,
}

#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn blocks(c: &Cells, block: usize, mdims: [usize; 3]) -> Blocks {
    // floor((i + ½) / block) is exact in f32 for any cell index and block
    // size below 2^16, unlike i · (1 / block) at multiples of the block.
    let inv = splat(1.0 / block as f32);
    let coord = c.ijk.map(|i| {
        _mm256_floor_ps(_mm256_mul_ps(
            _mm256_add_ps(_mm256_cvtepi32_ps(i), splat(0.5)),
            inv,
        ))
    });
    let [bx, by, bz] = coord.map(|v| _mm256_cvttps_epi32(v));
    let index = _mm256_add_epi32(
        _mm256_mullo_epi32(
            _mm256_add_epi32(
                _mm256_mullo_epi32(bz, _mm256_set1_epi32(mdims[1] as i32)),
                by,
            ),
            _mm256_set1_epi32(mdims[0] as i32),
        ),
        bx,
    );
    Blocks { coord, index }
}

impl Blocks {
    /// `f(index)` per lane, as `f32`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn map_index(&self, f: impl Fn(usize) -> u8) -> F8 {
        let v = to_array_i32(self.index).map(|i| f(i as usize) as f32);
        _mm256_loadu_ps(v.as_ptr())
    }
}

/// The eight lanes of `v`.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn to_array_i32(v: __m256i) -> [i32; 8] {
    let mut out = [0i32; 8];
    _mm256_storeu_si256(out.as_mut_ptr() as *mut __m256i, v);
    out
}

/// `data[idx]` per lane; every index must be in bounds.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn gather_f32(data: &[f32], idx: __m256i) -> F8 {
    _mm256_i32gather_ps::<4>(data.as_ptr(), idx)
}

/// The 32-bit values at `p[i + o]` and `p[i + o + 1]` for each lane's index
/// `i` in `ix`: one 64-bit load per lane and two shuffles, instead of two
/// gathers (faster where gathers are slow, see [`crate::cpu`]). Both must be
/// in bounds.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn pairs64(p: *const i32, ix: &[i32; 8], o: usize) -> (__m256i, __m256i) {
    let q = |l: usize| (p.add(ix[l] as usize + o) as *const i64).read_unaligned();
    // Lanes 0, 1 | 4, 5 and 2, 3 | 6, 7, so the in-lane shuffles keep the order.
    let a = _mm256_castsi256_ps(_mm256_set_epi64x(q(5), q(4), q(1), q(0)));
    let b = _mm256_castsi256_ps(_mm256_set_epi64x(q(7), q(6), q(3), q(2)));
    (
        _mm256_castps_si256(_mm256_shuffle_ps::<0b10_00_10_00>(a, b)),
        _mm256_castps_si256(_mm256_shuffle_ps::<0b11_01_11_01>(a, b)),
    )
}

/// The samples at `base + offset` and at the next index (the cell's two
/// corners along x) in each lane. Both must be in bounds.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn gather_pair<T: Scalar>(data: &[T], base: __m256i, offset: usize) -> (F8, F8) {
    let idx = _mm256_add_epi32(base, _mm256_set1_epi32(offset as i32));
    let p = data.as_ptr();
    match T::BITS {
        32 => {
            // SAFETY: T is f32 and both indices are corners of a cell.
            let g = |i| _mm256_i32gather_ps::<4>(p as *const f32, i);
            (g(idx), g(_mm256_add_epi32(idx, _mm256_set1_epi32(1))))
        }
        16 => {
            // One 32-bit load holds both neighbours (little endian), and
            // reads nothing past the second.
            let v = _mm256_i32gather_epi32::<2>(p as *const i32, idx);
            let lo = _mm256_and_si256(v, _mm256_set1_epi32(0xFFFF));
            (
                _mm256_cvtepi32_ps(lo),
                _mm256_cvtepi32_ps(_mm256_srli_epi32::<16>(v)),
            )
        }
        _ => {
            // The 32 bits ending with the second neighbour (from index 0 at
            // the very start, then shifted): never past the second, and in
            // bounds because a grid has at least 8 samples.
            let back = _mm256_min_epi32(idx, _mm256_set1_epi32(2));
            let v = _mm256_i32gather_epi32::<1>(p as *const i32, _mm256_sub_epi32(idx, back));
            let v = _mm256_srlv_epi32(v, _mm256_slli_epi32::<3>(back));
            let byte = _mm256_set1_epi32(0xFF);
            (
                _mm256_cvtepi32_ps(_mm256_and_si256(v, byte)),
                _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srli_epi32::<8>(v), byte)),
            )
        }
    }
}

/// The eight corners of the cell whose first voxel is `data[b]` (row
/// stride `sy`, plane stride `sz`), lane `cx + 2 cy + 4 cz`: four pairs of
/// neighbours, which four 64-bit loads fetch faster than a gather. All
/// eight must be in bounds.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn corners8(data: &[f32], b: usize, sy: usize, sz: usize) -> F8 {
    let p = data.as_ptr().add(b);
    let pair = |o: usize| _mm_castpd_ps(_mm_load_sd(p.add(o) as *const f64));
    let lo = _mm_movelh_ps(pair(0), pair(sy));
    let hi = _mm_movelh_ps(pair(sz), pair(sz + sy));
    _mm256_set_m128(hi, lo)
}

/// Add `w` to the eight corners of [`corners8`]'s cell.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn add_corners8(data: &mut [f32], b: usize, sy: usize, sz: usize, w: F8) {
    let p = data.as_mut_ptr().add(b);
    let add = |o: usize, v: __m128| {
        let q = p.add(o) as *mut f64;
        let sum = _mm_add_ps(_mm_castpd_ps(_mm_load_sd(q)), v);
        _mm_store_sd(q, _mm_castps_pd(sum));
    };
    let (lo, hi) = (_mm256_castps256_ps128(w), _mm256_extractf128_ps::<1>(w));
    add(0, lo);
    add(sy, _mm_movehl_ps(lo, lo));
    add(sz, hi);
    add(sz + sy, _mm_movehl_ps(hi, hi));
}

/// The sum of the eight lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn sum8(v: F8) -> f32 {
    let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    _mm_cvtss_f32(_mm_add_ss(s, _mm_shuffle_ps::<1>(s, s)))
}

/// `tomo::cell_weights` in eight lanes (lane `cx + 2 cy + 4 cz`): per axis
/// the corner factor is `o + s (e + d t)` with `s = ±1`, `o = 1 or 0`.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn cell_weights8(e: [f32; 3], d: [f32; 3], l: f32) -> F8 {
    cell_weights8_along(e, &RaySlopes8::new(d), l)
}

/// The per-corner slopes `s d` of [`cell_weights8`]'s factors for one ray
/// direction (the part of the weights a ray keeps from cell to cell).
#[derive(Clone, Copy)]
pub struct RaySlopes8 {
    qx: F8,
    qy: F8,
    qz: F8,
    qxy: F8,
}

/// Per axis, the corner factor's sign: +1 for the high corner, −1 for the low.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn corner_sign(a: i32) -> F8 {
    let bit = _mm256_and_si256(
        _mm256_srlv_epi32(
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
            _mm256_set1_epi32(a),
        ),
        _mm256_set1_epi32(1),
    );
    // 1 → +1, 0 → −1
    _mm256_cvtepi32_ps(_mm256_sub_epi32(
        _mm256_add_epi32(bit, bit),
        _mm256_set1_epi32(1),
    ))
}

impl RaySlopes8 {
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn new(d: [f32; 3]) -> Self {
        let (qx, qy, qz) = (
            _mm256_mul_ps(corner_sign(0), splat(d[0])),
            _mm256_mul_ps(corner_sign(1), splat(d[1])),
            _mm256_mul_ps(corner_sign(2), splat(d[2])),
        );
        RaySlopes8 {
            qx,
            qy,
            qz,
            qxy: _mm256_mul_ps(qx, qy),
        }
    }
}

/// [`cell_weights8`] for a ray whose slopes are `q`: the same numbers.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn cell_weights8_along(e: [f32; 3], q: &RaySlopes8, l: f32) -> F8 {
    let one = splat(1.0);
    // o = (1 − s) / 2: 1 for the low corner, 0 for the high one.
    let p = |s: F8, e: f32| {
        _mm256_fmadd_ps(
            s,
            splat(e),
            _mm256_mul_ps(_mm256_sub_ps(one, s), splat(0.5)),
        )
    };
    let (px, py, pz) = (
        p(corner_sign(0), e[0]),
        p(corner_sign(1), e[1]),
        p(corner_sign(2), e[2]),
    );
    let RaySlopes8 { qx, qy, qz, qxy } = *q;
    let pxy = _mm256_mul_ps(px, py);
    let mixed = _mm256_fmadd_ps(qx, py, _mm256_mul_ps(px, qy));
    let c0 = _mm256_mul_ps(pxy, pz);
    let c1 = _mm256_fmadd_ps(mixed, pz, _mm256_mul_ps(pxy, qz));
    let c2 = _mm256_fmadd_ps(mixed, qz, _mm256_mul_ps(qxy, pz));
    let c3 = _mm256_mul_ps(qxy, qz);
    let l8 = splat(l);
    let h = _mm256_fmadd_ps(
        l8,
        _mm256_mul_ps(c3, splat(0.25)),
        _mm256_mul_ps(c2, splat(1.0 / 3.0)),
    );
    let h = _mm256_fmadd_ps(l8, h, _mm256_mul_ps(c1, splat(0.5)));
    _mm256_mul_ps(l8, _mm256_fmadd_ps(l8, h, c0))
}

#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn lerp(a: F8, b: F8, w: F8) -> F8 {
    _mm256_fmadd_ps(w, _mm256_sub_ps(b, a), a)
}

/// Trilinear interpolation in eight lanes. The grid must hold fewer than
/// [`MAX_SAMPLES`] samples. `GATHER`: the corners of float data through
/// hardware gathers, else one 64-bit load per lane and row (`pairs64`);
/// the results are bitwise the same. (8- and 16-bit data always gather both
/// x-neighbours with one 32-bit load per lane: per-lane loads measured no
/// faster for them on the AMD EPYC where they win for floats.)
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn trilinear<T: Scalar, const GATHER: bool>(grid: &Grid<T>, c: &Cells) -> F8 {
    let [nx, ny, _] = grid.dims();
    let (sy, sz) = (nx, nx * ny);
    let d = grid.data();
    if T::BITS == 32 && !GATHER {
        let ix = to_array_i32(c.base);
        let p = d.as_ptr() as *const i32;
        let row = |o: usize| {
            let (a, b) = pairs64(p, &ix, o);
            lerp(_mm256_castsi256_ps(a), _mm256_castsi256_ps(b), c.ax)
        };
        let (c00, c10, c01, c11) = (row(0), row(sy), row(sz), row(sz + sy));
        return lerp(lerp(c00, c10, c.ay), lerp(c01, c11, c.ay), c.az);
    }
    let row = |o: usize| {
        let (a, b) = gather_pair(d, c.base, o);
        lerp(a, b, c.ax)
    };
    let (c00, c10, c01, c11) = (row(0), row(sy), row(sz), row(sz + sy));
    lerp(lerp(c00, c10, c.ay), lerp(c01, c11, c.ay), c.az)
}

/// Linear look-up in a table of `[f32; 4]` entries (entry `i` at scalar
/// `lo + i / scale`), eight lanes: the four channels. Each lane loads its
/// two entries whole and the 8 × 4 results are transposed, which beats eight
/// gathers.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn table(entries: &[[f32; 4]], lo: f32, scale: f32, s: F8) -> [F8; 4] {
    let n = entries.len();
    let f = _mm256_mul_ps(_mm256_sub_ps(s, splat(lo)), splat(scale));
    let f = _mm256_min_ps(_mm256_max_ps(f, _mm256_setzero_ps()), splat((n - 1) as f32));
    let i = _mm256_min_epi32(_mm256_cvttps_epi32(f), _mm256_set1_epi32(n as i32 - 2));
    let w = to_array(_mm256_sub_ps(f, _mm256_cvtepi32_ps(i)));
    let ix = to_array_i32(i);
    let p = entries.as_ptr() as *const f32;
    let mut e = [_mm_setzero_ps(); 8];
    for l in 0..8 {
        // SAFETY: 0 <= ix[l] <= n - 2, so entries ix[l] and ix[l] + 1 exist.
        let a = _mm_loadu_ps(p.add(ix[l] as usize * 4));
        let b = _mm_loadu_ps(p.add(ix[l] as usize * 4 + 4));
        e[l] = _mm_fmadd_ps(_mm_set1_ps(w[l]), _mm_sub_ps(b, a), a);
    }
    let lo4 = transpose4(e[0], e[1], e[2], e[3]);
    let hi4 = transpose4(e[4], e[5], e[6], e[7]);
    [0, 1, 2, 3].map(|ch| _mm256_set_m128(hi4[ch], lo4[ch]))
}

/// Rows `a, b, c, d` of a 4 × 4 matrix → its columns.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn transpose4(a: __m128, b: __m128, c: __m128, d: __m128) -> [__m128; 4] {
    let t0 = _mm_unpacklo_ps(a, b);
    let t1 = _mm_unpacklo_ps(c, d);
    let t2 = _mm_unpackhi_ps(a, b);
    let t3 = _mm_unpackhi_ps(c, d);
    [
        _mm_movelh_ps(t0, t1),
        _mm_movehl_ps(t1, t0),
        _mm_movelh_ps(t2, t3),
        _mm_movehl_ps(t3, t2),
    ]
}

/// Trilinearly interpolated packed normals (`[x, y, z, 0]` as `i8`, one
/// `i32` per voxel) for the cells `c` of a grid of `dims`; divided by 127.
/// `GATHER` as in [`trilinear`].
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn normals<const GATHER: bool>(
    packed: &[[i8; 4]],
    dims: [usize; 3],
    c: &Cells,
) -> [F8; 3] {
    let (sy, sz) = (dims[0], dims[0] * dims[1]);
    let p = packed.as_ptr() as *const i32;
    let (bx, by, bz) = (
        _mm256_sub_ps(splat(1.0), c.ax),
        _mm256_sub_ps(splat(1.0), c.ay),
        _mm256_sub_ps(splat(1.0), c.az),
    );
    let rows = [
        (0, by, bz),
        (sy, c.ay, bz),
        (sz, by, c.az),
        (sz + sy, c.ay, c.az),
    ];
    let ix = if GATHER { [0; 8] } else { to_array_i32(c.base) };
    let mut out = [_mm256_setzero_ps(); 3];
    let mut add = |v: __m256i, w: F8| {
        // Sign-extend byte 0, 1, 2 of each lane (little endian: x, y, z).
        let x = _mm256_srai_epi32::<24>(_mm256_slli_epi32::<24>(v));
        let y = _mm256_srai_epi32::<24>(_mm256_slli_epi32::<16>(v));
        let z = _mm256_srai_epi32::<24>(_mm256_slli_epi32::<8>(v));
        out[0] = _mm256_fmadd_ps(w, _mm256_cvtepi32_ps(x), out[0]);
        out[1] = _mm256_fmadd_ps(w, _mm256_cvtepi32_ps(y), out[1]);
        out[2] = _mm256_fmadd_ps(w, _mm256_cvtepi32_ps(z), out[2]);
    };
    for (o, wy, wz) in rows {
        let (v0, v1) = if GATHER {
            let g = |o: usize| {
                _mm256_i32gather_epi32::<4>(
                    p,
                    _mm256_add_epi32(c.base, _mm256_set1_epi32(o as i32)),
                )
            };
            (g(o), g(o + 1))
        } else {
            pairs64(p, &ix, o)
        };
        let w = _mm256_mul_ps(wy, wz);
        add(v0, _mm256_mul_ps(bx, w));
        add(v1, _mm256_mul_ps(c.ax, w));
    }
    let s = splat(1.0 / 127.0);
    [
        _mm256_mul_ps(out[0], s),
        _mm256_mul_ps(out[1], s),
        _mm256_mul_ps(out[2], s),
    ]
}

/// `|a · b|` for eight 3-vectors `a` and one broadcast vector `b`.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn abs_dot(a: &[F8; 3], b: [f32; 3]) -> F8 {
    let d = _mm256_fmadd_ps(
        a[2],
        splat(b[2]),
        _mm256_fmadd_ps(a[1], splat(b[1]), _mm256_mul_ps(a[0], splat(b[0]))),
    );
    _mm256_andnot_ps(splat(-0.0), d)
}

/// `|a · b|` for eight pairs of 3-vectors.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn abs_dot8(a: &[F8; 3], b: &[F8; 3]) -> F8 {
    let d = _mm256_fmadd_ps(
        a[2],
        b[2],
        _mm256_fmadd_ps(a[1], b[1], _mm256_mul_ps(a[0], b[0])),
    );
    _mm256_andnot_ps(splat(-0.0), d)
}

/// Eight 3-vectors scaled to unit length; zero vectors stay zero (as
/// `V3::normalized`).
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn normalize(v: [F8; 3]) -> [F8; 3] {
    let len2 = _mm256_fmadd_ps(
        v[2],
        v[2],
        _mm256_fmadd_ps(v[1], v[1], _mm256_mul_ps(v[0], v[0])),
    );
    let inv = _mm256_div_ps(splat(1.0), _mm256_sqrt_ps(len2));
    let inv = _mm256_blendv_ps(
        splat(1.0),
        inv,
        _mm256_cmp_ps::<_CMP_GT_OQ>(len2, _mm256_setzero_ps()),
    );
    v.map(|c| _mm256_mul_ps(c, inv))
}

/// Linear look-up in a table of `x^p` sampled on `[0, 1]`.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn pow_table(table: &[f32], x: F8) -> F8 {
    let n = table.len();
    let f = _mm256_mul_ps(
        _mm256_min_ps(_mm256_max_ps(x, _mm256_setzero_ps()), splat(1.0)),
        splat((n - 1) as f32),
    );
    let i = _mm256_min_epi32(_mm256_cvttps_epi32(f), _mm256_set1_epi32(n as i32 - 2));
    let w = _mm256_sub_ps(f, _mm256_cvtepi32_ps(i));
    let a = _mm256_i32gather_ps::<4>(table.as_ptr(), i);
    let b = _mm256_i32gather_ps::<4>(table.as_ptr(), _mm256_add_epi32(i, _mm256_set1_epi32(1)));
    lerp(a, b, w)
}

/// Premultiplied `[r, g, b, α]` (from the step table `lut`) of the eight
/// full segments `k .. k + 8` of the lattice `t_base + k·dt` along `ray_v`
/// (voxel coordinates): the classification part of the ray caster, for the
/// illumination models.
#[target_feature(enable = "avx2,fma")]
pub unsafe fn classify8<T: Scalar>(
    grid: &Grid<T>,
    ray_v: &crate::geometry::Ray,
    t_base: f32,
    dt: f32,
    k: i64,
    lut: &crate::transfer::StepLut,
) -> [[f32; 8]; 4] {
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let t = _mm256_fmadd_ps(
        _mm256_add_ps(splat(k as f32), lanes),
        splat(dt),
        splat(t_base),
    );
    let (o, d) = (ray_v.origin, ray_v.dir);
    let c = cells(
        grid.dims(),
        grid.offset(),
        _mm256_fmadd_ps(t, splat(d.x), splat(o.x)),
        _mm256_fmadd_ps(t, splat(d.y), splat(o.y)),
        _mm256_fmadd_ps(t, splat(d.z), splat(o.z)),
    );
    let (lo, scale, entries) = lut.raw();
    let s = if crate::cpu::fast_gathers() {
        trilinear::<T, true>(grid, &c)
    } else {
        trilinear::<T, false>(grid, &c)
    };
    table(entries, lo, scale, s).map(|v| to_array(v))
}

/// The measured rule behind [`crate::cpu::fast_gathers`]: time the ray
/// packets' two ways of loading cell corners (hardware gathers, or one
/// 64-bit load per lane and row) on a float volume and its normals that fit
/// the L2 cache, best of several rounds, and say whether gathers won.
/// Gathers are fast on recent Intel cores and slow on AMD's before Zen 4; a
/// measurement decides, not the vendor. Takes about a millisecond. The CPU
/// must have AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub unsafe fn gathers_win() -> bool {
    use std::time::Instant;
    let n = 40;
    let data: Vec<f32> = (0..n * n * n).map(|i| ((i * 7919) % 1021) as f32).collect();
    let packed: Vec<[i8; 4]> = (0..n * n * n)
        .map(|i| [(i % 251) as i8, (i % 113) as i8, (i % 61) as i8, 0])
        .collect();
    let g = match Grid::new(&data, [n; 3], [1.0; 3], [0.0; 3]) {
        Ok(g) => g,
        Err(_) => return true,
    };
    // Eight nearby rays marching through the block, as in a packet.
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 0.5, 1.5, 2.5, 3.5);
    let steps: Vec<Cells> = (0..512)
        .map(|k| {
            let t = splat(k as f32 * 0.07);
            cells(
                [n; 3],
                [0; 3],
                _mm256_add_ps(_mm256_add_ps(lanes, splat(3.0)), t),
                _mm256_add_ps(splat(5.0 + (k % 29) as f32), _mm256_mul_ps(t, splat(0.5))),
                _mm256_add_ps(
                    splat(4.0 + (k % 31) as f32),
                    _mm256_mul_ps(lanes, splat(0.3)),
                ),
            )
        })
        .collect();
    let time = |gather: bool| {
        let mut best = f64::INFINITY;
        let mut sink = _mm256_setzero_ps();
        for _ in 0..7 {
            let start = Instant::now();
            for c in &steps {
                let (v, nv) = if gather {
                    (
                        trilinear::<f32, true>(&g, c),
                        normals::<true>(&packed, [n; 3], c),
                    )
                } else {
                    (
                        trilinear::<f32, false>(&g, c),
                        normals::<false>(&packed, [n; 3], c),
                    )
                };
                sink = _mm256_add_ps(sink, _mm256_add_ps(v, nv[0]));
            }
            best = best.min(start.elapsed().as_secs_f64());
        }
        std::hint::black_box(sink);
        best
    };
    let (gathers, rows) = (time(true), time(false));
    gathers < rows
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eight-lane trilinear interpolation equals the scalar one for every
    /// sample type, at the first and last cells (where the 8- and 16-bit
    /// loads come closest to the ends of the data) and in between.
    #[test]
    #[cfg_attr(not(fieldray_host_avx2), ignore = "this CPU has no AVX2 + FMA")]
    fn trilinear_matches_the_scalar_path_for_every_type() {
        let dims = [5, 3, 4];
        let n = dims[0] * dims[1] * dims[2];
        let values: Vec<f32> = (0..n).map(|i| ((i * 37) % 251) as f32).collect();
        let points = [
            [0.0, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [1.7, 0.2, 0.1],
            [4.0, 2.0, 3.0],
            [3.9, 1.99, 2.5],
            [2.5, 1.5, 1.5],
            [3.2, 0.4, 2.9],
            [0.1, 1.9, 3.0],
        ];
        fn check<T: Scalar>(data: &[T], dims: [usize; 3], points: &[[f32; 3]; 8]) {
            let g = Grid::new(data, dims, [1.0; 3], [0.0; 3]).unwrap();
            let lane = |a: usize| {
                let v = points.map(|p| p[a]);
                // SAFETY: the test runs only where the CPU has AVX2 (see build.rs).
                unsafe { _mm256_loadu_ps(v.as_ptr()) }
            };
            let c = unsafe { cells(dims, [0; 3], lane(0), lane(1), lane(2)) };
            let got = unsafe { to_array(trilinear::<T, true>(&g, &c)) };
            let rows = unsafe { to_array(trilinear::<T, false>(&g, &c)) };
            assert_eq!(got.map(f32::to_bits), rows.map(f32::to_bits), "{}", T::NAME);
            for (p, v) in points.iter().zip(got) {
                let want = g.trilinear(crate::geometry::V3::new(p[0], p[1], p[2]));
                assert!(
                    (v - want).abs() <= 1e-3 * want.abs().max(1.0),
                    "{} at {p:?}: {v} vs {want}",
                    T::NAME
                );
            }
        }
        check(&values, dims, &points);
        check(
            &values.iter().map(|&v| v as u8).collect::<Vec<_>>(),
            dims,
            &points,
        );
        check(
            &values
                .iter()
                .map(|&v| (v * 250.0) as u16)
                .collect::<Vec<_>>(),
            dims,
            &points,
        );
    }
}
