//! Bindings of `fieldray::dvr`: the renderer object and pre-integration.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::camera::{Camera, Projection};
use fieldray::dvr::{DirectionalLight, RenderOptions, Renderer, Shading};
use fieldray::grid::{Grid, Scalar};
use fieldray::transfer::{ControlPoint, PreintTable, TransferFunction};
use numpy::{PyArray1, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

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
        Ok(d)
    }

    /// Render; returns a flat float32 array of `height * width * 4`.
    #[pyo3(signature = (
        eye, target, up, fov, ortho_height, width, height, step, shading, ambient, diffuse,
        specular, shininess, head_light, lights, preintegrated, early_termination,
        empty_space_skipping, background, jitter, seed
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
