//! Tomographic projectors (thesis ch. 7.5): the forward projection `M_k v`
//! of a volume into parallel-beam views and its exact adjoint `M_kᵀ b_k`.
//!
//! The volume is the trilinear interpolant of its samples on the box
//! `[0, n − 1]³` (voxel units, samples on grid points, zero outside). A pixel
//! integrates it along its ray: cells are found by Amanatides–Woo traversal
//! and each cell's contribution is the exact integral of Eq. 7.5, a cubic in
//! the ray parameter, for each of the cell's eight corner weights
//! (one output pixel per task: no write collisions). The adjoint walks the
//! same rays with the same per-cell integrals, each task adding only into
//! the voxels of its own slab of z planes (again no write collisions), so
//! `⟨M x, y⟩ = ⟨x, Mᵀ y⟩` holds to rounding. (The thesis gathers per voxel
//! over its 2 × 2 × 2-cell support, which integrates every ray–cell pair
//! eight times; measured 7–9× the forward's cost here.)
//!
//! Views are a unit ray direction and an in-image up vector; the image is
//! centred on the volume's centre, `pixel` voxels per pixel. Everything works
//! on any sub-range of views and any box of voxels, so a distributed solver
//! can split both.

use crate::cancel::Cancel;
use crate::geometry::{Aabb, Dda, Ray, V3};
use crate::{ensure_shape, ensure_value, Result};
use rayon::prelude::*;

/// One parallel-beam view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Direction the rays travel (any length ≠ 0).
    pub direction: [f32; 3],
    /// In-image up (any vector not parallel to `direction`).
    pub up: [f32; 3],
}

/// A view's orthonormal frame: ray direction, image right and up.
#[derive(Debug, Clone, Copy)]
struct Frame {
    d: V3,
    right: V3,
    up: V3,
}

impl Frame {
    fn new(v: &View) -> Result<Self> {
        let d = V3::from_array(v.direction);
        let u = V3::from_array(v.up);
        ensure_value!(
            d.is_finite() && d.length() > 0.0 && u.is_finite(),
            "views",
            "finite, non-zero directions and finite up vectors",
            format!("{v:?}")
        );
        // Components at rounding level (cos 90° = 6e-17) are zero: the ray is
        // parallel to that axis, which the face rule of `segment` handles;
        // a tiny non-zero slope would put the cut between two cells at the
        // image plane, where the traversal does not look for it.
        let d = d
            .normalized()
            .to_array()
            .map(|c| if c.abs() < 1e-4 { 0.0 } else { c });
        let d = V3::from_array(d).normalized();
        let right = d.cross(u);
        ensure_value!(
            right.length() > 1e-6 * u.length().max(f32::MIN_POSITIVE),
            "views",
            "an up vector not parallel to the direction",
            format!("{v:?}")
        );
        let right = right.normalized();
        Ok(Self {
            d,
            right,
            up: right.cross(d),
        })
    }
}

/// The geometry of a set of views of one volume.
#[derive(Debug, Clone)]
pub struct Projector {
    /// Volume samples along x, y, z.
    dims: [usize; 3],
    frames: Vec<Frame>,
    /// Image height and width in pixels.
    image: [usize; 2],
    /// Pixel size in voxels.
    pixel: f32,
}

/// The eight corner weights of a trilinear cell integrated along a segment
/// from local point `e` (in `[0, 1]³`) in direction `d` over length `l`
/// (Eq. 7.5 for every corner): index `cx + 2 cy + 4 cz`.
#[inline(always)]
pub fn cell_weights(e: [f32; 3], d: [f32; 3], l: f32) -> [f32; 8] {
    // Per axis the two linear factors p + q t: corner 0 is 1 − s, corner 1 is s.
    let f = |a: usize| [(1.0 - e[a], -d[a]), (e[a], d[a])];
    let (fx, fy, fz) = (f(0), f(1), f(2));
    let (l2, l3, l4) = (l * l / 2.0, l * l * l / 3.0, l * l * l * l / 4.0);
    let mut w = [0.0f32; 8];
    for (n, o) in w.iter_mut().enumerate() {
        let ((px, qx), (py, qy), (pz, qz)) = (fx[n & 1], fy[(n >> 1) & 1], fz[n >> 2]);
        *o = px * py * pz * l
            + (qx * py * pz + px * qy * pz + px * py * qz) * l2
            + (px * qy * qz + qx * py * qz + qx * qy * pz) * l3
            + qx * qy * qz * l4;
    }
    w
}

/// The segment of `ray` inside the unit cell at `cell`: its entry point in
/// cell-local coordinates and its length. Forward and adjoint both use this
/// one function, so their matrix entries are bitwise identical. A ray lying
/// in a cell face (parallel to an axis, on an integer coordinate) belongs to
/// the cell above it only (the last cell keeps its top face), as in the
/// traversal, so no face is counted twice.
#[inline(always)]
fn segment(
    ray: &Ray,
    inv: [f32; 3],
    cell: [usize; 3],
    cells: [usize; 3],
) -> Option<([f32; 3], f32)> {
    let p = (ray.origin - V3::new(cell[0] as f32, cell[1] as f32, cell[2] as f32)).to_array();
    let d = ray.dir.to_array();
    let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
    for a in 0..3 {
        if d[a] != 0.0 {
            let (ta, tb) = (-p[a] * inv[a], (1.0 - p[a]) * inv[a]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        } else if p[a] < 0.0 || p[a] > 1.0 || (p[a] == 1.0 && cell[a] + 1 < cells[a]) {
            return None;
        }
    }
    if t1 <= t0 {
        return None;
    }
    let e = [0, 1, 2].map(|a| (p[a] + d[a] * t0).clamp(0.0, 1.0));
    Some((e, t1 - t0))
}

#[inline(always)]
fn inverse(d: V3) -> [f32; 3] {
    [1.0 / d.x, 1.0 / d.y, 1.0 / d.z]
}

impl Projector {
    pub fn new(dims: [usize; 3], views: &[View], image: [usize; 2], pixel: f32) -> Result<Self> {
        ensure_shape!(
            dims.iter().all(|&n| n >= 2) && dims.iter().product::<usize>() < i32::MAX as usize,
            "volume_shape",
            "at least 2 samples along every axis",
            format!("{dims:?}")
        );
        ensure_shape!(
            image.iter().all(|&n| n >= 1),
            "image_shape",
            "at least one pixel along each axis",
            format!("{image:?}")
        );
        ensure_shape!(!views.is_empty(), "views", "at least one view", "none");
        ensure_value!(
            pixel.is_finite() && pixel > 0.0,
            "pixel_size",
            "a positive size in voxels",
            pixel
        );
        let frames = views.iter().map(Frame::new).collect::<Result<Vec<_>>>()?;
        Ok(Self {
            dims,
            frames,
            image,
            pixel,
        })
    }

    pub fn n_views(&self) -> usize {
        self.frames.len()
    }

    fn centre(&self) -> V3 {
        V3::new(
            (self.dims[0] - 1) as f32 / 2.0,
            (self.dims[1] - 1) as f32 / 2.0,
            (self.dims[2] - 1) as f32 / 2.0,
        )
    }

    fn bounds(&self) -> Aabb {
        Aabb {
            lo: V3::new(0.0, 0.0, 0.0),
            hi: V3::new(
                (self.dims[0] - 1) as f32,
                (self.dims[1] - 1) as f32,
                (self.dims[2] - 1) as f32,
            ),
        }
    }

    /// The ray of pixel `(row, col)` of view `f`: it starts on the plane
    /// through the volume's centre, `t` ranges over both signs.
    #[inline(always)]
    fn ray(&self, f: &Frame, row: usize, col: usize) -> Ray {
        let [h, w] = self.image;
        let x = (col as f32 - (w as f32 - 1.0) / 2.0) * self.pixel;
        let y = ((h as f32 - 1.0) / 2.0 - row as f32) * self.pixel;
        Ray {
            origin: self.centre() + f.right * x + f.up * y,
            dir: f.d,
        }
    }

    /// `t` range of a ray inside the box `b` (both signs allowed).
    #[inline(always)]
    fn span(ray: &Ray, b: &Aabb) -> Option<(f32, f32)> {
        let far = 4.0 * (b.hi - b.lo).length() + 4.0;
        let back = Ray {
            origin: ray.origin - ray.dir * far,
            dir: ray.dir,
        };
        b.intersect(&back).map(|(t0, t1)| (t0 - far, t1 - far))
    }

    fn check_volume(&self, len: usize) -> Result<()> {
        let n = self.dims.iter().product::<usize>();
        ensure_shape!(
            len == n,
            "x",
            format!("{n} values (volume {:?})", self.dims),
            len
        );
        Ok(())
    }

    /// `M v` for every view: `(n_views, h, w)` row-major; `v` x-fastest.
    pub fn forward(&self, v: &[f32], cancel: &Cancel) -> Result<Vec<f32>> {
        self.check_volume(v.len())?;
        let [h, w] = self.image;
        let [nx, ny, nz] = self.dims;
        let cells = [nx - 1, ny - 1, nz - 1];
        let bounds = self.bounds();
        let mut out = vec![0.0f32; self.frames.len() * h * w];
        out.par_chunks_mut(w).enumerate().try_for_each(|(r, row)| {
            cancel.check()?;
            let f = &self.frames[r / h];
            for (col, o) in row.iter_mut().enumerate() {
                let ray = self.ray(f, r % h, col);
                let Some((t0, t1)) = Self::span(&ray, &bounds) else {
                    continue;
                };
                let mut sum = 0.0f32;
                let inv = inverse(ray.dir);
                for s in Dda::new(&ray, cells, t0, t1) {
                    let [i, j, k] = s.cell;
                    let Some((e, l)) = segment(&ray, inv, s.cell, cells) else {
                        continue;
                    };
                    let wts = cell_weights(e, ray.dir.to_array(), l);
                    let b = (k * ny + j) * nx + i;
                    let corner = [b, b + 1, b + nx, b + nx + 1];
                    let plane = nx * ny;
                    for (n, &c) in corner.iter().enumerate() {
                        sum += wts[n] * v[c] + wts[n + 4] * v[c + plane];
                    }
                }
                *o = sum;
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// `Mᵀ b` summed over the views: one value per voxel, x-fastest.
    ///
    /// Each task owns a slab of z planes and walks the rays that cross the
    /// cells touching it, adding each cell's weights (the same [`segment`]
    /// and [`cell_weights`] as the forward projection) into its own voxels
    /// only: no write collisions, and every ray–cell pair is integrated once
    /// (twice on slab borders) instead of once per corner as in a per-voxel
    /// gather.
    pub fn adjoint(&self, b: &[f32], cancel: &Cancel) -> Result<Vec<f32>> {
        let [h, w] = self.image;
        ensure_shape!(
            b.len() == self.frames.len() * h * w,
            "b",
            format!(
                "{} values ({} views of {h} x {w})",
                self.frames.len() * h * w,
                self.frames.len()
            ),
            b.len()
        );
        let [nx, ny, nz] = self.dims;
        let plane = nx * ny;
        let cells = [nx - 1, ny - 1, nz - 1];
        let c = self.centre();
        let inv_px = 1.0 / self.pixel;
        const SLAB: usize = 8;
        let mut out = vec![0.0f32; nx * ny * nz];
        out.par_chunks_mut(plane * SLAB)
            .enumerate()
            .try_for_each(|(slab, owned)| {
                cancel.check()?;
                let z0 = slab * SLAB;
                let z1 = (z0 + SLAB).min(nz);
                // Cells with a corner in planes z0 .. z1 − 1.
                let (k0, k1) = (z0.saturating_sub(1), (z1 - 1).min(nz - 2));
                let region = Aabb {
                    lo: V3::new(0.0, 0.0, k0 as f32),
                    hi: V3::new((nx - 1) as f32, (ny - 1) as f32, (k1 + 1) as f32),
                };
                for (vi, f) in self.frames.iter().enumerate() {
                    let img = &b[vi * h * w..][..h * w];
                    // Pixels whose rays can cross the region.
                    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
                    for n in 0..8 {
                        let p = V3::new(
                            if n & 1 == 0 { region.lo.x } else { region.hi.x },
                            if n & 2 == 0 { region.lo.y } else { region.hi.y },
                            if n & 4 == 0 { region.lo.z } else { region.hi.z },
                        ) - c;
                        let (x, y) = (p.dot(f.right) * inv_px, p.dot(f.up) * inv_px);
                        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
                    }
                    let half_w = (w as f32 - 1.0) / 2.0;
                    let half_h = (h as f32 - 1.0) / 2.0;
                    let col1 = (x1 + half_w).floor();
                    let row1 = (half_h - y0).floor();
                    if col1 < 0.0 || row1 < 0.0 {
                        continue;
                    }
                    let col0 = (x0 + half_w).ceil().max(0.0) as usize;
                    let row0 = (half_h - y1).ceil().max(0.0) as usize;
                    let (col1, row1) = ((col1 as usize).min(w - 1), (row1 as usize).min(h - 1));
                    for r in row0..=row1 {
                        for col in col0..=col1 {
                            let px = img[r * w + col];
                            if px == 0.0 {
                                continue;
                            }
                            let ray = self.ray(f, r, col);
                            let Some((t0, t1)) = Self::span(&ray, &region) else {
                                continue;
                            };
                            let inv = inverse(ray.dir);
                            for s in Dda::new(&ray, cells, t0, t1) {
                                let [i, j, k] = s.cell;
                                if k < k0 || k > k1 {
                                    continue;
                                }
                                let Some((e, l)) = segment(&ray, inv, s.cell, cells) else {
                                    continue;
                                };
                                let wts = cell_weights(e, ray.dir.to_array(), l);
                                for (cz, zz) in [k, k + 1].into_iter().enumerate() {
                                    if zz < z0 || zz >= z1 {
                                        continue;
                                    }
                                    let base = (zz - z0) * plane + j * nx + i;
                                    let wz = &wts[4 * cz..4 * cz + 4];
                                    owned[base] += px * wz[0];
                                    owned[base + 1] += px * wz[1];
                                    owned[base + nx] += px * wz[2];
                                    owned[base + nx + 1] += px * wz[3];
                                }
                            }
                        }
                    }
                }
                Ok(())
            })?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corner_weights_integrate_the_trilinear_basis() {
        // Numerical quadrature of s_x s_y s_z-type products along a segment.
        let (e, d, l) = ([0.2f32, 0.7, 0.1], [0.48f32, -0.6, 0.64], 0.9f32);
        let w = cell_weights(e, d, l);
        let sum: f32 = w.iter().sum();
        assert!((sum - l).abs() < 1e-5, "weights sum to the length");
        for (n, &wn) in w.iter().enumerate() {
            let steps = 20_000;
            let mut q = 0.0f64;
            for s in 0..steps {
                let t = (s as f64 + 0.5) / steps as f64 * l as f64;
                let mut v = 1.0f64;
                for a in 0..3 {
                    let x = e[a] as f64 + d[a] as f64 * t;
                    v *= if (n >> a) & 1 == 1 { x } else { 1.0 - x };
                }
                q += v * l as f64 / steps as f64;
            }
            assert!((wn as f64 - q).abs() < 1e-6, "{n}: {wn} vs {q}");
        }
    }
}
