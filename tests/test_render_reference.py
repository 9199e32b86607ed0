"""The Rust ray caster against the independent NumPy reference."""

import numpy as np
import pytest

import fieldray as fr
import reference

W, H = 26, 20


def cameras(vol):
    yield fr.Camera.orbit(vol, azimuth=35, elevation=25)
    yield fr.Camera.orbit(vol, azimuth=-110, elevation=-40, zoom=1.6)
    yield fr.Camera.orbit(vol, azimuth=70, elevation=10, orthographic=True)
    # Eye inside the volume.
    c = np.asarray(vol.center)
    yield fr.Camera(c + [0.3, -0.2, 0.1], c + [5, 3, 1], up=(0, 0, 1), fov=80)


@pytest.mark.parametrize("dtype", [np.float32, np.uint8, np.uint16])
def test_unshaded_matches_reference(blob_volume, smooth_tf, dtype):
    a = blob_volume.array
    if dtype != np.float32:
        scale = np.iinfo(dtype).max
        a = np.round(a * scale).astype(dtype)
        pts = smooth_tf.points.copy()
        pts[:, 0] *= scale
        tf = fr.TransferFunction(pts)
    else:
        tf = smooth_tf
    vol = fr.Volume(a, spacing=blob_volume.spacing, origin=blob_volume.origin)
    for cam in cameras(vol):
        img = fr.render(vol, tf, cam, (W, H), step=0.4, early_termination=2.0)
        ref = reference.render(vol, tf.points, cam, W, H, step=0.4)
        assert img.shape == (H, W, 4) and img.dtype == np.float32
        assert ref[..., 3].max() > 0.3, "the test scene must be visible"
        np.testing.assert_allclose(img, ref, atol=5e-5)


def test_shaded_matches_reference(blob_volume, smooth_tf):
    sh = fr.Shading(ambient=0.2, diffuse=0.6, specular=0.4, shininess=16)
    for cam in cameras(blob_volume):
        img = fr.render(blob_volume, smooth_tf, cam, (W, H), step=0.4, shading=sh,
                        early_termination=2.0)
        ref = reference.render(blob_volume, smooth_tf.points, cam, W, H, step=0.4,
                               shading=(0.2, 0.6, 0.4, 16))
        np.testing.assert_allclose(img, ref, atol=5e-5)
        unshaded = fr.render(blob_volume, smooth_tf, cam, (W, H), step=0.4,
                             early_termination=2.0)
        assert np.abs(unshaded - img).max() > 0.02, "shading must change the image"


def test_preintegrated_matches_reference(blob_volume, smooth_tf):
    for cam in cameras(blob_volume):
        img = fr.render(blob_volume, smooth_tf, cam, (W, H), step=1.5, preintegrated=True,
                        early_termination=2.0)
        ref = reference.render(blob_volume, smooth_tf.points, cam, W, H, step=1.5,
                               preintegrated=True)
        np.testing.assert_allclose(img, ref, atol=1e-3)


def test_background_is_composited_behind(blob_volume, smooth_tf):
    cam = fr.Camera.orbit(blob_volume, zoom=0.5)
    bg = (0.2, 0.4, 0.6, 1.0)
    img = fr.render(blob_volume, smooth_tf, cam, (W, H), background=bg, early_termination=2.0)
    ref = reference.render(blob_volume, smooth_tf.points, cam, W, H, background=bg)
    np.testing.assert_allclose(img, ref, atol=2e-3)
    # Corners miss the volume and show the background exactly.
    np.testing.assert_allclose(img[0, 0], bg, atol=1e-6)


def test_directional_light_matches_closed_form_on_a_slab():
    # A field that grows along +x: gradient normal = +x everywhere.
    a = np.broadcast_to(np.linspace(0, 1, 16, dtype=np.float32), (16, 16, 16)).copy()
    vol = fr.Volume(a)
    tf = fr.TransferFunction.from_points([(0, 1, 1, 1, 0.2), (1, 1, 1, 1, 0.2)])
    cam = fr.Camera((7.5, 7.5, 40), (7.5, 7.5, 7.5), up=(0, 1, 0), orthographic=True,
                    ortho_height=4)
    base = dict(early_termination=2.0, step=0.25)
    flat = fr.render(vol, tf, cam, (4, 4), **base)
    light = fr.DirectionalLight(direction=(-1, 0, -1), color=1.0)
    lit = fr.render(vol, tf, cam, (4, 4), shading=fr.Shading(0.1, 0.9, 0.0, 1), lights=[light],
                    **base)
    # Head light off when lights are given: factor = ka + kd |n·l| = 0.1 + 0.9 / sqrt(2).
    np.testing.assert_allclose(lit[..., :3], flat[..., :3] * (0.1 + 0.9 / np.sqrt(2)), rtol=1e-4)
