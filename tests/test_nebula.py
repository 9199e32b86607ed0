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
    with pytest.raises(ValueError, match="NaN"):
        nebula.prepare_image(np.full((8, 8), np.nan))
    with pytest.raises(ValueError, match="nothing left"):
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
    assert np.load(out).max() > 0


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
