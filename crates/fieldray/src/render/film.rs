//! The film: the pixel loop, written once for every optical model.
//!
//! The image is cut into tiles of [`TILE`]² pixels on a grid fixed by the
//! full image (so a region's pixels are computed exactly as in the full
//! image: a region only clips the tiles it overlaps). Tiles run in
//! parallel (rayon); each reports its cost, the samples its rays took and
//! the time it took, which is what a sort-first partition balances.

use super::options::Region;
use crate::cancel::Cancel;
use crate::Result;
use rayon::prelude::*;
use std::cell::Cell;
use std::time::Instant;

/// Tile edge in pixels: neighbouring rays of a tile read the same cache
/// lines. A multiple of the ray packets' 4 × 2.
pub const TILE: usize = 8;

/// What one tile cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileCost {
    /// The tile's pixels, in the full image's coordinates.
    pub region: Region,
    /// Samples (ray segments) the tile's rays classified.
    pub samples: u64,
    /// Wall time of the tile, in nanoseconds.
    pub nanos: u64,
}

/// A rendered region: `height × width × 4` linear premultiplied RGBA of
/// `region`, row 0 at the top, and the cost of each tile.
#[derive(Debug, Clone)]
pub struct Image {
    pub region: Region,
    pub pixels: Vec<f32>,
    pub tiles: Vec<TileCost>,
}

thread_local! {
    static SAMPLES: Cell<u64> = const { Cell::new(0) };
}

/// Count `n` samples toward the tile this thread is rendering.
#[inline(always)]
pub fn count_samples(n: u64) {
    SAMPLES.with(|c| c.set(c.get() + n));
}

/// The pixels of tile `t` in row-major order, one `pixel(x, y)` each (the
/// models' per-tile loop, written once).
#[inline(always)]
pub fn each_pixel(t: Region, mut pixel: impl FnMut(usize, usize) -> [f32; 4]) -> Vec<[f32; 4]> {
    let mut out = Vec::with_capacity(t.width() * t.height());
    for y in t.y0..t.y1 {
        for x in t.x0..t.x1 {
            out.push(pixel(x, y));
        }
    }
    out
}

/// Render `region` tile by tile in parallel: `shade(tile)` returns the
/// tile's pixels in row-major order (and counts its samples with
/// [`count_samples`]).
pub fn render_tiles<F>(region: Region, cancel: &Cancel, shade: F) -> Result<Image>
where
    F: Fn(Region) -> Vec<[f32; 4]> + Sync,
{
    // The tiles of the full image's grid that meet the region, clipped.
    let (tx0, ty0) = (region.x0 / TILE, region.y0 / TILE);
    let (tx1, ty1) = (region.x1.div_ceil(TILE), region.y1.div_ceil(TILE));
    let tiles_x = tx1 - tx0;
    let tiles: Vec<Region> = (ty0..ty1)
        .flat_map(|ty| {
            (tx0..tx1).map(move |tx| Region {
                x0: (tx * TILE).max(region.x0),
                y0: (ty * TILE).max(region.y0),
                x1: ((tx + 1) * TILE).min(region.x1),
                y1: ((ty + 1) * TILE).min(region.y1),
            })
        })
        .collect();
    debug_assert_eq!(tiles.len(), tiles_x * (ty1 - ty0));
    let shaded: Vec<(Vec<[f32; 4]>, TileCost)> = tiles
        .par_iter()
        .map(|&tile| {
            if cancel.is_cancelled() {
                return (Vec::new(), cost(tile, 0, 0));
            }
            let start = Instant::now();
            let before = SAMPLES.with(|c| c.get());
            let px = shade(tile);
            let samples = SAMPLES.with(|c| c.get()) - before;
            let nanos = start.elapsed().as_nanos() as u64;
            (px, cost(tile, samples, nanos))
        })
        .collect();
    cancel.check()?;
    let (w, h) = (region.width(), region.height());
    let mut pixels = vec![0.0f32; w * h * 4];
    let mut costs = Vec::with_capacity(shaded.len());
    for (px, c) in shaded {
        let t = c.region;
        let tw = t.width();
        for (n, p) in px.iter().enumerate() {
            let (x, y) = (t.x0 + n % tw - region.x0, t.y0 + n / tw - region.y0);
            pixels[(y * w + x) * 4..][..4].copy_from_slice(p);
        }
        costs.push(c);
    }
    Ok(Image {
        region,
        pixels,
        tiles: costs,
    })
}

impl Image {
    /// No NaN is written silently: `Err` naming the first pixel (in the full
    /// image's coordinates) with a NaN or infinite component.
    pub fn check_finite(&self) -> crate::Result<()> {
        let w = self.region.width();
        match self
            .pixels
            .chunks_exact(4)
            .position(|p| p.iter().any(|v| !v.is_finite()))
        {
            None => Ok(()),
            Some(n) => Err(crate::Error::NonFinite {
                x: self.region.x0 + n % w,
                y: self.region.y0 + n / w,
            }),
        }
    }
}

fn cost(region: Region, samples: u64, nanos: u64) -> TileCost {
    TileCost {
        region,
        samples,
        nanos,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_pixel_is_an_error_naming_it() {
        let shade = |t: Region| {
            let mut v = Vec::new();
            for y in t.y0..t.y1 {
                for x in t.x0..t.x1 {
                    let a = if (x, y) == (13, 6) { f32::NAN } else { 1.0 };
                    v.push([0.5, 0.5, 0.5, a]);
                }
            }
            v
        };
        let img = render_tiles(Region::full(20, 10), &Cancel::new(), shade).unwrap();
        let e = img.check_finite().unwrap_err();
        assert_eq!(e, crate::Error::NonFinite { x: 13, y: 6 });
        assert!(e.to_string().contains("render_pixel(camera, size, 13, 6)"));
        let part = Region {
            x0: 11,
            y0: 5,
            x1: 16,
            y1: 9,
        };
        let img = render_tiles(part, &Cancel::new(), shade).unwrap();
        assert_eq!(
            img.check_finite(),
            Err(crate::Error::NonFinite { x: 13, y: 6 })
        );
        let fine = Region {
            x0: 0,
            y0: 0,
            x1: 12,
            y1: 10,
        };
        let img = render_tiles(fine, &Cancel::new(), shade).unwrap();
        assert!(img.check_finite().is_ok());
    }

    #[test]
    fn a_region_is_the_crop_of_the_full_image_and_its_tiles_cover_it() {
        let shade = |t: Region| {
            count_samples((t.width() * t.height()) as u64);
            let mut v = Vec::new();
            for y in t.y0..t.y1 {
                for x in t.x0..t.x1 {
                    v.push([x as f32, y as f32, 0.0, 1.0]);
                }
            }
            v
        };
        let full = render_tiles(Region::full(21, 13), &Cancel::new(), shade).unwrap();
        let r = Region {
            x0: 3,
            y0: 5,
            x1: 19,
            y1: 12,
        };
        let crop = render_tiles(r, &Cancel::new(), shade).unwrap();
        for y in 0..r.height() {
            for x in 0..r.width() {
                let a = &crop.pixels[(y * r.width() + x) * 4..][..4];
                let b = &full.pixels[((y + r.y0) * 21 + x + r.x0) * 4..][..4];
                assert_eq!(a, b);
            }
        }
        let area: usize = crop
            .tiles
            .iter()
            .map(|t| t.region.width() * t.region.height())
            .sum();
        assert_eq!(area, r.width() * r.height());
        assert!(crop
            .tiles
            .iter()
            .all(|t| t.samples == (t.region.width() * t.region.height()) as u64));
    }
}
