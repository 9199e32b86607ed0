//! fieldray core: scalar fields on uniform grids, and the algorithms of
//! *Computational Visualization of Scalar Fields* (Ament, 2014).
//!
//! Pure Rust, no Python, no files: the bindings (`fieldray-py`) convert and
//! dispatch, the Python package owns formats and the CLI.
//!
//! Modules follow the parts of the thesis: [`grid`] (the data model),
//! [`geometry`] (rays, boxes, DDA traversal), [`camera`], [`transfer`]
//! (transfer functions and pre-integration), [`macrocell`] (empty-space
//! skipping), [`cache`] (derived values keyed by their inputs), [`cpu`] (the
//! one place that picks CPU code paths), [`render`]
//! (the render core: one ray marcher and film, with the optical models of
//! ch. 2.2.4/2.3.2, ch. 4 and ch. 5 as one closed [`render::Model`]), the
//! models' data and caches in [`illum`] (shadows, ambient occlusion, ambient
//! volume scattering, ch. 4) and [`interval`] (interval volumes, ch. 5),
//! [`tomo`] (nebula tomography, ch. 7) and [`poisson`] (the PCG Poisson
//! solver, ch. 8).

pub mod cache;
pub mod camera;
pub mod cancel;
pub mod cpu;
pub mod display;
pub mod error;
pub mod flow;
pub mod geometry;
pub mod gpu;
pub mod grid;
pub mod illum;
pub mod interval;
pub mod macrocell;
pub mod memory;
pub mod normals;
pub mod poisson;
pub mod render;
pub mod rng;
pub mod rrte;
pub mod simd;
pub mod tomo;
pub mod transfer;

pub use error::{Error, Result};
