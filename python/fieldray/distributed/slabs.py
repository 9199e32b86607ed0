"""A z-slab decomposition with ghost planes (thesis Section 8.5, Fig. 8.1).

The grid's planes (axis 0 of a ``[z, y, x]`` or ``[y, x]`` array) are split
into one run of consecutive planes per rank; a rank keeps its planes plus
one ghost plane on each side that has a neighbour. A halo exchange sends a
rank's first and last planes to its neighbours' ghost planes, with
non-blocking messages (:meth:`Slabs.exchange_begin`, then
:meth:`Slabs.exchange_end`), so a solver can compute the rows that need no
ghost while the planes travel (Fig. 8.2). Global sums are gathered and added
in rank order, so results do not depend on message timing."""

from __future__ import annotations

import numpy as np

from ..collective import sum_in_rank_order


class Slabs:
    """``n_planes`` planes over the ranks of ``comm``: ``planes`` gives each
    rank's count (all at least 1, summing to ``n_planes``), else as even as
    possible (the first ranks take one more)."""

    def __init__(self, n_planes: int, comm, planes=None):
        self.comm = comm
        self.rank, self.size = comm.Get_rank(), comm.Get_size()
        n = int(n_planes)
        if planes is None:
            if n < self.size:
                raise ValueError(f"comm: {self.size} ranks cannot each hold a plane of a grid "
                                 f"of {n} planes (axis 0); use at most {n} ranks")
            base, extra = divmod(n, self.size)
            counts = [base + (r < extra) for r in range(self.size)]
        else:
            try:
                counts = [int(c) for c in planes]
            except (TypeError, ValueError):
                raise TypeError(f"planes: expected one count per rank, got {planes!r}") from None
            if len(counts) != self.size or min(counts) < 1 or sum(counts) != n:
                raise ValueError(f"planes: expected {self.size} counts >= 1 summing to the "
                                 f"{n} planes of axis 0, got {counts}")
        self.counts = counts
        self.starts = np.concatenate([[0], np.cumsum(counts)]).astype(int).tolist()
        self.n = n
        #: This rank's planes ``z0 .. z1 - 1``, and with its ghosts ``g0 .. g1 - 1``.
        self.z0, self.z1 = self.starts[self.rank], self.starts[self.rank + 1]
        self.g0, self.g1 = max(self.z0 - 1, 0), min(self.z1 + 1, n)

    @property
    def owned(self) -> slice:
        """This rank's planes as a slice of its local (ghosted) planes."""
        return slice(self.z0 - self.g0, self.z1 - self.g0)

    def exchange_begin(self, planes: np.ndarray, into: np.ndarray | None = None) -> list:
        """Post the halo exchange of ``planes`` (local, ``(g1 - g0, ...)``):
        this rank's first and last planes go to its neighbours, whose planes
        arrive in the ghost planes of ``into`` (default ``planes``).
        Returns the requests for :meth:`exchange_end`."""
        into = planes if into is None else into
        reqs = []
        own = self.owned
        first, last = own.start, own.stop - 1
        if self.rank > 0:  # the rank below holds planes z0 - 1 and down
            reqs.append(self.comm.Irecv(into[0], source=self.rank - 1, tag=1))
            reqs.append(self.comm.Isend(planes[first], dest=self.rank - 1, tag=2))
        if self.rank < self.size - 1:
            reqs.append(self.comm.Irecv(into[-1], source=self.rank + 1, tag=2))
            reqs.append(self.comm.Isend(planes[last], dest=self.rank + 1, tag=1))
        return reqs

    @staticmethod
    def exchange_end(reqs: list) -> None:
        """Wait for the messages of :meth:`exchange_begin`."""
        from mpi4py import MPI

        if reqs:
            MPI.Request.Waitall(reqs)

    @staticmethod
    def progress(reqs: list) -> None:
        """Let MPI move the posted messages along (between pieces of work)."""
        from mpi4py import MPI

        if reqs:
            MPI.Request.Testall(reqs)

    def exchange(self, planes: np.ndarray, into: np.ndarray | None = None) -> None:
        """The halo exchange, blocking."""
        self.exchange_end(self.exchange_begin(planes, into))

    def sum(self, value: float) -> float:
        """The sum over ranks of ``value``, added in rank order (the same bits
        on every rank, whatever the timing)."""
        return sum_in_rank_order(self.comm, float(value))

    def gather_all(self, planes: np.ndarray) -> np.ndarray:
        """Every rank's owned planes, concatenated, on every rank."""
        parts = self.comm.allgather(np.ascontiguousarray(planes[self.owned]))
        return np.concatenate(parts, axis=0)
