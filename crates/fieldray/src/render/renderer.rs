//! The renderer of one volume: the caches derived from it, from the
//! transfer function and from the frame's model, each keyed by what it was
//! built from, and the dispatch of a frame to its optical model.

use super::ea::Ea;
use super::film::Image;
use super::illuminated::Illuminated;
use super::interval::{IntervalScene, Occupancy};
use super::options::{IntervalOptions, Model, Own, Region, RenderOptions};
use super::shading::Lighting;
use crate::cache::Keyed;
use crate::camera::Camera;
use crate::cancel::Cancel;
use crate::gpu::Device;
use crate::grid::{Grid, Scalar};
use crate::illum::table::AmbientTable;
use crate::illum::{Caches, IllumStats, Illumination, Kind, ModelCaches};
use crate::interval::preint::IntervalTable;
use crate::interval::{Interval, Intervals};
use crate::macrocell::MinMaxGrid;
use crate::normals::NormalVolume;
use crate::transfer::{Classify, Lut, PreintTable, StepLut, TransferFunction};
use crate::{ensure_shape, ensure_value, Result};
use std::sync::Arc;

/// How often each cache was built: lets callers (and tests) see that a
/// change rebuilt only what depends on it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Built once, with the renderer.
    pub minmax_builds: u64,
    /// The occupancy of emission–absorption and the illumination models.
    pub classification_builds: u64,
    /// The emission–absorption pre-integration table.
    pub preintegration_builds: u64,
    pub normal_builds: u64,
    /// The interval model's classification and pre-integration table.
    pub interval_table_builds: u64,
    /// The interval model's block occupancy.
    pub interval_classification_builds: u64,
}

/// What the interval model's tables are built from: the transfer function
/// (version), the intervals, the longest piece and the table size.
type IntervalKey = (u64, Vec<Interval>, f32, usize);

/// A renderer for one volume, keeping the caches derived from it and from the
/// transfer function, each keyed by what it was built from.
#[derive(Debug)]
pub struct Renderer {
    dims: [usize; 3],
    tf: TransferFunction,
    tf_version: u64,
    lut: Lut,
    minmax: MinMaxGrid,
    /// L∞ distance to the nearest visible block, per block (key: TF version).
    occupancy: Keyed<u64, Vec<u8>>,
    /// Per block and per cell, whether the interval model may see anything
    /// there (`None`: blocks not a power of two wide).
    interval_occupancy: Keyed<(u64, Vec<Interval>), Option<Occupancy>>,
    /// Key: (TF version, segment length).
    preint: Keyed<(u64, f32), PreintTable>,
    step_lut: Keyed<(u64, f32), StepLut>,
    /// Gradient directions: depend on the volume only.
    normals: Keyed<(), NormalVolume>,
    /// Caches of the illumination models.
    illum: Caches,
    /// The pre-integrated table of ambient volume scattering, with a
    /// version that every new table bumps (the light caches depend on it).
    table: Option<(u64, Arc<AmbientTable>)>,
    table_version: u64,
    /// The element type of the volume the caches were built from.
    scalar: &'static str,
    interval: Keyed<IntervalKey, (Intervals, IntervalTable)>,
    /// The device copies of the volume and its tables (after a GPU frame).
    #[cfg(feature = "gpu")]
    gpu: Option<crate::gpu::ea::EaCaches>,
}

impl Renderer {
    pub fn new<T: Scalar>(grid: &Grid<T>, tf: TransferFunction) -> Self {
        Self {
            dims: grid.dims(),
            lut: Lut::new(&tf, Lut::DEFAULT_SIZE),
            tf,
            tf_version: 0,
            minmax: MinMaxGrid::new(grid, MinMaxGrid::DEFAULT_BLOCK),
            occupancy: Keyed::default(),
            interval_occupancy: Keyed::default(),
            preint: Keyed::default(),
            step_lut: Keyed::default(),
            normals: Keyed::default(),
            illum: Caches::new(),
            table: None,
            table_version: 0,
            scalar: T::NAME,
            interval: Keyed::default(),
            #[cfg(feature = "gpu")]
            gpu: None,
        }
    }

    /// The table the ambient model looks up (its g range and albedo fix
    /// what the model can render).
    pub fn set_ambient_table(&mut self, table: Arc<AmbientTable>) {
        self.table_version += 1;
        self.table = Some((self.table_version, table));
    }

    pub fn illum_stats(&self) -> IllumStats {
        self.illum.stats()
    }

    /// How often each illumination cache was built on the GPU (zeros
    /// before the first illuminated GPU frame).
    pub fn gpu_illum_stats(&self) -> IllumStats {
        #[cfg(feature = "gpu")]
        if let Some(c) = &self.gpu {
            return c.illum_stats();
        }
        IllumStats::default()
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
        CacheStats {
            minmax_builds: 1,
            classification_builds: self.occupancy.builds(),
            preintegration_builds: self.preint.builds(),
            normal_builds: self.normals.builds(),
            interval_table_builds: self.interval.builds(),
            interval_classification_builds: self.interval_occupancy.builds(),
        }
    }

    /// Render `opts.region()` of the image (the whole image by default):
    /// `height × width × 4` linear, premultiplied RGBA of the region, row 0
    /// at the top, bitwise the pixels of the full image. `grid` must be the
    /// volume the renderer was made for.
    pub fn render<T: Scalar>(
        &mut self,
        grid: &Grid<T>,
        camera: &Camera,
        opts: &RenderOptions,
        cancel: &Cancel,
    ) -> Result<Image> {
        opts.validate()?;
        ensure_shape!(
            grid.dims() == self.dims && T::NAME == self.scalar,
            "volume",
            format!(
                "the renderer's volume: {} of dims {:?}",
                self.scalar, self.dims
            ),
            format!("{} of dims {:?}", T::NAME, grid.dims())
        );
        // A window of a larger volume (sort-first): its voxel frame.
        let windowed;
        let grid = match opts.domain {
            Some(d) => {
                windowed = grid.within(d.origin, d.dims)?;
                // The shadow model's cache over a window is the whole
                // volume's where the window holds the light paths (hybrid
                // partitioning); the others average over neighbourhoods
                // that cross any window's faces.
                let averaging = matches!(&opts.model,
                    Model::Illumination(il) if il.kind != crate::illum::Kind::Shadow);
                ensure_value!(
                    !windowed.is_window() || !averaging,
                    "domain",
                    "the whole volume for the ao and ambient models: their caches average \
                     over neighbourhoods across the window's faces",
                    format!("a window of {:?} samples in {:?}", grid.dims(), d.dims)
                );
                &windowed
            }
            None => grid,
        };
        let region = opts.region();
        let image = match &opts.model {
            Model::Ea { preintegrated } => {
                self.render_ea(grid, camera, opts, *preintegrated, None, region, cancel)
            }
            Model::Illumination(il) => {
                self.render_illuminated(grid, camera, opts, il, region, cancel)
            }
            Model::Interval(iv) => self.render_interval(grid, camera, opts, iv, region, cancel),
        }?;
        if opts.check_finite {
            image.check_finite()?;
        }
        Ok(image)
    }

    /// Emission–absorption; `packets` forces the packet (`Some(true)`) or
    /// the portable path (`Some(false)`), else [`crate::cpu`] decides.
    #[allow(clippy::too_many_arguments)]
    fn render_ea<T: Scalar>(
        &mut self,
        grid: &Grid<T>,
        camera: &Camera,
        opts: &RenderOptions,
        preintegrated: bool,
        packets: Option<bool>,
        region: Region,
        cancel: &Cancel,
    ) -> Result<Image> {
        let dt = opts.step * grid.min_spacing();
        let (tf_version, lut, tf) = (self.tf_version, &self.lut, &self.tf);
        let classify = if preintegrated {
            Classify::Preintegrated(self.preint.get_or_build((tf_version, dt), || {
                PreintTable::new(tf, dt, PreintTable::DEFAULT_SIZE)
            })?)
        } else {
            Classify::Steps(
                self.step_lut
                    .get_or_build((tf_version, dt), || Ok(StepLut::new(lut, dt)))?,
            )
        };
        let minmax = &self.minmax;
        let occupancy = occupancy(&mut self.occupancy, opts, tf_version, minmax, lut)?;
        let normals = normals(&mut self.normals, opts, grid)?;
        if opts.device == Device::Gpu {
            #[cfg(feature = "gpu")]
            {
                let frame = gpu_frame(grid, camera, opts, dt, classify, tf_version, region);
                let frame = crate::gpu::ea::EaFrame {
                    normals,
                    occupancy: occupancy.map(|o| (o, minmax.dims, minmax.block, tf_version)),
                    ..frame
                };
                return render_gpu(
                    &mut self.gpu,
                    grid,
                    &frame,
                    crate::gpu::ea::ModelFrame::Ea,
                    region,
                    cancel,
                );
            }
            #[cfg(not(feature = "gpu"))]
            return Err(crate::gpu::unavailable());
        }
        let packets = packets.unwrap_or_else(|| simd_fits(grid.data().len()));
        let ea = Ea {
            grid,
            camera,
            opts,
            dt,
            classify,
            normals,
            lighting: opts.shading.as_ref().map(Lighting::new),
            minmax,
            occupancy,
            packets,
            gather: packets && crate::cpu::fast_gathers(),
        };
        ea.render(region, cancel)
    }

    fn render_illuminated<T: Scalar>(
        &mut self,
        grid: &Grid<T>,
        camera: &Camera,
        opts: &RenderOptions,
        il: &Illumination,
        region: Region,
        cancel: &Cancel,
    ) -> Result<Image> {
        let dt = opts.step * grid.min_spacing();
        let (tf_version, lut) = (self.tf_version, &self.lut);
        let step_lut = self
            .step_lut
            .get_or_build((tf_version, dt), || Ok(StepLut::new(lut, dt)))?;
        let minmax = &self.minmax;
        let occupancy = occupancy(&mut self.occupancy, opts, tf_version, minmax, lut)?;
        let normals = normals(&mut self.normals, opts, grid)?;
        if opts.device == Device::Gpu {
            #[cfg(feature = "gpu")]
            {
                use crate::gpu::illum::{IllumFrame, Lattice};
                il.validate()?;
                let frame = gpu_frame(
                    grid,
                    camera,
                    opts,
                    dt,
                    Classify::Steps(step_lut),
                    tf_version,
                    region,
                );
                let frame = crate::gpu::ea::EaFrame {
                    normals,
                    occupancy: occupancy.map(|o| (o, minmax.dims, minmax.block, tf_version)),
                    ..frame
                };
                let lights: Vec<_> = il
                    .lights
                    .iter()
                    .map(crate::illum::SceneLight::new)
                    .collect();
                let b = grid.whole_bounds();
                let illum = IllumFrame {
                    illum: il,
                    lights: &lights,
                    tf_version,
                    lut,
                    table: self.table.as_ref().map(|(v, t)| (*v, &**t)),
                    voxels: Lattice::over(grid, 1.0, 1),
                    light: Lattice::over(grid, il.light_scale(), 1),
                    cache: Lattice::over(grid, il.cache_scale, 1),
                    bounds: (b.lo.to_array(), b.hi.to_array()),
                    spacing: grid.spacing().to_array(),
                    radius_world: il.radius * grid.min_spacing(),
                };
                return render_gpu(
                    &mut self.gpu,
                    grid,
                    &frame,
                    crate::gpu::ea::ModelFrame::Illuminated(&illum),
                    region,
                    cancel,
                );
            }
            #[cfg(not(feature = "gpu"))]
            return Err(crate::gpu::unavailable());
        }
        let prep = self.illum.prepare(
            grid,
            lut,
            tf_version,
            il,
            self.table.as_ref().map(|(v, t)| (*v, &**t)),
            match &opts.own {
                Some(Own::Convex(planes)) => Some(planes.as_slice()),
                _ => None,
            },
            cancel,
        )?;
        let lighting = opts.shading.as_ref().map(Lighting::new);
        let scene = Illuminated {
            grid,
            camera,
            opts,
            dt,
            step_lut,
            normals,
            lighting: lighting.as_ref(),
            minmax,
            occupancy,
            classify8: simd_fits(grid.data().len()),
            simd_ambient: crate::cpu::avx2()
                && il.kind == Kind::Ambient
                && il.albedo > 0.0
                && il.ao_fill == 0.0
                && opts.shading.is_none()
                && matches!(prep.caches, ModelCaches::Ambient { lit, .. } if simd_fits(lit.data.len())),
            prep: &prep,
        };
        scene.render(region, cancel)
    }

    fn render_interval<T: Scalar>(
        &mut self,
        grid: &Grid<T>,
        camera: &Camera,
        opts: &RenderOptions,
        iv: &IntervalOptions,
        region: Region,
        cancel: &Cancel,
    ) -> Result<Image> {
        let sp = grid.spacing();
        let d_max = 3f32.sqrt() * sp.x.max(sp.y).max(sp.z);
        let (tf_version, lut, tf, minmax) = (self.tf_version, &self.lut, &self.tf, &self.minmax);
        let key = (tf_version, iv.intervals.clone(), d_max, iv.table);
        #[cfg(feature = "gpu")]
        let key_of_table = key.clone();
        let (ivs, table) = self.interval.get_or_build(key, || {
            // The table spans the data, the transfer function and the intervals.
            let (mut lo, mut hi) = tf.domain();
            for r in &minmax.ranges {
                (lo, hi) = (lo.min(r[0]), hi.max(r[1]));
            }
            for i in &iv.intervals {
                (lo, hi) = (lo.min(i.lo), hi.max(i.hi));
            }
            if hi <= lo {
                hi = lo + 1.0;
            }
            let ivs = Intervals::new(iv.intervals.clone(), (lo, hi), 1024)?;
            let table = IntervalTable::new(tf, &ivs, (lo, hi), d_max, iv.table, 32)?;
            Ok((ivs, table))
        })?;
        let normals = normals(&mut self.normals, opts, grid)?;
        // A block or cell can show something if the DVR part is visible in
        // its range or an interval or isosurface overlaps it. (Blocks are a
        // power of two wide: a shift finds a cell's block.)
        let occupied = if opts.empty_space_skipping && minmax.block.is_power_of_two() {
            self.interval_occupancy
                .get_or_build((tf_version, iv.intervals.clone()), || {
                    Ok(Occupancy::new(grid, minmax, lut, ivs))
                })?
                .as_ref()
        } else {
            None
        };
        if opts.device == Device::Gpu {
            #[cfg(feature = "gpu")]
            {
                // (The EA frame's per-step table is bound, not read.)
                let dt = opts.step * grid.min_spacing();
                let step_lut = self
                    .step_lut
                    .get_or_build((tf_version, dt), || Ok(StepLut::new(lut, dt)))?;
                let frame = gpu_frame(
                    grid,
                    camera,
                    opts,
                    dt,
                    Classify::Steps(step_lut),
                    tf_version,
                    region,
                );
                let frame = crate::gpu::ea::EaFrame { normals, ..frame };
                let [nx, ny, nz] = grid.dims();
                let iv_frame = crate::gpu::interval::IntervalFrame {
                    intervals: ivs,
                    table,
                    lut,
                    occupancy: occupied,
                    reconstruction: iv.reconstruction,
                    cells: [nx - 1, ny - 1, nz - 1],
                    table_key: key_of_table,
                };
                return render_gpu(
                    &mut self.gpu,
                    grid,
                    &frame,
                    crate::gpu::ea::ModelFrame::Interval(&iv_frame),
                    region,
                    cancel,
                );
            }
            #[cfg(not(feature = "gpu"))]
            return Err(crate::gpu::unavailable());
        }
        let lighting = opts.shading.as_ref().map(Lighting::new);
        let scene = IntervalScene {
            grid,
            camera,
            opts,
            reconstruction: iv.reconstruction,
            intervals: ivs,
            table,
            normals,
            lighting: lighting.as_ref(),
            lut,
            occupied,
        };
        scene.render(region, cancel)
    }
}

/// A GPU frame of `opts` (without normals or occupancy, which the caller
/// adds).
#[cfg(feature = "gpu")]
fn gpu_frame<'a>(
    grid: &Grid<impl Scalar>,
    camera: &'a Camera,
    opts: &RenderOptions,
    dt: f32,
    table: Classify<'a>,
    tf_version: u64,
    region: Region,
) -> crate::gpu::ea::EaFrame<'a> {
    let light = opts.shading.as_ref().map(|s| crate::gpu::ea::Light {
        ambient: s.ambient,
        diffuse: s.diffuse,
        specular: s.specular,
        shininess: s.shininess,
        head_light: s.head_light,
        // (Not Lighting::new: the GPU needs no x^shininess table.)
        lights: super::shading::toward_lights(s)
            .into_iter()
            .map(|(d, c)| (d.to_array(), c))
            .collect(),
    });
    let b = grid.whole_bounds();
    crate::gpu::ea::EaFrame {
        camera,
        width: opts.width,
        height: opts.height,
        region: [region.x0, region.y0, region.x1, region.y1],
        bounds: (b.lo.to_array(), b.hi.to_array(), grid.spacing().to_array()),
        dt,
        table,
        table_key: (tf_version, dt),
        light,
        normals: None,
        occupancy: None,
        exact: opts.gpu_filter == crate::gpu::Filter::Exact,
        early_termination: opts.early_termination,
        background: opts.background,
        jitter: opts.jitter,
        seed: opts.seed,
        exposure: opts.exposure,
    }
}

/// A frame on the GPU (emission–absorption, or `illum`'s model): the
/// device copies of the volume are made on the first GPU frame (and again
/// after a device loss).
#[cfg(feature = "gpu")]
fn render_gpu<T: Scalar>(
    cache: &mut Option<crate::gpu::ea::EaCaches>,
    grid: &Grid<T>,
    frame: &crate::gpu::ea::EaFrame,
    model: crate::gpu::ea::ModelFrame,
    region: Region,
    cancel: &Cancel,
) -> Result<Image> {
    use crate::gpu::ea::EaCaches;
    let start = std::time::Instant::now();
    if !cache.as_ref().is_some_and(|c| c.current()) {
        *cache = None;
        *cache = Some(EaCaches::new(grid)?);
    }
    let Some(c) = cache.as_mut() else {
        unreachable!("made above")
    };
    let pixels = c.render(frame, model, cancel)?;
    Ok(Image {
        region,
        pixels,
        tiles: vec![super::film::TileCost {
            region,
            samples: 0,
            nanos: start.elapsed().as_nanos() as u64,
        }],
    })
}

/// The occupancy grid a frame skips empty space with, if it does.
fn occupancy<'a>(
    cache: &'a mut Keyed<u64, Vec<u8>>,
    opts: &RenderOptions,
    tf_version: u64,
    minmax: &MinMaxGrid,
    lut: &Lut,
) -> Result<Option<&'a [u8]>> {
    if !opts.empty_space_skipping {
        return Ok(None);
    }
    let occ = cache.get_or_build(tf_version, || Ok(minmax.classify(lut)))?;
    Ok(Some(occ.as_slice()))
}

/// The normal volume a shaded frame reads (it depends on the volume only).
fn normals<'a, T: Scalar>(
    cache: &'a mut Keyed<(), NormalVolume>,
    opts: &RenderOptions,
    grid: &Grid<T>,
) -> Result<Option<&'a NormalVolume>> {
    match opts.shading {
        Some(_) => Ok(Some(
            cache.get_or_build((), || Ok(NormalVolume::new(grid)))?,
        )),
        None => Ok(None),
    }
}

/// Whether the AVX2 kernels run on data of `len` samples (their gathers
/// take `i32` offsets).
fn simd_fits(len: usize) -> bool {
    #[cfg(fieldray_x86)]
    {
        crate::cpu::avx2() && len < crate::simd::MAX_SAMPLES
    }
    #[cfg(not(fieldray_x86))]
    {
        let _ = len;
        false
    }
}

/// Render with fresh caches (the one-shot form of [`Renderer`]).
pub fn render<T: Scalar>(
    grid: &Grid<T>,
    tf: TransferFunction,
    camera: &Camera,
    opts: &RenderOptions,
    cancel: &Cancel,
) -> Result<Image> {
    Renderer::new(grid, tf).render(grid, camera, opts, cancel)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Projection;
    use crate::render::{DirectionalLight, Shading};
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
                    model: Model::Ea { preintegrated },
                    ..opts.clone()
                },
                &Cancel::new(),
            )
            .unwrap()
            .pixels;
            let alpha = 1.0 - (-0.9f32).exp();
            assert!((img[3] - alpha).abs() < 1e-4, "{} vs {alpha}", img[3]);
            assert!((img[0] - alpha).abs() < 1e-4);
        }
    }

    /// The CPU's image of `opts`, and how far the GPU's images through the
    /// texture unit and with `gpu_filter = exact` are from it.
    #[cfg(feature = "gpu")]
    fn on_three_devices(
        r: &mut Renderer,
        g: &Grid<f32>,
        cam: &Camera,
        opts: &RenderOptions,
    ) -> (Vec<f32>, f32, f32) {
        let mut render = |o: &RenderOptions| r.render(g, cam, o, &Cancel::new()).unwrap().pixels;
        let a = render(opts);
        let gpu = RenderOptions {
            device: Device::Gpu,
            ..opts.clone()
        };
        let b = render(&gpu);
        let c = render(&RenderOptions {
            gpu_filter: crate::gpu::Filter::Exact,
            ..gpu
        });
        let (d, de) = (max_diff(&a, &b), max_diff(&a, &c));
        (a, d, de)
    }

    /// The illumination models on the GPU: the CPU's image to float
    /// rounding with the kernel's own interpolation, within 2e-3 through the
    /// texture unit, for the shadow, AO and ambient models with point and
    /// directional lights, highlights, the fill light, emission, jitter and
    /// skipping (the ambient model's lagging cursor against the CPU's
    /// transmittance history); needs an adapter (CI: lavapipe).
    #[cfg(feature = "gpu")]
    #[test]
    #[ignore = "needs a GPU adapter (CI installs lavapipe and runs it with --ignored)"]
    fn the_gpu_renders_the_cpu_illumination() {
        use crate::illum::{Kind, Light};
        let n = 20;
        let data = sphere(n);
        let g = Grid::new(&data, [n; 3], [1.0, 1.1, 0.9], [0.0; 3]).unwrap();
        let axes = crate::illum::table::Axes {
            n_theta: 16,
            n_tau: 16,
            n_g: 3,
            tau_max: 20.0,
            g_min: -0.5,
            g_max: 0.5,
        };
        let table = Arc::new(AmbientTable::compute(axes, 0.9, 64, 1, &Cancel::new()).unwrap());
        let lights = vec![
            Light::Directional {
                direction: [0.35, 0.61, -0.71],
                color: [1.0, 0.9, 0.8],
            },
            Light::Point {
                position: [25.0, -10.0, 30.0],
                color: [0.4, 0.5, 0.9],
            },
        ];
        let shading = Shading::default();
        let mut r = Renderer::new(&g, tf());
        r.set_ambient_table(table);
        let mut worst = 0.0f32;
        for (kind, g_hg, ao_fill, emission, albedo, shaded, jitter, skip) in [
            (Kind::Shadow, 0.3, 0.0, 0.0, 0.9, false, false, true),
            (Kind::Shadow, -0.2, 0.0, 0.5, 0.6, true, true, false),
            (Kind::Ao, 0.0, 0.0, 0.2, 0.9, true, false, true),
            (Kind::Ao, 0.0, 0.0, 0.0, 0.9, false, true, true),
            (Kind::Ambient, 0.0, 0.0, 0.0, 0.9, false, false, true),
            (Kind::Ambient, 0.4, 0.5, 0.3, 0.7, true, true, true),
            (Kind::Ambient, -0.3, 0.0, 0.0, 0.9, false, true, false),
            (Kind::Ambient, 0.0, 0.0, 1.0, 0.0, true, false, true),
        ] {
            for radius in [1.5, 4.0] {
                let opts = RenderOptions {
                    width: 33,
                    height: 27,
                    model: Model::Illumination(Illumination {
                        kind,
                        lights: lights.clone(),
                        g: g_hg,
                        radius,
                        albedo,
                        emission,
                        ao_fill,
                        cache_scale: 0.7,
                        shadow_step: 0.8,
                    }),
                    shading: shaded.then(|| shading.clone()),
                    jitter,
                    seed: 11,
                    empty_space_skipping: skip,
                    background: [0.1, 0.2, 0.3, 0.5],
                    ..Default::default()
                };
                let (a, d, de) = on_three_devices(&mut r, &g, &camera(n), &opts);
                let what = format!(
                    "{kind:?} g={g_hg} fill={ao_fill} emission={emission} shaded={shaded} \
                     jitter={jitter} skip={skip} r={radius}"
                );
                assert!(d < 2e-3, "{what}: max difference {d}");
                assert!(de < 1e-4, "{what}, exact: max difference {de}");
                assert!(
                    a.chunks(4).filter(|p| p[3] > 0.3).count() > 20,
                    "{what}: a blank image"
                );
                worst = worst.max(d);
            }
        }
        eprintln!("largest GPU - CPU difference (illumination): {worst}");
        // The device caches are keyed as the CPU's: new lights rebuild only
        // the light caches, a new transfer function all of them, and the
        // CPU's caches are not built for GPU frames.
        let mut r = Renderer::new(&g, tf());
        r.set_ambient_table(Arc::new(
            AmbientTable::compute(axes, 0.9, 16, 1, &Cancel::new()).unwrap(),
        ));
        let ambient = |lights: Vec<Light>| RenderOptions {
            width: 16,
            height: 16,
            device: Device::Gpu,
            model: Model::Illumination(Illumination {
                lights,
                ao_fill: 0.3,
                radius: 3.0,
                ..Default::default()
            }),
            ..Default::default()
        };
        let cam = camera(n);
        let frame = |r: &mut Renderer, o: &RenderOptions| {
            r.render(&g, &cam, o, &Cancel::new()).unwrap();
            let s = r.gpu_illum_stats();
            [
                s.extinction_builds,
                s.ambient_extinction_builds,
                s.occlusion_builds,
                s.radiance_builds,
            ]
        };
        assert_eq!(frame(&mut r, &ambient(lights.clone())), [1, 1, 1, 1]);
        assert_eq!(frame(&mut r, &ambient(lights.clone())), [1, 1, 1, 1]);
        assert_eq!(frame(&mut r, &ambient(lights[..1].to_vec())), [1, 1, 1, 2]);
        r.set_transfer_function(
            TransferFunction::new(vec![ControlPoint {
                s: 0.5,
                rgb: [1.0; 3],
                sigma_t: 0.2,
            }])
            .unwrap(),
        );
        assert_eq!(frame(&mut r, &ambient(lights[..1].to_vec())), [2, 2, 2, 3]);
        assert_eq!(r.illum_stats(), crate::illum::IllumStats::default());
    }

    /// The interval model on the GPU: the CPU's image to float rounding
    /// for every reconstruction, with intervals, isosurfaces (shaded or
    /// not), DVR between them, and empty space skipped or walked; needs an
    /// adapter (CI: lavapipe).
    #[cfg(feature = "gpu")]
    #[test]
    #[ignore = "needs a GPU adapter (CI installs lavapipe and runs it with --ignored)"]
    fn the_gpu_renders_the_cpu_intervals() {
        use crate::interval::Reconstruction;
        let n = 20;
        let data = sphere(n);
        let g = Grid::new(&data, [n; 3], [1.0, 1.1, 0.9], [0.0; 3]).unwrap();
        let list = vec![
            Interval {
                lo: 0.3,
                hi: 0.45,
                color: [0.2, 0.9, 0.3],
                alpha: 0.6,
            },
            Interval {
                lo: 0.6,
                hi: 0.6,
                color: [0.9, 0.9, 0.9],
                alpha: 0.5,
            },
            Interval {
                lo: 0.7,
                hi: 0.8,
                color: [0.9, 0.3, 0.2],
                alpha: 0.9,
            },
        ];
        let mut r = Renderer::new(&g, tf());
        let mut worst = 0.0f32;
        for reconstruction in [
            Reconstruction::None,
            Reconstruction::Explicit,
            Reconstruction::Cubic,
        ] {
            for (intervals, shaded, skip) in [
                (list.clone(), false, true),
                (list.clone(), true, false),
                (list[1..2].to_vec(), true, true),
                (Vec::new(), false, true),
            ] {
                let opts = RenderOptions {
                    width: 31,
                    height: 27,
                    model: Model::Interval(IntervalOptions {
                        intervals: intervals.clone(),
                        reconstruction,
                        table: 32,
                    }),
                    shading: shaded.then(Shading::default),
                    empty_space_skipping: skip,
                    background: [0.1, 0.2, 0.3, 0.5],
                    ..Default::default()
                };
                let (a, d, de) = on_three_devices(&mut r, &g, &camera(n), &opts);
                let what = format!(
                    "{reconstruction:?} {} intervals shaded={shaded} skip={skip}",
                    intervals.len()
                );
                assert!(d < 2e-3, "{what}: max difference {d}");
                assert!(de < 2e-3, "{what}, exact: max difference {de}");
                assert!(
                    a.chunks(4).filter(|p| p[3] > 0.3).count() > 20,
                    "{what}: a blank image"
                );
                worst = worst.max(d).max(de);
            }
        }
        eprintln!("largest GPU - CPU difference (intervals): {worst}");
        // A renderer of another volume compiles nothing again: the
        // pipelines and layouts are the device's.
        let made = crate::gpu::Gpu::shared().unwrap().memo_len();
        let other = sphere(12);
        let g2 = Grid::new(&other, [12; 3], [1.0; 3], [0.0; 3]).unwrap();
        let mut r2 = Renderer::new(&g2, tf());
        for model in [
            Model::Ea {
                preintegrated: false,
            },
            Model::Interval(IntervalOptions {
                intervals: list.clone(),
                reconstruction: Reconstruction::Cubic,
                table: 32,
            }),
        ] {
            let o = RenderOptions {
                width: 8,
                height: 8,
                model,
                device: Device::Gpu,
                ..Default::default()
            };
            r2.render(&g2, &camera(12), &o, &Cancel::new()).unwrap();
        }
        assert_eq!(crate::gpu::Gpu::shared().unwrap().memo_len(), made);
    }

    /// The GPU's image is the CPU's to float rounding and the texture
    /// unit's filter (2e-3 per channel, as the GPU issue asks) for every
    /// sample type, classification, shading, jitter, skipping, projection
    /// and a region; needs an adapter (CI: lavapipe).
    #[cfg(feature = "gpu")]
    #[test]
    #[ignore = "needs a GPU adapter (CI installs lavapipe and runs it with --ignored)"]
    fn the_gpu_renders_the_cpu_image() {
        let n = 20;
        let f = sphere(n);
        let u8s: Vec<u8> = f.iter().map(|v| (v * 255.0).round() as u8).collect();
        let u16s: Vec<u16> = f.iter().map(|v| (v * 60000.0).round() as u16).collect();
        let scaled = |k: f32| {
            let mut pts = tf().points().to_vec();
            for p in &mut pts {
                p.s *= k;
            }
            TransferFunction::new(pts).unwrap()
        };
        let shading = Shading {
            lights: vec![DirectionalLight {
                direction: [1.0, 0.5, -0.3],
                color: [0.8, 0.9, 1.0],
            }],
            ..Default::default()
        };
        let ortho = Camera::new(
            [9.5, -60.0, 9.5],
            [9.5, 9.5, 9.5],
            [0.0, 0.0, 1.0],
            Projection::Orthographic { height: 22.0 },
        )
        .unwrap();
        let mut worst = 0.0f32;
        for (ti, kind) in ["f32", "u8", "u16"].into_iter().enumerate() {
            for preintegrated in [false, true] {
                for (shaded, jitter, skip) in [
                    (false, false, true),
                    (true, true, true),
                    (true, false, false),
                ] {
                    for cam in [camera(n), ortho] {
                        let opts = RenderOptions {
                            width: 37,
                            height: 29,
                            region: (ti == 1).then_some(Region {
                                x0: 3,
                                y0: 5,
                                x1: 30,
                                y1: 21,
                            }),
                            model: Model::Ea { preintegrated },
                            shading: shaded.then(|| shading.clone()),
                            jitter,
                            seed: 7,
                            empty_space_skipping: skip,
                            background: [0.1, 0.2, 0.3, 0.5],
                            ..Default::default()
                        };
                        let gpu_opts = RenderOptions {
                            device: Device::Gpu,
                            ..opts.clone()
                        };
                        let exact_opts = RenderOptions {
                            gpu_filter: crate::gpu::Filter::Exact,
                            ..gpu_opts.clone()
                        };
                        let both = |r: &mut Renderer, g: &dyn Fn(&mut Renderer, &RenderOptions) -> Image| {
                            let exact = g(r, &exact_opts).pixels;
                            (g(r, &opts).pixels, g(r, &gpu_opts).pixels, exact)
                        };
                        let (a, b, exact) = match kind {
                            "f32" => {
                                let g = Grid::new(&f, [n; 3], [1.0, 1.1, 0.9], [0.0; 3]).unwrap();
                                let mut r = Renderer::new(&g, tf());
                                both(&mut r, &|r, o| {
                                    r.render(&g, &cam, o, &Cancel::new()).unwrap()
                                })
                            }
                            "u8" => {
                                let g = Grid::new(&u8s, [n; 3], [1.0; 3], [0.0; 3]).unwrap();
                                let mut r = Renderer::new(&g, scaled(255.0));
                                both(&mut r, &|r, o| {
                                    r.render(&g, &cam, o, &Cancel::new()).unwrap()
                                })
                            }
                            _ => {
                                let g = Grid::new(&u16s, [n; 3], [1.0; 3], [0.0; 3]).unwrap();
                                let mut r = Renderer::new(&g, scaled(60000.0));
                                both(&mut r, &|r, o| {
                                    r.render(&g, &cam, o, &Cancel::new()).unwrap()
                                })
                            }
                        };
                        assert_eq!(a.len(), b.len());
                        let d = max_diff(&a, &b);
                        // Texture units filter with fixed-point weights
                        // (8 fractional bits on most GPUs, and on lavapipe
                        // for unorm8; lavapipe filters float32 and unorm16
                        // in float): a sample may move by |Δv| / 512 of its
                        // cell's range, which this steep transfer function
                        // turns into up to 5e-3.
                        let tol = if kind == "u8" { 1e-2 } else { 2e-3 };
                        assert!(
                            d < tol,
                            "{kind} preint={preintegrated} shaded={shaded} jitter={jitter} \
                             skip={skip}: max difference {d}"
                        );
                        // Interpolated in the kernel: the CPU's image to
                        // float rounding, for every format.
                        let de = max_diff(&a, &exact);
                        assert!(de < 1e-4, "{kind} exact: max difference {de}");
                        // Not a blank image: the comparison means something.
                        assert!(a.chunks(4).filter(|p| p[3] > 0.6).count() > 20);
                        worst = worst.max(d);
                    }
                }
            }
        }
        eprintln!("largest GPU - CPU difference: {worst}");
        // On an axis-aligned view whose samples sit on voxel centres the
        // filter's weights are 0 or 1: the images agree to float rounding
        // whatever the filter's precision.
        let centred = Camera::new(
            [9.5, -50.0, 9.5],
            [9.5, 9.5, 9.5],
            [0.0, 0.0, 1.0],
            Projection::Orthographic { height: 20.0 },
        )
        .unwrap();
        let g = Grid::new(&u8s, [n; 3], [1.0; 3], [0.0; 3]).unwrap();
        let mut r = Renderer::new(&g, scaled(255.0));
        for preintegrated in [false, true] {
            let opts = RenderOptions {
                width: 20,
                height: 20,
                step: 1.0,
                model: Model::Ea { preintegrated },
                shading: Some(shading.clone()),
                ..Default::default()
            };
            let a = r
                .render(&g, &centred, &opts, &Cancel::new())
                .unwrap()
                .pixels;
            let gpu = RenderOptions {
                device: Device::Gpu,
                ..opts
            };
            let b = r.render(&g, &centred, &gpu, &Cancel::new()).unwrap().pixels;
            let d = max_diff(&a, &b);
            assert!(d < 1e-5, "voxel centres, preint={preintegrated}: {d}");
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
                model: Model::Ea { preintegrated },
                early_termination: 2.0,
                ..Default::default()
            };
            let a = render(&g, tf(), &camera(n), &base, &Cancel::new())
                .unwrap()
                .pixels;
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
            .unwrap()
            .pixels;
            assert!(a.iter().any(|&v| v > 0.05));
            assert!(max_diff(&a, &b) < 1e-5, "{}", max_diff(&a, &b));
        }
    }

    /// The ray packets against the portable per-ray path (itself checked
    /// against the NumPy reference): partial packets and tiles, jitter,
    /// shading with directional lights, early termination, no skipping, an
    /// orthographic camera, an eye inside the volume, anisotropic spacing.
    #[cfg(fieldray_x86)]
    #[test]
    #[cfg_attr(not(fieldray_host_avx2), ignore = "this CPU has no AVX2 + FMA")]
    fn ray_packets_match_the_portable_path() {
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
    #[cfg(fieldray_x86)]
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
        let mut run = |packets| {
            r.render_ea(g, cam, o, false, Some(packets), o.region(), &Cancel::new())
                .unwrap()
                .pixels
        };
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
            model: Model::Ea {
                preintegrated: true,
            },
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
                ..Default::default()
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
                ..Default::default()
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

    /// Exposure scales the volume's light only: with a background, the
    /// result is `exposure · L + T · background`, the opacity unchanged.
    #[test]
    fn exposure_scales_the_light_not_the_opacity_or_the_background() {
        let n = 12;
        let data = sphere(n);
        let g = Grid::new(&data, [n; 3], [1.0; 3], [0.0; 3]).unwrap();
        let iv = Model::Interval(IntervalOptions {
            intervals: vec![Interval {
                lo: 0.4,
                hi: 0.5,
                color: [0.2, 0.9, 0.3],
                alpha: 0.6,
            }],
            reconstruction: crate::interval::Reconstruction::Cubic,
            table: 16,
        });
        let shadow = Model::Illumination(Illumination {
            kind: Kind::Shadow,
            ..Default::default()
        });
        for model in [Model::default(), shadow, iv] {
            for shading in [None, Some(Shading::default())] {
                let base = RenderOptions {
                    width: 9,
                    height: 7,
                    shading,
                    model: model.clone(),
                    background: [0.2, 0.3, 0.4, 1.0],
                    ..Default::default()
                };
                let mut r = Renderer::new(&g, tf());
                let mut at = |exposure: f32, background| {
                    let o = RenderOptions {
                        exposure,
                        background,
                        ..base.clone()
                    };
                    r.render(&g, &camera(n), &o, &Cancel::new()).unwrap().pixels
                };
                let (one, two) = (at(1.0, [0.0; 4]), at(2.0, [0.0; 4]));
                let lit = at(2.0, base.background);
                assert!(one.iter().skip(3).step_by(4).any(|&a| a > 0.05));
                for ((p, q), b) in one.chunks(4).zip(two.chunks(4)).zip(lit.chunks(4)) {
                    assert_eq!(p[3], q[3]);
                    for c in 0..3 {
                        assert_eq!(2.0 * p[c], q[c]);
                        let want = q[c] + (1.0 - p[3]) * base.background[c];
                        assert!((b[c] - want).abs() < 1e-6, "{} vs {want}", b[c]);
                    }
                }
            }
        }
        let bad = RenderOptions {
            exposure: 0.0,
            ..Default::default()
        };
        let e = render(&g, tf(), &camera(n), &bad, &Cancel::new()).unwrap_err();
        assert_eq!(e.arg(), Some("exposure"));
    }

    /// A pixel that overflows to infinity is refused, naming it, unless the
    /// frame asks to look at it (as `render_pixel` does).
    #[test]
    fn a_non_finite_pixel_is_refused_unless_asked_for() {
        let n = 12;
        let data = sphere(n);
        let g = Grid::new(&data, [n; 3], [1.0; 3], [0.0; 3]).unwrap();
        let blinding = RenderOptions {
            width: 9,
            height: 7,
            model: Model::Illumination(Illumination {
                kind: Kind::Shadow,
                albedo: 0.0,
                emission: 3e38,
                ..Default::default()
            }),
            exposure: 10.0,
            ..Default::default()
        };
        let mut r = Renderer::new(&g, tf());
        let e = r
            .render(&g, &camera(n), &blinding, &Cancel::new())
            .unwrap_err();
        let crate::Error::NonFinite { x, y } = e else {
            panic!("{e}")
        };
        let one = RenderOptions {
            region: Some(Region {
                x0: x,
                y0: y,
                x1: x + 1,
                y1: y + 1,
            }),
            check_finite: false,
            ..blinding
        };
        let px = r.render(&g, &camera(n), &one, &Cancel::new()).unwrap();
        assert!(px.pixels.iter().any(|v| !v.is_finite()));
    }

    #[test]
    fn a_volume_of_another_type_or_shape_is_refused() {
        let n = 6;
        let data = sphere(n);
        let g = Grid::new(&data, [n; 3], [1.0; 3], [0.0; 3]).unwrap();
        let mut r = Renderer::new(&g, tf());
        let bytes = vec![0u8; n * n * n];
        let other = Grid::new(&bytes, [n; 3], [1.0; 3], [0.0; 3]).unwrap();
        let o = RenderOptions {
            width: 4,
            height: 4,
            ..Default::default()
        };
        let e = r
            .render(&other, &camera(n), &o, &Cancel::new())
            .unwrap_err();
        assert_eq!(e.arg(), Some("volume"), "{e}");
        let small = Grid::new(&data[..5 * 6 * 6], [6, 6, 5], [1.0; 3], [0.0; 3]).unwrap();
        let e = r
            .render(&small, &camera(n), &o, &Cancel::new())
            .unwrap_err();
        assert_eq!(e.arg(), Some("volume"), "{e}");
        assert!(r.render(&g, &camera(n), &o, &Cancel::new()).is_ok());
    }

    #[test]
    fn bad_options_are_errors_naming_the_argument() {
        let n = 4;
        let data = vec![0u8; n * n * n];
        let g = Grid::new(&data, [n, n, n], [1.0; 3], [0.0; 3]).unwrap();
        let region = |x0, y0, x1, y1| Some(Region { x0, y0, x1, y1 });
        for (o, arg) in [
            (
                RenderOptions {
                    step: 0.0,
                    ..Default::default()
                },
                "step",
            ),
            (
                RenderOptions {
                    width: 0,
                    ..Default::default()
                },
                "size",
            ),
            (
                RenderOptions {
                    step: f32::NAN,
                    ..Default::default()
                },
                "step",
            ),
            (
                RenderOptions {
                    background: [0.0, 0.0, 0.0, 2.0],
                    ..Default::default()
                },
                "background",
            ),
            (
                RenderOptions {
                    region: region(4, 0, 4, 8),
                    ..Default::default()
                },
                "region",
            ),
            (
                RenderOptions {
                    region: region(0, 0, 8, 513),
                    ..Default::default()
                },
                "region",
            ),
            (
                RenderOptions {
                    early_termination: -1.0,
                    ..Default::default()
                },
                "early_termination",
            ),
            (
                RenderOptions {
                    shading: Some(Shading {
                        lights: vec![DirectionalLight {
                            direction: [0.0; 3],
                            color: [1.0; 3],
                        }],
                        ..Default::default()
                    }),
                    ..Default::default()
                },
                "lights.direction",
            ),
            (
                RenderOptions {
                    model: Model::Illumination(Illumination {
                        g: 1.0,
                        ..Default::default()
                    }),
                    ..Default::default()
                },
                "g",
            ),
        ] {
            let e = render(&g, tf(), &camera(n), &o, &Cancel::new()).unwrap_err();
            assert_eq!(e.arg(), Some(arg), "{e}");
        }
    }

    /// Every model and reconstruction, jittered and shaded: a region is
    /// bitwise the crop of the full image, its tiles cover it, and the
    /// tiles that see the volume report samples.
    #[test]
    fn a_region_is_bitwise_the_crop_of_the_full_image_for_every_model() {
        let n = 16;
        let data = sphere(n);
        let g = Grid::new(&data, [n; 3], [1.0, 0.9, 1.1], [0.0; 3]).unwrap();
        let axes = crate::illum::table::Axes {
            n_theta: 8,
            n_tau: 8,
            n_g: 1,
            tau_max: 20.0,
            g_min: 0.0,
            g_max: 0.0,
        };
        let table = AmbientTable::compute(axes, 0.9, 16, 1, &Cancel::new()).unwrap();
        let illum = |kind| {
            Model::Illumination(Illumination {
                kind,
                radius: 2.0,
                ..Default::default()
            })
        };
        let interval = |reconstruction| {
            Model::Interval(IntervalOptions {
                intervals: vec![
                    Interval {
                        lo: 0.5,
                        hi: 0.6,
                        color: [0.2, 0.9, 0.3],
                        alpha: 0.5,
                    },
                    Interval {
                        lo: 0.3,
                        hi: 0.3,
                        color: [0.9, 0.9, 0.9],
                        alpha: 0.4,
                    },
                ],
                reconstruction,
                table: 16,
            })
        };
        use crate::interval::Reconstruction as R;
        let models = [
            Model::Ea {
                preintegrated: false,
            },
            Model::Ea {
                preintegrated: true,
            },
            illum(Kind::Shadow),
            illum(Kind::Ao),
            illum(Kind::Ambient),
            interval(R::None),
            interval(R::Explicit),
            interval(R::Cubic),
        ];
        let mut r = Renderer::new(&g, tf());
        r.set_ambient_table(Arc::new(table));
        for model in models {
            for shading in [None, Some(Shading::default())] {
                let full = RenderOptions {
                    width: 29,
                    height: 23,
                    jitter: true,
                    seed: 7,
                    shading,
                    model: model.clone(),
                    ..Default::default()
                };
                let whole = r.render(&g, &camera(n), &full, &Cancel::new()).unwrap();
                assert!(whole.pixels.iter().skip(3).step_by(4).any(|&a| a > 0.05));
                for reg in [
                    Region {
                        x0: 3,
                        y0: 5,
                        x1: 22,
                        y1: 18,
                    },
                    Region {
                        x0: 13,
                        y0: 11,
                        x1: 14,
                        y1: 12,
                    },
                    Region {
                        x0: 0,
                        y0: 0,
                        x1: 29,
                        y1: 23,
                    },
                ] {
                    let o = RenderOptions {
                        region: Some(reg),
                        ..full.clone()
                    };
                    let part = r.render(&g, &camera(n), &o, &Cancel::new()).unwrap();
                    assert_eq!(part.pixels.len(), reg.width() * reg.height() * 4);
                    for y in 0..reg.height() {
                        let a = &part.pixels[y * reg.width() * 4..][..reg.width() * 4];
                        let b =
                            &whole.pixels[((y + reg.y0) * 29 + reg.x0) * 4..][..reg.width() * 4];
                        assert!(
                            a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits()),
                            "row {y} of {reg:?}, {model:?}"
                        );
                    }
                    let area: usize = part
                        .tiles
                        .iter()
                        .map(|t| t.region.width() * t.region.height())
                        .sum();
                    assert_eq!(area, reg.width() * reg.height());
                }
                assert!(whole.tiles.iter().any(|t| t.samples > 0));
            }
        }
    }
}
