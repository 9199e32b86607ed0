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


@pytest.fixture(scope="module")
def observed():
    n = 32
    truth = bipolar_nebula(n)
    p = tomo.Projector(truth.shape, tomo.axial_views(2), (n, n))
    return truth, p.forward(truth)[0]


def test_png_and_fits_images_load_the_same_way(tmp_path, observed):
    _, img = observed
    Image.fromarray((img / img.max() * 255).astype(np.uint8)).save(tmp_path / "a.png")
    h = fits.Header()
    h["OBJECT"] = "bipolar"
    fits.PrimaryHDU(img[::-1], header=h).writeto(tmp_path / "a.fits")  # FITS rows bottom-up
    png, none = nebula.load_image(tmp_path / "a.png")
    fit, head = nebula.load_image(tmp_path / "a.fits")
    assert none is None and head["OBJECT"] == "bipolar"
    np.testing.assert_allclose(png, img / img.max(), atol=1 / 255)
    np.testing.assert_allclose(fit, img, rtol=1e-6)


def test_background_and_star_mask():
    rng = np.random.default_rng(0)
    img = np.full((40, 40), 3.0, np.float32) + 0.01 * rng.random((40, 40)).astype(np.float32)
    img[10:30, 10:30] += 1.0  # the nebula
    img[5, 35] += 50.0        # a star
    out = nebula.prepare_image(img, star_mask=3.0)
    assert out[20, 20] == pytest.approx(1.0, abs=0.05)
    assert out[5, 35] < 0.1 and out[0, 0] < 0.05
    with pytest.raises(ValueError, match="^image: NaN"):
        nebula.prepare_image(np.full((8, 8), np.nan))
    with pytest.raises(ValueError, match="^image: nothing left"):
        nebula.prepare_image(np.ones((8, 8)))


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
    common = ["--views", "6", "--iterations", "5", "--size", "16", "-q"]
    assert main(["nebula", str(tmp_path / "gray.png"), "-o", str(tmp_path / "none.npy"),
                 "--background", "none", *common]) == 0
    assert main(["nebula", str(tmp_path / "cut.png"), "-o", str(tmp_path / "t.npy"),
                 "--background", "transparent", *common]) == 0
    assert main(["nebula", str(tmp_path / "gray.png"), "-o", str(tmp_path / "auto.npy"),
                 "--background", "auto", *common]) == 0
    none, cut = np.load(tmp_path / "none.npy"), np.load(tmp_path / "t.npy")
    assert none.max() > 0 and np.array_equal(none, cut)
    # A sky of 0.2 everywhere: transparent keeps it, a value subtracts it.
    sky = nebula.load_image(tmp_path / "gray.png")[0] + 0.2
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
    with pytest.raises(ValueError, match="background"):
        nebula.prepare_image(np.ones((8, 8)), background="sky")


def _interrupt_at(stop_channel, stop_iteration):
    def callback(c, i, x, info):
        if (c, i) == (stop_channel, stop_iteration):
            raise KeyboardInterrupt
    return callback


@pytest.mark.parametrize("rgb", [False, True])
def test_api_checkpoint_and_resume_give_the_uninterrupted_result(tmp_path, observed, rgb):
    """A run interrupted (Ctrl-C in the progress callback) writes a
    checkpoint; resuming it with the same function gives exactly the
    uninterrupted run's model and records. An RGB run is stopped in its
    second channel."""
    _, img = observed
    image = np.stack([img, 0.5 * img, 0.25 * img], -1) if rgb else img
    kw = dict(views=8, size=16, iterations=12, gamma="radial:0.3", constrain_front=True,
              inner=2)
    full, full_infos = nebula.reconstruct_nebula(image, **kw)
    ckpt = tmp_path / "run.npz"
    stop = (1, 4) if rgb else (0, 5)
    with pytest.raises(KeyboardInterrupt):
        nebula.reconstruct_nebula(image, **kw, checkpoint=ckpt, callback=_interrupt_at(*stop))
    assert nebula.checkpoint_done(ckpt) == ([12, 4, 0] if rgb else [5])
    seen = []
    vol, infos = nebula.reconstruct_nebula(image, **kw, checkpoint=ckpt, resume=True,
                                           callback=lambda c, i, x, info: seen.append((c, i)))
    assert seen[0] == ((1, 5) if rgb else (0, 6)) and seen[-1] == ((2, 12) if rgb else (0, 12))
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
