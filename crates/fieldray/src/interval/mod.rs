//! Direct interval volume rendering (thesis ch. 5): scale-invariant
//! isosurfaces and interval volumes.
//!
//! [`cubic`]: the cell-exact signal reconstruction (Newton form, explicit,
//! extrema). This file: intervals and isosurfaces and the classification of
//! data segments (Eq. 5.25). [`preint`]: the DVR pre-integration table.
//! The ray casting (Algorithms 5.1 and 5.2) is the `interval` model of
//! [`crate::render`] (`render/interval.rs`); this module does not depend on
//! the renderer.

pub mod cubic;
pub mod preint;

/// How the signal inside a cell is reconstructed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reconstruction {
    /// Linear between the samples where the ray enters and leaves the cell.
    None,
    /// The exact cubic from the cell's eight corners (Marchesin and de
    /// Verdière).
    Explicit,
    /// The cubic in Newton form from four equidistant samples (Eqs. 5.16–5.24).
    Cubic,
}

/// Trilinear interpolation of a cell's corners `v` (lane `cx + 2 cy + 4 cz`)
/// at local point `p`.
#[inline(always)]
pub fn trilinear(v: &[f32; 8], p: [f32; 3]) -> f32 {
    let l = |a: f32, b: f32, w: f32| a + (b - a) * w;
    let x = [
        l(v[0], v[1], p[0]),
        l(v[2], v[3], p[0]),
        l(v[4], v[5], p[0]),
        l(v[6], v[7], p[0]),
    ];
    l(l(x[0], x[1], p[1]), l(x[2], x[3], p[1]), p[2])
}

use crate::{ensure_value, Result};

/// An interval volume `[lo, hi]` (an isosurface where `lo == hi`) with its
/// colour and its opacity in normalized interval space: a full traversal
/// has opacity `alpha` whatever its physical thickness (Eq. 5.10, in the
/// thesis's linear form), a partial one `alpha · d_n` (Eq. 5.14).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    pub lo: f32,
    pub hi: f32,
    pub color: [f32; 3],
    pub alpha: f32,
}

/// How a data segment from `s_f` to `s_b` meets the finite intervals
/// (Eq. 5.25): both ends outside every interval, both in the same one, one
/// end in an interval (the boundary crossed), or the ends in two different
/// intervals (the boundary left, then the one entered).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Crossing {
    Outside,
    Inside,
    Boundary(f32),
    Between(f32, f32),
}

/// The intervals and isosurfaces of a transfer function, sorted and
/// disjoint, with a per-value class table for fast segment classification.
#[derive(Debug, Clone)]
pub struct Intervals {
    list: Vec<Interval>,
    /// The finite intervals (`lo < hi`), indices into `list`.
    finite: Vec<usize>,
    /// Class table over `[t_lo, t_hi]`: per bin the finite interval that
    /// contains the whole bin (`FREE`: none), or `MIXED` where a boundary
    /// falls inside the bin (then the value is classified exactly).
    bins: Vec<u16>,
    t_lo: f32,
    t_scale: f32,
}

const FREE: u16 = u16::MAX;
const MIXED: u16 = u16::MAX - 1;

impl Intervals {
    /// `list` in any order; intervals and isosurfaces must not overlap.
    /// The class table spans `domain` with `bins` entries.
    pub fn new(mut list: Vec<Interval>, domain: (f32, f32), bins: usize) -> Result<Self> {
        for iv in &list {
            ensure_value!(
                iv.lo.is_finite() && iv.hi.is_finite() && iv.lo <= iv.hi,
                "interval",
                "finite bounds with lo <= hi",
                format!("[{}, {}]", iv.lo, iv.hi)
            );
            ensure_value!(
                iv.alpha.is_finite() && (0.0..=1.0).contains(&iv.alpha),
                "opacity",
                "an interval's opacity in [0, 1]",
                iv.alpha
            );
            ensure_value!(
                iv.color.iter().all(|c| c.is_finite() && *c >= 0.0),
                "color",
                "an interval's colour, three finite values >= 0",
                format!("{:?}", iv.color)
            );
        }
        list.sort_by(|a, b| a.lo.total_cmp(&b.lo).then(a.hi.total_cmp(&b.hi)));
        for w in list.windows(2) {
            ensure_value!(
                w[0].hi < w[1].lo,
                "interval",
                "disjoint intervals and isosurfaces",
                format!("[{}, {}] and [{}, {}]", w[0].lo, w[0].hi, w[1].lo, w[1].hi)
            );
        }
        ensure_value!(
            domain.0.is_finite() && domain.1.is_finite() && domain.0 < domain.1 && bins >= 2,
            "domain",
            "a finite range lo < hi and at least 2 bins",
            format!("{domain:?}, {bins} bins")
        );
        let finite: Vec<usize> = (0..list.len())
            .filter(|&i| list[i].lo < list[i].hi)
            .collect();
        let mut out = Self {
            list,
            finite,
            bins: Vec::new(),
            t_lo: domain.0,
            t_scale: bins as f32 / (domain.1 - domain.0),
        };
        let width = (domain.1 - domain.0) / bins as f32;
        out.bins = (0..bins)
            .map(|b| {
                let (a, z) = (
                    domain.0 + b as f32 * width,
                    domain.0 + (b + 1) as f32 * width,
                );
                match (out.exact(a), out.exact(z)) {
                    (ca, cz) if ca == cz && !out.boundary_inside(a, z) => {
                        ca.map_or(FREE, |i| i as u16)
                    }
                    _ => MIXED,
                }
            })
            .collect();
        Ok(out)
    }

    pub fn list(&self) -> &[Interval] {
        &self.list
    }

    /// Whether any finite interval boundary lies in `(a, z)`.
    fn boundary_inside(&self, a: f32, z: f32) -> bool {
        self.finite.iter().any(|&i| {
            let iv = &self.list[i];
            (iv.lo > a && iv.lo < z) || (iv.hi > a && iv.hi < z)
        })
    }

    /// The finite interval containing `s` (closed), by binary search.
    fn exact(&self, s: f32) -> Option<usize> {
        let k = self.finite.partition_point(|&i| self.list[i].hi < s);
        self.finite
            .get(k)
            .copied()
            .filter(|&i| self.list[i].lo <= s && s <= self.list[i].hi)
    }

    /// The finite interval containing `s`: the class table, or exactly
    /// where a boundary falls in `s`'s bin.
    #[inline(always)]
    pub fn containing(&self, s: f32) -> Option<usize> {
        let b = ((s - self.t_lo) * self.t_scale) as isize;
        match self.bins.get(b.max(0) as usize).copied() {
            Some(FREE) if b >= 0 => None,
            Some(c) if b >= 0 && c != MIXED => Some(c as usize),
            _ => self.exact(s),
        }
    }

    /// Eq. 5.25 for the data segment `s_f → s_b`.
    #[inline(always)]
    pub fn crossing(&self, sf: f32, sb: f32) -> Crossing {
        self.crossing_of(self.containing(sf), self.containing(sb), sb > sf)
    }

    /// Eq. 5.25 from the intervals containing the two ends (see
    /// [`Self::containing`]) and the direction, for callers that have them.
    #[inline(always)]
    pub fn crossing_of(&self, f: Option<usize>, b: Option<usize>, up: bool) -> Crossing {
        match (f, b) {
            (None, None) => Crossing::Outside,
            (Some(f), Some(b)) if f == b => Crossing::Inside,
            (Some(f), None) => {
                let iv = &self.list[f];
                Crossing::Boundary(if up { iv.hi } else { iv.lo })
            }
            (None, Some(b)) => {
                let iv = &self.list[b];
                Crossing::Boundary(if up { iv.lo } else { iv.hi })
            }
            (Some(f), Some(b)) => {
                let (fi, bi) = (&self.list[f], &self.list[b]);
                if up {
                    Crossing::Between(fi.hi, bi.lo)
                } else {
                    Crossing::Between(fi.lo, bi.hi)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    fn iv(lo: f32, hi: f32) -> Interval {
        Interval {
            lo,
            hi,
            color: [1.0, 0.5, 0.2],
            alpha: 0.6,
        }
    }

    /// Eq. 5.25 written out case by case, over all intervals, no table.
    fn brute(list: &[Interval], sf: f32, sb: f32) -> Crossing {
        let inside = |s: f32| {
            list.iter()
                .position(|i| i.lo < i.hi && i.lo <= s && s <= i.hi)
        };
        match (inside(sf), inside(sb)) {
            (None, None) => Crossing::Outside,
            (Some(a), Some(b)) if a == b => Crossing::Inside,
            (Some(a), None) if sf > sb => Crossing::Boundary(list[a].lo),
            (Some(a), None) => Crossing::Boundary(list[a].hi),
            (None, Some(b)) if sf < sb => Crossing::Boundary(list[b].lo),
            (None, Some(b)) => Crossing::Boundary(list[b].hi),
            (Some(a), Some(b)) if list[a].hi < list[b].lo => {
                Crossing::Between(list[a].hi, list[b].lo)
            }
            (Some(a), Some(b)) => Crossing::Between(list[a].lo, list[b].hi),
        }
    }

    #[test]
    fn classification_equals_eq_5_25_case_by_case() {
        let mut list = vec![iv(0.1, 0.2), iv(0.35, 0.35), iv(0.5, 0.73), iv(0.731, 0.9)];
        let ivs = Intervals::new(list.clone(), (0.0, 1.0), 64).unwrap();
        list.sort_by(|a, b| a.lo.total_cmp(&b.lo));
        let mut rng = Stream::new(3, 4);
        let bounds = [0.1f32, 0.2, 0.35, 0.5, 0.73, 0.731, 0.9];
        let mut kinds = [0usize; 4];
        for k in 0..200_000 {
            // Half the values on or next to a boundary, where bins are mixed.
            let pick = |rng: &mut Stream| {
                if k % 2 == 0 {
                    rng.next_f32() * 1.2 - 0.1
                } else {
                    let b = bounds[(rng.next_f32() * 7.0) as usize % 7];
                    let nudge = [-1e-6f32, 0.0, 1e-6][(rng.next_f32() * 3.0) as usize % 3];
                    b + nudge
                }
            };
            let (sf, sb) = (pick(&mut rng), pick(&mut rng));
            let got = ivs.crossing(sf, sb);
            assert_eq!(got, brute(&list, sf, sb), "({sf}, {sb})");
            kinds[match got {
                Crossing::Outside => 0,
                Crossing::Inside => 1,
                Crossing::Boundary(_) => 2,
                Crossing::Between(..) => 3,
            }] += 1;
        }
        assert!(
            kinds.iter().all(|&n| n > 1000),
            "every case occurs: {kinds:?}"
        );
    }

    #[test]
    fn overlapping_or_bad_intervals_are_refused() {
        let refused = |list: Vec<Interval>, domain: (f32, f32), bins: usize, arg, expected| {
            let e = Intervals::new(list, domain, bins).unwrap_err();
            assert_eq!(e.arg(), Some(arg), "{e}");
            assert!(e.to_string().contains(expected), "{e}");
        };
        let (d, disjoint, bounds) = ((0.0, 1.0), "disjoint", "lo <= hi");
        refused(
            vec![iv(0.1, 0.3), iv(0.2, 0.4)],
            d,
            16,
            "interval",
            disjoint,
        );
        refused(
            vec![iv(0.1, 0.3), iv(0.2, 0.2)],
            d,
            16,
            "interval",
            disjoint,
        );
        refused(
            vec![iv(0.1, 0.3), iv(0.3, 0.5)],
            d,
            16,
            "interval",
            disjoint,
        );
        refused(vec![iv(0.3, 0.1)], d, 16, "interval", bounds);
        refused(vec![iv(f32::NAN, 0.1)], d, 16, "interval", bounds);
        let mut bad = iv(0.1, 0.2);
        bad.alpha = 1.5;
        refused(vec![bad], d, 16, "opacity", "[0, 1]");
        let mut bad = iv(0.1, 0.2);
        bad.color[1] = -0.5;
        refused(vec![bad], d, 16, "color", ">= 0");
        refused(vec![iv(0.1, 0.2)], (1.0, 1.0), 16, "domain", "lo < hi");
        refused(vec![iv(0.1, 0.2)], d, 1, "domain", "2 bins");
        // Touching is overlapping; a gap, however small, is not.
        assert!(Intervals::new(vec![iv(0.1, 0.3), iv(0.31, 0.5)], d, 16).is_ok());
    }
}
