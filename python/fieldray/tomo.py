"""Tomography (thesis ch. 7): parallel-beam projectors and virtual cameras.

:class:`Projector` is the forward projection ``M v`` of a volume into a set of
views, computed exactly for the trilinear interpolant of the samples (the
analytically integrated kernel of Eq. 7.5 along Amanatides–Woo traversals),
and its exact adjoint ``Mᵀ b``; it is usable as a SciPy ``LinearOperator``.

Geometry: the volume ``x[z, y, x]`` occupies ``[0, n − 1]`` along each axis in
voxel units (samples on grid points); an image is ``(h, w)`` pixels of
``pixel_size`` voxels, centred on the volume's centre, row 0 at the top (the
view's ``up``). A view is ``(direction, up)``: the direction the rays travel
and the in-image up vector.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, field

import numpy as np

from . import _native, gpu
from ._checks import count, number

#: The most colour channels a volume carries (the core's ``tomo::MAX_CHANNELS``).
MAX_CHANNELS = 4

__all__ = ["FistaState", "Projector", "ReconstructionInfo", "axial_views", "circular_views",
           "lipschitz_constant", "radial_gamma", "reconstruct", "spherical_views"]


def _unit(v, name):
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or not np.any(v):
        raise ValueError(f"{name}: expected a finite non-zero 3-vector, got {v}")
    return v / np.linalg.norm(v)


def _up_for(d, hint=(0.0, 0.0, 1.0)):
    """An up vector for direction ``d``: ``hint`` made orthogonal, or +y where
    ``d`` is parallel to it."""
    hint = np.asarray(hint, float)
    u = hint - d * (hint @ d)
    if np.linalg.norm(u) < 1e-6:
        u = np.array([0.0, 1.0, 0.0]) - d * d[1]
    return u / np.linalg.norm(u)


def circular_views(n: int, axis: str = "z") -> list:
    """``n`` directions evenly spaced over a half turn about ``axis`` (x, y or
    z), perpendicular to it, with ``axis`` as the image's up: the CT setup."""
    n = count(n, "n", 1)
    axes = {"x": 0, "y": 1, "z": 2}
    if axis not in axes:
        raise ValueError(f"axis: expected 'x', 'y' or 'z', got {axis!r}")
    a = axes[axis]
    up = np.eye(3)[a]
    e1, e2 = np.eye(3)[(a + 1) % 3], np.eye(3)[(a + 2) % 3]
    out = []
    for k in range(n):
        phi = np.pi * k / n
        d = np.cos(phi) * e1 + np.sin(phi) * e2
        out.append((tuple(d), tuple(up)))
    return out


def spherical_views(n: int, seed: int = 0, earth=(0.0, 1.0, 0.0)) -> list:
    """Spherical symmetry (Section 7.3): view 0 is the Earth view ``earth``,
    the other ``n − 1`` directions uniformly random on the sphere (seeded)."""
    n = count(n, "n", 1)
    d0 = _unit(earth, "earth")
    rng = np.random.default_rng(seed)
    dirs = [d0]
    while len(dirs) < n:
        v = rng.standard_normal(3)
        if np.linalg.norm(v) > 1e-9:
            dirs.append(v / np.linalg.norm(v))
    return [(tuple(d), tuple(_up_for(d))) for d in dirs]


def axial_views(n: int, axis_angle: float = 0.0, jitter: float = 0.0, seed: int = 0,
                earth=(0.0, 1.0, 0.0), inclination: float = 0.0) -> list:
    """Axial symmetry (Section 7.3): the object is symmetric about an axis at
    ``axis_angle`` degrees from the Earth view's image up (towards its
    right), tilted ``inclination`` degrees out of the image plane towards
    the observer (negative: away; ±90° would be the line of sight itself,
    about which every view is the Earth view: refused). View 0 is the Earth
    view and the others rotate it about the axis, evenly: over the front
    hemisphere (−90°…90°) for an axis in the image plane (the back views are their
    mirror images), over the whole turn for an inclined one. ``jitter``
    (degrees) tilts the axis randomly per view (seeded)."""
    n = count(n, "n", 1)
    jitter = number(jitter, "jitter", 0.0)
    inc = number(inclination, "inclination", -89.0, 89.0)
    d0 = _unit(earth, "earth")
    up0 = _up_for(d0)
    right0 = np.cross(d0, up0)
    ang = np.radians(number(axis_angle, "axis_angle"))
    axis = np.cos(ang) * up0 + np.sin(ang) * right0
    axis = np.cos(np.radians(inc)) * axis - np.sin(np.radians(inc)) * d0
    turn = np.pi if inc == 0 else 2 * np.pi
    rng = np.random.default_rng(seed)
    out = [(tuple(d0), tuple(up0))]
    for k in range(1, n):
        # Evenly spaced after the Earth view (phi = 0), none repeating it.
        phi = turn * k / n
        phi = phi - turn if phi > turn / 2 else phi
        ax = axis
        if jitter > 0:
            tilt = np.radians(jitter) * rng.standard_normal(2)
            ax = _rotate(_rotate(axis, right0, tilt[0]), d0, tilt[1])
        out.append((tuple(_rotate(d0, ax, phi)), tuple(_rotate(up0, ax, phi))))
    return out


def _rotate(v, axis, angle):
    """Rodrigues' rotation of ``v`` about unit ``axis``."""
    axis = axis / np.linalg.norm(axis)
    c, s = np.cos(angle), np.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1 - c)


class Projector:
    """``Projector(volume_shape, views, image_shape, pixel_size=1.0,
    distance=None)``: ``volume_shape`` is ``(nz, ny, nx)``, ``views`` a list
    of ``(direction, up)``, ``image_shape`` ``(h, w)``. Volumes are indexed
    ``[z, y, x]`` but a view's vectors are ``(x, y, z)``: ``direction`` is
    the way the camera looks, ``up`` the image's upward direction (image
    row 0 is the top, the side ``up`` points to; column 0 the left). Parallel beams by
    default (astronomical distances); ``distance`` (voxels from the volume's
    centre to the eye, beyond the volume) gives perspective rays from the eye
    through the pixels of the image plane through the centre (``pixel_size``
    is measured on that plane).

    ``subvolume=(offset, whole_shape)`` makes this the projector of one box of
    a larger volume (``offset``: the box's first sample in it, ``(z, y, x)``),
    in the whole volume's geometry: boxes that share their boundary sample
    planes have projections that add up to the whole volume's, and adjoints
    that are its parts (summed on the shared planes) — the split a
    distributed solver makes.

    ``device="gpu"`` projects on the GPU (:mod:`fieldray.gpu`) through the
    general 3D path: the CPU's images to float rounding, its adjoint exact to
    float32 rounding and the same on every run (the threads add in 64-bit
    fixed point, whose sums do not depend on their order). ``"auto"`` takes
    the GPU where one exists and the views need the 3D path (views exactly
    around an axis keep the CPU's slice fast path), else the CPU with a
    one-line notice."""

    def __init__(self, volume_shape, views, image_shape, pixel_size: float = 1.0, *,
                 distance: float | None = None, subvolume=None, threads: int | None = None,
                 device: str = "cpu"):
        try:
            self.volume_shape = tuple(int(n) for n in volume_shape)
            self.image_shape = tuple(int(n) for n in image_shape)
        except (TypeError, ValueError):
            raise TypeError("volume_shape and image_shape: expected tuples of integers") \
                from None
        if len(self.volume_shape) != 3:
            raise ValueError(f"volume_shape: expected (nz, ny, nx), got {volume_shape}")
        if len(self.image_shape) != 2:
            raise ValueError(f"image_shape: expected (h, w), got {image_shape}")
        for name, shape in (("volume_shape", self.volume_shape), ("image_shape", self.image_shape)):
            if min(shape) < 1:
                raise ValueError(f"{name}: expected sizes >= 1, got {shape}")
        try:
            self.views = [(tuple(float(c) for c in d), tuple(float(c) for c in u))
                          for d, u in views]
        except (TypeError, ValueError):
            raise TypeError("views: expected a list of (direction, up) pairs of 3-vectors") \
                from None
        self.pixel_size = number(pixel_size, "pixel_size", 0.0, lo_open=True)
        self.distance = None if distance is None else number(distance, "distance", 0.0,
                                                             lo_open=True)
        self.subvolume = None
        if subvolume is not None:
            try:
                offset, whole = (tuple(int(v) for v in t) for t in subvolume)
                assert len(offset) == len(whole) == 3
            except (TypeError, ValueError, AssertionError):
                raise ValueError("subvolume: expected (offset, whole_shape), each (z, y, x), "
                                 f"got {subvolume!r}") from None
            self.subvolume = (offset, whole)
        args = (self.volume_shape, self.views, self.image_shape, self.pixel_size, threads,
                self.distance, self.subvolume)
        self.device = gpu._check(device)
        if self.device == "auto":
            if _native.Projector(*args).slices() is not None:
                self.device = "cpu"  # the slice fast path: no 3D projection to move
            else:
                self.device = gpu.resolve("auto")
        self._native, self.device = gpu.run(self.device, device == "auto", "projecting",
                                            lambda d: _native.Projector(*args, d))

    @property
    def n_views(self) -> int:
        return len(self.views)

    @property
    def shape(self) -> tuple:
        """``(rows, columns)`` of the operator on flattened arrays."""
        return (self.n_views * int(np.prod(self.image_shape)), int(np.prod(self.volume_shape)))

    def forward(self, x) -> np.ndarray:
        """Project a volume ``x[z, y, x]``: ``(n_views, h, w)`` float32
        (through the slice fast path where the views allow, see
        :attr:`slice_axis`). A colour volume ``x[z, y, x, c]`` (up to four
        channels) is projected in one traversal: ``(n_views, h, w, c)``."""
        x = np.asarray(x, dtype=np.float32)
        channels = self._channels("x", x.shape, self.volume_shape)
        if not np.all(np.isfinite(x)):
            raise ValueError("x: expected finite values")
        op = self._operator(channels)
        return op.images_out(op.forward(op.volume_in(x)))

    def adjoint(self, b) -> np.ndarray:
        """Back-project images ``b`` (``(n_views, h, w)``): a volume ``[z, y, x]``
        (through the slice fast path where the views allow); colour images
        ``(n_views, h, w, c)`` give ``[z, y, x, c]``, in one traversal."""
        b = np.asarray(b, dtype=np.float32)
        channels = self._channels("b", b.shape, (self.n_views, *self.image_shape))
        if not np.all(np.isfinite(b)):
            raise ValueError("b: expected finite values")
        op = self._operator(channels)
        return np.ascontiguousarray(op.volume_out(op.adjoint(op.images_in(b))))

    @staticmethod
    def _channels(name: str, shape, want) -> int | None:
        """``None`` for ``want``-shaped arrays, the channel count for ``want +
        (c,)`` ones (1 to ``MAX_CHANNELS``)."""
        shape = tuple(shape)
        if shape == tuple(want):
            return None
        if len(shape) == len(want) + 1 and shape[:-1] == tuple(want) and \
                1 <= shape[-1] <= MAX_CHANNELS:
            return int(shape[-1])
        raise ValueError(f"{name}: expected shape {tuple(want)}, or that with a last axis of "
                         f"1 to {MAX_CHANNELS} colour channels, got {shape}")

    def _operator(self, channels: int | None = None):
        """The slice fast path where the views allow it (on the CPU), else
        the 3D one, for volumes of ``channels`` channels (``None``: scalar
        volumes)."""
        op = None if self.device == "gpu" else self._slices(channels)
        return op if op is not None else _VolumeOperator(self, channels)

    @property
    def slice_axis(self) -> str | None:
        """The volume axis (``'x'``, ``'y'``, ``'z'``) the views are exactly
        around, with the image rows (or columns) on its sample planes; then
        the problem separates into independent 2D slices, which
        :func:`reconstruct` solves all at once as one block-diagonal system
        (far less work, the same result). ``None`` otherwise (e.g. jittered
        axes)."""
        op = self._slices()
        return None if op is None else "xyz"[op.native.axis]

    def _slices(self, channels: int | None = None):
        if not hasattr(self, "_slice_native"):
            self._slice_native = self._native.slices()
        native = self._slice_native
        return None if native is None else _SliceOperator(self, native, channels)

    def as_linear_operator(self):  # (scalar volumes)
        """The projector as a ``scipy.sparse.linalg.LinearOperator`` on
        flattened float32 arrays."""
        from scipy.sparse.linalg import LinearOperator

        return LinearOperator(
            self.shape, dtype=np.float32,
            matvec=lambda v: self.forward(np.reshape(v, self.volume_shape)).ravel(),
            rmatvec=lambda b: self.adjoint(np.reshape(b, (self.n_views, *self.image_shape)))
            .ravel())


class _OneNode:
    """Sums over the volume and the momentum step of an operator that holds
    the whole volume (the distributed one counts each rank's planes)."""

    def total(self, value_of_owned):
        return float(value_of_owned(slice(None)))

    def momentum(self, y, new, old, beta):
        return _native.fista_momentum(y, new, old, beta)

    def image_total(self, per_view):
        return per_view


class _VolumeOperator(_OneNode):
    """The 3D projector: ``[z, y, x]`` volumes and ``(n_views, h, w)``
    images, or with ``channels``, volumes ``[z, channel, y, x]`` and images
    ``(n_views, h, channel, w)`` (the core's layouts, projected in one
    traversal) converted from and to the user's ``[..., channel]``."""

    def __init__(self, projector, channels: int | None = None):
        self.projector = projector
        self.channels = channels
        self.volume_shape = projector.volume_shape

    def forward(self, x, out=None):
        return self.projector._native.forward(x)

    def adjoint(self, b, out=None):
        return self.projector._native.adjoint(b)

    def volume_in(self, x):
        x = np.asarray(x, dtype=np.float32)
        return np.ascontiguousarray(x if self.channels is None else np.moveaxis(x, 3, 1))

    def volume_out(self, x):
        """A view of ``x`` in the user's layout (no copy)."""
        return x if self.channels is None else np.moveaxis(x, 1, 3)

    def images_in(self, b):
        b = np.asarray(b, dtype=np.float32)
        return np.ascontiguousarray(b if self.channels is None else np.moveaxis(b, 3, 2))

    def images_out(self, b):
        return b if self.channels is None else np.ascontiguousarray(np.moveaxis(b, 2, 3))

    def per_channel(self, a):
        """Per-view, per-channel sums of an image array in this layout:
        ``(n_views, channels)`` (one column without channels)."""
        return a.sum(axis=(1, 2))[:, None] if self.channels is None else a.sum(axis=(1, 3))

    def volume_channels(self, v):
        """Per-channel sums of a volume array in this layout."""
        return np.array([v.sum()]) if self.channels is None else v.sum(axis=(0, 2, 3))


class _SliceOperator(_OneNode):
    """The slice fast path: the projector as one 2D projector applied to
    every slice, arrays with the slice axis last (see ``_native.SliceProjector``);
    with ``channels``, the last axis ``[slice][channel]`` (every slice of
    every channel through one pass over the matrices)."""

    def __init__(self, projector, native, channels: int | None = None):
        self.native = native
        self.channels = channels
        c = 1 if channels is None else channels
        self.forward = lambda x, out=None, slices=None: native.forward(x, out, slices, c)
        self.adjoint = lambda b, out=None, slices=None: native.adjoint(b, out, slices, c)
        self.axis = 2 - native.axis          # the slices' axis in [z, y, x]
        n = projector.volume_shape[self.axis]
        self.plane_shape = tuple(np.delete(projector.volume_shape, self.axis))
        self.volume_shape = self.plane_shape + (n * c,)
        lines = native.lines
        self.line = np.array([i for i, s in enumerate(lines) if s is not None], np.intp)
        self.slice = np.array([s for s in lines if s is not None], np.intp)
        h, w = projector.image_shape
        self.full_image = (h, w)
        self.image_shape = (projector.n_views, w if native.along_rows else h, n * c)
        self.n_slices = n

    def _split(self, a):
        """A view of a slice-layout array with the channel axis apart."""
        return a if self.channels is None else a.reshape(*a.shape[:-1], -1, self.channels)

    def volume_in(self, x):
        x = np.asarray(x, np.float32)
        if self.channels is None:
            return np.ascontiguousarray(np.moveaxis(x, self.axis, -1))
        moved = np.ascontiguousarray(np.moveaxis(x, self.axis, 2))
        return moved.reshape(*moved.shape[:2], -1)

    def volume_out(self, x):
        """A view of ``x`` in ``[z, y, x]`` (``[..., channel]``) order (no copy)."""
        if self.channels is None:
            return np.moveaxis(x, -1, self.axis)
        return np.moveaxis(self._split(x), 2, self.axis)

    def images_in(self, b):
        """``(n_views, h, w[, c])`` images in slice layout; pixels on lines
        outside the volume (which the projector never reaches) are dropped."""
        b = np.asarray(b, np.float32)
        out = np.zeros(self.image_shape, np.float32)
        o = self._split(out)
        if self.native.along_rows:
            o[:, :, self.slice] = np.swapaxes(b[:, self.line], 1, 2)
        else:
            o[:, :, self.slice] = b[:, :, self.line]
        return out

    def images_out(self, s):
        """Slice-layout images as ``(n_views, h, w[, c])`` (lines outside the
        volume zero): the inverse of :meth:`images_in` where it keeps pixels."""
        extra = () if self.channels is None else (self.channels,)
        out = np.zeros((self.image_shape[0], *self.full_image, *extra), np.float32)
        si = self._split(s)
        if self.native.along_rows:
            out[:, self.line] = np.swapaxes(si[:, :, self.slice], 1, 2)
        else:
            out[:, :, self.line] = si[:, :, self.slice]
        return out

    def per_channel(self, a):
        """Per-view, per-channel sums of an image array in this layout."""
        return a.sum(axis=(1, 2))[:, None] if self.channels is None else \
            self._split(a).sum(axis=(1, 2))

    def volume_channels(self, v):
        """Per-channel sums of a volume array in this layout."""
        return np.array([v.sum()]) if self.channels is None else \
            self._split(v).sum(axis=(0, 1, 2))


def _read_only(x):
    """A read-only view: the solver reuses the buffer two iterations later."""
    v = x.view()
    v.flags.writeable = False
    return v


def _operator(projector, slices, comm=None, channels: int | None = None):
    """The operator :func:`reconstruct` iterates with: the slice fast path
    where ``slices`` allows and the views permit it, else the 3D one; split
    over the ranks of ``comm`` if given; for volumes of ``channels``
    channels."""
    # (On the GPU the 3D projector: a device asked for is the device used.)
    if (slices is None and projector.device != "gpu") or slices:
        op = projector._slices(channels)
        if op is not None:
            return _over_ranks(op, projector, comm)
        if slices:
            raise ValueError("slices: the views are not exactly around a volume axis with the "
                             "image rows (or columns) on its sample planes")
    return _over_ranks(_VolumeOperator(projector, channels), projector, comm)


def _over_ranks(op, projector, comm):
    """``op`` (one node's, for ``projector``) split over the ranks of
    ``comm`` (:mod:`fieldray.distributed.tomo`): the slice path by slices,
    the 3D path by slabs; ``op`` itself without ``comm``."""
    if comm is None:
        return op
    from .distributed import tomo as _dist

    if isinstance(op, _SliceOperator):
        return _dist.DistributedSliceOperator(op, comm)
    return _dist.DistributedOperator(projector, comm, op.channels)


# --- reconstruction (Algorithm 7.1) -------------------------------------------------------

@dataclass
class ReconstructionInfo:
    """Per-iteration records of :func:`reconstruct` (index 0 = the start)."""

    iterations: int = 0
    lipschitz: float = 0.0
    objective: list = field(default_factory=list)      # ||Ax - b||^2 + sum(gamma |x|)
    residual: list = field(default_factory=list)       # ||Ax - b|| / ||b||
    earth_residual: list = field(default_factory=list)  # the constrained (or first) view
    change: list = field(default_factory=list)         # ||x_i - x_{i-1}|| / ||x_i||
    seconds: float = 0.0
    reason: str = ""


_RECORDS = ("objective", "residual", "earth_residual", "change")


@dataclass
class FistaState:
    """Where a :func:`reconstruct` run stands after ``iteration`` iterations:
    enough to continue it exactly as if it had not stopped. ``x`` and
    ``x_prev`` are the last two iterates (``[z, y, x]``), ``t`` FISTA's
    step-size sequence and ``beta`` the last momentum weight (the momentum
    point is ``x + beta (x − x_prev)``); ``info`` holds the records so far,
    ``key`` identifies the problem (images, views, gamma, constraint), so a
    state is never continued on another one.

    :func:`reconstruct` hands states to its ``checkpoint``; :meth:`save` and
    :meth:`load` keep one in an ``.npz`` file (written atomically)."""

    iteration: int
    x: np.ndarray
    x_prev: np.ndarray
    t: float
    beta: float
    key: str
    info: ReconstructionInfo

    def to_arrays(self, prefix: str = "") -> dict:
        """The state as named arrays (for ``np.savez``), names prefixed."""
        i = self.info
        d = {"iteration": self.iteration, "x": self.x, "x_prev": self.x_prev, "t": self.t,
             "beta": self.beta, "key": self.key, "lipschitz": i.lipschitz,
             "seconds": i.seconds, "reason": i.reason,
             **{k: np.asarray(getattr(i, k), np.float64) for k in _RECORDS}}
        return {prefix + k: np.asarray(v) for k, v in d.items()}

    @classmethod
    def from_arrays(cls, z, prefix: str = "", source: str = "state") -> FistaState:
        """The inverse of :meth:`to_arrays` (``z``: a mapping such as an open
        ``np.load``); ``source`` names the file in errors."""
        from .io import FormatError

        try:
            it = int(z[prefix + "iteration"])
            info = ReconstructionInfo(
                iterations=it, lipschitz=float(z[prefix + "lipschitz"]),
                seconds=float(z[prefix + "seconds"]), reason=str(z[prefix + "reason"]),
                **{k: np.asarray(z[prefix + k], np.float64).tolist() for k in _RECORDS})
            x = np.ascontiguousarray(z[prefix + "x"], np.float32)
            x_prev = np.ascontiguousarray(z[prefix + "x_prev"], np.float32)
            state = cls(it, x, x_prev, float(z[prefix + "t"]), float(z[prefix + "beta"]),
                        str(z[prefix + "key"]), info)
        except (KeyError, ValueError, TypeError) as e:
            raise FormatError(f"{source}: not a fieldray reconstruction checkpoint "
                              f"({type(e).__name__}: {e})") from None
        if x.ndim not in (3, 4) or x.shape != x_prev.shape or len(info.residual) != it + 1 \
                or it < 0:
            raise FormatError(f"{source}: inconsistent reconstruction checkpoint")
        return state

    def save(self, path) -> None:
        """Write the state to an ``.npz`` file, atomically."""
        from .io import atomic_output

        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **self.to_arrays())

    @classmethod
    def load(cls, path) -> FistaState:
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(f"resume: no checkpoint {path!r}")
        with np.load(path, allow_pickle=False) as z:
            return cls.from_arrays(z, source=path)


def _problem_key(images, projector, gamma, constrain_view, inner, slice_path: bool) -> str:
    """A digest of everything that defines a reconstruction problem (not the
    iteration count, the tolerance or the start)."""
    h = hashlib.sha256()
    for a in (images, gamma):
        a = np.ascontiguousarray(a, np.float32)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    h.update(repr((projector.volume_shape, projector.image_shape, projector.pixel_size,
                   projector.distance, projector.subvolume,
                   np.asarray(projector.views, np.float64).round(12).tolist(),
                   constrain_view, inner, slice_path)).encode())
    return h.hexdigest()[:32]


def lipschitz_constant(projector: Projector, iterations: int = 10, comm=None) -> float:
    """``2 λ_max(AᵀA)`` by power iteration from the constant volume (the
    dominant direction of a projector), with 1 % margin; never above the
    bound ``2 max(A1) max(Aᵀ1)``. ``comm``: over MPI ranks, as
    :func:`reconstruct` does."""
    return _lipschitz(_operator(projector, None, comm), iterations)


def _lipschitz(op, iterations: int = 10) -> float:
    if hasattr(op, "lipschitz"):  # over ranks
        return op.lipschitz(iterations)
    if isinstance(op, _SliceOperator):  # the same on one slice's block
        lam, bound = op.native.normal_estimate(int(iterations))
        return min(2.0 * 1.01 * lam, 2.0 * bound) if lam > 0 else 2.0 * bound
    x = np.ones(op.volume_shape, np.float32)
    a1 = op.forward(x)
    bound = 2.0 * float(a1.max()) * float(op.adjoint(np.ones_like(a1)).max())
    lam = 0.0
    for _ in range(int(iterations)):
        y = op.adjoint(op.forward(x))
        lam = float(np.linalg.norm(y) / max(np.linalg.norm(x), 1e-30))
        x = (y / max(float(np.abs(y).max()), 1e-30)).astype(np.float32)
    return min(2.0 * 1.01 * lam, bound) if lam > 0 else bound


def radial_gamma(shape, k: float, center=None) -> np.ndarray:
    """A per-voxel ℓ1 weight growing linearly with the distance from
    ``center`` (default: the volume's centre) from 0 to ``k`` at the farthest
    corner (Fig. 7.10's prior: emission far out is unlikely)."""
    nz, ny, nx = shape
    c = np.array([(nx - 1) / 2, (ny - 1) / 2, (nz - 1) / 2]) if center is None else \
        np.asarray(center, float)
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    r = np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2)
    return (number(k, "k", 0.0) * r / max(r.max(), 1e-30)).astype(np.float32)


def reconstruct(images, projector: Projector, gamma=0.0, iterations: int = 100,
                constrain_view: int | None = None, inner: int | None = None, callback=None,
                tol: float | None = None, x0=None, lipschitz: float | None = None,
                slices: bool | None = None, resume=None, checkpoint=None,
                checkpoint_every: int | None = None, comm=None):
    """Algorithm 7.1: FISTA on ``‖Ax − b‖² + Σ γ|x|`` with ``x ≥ 0``.

    ``images`` has one image per view (``(n_views, h, w)``), or one ``(h, w)``
    image used for every view (the nebula case). ``gamma`` is a number or a
    per-voxel array (see :func:`radial_gamma`). ``constrain_view`` = k
    enforces ``M_k x = b_k`` by ``inner`` alternating projections per
    iteration (onto the view's constraint, with its rows normalized, and onto
    ``x ≥ 0``; ``inner=None``: 4 with a constraint, 0 without, since a
    constraint with no projections would do nothing). Stops after
    ``iterations``, when the relative change drops
    below ``tol``, or when ``callback(i, x, info)`` returns False (``x`` is a
    read-only view of the solver's buffer: copy it to keep it). Returns
    ``(x, ReconstructionInfo)``.

    The step is the standard proximal one, ``x = max(y − ∇f(y)/L − γ/L, 0)``
    with ``∇f = 2Aᵀ(Ay − b)`` and ``L = 2λ_max(AᵀA)``; ``Ay`` comes from the
    cached ``Ax`` by linearity, so each iteration costs one forward and one
    backward projection.

    Where the views are exactly around a volume axis (``projector.slice_axis``)
    the system is block-diagonal by slices and is iterated in that form
    (``slices=None``: automatically, unless the projector is on the GPU,
    which iterates in 3D there; ``True``: required, on the CPU; ``False``:
    never): the same iterates, far less work.

    Long runs (checkpoint and resume): ``checkpoint`` is a path (``.npz``) or
    a callable ``checkpoint(state)`` taking a :class:`FistaState`; it gets the
    state of the last completed iteration when the run is interrupted (Ctrl-C
    or any other exception, which is then re-raised), every
    ``checkpoint_every`` iterations, and when the run ends. ``resume`` (a
    :class:`FistaState` or such a path) continues a run: ``iterations``
    counts from the run's start, and the result and records are those of the
    uninterrupted run. A state of another problem (images, views, gamma,
    constraint) is refused with a ``ValueError``.

    Colour images (``(n_views, h, w, c)`` or ``(h, w, c)``, up to four
    channels) are reconstructed together: one forward and one backward
    traversal per iteration serve every channel (the channels are
    independent problems with the same operator, so FISTA's steps are the
    same for all and each channel's iterates are those of its own run). The
    volume is ``[z, y, x, c]`` (``gamma`` a number or ``[z, y, x]``, ``x0``
    and the ``x`` the callback sees ``[z, y, x, c]``), and the records come
    as one :class:`ReconstructionInfo` per channel: ``(x, [info, ...])``, the
    callback getting that list; ``tol`` stops once every channel's change
    is below it.
    """
    t_start = time.perf_counter()
    if not isinstance(projector, Projector):
        raise TypeError(f"projector: expected a fieldray.tomo.Projector, got "
                        f"{type(projector).__name__}")
    b = np.asarray(images, dtype=np.float32)
    want = (projector.n_views, *projector.image_shape)
    channels = None
    if b.shape == projector.image_shape:
        b = np.broadcast_to(b, want)
    elif b.shape != want and b.ndim in (3, 4) and b.shape[:-1] in (want, projector.image_shape) \
            and 1 <= b.shape[-1] <= MAX_CHANNELS:
        channels = int(b.shape[-1])
        b = np.broadcast_to(b, (*want, channels))
    if b.shape[:3] != want:
        raise ValueError(f"images: expected shape {want} or {projector.image_shape} (with a "
                         f"last axis of 1 to {MAX_CHANNELS} colour channels), got {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError("images: expected finite pixel values (NaN or inf found)")
    norm_b = float(np.linalg.norm(b))
    if norm_b == 0:
        raise ValueError("images: all pixels are zero; there is nothing to reconstruct")
    shape = projector.volume_shape + (() if channels is None else (channels,))
    iterations = count(iterations, "iterations", 0)
    inner = (4 if constrain_view is not None else 0) if inner is None else \
        count(inner, "inner", 0)
    g = np.asarray(gamma, dtype=np.float32)
    if g.ndim and g.shape != projector.volume_shape:
        raise ValueError(f"gamma: expected a number or shape {projector.volume_shape}, "
                         f"got {g.shape}")
    if not np.all(np.isfinite(g)) or g.min() < 0:
        raise ValueError("gamma: expected finite values >= 0")
    if constrain_view is not None and not 0 <= int(constrain_view) < projector.n_views:
        raise ValueError(f"constrain_view: expected a view index in [0, "
                         f"{projector.n_views}), got {constrain_view}")
    if x0 is not None and np.shape(x0) != shape:
        raise ValueError(f"x0: expected shape {shape}, got {np.shape(x0)}")
    if resume is not None and x0 is not None:
        raise ValueError("x0, resume: give one start, not both")
    if isinstance(resume, (str, os.PathLike)):
        resume = FistaState.load(resume)
    if resume is not None and not isinstance(resume, FistaState):
        raise TypeError(f"resume: expected a FistaState or a checkpoint path, got "
                        f"{type(resume).__name__}")
    if isinstance(checkpoint, (str, os.PathLike)):
        checkpoint = _save_to(os.fspath(checkpoint),
                              write=comm is None or comm.Get_rank() == 0)
    if checkpoint is not None and not callable(checkpoint):
        raise TypeError(f"checkpoint: expected a path or a callable, got "
                        f"{type(checkpoint).__name__}")
    if checkpoint_every is not None:
        checkpoint_every = count(checkpoint_every, "checkpoint_every", 1)
    op = _operator(projector, slices, comm, channels)
    key = None
    if resume is not None or checkpoint is not None:
        key = _problem_key(images, projector, g, constrain_view, inner,
                           isinstance(op, _SliceOperator))
    if resume is not None:
        if resume.key != key:
            raise ValueError("resume: the checkpoint belongs to another problem (different "
                             "images, views, gamma or constraint)")
        if resume.x.shape != shape:
            raise ValueError(f"resume: expected a state of shape {shape}, got {resume.x.shape}")
    # Everything below is in the operator's layout; pixels it cannot reach
    # (image lines outside the volume) add a constant to the residual.
    bn = op.images_in(np.ascontiguousarray(b))
    # Per view (and channel): the squared pixels the operator keeps, and those
    # it cannot reach (lines outside the volume).
    kept = op.per_channel(bn.astype(np.float64) ** 2)
    whole = b.astype(np.float64) ** 2
    whole = whole.sum(axis=(1, 2))[:, None] if channels is None else whole.sum(axis=(1, 2))
    lost = np.maximum(whole - kept, 0)
    if g.ndim:
        g = op.volume_in(g if channels is None else np.repeat(g[..., None], channels, -1))
    sub = None
    if constrain_view is not None:
        k = int(constrain_view)
        one = Projector(projector.volume_shape, [projector.views[k]], projector.image_shape,
                        projector.pixel_size, distance=projector.distance,
                        subvolume=projector.subvolume)
        sub = _VolumeOperator(one, channels)
        if hasattr(op, "native"):  # the same slice form as op, split as op is
            sub = _SliceOperator(one, one._native.slices(op.native.axis, op.native.along_rows),
                                 channels)
        sub = _over_ranks(sub, one, comm)
        c = bn[k:k + 1]
        rows = sub.forward(sub.adjoint(np.ones_like(c)))
        rows = np.where(rows > 1e-12 * max(float(rows.max()), 1e-30), rows, np.inf)
    # The Earth-view residual is read from the cached A x (view k of it).
    k_earth = 0 if constrain_view is None else int(constrain_view)
    per_b = np.sqrt(whole.sum(axis=0))  # ‖b‖ per channel
    norm_earth = np.maximum(np.sqrt(whole[k_earth]), 1e-30)
    if resume is not None:
        lip = resume.info.lipschitz
    else:  # (every channel's operator is the scalar one)
        lip = _lipschitz(op if channels is None else _operator(projector, slices, comm)) \
            if lipschitz is None else number(lipschitz, "lipschitz", 0.0, lo_open=True)
    info = ReconstructionInfo(lipschitz=lip)

    def project(x):
        for _ in range(inner):
            x = np.maximum(x + sub.adjoint((c - sub.forward(x)) / rows), 0)
        return x

    g_arg = g if g.ndim else float(g)

    def record(x, ax, change):
        if channels is None:
            per_view = op.image_total(_native.squared_distances(ax, bn))[:, None] + lost
            # x >= 0, so the l1 term is a dot product (or a sum).
            l1 = op.total(lambda o: np.dot(g[o].ravel(), x[o].ravel())) if g.ndim else \
                (g_arg * op.total(lambda o: x[o].sum()) if g_arg else 0.0)
        else:
            per_view = op.per_channel((ax.astype(np.float64) - bn) ** 2) + lost
            l1 = op.volume_channels(g * x) if g.ndim else \
                (g_arg * op.volume_channels(x) if g_arg else np.zeros(channels))
        values = (per_view.sum(axis=0) + l1, np.sqrt(per_view.sum(axis=0)) / per_b,
                  np.sqrt(per_view[k_earth]) / norm_earth, change)
        for k, v in zip(_RECORDS, values, strict=True):
            v = np.atleast_1d(np.asarray(v, np.float64))
            getattr(info, k).append(float(v[0]) if channels is None else v.tolist())

    def changes(x_new, x_old, dd, nn):
        """‖x_new − x_old‖ / ‖x_new‖: of the whole iterate, or per channel."""
        if channels is None:
            return float(np.sqrt(dd) / max(np.sqrt(nn), 1e-30))
        d2 = op.volume_channels(np.square(x_new - x_old, dtype=np.float64))
        n2 = op.volume_channels(np.square(x_new, dtype=np.float64))
        return np.sqrt(d2) / np.maximum(np.sqrt(n2), 1e-30)

    if resume is None:
        if x0 is None:
            x = op.adjoint(bn)
            _native.fista_prox(x, np.zeros_like(x), g_arg, -1.0 / lip, 1.0 / lip)
        else:
            x = op.volume_in(x0)
        if sub is not None:
            x = project(x)
        ax = op.forward(x)
        record(x, ax, float("nan") if channels is None else [float("nan")] * channels)
        # The start: x_prev = x, so the momentum point y is x itself.
        start, x_prev, t, beta, seconds = 0, x, 1.0, 0.0, 0.0
        y, ay = x.copy(), ax.copy()
    else:
        start, t, beta, seconds = resume.iteration, resume.t, resume.beta, resume.info.seconds
        for k in _RECORDS:
            setattr(info, k, list(getattr(resume.info, k)))
        info.iterations = start
        x, x_prev = op.volume_in(resume.x), op.volume_in(resume.x_prev)
        # A x is always the forward projection of x; y and A y are the same
        # momentum step of the two iterates as in the uninterrupted run.
        ax, ax_prev = op.forward(x), op.forward(x_prev)
        y, ay = np.empty_like(x), np.empty_like(ax)
        _native.fista_momentum(y, x, x_prev, beta)
        _native.fista_momentum(ay, ax, ax_prev, beta)
        del ax_prev
    # One iteration: one adjoint, one forward and three fused passes (the
    # proximal step and the two momentum steps); A y comes from A x. The
    # buffers of the previous x and A x take the next ones; with a
    # checkpoint, x_prev keeps its own buffer (a third one) so that the last
    # completed iteration (`done`) stays intact while the next one runs.
    residual = np.empty_like(bn)
    spare_x, spare_ax = np.empty_like(x), np.empty_like(ax)
    third = np.empty_like(x) if checkpoint is not None else None
    done = (start, x, x_prev, t, beta, len(info.residual))
    info.reason = "iterations"

    def state(reason):
        i, xs, xp, ts, bs, n = done
        rec = ReconstructionInfo(iterations=i, lipschitz=lip, reason=reason,
                                 seconds=seconds + time.perf_counter() - t_start,
                                 **{k: getattr(info, k)[:n] for k in _RECORDS})
        return FistaState(i, np.array(op.volume_out(xs)), np.array(op.volume_out(xp)), ts, bs,
                          key, rec)

    try:
        for i in range(start + 1, iterations + 1):
            np.subtract(ay, bn, out=residual)
            x_new = op.adjoint(residual, out=spare_x)
            _native.fista_prox(x_new, y, g_arg, 2.0 / lip, 1.0 / lip)
            if sub is not None:
                x_new = np.ascontiguousarray(project(x_new), dtype=np.float32)
            ax_new = op.forward(x_new, out=spare_ax)
            t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
            beta = (t - 1) / t_new
            change = changes(x_new, x, 0.0, 0.0) if channels is not None else None
            dd, nn = op.momentum(y, x_new, x, beta)
            _native.fista_momentum(ay, ax_new, ax, beta)
            if change is None:
                change = changes(x_new, x, dd, nn)
            if third is None:
                spare_x = x
            else:
                spare_x = third if x_prev is x else x_prev
            x_prev, x, ax, t, spare_ax = x, x_new, ax_new, t_new, ax
            record(x, ax, change)
            info.iterations = i
            done = (i, x, x_prev, t, beta, len(info.residual))
            if checkpoint_every is not None and checkpoint is not None and \
                    i % checkpoint_every == 0 and i < iterations:
                checkpoint(state("checkpoint"))
            if callback is not None and \
                    callback(i, _read_only(op.volume_out(x)), _per_channel(info)) is False:
                info.reason = "callback"
                break
            if tol is not None and np.max(change) < tol:
                info.reason = "tolerance"
                break
    except BaseException:
        if checkpoint is not None:
            checkpoint(state("interrupted"))
        raise
    if checkpoint is not None:
        checkpoint(state(info.reason))
    info.seconds = seconds + time.perf_counter() - t_start
    return np.ascontiguousarray(op.volume_out(x)), _per_channel(info)


def _per_channel(info: ReconstructionInfo):
    """``info`` itself for a scalar reconstruction; for a colour one (whose
    records hold a value per channel) one info per channel."""
    if not info.residual or np.ndim(info.residual[0]) == 0:
        return info
    n = len(info.residual[0])
    return [ReconstructionInfo(iterations=info.iterations, lipschitz=info.lipschitz,
                               seconds=info.seconds, reason=info.reason,
                               **{k: [float(r[c]) for r in getattr(info, k)] for k in _RECORDS})
            for c in range(n)]


def _save_to(path: str, write: bool = True):
    """A checkpoint callable saving to ``path`` (on one rank: ``write``),
    its folder checked now rather than at the first save."""
    if write:
        from .io import check_folder

        check_folder(path, "checkpoint")

    def save(state: FistaState) -> None:
        if write:
            state.save(path)
    return save

