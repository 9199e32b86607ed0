//! Refractive radiative transfer (thesis ch. 3): light in media whose index
//! of refraction varies continuously.
//!
//! Built so far: the index fields (analytic profiles and grids, with exact
//! gradients) and the curved paths of the ray equation (Eq. 3.14) by RK4,
//! Euler or piecewise Snell, with the optical path length for the time of
//! flight. The photon tracing and beam gathering of Section 3.6 build on
//! these paths.

pub mod index;
pub mod path;

pub use index::{GridIndex, IndexField, P3};
pub use path::{refract, trace, Method, Path, Trace};
