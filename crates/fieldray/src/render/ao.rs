//! Volumetric ambient occlusion after Schlegel et al. (thesis ch. 4.3): the
//! sample's colour times the occlusion cache, Blinn–Phong shaded with the
//! lights when shading is on.

use super::illuminated::{Illuminated, Light, Sample};
use crate::grid::Scalar;
use crate::illum::Field;

/// The ambient-occlusion model at one sample.
#[inline(always)]
pub(super) fn light<T: Scalar>(r: &Illuminated<'_, T>, occlusion: &Field, s: &Sample) -> Light {
    let occ = occlusion.sample(s.p);
    let mut own = [s.c[0] * occ, s.c[1] * occ, s.c[2] * occ];
    if let (Some(li), Some(n)) = (r.lighting, s.normal) {
        own = li.shade(own, s.a, n, s.view);
    }
    Light {
        scattered: [0.0; 3],
        t_out: None,
        own,
    }
}
