//! The preconditioned conjugate gradient method (Algorithm 8.1) in two
//! fused passes per iteration, with the true residual checked in f64 before
//! convergence is reported.

use super::domain::Domain;
use super::kernels::{direction_matvec, dot, true_residual, update, update_fused};
use super::precond::Preconditioner;
use super::Real;
use crate::cancel::Cancel;
use crate::{ensure_shape, ensure_value, Result};

#[derive(Clone, Debug)]
pub struct SolveOptions {
    pub rtol: f64,
    pub atol: f64,
    pub max_iterations: usize,
    /// Residual replacements allowed when the recursive residual has
    /// converged but the true one has not (rounding drift, float32).
    pub max_restarts: usize,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            rtol: 1e-6,
            atol: 0.0,
            max_iterations: 10_000,
            max_restarts: 4,
        }
    }
}

/// Why the solver stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reason {
    /// The true residual meets `max(rtol‖b‖, atol)`.
    Converged,
    /// `b` (after removing its null-space part) is zero: x = 0 (or x0's
    /// null-space part) is exact.
    ZeroRhs,
    MaxIterations,
    /// The recursive residual converged but the true residual stays above
    /// the tolerance: the working precision cannot represent a solution
    /// that accurate.
    PrecisionFloor,
    /// `dᵀAd ≤ 0` or a non-finite value: the operator or preconditioner is
    /// not positive definite on this input.
    Breakdown,
    /// The callback asked to stop.
    Stopped,
}

impl Reason {
    pub fn converged(self) -> bool {
        matches!(self, Reason::Converged | Reason::ZeroRhs)
    }
    pub fn describe(self) -> &'static str {
        match self {
            Reason::Converged => "converged: true residual meets the tolerance",
            Reason::ZeroRhs => "converged: the right-hand side is zero",
            Reason::MaxIterations => "stopped: maximum number of iterations reached",
            Reason::PrecisionFloor => {
                "stopped: the true residual cannot reach the tolerance in this precision"
            }
            Reason::Breakdown => "stopped: breakdown (the system is not positive definite)",
            Reason::Stopped => "stopped by the callback",
        }
    }
}

#[derive(Clone, Debug)]
pub struct SolveInfo {
    pub iterations: usize,
    /// ‖r‖₂ of the recursive residual: entry 0 is the initial residual,
    /// entry k the residual after iteration k.
    pub residuals: Vec<f64>,
    /// ‖b − Ax‖₂ recomputed in f64 for the returned x.
    pub true_residual: f64,
    /// ‖b‖₂ of the homogeneous right-hand side (after projection).
    pub b_norm: f64,
    pub tolerance: f64,
    pub reason: Reason,
    /// Residual replacements performed.
    pub restarts: usize,
    /// Largest mean removed from b on a floating component (0 when the
    /// system is non-singular).
    pub projected: f64,
}

/// What every PCG starts from (on the CPU and the GPU alike).
pub(crate) struct Start<T> {
    /// The right-hand side: zero off FLUID cells, null-space part removed.
    pub b: Vec<f64>,
    /// `x0` at FLUID cells (or zero), in the working precision.
    pub x: Vec<T>,
    /// `b − A x` in f64, and its norm.
    pub r64: Vec<f64>,
    pub true_norm: f64,
    /// Tolerance, ‖b‖ and the projected mean filled in; residuals[0] set.
    pub info: SolveInfo,
    /// `x` already solves the system (`info.reason` says why).
    pub done: bool,
}

/// Check the arguments and set up a solve: see [`Start`].
pub(crate) fn start<T: Real>(
    dom: &Domain,
    b: &[f64],
    x0: Option<&[f64]>,
    opts: &SolveOptions,
) -> Result<Start<T>> {
    let n = dom.len();
    ensure_shape!(b.len() == n, "b", format!("{n} values"), b.len());
    ensure_value!(
        opts.rtol >= 0.0 && opts.atol >= 0.0 && (opts.rtol > 0.0 || opts.atol > 0.0),
        "rtol/atol",
        "non-negative tolerances, not both zero",
        format!("rtol={}, atol={}", opts.rtol, opts.atol)
    );
    let mut b = b.to_vec();
    for (c, v) in b.iter_mut().enumerate() {
        if dom.codes[c] == 0 {
            *v = 0.0;
        }
    }
    let projected = dom.project(&mut b);
    let b_norm = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    let tol = (opts.rtol * b_norm).max(opts.atol);

    let mut x = vec![T::ZERO; n];
    if let Some(x0) = x0 {
        ensure_shape!(x0.len() == n, "x0", format!("{n} values"), x0.len());
        for c in 0..n {
            if dom.codes[c] != 0 {
                x[c] = T::from_f64(x0[c]);
            }
        }
    }
    let mut info = SolveInfo {
        iterations: 0,
        residuals: Vec::new(),
        true_residual: 0.0,
        b_norm,
        tolerance: tol,
        reason: Reason::MaxIterations,
        restarts: 0,
        projected,
    };
    let (r64, true_norm) = true_residual(dom, &b, &x);
    info.residuals.push(true_norm);
    let mut done = false;
    if b_norm == 0.0 && x0.is_none() {
        info.reason = Reason::ZeroRhs;
        done = true;
    } else if true_norm <= tol {
        info.true_residual = true_norm;
        info.reason = Reason::Converged;
        done = true;
    }
    Ok(Start {
        b,
        x,
        r64,
        true_norm,
        info,
        done,
    })
}

/// After the recursive residual met the tolerance at `x`: `Ok(norm)` when
/// the true residual does too, else whether to restart from the true
/// residual (`Err(Some(r64))`) or stop at the precision floor (`Err(None)`);
/// updates `true_norm` and the restart count.
#[allow(clippy::type_complexity)]
pub(crate) fn confirm<T: Real>(
    dom: &Domain,
    b: &[f64],
    x: &[T],
    true_norm: &mut f64,
    info: &mut SolveInfo,
    opts: &SolveOptions,
) -> std::result::Result<(), Option<Vec<f64>>> {
    let (r64, norm) = true_residual(dom, b, x);
    let tol = info.tolerance;
    if norm <= tol {
        *true_norm = norm;
        info.reason = Reason::Converged;
        return Ok(());
    }
    // Replace the drifted residual by the true one and restart, unless the
    // last replacement did not help.
    if info.restarts >= opts.max_restarts || norm > 0.5 * *true_norm {
        *true_norm = norm;
        info.reason = Reason::PrecisionFloor;
        return Err(None);
    }
    *true_norm = norm;
    info.restarts += 1;
    Err(Some(r64))
}

/// Count an iteration whose recursive residual norm is `res`; `false`
/// (with the reason set) when `progress` asks to stop.
pub(crate) fn record(
    info: &mut SolveInfo,
    res: f64,
    progress: &mut dyn FnMut(usize, f64) -> bool,
) -> bool {
    info.iterations += 1;
    info.residuals.push(res);
    if !progress(info.iterations, res) {
        info.reason = Reason::Stopped;
        return false;
    }
    true
}

/// Solve `A x = b` for the homogeneous right-hand side `b` (see
/// [`Domain::rhs`]) from `x0` (or zero). `progress(k, ‖r‖)` is called every
/// iteration and may return `false` to stop.
pub fn solve<T: Real>(
    dom: &Domain,
    b: &[f64],
    x0: Option<&[f64]>,
    pc: &dyn Preconditioner<T>,
    opts: &SolveOptions,
    progress: &mut dyn FnMut(usize, f64) -> bool,
    cancel: &Cancel,
) -> Result<(Vec<T>, SolveInfo)> {
    let n = dom.len();
    let singular = dom.n_floating() > 0;
    let Start {
        b,
        x,
        r64,
        true_norm,
        mut info,
        done,
    } = start::<T>(dom, b, x0, opts)?;
    let (mut x, mut true_norm, tol) = (x, true_norm, info.tolerance);
    if done {
        return Ok((x, info));
    }

    let fused = if singular { None } else { pc.fused() };
    let mut r: Vec<T> = r64.iter().map(|&v| T::from_f64(v)).collect();
    let mut r_new = vec![T::ZERO; n];
    let mut h = vec![T::ZERO; n];
    let mut d = vec![T::ZERO; n];
    let mut d_new = vec![T::ZERO; n];
    let mut t = vec![T::ZERO; n];
    let precondition = |r: &[T], h: &mut [T]| {
        pc.apply(dom, r, h);
        if singular {
            dom.project(h);
        }
    };

    'restart: loop {
        precondition(&r, &mut h);
        let mut rho = dot(&r, &h);
        let mut beta = T::ZERO;
        loop {
            cancel.check()?;
            if info.iterations >= opts.max_iterations {
                info.reason = Reason::MaxIterations;
                break 'restart;
            }
            let sigma = direction_matvec(dom, &h, &d, beta, &mut d_new, &mut t);
            std::mem::swap(&mut d, &mut d_new);
            if !(sigma > 0.0 && sigma.is_finite() && rho.is_finite()) {
                info.reason = Reason::Breakdown;
                break 'restart;
            }
            let alpha = T::from_f64(rho / sigma);
            let (rho_new, rr) = match fused {
                Some(kind) => {
                    update_fused(dom, kind, alpha, &d, &t, &mut x, &r, &mut r_new, &mut h)
                }
                None => {
                    let rr = update(dom, alpha, &d, &t, &mut x, &r, &mut r_new);
                    precondition(&r_new, &mut h);
                    (dot(&r_new, &h), rr)
                }
            };
            std::mem::swap(&mut r, &mut r_new);
            let res = rr.sqrt();
            if !record(&mut info, res, progress) {
                break 'restart;
            }
            if res <= tol {
                match confirm(dom, &b, &x, &mut true_norm, &mut info, opts) {
                    Ok(()) | Err(None) => break 'restart,
                    Err(Some(r64)) => {
                        r = r64.iter().map(|&v| T::from_f64(v)).collect();
                        continue 'restart;
                    }
                }
            }
            beta = T::from_f64(rho_new / rho);
            rho = rho_new;
        }
    }
    if singular {
        dom.project(&mut x);
    }
    if info.reason != Reason::Converged {
        true_norm = true_residual(dom, &b, &x).1;
    }
    info.true_residual = true_norm;
    Ok((x, info))
}
