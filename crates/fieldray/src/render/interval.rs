//! Ray casting with the interval model: Algorithm 5.1 per pixel, with the
//! monotonic interval traversal of Algorithm 5.2.
//!
//! Rays walk the grid cell by cell (Amanatides–Woo). Per cell the signal is
//! reconstructed (`None`: linear between the face samples, the thesis's
//! crack-prone reference; `Explicit`: the exact cubic from the eight corners;
//! `Cubic`: Newton form from four samples, three new per cell) and split at
//! its extrema into monotonic pieces. Each piece is classified against the
//! intervals (Eq. 5.25) and cut at the boundaries of the intervals it starts
//! or ends in. Parts inside an interval contribute only beyond the furthest
//! value the current traversal of that interval reached, in its direction
//! (the min–max distance of Eqs. 5.12–5.15; Algorithm 5.2's `mono` and
//! `s_thres`), with opacity `α d_n` compensated for what the traversal
//! contributed before (Eq. 5.28), so that the pieces compose to the
//! single-segment opacity (Eq. 5.29). Parts outside are cut at the
//! isosurfaces and whole intervals they cross (those get their full
//! opacity; isosurfaces are shaded with the gradient where they are crossed,
//! if shading is on) and the DVR pieces between come from the
//! pre-integration table.

use super::film::{count_samples, each_pixel, render_tiles, Image};
use super::options::{Region, RenderOptions};
use super::ray::{premultiplied, Accum, PixelRay};
use super::shading::Lighting;
use crate::camera::Camera;
use crate::cancel::Cancel;
use crate::geometry::{CellSpan, Dda, Ray, V3};
use crate::grid::{Grid, Scalar};
use crate::interval::cubic::Cubic;
use crate::interval::preint::IntervalTable;
use crate::interval::{trilinear, Crossing, Intervals, Reconstruction};
use crate::macrocell::{chebyshev_distance, MinMaxGrid};
use crate::normals::NormalVolume;
use crate::transfer::Lut;
use crate::Result;
use rayon::prelude::*;

/// Everything one interval render reads.
pub(crate) struct IntervalScene<'a, T: Scalar> {
    pub(crate) grid: &'a Grid<'a, T>,
    pub(crate) camera: &'a Camera,
    pub(crate) opts: &'a RenderOptions,
    pub(crate) reconstruction: Reconstruction,
    pub(crate) intervals: &'a Intervals,
    pub(crate) table: &'a IntervalTable,
    pub(crate) normals: Option<&'a NormalVolume>,
    pub(crate) lighting: Option<&'a Lighting>,
    /// The DVR part's look-up table: pieces where it is transparent and no
    /// interval or isosurface lies are skipped.
    pub(crate) lut: &'a Lut,
    /// Per block of `2^shift` cells and per cell: whether anything there
    /// can be visible.
    pub(crate) occupied: Option<&'a Occupancy>,
}

/// The interval model's empty-space skipping, for one transfer function and
/// set of intervals: per block whether anything there can be visible, and
/// per cell (one bit) whether anything can be visible in its corners'
/// range. The per-cell bit is the same test the cell would make from its
/// eight corners, so a cell found empty here costs one bit, not eight loads.
#[derive(Debug)]
pub(crate) struct Occupancy {
    /// Per block, the L∞ distance (in blocks) to the nearest block where
    /// something can be visible (0 there).
    pub(crate) distance: Vec<u8>,
    /// Blocks along (x, y, z) and `log2` of the block width in cells.
    pub(crate) bdims: [usize; 3],
    pub(crate) shift: u32,
    /// One row of cells (fixed y, z) per `row_words` words, bit `i % 64`
    /// of word `i / 64` for cell `i` (rows padded, so rows fill in parallel).
    pub(crate) cells: Vec<u64>,
    pub(crate) row_words: usize,
    cdims: [usize; 3],
}

impl Occupancy {
    /// `None` where the blocks are not a power of two wide.
    pub(crate) fn new<T: Scalar>(
        grid: &Grid<T>,
        minmax: &MinMaxGrid,
        lut: &Lut,
        ivs: &Intervals,
    ) -> Option<Self> {
        if !minmax.block.is_power_of_two() {
            return None;
        }
        let blocks: Vec<bool> = minmax
            .ranges
            .iter()
            .map(|r| visible_range(lut, ivs, r[0], r[1]))
            .collect();
        let shift = minmax.block.trailing_zeros();
        let bdims = minmax.dims;
        let [nx, ny, nz] = grid.dims();
        let cdims = [nx - 1, ny - 1, nz - 1];
        let row_words = cdims[0].div_ceil(64);
        let mut cells = vec![0u64; row_words * cdims[1] * cdims[2]];
        cells
            .par_chunks_mut(row_words)
            .enumerate()
            .for_each(|(row, words)| {
                let (j, k) = (row % cdims[1], row / cdims[1]);
                let brow = ((k >> shift) * bdims[1] + (j >> shift)) * bdims[0];
                for i in 0..cdims[0] {
                    // Cells of empty blocks are never visited.
                    if blocks[brow + (i >> shift)] {
                        let (lo, hi) = corner_range(&corners(grid, i, j, k));
                        if visible_range(lut, ivs, lo, hi) {
                            words[i >> 6] |= 1 << (i & 63);
                        }
                    }
                }
            });
        Some(Self {
            distance: chebyshev_distance(&blocks, bdims),
            bdims,
            shift,
            cells,
            row_words,
            cdims,
        })
    }

    #[inline(always)]
    fn distance(&self, [i, j, k]: [usize; 3]) -> u8 {
        self.distance[(k * self.bdims[1] + j) * self.bdims[0] + i]
    }

    #[inline(always)]
    fn cell(&self, [i, j, k]: [usize; 3]) -> bool {
        let w = self.cells[(k * self.cdims[1] + j) * self.row_words + (i >> 6)];
        (w >> (i & 63)) & 1 != 0
    }
}

/// [`Dda`] for the cells of one block: the same spans, bit for bit, with
/// the state in named scalars. (`Dda` indexes its arrays by the axis it
/// steps, which keeps them in memory: a chain of stores and loads per cell,
/// 27 % of a bucky-ball frame.)
#[derive(Debug, Clone)]
struct CellWalk {
    cell: [i64; 3],
    step: [i64; 3],
    t_max: [f32; 3],
    t_delta: [f32; 3],
    lo: [i64; 3],
    hi: [i64; 3],
    t: f32,
    t_end: f32,
}

impl CellWalk {
    /// As [`Dda::new`]: its very start (the same cell and crossings).
    #[cfg(test)]
    fn new(ray: &Ray, dims: [usize; 3], t_start: f32, t_end: f32) -> Self {
        Self::within(ray, [0; 3], dims, t_start, t_end)
    }

    /// As [`Dda::within`].
    #[inline(always)]
    fn within(ray: &Ray, lo: [usize; 3], dims: [usize; 3], t_start: f32, t_end: f32) -> Self {
        let Dda {
            cell,
            step,
            t_max,
            t_delta,
            lo,
            hi,
            t,
            t_end,
        } = Dda::within(ray, lo, dims, t_start, t_end);
        Self {
            cell,
            step,
            t_max,
            t_delta,
            lo,
            hi,
            t,
            t_end,
        }
    }

    /// Take every face crossing that comes before the `(m + 1)`-th next
    /// crossing of the axis that reaches it first, so that each axis
    /// advances at most `m` cells: the traversal is left exactly where `m`
    /// or fewer calls of `next` would have left it (the same cell, the same
    /// sums of crossing parameters, added in the same order, and the same
    /// position), without visiting the cells in between, all of which lie
    /// within `m` cells (L∞) of the current one. For callers that know that
    /// neighbourhood to be empty and need the traversal's parameters
    /// bitwise as a cell-by-cell walk gives them.
    #[inline(always)]
    pub fn leap(&mut self, m: u32) {
        let mut far = self.t_max;
        for (f, &dt) in far.iter_mut().zip(&self.t_delta) {
            for _ in 0..m {
                *f += dt;
            }
        }
        let limit = far[0].min(far[1]).min(far[2]);
        // The crossings `next` takes come in ascending order, each moving
        // `t` to its parameter (clamped as `next` clamps it).
        let mut last = f32::NEG_INFINITY;
        for a in 0..3 {
            while self.t_max[a] < limit {
                last = last.max(self.t_max[a]);
                self.cell[a] += self.step[a];
                self.t_max[a] += self.t_delta[a];
            }
        }
        if last > f32::NEG_INFINITY {
            let t_out = if last > self.t_end { self.t_end } else { last };
            if t_out > self.t {
                self.t = t_out;
            }
        }
    }

    /// As `Dda::next`, the axis chosen by the same comparisons.
    #[inline(always)]
    fn advance(&mut self) -> Option<CellSpan> {
        if self.t >= self.t_end {
            return None;
        }
        let [i, j, k] = self.cell;
        let ([x0, y0, z0], [x1, y1, z1]) = (self.lo, self.hi);
        if i < x0 || i >= x1 || j < y0 || j >= y1 || k < z0 || k >= z1 {
            return None;
        }
        let [x, y, z] = self.t_max;
        let x_before_y = x < y;
        let on_x = x_before_y && x < z;
        let on_y = !x_before_y && y < z;
        let mut t_out = if on_x {
            x
        } else if on_y {
            y
        } else {
            z
        };
        if t_out > self.t_end {
            t_out = self.t_end;
        }
        if t_out < self.t {
            t_out = self.t;
        }
        let span = CellSpan {
            cell: [(i - x0) as usize, (j - y0) as usize, (k - z0) as usize],
            t_in: self.t,
            t_out,
        };
        self.t = t_out;
        if on_x {
            self.cell[0] += self.step[0];
            self.t_max[0] = x + self.t_delta[0];
        } else if on_y {
            self.cell[1] += self.step[1];
            self.t_max[1] = y + self.t_delta[1];
        } else {
            self.cell[2] += self.step[2];
            self.t_max[2] = z + self.t_delta[2];
        }
        Some(span)
    }
}

impl Iterator for CellWalk {
    type Item = CellSpan;

    #[inline(always)]
    fn next(&mut self) -> Option<CellSpan> {
        self.advance()
    }
}

/// The eight corners of cell `(i, j, k)`, lane `cx + 2 cy + 4 cz`.
#[inline(always)]
fn corners<T: Scalar>(g: &Grid<T>, i: usize, j: usize, k: usize) -> [f32; 8] {
    let [nx, ny, _] = g.dims();
    let (d, base, plane) = (g.data(), (k * ny + j) * nx + i, nx * ny);
    // Two samples per row: x and x + 1 of the rows (y, z) .. (y + 1, z + 1).
    let row = |o: usize| {
        let r = &d[base + o..base + o + 2];
        [r[0].to_f32(), r[1].to_f32()]
    };
    let (r00, r10, r01, r11) = (row(0), row(nx), row(plane), row(plane + nx));
    [
        r00[0], r00[1], r10[0], r10[1], r01[0], r01[1], r11[0], r11[1],
    ]
}

/// The range of a cell's corners (the trilinear signal stays within it).
#[inline(always)]
fn corner_range(v: &[f32; 8]) -> (f32, f32) {
    v.iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)))
}

/// `d · |span / span|`, the length the general path gives a part that is
/// the whole piece: `d`, or NaN where `span` is infinite or NaN (`0 / 0`
/// is not computed: a piece with `span == 0` has length `d`).
#[inline(always)]
fn whole(d: f32, span: f32) -> f32 {
    if span == 0.0 || span.is_finite() {
        d
    } else {
        f32::NAN
    }
}

/// Whether anything can be seen in the data range `[lo, hi]`: the DVR
/// part, an interval or an isosurface.
#[inline(always)]
fn visible_range(lut: &Lut, ivs: &Intervals, lo: f32, hi: f32) -> bool {
    lut.any_visible(lo, hi) || ivs.list().iter().any(|i| i.lo <= hi && i.hi >= lo)
}

/// The monotonic traversal of one interval (Algorithm 5.2's `mono` and
/// `s_thres`): which interval, its direction, the furthest value reached.
#[derive(Debug, Clone, Copy)]
struct Traversal {
    interval: usize,
    up: bool,
    /// Where the traversal entered (normally the interval's boundary).
    start: f32,
    reached: f32,
}

/// A ray's accumulation and the interval traversal it is in.
struct Walk {
    acc: Accum,
    open: Option<Traversal>,
}

impl<T: Scalar> IntervalScene<'_, T> {
    pub(crate) fn render(&self, region: Region, cancel: &Cancel) -> Result<Image> {
        let wide = crate::cpu::avx2();
        render_tiles(region, cancel, |t| {
            each_pixel(t, |x, y| {
                #[cfg(fieldray_x86)]
                if wide {
                    // SAFETY: the CPU has AVX2 and FMA (checked at run time).
                    return unsafe { self.pixel_avx2(x, y) };
                }
                let _ = wide;
                self.pixel(x, y)
            })
        })
    }

    /// [`Self::pixel`] compiled for AVX2 + FMA (rounding in one instruction,
    /// wider arithmetic; the same results up to rounding).
    #[cfg(fieldray_x86)]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pixel_avx2(&self, x: usize, y: usize) -> [f32; 4] {
        self.pixel(x, y)
    }

    #[inline(always)]
    fn pixel(&self, x: usize, y: usize) -> [f32; 4] {
        let o = self.opts;
        let g = self.grid;
        let bg_pm = premultiplied(o.background);
        let Some(pr) = PixelRay::new(self.camera, g, o, 1.0, x, y) else {
            return bg_pm;
        };
        let [nx, ny, nz] = g.dims();
        let cells = [nx - 1, ny - 1, nz - 1];
        // A window of a larger grid walks the larger grid's cells (the same
        // crossings), numbered from its offset.
        let off = g.offset();
        let mut st = Walk {
            acc: Accum::EMPTY,
            open: None,
        };
        let stop = 1.0 - o.early_termination;
        let view = -pr.ray.dir;
        // The back sample of the previous cell (Algorithm 5.1, line 6).
        let mut carried: Option<f32> = None;
        let mut taken = 0u64;
        match self.occupied {
            None => {
                for span in Dda::within(&pr.ray_v, off, cells, pr.t0, pr.t1) {
                    if st.acc.trans <= stop {
                        break;
                    }
                    self.cell(&mut st, span, &mut carried, &pr, view, None);
                    taken += 1;
                }
            }
            // Two levels, as in the thesis: blocks, then the cells of the
            // blocks where something can be visible.
            Some(occ) => {
                let (bdims, shift) = (occ.bdims, occ.shift);
                let inv = 1.0 / (1u32 << shift) as f32;
                // Blocks of a window whose offset is a whole number of
                // blocks are the larger grid's; others (not bitwise the
                // larger grid's block walk) are walked in the window's
                // coordinates.
                let aligned = off.iter().all(|&o| o % (1 << shift) == 0);
                let (ray_bv, blo) = if aligned {
                    (pr.ray_v, off.map(|o| o >> shift))
                } else {
                    (
                        Ray {
                            origin: g.local(pr.ray_v.origin),
                            dir: pr.ray_v.dir,
                        },
                        [0; 3],
                    )
                };
                let ray_b = Ray {
                    origin: ray_bv.origin * inv,
                    dir: ray_bv.dir * inv,
                };
                let mut blocks = CellWalk::within(&ray_b, blo, bdims, pr.t0, pr.t1);
                while let Some(blk) = blocks.next() {
                    if st.acc.trans <= stop {
                        break;
                    }
                    let dist = occ.distance(blk.cell);
                    if blk.t_out <= blk.t_in || dist > 0 {
                        carried = None;
                        st.open = None;
                        // The blocks within `dist − 1` of this one are
                        // empty too: pass them (the walk has stepped once
                        // already), with the block walk's parameters as
                        // exact as one step at a time.
                        if dist > 2 {
                            blocks.leap(dist as u32 - 2);
                        }
                        continue;
                    }
                    for span in CellWalk::within(&pr.ray_v, off, cells, blk.t_in, blk.t_out) {
                        if st.acc.trans <= stop {
                            break;
                        }
                        // A cell of the neighbouring block (rounding at the
                        // block's face) is that block's to visit.
                        // (Per axis: an array `==` here cost 8 % of the frame.)
                        let [ci, cj, ck] = span.cell;
                        let [bi, bj, bk] = blk.cell;
                        if ci >> shift == bi && cj >> shift == bj && ck >> shift == bk {
                            self.cell(&mut st, span, &mut carried, &pr, view, Some(occ));
                            taken += 1;
                        }
                    }
                }
            }
        }
        count_samples(taken);
        st.acc.over(o.exposure, bg_pm)
    }

    /// One cell of Algorithm 5.1: reconstruction, pieces, compositing
    /// (`occ`: the per-cell visibility, where empty space is skipped).
    #[inline(always)]
    fn cell(
        &self,
        st: &mut Walk,
        span: CellSpan,
        carried: &mut Option<f32>,
        pr: &PixelRay,
        view: V3,
        occ: Option<&Occupancy>,
    ) {
        let g = self.grid;
        let (ta, tb) = (span.t_in, span.t_out);
        if tb <= ta {
            return;
        }
        let len = tb - ta;
        // The cell's corners and the segment in cell coordinates.
        let [i, j, k] = span.cell;
        // The trilinear signal stays within its corners' range: a cell
        // where nothing is visible in that range is skipped whole.
        let visible = match occ {
            Some(o) => o.cell(span.cell),
            None => {
                let (lo, hi) = corner_range(&corners(g, i, j, k));
                self.visible(lo, hi)
            }
        };
        if !visible {
            *carried = None;
            st.open = None;
            return;
        }
        let v = corners(g, i, j, k);
        let [oi, oj, ok] = g.offset();
        let c = V3::new((oi + i) as f32, (oj + j) as f32, (ok + k) as f32);
        let e = (pr.ray_v.origin + pr.ray_v.dir * ta - c).to_array();
        let x = (pr.ray_v.origin + pr.ray_v.dir * tb - c).to_array();
        let e = e.map(|u| u.clamp(0.0, 1.0));
        let x = x.map(|u| u.clamp(0.0, 1.0));
        let d = [x[0] - e[0], x[1] - e[1], x[2] - e[2]];
        let s = |l: f32| trilinear(&v, [0, 1, 2].map(|a| e[a] + d[a] * l));
        let s0 = carried.unwrap_or_else(|| s(0.0));
        let cubic = match self.reconstruction {
            Reconstruction::None => {
                let s3 = s(1.0);
                Cubic {
                    c: [s0, s3 - s0, 0.0, 0.0],
                }
            }
            // Three new samples, all in this cell (Eqs. 5.17–5.20).
            Reconstruction::Cubic => Cubic::newton([s0, s(1.0 / 3.0), s(2.0 / 3.0), s(1.0)]),
            Reconstruction::Explicit => Cubic::explicit(v, e, d),
        };
        let (bounds, count) = if self.reconstruction == Reconstruction::None {
            ([0.0, 1.0, 1.0, 1.0], 2)
        } else {
            cubic.pieces()
        };
        let mut sa = cubic.eval(0.0);
        for p in 0..count - 1 {
            let (la, lb) = (bounds[p], bounds[p + 1]);
            let sb = cubic.eval(lb);
            self.piece(st, sa, sb, len * (lb - la), ta + len * la, pr, view);
            sa = sb;
        }
        *carried = Some(sa);
    }

    /// Whether anything can be seen in the data range `[lo, hi]`: the DVR
    /// part, an interval or an isosurface.
    #[inline(always)]
    fn visible(&self, lo: f32, hi: f32) -> bool {
        visible_range(self.lut, self.intervals, lo, hi)
    }

    /// One monotonic piece `sa → sb` of physical length `d` starting at ray
    /// parameter `t` (Algorithm 5.1, lines 15–20, with Algorithm 5.2).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn piece(&self, st: &mut Walk, sa: f32, sb: f32, d: f32, t: f32, pr: &PixelRay, view: V3) {
        if self.intervals.list().is_empty() {
            // DVR only: the piece is one free part, its table entry the
            // whole contribution (what the general path below computes,
            // without classifying and rescaling the part).
            st.open = None;
            if self.lut.any_visible(sa.min(sb), sa.max(sb)) {
                st.acc.add(self.table.lookup(sa, sb, whole(d, sb - sa)));
            }
            return;
        }
        // Cut at the boundaries of the intervals the piece starts or ends
        // in: parts (from, to, interval or free), in traversal order.
        let ivs = self.intervals;
        let (fi, bi) = (ivs.containing(sa), ivs.containing(sb));
        let mut parts = [(sa, sb, None::<usize>); 3];
        let n = match ivs.crossing_of(fi, bi, sb > sa) {
            Crossing::Outside => 1,
            Crossing::Inside => {
                parts[0].2 = fi;
                1
            }
            Crossing::Boundary(x) => {
                parts[0] = (sa, x, fi);
                parts[1] = (x, sb, bi);
                2
            }
            Crossing::Between(x, y) => {
                parts[0] = (sa, x, fi);
                parts[1] = (x, y, None);
                parts[2] = (y, sb, bi);
                3
            }
        };
        let span = sb - sa;
        let length = |u: f32, v: f32| {
            if span != 0.0 {
                d * ((v - u) / span).abs()
            } else {
                d
            }
        };
        let param = |u: f32| {
            if span != 0.0 {
                t + d * ((u - sa) / span).abs()
            } else {
                t
            }
        };
        for &(u, v, inside) in &parts[..n] {
            match inside {
                Some(i) => self.interval_part(st, i, u, v),
                None => {
                    st.open = None;
                    self.free_part(st, u, v, length(u, v), param(u), pr, view);
                }
            }
            if st.acc.trans <= 1.0 - self.opts.early_termination {
                return;
            }
        }
    }

    /// A part inside interval `i`: it counts only beyond what the current
    /// traversal of `i` reached, in its direction.
    #[inline(always)]
    fn interval_part(&self, st: &mut Walk, i: usize, u: f32, v: f32) {
        if u == v {
            return;
        }
        let tr = match st.open {
            Some(tr) if tr.interval == i => tr,
            _ => Traversal {
                interval: i,
                up: v > u,
                start: u,
                reached: u,
            },
        };
        let (a, b) = if tr.up {
            (u.max(tr.reached), v)
        } else {
            (u.min(tr.reached), v)
        };
        let ahead = if tr.up { b > a } else { b < a };
        if ahead {
            // Inside an interval there is no DVR: the table's entry is the
            // closed form, taken directly (no interpolation): opacity
            // α |b − a| / (hi − lo), compensated by what this traversal has
            // contributed before (Eq. 5.28).
            let iv = &self.intervals.list()[i];
            let width = iv.hi - iv.lo;
            let before = iv.alpha * (a - tr.start).abs() / width;
            let part = iv.alpha * (b - a).abs() / width;
            let a_hat = if before < 1.0 {
                (part / (1.0 - before)).min(1.0)
            } else {
                0.0
            };
            st.acc.add([
                iv.color[0] * a_hat,
                iv.color[1] * a_hat,
                iv.color[2] * a_hat,
                a_hat,
            ]);
            st.open = Some(Traversal { reached: b, ..tr });
        } else {
            st.open = Some(tr);
        }
    }

    /// A part outside the end intervals: the DVR table between the
    /// isosurfaces and the intervals the part crosses whole, those composited
    /// in closed form (an interval crossed whole has its full opacity).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn free_part(&self, st: &mut Walk, u: f32, v: f32, d: f32, t: f32, pr: &PixelRay, view: V3) {
        let (lo, hi) = (u.min(v), u.max(v));
        let list = self.intervals.list();
        if !self.visible(lo, hi) {
            return; // nothing visible in this data range
        }
        let span = v - u;
        let length = |a: f32, b: f32| {
            if span != 0.0 {
                d * ((b - a) / span).abs()
            } else {
                d
            }
        };
        let (mut from, mut t_from) = (u, t);
        // The intervals and isosurfaces inside (lo, hi), in traversal order
        // (the list is ascending: forwards going up, backwards going down).
        let n = list.len();
        for k in 0..n {
            let iv = &list[if v >= u { k } else { n - 1 - k }];
            let (near, far) = if v >= u {
                (iv.lo, iv.hi)
            } else {
                (iv.hi, iv.lo)
            };
            let inside = if iv.lo == iv.hi {
                iv.lo >= lo && iv.lo < hi && iv.lo != u
            } else {
                iv.lo > lo && iv.hi < hi
            };
            if !inside {
                continue;
            }
            let dd = length(from, near);
            st.acc.add(self.table.lookup(from, near, dd));
            let t_near = t_from + dd;
            let mut c = iv.color.map(|x| x * iv.alpha);
            if iv.lo == iv.hi {
                if let (Some(l), Some(nv)) = (self.lighting, self.normals) {
                    let dir =
                        nv.sample(pr.ray_v.origin + pr.ray_v.dir * t_near, self.grid.offset());
                    c = l.shade(c, iv.alpha, dir, view);
                }
            }
            st.acc.add([c[0], c[1], c[2], iv.alpha]);
            from = far;
            t_from = t_near + length(near, far);
        }
        st.acc.add(self.table.lookup(from, v, length(from, v)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    #[test]
    fn a_leap_ends_where_the_cell_by_cell_walk_does() {
        let mut rng = Stream::new(5, 9);
        let mut leaps = 0;
        for _ in 0..3000 {
            let u = |rng: &mut Stream, s: f32| (rng.next_f32() * 2.0 - 1.0) * s;
            let ray = Ray {
                origin: V3::new(
                    u(&mut rng, 12.0) + 8.0,
                    u(&mut rng, 12.0) + 8.0,
                    u(&mut rng, 12.0) + 8.0,
                ),
                dir: V3::new(u(&mut rng, 1.0), u(&mut rng, 1.0), u(&mut rng, 1.0)),
            };
            let (t0, t1) = (rng.next_f32() * 5.0, 5.0 + rng.next_f32() * 40.0);
            let dims = [16, 9, 13];
            let m = 1 + (rng.next_f32() * 6.0) as u32;
            let mut a = CellWalk::new(&ray, dims, t0, t1);
            let mut b = a.clone();
            let start = a.next();
            b.next();
            b.leap(m);
            // The walk takes the same crossings, one by one, then goes on
            // as the leaping one does.
            let mut spans = 0;
            let mut walked: Vec<CellSpan> = a.clone().collect();
            let rest: Vec<CellSpan> = b.clone().collect();
            while walked.len() > rest.len() {
                let s = walked.remove(0);
                if let Some(c) = start {
                    for k in 0..3 {
                        let d = s.cell[k] as i64 - c.cell[k] as i64;
                        assert!(d.abs() <= m as i64 + 1, "{s:?} from {c:?}, m {m}");
                    }
                }
                spans += 1;
            }
            assert_eq!(walked, rest, "{ray:?} {t0} {t1} m {m}");
            leaps += (spans > 0) as usize;
        }
        assert!(leaps > 1000, "{leaps}");
    }

    #[test]
    fn the_cell_walk_is_the_dda_bit_for_bit() {
        let mut rng = Stream::new(17, 3);
        for n in 0..5000 {
            let mut u = |s: f32| (rng.next_f32() * 2.0 - 1.0) * s;
            let origin = V3::new(u(20.0) + 8.0, u(20.0) + 8.0, u(20.0) + 8.0);
            // Some rays along an axis or a diagonal: ties between axes.
            let dir = match n % 4 {
                0 => V3::new(u(1.0), 0.0, u(1.0)),
                1 => V3::new(0.5, 0.5, -0.5),
                _ => V3::new(u(1.0), u(1.0), u(1.0)),
            };
            let ray = Ray { origin, dir };
            let (t0, t1) = (u(5.0), 5.0 + u(40.0).abs());
            let dims = [16, 9, 13];
            let a: Vec<CellSpan> = Dda::new(&ray, dims, t0, t1).collect();
            let b: Vec<CellSpan> = CellWalk::new(&ray, dims, t0, t1).collect();
            assert_eq!(a, b, "{ray:?} {t0} {t1}");
        }
    }
}
