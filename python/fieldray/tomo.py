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

import numpy as np

from . import _native
from ._checks import number

__all__ = ["Projector", "axial_views", "circular_views", "spherical_views"]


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
    n = int(number(n, "n", 1))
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
    n = int(number(n, "n", 1))
    d0 = _unit(earth, "earth")
    rng = np.random.default_rng(seed)
    dirs = [d0]
    while len(dirs) < n:
        v = rng.standard_normal(3)
        if np.linalg.norm(v) > 1e-9:
            dirs.append(v / np.linalg.norm(v))
    return [(tuple(d), tuple(_up_for(d))) for d in dirs]


def axial_views(n: int, axis_angle: float = 0.0, jitter: float = 0.0, seed: int = 0,
                earth=(0.0, 1.0, 0.0)) -> list:
    """Axial symmetry (Section 7.3): the object is symmetric about an axis in
    the image plane of the Earth view, at ``axis_angle`` degrees from the
    image's up; view 0 is the Earth view and the others rotate it about the
    axis over the front hemisphere (−90°…90°). ``jitter`` (degrees) tilts the
    axis randomly per view (seeded)."""
    n = int(number(n, "n", 1))
    jitter = number(jitter, "jitter", 0.0)
    d0 = _unit(earth, "earth")
    up0 = _up_for(d0)
    right0 = np.cross(d0, up0)
    ang = np.radians(number(axis_angle, "axis_angle"))
    axis = np.cos(ang) * up0 + np.sin(ang) * right0
    rng = np.random.default_rng(seed)
    out = [(tuple(d0), tuple(up0))]
    for k in range(1, n):
        phi = -np.pi / 2 + np.pi * k / n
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
    """``Projector(volume_shape, views, image_shape, pixel_size=1.0)``:
    ``volume_shape`` is ``(nz, ny, nx)``, ``views`` a list of ``(direction,
    up)``, ``image_shape`` ``(h, w)``."""

    def __init__(self, volume_shape, views, image_shape, pixel_size: float = 1.0, *,
                 threads: int | None = None):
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
        try:
            self.views = [(tuple(float(c) for c in d), tuple(float(c) for c in u))
                          for d, u in views]
        except (TypeError, ValueError):
            raise TypeError("views: expected a list of (direction, up) pairs of 3-vectors") \
                from None
        self.pixel_size = number(pixel_size, "pixel_size", 0.0, lo_open=True)
        self._native = _native.Projector(self.volume_shape, self.views, self.image_shape,
                                         self.pixel_size, threads)

    @property
    def n_views(self) -> int:
        return len(self.views)

    @property
    def shape(self) -> tuple:
        """``(rows, columns)`` of the operator on flattened arrays."""
        return (self.n_views * int(np.prod(self.image_shape)), int(np.prod(self.volume_shape)))

    def forward(self, x) -> np.ndarray:
        """Project a volume ``x[z, y, x]``: ``(n_views, h, w)`` float32."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        if x.shape != self.volume_shape:
            raise ValueError(f"x: expected shape {self.volume_shape}, got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x: expected finite values")
        return self._native.forward(x)

    def adjoint(self, b) -> np.ndarray:
        """Back-project images ``b`` (``(n_views, h, w)``): a volume ``[z, y, x]``."""
        b = np.ascontiguousarray(b, dtype=np.float32)
        want = (self.n_views, *self.image_shape)
        if b.shape != want:
            raise ValueError(f"b: expected shape {want}, got {b.shape}")
        if not np.all(np.isfinite(b)):
            raise ValueError("b: expected finite values")
        return self._native.adjoint(b)

    def as_linear_operator(self):
        """The projector as a ``scipy.sparse.linalg.LinearOperator`` on
        flattened float32 arrays."""
        from scipy.sparse.linalg import LinearOperator

        return LinearOperator(
            self.shape, dtype=np.float32,
            matvec=lambda v: self.forward(np.reshape(v, self.volume_shape)).ravel(),
            rmatvec=lambda b: self.adjoint(np.reshape(b, (self.n_views, *self.image_shape)))
            .ravel())
