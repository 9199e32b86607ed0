# Type stubs for the PyO3 extension `fieldray._native` (crates/fieldray-py/src).
# Checked against the built module by tests/test_stubs.py (mypy.stubtest).
#
# Conventions of the bindings, as the stub states them:
# - arrays are [z, y, x] and must already have the named dtype (no converting
#   copy) and be C-contiguous; anything else raises TypeError / ValueError;
# - fixed-size vectors ([f32; N] in Rust) accept any sequence of N numbers,
#   numpy arrays included, and come back as lists;
# - pairs and records (Rust tuples) must be real Python tuples;
# - `threads=None` uses the global pool (FIELDRAY_THREADS), an int a pool of
#   its own (0 is a ValueError).

from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol, TypeAlias, TypedDict, TypeVar, final

import numpy as np
from typing_extensions import Self

_S = TypeVar("_S", bound=np.generic)

_Array1: TypeAlias = np.ndarray[tuple[int], np.dtype[_S]]
_Array2: TypeAlias = np.ndarray[tuple[int, int], np.dtype[_S]]
_Array3: TypeAlias = np.ndarray[tuple[int, int, int], np.dtype[_S]]
_ArrayN: TypeAlias = np.ndarray[tuple[Any, ...], np.dtype[_S]]

# A volume [z, y, x] of one of the element types the kernels read directly.
_Volume: TypeAlias = _Array3[np.uint8] | _Array3[np.uint16] | _Array3[np.float32]

_Vec3: TypeAlias = Sequence[float]  # three numbers
_Shape3: TypeAlias = Sequence[int]  # (z, y, x)
# A transfer-function control point: (s, r, g, b, sigma_t).
_ControlPoint: TypeAlias = Sequence[float]

_Model: TypeAlias = Literal["ea", "shadow", "ao", "ambient", "interval"]
_Reconstruction: TypeAlias = Literal["none", "explicit", "cubic"]
_Precond: TypeAlias = Literal["none", "jacobi", "ssor", "block-ssor", "ip", "mg"]

class _Camera(Protocol):
    """What `Renderer.render` reads from its camera (a `fieldray.Camera`):
    attributes, not items."""

    @property
    def eye(self) -> _Vec3: ...
    @property
    def target(self) -> _Vec3: ...
    @property
    def up(self) -> _Vec3: ...
    @property
    def fov(self) -> float: ...
    @property
    def orthographic(self) -> bool: ...
    @property
    def ortho_height(self) -> float: ...

class _Shading(TypedDict):
    ambient: float
    diffuse: float
    specular: float
    shininess: float
    head_light: bool
    # (direction, colour) of each directional light.
    lights: Sequence[tuple[_Vec3, _Vec3]]

class _Illumination(TypedDict):
    # (kind, vector, colour): vector is the position of a "point" light, the
    # direction of travel of a "directional" one.
    lights: Sequence[tuple[Literal["point", "directional"], _Vec3, _Vec3]]
    g: float
    radius: float
    albedo: float
    emission: float
    ao_fill: float
    cache_scale: float
    shadow_step: float

class _Interval(TypedDict):
    # (lo, hi, (r, g, b), opacity); lo == hi is an isosurface.
    intervals: Sequence[tuple[float, float, _Vec3, float]]
    reconstruction: _Reconstruction
    interval_table: int

class _Frame(TypedDict):
    """One frame's options (`fieldray.Renderer._frame`): every key is
    required; the optional parts are None."""

    size: tuple[int, int]  # (width, height)
    region: tuple[int, int, int, int] | None  # (x0, y0, x1, y1)
    # The whole volume this one is a block of: origin (x, y, z), samples (x, y, z).
    domain: tuple[tuple[float, float, float], tuple[int, int, int]] | None
    own: tuple[tuple[float, float, float], tuple[float, float, float]] | None  # a world box
    # Or a convex region: half-spaces (normal, offset, closed): n·p < offset (<= closed).
    own_convex: list[tuple[tuple[float, float, float], float, bool]] | None
    step: float
    shading: _Shading | None
    preintegrated: bool
    early_termination: float
    empty_space_skipping: bool
    background: Sequence[float]  # (r, g, b, a)
    jitter: bool
    seed: int
    model: _Model
    illumination: _Illumination | None  # required by shadow, ao, ambient
    interval: _Interval | None  # required by interval
    exposure: float  # scales the volume's light (not opacity, not background)
    check_finite: bool  # refuse a frame with a NaN or infinite pixel
    device: Literal["cpu", "gpu"]  # ("auto" is resolved in Python)
    gpu_filter: Literal["hardware", "exact"]

# A tile's cost: (x0, y0, x1, y1, samples, seconds).
_TileCost: TypeAlias = tuple[int, int, int, int, int, float]

class _Adapter(TypedDict):
    name: str
    backend: str  # vulkan, metal, dx12
    device_type: str  # discrete, integrated, virtual, cpu, other
    software: bool
    driver: str

class GpuError(RuntimeError):
    """The GPU could not do the work (no adapter, a device limit, a lost
    device)."""

class _SolveInfo(TypedDict):
    iterations: int
    residuals: list[float]
    true_residual: float
    b_norm: float
    tolerance: float
    converged: bool
    reason: str
    restarts: int
    projected: float
    setup_seconds: float
    seconds: float

__all__ = [
    "Renderer",
    "PoissonDomain",
    "PoissonMultigrid",
    "PoissonTransfer",
    "Projector",
    "SliceProjector",
    "preintegrate",
    "ambient_table",
    "fingerprint",
    "cpu_paths",
    "gpu_adapters",
    "gpu_device",
    "GpuError",
    "srgb8",
    "fista_prox",
    "fista_momentum",
    "squared_distances",
    "rrte_trace",
    "rrte_index",
    "rrte_photons",
    "rrte_render",
    "phase_eval",
    "phase_sample",
    "advect_mac",
    "advect_points",
    "flow_ghost",
    "flow_diffuse",
    "__version__",
]

__version__: str

@final
class Renderer:
    # The caches of one volume; the volume is passed again to every render
    # (the renderer keeps no reference to it) and must keep its shape.
    def __new__(
        cls,
        volume: _Volume,
        spacing: _Vec3,
        origin: _Vec3,
        points: Sequence[_ControlPoint],
        threads: int | None = None,
    ) -> Self: ...
    def set_transfer_function(self, points: Sequence[_ControlPoint]) -> None: ...
    # Build counts of the caches, by name ("minmax_builds", ...).
    def stats(self) -> dict[str, int]: ...
    # data is [g][tau][theta].
    def set_ambient_table(
        self, data: _Array3[np.float32], tau_max: float, g_min: float, g_max: float,
        albedo: float,
    ) -> None: ...
    # (array [z, y, x], spacing, origin), or None if not built (or no such name:
    # extinction, ambient_extinction, occlusion, transmittance, radiance).
    def cache(
        self, name: str, light: int
    ) -> tuple[_Array3[np.float32], list[float], list[float]] | None: ...
    # The region's pixels, float32 (h, w, 4), and the cost of each tile.
    def render(
        self, volume: _Volume, camera: _Camera, frame: _Frame
    ) -> tuple[_Array3[np.float32], list[_TileCost]]: ...

@final
class PoissonDomain:
    # cell_types is [z, y, x]; spacing is (sx, sy, sz).
    def __new__(
        cls,
        cell_types: _Array3[np.int8],
        planar: bool,
        spacing: _Vec3,
        outside: Literal["solid", "air"],
        level: int = 0,
    ) -> Self: ...
    @property
    def n_fluid(self) -> int: ...
    @property
    def n_floating(self) -> int: ...
    # Per cell: its floating component, or 2**32 - 1.
    def floating_labels(self) -> _Array1[np.uint32]: ...
    # Vectors are float64, one value per cell.
    def rhs(self, b: _Array1[np.float64]) -> _Array1[np.float64]: ...
    def apply(self, x: _Array1[np.float64]) -> _Array1[np.float64]: ...
    def precondition(
        self,
        r: _Array1[np.float64],
        precond: _Precond,
        omega: float = 1.0,
        block: int = 128,
        sweeps: int = 2,
    ) -> _Array1[np.float64]: ...
    # Slab kernels (fieldray.distributed.poisson): rows r0..r1 only, in place;
    # the per-row dot products returned.
    def slab_direction(
        self,
        h: _Array1[np.float64],
        d: _Array1[np.float64],
        beta: float,
        d_new: _Array1[np.float64],
        t: _Array1[np.float64],
        r0: int,
        r1: int,
    ) -> _Array1[np.float64]: ...
    def slab_update(
        self,
        precond: Literal["none", "jacobi", "ip"],
        alpha: float,
        d: _Array1[np.float64],
        t: _Array1[np.float64],
        x: _Array1[np.float64],
        r: _Array1[np.float64],
        r_new: _Array1[np.float64],
        h: _Array1[np.float64],
        r0: int,
        r1: int,
    ) -> _Array1[np.float64]: ...
    def slab_precondition(
        self,
        precond: Literal["none", "jacobi", "ip", "block-ssor"],
        r: _Array1[np.float64],
        h: _Array1[np.float64],
        r0: int,
        r1: int,
        omega: float = 1.0,
        block: int = 128,
    ) -> None: ...
    def slab_apply(
        self, v: _Array1[np.float64], out: _Array1[np.float64], r0: int, r1: int
    ) -> None: ...
    def slab_smooth(
        self, b: _Array1[np.float64], x: _Array1[np.float64], colour: int, r0: int, r1: int
    ) -> None: ...
    def slab_residual(
        self,
        b: _Array1[np.float64],
        x: _Array1[np.float64],
        r: _Array1[np.float64],
        r0: int,
        r1: int,
    ) -> None: ...
    # 1 where the multigrid's prolongation adds its correction.
    def corrected(self) -> _Array1[np.uint8]: ...
    # callback(k, residual) is called every iteration; returning False stops.
    def solve(
        self,
        b: _Array1[np.float64],
        x0: _Array1[np.float64] | None,
        precond: _Precond,
        rtol: float,
        atol: float,
        maxiter: int,
        dtype: Literal["float32", "float64"],
        omega: float,
        block: int,
        sweeps: int,
        callback: Callable[[int, float], object] | None,
        threads: int | None,
        device: Literal["cpu", "gpu"] = "cpu",
    ) -> tuple[_Array1[np.float64] | _Array1[np.float32], _SolveInfo]: ...

@final
class PoissonMultigrid:
    # The V-cycle below a coarse level (PoissonDomain(..., level=l)).
    def __new__(cls, domain: PoissonDomain, sweeps: int, finest_spacing: float) -> Self: ...
    @property
    def n_levels(self) -> int: ...
    def apply(self, r: _Array1[np.float64]) -> _Array1[np.float64]: ...

@final
class PoissonTransfer:
    # Between two levels of [nx, ny, nz] cells, on windows of planes.
    def __new__(cls, fine: Sequence[int], coarse: Sequence[int], planar: bool) -> Self: ...
    def restrict(
        self,
        f0: int,
        r: _Array1[np.float64],
        c0: int,
        keep: _Array1[np.uint8],
        out: _Array1[np.float64],
    ) -> None: ...
    def prolong_add(
        self,
        c0: int,
        xc: _Array1[np.float64],
        f0: int,
        keep: _Array1[np.uint8],
        x: _Array1[np.float64],
    ) -> None: ...

@final
class Projector:
    # A view is (direction, up); distance (voxels from the centre to the eye)
    # makes the rays perspective; subvolume = (offset, whole_shape) projects
    # one box of a larger volume in that volume's geometry.
    def __new__(
        cls,
        volume_shape: _Shape3,
        views: Sequence[tuple[_Vec3, _Vec3]],
        image_shape: Sequence[int],  # (h, w)
        pixel_size: float = 1.0,
        threads: int | None = None,
        distance: float | None = None,
        subvolume: tuple[_Shape3, _Shape3] | None = None,
        device: Literal["cpu", "gpu"] = "cpu",
    ) -> Self: ...
    # axis: 0 = x, 1 = y, 2 = z.
    def slices(
        self, axis: int | None = None, along_rows: bool | None = None
    ) -> SliceProjector | None: ...
    # x (nz, ny, nx) -> (n_views, h, w); with channels (one traversal)
    # x (nz, c, ny, nx) -> (n_views, h, c, w).
    def forward(self, x: _ArrayN[np.float32]) -> _ArrayN[np.float32]: ...
    # b (n_views, h, w) -> (nz, ny, nx); (n_views, h, c, w) -> (nz, c, ny, nx).
    def adjoint(self, b: _ArrayN[np.float32]) -> _ArrayN[np.float32]: ...

@final
class SliceProjector:
    # Made only by Projector.slices(); arrays in slice layout, the slice axis last.
    @property
    def axis(self) -> int: ...
    @property
    def along_rows(self) -> bool: ...
    @property
    def lines(self) -> list[int | None]: ...
    @property
    def entries(self) -> int: ...
    # (lambda_max estimate, bound).
    def normal_estimate(self, iterations: int) -> tuple[float, float]: ...
    # slices=(s0, s1): those slices only, arrays s1 - s0 wide in the last axis.
    # channels: the last axis [slice][channel], channels times as wide.
    def forward(
        self,
        x: _Array3[np.float32],
        out: _Array3[np.float32] | None = None,
        slices: tuple[int, int] | None = None,
        channels: int = 1,
    ) -> _Array3[np.float32]: ...
    def adjoint(
        self,
        b: _Array3[np.float32],
        out: _Array3[np.float32] | None = None,
        slices: tuple[int, int] | None = None,
        channels: int = 1,
    ) -> _Array3[np.float32]: ...

# The flat size * size * 4 table (row = front scalar, column = back).
def preintegrate(
    points: Sequence[_ControlPoint], length: float, size: int = 256
) -> _Array1[np.float32]: ...

# [g][tau][theta].
def ambient_table(
    n_theta: int,
    n_tau: int,
    g_values: Sequence[float],
    tau_max: float = 20.0,
    albedo: float = 0.9,
    paths: int = 256,
    seed: int = 0,
    threads: int | None = None,
) -> _Array3[np.float32]: ...
def fingerprint(volume: _Volume) -> int: ...
def cpu_paths() -> str: ...
def gpu_adapters() -> list[_Adapter]: ...
def gpu_device() -> _Adapter: ...

# In place: grad <- max(y - step * grad - scale * gamma, 0).
def fista_prox(
    grad: _ArrayN[np.float32],
    y: _ArrayN[np.float32],
    gamma: float | _ArrayN[np.float32],
    step: float,
    scale: float,
) -> None: ...

# In place: y <- new + beta (new - old); returns (sum (new - old)^2, sum new^2).
def fista_momentum(
    y: _ArrayN[np.float32], new: _ArrayN[np.float32], old: _ArrayN[np.float32], beta: float
) -> tuple[float, float]: ...

# sum (a - b)^2 per leading index, as float64.
def squared_distances(a: _ArrayN[np.float32], b: _ArrayN[np.float32]) -> _Array1[np.float64]: ...
# One semi-Lagrangian (RK2, bilinear) step of a MAC field (u, v) through itself.
def advect_mac(
    u: _Array2[np.float64], v: _Array2[np.float64], h: float, dt: float
) -> tuple[_Array2[np.float64], _Array2[np.float64]]: ...
# One RK2 step of points (n, 2) through a MAC field.
def advect_points(
    points: _Array2[np.float64], u: _Array2[np.float64], v: _Array2[np.float64], dt: float,
    h: float
) -> _Array2[np.float64]: ...
# Linear premultiplied RGBA (h, w, 4) to straight sRGB 8-bit RGB (h, w, 3).
def srgb8(image: _Array3[np.float32], tone: str) -> _Array3[np.uint8]: ...
# The MAC velocity with its ghost values (no-slip mirrors, outlet copies).
def flow_ghost(
    u: _Array2[np.float64], v: _Array2[np.float64], u_moves: _Array2[np.bool_],
    u_inside: _Array2[np.bool_], v_moves: _Array2[np.bool_], v_inside: _Array2[np.bool_],
    air: _Array2[np.bool_]
) -> tuple[_Array2[np.float64], _Array2[np.float64]]: ...
# Explicit viscosity in place: substeps steps of k / substeps on the ghosted field.
def flow_diffuse(
    u: _Array2[np.float64], v: _Array2[np.float64], u_moves: _Array2[np.bool_],
    u_inside: _Array2[np.bool_], v_moves: _Array2[np.bool_], v_inside: _Array2[np.bool_],
    air: _Array2[np.bool_], k: float, substeps: int
) -> None: ...

# fieldray.rrte: an index field as (kind, params, grid [z, y, x] float64 or None).
def rrte_trace(
    kind: str,
    params: Sequence[float],
    grid: _Array3[np.float64] | None,
    origin: Sequence[float],
    direction: Sequence[float],
    length: float,
    step: float,
    method: Literal["rk4", "euler", "snell"],
    tolerance: float | None,
    max_nodes: int,
) -> tuple[_Array2[np.float64], _Array2[np.float64], _Array1[np.float64], _Array1[np.float64]]: ...
def rrte_index(
    kind: str,
    params: Sequence[float],
    grid: _Array3[np.float64] | None,
    points: _Array2[np.float64],
) -> tuple[_Array1[np.float64], _Array2[np.float64]]: ...
# Phase functions: name hg, rayleigh, mie-hazy or mie-murky.
def phase_eval(name: str, g: float, cos: _Array1[np.float32]) -> _Array1[np.float32]: ...
def phase_sample(name: str, g: float, u: _Array1[np.float32]) -> _Array1[np.float32]: ...
# A medium: ((kind, params, grid), sigma_a, sigma_s, (phase, g, g grid or None),
# emission, bounds, outside); a coefficient is a number or (values [z, y, x], origin,
# spacing).
_Grid = tuple[_Array3[np.float64], Sequence[float], Sequence[float]]
_Coefficient = float | _Grid
_Medium = tuple[
    tuple[str, Sequence[float], _Array3[np.float64] | None], _Coefficient, _Coefficient,
    tuple[str, float, _Grid | None], _Coefficient, tuple[Sequence[float], Sequence[float]],
    float,
]
# A scene: (medium, [(shape, (bsdf, parameter), inside medium or None)], method); a shape is
# ("plane", point, normal), ("sphere", center, radius), ("box", lo, hi) or
# ("mesh", vertices float64 (N, 3), faces uint32 (M, 3)).
_Scene = tuple[_Medium, Sequence[tuple[Any, ...]], str]
# Photons: (positions, directions, flux, optical lengths, bounces, media, surfaces).
def rrte_photons(
    scene_parts: _Scene,
    light: tuple[Any, ...],
    photons: int,
    step: float,
    max_bounces: int,
    seed: int,
    threads: int | None = None,
    majorant: Literal["auto", "global", "grid"] = "auto",
) -> tuple[
    _Array2[np.float64],
    _Array2[np.float64],
    _Array1[np.float64],
    _Array1[np.float64],
    _Array1[np.uint32],
    _Array1[np.int32],
    _Array1[np.int32],
]: ...
def rrte_render(
    scene_parts: _Scene,
    positions: _Array2[np.float64],
    directions: _Array2[np.float64],
    flux: _Array1[np.float64],
    optical: _Array1[np.float64],
    media: _Array1[np.int32],
    surfaces: _Array1[np.int32],
    camera: tuple[Sequence[float], Sequence[float], Sequence[float], float],
    size: tuple[int, int],
    radius: float,
    step: float,
    length: float,
    basic: bool,
    symmetric_btdf: bool,
    max_depth: int,
    times: Sequence[float] | None = None,
    emission: tuple[str, float, float] | None = None,
    threads: int | None = None,
) -> _ArrayN[np.float32]: ...

