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
//!
//! Surfaces as in standard photon mapping: a view ray goes on by mirrors,
//! splits at smooth dielectrics into its reflected and refracted parts
//! (Fresnel's shares; across the interface basic radiance is continuous,
//! radiance scales by `n²`: the non-symmetric BTDF, or on request the
//! incorrect symmetric one), and ends on diffuse and rough surfaces with
//! the density estimate of the photons stored there.

use super::bsdf::{fresnel_reflectance, ggx_eval, reflect, refract_through, Bsdf};
use super::index::{add, cross, dot, norm, scale, sub, P3};
use super::photons::{Medium, Photon, Site};
use super::scene::{Move, Ray, Region, Scene, Wall};
use super::surface::Hit;
use crate::cancel::Cancel;
use crate::illum::phase::Phase;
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
    /// The incorrect, symmetric BTDF (radiance not scaled by `n²` across a
    /// refracting surface), for Figs. 3.9/3.10's comparisons.
    pub symmetric_btdf: bool,
    /// The most smooth-dielectric and mirror interactions along a view ray.
    pub max_depth: u32,
}

/// What the gather needs of a photon beyond its place, in the order of the
/// grid's cells: the factors of its term that depend on the photon alone,
/// computed once per render instead of once per view ray that passes it.
#[derive(Debug, Clone, Copy)]
struct Gathered {
    /// The unit direction the photon travelled in when it arrived.
    direction: P3,
    /// In a medium: `Φ σs/σt`, over `n²` for basic radiance; on a surface
    /// `Φ` (the surface estimate applies the eye side's `n²` itself).
    weight: f64,
    optical: f64,
    /// The medium's phase function at the photon (surface photons: unused).
    phase: Phase,
}

/// Photons in a hashed uniform grid of cells `radius` wide: the cost of a
/// query depends on the photons near it, not on how far apart the photons
/// lie (an infinite floor gathers photons far out). The cells of a row
/// along x hash to consecutive buckets and the photons are stored in bucket
/// order, so a query reads each row's photons from one stretch of memory
/// (the gather was bound by a cache miss per photon before).
struct PhotonGrid {
    cell: f64,
    mask: usize,
    /// Photons by bucket: `start[b] .. start[b + 1]`.
    start: Vec<usize>,
    /// Each photon's position and cell (to skip a bucket's photons of
    /// other cells), read for every photon a query passes.
    places: Vec<(P3, [i64; 3])>,
    /// The rest, read for those within the radius.
    gathered: Vec<Gathered>,
}

impl PhotonGrid {
    fn new(photons: Vec<(P3, Gathered)>, radius: f64) -> Self {
        let buckets = (2 * photons.len()).next_power_of_two().max(1);
        Self::with_buckets(photons, radius, buckets)
    }

    /// The grid with `buckets` (a power of two) hash buckets.
    fn with_buckets(photons: Vec<(P3, Gathered)>, radius: f64, buckets: usize) -> Self {
        let mut g = PhotonGrid {
            cell: radius,
            mask: buckets - 1,
            start: vec![0; buckets + 1],
            places: Vec::new(),
            gathered: Vec::new(),
        };
        let keys: Vec<([i64; 3], usize)> = photons
            .iter()
            .map(|(p, _)| {
                let c = g.cell_of(*p);
                (c, g.bucket(c))
            })
            .collect();
        for &(_, b) in &keys {
            g.start[b + 1] += 1;
        }
        for i in 0..buckets {
            g.start[i + 1] += g.start[i];
        }
        let mut fill = g.start.clone();
        let mut slot = vec![0usize; photons.len()];
        for (i, &(_, b)) in keys.iter().enumerate() {
            slot[i] = fill[b];
            fill[b] += 1;
        }
        let blank = Gathered {
            direction: [0.0; 3],
            weight: 0.0,
            optical: 0.0,
            phase: Phase::Rayleigh,
        };
        g.places = vec![([0.0; 3], [0; 3]); photons.len()];
        g.gathered = vec![blank; photons.len()];
        for ((&(p, info), &(c, _)), &s) in photons.iter().zip(&keys).zip(&slot) {
            g.places[s] = (p, c);
            g.gathered[s] = info;
        }
        g
    }

    /// The cell of `p` (64-bit: photons on a floor far out keep cells of
    /// their own).
    #[inline]
    fn cell_of(&self, p: P3) -> [i64; 3] {
        p.map(|c| (c / self.cell).floor() as i64)
    }

    #[inline]
    fn row(&self, j: i64, k: i64) -> u64 {
        let h = (j as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (k as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        h ^ (h >> 29)
    }

    #[inline]
    fn bucket(&self, c: [i64; 3]) -> usize {
        (self.row(c[1], c[2]).wrapping_add(c[0] as u64) as usize) & self.mask
    }

    /// Every photon in the cells that may hold points within `r` of the
    /// segment `a → b` (each once: a bucket's photons of other cells are
    /// skipped), a superset of those within `r`: `f(position, gathered)`.
    fn near(&self, a: P3, b: P3, r: f64, mut f: impl FnMut(P3, &Gathered)) {
        if self.places.is_empty() {
            return;
        }
        let lo = self.cell_of([0, 1, 2].map(|k| a[k].min(b[k]) - r));
        let hi = self.cell_of([0, 1, 2].map(|k| a[k].max(b[k]) + r));
        let ab = sub(b, a);
        let len2 = dot(ab, ab);
        // A cell may hold such points if its centre is within r plus half
        // its diagonal of the segment.
        let reach = r + 0.5 * 3f64.sqrt() * self.cell;
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                let row = self.row(j, k);
                for i in lo[0]..=hi[0] {
                    let c = [i, j, k];
                    let centre = c.map(|v| (v as f64 + 0.5) * self.cell);
                    let w = sub(centre, a);
                    let t = if len2 > 0.0 {
                        (dot(w, ab) / len2).clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                    let off = sub(w, scale(ab, t));
                    if dot(off, off) > reach * reach {
                        continue;
                    }
                    let bk = (row.wrapping_add(i as u64) as usize) & self.mask;
                    let span = self.start[bk]..self.start[bk + 1];
                    for (&(p, pc), info) in
                        self.places[span.clone()].iter().zip(&self.gathered[span])
                    {
                        if pc == c {
                            f(p, info);
                        }
                    }
                }
            }
        }
    }
}

/// The photon maps: one grid per medium (by region code) and per surface.
struct Maps {
    media: Vec<PhotonGrid>,
    surfaces: Vec<PhotonGrid>,
}

impl Maps {
    fn new(scene: &Scene, photons: &[Photon], radius: f64, basic: bool) -> Self {
        let k = scene.surfaces.len();
        let (mut media, mut surfaces) = (vec![Vec::new(); k + 1], vec![Vec::new(); k]);
        let info = |p: &Photon, weight: f64, phase: Phase| Gathered {
            direction: p.direction,
            weight,
            optical: p.optical,
            phase,
        };
        for p in photons {
            match p.site {
                Site::Medium(c) if (c as usize) <= k => {
                    let region = if c == 0 {
                        Region::World
                    } else {
                        Region::Inside(c - 1)
                    };
                    let m = scene.medium_of(region);
                    let x = p.position;
                    // Photons are stored at every interaction (density σt φ
                    // per unit flux), so σs φ = (σs / σt) × their density.
                    let (ss, sa) = (m.sigma_s.at(x), m.sigma_a.at(x));
                    let albedo = if ss + sa > 0.0 { ss / (ss + sa) } else { 0.0 };
                    let mut w = p.flux * albedo;
                    if basic {
                        let n = m.index.eval(x).0;
                        w /= n * n;
                    }
                    media[c as usize].push((x, info(p, w, m.phase_at(x))));
                }
                Site::Surface(c) if (c as usize) < k => {
                    surfaces[c as usize].push((p.position, info(p, p.flux, Phase::Rayleigh)))
                }
                _ => {} // (photons of another scene)
            }
        }
        let grid = |v: Vec<Vec<(P3, Gathered)>>| {
            v.into_iter().map(|p| PhotonGrid::new(p, radius)).collect()
        };
        Maps {
            media: grid(media),
            surfaces: grid(surfaces),
        }
    }
}

/// Render the radiance the photons estimate: `(height, width)` row-major,
/// row 0 at the top; with `g.times`, one such image per time
/// (`(times, height, width)`).
pub fn render(
    scene: &Scene,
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
    let view = View {
        scene,
        maps: Maps::new(scene, photons, g.radius, g.basic),
        g,
        area: PI * g.radius * g.radius,
    };
    let n_eye = scene.n(scene.region_at(camera.eye), camera.eye);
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
                let ray = scene.ray(camera.eye, scale(d, 1.0 / norm(d)), 0.0);
                view.trace(ray, 1.0, 0, &mut sums[col * frames..][..frames]);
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

/// A stretch of a view ray gathered at once: its start, optical length and
/// weight there, and its optical depth and arc length so far.
struct Segment {
    from: P3,
    opl: f64,
    w: f64,
    tau: f64,
    len: f64,
    /// `(arc length, optical depth)` from the start at each step's end, so
    /// that the transmittance to a photon follows σt within the segment.
    marks: [(f64, f64); MARKS],
    count: usize,
}

/// Steps one gathered segment holds at most.
const MARKS: usize = 32;

impl Segment {
    /// The optical depth from the start at the fraction `t` of its length.
    fn tau_at(&self, t: f64) -> f64 {
        let s = t * self.len;
        let (mut s0, mut tau0) = (0.0, 0.0);
        for &(s1, tau1) in &self.marks[..self.count] {
            if s <= s1 {
                return tau0 + (tau1 - tau0) * (s - s0) / (s1 - s0).max(1e-300);
            }
            (s0, tau0) = (s1, tau1);
        }
        self.tau
    }
}

/// A gathered segment's length in radii: the cells a segment's query
/// visits grow by a radius on each side, so longer segments test fewer
/// photons twice; the path's sag over four radii is far below one.
const SEGMENT: f64 = 4.0;

/// `∫ σt ds` over the step `a → b` of arc length `h` (Simpson's rule).
fn optical_depth(s: &Scene, r: Region, a: P3, b: P3, h: f64) -> f64 {
    let sigma_t = |p: P3| s.sigma_t(r, p);
    h / 6.0 * (sigma_t(a) + 4.0 * sigma_t(scale(add(a, b), 0.5)) + sigma_t(b))
}

/// Weights below this end a view ray (or one of its branches).
const CUTOFF: f64 = 1e-6;

/// The gathering pass's shared state.
struct View<'a> {
    scene: &'a Scene,
    maps: Maps,
    g: &'a Gather,
    area: f64,
}

impl View<'_> {
    /// Add `term` of light that travelled the optical length `path` from
    /// the light to the eye: to the steady sum, or per camera time by the
    /// light's emission when it left.
    #[inline]
    fn add(&self, sums: &mut [f64], term: f64, path: f64) {
        if self.g.times.is_empty() {
            sums[0] += term;
            return;
        }
        for (sum, &tc) in sums.iter_mut().zip(&self.g.times) {
            *sum += term * self.g.emission.at(tc - path);
        }
    }

    /// The factor on radiance crossing a smooth interface towards the eye,
    /// from index `far` into `near`: the non-symmetric BTDF's `(near /
    /// far)²` on radiance, none on basic radiance; the symmetric (incorrect)
    /// one `(far / near)²` more.
    fn crossing(&self, near: f64, far: f64) -> f64 {
        let base = if self.g.basic {
            1.0
        } else {
            (near / far).powi(2)
        };
        if self.g.symmetric_btdf {
            base * (far / near).powi(2)
        } else {
            base
        }
    }

    /// Follow a view ray of weight `w` (transmittance × Fresnel's shares so
    /// far), gathering into `sums`: through media (the beam estimate along
    /// each chord), on by mirrors, split at smooth dielectrics, ending on
    /// diffuse and rough surfaces (the surface estimate there).
    fn trace(&self, mut ray: Ray, mut w: f64, mut depth: u32, sums: &mut [f64]) {
        let (s, g) = (self.scene, self.g);
        let mut travelled = 0.0;
        // The beam estimate runs over segments a few radii long (several
        // integrator steps; see SEGMENT).
        let mut seg: Option<Segment> = None;
        let mut ahead = None;
        while w > CUTOFF && travelled < g.length {
            let m = s.medium_of(ray.region);
            let glows = m.emission.max() > 0.0;
            let scattering = s.majorant(ray.region) > 0.0;
            // Straight through clear, constant media: to the next wall.
            let h = if scattering || glows || !s.constant(ray.region) {
                g.step.min(g.length - travelled)
            } else {
                f64::INFINITY
            };
            let opl0 = ray.opl;
            let (from, len, wall) = match s.advance_straight(&mut ray, h, &mut ahead) {
                Move::Gone => break,
                Move::Step { from, h } => (from, h, None),
                Move::Hit { from, h, hit, wall } => (from, h, Some((hit, wall))),
            };
            travelled += len;
            if glows && len > 0.0 {
                self.glow(m, from, ray.x, len, (opl0, ray.opl), w, sums);
            }
            if scattering && len > 0.0 {
                let dtau = optical_depth(s, ray.region, from, ray.x, len);
                let sg = seg.get_or_insert(Segment {
                    from,
                    opl: opl0,
                    w,
                    tau: 0.0,
                    len: 0.0,
                    marks: [(0.0, 0.0); MARKS],
                    count: 0,
                });
                sg.tau += dtau;
                sg.len += len;
                sg.marks[sg.count] = (sg.len, sg.tau);
                sg.count += 1;
                w *= (-dtau).exp();
                if sg.len >= SEGMENT * g.radius || sg.count == MARKS || wall.is_some() {
                    self.beam(ray.region.code(), sg, ray.x, ray.opl, sums);
                    seg = None;
                }
            }
            let Some((hit, wall)) = wall else {
                continue;
            };
            let d = ray.direction();
            let wo = scale(d, -1.0); // towards the eye
            let n = hit.normal;
            let bsdf = match wall {
                Wall::Box => Bsdf::Dielectric { roughness: 0.0 },
                Wall::Surface(k) => s.surfaces[k as usize].bsdf,
            };
            let here = s.n(ray.region, hit.point);
            match bsdf {
                Bsdf::Diffuse { albedo } => {
                    let k = match wall {
                        Wall::Surface(k) => k,
                        Wall::Box => unreachable!("the box is a dielectric"),
                    };
                    let f = albedo / PI;
                    self.surface(k, &hit, ray.opl, w, here, sums, |direction, _| {
                        // Light from the eye's side only.
                        (dot(direction, n) * dot(d, n) > 0.0).then_some(f)
                    });
                    return;
                }
                Bsdf::Mirror { reflectance } => {
                    w *= reflectance;
                    ray.v = scale(reflect(wo, n), here);
                }
                Bsdf::Dielectric { roughness } => {
                    let (n1, n2, next) = s.across(ray.region, wall, &hit);
                    if roughness > 0.0 {
                        let Wall::Surface(k) = wall else {
                            unreachable!("the box is smooth")
                        };
                        let sym = g.symmetric_btdf;
                        self.surface(k, &hit, ray.opl, w, n1, sums, |_, wi| {
                            let same = dot(wi, n) * dot(wo, n) > 0.0;
                            let (ni, nt) = if same { (n1, n2) } else { (n2, n1) };
                            let f = ggx_eval(wi, wo, n, ni, nt, roughness);
                            Some(if sym && !same {
                                f * (ni / n1).powi(2)
                            } else {
                                f
                            })
                        });
                        return;
                    }
                    if depth >= g.max_depth {
                        return;
                    }
                    depth += 1;
                    let f = fresnel_reflectance(dot(wo, n), n1, n2);
                    let mirrored = Ray {
                        v: scale(reflect(wo, n), n1),
                        ..ray
                    };
                    match refract_through(wo, n, n1, n2) {
                        Some(t) if f < 1.0 => {
                            if w * f > CUTOFF {
                                self.trace(mirrored, w * f, depth, sums);
                            }
                            w *= (1.0 - f) * self.crossing(n1, n2);
                            ray.region = next;
                            ray.v = scale(t, n2);
                        }
                        _ => ray = mirrored, // total internal reflection
                    }
                }
            }
        }
        if let Some(sg) = seg {
            self.beam(ray.region.code(), &sg, ray.x, ray.opl, sums);
        }
    }

    /// The medium's emission seen along the step `a → b` (arc length `h`,
    /// optical lengths `opl` at its ends) by a ray of weight `w`: `∫ T ε`
    /// (basic: `ε / n²`) by Simpson's rule, the transmittance from the
    /// step's start.
    #[allow(clippy::too_many_arguments)]
    fn glow(&self, m: &Medium, a: P3, b: P3, h: f64, opl: (f64, f64), w: f64, sums: &mut [f64]) {
        let mid = scale(add(a, b), 0.5);
        let e = |p: P3| {
            let v = m.emission.at(p);
            if self.g.basic {
                v / m.index.eval(p).0.powi(2)
            } else {
                v
            }
        };
        let st = |p: P3| m.sigma_a.at(p) + m.sigma_s.at(p);
        let (sa, sm, sb) = (st(a), st(mid), st(b));
        let t_mid = (-(sa + sm) * h / 4.0).exp();
        let t_end = (-h / 6.0 * (sa + 4.0 * sm + sb)).exp();
        let sum = h / 6.0 * (e(a) + 4.0 * e(mid) * t_mid + e(b) * t_end);
        self.add(sums, w * sum, 0.5 * (opl.0 + opl.1));
    }

    /// The beam estimate along a segment's chord to `b` (optical length
    /// `opl_b` there) in the medium stored under `code`: adds to `sums`.
    fn beam(&self, code: u32, sg: &Segment, b: P3, opl_b: f64, sums: &mut [f64]) {
        let g = self.g;
        let a = sg.from;
        let chord = sub(b, a);
        let len2 = dot(chord, chord).max(1e-300);
        let view = scale(chord, -1.0 / len2.sqrt()); // towards the eye
        self.maps.media[code as usize].near(a, b, g.radius, |x, p| {
            let t = dot(sub(x, a), chord) / len2;
            if !(0.0..1.0).contains(&t) {
                return;
            }
            let off = sub(sub(x, a), scale(chord, t));
            if dot(off, off) > g.radius * g.radius {
                return;
            }
            // The photon travelled along p.direction; it is seen by light
            // scattered from there towards the eye.
            let phase = p.phase.eval(dot(p.direction, view) as f32) as f64;
            let term = sg.w * p.weight * phase * (-sg.tau_at(t)).exp() / self.area;
            self.add(sums, term, p.optical + sg.opl + t * (opl_b - sg.opl));
        });
    }

    /// The surface estimate at `hit` on surface `k` (index `n_eye_side` on
    /// the eye's side): `Σ f Φ / (π r²)` over the photons within the
    /// radius, `f(photon, wi)` the BSDF (or `None`: not seen).
    #[allow(clippy::too_many_arguments)]
    fn surface(
        &self,
        k: u32,
        hit: &Hit,
        opl: f64,
        w: f64,
        n_eye_side: f64,
        sums: &mut [f64],
        f: impl Fn(P3, P3) -> Option<f64>,
    ) {
        let r = self.g.radius;
        let scale_basic = if self.g.basic {
            1.0 / (n_eye_side * n_eye_side)
        } else {
            1.0
        };
        self.maps.surfaces[k as usize].near(hit.point, hit.point, r, |x, p| {
            if norm(sub(x, hit.point)) > r {
                return;
            }
            let wi = scale(p.direction, -1.0);
            if let Some(fv) = f(p.direction, wi) {
                let term = w * fv * p.weight * scale_basic / self.area;
                self.add(sums, term, p.optical + opl);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::illum::phase::Phase;
    use crate::rrte::{trace_photons, Coefficient, IndexField, Light, PhotonOptions};

    fn scene(m: Medium) -> Scene {
        Scene::new(m, Vec::new()).unwrap()
    }

    /// The grid's query against brute force: every photon within `r` of a
    /// segment is passed exactly once, whatever the segment's length and
    /// direction (rows of cells share buckets, so cells of one query can
    /// collide: a small table forces that here).
    #[test]
    fn a_query_passes_each_photon_near_the_segment_once() {
        let mut rng = crate::rng::Stream::new(3, 0);
        let mut u = move || 4.0 * rng.next_f32() as f64 - 2.0;
        let info = |k: usize| Gathered {
            direction: [0.0, 0.0, 1.0],
            weight: k as f64,
            optical: 0.0,
            phase: Phase::Rayleigh,
        };
        let photons: Vec<(P3, Gathered)> = (0..3000).map(|k| ([u(), u(), u()], info(k))).collect();
        let r = 0.3;
        // 64 buckets for thousands of cells: many collisions.
        let grid = PhotonGrid::with_buckets(photons.clone(), r, 64);
        let dist2 = |p: P3, a: P3, b: P3| {
            let ab = sub(b, a);
            let t = (dot(sub(p, a), ab) / dot(ab, ab).max(1e-300)).clamp(0.0, 1.0);
            let off = sub(sub(p, a), scale(ab, t));
            dot(off, off)
        };
        for _ in 0..200 {
            let a = [u(), u(), u()];
            let b = add(a, scale([u(), u(), u()], 0.5));
            let mut seen = vec![0u32; photons.len()];
            grid.near(a, b, r, |x, g| {
                if dist2(x, a, b) <= r * r {
                    seen[g.weight as usize] += 1;
                }
            });
            for (k, (x, _)) in photons.iter().enumerate() {
                let want = u32::from(dist2(*x, a, b) <= r * r);
                assert_eq!(seen[k], want, "photon {k} at {x:?}, segment {a:?} -> {b:?}");
            }
        }
    }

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
            anisotropy: None,
            emission: Coefficient::Constant(0.0),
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
            majorant: Default::default(),
        };
        let photons = trace_photons(&scene(m.clone()), &light, &opts, &Cancel::new()).unwrap();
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
            symmetric_btdf: false,
            max_depth: 8,
        };
        let got = render(&scene(m.clone()), &photons, &cam, &g, &Cancel::new()).unwrap()[0] as f64;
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
            anisotropy: None,
            emission: Coefficient::Constant(0.0),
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
            majorant: Default::default(),
        };
        let photons = trace_photons(&scene(m.clone()), &light, &opts, &Cancel::new()).unwrap();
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
            symmetric_btdf: false,
            max_depth: 8,
        };
        let b = render(&scene(m.clone()), &photons, &cam, &g, &Cancel::new()).unwrap();
        g.basic = false;
        let s = render(&scene(m.clone()), &photons, &cam, &g, &Cancel::new()).unwrap();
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
        let movie = render(&scene(m.clone()), &photons, &cam, &g, &Cancel::new()).unwrap();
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
