//! Phase functions (thesis Section 2.2.1): Henyey–Greenstein (Eq. 2.20),
//! Rayleigh (Eq. 2.21) and the Mie-hazy and Mie-murky approximations of
//! Nishita et al. (Eqs. 2.23, 2.24), each with exact importance sampling of
//! `cos α` (HG by its closed-form inverse, Pharr & Humphreys ch. 15; Rayleigh
//! by Cardano's formula; the Mie forms as their mixture of an isotropic part
//! and a `((1 + cos α)/2)^k` lobe).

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

/// A phase function of the scattering angle `α` (symmetric about the
/// incident direction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// Anisotropy `g ∈ (−1, 1)`: forward scattering for `g > 0`.
    HenyeyGreenstein(f32),
    /// Particles much smaller than the wavelength (the sky).
    Rayleigh,
    /// Sparse fog.
    MieHazy,
    /// Dense fog: a sharp forward lobe.
    MieMurky,
}

impl Phase {
    /// `P(cos α)` per steradian: integrates to 1 over the sphere.
    #[inline]
    pub fn eval(self, cos: f32) -> f32 {
        let lobe = |k: i32, w: f32| (0.5 + w * ((1.0 + cos) * 0.5).powi(k)) / (4.0 * PI);
        match self {
            Phase::HenyeyGreenstein(g) => hg(cos, g),
            Phase::Rayleigh => 3.0 / (16.0 * PI) * (1.0 + cos * cos),
            Phase::MieHazy => lobe(8, 4.5),
            Phase::MieMurky => lobe(32, 16.5),
        }
    }

    /// `cos α` distributed with density `P` (over the sphere), from a
    /// uniform `u ∈ [0, 1)`.
    #[inline]
    pub fn sample_cos(self, u: f32) -> f32 {
        // Half the Mie forms' probability is isotropic, half the lobe whose
        // density in w = (1 + cos)/2 is (k + 1) w^k: w = v^(1/(k+1)).
        let mie = |k: f32| {
            if u < 0.5 {
                (4.0 * u - 1.0).clamp(-1.0, 1.0)
            } else {
                let v = (2.0 * u - 1.0).max(0.0);
                (2.0 * v.powf(1.0 / (k + 1.0)) - 1.0).clamp(-1.0, 1.0)
            }
        };
        match self {
            Phase::HenyeyGreenstein(g) => sample_cos(g, u),
            // F(μ) = (3/8)(μ + μ³/3 + 4/3) = u: the cubic μ³ + 3μ − q = 0,
            // q = 8u − 4, has one real root (Cardano).
            Phase::Rayleigh => {
                let q = 8.0 * u as f64 - 4.0;
                let r = (q * q / 4.0 + 1.0).sqrt();
                ((q / 2.0 + r).cbrt() + (q / 2.0 - r).cbrt()).clamp(-1.0, 1.0) as f32
            }
            Phase::MieHazy => mie(8.0),
            Phase::MieMurky => mie(32.0),
        }
    }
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

    /// χ² goodness of fit of `sample_cos` against the density: 50 bins
    /// of cos θ with (almost) equal expected probability, their edges and
    /// expected probabilities taken from a fine midpoint-rule CDF of the
    /// density itself (not from the inverse that `sample_cos` uses), and 10⁶
    /// draws from a fixed PCG32 stream per phase function. Under the null
    /// hypothesis χ² follows a χ² law with 49 degrees of freedom; the
    /// threshold 94.6 is its upper 10⁻⁴ quantile, so a correct sampler fails
    /// with probability about 7·10⁻⁴ over the seven functions (and, the
    /// stream being fixed, the outcome is the same on every run).
    #[test]
    fn sampling_passes_a_chi_square_test_against_the_density() {
        const BINS: usize = 50;
        const CELLS: usize = 400_000;
        const N: usize = 1_000_000;
        const CHI2_49_UPPER_1E4: f64 = 94.597;
        let phases = [
            Phase::HenyeyGreenstein(-0.7),
            Phase::HenyeyGreenstein(0.0),
            Phase::HenyeyGreenstein(0.3),
            Phase::HenyeyGreenstein(0.9),
            Phase::Rayleigh,
            Phase::MieHazy,
            Phase::MieMurky,
        ];
        for (seed, g) in phases.into_iter().enumerate() {
            // CDF of cos θ on a fine lattice: 2π ∫ P_HG(μ) dμ from -1.
            let h = 2.0 / CELLS as f64;
            let mut cdf = Vec::with_capacity(CELLS + 1);
            cdf.push(0.0f64);
            for i in 0..CELLS {
                let mu = -1.0 + (i as f64 + 0.5) * h;
                let p = g.eval(mu as f32) as f64 * 2.0 * std::f64::consts::PI * h;
                cdf.push(cdf[i] + p);
            }
            let total = cdf[CELLS];
            assert!((total - 1.0).abs() < 1e-4, "{g:?}: ∫ P dω = {total}");
            // Edges: the first lattice node where the CDF reaches k/BINS.
            let mut edges = vec![-1.0f64];
            let mut expect = Vec::with_capacity(BINS);
            let mut last = 0usize;
            for k in 1..BINS {
                let target = total * k as f64 / BINS as f64;
                let node = last + cdf[last..].partition_point(|&c| c < target);
                expect.push((cdf[node] - cdf[last]) / total);
                edges.push(-1.0 + node as f64 * h);
                last = node;
            }
            expect.push((total - cdf[last]) / total);
            edges.push(1.0);
            let mut counts = [0u64; BINS];
            let mut rng = crate::rng::Stream::new(11, seed as u64);
            for _ in 0..N {
                let mu = g.sample_cos(rng.next_f32()) as f64;
                assert!((-1.0..=1.0).contains(&mu), "{g:?}: cos {mu}");
                let b = edges[1..BINS].partition_point(|&e| e <= mu);
                counts[b] += 1;
            }
            let chi2: f64 = counts
                .iter()
                .zip(&expect)
                .map(|(&o, &p)| {
                    let e = p * N as f64;
                    assert!(e > 1000.0, "{g:?}: a bin expects only {e}");
                    (o as f64 - e).powi(2) / e
                })
                .sum();
            assert!(
                chi2 < CHI2_49_UPPER_1E4,
                "{g:?}: χ² = {chi2:.1} over 49 dof (counts {counts:?})"
            );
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
