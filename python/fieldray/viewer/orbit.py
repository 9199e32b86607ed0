"""The viewer's camera: an orbit about the volume (azimuth, elevation, zoom)
with a pan offset, driven by pointer drags and the wheel, as a
:class:`fieldray.Camera` for each frame."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..camera import Camera

#: Degrees of orbit per pixel of drag.
DEGREES_PER_PIXEL = 0.4


@dataclass
class Orbit:
    azimuth: float = 30.0
    elevation: float = 20.0
    zoom: float = 1.0
    pan: tuple = (0.0, 0.0)  # in units of the view's height at the target

    def camera(self, volume) -> Camera:
        cam = Camera.orbit(volume, azimuth=self.azimuth, elevation=self.elevation,
                           zoom=self.zoom)
        if self.pan == (0.0, 0.0):
            return cam
        eye, target = np.asarray(cam.eye), np.asarray(cam.target)
        f = target - eye
        dist = float(np.linalg.norm(f))
        f /= dist
        right = np.cross(f, cam.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, f)
        height = 2 * dist * math.tan(math.radians(cam.fov) / 2)
        shift = height * (self.pan[0] * right + self.pan[1] * up)
        return Camera(eye + shift, target + shift, up=tuple(up), fov=cam.fov)

    def rotate(self, dx: float, dy: float) -> None:
        """A drag of (dx, dy) pixels (y up): the volume turns with the pointer."""
        self.azimuth = (self.azimuth - DEGREES_PER_PIXEL * dx) % 360.0
        self.elevation = float(np.clip(self.elevation - DEGREES_PER_PIXEL * dy, -89.0, 89.0))

    def translate(self, dx: float, dy: float, height_px: float) -> None:
        self.pan = (self.pan[0] - dx / height_px, self.pan[1] - dy / height_px)

    def dolly(self, steps: float) -> None:
        """Wheel steps: positive moves closer."""
        self.zoom = float(np.clip(self.zoom * 1.1 ** steps, 0.05, 50.0))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["pan"] = list(self.pan)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Orbit:
        try:
            o = cls(float(d.get("azimuth", 30.0)), float(d.get("elevation", 20.0)),
                    float(d.get("zoom", 1.0)), tuple(float(v) for v in d.get("pan", (0, 0))))
        except (TypeError, ValueError):
            raise ValueError(f"camera: expected azimuth, elevation, zoom, pan numbers, got "
                             f"{d!r:.200}") from None
        if not all(math.isfinite(v) for v in (o.azimuth, o.elevation, o.zoom, *o.pan)) or \
                len(o.pan) != 2 or o.zoom <= 0:
            raise ValueError(f"camera: expected finite values and zoom > 0, got {d!r:.200}")
        o.elevation = float(np.clip(o.elevation, -89.0, 89.0))
        return o
