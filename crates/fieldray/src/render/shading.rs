//! Gradient shading: Blinn–Phong coefficients, directional lights, and the
//! per-render tables every optical model shades with.

use crate::geometry::V3;

/// A directional light: `direction` is where the light travels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DirectionalLight {
    pub direction: [f32; 3],
    pub color: [f32; 3],
}

/// Blinn–Phong coefficients and lights for gradient shading.
#[derive(Debug, Clone, PartialEq)]
pub struct Shading {
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
    /// A white light at the eye, shining along the view direction.
    pub head_light: bool,
    pub lights: Vec<DirectionalLight>,
}

impl Default for Shading {
    fn default() -> Self {
        Self {
            ambient: 0.3,
            diffuse: 0.7,
            specular: 0.25,
            shininess: 32.0,
            head_light: true,
            lights: Vec::new(),
        }
    }
}

/// Shading prepared once per render: light directions toward the lights,
/// and `x^shininess` tabulated so no sample calls `powf`.
#[derive(Debug)]
pub(crate) struct Lighting {
    pub(super) ambient: f32,
    pub(super) diffuse: f32,
    pub(super) specular: f32,
    pub(super) head_light: bool,
    /// Unit vectors toward the lights, and their colours.
    pub(super) lights: Vec<(V3, [f32; 3])>,
    /// `x^shininess` at `POW_SIZE` points of [0, 1].
    pub(super) pow: Vec<f32>,
}

/// Unit vectors toward the shading's lights, and their colours.
pub(crate) fn toward_lights(sh: &Shading) -> Vec<(V3, [f32; 3])> {
    sh.lights
        .iter()
        .map(|l| (-V3::from_array(l.direction).normalized(), l.color))
        .collect()
}

impl Lighting {
    const POW_SIZE: usize = 4096;

    pub(crate) fn new(sh: &Shading) -> Self {
        let pow = (0..Self::POW_SIZE)
            .map(|i| (i as f32 / (Self::POW_SIZE - 1) as f32).powf(sh.shininess))
            .collect();
        Self {
            ambient: sh.ambient,
            diffuse: sh.diffuse,
            specular: sh.specular,
            head_light: sh.head_light,
            lights: toward_lights(sh),
            pow,
        }
    }

    /// `x^shininess` for x in [0, 1], linear between table entries.
    #[inline(always)]
    #[allow(clippy::manual_clamp)] // NaN-safe on purpose: max/min return the number
    fn pow(&self, x: f32) -> f32 {
        let f = x.max(0.0).min(1.0) * (Self::POW_SIZE - 1) as f32;
        // SAFETY: f is finite (NaN-safe clamp) and in [0, POW_SIZE - 1].
        let i = unsafe { f.to_int_unchecked::<i32>() }.min(Self::POW_SIZE as i32 - 2) as usize;
        let w = f - i as f32;
        self.pow[i] + w * (self.pow[i + 1] - self.pow[i])
    }

    /// Two-sided Blinn–Phong on premultiplied colour `c` of opacity `alpha`,
    /// with the normal along the interpolated gradient direction `dir`; flat
    /// regions (where the directions vanish or cancel) keep their colour.
    /// The specular Blinn–Phong term alone, `k_s |n·h|^shininess`, for a
    /// light in direction `to_light` (unit); 0 where the field is flat.
    #[inline(always)]
    pub(crate) fn highlight(&self, dir: V3, to_light: V3, view: V3) -> f32 {
        let gl = dir.length();
        if gl < 1e-3 {
            return 0.0;
        }
        let n = dir * (1.0 / gl);
        self.specular * self.pow(n.dot((to_light + view).normalized()).abs())
    }

    #[inline(always)]
    pub(crate) fn shade(&self, c: [f32; 3], alpha: f32, dir: V3, view: V3) -> [f32; 3] {
        let gl = dir.length();
        if gl < 1e-3 {
            return c;
        }
        let n = dir * (1.0 / gl);
        let mut diffuse = [self.ambient; 3];
        let mut spec = [0.0f32; 3];
        if self.head_light {
            // Light along the view: the half vector is the view direction.
            let nv = n.dot(view).abs();
            let sp = self.specular * self.pow(nv);
            for ch in 0..3 {
                diffuse[ch] += nv * self.diffuse;
                spec[ch] += sp;
            }
        }
        for &(l, color) in &self.lights {
            let d = n.dot(l).abs() * self.diffuse;
            let sp = self.specular * self.pow(n.dot((l + view).normalized()).abs());
            for ch in 0..3 {
                diffuse[ch] += d * color[ch];
                spec[ch] += sp * color[ch];
            }
        }
        [
            c[0] * diffuse[0] + alpha * spec[0],
            c[1] * diffuse[1] + alpha * spec[1],
            c[2] * diffuse[2] + alpha * spec[2],
        ]
    }
}
