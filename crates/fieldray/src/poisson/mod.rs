//! Poisson equation on uniform grids with cell types (thesis ch. 8).
//!
//! The operator is the matrix-free 5-point (2D) / 7-point (3D) negative
//! Laplacian of Eq. 8.4 in the Bridson–Müller-Fischer convention: FLUID cells
//! are unknowns, SOLID cells are Neumann walls, AIR cells carry a Dirichlet
//! value. [`pcg`] is Algorithm 8.1 with fused passes; preconditioners live in
//! [`precond`] and [`multigrid`] behind one trait, so adding one never touches
//! the solver.
//!
//! Vectors are full-grid arrays in C order (`[z, y, x]`, x fastest) that hold
//! zero at every non-FLUID cell; the kernels rely on that invariant instead of
//! testing neighbour types. Every kernel is a function of one row, so a slab
//! of a larger grid (with ghost planes) can reuse it.

pub mod domain;
pub mod kernels;
pub mod multigrid;
pub mod pcg;
pub mod precond;

pub use domain::{Domain, Outside, AIR, FLUID, SOLID};
pub use multigrid::Multigrid;
pub use pcg::{solve, Reason, SolveInfo, SolveOptions};
pub use precond::{BlockSsor, Identity, IncompletePoisson, Jacobi, Preconditioner, Ssor};

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub, SubAssign};

/// The two working precisions of the solver.
pub trait Real:
    Copy
    + Send
    + Sync
    + Default
    + Debug
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    /// Unit round-off, for precision-floor decisions.
    const EPSILON: f64;
    const NAME: &'static str;
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const EPSILON: f64 = f32::EPSILON as f64;
    const NAME: &'static str = "float32";
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const EPSILON: f64 = f64::EPSILON;
    const NAME: &'static str = "float64";
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
}
