//! Ray casting with the illumination models: Algorithm 4.1 (ambient
//! scattering, with the emission term of Eq. 4.14), single scattering from
//! the transmittance caches, and ambient occlusion. The sample lattice, the
//! empty-space skipping and the early termination are the emission–absorption
//! model's ([`super::march`]); the models' caches are [`crate::illum`]'s.

use super::film::{count_samples, each_pixel, render_tiles, Image};
use super::march::march;
use super::options::{Region, RenderOptions};
use super::ray::{premultiplied, Accum, PixelRay};
use super::shading::Lighting;
use crate::camera::Camera;
use crate::cancel::Cancel;
use crate::geometry::{Ray, V3};
use crate::grid::{Grid, Scalar};
use crate::illum::{Kind, ModelCaches, Prepared, MAX_LIGHTS};
use crate::macrocell::MinMaxGrid;
use crate::normals::NormalVolume;
use crate::transfer::{rescale_segment, StepLut};
use crate::Result;

/// Everything one illuminated render reads.
pub(crate) struct Illuminated<'a, T: Scalar> {
    pub(crate) grid: &'a Grid<'a, T>,
    pub(crate) camera: &'a Camera,
    pub(crate) opts: &'a RenderOptions,
    pub(crate) dt: f32,
    pub(crate) step_lut: &'a StepLut,
    pub(crate) normals: Option<&'a NormalVolume>,
    pub(crate) lighting: Option<&'a Lighting>,
    pub(crate) minmax: &'a MinMaxGrid,
    pub(crate) occupancy: Option<&'a [u8]>,
    pub(crate) prep: &'a Prepared<'a>,
    /// Classify eight samples at a time with the AVX2 + FMA kernels
    /// (checked at run time).
    #[cfg_attr(not(fieldray_x86), allow(dead_code))]
    pub(crate) classify8: bool,
    /// The ambient model without highlights or fill light: its light
    /// gathering runs in AVX2 lanes.
    #[cfg_attr(not(fieldray_x86), allow(dead_code))]
    pub(crate) simd_ambient: bool,
}

/// Transmittance along the ray as a function of t: the points where it
/// changed, so the ambient model can read it `r` behind the current sample.
pub(super) struct History {
    points: Vec<(f32, f32)>,
    cursor: usize,
}

impl History {
    /// Start a ray at `t0`, reusing the buffer.
    fn restart(&mut self, t0: f32) {
        self.points.clear();
        self.points.push((t0, 1.0));
        self.cursor = 0;
    }

    /// Record `T` just before a segment starting at `ta` and after it ends at `tb`.
    fn push(&mut self, ta: f32, t_before: f32, tb: f32, t_after: f32) {
        if self.points.last().is_some_and(|p| p.0 < ta) {
            self.points.push((ta, t_before));
        }
        self.points.push((tb, t_after));
    }

    /// `T` at `t` (queries must not decrease): constant before the first
    /// point, linear between points.
    pub(super) fn at(&mut self, t: f32) -> f32 {
        let p = &self.points;
        if t <= p[0].0 {
            return 1.0;
        }
        while self.cursor + 1 < p.len() && p[self.cursor + 1].0 <= t {
            self.cursor += 1;
        }
        let (ta, va) = p[self.cursor];
        match p.get(self.cursor + 1) {
            Some(&(tb, vb)) if tb > ta => va + (vb - va) * ((t - ta) / (tb - ta)),
            _ => va,
        }
    }
}

impl<T: Scalar> Illuminated<'_, T> {
    pub(crate) fn render(&self, region: Region, cancel: &Cancel) -> Result<Image> {
        render_tiles(region, cancel, |t| {
            let mut history = History {
                points: Vec::with_capacity(256),
                cursor: 0,
            };
            each_pixel(t, |x, y| self.pixel(x, y, &mut history))
        })
    }

    fn pixel(&self, x: usize, y: usize, history: &mut History) -> [f32; 4] {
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
        history.restart(t0);
        let mut st = RayState {
            acc: Accum::EMPTY,
            history,
        };
        let seg = |k: i64| pr.segment(k, dt);
        let view = -ray.dir;
        let taken = std::cell::Cell::new(0u64);
        // A directional light's angle to the ray, located on the table once.
        let mut angles = [(0usize, 0.0f32); MAX_LIGHTS];
        if let ModelCaches::Ambient { slice, .. } = self.prep.caches {
            for (a, l) in angles.iter_mut().zip(&self.prep.lights) {
                *a = slice.angle(l.dir.dot(view));
            }
        }
        let angles = &angles;
        march(
            &pr.ray_l,
            t0,
            t1,
            t_base,
            dt,
            self.minmax,
            self.occupancy,
            |k_from, k_to| {
                // A segment through the portable path (the ray's partial ends).
                let one = |st: &mut RayState, k: i64| -> bool {
                    taken.set(taken.get() + 1);
                    let (ta, tb) = seg(k);
                    if ta >= pr.own1 {
                        return false; // no later segment is the frame's
                    }
                    if tb <= ta || !pr.owns(ta) {
                        return true;
                    }
                    let e = rescale_segment(
                        self.step_lut.lookup(g.trilinear(ray_v.at(ta))),
                        tb - ta,
                        dt,
                    );
                    e[3] <= 0.0 || self.sample(st, &ray, &ray_v, view, angles, ta, tb, e)
                };
                #[cfg_attr(not(fieldray_x86), allow(unused_mut))]
                let mut k = k_from;
                #[cfg(fieldray_x86)]
                if self.classify8 {
                    while k < k_to && t_base + k as f32 * dt < t0 {
                        if !one(&mut st, k) {
                            return false;
                        }
                        k += 1;
                    }
                    // Eight full segments classified at once; only visible
                    // samples are lit.
                    while k + 8 <= k_to && t_base + (k + 8) as f32 * dt <= t1 {
                        // Outside the frame's own stretch (`own`): nothing
                        // to classify. (The groups of eight stay those of
                        // the whole ray, so owned samples keep their bits.)
                        if t_base + k as f32 * dt >= pr.own1 {
                            return false;
                        }
                        if t_base + (k + 7) as f32 * dt < pr.own0 {
                            k += 8;
                            continue;
                        }
                        taken.set(taken.get() + 8);
                        // SAFETY: `avx2` is set only when the CPU has AVX2 and FMA.
                        let e8 = unsafe {
                            crate::simd::classify8(g, &ray_v, t_base, dt, k, self.step_lut)
                        };
                        let [r8, g8, b8, a8] = e8;
                        let ambient8 = match self.prep.caches {
                            ModelCaches::Ambient { lit, slice, .. } if self.simd_ambient => {
                                Some((lit, slice))
                            }
                            _ => None,
                        };
                        if let (Some((lit, slice)), true) = (ambient8, a8.iter().any(|&a| a > 0.0))
                        {
                            // Algorithm 4.1's light gathering in eight lanes,
                            // compositing per sample.
                            // SAFETY: as above.
                            let s8 = unsafe {
                                super::ambient::gather8(
                                    self, lit, slice, &ray, view, angles, t_base, k,
                                )
                            };
                            for (l, &a) in a8.iter().enumerate() {
                                let ta = t_base + (k + l as i64) as f32 * dt;
                                if a > 0.0 && pr.owns(ta) {
                                    let t_out = st.history.at(ta - self.prep.radius_world);
                                    if !self.composite(
                                        &mut st,
                                        ta,
                                        ta + dt,
                                        [r8[l], g8[l], b8[l], a],
                                        [s8[0][l], s8[1][l], s8[2][l]],
                                        [0.0; 3],
                                        t_out,
                                    ) {
                                        return false;
                                    }
                                }
                            }
                            k += 8;
                            continue;
                        }
                        for (l, &a) in a8.iter().enumerate() {
                            let ta = t_base + (k + l as i64) as f32 * dt;
                            if a > 0.0 && pr.owns(ta) {
                                let e = [r8[l], g8[l], b8[l], a];
                                if !self.sample(&mut st, &ray, &ray_v, view, angles, ta, ta + dt, e)
                                {
                                    return false;
                                }
                            }
                        }
                        k += 8;
                    }
                }
                for k in k..k_to {
                    if !one(&mut st, k) {
                        return false;
                    }
                }
                true
            },
        );
        count_samples(taken.get());
        st.acc.over(o.exposure, bg_pm)
    }

    /// Light and composite one visible segment `[ta, tb]` with premultiplied
    /// colour and opacity `e`; false once the ray may stop.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn sample(
        &self,
        st: &mut RayState,
        ray: &Ray,
        ray_v: &Ray,
        view: V3,
        angles: &[(usize, f32); MAX_LIGHTS],
        ta: f32,
        tb: f32,
        e: [f32; 4],
    ) -> bool {
        let s = Sample {
            p: ray.at(ta),
            ta,
            view,
            normal: self
                .lighting
                .and(self.normals)
                .map(|nv| nv.sample(ray_v.at(ta), [0; 3])),
            c: [e[0], e[1], e[2]],
            a: e[3],
        };
        let lit = match self.prep.caches {
            ModelCaches::Shadow { transmittance } => super::shadow::light(self, transmittance, &s),
            ModelCaches::Ao { occlusion } => super::ao::light(self, occlusion, &s),
            ModelCaches::Ambient {
                lit,
                slice,
                occlusion,
            } => super::ambient::light(self, lit, slice, occlusion, &s, st.history, angles),
        };
        let t_out = lit.t_out.unwrap_or(st.acc.trans);
        self.composite(st, ta, tb, e, lit.scattered, lit.own, t_out)
    }

    /// Add the Blinn–Phong highlight of a light travelling along `dir` with
    /// `color`, seen through visibility `vis`, to `spec` (with shading on).
    #[inline(always)]
    pub(super) fn highlight(
        &self,
        s: &Sample,
        dir: V3,
        color: [f32; 3],
        vis: f32,
        spec: &mut [f32; 3],
    ) {
        if let (Some(li), Some(n)) = (self.lighting, s.normal) {
            let h = li.highlight(n, -dir, s.view) * vis * s.a;
            for ch in 0..3 {
                spec[ch] += h * color[ch];
            }
        }
    }

    /// Add one segment's scattered light (attenuated by `t_out`), emission
    /// and `own` (occlusion-shaded colour, highlights; attenuated by the
    /// transmittance) and update the transmittance; false once the ray may stop.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn composite(
        &self,
        st: &mut RayState,
        ta: f32,
        tb: f32,
        e: [f32; 4],
        scattered: [f32; 3],
        own: [f32; 3],
        t_out: f32,
    ) -> bool {
        let il = self.prep.illum;
        let radius = self.prep.radius_world;
        let stop_at = 1.0 - self.opts.early_termination;
        let scatter = il.albedo > 0.0;
        let emit = (1.0 - il.albedo) * il.emission;
        let trans = st.acc.trans;
        for ch in 0..3 {
            st.acc.rgb[ch] +=
                t_out * il.albedo * e[ch] * scattered[ch] + trans * (emit * e[ch] + own[ch]);
        }
        st.acc.trans *= 1.0 - e[3];
        if il.kind == Kind::Ambient && scatter {
            st.history.push(ta, trans, tb, st.acc.trans);
            // Stop when the transmittance later samples read (r behind
            // them) is negligible.
            st.history.at(tb - radius) > stop_at
        } else {
            st.acc.trans > stop_at
        }
    }
}

/// One visible sample as the models see it: world position and parameter,
/// the direction to the eye, the shading normal (with shading on), and its
/// premultiplied colour and opacity.
pub(super) struct Sample {
    pub(super) p: V3,
    pub(super) ta: f32,
    pub(super) view: V3,
    pub(super) normal: Option<V3>,
    pub(super) c: [f32; 3],
    pub(super) a: f32,
}

/// What a sample adds: light scattered toward the viewer, the transmittance
/// that light leaves the volume with (`None`: the ray's own, at the sample),
/// and the sample's own colour (occlusion-shaded, highlights), which the
/// ray's transmittance attenuates.
pub(super) struct Light {
    pub(super) scattered: [f32; 3],
    pub(super) t_out: Option<f32>,
    pub(super) own: [f32; 3],
}

/// The accumulating state of one ray: what it gathered, and the history of
/// its transmittance (read by the ambient model).
struct RayState<'h> {
    acc: Accum,
    history: &'h mut History,
}
