"""The tomographic projector over MPI ranks (thesis Section 7.6, Fig. 7.5).

The volume is split into z-slabs of sample planes, neighbours sharing their
boundary plane (the projector's ``subvolume`` form: the boxes' projections
add up to the whole volume's, their adjoints are its parts, summed on the
shared planes). Per projection:

- forward (Fig. 7.5b): each rank projects its slab for every view into
  partial images; the partial images are composited round robin, view ``j``
  summed on rank ``j mod N`` (a reduce-scatter), and the sums sent back to
  every rank (an all-gather), so every rank holds the whole ``A x``;
- adjoint (Fig. 7.5c): every rank holds the images, back-projects them into
  its slab, and adds its neighbour's part of each shared plane (both ranks
  add the same two numbers: the plane is the same on both).

FISTA's vector operations then run per rank on its slab; its sums (the
change of the iterate, the l1 term, the power iteration's norms) count each
plane once, on the rank that owns it (the lower of two that share it).
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from .. import _native
from ..collective import sum_in_rank_order
from .slabs import Slabs


class DistributedOperator:
    """:func:`fieldray.tomo.reconstruct`'s operator over the ranks of
    ``comm`` for ``projector`` (the 3D path): volumes are this rank's slab
    ``[z0, z1]`` (inclusive), images whole."""

    def __init__(self, projector, comm, channels: int | None = None):
        from ..tomo import Projector, _VolumeOperator

        nz, ny, nx = projector.volume_shape
        if projector.subvolume is not None:
            raise ValueError("projector: a subvolume projector cannot be split over ranks again")
        self.comm = comm
        self.rank, self.size = comm.Get_rank(), comm.Get_size()
        cells = Slabs(nz - 1, comm)  # cells split; planes shared at the cuts
        self.z0, self.z1 = cells.z0, cells.z1  # this rank's sample planes z0..z1 inclusive
        self.whole_shape = projector.volume_shape
        self.volume_shape = (self.z1 - self.z0 + 1, ny, nx)
        self.sub = Projector(self.volume_shape, projector.views, projector.image_shape,
                             projector.pixel_size, distance=projector.distance,
                             subvolume=((self.z0, 0, 0), projector.volume_shape))
        #: the one-node layouts of the slab (channels apart or not)
        self.layout = _VolumeOperator(self.sub, channels)
        self.channels = channels
        self.n_views = projector.n_views
        self.image_shape = projector.image_shape
        # Views per rank for the round-robin compositing (contiguous blocks of
        # a permutation: view j on rank j mod N).
        self.order = np.concatenate([np.arange(r, self.n_views, self.size)
                                     for r in range(self.size)])
        self.counts = [len(range(r, self.n_views, self.size)) for r in range(self.size)]
        #: planes this rank counts in sums (a shared plane: the lower rank's)
        self.owned = slice(0, self.volume_shape[0] - (1 if self.rank < self.size - 1 else 0))
        #: seconds spent per part (Fig. 7.13's breakdown): projection,
        #: compositing, back-projection, shared planes
        self.seconds = defaultdict(float)

    # -- the operator ----------------------------------------------------------------
    def forward(self, x, out=None):
        from mpi4py import MPI

        t0 = time.perf_counter()
        part = self.sub._native.forward(np.ascontiguousarray(x, np.float32))
        t1 = time.perf_counter()
        self.seconds["projection"] += t1 - t0
        pix = part[0].size  # one view's pixels (of every channel)
        send = np.ascontiguousarray(part[self.order]).reshape(-1)
        mine = np.empty(self.counts[self.rank] * pix, np.float32)
        self.comm.Reduce_scatter(send, mine, [c * pix for c in self.counts], op=MPI.SUM)
        total = np.empty(self.n_views * pix, np.float32)
        self.comm.Allgatherv(mine, [total, [c * pix for c in self.counts]])
        out = np.empty(part.shape, np.float32) if out is None else out
        out[self.order] = total.reshape(part.shape)
        self.seconds["compositing (reduce-scatter, all-gather)"] += time.perf_counter() - t1
        return out

    def adjoint(self, b, out=None):
        t0 = time.perf_counter()
        a = self.sub._native.adjoint(np.ascontiguousarray(b, np.float32))
        t1 = time.perf_counter()
        self._add_shared(a)
        self.seconds["back-projection"] += t1 - t0
        self.seconds["shared planes"] += time.perf_counter() - t1
        if out is not None:
            out[...] = a
            return out
        return a

    def _add_shared(self, a):
        """Add the neighbours' parts of the shared planes (the same sum on
        both ranks: ``mine + theirs`` is ``theirs + mine``)."""
        reqs, got = [], {}
        if self.rank > 0:
            got[0] = np.empty_like(a[0])
            reqs += [self.comm.Irecv(got[0], source=self.rank - 1, tag=3),
                     self.comm.Isend(np.ascontiguousarray(a[0]), dest=self.rank - 1, tag=4)]
        if self.rank < self.size - 1:
            got[-1] = np.empty_like(a[-1])
            reqs += [self.comm.Irecv(got[-1], source=self.rank + 1, tag=4),
                     self.comm.Isend(np.ascontiguousarray(a[-1]), dest=self.rank + 1, tag=3)]
        Slabs.exchange_end(reqs)
        for k, v in got.items():
            a[k] += v

    # -- layouts ---------------------------------------------------------------------
    def volume_in(self, x):
        return self.layout.volume_in(np.asarray(x, np.float32)[self.z0:self.z1 + 1])

    def volume_out(self, x):
        """The whole volume on every rank."""
        parts = self.comm.allgather(np.ascontiguousarray(x[self.owned]))
        return self.layout.volume_out(np.concatenate(parts, axis=0))

    def images_in(self, b):
        return self.layout.images_in(b)

    def images_out(self, b):
        return self.layout.images_out(b)

    def per_channel(self, a):
        return self.layout.per_channel(a)

    def volume_channels(self, v):
        """Per-channel sums over the whole volume (each plane counted once)."""
        return sum_in_rank_order(self.comm, self.layout.volume_channels(v[self.owned]))

    # -- sums over the ranks ---------------------------------------------------------
    def total(self, value_of_owned):
        """``value_of_owned(sl)`` (a sum over the planes ``sl`` of this rank's
        slab) summed over the ranks in rank order."""
        return sum_in_rank_order(self.comm, float(value_of_owned(self.owned)))

    def image_total(self, per_view):
        """Per-view sums of whole images: the same on every rank already."""
        return per_view

    def dot(self, a, b) -> float:
        """``⟨a, b⟩`` of two slabs over the whole volume (float64)."""
        o = self.owned
        return self.total(lambda _: np.dot(a[o].ravel().astype(np.float64),
                                           b[o].ravel().astype(np.float64)))

    def momentum(self, y, new, old, beta):
        """``fista_momentum`` on the slab; its two sums over the owned planes,
        over all ranks."""
        o = self.owned
        dd, nn = _native.fista_momentum(y[o], new[o], old[o], beta)
        if o.stop < y.shape[0]:  # the shared plane: updated, not counted
            _native.fista_momentum(y[o.stop:], new[o.stop:], old[o.stop:], beta)
        dd, nn = sum_in_rank_order(self.comm, (dd, nn))
        return float(dd), float(nn)

    def lipschitz(self, iterations: int = 10) -> float:
        """``tomo.lipschitz_constant`` over the ranks (norms and maxima global)."""
        from mpi4py import MPI

        x = np.ones(self.volume_shape, np.float32)
        a1 = self.forward(x)
        at1 = self.adjoint(np.ones_like(a1))
        bound = 2.0 * float(a1.max()) * self.comm.allreduce(float(at1.max()), op=MPI.MAX)
        lam = 0.0
        for _ in range(int(iterations)):
            y = self.adjoint(self.forward(x))
            ny2, nx2 = self.dot(y, y), self.dot(x, x)
            lam = float(np.sqrt(ny2) / max(np.sqrt(nx2), 1e-30))
            ymax = self.comm.allreduce(float(np.abs(y).max()), op=MPI.MAX)
            x = (y / max(ymax, 1e-30)).astype(np.float32)
        return min(2.0 * 1.01 * lam, bound) if lam > 0 else bound


class DistributedSliceOperator:
    """The slice fast path over the ranks of ``comm``: the slices are
    independent 2D problems, so each rank takes a run of them, volumes and
    images alike; no images are composited, only FISTA's sums (and the
    residual per view) are added over the ranks. ``slice_op``: the one-node
    slice operator (``tomo._SliceOperator``)."""

    def __init__(self, slice_op, comm):
        self.comm = comm
        self.op = slice_op
        self.native = slice_op.native
        run = Slabs(slice_op.n_slices, comm)
        self.s0, self.s1 = run.z0, run.z1
        self.channels = slice_op.channels
        c = 1 if self.channels is None else self.channels
        self.cut = slice(self.s0 * c, self.s1 * c)  # the last axis is [slice][channel]
        self.volume_shape = (*slice_op.volume_shape[:-1], (self.s1 - self.s0) * c)
        self.image_shape = (*slice_op.image_shape[:-1], (self.s1 - self.s0) * c)

    def forward(self, x, out=None):
        return self.op.forward(x, out, (self.s0, self.s1))

    def adjoint(self, b, out=None):
        return self.op.adjoint(b, out, (self.s0, self.s1))

    def volume_in(self, x):
        return np.ascontiguousarray(self.op.volume_in(x)[..., self.cut])

    def volume_out(self, x):
        """The whole volume on every rank (``[z, y, x]``, ``[..., channel]``)."""
        whole = np.concatenate(self.comm.allgather(np.ascontiguousarray(x)), axis=-1)
        return self.op.volume_out(whole)

    def images_in(self, b):
        return np.ascontiguousarray(self.op.images_in(b)[..., self.cut])

    def per_channel(self, a):
        """Per-view, per-channel sums over this rank's slices, added over the ranks."""
        return sum_in_rank_order(self.comm, self.op.per_channel(a))

    def volume_channels(self, v):
        return sum_in_rank_order(self.comm, self.op.volume_channels(v))

    def total(self, value_of_owned):
        return sum_in_rank_order(self.comm, float(value_of_owned(slice(None))))

    def image_total(self, per_view):
        """Per-view sums over this rank's slices, added over the ranks."""
        return sum_in_rank_order(self.comm, np.asarray(per_view, np.float64))

    def momentum(self, y, new, old, beta):
        dd, nn = _native.fista_momentum(y, new, old, beta)
        dd, nn = sum_in_rank_order(self.comm, (dd, nn))
        return float(dd), float(nn)

    def lipschitz(self, iterations: int = 10) -> float:
        """The one-node estimate (it comes from one slice's block, which all
        slices share)."""
        from ..tomo import _lipschitz

        return _lipschitz(self.op, iterations)
