//! Refractive radiative transfer (thesis ch. 3): light in media whose index
//! of refraction varies continuously.
//!
//! Built so far: the index fields (analytic profiles and grids, with exact
//! gradients), the curved paths of the ray equation (Eq. 3.14) by RK4,
//! Euler or piecewise Snell with the optical path length for the time of
//! flight, and the first pass of Section 3.6's photon mapping: photons
//! traced along curved paths through a participating medium by delta
//! tracking, stored with flux, direction and time of flight, and the second
//! pass: view rays as curved beams gathering basic radiance from them.
//! Surfaces (planes, spheres, boxes, triangle meshes) scatter by diffuse,
//! mirror and smooth or rough dielectric BSDFs; a dielectric's closed
//! shape holds a medium of its own.

pub mod beams;
pub mod bsdf;
pub mod index;
pub mod majorant;
pub mod path;
pub mod photons;
pub mod scene;
pub mod surface;

pub use beams::{render, Emission, Gather, Pinhole};
pub use bsdf::Bsdf;
pub use index::{GridIndex, IndexField, Sampled, P3};
pub use path::{refract, trace, Method, Path, Trace};
pub use photons::{
    trace_photons, Coefficient, Light, Majorant, Medium, Photon, PhotonOptions, Site,
};
pub use scene::{Region, Scene, Surface};
pub use surface::{Mesh, Shape};
