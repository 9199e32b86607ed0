"""The viewer under mpiexec (issue 16's last item, issue 18's final gather to
the viewer): every rank renders, rank 0 serves the page. Its screenshots
equal the one-process image, a new transfer function reaches every rank,
the clipping box is a clear error, a failing frame is reported while the
ranks serve on, and Ctrl-C ends every rank. Also (no MPI needed): the
slices and histogram of a lazy bricked volume never read it whole."""

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest

import fieldray as fr
from fieldray import bricks

MPIEXEC = Path(sys.executable).parent / "mpiexec"
try:
    import mpi4py  # noqa: F401
    NO_MPI = None if MPIEXEC.exists() else f"no mpiexec next to {sys.executable} " \
        "(pip install mpich)"
except ImportError:
    NO_MPI = "the viewer under mpiexec needs mpi4py (pip install mpi4py mpich)"
needs_mpi = pytest.mark.skipif(NO_MPI is not None, reason=NO_MPI or "")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# (MPICH's waiting ranks yield the 2 cores to the working ones.)
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", FIELDRAY_THREADS="1",
           MPIR_CVAR_ENABLE_HEAVY_YIELD="1", MPIR_CVAR_POLLS_BEFORE_YIELD="1")


def _volume():
    v = fr.datasets.marschner_lobb(41)
    return fr.Volume(v.array[:, :37, 3:].copy(), (1.0, 0.9, 1.1), (-3.0, 2.0, 0.5))


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer-mpi")
    v = _volume()
    return v, {plain: bricks.write_bricked(v, d / f"plain-{plain}.zarr", brick=16,
                                           plain=plain).path for plain in (True, False)}


# -- without MPI: what rank 0 reads of a lazy volume ----------------------------------------

@pytest.mark.parametrize("plain", [True, False])
def test_slices_and_histogram_of_a_lazy_store_equal_the_loaded_volumes(stores, plain):
    from fieldray.viewer import lazy, slices, tf_editor

    v, paths = stores
    lv = fr.load(paths[plain])
    assert not lv.loaded and lv.bricks is not None
    tf = fr.TransferFunction.preset("bands").with_window("robust")
    for point in [(0, 0, 0), (37.3, 12, 40), (5, 36, 20), (34, 18, 0)]:
        for view in slices.VIEWS:
            assert np.array_equal(slices.slice_rgb(lv, tf, point, view),
                                  slices.slice_rgb(v, tf, point, view)), (point, view)
    for axis in range(3):
        for i in (0, 15, 16, 17, v.shape[axis] - 1):
            assert np.array_equal(lazy.plane(lv, axis, i), np.take(v.array, i, axis=axis))
    for log in (False, True):
        assert tf_editor.histogram(lv, tf.window_of(lv), log=log) == \
            tf_editor.histogram(v, tf.window_of(v), log=log)
    for most in (1000, 7777, 60000):  # strided: the same samples as the dense path's
        assert np.array_equal(np.sort(lazy.subsample(lv, most)),
                              np.sort(v.array.ravel()[::max(1, v.array.size // most)]))
    assert not lv.loaded  # never read whole


class _Ranks:
    """A stand-in for RankRenderer: records the calls."""
    ranks = 2

    def __init__(self):
        self.calls = []

    def render(self, camera, size, **options):
        self.calls.append(("render", tuple(size), options))
        return np.zeros((size[1], size[0], 4), np.float32)

    def set_transfer_function(self, tf):
        self.calls.append(("tf", tf.name))


def test_the_area_of_the_ranks_never_reads_the_whole_volume(stores):
    from fieldray.viewer.area import ViewArea
    from fieldray.viewer.stream import MIN_SCALE, FrameStream

    lv = fr.load(stores[1][True])
    r = _Ranks()
    area = ViewArea(lv, "bands", renderer=r)
    assert r.calls == [("tf", "bands")] and area.ranks == 2 and not area.coarse_available
    area.size = (64, 48)
    area.frame(0.5, coarse=True)  # no coarse level: the reduced resolution
    assert r.calls[-1][:2] == ("render", (32, 24)) and r.calls[-1][2]["step"] == 0.5
    with pytest.raises(ValueError, match=r"clip: .*2 rank\(s\).*read the whole volume"):
        area.set_clip(((0.2, 0.8), (0, 1), (0, 1)))
    before = area.state()
    state = {**before, "tf": fr.TransferFunction.preset("fire").to_dict(),
             "clip": [[0, 1], [0, 0.5], [0, 1]]}
    with pytest.raises(ValueError, match="clip"):
        area.restore(state)
    assert area.state() == before  # checked before anything changed
    area.set_clip(None)  # the whole box is fine
    assert not lv.loaded

    async def drag():  # however slow, the stream never goes coarse
        s = FrameStream(area, target_ms=1)
        for _ in range(6):
            s._adapt(10.0)
        await s.close()
        return s.coarse, s.scale

    import asyncio

    assert asyncio.run(drag()) == (False, MIN_SCALE)


# -- under mpiexec --------------------------------------------------------------------------

def _lines(p):
    q = queue.Queue()

    def pump():
        for line in p.stdout:
            q.put(line)
        q.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return q


def _start(args, timeout=60):
    p = subprocess.Popen([str(MPIEXEC), "-n", "2", sys.executable, *args], env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    lines = _lines(p)
    try:
        url = lines.get(timeout=timeout).strip()
    except (queue.Empty, AttributeError):
        url = ""
    if not url.startswith("http://127.0.0.1:"):
        os.killpg(p.pid, signal.SIGKILL)
        raise AssertionError(f"no URL printed: {url!r} {p.stderr.read()[-3000:]}")
    port = int(url.split(":")[2].split("/")[0])
    return {"url": url, "token": url.split("token=", 1)[1], "proc": p, "lines": lines,
            "base": f"http://127.0.0.1:{port}"}


def _stop(server, marker, timeout=30):
    """SIGINT to mpiexec (as Ctrl-C): every rank ends, none is left."""
    p = server["proc"]
    t0 = time.time()
    p.send_signal(signal.SIGINT)
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        raise AssertionError(f"the ranks did not end within {timeout} s of SIGINT") from None
    seconds = time.time() - t0
    left = subprocess.run(["pgrep", "-f", marker], capture_output=True, text=True).stdout
    return p.returncode, seconds, left.split(), p.stderr.read()


@pytest.fixture(scope="module")
def server(stores):
    if NO_MPI:
        pytest.skip(NO_MPI)
    path = stores[1][True]
    s = _start(["-m", "fieldray.cli", "view", str(path), "--no-browser", "--port", "0"])
    s["path"] = str(path)
    yield s
    if s["proc"].poll() is None:
        os.killpg(s["proc"].pid, signal.SIGKILL)


def _get(url):
    try:
        with urllib.request.urlopen(url, timeout=60) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _post_state(server, state):
    req = urllib.request.Request(f"{server['base']}/fieldray/state?token={server['token']}",
                                 data=json.dumps(state).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    code, body = _get(req)
    return code, json.loads(body)


def _screenshot(server, w=80, h=60):
    from PIL import Image

    code, png = _get(f"{server['base']}/fieldray/screenshot?token={server['token']}&w={w}"
                     f"&h={h}")
    if code != 200:
        return code, json.loads(png)
    return code, np.asarray(Image.open(BytesIO(png)).convert("RGB"))


def _one_process(path, tf, camera, options, size=(80, 60), tone="clip"):
    """The image one process's viewer shows: a Renderer of the whole volume."""
    from fieldray.viewer.area import BACKGROUND
    from fieldray.viewer.orbit import Orbit

    vol = fr.load(path)
    opts = {"model": "auto", "shading": False, "step": 0.5, "exposure": 1.0, "g": 0.0,
            "radius": 8.0, "albedo": 0.9, **options}
    img = fr.Renderer(vol, tf, background=BACKGROUND).render(
        Orbit.from_dict(camera).camera(vol), size, **opts)
    return fr.image.to_srgb8(img, tone)[..., :3]


CAMERA = {"azimuth": 70.0, "elevation": 10.0, "zoom": 1.3, "pan": [0.05, -0.02]}


@needs_mpi
def test_screenshot_of_the_ranks_is_the_one_process_image(server):
    code, doc = _get(f"{server['base']}/fieldray/state?token={server['token']}")
    assert code == 200 and json.loads(doc)["ranks"] == 2
    options = {"model": "ea", "shading": True, "step": 0.5}
    code, body = _post_state(server, {"format": "fieldray-view/1", "camera": CAMERA,
                                      "options": options})
    assert code == 200, body
    code, got = _screenshot(server)
    assert code == 200, got
    tf = fr.TransferFunction.preset("bands").with_window("robust")
    want = _one_process(server["path"], tf, CAMERA, options)
    assert want.any()
    np.testing.assert_array_equal(got, want)


@needs_mpi
def test_a_new_transfer_function_reaches_every_rank(server):
    tf = fr.TransferFunction.preset("isosurface").with_window("robust")
    code, body = _post_state(server, {"format": "fieldray-view/1", "camera": CAMERA,
                                      "tf": tf.to_dict(), "options": {"model": "auto",
                                                                      "shading": True}})
    assert code == 200, body
    code, got = _screenshot(server)
    assert code == 200, got
    want = _one_process(server["path"], tf, CAMERA, {"shading": True})  # auto: interval
    np.testing.assert_array_equal(got, want)
    bands = _one_process(server["path"], fr.TransferFunction.preset("bands")
                         .with_window("robust"), CAMERA, {"shading": True})
    assert not np.array_equal(got, bands)


@needs_mpi
def test_clip_box_and_a_failing_frame_are_clear_errors_and_the_ranks_serve_on(server):
    code, body = _post_state(server, {"format": "fieldray-view/1",
                                      "clip": [[0.2, 0.8], [0, 1], [0, 1]]})
    assert code == 400 and body["error"].startswith("clip: ") and "rank" in body["error"]
    code, before = _screenshot(server)
    assert code == 200
    # Two ranks cannot split a 1x1 image: the frame fails on every rank.
    code, err = _screenshot(server, 1, 1)
    assert code == 400 and "split" in err["error"], err
    code, after = _screenshot(server)
    assert code == 200 and np.array_equal(before, after)
    code, doc = _get(f"{server['base']}/fieldray/state?token={server['token']}")
    assert json.loads(doc)["clip"] is None


@needs_mpi
def test_the_page_streams_the_ranks_frames(server):
    if CHROMIUM is None:
        pytest.skip("no chromium on this machine (apt-get install -y chromium)")
    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = b.new_page(viewport={"width": 900, "height": 600})
        page.goto(server["url"])
        page.wait_for_function("window.fieldray && window.fieldray.frames > 0", timeout=60000)
        assert page.locator("#slice-axial").get_attribute("src").startswith("data:image/png")
        assert page.locator("#clip-x_start").is_disabled()
        assert "one process only" in page.content()
        assert not page.locator("#error").is_visible()
        b.close()
    code, doc = _get(f"{server['base']}/fieldray/state?token={server['token']}")
    frame = json.loads(doc)["frame"]
    assert frame["frames"] >= 1 and frame["coarse"] is False


@needs_mpi
def test_sigint_ends_every_rank(server):
    rc, seconds, left, err = _stop(server, server["path"])
    assert left == [], f"ranks left running: {left}"
    assert seconds < 30 and rc in (0, 130), (rc, err[-2000:])


SCRIPT = """
import sys
import fieldray as fr
from mpi4py import MPI
got = fr.view(fr.load(sys.argv[1]), open_browser=False)
print(f"rank {MPI.COMM_WORLD.rank} returned {type(got).__name__}", file=sys.stderr, flush=True)
"""


@needs_mpi
def test_fieldray_view_in_a_script_under_mpiexec(stores, tmp_path):
    path = str(stores[1][False])  # (no plain array: the slices come from the bricks)
    script = tmp_path / "view_script.py"
    script.write_text(SCRIPT)
    s = _start([str(script), path])
    try:
        code, doc = _get(f"{s['base']}/fieldray/state?token={s['token']}")
        assert code == 200 and json.loads(doc)["ranks"] == 2
        code, got = _screenshot(s)
        assert code == 200
        tf = fr.TransferFunction.preset("bands").with_window("robust")
        np.testing.assert_array_equal(got, _one_process(path, tf, {}, {}))
    finally:
        rc, seconds, left, err = _stop(s, str(script))
    assert left == [] and rc == 0, (rc, left, err[-2000:])
    assert "rank 0 returned Viewer" in err and "rank 1 returned NoneType" in err, err
