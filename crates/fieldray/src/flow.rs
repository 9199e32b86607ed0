//! The hot loops of the 2-D flow simulation (thesis Section 8.7; the
//! simulation itself is `fieldray.flow`): semi-Lagrangian advection of a
//! staggered (MAC) velocity field and of points through it, with the same
//! arithmetic, in the same order, as the NumPy reference in
//! `tests/test_flow.py`.
//!
//! Layout: `u` on the vertical faces, `ny × (nx + 1)`, `u[j][i]` at
//! `x = i·h, y = (j + ½)·h`; `v` on the horizontal faces, `(ny + 1) × nx`.

use rayon::prelude::*;

/// A row-major 2-D array of samples `f[j][i]` at integer `(i, j)`.
#[derive(Clone, Copy)]
pub struct Samples<'a> {
    pub data: &'a [f64],
    pub ny: usize,
    pub nx: usize,
}

impl<'a> Samples<'a> {
    /// `None` when `data` is not `ny × nx` or either side is zero.
    pub fn new(data: &'a [f64], ny: usize, nx: usize) -> Option<Self> {
        (ny > 0 && nx > 0 && data.len() == ny * nx).then_some(Self { data, ny, nx })
    }

    /// Bilinear at fractional `(x, y)` (clamped to the array).
    #[inline]
    pub fn bilinear(&self, x: f64, y: f64) -> f64 {
        let (nx, ny) = (self.nx, self.ny);
        let x = x.clamp(0.0, (nx - 1) as f64);
        let y = y.clamp(0.0, (ny - 1) as f64);
        let i0 = if nx > 1 { (x as usize).min(nx - 2) } else { 0 };
        let j0 = if ny > 1 { (y as usize).min(ny - 2) } else { 0 };
        let (fx, fy) = (x - i0 as f64, y - j0 as f64);
        let (i1, j1) = ((i0 + 1).min(nx - 1), (j0 + 1).min(ny - 1));
        let f = |j: usize, i: usize| self.data[j * nx + i];
        (f(j0, i0) * (1.0 - fx) + f(j0, i1) * fx) * (1.0 - fy)
            + (f(j1, i0) * (1.0 - fx) + f(j1, i1) * fx) * fy
    }
}

/// The velocity of the MAC field `(u, v)` at world position `(x, y)`.
#[inline]
pub fn velocity(u: &Samples, v: &Samples, x: f64, y: f64, h: f64) -> (f64, f64) {
    (
        u.bilinear(x / h, y / h - 0.5),
        v.bilinear(x / h - 0.5, y / h),
    )
}

/// One semi-Lagrangian step of `f` (a face array of the field `(u, v)`,
/// whose samples sit at `((i + ox)·h, (j + oy)·h)`): each sample takes the
/// value of `f` at the point an RK2 (midpoint) back-trace of `dt` through
/// `(u, v)` reaches. `out` has `f`'s shape.
pub fn advect(
    u: &Samples,
    v: &Samples,
    f: &Samples,
    offset: (f64, f64),
    h: f64,
    dt: f64,
    out: &mut [f64],
) {
    let (ox, oy) = offset;
    let half = 0.5 * dt;
    out.par_chunks_mut(f.nx).enumerate().for_each(|(j, row)| {
        let y = (j as f64 + oy) * h;
        for (i, o) in row.iter_mut().enumerate() {
            let x = (i as f64 + ox) * h;
            let (ax, ay) = velocity(u, v, x, y, h);
            let (mx, my) = (x - half * ax, y - half * ay);
            let (bx, by) = velocity(u, v, mx, my, h);
            *o = f.bilinear((x - dt * bx) / h - ox, (y - dt * by) / h - oy);
        }
    });
}

/// One RK2 (midpoint) step of points `[x0, y0, x1, y1, ...]` through `(u, v)`
/// (negative `dt`: backwards), in place.
pub fn advect_points(points: &mut [f64], u: &Samples, v: &Samples, dt: f64, h: f64) {
    let half = 0.5 * dt;
    points.par_chunks_mut(2).for_each(|p| {
        let (x, y) = (p[0], p[1]);
        let (ux, uy) = velocity(u, v, x, y, h);
        let (mx, my) = (x + half * ux, y + half * uy);
        let (wx, wy) = velocity(u, v, mx, my, h);
        p[0] = x + dt * wx;
        p[1] = y + dt * wy;
    });
}

/// Where a MAC grid's walls are: per `u` face (`ny × (nx + 1)`) whether it
/// moves (free or inflow) and whether it lies inside a wall (both sides
/// solid), the same per `v` face (`(ny + 1) × nx`), and per cell whether it
/// is an outlet (AIR).
pub struct Walls<'a> {
    pub ny: usize,
    pub nx: usize,
    pub u_moves: &'a [bool],
    pub u_inside: &'a [bool],
    pub v_moves: &'a [bool],
    pub v_inside: &'a [bool],
    pub air: &'a [bool],
}

impl Walls<'_> {
    /// Whether every mask has its grid's size.
    pub fn fits(&self) -> bool {
        let (ny, nx) = (self.ny, self.nx);
        let (nu, nv) = (ny * (nx + 1), (ny + 1) * nx);
        self.u_moves.len() == nu
            && self.u_inside.len() == nu
            && self.v_moves.len() == nv
            && self.v_inside.len() == nv
            && self.air.len() == ny * nx
    }
}

/// The mirror ghosts of one face array (`rows × cols`): a face inside a wall
/// takes minus the mean of its moving neighbours along the rows (`u`) or
/// the columns (`v`) — across the wall's tangent — so the interpolated
/// velocity vanishes on the wall. Reads `f`, writes `out` (a copy of `f`).
fn mirror(
    f: &[f64],
    moves: &[bool],
    inside: &[bool],
    (rows, cols): (usize, usize),
    along_rows: bool,
    out: &mut [f64],
) {
    out.par_chunks_mut(cols).enumerate().for_each(|(j, row)| {
        for (i, o) in row.iter_mut().enumerate() {
            let k = j * cols + i;
            if !inside[k] {
                continue;
            }
            // The neighbours before and after (np.roll by +1 and -1 in the
            // reference, without wrapping).
            let (before, after) = if along_rows {
                ((j > 0).then(|| k - cols), (j + 1 < rows).then(|| k + cols))
            } else {
                ((i > 0).then(|| k - 1), (i + 1 < cols).then(|| k + 1))
            };
            let take = |n: Option<usize>| match n {
                Some(n) if moves[n] => (f[n], 1.0),
                _ => (0.0, 0.0),
            };
            let ((a, ca), (b, cb)) = (take(before), take(after));
            let count: f64 = ca + cb;
            if count > 0.0 {
                *o = -(a + b) / count.max(1.0);
            }
        }
    });
}

/// The velocity with ghost values for interpolation (no-slip mirrors inside
/// walls, outlet faces copying their inner neighbour): `u`, `v` into `ug`,
/// `vg`.
pub fn ghost(w: &Walls, u: &[f64], v: &[f64], ug: &mut [f64], vg: &mut [f64]) {
    let (ny, nx) = (w.ny, w.nx);
    ug.copy_from_slice(u);
    vg.copy_from_slice(v);
    mirror(u, w.u_moves, w.u_inside, (ny, nx + 1), true, ug);
    mirror(v, w.v_moves, w.v_inside, (ny + 1, nx), false, vg);
    // Outflow: the faces beyond an outlet copy the face on their inner side.
    for i in 0..nx {
        if w.air[(ny - 1) * nx + i] {
            vg[ny * nx + i] = vg[(ny - 1) * nx + i];
        }
        if w.air[i] {
            vg[i] = vg[nx + i];
        }
    }
    let cu = nx + 1;
    for j in 0..ny {
        if w.air[j * nx + nx - 1] {
            ug[j * cu + nx] = ug[j * cu + nx - 1];
        }
        if w.air[j * nx] {
            ug[j * cu] = ug[j * cu + 1];
        }
    }
}

/// `f += scale · ∇²g` over a `rows × cols` array, `g` extended by its edge
/// values (the five-point Laplacian, summed in the reference's order).
fn add_laplacian(f: &mut [f64], g: &[f64], rows: usize, cols: usize, scale: f64) {
    f.par_chunks_mut(cols).enumerate().for_each(|(j, row)| {
        let (jm, jp) = (j.saturating_sub(1), (j + 1).min(rows - 1));
        for (i, o) in row.iter_mut().enumerate() {
            let (im, ip) = (i.saturating_sub(1), (i + 1).min(cols - 1));
            let c = g[j * cols + i];
            let lap =
                g[jm * cols + i] + g[jp * cols + i] + g[j * cols + im] + g[j * cols + ip] - 4.0 * c;
            *o += scale * lap;
        }
    });
}

/// Explicit viscosity, `substeps` steps of `k / substeps` (k = ν dt / h²),
/// each on the ghosted field, in place.
pub fn diffuse(w: &Walls, u: &mut [f64], v: &mut [f64], k: f64, substeps: usize) {
    let (ny, nx) = (w.ny, w.nx);
    let mut ug = vec![0.0; u.len()];
    let mut vg = vec![0.0; v.len()];
    let scale = k / substeps as f64;
    for _ in 0..substeps {
        ghost(w, u, v, &mut ug, &mut vg);
        add_laplacian(u, &ug, ny, nx + 1, scale);
        add_laplacian(v, &vg, ny + 1, nx, scale);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_is_exact_on_linear_data_and_clamps() {
        let (ny, nx) = (4, 5);
        let d: Vec<f64> = (0..ny * nx)
            .map(|k| (k % nx) as f64 * 2.0 + (k / nx) as f64)
            .collect();
        let s = Samples::new(&d, ny, nx).unwrap();
        assert!((s.bilinear(1.25, 2.5) - (2.5 + 2.5)).abs() < 1e-12);
        assert_eq!(s.bilinear(-3.0, -1.0), 0.0);
        assert_eq!(s.bilinear(99.0, 99.0), 8.0 + 3.0);
        assert!(Samples::new(&d, 3, 5).is_none());
    }

    #[test]
    fn a_uniform_flow_moves_points_and_fields_by_its_speed() {
        // u = 2 everywhere, v = 0: one step moves by 2 dt in x.
        let (ny, nx, h, dt) = (6, 8, 1.0, 0.5);
        let ud = vec![2.0; ny * (nx + 1)];
        let vd = vec![0.0; (ny + 1) * nx];
        let (u, v) = (
            Samples::new(&ud, ny, nx + 1).unwrap(),
            Samples::new(&vd, ny + 1, nx).unwrap(),
        );
        let mut p = vec![3.0, 2.0];
        advect_points(&mut p, &u, &v, dt, h);
        assert!((p[0] - 4.0).abs() < 1e-12 && (p[1] - 2.0).abs() < 1e-12);
        // A field linear in x is shifted by -2 dt: f(x) = x -> x - 1.
        let fd: Vec<f64> = (0..ny * (nx + 1)).map(|k| (k % (nx + 1)) as f64).collect();
        let f = Samples::new(&fd, ny, nx + 1).unwrap();
        let mut out = vec![0.0; fd.len()];
        advect(&u, &v, &f, (0.0, 0.5), h, dt, &mut out);
        for j in 0..ny {
            for i in 2..nx {
                assert!((out[j * (nx + 1) + i] - (i as f64 - 1.0)).abs() < 1e-12);
            }
        }
    }
}
