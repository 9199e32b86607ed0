//! Ray casting with the illumination models: Algorithm 4.1 (ambient
//! scattering, with the emission term of Eq. 4.14), single scattering from
//! the transmittance caches, and ambient occlusion. The sample lattice, the
//! empty-space skipping and the early termination are the emission–absorption
//! model's ([`super::march`]); the models' caches are [`crate::illum`]'s.

use super::film::{count_samples, render_tiles, Image};
use super::march::march;
use super::options::{Region, RenderOptions};
use super::ray::{over_background, premultiplied, PixelRay};
use super::shading::Lighting;
use crate::camera::Camera;
use crate::cancel::Cancel;
use crate::geometry::{Ray, V3};
use crate::grid::{Grid, Scalar};
use crate::illum::{phase, Kind, Prepared, MAX_LIGHTS};
use crate::macrocell::MinMaxGrid;
use crate::normals::NormalVolume;
use crate::transfer::{rescale_segment, StepLut};
use crate::Result;
use std::f32::consts::PI;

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
struct History {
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

impl<T: Scalar> Illuminated<'_, T> {
    pub(crate) fn render(&self, region: Region, cancel: &Cancel) -> Result<Image> {
        render_tiles(region, cancel, |t| {
            let (x0, y0, x1, y1) = (t.x0, t.y0, t.x1, t.y1);
            let mut out = Vec::with_capacity((x1 - x0) * (y1 - y0));
            let mut history = History {
                points: Vec::with_capacity(256),
                cursor: 0,
            };
            for y in y0..y1 {
                for x in x0..x1 {
                    out.push(self.pixel(x, y, &mut history));
                }
            }
            out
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
        } = pr;
        history.restart(t0);
        let mut st = RayState {
            rgb: [0.0; 3],
            trans: 1.0,
            history,
        };
        let seg = |k: i64| pr.segment(k, dt);
        let view = -ray.dir;
        let taken = std::cell::Cell::new(0u64);
        // A directional light's angle to the ray, located on the table once.
        let mut angles = [(0usize, 0.0f32); MAX_LIGHTS];
        if let Some(slice) = self.prep.slice {
            for (a, l) in angles.iter_mut().zip(&self.prep.lights) {
                *a = slice.angle(l.dir.dot(view));
            }
        }
        let angles = &angles;
        march(
            &ray_v,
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
                    if tb <= ta {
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
                        taken.set(taken.get() + 8);
                        // SAFETY: `avx2` is set only when the CPU has AVX2 and FMA.
                        let e8 = unsafe {
                            crate::simd::classify8(g, &ray_v, t_base, dt, k, self.step_lut)
                        };
                        let [r8, g8, b8, a8] = e8;
                        if self.simd_ambient && a8.iter().any(|&a| a > 0.0) {
                            // Algorithm 4.1's light gathering in eight lanes,
                            // compositing per sample.
                            // SAFETY: as above.
                            let s8 = unsafe { self.ambient8(&ray, view, angles, t_base, k) };
                            for (l, &a) in a8.iter().enumerate() {
                                if a > 0.0 {
                                    let ta = t_base + (k + l as i64) as f32 * dt;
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
                            if a > 0.0 {
                                let ta = t_base + (k + l as i64) as f32 * dt;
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
        over_background(st.rgb, st.trans, bg_pm)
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
        let prep = self.prep;
        let il = prep.illum;
        let nl = il.lights.len();
        let radius = prep.radius_world;
        let scatter = il.albedo > 0.0;
        let a = e[3];
        let c = [e[0], e[1], e[2]];
        let p = ray.at(ta);
        let normal = self
            .lighting
            .and(self.normals)
            .map(|nv| nv.sample(ray_v.at(ta)));
        let mut cached = [0.0f32; MAX_LIGHTS + 1];
        // Light scattered toward the viewer (RGB), the transmittance it is
        // attenuated with on the way out, and the sample's own emission.
        let mut scattered = [0.0f32; 3];
        let mut t_out = st.trans;
        let mut own = [0.0f32; 3];
        let mut spec = [0.0f32; 3];
        let mut add_spec = |dir: V3, color: [f32; 3], vis: f32| {
            if let (Some(li), Some(n)) = (self.lighting, normal) {
                let s = li.highlight(n, -dir, view) * vis * a;
                for ch in 0..3 {
                    spec[ch] += s * color[ch];
                }
            }
        };
        match il.kind {
            Kind::Ao => {
                let occ = prep.occlusion.expect("prepared").sample(p);
                own = [c[0] * occ, c[1] * occ, c[2] * occ];
                if let (Some(li), Some(n)) = (self.lighting, normal) {
                    own = li.shade(own, a, n, view);
                }
            }
            Kind::Shadow => {
                prep.transmittance
                    .expect("prepared")
                    .sample_into(p, &mut cached);
                for (l, &vis) in self.prep.lights.iter().zip(&cached[..nl]) {
                    let (dir, color) = (l.travel(p), l.color);
                    if scatter {
                        let ph = 4.0 * PI * phase::hg(dir.dot(view), il.g) * vis;
                        for ch in 0..3 {
                            scattered[ch] += ph * color[ch];
                        }
                    }
                    add_spec(dir, color, vis);
                }
            }
            Kind::Ambient => {
                // Algorithm 4.1: attenuation from x_o = x' + r·view, the
                // sphere's exit toward the eye; the table at the optical
                // radius r σ̄_t and the angle to each light.
                if scatter {
                    t_out = st.history.at(ta - radius);
                }
                let slice = prep.slice.expect("prepared");
                prep.lit.expect("prepared").sample_into(p, &mut cached);
                let tau = cached[0];
                for ((l, &ld), &angle) in self.prep.lights.iter().zip(&cached[1..=nl]).zip(angles) {
                    let (dir, color) = (l.travel(p), l.color);
                    if scatter {
                        let lo = match l.point {
                            None => slice.lookup_at(angle, tau),
                            Some(_) => slice.lookup(dir.dot(view), tau),
                        };
                        let lo = lo * ld;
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
            own[ch] += spec[ch];
        }
        self.composite(st, ta, tb, e, scattered, own, t_out)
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
        let trans = st.trans;
        for ch in 0..3 {
            st.rgb[ch] +=
                t_out * il.albedo * e[ch] * scattered[ch] + trans * (emit * e[ch] + own[ch]);
        }
        st.trans *= 1.0 - e[3];
        if il.kind == Kind::Ambient && scatter {
            st.history.push(ta, trans, tb, st.trans);
            // Stop when the transmittance later samples read (r behind
            // them) is negligible.
            st.history.at(tb - radius) > stop_at
        } else {
            st.trans > stop_at
        }
    }
}

impl<T: Scalar> Illuminated<'_, T> {
    /// In-scattered radiance toward the viewer, `Σ_j C_j L̄_d,j 4π L̄o(θ_j,
    /// r σ̄_t)` (RGB), at the eight samples `t_base + (k + lane)·dt`: the
    /// light cache and the table through hardware gathers.
    #[cfg(fieldray_x86)]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn ambient8(
        &self,
        ray: &Ray,
        view: V3,
        angles: &[(usize, f32); MAX_LIGHTS],
        t_base: f32,
        k: i64,
    ) -> [[f32; 8]; 3] {
        use crate::simd::{cells, gather_f32, lerp, splat, to_array, F8};
        use std::arch::x86_64::*;
        let lit = self.prep.lit.expect("prepared");
        let slice = self.prep.slice.expect("prepared");
        let (values, n_theta, n_tau, tau_scale) = slice.raw();
        let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let t = _mm256_fmadd_ps(
            _mm256_add_ps(splat(k as f32), lanes),
            splat(self.dt),
            splat(t_base),
        );
        let (o, d) = (ray.origin, ray.dir);
        let p = [
            _mm256_fmadd_ps(t, splat(d.x), splat(o.x)),
            _mm256_fmadd_ps(t, splat(d.y), splat(o.y)),
            _mm256_fmadd_ps(t, splat(d.z), splat(o.z)),
        ];
        // The light cache: interleaved [τ, L̄_d per light].
        let ch = lit.channels;
        let inv = [
            1.0 / lit.spacing[0],
            1.0 / lit.spacing[1],
            1.0 / lit.spacing[2],
        ];
        let u = |a: usize| _mm256_mul_ps(_mm256_sub_ps(p[a], splat(lit.origin[a])), splat(inv[a]));
        let c = cells(lit.dims, u(0), u(1), u(2));
        let [nx, ny, _] = lit.dims;
        let base = _mm256_mullo_epi32(c.base, _mm256_set1_epi32(ch as i32));
        let (sy, sz) = (nx * ch, nx * ny * ch);
        let channel = |n: usize| {
            let g = |off: usize| {
                gather_f32(
                    &lit.data,
                    _mm256_add_epi32(base, _mm256_set1_epi32((off + n) as i32)),
                )
            };
            let c00 = lerp(g(0), g(ch), c.ax);
            let c10 = lerp(g(sy), g(sy + ch), c.ax);
            let c01 = lerp(g(sz), g(sz + ch), c.ax);
            let c11 = lerp(g(sz + sy), g(sz + sy + ch), c.ax);
            lerp(lerp(c00, c10, c.ay), lerp(c01, c11, c.ay), c.az)
        };
        // τ on the table's axis (NaN-safe clamps: the bound wins).
        let clamp = |x: F8, n: usize| {
            _mm256_min_ps(_mm256_max_ps(x, _mm256_setzero_ps()), splat((n - 1) as f32))
        };
        let ft = clamp(_mm256_mul_ps(channel(0), splat(tau_scale)), n_tau);
        let jt = _mm256_min_epi32(_mm256_cvttps_epi32(ft), _mm256_set1_epi32(n_tau as i32 - 2));
        let wt = _mm256_sub_ps(ft, _mm256_cvtepi32_ps(jt));
        let mut out = [_mm256_setzero_ps(); 3];
        for (j, l) in self.prep.lights.iter().enumerate() {
            let (ia, wa) = match l.point {
                None => (_mm256_set1_epi32(angles[j].0 as i32), splat(angles[j].1)),
                Some(q) => {
                    // θ per lane: acos(dir · view), dir = (p − q) / |p − q|.
                    let dx = [
                        _mm256_sub_ps(p[0], splat(q.x)),
                        _mm256_sub_ps(p[1], splat(q.y)),
                        _mm256_sub_ps(p[2], splat(q.z)),
                    ];
                    let len2 = _mm256_fmadd_ps(
                        dx[2],
                        dx[2],
                        _mm256_fmadd_ps(dx[1], dx[1], _mm256_mul_ps(dx[0], dx[0])),
                    );
                    let dot = _mm256_fmadd_ps(
                        dx[2],
                        splat(view.z),
                        _mm256_fmadd_ps(dx[1], splat(view.y), _mm256_mul_ps(dx[0], splat(view.x))),
                    );
                    let cos = _mm256_div_ps(dot, _mm256_sqrt_ps(_mm256_max_ps(len2, splat(1e-30))));
                    let fa = clamp(
                        _mm256_mul_ps(
                            acos8(cos),
                            splat((n_theta - 1) as f32 / std::f32::consts::PI),
                        ),
                        n_theta,
                    );
                    let ia = _mm256_min_epi32(
                        _mm256_cvttps_epi32(fa),
                        _mm256_set1_epi32(n_theta as i32 - 2),
                    );
                    (ia, _mm256_sub_ps(fa, _mm256_cvtepi32_ps(ia)))
                }
            };
            // values[i][j], θ-major: index i·n_tau + j.
            let k0 = _mm256_add_epi32(_mm256_mullo_epi32(ia, _mm256_set1_epi32(n_tau as i32)), jt);
            let at = |off: i32| gather_f32(values, _mm256_add_epi32(k0, _mm256_set1_epi32(off)));
            let a = lerp(at(0), at(1), wt);
            let b = lerp(at(n_tau as i32), at(n_tau as i32 + 1), wt);
            let lo = _mm256_mul_ps(lerp(a, b, wa), channel(1 + j));
            for (o, col) in out.iter_mut().zip(l.color) {
                *o = _mm256_fmadd_ps(lo, splat(col), *o);
            }
        }
        out.map(|v| to_array(v))
    }
}

/// `acos` in eight lanes (the polynomial of [`crate::illum::table::fast_acos`]).
#[cfg(fieldray_x86)]
#[target_feature(enable = "avx2,fma")]
unsafe fn acos8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use crate::simd::splat;
    use std::arch::x86_64::*;
    let a = _mm256_min_ps(_mm256_andnot_ps(splat(-0.0), x), splat(1.0));
    let p = _mm256_fmadd_ps(
        _mm256_fmadd_ps(
            _mm256_fmadd_ps(splat(-0.018_729_3), a, splat(0.074_261_0)),
            a,
            splat(-0.212_114_4),
        ),
        a,
        splat(std::f32::consts::FRAC_PI_2),
    );
    let r = _mm256_mul_ps(p, _mm256_sqrt_ps(_mm256_sub_ps(splat(1.0), a)));
    let neg = _mm256_cmp_ps::<_CMP_LT_OQ>(x, _mm256_setzero_ps());
    _mm256_blendv_ps(r, _mm256_sub_ps(splat(PI), r), neg)
}

/// The accumulating state of one ray.
struct RayState<'h> {
    rgb: [f32; 3],
    trans: f32,
    history: &'h mut History,
}
