"""The command line, run in-process and as the installed script."""

import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import fieldray as fr
from fieldray.cli import main, subcommands


def test_render_png_and_gif(tmp_path):
    out = tmp_path / "a.png"
    assert main(["render", "dataset:hydrogen:24", "-o", str(out), "--size", "40x30",
                 "--tf", "fire", "--shading", "--preintegrated", "--azimuth", "45",
                 "--zoom", "2", "-q"]) == 0
    im = Image.open(out)
    assert im.size == (40, 30)
    assert np.asarray(im).max() > 50
    gif = tmp_path / "o.gif"
    assert main(["render", "dataset:bucky_ball:16", "-o", str(gif), "--frames", "4",
                 "--size", "24", "-q"]) == 0
    assert Image.open(gif).n_frames == 4


def test_render_file_with_tf_json(tmp_path):
    """The EXR the CLI writes holds the linear float image the API renders for
    the same volume, transfer function and camera (no sRGB encoding, no
    8-bit rounding: NRRD, JSON and ZIP-compressed float EXR are lossless)."""
    import OpenEXR

    vol = fr.datasets.marschner_lobb(20)
    tf = fr.TransferFunction.preset("bands")
    fr.save(vol, tmp_path / "ml.nrrd")
    tf.save(tmp_path / "tf.json")
    assert main(["render", str(tmp_path / "ml.nrrd"), "-o", str(tmp_path / "ml.exr"),
                 "--tf", str(tmp_path / "tf.json"), "--size", "16x12", "--azimuth", "50",
                 "--elevation", "10", "--zoom", "1.3", "--background", "#203040", "-q"]) == 0
    # The CLI spans presets over the robust value window (--range robust).
    want = fr.render(vol, tf.with_window("robust"),
                     fr.Camera.orbit(vol, azimuth=50, elevation=10, zoom=1.3),
                     size=(16, 12), background="#203040")
    assert np.ptp(want[..., 0]) > 0.1  # volume and background both in view
    with OpenEXR.File(str(tmp_path / "ml.exr")) as f:
        got = f.channels()["RGBA"].pixels
    assert got.shape == (12, 16, 4) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


def test_render_with_illumination_models(tmp_path):
    outs = {}
    for model in ("shadow", "ao", "ambient"):
        out = tmp_path / f"{model}.png"
        assert main(["render", "dataset:turbulent_shell:32", "-o", str(out), "--size", "32x32",
                     "--tf", "fire", "--model", model, "--light", "point:center:2",
                     "--light", "dir:1,0,-1:0.5,0.5,1", "--g", "0.6", "--radius", "4",
                     "--shading", "-q"]) == 0
        outs[model] = np.asarray(Image.open(out)).astype(float)
        assert outs[model][..., :3].max() > 40
    assert np.abs(outs["shadow"] - outs["ambient"]).mean() > 1


def test_light_specs_are_checked(tmp_path, capsys):
    for spec in ("point:1,2", "spot:0,0,0", "dir:a,b,c", "point:1,2,3:x"):
        assert main(["render", "dataset:hydrogen:8", "-o", str(tmp_path / "x.png"),
                     "--model", "shadow", "--light", spec]) == 2
        assert "--light" in capsys.readouterr().err
    assert main(["render", "dataset:hydrogen:8", "-o", str(tmp_path / "x.png"),
                 "--model", "ambient", "--g", "1.5"]) == 2
    assert "g:" in capsys.readouterr().err


def test_precompute_ambient_writes_a_table(tmp_path):
    out = tmp_path / "t.npz"
    assert main(["precompute-ambient", "--albedo", "0.5", "--theta", "8", "--tau", "4",
                 "--g-count", "3", "--paths", "16", "-o", str(out), "-q"]) == 0
    t = fr.ambient.AmbientTable.load(out)
    assert t.values.shape == (3, 4, 8) and t.albedo == 0.5 and t.paths == 16
    assert main(["precompute-ambient", "--albedo", "0.2,0.3", "--theta", "4", "--tau", "2",
                 "--g-count", "1", "--g-max", "0", "--paths", "4", "-o", str(tmp_path / "d"),
                 "-q"]) == 0
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == [
        "ambient_albedo0.20.npz", "ambient_albedo0.30.npz"]


def test_info_prints_the_facts(tmp_path, capsys):
    a = np.arange(2 * 3 * 4, dtype=np.uint16).reshape(2, 3, 4)
    a.tofile(tmp_path / "v_4x3x2_uint16.raw")
    assert main(["info", str(tmp_path / "v_4x3x2_uint16.raw"), "--spacing", "1,2,3"]) == 0
    out = capsys.readouterr().out
    assert "4 x 3 x 2 (x, y, z)" in out
    assert "uint16" in out and "(1.0, 2.0, 3.0)" in out
    assert "0 .. 23" in out and "histogram" in out


def test_errors_are_reported_not_raised(tmp_path, capsys):
    assert main(["render", str(tmp_path / "missing.nrrd"), "-o", str(tmp_path / "x.png")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["render", "dataset:nope", "-o", str(tmp_path / "x.png")]) == 2
    assert main(["render", "dataset:hydrogen:big", "-o", str(tmp_path / "x.png")]) == 2
    assert "integer N" in capsys.readouterr().err
    np.save(tmp_path / "v.npy", np.zeros((3, 3, 3), np.uint8))
    assert main(["info", str(tmp_path / "v.npy"), "--spacing", "1,x,2"]) == 2
    assert "--spacing" in capsys.readouterr().err
    assert main(["render", "dataset:hydrogen:8", "-o", str(tmp_path / "x.png"),
                 "--tf", "nope"]) == 2
    assert "unknown name" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_demo_writes_images_and_index(tmp_path):
    assert main(["demo", "-o", str(tmp_path), "--size", "32x32", "-q"]) == 0
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(pngs) >= 4
    index = (tmp_path / "index.html").read_text()
    assert all(p in index for p in pngs)
    for p in pngs:
        assert np.asarray(Image.open(tmp_path / p))[..., :3].max() > 40, p


# Enumerated from the parser itself, so a new subcommand is covered without
# touching this list.
SUBCOMMANDS = sorted(subcommands())


def test_the_parser_lists_the_subcommands():
    assert {"render", "info", "demo", "presets", "nebula", "precompute-ambient", "poisson",
            "flow"} <= set(SUBCOMMANDS)


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_every_subcommand_has_help_naming_its_options(name, capsys):
    assert main([name, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: fieldray {name}")
    parser = subcommands()[name]
    for action in parser._actions:
        for flag in action.option_strings:
            assert flag in out, f"fieldray {name} --help does not name {flag}"
        if not action.option_strings:  # positionals by their metavar
            assert (action.metavar or action.dest) in out
        if action.help and action.option_strings != ["-h", "--help"]:
            # The help text itself is shown (its first word at least).
            assert action.help.split()[0] in out


def test_top_level_help_and_the_module_entry_point():
    r = subprocess.run([sys.executable, "-m", "fieldray.cli", "--help"], capture_output=True,
                       text=True)
    assert r.returncode == 0 and r.stdout.startswith("usage: fieldray")
    for name in SUBCOMMANDS:
        assert name in r.stdout
    assert main(["--version"]) == 0
    assert main(["render"]) == 2  # missing INPUT and -o: a usage error, not a traceback


def test_render_transparent_background_has_alpha(tmp_path):
    out = tmp_path / "t.png"
    assert main(["render", "dataset:hydrogen:16", "-o", str(out), "--size", "24",
                 "--background", "transparent", "-q"]) == 0
    a = np.asarray(Image.open(out))
    assert a.shape == (24, 24, 4) and a[0, 0, 3] == 0 and a[..., 3].max() > 0
    assert main(["render", "dataset:hydrogen:16", "-o", str(out), "--size", "24",
                 "--background", "white", "-q"]) == 0
    assert np.asarray(Image.open(out)).shape == (24, 24, 3)


def test_ctrl_c_interrupts_a_long_render():
    """SIGINT during a render stops the kernel and raises KeyboardInterrupt
    (the render itself would take far longer than the wait below)."""
    import signal
    import time

    script = (
        "import sys, fieldray as fr\n"
        "v = fr.datasets.marschner_lobb(64)\n"
        "print('ready', flush=True)\n"
        "fr.render(v, 'bands', size=(8000, 8000), step=0.05, shading=True,"
        " early_termination=2.0)\n"
        "print('finished', flush=True)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        raise AssertionError("the render did not stop on SIGINT") from None
    assert "finished" not in out
    assert "KeyboardInterrupt" in err and p.returncode != 0


def test_render_exposure_and_tone_reach_the_png(tmp_path):
    out = tmp_path / "lit.png"
    args = ["render", "dataset:turbulent_shell:32", "-o", str(out), "--size", "24x20",
            "--tf", "fire", "--model", "ambient", "--light", "point:center:2", "--radius", "4",
            "--exposure", "0.5", "--tone", "filmic", "-q"]
    assert main(args) == 0
    vol = fr.datasets.turbulent_shell(32)
    fire = fr.TransferFunction.preset("fire").with_window("robust")  # the CLI's --range
    img = fr.render(vol, fire, fr.Camera.orbit(vol), size=(24, 20), model="ambient",
                    lights=[fr.PointLight(vol.center, 2.0)], radius=4, exposure=0.5,
                    background="black")
    want = fr.to_srgb8(img, "filmic")
    got = np.asarray(Image.open(out))
    assert got.shape == want.shape and np.abs(got.astype(int) - want).max() <= 1
    assert not np.array_equal(want, fr.to_srgb8(img))  # the curve made a difference
    assert main(args[:-5] + ["--tone", "aces", "-q"]) == 2  # a usage error


def test_info_says_how_a_flipped_nifti_was_oriented(tmp_path, capsys):
    import nibabel as nib

    las = np.diag([-2.0, 1.5, 1.0, 1.0])
    las[:3, 3] = (20.0, -5.0, 3.0)
    data = np.arange(4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6)  # nibabel: [i, j, k]
    nib.save(nib.Nifti1Image(data, las), str(tmp_path / "las.nii"))
    assert main(["info", str(tmp_path / "las.nii")]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("orientation"))
    assert "LAS" in line and "flipped x" in line
    assert main(["info", "dataset:hydrogen:8"]) == 0
    assert "orientation" not in capsys.readouterr().out  # nothing to say without an affine


def _marked_volume():
    """A cube of faint density with a bright blob at the patient's right
    (+x in RAS), front (+y) and top (+z) corner regions apart."""
    a = np.full((24, 24, 24), 0.05, np.float32)
    a[8:16, 8:16, 18:23] = 1.0  # [z, y, x]: x high = right (RAS)
    return a


@pytest.mark.parametrize("space, right_is_plus_x", [("RAS", True), ("LPS", False)])
def test_medical_views_follow_the_files_anatomical_axes(tmp_path, space, right_is_plus_x):
    import nrrd

    a = _marked_volume()
    if not right_is_plus_x:
        a = a[:, :, ::-1].copy()  # LPS: +x is left, so the blob sits at low x
    names = {"RAS": "right-anterior-superior", "LPS": "left-posterior-superior"}
    header = {"space": names[space], "space directions": np.eye(3),
              "space origin": np.zeros(3)}
    nrrd.write(str(tmp_path / "v.nrrd"), a.transpose(2, 1, 0).copy(), header)  # pynrrd: x first
    vol = fr.load(tmp_path / "v.nrrd")
    assert vol.source_space == space
    tf = fr.TransferFunction.from_points([(0, 1, 1, 1, 0), (0.5, 1, 1, 1, 0), (1, 1, 1, 1, 2)])
    for view, right_on_image_left in [("anterior", True), ("posterior", False),
                                     ("inferior", True), ("superior", False)]:
        img = fr.render(vol, tf, fr.Camera.view(vol, view), size=(32, 32))
        cols = img[..., 3].sum(axis=0)
        left, right = cols[:16].sum(), cols[16:].sum()
        assert (left > right) == right_on_image_left, (space, view, left, right)
    out = tmp_path / "ant.png"
    assert main(["render", str(tmp_path / "v.nrrd"), "-o", str(out), "--view", "anterior",
                 "--size", "32x32", "-q"]) == 0
    assert main(["render", str(tmp_path / "v.nrrd"), "-o", str(tmp_path / "a.gif"),
                 "--view", "left", "--frames", "3", "-q"]) == 2


def test_info_names_the_world_axes(tmp_path, capsys):
    import nrrd

    header = {"space": "left-posterior-superior", "space directions": np.eye(3),
              "space origin": np.zeros(3)}
    nrrd.write(str(tmp_path / "v.nrrd"), np.zeros((3, 3, 3), np.float32), header)
    assert main(["info", str(tmp_path / "v.nrrd")]) == 0
    assert "+x left, +y posterior, +z superior" in capsys.readouterr().out
    assert main(["info", "dataset:hydrogen:8"]) == 0
    assert "+x right, +y anterior, +z superior (assumed" in capsys.readouterr().out


def test_scattering_models_do_not_clip_by_default(tmp_path):
    """Issue 15: ambient scattering with a bone preset on a skull-stripped
    MRI clipped much of the brain to white. --tone auto (the default) rolls
    the highlights off for the scattering models (benchmarks/exposure.py
    measures the shares on the demo scenes)."""
    fr.save(fr.datasets.head(64, stripped=True), tmp_path / "brain.nii.gz")

    def white_share(*extra):
        out = tmp_path / "b.png"
        assert main(["render", str(tmp_path / "brain.nii.gz"), "-o", str(out), "--model",
                     "ambient", "--tf", "bone", "--shading", "--view", "left", "--size", "96",
                     "--background", "black", *extra, "-q"]) == 0
        px = np.asarray(Image.open(out).convert("RGB"))
        covered = px.max(-1) > 8
        return float((px[covered] >= 255).any(-1).mean())

    clipped = white_share("--tone", "clip")
    assert clipped > 0.03  # what users met (with the robust window already)
    assert white_share() == 0.0 < clipped
