//! Interval pre-integration (thesis ch. 5.5.3): the DVR part of a linear
//! data segment `s_f → s_b` of physical length `d` — the ordinary transfer
//! function integrated in physical space, switched off inside the interval
//! volumes (Fig. 5.3) — as a 3D table over `(s_f, s_b, d)` with a
//! logarithmic length axis (256 × 256 × 32 in the thesis).
//!
//! The interval and isosurface parts are not tabulated: the renderer cuts
//! every piece at interval boundaries and isosurfaces and composites those
//! parts in closed form (Eqs. 5.10, 5.14, with the compensation of Eq. 5.28),
//! which is exact, where a table interpolated across an interval boundary
//! smears the interval's opacity over its neighbouring entries (measured:
//! 1 % too opaque at 128², for a full traversal). What remains in the table
//! is continuous in `s_f` and `s_b`, so interpolating it is accurate.

use super::Intervals;
use crate::transfer::TransferFunction;
use crate::{ensure_value, Result};
use rayon::prelude::*;

/// Data sub-steps per table entry for the DVR parts.
const SUBSTEPS: usize = 48;

/// The 3D pre-integration table: premultiplied RGBA per `(s_f, s_b, d)`.
#[derive(Debug, Clone)]
pub struct IntervalTable {
    n: usize,
    n_d: usize,
    lo: f32,
    /// Lengths from `d_min` to `d_max`, logarithmically.
    d_min: f32,
    log_ratio: f32,
    /// Entries per scalar unit along `s_f` and `s_b`.
    scale: f32,
    entries: Vec<[f32; 4]>,
}

impl IntervalTable {
    /// `n × n × n_d` entries over the scalar range `domain` (the data's,
    /// with the transfer function's and the intervals') and lengths up to
    /// `d_max` (world units; the longest piece of a cell).
    pub fn new(
        tf: &TransferFunction,
        ivs: &Intervals,
        domain: (f32, f32),
        d_max: f32,
        n: usize,
        n_d: usize,
    ) -> Result<Self> {
        ensure_value!(
            n >= 2 && n_d >= 2 && d_max.is_finite() && d_max > 0.0,
            "table",
            "at least 2 x 2 x 2 entries and a positive length",
            format!("{n} x {n} x {n_d}, d_max {d_max}")
        );
        ensure_value!(
            domain.0.is_finite() && domain.1.is_finite() && domain.0 < domain.1,
            "domain",
            "a finite scalar range lo < hi",
            format!("{domain:?}")
        );
        let (lo, hi) = domain;
        let d_min = d_max * 1e-3;
        let log_ratio = (d_max / d_min).ln();
        let mut entries = vec![[0.0f32; 4]; n * n * n_d];
        entries
            .par_chunks_mut(n * n_d)
            .enumerate()
            .for_each(|(f, row)| {
                let sf = lo + (hi - lo) * f as f32 / (n - 1) as f32;
                for (k, e) in row.iter_mut().enumerate() {
                    let (b, di) = (k / n_d, k % n_d);
                    let sb = lo + (hi - lo) * b as f32 / (n - 1) as f32;
                    let d = d_min * (log_ratio * di as f32 / (n_d - 1) as f32).exp();
                    *e = integrate(tf, ivs, sf, sb, d);
                }
            });
        Ok(Self {
            n,
            n_d,
            lo,
            d_min,
            log_ratio,
            scale: (n - 1) as f32 / (hi - lo),
            entries,
        })
    }

    /// `(n, n_d, lo, entries per unit, d_min, ln(d_max / d_min), entries
    /// [s_f][s_b][d])`, for the GPU.
    pub fn raw(&self) -> (usize, usize, f32, f32, f32, f32, &[[f32; 4]]) {
        (
            self.n,
            self.n_d,
            self.lo,
            self.scale,
            self.d_min,
            self.log_ratio,
            &self.entries,
        )
    }

    /// Trilinear look-up (lengths below the axis clamp to its first entry).
    #[inline(always)]
    pub fn lookup(&self, sf: f32, sb: f32, d: f32) -> [f32; 4] {
        let scale = self.scale;
        let pos = |s: f32, n: usize| {
            let x = ((s - self.lo) * scale).clamp(0.0, (n - 1) as f32);
            let i = (x as usize).min(n - 2);
            (i, x - i as f32)
        };
        let (fi, fw) = pos(sf, self.n);
        let (bi, bw) = pos(sb, self.n);
        let x = ((d.max(self.d_min) / self.d_min).ln() / self.log_ratio * (self.n_d - 1) as f32)
            .clamp(0.0, (self.n_d - 1) as f32);
        let di = (x as usize).min(self.n_d - 2);
        let dw = x - di as f32;
        // The two lengths of one (s_f, s_b) pair are adjacent: four pairs,
        // added in the order f, b, d (the weights `wf · wb · wk` as ever).
        let base = (fi * self.n + bi) * self.n_d + di;
        let mut out = [0.0f32; 4];
        for (o, wf, wb) in [
            (0, 1.0 - fw, 1.0 - bw),
            (self.n_d, 1.0 - fw, bw),
            (self.n * self.n_d, fw, 1.0 - bw),
            ((self.n + 1) * self.n_d, fw, bw),
        ] {
            let pair = &self.entries[base + o..base + o + 2];
            for (e, wk) in pair.iter().zip([1.0 - dw, dw]) {
                let w = wf * wb * wk;
                for c in 0..4 {
                    out[c] += w * e[c];
                }
            }
        }
        out
    }
}

/// The premultiplied RGBA of the DVR part of the linear segment
/// `s_f → s_b` of length `d`, front to back (zero inside intervals).
pub fn integrate(tf: &TransferFunction, ivs: &Intervals, sf: f32, sb: f32, d: f32) -> [f32; 4] {
    let mut rgb = [0.0f32; 3];
    let mut trans = 1.0f32;
    let mut add = |c: [f32; 3], sigma: f32, length: f32| {
        let a = 1.0 - (-sigma * length).exp();
        for ch in 0..3 {
            rgb[ch] += trans * a * c[ch];
        }
        trans *= 1.0 - a;
    };
    if sf == sb {
        if ivs.containing(sf).is_none() {
            let (c, sigma) = tf.eval(sf);
            add(c, sigma, d);
        }
        return [rgb[0], rgb[1], rgb[2], 1.0 - trans];
    }
    let ds = (sb - sf) / SUBSTEPS as f32;
    let per_s = d / (sb - sf).abs(); // physical length per unit of data
    for k in 0..SUBSTEPS {
        let (a, b) = (sf + ds * k as f32, sf + ds * (k + 1) as f32);
        let (s_lo, s_hi) = (a.min(b), a.max(b));
        let inside: f32 = ivs
            .list()
            .iter()
            .filter(|iv| iv.lo < iv.hi && iv.hi > s_lo && iv.lo < s_hi)
            .map(|iv| iv.hi.min(s_hi) - iv.lo.max(s_lo))
            .sum();
        let free = ((s_hi - s_lo) - inside).max(0.0);
        if free > 0.0 {
            let (c, sigma) = tf.eval(0.5 * (a + b));
            add(c, sigma, free * per_s);
        }
    }
    [rgb[0], rgb[1], rgb[2], 1.0 - trans]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interval::Interval;
    use crate::transfer::ControlPoint;

    fn tf() -> TransferFunction {
        let p = |s: f32, sigma_t: f32| ControlPoint {
            s,
            rgb: [0.2, 0.4, 0.9],
            sigma_t,
        };
        TransferFunction::new(vec![p(0.0, 0.5), p(1.0, 0.5)]).unwrap()
    }

    fn one(alpha: f32) -> Intervals {
        // (The interval's opacity plays no part in the DVR table.)
        let iv = Interval {
            lo: 0.4,
            hi: 0.6,
            color: [1.0, 0.5, 0.0],
            alpha,
        };
        Intervals::new(vec![iv], (0.0, 1.0), 64).unwrap()
    }

    #[test]
    fn dvr_parts_follow_beer_lambert_and_skip_the_intervals() {
        let ivs = one(0.0);
        // σ = 0.5 over the free data range [0, 0.4] ∪ [0.6, 1] of a segment
        // 0 → 1 of length 2: optical depth 0.5 · 2 · 0.8.
        let e = integrate(&tf(), &ivs, 0.0, 1.0, 2.0);
        assert!((e[3] - (1.0 - (-0.8f32).exp())).abs() < 1e-4, "{}", e[3]);
        let table = IntervalTable::new(&tf(), &ivs, (0.0, 1.0), 2.0, 64, 16).unwrap();
        let t = table.lookup(0.0, 1.0, 2.0);
        assert!((t[3] - e[3]).abs() < 1e-3, "{} vs {}", t[3], e[3]);
    }
}
