"""Pre-integrated light transport for ambient volume scattering (thesis
Section 4.4.1): the table ``L̄o(θ, σ̄t, g)`` of radiance leaving a homogeneous
unit sphere lit by a parallel front, by Monte-Carlo path tracing in the core.

The tables are independent of data set and transfer function: the default
ones (the thesis's 256 × 256 × 19 over θ ∈ [0, π], σ̄t ∈ [0, 20],
g ∈ [−0.9, 0.9]) ship with the package, so rendering never waits for them.
:func:`precompute_ambient` (CLI: ``fieldray precompute-ambient``) makes new
ones; :func:`ambient_table` finds the right one for an albedo."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from . import _native
from ._checks import number

#: The thesis's table layout (Section 4.6).
THESIS_AXES = {"n_theta": 256, "n_tau": 256, "n_g": 19, "tau_max": 20.0, "g_range": (-0.9, 0.9)}


@dataclass(frozen=True)
class AmbientTable:
    """``values[g, tau, theta]`` (float32, per steradian) on uniform axes:
    θ over [0, π], optical radius τ = r σ̄t over [0, ``tau_max``], anisotropy
    over ``g_range``; for one ``albedo``, traced with ``paths`` per entry."""

    values: np.ndarray
    tau_max: float
    g_range: tuple
    albedo: float
    paths: int = 0
    seed: int = 0

    @property
    def thetas(self) -> np.ndarray:
        return np.linspace(0.0, np.pi, self.values.shape[2])

    @property
    def taus(self) -> np.ndarray:
        return np.linspace(0.0, self.tau_max, self.values.shape[1])

    @property
    def gs(self) -> np.ndarray:
        return np.linspace(*self.g_range, self.values.shape[0])

    def save(self, path) -> None:
        """Compressed ``.npz``; values as float16 (3 significant digits, well
        below the Monte-Carlo noise)."""
        from .io import atomic_output

        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, values=self.values.astype(np.float16),
                                tau_max=self.tau_max, g_range=np.asarray(self.g_range),
                                albedo=self.albedo, paths=self.paths, seed=self.seed)

    @classmethod
    def load(cls, path) -> AmbientTable:
        try:
            with np.load(path) as z:
                values = z["values"].astype(np.float32)
                t = cls(values, float(z["tau_max"]), tuple(float(g) for g in z["g_range"]),
                        float(z["albedo"]), int(z["paths"]), int(z["seed"]))
        except (KeyError, ValueError, OSError) as e:
            raise OSError(f"{path}: not an ambient table ({e})") from None
        if values.ndim != 3 or not np.all(np.isfinite(values)) or values.min() < 0:
            raise OSError(f"{path}: ambient table values must be a finite, non-negative "
                          f"[g, tau, theta] array")
        return t


def precompute_ambient(albedo: float = 0.9, *, n_theta: int = 256, n_tau: int = 256,
                       n_g: int = 19, tau_max: float = 20.0, g_range=(-0.9, 0.9),
                       paths: int = 512, seed: int = 0, threads: int | None = None,
                       progress=None) -> AmbientTable:
    """Path-trace a table (multi-threaded, deterministic for a seed).
    ``progress``: ``True`` for a tqdm bar, or a callable ``f(done, total)``
    called after each anisotropy slice."""
    albedo = number(albedo, "albedo", 0.0, 1.0)
    tau_max = number(tau_max, "tau_max", 0.0, lo_open=True)
    g0, g1 = (number(g, "g_range", -1.0, 1.0) for g in g_range)
    if not -1 < g0 <= g1 < 1:
        raise ValueError(f"g_range: expected -1 < g_min <= g_max < 1, got {g_range}")
    for name, v, lo in (("n_theta", n_theta, 2), ("n_tau", n_tau, 2), ("n_g", n_g, 1),
                        ("paths", paths, 1)):
        if int(v) != v or v < lo:
            raise ValueError(f"{name}: expected an integer >= {lo}, got {v}")
    if n_g == 1 and g0 != g1:
        raise ValueError("g_range: expected equal ends when n_g is 1")
    gs = np.linspace(g0, g1, int(n_g))
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=len(gs), desc=f"ambient table (albedo {albedo:g})", unit="g")
    slices = []
    try:
        for k, g in enumerate(gs):
            slices.append(_native.ambient_table(int(n_theta), int(n_tau), [float(g)], tau_max,
                                                albedo, int(paths), int(seed) * 1000 + k,
                                                threads))
            if bar is not None:
                bar.update()
            elif callable(progress):
                progress(k + 1, len(gs))
    finally:
        if bar is not None:
            bar.close()
    return AmbientTable(np.concatenate(slices, 0), tau_max, (g0, g1), albedo, int(paths),
                        int(seed))


def _name(albedo: float) -> str:
    return f"ambient_albedo{albedo:.2f}.npz"


def cache_dir() -> Path:
    """Where generated tables are kept (``FIELDRAY_CACHE`` or ~/.cache/fieldray)."""
    base = os.environ.get("FIELDRAY_CACHE") or Path(
        os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "fieldray"
    return Path(base)


def shipped_albedos() -> list[float]:
    """Albedos whose tables come with the package."""
    out = []
    for f in resources.files("fieldray").joinpath("data").iterdir():
        if f.name.startswith("ambient_albedo") and f.name.endswith(".npz"):
            out.append(float(f.name[len("ambient_albedo"):-4]))
    return sorted(out)


_loaded: dict = {}


def ambient_table(albedo: float = 0.9) -> AmbientTable:
    """The table for ``albedo``: from the user cache (where
    ``fieldray precompute-ambient`` writes), else shipped with the package,
    else computed once at reduced resolution (64 × 64 × 19, a few seconds; a
    warning names the command for a full one) and cached."""
    albedo = round(number(albedo, "albedo", 0.0, 1.0), 2)
    if albedo in _loaded:
        return _loaded[albedo]
    ship = resources.files("fieldray").joinpath("data", _name(albedo))
    user = cache_dir() / _name(albedo)
    if user.is_file():
        t = AmbientTable.load(user)
    elif ship.is_file():
        with resources.as_file(ship) as p:
            t = AmbientTable.load(p)
    else:
        warnings.warn(f"no ambient table for albedo {albedo:g}: computing a 64x64x19 one "
                      f"(run `fieldray precompute-ambient --albedo {albedo:g}` for the full "
                      f"256x256x19 table)", stacklevel=2)
        t = precompute_ambient(albedo, n_theta=64, n_tau=64, paths=256)
        user.parent.mkdir(parents=True, exist_ok=True)
        t.save(user)
    _loaded[albedo] = t
    return t
