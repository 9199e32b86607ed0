//! Volumetric illumination (thesis ch. 4): single scattering with shadow
//! rays, SAT-based ambient occlusion after Schlegel et al. [288], and
//! ambient volume scattering (Section 4.4).
//!
//! All three share the optical model of Section 4.4.2: the transfer
//! function's colour C is the scattering colour, `σ_s = C σ_t Λ` and
//! `σ_a = σ_t (1 − Λ)` (Λ the albedo), emission `L_e = emission · C`. Phase
//! functions are applied as `4π P_HG`, so a unit light scattered
//! isotropically in a thin medium is as bright as the emission–absorption
//! model's colour; a point light has no distance fall-off (as in the thesis).
//!
//! The volume-space caches, each rebuilt only when what it depends on
//! changes ([`Caches::prepare`]):
//!
//! | cache | depends on |
//! |---|---|
//! | extinction σ_t per voxel | transfer function |
//! | ambient extinction σ̄_t (Eq. 4.8, summed-area tables) | transfer function, radius |
//! | occlusion (AO model) | transfer function, radius, cache scale |
//! | transmittance per light (shadow model) | transfer function, lights, cache scale |
//! | radiance L̄_d per light (Eqs. 4.10–4.12) | transfer function, radius, g, lights, cache scale |
//!
//! The ambient model's light caches (σ̄_t for tube marching, L̄_d, and the
//! per-sample look-up `[r σ̄_t, L̄_d(x − r ω_j)…]`) use a lattice of at most
//! `cache_scale` of the volume's resolution and no finer than r/2 voxels:
//! σ̄_t is an average over a cube of about r voxels and light moves in steps
//! of 2r, so a finer lattice adds cost, not detail.
//!
//! One deviation from the letter of Eq. 4.11: the table's forward entry
//! `L̄o(0, τ, g)` is, by the boundary condition of Eq. 4.6, `P_HG(1; g)` in
//! vacuum (0.08 for g = 0, 15 for g = 0.9), so feeding it back unnormalized
//! would dim or amplify a front in empty space at every step. Tube marching
//! uses `min(1, L̄o(0, τ, g) / P_HG(1; g))`, which transmits vacuum unchanged
//! and never gains energy.
//!
//! The ray casting of these models is [`crate::render`]'s (its files
//! `illuminated.rs`, `shadow.rs`, `ao.rs`, `ambient.rs`); this module holds
//! their data and caches and does not depend on the renderer.

pub mod phase;
pub mod sat;
pub mod table;

use crate::cache::Keyed;
use crate::cancel::Cancel;
use crate::geometry::{Aabb, HalfSpace, Ray, V3};
use crate::grid::{cell_in, interpolate_cell, Grid, Scalar};
use crate::transfer::Lut;
use crate::{ensure_value, Result};
use rayon::prelude::*;
use std::sync::Arc;
use table::{AmbientTable, PhaseSlice};

/// A light for the illumination models.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Light {
    /// At `position` (world), shining in all directions.
    Point { position: [f32; 3], color: [f32; 3] },
    /// Travelling along `direction` (world).
    Directional {
        direction: [f32; 3],
        color: [f32; 3],
    },
}

/// A light as the caches and the ray caster read it: a directional light's
/// direction normalized once, not per sample.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SceneLight {
    /// Position of a point light.
    pub(crate) point: Option<V3>,
    /// Unit direction of travel of a directional light.
    pub(crate) dir: V3,
    pub(crate) color: [f32; 3],
}

impl SceneLight {
    pub(crate) fn new(l: &Light) -> Self {
        match *l {
            Light::Point { position, color } => Self {
                point: Some(V3::from_array(position)),
                dir: V3::new(0.0, 0.0, -1.0),
                color,
            },
            Light::Directional { direction, color } => Self {
                point: None,
                dir: V3::from_array(direction).normalized(),
                color,
            },
        }
    }

    /// Direction of travel of this light's rays at `p`.
    #[inline(always)]
    pub(crate) fn travel(&self, p: V3) -> V3 {
        match self.point {
            None => self.dir,
            Some(q) => {
                let d = p - q;
                let l2 = d.dot(d);
                if l2 > 0.0 {
                    d * (1.0 / l2.sqrt())
                } else {
                    self.dir
                }
            }
        }
    }

    /// Where light reaching `p` (inside `bounds`) starts: the point light
    /// itself if it is inside the box, else the ray's entry into the box.
    fn start(&self, p: V3, bounds: &Aabb) -> V3 {
        let back = -self.travel(p);
        let exit = bounds
            .intersect(&Ray {
                origin: p,
                dir: back,
            })
            .map(|(_, t1)| t1)
            .unwrap_or(0.0);
        match self.point {
            Some(q) => p + back * exit.min((q - p).length()),
            None => p + back * exit,
        }
    }
}

/// Which illumination model (the optical models beyond emission–absorption).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Shadow,
    Ao,
    Ambient,
}

/// Parameters of the illumination models.
#[derive(Debug, Clone, PartialEq)]
pub struct Illumination {
    pub kind: Kind,
    pub lights: Vec<Light>,
    /// Henyey–Greenstein anisotropy.
    pub g: f32,
    /// Ambient radius in voxels (of the smallest spacing).
    pub radius: f32,
    /// Scattering albedo Λ.
    pub albedo: f32,
    /// Emission strength: `L_e = emission · C`.
    pub emission: f32,
    /// Ambient-occlusion fill light added to the ambient model (0 = off).
    pub ao_fill: f32,
    /// Resolution of the light caches relative to the volume (0.5: half).
    pub cache_scale: f32,
    /// Shadow-ray step in voxels (shadow model).
    pub shadow_step: f32,
}

impl Default for Illumination {
    fn default() -> Self {
        Self {
            kind: Kind::Ambient,
            lights: vec![Light::Directional {
                direction: [0.35, 0.61, -0.71],
                color: [1.0; 3],
            }],
            g: 0.0,
            radius: 8.0,
            albedo: 0.9,
            emission: 0.0,
            ao_fill: 0.0,
            cache_scale: 0.5,
            shadow_step: 1.0,
        }
    }
}

impl Illumination {
    /// The resolution of the ambient model's light caches: σ̄_t is an
    /// average over a cube of about r voxels and the light is distributed
    /// in steps of 2r, so they need no finer lattice than r/2 voxels (at
    /// most `cache_scale`).
    pub(crate) fn light_scale(&self) -> f32 {
        self.cache_scale.min(2.0 / self.radius)
    }

    pub fn validate(&self) -> Result<()> {
        ensure_value!(
            self.g > -1.0 && self.g < 1.0,
            "g",
            "an anisotropy in (-1, 1)",
            self.g
        );
        ensure_value!(
            self.radius.is_finite() && self.radius >= 0.5 && self.radius <= 1024.0,
            "radius",
            "an ambient radius in voxels in [0.5, 1024]",
            self.radius
        );
        ensure_value!(
            (0.0..=1.0).contains(&self.albedo),
            "albedo",
            "a value in [0, 1]",
            self.albedo
        );
        for (v, name) in [(self.emission, "emission"), (self.ao_fill, "ao_fill")] {
            ensure_value!(v.is_finite() && v >= 0.0, name, "a finite value >= 0", v);
        }
        ensure_value!(
            self.cache_scale > 0.0 && self.cache_scale <= 1.0,
            "cache_scale",
            "a resolution factor in (0, 1]",
            self.cache_scale
        );
        ensure_value!(
            self.shadow_step.is_finite() && self.shadow_step > 0.0,
            "shadow_step",
            "a positive number of voxels",
            self.shadow_step
        );
        ensure_value!(
            self.lights.len() <= MAX_LIGHTS,
            "lights",
            format!("at most {MAX_LIGHTS} lights"),
            self.lights.len()
        );
        ensure_value!(
            self.kind == Kind::Ao || !self.lights.is_empty(),
            "lights",
            "at least one light for the shadow and ambient models",
            "none"
        );
        for l in &self.lights {
            let color = match *l {
                Light::Point { position, color } => {
                    ensure_value!(
                        V3::from_array(position).is_finite(),
                        "lights.position",
                        "a finite point",
                        format!("{position:?}")
                    );
                    color
                }
                Light::Directional { direction, color } => {
                    let d = V3::from_array(direction);
                    ensure_value!(
                        d.is_finite() && d.length() > 0.0,
                        "lights.direction",
                        "a non-zero finite vector",
                        format!("{direction:?}")
                    );
                    color
                }
            };
            ensure_value!(
                color.iter().all(|c| c.is_finite() && *c >= 0.0),
                "lights.color",
                "finite non-negative values",
                format!("{color:?}")
            );
        }
        Ok(())
    }
}

/// A field of `channels` values per point on its own lattice over the
/// volume's bounds (a cache), interleaved so one trilinear look-up reads
/// every channel from the same cache lines.
///
/// Over a window of a volume ([`Grid::within`]) the lattice is the part of
/// the whole volume's lattice that covers the window: its points, their
/// positions and every look-up's cell and weights are the whole volume's
/// numbers, so a cache built from the window's samples equals the whole
/// volume's, bit for bit, wherever its inputs lie in the window.
#[derive(Debug, Clone)]
pub struct Field {
    pub data: Vec<f32>,
    pub dims: [usize; 3],
    pub spacing: [f32; 3],
    /// The position of the field's first point.
    pub origin: [f32; 3],
    pub channels: usize,
    inv_spacing: V3,
    /// The first point's index in the whole volume's lattice, and that
    /// lattice's origin (the field's own for a whole volume).
    offset: [usize; 3],
    frame: V3,
}

impl Field {
    /// A lattice of about `scale` times the volume's resolution spanning
    /// the whole volume's box (corners on corners); for a window, the
    /// points of that lattice covering the window, one beyond it each side.
    pub(crate) fn over<T: Scalar>(grid: &Grid<T>, scale: f32, channels: usize) -> Self {
        let whole = Self::lattice(grid.whole_dims(), scale);
        let b = grid.whole_bounds();
        let ext = (b.hi - b.lo).to_array();
        let spacing = [0, 1, 2].map(|a| ext[a] / (whole[a] - 1) as f32);
        let (offset, dims) = if !grid.is_window() {
            ([0; 3], whole)
        } else if whole == grid.whole_dims() {
            // The volume's own samples: exactly the window's.
            (grid.offset(), grid.dims())
        } else {
            let (lo, hi) = (grid.bounds().lo - b.lo, grid.bounds().hi - b.lo);
            let (lo, hi) = (lo.to_array(), hi.to_array());
            let mut offset = [0; 3];
            let mut dims = [0; 3];
            for a in 0..3 {
                let i0 = ((lo[a] / spacing[a]).floor() - 1.0).max(0.0) as usize;
                let i1 = (((hi[a] / spacing[a]).ceil() + 1.0) as usize).min(whole[a] - 1);
                let i0 = i0.min(i1 - 1);
                offset[a] = i0;
                dims[a] = i1 - i0 + 1;
            }
            (offset, dims)
        };
        let frame = b.lo;
        let origin =
            frame + V3::from_array(offset.map(|o| o as f32)).mul_elem(V3::from_array(spacing));
        Self {
            data: vec![0.0; dims[0] * dims[1] * dims[2] * channels],
            dims,
            spacing,
            origin: origin.to_array(),
            channels,
            inv_spacing: V3::new(1.0 / spacing[0], 1.0 / spacing[1], 1.0 / spacing[2]),
            offset,
            frame,
        }
    }

    /// A one-channel field on the volume's own samples holding `values`.
    fn voxels<T: Scalar>(grid: &Grid<T>, values: Vec<f32>) -> Self {
        let f = Self {
            data: values,
            channels: 1,
            ..Self::over(grid, 1.0, 0)
        };
        assert_eq!(
            f.data.len(),
            f.dims.iter().product::<usize>(),
            "Field::voxels"
        );
        f
    }

    /// Lattice points per axis at `scale` of a volume of `dims` samples.
    pub(crate) fn lattice(dims: [usize; 3], scale: f32) -> [usize; 3] {
        dims.map(|n| (((n as f32) * scale).round() as usize).clamp(2, n))
    }

    /// The whole lattice's origin and the field's first point in it (see
    /// the type's docs): look-ups find their cell there.
    #[cfg_attr(not(fieldray_x86), allow(dead_code))]
    pub(crate) fn frame(&self) -> ([f32; 3], [usize; 3]) {
        (self.frame.to_array(), self.offset)
    }

    /// Continuous coordinates on the whole lattice, the field's cell there.
    #[inline(always)]
    fn cell(&self, p: V3) -> (usize, [f32; 3]) {
        let u = (p - self.frame).mul_elem(self.inv_spacing);
        cell_in(self.dims, self.offset, u.x, u.y, u.z)
    }

    /// Channel `c` as its own array (x fastest).
    pub fn channel(&self, c: usize) -> Vec<f32> {
        self.data
            .iter()
            .skip(c)
            .step_by(self.channels)
            .copied()
            .collect()
    }

    /// Fill every lattice point from its world position, planes in parallel:
    /// `f(p, out)` writes the point's channels.
    fn fill(&mut self, cancel: &Cancel, f: impl Fn(V3, &mut [f32]) + Sync) -> Result<()> {
        let [nx, ny, _] = self.dims;
        let ch = self.channels;
        let (sp, or) = (V3::from_array(self.spacing), self.frame);
        let [ox, oy, oz] = self.offset;
        self.data
            .par_chunks_mut(nx * ny * ch)
            .enumerate()
            .try_for_each(|(k, plane)| {
                cancel.check()?;
                for j in 0..ny {
                    for i in 0..nx {
                        let at = V3::new((i + ox) as f32, (j + oy) as f32, (k + oz) as f32);
                        let p = or + at.mul_elem(sp);
                        f(p, &mut plane[(j * nx + i) * ch..][..ch]);
                    }
                }
                Ok(())
            })
    }

    /// Trilinear interpolation of every channel at world position `p`
    /// (clamped to the lattice) into `out[..channels]`; the common channel
    /// counts get unrolled copies.
    #[inline(always)]
    pub fn sample_into(&self, p: V3, out: &mut [f32]) {
        match self.channels {
            1 => self.sample_n::<1>(p, out),
            2 => self.sample_n::<2>(p, out),
            3 => self.sample_n::<3>(p, out),
            4 => self.sample_n::<4>(p, out),
            _ => self.sample_any(p, out),
        }
    }

    #[inline(always)]
    fn sample_n<const N: usize>(&self, p: V3, out: &mut [f32]) {
        let (b, a) = self.cell(p);
        let [nx, ny, _] = self.dims;
        let (sy, sz) = (nx * N, nx * ny * N);
        let b = b * N;
        debug_assert!(b + sz + sy + 2 * N <= self.data.len());
        // SAFETY: `cell_in` keeps the cell's far corner in bounds.
        let at = |o: usize| -> [f32; N] {
            let mut v = [0.0; N];
            for (c, x) in v.iter_mut().enumerate() {
                *x = unsafe { *self.data.get_unchecked(b + o + c) };
            }
            v
        };
        let lerp = |x: [f32; N], y: [f32; N], t: f32| -> [f32; N] {
            let mut v = x;
            for c in 0..N {
                v[c] += t * (y[c] - x[c]);
            }
            v
        };
        let c00 = lerp(at(0), at(N), a[0]);
        let c10 = lerp(at(sy), at(sy + N), a[0]);
        let c01 = lerp(at(sz), at(sz + N), a[0]);
        let c11 = lerp(at(sz + sy), at(sz + sy + N), a[0]);
        let v = lerp(lerp(c00, c10, a[1]), lerp(c01, c11, a[1]), a[2]);
        out[..N].copy_from_slice(&v);
    }

    #[inline(always)]
    fn sample_any(&self, p: V3, out: &mut [f32]) {
        let (b, a) = self.cell(p);
        let ch = self.channels;
        let [nx, ny, _] = self.dims;
        let (sy, sz) = (nx * ch, nx * ny * ch);
        let b = b * ch;
        let w = [
            (1.0 - a[0]) * (1.0 - a[1]) * (1.0 - a[2]),
            a[0] * (1.0 - a[1]) * (1.0 - a[2]),
            (1.0 - a[0]) * a[1] * (1.0 - a[2]),
            a[0] * a[1] * (1.0 - a[2]),
            (1.0 - a[0]) * (1.0 - a[1]) * a[2],
            a[0] * (1.0 - a[1]) * a[2],
            (1.0 - a[0]) * a[1] * a[2],
            a[0] * a[1] * a[2],
        ];
        let offs = [0, ch, sy, sy + ch, sz, sz + ch, sz + sy, sz + sy + ch];
        debug_assert!(b + offs[7] + ch <= self.data.len());
        for (c, o) in out[..ch].iter_mut().enumerate() {
            let mut v = 0.0;
            for n in 0..8 {
                // SAFETY: `cell_in` keeps the cell's far corner in bounds, so
                // b + offs[n] + c < data.len().
                v += w[n] * unsafe { *self.data.get_unchecked(b + offs[n] + c) };
            }
            *o = v;
        }
    }

    /// Trilinear sample of a one-channel field (the hot path of the light
    /// distribution: nested lerps, no channel loop).
    #[inline(always)]
    pub fn sample(&self, p: V3) -> f32 {
        debug_assert_eq!(self.channels, 1);
        let (b, a) = self.cell(p);
        // SAFETY: one channel: data holds one value per lattice point (built
        // by `over`), and `b` is from `cell_at` for these dims.
        unsafe { interpolate_cell(&self.data, self.dims, b, a) }
    }
}

/// How often each illumination cache was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IllumStats {
    pub extinction_builds: u64,
    pub ambient_extinction_builds: u64,
    pub occlusion_builds: u64,
    pub transmittance_builds: u64,
    pub radiance_builds: u64,
}

/// The caches of the illumination models (see the module docs), each keyed
/// by what it was built from.
#[derive(Debug, Default)]
pub struct Caches {
    /// σ_t per voxel. Key: TF version.
    extinction: Keyed<u64, Field>,
    /// σ̄_t per voxel and at the light caches' lattice. Key: TF version,
    /// radius, lattice.
    ambient: Keyed<(u64, f32, [usize; 3]), (Field, Field)>,
    /// Occlusion factor. Key: TF version, radius, cache scale.
    occlusion: Keyed<(u64, f32, f32), Field>,
    /// Transmittance, one channel per light.
    transmittance: Keyed<LightKey, Field>,
    /// Distributed radiance L̄_d, one channel per light, and what the
    /// ambient ray caster reads per sample, in one look-up:
    /// `[r σ̄_t(x), L̄_d,1(x − r ω_1), …]` (Algorithm 4.1, lines 9 and 16).
    radiance: Keyed<LightKey, (Field, Field)>,
    /// The table's slice at the phase function's g. Key: table version, g.
    slice: Keyed<(u64, f32), Arc<PhaseSlice>>,
}

/// What a per-light cache was built from (`g` and `radius` only matter to
/// the radiance cache, `step` only to the transmittance; unused ones are 0).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LightKey {
    pub(crate) tf_version: u64,
    /// Which ambient table (radiance cache only; 0 otherwise).
    pub(crate) table_version: u64,
    /// Where each light is and which way it shines (not its colour, which
    /// the ray caster applies: a new colour rebuilds nothing).
    pub(crate) lights: Vec<LightPath>,
    pub(crate) scale: f32,
    pub(crate) step: f32,
    pub(crate) g: f32,
    pub(crate) radius: f32,
    /// The region whose samples the frame takes (transmittance only).
    pub(crate) within: Option<Vec<HalfSpace>>,
}

/// A light's place in a cache key: a point light's position or a
/// directional light's direction, and which of the two.
pub(crate) type LightPath = (bool, [f32; 3]);

/// The lights' places (see [`LightKey::lights`]).
pub(crate) fn light_paths(lights: &[Light]) -> Vec<LightPath> {
    lights
        .iter()
        .map(|l| match *l {
            Light::Point { position, .. } => (true, position),
            Light::Directional { direction, .. } => (false, direction),
        })
        .collect()
}

/// The caches one model reads.
#[derive(Debug, Clone, Copy)]
pub enum ModelCaches<'a> {
    Shadow {
        /// Transmittance per light.
        transmittance: &'a Field,
    },
    Ao {
        occlusion: &'a Field,
    },
    Ambient {
        /// `[r σ̄_t, L̄_d per light]`.
        lit: &'a Field,
        slice: &'a PhaseSlice,
        /// The ambient-occlusion fill light's occlusion, if it is on.
        occlusion: Option<&'a Field>,
    },
}

/// The cache views one render needs.
pub struct Prepared<'a> {
    pub illum: &'a Illumination,
    /// `illum.lights`, prepared.
    pub(crate) lights: Vec<SceneLight>,
    pub caches: ModelCaches<'a>,
    /// Ambient radius in world units.
    pub radius_world: f32,
}

/// Half-side (in units of the radius) of the cube with the volume of the
/// unit sphere: the SAT stand-in for the sphere S_r (Eq. 4.8).
pub fn cube_half_side() -> f32 {
    (std::f32::consts::PI / 6.0).cbrt()
}

/// Nested shells of the occlusion (Schlegel et al.).
pub(crate) const SHELLS: usize = 3;

/// Largest number of lights of the illumination models.
pub const MAX_LIGHTS: usize = 16;

impl Caches {
    pub fn new() -> Self {
        Self::default()
    }

    /// How often each cache was built.
    pub fn stats(&self) -> IllumStats {
        IllumStats {
            extinction_builds: self.extinction.builds(),
            ambient_extinction_builds: self.ambient.builds(),
            occlusion_builds: self.occlusion.builds(),
            transmittance_builds: self.transmittance.builds(),
            radiance_builds: self.radiance.builds(),
        }
    }

    /// A built cache by name (`extinction`, `ambient_extinction`,
    /// `occlusion`, `transmittance`, `radiance`; the last two per light).
    pub fn field(&self, name: &str, light: usize) -> Option<(Vec<f32>, &Field)> {
        let f = match name {
            "extinction" => self.extinction.peek(),
            "ambient_extinction" => self.ambient.peek().map(|a| &a.0),
            "occlusion" => self.occlusion.peek(),
            "transmittance" => self.transmittance.peek(),
            "radiance" => self.radiance.peek().map(|r| &r.0),
            _ => None,
        }?;
        (light < f.channels).then(|| (f.channel(light), f))
    }

    /// Build what `illum` needs for the current transfer function
    /// (`tf_version`, classified by `lut`) and ambient table (`table`, with
    /// a version that changes whenever the table does); reuse everything
    /// else.
    #[allow(clippy::too_many_arguments)]
    pub fn prepare<'a, T: Scalar>(
        &'a mut self,
        grid: &Grid<T>,
        lut: &Lut,
        tf_version: u64,
        illum: &'a Illumination,
        table: Option<(u64, &AmbientTable)>,
        within: Option<&[HalfSpace]>,
        cancel: &Cancel,
    ) -> Result<Prepared<'a>> {
        illum.validate()?;
        let radius_world = illum.radius * grid.min_spacing();
        let scale = illum.cache_scale;
        let nl = illum.lights.len();
        let lights: Vec<SceneLight> = illum.lights.iter().map(SceneLight::new).collect();
        let light_scale = illum.light_scale();
        // σ_t per voxel (pre-classified).
        let ext = self.extinction.get_or_build(tf_version, || {
            let mut f = Field::over(grid, 1.0, 1);
            let [nx, ny, _] = f.dims;
            f.data
                .par_chunks_mut(nx * ny)
                .enumerate()
                .for_each(|(k, plane)| {
                    for j in 0..ny {
                        for i in 0..nx {
                            plane[j * nx + i] = lut.lookup(grid.at(i, j, k))[3];
                        }
                    }
                });
            cancel.check()?;
            Ok(f)
        })?;
        let half = radius_world * cube_half_side();
        let half_voxels = |h: f32| (V3::new(h, h, h).div_elem(grid.spacing())).to_array();
        let occlusion =
            |cache: &'a mut Keyed<(u64, f32, f32), Field>| {
                cache.get_or_build((tf_version, illum.radius, scale), || {
                    // Schlegel et al.: optical depth through nested cubic shells,
                    // each with its mean extinction (three SAT evaluations).
                    let mut depth = vec![0.0f32; ext.data.len()];
                    let (mut inner_mean, mut inner_vol) = (vec![0.0f32; depth.len()], 0.0f32);
                    for s in 1..=SHELLS {
                        let h = half * s as f32 / SHELLS as f32;
                        let mean = sat::box_average(&ext.data, ext.dims, half_voxels(h), cancel)?;
                        let vol = h * h * h;
                        let thick = radius_world / SHELLS as f32;
                        depth.par_iter_mut().zip(&mean).zip(&inner_mean).for_each(
                            |((d, m), im)| {
                                // Shell mean from the two box means.
                                let shell = (m * vol - im * inner_vol) / (vol - inner_vol);
                                *d += shell * thick;
                            },
                        );
                        (inner_mean, inner_vol) = (mean, vol);
                    }
                    let full = Field::voxels(grid, depth.iter().map(|d| (-d).exp()).collect());
                    let mut f = Field::over(grid, scale, 1);
                    f.fill(cancel, |p, out| out[0] = full.sample(p))?;
                    Ok(f)
                })
            };
        // Light enters at the whole volume's faces (a window's light paths
        // are the whole volume's).
        let bounds = grid.whole_bounds();
        let caches = match illum.kind {
            Kind::Ao => ModelCaches::Ao {
                occlusion: occlusion(&mut self.occlusion)?,
            },
            Kind::Shadow => {
                let key = LightKey {
                    tf_version,
                    table_version: 0,
                    lights: light_paths(&illum.lights),
                    scale,
                    step: illum.shadow_step,
                    g: 0.0,
                    radius: 0.0,
                    within: within.map(<[HalfSpace]>::to_vec),
                };
                let transmittance = self.transmittance.get_or_build(key, || {
                    let h = illum.shadow_step * grid.min_spacing();
                    let mut f = Field::over(grid, scale, nl);
                    // Samples in `within` read the corners of their cells:
                    // the points farther out are never read (left at 1).
                    let reach = 1.001 * V3::from_array(f.spacing).length();
                    let region = within.unwrap_or(&[]);
                    f.fill(cancel, |p, out| {
                        if region.iter().any(|h| h.distance(p) > reach) {
                            out.fill(1.0);
                            return;
                        }
                        for (o, light) in out.iter_mut().zip(&lights) {
                            *o = transmittance(ext, light.start(p, &bounds), p, h);
                        }
                    })?;
                    Ok(f)
                })?;
                ModelCaches::Shadow { transmittance }
            }
            Kind::Ambient => {
                let (table_version, table) = table.ok_or_else(|| crate::Error::Value {
                    arg: "table",
                    expected: "a pre-integrated ambient table for the ambient model".into(),
                    got: "none".into(),
                })?;
                let lattice = Field::lattice(grid.whole_dims(), light_scale);
                let (_, amb) =
                    self.ambient
                        .get_or_build((tf_version, illum.radius, lattice), || {
                            let f = Field::voxels(
                                grid,
                                sat::box_average(&ext.data, ext.dims, half_voxels(half), cancel)?,
                            );
                            // The light distribution reads a copy at its own resolution.
                            let mut coarse = Field::over(grid, light_scale, 1);
                            coarse.fill(cancel, |p, out| out[0] = f.sample(p))?;
                            Ok((f, coarse))
                        })?;
                let slice = self.slice.get_or_build((table_version, illum.g), || {
                    Ok(Arc::new(table.slice(illum.g)))
                })?;
                let key = LightKey {
                    tf_version,
                    table_version,
                    lights: light_paths(&illum.lights),
                    scale,
                    step: 0.0,
                    g: illum.g,
                    radius: illum.radius,
                    within: None,
                };
                let (_, lit) = self.radiance.get_or_build(key, || {
                    let step = 2.0 * radius_world;
                    let mut f = Field::over(grid, light_scale, nl);
                    f.fill(cancel, |p, out| {
                        for (o, light) in out.iter_mut().zip(&lights) {
                            *o = tube_march(
                                amb,
                                slice,
                                light.start(p, &bounds),
                                p,
                                step,
                                radius_world,
                            );
                        }
                    })?;
                    // The per-sample view: optical radius and the radiance where
                    // each light's ray enters the sphere around the sample.
                    let mut lit = Field::over(grid, light_scale, nl + 1);
                    lit.fill(cancel, |p, out| {
                        out[0] = radius_world * amb.sample(p);
                        // (p is a lattice point of amb: this is a copy, not a blur)
                        let mut all = [0.0f32; MAX_LIGHTS];
                        for (j, light) in lights.iter().enumerate() {
                            f.sample_into(p - light.travel(p) * radius_world, &mut all);
                            out[1 + j] = all[j];
                        }
                    })?;
                    Ok((f, lit))
                })?;
                let occlusion = if illum.ao_fill > 0.0 {
                    Some(occlusion(&mut self.occlusion)?)
                } else {
                    None
                };
                ModelCaches::Ambient {
                    lit,
                    slice,
                    occlusion,
                }
            }
        };
        Ok(Prepared {
            illum,
            lights,
            caches,
            radius_world,
        })
    }
}

/// Transmittance from `from` to `to` through the σ_t field: midpoint rule
/// with steps of at most `h`, stopping once it is below 1e-4.
pub fn transmittance(sigma: &Field, from: V3, to: V3, h: f32) -> f32 {
    let d = to - from;
    let len = d.length();
    if len <= 0.0 {
        return 1.0;
    }
    let n = (len / h).ceil().max(1.0) as usize;
    let dt = len / n as f32;
    let first = from + d * (0.5 / n as f32);
    let step = d * (1.0 / n as f32);
    let mut depth = 0.0f32;
    for i in 0..n {
        depth += sigma.sample(first + step * i as f32);
        if depth * dt > 9.2 {
            return 0.0;
        }
    }
    (-depth * dt).exp()
}

/// Eqs. 4.10–4.12: march from the light's start `x0` toward `x` in steps of
/// `step` (= 2r); each step keeps the table's forward fraction at the
/// ambient extinction it starts from; linear between the two steps around x.
pub fn tube_march(
    ambient: &Field,
    slice: &PhaseSlice,
    x0: V3,
    x: V3,
    step: f32,
    radius: f32,
) -> f32 {
    let d = x - x0;
    let dist = d.length();
    if dist <= 0.0 {
        return 1.0;
    }
    let dir = d * (1.0 / dist);
    let f = dist / step;
    let k = f.floor() as usize;
    let eta = f - k as f32;
    let mut lf = 1.0f32;
    for i in 0..k {
        let p = x0 + dir * (i as f32 * step);
        lf *= slice.forward(radius * ambient.sample(p));
        if lf < 1e-6 {
            return 0.0;
        }
    }
    let pk = x0 + dir * (k as f32 * step);
    let next = lf * slice.forward(radius * ambient.sample(pk));
    (1.0 - eta) * lf + eta * next
}
