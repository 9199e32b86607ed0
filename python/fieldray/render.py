"""Direct volume rendering (emission–absorption, thesis ch. 2.2.4 and 2.3.2).

:class:`Renderer` keeps the caches derived from the volume (min/max blocks for
empty-space skipping) and the transfer function (their classification, the
pre-integration table), so changing the camera re-renders without rebuilding,
and changing the transfer function rebuilds only what depends on it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _native
from ._checks import number, size2, vec3
from .camera import Camera
from .transfer import TransferFunction
from .volume import as_volume


@dataclass(frozen=True)
class DirectionalLight:
    """Light travelling along ``direction`` (world), with linear RGB ``color``
    (a single number is a white light of that intensity)."""

    direction: tuple = (0.0, 0.0, -1.0)
    color: tuple | float = 1.0

    def _native(self):
        d = vec3(self.direction, "lights.direction")
        if d == (0.0, 0.0, 0.0):
            raise ValueError("lights.direction: expected a non-zero vector")
        c = vec3(self.color, "lights.color")
        if min(c) < 0:
            raise ValueError(f"lights.color: expected non-negative values, got {self.color}")
        return d, c


@dataclass(frozen=True)
class Shading:
    """Blinn–Phong coefficients for gradient shading (two-sided)."""

    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.25
    shininess: float = 32.0

    def _validated(self):
        return tuple(number(getattr(self, k), f"shading.{k}", 0.0)
                     for k in ("ambient", "diffuse", "specular", "shininess"))


@dataclass
class _Options:
    step: float = 0.5
    shading: Shading | None = None
    lights: list = field(default_factory=list)
    head_light: bool | None = None
    preintegrated: bool = False
    early_termination: float = 0.98
    empty_space_skipping: bool = True
    background: tuple = (0.0, 0.0, 0.0, 0.0)
    jitter: bool = False
    seed: int = 0


def _background(bg) -> tuple:
    if isinstance(bg, str):
        from PIL import ImageColor

        try:
            rgb = ImageColor.getrgb(bg)
        except ValueError:
            raise ValueError(f"background: unknown colour {bg!r}") from None
        # sRGB name -> linear
        lin = [((c / 255 + 0.055) / 1.055) ** 2.4 if c / 255 > 0.04045 else c / 255 / 12.92
               for c in rgb[:3]]
        return (*lin, rgb[3] / 255 if len(rgb) == 4 else 1.0)
    try:
        b = [float(v) for v in bg]
    except TypeError:
        raise TypeError(f"background: expected (r, g, b[, a]) or a colour name, got {bg!r}") \
            from None
    if len(b) == 3:
        b.append(1.0)
    if len(b) != 4 or not all(np.isfinite(b)) or min(b) < 0 or b[3] > 1:
        raise ValueError(f"background: expected linear (r, g, b[, a]) >= 0 with a <= 1, got {bg!r}")
    return tuple(b)


class Renderer:
    """A ray caster for one volume. Options (all keyword, all may be
    overridden per :meth:`render` call):

    - ``step``: sample distance in voxels (0.5);
    - ``shading``: ``True`` or a :class:`Shading` for gradient Blinn–Phong;
    - ``lights``: :class:`DirectionalLight` list; ``head_light`` defaults to on
      when no lights are given;
    - ``preintegrated``: pre-integrated classification;
    - ``early_termination``: stop a ray at this opacity (0.98; 1 = off);
    - ``empty_space_skipping`` (on), ``background`` (linear RGBA or a colour
      name; transparent), ``jitter`` and ``seed`` (random ray offsets against
      wood-grain artifacts);
    - ``threads``: worker threads (default: ``FIELDRAY_THREADS`` or all cores).
    """

    def __init__(self, volume, tf=None, *, threads: int | None = None, **options):
        self.volume = as_volume(volume)
        self._tf = TransferFunction.coerce(tf)
        self._resolved = self._tf.resolve(self.volume)
        if threads is not None:
            threads = int(number(threads, "threads", 1))
        self._options = _Options()
        self._options = self._merged(options)
        self._native = _native.Renderer(self.volume.array, self.volume.spacing,
                                        self.volume.origin, self._resolved.points, threads)

    @property
    def transfer_function(self) -> TransferFunction:
        return self._tf

    def set_transfer_function(self, tf) -> None:
        """Change the transfer function; the next render rebuilds the
        empty-space classification and pre-integration table, nothing else."""
        self._tf = TransferFunction.coerce(tf)
        self._resolved = self._tf.resolve(self.volume)
        self._native.set_transfer_function(self._resolved.points)

    @property
    def stats(self) -> dict:
        """How many times each cache was built."""
        return dict(self._native.stats())

    def _merged(self, overrides: dict) -> _Options:
        o = _Options(**{k: getattr(self._options, k) for k in _Options.__dataclass_fields__})
        for k, v in overrides.items():
            if k not in _Options.__dataclass_fields__:
                known = ", ".join(sorted(_Options.__dataclass_fields__))
                raise TypeError(f"unknown render option {k!r}; expected one of {known}")
            setattr(o, k, v)
        o.step = number(o.step, "step", 0.0, lo_open=True)
        o.early_termination = number(o.early_termination, "early_termination", 0.0, lo_open=True)
        if o.shading is True:
            o.shading = Shading()
        elif o.shading in (False, None):
            o.shading = None
        elif not isinstance(o.shading, Shading):
            raise TypeError(f"shading: expected True/False or a fieldray.Shading, "
                            f"got {o.shading!r}")
        if o.lights is None:
            o.lights = []
        if not all(isinstance(light, DirectionalLight) for light in o.lights):
            raise TypeError("lights: expected a list of fieldray.DirectionalLight")
        o.background = _background(o.background)
        o.seed = int(o.seed)
        return o

    def render(self, camera: Camera | None = None, size=(512, 512), **overrides) -> np.ndarray:
        """Render to a ``(height, width, 4)`` float32 array: linear RGB,
        premultiplied alpha, row 0 at the top."""
        if camera is None:
            camera = Camera.orbit(self.volume)
        if not isinstance(camera, Camera):
            raise TypeError(f"camera: expected a fieldray.Camera, got {type(camera).__name__}")
        w, h = size2(size)
        o = self._merged(overrides)
        sh = o.shading or Shading()
        head = o.head_light if o.head_light is not None else not o.lights
        flat = self._native.render(
            camera.eye, camera.target, camera.up, camera.fov,
            camera.ortho_height if camera.orthographic else None,
            w, h, o.step, o.shading is not None, *sh._validated(), bool(head),
            [light._native() for light in o.lights], bool(o.preintegrated),
            o.early_termination, bool(o.empty_space_skipping), o.background,
            bool(o.jitter), o.seed)
        return flat.reshape(h, w, 4)


def render(volume, tf=None, camera: Camera | None = None, size=(512, 512),
           **options) -> np.ndarray:
    """One-shot rendering: ``Renderer(volume, tf, **options).render(camera, size)``.
    ``tf`` may be a :class:`TransferFunction`, a preset name or a JSON path."""
    threads = options.pop("threads", None)
    return Renderer(volume, tf, threads=threads, **options).render(camera, size)
