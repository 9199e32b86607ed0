"""Run a script once per kernel path: ``FIELDRAY_SIMD=baseline`` (portable)
and ``auto`` (AVX2 + FMA where the CPU has them), each in a fresh process,
since the choice is made once per process."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np


def run_both(script: str, tmp_path, ext: str = ".npy") -> dict:
    """``{"baseline": result, "auto": result}``: the script gets an output
    path (``.npy`` or ``.npz``) as ``sys.argv[1]``; ``.npz`` results come back
    as dicts."""
    out = {}
    for mode in ("baseline", "auto"):
        path = tmp_path / f"{mode}{ext}"
        subprocess.run([sys.executable, "-c", script, str(path)], check=True,
                       env=dict(os.environ, FIELDRAY_SIMD=mode))
        loaded = np.load(path)
        out[mode] = dict(loaded) if ext == ".npz" else loaded
    return out
