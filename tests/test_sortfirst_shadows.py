"""Shadows with hybrid partitioning (thesis Section 6.5.2): the light's
image split across ranks, pieces of the volume clipped at the light
frustum's planes, partial images composited by direct send in each pixel's
order of entry. The composite equals the one-rank image (early termination
off) under ``mpiexec -n 2`` and ``-n 4``, and each rank reads only the
bricks near its piece."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mpirun import ENV, MPIEXEC, cam_dict, run_script

import fieldray as fr
from fieldray import bricks
from fieldray.sortfirst import shadows as sh

SCRIPT = Path(__file__).with_name("sortfirst_shadows_mpi.py")


def _volume(n=40):
    """Marschner–Lobb in a ball, the corners empty (culled bricks)."""
    v = fr.datasets.marschner_lobb(n)
    a = v.array[:, :n - 4, 2:].copy()
    z, y, x = np.indices(a.shape)
    c = np.array(a.shape) / 2
    a[(x - c[2]) ** 2 + (y - c[1]) ** 2 + (z - c[0]) ** 2 > (0.45 * n) ** 2] = 0.0
    return fr.Volume(a, (1.0, 0.9, 1.1), (-3.0, 2.0, 0.5))


def _tf(v):
    return fr.TransferFunction.preset("bands").resolve(v)


LIGHTS = {
    "diagonal": [("directional", (0.45, 0.6, -0.66))],
    "axis": [("directional", (0.0, 0.0, 1.0))],
    "point": [("point", (60.0, -30.0, 45.0))],
}


def _light(spec):
    kind, value = spec
    return fr.DirectionalLight(value) if kind == "directional" else fr.PointLight(value)


# -- without MPI: the pieces and their compositing ------------------------------------


@pytest.mark.parametrize("name", sorted(LIGHTS))
@pytest.mark.parametrize("n", [2, 5, 9])
def test_the_pieces_of_a_light_partition_hold_every_point_once(name, n):
    v = _volume()
    light = _light(LIGHTS[name][0])
    lo, hi = v.bounds
    view = sh.light_view(light, lo, hi)
    regions = sh.light_regions(view, np.asarray(lo)[None], np.asarray(hi)[None], [1.0], n)
    pieces = [sh.piece(view, r) for r in regions]
    rng = np.random.default_rng(1)
    pts = rng.uniform(np.asarray(lo) - 2, np.asarray(hi) + 2, (20000, 3)).astype(np.float32)
    # Points on the shared planes: the two sides must still split them.
    m, c = view.column(regions[0][2])
    inside = np.zeros(len(pts), int)
    for hs in pieces:
        ok = np.ones(len(pts), bool)
        for normal, offset, closed in hs:
            d = pts @ np.asarray(normal, np.float32)
            ok &= (d <= np.float32(offset)) if closed else (d < np.float32(offset))
        inside += ok
    assert (inside == 1).all(), np.bincount(inside)
    assert m.dtype == np.float32


def test_a_point_light_inside_the_volume_and_several_lights_are_not_split():
    v = _volume()
    lo, hi = v.bounds
    assert sh.light_view(fr.PointLight(v.center), lo, hi) is None
    two = {"lights": [fr.DirectionalLight((1, 0, 0)), fr.DirectionalLight((0, 1, 0))]}
    assert "several lights" in sh.HybridShadows.supported(two, lo, hi)
    assert sh.HybridShadows.supported({}, lo, hi) is None  # the default light


@pytest.mark.parametrize("name", sorted(LIGHTS))
def test_pieces_composited_by_entry_order_are_the_whole_image(name):
    """One process: each piece rendered with ``own=`` over the whole volume,
    composited in each pixel's order of entry, equals the full frame."""
    v = _volume()
    tf = _tf(v)
    r = fr.Renderer(v, tf, model="shadow", lights=[_light(LIGHTS[name][0])],
                    early_termination=1.0, shading=True)
    lo, hi = v.bounds
    view = sh.light_view(_light(LIGHTS[name][0]), lo, hi)
    regions = sh.light_regions(view, np.asarray(lo)[None], np.asarray(hi)[None], [1.0], 4)
    pieces = [sh.piece(view, reg) for reg in regions]
    wrong = []
    for cam in (fr.Camera.orbit(v, 30, 20), fr.Camera.orbit(v, 250, -60, orthographic=True)):
        ref = r.render(cam, (48, 40))
        full = (0, 0, 48, 40)
        parts = {i: (full, r.render(cam, (48, 40), own=p)) for i, p in enumerate(pieces)}
        assert sum(p[1][..., 3].max() > 0.1 for p in parts.values()) >= 2  # pieces overlap
        out = sh.composite_by_entry(parts, full, pieces, cam, 48, 40, np.asarray(lo),
                                    np.asarray(hi))
        assert ref[..., 3].max() > 0.5
        assert np.abs(out - ref).max() <= 1e-5
        # Composited in one fixed order for every pixel, they do not.
        for order in ([0, 1, 2, 3], [3, 2, 1, 0]):
            acc = np.zeros_like(ref)
            for i in order:
                acc = acc + (1 - acc[..., 3:]) * parts[i][1]
            wrong.append(np.abs(acc - ref).max())
    assert max(wrong) > 1e-3, wrong


def test_a_window_with_the_whole_volumes_domain_has_the_whole_volumes_shadow_cache():
    """The transmittance cache of a window lies on the whole volume's cache
    lattice with light entering at the whole volume's faces: the window's
    pixels are the whole volume's, bit for bit, where its piece lies."""
    v = _volume()
    tf = _tf(v)
    light = fr.DirectionalLight((0.0, 0.3, 1.0))
    whole = fr.Renderer(v, tf, model="shadow", lights=[light], early_termination=1.0)
    lo, hi = v.bounds
    view = sh.light_view(light, lo, hi)
    regions = sh.light_regions(view, np.asarray(lo)[None], np.asarray(hi)[None], [1.0], 3)
    piece = sh.piece(view, regions[0])
    # The window: voxels near the piece (a box), the rest of the volume absent.
    nz, ny, nx = v.shape
    zz, yy, xx = np.meshgrid(*(np.arange(n) for n in v.shape), indexing="ij")
    sp, org = np.asarray(v.spacing), np.asarray(v.origin)
    pts = np.stack([xx, yy, zz], -1) * sp + org
    normals, offsets = sh.inward(piece, 4.0)
    near = np.all(pts @ normals.T >= offsets, axis=-1)
    idx = np.argwhere(near)
    v0, v1 = idx.min(0), idx.max(0)
    assert np.prod(v1 - v0 + 1) < 0.8 * v.array.size  # a real part of the volume
    block = v.array[v0[0]:v1[0] + 1, v0[1]:v1[1] + 1, v0[2]:v1[2] + 1].copy()
    win = fr.Volume(block, v.spacing, tuple(org + v0[::-1] * sp))
    part = fr.Renderer(win, tf, model="shadow", lights=[light], early_termination=1.0)
    cam = fr.Camera.orbit(v, 40, 25)
    a = whole.render(cam, (40, 40), own=piece)
    b = part.render(cam, (40, 40), own=piece, domain=v)
    assert a[..., 3].max() > 0.3
    assert np.array_equal(a, b)


def test_bad_own_and_shadows_arguments_are_clear_errors():
    v = _volume(24)
    tf = _tf(v)
    with pytest.raises(ValueError, match="own"):
        fr.Renderer(v, tf, model="ambient").render(None, (8, 8),
                                                   own=[((1.0, 0, 0), 0.0, False)])
    with pytest.raises(ValueError, match="own"):
        fr.Renderer(v, tf, model="shadow").render(None, (8, 8),
                                                  own=[((0.0, 0, 0), 0.0, False)])
    with pytest.raises(TypeError, match="own"):
        fr.Renderer(v, tf, model="shadow").render(None, (8, 8), own=[(1.0, 2.0)])


# -- under MPI -----------------------------------------------------------------------




def _cameras(v):
    c = np.asarray(v.center)
    return [
        fr.Camera.orbit(v, 30, 20),
        # Zoomed in off centre, looking across the light's pieces.
        fr.Camera(eye=c + (9.0, -26.0, 14.0), target=c + (4.0, 3.0, -2.0), fov=18),
        fr.Camera.orbit(v, 200, -35, orthographic=True, zoom=1.6),
        fr.Camera.orbit(v, 95, 70),
    ]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    pytest.importorskip("mpi4py", reason="hybrid shadows need mpi4py (pip install mpi4py mpich)")
    if not MPIEXEC.exists():
        pytest.skip("hybrid shadows need mpiexec next to the Python (pip install mpich)")
    tmp = tmp_path_factory.mktemp("shadows")
    v = _volume()
    st = bricks.write_bricked(v, tmp / "vol.zarr", brick=8)
    tf = _tf(v)
    visible = st.visible(tf)
    every_visible = int(visible.sum()) * st.nbytes_brick
    size = (48, 40)
    cams = _cameras(v)
    cases, refs = {}, {}
    specs = {
        # A budget one brick short of the visible bricks: "auto" splits the
        # light's image.
        "diagonal": {"lights": LIGHTS["diagonal"], "options": {"model": "shadow"},
                     "budget": every_visible - st.nbytes_brick},
        "axis_shaded": {"lights": LIGHTS["axis"], "shadows": "hybrid",
                        "options": {"model": "shadow", "shading": True, "step": 0.7}},
        "point": {"lights": LIGHTS["point"], "shadows": "hybrid",
                  "options": {"model": "shadow", "g": 0.4, "cache_scale": 0.4}},
    }
    for name, spec in specs.items():
        cases[name] = dict(spec, tf=tf.to_dict(), size=size,
                           cameras=[cam_dict(c) for c in cams])
        r = fr.Renderer(v, tf, lights=[_light(s) for s in spec["lights"]],
                        early_termination=1.0, **spec["options"])
        for i, c in enumerate(cams):
            refs[f"{name}/{i}"] = r.render(fr.Camera(**cam_dict(c)), size)
    path = tmp / "cases.json"
    path.write_text(json.dumps(cases))
    return v, st, path, refs, tmp, visible




@pytest.mark.parametrize("n", [2, 4])
def test_hybrid_shadows_equal_the_one_rank_image_and_load_part_of_the_volume(scene, n):
    v, st, cases, refs, tmp, visible = scene
    images, stats = run_script(SCRIPT, n, st.path, cases, out=tmp / f"out{n}.npz")
    for key, ref in refs.items():
        assert ref[..., 3].max() > 0.2, key
        diff = np.abs(images[key] - ref).max()
        assert diff <= 1e-5, f"{key} on {n} ranks: max abs difference {diff:.3g}"
    every_visible = int(visible.sum()) * st.nbytes_brick
    for name, s in stats.items():
        for f in s["frames"]:
            assert f["hybrid"], name  # the light's image was split
            cover = np.zeros((40, 48), int)
            for x0, y0, x1, y1 in f["regions"]:
                cover[y0:y1, x0:x1] += 1
            assert (cover == 1).all(), name
            # Each rank holds its piece's bricks, not every visible brick.
            assert max(f["needed"]) < every_visible, (name, f["needed"], every_visible)
            if name == "diagonal":
                assert max(f["resident"]) < every_visible
        reads = [{tuple(k) for k in rank["reads"]} for rank in s["ranks"]]
        for r in reads:
            assert r and all(visible[k] for k in r), f"{name}: a culled brick was read"
        # The light's frustum pieces share bricks at their planes (Fig. 6.7a),
        # and the camera moving reads nothing again.
        assert set.intersection(*reads) or n > 2, name
        for rank in s["ranks"]:
            assert len(rank["reads"]) == len({tuple(k) for k in rank["reads"]}), name


def test_four_pieces_of_a_larger_volume_each_read_well_under_half_of_it(tmp_path):
    """Data scaling: with 12³ bricks of 8 voxels and the light along an axis,
    each of 4 ranks reads the bricks of its quarter of the light's image and
    a margin, not the volume, and the image is still the one-rank image."""
    if not MPIEXEC.exists():
        pytest.skip("hybrid shadows need mpiexec next to the Python (pip install mpich)")
    v = fr.datasets.marschner_lobb(96)
    st = bricks.write_bricked(v, tmp_path / "ml.zarr", brick=8)
    tf = _tf(v)
    visible = st.visible(tf)
    cam = fr.Camera.orbit(v, 35, 25)
    lights = [("directional", (0.0, 0.05, 1.0))]
    cases = {"big": {"lights": lights, "shadows": "hybrid", "options": {"model": "shadow"},
                     "tf": tf.to_dict(), "size": [40, 40], "cameras": [cam_dict(cam)]}}
    (tmp_path / "cases.json").write_text(json.dumps(cases))
    images, stats = run_script(SCRIPT, 4, st.path, tmp_path / "cases.json",
                               out=tmp_path / "out.npz")
    ref = fr.Renderer(v, tf, model="shadow", lights=[_light(lights[0])],
                      early_termination=1.0).render(cam, (40, 40))
    assert ref[..., 3].max() > 0.2
    assert np.abs(images["big/0"] - ref).max() <= 1e-5
    per_rank = [len(rank["reads"]) for rank in stats["big"]["ranks"]]
    assert max(per_rank) < 0.5 * visible.sum(), (per_rank, int(visible.sum()))
    assert sum(per_rank) > visible.sum()  # bricks at the planes are shared


def _exr(path):
    OpenEXR = pytest.importorskip("OpenEXR", reason="EXR output needs openexr")
    with OpenEXR.File(str(path)) as f:
        return f.channels()["RGBA"].pixels


def test_cli_hybrid_shadows_write_the_one_process_image(scene):
    v, st, cases, refs, tmp, visible = scene
    common = ["-m", "fieldray.cli", "render", str(st.path), "--size", "44x36", "--tf", "bands",
              "--model", "shadow", "--azimuth", "70", "--light", "dir:0.4,0.5,-0.7", "-q"]
    one = subprocess.run([sys.executable, *common, "-o", str(tmp / "one.exr"),
                          "--early-termination", "1"], env=ENV, capture_output=True,
                         text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    cmd = [str(MPIEXEC), "-n", "3", sys.executable, *common, "-o", str(tmp / "three.exr"),
           "--shadows", "hybrid"]
    p = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    a, b = _exr(tmp / "one.exr"), _exr(tmp / "three.exr")
    assert a[..., 3].max() > 0.2
    assert np.abs(a - b).max() <= 1e-5
    # Two lights cannot be split in one light's image: one clear error.
    cmd = [str(MPIEXEC), "-n", "2", sys.executable, *common, "-o", str(tmp / "two.exr"),
           "--shadows", "hybrid", "--light", "dir:0,0,1"]
    p = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert p.returncode != 0 and p.stderr.count("fieldray render: error:") == 1, p.stderr
    assert "shadows" in p.stderr and "several lights" in p.stderr, p.stderr
    assert not (tmp / "two.exr").exists()
