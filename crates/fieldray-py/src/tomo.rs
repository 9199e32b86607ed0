//! Bindings of `fieldray::tomo`: the parallel-beam projector.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::cancel::Cancel;
use fieldray::gpu::project::GpuProjector;
use fieldray::tomo::fista::{self, Gamma};
use fieldray::tomo::{Projector, SliceProjector, View};
use numpy::{
    PyArray1, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArray3, PyReadonlyArrayDyn,
    PyReadwriteArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use std::ops::Range;

/// `fieldray._native.Projector(volume_shape, views, image_shape, pixel_size, threads=None,
/// distance=None)`: `volume_shape` is `(nz, ny, nx)`, a view is `(direction, up)`;
/// `distance` (voxels from the centre to the eye) makes the rays perspective;
/// `subvolume = (offset, whole_shape)` (both `(z, y, x)`) projects one box of a
/// larger volume in that volume's geometry.
#[pyclass(name = "Projector", module = "fieldray._native")]
pub struct PyProjector {
    inner: Projector,
    /// Forward and adjoint on the GPU (`device="gpu"`).
    gpu: Option<std::sync::Mutex<GpuProjector>>,
    dims: [usize; 3],
    image: [usize; 2],
    threads: Option<usize>,
    pool: Option<rayon::ThreadPool>,
}

fn contiguous<'a>(a: &'a PyReadonlyArray3<'_, f32>, name: &str) -> PyResult<&'a [f32]> {
    a.as_slice().map_err(|_| {
        PyValueError::new_err(format!("{name}: expected a C-contiguous float32 array"))
    })
}

#[pymethods]
impl PyProjector {
    #[new]
    #[pyo3(signature = (volume_shape, views, image_shape, pixel_size=1.0, threads=None,
                        distance=None, subvolume=None, device="cpu"))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        volume_shape: [usize; 3],
        views: Vec<([f32; 3], [f32; 3])>,
        image_shape: [usize; 2],
        pixel_size: f32,
        threads: Option<usize>,
        distance: Option<f32>,
        subvolume: Option<([usize; 3], [usize; 3])>,
        device: &str,
    ) -> PyResult<Self> {
        let dims = [volume_shape[2], volume_shape[1], volume_shape[0]];
        let views: Vec<View> = views
            .into_iter()
            .map(|(direction, up)| View { direction, up })
            .collect();
        let mut inner = Projector::new(dims, &views, image_shape, pixel_size).map_err(to_pyerr)?;
        if let Some((offset, whole)) = subvolume {
            // (z, y, x) from Python, (x, y, z) in the core.
            let (o, w) = (
                [offset[2], offset[1], offset[0]],
                [whole[2], whole[1], whole[0]],
            );
            inner = inner.with_subvolume(w, o).map_err(to_pyerr)?;
        }
        if let Some(d) = distance {
            inner = inner.with_distance(d).map_err(to_pyerr)?;
        }
        let gpu = match device {
            "cpu" => None,
            "gpu" => Some(std::sync::Mutex::new(
                GpuProjector::new(&inner).map_err(to_pyerr)?,
            )),
            d => {
                return Err(PyValueError::new_err(format!(
                    "device: expected \"cpu\" or \"gpu\", got {d:?}"
                )))
            }
        };
        Ok(Self {
            inner,
            gpu,
            dims,
            image: image_shape,
            threads,
            pool: make_pool(threads)?,
        })
    }

    /// The slice fast path (`SliceProjector`), or None where the views are
    /// not exactly around a volume axis with the rows (or columns) on its
    /// slices; `axis` (0 = x, 1 = y, 2 = z) and `along_rows` pin the form
    /// (ValueError for another axis).
    #[pyo3(signature = (axis=None, along_rows=None))]
    fn slices(
        &self,
        py: Python<'_>,
        axis: Option<i64>,
        along_rows: Option<bool>,
    ) -> PyResult<Option<PySliceProjector>> {
        // Signed, so that a negative axis is answered like any other bad one
        // (not with an OverflowError that names nothing).
        let axis = axis
            .map(|a| {
                usize::try_from(a).map_err(|_| {
                    PyValueError::new_err(format!("axis: expected 0 (x), 1 (y) or 2 (z), got {a}"))
                })
            })
            .transpose()?;
        let build = || match axis {
            Some(a) => SliceProjector::about(&self.inner, a, along_rows),
            None => Ok(self.inner.slices()),
        };
        let inner = py
            .detach(|| match &self.pool {
                Some(pool) => pool.install(build),
                None => build(),
            })
            .map_err(to_pyerr)?;
        let Some(inner) = inner else {
            return Ok(None);
        };
        let [nx, ny, nz] = self.dims;
        let plane = match inner.axis() {
            0 => [nz, ny],
            1 => [nz, nx],
            _ => [ny, nx],
        };
        let n = self.dims[inner.axis()];
        Ok(Some(PySliceProjector {
            volume: [plane[0], plane[1], n],
            images: [
                self.inner.n_views(),
                self.image[usize::from(inner.along_rows())],
                n,
            ],
            inner,
            pool: make_pool(self.threads)?,
        }))
    }

    /// `M x` for every view: float32 `(n_views, h, w)` for `x` of shape
    /// `(nz, ny, nx)`; for `x` of shape `(nz, channels, ny, nx)` (a voxel
    /// carrying one value per channel), `(n_views, h, channels, w)` in one
    /// traversal.
    fn forward<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let [nx, ny, nz] = self.dims;
        let sh = x.shape().to_vec();
        let channels = match *sh.as_slice() {
            [z, y, xx] if [z, y, xx] == [nz, ny, nx] => None,
            [z, c, y, xx] if [z, y, xx] == [nz, ny, nx] => Some(c),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "x: expected shape {:?} or (nz, channels, ny, nx), got {sh:?}",
                    [nz, ny, nx]
                )))
            }
        };
        let v = x
            .as_slice()
            .map_err(|_| PyValueError::new_err("x: expected a C-contiguous float32 array"))?;
        let c = channels.unwrap_or(1);
        let out = run_kernel(py, self.pool.as_ref(), |k| match &self.gpu {
            Some(g) => on_gpu(&self.inner, g, |g| g.forward_channels(&self.inner, v, c, k)),
            None => self.inner.forward_channels(v, c, k),
        })?;
        let [h, w] = self.image;
        let views = self.inner.n_views();
        let shape = match channels {
            None => vec![views, h, w],
            Some(c) => vec![views, h, c, w],
        };
        PyArray1::from_vec(py, out).reshape(shape)
    }

    /// `Mᵀ b` summed over the views: float32 `(nz, ny, nx)` for `b` of shape
    /// `(n_views, h, w)`; `(nz, channels, ny, nx)` for `(n_views, h,
    /// channels, w)`.
    fn adjoint<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let [h, w] = self.image;
        let views = self.inner.n_views();
        let sh = b.shape().to_vec();
        let channels = match *sh.as_slice() {
            [v, r, c] if [v, r, c] == [views, h, w] => None,
            [v, r, k, c] if [v, r, c] == [views, h, w] => Some(k),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "b: expected shape {:?} or (n_views, h, channels, w), got {sh:?}",
                    [views, h, w]
                )))
            }
        };
        let v = b
            .as_slice()
            .map_err(|_| PyValueError::new_err("b: expected a C-contiguous float32 array"))?;
        let c = channels.unwrap_or(1);
        let out = run_kernel(py, self.pool.as_ref(), |k| match &self.gpu {
            Some(g) => on_gpu(&self.inner, g, |g| g.adjoint_channels(&self.inner, v, c, k)),
            None => self.inner.adjoint_channels(v, c, k),
        })?;
        let [nx, ny, nz] = self.dims;
        let shape = match channels {
            None => vec![nz, ny, nx],
            Some(c) => vec![nz, c, ny, nx],
        };
        PyArray1::from_vec(py, out).reshape(shape)
    }
}

/// Run `f` on the projector's GPU copy, made again first if the device it
/// was on has been lost.
fn on_gpu<R>(
    p: &Projector,
    g: &std::sync::Mutex<GpuProjector>,
    f: impl FnOnce(&mut GpuProjector) -> fieldray::Result<R>,
) -> fieldray::Result<R> {
    let mut g = g.lock().unwrap_or_else(|e| e.into_inner());
    if !g.current() {
        *g = GpuProjector::new(p)?;
    }
    f(&mut g)
}

/// The slice form of a projector: arrays in slice layout, the slice axis
/// last (volume `(nq, np, n)`, images `(n_views, w, n)`, or `(n_views, h, n)`
/// where the columns lie on the slices).
#[pyclass(name = "SliceProjector", module = "fieldray._native")]
pub struct PySliceProjector {
    inner: SliceProjector,
    volume: [usize; 3],
    images: [usize; 3],
    pool: Option<rayon::ThreadPool>,
}

fn check_shape(name: &str, got: &[usize], want: [usize; 3]) -> PyResult<()> {
    if got != want {
        return Err(PyValueError::new_err(format!(
            "{name}: expected shape {want:?}, got {got:?}"
        )));
    }
    Ok(())
}

#[pymethods]
impl PySliceProjector {
    /// The slice axis of the volume: 0 = x, 1 = y, 2 = z.
    #[getter]
    fn axis(&self) -> usize {
        self.inner.axis()
    }

    /// Whether the image rows lie on the slices (else the columns do).
    #[getter]
    fn along_rows(&self) -> bool {
        self.inner.along_rows()
    }

    /// The slice of each image row (or column), None where it misses the
    /// volume.
    #[getter]
    fn lines(&self) -> Vec<Option<usize>> {
        self.inner.lines().to_vec()
    }

    /// Stored matrix entries per direction.
    #[getter]
    fn entries(&self) -> usize {
        self.inner.entries()
    }

    /// `(λ, bound)`: a power-iteration estimate of `λ_max(AᵀA)` and the
    /// bound `max(A1) max(Aᵀ1)`, from one slice's block (all share it).
    fn normal_estimate(&self, py: Python<'_>, iterations: usize) -> PyResult<(f64, f64)> {
        run_kernel(py, self.pool.as_ref(), |c| {
            self.inner.normal_estimate(iterations, c)
        })
    }

    /// `M x` for `x` of shape `(nq, np, n)`: float32 `(n_views, w or h, n)`,
    /// written into `out` where given. `slices=(s0, s1)`: those slices only
    /// (arrays `s1 - s0` wide in the last axis; one rank's share).
    /// `channels`: values per voxel, the last axis `[slice][channel]` and
    /// `channels` times as wide (one pass over the matrix for all).
    #[pyo3(signature = (x, out=None, slices=None, channels=1))]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray3<'py, f32>,
        out: Option<Bound<'py, PyArray3<f32>>>,
        slices: Option<(usize, usize)>,
        channels: usize,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let shapes = (self.volume, self.images);
        self.apply(
            py,
            ("x", x),
            out,
            shapes,
            (slices, channels),
            SliceProjector::forward_range,
        )
    }

    /// `Mᵀ b` for `b` of shape `(n_views, w or h, n)`: float32 `(nq, np, n)`,
    /// written into `out` where given; `slices` and `channels` as for
    /// `forward`.
    #[pyo3(signature = (b, out=None, slices=None, channels=1))]
    fn adjoint<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArray3<'py, f32>,
        out: Option<Bound<'py, PyArray3<f32>>>,
        slices: Option<(usize, usize)>,
        channels: usize,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let shapes = (self.images, self.volume);
        self.apply(
            py,
            ("b", b),
            out,
            shapes,
            (slices, channels),
            SliceProjector::adjoint_range,
        )
    }
}

type SliceProduct =
    fn(&SliceProjector, &[f32], &mut [f32], Range<usize>, usize, &Cancel) -> fieldray::Result<()>;

impl PySliceProjector {
    /// Check `input` against the first shape, `out` against the second (or
    /// make it), both `slices` wide in the last axis, and run `product`.
    fn apply<'py>(
        &self,
        py: Python<'py>,
        (name, input): (&str, PyReadonlyArray3<'py, f32>),
        out: Option<Bound<'py, PyArray3<f32>>>,
        (shape_in, shape_out): ([usize; 3], [usize; 3]),
        (slices, channels): (Option<(usize, usize)>, usize),
        product: SliceProduct,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let n = shape_in[2];
        let (s0, s1) = slices.unwrap_or((0, n));
        if s0 >= s1 || s1 > n {
            return Err(PyValueError::new_err(format!(
                "slices: expected (s0, s1) with 0 <= s0 < s1 <= {n}, got ({s0}, {s1})"
            )));
        }
        let width = (s1 - s0) * channels;
        let (shape_in, shape_out) = (
            [shape_in[0], shape_in[1], width],
            [shape_out[0], shape_out[1], width],
        );
        check_shape(name, input.shape(), shape_in)?;
        let v = contiguous(&input, name)?;
        let out = output(py, out, shape_out)?;
        {
            let mut w = out.readwrite();
            let o = w.as_slice_mut().map_err(|_| not_contiguous("out"))?;
            run_kernel(py, self.pool.as_ref(), |c| {
                product(&self.inner, v, o, s0..s1, channels, c)
            })?;
        }
        Ok(out)
    }
}

fn not_contiguous(name: &str) -> PyErr {
    PyValueError::new_err(format!("{name}: expected a C-contiguous float32 array"))
}

/// `out` checked for `shape`, or a new array of it.
fn output<'py>(
    py: Python<'py>,
    out: Option<Bound<'py, PyArray3<f32>>>,
    shape: [usize; 3],
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    match out {
        Some(o) => {
            check_shape("out", o.shape(), shape)?;
            Ok(o)
        }
        // SAFETY: uninitialised, but the kernels overwrite every element
        // before Python can see the array.
        None => Ok(unsafe { PyArray3::new(py, shape, false) }),
    }
}

fn same_size(name: &str, n: usize, want: usize) -> PyResult<()> {
    if n != want {
        return Err(PyValueError::new_err(format!(
            "{name}: expected {want} values, got {n}"
        )));
    }
    Ok(())
}

/// `grad ← max(y − step·grad − scale·gamma, 0)` in place (`gamma` a number
/// or an array like `y`): the proximal step of FISTA, one pass.
#[pyfunction]
pub fn fista_prox(
    py: Python<'_>,
    mut grad: PyReadwriteArrayDyn<'_, f32>,
    y: PyReadonlyArrayDyn<'_, f32>,
    gamma: &Bound<'_, PyAny>,
    step: f32,
    scale: f32,
) -> PyResult<()> {
    let y = y
        .as_slice()
        .map_err(|_| PyValueError::new_err("y: expected a C-contiguous float32 array"))?;
    let g = grad
        .as_slice_mut()
        .map_err(|_| PyValueError::new_err("grad: expected a C-contiguous float32 array"))?;
    same_size("y", y.len(), g.len())?;
    if let Ok(w) = gamma.extract::<f32>() {
        py.detach(|| fista::prox_step(g, y, Gamma::Scalar(w), step, scale));
    } else {
        // Named here: gamma is extracted by hand, so PyO3 does not name it.
        let m: PyReadonlyArrayDyn<'_, f32> = gamma.extract().map_err(|_| {
            let got = match gamma.getattr("dtype") {
                Ok(dt) => format!("an array of {dt}"),
                Err(_) => gamma
                    .get_type()
                    .name()
                    .map_or_else(|_| "another type".to_string(), |n| n.to_string()),
            };
            PyTypeError::new_err(format!(
                "gamma: expected a number or a float32 array like y, got {got}"
            ))
        })?;
        let m = m
            .as_slice()
            .map_err(|_| PyValueError::new_err("gamma: expected a C-contiguous float32 array"))?;
        same_size("gamma", m.len(), g.len())?;
        py.detach(|| fista::prox_step(g, y, Gamma::Map(m), step, scale));
    }
    Ok(())
}

/// `y ← new + beta (new − old)` in place; returns `(Σ(new − old)², Σ new²)`.
#[pyfunction]
pub fn fista_momentum(
    py: Python<'_>,
    mut y: PyReadwriteArrayDyn<'_, f32>,
    new: PyReadonlyArrayDyn<'_, f32>,
    old: PyReadonlyArrayDyn<'_, f32>,
    beta: f32,
) -> PyResult<(f64, f64)> {
    let err =
        |n: &str| PyValueError::new_err(format!("{n}: expected a C-contiguous float32 array"));
    let (n, o) = (
        new.as_slice().map_err(|_| err("new"))?,
        old.as_slice().map_err(|_| err("old"))?,
    );
    let y = y.as_slice_mut().map_err(|_| err("y"))?;
    same_size("new", n.len(), y.len())?;
    same_size("old", o.len(), y.len())?;
    Ok(py.detach(|| fista::momentum(y, n, o, beta)))
}

/// `Σ (a − b)²` per leading index (per view), as float64.
#[pyfunction]
pub fn squared_distances<'py>(
    py: Python<'py>,
    a: PyReadonlyArrayDyn<'py, f32>,
    b: PyReadonlyArrayDyn<'py, f32>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    if a.shape() != b.shape() || a.shape().is_empty() || a.shape()[0] == 0 {
        return Err(PyValueError::new_err(format!(
            "b: expected the shape of a, {:?}, got {:?}",
            a.shape(),
            b.shape()
        )));
    }
    let err =
        |n: &str| PyValueError::new_err(format!("{n}: expected a C-contiguous float32 array"));
    let (x, y) = (
        a.as_slice().map_err(|_| err("a"))?,
        b.as_slice().map_err(|_| err("b"))?,
    );
    let block = x.len() / a.shape()[0];
    if block == 0 {
        return Ok(PyArray1::from_vec(py, vec![0.0; a.shape()[0]]));
    }
    Ok(PyArray1::from_vec(
        py,
        py.detach(|| fista::squared_distances(x, y, block)),
    ))
}
