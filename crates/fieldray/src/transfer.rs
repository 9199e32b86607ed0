//! Transfer functions (scalar → colour and extinction σ_t per world unit),
//! their look-up table, and pre-integrated classification (thesis ch. 2.3.2,
//! Engel et al. [79]; Röttger et al. [275]).
//!
//! Opacity is never stored: a sample over a segment of length `L` gets
//! `α = 1 − exp(−σ_t L)` (Eq. 2.41), so images do not depend on the step.

use crate::{ensure_shape, ensure_value, Result};
use rayon::prelude::*;

/// One control point: scalar value, linear RGB colour, extinction σ_t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlPoint {
    pub s: f32,
    pub rgb: [f32; 3],
    pub sigma_t: f32,
}

/// Piecewise-linear colour and extinction over the scalar axis, constant
/// beyond the first and last control points.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    points: Vec<ControlPoint>,
}

impl TransferFunction {
    /// Points must be finite, sorted by `s` (equal values make a step), with
    /// `σ_t ≥ 0` and colours in `[0, ∞)`.
    pub fn new(points: Vec<ControlPoint>) -> Result<Self> {
        ensure_shape!(
            !points.is_empty(),
            "points",
            "at least one control point",
            "none"
        );
        for (n, p) in points.iter().enumerate() {
            ensure_value!(
                p.s.is_finite() && p.sigma_t.is_finite() && p.rgb.iter().all(|c| c.is_finite()),
                "points",
                "finite numbers",
                format!("point {n}: {p:?}")
            );
            ensure_value!(
                p.sigma_t >= 0.0,
                "points",
                "sigma_t >= 0",
                format!("point {n}: {}", p.sigma_t)
            );
            ensure_value!(
                p.rgb.iter().all(|&c| c >= 0.0),
                "points",
                "colours >= 0",
                format!("point {n}: {:?}", p.rgb)
            );
        }
        for (n, w) in points.windows(2).enumerate() {
            ensure_value!(
                w[1].s >= w[0].s,
                "points",
                "scalar values in non-decreasing order",
                format!("{} after {} at point {}", w[1].s, w[0].s, n + 1)
            );
        }
        Ok(Self { points })
    }

    pub fn points(&self) -> &[ControlPoint] {
        &self.points
    }

    /// Scalar range covered by the control points.
    pub fn domain(&self) -> (f32, f32) {
        (self.points[0].s, self.points[self.points.len() - 1].s)
    }

    /// Exact evaluation: `([r, g, b], σ_t)` at `s`.
    pub fn eval(&self, s: f32) -> ([f32; 3], f32) {
        let p = &self.points;
        if s <= p[0].s {
            return (p[0].rgb, p[0].sigma_t);
        }
        let last = p[p.len() - 1];
        if s >= last.s {
            return (last.rgb, last.sigma_t);
        }
        // First point with s_i > s; the segment is [i-1, i].
        let i = p.partition_point(|q| q.s <= s);
        let (a, b) = (p[i - 1], p[i]);
        let w = (s - a.s) / (b.s - a.s);
        let lerp = |x: f32, y: f32| x + w * (y - x);
        (
            [
                lerp(a.rgb[0], b.rgb[0]),
                lerp(a.rgb[1], b.rgb[1]),
                lerp(a.rgb[2], b.rgb[2]),
            ],
            lerp(a.sigma_t, b.sigma_t),
        )
    }
}

/// The transfer function sampled into a dense table for ray casting, with a
/// prefix count of non-zero extinction for empty-space classification.
#[derive(Debug, Clone)]
pub struct Lut {
    lo: f32,
    /// Table entries per scalar unit.
    scale: f32,
    entries: Vec<[f32; 4]>,
    /// `visible[i]` = number of entries `< i` with σ_t > 0.
    visible: Vec<u32>,
}

impl Lut {
    pub const DEFAULT_SIZE: usize = 4096;

    pub fn new(tf: &TransferFunction, size: usize) -> Self {
        let (lo, hi) = tf.domain();
        let width = (hi - lo).max(1e-6 * lo.abs().max(1.0));
        let entries: Vec<[f32; 4]> = (0..size)
            .map(|i| {
                let s = lo + width * i as f32 / (size - 1) as f32;
                let (c, sigma) = tf.eval(s);
                [c[0], c[1], c[2], sigma]
            })
            .collect();
        let mut visible = Vec::with_capacity(size + 1);
        let mut count = 0u32;
        visible.push(0);
        for e in &entries {
            count += (e[3] > 0.0) as u32;
            visible.push(count);
        }
        Self {
            lo,
            scale: (size - 1) as f32 / width,
            entries,
            visible,
        }
    }

    /// `(lo, entries per unit scalar, entries)`, for the GPU.
    pub fn raw(&self) -> (f32, f32, &[[f32; 4]]) {
        (self.lo, self.scale, &self.entries)
    }

    /// `visible[i]`: the entries `< i` with σ_t > 0 (see [`Self::any_visible`]).
    pub fn visible_counts(&self) -> &[u32] {
        &self.visible
    }

    /// `[r, g, b, σ_t]` at `s`, linear between table entries.
    #[inline(always)]
    pub fn lookup(&self, s: f32) -> [f32; 4] {
        table_lerp(&self.entries, self.lo, self.scale, s)
    }

    /// Whether any scalar in `[s_lo, s_hi]` has σ_t > 0 (conservative at the
    /// resolution of the table, exact for the interpolated table itself).
    #[inline]
    pub fn any_visible(&self, s_lo: f32, s_hi: f32) -> bool {
        let n = self.entries.len();
        let idx = |s: f32| ((s - self.lo) * self.scale).clamp(0.0, (n - 1) as f32);
        let i0 = idx(s_lo).floor() as usize;
        let i1 = (idx(s_hi).ceil() as usize).min(n - 1);
        self.visible[i1 + 1] > self.visible[i0]
    }
}

/// The look-up table turned into premultiplied colour and opacity of one
/// step of length `d`: `[r·α, g·α, b·α, α]` with `α = 1 − exp(−σ_t d)`, so
/// the ray caster needs no `exp` per sample.
#[derive(Debug, Clone)]
pub struct StepLut {
    lo: f32,
    scale: f32,
    length: f32,
    entries: Vec<[f32; 4]>,
}

impl StepLut {
    pub fn new(lut: &Lut, length: f32) -> Self {
        let entries = lut
            .entries
            .iter()
            .map(|e| {
                let a = 1.0 - (-e[3] * length).exp();
                [e[0] * a, e[1] * a, e[2] * a, a]
            })
            .collect();
        Self {
            lo: lut.lo,
            scale: lut.scale,
            length,
            entries,
        }
    }

    pub fn length(&self) -> f32 {
        self.length
    }

    /// `(lo, scale, entries)`: entry `i` holds scalar `lo + i / scale`.
    pub fn raw(&self) -> (f32, f32, &[[f32; 4]]) {
        (self.lo, self.scale, &self.entries)
    }

    /// Four look-ups at once (lanes = samples).
    #[inline(always)]
    pub fn lookup4(&self, s: [f32; 4]) -> [[f32; 4]; 4] {
        // A plain loop: `array::map` is not reliably inlined into the hot path.
        let mut out = [[0.0f32; 4]; 4];
        for l in 0..4 {
            out[l] = table_lerp(&self.entries, self.lo, self.scale, s[l]);
        }
        out
    }

    /// Premultiplied `[r, g, b, α]` of one step at scalar `s`.
    #[inline(always)]
    pub fn lookup(&self, s: f32) -> [f32; 4] {
        table_lerp(&self.entries, self.lo, self.scale, s)
    }
}

/// How an emission–absorption ray segment is classified (on the CPU and
/// the GPU alike).
#[derive(Clone, Copy, Debug)]
pub enum Classify<'a> {
    /// By its front sample through the per-step table.
    Steps(&'a StepLut),
    /// By its front and back samples through the pre-integration table.
    Preintegrated(&'a PreintTable),
}

/// Linear interpolation in a table of `[f32; 4]` whose entry `i` holds
/// scalar `lo + i / scale`, clamped at both ends.
#[inline(always)]
#[allow(clippy::manual_clamp)] // NaN-safe on purpose: max/min return the number
fn table_lerp(entries: &[[f32; 4]], lo: f32, scale: f32, s: f32) -> [f32; 4] {
    let n = entries.len();
    let f = ((s - lo) * scale).max(0.0).min((n - 1) as f32);
    // SAFETY: f is finite (NaN-safe clamp above) and in [0, n - 1].
    let i = unsafe { f.to_int_unchecked::<i32>() }.min(n as i32 - 2) as usize;
    let w = f - i as f32;
    let (a, b) = (entries[i], entries[i + 1]);
    [
        a[0] + w * (b[0] - a[0]),
        a[1] + w * (b[1] - a[1]),
        a[2] + w * (b[2] - a[2]),
        a[3] + w * (b[3] - a[3]),
    ]
}

/// Segments at least this fraction of a full step count as full (rounding
/// of the clipped ends leaves them as they are).
pub const FULL_STEP: f32 = 0.9999;

/// Premultiplied colour and opacity `e` of a segment of length `full`,
/// rescaled to a segment of length `len`: `α' = 1 − (1 − α)^(len/full)`.
#[inline(always)]
pub fn rescale_segment(e: [f32; 4], len: f32, full: f32) -> [f32; 4] {
    if len >= full * FULL_STEP || e[3] <= 0.0 {
        return e;
    }
    let a2 = 1.0 - (1.0 - e[3].min(0.999_999)).powf(len / full);
    let f = a2 / e[3];
    [e[0] * f, e[1] * f, e[2] * f, a2]
}

/// Pre-integrated colour and opacity of linear segments of length `d` for
/// every pair of front and back scalar values (an `n × n` table).
#[derive(Debug, Clone)]
pub struct PreintTable {
    n: usize,
    lo: f32,
    scale: f32,
    length: f32,
    /// Row = front value, column = back value; premultiplied `[r, g, b, α]`.
    data: Vec<[f32; 4]>,
}

impl PreintTable {
    pub const DEFAULT_SIZE: usize = 256;

    /// Integrates the exact piecewise-linear transfer function along each
    /// segment, split at the control points, front to back.
    pub fn new(tf: &TransferFunction, length: f32, n: usize) -> Result<Self> {
        ensure_value!(
            length.is_finite() && length > 0.0,
            "step",
            "a positive length",
            length
        );
        ensure_value!(n >= 2, "table size", ">= 2", n);
        let (lo, hi) = tf.domain();
        let width = (hi - lo).max(1e-6 * lo.abs().max(1.0));
        let value = |i: usize| lo + width * i as f32 / (n - 1) as f32;
        let breaks: Vec<f32> = tf.points().iter().map(|p| p.s).collect();
        let mut data = vec![[0.0f32; 4]; n * n];
        data.par_chunks_mut(n).enumerate().for_each(|(f, row)| {
            for (b, out) in row.iter_mut().enumerate() {
                *out = integrate_segment(tf, &breaks, value(f), value(b), length);
            }
        });
        Ok(Self {
            n,
            lo,
            scale: (n - 1) as f32 / width,
            length,
            data,
        })
    }

    pub fn length(&self) -> f32 {
        self.length
    }

    /// `(lo, scale, n, data)`: row `f` (front value `lo + f / scale`),
    /// column `b` (back value) at `data[f * n + b]`.
    pub fn raw(&self) -> (f32, f32, usize, &[[f32; 4]]) {
        (self.lo, self.scale, self.n, &self.data)
    }

    /// Table entry for front index `f` and back index `b`.
    pub fn entry(&self, f: usize, b: usize) -> [f32; 4] {
        self.data[f * self.n + b]
    }

    /// Bilinear look-up of `[r, g, b, α]` (premultiplied) for a segment of the
    /// table's length from scalar `sf` to `sb`.
    #[inline(always)]
    pub fn lookup(&self, sf: f32, sb: f32) -> [f32; 4] {
        let n = self.n;
        let fx = ((sf - self.lo) * self.scale).clamp(0.0, (n - 1) as f32);
        let fy = ((sb - self.lo) * self.scale).clamp(0.0, (n - 1) as f32);
        let i = (fx as usize).min(n - 2);
        let j = (fy as usize).min(n - 2);
        let (wx, wy) = (fx - i as f32, fy - j as f32);
        let d = &self.data;
        let (a, b, c, e) = (
            d[i * n + j],
            d[i * n + j + 1],
            d[(i + 1) * n + j],
            d[(i + 1) * n + j + 1],
        );
        let mut out = [0.0; 4];
        for k in 0..4 {
            let top = a[k] + wy * (b[k] - a[k]);
            let bot = c[k] + wy * (e[k] - c[k]);
            out[k] = top + wx * (bot - top);
        }
        out
    }
}

/// Colour and opacity of a segment of length `d` along which the scalar goes
/// linearly from `sf` to `sb` (midpoint rule on sub-pieces between control
/// points, enough sub-steps to resolve the attenuation within each piece).
pub fn integrate_segment(
    tf: &TransferFunction,
    breaks: &[f32],
    sf: f32,
    sb: f32,
    d: f32,
) -> [f32; 4] {
    // Ray parameters u in [0, 1] where the scalar crosses a control point.
    let mut cuts = vec![0.0f32, 1.0];
    if sf != sb {
        for &s in breaks {
            let u = (s - sf) / (sb - sf);
            if u > 0.0 && u < 1.0 {
                cuts.push(u);
            }
        }
    }
    cuts.sort_by(|a, b| a.total_cmp(b));
    let mut rgb = [0.0f32; 3];
    let mut trans = 1.0f32;
    for w in cuts.windows(2) {
        let (u0, u1) = (w[0], w[1]);
        if u1 <= u0 {
            continue;
        }
        let s_at = |u: f32| sf + u * (sb - sf);
        let sig_max = tf.eval(s_at(u0)).1.max(tf.eval(s_at(u1)).1);
        let tau = sig_max * d * (u1 - u0);
        let k = (8.0 + tau * 16.0).ceil().min(512.0) as usize;
        let du = (u1 - u0) / k as f32;
        for m in 0..k {
            let (c, sigma) = tf.eval(s_at(u0 + (m as f32 + 0.5) * du));
            let a = 1.0 - (-sigma * d * du).exp();
            for ch in 0..3 {
                rgb[ch] += trans * a * c[ch];
            }
            trans *= 1.0 - a;
        }
    }
    [rgb[0], rgb[1], rgb[2], 1.0 - trans]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cp(s: f32, r: f32, g: f32, b: f32, sigma: f32) -> ControlPoint {
        ControlPoint {
            s,
            rgb: [r, g, b],
            sigma_t: sigma,
        }
    }

    fn ramp() -> TransferFunction {
        TransferFunction::new(vec![
            cp(0.0, 0.0, 0.0, 1.0, 0.0),
            cp(0.5, 1.0, 0.0, 0.0, 2.0),
            cp(0.5, 1.0, 1.0, 0.0, 4.0),
            cp(1.0, 1.0, 1.0, 1.0, 0.0),
        ])
        .unwrap()
    }

    #[test]
    fn eval_interpolates_and_clamps() {
        let tf = ramp();
        let (c, s) = tf.eval(0.25);
        assert_eq!(c, [0.5, 0.0, 0.5]);
        assert_eq!(s, 1.0);
        assert_eq!(tf.eval(-3.0).1, 0.0);
        assert_eq!(tf.eval(7.0).0, [1.0, 1.0, 1.0]);
        assert_eq!(tf.eval(0.75).1, 2.0);
        // At the step, the later point wins.
        assert_eq!(tf.eval(0.5).1, 4.0);
    }

    #[test]
    fn lut_agrees_with_eval_away_from_steps() {
        let tf = ramp();
        let lut = Lut::new(&tf, Lut::DEFAULT_SIZE);
        for n in 0..1000 {
            let s = n as f32 / 999.0;
            if (s - 0.5).abs() < 1e-3 {
                continue;
            }
            let e = tf.eval(s);
            let l = lut.lookup(s);
            assert!((e.1 - l[3]).abs() < 1e-3, "{s}: {e:?} vs {l:?}");
            assert!((e.0[0] - l[0]).abs() < 1e-3);
        }
    }

    #[test]
    fn any_visible_is_exact_for_empty_ranges() {
        let tf = TransferFunction::new(vec![
            cp(0.0, 1.0, 1.0, 1.0, 0.0),
            cp(0.4, 1.0, 1.0, 1.0, 0.0),
            cp(0.6, 1.0, 1.0, 1.0, 1.0),
        ])
        .unwrap();
        let lut = Lut::new(&tf, 1024);
        assert!(!lut.any_visible(0.0, 0.39));
        assert!(lut.any_visible(0.3, 0.45));
        assert!(lut.any_visible(0.59, 0.6));
        assert!(lut.any_visible(2.0, 3.0));
        assert!(!lut.any_visible(-5.0, -1.0));
    }

    #[test]
    fn preintegration_of_constant_segment_is_closed_form() {
        let tf = TransferFunction::new(vec![
            cp(0.0, 0.2, 0.4, 0.8, 3.0),
            cp(1.0, 0.2, 0.4, 0.8, 3.0),
        ])
        .unwrap();
        let t = PreintTable::new(&tf, 0.5, 64).unwrap();
        let v = t.lookup(0.3, 0.7);
        let a = 1.0 - (-1.5f32).exp();
        assert!((v[3] - a).abs() < 1e-5);
        assert!((v[2] - 0.8 * a).abs() < 1e-5);
    }

    #[test]
    fn preintegration_matches_fine_riemann_sum() {
        let tf = ramp();
        let (sf, sb, d) = (0.1f32, 0.9f32, 0.7f32);
        let v = integrate_segment(&tf, &[0.0, 0.5, 0.5, 1.0], sf, sb, d);
        let m = 200_000;
        let (mut rgb, mut tr) = ([0.0f64; 3], 1.0f64);
        for i in 0..m {
            let u = (i as f64 + 0.5) / m as f64;
            let (c, s) = tf.eval(sf + (sb - sf) * u as f32);
            let a = 1.0 - (-(s as f64) * d as f64 / m as f64).exp();
            for k in 0..3 {
                rgb[k] += tr * a * c[k] as f64;
            }
            tr *= 1.0 - a;
        }
        assert!(
            (v[3] as f64 - (1.0 - tr)).abs() < 2e-4,
            "{} vs {}",
            v[3],
            1.0 - tr
        );
        for k in 0..3 {
            assert!(
                (v[k] as f64 - rgb[k]).abs() < 2e-4,
                "{k}: {} vs {}",
                v[k],
                rgb[k]
            );
        }
    }

    #[test]
    fn bad_points_are_errors() {
        // Every case names `points`; the message tells which check refused it.
        let refused = |points: Vec<ControlPoint>, expected: &str| {
            let e = TransferFunction::new(points).unwrap_err();
            assert_eq!(e.arg(), Some("points"));
            assert!(e.to_string().contains(expected), "{e}");
        };
        refused(vec![], "at least one control point");
        refused(
            vec![cp(1.0, 0.0, 0.0, 0.0, 1.0), cp(0.0, 0.0, 0.0, 0.0, 1.0)],
            "non-decreasing order",
        );
        refused(vec![cp(f32::NAN, 0.0, 0.0, 0.0, 1.0)], "finite numbers");
        refused(
            vec![cp(0.0, 0.0, f32::INFINITY, 0.0, 1.0)],
            "finite numbers",
        );
        refused(vec![cp(0.0, 0.0, 0.0, 0.0, -1.0)], "sigma_t >= 0");
        refused(vec![cp(0.0, 0.0, -0.5, 0.0, 1.0)], "colours >= 0");
    }
}
