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

import threading
import weakref
from dataclasses import dataclass, field

import numpy as np

from . import _native, gpu
from ._checks import count, number, size2, vec3
from .camera import Camera
from .image import srgb_to_linear
from .resources import check_memory
from .transfer import TransferFunction
from .volume import Volume, as_volume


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

    def __post_init__(self):
        # A light is checked where it is made, whichever model it ends up in.
        if vec3(self.direction, "lights.direction") == (0.0, 0.0, 0.0):
            raise ValueError("lights.direction: expected a non-zero vector")
        _light_color(self.color)

    def _native(self):
        return vec3(self.direction, "lights.direction"), _light_color(self.color)


@dataclass(frozen=True)
class PointLight:
    """Light from ``position`` (world) in all directions, with linear RGB
    ``color`` (a single number: white of that intensity). The illumination
    models apply no distance fall-off, as in the thesis; emission–absorption
    shading treats it as a directional light from the position toward the
    volume's centre."""

    position: tuple = (0.0, 0.0, 0.0)
    color: tuple | float = 1.0

    def __post_init__(self):
        vec3(self.position, "lights.position")
        _light_color(self.color)

    def _native(self):
        return vec3(self.position, "lights.position"), _light_color(self.color)


#: The light the illumination models use when none is given: from the
#: upper left of the default view.
DEFAULT_LIGHT = DirectionalLight((0.35, 0.61, -0.71), 1.0)

MODELS = ("ea", "shadow", "ao", "ambient", "interval")
#: The fields of :attr:`Renderer.tile_costs`.
TILE_COST_DTYPE = np.dtype([("x0", np.int64), ("y0", np.int64), ("x1", np.int64),
                            ("y1", np.int64), ("samples", np.int64), ("seconds", np.float64)])
RECONSTRUCTIONS = ("none", "explicit", "cubic")


@dataclass(frozen=True)
class Shading:
    """Blinn–Phong coefficients for gradient shading (two-sided)."""

    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.25
    shininess: float = 32.0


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
    model: str = "auto"
    g: float = 0.0
    radius: float = 8.0
    albedo: float = 0.9
    emission: float = 0.0
    ao_fill: float = 0.0
    cache_scale: float = 0.5
    shadow_step: float = 1.0
    reconstruction: str = "cubic"
    interval_table: int = 128
    exposure: float = 1.0
    device: str = "cpu"
    gpu_filter: str = "hardware"


def _flag(value, name: str) -> bool:
    """A bool (numpy's too, or 0 / 1), not any object with a truth value:
    ``jitter="no"`` is an error, not True."""
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, np.integer))
                                               and value in (0, 1)):
        return bool(value)
    raise TypeError(f"{name}: expected True or False, got {value!r}")


def _integer(value, name: str, lo: int, hi: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name}: expected an integer, got {value!r}")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {value}")
    return int(value)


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



def _own(own):
    """``Renderer.render``'s ``own``: ``(box, None)``, ``(None, half-spaces)``
    or ``(None, None)``."""
    if own is None:
        return None, None
    try:
        items = list(own)
        if len(items) == 2 and all(len(v) == 3 for v in items) and \
                all(np.isscalar(c) for v in items for c in v):
            lo, hi = (tuple(float(c) for c in v) for v in items)
            return (lo, hi), None
        planes = []
        for n, c, closed in items:
            n = tuple(float(v) for v in n)
            if len(n) != 3 or not isinstance(closed, (bool, np.bool_)):
                raise ValueError
            planes.append((n, float(c), bool(closed)))
        return None, planes
    except (TypeError, ValueError):
        raise TypeError(f"own: expected a box ((x0, y0, z0), (x1, y1, z1)) or half-spaces "
                        f"[((nx, ny, nz), offset, closed), ...], got {own!r:.80}") from None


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
    - ``exposure``: scales the light the volume sends to the eye (2: one
      stop brighter), not its opacity or the background (1);
    - ``threads``: worker threads (default: ``FIELDRAY_THREADS`` or all cores);
    - ``device``: ``"cpu"`` (default), ``"gpu"`` or ``"auto"`` (the GPU where
      one exists, see :mod:`fieldray.gpu`). The GPU renders every model
      (shaded, jittered, regions) of a whole volume with up to 8 lights,
      the CPU's image to the texture unit's filter precision; ``"auto"``
      takes the CPU for a part of a volume (``domain``, ``own``) or more
      lights;
    - ``gpu_filter``: ``"hardware"`` (default: the texture unit's trilinear
      filter, fastest; its fixed-point weights may move a sample by 1/512
      of its cell's range) or ``"exact"`` (interpolated in float32 as on
      the CPU, up to eight texture reads per sample).

    Illumination (thesis ch. 4), selected with ``model``:

    - ``"auto"`` (default): ``"interval"`` if the transfer function has
      isosurfaces or interval volumes (the ``isosurface`` preset), else ``"ea"``;
    - ``"ea"``: emission–absorption;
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
        self._volume = as_volume(volume)
        self._tf = TransferFunction.coerce(tf)
        self._resolved = self._tf.resolve(self.volume)
        if threads is not None:
            threads = count(threads, "threads", 1)
        self._options = _Options()
        self._options = self._merged(options)
        self._native = _native.Renderer(self.volume.array, self.volume.spacing,
                                        self.volume.origin, self._resolved.points, threads)
        self._tile_costs = None

    @property
    def volume(self) -> Volume:
        """The volume this renderer's caches were built from. A Renderer
        assumes its samples stay as they are: after changing the array in
        place, make a new Renderer (``fieldray.render`` notices by itself).
        One Renderer serves one thread at a time; use one per thread."""
        return self._volume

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

    @property
    def tile_costs(self) -> np.ndarray | None:
        """The cost of each tile of the last render, a structured array with
        fields ``x0, y0, x1, y1`` (the tile's pixels in the full image),
        ``samples`` (ray samples its rays took) and ``seconds``; ``None``
        before the first render. A GPU frame is one tile whose samples are
        not counted (0)."""
        return self._tile_costs

    def _merged(self, overrides: dict) -> _Options:
        """The options with ``overrides`` applied, converted to the types the
        core takes; their values are checked by the core, once."""
        o = _Options(**{k: getattr(self._options, k) for k in _Options.__dataclass_fields__})
        for k, v in overrides.items():
            if k not in _Options.__dataclass_fields__:
                known = ", ".join(sorted(_Options.__dataclass_fields__))
                raise TypeError(f"unknown render option {k!r}; expected one of {known}")
            setattr(o, k, v)
        for k in ("step", "early_termination", "g", "radius", "albedo", "emission", "ao_fill",
                  "cache_scale", "shadow_step", "exposure"):
            setattr(o, k, number(getattr(o, k), k))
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
        if o.model != "auto" and o.model not in MODELS:
            raise ValueError(f"model: expected 'auto' or one of {', '.join(MODELS)}, got "
                             f"{o.model!r}")
        if o.reconstruction not in RECONSTRUCTIONS:
            raise ValueError(f"reconstruction: expected one of {', '.join(RECONSTRUCTIONS)}, "
                             f"got {o.reconstruction!r}")
        o.interval_table = _integer(o.interval_table, "interval_table", 0, 2**63 - 1)
        o.device = gpu._check(o.device)
        if o.gpu_filter not in ("hardware", "exact"):
            raise ValueError(f"gpu_filter: expected 'hardware' or 'exact', got {o.gpu_filter!r}")
        o.background = _background(o.background)
        o.seed = _integer(o.seed, "seed", 0, 2**64 - 1)
        for k in ("preintegrated", "empty_space_skipping", "jitter"):
            setattr(o, k, _flag(getattr(o, k), k))
        if o.head_light is not None:
            o.head_light = _flag(o.head_light, "head_light")
        return o

    def _frame(self, size, region, o: _Options, check_finite: bool, domain=None) -> dict:
        """The frame as the core's typed options (keys = argument names)."""
        # (The core checks every value; here they only get the core's types.)
        frame = {
            "size": size, "region": region, "domain": domain,
            "step": o.step,
            "preintegrated": o.preintegrated, "early_termination": o.early_termination,
            "empty_space_skipping": o.empty_space_skipping, "background": o.background,
            "jitter": o.jitter, "seed": o.seed, "model": o.model,
            "shading": None, "illumination": None, "interval": None, "exposure": o.exposure,
            "check_finite": check_finite, "device": o.device, "gpu_filter": o.gpu_filter,
        }
        if o.model in ("ea", "interval"):
            head = o.head_light if o.head_light is not None else not o.lights
            shading_lights = [self._as_directional(light) for light in o.lights]
        else:
            lights = o.lights or [DEFAULT_LIGHT]
            # Ambient occlusion shades with its lights (full Blinn-Phong);
            # the other models add highlights from their lights themselves.
            head = bool(o.head_light)
            shading_lights = ([self._as_directional(light) for light in lights]
                              if o.model == "ao" else [])
            if o.model == "ambient":
                self._ensure_table(o.albedo)
            frame["illumination"] = {
                "lights": [("point", *light._native()) if isinstance(light, PointLight)
                           else ("directional", *light._native()) for light in lights],
                "g": o.g, "radius": o.radius, "albedo": o.albedo, "emission": o.emission,
                "ao_fill": o.ao_fill, "cache_scale": o.cache_scale,
                "shadow_step": o.shadow_step,
            }
        if o.shading is not None:
            sh = o.shading
            frame["shading"] = {
                "ambient": number(sh.ambient, "shading.ambient"),
                "diffuse": number(sh.diffuse, "shading.diffuse"),
                "specular": number(sh.specular, "shading.specular"),
                "shininess": number(sh.shininess, "shading.shininess"),
                "head_light": bool(head), "lights": shading_lights,
            }
        if o.model == "interval":
            frame["interval"] = {
                "intervals": [(a, b, (r, g, bl), op)
                              for a, b, r, g, bl, op in self._resolved.intervals],
                "reconstruction": o.reconstruction, "interval_table": o.interval_table,
            }
        return frame

    def render(self, camera: Camera | None = None, size=(512, 512), region=None,
               domain=None, own=None, **overrides) -> np.ndarray:
        """Render to a ``(height, width, 4)`` float32 array: linear RGB,
        premultiplied alpha, row 0 at the top.

        ``region=(x0, y0, x1, y1)`` renders only those pixels of the
        ``size`` image and returns the ``(y1 - y0, x1 - x0, 4)`` crop, bitwise
        equal to the same pixels of the full image (jitter included);
        :attr:`tile_costs` then says what each tile of it cost.

        ``domain`` is the whole volume when this renderer's volume is a block
        of it (one rank's bricks under sort-first rendering): a Volume (its
        samples are not read) or ``(origin, shape)``. Rays then keep the
        whole volume's sample lattice and voxel coordinates, so the block
        gives the whole volume's pixels, bit for bit, wherever it holds every
        sample they need.

        ``own`` (emission-absorption, shadow and ao models): the part of the
        volume whose samples this frame takes, each lattice segment whose
        front sample lies in it at its full length; the images of parts that
        tile the volume, composited front to back with early termination
        off, are the whole image. Either a world box ``((x0, y0, z0), (x1,
        y1, z1))`` (half-open, sort-last rendering) or a convex region, a
        list of half-spaces ``((nx, ny, nz), offset, closed)`` meaning
        ``n · p < offset`` (``<=`` when ``closed``): the two sides of one
        plane, ``(n, c, False)`` and ``(-n, -c, True)``, split every ray
        exactly (hybrid partitioning, :mod:`fieldray.sortfirst.shadows`)."""
        own_box, own_convex = _own(own)
        if domain is not None:
            try:
                origin, shape = ((domain.origin, domain.shape) if hasattr(domain, "shape")
                                 else domain)
                origin = tuple(float(c) for c in origin)
                nz, ny, nx = (int(n) for n in shape)
                assert len(origin) == 3
            except (TypeError, ValueError, AssertionError):
                raise TypeError(f"domain: expected the whole Volume or (origin, shape), "
                                f"got {domain!r:.80}") from None
            domain = (origin, (nx, ny, nz))
        if region is not None:
            try:
                region = tuple(int(v) for v in region)
            except (TypeError, ValueError):
                raise TypeError(f"region: expected (x0, y0, x1, y1), got {region!r}") from None
            if len(region) != 4 or min(region) < 0:
                raise ValueError(f"region: expected (x0, y0, x1, y1) of non-negative "
                                 f"integers, got {region!r}")
        return self._render(camera, size, region, overrides, check_finite=True, domain=domain,
                            own=(own_box, own_convex))

    def _render(self, camera, size, region, overrides, check_finite: bool,
                domain=None, own=None) -> np.ndarray:
        if camera is None:
            camera = Camera.orbit(self.volume)
        if not isinstance(camera, Camera):
            raise TypeError(f"camera: expected a fieldray.Camera, got {type(camera).__name__}")
        size = size2(size)
        # The core allocates the frame at once: refuse what cannot fit here
        # rather than let the allocation abort the process. (Frames under
        # 64 MiB are not checked: reading the system's memory on every small
        # frame would cost the viewer's frame loop for nothing.)
        w, h = (region[2] - region[0], region[3] - region[1]) if region else size
        need = 2.0 * 16 * max(w, 0) * max(h, 0)
        if need > 64 << 20:
            check_memory(need, "region" if region else "size", f"a {w}x{h} RGBA float32 frame")
        o = self._merged(overrides)
        if o.model == "auto":  # chosen per frame: the transfer function may change
            o.model = "interval" if self._resolved.intervals else "ea"
        own_box, own_convex = own if own is not None else (None, None)
        auto = o.device == "auto"
        if auto:
            whole = domain is None and own_box is None and own_convex is None
            lights = len(o.lights) <= gpu.MAX_LIGHTS
            what = ("a part of a volume" if not whole else
                    f"a frame with more than {gpu.MAX_LIGHTS} lights")
            o.device = gpu.resolve("auto", whole and lights, what)
        frame = self._frame(size, region, o, check_finite, domain)
        frame["own"], frame["own_convex"] = own_box, own_convex
        (pixels, costs), _ = gpu.run(o.device, auto, "rendering", lambda d: self._native.render(
            self.volume.array, camera, {**frame, "device": d}))
        self._tile_costs = np.array(costs, dtype=TILE_COST_DTYPE)
        return pixels

    def render_pixel(self, camera: Camera | None, size, x: int, y: int,
                     **overrides) -> np.ndarray:
        """Re-render pixel ``(x, y)`` (column, row from the top) of the
        ``size`` image alone: its linear premultiplied RGBA, exactly as in the
        full image, NaN included (for debugging one ray: a render that
        produced a NaN names the pixel)."""
        x, y = _integer(x, "x", 0, 2**31), _integer(y, "y", 0, 2**31)
        return self._render(camera, size, (x, y, x + 1, y + 1), overrides,
                            check_finite=False)[0, 0]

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


class _OneShot:
    """The renderer of the last :func:`render` call, kept for the next one:
    reused when the next call's volume has the same samples (a hash of its
    contents), shape, type, spacing and origin, so a loop of one-shot calls
    pays for the volume's caches once. Between calls it holds no reference to
    the volume, and its caches go when the volume they came from is freed.
    A call checks the renderer out while it renders, so calls from several
    threads never share one (the others make their own)."""

    lock = threading.Lock()
    renderer: Renderer | None = None
    key: tuple | None = None

    @classmethod
    def checkout(cls, volume, tf, threads) -> tuple[Renderer, tuple]:
        vol = as_volume(volume)
        a = vol.array
        key = (_native.fingerprint(a), a.shape, a.dtype.str, vol.spacing, vol.origin, threads)
        with cls.lock:
            r = cls.renderer if cls.key == key else None
            if r is not None:
                cls.renderer = cls.key = None
        if r is None:
            r = Renderer(vol, tf, threads=threads)
            # The caches die with the volume they were made for.
            try:
                weakref.finalize(volume, cls.forget, key)
            except TypeError:
                pass  # an object without weak references: kept until replaced
        else:
            r._volume = vol
            r.set_transfer_function(tf)
        return r, key

    @classmethod
    def checkin(cls, r: Renderer, key: tuple) -> None:
        r._volume = None
        with cls.lock:
            cls.renderer, cls.key = r, key

    @classmethod
    def forget(cls, key: tuple) -> None:
        with cls.lock:
            if cls.key == key:
                cls.renderer = cls.key = None


def render(volume, tf=None, camera: Camera | None = None, size=(512, 512), region=None,
           **options) -> np.ndarray:
    """One-shot rendering: ``Renderer(volume, tf, **options).render(camera, size,
    region)``, reusing the caches of the last call when the volume is the same
    (by contents). ``tf`` may be a :class:`TransferFunction`, a preset name or
    a JSON path."""
    threads = options.pop("threads", None)
    if threads is not None:
        threads = count(threads, "threads", 1)
    r, key = _OneShot.checkout(volume, tf, threads)
    try:
        return r.render(camera, size, region=region, **options)
    finally:
        _OneShot.checkin(r, key)
