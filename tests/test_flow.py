"""The flow application (thesis Section 8.7): projection, boundary
conditions, FTLE against a closed form, and the CLI."""

import numpy as np
import pytest

import fieldray.poisson as P
from fieldray import flow
from fieldray.cli import main


@pytest.fixture(scope="module")
def sim():
    s = flow.FlowSimulation(flow.FlowScene.scaled(96, 60), rtol=1e-8, particles=2000)
    for _ in range(12):
        s.step()
    return s


def test_projection_removes_divergence_to_the_solver_tolerance(sim):
    # Step by hand to see the divergence before and after the projection.
    sim._advect()
    sim._diffuse()
    sim._apply_boundary(sim.u, sim.v)
    before = np.linalg.norm(sim.divergence())
    assert before > 1e-3  # advection really does create divergence
    info = sim.project()
    after = np.linalg.norm(sim.divergence())
    # -∇²p = -∇·u/dt: the solver's residual is exactly the new divergence / dt.
    assert after <= 1e-8 * before * 1.0001
    assert after == pytest.approx(info.true_residual * sim.dt, rel=1e-6, abs=1e-14)


def test_no_slip_and_inflow_hold(sim):
    t = sim.cell_types
    solid = np.pad(t == P.SOLID, 1, constant_values=True)
    # Normal velocity through every wall face is zero ...
    u_wall = (solid[1:-1, :-1] ^ solid[1:-1, 1:]) & ~sim._inflow
    assert np.all(sim.u[u_wall] == 0)
    v_wall = solid[:-1, 1:-1] ^ solid[1:, 1:-1]
    assert np.all(sim.v[v_wall] == 0)
    # ... the inflow faces carry the prescribed speed ...
    assert sim._inflow.sum() > 0
    assert np.all(sim.u[sim._inflow] == sim.inflow_speed)
    # ... and the tangential velocity vanishes on the obstacle's top face.
    cx, cy, side = sim.scene.obstacle
    inner = np.zeros_like(t, bool)
    inner[1:-1, 1:-1] = t[1:-1, 1:-1] == P.SOLID
    top = np.nonzero(inner.any(axis=1))[0].max() + 1  # the wall between solid and fluid
    xs = np.arange(int(cx - side / 2) + 2, int(cx + side / 2) - 1) + 0.5
    ug, vg = sim._ghosted(sim.u, sim.v)
    ux, _ = flow.sample_velocity(ug, vg, xs, np.full_like(xs, float(top)))
    above, _ = flow.sample_velocity(ug, vg, xs, np.full_like(xs, top + 1.5))
    assert np.abs(above).max() > 1e-3
    np.testing.assert_allclose(ux, 0, atol=1e-12)


def test_changing_boundary_conditions_between_steps(sim):
    t = sim.cell_types.copy()
    t[t == P.AIR] = P.SOLID  # close every outlet
    t[1, 1] = P.AIR          # and open a new one in a corner
    sim.cell_types = t
    sim.inflow_speed = 0.5
    sim.step()
    assert np.abs(sim.divergence()).max() < 1e-6
    assert np.all(sim.u[sim._inflow] == 0.5)
    with pytest.raises(ValueError, match="cell_types: expected shape"):
        sim.cell_types = np.zeros((5, 5))


def test_ftle_of_a_saddle_equals_its_exponent():
    lam, h = 0.3, 1.0
    ny, nx = 80, 120
    x0, y0 = nx / 2, ny / 2
    jj, ii = np.mgrid[0:ny, 0:nx + 1]
    u = lam * (ii * h - x0) + 0 * jj
    jj, ii = np.mgrid[0:ny + 1, 0:nx]
    v = -lam * (jj * h - y0) + 0 * ii
    fields = [(u, v)] * 20
    seeds = (np.linspace(y0 - 20, y0 + 20, 21), np.linspace(x0 - 1, x0 + 1, 5))
    for direction in ("forward", "backward"):
        f = flow.ftle(fields, 0.05, h, direction, seeds=seeds)
        np.testing.assert_allclose(f, lam, rtol=2e-3)
    # A pure translation has zero FTLE.
    shift = [(np.ones_like(u), np.zeros_like(v))] * 10
    np.testing.assert_allclose(flow.ftle(shift, 0.1, seeds=seeds), 0, atol=1e-9)


def test_bad_scene_and_arguments():
    with pytest.raises(ValueError, match="outlets"):
        flow.FlowScene(outlets=[("front", 10, 4)]).cell_types()
    with pytest.raises(ValueError, match="width/height"):
        flow.FlowScene(width=4, height=4).cell_types()
    with pytest.raises(ValueError, match="direction"):
        flow.ftle([(np.zeros((4, 5)), np.zeros((5, 4)))], 0.1, direction="sideways")
    with pytest.raises(ValueError, match="dt"):
        flow.FlowSimulation(dt=0)
    # Refused when made, not at the first step.
    with pytest.raises(ValueError, match="^precond: expected one of"):
        flow.FlowSimulation(precond="foo")
    with pytest.raises(ValueError, match="^rtol"):
        flow.FlowSimulation(rtol=-1)


def test_cli_flow_writes_frames_animation_and_ftle(tmp_path, capsys):
    out = tmp_path / "f.gif"
    rc = main(["flow", "-o", str(out), "--steps", "6", "--every", "3", "--size", "64x40",
               "--ftle", "--ftle-steps", "4", "--particles", "500"])
    assert rc == 0
    assert out.exists() and out.stat().st_size > 0
    frames = sorted((tmp_path / "f_frames").glob("*.png"))
    assert [f.name for f in frames] == ["frame_00000.png", "frame_00003.png", "frame_00005.png"]
    for name in ("forward", "backward"):
        assert (tmp_path / f"f_ftle_{name}.png").exists()
    z = np.load(tmp_path / "f_ftle.npz")
    assert z["forward"].shape == (40, 64) and int(z["steps"]) == 4
    assert main(["flow", "-o", str(tmp_path / "f.avi"), "--steps", "2"]) == 2
    assert "expected a .mp4 or .gif" in capsys.readouterr().err
    # A second run under the name replaces the first one's frames (they
    # mixed, of two sizes); a mistyped folder is refused, not made.
    assert main(["flow", "-o", str(out), "--steps", "2", "--every", "1", "--size", "64x40",
                 "--particles", "100", "-q"]) == 0
    frames = sorted((tmp_path / "f_frames").glob("*.png"))
    assert [f.name for f in frames] == ["frame_00000.png", "frame_00001.png"]
    assert main(["flow", "-o", str(tmp_path / "no" / "f.gif"), "--steps", "2"]) == 2
    assert "--output: directory" in capsys.readouterr().err and not (tmp_path / "no").exists()
    assert main(["flow", "-o", str(out), "--scale", "0"]) == 2


def test_cli_poisson_prints_and_plots(tmp_path, capsys):
    plot = tmp_path / "conv.png"
    assert main(["poisson", "--size", "12,16", "--precond", "ip,mg", "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "converged" in text and "16^3" in text and plot.stat().st_size > 0
    assert main(["poisson", "--precond", "ilu"]) == 2
    assert "precond: expected one of" in capsys.readouterr().err
    # A solve that stops short fails the command; a bad --plot is refused
    # before the solves.
    assert main(["poisson", "--size", "12", "--maxiter", "3", "-q"]) == 1
    assert "not converged: 12^3 ip" in capsys.readouterr().err
    assert main(["poisson", "--size", "12", "--plot", str(tmp_path / "c.txt")]) == 2
    assert "--plot: expected a .png" in capsys.readouterr().err
    assert main(["poisson", "--size", "12", "--plot", str(tmp_path / "no" / "c.png")]) == 2
    assert "--plot: directory" in capsys.readouterr().err


# -- the core's advection against its NumPy form ---------------------------------------------

def _advect_numpy(ug, vg, h, dt):
    out = []
    for f, (ox, oy) in ((ug, (0.0, 0.5)), (vg, (0.5, 0.0))):
        jj, ii = np.mgrid[0:f.shape[0], 0:f.shape[1]].astype(float)
        x, y = (ii + ox) * h, (jj + oy) * h
        ax, ay = flow.sample_velocity(ug, vg, x, y, h)
        mx, my = x - 0.5 * dt * ax, y - 0.5 * dt * ay
        bx, by = flow.sample_velocity(ug, vg, mx, my, h)
        out.append(flow._bilinear(f, (x - dt * bx) / h - ox, (y - dt * by) / h - oy))
    return out


def _advect_points_numpy(pts, u, v, dt, h):
    ux, uy = flow.sample_velocity(u, v, pts[:, 0], pts[:, 1], h)
    mid = pts + 0.5 * dt * np.column_stack([ux, uy])
    mx, my = flow.sample_velocity(u, v, mid[:, 0], mid[:, 1], h)
    return pts + dt * np.column_stack([mx, my])


def test_core_advection_matches_its_numpy_form(sim):
    from fieldray import _native

    for _ in range(3):
        sim.step()  # a developed, non-trivial field
    ug, vg = sim._ghosted(sim.u, sim.v)
    for h, dt in ((1.0, 0.5), (0.7, -0.3)):
        got = _native.advect_mac(ug, vg, h, dt)
        want = _advect_numpy(ug, vg, h, dt)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
        rng = np.random.default_rng(1)
        pts = rng.uniform(-2, 60, size=(500, 2))  # some outside: clamped
        np.testing.assert_allclose(flow.advect_points(pts, ug, vg, dt, h),
                                   _advect_points_numpy(pts, ug, vg, dt, h),
                                   rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="^u, v: expected a MAC grid"):
        _native.advect_mac(ug, ug, 1.0, 0.5)
    with pytest.raises(ValueError, match="^points: expected an \\(n, 2\\) array"):
        _native.advect_points(np.zeros((3, 3)), ug, vg, 0.5, 1.0)
    with pytest.raises(ValueError, match="^h, dt: expected h > 0"):
        _native.advect_mac(ug, vg, 0.0, 0.5)


def _ghosted_numpy(sim, u, v):
    u, v = u.copy(), v.copy()
    for f, free, axis in ((u, sim._u_free | sim._inflow, 0), (v, sim._v_free, 1)):
        shifted = []
        for s in (1, -1):
            vals = np.roll(f, s, axis=axis)
            ok = np.roll(free, s, axis=axis)
            edge = [slice(None)] * 2
            edge[axis] = 0 if s == 1 else -1
            ok[tuple(edge)] = False
            shifted.append((np.where(ok, vals, 0.0), ok))
        count = shifted[0][1].astype(float) + shifted[1][1]
        mirror = -(shifted[0][0] + shifted[1][0]) / np.maximum(count, 1)
        ghost = (sim._u_inside if axis == 0 else sim._v_inside) & (count > 0)
        f[ghost] = mirror[ghost]
    air = sim.cell_types == P.AIR
    v[-1][air[-1]] = v[-2][air[-1]]
    v[0][air[0]] = v[1][air[0]]
    u[:, -1][air[:, -1]] = u[:, -2][air[:, -1]]
    u[:, 0][air[:, 0]] = u[:, 1][air[:, 0]]
    return u, v


def _diffuse_numpy(sim, u, v, k, sub):
    u, v = u.copy(), v.copy()
    for _ in range(sub):
        ug, vg = _ghosted_numpy(sim, u, v)
        for f, g in ((u, ug), (v, vg)):
            p = np.pad(g, 1, mode="edge")
            lap = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4 * g
            f += (k / sub) * lap
    return u, v


def test_core_ghosts_and_viscosity_match_their_numpy_form(sim):
    from fieldray import _native

    for _ in range(3):
        sim.step()
    rng = np.random.default_rng(2)
    u = sim.u + 0.1 * rng.standard_normal(sim.u.shape)  # nonzero inside walls too
    v = sim.v + 0.1 * rng.standard_normal(sim.v.shape)
    for g, w in zip(sim._ghosted(u, v), _ghosted_numpy(sim, u, v), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-13)
    for k, sub in ((0.01, 1), (0.5, 3)):
        uu, vv = u.copy(), v.copy()
        _native.flow_diffuse(uu, vv, *sim._walls(), k, sub)
        for g, w in zip((uu, vv), _diffuse_numpy(sim, u, v, k, sub), strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="^u_moves, u_inside, v_moves, v_inside, air"):
        _native.flow_ghost(u, v, *sim._walls()[:4], np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="^k, substeps"):
        _native.flow_diffuse(u, v, *sim._walls(), -1.0, 1)
