//! The Henyey–Greenstein phase function (thesis Eq. 2.20) and its importance
//! sampling (Pharr & Humphreys, ch. 15).

use crate::geometry::V3;
use std::f32::consts::PI;

/// `P_HG(cos α; g)` per steradian: integrates to 1 over the sphere.
#[inline]
pub fn hg(cos: f32, g: f32) -> f32 {
    let d = 1.0 + g * g - 2.0 * g * cos;
    (1.0 - g * g) / (4.0 * PI * d * d.sqrt())
}

/// `cos α` distributed with density `P_HG(cos α; g)`, from a uniform `u ∈ [0, 1)`.
#[inline]
pub fn sample_cos(g: f32, u: f32) -> f32 {
    if g.abs() < 1e-3 {
        return 1.0 - 2.0 * u;
    }
    let q = (1.0 - g * g) / (1.0 - g + 2.0 * g * u);
    ((1.0 + g * g - q * q) / (2.0 * g)).clamp(-1.0, 1.0)
}

/// A direction at angle `acos(cos)` to the unit vector `d`, azimuth `phi`.
#[inline]
pub fn rotate(d: V3, cos: f32, phi: f32) -> V3 {
    // Orthonormal basis around d (Duff et al. 2017, branch-free).
    let sign = 1.0f32.copysign(d.z);
    let a = -1.0 / (sign + d.z);
    let b = d.x * d.y * a;
    let t1 = V3::new(1.0 + sign * d.x * d.x * a, sign * b, -sign * d.x);
    let t2 = V3::new(b, sign + d.y * d.y * a, -d.y);
    let sin = (1.0 - cos * cos).max(0.0).sqrt();
    let (s, c) = phi.sin_cos();
    t1 * (sin * c) + t2 * (sin * s) + d * cos
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hg_is_normalized_and_sampling_matches_its_mean() {
        for g in [-0.8f32, -0.3, 0.0, 0.5, 0.9] {
            // ∫ P dω = 2π ∫ P(μ) dμ
            let n = 200_000;
            let integral: f32 = (0..n)
                .map(|i| {
                    let mu = -1.0 + 2.0 * (i as f32 + 0.5) / n as f32;
                    hg(mu, g) * 2.0 / n as f32
                })
                .sum::<f32>()
                * 2.0
                * PI;
            assert!((integral - 1.0).abs() < 1e-3, "g={g}: {integral}");
            // E[cos] = g
            let m = 100_000;
            let mean: f32 = (0..m)
                .map(|i| sample_cos(g, (i as f32 + 0.5) / m as f32))
                .sum::<f32>()
                / m as f32;
            assert!((mean - g).abs() < 2e-3, "g={g}: mean {mean}");
        }
    }

    #[test]
    fn rotate_keeps_the_angle() {
        for d in [
            V3::new(0.0, 0.0, 1.0),
            V3::new(0.0, 0.0, -1.0),
            V3::new(0.3, -0.5, 0.2).normalized(),
        ] {
            for (cos, phi) in [(0.3f32, 1.0f32), (-0.9, 4.0), (1.0, 0.0)] {
                let r = rotate(d, cos, phi);
                assert!((r.length() - 1.0).abs() < 1e-5);
                assert!((r.dot(d) - cos).abs() < 1e-5);
            }
        }
    }
}
