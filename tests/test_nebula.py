"""The nebula pipeline (thesis ch. 7): images in, models, logs and previews
out, through the API and the `fieldray nebula` command."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from astropy.io import fits
from PIL import Image
from test_tomo import bipolar_nebula

import fieldray as fr
from fieldray import nebula, tomo
from fieldray.cli import main
from fieldray.image import linear_to_srgb, srgb_to_linear


@pytest.fixture(scope="module")
def observed():
    n = 32
    truth = bipolar_nebula(n)
    p = tomo.Projector(truth.shape, tomo.axial_views(2), (n, n))
    return truth, p.forward(truth)[0]


def test_png_and_fits_images_load_the_same_way(tmp_path, observed):
    _, img = observed
    # A display image: the sRGB curve encodes linear light in 8 bits.
    Image.fromarray(np.round(linear_to_srgb(img / img.max()) * 255).astype(np.uint8)).save(
        tmp_path / "a.png")
    h = fits.Header()
    h["OBJECT"] = "bipolar"
    fits.PrimaryHDU(img[::-1], header=h).writeto(tmp_path / "a.fits")  # FITS rows bottom-up
    png, none = nebula.load_image(tmp_path / "a.png")
    fit, head = nebula.load_image(tmp_path / "a.fits")
    assert none is None and head["OBJECT"] == "bipolar"
    np.testing.assert_allclose(png, img / img.max(), atol=0.01)  # 8-bit steps near white
    np.testing.assert_allclose(fit, img, rtol=1e-6)


def test_8bit_pixels_are_decoded_from_srgb_and_the_preview_encodes_once(tmp_path):
    # sRGB 94/255 is linear 0.1119 (IEC 61966-2-1); read as linear it would be 0.369.
    px = np.zeros((16, 16, 3), np.uint8)
    px[4:12, 4:12] = 94
    Image.fromarray(px).save(tmp_path / "k.png")
    assert nebula.image_encoding(tmp_path / "k.png") == "srgb"
    img, _ = nebula.load_image(tmp_path / "k.png")
    assert img.ndim == 2 and img[8, 8] == pytest.approx(0.1119, abs=2e-4)
    raw, _ = nebula.load_image(tmp_path / "k.png", encoding="linear")
    assert raw[8, 8] == pytest.approx(94 / 255, abs=1e-6)
    # 16-bit TIFF (a pipeline's output) is linear; 16-bit PNG is display-encoded.
    Image.fromarray(np.full((8, 8), 30000, np.uint16)).save(tmp_path / "d.tif")
    assert nebula.image_encoding(tmp_path / "d.tif") == "linear"
    assert nebula.load_image(tmp_path / "d.tif")[0][0, 0] == 30000
    # Through the pipeline: the preview shows the interior at the sRGB value it had.
    frames = nebula.orbit_images(np.pad(np.ones((4, 4, 4), np.float32), 6), frames=1)
    lin = frames[0] * img[8, 8] / frames[0].max()
    assert np.round(linear_to_srgb(lin.max()) * 255) == 94


def test_background_and_star_mask():
    rng = np.random.default_rng(0)
    img = np.full((40, 40), 3.0, np.float32) + 0.01 * rng.random((40, 40)).astype(np.float32)
    img[10:30, 10:30] += 1.0  # the nebula
    img[5, 35] += 50.0        # a star
    out = nebula.prepare_image(img, star_mask=3.0)
    assert out[20, 20] == pytest.approx(1.0, abs=0.05)
    assert out[5, 35] < 0.1 and out[0, 0] < 0.05
    with pytest.raises(ValueError, match="^image: no finite pixels"):
        nebula.prepare_image(np.full((8, 8), np.nan))
    with pytest.raises(ValueError, match="^image: nothing left"):
        nebula.prepare_image(np.ones((8, 8)))
    # FITS blanks (NaN) inside the nebula are filled from around them, with
    # a warning, not refused and not left as dark holes.
    holed = img.copy()
    holed[18:22, 18:22] = np.nan
    with pytest.warns(UserWarning, match="16 NaN or infinite pixels"):
        filled = nebula.prepare_image(holed, star_mask=3.0)
    assert np.all(np.isfinite(filled)) and filled[20, 20] == pytest.approx(1.0, abs=0.05)


def test_an_off_centre_nebula_is_warned_about(observed):
    """The symmetry passes through the image centre: a nebula moved off it
    gives a model of another object, so the user is told (an axial one only
    across its axis: a brighter lobe along it is fine)."""
    _, img = observed
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        nebula.reconstruct_nebula(img, views=8, iterations=1)
        lopsided = img.copy()
        lopsided[: img.shape[0] // 2] *= 3.0  # the upper lobe brighter
        nebula.reconstruct_nebula(lopsided, views=8, iterations=1)
    moved = np.roll(img, 8, axis=1)
    with pytest.warns(UserWarning, match=r"centroid lies 2[0-9]% .*\(across the axis\)"):
        nebula.reconstruct_nebula(moved, views=8, iterations=1)
    with pytest.warns(UserWarning, match="centroid lies"):
        nebula.reconstruct_nebula(np.roll(img, 8, axis=0), "spherical", views=8, iterations=1)


def test_cli_reconstructs_writes_log_preview_and_keeps_the_fits_header(tmp_path, observed):
    truth, img = observed
    h = fits.Header()
    h["OBJECT"] = "bipolar"
    h["CTYPE1"] = "RA---TAN"
    fits.PrimaryHDU(img[::-1], header=h).writeto(tmp_path / "obs.fits")
    out = tmp_path / "model.fits"
    assert main(["nebula", str(tmp_path / "obs.fits"), "-o", str(out), "--views", "12",
                 "--iterations", "25", "--constrain-front", "--gamma", "radial:0.5",
                 "--background", "none", "--log", str(tmp_path / "log.csv"),
                 "--preview", str(tmp_path / "orbit.gif"), "--preview-frames", "8",
                 "-q"]) == 0
    model = fr.load(out)
    assert model.shape == truth.shape
    assert np.sum((model.array - truth) ** 2) / np.sum(truth ** 2) < 0.05
    assert fits.getheader(out)["OBJECT"] == "bipolar"
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert rows[0].startswith("channel,iteration,objective") and len(rows) == 27
    assert (tmp_path / "log.png").stat().st_size > 0
    assert Image.open(tmp_path / "orbit.gif").n_frames == 8
    # The same records as JSON.
    import csv
    import json

    from fieldray.nebula import write_log
    from fieldray.tomo import ReconstructionInfo

    info = ReconstructionInfo(iterations=2, objective=[3.0, 2.0, 1.0], residual=[0.3, 0.2, 0.1],
                              earth_residual=[0.5, 0.4, 0.3], change=[float("nan"), 0.1, 0.05])
    write_log([info], tmp_path / "log.json")
    doc = json.loads((tmp_path / "log.json").read_text())
    assert doc[0]["residual"] == [0.3, 0.2, 0.1] and doc[0]["change"][0] is None
    write_log([info], tmp_path / "again.csv")
    rows = list(csv.reader((tmp_path / "again.csv").open()))
    assert rows[2] == ["0", "1", "2.0", "0.2", "0.4", "0.1"]


def test_cli_rgb_image_gives_an_rgb_volume(tmp_path, observed):
    _, img = observed
    rgb = np.stack([img, 0.5 * img, 0.25 * img], -1)
    Image.fromarray((rgb / rgb.max() * 255).astype(np.uint8)).save(tmp_path / "c.png")
    assert main(["nebula", str(tmp_path / "c.png"), "-o", str(tmp_path / "m.npy"),
                 "--views", "6", "--iterations", "5", "--symmetry", "spherical", "-q"]) == 0
    m = np.load(tmp_path / "m.npy")
    assert m.shape == (32, 32, 32, 3)
    s = m.sum(axis=(0, 1, 2))
    assert s[0] > s[1] > s[2] > 0
    assert main(["nebula", str(tmp_path / "c.png"), "-o", str(tmp_path / "m.nrrd"),
                 "--views", "2", "--iterations", "1", "-q"]) == 2


def test_cli_bad_input(tmp_path, capsys):
    assert main(["nebula", str(tmp_path / "missing.fits"), "-o", str(tmp_path / "m.npy")]) == 2
    assert "no such file" in capsys.readouterr().err
    Image.fromarray(np.zeros((16, 16), np.uint8)).save(tmp_path / "black.png")
    assert main(["nebula", str(tmp_path / "black.png"), "-o", str(tmp_path / "m.npy")]) == 2
    assert "nothing left" in capsys.readouterr().err
    (tmp_path / "bad.fits").write_bytes(b"SIMPLE = garbage")
    assert main(["nebula", str(tmp_path / "bad.fits"), "-o", str(tmp_path / "m.npy")]) == 2
    assert not (tmp_path / "m.npy").exists()


def test_ctrl_c_writes_a_checkpoint_that_resume_continues(tmp_path, observed):
    _, img = observed
    Image.fromarray((img / img.max() * 65535).astype(np.uint16)).save(tmp_path / "o.png")
    out = tmp_path / "m.npy"
    cmd = [sys.executable, "-m", "fieldray.cli", "nebula", str(tmp_path / "o.png"), "-o",
           str(out), "--views", "16", "--size", "32", "--iterations", "100000", "-q"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Imports, the Lipschitz estimate and a few iterations take a few seconds.
    time.sleep(12.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    ckpt = tmp_path / "m.npy.checkpoint.npz"
    assert ckpt.exists() and "--resume" in err and not out.exists()
    done = int(np.load(ckpt)["done"][0])
    assert done >= 1
    assert main(["nebula", str(tmp_path / "o.png"), "-o", str(out), "--views", "16", "--size",
                 "32", "--iterations", str(done + 2), "--resume", "-q"]) == 0
    assert out.exists() and not ckpt.exists()
    # Interrupted wherever SIGINT landed and resumed: the uninterrupted model.
    assert main(["nebula", str(tmp_path / "o.png"), "-o", str(tmp_path / "u.npy"), "--views",
                 "16", "--size", "32", "--iterations", str(done + 2), "-q"]) == 0
    assert np.load(out).max() > 0 and np.array_equal(np.load(out), np.load(tmp_path / "u.npy"))


def test_tilted_axis_is_solved_on_an_aligned_grid():
    """An axis at 30° (no jitter) goes through the slice fast path on a grid
    turned with it; the model's Earth view still matches the observed image,
    like the (80x slower) 3D solution does."""
    from fieldray import nebula as N
    from fieldray import tomo

    n = 32
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    a = np.radians(30.0)
    # Lobes along the axis tilted by 30° from +z towards +x (the image's right).
    u = np.cos(a) * z + np.sin(a) * x
    v2 = (x * np.cos(a) - z * np.sin(a)) ** 2 + y ** 2
    truth = np.exp(-(v2 / 0.05 + (np.abs(u) - 0.4) ** 2 / 0.04)).astype(np.float32)
    earth = tomo.Projector(truth.shape, [((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))], (n, n))
    image = earth.forward(truth)[0]
    vol, infos = N.reconstruct_nebula(image, "axial", views=16, axis_angle=30.0,
                                      iterations=30, constrain_front=True, inner=2)
    got = earth.forward(vol)[0]
    inside = np.hypot(*np.meshgrid(np.arange(n) - 15.5, np.arange(n) - 15.5)) < 13
    err = np.linalg.norm((got - image)[inside]) / np.linalg.norm(image[inside])
    assert err < 0.06, err
    # The un-turned 3D reconstruction of the same input, for comparison.
    proj3 = tomo.Projector(truth.shape, tomo.axial_views(16, axis_angle=30.0), (n, n))
    assert proj3.slice_axis is None
    x3, _ = tomo.reconstruct(image, proj3, iterations=30, constrain_view=0, inner=2)
    err3 = np.linalg.norm((earth.forward(x3)[0] - image)[inside]) / np.linalg.norm(image[inside])
    assert err < 0.06 and err3 < 0.06
    # And the model is symmetric about the tilted axis, as the views assumed.
    assert np.corrcoef(vol.ravel(), truth.ravel())[0, 1] > 0.9


def test_transparent_background_means_a_zero_sky(tmp_path, observed):
    """`--background transparent` (once a TypeError): the sky is already
    zero, nothing is subtracted, and a PNG's alpha is the coverage, so a
    nebula cut out on a transparent sky (white underneath) is reconstructed
    as the same nebula on black."""
    _, img = observed
    g8 = np.round(img / img.max() * 255).astype(np.uint8)
    Image.fromarray(g8).save(tmp_path / "gray.png")
    rgba = np.dstack([np.full_like(g8, 255)] * 3 + [g8])  # white, alpha = coverage
    Image.fromarray(rgba, "RGBA").save(tmp_path / "cut.png")
    # Pixel values as linear light (alpha is linear coverage either way).
    common = ["--views", "6", "--iterations", "5", "--size", "16", "--encoding", "linear", "-q"]
    assert main(["nebula", str(tmp_path / "gray.png"), "-o", str(tmp_path / "none.npy"),
                 "--background", "none", *common]) == 0
    assert main(["nebula", str(tmp_path / "cut.png"), "-o", str(tmp_path / "t.npy"),
                 "--background", "transparent", *common]) == 0
    assert main(["nebula", str(tmp_path / "gray.png"), "-o", str(tmp_path / "auto.npy"),
                 "--background", "auto", *common]) == 0
    none, cut = np.load(tmp_path / "none.npy"), np.load(tmp_path / "t.npy")
    assert none.max() > 0 and np.array_equal(none, cut)
    # A sky of 0.2 everywhere: transparent keeps it, a value subtracts it.
    sky = nebula.load_image(tmp_path / "gray.png", encoding="linear")[0] + 0.2
    kept = nebula.prepare_image(sky, background="transparent")
    np.testing.assert_allclose(kept, sky)
    np.testing.assert_allclose(nebula.prepare_image(sky, background=0.2),
                               np.maximum(sky - 0.2, 0), atol=1e-6)


def test_bad_background_and_gamma_are_usage_errors(tmp_path, capsys):
    Image.fromarray(np.zeros((8, 8), np.uint8)).save(tmp_path / "x.png")
    assert main(["nebula", str(tmp_path / "x.png"), "-o", str(tmp_path / "m.npy"),
                 "--background", "sky"]) == 2
    assert "--background" in capsys.readouterr().err
    assert main(["nebula", str(tmp_path / "x.png"), "-o", str(tmp_path / "m.npy"),
                 "--gamma", "radial:x"]) == 2
    assert "--gamma" in capsys.readouterr().err
    # Refused while parsing, before the plan is printed.
    assert main(["nebula", str(tmp_path / "x.png"), "-o", str(tmp_path / "m.npy"),
                 "--gamma", "-1"]) == 2
    assert "--gamma: expected a number >= 0" in capsys.readouterr().err
    assert main(["nebula", str(tmp_path / "x.png"), "-o", str(tmp_path / "m.npy"),
                 "--star-mask", "banana"]) == 2
    assert "off or auto" in capsys.readouterr().err
    with pytest.raises(ValueError, match="background"):
        nebula.prepare_image(np.ones((8, 8)), background="sky")
    with pytest.raises(ValueError, match=r"^image: expected \(h, w\) or \(h, w, 3\)"):
        nebula.reconstruct_nebula(np.ones((8, 8, 4)), iterations=1)
    with pytest.raises(FileNotFoundError, match="^checkpoint: directory .* does not exist"):
        nebula.reconstruct_nebula(np.ones((8, 8)), iterations=1,
                                  checkpoint=str(tmp_path / "missing" / "c.npz"))


def _interrupt_at(stop_channel, stop_iteration):
    def callback(c, i, x, info):
        if (c, i) == (stop_channel, stop_iteration):
            raise KeyboardInterrupt
    return callback


@pytest.mark.parametrize("rgb", [False, True])
def test_api_checkpoint_and_resume_give_the_uninterrupted_result(tmp_path, observed, rgb):
    """A run interrupted (Ctrl-C in the progress callback) writes a
    checkpoint; resuming it with the same function gives exactly the
    uninterrupted run's model and records. An RGB run (its channels in one
    run) is stopped in its second channel's callback; its model is each
    channel's own reconstruction, bit for bit."""
    _, img = observed
    image = np.stack([img, 0.5 * img, 0.25 * img], -1) if rgb else img
    kw = dict(views=8, size=16, iterations=12, gamma="radial:0.3", constrain_front=True,
              inner=2)
    full, full_infos = nebula.reconstruct_nebula(image, **kw)
    ckpt = tmp_path / "run.npz"
    stop = (1, 4) if rgb else (0, 5)
    with pytest.raises(KeyboardInterrupt):
        nebula.reconstruct_nebula(image, **kw, checkpoint=ckpt, callback=_interrupt_at(*stop))
    assert nebula.checkpoint_done(ckpt) == ([4, 4, 4] if rgb else [5])
    seen = []
    vol, infos = nebula.reconstruct_nebula(image, **kw, checkpoint=ckpt, resume=True,
                                           callback=lambda c, i, x, info: seen.append((c, i)))
    assert seen[0] == ((0, 5) if rgb else (0, 6)) and seen[-1] == ((2, 12) if rgb else (0, 12))
    if rgb:
        one, one_info = nebula.reconstruct_nebula(image[..., 1], **kw)
        assert np.array_equal(full[..., 1], one)
        np.testing.assert_allclose(full_infos[1].residual, one_info[0].residual, rtol=1e-7)
    assert np.array_equal(vol, full)
    for a, b in zip(infos, full_infos, strict=False):
        assert a.iterations == b.iterations == 12
        assert a.residual == b.residual and a.objective == b.objective
    # Resuming from the final checkpoint returns at once, the same model.
    again, _ = nebula.reconstruct_nebula(image, **kw, checkpoint=ckpt, resume=True,
                                         callback=lambda *a: pytest.fail("iterated again"))
    assert np.array_equal(again, full)
    # Only the full state continues exactly: restarting FISTA from the
    # interrupted model (x0) does not give the same iterates.
    if not rgb:
        st = nebula.read_checkpoint(ckpt)[0]
        part, _ = nebula.reconstruct_nebula(image, **{**kw, "iterations": 5})
        naive, _ = nebula.reconstruct_nebula(image, **{**kw, "iterations": 7}, x0=part)
        assert st.iteration == 12 and not np.array_equal(naive, full)


def test_resume_refuses_another_problem_and_missing_files(tmp_path, observed):
    _, img = observed
    ckpt = tmp_path / "run.npz"
    with pytest.raises(KeyboardInterrupt):
        nebula.reconstruct_nebula(img, views=8, size=16, iterations=6, checkpoint=ckpt,
                                  callback=_interrupt_at(0, 2))
    with pytest.raises(ValueError, match="another problem"):
        nebula.reconstruct_nebula(img, views=9, size=16, iterations=6, checkpoint=ckpt,
                                  resume=True)
    with pytest.raises(ValueError, match="channel"):
        nebula.reconstruct_nebula(np.stack([img] * 3, -1), views=8, size=16, iterations=6,
                                  checkpoint=ckpt, resume=True)
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        nebula.reconstruct_nebula(img, views=8, size=16, checkpoint=tmp_path / "no.npz",
                                  resume=True)
    np.savez(tmp_path / "old.npz", x=np.zeros((16, 16, 16)), done=np.array([3]))
    with pytest.raises(fr.FormatError, match="not a fieldray nebula checkpoint"):
        nebula.reconstruct_nebula(img, views=8, size=16, checkpoint=tmp_path / "old.npz",
                                  resume=True)


def test_tomo_reconstruct_checkpoints_to_a_file_and_resumes(tmp_path, observed):
    truth, img = observed
    p = tomo.Projector(truth.shape, tomo.spherical_views(6), (32, 32))
    full, info = tomo.reconstruct(img, p, iterations=9, constrain_view=0, inner=2)
    ckpt = tmp_path / "t.npz"
    with pytest.raises(KeyboardInterrupt):
        tomo.reconstruct(img, p, iterations=9, constrain_view=0, inner=2, checkpoint=ckpt,
                         checkpoint_every=2,
                         callback=lambda i, x, info: (_ for _ in ()).throw(KeyboardInterrupt)
                         if i == 7 else None)
    state = tomo.FistaState.load(ckpt)
    assert state.iteration == 7 and state.info.reason == "interrupted"
    x, info2 = tomo.reconstruct(img, p, iterations=9, constrain_view=0, inner=2, resume=ckpt)
    assert np.array_equal(x, full) and info2.residual == info.residual
    # Every checkpoint_every iterations too: a crash (no Python handler) keeps iteration 4.
    saved = []
    tomo.reconstruct(img, p, iterations=5, checkpoint=saved.append, checkpoint_every=2)
    assert [s.iteration for s in saved] == [2, 4, 5]


def test_ctrl_c_inside_an_iteration_checkpoints_the_last_complete_one(tmp_path, observed,
                                                                       monkeypatch):
    """Ctrl-C lands anywhere, e.g. in a kernel halfway through an iteration
    (here: right after its first momentum pass, when the new iterate is
    already written): the checkpoint holds the last completed iteration,
    intact, and resuming it still gives the uninterrupted result."""
    truth, img = observed
    p = tomo.Projector(truth.shape, tomo.axial_views(8), (32, 32))
    full, _ = tomo.reconstruct(img, p, iterations=8, gamma=0.01)
    real, calls = tomo._native.fista_momentum, [0]

    def momentum(*a):
        out = real(*a)
        calls[0] += 1
        if calls[0] == 2 * 5 + 1:  # the first of iteration 6's two passes
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(tomo._native, "fista_momentum", momentum)
    saved = []
    with pytest.raises(KeyboardInterrupt):
        tomo.reconstruct(img, p, iterations=8, gamma=0.01, checkpoint=saved.append)
    monkeypatch.setattr(tomo._native, "fista_momentum", real)
    assert [s.iteration for s in saved] == [5] and len(saved[0].info.residual) == 6
    x, _ = tomo.reconstruct(img, p, iterations=8, gamma=0.01, resume=saved[0])
    assert np.array_equal(x, full)


# -- real pictures as users bring them (issue 15) ------------------------------------------

def test_star_mask_removes_point_sources_and_keeps_the_nebula():
    from nebula_image import nebula_picture

    px, lin, stars = nebula_picture(128, stars=25)
    img = srgb_to_linear(px / 255.0).astype(np.float32)
    out = nebula.prepare_image(img, star_mask=5.0)
    for y, x in stars:
        # Each star is gone: what is left is the nebula (and sky) around it.
        assert np.all(out[y, x] <= lin[y, x] + 0.05), (y, x, out[y, x], lin[y, x])
    # The nebula itself is kept: its total light within 3 %.
    keep = np.ones(lin.shape[:2], bool)
    for y, x in stars:
        keep[max(y - 3, 0):y + 4, max(x - 3, 0):x + 4] = False
    got, want = out[keep].sum(), lin[keep].sum()
    assert abs(got - want) / want < 0.03
    # Without the mask the stars stay.
    plain = nebula.prepare_image(img)
    assert max(plain[y, x].max() - lin[y, x].max() for y, x in stars) > 0.3


def test_cli_defaults_mask_stars_on_png_not_on_fits(tmp_path, capfd):
    from nebula_image import write_nebula_picture

    write_nebula_picture(tmp_path / "n.png", 48, stars=6)
    common = ["--views", "4", "--iterations", "2", "--size", "16"]
    assert main(["nebula", str(tmp_path / "n.png"), "-o", str(tmp_path / "m.npy"), *common]) == 0
    err = capfd.readouterr().err
    assert "read as srgb" in err and "star mask on (5 sigma; --star-mask off" in err
    assert main(["nebula", str(tmp_path / "n.png"), "-o", str(tmp_path / "m.npy"),
                 "--star-mask", "off", *common]) == 0
    assert "star mask off" in capfd.readouterr().err
    fits.PrimaryHDU(np.ones((16, 16), np.float32)).writeto(tmp_path / "n.fits")
    assert main(["nebula", str(tmp_path / "n.fits"), "-o", str(tmp_path / "f.npy"),
                 "--background", "none", *common]) == 0
    assert "read as linear; star mask off" in capfd.readouterr().err


@pytest.mark.parametrize("extra, flag", [
    (["-o", "{d}/model.nrrd"], "-o/--output: an RGB model"),
    (["-o", "{d}/m.npy", "--preview", "{d}/p.png"], "--preview: the orbit animation is a .gif"),
    (["-o", "{d}/m.npy", "--log", "{d}/log.txt"], "--log: expected a .csv or .json"),
    (["-o", "{d}/no/such/m.npy"], "-o/--output: no such folder"),
])
def test_outputs_are_checked_before_the_first_iteration(tmp_path, capfd, extra, flag):
    from nebula_image import write_nebula_picture

    write_nebula_picture(tmp_path / "rgb.png", 32, stars=2)
    args = [a.format(d=tmp_path) for a in extra]
    t0 = time.perf_counter()
    # 10^4 iterations would take minutes: the error must come first.
    assert main(["nebula", str(tmp_path / "rgb.png"), *args, "--iterations", "10000"]) == 2
    assert flag in capfd.readouterr().err
    assert time.perf_counter() - t0 < 60  # (a sanity bound, not a speed test)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rgb.png"]  # nothing written


def test_plan_chooses_a_size_within_the_budget_and_says_so():
    big = nebula.plan((256, 256, 3), "spherical", views=64, iterations=100, budget=300)
    assert big.solver == "3D" and big.auto and 16 <= big.size < 256
    assert big.seconds <= 0.8 * 300 * 1.001
    small = nebula.plan((256, 256, 3), "spherical", views=64, iterations=100, budget=30)
    assert small.size < big.size and small.seconds <= 0.8 * 30 * 1.001
    # The estimate is one timed pass times the passes: 11 for the Lipschitz
    # constant, one per iteration and channel (timings themselves are not
    # compared: they vary from run to run).
    fixed = nebula.plan((256, 256), "spherical", views=64, iterations=100, size=big.size)
    assert not fixed.auto and fixed.size == big.size
    assert fixed.seconds == pytest.approx(
        11 * fixed.pass_seconds + 100 * (fixed.pass_seconds + fixed.vector_seconds), rel=1e-9)
    assert big.seconds == pytest.approx(
        11 * big.pass_seconds + 300 * (big.pass_seconds + big.vector_seconds), rel=1e-9)
    axial = nebula.plan((64, 64, 3), "axial", budget=300)
    assert axial.solver == "slices" and axial.size == 64  # fast path: the image's side
    assert "64^3 voxels (the image's side" in axial.describe(64, 100, 3)


def test_cli_prints_the_estimate_and_progress_lines_when_not_a_terminal(tmp_path):
    from nebula_image import write_nebula_picture

    write_nebula_picture(tmp_path / "n.png", 32, stars=0)
    env = {**__import__("os").environ, "FIELDRAY_PROGRESS_EVERY": "0"}
    r = subprocess.run([sys.executable, "-m", "fieldray.cli", "nebula", str(tmp_path / "n.png"),
                        "-o", str(tmp_path / "m.npy"), "--views", "8", "--iterations", "4"],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert lines[0].startswith("fieldray nebula: 32^3 voxels") and "about" in lines[0]
    prog = [x for x in lines if x.startswith("nebula: ")]
    assert len(prog) >= 4 and "12/12 it (100%)" in prog[-1]
    assert any("left" in x for x in prog[:-1])


def test_inclined_axis_views_rotate_about_the_tilted_axis():
    inc, ang = 35.0, 20.0
    views = tomo.axial_views(12, axis_angle=ang, inclination=inc)
    a = np.radians(ang)
    axis = np.cos(np.radians(inc)) * np.array([np.sin(a), 0, np.cos(a)]) - \
        np.sin(np.radians(inc)) * np.array([0.0, 1.0, 0.0])
    dots = [np.dot(d, axis) for d, _ in views]
    np.testing.assert_allclose(dots, dots[0], atol=1e-9)  # a cone about the axis
    dirs = np.array([d for d, _ in views])
    assert len({tuple(np.round(d, 6)) for d in dirs}) == 12  # a full turn, none repeated
    with pytest.raises(ValueError, match="^inclination: expected a number <= 89"):
        tomo.axial_views(4, inclination=90)


def test_inclined_reconstruction_explains_a_tilted_nebula():
    # A nebula whose axis leans 40 degrees towards the observer: the views of
    # an in-plane axis cannot explain it, the inclined ones can.
    n = 24
    inc = 40.0
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    c, s = np.cos(np.radians(inc)), np.sin(np.radians(inc))
    # Axis direction (x, y, z) = (0, -s, c): coordinates along and across it.
    along = -s * y + c * z
    across2 = x ** 2 + (c * y + s * z) ** 2
    truth = (np.exp(-(across2 / 0.05 + (np.abs(along) - 0.45) ** 2 / 0.04))).astype(np.float32)
    earth = tomo.Projector(truth.shape, tomo.axial_views(1), (n, n))
    image = earth.forward(truth)[0]
    tilted, _ = nebula.reconstruct_nebula(image, "axial", views=16, iterations=40,
                                          inclination=inc)
    flat, _ = nebula.reconstruct_nebula(image, "axial", views=16, iterations=40)

    def err(v):
        return np.sum((v - truth) ** 2) / np.sum(truth ** 2)

    assert err(tilted) < 0.5 * err(flat), (err(tilted), err(flat))
    assert np.corrcoef(tilted.ravel(), truth.ravel())[0, 1] > 0.85


def test_preview_of_an_axial_model_orbits_across_its_axis(observed):
    truth, _ = observed
    about_axis = nebula.orbit_images(truth, frames=4, axis=(0, 0, 1))
    across = nebula.orbit_images(truth, frames=4, axis=nebula.preview_axis("axial", 0.0))
    # About the symmetry axis every frame is the Earth view; across it they differ.
    assert max(np.abs(f - about_axis[0]).max() for f in about_axis) < 0.05
    assert np.abs(across[1] - across[0]).max() > 0.2
    # One exposure for the orbit, set by its brightest frame: the pole-on view
    # outshines the Earth view and is not clipped (it was, normalized to the
    # Earth view).
    assert max(f.max() for f in across) == 1.0 and across[0].max() < 0.8


def test_fits_model_has_a_3d_wcs_in_voxels_and_keeps_the_description(tmp_path, observed):
    truth, img = observed
    h = fits.Header()
    h["OBJECT"] = "bipolar"
    h["TELESCOP"] = "HST"
    for k, v in {"CTYPE1": "RA---TAN", "CTYPE2": "DEC--TAN", "CDELT1": -0.000278,
                 "CDELT2": 0.000278, "CRPIX1": 16, "CRPIX2": 16, "CRVAL1": 83.8,
                 "CRVAL2": -5.4}.items():
        h[k] = v
    nebula.save_model(truth, tmp_path / "m.fits", header=h)
    back = fr.load(tmp_path / "m.fits")
    assert back.spacing == (1.0, 1.0, 1.0) and back.shape == truth.shape
    head = fits.getheader(tmp_path / "m.fits")
    assert head["OBJECT"] == "bipolar" and head["TELESCOP"] == "HST"
    assert [head[f"CTYPE{i}"] for i in (1, 2, 3)] == ["X", "Y", "Z"]
    assert "RA---TAN" not in repr(head) and "CRVAL1" in head and head["CRVAL1"] == 0
    from astropy.wcs import WCS

    assert WCS(head).naxis == 3
    rgb = np.stack([truth] * 3, -1)
    nebula.save_model(rgb, tmp_path / "c.fits", header=h)
    assert fits.getheader(tmp_path / "c.fits")["CTYPE4"] == "RGB"


def test_emission_image_is_the_exact_line_integral_and_upright():
    cube = np.zeros((20, 20, 20), np.float32)
    cube[5:15, 5:15, 5:15] = 2.0
    img = nebula.emission_image(cube, (0, 1, 0), size=(64, 64))
    # Through the middle: 10 voxels of value 2 (the integral in voxel units).
    assert img[32, 32] == pytest.approx(20.0, rel=0.02)
    # A blob at high z and low x is at the top left, as the renderer shows it.
    v = np.zeros((32, 32, 32), np.float32)
    v[24:28, 14:18, 4:8] = 1
    e = nebula.emission_image(v, (0, 1, 0), size=(64, 64))
    ys, xs = np.nonzero(e > 0.5 * e.max())
    r = fr.render(fr.Volume(v), "bands", fr.Camera.orbit(fr.Volume(v), azimuth=0, elevation=0,
                                                         orthographic=True), size=(64, 64))
    ry, rx = np.nonzero(r[..., 3] > 0.5 * r[..., 3].max())
    assert ys.mean() < 32 and xs.mean() < 32
    assert abs(ys.mean() - ry.mean()) < 2 and abs(xs.mean() - rx.mean()) < 2


def test_cli_renders_an_rgb_model_as_an_emission_volume(tmp_path):
    truth = np.stack([bipolar_nebula(24) * c for c in (1.0, 0.5, 0.25)], -1)
    np.save(tmp_path / "m.npy", truth)
    nebula.save_model(truth, tmp_path / "m.fits")
    for name in ("m.npy", "m.fits"):
        out = tmp_path / f"{name}.png"
        assert main(["render", str(tmp_path / name), "-o", str(out), "--size", "48",
                     "--azimuth", "0", "--elevation", "0", "-q"]) == 0
        px = np.asarray(Image.open(out).convert("RGB")).astype(float)
        # The colour ratio of the model survives (red brightest, blue least) ...
        assert px[..., 0].mean() > px[..., 1].mean() > px[..., 2].mean() > 0
        # ... and it is well exposed: the brightest pixels near white, not clipped wide.
        assert 200 <= px[..., 0].max() <= 255 and (px[..., 0] >= 255).mean() < 0.01
    assert main(["render", str(tmp_path / "m.npy"), "-o", str(tmp_path / "x.png"),
                 "--model", "ao", "-q"]) == 2
