"""Direct interval volume rendering (thesis ch. 5): scale-invariant
isosurfaces and interval volumes, cell-exact reconstruction."""

import numpy as np
import pytest

import fieldray as fr


def radial(n, scale=1.0):
    """Distance from the volume's centre in voxels (times ``scale``)."""
    c = (n - 1) / 2
    z, y, x = np.meshgrid(*(np.arange(n) - c,) * 3, indexing="ij")
    return fr.Volume((scale * np.sqrt(x ** 2 + y ** 2 + z ** 2)).astype(np.float32))


def transparent(lo, hi):
    """A DVR part that is fully transparent over [lo, hi]."""
    return fr.TransferFunction.from_points([(lo, 0, 0, 0, 0), (hi, 0, 0, 0, 0)])


def ortho_render(vol, tf, size=64, **kw):
    n = vol.shape[0]
    c = (n - 1) / 2
    cam = fr.Camera((c, c - 4 * n, c), (c, c, c), up=(0, 0, 1), orthographic=True,
                    ortho_height=float(n - 1))
    return fr.render(vol, tf, cam, (size, size), model="interval", **kw), cam


def impact(size, n):
    """Distance of each pixel's ray from the centre (voxels), orthographic."""
    px = (np.arange(size) + 0.5) / size * (n - 1) - (n - 1) / 2
    return np.hypot(*np.meshgrid(px, px))


@pytest.mark.parametrize("reconstruction", ["cubic", "explicit"])
def test_isosurface_opacity_is_the_same_at_the_centre_and_the_silhouette(reconstruction):
    n, r0, alpha = 33, 11.0, 0.4
    vol = radial(n)
    tf = transparent(0, 30).add_isosurface(r0, (1.0, 0.6, 0.2), alpha)
    img, _ = ortho_render(vol, tf, reconstruction=reconstruction)
    b = impact(64, n)
    both = img[..., 3][b < r0 - 0.5]                     # front and back sheet
    assert both.size > 500
    np.testing.assert_allclose(both, 1 - (1 - alpha) ** 2, atol=2e-3)
    assert np.all(img[..., 3][b > r0 + 0.5] < 1e-6)
    # The same isosurface of the field scaled by 5, and of a resampled volume.
    img5, _ = ortho_render(radial(n, 5.0), transparent(0, 150).add_isosurface(5 * r0, (1, .6, .2),
                                                                              alpha),
                           reconstruction=reconstruction)
    np.testing.assert_allclose(img5[..., 3], img[..., 3], atol=2e-3)
    m = 49  # finer sampling of the same geometry: radius scales with the grid
    img_f, _ = ortho_render(radial(m), transparent(0, 45).add_isosurface(r0 * (m - 1) / (n - 1),
                                                                         (1, .6, .2), alpha),
                            reconstruction=reconstruction)
    inner = impact(64, n) < r0 - 1.0
    np.testing.assert_allclose(img_f[..., 3][inner], img[..., 3][inner], atol=2e-3)


def test_dvr_with_a_peaked_transfer_function_is_not_scale_invariant():
    """The contrast: a thin DVR peak at r0 is far more opaque near the
    silhouette, where rays run along the shell, than at the centre."""
    n, r0 = 33, 11.0
    vol = radial(n)
    tf = fr.TransferFunction.from_points([(0, 0, 0, 0, 0), (r0 - 0.5, 1, .6, .2, 0),
                                          (r0, 1, .6, .2, 0.5), (r0 + 0.5, 1, .6, .2, 0),
                                          (30, 0, 0, 0, 0)])
    c = (n - 1) / 2
    cam = fr.Camera((c, c - 4 * n, c), (c, c, c), up=(0, 0, 1), orthographic=True,
                    ortho_height=float(n - 1))
    img = fr.render(vol, tf, cam, (64, 64), step=0.1)
    b = impact(64, n)
    centre = img[..., 3][b < 3].mean()
    rim = img[..., 3][(b > r0 - 1.2) & (b < r0 - 0.6)].mean()
    assert rim > centre + 0.2, (centre, rim)


def test_interval_full_and_partial_traversals():
    """A shell [r1, r2]: rays through the middle cross it fully twice (Eq.
    5.10 each, whatever its thickness); rays with impact parameter b between
    r1 and r2 cross it once partially, d_n = (r2 - b) / (r2 - r1) (Eq. 5.14)."""
    n, r1, r2, ext = 41, 8.0, 14.0, 0.9
    full = 1 - np.exp(-ext)
    tf = transparent(0, 40).add_interval(r1, r2, (0.3, 0.7, 1.0), ext)
    img, _ = ortho_render(radial(n), tf, size=96)
    b = impact(96, n)
    a = img[..., 3]
    inner = b < r1 - 0.7
    np.testing.assert_allclose(a[inner], 1 - (1 - full) ** 2, atol=3e-3)
    ring = (b > r1 + 0.7) & (b < r2 - 0.7)
    np.testing.assert_allclose(a[ring], full * (r2 - b[ring]) / (r2 - r1), atol=6e-3)
    # Thickness does not matter: the field squared makes the shell thinner
    # in places, the interval [r1², r2²] still has the same full opacity.
    sq = fr.Volume(radial(n).array ** 2)
    img2, _ = ortho_render(sq, transparent(0, 1600).add_interval(r1 ** 2, r2 ** 2, (.3, .7, 1),
                                                                 ext), size=96)
    np.testing.assert_allclose(img2[..., 3][inner], 1 - (1 - full) ** 2, atol=3e-3)


def test_reconstruction_closes_the_cracks_of_face_sampling():
    """Figs. 5.6-5.8: a two-cell volume whose signal has extrema inside the
    cells; an isosurface near such an extremum has holes when the signal is
    taken as linear between the faces, none with the cubic reconstruction."""
    v = np.zeros((2, 2, 3), np.float32)
    v[0] = [[0.0, 1.0, 0.0], [1.0, 0.0, 1.0]]
    v[1] = [[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
    vol = fr.Volume(v)
    tf = transparent(0, 1).add_isosurface(0.5, (1, 1, 1), 0.5)
    cam = fr.Camera((1.0, 0.5, 0.5) + np.array([3.0, -5.0, 4.0]), (1.0, 0.5, 0.5),
                    orthographic=True, ortho_height=2.5)
    cover = {}
    for rec in ("none", "explicit", "cubic"):
        img = fr.render(vol, tf, cam, (96, 96), model="interval", reconstruction=rec)
        cover[rec] = int(np.sum(img[..., 3] > 0.01))
    assert cover["cubic"] > 500
    assert abs(cover["explicit"] - cover["cubic"]) <= 0.01 * cover["cubic"]
    assert cover["none"] < 0.9 * cover["cubic"], cover


def test_transfer_function_intervals_round_trip_and_bad_input(tmp_path):
    tf = fr.TransferFunction.from_points([(0, 0, 0, 0, 0), (1, 1, 1, 1, 1)], normalized=True)
    tf.add_interval(0.2, 0.3, (1, 0, 0), 2.0).add_isosurface(0.6, (0, 1, 0), 0.5)
    tf.save(tmp_path / "tf.json")
    back = fr.TransferFunction.load(tmp_path / "tf.json")
    assert back == tf and len(back.intervals) == 2
    assert back.intervals[0][5] == pytest.approx(1 - np.exp(-2.0))
    res = back.resolve(fr.Volume(np.linspace(10, 20, 27, dtype=np.float32).reshape(3, 3, 3)))
    assert res.intervals[0][:2] == pytest.approx((12.0, 13.0))
    with pytest.raises(ValueError, match="^interval: .* overlaps"):
        tf.add_interval(0.25, 0.4, (1, 1, 1), 1.0)
    with pytest.raises(ValueError, match="^hi: expected a value above lo"):
        tf.add_interval(0.5, 0.5, (1, 1, 1), 1.0)
    with pytest.raises(ValueError, match="opacity"):
        tf.add_isosurface(0.9, (1, 1, 1), 1.5)
    with pytest.raises(ValueError, match="reconstruction"):
        fr.render(radial(8), tf, size=(8, 8), model="interval", reconstruction="quartic")


def test_cli_interval_model(tmp_path, capsys):
    from fieldray.cli import main

    out = tmp_path / "iv.png"
    assert main(["render", "dataset:hydrogen:24", "-o", str(out), "--iso", "0.3:0.6",
                 "--interval", "0.5:0.7:2:0.2,0.5,1", "--size", "32x32", "--shading", "-q"]) == 0
    assert out.stat().st_size > 0
    capsys.readouterr()
    assert main(["render", "dataset:hydrogen:24", "-o", str(out), "--iso", "a:b", "-q"]) == 2
    assert "--iso" in capsys.readouterr().err


def test_portable_and_avx2_interval_renders_agree(tmp_path):
    from simd_modes import run_both

    script = (
        "import sys, numpy as np, fieldray as fr\n"
        "v = fr.datasets.bucky_ball(32)\n"
        "tf = fr.TransferFunction(fr.TransferFunction.preset('bands').points, normalized=True)\n"
        "tf.add_interval(0.55, 0.65, (0.3, 0.6, 1.0), 1.5).add_isosurface(0.3, (1, .5, .1), .5)\n"
        "cam = fr.Camera.orbit(v, zoom=1.4)\n"
        "imgs = [fr.render(v, tf, cam, (40, 32), model='interval', reconstruction=r,\n"
        "                  shading=True) for r in ('none', 'explicit', 'cubic')]\n"
        "np.save(sys.argv[1], np.stack(imgs))\n"
    )
    out = run_both(script, tmp_path)
    assert out["auto"][..., 3].max() > 0.3
    np.testing.assert_allclose(out["auto"], out["baseline"], atol=2e-4)


def test_an_interval_split_over_many_cells_composes_to_its_single_segment_opacity():
    """Eq. 5.29: the same shell sampled twice as finely is crossed in twice
    as many pieces; the compensated pieces compose to the same opacity."""
    ext, full = 1.2, 1 - np.exp(-1.2)
    alphas = []
    for n in (21, 41, 81):
        r = radial(n)
        scale = (n - 1) / 20.0
        tf = transparent(0, 40 * scale).add_interval(5 * scale, 8 * scale, (1, 1, 1), ext)
        img, _ = ortho_render(r, tf, size=40)
        alphas.append(img[..., 3][impact(40, n) < 4 * scale])
    for a in alphas:
        np.testing.assert_allclose(a, 1 - (1 - full) ** 2, atol=3e-3)


def test_empty_space_skipping_leaves_the_interval_image_unchanged():
    """Up to rounding where rays cross block faces (the cell walk restarts
    there): well below one 8-bit step."""
    v = fr.datasets.bucky_ball(40)
    tf = fr.TransferFunction(fr.TransferFunction.preset("bands").points, normalized=True)
    tf.add_interval(0.55, 0.65, (0.3, 0.6, 1.0), 1.5).add_isosurface(0.3, (1, .5, .1), .5)
    cam = fr.Camera.orbit(v, zoom=1.5)
    for rec in ("none", "cubic"):
        a = fr.render(v, tf, cam, (48, 40), model="interval", reconstruction=rec)
        b = fr.render(v, tf, cam, (48, 40), model="interval", reconstruction=rec,
                      empty_space_skipping=False)
        assert a[..., 3].max() > 0.3
        np.testing.assert_allclose(a, b, atol=1e-3)
