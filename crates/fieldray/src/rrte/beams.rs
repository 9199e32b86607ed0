//! The second pass of Section 3.6's photon mapping: view rays traced as
//! curved beams, basic radiance gathered from the photons near each beam.
//!
//! A view ray from the eye is integrated with RK4 (nodes every `step`),
//! its transmittance `exp(−∫ σt ds)` by the composite Simpson rule over the
//! nodes. Each chord between two nodes gathers the photons within `radius`
//! whose foot on the chord falls inside it (Jarosz et al.'s beam estimate,
//! a disc of radius `radius` around each photon, extended to the curved
//! beam piecewise): `Φ (σs/σt) p(cos) T / (π r²)`, the albedo because the
//! photons are stored at every interaction. With basic radiance (Eqs.
//! 3.34/3.35) each photon's term is divided by `n²` at the photon and the
//! sum multiplied by `n²` at the eye: the conserved quantity along a curved
//! path is `L / n²`, not `L`. `basic = false` gives the standard estimate,
//! for the thesis's comparison.

use super::index::{add, dot, norm, scale, sub, P3};
use super::path::step_rk4;
use super::photons::{Medium, Photon};
use crate::cancel::Cancel;
use crate::{ensure_value, Result};
use rayon::prelude::*;
use std::f64::consts::PI;

/// A pinhole camera (world units).
#[derive(Debug, Clone, Copy)]
pub struct Pinhole {
    pub eye: P3,
    pub target: P3,
    pub up: P3,
    /// Vertical field of view, degrees.
    pub fov: f64,
}

/// A light's emission over time (times as `c t`, world units of optical
/// path length): what a transient image (Eq. 3.36) looks up at each
/// photon's emission time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Emission {
    /// Always on.
    Constant,
    /// On from `start` for `duration`.
    Pulse { start: f64, duration: f64 },
    /// On from `start`.
    Step { start: f64 },
}

impl Emission {
    #[inline]
    pub fn at(self, t: f64) -> f64 {
        match self {
            Emission::Constant => 1.0,
            Emission::Pulse { start, duration } => f64::from(t >= start && t < start + duration),
            Emission::Step { start } => f64::from(t >= start),
        }
    }
}

/// How the image is gathered.
#[derive(Debug, Clone)]
pub struct Gather {
    pub width: usize,
    pub height: usize,
    /// The photons' disc radius.
    pub radius: f64,
    /// RK4 step of the view rays.
    pub step: f64,
    /// The longest view ray (arc length).
    pub length: f64,
    /// Basic radiance (the RRTE) or the standard estimate.
    pub basic: bool,
    /// Transient rendering: one image per camera time (`c t`), each photon's
    /// flux taken at its emission time (the camera time less the optical
    /// lengths light → photon → eye). Empty: one steady image.
    pub times: Vec<f64>,
    pub emission: Emission,
}

/// Photons in a uniform hash grid of cells `radius` wide over the box.
struct PhotonGrid<'a> {
    photons: &'a [Photon],
    lo: P3,
    cell: f64,
    dims: [usize; 3],
    /// Photon indices by cell (`start[c] .. start[c + 1]` in `order`).
    start: Vec<usize>,
    order: Vec<u32>,
}

impl<'a> PhotonGrid<'a> {
    fn new(photons: &'a [Photon], bounds: (P3, P3), radius: f64) -> Self {
        let (lo, hi) = bounds;
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / radius).ceil() as usize).clamp(1, 512));
        let cell = (0..3)
            .map(|a| (hi[a] - lo[a]) / dims[a] as f64)
            .fold(0.0, f64::max)
            .max(radius);
        let n = dims.iter().product::<usize>();
        let at = |p: P3| -> usize {
            let c = [0, 1, 2].map(|a| (((p[a] - lo[a]) / cell) as usize).min(dims[a] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let mut count = vec![0usize; n + 1];
        for p in photons {
            count[at(p.position) + 1] += 1;
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut order = vec![0u32; photons.len()];
        for (i, p) in photons.iter().enumerate() {
            let c = at(p.position);
            order[fill[c]] = i as u32;
            fill[c] += 1;
        }
        PhotonGrid {
            photons,
            lo,
            cell,
            dims,
            start: count,
            order,
        }
    }

    /// Every photon in the cells overlapping the box `[a, b]` grown by `r`.
    fn near(&self, a: P3, b: P3, r: f64, mut f: impl FnMut(&Photon)) {
        let range = |k: usize| {
            let lo = ((a[k].min(b[k]) - r - self.lo[k]) / self.cell).floor();
            let hi = ((a[k].max(b[k]) + r - self.lo[k]) / self.cell).floor();
            let last = self.dims[k] as f64 - 1.0;
            if hi < 0.0 || lo > last {
                return None;
            }
            Some((lo.max(0.0) as usize, hi.min(last) as usize))
        };
        let (Some(x), Some(y), Some(z)) = (range(0), range(1), range(2)) else {
            return;
        };
        for k in z.0..=z.1 {
            for j in y.0..=y.1 {
                let row = (k * self.dims[1] + j) * self.dims[0];
                for c in row + x.0..=row + x.1 {
                    for &i in &self.order[self.start[c]..self.start[c + 1]] {
                        f(&self.photons[i as usize]);
                    }
                }
            }
        }
    }
}

/// Render the in-scattered radiance the photons estimate: `(height, width)`
/// row-major, row 0 at the top; with `g.times`, one such image per time
/// (`(times, height, width)`).
pub fn render(
    medium: &Medium,
    photons: &[Photon],
    camera: &Pinhole,
    g: &Gather,
    cancel: &Cancel,
) -> Result<Vec<f32>> {
    ensure_value!(
        g.width > 0 && g.height > 0,
        "size",
        "at least one pixel each way",
        format!("{} x {}", g.width, g.height)
    );
    for (name, v) in [("radius", g.radius), ("step", g.step), ("length", g.length)] {
        ensure_value!(v.is_finite() && v > 0.0, name, "a positive length", v);
    }
    ensure_value!(
        camera.fov > 0.0 && camera.fov < 180.0,
        "fov",
        "a field of view in (0, 180) degrees",
        camera.fov
    );
    let fwd = sub(camera.target, camera.eye);
    let right = cross(fwd, camera.up);
    ensure_value!(
        norm(fwd) > 0.0 && norm(right) > 0.0,
        "camera",
        "an eye apart from the target and an up not along the view",
        format!("{camera:?}")
    );
    let fwd = scale(fwd, 1.0 / norm(fwd));
    let right = scale(right, 1.0 / norm(right));
    let up = cross(right, fwd);
    let half = (camera.fov.to_radians() / 2.0).tan();
    let aspect = g.width as f64 / g.height as f64;
    let grid = PhotonGrid::new(photons, medium.bounds, g.radius);
    let n_eye = if medium.inside(camera.eye) {
        medium.index.eval(camera.eye).0
    } else {
        medium.outside
    };
    let frames = g.times.len().max(1);
    let plane = g.width * g.height;
    let rows: Vec<Vec<f64>> = (0..g.height)
        .into_par_iter()
        .map(|row| {
            cancel.check()?;
            let mut sums = vec![0.0f64; g.width * frames];
            for col in 0..g.width {
                let sx = (2.0 * (col as f64 + 0.5) / g.width as f64 - 1.0) * half * aspect;
                let sy = (1.0 - 2.0 * (row as f64 + 0.5) / g.height as f64) * half;
                let d = add(fwd, add(scale(right, sx), scale(up, sy)));
                pixel(
                    medium,
                    &grid,
                    camera.eye,
                    d,
                    g,
                    &mut sums[col * frames..][..frames],
                );
            }
            Ok(sums)
        })
        .collect::<Result<_>>()?;
    let eye2 = if g.basic { n_eye * n_eye } else { 1.0 };
    let mut out = vec![0.0f32; plane * frames];
    for (row, sums) in rows.iter().enumerate() {
        for col in 0..g.width {
            for f in 0..frames {
                out[f * plane + row * g.width + col] = (eye2 * sums[col * frames + f]) as f32;
            }
        }
    }
    Ok(out)
}

fn cross(a: P3, b: P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// One view ray's gathered (basic) radiance, added into `sums` (one per
/// camera time, or one).
fn pixel(m: &Medium, grid: &PhotonGrid, eye: P3, d: P3, g: &Gather, sums: &mut [f64]) {
    let sigma_t = |p: P3| m.sigma_a.at(p) + m.sigma_s.at(p);
    let d = scale(d, 1.0 / norm(d));
    // From outside: straight to the box, in by Snell's law; Fresnel's
    // transmittance scales what is seen through the face.
    let (mut x, mut v, mut opl, mut s, share) = if m.inside(eye) {
        (eye, scale(d, m.index.eval(eye).0), 0.0, 0.0, 1.0)
    } else {
        match m.enter(eye, d) {
            Some((at, v, dist, t)) if t > 0.0 => (at, v, m.outside * dist, dist, t),
            _ => return,
        }
    };
    let mut tau = 0.0;
    let area = PI * g.radius * g.radius;
    while s < g.length {
        let h = g.step.min(g.length - s);
        let (x1, v1, opl1) = step_rk4(&m.index, x, v, opl, h);
        if m.inside(x) {
            // Simpson's rule for ∫ σt over the step (the chord's midpoint).
            let mid = scale(add(x, x1), 0.5);
            let dtau = h / 6.0 * (sigma_t(x) + 4.0 * sigma_t(mid) + sigma_t(x1));
            let chord = sub(x1, x);
            let len2 = dot(chord, chord).max(1e-300);
            let view = scale(chord, -1.0 / len2.sqrt()); // towards the eye
            grid.near(x, x1, g.radius, |p| {
                let w = sub(p.position, x);
                let t = dot(w, chord) / len2;
                if !(0.0..1.0).contains(&t) {
                    return;
                }
                let foot = add(x, scale(chord, t));
                if norm(sub(p.position, foot)) > g.radius {
                    return;
                }
                // The photon travelled along p.direction; it is seen by
                // light scattered from there towards the eye: the angle
                // between its direction and `view`.
                let cos = dot(p.direction, view) as f32;
                let phase = m.phase.eval(cos) as f64;
                let trans = (-(tau + t * dtau)).exp();
                // Photons are stored at every interaction (density σt φ per
                // unit flux), so σs φ = (σs / σt) × their density.
                let (ss, st) = (m.sigma_s.at(p.position), sigma_t(p.position));
                let albedo = if st > 0.0 { ss / st } else { 0.0 };
                let mut term = share * p.flux * albedo * phase * trans / area;
                if g.basic {
                    let (n, _) = m.index.eval(p.position);
                    term /= n * n;
                }
                if g.times.is_empty() {
                    sums[0] += term;
                    return;
                }
                // The optical length light → photon → eye, and per camera
                // time the light's emission when this light left it.
                let path = p.optical + opl + t * (opl1 - opl);
                for (sum, &tc) in sums.iter_mut().zip(&g.times) {
                    *sum += term * g.emission.at(tc - path);
                }
            });
            tau += dtau;
            if (-tau).exp() < 1e-6 {
                break;
            }
        } else {
            break; // left the medium
        }
        (x, v, opl, s) = (x1, v1, opl1, s + h);
        if !x.iter().all(|c| c.is_finite()) {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::illum::phase::Phase;
    use crate::rrte::{trace_photons, Coefficient, IndexField, Light, PhotonOptions};

    /// Single scattering of a point light in a homogeneous, non-refracting
    /// medium, seen along a ray: the estimate converges to the quadrature of
    /// `∫ σs p(θ) Φ e^{−σt d}/(4π d²) e^{−σt s} ds` (the photons of the
    /// first interaction only).
    #[test]
    fn the_beam_estimate_converges_to_single_scattering() {
        let (ss, sa) = (0.4, 0.1);
        let m = Medium {
            index: IndexField::Constant(1.0),
            sigma_a: Coefficient::Constant(sa),
            sigma_s: Coefficient::Constant(ss),
            phase: Phase::HenyeyGreenstein(0.3),
            bounds: ([-3.0; 3], [3.0; 3]),
            outside: 1.0,
        };
        let light = Light::Point {
            position: [0.0, 0.0, 0.0],
            power: 1.0,
        };
        let opts = PhotonOptions {
            photons: 400_000,
            step: 0.05,
            max_bounces: 0,
            seed: 5,
        };
        let photons = trace_photons(&m, &light, &opts, &Cancel::new()).unwrap();
        // A ray from outside the box along +x at height y = 0.7.
        let cam = Pinhole {
            eye: [-5.0, 0.7, 0.0],
            target: [0.0, 0.7, 0.0],
            up: [0.0, 0.0, 1.0],
            fov: 0.01,
        };
        let g = Gather {
            width: 1,
            height: 1,
            radius: 0.15,
            step: 0.02,
            length: 12.0,
            basic: true,
            times: Vec::new(),
            emission: Emission::Constant,
        };
        let got = render(&m, &photons, &cam, &g, &Cancel::new()).unwrap()[0] as f64;
        let st = ss + sa;
        let mut want = 0.0;
        let n = 20_000;
        for i in 0..n {
            let x = -3.0 + 6.0 * (i as f64 + 0.5) / n as f64;
            let dist = (x * x + 0.49f64).sqrt();
            let cos = (x / dist) as f32; // photon direction (from the light) vs towards the eye (−x)
            let p = Phase::HenyeyGreenstein(0.3).eval(-cos) as f64;
            want += ss * p * (-st * dist).exp() / (4.0 * PI * dist * dist)
                * (-st * (x + 3.0)).exp()
                * 6.0
                / n as f64;
        }
        // (2 % off on this run: the disc kernel's smoothing.)
        assert!(
            (got - want).abs() < 0.05 * want,
            "estimate {got} vs single scattering {want}"
        );
    }

    #[test]
    fn basic_radiance_is_the_standard_one_where_n_is_constant() {
        let m = Medium {
            index: IndexField::Constant(1.5),
            sigma_a: Coefficient::Constant(0.1),
            sigma_s: Coefficient::Constant(0.5),
            phase: Phase::Rayleigh,
            bounds: ([-1.0; 3], [1.0; 3]),
            outside: 1.5,
        };
        let light = Light::Beam {
            origin: [-1.0, 0.0, 0.0],
            direction: [1.0, 0.0, 0.0],
            power: 1.0,
        };
        let opts = PhotonOptions {
            photons: 20_000,
            step: 0.02,
            max_bounces: 4,
            seed: 1,
        };
        let photons = trace_photons(&m, &light, &opts, &Cancel::new()).unwrap();
        let cam = Pinhole {
            eye: [0.0, -3.0, 0.0],
            target: [0.0, 0.0, 0.0],
            up: [0.0, 0.0, 1.0],
            fov: 50.0,
        };
        let mut g = Gather {
            width: 8,
            height: 6,
            radius: 0.1,
            step: 0.02,
            length: 8.0,
            basic: true,
            times: Vec::new(),
            emission: Emission::Constant,
        };
        let b = render(&m, &photons, &cam, &g, &Cancel::new()).unwrap();
        g.basic = false;
        let s = render(&m, &photons, &cam, &g, &Cancel::new()).unwrap();
        for (x, y) in b.iter().zip(&s) {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1e-12), "{x} vs {y}");
        }
        assert!(s.iter().any(|&v| v > 0.0));
        // Transient: a pulse of duration 0.2 (c t) at t = 0, frames every
        // 0.02 over everything: summed over the frames (× 0.02) the steady
        // image times the pulse's duration; nothing before light can arrive.
        g.times = (0..600).map(|k| 0.02 * k as f64).collect();
        g.emission = Emission::Pulse {
            start: 0.0,
            duration: 0.2,
        };
        let movie = render(&m, &photons, &cam, &g, &Cancel::new()).unwrap();
        let plane = 8 * 6;
        for i in 0..plane {
            let total: f64 = (0..600).map(|f| movie[f * plane + i] as f64 * 0.02).sum();
            let want = s[i] as f64 * 0.2;
            assert!(
                (total - want).abs() <= 0.11 * want + 1e-12,
                "{total} vs {want}"
            );
        }
        // The beam starts at x = −1 and the eye is 3 from the plane x = 0:
        // no light arrives before c t = 2 (‖eye − medium‖ + path ≥ 2 · 1.5).
        let early: f32 = movie[..100 * plane].iter().sum();
        assert_eq!(early, 0.0);
    }
}
