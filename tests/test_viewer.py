"""`fieldray view` (issue 16): the server, its token, its routes, and the page
in a real headless browser (Debian's Chromium driven by Playwright)."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

import fieldray as fr

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def server():
    p = subprocess.Popen([sys.executable, "-m", "fieldray.cli", "view",
                          "dataset:marschner_lobb:48", "--no-browser", "--port", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = p.stdout.readline().strip()
    if not url.startswith("http://127.0.0.1:"):
        p.kill()
        raise AssertionError(f"no URL printed: {url!r} {p.stderr.read()[-2000:]}")
    token = url.split("token=", 1)[1]
    port = int(url.split(":")[2].split("/")[0])
    yield {"url": url, "token": token, "port": port, "base": f"http://127.0.0.1:{port}",
           "proc": p}
    p.terminate()
    p.wait(timeout=20)


def get(url):
    try:
        with urllib.request.urlopen(url, timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def post(url, body: bytes):
    req = urllib.request.Request(url, data=body, method="POST",
                                 headers={"Content-Type": "application/json"})
    return get(req)


def test_requests_without_the_token_are_refused(server):
    base, tok = server["base"], server["token"]
    for path in ("/", "/index.html", "/fieldray/state", "/fieldray/screenshot"):
        assert get(base + path)[0] == 403, path
        assert get(f"{base}{path}?token=wrong")[0] == 403, path
    assert get(f"{base}/fieldray/state?token={tok}")[0] == 200
    # The WebSocket's opening request too.
    import asyncio

    import aiohttp

    async def ws(url):
        async with aiohttp.ClientSession() as s:
            try:
                async with s.ws_connect(url):
                    return 101
            except aiohttp.WSServerHandshakeError as e:
                return e.status

    assert asyncio.run(ws(f"ws://127.0.0.1:{server['port']}/ws")) == 403


def test_binds_to_this_machine_only(server):
    """The listening socket's address is the loopback (Linux's table of TCP
    sockets), and another interface, where there is one, is refused."""
    port = server["port"]
    listening = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        with open(table) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                addr, p = local.rsplit(":", 1)
                if int(p, 16) == port and state == "0A":  # LISTEN
                    listening.append(addr)
    if not listening:
        pytest.skip("no /proc/net/tcp here to read the listening address from")
    assert listening == ["0100007F"], listening  # 127.0.0.1, and nothing else
    addrs = {a[4][0] for a in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET)}
    for other in (a for a in addrs if not a.startswith("127.")):
        with pytest.raises(OSError):
            socket.create_connection((other, port), timeout=2).close()


def test_bad_state_messages_get_an_error_and_the_server_lives_on(server):
    base, tok = server["base"], server["token"]
    url = f"{base}/fieldray/state?token={tok}"
    code, body = post(url, b"{not json")
    assert code == 400 and "not JSON" in json.loads(body)["error"]
    code, body = post(url, json.dumps({"format": "fieldray-view/1",
                                       "options": {"model": "nope"}}).encode())
    assert code == 400 and "model" in json.loads(body)["error"]
    code, body = post(url, json.dumps({"format": "fieldray-view/1",
                                       "tf": "/etc/passwd"}).encode())
    assert code == 400  # a path from the page is never opened
    assert post(url, b"x" * (2 << 20))[0] == 413
    assert get(url)[0] == 200  # still serving


def test_screenshot_is_the_api_image_of_the_same_state(server):
    base, tok = server["base"], server["token"]
    state = {"format": "fieldray-view/1",
             "camera": {"azimuth": 70.0, "elevation": 10.0, "zoom": 1.3, "pan": [0.0, 0.0]},
             "options": {"model": "ea", "shading": True, "step": 0.5, "exposure": 1.0}}
    assert post(f"{base}/fieldray/state?token={tok}", json.dumps(state).encode())[0] == 200
    code, png = get(f"{base}/fieldray/screenshot?token={tok}&w=80&h=60")
    assert code == 200
    from io import BytesIO

    from PIL import Image

    from fieldray.viewer.area import BACKGROUND

    got = np.asarray(Image.open(BytesIO(png)).convert("RGB"))
    vol = fr.datasets.marschner_lobb(48)
    tf = fr.TransferFunction.preset("bands").with_window("robust")
    want = fr.render(vol, tf, fr.Camera.orbit(vol, azimuth=70, elevation=10, zoom=1.3),
                     size=(80, 60), shading=True, background=BACKGROUND)
    np.testing.assert_array_equal(got, fr.image.to_srgb8(want)[..., :3])


def _browser():
    if CHROMIUM is None:
        pytest.skip("no chromium on this machine (apt-get install -y chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install playwright)")
    return sync_playwright, CHROMIUM


def test_page_shows_frames_and_a_drag_turns_the_camera(server):
    sync_playwright, chromium = _browser()
    base, tok = server["base"], server["token"]

    def state():
        return json.loads(get(f"{base}/fieldray/state?token={tok}")[1])

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        page = b.new_page(viewport={"width": 900, "height": 600})
        page.goto(server["url"])
        page.wait_for_function("window.fieldray && window.fieldray.frames > 0", timeout=60000)
        view = page.locator("#view")
        time.sleep(1.0)  # the still frame
        before = view.screenshot()
        cam0 = state()["camera"]
        box = view.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx, cy)
        page.mouse.down()
        for i in range(1, 11):
            page.mouse.move(cx + 12 * i, cy + 2 * i)
            time.sleep(0.03)
        page.mouse.up()
        n = page.evaluate("window.fieldray.frames")
        page.wait_for_function(f"window.fieldray.frames > {n}", timeout=30000)
        time.sleep(1.0)
        after = view.screenshot()
        cam1 = state()["camera"]
        frames = page.evaluate("window.fieldray.frames")
        b.close()
    assert cam1["azimuth"] != cam0["azimuth"]
    assert before != after
    assert frames >= 2
    assert state()["frame"]["kind"] == "still"  # the lossless frame after the drag


def _open(pw, chromium, url):
    b = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
    page = b.new_page(viewport={"width": 1000, "height": 700})
    page.goto(url)
    page.wait_for_function("window.fieldray && window.fieldray.frames > 0", timeout=60000)
    return b, page


def _settle(page, server, kind="still", timeout=30.0):
    """Wait until the server's last frame is a still one after any change."""
    t0 = time.time()
    base, tok = server["base"], server["token"]
    while time.time() - t0 < timeout:
        last = json.loads(get(f"{base}/fieldray/state?token={tok}")[1])["frame"]
        if last.get("kind") == kind:
            time.sleep(0.7)
            again = json.loads(get(f"{base}/fieldray/state?token={tok}")[1])["frame"]
            if again.get("frames") == last.get("frames"):
                return again
        time.sleep(0.2)
    raise AssertionError("no still frame")


def test_editing_a_transfer_function_point_changes_the_image_as_the_api_does(server):
    """Drag an opacity node of the editor down: the server's transfer
    function changes, the frame changes, and the view's screenshot is what
    Renderer.render gives for that transfer function."""
    sync_playwright, chromium = _browser()
    from io import BytesIO

    from PIL import Image

    from fieldray.viewer.area import BACKGROUND

    base, tok = server["base"], server["token"]
    reset = {"format": "fieldray-view/1", "tf": fr.TransferFunction.preset("bands").to_dict(),
             "camera": {"azimuth": 30.0, "elevation": 20.0, "zoom": 1.0, "pan": [0, 0]},
             "options": {"model": "ea", "shading": False, "step": 0.5, "exposure": 1.0}}
    assert post(f"{base}/fieldray/state?token={tok}", json.dumps(reset).encode())[0] == 200
    with sync_playwright() as pw:
        b, page = _open(pw, chromium, server["url"])
        _settle(page, server)
        before = page.locator("#view").screenshot()
        tf0 = json.loads(get(f"{base}/fieldray/state?token={tok}")[1])["tf"]
        # The opacity curve's handles are drawn on a canvas (8 px padding):
        # drag the highest one most of the way down.
        nodes = page.evaluate("trame.state.get('opacity_nodes')")
        value, height = max(nodes, key=lambda n: n[1])
        box = page.locator("#tf-editor .color-opacity-editor-opacity-container").bounding_box()
        pad = 8
        x = box["x"] + pad + value * (box["width"] - 2 * pad)
        y = box["y"] + box["height"] - pad - height * (box["height"] - 2 * pad)
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x, y + 10, steps=3)
        page.mouse.move(x, y + 0.7 * height * (box["height"] - 2 * pad), steps=5)
        page.mouse.up()
        time.sleep(0.5)
        _settle(page, server)
        after = page.locator("#view").screenshot()
        doc = json.loads(get(f"{base}/fieldray/state?token={tok}")[1])
        b.close()
    tf1 = fr.TransferFunction.from_dict(doc["tf"])
    assert doc["tf"]["points"] != tf0["points"]
    assert max(p[4] for p in doc["tf"]["points"]) < max(p[4] for p in tf0["points"])
    assert before != after
    vol = fr.datasets.marschner_lobb(48)
    code, png = get(f"{base}/fieldray/screenshot?token={tok}&w=96&h=72")
    got = np.asarray(Image.open(BytesIO(png)).convert("RGB"))
    cam = doc["camera"]
    want = fr.Renderer(vol, tf1, background=BACKGROUND).render(
        fr.Camera.orbit(vol, azimuth=cam["azimuth"], elevation=cam["elevation"],
                        zoom=cam["zoom"]), (96, 72), model="ea", step=0.5)
    np.testing.assert_array_equal(got, fr.image.to_srgb8(want)[..., :3])


def test_model_switch_and_slice_click_from_the_page(server):
    sync_playwright, chromium = _browser()
    base, tok = server["base"], server["token"]
    with sync_playwright() as pw:
        b, page = _open(pw, chromium, server["url"])
        _settle(page, server)
        before = page.locator("#view").screenshot()
        page.locator(".v-select", has_text="model").first.click()
        page.locator(".v-overlay .v-list-item", has_text="shadow").click()
        _settle(page, server)
        after = page.locator("#view").screenshot()
        doc = json.loads(get(f"{base}/fieldray/state?token={tok}")[1])
        p0 = page.evaluate("trame.state.get('slice_point')")
        page.locator("#slice-axial").click(position={"x": 5, "y": 5})
        page.wait_for_function(f"trame.state.get('slice_point')[0] != {p0[0]}", timeout=10000)
        p1 = page.evaluate("trame.state.get('slice_point')")
        b.close()
    assert doc["options"]["model"] == "shadow"
    assert before != after
    assert p1[0] < p0[0] and p1[1] > p0[1]  # top left of the axial slice: -x, +y


def test_coarse_level_shows_the_same_picture_at_half_resolution():
    from fieldray.viewer.area import ViewArea

    area = ViewArea(fr.datasets.marschner_lobb(64), "bands")
    area.size = (96, 96)
    full = area.frame(1.0).astype(float)
    coarse = area.frame(1.0, coarse=True).astype(float)
    assert area.coarse_renderer().volume.shape == (32, 32, 32)
    np.testing.assert_allclose(area.coarse_renderer().volume.bounds, area.volume.bounds,
                               atol=0.05)
    assert np.abs(full - coarse).mean() < 12  # the same picture, less detail
    assert not np.array_equal(full, coarse)
    area.set_transfer_function("fire")  # follows the transfer function
    f2 = area.frame(1.0, coarse=True).astype(float)
    assert np.abs(f2 - area.frame(1.0).astype(float)).mean() < 12


def test_stream_drops_to_the_coarse_level_when_a_quarter_resolution_is_too_slow():
    from fieldray.viewer.stream import MIN_SCALE, FrameStream

    class Slow:
        def report_error(self, e):
            raise e

    import asyncio

    async def go():
        s = FrameStream(Slow(), target_ms=50)
        s.scale = MIN_SCALE
        s._adapt(1.0)  # 1 s at a quarter of the pixels: far too slow
        coarse_after_slow = s.coarse
        s._adapt(0.001)  # then very fast: back to the full level
        s._adapt(0.001)
        await s.close()
        return coarse_after_slow, s.coarse

    slow, fast = asyncio.run(go())
    assert slow and not fast


def test_clip_box_and_the_view_in_the_url(server):
    base, tok = server["base"], server["token"]
    url = f"{base}/fieldray/state?token={tok}"
    view = {"format": "fieldray-view/1", "tf": fr.TransferFunction.preset("bands").to_dict(),
            "camera": {"azimuth": 45.0, "elevation": 25.0, "zoom": 1.0, "pan": [0, 0]},
            "options": {"model": "ea", "shading": False, "step": 0.5, "exposure": 1.0},
            "clip": None}
    assert post(url, json.dumps(view).encode())[0] == 200
    whole = get(f"{base}/fieldray/screenshot?token={tok}&w=64&h=64")[1]
    clipped = dict(view, clip=[[0.0, 0.5], [0.0, 1.0], [0.0, 1.0]])
    assert post(url, json.dumps(clipped).encode())[0] == 200
    half = get(f"{base}/fieldray/screenshot?token={tok}&w=64&h=64")[1]
    assert half != whole
    # The API's image of the half volume, seen from the same camera.
    from io import BytesIO

    from PIL import Image

    from fieldray.viewer.area import BACKGROUND

    vol = fr.datasets.marschner_lobb(48)
    sub = fr.Volume(np.ascontiguousarray(vol.array[:, :, :25]), spacing=vol.spacing,
                    origin=vol.origin)
    tf = fr.TransferFunction.preset("bands").with_window(vol.robust_range)
    want = fr.render(sub, tf, fr.Camera.orbit(vol, azimuth=45, elevation=25), size=(64, 64),
                     background=BACKGROUND, model="ea")
    got = np.asarray(Image.open(BytesIO(half)).convert("RGB"))
    np.testing.assert_array_equal(got, fr.image.to_srgb8(want)[..., :3])
    # A bad box changes nothing.
    bad = dict(view, clip=[[0.6, 0.5], [0, 1], [0, 1]], camera={"azimuth": 1.0})
    assert post(url, json.dumps(bad).encode())[0] == 400
    doc = json.loads(get(url)[1])
    assert doc["clip"] == [[0.0, 0.5], [0.0, 1.0], [0.0, 1.0]]
    assert doc["camera"]["azimuth"] == 45.0
    # The link carries the whole view: restored from the URL alone.
    req = urllib.request.Request(f"{base}/fieldray/link?token={tok}")

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **k):
            return None

    opener = urllib.request.build_opener(NoRedirect)
    try:
        opener.open(req, timeout=30)
        raise AssertionError("expected a redirect")
    except urllib.error.HTTPError as e:
        assert e.code == 302
        link = e.headers["Location"]
    assert link.startswith(f"/?token={tok}&view=")
    assert post(url, json.dumps(view).encode())[0] == 200  # elsewhere meanwhile
    assert get(base + link)[0] == 200
    assert json.loads(get(url)[1])["clip"] == [[0.0, 0.5], [0.0, 1.0], [0.0, 1.0]]


def test_notebook_form_serves_from_a_background_thread():
    from fieldray.viewer.app import Viewer

    v = Viewer(fr.datasets.hydrogen(16))
    url = v.start_in_background()
    assert url.startswith("http://127.0.0.1:") and f"token={v.token}" in url
    base = url.split("/?")[0]
    assert get(url)[0] == 200 and get(base + "/")[0] == 403
    doc = json.loads(get(f"{base}/fieldray/state?token={v.token}")[1])
    assert doc["format"] == "fieldray-view/1"
    try:
        import IPython.display  # noqa: F401
    except ImportError:
        pytest.skip("IPython is not installed: the inline IFrame form is not tried")
    frame = fr.view(fr.datasets.hydrogen(16), inline=True)
    assert frame.src.startswith("http://127.0.0.1:") and get(frame.src)[0] == 200


@pytest.fixture(scope="module")
def flow_server():
    p = subprocess.Popen([sys.executable, "-m", "fieldray.cli", "view", "--flow",
                          "--flow-size", "205x128", "--no-browser", "--port", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = p.stdout.readline().strip()
    if not url.startswith("http://127.0.0.1:"):
        p.kill()
        raise AssertionError(f"no URL printed: {url!r} {p.stderr.read()[-2000:]}")
    yield {"url": url, "token": url.split("token=", 1)[1], "base": url.split("/?")[0]}
    p.terminate()
    p.wait(timeout=20)


def test_flow_page_steers_the_running_simulation(flow_server):
    sync_playwright, chromium = _browser()
    base, tok = flow_server["base"], flow_server["token"]

    def status():
        return json.loads(get(f"{base}/fieldray/flow/state?token={tok}")[1])

    assert get(f"{base}/fieldray/flow/state")[0] == 403
    with sync_playwright() as pw:
        b, page = _open(pw, chromium, flow_server["url"])
        s0 = status()
        time.sleep(1.0)
        assert status()["steps"] > s0["steps"]  # it runs
        box = page.locator("#view").bounding_box()

        def at(cx, cy):  # cell -> page position (cells: y up)
            return box["x"] + cx / 205 * box["width"], box["y"] + (1 - cy / 128) * box["height"]

        # Drag the square obstacle (centre (70, 64) of 205 x 128) up and to the right.
        x, y = at(70, 64)
        page.mouse.move(x, y)
        page.mouse.down()
        for i in range(1, 9):
            page.mouse.move(x + 4 * i, y - 2 * i)
            time.sleep(0.03)
        page.mouse.up()
        time.sleep(0.5)
        s1 = status()
        assert s1["cell_types_hash"] != s0["cell_types_hash"]
        assert s1["solid_cells"] == s0["solid_cells"]  # moved, not drawn
        # Draw a new obstacle on the fluid far from it.
        x, y = at(160, 30)
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + 20, y, steps=5)
        page.mouse.up()
        time.sleep(0.5)
        s2 = status()
        assert s2["solid_cells"] > s1["solid_cells"]
        # Close an outlet from the page; pause; one step.
        page.locator("#view")  # (still there)
        page.get_by_label("right", exact=False).first.click()
        page.wait_for_function("!trame.state.get('outlets')[1]", timeout=10000)
        time.sleep(0.5)
        s3 = status()
        assert s3["outlets"] == [True, False, True] and s3["solid_cells"] > s2["solid_cells"]
        page.locator("#play").click()
        time.sleep(0.5)
        n = status()["steps"]
        time.sleep(0.5)
        assert status()["steps"] == n and not status()["playing"]
        page.locator("#step").click()
        time.sleep(1.0)
        assert status()["steps"] == n + 1
        b.close()
    code, mp4 = get(f"{base}/fieldray/flow/record?token={tok}")
    assert code == 200 and mp4[4:8] == b"ftyp", mp4[:300]


def test_touch_gestures_zoom_and_pan():
    from fieldray.viewer.area import ViewArea

    area = ViewArea(fr.datasets.hydrogen(16))
    z0 = area.orbit.zoom
    area.process_interaction_event({"type": "StartPinch", "factor": 1.0})
    area.process_interaction_event({"type": "Pinch", "factor": 2.0})
    area.process_interaction_event({"type": "EndPinch"})
    assert area.orbit.zoom == pytest.approx(2 * z0)
    area.process_interaction_event({"type": "StartPan", "translation": [0, 0]})
    area.process_interaction_event({"type": "Pan", "translation": [51.2, 0]})
    area.process_interaction_event({"type": "EndPan"})
    assert area.orbit.pan == pytest.approx((-51.2 / 512, 0.0))
    # One finger drags as the mouse does.
    a0 = area.orbit.azimuth
    area.process_interaction_event({"type": "LeftButtonPress", "x": 10, "y": 10})
    area.process_interaction_event({"type": "MouseMove", "x": 30, "y": 10})
    area.process_interaction_event({"type": "LeftButtonRelease", "x": 30, "y": 10})
    assert area.orbit.azimuth != a0


def test_malformed_and_oversized_page_messages_get_an_error_and_the_page_lives_on(server):
    sync_playwright, chromium = _browser()
    with sync_playwright() as pw:
        b, page = _open(pw, chromium, server["url"])
        requests = []
        page.on("request", lambda r: requests.append(r.url))
        page.evaluate("trame.state.set('step', 'abc')")
        page.wait_for_function("trame.state.get('error').includes('step')", timeout=10000)
        assert page.locator("#error").is_visible()
        page.evaluate("trame.state.set('opacity_nodes', Array.from({length: 100000}, "
                      "(_, i) => [i / 100000, 0.5]))")
        page.wait_for_function("trame.state.get('error').includes('at most')", timeout=20000)
        n = page.evaluate("window.fieldray.frames")
        page.evaluate("trame.state.set('step', 0.5); trame.state.set('preset', 'fire')")
        page.wait_for_function(f"window.fieldray.frames > {n}", timeout=30000)
        page.wait_for_function("trame.state.get('error') === ''", timeout=10000)
        page.reload()
        page.wait_for_function("window.fieldray && window.fieldray.frames > 0", timeout=60000)
        b.close()
    # Everything the page loads comes from the viewer itself (no CDN).
    assert requests and all(u.startswith(server["base"]) or u.startswith(("data:", "blob:"))
                            for u in requests), [u for u in requests
                                                 if not u.startswith(server["base"])]


def test_isosurface_line_drawn_over_the_histogram_drags_along_the_value_axis(server):
    sync_playwright, chromium = _browser()
    base, tok = server["base"], server["token"]
    with sync_playwright() as pw:
        b, page = _open(pw, chromium, server["url"])
        page.evaluate("trame.state.set('intervals', [])")
        page.get_by_text("+ isosurface").click()
        page.wait_for_function("trame.state.get('intervals').length == 1", timeout=10000)
        handle = page.locator("#band-0-0")
        handle.wait_for(state="visible", timeout=10000)
        hb = handle.bounding_box()
        bands = page.locator("#bands").bounding_box()
        x, y = hb["x"] + hb["width"] / 2, hb["y"] + hb["height"] / 2
        target = bands["x"] + 8 + 0.8 * (bands["width"] - 16)
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(target, y, steps=6)
        page.mouse.up()
        page.wait_for_function("trame.state.get('intervals')[0][0] > 0.7", timeout=10000)
        iv = page.evaluate("trame.state.get('intervals')[0]")
        _settle(page, server)
        doc = json.loads(get(f"{base}/fieldray/state?token={tok}")[1])
        b.close()
    assert iv[0] == iv[1] == pytest.approx(0.8, abs=0.02)  # a line: both ends move
    assert doc["tf"]["isosurfaces"][0]["value"] == pytest.approx(iv[0])


def test_touch_pinch_and_drag_in_the_browser_zoom_and_turn_the_camera(server):
    # Real touch events (Chrome DevTools' Input.dispatchTouchEvent) on the
    # page: trame-rca turns them into the area's pinch and drag events.
    sync_playwright, chromium = _browser()
    base, tok = server["base"], server["token"]

    def camera():
        return json.loads(get(f"{base}/fieldray/state?token={tok}")[1])["camera"]

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        ctx = b.new_context(viewport={"width": 900, "height": 600}, has_touch=True)
        page = ctx.new_page()
        page.goto(server["url"])
        page.wait_for_function("window.fieldray && window.fieldray.frames > 0", timeout=60000)
        box = page.locator("#view").bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        cdp = ctx.new_cdp_session(page)

        def touch(kind, points):
            cdp.send("Input.dispatchTouchEvent", {
                "type": kind, "touchPoints": [{"x": x, "y": y, "id": i}
                                              for i, (x, y) in enumerate(points)]})
            time.sleep(0.03)

        c0 = camera()
        touch("touchStart", [(cx - 20, cy), (cx + 20, cy)])
        for i in range(1, 11):  # the fingers spread: zoom in
            touch("touchMove", [(cx - 20 - 8 * i, cy), (cx + 20 + 8 * i, cy)])
        touch("touchEnd", [])
        _settle(page, server)
        c1 = camera()
        touch("touchStart", [(cx, cy)])
        for i in range(1, 11):  # one finger drags: orbit
            touch("touchMove", [(cx + 10 * i, cy)])
        touch("touchEnd", [])
        _settle(page, server)
        c2 = camera()
        b.close()
    assert c1["zoom"] > 1.2 * c0["zoom"], (c0, c1)
    assert c2["azimuth"] != c1["azimuth"], (c1, c2)


def test_garbage_websocket_messages_leave_the_server_serving(server):
    # Below the page: raw frames on the WebSocket (not msgpack, truncated
    # msgpack, text, a megabyte of noise) must not stop the server.
    import asyncio

    import aiohttp

    base, tok = server["base"], server["token"]
    rng = np.random.default_rng(3)

    garbage = [b"\x00\x01\x02garbage", b"\x93\xa4wslink",  # not msgpack, msgpack cut short
               b"\xdf\xff\xff\xff\xff", rng.bytes(1 << 20), "{not json",
               '{"wslink": "1.0", "id": "x", "method": "no.such", "args": [1, 2]}']

    async def send_garbage():
        # One connection per message: the server may close a connection that
        # sent garbage (then the next send on it would fail); it must serve on.
        async with aiohttp.ClientSession() as s:
            for msg in garbage:
                async with s.ws_connect(f"ws://127.0.0.1:{server['port']}/ws?token={tok}",
                                        max_msg_size=0) as ws:
                    try:
                        if isinstance(msg, bytes):
                            await ws.send_bytes(msg)
                        else:
                            await ws.send_str(msg)
                        await asyncio.wait_for(ws.receive(), timeout=1)
                    except (asyncio.TimeoutError, aiohttp.ClientError, ConnectionResetError):
                        pass

    asyncio.run(send_garbage())
    assert server["proc"].poll() is None  # still running
    status, body = get(f"{base}/fieldray/state?token={tok}")
    assert status == 200 and json.loads(body)["camera"]
    status, png = get(f"{base}/fieldray/screenshot?token={tok}&w=64&h=48")
    assert status == 200 and png[:8] == b"\x89PNG\r\n\x1a\n"
