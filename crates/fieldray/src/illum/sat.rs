//! Box averages of a voxel field by summed-area tables (Crow 1984; in volume
//! rendering Schlegel et al. [288] and thesis Eq. 4.8).
//!
//! Voxel `(i, j, k)` is taken as constant over the cell `[i − ½, i + ½]³`;
//! the integral from the volume's corner is then multilinear inside each
//! cell, so boxes with fractional corners are integrated exactly and the
//! ambient radius can vary continuously. Space outside the volume
//! contributes nothing.
//!
//! Every box here has the same size at every voxel (a cube of the ambient
//! radius), so the 3D table factorizes into one-dimensional tables along x,
//! then y, then z: three streaming passes that give the same box sums as the
//! eight-corner 3D evaluation, which would read 64 table entries per voxel
//! (about 1 s at 256³ on two cores against 0.1 s). Prefix sums are kept in
//! f64.

use crate::cancel::Cancel;
use crate::Result;
use rayon::prelude::*;

/// Average over the box of half-widths `half` (voxels, per axis) around
/// every voxel: the box integral divided by the full box volume.
pub fn box_average(
    values: &[f32],
    dims: [usize; 3],
    half: [f32; 3],
    cancel: &Cancel,
) -> Result<Vec<f32>> {
    let [nx, ny, nz] = dims;
    assert_eq!(values.len(), nx * ny * nz, "box_average: values and dims");
    let mut a = vec![0.0f32; values.len()];
    let mut b = vec![0.0f32; values.len()];
    let vol = 8.0 * half[0] * half[1] * half[2];
    // (lines, length, lanes): the field seen as [outer][n][inner].
    filter_axis(values, &mut a, ny * nz, nx, 1, half[0], 1.0);
    cancel.check()?;
    filter_axis(&a, &mut b, nz, ny, nx, half[1], 1.0);
    cancel.check()?;
    filter_axis(&b, &mut a, 1, nz, nx * ny, half[2], 1.0 / vol as f64);
    Ok(a)
}

/// Position `u` on the prefix-sum axis of a line of `n` cells: the index of
/// the entry below and the fraction to the next (clamped to the line).
#[inline(always)]
fn at(u: f32, n: usize) -> (usize, f64) {
    let f = (u as f64).clamp(0.0, n as f64);
    let i = (f as usize).min(n - 1);
    (i, f - i as f64)
}

/// One axis: for every line, the integral over `[i − h, i + h]` (voxel
/// coordinates) from the line's prefix sums; `inner` neighbouring lines are
/// processed together so the inner loop runs over contiguous lanes.
/// Outputs are multiplied by `scale`.
fn filter_axis(
    src: &[f32],
    dst: &mut [f32],
    outer: usize,
    n: usize,
    inner: usize,
    h: f32,
    scale: f64,
) {
    // Lanes per task (512 measured faster than 64 at 256³).
    const LANES: usize = 512;
    let block = n * inner;
    // Box ends for output i: prefix coordinates i + ½ ± h, the same weights
    // for every lane.
    let ends: Vec<((usize, f64), (usize, f64))> = (0..n)
        .map(|i| (at(i as f32 + 0.5 - h, n), at(i as f32 + 0.5 + h, n)))
        .collect();
    let chunks = inner.div_ceil(LANES);
    let ptr = SyncPtr(dst.as_mut_ptr());
    (0..outer * chunks).into_par_iter().for_each(|task| {
        let ptr = &ptr;
        let (o, c) = (task / chunks, task % chunks);
        let (l0, l1) = (c * LANES, ((c + 1) * LANES).min(inner));
        let w = l1 - l0;
        let base = o * block;
        // prefix[m][lane] = sum of cells < m.
        let mut prefix = vec![0.0f64; (n + 1) * w];
        for m in 0..n {
            let (done, rest) = prefix.split_at_mut((m + 1) * w);
            let prev = &done[m * w..];
            let row = &src[base + m * inner + l0..][..w];
            for ((p, q), v) in rest[..w].iter_mut().zip(prev).zip(row) {
                *p = q + *v as f64;
            }
        }
        let value = |(i, f): (usize, f64), lane: usize| {
            let lo = prefix[i * w + lane];
            lo + f * (prefix[(i + 1) * w + lane] - lo)
        };
        for (m, &(lo, hi)) in ends.iter().enumerate() {
            // SAFETY: task (o, c) alone writes lanes [l0, l1) of block o.
            let out =
                unsafe { std::slice::from_raw_parts_mut(ptr.0.add(base + m * inner + l0), w) };
            for (lane, o) in out.iter_mut().enumerate() {
                *o = ((value(hi, lane) - value(lo, lane)) * scale) as f32;
            }
        }
    });
}

struct SyncPtr(*mut f32);
// SAFETY: used only for disjoint writes (see filter_axis).
unsafe impl Sync for SyncPtr {}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: overlap of each voxel cell with the box, summed.
    fn brute(v: &[f32], dims: [usize; 3], c: [usize; 3], h: [f32; 3]) -> f64 {
        let w = |i: usize, a: usize| {
            let (lo, hi) = (c[a] as f32 - h[a], c[a] as f32 + h[a]);
            ((i as f32 + 0.5).min(hi) - (i as f32 - 0.5).max(lo)).max(0.0) as f64
        };
        let mut t = 0.0;
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    t += v[(k * dims[1] + j) * dims[0] + i] as f64 * w(i, 0) * w(j, 1) * w(k, 2);
                }
            }
        }
        t
    }

    #[test]
    fn box_averages_equal_brute_force_sums() {
        let dims = [9, 7, 11];
        let v: Vec<f32> = (0..9 * 7 * 11)
            .map(|i| ((i * 37) % 11) as f32 * 0.25)
            .collect();
        for h in [
            [0.5, 0.5, 0.5],
            [1.3, 2.0, 0.8],
            [3.7, 3.7, 3.7],
            [20.0, 1.0, 1.0],
        ] {
            let avg = box_average(&v, dims, h, &Cancel::new()).unwrap();
            let vol = 8.0 * (h[0] * h[1] * h[2]) as f64;
            for c in [[0, 0, 0], [4, 3, 5], [8, 6, 10], [2, 5, 9]] {
                let got = avg[(c[2] * 7 + c[1]) * 9 + c[0]] as f64;
                let want = brute(&v, dims, c, h) / vol;
                assert!(
                    (got - want).abs() < 1e-5 * want.abs().max(1.0),
                    "{h:?} {c:?}: {got} {want}"
                );
            }
        }
    }
}
