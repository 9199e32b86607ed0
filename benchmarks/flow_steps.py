"""Steps per second of the 2-D flow simulation (thesis Section 8.7) at
410 × 256, as `fieldray view --flow` runs it: the hot loops in the core
(advection of the velocity and the tracers, wall ghosts, viscosity; the
pressure solve by MG-preconditioned CG) side by side with the same
simulation whose hot loops are the NumPy forms they replaced.

    python benchmarks/flow_steps.py [--steps 40]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from machine import describe  # noqa: E402
from test_flow import (  # noqa: E402  (the NumPy forms the core matches)
    _advect_numpy,
    _advect_points_numpy,
    _diffuse_numpy,
    _ghosted_numpy,
)

from fieldray import flow  # noqa: E402


class NumPySimulation(flow.FlowSimulation):
    """The simulation with the NumPy hot loops."""

    def _ghosted(self, u, v):
        return _ghosted_numpy(self, u, v)

    def _advect(self):
        ug, vg = self._ghosted(self.u, self.v)
        self.u, self.v = _advect_numpy(ug, vg, self.h, self.dt)

    def _diffuse(self):
        k = self.viscosity * self.dt / self.h ** 2
        sub = max(1, int(np.ceil(k / 0.2)))
        self.u, self.v = _diffuse_numpy(self, self.u, self.v, k, sub)

    def _move_particles(self):
        real = flow.advect_points
        flow.advect_points = _advect_points_numpy
        try:
            super()._move_particles()
        finally:
            flow.advect_points = real


def rate(cls, steps, rtol=1e-6):
    sim = cls(flow.fig_8_3_scene(), rtol=rtol)
    for _ in range(10):
        sim.step()
    t0, solve = time.perf_counter(), 0.0
    for _ in range(steps):
        solve += sim.step().seconds
    dt = (time.perf_counter() - t0) / steps
    return 1 / dt, 1000 * dt, 1000 * solve / steps


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args()
    print(f"Machine: `{describe()}`. Command: `python benchmarks/flow_steps.py --steps "
          f"{args.steps}` (410 x 256 cells, MG-PCG to rtol 1e-6, 20000 tracers).\n")
    print("| hot loops | steps/s | ms per step | of which the pressure solve [ms] |")
    print("|---|---|---|---|")
    for name, cls in (("core (Rust)", flow.FlowSimulation), ("NumPy", NumPySimulation)):
        r, ms, solve = rate(cls, args.steps)
        print(f"| {name} | {r:.1f} | {ms:.1f} | {solve:.1f} |", flush=True)


if __name__ == "__main__":
    main()
