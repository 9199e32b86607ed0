//! Eight ray walks in lockstep (AVX2): the cell walk of [`super::walk`]
//! with one ray per lane, stepping without branches.
//!
//! One ray's walk chooses the axis of its next face crossing at every cell;
//! for an oblique ray that sequence is irregular, so a branch on it is
//! mispredicted about once per cell, and each misprediction discards the
//! cell integrals in flight behind it. Here eight rays step together: each
//! lane picks its axis by masks and blends, the same comparisons and the
//! same face formulas as the scalar walk, so every lane visits exactly the
//! cells, entry points and lengths (bit for bit) that [`super::Walker::run`]
//! visits for its ray, in the same order. The visits themselves (the
//! Eq. 7.5 weights and the corner loads) stay per lane.

use super::Walker;
use std::arch::x86_64::*;

/// Walk up to eight rays together: `visit(lane, first voxel index, entry
/// point in cell coordinates, length)` for every cell of every lane, each
/// lane's cells in its walk order.
///
/// # Safety
/// The CPU must have AVX2 and FMA. All walkers must share `first`, `last`,
/// `off` and `stride` (one grid and one z range).
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn walk8(lanes: &[Walker], mut visit: impl FnMut(usize, usize, [f32; 3], f32)) {
    let n = lanes.len().min(8);
    if n == 0 {
        return;
    }
    let g = &lanes[0];
    let lane_f = |f: &dyn Fn(&Walker) -> f32| {
        let mut v = [0.0f32; 8];
        for (j, w) in lanes[..n].iter().enumerate() {
            v[j] = f(w);
        }
        _mm256_loadu_ps(v.as_ptr())
    };
    let lane_i = |f: &dyn Fn(&Walker) -> isize| {
        let mut v = [0i32; 8];
        for (j, w) in lanes[..n].iter().enumerate() {
            v[j] = f(w) as i32;
        }
        _mm256_loadu_si256(v.as_ptr() as *const __m256i)
    };
    let o = [0, 1, 2].map(|a| lane_f(&|w| w.o[a]));
    let d = [0, 1, 2].map(|a| lane_f(&|w| w.d[a]));
    let inv = [0, 1, 2].map(|a| lane_f(&|w| w.inv[a]));
    let mut lo = [0, 1, 2].map(|a| lane_f(&|w| w.lo[a]));
    let mut hi = [0, 1, 2].map(|a| lane_f(&|w| w.hi[a]));
    let mut cell = [0, 1, 2].map(|a| lane_i(&|w| w.cell[a]));
    let step = [0, 1, 2].map(|a| lane_i(&|w| w.step[a]));
    // Per lane: the index change of a step along each axis, and the far
    // face's offset from the cell (1 stepping up, 0 stepping down).
    let jump = [0, 1, 2].map(|a| lane_i(&|w| w.step[a] * w.stride[a]));
    let far = [0, 1, 2].map(|a| lane_i(&|w| (w.step[a] > 0) as isize));
    let mut index = lane_i(&|w| w.index);
    let off = g.off.map(|v| _mm256_set1_epi32(v as i32));
    let first = g.first.map(|v| _mm256_set1_epi32(v as i32));
    let last = g.last.map(|v| _mm256_set1_epi32(v as i32));
    let zero_i = _mm256_setzero_si256();
    let (zero, one) = (_mm256_setzero_ps(), _mm256_set1_ps(1.0));
    let lanes_on: [i32; 8] = std::array::from_fn(|j| if j < n { -1 } else { 0 });
    let mut active = _mm256_loadu_si256(lanes_on.as_ptr() as *const __m256i);
    let (mut idx, mut ex, mut ey, mut ez, mut len) = (
        [0i32; 8],
        [0.0f32; 8],
        [0.0f32; 8],
        [0.0f32; 8],
        [0.0f32; 8],
    );
    loop {
        let t_in = _mm256_max_ps(_mm256_max_ps(lo[0], lo[1]), lo[2]);
        let t_out = _mm256_min_ps(_mm256_min_ps(hi[0], hi[1]), hi[2]);
        let valid = _mm256_and_ps(
            _mm256_castsi256_ps(active),
            _mm256_cmp_ps::<_CMP_GT_OQ>(t_out, t_in),
        );
        let mut bits = _mm256_movemask_ps(valid) as u32;
        if bits != 0 {
            // (o + d t) − corner, as the scalar walk evaluates it: no FMA.
            let e = |a: usize| {
                let p = _mm256_add_ps(o[a], _mm256_mul_ps(d[a], t_in));
                let c = _mm256_cvtepi32_ps(_mm256_add_epi32(cell[a], off[a]));
                _mm256_min_ps(_mm256_max_ps(_mm256_sub_ps(p, c), zero), one)
            };
            _mm256_storeu_ps(ex.as_mut_ptr(), e(0));
            _mm256_storeu_ps(ey.as_mut_ptr(), e(1));
            _mm256_storeu_ps(ez.as_mut_ptr(), e(2));
            _mm256_storeu_ps(len.as_mut_ptr(), _mm256_sub_ps(t_out, t_in));
            _mm256_storeu_si256(idx.as_mut_ptr() as *mut __m256i, index);
            while bits != 0 {
                let j = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                visit(j, idx[j] as usize, [ex[j], ey[j], ez[j]], len[j]);
            }
        }
        // The nearest face per lane (ties: lowest axis first).
        let le = |a: F, b: F| _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LE_OQ>(a, b));
        let m0 = _mm256_and_si256(le(hi[0], hi[1]), le(hi[0], hi[2]));
        let m1 = _mm256_andnot_si256(m0, le(hi[1], hi[2]));
        let m2 = _mm256_andnot_si256(_mm256_or_si256(m0, m1), _mm256_set1_epi32(-1));
        let mut dead = zero_i;
        for (a, m) in [m0, m1, m2].into_iter().enumerate() {
            let c = _mm256_add_epi32(cell[a], step[a]);
            let out = _mm256_or_si256(
                _mm256_cmpeq_epi32(step[a], zero_i),
                _mm256_or_si256(
                    _mm256_cmpgt_epi32(first[a], c),
                    _mm256_cmpgt_epi32(c, last[a]),
                ),
            );
            dead = _mm256_or_si256(dead, _mm256_and_si256(m, out));
            cell[a] = _mm256_blendv_epi8(cell[a], c, m);
            index = _mm256_add_epi32(index, _mm256_and_si256(m, jump[a]));
            let mf = _mm256_castsi256_ps(m);
            let face = _mm256_mul_ps(
                _mm256_sub_ps(
                    _mm256_cvtepi32_ps(_mm256_add_epi32(_mm256_add_epi32(c, far[a]), off[a])),
                    o[a],
                ),
                inv[a],
            );
            lo[a] = _mm256_blendv_ps(lo[a], hi[a], mf);
            hi[a] = _mm256_blendv_ps(hi[a], face, mf);
        }
        active = _mm256_andnot_si256(dead, active);
        if _mm256_testz_si256(active, active) != 0 {
            return;
        }
    }
}

type F = __m256;
