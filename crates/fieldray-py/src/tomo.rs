//! Bindings of `fieldray::tomo`: the parallel-beam projector.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::tomo::{Projector, SliceProjector, View};
use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// `fieldray._native.Projector(volume_shape, views, image_shape, pixel_size, threads=None)`:
/// `volume_shape` is `(nz, ny, nx)`, a view is `(direction, up)`.
#[pyclass(name = "Projector", module = "fieldray._native")]
pub struct PyProjector {
    inner: Projector,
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
    #[pyo3(signature = (volume_shape, views, image_shape, pixel_size=1.0, threads=None))]
    fn new(
        volume_shape: [usize; 3],
        views: Vec<([f32; 3], [f32; 3])>,
        image_shape: [usize; 2],
        pixel_size: f32,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        let dims = [volume_shape[2], volume_shape[1], volume_shape[0]];
        let views: Vec<View> = views
            .into_iter()
            .map(|(direction, up)| View { direction, up })
            .collect();
        let inner = Projector::new(dims, &views, image_shape, pixel_size).map_err(to_pyerr)?;
        Ok(Self {
            inner,
            dims,
            image: image_shape,
            threads,
            pool: make_pool(threads)?,
        })
    }

    /// The slice fast path (`SliceProjector`), or None where the views are
    /// not exactly around a volume axis with the rows (or columns) on its
    /// slices; `axis` (0 = x, 1 = y, 2 = z) and `along_rows` pin the form.
    #[pyo3(signature = (axis=None, along_rows=None))]
    fn slices(
        &self,
        py: Python<'_>,
        axis: Option<usize>,
        along_rows: Option<bool>,
    ) -> PyResult<Option<PySliceProjector>> {
        let build = || match axis {
            Some(a) if a < 3 => SliceProjector::about(&self.inner, a, along_rows),
            Some(_) => None,
            None => self.inner.slices(),
        };
        let inner = py.detach(|| match &self.pool {
            Some(pool) => pool.install(build),
            None => build(),
        });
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

    /// `M x` for every view: float32 `(n_views, h, w)`.
    fn forward<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray3<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let v = contiguous(&x, "x")?;
        let sh = x.shape();
        if [sh[2], sh[1], sh[0]] != self.dims {
            return Err(PyValueError::new_err(format!(
                "x: expected shape {:?}, got {:?}",
                [self.dims[2], self.dims[1], self.dims[0]],
                sh
            )));
        }
        let out = run_kernel(py, self.pool.as_ref(), |c| self.inner.forward(v, c))?;
        let [h, w] = self.image;
        PyArray1::from_vec(py, out).reshape([self.inner.n_views(), h, w])
    }

    /// `Mᵀ b` summed over the views: float32 `(nz, ny, nx)`.
    fn adjoint<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArray3<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let sh = b.shape();
        let [h, w] = self.image;
        if sh != [self.inner.n_views(), h, w] {
            return Err(PyValueError::new_err(format!(
                "b: expected shape {:?}, got {:?}",
                [self.inner.n_views(), h, w],
                sh
            )));
        }
        let v = contiguous(&b, "b")?;
        let out = run_kernel(py, self.pool.as_ref(), |c| self.inner.adjoint(v, c))?;
        let [nx, ny, nz] = self.dims;
        PyArray1::from_vec(py, out).reshape([nz, ny, nx])
    }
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

    /// `M x` for `x` of shape `(nq, np, n)`: float32 `(n_views, w or h, n)`.
    fn forward<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray3<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        check_shape("x", x.shape(), self.volume)?;
        let v = contiguous(&x, "x")?;
        let out = run_kernel(py, self.pool.as_ref(), |c| self.inner.forward(v, c))?;
        PyArray1::from_vec(py, out).reshape(self.images)
    }

    /// `Mᵀ b` for `b` of shape `(n_views, w or h, n)`: float32 `(nq, np, n)`.
    fn adjoint<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArray3<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        check_shape("b", b.shape(), self.images)?;
        let v = contiguous(&b, "b")?;
        let out = run_kernel(py, self.pool.as_ref(), |c| self.inner.adjoint(v, c))?;
        PyArray1::from_vec(py, out).reshape(self.volume)
    }
}
