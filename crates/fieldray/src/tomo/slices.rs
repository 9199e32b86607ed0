//! The slice fast path: views exactly around a volume axis.
//!
//! When every view's direction is perpendicular to a volume axis, the image
//! up is that axis and the pixel rows fall on its integer coordinates, every
//! ray lies in one plane of samples and the trilinear kernel reduces to the
//! bilinear one of that plane: the projector is block-diagonal, the same 2D
//! projector for every slice. It is built once as a sparse matrix (rows:
//! one per view and column, merged per voxel) and its transpose, and both
//! products run over all slices at once, the slices being the fastest axis
//! of the data (a dense row of `slices` values per voxel and per ray).
//!
//! The entries come from the same [`walk`](super::walk) and
//! [`cell_weights`](super::cell_weights) as the 3D projector, so the two
//! agree to rounding.

use super::{cell_weights, walk, Projector};
use crate::cancel::Cancel;
use crate::geometry::{Ray, V3};
use crate::{ensure_shape, Result};
use rayon::prelude::*;

/// A sparse matrix in compressed rows: row `r` holds `(index, weight)` at
/// `ptr[r] .. ptr[r + 1]`.
#[derive(Debug, Clone)]
struct Csr {
    ptr: Vec<usize>,
    index: Vec<u32>,
    weight: Vec<f32>,
}

impl Csr {
    /// The transpose with `columns` rows (counting sort: stable, so each
    /// row's entries stay in ascending index order).
    fn transpose(&self, columns: usize) -> Csr {
        let mut ptr = vec![0usize; columns + 1];
        for &c in &self.index {
            ptr[c as usize + 1] += 1;
        }
        for c in 0..columns {
            ptr[c + 1] += ptr[c];
        }
        let mut fill = ptr.clone();
        let mut index = vec![0u32; self.index.len()];
        let mut weight = vec![0.0f32; self.index.len()];
        for r in 0..self.ptr.len() - 1 {
            for e in self.ptr[r]..self.ptr[r + 1] {
                let c = self.index[e] as usize;
                index[fill[c]] = r as u32;
                weight[fill[c]] = self.weight[e];
                fill[c] += 1;
            }
        }
        Csr { ptr, index, weight }
    }

    /// `out[r] = Σ w · x[index]` where every row of `x` and `out` is a dense
    /// vector of `n` values (the slices).
    fn product(&self, x: &[f32], n: usize, out: &mut [f32], cancel: &Cancel) -> Result<()> {
        out.par_chunks_mut(n * 64)
            .enumerate()
            .try_for_each(|(chunk, rows)| {
                cancel.check()?;
                for (k, o) in rows.chunks_mut(n).enumerate() {
                    let r = chunk * 64 + k;
                    let (i, w) = (
                        &self.index[self.ptr[r]..self.ptr[r + 1]],
                        &self.weight[self.ptr[r]..self.ptr[r + 1]],
                    );
                    row_product(i, w, x, n, o);
                }
                Ok(())
            })
    }
}

/// One row of [`Csr::product`], compiled for AVX2 + FMA where the CPU has
/// them (the axpy loop then runs eight lanes wide; Rust does not fuse
/// multiply–adds, so the results are the baseline build's bit for bit).
#[inline(always)]
fn row_product(index: &[u32], weight: &[f32], x: &[f32], n: usize, out: &mut [f32]) {
    #[inline(always)]
    fn plain(index: &[u32], weight: &[f32], x: &[f32], n: usize, out: &mut [f32]) {
        out.fill(0.0);
        for (&c, &w) in index.iter().zip(weight) {
            let src = &x[c as usize * n..][..n];
            for (o, &s) in out.iter_mut().zip(src) {
                *o += w * s;
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn wide(index: &[u32], weight: &[f32], x: &[f32], n: usize, out: &mut [f32]) {
            plain(index, weight, x, n, out)
        }
        if crate::simd::avx2_available() {
            // SAFETY: the CPU has AVX2 and FMA (checked at run time).
            return unsafe { wide(index, weight, x, n, out) };
        }
    }
    plain(index, weight, x, n, out)
}

/// The projector of a set of views exactly around one volume axis, as one
/// 2D projector applied to every slice.
#[derive(Debug, Clone)]
pub struct SliceProjector {
    /// The slice axis (0 = x, 1 = y, 2 = z).
    axis: usize,
    /// Samples along the slice axis.
    slices: usize,
    /// Samples in a slice: along the lower and the higher of the other axes.
    plane: [usize; 2],
    views: usize,
    /// Detector pixels per view: image columns, or rows if `!along_rows`.
    columns: usize,
    /// Whether the image rows lie on the slices (else the columns do).
    along_rows: bool,
    /// The slice of each image row (or column; `None`: outside the volume).
    rows: Vec<Option<usize>>,
    /// Slices that some image line sees.
    observed: Vec<bool>,
    /// Rays (view-major, then column) × plane voxels, and its transpose.
    by_ray: Csr,
    by_voxel: Csr,
}

impl SliceProjector {
    /// The slice form of `p`, or `None` where its views are not exactly
    /// around one volume axis with the image rows on the slices.
    pub fn new(p: &Projector) -> Option<Self> {
        (0..3).find_map(|a| Self::about(p, a, None))
    }

    /// The slice form about volume axis `a` (0 = x, 1 = y, 2 = z), with
    /// the image rows (`along_rows`) or columns on its slices, or either.
    pub fn about(p: &Projector, a: usize, along_rows: Option<bool>) -> Option<Self> {
        // The image axis along the volume axis: up (rows lie on slices) or
        // right (columns do).
        for along_rows in along_rows.map_or(vec![true, false], |r| vec![r]) {
            let axis_of = |f: &super::Frame| if along_rows { f.up } else { f.right };
            let sign = axis_of(&p.frames[0]).to_array()[a].signum();
            let around = p.frames.iter().all(|f| {
                f.d.to_array()[a] == 0.0 && (axis_of(f).to_array()[a] - sign).abs() < 1e-6
            });
            if around {
                return Self::build(p, a, along_rows, sign);
            }
        }
        None
    }

    fn build(p: &Projector, a: usize, along_rows: bool, sign: f32) -> Option<Self> {
        let [h, w] = p.image;
        let n_a = p.dims[a];
        let c_a = (n_a - 1) as f32 / 2.0;
        // Image lines along the slice axis and their offsets from the centre.
        let (n_lines, n_det) = if along_rows { (h, w) } else { (w, h) };
        let offset = |i: usize, n: usize| (i as f32 - (n as f32 - 1.0) / 2.0) * p.pixel;
        let mut rows = Vec::with_capacity(n_lines);
        for i in 0..n_lines {
            // Rows count downwards from the top (up), columns rightwards.
            let y = if along_rows {
                -offset(i, h)
            } else {
                offset(i, w)
            };
            let s = c_a + sign * y;
            if (s - s.round()).abs() > 1e-3 {
                return None;
            }
            let s = s.round();
            rows.push((s >= 0.0 && s <= (n_a - 1) as f32).then_some(s as usize));
        }
        let mut observed = vec![false; n_a];
        for s in rows.iter().flatten() {
            observed[*s] = true;
        }
        let (pa, qa) = match a {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let plane = [p.dims[pa], p.dims[qa]];
        let pick = |v: V3| {
            let v = v.to_array();
            V3::new(v[pa], v[qa], 0.0)
        };
        let centre = pick(p.centre());
        // A 2D walk is the 3D one in a grid of two planes, in plane 0.
        let grid = [plane[0], plane[1], 2];
        let rays: Vec<Vec<(u32, f32)>> = p
            .frames
            .par_iter()
            .flat_map_iter(|f| {
                // The detector axis: right for rows along the slices, up
                // (rows counting down) for columns.
                let (across, d) = (pick(if along_rows { f.right } else { f.up }), pick(f.d));
                (0..n_det).map(move |i| {
                    let x = if along_rows {
                        offset(i, w)
                    } else {
                        -offset(i, h)
                    };
                    let ray = Ray {
                        origin: centre + across * x,
                        dir: d,
                    };
                    let mut entries = Vec::new();
                    let box2 = crate::geometry::Aabb {
                        lo: V3::new(0.0, 0.0, 0.0),
                        hi: V3::new((plane[0] - 1) as f32, (plane[1] - 1) as f32, 1.0),
                    };
                    if let Some(span) = Projector::span(&ray, &box2) {
                        walk(&ray, grid, span, (0, 0), |b, e, l| {
                            let wts = cell_weights(e, d.to_array(), l);
                            let corner = [b, b + 1, b + plane[0], b + plane[0] + 1];
                            for (n, &c) in corner.iter().enumerate() {
                                entries.push((c as u32, wts[n]));
                            }
                        });
                    }
                    merge(entries)
                })
            })
            .collect();
        let mut ptr = Vec::with_capacity(rays.len() + 1);
        ptr.push(0);
        for r in &rays {
            ptr.push(ptr.last().unwrap() + r.len());
        }
        let by_ray = Csr {
            ptr,
            index: rays.iter().flatten().map(|e| e.0).collect(),
            weight: rays.iter().flatten().map(|e| e.1).collect(),
        };
        let by_voxel = by_ray.transpose(plane[0] * plane[1]);
        Some(Self {
            axis: a,
            slices: n_a,
            plane,
            views: p.frames.len(),
            columns: n_det,
            along_rows,
            rows,
            observed,
            by_ray,
            by_voxel,
        })
    }

    /// The slice axis: 0 = x, 1 = y, 2 = z.
    pub fn axis(&self) -> usize {
        self.axis
    }

    /// Whether the image rows lie on the slices (else the columns do).
    pub fn along_rows(&self) -> bool {
        self.along_rows
    }

    /// The slice each image row (or column, see [`Self::along_rows`]) lies
    /// on (`None` where outside the volume).
    pub fn lines(&self) -> &[Option<usize>] {
        &self.rows
    }

    /// Stored matrix entries (of one of the two directions).
    pub fn entries(&self) -> usize {
        self.by_ray.index.len()
    }

    /// `M v` with `v` in slice layout (plane voxel-major, the slice fastest:
    /// `[q][p][s]`) and the result `[view][detector pixel][slice]`, the
    /// detector pixels being the image columns (or rows); slices that no
    /// image line sees are zero.
    pub fn forward(&self, v: &[f32], cancel: &Cancel) -> Result<Vec<f32>> {
        let n = self.slices;
        let want = self.plane[0] * self.plane[1] * n;
        ensure_shape!(v.len() == want, "x", format!("{want} values"), v.len());
        let mut out = vec![0.0f32; self.views * self.columns * n];
        self.by_ray.product(v, n, &mut out, cancel)?;
        if self.observed.iter().any(|&o| !o) {
            for row in out.chunks_mut(n) {
                for (o, &seen) in row.iter_mut().zip(&self.observed) {
                    if !seen {
                        *o = 0.0;
                    }
                }
            }
        }
        Ok(out)
    }

    /// `Mᵀ b` with `b` as [`Self::forward`] returns it; the result in slice
    /// layout. Unobserved slices of `b` are ignored (the operator is
    /// block-diagonal by slice, so zeroing them in the result is the
    /// transpose of zeroing them in the forward's).
    pub fn adjoint(&self, b: &[f32], cancel: &Cancel) -> Result<Vec<f32>> {
        let n = self.slices;
        let want = self.views * self.columns * n;
        ensure_shape!(b.len() == want, "b", format!("{want} values"), b.len());
        let mut out = vec![0.0f32; self.plane[0] * self.plane[1] * n];
        self.by_voxel.product(b, n, &mut out, cancel)?;
        if self.observed.iter().any(|&o| !o) {
            for row in out.chunks_mut(n) {
                for (o, &seen) in row.iter_mut().zip(&self.observed) {
                    if !seen {
                        *o = 0.0;
                    }
                }
            }
        }
        Ok(out)
    }
}

/// Sum the weights of equal indices, in ascending index order.
fn merge(mut entries: Vec<(u32, f32)>) -> Vec<(u32, f32)> {
    entries.sort_by_key(|e| e.0);
    let mut out: Vec<(u32, f32)> = Vec::with_capacity(entries.len() / 2 + 1);
    for (c, w) in entries {
        match out.last_mut() {
            Some(last) if last.0 == c => last.1 += w,
            _ => out.push((c, w)),
        }
    }
    out
}
