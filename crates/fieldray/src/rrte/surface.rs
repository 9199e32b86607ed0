//! Surfaces in a refracting scene: planes, spheres, boxes and triangle
//! meshes (over a bounding-volume hierarchy), intersected by the straight
//! chords that approximate a curved path between two integrator nodes.
//!
//! Every hit reports the shape's outward geometric normal; a ray meets the
//! front side where it travels against that normal. Closed shapes
//! (spheres, boxes, closed meshes) bound an interior, which a dielectric
//! fills with a medium of its own.

use super::index::{add, cross, dot, norm, scale, sub, P3};
use crate::{ensure_value, Result};

/// A shape.
#[derive(Debug, Clone)]
pub enum Shape {
    /// The infinite plane through `point` facing `normal` (its front side).
    Plane {
        point: P3,
        normal: P3,
    },
    Sphere {
        center: P3,
        radius: f64,
    },
    /// An axis-aligned box.
    Cuboid {
        lo: P3,
        hi: P3,
    },
    Mesh(Mesh),
}

/// Where a chord meets a shape: the fraction `t` of the chord, the point
/// and the unit outward normal there.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub t: f64,
    pub point: P3,
    pub normal: P3,
}

fn unit(v: P3) -> P3 {
    scale(v, 1.0 / norm(v))
}

impl Shape {
    pub fn validate(&self) -> Result<()> {
        let finite = |p: &P3| p.iter().all(|c| c.is_finite());
        match self {
            Shape::Plane { point, normal } => {
                ensure_value!(
                    finite(point) && finite(normal) && norm(*normal) > 0.0,
                    "plane",
                    "a finite point and a non-zero normal",
                    format!("{point:?}, {normal:?}")
                );
            }
            Shape::Sphere { center, radius } => {
                ensure_value!(
                    finite(center) && radius.is_finite() && *radius > 0.0,
                    "sphere",
                    "a finite centre and a positive radius",
                    format!("{center:?}, {radius}")
                );
            }
            Shape::Cuboid { lo, hi } => {
                ensure_value!(
                    (0..3).all(|a| lo[a].is_finite() && hi[a].is_finite() && lo[a] < hi[a]),
                    "box",
                    "corners (lo, hi) with lo < hi on every axis",
                    format!("{lo:?}, {hi:?}")
                );
            }
            Shape::Mesh(_) => {} // checked when built
        }
        Ok(())
    }

    /// Whether `p` lies inside the closed shape (planes have no inside;
    /// meshes count crossings of a ray from `p`, so need to be closed).
    pub fn contains(&self, p: P3) -> bool {
        match self {
            Shape::Plane { .. } => false,
            Shape::Sphere { center, radius } => norm(sub(p, *center)) < *radius,
            Shape::Cuboid { lo, hi } => (0..3).all(|a| p[a] > lo[a] && p[a] < hi[a]),
            Shape::Mesh(m) => {
                let (lo, hi) = m.bounds_all();
                if (0..3).any(|a| p[a] < lo[a] || p[a] > hi[a]) {
                    return false;
                }
                // An odd number of crossings along an arbitrary direction.
                let d = scale(
                    [0.5773, 0.5774, 0.5775],
                    4.0 * norm(sub(hi, lo)).max(1e-300),
                );
                let (mut a, mut crossings) = (p, 0u32);
                while let Some((t, _)) = m.intersect(a, d, 1e-9) {
                    crossings += 1;
                    a = add(a, scale(d, t));
                    if crossings > 1 << 16 {
                        break;
                    }
                }
                crossings % 2 == 1
            }
        }
    }

    /// The nearest hit of the chord `a → b` with `t` in `(eps, 1]`.
    pub fn intersect(&self, a: P3, b: P3, eps: f64) -> Option<Hit> {
        let d = sub(b, a);
        let (t, normal) = match self {
            Shape::Plane { point, normal } => {
                let n = unit(*normal);
                let den = dot(n, d);
                if den == 0.0 {
                    return None;
                }
                (dot(n, sub(*point, a)) / den, n)
            }
            Shape::Sphere { center, radius } => {
                let oc = sub(a, *center);
                let (qa, qb, qc) = (dot(d, d), dot(oc, d), dot(oc, oc) - radius * radius);
                let disc = qb * qb - qa * qc;
                if disc < 0.0 || qa == 0.0 {
                    return None;
                }
                let r = disc.sqrt();
                let t0 = (-qb - r) / qa;
                let t = if t0 > eps { t0 } else { (-qb + r) / qa };
                let p = add(a, scale(d, t));
                (t, scale(sub(p, *center), 1.0 / radius))
            }
            Shape::Cuboid { lo, hi } => slab(*lo, *hi, a, d, eps)?,
            Shape::Mesh(m) => m.intersect(a, d, eps)?,
        };
        (t > eps && t <= 1.0).then(|| Hit {
            t,
            point: add(a, scale(d, t)),
            normal,
        })
    }
}

/// The first crossing of the box by `a + t d` with `t > eps` (entering or
/// leaving), and the outward normal of the face crossed.
fn slab(lo: P3, hi: P3, a: P3, d: P3, eps: f64) -> Option<(f64, P3)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut a0, mut a1) = (0usize, 0usize);
    for k in 0..3 {
        if d[k] == 0.0 {
            if a[k] < lo[k] || a[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (ta, tb) = ((lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]);
        let (near, far) = (ta.min(tb), ta.max(tb));
        if near > t0 {
            (t0, a0) = (near, k);
        }
        if far < t1 {
            (t1, a1) = (far, k);
        }
    }
    if t0 > t1 {
        return None;
    }
    let (t, k, entering) = if t0 > eps {
        (t0, a0, true)
    } else if t1 > eps {
        (t1, a1, false)
    } else {
        return None;
    };
    let mut n = [0.0; 3];
    // Entering, the face's outward normal opposes the ray; leaving, it follows it.
    n[k] = if (d[k] > 0.0) == entering { -1.0 } else { 1.0 };
    Some((t, n))
}

/// A triangle mesh over a bounding-volume hierarchy (binned by the
/// surface-area heuristic). Outward normals follow the vertex order
/// (counter-clockwise seen from outside), as OBJ and PLY files write them.
#[derive(Debug, Clone)]
pub struct Mesh {
    vertices: Vec<P3>,
    triangles: Vec<[u32; 3]>,
    nodes: Vec<Node>,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: P3,
    hi: P3,
    /// Leaf: the triangles `first .. first + count`; inner: `count == 0`
    /// and the children at `first` and `first + 1`.
    first: u32,
    count: u32,
}

const LEAF: usize = 4;
/// The tree's depth limit, so that traversal fits a fixed stack.
const MAX_DEPTH: usize = 60;
const BINS: usize = 12;

impl Mesh {
    /// A mesh of `vertices` and `triangles` (indices into them).
    pub fn new(vertices: Vec<P3>, triangles: Vec<[u32; 3]>) -> Result<Self> {
        ensure_value!(
            !triangles.is_empty(),
            "mesh",
            "at least one triangle",
            "none"
        );
        ensure_value!(
            vertices.iter().flatten().all(|c| c.is_finite()),
            "vertices",
            "finite coordinates",
            "NaN or infinity"
        );
        let nv = vertices.len() as u32;
        if let Some(bad) = triangles.iter().flatten().find(|&&i| i >= nv) {
            ensure_value!(false, "faces", format!("vertex indices below {nv}"), bad);
        }
        let mut m = Mesh {
            vertices,
            triangles,
            nodes: Vec::new(),
        };
        m.build();
        Ok(m)
    }

    pub fn triangles(&self) -> usize {
        self.triangles.len()
    }

    /// The mesh's bounding box.
    pub fn bounds_all(&self) -> (P3, P3) {
        (self.nodes[0].lo, self.nodes[0].hi)
    }

    fn corners(&self, t: &[u32; 3]) -> [P3; 3] {
        t.map(|i| self.vertices[i as usize])
    }

    fn bounds(&self, tris: &[[u32; 3]]) -> (P3, P3) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for t in tris {
            for p in self.corners(t) {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        (lo, hi)
    }

    fn build(&mut self) {
        let (lo, hi) = self.bounds(&self.triangles);
        self.nodes.push(Node {
            lo,
            hi,
            first: 0,
            count: self.triangles.len() as u32,
        });
        let mut stack = vec![(0usize, 0usize)];
        while let Some((i, depth)) = stack.pop() {
            let Node { first, count, .. } = self.nodes[i];
            let (first, count) = (first as usize, count as usize);
            if count <= LEAF || depth >= MAX_DEPTH {
                continue;
            }
            let Some(mid) = self.split(first, count) else {
                continue;
            };
            let left = self.nodes.len();
            for (f, c) in [(first, mid - first), (mid, first + count - mid)] {
                let (lo, hi) = self.bounds(&self.triangles[f..f + c]);
                self.nodes.push(Node {
                    lo,
                    hi,
                    first: f as u32,
                    count: c as u32,
                });
            }
            self.nodes[i].first = left as u32;
            self.nodes[i].count = 0;
            stack.extend([(left, depth + 1), (left + 1, depth + 1)]);
        }
    }

    /// Partition `first .. first + count` by the cheapest binned SAH split;
    /// the split index, or `None` when a leaf is cheaper.
    fn split(&mut self, first: usize, count: usize) -> Option<usize> {
        let centroid = |m: &Mesh, t: &[u32; 3]| {
            let c = m.corners(t);
            [0, 1, 2].map(|k| (c[0][k] + c[1][k] + c[2][k]) / 3.0)
        };
        let tris = &self.triangles[first..first + count];
        let (mut clo, mut chi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for t in tris {
            let c = centroid(self, t);
            for k in 0..3 {
                clo[k] = clo[k].min(c[k]);
                chi[k] = chi[k].max(c[k]);
            }
        }
        let area = |lo: P3, hi: P3| {
            let e = sub(hi, lo);
            if e[0] < 0.0 {
                0.0
            } else {
                e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
            }
        };
        let mut best = (f64::INFINITY, 0usize, 0.0f64);
        for k in 0..3 {
            let ext = chi[k] - clo[k];
            if ext <= 0.0 {
                continue;
            }
            let bin = |c: P3| (((c[k] - clo[k]) / ext * BINS as f64) as usize).min(BINS - 1);
            let mut boxes = [([f64::INFINITY; 3], [f64::NEG_INFINITY; 3], 0usize); BINS];
            for t in tris {
                let b = &mut boxes[bin(centroid(self, t))];
                for p in self.corners(t) {
                    (b.0, b.1) = (
                        [0, 1, 2].map(|a| b.0[a].min(p[a])),
                        [0, 1, 2].map(|a| b.1[a].max(p[a])),
                    );
                }
                b.2 += 1;
            }
            for s in 1..BINS {
                let grow = |range: &[([f64; 3], [f64; 3], usize)]| {
                    range.iter().fold(
                        ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3], 0usize),
                        |(lo, hi, n), b| {
                            (
                                [0, 1, 2].map(|a| lo[a].min(b.0[a])),
                                [0, 1, 2].map(|a| hi[a].max(b.1[a])),
                                n + b.2,
                            )
                        },
                    )
                };
                let (l, r) = (grow(&boxes[..s]), grow(&boxes[s..]));
                let cost = area(l.0, l.1) * l.2 as f64 + area(r.0, r.1) * r.2 as f64;
                if l.2 > 0 && r.2 > 0 && cost < best.0 {
                    best = (cost, k, clo[k] + ext * s as f64 / BINS as f64);
                }
            }
        }
        let (lo, hi) = self.bounds(tris);
        if !best.0.is_finite() || best.0 >= area(lo, hi) * count as f64 {
            return None;
        }
        let (k, at) = (best.1, best.2);
        let (mut i, mut j) = (first, first + count);
        while i < j {
            if centroid(self, &self.triangles[i])[k] < at {
                i += 1;
            } else {
                j -= 1;
                self.triangles.swap(i, j);
            }
        }
        (i > first && i < first + count).then_some(i)
    }

    /// The nearest triangle hit of `a + t d`, `t` in `(eps, 1]`.
    fn intersect(&self, a: P3, d: P3, eps: f64) -> Option<(f64, P3)> {
        let inv = d.map(|c| 1.0 / c);
        let mut best: Option<(f64, P3)> = None;
        // At most one pending sibling per level of the tree (MAX_DEPTH).
        let (mut stack, mut top) = ([0u32; MAX_DEPTH + 2], 1usize);
        while top > 0 {
            top -= 1;
            let n = &self.nodes[stack[top] as usize];
            let limit = best.map_or(1.0, |b| b.0);
            if !box_overlaps(n.lo, n.hi, a, inv, eps, limit) {
                continue;
            }
            if n.count == 0 {
                stack[top] = n.first;
                stack[top + 1] = n.first + 1;
                top += 2;
                continue;
            }
            for t in &self.triangles[n.first as usize..(n.first + n.count) as usize] {
                let [p0, p1, p2] = self.corners(t);
                if let Some(th) = triangle(p0, p1, p2, a, d, eps) {
                    if best.is_none_or(|b| th < b.0) {
                        best = Some((th, unit(cross(sub(p1, p0), sub(p2, p0)))));
                    }
                }
            }
        }
        best
    }
}

fn box_overlaps(lo: P3, hi: P3, a: P3, inv: P3, eps: f64, limit: f64) -> bool {
    let (mut t0, mut t1) = (eps, limit);
    for k in 0..3 {
        let (ta, tb) = ((lo[k] - a[k]) * inv[k], (hi[k] - a[k]) * inv[k]);
        let (near, far) = if ta <= tb { (ta, tb) } else { (tb, ta) };
        // NaN (a zero component on the slab's face) leaves the bounds alone.
        if near > t0 {
            t0 = near;
        }
        if far < t1 {
            t1 = far;
        }
    }
    t0 <= t1
}

/// Möller–Trumbore: the parameter of `a + t d` on the triangle.
fn triangle(p0: P3, p1: P3, p2: P3, a: P3, d: P3, eps: f64) -> Option<f64> {
    let (e1, e2) = (sub(p1, p0), sub(p2, p0));
    let p = cross(d, e2);
    let det = dot(e1, p);
    if det == 0.0 {
        return None;
    }
    let inv = 1.0 / det;
    let s = sub(a, p0);
    let u = dot(s, p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = cross(s, e1);
    let v = dot(d, q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = dot(e2, q) * inv;
    (t > eps && t <= 1.0).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An axis-aligned cube as 12 triangles, wound outward.
    pub(crate) fn cube_mesh(lo: P3, hi: P3) -> Mesh {
        let v: Vec<P3> = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { lo[0] } else { hi[0] },
                    if i & 2 == 0 { lo[1] } else { hi[1] },
                    if i & 4 == 0 { lo[2] } else { hi[2] },
                ]
            })
            .collect();
        let quads = [
            [0, 2, 3, 1], // z = lo
            [4, 5, 7, 6], // z = hi
            [0, 1, 5, 4], // y = lo
            [2, 6, 7, 3], // y = hi
            [0, 4, 6, 2], // x = lo
            [1, 3, 7, 5], // x = hi
        ];
        let tris = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        Mesh::new(v, tris).unwrap()
    }

    /// A unit sphere as an icosphere mesh (`levels` subdivisions).
    fn icosphere(levels: usize) -> Mesh {
        let p = (1.0 + 5f64.sqrt()) / 2.0;
        let mut v: Vec<P3> = [
            [-1.0, p, 0.0],
            [1.0, p, 0.0],
            [-1.0, -p, 0.0],
            [1.0, -p, 0.0],
            [0.0, -1.0, p],
            [0.0, 1.0, p],
            [0.0, -1.0, -p],
            [0.0, 1.0, -p],
            [p, 0.0, -1.0],
            [p, 0.0, 1.0],
            [-p, 0.0, -1.0],
            [-p, 0.0, 1.0],
        ]
        .iter()
        .map(|&q| unit(q))
        .collect();
        let mut f: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..levels {
            let mut next = Vec::new();
            let mut mid = std::collections::HashMap::new();
            let mut half = |a: u32, b: u32, v: &mut Vec<P3>| {
                *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    v.push(unit(scale(add(v[a as usize], v[b as usize]), 0.5)));
                    v.len() as u32 - 1
                })
            };
            for [a, b, c] in f {
                let (ab, bc, ca) = (half(a, b, &mut v), half(b, c, &mut v), half(c, a, &mut v));
                next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            f = next;
        }
        Mesh::new(v, f).unwrap()
    }

    #[test]
    fn shapes_are_hit_where_geometry_says_with_outward_normals() {
        let s = Shape::Sphere {
            center: [0.0, 0.0, 0.0],
            radius: 1.0,
        };
        let h = s
            .intersect([-3.0, 0.0, 0.0], [3.0, 0.0, 0.0], 1e-9)
            .unwrap();
        assert!((h.point[0] + 1.0).abs() < 1e-12 && h.normal == [-1.0, 0.0, 0.0]);
        // From inside the far wall, normal still outward.
        let h = s.intersect([0.0; 3], [0.0, 0.0, 5.0], 1e-9).unwrap();
        assert!((h.t - 0.2).abs() < 1e-12 && (h.normal[2] - 1.0).abs() < 1e-12);
        assert!(s
            .intersect([-3.0, 2.0, 0.0], [3.0, 2.0, 0.0], 1e-9)
            .is_none());
        let b = Shape::Cuboid {
            lo: [-1.0; 3],
            hi: [1.0; 3],
        };
        let h = b
            .intersect([0.0, -4.0, 0.0], [0.0, 4.0, 0.0], 1e-9)
            .unwrap();
        assert!((h.point[1] + 1.0).abs() < 1e-12 && h.normal == [0.0, -1.0, 0.0]);
        let h = b.intersect([0.0; 3], [0.0, 0.0, -4.0], 1e-9).unwrap();
        assert!(h.normal == [0.0, 0.0, -1.0] && (h.t - 0.25).abs() < 1e-12);
        let p = Shape::Plane {
            point: [0.0, 0.0, -2.0],
            normal: [0.0, 0.0, 2.0],
        };
        let h = p
            .intersect([1.0, 1.0, 0.0], [1.0, 1.0, -4.0], 1e-9)
            .unwrap();
        assert!((h.t - 0.5).abs() < 1e-12 && h.normal == [0.0, 0.0, 1.0]);
        assert!(p.intersect([0.0; 3], [0.0, 0.0, -1.0], 1e-9).is_none()); // short chord
    }

    #[test]
    fn the_bvh_finds_the_same_hits_as_the_box_and_the_sphere() {
        let m = Shape::Mesh(cube_mesh([-1.0; 3], [1.0; 3]));
        let b = Shape::Cuboid {
            lo: [-1.0; 3],
            hi: [1.0; 3],
        };
        let ico = icosphere(4);
        assert_eq!(ico.triangles(), 20 * 4usize.pow(4));
        let ico = Shape::Mesh(ico);
        let mut rng = crate::rng::Stream::new(1, 2);
        let mut u = || 6.0 * rng.next_f32() as f64 - 3.0;
        let (mut hits, mut sphere_err) = (0, 0.0f64);
        for _ in 0..2000 {
            let (a, bb) = ([u(), u(), u()], [u(), u(), u()]);
            match (m.intersect(a, bb, 1e-9), b.intersect(a, bb, 1e-9)) {
                (Some(x), Some(y)) => {
                    hits += 1;
                    assert!((x.t - y.t).abs() < 1e-9, "{a:?} {bb:?}");
                    assert!(dot(x.normal, y.normal) > 1.0 - 1e-9);
                }
                (None, None) => {}
                (x, y) => panic!("mesh {x:?} box {y:?} for {a:?} -> {bb:?}"),
            }
            // The icosphere approximates the unit sphere: hits within its sag.
            if let Some(h) = ico.intersect(a, bb, 1e-9) {
                sphere_err = sphere_err.max((norm(h.point) - 1.0).abs());
                assert!(dot(h.normal, unit(h.point)) > 0.99);
            }
        }
        assert!(hits > 300, "{hits}");
        assert!(sphere_err < 3e-3, "{sphere_err}");
    }

    #[test]
    fn points_are_inside_closed_shapes_and_meshes_by_crossings() {
        let cube = Shape::Mesh(cube_mesh([-1.0; 3], [1.0; 3]));
        let ico = Shape::Mesh(icosphere(2));
        let ball = Shape::Sphere {
            center: [0.0; 3],
            radius: 1.0,
        };
        let mut rng = crate::rng::Stream::new(4, 4);
        let mut u = || 3.0 * rng.next_f32() as f64 - 1.5;
        for _ in 0..2000 {
            let p = [u(), u(), u()];
            let inside_cube = p.iter().all(|c| c.abs() < 1.0);
            assert_eq!(cube.contains(p), inside_cube, "{p:?}");
            if (norm(p) - 1.0).abs() > 0.05 {
                assert_eq!(ico.contains(p), ball.contains(p), "{p:?}");
            }
        }
        let plane = Shape::Plane {
            point: [0.0; 3],
            normal: [0.0, 0.0, 1.0],
        };
        assert!(!plane.contains([0.0, 0.0, -1.0]));
    }

    #[test]
    fn bad_meshes_are_refused() {
        assert!(Mesh::new(vec![[0.0; 3]; 3], vec![]).is_err());
        assert!(Mesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 3]]).is_err());
        assert!(Mesh::new(vec![[f64::NAN; 3]; 3], vec![[0, 1, 2]]).is_err());
    }
}
