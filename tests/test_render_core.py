"""The render core's interface: regions, single pixels, per-tile cost, and the
one-shot cache of :func:`fieldray.render`."""

from __future__ import annotations

import gc
import importlib
import weakref

import numpy as np
import pytest

import fieldray as fr

# The module (the package's ``render`` attribute is the function).
render_module = importlib.import_module("fieldray.render")

MODELS = [
    dict(model="ea"),
    dict(model="ea", preintegrated=True),
    dict(model="ea", shading=True, lights=[fr.DirectionalLight((1, -1, -1), (1, 0.8, 0.6))]),
    dict(model="shadow", cache_scale=1.0),
    dict(model="ao", radius=3.0, shading=True),
    dict(model="ambient", radius=3.0),
    dict(model="interval", reconstruction="none"),
    dict(model="interval", reconstruction="explicit", shading=True),
    dict(model="interval", reconstruction="cubic"),
]


@pytest.fixture(scope="module")
def scene():
    vol = fr.datasets.hydrogen(24)
    tf = fr.TransferFunction.preset("fire").add_interval(0.35, 0.45, (0.2, 0.9, 0.3), 2.0) \
        .add_isosurface(0.6, (0.9, 0.9, 0.9), 0.5)
    cam = fr.Camera.orbit(vol, azimuth=40, elevation=25)
    return vol, tf, cam


@pytest.mark.parametrize("opts", MODELS, ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()
                                                                 if k != "lights"))
def test_a_region_is_bitwise_the_crop_of_the_full_image(scene, opts):
    vol, tf, cam = scene
    r = fr.Renderer(vol, tf, jitter=True, seed=3, **opts)
    size = (37, 29)
    full = r.render(cam, size)
    assert full[..., 3].max() > 0.05
    for x0, y0, x1, y1 in [(5, 3, 30, 22), (17, 14, 18, 15), (0, 0, 37, 29), (36, 0, 37, 29)]:
        part = r.render(cam, size, region=(x0, y0, x1, y1))
        assert part.shape == (y1 - y0, x1 - x0, 4)
        assert np.array_equal(part.view(np.uint32), full[y0:y1, x0:x1].view(np.uint32))
    x, y = 19, 12
    assert np.array_equal(r.render_pixel(cam, size, x, y), full[y, x])


def test_tile_costs_cover_the_region_and_count_samples(scene):
    vol, tf, cam = scene
    # EA (its samples follow the step; tf's isosurfaces would pick the
    # interval model, whose cell walk does not).
    r = fr.Renderer(vol, tf, model="ea")
    assert r.tile_costs is None
    img = r.render(cam, (40, 30), region=(3, 2, 35, 27))
    c = r.tile_costs
    assert set(c.dtype.names) == {"x0", "y0", "x1", "y1", "samples", "seconds"}
    area = ((c["x1"] - c["x0"]) * (c["y1"] - c["y0"])).sum()
    assert area == 32 * 25
    assert c["x0"].min() == 3 and c["x1"].max() == 35 and c["y0"].min() == 2
    assert np.all(c["seconds"] >= 0)
    # Tiles whose pixels show the volume took samples; a tile of pure
    # background (rays missing the volume) took none.
    for t in c:
        seen = img[t["y0"] - 2:t["y1"] - 2, t["x0"] - 3:t["x1"] - 3, 3].max()
        if seen > 0:
            assert t["samples"] > 0
    # Halving the step doubles the samples (within the rays' partial ends).
    r.render(cam, (40, 30), step=0.25)
    fine = r.tile_costs["samples"].sum()
    r.render(cam, (40, 30), step=0.5)
    coarse = r.tile_costs["samples"].sum()
    assert 1.8 < fine / coarse < 2.2


@pytest.mark.parametrize("region, match", [
    ((5, 5, 5, 9), "region"),
    ((0, 0, 41, 10), "region"),
    ((0, 0, 10), "region"),
    ((-1, 0, 3, 3), "region"),
    ("all", "region"),
])
def test_bad_regions_name_the_argument(scene, region, match):
    vol, tf, cam = scene
    with pytest.raises((ValueError, TypeError), match=f"^{match}"):
        fr.Renderer(vol, tf).render(cam, (40, 30), region=region)


def test_one_shot_calls_reuse_the_last_volumes_caches(scene):
    vol, tf, cam = scene
    a = fr.render(vol, tf, cam, (24, 20), shading=True)
    cached = render_module._OneShot.renderer
    builds = dict(cached.stats)
    b = fr.render(vol, tf, cam, (24, 20), shading=True)
    assert render_module._OneShot.renderer is cached
    assert cached.stats == builds  # nothing rebuilt: normals, min/max, tables
    assert np.array_equal(a, b)
    # The same samples in another object are the same volume.
    copy = fr.Volume(vol.array.copy(), spacing=vol.spacing, origin=vol.origin)
    fr.render(copy, tf, cam, (24, 20), shading=True)
    assert render_module._OneShot.renderer is cached


def test_one_shot_cache_sees_changed_contents_and_geometry():
    arr = np.zeros((16, 16, 16), np.float32)
    arr[4:12, 4:12, 4:12] = 1.0
    cam = fr.Camera((7.5, -40, 7.5), (7.5, 7.5, 7.5), up=(0, 0, 1), fov=30)
    tf = fr.TransferFunction.from_points([(0, 1, 1, 1, 0), (1, 1, 1, 1, 2)])
    first = fr.render(arr, tf, cam, (16, 16))
    assert first[8, 8, 3] > 0.5
    # Changing the array in place must not reuse the stale empty-space grid.
    arr[:] = 0.0
    arr[0:3, 0:3, 0:3] = 1.0
    changed = fr.render(arr, tf, cam, (16, 16))
    fresh = fr.Renderer(fr.Volume(arr.copy()), tf).render(cam, (16, 16))
    assert np.array_equal(changed, fresh)
    assert changed[8, 8, 3] == 0.0
    shifted = fr.render(fr.Volume(arr, spacing=(2, 1, 1)), tf, cam, (16, 16))
    assert not np.array_equal(shifted, changed)


def test_one_shot_cache_keeps_no_volume_alive():
    vol = fr.Volume(np.random.default_rng(1).random((12, 12, 12), dtype=np.float32))
    ref = weakref.ref(vol)
    fr.render(vol, "fire", None, (8, 8))
    del vol
    gc.collect()
    assert ref() is None


def test_one_shot_cache_is_dropped_with_its_volume():
    vol = fr.Volume(np.random.default_rng(2).random((10, 10, 10), dtype=np.float32))
    fr.render(vol, "fire", None, (8, 8))
    assert render_module._OneShot.renderer is not None
    del vol
    gc.collect()
    assert render_module._OneShot.renderer is None


def test_one_shot_calls_from_several_threads_get_their_own_images(scene):
    import threading

    vol, _, cam = scene
    presets = ["fire", "bands", "cool-warm"]
    want = {p: fr.Renderer(vol, p).render(cam, (16, 12)) for p in presets}
    bad = []

    def work(p):
        for _ in range(15):
            if not np.array_equal(fr.render(vol, p, cam, (16, 12)), want[p]):
                bad.append(p)

    threads = [threading.Thread(target=work, args=(p,)) for p in presets]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert bad == []


def test_a_new_ambient_table_rebuilds_the_light_caches(scene):
    vol, _, cam = scene
    r = fr.Renderer(vol, "fire", model="ambient", radius=3.0)
    r.render(cam, (16, 12), albedo=0.9)
    again = r.render(cam, (16, 12), albedo=0.5)
    fresh = fr.Renderer(vol, "fire", model="ambient", radius=3.0).render(cam, (16, 12),
                                                                         albedo=0.5)
    assert np.array_equal(again, fresh)
    assert r.stats["radiance_builds"] == 2


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"step": 1e-30}, ValueError, "^step: "),
    ({"jitter": "no"}, TypeError, "^jitter: "),
    ({"seed": -1}, ValueError, "^seed: "),
    ({"seed": 2**70}, ValueError, "^seed: "),
    ({"seed": 1.5}, TypeError, "^seed: "),
    ({"interval_table": -1}, ValueError, "^interval_table: "),
])
def test_frame_options_are_checked_naming_the_argument(scene, kwargs, exc, match):
    vol, tf, cam = scene
    with pytest.raises(exc, match=match):
        fr.Renderer(vol, tf, model="interval").render(cam, (8, 8), **kwargs)


def test_cpu_paths_says_which_kernels_run():
    paths = fr.cpu_paths()
    assert paths == "portable" or paths.startswith(("avx2", "avx512f"))


def test_tone_curves_roll_highlights_off_and_clip_is_unchanged(tmp_path):
    from fieldray.image import linear_to_srgb, tone_map

    x = np.array([0.0, 0.18, 0.5, 1.0, 2.0, 4.0, 16.0], np.float32)
    np.testing.assert_allclose(tone_map(x, "reinhard"), x / (1 + x), rtol=1e-6)
    film = tone_map(x, "filmic")
    np.testing.assert_allclose(film[3], 2.54 / 3.16, rtol=1e-5)  # the ACES fit at 1
    for t in ("reinhard", "filmic"):
        y = tone_map(x, t)
        assert np.all(np.diff(y) > 0) and y[0] == 0  # monotone, black stays black
        assert y[5] < 1.0  # 4x over white is not clipped
    # The default keeps today's encoding: clip at 1.
    img = np.concatenate([np.full((2, 3, 3), 0.7), np.ones((2, 3, 1))], -1).astype(np.float32)
    img[0, 0, :3] = 3.0
    px = fr.to_srgb8(img)
    assert px[0, 0, 0] == 255 and px[1, 1, 0] == round(float(linear_to_srgb(0.7)) * 255)
    assert fr.to_srgb8(img, "filmic")[0, 0, 0] < 255
    with pytest.raises(ValueError, match="^tone: "):
        fr.save_image(img, tmp_path / "x.png", tone="aces")
    assert not (tmp_path / "x.png").exists()


def test_exposure_and_a_tone_curve_stop_the_ambient_model_clipping():
    """The illumination models can exceed white; exposure scales the light
    and a tone curve rolls it off (the share of clipped pixels, measured)."""
    vol = fr.datasets.turbulent_shell(48)
    light = fr.PointLight(vol.center, 2.0)
    cam = fr.Camera.orbit(vol, azimuth=40, elevation=20, zoom=1.7)
    r = fr.Renderer(vol, "fire", model="ambient", lights=[light], radius=4, background="black")
    bright = r.render(cam, (48, 48))
    half = r.render(cam, (48, 48), exposure=0.5)
    lit = bright[..., 3] > 0.5
    np.testing.assert_allclose(half[..., :3], 0.5 * bright[..., :3], rtol=1e-5, atol=1e-7)

    def clipped(img, tone):
        return float((fr.to_srgb8(img, tone)[..., :3] == 255).any(-1)[lit].mean())

    assert clipped(bright, "clip") > 0.05  # this scene saturates as it is
    assert clipped(bright, "filmic") < clipped(bright, "clip")
    assert clipped(half, "filmic") == 0.0
    with pytest.raises(ValueError, match="^exposure: "):
        r.render(cam, (8, 8), exposure=0.0)


def test_a_non_finite_pixel_is_named_and_render_pixel_shows_it(scene):
    vol, _, cam = scene
    r = fr.Renderer(vol, "fire", model="shadow", albedo=0.0, emission=3e38, exposure=10.0)
    with pytest.raises(FloatingPointError, match=r"render_pixel\(camera, size, \d+, \d+\)") as e:
        r.render(cam, (20, 16))
    x, y = (int(v) for v in str(e.value).split("render_pixel(camera, size, ")[1]
            .split(")")[0].split(", "))
    assert not np.all(np.isfinite(r.render_pixel(cam, (20, 16), x, y)))


def test_core_srgb8_is_to_srgb8():
    """The viewer's frames are converted in the core: the same bytes as
    fieldray.image.to_srgb8 (at most one level apart where float32 powers
    round differently), for every tone curve, premultiplied alpha included."""
    from fieldray import _native

    rng = np.random.default_rng(3)
    img = rng.uniform(0, 3, (37, 53, 4)).astype(np.float32)
    img[..., 3] = rng.uniform(0, 1, (37, 53))
    img[0, :5, 3] = 0  # transparent: black
    img[..., :3] *= img[..., 3:]  # premultiplied
    vol = fr.datasets.hydrogen(24)
    render = fr.render(vol, "fire", size=(40, 30), background="black")
    for tone in ("clip", "reinhard", "filmic"):
        for im in (img, render):
            got = _native.srgb8(im, tone).astype(int)
            want = fr.to_srgb8(im, tone)[..., :3].astype(int)
            assert np.abs(got - want).max() <= 1
            assert (got == want).mean() > 0.999
    with pytest.raises(ValueError, match="^tone: expected clip, reinhard or filmic"):
        _native.srgb8(img, "aces")
    with pytest.raises(ValueError, match="^image: expected an \\(h, w, 4\\)"):
        _native.srgb8(img[..., :3].copy(), "clip")
