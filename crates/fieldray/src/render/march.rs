//! The ray marcher, written once: the sample lattice of a ray walked over
//! the occupancy grid, with leaps over invisible space. The optical models
//! drive it by a callback per run of consecutive segments (the interval
//! model's exact cell walk, `interval.rs`, is the one traversal beside it;
//! the ray packets, `packet.rs`, are its eight-lane form).

use crate::geometry::{Dda, Ray};
use crate::macrocell::MinMaxGrid;

/// Walk the segments `k ≥ 0` of the lattice `t_base + k·dt` (with
/// `t_base ≤ t0`) that overlap `[t0, t1)`, skipping blocks the occupancy marks
/// empty, and hand them to `visit(k_from, k_to)` in runs of consecutive
/// segments (the caller clips each segment to `[t0, t1)`). `visit` returns
/// `false` to stop the ray.
///
/// A segment that starts in an empty block but ends in an occupied one is
/// visited, so skipping never drops a pre-integrated segment.
///
/// `ray_v` is the ray in voxel coordinates with the world parameter `t`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn march(
    ray_v: &Ray,
    t0: f32,
    t1: f32,
    t_base: f32,
    dt: f32,
    minmax: &MinMaxGrid,
    occupancy: Option<&[u8]>,
    mut visit: impl FnMut(i64, i64) -> bool,
) {
    let inv_dt = 1.0 / dt;
    // Index of the segment containing t (a saturating conversion: the
    // frame's validation bounds the step, not every ray's length).
    let first = |t: f32| ((t - t_base) * inv_dt).floor() as i64;
    let (k_lo, k_hi) = (first(t0).max(0), first(t1) + 1);
    if k_hi <= k_lo || t1 <= t0 {
        return;
    }
    let Some(occ) = occupancy else {
        visit(k_lo, k_hi);
        return;
    };
    let bs = minmax.block as f32;
    let ray_m = Ray {
        origin: ray_v.origin * (1.0 / bs),
        dir: ray_v.dir * (1.0 / bs),
    };
    let [mx, my, _] = minmax.dims;
    // Parameter length of one block along the ray's fastest axis.
    let leap = 1.0
        / ray_m
            .dir
            .x
            .abs()
            .max(ray_m.dir.y.abs())
            .max(ray_m.dir.z.abs());
    let mut next_k = k_lo;
    // Consecutive occupied blocks are merged into one run.
    let mut run: Option<(i64, i64)> = None;
    let mut dda = Dda::new(&ray_m, minmax.dims, t0, t1);
    while let Some(span) = dda.next() {
        let [i, j, k] = span.cell;
        let dist = occ[(k * my + j) * mx + i];
        if dist > 0 {
            // All blocks closer than `dist` (L∞) are empty: leap over them.
            if dist > 2 {
                let t = span.t_in + (dist - 1) as f32 * leap;
                if t > span.t_out && t < t1 {
                    dda = Dda::new(&ray_m, minmax.dims, t, t1);
                }
            }
            continue;
        }
        let k_from = next_k.max(first(span.t_in));
        let k_to = (first(span.t_out) + 1).min(k_hi);
        if k_to <= k_from {
            continue;
        }
        next_k = k_to;
        run = match run {
            Some((a, b)) if k_from == b => Some((a, k_to)),
            Some((a, b)) => {
                if !visit(a, b) {
                    return;
                }
                Some((k_from, k_to))
            }
            None => Some((k_from, k_to)),
        };
    }
    if let Some((a, b)) = run {
        visit(a, b);
    }
}
