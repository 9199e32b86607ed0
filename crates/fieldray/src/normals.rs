//! Precomputed gradient directions for shading (thesis ch. 2.3.2, gradient
//! shading [187]): central differences in world units at every voxel
//! (one-sided at the borders), normalized and quantized to `i8`, and
//! trilinearly interpolated at a sample. Four bytes per voxel replace six
//! trilinear look-ups per shaded sample.

use crate::geometry::V3;
use crate::grid::{cell_in, prefetch_cell, Grid, Scalar};
use rayon::prelude::*;

#[derive(Debug, Clone)]
pub struct NormalVolume {
    dims: [usize; 3],
    /// Unit gradient × 127 per voxel (x, y, z, unused); zero where flat.
    data: Vec<[i8; 4]>,
}

impl NormalVolume {
    pub fn new<T: Scalar>(grid: &Grid<T>) -> Self {
        let [nx, ny, nz] = grid.dims();
        let sp = grid.spacing();
        let (lo, hi) = grid.min_max();
        // Differences below this (relative to the data range per voxel) are flat.
        let flat = 1e-6 * (hi - lo).max(f32::MIN_POSITIVE);
        let diff = |n: usize, i: usize, f: &dyn Fn(usize) -> f32| -> f32 {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (f(b) - f(a)) / (b - a) as f32
        };
        let mut data: Vec<[i8; 4]> = crate::memory::zeroed(nx * ny * nz);
        data.par_chunks_mut(nx * ny)
            .enumerate()
            .for_each(|(k, plane)| {
                for j in 0..ny {
                    for i in 0..nx {
                        let g = V3::new(
                            diff(nx, i, &|x| grid.at(x, j, k)),
                            diff(ny, j, &|y| grid.at(i, y, k)),
                            diff(nz, k, &|z| grid.at(i, j, z)),
                        );
                        if g.x.abs().max(g.y.abs()).max(g.z.abs()) <= flat {
                            continue;
                        }
                        let n = g.div_elem(sp).normalized() * 127.0;
                        plane[j * nx + i] =
                            [n.x.round() as i8, n.y.round() as i8, n.z.round() as i8, 0];
                    }
                }
            });
        Self {
            dims: [nx, ny, nz],
            data,
        }
    }

    /// Cache hint for the corners around `u` (see [`Grid::prefetch`]).
    #[inline(always)]
    pub fn prefetch(&self, u: V3, off: [usize; 3]) {
        let (b, _) = cell_in(self.dims, off, u.x, u.y, u.z);
        prefetch_cell(&self.data, b, self.dims);
    }

    /// Interpolated (not renormalized) direction at voxel coordinates `u`
    /// (of the whole grid, for a window from `off`: see [`Grid::within`]);
    /// near zero where the field is flat.
    #[inline(always)]
    pub fn sample(&self, u: V3, off: [usize; 3]) -> V3 {
        let (b, [ax, ay, az]) = cell_in(self.dims, off, u.x, u.y, u.z);
        let (sy, sz) = (self.dims[0], self.dims[0] * self.dims[1]);
        // The cell's corners are in bounds (see `cell_at`); one check covers all.
        let d = &self.data[b..=b + sz + sy + 1];
        let (bx, by, bz) = (1.0 - ax, 1.0 - ay, 1.0 - az);
        let w = [
            bx * by * bz,
            ax * by * bz,
            bx * ay * bz,
            ax * ay * bz,
            bx * by * az,
            ax * by * az,
            bx * ay * az,
            ax * ay * az,
        ];
        let offs = [0, 1, sy, sy + 1, sz, sz + 1, sz + sy, sz + sy + 1];
        let mut out = [0.0f32; 3];
        for (o, wt) in offs.into_iter().zip(w) {
            let n = d[o];
            out[0] += wt * n[0] as f32;
            out[1] += wt * n[1] as f32;
            out[2] += wt * n[2] as f32;
        }
        V3::new(out[0], out[1], out[2]) * (1.0 / 127.0)
    }

    /// The packed normals, one `[x, y, z, 0]` per voxel, C order.
    pub fn raw(&self) -> &[[i8; 4]] {
        &self.data
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * 4
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_of_a_linear_field_respect_anisotropic_spacing() {
        let dims = [6, 7, 8];
        let mut data = Vec::new();
        for k in 0..8 {
            for j in 0..7 {
                for i in 0..6 {
                    data.push(i as f32 + 2.0 * j as f32 + 0.5 * k as f32);
                }
            }
        }
        // World gradient = (1/2, 2/1, 0.5/0.25) = (0.5, 2, 2).
        let g = Grid::new(&data, dims, [2.0, 1.0, 0.25], [0.0; 3]).unwrap();
        let nv = NormalVolume::new(&g);
        let n = nv.sample(V3::new(2.3, 0.0, 7.0), [0; 3]); // includes border voxels
        let e = V3::new(0.5, 2.0, 2.0).normalized();
        assert!((n - e).length() < 0.02, "{n:?} vs {e:?}");
    }

    #[test]
    fn flat_regions_have_no_direction() {
        let data = vec![3u8; 27];
        let g = Grid::new(&data, [3, 3, 3], [1.0; 3], [0.0; 3]).unwrap();
        assert_eq!(
            NormalVolume::new(&g)
                .sample(V3::new(1.0, 1.0, 1.0), [0; 3])
                .length(),
            0.0
        );
    }
}
