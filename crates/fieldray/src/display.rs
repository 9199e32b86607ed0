//! Rendered frames for a display: linear premultiplied RGBA to 8-bit sRGB
//! through a tone curve, as `fieldray.image.to_srgb8` does it (the same
//! float32 arithmetic; the viewer streams these without a NumPy pass).

use rayon::prelude::*;

/// Tone curves, from linear light to display values in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tone {
    /// None: values above 1 saturate.
    Clip,
    /// `x / (1 + x)`.
    Reinhard,
    /// Narkowicz's fit of the ACES film curve.
    Filmic,
}

impl Tone {
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "clip" => Some(Self::Clip),
            "reinhard" => Some(Self::Reinhard),
            "filmic" => Some(Self::Filmic),
            _ => None,
        }
    }

    #[inline]
    fn apply(self, x: f32) -> f32 {
        let x = x.max(0.0);
        match self {
            Self::Clip => x.min(1.0),
            Self::Reinhard => x / (1.0 + x),
            Self::Filmic => {
                (x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0.0, 1.0)
            }
        }
    }
}

#[inline]
fn encode(x: f32) -> u8 {
    let x = x.clamp(0.0, 1.0);
    let s = if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    // NumPy rounds half to even.
    (s * 255.0).round_ties_even().clamp(0.0, 255.0) as u8
}

/// `rgba` (premultiplied linear, 4 floats a pixel) to straight sRGB 8-bit
/// RGB (3 bytes a pixel) in `out`.
pub fn to_srgb8(rgba: &[f32], tone: Tone, out: &mut [u8]) {
    debug_assert_eq!(rgba.len() / 4 * 3, out.len());
    out.par_chunks_mut(3 * 1024)
        .zip(rgba.par_chunks(4 * 1024))
        .for_each(|(o, px)| {
            for (o, p) in o.chunks_exact_mut(3).zip(px.chunks_exact(4)) {
                let a = p[3].clamp(0.0, 1.0);
                for c in 0..3 {
                    let straight = if a > 0.0 { p[c] / a.max(1e-12) } else { 0.0 };
                    o[c] = encode(tone.apply(straight));
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        let px = [0.5f32, 0.0, 2.0, 1.0, 0.25, 0.25, 0.25, 0.5];
        let mut out = [0u8; 6];
        to_srgb8(&px, Tone::Clip, &mut out);
        // 0.5 -> 188 (sRGB), 0 -> 0, 2 -> clipped 255; 0.25/0.5 = 0.5 -> 188.
        assert_eq!(out, [188, 0, 255, 188, 188, 188]);
        to_srgb8(&px, Tone::Reinhard, &mut out);
        assert_eq!(out[2], encode(2.0 / 3.0));
        assert_eq!(Tone::parse("filmic"), Some(Tone::Filmic));
        assert_eq!(Tone::parse("aces"), None);
    }
}
