"""The example scenes of :mod:`fieldray.rrte` built by code: their fields
come from fieldray's own solvers (a diffusion solve, a nebula
reconstruction) or their meshes from ``trimesh``. The TOML examples live in
``fieldray/data/scenes``; :func:`fieldray.rrte.examples` lists both."""

from __future__ import annotations

import numpy as np

from . import rrte as R
from ._checks import count

#: A light year in metres (the nebula's scale).
LIGHT_YEAR = 9.4607e15


def mixing_cup(size: int = 24) -> R.Scene:
    """A cup of water with a sugar cube dissolving at its bottom: the sugar
    concentration is the steady diffusion solution (``fieldray.poisson``:
    Laplace's equation with the cube's surface at concentration 1, the
    water's surface at 0 and walls that let nothing through), the index
    ``n = 1.333 + 0.1 c`` on the grid, and a laser crossing the cup above
    the cube bends down towards the sugar."""
    from . import poisson as P

    n = count(size, "size", 8)
    z, y, x = np.indices((n, n, n)) + 0.5
    c = (n / 2.0, n / 2.0)
    types = np.full((n, n, n), P.FLUID, np.int8)
    types[(x - c[0]) ** 2 + (y - c[1]) ** 2 > (0.48 * n) ** 2] = P.SOLID  # the cup's wall
    cube = (np.abs(x - c[0]) < 0.15 * n) & (np.abs(y - c[1]) < 0.15 * n) & (z < 0.25 * n)
    types[cube] = P.AIR
    types[-1] = np.where(types[-1] == P.SOLID, P.SOLID, P.AIR)  # the water's surface
    b = np.where(cube, 1.0, 0.0)
    conc, info = P.solve(b, P.Domain(types, 1.0 / n, outside="solid"), precond="mg",
                         rtol=1e-8)
    if not info.converged:
        raise RuntimeError(f"mixing_cup: the diffusion solve did not converge ({info.reason})")
    conc = np.where(types == P.SOLID, 0.0, conc)
    index = R.GridIndex(1.333 + 0.1 * np.clip(conc, 0, 1), spacing=(1.0 / n,) * 3,
                        origin=(0.5 / n - 0.5, 0.5 / n - 0.5, 0.5 / n))
    medium = R.Medium(index, sigma_a=0.05, sigma_s=0.6, phase="hg", g=0.4,
                      bounds=((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)))
    return R.Scene(medium, R.Beam(origin=(-0.48, 0.0, 0.42), direction=(1.0, 0.0, 0.0)),
                   eye=(0.0, -2.6, 0.5), target=(0.0, 0.0, 0.45), fov=30.0, size=(240, 240),
                   photons=200_000, max_depth=3)


def cocktail(sections: int = 48) -> R.Scene:
    """The heterogeneous cocktail of Fig. 3.7: grenadine syrup (n = 1.45) at
    the bottom of a glass, orange juice (n = 1.33) at the top and a linear
    transition between, ``n(z) = 1.45 − 0.12 z`` over the unit height of
    the drink, three cherries in it, lit by a spot light that casts the
    drink's caustic on the table. The drink is a faceted cylinder
    (``sections`` sides, a ``trimesh`` mesh) whose surface is the liquid's
    interface with the air: the glass wall's own thickness (n = 1.48 in the
    thesis) is left out, as dielectrics here do not nest."""
    import trimesh

    k = count(sections, "sections", 8)
    cup = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=k)
    cup.apply_translation((0.0, 0.0, 0.5 + 1e-3))
    drink = R.Medium(R.LinearIndex(1.45, (0.0, 0.0, -0.12)), sigma_a=0.15, sigma_s=0.5,
                     phase="hg", g=0.5)
    cherries = [R.Sphere(c, 0.12, R.Diffuse(0.5))
                for c in ((-0.18, 0.05, 0.14), (0.16, -0.1, 0.14), (0.02, 0.2, 0.36))]
    air = R.Medium(R.ConstantIndex(1.0), sigma_a=0.0, sigma_s=0.0,
                   bounds=((-3.0, -3.0, -0.05), (3.0, 3.0, 3.5)))
    surfaces = [R.Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), R.Diffuse(0.7)),
                R.Mesh(cup.vertices, cup.faces, R.Dielectric(drink)), *cherries]
    return R.Scene(air, R.SpotLight((-1.4, -0.9, 2.6), (1.4, 0.9, -2.1), angle=14.0),
                   eye=(0.0, -3.6, 1.5), target=(0.0, 0.0, 0.45), fov=32.0, size=(240, 240),
                   photons=300_000, radius=0.05, surfaces=surfaces)


def nebula_echo(size: int = 24, frames: int = 9) -> R.Scene:
    """A light echo in a nebula (Fig. 3.14), ch. 7 feeding ch. 3: the nebula
    is what ``fieldray.nebula`` reconstructs from one image (here the
    emission image of ``datasets.turbulent_shell``, a stand-in for a
    telescope's, reconstructed with axial symmetry on ``size``³ voxels);
    its density scatters (g = 0.6, after Magnor et al.) and refracts
    slightly (n from 1.0 to 1.01 with the density, as in the thesis). The
    star at its centre flashes for a month; ``frames`` camera times over 18
    months show the echo travelling outwards. The nebula is about one light
    year across its radius, so times are real seconds."""
    from . import datasets, nebula

    n = count(size, "size", 8)
    image = nebula.emission_image(datasets.turbulent_shell(32).array, direction=(0, 1, 0),
                                  size=(2 * n, 2 * n))
    model, infos = nebula.reconstruct_nebula(image, symmetry="axial", views=24, size=n,
                                             iterations=40)
    rho = np.clip(np.asarray(model, np.float64), 0.0, None)
    rho /= max(rho.max(), 1e-30)
    r = LIGHT_YEAR
    spacing, origin = (2 * r / (n - 1),) * 3, (-r,) * 3
    medium = R.Medium(R.GridIndex(1.0 + 0.01 * rho, spacing=spacing, origin=origin),
                      sigma_a=(0.2 * rho / r, origin, spacing),
                      sigma_s=(2.0 * rho / r, origin, spacing), phase="hg", g=0.6,
                      bounds=((-r,) * 3, (r,) * 3))
    month, year = 2.63e6, 3.156e7
    arrival = 6 * r / R.C  # the flash seen directly
    # The star's burst: about a million suns (V838 Monocerotis at its peak).
    star = R.PointLight((0.0, 0.0, 0.0), power=4e32)
    return R.Scene(medium, star, eye=(0.0, -6 * r, 0.0),
                   target=(0.0, 0.0, 0.0), fov=22.0, size=(160, 160), photons=300_000,
                   emission=R.Pulse(0.0, month),
                   times=np.linspace(arrival, arrival + 1.5 * year, int(frames)),
                   radius=r / 12)
