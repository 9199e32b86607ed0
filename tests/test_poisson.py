"""The Poisson solver (thesis ch. 8) against independent references: a
loop-assembled matrix, scipy's direct solver, dense eigenvalues, Table 8.1."""

import numpy as np
import pytest
import scipy.sparse.linalg as spla

import fieldray.poisson as P

PCS = P.PRECONDITIONERS


def random_domain(rng, shape, outside="air", air=0.05, solid=0.2, spacing=1.0):
    t = rng.choice([P.FLUID, P.SOLID, P.AIR], size=shape, p=[1 - air - solid, solid, air])
    t.flat[0] = P.FLUID
    return P.Domain(t.astype(np.int8), spacing=spacing, outside=outside)


def loop_system(dom, b):
    """Dense matrix over FLUID cells and the right-hand side with Dirichlet
    values folded in, by explicit loops over faces (the slow reference)."""
    t = dom.cell_types
    nd = t.ndim
    cells = [tuple(c) for c in np.argwhere(t == P.FLUID)]
    num = {c: k for k, c in enumerate(cells)}
    a = np.zeros((len(cells), len(cells)))
    rhs = np.zeros(len(cells))
    for c, i in num.items():
        rhs[i] = b[c]
        for ax in range(nd):
            h = dom.spacing[nd - 1 - ax]
            w = 1.0 / h**2
            for s in (-1, 1):
                q = list(c)
                q[ax] += s
                q = tuple(q)
                if not 0 <= q[ax] < t.shape[ax]:
                    if dom.outside == "air":
                        a[i, i] += w  # zero Dirichlet value beyond the grid
                    continue
                if t[q] == P.SOLID:
                    continue
                a[i, i] += w
                if t[q] == P.FLUID:
                    a[i, num[q]] -= w
                else:
                    rhs[i] += w * b[q]
    return a, rhs, cells


@pytest.mark.parametrize("shape,outside,spacing", [
    ((6, 7), "air", (1.0, 0.5)),
    ((5, 4, 6), "solid", (1.0, 2.0, 0.7)),
    ((4, 5, 3), "air", 0.3),
])
def test_operator_matches_loop_assembly_and_kernel(shape, outside, spacing):
    rng = np.random.default_rng(1)
    dom = random_domain(rng, shape, outside, spacing=spacing)
    ref, _, cells = loop_system(dom, np.zeros(shape))
    a = P.operator(dom).toarray()
    np.testing.assert_allclose(a, ref, atol=1e-12)
    # The matrix-free kernel applies the same matrix.
    x = rng.standard_normal(shape)
    fluid = dom.cell_types == P.FLUID
    ax = np.asarray(dom._native.apply(x.reshape(-1))).reshape(shape)
    np.testing.assert_allclose(ax[fluid], a @ x[fluid], rtol=1e-12, atol=1e-10)
    assert np.all(ax[~fluid] == 0)


@pytest.mark.parametrize("precond", PCS)
@pytest.mark.parametrize("shape,outside", [((9, 11), "air"), ((6, 7, 5), "air"),
                                           ((7, 6, 6), "solid")])
def test_solution_matches_spsolve(precond, shape, outside):
    rng = np.random.default_rng(2)
    dom = random_domain(rng, shape, outside, spacing=(1.0, 0.8, 1.3)[: len(shape)])
    if dom.n_floating:
        pytest.skip("this draw has a pure-Neumann component (tested separately)")
    b = rng.standard_normal(shape)  # AIR cells: Dirichlet values
    a, rhs, cells = loop_system(dom, b)
    ref = spla.spsolve(P.operator(dom).tocsc(), rhs)
    x, info = P.solve(b, dom, precond=precond, rtol=1e-10)
    assert info.converged, info.reason
    got = np.array([x[c] for c in cells])
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-8 * np.abs(ref).max())
    air = dom.cell_types == P.AIR
    np.testing.assert_array_equal(x[air], b[air])
    assert np.all(x[dom.cell_types == P.SOLID] == 0)
    assert info.true_residual <= info.tolerance


@pytest.mark.parametrize("precond", PCS + ("ip-complete",))
def test_preconditioners_symmetric_positive_definite(precond):
    rng = np.random.default_rng(3)
    for shape, outside in [((8, 9), "air"), ((5, 6, 7), "solid"), ((6, 5, 4), "air")]:
        dom = random_domain(rng, shape, outside, spacing=(1.0, 0.6, 1.7)[: len(shape)])
        m = P._dense_inverse_preconditioner(dom, precond)
        np.testing.assert_allclose(m, m.T, atol=1e-12 * np.abs(m).max())
        assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0


def test_ip_stencil_interior_matches_thesis():
    # Eq. 8.34: in an interior 2D cell the incomplete stencil is
    # (1/4, 1/4, 9/8, 1/4, 1/4).
    dom = P.Domain.box((9, 9))
    e = np.zeros((9, 9))
    e[4, 4] = 1.0
    h = np.asarray(dom._native.precondition(e.reshape(-1), "ip")).reshape(9, 9)
    np.testing.assert_allclose(h[3:6, 3:6], [[0, 0.25, 0], [0.25, 9 / 8, 0.25], [0, 0.25, 0]])


def table_8_1_domain():
    t = np.full((6, 6), P.SOLID, np.int8)
    t[1:5, 1:5] = P.FLUID
    t[0, 2] = P.AIR  # the single free-surface cell
    return P.Domain(t)


def test_table_8_1_condition_numbers():
    dom = table_8_1_domain()
    expected = {  # Table 8.1: lambda_max, lambda_min, kappa
        "none": (6.8729, 0.0417, 164.7818),
        "jacobi": (1.9862, 0.0138, 144.2161),
        "ssor": (1.0000, 0.0471, 21.2351),
        "ip-complete": (4.6065, 0.0907, 50.7883),
    }
    for name, (lmax, lmin, kappa) in expected.items():
        got = P.condition_number(dom, name)
        assert got[0] == pytest.approx(lmax, abs=2e-4), name
        assert got[1] == pytest.approx(lmin, abs=1e-4), name
        assert got[2] == pytest.approx(kappa, rel=5e-4), name
    # The incomplete stencil the solver uses: about 53.6 (see the issue).
    assert P.condition_number(dom, "ip")[2] == pytest.approx(53.6, abs=0.05)


def test_ip_halves_cg_iterations_and_mg_is_flat():
    b32 = np.random.default_rng(4).standard_normal((32,) * 3)
    dom = P.Domain.box((32,) * 3)
    its = {pc: P.solve(b32, dom, precond=pc)[1].iterations for pc in ("none", "ip", "mg")}
    assert its["ip"] <= 0.6 * its["none"], its
    big = P.Domain.box((128,) * 3)
    _, info = P.solve(np.random.default_rng(4).standard_normal(big.shape), big, precond="mg")
    assert info.converged
    assert info.iterations <= its["mg"] + 3, (its["mg"], info.iterations)


def test_float32_reports_true_residual_honestly():
    dom = P.Domain.box((48, 48, 48))
    b = np.ones(dom.shape)
    a = P.operator(dom)
    for rtol in (1e-3, 1e-6, 1e-8):
        x, info = P.solve(b, dom, precond="ip", rtol=rtol, dtype=np.float32)
        assert x.dtype == np.float32
        true = np.linalg.norm(b.reshape(-1) - a @ x.astype(np.float64).reshape(-1))
        assert true == pytest.approx(info.true_residual, rel=1e-6)
        if info.converged:
            assert true <= rtol * np.linalg.norm(b)
        else:
            assert "precision" in info.reason
    # The loose tolerance is reachable in float32, the very tight one is not.
    assert P.solve(b, dom, rtol=1e-3, dtype=np.float32)[1].converged
    assert not P.solve(b, dom, rtol=1e-8, dtype=np.float32)[1].converged


@pytest.mark.parametrize("dtype, scales", [(np.float64, (2.0 ** 500, 2.0 ** -500, 1e160)),
                                            (np.float32, (2.0 ** 70, 2.0 ** -70, 1e20))])
def test_the_solve_does_not_depend_on_the_scale_of_b(dtype, scales):
    """x(s b) = s x(b): b far from 1 (‖b‖² outside the floating range) was
    a breakdown in float32 and an infinite true residual reported as
    converged in float64. With s a power of two the iterates are the same
    bits, scaled."""
    rng = np.random.default_rng(4)
    dom = random_domain(rng, (12, 10, 9))
    b = rng.standard_normal(dom.shape)
    x, info = P.solve(b, dom, rtol=1e-5, dtype=dtype)
    for s in scales:
        xs, i = P.solve(b * s, dom, rtol=1e-5, dtype=dtype)
        assert i.converged, (s, i.reason)
        assert np.isfinite(i.true_residual) and i.true_residual <= 1e-5 * i.b_norm
        if np.log2(s).is_integer():
            assert i.iterations == info.iterations
            assert np.array_equal(xs, (x * np.asarray(s, dtype)).astype(dtype))
        else:  # (b s rounds differently: an iteration more or less in float32)
            assert abs(i.iterations - info.iterations) <= 1
            assert np.allclose(xs / s, x, rtol=1e-4, atol=1e-4 * np.abs(x).max())


def test_pure_neumann_is_solved_in_the_zero_mean_space():
    rng = np.random.default_rng(5)
    t = np.zeros((10, 12), np.int8)
    t[3:5, 4:8] = P.SOLID
    dom = P.Domain(t, outside="solid")
    assert dom.n_floating == 1
    b = rng.standard_normal(t.shape) + 3.0  # inconsistent: non-zero mean
    for pc in PCS:
        x, info = P.solve(b, dom, precond=pc, rtol=1e-9)
        assert info.converged, (pc, info.reason)
        fluid = t == P.FLUID
        assert abs(x[fluid].mean()) < 1e-9
        assert info.projected == pytest.approx(b[fluid].mean())
        r = P.operator(dom) @ x[fluid] - (b[fluid] - b[fluid].mean())
        assert np.linalg.norm(r) <= 1e-8 * np.linalg.norm(b[fluid])


def test_warm_start_callback_and_thread_independence():
    rng = np.random.default_rng(6)
    dom = random_domain(rng, (20, 18, 16))
    b = rng.standard_normal(dom.shape)
    seen = []
    x, info = P.solve(b, dom, callback=lambda k, r: seen.append((k, r)))
    assert [k for k, _ in seen] == list(range(1, info.iterations + 1))
    np.testing.assert_allclose([r for _, r in seen], info.residuals[1:])
    _, again = P.solve(b, dom, x0=x)
    assert again.iterations == 0 and again.converged
    _, stopped = P.solve(b, dom, callback=lambda k, r: k < 3)
    assert stopped.iterations == 3 and not stopped.converged and "callback" in stopped.reason
    x1, _ = P.solve(b, dom, precond="mg", threads=1)
    x2, _ = P.solve(b, dom, precond="mg", threads=2)
    np.testing.assert_array_equal(x1, x2)

    def boom(k, r):
        raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        P.solve(b, dom, callback=boom)


def test_bad_input():
    dom = P.Domain.box((6, 6))
    good = np.ones((6, 6))
    bad = good.copy()
    bad[2, 2] = np.nan
    with pytest.raises(ValueError, match="b: .*NaN"):
        P.solve(bad, dom)
    with pytest.raises(ValueError, match="b: expected an array of the domain's shape"):
        P.solve(np.ones((6, 5)), dom)
    with pytest.raises(ValueError, match="x0: expected an array"):
        P.solve(good, dom, x0=np.ones(3))
    with pytest.raises(ValueError, match="^cell_types: expected at least one FLUID"):
        P.Domain(np.full((4, 4), P.SOLID))
    with pytest.raises(ValueError, match="cell_types: expected only FLUID"):
        P.Domain(np.full((4, 4), 7))
    with pytest.raises(ValueError, match="cell_types: expected a 2-D or 3-D"):
        P.Domain(np.zeros(5))
    with pytest.raises(ValueError, match="precond: expected one of"):
        P.solve(good, dom, precond="ilu")
    with pytest.raises(ValueError, match="dtype"):
        P.solve(good, dom, dtype=np.int32)
    with pytest.raises(ValueError, match="spacing"):
        P.Domain.box((4, 4), spacing=(1.0, -1.0))
    with pytest.raises(ValueError, match="rtol"):
        P.solve(good, dom, rtol=-1)
    with pytest.raises(ValueError, match="omega"):
        P.solve(good, dom, precond="ssor", omega=2.5)
    with pytest.raises(TypeError, match="domain"):
        P.solve(good, np.zeros((6, 6)))
    # NaN at a SOLID cell is ignored (those cells are not part of the system).
    t = np.zeros((6, 6), np.int8)
    t[0, 0] = P.SOLID
    x, info = P.solve(np.where(t == P.SOLID, np.nan, 1.0), P.Domain(t))
    assert info.converged and np.isfinite(x).all()
    # Errors that name the argument rather than NumPy's or the binding's.
    for call, message in [(lambda: P.Domain(t, spacing="a"), "^spacing: expected one number"),
                          (lambda: P.solve(good, dom, dtype="bogus"), "^dtype: expected float32"),
                          (lambda: P.solve(good, dom, threads=-1), "^threads: expected a whole")]:
        with pytest.raises(ValueError, match=message):
            call()


@pytest.mark.parametrize("shape,outside", [((40, 37), "air"), ((30, 33), "solid"),
                                           ((14, 13, 12), "air"), ((12, 13, 14), "solid")])
def test_multigrid_cycle_is_spd_across_levels(shape, outside):
    rng = np.random.default_rng(7)
    dom = random_domain(rng, shape, outside, air=0.02, solid=0.15)
    m = P._dense_inverse_preconditioner(dom, "mg", sweeps=1)
    np.testing.assert_allclose(m, m.T, atol=1e-11 * np.abs(m).max())
    ev = np.linalg.eigvalsh(0.5 * (m + m.T))
    assert ev.min() > 0
    # A good preconditioner: kappa(M^-1 A) far below kappa(A).
    a = P.operator(dom).toarray()
    mev = np.sort(np.abs(np.linalg.eigvals(m @ a).real))[dom.n_floating:]
    aev = np.sort(np.linalg.eigvalsh(a))[dom.n_floating:]
    assert mev[-1] / mev[0] < 0.2 * aev[-1] / aev[0]
