//! The discretized domain: cell types, spacing, and the per-cell code the
//! matrix-free kernels read instead of an assembled matrix.

use super::Real;
use crate::{ensure_shape, ensure_value, Result};
use rayon::prelude::*;

/// An unknown of the system.
pub const FLUID: i8 = 0;
/// A Neumann wall: no flux through the face it shares with a FLUID cell.
pub const SOLID: i8 = 1;
/// A Dirichlet cell: its value is given (the free surface of a fluid).
pub const AIR: i8 = 2;

/// What lies beyond the faces of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outside {
    /// Walls (homogeneous Neumann).
    Solid,
    /// Zero-valued Dirichlet cells: the textbook Poisson matrix.
    Air,
}

// Code bits: one per neighbour (x-, x+, y-, y+, z-, z+) that is not SOLID,
// so it adds to the diagonal; the top bit marks the cell itself as FLUID.
pub(crate) const FLUID_BIT: u8 = 0x80;
const NEIGHBOURS: [(usize, isize); 6] = [(0, -1), (0, 1), (1, -1), (1, 1), (2, -1), (2, 1)];

/// The type beyond face `dir` (±1) along `axis` of cell `p` of a grid.
#[inline]
fn neighbour_type(
    types: &[i8],
    dims: [usize; 3],
    planar: bool,
    outside: Outside,
    p: [usize; 3],
    axis: usize,
    dir: isize,
) -> i8 {
    let q = p[axis] as isize + dir;
    if q < 0 || q >= dims[axis] as isize {
        return if axis == 2 && planar {
            SOLID
        } else {
            match outside {
                Outside::Solid => SOLID,
                Outside::Air => AIR,
            }
        };
    }
    let mut r = p;
    r[axis] = q as usize;
    types[(r[2] * dims[1] + r[1]) * dims[0] + r[0]]
}

/// A 2D (`nz == 1`) or 3D grid of cell types.
#[derive(Clone, Debug)]
pub struct Domain {
    /// Cells along x, y, z.
    pub dims: [usize; 3],
    /// True when the grid is 2D: no z neighbours at all (5-point operator).
    pub planar: bool,
    /// Cell size along x, y, z (world units).
    pub spacing: [f64; 3],
    pub outside: Outside,
    pub(crate) types: Vec<i8>,
    pub(crate) codes: Vec<u8>,
    n_fluid: usize,
    /// Per FLUID cell: the index of its floating component (no Dirichlet
    /// contact: the operator is singular there), or `u32::MAX`.
    floating: Vec<u32>,
    floating_sizes: Vec<usize>,
    /// Per row: the code shared by the interior cells (x in 1..nx-1) of the
    /// row and of its y- and z- neighbour rows, or `NO_CODE`.
    uniform: Vec<u16>,
    /// Multigrid coarse levels only: per-cell addition to the diagonal that
    /// moves each Dirichlet face's coupling from `a` to `γ a`.
    pub(crate) extra_diag: Option<Vec<f64>>,
}

const NO_CODE: u16 = u16::MAX;

/// Coefficients indexed by a cell code, in the working precision.
#[derive(Clone, Copy)]
pub(crate) struct Tables<T> {
    pub diag: [T; 256],
    /// 1 / diag for FLUID cells (1 where the diagonal is zero), else 0.
    pub inv: [T; 256],
    /// 1 for FLUID cells, 0 otherwise.
    pub mask: [T; 256],
    /// 1 for FLUID cells with at least one non-SOLID neighbour.
    pub coupled: [T; 256],
    /// Off-diagonal magnitudes 1 / h² along x, y, z.
    pub a: [T; 3],
}

impl Domain {
    /// `types` in C order over `dims = [nx, ny, nz]`; `planar` requires `nz == 1`.
    pub fn new(
        types: &[i8],
        dims: [usize; 3],
        planar: bool,
        spacing: [f64; 3],
        outside: Outside,
    ) -> Result<Self> {
        Self::build(types, dims, planar, spacing, outside, true)
    }

    pub(crate) fn build(
        types: &[i8],
        dims: [usize; 3],
        planar: bool,
        spacing: [f64; 3],
        outside: Outside,
        find_floating: bool,
    ) -> Result<Self> {
        let [nx, ny, nz] = dims;
        let n = nx * ny * nz;
        ensure_shape!(
            n > 0 && types.len() == n,
            "cell_types",
            format!("{n} cells ({nz} x {ny} x {nx})"),
            types.len()
        );
        ensure_shape!(
            !planar || nz == 1,
            "cell_types",
            "nz == 1 for a 2D grid",
            nz
        );
        for (axis, s) in spacing.iter().enumerate() {
            ensure_value!(
                s.is_finite() && *s > 0.0,
                "spacing",
                format!(
                    "a positive finite cell size along {}",
                    ["x", "y", "z"][axis]
                ),
                s
            );
        }
        if let Some(bad) = types.iter().find(|&&t| !(FLUID..=AIR).contains(&t)) {
            ensure_value!(
                false,
                "cell_types",
                "only FLUID (0), SOLID (1) and AIR (2)",
                format!("the value {bad}")
            );
        }
        let n_fluid = types.iter().filter(|&&t| t == FLUID).count();
        ensure_value!(
            n_fluid > 0,
            "cell_types",
            "at least one FLUID cell (an unknown)",
            "none"
        );
        let mut dom = Domain {
            dims,
            planar,
            spacing,
            outside,
            types: types.to_vec(),
            codes: vec![0; n],
            n_fluid,
            floating: Vec::new(),
            floating_sizes: Vec::new(),
            uniform: Vec::new(),
            extra_diag: None,
        };
        // Rows in parallel: this is most of the set-up time of a large grid.
        dom.codes
            .par_chunks_mut(nx)
            .enumerate()
            .for_each(|(row, out)| {
                let (y, z) = (row % ny, row / ny);
                for (x, o) in out.iter_mut().enumerate() {
                    if types[row * nx + x] != FLUID {
                        continue;
                    }
                    let mut code = FLUID_BIT;
                    for (bit, &(axis, dir)) in NEIGHBOURS.iter().enumerate() {
                        let t = neighbour_type(types, dims, planar, outside, [x, y, z], axis, dir);
                        if t != SOLID {
                            code |= 1 << bit;
                        }
                    }
                    *o = code;
                }
            });
        dom.find_uniform_rows();
        if find_floating {
            dom.find_floating();
        }
        Ok(dom)
    }

    fn find_uniform_rows(&mut self) {
        let [nx, ny, nz] = self.dims;
        let interior = |row: usize| -> u16 {
            let cells = &self.codes[row * nx..(row + 1) * nx];
            match cells.get(1..nx.saturating_sub(1)) {
                Some(inner) if !inner.is_empty() && inner.iter().all(|&c| c == inner[0]) => {
                    inner[0] as u16
                }
                _ => NO_CODE,
            }
        };
        let own: Vec<u16> = (0..ny * nz).map(interior).collect();
        self.uniform = (0..ny * nz)
            .map(|row| {
                let (y, z) = (row % ny, row / ny);
                let k = own[row];
                let same = |other: Option<usize>| match other {
                    Some(o) => own[o] == k,
                    None => true,
                };
                let ym = (y > 0).then(|| row - 1);
                let zm = (z > 0).then(|| row - ny);
                if k != NO_CODE && same(ym) && same(zm) {
                    k
                } else {
                    NO_CODE
                }
            })
            .collect();
    }

    /// Scale the Dirichlet couplings through the grid's faces (outside =
    /// AIR) by `gamma`: a coarse multigrid level whose cells are `2^l` times
    /// larger keeps the fine grid's Dirichlet position (half a fine cell
    /// beyond the face) with `gamma = 2 / (1 + 2^-l)`. AIR cells inside the
    /// grid keep `gamma = 1`: coarsening moves those boundaries anyway, and
    /// scaling them measured slightly worse.
    pub(crate) fn with_dirichlet_scale(mut self, gamma: f64) -> Self {
        if gamma == 1.0 || self.outside != Outside::Air {
            return self;
        }
        let a = self.spacing.map(|s| 1.0 / (s * s));
        let mut extra = vec![0.0; self.len()];
        self.fluid_faces(|c, axis, neighbour| {
            if neighbour.is_none() {
                extra[c] += (gamma - 1.0) * a[axis];
            }
        });
        self.extra_diag = Some(extra);
        self.uniform.iter_mut().for_each(|u| *u = NO_CODE);
        self
    }

    /// The uniform interior code of `row` (see the field), if any.
    #[inline]
    pub(crate) fn uniform_code(&self, row: usize) -> Option<usize> {
        match self.uniform[row] {
            NO_CODE => None,
            k => Some(k as usize),
        }
    }

    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    pub fn len(&self) -> usize {
        self.types.len()
    }

    pub fn is_empty(&self) -> bool {
        self.types.is_empty()
    }

    /// Number of unknowns (FLUID cells).
    pub fn n_fluid(&self) -> usize {
        self.n_fluid
    }

    pub fn types(&self) -> &[i8] {
        &self.types
    }

    pub(crate) fn tables<T: Real>(&self) -> Tables<T> {
        let a64 = self.spacing.map(|s| 1.0 / (s * s));
        let mut t = Tables {
            diag: [T::ZERO; 256],
            inv: [T::ZERO; 256],
            mask: [T::ZERO; 256],
            coupled: [T::ZERO; 256],
            a: a64.map(T::from_f64),
        };
        for code in 0..256usize {
            if code as u8 & FLUID_BIT == 0 {
                continue;
            }
            let d: f64 = (0..6)
                .filter(|bit| code & (1 << bit) != 0)
                .map(|bit| a64[bit / 2])
                .sum();
            t.diag[code] = T::from_f64(d);
            // A FLUID cell walled in on every side is its own floating
            // component; scaling it by 1 keeps every preconditioner SPD.
            t.inv[code] = T::from_f64(if d > 0.0 { 1.0 / d } else { 1.0 });
            t.mask[code] = T::ONE;
            t.coupled[code] = if d > 0.0 { T::ONE } else { T::ZERO };
        }
        t
    }

    /// Call `f(c, axis, neighbour)` for each face of each FLUID cell `c`:
    /// `neighbour` is the cell beyond the face, `None` beyond the grid. A 2D
    /// grid has no z faces.
    fn fluid_faces(&self, mut f: impl FnMut(usize, usize, Option<usize>)) {
        let [nx, ny, nz] = self.dims;
        let strides = [1, nx, nx * ny];
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    let c = self.index(x, y, z);
                    if self.types[c] != FLUID {
                        continue;
                    }
                    let p = [x, y, z];
                    for &(axis, dir) in &NEIGHBOURS {
                        if axis == 2 && self.planar {
                            continue;
                        }
                        let q = p[axis] as isize + dir;
                        let inside = q >= 0 && q < self.dims[axis] as isize;
                        let j = (c as isize + dir * strides[axis] as isize) as usize;
                        f(c, axis, inside.then_some(j));
                    }
                }
            }
        }
    }

    /// The homogeneous right-hand side: `b` at FLUID cells plus the
    /// Dirichlet values of AIR neighbours times their coupling; zero elsewhere
    /// (AIR beyond the grid holds zero).
    pub fn rhs(&self, b: &[f64]) -> Vec<f64> {
        let a = self.spacing.map(|s| 1.0 / (s * s));
        let mut out = vec![0.0; self.len()];
        for (c, o) in out.iter_mut().enumerate() {
            if self.types[c] == FLUID {
                *o = b[c];
            }
        }
        self.fluid_faces(|c, axis, neighbour| {
            if let Some(j) = neighbour.filter(|&j| self.types[j] == AIR) {
                out[c] += a[axis] * b[j];
            }
        });
        out
    }

    /// Label the FLUID components that touch no Dirichlet cell: on each of
    /// them the operator has the constants as null space.
    fn find_floating(&mut self) {
        let n = self.len();
        let [nx, ny, _] = self.dims;
        let strides = [1usize, nx, nx * ny];
        let mut label = vec![u32::MAX; n];
        let mut seen = vec![false; n];
        let mut sizes = Vec::new();
        let mut stack = Vec::new();
        let mut members = Vec::new();
        for start in 0..n {
            if self.types[start] != FLUID || seen[start] {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            members.clear();
            let mut grounded = false;
            while let Some(c) = stack.pop() {
                members.push(c);
                let code = self.codes[c];
                let p = [c % nx, (c / nx) % ny, c / (nx * ny)];
                // Only non-SOLID neighbours (the code's bits) can ground or join.
                for (bit, &(axis, dir)) in NEIGHBOURS.iter().enumerate() {
                    if code & (1 << bit) == 0 {
                        continue;
                    }
                    let q = p[axis] as isize + dir;
                    if q < 0 || q >= self.dims[axis] as isize {
                        grounded = true; // beyond the grid, and not SOLID: AIR
                        continue;
                    }
                    let j = if dir < 0 {
                        c - strides[axis]
                    } else {
                        c + strides[axis]
                    };
                    match self.types[j] {
                        AIR => grounded = true,
                        FLUID if !seen[j] => {
                            seen[j] = true;
                            stack.push(j);
                        }
                        _ => {}
                    }
                }
            }
            if !grounded {
                for &c in &members {
                    label[c] = sizes.len() as u32;
                }
                sizes.push(members.len());
            }
        }
        if !sizes.is_empty() {
            self.floating = label;
        }
        self.floating_sizes = sizes;
    }

    /// Number of FLUID components without Dirichlet contact (the dimension
    /// of the operator's null space).
    /// Per cell: the index of its floating component, or `u32::MAX` (cells
    /// that are not FLUID, or FLUID with Dirichlet contact).
    pub fn floating_labels(&self) -> Vec<u32> {
        if self.floating.is_empty() {
            return vec![u32::MAX; self.len()];
        }
        self.floating.clone()
    }

    pub fn n_floating(&self) -> usize {
        self.floating_sizes.len()
    }

    /// Remove the null-space part of `v`: subtract, on each floating
    /// component, its mean. Returns the largest mean removed.
    pub fn project<T: Real>(&self, v: &mut [T]) -> f64 {
        if self.floating_sizes.is_empty() {
            return 0.0;
        }
        let mut sums = vec![0.0f64; self.floating_sizes.len()];
        for (c, &l) in self.floating.iter().enumerate() {
            if l != u32::MAX {
                sums[l as usize] += v[c].to_f64();
            }
        }
        let means: Vec<f64> = sums
            .iter()
            .zip(&self.floating_sizes)
            .map(|(s, &k)| s / k as f64)
            .collect();
        for (c, &l) in self.floating.iter().enumerate() {
            if l != u32::MAX {
                v[c] -= T::from_f64(means[l as usize]);
            }
        }
        means.iter().fold(0.0, |m, x| m.max(x.abs()))
    }
}
