"""The multigrid V-cycle over z-slabs: the one-node preconditioner ``mg``
(``fieldray.poisson``, the core's ``poisson::multigrid``) with its fine
levels distributed and its coarse levels gathered.

The hierarchy is the one-node one: the same coarse cell types (AIR if a
child is AIR, else FLUID if a child is FLUID, else SOLID), cell sizes,
Dirichlet scaling, transfers (cell-centred linear interpolation and its
transpose) and red–black Gauss–Seidel smoothing, so the cycle is the same
symmetric operator and PCG converges in the same iterations.

- **Fine levels, distributed.** A rank owns the planes of a level under its
  own: coarse plane ``k`` belongs to the owner of fine plane ``2k`` (so a
  rank may own none of a coarse level: the levels go to fewer ranks as they
  shrink). Each half sweep of one colour updates the owned cells from the
  neighbours' current planes (red–black: a colour reads only the other,
  so the sweep equals the one-node sweep exactly); the restriction and the
  prolongation read the planes they need across slab edges from their
  owners.
- **Coarse levels, gathered.** Once a level has fewer than
  :data:`GATHER_CELLS` cells per rank (or is the coarsest), every rank
  gathers its right-hand side and runs the rest of the cycle on the whole
  level (the core's V-cycle from that level down), redundantly: no rank
  waits for another's result, and all hold the same correction.

Cell types of the coarse levels come from the finest grid's planes under a
rank's window (read through the same reader as the slab), so the
slab-local form never reads the whole grid.
"""

from __future__ import annotations

import numpy as np

#: A level with fewer cells than this per rank is solved gathered.
GATHER_CELLS = 32768
#: Coarsening stops when every axis has at most this many cells (the core's).
COARSEST = 8
#: At most this many levels (the core's).
MAX_LEVELS = 24

_FLUID, _SOLID, _AIR = 0, 1, 2
# A coarse cell's type is its children's of highest priority: AIR, FLUID, SOLID.
_PRIORITY = np.array([1, 0, 2], np.int8)  # by type
_BY_PRIORITY = np.array([_SOLID, _FLUID, _AIR], np.int8)
_TAG = 41


def coarsen_types(types: np.ndarray, factors) -> np.ndarray:
    """Cell types of a coarse level from the finest ones: blocks of
    ``factors`` cells per axis (the last partial) reduced by priority."""
    pr = _PRIORITY[types]
    for axis, f in enumerate(factors):
        if f == 1:
            continue
        n = pr.shape[axis]
        pad = (-n) % f
        if pad:
            width = [(0, 0)] * pr.ndim
            width[axis] = (0, pad)
            pr = np.pad(pr, width)  # priority 0: SOLID, never chosen over a child
        shape = pr.shape[:axis] + ((n + pad) // f, f) + pr.shape[axis + 1:]
        pr = pr.reshape(shape).max(axis=axis + 1)
    return _BY_PRIORITY[pr]


class _Level:
    """One level: its shape, this rank's owned planes and window (owned
    planes with a ghost plane each side), the window's core domain."""

    def __init__(self, shape, factors, spacing, x_level, starts, rank):
        self.shape = tuple(shape)
        self.factors = tuple(factors)
        self.spacing = tuple(spacing)
        self.x_level = x_level  # how often x was coarsened
        self.starts = starts  # owned planes of every rank: starts[r] .. starts[r + 1]
        self.c0, self.c1 = starts[rank], starts[rank + 1]
        self.plane = int(np.prod(self.shape[1:]))
        self.rows_per_plane = self.shape[1] if len(self.shape) == 3 else 1
        self.native = None
        self.w0 = self.w1 = self.c0
        self.corrected = None  # over the owned cells: 1 where the prolongation adds
        self.fluid = None  # over the owned cells: 1 at FLUID cells

    def owned_range(self, r):
        return self.starts[r], self.starts[r + 1]

    @property
    def n_window(self) -> int:
        return (self.w1 - self.w0) * self.plane

    @property
    def owned(self) -> slice:
        """The owned cells within the window."""
        return slice((self.c0 - self.w0) * self.plane, (self.c1 - self.w0) * self.plane)


class DistributedMultigrid:
    """The V-cycle over the ranks of ``slab.slabs.comm`` for the slab
    ``slab`` (a ``_Slab``: the finest level's window and core domain);
    ``read_types(z0, z1)`` reads the finest grid's planes ``z0 .. z1 - 1``.
    A collective: every rank builds it, and every rank calls :meth:`apply`."""

    def __init__(self, slab, read_types, spacing, outside: str, sweeps: int = 2,
                 gather_cells: int | None = None):
        from .. import _native

        self.comm = slab.slabs.comm
        self.rank, self.size = self.comm.Get_rank(), self.comm.Get_size()
        self.sweeps = int(sweeps)
        self.outside = outside
        self.read = read_types
        self._transfers: dict = {}
        gather = (GATHER_CELLS if gather_cells is None else int(gather_cells)) * self.size
        shape0 = tuple(slab.shape[:0]) + (slab.slabs.n,) + tuple(slab.shape[1:])
        self.planar = len(shape0) == 2
        fine = _Level(shape0, (1,) * len(shape0), tuple(spacing)[::-1], 0,
                      list(slab.slabs.starts), self.rank)
        fine.native, fine.w0, fine.w1 = slab.native, slab.e0, slab.e0 + slab.shape[0]
        fine.fluid = slab.fluid[slab.owned_cells].astype(np.uint8)
        fine.corrected = np.asarray(slab.native.corrected())[slab.owned_cells]
        self.levels = [fine]
        # Walk down as the core does; stop at the first level to gather.
        while True:
            cur = self.levels[-1]
            if all(n <= COARSEST for n in cur.shape) or len(self.levels) > MAX_LEVELS:
                break
            cshape = tuple(-(-n // 2) if n > 2 else n for n in cur.shape)
            if cshape == cur.shape:
                break
            factors = tuple(f * (2 if c != n else 1)
                            for f, c, n in zip(cur.factors, cshape, cur.shape, strict=True))
            spacing_c = tuple(s * (2 if c != n else 1)
                              for s, c, n in zip(cur.spacing, cshape, cur.shape, strict=True))
            x_level = cur.x_level + (cshape[-1] != cur.shape[-1])
            starts = [-(-z // factors[0]) for z in self.levels[0].starts]
            coarse = _Level(cshape, factors, spacing_c, x_level, starts, self.rank)
            owned_types = self._types(coarse, coarse.c0, coarse.c1)
            n_fluid = self.comm.allreduce(int(np.count_nonzero(owned_types == _FLUID)))
            if n_fluid == 0:
                break
            coarse.fluid = (owned_types == _FLUID).reshape(-1).astype(np.uint8)
            self.levels.append(coarse)
            if int(np.prod(cshape)) < gather:
                break
        self.gathered = len(self.levels) - 1
        for lvl in self.levels[1:self.gathered]:
            self._build_window(lvl, _native)
        last = self.levels[self.gathered]
        if self.gathered == 0:
            whole = np.concatenate(self.comm.allgather(
                np.ascontiguousarray(slab.native_types[slab.owned_cells])))
        else:
            whole = np.concatenate(self.comm.allgather(self._types(last, last.c0, last.c1)))
        dom = _native.PoissonDomain(self._as3d(whole.reshape(last.shape)), self.planar,
                                    self._sp3(last), outside, level=last.x_level)
        self.tail = _native.PoissonMultigrid(dom, self.sweeps, float(self.levels[0].spacing[-1]))
        #: the number of grids, as the one-node hierarchy has them (the first
        #: ``gathered`` of them smoothed over the ranks)
        self.n_levels = self.gathered + self.tail.n_levels

    # -- set-up -----------------------------------------------------------------
    def _types(self, lvl: _Level, z0: int, z1: int) -> np.ndarray:
        """Cell types of ``lvl``'s planes ``z0 .. z1 - 1`` (from the finest)."""
        f0 = lvl.factors[0]
        n0 = self.levels[0].shape[0]
        if z1 <= z0:
            return np.zeros((0,) + lvl.shape[1:], np.int8)
        fine = np.asarray(self.read(z0 * f0, min(z1 * f0, n0)), np.int8)
        return coarsen_types(fine, lvl.factors)

    def _as3d(self, types: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(types.reshape((1,) * (3 - types.ndim) + types.shape))

    def _sp3(self, lvl: _Level):
        return tuple(lvl.spacing[::-1]) + (1.0,) * (3 - len(lvl.shape))

    def _build_window(self, lvl: _Level, _native) -> None:
        if lvl.c1 <= lvl.c0:
            return  # this rank owns none of this level
        lvl.w0, lvl.w1 = max(lvl.c0 - 1, 0), min(lvl.c1 + 1, lvl.shape[0])
        types = self._types(lvl, lvl.w0, lvl.w1)
        lvl.corrected = np.zeros((lvl.c1 - lvl.c0) * lvl.plane, np.uint8)
        if np.any(types == _FLUID):
            lvl.native = _native.PoissonDomain(self._as3d(types), self.planar, self._sp3(lvl),
                                               self.outside, level=lvl.x_level)
            lvl.corrected = np.asarray(lvl.native.corrected())[lvl.owned].copy()

    # -- moving planes ------------------------------------------------------------
    def _route(self, lvl: _Level, own: np.ndarray, wants, out: np.ndarray) -> None:
        """Fill ``out`` (this rank's wanted planes ``wants[rank]``) from the
        planes' owners; ``own`` holds this rank's owned planes. A collective
        (point-to-point with the ranks that share planes)."""
        from mpi4py import MPI

        reqs = []
        me = self.rank
        own = own.reshape(-1, lvl.plane)
        out = out.reshape(-1, lvl.plane)
        a, b = wants[me]
        for r in range(self.size):
            s, e = lvl.owned_range(r)
            if r == me:
                lo, hi = max(a, s), min(b, e)
                if lo < hi and not np.may_share_memory(out, own):
                    out[lo - a:hi - a] = own[lo - s:hi - s]
                continue
            lo, hi = max(a, s), min(b, e)  # theirs that I want
            if lo < hi:
                reqs.append(self.comm.Irecv(out[lo - a:hi - a], source=r, tag=_TAG))
            ra, rb = wants[r]  # mine that they want
            lo, hi = max(ra, lvl.c0), min(rb, lvl.c1)
            if lo < hi:
                reqs.append(self.comm.Isend(own[lo - lvl.c0:hi - lvl.c0], dest=r, tag=_TAG))
        if reqs:
            MPI.Request.Waitall(reqs)

    def _windows(self, lvl: _Level):
        out = []
        for r in range(self.size):
            s, e = lvl.owned_range(r)
            out.append((max(s - 1, 0), min(e + 1, lvl.shape[0])) if e > s else (s, s))
        return out

    def _ghosts(self, lvl: _Level, x: np.ndarray) -> None:
        """``x``'s ghost planes from their owners."""
        xp = x.reshape(-1, lvl.plane)
        wants = self._windows(lvl)
        a, b = wants[self.rank]
        self._route(lvl, xp[lvl.c0 - lvl.w0:lvl.c1 - lvl.w0], wants,
                    xp[a - lvl.w0:b - lvl.w0])

    # -- the cycle ------------------------------------------------------------------
    def apply(self, r: np.ndarray) -> np.ndarray:
        """One V-cycle from a zero guess: ``h ≈ A⁻¹ r`` over the finest
        window (``r``'s owned planes read, ``h``'s owned planes valid)."""
        return self._cycle(0, r)

    def _smooth(self, lvl: _Level, b, x, colours, first: bool) -> None:
        rows = ((lvl.c0 - lvl.w0) * lvl.rows_per_plane, (lvl.c1 - lvl.w0) * lvl.rows_per_plane)
        for k, colour in enumerate(colours):
            if not (first and k == 0):  # x is zero before the very first half sweep
                self._ghosts(lvl, x)
            if lvl.native is not None:
                # Colours by global (x + y + z): shift by the window's first plane.
                lvl.native.slab_smooth(b, x, (colour + lvl.w0) % 2, *rows)

    def _cycle(self, k: int, b: np.ndarray) -> np.ndarray:
        lvl = self.levels[k]
        if k == self.gathered:
            return self._solve_gathered(lvl, b)
        x = np.zeros(lvl.n_window)
        for s in range(self.sweeps):
            self._smooth(lvl, b, x, (0, 1), first=s == 0)  # red, then black
        self._ghosts(lvl, x)
        r = np.zeros(lvl.n_window)
        if lvl.native is not None:
            rows = ((lvl.c0 - lvl.w0) * lvl.rows_per_plane,
                    (lvl.c1 - lvl.w0) * lvl.rows_per_plane)
            lvl.native.slab_residual(b, x, r, *rows)
        coarse = self.levels[k + 1]
        bc = self._restrict(k, r[lvl.owned])
        if k + 1 == self.gathered:
            bcw = bc
        else:
            bcw = np.zeros(coarse.n_window)
            bcw[coarse.owned] = bc
        xc = self._cycle(k + 1, bcw)
        self._prolong_add(k, xc, x)
        for _ in range(self.sweeps):
            self._smooth(lvl, b, x, (1, 0), first=False)  # black, then red: the adjoint
        return x

    def _solve_gathered(self, lvl: _Level, b_owned_or_window: np.ndarray) -> np.ndarray:
        """The rest of the cycle on the whole level, on every rank; returns
        the whole level's correction."""
        if lvl is self.levels[0]:
            b_owned = b_owned_or_window[lvl.owned]
        else:
            b_owned = b_owned_or_window  # the restriction's owned planes
        whole = np.concatenate(self.comm.allgather(np.ascontiguousarray(b_owned)))
        x = np.asarray(self.tail.apply(whole))
        if lvl is self.levels[0]:
            return x[lvl.w0 * lvl.plane:lvl.w1 * lvl.plane]
        return x

    def _transfer(self, k: int):
        """The core's transfers between levels ``k`` and ``k + 1``."""
        from .. import _native

        if k not in self._transfers:
            fine, coarse = self.levels[k], self.levels[k + 1]
            self._transfers[k] = _native.PoissonTransfer(self._dims(fine), self._dims(coarse),
                                                         self.planar)
        return self._transfers[k]

    def _dims(self, lvl: _Level):
        """``[nx, ny, nz]`` as the core counts a level's cells."""
        return list(lvl.shape[::-1]) + [1] * (3 - len(lvl.shape))

    def _restrict(self, k: int, r_owned: np.ndarray) -> np.ndarray:
        """``scale · Pᵀ r`` on this rank's owned planes of level ``k + 1``
        (zero at cells that are not FLUID) from level ``k``'s owned ``r``."""
        fine, coarse = self.levels[k], self.levels[k + 1]
        coarsened = coarse.shape[0] != fine.shape[0]

        def want(r):  # the fine planes under a rank's coarse ones and their neighbours
            s, e = coarse.owned_range(r)
            if e <= s:
                return (0, 0)
            return (max(2 * s - 1, 0), min(2 * e + 1, fine.shape[0])) if coarsened else (s, e)

        wants = [want(r) for r in range(self.size)]
        a, b = wants[self.rank]
        buf = np.zeros((b - a) * fine.plane)
        self._route(fine, r_owned, wants, buf)
        out = np.zeros((coarse.c1 - coarse.c0) * coarse.plane)
        if out.size:
            self._transfer(k).restrict(a, buf, coarse.c0, coarse.fluid, out)
        return out

    def _prolong_add(self, k: int, xc: np.ndarray, x: np.ndarray) -> None:
        """``x += P xc`` at this rank's owned cells of level ``k`` that the
        cycle corrects (``xc``: level ``k + 1``'s window, or the whole level
        if gathered)."""
        fine, coarse = self.levels[k], self.levels[k + 1]
        if fine.c1 <= fine.c0:
            return  # owning no fine plane, this rank owns no coarse one either
        coarsened = coarse.shape[0] != fine.shape[0]

        def want(r):  # the coarse planes a rank's fine ones interpolate from
            s, e = fine.owned_range(r)
            if e <= s:
                return (0, 0)
            return ((max(s // 2 - 1, 0), min((e - 1) // 2 + 2, coarse.shape[0]))
                    if coarsened else (s, e))

        wants = [want(r) for r in range(self.size)]
        a, b = wants[self.rank]
        if k + 1 == self.gathered:
            buf = xc[a * coarse.plane:b * coarse.plane]  # every rank holds the whole level
        else:
            buf = np.zeros((b - a) * coarse.plane)
            xp = xc.reshape(-1, coarse.plane)
            self._route(coarse, xp[coarse.c0 - coarse.w0:coarse.c1 - coarse.w0], wants, buf)
        own = x[fine.owned]
        self._transfer(k).prolong_add(a, np.ascontiguousarray(buf), fine.c0, fine.corrected,
                                      own)
