"""Direct volume rendering: emission–absorption (thesis ch. 2.2.4 and 2.3.2)
and the illumination models of ch. 4 (``model="shadow" | "ao" | "ambient"``).

:class:`Renderer` keeps the caches derived from the volume (min/max blocks for
empty-space skipping), the transfer function (their classification, the
pre-integration table, the extinction volume and its summed-area table) and
the illumination parameters (ambient extinction, occlusion, transmittance and
radiance caches), each keyed by what it depends on: changing the camera
re-renders without rebuilding, changing the lights rebuilds only the light
caches, and so on (``Renderer.stats`` counts the builds)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _native
from ._checks import number, size2, vec3
from .camera import Camera
from .image import srgb_to_linear
from .transfer import TransferFunction
from .volume import as_volume


def _light_color(color) -> tuple:
    c = vec3(color, "lights.color")
    if min(c) < 0:
        raise ValueError(f"lights.color: expected non-negative values, got {color}")
    return c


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
        return d, _light_color(self.color)


@dataclass(frozen=True)
class PointLight:
    """Light from ``position`` (world) in all directions, with linear RGB
    ``color`` (a single number: white of that intensity). The illumination
    models apply no distance fall-off, as in the thesis; emission–absorption
    shading treats it as a directional light from the position toward the
    volume's centre."""

    position: tuple = (0.0, 0.0, 0.0)
    color: tuple | float = 1.0

    def _native(self):
        return vec3(self.position, "lights.position"), _light_color(self.color)


#: The light the illumination models use when none is given: from the
#: upper left of the default view.
DEFAULT_LIGHT = DirectionalLight((0.35, 0.61, -0.71), 1.0)

MODELS = ("ea", "shadow", "ao", "ambient", "interval")
RECONSTRUCTIONS = ("none", "explicit", "cubic")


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
    model: str = "ea"
    g: float = 0.0
    radius: float = 8.0
    albedo: float = 0.9
    emission: float = 0.0
    ao_fill: float = 0.0
    cache_scale: float = 0.5
    shadow_step: float = 1.0
    reconstruction: str = "cubic"
    interval_table: int = 128


def _background(bg) -> tuple:
    if isinstance(bg, str):
        from PIL import ImageColor

        try:
            rgb = ImageColor.getrgb(bg)
        except ValueError:
            raise ValueError(f"background: unknown colour {bg!r}") from None
        lin = [float(c) for c in srgb_to_linear(np.asarray(rgb[:3]) / 255)]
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

    Illumination (thesis ch. 4), selected with ``model``:

    - ``"ea"``: emission–absorption (default);
    - ``"shadow"``: single scattering with a transmittance cache per light and
      the Henyey–Greenstein phase function of anisotropy ``g``;
    - ``"ao"``: SAT-based volumetric ambient occlusion (Schlegel et al.) over
      ``radius`` voxels, with gradient shading if ``shading`` is set;
    - ``"ambient"``: ambient volume scattering (Section 4.4): pre-integrated
      multiple scattering in spheres of ``radius`` voxels, soft shadows by
      tube marching, ``g`` anisotropy; ``shading`` adds specular highlights,
      ``ao_fill`` an ambient-occlusion fill light.

    - ``"interval"``: direct interval volume rendering (ch. 5): the transfer
      function's interval volumes and isosurfaces (``add_interval``,
      ``add_isosurface``) with scale-invariant opacity, DVR elsewhere; cells
      traversed exactly with ``reconstruction`` ``"cubic"`` (Newton form, the
      default), ``"explicit"`` (from the 8 corners) or ``"none"`` (linear
      between faces: cracks); ``interval_table`` is the pre-integration
      table's size (``n × n × 32``); ``shading`` shades the isosurfaces.

    ``lights`` takes :class:`PointLight` and :class:`DirectionalLight`
    (default: :data:`DEFAULT_LIGHT`); ``albedo`` (0.9) splits σ_t into
    scattering (colour × σ_t × albedo) and absorption; ``emission`` adds
    ``emission × colour`` emitted by the absorbing part; ``cache_scale``
    (0.5) is the resolution of the light caches; ``shadow_step`` the shadow
    ray step in voxels.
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
        if isinstance(o.lights, (DirectionalLight, PointLight)):
            o.lights = [o.lights]
        o.lights = list(o.lights)
        if not all(isinstance(light, (DirectionalLight, PointLight)) for light in o.lights):
            raise TypeError("lights: expected a list of fieldray.PointLight / DirectionalLight")
        if o.model not in MODELS:
            raise ValueError(f"model: expected one of {', '.join(MODELS)}, got {o.model!r}")
        o.g = number(o.g, "g", -1.0, 1.0, lo_open=True, hi_open=True)
        o.radius = number(o.radius, "radius", 0.5, 1024.0)
        o.albedo = number(o.albedo, "albedo", 0.0, 1.0)
        o.emission = number(o.emission, "emission", 0.0)
        o.ao_fill = number(o.ao_fill, "ao_fill", 0.0)
        o.cache_scale = number(o.cache_scale, "cache_scale", 0.0, 1.0, lo_open=True)
        o.shadow_step = number(o.shadow_step, "shadow_step", 0.0, lo_open=True)
        if o.reconstruction not in RECONSTRUCTIONS:
            raise ValueError(f"reconstruction: expected one of {', '.join(RECONSTRUCTIONS)}, "
                             f"got {o.reconstruction!r}")
        o.interval_table = int(number(o.interval_table, "interval_table", 2, 1024))
        if o.preintegrated and o.model != "ea":
            raise ValueError(f"preintegrated: expected False with model={o.model!r} "
                             f"(pre-integration is emission-absorption only)")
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
        illumination = interval = None
        if o.model == "interval":
            interval = ([(a, b, (r, g, bl), op) for a, b, r, g, bl, op in self._resolved.intervals],
                        o.reconstruction, o.interval_table)
        if o.model in ("ea", "interval"):
            head = o.head_light if o.head_light is not None else not o.lights
            shading_lights = [self._as_directional(light) for light in o.lights]
        else:
            head = False
            shading_lights = []
            lights = o.lights or [DEFAULT_LIGHT]
            if o.model == "ambient":
                self._ensure_table(o.albedo)
            illumination = (
                o.model,
                [("point", *light._native()) if isinstance(light, PointLight)
                 else ("directional", *light._native()) for light in lights],
                o.g, o.radius, o.albedo, o.emission, o.ao_fill, o.cache_scale, o.shadow_step)
        flat = self._native.render(
            camera.eye, camera.target, camera.up, camera.fov,
            camera.ortho_height if camera.orthographic else None,
            w, h, o.step, o.shading is not None, *sh._validated(), bool(head),
            shading_lights, bool(o.preintegrated),
            o.early_termination, bool(o.empty_space_skipping), o.background,
            bool(o.jitter), o.seed, illumination, interval)
        return flat.reshape(h, w, 4)

    # Illumination parameters: each setter changes the defaults of later
    # renders; the caches that depend on the value are rebuilt on the next one.
    def set_lights(self, lights) -> None:
        """Change the lights: rebuilds only the transmittance / radiance caches."""
        self._options = self._merged({"lights": lights})

    def set_phase(self, g: float) -> None:
        """Change the HG anisotropy: rebuilds only the radiance cache."""
        self._options = self._merged({"g": g})

    def set_radius(self, radius: float) -> None:
        """Change the ambient radius (voxels): rebuilds the ambient extinction,
        occlusion and radiance caches, not the SAT."""
        self._options = self._merged({"radius": radius})

    def cache(self, name: str, light: int = 0):
        """An illumination cache as a :class:`~fieldray.Volume` (``extinction``,
        ``ambient_extinction``, ``occlusion``, ``transmittance``, ``radiance``;
        the last two per light), or ``None`` if not built yet."""
        from .volume import Volume

        got = self._native.cache(str(name), int(light))
        if got is None:
            return None
        array, spacing, origin = got
        return Volume(array, spacing=spacing, origin=origin)

    def _ensure_table(self, albedo: float) -> None:
        from .ambient import ambient_table, shipped_albedos

        key = round(albedo, 2)
        if key == 0.0:
            # Nothing scatters; the table only shades highlights.
            key = min(shipped_albedos(), default=0.9)
        if getattr(self, "_table_albedo", None) == key:
            return
        t = ambient_table(key)
        self._native.set_ambient_table(np.ascontiguousarray(t.values, np.float32), t.tau_max,
                                       t.g_range[0], t.g_range[1], t.albedo)
        self._table_albedo = key

    def _as_directional(self, light):
        if isinstance(light, DirectionalLight):
            return light._native()
        p, c = light._native()
        d = np.subtract(self.volume.center, p)
        if not np.any(d):
            d = np.array([0.0, 0.0, -1.0])
        return tuple(float(v) for v in d), c


def render(volume, tf=None, camera: Camera | None = None, size=(512, 512),
           **options) -> np.ndarray:
    """One-shot rendering: ``Renderer(volume, tf, **options).render(camera, size)``.
    ``tf`` may be a :class:`TransferFunction`, a preset name or a JSON path."""
    threads = options.pop("threads", None)
    return Renderer(volume, tf, threads=threads, **options).render(camera, size)
