//! The data model: a scalar field sampled on a uniform grid.
//!
//! A volume is stored C-ordered and indexed `[z, y, x]` (x fastest). Voxel
//! `(i, j, k)` sits at `origin + (i·sx, j·sy, k·sz)` (cell-vertex convention),
//! so `nx` samples span `(nx − 1)·sx`.

use crate::geometry::{Aabb, V3};
use crate::{ensure_shape, ensure_value, Result};

/// Element types a volume may hold without conversion.
pub trait Scalar: Copy + Send + Sync + 'static {
    const NAME: &'static str;
    /// Bits per sample (8, 16 or 32 for `f32`): how SIMD code gathers them.
    const BITS: u32;
    fn to_f32(self) -> f32;
}

impl Scalar for u8 {
    const NAME: &'static str = "uint8";
    const BITS: u32 = 8;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
}
impl Scalar for u16 {
    const NAME: &'static str = "uint16";
    const BITS: u32 = 16;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
}
impl Scalar for f32 {
    const NAME: &'static str = "float32";
    const BITS: u32 = 32;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
}

/// A borrowed view of a volume: no copy of the samples.
///
/// A grid may be a *window* of a larger one ([`Grid::within`]: one rank's
/// bricks under sort-first rendering): its voxel coordinates are then the
/// whole grid's, and only the indexing subtracts the window's offset, so a
/// sample at a position is computed from the same numbers, bit for bit, as
/// in the whole grid.
#[derive(Debug, Clone, Copy)]
pub struct Grid<'a, T: Scalar> {
    data: &'a [T],
    /// Number of samples along (x, y, z).
    dims: [usize; 3],
    spacing: V3,
    origin: V3,
    /// The window's first sample in the whole grid (0 for a whole grid).
    offset: [usize; 3],
    /// The whole grid's origin (its voxel coordinates' frame) and samples.
    frame: V3,
    whole: [usize; 3],
}

impl<'a, T: Scalar> Grid<'a, T> {
    /// `dims` = samples along (x, y, z); `data.len()` must be their product.
    pub fn new(
        data: &'a [T],
        dims: [usize; 3],
        spacing: [f32; 3],
        origin: [f32; 3],
    ) -> Result<Self> {
        ensure_shape!(
            dims.iter().all(|&n| n >= 2),
            "volume",
            "at least 2 samples along every axis",
            format!("{} x {} x {} (z, y, x)", dims[2], dims[1], dims[0])
        );
        let n = dims[0]
            .checked_mul(dims[1])
            .and_then(|v| v.checked_mul(dims[2]));
        ensure_shape!(
            n == Some(data.len()),
            "volume",
            format!("{} samples", dims.iter().product::<usize>()),
            data.len()
        );
        ensure_value!(
            spacing.iter().all(|s| s.is_finite() && *s > 0.0),
            "spacing",
            "three finite positive numbers",
            format!("{spacing:?}")
        );
        ensure_value!(
            origin.iter().all(|s| s.is_finite()),
            "origin",
            "three finite numbers",
            format!("{origin:?}")
        );
        Ok(Self {
            data,
            dims,
            spacing: V3::from_array(spacing),
            origin: V3::from_array(origin),
            offset: [0; 3],
            frame: V3::from_array(origin),
            whole: dims,
        })
    }

    /// This grid as the window of a whole grid of `whole` samples at
    /// `origin` (the same spacing) that it is a block of.
    pub fn within(self, origin: [f32; 3], whole: [usize; 3]) -> Result<Self> {
        let frame = V3::from_array(origin);
        let off = (self.origin - frame).div_elem(self.spacing).to_array();
        let mut offset = [0usize; 3];
        for a in 0..3 {
            let o = off[a].round();
            ensure_value!(
                frame.to_array()[a].is_finite()
                    && o >= 0.0
                    && (off[a] - o).abs() <= 1e-3
                    && o as usize + self.dims[a] <= whole[a],
                "domain",
                "the whole volume this one is a block of (same spacing, this volume's \
                 origin on its grid, this volume inside it)",
                format!("origin {origin:?}, dims {whole:?} (x, y, z)")
            );
            offset[a] = o as usize;
        }
        Ok(Self {
            offset,
            frame,
            whole,
            ..self
        })
    }

    /// The window's first sample in the whole grid (see [`Grid::within`]).
    pub fn offset(&self) -> [usize; 3] {
        self.offset
    }

    /// Samples of the whole grid along (x, y, z) (this grid's, unless it is
    /// a window).
    pub fn whole_dims(&self) -> [usize; 3] {
        self.whole
    }

    /// Whether this grid is a window of a larger one.
    pub fn is_window(&self) -> bool {
        self.whole != self.dims
    }

    /// The whole grid's world-space bounding box (this grid's, unless it is
    /// a window).
    pub fn whole_bounds(&self) -> Aabb {
        let ext = self.whole.map(|n| (n - 1) as f32);
        Aabb {
            lo: self.frame,
            hi: self.frame + V3::from_array(ext).mul_elem(self.spacing),
        }
    }

    /// Voxel coordinates of the whole grid → this window's (approximate:
    /// for traversals of its blocks, never for samples).
    #[inline(always)]
    pub fn local(&self, u: V3) -> V3 {
        u - V3::from_array(self.offset.map(|o| o as f32))
    }

    /// A 64-bit hash of the samples' bytes, for cache keys that must notice
    /// any change of the contents (the one-shot render cache): chunks of
    /// 1 MiB hashed in parallel, four independent multiply–xorshift lanes
    /// each, combined in order. Runs at memory speed.
    pub fn fingerprint(&self) -> u64 {
        // SAFETY: `Scalar` is implemented only for u8, u16 and f32, plain
        // data without padding, so the samples may be read as bytes.
        let bytes = unsafe {
            std::slice::from_raw_parts(
                self.data.as_ptr() as *const u8,
                std::mem::size_of_val(self.data),
            )
        };
        fingerprint(bytes)
    }

    pub fn data(&self) -> &'a [T] {
        self.data
    }
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    pub fn spacing(&self) -> V3 {
        self.spacing
    }
    pub fn origin(&self) -> V3 {
        self.origin
    }
    /// Smallest spacing: the unit of "voxels" in render parameters.
    pub fn min_spacing(&self) -> f32 {
        self.spacing.x.min(self.spacing.y).min(self.spacing.z)
    }
    /// World-space bounding box of the samples. (For a window, the box
    /// computed from the whole grid's numbers, so its faces on the whole
    /// grid's faces are those faces exactly.)
    pub fn bounds(&self) -> Aabb {
        let [i0, j0, k0] = self.offset.map(|o| o as f32);
        let [nx, ny, nz] = self.dims.map(|n| (n - 1) as f32);
        let sp = self.spacing;
        if !self.is_window() {
            return Aabb {
                lo: self.origin,
                hi: self.origin + V3::new(nx, ny, nz).mul_elem(sp),
            };
        }
        Aabb {
            lo: self.frame + V3::new(i0, j0, k0).mul_elem(sp),
            hi: self.frame + V3::new(i0 + nx, j0 + ny, k0 + nz).mul_elem(sp),
        }
    }

    /// World position → continuous voxel coordinates.
    #[inline]
    pub fn to_voxel(&self, p: V3) -> V3 {
        (p - self.frame).div_elem(self.spacing)
    }

    #[inline(always)]
    pub fn at(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[(k * self.dims[1] + j) * self.dims[0] + i].to_f32()
    }

    /// Trilinear interpolation at continuous voxel coordinates `u`, clamped to
    /// the grid (so samples on the boundary faces are exact).
    #[inline(always)]
    pub fn trilinear(&self, u: V3) -> f32 {
        let (b, a) = self.cell(u.x, u.y, u.z);
        self.interpolate(b, a)
    }

    /// Ask the cache for the corners of the cell at `u` (a hint, no effect
    /// on results): the ray caster requests samples a few steps ahead.
    #[inline(always)]
    pub fn prefetch(&self, u: V3) {
        let (b, _) = self.cell(u.x, u.y, u.z);
        prefetch_cell(self.data, b, self.dims);
    }

    /// Four trilinear samples at once (lanes = samples): index and weight
    /// arithmetic runs in SIMD lanes, only the corner loads are scalar.
    #[inline(always)]
    pub fn trilinear4(&self, ux: [f32; 4], uy: [f32; 4], uz: [f32; 4]) -> [f32; 4] {
        let mut out = [0.0f32; 4];
        let mut cells = [(0usize, [0.0f32; 3]); 4];
        for l in 0..4 {
            cells[l] = self.cell(ux[l], uy[l], uz[l]);
        }
        for l in 0..4 {
            out[l] = self.interpolate(cells[l].0, cells[l].1);
        }
        out
    }

    #[inline(always)]
    fn cell(&self, ux: f32, uy: f32, uz: f32) -> (usize, [f32; 3]) {
        cell_in(self.dims, self.offset, ux, uy, uz)
    }

    #[inline(always)]
    fn interpolate(&self, b: usize, a: [f32; 3]) -> f32 {
        // SAFETY: `Grid::new` checked data.len() against dims; `b` is from `cell`.
        unsafe { interpolate_cell(self.data, self.dims, b, a) }
    }

    /// Smallest and largest sample value.
    pub fn min_max(&self) -> (f32, f32) {
        self.data
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
                let v = v.to_f32();
                (lo.min(v), hi.max(v))
            })
    }
}

/// Prefetch the rows holding the corners of the cell whose first corner is
/// `data[b]` (in bounds by [`cell_at`]'s guarantee).
#[inline(always)]
pub fn prefetch_cell<E>(data: &[E], b: usize, dims: [usize; 3]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let (sy, sz) = (dims[0], dims[0] * dims[1]);
        for o in [0, sy, sz, sz + sy] {
            // SAFETY: b + o is within the slice (the cell's corners are), and
            // a prefetch never faults.
            unsafe { _mm_prefetch(data.as_ptr().add(b + o) as *const i8, _MM_HINT_T0) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (data, b, dims);
}

/// Trilinear interpolation in the cell located by [`cell_at`] (first corner
/// `data[b]`, fractions `a`) of samples `data` on a grid of `dims`.
///
/// # Safety
/// `data` holds `dims[0] · dims[1] · dims[2]` samples and `b` comes from
/// [`cell_at`] for the same `dims`: then i ≤ nx − 2, j ≤ ny − 2, k ≤ nz − 2,
/// so the farthest corner `b + nx·ny + nx + 1` is in bounds.
#[inline(always)]
pub(crate) unsafe fn interpolate_cell<E: Scalar>(
    data: &[E],
    dims: [usize; 3],
    b: usize,
    a: [f32; 3],
) -> f32 {
    let [nx, ny, _] = dims;
    let (sy, sz) = (nx, nx * ny);
    debug_assert!(b + sz + sy + 1 < data.len());
    let at = |o: usize| data.get_unchecked(b + o).to_f32();
    let c00 = at(0) + a[0] * (at(1) - at(0));
    let c10 = at(sy) + a[0] * (at(sy + 1) - at(sy));
    let c01 = at(sz) + a[0] * (at(sz + 1) - at(sz));
    let c11 = at(sz + sy) + a[0] * (at(sz + sy + 1) - at(sz + sy));
    let c0 = c00 + a[1] * (c10 - c00);
    let c1 = c01 + a[1] * (c11 - c01);
    c0 + a[2] * (c1 - c0)
}

/// For continuous voxel coordinates, clamped to a grid of `dims` samples:
/// the linear index of the enclosing cell's first corner and the fractions
/// within the cell. The cell is at most `n − 2` along each axis, so all its
/// corners are in bounds.
#[inline(always)]
#[allow(clippy::manual_clamp)] // NaN-safe on purpose: max/min return the number
pub fn cell_at(dims: [usize; 3], ux: f32, uy: f32, uz: f32) -> (usize, [f32; 3]) {
    cell_in(dims, [0; 3], ux, uy, uz)
}

/// [`cell_at`] for a window of `dims` samples from `off` of a larger grid,
/// at the larger grid's voxel coordinates: the cell and fractions are found
/// there (the same numbers as in the whole grid), the index in the window.
#[inline(always)]
#[allow(clippy::manual_clamp)] // NaN-safe on purpose: max/min return the number
pub fn cell_in(dims: [usize; 3], off: [usize; 3], ux: f32, uy: f32, uz: f32) -> (usize, [f32; 3]) {
    let [nx, ny, nz] = dims;
    let [ox, oy, oz] = off;
    // NaN-safe clamp (`max`/`min` return the number), so the conversions
    // below always see a finite value in [o, o + n − 1].
    let fx = ux.max(ox as f32).min((ox + nx - 1) as f32);
    let fy = uy.max(oy as f32).min((oy + ny - 1) as f32);
    let fz = uz.max(oz as f32).min((oz + nz - 1) as f32);
    // SAFETY: finite and within [0, o + n − 1] < i32::MAX (dims fit in memory).
    let (i, j, k) = unsafe {
        (
            fx.to_int_unchecked::<i32>().min((ox + nx) as i32 - 2),
            fy.to_int_unchecked::<i32>().min((oy + ny) as i32 - 2),
            fz.to_int_unchecked::<i32>().min((oz + nz) as i32 - 2),
        )
    };
    let (li, lj, lk) = (i as usize - ox, j as usize - oy, k as usize - oz);
    let b = (lk * ny + lj) * nx + li;
    (b, [fx - i as f32, fy - j as f32, fz - k as f32])
}

/// See [`Grid::fingerprint`].
pub fn fingerprint(bytes: &[u8]) -> u64 {
    use rayon::prelude::*;
    const K: u64 = 0x9E37_79B9_7F4A_7C15;
    let mix = |h: u64, w: u64| (h ^ w).wrapping_mul(K).rotate_left(29);
    let chunk = |c: &[u8]| -> u64 {
        let mut lanes = [1u64, 2, 3, 4];
        let mut words = c.chunks_exact(32);
        for block in &mut words {
            for (l, w) in lanes.iter_mut().zip(block.chunks_exact(8)) {
                *l = mix(*l, u64::from_le_bytes(w.try_into().unwrap_or([0; 8])));
            }
        }
        let mut h = lanes.iter().fold(c.len() as u64, |h, &l| mix(h, l));
        for &b in words.remainder() {
            h = mix(h, b as u64);
        }
        h
    };
    bytes
        .par_chunks(1 << 20)
        .map(chunk)
        .collect::<Vec<u64>>()
        .into_iter()
        .fold(bytes.len() as u64, mix)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_samples_bit_for_bit_as_the_whole_grid() {
        let dims = [13, 11, 9];
        let data: Vec<f32> = (0..dims.iter().product::<usize>())
            .map(|i| ((i * 7919) % 1013) as f32 * 0.37)
            .collect();
        let (sp, org) = ([0.7, 1.3, 0.9], [-2.0, 5.5, 1.25]);
        let whole = Grid::new(&data, dims, sp, org).unwrap();
        let (off, wd) = ([3, 2, 4], [7, 6, 4]);
        let block: Vec<f32> = (0..wd[2])
            .flat_map(|k| (0..wd[1]).flat_map(move |j| (0..wd[0]).map(move |i| (i, j, k))))
            .map(|(i, j, k)| whole.at(off[0] + i, off[1] + j, off[2] + k))
            .collect();
        let wo = [0, 1, 2].map(|a| org[a] + off[a] as f32 * sp[a]);
        let win = Grid::new(&block, wd, sp, wo)
            .unwrap()
            .within(org, dims)
            .unwrap();
        assert_eq!(win.offset(), off);
        let mut rng = crate::rng::Stream::new(5, 1);
        for _ in 0..2000 {
            let u = V3::new(
                off[0] as f32 + rng.next_f32() * (wd[0] - 1) as f32,
                off[1] as f32 + rng.next_f32() * (wd[1] - 1) as f32,
                off[2] as f32 + rng.next_f32() * (wd[2] - 1) as f32,
            );
            assert_eq!(
                whole.trilinear(u).to_bits(),
                win.trilinear(u).to_bits(),
                "{u:?}"
            );
        }
        let p = V3::new(1.0, 8.0, 3.0);
        assert_eq!(whole.to_voxel(p), win.to_voxel(p));
        // Not on the whole grid, or outside it: named errors.
        let g = Grid::new(&block, wd, sp, [wo[0] + 0.3, wo[1], wo[2]]).unwrap();
        assert!(g.within(org, dims).is_err());
        let g = Grid::new(&block, wd, sp, wo).unwrap();
        assert!(g.within(org, [8, 8, 8]).is_err());
    }

    fn linear_field(dims: [usize; 3]) -> Vec<f32> {
        let mut v = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    v.push(1.0 + 2.0 * i as f32 - 3.0 * j as f32 + 0.5 * k as f32);
                }
            }
        }
        v
    }

    #[test]
    fn trilinear_reproduces_linear_fields_and_grid_points() {
        let dims = [4, 5, 6];
        let data = linear_field(dims);
        let g = Grid::new(&data, dims, [1.0; 3], [0.0; 3]).unwrap();
        for &(x, y, z) in &[
            (0.3, 1.7, 2.2),
            (2.999, 3.5, 4.99),
            (0.0, 0.0, 0.0),
            (3.0, 4.0, 5.0),
        ] {
            let v = g.trilinear(V3::new(x, y, z));
            let exact = 1.0 + 2.0 * x - 3.0 * y + 0.5 * z;
            assert!((v - exact).abs() < 1e-4, "{v} vs {exact}");
        }
        assert_eq!(g.trilinear(V3::new(2.0, 3.0, 1.0)), g.at(2, 3, 1));
    }

    #[test]
    fn trilinear_matches_the_product_formula() {
        // A non-linear field: xyz at the corners of one cell.
        let dims = [2, 2, 2];
        let data: Vec<u8> = vec![0, 10, 20, 30, 40, 50, 60, 255];
        let g = Grid::new(&data, dims, [1.0; 3], [0.0; 3]).unwrap();
        let (x, y, z) = (0.25f32, 0.6f32, 0.9f32);
        let mut exact = 0.0;
        for (n, &c) in data.iter().enumerate() {
            let (i, j, k) = (n & 1, (n >> 1) & 1, (n >> 2) & 1);
            let wx = if i == 1 { x } else { 1.0 - x };
            let wy = if j == 1 { y } else { 1.0 - y };
            let wz = if k == 1 { z } else { 1.0 - z };
            exact += wx * wy * wz * c as f32;
        }
        assert!((g.trilinear(V3::new(x, y, z)) - exact).abs() < 1e-3);
    }

    #[test]
    fn bad_shapes_and_spacing_are_errors() {
        let data = vec![0u16; 8];
        let arg =
            |dims, spacing, origin| Grid::new(&data, dims, spacing, origin).unwrap_err().arg();
        assert_eq!(arg([2, 2, 3], [1.0; 3], [0.0; 3]), Some("volume"));
        assert_eq!(arg([8, 1, 1], [1.0; 3], [0.0; 3]), Some("volume"));
        assert_eq!(arg([2, 2, 2], [1.0, 0.0, 1.0], [0.0; 3]), Some("spacing"));
        assert_eq!(arg([2, 2, 2], [1.0, -1.0, 1.0], [0.0; 3]), Some("spacing"));
        assert_eq!(
            arg([2, 2, 2], [1.0, f32::NAN, 1.0], [0.0; 3]),
            Some("spacing")
        );
        assert_eq!(
            arg([2, 2, 2], [1.0; 3], [0.0, 0.0, f32::INFINITY]),
            Some("origin")
        );
        let g = Grid::new(&data, [2, 2, 2], [1.0, 2.0, 3.0], [1.0, 0.0, 0.0]).unwrap();
        let b = g.bounds();
        assert_eq!(b.hi.to_array(), [2.0, 2.0, 3.0]);
    }

    #[test]
    fn the_fingerprint_follows_every_byte() {
        let data: Vec<u8> = (0..3_000_017u64).map(|i| (i * 7919 % 251) as u8).collect();
        let base = fingerprint(&data);
        assert_eq!(base, fingerprint(&data.clone()));
        for at in [0, 31, 32, 1 << 20, (1 << 20) + 5, data.len() - 1] {
            let mut d = data.clone();
            d[at] ^= 1;
            assert_ne!(fingerprint(&d), base, "byte {at}");
        }
        // Swapping two words is a change too (the hash is not a sum).
        let mut d = data.clone();
        d.swap(0, 8);
        assert_ne!(fingerprint(&d), base);
        assert_ne!(fingerprint(&data[..data.len() - 1]), base);
    }
}
