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

use super::bsdf::{fresnel_reflectance, ggx_sample, reflect, refract_through, Bsdf};
use super::index::{add, basis, dot, norm, scale, IndexField, Sampled, P3};
use super::scene::{Move, Ray, Scene, Wall};
use super::surface::Hit;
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
            Coefficient::Grid(g) => g.value(p),
        }
    }

    /// `self + other` as one coefficient where both fit one grid (a
    /// constant, a grid and a constant, or two grids of one layout).
    pub(crate) fn sum(&self, other: &Coefficient) -> Option<Coefficient> {
        use Coefficient::{Constant, Grid};
        Some(match (self, other) {
            (Constant(a), Constant(b)) => Constant(a + b),
            (Grid(g), Constant(c)) | (Constant(c), Grid(g)) => Grid(g.plus(None, *c)?),
            (Grid(a), Grid(b)) => Grid(a.plus(Some(b), 0.0)?),
        })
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
/// is a clear medium of index `outside` (air: 1): the box's faces are a
/// smooth dielectric interface (Snell's law, Fresnel's reflection, total
/// internal reflection).
#[derive(Debug, Clone)]
pub struct Medium {
    pub index: IndexField,
    pub sigma_a: Coefficient,
    pub sigma_s: Coefficient,
    pub phase: Phase,
    /// Henyey–Greenstein's g on a grid, in place of `phase` where given.
    pub anisotropy: Option<Sampled>,
    /// Light the medium emits per unit length (`σa Le`, `Le` the radiance
    /// in the medium): seen along view rays, and sent out as photons by
    /// [`Light::Glow`].
    pub emission: Coefficient,
    /// The box `(lo, hi)`.
    pub bounds: (P3, P3),
    pub outside: f64,
}

impl Medium {
    /// The phase function at `p`.
    #[inline]
    pub fn phase_at(&self, p: P3) -> Phase {
        match &self.anisotropy {
            Some(g) => Phase::HenyeyGreenstein(g.eval(p).0 as f32),
            None => self.phase,
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        self.index.validate()?;
        for (name, c) in [
            ("sigma_a", &self.sigma_a),
            ("sigma_s", &self.sigma_s),
            ("emission", &self.emission),
        ] {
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
        // A gradient that takes n (or n²) to zero inside the box would
        // pass the parameters' checks; n and n² are linear there, so their
        // least value is at a corner.
        let slope = match self.index {
            IndexField::Linear { .. } => Some("gradient"),
            IndexField::SquareLinear { .. } => Some("k"),
            _ => None,
        };
        if let Some(arg) = slope {
            for c in 0..8 {
                let p = [0, 1, 2].map(|a| if (c >> a) & 1 == 1 { hi[a] } else { lo[a] });
                let n = self.index.eval(p).0;
                ensure_value!(
                    n.is_finite() && n > 0.0,
                    arg,
                    "an index > 0 throughout the medium's box (a surface's inside: its \
                     bounding box)",
                    format!("n = {n} at the corner {p:?}")
                );
            }
        }
        Ok(())
    }

    #[inline]
    pub(crate) fn inside(&self, p: P3) -> bool {
        let (lo, hi) = self.bounds;
        (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a])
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
    /// The box medium's own emission, isotropic from where it glows: power
    /// `4π ∫ emission dV`.
    Glow,
}

/// Where a glowing medium emits: points drawn by the emission's cell
/// averages, weighted by the trilinear value over the average (unbiased).
struct GlowSampler {
    power: f64,
    cdf: Vec<f64>,
    cells: Vec<(P3, P3)>,
    means: Vec<f64>,
}

impl GlowSampler {
    fn new(m: &Medium) -> Result<Self> {
        let (lo, hi) = m.bounds;
        let (cells, means): (Vec<(P3, P3)>, Vec<f64>) = match &m.emission {
            Coefficient::Constant(c) => (vec![(lo, hi)], vec![*c]),
            Coefficient::Grid(g) => {
                let [nx, ny, nz] = g.dims;
                let at = |i: usize, j: usize, k: usize| g.values[(k * ny + j) * nx + i];
                let mut out = (Vec::new(), Vec::new());
                for k in 0..nz - 1 {
                    for j in 0..ny - 1 {
                        for i in 0..nx - 1 {
                            let mean = (0..8)
                                .map(|c| at(i + (c & 1), j + (c >> 1 & 1), k + (c >> 2)))
                                .sum::<f64>()
                                / 8.0;
                            let a = [i, j, k].map(|v| v as f64);
                            let c0 = [0, 1, 2].map(|d| g.origin[d] + a[d] * g.spacing[d]);
                            out.0.push((c0, add(c0, g.spacing)));
                            out.1.push(mean);
                        }
                    }
                }
                out
            }
        };
        let volume = |(a, b): &(P3, P3)| (b[0] - a[0]) * (b[1] - a[1]) * (b[2] - a[2]);
        let mut cdf = Vec::with_capacity(cells.len());
        let mut total = 0.0;
        for (c, &e) in cells.iter().zip(&means) {
            total += e * volume(c);
            cdf.push(total);
        }
        ensure_value!(
            total > 0.0 && total.is_finite(),
            "light",
            "a glow in a medium with emission somewhere",
            "no emission"
        );
        Ok(GlowSampler {
            power: 4.0 * std::f64::consts::PI * total,
            cdf,
            cells,
            means,
        })
    }

    /// A start, direction and flux weight (1 on average).
    fn emit(&self, m: &Medium, rng: &mut Stream) -> (P3, P3, f64) {
        let mut u = || rng.next_f32() as f64;
        let pick = u() * self.cdf[self.cdf.len() - 1];
        let i = self
            .cdf
            .partition_point(|&c| c <= pick)
            .min(self.cdf.len() - 1);
        let (a, b) = self.cells[i];
        let p = [0, 1, 2].map(|d| a[d] + u() * (b[d] - a[d]));
        let cos = 1.0 - 2.0 * u();
        let dir = about([0.0, 0.0, 1.0], cos, 2.0 * std::f64::consts::PI * u());
        let w = if self.means[i] > 0.0 {
            m.emission.at(p) / self.means[i]
        } else {
            0.0
        };
        (p, dir, w)
    }
}

/// The direction at polar `cos` and azimuth `phi` about the unit `d`.
pub(crate) fn about(d: P3, cos: f64, phi: f64) -> P3 {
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
            Light::Glow => return Ok(()), // checked by its sampler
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
            Light::Point { .. } | Light::Glow => [0.0, 0.0, 1.0],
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
            Light::Glow => 0.0, // the sampler's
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
            Light::Glow => unreachable!("a glow emits through its sampler"),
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

/// Where a photon is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Site {
    /// In a medium: 0 the box's, `k + 1` the interior of surface `k`.
    Medium(u32),
    /// On the diffuse or rough surface `k`.
    Surface(u32),
}

/// A stored photon: an interaction of a photon path with a medium or a
/// diffuse or rough surface.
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
    pub site: Site,
}

/// How photons are traced.
#[derive(Debug, Clone, Copy)]
pub struct PhotonOptions {
    pub photons: usize,
    /// The RK4 step along curved paths (world units).
    pub step: f64,
    pub max_bounces: u32,
    pub seed: u64,
    /// How delta tracking bounds σt.
    pub majorant: Majorant,
}

/// The bound of σt delta tracking uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Majorant {
    /// Each medium's cheaper one (see [`super::majorant::MajorantGrid`]).
    #[default]
    Auto,
    /// One global bound.
    Global,
    /// The grid of local bounds (where the coefficients vary).
    Grid,
}

/// Trace `opts.photons` photon paths from `light` through `scene`; the
/// photons of every path, paths in order.
pub fn trace_photons(
    scene: &Scene,
    light: &Light,
    opts: &PhotonOptions,
    cancel: &Cancel,
) -> Result<Vec<Photon>> {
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
    let glow = match light {
        Light::Glow => Some(GlowSampler::new(&scene.medium)?),
        _ => None,
    };
    let power = glow.as_ref().map_or(light.power(), |g| g.power);
    let flux = power / opts.photons as f64;
    // Paths in chunks of consecutive indices, each chunk's photons in one
    // vector, joined in index order: the same photons in the same order for
    // any thread count (one vector per path cost more than the walks of the
    // many paths that store nothing).
    const CHUNK: usize = 4096;
    let chunks: Vec<Vec<Photon>> = (0..opts.photons.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            cancel.check()?;
            let mut out = Vec::new();
            for i in c * CHUNK..((c + 1) * CHUNK).min(opts.photons) {
                let mut rng = Stream::new(opts.seed, i as u64);
                let (start, dir, w) = match &glow {
                    Some(g) => g.emit(&scene.medium, &mut rng),
                    None => {
                        let (s, d) = light.emit(&mut rng);
                        (s, d, 1.0)
                    }
                };
                out.extend(walk(scene, start, dir, flux * w, opts, &mut rng));
            }
            Ok(out)
        })
        .collect::<Result<_>>()?;
    Ok(chunks.concat())
}

/// Steps one photon path may take (total internal reflection in a clear
/// box could otherwise trap it for ever).
const MAX_STEPS: usize = 1 << 20;

#[inline]
fn u01(rng: &mut Stream) -> f64 {
    (rng.next_f32() as f64).min(1.0 - 1e-9)
}

/// One photon path's interactions.
fn walk(
    s: &Scene,
    start: P3,
    dir: P3,
    mut flux: f64,
    opts: &PhotonOptions,
    rng: &mut Stream,
) -> Vec<Photon> {
    let mut out = Vec::new();
    let mut ray = s.ray(start, dir, 0.0);
    let (mut bounce, mut steps) = (0u32, 0usize);
    // An optical depth to the next tentative collision (Exp(1)).
    let depth = |rng: &mut Stream| -(1.0 - u01(rng)).ln();
    let mut ahead = None;
    'flight: loop {
        // Delta tracking: tentative collisions at a rate `mu` that bounds σt
        // along each step (the region's local majorant about the step's
        // start, or its one global bound where the medium is uniform), each
        // real with probability σt(x) / mu.
        let grid = s.majorant_grid(ray.region).map(|g| g.forced(opts.majorant));
        let mut left = if s.majorant(ray.region) > 0.0 {
            depth(rng)
        } else {
            f64::INFINITY
        };
        loop {
            steps += 1;
            if steps > MAX_STEPS {
                return out;
            }
            let straight = s.constant(ray.region);
            let (mu, reach) = match grid {
                // Straight: cell by cell. Curved: steps within a ball of
                // at most half a cell.
                Some(g) if !g.uniform && straight => g.along(ray.x, ray.direction()),
                Some(g) if !g.uniform => {
                    let r = (0.5 * g.cell_size()).min(opts.step);
                    (g.around(ray.x, r), r)
                }
                _ => (s.majorant(ray.region), f64::INFINITY),
            };
            let dist = if mu > 0.0 { left / mu } else { f64::INFINITY };
            let limit = if straight {
                reach
            } else {
                reach.min(opts.step)
            };
            let collides = dist <= limit;
            match s.advance_straight(&mut ray, dist.min(limit), &mut ahead) {
                Move::Gone => return out,
                Move::Step { h, .. } => {
                    if !collides {
                        left -= mu * h;
                        continue;
                    }
                    if u01(rng) * mu < s.sigma_t(ray.region, ray.x) {
                        break;
                    }
                    left = depth(rng);
                }
                Move::Hit { hit, wall, .. } => {
                    let stored = out.len();
                    if !at_wall(s, &mut ray, &mut flux, hit, wall, bounce, &mut out, rng) {
                        return out;
                    }
                    if out.len() > stored {
                        bounce += 1;
                        if bounce > opts.max_bounces {
                            return out;
                        }
                    }
                    // A new free path in the region now entered (the
                    // exponential has no memory).
                    continue 'flight;
                }
            }
        }
        let d = ray.direction();
        out.push(Photon {
            position: ray.x,
            direction: d,
            flux,
            optical: ray.opl,
            bounce,
            site: Site::Medium(ray.region.code()),
        });
        let m = s.medium_of(ray.region);
        let (sa, ss) = (m.sigma_a.at(ray.x), m.sigma_s.at(ray.x));
        if bounce >= opts.max_bounces || u01(rng) * (sa + ss) >= ss {
            return out; // absorbed (Russian roulette with the albedo)
        }
        let cos = m.phase_at(ray.x).sample_cos(rng.next_f32());
        let phi = 2.0 * std::f32::consts::PI * rng.next_f32();
        let dv = V3::new(d[0] as f32, d[1] as f32, d[2] as f32);
        let nd = rotate(dv, cos, phi).normalized();
        let nd = [nd.x as f64, nd.y as f64, nd.z as f64];
        ray.v = scale(nd, m.index.eval(ray.x).0 / norm(nd));
        bounce += 1;
    }
}

/// A photon meets a wall: stored there if the surface is diffuse or
/// rough, then reflected or transmitted (Russian roulette with the
/// reflectance or albedo, Fresnel's reflectance choosing between the two
/// at a smooth dielectric) or absorbed (`false`).
#[allow(clippy::too_many_arguments)]
fn at_wall(
    s: &Scene,
    ray: &mut Ray,
    flux: &mut f64,
    hit: Hit,
    wall: Wall,
    bounce: u32,
    out: &mut Vec<Photon>,
    rng: &mut Stream,
) -> bool {
    let d = ray.direction();
    let wi = scale(d, -1.0);
    let n = hit.normal;
    let bsdf = match wall {
        Wall::Box => Bsdf::Dielectric { roughness: 0.0 },
        Wall::Surface(k) => s.surfaces[k as usize].bsdf,
    };
    let mut store = |k: u32| {
        out.push(Photon {
            position: hit.point,
            direction: d,
            flux: *flux,
            optical: ray.opl,
            bounce,
            site: Site::Surface(k),
        })
    };
    let here = s.n(ray.region, hit.point);
    match bsdf {
        Bsdf::Diffuse { albedo } => {
            if let Wall::Surface(k) = wall {
                store(k);
            }
            if u01(rng) >= albedo {
                return false;
            }
            let side = if dot(wi, n) > 0.0 { n } else { scale(n, -1.0) };
            let w = about(side, u01(rng).sqrt(), 2.0 * std::f64::consts::PI * u01(rng));
            ray.v = scale(w, here);
        }
        Bsdf::Mirror { reflectance } => {
            if u01(rng) >= reflectance {
                return false;
            }
            ray.v = scale(reflect(wi, n), here);
        }
        Bsdf::Dielectric { roughness } => {
            let (n1, n2, next) = s.across(ray.region, wall, &hit);
            if roughness > 0.0 {
                if let Wall::Surface(k) = wall {
                    store(k);
                }
                let u = [u01(rng), u01(rng), u01(rng)];
                let Some((wo, crossed, w)) = ggx_sample(wi, n, n1, n2, roughness, u) else {
                    return false;
                };
                *flux *= w;
                if crossed {
                    ray.region = next;
                    ray.v = scale(wo, n2);
                } else {
                    ray.v = scale(wo, n1);
                }
                return true;
            }
            let f = fresnel_reflectance(dot(wi, n), n1, n2);
            match refract_through(wi, n, n1, n2) {
                Some(t) if u01(rng) >= f => {
                    ray.region = next;
                    ray.v = scale(t, n2);
                }
                _ => ray.v = scale(reflect(wi, n), n1),
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rrte::index::dot;
    use crate::rrte::{trace, Method, Shape, Surface, Trace};

    fn medium(index: IndexField, sa: Coefficient, ss: Coefficient) -> Medium {
        Medium {
            index,
            sigma_a: sa,
            sigma_s: ss,
            phase: Phase::HenyeyGreenstein(0.0),
            anisotropy: None,
            emission: Coefficient::Constant(0.0),
            bounds: ([-50.0; 3], [50.0; 3]),
            outside: 1.0,
        }
    }

    fn scene(m: &Medium) -> Scene {
        Scene::new(m.clone(), Vec::new()).unwrap()
    }

    fn opts(photons: usize) -> PhotonOptions {
        PhotonOptions {
            photons,
            step: 0.05,
            max_bounces: 64,
            seed: 3,
            majorant: Majorant::Auto,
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
        let p = trace_photons(&scene(&m), &light, &opts(40_000), &Cancel::new()).unwrap();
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
        let p = trace_photons(&scene(&m), &light, &opts(n), &Cancel::new()).unwrap();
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
            majorant: Majorant::Auto,
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| trace_photons(&scene(&m), &light, &o, &Cancel::new()).unwrap())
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
        // (Forward photons: the beam's Fresnel reflection at the far face
        // comes back.)
        for q in one
            .iter()
            .filter(|q| q.bounce == 0 && q.direction[0] > 0.0)
            .take(200)
        {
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
        let e = Scene::new(m, Vec::new()).unwrap_err();
        assert!(e.to_string().contains("sigma_a"), "{e}");
        let _ = light;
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
        let mut m = medium(
            IndexField::Constant(1.5),
            Coefficient::Constant(50.0), // (all interact at once)
            Coefficient::Constant(0.0),
        );
        m.bounds = ([-1.0; 3], [1.0; 3]);
        // A beam from outside at 45° onto the face z = 1: refracted to
        // sin t = sin 45° / 1.5, Fresnel's share of the photons entering.
        let h = 0.5f64.sqrt();
        let light = Light::Beam {
            origin: [-1.0, 0.0, 2.0],
            direction: [h, 0.0, -h],
            power: 1.0,
        };
        let n = 20_000;
        let p = trace_photons(&scene(&m), &light, &opts(n), &Cancel::new()).unwrap();
        let want_t = 1.0 - fresnel_reflectance(h, 1.0, 1.5);
        let got = p.len() as f64 / n as f64;
        assert!((got - want_t).abs() < 4.0 * (want_t * (1.0 - want_t) / n as f64).sqrt());
        let sin_t = h / 1.5;
        for q in &p {
            assert!((q.flux - 1.0 / n as f64).abs() < 1e-15);
            assert!((q.direction[0] - sin_t).abs() < 1e-9 && q.direction[2] < 0.0);
            // On the refracted line from the entry point (0, 0, 1).
            let depth = 1.0 - q.position[2];
            assert!((q.position[0] - depth * sin_t / (1.0 - sin_t * sin_t).sqrt()).abs() < 1e-9);
        }
    }

    /// A clear glass slab (the box, n = 1.5, no absorption) lit from inside:
    /// beyond the critical angle every photon stays in, reflected totally
    /// from face to face; below it each face lets Fresnel's share out.
    #[test]
    fn the_box_reflects_internally() {
        let mut m = medium(
            IndexField::Constant(1.5),
            Coefficient::Constant(0.0),
            Coefficient::Constant(0.0),
        );
        m.bounds = ([-1.0, -1.0, -0.5], [1.0, 1.0, 0.5]);
        // A black block at x > 0.85 records what arrives there.
        let block = Surface {
            shape: Shape::Cuboid {
                lo: [0.85, -0.5, -0.49],
                hi: [0.95, 0.5, 0.49],
            },
            bsdf: Bsdf::Diffuse { albedo: 0.0 },
            inside: None,
        };
        let s = Scene::new(m, vec![block]).unwrap();
        let arrived = |degrees: f64| {
            let a = degrees.to_radians();
            let light = Light::Beam {
                origin: [-0.9, 0.0, 0.0],
                direction: [a.sin(), 0.0, a.cos()],
                power: 1.0,
            };
            let p = trace_photons(&s, &light, &opts(4000), &Cancel::new()).unwrap();
            assert!(p.iter().all(|q| q.site == Site::Surface(0)));
            // Faces met on the way: the z faces at z-travel 0.5, 1.5, ...
            let travel = 1.75 / a.tan();
            let faces = (0..).take_while(|k| 0.5 + *k as f64 <= travel).count() as i32;
            (p.len() as f64 / 4000.0, faces, a.cos())
        };
        // 60° from the normal (> 41.8°): all arrive.
        let (got, faces, _) = arrived(60.0);
        assert_eq!((got, faces), (1.0, 1));
        // 40°: R^faces arrive.
        let (got, faces, cos) = arrived(40.0);
        let want = fresnel_reflectance(cos, 1.5, 1.0).powi(faces);
        assert!(faces == 2 && want > 0.05);
        assert!(
            (got - want).abs() < 4.0 * (want / 4000.0).sqrt(),
            "{got} vs {want}"
        );
    }
}
