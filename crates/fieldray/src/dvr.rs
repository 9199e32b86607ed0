//! Emission–absorption direct volume rendering by front-to-back ray casting
//! (thesis ch. 2.2.4, Eqs. 2.35–2.42; ch. 2.3.2).
//!
//! The ray marcher ([`march`]) is written once: it walks the occupied blocks
//! of the min/max grid with a DDA (leaping over empty regions by their
//! distance to the nearest visible block) and hands the optical model every
//! segment `[t_k, t_{k+1}]` of a fixed lattice along the ray, so skipping
//! empty space leaves the sample positions (and hence the image) unchanged.
//! The emission–absorption model composites `L_q` and `α = 1 − exp(−σ_t Δ)`
//! per segment (from a per-step table, no `exp` per sample), optionally
//! pre-integrated and Blinn–Phong shaded with precomputed per-voxel normals.
//!
//! Speed: tiles of 8 × 8 pixels in parallel (rayon). On CPUs with AVX2 +
//! FMA (checked at run time) the eight rays of each 4 × 2 block of pixels
//! march together in vector lanes with hardware gathers ([`packet`]; same
//! samples as [`march`], with the packet leaping over invisible blocks as a
//! whole); elsewhere, and with pre-integration, a portable per-ray path.

use crate::camera::Camera;
use crate::cancel::Cancel;
use crate::geometry::{Dda, Ray, V3};
use crate::grid::{Grid, Scalar};
use crate::illum::render::Scene;
use crate::illum::table::AmbientTable;
use crate::illum::{Caches, IllumStats, Illumination};
use crate::interval::preint::IntervalTable;
use crate::interval::render::Reconstruction;
use crate::interval::{Interval, Intervals};
use crate::macrocell::MinMaxGrid;
use crate::normals::NormalVolume;
use crate::transfer::{rescale_segment, Lut, PreintTable, StepLut, TransferFunction};
use crate::{ensure_shape, ensure_value, rng, Result};
use rayon::prelude::*;
use std::sync::Arc;

#[cfg(target_arch = "x86_64")]
mod packet;

/// A directional light: `direction` is where the light travels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectionalLight {
    pub direction: [f32; 3],
    pub color: [f32; 3],
}

/// Blinn–Phong coefficients and lights for gradient shading.
#[derive(Debug, Clone, PartialEq)]
pub struct Shading {
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
    /// A white light at the eye, shining along the view direction.
    pub head_light: bool,
    pub lights: Vec<DirectionalLight>,
}

impl Default for Shading {
    fn default() -> Self {
        Self {
            ambient: 0.3,
            diffuse: 0.7,
            specular: 0.25,
            shininess: 32.0,
            head_light: true,
            lights: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    pub width: usize,
    pub height: usize,
    /// Distance between samples in voxels (of the smallest spacing).
    pub step: f32,
    pub shading: Option<Shading>,
    pub preintegrated: bool,
    /// Stop a ray once its opacity reaches this (≥ 1 disables).
    pub early_termination: f32,
    pub empty_space_skipping: bool,
    /// Straight (not premultiplied) RGBA behind the volume.
    pub background: [f32; 4],
    /// Offset each ray's samples by a per-pixel random fraction of a step.
    pub jitter: bool,
    pub seed: u64,
    /// An illumination model (ch. 4) instead of emission–absorption; with
    /// `shading`, its lights add specular highlights (ambient occlusion:
    /// full Blinn–Phong).
    pub illumination: Option<Illumination>,
    /// The interval model (ch. 5) instead of emission–absorption.
    pub interval: Option<IntervalOptions>,
}

/// The interval model's options: the transfer function's intervals and
/// isosurfaces (`lo == hi`), the signal reconstruction, and the resolution
/// of the pre-integration table (`table × table × 32`).
#[derive(Debug, Clone, PartialEq)]
pub struct IntervalOptions {
    pub intervals: Vec<Interval>,
    pub reconstruction: Reconstruction,
    pub table: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            width: 512,
            height: 512,
            step: 0.5,
            shading: None,
            preintegrated: false,
            early_termination: 0.98,
            empty_space_skipping: true,
            background: [0.0; 4],
            jitter: false,
            seed: 0,
            illumination: None,
            interval: None,
        }
    }
}

impl RenderOptions {
    fn validate(&self) -> Result<()> {
        ensure_value!(
            self.width > 0 && self.height > 0 && self.width <= 32768 && self.height <= 32768,
            "size",
            "width and height in 1..=32768",
            format!("{}x{}", self.width, self.height)
        );
        ensure_value!(
            self.step.is_finite() && self.step > 0.0,
            "step",
            "a positive number of voxels",
            self.step
        );
        ensure_value!(
            self.early_termination.is_finite() && self.early_termination > 0.0,
            "early_termination",
            "an opacity in (0, 1] (values above 1 disable it)",
            self.early_termination
        );
        ensure_value!(
            self.background.iter().all(|c| c.is_finite() && *c >= 0.0) && self.background[3] <= 1.0,
            "background",
            "RGBA with finite non-negative components and alpha <= 1",
            format!("{:?}", self.background)
        );
        if let Some(il) = &self.illumination {
            il.validate()?;
            ensure_value!(
                !self.preintegrated,
                "preintegrated",
                "False with an illumination model (it is emission-absorption only)",
                "True"
            );
        }
        if self.interval.is_some() {
            ensure_value!(
                self.illumination.is_none() && !self.preintegrated,
                "model",
                "the interval model alone (no illumination model, no preintegrated)",
                "interval with another model"
            );
        }
        if let Some(s) = &self.shading {
            ensure_value!(
                [s.ambient, s.diffuse, s.specular, s.shininess]
                    .iter()
                    .all(|v| v.is_finite() && *v >= 0.0),
                "shading",
                "finite non-negative coefficients",
                format!("{s:?}")
            );
            for l in &s.lights {
                let d = V3::from_array(l.direction);
                ensure_value!(
                    d.is_finite()
                        && d.length() > 0.0
                        && l.color.iter().all(|c| c.is_finite() && *c >= 0.0),
                    "lights",
                    "non-zero finite directions and non-negative colours",
                    format!("{l:?}")
                );
            }
        }
        Ok(())
    }
}

/// How often each cache was built: lets callers (and tests) see that a
/// change rebuilt only what depends on it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    pub minmax_builds: u64,
    pub classification_builds: u64,
    pub preintegration_builds: u64,
    pub normal_builds: u64,
}

/// A renderer for one volume, keeping the caches derived from it and from the
/// transfer function, each keyed by what it was built from.
#[derive(Debug)]
pub struct Renderer {
    dims: [usize; 3],
    tf: TransferFunction,
    tf_version: u64,
    lut: Lut,
    minmax: MinMaxGrid,
    /// (transfer-function version, occupied blocks)
    occupancy: Option<(u64, Vec<u8>)>,
    /// (transfer-function version, segment length, table)
    preint: Option<(u64, f32, PreintTable)>,
    /// (transfer-function version, step table)
    step_lut: Option<(u64, StepLut)>,
    /// Gradient directions; depend on the volume only, built on first shading.
    normals: Option<NormalVolume>,
    stats: CacheStats,
    /// Caches of the illumination models.
    illum: Caches,
    /// The pre-integrated table of ambient volume scattering.
    table: Option<Arc<AmbientTable>>,
    /// The interval model's classification and table, with what they were
    /// built from: (transfer-function version, intervals, longest piece, size).
    interval: Option<IntervalCache>,
}

type IntervalKey = (u64, Vec<Interval>, f32, usize);
type IntervalCache = (IntervalKey, Arc<(Intervals, IntervalTable)>);

impl Renderer {
    pub fn new<T: Scalar>(grid: &Grid<T>, tf: TransferFunction) -> Self {
        let minmax = MinMaxGrid::new(grid, MinMaxGrid::DEFAULT_BLOCK);
        Self {
            dims: grid.dims(),
            lut: Lut::new(&tf, Lut::DEFAULT_SIZE),
            tf,
            tf_version: 0,
            minmax,
            occupancy: None,
            preint: None,
            step_lut: None,
            normals: None,
            stats: CacheStats {
                minmax_builds: 1,
                ..Default::default()
            },
            illum: Caches::new(),
            table: None,
            interval: None,
        }
    }

    /// The interval classification and pre-integration table for `opts`,
    /// rebuilt only when the transfer function, the intervals, the longest
    /// piece or the size changed.
    fn interval_tables(
        &mut self,
        opts: &IntervalOptions,
        d_max: f32,
    ) -> Result<Arc<(Intervals, IntervalTable)>> {
        let key = (self.tf_version, opts.intervals.clone(), d_max, opts.table);
        if let Some((k, t)) = &self.interval {
            if *k == key {
                return Ok(t.clone());
            }
        }
        // The table spans the data, the transfer function and the intervals.
        let (mut lo, mut hi) = self.tf.domain();
        for r in &self.minmax.ranges {
            (lo, hi) = (lo.min(r[0]), hi.max(r[1]));
        }
        for i in &opts.intervals {
            (lo, hi) = (lo.min(i.lo), hi.max(i.hi));
        }
        if hi <= lo {
            hi = lo + 1.0;
        }
        let ivs = Intervals::new(opts.intervals.clone(), (lo, hi), 1024)?;
        let table = IntervalTable::new(&self.tf, &ivs, (lo, hi), d_max, opts.table, 32)?;
        self.stats.preintegration_builds += 1;
        let t = Arc::new((ivs, table));
        self.interval = Some((key, t.clone()));
        Ok(t)
    }

    /// The table the ambient model looks up (its g range and albedo fix
    /// what the model can render).
    pub fn set_ambient_table(&mut self, table: Arc<AmbientTable>) {
        self.table = Some(table);
    }

    pub fn illum_stats(&self) -> IllumStats {
        self.illum.stats
    }

    /// The illumination caches (for inspection and tests).
    pub fn illum_caches(&self) -> &Caches {
        &self.illum
    }

    pub fn transfer_function(&self) -> &TransferFunction {
        &self.tf
    }

    /// Replace the transfer function; the caches that depend on it are rebuilt
    /// lazily on the next render (the min/max grid is kept).
    pub fn set_transfer_function(&mut self, tf: TransferFunction) {
        if tf != self.tf {
            self.lut = Lut::new(&tf, Lut::DEFAULT_SIZE);
            self.tf = tf;
            self.tf_version += 1;
        }
    }

    pub fn stats(&self) -> CacheStats {
        self.stats
    }

    fn occupancy(&mut self) -> &[u8] {
        let stale = !matches!(&self.occupancy, Some((v, _)) if *v == self.tf_version);
        if stale {
            self.occupancy = Some((self.tf_version, self.minmax.classify(&self.lut)));
            self.stats.classification_builds += 1;
        }
        &self.occupancy.as_ref().expect("built above").1
    }

    fn step_lut_for(&mut self, dt: f32) {
        let stale =
            !matches!(&self.step_lut, Some((v, l)) if *v == self.tf_version && l.length() == dt);
        if stale {
            self.step_lut = Some((self.tf_version, StepLut::new(&self.lut, dt)));
        }
    }

    fn preint(&mut self, length: f32) -> Result<&PreintTable> {
        let stale =
            !matches!(&self.preint, Some((v, l, _)) if *v == self.tf_version && *l == length);
        if stale {
            let table = PreintTable::new(&self.tf, length, PreintTable::DEFAULT_SIZE)?;
            self.preint = Some((self.tf_version, length, table));
            self.stats.preintegration_builds += 1;
        }
        Ok(&self.preint.as_ref().expect("built above").2)
    }

    /// Render an image: `height × width × 4` linear, premultiplied RGBA, row 0
    /// at the top. `grid` must be the volume the renderer was made for.
    pub fn render<T: Scalar>(
        &mut self,
        grid: &Grid<T>,
        camera: &Camera,
        opts: &RenderOptions,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        opts.validate()?;
        ensure_shape!(
            grid.dims() == self.dims,
            "volume",
            format!("the renderer's volume dims {:?}", self.dims),
            format!("{:?}", grid.dims())
        );
        let dt = opts.step * grid.min_spacing();
        if let Some(iv) = &opts.interval {
            return self.render_interval(grid, camera, opts, iv, cancel);
        }
        if opts.empty_space_skipping {
            self.occupancy();
        }
        if opts.preintegrated {
            self.preint(dt)?;
        } else {
            self.step_lut_for(dt);
        }
        let needs_normals = opts.shading.is_some();
        if needs_normals && self.normals.is_none() {
            self.normals = Some(NormalVolume::new(grid));
            self.stats.normal_builds += 1;
        }
        if let Some(il) = &opts.illumination {
            let prep = self.illum.prepare(
                grid,
                &self.lut,
                self.tf_version,
                il,
                self.table.as_deref(),
                cancel,
            )?;
            let lighting = opts.shading.as_ref().map(Lighting::new);
            let scene = Scene {
                grid,
                camera,
                opts,
                dt,
                step_lut: &self.step_lut.as_ref().expect("built above").1,
                normals: self.normals.as_ref(),
                lighting: lighting.as_ref(),
                minmax: &self.minmax,
                occupancy: if opts.empty_space_skipping {
                    self.occupancy.as_ref().map(|o| o.1.as_slice())
                } else {
                    None
                },
                prep: &prep,
                avx2: avx2_available() && grid.data().len() < crate::simd::MAX_SAMPLES,
                simd_ambient: il.model == crate::illum::Model::Ambient
                    && il.albedo > 0.0
                    && il.ao_fill == 0.0
                    && opts.shading.is_none()
                    && prep
                        .lit
                        .is_some_and(|f| f.data.len() < crate::simd::MAX_SAMPLES),
            };
            return scene.render(cancel);
        }
        let simd = avx2_available() && grid.data().len() < crate::simd::MAX_SAMPLES;
        self.render_ea(grid, camera, opts, simd, cancel)
    }

    /// Emission–absorption with the caches built: through the ray packets
    /// if `simd` (the CPU has AVX2 + FMA), else the portable path.
    fn render_ea<T: Scalar>(
        &self,
        grid: &Grid<T>,
        camera: &Camera,
        opts: &RenderOptions,
        simd: bool,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        let dt = opts.step * grid.min_spacing();
        let ctx = Context {
            grid,
            camera,
            opts,
            dt,
            step_lut: self.step_lut.as_ref().map(|l| &l.1),
            normals: self.normals.as_ref(),
            lighting: opts.shading.as_ref().map(Lighting::new),
            minmax: &self.minmax,
            occupancy: if opts.empty_space_skipping {
                self.occupancy.as_ref().map(|o| o.1.as_slice())
            } else {
                None
            },
            preint: if opts.preintegrated {
                self.preint.as_ref().map(|p| &p.2)
            } else {
                None
            },
            avx2: simd,
        };
        render_tiles(opts.width, opts.height, cancel, |x0, y0, x1, y1| {
            ctx.tile(x0, y0, x1, y1)
        })
    }
}

impl Renderer {
    fn render_interval<T: Scalar>(
        &mut self,
        grid: &Grid<T>,
        camera: &Camera,
        opts: &RenderOptions,
        iv: &IntervalOptions,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        let sp = grid.spacing();
        let d_max = 3f32.sqrt() * sp.x.max(sp.y).max(sp.z);
        let tables = self.interval_tables(iv, d_max)?;
        let (ivs, table) = (&tables.0, &tables.1);
        if opts.shading.is_some() && self.normals.is_none() {
            self.normals = Some(NormalVolume::new(grid));
            self.stats.normal_builds += 1;
        }
        // A block can show something if the DVR part is visible in its
        // range or an interval or isosurface overlaps it.
        let occupied: Vec<bool> = self
            .minmax
            .ranges
            .iter()
            .map(|r| {
                self.lut.any_visible(r[0], r[1])
                    || ivs.list().iter().any(|i| i.lo <= r[1] && i.hi >= r[0])
            })
            .collect();
        let lighting = opts.shading.as_ref().map(Lighting::new);
        let scene = crate::interval::render::Scene {
            grid,
            camera,
            opts,
            reconstruction: iv.reconstruction,
            intervals: ivs,
            table,
            normals: self.normals.as_ref(),
            lighting: lighting.as_ref(),
            lut: &self.lut,
            // (Blocks are a power of two wide: a shift finds a cell's block.)
            occupied: (opts.empty_space_skipping && self.minmax.block.is_power_of_two()).then_some(
                (
                    occupied.as_slice(),
                    self.minmax.dims,
                    self.minmax.block.trailing_zeros(),
                ),
            ),
        };
        scene.render(cancel)
    }
}

/// Render with fresh caches (the one-shot form of [`Renderer`]).
pub fn render<T: Scalar>(
    grid: &Grid<T>,
    tf: TransferFunction,
    camera: &Camera,
    opts: &RenderOptions,
    cancel: &Cancel,
) -> Result<Vec<f32>> {
    Renderer::new(grid, tf).render(grid, camera, opts, cancel)
}

/// Tile edge in pixels: neighbouring rays of a tile read the same cache lines.
const TILE: usize = 8;

/// The pixel loop, written once: tiles in parallel; `shade(x0, y0, x1, y1)`
/// returns the tile's pixels in row-major order.
pub fn render_tiles<F>(width: usize, height: usize, cancel: &Cancel, shade: F) -> Result<Vec<f32>>
where
    F: Fn(usize, usize, usize, usize) -> Vec<[f32; 4]> + Sync,
{
    let tiles_x = width.div_ceil(TILE);
    let tiles_y = height.div_ceil(TILE);
    let tiles: Vec<Vec<[f32; 4]>> = (0..tiles_x * tiles_y)
        .into_par_iter()
        .map(|t| {
            if cancel.is_cancelled() {
                return Vec::new();
            }
            let (x0, y0) = ((t % tiles_x) * TILE, (t / tiles_x) * TILE);
            shade(x0, y0, (x0 + TILE).min(width), (y0 + TILE).min(height))
        })
        .collect();
    cancel.check()?;
    let mut img = vec![0.0f32; width * height * 4];
    for (t, tile) in tiles.iter().enumerate() {
        let (tx, ty) = (t % tiles_x, t / tiles_x);
        let x0 = tx * TILE;
        let w = (x0 + TILE).min(width) - x0;
        for (n, px) in tile.iter().enumerate() {
            let (x, y) = (x0 + n % w, ty * TILE + n / w);
            img[(y * width + x) * 4..][..4].copy_from_slice(px);
        }
    }
    Ok(img)
}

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
    // Index of the segment containing t; t is finite and |index| ≪ 2^62, so
    // the unchecked conversion is exact (and saves the saturation checks).
    let first = |t: f32| unsafe { ((t - t_base) * inv_dt).floor().to_int_unchecked::<i64>() };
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

/// A pixel's ray, written once for every optical model: world and voxel
/// forms, its parameter range inside the volume, and the origin of its
/// sample lattice (offset by a per-pixel random fraction of a step with
/// `jitter`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PixelRay {
    pub ray: Ray,
    pub ray_v: Ray,
    pub t0: f32,
    pub t1: f32,
    pub t_base: f32,
}

impl PixelRay {
    /// The ray through the centre of pixel `(x, y)`; `None` if it misses the
    /// volume.
    #[inline(always)]
    pub(crate) fn new<T: Scalar>(
        camera: &Camera,
        g: &Grid<T>,
        o: &RenderOptions,
        dt: f32,
        x: usize,
        y: usize,
    ) -> Option<Self> {
        let ray = camera.ray(x as f32 + 0.5, y as f32 + 0.5, o.width, o.height);
        let (t0, t1) = g.bounds().intersect(&ray)?;
        let t_base = if o.jitter {
            t0 - (1.0 - rng::uniform(o.seed, (y * o.width + x) as u64)) * dt
        } else {
            t0
        };
        let ray_v = Ray {
            origin: g.to_voxel(ray.origin),
            dir: ray.dir.div_elem(g.spacing()),
        };
        Some(Self {
            ray,
            ray_v,
            t0,
            t1,
            t_base,
        })
    }

    /// Segment `k` of the lattice, clipped to the volume.
    #[inline(always)]
    pub(crate) fn segment(&self, k: i64, dt: f32) -> (f32, f32) {
        (
            (self.t_base + k as f32 * dt).max(self.t0),
            (self.t_base + (k + 1) as f32 * dt).min(self.t1),
        )
    }
}

/// The background, straight RGBA → premultiplied.
#[inline(always)]
pub(crate) fn premultiplied(bg: [f32; 4]) -> [f32; 4] {
    [bg[0] * bg[3], bg[1] * bg[3], bg[2] * bg[3], bg[3]]
}

/// Accumulated premultiplied colour `rgb` with transmittance `trans` over a
/// premultiplied background.
#[inline(always)]
pub(crate) fn over_background(rgb: [f32; 3], trans: f32, bg_pm: [f32; 4]) -> [f32; 4] {
    [
        rgb[0] + trans * bg_pm[0],
        rgb[1] + trans * bg_pm[1],
        rgb[2] + trans * bg_pm[2],
        (1.0 - trans) + trans * bg_pm[3],
    ]
}

struct Context<'a, T: Scalar> {
    grid: &'a Grid<'a, T>,
    camera: &'a Camera,
    opts: &'a RenderOptions,
    dt: f32,
    step_lut: Option<&'a StepLut>,
    normals: Option<&'a NormalVolume>,
    lighting: Option<Lighting>,
    minmax: &'a MinMaxGrid,
    occupancy: Option<&'a [u8]>,
    preint: Option<&'a PreintTable>,
    /// Use the AVX2 + FMA code path (CPU support checked, grid small enough).
    avx2: bool,
}

use crate::simd::avx2_available;

/// How many segments ahead the portable ray caster prefetches the volume.
const PREFETCH_AHEAD: i64 = 8;

impl<T: Scalar> Context<'_, T> {
    /// Render pixels `[x0, x1) × [y0, y1)`, row-major, with the widest
    /// instruction set this CPU has (run-time dispatch: a plain build targets
    /// baseline x86-64). With AVX2 + FMA, emission–absorption without
    /// pre-integration goes through ray packets ([`packet`]), several times
    /// faster than the portable path (see benchmarks/RESULTS.md).
    fn tile(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> Vec<[f32; 4]> {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 && self.preint.is_none() {
            // SAFETY: `avx2` is set only when the CPU has AVX2 and FMA.
            return unsafe { self.tile_packets(x0, y0, x1, y1) };
        }
        let mut out = Vec::with_capacity((x1 - x0) * (y1 - y0));
        for y in y0..y1 {
            for x in x0..x1 {
                out.push(self.pixel(x, y));
            }
        }
        out
    }

    /// One pixel: its ray composited front to back over the background.
    #[inline(always)]
    fn pixel(&self, x: usize, y: usize) -> [f32; 4] {
        let o = self.opts;
        let g = self.grid;
        let dt = self.dt;
        let bg_pm = premultiplied(o.background);
        let Some(pr) = PixelRay::new(self.camera, g, o, dt, x, y) else {
            return bg_pm;
        };
        let PixelRay {
            ray,
            ray_v,
            t0,
            t1,
            t_base,
        } = pr;
        let view = -ray.dir;
        let stop_at = 1.0 - o.early_termination;
        let mut acc = ([0.0f32; 3], 1.0f32);
        // Pre-integration carries the back sample of segment k to k + 1.
        let mut carried: Option<(i64, f32)> = None;
        let seg = |k: i64| pr.segment(k, dt);
        // Cache hint for the cell of segment k: memory latency, not arithmetic,
        // bounds large volumes.
        let prefetch = |k: i64| {
            let p = ray_v.at(seg(k).0);
            g.prefetch(p);
            if let Some(nv) = self.normals.filter(|_| self.lighting.is_some()) {
                nv.prefetch(p);
            }
        };
        // Composite one segment's premultiplied colour and opacity `e` (for a
        // full step) over `[ta, tb]`; false once the ray is opaque enough.
        let composite = |acc: &mut ([f32; 3], f32), e: [f32; 4], ta: f32, tb: f32| -> bool {
            if e[3] <= 0.0 || tb <= ta {
                return true;
            }
            let e = rescale_segment(e, tb - ta, dt);
            let (mut c, alpha) = ([e[0], e[1], e[2]], e[3]);
            if let (Some(light), Some(nv)) = (&self.lighting, self.normals) {
                c = light.shade(c, alpha, nv.sample(ray_v.at(ta)), view);
            }
            let (rgb, trans) = acc;
            for ch in 0..3 {
                rgb[ch] += *trans * c[ch];
            }
            *trans *= 1.0 - alpha;
            *trans > stop_at
        };
        march(
            &ray_v,
            t0,
            t1,
            t_base,
            dt,
            self.minmax,
            self.occupancy,
            |k_from, k_to| {
                // One segment through the portable path (any model).
                let mut one = |acc: &mut ([f32; 3], f32), k: i64| -> bool {
                    let (ta, tb) = seg(k);
                    if tb <= ta {
                        return true;
                    }
                    let e = match self.preint {
                        None => self
                            .step_lut
                            .expect("built in render")
                            .lookup(g.trilinear(ray_v.at(ta))),
                        Some(table) => {
                            let sf = match carried {
                                Some((ck, s)) if ck == k => s,
                                _ => g.trilinear(ray_v.at(ta)),
                            };
                            let sb = g.trilinear(ray_v.at(tb));
                            carried = Some((k + 1, sb));
                            table.lookup(sf, sb)
                        }
                    };
                    composite(acc, e, ta, tb)
                };
                let mut k = k_from;
                if let (None, Some(lut)) = (self.preint, self.step_lut) {
                    // Four samples at a time (the portable path): interpolation and
                    // look-up in SIMD lanes.
                    while k + 4 <= k_to {
                        prefetch(k + PREFETCH_AHEAD);
                        let (mut px, mut py, mut pz) = ([0.0f32; 4], [0.0f32; 4], [0.0f32; 4]);
                        for l in 0..4 {
                            let p = ray_v.at(seg(k + l as i64).0);
                            (px[l], py[l], pz[l]) = (p.x, p.y, p.z);
                        }
                        let e4 = lut.lookup4(g.trilinear4(px, py, pz));
                        for (l, e) in e4.into_iter().enumerate() {
                            let (ta, tb) = seg(k + l as i64);
                            if !composite(&mut acc, e, ta, tb) {
                                return false;
                            }
                        }
                        k += 4;
                    }
                }
                for k in k..k_to {
                    if !one(&mut acc, k) {
                        return false;
                    }
                }
                true
            },
        );
        over_background(acc.0, acc.1, bg_pm)
    }
}

/// Shading prepared once per render: light directions toward the lights,
/// and `x^shininess` tabulated so no sample calls `powf`.
#[derive(Debug)]
pub(crate) struct Lighting {
    ambient: f32,
    diffuse: f32,
    specular: f32,
    head_light: bool,
    lights: Vec<(V3, [f32; 3])>,
    pow: Vec<f32>,
}

impl Lighting {
    const POW_SIZE: usize = 4096;

    pub(crate) fn new(sh: &Shading) -> Self {
        let pow = (0..Self::POW_SIZE)
            .map(|i| (i as f32 / (Self::POW_SIZE - 1) as f32).powf(sh.shininess))
            .collect();
        Self {
            ambient: sh.ambient,
            diffuse: sh.diffuse,
            specular: sh.specular,
            head_light: sh.head_light,
            lights: sh
                .lights
                .iter()
                .map(|l| (-V3::from_array(l.direction).normalized(), l.color))
                .collect(),
            pow,
        }
    }

    /// `x^shininess` for x in [0, 1], linear between table entries.
    #[inline(always)]
    #[allow(clippy::manual_clamp)] // NaN-safe on purpose: max/min return the number
    fn pow(&self, x: f32) -> f32 {
        let f = x.max(0.0).min(1.0) * (Self::POW_SIZE - 1) as f32;
        // SAFETY: f is finite (NaN-safe clamp) and in [0, POW_SIZE - 1].
        let i = unsafe { f.to_int_unchecked::<i32>() }.min(Self::POW_SIZE as i32 - 2) as usize;
        let w = f - i as f32;
        self.pow[i] + w * (self.pow[i + 1] - self.pow[i])
    }

    /// Two-sided Blinn–Phong on premultiplied colour `c` of opacity `alpha`,
    /// with the normal along the interpolated gradient direction `dir`; flat
    /// regions (where the directions vanish or cancel) keep their colour.
    /// The specular Blinn–Phong term alone, `k_s |n·h|^shininess`, for a
    /// light in direction `to_light` (unit); 0 where the field is flat.
    #[inline(always)]
    pub(crate) fn highlight(&self, dir: V3, to_light: V3, view: V3) -> f32 {
        let gl = dir.length();
        if gl < 1e-3 {
            return 0.0;
        }
        let n = dir * (1.0 / gl);
        self.specular * self.pow(n.dot((to_light + view).normalized()).abs())
    }

    #[inline(always)]
    pub(crate) fn shade(&self, c: [f32; 3], alpha: f32, dir: V3, view: V3) -> [f32; 3] {
        let gl = dir.length();
        if gl < 1e-3 {
            return c;
        }
        let n = dir * (1.0 / gl);
        let mut diffuse = [self.ambient; 3];
        let mut spec = [0.0f32; 3];
        if self.head_light {
            // Light along the view: the half vector is the view direction.
            let nv = n.dot(view).abs();
            let sp = self.specular * self.pow(nv);
            for ch in 0..3 {
                diffuse[ch] += nv * self.diffuse;
                spec[ch] += sp;
            }
        }
        for &(l, color) in &self.lights {
            let d = n.dot(l).abs() * self.diffuse;
            let sp = self.specular * self.pow(n.dot((l + view).normalized()).abs());
            for ch in 0..3 {
                diffuse[ch] += d * color[ch];
                spec[ch] += sp * color[ch];
            }
        }
        [
            c[0] * diffuse[0] + alpha * spec[0],
            c[1] * diffuse[1] + alpha * spec[1],
            c[2] * diffuse[2] + alpha * spec[2],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Projection;
    use crate::transfer::ControlPoint;

    fn sphere(n: usize) -> Vec<f32> {
        let c = (n - 1) as f32 / 2.0;
        let mut v = Vec::with_capacity(n * n * n);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let r =
                        ((i as f32 - c).powi(2) + (j as f32 - c).powi(2) + (k as f32 - c).powi(2))
                            .sqrt();
                    v.push((1.0 - r / c).max(0.0));
                }
            }
        }
        v
    }

    fn tf() -> TransferFunction {
        TransferFunction::new(vec![
            ControlPoint {
                s: 0.0,
                rgb: [1.0, 0.5, 0.2],
                sigma_t: 0.0,
            },
            ControlPoint {
                s: 0.2,
                rgb: [1.0, 0.5, 0.2],
                sigma_t: 0.0,
            },
            ControlPoint {
                s: 1.0,
                rgb: [0.2, 0.5, 1.0],
                sigma_t: 0.4,
            },
        ])
        .unwrap()
    }

    fn camera(n: usize) -> Camera {
        let c = (n - 1) as f32 / 2.0;
        Camera::new(
            [c, -3.0 * n as f32, c + 5.0],
            [c, c, c],
            [0.0, 0.0, 1.0],
            Projection::Perspective { fov_deg: 30.0 },
        )
        .unwrap()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn single_ray_through_homogeneous_slab_is_closed_form() {
        // Constant field with σ_t = 0.1 per world unit along a 9-unit chord.
        let data = vec![0.5f32; 10 * 10 * 10];
        let g = Grid::new(&data, [10, 10, 10], [1.0; 3], [0.0; 3]).unwrap();
        let tf = TransferFunction::new(vec![ControlPoint {
            s: 0.0,
            rgb: [1.0, 1.0, 1.0],
            sigma_t: 0.1,
        }])
        .unwrap();
        let cam = Camera::new(
            [4.5, 4.5, -10.0],
            [4.5, 4.5, 0.0],
            [0.0, 1.0, 0.0],
            Projection::Orthographic { height: 1.0 },
        )
        .unwrap();
        let opts = RenderOptions {
            width: 1,
            height: 1,
            step: 0.37,
            early_termination: 2.0,
            ..Default::default()
        };
        for preintegrated in [false, true] {
            let img = render(
                &g,
                tf.clone(),
                &cam,
                &RenderOptions {
                    preintegrated,
                    ..opts.clone()
                },
                &Cancel::new(),
            )
            .unwrap();
            let alpha = 1.0 - (-0.9f32).exp();
            assert!((img[3] - alpha).abs() < 1e-4, "{} vs {alpha}", img[3]);
            assert!((img[0] - alpha).abs() < 1e-4);
        }
    }

    #[test]
    fn empty_space_skipping_does_not_change_the_image() {
        let n = 24;
        let data = sphere(n);
        let g = Grid::new(&data, [n, n, n], [1.0; 3], [0.0; 3]).unwrap();
        for preintegrated in [false, true] {
            let base = RenderOptions {
                width: 40,
                height: 32,
                preintegrated,
                early_termination: 2.0,
                ..Default::default()
            };
            let a = render(&g, tf(), &camera(n), &base, &Cancel::new()).unwrap();
            let b = render(
                &g,
                tf(),
                &camera(n),
                &RenderOptions {
                    empty_space_skipping: false,
                    ..base
                },
                &Cancel::new(),
            )
            .unwrap();
            assert!(a.iter().any(|&v| v > 0.05));
            assert!(max_diff(&a, &b) < 1e-5, "{}", max_diff(&a, &b));
        }
    }

    /// The ray packets against the portable per-ray path (itself checked
    /// against the NumPy reference): partial packets and tiles, jitter,
    /// shading with directional lights, early termination, no skipping, an
    /// orthographic camera, an eye inside the volume, anisotropic spacing.
    #[test]
    fn ray_packets_match_the_portable_path() {
        if !avx2_available() {
            return;
        }
        let n = 20;
        let data = sphere(n);
        let bytes: Vec<u8> = data.iter().map(|v| (v * 255.0) as u8).collect();
        let spacing = [1.0, 0.7, 1.3];
        let c = (n - 1) as f32 / 2.0;
        let inside = Camera::new(
            [c, c - 3.0, c + 1.0],
            [c, c + 5.0, c],
            [0.0, 0.0, 1.0],
            Projection::Perspective { fov_deg: 80.0 },
        )
        .unwrap();
        let ortho = Camera::new(
            [c + 30.0, c - 20.0, c + 25.0],
            [c, c, c],
            [0.0, 0.0, 1.0],
            Projection::Orthographic { height: 30.0 },
        )
        .unwrap();
        let lights = Shading {
            lights: vec![
                DirectionalLight {
                    direction: [1.0, -1.0, -1.0],
                    color: [1.0, 0.8, 0.6],
                },
                DirectionalLight {
                    direction: [0.0, 1.0, 0.0],
                    color: [0.3, 0.3, 0.9],
                },
            ],
            ..Default::default()
        };
        let base = RenderOptions {
            width: 13,
            height: 11,
            ..Default::default()
        };
        let cases = [
            base.clone(),
            RenderOptions {
                jitter: true,
                step: 0.37,
                ..base.clone()
            },
            RenderOptions {
                shading: Some(lights.clone()),
                background: [0.1, 0.2, 0.3, 1.0],
                ..base.clone()
            },
            RenderOptions {
                shading: Some(Shading {
                    head_light: false,
                    ..lights
                }),
                early_termination: 0.5,
                ..base.clone()
            },
            RenderOptions {
                empty_space_skipping: false,
                step: 1.3,
                ..base.clone()
            },
        ];
        let words: Vec<u16> = data.iter().map(|v| (v * 65535.0) as u16).collect();
        // Per data type the transfer function's scalars are the type's own.
        for (kind, spacing) in [(32, [1.0; 3]), (8, spacing), (16, spacing)] {
            for cam in [camera(n), inside, ortho] {
                for opts in &cases {
                    let (packets, portable) = match kind {
                        32 => both_paths(
                            &Grid::new(&data, [n; 3], spacing, [0.0; 3]).unwrap(),
                            &cam,
                            opts,
                            1.0,
                        ),
                        8 => both_paths(
                            &Grid::new(&bytes, [n; 3], spacing, [0.0; 3]).unwrap(),
                            &cam,
                            opts,
                            255.0,
                        ),
                        _ => both_paths(
                            &Grid::new(&words, [n; 3], spacing, [0.0; 3]).unwrap(),
                            &cam,
                            opts,
                            65535.0,
                        ),
                    };
                    assert!(packets.iter().skip(3).step_by(4).any(|&a| a > 0.1));
                    let d = max_diff(&packets, &portable);
                    assert!(d < 2e-5, "{d} for {kind}-bit data, {opts:?}");
                }
            }
        }
    }

    /// Packets and portable path with [`tf`]'s scalars times `scale`.
    fn both_paths<T: Scalar>(
        g: &Grid<T>,
        cam: &Camera,
        o: &RenderOptions,
        scale: f32,
    ) -> (Vec<f32>, Vec<f32>) {
        let mut pts = tf().points().to_vec();
        for p in &mut pts {
            p.s *= scale;
        }
        let mut r = Renderer::new(g, TransferFunction::new(pts).unwrap());
        r.render(g, cam, o, &Cancel::new()).unwrap();
        let run = |simd| r.render_ea(g, cam, o, simd, &Cancel::new()).unwrap();
        (run(true), run(false))
    }

    #[test]
    fn cache_rebuilds_follow_their_inputs() {
        let n = 12;
        let data = sphere(n);
        let g = Grid::new(&data, [n, n, n], [1.0; 3], [0.0; 3]).unwrap();
        let mut r = Renderer::new(&g, tf());
        let opts = RenderOptions {
            width: 8,
            height: 8,
            preintegrated: true,
            ..Default::default()
        };
        r.render(&g, &camera(n), &opts, &Cancel::new()).unwrap();
        r.render(&g, &camera(n), &opts, &Cancel::new()).unwrap();
        assert_eq!(
            r.stats(),
            CacheStats {
                minmax_builds: 1,
                classification_builds: 1,
                preintegration_builds: 1,
                normal_builds: 0,
            }
        );
        r.render(
            &g,
            &camera(n),
            &RenderOptions {
                step: 0.25,
                ..opts.clone()
            },
            &Cancel::new(),
        )
        .unwrap();
        assert_eq!(r.stats().preintegration_builds, 2);
        assert_eq!(r.stats().classification_builds, 1);
        let mut pts = tf().points().to_vec();
        pts[2].sigma_t = 0.8;
        r.set_transfer_function(TransferFunction::new(pts).unwrap());
        r.render(&g, &camera(n), &opts, &Cancel::new()).unwrap();
        assert_eq!(
            r.stats(),
            CacheStats {
                minmax_builds: 1,
                classification_builds: 2,
                preintegration_builds: 3,
                normal_builds: 0,
            }
        );
        let shaded = RenderOptions {
            shading: Some(Shading::default()),
            ..opts.clone()
        };
        r.render(&g, &camera(n), &shaded, &Cancel::new()).unwrap();
        r.set_transfer_function(tf());
        r.render(&g, &camera(n), &shaded, &Cancel::new()).unwrap();
        assert_eq!(
            r.stats().normal_builds,
            1,
            "normals depend on the volume only"
        );
    }

    #[test]
    fn cancelled_render_returns_interrupted() {
        let n = 12;
        let data = sphere(n);
        let g = Grid::new(&data, [n, n, n], [1.0; 3], [0.0; 3]).unwrap();
        let c = Cancel::new();
        c.cancel();
        let r = render(&g, tf(), &camera(n), &RenderOptions::default(), &c);
        assert_eq!(r.unwrap_err(), crate::Error::Interrupted);
    }

    #[test]
    fn bad_options_are_errors() {
        let n = 4;
        let data = vec![0u8; n * n * n];
        let g = Grid::new(&data, [n, n, n], [1.0; 3], [0.0; 3]).unwrap();
        for o in [
            RenderOptions {
                step: 0.0,
                ..Default::default()
            },
            RenderOptions {
                width: 0,
                ..Default::default()
            },
            RenderOptions {
                step: f32::NAN,
                ..Default::default()
            },
            RenderOptions {
                background: [0.0, 0.0, 0.0, 2.0],
                ..Default::default()
            },
        ] {
            assert!(render(&g, tf(), &camera(n), &o, &Cancel::new()).is_err());
        }
    }
}
