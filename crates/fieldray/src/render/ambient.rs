//! Ambient volume scattering (thesis Section 4.4, Algorithm 4.1): light
//! scattered in the sphere of radius r around a sample, from the
//! pre-integrated table at the optical radius r σ̄_t and each light's angle
//! to the eye, fed by the radiance that tube marching distributed (the
//! `lit` cache), attenuated from the sphere's exit toward the eye.

use super::illuminated::{History, Illuminated, Light, Sample};
#[cfg(fieldray_x86)]
use crate::geometry::{Ray, V3};
use crate::grid::Scalar;
use crate::illum::table::PhaseSlice;
use crate::illum::{Field, MAX_LIGHTS};
#[cfg(fieldray_x86)]
use std::f32::consts::PI;

/// The ambient model at one sample; `history` holds the ray's
/// transmittance so far, `angles` each directional light's place on the
/// table's angle axis.
#[inline(always)]
pub(super) fn light<T: Scalar>(
    r: &Illuminated<'_, T>,
    lit: &Field,
    slice: &PhaseSlice,
    occlusion: Option<&Field>,
    s: &Sample,
    history: &mut History,
    angles: &[(usize, f32); MAX_LIGHTS],
) -> Light {
    let il = r.prep.illum;
    let nl = il.lights.len();
    let scatter = il.albedo > 0.0;
    // Algorithm 4.1: attenuation from x_o = x' + r·view, the sphere's exit
    // toward the eye; the table at the optical radius r σ̄_t and the angle
    // to each light.
    let t_out = scatter.then(|| history.at(s.ta - r.prep.radius_world));
    let mut cached = [0.0f32; MAX_LIGHTS + 1];
    lit.sample_into(s.p, &mut cached);
    let tau = cached[0];
    let (mut scattered, mut spec) = ([0.0f32; 3], [0.0f32; 3]);
    for ((l, &ld), &angle) in r.prep.lights.iter().zip(&cached[1..=nl]).zip(angles) {
        let (dir, color) = (l.travel(s.p), l.color);
        if scatter {
            let lo = match l.point {
                None => slice.lookup_at(angle, tau),
                Some(_) => slice.lookup(dir.dot(s.view), tau),
            } * ld;
            for ch in 0..3 {
                scattered[ch] += lo * color[ch];
            }
        }
        r.highlight(s, dir, color, ld, &mut spec);
    }
    let mut own = spec;
    if let Some(occ) = occlusion {
        let occ = il.ao_fill * occ.sample(s.p);
        for (o, c) in own.iter_mut().zip(s.c) {
            *o += c * occ;
        }
    }
    Light {
        scattered,
        t_out,
        own,
    }
}

/// In-scattered radiance toward the viewer, `Σ_j C_j L̄_d,j 4π L̄o(θ_j,
/// r σ̄_t)` (RGB), at the eight samples `t_base + (k + lane)·dt`: the
/// light cache and the table through hardware gathers.
#[cfg(fieldray_x86)]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gather8<T: Scalar>(
    r: &Illuminated<'_, T>,
    lit: &Field,
    slice: &PhaseSlice,
    ray: &Ray,
    view: V3,
    angles: &[(usize, f32); MAX_LIGHTS],
    t_base: f32,
    k: i64,
) -> [[f32; 8]; 3] {
    use crate::simd::{cells, gather_f32, lerp, splat, to_array, F8};
    use std::arch::x86_64::*;
    let (values, n_theta, n_tau, tau_scale) = slice.raw();
    let lanes = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let t = _mm256_fmadd_ps(
        _mm256_add_ps(splat(k as f32), lanes),
        splat(r.dt),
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
    let (frame, offset) = lit.frame();
    let u = |a: usize| _mm256_mul_ps(_mm256_sub_ps(p[a], splat(frame[a])), splat(inv[a]));
    let c = cells(lit.dims, offset, u(0), u(1), u(2));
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
    for (j, l) in r.prep.lights.iter().enumerate() {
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
