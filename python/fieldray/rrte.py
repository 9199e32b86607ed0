"""Refractive radiative transfer (thesis ch. 3): light in media whose index
of refraction varies continuously.

Light follows the ray equation of geometric optics, ``d/ds (n dx/ds) = ∇n``
(Eq. 3.14), by the fourth-order Runge–Kutta method (the default, with
optional step control), Euler's method, or straight steps refracted by
Snell's law (the approximation the thesis compares against, Figs.
3.8/3.9); each path carries its optical path length ``∫ n ds``, the time of
flight times ``c``.

>>> import fieldray.rrte as R
>>> lens = R.LuneburgLens(radius=1.0)
>>> p = R.trace(lens, origin=(-0.6, 0.8, 0.0), direction=(1, 0, 0), length=3.0)
>>> p.points.shape[1], round(float(p.s[-1]), 6)
(3, 3.0)

Index fields: :class:`ConstantIndex`, :class:`LinearIndex` (a constant
gradient), :class:`LuneburgLens`, :class:`MaxwellFishEye`,
:class:`ErfIndex` (a diffusion front about a sphere), :class:`LayeredIndex`
(horizontal layers: mirages over a heated ground), :class:`SquareLinearIndex`
and :class:`HyperbolicIndex` (closed-form parabolas and circles), and
:class:`GridIndex` (samples on a grid, trilinear, with the exact gradient of
the interpolant, e.g. a concentration ``fieldray.poisson`` or
``fieldray.flow`` computed). Positions and lengths are in world units. The
phase functions of Section 2.2.1 and their importance sampling:
:func:`phase`, :func:`sample_phase`.

Photon mapping (Section 3.6): photons traced along curved paths through a
participating :class:`Medium` from a light (:class:`PointLight`,
:class:`Beam`, :class:`SpotLight`, :class:`AreaLight`,
:class:`ParallelLight`, or the medium's own emission, :class:`Glow`) by
:func:`trace_photons`, then gathered by curved view rays with basic radiance
(:func:`render`), steady or transient (a light's :class:`Pulse` or
:class:`Step` seen over time: light echoes), and progressively with
shrinking radii (:func:`render_progressive`). Surfaces (:class:`Plane`,
:class:`Sphere`, :class:`Box`, :class:`Mesh`) scatter by :class:`Diffuse`,
:class:`Mirror` and :class:`Dielectric` BSDFs. Scenes from TOML files
(:class:`Scene`, the shipped :func:`examples`), colours (:class:`RGB`) one
pass per channel, and the ``fieldray rrte`` command.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from . import _native
from ._checks import count, number, size2

#: The speed of light in vacuum, m/s (time of flight = optical length / c
#: with lengths in metres).
C = 299_792_458.0

METHODS = ("rk4", "euler", "snell")
#: Phase functions (Section 2.2.1): Henyey–Greenstein (anisotropy g),
#: Rayleigh, Mie-hazy and Mie-murky.
PHASES = ("hg", "rayleigh", "mie-hazy", "mie-murky")


class RGB(tuple):
    """A colour: red, green and blue values of a coefficient, an albedo, a
    reflectance or a light's power. A :class:`Scene` with colours renders
    one pass per channel (the same photons' paths where only albedos
    differ) and returns ``(..., 3)`` images."""

    def __new__(cls, r, g, b):
        return super().__new__(cls, (r, g, b))


def _no_colour(v, name: str):
    if isinstance(v, RGB):
        raise TypeError(f"{name}: an RGB colour renders through Scene.render (one pass per "
                        f"channel); here give one channel's value")
    return v


def _power(p) -> float:
    return float(number(_no_colour(p, "power"), "power", 0.0, lo_open=True))


def _phase_args(name: str, g: float):
    if name not in PHASES:
        raise ValueError(f"name: expected one of {', '.join(PHASES)}, got {name!r}")
    return name, float(number(g, "g", -1.0, 1.0))


def phase(name: str, cos, g: float = 0.0) -> np.ndarray:
    """The phase function ``name`` per steradian at ``cos`` (the cosine of
    the scattering angle, an array or a number): it integrates to 1 over the
    sphere."""
    c = np.asarray(cos, dtype=np.float32)
    out = np.asarray(_native.phase_eval(*_phase_args(name, g), np.ascontiguousarray(c.ravel())))
    return out.reshape(c.shape)


def sample_phase(name: str, u, g: float = 0.0) -> np.ndarray:
    """Cosines of scattering angles distributed as ``phase(name, ·, g)``,
    one per uniform number in ``u`` (importance sampling: the density of
    the result is the phase function itself)."""
    uu = np.asarray(u, dtype=np.float32)
    if np.any((uu < 0) | (uu >= 1)):
        raise ValueError("u: expected uniform numbers in [0, 1)")
    out = np.asarray(_native.phase_sample(*_phase_args(name, g),
                                          np.ascontiguousarray(uu.ravel())))
    return out.reshape(uu.shape)


def _vec(v, name: str) -> tuple:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 numbers, got {v!r}") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite numbers, got {v!r}")
    return tuple(float(c) for c in a)


class _Checked:
    """Checked when made, so that a bad value is an error at the line that
    gives it, not at the first trace: the class's own conversion for the
    core (``_check``) run once, for each colour channel in turn."""

    def __post_init__(self):
        import dataclasses

        rgb = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if isinstance(getattr(self, f.name), RGB)}
        if not rgb:
            self._check()
        for c in range(3 if rgb else 0):  # (each channel's copy checks itself)
            dataclasses.replace(self, **{k: v[c] for k, v in rgb.items()})

    def _check(self):
        self._native()


class IndexField(_Checked):
    """An index-of-refraction field: ``n(points)`` and ``gradient(points)``."""

    def _check(self):
        # (The core checks the parameters, as it would at the first trace.)
        _native.rrte_index(*self._native(), np.zeros((1, 3)))

    kind = ""

    def _native(self):
        """``(kind, params, grid)`` as the core reads them."""
        raise NotImplementedError

    def index(self, points) -> tuple[np.ndarray, np.ndarray]:
        """``(n, ∇n)`` at ``points`` (``(N, 3)`` or one point)."""
        p = np.asarray(points, dtype=np.float64)
        one = p.ndim == 1
        p = np.ascontiguousarray(p.reshape(-1, 3))
        n, g = _native.rrte_index(*self._native(), p)
        n, g = np.asarray(n), np.asarray(g)
        return (n[0], g[0]) if one else (n, g)


@dataclass(frozen=True)
class ConstantIndex(IndexField):
    """The same index everywhere: straight paths."""

    n: float = 1.0
    kind = "constant"

    def _native(self):
        return "constant", [number(self.n, "n")], None


@dataclass(frozen=True)
class LinearIndex(IndexField):
    """``n(x) = n0 + gradient · (x − origin)``: the constant-gradient medium
    with closed-form paths (the thesis's validation case, Section 3.7)."""

    n0: float
    gradient: tuple = (0.0, 0.0, 0.0)
    origin: tuple = (0.0, 0.0, 0.0)
    kind = "linear"

    def _native(self):
        return "linear", [number(self.n0, "n0"), *_vec(self.gradient, "gradient"),
                          *_vec(self.origin, "origin")], None


@dataclass(frozen=True)
class LuneburgLens(IndexField):
    """``n = sqrt(2 − (r/R)²)`` inside the sphere, 1 outside: parallel rays
    meet on the sphere's far side."""

    radius: float = 1.0
    center: tuple = (0.0, 0.0, 0.0)
    kind = "luneburg"

    def _native(self):
        return "luneburg", [*_vec(self.center, "center"), number(self.radius, "radius")], None


@dataclass(frozen=True)
class MaxwellFishEye(IndexField):
    """``n = n0 / (1 + (r/R)²)``: every path is a circle, and the paths from
    a point ``p`` (about the centre) meet again at ``−R² p / |p|²``."""

    radius: float = 1.0
    n0: float = 2.0
    center: tuple = (0.0, 0.0, 0.0)
    kind = "fisheye"

    def _native(self):
        return "fisheye", [*_vec(self.center, "center"), number(self.radius, "radius"),
                           number(self.n0, "n0")], None


@dataclass(frozen=True)
class ErfIndex(IndexField):
    """A diffusion front about a sphere: ``n_in`` inside radius ``r0``,
    ``n_out`` outside, an error-function transition of width ``width``
    (Fig. 3.9's profile)."""

    r0: float
    width: float
    n_in: float
    n_out: float
    center: tuple = (0.0, 0.0, 0.0)
    kind = "erf"

    def _native(self):
        return "erf", [*_vec(self.center, "center"), number(self.r0, "r0"),
                       number(self.width, "width"),
                       number(self.n_in, "n_in"), number(self.n_out, "n_out")], None


@dataclass(frozen=True)
class LayeredIndex(IndexField):
    """Horizontal layers: ``n = n_air + dn · exp(−h / scale)`` at height
    ``h`` above the ground plane (``ground`` along ``up``). Air over a
    heated road (``dn < 0``, a few 1e-5) bends grazing rays up: the
    inferior mirage of Fig. 3.1."""

    n_air: float = 1.000_29
    dn: float = -3e-5
    scale: float = 0.3
    ground: float = 0.0
    up: tuple = (0.0, 0.0, 1.0)
    kind = "layered"

    def _native(self):
        return "layered", [*_vec(self.up, "up"), number(self.ground, "ground"),
                           number(self.n_air, "n_air"),
                           number(self.dn, "dn"), number(self.scale, "scale")], None


@dataclass(frozen=True)
class SquareLinearIndex(IndexField):
    """``n² = n0² + k · (x − origin)``: n² varies linearly, and every path is
    a parabola (a closed form the tests check)."""

    n0: float
    k: tuple = (0.0, 0.0, 0.0)
    origin: tuple = (0.0, 0.0, 0.0)
    kind = "square-linear"

    def _native(self):
        return "square-linear", [number(self.n0, "n0"), *_vec(self.k, "k"),
                                 *_vec(self.origin, "origin")], None


@dataclass(frozen=True)
class HyperbolicIndex(IndexField):
    """``n = c / h`` at height ``h > 0`` above the plane ``ground`` along
    ``up`` (Poincaré's half-space): every path is a circle centred on that
    plane."""

    c: float = 1.0
    ground: float = 0.0
    up: tuple = (0.0, 0.0, 1.0)
    kind = "hyperbolic"

    def _native(self):
        return "hyperbolic", [*_vec(self.up, "up"), number(self.ground, "ground"),
                              number(self.c, "c")], None


class GridIndex(IndexField):
    """Indices sampled on a grid: ``values[z, y, x]`` (an array or a
    ``fieldray.Volume``, whose spacing and origin are used when not given)
    with sample ``[k, j, i]`` at ``origin + (i, j, k) * spacing``; trilinear
    in between. Beyond the samples: by default the boundary's values
    extended (a continuous field, as the ray equation assumes), else the
    index ``outside`` (a jump there is not refracted: the ray equation has
    no gradient at a jump; a :class:`Dielectric` surface there refracts
    it)."""

    kind = "grid"

    def __init__(self, values, spacing=None, origin=None, outside: float | None = None):
        from .volume import Volume

        if isinstance(values, Volume):
            spacing = values.spacing if spacing is None else spacing
            origin = values.origin if origin is None else origin
            values = values.array
        a = np.ascontiguousarray(values, dtype=np.float64)
        if a.ndim != 3 or min(a.shape) < 2:
            raise ValueError(f"values: expected a [z, y, x] grid of at least 2 samples per "
                             f"axis, got shape {a.shape}")
        self.values = a
        self.spacing = _vec((1.0, 1.0, 1.0) if spacing is None else spacing, "spacing")
        self.origin = _vec((0.0, 0.0, 0.0) if origin is None else origin, "origin")
        self.outside = None if outside is None else number(outside, "outside", 0.0,
                                                            lo_open=True)

    def _native(self):
        beyond = float("nan") if self.outside is None else self.outside
        return "grid", [*self.origin, *self.spacing, beyond], self.values


@dataclass
class Path:
    """A traced path: ``points`` and unit ``directions`` ``(N, 3)``, arc
    length ``s`` and optical path length ``optical`` (``∫ n ds``) per node."""

    points: np.ndarray
    directions: np.ndarray
    s: np.ndarray
    optical: np.ndarray

    @property
    def time_of_flight(self) -> np.ndarray:
        """Seconds to each node at the group velocity ``c / n`` (lengths in
        metres)."""
        return self.optical / C


def trace(medium: IndexField, origin, direction, length: float, step: float | None = None,
          method: str = "rk4", tolerance: float | None = None,
          max_nodes: int = 1_000_000) -> Path:
    """The light path from ``origin`` along ``direction`` (any length)
    through ``medium`` for an arc length ``length``: RK4 (``method``), Euler
    or piecewise Snell with steps of ``step`` (default ``length / 1000``);
    with ``tolerance`` (RK4) the step adapts so that each step's position
    error stays below it. At most ``max_nodes`` nodes."""
    if not isinstance(medium, IndexField):
        raise TypeError(f"medium: expected a fieldray.rrte index field, got "
                        f"{type(medium).__name__}")
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    length = number(length, "length", 0.0)
    step = length / 1000 if step is None else number(step, "step", 0.0, lo_open=True)
    if step <= 0:
        raise ValueError(f"step: expected a positive step, got {step}")
    pts, dirs, s, opl = _native.rrte_trace(
        *medium._native(), _vec(origin, "origin"), _vec(direction, "direction"), length,
        float(step), method, None if tolerance is None else float(tolerance), int(max_nodes))
    return Path(np.asarray(pts), np.asarray(dirs), np.asarray(s), np.asarray(opl))


# -- participating media and photon tracing (Section 3.6, first pass) -----------------------

def _coefficient(c, name: str, lo: float = 0.0):
    """A coefficient for the core: a number (``>= lo``), or ``(values,
    origin, spacing)`` of a grid (an array ``[z, y, x]`` with ``spacing``
    and ``origin``, or a ``fieldray.Volume``)."""
    from .volume import Volume

    _no_colour(c, name)
    if isinstance(c, Volume):
        return (np.ascontiguousarray(c.array, np.float64), _vec(c.origin, "origin"),
                _vec(c.spacing, "spacing"))
    if isinstance(c, tuple) and len(c) == 3:
        values, origin, spacing = c
        return (np.ascontiguousarray(values, np.float64), _vec(origin, f"{name} origin"),
                _vec(spacing, f"{name} spacing"))
    try:
        return float(number(c, name, lo, 1.0 if lo < 0 else None))
    except TypeError:
        raise TypeError(f"{name}: expected a number >= {lo:g}, a Volume or (values, origin, "
                        f"spacing), got {type(c).__name__}") from None


@dataclass
class Medium:
    """A participating medium in the box ``bounds = (lo, hi)``: its index of
    refraction (an :class:`IndexField`), absorption and scattering
    coefficients ``sigma_a``, ``sigma_s`` per world unit (numbers, or grids:
    a ``fieldray.Volume`` or ``(values[z, y, x], origin, spacing)``), and
    its phase function (``phase`` one of :data:`PHASES`, ``g`` the
    Henyey–Greenstein anisotropy: a number, or a grid for ``hg``).
    ``emission`` (a number or a grid) is the light the medium emits per unit
    length (``σa Le``): seen along view rays, and its photons sent by
    :class:`Glow`. Around the box is a clear medium of index ``outside``
    (air: 1.0): its faces refract and reflect (Fresnel, total internal
    reflection); inside, the index field bends the light."""

    index: IndexField
    sigma_a: object = 0.0
    sigma_s: object = 1.0
    phase: str = "hg"
    g: object = 0.0
    bounds: tuple = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    outside: float = 1.0
    emission: object = 0.0


@dataclass(frozen=True)
class PointLight(_Checked):
    """Isotropic emission of ``power`` from ``position``."""

    position: tuple = (0.0, 0.0, 0.0)
    power: float = 1.0

    def _native(self):
        return ("point", _vec(self.position, "position"), _power(self.power))


@dataclass(frozen=True)
class Beam(_Checked):
    """A laser beam: all photons from ``origin`` along ``direction``."""

    origin: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (1.0, 0.0, 0.0)
    power: float = 1.0

    def _native(self):
        return ("beam", _vec(self.origin, "origin"), _vec(self.direction, "direction"),
                _power(self.power))


@dataclass(frozen=True)
class SpotLight(_Checked):
    """From ``position``, uniformly within the cone of half-angle ``angle``
    degrees about ``direction``."""

    position: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, -1.0)
    angle: float = 20.0
    power: float = 1.0

    def _native(self):
        return ("spot", _vec(self.position, "position"), _vec(self.direction, "direction"),
                float(np.radians(number(self.angle, "angle", 0.0, 180.0, lo_open=True))),
                _power(self.power))


@dataclass(frozen=True)
class AreaLight(_Checked):
    """A Lambertian disc of ``radius`` about ``center`` facing ``normal``."""

    center: tuple = (0.0, 0.0, 0.0)
    normal: tuple = (0.0, 0.0, -1.0)
    radius: float = 0.5
    power: float = 1.0

    def _native(self):
        return ("area", _vec(self.center, "center"), _vec(self.normal, "normal"),
                float(self.radius), _power(self.power))


@dataclass(frozen=True)
class ParallelLight(_Checked):
    """Parallel light along ``direction`` through the disc of ``radius``
    about ``center`` (sunlight through an aperture)."""

    direction: tuple = (0.0, 0.0, -1.0)
    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0
    power: float = 1.0

    def _native(self):
        return ("parallel", _vec(self.center, "center"), _vec(self.direction, "direction"),
                float(self.radius), _power(self.power))


@dataclass(frozen=True)
class Glow:
    """The medium's own emission (``Medium.emission``) as a light: photons
    from where it glows, isotropic, of total power ``4π ∫ emission dV``."""

    def _native(self):
        return ("glow",)


LIGHTS = (PointLight, Beam, SpotLight, AreaLight, ParallelLight, Glow)


@dataclass
class Photons:
    """Stored photons (interactions with media and surfaces): ``positions``
    and the unit ``directions`` they travelled in ``(N, 3)``, ``flux``,
    optical path length ``optical`` from the light, ``bounce`` (scatterings
    before), ``medium`` (0 the box's medium, ``k + 1`` inside surface
    ``k``, −1 on a surface) and ``surface`` (the surface's index, −1 in a
    medium)."""

    positions: np.ndarray
    directions: np.ndarray
    flux: np.ndarray
    optical: np.ndarray
    bounce: np.ndarray
    medium: np.ndarray = None
    surface: np.ndarray = None

    @property
    def time_of_flight(self) -> np.ndarray:
        """Seconds from the light (lengths in metres)."""
        return self.optical / C


def _medium_args(medium: Medium, bounds=None):
    """The medium as the core reads it (checked): ``(kind, params, grid,
    sigma_a, sigma_s, phase, g, bounds, outside)``; ``bounds`` replaces the
    medium's own (an interior's are its shape's)."""
    if not isinstance(medium, Medium):
        raise TypeError(f"medium: expected a fieldray.rrte.Medium, got {type(medium).__name__}")
    if not isinstance(medium.index, IndexField):
        raise TypeError("medium.index: expected a fieldray.rrte index field")
    if medium.phase not in PHASES:
        raise ValueError(f"phase: expected one of {', '.join(PHASES)}, got {medium.phase!r}")
    lo, hi = (_vec(b, "bounds") for b in (medium.bounds if bounds is None else bounds))
    g = _coefficient(medium.g, "g", lo=-1.0)
    if isinstance(g, tuple) and medium.phase != "hg":
        raise ValueError(f"g: a grid of anisotropies needs phase 'hg', got {medium.phase!r}")
    phase = (medium.phase, 0.0, g) if isinstance(g, tuple) else (medium.phase, g, None)
    return (medium.index._native(), _coefficient(medium.sigma_a, "sigma_a"),
            _coefficient(medium.sigma_s, "sigma_s"), phase,
            _coefficient(medium.emission, "emission"), (lo, hi),
            float(number(medium.outside, "outside", 0.0, lo_open=True)))


# -- surfaces and their scattering -----------------------------------------------------------

@dataclass(frozen=True)
class Diffuse(_Checked):
    """Lambertian reflection of ``albedo`` (opaque)."""

    albedo: float = 0.8

    def _check(self):
        self._native(None)

    def _native(self, _):
        return ("diffuse", float(number(_no_colour(self.albedo, "albedo"), "albedo", 0.0,
                                        1.0))), None


@dataclass(frozen=True)
class Mirror(_Checked):
    """A perfect mirror reflecting ``reflectance`` of the light (opaque)."""

    reflectance: float = 1.0

    def _check(self):
        self._native(None)

    def _native(self, _):
        return ("mirror", float(number(_no_colour(self.reflectance, "reflectance"),
                                       "reflectance", 0.0, 1.0))), None


@dataclass(frozen=True)
class Dielectric(_Checked):
    """A refracting interface around a closed shape's interior: ``inside``
    is the interior's index (clear glass: a number) or a :class:`Medium`
    (a scattering, continuously refracting interior; its ``bounds`` are the
    shape's). Fresnel's equations with the local indices on both sides,
    smooth (``roughness = 0``) or rough (GGX's α)."""

    inside: object = 1.5
    roughness: float = 0.0

    def _check(self):
        """``(inside, roughness)``, checked: a Medium or a positive index."""
        inside = self.inside if isinstance(self.inside, Medium) else \
            number(self.inside, "inside", 0.0, lo_open=True)
        return inside, number(self.roughness, "roughness", 0.0, 1.0)

    def _native(self, bounds):
        inside, roughness = self._check()
        if not isinstance(inside, Medium):
            inside = Medium(ConstantIndex(inside), sigma_a=0.0, sigma_s=0.0)
        return ("dielectric", roughness), _medium_args(inside, bounds)


BSDFS = (Diffuse, Mirror, Dielectric)


class Surface(_Checked):
    """A shape with a BSDF (:class:`Diffuse`, :class:`Mirror`,
    :class:`Dielectric`)."""

    def _shape(self):
        raise NotImplementedError

    def _checked_bsdf(self):
        if not isinstance(self.bsdf, BSDFS):
            raise TypeError(f"bsdf: expected one of {', '.join(c.__name__ for c in BSDFS)}, "
                            f"got {type(self.bsdf).__name__}")
        return self.bsdf

    def _check(self):
        self._checked_bsdf()
        self._shape()

    def _bounds(self):
        return ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))

    def _native(self):
        # (A Mesh's bsdf is not frozen: checked again here.)
        bsdf, inside = self._checked_bsdf()._native(self._bounds())
        return self._shape(), bsdf, inside


@dataclass(frozen=True)
class Plane(Surface):
    """The infinite plane through ``point`` facing ``normal`` (a floor)."""

    point: tuple = (0.0, 0.0, 0.0)
    normal: tuple = (0.0, 0.0, 1.0)
    bsdf: object = Diffuse()

    def _shape(self):
        return ("plane", _vec(self.point, "point"), _vec(self.normal, "normal"))


@dataclass(frozen=True)
class Sphere(Surface):
    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 1.0
    bsdf: object = Diffuse()

    def _shape(self):
        return ("sphere", _vec(self.center, "center"),
                float(number(self.radius, "radius", 0.0, lo_open=True)))

    def _bounds(self):
        c, r = np.asarray(_vec(self.center, "center")), float(self.radius)
        return tuple(c - r), tuple(c + r)


@dataclass(frozen=True)
class Box(Surface):
    """An axis-aligned box from corner ``lo`` to ``hi``."""

    lo: tuple = (-0.5, -0.5, -0.5)
    hi: tuple = (0.5, 0.5, 0.5)
    bsdf: object = Diffuse()

    def _shape(self):
        return ("box", _vec(self.lo, "lo"), _vec(self.hi, "hi"))

    def _bounds(self):
        return _vec(self.lo, "lo"), _vec(self.hi, "hi")


class Mesh(Surface):
    """A triangle mesh: ``vertices (N, 3)`` and ``faces (M, 3)`` (vertex
    indices, counter-clockwise seen from outside). :meth:`load` reads OBJ,
    PLY, STL and the other formats of ``trimesh``. A dielectric needs a
    closed (watertight) mesh."""

    def __init__(self, vertices, faces, bsdf=Diffuse()):
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
            raise ValueError(f"vertices: expected (N, 3) with N >= 3, got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"faces: expected (M, 3) triangles, got shape {f.shape}")
        if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"faces: expected vertex indices in [0, {len(v)})")
        self.vertices, self.faces = v, np.ascontiguousarray(f, dtype=np.uint32)
        self.bsdf = bsdf

    @classmethod
    def load(cls, path, bsdf=Diffuse(), scale: float = 1.0, translate=(0.0, 0.0, 0.0)) -> Mesh:
        """Read a mesh file (``.obj``, ``.ply``, ``.stl``, ...), scaled by
        ``scale`` and moved by ``translate``; a dielectric mesh must be
        watertight."""
        import trimesh

        from .io import FormatError

        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(f"path: no mesh file {path!r}")
        try:
            m = trimesh.load(path, force="mesh", process=True)
        except Exception as e:  # trimesh raises many kinds
            raise FormatError(f"{path}: not a readable mesh ({e})") from None
        if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
            raise FormatError(f"{path}: no triangles in the file")
        if isinstance(bsdf, Dielectric) and not m.is_watertight:
            raise ValueError(f"{path}: a dielectric needs a closed (watertight) mesh")
        v = np.asarray(m.vertices, np.float64) * float(number(scale, "scale", 0.0,
                                                               lo_open=True))
        return cls(v + np.asarray(_vec(translate, "translate")), m.faces, bsdf)

    def _shape(self):
        return ("mesh", self.vertices, self.faces)

    def _bounds(self):
        return tuple(self.vertices.min(0)), tuple(self.vertices.max(0))


def _scene_args(medium: Medium, surfaces, method: str = "rk4"):
    """``(medium, [surface, ...], method)`` as the core reads them."""
    surfaces = list(surfaces or ())
    for i, s in enumerate(surfaces):
        if not isinstance(s, Surface):
            raise TypeError(f"surfaces[{i}]: expected a Plane, Sphere, Box or Mesh, got "
                            f"{type(s).__name__}")
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    return _medium_args(medium), [s._native() for s in surfaces], method


def trace_photons(medium: Medium, light, photons: int = 100_000, step: float | None = None,
                  max_bounces: int = 64, seed: int = 0, threads: int | None = None,
                  surfaces=(), method: str = "rk4", majorant: str = "auto") -> Photons:
    """Trace ``photons`` photon paths from ``light`` (:class:`PointLight`,
    :class:`Beam`, :class:`SpotLight`, :class:`AreaLight` or
    :class:`ParallelLight`) through ``medium``: curved by the index (RK4 steps of
    ``step``, default 1/200 of the box's diagonal), interacting where delta
    tracking against the largest ``σt`` says so, scattering by the phase
    function or absorbed by Russian roulette, at most ``max_bounces``
    scatterings. The same photons for any number of threads (one random
    stream per photon from ``seed``). ``threads``: worker threads
    (default: ``FIELDRAY_THREADS`` or all cores). ``surfaces``: planes,
    spheres, boxes and meshes with their BSDFs; photons are stored on the
    diffuse and rough ones too (``Photons.surface``), reflected or
    refracted by Fresnel's share at smooth dielectrics and the box's
    faces. ``method``: how curved steps are integrated (``rk4``; ``euler``
    or ``snell``, the approximations the thesis compares, Fig. 3.8).
    ``majorant``: delta tracking's bound of σt, ``global`` (one per medium),
    ``grid`` (16³ local bounds, stepped cell by cell) or ``auto`` (the
    cheaper for each medium: the grid where the medium is far denser in
    places than elsewhere)."""
    args = _scene_args(medium, surfaces, method)
    if not isinstance(light, LIGHTS):
        raise TypeError(f"light: expected one of {', '.join(c.__name__ for c in LIGHTS)}, got "
                        f"{type(light).__name__}")
    if step is None:
        step = _diagonal(medium) / 200
    pos, dirs, flux, opl, bounce, media, surf = _native.rrte_photons(
        args, light._native(), count(photons, "photons", 1),
        float(number(step, "step", 0.0, lo_open=True)),
        count(max_bounces, "max_bounces", 0), count(seed, "seed", 0), _threads(threads), majorant)
    return Photons(np.asarray(pos), np.asarray(dirs), np.asarray(flux), np.asarray(opl),
                   np.asarray(bounce), np.asarray(media), np.asarray(surf))


def _threads(threads):
    return None if threads is None else count(threads, "threads", 1)


def _diagonal(medium: Medium) -> float:
    lo, hi = (np.asarray(_vec(b, "bounds")) for b in medium.bounds)
    return float(np.linalg.norm(hi - lo))


@dataclass(frozen=True)
class Pulse:
    """A light on from ``start`` for ``duration`` seconds."""

    start: float = 0.0
    duration: float = 1e-9

    def _native(self):
        return ("pulse", float(self.start) * C, float(number(self.duration, "duration", 0.0,
                                                                lo_open=True)) * C)


@dataclass(frozen=True)
class Step:
    """A light switched on at ``start`` seconds."""

    start: float = 0.0

    def _native(self):
        return ("step", float(self.start) * C, 0.0)


def render(medium: Medium, photons: Photons, eye, target, up=(0.0, 0.0, 1.0),
           fov: float = 40.0, size=(256, 256), radius: float | None = None,
           step: float | None = None, basic: bool = True, times=None,
           emission=None, threads: int | None = None, surfaces=(),
           symmetric_btdf: bool = False, max_depth: int = 8,
           method: str = "rk4") -> np.ndarray:
    """The in-scattered radiance ``photons`` estimate, seen from a pinhole
    camera at ``eye`` looking at ``target`` (vertical field of view ``fov``
    degrees, ``size = (width, height)``): a float32 ``(height, width)``
    image, row 0 at the top.

    View rays are curved beams (RK4 steps of ``step``, default 1/400 of the
    box's diagonal) with transmittance by Simpson's rule; each gathers the
    photons within ``radius`` (default 1/50 of the diagonal) of it.
    ``basic=True`` gathers basic radiance ``L/n²`` (Eqs. 3.34/3.35), the
    quantity a curved path conserves, and multiplies by ``n²`` at the eye;
    ``basic=False`` is the standard estimate, for comparison.

    ``surfaces`` (those the photons were traced with): view rays reflect
    off mirrors, split into Fresnel's reflected and refracted parts at
    smooth dielectrics (at most ``max_depth`` times), and end on diffuse
    and rough surfaces with the density estimate of the photons there.
    Across a refracting surface radiance scales by ``n²`` (the
    non-symmetric BTDF); ``symmetric_btdf=True`` uses the incorrect
    symmetric one instead, for the thesis's comparisons (Figs. 3.9/3.10).
    ``method`` integrates the view rays' curved steps (as for
    :func:`trace_photons`).

    Transient rendering (Eq. 3.36): ``times`` (seconds at the camera, lengths
    in metres) gives one image per time, ``(len(times), height, width)``:
    each photon's light is the light's ``emission`` (:class:`Pulse` or
    :class:`Step`; ``None``: always on) when it left the light, the camera
    time less the time of flight light → photon → eye (the medium is
    quasi-static: one photon map serves every time)."""
    args = _scene_args(medium, surfaces, method)
    if not isinstance(photons, Photons):
        raise TypeError(f"photons: expected fieldray.rrte.Photons, got {type(photons).__name__}")
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"size: expected (width, height), got {size!r}") from None
    diag = _diagonal(medium)
    radius = diag / 50 if radius is None else number(radius, "radius", 0.0, lo_open=True)
    step = diag / 400 if step is None else number(step, "step", 0.0, lo_open=True)
    eye = _vec(eye, "eye")
    # Long enough to reach the box and cross it.
    reach = float(np.linalg.norm(np.subtract(eye, _vec(target, "target")))) + 4 * diag
    if emission is not None and not isinstance(emission, (Pulse, Step)):
        raise TypeError(f"emission: expected a Pulse or a Step, got {type(emission).__name__}")
    if times is not None:
        times = np.asarray(times, np.float64).ravel()
        if times.size == 0 or not np.all(np.isfinite(times)):
            raise ValueError("times: expected finite camera times in seconds")
        times = (times * C).tolist()
    n = len(photons.flux)
    media = (np.zeros(n, np.int32) if photons.medium is None else
             np.ascontiguousarray(photons.medium, np.int32))
    surf = (np.full(n, -1, np.int32) if photons.surface is None else
            np.ascontiguousarray(photons.surface, np.int32))
    img = _native.rrte_render(
        args, np.ascontiguousarray(photons.positions, np.float64),
        np.ascontiguousarray(photons.directions, np.float64),
        np.ascontiguousarray(photons.flux, np.float64),
        np.ascontiguousarray(photons.optical, np.float64), media, surf,
        (eye, _vec(target, "target"), _vec(up, "up"), float(number(fov, "fov"))), (w, h),
        float(radius), float(step), reach, bool(basic), bool(symmetric_btdf),
        count(max_depth, "max_depth", 0), times,
        None if emission is None else emission._native(), _threads(threads))
    return np.asarray(img)


def render_progressive(medium: Medium, light, passes: int = 8, photons: int = 100_000,
                       radius: float | None = None, alpha: float = 2.0 / 3.0,
                       max_bounces: int = 64, seed: int = 0, callback=None, surfaces=(),
                       **view) -> tuple[np.ndarray, list]:
    """Progressive photon mapping: ``passes`` independent photon maps of
    ``photons`` each, gathered with radii that shrink as ``r²_{k+1} = r²_k
    (k + α)/(k + 1)`` (Knaus and Zwicker's schedule for a kernel over a
    beam's 2D cross-section), their images averaged. Both the kernel's
    bias and the noise go to zero as the passes grow, so the estimate
    converges to the solution of the RRTE (the thesis's open point, photon
    mapping being biased for any fixed radius). ``view``: the keyword
    arguments of :func:`render` (``eye``, ``target``, ``size``, ``times``,
    …). ``callback(k, image)`` after each pass (the average so far) may
    return False to stop. Returns ``(image, radii)``."""
    passes = count(passes, "passes", 1)
    alpha = float(number(alpha, "alpha", 0.0, 1.0, lo_open=True))
    r2 = (_diagonal(medium) / 50 if radius is None else
          float(number(radius, "radius", 0.0, lo_open=True))) ** 2
    total, radii = None, []
    for k in range(1, passes + 1):
        ph = trace_photons(medium, light, photons=photons, max_bounces=max_bounces,
                           seed=int(seed) * 1_000_003 + k, threads=view.get("threads"),
                           surfaces=surfaces, method=view.get("method", "rk4"))
        img = render(medium, ph, radius=float(np.sqrt(r2)), surfaces=surfaces, **view)
        total = img.astype(np.float64) if total is None else total + img
        radii.append(float(np.sqrt(r2)))
        r2 *= (k + alpha) / (k + 1)
        if callback is not None and callback(k, (total / k).astype(np.float32)) is False:
            break
    return (total / len(radii)).astype(np.float32), radii


# -- scenes: a medium, a light, a camera and the render's settings, from a file ----------------

def examples() -> list:
    """The names of the shipped example scenes (``fieldray rrte --example
    NAME``): TOML files, and scenes built from fields fieldray computes."""
    from importlib import resources

    d = resources.files("fieldray") / "data" / "scenes"
    return sorted([p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml")] +
                  list(_built()))


def _build(make, kw: dict, where: str, given=(), also=("kind",)):
    """``make(**kw)`` for a scene file's table ``where``: a key ``make``
    does not take, or one it needs and the table lacks, is a ValueError
    that names the table and the keys it takes (not Python's TypeError
    about a constructor), and so is a bad value (``where: radius: ...``).
    ``given``: the keys the loader supplies itself; ``also``: the table's
    keys the loader reads first."""
    import inspect

    params = [p for p in inspect.signature(make).parameters.values()
              if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    names = [p.name for p in params if p.name not in given] + list(also)
    unknown = [k for k in kw if k not in names and k not in given]
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r}; expected one of "
                         f"{', '.join(names)}")
    lacking = [p.name for p in params if p.default is p.empty and p.name not in kw]
    if lacking:
        raise ValueError(f"{where}: lacks {lacking[0]!r} (keys: {', '.join(names)})")
    try:  # (a scene file's lists are the classes' tuples)
        return make(**{k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()})
    except (TypeError, ValueError) as e:
        raise type(e)(f"{where}: {e}") from None


def _keys(table: dict, where: str, allowed, what: str = "key") -> dict:
    """``table`` (a dict), checked to hold only ``allowed`` keys (or
    tables: ``what``)."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: expected a table, got {table!r}")
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ValueError(f"{where}: unknown {what} {unknown[0]!r}; expected one of "
                         f"{', '.join(allowed)}")
    return table


def _surface_of(sd: dict, base: str, medium_of) -> Surface:
    """A ``[[surface]]`` table: ``kind`` (plane, sphere, box, mesh with
    ``file`` relative to the scene), the shape's keys, and ``bsdf = { kind =
    "diffuse" | "mirror" | "dielectric", ... }`` (a dielectric's ``inside``
    a number or a medium table)."""
    kind = sd.pop("kind", None)
    b = dict(sd.pop("bsdf", {"kind": "diffuse"}))
    bkind = b.pop("kind", "diffuse")
    for k in ("albedo", "reflectance"):
        if _is_rgb(b.get(k)):
            b[k] = RGB(*b[k])
    if bkind == "dielectric" and isinstance(b.get("inside"), dict):
        b["inside"] = medium_of(b["inside"], "surface.bsdf.inside")
    kinds = {"diffuse": Diffuse, "mirror": Mirror, "dielectric": Dielectric}
    if bkind not in kinds:
        raise ValueError(f"surface.bsdf.kind: expected one of {', '.join(kinds)}, got {bkind!r}")
    bsdf = _build(kinds[bkind], b, f"surface.bsdf ({bkind})")
    if kind == "mesh":
        if "file" not in sd:
            raise ValueError("surface (mesh): lacks 'file' (keys: file, scale, translate)")
        path = os.path.join(base, sd.pop("file"))
        return _build(lambda scale=1.0, translate=(0.0, 0.0, 0.0): Mesh.load(
            path, bsdf=bsdf, scale=scale, translate=translate), sd, "surface (mesh)",
            also=("kind", "file", "bsdf"))
    shapes = {"plane": Plane, "sphere": Sphere, "box": Box}
    if kind not in shapes:
        raise ValueError(f"surface.kind: expected one of plane, sphere, box, mesh, got {kind!r}")
    return _build(shapes[kind], {**sd, "bsdf": bsdf}, f"surface ({kind})", given=("bsdf",),
                  also=("kind", "bsdf"))


def _is_rgb(v) -> bool:
    """A list of three numbers, as a scene file writes a colour."""
    return (isinstance(v, list) and len(v) == 3 and
            all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))


def _channel(obj, c):
    """``obj`` (a scene, medium, light, surface, BSDF) with each RGB value
    replaced by its component ``c``; with ``c=None``, True if it holds any
    RGB value (else the object)."""
    import copy
    import dataclasses

    found = []

    def pick(v):
        if isinstance(v, RGB):
            found.append(True)
            return v if c is None else float(v[c])
        if isinstance(v, (Medium, Dielectric, Diffuse, Mirror, Surface, *LIGHTS)):
            return walk(v)
        return v

    def walk(o):
        if dataclasses.is_dataclass(o):
            names = [f.name for f in dataclasses.fields(o)]
            return dataclasses.replace(o, **{k: pick(getattr(o, k)) for k in names
                                             if k in _COLOUR_FIELDS})
        o = copy.copy(o)  # (a Mesh)
        o.bsdf = pick(o.bsdf)
        return o

    out = dataclasses.replace(obj, medium=pick(obj.medium), light=pick(obj.light),
                              surfaces=[pick(s) for s in obj.surfaces])
    return bool(found) if c is None else out


#: The fields that may hold colours, and those that lead to them.
_COLOUR_FIELDS = {"sigma_a", "sigma_s", "emission", "albedo", "reflectance", "power", "bsdf",
                  "inside"}


def _built() -> dict:
    """Example scenes built by code (their fields computed when asked for)."""
    from . import rrte_examples as E

    return {"mixing-cup": E.mixing_cup, "cocktail": E.cocktail, "nebula-echo": E.nebula_echo}


_INDEX = {"constant": ConstantIndex, "linear": LinearIndex, "luneburg": LuneburgLens,
          "fisheye": MaxwellFishEye, "erf": ErfIndex, "layered": LayeredIndex,
          "square-linear": SquareLinearIndex, "hyperbolic": HyperbolicIndex}


@dataclass
class Scene:
    """Everything a render needs: ``medium``, ``light``, the camera
    (``eye``, ``target``, ``up``, ``fov``, ``size``), ``surfaces`` and the
    render's settings (``photons``, ``passes``, ``radius``, ``max_bounces``,
    ``basic``, ``symmetric_btdf``, ``method``, ``times``, ``emission``,
    ``seed``)."""

    medium: Medium
    light: object
    eye: tuple = (0.0, -5.0, 0.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 0.0, 1.0)
    fov: float = 40.0
    size: tuple = (256, 256)
    photons: int = 100_000
    passes: int = 1
    radius: float | None = None
    max_bounces: int = 64
    basic: bool = True
    times: object = None
    emission: object = None
    seed: int = 0
    threads: int | None = None
    surfaces: list = field(default_factory=list)
    symmetric_btdf: bool = False
    max_depth: int = 8
    method: str = "rk4"

    @classmethod
    def load(cls, path) -> Scene:
        """A scene from a TOML (or JSON) file: tables ``[medium]``,
        ``[light]``, ``[camera]``, ``[render]`` (see the shipped examples,
        :func:`examples`); grid fields name a volume file (``file =``,
        relative to the scene), read with ``fieldray.load``."""
        import json

        from .io import FormatError

        path = os.fspath(path)
        if path.lower().endswith(".json"):
            loads, errors = json.load, (json.JSONDecodeError, UnicodeDecodeError)
        else:
            try:
                import tomllib
            except ImportError:  # Python 3.10
                try:
                    import tomli as tomllib
                except ImportError:
                    raise ImportError("TOML scenes need Python 3.11 or `pip install tomli` "
                                      "(JSON scenes need neither)") from None
            loads, errors = tomllib.load, (tomllib.TOMLDecodeError, UnicodeDecodeError)
        try:
            with open(path, "rb") as f:
                d = loads(f)
        except errors as e:
            raise FormatError(f"{path}: not a readable scene ({e})") from None
        try:
            return cls._from_dict(d, os.path.dirname(os.path.abspath(path)))
        except KeyError as e:
            raise ValueError(f"{path}: the scene lacks {e.args[0]!r}") from None

    @classmethod
    def example(cls, name: str) -> Scene:
        """A shipped example scene by name (:func:`examples`)."""
        from importlib import resources

        if name not in examples():
            raise ValueError(f"example: expected one of {', '.join(examples())}, got {name!r}")
        built = _built()
        if name in built:
            return built[name]()
        with resources.as_file(resources.files("fieldray") / "data" / "scenes" /
                               f"{name}.toml") as p:
            return cls.load(p)

    @classmethod
    def _from_dict(cls, d: dict, base: str) -> Scene:
        import dataclasses
        import functools

        from . import io

        def grid_of(spec, what):
            if _is_rgb(spec):
                return RGB(*spec)
            if isinstance(spec, dict):
                if "file" not in spec:
                    raise ValueError(f"{what}: expected a number or {{ file = ... }}")
                return io.load(os.path.join(base, spec["file"]))
            return spec

        def medium_of(m, where, bounds=None):
            _keys(m, where, ("index", "sigma_a", "sigma_s", "phase", "g", "emission",
                             "outside") + (() if bounds else ("bounds",)))
            ix = m.get("index", 1.0)
            # (A number: a constant index.)
            if isinstance(ix, (int, float)) and not isinstance(ix, bool):
                ix = {"kind": "constant", "n": ix}
            if not isinstance(ix, dict):
                raise ValueError(f"{where}.index: expected a number or a table, got {ix!r}")
            ix = dict(ix)  # (its keys are checked by kind below)
            kind = ix.pop("kind", "constant")
            if kind == "grid":
                if "file" not in ix:
                    raise ValueError(f"{where}.index (grid): lacks 'file'")
                vol = io.load(os.path.join(base, ix.pop("file")))
                index = _build(functools.partial(GridIndex, vol), ix, f"{where}.index (grid)",
                               also=("kind", "file"))
            elif kind in _INDEX:
                index = _build(_INDEX[kind], ix, f"{where}.index ({kind})")
            else:
                raise ValueError(f"{where}.index.kind: expected one of "
                                 f"{', '.join([*_INDEX, 'grid'])}, got {kind!r}")
            return Medium(index, sigma_a=grid_of(m.get("sigma_a", 0.0), "sigma_a"),
                          sigma_s=grid_of(m.get("sigma_s", 1.0), "sigma_s"),
                          phase=m.get("phase", "hg"), g=grid_of(m.get("g", 0.0), "g"),
                          emission=grid_of(m.get("emission", 0.0), "emission"),
                          bounds=tuple(tuple(b) for b in (bounds or m["bounds"])),
                          outside=m.get("outside", 1.0))

        _keys(d, "scene", ("medium", "light", "camera", "render", "surface"), what="table")
        medium = medium_of(d["medium"], "medium")
        surfaces = [_surface_of(dict(sd), base, lambda m, w: medium_of(
            m, w, ((0, 0, 0), (1, 1, 1)))) for sd in d.get("surface", [])]
        li = dict(d["light"])
        if _is_rgb(li.get("power")):
            li["power"] = RGB(*li["power"])
        emission = li.pop("emission", None)
        lkind = li.pop("kind", "point")
        kinds = {"point": PointLight, "beam": Beam, "spot": SpotLight, "area": AreaLight,
                 "parallel": ParallelLight, "glow": Glow}
        if lkind not in kinds:
            raise ValueError(f"light.kind: expected one of {', '.join(kinds)}, got {lkind!r}")
        light = _build(kinds[lkind], li, f"light ({lkind})", also=("kind", "emission"))
        if emission is not None:
            e = dict(emission)
            ekind = e.pop("kind", "pulse")
            if ekind not in ("pulse", "step"):
                raise ValueError(f"light.emission.kind: expected pulse or step, got {ekind!r}")
            emission = _build(Pulse if ekind == "pulse" else Step, e,
                              f"light.emission ({ekind})")
        cam_keys = ("eye", "target", "up", "fov", "size")
        cam = dict(_keys(d.get("camera", {}), "camera", cam_keys))
        if "size" in cam:
            cam["size"] = size2(cam["size"], "camera.size")
        render_keys = [f.name for f in dataclasses.fields(cls)
                       if f.name not in ("medium", "light", "surfaces", "emission", "times",
                                         *cam_keys)]
        r = dict(_keys(d.get("render", {}), "render", (*render_keys, "time")))
        times = r.pop("time", None)
        if times is not None:
            t0, t1, n = times
            times = np.linspace(float(t0), float(t1), int(n))
        return cls(medium, light, emission=emission, times=times, surfaces=surfaces,
                   **{k: tuple(v) if isinstance(v, list) else v for k, v in cam.items()}, **r)

    def colour(self) -> bool:
        """Whether any of the scene's values is an :class:`RGB` colour."""
        return _channel(self, None) is True

    def channel(self, c: int) -> Scene:
        """The scene of one colour channel (``c`` 0, 1, 2): each RGB value
        replaced by its ``c``-th component."""
        return _channel(self, int(c))

    def render(self, callback=None) -> np.ndarray:
        """Trace and gather: ``(h, w)`` (or ``(times, h, w)``) float32, with
        colours ``(..., 3)`` (one pass per channel). ``callback(pass,
        image)`` after each pass (progressive radii when ``passes > 1``);
        returning False stops."""
        if self.colour():
            done = []

            def one(k, image):  # the channels' passes in turn, each shown in full colour
                if callback is None:
                    return None
                rest = [np.zeros_like(image)] * (2 - len(done))
                return callback(len(done) * self.passes + k,
                                np.stack([*done, image, *rest], axis=-1))

            for c in range(3):
                done.append(self.channel(c)._render(one))
            return np.stack(done, axis=-1)
        return self._render(callback)

    def _render(self, callback=None) -> np.ndarray:
        view = dict(eye=self.eye, target=self.target, up=self.up, fov=self.fov, size=self.size,
                    times=self.times, emission=self.emission, basic=self.basic,
                    threads=self.threads, symmetric_btdf=self.symmetric_btdf,
                    max_depth=self.max_depth, method=self.method)
        img, _ = render_progressive(self.medium, self.light, passes=self.passes,
                                    photons=self.photons, radius=self.radius,
                                    max_bounces=self.max_bounces, seed=self.seed,
                                    callback=callback, surfaces=self.surfaces, **view)
        return img

