"""Curved light paths (thesis ch. 3, Eq. 3.14): the ray equation through
index fields, against closed forms and invariants."""

import numpy as np
import pytest

import fieldray.rrte as R


def test_a_constant_gradient_path_is_the_closed_form():
    """With ds = n dσ, d²x/dσ² = n ∇n; for a constant gradient g the index
    along the path is u(σ) = n0 cosh(|g|σ) + (g·v0/|g|) sinh(|g|σ) and the
    position across g moves linearly: the thesis's validation medium."""
    n0, g = 1.45, np.array([0.0, -0.12, 0.0])  # the cocktail: n falls with height
    medium = R.LinearIndex(n0, g)
    d = np.array([1.0, 0.2, 0.1]) / np.linalg.norm([1.0, 0.2, 0.1])
    p = R.trace(medium, (0, 0, 0), d, length=4.0, step=0.02)
    # σ at every node by the trapezoid rule on the path's own n.
    n = medium.index(p.points)[0]
    sigma = np.concatenate([[0.0], np.cumsum(np.diff(p.s) * 0.5 * (1 / n[1:] + 1 / n[:-1]))])
    gl, gh = np.linalg.norm(g), g / np.linalg.norm(g)
    v0 = n0 * d
    u = n0 * np.cosh(gl * sigma) + (g @ v0) / gl * np.sinh(gl * sigma)
    want = np.outer((u - n0) / gl, gh) + np.outer(sigma, v0 - gh * (v0 @ gh))
    assert np.abs(p.points - want).max() < 1e-5
    # The ray bends towards higher n (down), and n·cos θ along g is kept.
    assert p.points[-1, 1] < p.points[0, 1] + 4.0 * d[1]
    across = n * np.linalg.norm(p.directions - np.outer(p.directions @ gh, gh), axis=1)
    assert np.ptp(across) < 1e-9


def test_n_squared_linear_gives_parabolas_and_n_inverse_to_height_gives_circles():
    """Two more closed forms of the ray equation: where n² = n0² + k·y a level
    ray traces the parabola y = k x² / (4 n0²); where n = c / y (Poincaré's
    half-plane) a level ray at height h0 traces the circle of radius h0
    about its foot on y = 0."""
    para = R.SquareLinearIndex(1.5, k=(0.0, 0.4, 0.0))
    p = R.trace(para, (0, 0, 0), (1, 0, 0), 3.0, step=0.01).points
    assert np.abs(p[:, 1] - 0.4 * p[:, 0] ** 2 / (4 * 1.5 ** 2)).max() < 1e-8
    assert p[-1, 1] > 0.1  # (bent by a visible amount)
    n, g = para.index((0.3, 2.0, 0.0))
    assert n == pytest.approx(np.sqrt(2.25 + 0.8)) and g[1] == pytest.approx(0.2 / n)
    circle = R.HyperbolicIndex(c=1.2, up=(0.0, 1.0, 0.0))
    p = R.trace(circle, (0.5, 1.0, 0.0), (1, 0, 0), 1.2, step=0.005).points  # (< π/2)
    assert np.abs(np.hypot(p[:, 0] - 0.5, p[:, 1]) - 1.0).max() < 1e-9
    assert p[-1, 1] < 0.5 and p[-1, 0] > 1.2  # most of the way round the quarter


def test_rk4_beats_euler_and_piecewise_snell_at_the_same_step():
    medium = R.LinearIndex(1.4, (0.0, -0.1, 0.02))
    ref = R.trace(medium, (0, 0, 0), (1, 0.3, 0), 5.0, step=1e-3).points[-1]
    err = {m: np.linalg.norm(R.trace(medium, (0, 0, 0), (1, 0.3, 0), 5.0, step=0.05,
                                     method=m).points[-1] - ref) for m in R.METHODS}
    assert err["rk4"] * 100 < min(err["euler"], err["snell"]), err


def test_maxwells_fish_eye_and_the_luneburg_lens_focus():
    fe = R.MaxwellFishEye(radius=1.0, n0=2.0)
    for d in [(0, 1, 0), (0.2, 1, 0.4), (-0.4, 0.5, -0.6)]:
        p = R.trace(fe, (0.5, 0, 0), d, 12.0, step=2e-3)
        assert np.linalg.norm(p.points - (-2.0, 0, 0), axis=1).min() < 3e-3  # −R² p/|p|²
    lens = R.LuneburgLens(radius=2.0, center=(1.0, 0, 0))
    for y in (0.4, 1.0, 1.6):
        x0 = 1.0 - np.sqrt(4.0 - y * y)
        p = R.trace(lens, (x0, y, 0), (1, 0, 0), 6.0, step=2e-3)
        assert np.linalg.norm(p.points - (3.0, 0, 0), axis=1).min() < 4e-3


def test_a_grid_index_bends_as_its_analytic_field_does():
    """A grid sampled from a linear field reproduces it (trilinear is exact
    for linear fields), so the paths agree."""
    z, y, x = np.meshgrid(np.arange(9.0), np.arange(10.0), np.arange(11.0), indexing="ij")
    spacing, origin = (0.5, 0.4, 0.3), (-1.0, -2.0, 0.0)
    lin = R.LinearIndex(1.3, (0.02, -0.05, 0.01), origin=origin)
    pos = np.stack([origin[0] + x * spacing[0], origin[1] + y * spacing[1],
                    origin[2] + z * spacing[2]], -1)
    grid = R.GridIndex(lin.index(pos.reshape(-1, 3))[0].reshape(x.shape), spacing, origin)
    a = R.trace(lin, (0.0, 0.0, 1.0), (1, 0.1, 0.05), 3.0, step=0.01)
    b = R.trace(grid, (0.0, 0.0, 1.0), (1, 0.1, 0.05), 3.0, step=0.01)
    assert np.abs(a.points - b.points).max() < 1e-9
    n, gr = grid.index((0.5, 0.5, 1.0))
    assert np.allclose(gr, lin.gradient) and np.isclose(n, lin.index((0.5, 0.5, 1.0))[0])
    # Beyond the samples: the boundary's values extended (no slope across), or a given index.
    n_far, g_far = grid.index((100.0, 0.5, 1.0))
    n_edge = grid.index((origin[0] + 10 * spacing[0], 0.5, 1.0))[0]
    assert np.isclose(n_far, n_edge) and g_far[0] == 0.0 and np.isclose(g_far[1], -0.05)
    apart = R.GridIndex(grid.values, spacing, origin, outside=1.0)
    assert apart.index((100.0, 0, 0))[0] == 1.0


def test_a_mirage_bends_grazing_rays_up_and_time_of_flight():
    air = R.LayeredIndex(n_air=1.00029, dn=-5e-5, scale=0.2)
    # A ray descending at 0.2° towards the hot road turns before reaching it.
    d = (np.cos(np.radians(0.2)), 0.0, -np.sin(np.radians(0.2)))
    p = R.trace(air, (0, 0, 0.5), d, 400.0, step=0.5)
    assert p.points[:, 2].min() > 0.0 and p.points[-1, 2] > p.points[:, 2].min() + 0.1
    # Optical length = ∫ n ds; time of flight in seconds for metres.
    c = R.trace(R.ConstantIndex(1.5), (0, 0, 0), (0, 0, 1), 3.0)
    assert np.isclose(c.optical[-1], 4.5) and np.isclose(c.time_of_flight[-1], 4.5 / R.C)


def test_step_control_and_bad_input():
    front = R.ErfIndex(r0=0.5, width=0.04, n_in=1.6, n_out=1.0)
    ref = R.trace(front, (-1.5, 0.3, 0), (1, 0, 0), 3.0, step=1e-4).points[-1]
    p = R.trace(front, (-1.5, 0.3, 0), (1, 0, 0), 3.0, step=0.1, tolerance=1e-8)
    assert np.linalg.norm(p.points[-1] - ref) < 1e-5 and len(p.s) < 3000
    with pytest.raises(ValueError, match="method"):
        R.trace(front, (0, 0, 0), (1, 0, 0), 1.0, method="rk2")
    with pytest.raises(ValueError, match="direction"):
        R.trace(front, (0, 0, 0), (0, 0, 0), 1.0)
    with pytest.raises(ValueError, match="radius"):
        R.trace(R.LuneburgLens(radius=-1.0), (0, 0, 0), (1, 0, 0), 1.0)
    with pytest.raises(ValueError, match="index"):
        R.GridIndex(np.zeros((3, 3, 3))).index((0.5, 0.5, 0.5))
    with pytest.raises(TypeError, match="medium"):
        R.trace("glass", (0, 0, 0), (1, 0, 0), 1.0)
    # Bad scenes: n <= 0, NaN fields.
    with pytest.raises(ValueError, match="n"):
        R.trace(R.ConstantIndex(-1.0), (0, 0, 0), (1, 0, 0), 1.0)
    with pytest.raises(ValueError, match="index"):
        R.GridIndex(np.full((3, 3, 3), np.nan)).index((0.5, 0.5, 0.5))
    nan = (np.full((2, 2, 2), np.nan), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="sigma_s"):
        R.trace_photons(R.Medium(R.ConstantIndex(), sigma_s=nan), R.PointLight(), photons=10)
    with pytest.raises(ValueError, match="emission"):
        R.trace_photons(R.Medium(R.ConstantIndex(), emission=nan), R.Glow(), photons=10)


@pytest.mark.parametrize("name,g", [("hg", 0.6), ("hg", -0.3), ("rayleigh", 0.0),
                                    ("mie-hazy", 0.0), ("mie-murky", 0.0)])
def test_phase_functions_are_normalized_and_sampled_by_their_density(name, g):
    mu = np.linspace(-1, 1, 200_001)
    p = R.phase(name, mu, g)
    assert abs(2 * np.pi * np.trapezoid(p, mu) - 1.0) < 1e-4  # ∫ P dω = 1
    # The thesis's forms (Eqs. 2.20, 2.21, 2.23, 2.24) at a few angles.
    c = np.array([-0.7, 0.0, 0.5, 0.95])
    want = {"hg": (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * c) ** 1.5),
            "rayleigh": 3 / (16 * np.pi) * (1 + c * c),
            "mie-hazy": (0.5 + 4.5 * ((1 + c) / 2) ** 8) / (4 * np.pi),
            "mie-murky": (0.5 + 16.5 * ((1 + c) / 2) ** 32) / (4 * np.pi)}[name]
    np.testing.assert_allclose(R.phase(name, c, g), want, rtol=1e-5)
    # Sampling: the histogram of 4·10⁵ draws against the density, bin by bin
    # within 5 standard deviations of a binomial count.
    u = np.random.default_rng(3).random(400_000, dtype=np.float32)
    s = R.sample_phase(name, u, g)
    edges = np.linspace(-1, 1, 41)
    counts, _ = np.histogram(s, edges)
    fine = np.linspace(-1, 1, 40 * 2000 + 1)
    cdf = np.concatenate([[0.0], np.cumsum(2 * np.pi * R.phase(name, 0.5 * (fine[1:] + fine[:-1]),
                                                                g) * np.diff(fine))])
    prob = np.diff(cdf[::2000])
    expect = prob * len(u)
    assert np.all(np.abs(counts - expect) <= 5 * np.sqrt(expect * (1 - prob)) + 5), (counts, expect)
    with pytest.raises(ValueError, match="name"):
        R.phase("mie", 0.0)


def test_photons_in_a_homogeneous_medium_travel_exponential_free_paths():
    m = R.Medium(R.ConstantIndex(1.33), sigma_a=2.0, sigma_s=0.0,
                 bounds=((-20, -20, -20), (20, 20, 20)))
    p = R.trace_photons(m, R.PointLight(power=3.0), photons=30_000, step=0.05, seed=1)
    r = np.linalg.norm(p.positions, axis=1)
    assert len(r) == 30_000 and abs(r.mean() - 0.5) < 3 * 0.5 / np.sqrt(30_000)
    assert np.allclose(p.optical, 1.33 * r) and np.allclose(p.flux, 3.0 / 30_000)
    assert np.allclose(p.time_of_flight, 1.33 * r / R.C)
    # An isotropic point light: directions uniform on the sphere, radial.
    assert np.abs(p.directions.mean(axis=0)).max() < 0.02
    assert np.allclose(np.einsum("ij,ij->i", p.directions, p.positions), r)


def test_a_scattering_grid_medium_and_the_same_photons_again():
    """σs on a grid (a Volume): albedo 1 inside the box, so photons scatter
    until they leave it; each photon's stream makes runs repeatable."""
    import fieldray as fr

    vol = fr.Volume(np.full((3, 3, 3), 4.0, np.float32), spacing=(1.0, 1.0, 1.0),
                    origin=(-1.0, -1.0, -1.0))
    m = R.Medium(R.ErfIndex(r0=0.5, width=0.2, n_in=1.3, n_out=1.0), sigma_a=0.0,
                 sigma_s=vol, phase="mie-hazy", bounds=((-1, -1, -1), (1, 1, 1)))
    a = R.trace_photons(m, R.Beam((-1, 0.1, 0), (1, 0, 0)), photons=3000, max_bounces=200, seed=4)
    b = R.trace_photons(m, R.Beam((-1, 0.1, 0), (1, 0, 0)), photons=3000, max_bounces=200, seed=4)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.bounce, b.bounce)
    assert a.bounce.max() > 3 and np.all(np.abs(a.positions) <= 1 + 1e-9)
    # Optical lengths grow along each photon's path.
    same = np.diff(a.bounce) == 1
    assert np.all(np.diff(a.optical)[same] > 0)
    with pytest.raises(ValueError, match="sigma_s"):
        R.trace_photons(R.Medium(R.ConstantIndex(), sigma_s=-1.0), R.PointLight(), photons=10)
    with pytest.raises(TypeError, match="light"):
        R.trace_photons(m, (0, 0, 0), photons=10)


def test_a_rendered_laser_in_a_sugar_gradient_bends_and_basic_radiance_matters():
    """The sugar-tank laser (Figs. 3.5/3.6): n falls with height, a laser
    entering level bends down; the image shows the curved beam. With n
    constant basic radiance equals the standard estimate; where the eye sits
    in air (n = 1) and the photons in the solution (n ≈ 1.4), basic radiance
    is the naive estimate (radiance conserved everywhere, the symmetric
    BTDF at the tank's face) divided by n² at the photons. The standard
    estimate with the correct BTDF scales by n² at the face instead: here,
    with view rays crossing the layers level, nearly the same."""
    tank = R.LinearIndex(1.40, (0.0, 0.0, -0.08), origin=(0.0, 0.0, 0.0))
    m = R.Medium(tank, sigma_a=0.05, sigma_s=0.3, phase="hg", g=0.3,
                 bounds=((-1.5, -0.3, -1.0), (1.5, 0.3, 1.0)))
    ph = R.trace_photons(m, R.Beam((-1.5, 0.0, 0.3), (1, 0, 0)), photons=60_000, step=0.01,
                         max_bounces=0, seed=2)
    path = R.trace(tank, (-1.5, 0.0, 0.3), (1, 0, 0), 3.0, step=0.01).points
    assert path[-1, 2] < 0.3 - 0.1  # bent down towards the higher index
    img = R.render(m, ph, eye=(0.0, -6.0, 0.0), target=(0.0, 0.0, 0.0), fov=32, size=(64, 48),
                   radius=0.05, step=0.01)
    assert img.shape == (48, 64) and img.max() > 0
    # The brightest row drifts down across the image (the beam's curve).
    left, right = img[:, 8:16].sum(axis=1).argmax(), img[:, 48:56].sum(axis=1).argmax()
    assert right > left
    view = dict(eye=(0.0, -6.0, 0.0), target=(0.0, 0.0, 0.0), fov=32, size=(64, 48),
                radius=0.05, step=0.01, basic=False)
    naive = R.render(m, ph, symmetric_btdf=True, **view)
    n_eye = m.outside  # the eye is in the air around the tank
    n_ph = tank.index(ph.positions)[0]
    ratio = img.sum() / naive.sum()
    assert n_eye ** 2 / n_ph.max() ** 2 - 1e-6 <= ratio <= n_eye ** 2 / n_ph.min() ** 2 + 1e-6
    std = R.render(m, ph, **view)
    assert abs(img.sum() / std.sum() - 1) < 0.01
    with pytest.raises(ValueError, match="size"):
        R.render(m, ph, eye=(0, -6, 0), target=(0, 0, 0), size=(0, 5))


def test_transient_frames_show_a_pulse_travelling_and_add_up_to_the_steady_image():
    """A 1 ns laser pulse in a cloud (lengths in metres): each frame shows
    the light that left during the pulse; summed over time the frames are
    the steady image times the pulse; nothing arrives before light could."""
    m = R.Medium(R.ConstantIndex(1.0), sigma_a=0.2, sigma_s=1.0, phase="hg", g=0.5,
                 bounds=((-1.0, -0.5, -0.5), (1.0, 0.5, 0.5)))
    ph = R.trace_photons(m, R.Beam((-1.0, 0.0, 0.0), (1, 0, 0)), photons=20_000, seed=5,
                         max_bounces=4)
    cam = dict(eye=(0.0, -4.0, 0.0), target=(0.0, 0.0, 0.0), fov=40, size=(24, 12),
               radius=0.08)
    steady = R.render(m, ph, **cam)
    dt = 0.25e-9
    times = np.arange(0, 240) * dt  # 60 ns: light crosses 18 m
    movie = R.render(m, ph, **cam, times=times, emission=R.Pulse(0.0, 1e-9))
    assert movie.shape == (240, 12, 24)
    np.testing.assert_allclose(movie.sum(axis=0) * dt, steady * 1e-9, rtol=0.15, atol=1e-14)
    # The eye is 3.5 m from the medium: the first light arrives after 3.5 m / c.
    first = int(np.ceil(3.5 / R.C / dt))
    assert movie[:first - 1].max() == 0.0 and movie[first:].max() > 0
    # Single scattering on the beam at x left the light at t − ((x + 1) + |eye − x|)/c:
    # the pulse sweeps the beam from x = −1 (13.8 ns) to x = 1 (20.4 ns), so the
    # brightest column of an early frame lies left of a later one's.
    cols = [int(movie[int(t / dt)].sum(axis=0).argmax()) for t in (15e-9, 19e-9)]
    assert movie[int(15e-9 / dt)].max() > 0 and cols[0] < cols[1], cols


def test_progressive_radii_converge_to_single_scattering():
    """The beam estimate of single scattering from a point light in a
    homogeneous medium against its quadrature: a large fixed radius is
    biased; shrinking the radius over passes removes the bias."""
    ss, sa, g = 0.4, 0.1, 0.3
    m = R.Medium(R.ConstantIndex(1.0), sigma_a=sa, sigma_s=ss, g=g,
                 bounds=((-3, -3, -3), (3, 3, 3)))
    view = dict(eye=(-5.0, 0.4, 0.0), target=(0.0, 0.4, 0.0), fov=0.01, size=(1, 1), step=0.02)
    x = np.linspace(-3, 3, 20001)[:-1] + 3e-4 / 2
    dist = np.sqrt(x * x + 0.16)
    want = float(np.sum(ss * R.phase("hg", -x / dist, g) * np.exp(-(ss + sa) * dist)
                        / (4 * np.pi * dist ** 2) * np.exp(-(ss + sa) * (x + 3)) * 3e-4))
    first = None

    def record(k, image):
        nonlocal first
        if k == 1:
            first = float(image[0, 0])

    img, radii = R.render_progressive(m, R.PointLight(), passes=16, photons=60_000,
                                      radius=0.3, alpha=0.3, max_bounces=0, callback=record,
                                      **view)
    want_radii = 0.3 * np.sqrt(np.cumprod([1.0] + [(k + 0.3) / (k + 1) for k in range(1, 16)]))
    np.testing.assert_allclose(radii, want_radii)
    assert abs(first - want) > 0.06 * want  # a large radius is biased (+12 % here)
    assert abs(float(img[0, 0]) - want) < 0.5 * abs(first - want)


@pytest.mark.parametrize("name", ["glass-spheres", "cocktail", "mirage", "nebula-echo"])
def test_the_surface_and_nebula_examples_render_small(name):
    """Each shipped scene builds and renders a small version with light in
    it; the pieces each reproduces are there."""
    s = R.Scene.example(name)
    kinds = [type(x).__name__ for x in s.surfaces]
    if name == "glass-spheres":  # Fig. 3.9: glass over an erf-profile, scattering sphere
        inner = s.surfaces[2].bsdf.inside
        assert isinstance(inner.index, R.ErfIndex) and s.surfaces[1].bsdf.inside == 1.5
    elif name == "cocktail":  # Fig. 3.7: n(z) 1.45 -> 1.33 in a meshed glass, cherries
        drink = s.surfaces[1].bsdf.inside.index
        assert kinds[:2] == ["Plane", "Mesh"] and kinds.count("Sphere") == 3
        assert drink.index((0, 0, 0))[0] == pytest.approx(1.45)
        assert drink.index((0, 0, 1))[0] == pytest.approx(1.33)
    elif name == "mirage":  # Fig. 3.1: thinner air over a hot ground bends grazing rays up
        p = R.trace(s.medium.index, s.eye, (1.0, 0.0, -0.03), 12.0, step=0.01).points
        assert p[:, 2].min() > 0 and p[-1, 2] > s.eye[2]
    else:  # Fig. 3.14: the density fieldray.nebula reconstructed, a flashing star
        assert isinstance(s.medium.index, R.GridIndex) and len(s.times) == 9
        assert 1.0 <= s.medium.index.values.min() and s.medium.index.values.max() <= 1.01
    s.photons, s.size = 20_000, (24, 24)
    if s.times is not None:
        s.times = s.times[:3]
    img = s.render()
    assert np.all(np.isfinite(img)) and img.max() > 0


def test_scenes_load_from_files_and_the_command_renders_them(tmp_path):
    import json
    import subprocess
    import sys

    assert {"sugar-laser", "light-echo", "mixing-cup", "glass-spheres", "cocktail", "mirage",
            "nebula-echo"} <= set(R.examples())
    cup = R.Scene.example("mixing-cup")  # n from a diffusion solve (fieldray.poisson)
    v = cup.medium.index.values
    assert np.isclose(v.min(), 1.333) and 1.40 < v.max() <= 1.433 + 1e-12
    bent = R.trace(cup.medium.index, cup.light.origin, (1, 0, 0), 0.9, step=0.005).points
    assert bent[-1, 2] < cup.light.origin[2] - 0.01 and np.ptp(bent[:, 0]) > 0.85  # down
    s = R.Scene.example("sugar-laser")
    assert isinstance(s.medium.index, R.LinearIndex) and isinstance(s.light, R.Beam)
    # The same scene as JSON, smaller, rendered through the API.
    d = {"medium": {"index": {"kind": "linear", "n0": 1.4, "gradient": [0, 0, -0.08]},
                    "sigma_a": 0.05, "sigma_s": 0.3, "bounds": [[-1.5, -0.3, -1], [1.5, 0.3, 1]]},
         "light": {"kind": "beam", "origin": [-1.5, 0, 0.3], "direction": [1, 0, 0]},
         "camera": {"eye": [0, -6, 0], "target": [0, 0, 0], "fov": 32, "size": [32, 24]},
         "render": {"photons": 5000, "passes": 2}}
    (tmp_path / "s.json").write_text(json.dumps(d))
    img = R.Scene.load(tmp_path / "s.json").render()
    assert img.shape == (24, 32) and img.max() > 0
    run = lambda *a: subprocess.run([sys.executable, "-m", "fieldray.cli", "rrte", *a],  # noqa: E731
                                    capture_output=True, text=True, timeout=300)
    p = run(str(tmp_path / "s.json"), "-o", str(tmp_path / "s.png"), "--photons", "3000", "-q")
    assert p.returncode == 0 and (tmp_path / "s.png").exists(), p.stderr
    p = run("--example", "light-echo", "-o", str(tmp_path / "e.npy"), "--photons", "2000",
            "--size", "24x24", "--time", "15e-9:20e-9:3", "--preview", str(tmp_path / "e.gif"),
            "-q")
    assert p.returncode == 0, p.stderr
    assert np.load(tmp_path / "e.npy").shape == (3, 24, 24) and (tmp_path / "e.gif").exists()
    p = run("example:mirage", "-o", str(tmp_path / "m.png"), "--photons", "2000", "--size",
            "32x18", "--method", "snell", "--standard", "--symmetric-btdf", "-q")
    assert p.returncode == 0 and (tmp_path / "m.png").exists(), p.stderr
    bad = run(str(tmp_path / "s.json"), "-o", str(tmp_path / "s.bmp"))
    assert bad.returncode != 0 and "--output" in bad.stderr
    bad = run(str(tmp_path / "s.json"), "-o", str(tmp_path / "s.png"), "--size", "abc")
    assert bad.returncode != 0 and "--size: expected 'WIDTHxHEIGHT'" in bad.stderr, bad.stderr
    bad = run("example:mirage", "--example", "cocktail", "-o", str(tmp_path / "s.png"))
    assert bad.returncode != 0 and "not both" in bad.stderr, bad.stderr
    (tmp_path / "broken.toml").write_text("[medium\n")
    bad = run(str(tmp_path / "broken.toml"), "-o", str(tmp_path / "b.png"))
    assert bad.returncode != 0 and "not a readable scene" in bad.stderr


@pytest.mark.parametrize("light", [R.SpotLight((0, 0, 0.9), (0, 0, -1), angle=25.0),
                                   R.AreaLight((0, 0, 0.9), (0, 0, -1), radius=0.3),
                                   R.ParallelLight((0, 0, -1), (0, 0, 0.9), radius=0.3)])
def test_spot_area_and_parallel_lights_light_what_they_face(light):
    m = R.Medium(R.ConstantIndex(1.0), sigma_a=1.0, sigma_s=0.0,
                 bounds=((-1, -1, -1), (1, 1, 1)))
    p = R.trace_photons(m, light, photons=5000, seed=3)
    assert len(p.flux) > 0 and np.all(p.positions[:, 2] < 0.9)
    r = np.hypot(p.positions[:, 0], p.positions[:, 1])
    depth = 0.9 - p.positions[:, 2]
    if isinstance(light, R.SpotLight):
        assert np.all(r <= depth * np.tan(np.radians(25.0)) + 1e-9)
    elif isinstance(light, R.ParallelLight):
        assert np.all(r <= 0.3 + 1e-9)
    else:  # a Lambertian disc reaches beyond its rim
        assert np.any(r > 0.3)


def test_the_same_photons_and_image_for_any_thread_count():
    m = R.Medium(R.LuneburgLens(radius=0.8), sigma_a=0.1, sigma_s=0.6, phase="rayleigh",
                 bounds=((-1, -1, -1), (1, 1, 1)))
    a = R.trace_photons(m, R.SpotLight((0, 0, 0.95), (0, 0, -1), 30), photons=3000, threads=1)
    b = R.trace_photons(m, R.SpotLight((0, 0, 0.95), (0, 0, -1), 30), photons=3000, threads=2)
    assert np.array_equal(a.positions, b.positions)
    view = dict(eye=(0, -4, 0), target=(0, 0, 0), size=(16, 12), radius=0.1)
    assert np.array_equal(R.render(m, a, **view, threads=1), R.render(m, a, **view, threads=2))
    with pytest.raises(ValueError, match="threads"):
        R.trace_photons(m, R.PointLight(), photons=10, threads=0)


def test_ctrl_c_keeps_the_passes_done(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "int.png"
    p = subprocess.Popen([sys.executable, "-m", "fieldray.cli", "rrte", "--example",
                          "sugar-laser", "-o", str(out), "--photons", "5000", "--passes", "500",
                          "--size", "32x24"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    time.sleep(6)  # past the import and the first passes (all 500 take minutes)
    p.send_signal(signal.SIGINT)
    summary, err = p.communicate(timeout=120)
    # The passes done are written, and the exit status says the run was cut
    # short (130, as for any Ctrl-C), as does the summary.
    assert p.returncode == 130 and out.exists(), err[-2000:]
    assert "interrupted: writing the average of the" in err
    assert "interrupted after" in summary and "of 500 passes" in summary, summary


# -- surfaces ---------------------------------------------------------------------------------

def _clear_box(n=1.0, half=2.0):
    """A clear medium (no scattering) filling a box, in air."""
    return R.Medium(R.ConstantIndex(n), sigma_a=0.0, sigma_s=0.0,
                    bounds=((-half, -half, -half), (half, half, half)))


def test_a_diffuse_floor_under_a_point_light_has_lamberts_radiance():
    """Photons on a diffuse floor gathered by view rays: L = albedo E / π with
    E = Φ cos θ / (4π d²) the point light's irradiance (a closed form the
    photon density estimate must meet within its noise and kernel bias)."""
    m = _clear_box()
    floor = R.Plane(point=(0, 0, -1.0), normal=(0, 0, 1), bsdf=R.Diffuse(0.6))
    light = R.PointLight((0.0, 0.0, 0.5), power=10.0)
    ph = R.trace_photons(m, light, photons=1_000_000, surfaces=[floor], max_bounces=0, seed=3)
    assert np.all(ph.surface == 0) and np.all(ph.medium == -1)
    # The floor is hit by the lower hemisphere: half the photons.
    assert abs(len(ph.flux) / 1_000_000 - 0.5) < 0.002
    view = dict(eye=(0.0, -0.01, 1.9), target=(0.0, 0.0, -1.0), up=(0, 1, 0), fov=40,
                size=(9, 9), radius=0.1)
    img = R.render(m, ph, surfaces=[floor], **view)
    # Where each pixel's ray meets the floor (straight: the medium is clear).
    h = np.tan(np.radians(20.0))
    fwd = np.subtract(view["target"], view["eye"])
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, view["up"])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    want = np.zeros((9, 9))
    for row in range(9):
        for col in range(9):
            sx, sy = (2 * (col + 0.5) / 9 - 1) * h, (1 - 2 * (row + 0.5) / 9) * h
            d = fwd + sx * right + sy * up
            p = np.asarray(view["eye"]) + d * (-1.0 - view["eye"][2]) / d[2]
            dist2 = p[0] ** 2 + p[1] ** 2 + 1.5 ** 2
            e = 10.0 * (1.5 / np.sqrt(dist2)) / (4 * np.pi * dist2)
            want[row, col] = 0.6 * e / np.pi
    # About 1000 photons per disc: 3 % noise per pixel, the 81 discs apart.
    assert np.all(np.abs(img / want - 1) < 0.15), img / want
    assert abs(img.sum() / want.sum() - 1) < 0.015, img.sum() / want.sum()


def test_a_glass_sphere_focuses_a_parallel_beam_and_a_mesh_sphere_does_the_same():
    """A narrow parallel beam through a clear glass sphere (n = 1.5, R = 0.5)
    focuses at the paraxial focus f = nR / (2 (n − 1)) from the centre, with
    (1 − R₀)² of the flux past both faces (Fresnel at near-normal incidence);
    an icosphere mesh of the same sphere does the same."""
    import trimesh

    m = _clear_box(half=3.0)
    f = 1.5 * 0.5 / (2 * 0.5)  # 0.75 from the centre
    screen = R.Plane(point=(0, 0, -f), normal=(0, 0, 1), bsdf=R.Diffuse(0.0))
    beam = R.ParallelLight(direction=(0, 0, -1), center=(0, 0, 2.0), radius=0.05, power=1.0)
    ico = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    spheres = [R.Sphere((0, 0, 0), 0.5, R.Dielectric(1.5)),
               R.Mesh(ico.vertices, ico.faces, R.Dielectric(1.5))]
    r0 = (0.5 / 2.5) ** 2
    spots = []
    for glass in spheres:
        ph = R.trace_photons(m, beam, photons=20_000, surfaces=[glass, screen], seed=1)
        on = ph.surface == 1
        # Flux straight through both faces: (1 − R0)²; a little more via
        # paths reflected inside (R0² ≈ 0.0016 more).
        share = ph.flux[on].sum()
        assert abs(share - (1 - r0) ** 2) < 0.01, share
        through = on & (ph.bounce == 0)
        rho = np.hypot(ph.positions[through, 0], ph.positions[through, 1])
        spots.append(np.median(rho))
    # At the focus the 0.05-wide beam shrinks to a spot of spherical
    # aberration only (the mesh's flat facets, about 1° apart, blur it to a
    # few thousandths); a screen 30 % nearer sees it wide.
    assert spots[0] < 1e-3 and spots[1] < 0.006, spots
    near = R.Plane(point=(0, 0, -0.7 * f), normal=(0, 0, 1), bsdf=R.Diffuse(0.0))
    ph = R.trace_photons(m, beam, photons=5_000, surfaces=[spheres[0], near], seed=1)
    on = (ph.surface == 1) & (ph.bounce == 0)
    assert np.median(np.hypot(ph.positions[on, 0], ph.positions[on, 1])) > 0.008


def test_radiance_seen_into_glass_scales_by_n_squared_the_non_symmetric_btdf():
    """A lit diffuse floor inside a glass block (n = 1.5, light inside too),
    seen straight down once from inside the glass and once from the air
    above it, from the same photons: the eye in air sees the radiance in
    the glass times Fresnel's T and (1 / 1.5)² (radiance ∝ n², basic
    radiance invariant); the incorrect symmetric BTDF gives T alone."""
    floor = R.Plane(point=(0, 0, -1.0), normal=(0, 0, 1), bsdf=R.Diffuse(0.8))
    glass = R.Box((-2, -2, -1.9), (2, 2, 1.0), R.Dielectric(1.5))
    air = _clear_box(1.0)
    ph = R.trace_photons(air, R.PointLight((0.0, 0.0, 0.0), power=10.0), photons=100_000,
                         surfaces=[glass, floor], seed=5)
    assert np.all(ph.medium[ph.surface < 0] == 1)  # stored inside the glass
    view = dict(target=(0.0, 0.0, -1.0), up=(0, 1, 0), fov=1, size=(3, 3), radius=0.1,
                surfaces=[glass, floor])
    inside = R.render(air, ph, eye=(0.0, 0.0, 0.9), **view)[1, 1]
    outside = R.render(air, ph, eye=(0.0, 0.0, 2.5), **view)[1, 1]
    symmetric = R.render(air, ph, eye=(0.0, 0.0, 2.5), symmetric_btdf=True, **view)[1, 1]
    t = 1 - (0.5 / 2.5) ** 2
    assert inside > 0
    assert abs(outside / inside - t / 1.5 ** 2) < 1e-5, outside / inside
    assert abs(symmetric / inside - t) < 1e-5, symmetric / inside
    # The standard estimate (radiance, not basic) with the correct BTDF
    # agrees; with the symmetric one it too sees T alone.
    std = R.render(air, ph, eye=(0.0, 0.0, 2.5), basic=False, **view)[1, 1]
    assert abs(std / outside - 1) < 1e-5


def test_scene_files_with_unknown_keys_or_bad_values_are_refused(tmp_path):
    """A misspelt key anywhere in a scene file names its table and the keys
    it takes (a typo in [medium] used to fall back to the default silently:
    sigma_scatter rendered with sigma_s = 1); the shortcuts a user writes
    (a number for the index, "WxH" sizes) load."""
    import json

    good = {"medium": {"index": 1.33, "sigma_s": 0.3, "bounds": [[-1, -1, -1], [1, 1, 1]]},
            "light": {"kind": "spot", "position": [0, 0, 0.9], "direction": [0, 0, -1],
                      "angle": 20},
            "surface": [{"kind": "sphere", "radius": 0.3, "bsdf": {"kind": "diffuse"}}],
            "camera": {"eye": [0, -5, 0], "size": "24x16"},
            "render": {"photons": 1e3}}

    def load(**change):
        d = json.loads(json.dumps(good))
        for path, v in change.items():
            *head, last = path.split("__")
            t = d
            for k in head:
                t = t[int(k)] if k.isdigit() else t[k]
            t[last] = v
        (tmp_path / "s.json").write_text(json.dumps(d))
        return R.Scene.load(tmp_path / "s.json")

    sc = load()
    assert sc.medium.index == R.ConstantIndex(1.33) and sc.size == (24, 16)
    assert sc.photons == 1000
    cases = [({"medium__sigma_scatter": 0.25}, r"medium: unknown key 'sigma_scatter'.*sigma_s"),
             ({"camra": {}}, r"scene: unknown table 'camra'"),
             ({"light__angel": 15}, r"light \(spot\): unknown key 'angel'.*angle"),
             ({"surface__0__colour": 1}, r"surface \(sphere\): unknown key 'colour'"),
             ({"surface__0__bsdf": {"kind": "diffuse", "albedoo": 0.5}},
              r"surface.bsdf \(diffuse\): unknown key 'albedoo'"),
             ({"medium__index": {"kind": "linear", "n": 1.4}},
              r"medium.index \(linear\): unknown key 'n'.*n0"),
             ({"camera__fvo": 30}, r"camera: unknown key 'fvo'"),
             ({"render__photon": 10}, r"render: unknown key 'photon'.*photons"),
             ({"camera__size": "abc"}, r"camera.size: expected 'WIDTHxHEIGHT'")]
    for change, message in cases:
        with pytest.raises(ValueError, match=message):
            load(**change)
    with pytest.raises(ValueError, match="photons: expected a whole number"):
        load(render__photons=1000.5).render()
    with pytest.raises(TypeError, match="photons"):
        R.trace_photons(sc.medium, sc.light, photons=True)


def test_bad_surfaces_are_refused(tmp_path):
    m = _clear_box()
    light = R.PointLight()
    with pytest.raises(ValueError, match="dielectric with a closed shape"):
        R.trace_photons(m, light, photons=10, surfaces=[R.Plane(bsdf=R.Dielectric(1.5))])
    with pytest.raises(ValueError, match="albedo"):
        R.trace_photons(m, light, photons=10, surfaces=[R.Sphere(bsdf=R.Diffuse(1.5))])
    with pytest.raises(ValueError, match="radius"):
        R.trace_photons(m, light, photons=10, surfaces=[R.Sphere(radius=-1)])
    with pytest.raises(ValueError, match="n"):
        R.trace_photons(m, light, photons=10, surfaces=[R.Sphere(bsdf=R.Dielectric(0.0))])
    with pytest.raises(TypeError, match="surfaces"):
        R.trace_photons(m, light, photons=10, surfaces=["floor"])
    with pytest.raises(FileNotFoundError, match="mesh"):
        R.Mesh.load(tmp_path / "missing.obj")
    (tmp_path / "open.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert len(R.Mesh.load(tmp_path / "open.obj").faces) == 1
    with pytest.raises(ValueError, match="watertight"):
        R.Mesh.load(tmp_path / "open.obj", bsdf=R.Dielectric(1.5))
    (tmp_path / "junk.ply").write_text("not a mesh")
    with pytest.raises(Exception, match="junk.ply"):
        R.Mesh.load(tmp_path / "junk.ply")
    with pytest.raises(ValueError, match="faces"):
        R.Mesh(np.zeros((3, 3)), [[0, 1, 3]])
    # Refused where they are made, not at the first trace; colours channel
    # by channel.
    for make, message in [(lambda: R.SpotLight(angle=200), "angle"),
                          (lambda: R.Beam(power=-1), "power"),
                          (lambda: R.ConstantIndex(-1), "n: expected a positive"),
                          (lambda: R.LinearIndex("1.4x"), "n0"),
                          (lambda: R.Sphere(radius=-1), "radius"),
                          (lambda: R.Dielectric(0), "inside"),
                          (lambda: R.Diffuse(R.RGB(0.5, 0.2, 1.5)), "albedo"),
                          (lambda: R.Plane(bsdf="floor"), "bsdf")]:
        with pytest.raises((ValueError, TypeError), match=message):
            make()
    assert R.PointLight(power=R.RGB(1.0, 2.0, 3.0)).power == (1.0, 2.0, 3.0)


# -- emission, equilibrium and the invariance of basic radiance ---------------------------------

def _grid(a, lo=-2.0, hi=2.0):
    n = a.shape[0]
    return a, (lo,) * 3, ((hi - lo) / (n - 1),) * 3


def test_a_closed_sphere_in_equilibrium_glows_with_n_squared_radiance():
    """Black-body walls (a thick shell that absorbs and emits σa L_w) around
    a non-absorbing scattering medium whose index rises smoothly from 1 at
    the walls to 1.3 at the centre: in equilibrium the radiance inside is
    isotropic and equals L_w n(x)² / n_w² everywhere (thesis Section 3.4).
    The walls' photons (a Glow light) scatter until the walls take them
    back; the view from three points, averaged over 81 directions, meets
    n(x)² within the photons' noise. Without basic radiance (the standard
    estimate) the renderer misses it by 15–30 %."""
    ax = np.linspace(-2, 2, 41)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    r = np.sqrt(x ** 2 + y ** 2 + z ** 2)
    wall = np.where(r > 1.0, 8.0, 0.0)  # optical depth >= 8 to the box
    index = R.ErfIndex(r0=0.4, width=0.2, n_in=1.3, n_out=1.0)
    m = R.Medium(index, sigma_a=_grid(wall), sigma_s=_grid(np.where(r > 1.0, 0.0, 1.0)),
                 emission=_grid(wall * 1.0), bounds=((-2.0,) * 3, (2.0,) * 3))
    ph = R.trace_photons(m, R.Glow(), photons=2_000_000, seed=2)
    assert np.sum(np.linalg.norm(ph.positions, axis=1) < 1) > 20_000
    for eye in ((0.0, 0.0, 0.0), (0.4, 0.0, 0.0), (0.0, 0.7, 0.0)):
        view = dict(eye=eye, target=tuple(np.add(eye, (0.3, 0.9, 0.1))), fov=60, size=(9, 9),
                    radius=0.1, step=0.01)
        want = index.index(eye)[0] ** 2
        img = R.render(m, ph, **view)
        assert abs(img.mean() / want - 1) < 0.05, (eye, img.mean(), want)
        assert img.std() / img.mean() < 0.08  # isotropic, within the noise
        if eye[1] < 0.5:  # (near the walls n is 1 and both estimates agree)
            std = R.render(m, ph, basic=False, **view)
            assert std.mean() / want < 0.85, (eye, std.mean(), want)


def test_an_emitter_seen_through_a_smooth_field_has_basic_radiance_invariance():
    """An optically thick emitter of radiance L inside index n_e = 1.5, seen
    from index n_c = 1.0 through a smooth (erf) transition: the eye measures
    L n_c² / n_e² (basic radiance L/n² is conserved along the curved ray);
    the standard estimate sees L."""
    ax = np.linspace(-2, 2, 41)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    core = np.where(np.sqrt(x ** 2 + y ** 2 + z ** 2) < 0.4, 60.0, 0.0)
    m = R.Medium(R.ErfIndex(r0=0.8, width=0.15, n_in=1.5, n_out=1.0), sigma_a=_grid(core),
                 sigma_s=0.0, emission=_grid(core * 2.0), bounds=((-2.0,) * 3, (2.0,) * 3))
    none = R.Photons(*(np.zeros((0, 3)),) * 2, *(np.zeros(0),) * 2, np.zeros(0, np.uint32))
    view = dict(eye=(0.0, -1.9, 0.3), target=(0.0, 0.0, 0.0), fov=1, size=(3, 3), step=0.005)
    seen = R.render(m, none, **view)[1, 1]
    assert abs(seen - 2.0 / 1.5 ** 2) < 0.01 * 2.0 / 1.5 ** 2, seen
    assert abs(R.render(m, none, basic=False, **view)[1, 1] - 2.0) < 0.02


def test_an_anisotropy_grid_scatters_as_its_values_say():
    """g on a grid: where it is 0.6 everywhere the photons and the image are
    those of the constant g = 0.6; a grid that is forward-scattering in one
    half and backward in the other sends the beam's scattered photons on
    forwards in the first half only. Out-of-range or misplaced g are
    refused."""
    bounds = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    beam = R.Beam((-1.0, 0.0, 0.0), (1, 0, 0))
    flat = R.Medium(R.ConstantIndex(1.2), sigma_s=1.0, g=0.6, bounds=bounds)
    grid = R.Medium(R.ConstantIndex(1.2), sigma_s=1.0, g=_grid(np.full((3, 3, 3), 0.6), -1, 1),
                    bounds=bounds)
    a, b = (R.trace_photons(m, beam, photons=3000, seed=4) for m in (flat, grid))
    assert np.array_equal(a.positions, b.positions)
    view = dict(eye=(0, -4, 0), target=(0, 0, 0), size=(8, 6), radius=0.1)
    assert np.array_equal(R.render(flat, a, **view), R.render(grid, b, **view))
    xs = np.linspace(-1, 1, 41)
    g = np.broadcast_to(np.where(xs < 0, 0.9, -0.9), (3, 3, 41)).copy()
    halves = R.Medium(R.ConstantIndex(1.0), sigma_s=1.0,
                      g=(g, (-1.0, -1.0, -1.0), (0.05, 1.0, 1.0)), bounds=bounds)
    ph = R.trace_photons(halves, beam, photons=20_000, max_bounces=1, seed=1)
    # A path's photons are consecutive: each second event follows its first,
    # and arrived along the direction the first scattered it into.
    second = np.flatnonzero(ph.bounce == 1)
    x0, forward = ph.positions[second - 1, 0], ph.directions[second, 0] > 0
    assert np.all(ph.bounce[second - 1] == 0)
    assert forward[x0 < -0.1].mean() > 0.9 and forward[x0 > 0.1].mean() < 0.1
    with pytest.raises(ValueError, match="g"):
        R.trace_photons(R.Medium(R.ConstantIndex(), g=_grid(np.full((2, 2, 2), 1.5))), beam,
                        photons=10)
    with pytest.raises(ValueError, match="hg"):
        R.trace_photons(R.Medium(R.ConstantIndex(), phase="rayleigh",
                                 g=_grid(np.zeros((2, 2, 2)))), beam, photons=10)


def test_colours_render_one_pass_per_channel():
    """RGB values (an albedo, a coefficient, a light's power) make the scene
    render per channel into (h, w, 3); the floor's photons of the first
    bounce are the same in every channel, so the channels are in the
    albedos' ratios exactly. A colour where one value is expected is
    refused with a pointer to Scene.render."""
    floor = R.Plane((0, 0, -1.0), (0, 0, 1), R.Diffuse(R.RGB(0.8, 0.4, 0.2)))
    s = R.Scene(_clear_box(), R.PointLight((0, 0, 0.5), power=R.RGB(1.0, 1.0, 2.0)),
                eye=(0, -0.01, 1.9), target=(0, 0, -1), up=(0, 1, 0), size=(6, 4),
                photons=20_000, max_bounces=0, radius=0.2, surfaces=[floor])
    assert s.colour() and not s.channel(0).colour()
    img = s.render()
    assert img.shape == (4, 6, 3) and img.min() > 0
    assert np.allclose(img[..., 1] / img[..., 0], 0.5, rtol=1e-5)
    assert np.allclose(img[..., 2] / img[..., 0], 0.5, rtol=1e-5)  # (0.2 × 2) / 0.8
    with pytest.raises(TypeError, match="Scene.render"):
        R.trace_photons(_clear_box(), s.light, photons=10)


def _laser_bounces(launch: float, length: float, n_of_z) -> int:
    """Bottom bounces of a level laser at height ``launch`` (cm) along a tank
    ``length`` long whose index ``n_of_z`` falls with height, counted from
    the photons of its first interactions (the stretches along the beam
    where it runs within 0.15 cm of the bottom)."""
    zs = np.linspace(0.0, 8.0, 321)
    vals = np.repeat(n_of_z(zs)[:, None, None], 2, 1).repeat(2, 2)
    tank = R.Medium(R.GridIndex(vals, spacing=(length, 4.0, zs[1]), origin=(0.0, -2.0, 0.0)),
                    sigma_a=0.0, sigma_s=0.04, bounds=((0.0, -2.0, 0.0), (length, 2.0, 8.0)))
    ph = R.trace_photons(tank, R.Beam((1e-6, 0.0, launch), (1, 0, 0)), photons=20_000,
                         step=0.05, max_bounces=0, seed=1)
    assert ph.positions[:, 2].min() > -1e-9  # reflected at the bottom (total reflection)
    forward = ph.directions[:, 0] > 0  # (not the 2 % the far wall reflects back)
    p = ph.positions[forward]
    low = p[np.argsort(p[:, 0]), 2] < 0.15
    return int(low[0]) + int(np.sum(~low[:-1] & low[1:]))


def test_the_sugar_tank_laser_bounces_once_from_3_30_cm_and_twice_from_2_58_cm():
    """Figs. 3.5/3.6: sugar diffusing up from the bottom of a tank of water,
    n(z) = 1.33 + 0.09 erfc(z / 2 cm) (1.42 at the bottom, 1.33 above about
    4 cm, as measured in the thesis). A level laser curves down, is totally
    reflected at the bottom, and rises back to level after twice the
    distance X(z0) to its bounce (by the invariant n cos θ: a quadrature,
    independent of the renderer). In a tank 2 X(3.30 cm) long the laser
    from 3.30 cm bounces once and leaves level, the one from 2.58 cm
    bounces twice, as in the photographs."""
    from scipy.integrate import quad
    from scipy.special import erfc

    def n_of_z(z):
        return 1.33 + 0.09 * erfc(np.asarray(z) / 2.0)

    def reach(z0):  # the horizontal distance from level at z0 to the bottom
        n0 = n_of_z(z0)
        return quad(lambda z: n0 / np.sqrt(max(n_of_z(z) ** 2 - n0 ** 2, 1e-300)), 0, z0,
                    limit=200)[0]

    length = 2 * reach(3.30) * 1.02
    assert 3 * reach(2.58) < length < 5 * reach(2.58)
    assert _laser_bounces(3.30, length, n_of_z) == 1
    assert _laser_bounces(2.58, length, n_of_z) == 2


def _numpy_path_tracer(eyes, dirs, sigma_s, sigma_a, power, paths, seed=0):
    """An independent straight-ray path tracer (NumPy) for a homogeneous,
    isotropically scattering cube [-1, 1]³ with a point light at its centre,
    seen from outside: per view ray the mean and standard error of the
    radiance over ``paths`` paths (collisions by truncated exponentials,
    the light by next-event estimation, all orders of scattering)."""
    rng = np.random.default_rng(seed)
    st = sigma_s + sigma_a

    def to_exit(o, d):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d > 0, (1 - o) / d, np.where(d < 0, (-1 - o) / d, np.inf))
        return t.min(axis=1)

    means, errs = [], []
    for e, d0 in zip(eyes, dirs, strict=True):
        e, d0 = np.asarray(e, float), np.asarray(d0, float) / np.linalg.norm(d0)
        with np.errstate(divide="ignore"):
            ta = np.where(d0 != 0, (-1 - e) / d0, -np.inf)
            tb = np.where(d0 != 0, (1 - e) / d0, np.inf)
        t_in = np.minimum(ta, tb).max()
        o = np.repeat((e + t_in * d0)[None], paths, 0)
        d = np.repeat(d0[None], paths, 0)
        thr, total = np.ones(paths), np.zeros(paths)
        alive = np.ones(paths, bool)
        for _ in range(200):
            if not alive.any():
                break
            length = to_exit(o, d)
            p_hit = 1 - np.exp(-st * length)
            s = -np.log(1 - rng.random(paths) * p_hit) / st
            x = o + d * s[:, None]
            thr = thr * p_hit * sigma_s / st
            r2 = np.sum(x * x, axis=1)
            direct = power * np.exp(-st * np.sqrt(r2)) / (4 * np.pi * r2) / (4 * np.pi)
            total += np.where(alive, thr * direct, 0.0)
            z = 1 - 2 * rng.random(paths)
            phi = 2 * np.pi * rng.random(paths)
            rr = np.sqrt(1 - z * z)
            d = np.stack([rr * np.cos(phi), rr * np.sin(phi), z], 1)
            o = x
            alive &= thr > 1e-6
        means.append(total.mean())
        errs.append(total.std() / np.sqrt(paths))
    return np.array(means), np.array(errs)


def test_constant_n_matches_an_independent_numpy_path_tracer():
    """Where n is constant the RRTE is the RTE: progressive photon mapping of
    a homogeneous cube lit from its centre meets an independent NumPy path
    tracer within its noise and the kernel's remaining bias (3 %), and the
    progressive passes bring it closer than one pass."""
    ss, sa, power = 0.6, 0.25, 10.0
    m = R.Medium(R.ConstantIndex(1.0), sigma_a=sa, sigma_s=ss, phase="hg", g=0.0,
                 bounds=((-1.0,) * 3, (1.0,) * 3))
    view = dict(eye=(0.0, -3.0, 0.0), target=(0.6, 0.0, 0.5), up=(0, 0, 1), fov=16,
                size=(3, 3), step=0.01)
    # The pixels' rays, as the renderer casts them (pixel centres).
    fwd = np.subtract(view["target"], view["eye"])
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, view["up"])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    h = np.tan(np.radians(8.0))
    dirs = [fwd + (2 * (c + 0.5) / 3 - 1) * h * right + (1 - 2 * (r + 0.5) / 3) * h * up
            for r in range(3) for c in range(3)]
    want, err = _numpy_path_tracer([view["eye"]] * 9, dirs, ss, sa, power, 200_000)
    light = R.PointLight((0.0, 0.0, 0.0), power)
    one, _ = R.render_progressive(m, light, passes=1, photons=400_000, radius=0.12, **view)
    ppm, radii = R.render_progressive(m, light, passes=12, photons=400_000, radius=0.12,
                                      **view)
    got = ppm.ravel()
    assert radii[-1] < 0.7 * radii[0]
    assert np.all(np.abs(got - want) < 0.03 * want + 4 * err), np.c_[got, want, err]
    assert np.mean(np.abs(got - want) / want) < np.mean(np.abs(one.ravel() - want) / want)


def test_delta_tracking_over_the_majorant_grid_gives_the_global_bounds_photons_in_law():
    """Local bounds change how many tentative collisions there are, not where
    the real ones fall: through a dense cloud the first interactions'
    distribution and the light getting through are the same (within noise)
    for the global bound, the grid and the automatic choice."""
    ax = np.linspace(-2, 2, 33)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    s = 40 * np.exp(-((x - 0.5) ** 2 + y ** 2 + z ** 2) / 0.05) + 0.02
    m = R.Medium(R.ConstantIndex(1.0), sigma_a=0.0, sigma_s=(s, (-2.0,) * 3, (0.125,) * 3),
                 bounds=((-2.0,) * 3, (2.0,) * 3))
    beam = R.Beam((-2.0, 0.0, 0.0), (1, 0, 0))
    n = 40_000
    first = {}
    for choice in ("global", "grid", "auto"):
        ph = R.trace_photons(m, beam, photons=n, max_bounces=0, majorant=choice, seed=7)
        first[choice] = ph.positions[:, 0]
    # Transmittance through the line exp(−∫ σs dx), by quadrature.
    xs = np.linspace(-2, 2, 4001)
    tau = np.trapezoid(40 * np.exp(-((xs - 0.5) ** 2) / 0.05) + 0.02, xs)
    for choice, x0 in first.items():
        through = 1 - len(x0) / n
        assert abs(through - np.exp(-tau)) < 4 * np.sqrt(np.exp(-tau) / n) + 1e-3, choice
        assert abs(np.median(x0) - np.median(first["global"])) < 0.01, choice
