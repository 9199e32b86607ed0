"""Illumination models (thesis ch. 4): the pre-integrated table, the SAT-based
ambient extinction and occlusion, tube marching, shadows, and cache reuse."""

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

import fieldray as fr
from fieldray import _native
from fieldray.ambient import AmbientTable, ambient_table, precompute_ambient


def hg(mu, g):
    d = 1 + g * g - 2 * g * mu
    return (1 - g * g) / (4 * np.pi * d * np.sqrt(d))


def mc_lo(theta, tau, g, albedo, n, seed=1):
    """Independent (NumPy) path tracer for one table entry: paths start on the
    unit sphere at polar angle theta heading for the centre, exponential free
    paths, Russian roulette on the albedo, HG scattering; on leaving at x_s they
    collect exp(-d tau) P_HG(w_z . w), d = the front's path inside up to x_s."""
    rng = np.random.default_rng(seed)
    p = np.tile([np.sin(theta), 0.0, np.cos(theta)], (n, 1))
    d = -p.copy()
    out = np.zeros(n)
    alive = np.ones(n, bool)
    for _ in range(400):
        idx = np.nonzero(alive)[0]
        if idx.size == 0:
            break
        pp, dd = p[idx], d[idx]
        b = np.einsum("ij,ij->i", pp, dd)
        c = np.minimum(np.einsum("ij,ij->i", pp, pp) - 1, 0)
        t_exit = -b + np.sqrt(np.maximum(b * b - c, 0))
        free = rng.exponential(1 / tau, idx.size) if tau > 0 else np.full(idx.size, np.inf)
        esc = free >= t_exit
        z = pp[esc, 2] + dd[esc, 2] * t_exit[esc]
        out[idx[esc]] = np.exp(-(z + np.abs(z)) * tau) * hg(-dd[esc, 2], g)
        alive[idx[esc]] = False
        ii = idx[~esc]
        p[ii] = pp[~esc] + dd[~esc] * free[~esc, None]
        absorbed = rng.random(ii.size) >= albedo
        alive[ii[absorbed]] = False
        ii = ii[~absorbed]
        u = rng.random(ii.size)
        if abs(g) < 1e-3:
            mu = 1 - 2 * u
        else:
            q = (1 - g * g) / (1 - g + 2 * g * u)
            mu = np.clip((1 + g * g - q * q) / (2 * g), -1, 1)
        phi = 2 * np.pi * rng.random(ii.size)
        old = d[ii]
        helper = np.zeros_like(old)
        helper[np.arange(ii.size), np.where(np.abs(old[:, 0]) < 0.9, 0, 1)] = 1
        t1 = np.cross(old, helper)
        t1 /= np.linalg.norm(t1, axis=1)[:, None]
        t2 = np.cross(old, t1)
        s = np.sqrt(np.maximum(1 - mu * mu, 0))
        d[ii] = (t1 * (s * np.cos(phi))[:, None] + t2 * (s * np.sin(phi))[:, None]
                 + old * mu[:, None])
    return out.mean(), out.std() / np.sqrt(n)


@pytest.fixture(scope="module")
def table() -> AmbientTable:
    """The shipped table (not a user-cache one)."""
    from importlib import resources

    with resources.as_file(resources.files("fieldray") / "data" / "ambient_albedo0.90.npz") as p:
        return AmbientTable.load(p)


def test_tables_come_from_the_user_cache_then_the_package(tmp_path, monkeypatch, table):
    import fieldray.ambient as A

    monkeypatch.setenv("FIELDRAY_CACHE", str(tmp_path))
    monkeypatch.setattr(A, "_loaded", {})
    assert ambient_table(0.9).paths == table.paths  # shipped
    mine = precompute_ambient(0.9, n_theta=4, n_tau=3, n_g=2, paths=4)
    mine.save(tmp_path / "ambient_albedo0.90.npz")
    monkeypatch.setattr(A, "_loaded", {})
    assert ambient_table(0.9).values.shape == (2, 3, 4)
    # An albedo with no table is computed (small) once, with a warning, and cached.
    monkeypatch.setattr(A, "precompute_ambient", lambda a, **kw: mine)
    with pytest.warns(UserWarning, match="precompute-ambient --albedo 0.97"):
        ambient_table(0.97)
    assert (tmp_path / "ambient_albedo0.97.npz").is_file()


# --- the pre-integrated table -------------------------------------------------------------

def test_shipped_table_has_the_thesis_layout(table):
    assert table.values.shape == (19, 256, 256)
    assert table.tau_max == 20.0 and table.g_range == (-0.9, 0.9) and table.albedo == 0.9
    assert table.paths >= 512


def test_thin_limit_is_the_phase_function_and_hg_symmetric(table):
    # sigma_t = 0: every path crosses the sphere unscattered; L_o = P_HG(cos theta).
    th, gs = table.thetas, table.gs
    expect = hg(np.cos(th)[None, :], gs[:, None])
    got = table.values[:, 0, :]
    np.testing.assert_allclose(got, expect, rtol=2e-3)  # float16 storage
    # P_HG(theta; g) = P_HG(pi - theta; -g)
    np.testing.assert_allclose(got, got[::-1, ::-1], rtol=2e-3)


def test_energy_outgoing_never_exceeds_incoming(table):
    # The boundary radiance is at most max_theta P_HG; paths only lose throughput.
    for k, g in enumerate(table.gs):
        pmax = hg(np.sign(g) if g != 0 else 1.0, g)
        assert table.values[k].max() <= pmax * 1.002
    # The forward factor a tube step keeps: 1 in vacuum, never above 1, and falling
    # with the optical radius for forward and isotropic scattering.
    for g in (0.0, 0.6, 0.9):
        k = int(np.argmin(abs(table.gs - g)))
        fwd = table.values[k, :, 0] / hg(1.0, table.gs[k])
        assert fwd[0] == pytest.approx(1.0, rel=2e-3)
        assert fwd.max() <= 1.002
        # (Where a step keeps under 1 % the estimate is dominated by rare paths.)
        coarse = fwd[::16]
        assert np.all(np.diff(coarse)[coarse[:-1] > 1e-2] < 0)


def test_with_albedo_one_a_thin_sphere_transmits_the_front():
    t = precompute_ambient(1.0, n_theta=3, n_tau=3, n_g=1, tau_max=0.02, g_range=(0.5, 0.5),
                           paths=20000)
    fwd = t.values[0, :, 0] / hg(1.0, 0.5)
    assert fwd[0] == pytest.approx(1.0, rel=1e-3)
    assert fwd[-1] == pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize("i,j,k", [(0, 12, 15), (128, 26, 9), (255, 6, 4), (20, 64, 17),
                                   (200, 128, 13)])
def test_table_agrees_with_an_independent_monte_carlo(table, i, j, k):
    theta, tau, g = table.thetas[i], table.taus[j], table.gs[k]
    mean, err = mc_lo(theta, tau, g, 0.9, 100_000, seed=i + 7 * j + 11 * k)
    # The table's own noise: the same per-path spread with its paths per entry.
    table_err = err * np.sqrt(100_000 / table.paths)
    got = table.values[k, j, i]
    assert abs(got - mean) < 4.5 * np.hypot(err, table_err) + 2e-3 * mean, (got, mean)


def test_table_is_deterministic_and_thread_independent():
    a = _native.ambient_table(5, 4, [0.3], 4.0, 0.9, 64, 7, 1)
    b = _native.ambient_table(5, 4, [0.3], 4.0, 0.9, 64, 7, 2)
    c = _native.ambient_table(5, 4, [0.3], 4.0, 0.9, 64, 8, 2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_table_roundtrip_and_bad_files(tmp_path):
    t = precompute_ambient(0.5, n_theta=4, n_tau=3, n_g=2, tau_max=2.0, paths=8)
    t.save(tmp_path / "t.npz")
    u = AmbientTable.load(tmp_path / "t.npz")
    # float16 storage: 3 digits, and absolute 6e-8 below its normal range
    np.testing.assert_allclose(u.values, t.values, rtol=1e-3, atol=1e-7)
    assert (u.albedo, u.tau_max, u.g_range) == (0.5, 2.0, (-0.9, 0.9))
    (tmp_path / "bad.npz").write_bytes(b"not a table")
    with pytest.raises(OSError, match="not an ambient table"):
        AmbientTable.load(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="albedo"):
        precompute_ambient(1.5)
    with pytest.raises(ValueError, match="g_range"):
        precompute_ambient(0.5, g_range=(0.5, -0.5))


# --- volume caches -------------------------------------------------------------------------

def box_weights(n, c, a):
    """Overlap of voxel cells [i - 1/2, i + 1/2] with [c - a, c + a]."""
    i = np.arange(n)
    return np.clip(np.minimum(i + 0.5, c + a) - np.maximum(i - 0.5, c - a), 0, None)


def test_ambient_extinction_is_the_sat_box_average():
    rng = np.random.default_rng(3)
    arr = rng.random((20, 18, 16)).astype(np.float32)
    vol = fr.Volume(arr, spacing=(1.0, 1.0, 1.0))
    tf = fr.TransferFunction.from_points([(0.0, 1, 1, 1, 0.0), (1.0, 1, 1, 1, 2.0)])
    r = fr.Renderer(vol, tf, model="ambient", radius=3.3)
    r.render(size=(8, 8))
    sigma = r.cache("extinction").array
    np.testing.assert_allclose(sigma, np.interp(arr, [0, 1], [0, 2]), atol=1e-3)
    amb = r.cache("ambient_extinction").array
    a = 3.3 * (np.pi / 6) ** (1 / 3)
    for z, y, x in [(10, 9, 8), (0, 0, 0), (19, 3, 15), (5, 17, 2)]:
        w = np.einsum("k,j,i->kji", box_weights(20, z, a), box_weights(18, y, a),
                      box_weights(16, x, a))
        expect = (w * sigma).sum() / (2 * a) ** 3
        assert amb[z, y, x] == pytest.approx(expect, rel=1e-4)


def test_homogeneous_medium_ambient_extinction_and_occlusion():
    vol = fr.Volume(np.full((40, 40, 40), 0.5, np.float32))
    tf = fr.TransferFunction.from_points([(0.0, 1, 1, 1, 0.3), (1.0, 1, 1, 1, 0.3)])
    r = fr.Renderer(vol, tf, model="ambient", radius=6, ao_fill=1.0, cache_scale=1.0)
    r.render(size=(8, 8))
    amb = r.cache("ambient_extinction").array
    inner = amb[8:-8, 8:-8, 8:-8]
    np.testing.assert_allclose(inner, 0.3, rtol=1e-5)
    # On the border face: the cube reaches half a voxel past the last sample.
    a = 6 * (np.pi / 6) ** (1 / 3)
    assert amb[0, 20, 20] == pytest.approx(0.3 * (a + 0.5) / (2 * a), rel=1e-5)
    # Occlusion: optical depth sigma * r through uniform shells.
    occ = r.cache("occlusion").array
    np.testing.assert_allclose(occ[8:-8, 8:-8, 8:-8], np.exp(-0.3 * 6), rtol=1e-4)


def test_tube_marching_attenuates_by_the_table_per_step(table):
    n, radius, sigma, g = 65, 4.0, 0.2, 0.6
    vol = fr.Volume(np.full((n, n, n), 0.5, np.float32))
    tf = fr.TransferFunction.from_points([(0.0, 1, 1, 1, sigma), (1.0, 1, 1, 1, sigma)])
    light = fr.DirectionalLight((0.0, 0.0, 1.0))  # travels +z, enters at z = 0
    r = fr.Renderer(vol, tf, model="ambient", radius=radius, g=g, lights=[light],
                    cache_scale=1.0)
    r.render(size=(8, 8))
    cache = r.cache("radiance")
    h = cache.spacing[2]
    assert h == pytest.approx(2.0)  # lattice of r/2 voxels
    ld = cache.array[:, cache.shape[1] // 2, cache.shape[2] // 2]
    # Inside, sigma_bar = sigma: each tube step of 2r keeps the table's forward
    # fraction at tau = r sigma (Eq. 4.11), wherever the point sits between steps.
    k = int(np.argmin(abs(table.gs - g)))
    fwd = np.interp(radius * sigma, table.taus, table.values[k, :, 0]) / hg(1.0, table.gs[k])
    step = int(round(2 * radius / h))
    for z in (20, 22, 24, 26):
        i = int(round(z / h))
        assert ld[i + step] / ld[i] == pytest.approx(fwd, rel=3e-3)
    # Entry: the light arrives unattenuated, and falls monotonically with depth.
    assert ld[0] == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.diff(ld) <= 1e-7)


def test_ambient_without_scattering_equals_emission_absorption():
    vol = fr.datasets.marschner_lobb(32)
    cam = fr.Camera.orbit(vol, azimuth=20, elevation=25)
    for et in (0.98, 1.0):
        ea = fr.render(vol, "bands", cam, size=(48, 40), early_termination=et)
        amb = fr.render(vol, "bands", cam, size=(48, 40), model="ambient", albedo=0.0,
                        emission=1.0, early_termination=et, g=0.4)
        assert ea[..., 3].max() > 0.3
        np.testing.assert_allclose(amb, ea, atol=2e-5)


def test_point_light_behind_an_opaque_slab_leaves_the_far_side_dark():
    n = 48
    arr = np.full((n, n, n), 0.2, np.float32)
    arr[20:26] = 1.0  # opaque slab across z
    vol = fr.Volume(arr)
    tf = fr.TransferFunction.from_points([(0.0, 1, 1, 1, 0.02), (0.5, 1, 1, 1, 0.02),
                                          (0.6, 1, 1, 1, 5.0), (1.0, 1, 1, 1, 5.0)])
    light = fr.PointLight((23.5, 23.5, 2.0), 1.0)
    r = fr.Renderer(vol, tf, model="shadow", lights=[light], cache_scale=1.0)
    cam = fr.Camera((23.5, 23.5, 200.0), (23.5, 23.5, 23.5), up=(0, 1, 0), fov=20)
    img = r.render(cam, size=(32, 32))
    t = r.cache("transmittance").array
    assert t[5:18, 20:28, 20:28].min() > 0.7
    assert t[28:, :, :].max() < 1e-3
    # Seen from the far side the lit medium is hidden, so remove the slab to compare.
    arr2 = np.full((n, n, n), 0.2, np.float32)
    img2 = fr.Renderer(fr.Volume(arr2), tf, model="shadow", lights=[light],
                       cache_scale=1.0).render(cam, size=(32, 32))
    assert img[..., :3].mean() < 0.02 * img2[..., :3].mean()


def test_transmittance_cache_matches_brute_force_shadow_rays():
    rng = np.random.default_rng(5)
    n = 12
    arr = rng.random((n, n, n)).astype(np.float32)
    vol = fr.Volume(arr, spacing=(1.0, 1.0, 1.0))
    pts = [(0.0, 1, 1, 1, 0.0), (0.4, 1, 1, 1, 0.1), (1.0, 1, 1, 1, 0.8)]
    tf = fr.TransferFunction.from_points(pts)
    lights = [fr.PointLight((5.0, -6.0, 14.0)), fr.DirectionalLight((0.3, 0.5, -1.0))]
    r = fr.Renderer(vol, tf, model="shadow", lights=lights, cache_scale=1.0, shadow_step=0.25)
    r.render(size=(8, 8))
    s_pts = np.array(pts)
    sigma = np.interp(arr, s_pts[:, 0], s_pts[:, 4])
    for li, light in enumerate(lights):
        cache = r.cache("transmittance", li).array
        for z, y, x in [(0, 0, 0), (5, 6, 7), (11, 2, 9), (3, 11, 11), (8, 8, 1)]:
            p = np.array([x, y, z], float)
            if isinstance(light, fr.PointLight):
                to = np.array(light.position) - p
                length = np.linalg.norm(to)
            else:
                to = -np.asarray(light.direction, float)
                length = 40.0
            d = to / np.linalg.norm(to)
            ts = (np.arange(4000) + 0.5) * (length / 4000)
            q = p[None, :] + ts[:, None] * d[None, :]
            inside = np.all((q >= 0) & (q <= n - 1), axis=1)
            vals = map_coordinates(sigma, q[:, ::-1].T, order=1, mode="nearest")
            expect = np.exp(-(vals * inside).sum() * (length / 4000))
            assert cache[z, y, x] == pytest.approx(expect, abs=0.01), (li, z, y, x)


def test_changing_only_what_changed_rebuilds_only_its_caches():
    vol = fr.datasets.marschner_lobb(24)
    r = fr.Renderer(vol, "bands", model="ambient", radius=3, g=0.2)
    r.render(size=(16, 16))
    base = r.stats
    assert base["ambient_extinction_builds"] == 1 and base["radiance_builds"] == 1

    def delta():
        s = r.stats
        return {k: s[k] - base[k] for k in s if s[k] != base[k]}

    r.render(size=(16, 16), **{})
    assert delta() == {}
    r.set_lights([fr.PointLight((0.0, 0.0, 30.0)), fr.DirectionalLight((1, 0, 0))])
    r.render(size=(16, 16))
    assert delta() == {"radiance_builds": 1}
    r.set_phase(-0.5)
    r.render(size=(16, 16))
    assert delta() == {"radiance_builds": 2}
    r.set_radius(5)
    r.render(size=(16, 16))
    assert delta() == {"radiance_builds": 3, "ambient_extinction_builds": 1}
    r.set_transfer_function("fire")
    r.render(size=(16, 16))
    d = delta()
    assert d["extinction_builds"] == 1 and d["ambient_extinction_builds"] == 2
    # The shadow model's transmittance follows the lights, not g.
    r.render(size=(16, 16), model="shadow")
    t0 = r.stats["transmittance_builds"]
    r.set_phase(0.7)
    r.render(size=(16, 16), model="shadow")
    assert r.stats["transmittance_builds"] == t0
    r.set_lights([fr.DirectionalLight((0, 1, 0))])
    r.render(size=(16, 16), model="shadow")
    assert r.stats["transmittance_builds"] == t0 + 1
    # A new colour is applied by the ray caster: no cache is rebuilt, and
    # the image is the one a fresh renderer gives.
    before = r.stats
    r.set_lights([fr.DirectionalLight((0, 1, 0), (0.2, 0.5, 1.0))])
    for model in ("shadow", "ambient"):
        img = r.render(size=(16, 16), model=model)
        fresh = fr.Renderer(vol, "fire", model=model, radius=5, g=0.7,
                            lights=[fr.DirectionalLight((0, 1, 0), (0.2, 0.5, 1.0))])
        np.testing.assert_array_equal(img, fresh.render(size=(16, 16)))
    assert r.stats["transmittance_builds"] == before["transmittance_builds"]
    assert r.stats["radiance_builds"] == before["radiance_builds"] + 1  # (the ambient's first)


def test_several_lights_superpose_and_the_image_stays_finite():
    """Every model is linear in the lights' colours: single scattering and
    highlights add up per light (one transmittance or radiance channel each),
    and the parts that do not depend on the lights (the AO model, its shading
    coefficient, the ambient model's occlusion fill) are the same in every
    image. So with three lights, image = sum of the one-light images minus
    twice the image under a black light; the opacity never depends on them."""
    vol = fr.datasets.hydrogen(32)
    lights = [fr.PointLight((0.0, 0.0, 40.0), (1.0, 0.8, 0.6)),
              fr.DirectionalLight((1, 1, -1), 0.5), fr.DirectionalLight((-1, 0, 0), 0.3)]
    black = fr.DirectionalLight((0, 0, -1), 0.0)
    ea = fr.render(vol, "fire", size=(24, 20))
    for model in ("shadow", "ao", "ambient"):
        kw = dict(size=(24, 20), model=model, shading=True, ao_fill=0.3)
        img = fr.render(vol, "fire", lights=lights, **kw)
        assert img.shape == (20, 24, 4) and np.all(np.isfinite(img)) and img.min() >= 0
        assert img[..., :3].max() > 0.01
        ones = [fr.render(vol, "fire", lights=[light], **kw) for light in lights]
        dark = fr.render(vol, "fire", lights=[black], **kw)
        want = sum(o[..., :3] for o in ones) - 2 * dark[..., :3]
        np.testing.assert_allclose(img[..., :3], want, rtol=0, atol=1e-5 * img[..., :3].max(),
                                   err_msg=model)
        for o in ones + [dark]:
            np.testing.assert_array_equal(o[..., 3], img[..., 3], err_msg=model)
        if model != "ao":
            # Each light adds light of its own (so the sum is not trivially one image).
            for o in ones:
                assert (o - dark)[..., :3].max() > 0.05 * img[..., :3].max(), model
    # Occlusion only darkens: the unshaded AO image is at most the
    # emission-absorption one, with its opacity, and darker where it is occluded.
    ao = fr.render(vol, "fire", size=(24, 20), model="ao")
    np.testing.assert_allclose(ao[..., 3], ea[..., 3], atol=1e-6)
    assert np.all(ao[..., :3] <= ea[..., :3] + 1e-6)
    assert (ea - ao)[..., :3].max() > 0.05 * ea[..., :3].max()


def test_ambient_occlusion_with_shading_is_lit_by_its_lights():
    vol = fr.datasets.hydrogen(32)
    kw = dict(size=(24, 20), model="ao", shading=True)
    a = fr.render(vol, "fire", lights=[fr.DirectionalLight((1, 1, -1))], **kw)
    b = fr.render(vol, "fire", lights=[fr.DirectionalLight((-1, 0, 0))], **kw)
    plain = fr.render(vol, "fire", size=(24, 20), model="ao")
    # Diffuse light |n·l| differs between the two light directions.
    assert np.abs(a - b)[..., :3].max() > 0.01 * plain[..., :3].max()


def test_bad_illumination_input():
    vol = fr.datasets.marschner_lobb(8)
    with pytest.raises(ValueError, match="model"):
        fr.render(vol, model="phong")
    with pytest.raises(ValueError, match="^g: "):
        fr.render(vol, model="shadow", g=1.0)
    with pytest.raises(ValueError, match="radius"):
        fr.render(vol, model="ambient", radius=0.0)
    with pytest.raises(ValueError, match="albedo"):
        fr.render(vol, model="ambient", albedo=1.5)
    with pytest.raises(TypeError, match="lights"):
        fr.render(vol, model="shadow", lights=[(1, 2, 3)])
    with pytest.raises(ValueError, match="preintegrated"):
        fr.render(vol, model="ambient", preintegrated=True)
    with pytest.raises(ValueError, match="lights.direction"):
        fr.DirectionalLight((0, 0, 0))


def test_point_light_in_emission_absorption_shades_from_its_direction():
    """A linear field has one gradient everywhere, so under a constant transfer
    function every sample shares one normal n and Blinn-Phong shading is one
    factor per channel: shaded = unshaded · (k_a + k_d |n·l| c) + alpha · k_s
    |n·h|^s c, with l the unit vector from the volume's centre to the light
    (the documented convention for point lights in emission-absorption
    shading), h = (l + v)/|l + v| and v toward the (orthographic) eye."""
    from reference import quantized_normals

    n = 33
    z, y, x = np.meshgrid(*(np.arange(n, dtype=float),) * 3, indexing="ij")
    arr = (0.2 + 0.6 * (x + 2 * y + 2 * z) / (5 * (n - 1))).astype(np.float32)
    vol = fr.Volume(arr)
    tf = fr.TransferFunction.from_points([(0.0, 0.9, 0.6, 0.3, 0.08), (1.0, 0.9, 0.6, 0.3, 0.08)])
    c = np.array(vol.center)
    view = np.array([0.2, -0.5, 0.8]) / np.linalg.norm([0.2, -0.5, 0.8])
    cam = fr.Camera(tuple(c + 80 * view), tuple(c), up=(0, 0, 1), orthographic=True,
                    ortho_height=20.0)
    sh = fr.Shading(ambient=0.2, diffuse=0.6, specular=0.5, shininess=8.0)
    color = np.array([1.0, 0.6, 0.3])
    plain = fr.render(vol, tf, cam, size=(16, 16))
    assert plain[..., 3].min() > 0.5
    # The stored normal: the gradient direction quantized to int8 x 127.
    q = quantized_normals(arr, np.asarray(vol.spacing, float))
    assert np.all(q == q[0, 0, 0])
    nrm = q[0, 0, 0] / np.linalg.norm(q[0, 0, 0])
    for offset in ([-10.0, 30.0, 20.0], [30.0, -20.0, 10.0], [0.0, -25.0, -40.0]):
        pos = c + np.array(offset)
        img = fr.render(vol, tf, cam, size=(16, 16), shading=sh,
                        lights=[fr.PointLight(tuple(pos), tuple(color))])
        to_light = (pos - c) / np.linalg.norm(pos - c)
        half = (to_light + view) / np.linalg.norm(to_light + view)
        diffuse = sh.ambient + sh.diffuse * abs(nrm @ to_light) * color
        spec = sh.specular * abs(nrm @ half) ** sh.shininess * color
        want = plain[..., :3] * diffuse + plain[..., 3:] * spec
        # (float32 compositing; the x^s table is exact to ~1e-6 here)
        np.testing.assert_allclose(img[..., :3], want, rtol=1e-5, atol=1e-6, err_msg=str(offset))
        np.testing.assert_array_equal(img[..., 3], plain[..., 3])


def slab_single_scattering(sigma, depth, albedo, mu_light, mu_view, camera_on_light_side,
                           phase):
    """Closed form of single scattering in a homogeneous slab of thickness
    ``depth`` lit by a unit directional light at cos(angle to the normal)
    ``mu_light``, seen along a straight ray at ``mu_view``: with d the depth
    below the lit face, T_light = exp(-sigma d / mu_light), T_view = exp(-sigma
    d / mu_view) from the lit side or exp(-sigma (depth - d) / mu_view) from
    the far side, dt = dd / mu_view, and

        L / C = albedo · phase · ∫_0^depth sigma T_view T_light dd / mu_view."""
    a, b = 1 / mu_view, 1 / mu_light
    if camera_on_light_side:
        f = a / (a + b) * (1 - np.exp(-sigma * depth * (a + b)))
    elif abs(a - b) > 1e-12:
        f = a * (np.exp(-sigma * depth * b) - np.exp(-sigma * depth * a)) / (a - b)
    else:
        f = sigma * depth * a * np.exp(-sigma * depth * a)
    return albedo * phase * f


@pytest.mark.parametrize("light_deg, view_deg, lit_side, g, emission", [
    (30, 0, True, 0.0, 0.0),      # reflection, isotropic
    (30, 40, True, 0.5, 0.0),     # reflection at an angle (back scattering)
    (20, 35, True, -0.7, 0.6),    # backward-peaked phase, with emission
    (0, 0, False, 0.3, 0.0),      # looking up along the light through the slab
    (30, -25, False, 0.9, 0.0),   # transmission near the forward peak
])
def test_single_scattering_in_a_homogeneous_slab_has_its_closed_form(light_deg, view_deg,
                                                                     lit_side, g, emission):
    """A slab (constant sigma_t, albedo, colour C) under a directional light,
    seen by an orthographic camera: the pixels against the integral of
    slab_single_scattering, with the conventions of illum/mod.rs (sigma_s = C
    sigma_t albedo, the phase function applied as 4 pi P_HG, the light's colour
    multiplying, L_e = emission C emitted by the absorbing part (1 - albedo)
    sigma_t), and the opacity against 1 - exp(-sigma D / mu_view).

    Tolerance 4e-3: the marcher reads the light's transmittance at the front
    of each step (a left Riemann sum of an exponential along the ray: relative
    error <= sigma (mu_view / mu_light) step / 2 = 1.7e-3 here at step 0.05),
    and the cache interpolates exp(-sigma d / mu_light) linearly between
    voxels (<= (sigma / mu_light)^2 / 8 = 6e-4); the transmittance cache
    itself is exact for a constant medium (checked to 1e-5). At step 0.5 the
    first term is 1.4-1.7 %, well outside."""
    nx, nz = 97, 25
    depth = nz - 1.0
    sigma, albedo = 0.06, 0.8
    color = np.array([0.9, 0.5, 0.7])
    light_rgb = np.array([1.0, 0.7, 0.4])
    vol = fr.Volume(np.full((nz, nx, nx), 0.5, np.float32))
    tf = fr.TransferFunction.from_points([(0.0, *color, sigma), (1.0, *color, sigma)])
    c = np.array(vol.center)
    al, be = np.radians(light_deg), np.radians(view_deg)
    travel = np.array([np.sin(al), 0.0, -np.cos(al)])  # enters through the top face z = D
    view = np.array([np.sin(be), 0.0, np.cos(be) if lit_side else -np.cos(be)])  # to the eye
    # A 6-voxel-wide view of the middle: every ray and every light path
    # crosses the top and bottom faces, none a side face.
    cam = fr.Camera(tuple(c + 100 * view), tuple(c), up=(0, 1, 0), orthographic=True,
                    ortho_height=6.0)
    r = fr.Renderer(vol, tf, model="shadow", lights=[fr.DirectionalLight(tuple(travel),
                                                                         tuple(light_rgb))],
                    g=g, albedo=albedo, emission=emission, cache_scale=1.0, shadow_step=0.25,
                    step=0.05, early_termination=1.0)
    img = r.render(cam, size=(8, 8))
    mu_l, mu_v = np.cos(al), np.cos(be)
    phase = 4 * np.pi * hg(travel @ view, g)
    want = color * light_rgb * slab_single_scattering(sigma, depth, albedo, mu_l, mu_v,
                                                      lit_side, phase)
    opacity = 1 - np.exp(-sigma * depth / mu_v)
    want = want + (1 - albedo) * emission * color * opacity
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(want, (8, 8, 3)), rtol=4e-3)
    np.testing.assert_allclose(img[..., 3], opacity, rtol=1e-5)
    # The transmittance cache on the lattice: exp(-sigma (D - z) / mu_light).
    t = r.cache("transmittance").array[:, nx // 2, nx // 2]
    np.testing.assert_allclose(t, np.exp(-sigma * (depth - np.arange(nz)) / mu_l), rtol=1e-5)
