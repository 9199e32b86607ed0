//! Index-of-refraction fields: `n(x)` and its gradient `∇n(x)` (thesis
//! Section 3.5), analytic profiles with closed-form gradients and grids with
//! the exact gradient of their trilinear interpolant.

use crate::{ensure_shape, ensure_value, Result};

/// A point or vector in world units (double precision: the paths are
/// compared against closed forms).
pub type P3 = [f64; 3];

#[inline]
pub(crate) fn add(a: P3, b: P3) -> P3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub(crate) fn sub(a: P3, b: P3) -> P3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub(crate) fn scale(a: P3, s: f64) -> P3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub(crate) fn dot(a: P3, b: P3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub(crate) fn norm(a: P3) -> f64 {
    dot(a, a).sqrt()
}
#[inline]
pub(crate) fn cross(a: P3, b: P3) -> P3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Two unit vectors completing the unit `d` to an orthonormal basis.
pub(crate) fn basis(d: P3) -> (P3, P3) {
    let a = if d[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let u = cross(a, d);
    let u = scale(u, 1.0 / norm(u));
    (u, cross(d, u))
}

/// A field of refractive indices.
#[derive(Debug, Clone)]
pub enum IndexField {
    /// The same index everywhere: straight rays.
    Constant(f64),
    /// `n(x) = n0 + g · (x − origin)`: the constant-gradient medium the
    /// thesis validates against closed forms (Section 3.7).
    Linear { n0: f64, gradient: P3, origin: P3 },
    /// The Luneburg lens: `n = sqrt(2 − (r / R)²)` inside the sphere,
    /// `1` outside; parallel rays focus on the far side of the sphere.
    Luneburg { center: P3, radius: f64 },
    /// Maxwell's fish-eye: `n = n0 / (1 + (r / R)²)`; the rays are circles,
    /// and all rays from a point meet again at its image `−R² p / |p|²`.
    FishEye { center: P3, radius: f64, n0: f64 },
    /// A diffusion front about a sphere: `n = n_out + (n_in − n_out) ·
    /// erfc((r − r0) / w) / 2` (Fig. 3.9's erf profile).
    Erf {
        center: P3,
        r0: f64,
        width: f64,
        n_in: f64,
        n_out: f64,
    },
    /// Horizontal layers over a ground at height `ground` along `up`:
    /// `n = n_air + dn · exp(−h / scale)` for height `h` above it (a heated
    /// ground layer, `dn < 0`: the inferior mirage of Fig. 3.1).
    Layered {
        up: P3,
        ground: f64,
        n_air: f64,
        dn: f64,
        scale: f64,
    },
    /// `n² = n0² + k · (x − origin)`: the rays are parabolas (in the
    /// parameter `dτ = ds / n`, `d²x/dτ² = k / 2`).
    SquareLinear { n0: f64, k: P3, origin: P3 },
    /// `n = c / h` at height `h > 0` above the plane `ground` along `up`
    /// (Poincaré's half-space): the rays are circles centred on that plane.
    Hyperbolic { up: P3, ground: f64, c: f64 },
    /// Samples on a grid (x fastest) with the sample `[i, j, k]` at
    /// `origin + (i, j, k) · spacing`; trilinear in between; beyond the
    /// samples' box the nearest boundary value (continuous, as the ray
    /// equation needs) or a given `outside` value.
    Grid(GridIndex),
}

/// An index field sampled on a grid.
pub type GridIndex = Sampled;

/// What a grid's samples may be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Range {
    Positive,
    NonNegative,
    Anisotropy,
}

/// A scalar field sampled on a grid (an index of refraction, a scattering
/// coefficient): trilinear between the samples, with the exact gradient of
/// that interpolant.
#[derive(Debug, Clone)]
pub struct Sampled {
    pub(crate) dims: [usize; 3],
    pub(crate) values: Vec<f64>,
    pub(crate) origin: P3,
    pub(crate) spacing: P3,
    /// The value beyond the samples' box; `None`: the nearest boundary
    /// value (the field extended continuously).
    pub(crate) outside: Option<f64>,
}

impl Sampled {
    /// An index of refraction on a grid (positive values; `outside` beyond,
    /// or with `None` the boundary's values extended).
    pub fn new(
        dims: [usize; 3],
        values: Vec<f64>,
        origin: P3,
        spacing: P3,
        outside: Option<f64>,
    ) -> Result<Self> {
        Self::build(
            dims,
            values,
            origin,
            spacing,
            outside,
            "index",
            Range::Positive,
        )
    }

    /// A coefficient on a grid (values `>= 0`), named `what` in errors.
    pub fn coefficient(
        dims: [usize; 3],
        values: Vec<f64>,
        origin: P3,
        spacing: P3,
        what: &'static str,
    ) -> Result<Self> {
        Self::build(
            dims,
            values,
            origin,
            spacing,
            Some(0.0),
            what,
            Range::NonNegative,
        )
    }

    /// Henyey–Greenstein anisotropies on a grid (values in `(−1, 1)`),
    /// extended beyond the samples by the boundary's.
    pub fn anisotropy(dims: [usize; 3], values: Vec<f64>, origin: P3, spacing: P3) -> Result<Self> {
        Self::build(dims, values, origin, spacing, None, "g", Range::Anisotropy)
    }

    fn build(
        dims: [usize; 3],
        values: Vec<f64>,
        origin: P3,
        spacing: P3,
        outside: Option<f64>,
        what: &'static str,
        range: Range,
    ) -> Result<Self> {
        let positive = range == Range::Positive;
        let ok = |v: f64| match range {
            Range::Positive => v.is_finite() && v > 0.0,
            Range::NonNegative => v.is_finite() && v >= 0.0,
            Range::Anisotropy => v.is_finite() && v.abs() < 1.0,
        };
        ensure_shape!(
            dims.iter().all(|&n| n >= 2) && values.len() == dims.iter().product::<usize>(),
            what,
            "at least 2 samples along every axis, one value per sample",
            format!("{dims:?} with {} values", values.len())
        );
        ensure_value!(
            values.iter().all(|&v| ok(v)),
            what,
            match range {
                Range::Positive => "positive finite values",
                Range::NonNegative => "finite values >= 0",
                Range::Anisotropy => "anisotropies in (-1, 1)",
            },
            "a value out of range or not finite"
        );
        ensure_value!(
            spacing.iter().all(|&s| s.is_finite() && s > 0.0),
            "spacing",
            "positive finite sample spacings",
            format!("{spacing:?}")
        );
        if let Some(o) = outside {
            ensure_value!(
                o.is_finite() && (o > 0.0 || !positive && o == 0.0),
                "outside",
                "a positive finite index beyond the grid",
                o
            );
        }
        Ok(Self {
            dims,
            values,
            origin,
            spacing,
            outside,
        })
    }

    /// The largest sample (a majorant of the interpolant).
    pub fn max(&self) -> f64 {
        let beyond = self.outside.unwrap_or(0.0);
        self.values.iter().copied().fold(beyond, f64::max)
    }

    /// The value of the trilinear interpolant at `p` (without the gradient:
    /// what a coefficient needs, many times per photon).
    pub fn value(&self, p: P3) -> f64 {
        let [nx, ny, _] = self.dims;
        let mut cell = [0usize; 3];
        let mut f = [0.0f64; 3];
        for a in 0..3 {
            let n = self.dims[a];
            let mut u = (p[a] - self.origin[a]) / self.spacing[a];
            if !(u >= 0.0 && u <= (n - 1) as f64) {
                match self.outside {
                    Some(o) => return o,
                    None => u = u.clamp(0.0, (n - 1) as f64),
                }
            }
            let c = (u as usize).min(n - 2);
            cell[a] = c;
            f[a] = u - c as f64;
        }
        let base = (cell[2] * ny + cell[1]) * nx + cell[0];
        let v = &self.values;
        let lerp = |a: f64, b: f64, t: f64| a + t * (b - a);
        let plane = |o: usize| {
            let (c00, c10) = (v[o], v[o + 1]);
            let (c01, c11) = (v[o + nx], v[o + nx + 1]);
            lerp(lerp(c00, c10, f[0]), lerp(c01, c11, f[0]), f[1])
        };
        lerp(plane(base), plane(base + nx * ny), f[2])
    }

    /// The same grid with `other`'s samples added (same layout), and `c`.
    pub(crate) fn plus(&self, other: Option<&Sampled>, c: f64) -> Option<Sampled> {
        let mut out = self.clone();
        if let Some(o) = other {
            if (o.dims, o.origin, o.spacing, o.outside)
                != (self.dims, self.origin, self.spacing, self.outside)
            {
                return None;
            }
            for (a, b) in out.values.iter_mut().zip(&o.values) {
                *a += b;
            }
        }
        for a in out.values.iter_mut() {
            *a += c;
        }
        out.outside = out
            .outside
            .map(|o| o + other.and_then(|g| g.outside).unwrap_or(0.0) + c);
        Some(out)
    }

    /// The value and the gradient of the trilinear interpolant at `p`.
    pub fn eval(&self, p: P3) -> (f64, P3) {
        let [nx, ny, nz] = self.dims;
        let mut cell = [0usize; 3];
        let mut f = [0.0f64; 3];
        let mut flat = [false; 3]; // beyond the box along this axis: no slope
        for a in 0..3 {
            let mut u = (p[a] - self.origin[a]) / self.spacing[a];
            let n = self.dims[a];
            if !(u >= 0.0 && u <= (n - 1) as f64) {
                match self.outside {
                    Some(o) => return (o, [0.0; 3]),
                    None => {
                        flat[a] = true;
                        u = u.clamp(0.0, (n - 1) as f64);
                    }
                }
            }
            let c = (u.floor() as usize).min(n - 2);
            cell[a] = c;
            f[a] = u - c as f64;
        }
        let at = |i: usize, j: usize, k: usize| {
            self.values[((cell[2] + k) * ny + cell[1] + j) * nx + cell[0] + i]
        };
        let _ = nz;
        let (fx, fy, fz) = (f[0], f[1], f[2]);
        // Bilinear in x and y on the two z planes, then linear in z; the
        // derivatives of the same polynomial.
        let mut plane = [(0.0, 0.0, 0.0); 2];
        for (k, pl) in plane.iter_mut().enumerate() {
            let (c00, c10, c01, c11) = (at(0, 0, k), at(1, 0, k), at(0, 1, k), at(1, 1, k));
            let x0 = c00 + fx * (c10 - c00);
            let x1 = c01 + fx * (c11 - c01);
            let v = x0 + fy * (x1 - x0);
            let dx = (c10 - c00) + fy * ((c11 - c01) - (c10 - c00));
            let dy = x1 - x0;
            *pl = (v, dx, dy);
        }
        let (a, b) = (plane[0], plane[1]);
        let n = a.0 + fz * (b.0 - a.0);
        let mut g = [
            (a.1 + fz * (b.1 - a.1)) / self.spacing[0],
            (a.2 + fz * (b.2 - a.2)) / self.spacing[1],
            (b.0 - a.0) / self.spacing[2],
        ];
        for (g, &flat) in g.iter_mut().zip(&flat) {
            if flat {
                *g = 0.0;
            }
        }
        (n, g)
    }
}

/// `erfc` to about 1e-7 relative (Numerical Recipes' Chebyshev fit), and
/// its derivative `−2/√π e^{−x²}` exactly.
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

impl IndexField {
    /// Checks the parameters (every index positive where it is defined).
    pub fn validate(&self) -> Result<()> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        match self {
            IndexField::Constant(n) => {
                ensure_value!(positive(*n), "n", "a positive finite index", n)
            }
            IndexField::Linear { n0, gradient, .. } => {
                ensure_value!(positive(*n0), "n0", "a positive finite index", n0);
                ensure_value!(
                    gradient.iter().all(|g| g.is_finite()),
                    "gradient",
                    "a finite gradient",
                    format!("{gradient:?}")
                );
            }
            IndexField::Luneburg { radius, .. } | IndexField::FishEye { radius, .. } => {
                ensure_value!(positive(*radius), "radius", "a positive radius", radius);
                if let IndexField::FishEye { n0, .. } = self {
                    ensure_value!(positive(*n0), "n0", "a positive finite index", n0);
                }
            }
            IndexField::Erf {
                r0,
                width,
                n_in,
                n_out,
                ..
            } => {
                ensure_value!(positive(*width), "width", "a positive front width", width);
                ensure_value!(r0.is_finite(), "r0", "a finite radius", r0);
                ensure_value!(
                    positive(*n_in) && positive(*n_out),
                    "n_in/n_out",
                    "positive finite indices",
                    format!("{n_in}, {n_out}")
                );
            }
            IndexField::Layered {
                up,
                n_air,
                dn,
                scale,
                ground,
            } => {
                ensure_value!(
                    norm(*up) > 0.0,
                    "up",
                    "a non-zero direction",
                    format!("{up:?}")
                );
                ensure_value!(positive(*scale), "scale", "a positive height scale", scale);
                ensure_value!(
                    positive(*n_air) && positive(n_air + dn) && ground.is_finite(),
                    "n_air/dn",
                    "indices n_air and n_air + dn positive",
                    format!("{n_air}, {dn}")
                );
            }
            IndexField::SquareLinear { n0, k, origin } => {
                ensure_value!(positive(*n0), "n0", "a positive finite index", n0);
                ensure_value!(
                    k.iter().chain(origin).all(|v| v.is_finite()),
                    "k",
                    "a finite slope of n² and origin",
                    format!("{k:?}")
                );
            }
            IndexField::Hyperbolic { up, ground, c } => {
                ensure_value!(positive(*c), "c", "a positive constant", c);
                ensure_value!(
                    norm(*up) > 0.0 && up.iter().all(|v| v.is_finite()) && ground.is_finite(),
                    "up",
                    "a finite, non-zero up and a finite ground",
                    format!("{up:?}, {ground}")
                );
            }
            IndexField::Grid(_) => {} // checked when built
        }
        Ok(())
    }

    /// `(n(p), ∇n(p))`.
    pub fn eval(&self, p: P3) -> (f64, P3) {
        match self {
            IndexField::Constant(n) => (*n, [0.0; 3]),
            IndexField::Linear {
                n0,
                gradient,
                origin,
            } => (n0 + dot(*gradient, sub(p, *origin)), *gradient),
            IndexField::Luneburg { center, radius } => {
                let d = sub(p, *center);
                let r2 = dot(d, d) / (radius * radius);
                if r2 >= 1.0 {
                    return (1.0, [0.0; 3]);
                }
                let n = (2.0 - r2).sqrt();
                // ∇n = −(x − c) / (R² n)
                (n, scale(d, -1.0 / (radius * radius * n)))
            }
            IndexField::FishEye { center, radius, n0 } => {
                let d = sub(p, *center);
                let q = 1.0 + dot(d, d) / (radius * radius);
                let n = n0 / q;
                (n, scale(d, -2.0 * n0 / (radius * radius * q * q)))
            }
            IndexField::Erf {
                center,
                r0,
                width,
                n_in,
                n_out,
            } => {
                let d = sub(p, *center);
                let r = norm(d);
                let u = (r - r0) / width;
                let n = n_out + (n_in - n_out) * 0.5 * erfc(u);
                if r == 0.0 {
                    return (n, [0.0; 3]);
                }
                // d/dr erfc(u)/2 = −e^{−u²} / (√π w)
                let dndr = -(n_in - n_out) * (-u * u).exp() / (std::f64::consts::PI.sqrt() * width);
                (n, scale(d, dndr / r))
            }
            IndexField::Layered {
                up,
                ground,
                n_air,
                dn,
                scale: h0,
            } => {
                let u = scale(*up, 1.0 / norm(*up));
                let h = (dot(p, u) - ground).max(0.0);
                let e = dn * (-h / h0).exp();
                let slope = if dot(p, u) - ground > 0.0 {
                    -e / h0
                } else {
                    0.0
                };
                (n_air + e, scale(u, slope))
            }
            IndexField::SquareLinear { n0, k, origin } => {
                let n2 = n0 * n0 + dot(*k, sub(p, *origin));
                // (Where n² would fall below a small floor the field stops
                // changing: the medium is not defined there.)
                let n = n2.max(1e-12).sqrt();
                let g = if n2 > 1e-12 {
                    scale(*k, 0.5 / n)
                } else {
                    [0.0; 3]
                };
                (n, g)
            }
            IndexField::Hyperbolic { up, ground, c } => {
                let u = scale(*up, 1.0 / norm(*up));
                let h = (dot(p, u) - ground).max(1e-12);
                (c / h, scale(u, -c / (h * h)))
            }
            IndexField::Grid(g) => g.eval(p),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every analytic gradient against central differences of `n`.
    #[test]
    fn a_grids_value_is_its_interpolants_inside_and_beyond() {
        let values: Vec<f64> = (0..4 * 3 * 5)
            .map(|i| ((i * 37) % 11) as f64 + 0.5)
            .collect();
        for outside in [None, Some(0.25)] {
            let g = Sampled::new(
                [4, 3, 5],
                values.clone(),
                [0.1, -0.2, 0.3],
                [0.5, 0.7, 0.3],
                outside,
            )
            .unwrap();
            let mut rng = crate::rng::Stream::new(3, 3);
            for _ in 0..2000 {
                let p = [0, 1, 2].map(|_| 4.0 * rng.next_f32() as f64 - 1.5);
                assert!((g.value(p) - g.eval(p).0).abs() < 1e-12, "{p:?}");
            }
        }
    }

    #[test]
    fn gradients_are_the_derivatives_of_the_index() {
        let grid = GridIndex::new(
            [3, 4, 3],
            (0..36)
                .map(|i| 1.0 + ((i * 7) % 11) as f64 * 0.03)
                .collect(),
            [-1.0, -1.0, -1.0],
            [1.0, 0.7, 1.1],
            Some(1.0),
        )
        .unwrap();
        let fields = [
            IndexField::Linear {
                n0: 1.3,
                gradient: [0.01, -0.2, 0.05],
                origin: [0.5, 0.0, 0.0],
            },
            IndexField::Luneburg {
                center: [0.1, 0.0, 0.0],
                radius: 2.0,
            },
            IndexField::FishEye {
                center: [0.0; 3],
                radius: 1.5,
                n0: 2.0,
            },
            IndexField::Erf {
                center: [0.0; 3],
                r0: 0.8,
                width: 0.3,
                n_in: 1.5,
                n_out: 1.33,
            },
            IndexField::Layered {
                up: [0.0, 0.0, 2.0],
                ground: -1.0,
                n_air: 1.000_29,
                dn: -0.000_1,
                scale: 0.4,
            },
            IndexField::Grid(grid),
        ];
        let p = [0.31, 0.27, -0.13];
        for f in &fields {
            f.validate().unwrap();
            let (_, g) = f.eval(p);
            for a in 0..3 {
                let h = 1e-6;
                let (mut q0, mut q1) = (p, p);
                q0[a] -= h;
                q1[a] += h;
                let num = (f.eval(q1).0 - f.eval(q0).0) / (2.0 * h);
                assert!(
                    (num - g[a]).abs() < 1e-6,
                    "{f:?} axis {a}: {num} vs {}",
                    g[a]
                );
            }
        }
        // erfc against known values.
        assert!((erfc(0.5) - 0.479_500_122_186_953_5).abs() < 1e-7);
        assert!((erfc(-1.2) - 1.910_313_978_229_635).abs() < 1e-7);
    }
}
