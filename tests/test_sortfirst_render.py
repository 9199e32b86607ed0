"""Sort-first rendering over MPI (ch. 6): under ``mpiexec -n 2`` and ``-n 4``
every model's image equals the one-process image, culled bricks are never
read, and each rank's bricks stay within its budget."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mpirun import ENV, MPIEXEC, cam_dict, require_mpi, run_script

import fieldray as fr
from fieldray import bricks

require_mpi("sort-first tests")

SCRIPT = Path(__file__).with_name("sortfirst_render_mpi.py")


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




CASES = {
    "ea": {"model": "ea"},
    "ea_shaded_preint": {"model": "ea", "shading": True, "preintegrated": True},
    "ea_jitter": {"model": "ea", "jitter": True, "seed": 7, "step": 0.8},
    "interval": {"model": "interval"},
    "shadow": {"model": "shadow"},
    "ao": {"model": "ao", "radius": 4.0},
    "ambient": {"model": "ambient", "radius": 4.0},
}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sortfirst")
    v = _volume()
    store = tmp / "vol.zarr"
    st = bricks.write_bricked(v, store, brick=8)
    # A budget of every brick: each rank loads what its view needs (data
    # scaling), not every visible brick (the default without a budget).
    every = int(np.prod(st.nbricks)) * st.nbytes_brick
    size = (48, 40)
    cases, refs = {}, {}
    for name, opts in CASES.items():
        tf = _tf(v, iso=name == "interval")
        cams = _cameras(v)
        cases[name] = {"tf": tf.to_dict(), "options": opts, "size": size, "budget": every,
                       "cameras": [cam_dict(c) for c in cams]}
        r = fr.Renderer(v, tf, **opts)
        for i, c in enumerate(cams):
            refs[f"{name}/{i}"] = r.render(fr.Camera(**cam_dict(c)), size)
        if name == "ea":  # then another transfer function, shaded for one frame
            tf2 = fr.TransferFunction.preset("bone").resolve(v)
            cases[name]["then"] = {"tf": tf2.to_dict(), "overrides": {"shading": True}}
            r.set_transfer_function(tf2)
            refs[f"{name}/then"] = r.render(fr.Camera(**cam_dict(cams[0])), size,
                                            shading=True)
    path = tmp / "cases.json"
    path.write_text(json.dumps(cases))
    return v, store, path, refs, tmp




@pytest.mark.parametrize("n", [2, 4])
def test_every_model_equals_the_one_rank_image(scene, n):
    v, store, cases, refs, tmp = scene
    images, stats = run_script(SCRIPT, n, store, cases, out=tmp / f"out{n}.npz")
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


def _mpiexec(n, args, timeout=300):
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, *args]
    return subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=timeout)


def _exr(path):
    OpenEXR = pytest.importorskip("OpenEXR", reason="EXR output needs openexr")
    with OpenEXR.File(str(path)) as f:
        return f.channels()["RGBA"].pixels


def test_cli_under_mpiexec_writes_the_one_process_image(scene):
    v, store, cases, refs, tmp = scene
    common = ["-m", "fieldray.cli", "render", str(store), "--size", "52x44", "--tf", "bands",
              "--azimuth", "70", "--shading", "-q"]
    one = subprocess.run([sys.executable, *common, "-o", str(tmp / "one.exr")], env=ENV,
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    p = _mpiexec(3, [*common, "-o", str(tmp / "three.exr"), "--memory-budget", "4MiB",
                     "--cache", "lru"])
    assert p.returncode == 0, p.stderr
    a, b = _exr(tmp / "one.exr"), _exr(tmp / "three.exr")
    assert a[..., 3].max() > 0.2
    assert np.array_equal(a, b)


def test_budget_holds_and_a_zoomed_view_loads_a_small_part(tmp_path):
    v = fr.datasets.marschner_lobb(64)
    store = bricks.write_bricked(v, tmp_path / "ml.zarr", brick=8)
    every = int(np.prod(store.nbricks)) * store.nbytes_brick
    tf = fr.TransferFunction.preset("bands").resolve(v)
    c = np.asarray(v.center)
    # Zoomed in on a small part, nearly along y.
    cam = fr.Camera(eye=c + (0.15, -3.0, 0.1), target=c + (0.2, 0, 0.12), fov=8)
    budget = every // 5
    cases = {"zoom": {"tf": tf.to_dict(), "options": {"model": "ea"}, "size": [40, 40],
                      "budget": budget, "cameras": [cam_dict(cam)] * 2}}
    (tmp_path / "cases.json").write_text(json.dumps(cases))
    images, stats = run_script(SCRIPT, 4, store.path, tmp_path / "cases.json",
                               out=tmp_path / "out.npz")
    ref = fr.Renderer(v, tf, model="ea").render(cam, (40, 40))
    assert np.array_equal(images["zoom/0"], ref) and np.array_equal(images["zoom/1"], ref)
    for rank in stats["zoom"]:
        assert rank["peak"] <= budget
        # A small part of the bricks, and a window a small part of the volume.
        assert rank["peak"] < 0.15 * every and rank["window"] < 0.25 * v.array.nbytes, rank


def _store_with_a_visible_brick(tmp_path):
    v = fr.datasets.marschner_lobb(32)
    store = bricks.write_bricked(v, tmp_path / "s.zarr", brick=8)
    visible = np.argwhere(store.visible(fr.TransferFunction.preset("bands")))
    return store, tuple(int(k) for k in visible[len(visible) // 2])


def _chunk_file(store, key):
    files = [p for p in Path(store.path, "bricks").rglob("*")
             if p.is_file() and p.parts[-6:] == (*map(str, key), "0", "0", "0")]
    assert len(files) == 1, files
    return files[0]


@pytest.mark.parametrize("damage", ["missing", "corrupt"])
def test_a_missing_or_corrupt_brick_is_named_by_rank_zero(tmp_path, damage):
    store, key = _store_with_a_visible_brick(tmp_path)
    chunk = _chunk_file(store, key)
    if damage == "missing":
        chunk.unlink()
    else:
        chunk.write_bytes(b"\x00garbage" * 7)
    p = _mpiexec(2, ["-m", "fieldray.cli", "render", str(store.path), "-o",
                     str(tmp_path / "x.png"), "--size", "32x32", "--tf", "bands"], timeout=120)
    assert p.returncode != 0
    assert p.stderr.count("fieldray render: error:") == 1, p.stderr  # once, by rank 0
    assert str(key) in p.stderr and not (tmp_path / "x.png").exists()


def test_a_budget_below_one_brick_and_too_many_ranks_are_clear_errors(tmp_path):
    store, _ = _store_with_a_visible_brick(tmp_path)
    base = ["-m", "fieldray.cli", "render", str(store.path), "-o", str(tmp_path / "x.png"),
            "--tf", "bands"]
    p = _mpiexec(2, [*base, "--size", "32x32", "--memory-budget", "1KiB"], timeout=120)
    assert p.returncode != 0 and "--memory-budget" in p.stderr, p.stderr
    p = _mpiexec(2, [*base, "--size", "32x32", "--memory-budget", "lots"], timeout=120)
    assert p.returncode != 0 and "memory_budget" in p.stderr, p.stderr
    # Four ranks cannot split a 4x1 image into two rows.
    p = _mpiexec(4, [*base, "--size", "4x1"], timeout=120)
    assert p.returncode != 0 and p.stderr.count("fieldray render: error:") == 1, p.stderr


DIE = """
import os, signal, sys
from mpi4py import MPI
import fieldray as fr
from fieldray.sortfirst import SortFirst
comm = MPI.COMM_WORLD
sf = SortFirst(sys.argv[1], "bands", comm=comm)
if comm.rank == 1:
    how = sys.argv[2]
    def read(*key):
        if how == "raise":
            raise RuntimeError("disk on fire")
        os.kill(os.getpid(), signal.SIGTERM if how == "signal" else signal.SIGKILL)
    sf.store.read = read
try:
    sf.render(fr.Camera.orbit(sf.store.volume), (32, 32))
except Exception as e:
    if comm.rank == 0:
        print("rank 0 saw:", e, file=sys.stderr)
    sys.exit(5)
"""


@pytest.mark.parametrize("how", ["raise", "signal", "kill"])
def test_a_rank_failing_mid_frame_ends_every_rank(tmp_path, how):
    store, _ = _store_with_a_visible_brick(tmp_path)
    script = tmp_path / "die.py"
    script.write_text(DIE)
    p = _mpiexec(3, [str(script), str(store.path), how], timeout=120)  # no hang
    assert p.returncode != 0
    err = p.stdout + p.stderr
    if how == "raise":  # every rank raises; rank 0 names the rank and the error
        assert "rank 0 saw: rank 1 failed: RuntimeError: disk on fire" in err, err
    elif how == "signal":  # the dying rank names itself
        assert "rank 1 (pid" in err and "SIGTERM" in err, err
    else:  # SIGKILL: nobody can speak for it but the launcher
        assert "BAD TERMINATION" in err or "killed" in err.lower(), err


MISMATCH = """
import sys
from mpi4py import MPI
from fieldray.sortfirst import SortFirst
comm = MPI.COMM_WORLD
try:
    SortFirst(sys.argv[1], "bands" if comm.rank != 1 else "bone", comm=comm)
except ValueError as e:
    print(f"rank {comm.rank}: {e}", file=sys.stderr)
    sys.exit(4)
"""


def test_ranks_given_different_arguments_all_refuse(tmp_path):
    store, _ = _store_with_a_visible_brick(tmp_path)
    script = tmp_path / "mismatch.py"
    script.write_text(MISMATCH)
    p = _mpiexec(3, [str(script), str(store.path)], timeout=120)
    assert p.returncode != 0
    for r in range(3):  # every rank refuses, naming the odd one out
        assert f"rank {r}: sort-first: rank 1 was given a different" in p.stderr, p.stderr
