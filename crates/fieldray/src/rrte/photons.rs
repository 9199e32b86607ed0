//! Photon tracing through a participating, continuously refracting medium
//! (thesis Section 3.6, first pass): photons leave a light, follow the
//! curved paths of the ray equation, interact where delta (Woodcock)
//! tracking against a majorant of `σt` says so, are stored there with their
//! flux, direction and time of flight, and scatter by the phase function or
//! end by Russian roulette (survival with the single-scattering albedo, the
//! flux unchanged: an analog walk).
//!
//! A photon's flux is not changed by refraction: virtual photons carry
//! flux, on which the index has no influence (the thesis, Section 3.6).
//! Every photon draws from its own random stream (seed, photon index), so
//! the photon map is the same for any number of threads.

use super::index::{add, norm, scale, IndexField, Sampled, P3};
use super::path::step_rk4;
use crate::cancel::Cancel;
use crate::geometry::V3;
use crate::illum::phase::{rotate, Phase};
use crate::rng::Stream;
use crate::{ensure_value, Result};
use rayon::prelude::*;

/// An absorption or scattering coefficient (per world unit).
#[derive(Debug, Clone)]
pub enum Coefficient {
    Constant(f64),
    Grid(Sampled),
}

impl Coefficient {
    #[inline]
    pub fn at(&self, p: P3) -> f64 {
        match self {
            Coefficient::Constant(c) => *c,
            Coefficient::Grid(g) => g.eval(p).0,
        }
    }

    /// An upper bound of the coefficient everywhere.
    pub fn max(&self) -> f64 {
        match self {
            Coefficient::Constant(c) => *c,
            Coefficient::Grid(g) => g.max(),
        }
    }
}

/// A participating medium inside an axis-aligned box: index of refraction,
/// absorption and scattering coefficients, phase function. Outside the box
/// is a clear medium of index `outside` (air: 1): light enters the box by
/// Snell's law at its faces, its share by Fresnel's equations.
#[derive(Debug, Clone)]
pub struct Medium {
    pub index: IndexField,
    pub sigma_a: Coefficient,
    pub sigma_s: Coefficient,
    pub phase: Phase,
    /// The box `(lo, hi)`; photons leaving it are gone.
    pub bounds: (P3, P3),
    pub outside: f64,
}

/// Fresnel's transmittance for unpolarized light from index `n1` into `n2`
/// at incidence cosine `cos_i` (0 beyond the critical angle).
pub fn fresnel_transmittance(cos_i: f64, n1: f64, n2: f64) -> f64 {
    let cos_i = cos_i.abs().min(1.0);
    let sin_t = n1 / n2 * (1.0 - cos_i * cos_i).max(0.0).sqrt();
    if sin_t >= 1.0 {
        return 0.0;
    }
    let cos_t = (1.0 - sin_t * sin_t).sqrt();
    let rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t);
    let rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i);
    1.0 - 0.5 * (rs * rs + rp * rp)
}

impl Medium {
    fn validate(&self) -> Result<()> {
        self.index.validate()?;
        for (name, c) in [("sigma_a", &self.sigma_a), ("sigma_s", &self.sigma_s)] {
            if let Coefficient::Constant(v) = c {
                ensure_value!(v.is_finite() && *v >= 0.0, name, "a coefficient >= 0", v);
            }
        }
        let (lo, hi) = self.bounds;
        ensure_value!(
            (0..3).all(|a| lo[a].is_finite() && hi[a].is_finite() && lo[a] < hi[a]),
            "bounds",
            "a box (lo, hi) with lo < hi on every axis",
            format!("{lo:?}, {hi:?}")
        );
        ensure_value!(
            self.outside.is_finite() && self.outside > 0.0,
            "outside",
            "a positive index around the box",
            self.outside
        );
        Ok(())
    }

    #[inline]
    pub(crate) fn inside(&self, p: P3) -> bool {
        let (lo, hi) = self.bounds;
        (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a])
    }

    /// A straight ray from `x` (outside) along the unit `d` into the box:
    /// `(the entry point, v = n dx/ds inside after Snell's law, the distance
    /// travelled, Fresnel's transmittance)`; `None` if it misses the box.
    pub(crate) fn enter(&self, x: P3, d: P3) -> Option<(P3, P3, f64, f64)> {
        let (lo, hi) = self.bounds;
        let (mut t0, mut t1, mut axis) = (0.0f64, f64::INFINITY, 0usize);
        for a in 0..3 {
            if d[a] == 0.0 {
                if x[a] < lo[a] || x[a] > hi[a] {
                    return None;
                }
                continue;
            }
            let (ta, tb) = ((lo[a] - x[a]) / d[a], (hi[a] - x[a]) / d[a]);
            let (near, far) = (ta.min(tb), ta.max(tb));
            if near > t0 {
                (t0, axis) = (near, a);
            }
            t1 = t1.min(far);
        }
        if t0 > t1 {
            return None;
        }
        let mut at = add(x, scale(d, t0));
        // On the face exactly (rounding must not leave it just outside).
        at[axis] = if d[axis] > 0.0 { lo[axis] } else { hi[axis] };
        let mut normal = [0.0; 3];
        normal[axis] = if d[axis] > 0.0 { -1.0 } else { 1.0 };
        let (n2, _) = self.index.eval(at);
        let t = fresnel_transmittance(d[axis], self.outside, n2);
        let dir = super::path::refract(d, normal, self.outside, n2);
        Some((at, scale(dir, n2), t0, t))
    }
}

/// Where photons come from.
#[derive(Debug, Clone, Copy)]
pub enum Light {
    /// Isotropic from a point.
    Point { position: P3, power: f64 },
    /// A laser: every photon from `origin` along `direction`.
    Beam {
        origin: P3,
        direction: P3,
        power: f64,
    },
    /// A spot light: from a point, uniformly within the cone of half-angle
    /// `angle` (radians) about `direction`.
    Spot {
        position: P3,
        direction: P3,
        angle: f64,
        power: f64,
    },
    /// A Lambertian disc of `radius` facing `normal` (cosine-weighted
    /// directions about it).
    Area {
        center: P3,
        normal: P3,
        radius: f64,
        power: f64,
    },
    /// Parallel light along `direction` through a disc of `radius` about
    /// `center` (sunlight through an aperture).
    Directional {
        center: P3,
        direction: P3,
        radius: f64,
        power: f64,
    },
}

/// Two unit vectors completing the unit `d` to an orthonormal basis.
fn basis(d: P3) -> (P3, P3) {
    let a = if d[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let u = cross(a, d);
    let u = scale(u, 1.0 / norm(u));
    (u, cross(d, u))
}

fn cross(a: P3, b: P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The direction at polar `cos` and azimuth `phi` about the unit `d`.
fn about(d: P3, cos: f64, phi: f64) -> P3 {
    let (u, v) = basis(d);
    let sin = (1.0 - cos * cos).max(0.0).sqrt();
    let w = add(scale(u, sin * phi.cos()), scale(v, sin * phi.sin()));
    add(w, scale(d, cos))
}

/// A point uniform on the disc of `radius` about `c` perpendicular to `d`.
fn on_disc(c: P3, d: P3, radius: f64, u1: f64, u2: f64) -> P3 {
    let (u, v) = basis(d);
    let (r, phi) = (radius * u1.sqrt(), 2.0 * std::f64::consts::PI * u2);
    add(c, add(scale(u, r * phi.cos()), scale(v, r * phi.sin())))
}

impl Light {
    fn validate(&self) -> Result<()> {
        let (at, power) = match *self {
            Light::Point { position, power } => (position, power),
            Light::Beam { origin, power, .. } => (origin, power),
            Light::Spot {
                position,
                angle,
                power,
                ..
            } => {
                ensure_value!(
                    angle > 0.0 && angle <= std::f64::consts::PI,
                    "angle",
                    "a cone half-angle in (0, 180] degrees",
                    angle.to_degrees()
                );
                (position, power)
            }
            Light::Area {
                center,
                radius,
                power,
                ..
            }
            | Light::Directional {
                center,
                radius,
                power,
                ..
            } => {
                ensure_value!(
                    radius.is_finite() && radius > 0.0,
                    "radius",
                    "a positive radius",
                    radius
                );
                (center, power)
            }
        };
        let dir = match *self {
            Light::Point { .. } => [0.0, 0.0, 1.0],
            Light::Beam { direction, .. }
            | Light::Spot { direction, .. }
            | Light::Directional { direction, .. } => direction,
            Light::Area { normal, .. } => normal,
        };
        ensure_value!(
            norm(dir) > 0.0 && dir.iter().all(|c| c.is_finite()),
            "direction",
            "a finite, non-zero direction",
            format!("{dir:?}")
        );
        ensure_value!(
            at.iter().all(|c| c.is_finite()),
            "light",
            "a finite position",
            format!("{at:?}")
        );
        ensure_value!(
            power.is_finite() && power > 0.0,
            "power",
            "a positive power",
            power
        );
        Ok(())
    }

    fn power(&self) -> f64 {
        match *self {
            Light::Point { power, .. }
            | Light::Beam { power, .. }
            | Light::Spot { power, .. }
            | Light::Area { power, .. }
            | Light::Directional { power, .. } => power,
        }
    }

    /// A photon's start and unit direction.
    fn emit(&self, rng: &mut Stream) -> (P3, P3) {
        let two_pi = 2.0 * std::f64::consts::PI;
        let mut u = || rng.next_f32() as f64;
        let unit = |d: P3| scale(d, 1.0 / norm(d));
        match *self {
            Light::Point { position, .. } => {
                let cos = 1.0 - 2.0 * u();
                (position, about([0.0, 0.0, 1.0], cos, two_pi * u()))
            }
            Light::Beam {
                origin, direction, ..
            } => (origin, unit(direction)),
            Light::Spot {
                position,
                direction,
                angle,
                ..
            } => {
                let cos = 1.0 - u() * (1.0 - angle.cos());
                (position, about(unit(direction), cos, two_pi * u()))
            }
            Light::Area {
                center,
                normal,
                radius,
                ..
            } => {
                let n = unit(normal);
                let p = on_disc(center, n, radius, u(), u());
                (p, about(n, u().sqrt(), two_pi * u())) // cos-weighted: cos = sqrt(u)
            }
            Light::Directional {
                center,
                direction,
                radius,
                ..
            } => {
                let d = unit(direction);
                (on_disc(center, d, radius, u(), u()), d)
            }
        }
    }
}

/// A stored photon: an interaction of a photon path with the medium.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Photon {
    pub position: P3,
    /// The unit direction the photon travelled in when it arrived.
    pub direction: P3,
    pub flux: f64,
    /// The optical path length from the light, `∫ n ds` (time of flight × c).
    pub optical: f64,
    /// Scattering events before this one (0: the first interaction).
    pub bounce: u32,
}

/// How photons are traced.
#[derive(Debug, Clone, Copy)]
pub struct PhotonOptions {
    pub photons: usize,
    /// The RK4 step along curved paths (world units).
    pub step: f64,
    pub max_bounces: u32,
    pub seed: u64,
}

/// Trace `opts.photons` photon paths from `light` through `medium`; the
/// photons of every path, paths in order.
pub fn trace_photons(
    medium: &Medium,
    light: &Light,
    opts: &PhotonOptions,
    cancel: &Cancel,
) -> Result<Vec<Photon>> {
    medium.validate()?;
    ensure_value!(
        opts.photons > 0,
        "photons",
        "at least one photon",
        opts.photons
    );
    ensure_value!(
        opts.step.is_finite() && opts.step > 0.0,
        "step",
        "a positive step",
        opts.step
    );
    light.validate()?;
    let majorant = medium.sigma_a.max() + medium.sigma_s.max();
    let flux = light.power() / opts.photons as f64;
    let chunks: Vec<Vec<Photon>> = (0..opts.photons)
        .into_par_iter()
        .map(|i| {
            if i % 4096 == 0 {
                cancel.check()?;
            }
            let mut rng = Stream::new(opts.seed, i as u64);
            let (start, dir) = light.emit(&mut rng);
            Ok(walk(medium, start, dir, flux, majorant, opts, &mut rng))
        })
        .collect::<Result<_>>()?;
    Ok(chunks.into_iter().flatten().collect())
}

/// One photon path's interactions.
fn walk(
    m: &Medium,
    start: P3,
    dir: P3,
    flux: f64,
    majorant: f64,
    opts: &PhotonOptions,
    rng: &mut Stream,
) -> Vec<Photon> {
    let mut out = Vec::new();
    if majorant <= 0.0 {
        return out;
    }
    let u01 = |rng: &mut Stream| (rng.next_f32() as f64).min(1.0 - 1e-9);
    // From outside: straight to the box, in by Snell's law with Fresnel's
    // share of the flux.
    let (mut x, mut v, mut opl, flux) = if m.inside(start) {
        (start, scale(dir, m.index.eval(start).0), 0.0, flux)
    } else {
        match m.enter(start, dir) {
            Some((at, v, dist, t)) if t > 0.0 => (at, v, m.outside * dist, flux * t),
            _ => return out,
        }
    };
    let mut bounce = 0u32;
    loop {
        // Delta tracking: tentative collisions at rate `majorant` along the
        // curved path, each real with probability σt(x) / majorant.
        let mut left = -(1.0 - u01(rng)).ln() / majorant;
        loop {
            let h = left.min(opts.step);
            (x, v, opl) = step_rk4(&m.index, x, v, opl, h);
            if !m.inside(x) || !x.iter().chain(&v).all(|c| c.is_finite()) {
                return out;
            }
            left -= h;
            if left > 0.0 {
                continue;
            }
            let sigma_t = m.sigma_a.at(x) + m.sigma_s.at(x);
            if u01(rng) * majorant < sigma_t {
                break;
            }
            left = -(1.0 - u01(rng)).ln() / majorant;
        }
        let d = scale(v, 1.0 / norm(v));
        out.push(Photon {
            position: x,
            direction: d,
            flux,
            optical: opl,
            bounce,
        });
        let (sa, ss) = (m.sigma_a.at(x), m.sigma_s.at(x));
        if bounce >= opts.max_bounces || u01(rng) * (sa + ss) >= ss {
            return out; // absorbed (Russian roulette with the albedo)
        }
        let cos = m.phase.sample_cos(rng.next_f32());
        let phi = 2.0 * std::f32::consts::PI * rng.next_f32();
        let dv = V3::new(d[0] as f32, d[1] as f32, d[2] as f32);
        let nd = rotate(dv, cos, phi).normalized();
        let nd = [nd.x as f64, nd.y as f64, nd.z as f64];
        let (n, _) = m.index.eval(x);
        v = scale(nd, n / norm(nd));
        bounce += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rrte::index::dot;
    use crate::rrte::{trace, Method, Trace};

    fn medium(index: IndexField, sa: Coefficient, ss: Coefficient) -> Medium {
        Medium {
            index,
            sigma_a: sa,
            sigma_s: ss,
            phase: Phase::HenyeyGreenstein(0.0),
            bounds: ([-50.0; 3], [50.0; 3]),
            outside: 1.0,
        }
    }

    fn opts(photons: usize) -> PhotonOptions {
        PhotonOptions {
            photons,
            step: 0.05,
            max_bounces: 64,
            seed: 3,
        }
    }

    #[test]
    fn free_paths_are_exponential_and_carry_their_time_of_flight() {
        let m = medium(
            IndexField::Constant(1.33),
            Coefficient::Constant(2.0),
            Coefficient::Constant(0.0),
        );
        let light = Light::Point {
            position: [0.0; 3],
            power: 5.0,
        };
        let p = trace_photons(&m, &light, &opts(40_000), &Cancel::new()).unwrap();
        assert_eq!(p.len(), 40_000); // each absorbed at its first interaction
        let r: Vec<f64> = p.iter().map(|q| norm(q.position)).collect();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        assert!(
            (mean - 0.5).abs() < 3.0 * 0.5 / 200.0,
            "mean free path {mean}"
        );
        let beyond = r.iter().filter(|&&d| d > 1.0).count() as f64 / r.len() as f64;
        assert!((beyond - (-2.0f64).exp()).abs() < 0.006, "{beyond}");
        for q in &p[..100] {
            assert!((q.optical - 1.33 * norm(q.position)).abs() < 1e-9);
            assert!((q.flux - 5.0 / 40_000.0).abs() < 1e-15 && q.bounce == 0);
        }
    }

    #[test]
    fn delta_tracking_gives_the_transmittance_of_a_varying_medium() {
        // σa(x) = 0.2 + 0.3 x on [0, 4] (a grid: exact for linear fields),
        // a beam along +x: P(first interaction beyond L) = exp(−∫σ).
        let values: Vec<f64> = (0..2 * 2 * 5).map(|i| 0.2 + 0.3 * (i % 5) as f64).collect();
        let grid = Sampled::coefficient(
            [5, 2, 2],
            values,
            [0.0, -1.0, -1.0],
            [1.0, 2.0, 2.0],
            "sigma_a",
        )
        .unwrap();
        let mut m = medium(
            IndexField::Constant(1.0),
            Coefficient::Grid(grid),
            Coefficient::Constant(0.0),
        );
        m.bounds = ([0.0, -1.0, -1.0], [4.0, 1.0, 1.0]);
        let light = Light::Beam {
            origin: [0.0; 3],
            direction: [1.0, 0.0, 0.0],
            power: 1.0,
        };
        let n = 40_000;
        let p = trace_photons(&m, &light, &opts(n), &Cancel::new()).unwrap();
        for l in [0.5f64, 1.5, 3.0] {
            let want = (-(0.2 * l + 0.15 * l * l)).exp();
            let got = (n - p.iter().filter(|q| q.position[0] <= l).count()) as f64 / n as f64;
            assert!(
                (got - want).abs() < 4.0 * (want * (1.0 - want) / n as f64).sqrt() + 1e-3,
                "L={l}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn photons_interact_on_the_curved_path_and_the_same_for_any_thread_count() {
        let index = IndexField::Linear {
            n0: 1.45,
            gradient: [0.0, -0.1, 0.0],
            origin: [0.0; 3],
        };
        let mut m = medium(
            index.clone(),
            Coefficient::Constant(0.0),
            Coefficient::Constant(0.3),
        );
        m.phase = Phase::HenyeyGreenstein(0.6);
        m.bounds = ([-1.0, -3.0, -1.0], [6.0, 3.0, 1.0]);
        let light = Light::Beam {
            origin: [0.0, 0.0, 0.0],
            direction: [1.0, 0.2, 0.0],
            power: 1.0,
        };
        let o = PhotonOptions {
            photons: 2000,
            step: 0.01,
            max_bounces: 8,
            seed: 9,
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| trace_photons(&m, &light, &o, &Cancel::new()).unwrap())
        };
        let (one, two) = (run(1), run(2));
        assert_eq!(one, two);
        // First interactions lie on the laser's curved path.
        let t = Trace {
            method: Method::Rk4,
            step: 0.01,
            length: 8.0,
            tolerance: None,
            max_nodes: 1 << 20,
        };
        let path = trace(&index, [0.0; 3], [1.0, 0.2, 0.0], &t, &Cancel::new()).unwrap();
        for q in one.iter().filter(|q| q.bounce == 0).take(200) {
            let d = path
                .points
                .iter()
                .map(|p| {
                    norm([
                        p[0] - q.position[0],
                        p[1] - q.position[1],
                        p[2] - q.position[2],
                    ])
                })
                .fold(f64::MAX, f64::min);
            assert!(d < 0.006, "{:?} is {d} from the path", q.position);
        }
        assert!(one.iter().any(|q| q.bounce > 0)); // and they scatter
    }

    #[test]
    fn bad_media_and_lights_are_refused() {
        let m = medium(
            IndexField::Constant(1.0),
            Coefficient::Constant(-1.0),
            Coefficient::Constant(0.0),
        );
        let light = Light::Point {
            position: [0.0; 3],
            power: 1.0,
        };
        let e = trace_photons(&m, &light, &opts(10), &Cancel::new()).unwrap_err();
        assert!(e.to_string().contains("sigma_a"), "{e}");
    }

    #[test]
    fn lights_emit_from_where_and_whither_they_should() {
        let mut rng = Stream::new(1, 2);
        let d = [0.0, 0.6, 0.8];
        let spot = Light::Spot {
            position: [1.0, 2.0, 3.0],
            direction: d,
            angle: 0.3,
            power: 1.0,
        };
        let area = Light::Area {
            center: [0.0; 3],
            normal: [0.0, 0.0, 2.0],
            radius: 0.5,
            power: 1.0,
        };
        let sun = Light::Directional {
            center: [0.0, 0.0, 5.0],
            direction: [1.0, 0.0, -1.0],
            radius: 2.0,
            power: 1.0,
        };
        let (mut mean_cos, n) = (0.0, 20_000);
        for _ in 0..n {
            let (p, w) = spot.emit(&mut rng);
            assert_eq!(p, [1.0, 2.0, 3.0]);
            assert!(dot(w, d) >= 0.3f64.cos() - 1e-9 && (norm(w) - 1.0).abs() < 1e-12);
            let (p, w) = area.emit(&mut rng);
            assert!(p[2] == 0.0 && norm(p) <= 0.5 + 1e-12 && w[2] >= 0.0);
            mean_cos += w[2] / n as f64;
            let (p, w) = sun.emit(&mut rng);
            let axis = scale([1.0, 0.0, -1.0], 0.5f64.sqrt());
            assert!((dot(w, axis) - 1.0).abs() < 1e-12);
            let off = [p[0], p[1], p[2] - 5.0];
            assert!(dot(off, axis).abs() < 1e-9 && norm(off) <= 2.0 + 1e-9);
        }
        // A Lambertian emitter: E[cos] = 2/3.
        assert!((mean_cos - 2.0 / 3.0).abs() < 0.01, "{mean_cos}");
        let bad = Light::Spot {
            position: [0.0; 3],
            direction: d,
            angle: 0.0,
            power: 1.0,
        };
        assert!(bad.validate().unwrap_err().to_string().contains("angle"));
    }

    #[test]
    fn light_enters_the_box_by_snell_and_fresnel() {
        assert!((fresnel_transmittance(1.0, 1.0, 1.5) - 0.96).abs() < 1e-12); // 1 − ((n−1)/(n+1))²
        assert_eq!(fresnel_transmittance(1.0, 1.3, 1.3), 1.0);
        assert_eq!(fresnel_transmittance(0.5, 1.5, 1.0), 0.0); // 60° from glass: reflected
        let mut m = medium(
            IndexField::Constant(1.5),
            Coefficient::Constant(1.0),
            Coefficient::Constant(0.0),
        );
        m.bounds = ([-1.0; 3], [1.0; 3]);
        // A beam from outside at 45° onto the face z = 1: refracted to
        // sin t = sin 45° / 1.5, its photons carrying Fresnel's share.
        let h = 0.5f64.sqrt();
        let light = Light::Beam {
            origin: [-1.0, 0.0, 2.0],
            direction: [h, 0.0, -h],
            power: 1.0,
        };
        let p = trace_photons(&m, &light, &opts(2000), &Cancel::new()).unwrap();
        let want_t = fresnel_transmittance(h, 1.0, 1.5);
        let sin_t = h / 1.5;
        for q in &p {
            assert!((q.flux - want_t / 2000.0).abs() < 1e-15);
            assert!((q.direction[0] - sin_t).abs() < 1e-9 && q.direction[2] < 0.0);
            // On the refracted line from the entry point (0, 0, 1).
            let depth = 1.0 - q.position[2];
            assert!((q.position[0] - depth * sin_t / (1.0 - sin_t * sin_t).sqrt()).abs() < 1e-9);
        }
    }
}
