//! Rays, axis-aligned boxes and grid traversal (Amanatides & Woo DDA).

use std::ops::{Add, Mul, Neg, Sub};

/// A 3-vector of `f32` in world or voxel coordinates (x, y, z).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct V3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

impl V3 {
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }
    pub fn from_array(a: [f32; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }
    pub fn to_array(self) -> [f32; 3] {
        [self.x, self.y, self.z]
    }
    #[inline(always)]
    pub fn dot(self, o: V3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline]
    pub fn cross(self, o: V3) -> V3 {
        V3::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }
    #[inline]
    pub fn length(self) -> f32 {
        self.dot(self).sqrt()
    }
    /// Unit vector; the zero vector stays zero.
    #[inline]
    pub fn normalized(self) -> V3 {
        let l = self.length();
        if l > 0.0 {
            self * (1.0 / l)
        } else {
            self
        }
    }
    #[inline]
    pub fn mul_elem(self, o: V3) -> V3 {
        V3::new(self.x * o.x, self.y * o.y, self.z * o.z)
    }
    #[inline]
    pub fn div_elem(self, o: V3) -> V3 {
        V3::new(self.x / o.x, self.y / o.y, self.z / o.z)
    }
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

impl Add for V3 {
    type Output = V3;
    #[inline]
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f32> for V3 {
    type Output = V3;
    #[inline]
    fn mul(self, s: f32) -> V3 {
        V3::new(self.x * s, self.y * s, self.z * s)
    }
}
impl Neg for V3 {
    type Output = V3;
    #[inline]
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}

/// A ray `origin + t * dir`. `dir` need not be unit length, but the
/// renderers use unit directions so that `t` is a world distance.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: V3,
    pub dir: V3,
}

impl Ray {
    #[inline]
    pub fn at(&self, t: f32) -> V3 {
        self.origin + self.dir * t
    }
}

/// A half-space `normal · p < offset` (`closed`: `<=`). The two sides of one
/// plane, `(n, c, false)` and `(−n, −c, true)`, split every ray exactly
/// (negation is exact in floating point), so regions bounded by shared
/// planes tile space with no sample taken twice or lost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfSpace {
    pub normal: [f32; 3],
    pub offset: f32,
    pub closed: bool,
}

impl HalfSpace {
    /// How far `p` lies outside (world units; negative inside).
    pub fn distance(&self, p: V3) -> f32 {
        let n = V3::from_array(self.normal);
        (n.dot(p) - self.offset) / n.length()
    }
}

/// An axis-aligned box `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub lo: V3,
    pub hi: V3,
}

impl Aabb {
    /// Slab test: the parameter interval `(t_enter, t_exit)` where the ray is
    /// inside the box, clipped to `t >= 0`; `None` if it misses.
    pub fn intersect(&self, ray: &Ray) -> Option<(f32, f32)> {
        let mut t0 = 0.0f32;
        let mut t1 = f32::INFINITY;
        for (o, d, lo, hi) in [
            (ray.origin.x, ray.dir.x, self.lo.x, self.hi.x),
            (ray.origin.y, ray.dir.y, self.lo.y, self.hi.y),
            (ray.origin.z, ray.dir.z, self.lo.z, self.hi.z),
        ] {
            if d == 0.0 {
                if o < lo || o > hi {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d;
            let (mut ta, mut tb) = ((lo - o) * inv, (hi - o) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
        Some((t0, t1))
    }
}

/// One cell visited by [`Dda`]: its integer coordinates and the ray
/// parameter interval `[t_in, t_out)` spent inside it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellSpan {
    pub cell: [usize; 3],
    pub t_in: f32,
    pub t_out: f32,
}

/// Amanatides–Woo traversal of a grid of `dims` unit cells whose corner
/// `(0,0,0)` is at the coordinate origin. The ray must be given in the grid's
/// coordinates (cell units); it visits the cells between `t_start` and `t_end`.
#[derive(Debug, Clone)]
pub struct Dda {
    // Crate-visible: the interval model's `CellWalk` starts from them.
    pub(crate) cell: [i64; 3],
    pub(crate) step: [i64; 3],
    pub(crate) t_max: [f32; 3],
    pub(crate) t_delta: [f32; 3],
    /// The cells walked: `lo ≤ cell < hi` (spans are numbered from `lo`).
    pub(crate) lo: [i64; 3],
    pub(crate) hi: [i64; 3],
    pub(crate) t: f32,
    pub(crate) t_end: f32,
}

impl Dda {
    #[inline(always)]
    pub fn new(ray: &Ray, dims: [usize; 3], t_start: f32, t_end: f32) -> Self {
        Self::within(ray, [0; 3], dims, t_start, t_end)
    }

    /// The traversal of the `dims` cells from cell `lo` of a larger grid,
    /// the ray in that grid's coordinates: the same crossings as a walk of
    /// the larger grid, the spans numbered from `lo`.
    #[inline(always)]
    pub fn within(ray: &Ray, lo: [usize; 3], dims: [usize; 3], t_start: f32, t_end: f32) -> Self {
        let o = ray.origin.to_array();
        let d = ray.dir.to_array();
        let lo = lo.map(|v| v as i64);
        let hi = [0, 1, 2].map(|a| lo[a] + dims[a] as i64);
        // Start from the midpoint of the first tiny piece of the interval so that
        // a start exactly on a face selects the cell the ray enters.
        let probe = t_start + (t_end - t_start).min(1e-4) * 0.5;
        let mut cell = [0i64; 3];
        let mut step = [0i64; 3];
        let mut t_max = [f32::INFINITY; 3];
        let mut t_delta = [f32::INFINITY; 3];
        for a in 0..3 {
            let p = o[a] + d[a] * probe;
            cell[a] = (p.floor() as i64).clamp(lo[a], hi[a] - 1);
            if d[a] > 0.0 {
                step[a] = 1;
                t_delta[a] = 1.0 / d[a];
                t_max[a] = ((cell[a] + 1) as f32 - o[a]) / d[a];
            } else if d[a] < 0.0 {
                step[a] = -1;
                t_delta[a] = -1.0 / d[a];
                t_max[a] = (cell[a] as f32 - o[a]) / d[a];
            }
        }
        Self {
            cell,
            step,
            t_max,
            t_delta,
            lo,
            hi,
            t: t_start,
            t_end,
        }
    }
}

impl Iterator for Dda {
    type Item = CellSpan;

    #[inline(always)]
    fn next(&mut self) -> Option<CellSpan> {
        if self.t >= self.t_end {
            return None;
        }
        for a in 0..3 {
            if self.cell[a] < self.lo[a] || self.cell[a] >= self.hi[a] {
                return None;
            }
        }
        let axis = if self.t_max[0] < self.t_max[1] {
            if self.t_max[0] < self.t_max[2] {
                0
            } else {
                2
            }
        } else if self.t_max[1] < self.t_max[2] {
            1
        } else {
            2
        };
        // Plain comparisons: the values are finite, and f32::min/max would
        // add NaN handling to the hottest loop of empty-space skipping.
        let mut t_out = self.t_max[axis];
        if t_out > self.t_end {
            t_out = self.t_end;
        }
        if t_out < self.t {
            t_out = self.t;
        }
        let span = CellSpan {
            cell: [
                (self.cell[0] - self.lo[0]) as usize,
                (self.cell[1] - self.lo[1]) as usize,
                (self.cell[2] - self.lo[2]) as usize,
            ],
            t_in: self.t,
            t_out,
        };
        self.t = t_out;
        self.cell[axis] += self.step[axis];
        self.t_max[axis] += self.t_delta[axis];
        Some(span)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dda_within_a_window_takes_the_whole_grids_crossings() {
        let ray = Ray {
            origin: V3::new(-3.1, 2.2, 40.5),
            dir: V3::new(0.61, 0.23, -0.91),
        };
        let (lo, dims) = ([4usize, 3, 8], [9usize, 12, 30]);
        let boxed = Aabb {
            lo: V3::new(lo[0] as f32, lo[1] as f32, lo[2] as f32),
            hi: V3::new(
                (lo[0] + dims[0]) as f32,
                (lo[1] + dims[1]) as f32,
                (lo[2] + dims[2]) as f32,
            ),
        };
        let (ta, tb) = boxed.intersect(&ray).unwrap();
        // Over the window's stretch of the ray: the whole grid's spans,
        // numbered from the window's corner.
        let whole: Vec<CellSpan> = Dda::new(&ray, [20, 20, 50], ta, tb)
            .filter(|s| (0..3).all(|a| s.cell[a] >= lo[a] && s.cell[a] < lo[a] + dims[a]))
            .map(|s| CellSpan {
                cell: [0, 1, 2].map(|a| s.cell[a] - lo[a]),
                ..s
            })
            .collect();
        let win: Vec<CellSpan> = Dda::within(&ray, lo, dims, ta, tb).collect();
        assert!(win.len() > 5);
        assert_eq!(win, whole);
    }

    fn unit_box() -> Aabb {
        Aabb {
            lo: V3::new(0.0, 0.0, 0.0),
            hi: V3::new(1.0, 2.0, 3.0),
        }
    }

    #[test]
    fn ray_box_hits_and_misses() {
        let b = unit_box();
        let r = Ray {
            origin: V3::new(-1.0, 1.0, 1.0),
            dir: V3::new(1.0, 0.0, 0.0),
        };
        let (t0, t1) = b.intersect(&r).unwrap();
        assert!((t0 - 1.0).abs() < 1e-6 && (t1 - 2.0).abs() < 1e-6);
        let miss = Ray {
            origin: V3::new(-1.0, 5.0, 1.0),
            dir: V3::new(1.0, 0.0, 0.0),
        };
        assert!(b.intersect(&miss).is_none());
        // Origin inside: entry clipped to 0.
        let inside = Ray {
            origin: V3::new(0.5, 1.0, 1.0),
            dir: V3::new(0.0, 0.0, -1.0),
        };
        let (t0, t1) = b.intersect(&inside).unwrap();
        assert_eq!(t0, 0.0);
        assert!((t1 - 1.0).abs() < 1e-6);
        // Pointing away.
        let away = Ray {
            origin: V3::new(2.0, 1.0, 1.0),
            dir: V3::new(1.0, 0.0, 0.0),
        };
        assert!(b.intersect(&away).is_none());
    }

    #[test]
    fn ray_box_diagonal_matches_closed_form() {
        let b = unit_box();
        let d = V3::new(1.0, 2.0, 3.0).normalized();
        let r = Ray {
            origin: V3::new(0.0, 0.0, 0.0) - d * 2.0,
            dir: d,
        };
        let (t0, t1) = b.intersect(&r).unwrap();
        assert!((t0 - 2.0).abs() < 1e-5);
        assert!((t1 - (2.0 + 14f32.sqrt())).abs() < 1e-5);
    }

    /// The DDA must visit exactly the cells a dense sampling of the ray
    /// passes through, in order, with contiguous intervals.
    #[test]
    fn dda_visits_the_cells_of_dense_sampling() {
        let dims = [7usize, 5, 6];
        let mut seed = 12345u32;
        let mut rnd = || {
            seed = crate::rng::pcg_hash(seed);
            seed as f32 / u32::MAX as f32
        };
        for _ in 0..200 {
            let o = V3::new(rnd() * 7.0, rnd() * 5.0, rnd() * 6.0);
            let d = V3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5).normalized();
            let ray = Ray { origin: o, dir: d };
            let bx = Aabb {
                lo: V3::default(),
                hi: V3::new(7.0, 5.0, 6.0),
            };
            let (t0, t1) = bx.intersect(&ray).unwrap();
            let spans: Vec<CellSpan> = Dda::new(&ray, dims, t0, t1).collect();
            assert!((spans[0].t_in - t0).abs() < 1e-6);
            for w in spans.windows(2) {
                assert_eq!(w[0].t_out, w[1].t_in);
                let diff: usize = (0..3).map(|a| w[0].cell[a].abs_diff(w[1].cell[a])).sum();
                assert_eq!(diff, 1, "neighbouring cells share a face");
            }
            assert!((spans.last().unwrap().t_out - t1).abs() < 1e-4);
            // Points strictly inside each span lie in that span's cell.
            for s in &spans {
                if s.t_out - s.t_in < 1e-3 {
                    continue;
                }
                let p = ray.at(0.5 * (s.t_in + s.t_out));
                let c = [
                    p.x.floor() as usize,
                    p.y.floor() as usize,
                    p.z.floor() as usize,
                ];
                assert_eq!(c, s.cell);
            }
        }
    }
}
