//! Bindings of `fieldray::render`: the renderer object, its typed frame
//! options, and pre-integration.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::camera::{Camera, Projection};
use fieldray::geometry::{Aabb, V3};
use fieldray::gpu::{Device, Filter};
use fieldray::grid::{Grid, Scalar};
use fieldray::illum::table::{AmbientTable, Axes};
use fieldray::illum::{Illumination, Kind, Light};
use fieldray::interval::{Interval, Reconstruction};
use fieldray::render::{
    DirectionalLight, Domain, HalfSpace, Image, IntervalOptions, Model, Own, Region, RenderOptions,
    Renderer, Shading,
};
use fieldray::transfer::{ControlPoint, PreintTable, TransferFunction};
use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Arc;

/// The three element types a volume may have without a converting copy.
#[derive(FromPyObject)]
enum VolumeArg<'py> {
    U8(PyReadonlyArray3<'py, u8>),
    U16(PyReadonlyArray3<'py, u16>),
    F32(PyReadonlyArray3<'py, f32>),
}

/// Call `$body` with `$slice: &[T]` and `$dims` for whichever dtype `$arg` holds.
macro_rules! with_volume {
    ($arg:expr, |$slice:ident, $dims:ident| $body:expr) => {
        match &$arg {
            VolumeArg::U8(a) => with_volume!(@one a, $slice, $dims, $body),
            VolumeArg::U16(a) => with_volume!(@one a, $slice, $dims, $body),
            VolumeArg::F32(a) => with_volume!(@one a, $slice, $dims, $body),
        }
    };
    (@one $a:ident, $slice:ident, $dims:ident, $body:expr) => {{
        let sh = $a.shape();
        let $dims = [sh[2], sh[1], sh[0]];
        let $slice = $a
            .as_slice()
            .map_err(|_| PyValueError::new_err("volume: expected a C-contiguous array"))?;
        $body
    }};
}

fn extract_volume<'py>(obj: &Bound<'py, PyAny>) -> PyResult<VolumeArg<'py>> {
    obj.extract::<VolumeArg>().map_err(|_| {
        PyTypeError::new_err(
            "volume: expected a 3-D numpy array of uint8, uint16 or float32 ([z, y, x])",
        )
    })
}

pub fn transfer_function(points: Vec<[f32; 5]>) -> PyResult<TransferFunction> {
    TransferFunction::new(
        points
            .into_iter()
            .map(|p| ControlPoint {
                s: p[0],
                rgb: [p[1], p[2], p[3]],
                sigma_t: p[4],
            })
            .collect(),
    )
    .map_err(to_pyerr)
}

/// `fieldray._native.Renderer(volume, spacing, origin, points, threads=None)`:
/// the caches of one volume. The volume is passed again to every render
/// (the renderer keeps no reference to it) and must have the same shape.
#[pyclass(name = "Renderer", module = "fieldray._native")]
pub struct PyRenderer {
    spacing: [f32; 3],
    origin: [f32; 3],
    inner: Renderer,
    pool: Option<rayon::ThreadPool>,
}

fn grid<'a, T: Scalar>(
    d: &'a [T],
    dims: [usize; 3],
    sp: [f32; 3],
    or: [f32; 3],
) -> PyResult<Grid<'a, T>> {
    Grid::new(d, dims, sp, or).map_err(to_pyerr)
}

/// The camera, read from a `fieldray.Camera`'s attributes.
#[derive(FromPyObject)]
struct CameraArg {
    eye: [f32; 3],
    target: [f32; 3],
    up: [f32; 3],
    fov: f32,
    orthographic: bool,
    ortho_height: f32,
}

impl CameraArg {
    fn camera(&self) -> PyResult<Camera> {
        let projection = if self.orthographic {
            Projection::Orthographic {
                height: self.ortho_height,
            }
        } else {
            Projection::Perspective { fov_deg: self.fov }
        };
        Camera::new(self.eye, self.target, self.up, projection).map_err(to_pyerr)
    }
}

/// Blinn–Phong coefficients and directional lights.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
struct ShadingArg {
    ambient: f32,
    diffuse: f32,
    specular: f32,
    shininess: f32,
    head_light: bool,
    /// `(direction, colour)` pairs.
    lights: Vec<([f32; 3], [f32; 3])>,
}

/// A light of the illumination models: `(kind, vector, colour)`, kind
/// "point" (vector = position) or "directional" (direction of travel).
type LightArg = (String, [f32; 3], [f32; 3]);

/// The illumination models' parameters.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
struct IllumArg {
    lights: Vec<LightArg>,
    g: f32,
    radius: f32,
    albedo: f32,
    emission: f32,
    ao_fill: f32,
    cache_scale: f32,
    shadow_step: f32,
}

/// The interval model's parameters: an interval is `(lo, hi, [r, g, b],
/// opacity)` (an isosurface where `lo == hi`).
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
struct IntervalArg {
    intervals: Vec<(f32, f32, [f32; 3], f32)>,
    reconstruction: String,
    interval_table: usize,
}

/// One frame's options, a dict from `fieldray.Renderer.render`: the keys are
/// the Python argument names, and the core's validator names them back.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
struct FrameArg {
    size: (usize, usize),
    region: Option<(usize, usize, usize, usize)>,
    domain: Option<([f32; 3], [usize; 3])>,
    own: Option<([f32; 3], [f32; 3])>,
    own_convex: Option<Vec<([f32; 3], f32, bool)>>,
    step: f32,
    shading: Option<ShadingArg>,
    preintegrated: bool,
    early_termination: f32,
    empty_space_skipping: bool,
    background: [f32; 4],
    jitter: bool,
    seed: u64,
    model: String,
    illumination: Option<IllumArg>,
    interval: Option<IntervalArg>,
    exposure: f32,
    check_finite: bool,
    device: String,
    gpu_filter: String,
}

impl FrameArg {
    fn options(self) -> PyResult<RenderOptions> {
        let model = match self.model.as_str() {
            "ea" => Model::Ea {
                preintegrated: self.preintegrated,
            },
            "shadow" | "ao" | "ambient" => {
                let kind = match self.model.as_str() {
                    "shadow" => Kind::Shadow,
                    "ao" => Kind::Ao,
                    _ => Kind::Ambient,
                };
                no_preintegration(self.preintegrated, &self.model)?;
                let il = self.illumination.ok_or_else(|| {
                    PyValueError::new_err("illumination: required by the illumination models")
                })?;
                Model::Illumination(illumination(kind, il)?)
            }
            "interval" => {
                no_preintegration(self.preintegrated, &self.model)?;
                let iv = self.interval.ok_or_else(|| {
                    PyValueError::new_err("interval: required by the interval model")
                })?;
                Model::Interval(interval(iv)?)
            }
            m => {
                return Err(PyValueError::new_err(format!(
                    "model: expected one of ea, shadow, ao, ambient, interval, got {m:?}"
                )))
            }
        };
        Ok(RenderOptions {
            width: self.size.0,
            height: self.size.1,
            region: self
                .region
                .map(|(x0, y0, x1, y1)| Region { x0, y0, x1, y1 }),
            domain: self.domain.map(|(origin, dims)| Domain { origin, dims }),
            own: match (self.own, self.own_convex) {
                (Some((lo, hi)), _) => Some(Own::Box(Aabb {
                    lo: V3::from_array(lo),
                    hi: V3::from_array(hi),
                })),
                (None, Some(planes)) => Some(Own::Convex(
                    planes
                        .into_iter()
                        .map(|(normal, offset, closed)| HalfSpace {
                            normal,
                            offset,
                            closed,
                        })
                        .collect(),
                )),
                (None, None) => None,
            },
            step: self.step,
            shading: self.shading.map(|s| Shading {
                ambient: s.ambient,
                diffuse: s.diffuse,
                specular: s.specular,
                shininess: s.shininess,
                head_light: s.head_light,
                lights: s
                    .lights
                    .into_iter()
                    .map(|(direction, color)| DirectionalLight { direction, color })
                    .collect(),
            }),
            early_termination: self.early_termination,
            empty_space_skipping: self.empty_space_skipping,
            background: self.background,
            jitter: self.jitter,
            seed: self.seed,
            model,
            exposure: self.exposure,
            check_finite: self.check_finite,
            device: match self.device.as_str() {
                "cpu" => Device::Cpu,
                "gpu" => Device::Gpu,
                d => {
                    return Err(PyValueError::new_err(format!(
                        "device: expected \"cpu\" or \"gpu\" (\"auto\" is resolved in Python), got {d:?}"
                    )))
                }
            },
            gpu_filter: match self.gpu_filter.as_str() {
                "hardware" => Filter::Hardware,
                "exact" => Filter::Exact,
                f => {
                    return Err(PyValueError::new_err(format!(
                        "gpu_filter: expected \"hardware\" or \"exact\", got {f:?}"
                    )))
                }
            },
        })
    }
}

fn no_preintegration(preintegrated: bool, model: &str) -> PyResult<()> {
    if preintegrated {
        return Err(PyValueError::new_err(format!(
            "preintegrated: expected False with model={model:?} \
             (pre-integration is emission-absorption only)"
        )));
    }
    Ok(())
}

fn illumination(kind: Kind, a: IllumArg) -> PyResult<Illumination> {
    let lights = a
        .lights
        .into_iter()
        .map(|(kind, v, color)| match kind.as_str() {
            "point" => Ok(Light::Point { position: v, color }),
            "directional" => Ok(Light::Directional {
                direction: v,
                color,
            }),
            k => Err(PyValueError::new_err(format!(
                "lights: expected 'point' or 'directional', got {k:?}"
            ))),
        })
        .collect::<PyResult<Vec<_>>>()?;
    Ok(Illumination {
        kind,
        lights,
        g: a.g,
        radius: a.radius,
        albedo: a.albedo,
        emission: a.emission,
        ao_fill: a.ao_fill,
        cache_scale: a.cache_scale,
        shadow_step: a.shadow_step,
    })
}

fn interval(a: IntervalArg) -> PyResult<IntervalOptions> {
    let reconstruction = match a.reconstruction.as_str() {
        "none" => Reconstruction::None,
        "explicit" => Reconstruction::Explicit,
        "cubic" => Reconstruction::Cubic,
        r => {
            return Err(PyValueError::new_err(format!(
                "reconstruction: expected one of none, explicit, cubic, got {r:?}"
            )))
        }
    };
    Ok(IntervalOptions {
        intervals: a
            .intervals
            .into_iter()
            .map(|(lo, hi, color, alpha)| Interval {
                lo,
                hi,
                color,
                alpha,
            })
            .collect(),
        reconstruction,
        table: a.interval_table,
    })
}

/// A tile's cost: `(x0, y0, x1, y1, samples, seconds)`.
type TileCostArg = (usize, usize, usize, usize, u64, f64);

#[pymethods]
impl PyRenderer {
    #[new]
    #[pyo3(signature = (volume, spacing, origin, points, threads=None))]
    fn new(
        py: Python<'_>,
        volume: &Bound<'_, PyAny>,
        spacing: [f32; 3],
        origin: [f32; 3],
        points: Vec<[f32; 5]>,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        let tf = transfer_function(points)?;
        let pool = make_pool(threads)?;
        let arg = extract_volume(volume)?;
        let inner = with_volume!(arg, |data, dims| {
            let g = grid(data, dims, spacing, origin)?;
            run_kernel(py, pool.as_ref(), |_| Ok(Renderer::new(&g, tf)))?
        });
        Ok(Self {
            spacing,
            origin,
            inner,
            pool,
        })
    }

    fn set_transfer_function(&mut self, points: Vec<[f32; 5]>) -> PyResult<()> {
        self.inner.set_transfer_function(transfer_function(points)?);
        Ok(())
    }

    /// Build counts of the caches: minmax, classification, preintegration,
    /// normals, interval, the illumination caches (and those on the GPU).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("minmax_builds", s.minmax_builds)?;
        d.set_item("classification_builds", s.classification_builds)?;
        d.set_item("preintegration_builds", s.preintegration_builds)?;
        d.set_item("normal_builds", s.normal_builds)?;
        d.set_item("interval_table_builds", s.interval_table_builds)?;
        d.set_item(
            "interval_classification_builds",
            s.interval_classification_builds,
        )?;
        let i = self.inner.illum_stats();
        d.set_item("extinction_builds", i.extinction_builds)?;
        d.set_item("ambient_extinction_builds", i.ambient_extinction_builds)?;
        d.set_item("occlusion_builds", i.occlusion_builds)?;
        d.set_item("transmittance_builds", i.transmittance_builds)?;
        d.set_item("radiance_builds", i.radiance_builds)?;
        // The same caches built on the GPU (its illuminated frames).
        let i = self.inner.gpu_illum_stats();
        d.set_item("gpu_extinction_builds", i.extinction_builds)?;
        d.set_item("gpu_ambient_extinction_builds", i.ambient_extinction_builds)?;
        d.set_item("gpu_occlusion_builds", i.occlusion_builds)?;
        d.set_item("gpu_transmittance_builds", i.transmittance_builds)?;
        d.set_item("gpu_radiance_builds", i.radiance_builds)?;
        Ok(d)
    }

    /// Use this pre-integrated table (`[g][tau][theta]`) for the ambient model.
    fn set_ambient_table(
        &mut self,
        data: PyReadonlyArray3<'_, f32>,
        tau_max: f32,
        g_min: f32,
        g_max: f32,
        albedo: f32,
    ) -> PyResult<()> {
        let sh = data.shape();
        let axes = Axes {
            n_g: sh[0],
            n_tau: sh[1],
            n_theta: sh[2],
            tau_max,
            g_min,
            g_max,
        };
        let values = data.as_array().iter().copied().collect();
        let t = AmbientTable::from_data(axes, albedo, values).map_err(to_pyerr)?;
        self.inner.set_ambient_table(Arc::new(t));
        Ok(())
    }

    /// An illumination cache as `(array [z, y, x], spacing, origin)`, or None
    /// if it has not been built.
    #[allow(clippy::type_complexity)]
    fn cache<'py>(
        &self,
        py: Python<'py>,
        name: &str,
        light: usize,
    ) -> PyResult<Option<(Bound<'py, PyArray3<f32>>, [f32; 3], [f32; 3])>> {
        let Some((values, f)) = self.inner.illum_caches().field(name, light) else {
            return Ok(None);
        };
        let [nx, ny, nz] = f.dims;
        let a = PyArray1::from_vec(py, values).reshape([nz, ny, nx])?;
        Ok(Some((a, f.spacing, f.origin)))
    }

    /// Render `frame` (see [`FrameArg`]) of `volume` (the renderer's) seen
    /// by `camera`: the region's pixels as a float32 array `(h, w, 4)`,
    /// and the cost of each tile.
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        volume: &Bound<'py, PyAny>,
        camera: CameraArg,
        frame: FrameArg,
    ) -> PyResult<(Bound<'py, PyArray3<f32>>, Vec<TileCostArg>)> {
        let camera = camera.camera()?;
        let opts = frame.options()?;
        let arg = extract_volume(volume)?;
        let (spacing, origin) = (self.spacing, self.origin);
        let inner = &mut self.inner;
        let pool = self.pool.as_ref();
        let img: Image = with_volume!(arg, |data, dims| {
            let g = grid(data, dims, spacing, origin)?;
            run_kernel(py, pool, |cancel| inner.render(&g, &camera, &opts, cancel))?
        });
        let (w, h) = (img.region.width(), img.region.height());
        let costs = img
            .tiles
            .iter()
            .map(|t| {
                let r = t.region;
                (r.x0, r.y0, r.x1, r.y1, t.samples, t.nanos as f64 * 1e-9)
            })
            .collect();
        let pixels = PyArray1::from_vec(py, img.pixels).reshape([h, w, 4])?;
        Ok((pixels, costs))
    }
}

/// `cpu_paths()`: the CPU code paths the kernels use, as chosen once per
/// process: "portable", or the vector instruction sets and how the ray
/// packets load cell corners, e.g. "avx2, row loads" or "avx512f+avx2,
/// gathers".
#[pyfunction]
pub fn cpu_paths() -> &'static str {
    fieldray::cpu::describe()
}

/// `fingerprint(volume)`: a 64-bit hash of the volume's samples (the
/// contents part of the one-shot render cache's key).
#[pyfunction]
pub fn fingerprint(py: Python<'_>, volume: &Bound<'_, PyAny>) -> PyResult<u64> {
    let arg = extract_volume(volume)?;
    with_volume!(arg, |data, dims| {
        let g = grid(data, dims, [1.0; 3], [0.0; 3])?;
        run_kernel(py, None, |_| Ok(g.fingerprint()))
    })
}

/// `ambient_table(n_theta, n_tau, g_values, tau_max, albedo, paths, seed)`:
/// path-traced `L̄o` as a float32 array `[g][tau][theta]`; each g uses the
/// PCG streams of seed `seed + k`.
#[pyfunction]
#[pyo3(signature = (n_theta, n_tau, g_values, tau_max=20.0, albedo=0.9, paths=256, seed=0, threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn ambient_table<'py>(
    py: Python<'py>,
    n_theta: usize,
    n_tau: usize,
    g_values: Vec<f32>,
    tau_max: f32,
    albedo: f32,
    paths: usize,
    seed: u64,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    let pool = make_pool(threads)?;
    let mut flat = Vec::with_capacity(n_theta * n_tau * g_values.len());
    for (k, &g) in g_values.iter().enumerate() {
        let axes = Axes {
            n_theta,
            n_tau,
            n_g: 1,
            tau_max,
            g_min: g,
            g_max: g,
        };
        let t = run_kernel(py, pool.as_ref(), |cancel| {
            AmbientTable::compute(axes, albedo, paths, seed.wrapping_add(k as u64), cancel)
        })?;
        flat.extend_from_slice(t.data());
    }
    PyArray1::from_vec(py, flat).reshape([g_values.len(), n_tau, n_theta])
}

/// `preintegrate(points, length, size)`: the pre-integration table as a flat
/// float32 array of `size * size * 4` (row = front scalar, column = back).
#[pyfunction]
#[pyo3(signature = (points, length, size=256))]
pub fn preintegrate<'py>(
    py: Python<'py>,
    points: Vec<[f32; 5]>,
    length: f32,
    size: usize,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let tf = transfer_function(points)?;
    let table = run_kernel(py, None, |_| PreintTable::new(&tf, length, size))?;
    let mut flat = Vec::with_capacity(size * size * 4);
    for f in 0..size {
        for b in 0..size {
            let v = table.entry(f, b);
            flat.extend_from_slice(&v);
        }
    }
    Ok(PyArray1::from_vec(py, flat))
}

/// Linear premultiplied RGBA `(h, w, 4)` float32 to straight sRGB 8-bit RGB
/// `(h, w, 3)` through the tone curve `tone` (clip, reinhard, filmic): what
/// `fieldray.image.to_srgb8` computes, in the core.
#[pyfunction]
pub fn srgb8<'py>(
    py: Python<'py>,
    image: PyReadonlyArray3<'py, f32>,
    tone: &str,
) -> PyResult<Bound<'py, numpy::PyArray3<u8>>> {
    let tone = fieldray::display::Tone::parse(tone).ok_or_else(|| {
        PyValueError::new_err(format!(
            "tone: expected clip, reinhard or filmic, got {tone:?}"
        ))
    })?;
    let [h, w, c] = [image.shape()[0], image.shape()[1], image.shape()[2]];
    if c != 4 {
        return Err(PyValueError::new_err(format!(
            "image: expected an (h, w, 4) RGBA array, got {:?}",
            image.shape()
        )));
    }
    let px = image
        .as_slice()
        .map_err(|_| PyValueError::new_err("image: expected a C-contiguous float32 array"))?;
    let mut out = vec![0u8; h * w * 3];
    py.detach(|| fieldray::display::to_srgb8(px, tone, &mut out));
    PyArray1::from_vec(py, out).reshape([h, w, 3])
}
