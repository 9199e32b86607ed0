"""Cameras: pinhole (vertical field of view) or orthographic, built from eye,
target and up, in a right-handed world (DESIGN.md, Conventions)."""

from __future__ import annotations

import math

import numpy as np

from ._checks import number, vec3

#: Anatomical views: (the side the camera looks from, the side at the image's
#: top), as patient directions R/L, A/P, S/I.
VIEWS = {
    "anterior": ("A", "S"), "posterior": ("P", "S"),
    "left": ("L", "S"), "right": ("R", "S"),
    "superior": ("S", "A"), "inferior": ("I", "A"),
}

_OPPOSITE = {"R": "L", "L": "R", "A": "P", "P": "A", "S": "I", "I": "S"}


def anatomical_axes(volume) -> dict:
    """``{patient direction: world unit vector}`` for R, L, A, P, S, I, from
    the volume's source space (``'RAS'``: +x = right, +y = anterior, +z =
    superior; ``'LPS'``: +x = left, +y = posterior; RAS when unknown)."""
    space = getattr(volume, "source_space", None) or "RAS"
    if len(space) != 3 or any(c not in _OPPOSITE for c in space):
        space = "RAS"
    out = {}
    for i, c in enumerate(space):
        e = np.zeros(3)
        e[i] = 1.0
        out[c], out[_OPPOSITE[c]] = e, -e
    return out


class Camera:
    """``Camera(eye, target, up=(0, 0, 1), fov=30)``; ``orthographic=True``
    gives parallel rays over a view ``ortho_height`` world units tall."""

    def __init__(self, eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov: float = 30.0,
                 orthographic: bool = False, ortho_height: float | None = None):
        self.eye = vec3(eye, "eye")
        self.target = vec3(target, "target")
        self.up = vec3(up, "up")
        self.fov = number(fov, "fov", 0.0, 179.9, lo_open=True)
        f = np.subtract(self.target, self.eye)
        dist = float(np.linalg.norm(f))
        if dist == 0:
            raise ValueError("target: expected a point different from eye")
        up_len = max(np.linalg.norm(self.up), 1e-300)
        if np.linalg.norm(np.cross(f / dist, self.up)) < 1e-6 * up_len:
            raise ValueError(f"up: expected a vector not parallel to the view direction, "
                             f"got {self.up}")
        self.orthographic = bool(orthographic)
        if ortho_height is None:
            # The height a perspective view with this fov would show at the target.
            ortho_height = 2.0 * dist * math.tan(math.radians(self.fov) / 2)
        self.ortho_height = number(ortho_height, "ortho_height", 0.0, lo_open=True)

    @classmethod
    def orbit(cls, volume, azimuth: float = 30.0, elevation: float = 20.0,
              distance: float | None = None, *, zoom: float = 1.0, fov: float = 30.0,
              up=(0.0, 0.0, 1.0), orthographic: bool = False) -> Camera:
        """Look at the centre of ``volume`` from ``azimuth`` (degrees about +z,
        0 = from −y) and ``elevation`` (degrees above the x–y plane). The
        default distance fits the bounding sphere in the view; ``zoom`` > 1
        moves closer."""
        az = math.radians(number(azimuth, "azimuth"))
        el = math.radians(number(elevation, "elevation", -90.0, 90.0))
        d = np.array([math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el)])
        return cls._from(volume, d, up, distance, zoom, fov, orthographic)

    @classmethod
    def view(cls, volume, name: str, *, zoom: float = 1.0, fov: float = 30.0,
             orthographic: bool = False) -> Camera:
        """A medical view of ``volume`` by its anatomical name, in the
        radiological conventions: ``anterior`` / ``posterior`` (coronal, head
        up), ``left`` / ``right`` (sagittal, head up), ``superior`` /
        ``inferior`` (axial, anterior up; ``inferior`` looks from the feet, so
        the patient's right is on the image's left, as radiologists read axial
        slices). The world's anatomical axes come from the file
        (:func:`anatomical_axes`: RAS for NIfTI, the NRRD's space, RAS when
        the file says nothing)."""
        if name not in VIEWS:
            raise ValueError(f"view: expected one of {', '.join(VIEWS)}, got {name!r}")
        axis = anatomical_axes(volume)
        eye_side, up_side = VIEWS[name]
        return cls._from(volume, axis[eye_side], axis[up_side], None, zoom, fov, orthographic)

    @classmethod
    def _from(cls, volume, d, up, distance, zoom, fov, orthographic) -> Camera:
        """Looking at the centre of ``volume`` from direction ``d`` (unit)."""
        zoom = number(zoom, "zoom", 0.0, lo_open=True)
        lo, hi = volume.bounds
        center = np.add(lo, hi) / 2
        radius = 0.5 * float(np.linalg.norm(np.subtract(hi, lo)))
        fov = number(fov, "fov", 0.0, 179.9, lo_open=True)
        if distance is None:
            distance = 1.02 * radius / math.sin(math.radians(fov) / 2)
        distance = number(distance, "distance", 0.0, lo_open=True) / zoom
        eye = center + distance * np.asarray(d, dtype=float)
        up_v = np.asarray(vec3(up, "up"))
        if np.linalg.norm(np.cross(d, up_v)) < 1e-6:
            # Looking straight down or up: use +y as the image's up.
            up_v = np.array([0.0, 1.0, 0.0])
        return cls(eye, center, up_v, fov=fov, orthographic=orthographic,
                   ortho_height=2.04 * radius / zoom if orthographic else None)

    def __repr__(self) -> str:
        kind = f"orthographic, height={self.ortho_height:.4g}" if self.orthographic \
            else f"fov={self.fov:g}"
        fmt = lambda v: "(" + ", ".join(f"{c:.4g}" for c in v) + ")"  # noqa: E731
        return f"Camera(eye={fmt(self.eye)}, target={fmt(self.target)}, up={fmt(self.up)}, {kind})"
