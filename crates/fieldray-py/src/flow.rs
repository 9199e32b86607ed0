//! Bindings of the flow simulation's hot loops (`fieldray::flow`).

use fieldray::flow::{self, Samples};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn samples<'a>(a: &'a PyReadonlyArray2<'_, f64>, name: &str) -> PyResult<Samples<'a>> {
    let [ny, nx] = [a.shape()[0], a.shape()[1]];
    let data = a.as_slice().map_err(|_| {
        PyValueError::new_err(format!("{name}: expected a C-contiguous float64 array"))
    })?;
    Samples::new(data, ny, nx)
        .ok_or_else(|| PyValueError::new_err(format!("{name}: expected a non-empty 2-D array")))
}

/// `(u, v)` of a MAC grid: `u` is `ny × (nx + 1)`, `v` `(ny + 1) × nx`.
fn mac<'a>(
    u: &'a PyReadonlyArray2<'_, f64>,
    v: &'a PyReadonlyArray2<'_, f64>,
) -> PyResult<(Samples<'a>, Samples<'a>)> {
    let (u, v) = (samples(u, "u")?, samples(v, "v")?);
    if v.ny != u.ny + 1 || u.nx != v.nx + 1 {
        return Err(PyValueError::new_err(format!(
            "u, v: expected a MAC grid, u (ny, nx + 1) and v (ny + 1, nx), got u ({}, {}) and \
             v ({}, {})",
            u.ny, u.nx, v.ny, v.nx
        )));
    }
    Ok((u, v))
}

fn check_steps(h: f64, dt: f64) -> PyResult<()> {
    if !(h.is_finite() && h > 0.0 && dt.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "h, dt: expected h > 0 and a finite dt, got h={h}, dt={dt}"
        )));
    }
    Ok(())
}

/// The advected `(u, v)` as NumPy arrays.
type MacArrays<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// One semi-Lagrangian step of the MAC field `(u, v)` through itself (RK2
/// back-trace, bilinear): the advected `(u, v)`.
#[pyfunction]
pub fn advect_mac<'py>(
    py: Python<'py>,
    u: PyReadonlyArray2<'py, f64>,
    v: PyReadonlyArray2<'py, f64>,
    h: f64,
    dt: f64,
) -> PyResult<MacArrays<'py>> {
    check_steps(h, dt)?;
    let (us, vs) = mac(&u, &v)?;
    let mut uo = vec![0.0; us.data.len()];
    let mut vo = vec![0.0; vs.data.len()];
    py.detach(|| {
        flow::advect(&us, &vs, &us, (0.0, 0.5), h, dt, &mut uo);
        flow::advect(&us, &vs, &vs, (0.5, 0.0), h, dt, &mut vo);
    });
    let (uy, ux, vy, vx) = (us.ny, us.nx, vs.ny, vs.nx);
    Ok((
        PyArray1::from_vec(py, uo).reshape([uy, ux])?,
        PyArray1::from_vec(py, vo).reshape([vy, vx])?,
    ))
}

/// One RK2 (midpoint) step of points `(n, 2)` (world `x, y`) through the
/// MAC field `(u, v)`; a new array.
#[pyfunction]
pub fn advect_points<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f64>,
    u: PyReadonlyArray2<'py, f64>,
    v: PyReadonlyArray2<'py, f64>,
    dt: f64,
    h: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    check_steps(h, dt)?;
    let (us, vs) = mac(&u, &v)?;
    if points.shape()[1] != 2 {
        return Err(PyValueError::new_err(format!(
            "points: expected an (n, 2) array, got {:?}",
            points.shape()
        )));
    }
    let n = points.shape()[0];
    let mut p = points
        .as_slice()
        .map_err(|_| PyValueError::new_err("points: expected a C-contiguous float64 array"))?
        .to_vec();
    py.detach(|| flow::advect_points(&mut p, &us, &vs, dt, h));
    PyArray1::from_vec(py, p).reshape([n, 2])
}
