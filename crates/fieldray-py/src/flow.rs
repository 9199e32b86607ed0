//! Bindings of the flow simulation's hot loops (`fieldray::flow`).

use fieldray::flow::{self, Samples, Walls};
use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyReadwriteArray2, PyUntypedArrayMethods,
};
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

fn mask<'a>(a: &'a PyReadonlyArray2<'_, bool>, name: &str) -> PyResult<&'a [bool]> {
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name}: expected a C-contiguous bool array")))
}

/// The walls of a grid of `ny × nx` cells from the simulation's masks.
fn walls<'a>(
    ny: usize,
    nx: usize,
    masks: &'a [PyReadonlyArray2<'_, bool>; 5],
) -> PyResult<Walls<'a>> {
    let w = Walls {
        ny,
        nx,
        u_moves: mask(&masks[0], "u_moves")?,
        u_inside: mask(&masks[1], "u_inside")?,
        v_moves: mask(&masks[2], "v_moves")?,
        v_inside: mask(&masks[3], "v_inside")?,
        air: mask(&masks[4], "air")?,
    };
    if !w.fits() {
        return Err(PyValueError::new_err(format!(
            "u_moves, u_inside, v_moves, v_inside, air: expected the masks of a {ny} x {nx} MAC \
             grid"
        )));
    }
    Ok(w)
}

/// The velocity with its ghost values (no-slip mirrors inside walls, outlet
/// faces copying their inner neighbour): new `(ug, vg)`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn flow_ghost<'py>(
    py: Python<'py>,
    u: PyReadonlyArray2<'py, f64>,
    v: PyReadonlyArray2<'py, f64>,
    u_moves: PyReadonlyArray2<'py, bool>,
    u_inside: PyReadonlyArray2<'py, bool>,
    v_moves: PyReadonlyArray2<'py, bool>,
    v_inside: PyReadonlyArray2<'py, bool>,
    air: PyReadonlyArray2<'py, bool>,
) -> PyResult<MacArrays<'py>> {
    let (us, vs) = mac(&u, &v)?;
    let masks = [u_moves, u_inside, v_moves, v_inside, air];
    let w = walls(us.ny, vs.nx, &masks)?;
    let mut ug = vec![0.0; us.data.len()];
    let mut vg = vec![0.0; vs.data.len()];
    py.detach(|| flow::ghost(&w, us.data, vs.data, &mut ug, &mut vg));
    Ok((
        PyArray1::from_vec(py, ug).reshape([us.ny, us.nx])?,
        PyArray1::from_vec(py, vg).reshape([vs.ny, vs.nx])?,
    ))
}

/// Explicit viscosity in place: `substeps` steps of `k / substeps`
/// (`k = ν dt / h²`) on the ghosted field.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn flow_diffuse(
    py: Python<'_>,
    mut u: PyReadwriteArray2<'_, f64>,
    mut v: PyReadwriteArray2<'_, f64>,
    u_moves: PyReadonlyArray2<'_, bool>,
    u_inside: PyReadonlyArray2<'_, bool>,
    v_moves: PyReadonlyArray2<'_, bool>,
    v_inside: PyReadonlyArray2<'_, bool>,
    air: PyReadonlyArray2<'_, bool>,
    k: f64,
    substeps: usize,
) -> PyResult<()> {
    if !(k.is_finite() && k >= 0.0) || substeps == 0 {
        return Err(PyValueError::new_err(format!(
            "k, substeps: expected k >= 0 and substeps >= 1, got k={k}, substeps={substeps}"
        )));
    }
    let (ny, nx) = (u.shape()[0], v.shape()[1]);
    if u.shape() != [ny, nx + 1] || v.shape() != [ny + 1, nx] {
        return Err(PyValueError::new_err(
            "u, v: expected a MAC grid, u (ny, nx + 1) and v (ny + 1, nx)",
        ));
    }
    let masks = [u_moves, u_inside, v_moves, v_inside, air];
    let w = walls(ny, nx, &masks)?;
    let us = u
        .as_slice_mut()
        .map_err(|_| PyValueError::new_err("u: expected a C-contiguous float64 array"))?;
    let vs = v
        .as_slice_mut()
        .map_err(|_| PyValueError::new_err("v: expected a C-contiguous float64 array"))?;
    py.detach(|| flow::diffuse(&w, us, vs, k, substeps));
    Ok(())
}
