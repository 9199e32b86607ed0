"""The Python API: volumes, transfer functions, cameras, images, data sets."""

import json

import numpy as np
import pytest

import fieldray as fr


def test_volume_geometry():
    v = fr.Volume(np.zeros((4, 5, 6), np.uint8), spacing=(0.5, 2, 3), origin=(1, 2, 3))
    assert v.shape == (4, 5, 6)
    assert v.bounds == ((1, 2, 3), (1 + 5 * 0.5, 2 + 4 * 2, 3 + 3 * 3))
    assert v.extent == 9.0
    assert v.range == (0.0, 0.0)
    assert not v.array.flags.writeable
    assert "shape=(4, 5, 6)" in repr(v)


def test_transfer_function_evaluate_and_json_round_trip(tmp_path):
    tf = fr.TransferFunction.from_points([(0, 0, 0, 0, 0), (10, 1, 0.5, 0, 4)], name="mine")
    rgb, sigma = tf.evaluate([5.0, 20.0, -1.0])
    np.testing.assert_allclose(rgb[0], [0.5, 0.25, 0])
    np.testing.assert_allclose(sigma, [2, 4, 0])
    tf.save(tmp_path / "t.json")
    assert fr.TransferFunction.load(tmp_path / "t.json") == tf
    assert json.loads((tmp_path / "t.json").read_text())["points"][1] == [10, 1, 0.5, 0, 4]


def test_opacity_points_follow_the_vtk_convention():
    tf = fr.TransferFunction.from_opacity_points([(0, 1, 1, 1, 0.5)], unit_length=2.0)
    # A slab one unit length thick has the given opacity.
    assert np.isclose(1 - np.exp(-tf.points[0, 4] * 2.0), 0.5)


def test_presets_are_normalized_and_resolve_to_the_volume_range():
    names = fr.TransferFunction.presets()
    assert {"bands", "fire", "grayscale", "bone", "isosurface", "peak"} <= set(names)
    vol = fr.Volume(np.linspace(100, 300, 27, dtype=np.float32).reshape(3, 3, 3),
                    spacing=(2, 2, 2))
    for name in names:
        tf = fr.TransferFunction.preset(name)
        assert tf.normalized and tf.domain == (0.0, 1.0)
        r = tf.resolve(vol)
        assert not r.normalized and r.domain == (100.0, 300.0)
        np.testing.assert_allclose(r.points[:, 4], tf.points[:, 4] / vol.extent)


def test_preset_rendering_is_resolution_independent():
    """Presets give optical depth per volume extent: the same object sampled
    at two resolutions renders (nearly) alike."""
    a = fr.datasets.hydrogen(32)
    b = fr.datasets.hydrogen(64)
    imgs = [fr.render(v, "fire", fr.Camera.orbit(v, zoom=2), (32, 32)) for v in (a, b)]
    assert np.abs(imgs[0] - imgs[1]).mean() < 0.01
    assert imgs[0][..., 3].max() > 0.2


def test_orbit_camera_frames_the_volume():
    v = fr.datasets.marschner_lobb(16)
    cam = fr.Camera.orbit(v, azimuth=0, elevation=0)
    np.testing.assert_allclose(cam.target, v.center, atol=1e-12)
    assert cam.eye[1] < v.center[1]  # azimuth 0 looks from -y
    img = fr.render(v, "grayscale", cam, (32, 32))
    alpha = img[..., 3]
    # The whole object is in view: the border rows and columns are empty.
    assert alpha[0].max() == 0 and alpha[-1].max() == 0 and alpha[:, 0].max() == 0
    assert alpha[16, 16] > 0
    top = fr.render(v, "grayscale", fr.Camera.orbit(v, elevation=90), (16, 16))
    assert top[8, 8, 3] > 0


def test_image_row_zero_is_the_top():
    # A volume bright only in its upper half (large z) seen from the side.
    a = np.zeros((16, 8, 8), np.float32)
    a[8:] = 1.0
    v = fr.Volume(a)
    tf = fr.TransferFunction.from_points([(0, 1, 1, 1, 0), (1, 1, 1, 1, 2)])
    img = fr.render(v, tf, fr.Camera.orbit(v, azimuth=0, elevation=0), (20, 20))
    assert img[5, 10, 3] > 0.5 and img[15, 10, 3] < 0.5


def test_png_is_srgb_and_exr_is_linear(tmp_path):
    from PIL import Image

    img = np.zeros((2, 3, 4), np.float32)
    img[0, 0] = [0.5, 0.5, 0.5, 1.0]  # linear 0.5 -> sRGB 188
    img[0, 1] = [0.25, 0.0, 0.0, 0.5]  # premultiplied: straight red 0.5, alpha 0.5
    fr.save_image(img, tmp_path / "a.png")
    px = np.asarray(Image.open(tmp_path / "a.png"))
    assert px.shape == (2, 3, 4)
    assert tuple(px[0, 0]) == (188, 188, 188, 255)
    assert tuple(px[0, 1]) == (188, 0, 0, 128)
    fr.save_image(img, tmp_path / "a.exr")
    import OpenEXR

    with OpenEXR.File(str(tmp_path / "a.exr")) as f:
        np.testing.assert_array_equal(f.channels()["RGBA"].pixels, img)


def test_gif_animation(tmp_path):
    from PIL import Image

    frames = [np.full((8, 8, 4), v, np.float32) for v in (0.1, 0.5, 1.0)]
    fr.save_animation(frames, tmp_path / "a.gif", fps=10)
    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == 3


def test_datasets_are_deterministic_and_correct():
    ml = fr.datasets.marschner_lobb(41)
    assert ml.shape == (41, 41, 41) and ml.dtype == np.float32
    assert ml.bounds == ((-1, -1, -1), (1, 1, 1))
    # Closed form at the centre (x = y = z = 0): (1 + α(1 + cos(2π fm))) / (2(1 + α)).
    assert np.isclose(ml.array[20, 20, 20], (1 + 0.25 * 2) / 2.5)
    h = fr.datasets.hydrogen(33)
    assert h.array.max() == 1.0
    assert np.isclose(h.array[16, 16, 16], 0.0)  # ψ vanishes at the nucleus
    a = fr.datasets.c60_atoms()
    d = np.linalg.norm(a[:, None] - a[None], axis=2)
    nearest = np.sort(d, axis=1)[:, 1:4]
    # Every carbon has three neighbours at ~1.4 Å (C60 bonds: 1.40 and 1.45 Å).
    assert np.all((nearest > 1.3) & (nearest < 1.55))
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 3.55)
    b1 = fr.datasets.bucky_ball(24)
    b2 = fr.datasets.bucky_ball(24)
    assert np.array_equal(b1.array, b2.array)
    s = fr.datasets.turbulent_shell(32, seed=4)
    assert np.array_equal(s.array, fr.datasets.turbulent_shell(32, seed=4).array)
    assert not np.array_equal(s.array, fr.datasets.turbulent_shell(32, seed=5).array)
    assert fr.datasets.hydrogen(16, dtype=np.uint8).dtype == np.uint8
    with pytest.raises(ValueError, match="n:"):
        fr.datasets.hydrogen(2)


def test_presets_span_a_robust_window_when_asked():
    rng = np.random.default_rng(1)
    a = rng.random((32, 32, 32)).astype(np.float32)
    a[0, 0, :5] = 1000.0  # a few outlying voxels (fewer than 0.1 %)
    vol = fr.Volume(a)
    lo, hi = vol.robust_range
    assert lo == pytest.approx(np.percentile(a, 0.1)) and hi == pytest.approx(
        np.percentile(a, 99.9))
    assert hi < 2  # the outliers are outside the window
    tf = fr.TransferFunction.preset("fire")
    full = tf.resolve(vol).points[:, 0]
    robust = tf.with_window("robust").resolve(vol).points[:, 0]
    np.testing.assert_allclose(full[[0, -1]], vol.range)
    np.testing.assert_allclose(robust[[0, -1]], (lo, hi))
    fixed = tf.with_window((0.0, 0.5)).resolve(vol).points[:, 0]
    np.testing.assert_allclose(fixed[[0, -1]], (0.0, 0.5))
    back = fr.TransferFunction.from_dict(tf.with_window("robust").to_dict())
    assert back.window == "robust" and back == tf.with_window("robust") and back != tf
    with pytest.raises(ValueError, match="^window: expected 'full', 'robust' or"):
        tf.with_window("percentile")
    with pytest.raises(ValueError, match="^window: expected lo < hi"):
        tf.with_window((1, 1))
    # The picture: with the full range the data sit in the preset's first 0.1 %.
    cam = fr.Camera.orbit(vol)
    dark = fr.render(vol, tf, cam, size=(32, 32), background="black")
    bright = fr.render(vol, tf.with_window("robust"), cam, size=(32, 32), background="black")
    assert bright[..., :3].mean() > 5 * dark[..., :3].mean()


def test_isosurface_preset_is_opaque_where_a_dvr_peak_leaves_pinholes():
    """Issue 15: the old `isosurface` preset (now `peak`, a DVR peak) renders
    a see-through lace on MRI-like data even pre-integrated; the preset is
    now the interval model's scale-invariant isosurface (ch. 5), chosen by
    model='auto'."""
    from scipy import ndimage

    vol = fr.datasets.head(96, stripped=True)
    cam = fr.Camera.view(vol, "left")

    def see_through(tf, **opts):
        a = fr.render(vol, tf, cam, size=(160, 160), shading=True, **opts)[..., 3]
        inside = ndimage.binary_erosion(ndimage.binary_fill_holes(a > 0.5), iterations=3)
        return float((a[inside] < 0.95).mean())

    assert see_through("isosurface") == 0.0
    assert see_through("peak", preintegrated=True) > 0.01
    assert see_through("peak") > 0.01
    # 'auto' follows the transfer function of each frame.
    r = fr.Renderer(vol, "isosurface")
    assert r.render(cam, (8, 8)).shape == (8, 8, 4)
    r.set_transfer_function("peak")
    r.render(cam, (8, 8), preintegrated=True)  # EA again: pre-integration allowed
    with pytest.raises(ValueError, match="^preintegrated: expected False with model=.interval"):
        r.render(cam, (8, 8), preintegrated=True, model="interval")


def test_head_phantom_faces_anterior_with_a_left_lesion():
    vol = fr.datasets.head(64)
    a = vol.array  # [z, y, x], RAS: x to the right, y anterior
    nose_y = np.argmax(a[:, :, 32].max(axis=0) > 0.5 * a.max())
    assert a[:, 40:, 32].max() > 0.5 and nose_y < 40  # tissue reaches further anterior
    zz, yy, xx = np.unravel_index(np.argmax(a), a.shape)
    assert xx < 32 and a.max() == 1.0  # the brightest spot, the lesion, is on the left
    assert fr.datasets.head(64, stripped=True).array[:, 60:, :].max() < 0.1  # no nose
