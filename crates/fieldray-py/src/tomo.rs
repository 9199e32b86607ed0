//! Bindings of `fieldray::tomo`: the parallel-beam projector.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::tomo::{Projector, View};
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
            pool: make_pool(threads)?,
        })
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
