"""Deterministic procedural fields for demos and tests, at any resolution.
Each returns a :class:`~fieldray.Volume` with physical spacing and origin.
The analytic ones also come in a slab form (:data:`SLABS`, e.g.
:func:`marschner_lobb_slabs`): a :class:`SlabField` that computes any range
of z rows on its own, so that a 1024³ field can be written (``fieldray
convert``) in the memory of a few rows; the whole-volume function is that
slab form over all rows, so both give the same samples."""

from __future__ import annotations

import itertools
import math

import numpy as np

from .resources import check_memory
from .volume import Volume


def _check_n(n, name="n", lo=4, per_voxel: int = 48):
    """``n`` checked, and the generator's peak memory (``per_voxel`` bytes
    of float64 temporaries per voxel) against what the machine has."""
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < lo:
        raise ValueError(f"{name}: expected an integer >= {lo}, got {n!r}")
    check_memory(float(n) ** 3 * per_voxel, name, f"a {n}^3 volume")
    return int(n)


def _axes(n: int, lo: float, hi: float):
    c = np.linspace(lo, hi, n, dtype=np.float64)
    return c[:, None, None], c[None, :, None], c[None, None, :]  # z, y, x


def _quantize(a: np.ndarray, dtype) -> np.ndarray:
    """Values in [0, 1] as ``dtype`` (integers: the full range of the type)."""
    if np.dtype(dtype) == np.uint8:
        return np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)
    if np.dtype(dtype) == np.uint16:
        return np.round(np.clip(a, 0, 1) * 65535).astype(np.uint16)
    return a.astype(np.float32)


def _cube(a: np.ndarray, n: int, lo: float, hi: float, dtype) -> Volume:
    h = (hi - lo) / (n - 1)
    return Volume(_quantize(a, dtype), spacing=(h, h, h), origin=(lo, lo, lo))


#: Voxels computed at once by a :class:`SlabField` (bounds its float64 temporaries).
_ROWS_VOXELS = 1 << 18


class SlabField:
    """An n³ field on ``[lo, hi]³`` computed in z slabs: ``field(z0, z1)``
    is rows ``z0 .. z1 - 1`` (``[z1 - z0, n, n]`` of :attr:`dtype`), the same
    samples as those rows of :meth:`volume`; what
    :func:`fieldray.bricks.write_bricked` takes as a slab generator. The
    formula is ``rows(z, plane(y, x))`` (float64; ``z`` a column of z
    coordinates, ``plane`` its part that does not depend on z, computed
    once), divided by its maximum over the grid when ``normalize`` (one
    more pass over the slabs, on first use), then stored as ``dtype``."""

    def __init__(self, n: int, lo: float, hi: float, dtype, plane, rows,
                 normalize: bool = False):
        self.n, self.lo, self.hi = int(n), float(lo), float(hi)
        self.dtype = np.dtype(dtype)
        self._plane_of, self._rows = plane, rows
        self._plane = None
        self._scale = None if normalize else 1.0

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.n, self.n, self.n)

    @property
    def spacing(self) -> tuple[float, float, float]:
        h = (self.hi - self.lo) / (self.n - 1)
        return (h, h, h)

    @property
    def origin(self) -> tuple[float, float, float]:
        return (self.lo, self.lo, self.lo)

    def _coordinates(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.n, dtype=np.float64)

    def raw(self, z0: int, z1: int) -> np.ndarray:
        """Rows ``z0 .. z1 - 1`` of the formula, before scaling (float64)."""
        c = self._coordinates()
        if self._plane is None:
            self._plane = self._plane_of(c[None, :, None], c[None, None, :])
        return np.broadcast_to(self._rows(c[z0:z1, None, None], self._plane),
                               (z1 - z0, self.n, self.n))

    def _steps(self, z0: int, z1: int):
        step = max(1, _ROWS_VOXELS // (self.n * self.n))  # a few rows: small temporaries
        return ((a, min(a + step, z1)) for a in range(z0, z1, step))

    def scale(self) -> float:
        """What the formula is divided by (its maximum if normalized, else 1)."""
        if self._scale is None:
            self._scale = max(float(self.raw(a, b).max()) for a, b in self._steps(0, self.n))
        return self._scale

    def __call__(self, z0: int, z1: int) -> np.ndarray:
        if not (isinstance(z0, (int, np.integer)) and isinstance(z1, (int, np.integer))
                and 0 <= z0 < z1 <= self.n):
            raise ValueError(f"z0, z1: expected 0 <= z0 < z1 <= {self.n}, got {z0}, {z1}")
        out = np.empty((z1 - z0, self.n, self.n), self.dtype)
        scale = self.scale()
        for a, b in self._steps(z0, z1):
            out[a - z0:b - z0] = _quantize(self.raw(a, b) / scale, self.dtype)
        return out

    def volume(self) -> Volume:
        """All rows, as a :class:`Volume`."""
        return Volume(self(0, self.n), spacing=self.spacing, origin=self.origin)


def marschner_lobb_slabs(n: int = 64, fm: float = 6.0, alpha: float = 0.25,
                         dtype=np.float32) -> SlabField:
    """:func:`marschner_lobb` in slabs (any ``n``: no memory check)."""
    n = _check_n(n, per_voxel=0)

    def plane(y, x):
        r = np.sqrt(x * x + y * y)
        return np.cos(2 * np.pi * fm * np.cos(np.pi * r / 2))  # rho_r

    def rows(z, rho_r):
        return (1 - np.sin(np.pi * z / 2) + alpha * (1 + rho_r)) / (2 * (1 + alpha))
    return SlabField(n, -1.0, 1.0, dtype, plane, rows)


def marschner_lobb(n: int = 64, fm: float = 6.0, alpha: float = 0.25,
                   dtype=np.float32) -> Volume:
    """The Marschner–Lobb test signal on ``[-1, 1]³`` (values in [0, 1]):
    ``ρ = (1 − sin(πz/2) + α(1 + cos(2π f_M cos(π r/2)))) / (2(1 + α))``,
    ``r = √(x² + y²)``. A hard case for reconstruction filters."""
    n = _check_n(n)
    return marschner_lobb_slabs(n, fm, alpha, dtype).volume()


def hydrogen_slabs(n: int = 128, dtype=np.float32) -> SlabField:
    """:func:`hydrogen` in slabs (any ``n``; its normalization to a maximum
    of 1 is one more pass over the slabs, done on first use)."""
    n = _check_n(n, per_voxel=0)

    def plane(y, x):
        return x * x + y * y

    def rows(z, xy2):
        r2 = xy2 + z * z
        r = np.sqrt(r2)
        # ψ ∝ r² e^{−r/3} (3 cos²θ − 1) = e^{−r/3} (3 z² − r²)
        psi = np.exp(-r / 3) * (3 * z * z - r2)
        return psi * psi
    return SlabField(n, -24.0, 24.0, dtype, plane, rows, normalize=True)


def hydrogen(n: int = 128, dtype=np.float32) -> Volume:
    """Probability density |ψ₃₂₀|² of the hydrogen 3d_z² orbital, in Bohr
    radii on ``[-24, 24]³``, scaled to a maximum of 1: two lobes along z and a
    torus around them, like the classic H-atom data set."""
    n = _check_n(n)
    return hydrogen_slabs(n, dtype).volume()


def c60_atoms() -> np.ndarray:
    """The 60 carbon positions of buckminsterfullerene in Å (a truncated
    icosahedron of circumradius 3.55 Å)."""
    phi = (1 + 5 ** 0.5) / 2
    base = [(0, 1, 3 * phi), (1, 2 + phi, 2 * phi), (phi, 2, 2 * phi + 1)]
    pts = set()
    for b in base:
        for shift in range(3):  # even (cyclic) permutations
            p = b[shift:] + b[:shift]
            for signs in itertools.product((1, -1), repeat=3):
                pts.add(tuple(round(s * c, 9) for s, c in zip(signs, p, strict=False)))
    a = np.array(sorted(pts))
    assert len(a) == 60
    return a * (3.55 / np.linalg.norm(a[0]))


def bucky_ball(n: int = 32, dtype=np.float32) -> Volume:
    """Electron density of C60 on ``[-5.5, 5.5]³`` Å from the real atom
    positions: a Slater-type density per atom plus a Gaussian tube per C–C bond
    (the 90 nearest-neighbour pairs), scaled to a maximum of 1."""
    n = _check_n(n)
    atoms = c60_atoms()
    lo, hi = -5.5, 5.5
    c = np.linspace(lo, hi, n)
    h = c[1] - c[0]
    rho = np.zeros((n, n, n))
    cut = 2.0  # Å: both terms are < 1e-4 beyond
    r_c = int(math.ceil(cut / h))

    def window(p):
        idx = [int(round((p[a] - lo) / h)) for a in (2, 1, 0)]
        sl = tuple(slice(max(i - r_c, 0), min(i + r_c + 1, n)) for i in idx)
        return sl, c[sl[0]][:, None, None], c[sl[1]][None, :, None], c[sl[2]][None, None, :]

    for p in atoms:
        sl, zz, yy, xx = window(p)
        r = np.sqrt((xx - p[0]) ** 2 + (yy - p[1]) ** 2 + (zz - p[2]) ** 2)
        rho[sl] += np.exp(-r / 0.25)  # carbon valence ~ exp(−2ζr), ζ ≈ 1.6 / a0
    d = np.linalg.norm(atoms[:, None] - atoms[None], axis=2)
    bonds = [(i, j) for i in range(60) for j in range(i + 1, 60) if d[i, j] < 1.6]
    for i, j in bonds:
        a, b = atoms[i], atoms[j]
        sl, zz, yy, xx = window((a + b) / 2)
        ab = b - a
        px, py, pz = xx - a[0], yy - a[1], zz - a[2]
        t = np.clip((px * ab[0] + py * ab[1] + pz * ab[2]) / ab.dot(ab), 0, 1)
        dist2 = (px - t * ab[0]) ** 2 + (py - t * ab[1]) ** 2 + (pz - t * ab[2]) ** 2
        rho[sl] += 0.35 * np.exp(-dist2 / 0.3 ** 2)
    return _cube(rho / rho.max(), n, lo, hi, dtype)


def _gaussian_random_fields(n: int, slope: float, seed: int):
    """Two independent isotropic Gaussian random fields with power spectrum
    ∝ k^slope, unit variance (real and imaginary parts of one FFT)."""
    rng = np.random.default_rng(seed)
    k = np.fft.fftfreq(n)
    kk = np.sqrt(k[:, None, None] ** 2 + k[None, :, None] ** 2 + k[None, None, :] ** 2)
    kk[0, 0, 0] = np.inf
    amp = kk ** (slope / 2)
    noise = (rng.standard_normal((n, n, n)) + 1j * rng.standard_normal((n, n, n))) * amp
    f = np.fft.ifftn(noise)
    a, b = f.real, f.imag
    return a / a.std(), b / b.std()


def turbulent_shell(n: int = 128, seed: int = 0, dtype=np.float32) -> Volume:
    """A simulation-like field: a thin, turbulent spherical shell (like a
    supernova remnant) on ``[-1, 1]³`` — its radius and brightness perturbed by
    Kolmogorov-spectrum (k^(−11/3)) random fields; values in [0, 1]."""
    n = _check_n(n, per_voxel=112)
    a, b = _gaussian_random_fields(n, -11 / 3, seed)
    z, y, x = _axes(n, -1.0, 1.0)
    r = np.sqrt(x * x + y * y + z * z)
    radius = 0.62 + 0.07 * a
    shell = np.exp(-(((r - radius) / 0.07) ** 2))
    bright = np.clip(0.65 + 0.35 * b, 0, None)
    core = 0.25 * np.exp(-((r / 0.18) ** 2))
    v = shell * bright + core
    return _cube(v / v.max(), n, -1.0, 1.0, dtype)


def head(n: int = 128, seed: int = 0, stripped: bool = False, dtype=np.float32) -> Volume:
    """An MRI-like T1-weighted head (a phantom, not a scan) in RAS millimetres
    on ``[-100, 100]³``: bright scalp fat, a dark skull and CSF, folded grey
    matter over brighter white matter, two dark ventricles, a nose (anterior,
    +y) and a bright lesion in the left hemisphere (−x), so that a picture
    shows which way it faces. ``stripped``: the brain alone (skull-stripped,
    as many MRI pipelines deliver it). Values in [0, 1], a little noise."""
    n = _check_n(n, per_voxel=112)
    a, b = _gaussian_random_fields(n, -3.5, seed)
    z, y, x = _axes(n, -100.0, 100.0)

    def shell(ax, ay, az, cz=0.0):  # ellipsoidal "radius": 1 on the surface
        return np.sqrt((x / ax) ** 2 + (y / ay) ** 2 + ((z - cz) / az) ** 2)

    def soft(r, edge, width=0.012):  # 1 inside r < edge, smooth step
        return 0.5 * (1 - np.tanh((r - edge) / width))

    r_head = shell(72, 90, 82, -5)
    v = 0.85 * soft(r_head, 1.0)                      # scalp fat
    v = v - 0.75 * soft(r_head, 0.94)                  # skull (dark)
    if stripped:
        v = np.zeros_like(r_head)
    r_brain = shell(64, 82, 72, 0)
    folds = 0.035 * np.sin(5.0 * a)                    # gyri: winding folds
    v = v + 0.45 * soft(r_brain + folds, 0.97)         # grey matter
    v = v + 0.3 * soft(r_brain + 1.5 * folds, 0.82)    # white matter
    for cx in (-9.0, 9.0):                             # ventricles
        rv = np.sqrt(((x - cx) / 6) ** 2 + ((y - 5) / 24) ** 2 + ((z - 8) / 12) ** 2)
        v = v - 0.6 * soft(rv, 1.0, 0.08)
    if not stripped:
        nose = np.sqrt((x / 12) ** 2 + ((y - 90) / 14) ** 2 + ((z + 25) / 22) ** 2)
        v = np.maximum(v, 0.8 * soft(nose, 1.0, 0.05))
    lesion = np.sqrt((x + 35) ** 2 + (y - 20) ** 2 + (z - 30) ** 2) / 9
    v = np.maximum(v, 0.98 * soft(lesion, 1.0, 0.08))
    # Smooth inhomogeneity (the bias field of a coil) and a little white noise.
    noise = np.random.default_rng(seed + 1).standard_normal(v.shape)
    v = np.clip(v * (1 + 0.04 * b) + 0.006 * noise, 0, None)
    return _cube(v / v.max(), n, -100.0, 100.0, dtype)


#: Name → constructor, for the CLI (``dataset:NAME[:N]``) and the demo.
BUILTIN = {
    "marschner_lobb": marschner_lobb,
    "hydrogen": hydrogen,
    "bucky_ball": bucky_ball,
    "turbulent_shell": turbulent_shell,
    "head": head,
}

#: Name → slab form (:class:`SlabField`), for the fields that have one.
SLABS = {
    "marschner_lobb": marschner_lobb_slabs,
    "hydrogen": hydrogen_slabs,
}
