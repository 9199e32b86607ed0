//! Interval pre-integration (thesis ch. 5.5.3): the colour and opacity of a
//! linear data segment `s_f → s_b` of physical length `d`, split into its
//! DVR parts (the ordinary transfer function, integrated in physical space,
//! zero inside intervals: Fig. 5.3) and its interval parts (opacity in
//! normalized interval space, independent of `d`: Eqs. 5.10 and 5.14), as a
//! 3D table over `(s_f, s_b, d)` with a logarithmic length axis.
//!
//! Interval opacity follows the thesis's linear model: an interval of
//! opacity `α` traversed over the fraction `d_n` of its range contributes
//! `α d_n`. A segment that starts inside an interval continues a traversal
//! the renderer began in an earlier segment (monotonically, from the
//! interval's boundary); its interval part is divided by `1 − α'` (Eq. 5.28),
//! `α'` being what the traversal so far contributed, so that compositing the
//! pieces gives the single-segment opacity (Eq. 5.29). Isosurfaces are not
//! in the table: the renderer composites them where the signal crosses them,
//! with their gradient.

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
    hi: f32,
    /// Lengths from `d_min` to `d_max`, logarithmically.
    d_min: f32,
    log_ratio: f32,
    entries: Vec<[f32; 4]>,
}

impl IntervalTable {
    /// `n × n × n_d` entries over the transfer function's domain and lengths
    /// up to `d_max` (world units; the longest piece of a cell).
    pub fn new(
        tf: &TransferFunction,
        ivs: &Intervals,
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
        let (lo, hi) = tf.domain();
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
            hi,
            d_min,
            log_ratio,
            entries,
        })
    }

    /// Trilinear look-up (lengths below the axis clamp to its first entry).
    #[inline]
    pub fn lookup(&self, sf: f32, sb: f32, d: f32) -> [f32; 4] {
        let scale = (self.n - 1) as f32 / (self.hi - self.lo);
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
        let at = |f: usize, b: usize, k: usize| &self.entries[(f * self.n + b) * self.n_d + k];
        let mut out = [0.0f32; 4];
        for (f, wf) in [(fi, 1.0 - fw), (fi + 1, fw)] {
            for (b, wb) in [(bi, 1.0 - bw), (bi + 1, bw)] {
                for (k, wk) in [(di, 1.0 - dw), (di + 1, dw)] {
                    let w = wf * wb * wk;
                    let e = at(f, b, k);
                    for c in 0..4 {
                        out[c] += w * e[c];
                    }
                }
            }
        }
        out
    }
}

/// The premultiplied RGBA of the linear segment `s_f → s_b` of length `d`,
/// front to back (see the module notes).
pub fn integrate(tf: &TransferFunction, ivs: &Intervals, sf: f32, sb: f32, d: f32) -> [f32; 4] {
    let mut rgb = [0.0f32; 3];
    let mut trans = 1.0f32;
    let mut add = |c: [f32; 3], a: f32, trans: &mut f32| {
        let a = a.clamp(0.0, 1.0);
        for ch in 0..3 {
            rgb[ch] += *trans * a * c[ch];
        }
        *trans *= 1.0 - a;
    };
    if sf == sb {
        if ivs.containing(sf).is_none() {
            let (c, sigma) = tf.eval(sf);
            add(c, 1.0 - (-sigma * d).exp(), &mut trans);
        }
        return [rgb[0], rgb[1], rgb[2], 1.0 - trans];
    }
    let ds = (sb - sf) / SUBSTEPS as f32;
    let per_s = d / (sb - sf).abs(); // physical length per unit of data
                                     // The interval the segment starts inside, with what its traversal so
                                     // far contributed (from the boundary behind s_f).
    let mut open: Option<(usize, f32)> = ivs.containing(sf).map(|i| {
        let iv = &ivs.list()[i];
        let covered = if sb > sf { sf - iv.lo } else { iv.hi - sf };
        (i, iv.alpha * covered / (iv.hi - iv.lo))
    });
    for k in 0..SUBSTEPS {
        let (a, b) = (sf + ds * k as f32, sf + ds * (k + 1) as f32);
        let (s_lo, s_hi) = (a.min(b), a.max(b));
        // The finite intervals overlapping this sub-step, in traversal order.
        let mut inside = 0.0f32; // data length of the sub-step inside intervals
        let mut parts: [(usize, f32); 4] = [(0, 0.0); 4];
        let mut np = 0;
        for (i, iv) in ivs.list().iter().enumerate() {
            if iv.lo < iv.hi && iv.hi > s_lo && iv.lo < s_hi {
                let overlap = iv.hi.min(s_hi) - iv.lo.max(s_lo);
                inside += overlap;
                if np < parts.len() {
                    parts[np] = (i, overlap / (iv.hi - iv.lo));
                    np += 1;
                }
            }
        }
        if sb < sf {
            parts[..np].reverse();
        }
        // DVR on the rest of the sub-step (at its midpoint's optics).
        let free = ((s_hi - s_lo) - inside).max(0.0);
        if free > 0.0 && np == 0 {
            let (c, sigma) = tf.eval(0.5 * (a + b));
            add(c, 1.0 - (-sigma * free * per_s).exp(), &mut trans);
        }
        for &(i, frac) in &parts[..np] {
            let iv = &ivs.list()[i];
            let done = match open {
                Some((j, done)) if j == i => done,
                _ => 0.0,
            };
            let a_part = iv.alpha * frac;
            // Eq. 5.28: compensate the compositing with what came before.
            let a_hat = if done < 1.0 {
                a_part / (1.0 - done)
            } else {
                0.0
            };
            add(iv.color, a_hat, &mut trans);
            open = Some((i, done + a_part));
        }
        if free > 0.0 && np > 0 {
            // A sub-step that straddles a boundary: its DVR share after.
            let mid = if sb > sf {
                s_hi - 0.5 * free
            } else {
                s_lo + 0.5 * free
            };
            let (c, sigma) = tf.eval(mid);
            add(c, 1.0 - (-sigma * free * per_s).exp(), &mut trans);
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
        let iv = Interval {
            lo: 0.4,
            hi: 0.6,
            color: [1.0, 0.5, 0.0],
            alpha,
        };
        Intervals::new(vec![iv], (0.0, 1.0), 64).unwrap()
    }

    #[test]
    fn a_full_traversal_has_the_interval_opacity_whatever_its_length() {
        let (tf0, ivs) = (
            TransferFunction::new(vec![
                ControlPoint {
                    s: 0.0,
                    rgb: [0.0; 3],
                    sigma_t: 0.0,
                },
                ControlPoint {
                    s: 1.0,
                    rgb: [0.0; 3],
                    sigma_t: 0.0,
                },
            ])
            .unwrap(),
            one(0.7),
        );
        for d in [0.01f32, 0.5, 3.0] {
            for (sf, sb) in [(0.1f32, 0.9f32), (0.95, 0.2), (0.39, 0.61)] {
                let e = integrate(&tf0, &ivs, sf, sb, d);
                assert!((e[3] - 0.7).abs() < 1e-5, "{sf}->{sb}, d {d}: {}", e[3]);
                assert!((e[0] - 0.7).abs() < 1e-5 && (e[1] - 0.35).abs() < 1e-5);
            }
        }
        // Partial traversal (Eq. 5.14): a quarter of the interval.
        let e = integrate(&tf0, &ivs, 0.2, 0.45, 1.0);
        assert!((e[3] - 0.7 * 0.25).abs() < 1e-5, "{}", e[3]);
    }

    #[test]
    fn split_traversals_compose_to_the_single_segment_opacity() {
        let tf0 = TransferFunction::new(vec![
            ControlPoint {
                s: 0.0,
                rgb: [0.0; 3],
                sigma_t: 0.0,
            },
            ControlPoint {
                s: 1.0,
                rgb: [0.0; 3],
                sigma_t: 0.0,
            },
        ])
        .unwrap();
        let ivs = one(0.8);
        // 0.3 → 0.55 → 0.7: the interval [0.4, 0.6] in two pieces (3/4, 1/4).
        let a = integrate(&tf0, &ivs, 0.3, 0.55, 1.0);
        let b = integrate(&tf0, &ivs, 0.55, 0.7, 1.0);
        let composed = a[3] + (1.0 - a[3]) * b[3];
        assert!((a[3] - 0.8 * 0.75).abs() < 1e-5);
        assert!((composed - 0.8).abs() < 1e-5, "{composed}");
        // Downwards, too.
        let a = integrate(&tf0, &ivs, 0.7, 0.45, 1.0);
        let b = integrate(&tf0, &ivs, 0.45, 0.1, 1.0);
        assert!((a[3] + (1.0 - a[3]) * b[3] - 0.8).abs() < 1e-5);
    }

    #[test]
    fn dvr_parts_follow_beer_lambert_and_skip_the_intervals() {
        let ivs = one(0.0);
        // σ = 0.5 over the free data range [0, 0.4] ∪ [0.6, 1] of a segment
        // 0 → 1 of length 2: optical depth 0.5 · 2 · 0.8.
        let e = integrate(&tf(), &ivs, 0.0, 1.0, 2.0);
        assert!((e[3] - (1.0 - (-0.8f32).exp())).abs() < 1e-4, "{}", e[3]);
        let table = IntervalTable::new(&tf(), &ivs, 2.0, 64, 16).unwrap();
        let t = table.lookup(0.0, 1.0, 2.0);
        assert!((t[3] - e[3]).abs() < 1e-3, "{} vs {}", t[3], e[3]);
    }
}
