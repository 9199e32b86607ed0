"""The preconditioned conjugate-gradient Poisson solver over z-slabs
(thesis Section 8.5, Figs. 8.1 and 8.2, Table 8.2).

Each rank holds its slab of the domain with a ghost plane on each side
(:class:`.slabs.Slabs`) and runs the same iteration as the one-node solver
(``fieldray.poisson.solve``: Algorithm 8.1 with the two fused passes, the
float64 true-residual check and its restarts) on its rows, with the core's
row kernels. A pass whose stencil reads the neighbours' planes exchanges
them first:

- pass 1 (``d' = h + β d``, ``t = A d'``) needs ``d'`` on the ghost planes;
- pass 2 (``x += α d``, ``r' = r − α t``, ``h = M⁻¹ r'``) needs ``r'`` there
  when ``M⁻¹`` is a stencil (``ip``).

Overlapped (the default, Fig. 8.2): a rank computes its two boundary planes
of ``d'`` (or ``r'``) first, posts their sends and the receives of its
ghosts, runs the kernel on its interior planes meanwhile, then on the
boundary planes. Not overlapped ("n.o." in Table 8.2): the exchange, then
all planes. Both give the same iterates bit for bit: every row is computed
by the same kernel from the same numbers, and every dot product is the sum
of the rows' dots in row order, then of the ranks' sums in rank order.

The ghost values enter the kernels through the slots they read: a pass-1
kernel reads ``h + β d`` at a neighbour, so the received ``d'`` goes into
``h``'s ghost plane with ``d``'s ghost set to zero (``d' + β · 0 = d'``
exactly); pass 2 reads ``r − α t``, so ``r'`` goes into ``r``'s ghost with
``t``'s ghost zero.

Distributed here: the stencil preconditioners ``none``, ``jacobi`` and
``ip``, and ``block-ssor`` with blocks that never cross a plane (``block``
dividing the plane's cells: then every block lies in one slab, and pass 2
is the one-node solver's unfused update with the blocks applied per slab),
and the multigrid V-cycle ``mg`` (:mod:`.multigrid`: its fine levels
smoothed and transferred over the slabs, its coarse levels gathered).
Floating (pure-Neumann) regions are solved in the zero-mean space as on one
node: their means are removed from ``b``, from every preconditioned residual
and from the solution, the sums per region added over the ranks.
"""

from __future__ import annotations

import math
import time
import zlib

import numpy as np

from ..collective import sum_in_rank_order
from .slabs import Slabs

#: The preconditioners that run over slabs (the one-node ones but ``ssor``,
#: whose sweep runs through the whole grid in order).
PRECONDITIONERS = ("none", "jacobi", "ip", "block-ssor", "mg")
#: ... of which these are stencils the update pass evaluates in place.
STENCILS = ("none", "jacobi", "ip")
#: Restarts from the true residual before giving up (as the one-node solver).
MAX_RESTARTS = 4


class _Slab:
    """One rank's slab: its planes with ghosts as a core domain, and the
    rows of its owned, interior and boundary planes."""

    def __init__(self, read_types, slabs: Slabs, spacing: tuple, outside: str):
        from .. import _native

        self.slabs = slabs
        # Two planes of cell types beyond each side: a ghost cell's diagonal
        # (which the ip stencil reads) depends on the plane past it. Values
        # travel only in the first ghost plane.
        e0, e1 = self.extent(slabs)
        self.e0 = e0
        local = np.ascontiguousarray(read_types(e0, e1), dtype=np.int8)
        self.shape = local.shape
        self.plane = int(np.prod(local.shape[1:]))  # cells per plane
        self.rows_per_plane = local.shape[1] if local.ndim == 3 else 1
        sp3 = tuple(spacing) + (1.0,) * (3 - local.ndim)
        self.native = _native.PoissonDomain(
            local.reshape((1,) * (3 - local.ndim) + local.shape), local.ndim == 2, sp3,
            outside)
        self.native_types = local.reshape(-1)
        self.fluid = self.native_types == 0
        self.p0, self.p1 = slabs.z0 - e0, slabs.z1 - e0  # owned local planes
        #: the owned planes with their ghosts, as the halo exchange sees them
        self.halo = slice(slabs.g0 - e0, slabs.g1 - e0)
        self.ghosts = [g for g in (self.p0 - 1, self.p1) if self.halo.start <= g < self.halo.stop]
        self.n = local.size

    @staticmethod
    def extent(slabs: Slabs) -> tuple[int, int]:
        """The planes a rank reads: its own, and two beyond each side."""
        return max(slabs.z0 - 2, 0), min(slabs.z1 + 2, slabs.n)

    def rows(self, p0: int, p1: int) -> tuple[int, int]:
        return p0 * self.rows_per_plane, p1 * self.rows_per_plane

    def cells(self, p0: int, p1: int) -> slice:
        return slice(p0 * self.plane, p1 * self.plane)

    @property
    def owned_cells(self) -> slice:
        return self.cells(self.p0, self.p1)

    def planes(self, v: np.ndarray) -> np.ndarray:
        """``v`` viewed as ``(local planes, cells per plane)``."""
        return v.reshape(-1, self.plane)

    def boundary(self) -> list:
        """The owned planes next to a neighbour (the ones its ghosts copy)."""
        s = self.slabs
        out = []
        if s.rank > 0:
            out.append(self.p0)
        if s.rank < s.size - 1 and (self.p1 - 1) not in out:
            out.append(self.p1 - 1)
        return out


class _Floating:
    """The floating regions' null space over the ranks: each region's mean
    over its cells (summed per rank in cell order, then over the ranks in
    rank order) removed from the owned cells of a vector."""

    NONE = np.iinfo(np.uint32).max

    def __init__(self, domain, sl: _Slab):
        labels = np.asarray(domain._native.floating_labels())
        self.k = int(domain.n_floating)
        self.sizes = np.bincount(labels[labels != self.NONE], minlength=self.k)
        cells = slice(sl.e0 * sl.plane, (sl.e0 + sl.shape[0]) * sl.plane)
        self.own = sl.owned_cells
        mine = labels[cells][self.own]
        self.where = np.flatnonzero(mine != self.NONE)
        self.labels = mine[self.where].astype(np.intp)
        self.comm = sl.slabs.comm

    def project(self, v) -> float:
        """Remove the means in place; the largest mean removed."""
        own = v[self.own]
        sums = np.bincount(self.labels, weights=own[self.where], minlength=self.k)
        total = sum_in_rank_order(self.comm, sums)
        means = total / self.sizes
        own[self.where] -= means[self.labels]
        return float(np.abs(means).max())


def _check_args(precond: str, plane: int, block: int) -> None:
    if precond not in PRECONDITIONERS:
        raise ValueError(f"precond: expected one of {', '.join(PRECONDITIONERS)} with comm "
                         f"(the preconditioners that run over slabs), got {precond!r}")
    if precond == "block-ssor" and (block > plane or plane % block):
        raise ValueError(f"block: with comm, block-ssor's blocks must not cross a plane of "
                         f"{plane} cells (so that each lies in one slab): give a block that "
                         f"divides {plane}, got {block}")


def solve(b, domain, precond: str, rtol: float, atol: float, maxiter: int, x0, callback,
          comm, overlap: bool = True, planes=None, omega: float = 1.0, block: int = 128,
          sweeps: int = 2):
    """:func:`fieldray.poisson.solve` over the ranks of ``comm`` (each rank
    given the whole problem): the whole solution and the same
    :class:`~fieldray.poisson.SolveInfo` on every rank. ``planes``: each
    rank's number of planes (axis 0); ``overlap``: Fig. 8.2's overlapped
    halo exchange (``False``: the n.o. variant); ``omega``, ``block``: the
    block-SSOR preconditioner's; ``sweeps``: the multigrid's."""
    from ..collective import check_same_everywhere, raise_if_any_failed
    from ..poisson import AIR, SOLID

    t_setup = time.perf_counter()
    error = None
    try:  # every rank learns of a bad argument on any rank: no rank waits alone
        _check_args(precond, int(np.prod(domain.shape[1:])), block)
        slabs = Slabs(domain.shape[0], comm, planes)
        read_types = lambda z0, z1: domain.cell_types[z0:z1]  # noqa: E731
        sl = _Slab(read_types, slabs, domain.spacing, domain.outside)
        bf = domain._flat(b, "b")
        x0f = None if x0 is None else domain._flat(x0, "x0")
    except (ValueError, TypeError) as e:
        error = e
    raise_if_any_failed(comm, error, ValueError, own=(ValueError, TypeError))
    check_same_everywhere(comm, (domain.shape, zlib.crc32(domain.cell_types), domain.spacing,
                                 domain.outside, precond, rtol, atol, maxiter, bool(overlap)),
                          "poisson.solve")
    cells = slice(sl.e0 * sl.plane, (sl.e0 + sl.shape[0]) * sl.plane)
    floating = _Floating(domain, sl) if domain.n_floating > 0 else None
    pc = _Precond(precond, omega, block, sweeps, sl, read_types, domain.spacing, domain.outside)
    x, info = _iterate(sl, bf[cells], None if x0f is None else x0f[cells], floating, pc,
                       rtol, atol, maxiter, callback, overlap, t_setup)
    whole = slabs.gather_all(sl.planes(x)[sl.halo]).reshape(-1)
    types = domain.cell_types.reshape(-1)
    air = types == AIR
    whole[air] = bf[air]
    whole[types == SOLID] = 0
    info.shape = domain.shape
    return whole.reshape(domain.shape), info


def solve_slabs(cell_types, b, comm, *, shape=None, spacing=1.0, outside: str = "air",
                precond: str = "ip", rtol: float = 1e-6, atol: float = 0.0, maxiter=None,
                x0=None, callback=None, overlap: bool = True, planes=None, omega: float = 1.0,
                block: int = 128, sweeps: int = 2):
    """The slab-local form, for domains larger than one rank's memory: each
    rank reads only its slab and two planes beyond each side, and returns
    only its slab of the solution.

    ``cell_types``, ``b`` (and ``x0``) are read by planes of their first
    axis: arrays that slice lazily (a Zarr array, a NumPy memory map, or
    any array) or callables ``f(z0, z1)`` returning the planes ``z0 ..
    z1 - 1`` (then ``shape`` gives the whole grid's). Returns ``(x, info,
    (z0, z1))``: this rank's planes ``z0 .. z1 - 1`` of the solution (AIR
    cells their Dirichlet values, SOLID zero) and the same
    :class:`~fieldray.poisson.SolveInfo` on every rank.

    Floating (pure-Neumann) regions need the whole grid to be found, so they
    are not looked for here: give each FLUID region a Dirichlet (AIR) cell,
    else its solve is reported as not converged (or, with a right-hand side
    of zero mean there, converges to one of its solutions)."""
    from ..collective import check_same_everywhere, raise_if_any_failed
    from ..poisson import AIR, SOLID, _spacing

    t_setup = time.perf_counter()
    error = None
    try:
        shape = tuple(int(n) for n in (shape if shape is not None else cell_types.shape))
        if len(shape) not in (2, 3) or min(shape) < 1:
            raise ValueError(f"shape: expected the whole grid's 2 or 3 sizes, got {shape}")
        if outside not in ("air", "solid"):
            raise ValueError(f"outside: expected 'air' or 'solid', got {outside!r}")
        spacing = _spacing(spacing, len(shape))
        if maxiter is None:
            maxiter = 10 * max(shape) + 100
        _check_args(precond, int(np.prod(shape[1:])), block)
        if int(sweeps) != sweeps or not 1 <= sweeps <= 16:
            raise ValueError(f"sweeps: expected 1 to 16 smoothing sweeps, got {sweeps!r}")
        slabs = Slabs(shape[0], comm, planes)
        e0, e1 = _Slab.extent(slabs)
        planes_of = {name: _reader(src, name, shape) for name, src in
                     (("cell_types", cell_types), ("b", b), ("x0", x0)) if src is not None}
        sl = _Slab(planes_of["cell_types"], slabs, spacing, outside)
        bl = planes_of["b"](e0, e1).astype(np.float64).reshape(-1)
        x0l = planes_of["x0"](e0, e1).astype(np.float64).reshape(-1) if "x0" in planes_of \
            else None
        used = sl.native_types != SOLID
        for name, v in (("b", bl), ("x0", x0l)):
            if v is not None and not np.all(np.isfinite(v[used])):
                raise ValueError(f"{name}: expected finite values at FLUID and AIR cells, got "
                                 "NaN or infinity")
    except (ValueError, TypeError) as e:
        error = e
    raise_if_any_failed(comm, error, ValueError, own=(ValueError, TypeError))
    check_same_everywhere(comm, (shape, spacing, outside, precond, rtol, atol, maxiter,
                                 bool(overlap)), "poisson.solve_slabs")
    pc = _Precond(precond, omega, block, sweeps, sl, planes_of["cell_types"], spacing, outside)
    x, info = _iterate(sl, bl, x0l, None, pc, rtol, atol, int(maxiter), callback, overlap,
                       t_setup)
    own = sl.owned_cells
    types = sl.native_types[own]
    xo = x[own]
    xo[types == AIR] = bl[own][types == AIR]
    xo[types == SOLID] = 0
    info.shape = shape
    return xo.reshape((slabs.z1 - slabs.z0, *shape[1:])), info, (slabs.z0, slabs.z1)


def _reader(src, name: str, shape):
    """``(z0, z1) -> planes`` of ``src`` (an array or a callable), checked."""
    def read(z0, z1):
        a = np.asarray(src(z0, z1) if callable(src) else src[z0:z1])
        want = (z1 - z0, *shape[1:])
        if a.shape != want:
            raise ValueError(f"{name}: expected planes {z0}..{z1 - 1} of shape {want}, got "
                             f"{a.shape}")
        return a
    return read


class _Precond:
    """The preconditioner a rank applies: its name and parameters, and for
    ``mg`` the V-cycle over the ranks (built here: a collective)."""

    def __init__(self, name, omega, block, sweeps, sl, read_types, spacing, outside):
        self.name, self.omega, self.block = name, float(omega), int(block)
        self.mg = None
        if name == "mg":
            from .multigrid import DistributedMultigrid

            self.mg = DistributedMultigrid(sl, read_types, spacing, outside, int(sweeps))


def _iterate(sl, b_local, x0_local, floating, pc, rtol, atol, maxiter, callback,
             overlap, t_setup):
    """The PCG iteration on one rank's slab (Algorithm 8.1 as the one-node
    solver runs it); ``(x over the slab's local planes, SolveInfo)``."""
    from ..poisson import SolveInfo

    slabs = sl.slabs
    comm = slabs.comm
    rhs = np.asarray(sl.native.rhs(np.ascontiguousarray(b_local, dtype=np.float64)))
    rhs = np.where(sl.fluid, rhs, 0.0)
    projected = floating.project(rhs) if floating is not None else 0.0
    own = sl.owned_cells
    b_norm = math.sqrt(slabs.sum(float(np.dot(rhs[own], rhs[own]))))
    tol = max(rtol * b_norm, atol)
    x = np.zeros(sl.n)
    if x0_local is not None:
        x[sl.fluid] = x0_local[sl.fluid]
    setup = time.perf_counter() - t_setup
    it = _Iteration(sl, pc, overlap, floating)
    residuals = []
    r, true_norm = it.true_residual(rhs, x)
    residuals.append(true_norm)
    reason, restarts = "max_iterations", 0
    iterations = 0
    if b_norm == 0.0 and x0_local is None:
        reason = "zero_rhs"
    elif true_norm <= tol:
        reason = "converged"
    else:
        reason = None
    while reason is None:  # 'restart
        h = it.precondition(r)
        rho = it.dot(r, h)
        beta = 0.0
        d = np.zeros(sl.n)
        while True:
            if iterations >= maxiter:
                reason = "max_iterations"
                break
            d, t, sigma = it.direction(h, d, beta)
            if not (sigma > 0.0 and math.isfinite(sigma) and math.isfinite(rho)):
                reason = "breakdown"
                break
            alpha = rho / sigma
            r, h, rho_new, rr = it.update(alpha, d, t, x, r)
            iterations += 1
            res = math.sqrt(rr)
            residuals.append(res)
            if callback is not None:
                stop = callback(iterations, res) is False
                if any(comm.allgather(stop)):
                    reason = "stopped"
                    break
            if res <= tol:
                r64, norm = it.true_residual(rhs, x)
                if norm <= tol:
                    true_norm, reason = norm, "converged"
                    break
                if restarts >= MAX_RESTARTS or norm > 0.5 * true_norm:
                    true_norm, reason = norm, "precision_floor"
                    break
                true_norm = norm
                restarts += 1
                r = r64
                break  # restart from the true residual
            beta = rho_new / rho
            rho = rho_new
    if floating is not None:
        floating.project(x)
    if reason != "converged":
        true_norm = it.true_residual(rhs, x)[1]
    seconds = time.perf_counter() - t_setup  # as the one-node solver: setup included
    info = SolveInfo(
        iterations=iterations, residuals=np.asarray(residuals),
        converged=reason in ("converged", "zero_rhs"), reason=_describe(reason),
        seconds=seconds, setup_seconds=setup, true_residual=true_norm, tolerance=tol,
        b_norm=b_norm, precond=pc.name, dtype="float64", restarts=restarts,
        projected=projected)
    return x, info


def _describe(reason: str) -> str:
    """The one-node solver's wording of each outcome."""
    return {
        "converged": "converged: true residual meets the tolerance",
        "zero_rhs": "converged: the right-hand side is zero",
        "max_iterations": "stopped: maximum number of iterations reached",
        "precision_floor": "stopped: the true residual cannot reach the tolerance in this "
                           "precision",
        "breakdown": "stopped: breakdown (the system is not positive definite)",
        "stopped": "stopped by the callback",
    }[reason]


class _Iteration:
    """The passes of one rank's PCG iteration with their halo exchanges."""

    def __init__(self, sl: _Slab, pc: _Precond, overlap: bool, floating=None):
        self.sl, self.pc, self.precond, self.overlap = sl, pc, pc.name, overlap
        self.floating = floating
        self.slabs = sl.slabs
        self.bnd = sl.boundary()
        lo = sl.p0 + (1 if sl.p0 in self.bnd else 0)
        hi = sl.p1 - (1 if (sl.p1 - 1) in self.bnd and sl.p1 - 1 >= lo else 0)
        self.inner = (lo, max(lo, hi))  # owned planes that read no ghost
        self.ghosts = sl.ghosts
        # Work arrays, reused: t and h every iteration, the spares of the
        # swapped pairs d / d' and r / r' (as the one-node solver swaps them).
        self._t, self._h = np.zeros(sl.n), np.zeros(sl.n)
        self._d_spare, self._r_spare = np.zeros(sl.n), np.zeros(sl.n)

    # -- sums -----------------------------------------------------------------------
    def _sum_rows(self, *row_dots: np.ndarray):
        """Per array of rows' dots: this rank's sum (in row order), then the
        ranks' sums in rank order (one message for all of them)."""
        sums = sum_in_rank_order(self.slabs.comm, [float(np.sum(r)) for r in row_dots])
        return float(sums[0]) if len(sums) == 1 else tuple(float(v) for v in sums)

    def dot(self, a: np.ndarray, b: np.ndarray) -> float:
        own = self.sl.owned_cells
        return self.slabs.sum(float(np.dot(a[own], b[own])))

    # -- exchanges --------------------------------------------------------------------
    def _exchange(self, src: np.ndarray, into: np.ndarray, zero: np.ndarray | None):
        """Post: ``src``'s boundary planes to the neighbours, theirs into
        ``into``'s ghost planes; ``zero``'s ghost planes cleared."""
        P = self.sl.planes
        if zero is not None:
            for g in self.ghosts:
                P(zero)[g] = 0.0
        return self.slabs.exchange_begin(P(src)[self.sl.halo], P(into)[self.sl.halo])

    # -- the passes -----------------------------------------------------------------
    def _pieces(self):
        """``(rows of the planes to do while messages travel, rows after)``."""
        sl = self.sl
        if not self.overlap:
            return [], [(sl.p0, sl.p1)]
        inner = [self.inner] if self.inner[1] > self.inner[0] else []
        return inner, [(p, p + 1) for p in self.bnd]

    def _rows(self, reqs, width: int, kernel) -> np.ndarray:
        """Run ``kernel(r0, r1)`` (returning ``width`` dots per row) on the
        owned rows: the interior while the posted halo ``reqs`` travel, the
        boundary planes once it has arrived. Returns the rows' dots in row
        order, ``(rows, width)``: the same numbers however the rows were
        split, so both variants sum them alike."""
        sl = self.sl
        during, after = self._pieces()
        dots = np.zeros(width * sl.p1 * sl.rows_per_plane)

        def run(p0, p1):
            r0, r1 = sl.rows(p0, p1)
            dots[width * r0:width * r1] = kernel(r0, r1)

        for piece in during:
            run(*piece)
            self.slabs.progress(reqs)
        self.slabs.exchange_end(reqs)
        for piece in after:
            run(*piece)
        r0, _ = sl.rows(sl.p0, sl.p1)
        return dots[width * r0:].reshape(-1, width)

    def direction(self, h, d, beta):
        """Pass 1: ``(d', t, d'·t)``."""
        sl = self.sl
        P = sl.planes
        d_new, t = self._d_spare, self._t
        for p in self.bnd:  # the planes the neighbours need, first
            P(d_new)[p] = P(h)[p] + beta * P(d)[p]
        # h's and d's ghost planes are scratch: they take d' (see the module docs).
        reqs = self._exchange(d_new, h, d)
        dots = self._rows(reqs, 1, lambda r0, r1: sl.native.slab_direction(
            h, d, beta, d_new, t, r0, r1))
        self._d_spare = d  # free until the next pass 1
        return d_new, t, self._sum_rows(dots[:, 0])

    def update(self, alpha, d, t, x, r):
        """Pass 2: ``(r', h, r'·h, r'·r')``; ``x`` in place."""
        if self.precond not in STENCILS or self.floating is not None:
            return self._update_unfused(alpha, d, t, x, r)
        sl = self.sl
        P = sl.planes
        r_new, h = self._r_spare, self._h
        for p in self.bnd:
            P(r_new)[p] = P(r)[p] - alpha * P(t)[p]
        # r's and t's ghost planes are scratch: they take r' (as in pass 1).
        reqs = self._exchange(r_new, r, t)
        dots = self._rows(reqs, 2, lambda r0, r1: sl.native.slab_update(
            self.precond, alpha, d, t, x, r, r_new, h, r0, r1))
        self._r_spare = r
        return r_new, h, *self._sum_rows(dots[:, 0], dots[:, 1])

    def _update_unfused(self, alpha, d, t, x, r):
        """Pass 2 as the one-node solver runs it for a preconditioner it does
        not fuse (or on a singular system): ``x += α d``, ``r' = r − α t``
        (element-wise), then ``h = M⁻¹ r'`` and the two dots."""
        own = self.sl.owned_cells
        r_new = self._r_spare
        x[own] += alpha * d[own]
        r_new[own] = r[own] - alpha * t[own]
        h = self.precondition(r_new)
        self._r_spare = r
        rh, rr = self._sum_rows(np.dot(r_new[own], h[own]), np.dot(r_new[own], r_new[own]))
        return r_new, h, rh, rr

    def precondition(self, r):
        """``h = M⁻¹ r`` on the owned rows (``r``'s ghosts exchanged first)."""
        sl = self.sl
        if self.precond in STENCILS:  # a stencil reads the ghosts
            self.slabs.exchange(sl.planes(r)[sl.halo])
        h = self._h
        if self.pc.mg is not None:
            h[:] = self.pc.mg.apply(r)
        else:
            r0, r1 = sl.rows(sl.p0, sl.p1)
            sl.native.slab_precondition(self.precond, r, h, r0, r1, self.pc.omega,
                                        self.pc.block)
        if self.floating is not None:
            self.floating.project(h)
        return h

    def true_residual(self, rhs, x):
        """``(r = b − A x`` on the owned cells, ``‖r‖``) in float64."""
        sl = self.sl
        self.slabs.exchange(sl.planes(x)[sl.halo])
        ax = np.zeros(sl.n)
        r0, r1 = sl.rows(sl.p0, sl.p1)
        sl.native.slab_apply(x, ax, r0, r1)
        r = np.zeros(sl.n)
        own = sl.owned_cells
        r[own] = np.where(sl.fluid[own], rhs[own] - ax[own], 0.0)
        return r, math.sqrt(self.slabs.sum(float(np.dot(r[own], r[own]))))
