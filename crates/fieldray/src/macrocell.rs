//! Empty-space skipping: a coarse grid of min/max values over blocks of
//! cells, classified against a transfer function. The min/max grid depends
//! only on the volume; the classification depends only on the transfer
//! function, so a transfer-function change rebuilds just the latter.

use crate::grid::{Grid, Scalar};
use crate::transfer::Lut;
use rayon::prelude::*;

/// Min/max of the samples of each block of `block³` cells. A block covers
/// sample indices `[b·block, (b+1)·block]` inclusive, so it bounds every
/// trilinear value inside it.
#[derive(Debug, Clone)]
pub struct MinMaxGrid {
    pub block: usize,
    /// Number of blocks along (x, y, z).
    pub dims: [usize; 3],
    pub ranges: Vec<[f32; 2]>,
}

impl MinMaxGrid {
    pub const DEFAULT_BLOCK: usize = 8;

    pub fn new<T: Scalar>(grid: &Grid<T>, block: usize) -> Self {
        let block = block.max(1);
        let nd = grid.dims();
        let dims = [0, 1, 2].map(|a| (nd[a] - 1).div_ceil(block));
        let plane = dims[0] * dims[1];
        let mut ranges = vec![[f32::INFINITY, f32::NEG_INFINITY]; plane * dims[2]];
        ranges
            .par_chunks_mut(plane)
            .enumerate()
            .for_each(|(bz, out)| {
                // Per row of blocks: the min and max of each x over the
                // block's rows (element-wise over whole rows, which
                // vectorizes), then over each block's x range.
                let nx = nd[0];
                let (mut lo, mut hi) = (vec![0.0f32; nx], vec![0.0f32; nx]);
                let z1 = ((bz + 1) * block).min(nd[2] - 1);
                for by in 0..dims[1] {
                    lo.fill(f32::INFINITY);
                    hi.fill(f32::NEG_INFINITY);
                    let y1 = ((by + 1) * block).min(nd[1] - 1);
                    for k in bz * block..=z1 {
                        for j in by * block..=y1 {
                            let row = &grid.data()[(k * nd[1] + j) * nx..][..nx];
                            for ((l, h), v) in lo.iter_mut().zip(hi.iter_mut()).zip(row) {
                                let v = v.to_f32();
                                *l = l.min(v);
                                *h = h.max(v);
                            }
                        }
                    }
                    for (bx, r) in out[by * dims[0]..(by + 1) * dims[0]].iter_mut().enumerate() {
                        let x1 = ((bx + 1) * block).min(nx - 1);
                        for x in bx * block..=x1 {
                            r[0] = r[0].min(lo[x]);
                            r[1] = r[1].max(hi[x]);
                        }
                    }
                }
            });
        Self {
            block,
            dims,
            ranges,
        }
    }

    /// Classify the blocks against a transfer function: 0 for a block with
    /// any scalar of non-zero extinction, else the Chebyshev distance (in
    /// blocks, at most 255) to the nearest such block, so a ray may leap
    /// `distance − 1` blocks along every axis without missing one.
    pub fn classify(&self, lut: &Lut) -> Vec<u8> {
        let occupied: Vec<bool> = self
            .ranges
            .par_iter()
            .map(|r| lut.any_visible(r[0], r[1]))
            .collect();
        chebyshev_distance(&occupied, self.dims)
    }
}

/// Exact L∞ distance transform (two chamfer passes over the 26-neighbourhood):
/// 0 at `seed` cells, else the distance to the nearest seed, capped at 255.
pub fn chebyshev_distance(seed: &[bool], dims: [usize; 3]) -> Vec<u8> {
    let [nx, ny, nz] = dims;
    let mut d: Vec<u8> = seed.iter().map(|&s| if s { 0 } else { 255 }).collect();
    let idx = |i: usize, j: usize, k: usize| (k * ny + j) * nx + i;
    for forward in [true, false] {
        let order = |n: usize, m: usize| if forward { m } else { n - 1 - m };
        for kk in 0..nz {
            let k = order(nz, kk);
            for jj in 0..ny {
                let j = order(ny, jj);
                for ii in 0..nx {
                    let i = order(nx, ii);
                    let mut best = d[idx(i, j, k)];
                    if best == 0 {
                        continue;
                    }
                    // Neighbours already visited in this pass's order.
                    for (di, dj, dk) in HALF_NEIGHBOURS {
                        let (di, dj, dk) = if forward {
                            (di, dj, dk)
                        } else {
                            (-di, -dj, -dk)
                        };
                        let (a, b, c) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                        if a < 0
                            || b < 0
                            || c < 0
                            || a >= nx as i64
                            || b >= ny as i64
                            || c >= nz as i64
                        {
                            continue;
                        }
                        best =
                            best.min(d[idx(a as usize, b as usize, c as usize)].saturating_add(1));
                    }
                    d[idx(i, j, k)] = best;
                }
            }
        }
    }
    d
}

/// The 13 neighbours that precede a cell in z-, then y-, then x-order.
const HALF_NEIGHBOURS: [(i64, i64, i64); 13] = [
    (-1, -1, -1),
    (0, -1, -1),
    (1, -1, -1),
    (-1, 0, -1),
    (0, 0, -1),
    (1, 0, -1),
    (-1, 1, -1),
    (0, 1, -1),
    (1, 1, -1),
    (-1, -1, 0),
    (0, -1, 0),
    (1, -1, 0),
    (-1, 0, 0),
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::{ControlPoint, TransferFunction};

    #[test]
    fn block_ranges_bound_every_sample_in_the_block() {
        let dims = [11usize, 9, 10];
        let data: Vec<f32> = (0..dims.iter().product::<usize>())
            .map(|n| ((n * 7919) % 1000) as f32)
            .collect();
        let g = Grid::new(&data, dims, [1.0; 3], [0.0; 3]).unwrap();
        let mm = MinMaxGrid::new(&g, 4);
        assert_eq!(mm.dims, [3, 2, 3]);
        for bz in 0..mm.dims[2] {
            for by in 0..mm.dims[1] {
                for bx in 0..mm.dims[0] {
                    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                    for k in bz * 4..=((bz + 1) * 4).min(9) {
                        for j in by * 4..=((by + 1) * 4).min(8) {
                            for i in bx * 4..=((bx + 1) * 4).min(10) {
                                lo = lo.min(g.at(i, j, k));
                                hi = hi.max(g.at(i, j, k));
                            }
                        }
                    }
                    let r = mm.ranges[(bz * mm.dims[1] + by) * mm.dims[0] + bx];
                    assert_eq!(r, [lo, hi]);
                }
            }
        }
    }

    #[test]
    fn chebyshev_distance_matches_brute_force() {
        let dims = [9usize, 7, 8];
        let n = dims.iter().product::<usize>();
        let seed: Vec<bool> = (0..n).map(|v| (v * 2654435761) % 97 < 2).collect();
        let d = chebyshev_distance(&seed, dims);
        let coords = |v: usize| (v % 9, (v / 9) % 7, v / 63);
        for (v, &dv) in d.iter().enumerate() {
            let (i, j, k) = coords(v);
            let exact = (0..n)
                .filter(|&w| seed[w])
                .map(|w| {
                    let (a, b, c) = coords(w);
                    i.abs_diff(a).max(j.abs_diff(b)).max(k.abs_diff(c))
                })
                .min()
                .unwrap_or(255)
                .min(255);
            assert_eq!(dv as usize, exact, "at {:?}", (i, j, k));
        }
    }

    #[test]
    fn classification_follows_the_transfer_function() {
        let data: Vec<u8> = (0..64).map(|n| if n < 32 { 10 } else { 200 }).collect();
        let g = Grid::new(&data, [4, 4, 4], [1.0; 3], [0.0; 3]).unwrap();
        let mm = MinMaxGrid::new(&g, 1);
        let tf = TransferFunction::new(vec![
            ControlPoint {
                s: 0.0,
                rgb: [1.0; 3],
                sigma_t: 0.0,
            },
            ControlPoint {
                s: 100.0,
                rgb: [1.0; 3],
                sigma_t: 0.0,
            },
            ControlPoint {
                s: 150.0,
                rgb: [1.0; 3],
                sigma_t: 1.0,
            },
        ])
        .unwrap();
        let occ = mm.classify(&Lut::new(&tf, 1024));
        // Blocks at z = 0 see only 10 (one block from the occupied z = 1);
        // z = 1 straddles; z = 2 sees only 200.
        let plane = mm.dims[0] * mm.dims[1];
        assert!(occ[..plane].iter().all(|&o| o == 1));
        assert!(occ[plane..].iter().all(|&o| o == 0));
    }
}
