//! The pre-integrated light-transport table of ambient volume scattering
//! (thesis Section 4.4.1): outgoing radial radiance `L̄o(θ, σ̄t, g)` of a
//! homogeneous unit sphere lit by a parallel front, by Monte-Carlo path
//! tracing.
//!
//! A path starts on the sphere at polar angle θ (in the xz-plane), heads for
//! the centre, takes free paths `d = −ln ζ / σ̄t`, survives an interaction
//! with probability Λ̄ (Russian roulette on the albedo) and scatters into an
//! HG-sampled direction. When it leaves the sphere at `x_s` it collects the
//! boundary condition of Eq. 4.6, `exp(−d σ̄t) P_HG(ω_z · ω)`, where `d` is
//! the distance the front (travelling along +z, `L̄f = 1`) has covered inside
//! the sphere up to `x_s` and ω is the direction in which that light arrives.
//!
//! In the thin limit `σ̄t → 0` the table is exactly `P_HG(cos θ; g)`, the
//! single-scattering value, so ambient scattering joins the shadow model
//! continuously. Values are per steradian.

use crate::cancel::Cancel;
use crate::geometry::V3;
use crate::illum::phase;
use crate::rng::Stream;
use crate::{ensure_shape, ensure_value, Result};
use rayon::prelude::*;
use std::f32::consts::PI;

/// The parameter axes: uniform samples of θ ∈ [0, π], σ̄t ∈ [0, τ_max] and
/// g ∈ [g_min, g_max].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axes {
    pub n_theta: usize,
    pub n_tau: usize,
    pub n_g: usize,
    pub tau_max: f32,
    pub g_min: f32,
    pub g_max: f32,
}

impl Axes {
    /// The thesis's table: 256 × 256 × 19 over [0, π] × [0, 20] × [−0.9, 0.9].
    pub const THESIS: Axes = Axes {
        n_theta: 256,
        n_tau: 256,
        n_g: 19,
        tau_max: 20.0,
        g_min: -0.9,
        g_max: 0.9,
    };

    fn validate(&self) -> Result<()> {
        ensure_value!(
            self.n_theta >= 2 && self.n_tau >= 2 && self.n_g >= 1,
            "axes",
            "at least 2 angles, 2 extinctions and 1 anisotropy",
            format!("{} x {} x {}", self.n_theta, self.n_tau, self.n_g)
        );
        ensure_value!(
            self.tau_max.is_finite() && self.tau_max > 0.0,
            "tau_max",
            "a positive extinction",
            self.tau_max
        );
        ensure_value!(
            self.g_min > -1.0
                && self.g_max < 1.0
                && self.g_min <= self.g_max
                && (self.n_g > 1 || self.g_min == self.g_max),
            "g_range",
            "-1 < g_min <= g_max < 1 (equal when n_g is 1)",
            format!("[{}, {}]", self.g_min, self.g_max)
        );
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.n_theta * self.n_tau * self.n_g
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn theta(&self, i: usize) -> f32 {
        PI * i as f32 / (self.n_theta - 1) as f32
    }
    pub fn tau(&self, j: usize) -> f32 {
        self.tau_max * j as f32 / (self.n_tau - 1) as f32
    }
    pub fn g(&self, k: usize) -> f32 {
        if self.n_g == 1 {
            self.g_min
        } else {
            self.g_min + (self.g_max - self.g_min) * k as f32 / (self.n_g - 1) as f32
        }
    }
}

/// `L̄o` on the grid of [`Axes`], stored `[g][σ̄t][θ]`, for one albedo.
#[derive(Debug, Clone, PartialEq)]
pub struct AmbientTable {
    axes: Axes,
    albedo: f32,
    data: Vec<f32>,
}

/// One path's estimate of `L̄o(θ, σ̄t, g)`.
fn trace(theta: f32, tau: f32, g: f32, albedo: f32, rng: &mut Stream) -> f32 {
    let (s, c) = theta.sin_cos();
    let mut p = V3::new(s, 0.0, c);
    let mut d = -p;
    // At most this many interactions (the throughput is then < albedo^256).
    for _ in 0..256 {
        // Distance to the sphere along d from p inside: |p + t d| = 1.
        let b = p.dot(d);
        let cc = (p.dot(p) - 1.0).min(0.0);
        let t_exit = -b + (b * b - cc).max(0.0).sqrt();
        let free = if tau > 0.0 {
            -(1.0 - rng.next_f32()).ln() / tau
        } else {
            f32::INFINITY
        };
        if free >= t_exit {
            let xs = p + d * t_exit;
            // Light arriving at xs travels along −d; the front has crossed
            // the sphere from z = −|z| to z.
            let dist = xs.z + xs.z.abs();
            return (-dist * tau).exp() * phase::hg(-d.z, g);
        }
        p = p + d * free;
        if rng.next_f32() >= albedo {
            return 0.0;
        }
        let cos = phase::sample_cos(g, rng.next_f32());
        d = phase::rotate(d, cos, 2.0 * PI * rng.next_f32()).normalized();
    }
    0.0
}

impl AmbientTable {
    /// Path-trace `paths` samples for every entry (in parallel; entry `n`
    /// draws from the PCG stream `(seed, n)`, so the table does not depend on
    /// the thread count).
    pub fn compute(
        axes: Axes,
        albedo: f32,
        paths: usize,
        seed: u64,
        cancel: &Cancel,
    ) -> Result<Self> {
        axes.validate()?;
        ensure_value!(
            (0.0..=1.0).contains(&albedo),
            "albedo",
            "a value in [0, 1]",
            albedo
        );
        ensure_value!(paths >= 1, "paths", "at least 1", paths);
        let per_g = axes.n_theta * axes.n_tau;
        let mut data = vec![0.0f32; axes.len()];
        data.par_chunks_mut(axes.n_theta)
            .enumerate()
            .try_for_each(|(row, out)| {
                cancel.check()?;
                let (k, j) = (row / axes.n_tau, row % axes.n_tau);
                let (tau, g) = (axes.tau(j), axes.g(k));
                for (i, v) in out.iter_mut().enumerate() {
                    let n = (k * per_g + j * axes.n_theta + i) as u64;
                    let mut rng = Stream::new(seed, n);
                    let theta = axes.theta(i);
                    let mut sum = 0.0f64;
                    for _ in 0..paths {
                        sum += trace(theta, tau, g, albedo, &mut rng) as f64;
                    }
                    *v = (sum / paths as f64) as f32;
                }
                Ok(())
            })?;
        Ok(Self { axes, albedo, data })
    }

    /// A table from stored values (`[g][σ̄t][θ]`, e.g. the shipped one).
    pub fn from_data(axes: Axes, albedo: f32, data: Vec<f32>) -> Result<Self> {
        axes.validate()?;
        ensure_shape!(
            data.len() == axes.len(),
            "table",
            format!(
                "{} values ({} x {} x {})",
                axes.len(),
                axes.n_g,
                axes.n_tau,
                axes.n_theta
            ),
            data.len()
        );
        ensure_value!(
            data.iter().all(|v| v.is_finite() && *v >= 0.0),
            "table",
            "finite non-negative radiances",
            "NaN, infinite or negative entries"
        );
        ensure_value!(
            (0.0..=1.0).contains(&albedo),
            "albedo",
            "a value in [0, 1]",
            albedo
        );
        Ok(Self { axes, albedo, data })
    }

    pub fn axes(&self) -> Axes {
        self.axes
    }
    pub fn albedo(&self) -> f32 {
        self.albedo
    }
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The table at one anisotropy (linear between the stored ones; clamped
    /// to the stored range), prepared for rendering.
    pub fn slice(&self, g: f32) -> PhaseSlice {
        let a = self.axes;
        let (k0, k1, w) = if a.n_g == 1 {
            (0, 0, 0.0)
        } else {
            let f = ((g - a.g_min) / (a.g_max - a.g_min) * (a.n_g - 1) as f32)
                .clamp(0.0, (a.n_g - 1) as f32);
            let k0 = (f as usize).min(a.n_g - 2);
            (k0, k0 + 1, f - k0 as f32)
        };
        let g_used = a.g(k0) + w * (a.g(k1) - a.g(k0));
        let per_g = a.n_theta * a.n_tau;
        let lo = &self.data[k0 * per_g..][..per_g];
        let hi = &self.data[k1 * per_g..][..per_g];
        let values: Vec<f32> = lo.iter().zip(hi).map(|(x, y)| x + w * (y - x)).collect();
        // Vacuum transmits the front unchanged: normalize the forward
        // (θ = 0) entry by its thin limit P_HG(1; g).
        let p0 = phase::hg(1.0, g_used);
        let forward = (0..a.n_tau)
            .map(|j| (values[j * a.n_theta] / p0).min(1.0))
            .collect();
        // θ-major, pre-multiplied by 4π (see the module docs of `illum`): a
        // ray sees one angle per directional light and varying τ, so its
        // look-ups walk along a row.
        let mut by_angle = vec![0.0f32; values.len()];
        for j in 0..a.n_tau {
            for i in 0..a.n_theta {
                by_angle[i * a.n_tau + j] = 4.0 * PI * values[j * a.n_theta + i];
            }
        }
        let values = by_angle;
        PhaseSlice {
            n_theta: a.n_theta,
            n_tau: a.n_tau,
            tau_scale: (a.n_tau - 1) as f32 / a.tau_max,
            g: g_used,
            values,
            forward,
        }
    }
}

/// `L̄o(θ, σ̄t)` at one g, and the tube-marching factor of Eq. 4.11.
#[derive(Debug, Clone)]
pub struct PhaseSlice {
    n_theta: usize,
    n_tau: usize,
    tau_scale: f32,
    /// The anisotropy the slice was interpolated at (g clamped to the table).
    pub g: f32,
    /// `4π L̄o`, `[θ][τ]`.
    values: Vec<f32>,
    /// `min(1, L̄o(0, τ) / P_HG(1))`, the factor a front keeps per tube step.
    forward: Vec<f32>,
}

impl PhaseSlice {
    /// Index and fraction of `x` on an axis of `n` entries (`x` in entries,
    /// clamped; NaN-safe: `max`/`min` return the number).
    #[inline(always)]
    #[allow(clippy::manual_clamp)]
    fn axis(x: f32, n: usize) -> (usize, f32) {
        let f = x.max(0.0).min((n - 1) as f32);
        // SAFETY: f is finite and in [0, n − 1].
        let i = unsafe { f.to_int_unchecked::<u32>() }.min(n as u32 - 2) as usize;
        (i, f - i as f32)
    }

    /// `4π L̄o` at `cos θ` and optical radius `τ = r σ̄t` (bilinear).
    #[inline(always)]
    pub fn lookup(&self, cos_theta: f32, tau: f32) -> f32 {
        self.lookup_at(self.angle(cos_theta), tau)
    }

    /// The angle's place on the table (a directional light's angle to a
    /// ray is the same at every sample: locate it once per ray).
    #[inline(always)]
    pub fn angle(&self, cos_theta: f32) -> (usize, f32) {
        let theta = fast_acos(cos_theta) * ((self.n_theta - 1) as f32 / PI);
        Self::axis(theta, self.n_theta)
    }

    /// `(values [θ][τ], n_theta, n_tau, τ entries per unit)` for SIMD look-ups.
    pub fn raw(&self) -> (&[f32], usize, usize, f32) {
        (&self.values, self.n_theta, self.n_tau, self.tau_scale)
    }

    /// [`Self::lookup`] at an angle located by [`Self::angle`].
    #[inline(always)]
    pub fn lookup_at(&self, (i, wi): (usize, f32), tau: f32) -> f32 {
        let (j, wj) = Self::axis(tau * self.tau_scale, self.n_tau);
        let at = |k: usize| {
            debug_assert!(k + 1 < self.values.len());
            // SAFETY: i ≤ n_theta − 2 and j ≤ n_tau − 2, so k + 1 is in the table.
            unsafe {
                (
                    *self.values.get_unchecked(k),
                    *self.values.get_unchecked(k + 1),
                )
            }
        };
        let (a0, a1) = at(i * self.n_tau + j);
        let (b0, b1) = at((i + 1) * self.n_tau + j);
        let a = a0 + wj * (a1 - a0);
        let b = b0 + wj * (b1 - b0);
        a + wi * (b - a)
    }

    /// The forward factors per τ entry (for the GPU's tube marching).
    pub fn forward_factors(&self) -> &[f32] {
        &self.forward
    }

    /// Fraction of a front kept across one tube step of optical radius τ.
    #[inline(always)]
    pub fn forward(&self, tau: f32) -> f32 {
        let (j, w) = Self::axis(tau * self.tau_scale, self.n_tau);
        self.forward[j] + w * (self.forward[j + 1] - self.forward[j])
    }
}

/// `acos` to 7e-5 rad without a libm call (Abramowitz & Stegun 4.4.45),
/// well below the table's angular spacing.
#[inline(always)]
pub fn fast_acos(x: f32) -> f32 {
    let a = x.abs().min(1.0);
    let p = ((-0.018_729_3 * a + 0.074_261_0) * a - 0.212_114_4) * a + std::f32::consts::FRAC_PI_2;
    let r = p * (1.0 - a).sqrt();
    if x < 0.0 {
        PI - r
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_acos_is_accurate() {
        for i in 0..=2000 {
            let x = -1.0 + i as f32 / 1000.0;
            assert!(
                (fast_acos(x) - x.acos()).abs() < 1.5e-4,
                "{x}: {}",
                fast_acos(x) - x.acos()
            );
        }
    }

    #[test]
    fn thin_limit_is_the_phase_function() {
        let axes = Axes {
            n_theta: 9,
            n_tau: 2,
            n_g: 3,
            tau_max: 1.0,
            g_min: -0.6,
            g_max: 0.6,
        };
        let t = AmbientTable::compute(axes, 0.9, 16, 1, &Cancel::new()).unwrap();
        for k in 0..3 {
            for i in 0..9 {
                let v = t.data()[k * 18 + i];
                let p = phase::hg(axes.theta(i).cos(), axes.g(k));
                assert!((v - p).abs() < 1e-5 * p.max(1.0), "{v} vs {p}");
            }
        }
        let s = t.slice(0.0);
        assert!((s.forward(0.0) - 1.0).abs() < 1e-5);
        // The render-side look-up: 4π L̄o, at the table's angles exactly and
        // linear in τ between its two rows.
        let s = t.slice(0.6);
        for i in 0..9 {
            let cos = axes.theta(i).cos();
            let want = 4.0 * PI * phase::hg(cos, 0.6);
            assert!((s.lookup(cos, 0.0) - want).abs() < 2e-3 * want, "{i}");
            let mid = 0.5 * (t.data()[2 * 18 + i] + t.data()[2 * 18 + 9 + i]) * 4.0 * PI;
            assert!(
                (s.lookup(cos, 0.5) - mid).abs() < 2e-3 * mid.max(1e-3),
                "{i}"
            );
        }
    }
}
