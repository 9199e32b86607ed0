//! Bindings of `fieldray::rrte`: index fields, curved light paths, photon
//! tracing and the beam gathering of images.

use crate::kernel::{make_pool, run_kernel, to_pyerr};
use fieldray::illum::phase::Phase;
use fieldray::rrte::{
    self, trace_photons, Bsdf, Coefficient, Emission, Gather, GridIndex, IndexField, Light,
    Majorant, Medium, Mesh, Method, Photon, PhotonOptions, Pinhole, Sampled, Scene, Shape, Site,
    Surface, Trace,
};
use numpy::{
    PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// The index field `kind` with its parameters in the order the Python layer
/// (`fieldray.rrte`) writes them; `grid` (`[z, y, x]` float64) for `grid`.
fn field(kind: &str, p: &[f64], grid: Option<PyReadonlyArray3<'_, f64>>) -> PyResult<IndexField> {
    let want = match kind {
        "constant" => 1,
        "linear" => 7,
        "luneburg" => 4,
        "fisheye" => 5,
        "erf" => 7,
        "layered" => 7,
        "square-linear" => 7,
        "hyperbolic" => 5,
        "grid" => 7,
        other => {
            return Err(PyValueError::new_err(format!(
                "kind: expected constant, linear, luneburg, fisheye, erf, layered, \
                 square-linear, hyperbolic or grid, got {other:?}"
            )))
        }
    };
    if p.len() != want {
        return Err(PyValueError::new_err(format!(
            "params: expected {want} numbers for a {kind} index, got {}",
            p.len()
        )));
    }
    let v3 = |i: usize| [p[i], p[i + 1], p[i + 2]];
    let f = match kind {
        "constant" => IndexField::Constant(p[0]),
        "linear" => IndexField::Linear {
            n0: p[0],
            gradient: v3(1),
            origin: v3(4),
        },
        "luneburg" => IndexField::Luneburg {
            center: v3(0),
            radius: p[3],
        },
        "fisheye" => IndexField::FishEye {
            center: v3(0),
            radius: p[3],
            n0: p[4],
        },
        "erf" => IndexField::Erf {
            center: v3(0),
            r0: p[3],
            width: p[4],
            n_in: p[5],
            n_out: p[6],
        },
        "layered" => IndexField::Layered {
            up: v3(0),
            ground: p[3],
            n_air: p[4],
            dn: p[5],
            scale: p[6],
        },
        "square-linear" => IndexField::SquareLinear {
            n0: p[0],
            k: v3(1),
            origin: v3(4),
        },
        "hyperbolic" => IndexField::Hyperbolic {
            up: v3(0),
            ground: p[3],
            c: p[4],
        },
        _ => {
            let g = grid.ok_or_else(|| PyValueError::new_err("grid: expected the samples"))?;
            let sh = g.shape();
            let values = g
                .as_slice()
                .map_err(|_| PyValueError::new_err("grid: expected a C-contiguous array"))?
                .to_vec();
            // (NaN beyond: the boundary's values extended)
            let outside = (!p[6].is_nan()).then_some(p[6]);
            IndexField::Grid(
                GridIndex::new([sh[2], sh[1], sh[0]], values, v3(0), v3(3), outside)
                    .map_err(to_pyerr)?,
            )
        }
    };
    f.validate().map_err(to_pyerr)?;
    Ok(f)
}

fn method_of(method: &str) -> PyResult<Method> {
    Ok(match method {
        "rk4" => Method::Rk4,
        "euler" => Method::Euler,
        "snell" => Method::Snell,
        other => {
            return Err(PyValueError::new_err(format!(
                "method: expected rk4, euler or snell, got {other:?}"
            )))
        }
    })
}

type PathArrays<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
);

/// Trace a curved path: `(points (N, 3), unit directions (N, 3), arc
/// lengths (N,), optical path lengths (N,))`.
#[pyfunction]
#[pyo3(signature = (kind, params, grid, origin, direction, length, step, method, tolerance,
                    max_nodes))]
#[allow(clippy::too_many_arguments)]
pub fn rrte_trace<'py>(
    py: Python<'py>,
    kind: &str,
    params: Vec<f64>,
    grid: Option<PyReadonlyArray3<'py, f64>>,
    origin: [f64; 3],
    direction: [f64; 3],
    length: f64,
    step: f64,
    method: &str,
    tolerance: Option<f64>,
    max_nodes: usize,
) -> PyResult<PathArrays<'py>> {
    let f = field(kind, &params, grid)?;
    let method = method_of(method)?;
    let t = Trace {
        method,
        step,
        length,
        tolerance,
        max_nodes,
    };
    let path = run_kernel(py, None, |c| rrte::trace(&f, origin, direction, &t, c))?;
    let n = path.points.len();
    let flat = |v: Vec<[f64; 3]>| v.into_iter().flatten().collect::<Vec<f64>>();
    Ok((
        PyArray1::from_vec(py, flat(path.points)).reshape([n, 3])?,
        PyArray1::from_vec(py, flat(path.directions)).reshape([n, 3])?,
        PyArray1::from_vec(py, path.s),
        PyArray1::from_vec(py, path.optical),
    ))
}

type IndexArrays<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);

/// `(n (N,), ∇n (N, 3))` of an index field at `points (N, 3)`.
#[pyfunction]
pub fn rrte_index<'py>(
    py: Python<'py>,
    kind: &str,
    params: Vec<f64>,
    grid: Option<PyReadonlyArray3<'py, f64>>,
    points: PyReadonlyArray2<'py, f64>,
) -> PyResult<IndexArrays<'py>> {
    let f = field(kind, &params, grid)?;
    let sh = points.shape();
    if sh[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "points: expected shape (N, 3), got {sh:?}"
        )));
    }
    let pts = points
        .as_slice()
        .map_err(|_| PyValueError::new_err("points: expected a C-contiguous array"))?;
    let (mut n, mut g) = (Vec::with_capacity(sh[0]), Vec::with_capacity(3 * sh[0]));
    for p in pts.chunks_exact(3) {
        let (v, grad) = f.eval([p[0], p[1], p[2]]);
        n.push(v);
        g.extend_from_slice(&grad);
    }
    Ok((
        PyArray1::from_vec(py, n),
        PyArray1::from_vec(py, g).reshape([sh[0], 3])?,
    ))
}

fn phase(kind: &str, g: f32) -> PyResult<Phase> {
    if !(g.is_finite() && g > -1.0 && g < 1.0) {
        return Err(PyValueError::new_err(format!(
            "g: expected an anisotropy in (-1, 1), got {g}"
        )));
    }
    Ok(match kind {
        "hg" => Phase::HenyeyGreenstein(g),
        "rayleigh" => Phase::Rayleigh,
        "mie-hazy" => Phase::MieHazy,
        "mie-murky" => Phase::MieMurky,
        other => {
            return Err(PyValueError::new_err(format!(
                "name: expected hg, rayleigh, mie-hazy or mie-murky, got {other:?}"
            )))
        }
    })
}

/// `f` of every value of a float32 array argument `arg`.
fn each<'py>(
    py: Python<'py>,
    a: PyReadonlyArray1<'py, f32>,
    arg: &str,
    f: impl Fn(f32) -> f32,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let v = a
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{arg}: expected a contiguous array")))?;
    Ok(PyArray1::from_vec(py, v.iter().map(|&x| f(x)).collect()))
}

/// The phase function `name` per steradian at `cos` (float32 array).
#[pyfunction]
pub fn phase_eval<'py>(
    py: Python<'py>,
    name: &str,
    g: f32,
    cos: PyReadonlyArray1<'py, f32>,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let p = phase(name, g)?;
    each(py, cos, "cos", |c| p.eval(c))
}

/// `cos α` drawn from the phase function `name`, one per uniform `u`.
#[pyfunction]
pub fn phase_sample<'py>(
    py: Python<'py>,
    name: &str,
    g: f32,
    u: PyReadonlyArray1<'py, f32>,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let p = phase(name, g)?;
    each(py, u, "u", |u| p.sample_cos(u))
}

type Samples = (([usize; 3], Vec<f64>), [f64; 3], [f64; 3]);

/// `(values [z, y, x] float64, origin, spacing)` as the core's pieces.
fn grid_of(c: &Bound<'_, PyAny>, what: &str) -> PyResult<Samples> {
    let (g, origin, spacing): (PyReadonlyArray3<'_, f64>, [f64; 3], [f64; 3]) =
        c.extract().map_err(|_| {
            PyValueError::new_err(format!(
                "{what}: expected a number or (values, origin, spacing)"
            ))
        })?;
    let sh = g.shape();
    let values = g
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what}: expected a C-contiguous array")))?
        .to_vec();
    Ok((([sh[2], sh[1], sh[0]], values), origin, spacing))
}

/// A coefficient as the Python layer passes it: a number, or `(values
/// [z, y, x] float64, origin, spacing)`.
fn coefficient(c: &Bound<'_, PyAny>, what: &'static str) -> PyResult<Coefficient> {
    if let Ok(v) = c.extract::<f64>() {
        return Ok(Coefficient::Constant(v));
    }
    let ((dims, values), origin, spacing) = grid_of(c, what)?;
    Sampled::coefficient(dims, values, origin, spacing, what)
        .map(Coefficient::Grid)
        .map_err(to_pyerr)
}

/// A medium as the Python layer passes it: `(kind, params, grid, sigma_a,
/// sigma_s, phase, g, g_grid, emission, bounds, outside)`, `g_grid` None or
/// `(values, origin, spacing)` of Henyey–Greenstein's g.
fn medium(m: &Bound<'_, PyAny>) -> PyResult<Medium> {
    type Parts<'py> = (
        (String, Vec<f64>, Option<PyReadonlyArray3<'py, f64>>),
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
        (String, f32, Option<Bound<'py, PyAny>>),
        Bound<'py, PyAny>,
        ([f64; 3], [f64; 3]),
        f64,
    );
    let (
        (kind, params, grid),
        sigma_a,
        sigma_s,
        (phase_name, g, g_grid),
        emission,
        bounds,
        outside,
    ): Parts = m.extract().map_err(|_| {
        PyValueError::new_err(
            "medium: expected ((kind, params, grid), sigma_a, sigma_s, (phase, g, g_grid), \
                 emission, bounds, outside)",
        )
    })?;
    let anisotropy = match g_grid {
        None => None,
        Some(gg) => {
            let (v, origin, spacing) = grid_of(&gg, "g")?;
            Some(Sampled::anisotropy(v.0, v.1, origin, spacing).map_err(to_pyerr)?)
        }
    };
    Ok(Medium {
        index: field(&kind, &params, grid)?,
        sigma_a: coefficient(&sigma_a, "sigma_a")?,
        sigma_s: coefficient(&sigma_s, "sigma_s")?,
        phase: phase(&phase_name, g)?,
        anisotropy,
        emission: coefficient(&emission, "emission")?,
        bounds,
        outside,
    })
}

/// A shape: `("plane", point, normal)`, `("sphere", center, radius)`,
/// `("box", lo, hi)` or `("mesh", vertices (N, 3) float64, faces (M, 3)
/// uint32)`.
fn shape(s: &Bound<'_, PyAny>) -> PyResult<Shape> {
    let bad = |what: &str| PyValueError::new_err(format!("shape: expected {what}"));
    let kind: String = s
        .get_item(0)
        .and_then(|k| k.extract())
        .map_err(|_| bad("a (kind, ...) tuple"))?;
    Ok(match kind.as_str() {
        "plane" => {
            let (_, point, normal): (String, [f64; 3], [f64; 3]) =
                s.extract().map_err(|_| bad("('plane', point, normal)"))?;
            Shape::Plane { point, normal }
        }
        "sphere" => {
            let (_, center, radius): (String, [f64; 3], f64) =
                s.extract().map_err(|_| bad("('sphere', center, radius)"))?;
            Shape::Sphere { center, radius }
        }
        "box" => {
            let (_, lo, hi): (String, [f64; 3], [f64; 3]) =
                s.extract().map_err(|_| bad("('box', lo, hi)"))?;
            Shape::Cuboid { lo, hi }
        }
        "mesh" => {
            let (_, v, f): (String, PyReadonlyArray2<'_, f64>, PyReadonlyArray2<'_, u32>) = s
                .extract()
                .map_err(|_| bad("('mesh', vertices float64 (N, 3), faces uint32 (M, 3))"))?;
            if v.shape()[1] != 3 || f.shape()[1] != 3 {
                return Err(bad("vertices (N, 3) and faces (M, 3)"));
            }
            let (v, f) = (
                v.as_slice().map_err(|_| bad("C-contiguous vertices"))?,
                f.as_slice().map_err(|_| bad("C-contiguous faces"))?,
            );
            let vertices = v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            let faces = f.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            Shape::Mesh(Mesh::new(vertices, faces).map_err(to_pyerr)?)
        }
        other => return Err(bad(&format!("plane, sphere, box or mesh, not {other:?}"))),
    })
}

/// A scene: `(medium, [(shape, (bsdf, parameter), inside medium or None)],
/// method)`, the BSDF `diffuse` (albedo), `mirror` (reflectance) or
/// `dielectric` (roughness), the method `rk4`, `euler` or `snell`.
fn scene(sc: &Bound<'_, PyAny>) -> PyResult<Scene> {
    let (m, surfaces, method): (Bound<'_, PyAny>, Vec<Bound<'_, PyAny>>, String) = sc
        .extract()
        .map_err(|_| PyValueError::new_err("scene: expected (medium, surfaces, method)"))?;
    let surfaces = surfaces
        .iter()
        .map(|s| {
            let (sh, (kind, p), inside): (
                Bound<'_, PyAny>,
                (String, f64),
                Option<Bound<'_, PyAny>>,
            ) = s.extract().map_err(|_| {
                PyValueError::new_err("surface: expected (shape, (bsdf, parameter), inside)")
            })?;
            let bsdf = match kind.as_str() {
                "diffuse" => Bsdf::Diffuse { albedo: p },
                "mirror" => Bsdf::Mirror { reflectance: p },
                "dielectric" => Bsdf::Dielectric { roughness: p },
                other => {
                    return Err(PyValueError::new_err(format!(
                        "bsdf: expected diffuse, mirror or dielectric, got {other:?}"
                    )))
                }
            };
            Ok(Surface {
                shape: shape(&sh)?,
                bsdf,
                inside: inside.map(|m| medium(&m)).transpose()?,
            })
        })
        .collect::<PyResult<Vec<_>>>()?;
    let mut sc = Scene::new(medium(&m)?, surfaces).map_err(to_pyerr)?;
    sc.method = method_of(&method)?;
    Ok(sc)
}

type PhotonArrays<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<u32>>,
    Bound<'py, PyArray1<i32>>,
    Bound<'py, PyArray1<i32>>,
);

/// A light as the Python layer passes it: `("point", position, power)`,
/// `("beam", origin, direction, power)`, `("spot", position, direction,
/// angle, power)`, `("area", center, normal, radius, power)` or
/// `("parallel", center, direction, radius, power)` (angles in radians).
fn light_of(light: &Bound<'_, PyAny>) -> PyResult<Light> {
    let bad = || {
        PyValueError::new_err(
            "light: expected ('point', position, power), ('beam', origin, direction, power), \
             ('spot', position, direction, angle, power), ('area', center, normal, radius, \
             power), ('parallel', center, direction, radius, power) or ('glow',)",
        )
    };
    let kind: String = light
        .get_item(0)
        .and_then(|k| k.extract())
        .map_err(|_| bad())?;
    if kind == "glow" {
        return Ok(Light::Glow);
    }
    type Five = (String, [f64; 3], [f64; 3], f64, f64);
    Ok(match kind.as_str() {
        "point" => {
            let (_, position, power): (String, [f64; 3], f64) =
                light.extract().map_err(|_| bad())?;
            Light::Point { position, power }
        }
        "beam" => {
            let (_, origin, direction, power): (String, [f64; 3], [f64; 3], f64) =
                light.extract().map_err(|_| bad())?;
            Light::Beam {
                origin,
                direction,
                power,
            }
        }
        "spot" | "area" | "parallel" => {
            let (_, a, b, c, power): Five = light.extract().map_err(|_| bad())?;
            match kind.as_str() {
                "spot" => Light::Spot {
                    position: a,
                    direction: b,
                    angle: c,
                    power,
                },
                "area" => Light::Area {
                    center: a,
                    normal: b,
                    radius: c,
                    power,
                },
                _ => Light::Directional {
                    center: a,
                    direction: b,
                    radius: c,
                    power,
                },
            }
        }
        _ => return Err(bad()),
    })
}

/// Trace photons: `(positions (N, 3), directions (N, 3), flux (N,), optical
/// path lengths (N,), bounces (N,), media (N,), surfaces (N,))` (the medium
/// code, or −1 on a surface; the surface, or −1 in a medium); `light` as
/// for [`light_of`], `scene` as for [`scene`].
#[pyfunction]
#[pyo3(signature = (scene_parts, light, photons, step, max_bounces, seed, threads=None,
                    majorant="auto"))]
#[allow(clippy::too_many_arguments)]
pub fn rrte_photons<'py>(
    py: Python<'py>,
    scene_parts: &Bound<'py, PyAny>,
    light: &Bound<'py, PyAny>,
    photons: usize,
    step: f64,
    max_bounces: u32,
    seed: u64,
    threads: Option<usize>,
    majorant: &str,
) -> PyResult<PhotonArrays<'py>> {
    let sc = scene(scene_parts)?;
    let light = light_of(light)?;
    let majorant = match majorant {
        "auto" => Majorant::Auto,
        "global" => Majorant::Global,
        "grid" => Majorant::Grid,
        other => {
            return Err(PyValueError::new_err(format!(
                "majorant: expected auto, global or grid, got {other:?}"
            )))
        }
    };
    let opts = PhotonOptions {
        photons,
        step,
        max_bounces,
        seed,
        majorant,
    };
    let pool = make_pool(threads)?;
    let map = run_kernel(py, pool.as_ref(), |c| trace_photons(&sc, &light, &opts, c))?;
    let n = map.len();
    let pos: Vec<f64> = map.iter().flat_map(|p| p.position).collect();
    let dir: Vec<f64> = map.iter().flat_map(|p| p.direction).collect();
    let (media, surfaces): (Vec<i32>, Vec<i32>) = map
        .iter()
        .map(|p| match p.site {
            Site::Medium(c) => (c as i32, -1),
            Site::Surface(k) => (-1, k as i32),
        })
        .unzip();
    Ok((
        PyArray1::from_vec(py, pos).reshape([n, 3])?,
        PyArray1::from_vec(py, dir).reshape([n, 3])?,
        PyArray1::from_vec(py, map.iter().map(|p| p.flux).collect()),
        PyArray1::from_vec(py, map.iter().map(|p| p.optical).collect()),
        PyArray1::from_vec(py, map.iter().map(|p| p.bounce).collect()),
        PyArray1::from_vec(py, media),
        PyArray1::from_vec(py, surfaces),
    ))
}

/// Gather an image from photons (`positions`, `directions` `(N, 3)`,
/// `flux (N,)`) with curved view rays: float32 `(height, width)`.
#[pyfunction]
#[pyo3(signature = (scene_parts, positions, directions, flux, optical, media, surfaces,
                    camera, size, radius, step, length, basic, symmetric_btdf, max_depth,
                    times=None, emission=None, threads=None))]
#[allow(clippy::too_many_arguments)]
pub fn rrte_render<'py>(
    py: Python<'py>,
    scene_parts: &Bound<'py, PyAny>,
    positions: PyReadonlyArray2<'py, f64>,
    directions: PyReadonlyArray2<'py, f64>,
    flux: PyReadonlyArray1<'py, f64>,
    optical: PyReadonlyArray1<'py, f64>,
    media: PyReadonlyArray1<'py, i32>,
    surfaces: PyReadonlyArray1<'py, i32>,
    camera: ([f64; 3], [f64; 3], [f64; 3], f64),
    size: (usize, usize),
    radius: f64,
    step: f64,
    length: f64,
    basic: bool,
    symmetric_btdf: bool,
    max_depth: u32,
    times: Option<Vec<f64>>,
    emission: Option<(String, f64, f64)>,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let sc = scene(scene_parts)?;
    let n = flux.len();
    if positions.shape() != [n, 3]
        || directions.shape() != [n, 3]
        || optical.len() != n
        || media.len() != n
        || surfaces.len() != n
    {
        return Err(PyValueError::new_err(format!(
            "positions/directions: expected shape ({n}, 3) like flux, got {:?} and {:?}",
            positions.shape(),
            directions.shape()
        )));
    }
    let err = |a: &str| PyValueError::new_err(format!("{a}: expected a C-contiguous array"));
    let (p, d, f, o) = (
        positions.as_slice().map_err(|_| err("positions"))?,
        directions.as_slice().map_err(|_| err("directions"))?,
        flux.as_slice().map_err(|_| err("flux"))?,
        optical.as_slice().map_err(|_| err("optical"))?,
    );
    let (md, sf) = (
        media.as_slice().map_err(|_| err("media"))?,
        surfaces.as_slice().map_err(|_| err("surfaces"))?,
    );
    let photons: Vec<Photon> = (0..n)
        .map(|i| Photon {
            position: [p[3 * i], p[3 * i + 1], p[3 * i + 2]],
            direction: [d[3 * i], d[3 * i + 1], d[3 * i + 2]],
            flux: f[i],
            optical: o[i],
            bounce: 0,
            site: if sf[i] >= 0 {
                Site::Surface(sf[i] as u32)
            } else {
                Site::Medium(md[i].max(0) as u32)
            },
        })
        .collect();
    let (eye, target, up, fov) = camera;
    let cam = Pinhole {
        eye,
        target,
        up,
        fov,
    };
    let emission = match emission.as_ref().map(|(k, a, b)| (k.as_str(), *a, *b)) {
        None | Some(("constant", _, _)) => Emission::Constant,
        Some(("pulse", start, duration)) => Emission::Pulse { start, duration },
        Some(("step", start, _)) => Emission::Step { start },
        Some((k, _, _)) => {
            return Err(PyValueError::new_err(format!(
                "emission: expected constant, pulse or step, got {k:?}"
            )))
        }
    };
    let transient = times.is_some();
    let gather = Gather {
        width: size.0,
        height: size.1,
        radius,
        step,
        length,
        basic,
        times: times.unwrap_or_default(),
        emission,
        symmetric_btdf,
        max_depth,
    };
    let frames = gather.times.len();
    let pool = make_pool(threads)?;
    let img = run_kernel(py, pool.as_ref(), |c| {
        rrte::render(&sc, &photons, &cam, &gather, c)
    })?;
    let shape = if transient {
        vec![frames, size.1, size.0]
    } else {
        vec![size.1, size.0]
    };
    PyArray1::from_vec(py, img).reshape(shape)
}
