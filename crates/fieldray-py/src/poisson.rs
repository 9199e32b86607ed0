//! Bindings of `fieldray::poisson`: the domain, its operator, the
//! preconditioners and the solver.

use crate::kernel::{make_pool, run_kernel};
use fieldray::poisson::{
    self, kernels, BlockSsor, Domain, Identity, IncompletePoisson, Jacobi, Multigrid, Outside,
    Preconditioner, Real, SolveOptions, Ssor,
};
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::time::Instant;

/// `fieldray._native.PoissonDomain(cell_types, planar, spacing, outside)`:
/// `cell_types` is `[z, y, x]` int8, `spacing` is `(sx, sy, sz)`.
#[pyclass(name = "PoissonDomain", module = "fieldray._native", frozen)]
pub struct PyDomain {
    inner: Domain,
}

/// Preconditioner parameters as the Python layer passes them.
#[derive(Clone, Copy)]
struct PcArgs<'a> {
    name: &'a str,
    omega: f64,
    block: usize,
    sweeps: usize,
}

fn make_pc<T: Real>(dom: &Domain, a: PcArgs) -> fieldray::Result<Box<dyn Preconditioner<T>>> {
    Ok(match a.name {
        "none" => Box::new(Identity),
        "jacobi" => Box::new(Jacobi),
        "ip" => Box::new(IncompletePoisson),
        "ssor" => Box::new(Ssor::new(a.omega)?),
        "block-ssor" => Box::new(BlockSsor::new(a.omega, a.block)?),
        "mg" => Box::new(Multigrid::<T>::new(dom, a.sweeps)?),
        other => {
            return Err(fieldray::Error::Value {
                arg: "precond",
                expected: "one of none, jacobi, ssor, block-ssor, ip, mg".into(),
                got: format!("{other:?}"),
            })
        }
    })
}

fn flat<'a>(a: &'a PyReadonlyArray1<'_, f64>, n: usize, arg: &str) -> PyResult<&'a [f64]> {
    let s = a
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{arg}: expected a contiguous array")))?;
    if s.len() != n {
        return Err(PyValueError::new_err(format!(
            "{arg}: expected {n} values (one per cell), got {}",
            s.len()
        )));
    }
    Ok(s)
}

#[pymethods]
impl PyDomain {
    #[new]
    fn new(
        py: Python<'_>,
        cell_types: PyReadonlyArray3<'_, i8>,
        planar: bool,
        spacing: [f64; 3],
        outside: &str,
    ) -> PyResult<Self> {
        let sh = cell_types.shape();
        let dims = [sh[2], sh[1], sh[0]];
        let outside = match outside {
            "solid" => Outside::Solid,
            "air" => Outside::Air,
            o => {
                return Err(PyValueError::new_err(format!(
                    "outside: expected 'solid' or 'air', got {o:?}"
                )))
            }
        };
        let types = cell_types
            .as_slice()
            .map_err(|_| PyValueError::new_err("cell_types: expected a C-contiguous array"))?
            .to_vec();
        let inner = run_kernel(py, None, move |_| {
            Domain::new(&types, dims, planar, spacing, outside)
        })?;
        Ok(Self { inner })
    }

    #[getter]
    fn n_fluid(&self) -> usize {
        self.inner.n_fluid()
    }

    #[getter]
    fn n_floating(&self) -> usize {
        self.inner.n_floating()
    }

    /// The homogeneous right-hand side (Dirichlet values folded in).
    fn rhs<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let b = flat(&b, self.inner.len(), "b")?;
        Ok(PyArray1::from_vec(py, self.inner.rhs(b)))
    }

    /// `A x` in float64 (x at non-FLUID cells is ignored).
    fn apply<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = masked(&self.inner, flat(&x, self.inner.len(), "x")?);
        let mut out = vec![0.0; x.len()];
        py.detach(|| kernels::apply(&self.inner, &x, &mut out));
        Ok(PyArray1::from_vec(py, out))
    }

    /// `M⁻¹ r` for a named preconditioner, in float64.
    #[pyo3(signature = (r, precond, omega=1.0, block=128, sweeps=2))]
    fn precondition<'py>(
        &self,
        py: Python<'py>,
        r: PyReadonlyArray1<'py, f64>,
        precond: &str,
        omega: f64,
        block: usize,
        sweeps: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let r = masked(&self.inner, flat(&r, self.inner.len(), "r")?);
        let args = PcArgs {
            name: precond,
            omega,
            block,
            sweeps,
        };
        let dom = &self.inner;
        let h = run_kernel(py, None, move |_| {
            let pc = make_pc::<f64>(dom, args)?;
            let mut h = vec![0.0; r.len()];
            pc.apply(dom, &r, &mut h);
            Ok(h)
        })?;
        Ok(PyArray1::from_vec(py, h))
    }

    /// Solve; returns `(x as float64 or float32 1-D array, info dict)`.
    #[pyo3(signature = (b, x0, precond, rtol, atol, maxiter, dtype, omega, block, sweeps, callback, threads))]
    #[allow(clippy::too_many_arguments)]
    fn solve<'py>(
        &self,
        py: Python<'py>,
        b: PyReadonlyArray1<'py, f64>,
        x0: Option<PyReadonlyArray1<'py, f64>>,
        precond: &str,
        rtol: f64,
        atol: f64,
        maxiter: usize,
        dtype: &str,
        omega: f64,
        block: usize,
        sweeps: usize,
        callback: Option<Py<PyAny>>,
        threads: Option<usize>,
    ) -> PyResult<(Py<PyAny>, Bound<'py, PyDict>)> {
        let n = self.inner.len();
        let b = flat(&b, n, "b")?.to_vec();
        let x0 = match &x0 {
            Some(a) => Some(flat(a, n, "x0")?.to_vec()),
            None => None,
        };
        let opts = SolveOptions {
            rtol,
            atol,
            max_iterations: maxiter,
            ..SolveOptions::default()
        };
        let args = PcArgs {
            name: precond,
            omega,
            block,
            sweeps,
        };
        let pool = make_pool(threads)?;
        let dom = &self.inner;
        let dict = PyDict::new(py);
        let x: Py<PyAny> = match dtype {
            "float64" => {
                let (x, setup, secs, info, err) =
                    run_solve::<f64>(py, pool.as_ref(), dom, &b, x0, args, &opts, callback)?;
                fill(&dict, &info, setup, secs, err)?;
                PyArray1::from_vec(py, x).into_any().unbind()
            }
            "float32" => {
                let (x, setup, secs, info, err) =
                    run_solve::<f32>(py, pool.as_ref(), dom, &b, x0, args, &opts, callback)?;
                fill(&dict, &info, setup, secs, err)?;
                PyArray1::from_vec(py, x).into_any().unbind()
            }
            other => {
                return Err(PyValueError::new_err(format!(
                    "dtype: expected float32 or float64, got {other}"
                )))
            }
        };
        Ok((x, dict))
    }
}

fn masked(dom: &Domain, v: &[f64]) -> Vec<f64> {
    dom.types()
        .iter()
        .zip(v)
        .map(|(&t, &x)| if t == poisson::FLUID { x } else { 0.0 })
        .collect()
}

type SolveOut<T> = (Vec<T>, f64, f64, poisson::SolveInfo, Option<PyErr>);

#[allow(clippy::too_many_arguments)]
fn run_solve<T: Real>(
    py: Python<'_>,
    pool: Option<&rayon::ThreadPool>,
    dom: &Domain,
    b: &[f64],
    x0: Option<Vec<f64>>,
    args: PcArgs,
    opts: &SolveOptions,
    callback: Option<Py<PyAny>>,
) -> PyResult<SolveOut<T>> {
    run_kernel(py, pool, move |cancel| {
        let t0 = Instant::now();
        let pc = make_pc::<T>(dom, args)?;
        let setup = t0.elapsed().as_secs_f64();
        let mut err: Option<PyErr> = None;
        let mut progress = |k: usize, res: f64| -> bool {
            let Some(cb) = &callback else { return true };
            Python::attach(|py| match cb.call1(py, (k, res)) {
                // Only an explicit False stops; None and anything else go on.
                Ok(v) => !matches!(v.extract::<bool>(py), Ok(false)),
                Err(e) => {
                    err = Some(e);
                    false
                }
            })
        };
        let (x, info) = poisson::solve::<T>(
            dom,
            b,
            x0.as_deref(),
            pc.as_ref(),
            opts,
            &mut progress,
            cancel,
        )?;
        Ok((x, setup, t0.elapsed().as_secs_f64(), info, err))
    })
}

fn fill(
    d: &Bound<'_, PyDict>,
    info: &poisson::SolveInfo,
    setup: f64,
    secs: f64,
    err: Option<PyErr>,
) -> PyResult<()> {
    if let Some(e) = err {
        return Err(e);
    }
    d.set_item("iterations", info.iterations)?;
    d.set_item("residuals", info.residuals.clone())?;
    d.set_item("true_residual", info.true_residual)?;
    d.set_item("b_norm", info.b_norm)?;
    d.set_item("tolerance", info.tolerance)?;
    d.set_item("converged", info.reason.converged())?;
    d.set_item("reason", info.reason.describe())?;
    d.set_item("restarts", info.restarts)?;
    d.set_item("projected", info.projected)?;
    d.set_item("setup_seconds", setup)?;
    d.set_item("seconds", secs)?;
    Ok(())
}
