//! Single scattering with shadows (thesis ch. 4.2): each light attenuated
//! by the transmittance cache, scattered toward the eye by the
//! Henyey–Greenstein phase function (applied as `4π P_HG`).

use super::illuminated::{Illuminated, Light, Sample};
use crate::grid::Scalar;
use crate::illum::{phase, Field, MAX_LIGHTS};
use std::f32::consts::PI;

/// The shadow model at one sample.
#[inline(always)]
pub(super) fn light<T: Scalar>(r: &Illuminated<'_, T>, transmittance: &Field, s: &Sample) -> Light {
    let il = r.prep.illum;
    let mut vis = [0.0f32; MAX_LIGHTS + 1];
    transmittance.sample_into(s.p, &mut vis);
    let (mut scattered, mut spec) = ([0.0f32; 3], [0.0f32; 3]);
    for (l, &v) in r.prep.lights.iter().zip(&vis[..il.lights.len()]) {
        let (dir, color) = (l.travel(s.p), l.color);
        if il.albedo > 0.0 {
            let ph = 4.0 * PI * phase::hg(dir.dot(s.view), il.g) * v;
            for ch in 0..3 {
                scattered[ch] += ph * color[ch];
            }
        }
        r.highlight(s, dir, color, v, &mut spec);
    }
    Light {
        scattered,
        t_out: None,
        own: spec,
    }
}
