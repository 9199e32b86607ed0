"""Poisson solver: matrix-free PCG with the incomplete Poisson preconditioner
and geometric multigrid (thesis ch. 8).

The system is the positive-definite negative Laplacian of Eq. 8.4 on a grid of
cell types (Bridson–Müller-Fischer convention)::

    sum over non-SOLID neighbours j of (x_i - x_j) / h_axis**2 = b_i

for every FLUID cell i. SOLID cells are walls (no flux), AIR cells hold a
given (Dirichlet) value. Right-hand sides and solutions are arrays of the grid's
shape (``[y, x]`` or ``[z, y, x]``): at AIR cells ``b`` holds the Dirichlet
value and so does the solution; SOLID cells are ignored (0 in the solution).

>>> import numpy as np, fieldray.poisson as P
>>> dom = P.Domain.box((64, 64, 64))               # Dirichlet 0 around the box
>>> x, info = P.solve(np.ones(dom.shape), dom, precond="mg")
>>> info.converged, info.iterations
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _native, gpu
from ._checks import count, number

FLUID = 0
SOLID = 1
AIR = 2
PRECONDITIONERS = ("none", "jacobi", "ssor", "block-ssor", "ip", "mg")
# What the GPU solver applies (stencils evaluated in one pass).
GPU_PRECONDS = ("none", "jacobi", "ip", "mg")

__all__ = [
    "AIR",
    "FLUID",
    "PRECONDITIONERS",
    "SOLID",
    "Domain",
    "SolveInfo",
    "condition_number",
    "convergence_study",
    "operator",
    "plot_convergence",
    "preconditioner",
    "solve",
]


class Domain:
    """A 2D or 3D grid of cell types (``FLUID``, ``SOLID``, ``AIR``).

    ``cell_types``: integer array ``[y, x]`` or ``[z, y, x]``. ``spacing``: one
    cell size or one per axis, x first (``(sx, sy[, sz])``). ``outside``: what
    lies beyond the grid's faces, ``"air"`` (Dirichlet zero: the textbook
    Poisson matrix) or ``"solid"`` (walls).
    """

    def __init__(self, cell_types, spacing=1.0, outside: str = "air"):
        t = np.asarray(cell_types)
        if t.ndim not in (2, 3):
            raise ValueError(f"cell_types: expected a 2-D or 3-D array, got {t.ndim} dimensions")
        if t.size == 0:
            raise ValueError("cell_types: expected a non-empty array")
        if not (np.issubdtype(t.dtype, np.integer) or t.dtype == bool):
            raise TypeError(f"cell_types: expected integers (FLUID, SOLID, AIR), got {t.dtype}")
        if t.min() < FLUID or t.max() > AIR:  # the three codes are 0, 1, 2
            bad = ~np.isin(t, (FLUID, SOLID, AIR))
            raise ValueError(
                f"cell_types: expected only FLUID ({FLUID}), SOLID ({SOLID}) and AIR ({AIR}), "
                f"got the value {t[bad].flat[0]}"
            )
        if not (t == FLUID).any():
            raise ValueError("cell_types: expected at least one FLUID cell (an unknown), got none")
        if outside not in ("air", "solid"):
            raise ValueError(f"outside: expected 'air' or 'solid', got {outside!r}")
        self._types = np.ascontiguousarray(t, dtype=np.int8)
        self._types.setflags(write=False)
        self.ndim = t.ndim
        self.spacing = _spacing(spacing, t.ndim)
        self.outside = outside
        sp3 = self.spacing + (1.0,) * (3 - t.ndim)
        self._native = _native.PoissonDomain(
            self._types.reshape((1,) * (3 - t.ndim) + t.shape), t.ndim == 2, sp3, outside
        )

    @classmethod
    def box(cls, shape, spacing=1.0, outside: str = "air") -> Domain:
        """All cells FLUID: with ``outside="air"`` the standard Dirichlet problem."""
        return cls(np.full(tuple(int(s) for s in shape), FLUID, np.int8), spacing, outside)

    @property
    def cell_types(self) -> np.ndarray:
        """The cell types (read-only)."""
        return self._types

    @property
    def shape(self) -> tuple[int, ...]:
        return self._types.shape

    @property
    def n_unknowns(self) -> int:
        """Number of FLUID cells."""
        return self._native.n_fluid

    @property
    def n_floating(self) -> int:
        """FLUID components without any Dirichlet contact (pure Neumann parts):
        there the solution is defined up to a constant, fixed to zero mean."""
        return self._native.n_floating

    def __repr__(self) -> str:
        return (
            f"Domain(shape={self.shape}, unknowns={self.n_unknowns}, spacing={self.spacing}, "
            f"outside={self.outside!r})"
        )

    # -- helpers used by solve/operator ---------------------------------------------
    def _flat(self, a, name: str) -> np.ndarray:
        arr = np.asarray(a)
        if arr.shape != self.shape:
            raise ValueError(f"{name}: expected an array of the domain's shape {self.shape}, "
                             f"got {arr.shape}")
        if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
            raise TypeError(f"{name}: expected real numbers, got {arr.dtype}")
        arr = np.ascontiguousarray(arr, dtype=np.float64).reshape(-1)
        used = self._types.reshape(-1) != SOLID
        if not np.all(np.isfinite(arr[used])):
            raise ValueError(f"{name}: expected finite values at FLUID and AIR cells, "
                             "got NaN or infinity")
        return arr


def _spacing(spacing, ndim: int) -> tuple[float, ...]:
    try:
        s = np.asarray(spacing, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"spacing: expected one number or {ndim} (x first), got "
                         f"{spacing!r}") from None
    if s.size == 1:
        s = np.repeat(s, ndim)
    if s.size != ndim:
        raise ValueError(f"spacing: expected one number or {ndim} (x first), got {spacing!r}")
    if not np.all(np.isfinite(s) & (s > 0)):
        raise ValueError(f"spacing: expected positive finite cell sizes, got {spacing!r}")
    return tuple(float(v) for v in s)


@dataclass
class SolveInfo:
    """What a solve did. ``residuals[k]`` is the 2-norm of the (recursive)
    residual after iteration k (entry 0: the initial residual);
    ``true_residual`` is ``‖b − Ax‖`` recomputed in float64 for the returned x;
    ``converged`` is only true when that meets ``tolerance``."""

    iterations: int
    residuals: np.ndarray
    converged: bool
    reason: str
    seconds: float
    setup_seconds: float
    true_residual: float
    tolerance: float
    b_norm: float
    precond: str
    dtype: str
    restarts: int = 0
    projected: float = 0.0
    shape: tuple = ()
    #: wall time at each entry of ``residuals`` (filled by convergence studies)
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def relative_residual(self) -> float:
        return self.true_residual / self.b_norm if self.b_norm > 0 else self.true_residual


def _check_precond(precond: str, allow=PRECONDITIONERS) -> str:
    if not isinstance(precond, str) or precond not in allow:
        raise ValueError(f"precond: expected one of {', '.join(allow)}, got {precond!r}")
    return precond


def solve(b, domain: Domain, precond: str = "ip", rtol: float = 1e-6, atol: float = 0.0,
          maxiter: int | None = None, dtype=None, x0=None, callback=None,
          omega: float = 1.0, block: int = 128, sweeps: int = 2,
          threads: int | None = None, comm=None, overlap: bool = True,
          planes=None, device: str = "cpu") -> tuple[np.ndarray, SolveInfo]:
    """Solve the Poisson system of ``domain`` for the right-hand side ``b``.

    Stops when ``‖b − Ax‖ ≤ max(rtol·‖b‖, atol)`` holds for the *true* residual
    (recomputed in float64), or after ``maxiter`` iterations (default 10 · the
    largest grid dimension + 100). ``dtype`` (float32 or float64; default
    float64, float32 with ``device="gpu"``) is the working precision and that
    of the result. ``callback(iteration, residual_norm)`` is
    called every iteration; returning ``False`` stops. ``omega`` is the SSOR
    relaxation, ``block`` the block size (cells) of ``block-ssor``, ``sweeps``
    the smoothing sweeps of ``mg``. Returns ``(x, info)``.

    With ``comm`` (an mpi4py communicator, e.g. ``MPI.COMM_WORLD``; every rank
    calls with the whole problem) the ranks split the grid into slabs of
    planes along its first axis and iterate together (thesis Section 8.5,
    :mod:`fieldray.distributed.poisson`): every rank returns the whole
    solution and the same ``info``. There ``precond`` is ``none``,
    ``jacobi``, ``ip``, ``block-ssor`` (with ``block`` dividing the cells
    of a plane, so that no block crosses slabs) or ``mg`` (fine levels over
    the slabs, coarse levels gathered) and ``dtype`` float64;
    floating regions are solved in the zero-mean space as on one rank;
    ``planes`` gives each rank's number of planes (default: as even as
    possible) and ``overlap=False`` exchanges the ghost planes before
    computing instead of meanwhile.

    ``device="gpu"`` iterates on the GPU (:mod:`fieldray.gpu`) in float32
    with ``precond`` ``none``, ``jacobi``, ``ip`` or ``mg``: the CPU's float32
    iterates to rounding, with the same float64 true-residual check before
    convergence is reported; a domain with floating regions is refused
    (``ValueError``: it needs the CPU's zero-mean projection).
    ``device="auto"`` takes the GPU where one exists and the solve can run
    there (``dtype=float32``, one of those preconditioners, no ``comm``, no
    floating regions), else the CPU with a one-line notice.
    """
    if not isinstance(domain, Domain):
        raise TypeError(f"domain: expected a fieldray.poisson.Domain, got {type(domain).__name__}")
    _check_precond(precond)
    try:
        dt = np.dtype(dtype if dtype is not None else
                      np.float32 if device == "gpu" else np.float64)
    except TypeError:
        raise ValueError(f"dtype: expected float32 or float64, got {dtype!r}") from None
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype: expected float32 or float64, got {dt}")
    rtol = number(rtol, "rtol", lo=0.0)
    atol = number(atol, "atol", lo=0.0)
    if rtol == 0 and atol == 0:
        raise ValueError("rtol/atol: expected at least one positive tolerance, got both 0")
    if maxiter is None:
        maxiter = 10 * max(domain.shape) + 100
    if int(maxiter) != maxiter or maxiter < 1:
        raise ValueError(f"maxiter: expected a positive integer, got {maxiter!r}")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback: expected a callable (iteration, residual), got {callback!r}")
    if not (0 < float(omega) < 2):
        raise ValueError(f"omega: expected a relaxation factor in (0, 2), got {omega!r}")
    if int(block) != block or block < 1:
        raise ValueError(f"block: expected a positive number of cells, got {block!r}")
    if int(sweeps) != sweeps or not 1 <= sweeps <= 16:
        raise ValueError(f"sweeps: expected 1 to 16 smoothing sweeps, got {sweeps!r}")
    auto = device == "auto"
    if auto:
        floating = domain.n_floating > 0
        fits = dt == np.float32 and precond in GPU_PRECONDS and comm is None and not floating
        device = gpu.resolve("auto", fits, "a domain with floating regions" if floating else
                             f"a {dt.name} solve with precond={precond!r}"
                             + (" over ranks" if comm is not None else ""))
    else:
        device = gpu._check(device)
    if device == "gpu":
        if comm is not None:
            raise ValueError("device: the solver over ranks (comm) runs on the CPU; "
                             "use device='cpu'")
        if dt != np.float32:
            raise ValueError(f"dtype: the GPU solver works in float32, got {dt}")
        if precond not in GPU_PRECONDS:
            raise ValueError(f"precond: the GPU solver takes {', '.join(GPU_PRECONDS)}, "
                             f"got {precond!r}")
        if domain.n_floating > 0:
            raise ValueError(f"domain: {domain.n_floating} region(s) without Dirichlet "
                             f"contact (floating) need the zero-mean projection, which the "
                             f"GPU solver does not do; use device='cpu'")
    if comm is not None:
        from .distributed import poisson as _dist

        if dt != np.float64:
            raise ValueError(f"dtype: the solver over ranks (comm) works in float64, got {dt}")
        return _dist.solve(b, domain, precond, rtol, atol, int(maxiter), x0, callback, comm,
                           overlap=bool(overlap), planes=planes, omega=float(omega),
                           block=int(block), sweeps=int(sweeps))
    bf = domain._flat(b, "b")
    x0f = None if x0 is None else domain._flat(x0, "x0")
    if threads is not None:
        threads = count(threads, "threads", 1)
    # The system is linear: solved for b scaled by a power of two to a
    # largest value in [0.5, 1) (exact), the solution scaled back. Far from
    # 1, ‖b‖² leaves the floating range (b ~ 1e20 in float32, 1e160 in
    # float64) and the solve broke down or reported an infinite residual
    # as converged.
    peak = float(np.max(np.abs(bf))) if bf.size else 0.0
    unit = 2.0 ** -np.frexp(peak)[1] if peak > 0 else 1.0
    rhs = domain._native.rhs(bf * unit)
    args = (rhs, None if x0f is None else x0f * unit, precond, rtol, atol * unit,
            int(maxiter), dt.name, float(omega), int(block), int(sweeps),
            None if callback is None else (lambda i, r: callback(i, r / unit)), threads)
    (xf, d), _ = gpu.run(device, auto, "solving", lambda dev: domain._native.solve(*args, dev))
    types = domain.cell_types.reshape(-1)
    xf = np.asarray(xf) / np.asarray(unit, dtype=dt)
    air = types == AIR
    xf[air] = bf[air]
    xf[types == SOLID] = 0
    info = SolveInfo(
        iterations=d["iterations"], residuals=np.asarray(d["residuals"]) / unit,
        converged=d["converged"], reason=d["reason"], seconds=d["seconds"],
        setup_seconds=d["setup_seconds"], true_residual=d["true_residual"] / unit,
        tolerance=d["tolerance"] / unit, b_norm=d["b_norm"] / unit, precond=precond,
        dtype=dt.name, restarts=d["restarts"], projected=d["projected"] / unit,
        shape=domain.shape,
    )
    return xf.reshape(domain.shape), info


# -- the operator and preconditioners as matrices, for checking ----------------------


def operator(domain: Domain):
    """The system matrix over the FLUID cells in C order, as ``scipy.sparse``
    CSR, assembled independently of the matrix-free kernels."""
    import scipy.sparse as sp

    t = domain.cell_types
    shape = t.shape
    fluid = (t == FLUID).reshape(-1)
    number_of = -np.ones(t.size, np.int64)
    number_of[fluid] = np.arange(int(fluid.sum()))
    rows, cols, vals = [], [], []
    diag = np.zeros(t.size)
    grid = np.indices(shape).reshape(domain.ndim, -1)
    flat = np.arange(t.size)
    tf = t.reshape(-1)
    for ax in range(domain.ndim):
        h = domain.spacing[domain.ndim - 1 - ax]
        a = 1.0 / (h * h)
        stride = int(np.prod(shape[ax + 1:]))
        for step in (-1, 1):
            q = grid[ax] + step
            inside = (q >= 0) & (q < shape[ax])
            j = np.where(inside, flat + step * stride, 0)
            ntype = np.where(inside, tf[j], SOLID if domain.outside == "solid" else AIR)
            contributes = fluid & (ntype != SOLID)
            diag[contributes] += a
            couple = fluid & inside & (ntype == FLUID)
            rows.append(number_of[flat[couple]])
            cols.append(number_of[j[couple]])
            vals.append(np.full(int(couple.sum()), -a))
    rows.append(number_of[fluid])
    cols.append(number_of[fluid])
    vals.append(diag[fluid])
    n = int(fluid.sum())
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    )


def preconditioner(domain: Domain, precond: str = "ip", omega: float = 1.0, block: int = 128,
                   sweeps: int = 2):
    """``M⁻¹`` of a preconditioner as a ``scipy.sparse.linalg.LinearOperator``
    over the FLUID cells (the same numbering as :func:`operator`)."""
    from scipy.sparse.linalg import LinearOperator

    _check_precond(precond)
    fluid = domain.cell_types.reshape(-1) == FLUID
    n = int(fluid.sum())

    def matvec(v):
        full = np.zeros(domain.cell_types.size)
        full[fluid] = np.asarray(v, dtype=np.float64).reshape(-1)
        h = domain._native.precondition(full, precond, float(omega), int(block), int(sweeps))
        return np.asarray(h)[fluid]

    return LinearOperator((n, n), matvec=matvec, rmatvec=matvec, dtype=np.float64)


def _dense_inverse_preconditioner(domain: Domain, precond: str, **params) -> np.ndarray:
    a = operator(domain).toarray()
    if precond == "ip-complete":
        lower = np.tril(a, -1)
        dinv = np.diag(1.0 / np.diag(a))
        eye = np.eye(len(a))
        return (eye - lower @ dinv) @ (eye - dinv @ lower.T)
    m = preconditioner(domain, precond, **params)
    return np.column_stack([m.matvec(e) for e in np.eye(m.shape[0])])


def condition_number(domain: Domain, precond: str = "none", **params):
    """``(λ_max, λ_min, κ)`` of ``M⁻¹A`` by dense eigenvalues (small systems).

    ``precond`` is one of :data:`PRECONDITIONERS` or ``"ip-complete"``, the
    complete product ``(I − LD⁻¹)(I − D⁻¹Lᵀ)`` of Eq. 8.14 before the stencil is
    made incomplete (what the thesis's Table 8.1 lists as IP).
    """
    _check_precond(precond, PRECONDITIONERS + ("ip-complete",))
    if domain.n_unknowns > 4000:
        raise ValueError(f"domain: expected at most 4000 unknowns for dense eigenvalues, "
                         f"got {domain.n_unknowns}")
    a = operator(domain).toarray()
    minv = _dense_inverse_preconditioner(domain, precond, **params)
    # M⁻¹A is similar to the symmetric M^-1/2 A M^-1/2: its eigenvalues are real.
    ev = np.linalg.eigvals(minv @ a).real
    if domain.n_floating:
        ev = np.sort(np.abs(ev))[domain.n_floating:]  # drop the null space
    lmax, lmin = float(ev.max()), float(ev.min())
    return lmax, lmin, lmax / lmin


# -- convergence studies (Figs. 8.4–8.7) --------------------------------------------


def convergence_study(size: int, preconds=PRECONDITIONERS, rhs: str = "random", rtol=1e-6,
                      dtype=np.float64, seed: int = 0, ndim: int = 3, maxiter=None,
                      progress=None, **params) -> dict[str, SolveInfo]:
    """Solve the Dirichlet box problem of ``size``³ (or ``size``² for
    ``ndim=2``) with each preconditioner; returns ``{name: info}`` with
    ``info.times`` the wall time at each iteration. ``progress(name,
    iteration, residual)``, if given, is called after every iteration; other
    keywords go to :func:`solve`."""
    import time

    dom = Domain.box((size,) * ndim)
    if rhs == "random":
        b = np.random.default_rng(seed).standard_normal(dom.shape)
    elif rhs == "ones":
        b = np.ones(dom.shape)
    else:
        raise ValueError(f"rhs: expected 'random' or 'ones', got {rhs!r}")
    out = {}
    for name in preconds:
        stamps = []
        t0 = time.perf_counter()

        def callback(k, r, name=name, stamps=stamps, t0=t0):
            stamps.append(time.perf_counter() - t0)
            if progress is not None:
                progress(name, k, r)

        _, info = solve(b, dom, precond=name, rtol=rtol, dtype=dtype, maxiter=maxiter,
                        callback=callback, **params)
        info.times = np.concatenate([[0.0], np.asarray(stamps)])
        out[name] = info
    return out


def plot_convergence(studies: dict[int, dict[str, SolveInfo]], path):
    """Residual against iteration (top) and time (bottom), one column per size,
    as Figs. 8.4–8.7; writes ``path`` (PNG/PDF/SVG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted(studies)
    fig, axes = plt.subplots(2, len(sizes), figsize=(4.2 * len(sizes), 7), squeeze=False)
    for col, n in enumerate(sizes):
        for name, info in studies[n].items():
            res = info.residuals / max(info.residuals[0], 1e-300)
            axes[0, col].semilogy(np.arange(len(res)), res, label=name)
            t = info.times if len(info.times) == len(res) else np.linspace(0, info.seconds,
                                                                            len(res))
            axes[1, col].semilogy(t * 1e3, res, label=name)
        shape = next(iter(studies[n].values())).shape
        axes[0, col].set_title(" × ".join(map(str, shape)) + " unknowns")
        axes[0, col].set_xlabel("iteration")
        axes[1, col].set_xlabel("time [ms]")
        for row in (0, 1):
            axes[row, col].set_ylabel("‖r‖ / ‖r₀‖")
            axes[row, col].grid(True, which="both", alpha=0.3)
    axes[0, 0].legend()
    fig.tight_layout()
    from .io import atomic_output

    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return path
