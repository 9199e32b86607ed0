//! How surfaces scatter light: diffuse (Lambert), mirror, and dielectric
//! interfaces, smooth (Fresnel's equations) or rough (the GGX microfacet
//! model of Walter et al. 2007), their indices taken from the media on
//! either side at the point hit (Fresnel with the local `n`).
//!
//! Directions point away from the surface: `wi` towards where the light
//! comes from, `wo` towards where it goes; `ni` and `no` are the indices on
//! their sides. The transmission BSDF is the radiance one, non-symmetric:
//! `f(wi, wo) / no² = f(wo, wi) / ni²` (Veach's generalized reciprocity).
//! A photon carries flux, whose share leaving in `wo` is `f(wi, wo) cos θo`:
//! the `n²` of the radiance cancels the compression of solid angle, so a
//! smooth interface passes `1 − F` of a photon's flux whatever the indices.

use super::index::{add, basis, dot, norm, scale, sub, P3};
use std::f64::consts::PI;

/// A surface's scattering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bsdf {
    /// Lambertian reflection of `albedo` (opaque).
    Diffuse { albedo: f64 },
    /// A perfect mirror of `reflectance` (opaque).
    Mirror { reflectance: f64 },
    /// The interface of a closed shape's interior medium with the medium
    /// outside; `roughness` is GGX's α (0: smooth).
    Dielectric { roughness: f64 },
}

/// Fresnel's reflectance for unpolarized light from index `n1` into `n2`
/// at incidence cosine `cos_i` (1 beyond the critical angle).
pub fn fresnel_reflectance(cos_i: f64, n1: f64, n2: f64) -> f64 {
    let cos_i = cos_i.abs().min(1.0);
    let sin_t = n1 / n2 * (1.0 - cos_i * cos_i).max(0.0).sqrt();
    if sin_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin_t * sin_t).sqrt();
    let rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t);
    let rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i);
    0.5 * (rs * rs + rp * rp)
}

/// `wi` mirrored about the unit `n` (both away from the surface).
#[inline]
pub fn reflect(wi: P3, n: P3) -> P3 {
    sub(scale(n, 2.0 * dot(wi, n)), wi)
}

/// `wi` (away from the surface, on the side of `n`'s sign) refracted
/// through the interface of unit normal `n` from index `ni` into `nt`:
/// the transmitted direction away from the surface on the other side, or
/// `None` beyond the critical angle.
pub fn refract_through(wi: P3, n: P3, ni: f64, nt: f64) -> Option<P3> {
    let c = dot(wi, n);
    let n = if c < 0.0 { scale(n, -1.0) } else { n };
    let c = c.abs();
    let eta = ni / nt;
    let k = 1.0 - eta * eta * (1.0 - c * c);
    if k < 0.0 {
        return None;
    }
    let t = sub(scale(n, eta * c - k.sqrt()), scale(wi, eta));
    Some(scale(t, 1.0 / norm(t)))
}

/// GGX's normal distribution for `cos θh` (per unit projected area).
fn ggx_d(cos_h: f64, a: f64) -> f64 {
    if cos_h <= 0.0 {
        return 0.0;
    }
    let c2 = cos_h * cos_h;
    let t = c2 * (a * a - 1.0) + 1.0;
    a * a / (PI * t * t)
}

/// Smith's masking for GGX of direction `v` about the microfacet `h`.
fn ggx_g1(v: P3, h: P3, n: P3, a: f64) -> f64 {
    let (vn, vh) = (dot(v, n), dot(v, h));
    if vh * vn <= 0.0 {
        return 0.0;
    }
    let c2 = (vn * vn).min(1.0);
    let tan2 = (1.0 - c2) / c2;
    2.0 / (1.0 + (1.0 + a * a * tan2).sqrt())
}

/// The rough dielectric's BSDF `f(wi, wo)` (per steradian, radiance) at
/// an interface with index `ni` on wi's side and `nt` beyond: reflection
/// when both lie on one side of `n`, else transmission into `nt`.
pub fn ggx_eval(wi: P3, wo: P3, n: P3, ni: f64, nt: f64, a: f64) -> f64 {
    let (ci, co) = (dot(wi, n), dot(wo, n));
    if ci == 0.0 || co == 0.0 {
        return 0.0;
    }
    if ci * co > 0.0 {
        let h = add(wi, wo);
        let h = scale(h, 1.0 / norm(h));
        let ns = if ci > 0.0 { n } else { scale(n, -1.0) };
        let f = fresnel_reflectance(dot(wi, h), ni, nt);
        let g = ggx_g1(wi, h, ns, a) * ggx_g1(wo, h, ns, a);
        return f * ggx_d(dot(h, ns), a) * g / (4.0 * ci.abs() * co.abs());
    }
    let no = nt;
    // Walter et al.'s transmission half vector, towards the denser side's
    // normal flipped to n's orientation.
    let h = add(scale(wi, ni), scale(wo, no));
    let len = norm(h);
    if len == 0.0 {
        return 0.0;
    }
    let mut h = scale(h, -1.0 / len);
    if dot(h, n) < 0.0 {
        h = scale(h, -1.0);
    }
    let (ih, oh) = (dot(wi, h), dot(wo, h));
    let denom = ni * ih + no * oh;
    if denom == 0.0 || ih * oh >= 0.0 {
        return 0.0;
    }
    let f = fresnel_reflectance(ih, ni, no);
    let g = ggx_g1(wi, h, n, a) * ggx_g1(wo, h, n, a);
    (ih * oh).abs() / (ci * co).abs() * no * no * (1.0 - f) * ggx_d(dot(h, n), a) * g
        / (denom * denom)
}

/// Sample the rough dielectric for a photon arriving from `wi` (index
/// `ni` there, `nt` beyond): a microfacet normal from `D(h) |h·n|`, then
/// reflection with Fresnel's probability, else refraction. Returns the
/// outgoing direction, whether it crossed, and the flux weight
/// `|wi·h| G / (|wi·n| |h·n|)` (`f(wi, wo) |cos θo|` / pdf), or `None`
/// where the sample leaves on the wrong side (absorbed by the masking).
pub fn ggx_sample(wi: P3, n: P3, ni: f64, nt: f64, a: f64, u: [f64; 3]) -> Option<(P3, bool, f64)> {
    let ci = dot(wi, n);
    if ci == 0.0 {
        return None;
    }
    let ns = if ci > 0.0 { n } else { scale(n, -1.0) };
    // tan²θh = α² u / (1 − u): the GGX density of D(h) cos θh.
    let tan2 = a * a * u[0] / (1.0 - u[0]).max(1e-12);
    let cos_h = 1.0 / (1.0 + tan2).sqrt();
    let sin_h = (1.0 - cos_h * cos_h).max(0.0).sqrt();
    let phi = 2.0 * PI * u[1];
    let (t, b) = basis(ns);
    let h = add(
        scale(ns, cos_h),
        add(scale(t, sin_h * phi.cos()), scale(b, sin_h * phi.sin())),
    );
    let ih = dot(wi, h);
    if ih <= 0.0 {
        return None;
    }
    let f = fresnel_reflectance(ih, ni, nt);
    let (wo, crossed) = if u[2] < f {
        (reflect(wi, h), false)
    } else {
        match refract_through(wi, h, ni, nt) {
            Some(w) => (w, true),
            None => (reflect(wi, h), false),
        }
    };
    let co = dot(wo, ns);
    if (co > 0.0) == crossed || co == 0.0 {
        return None;
    }
    let g = ggx_g1(wi, h, ns, a) * ggx_g1(wo, h, ns, a);
    Some((wo, crossed, ih * g / (ci.abs() * cos_h)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn sphere_dir(u1: f64, u2: f64) -> P3 {
        let z = 1.0 - 2.0 * u1;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let p = 2.0 * PI * u2;
        [r * p.cos(), r * p.sin(), z]
    }

    #[test]
    fn fresnel_meets_its_closed_forms() {
        let r0 = ((1.5f64 - 1.0) / 2.5).powi(2);
        assert!((fresnel_reflectance(1.0, 1.0, 1.5) - r0).abs() < 1e-15);
        assert!((fresnel_reflectance(1.0, 1.5, 1.0) - r0).abs() < 1e-15);
        // Beyond the critical angle of glass → air: total reflection.
        let crit = (1.0f64 / 1.5).asin();
        assert_eq!(fresnel_reflectance((crit + 0.01).cos(), 1.5, 1.0), 1.0);
        assert!(fresnel_reflectance((crit - 0.01).cos(), 1.5, 1.0) < 1.0);
        // Brewster's angle: the p-polarized part vanishes, R = Rs / 2.
        let b = 1.5f64.atan();
        let (ci, ct) = (b.cos(), (b.sin() / 1.5).asin().cos());
        let rs = ((ci - 1.5 * ct) / (ci + 1.5 * ct)).powi(2);
        assert!((fresnel_reflectance(ci, 1.0, 1.5) - rs / 2.0).abs() < 1e-12);
        // Snell: n1 sin θ1 = n2 sin θ2.
        let wi = [0.6, 0.0, 0.8];
        let t = refract_through(wi, [0.0, 0.0, 1.0], 1.0, 1.33).unwrap();
        assert!(t[2] < 0.0 && (0.6 - 1.33 * t[0].abs()).abs() < 1e-12 && t[0] < 0.0);
        assert!(refract_through([0.9, 0.0, 0.4359], [0.0, 0.0, 1.0], 1.5, 1.0).is_none());
    }

    /// Reflection is reciprocal, transmission obeys `f(wi, wo)/no² =
    /// f(wo, wi)/ni²`, and neither creates energy.
    #[test]
    fn ggx_is_reciprocal_and_conserves_energy() {
        let n = [0.0, 0.0, 1.0];
        let mut rng = Stream::new(5, 0);
        let mut u = || rng.next_f32() as f64;
        for a in [0.1, 0.3, 0.7] {
            for _ in 0..2000 {
                let (wi, wo) = (sphere_dir(u(), u()), sphere_dir(u(), u()));
                // Index 1 above the surface, 1.5 below.
                let side = |w: P3| if w[2] > 0.0 { (1.0, 1.5) } else { (1.5, 1.0) };
                let ((ni, nti), (no, nto)) = (side(wi), side(wo));
                let f = ggx_eval(wi, wo, n, ni, nti, a);
                let b = ggx_eval(wo, wi, n, no, nto, a);
                assert!(f >= 0.0 && f.is_finite());
                assert!(
                    (f / (no * no) - b / (ni * ni)).abs() <= 1e-9 * (1.0 + f),
                    "{a} {wi:?} {wo:?}: {f} vs {b}"
                );
            }
        }
    }

    /// `∫ f cos dωo` by uniform sphere sampling equals the mean flux weight
    /// of the importance sampler (the two are independent: a wrong density
    /// or a wrong weight shows), and stays below 1.
    #[test]
    fn ggx_sampling_weights_match_the_integral_of_the_bsdf() {
        let n = [0.0, 0.0, 1.0];
        let mut rng = Stream::new(9, 1);
        let mut u = || rng.next_f32() as f64;
        for (a, ni, nt, theta) in [
            (0.2, 1.0, 1.5, 0.3),
            (0.5, 1.5, 1.0, 0.5),
            (0.35, 1.0, 1.33, 1.2),
        ] {
            let wi = [f64::sin(theta), 0.0, f64::cos(theta)];
            let m = 1_000_000;
            let (mut integral, mut crossed_i) = (0.0, 0.0);
            for _ in 0..m {
                let wo = sphere_dir(u(), u());
                // The share of the flux from wi that leaves in wo.
                let v = ggx_eval(wi, wo, n, ni, nt, a) * wo[2].abs() * 4.0 * PI;
                integral += v;
                if wo[2] < 0.0 {
                    crossed_i += v;
                }
            }
            let (integral, crossed_i) = (integral / m as f64, crossed_i / m as f64);
            let (mut mean, mut crossed_s) = (0.0, 0.0);
            let k = 1_000_000;
            for _ in 0..k {
                if let Some((_, crossed, w)) = ggx_sample(wi, n, ni, nt, a, [u(), u(), u()]) {
                    mean += w;
                    if crossed {
                        crossed_s += w;
                    }
                }
            }
            let (mean, crossed_s) = (mean / k as f64, crossed_s / k as f64);
            assert!(integral <= 1.0 + 0.02, "{a}: {integral}");
            assert!(
                (integral - mean).abs() < 0.02,
                "{a} {ni} {nt}: {integral} vs {mean}"
            );
            assert!(
                (crossed_i - crossed_s).abs() < 0.02,
                "{a}: transmitted {crossed_i} vs {crossed_s}"
            );
        }
    }
}
