//! Ray packets for the AVX2 + FMA ray caster: the eight rays of a 4 × 2
//! block of pixels in the eight lanes, one segment of every ray per step.
//!
//! Why: at the same step neighbouring rays read the same cache lines, so a
//! line fetched for one lane serves the others at once; and compositing is
//! four vector operations per step rather than a serial loop over samples.
//!
//! The samples are those of the per-ray path: lane `l` takes segment `k` of
//! its own lattice `t_base + k·dt`, clipped to its `[t0, t1]`, sampled at the
//! segment's front, with the partial segments at the ray's ends rescaled to
//! their length, and stops once its transmittance falls to
//! `1 − early_termination`. Empty space is skipped for the packet as a
//! whole: when every live ray is in a block of the occupancy grid that the
//! transfer function leaves invisible, the packet leaps to the first segment
//! at which one of them may leave the empty cube around its block (the L∞
//! distance the occupancy holds). Samples in invisible blocks contribute
//! exactly nothing (see `StepLut::any_visible`), so the leap never changes
//! the image. The grid is tested again only once the last visible ray of
//! the packet may have left its block, and a step transparent in every
//! lane skips shading and compositing.

use super::ea::Ea;
use super::film::count_samples;
use super::options::Region;
use super::ray::{over_background, premultiplied, PixelRay};
use super::shading::Lighting;
use crate::grid::Scalar;
use crate::simd::{self, splat, F8};
use crate::transfer::{rescale_segment, StepLut, FULL_STEP};
use std::arch::x86_64::*;

/// Packet width and height in pixels (W · H = 8 lanes).
const W: usize = 4;
const H: usize = 2;
/// How many steps ahead a packet hints the cells it will read.
const AHEAD: f32 = 6.0;

/// The per-lane ray data of a packet.
struct Lanes {
    origin: [F8; 3],
    dir: [F8; 3],
    /// `1 / dir`, and whether `dir` is zero, per axis.
    inv_dir: [F8; 3],
    flat: [F8; 3],
    t0: F8,
    t1: F8,
    t_base: F8,
    /// Towards the eye (world), for shading.
    view: [F8; 3],
    /// Lanes with a ray that meets the volume.
    hit: F8,
    /// The rays' stretches in the frame's own box (`PixelRay::own0`).
    own0: F8,
    own1: F8,
}

impl<T: Scalar> Ea<'_, T> {
    /// The pixels of tile `t`, row-major, through packets. Packets sit on
    /// the full image's 4 × 2 grid, lanes outside `t` stay empty, and a
    /// lane's result never depends on its neighbours', so a pixel is the
    /// same whichever region it is rendered in.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tile_packets(&self, t: Region, lut: &StepLut) -> Vec<[f32; 4]> {
        let w = t.width();
        let mut out = vec![[0.0f32; 4]; w * t.height()];
        let mut halves = Vec::new();
        for py in (t.y0 - t.y0 % H..t.y1).step_by(H) {
            for px in (t.x0 - t.x0 % W..t.x1).step_by(W) {
                let mut pixels = [None; 8];
                for (l, p) in pixels.iter_mut().enumerate() {
                    let (x, y) = (px + l % W, py + l / W);
                    if (t.x0..t.x1).contains(&x) && (t.y0..t.y1).contains(&y) {
                        *p = Some((x, y));
                    }
                }
                let colours = if self.gather {
                    self.packet::<true>(&pixels, lut, &mut halves)
                } else {
                    self.packet::<false>(&pixels, lut, &mut halves)
                };
                for (p, c) in pixels.iter().zip(colours) {
                    if let Some((x, y)) = *p {
                        out[(y - t.y0) * w + (x - t.x0)] = c;
                    }
                }
            }
        }
        out
    }

    /// The rays through `pixels` (a lane without one stays empty), each as
    /// premultiplied RGBA over the background. `halves` is scratch space for
    /// the lights' half vectors.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn packet<const GATHER: bool>(
        &self,
        pixels: &[Option<(usize, usize)>; 8],
        lut: &StepLut,
        halves: &mut Vec<[F8; 3]>,
    ) -> [[f32; 4]; 8] {
        let o = self.opts;
        let g = self.grid;
        let dt = self.dt;
        let bg_pm = premultiplied(o.background);
        let Some(lanes) = self.lanes(pixels) else {
            return [bg_pm; 8];
        };
        if let Some(light) = &self.lighting {
            // The half vectors differ between rays, not between steps.
            halves.clear();
            for (l, _) in &light.lights {
                let l = l.to_array();
                let v = lanes.view;
                halves.push(simd::normalize(
                    [0, 1, 2].map(|i| _mm256_add_ps(v[i], splat(l[i]))),
                ));
            }
        }
        let (lo, scale, entries) = lut.raw();
        let (dims, off) = (g.dims(), g.offset());
        let (dt8, inv_dt) = (splat(dt), splat(1.0 / dt));
        let stop = splat(1.0 - o.early_termination);
        let zero = _mm256_setzero_ps();
        let one = splat(1.0);
        let mut rgb = [zero; 3];
        let mut trans = one;
        // Lanes still marching: a ray, and not yet opaque enough.
        let mut running = lanes.hit;
        // Steps up to the last lane's last segment.
        let k_end = {
            let k = _mm256_floor_ps(_mm256_mul_ps(_mm256_sub_ps(lanes.t1, lanes.t_base), inv_dt));
            let k = simd::to_array(_mm256_blendv_ps(zero, k, lanes.hit));
            k.iter().fold(0.0f32, |m, &v| m.max(v)) as i64 + 1
        };
        // Multiply, then add (as `Ray::at`), not fused: the sum of the two
        // rounded terms is exact for the rays of most views, so a window of
        // the volume (sort-first) samples exactly where the whole volume does.
        let at = |t: F8, axis: usize| {
            _mm256_add_ps(_mm256_mul_ps(t, lanes.dir[axis]), lanes.origin[axis])
        };
        // With steps of half a voxel or less, hints every other step cover
        // the lines (3-5 % faster than every step in A/B runs).
        let hint_every = if o.step <= 0.5 { 2 } else { 1 };
        let mut k = 0i64;
        let mut taken = 0u64;
        // Until this step some live ray is known to be in a visible block.
        let mut check_at = 0i64;
        while k < k_end {
            let ts = _mm256_fmadd_ps(splat(k as f32), dt8, lanes.t_base);
            let ta = _mm256_max_ps(ts, lanes.t0);
            let tb = _mm256_min_ps(_mm256_add_ps(ts, dt8), lanes.t1);
            let live = _mm256_and_ps(running, _mm256_cmp_ps::<_CMP_GT_OQ>(tb, ta));
            if _mm256_movemask_ps(live) == 0 {
                if _mm256_movemask_ps(running) == 0 {
                    break;
                }
                k += 1;
                continue;
            }
            let cells = simd::cells(dims, off, at(ta, 0), at(ta, 1), at(ta, 2));
            if k >= check_at {
                match self.occupancy_at(&lanes, &cells, live, ta, inv_dt) {
                    Occupancy::Invisible { next } => {
                        // Rays that enter a window of the volume after their
                        // lattice starts (sort-first, sort-last) are not live
                        // yet: the leap stops at the first one's entry.
                        let waiting = _mm256_andnot_ps(live, running);
                        let mut next = next;
                        if _mm256_movemask_ps(waiting) != 0 {
                            let kin = _mm256_floor_ps(_mm256_mul_ps(
                                _mm256_sub_ps(lanes.t0, lanes.t_base),
                                inv_dt,
                            ));
                            for v in
                                simd::to_array(_mm256_blendv_ps(splat(f32::INFINITY), kin, waiting))
                            {
                                if v > k as f32 && v < next as f32 {
                                    next = v as i64;
                                }
                            }
                        }
                        k = next.max(k + 1);
                        continue;
                    }
                    Occupancy::Visible { until } => check_at = until,
                }
            }
            // Segments whose front sample lies outside the frame's own box
            // are another frame's (sort-last); the skipping above is for all
            // the live rays, those that enter the box later included.
            let live = _mm256_and_ps(
                live,
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(ta, lanes.own0),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(ta, lanes.own1),
                ),
            );
            taken += _mm256_movemask_ps(live).count_ones() as u64;
            if k % hint_every == 0 {
                // Hint the cells of two opposite corner rays a few steps on.
                let t = _mm256_add_ps(ta, splat(AHEAD * dt));
                let ahead = simd::cells(dims, off, at(t, 0), at(t, 1), at(t, 2));
                simd::prefetch_lanes(g.data(), ahead.base, dims, [0, 7]);
                if let (Some(_), Some(nv)) = (&self.lighting, self.normals) {
                    simd::prefetch_lanes(nv.raw(), ahead.base, dims, [0, 7]);
                }
            }
            let [mut r, mut gr, mut b, mut a] =
                simd::table(entries, lo, scale, simd::trilinear::<T, GATHER>(g, &cells))
                    .map(|v| _mm256_and_ps(v, live));
            // Segments cut short by the volume's faces (at most the first
            // and last of a ray): opacity for their length.
            let short = _mm256_and_ps(
                live,
                _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_sub_ps(tb, ta), splat(dt * FULL_STEP)),
            );
            if _mm256_movemask_ps(short) != 0 {
                [r, gr, b, a] = rescale_lanes([r, gr, b, a], _mm256_sub_ps(tb, ta), dt, short);
            }
            if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(a, zero)) == 0 {
                // Transparent everywhere: nothing to shade or composite.
                k += 1;
                continue;
            }
            if let (Some(light), Some(nv)) = (&self.lighting, self.normals) {
                let n = simd::normals::<GATHER>(nv.raw(), dims, &cells);
                [r, gr, b] = shade8(light, n, lanes.view, halves, [r, gr, b], a);
            }
            rgb[0] = _mm256_fmadd_ps(trans, r, rgb[0]);
            rgb[1] = _mm256_fmadd_ps(trans, gr, rgb[1]);
            rgb[2] = _mm256_fmadd_ps(trans, b, rgb[2]);
            trans = _mm256_mul_ps(trans, _mm256_sub_ps(one, a));
            running = _mm256_and_ps(running, _mm256_cmp_ps::<_CMP_GT_OQ>(trans, stop));
            k += 1;
        }
        count_samples(taken);
        let (r, gr, b, tr) = (
            simd::to_array(rgb[0]),
            simd::to_array(rgb[1]),
            simd::to_array(rgb[2]),
            simd::to_array(trans),
        );
        let mut out = [bg_pm; 8];
        for l in 0..8 {
            let rgb = [r[l], gr[l], b[l]].map(|c| c * o.exposure);
            out[l] = over_background(rgb, tr[l], bg_pm);
        }
        out
    }

    /// The packet's rays in lanes; `None` if none meets the volume.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn lanes(&self, pixels: &[Option<(usize, usize)>; 8]) -> Option<Lanes> {
        // Per lane: origin, direction (voxels), t0, t1, t_base, view, a mask
        // of the lanes with a ray, and the stretch in the own box; zeros in
        // the lanes without a ray.
        let mut v = [[0.0f32; 8]; 15];
        let all = f32::from_bits(u32::MAX);
        for (l, p) in pixels.iter().enumerate() {
            let Some((x, y)) = *p else { continue };
            let Some(pr) = PixelRay::new(self.camera, self.grid, self.opts, self.dt, x, y) else {
                continue;
            };
            let (ro, rd, d) = (pr.ray_v.origin, pr.ray_v.dir, pr.ray.dir);
            let vals = [
                ro.x, ro.y, ro.z, rd.x, rd.y, rd.z, pr.t0, pr.t1, pr.t_base, -d.x, -d.y, -d.z, all,
                pr.own0, pr.own1,
            ];
            for (row, val) in v.iter_mut().zip(vals) {
                row[l] = val;
            }
        }
        let f = |i: usize| _mm256_loadu_ps(v[i].as_ptr());
        let hit = f(12);
        if _mm256_movemask_ps(hit) == 0 {
            return None;
        }
        let dir = [f(3), f(4), f(5)];
        let zero = _mm256_setzero_ps();
        Some(Lanes {
            origin: [f(0), f(1), f(2)],
            dir,
            inv_dir: dir.map(|d| _mm256_div_ps(splat(1.0), d)),
            flat: dir.map(|d| _mm256_cmp_ps::<_CMP_EQ_OQ>(d, zero)),
            t0: f(6),
            t1: f(7),
            t_base: f(8),
            view: [f(9), f(10), f(11)],
            hit,
            own0: f(13),
            own1: f(14),
        })
    }

    /// Where the `live` lanes are against the occupancy grid (always
    /// visible without empty-space skipping).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn occupancy_at(
        &self,
        lanes: &Lanes,
        cells: &simd::Cells,
        live: F8,
        ta: F8,
        inv_dt: F8,
    ) -> Occupancy {
        let Some(occ) = self.occupancy else {
            return Occupancy::Visible { until: i64::MAX };
        };
        let m = self.minmax;
        let bs = m.block as f32;
        // Blocks are the window's; the rays are in the whole grid's frame.
        let off = self.grid.offset().map(|o| o as f32);
        let blocks = simd::blocks(cells, m.block, m.dims);
        let dist = blocks.map_index(|i| occ[i]);
        let zero = _mm256_setzero_ps();
        let visible = _mm256_and_ps(live, _mm256_cmp_ps::<_CMP_EQ_OQ>(dist, zero));
        // The L∞ ball of `dist − 1` blocks around an invisible block is
        // invisible, and a visible block is visible throughout: a ray stays
        // in either until it crosses one of the cube's faces.
        let reach = _mm256_max_ps(dist, splat(1.0));
        let mut t_exit = splat(f32::INFINITY);
        for (axis, &o) in off.iter().enumerate() {
            let b = blocks.coord[axis];
            let d = lanes.dir[axis];
            let face = _mm256_blendv_ps(
                _mm256_sub_ps(_mm256_add_ps(b, splat(1.0)), reach),
                _mm256_add_ps(b, reach),
                _mm256_cmp_ps::<_CMP_GT_OQ>(d, zero),
            );
            let t = _mm256_mul_ps(
                _mm256_sub_ps(
                    _mm256_add_ps(_mm256_mul_ps(face, splat(bs)), splat(o)),
                    lanes.origin[axis],
                ),
                lanes.inv_dir[axis],
            );
            let t = _mm256_blendv_ps(t, splat(f32::INFINITY), lanes.flat[axis]);
            t_exit = _mm256_min_ps(t_exit, t);
        }
        // The segment holding each lane's exit.
        let t_exit = _mm256_max_ps(t_exit, ta);
        let k = _mm256_floor_ps(_mm256_mul_ps(_mm256_sub_ps(t_exit, lanes.t_base), inv_dt));
        // Bounded by the rays' step counts where finite.
        let step = |v: f32| v.min(i32::MAX as f32) as i64;
        if _mm256_movemask_ps(visible) == 0 {
            // Every live ray is in invisible space: on to the first exit.
            let k = simd::to_array(_mm256_blendv_ps(splat(f32::INFINITY), k, live));
            Occupancy::Invisible {
                next: step(k.iter().fold(f32::INFINITY, |m, &v| m.min(v))),
            }
        } else {
            // Visible for as long as the last visible ray stays in its block.
            let k = simd::to_array(_mm256_blendv_ps(splat(f32::NEG_INFINITY), k, visible));
            Occupancy::Visible {
                until: step(k.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v))),
            }
        }
    }
}

/// What [`Ea::occupancy_at`] found for a packet's step.
enum Occupancy {
    /// Every live ray is in invisible space until step `next`.
    Invisible { next: i64 },
    /// Some live ray is in a visible block up to step `until`.
    Visible { until: i64 },
}

/// [`rescale_segment`] for the `short` lanes of premultiplied `[r, g, b, α]`
/// (segment length `len`, full step `dt`).
#[target_feature(enable = "avx2,fma")]
unsafe fn rescale_lanes(e: [F8; 4], len: F8, dt: f32, short: F8) -> [F8; 4] {
    let mut ch = e.map(|v| simd::to_array(v));
    let (len, short) = (simd::to_array(len), _mm256_movemask_ps(short));
    for l in 0..8 {
        if short & (1 << l) != 0 {
            let s = rescale_segment([ch[0][l], ch[1][l], ch[2][l], ch[3][l]], len[l], dt);
            for c in 0..4 {
                ch[c][l] = s[c];
            }
        }
    }
    ch.map(|v| _mm256_loadu_ps(v.as_ptr()))
}

/// Two-sided Blinn–Phong ([`Lighting::shade`]) in eight lanes: premultiplied
/// `rgb` of opacity `a`, interpolated gradient directions `n`, unit vectors
/// `view` towards the eye, and the half vectors of `light`'s directional
/// lights for these views.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn shade8(
    light: &Lighting,
    n: [F8; 3],
    view: [F8; 3],
    halves: &[[F8; 3]],
    rgb: [F8; 3],
    a: F8,
) -> [F8; 3] {
    let len = _mm256_sqrt_ps(_mm256_fmadd_ps(
        n[2],
        n[2],
        _mm256_fmadd_ps(n[1], n[1], _mm256_mul_ps(n[0], n[0])),
    ));
    let flat = _mm256_cmp_ps::<_CMP_LT_OQ>(len, splat(1e-3));
    let inv = _mm256_div_ps(splat(1.0), _mm256_max_ps(len, splat(1e-3)));
    let n = [
        _mm256_mul_ps(n[0], inv),
        _mm256_mul_ps(n[1], inv),
        _mm256_mul_ps(n[2], inv),
    ];
    let mut dif = [splat(light.ambient); 3];
    let mut spec = [_mm256_setzero_ps(); 3];
    let kd = splat(light.diffuse);
    let ks = splat(light.specular);
    if light.head_light {
        let nv_ = simd::abs_dot8(&n, &view);
        let sp = _mm256_mul_ps(ks, simd::pow_table(&light.pow, nv_));
        for ch in 0..3 {
            dif[ch] = _mm256_fmadd_ps(kd, nv_, dif[ch]);
            spec[ch] = _mm256_add_ps(spec[ch], sp);
        }
    }
    for (&(l, color), h) in light.lights.iter().zip(halves) {
        let dl = _mm256_mul_ps(kd, simd::abs_dot(&n, l.to_array()));
        let sp = _mm256_mul_ps(ks, simd::pow_table(&light.pow, simd::abs_dot8(&n, h)));
        for ch in 0..3 {
            dif[ch] = _mm256_fmadd_ps(dl, splat(color[ch]), dif[ch]);
            spec[ch] = _mm256_fmadd_ps(sp, splat(color[ch]), spec[ch]);
        }
    }
    let shade = |c: __m256, ch: usize| {
        let lit = _mm256_fmadd_ps(c, dif[ch], _mm256_mul_ps(a, spec[ch]));
        _mm256_blendv_ps(lit, c, flat)
    };
    [0, 1, 2].map(|ch| shade(rgb[ch], ch))
}
