"""The flow page's area (thesis Section 8.7): the 2D Navier–Stokes
simulation of :mod:`fieldray.flow` running live, shown as pressure with its
tracers (Fig. 8.3a) or a forward/backward FTLE overlay (Figs. 8.3b/c), and
steered by the pointer: drag an obstacle to move it, draw new ones on the
fluid, erase with the right button (or shift)."""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

from .. import flow, poisson

OVERLAYS = ("pressure", "ftle-forward", "ftle-backward")
#: Steps of the FTLE window (recorded velocity fields).
FTLE_STEPS = 40
#: Frames kept for the MP4 export (the last ones shown, at one pixel per cell).
RECORD_FRAMES = 600
BRUSH = 3.0  # cells, the radius of drawing and erasing


class FlowArea:
    def __init__(self, scene: flow.FlowScene | None = None, **sim_options):
        self.scene = scene or flow.fig_8_3_scene()
        self.sim = flow.FlowSimulation(self.scene, record=FTLE_STEPS, **sim_options)
        self.lock = threading.Lock()  # the simulation, between the loop and the step thread
        self.size = (820, 512)
        self.playing = True
        self.overlay = "pressure"
        self._ftle = None  # (step it was computed at, kind, field)
        self._drag = None  # ("move", component mask, x, y) | ("draw" | "erase", ...)
        self.outlets_on = [True] * len(self.scene.outlets)
        self.recorded = deque(maxlen=RECORD_FRAMES)
        self.on_change = None
        self.error = None
        self.seconds_per_step = float("nan")

    # -- the area protocol of trame-rca ---------------------------------------------------
    @property
    def img_cols_rows(self):
        rgb = self.frame(1.0)
        return rgb, rgb.shape[1], rgb.shape[0]

    def process_resize_event(self, width: int, height: int) -> None:
        self.size = (max(int(width), 8), max(int(height), 8))

    def _cell(self, event) -> tuple[float, float]:
        """The event's position in cells (x right, y up: the events' y runs
        up from the bottom of the area, like the simulation's)."""
        ny, nx = self.sim.cell_types.shape
        return (float(event.get("x", 0)) / self.size[0] * nx,
                float(event.get("y", 0)) / self.size[1] * ny)

    def process_interaction_event(self, event: dict) -> None:
        kind = event.get("type", "")
        x, y = self._cell(event)
        with self.lock:
            t = self.sim.cell_types
            ny, nx = t.shape
            if kind.endswith("ButtonPress"):
                erase = kind.startswith(("Right", "Middle")) or bool(event.get("shiftKey"))
                obstacles = self._obstacles(t)
                i, j = int(np.clip(x, 0, nx - 1)), int(np.clip(y, 0, ny - 1))
                if erase:
                    self._drag = ("erase", None, x, y)
                    self._paint(x, y, poisson.FLUID)
                elif obstacles[j, i]:
                    from scipy import ndimage

                    labels, _ = ndimage.label(obstacles)
                    self._drag = ("move", labels == labels[j, i], x, y)
                else:
                    self._drag = ("draw", None, x, y)
                    self._paint(x, y, poisson.SOLID)
            elif kind.endswith("ButtonRelease"):
                self._drag = None
                return
            elif kind == "MouseMove" and self._drag is not None:
                mode, mask, x0, y0 = self._drag
                if mode == "move":
                    di, dj = int(round(x - x0)), int(round(y - y0))
                    if di or dj:
                        mask = self._move(mask, di, dj)
                        self._drag = ("move", mask, x0 + di, y0 + dj)
                else:
                    self._paint(x, y, poisson.SOLID if mode == "draw" else poisson.FLUID)
                    self._drag = (mode, None, x, y)
            else:
                return
        self.changed()

    # -- steering -------------------------------------------------------------------------
    @staticmethod
    def _obstacles(t) -> np.ndarray:
        """SOLID cells inside the wall ring: what the user may move or erase."""
        inner = np.zeros(t.shape, bool)
        inner[1:-1, 1:-1] = t[1:-1, 1:-1] == poisson.SOLID
        return inner

    def _set_types(self, t) -> None:
        self.sim.cell_types = t
        self._ftle = None

    def _paint(self, x, y, value) -> None:
        t = self.sim.cell_types.copy()
        ny, nx = t.shape
        jj, ii = np.mgrid[0:ny, 0:nx]
        disc = (ii + 0.5 - x) ** 2 + (jj + 0.5 - y) ** 2 <= BRUSH ** 2
        disc[0, :] = disc[-1, :] = disc[:, 0] = disc[:, -1] = False  # walls stay
        inflow = np.zeros_like(disc)
        y0, y1 = self.scene.inflow
        inflow[y0:y1, 1] = True
        disc &= ~inflow  # the inflow's cells stay fluid
        if value == poisson.FLUID:
            disc &= self._obstacles(t)
        if disc.any():
            t[disc] = value
            self._set_types(t)

    def _move(self, mask, di: int, dj: int):
        t = self.sim.cell_types.copy()
        ny, nx = t.shape
        moved = np.zeros_like(mask)
        src = np.argwhere(mask)
        dst = src + (dj, di)
        ok = (dst[:, 0] >= 1) & (dst[:, 0] < ny - 1) & (dst[:, 1] >= 2) & (dst[:, 1] < nx - 1)
        if not ok.all():  # the obstacle stays inside the box
            return mask
        t[mask] = poisson.FLUID
        moved[dst[:, 0], dst[:, 1]] = True
        t[moved] = poisson.SOLID
        self._set_types(t)
        return moved

    def set_inflow(self, speed: float) -> None:
        speed = float(speed)
        if not (np.isfinite(speed) and 0 <= speed <= 5):
            raise ValueError(f"inflow: expected a speed in 0..5 cells per unit time, got {speed}")
        with self.lock:
            self.sim.inflow_speed = speed
        self.changed()

    def set_outlets(self, on) -> None:
        """Which of the scene's outlets are open (the others become wall)."""
        on = [bool(v) for v in on]
        if len(on) != len(self.scene.outlets):
            raise ValueError(f"outlets: expected {len(self.scene.outlets)} switches")
        with self.lock:
            t = self.sim.cell_types.copy()
            ny, nx = t.shape
            for (side, centre, w), open_ in zip(self.scene.outlets, on, strict=True):
                lo, hi = int(centre - w // 2), int(centre + (w + 1) // 2)
                cells = {"top": (ny - 1, slice(max(lo, 1), min(hi, nx - 1))),
                         "bottom": (0, slice(max(lo, 1), min(hi, nx - 1))),
                         "right": (slice(max(lo, 1), min(hi, ny - 1)), nx - 1),
                         "left": (slice(max(lo, 1), min(hi, ny - 1)), 0)}[side]
                t[cells] = poisson.AIR if open_ else poisson.SOLID
            self._set_types(t)
            self.outlets_on = on
        self.changed()

    def set_overlay(self, kind: str) -> None:
        if kind not in OVERLAYS:
            raise ValueError(f"overlay: expected one of {', '.join(OVERLAYS)}, got {kind!r}")
        self.overlay = kind
        self.changed()

    def step(self, n: int = 1) -> None:
        """``n`` time steps (on the caller's thread)."""
        import time

        for _ in range(int(n)):
            t0 = time.perf_counter()
            with self.lock:
                self.sim.step()
            dt = time.perf_counter() - t0
            self.seconds_per_step = dt if self.seconds_per_step != self.seconds_per_step \
                else 0.8 * self.seconds_per_step + 0.2 * dt

    def status(self) -> dict:
        with self.lock:
            t = self.sim.cell_types
            return {"steps": self.sim.steps, "time": self.sim.time, "playing": self.playing,
                    "inflow": self.sim.inflow_speed, "overlay": self.overlay,
                    "outlets": list(self.outlets_on),
                    "solid_cells": int((t == poisson.SOLID).sum()),
                    "cell_types_hash": int(np.frombuffer(t.tobytes(), np.uint8).astype(
                        np.uint64).dot(np.arange(1, t.size + 1, dtype=np.uint64)) % (2 ** 61)),
                    "steps_per_second": (1 / self.seconds_per_step
                                         if self.seconds_per_step > 0 else None),
                    "recorded_frames": len(self.recorded)}

    def changed(self) -> None:
        if self.on_change is not None:
            self.on_change()

    # -- frames ---------------------------------------------------------------------------
    def _ftle_field(self):
        kind = self.overlay
        with self.lock:
            steps, history = self.sim.steps, list(self.sim.history)
            dt, h = self.sim.dt, self.sim.h
        if len(history) < 2:
            return None
        if self._ftle is not None and self._ftle[1] == kind and steps - self._ftle[0] < 10:
            return self._ftle[2]  # recomputed every 10 steps: it changes slowly
        field = flow.ftle(history, dt, h, direction=kind.split("-")[1])
        self._ftle = (steps, kind, field)
        return field

    def frame(self, scale: float = 1.0, coarse: bool = False) -> np.ndarray:
        """8-bit RGB of the current state, one pixel per cell while it runs
        (the page scales it up; the CPU is the simulation's), two when it
        stands still."""
        values = None if self.overlay == "pressure" else self._ftle_field()
        kind = self.overlay if values is not None else "pressure"
        with self.lock:
            # Read once: a pause between two reads would record a frame of
            # the other size, and the video writer refuses mixed sizes.
            playing = self.playing
            rgb = flow.render_field(self.sim, kind, values=values, scale=1 if playing else 2)
        self.recorded.append(rgb if playing else rgb[::2, ::2].copy())
        return rgb

    def report_error(self, e: Exception) -> None:
        self.error = f"{type(e).__name__}: {e}"
        self.playing = False
        self.changed()

    def record_mp4(self) -> bytes:
        """The frames shown last (up to :data:`RECORD_FRAMES`) as an MP4."""
        import os
        import tempfile

        from ..image import write_video

        frames = list(self.recorded)
        if not frames:
            raise ValueError("record: no frames shown yet")
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "flow.mp4")
            write_video(frames, path, fps=30)
            with open(path, "rb") as f:
                return f.read()
