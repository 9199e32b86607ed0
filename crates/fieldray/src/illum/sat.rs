//! Three-dimensional summed-area tables (Crow 1984; volumetric use after
//! Schlegel et al. [288]): the integral of a voxel field over any axis-aligned
//! box in eight reads.
//!
//! Voxel `(i, j, k)` is taken as constant over the cell `[i − ½, i + ½]³`.
//! Then the integral from the volume's corner to a point is *multilinear*
//! inside each cell, so trilinear interpolation of the table gives exact
//! integrals over boxes with fractional corners, and the ambient radius can
//! vary continuously. Space outside the volume contributes nothing.
//! Sums are kept in f64: a 256³ field of values near 1 sums to 1.7e7, where
//! f32 would keep only whole units.

use rayon::prelude::*;

#[derive(Debug, Clone)]
pub struct Sat3 {
    /// Padded: `(nx + 1) × (ny + 1) × (nz + 1)`, entry `(i, j, k)` = sum of
    /// the voxels below `i, j, k` along each axis.
    table: Vec<f64>,
    dims: [usize; 3],
}

impl Sat3 {
    /// `values` in x-fastest order over `dims`.
    pub fn new(values: &[f32], dims: [usize; 3]) -> Self {
        let [nx, ny, nz] = dims;
        assert_eq!(values.len(), nx * ny * nz, "Sat3::new: values and dims");
        let (px, py) = (nx + 1, ny + 1);
        let plane = px * py;
        let mut table = vec![0.0f64; plane * (nz + 1)];
        // Rows (x prefix) and then columns (y prefix) inside each z plane,
        // planes in parallel; then the z prefix across planes, in parallel
        // over the plane's entries.
        table[plane..]
            .par_chunks_mut(plane)
            .enumerate()
            .for_each(|(k, out)| {
                for j in 0..ny {
                    let src = &values[(k * ny + j) * nx..][..nx];
                    let mut run = 0.0f64;
                    let row = &mut out[(j + 1) * px..][..px];
                    for (o, v) in row[1..].iter_mut().zip(src) {
                        run += *v as f64;
                        *o = run;
                    }
                }
                for j in 1..py {
                    let (prev, cur) = out.split_at_mut(j * px);
                    let prev = &prev[(j - 1) * px..];
                    for (c, p) in cur[..px].iter_mut().zip(prev) {
                        *c += *p;
                    }
                }
            });
        const CHUNK: usize = 4096;
        let columns: Vec<usize> = (0..plane).step_by(CHUNK).collect();
        let ptr = SyncPtr(table.as_mut_ptr());
        columns.par_iter().for_each(|&c0| {
            let c1 = (c0 + CHUNK).min(plane);
            let p = &ptr;
            for k in 1..=nz {
                for c in c0..c1 {
                    // SAFETY: each task owns columns [c0, c1) of every plane.
                    unsafe {
                        *p.0.add(k * plane + c) += *p.0.add((k - 1) * plane + c);
                    }
                }
            }
        });
        Self { table, dims }
    }

    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// The table's bytes (for memory reports).
    pub fn bytes(&self) -> usize {
        self.table.len() * 8
    }

    /// Integral from the volume's lower corner to `u` (voxel coordinates,
    /// clamped to the volume).
    #[inline(always)]
    fn corner(&self, u: [f32; 3]) -> f64 {
        let [nx, ny, nz] = self.dims;
        let (px, py) = (nx + 1, ny + 1);
        let mut idx = [0usize; 3];
        let mut w = [0.0f64; 3];
        for a in 0..3 {
            let n = self.dims[a];
            let f = (u[a] as f64 + 0.5).clamp(0.0, n as f64);
            let i = (f as usize).min(n - 1);
            idx[a] = i;
            w[a] = f - i as f64;
        }
        let _ = nz;
        let at = |i: usize, j: usize, k: usize| self.table[(k * py + j) * px + i];
        let [i, j, k] = idx;
        let lerp = |a: f64, b: f64, t: f64| a + t * (b - a);
        let c00 = lerp(at(i, j, k), at(i + 1, j, k), w[0]);
        let c10 = lerp(at(i, j + 1, k), at(i + 1, j + 1, k), w[0]);
        let c01 = lerp(at(i, j, k + 1), at(i + 1, j, k + 1), w[0]);
        let c11 = lerp(at(i, j + 1, k + 1), at(i + 1, j + 1, k + 1), w[0]);
        lerp(lerp(c00, c10, w[1]), lerp(c01, c11, w[1]), w[2])
    }

    /// Integral (in voxel volumes) over the box `[lo, hi]` in voxel
    /// coordinates; the part outside the volume counts as zero.
    #[inline(always)]
    pub fn box_sum(&self, lo: [f32; 3], hi: [f32; 3]) -> f64 {
        let c = |x: bool, y: bool, z: bool| {
            self.corner([
                if x { hi[0] } else { lo[0] },
                if y { hi[1] } else { lo[1] },
                if z { hi[2] } else { lo[2] },
            ])
        };
        c(true, true, true) - c(false, true, true) - c(true, false, true) - c(true, true, false)
            + c(false, false, true)
            + c(false, true, false)
            + c(true, false, false)
            - c(false, false, false)
    }
}

struct SyncPtr(*mut f64);
// SAFETY: used only for disjoint writes (see Sat3::new).
unsafe impl Sync for SyncPtr {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_boxes_are_brute_force_sums() {
        let dims = [7, 5, 6];
        let v: Vec<f32> = (0..7 * 5 * 6).map(|i| ((i * 37) % 11) as f32).collect();
        let s = Sat3::new(&v, dims);
        let brute = |lo: [usize; 3], hi: [usize; 3]| {
            let mut t = 0.0f64;
            for k in lo[2]..hi[2] {
                for j in lo[1]..hi[1] {
                    for i in lo[0]..hi[0] {
                        t += v[(k * 5 + j) * 7 + i] as f64;
                    }
                }
            }
            t
        };
        for (lo, hi) in [
            ([0, 0, 0], [7, 5, 6]),
            ([2, 1, 3], [5, 4, 6]),
            ([3, 3, 3], [4, 4, 4]),
        ] {
            let f = |a: [usize; 3]| a.map(|x| x as f32 - 0.5);
            let got = s.box_sum(f(lo), f(hi));
            assert!((got - brute(lo, hi)).abs() < 1e-9, "{lo:?} {hi:?}");
        }
        // Half a voxel of a unit field.
        let one = Sat3::new(&[1.0; 8], [2, 2, 2]);
        assert!((one.box_sum([-0.5, -0.5, -0.5], [0.0, 1.5, 1.5]) - 2.0).abs() < 1e-12);
        // Outside counts as zero.
        assert!((one.box_sum([-9.0; 3], [9.0; 3]) - 8.0).abs() < 1e-12);
    }
}
