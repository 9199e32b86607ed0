"""2D incompressible flow with pressure projection by the PCG solver, tracer
particles and FTLE (thesis Section 8.7, Fig. 8.3).

A marker-and-cell (staggered) grid of ``ny × nx`` cells of size ``h``: ``u`` on
the vertical faces (shape ``(ny, nx + 1)``, ``u[j, i]`` at ``x = i·h,
y = (j + ½)·h``), ``v`` on the horizontal faces (``(ny + 1, nx)``), pressure at
cell centres. Cells are FLUID, SOLID (no-slip walls) or AIR (pressure outlets,
p = 0); a row of left-wall faces can be an inflow with a prescribed speed.
Each :meth:`FlowSimulation.step` advects the velocity semi-Lagrangian (RK2
back-trace, bilinear interpolation), adds viscosity explicitly, imposes the
boundary conditions and projects onto the divergence-free fields with
:func:`fieldray.poisson.solve` (warm-started, multigrid-preconditioned by
default). Boundary conditions may be changed between steps.

The advection of the velocity and of points (tracers, FTLE seeds), the wall
ghosts, the viscosity and the pressure solve run in the Rust core.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from . import _native, poisson
from ._checks import count, number

__all__ = ["FlowRun", "FlowScene", "FlowSimulation", "animate", "ftle", "render_field",
           "fig_8_3_scene"]


@dataclass
class FlowScene:
    """Geometry and boundary conditions in cells (Fig. 8.3's setup by default):
    a box with a square obstacle, an inflow over part of the left wall and
    three small pressure outlets (top, right, bottom)."""

    width: int = 410
    height: int = 256
    #: (centre x, centre y, side) of the square obstacle, or None
    obstacle: tuple[float, float, float] | None = (140.0, 128.0, 40.0)
    #: (y0, y1) of the inflow on the left wall, in cells
    inflow: tuple[int, int] = (48, 208)
    inflow_speed: float = 1.0
    #: (side, centre, width) of each outlet; side is top, bottom, left or right
    outlets: list[tuple[str, int, int]] = field(default_factory=lambda: [
        ("top", 300, 24), ("right", 128, 24), ("bottom", 300, 24)])

    @classmethod
    def scaled(cls, width: int, height: int) -> FlowScene:
        """Fig. 8.3's geometry scaled to a ``width × height`` box."""
        base = cls()
        sx, sy = width / base.width, height / base.height
        cx, cy, side = base.obstacle
        return cls(
            width=int(width), height=int(height),
            obstacle=(cx * sx, cy * sy, side * min(sx, sy)),
            inflow=(int(round(base.inflow[0] * sy)), int(round(base.inflow[1] * sy))),
            outlets=[(side_, int(round(c * (sx if side_ in ("top", "bottom") else sy))),
                      max(2, int(round(w * min(sx, sy))))) for side_, c, w in base.outlets],
        )

    def cell_types(self) -> np.ndarray:
        """``int8 [y, x]``: walls as a ring of SOLID cells, outlets as AIR cells
        in the ring, the obstacle SOLID."""
        nx, ny = int(self.width), int(self.height)
        if nx < 8 or ny < 8:
            raise ValueError(f"width/height: expected at least 8 cells, got {nx} x {ny}")
        t = np.full((ny, nx), poisson.FLUID, np.int8)
        t[0, :] = t[-1, :] = t[:, 0] = t[:, -1] = poisson.SOLID
        for side, centre, w in self.outlets:
            lo, hi = int(centre - w // 2), int(centre + (w + 1) // 2)
            if side == "top":
                t[-1, max(lo, 1):min(hi, nx - 1)] = poisson.AIR
            elif side == "bottom":
                t[0, max(lo, 1):min(hi, nx - 1)] = poisson.AIR
            elif side == "right":
                t[max(lo, 1):min(hi, ny - 1), -1] = poisson.AIR
            elif side == "left":
                t[max(lo, 1):min(hi, ny - 1), 0] = poisson.AIR
            else:
                raise ValueError(f"outlets: expected sides top/bottom/left/right, got {side!r}")
        if self.obstacle is not None:
            cx, cy, s = self.obstacle
            y, x = np.mgrid[0:ny, 0:nx] + 0.5
            t[(abs(x - cx) <= s / 2) & (abs(y - cy) <= s / 2)] = poisson.SOLID
        return t


def fig_8_3_scene() -> FlowScene:
    """The 410 × 256 box of thesis Fig. 8.3."""
    return FlowScene()


def _bilinear(f: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample ``f[j, i]`` (samples at integer i, j) at fractional (x, y),
    clamped to the array."""
    ny, nx = f.shape
    x = np.clip(x, 0, nx - 1)
    y = np.clip(y, 0, ny - 1)
    i0 = np.minimum(x.astype(np.intp), nx - 2) if nx > 1 else np.zeros_like(x, np.intp)
    j0 = np.minimum(y.astype(np.intp), ny - 2) if ny > 1 else np.zeros_like(y, np.intp)
    fx, fy = x - i0, y - j0
    i1, j1 = np.minimum(i0 + 1, nx - 1), np.minimum(j0 + 1, ny - 1)
    return ((f[j0, i0] * (1 - fx) + f[j0, i1] * fx) * (1 - fy)
            + (f[j1, i0] * (1 - fx) + f[j1, i1] * fx) * fy)


def sample_velocity(u: np.ndarray, v: np.ndarray, x: np.ndarray, y: np.ndarray, h: float = 1.0):
    """Velocity of a MAC field at world positions (x, y)."""
    return _bilinear(u, x / h, y / h - 0.5), _bilinear(v, x / h - 0.5, y / h)


class FlowSimulation:
    """A steerable 2D Navier–Stokes simulation (see the module docstring).

    ``dt`` is the time step, ``h`` the cell size, ``viscosity`` the kinematic
    viscosity (explicit, sub-stepped when needed), ``precond``/``rtol`` go to
    the pressure solve, ``particles`` is the number of tracers kept.
    """

    def __init__(self, scene: FlowScene | None = None, dt: float = 0.5, h: float = 1.0,
                 viscosity: float = 0.02, precond: str = "mg", rtol: float = 1e-6,
                 particles: int = 20000, seed: int = 0, record: int = 0):
        self.scene = scene or FlowScene()
        # (Checked here, not at the first step.)
        self.dt = number(dt, "dt", 0.0, lo_open=True)
        self.h = number(h, "h", 0.0, lo_open=True)
        self.viscosity = number(viscosity, "viscosity", 0.0)
        self.precond = poisson._check_precond(precond)
        self.rtol = number(rtol, "rtol", 0.0, lo_open=True)
        self.rng = np.random.default_rng(count(seed, "seed", 0))
        self.max_particles = count(particles, "particles", 0)
        self.inflow_speed = float(self.scene.inflow_speed)
        self._types = None
        self.cell_types = self.scene.cell_types()
        ny, nx = self.cell_types.shape
        self.u = np.zeros((ny, nx + 1))
        self.v = np.zeros((ny + 1, nx))
        self.p = np.zeros((ny, nx))
        self.time = 0.0
        self.steps = 0
        self.last_solve: poisson.SolveInfo | None = None
        #: the last ``record`` projected velocity fields, for FTLE
        self.record = int(record)
        self.history: list[tuple[np.ndarray, np.ndarray]] = []
        self.particles = self._seed_particles(self.max_particles // 4)
        self._apply_boundary(self.u, self.v)

    # -- boundary conditions --------------------------------------------------------
    @property
    def cell_types(self) -> np.ndarray:
        return self._types

    @cell_types.setter
    def cell_types(self, t):
        t = np.asarray(t, dtype=np.int8)
        if self._types is not None and t.shape != self._types.shape:
            raise ValueError(f"cell_types: expected shape {self._types.shape}, got {t.shape}")
        self._types = t.copy()
        self._domain = poisson.Domain(self._types, spacing=self.h, outside="solid")
        solid = np.pad(self._types == poisson.SOLID, 1, constant_values=True)
        fluid = np.pad(self._types == poisson.FLUID, 1, constant_values=False)
        # A face is free (moved by the pressure) when neither side is SOLID,
        # and takes part when at least one side is FLUID.
        self._u_free = ~solid[1:-1, :-1] & ~solid[1:-1, 1:] & (fluid[1:-1, :-1] | fluid[1:-1, 1:])
        self._v_free = ~solid[:-1, 1:-1] & ~solid[1:, 1:-1] & (fluid[:-1, 1:-1] | fluid[1:, 1:-1])
        # Tangential faces inside walls (both sides SOLID) get no-slip ghosts.
        self._u_inside = solid[1:-1, :-1] & solid[1:-1, 1:]
        self._v_inside = solid[:-1, 1:-1] & solid[1:, 1:-1]
        y0, y1 = self.scene.inflow
        self._inflow = np.zeros_like(self._u_free)
        self._inflow[y0:y1, 1] = self._types[y0:y1, 1] == poisson.FLUID
        self._u_free &= ~self._inflow

    def _apply_boundary(self, u, v):
        u[~self._u_free] = 0.0
        v[~self._v_free] = 0.0
        u[self._inflow] = self.inflow_speed

    def _walls(self):
        """The masks the core's ghost and viscosity passes read."""
        return (self._u_free | self._inflow, self._u_inside, self._v_free, self._v_inside,
                self._types == poisson.AIR)

    def _ghosted(self, u, v):
        """Copies with no-slip ghost values: a tangential face inside a wall
        takes minus the mean of its moving neighbours across it, so the
        interpolated velocity vanishes on the wall; faces beyond outlets
        copy the face on their inner side (in the core; the NumPy form it
        matches is in tests/test_flow.py)."""
        return _native.flow_ghost(np.ascontiguousarray(u), np.ascontiguousarray(v),
                                  *self._walls())

    # -- one step ---------------------------------------------------------------------
    def divergence(self, u=None, v=None) -> np.ndarray:
        """Per-cell divergence (zero outside FLUID cells)."""
        u = self.u if u is None else u
        v = self.v if v is None else v
        div = (u[:, 1:] - u[:, :-1] + v[1:, :] - v[:-1, :]) / self.h
        div[self._types != poisson.FLUID] = 0.0
        return div

    def project(self):
        """Make (u, v) divergence-free: solve -∇²p = -∇·u/dt, u -= dt ∇p."""
        b = -self.divergence() / self.dt
        b[self._types == poisson.AIR] = 0.0
        p, info = poisson.solve(b, self._domain, precond=self.precond, rtol=self.rtol,
                                x0=self.p)
        self.p, self.last_solve = p, info
        g = self.dt / self.h
        self.u[:, 1:-1] -= np.where(self._u_free[:, 1:-1], g * (p[:, 1:] - p[:, :-1]), 0.0)
        self.v[1:-1, :] -= np.where(self._v_free[1:-1, :], g * (p[1:, :] - p[:-1, :]), 0.0)
        return info

    def _advect(self):
        # Semi-Lagrangian (RK2 back-trace, bilinear) in the core: the NumPy
        # form it matches is in tests/test_flow.py.
        ug, vg = self._ghosted(self.u, self.v)
        self.u, self.v = _native.advect_mac(ug, vg, self.h, self.dt)

    def _diffuse(self):
        """Explicit viscosity, sub-stepped for stability (k / substep <= 0.2),
        on the ghosted field, in the core."""
        if self.viscosity == 0:
            return
        k = self.viscosity * self.dt / self.h**2
        sub = max(1, int(np.ceil(k / 0.2)))
        self.u, self.v = np.ascontiguousarray(self.u), np.ascontiguousarray(self.v)
        _native.flow_diffuse(self.u, self.v, *self._walls(), k, sub)

    def step(self) -> poisson.SolveInfo:
        """Advance one time step; returns the pressure solve's info."""
        self._advect()
        self._diffuse()
        self._apply_boundary(self.u, self.v)
        info = self.project()
        if not info.converged:
            raise RuntimeError(f"pressure solve did not converge: {info.reason}")
        self._move_particles()
        if self.record:
            self.history.append((self.u.copy(), self.v.copy()))
            del self.history[:-self.record]
        self.time += self.dt
        self.steps += 1
        return info

    # -- tracers --------------------------------------------------------------------
    def _seed_particles(self, n):
        ny, nx = self._types.shape
        pts = self.rng.uniform((1, 1), (nx - 1, ny - 1), size=(n, 2)) * self.h
        return pts[self._inside(pts)]

    def _inside(self, pts):
        ny, nx = self._types.shape
        i = np.floor(pts[:, 0] / self.h).astype(np.intp)
        j = np.floor(pts[:, 1] / self.h).astype(np.intp)
        ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        ok[ok] = self._types[j[ok], i[ok]] == poisson.FLUID
        return ok

    def _move_particles(self):
        pts = advect_points(self.particles, self.u, self.v, self.dt, self.h)
        pts = pts[self._inside(pts)]
        y0, y1 = self.scene.inflow
        room = self.max_particles - len(pts)
        if room > 0 and self.inflow_speed > 0:
            k = min(room, max(1, int(self.max_particles * self.dt * self.inflow_speed
                                     / (self._types.shape[1] * self.h))))
            new = np.column_stack([self.rng.uniform(1.0, 1.0 + self.dt * self.inflow_speed, k),
                                   self.rng.uniform(y0, y1, k)]) * self.h
            pts = np.concatenate([pts, new[self._inside(new)]])
        self.particles = pts


def advect_points(pts: np.ndarray, u, v, dt: float, h: float = 1.0) -> np.ndarray:
    """One RK2 (midpoint) step of points ``(n, 2)`` through a MAC field (in
    the core; the NumPy form it matches is in tests/test_flow.py)."""
    pts = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2)
    return _native.advect_points(pts, np.ascontiguousarray(u, dtype=np.float64),
                                 np.ascontiguousarray(v, dtype=np.float64), float(dt), float(h))


def ftle(fields, dt: float, h: float = 1.0, direction: str = "forward", seeds=None):
    """Finite-time Lyapunov exponent from a sequence of MAC velocity fields
    ``[(u, v), ...]`` one time step ``dt`` apart.

    Forward FTLE integrates the seeds through the fields in order, backward
    FTLE in reverse with ``-dt``. ``seeds`` is ``(ys, xs)`` 1-D arrays of a
    regular seed grid in world units (default: every cell centre). Returns
    ``FTLE[y, x] = ln √λ_max(∇Φᵀ∇Φ) / T`` with ``T = len(fields) · dt``.
    """
    if direction not in ("forward", "backward"):
        raise ValueError(f"direction: expected 'forward' or 'backward', got {direction!r}")
    fields = list(fields)
    if not fields:
        raise ValueError("fields: expected at least one velocity field")
    if seeds is None:
        ny, nx = fields[0][0].shape[0], fields[0][1].shape[1]
        seeds = ((np.arange(ny) + 0.5) * h, (np.arange(nx) + 0.5) * h)
    ys, xs = (np.asarray(s, float) for s in seeds)
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    seq = fields if direction == "forward" else fields[::-1]
    step = dt if direction == "forward" else -dt
    for u, v in seq:
        pts = advect_points(pts, u, v, step, h)
    fx = pts[:, 0].reshape(gx.shape)
    fy = pts[:, 1].reshape(gx.shape)
    dxy, dxx = np.gradient(fx, ys, xs)  # d/dy, d/dx
    dyy, dyx = np.gradient(fy, ys, xs)
    # Cauchy–Green tensor C = JᵀJ with J = [[dxx, dxy], [dyx, dyy]].
    a = dxx**2 + dyx**2
    b = dxx * dxy + dyx * dyy
    d = dxy**2 + dyy**2
    lmax = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b**2)
    T = len(fields) * dt
    return np.log(np.sqrt(np.maximum(lmax, 1e-300))) / T


def render_field(sim: FlowSimulation, kind: str = "pressure", values=None, scale: int = 2,
                 particles: bool = True) -> np.ndarray:
    """An RGB image (row 0 at the top): pressure in a diverging colour map,
    or FTLE (``kind="ftle-forward"`` red, ``"ftle-backward"`` blue, ``values``
    the FTLE field); walls grey, inflow green, outlets blue, tracers black."""
    import matplotlib

    t = sim.cell_types
    if kind == "pressure":
        p = sim.p if values is None else values
        fluid = t == poisson.FLUID
        lim = np.percentile(np.abs(p[fluid] - np.median(p[fluid])), 99) or 1.0
        cmap = matplotlib.colormaps["coolwarm"]
        rgb = cmap(np.clip(0.5 + (p - np.median(p[fluid])) / (2 * lim), 0, 1))[..., :3]
    elif kind in ("ftle-forward", "ftle-backward"):
        if values is None:
            raise ValueError("values: expected the FTLE field for an FTLE image")
        f = np.clip(values / max(np.percentile(values, 99.5), 1e-12), 0, 1)[..., None]
        tint = np.array([0.85, 0.1, 0.05]) if kind == "ftle-forward" else \
            np.array([0.05, 0.2, 0.85])
        rgb = 1 - f * (1 - tint)
    else:
        raise ValueError(f"kind: expected pressure, ftle-forward or ftle-backward, got {kind!r}")
    rgb = rgb.copy()
    rgb[t == poisson.SOLID] = 0.55
    rgb[t == poisson.AIR] = (0.15, 0.35, 0.95)
    rgb[np.roll(sim._inflow, -1, axis=1)[:, :-1]] = (0.2, 0.75, 0.25)
    img = np.repeat(np.repeat(rgb, scale, 0), scale, 1)
    if particles and len(sim.particles):
        px = np.clip((sim.particles[:, 0] / sim.h * scale).astype(int), 0, img.shape[1] - 1)
        py = np.clip((sim.particles[:, 1] / sim.h * scale).astype(int), 0, img.shape[0] - 1)
        img[py, px] = 0.0
    return (np.clip(img[::-1], 0, 1) * 255 + 0.5).astype(np.uint8)


@dataclass
class FlowRun:
    """What :func:`animate` did: the paths written, the wall time and the
    part of it spent in the pressure solve."""

    written: list
    steps: int
    seconds: float
    solve_seconds: float


def animate(sim: FlowSimulation, output, steps: int = 240, every: int = 2, fps: float = 30.0,
            ftle_steps: int | None = None, scale: int = 2, progress=None) -> FlowRun:
    """Run ``sim`` for ``steps`` steps and write what ``fieldray flow``
    writes: a colour-mapped pressure image with the tracers every ``every``
    steps (and at the last one) as ``STEM_frames/frame_NNNNN.png``, the same
    frames as an animation ``output`` (``.mp4`` or ``.gif``, ``fps``), and with
    ``ftle_steps`` (the simulation must record that many fields:
    ``FlowSimulation(record=ftle_steps)``) the forward and backward FTLE of
    the last steps as ``STEM_ftle_forward.png``, ``STEM_ftle_backward.png``
    and ``STEM_ftle.npz``. ``progress(step, info)`` is called after each step.
    Every file is written atomically (an interrupted run leaves complete
    frames and no partial animation); a complete run removes the frames an
    earlier run left under the same name."""
    import time

    import imageio.v2 as imageio
    from PIL import Image

    from .io import atomic_output, check_folder

    out = os.fspath(output)
    stem, ext = os.path.splitext(out)
    ext = ext.lower()
    if ext not in (".mp4", ".gif"):
        raise ValueError(f"output: expected a .mp4 or .gif file, got {out!r}")
    steps, every = count(steps, "steps", 1), count(every, "every", 1)
    scale = count(scale, "scale", 1)
    if ftle_steps is not None:
        if not 1 <= int(ftle_steps) <= steps:
            raise ValueError(f"ftle_steps: expected 1 to steps ({steps}), got {ftle_steps}")
        if sim.record < int(ftle_steps):
            raise ValueError(f"ftle_steps: the simulation records {sim.record} fields; make it "
                             f"with record={int(ftle_steps)}")
    check_folder(out, "output")  # (a mistyped folder is not made)
    frames_dir = stem + "_frames"
    os.makedirs(frames_dir, exist_ok=True)
    frame_names = set()

    def save_png(img, path):
        with atomic_output(path) as tmp:
            Image.fromarray(img).save(tmp, format="PNG")

    kw = {"fps": fps, "macro_block_size": 1} if ext == ".mp4" else {"duration": 1 / fps,
                                                                   "loop": 0}
    t0 = time.perf_counter()
    solve_s = 0.0
    with atomic_output(out) as tmp:
        writer = imageio.get_writer(tmp, format="FFMPEG" if ext == ".mp4" else "GIF", **kw)
        try:
            for k in range(steps):
                info = sim.step()
                solve_s += info.seconds
                if k % every == 0 or k == steps - 1:
                    img = render_field(sim, scale=scale)
                    frame_names.add(f"frame_{k:05d}.png")
                    save_png(img, os.path.join(frames_dir, f"frame_{k:05d}.png"))
                    writer.append_data(img)
                if progress is not None:
                    progress(k, info)
        finally:
            writer.close()
    # An earlier run's frames under this name would mix with these: once the
    # run is complete (an interrupted one leaves them as they were), the
    # folder holds this run's frames only.
    for old in os.listdir(frames_dir):
        if old.startswith("frame_") and old.endswith(".png") and old not in frame_names:
            os.remove(os.path.join(frames_dir, old))
    written = [out, frames_dir + os.sep]
    if ftle_steps is not None:
        fields = sim.history[-int(ftle_steps):]
        fwd = ftle(fields, sim.dt, sim.h, "forward")
        bwd = ftle(fields, sim.dt, sim.h, "backward")
        for name, val in (("forward", fwd), ("backward", bwd)):
            path = f"{stem}_ftle_{name}.png"
            save_png(render_field(sim, f"ftle-{name}", val, scale=scale), path)
            written.append(path)
        path = f"{stem}_ftle.npz"
        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, forward=fwd, backward=bwd, steps=len(fields), dt=sim.dt)
        written.append(path)
    return FlowRun(written, steps, time.perf_counter() - t0, solve_s)
