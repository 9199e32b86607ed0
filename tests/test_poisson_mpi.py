"""The Poisson solver over MPI ranks (thesis Section 8.5): z-slabs with
ghost planes, the halo exchange overlapped or not. Under ``mpiexec -n 2``
and ``-n 4`` the solution equals the one-rank solution to 1e-10 relative
with the same iteration count, for 2D and 3D domains with obstacles, free
surfaces and floating (pure-Neumann) regions, slabs of unequal thickness
and a rank holding a single plane, for every preconditioner that runs over
ranks, the multigrid with its coarse levels gathered and with all but the
coarsest over the ranks; the overlapped and non-overlapped variants give the same iterates
bit for bit."""

import json
from pathlib import Path

import numpy as np
import pytest
from mpirun import ENV, MPIEXEC, require_mpi, run_script

import fieldray.poisson as P

require_mpi("the solvers over ranks")

SCRIPT = Path(__file__).with_name("poisson_mpi.py")


def _cases():
    rng = np.random.default_rng(7)
    cases, arrays = {}, {}
    # 3D: a solid block, a pool of AIR on top (free surface), walls outside.
    t3 = np.zeros((22, 17, 15), np.int8)
    t3[6:11, 4:12, 3:9] = P.SOLID
    t3[-3:, :, :] = P.AIR
    t3[-4, 5:9, 5:9] = P.AIR  # an uneven surface
    # 2D: obstacles, Dirichlet outside.
    t2 = np.zeros((41, 29), np.int8)
    t2[10:18, 6:11] = P.SOLID
    t2[25:27, :20] = P.SOLID
    # Floating regions: a walled box (pure Neumann everywhere), and a pocket
    # sealed off by SOLID inside a Dirichlet problem.
    closed = np.zeros((14, 9, 8), np.int8)
    closed[5:8, 2:6, 2:5] = P.SOLID
    pocket = np.zeros((18, 12, 10), np.int8)
    pocket[4:11, 3:9, 2:8] = P.SOLID
    pocket[5:10, 4:8, 3:7] = P.FLUID  # sealed: floating
    # (block: block-ssor's block, dividing the cells of a plane)
    specs = {
        "closed3d": (closed, 1.0, "solid", {"2": [3, 11], "4": [4, 3, 1, 6]}, 36),
        "pocket3d": (pocket, 1.0, "air", {"2": [7, 11], "4": [6, 2, 5, 5]}, 60),
        "box3d": (t3, (1.0, 0.8, 1.2), "solid",
                  {"2": [1, 21], "4": [5, 1, 9, 7]}, 51),
        "plane2d": (t2, 1.0, "air", {"2": [30, 11], "4": [1, 20, 1, 19]}, 29),
        "even3d": (np.zeros((16, 12, 10), np.int8), 1.0, "air", {}, 40),
    }
    for name, (types, spacing, outside, planes, block) in specs.items():
        b = rng.standard_normal(types.shape)
        b[types == P.AIR] = rng.uniform(-1, 1, int((types == P.AIR).sum()))  # Dirichlet values
        arrays[f"{name}/types"] = types
        arrays[f"{name}/b"] = b
        cases[name] = {"spacing": spacing, "outside": outside, "planes": planes, "block": block,
                       "rtol": 1e-12,
                       "preconds": ["none", "jacobi", "ip", "block-ssor", "mg", "mg-deep"]}
    return cases, arrays


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("poisson_mpi")
    cases, arrays = _cases()
    path = tmp / "cases.npz"
    np.savez(path, spec=json.dumps(cases), **arrays)
    refs = {}
    for name, c in cases.items():
        dom = P.Domain(arrays[f"{name}/types"], c["spacing"], c["outside"])
        for pc in c["preconds"]:
            # mg-deep: the multigrid with every level but the coarsest over the
            # ranks (mg: the coarse levels gathered), the same V-cycle as one rank's.
            refs[f"{name}/{pc}"] = P.solve(arrays[f"{name}/b"], dom, precond=pc.split("-deep")[0],
                                           rtol=c["rtol"], block=c["block"])
    return tmp, path, refs


@pytest.mark.parametrize("n", [2, 4])
def test_solutions_over_ranks_equal_the_one_rank_solution(setup, n):
    tmp, path, refs = setup
    images, stats = run_script(SCRIPT, n, path, out=tmp / f"out{n}.npz")
    for key, (x1, info1) in refs.items():
        assert info1.converged, key
        if key.startswith(("closed", "pocket")):
            assert info1.projected > 0, key  # the null space was there to remove
        for variant in ("ov", "no"):
            k = f"{key}/{variant}"
            x = images[k]
            rel = np.abs(x - x1).max() / np.abs(x1).max()
            assert rel <= 1e-10, f"{k} on {n} ranks: relative difference {rel:.2e}"
            it, it1 = stats[k]["iterations"], info1.iterations
            if it != it1:
                # Only where a run ends at the tolerance's very edge may the
                # rounding of the sums decide one iteration.
                edge = info1.residuals[min(it, it1)] / info1.tolerance
                assert abs(it - it1) == 1 and 0.98 <= edge <= 1.02, (k, it, it1, edge)
            assert stats[k]["converged"], k
        # Overlapping the exchange with the interior rows changes nothing.
        assert np.array_equal(images[f"{key}/ov"], images[f"{key}/no"]), key
        assert np.array_equal(images[f"{key}/ov/residuals"], images[f"{key}/no/residuals"]), key


FAULT = """
import sys
import numpy as np
from mpi4py import MPI
import fieldray.poisson as P
comm = MPI.COMM_WORLD
dom = P.Domain.box((12, 10, 8))
b = np.ones((12, 10, 8))
if comm.rank == int(sys.argv[1]):
    b[3, 3, 3] = np.nan  # bad input on one rank only
try:
    P.solve(b, dom, comm=comm)
except ValueError as e:
    print(f"rank {comm.rank}: {e}", file=sys.stderr)
    sys.exit(3)
"""


def test_bad_input_on_one_rank_stops_every_rank_with_the_same_error(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "fault.py"
    script.write_text(FAULT)
    p = subprocess.run([str(MPIEXEC), "-n", "3", sys.executable, str(script), "1"], env=ENV,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode != 0
    assert "rank 1: b: expected finite values" in p.stderr, p.stderr
    for r in (0, 2):
        assert f"rank {r}: rank 1 failed: ValueError: b: expected finite" in p.stderr, p.stderr


def test_options_the_ranks_cannot_share_are_clear_errors():
    from mpi4py import MPI

    comm = MPI.COMM_SELF
    dom = P.Domain.box((6, 5, 4))
    b = np.ones((6, 5, 4))
    with pytest.raises(ValueError, match="precond"):
        P.solve(b, dom, precond="ssor", comm=comm)
    with pytest.raises(ValueError, match="dtype"):
        P.solve(b, dom, dtype=np.float32, comm=comm)
    with pytest.raises(ValueError, match="planes"):
        P.solve(b, dom, comm=comm, planes=[2, 4])
    with pytest.raises(ValueError, match="block"):  # 7 does not divide the 20-cell planes
        P.solve(b, dom, precond="block-ssor", block=7, comm=comm)
    # One rank through the slab path is the one-node solve.
    x, info = P.solve(b, dom, precond="ip", rtol=1e-12, comm=comm)
    x1, info1 = P.solve(b, dom, precond="ip", rtol=1e-12)
    assert info.iterations == info1.iterations
    assert np.abs(x - x1).max() <= 1e-12 * np.abs(x1).max()


def test_cli_poisson_under_mpiexec_prints_the_one_process_results(tmp_path):
    import subprocess
    import sys

    args = ["-m", "fieldray.cli", "poisson", "--size", "20,24", "--precond", "ip,jacobi"]
    one = subprocess.run([sys.executable, *args], env=ENV, capture_output=True, text=True,
                         timeout=120)
    two = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, *args], env=ENV,
                         capture_output=True, text=True, timeout=120)
    assert one.returncode == 0 and two.returncode == 0, one.stderr + two.stderr

    def rows(out):  # size, precond, iterations, relative residual, result
        return [(c[0], c[1], c[2], c[6], c[7]) for c in
                (line.split() for line in out.splitlines()) if len(c) == 8 and "^" in c[0]]

    assert rows(one.stdout) and rows(one.stdout) == rows(two.stdout), (one.stdout, two.stdout)
    assert two.stdout.count("over 2 ranks") == 1  # rank 0 prints
    bad = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, *args[:5], "--precond",
                          "ssor"], env=ENV, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0
    assert bad.stderr.count("fieldray poisson: error: --precond: ssor") == 1, bad.stderr


@pytest.mark.parametrize("n", [2, 4])
def test_the_slab_local_form_reads_only_each_ranks_planes(tmp_path, n):
    zarr = pytest.importorskip("zarr", reason="the slab form reads Zarr arrays (pip install zarr)")
    rng = np.random.default_rng(11)
    t = np.zeros((20, 11, 9), np.int8)
    t[6:12, 3:8, 2:6] = P.SOLID
    t[-2:] = P.AIR
    b = rng.standard_normal(t.shape)
    group = zarr.open_group(str(tmp_path / "dom.zarr"), mode="w")
    group.create_array("types", data=t, chunks=(1, 11, 9))
    group.create_array("b", data=b, chunks=(1, 11, 9))
    dom = P.Domain(t, (1.0, 0.8, 1.2))
    x1, info1 = P.solve(b, dom, precond="ip", rtol=1e-12)
    xmg, infomg = P.solve(b, dom, precond="mg", rtol=1e-12)
    out, stats = run_script(Path(__file__).with_name("poisson_slabs_mpi.py"), n,
                            tmp_path / "dom.zarr", out=tmp_path / "x.npz")
    for source, (xr, infor) in (("zarr", (x1, info1)), ("callback", (x1, info1)),
                                ("mg", (xmg, infomg))):
        x = out[source]
        assert x.shape == t.shape
        assert np.abs(x - xr).max() <= 1e-10 * np.abs(xr).max(), source
        assert stats[source]["iterations"] == infor.iterations, source
    # The multigrid's coarse cell types come from the planes under a rank's own.
    for z0, z1, reads in stats["mg"]["spans"]:
        assert reads[:2] == [[max(z0 - 2, 0), min(z1 + 2, 20)]] * 2, reads
        assert all(max(z0 - 2, 0) <= a < c <= min(z1 + 2, 20) for a, c in reads), reads
    # Every rank read its own planes and at most two beyond each side, once.
    spans = stats["callback"]["spans"]
    assert [s[0] for s in spans] == sorted(s[0] for s in spans) and spans[-1][1] == 20
    for z0, z1, reads in spans:
        want = (max(z0 - 2, 0), min(z1 + 2, 20))
        assert [tuple(r) for r in reads] == [want, want], (z0, z1, reads)  # types, then b


@pytest.mark.parametrize("n_f", [3, 4, 7, 8, 9])
def test_multigrid_slab_transfers_are_interpolation_and_its_transpose(n_f):
    from fieldray import _native

    rng = np.random.default_rng(n_f)
    n_c = -(-n_f // 2)
    fine, coarse = [5, 3, n_f], [3, 3, n_c]  # x halved, y too short to halve, z halved
    t = _native.PoissonTransfer(fine, coarse, False)
    c, f = rng.standard_normal(int(np.prod(coarse))), rng.standard_normal(int(np.prod(fine)))
    pc, rf = np.zeros_like(f), np.zeros_like(c)
    t.prolong_add(0, c, 0, np.ones(f.size, np.uint8), pc)
    t.restrict(0, f, 0, np.ones(c.size, np.uint8), rf)
    scale = 0.25  # two axes coarsened
    assert np.isclose(np.dot(pc, f) * scale, np.dot(c, rf), rtol=1e-13)  # R = scale Pᵀ
    # Cell-centred linear interpolation: constants everywhere, lines inside
    # (coarse plane j sits at fine plane 2j + ½).
    ones = np.zeros_like(f)
    t.prolong_add(0, np.ones(c.size), 0, np.ones(f.size, np.uint8), ones)
    assert np.allclose(ones, 1.0)
    line = np.zeros_like(f)
    t.prolong_add(0, np.repeat(2.0 * np.arange(n_c) + 0.5, 9), 0, np.ones(f.size, np.uint8),
                  line)
    inside = slice(1, 2 * (n_c - 1))
    assert np.allclose(line.reshape(n_f, 15)[inside], np.arange(n_f)[inside, None])
    # A window of the restriction must hold every plane it gathers from.
    part = np.zeros(15 * (n_f - 1))
    with pytest.raises(ValueError, match="window"):
        t.restrict(1, part, 0, np.ones(c.size, np.uint8), rf)
    with pytest.raises(ValueError, match="coarse"):
        _native.PoissonTransfer(fine, [2, 3, n_c], False)


def test_multigrid_on_one_rank_with_every_level_distributed_is_the_one_node_cycle(monkeypatch):
    from mpi4py import MPI

    import fieldray.distributed.multigrid as M

    monkeypatch.setattr(M, "GATHER_CELLS", 1)
    t = np.zeros((19, 14, 11), np.int8)
    t[4:9, 3:10, 2:6] = P.SOLID
    t[-2:] = P.AIR
    dom = P.Domain(t, (1.0, 0.9, 1.1))
    b = np.random.default_rng(3).standard_normal(t.shape)
    x1, info1 = P.solve(b, dom, precond="mg", rtol=1e-12, sweeps=3)
    x, info = P.solve(b, dom, precond="mg", rtol=1e-12, sweeps=3, comm=MPI.COMM_SELF)
    assert info.iterations == info1.iterations
    assert np.abs(x - x1).max() <= 1e-12 * np.abs(x1).max()
