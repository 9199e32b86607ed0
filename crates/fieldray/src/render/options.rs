//! The frame description: image size and region, sampling, shading, and
//! the optical model as one closed [`Model`]. [`RenderOptions::validate`]
//! is the one validator of a frame; its errors name the Python argument.

use super::shading::Shading;
use crate::geometry::{Aabb, HalfSpace, V3};
use crate::gpu::{Device, Filter};
use crate::illum::{Illumination, Kind};
use crate::interval::{Interval, Reconstruction};
use crate::{ensure_value, Result};

/// The optical model of a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Model {
    /// Emission–absorption (ch. 2.2.4): per-sample classification, or
    /// pre-integrated segments (ch. 2.3.2) with `preintegrated`.
    Ea { preintegrated: bool },
    /// The illumination models of ch. 4 (shadow, ambient occlusion,
    /// ambient volume scattering: `Illumination::kind`); with `shading`,
    /// their lights add specular highlights (ambient occlusion: full
    /// Blinn–Phong).
    Illumination(Illumination),
    /// Direct interval volume rendering (ch. 5).
    Interval(IntervalOptions),
}

impl Default for Model {
    fn default() -> Self {
        Model::Ea {
            preintegrated: false,
        }
    }
}

/// The interval model's options: the transfer function's intervals and
/// isosurfaces (`lo == hi`), the signal reconstruction, and the resolution
/// of the pre-integration table (`table × table × 32`).
#[derive(Debug, Clone, PartialEq)]
pub struct IntervalOptions {
    pub intervals: Vec<Interval>,
    pub reconstruction: Reconstruction,
    pub table: usize,
}

/// A rectangle of pixels `[x0, x1) × [y0, y1)` of the full image (row 0 at
/// the top).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Region {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl Region {
    /// The whole `width × height` image.
    pub fn full(width: usize, height: usize) -> Self {
        Self {
            x0: 0,
            y0: 0,
            x1: width,
            y1: height,
        }
    }

    pub fn width(&self) -> usize {
        self.x1 - self.x0
    }

    pub fn height(&self) -> usize {
        self.y1 - self.y0
    }
}

/// The part of the volume whose samples a frame takes (sort-last and
/// hybrid partitioning): a lattice segment is composited iff its front
/// sample lies in it, at its full length.
#[derive(Debug, Clone, PartialEq)]
pub enum Own {
    /// A world box, half-open except on the whole volume's far faces (the
    /// boxes of a k-d split of the volume: sort-last rendering).
    Box(Aabb),
    /// The intersection of half-spaces: one piece of a light's frustum
    /// (hybrid partitioning for shadows, thesis Section 6.5).
    Convex(Vec<HalfSpace>),
}

/// The whole volume of a window: its origin and samples along (x, y, z)
/// (the spacing is the window's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Domain {
    pub origin: [f32; 3],
    pub dims: [usize; 3],
}

/// Largest image edge in pixels.
pub const MAX_SIZE: usize = 32768;

/// Smallest sample distance in voxels: a thousand samples per voxel is
/// finer than any reference rendering needs.
pub const MIN_STEP: f32 = 1e-3;

#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    /// The full image's size in pixels.
    pub width: usize,
    pub height: usize,
    /// The part of the image to render (`None`: all of it); the pixels are
    /// exactly those of the full image.
    pub region: Option<Region>,
    /// The whole volume the grid is a window of (`None`: the grid is the
    /// whole volume), as one rank's bricks are under sort-first rendering:
    /// rays keep the whole volume's lattice and voxel coordinates
    /// ([`crate::grid::Grid::within`]), so the window's samples are the whole
    /// volume's, bit for bit, wherever it holds them.
    pub domain: Option<Domain>,
    /// The part of the volume whose samples are this frame's
    /// (emission–absorption, shadow and ambient-occlusion models, whose
    /// samples composite independently): a segment of the lattice is
    /// composited iff its front sample lies in it, at its full length, so
    /// the partial images of parts that tile the volume composite (in depth
    /// order, early termination off) to the whole image.
    pub own: Option<Own>,
    /// Distance between samples in voxels (of the smallest spacing).
    pub step: f32,
    pub shading: Option<Shading>,
    /// Stop a ray once its opacity reaches this (≥ 1 disables).
    pub early_termination: f32,
    pub empty_space_skipping: bool,
    /// Straight (not premultiplied) RGBA behind the volume.
    pub background: [f32; 4],
    /// Offset each ray's samples by a per-pixel random fraction of a step.
    pub jitter: bool,
    pub seed: u64,
    pub model: Model,
    /// Scales the light the volume sends to the eye (not its opacity, not
    /// the background): 2 is one photographic stop brighter.
    pub exposure: f32,
    /// Refuse a frame with a NaN or infinite pixel (on by default; off to
    /// look at such a pixel, as `render_pixel` does).
    pub check_finite: bool,
    /// Where the frame is rendered: the GPU renders the emission–absorption
    /// model (with or without pre-integration) of a whole volume.
    pub device: Device,
    /// How the GPU interpolates the volume (the CPU is always exact).
    pub gpu_filter: Filter,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            width: 512,
            height: 512,
            region: None,
            domain: None,
            own: None,
            step: 0.5,
            shading: None,
            early_termination: 0.98,
            empty_space_skipping: true,
            background: [0.0; 4],
            jitter: false,
            seed: 0,
            model: Model::default(),
            exposure: 1.0,
            check_finite: true,
            device: Device::Cpu,
            gpu_filter: Filter::Hardware,
        }
    }
}

impl RenderOptions {
    /// The region rendered: `region`, or the whole image.
    pub fn region(&self) -> Region {
        self.region
            .unwrap_or_else(|| Region::full(self.width, self.height))
    }

    /// Check every option; errors name the argument as the Python API
    /// spells it.
    pub fn validate(&self) -> Result<()> {
        ensure_value!(
            self.width > 0 && self.height > 0 && self.width <= MAX_SIZE && self.height <= MAX_SIZE,
            "size",
            format!("width and height in 1..={MAX_SIZE}"),
            format!("{}x{}", self.width, self.height)
        );
        if let Some(r) = self.region {
            ensure_value!(
                r.x0 < r.x1 && r.y0 < r.y1 && r.x1 <= self.width && r.y1 <= self.height,
                "region",
                format!(
                    "(x0, y0, x1, y1) with 0 <= x0 < x1 <= {} and 0 <= y0 < y1 <= {}",
                    self.width, self.height
                ),
                format!("({}, {}, {}, {})", r.x0, r.y0, r.x1, r.y1)
            );
        }
        if let Some(d) = self.domain {
            ensure_value!(
                d.origin.iter().all(|v| v.is_finite()) && d.dims.iter().all(|&n| n >= 2),
                "domain",
                "the whole volume: a finite origin and at least 2 samples per axis",
                format!("{d:?}")
            );
        }
        match &self.own {
            None => {}
            Some(Own::Box(b)) => ensure_value!(
                b.lo.is_finite()
                    && b.hi.is_finite()
                    && b.lo.x <= b.hi.x
                    && b.lo.y <= b.hi.y
                    && b.lo.z <= b.hi.z,
                "own",
                "a world box ((x0, y0, z0), (x1, y1, z1)) with lo <= hi",
                format!("{:?}", (b.lo.to_array(), b.hi.to_array()))
            ),
            Some(Own::Convex(planes)) => {
                for h in planes {
                    let n = V3::from_array(h.normal);
                    ensure_value!(
                        n.is_finite() && n.length() > 0.0 && h.offset.is_finite(),
                        "own",
                        "half-spaces (normal, offset, closed) with a non-zero finite normal \
                         and a finite offset",
                        format!("{h:?}")
                    );
                }
            }
        }
        if self.own.is_some() {
            let independent = match &self.model {
                Model::Ea { .. } => true,
                Model::Illumination(il) => il.kind != Kind::Ambient,
                Model::Interval(_) => false,
            };
            ensure_value!(
                independent,
                "own",
                "the emission-absorption, shadow or ao model (the others composite along \
                 the whole ray)",
                format!("{:?}", self.model)
            );
        }
        ensure_value!(
            self.step.is_finite() && self.step >= MIN_STEP,
            "step",
            format!("a number of voxels >= {MIN_STEP}"),
            self.step
        );
        ensure_value!(
            self.early_termination.is_finite() && self.early_termination > 0.0,
            "early_termination",
            "an opacity in (0, 1] (values above 1 disable it)",
            self.early_termination
        );
        ensure_value!(
            self.background.iter().all(|c| c.is_finite() && *c >= 0.0) && self.background[3] <= 1.0,
            "background",
            "RGBA with finite non-negative components and alpha <= 1",
            format!("{:?}", self.background)
        );
        ensure_value!(
            self.exposure.is_finite() && self.exposure > 0.0,
            "exposure",
            "a positive finite factor",
            self.exposure
        );
        match &self.model {
            Model::Ea { .. } => {}
            Model::Illumination(il) => il.validate()?,
            Model::Interval(iv) => {
                ensure_value!(
                    (2..=1024).contains(&iv.table),
                    "interval_table",
                    "a table size in 2..=1024",
                    iv.table
                );
            }
        }
        if let Some(s) = &self.shading {
            for (v, name) in [
                (s.ambient, "shading.ambient"),
                (s.diffuse, "shading.diffuse"),
                (s.specular, "shading.specular"),
                (s.shininess, "shading.shininess"),
            ] {
                ensure_value!(v.is_finite() && v >= 0.0, name, "a finite value >= 0", v);
            }
            for l in &s.lights {
                let d = V3::from_array(l.direction);
                ensure_value!(
                    d.is_finite() && d.length() > 0.0,
                    "lights.direction",
                    "a non-zero finite vector",
                    format!("{:?}", l.direction)
                );
                ensure_value!(
                    l.color.iter().all(|c| c.is_finite() && *c >= 0.0),
                    "lights.color",
                    "finite non-negative values",
                    format!("{:?}", l.color)
                );
            }
        }
        if self.device == Device::Gpu {
            if let Model::Illumination(il) = &self.model {
                ensure_value!(
                    il.lights.len() <= crate::gpu::MAX_LIGHTS,
                    "lights",
                    format!(
                        "at most {} lights on the GPU (or device=\"cpu\")",
                        crate::gpu::MAX_LIGHTS
                    ),
                    il.lights.len()
                );
            }
            ensure_value!(
                self.domain.is_none() && self.own.is_none(),
                "device",
                "\"cpu\" with domain= or own= (the GPU renders whole volumes)",
                "\"gpu\""
            );
            let lights = self.shading.as_ref().map_or(0, |s| s.lights.len());
            ensure_value!(
                lights <= crate::gpu::MAX_LIGHTS,
                "lights",
                format!(
                    "at most {} lights on the GPU (or device=\"cpu\")",
                    crate::gpu::MAX_LIGHTS
                ),
                lights
            );
        }
        Ok(())
    }
}
