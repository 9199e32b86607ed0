//! A pixel's ray and the compositing over the background, shared by every
//! optical model.

use super::options::{Own, RenderOptions};
use crate::camera::Camera;
use crate::geometry::{HalfSpace, Ray, V3};
use crate::grid::{Grid, Scalar};
use crate::rng;

/// A pixel's ray, written once for every optical model: world and voxel
/// forms, its parameter range inside the volume, and the origin of its
/// sample lattice (offset by a per-pixel random fraction of a step with
/// `jitter`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PixelRay {
    pub ray: Ray,
    /// The ray in voxel coordinates (of the whole grid, for a window).
    pub ray_v: Ray,
    /// The ray in the window's own voxel coordinates (approximate: for
    /// walks over its blocks, never for samples).
    pub ray_l: Ray,
    pub t0: f32,
    pub t1: f32,
    pub t_base: f32,
    /// The ray's stretch in the frame's own box (`RenderOptions::own`;
    /// all of it without one): segments whose front sample lies in
    /// `[own0, own1)` are the frame's.
    pub own0: f32,
    pub own1: f32,
}

impl PixelRay {
    /// The ray through the centre of pixel `(x, y)`; `None` if it misses the
    /// volume.
    #[inline(always)]
    pub(crate) fn new<T: Scalar>(
        camera: &Camera,
        g: &Grid<T>,
        o: &RenderOptions,
        dt: f32,
        x: usize,
        y: usize,
    ) -> Option<Self> {
        let ray = camera.ray(x as f32 + 0.5, y as f32 + 0.5, o.width, o.height);
        // The lattice starts where the ray enters the whole volume (for a
        // window of it, see `Grid::within`); the window clips the ray.
        let (d0, d1) = g.whole_bounds().intersect(&ray)?;
        let (t0, t1) = if g.is_window() {
            let (w0, w1) = g.bounds().intersect(&ray)?;
            if w1.min(d1) <= w0.max(d0) {
                return None;
            }
            (w0.max(d0), w1.min(d1))
        } else {
            (d0, d1)
        };
        let start = d0;
        let (own0, own1) = match &o.own {
            Some(Own::Box(b)) => {
                // A ray in the plane two boxes share is the upper box's
                // (half-open boxes tile the volume; its far faces stay closed).
                let whole = g.whole_bounds();
                let (ro, rd) = (ray.origin.to_array(), ray.dir.to_array());
                let (hi, top) = (b.hi.to_array(), whole.hi.to_array());
                if (0..3).any(|a| rd[a] == 0.0 && ro[a] == hi[a] && hi[a] < top[a]) {
                    return None;
                }
                b.intersect(&ray)?
            }
            Some(Own::Convex(planes)) => clip(planes, &ray)?,
            None => (f32::NEG_INFINITY, f32::INFINITY),
        };
        let origin_v = g.to_voxel(ray.origin);
        let t_base = if o.jitter {
            start - (1.0 - rng::uniform(o.seed, (y * o.width + x) as u64)) * dt
        } else {
            start
        };
        let ray_v = Ray {
            origin: origin_v,
            dir: ray.dir.div_elem(g.spacing()),
        };
        let ray_l = Ray {
            origin: g.local(ray_v.origin),
            dir: ray_v.dir,
        };
        Some(Self {
            ray,
            ray_v,
            ray_l,
            t0,
            t1,
            t_base,
            own0,
            own1,
        })
    }

    /// Whether the segment starting at `ta` is this frame's (see `own0`).
    #[inline(always)]
    pub(crate) fn owns(&self, ta: f32) -> bool {
        ta >= self.own0 && ta < self.own1
    }

    /// Segment `k` of the lattice, clipped to the volume.
    #[inline(always)]
    pub(crate) fn segment(&self, k: i64, dt: f32) -> (f32, f32) {
        (
            (self.t_base + k as f32 * dt).max(self.t0),
            (self.t_base + (k + 1) as f32 * dt).min(self.t1),
        )
    }
}

/// The parameter range `[t0, t1)` of `ray` inside the half-spaces, `None`
/// if empty. Each plane's crossing is `(c − n·o) / (n·d)`, which the other
/// side of the plane, `(−n, −c)`, computes to the same bits.
fn clip(planes: &[HalfSpace], ray: &Ray) -> Option<(f32, f32)> {
    let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
    for h in planes {
        let n = V3::from_array(h.normal);
        let num = h.offset - n.dot(ray.origin);
        let den = n.dot(ray.dir);
        if den == 0.0 {
            // Parallel: inside everywhere or nowhere.
            let inside = if h.closed { num >= 0.0 } else { num > 0.0 };
            if !inside {
                return None;
            }
        } else if den > 0.0 {
            t1 = t1.min(num / den);
        } else {
            t0 = t0.max(num / den);
        }
    }
    (t0 < t1).then_some((t0, t1))
}

/// The background, straight RGBA → premultiplied.
#[inline(always)]
pub(crate) fn premultiplied(bg: [f32; 4]) -> [f32; 4] {
    [bg[0] * bg[3], bg[1] * bg[3], bg[2] * bg[3], bg[3]]
}

/// A ray's front-to-back accumulation, written once for every model:
/// premultiplied colour so far and the transmittance left.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Accum {
    pub rgb: [f32; 3],
    pub trans: f32,
}

impl Accum {
    pub(crate) const EMPTY: Self = Self {
        rgb: [0.0; 3],
        trans: 1.0,
    };

    /// Composite premultiplied colour and opacity `e` behind what is there.
    #[inline(always)]
    pub(crate) fn add(&mut self, e: [f32; 4]) {
        for (acc, &c) in self.rgb.iter_mut().zip(&e[..3]) {
            *acc += self.trans * c;
        }
        self.trans *= 1.0 - e[3];
    }

    /// The result, its light scaled by `exposure`, over the premultiplied
    /// background `bg_pm`.
    #[inline(always)]
    pub(crate) fn over(self, exposure: f32, bg_pm: [f32; 4]) -> [f32; 4] {
        over_background(self.rgb.map(|c| c * exposure), self.trans, bg_pm)
    }
}

/// Accumulated premultiplied colour `rgb` with transmittance `trans` over a
/// premultiplied background.
#[inline(always)]
pub(crate) fn over_background(rgb: [f32; 3], trans: f32, bg_pm: [f32; 4]) -> [f32; 4] {
    [
        rgb[0] + trans * bg_pm[0],
        rgb[1] + trans * bg_pm[1],
        rgb[2] + trans * bg_pm[2],
        (1.0 - trans) + trans * bg_pm[3],
    ]
}
