//! fieldray core: scalar fields on uniform grids, and the algorithms of
//! *Computational Visualization of Scalar Fields* (Ament, 2014).
//!
//! Pure Rust, no Python, no files: the bindings (`fieldray-py`) convert and
//! dispatch, the Python package owns formats and the CLI.
//!
//! Modules follow the parts of the thesis: [`grid`] (the data model),
//! [`geometry`] (rays, boxes, DDA traversal), [`camera`], [`transfer`]
//! (transfer functions and pre-integration), [`macrocell`] (empty-space
//! skipping), [`dvr`] (emission–absorption ray casting, ch. 2.2.4/2.3.2),
//! [`illum`] (shadows, ambient occlusion, ambient volume scattering, ch. 4)
//! and [`poisson`] (the PCG Poisson solver, ch. 8).

pub mod camera;
pub mod cancel;
pub mod dvr;
pub mod error;
pub mod geometry;
pub mod grid;
pub mod illum;
pub mod interval;
pub mod macrocell;
pub mod memory;
pub mod normals;
pub mod poisson;
pub mod rng;
pub mod simd;
pub mod tomo;
pub mod transfer;

pub use error::{Error, Result};
