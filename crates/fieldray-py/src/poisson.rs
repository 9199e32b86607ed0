//! Bindings of `fieldray::poisson`: the domain, its operator, the
//! preconditioners and the solver.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::gpu::pcg::GpuPrecond;
use fieldray::poisson::kernels::Fused;
use fieldray::poisson::{
    self, kernels, multigrid, BlockSsor, Domain, Identity, IncompletePoisson, Jacobi, Multigrid,
    Outside, Preconditioner, Real, SolveOptions, Ssor,
};
use numpy::{
    PyArray1, PyReadonlyArray1, PyReadonlyArray3, PyReadwriteArray1, PyUntypedArrayMethods,
};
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
    /// Solve on the GPU (a stencil preconditioner, float32).
    gpu: bool,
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

impl PyDomain {
    /// Rows `r0..r1` of this domain, checked.
    fn rows(&self, r0: usize, r1: usize) -> PyResult<std::ops::Range<usize>> {
        let [_, ny, nz] = self.inner.dims;
        if r0 > r1 || r1 > ny * nz {
            return Err(PyValueError::new_err(format!(
                "rows: expected 0 <= r0 <= r1 <= {}, got {r0}..{r1}",
                ny * nz
            )));
        }
        Ok(r0..r1)
    }
}

/// The stencil preconditioners the slab kernels evaluate in place.
fn fused_kind(name: &str) -> PyResult<Fused> {
    match name {
        "none" => Ok(Fused::Identity),
        "jacobi" => Ok(Fused::Jacobi),
        "ip" => Ok(Fused::IncompletePoisson),
        other => Err(PyValueError::new_err(format!(
            "precond: expected none, jacobi or ip for a slab, got {other:?}"
        ))),
    }
}

/// A vector argument's slice, if contiguous and of one value per cell.
fn per_cell<S: AsRef<[f64]>>(s: Result<S, impl Sized>, n: usize, arg: &str) -> PyResult<S> {
    let s = s.map_err(|_| PyValueError::new_err(format!("{arg}: expected a contiguous array")))?;
    let len = s.as_ref().len();
    if len != n {
        return Err(PyValueError::new_err(format!(
            "{arg}: expected {n} values (one per cell), got {len}"
        )));
    }
    Ok(s)
}

fn flat_mut<'a>(
    a: &'a mut PyReadwriteArray1<'_, f64>,
    n: usize,
    arg: &str,
) -> PyResult<&'a mut [f64]> {
    per_cell(a.as_slice_mut(), n, arg)
}

fn flat<'a>(a: &'a PyReadonlyArray1<'_, f64>, n: usize, arg: &str) -> PyResult<&'a [f64]> {
    per_cell(a.as_slice(), n, arg)
}

#[pymethods]
impl PyDomain {
    /// `level > 0`: a coarse multigrid level (or a slab of one) whose x was
    /// coarsened `level` times (no floating regions looked for, the faces'
    /// Dirichlet couplings as the V-cycle's coarse levels have them).
    #[new]
    #[pyo3(signature = (cell_types, planar, spacing, outside, level=0))]
    fn new(
        py: Python<'_>,
        cell_types: PyReadonlyArray3<'_, i8>,
        planar: bool,
        spacing: [f64; 3],
        outside: &str,
        level: u32,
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
        let inner = run_kernel(py, None, move |_| match level {
            0 => Domain::new(&types, dims, planar, spacing, outside),
            l => multigrid::level_domain(&types, dims, planar, spacing, outside, l),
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

    /// Per cell: its floating component (pure Neumann: the solution there is
    /// fixed to zero mean), or 2³² − 1.
    fn floating_labels<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        PyArray1::from_vec(py, self.inner.floating_labels())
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
            gpu: false,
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

    /// Slab kernels (a rank's part of a z-slab decomposition, this domain
    /// being its slab with ghost planes): the PCG passes on the rows
    /// `r0..r1` only (row = `z · ny + y`), in float64, in place; each
    /// returns the per-row dot products (see `kernels::*_rows`).
    /// Pass 1: `d_new = h + β d`, `t = A d_new`; per row `d_new·t`.
    #[allow(clippy::too_many_arguments)]
    fn slab_direction<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        d: PyReadonlyArray1<'py, f64>,
        beta: f64,
        mut d_new: PyReadwriteArray1<'py, f64>,
        mut t: PyReadwriteArray1<'py, f64>,
        r0: usize,
        r1: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let dom = &self.inner;
        let rows = self.rows(r0, r1)?;
        let n = dom.len();
        let (h, d) = (flat(&h, n, "h")?, flat(&d, n, "d")?);
        let (dn, t) = (flat_mut(&mut d_new, n, "d_new")?, flat_mut(&mut t, n, "t")?);
        let mut dots = vec![0.0; rows.len()];
        py.detach(|| kernels::direction_matvec_rows(dom, rows, h, d, beta, dn, t, Some(&mut dots)));
        Ok(PyArray1::from_vec(py, dots))
    }

    /// Pass 2 with a stencil preconditioner (`none`, `jacobi`, `ip`):
    /// `x += α d`, `r_new = r − α t`, `h = M⁻¹ r_new`; per row
    /// `(r_new·h, r_new·r_new)`, shape `(rows, 2)` flattened.
    #[allow(clippy::too_many_arguments)]
    fn slab_update<'py>(
        &self,
        py: Python<'py>,
        precond: &str,
        alpha: f64,
        d: PyReadonlyArray1<'py, f64>,
        t: PyReadonlyArray1<'py, f64>,
        mut x: PyReadwriteArray1<'py, f64>,
        r: PyReadonlyArray1<'py, f64>,
        mut r_new: PyReadwriteArray1<'py, f64>,
        mut h: PyReadwriteArray1<'py, f64>,
        r0: usize,
        r1: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let dom = &self.inner;
        let kind = fused_kind(precond)?;
        let rows = self.rows(r0, r1)?;
        let n = dom.len();
        let (d, t, r) = (flat(&d, n, "d")?, flat(&t, n, "t")?, flat(&r, n, "r")?);
        let x = flat_mut(&mut x, n, "x")?;
        let (rn, h) = (flat_mut(&mut r_new, n, "r_new")?, flat_mut(&mut h, n, "h")?);
        let mut dots = vec![0.0; 2 * rows.len()];
        py.detach(|| {
            kernels::update_fused_rows(dom, rows, kind, alpha, d, t, x, r, rn, h, Some(&mut dots))
        });
        Ok(PyArray1::from_vec(py, dots))
    }

    /// `h = M⁻¹ r` on rows `r0..r1` for a stencil preconditioner; for
    /// `block-ssor` (blocks of `block` cells that never cross a plane, so
    /// local to a slab) on every cell of this slab domain.
    #[pyo3(signature = (precond, r, h, r0, r1, omega=1.0, block=128))]
    #[allow(clippy::too_many_arguments)]
    fn slab_precondition(
        &self,
        py: Python<'_>,
        precond: &str,
        r: PyReadonlyArray1<'_, f64>,
        mut h: PyReadwriteArray1<'_, f64>,
        r0: usize,
        r1: usize,
        omega: f64,
        block: usize,
    ) -> PyResult<()> {
        let dom = &self.inner;
        let rows = self.rows(r0, r1)?;
        let n = dom.len();
        let (r, h) = (flat(&r, n, "r")?, flat_mut(&mut h, n, "h")?);
        if precond == "block-ssor" {
            let pc = BlockSsor::new(omega, block).map_err(to_pyerr)?;
            py.detach(|| Preconditioner::<f64>::apply(&pc, dom, r, h));
            return Ok(());
        }
        let kind = fused_kind(precond)?;
        py.detach(|| kernels::apply_fused_rows(dom, rows, kind, r, h));
        Ok(())
    }

    /// One red–black Gauss–Seidel half sweep of the cells with
    /// `(x + y + z) % 2 == colour` (this domain's coordinates) on rows
    /// `r0..r1` (multigrid smoothing over ranks), in place.
    #[allow(clippy::too_many_arguments)]
    fn slab_smooth(
        &self,
        py: Python<'_>,
        b: PyReadonlyArray1<'_, f64>,
        mut x: PyReadwriteArray1<'_, f64>,
        colour: usize,
        r0: usize,
        r1: usize,
    ) -> PyResult<()> {
        let dom = &self.inner;
        let rows = self.rows(r0, r1)?;
        if colour > 1 {
            return Err(PyValueError::new_err(format!(
                "colour: expected 0 (red) or 1 (black), got {colour}"
            )));
        }
        let n = dom.len();
        let (b, x) = (flat(&b, n, "b")?, flat_mut(&mut x, n, "x")?);
        py.detach(|| kernels::gs_colour_rows(dom, rows, b, x, colour));
        Ok(())
    }

    /// `r = b − A x` on rows `r0..r1` as the V-cycle computes it (zero at
    /// cells without a non-SOLID neighbour), in place.
    #[allow(clippy::too_many_arguments)]
    fn slab_residual(
        &self,
        py: Python<'_>,
        b: PyReadonlyArray1<'_, f64>,
        x: PyReadonlyArray1<'_, f64>,
        mut r: PyReadwriteArray1<'_, f64>,
        r0: usize,
        r1: usize,
    ) -> PyResult<()> {
        let dom = &self.inner;
        let rows = self.rows(r0, r1)?;
        let n = dom.len();
        let (b, x, r) = (
            flat(&b, n, "b")?,
            flat(&x, n, "x")?,
            flat_mut(&mut r, n, "r")?,
        );
        py.detach(|| kernels::residual_rows(dom, rows, b, x, r));
        Ok(())
    }

    /// Per cell: 1 where the V-cycle's prolongation adds its correction.
    fn corrected<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u8>> {
        PyArray1::from_vec(py, multigrid::corrected_cells(&self.inner))
    }

    /// `out = A v` on rows `r0..r1` (float64).
    fn slab_apply(
        &self,
        py: Python<'_>,
        v: PyReadonlyArray1<'_, f64>,
        mut out: PyReadwriteArray1<'_, f64>,
        r0: usize,
        r1: usize,
    ) -> PyResult<()> {
        let dom = &self.inner;
        let rows = self.rows(r0, r1)?;
        let n = dom.len();
        let (v, out) = (flat(&v, n, "v")?, flat_mut(&mut out, n, "out")?);
        py.detach(|| kernels::apply_rows(dom, rows, v, out));
        Ok(())
    }

    /// Solve; returns `(x as float64 or float32 1-D array, info dict)`.
    #[pyo3(signature = (b, x0, precond, rtol, atol, maxiter, dtype, omega, block, sweeps, callback, threads, device="cpu"))]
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
        device: &str,
    ) -> PyResult<(Py<PyAny>, Bound<'py, PyDict>)> {
        let gpu = match (device, dtype) {
            ("cpu", _) => false,
            ("gpu", "float32") => true,
            ("gpu", _) => {
                return Err(PyValueError::new_err(format!(
                    "dtype: the GPU solver works in float32, got {dtype}"
                )))
            }
            (d, _) => {
                return Err(PyValueError::new_err(format!(
                    "device: expected \"cpu\" or \"gpu\", got {d:?}"
                )))
            }
        };
        if gpu && !matches!(precond, "none" | "jacobi" | "ip" | "mg") {
            return Err(PyValueError::new_err(format!(
                "precond: the GPU solver takes none, jacobi, ip or mg, got {precond:?}"
            )));
        }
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
            gpu,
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
        let pc = if args.gpu {
            None
        } else {
            Some(make_pc::<T>(dom, args)?)
        };
        let setup = t0.elapsed().as_secs_f64();
        let mut err: Option<PyErr> = None;
        let watched = callback.is_some();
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
        let (x, info) = match pc {
            Some(pc) => poisson::solve::<T>(
                dom,
                b,
                x0.as_deref(),
                pc.as_ref(),
                opts,
                &mut progress,
                cancel,
            )?,
            None => {
                let kind = match args.name {
                    "none" => GpuPrecond::Stencil(Fused::Identity),
                    "jacobi" => GpuPrecond::Stencil(Fused::Jacobi),
                    "mg" => GpuPrecond::Multigrid {
                        sweeps: args.sweeps,
                    },
                    "ip" => GpuPrecond::Stencil(Fused::IncompletePoisson),
                    other => {
                        return Err(fieldray::Error::Value {
                            arg: "precond",
                            expected: "none, jacobi, ip or mg on the GPU".into(),
                            got: other.into(),
                        })
                    }
                };
                // A callback may stop at any iteration: one per submission.
                let batch = if watched {
                    1
                } else {
                    fieldray::gpu::pcg::BATCH
                };
                let (x, info) = fieldray::gpu::pcg::solve(
                    dom,
                    b,
                    x0.as_deref(),
                    kind,
                    opts,
                    batch,
                    &mut progress,
                    cancel,
                )?;
                (x.into_iter().map(|v| T::from_f64(v as f64)).collect(), info)
            }
        };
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

/// `fieldray._native.PoissonMultigrid(domain, sweeps, finest_spacing)`: the
/// V-cycle of the hierarchy below `domain`, a coarse level built with
/// `PoissonDomain(..., level=l)` of a grid whose finest x spacing is
/// `finest_spacing` (the coarse levels a solver over ranks gathers).
#[pyclass(name = "PoissonMultigrid", module = "fieldray._native", frozen)]
pub struct PyMultigrid {
    dom: Domain,
    mg: Multigrid<f64>,
}

#[pymethods]
impl PyMultigrid {
    #[new]
    fn new(domain: &PyDomain, sweeps: usize, finest_spacing: f64) -> PyResult<Self> {
        if !(finest_spacing.is_finite() && finest_spacing > 0.0) {
            return Err(PyValueError::new_err(format!(
                "finest_spacing: expected a positive finite cell size, got {finest_spacing}"
            )));
        }
        let mg = Multigrid::from_level(&domain.inner, sweeps, finest_spacing).map_err(to_pyerr)?;
        Ok(Self {
            dom: domain.inner.clone(),
            mg,
        })
    }

    /// Number of grids, this one included.
    #[getter]
    fn n_levels(&self) -> usize {
        self.mg.n_levels()
    }

    /// One V-cycle from a zero guess: `h ≈ A⁻¹ r` (float64).
    fn apply<'py>(
        &self,
        py: Python<'py>,
        r: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let r = flat(&r, self.dom.len(), "r")?;
        let mut h = vec![0.0; r.len()];
        py.detach(|| self.mg.apply(&self.dom, r, &mut h));
        Ok(PyArray1::from_vec(py, h))
    }
}

/// `fieldray._native.PoissonTransfer(fine, coarse, planar)`: the V-cycle's
/// restriction and prolongation between two levels (`[nx, ny, nz]` cells
/// each) on windows of planes along the slab axis (z, or y when planar), for
/// the multigrid over ranks. Vectors are float64 over a window's cells.
#[pyclass(name = "PoissonTransfer", module = "fieldray._native", frozen)]
pub struct PyTransfer {
    inner: multigrid::SlabTransfer,
}

#[pymethods]
impl PyTransfer {
    #[new]
    fn new(fine: [usize; 3], coarse: [usize; 3], planar: bool) -> PyResult<Self> {
        let inner = multigrid::SlabTransfer::new(fine, coarse, planar).map_err(to_pyerr)?;
        Ok(Self { inner })
    }

    /// `out = scale · Pᵀ r` on coarse planes `c0 .. c0 + nc` (zero where
    /// `keep` is 0) from `r` on fine planes `f0 ..`.
    #[allow(clippy::too_many_arguments)]
    fn restrict(
        &self,
        py: Python<'_>,
        f0: usize,
        r: PyReadonlyArray1<'_, f64>,
        c0: usize,
        keep: PyReadonlyArray1<'_, u8>,
        mut out: PyReadwriteArray1<'_, f64>,
    ) -> PyResult<()> {
        let r = contiguous(r.as_slice(), "r")?;
        let keep = contiguous(keep.as_slice(), "keep")?;
        let out = contiguous(out.as_slice_mut(), "out")?;
        let t = &self.inner;
        let (fw, cw) = (t.window(f0, r.len(), true), t.window(c0, out.len(), false));
        py.detach(|| t.restrict(fw?, r, cw?, keep, out))
            .map_err(to_pyerr)
    }

    /// `x += P xc` on fine planes `f0 ..` (where `keep` is not 0) from `xc`
    /// on coarse planes `c0 ..`.
    #[allow(clippy::too_many_arguments)]
    fn prolong_add(
        &self,
        py: Python<'_>,
        c0: usize,
        xc: PyReadonlyArray1<'_, f64>,
        f0: usize,
        keep: PyReadonlyArray1<'_, u8>,
        mut x: PyReadwriteArray1<'_, f64>,
    ) -> PyResult<()> {
        let xc = contiguous(xc.as_slice(), "xc")?;
        let keep = contiguous(keep.as_slice(), "keep")?;
        let x = contiguous(x.as_slice_mut(), "x")?;
        let t = &self.inner;
        let (cw, fw) = (t.window(c0, xc.len(), false), t.window(f0, x.len(), true));
        py.detach(|| t.prolong_add(cw?, xc, fw?, keep, x))
            .map_err(to_pyerr)
    }
}

fn contiguous<S>(s: Result<S, impl Sized>, arg: &str) -> PyResult<S> {
    s.map_err(|_| PyValueError::new_err(format!("{arg}: expected a contiguous array")))
}
