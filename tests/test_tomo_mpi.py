"""Tomography over MPI ranks (thesis Section 7.6, Fig. 7.5): z-slabs of the
volume sharing their boundary planes, partial images composited round robin,
the adjoint's shared planes summed. Under ``mpiexec -n 2`` and ``-n 4`` the
forward and adjoint projections equal the one-rank ones, adjointness holds
across ranks, and ``reconstruct(..., comm=)`` gives the one-rank volume
(1e-5 relative) for spherical and jittered axial views, constrained or not,
and for colour volumes (the channels in one traversal)."""

import json
from pathlib import Path

import numpy as np
import pytest
from mpirun import ENV, MPIEXEC, require_mpi, run_script

import fieldray.tomo as T

require_mpi("tomography over ranks")

SCRIPT = Path(__file__).with_name("tomo_mpi.py")


def _nebula(n):
    z, y, x = np.indices((n, n + 2, n - 1))
    c = np.array([n / 2, (n + 2) / 2, (n - 1) / 2])
    r2 = (x - c[2]) ** 2 + (y - c[1]) ** 2 + (z - c[0]) ** 2
    shell = np.exp(-((np.sqrt(r2) - 0.3 * n) ** 2) / 6.0)
    return (shell * (1 + 0.3 * np.sin(x / 2.0))).astype(np.float32)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tomo_mpi")
    rng = np.random.default_rng(5)
    specs = {
        "spherical": (T.spherical_views(10, seed=3), {"iterations": 12}),
        "jittered": (T.axial_views(12, jitter=0.1, seed=4),
                     {"iterations": 10, "gamma": 0.02, "constrain_view": 0, "inner": 2}),
        # Colour: three channels in one traversal, over the ranks too.
        "colour": (T.spherical_views(8, seed=6), {"iterations": 8, "gamma": 0.01}),
    }
    arrays, spec, refs = {}, {}, {}
    for name, (views, options) in specs.items():
        vol = _nebula(18)
        if name == "colour":
            vol = np.stack([vol, vol[::-1] * 0.5, np.roll(vol, 3, axis=2)], -1)
        P = T.Projector(vol.shape[:3], views, (24, 26))
        assert P.slice_axis is None  # the 3D path
        b = P.forward(vol)
        arrays[f"{name}/views"] = np.array(views)
        arrays[f"{name}/b"] = b
        arrays[f"{name}/volume"] = vol
        arrays[f"{name}/y"] = rng.standard_normal(b.shape).astype(np.float32)
        spec[name] = {"shape": list(vol.shape[:3]), "image": [24, 26], "options": options}
        x1, info1 = T.reconstruct(b, P, **options)
        residual = np.asarray([i.residual for i in info1]).T if name == "colour" else \
            np.asarray(info1.residual)
        refs[name] = (P.forward(vol), P.adjoint(b), x1, residual)
    path = tmp / "cases.npz"
    np.savez(path, spec=json.dumps(spec), **arrays)
    return tmp, path, refs


@pytest.mark.parametrize("n", [2, 4])
def test_projections_and_reconstructions_over_ranks_equal_one_rank(setup, n):
    tmp, path, refs = setup
    out, _ = run_script(SCRIPT, n, path, out=tmp / f"out{n}.npz")
    for name, (fx, ab, x1, residual1) in refs.items():
        rel = lambda a, b: float(np.abs(a - b).max() / np.abs(b).max())  # noqa: E731
        assert rel(out[f"{name}/forward"], fx) <= 1e-6, name
        assert rel(out[f"{name}/adjoint"], ab) <= 1e-6, name
        lhs, rhs = out[f"{name}/adjointness"]
        assert abs(lhs - rhs) <= 1e-5 * abs(lhs), (name, lhs, rhs)
        assert rel(out[f"{name}/x"], x1) <= 1e-5, (name, rel(out[f"{name}/x"], x1))
        assert out[f"{name}/residual"].shape == residual1.shape
        np.testing.assert_allclose(out[f"{name}/residual"], residual1, rtol=1e-4)


def test_cli_nebula_under_mpiexec_writes_the_one_process_model(tmp_path):
    import subprocess
    import sys

    from PIL import Image

    yy, xx = np.mgrid[0:30, 0:30]
    img = np.exp(-((np.hypot(xx - 14.5, yy - 15) - 8) ** 2) / 8) * 220
    Image.fromarray(img.astype(np.uint8)).save(tmp_path / "neb.png")
    args = ["-m", "fieldray.cli", "nebula", str(tmp_path / "neb.png"), "--symmetry", "spherical",
            "--views", "8", "--size", "20", "--iterations", "6", "--star-mask", "off", "-q"]
    one = subprocess.run([sys.executable, *args, "-o", str(tmp_path / "one.npy")], env=ENV,
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    two = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, *args, "-o",
                          str(tmp_path / "two.npy")], env=ENV, capture_output=True, text=True,
                         timeout=300)
    assert two.returncode == 0, two.stderr
    a, b = np.load(tmp_path / "one.npy"), np.load(tmp_path / "two.npy")
    assert a.shape == (20, 20, 20) and a.max() > 0
    assert np.abs(a - b).max() <= 1e-5 * a.max()
    assert not list(tmp_path.glob("*.checkpoint.npz"))  # removed once, by rank 0


def test_the_slice_path_splits_its_slices_over_the_ranks(tmp_path):
    """Exact axial views: each rank takes a run of slices (no compositing);
    the reconstruction is the one-rank slice-path volume to float rounding."""
    import subprocess
    import sys


    vol = _nebula(20)
    views = T.axial_views(10)
    P = T.Projector(vol.shape, views, (24, 26))
    assert P.slice_axis == "z"
    b = P.forward(vol)[0] + 0.01  # one image for every view, light outside the volume
    kw = dict(iterations=12, gamma=0.01, constrain_view=0, inner=2)
    x1, info1 = T.reconstruct(b, P, **kw)
    bc = np.stack([b, 0.5 * b[::-1]], -1)  # two channels
    xc1, _ = T.reconstruct(bc, P, **kw)
    np.save(tmp_path / "b.npy", b)
    np.save(tmp_path / "bc.npy", bc)
    script = tmp_path / "slices.py"
    script.write_text(f"""
import numpy as np
from mpi4py import MPI
import fieldray.tomo as T
comm = MPI.COMM_WORLD
P = T.Projector({vol.shape}, T.axial_views(10), (24, 26))
b = np.load({str(tmp_path / 'b.npy')!r})
x, info = T.reconstruct(b, P, comm=comm, **{kw!r})
xc, _ = T.reconstruct(np.load({str(tmp_path / 'bc.npy')!r}), P, comm=comm, **{kw!r})
from fieldray.distributed.tomo import DistributedSliceOperator
op = DistributedSliceOperator(P._slices(), comm)
shares = comm.gather(op.volume_shape[-1], root=0)
if comm.rank == 0:
    np.save({str(tmp_path / 'x.npy')!r}, x)
    np.save({str(tmp_path / 'xc.npy')!r}, xc)
    np.save({str(tmp_path / 'res.npy')!r}, np.asarray(info.residual))
    print("shares", shares)
""")
    for n in (2, 3):
        p = subprocess.run([str(MPIEXEC), "-n", str(n), sys.executable, str(script)], env=ENV,
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
        shares = eval(p.stdout.split("shares", 1)[1])
        assert len(shares) == n and sum(shares) == 20  # every slice once, split
        x = np.load(tmp_path / "x.npy")
        assert np.abs(x - x1).max() <= 1e-5 * np.abs(x1).max()
        xc = np.load(tmp_path / "xc.npy")
        assert xc.shape == xc1.shape and np.abs(xc - xc1).max() <= 1e-5 * np.abs(xc1).max()
        np.testing.assert_allclose(np.load(tmp_path / "res.npy"), info1.residual, rtol=1e-5)
