import os
import sys
import tempfile

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

# Generated ambient tables go to a scratch cache, never the user's.
os.environ["FIELDRAY_CACHE"] = tempfile.mkdtemp(prefix="fieldray-cache-")

import fieldray as fr  # noqa: E402


def blob_field(shape=(10, 12, 14), seed=0):
    """A smooth field in [0, 1]: a few Gaussian blobs on a non-cubic grid."""
    rng = np.random.default_rng(seed)
    nz, ny, nx = shape
    z, y, x = np.meshgrid(np.linspace(0, 1, nz), np.linspace(0, 1, ny), np.linspace(0, 1, nx),
                          indexing="ij")
    v = np.zeros(shape)
    for _ in range(4):
        c = rng.uniform(0.25, 0.75, 3)
        w = rng.uniform(0.12, 0.25)
        v += rng.uniform(0.5, 1.0) * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2
                                              + (z - c[2]) ** 2) / w ** 2)
    return (v / v.max()).astype(np.float32)


@pytest.fixture
def blob_volume():
    return fr.Volume(blob_field(), spacing=(1.0, 0.8, 1.3), origin=(-2.0, 1.0, 0.5))


@pytest.fixture
def smooth_tf():
    return fr.TransferFunction.from_points([
        (0.0, 0.1, 0.2, 0.9, 0.0),
        (0.3, 0.2, 0.6, 0.9, 0.05),
        (0.6, 0.9, 0.7, 0.2, 0.4),
        (1.0, 1.0, 0.3, 0.1, 0.9),
    ])
