//! Preconditioners behind one trait (as PETSc separates KSP from PC).
//!
//! `apply` computes `h = M⁻¹ r` on full-grid vectors. A preconditioner that
//! is pointwise or a 7-point stencil also reports its [`Fused`] form, and the
//! solver then evaluates it inside the residual-update pass.

use super::domain::Domain;
use super::kernels::{apply_fused, Fused};
use super::Real;
use crate::{ensure_value, Result};
use rayon::prelude::*;

pub trait Preconditioner<T: Real>: Sync {
    /// `h = M⁻¹ r`; `r` and `h` are zero at non-FLUID cells.
    fn apply(&self, dom: &Domain, r: &[T], h: &mut [T]);
    /// The stencil form the solver may fuse into its update pass.
    fn fused(&self) -> Option<Fused> {
        None
    }
    fn name(&self) -> &'static str;
}

/// No preconditioning (plain CG).
pub struct Identity;
/// Diagonal scaling.
pub struct Jacobi;
/// The incomplete Poisson preconditioner (Section 8.4), matrix-free.
pub struct IncompletePoisson;

macro_rules! stencil_preconditioner {
    ($ty:ty, $kind:expr, $name:expr) => {
        impl<T: Real> Preconditioner<T> for $ty {
            fn apply(&self, dom: &Domain, r: &[T], h: &mut [T]) {
                apply_fused(dom, $kind, r, h)
            }
            fn fused(&self) -> Option<Fused> {
                Some($kind)
            }
            fn name(&self) -> &'static str {
                $name
            }
        }
    };
}
stencil_preconditioner!(Identity, Fused::Identity, "none");
stencil_preconditioner!(Jacobi, Fused::Jacobi, "jacobi");
stencil_preconditioner!(IncompletePoisson, Fused::IncompletePoisson, "ip");

/// Exact SSOR (Eq. 8.8): one forward and one backward Gauss–Seidel sweep in
/// lexicographic order over the whole grid, serial by nature.
pub struct Ssor {
    pub omega: f64,
}

/// The thesis's SSOR1: SSOR on independent blocks of `block` consecutive
/// cells (C order), couplings between blocks dropped; blocks in parallel.
pub struct BlockSsor {
    pub omega: f64,
    pub block: usize,
}

fn check_omega(omega: f64) -> Result<()> {
    ensure_value!(
        omega > 0.0 && omega < 2.0,
        "omega",
        "a relaxation factor in (0, 2)",
        omega
    );
    Ok(())
}

impl Ssor {
    pub fn new(omega: f64) -> Result<Self> {
        check_omega(omega)?;
        Ok(Self { omega })
    }
}

impl BlockSsor {
    pub fn new(omega: f64, block: usize) -> Result<Self> {
        check_omega(omega)?;
        ensure_value!(block > 0, "block", "a positive number of cells", block);
        Ok(Self { omega, block })
    }
}

/// SSOR on cells `lo..lo + h.len()`, writing `h` (that block of the output).
fn ssor_block<T: Real>(dom: &Domain, omega: f64, r: &[T], lo: usize, h: &mut [T]) {
    let tb = dom.tables::<T>();
    let [nx, ny, _] = dom.dims;
    let sz = nx * ny;
    let hi = lo + h.len();
    let w = T::from_f64(omega);
    let a = tb.a;
    let codes = &dom.codes;
    // Forward: (D/ω + L) y = r.
    for c in lo..hi {
        let k = codes[c] as usize;
        if k == 0 {
            h[c - lo] = T::ZERO;
            continue;
        }
        let (x, y) = (c % nx, (c / nx) % ny);
        let mut s = r[c];
        if x > 0 && c > lo {
            s += a[0] * h[c - 1 - lo];
        }
        if y > 0 && c >= lo + nx {
            s += a[1] * h[c - nx - lo];
        }
        if c >= sz && c >= lo + sz {
            s += a[2] * h[c - sz - lo];
        }
        h[c - lo] = w * s * tb.inv[k];
    }
    // Backward: (D/ω + Lᵀ) z = (D/ω) y, in place.
    for c in (lo..hi).rev() {
        let k = codes[c] as usize;
        if k == 0 {
            continue;
        }
        let (x, y) = (c % nx, (c / nx) % ny);
        let mut s = T::ZERO;
        if x + 1 < nx && c + 1 < hi {
            s += a[0] * h[c + 1 - lo];
        }
        if y + 1 < ny && c + nx < hi {
            s += a[1] * h[c + nx - lo];
        }
        if c + sz < hi {
            s += a[2] * h[c + sz - lo];
        }
        h[c - lo] += w * s * tb.inv[k];
    }
    let scale = T::from_f64(2.0 - omega);
    for v in h.iter_mut() {
        *v = *v * scale;
    }
}

impl<T: Real> Preconditioner<T> for Ssor {
    fn apply(&self, dom: &Domain, r: &[T], h: &mut [T]) {
        ssor_block(dom, self.omega, r, 0, h)
    }
    fn name(&self) -> &'static str {
        "ssor"
    }
}

impl<T: Real> Preconditioner<T> for BlockSsor {
    fn apply(&self, dom: &Domain, r: &[T], h: &mut [T]) {
        h.par_chunks_mut(self.block)
            .enumerate()
            .for_each(|(k, hb)| ssor_block(dom, self.omega, r, k * self.block, hb));
    }
    fn name(&self) -> &'static str {
        "block-ssor"
    }
}
