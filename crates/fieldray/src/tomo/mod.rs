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
use crate::geometry::{Aabb, Ray, V3};
#[cfg(fieldray_x86)]
use crate::simd;
use crate::{ensure_shape, ensure_value, Result};
use rayon::prelude::*;

pub mod fista;
#[cfg(fieldray_x86)]
mod packet;
mod slices;
pub use slices::SliceProjector;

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
        // parallel to that axis, which the face rule of `walk` handles;
        // a tiny non-zero slope would put the cut between two cells at the
        // image plane, where the traversal does not look for it.
        let snap = |v: V3, eps: f32| {
            V3::from_array(
                v.normalized()
                    .to_array()
                    .map(|c| if c.abs() < eps { 0.0 } else { c }),
            )
            .normalized()
        };
        let d = snap(d, 1e-4);
        let right = d.cross(u);
        ensure_value!(
            right.length() > 1e-6 * u.length().max(f32::MIN_POSITIVE),
            "views",
            "an up vector not parallel to the direction",
            format!("{v:?}")
        );
        // The image axes get the same treatment at rounding level, so that
        // rows and columns meant to lie on a sample plane (a view about a
        // volume axis) do so exactly instead of 1e-7 outside the box.
        let right = snap(right, 1e-6);
        Ok(Self {
            d,
            right,
            up: snap(right.cross(d), 1e-6),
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
    /// Pixel size in voxels (on the plane through the volume's centre).
    pixel: f32,
    /// Perspective: the eye's distance from the volume's centre, in voxels
    /// (`None`: parallel beams).
    distance: Option<f32>,
    /// A sub-volume: its first sample's index in the whole volume, and the
    /// whole volume's samples (on which the images are centred).
    offset: [usize; 3],
    whole: [usize; 3],
}

/// The eight corner weights of a trilinear cell integrated along a segment
/// from local point `e` (in `[0, 1]³`) in direction `d` over length `l`
/// (Eq. 7.5 for every corner): index `cx + 2 cy + 4 cz`.
///
/// Per axis a corner's factor is linear in the ray parameter, `p + q t`
/// (`1 − e − d t` for corner 0, `e + d t` for corner 1); the product of three
/// is a cubic whose integral is evaluated by Horner's rule. Written over
/// eight lanes so that it vectorizes.
#[inline(always)]
pub fn cell_weights(e: [f32; 3], d: [f32; 3], l: f32) -> [f32; 8] {
    // Lane n takes corner bit (n >> a) & 1 on axis a. Plain loops: they
    // inline into the AVX2 kernels, `array::from_fn` does not.
    let (mut p, mut q) = ([[0.0f32; 8]; 3], [[0.0f32; 8]; 3]);
    for a in 0..3 {
        for n in 0..8 {
            let hi = (n >> a) & 1 == 1;
            p[a][n] = if hi { e[a] } else { 1.0 - e[a] };
            q[a][n] = if hi { d[a] } else { -d[a] };
        }
    }
    let [px, py, pz] = p;
    let [qx, qy, qz] = q;
    let mut w = [0.0f32; 8];
    for n in 0..8 {
        let (pxy, qxy) = (px[n] * py[n], qx[n] * qy[n]);
        let mixed = qx[n] * py[n] + px[n] * qy[n];
        let c0 = pxy * pz[n];
        let c1 = mixed * pz[n] + pxy * qz[n];
        let c2 = mixed * qz[n] + qxy * pz[n];
        let c3 = qxy * qz[n];
        w[n] = l * (c0 + l * (c1 * 0.5 + l * (c2 * (1.0 / 3.0) + l * (c3 * 0.25))));
    }
    w
}

/// Visit the cells of `ray` from the one containing `ray(t_start)` while
/// their z index stays in `k` (inclusive), Amanatides–Woo order:
/// `visit(first voxel index, entry point in cell coordinates, length)`.
///
/// A cell's entry and exit are the latest and earliest of its faces'
/// crossings, each computed from the face's integer coordinate (not by
/// accumulation), so a cell's segment depends only on the ray and the cell:
/// forward and adjoint, which start walking at different places, see the
/// same matrix entries bit for bit. A ray lying in a cell face (parallel to
/// an axis, on an integer coordinate) belongs to the cell above it (the last
/// cell keeps its top face, unless `open_top` says that the grid is a
/// sub-volume continued above along that axis), so no face is counted twice.
///
/// The grid may be a sub-volume from `off` of a larger one: the ray is then
/// in the larger grid's coordinates and every face crossing is computed from
/// the face's coordinate there, so neighbouring sub-volumes split a ray at
/// the same parameter, bit for bit, as the whole grid's walk crosses it.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn walk(
    ray: &Ray,
    dims: [usize; 3],
    off: [usize; 3],
    open_top: [bool; 3],
    span: (f32, f32),
    k: (usize, usize),
    visit: impl FnMut(usize, [f32; 3], f32),
) {
    if let Some(w) = Walker::start(ray, dims, off, open_top, span, k) {
        w.run(visit);
    }
}

/// A ray's cell walk (see [`walk`]) at its current cell: the state that
/// stepping reads and changes, so that several walks can step together
/// (`packet::walk8`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Walker {
    pub o: [f32; 3],
    pub d: [f32; 3],
    pub inv: [f32; 3],
    pub off: [isize; 3],
    pub cell: [isize; 3],
    pub step: [isize; 3],
    /// The current cell's entry and exit crossings per axis.
    pub lo: [f32; 3],
    pub hi: [f32; 3],
    pub first: [isize; 3],
    pub last: [isize; 3],
    pub stride: [isize; 3],
    pub index: isize,
}

impl Walker {
    /// The walk at the cell containing `ray(t_start)`; `None` if the ray
    /// lies in a top face that the sub-volume above owns.
    #[inline(always)]
    pub(crate) fn start(
        ray: &Ray,
        dims: [usize; 3],
        off: [usize; 3],
        open_top: [bool; 3],
        (t_start, t_end): (f32, f32),
        k: (usize, usize),
    ) -> Option<Self> {
        let o = ray.origin.to_array();
        let d = ray.dir.to_array();
        let off = off.map(|v| v as isize);
        let cells = [dims[0] - 1, dims[1] - 1, dims[2] - 1];
        let stride = [1isize, dims[0] as isize, (dims[0] * dims[1]) as isize];
        // Cell index range per axis (z limited to k).
        let first = [0, 0, k.0 as isize];
        let last = [
            cells[0] as isize - 1,
            cells[1] as isize - 1,
            k.1.min(cells[2] - 1) as isize,
        ];
        let probe = t_start + 0.5 * (t_end - t_start).min(1e-3);
        let (mut cell, mut step) = ([0isize; 3], [0isize; 3]);
        let (mut lo, mut hi) = ([f32::NEG_INFINITY; 3], [f32::INFINITY; 3]);
        let mut inv = [0.0f32; 3];
        let face = |c: isize, a: usize, inv: f32| ((c + off[a]) as f32 - o[a]) * inv;
        for a in 0..3 {
            let p = o[a] + if d[a] == 0.0 { 0.0 } else { d[a] * probe };
            if d[a] == 0.0 && open_top[a] && p >= (cells[a] as isize + off[a]) as f32 {
                return None; // in the top face, which the sub-volume above owns
            }
            cell[a] = (p.floor() as isize - off[a]).clamp(first[a], last[a]);
            if d[a] != 0.0 {
                inv[a] = 1.0 / d[a];
                step[a] = if d[a] > 0.0 { 1 } else { -1 };
                let (near, far) = near_far(cell[a], step[a]);
                (lo[a], hi[a]) = (face(near, a, inv[a]), face(far, a, inv[a]));
            }
        }
        // The probe may lie past tiny first cells: back up to the cell that
        // contains t_start, so that every walk sees the same cells.
        for _ in 0..3 {
            if lo[0].max(lo[1]).max(lo[2]) <= t_start {
                break;
            }
            let a = if lo[0] >= lo[1] && lo[0] >= lo[2] {
                0
            } else if lo[1] >= lo[2] {
                1
            } else {
                2
            };
            let c = cell[a] - step[a];
            if c < first[a] || c > last[a] {
                break;
            }
            cell[a] = c;
            hi[a] = lo[a];
            lo[a] = face(near_far(c, step[a]).0, a, inv[a]);
        }
        let index = cell[0] + cell[1] * stride[1] + cell[2] * stride[2];
        Some(Walker {
            o,
            d,
            inv,
            off,
            cell,
            step,
            lo,
            hi,
            first,
            last,
            stride,
            index,
        })
    }

    /// The crossing of the face of coordinate `c` along axis `a`.
    #[inline(always)]
    fn face(&self, c: isize, a: usize) -> f32 {
        ((c + self.off[a]) as f32 - self.o[a]) * self.inv[a]
    }

    /// The entry point in cell coordinates at `t_in`.
    #[inline(always)]
    fn entry(&self, t_in: f32) -> [f32; 3] {
        [0, 1, 2].map(|a| {
            (self.o[a] + self.d[a] * t_in - (self.cell[a] + self.off[a]) as f32).clamp(0.0, 1.0)
        })
    }

    /// Visit the cells from the current one on.
    #[inline(always)]
    pub(crate) fn run(mut self, mut visit: impl FnMut(usize, [f32; 3], f32)) {
        loop {
            let (lo, hi) = (self.lo, self.hi);
            let t_in = lo[0].max(lo[1]).max(lo[2]);
            let t_out = hi[0].min(hi[1]).min(hi[2]);
            if t_out > t_in {
                visit(self.index as usize, self.entry(t_in), t_out - t_in);
            }
            // Step across the nearest face (ties: lowest axis first).
            let a = if hi[0] <= hi[1] && hi[0] <= hi[2] {
                0
            } else if hi[1] <= hi[2] {
                1
            } else {
                2
            };
            self.cell[a] += self.step[a];
            let c = self.cell[a];
            if self.step[a] == 0 || c < self.first[a] || c > self.last[a] {
                return;
            }
            self.index += self.step[a] * self.stride[a];
            self.lo[a] = hi[a];
            self.hi[a] = self.face(near_far(c, self.step[a]).1, a);
        }
    }
}

/// A cell's near and far face coordinates along an axis, by the step's sign.
#[inline(always)]
fn near_far(c: isize, s: isize) -> (isize, isize) {
    if s > 0 {
        (c, c + 1)
    } else {
        (c + 1, c)
    }
}

/// A projector's geometry as plain numbers (what the GPU kernels take).
#[cfg_attr(not(feature = "gpu"), allow(dead_code))]
pub(crate) struct Geometry {
    pub dims: [usize; 3],
    pub offset: [usize; 3],
    pub open_top: [bool; 3],
    /// Rows, columns.
    pub image: [usize; 2],
    pub pixel: f32,
    /// 0: parallel beams.
    pub distance: f32,
    pub centre: [f32; 3],
    pub lo: [f32; 3],
    pub hi: [f32; 3],
    /// Per view: ray direction, image right, image up.
    pub frames: Vec<[[f32; 3]; 3]>,
}

impl Projector {
    #[cfg_attr(not(feature = "gpu"), allow(dead_code))]
    pub(crate) fn geometry(&self) -> Geometry {
        let b = self.bounds();
        Geometry {
            dims: self.dims,
            offset: self.offset,
            open_top: self.open_top(),
            image: self.image,
            pixel: self.pixel,
            distance: self.distance.unwrap_or(0.0),
            centre: self.centre().to_array(),
            lo: b.lo.to_array(),
            hi: b.hi.to_array(),
            frames: self
                .frames
                .iter()
                .map(|f| [f.d.to_array(), f.right.to_array(), f.up.to_array()])
                .collect(),
        }
    }

    /// Check a channel count and an input's length for `forward_channels`
    /// (`images: false`) or `adjoint_channels` (`images: true`).
    pub(crate) fn check_input(&self, len: usize, channels: usize, images: bool) -> Result<()> {
        self.check_channels(channels)?;
        if !images {
            return self.check_volume(len, channels);
        }
        let [h, w] = self.image;
        let want = self.frames.len() * h * w * channels;
        ensure_shape!(
            len == want,
            "b",
            format!(
                "{want} values ({} views of {h} x {w}, {channels} channel(s))",
                self.frames.len()
            ),
            len
        );
        Ok(())
    }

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
            distance: None,
            offset: [0; 3],
            whole: dims,
        })
    }

    /// Project only a sub-volume of a whole volume of `whole` samples (x, y,
    /// z), the one whose first sample has index `offset`: images keep the
    /// whole volume's geometry, so the projections of sub-volumes that share
    /// their boundary sample planes add up to the whole volume's, and their
    /// adjoints are the whole adjoint's parts (the shared planes summed).
    /// This is what a distributed solver splits.
    pub fn with_subvolume(mut self, whole: [usize; 3], offset: [usize; 3]) -> Result<Self> {
        ensure_shape!(
            (0..3).all(|a| offset[a] + self.dims[a] <= whole[a]),
            "subvolume",
            format!("a box inside the whole volume {whole:?}"),
            format!("offset {offset:?} + shape {:?}", self.dims)
        );
        self.offset = offset;
        self.whole = whole;
        Ok(self)
    }

    /// Whether the grid continues above each axis's top plane.
    fn open_top(&self) -> [bool; 3] {
        [0, 1, 2].map(|a| self.offset[a] + self.dims[a] < self.whole[a])
    }

    /// Perspective projection instead of parallel beams: every view's eye
    /// sits `distance` voxels before the volume's centre (against the view
    /// direction) and its rays pass through the pixels of the image plane
    /// through the centre. The eye must be outside the volume.
    pub fn with_distance(mut self, distance: f32) -> Result<Self> {
        let w = self.whole.map(|n| (n - 1) as f32);
        let reach = V3::new(w[0], w[1], w[2]).length() / 2.0;
        ensure_value!(
            distance.is_finite() && distance > reach + 1.0,
            "distance",
            format!(
                "an eye distance beyond the volume (> {:.1} voxels)",
                reach + 1.0
            ),
            distance
        );
        self.distance = Some(distance);
        Ok(self)
    }

    /// The slice fast path for these views, where they are exactly around
    /// a volume axis (see [`SliceProjector`]).
    pub fn slices(&self) -> Option<SliceProjector> {
        if self.whole != self.dims {
            return None; // (the slice path works on whole volumes)
        }
        SliceProjector::new(self)
    }

    pub fn n_views(&self) -> usize {
        self.frames.len()
    }

    /// The whole volume's centre, in its voxel coordinates (a sub-volume's
    /// rays and boxes are in the whole volume's coordinates too).
    fn centre(&self) -> V3 {
        let c = |a: usize| (self.whole[a] - 1) as f32 / 2.0;
        V3::new(c(0), c(1), c(2))
    }

    /// The (sub-)volume's box, in the whole volume's voxel coordinates.
    fn bounds(&self) -> Aabb {
        let (o, n) = (self.offset, self.dims);
        let corner = |a: usize, k: usize| (o[a] + k) as f32;
        Aabb {
            lo: V3::new(corner(0, 0), corner(1, 0), corner(2, 0)),
            hi: V3::new(
                corner(0, n[0] - 1),
                corner(1, n[1] - 1),
                corner(2, n[2] - 1),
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
        let across = f.right * x + f.up * y;
        Ray {
            origin: self.centre() + across,
            dir: match self.distance {
                None => f.d,
                Some(dist) => (across + f.d * dist).normalized(),
            },
        }
    }

    /// Image-plane coordinates (voxels, right and up from the centre) of
    /// point `p` in view `f`: orthogonal, or central from the eye.
    #[inline(always)]
    fn image_point(&self, f: &Frame, p: V3) -> (f32, f32) {
        let v = p - self.centre();
        let (x, y) = (v.dot(f.right), v.dot(f.up));
        match self.distance {
            None => (x, y),
            // Depth from the eye > 0: the eye is outside the volume.
            Some(dist) => {
                let s = dist / (v.dot(f.d) + dist);
                (x * s, y * s)
            }
        }
    }

    /// `t` range of a ray inside the box `b` (both signs allowed).
    #[inline(always)]
    fn span(ray: &Ray, b: &Aabb) -> Option<(f32, f32)> {
        let (o, d) = (ray.origin.to_array(), ray.dir.to_array());
        let (lo, hi) = (b.lo.to_array(), b.hi.to_array());
        let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
        for a in 0..3 {
            if d[a] == 0.0 {
                if o[a] < lo[a] || o[a] > hi[a] {
                    return None;
                }
            } else {
                let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        (t1 > t0).then_some((t0, t1))
    }

    fn check_volume(&self, len: usize, channels: usize) -> Result<()> {
        let n = self.dims.iter().product::<usize>() * channels;
        ensure_shape!(
            len == n,
            "x",
            format!(
                "{n} values (volume {:?} x {channels} channel(s))",
                self.dims
            ),
            len
        );
        Ok(())
    }

    /// `M v` for every view: `(n_views, h, w)` row-major; `v` x-fastest.
    pub fn forward(&self, v: &[f32], cancel: &Cancel) -> Result<Vec<f32>> {
        self.forward_channels(v, 1, cancel)
    }

    /// [`Self::forward`] of `channels` volumes in one traversal (a voxel
    /// carries one value per channel: the walk and the Eq. 7.5 weights of
    /// every ray–cell pair serve all of them). `v` is laid out `[z][channel]
    /// [y][x]`, the result `[view][row][channel][column]`.
    pub fn forward_channels(
        &self,
        v: &[f32],
        channels: usize,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        self.check_input(v.len(), channels, false)?;
        let [h, w] = self.image;
        let wide = crate::cpu::avx2();
        let mut out = vec![0.0f32; self.frames.len() * h * channels * w];
        out.par_chunks_mut(channels * w)
            .enumerate()
            .try_for_each(|(r, row)| {
                cancel.check()?;
                let f = &self.frames[r / h];
                #[cfg(fieldray_x86)]
                if wide {
                    // SAFETY: the CPU has AVX2 and FMA (checked at run time).
                    unsafe { self.forward_row_avx2(f, r % h, v, channels, row) };
                    return Ok(());
                }
                let _ = wide;
                self.forward_row(f, r % h, v, channels, row);
                Ok(())
            })?;
        Ok(out)
    }

    fn check_channels(&self, channels: usize) -> Result<()> {
        ensure_value!(
            (1..=MAX_CHANNELS).contains(&channels),
            "channels",
            format!("1 to {MAX_CHANNELS} values per voxel"),
            channels
        );
        Ok(())
    }

    /// The walk of `ray` inside `region` with cell z in `k`, its voxel
    /// indices in the `[z][channel][y][x]` layout of `channels` channels.
    #[inline(always)]
    fn walker(
        &self,
        ray: &Ray,
        region: &Aabb,
        k: (usize, usize),
        channels: usize,
    ) -> Option<Walker> {
        let span = Self::span(ray, region)?;
        let mut w = Walker::start(ray, self.dims, self.offset, self.open_top(), span, k)?;
        w.stride[2] *= channels as isize;
        w.index = w.cell[0] + w.cell[1] * w.stride[1] + w.cell[2] * w.stride[2];
        Some(w)
    }

    /// Offsets of a cell's eight corners from its first, lane `cx + 2 cy + 4 cz`
    /// (in the layout of `channels` channels).
    fn corners(&self, channels: usize) -> [usize; 8] {
        let [nx, ny, _] = self.dims;
        let pl = nx * ny * channels;
        [0, 1, nx, nx + 1, pl, pl + 1, pl + nx, pl + nx + 1]
    }

    /// One image row of the forward projection, every channel (portable).
    fn forward_row(&self, f: &Frame, r: usize, v: &[f32], channels: usize, row: &mut [f32]) {
        let bounds = self.bounds();
        let off = self.corners(channels);
        let plane = self.dims[0] * self.dims[1];
        let w = row.len() / channels;
        for col in 0..w {
            let ray = self.ray(f, r, col);
            let d = ray.dir.to_array();
            let mut sum = [0.0f32; MAX_CHANNELS];
            if let Some(walk) = self.walker(&ray, &bounds, (0, usize::MAX), channels) {
                walk.run(|b, e, l| {
                    let wts = cell_weights(e, d, l);
                    for (c, sum) in sum[..channels].iter_mut().enumerate() {
                        for n in 0..8 {
                            *sum += wts[n] * v[b + c * plane + off[n]];
                        }
                    }
                });
            }
            for (c, s) in sum[..channels].iter().enumerate() {
                row[c * w + col] = *s;
            }
        }
    }

    /// [`Self::forward_row`] with eight rays walked together
    /// ([`packet::walk8`]) and each cell's weights and corner loads in
    /// eight lanes: the same sums, bit for bit, as one ray at a time.
    #[cfg(fieldray_x86)]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_row_avx2(
        &self,
        f: &Frame,
        r: usize,
        v: &[f32],
        channels: usize,
        row: &mut [f32],
    ) {
        use std::arch::x86_64::*;
        let bounds = self.bounds();
        let [nx, ny, _] = self.dims;
        let (plane, sz) = (nx * ny, nx * ny * channels);
        let w = row.len() / channels;
        let mut walkers = Vec::with_capacity(8);
        let mut cols = [0usize; 8];
        let mut slopes = [simd::RaySlopes8::new([0.0; 3]); 8];
        row.fill(0.0);
        let mut col = 0;
        while col < w {
            walkers.clear();
            while walkers.len() < 8 && col < w {
                let ray = self.ray(f, r, col);
                if let Some(wk) = self.walker(&ray, &bounds, (0, usize::MAX), channels) {
                    let j = walkers.len();
                    (cols[j], slopes[j]) = (col, simd::RaySlopes8::new(ray.dir.to_array()));
                    walkers.push(wk);
                }
                col += 1;
            }
            let mut acc = [[_mm256_setzero_ps(); 8]; MAX_CHANNELS];
            packet::walk8(&walkers, |j, b, e, l| {
                let wts = simd::cell_weights8_along(e, &slopes[j], l);
                for (c, acc) in acc[..channels].iter_mut().enumerate() {
                    // SAFETY: b is the first corner of an in-bounds cell.
                    let corners = simd::corners8(v, b + c * plane, nx, sz);
                    acc[j] = _mm256_fmadd_ps(wts, corners, acc[j]);
                }
            });
            for (j, &col) in cols[..walkers.len()].iter().enumerate() {
                for (c, acc) in acc[..channels].iter().enumerate() {
                    row[c * w + col] = simd::sum8(acc[j]);
                }
            }
        }
    }

    /// `Mᵀ b` summed over the views: one value per voxel, x-fastest.
    ///
    /// Each task owns a slab of z planes and walks the rays that cross the
    /// cells touching it, adding each cell's weights (the same `walk`
    /// and [`cell_weights`] as the forward projection) into its own voxels
    /// only: no write collisions, and every ray–cell pair is integrated once
    /// (twice on slab borders) instead of once per corner as in a per-voxel
    /// gather.
    pub fn adjoint(&self, b: &[f32], cancel: &Cancel) -> Result<Vec<f32>> {
        self.adjoint_channels(b, 1, cancel)
    }

    /// [`Self::adjoint`] of `channels` image sets in one traversal: `b` laid
    /// out as [`Self::forward_channels`]'s result, the volumes as its input.
    pub fn adjoint_channels(
        &self,
        b: &[f32],
        channels: usize,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        self.check_input(b.len(), channels, true)?;
        let [nx, ny, nz] = self.dims;
        let wide = crate::cpu::avx2();
        let mut out = vec![0.0f32; nx * ny * nz * channels];
        out.par_chunks_mut(nx * ny * channels * SLAB)
            .enumerate()
            .try_for_each(|(slab, owned)| {
                cancel.check()?;
                #[cfg(fieldray_x86)]
                if wide {
                    // SAFETY: the CPU has AVX2 and FMA (checked at run time).
                    unsafe { self.adjoint_slab_avx2(slab * SLAB, b, channels, owned) };
                    return Ok(());
                }
                let _ = wide;
                self.adjoint_slab(slab * SLAB, b, channels, owned);
                Ok(())
            })?;
        Ok(out)
    }

    /// The pixels `(row, col)` of view `f` whose rays can cross `region`
    /// (the bounding rectangle of its corners' images).
    fn pixels_over(&self, f: &Frame, region: &Aabb) -> impl Iterator<Item = (usize, usize)> {
        let [h, w] = self.image;
        let inv_px = 1.0 / self.pixel;
        let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for n in 0..8 {
            let p = V3::new(
                if n & 1 == 0 { region.lo.x } else { region.hi.x },
                if n & 2 == 0 { region.lo.y } else { region.hi.y },
                if n & 4 == 0 { region.lo.z } else { region.hi.z },
            );
            let (x, y) = self.image_point(f, p);
            let (x, y) = (x * inv_px, y * inv_px);
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        let half_w = (w as f32 - 1.0) / 2.0;
        let half_h = (h as f32 - 1.0) / 2.0;
        let (col1, row1) = ((x1 + half_w).floor(), (half_h - y0).floor());
        let empty = col1 < 0.0 || row1 < 0.0;
        let col0 = (x0 + half_w).ceil().max(0.0) as usize;
        let row0 = (half_h - y1).ceil().max(0.0) as usize;
        let (col1, row1) = if empty {
            (0, 0)
        } else {
            (
                (col1 as usize).min(w - 1) + 1,
                (row1 as usize).min(h - 1) + 1,
            )
        };
        (row0..row1).flat_map(move |r| (col0..col1).map(move |col| (r, col)))
    }

    /// The cells with a corner in planes `z0 .. z0 + SLAB`: their box, their
    /// z range, and the slab's end plane.
    fn slab_region(&self, z0: usize) -> (Aabb, (usize, usize), usize) {
        let [nx, ny, nz] = self.dims;
        let z1 = (z0 + SLAB).min(nz);
        let (k0, k1) = (z0.saturating_sub(1), (z1 - 1).min(nz - 2));
        let o = self.offset.map(|v| v as f32);
        let region = Aabb {
            lo: V3::new(o[0], o[1], o[2] + k0 as f32),
            hi: V3::new(
                o[0] + (nx - 1) as f32,
                o[1] + (ny - 1) as f32,
                o[2] + (k1 + 1) as f32,
            ),
        };
        (region, (k0, k1), z1)
    }

    /// The rays that cross the slab of planes `z0 .. z0 + SLAB` with a
    /// non-zero pixel in some channel: `ray(pixel values per channel, ray,
    /// walk)`.
    #[inline(always)]
    fn slab_rays(
        &self,
        z0: usize,
        b: &[f32],
        channels: usize,
        mut ray_of: impl FnMut([f32; MAX_CHANNELS], &Ray, Walker),
    ) {
        let (region, k, _) = self.slab_region(z0);
        let [h, w] = self.image;
        for (vi, f) in self.frames.iter().enumerate() {
            for (r, col) in self.pixels_over(f, &region) {
                let mut px = [0.0f32; MAX_CHANNELS];
                let at = ((vi * h + r) * channels) * w + col;
                for (c, p) in px[..channels].iter_mut().enumerate() {
                    *p = b[at + c * w];
                }
                if px.iter().all(|&p| p == 0.0) {
                    continue;
                }
                let ray = self.ray(f, r, col);
                if let Some(walk) = self.walker(&ray, &region, k, channels) {
                    ray_of(px, &ray, walk);
                }
            }
        }
    }

    /// The voxel index range of the slab starting at plane `z0`.
    fn slab_voxels(&self, z0: usize, channels: usize) -> (usize, usize) {
        let plane = self.dims[0] * self.dims[1] * channels;
        (z0 * plane, self.slab_region(z0).2 * plane)
    }

    /// The adjoint's values of planes `z0 .. z0 + SLAB` (`owned`), portable.
    fn adjoint_slab(&self, z0: usize, b: &[f32], channels: usize, owned: &mut [f32]) {
        let off = self.corners(channels);
        let plane = self.dims[0] * self.dims[1];
        let (lo, hi) = self.slab_voxels(z0, channels);
        self.slab_rays(z0, b, channels, |px, ray, walk| {
            let d = ray.dir.to_array();
            walk.run(|base, e, l| {
                let wts = cell_weights(e, d, l);
                for (c, &p) in px[..channels].iter().enumerate() {
                    for n in 0..8 {
                        let at = base + c * plane + off[n];
                        if (lo..hi).contains(&at) {
                            owned[at - lo] += p * wts[n];
                        }
                    }
                }
            });
        });
    }

    /// [`Self::adjoint_slab`] with eight rays walked together
    /// ([`packet::walk8`]), the weights in eight lanes and, for cells inside
    /// the slab, the corners added as four pairs.
    #[cfg(fieldray_x86)]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn adjoint_slab_avx2(&self, z0: usize, b: &[f32], channels: usize, owned: &mut [f32]) {
        use std::arch::x86_64::*;
        let off = self.corners(channels);
        let [nx, ny, _] = self.dims;
        let (plane, sz) = (nx * ny, nx * ny * channels);
        let (lo, hi) = self.slab_voxels(z0, channels);
        let mut walkers = Vec::with_capacity(8);
        let mut pxs = [[0.0f32; MAX_CHANNELS]; 8];
        let mut slopes = [simd::RaySlopes8::new([0.0; 3]); 8];
        let mut flush = |walkers: &mut Vec<Walker>,
                         pxs: &[[f32; MAX_CHANNELS]; 8],
                         q: &[simd::RaySlopes8; 8]| {
            packet::walk8(walkers, |j, base, e, l| {
                let wts = simd::cell_weights8_along(e, &q[j], l);
                for (c, &p) in pxs[j][..channels].iter().enumerate() {
                    let (base, wts) = (base + c * plane, _mm256_mul_ps(_mm256_set1_ps(p), wts));
                    if base >= lo && base + off[7] < hi {
                        // SAFETY: all eight corners lie in the owned planes.
                        simd::add_corners8(owned, base - lo, nx, sz, wts);
                        continue;
                    }
                    let wts = simd::to_array(wts);
                    for n in 0..8 {
                        let at = base + off[n];
                        if (lo..hi).contains(&at) {
                            owned[at - lo] += wts[n];
                        }
                    }
                }
            });
            walkers.clear();
        };
        self.slab_rays(z0, b, channels, |px, ray, walk| {
            let j = walkers.len();
            (pxs[j], slopes[j]) = (px, simd::RaySlopes8::new(ray.dir.to_array()));
            walkers.push(walk);
            if walkers.len() == 8 {
                flush(&mut walkers, &pxs, &slopes);
            }
        });
        flush(&mut walkers, &pxs, &slopes);
    }
}

/// The most values a voxel carries ([`Projector::forward_channels`]): a
/// colour image's three, and a fourth.
pub const MAX_CHANNELS: usize = 4;

/// z planes per adjoint task.
const SLAB: usize = 16;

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

    #[cfg(fieldray_x86)]
    #[test]
    #[cfg_attr(not(fieldray_host_avx2), ignore = "this CPU has no AVX2 + FMA")]
    fn eight_lane_weights_equal_the_portable_ones() {
        let (e, d, l) = ([0.3f32, 0.05, 0.9], [-0.36f32, 0.48, -0.8], 0.7f32);
        // SAFETY: the test runs only where the CPU has AVX2 + FMA (build.rs).
        let w8 = unsafe { crate::simd::to_array(crate::simd::cell_weights8(e, d, l)) };
        for (a, b) in w8.iter().zip(cell_weights(e, d, l)) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    /// Views that exercise the walk: oblique, axis-parallel rays on sample
    /// planes (the face rules), and rays parallel to one axis only.
    #[cfg(fieldray_x86)]
    fn test_views() -> Vec<View> {
        let mut views: Vec<View> = (0..6)
            .map(|i| {
                let (a, b) = (i as f32 * 0.9 + 0.3, i as f32 * 1.3 + 0.2);
                View {
                    direction: [a.cos() * b.sin(), a.sin() * b.sin(), b.cos()],
                    up: [0.3, 0.1, 1.0],
                }
            })
            .collect();
        views.push(View {
            direction: [0.0, 0.0, 1.0],
            up: [0.0, 1.0, 0.0],
        });
        views.push(View {
            direction: [0.6, 0.0, -0.8],
            up: [0.0, 1.0, 0.0],
        });
        views
    }

    #[cfg(fieldray_x86)]
    #[test]
    #[cfg_attr(not(fieldray_host_avx2), ignore = "this CPU has no AVX2 + FMA")]
    fn packets_of_eight_rays_give_the_one_ray_sums_bit_for_bit() {
        let dims = [13, 11, 9];
        let v: Vec<f32> = (0..dims.iter().product::<usize>())
            .map(|i| ((i * 7919) % 997) as f32 / 997.0)
            .collect();
        let whole = Projector::new(dims, &test_views(), [17, 15], 0.8).unwrap();
        let sub = Projector::new([13, 11, 5], &test_views(), [17, 15], 0.8)
            .unwrap()
            .with_subvolume([13, 11, 12], [0, 0, 3])
            .unwrap();
        let persp = whole.clone().with_distance(40.0).unwrap();
        for p in [&whole, &sub, &persp] {
            let v = &v[..p.dims.iter().product::<usize>()];
            let packets = p.forward(v, &Cancel::new()).unwrap();
            // One ray at a time: the same walk, weights and corner loads.
            let [h, w] = p.image;
            let [nx, ny, _] = p.dims;
            for (k, f) in p.frames.iter().enumerate() {
                for r in 0..h {
                    for c in 0..w {
                        let ray = p.ray(f, r, c);
                        let d = ray.dir.to_array();
                        // SAFETY: the test runs only where the CPU has AVX2 + FMA.
                        let one = unsafe {
                            use std::arch::x86_64::*;
                            let mut acc = _mm256_setzero_ps();
                            if let Some(walk) = p.walker(&ray, &p.bounds(), (0, usize::MAX), 1) {
                                walk.run(|b, e, l| {
                                    let w8 = crate::simd::cell_weights8(e, d, l);
                                    let c8 = simd::corners8(v, b, nx, nx * ny);
                                    acc = _mm256_fmadd_ps(w8, c8, acc);
                                });
                            }
                            simd::sum8(acc)
                        };
                        let got = packets[(k * h + r) * w + c];
                        assert_eq!(got.to_bits(), one.to_bits(), "view {k} pixel {r},{c}");
                    }
                }
            }
            // The adjoint walks the same cells: ⟨M x, y⟩ = ⟨x, Mᵀ y⟩.
            let y: Vec<f32> = (0..packets.len()).map(|i| ((i * 31) % 17) as f32).collect();
            let aty = p.adjoint(&y, &Cancel::new()).unwrap();
            let lhs: f64 = packets
                .iter()
                .zip(&y)
                .map(|(a, b)| (*a as f64) * (*b as f64))
                .sum();
            let rhs: f64 = aty
                .iter()
                .zip(v)
                .map(|(a, b)| (*a as f64) * (*b as f64))
                .sum();
            assert!((lhs - rhs).abs() <= 1e-5 * lhs.abs(), "{lhs} vs {rhs}");
        }
    }

    #[test]
    fn channels_in_one_traversal_are_the_channels_one_by_one() {
        let dims = [9, 8, 7];
        let n: usize = dims.iter().product();
        let views: Vec<View> = (0..4)
            .map(|i| View {
                direction: [0.3 + i as f32, -0.5, 0.8 - 0.4 * i as f32],
                up: [0.0, 0.0, 1.0],
            })
            .collect();
        let p = Projector::new(dims, &views, [11, 10], 0.9).unwrap();
        let c = Cancel::new();
        let vols: Vec<Vec<f32>> = (0..3)
            .map(|k| {
                (0..n)
                    .map(|i| ((i * (k + 3) * 7919) % 613) as f32 / 613.0)
                    .collect()
            })
            .collect();
        // [z][channel][y][x] and [view][row][channel][column].
        let plane = dims[0] * dims[1];
        let mut v = vec![0.0f32; 3 * n];
        for z in 0..dims[2] {
            for (k, vol) in vols.iter().enumerate() {
                v[(z * 3 + k) * plane..][..plane].copy_from_slice(&vol[z * plane..][..plane]);
            }
        }
        let joint = p.forward_channels(&v, 3, &c).unwrap();
        let back = p.adjoint_channels(&joint, 3, &c).unwrap();
        let (rows, w) = (4 * 11, 10);
        for (k, vol) in vols.iter().enumerate() {
            let one = p.forward(vol, &c).unwrap();
            for r in 0..rows {
                assert_eq!(
                    &joint[(r * 3 + k) * w..][..w],
                    &one[r * w..][..w],
                    "channel {k}"
                );
            }
            let one_back = p.adjoint(&one, &c).unwrap();
            for z in 0..dims[2] {
                let got = &back[(z * 3 + k) * plane..][..plane];
                let want = &one_back[z * plane..][..plane];
                for (a, b) in got.iter().zip(want) {
                    assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{a} vs {b}");
                }
            }
        }
        assert!(p.forward_channels(&v, 5, &c).is_err());
        assert!(p.forward_channels(&v[1..], 3, &c).is_err());
    }
}
