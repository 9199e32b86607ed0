//! Ray casting with the illumination models: Algorithm 4.1 (ambient
//! scattering, with the emission term of Eq. 4.14), single scattering from
//! the transmittance caches, and ambient occlusion. The sample lattice, the
//! empty-space skipping and the early termination are the emission–absorption
//! renderer's ([`crate::dvr::march`]).

use super::{phase, Light, Model, Prepared};
use crate::camera::Camera;
use crate::cancel::Cancel;
use crate::dvr::{march, render_tiles, Lighting, RenderOptions};
use crate::geometry::{Ray, V3};
use crate::grid::{Grid, Scalar};
use crate::macrocell::MinMaxGrid;
use crate::normals::NormalVolume;
use crate::transfer::{rescale_segment, StepLut};
use crate::{rng, Result};
use std::f32::consts::PI;

/// Everything one illuminated render reads.
pub(crate) struct Scene<'a, T: Scalar> {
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
}

/// Transmittance along the ray as a function of t: the points where it
/// changed, so the ambient model can read it `r` behind the current sample.
struct History {
    points: Vec<(f32, f32)>,
    cursor: usize,
}

impl History {
    fn new(t0: f32) -> Self {
        Self {
            points: vec![(t0, 1.0)],
            cursor: 0,
        }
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
    fn at(&mut self, t: f32) -> f32 {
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

impl<T: Scalar> Scene<'_, T> {
    pub(crate) fn render(&self, cancel: &Cancel) -> Result<Vec<f32>> {
        let o = self.opts;
        render_tiles(o.width, o.height, cancel, |x0, y0, x1, y1| {
            let mut out = Vec::with_capacity((x1 - x0) * (y1 - y0));
            for y in y0..y1 {
                for x in x0..x1 {
                    out.push(self.pixel(x, y));
                }
            }
            out
        })
    }

    fn pixel(&self, x: usize, y: usize) -> [f32; 4] {
        let o = self.opts;
        let g = self.grid;
        let prep = self.prep;
        let il = prep.illum;
        let dt = self.dt;
        let bg = o.background;
        let bg_pm = [bg[0] * bg[3], bg[1] * bg[3], bg[2] * bg[3], bg[3]];
        let ray = self
            .camera
            .ray(x as f32 + 0.5, y as f32 + 0.5, o.width, o.height);
        let Some((t0, t1)) = g.bounds().intersect(&ray) else {
            return bg_pm;
        };
        let t_base = if o.jitter {
            t0 - (1.0 - rng::uniform(o.seed, (y * o.width + x) as u64)) * dt
        } else {
            t0
        };
        let ray_v = Ray {
            origin: g.to_voxel(ray.origin),
            dir: ray.dir.div_elem(g.spacing()),
        };
        let view = -ray.dir;
        let stop_at = 1.0 - o.early_termination;
        let radius = prep.radius_world;
        let scatter = il.albedo > 0.0;
        let emit = (1.0 - il.albedo) * il.emission;
        let mut rgb = [0.0f32; 3];
        let mut trans = 1.0f32;
        let mut history = History::new(t0);
        let seg = |k: i64| {
            (
                (t_base + k as f32 * dt).max(t0),
                (t_base + (k + 1) as f32 * dt).min(t1),
            )
        };
        // Per light: travel direction, colour and the visibility cache.
        let light_at = |l: &Light, p: V3| (l.travel(p), l.color());
        march(
            &ray_v,
            t0,
            t1,
            t_base,
            dt,
            self.minmax,
            self.occupancy,
            |k_from, k_to| {
                for k in k_from..k_to {
                    let (ta, tb) = seg(k);
                    if tb <= ta {
                        continue;
                    }
                    let u = ray_v.at(ta);
                    let e = rescale_segment(self.step_lut.lookup(g.trilinear(u)), tb - ta, dt);
                    let a = e[3];
                    if a <= 0.0 {
                        continue;
                    }
                    let c = [e[0], e[1], e[2]];
                    let p = ray.at(ta);
                    let normal = self.lighting.and(self.normals).map(|nv| nv.sample(u));
                    // Light arriving toward the viewer (RGB) and the
                    // transmittance it is attenuated with on the way out.
                    let mut scattered = [0.0f32; 3];
                    let mut t_out = trans;
                    let mut spec = [0.0f32; 3];
                    let mut add_spec = |dir: V3, color: [f32; 3], vis: f32| {
                        if let (Some(li), Some(n)) = (self.lighting, normal) {
                            let s = li.highlight(n, -dir, view) * vis * a;
                            for ch in 0..3 {
                                spec[ch] += s * color[ch];
                            }
                        }
                    };
                    let mut own = [0.0f32; 3];
                    match il.model {
                        Model::Ao => {
                            let occ = prep.occlusion.expect("prepared").sample(p);
                            own = [c[0] * occ, c[1] * occ, c[2] * occ];
                            if let (Some(li), Some(n)) = (self.lighting, normal) {
                                own = li.shade(own, a, n, view);
                            }
                        }
                        Model::Shadow => {
                            for (l, cache) in il.lights.iter().zip(prep.transmittance) {
                                let (dir, color) = light_at(l, p);
                                let vis = cache.sample(p);
                                if scatter {
                                    let ph = 4.0 * PI * phase::hg(dir.dot(view), il.g) * vis;
                                    for ch in 0..3 {
                                        scattered[ch] += ph * color[ch];
                                    }
                                }
                                add_spec(dir, color, vis);
                            }
                        }
                        Model::Ambient => {
                            // x_o = x' + r·view: the sphere's exit toward the eye.
                            if scatter {
                                t_out = history.at(ta - radius);
                            }
                            let slice = prep.slice.expect("prepared");
                            let tau = if scatter {
                                radius * prep.ambient.expect("prepared").sample(p)
                            } else {
                                0.0
                            };
                            for (l, cache) in il.lights.iter().zip(prep.radiance) {
                                let (dir, color) = light_at(l, p);
                                let ld = cache.sample(p - dir * radius);
                                if scatter {
                                    let lo = 4.0 * PI * slice.lookup(dir.dot(view), tau) * ld;
                                    for ch in 0..3 {
                                        scattered[ch] += lo * color[ch];
                                    }
                                }
                                add_spec(dir, color, ld);
                            }
                            if il.ao_fill > 0.0 {
                                let occ = il.ao_fill * prep.occlusion.expect("prepared").sample(p);
                                own = [c[0] * occ, c[1] * occ, c[2] * occ];
                            }
                        }
                    }
                    for ch in 0..3 {
                        rgb[ch] += t_out * il.albedo * c[ch] * scattered[ch]
                            + trans * (emit * c[ch] + own[ch] + spec[ch]);
                    }
                    let before = trans;
                    trans *= 1.0 - a;
                    if il.model == Model::Ambient && scatter {
                        history.push(ta, before, tb, trans);
                        // Stop when the transmittance later samples read
                        // (r behind them) is negligible.
                        if history.at(tb - radius) <= stop_at {
                            return false;
                        }
                    } else if trans <= stop_at {
                        return false;
                    }
                }
                true
            },
        );
        [
            rgb[0] + trans * bg_pm[0],
            rgb[1] + trans * bg_pm[1],
            rgb[2] + trans * bg_pm[2],
            (1.0 - trans) + trans * bg_pm[3],
        ]
    }
}
