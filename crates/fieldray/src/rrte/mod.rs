//! Refractive radiative transfer (thesis ch. 3): light in media whose index
//! of refraction varies continuously.
//!
//! The index fields (analytic profiles and grids, with exact gradients);
//! the curved paths of the ray equation (Eq. 3.14) by RK4, Euler or
//! piecewise Snell, with the optical path length for the time of flight;
//! and Section 3.6's photon mapping. Its first pass traces photons along
//! curved paths through participating media by delta tracking (over a
//! majorant grid where that pays) and stores them with flux, direction and
//! time of flight. Its second pass casts view rays as curved beams that
//! gather basic radiance from them. Surfaces (planes, spheres, boxes,
//! triangle meshes) scatter by diffuse, mirror and smooth or rough
//! dielectric BSDFs; a dielectric's closed shape holds a medium of its own.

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
