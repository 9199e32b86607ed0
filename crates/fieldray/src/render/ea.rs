//! The emission–absorption model (thesis ch. 2.2.4, Eqs. 2.35–2.42; ch.
//! 2.3.2): front-to-back compositing of `L_q` and `α = 1 − exp(−σ_t Δ)` per
//! segment (from a per-step table, no `exp` per sample), or of
//! pre-integrated segments, optionally Blinn–Phong shaded with the
//! precomputed per-voxel normals.
//!
//! With AVX2 + FMA ([`crate::cpu`]) and per-sample classification the eight
//! rays of each 4 × 2 block of pixels march together ([`super::packet`]:
//! the same samples, the packet leaping over invisible blocks as a whole);
//! otherwise, and with pre-integration, the portable per-ray path below.

use super::film::{count_samples, each_pixel, render_tiles, Image};
use super::march::march;
use super::options::{Region, RenderOptions};
use super::ray::{premultiplied, Accum, PixelRay};
use super::shading::Lighting;
use crate::camera::Camera;
use crate::cancel::Cancel;
use crate::grid::{Grid, Scalar};
use crate::macrocell::MinMaxGrid;
use crate::normals::NormalVolume;
use crate::transfer::{rescale_segment, Classify};
use crate::Result;
use std::cell::Cell;

/// Everything one emission–absorption frame reads.
pub(crate) struct Ea<'a, T: Scalar> {
    pub(crate) grid: &'a Grid<'a, T>,
    pub(crate) camera: &'a Camera,
    pub(crate) opts: &'a RenderOptions,
    pub(crate) dt: f32,
    pub(crate) classify: Classify<'a>,
    pub(crate) normals: Option<&'a NormalVolume>,
    pub(crate) lighting: Option<Lighting>,
    pub(crate) minmax: &'a MinMaxGrid,
    pub(crate) occupancy: Option<&'a [u8]>,
    /// Use the AVX2 + FMA ray packets (CPU support checked, grid small enough).
    #[cfg_attr(not(fieldray_x86), allow(dead_code))]
    pub(crate) packets: bool,
    /// The packets load cell corners by hardware gathers (else one load per
    /// lane and row), as measured for this CPU (chosen before the tiles run).
    #[cfg_attr(not(fieldray_x86), allow(dead_code))]
    pub(crate) gather: bool,
}

/// How many segments ahead the portable ray caster prefetches the volume.
const PREFETCH_AHEAD: i64 = 8;

impl<T: Scalar> Ea<'_, T> {
    pub(crate) fn render(&self, region: Region, cancel: &Cancel) -> Result<Image> {
        render_tiles(region, cancel, |t| self.tile(t))
    }

    /// Render the pixels of `t`, row-major: through the ray packets where
    /// they apply, else the portable path.
    fn tile(&self, t: Region) -> Vec<[f32; 4]> {
        #[cfg(fieldray_x86)]
        if let (true, Classify::Steps(lut)) = (self.packets, self.classify) {
            // SAFETY: `packets` is set only when the CPU has AVX2 and FMA.
            return unsafe { self.tile_packets(t, lut) };
        }
        each_pixel(t, |x, y| self.pixel(x, y))
    }

    /// One pixel: its ray composited front to back over the background.
    #[inline(always)]
    fn pixel(&self, x: usize, y: usize) -> [f32; 4] {
        let o = self.opts;
        let g = self.grid;
        let dt = self.dt;
        let bg_pm = premultiplied(o.background);
        let Some(pr) = PixelRay::new(self.camera, g, o, dt, x, y) else {
            return bg_pm;
        };
        let PixelRay {
            ray,
            ray_v,
            t0,
            t1,
            t_base,
            ..
        } = pr;
        let view = -ray.dir;
        let stop_at = 1.0 - o.early_termination;
        let mut acc = Accum::EMPTY;
        // Pre-integration carries the back sample of segment k to k + 1.
        let mut carried: Option<(i64, f32)> = None;
        let taken = Cell::new(0u64);
        let seg = |k: i64| pr.segment(k, dt);
        // Cache hint for the cell of segment k: memory latency, not arithmetic,
        // bounds large volumes.
        let prefetch = |k: i64| {
            let p = ray_v.at(seg(k).0);
            g.prefetch(p);
            if let Some(nv) = self.normals.filter(|_| self.lighting.is_some()) {
                nv.prefetch(p, g.offset());
            }
        };
        // Composite one segment's premultiplied colour and opacity `e` (for a
        // full step) over `[ta, tb]`; false once the ray is opaque enough.
        let composite = |acc: &mut Accum, e: [f32; 4], ta: f32, tb: f32| -> bool {
            if e[3] <= 0.0 || tb <= ta || !pr.owns(ta) {
                return true;
            }
            let e = rescale_segment(e, tb - ta, dt);
            let (mut c, alpha) = ([e[0], e[1], e[2]], e[3]);
            if let (Some(light), Some(nv)) = (&self.lighting, self.normals) {
                c = light.shade(c, alpha, nv.sample(ray_v.at(ta), g.offset()), view);
            }
            acc.add([c[0], c[1], c[2], alpha]);
            acc.trans > stop_at
        };
        march(
            &pr.ray_l,
            t0,
            t1,
            t_base,
            dt,
            self.minmax,
            self.occupancy,
            |k_from, k_to| {
                // One segment through the portable path (any model).
                let mut one = |acc: &mut Accum, k: i64| -> bool {
                    let (ta, tb) = seg(k);
                    if tb <= ta {
                        return true;
                    }
                    taken.set(taken.get() + 1);
                    let e = match self.classify {
                        Classify::Steps(lut) => lut.lookup(g.trilinear(ray_v.at(ta))),
                        Classify::Preintegrated(table) => {
                            let sf = match carried {
                                Some((ck, s)) if ck == k => s,
                                _ => g.trilinear(ray_v.at(ta)),
                            };
                            let sb = g.trilinear(ray_v.at(tb));
                            carried = Some((k + 1, sb));
                            table.lookup(sf, sb)
                        }
                    };
                    composite(acc, e, ta, tb)
                };
                let mut k = k_from;
                if let Classify::Steps(lut) = self.classify {
                    // Four samples at a time (the portable path): interpolation and
                    // look-up in SIMD lanes.
                    while k + 4 <= k_to {
                        prefetch(k + PREFETCH_AHEAD);
                        taken.set(taken.get() + 4);
                        let (mut px, mut py, mut pz) = ([0.0f32; 4], [0.0f32; 4], [0.0f32; 4]);
                        for l in 0..4 {
                            let p = ray_v.at(seg(k + l as i64).0);
                            (px[l], py[l], pz[l]) = (p.x, p.y, p.z);
                        }
                        let e4 = lut.lookup4(g.trilinear4(px, py, pz));
                        for (l, e) in e4.into_iter().enumerate() {
                            let (ta, tb) = seg(k + l as i64);
                            if !composite(&mut acc, e, ta, tb) {
                                return false;
                            }
                        }
                        k += 4;
                    }
                }
                for k in k..k_to {
                    if !one(&mut acc, k) {
                        return false;
                    }
                }
                true
            },
        );
        count_samples(taken.get());
        acc.over(o.exposure, bg_pm)
    }
}
