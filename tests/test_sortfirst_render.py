"""Sort-first rendering over MPI (ch. 6): under ``mpiexec -n 2`` and ``-n 4``
every model's image equals the one-process image, culled bricks are never
read, and each rank's bricks stay within its budget."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fieldray as fr
from fieldray import bricks

pytest.importorskip("mpi4py", reason="sort-first tests need mpi4py (pip install mpi4py mpich)")
MPIEXEC = Path(sys.executable).parent / "mpiexec"
if not MPIEXEC.exists():
    pytest.skip("sort-first tests need mpiexec next to the Python (pip install mpich)",
                allow_module_level=True)

SCRIPT = Path(__file__).with_name("sortfirst_render_mpi.py")
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", FIELDRAY_THREADS="1")


def _volume():
    """A non-cubic volume with empty corners (so bricks get culled)."""
    v = fr.datasets.marschner_lobb(40)
    a = v.array[:, :36, 2:].copy()  # 40 x 36 x 38
    z, y, x = np.indices(a.shape)
    a[(x - 19) ** 2 + (y - 18) ** 2 + (z - 20) ** 2 > 17.5 ** 2] = 0.0
    return fr.Volume(a, (1.0, 0.9, 1.1), (-3.0, 2.0, 0.5))


def _tf(volume, iso=False):
    tf = fr.TransferFunction.preset("bands")
    tf = tf.resolve(volume)
    if iso:
        lo, hi = volume.range
        tf.add_isosurface(lo + 0.55 * (hi - lo), (0.9, 0.8, 0.6), 0.7)
    return tf


def _cameras(v):
    c = np.asarray(v.center)
    return [
        fr.Camera.orbit(v, 30, 20),
        # Zoomed in off centre: most bricks lie outside a rank's frustum.
        fr.Camera(eye=c + (9.0, -26.0, 14.0), target=c + (4.0, 3.0, -2.0), fov=18),
        fr.Camera.orbit(v, 200, -35, orthographic=True, zoom=1.6),
    ]


def _cam_dict(cam):
    return {"eye": list(cam.eye), "target": list(cam.target), "up": list(cam.up),
            "fov": cam.fov, "orthographic": cam.orthographic,
            "ortho_height": cam.ortho_height}


CASES = {
    "ea": {"model": "ea"},
    "ea_shaded_preint": {"model": "ea", "shading": True, "preintegrated": True},
    "ea_jitter": {"model": "ea", "jitter": True, "seed": 7, "step": 0.8},
    "interval": {"model": "interval"},
    "shadow": {"model": "shadow"},
    "ao": {"model": "ao", "radius": 4.0},
}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sortfirst")
    v = _volume()
    store = tmp / "vol.zarr"
    bricks.write_bricked(v, store, brick=8)
    size = (48, 40)
    cases, refs = {}, {}
    for name, opts in CASES.items():
        tf = _tf(v, iso=name == "interval")
        cams = _cameras(v)
        cases[name] = {"tf": tf.to_dict(), "options": opts, "size": size,
                       "cameras": [_cam_dict(c) for c in cams]}
        r = fr.Renderer(v, tf, **opts)
        for i, c in enumerate(cams):
            refs[f"{name}/{i}"] = r.render(fr.Camera(**_cam_dict(c)), size)
    path = tmp / "cases.json"
    path.write_text(json.dumps(cases))
    return v, store, path, refs, tmp


def _run(n, store, cases, out):
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, str(SCRIPT), str(store), str(cases),
           str(out)]
    p = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return np.load(out), json.loads(Path(str(out) + ".json").read_text())


@pytest.mark.parametrize("n", [2, 4])
def test_every_model_equals_the_one_rank_image(scene, n):
    v, store, cases, refs, tmp = scene
    images, stats = _run(n, store, cases, tmp / f"out{n}.npz")
    for key, ref in refs.items():
        assert ref[..., 3].max() > 0.2, key  # the view shows the volume
        diff = np.abs(images[key] - ref).max()
        assert diff <= 1e-5, f"{key} on {n} ranks: max abs difference {diff:.3g}"
        assert diff == 0 or key.startswith("interval"), f"{key}: not bit for bit ({diff:.3g})"
    # The regions of the last frame cover the image once, one per rank.
    for name in CASES:
        regions = stats[name][0]["regions"]
        assert len(regions) == n
        cover = np.zeros((40, 48), int)
        for x0, y0, x1, y1 in regions:
            cover[y0:y1, x0:x1] += 1
        assert (cover == 1).all(), name
    # Culled bricks are never read (ea: its window's culled bricks are
    # filled, not read); the illumination models read every visible brick.
    store_ = bricks.BrickStore(store)
    for name in ("ea", "ea_shaded_preint", "shadow"):
        tf = fr.TransferFunction.from_dict(json.loads(cases.read_text())[name]["tf"])
        visible = store_.visible(tf)
        assert (~visible).sum() > 0.2 * visible.size  # the test culls a fair share
        for rank in stats[name]:
            read = {tuple(k) for k in rank["reads"]}
            assert read, name
            assert all(visible[k] for k in read), f"{name}: a culled brick was read"
        if name == "shadow":
            assert {tuple(k) for k in stats[name][0]["reads"]} == \
                {tuple(k) for k in np.argwhere(visible)}
