//! A refracting scene: the medium in its box, clear space of index
//! `outside` around it, and surfaces; and how light moves through it, one
//! step at a time, for photons and view rays alike.
//!
//! Light is always in one region: the box's medium, the clear space
//! outside, or the interior of a dielectric surface (a medium of its own:
//! clear glass, or a scattering, continuously refracting liquid). Inside a
//! medium whose index varies a step follows the ray equation by RK4 and the
//! chord between its ends is tested against the surfaces and the box's
//! faces (a curved segment's surface hits, approximated by its chord); in
//! clear, constant-index regions light goes straight to the next surface.

use super::bsdf::Bsdf;
use super::index::{add, norm, scale, sub, IndexField, P3};
use super::majorant::MajorantGrid;
use super::path::{step, Method};
use super::photons::{Coefficient, Medium};
use super::surface::{Hit, Shape};
use crate::illum::phase::Phase;
use crate::{ensure_value, Result};

/// A surface: its shape and scattering; a dielectric's closed shape holds
/// `inside`, the medium of its interior (its `bounds` and `outside` are set
/// from the shape).
#[derive(Debug, Clone)]
pub struct Surface {
    pub shape: Shape,
    pub bsdf: Bsdf,
    pub inside: Option<Medium>,
}

/// Where light is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Region {
    /// Clear space of index `outside` around the box.
    Outside,
    /// The box's medium.
    World,
    /// The interior of the dielectric surface with this index.
    Inside(u32),
}

impl Region {
    /// The medium photons in this region are stored under: 0 the box's,
    /// `k + 1` the interior of surface `k` (none outside).
    pub fn code(self) -> u32 {
        match self {
            Region::Outside => u32::MAX,
            Region::World => 0,
            Region::Inside(k) => k + 1,
        }
    }
}

/// The wall ahead of a straight flight (see [`Scene::advance_straight`]).
#[derive(Debug, Clone, Copy)]
pub struct Ahead {
    /// Where the ray is, and its `n`-scaled direction and region.
    x: P3,
    v: P3,
    region: Region,
    /// The unit direction and the index.
    d: P3,
    n: f64,
    /// Arc length to the wall (or to the chord's end).
    left: f64,
    wall: Option<(Hit, Wall)>,
}

/// What a step met.
#[derive(Debug, Clone, Copy)]
pub enum Wall {
    Surface(u32),
    /// A face of the medium's box.
    Box,
}

/// The outcome of one step.
pub enum Move {
    /// Moved along the chord from `from`, arc length `h`.
    Step { from: P3, h: f64 },
    /// Stopped on `wall` at `hit`, arc length `h` from `from`.
    Hit {
        from: P3,
        h: f64,
        hit: Hit,
        wall: Wall,
    },
    /// Left the scene (nothing more ahead in clear space).
    Gone,
}

/// Light on its way: position, `v = n dx/ds`, optical length, region.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub x: P3,
    pub v: P3,
    pub opl: f64,
    pub region: Region,
}

impl Ray {
    pub fn direction(&self) -> P3 {
        scale(self.v, 1.0 / norm(self.v))
    }
}

/// A medium, its surfaces, and the clear space around.
#[derive(Debug, Clone)]
pub struct Scene {
    pub medium: Medium,
    pub surfaces: Vec<Surface>,
    /// How curved steps are integrated (RK4; Euler or piecewise Snell for
    /// the thesis's comparisons, Fig. 3.8).
    pub method: Method,
    clear: Medium,
    /// Straight travel's chord length: far beyond everything.
    far: f64,
    /// The radius of a ball about the origin that holds every bounded
    /// shape and the box.
    extent: f64,
    /// Per region code (box, interiors): the bounds of σt and whether the
    /// index is constant there (light goes straight).
    majorants: Vec<MajorantGrid>,
    /// σa + σs as one coefficient where they fit one grid (one lookup per
    /// tentative collision instead of two).
    sigma_t: Vec<Option<Coefficient>>,
    constant: Vec<bool>,
}

fn shape_bounds(s: &Shape) -> Option<(P3, P3)> {
    match s {
        Shape::Plane { .. } => None,
        Shape::Sphere { center, radius } => {
            Some((sub(*center, [*radius; 3]), add(*center, [*radius; 3])))
        }
        Shape::Cuboid { lo, hi } => Some((*lo, *hi)),
        Shape::Mesh(m) => Some(m.bounds_all()),
    }
}

impl Scene {
    pub fn new(medium: Medium, mut surfaces: Vec<Surface>) -> Result<Self> {
        medium.validate()?;
        let (lo, hi) = medium.bounds;
        let mut extent = norm(sub(hi, lo)) + norm(lo).max(norm(hi));
        for (k, s) in surfaces.iter_mut().enumerate() {
            s.shape.validate()?;
            match s.bsdf {
                Bsdf::Diffuse { albedo: r } | Bsdf::Mirror { reflectance: r } => {
                    ensure_value!(
                        (0.0..=1.0).contains(&r),
                        "albedo",
                        "a reflectance in [0, 1]",
                        r
                    );
                }
                Bsdf::Dielectric { roughness } => {
                    ensure_value!(
                        roughness.is_finite() && (0.0..=1.0).contains(&roughness),
                        "roughness",
                        "a GGX roughness in [0, 1] (0: smooth)",
                        roughness
                    );
                    let bounds = shape_bounds(&s.shape);
                    ensure_value!(
                        bounds.is_some() && s.inside.is_some(),
                        "surface",
                        "a dielectric with a closed shape (sphere, box, mesh) and its \
                         inside medium",
                        format!("surface {k}")
                    );
                    let inner = s.inside.as_mut().expect("checked above");
                    inner.bounds = bounds.expect("checked above");
                    inner.outside = medium.outside;
                    inner.validate()?;
                }
            }
            if let Some((a, b)) = shape_bounds(&s.shape) {
                extent = extent.max(norm(a)).max(norm(b));
            }
        }
        let clear = Medium {
            index: IndexField::Constant(medium.outside),
            sigma_a: Coefficient::Constant(0.0),
            sigma_s: Coefficient::Constant(0.0),
            phase: Phase::HenyeyGreenstein(0.0),
            anisotropy: None,
            emission: Coefficient::Constant(0.0),
            bounds: medium.bounds,
            outside: medium.outside,
        };
        let media = std::iter::once(&medium).chain(surfaces.iter().map(|s| {
            s.inside.as_ref().unwrap_or(&clear) // (opaque surfaces have none)
        }));
        let majorants: Vec<MajorantGrid> = media.clone().map(MajorantGrid::new).collect();
        let sigma_t = media.clone().map(|m| m.sigma_a.sum(&m.sigma_s)).collect();
        let constant = media
            .map(|m| matches!(m.index, IndexField::Constant(_)))
            .collect();
        Ok(Scene {
            medium,
            surfaces,
            method: Method::Rk4,
            clear,
            far: 1e3 * extent.max(1.0),
            extent: extent.max(1.0),
            majorants,
            sigma_t,
            constant,
        })
    }

    /// The medium of a region.
    pub fn medium_of(&self, r: Region) -> &Medium {
        match r {
            Region::Outside => &self.clear,
            Region::World => &self.medium,
            Region::Inside(k) => self.surfaces[k as usize]
                .inside
                .as_ref()
                .unwrap_or(&self.clear),
        }
    }

    /// The largest σt of a region (0 outside).
    pub fn majorant(&self, r: Region) -> f64 {
        self.majorant_grid(r).map_or(0.0, |g| g.max)
    }

    /// σt at `p` in region `r`.
    #[inline]
    pub fn sigma_t(&self, r: Region, p: P3) -> f64 {
        match r {
            Region::Outside => 0.0,
            _ => match &self.sigma_t[r.code() as usize] {
                Some(c) => c.at(p),
                None => {
                    let m = self.medium_of(r);
                    m.sigma_a.at(p) + m.sigma_s.at(p)
                }
            },
        }
    }

    /// The local bounds of σt in a region (none outside: it is clear).
    pub fn majorant_grid(&self, r: Region) -> Option<&MajorantGrid> {
        match r {
            Region::Outside => None,
            _ => Some(&self.majorants[r.code() as usize]),
        }
    }

    /// Whether the index is constant in a region (straight paths).
    pub fn constant(&self, r: Region) -> bool {
        match r {
            Region::Outside => true,
            _ => self.constant[r.code() as usize],
        }
    }

    /// The index at `p` in region `r`.
    #[inline]
    pub fn n(&self, r: Region, p: P3) -> f64 {
        self.medium_of(r).index.eval(p).0
    }

    /// Where light starting at `p` is: inside a dielectric (the first that
    /// holds it; dielectrics do not nest), in the box's medium, or outside.
    pub fn region_at(&self, p: P3) -> Region {
        let holder = self
            .surfaces
            .iter()
            .position(|s| matches!(s.bsdf, Bsdf::Dielectric { .. }) && s.shape.contains(p));
        match holder {
            Some(k) => Region::Inside(k as u32),
            None => self.outer_at(p),
        }
    }

    /// The box's medium or clear space at `p` (outside every dielectric).
    fn outer_at(&self, p: P3) -> Region {
        if self.medium.inside(p) {
            Region::World
        } else {
            Region::Outside
        }
    }

    /// The region beyond a wall for light crossing it at `hit` from `from`.
    pub fn beyond(&self, from: Region, wall: Wall, hit: &Hit) -> Region {
        match (wall, from) {
            (Wall::Box, Region::Outside) => Region::World,
            (Wall::Box, _) => Region::Outside,
            (Wall::Surface(k), Region::Inside(j)) if j == k => self.outer_at(hit.point),
            (Wall::Surface(k), _) => Region::Inside(k),
        }
    }

    /// A ray starting at `p` along `d` (unit) in its region.
    pub fn ray(&self, p: P3, d: P3, opl: f64) -> Ray {
        let region = self.region_at(p);
        Ray {
            x: p,
            v: scale(d, self.n(region, p)),
            opl,
            region,
        }
    }

    /// The nearest wall on the chord `a → b` for light in region `r`.
    fn nearest(&self, r: Region, a: P3, b: P3) -> Option<(Hit, Wall)> {
        const EPS: f64 = 1e-9;
        let mut best: Option<(Hit, Wall)> = None;
        let mut offer = |h: Option<Hit>, w: Wall| {
            if let Some(h) = h {
                if best.as_ref().is_none_or(|b| h.t < b.0.t) {
                    best = Some((h, w));
                }
            }
        };
        for (k, s) in self.surfaces.iter().enumerate() {
            offer(s.shape.intersect(a, b, EPS), Wall::Surface(k as u32));
        }
        // A surface in a face of the box (a floor under the medium) is met
        // first: else light would cross the face, start beyond the surface
        // within EPS of it, and pass through it.
        if !matches!(r, Region::Inside(_)) {
            let (lo, hi) = self.medium.bounds;
            let cuboid = Shape::Cuboid { lo, hi };
            if let Some(h) = cuboid.intersect(a, b, EPS) {
                if best.as_ref().is_none_or(|b| h.t < b.0.t - EPS) {
                    best = Some((h, Wall::Box));
                }
            }
        }
        best
    }

    /// Move `ray` by one step of arc length up to `h` (straight where the
    /// index is constant, `h` may then be infinite: to the next wall),
    /// stopping at the first wall.
    pub fn advance(&self, ray: &mut Ray, h: f64) -> Move {
        let from = ray.x;
        if self.constant(ray.region) {
            let (d, n, len) = (ray.direction(), norm(ray.v), h.min(self.far));
            let to = add(from, scale(d, len));
            return match self.nearest(ray.region, from, to) {
                Some((hit, wall)) => {
                    ray.x = hit.point;
                    ray.opl += n * hit.t * len;
                    Move::Hit {
                        from,
                        h: hit.t * len,
                        hit,
                        wall,
                    }
                }
                None if len < self.far => {
                    ray.x = to;
                    ray.opl += n * len;
                    Move::Step { from, h: len }
                }
                None => Move::Gone,
            };
        }
        let m = self.medium_of(ray.region);
        let (x1, v1, opl1) = step(self.method, &m.index, ray.x, ray.v, ray.opl, h);
        if !x1.iter().chain(&v1).all(|c| c.is_finite()) {
            return Move::Gone;
        }
        match self.nearest(ray.region, from, x1) {
            Some((hit, wall)) => {
                let t = hit.t;
                let v = add(scale(ray.v, 1.0 - t), scale(v1, t));
                ray.x = hit.point;
                ray.v = scale(v, m.index.eval(hit.point).0 / norm(v));
                ray.opl += t * (opl1 - ray.opl);
                Move::Hit {
                    from,
                    h: t * h,
                    hit,
                    wall,
                }
            }
            None => {
                (ray.x, ray.v, ray.opl) = (x1, v1, opl1);
                Move::Step { from, h }
            }
        }
    }

    /// [`Scene::advance`] for the many short steps of one straight flight
    /// (delta tracking's tentative collisions, a view ray's nodes): the
    /// wall ahead is found once per flight and kept in `ahead`, so that a
    /// step short of it tests no shape. `ahead` is dropped, and found again,
    /// whenever the ray is not where the last step left it (turned,
    /// refracted, moved by the caller). Steps short of the wall land where
    /// [`Scene::advance`] puts them, bit for bit; only which wall a step
    /// meets within the intersection tolerance (`EPS` of the chord, here
    /// the flight's 4 extents rather than the step) may differ. A hit's `t`
    /// is a fraction of that chord.
    pub fn advance_straight(&self, ray: &mut Ray, h: f64, ahead: &mut Option<Ahead>) -> Move {
        if !self.constant(ray.region) {
            *ahead = None;
            return self.advance(ray, h);
        }
        let fresh =
            matches!(ahead, Some(a) if a.x == ray.x && a.v == ray.v && a.region == ray.region);
        if !fresh {
            if norm(ray.x) > self.extent {
                *ahead = None;
                return self.advance(ray, h);
            }
            // Every bounded wall lies within 2 extents of a point inside
            // the extent; a chord of 4 keeps `EPS`'s share of it small.
            let (d, chord) = (ray.direction(), 4.0 * self.extent);
            let wall = self.nearest(ray.region, ray.x, add(ray.x, scale(d, chord)));
            *ahead = Some(Ahead {
                x: ray.x,
                v: ray.v,
                region: ray.region,
                d,
                n: norm(ray.v),
                left: wall.map_or(chord, |(hit, _)| hit.t * chord),
                wall,
            });
        }
        let a = ahead.as_mut().expect("set above");
        if h < a.left {
            let from = ray.x;
            ray.x = add(from, scale(a.d, h));
            ray.opl += a.n * h;
            a.left -= h;
            a.x = ray.x;
            return Move::Step { from, h };
        }
        match a.wall.take() {
            Some((hit, wall)) => {
                let (from, h) = (ray.x, a.left);
                ray.x = hit.point;
                ray.opl += a.n * h;
                *ahead = None;
                Move::Hit { from, h, hit, wall }
            }
            None => {
                *ahead = None;
                self.advance(ray, h)
            }
        }
    }

    /// The indices on this side and beyond a dielectric wall at `hit` for
    /// light in region `r`, and the region beyond.
    pub fn across(&self, r: Region, wall: Wall, hit: &Hit) -> (f64, f64, Region) {
        let next = self.beyond(r, wall, hit);
        (self.n(r, hit.point), self.n(next, hit.point), next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn medium(n: f64) -> Medium {
        Medium {
            index: IndexField::Constant(n),
            sigma_a: Coefficient::Constant(0.1),
            sigma_s: Coefficient::Constant(0.5),
            phase: Phase::HenyeyGreenstein(0.0),
            anisotropy: None,
            emission: Coefficient::Constant(0.0),
            bounds: ([-1.0; 3], [1.0; 3]),
            outside: 1.0,
        }
    }

    /// A diffuse floor in the box's bottom face: light going down meets the
    /// floor, not the face (crossing the face first, it would start beyond
    /// the floor within the tolerance and pass through it).
    #[test]
    fn a_surface_in_a_face_of_the_box_is_met_before_the_face() {
        let floor = Surface {
            shape: Shape::Plane {
                point: [0.0, 0.0, -1.0],
                normal: [0.0, 0.0, 1.0],
            },
            bsdf: Bsdf::Diffuse { albedo: 0.5 },
            inside: None,
        };
        let s = Scene::new(medium(1.33), vec![floor]).unwrap();
        for (start, h) in [([0.1, 0.2, 0.5], f64::INFINITY), ([0.1, 0.2, -0.5], 0.7)] {
            let mut ray = s.ray(start, [0.3, 0.0, -0.954], 0.0);
            let mut b = ray;
            let ahead = &mut None;
            for m in [s.advance(&mut ray, h), s.advance_straight(&mut b, h, ahead)] {
                match m {
                    Move::Hit { wall, .. } => assert!(matches!(wall, Wall::Surface(0))),
                    _ => panic!("no wall met from {start:?}"),
                }
            }
        }
    }

    /// A linear index that reaches zero inside the box is refused, naming
    /// the gradient (its parameters alone pass).
    #[test]
    fn an_index_through_zero_in_the_box_is_refused() {
        let mut m = medium(1.0);
        m.index = IndexField::Linear {
            n0: 1.35,
            gradient: [0.0, 0.0, -2.0],
            origin: [0.0; 3],
        };
        let e = Scene::new(m.clone(), Vec::new()).unwrap_err().to_string();
        assert!(
            e.contains("gradient") && e.contains("> 0 throughout"),
            "{e}"
        );
        m.index = IndexField::Linear {
            n0: 1.35,
            gradient: [0.0, 0.0, -0.3],
            origin: [0.0; 3],
        };
        assert!(Scene::new(m, Vec::new()).is_ok());
    }

    /// Many short steps along straight flights, through a box holding a
    /// glass sphere and over a floor: `advance_straight` puts every step
    /// where `advance` does, bit for bit, and meets the same walls.
    #[test]
    fn straight_flights_step_as_advance_does() {
        let surfaces = vec![
            Surface {
                shape: Shape::Sphere {
                    center: [0.3, 0.0, 0.0],
                    radius: 0.4,
                },
                bsdf: Bsdf::Dielectric { roughness: 0.0 },
                inside: Some(medium(1.5)),
            },
            Surface {
                shape: Shape::Plane {
                    point: [0.0, 0.0, -0.9],
                    normal: [0.0, 0.0, 1.0],
                },
                bsdf: Bsdf::Diffuse { albedo: 0.5 },
                inside: None,
            },
        ];
        let s = Scene::new(medium(1.33), surfaces).unwrap();
        let mut rng = Stream::new(7, 0);
        let (mut steps, mut hits) = (0, 0);
        for _ in 0..400 {
            let u = |r: &mut Stream| 2.0 * r.next_f32() as f64 - 1.0;
            let p = [0.95 * u(&mut rng), 0.95 * u(&mut rng), 0.95 * u(&mut rng)];
            let d = [u(&mut rng), u(&mut rng), u(&mut rng)];
            if norm(d) < 0.1 {
                continue;
            }
            let mut a = s.ray(p, scale(d, 1.0 / norm(d)), 0.0);
            let mut b = a;
            let mut ahead = None;
            for _ in 0..200 {
                let h = 0.05 * rng.next_f32() as f64;
                match (
                    s.advance(&mut a, h),
                    s.advance_straight(&mut b, h, &mut ahead),
                ) {
                    (Move::Step { .. }, Move::Step { .. }) => {
                        assert_eq!((a.x, a.opl), (b.x, b.opl));
                        steps += 1;
                    }
                    (Move::Hit { wall: wa, .. }, Move::Hit { wall: wb, .. }) => {
                        assert_eq!(format!("{wa:?}"), format!("{wb:?}"));
                        assert!(norm(sub(a.x, b.x)) < 1e-12, "{:?} vs {:?}", a.x, b.x);
                        assert!((a.opl - b.opl).abs() < 1e-12);
                        hits += 1;
                        break;
                    }
                    _ => panic!("advance and advance_straight moved differently from {p:?}"),
                }
            }
        }
        assert!(steps > 5_000 && hits > 300, "{steps} steps, {hits} hits");
    }
}
