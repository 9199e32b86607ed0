//! The signal along a ray inside one cell (thesis ch. 5.4).
//!
//! Under trilinear interpolation the scalar along a straight segment through
//! a cell is a cubic in the segment parameter `λ ∈ [0, 1]`. It is
//! reconstructed either from four equidistant samples in Newton form
//! (Eqs. 5.16–5.24: three new samples per cell, the back sample forwarded) or
//! explicitly from the cell's eight corner values and the segment's end
//! points (Marchesin and de Verdière, thesis ref. 204). Its at most two extrema in
//! `(0, 1)` split it into at most three monotonic pieces, which the renderer
//! integrates as linear sub-segments (Fig. 5.4).

/// A cubic in `λ`, in monomial form `c0 + c1 λ + c2 λ² + c3 λ³`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cubic {
    pub c: [f32; 4],
}

impl Cubic {
    /// From samples at `λ = 0, 1/3, 2/3, 1` by Newton's divided differences
    /// (Eqs. 5.21–5.24), expanded to monomial form.
    #[inline(always)]
    pub fn newton(s: [f32; 4]) -> Self {
        let d01 = 3.0 * (s[1] - s[0]);
        let d12 = 3.0 * (s[2] - s[1]);
        let d23 = 3.0 * (s[3] - s[2]);
        let d012 = 1.5 * (d12 - d01);
        let d123 = 1.5 * (d23 - d12);
        let d0123 = d123 - d012;
        // n(λ) = a0 + a1 λ + a2 λ (λ − 1/3) + a3 λ (λ − 1/3) (λ − 2/3)
        let (a0, a1, a2, a3) = (s[0], d01, d012, d0123);
        Self {
            c: [a0, a1 - a2 / 3.0 + a3 * (2.0 / 9.0), a2 - a3, a3],
        }
    }

    /// Exactly, from the eight corner values `v` of a cell (index
    /// `cx + 2 cy + 4 cz`) and a segment from local point `e` to `e + d`
    /// (both in `[0, 1]³`).
    #[inline(always)]
    pub fn explicit(v: [f32; 8], e: [f32; 3], d: [f32; 3]) -> Self {
        // Along x: four edges, each linear in λ: v0 + (v1 − v0)(ex + dx λ).
        let edge = |i: usize| {
            let (a, b) = (v[i], v[i + 1]);
            [a + (b - a) * e[0], (b - a) * d[0]]
        };
        let (e00, e10, e01, e11) = (edge(0), edge(2), edge(4), edge(6));
        // Along y: p + (q − p)(ey + dy λ), quadratic.
        let lerp_y = |p: [f32; 2], q: [f32; 2]| {
            let (w0, w1) = (e[1], d[1]);
            let r = [q[0] - p[0], q[1] - p[1]];
            [p[0] + r[0] * w0, p[1] + r[0] * w1 + r[1] * w0, r[1] * w1]
        };
        let (f0, f1) = (lerp_y(e00, e10), lerp_y(e01, e11));
        // Along z: cubic.
        let (w0, w1) = (e[2], d[2]);
        let r = [f1[0] - f0[0], f1[1] - f0[1], f1[2] - f0[2]];
        Self {
            c: [
                f0[0] + r[0] * w0,
                f0[1] + r[0] * w1 + r[1] * w0,
                f0[2] + r[1] * w1 + r[2] * w0,
                r[2] * w1,
            ],
        }
    }

    /// The value at `λ` (Horner's scheme).
    #[inline(always)]
    pub fn eval(&self, l: f32) -> f32 {
        ((self.c[3] * l + self.c[2]) * l + self.c[1]) * l + self.c[0]
    }

    /// The parameters of the local extrema in `(0, 1)`, ascending: the roots
    /// of the quadratic derivative; the count is 0, 1 or 2.
    #[inline(always)]
    pub fn extrema(&self) -> ([f32; 2], usize) {
        let (a, b, c) = (3.0 * self.c[3], 2.0 * self.c[2], self.c[1]);
        let mut out = [0.0f32; 2];
        let mut n = 0;
        let mut push = |r: f32| {
            if r > 0.0 && r < 1.0 {
                out[n] = r;
                n += 1;
            }
        };
        let scale = a.abs().max(b.abs()).max(c.abs());
        if scale == 0.0 {
            return (out, 0);
        }
        if a.abs() <= 1e-6 * scale {
            // (Nearly) quadratic signal: one extremum where b λ + c = 0.
            if b != 0.0 {
                push(-c / b);
            }
        } else {
            let disc = b * b - 4.0 * a * c;
            if disc > 0.0 {
                // The numerically stable pair of roots.
                let q = -0.5 * (b + b.signum() * disc.sqrt());
                let (r0, r1) = (q / a, if q != 0.0 { c / q } else { -b / a });
                let (r0, r1) = if r0 <= r1 { (r0, r1) } else { (r1, r0) };
                push(r0);
                if r1 != r0 {
                    push(r1);
                }
            }
        }
        (out, n)
    }

    /// The boundaries of the monotonic pieces: `[0, extrema..., 1]`, the
    /// number of pieces being `count − 1` (1 to 3).
    #[inline(always)]
    pub fn pieces(&self) -> ([f32; 4], usize) {
        let (x, n) = self.extrema();
        // (Spelled out: a copy of variable length was a call per cell.)
        let b = match n {
            0 => [0.0, 1.0, 1.0, 1.0],
            1 => [0.0, x[0], 1.0, 1.0],
            _ => [0.0, x[0], x[1], 1.0],
        };
        (b, n + 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    /// Trilinear interpolation in f64 (the reference).
    fn trilinear(v: [f32; 8], p: [f64; 3]) -> f64 {
        let mut s = 0.0;
        for (n, &vn) in v.iter().enumerate() {
            let mut w = vn as f64;
            for (a, &pa) in p.iter().enumerate() {
                w *= if (n >> a) & 1 == 1 { pa } else { 1.0 - pa };
            }
            s += w;
        }
        s
    }

    #[test]
    fn both_reconstructions_equal_the_trilinear_interpolant() {
        let mut rng = Stream::new(7, 1);
        for _ in 0..2000 {
            let v: [f32; 8] = std::array::from_fn(|_| rng.next_f32() * 2.0 - 1.0);
            let e: [f32; 3] = std::array::from_fn(|_| rng.next_f32());
            let x: [f32; 3] = std::array::from_fn(|_| rng.next_f32());
            let d = [x[0] - e[0], x[1] - e[1], x[2] - e[2]];
            let at = |l: f64| trilinear(v, [0, 1, 2].map(|a| e[a] as f64 + d[a] as f64 * l));
            let samples = [0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0].map(|l| at(l) as f32);
            let (n, x8) = (Cubic::newton(samples), Cubic::explicit(v, e, d));
            for k in 0..=10 {
                let l = k as f64 / 10.0;
                let want = at(l);
                assert!(
                    (n.eval(l as f32) as f64 - want).abs() < 2e-5,
                    "newton at {l}"
                );
                assert!(
                    (x8.eval(l as f32) as f64 - want).abs() < 2e-5,
                    "explicit at {l}"
                );
            }
        }
    }

    #[test]
    fn extrema_are_the_true_extrema() {
        let mut rng = Stream::new(11, 2);
        let mut seen = [0usize; 3];
        for k in 0..3000 {
            let mut c = Cubic {
                c: std::array::from_fn(|_| rng.next_f32() * 8.0 - 4.0),
            };
            if k % 3 == 0 {
                // Derivative 3a (λ − r1)(λ − r2) with both roots in (0, 1).
                let (r1, r2, a) = (rng.next_f32(), rng.next_f32(), rng.next_f32() * 4.0 - 2.0);
                c.c = [c.c[0], 3.0 * a * r1 * r2, -1.5 * a * (r1 + r2), a];
                let clear = (r1 - r2).abs() > 1e-2 && a.abs() > 0.1 && r1.min(r2) > 1e-3;
                if clear && r1.max(r2) < 1.0 - 1e-3 {
                    let (x, n) = c.extrema();
                    assert_eq!(n, 2, "{c:?}");
                    assert!((x[0] - r1.min(r2)).abs() < 1e-3 && (x[1] - r1.max(r2)).abs() < 1e-3);
                }
            }
            let (b, count) = c.pieces();
            seen[count - 2] += 1;
            // Each piece is monotonic, and dense sampling finds no value
            // beyond the range of the piece's end values.
            for p in 0..count - 1 {
                let (l0, l1) = (b[p], b[p + 1]);
                let (f0, f1) = (c.eval(l0), c.eval(l1));
                let (lo, hi) = (f0.min(f1), f0.max(f1));
                for k in 0..=200 {
                    let f = c.eval(l0 + (l1 - l0) * k as f32 / 200.0);
                    assert!(f >= lo - 1e-4 && f <= hi + 1e-4, "piece {p} of {c:?}");
                }
            }
        }
        assert!(
            seen.iter().all(|&n| n > 500),
            "all piece counts occur: {seen:?}"
        );
    }
}
