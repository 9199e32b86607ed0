//! A grid of local majorants of `σt` over a medium's box, for delta
//! tracking: where the medium is thin, tentative collisions come at its
//! local bound instead of the global one, so far fewer of them are null.

use super::index::{Sampled, P3};
use super::photons::{Coefficient, Majorant, Medium};

/// Cells per axis of the majorant grid (at most).
const CELLS: usize = 16;
/// A grid step's cost in tentative collisions.
const STEP_COST: f64 = 2.0;

/// The largest `σt` over coarse cells of a box; beyond the box, the
/// largest anywhere.
#[derive(Debug, Clone)]
pub struct MajorantGrid {
    lo: P3,
    cell: P3,
    dims: [usize; 3],
    values: Vec<f64>,
    /// The largest value (the global majorant).
    pub max: f64,
    /// Whether one global rate is used: constant coefficients, or cells whose
    /// bounds are close enough to the global one that stepping them would
    /// cost more than the null collisions it saves.
    pub uniform: bool,
}

/// A majorant grid with the global-or-local choice made.
#[derive(Debug, Clone, Copy)]
pub struct MajorantView<'a> {
    grid: &'a MajorantGrid,
    pub uniform: bool,
}

impl MajorantView<'_> {
    pub fn cell_size(&self) -> f64 {
        self.grid.cell_size()
    }

    /// A bound of `σt` over the ball of radius `r` about `x`.
    pub fn around(&self, x: P3, r: f64) -> f64 {
        if self.uniform {
            self.grid.max
        } else {
            self.grid.around_cells(x, r)
        }
    }

    /// For a straight ray from `x` along the unit `d`: a bound of `σt` and
    /// how far it holds (to the cell's exit; for ever with one bound).
    pub fn along(&self, x: P3, d: P3) -> (f64, f64) {
        if self.uniform {
            (self.grid.max, f64::INFINITY)
        } else {
            self.grid.along_cells(x, d)
        }
    }
}

/// The largest value of a coefficient's interpolant over the box `[a, b]`.
fn max_over(c: &Coefficient, a: P3, b: P3) -> f64 {
    match c {
        Coefficient::Constant(v) => *v,
        Coefficient::Grid(g) => grid_max(g, a, b),
    }
}

/// The largest sample whose trilinear support meets `[a, b]`, and the value
/// beyond the samples where the box reaches past them.
fn grid_max(g: &Sampled, a: P3, b: P3) -> f64 {
    let mut lo = [0usize; 3];
    let mut hi = [0usize; 3];
    let mut beyond = false;
    for k in 0..3 {
        let n = g.dims[k];
        let (ua, ub) = (
            (a[k] - g.origin[k]) / g.spacing[k],
            (b[k] - g.origin[k]) / g.spacing[k],
        );
        beyond |= ua < 0.0 || ub > (n - 1) as f64;
        if ub < 0.0 || ua > (n - 1) as f64 {
            return g.outside.unwrap_or(0.0); // (a coefficient's beyond: 0)
        }
        lo[k] = ua.floor().max(0.0) as usize;
        hi[k] = (ub.ceil().max(0.0) as usize).min(n - 1);
    }
    let mut m: f64 = if beyond {
        g.outside.unwrap_or(0.0)
    } else {
        0.0
    };
    let [nx, ny, _] = g.dims;
    for z in lo[2]..=hi[2] {
        for y in lo[1]..=hi[1] {
            let row = (z * ny + y) * nx;
            for v in &g.values[row + lo[0]..=row + hi[0]] {
                m = m.max(*v);
            }
        }
    }
    m
}

impl MajorantGrid {
    pub fn new(m: &Medium) -> Self {
        let (lo, hi) = m.bounds;
        let uniform = matches!(
            (&m.sigma_a, &m.sigma_s),
            (Coefficient::Constant(_), Coefficient::Constant(_))
        );
        let dims = if uniform { [1; 3] } else { [CELLS; 3] };
        let cell = [0, 1, 2].map(|k| (hi[k] - lo[k]) / dims[k] as f64);
        let mut values = Vec::with_capacity(dims.iter().product());
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let i = [x, y, z];
                    let a = [0, 1, 2].map(|k| lo[k] + i[k] as f64 * cell[k]);
                    let b = [0, 1, 2].map(|k| a[k] + cell[k]);
                    values.push(max_over(&m.sigma_a, a, b) + max_over(&m.sigma_s, a, b));
                }
            }
        }
        let max = m.sigma_a.max() + m.sigma_s.max();
        // Per unit length the grid pays a step per cell crossed (about 1.5
        // per cell side) and its tentative collisions, the global bound
        // `max` tentative collisions; a step costs about two of those
        // (measured: benchmarks/RESULTS.md). The cheaper one is used.
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let side = cell.iter().copied().fold(f64::INFINITY, f64::min);
        let uniform = uniform || max < STEP_COST * (1.5 / side + mean);
        MajorantGrid {
            lo,
            cell,
            dims,
            values,
            max,
            uniform,
        }
    }

    /// This grid as `choice` asks: `Global` or `Grid` override the choice
    /// made for the medium (a grid of constant coefficients stays global).
    pub fn forced(&self, choice: Majorant) -> MajorantView<'_> {
        let uniform = match choice {
            Majorant::Auto => self.uniform,
            Majorant::Global => true,
            Majorant::Grid => self.dims == [1; 3],
        };
        MajorantView {
            grid: self,
            uniform,
        }
    }

    /// The smallest cell side: steps of half of it meet at most two cells
    /// per axis.
    pub fn cell_size(&self) -> f64 {
        self.cell.iter().copied().fold(f64::INFINITY, f64::min)
    }

    /// For a straight ray from `x` along the unit `d`: the bound of the
    /// cell it is in and the distance to that cell's exit (a 3D-DDA step).
    fn along_cells(&self, x: P3, d: P3) -> (f64, f64) {
        let mut t_exit = f64::INFINITY;
        let mut c = [0usize; 3];
        for k in 0..3 {
            // The cell ahead where x lies on a boundary.
            let u = (x[k] - self.lo[k]) / self.cell[k] + 1e-9 * d[k].signum();
            if u < 0.0 || u >= self.dims[k] as f64 {
                return (self.max, f64::INFINITY);
            }
            c[k] = u as usize;
            if d[k] != 0.0 {
                let wall = self.lo[k] + (c[k] + usize::from(d[k] > 0.0)) as f64 * self.cell[k];
                t_exit = t_exit.min((wall - x[k]) / d[k]);
            }
        }
        let v = self.values[(c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]];
        (v, t_exit.max(0.0))
    }

    /// A bound of `σt` over the ball of radius `r` about `x`.
    fn around_cells(&self, x: P3, r: f64) -> f64 {
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        for k in 0..3 {
            let (a, b) = (
                ((x[k] - r - self.lo[k]) / self.cell[k]).floor(),
                ((x[k] + r - self.lo[k]) / self.cell[k]).floor(),
            );
            if a < 0.0 || b >= self.dims[k] as f64 {
                return self.max; // (reaching out of the box)
            }
            (lo[k], hi[k]) = (a as usize, b as usize);
        }
        let mut m: f64 = 0.0;
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                let row = (z * self.dims[1] + y) * self.dims[0];
                for v in &self.values[row + lo[0]..=row + hi[0]] {
                    m = m.max(*v);
                }
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::illum::phase::Phase;
    use crate::rrte::IndexField;

    #[test]
    fn the_grid_is_chosen_where_it_saves_tentative_collisions() {
        let cloud = |peak: f64| {
            let n = 17;
            let values: Vec<f64> = (0..n * n * n)
                .map(|i| {
                    let c = [i % n, i / n % n, i / (n * n)].map(|v| v as f64 / 4.0 - 2.0);
                    peak * (-(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) / 0.05).exp() + 0.02
                })
                .collect();
            let g = Sampled::coefficient([n; 3], values, [-2.0; 3], [0.25; 3], "s").unwrap();
            MajorantGrid::new(&Medium {
                index: IndexField::Constant(1.0),
                sigma_a: Coefficient::Constant(0.0),
                sigma_s: Coefficient::Grid(g),
                phase: Phase::HenyeyGreenstein(0.0),
                anisotropy: None,
                emission: Coefficient::Constant(0.0),
                bounds: ([-2.0; 3], [2.0; 3]),
                outside: 1.0,
            })
        };
        assert!(!cloud(40.0).uniform); // a dense, small cloud: the grid
        assert!(cloud(2.0).uniform); // a faint one: the global bound
    }

    #[test]
    fn local_majorants_bound_sigma_t_and_are_tight_where_the_medium_is_thin() {
        // σs = x² on [0, 4] (a grid), σa = 0.1.
        let n = 41;
        let values: Vec<f64> = (0..n * 2 * 2)
            .map(|i| (0.1 * (i % n) as f64).powi(2))
            .collect();
        let g =
            Sampled::coefficient([n, 2, 2], values, [0.0, 0.0, 0.0], [0.1, 1.0, 1.0], "s").unwrap();
        let m = Medium {
            index: IndexField::Constant(1.0),
            sigma_a: Coefficient::Constant(0.1),
            sigma_s: Coefficient::Grid(g),
            phase: Phase::HenyeyGreenstein(0.0),
            anisotropy: None,
            emission: Coefficient::Constant(0.0),
            bounds: ([0.0; 3], [4.0, 1.0, 1.0]),
            outside: 1.0,
        };
        let mg = MajorantGrid::new(&m);
        assert!((mg.max - 16.1).abs() < 1e-12);
        // (x² up to 16 is not steep enough to choose the grid itself.)
        let mg = mg.forced(Majorant::Grid);
        let mut rng = crate::rng::Stream::new(1, 1);
        for _ in 0..5000 {
            let x = [
                4.0 * rng.next_f32() as f64,
                rng.next_f32() as f64,
                rng.next_f32() as f64,
            ];
            let r = 0.1;
            let bound = mg.around(x, r);
            for dx in [-r, -0.5 * r, 0.0, 0.5 * r, r] {
                let p = [(x[0] + dx).clamp(0.0, 4.0), x[1], x[2]];
                let st = m.sigma_a.at(p) + m.sigma_s.at(p);
                assert!(st <= bound + 1e-12, "{p:?}: {st} > {bound}");
            }
        }
        // Near x = 0 the bound is near σt there, far below the global 16.1.
        assert!(mg.around([0.1, 0.5, 0.5], 0.05) < 0.5);
    }
}
