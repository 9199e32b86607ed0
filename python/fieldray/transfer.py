"""Transfer functions: piecewise-linear colour and extinction over the scalar
range (thesis ch. 2.3.2). Extinction is sigma_t per world unit; per-sample
opacity is derived from it and the actual step, so images do not change with
the sampling rate.

A transfer function may also hold interval volumes and isosurfaces (thesis
ch. 5) for the ``interval`` model: their opacity lives in normalized interval
space, independent of how thick they are in the volume."""

from __future__ import annotations

import json
import math
import os
from importlib import resources

import numpy as np

from ._checks import number

_PRESET_PACKAGE = "fieldray.presets"


class TransferFunction:
    """Control points ``(scalar, r, g, b, sigma_t)`` in linear RGB.

    With ``normalized=True`` (all presets) the scalar axis is ``[0, 1]`` over a
    window of a volume's values and ``sigma_t`` is optical depth per volume
    extent (its largest side); :meth:`resolve` turns it into data units for a
    volume. The ``window``: ``"full"`` (the default: minimum to maximum),
    ``"robust"`` (:attr:`fieldray.Volume.robust_range`, the 0.1th to 99.9th
    percentile, so that a few outlying voxels, as in reconstructed models or
    scans with metal, do not squeeze the data into a corner of the preset;
    ``fieldray render`` uses it) or ``(lo, hi)`` in data units.
    """

    def __init__(self, points, *, normalized: bool = False, name: str | None = None,
                 intervals=(), window="full"):
        pts = _as_points(points)
        self._points = pts
        self._points.flags.writeable = False
        self.normalized = bool(normalized)
        self.name = name
        self.window = _window(window)
        self._intervals = []
        for lo, hi, r, g, b, opacity in intervals:  # as the intervals property gives them
            self._add(lo, hi, (r, g, b), opacity)

    # --- interval volumes and isosurfaces (ch. 5) -----------------------------------------
    def add_interval(self, lo: float, hi: float, color, extinction: float) -> TransferFunction:
        """An interval volume ``[lo, hi]`` with linear RGB ``color`` and
        extinction ``σ_t,n`` in normalized interval space: a ray that crosses
        the whole range gets opacity ``1 − exp(−extinction)`` however thick
        the interval is in the volume (Eq. 5.10); a partial traversal over the
        fraction ``d_n`` of the range gets ``d_n`` of it (Eq. 5.14). DVR is off
        inside. Returns ``self``."""
        lo, hi = number(lo, "lo"), number(hi, "hi")
        if not lo < hi:
            raise ValueError(f"hi: expected a value above lo = {lo}, got {hi} "
                             f"(use add_isosurface for a single value)")
        ext = number(extinction, "extinction", 0.0)
        return self._add(lo, hi, color, 1.0 - math.exp(-ext))

    def add_isosurface(self, value: float, color, opacity: float) -> TransferFunction:
        """A sharp isosurface at ``value`` with linear RGB ``color`` and
        ``opacity`` (in ``[0, 1]``), the same wherever and however steeply a
        ray crosses it. Returns ``self``."""
        v = number(value, "value")
        return self._add(v, v, color, number(opacity, "opacity", 0.0, 1.0))

    def _add(self, lo, hi, color, opacity) -> TransferFunction:
        try:
            rgb = tuple(float(c) for c in color)
        except TypeError:
            raise TypeError(f"color: expected (r, g, b), got {color!r}") from None
        if len(rgb) != 3 or not all(math.isfinite(c) and c >= 0 for c in rgb):
            raise ValueError(f"color: expected three finite values >= 0, got {color!r}")
        lo, hi, opacity = float(lo), float(hi), float(opacity)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi and 0 <= opacity <= 1):
            raise ValueError(f"interval: expected finite lo <= hi and opacity in [0, 1], "
                             f"got ({lo}, {hi}, {opacity})")
        for a, b, *_ in self._intervals:
            if not (hi < a or lo > b):
                raise ValueError(f"interval: [{lo}, {hi}] overlaps [{a}, {b}]; intervals and "
                                 f"isosurfaces must be disjoint")
        self._intervals.append((lo, hi, *rgb, opacity))
        self._intervals.sort()
        return self

    @property
    def intervals(self) -> list:
        """``[(lo, hi, r, g, b, opacity), ...]``: interval volumes, and
        isosurfaces where ``lo == hi``; ``opacity`` is a full traversal's."""
        return list(self._intervals)

    @classmethod
    def from_points(cls, points, *, normalized: bool = False, name: str | None = None):
        """From ``[(scalar, r, g, b, sigma_t), ...]`` sorted by scalar."""
        return cls(points, normalized=normalized, name=name)

    @classmethod
    def from_opacity_points(cls, points, *, unit_length: float = 1.0,
                            normalized: bool = False, name: str | None = None):
        """From ``[(scalar, r, g, b, opacity), ...]`` where ``opacity`` is the
        opacity of a slab ``unit_length`` thick (VTK's scalar opacity unit
        distance): ``sigma_t = -ln(1 - opacity) / unit_length``."""
        pts = np.array(_as_points(points, what="opacity"))
        if not (np.all(pts[:, 4] >= 0) and np.all(pts[:, 4] < 1)):
            raise ValueError("points: expected opacities in [0, 1)")
        if not (math.isfinite(unit_length) and unit_length > 0):
            raise ValueError(f"unit_length: expected a positive length, got {unit_length}")
        pts[:, 4] = -np.log1p(-pts[:, 4]) / unit_length
        return cls(pts, normalized=normalized, name=name)

    @property
    def points(self) -> np.ndarray:
        """``(n, 5)`` array of ``(scalar, r, g, b, sigma_t)``."""
        return self._points

    @property
    def domain(self) -> tuple[float, float]:
        return float(self._points[0, 0]), float(self._points[-1, 0])

    def with_window(self, window) -> TransferFunction:
        """A copy spanning ``window`` (see the class) of the volume's values."""
        return TransferFunction(self._points, normalized=self.normalized, name=self.name,
                                intervals=self._intervals, window=window)

    def window_of(self, volume) -> tuple[float, float]:
        """The data values that 0 and 1 of the normalized axis stand for."""
        if self.window == "full":
            return volume.range
        if self.window == "robust":
            return volume.robust_range
        return self.window

    def resolve(self, volume) -> TransferFunction:
        """This transfer function in the data units of ``volume``."""
        if not self.normalized:
            return self
        lo, hi = self.window_of(volume)
        if hi <= lo:
            hi = lo + 1.0
        pts = self._points.copy()
        pts[:, 0] = lo + pts[:, 0] * (hi - lo)
        pts[:, 4] = pts[:, 4] / volume.extent
        ivs = [(lo + a * (hi - lo), lo + b * (hi - lo), *rest) for a, b, *rest in self._intervals]
        return TransferFunction(pts, name=self.name, intervals=ivs)

    def evaluate(self, s):
        """``(rgb, sigma_t)`` at scalar(s) ``s``; constant beyond the ends."""
        s = np.asarray(s, dtype=np.float64)
        p = self._points
        rgb = np.stack([np.interp(s, p[:, 0], p[:, c]) for c in (1, 2, 3)], axis=-1)
        return rgb, np.interp(s, p[:, 0], p[:, 4])

    def to_dict(self) -> dict:
        d = {"normalized": self.normalized, "points": self._points.tolist()}
        if self.window != "full":
            d["window"] = self.window if isinstance(self.window, str) else list(self.window)
        if self.name:
            d["name"] = self.name
        ivs = [{"lo": a, "hi": b, "color": [r, g, bl], "opacity": o}
               for a, b, r, g, bl, o in self._intervals if a < b]
        isos = [{"value": a, "color": [r, g, bl], "opacity": o}
                for a, b, r, g, bl, o in self._intervals if a == b]
        if ivs:
            d["intervals"] = ivs
        if isos:
            d["isosurfaces"] = isos
        return d

    def save(self, path) -> None:
        """Write as JSON (``{"normalized": bool, "points": [[s, r, g, b, sigma_t], ...]}``)."""
        from .io import atomic_output

        with atomic_output(path) as tmp, open(tmp, "w") as f:
            json.dump(self.to_dict(), f, indent=1)

    @classmethod
    def from_dict(cls, d: dict, source: str = "transfer function") -> TransferFunction:
        if not isinstance(d, dict) or "points" not in d:
            raise ValueError(f"{source}: expected a JSON object with a 'points' list")
        normalized = bool(d.get("normalized", False))
        kind = d.get("extinction", "sigma_t")
        if kind == "sigma_t":
            tf = cls(d["points"], normalized=normalized, name=d.get("name"))
        elif kind == "opacity":
            tf = cls.from_opacity_points(d["points"], unit_length=float(d.get("unit_length", 1)),
                                         normalized=normalized, name=d.get("name"))
        else:
            raise ValueError(f"{source}: 'extinction' must be 'sigma_t' or 'opacity', "
                             f"got {kind!r}")
        if "window" in d:
            tf.window = _window(d["window"], f"{source}: window")
        try:
            for iv in d.get("intervals", []):
                tf._add(iv["lo"], iv["hi"], iv["color"], iv["opacity"])
            for iso in d.get("isosurfaces", []):
                tf._add(iso["value"], iso["value"], iso["color"], iso["opacity"])
        except (KeyError, TypeError) as e:
            raise ValueError(f"{source}: intervals need lo, hi, color, opacity and isosurfaces "
                             f"value, color, opacity ({e})") from None
        return tf

    @classmethod
    def load(cls, path) -> TransferFunction:
        """Read a JSON file written by :meth:`save` (or by hand)."""
        try:
            with open(path) as f:
                d = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON: {e}") from None
        return cls.from_dict(d, source=os.fspath(path))

    @staticmethod
    def presets() -> list[str]:
        """Names of the presets shipped with the package."""
        files = resources.files(_PRESET_PACKAGE).iterdir()
        return sorted(f.name[:-5] for f in files if f.name.endswith(".json"))

    @staticmethod
    def preset_description(name: str) -> str:
        """The one-line description a preset file carries ('' if none)."""
        text = resources.files(_PRESET_PACKAGE).joinpath(f"{name}.json").read_text()
        return str(json.loads(text).get("description", ""))

    @classmethod
    def preset(cls, name: str) -> TransferFunction:
        """A shipped preset (normalized: scaled to a volume's range on use)."""
        names = cls.presets()
        if name not in names:
            raise ValueError(f"preset: unknown name {name!r}; expected one of {', '.join(names)}")
        text = resources.files(_PRESET_PACKAGE).joinpath(f"{name}.json").read_text()
        return cls.from_dict(json.loads(text), source=f"preset {name}")

    @classmethod
    def coerce(cls, tf) -> TransferFunction:
        """Accept a TransferFunction, a preset name, or a JSON path."""
        if isinstance(tf, TransferFunction):
            return tf
        if tf is None:
            return cls.preset("bands")
        if isinstance(tf, (str, os.PathLike)):
            s = os.fspath(tf)
            if s.endswith(".json") or os.path.exists(s):
                return cls.load(s)
            return cls.preset(s)
        raise TypeError(f"tf: expected a TransferFunction, preset name or JSON path, "
                        f"got {type(tf).__name__}")

    def __eq__(self, other) -> bool:
        return (isinstance(other, TransferFunction) and self.normalized == other.normalized
                and self.window == other.window and np.array_equal(self._points, other._points)
                and self._intervals == other._intervals)

    def __repr__(self) -> str:
        label = f"{self.name!r}, " if self.name else ""
        return (f"TransferFunction({label}{len(self._points)} points, domain={self.domain}, "
                f"normalized={self.normalized})")


def _window(window, name: str = "window"):
    if isinstance(window, str):
        if window not in ("full", "robust"):
            raise ValueError(f"{name}: expected 'full', 'robust' or (lo, hi), got {window!r}")
        return window
    try:
        lo, hi = (number(v, name) for v in window)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 'full', 'robust' or (lo, hi), got {window!r}") \
            from None
    if not lo < hi:
        raise ValueError(f"{name}: expected lo < hi, got ({lo}, {hi})")
    return (lo, hi)


def _as_points(points, what: str = "sigma_t") -> np.ndarray:
    try:
        pts = np.array(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"points: expected a sequence of (scalar, r, g, b, {what}), "
                         f"got {points!r:.80}") from None
    if pts.ndim != 2 or pts.shape[1] != 5 or pts.shape[0] < 1:
        raise ValueError(f"points: expected a sequence of (scalar, r, g, b, {what}) "
                         f"rows, got an array of shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: expected finite numbers")
    if np.any(np.diff(pts[:, 0]) < 0):
        raise ValueError("points: expected scalar values in non-decreasing order")
    if np.any(pts[:, 1:4] < 0):
        raise ValueError("points: expected colours >= 0")
    if np.any(pts[:, 4] < 0):
        raise ValueError(f"points: expected {what} >= 0")
    return pts
