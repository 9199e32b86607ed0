"""The command line with real data as users bring it (issue 15): help that
lists every readable format, a closed pipe, 2-D images, out-of-range options."""

import os
import subprocess
import sys
import time

import numpy as np
import pytest

import fieldray as fr
from fieldray import io
from fieldray.cli import main


@pytest.mark.parametrize("command", ["render", "info"])
def test_help_lists_every_format_load_reads(command, capsys):
    assert main([command, "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps the help text
    assert ".fits" in out
    for ext in io._EXTENSIONS:
        assert ext in out, ext


def _fieldray(*args):
    return [sys.executable, "-c", "import sys; from fieldray.cli import main; "
            "sys.exit(main(sys.argv[1:]))", *args]


def test_closed_pipe_is_a_quiet_exit():
    """``fieldray info X | head -1``: the reader goes after the first line of a
    long listing (more than a pipe buffer, so the writer is still writing)."""
    p = subprocess.Popen(_fieldray("info", "dataset:hydrogen:16", "--bins", "5000"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout.readline().startswith(b"shape")
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141
    assert err == ""


def test_pipe_closed_before_the_first_line():
    r, w = os.pipe()
    os.close(r)  # no reader at all: the first write fails
    try:
        p = subprocess.run(_fieldray("info", "dataset:hydrogen:8"), stdout=w,
                           stderr=subprocess.PIPE, timeout=60)
    finally:
        os.close(w)
    assert p.returncode == 141
    assert p.stderr.decode() == ""


def test_other_broken_pipes_are_still_errors(monkeypatch, capsys):
    """Only stdout's reader going away is quiet: a broken pipe elsewhere (a dead
    ffmpeg) is reported."""
    import fieldray.cli as cli

    def boom(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cli, "cmd_presets", boom)
    assert main(["presets"]) == 2
    assert "Broken pipe" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["img.npy", "img.png", "img.fits", "missing.nrrd"])
def test_2d_image_as_input_names_input(tmp_path, capsys, name):
    """A 2-D picture or array given as INPUT: the error names INPUT (the
    argument the user typed, not load's 'path') and asks for a 3-D volume."""
    import numpy as np
    from PIL import Image

    path = tmp_path / name
    img = np.linspace(0, 1, 20 * 30, dtype=np.float32).reshape(20, 30)
    if name.endswith(".npy"):
        np.save(path, img)
    elif name.endswith(".png"):
        Image.fromarray((img * 255).astype(np.uint8)).save(path)
    elif name.endswith(".fits"):
        from astropy.io import fits

        fits.writeto(path, img)
    for command in ("render", "info"):
        extra = ["-o", str(tmp_path / "out.png")] if command == "render" else []
        assert main([command, str(path), *extra]) == 2
        err = capsys.readouterr().err
        assert f"fieldray {command}: error: INPUT {str(path)!r}: " in err, err
        assert "path:" not in err
        if name != "missing.nrrd":
            assert "3-D volume" in err and "fieldray nebula" in err, err
        else:
            assert "no such file" in err
    assert not (tmp_path / "out.png").exists()


_BAD_OPTIONS = [
    ("nebula", "--iterations", "-1"), ("nebula", "--iterations", "0"),
    ("nebula", "--views", "0"), ("nebula", "--size", "-8"), ("nebula", "--inner", "0"),
    ("nebula", "--preview-frames", "0"), ("nebula", "--checkpoint-every", "0"),
    ("nebula", "--jitter", "-2"), ("nebula", "--star-mask", "0"),
    ("nebula", "--axis-angle", "nan"), ("nebula", "--seed", "-1"),
    ("render", "--frames", "0"), ("render", "--frames", "-3"), ("render", "--fps", "0"),
    ("render", "--fps", "inf"), ("render", "--step", "0"), ("render", "--zoom", "-1"),
    ("render", "--fov", "0"), ("render", "--fov", "180"), ("render", "--elevation", "91"),
    ("render", "--azimuth", "nan"), ("render", "--threads", "0"), ("render", "--g", "1"),
    ("render", "--radius", "0"), ("render", "--albedo", "1.5"), ("render", "--emission", "-1"),
    ("render", "--ao-fill", "-0.5"),
    ("info", "--bins", "0"),
]


@pytest.mark.parametrize(("command", "flag", "value"), _BAD_OPTIONS)
def test_out_of_range_numbers_are_refused_by_name(tmp_path, capsys, command, flag, value):
    """A non-positive count or an out-of-range number is a usage error naming
    the option, before any input is read or output written (was: --iterations
    -1 wrote a 0-iteration model, --frames 0 a still image)."""
    out = tmp_path / ("model.nrrd" if command == "nebula" else "out.png")
    target = {"nebula": str(tmp_path / "missing.png"), "render": "dataset:hydrogen:8",
              "info": "dataset:hydrogen:8"}[command]
    argv = [command, target, f"{flag}={value}"] + (["-o", str(out)] if command != "info" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: expected" in err, err
    assert not out.exists()


def test_in_range_numbers_still_work(tmp_path):
    assert main(["render", "dataset:hydrogen:8", "-o", str(tmp_path / "a.png"), "--size", "8",
                 "--frames", "1", "--fov", "179.9", "--elevation", "-90", "--g", "-0.99",
                 "--albedo", "1", "--step", "0.001", "--threads", "1", "-q"]) == 0
    assert (tmp_path / "a.png").exists()


def test_iso_and_interval_outside_the_value_range_are_errors(tmp_path, capsys):
    """An isosurface or interval wholly outside the volume's values is never
    crossed: an error naming the option and the range (in the transfer
    function's units, with the data value translated for a normalized preset);
    one that overlaps the range in part still renders."""
    import numpy as np

    import fieldray as fr

    vol = fr.Volume((np.arange(16 ** 3).reshape(16, 16, 16) % 256).astype(np.uint8))
    fr.save(vol, tmp_path / "u8.nrrd")
    fr.TransferFunction([[0, 1, 1, 1, 0], [255, 1, 1, 1, 1]]).save(tmp_path / "tf.json")
    out = tmp_path / "out.png"
    base = ["render", str(tmp_path / "u8.nrrd"), "-o", str(out), "--size", "8", "-q"]
    bad = [(["--iso", "100"], "--iso: 100", "0 .. 1", "0 .. 255", "0.3922"),
           (["--iso=-0.1"], "--iso: -0.1", "0 .. 1", "0 .. 255"),
           (["--interval", "300:400"], "--interval: 300:400", "0 .. 1", "0 .. 255"),
           (["--tf", str(tmp_path / "tf.json"), "--iso", "300"], "--iso: 300", "0 .. 255"),
           (["--tf", str(tmp_path / "tf.json"), "--interval=-5:-1"], "--interval: -5:-1",
            "0 .. 255")]
    for extra, *wants in bad:
        assert main(base + extra) == 2
        err = capsys.readouterr().err
        for want in wants:
            assert want in err, (extra, err)
        assert not out.exists()
    for extra in (["--iso", "0.5"], ["--iso", "1"], ["--interval", "0.8:2"],
                  ["--tf", str(tmp_path / "tf.json"), "--iso", "100"],
                  ["--tf", str(tmp_path / "tf.json"), "--interval", "200:1000"]):
        assert main(base + extra) == 0, (extra, capsys.readouterr().err)
        out.unlink()


@pytest.mark.parametrize(("name", "frames", "wants"), [
    ("orbit.gif", [], ("a .gif is an orbit animation", "--frames N")),
    ("still.png", ["--frames", "3"], ("written as a .gif",)),
    ("still.bmp", [], ("unknown image extension '.bmp'", ".gif with --frames N")),
    ("still", [], ("unknown image extension '(none)'",)),
])
def test_render_output_and_frames_agree(tmp_path, capsys, name, frames, wants):
    """A .gif without --frames (was: "unknown image extension '.gif'", after
    the whole render) says it needs --frames; checked before any rendering."""
    out = tmp_path / name
    # INPUT does not exist: the -o check comes first, before it is read.
    assert main(["render", str(tmp_path / "missing.nrrd"), "-o", str(out), *frames]) == 2
    err = capsys.readouterr().err
    assert "-o/--output: " in err, err
    for want in wants:
        assert want in err, err
    assert not out.exists()


# -- absurd sizes: refused at once, naming the option and the estimate (issue 15) ----------

@pytest.mark.parametrize("argv, flag", [
    (["render", "dataset:hydrogen:16", "-o", "{d}/x.png", "--size", "32768x32768"], "--size: "),
    (["render", "dataset:hydrogen:16", "-o", "{d}/x.gif", "--size", "30000x30000", "--frames",
      "2"], "--size: 2 frame(s) of 30000x30000 pixels needs about"),
    (["info", "dataset:hydrogen:100000"], "INPUT 'dataset:hydrogen:100000': a 100000^3 volume"),
    (["render", "dataset:turbulent_shell:4000", "-o", "{d}/x.png"], "INPUT"),
    (["nebula", "{d}/n.png", "-o", "{d}/m.npy", "--size", "100000"], "--size: a 100000^3"),
])
def test_requests_beyond_the_memory_are_refused_in_one_line(tmp_path, monkeypatch, capfd, argv,
                                                            flag):
    from PIL import Image

    px = np.zeros((32, 32), np.uint8)
    px[8:24, 8:24] = 128
    Image.fromarray(px).save(tmp_path / "n.png")
    monkeypatch.setenv("FIELDRAY_MEMORY_LIMIT", "4GiB")  # the same on every machine
    t0 = time.perf_counter()
    assert main([a.format(d=tmp_path) for a in argv]) == 2
    err = capfd.readouterr().err.strip()
    assert flag in err and "more than the 4.0 GiB of memory available" in err, err
    assert len(err.splitlines()) == 1
    assert time.perf_counter() - t0 < 30  # refused before any work (a sanity bound)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["n.png"]


def test_api_frames_beyond_the_memory_raise_before_the_core_allocates(monkeypatch):
    from fieldray.resources import ResourceError

    monkeypatch.setenv("FIELDRAY_MEMORY_LIMIT", "1GiB")
    r = fr.Renderer(fr.datasets.hydrogen(8))
    with pytest.raises(ResourceError, match=r"^size: a 30000x30000 RGBA float32 frame needs"):
        r.render(size=(30000, 30000))
    with pytest.raises(ResourceError, match=r"^region: a 20000x20000"):
        r.render(size=(30000, 30000), region=(0, 0, 20000, 20000))
    assert r.render(size=(30000, 30000), region=(0, 0, 8, 8)).shape == (8, 8, 4)


def test_a_long_render_warns_and_shows_progress_by_rows(tmp_path):
    env = {**os.environ, "FIELDRAY_PROGRESS_EVERY": "0"}
    out = tmp_path / "x.png"
    r = subprocess.run([sys.executable, "-m", "fieldray.cli", "render", "dataset:hydrogen:32",
                        "-o", str(out), "--size", "512", "--step", "0.001", "--threads", "2"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert lines[0].startswith("fieldray render: a long render, up to about"), lines
    rows = [x for x in lines if x.startswith("rendering: ")]
    assert rows and rows[-1].startswith("rendering: 512/512 row (100%)")
    # The banded image is the image (each band is that crop, bitwise).
    from PIL import Image

    vol = fr.datasets.hydrogen(32)
    bands = fr.TransferFunction.preset("bands").with_window("robust")  # the CLI's --range
    ref = fr.render(vol, bands, fr.Camera.orbit(vol), size=(512, 512), step=0.001,
                    background="black")
    want = fr.image.to_srgb8(ref)
    np.testing.assert_array_equal(np.asarray(Image.open(out)), want)


def test_render_spans_presets_over_the_robust_window_by_default(tmp_path, capsys):
    from PIL import Image

    # A reconstructed-model-like field: a soft blob and a few very bright voxels.
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, 32),) * 3, indexing="ij")
    a = np.exp(-(x * x + y * y + z * z) / 0.2).astype(np.float32)
    a[16, 16, 14:18] = 200.0
    np.save(tmp_path / "m.npy", a)
    for rng in ("robust", "full"):
        assert main(["render", str(tmp_path / "m.npy"), "-o", str(tmp_path / f"{rng}.png"),
                     "--tf", "fire", "--size", "64", "--range", rng, "-q"]) == 0
    assert main(["render", str(tmp_path / "m.npy"), "-o", str(tmp_path / "default.png"),
                 "--tf", "fire", "--size", "64", "-q"]) == 0
    px = {k: np.asarray(Image.open(tmp_path / f"{k}.png").convert("RGB")).astype(float)
          for k in ("robust", "full", "default")}
    assert px["full"].mean() < 2  # all but black: the outliers set the range
    assert px["robust"].mean() > 10 * max(px["full"].mean(), 0.1)
    np.testing.assert_array_equal(px["default"], px["robust"])
    assert main(["info", str(tmp_path / "m.npy")]) == 0
    assert "window   " in capsys.readouterr().out
    assert main(["render", str(tmp_path / "m.npy"), "-o", str(tmp_path / "x.png"),
                 "--range", "2:1"]) == 2
