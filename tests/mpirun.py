"""What the tests that start ``mpiexec`` share: the launcher next to this
Python, the environment its ranks run in on a 2-core machine, a camera as
JSON for a script under mpiexec, and running such a script."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

MPIEXEC = Path(sys.executable).parent / "mpiexec"
# One thread per rank; MPICH's waiting ranks yield the cores to the working ones.
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", FIELDRAY_THREADS="1",
           MPIR_CVAR_ENABLE_HEAVY_YIELD="1", MPIR_CVAR_POLLS_BEFORE_YIELD="1")


def require_mpi(what: str) -> None:
    """Skip the calling test module, saying so, without mpi4py or mpiexec."""
    pytest.importorskip("mpi4py", reason=f"{what} need mpi4py (pip install mpi4py mpich)")
    if not MPIEXEC.exists():
        pytest.skip(f"{what} need mpiexec next to the Python (pip install mpich)",
                    allow_module_level=True)


def cam_dict(cam) -> dict:
    """A camera as JSON (``fieldray.Camera(**d)`` makes it again)."""
    return {"eye": list(cam.eye), "target": list(cam.target), "up": list(cam.up),
            "fov": cam.fov, "orthographic": cam.orthographic,
            "ortho_height": cam.ortho_height}


def run_script(script, n: int, *args, out, timeout: int = 600):
    """``mpiexec -n n python script *args out``; the images it saved to
    ``out`` (npz) and the statistics to ``out.json``."""
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, str(script), *map(str, args), str(out)]
    p = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return np.load(out), json.loads(Path(str(out) + ".json").read_text())
