"""The data model: a scalar field on a uniform grid (DESIGN.md, Conventions)."""

from __future__ import annotations

import numpy as np

from ._checks import vec3

#: Element types the core renders without a converting copy.
NATIVE_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32))


class Volume:
    """A scalar field sampled on a uniform grid.

    ``array`` is indexed ``[z, y, x]``; voxel ``(i, j, k)`` = ``array[k, j, i]``
    sits at ``origin + (i*sx, j*sy, k*sz)``. ``uint8``, ``uint16`` and ``float32``
    arrays are kept as they are (no copy when C-contiguous); other numeric
    types are converted to ``float32``.
    """

    def __init__(self, array, spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)):
        a = np.asarray(array)
        if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.integer)
                                       or np.issubdtype(a.dtype, np.floating)):
            raise TypeError(f"array: expected a numeric array, got dtype {a.dtype}")
        if a.ndim != 3:
            raise ValueError(f"array: expected a 3-D array [z, y, x], got {a.ndim}-D "
                             f"with shape {a.shape}")
        if min(a.shape) < 2:
            raise ValueError(f"array: expected at least 2 samples along every axis, "
                             f"got shape {a.shape}")
        if a.dtype.newbyteorder("=") in NATIVE_DTYPES and not a.dtype.isnative:
            a = a.astype(a.dtype.newbyteorder("="))
        if a.dtype not in NATIVE_DTYPES:
            with np.errstate(over="ignore"):
                converted = a.astype(np.float32)
            if np.issubdtype(a.dtype, np.floating) and np.isfinite(a).all() \
                    and not np.isfinite(converted).all():
                raise ValueError("array: values overflow float32")
            a = converted
        a = np.ascontiguousarray(a)
        if a.dtype == np.float32:
            bad = ~np.isfinite(a)
            if bad.any():
                raise ValueError(f"array: expected finite values, found {int(bad.sum())} "
                                 f"NaN or infinite samples (first at [z, y, x] = "
                                 f"{tuple(int(i) for i in np.argwhere(bad)[0])})")
        self._fields(a, None, a.shape, a.dtype, spacing, origin)

    def _fields(self, array, load, shape, dtype, spacing, origin) -> None:
        """Every field, samples (read-only) or their ``load``er given: the
        one place the constructors (``__init__``, :meth:`lazy`,
        :meth:`_of_checked`) set them."""
        view = None
        if array is not None:
            view = array.view()
            view.flags.writeable = False
        self._array: np.ndarray | None = view
        self._load = load
        self._shape: tuple[int, int, int] = shape
        self._dtype = dtype
        self._spacing = vec3(spacing, "spacing", positive=True)
        self._origin = vec3(origin, "origin")
        self._range: tuple[float, float] | None = None
        self._robust: tuple[float, float] | None = None
        self._source: dict | None = None
        self._bricks = None

    @classmethod
    def _of_checked(cls, array: np.ndarray, spacing, origin) -> Volume:
        """A volume of C-contiguous samples of a native type that are known
        to be finite (a block assembled from a checked store's bricks):
        without a second pass over them."""
        v = cls.__new__(cls)
        v._fields(array, None, array.shape, array.dtype, spacing, origin)
        return v

    @classmethod
    def lazy(cls, load, shape, dtype, spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), *,
             value_range=None, robust_range=None, bricks=None) -> Volume:
        """A volume whose samples ``load()`` returns when :attr:`array` is
        first touched (then checked like any volume's, and kept); shape,
        dtype, geometry and, when given, ``value_range`` (:attr:`range`) and
        ``robust_range`` are known without reading them. ``bricks``: the
        :class:`fieldray.bricks.BrickStore` the samples come from, kept as
        :attr:`bricks` (what :func:`fieldray.load` of a bricked ``.zarr``
        store returns)."""
        try:
            shape = tuple(int(n) for n in shape)
        except (TypeError, ValueError):
            raise TypeError(f"shape: expected (nz, ny, nx), got {shape!r}") from None
        if len(shape) != 3 or min(shape) < 2:
            raise ValueError(f"shape: expected three sizes >= 2 (nz, ny, nx), got {shape}")
        dtype = np.dtype(dtype)
        if dtype not in NATIVE_DTYPES:
            raise TypeError(f"dtype: expected one of uint8, uint16, float32, got {dtype}")
        v = cls.__new__(cls)
        v._fields(None, load, shape, dtype, spacing, origin)
        v._range = None if value_range is None else tuple(float(x) for x in value_range)
        v._robust = None if robust_range is None else tuple(float(x) for x in robust_range)
        v._bricks = bricks
        return v

    @property
    def loaded(self) -> bool:
        """False while the samples of a :meth:`lazy` volume are not read yet."""
        return self._array is not None

    @property
    def bricks(self):
        """The :class:`fieldray.bricks.BrickStore` this volume was loaded
        from (``fieldray.load("x.zarr")`` of a bricked store), else None."""
        return self._bricks

    # -- where the grid came from (set by fieldray.load) --------------------

    def _with_source(self, affine, orientation, space=None, axes=None, oblique=False):
        """Record the file's voxel-to-world affine (file axis order, x
        fastest), the nibabel orientation ``ornt`` applied to reach this grid,
        the file's world frame (``'RAS'``, ``'LPS'``, ... or None) and its
        axis codes. Returns ``self``."""
        self._source = {"affine": np.array(affine, dtype=np.float64),
                        "orientation": np.array(orientation, dtype=np.float64),
                        "space": space, "axes": None if axes is None else tuple(axes),
                        "oblique": bool(oblique)}
        for v in self._source.values():
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
        return self

    @property
    def affine(self) -> np.ndarray:
        """This grid's voxel ``(i, j, k)`` to world 4x4 matrix: ``diag(spacing)``
        and ``origin`` (axis-aligned, positive spacing)."""
        a = np.diag([*self._spacing, 1.0])
        a[:3, 3] = self._origin
        return a

    @property
    def source_affine(self) -> np.ndarray | None:
        """The voxel-to-world affine of the file this volume was loaded from
        (voxel indices in the file's own axis order), or None. ``save`` to
        NIfTI/NRRD writes it back, with the samples in the file's layout."""
        return None if self._source is None else self._source["affine"]

    @property
    def orientation(self) -> np.ndarray | None:
        """The axis permutation and flips applied on load, as a nibabel
        ``ornt`` array (row ``n``: file axis ``n`` became axis ``ornt[n, 0]``
        (0 = x, 1 = y, 2 = z) of this grid, flipped where ``ornt[n, 1] == -1``),
        or None when the volume did not come from an oriented file."""
        return None if self._source is None else self._source["orientation"]

    @property
    def source_space(self) -> str | None:
        """World frame of the source file: ``'RAS'`` (NIfTI; NRRD
        ``right-anterior-superior``), ``'LPS'`` (NRRD ``left-posterior-superior``),
        ..., or None when the file does not say."""
        return None if self._source is None else self._source["space"]

    @property
    def source_axes(self) -> tuple[str, ...] | None:
        """Where the file's voxel axes point, e.g. ``('L', 'A', 'S')`` for an
        LAS-stored NIfTI (None when unknown)."""
        return None if self._source is None else self._source["axes"]

    @property
    def oblique(self) -> bool:
        """True when the source affine rotates the grid (not a permutation
        or flip of axes): the samples were kept on an axis-aligned grid with
        the voxel size and translation only, not resampled."""
        return self._source is not None and self._source["oblique"]

    @property
    def reoriented(self) -> bool:
        """True when the samples were permuted or flipped on load."""
        o = self.orientation
        return o is not None and not np.array_equal(o, [[0, 1], [1, 1], [2, 1]])

    def orientation_summary(self) -> str | None:
        """One line on the source orientation and what loading did, e.g.
        ``'stored LAS (RAS world): flipped x to RAS'``; None without a source
        affine."""
        if self._source is None:
            return None
        space = self.source_space or "file"
        stored = "".join(c or "?" for c in self.source_axes) if self.source_axes else "?"
        if self.oblique:
            return (f"stored {stored} ({space} world), oblique affine: not resampled, "
                    "kept on an axis-aligned grid (voxel size and translation only)")
        if not self.reoriented:
            return f"stored {stored} ({space} world): as stored"
        ornt = self.orientation
        names = "xyz"
        flips = [names[int(t)] for t, f in ornt if f < 0]
        perm = [int(t) for t, _ in ornt]
        parts = []
        if perm != [0, 1, 2]:
            parts.append("file axes (i, j, k) -> (" + ", ".join(names[p] for p in perm) + ")")
        if flips:
            parts.append("flipped " + ", ".join(flips))
        target = space if space in ("RAS", "LPS") else "+x, +y, +z"
        return f"stored {stored} ({space} world): {'; '.join(parts)} to {target}"

    @property
    def array(self) -> np.ndarray:
        """The samples, ``[z, y, x]``, read-only (read now if the volume is
        :meth:`lazy` and they were not yet)."""
        if self._array is None:
            a = Volume(self._load()).array  # the checks of any volume
            if a.shape != self._shape or a.dtype != self._dtype:
                raise ValueError(f"array: the lazy volume's samples have shape {a.shape} and "
                                 f"dtype {a.dtype}, expected {self._shape} and {self._dtype}")
            self._array, self._load = a, None
        return self._array

    @property
    def spacing(self) -> tuple[float, float, float]:
        """Distance between samples along (x, y, z), world units."""
        return self._spacing

    @property
    def origin(self) -> tuple[float, float, float]:
        """World position of voxel (0, 0, 0)."""
        return self._origin

    @property
    def shape(self) -> tuple[int, int, int]:
        """Array shape ``(nz, ny, nx)``."""
        return self._shape

    @property
    def dtype(self) -> np.dtype:
        return self._dtype

    @property
    def bounds(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """``((x0, y0, z0), (x1, y1, z1))`` in world units."""
        nz, ny, nx = self.shape
        lo = self._origin
        ext = ((nx - 1) * self._spacing[0], (ny - 1) * self._spacing[1],
               (nz - 1) * self._spacing[2])
        return lo, tuple(o + e for o, e in zip(lo, ext, strict=False))

    @property
    def center(self) -> tuple[float, float, float]:
        lo, hi = self.bounds
        return tuple(0.5 * (a + b) for a, b in zip(lo, hi, strict=False))

    @property
    def extent(self) -> float:
        """Largest side of the bounding box, world units."""
        lo, hi = self.bounds
        return max(b - a for a, b in zip(lo, hi, strict=False))

    @property
    def range(self) -> tuple[float, float]:
        """``(min, max)`` of the samples."""
        if self._range is None:
            a = self.array
            self._range = (float(a.min()), float(a.max()))
        return self._range

    @property
    def robust_range(self) -> tuple[float, float]:
        """The 0.1th and 99.9th percentiles of the samples (of an even
        subsample of at most ~2 million for large volumes): the value window
        that ignores a few outliers; the full :attr:`range` where those
        coincide (a volume of two values)."""
        if self._robust is None:
            a = self.array.ravel()
            step = max(1, a.size // 2_000_000)
            lo, hi = (float(v) for v in np.percentile(a[::step], (0.1, 99.9)))
            self._robust = (lo, hi) if hi > lo else self.range
        return self._robust

    def __repr__(self) -> str:
        return (f"Volume(shape={self.shape}, dtype={self.dtype}, spacing={self.spacing}, "
                f"origin={self.origin})")


def as_volume(obj, name: str = "volume") -> Volume:
    """Accept a :class:`Volume` or a bare array (spacing 1, origin 0)."""
    if isinstance(obj, Volume):
        return obj
    if isinstance(obj, np.ndarray):
        return Volume(obj)
    raise TypeError(f"{name}: expected a fieldray.Volume or a 3-D numpy array, "
                    f"got {type(obj).__name__}")
