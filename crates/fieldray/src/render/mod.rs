//! The render core: one ray-marching engine for every optical model.
//!
//! | file | what it is |
//! |---|---|
//! | `options.rs` | the frame: size, [`Region`], sampling, shading, and the closed [`Model`] (emission–absorption with or without pre-integration, shadow, ambient occlusion, ambient scattering, interval); its one validator |
//! | `film.rs` | tiles over a region on the full image's grid, in parallel, with cancel and per-tile cost ([`TileCost`]: samples, time) |
//! | `ray.rs` | a pixel's ray (jittered lattice origin), front-to-back accumulation, compositing over the background |
//! | `march.rs` | the marcher: a ray's sample lattice over the occupancy grid, leaping over invisible blocks, driving a model's callback |
//! | `shading.rs` | Blinn–Phong, directional lights, the per-frame lighting tables |
//! | `renderer.rs` | [`Renderer`]: the caches of one volume keyed by their inputs ([`crate::cache::Keyed`]), and the dispatch per model |
//! | `ea.rs`, `packet.rs` | emission–absorption (ch. 2.2.4, 2.3.2), and its AVX2 ray packets |
//! | `illuminated.rs` | the illumination models' ray loop (ch. 4): classification, the ray's transmittance history, compositing of scattered and own light |
//! | `shadow.rs`, `ao.rs`, `ambient.rs` | what one sample adds under single scattering with shadows, ambient occlusion, and ambient volume scattering (Algorithm 4.1, with its eight-lane light gathering) |
//! | `interval.rs` | interval volumes (ch. 5, Algorithms 5.1 and 5.2) over the exact cell walk |
//!
//! Dependencies point down: the models' data and caches live in
//! [`crate::illum`] and [`crate::interval`], which never import this
//! module; CPU code paths are chosen in [`crate::cpu`] only.

mod ambient;
mod ao;
mod ea;
mod film;
mod illuminated;
pub(crate) mod interval;
mod march;
mod options;
#[cfg(fieldray_x86)]
mod packet;
mod ray;
mod renderer;
mod shading;
mod shadow;

pub use crate::geometry::HalfSpace;
pub use film::{Image, TileCost, TILE};
pub use march::march;
pub use options::{Domain, IntervalOptions, Model, Own, Region, RenderOptions, MAX_SIZE, MIN_STEP};
pub use renderer::{render, CacheStats, Renderer};
pub use shading::{DirectionalLight, Shading};
