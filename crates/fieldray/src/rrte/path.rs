//! Curved light paths: the ray equation of geometric optics,
//! `d/ds (n dx/ds) = ∇n` (thesis Eq. 3.14), integrated in arc length with
//! `v = n dx/ds`, so that `dx/ds = v / n` and `dv/ds = ∇n`; the optical path
//! length `∫ n ds` (the time of flight times `c`) rides along.
//!
//! Three ways, as the thesis compares them (Figs. 3.8 and 3.9): the
//! fourth-order Runge–Kutta method (the default), Euler's method, and the
//! piecewise-constant approximation that refracts by Snell's law between
//! consecutive straight steps. RK4 may control its step: each step is done
//! once whole and once as two halves, and the step shrinks or grows so that
//! their difference stays below a tolerance.

use super::index::{add, dot, norm, scale, sub, IndexField, P3};
use crate::cancel::Cancel;
use crate::{ensure_value, Result};

/// How a path is integrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Rk4,
    Euler,
    /// Straight steps, refracted by Snell's law at the index change between
    /// their ends (normal along `∇n`), totally reflected where it must.
    Snell,
}

/// What to trace: the step (world units, the first one when `tolerance`
/// is given), the arc length, and the step control.
#[derive(Debug, Clone, Copy)]
pub struct Trace {
    pub method: Method,
    pub step: f64,
    pub length: f64,
    /// RK4 only: the largest position error per step (world units).
    pub tolerance: Option<f64>,
    pub max_nodes: usize,
}

/// A traced path: its nodes in order.
#[derive(Debug, Clone, Default)]
pub struct Path {
    pub points: Vec<P3>,
    /// Unit tangents `dx/ds`.
    pub directions: Vec<P3>,
    /// Arc length from the start.
    pub s: Vec<f64>,
    /// Optical path length `∫ n ds` from the start (time of flight × c).
    pub optical: Vec<f64>,
}

/// The integrator's state: position, `v = n dx/ds`, optical length.
#[derive(Debug, Clone, Copy)]
struct State {
    x: P3,
    v: P3,
    opl: f64,
}

/// `(dx/ds, dv/ds, d opl/ds)` at `x` for `v`.
#[inline]
fn rate(f: &IndexField, x: P3, v: P3) -> (P3, P3, f64) {
    let (n, g) = f.eval(x);
    (scale(v, 1.0 / n), g, n)
}

fn rk4(f: &IndexField, s: State, h: f64) -> State {
    let k1 = rate(f, s.x, s.v);
    let at = |k: &(P3, P3, f64), c: f64| (add(s.x, scale(k.0, c * h)), add(s.v, scale(k.1, c * h)));
    let (x2, v2) = at(&k1, 0.5);
    let k2 = rate(f, x2, v2);
    let (x3, v3) = at(&k2, 0.5);
    let k3 = rate(f, x3, v3);
    let (x4, v4) = at(&k3, 1.0);
    let k4 = rate(f, x4, v4);
    let comb = |a: P3, b: P3, c: P3, d: P3| {
        let mut o = [0.0; 3];
        for i in 0..3 {
            o[i] = (a[i] + 2.0 * b[i] + 2.0 * c[i] + d[i]) * h / 6.0;
        }
        o
    };
    State {
        x: add(s.x, comb(k1.0, k2.0, k3.0, k4.0)),
        v: add(s.v, comb(k1.1, k2.1, k3.1, k4.1)),
        opl: s.opl + (k1.2 + 2.0 * k2.2 + 2.0 * k3.2 + k4.2) * h / 6.0,
    }
}

/// One step of length `h` by `method` from `x` with `v = n dx/ds` and
/// optical length `opl` (the photon tracer's and the view rays' step).
#[inline]
pub(crate) fn step(
    method: Method,
    f: &IndexField,
    x: P3,
    v: P3,
    opl: f64,
    h: f64,
) -> (P3, P3, f64) {
    let st = State { x, v, opl };
    let s = match method {
        Method::Rk4 => rk4(f, st, h),
        Method::Euler => euler(f, st, h),
        Method::Snell => snell(f, st, h),
    };
    (s.x, s.v, s.opl)
}

fn euler(f: &IndexField, s: State, h: f64) -> State {
    let (dx, dv, dn) = rate(f, s.x, s.v);
    State {
        x: add(s.x, scale(dx, h)),
        v: add(s.v, scale(dv, h)),
        opl: s.opl + dn * h,
    }
}

/// Snell's law between `n1` and `n2` across the plane of normal `normal`
/// for the unit direction `d`: the refracted (or totally reflected) unit
/// direction.
pub fn refract(d: P3, normal: P3, n1: f64, n2: f64) -> P3 {
    let len = norm(normal);
    if len == 0.0 || n1 == n2 {
        return d;
    }
    let mut nn = scale(normal, 1.0 / len);
    let mut cos_i = -dot(nn, d);
    if cos_i < 0.0 {
        nn = scale(nn, -1.0);
        cos_i = -cos_i;
    }
    let eta = n1 / n2;
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    if k < 0.0 {
        return add(d, scale(nn, 2.0 * cos_i)); // total internal reflection
    }
    let t = add(scale(d, eta), scale(nn, eta * cos_i - k.sqrt()));
    scale(t, 1.0 / norm(t))
}

fn snell(f: &IndexField, s: State, h: f64) -> State {
    let (n1, _) = f.eval(s.x);
    let d = scale(s.v, 1.0 / norm(s.v));
    let x = add(s.x, scale(d, h));
    let (n2, _) = f.eval(x);
    let (_, g) = f.eval(add(s.x, scale(d, 0.5 * h)));
    let d2 = refract(d, g, n1, n2);
    State {
        x,
        v: scale(d2, n2),
        opl: s.opl + 0.5 * (n1 + n2) * h,
    }
}

/// Trace the path from `origin` in direction `direction` (any length).
pub fn trace(
    f: &IndexField,
    origin: P3,
    direction: P3,
    t: &Trace,
    cancel: &Cancel,
) -> Result<Path> {
    f.validate()?;
    ensure_value!(
        origin.iter().all(|v| v.is_finite()),
        "origin",
        "a finite point",
        format!("{origin:?}")
    );
    let len = norm(direction);
    ensure_value!(
        len.is_finite() && len > 0.0,
        "direction",
        "a finite, non-zero direction",
        format!("{direction:?}")
    );
    ensure_value!(
        t.step.is_finite() && t.step > 0.0,
        "step",
        "a positive step",
        t.step
    );
    ensure_value!(
        t.length.is_finite() && t.length >= 0.0,
        "length",
        "a non-negative arc length",
        t.length
    );
    if let Some(tol) = t.tolerance {
        ensure_value!(
            tol.is_finite() && tol > 0.0 && t.method == Method::Rk4,
            "tolerance",
            "a positive position error per step, with method rk4",
            tol
        );
    }
    ensure_value!(
        t.max_nodes >= 2,
        "max_nodes",
        "at least 2 nodes",
        t.max_nodes
    );
    let (n0, _) = f.eval(origin);
    let mut st = State {
        x: origin,
        v: scale(direction, n0 / len),
        opl: 0.0,
    };
    let mut path = Path::default();
    let mut s = 0.0;
    let push = |path: &mut Path, st: &State, s: f64| {
        path.points.push(st.x);
        path.directions.push(scale(st.v, 1.0 / norm(st.v)));
        path.s.push(s);
        path.optical.push(st.opl);
    };
    push(&mut path, &st, s);
    let mut h = t.step;
    while s < t.length && path.points.len() < t.max_nodes {
        if path.points.len() % 1024 == 0 {
            cancel.check()?;
        }
        let step = h.min(t.length - s);
        let next = match (t.method, t.tolerance) {
            (Method::Rk4, Some(tol)) => {
                let whole = rk4(f, st, step);
                let half = rk4(f, rk4(f, st, 0.5 * step), 0.5 * step);
                let err = norm(sub(whole.x, half.x));
                let grow = if err > 0.0 {
                    0.9 * (tol / err).powf(0.2)
                } else {
                    2.0
                };
                if err > tol && step > 1e-12 * t.length.max(1.0) {
                    h = step * grow.max(0.2);
                    continue;
                }
                h = step * grow.clamp(0.2, 2.0);
                half
            }
            (Method::Rk4, None) => rk4(f, st, step),
            (Method::Euler, _) => euler(f, st, step),
            (Method::Snell, _) => snell(f, st, step),
        };
        ensure_value!(
            next.x.iter().chain(&next.v).all(|c| c.is_finite()),
            "step",
            "a step small enough for a finite path",
            format!("the path diverged at arc length {s}")
        );
        st = next;
        s += step;
        push(&mut path, &st, s);
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(f: &IndexField, o: P3, d: P3, method: Method, step: f64, length: f64) -> Path {
        let t = Trace {
            method,
            step,
            length,
            tolerance: None,
            max_nodes: 1 << 22,
        };
        trace(f, o, d, &t, &Cancel::new()).unwrap()
    }

    /// The constant-gradient medium's closed form (the thesis validates
    /// against it): in the parameter `σ` with `ds = n dσ`, the index along
    /// the path is `u(σ) = u0 cosh(|g|σ) + (g·v0/|g|) sinh(|g|σ)` and the
    /// position across the gradient moves linearly, `v⊥ σ`.
    fn linear_closed_form(n0: f64, g: P3, v0: P3, sigma: f64) -> P3 {
        let gl = norm(g);
        let gh = scale(g, 1.0 / gl);
        let u = n0 * (gl * sigma).cosh() + dot(g, v0) / gl * (gl * sigma).sinh();
        let along = (u - n0) / gl; // displacement along ĝ
        let v_perp = sub(v0, scale(gh, dot(v0, gh)));
        add(scale(gh, along), scale(v_perp, sigma))
    }

    #[test]
    fn rk4_follows_the_constant_gradient_closed_form_and_euler_and_snell_do_worse() {
        let (n0, g) = (1.4, [0.0, -0.08, 0.02]);
        let f = IndexField::Linear {
            n0,
            gradient: g,
            origin: [0.0; 3],
        };
        let d = [1.0, 0.3, 0.0];
        let err = |m: Method, h: f64| {
            let p = run(&f, [0.0; 3], d, m, h, 6.0);
            // σ of every node: ∫ ds / n along the path, by the trapezoid
            // rule on a fine path, compared at the end point.
            let fine = run(&f, [0.0; 3], d, Method::Rk4, 1e-3, 6.0);
            let mut sigma = 0.0;
            for w in fine.points.windows(2).zip(fine.s.windows(2)) {
                let (pts, ss) = w;
                let na = f.eval(pts[0]).0;
                let nb = f.eval(pts[1]).0;
                sigma += 0.5 * (ss[1] - ss[0]) * (1.0 / na + 1.0 / nb);
            }
            let v0 = scale(d, n0 / norm(d));
            let want = linear_closed_form(n0, g, v0, sigma);
            norm(sub(*p.points.last().unwrap(), want))
        };
        let (rk, eu, sn) = (
            err(Method::Rk4, 0.05),
            err(Method::Euler, 0.05),
            err(Method::Snell, 0.05),
        );
        assert!(rk < 1e-6, "rk4 {rk}");
        assert!(
            eu > 100.0 * rk && sn > 100.0 * rk,
            "euler {eu}, snell {sn}, rk4 {rk}"
        );
        // Euler is first order: half the step, about half the error.
        let eu2 = err(Method::Euler, 0.025);
        assert!(eu2 < 0.6 * eu && eu2 > 0.4 * eu, "{eu} -> {eu2}");
    }

    /// RK4 is fourth order: halving the step cuts the error about 16×
    /// (against a path of a 64th of the step), in a strong gradient and in
    /// the Luneburg lens.
    #[test]
    fn rk4_error_falls_sixteenfold_per_halving_of_the_step() {
        let fields = [
            (
                IndexField::Linear {
                    n0: 1.5,
                    gradient: [0.0, -0.25, 0.1],
                    origin: [0.0; 3],
                },
                [0.0; 3],
            ),
            (
                IndexField::Luneburg {
                    center: [0.0; 3],
                    radius: 1.0,
                },
                [-0.8, 0.35, 0.0],
            ),
        ];
        for (f, o) in &fields {
            let end = |h: f64| {
                *run(f, *o, [1.0, 0.1, 0.0], Method::Rk4, h, 1.6)
                    .points
                    .last()
                    .unwrap()
            };
            let reference = end(0.2 / 64.0);
            let (e1, e2) = (
                norm(sub(end(0.2), reference)),
                norm(sub(end(0.1), reference)),
            );
            let ratio = e1 / e2;
            assert!(
                (12.0..20.0).contains(&ratio),
                "{f:?}: {e1} / {e2} = {ratio}"
            );
        }
    }

    #[test]
    fn the_path_keeps_its_invariants() {
        // |v| = n along the path (|dx/ds| = 1), and the optical length is
        // ∫ n ds: in a constant medium n times the arc length.
        let f = IndexField::FishEye {
            center: [0.0; 3],
            radius: 1.0,
            n0: 2.0,
        };
        let p = run(&f, [0.5, 0.0, 0.0], [0.2, 1.0, 0.3], Method::Rk4, 0.01, 5.0);
        let end = *p.points.last().unwrap();
        assert!((p.s.last().unwrap() - 5.0).abs() < 1e-12);
        let dir = p.directions.last().unwrap();
        assert!((norm(*dir) - 1.0).abs() < 1e-12);
        let _ = end;
        let c = IndexField::Constant(1.33);
        let q = run(&c, [0.0; 3], [0.0, 0.0, 2.0], Method::Rk4, 0.3, 3.0);
        assert!((q.optical.last().unwrap() - 1.33 * 3.0).abs() < 1e-12);
        assert!(norm(sub(*q.points.last().unwrap(), [0.0, 0.0, 3.0])) < 1e-12);
    }

    #[test]
    fn a_luneburg_lens_focuses_parallel_rays_on_its_far_side() {
        let f = IndexField::Luneburg {
            center: [0.0; 3],
            radius: 1.0,
        };
        for y in [0.2, 0.5, 0.8] {
            // From x = −1 (on the sphere) towards +x, an arc length past the
            // focus; the node nearest the focal point (1, 0, 0).
            let p = run(
                &f,
                [-(1.0f64 - y * y).sqrt(), y, 0.0],
                [1.0, 0.0, 0.0],
                Method::Rk4,
                1e-3,
                3.0,
            );
            let best = p
                .points
                .iter()
                .map(|q| norm(sub(*q, [1.0, 0.0, 0.0])))
                .fold(f64::MAX, f64::min);
            assert!(best < 2e-3, "ray at height {y}: {best} from the focus");
        }
    }

    #[test]
    fn maxwells_fish_eye_images_a_point_at_its_inverse() {
        let f = IndexField::FishEye {
            center: [0.0; 3],
            radius: 1.0,
            n0: 2.0,
        };
        let p0 = [0.5, 0.0, 0.0];
        let image = [-2.0, 0.0, 0.0]; // −R² p / |p|²
        for d in [[0.0, 1.0, 0.0], [0.3, 1.0, 0.2], [-0.5, 0.4, -0.7]] {
            let p = run(&f, p0, d, Method::Rk4, 2e-3, 12.0);
            let best = p
                .points
                .iter()
                .map(|q| norm(sub(*q, image)))
                .fold(f64::MAX, f64::min);
            assert!(best < 3e-3, "{d:?}: {best}");
        }
    }

    #[test]
    fn step_control_meets_its_tolerance_with_fewer_nodes() {
        let f = IndexField::Erf {
            center: [0.0; 3],
            r0: 0.5,
            width: 0.05,
            n_in: 1.6,
            n_out: 1.0,
        };
        let (o, d) = ([-1.5, 0.3, 0.0], [1.0, 0.0, 0.0]);
        let reference = run(&f, o, d, Method::Rk4, 1e-4, 3.0);
        let t = Trace {
            method: Method::Rk4,
            step: 0.1,
            length: 3.0,
            tolerance: Some(1e-7),
            max_nodes: 1 << 20,
        };
        let adaptive = trace(&f, o, d, &t, &Cancel::new()).unwrap();
        let e = norm(sub(
            *adaptive.points.last().unwrap(),
            *reference.points.last().unwrap(),
        ));
        assert!(e < 1e-5, "{e}");
        assert!(adaptive.points.len() * 20 < reference.points.len());
        // Bad input: a clear error naming the argument.
        let bad = Trace { step: -1.0, ..t };
        let msg = trace(&f, o, d, &bad, &Cancel::new())
            .unwrap_err()
            .to_string();
        assert!(msg.contains("step"), "{msg}");
    }

    #[test]
    fn snell_refracts_and_reflects() {
        // 30° incidence from glass (1.5) into air: sin t = 1.5 sin 30° = 0.75.
        let (s, c) = (0.5f64, 0.75f64.sqrt());
        let t = refract([s, -c, 0.0], [0.0, 1.0, 0.0], 1.5, 1.0);
        assert!((t[0] - 0.75).abs() < 1e-12 && t[1] < 0.0);
        // 45°: beyond the critical angle (41.8°), reflected.
        let h = 0.5f64.sqrt();
        let r = refract([h, -h, 0.0], [0.0, 1.0, 0.0], 1.5, 1.0);
        assert!((r[0] - h).abs() < 1e-12 && (r[1] - h).abs() < 1e-12);
    }
}
