//! Bindings of `fieldray::dvr`: the renderer object and pre-integration.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::camera::{Camera, Projection};
use fieldray::dvr::{DirectionalLight, IntervalOptions, RenderOptions, Renderer, Shading};
use fieldray::grid::{Grid, Scalar};
use fieldray::illum::table::{AmbientTable, Axes};
use fieldray::illum::{Illumination, Light, Model};
use fieldray::interval::render::Reconstruction;
use fieldray::interval::Interval;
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

/// `fieldray._native.Renderer(volume, spacing, origin, points, threads=None)`
#[pyclass(name = "Renderer", module = "fieldray._native")]
pub struct PyRenderer {
    volume: Py<PyAny>,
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
            volume: volume.clone().unbind(),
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

    /// Build counts of the caches: minmax, classification, preintegration, normals.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("minmax_builds", s.minmax_builds)?;
        d.set_item("classification_builds", s.classification_builds)?;
        d.set_item("preintegration_builds", s.preintegration_builds)?;
        d.set_item("normal_builds", s.normal_builds)?;
        let i = self.inner.illum_stats();
        d.set_item("extinction_builds", i.extinction_builds)?;
        d.set_item("ambient_extinction_builds", i.ambient_extinction_builds)?;
        d.set_item("occlusion_builds", i.occlusion_builds)?;
        d.set_item("transmittance_builds", i.transmittance_builds)?;
        d.set_item("radiance_builds", i.radiance_builds)?;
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

    /// Render; returns a flat float32 array of `height * width * 4`.
    #[pyo3(signature = (
        eye, target, up, fov, ortho_height, width, height, step, shading, ambient, diffuse,
        specular, shininess, head_light, lights, preintegrated, early_termination,
        empty_space_skipping, background, jitter, seed, illumination=None, interval=None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        eye: [f32; 3],
        target: [f32; 3],
        up: [f32; 3],
        fov: f32,
        ortho_height: Option<f32>,
        width: usize,
        height: usize,
        step: f32,
        shading: bool,
        ambient: f32,
        diffuse: f32,
        specular: f32,
        shininess: f32,
        head_light: bool,
        lights: Vec<([f32; 3], [f32; 3])>,
        preintegrated: bool,
        early_termination: f32,
        empty_space_skipping: bool,
        background: [f32; 4],
        jitter: bool,
        seed: u64,
        illumination: Option<IllumArg>,
        interval: Option<IntervalArg>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let projection = match ortho_height {
            Some(height) => Projection::Orthographic { height },
            None => Projection::Perspective { fov_deg: fov },
        };
        let camera = Camera::new(eye, target, up, projection).map_err(to_pyerr)?;
        let opts = RenderOptions {
            width,
            height,
            step,
            shading: shading.then(|| Shading {
                ambient,
                diffuse,
                specular,
                shininess,
                head_light,
                lights: lights
                    .into_iter()
                    .map(|(direction, color)| DirectionalLight { direction, color })
                    .collect(),
            }),
            preintegrated,
            early_termination,
            empty_space_skipping,
            background,
            jitter,
            seed,
            illumination: illumination.map(illumination_from).transpose()?,
            interval: interval.map(interval_from).transpose()?,
        };
        let volume = self.volume.bind(py).clone();
        let arg = extract_volume(&volume)?;
        let (spacing, origin) = (self.spacing, self.origin);
        let inner = &mut self.inner;
        let pool = self.pool.as_ref();
        let img = with_volume!(arg, |data, dims| {
            let g = grid(data, dims, spacing, origin)?;
            run_kernel(py, pool, |cancel| inner.render(&g, &camera, &opts, cancel))?
        });
        Ok(PyArray1::from_vec(py, img))
    }
}

/// `(intervals, reconstruction, table)`: an interval is `(lo, hi, [r, g,
/// b], opacity)` (an isosurface where `lo == hi`); reconstruction is
/// "none", "explicit" or "cubic".
type IntervalArg = (Vec<(f32, f32, [f32; 3], f32)>, String, usize);

fn interval_from(a: IntervalArg) -> PyResult<IntervalOptions> {
    let (list, rec, table) = a;
    let reconstruction = match rec.as_str() {
        "none" => Reconstruction::None,
        "explicit" => Reconstruction::Explicit,
        "cubic" => Reconstruction::Cubic,
        r => {
            return Err(PyValueError::new_err(format!(
                "reconstruction: expected 'none', 'explicit' or 'cubic', got {r:?}"
            )))
        }
    };
    Ok(IntervalOptions {
        intervals: list
            .into_iter()
            .map(|(lo, hi, color, alpha)| Interval {
                lo,
                hi,
                color,
                alpha,
            })
            .collect(),
        reconstruction,
        table,
    })
}

/// `(model, lights, g, radius, albedo, emission, ao_fill, cache_scale,
/// shadow_step)`; a light is `(kind, vector, colour)` with kind "point"
/// (vector = position) or "directional" (vector = direction of travel).
type IllumArg = (
    String,
    Vec<(String, [f32; 3], [f32; 3])>,
    f32,
    f32,
    f32,
    f32,
    f32,
    f32,
    f32,
);

fn illumination_from(a: IllumArg) -> PyResult<Illumination> {
    let (model, lights, g, radius, albedo, emission, ao_fill, cache_scale, shadow_step) = a;
    let model = match model.as_str() {
        "shadow" => Model::Shadow,
        "ao" => Model::Ao,
        "ambient" => Model::Ambient,
        m => {
            return Err(PyValueError::new_err(format!(
                "model: expected 'ea', 'shadow', 'ao' or 'ambient', got {m:?}"
            )))
        }
    };
    let lights = lights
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
        model,
        lights,
        g,
        radius,
        albedo,
        emission,
        ao_fill,
        cache_scale,
        shadow_step,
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
