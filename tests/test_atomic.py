"""Every file the package writes goes through one atomic writer
(`fieldray.io.atomic_output`: a scratch file beside the target, then
`os.replace`), so an interrupted write never leaves a half-written file under
the final name and keeps the old file as it was."""

import os

import numpy as np
import pytest

import fieldray as fr
from fieldray import flow, nebula, poisson, tomo
from fieldray.io import atomic_output


def leftovers(folder):
    return [n for n in os.listdir(folder) if n.startswith(".fieldray-")]


def test_atomic_output_replaces_on_success_and_keeps_the_old_file_on_error(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_output(target) as tmp:
            with open(tmp, "w") as f:
                f.write("half of the new cont")
                raise KeyboardInterrupt  # Ctrl-C in the middle of the write
    assert target.read_text() == "old" and leftovers(tmp_path) == []
    with atomic_output(target) as tmp:
        assert os.path.dirname(tmp) != str(tmp_path)  # not under the final name
        assert os.path.basename(tmp) == "a.txt"        # same name: same format
        with open(tmp, "w") as f:
            f.write("new")
        assert target.read_text() == "old"             # not visible before the end
    assert target.read_text() == "new" and leftovers(tmp_path) == []
    with pytest.raises(FileNotFoundError, match="directory"):
        with atomic_output(tmp_path / "missing" / "a.txt"):
            pass


def _info():
    return tomo.ReconstructionInfo(iterations=1, objective=[2.0, 1.0], residual=[0.2, 0.1],
                                   earth_residual=[0.3, 0.2], change=[float("nan"), 0.1])


def _checkpoint(path):
    x = np.ones((4, 4, 4), np.float32)
    nebula.write_checkpoint(path, {0: tomo.FistaState(1, x, x, 1.0, 0.0, "k", _info())}, 1)


def _flow_frames(path):
    sim = flow.FlowSimulation(flow.FlowScene.scaled(24, 16), particles=50)
    folder = os.path.dirname(os.path.dirname(path))  # path is FOLDER/f_frames/frame_00000.png
    flow.animate(sim, os.path.join(folder, "f.gif"), steps=2, every=1)


def _plot(path):
    info = poisson.convergence_study(6, ["jacobi"], ndim=2)
    poisson.plot_convergence({6: info}, path)


vol = np.arange(4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6)
img = np.full((6, 8, 4), 0.5, np.float32)
WRITERS = {
    "image.png": lambda p: fr.save_image(img, p),
    "image.exr": lambda p: fr.save_image(img, p),
    "orbit.gif": lambda p: fr.save_animation([img, img], p),
    "volume.nrrd": lambda p: fr.save(vol, p),
    "volume.nhdr": lambda p: fr.save(vol, p),
    "volume.nii.gz": lambda p: fr.save(vol, p),
    "volume.fits": lambda p: fr.save(vol, p),
    "volume.npz": lambda p: fr.save(vol, p),
    "tf.json": lambda p: fr.TransferFunction.preset("bands").save(p),
    "table.npz": lambda p: fr.ambient.AmbientTable(np.ones((2, 3, 4), np.float32), 20.0,
                                                   (-0.5, 0.5), 0.9).save(p),
    "model.npy": lambda p: nebula.save_model(np.ones((4, 4, 4, 3), np.float32), p),
    "model.fits": lambda p: nebula.save_model(np.ones((4, 4, 4, 3), np.float32), p),
    "log.csv": lambda p: nebula.write_log([_info()], p),
    "log.json": lambda p: nebula.write_log([_info()], p),
    "m.npy.checkpoint.npz": _checkpoint,
    "state.npz": lambda p: tomo.FistaState(1, vol, vol, 1.0, 0.0, "k", _info()).save(p),
    "conv.png": _plot,
    "f_frames/frame_00000.png": _flow_frames,
}


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_every_writer_is_atomic(tmp_path, monkeypatch, name):
    """Interrupted at the last moment (the move into place raises, as Ctrl-C
    would): the old file is untouched and no scratch file is left. A writer
    that wrote to the final name directly would have changed it."""
    path = tmp_path / name
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(b"old")
    real = os.replace

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        WRITERS[name](str(path))
    assert path.read_bytes() == b"old"
    assert leftovers(path.parent) == [] and leftovers(tmp_path) == []
    if name.startswith("f_frames"):
        assert not (tmp_path / "f.gif").exists()
    # And without the interruption the file is written.
    monkeypatch.setattr(os, "replace", real)
    WRITERS[name](str(path))
    assert path.read_bytes() != b"old" and leftovers(path.parent) == []


def test_interrupted_nebula_run_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    """A second Ctrl-C while the checkpoint is being written leaves the
    earlier checkpoint whole."""
    n = 16
    image = np.zeros((n, n), np.float32)
    image[4:12, 6:10] = 1.0
    ckpt = tmp_path / "c.npz"

    def stop_at(k):
        def cb(c, i, x, info):
            if i == k:
                raise KeyboardInterrupt
        return cb

    with pytest.raises(KeyboardInterrupt):
        nebula.reconstruct_nebula(image, views=4, iterations=10, checkpoint=ckpt,
                                  callback=stop_at(3))
    assert nebula.checkpoint_done(ckpt) == [3]
    real_savez = np.savez

    def half_written(f, **arrays):
        f.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", half_written)
    with pytest.raises(KeyboardInterrupt):
        nebula.reconstruct_nebula(image, views=4, iterations=10, checkpoint=ckpt, resume=True,
                                  callback=stop_at(6))
    monkeypatch.setattr(np, "savez", real_savez)
    assert nebula.checkpoint_done(ckpt) == [3] and leftovers(tmp_path) == []
    vol, infos = nebula.reconstruct_nebula(image, views=4, iterations=10, checkpoint=ckpt,
                                           resume=True)
    assert infos[0].iterations == 10


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_written_files_get_the_umask_mode(tmp_path, umask):
    """A file written through atomic_output gets ``0o666 & ~umask``, as other
    tools give a new file, even when the writer created it ``0o600`` (as
    ``mkstemp`` does) or the scratch folder is private."""
    old = os.umask(umask)
    try:
        target = tmp_path / "private.bin"
        with atomic_output(target) as tmp:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            os.write(fd, b"data")
            os.close(fd)
        fr.save(vol, tmp_path / "v.nhdr")
        fr.save_image(img, tmp_path / "i.png")
        for name in ("private.bin", "v.nhdr", "v.raw.gz", "i.png"):
            mode = os.stat(tmp_path / name).st_mode & 0o777
            assert mode == 0o666 & ~umask, (name, oct(mode))
    finally:
        os.umask(old)
