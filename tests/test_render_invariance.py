"""Invariants of the renderer: sampling-rate independence, early termination
and empty-space skipping bounds, pre-integration accuracy, caches, threads."""

import numpy as np
import pytest

import fieldray as fr

SIZE = (48, 40)


@pytest.fixture
def scene():
    vol = fr.datasets.hydrogen(40)
    return vol, fr.Camera.orbit(vol, azimuth=30, elevation=20, zoom=1.8)


def test_halving_the_step_leaves_the_image_unchanged(scene, smooth_tf):
    vol, cam = scene
    tf = fr.TransferFunction(smooth_tf.points * [1, 1, 1, 1, 8])  # denser
    a = fr.render(vol, tf, cam, SIZE, step=0.5, early_termination=2.0)
    b = fr.render(vol, tf, cam, SIZE, step=0.25, early_termination=2.0)
    assert a[..., 3].max() > 0.5
    assert np.abs(a - b).max() < 0.01
    # Per-sample opacity that ignored the step would roughly double the opacity:
    # the invariant is not trivially satisfied.
    c = fr.render(vol, fr.TransferFunction(tf.points * [1, 1, 1, 1, 2]), cam, SIZE, step=0.5,
                  early_termination=2.0)
    assert np.abs(a - c).max() > 0.1


@pytest.mark.parametrize("shading", [False, True])
def test_early_termination_error_is_bounded(scene, shading):
    vol, cam = scene
    fire = fr.TransferFunction.preset("fire")
    tf = fr.TransferFunction(fire.points * [1, 1, 1, 1, 10], normalized=True)
    full = fr.render(vol, tf, cam, SIZE, early_termination=2.0, shading=shading)
    et = fr.render(vol, tf, cam, SIZE, early_termination=0.98, shading=shading)
    assert (full[..., 3] > 0.98).any(), "some rays must terminate early"
    # What is dropped is at most the remaining transmittance (0.02) times the
    # brightest colour the transfer function (and shading) can produce.
    max_radiance = tf.points[:, 1:4].max() * (1.0 + (0.25 if shading else 0.0))
    assert np.abs(full - et).max() <= 0.02 * max_radiance + 1e-5
    assert np.abs(full - et).max() > 0  # and it did skip work


@pytest.mark.parametrize("options", [{}, {"preintegrated": True}, {"shading": True},
                                     {"jitter": True, "seed": 3}])
def test_empty_space_skipping_is_exact(scene, options):
    vol, cam = scene
    tf = fr.TransferFunction.preset("bands")
    a = fr.render(vol, tf, cam, SIZE, empty_space_skipping=True, **options)
    b = fr.render(vol, tf, cam, SIZE, empty_space_skipping=False, **options)
    assert a[..., 3].max() > 0.3
    assert np.abs(a - b).max() < 1e-5


@pytest.mark.parametrize("step", [1.0, 2.0])
def test_preintegration_approaches_fine_reference_better_than_sampling(step):
    vol = fr.datasets.hydrogen(40)
    cam = fr.Camera.orbit(vol, azimuth=30, elevation=30)
    tf = fr.TransferFunction.preset("peak")  # a narrow, high-frequency peak
    fine = fr.render(vol, tf, cam, SIZE, step=0.02, early_termination=2.0)
    plain = fr.render(vol, tf, cam, SIZE, step=step, early_termination=2.0)
    pre = fr.render(vol, tf, cam, SIZE, step=step, preintegrated=True, early_termination=2.0)
    err_plain = np.abs(plain - fine).mean()
    err_pre = np.abs(pre - fine).mean()
    assert fine[..., 3].max() > 0.5
    # What remains is the linear-in-s assumption between samples, not the TF.
    assert err_pre < 0.5 * err_plain, (err_pre, err_plain)


def test_jitter_is_seeded_and_unbiased(scene, smooth_tf):
    vol, cam = scene
    a = fr.render(vol, smooth_tf, cam, SIZE, jitter=True, seed=1)
    b = fr.render(vol, smooth_tf, cam, SIZE, jitter=True, seed=1)
    c = fr.render(vol, smooth_tf, cam, SIZE, jitter=True, seed=2)
    plain = fr.render(vol, smooth_tf, cam, SIZE)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert abs(a.mean() - plain.mean()) < 0.02 * plain.mean() + 1e-4


def test_thread_count_does_not_change_the_image(scene, smooth_tf):
    vol, cam = scene
    one = fr.render(vol, smooth_tf, cam, SIZE, threads=1, jitter=True, shading=True)
    two = fr.render(vol, smooth_tf, cam, SIZE, threads=2, jitter=True, shading=True)
    assert np.array_equal(one, two)


def dvr_stats(r):
    """The emission-absorption caches' build counts (the illumination
    models' caches must stay unbuilt)."""
    s = dict(r.stats)
    assert all(s.pop(k) == 0 for k in ("extinction_builds", "ambient_extinction_builds",
                                       "occlusion_builds", "transmittance_builds",
                                       "radiance_builds", "interval_table_builds",
                                       "interval_classification_builds"))
    # (Nor the GPU's copies: these frames ran on the CPU.)
    assert all(s.pop(k) == 0 for k in list(s) if k.startswith("gpu_"))
    return s


def test_caches_rebuild_only_what_changed(scene):
    vol, cam = scene
    r = fr.Renderer(vol, "fire", preintegrated=True)
    r.render(cam, SIZE)
    r.render(fr.Camera.orbit(vol, azimuth=100), SIZE)
    assert dvr_stats(r) == {"minmax_builds": 1, "classification_builds": 1,
                       "preintegration_builds": 1, "normal_builds": 0}
    r.set_transfer_function("bands")
    img = r.render(cam, SIZE)
    assert dvr_stats(r) == {"minmax_builds": 1, "classification_builds": 2,
                       "preintegration_builds": 2, "normal_builds": 0}
    np.testing.assert_allclose(img, fr.render(vol, "bands", cam, SIZE, preintegrated=True))
    r.render(cam, SIZE, step=0.25)  # a new step needs a new table, not a new classification
    assert r.stats["preintegration_builds"] == 3 and r.stats["classification_builds"] == 2
    r.render(cam, SIZE, shading=True)
    r.set_transfer_function("fire")
    r.render(cam, SIZE, shading=True)
    assert r.stats["normal_builds"] == 1  # normals depend on the volume only


def test_portable_and_simd_paths_agree(tmp_path):
    """The AVX2 path (chosen at run time where the CPU has it) and the
    portable path give the same image; FIELDRAY_SIMD=baseline forces the
    latter in a fresh process."""
    from simd_modes import run_both

    script = (
        "import sys, numpy as np, fieldray as fr\n"
        "v = fr.datasets.bucky_ball(40, dtype=np.uint16)\n"
        "out = []\n"
        "lights = [fr.PointLight((5.0, 30.0, 45.0), (1.0, 0.7, 0.5)),\n"
        "          fr.DirectionalLight((1, -1, -1), 0.6)]\n"
        "for opts in ({}, {'shading': True}, {'shading': True, 'jitter': True},\n"
        "             {'preintegrated': True},\n"
        "             {'model': 'ambient', 'lights': lights, 'g': 0.5, 'radius': 4},\n"
        "             {'model': 'ambient', 'lights': lights, 'shading': True, 'ao_fill': 0.5},\n"
        "             {'model': 'shadow', 'lights': lights}, {'model': 'ao', 'jitter': True}):\n"
        "    out.append(fr.render(v, 'cool-warm', fr.Camera.orbit(v, zoom=1.5), (40, 32),"
        " **opts))\n"
        "np.save(sys.argv[1], np.stack(out))\n"
    )
    imgs = run_both(script, tmp_path)
    assert imgs["auto"][..., 3].max() > 0.3
    np.testing.assert_allclose(imgs["auto"], imgs["baseline"], atol=2e-5)
