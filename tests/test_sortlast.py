"""Sort-last rendering (thesis ch. 6.3, 6.6.3): the static k-d distribution,
screen rectangles and visibility order in one process, and under
``mpiexec -n 2`` and ``-n 4`` (and ``-n 3``, direct send only) the
composited image against the one-process image, with early ray termination
off on both sides.

Each segment of the whole volume's sample lattice is the one rank's whose
box holds its front sample, taken at its full length (``own=``): the
composite equals the one-rank image to float rounding (measured 6.1e-7 over
2, 3 and 4 ranks, both schemes, six cameras); the interval model walks
cells exactly (3.6e-6)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fieldray as fr
from fieldray import bricks
from fieldray.sortfirst import camera_rays, ray_box_lengths
from fieldray.sortfirst import sortlast as sl
from fieldray.sortfirst import window as win

SCRIPT = Path(__file__).with_name("sortlast_mpi.py")
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", FIELDRAY_THREADS="1")
SIZE = (48, 40)
BRICK = 8


def _volume():
    """40 x 36 x 38 samples with empty corners (bricks get culled)."""
    v = fr.datasets.marschner_lobb(40)
    a = v.array[:, :36, 2:].copy()
    z, y, x = np.indices(a.shape)
    a[(x - 19) ** 2 + (y - 18) ** 2 + (z - 20) ** 2 > 17.5 ** 2] = 0.0
    return fr.Volume(a, (1.0, 0.9, 1.1), (-3.0, 2.0, 0.5))


def _scaled(name, k):
    pts = np.array(fr.TransferFunction.preset(name).points)
    pts[:, 4] *= k
    return fr.TransferFunction(pts, normalized=True)


def _cameras(v):
    c = np.asarray(v.center)
    return [
        fr.Camera.orbit(v, 30, 20),
        fr.Camera(eye=c + (9.0, -26.0, 14.0), target=c + (4.0, 3.0, -2.0), fov=18),
        fr.Camera.orbit(v, 200, -35, orthographic=True, zoom=1.6),
        # Inside the volume: rays start in one box and cross into the others
        # in every direction.
        fr.Camera(eye=c + (2.0, -3.0, 1.0), target=c + (8.0, 10.0, -3.0), fov=70),
        fr.Camera(eye=c + (-4.0, 2.0, -5.0), target=c + (5.0, -10.0, 6.0), fov=90),
        fr.Camera(eye=c + (1.0, 1.0, 1.0), target=c + (-3.0, -2.0, 4.0), orthographic=True,
                  ortho_height=30.0),
    ]


def _cam_dict(cam):
    return {"eye": list(cam.eye), "target": list(cam.target), "up": list(cam.up),
            "fov": cam.fov, "orthographic": cam.orthographic,
            "ortho_height": cam.ortho_height}


def _lengths(shape, spacing, brick):
    """World length of each layer of bricks per array axis (z, y, x)."""
    out = []
    for n, s in zip(shape, spacing[::-1], strict=True):
        i0 = np.arange(-(-(n - 1) // brick)) * brick
        out.append((np.minimum(i0 + brick, n - 1) - i0) * s)
    return out


def _order_volume(n_ranks=2):
    """Two opaque halves of different colour, split exactly at the k-d
    split's first cut: low values (red) below it, high values (blue) from
    its face on."""
    shape, spacing = (40, 36, 38), (1.0, 0.9, 1.1)
    nb = tuple(-(-(n - 1) // BRICK) for n in shape)
    boxes, tree = sl.kd_split(np.ones(nb), n_ranks, _lengths(shape, spacing, BRICK))
    axis = tree[0]
    face = (boxes[0][1][axis] + 1) * BRICK  # rank 0's box is below the cut
    idx = np.indices(shape)[axis]
    a = np.where(idx < face, 0.2, 0.8).astype(np.float32)
    return fr.Volume(a, spacing, (-3.0, 2.0, 0.5)), axis, face


#: The order case's transfer function: red below 0.3, blue above 0.7, both
#: opaque over a few voxels.
ORDER_TF = fr.TransferFunction([[0.0, 1.0, 0.05, 0.05, 150.0], [0.3, 1.0, 0.05, 0.05, 150.0],
                                [0.7, 0.05, 0.05, 1.0, 150.0], [1.0, 0.05, 0.05, 1.0, 150.0]],
                               normalized=True)


def _order_cameras(v, axis, face):
    """From both sides along the cut's axis, and from inside either half."""
    c = np.asarray(v.center, float)
    w = 2 - axis  # world component of the array axis
    lo, hi = v.bounds
    plane = lo[w] + face * v.spacing[w]
    e = np.zeros(3)
    e[w] = 1.0
    side = np.roll(e, 1)
    cams = [
        fr.Camera(eye=c - 80 * e + 10 * side, target=c, fov=35),
        fr.Camera(eye=c + 80 * e - 10 * side, target=c, fov=35),
    ]
    p = c.copy()
    p[w] = plane - 2.5
    cams.append(fr.Camera(eye=p, target=p + 3 * e + 2 * side, fov=80))
    p[w] = plane + 3.0
    cams.append(fr.Camera(eye=p, target=p - 3 * e + 1 * side, fov=80))
    cams.append(fr.Camera(eye=c - 60 * e + 12 * side, target=c, orthographic=True,
                          ortho_height=45.0))
    return cams


#: name: (transfer function, options, tolerance on max |composite - one-rank|).
def _cases(v):
    lo, hi = v.range
    iso = fr.TransferFunction.preset("bands").resolve(v)
    iso.add_isosurface(lo + 0.55 * (hi - lo), (0.9, 0.8, 0.6), 0.7)
    return {
        "const": (fr.TransferFunction([[0, 0.8, 0.5, 0.2, 0.3], [1, 0.8, 0.5, 0.2, 0.3]],
                                      normalized=True), {}, 1e-5),
        # Low opacity ("cloud-like", Fig. 6.9's low-opacity case), with and
        # without empty-space skipping (rays enter a box's window after
        # their lattice starts: leaps must not pass them).
        "cloud": (_scaled("viridis", 1 / 40), {}, 1e-5),
        "cloud_noess": (_scaled("viridis", 1 / 40), {"empty_space_skipping": False}, 1e-5),
        "cloud_preint": (_scaled("viridis", 1 / 40), {"preintegrated": True}, 1e-5),
        "cloud_jitter": (_scaled("viridis", 1 / 40), {"jitter": True, "seed": 5,
                                                      "step": 0.8}, 1e-5),
        # High opacity with thin bands (Fig. 6.9's high-opacity case).
        "bands": (fr.TransferFunction.preset("bands"), {}, 1e-5),
        # The interval model walks cells exactly; the box faces are cell
        # faces: measured 3.6e-6.
        "interval": (iso, {"model": "interval"}, 2e-5),
    }


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    pytest.importorskip("mpi4py", reason="sort-last tests need mpi4py (pip install mpi4py "
                                         "mpich)")
    if not (Path(sys.executable).parent / "mpiexec").exists():
        pytest.skip("sort-last tests need mpiexec next to the Python (pip install mpich)")
    tmp = tmp_path_factory.mktemp("sortlast")
    v = _volume()
    store = tmp / "vol.zarr"
    bricks.write_bricked(v, store, brick=BRICK)
    cases, refs, tols = {}, {}, {}
    cams = _cameras(v)
    for name, (tf, opts, tol) in _cases(v).items():
        cases[name] = {"store": str(store), "tf": tf.to_dict(), "options": opts, "size": SIZE,
                       "cameras": [_cam_dict(c) for c in cams],
                       "compositing": ["direct-send", "binary-swap"]}
        r = fr.Renderer(v, tf, early_termination=1.0, **opts)
        refs[name] = [r.render(c, SIZE) for c in cams]
        tols[name] = tol
    ov, axis, face = _order_volume()
    ostore = tmp / "order.zarr"
    bricks.write_bricked(ov, ostore, brick=BRICK)
    ocams = _order_cameras(ov, axis, face)
    cases["order"] = {"store": str(ostore), "tf": ORDER_TF.to_dict(), "options": {},
                      "size": SIZE, "cameras": [_cam_dict(c) for c in ocams],
                      "compositing": ["direct-send", "binary-swap"]}
    r = fr.Renderer(ov, ORDER_TF, early_termination=1.0)
    refs["order"] = [r.render(c, SIZE) for c in ocams]
    tols["order"] = None
    path = tmp / "cases.json"
    path.write_text(json.dumps(cases))
    return {"v": v, "store": store, "cases": path, "refs": refs, "tols": tols, "tmp": tmp,
            "cams": cams, "order": (ov, axis, face)}


RUNS = {}


def _run(scene, n):
    if n not in RUNS:
        out = scene["tmp"] / f"out{n}.npz"
        mpiexec = Path(sys.executable).parent / "mpiexec"
        cmd = [str(mpiexec), "-n", str(n), sys.executable, str(SCRIPT), str(scene["cases"]),
               str(out)]
        p = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=900)
        assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
        RUNS[n] = (dict(np.load(out)), json.loads(Path(str(out) + ".json").read_text()))
    return RUNS[n]


def _schemes(n):
    return ["direct-send", "binary-swap"] if n & (n - 1) == 0 else ["direct-send"]


@pytest.mark.parametrize("n", [2, 3, 4])
def test_composite_matches_the_one_rank_image(scene, n):
    images, stats = _run(scene, n)
    worst = {}
    for name, tol in scene["tols"].items():
        if tol is None:
            continue
        for scheme in _schemes(n):
            for i, ref in enumerate(scene["refs"][name]):
                assert ref[..., 3].max() > 0.05, (name, i)  # the view shows the volume
                img = images[f"{name}/{scheme}/{i}"]
                assert img.shape == ref.shape and img.dtype == np.float32
                diff = float(np.abs(img - ref).max())
                worst[name] = max(worst.get(name, 0.0), diff)
                assert diff <= tol, f"{name}/{scheme} camera {i} on {n} ranks: {diff:.3g}"
    print(f"\nworst max abs difference on {n} ranks:",
          {k: f"{w:.2g}" for k, w in worst.items()})


@pytest.mark.parametrize("n", [2, 4])
def test_schemes_agree(scene, n):
    """Direct send and binary swap composite the same partial images in the
    same per-pixel order, grouped differently: equal to float rounding."""
    images, _ = _run(scene, n)
    for key, img in images.items():
        if "/direct-send/" in key:
            other = images[key.replace("/direct-send/", "/binary-swap/")]
            assert np.abs(img - other).max() <= 2e-6, key


@pytest.mark.parametrize("n", [2, 4])
def test_rays_in_one_box_are_the_one_rank_pixels(scene, n):
    """With a high-opacity banded transfer function and culled bricks, every
    pixel whose ray meets a single rank's box equals the one-rank pixel."""
    images, stats = _run(scene, n)
    store = bricks.BrickStore(scene["store"])
    lo, hi = store.brick_boxes()
    for scheme in _schemes(n):
        boxes = stats[f"bands/{scheme}"]["boxes"]
        blo = np.array([lo[tuple(a)] for a, b in boxes])
        bhi = np.array([hi[tuple(b)] for a, b in boxes])
        checked = 0
        for i, (cam, ref) in enumerate(zip(scene["cams"], scene["refs"]["bands"], strict=True)):
            py, px = np.mgrid[0:SIZE[1], 0:SIZE[0]]
            o, d = camera_rays(cam, px, py, *SIZE)
            lengths = ray_box_lengths(o, d, blo, bhi).reshape(SIZE[1], SIZE[0], -1)
            one = (lengths > 0).sum(-1) == 1
            img = images[f"bands/{scheme}/{i}"]
            diff = np.abs(img - ref).max(-1)
            assert diff[one].max(initial=0) <= 1e-5, (scheme, i, diff[one].max())
            checked += int((one & (ref[..., 3] > 0.05)).sum())
        assert checked > 200, checked  # the test sees such pixels


@pytest.mark.parametrize("n", [2, 4])
def test_compositing_order(scene, n):
    """Two opaque halves, red in front of blue from one side and blue in
    front of red from the other (and from inside each half): in the wrong
    order the far half's colour would show."""
    images, stats = _run(scene, n)
    ov, axis, face = scene["order"]
    for scheme in _schemes(n):
        # The first cut is the halves' face.
        boxes = stats[f"order/{scheme}"]["boxes"]
        assert {b[1][axis] + 1 for b in boxes if b[0][axis] == 0} == {face // BRICK}
        for i, ref in enumerate(scene["refs"]["order"]):
            img = images[f"order/{scheme}/{i}"]
            seen = ref[..., 3] > 0.9
            assert seen.sum() > 100, i
            red = ref[..., 0] > ref[..., 2]
            # The near half's colour dominates: red from below (cameras 0 and
            # 4, and 2 inside the red half), blue from above (1, and 3).
            expect_red = i in (0, 2, 4)
            assert (red[seen] == expect_red).mean() > 0.8, i
            diff = np.abs(img - ref).max(-1)
            # A swapped order gives the other colour (differences ~0.9).
            # The colour changes at the box face and the halves are opaque,
            # so splitting the segments there changes little: measured 1.6e-6.
            assert diff.max() <= 1e-4, (scheme, i, diff.max())


@pytest.mark.parametrize("n", [2, 4])
def test_each_rank_reads_its_own_bricks_once(scene, n):
    _, stats = _run(scene, n)
    store = bricks.BrickStore(scene["store"])
    cases = json.loads(scene["cases"].read_text())
    for name in ("bands", "cloud"):
        tf = fr.TransferFunction.from_dict(cases[name]["tf"]).resolve(store.volume)
        visible = store.visible(tf)
        _, unsafe = win.culled_fill(store, tf, visible)
        wanted = visible | unsafe
        if name == "bands":
            assert (~visible).sum() > 0.2 * visible.size  # a fair share is culled
        for scheme in _schemes(n):
            st = stats[f"{name}/{scheme}"]
            boxes = st["boxes"]
            assert len(boxes) == n
            cover = np.zeros(visible.shape, int)
            for a, b in boxes:
                cover[win.box_slices(a, b)] += 1
            assert (cover == 1).all(), "the boxes partition the brick grid"
            everyone = set()
            for r, rank in enumerate(st["ranks"]):
                reads = [tuple(k) for k in rank["reads"]]
                assert len(reads) == len(set(reads)), "a brick was read twice"
                assert rank["reads_after_load"] == 0, "bricks were read while rendering"
                assert {tuple(k) for k in rank["loaded"]} == set(reads)
                mine = np.zeros(visible.shape, bool)
                mine[win.box_slices(*boxes[r])] = True
                assert set(reads) == {tuple(k) for k in np.argwhere(mine & wanted)}
                everyone |= set(reads)
            assert everyone == {tuple(k) for k in np.argwhere(wanted)}
            # Balanced by visible bricks: no box holds more than half again
            # its share.
            counts = [int(visible[win.box_slices(a, b)].sum()) for a, b in boxes]
            assert max(counts) <= 1.5 * visible.sum() / n + 25, counts


@pytest.mark.parametrize("n", [2, 3, 4])
def test_reports(scene, n):
    _, stats = _run(scene, n)
    if n & (n - 1):
        assert "compositing" in stats["cloud/binary-swap"]["refused"]
        assert "power-of-two" in stats["cloud/binary-swap"]["refused"]
    for scheme in _schemes(n):
        frames = stats[f"cloud/{scheme}"]["frames"]
        for f in frames:
            for k in ("samples", "render_seconds", "composite_seconds", "bytes_sent",
                      "gather_bytes", "window_bytes", "rects"):
                assert len(f[k]) == n, k
            assert sum(f["samples"]) > 0
            assert f["gather_bytes"][0] == 0
            rects = [tuple(r) for r in f["rects"]]
            area = [max(r[2] - r[0], 0) * max(r[3] - r[1], 0) for r in rects]
            full = SIZE[0] * SIZE[1] * 16
            assert 0 < sum(f["bytes_sent"]) <= (n - 1) * full
            if scheme == "direct-send":
                # Rank r sends strip j's part of its rectangle to rank j:
                # all of its rectangle but its own strip.
                x0 = min(r[0] for r in rects)
                y0, y1 = min(r[1] for r in rects), max(r[3] for r in rects)
                rows = [y0 + (y1 - y0) * j // n for j in range(n + 1)]
                for r, rect in enumerate(rects):
                    own = sl._meet(rect, (x0, rows[r], SIZE[0], rows[r + 1]))
                    own_area = max(own[2] - own[0], 0) * max(own[3] - own[1], 0)
                    assert f["bytes_sent"][r] == 16 * (area[r] - own_area)
        # The outside cameras see some boxes on part of the image only.
        assert any(min(a) < SIZE[0] * SIZE[1] for a in
                   [[max(r[2] - r[0], 0) * max(r[3] - r[1], 0) for r in f["rects"]]
                    for f in frames[:3]])


# -- in one process -----------------------------------------------------------------------

class OneRank:
    """A communicator of one rank (what sort-last calls of it)."""

    def Get_rank(self):
        return 0

    def Get_size(self):
        return self.size

    size = 1

    def allgather(self, x):
        return [x]

    def gather(self, x, root=0):
        return [x]

    def Alltoallv(self, send, recv):
        recv[0][:] = send[0]


class Ranks(OneRank):
    def __init__(self, size):
        self.size = size


def test_one_rank_is_the_renderer_image(tmp_path):
    v = _volume()
    store = bricks.write_bricked(v, tmp_path / "v.zarr", brick=BRICK)
    tf = fr.TransferFunction.preset("bands")
    cams = _cameras(v)
    for opts in ({}, {"background": (0.1, 0.2, 0.3, 0.5), "exposure": 1.5}):
        s = sl.SortLast(store, tf, comm=OneRank(), **opts)
        r = fr.Renderer(v, tf, early_termination=1.0, **opts)
        for cam in cams:
            ref = r.render(cam, SIZE)
            img = s.render(cam, SIZE)
            # The background is put behind after compositing: 1 - (1 - T)
            # for T, a rounding.
            tol = 0 if not opts else 1e-6
            assert np.abs(img - ref).max() <= tol
        assert s.last.boxes == [((0, 0, 0), tuple(n - 1 for n in store.nbricks))]


def test_refusals(tmp_path):
    v = _volume()
    store = bricks.write_bricked(v, tmp_path / "v.zarr", brick=BRICK)
    tf = fr.TransferFunction.preset("bands")
    with pytest.raises(ValueError, match="compositing.*power-of-two.*3"):
        sl.SortLast(store, tf, comm=Ranks(3), compositing="binary-swap")
    with pytest.raises(ValueError, match="compositing"):
        sl.SortLast(store, tf, comm=OneRank(), compositing="tree")
    for model in ("shadow", "ao", "ambient"):
        with pytest.raises(ValueError, match="model.*light caches"):
            sl.SortLast(store, tf, comm=OneRank(), model=model)
    with pytest.raises(ValueError, match="shading"):
        sl.SortLast(store, tf, comm=OneRank(), shading=True)
    with pytest.raises(ValueError, match="ranks need at least"):
        sl.kd_split(np.ones((1, 2, 1)), 3)
    with pytest.raises(TypeError, match="unknown render option"):
        sl.SortLast(store, tf, comm=OneRank(), colour=1)


def test_kd_split_balances_visible_bricks():
    rng = np.random.default_rng(3)
    weight = np.zeros((6, 7, 9))
    weight[:, :, :3] = rng.random((6, 7, 3)) < 0.8  # visible bricks crowd one end
    for n in (2, 3, 4, 5, 8):
        boxes, tree = sl.kd_split(weight, n)
        assert len(boxes) == n
        cover = np.zeros(weight.shape, int)
        for a, b in boxes:
            cover[win.box_slices(a, b)] += 1
        assert (cover == 1).all()
        counts = np.array([weight[win.box_slices(a, b)].sum() for a, b in boxes])
        # Each cut is off its share by less than one layer of the box it cuts.
        assert np.abs(counts - weight.sum() / n).max() <= 7 * 6, (n, counts)
        assert sorted(sl.kd_order(tree, (True, True, True))) == list(range(n))
    # The first cut is along the longest axis (x, 9 layers), between layers
    # 1 and 2 or 2 and 3 (half of the visible bricks).
    boxes, tree = sl.kd_split(weight, 2)
    assert tree[0] == 2 and boxes[0][1][2] in (0, 1, 2)
    # World lengths decide the longest axis.
    _, tree = sl.kd_split(weight, 2, [np.full(6, 10.0), np.ones(7), np.ones(9)])
    assert tree[0] == 0


def test_kd_order_follows_the_ray_direction():
    tree = (2, (0, 0, 1), (1, 2, 3))  # x cut; below it a z cut, above it a y cut
    assert sl.kd_order(tree, (True, True, True)) == [0, 1, 2, 3]
    assert sl.kd_order(tree, (True, True, False)) == [2, 3, 0, 1]
    assert sl.kd_order(tree, (False, False, True)) == [1, 0, 3, 2]


def test_screen_rect_holds_every_ray_that_meets_the_box():
    v = _volume()
    store_lo = np.array([-3.0, 2.0, 0.5])
    rng = np.random.default_rng(0)
    py, px = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    for cam in _cameras(v):
        for _ in range(20):
            a = store_lo + rng.random(3) * 30
            b = a + rng.random(3) * 12 + 0.5
            rect = sl.screen_rect(cam, a, b, *SIZE)
            o, d = camera_rays(cam, px, py, *SIZE)
            hit = (ray_box_lengths(o, d, a[None], b[None]) > 0).reshape(SIZE[1], SIZE[0])
            inside = np.zeros_like(hit)
            inside[rect[1]:rect[3], rect[0]:rect[2]] = True
            assert not (hit & ~inside).any()
