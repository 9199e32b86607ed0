//! The slice fast path: views exactly around a volume axis.
//!
//! When every view's direction is perpendicular to a volume axis, the image
//! up is that axis and the pixel rows fall on its integer coordinates, every
//! ray lies in one plane of samples and the trilinear kernel reduces to the
//! bilinear one of that plane: the projector is block-diagonal, the same 2D
//! projector for every slice. It is built once as a sparse matrix (rows:
//! one per view and column, merged per voxel) and its transpose, and both
//! products run over all slices at once, the slices being the fastest axis
//! of the data (a dense row of `slices` values per voxel and per ray).
//!
//! The entries come from the same [`walk`](super::walk) and
//! [`cell_weights`](super::cell_weights) as the 3D projector, so the two
//! agree to rounding.

use super::{cell_weights, walk, Projector};
use crate::cancel::Cancel;
use crate::geometry::{Ray, V3};
use crate::{ensure_shape, ensure_value, Result};
use rayon::prelude::*;
use std::ops::Range;

/// A sparse matrix in compressed rows: row `r` holds `(index, weight)` at
/// `ptr[r] .. ptr[r + 1]`.
#[derive(Debug, Clone)]
struct Csr {
    ptr: Vec<usize>,
    index: Vec<u32>,
    weight: Vec<f32>,
    /// Number of columns (the range of `index`).
    columns: usize,
}

impl Csr {
    /// The transpose (counting sort: stable, so each row's entries stay in
    /// ascending index order).
    fn transpose(&self) -> Csr {
        let columns = self.columns;
        let mut ptr = vec![0usize; columns + 1];
        for &c in &self.index {
            ptr[c as usize + 1] += 1;
        }
        for c in 0..columns {
            ptr[c + 1] += ptr[c];
        }
        let mut fill = ptr.clone();
        let mut index = vec![0u32; self.index.len()];
        let mut weight = vec![0.0f32; self.index.len()];
        for r in 0..self.ptr.len() - 1 {
            for e in self.ptr[r]..self.ptr[r + 1] {
                let c = self.index[e] as usize;
                index[fill[c]] = r as u32;
                weight[fill[c]] = self.weight[e];
                fill[c] += 1;
            }
        }
        Csr {
            ptr,
            index,
            weight,
            columns: self.ptr.len() - 1,
        }
    }

    /// `out[r] = Σ w · x[index]` where every row of `x` and `out` is a dense
    /// vector of `n` values (the slices).
    ///
    /// Tasks take blocks of [`BLOCK`] slices, so that the part of `x` a
    /// task reads (every voxel's block, 1 MiB for a 128² plane) stays in the
    /// core's cache while the matrix streams past; unblocked, every entry
    /// would fetch a whole `n`-value row from the shared cache.
    fn product(&self, x: &[f32], n: usize, out: &mut [f32], cancel: &Cancel) -> Result<()> {
        let rows = self.ptr.len() - 1;
        let blocks: Vec<(usize, usize)> = (0..n)
            .step_by(BLOCK)
            .map(|s0| (s0, (s0 + BLOCK).min(n)))
            .collect();
        // Each task writes its own block (columns s0 .. s1) of every row.
        let dst = SharedOut(out.as_mut_ptr(), out.len());
        blocks.par_iter().try_for_each(|&(s0, s1)| {
            cancel.check()?;
            SCRATCH.with_borrow_mut(|(packed, part)| {
                // The block of every voxel, packed: rows of x are n apart,
                // which for n a power of two would map the block's lines
                // to a few cache sets only.
                let width = s1 - s0;
                packed.clear();
                for row in x.chunks_exact(n) {
                    packed.extend_from_slice(&row[s0..s1]);
                }
                part.clear();
                part.resize(rows * width, 0.0);
                block_product(self, packed, width, part);
                for (r, p) in part.chunks_exact(width).enumerate() {
                    // SAFETY: r·n + s0 + width ≤ out.len(), and no other
                    // task writes columns s0 .. s1.
                    unsafe { dst.write(r * n + s0, p) };
                }
            });
            Ok(())
        })
    }
}

thread_local! {
    /// Per-thread buffers of [`Csr::product`] (packed block, result block),
    /// kept between calls: fresh ones would cost page faults every call.
    static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = const {
        std::cell::RefCell::new((Vec::new(), Vec::new()))
    };
}

/// The output of [`Csr::product`], shared by tasks that write disjoint parts.
struct SharedOut(*mut f32, usize);

// SAFETY: tasks write disjoint ranges only (see `Csr::product`).
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// Copy `values` to `at ..`. Safety: in bounds, and no other thread
    /// touches that range meanwhile.
    unsafe fn write(&self, at: usize, values: &[f32]) {
        assert!(at + values.len() <= self.1);
        std::ptr::copy_nonoverlapping(values.as_ptr(), self.0.add(at), values.len());
    }
}

/// Slices per task of [`Csr::product`].
const BLOCK: usize = 16;

/// One block of [`Csr::product`]: `x` and `part` have rows of `width`
/// values. Where the CPU has them, full blocks run in one sixteen-lane
/// (AVX-512F) or two eight-lane (AVX2 + FMA) multiply–adds per entry (equal
/// to the portable path up to rounding; measured 10–20 % faster with
/// AVX-512 than with AVX2 on this project's machine).
fn block_product(m: &Csr, x: &[f32], width: usize, part: &mut [f32]) {
    #[inline(always)]
    fn plain(m: &Csr, x: &[f32], width: usize, part: &mut [f32]) {
        if width == BLOCK {
            // Fixed width: the accumulator lives in registers.
            for (r, o) in part.chunks_exact_mut(BLOCK).enumerate() {
                let mut acc = [0.0f32; BLOCK];
                for e in m.ptr[r]..m.ptr[r + 1] {
                    let w = m.weight[e];
                    let src = &x[m.index[e] as usize * BLOCK..][..BLOCK];
                    for k in 0..BLOCK {
                        acc[k] += w * src[k];
                    }
                }
                o.copy_from_slice(&acc);
            }
        } else {
            for (r, o) in part.chunks_exact_mut(width).enumerate() {
                for e in m.ptr[r]..m.ptr[r + 1] {
                    let w = m.weight[e];
                    let src = &x[m.index[e] as usize * width..][..width];
                    for (a, &v) in o.iter_mut().zip(src) {
                        *a += w * v;
                    }
                }
            }
        }
    }
    #[cfg(fieldray_x86)]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn wide(m: &Csr, x: &[f32], width: usize, part: &mut [f32]) {
            use std::arch::x86_64::*;
            if width != BLOCK {
                return plain(m, x, width, part);
            }
            const L: usize = BLOCK / 8;
            for (r, o) in part.chunks_exact_mut(BLOCK).enumerate() {
                // Two accumulator sets, even and odd entries: one set alone
                // would wait on the multiply–add latency every entry.
                let (mut a, mut b) = ([_mm256_setzero_ps(); L], [_mm256_setzero_ps(); L]);
                let (e0, e1) = (m.ptr[r], m.ptr[r + 1]);
                let at = |e: usize| {
                    let w = _mm256_set1_ps(*m.weight.get_unchecked(e));
                    (
                        w,
                        x.as_ptr().add(*m.index.get_unchecked(e) as usize * BLOCK),
                    )
                };
                let mut e = e0;
                while e + 1 < e1 {
                    let ((wa, pa), (wb, pb)) = (at(e), at(e + 1));
                    for (k, (a, b)) in a.iter_mut().zip(&mut b).enumerate() {
                        *a = _mm256_fmadd_ps(wa, _mm256_loadu_ps(pa.add(8 * k)), *a);
                        *b = _mm256_fmadd_ps(wb, _mm256_loadu_ps(pb.add(8 * k)), *b);
                    }
                    e += 2;
                }
                if e < e1 {
                    let (wa, pa) = at(e);
                    for (k, a) in a.iter_mut().enumerate() {
                        *a = _mm256_fmadd_ps(wa, _mm256_loadu_ps(pa.add(8 * k)), *a);
                    }
                }
                for (k, (a, b)) in a.iter().zip(&b).enumerate() {
                    _mm256_storeu_ps(o.as_mut_ptr().add(8 * k), _mm256_add_ps(*a, *b));
                }
            }
        }
        #[target_feature(enable = "avx512f")]
        unsafe fn wide16(m: &Csr, x: &[f32], part: &mut [f32]) {
            use std::arch::x86_64::*;
            for (r, o) in part.chunks_exact_mut(BLOCK).enumerate() {
                let (mut a, mut b) = (_mm512_setzero_ps(), _mm512_setzero_ps());
                let (e0, e1) = (m.ptr[r], m.ptr[r + 1]);
                let at = |e: usize| {
                    let w = _mm512_set1_ps(*m.weight.get_unchecked(e));
                    let p = x.as_ptr().add(*m.index.get_unchecked(e) as usize * BLOCK);
                    (w, _mm512_loadu_ps(p))
                };
                let mut e = e0;
                while e + 1 < e1 {
                    let ((wa, va), (wb, vb)) = (at(e), at(e + 1));
                    a = _mm512_fmadd_ps(wa, va, a);
                    b = _mm512_fmadd_ps(wb, vb, b);
                    e += 2;
                }
                if e < e1 {
                    let (wa, va) = at(e);
                    a = _mm512_fmadd_ps(wa, va, a);
                }
                _mm512_storeu_ps(o.as_mut_ptr(), _mm512_add_ps(a, b));
            }
        }
        if width == BLOCK && BLOCK == 16 && crate::cpu::avx512f() {
            // SAFETY: the CPU has AVX-512F (checked at run time).
            return unsafe { wide16(m, x, part) };
        }
        if crate::cpu::avx2() {
            // SAFETY: the CPU has AVX2 and FMA (checked at run time).
            return unsafe { wide(m, x, width, part) };
        }
    }
    plain(m, x, width, part)
}

/// The projector of a set of views exactly around one volume axis, as one
/// 2D projector applied to every slice.
#[derive(Debug, Clone)]
pub struct SliceProjector {
    /// The slice axis (0 = x, 1 = y, 2 = z).
    axis: usize,
    /// Samples along the slice axis.
    slices: usize,
    /// Samples in a slice: along the lower and the higher of the other axes.
    plane: [usize; 2],
    views: usize,
    /// Detector pixels per view: image columns, or rows if `!along_rows`.
    columns: usize,
    /// Whether the image rows lie on the slices (else the columns do).
    along_rows: bool,
    /// The slice of each image row (or column; `None`: outside the volume).
    rows: Vec<Option<usize>>,
    /// Slices that some image line sees.
    observed: Vec<bool>,
    /// Rays (view-major, then column) × plane voxels, and its transpose.
    by_ray: Csr,
    by_voxel: Csr,
}

impl SliceProjector {
    /// The slice form of `p`, or `None` where its views are not exactly
    /// around one volume axis with the image rows on the slices.
    pub fn new(p: &Projector) -> Option<Self> {
        (0..3).find_map(|a| Self::around(p, a, None))
    }

    /// The slice form about volume axis `a` (0 = x, 1 = y, 2 = z), with
    /// the image rows (`along_rows`) or columns on its slices, or either;
    /// `Ok(None)` where the views do not have that form, an error naming
    /// `axis` where `a` is not a volume axis.
    pub fn about(p: &Projector, a: usize, along_rows: Option<bool>) -> Result<Option<Self>> {
        ensure_value!(a < 3, "axis", "0 (x), 1 (y) or 2 (z)", a);
        Ok(Self::around(p, a, along_rows))
    }

    /// [`about`](Self::about) for a valid axis `a < 3`.
    fn around(p: &Projector, a: usize, along_rows: Option<bool>) -> Option<Self> {
        if p.distance.is_some() || p.dims != p.whole {
            return None; // perspective rays leave the planes; sub-volumes: not here
        }
        // The image axis along the volume axis: up (rows lie on slices) or
        // right (columns do).
        for along_rows in along_rows.map_or(vec![true, false], |r| vec![r]) {
            let axis_of = |f: &super::Frame| if along_rows { f.up } else { f.right };
            let sign = axis_of(&p.frames[0]).to_array()[a].signum();
            let around = p.frames.iter().all(|f| {
                f.d.to_array()[a] == 0.0 && (axis_of(f).to_array()[a] - sign).abs() < 1e-6
            });
            if around {
                return Self::build(p, a, along_rows, sign);
            }
        }
        None
    }

    fn build(p: &Projector, a: usize, along_rows: bool, sign: f32) -> Option<Self> {
        let [h, w] = p.image;
        let n_a = p.dims[a];
        let c_a = (n_a - 1) as f32 / 2.0;
        // Image lines along the slice axis and their offsets from the centre.
        let (n_lines, n_det) = if along_rows { (h, w) } else { (w, h) };
        let offset = |i: usize, n: usize| (i as f32 - (n as f32 - 1.0) / 2.0) * p.pixel;
        let mut rows = Vec::with_capacity(n_lines);
        for i in 0..n_lines {
            // Rows count downwards from the top (up), columns rightwards.
            let y = if along_rows {
                -offset(i, h)
            } else {
                offset(i, w)
            };
            let s = c_a + sign * y;
            if (s - s.round()).abs() > 1e-3 {
                return None;
            }
            let s = s.round();
            rows.push((s >= 0.0 && s <= (n_a - 1) as f32).then_some(s as usize));
        }
        let mut observed = vec![false; n_a];
        for s in rows.iter().flatten() {
            observed[*s] = true;
        }
        let (pa, qa) = match a {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let plane = [p.dims[pa], p.dims[qa]];
        let pick = |v: V3| {
            let v = v.to_array();
            V3::new(v[pa], v[qa], 0.0)
        };
        let centre = pick(p.centre());
        // A 2D walk is the 3D one in a grid of two planes, in plane 0.
        let grid = [plane[0], plane[1], 2];
        let rays: Vec<Vec<(u32, f32)>> = p
            .frames
            .par_iter()
            .flat_map_iter(|f| {
                // The detector axis: right for rows along the slices, up
                // (rows counting down) for columns.
                let (across, d) = (pick(if along_rows { f.right } else { f.up }), pick(f.d));
                (0..n_det).map(move |i| {
                    let x = if along_rows {
                        offset(i, w)
                    } else {
                        -offset(i, h)
                    };
                    let ray = Ray {
                        origin: centre + across * x,
                        dir: d,
                    };
                    let mut entries = Vec::new();
                    let box2 = crate::geometry::Aabb {
                        lo: V3::new(0.0, 0.0, 0.0),
                        hi: V3::new((plane[0] - 1) as f32, (plane[1] - 1) as f32, 1.0),
                    };
                    if let Some(span) = Projector::span(&ray, &box2) {
                        walk(&ray, grid, [0; 3], [false; 3], span, (0, 0), |b, e, l| {
                            let wts = cell_weights(e, d.to_array(), l);
                            let corner = [b, b + 1, b + plane[0], b + plane[0] + 1];
                            for (n, &c) in corner.iter().enumerate() {
                                entries.push((c as u32, wts[n]));
                            }
                        });
                    }
                    merge(entries)
                })
            })
            .collect();
        let mut ptr = Vec::with_capacity(rays.len() + 1);
        ptr.push(0);
        for r in &rays {
            ptr.push(ptr.last().unwrap() + r.len());
        }
        let by_ray = Csr {
            ptr,
            index: rays.iter().flatten().map(|e| e.0).collect(),
            weight: rays.iter().flatten().map(|e| e.1).collect(),
            columns: plane[0] * plane[1],
        };
        let by_voxel = by_ray.transpose();
        Some(Self {
            axis: a,
            slices: n_a,
            plane,
            views: p.frames.len(),
            columns: n_det,
            along_rows,
            rows,
            observed,
            by_ray,
            by_voxel,
        })
    }

    /// The slice axis: 0 = x, 1 = y, 2 = z.
    pub fn axis(&self) -> usize {
        self.axis
    }

    /// Whether the image rows lie on the slices (else the columns do).
    pub fn along_rows(&self) -> bool {
        self.along_rows
    }

    /// The slice each image row (or column, see [`Self::along_rows`]) lies
    /// on (`None` where outside the volume).
    pub fn lines(&self) -> &[Option<usize>] {
        &self.rows
    }

    /// Stored matrix entries (of one of the two directions).
    pub fn entries(&self) -> usize {
        self.by_ray.index.len()
    }

    /// `(λ, bound)` for the 2D block of one slice, which every observed
    /// slice shares (so they hold for the whole operator): `λ` estimates
    /// `λ_max(AᵀA)` by `iterations` power iterations from the constant
    /// slice, `bound = max(A1) · max(Aᵀ1) ≥ λ_max(AᵀA)`.
    pub fn normal_estimate(&self, iterations: usize, cancel: &Cancel) -> Result<(f64, f64)> {
        let ones = vec![1.0f32; self.plane[0] * self.plane[1]];
        let mut image = vec![0.0f32; self.views * self.columns];
        self.by_ray.product(&ones, 1, &mut image, cancel)?;
        let a1 = image.iter().fold(0.0f32, |m, &v| m.max(v));
        let mut back = vec![0.0f32; ones.len()];
        self.by_voxel
            .product(&vec![1.0f32; image.len()], 1, &mut back, cancel)?;
        let at1 = back.iter().fold(0.0f32, |m, &v| m.max(v));
        let norm = |v: &[f32]| {
            v.iter()
                .map(|&a| (a as f64) * (a as f64))
                .sum::<f64>()
                .sqrt()
        };
        let (mut x, mut lam) = (ones, 0.0f64);
        for _ in 0..iterations {
            self.by_ray.product(&x, 1, &mut image, cancel)?;
            self.by_voxel.product(&image, 1, &mut back, cancel)?;
            lam = norm(&back) / norm(&x).max(1e-30);
            let top = back.iter().fold(0.0f32, |m, &v| m.max(v.abs())).max(1e-30);
            for (a, &b) in x.iter_mut().zip(&back) {
                *a = b / top;
            }
        }
        Ok((lam, a1 as f64 * at1 as f64))
    }

    /// `M v` into `out`, with `v` in slice layout (plane voxel-major, the
    /// slice fastest: `[q][p][s]`) and `out` as `[view][detector
    /// pixel][slice]`, the detector pixels being the image columns (or
    /// rows); every value is written, slices that no image line sees are zero.
    pub fn forward_into(&self, v: &[f32], out: &mut [f32], cancel: &Cancel) -> Result<()> {
        self.apply(&self.by_ray, ("x", v), out, (0..self.slices, 1), cancel)
    }

    /// [`Self::forward_into`] for the slices `range` only (arrays as wide
    /// as the range in the slice axis): one rank's slices when the slice
    /// path is split over ranks (the slices are independent). With
    /// `channels` values per voxel (the slice axis `[slice][channel]`,
    /// `channels` times as wide) every matrix entry serves all channels.
    pub fn forward_range(
        &self,
        v: &[f32],
        out: &mut [f32],
        range: Range<usize>,
        channels: usize,
        cancel: &Cancel,
    ) -> Result<()> {
        self.apply(&self.by_ray, ("x", v), out, (range, channels), cancel)
    }

    /// [`Self::adjoint_into`] for the slices `range` (and `channels`) only.
    pub fn adjoint_range(
        &self,
        b: &[f32],
        out: &mut [f32],
        range: Range<usize>,
        channels: usize,
        cancel: &Cancel,
    ) -> Result<()> {
        self.apply(&self.by_voxel, ("b", b), out, (range, channels), cancel)
    }

    /// `Mᵀ b` into `out`, with `b` laid out as [`Self::forward_into`]'s
    /// result and `out` in slice layout. Unobserved slices of `b` are ignored
    /// (the operator is block-diagonal by slice, so zeroing them in the
    /// result is the transpose of zeroing them in the forward's).
    pub fn adjoint_into(&self, b: &[f32], out: &mut [f32], cancel: &Cancel) -> Result<()> {
        self.apply(&self.by_voxel, ("b", b), out, (0..self.slices, 1), cancel)
    }

    /// `out = m · input` over the slices `range` of `channels` channels,
    /// unobserved slices zeroed.
    fn apply(
        &self,
        m: &Csr,
        (name, input): (&'static str, &[f32]),
        out: &mut [f32],
        (range, channels): (Range<usize>, usize),
        cancel: &Cancel,
    ) -> Result<()> {
        ensure_value!(
            range.start < range.end && range.end <= self.slices,
            "slices",
            format!("a range of slices in 0..{}", self.slices),
            format!("{range:?}")
        );
        ensure_value!(
            (1..=super::MAX_CHANNELS).contains(&channels),
            "channels",
            format!("1 to {} values per voxel", super::MAX_CHANNELS),
            channels
        );
        let n = range.len() * channels;
        let (rows, cols) = (m.ptr.len() - 1, m.columns);
        ensure_shape!(
            input.len() == cols * n,
            name,
            format!("{} values", cols * n),
            input.len()
        );
        ensure_shape!(
            out.len() == rows * n,
            "out",
            format!("{} values", rows * n),
            out.len()
        );
        m.product(input, n, out, cancel)?;
        let observed: Vec<bool> = self.observed[range]
            .iter()
            .flat_map(|&o| std::iter::repeat_n(o, channels))
            .collect();
        self.mask(out, &observed);
        Ok(())
    }

    /// Zero the unobserved slices of every row (`observed`: per slice of
    /// the rows' width).
    fn mask(&self, rows: &mut [f32], observed: &[bool]) {
        if observed.iter().all(|&o| o) {
            return;
        }
        for row in rows.chunks_mut(observed.len()) {
            for (o, &seen) in row.iter_mut().zip(observed) {
                if !seen {
                    *o = 0.0;
                }
            }
        }
    }
}

/// Sum the weights of equal indices, in ascending index order.
fn merge(mut entries: Vec<(u32, f32)>) -> Vec<(u32, f32)> {
    entries.sort_by_key(|e| e.0);
    let mut out: Vec<(u32, f32)> = Vec::with_capacity(entries.len() / 2 + 1);
    for (c, w) in entries {
        match out.last_mut() {
            Some(last) if last.0 == c => last.1 += w,
            _ => out.push((c, w)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tomo::View;

    #[test]
    fn about_names_an_axis_that_is_not_a_volume_axis() {
        // Views around z with the image up along z: the rows lie on z slices.
        let views: Vec<View> = (0..4)
            .map(|k| {
                let t = k as f32 * 0.7;
                View {
                    direction: [t.cos(), t.sin(), 0.0],
                    up: [0.0, 0.0, 1.0],
                }
            })
            .collect();
        let p = Projector::new([8, 8, 8], &views, [8, 8], 1.0).unwrap();
        let s = SliceProjector::about(&p, 2, None).unwrap().unwrap();
        assert_eq!((s.axis(), s.along_rows()), (2, true));
        assert!(SliceProjector::about(&p, 2, Some(false)).unwrap().is_none());
        assert!(SliceProjector::about(&p, 0, None).unwrap().is_none());
        for a in [3, 4, usize::MAX] {
            let e = SliceProjector::about(&p, a, None).err().unwrap();
            assert_eq!(e.arg(), Some("axis"), "{e}");
            assert!(e.to_string().contains(&format!("got {a}")), "{e}");
        }
    }
}
