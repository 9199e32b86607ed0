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
//! | extinction σ_t per voxel, its SAT | transfer function |
//! | ambient extinction σ̄_t (Eq. 4.8) | transfer function, radius |
//! | occlusion (AO model) | transfer function, radius, cache scale |
//! | transmittance per light (shadow model) | transfer function, lights, cache scale |
//! | radiance L̄_d per light (Eqs. 4.10–4.12) | transfer function, radius, g, lights, cache scale |

pub mod phase;
pub mod render;
pub mod sat;
pub mod table;

use crate::cancel::Cancel;
use crate::geometry::{Aabb, Ray, V3};
use crate::grid::{Grid, Scalar};
use crate::transfer::Lut;
use crate::{ensure_value, Result};
use rayon::prelude::*;
use sat::Sat3;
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

impl Light {
    pub fn color(&self) -> [f32; 3] {
        match *self {
            Light::Point { color, .. } | Light::Directional { color, .. } => color,
        }
    }

    /// Direction of travel of this light's rays at `p`.
    #[inline(always)]
    pub fn travel(&self, p: V3) -> V3 {
        match *self {
            Light::Point { position, .. } => {
                let d = p - V3::from_array(position);
                let l = d.length();
                if l > 0.0 {
                    d * (1.0 / l)
                } else {
                    V3::new(0.0, 0.0, -1.0)
                }
            }
            Light::Directional { direction, .. } => V3::from_array(direction).normalized(),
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
        match *self {
            Light::Point { position, .. } => {
                let dist = (V3::from_array(position) - p).length();
                p + back * exit.min(dist)
            }
            Light::Directional { .. } => p + back * exit,
        }
    }
}

/// The optical models beyond emission–absorption.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    Shadow,
    Ao,
    Ambient,
}

/// Parameters of the illumination models.
#[derive(Debug, Clone, PartialEq)]
pub struct Illumination {
    pub model: Model,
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
            model: Model::Ambient,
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
            self.lights.len() <= 64,
            "lights",
            "at most 64 lights",
            self.lights.len()
        );
        for l in &self.lights {
            let ok = match *l {
                Light::Point { position, color } => {
                    V3::from_array(position).is_finite()
                        && color.iter().all(|c| c.is_finite() && *c >= 0.0)
                }
                Light::Directional { direction, color } => {
                    let d = V3::from_array(direction);
                    d.is_finite()
                        && d.length() > 0.0
                        && color.iter().all(|c| c.is_finite() && *c >= 0.0)
                }
            };
            ensure_value!(
                ok,
                "lights",
                "finite positions, non-zero directions and non-negative colours",
                format!("{l:?}")
            );
        }
        Ok(())
    }
}

/// A scalar field on its own lattice over the volume's bounds (a cache).
#[derive(Debug, Clone)]
pub struct Field {
    pub data: Vec<f32>,
    pub dims: [usize; 3],
    pub spacing: [f32; 3],
    pub origin: [f32; 3],
}

impl Field {
    /// A lattice of about `scale` times the volume's resolution spanning
    /// the same box (corners on corners).
    fn over<T: Scalar>(grid: &Grid<T>, scale: f32) -> Self {
        let d = grid.dims();
        let dims = d.map(|n| (((n as f32) * scale).round() as usize).clamp(2.min(n), n));
        let b = grid.bounds();
        let ext = (b.hi - b.lo).to_array();
        let spacing = [0, 1, 2].map(|a| {
            if dims[a] > 1 {
                ext[a] / (dims[a] - 1) as f32
            } else {
                grid.spacing().to_array()[a]
            }
        });
        Self {
            data: vec![0.0; dims[0] * dims[1] * dims[2]],
            dims,
            spacing,
            origin: b.lo.to_array(),
        }
    }

    pub fn grid(&self) -> Grid<'_, f32> {
        Grid::new(&self.data, self.dims, self.spacing, self.origin).expect("valid by construction")
    }

    /// Fill every lattice point from its world position, planes in parallel.
    fn fill(&mut self, cancel: &Cancel, f: impl Fn(V3) -> f32 + Sync) -> Result<()> {
        let [nx, ny, _] = self.dims;
        let (sp, or) = (V3::from_array(self.spacing), V3::from_array(self.origin));
        self.data
            .par_chunks_mut(nx * ny)
            .enumerate()
            .try_for_each(|(k, plane)| {
                cancel.check()?;
                for j in 0..ny {
                    for i in 0..nx {
                        let p = or + V3::new(i as f32, j as f32, k as f32).mul_elem(sp);
                        plane[j * nx + i] = f(p);
                    }
                }
                Ok(())
            })
    }

    /// Trilinear sample at world position `p`.
    #[inline(always)]
    pub fn sample(&self, p: V3) -> f32 {
        let g = self.grid();
        g.trilinear(g.to_voxel(p))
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

/// The caches of the illumination models (see the module docs).
#[derive(Debug, Default)]
pub struct Caches {
    /// (TF version, σ_t per voxel, its SAT)
    extinction: Option<(u64, Field, Arc<Sat3>)>,
    /// (TF version, radius, σ̄_t per voxel)
    ambient: Option<(u64, f32, Field)>,
    /// (TF version, radius, scale, occlusion factor)
    occlusion: Option<(u64, f32, f32, Field)>,
    /// One transmittance field per light.
    transmittance: Option<(LightKey, Vec<Field>)>,
    /// One radiance field per light.
    radiance: Option<(LightKey, Vec<Field>)>,
    /// (g, table slice)
    slice: Option<(f32, Arc<PhaseSlice>)>,
    pub stats: IllumStats,
}

/// What a per-light cache was built from (`g` and `radius` only matter to
/// the radiance cache, `step` only to the transmittance; unused ones are 0).
#[derive(Debug, Clone, PartialEq)]
struct LightKey {
    tf_version: u64,
    lights: Vec<Light>,
    scale: f32,
    step: f32,
    g: f32,
    radius: f32,
}

/// The cache views one render needs.
pub struct Prepared<'a> {
    pub illum: &'a Illumination,
    pub extinction: &'a Field,
    pub ambient: Option<&'a Field>,
    pub occlusion: Option<&'a Field>,
    pub transmittance: &'a [Field],
    pub radiance: &'a [Field],
    pub slice: Option<&'a PhaseSlice>,
    /// Ambient radius in world units.
    pub radius_world: f32,
}

/// Half-side (in units of the radius) of the cube with the volume of the
/// unit sphere: the SAT stand-in for the sphere S_r (Eq. 4.8).
pub fn cube_half_side() -> f32 {
    (std::f32::consts::PI / 6.0).cbrt()
}

/// Box average of σ_t over the cube of half-side `half` (world) around `p`.
fn box_average<T: Scalar>(sat: &Sat3, grid: &Grid<T>, p: V3, half: f32) -> f32 {
    let u = grid.to_voxel(p);
    let h = V3::new(half, half, half).div_elem(grid.spacing());
    let sum = sat.box_sum((u - h).to_array(), (u + h).to_array());
    (sum / (8.0 * h.x as f64 * h.y as f64 * h.z as f64)) as f32
}

impl Caches {
    pub fn new() -> Self {
        Self::default()
    }

    /// A built cache by name (`extinction`, `ambient_extinction`,
    /// `occlusion`, `transmittance`, `radiance`; the last two per light).
    pub fn field(&self, name: &str, light: usize) -> Option<&Field> {
        match name {
            "extinction" => self.extinction.as_ref().map(|c| &c.1),
            "ambient_extinction" => self.ambient.as_ref().map(|c| &c.2),
            "occlusion" => self.occlusion.as_ref().map(|c| &c.3),
            "transmittance" => self.transmittance.as_ref().and_then(|c| c.1.get(light)),
            "radiance" => self.radiance.as_ref().and_then(|c| c.1.get(light)),
            _ => None,
        }
    }

    /// Build what `illum` needs for the current transfer function
    /// (`tf_version`, classified by `lut`); reuse everything else.
    pub fn prepare<'a, T: Scalar>(
        &'a mut self,
        grid: &Grid<T>,
        lut: &Lut,
        tf_version: u64,
        illum: &'a Illumination,
        table: Option<&AmbientTable>,
        cancel: &Cancel,
    ) -> Result<Prepared<'a>> {
        illum.validate()?;
        let radius_world = illum.radius * grid.min_spacing();
        let scale = illum.cache_scale;
        // σ_t per voxel (pre-classified) and its SAT.
        if !matches!(&self.extinction, Some((v, _, _)) if *v == tf_version) {
            let mut f = Field::over(grid, 1.0);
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
            let sat = Arc::new(Sat3::new(&f.data, f.dims));
            self.extinction = Some((tf_version, f, sat));
            self.stats.extinction_builds += 1;
        }
        let (_, ext, sat) = self.extinction.as_ref().expect("built above");
        let needs_ambient = illum.model == Model::Ambient;
        let half = radius_world * cube_half_side();
        if needs_ambient
            && !matches!(&self.ambient, Some((v, r, _)) if *v == tf_version && *r == illum.radius)
        {
            let mut f = Field::over(grid, 1.0);
            f.fill(cancel, |p| box_average(sat, grid, p, half))?;
            self.ambient = Some((tf_version, illum.radius, f));
            self.stats.ambient_extinction_builds += 1;
        }
        let needs_ao = illum.model == Model::Ao || (needs_ambient && illum.ao_fill > 0.0);
        if needs_ao
            && !matches!(&self.occlusion, Some((v, r, s, _))
                if *v == tf_version && *r == illum.radius && *s == scale)
        {
            // Schlegel et al.: optical depth through three nested cubic
            // shells, each with its mean extinction.
            const SHELLS: usize = 3;
            let mut f = Field::over(grid, scale);
            f.fill(cancel, |p| {
                let mut depth = 0.0f64;
                let (mut inner_sum, mut inner_vol) = (0.0f64, 0.0f64);
                for s in 1..=SHELLS {
                    let h = half * s as f32 / SHELLS as f32;
                    let hv = V3::new(h, h, h).div_elem(grid.spacing());
                    let u = grid.to_voxel(p);
                    let sum = sat.box_sum((u - hv).to_array(), (u + hv).to_array());
                    let vol = 8.0 * hv.x as f64 * hv.y as f64 * hv.z as f64;
                    let mean = (sum - inner_sum) / (vol - inner_vol);
                    depth += mean * (radius_world / SHELLS as f32) as f64;
                    (inner_sum, inner_vol) = (sum, vol);
                }
                (-depth).exp() as f32
            })?;
            self.occlusion = Some((tf_version, illum.radius, scale, f));
            self.stats.occlusion_builds += 1;
        }
        let bounds = grid.bounds();
        let key = LightKey {
            tf_version,
            lights: illum.lights.clone(),
            scale,
            step: illum.shadow_step,
            g: 0.0,
            radius: 0.0,
        };
        if illum.model == Model::Shadow && !matches!(&self.transmittance, Some((k, _)) if *k == key)
        {
            let h = illum.shadow_step * grid.min_spacing();
            let sigma = ext.grid();
            let mut fields = Vec::new();
            for light in &illum.lights {
                let mut f = Field::over(grid, scale);
                f.fill(cancel, |p| {
                    transmittance(&sigma, light.start(p, &bounds), p, h)
                })?;
                fields.push(f);
            }
            self.transmittance = Some((key, fields));
            self.stats.transmittance_builds += 1;
        }
        if needs_ambient {
            let table = table.ok_or_else(|| crate::Error::Value {
                arg: "table",
                expected: "a pre-integrated ambient table for the ambient model".into(),
                got: "none".into(),
            })?;
            if !matches!(&self.slice, Some((g, _)) if *g == illum.g) {
                self.slice = Some((illum.g, Arc::new(table.slice(illum.g))));
            }
            let slice = self.slice.as_ref().expect("built above").1.clone();
            let key = LightKey {
                tf_version,
                lights: illum.lights.clone(),
                scale,
                step: 0.0,
                g: illum.g,
                radius: illum.radius,
            };
            if !matches!(&self.radiance, Some((k, _)) if *k == key) {
                let amb = &self.ambient.as_ref().expect("built above").2;
                let step = 2.0 * radius_world;
                let mut fields = Vec::new();
                for light in &illum.lights {
                    let mut f = Field::over(grid, scale);
                    f.fill(cancel, |p| {
                        tube_march(amb, &slice, light.start(p, &bounds), p, step, radius_world)
                    })?;
                    fields.push(f);
                }
                self.radiance = Some((key, fields));
                self.stats.radiance_builds += 1;
            }
        }
        let ext = &self.extinction.as_ref().expect("built above").1;
        Ok(Prepared {
            illum,
            extinction: ext,
            ambient: needs_ambient.then(|| &self.ambient.as_ref().expect("built").2),
            occlusion: if needs_ao {
                self.occlusion.as_ref().map(|o| &o.3)
            } else {
                None
            },
            transmittance: match (&self.transmittance, illum.model) {
                (Some(t), Model::Shadow) => &t.1,
                _ => &[],
            },
            radiance: match (&self.radiance, illum.model) {
                (Some(r), Model::Ambient) => &r.1,
                _ => &[],
            },
            slice: if needs_ambient {
                self.slice.as_ref().map(|s| &*s.1)
            } else {
                None
            },
            radius_world,
        })
    }
}

/// Transmittance from `from` to `to` through the σ_t field: midpoint rule
/// with steps of at most `h`, stopping once it is below 1e-4.
pub fn transmittance(sigma: &Grid<f32>, from: V3, to: V3, h: f32) -> f32 {
    let d = to - from;
    let len = d.length();
    if len <= 0.0 {
        return 1.0;
    }
    let n = (len / h).ceil().max(1.0) as usize;
    let dt = len / n as f32;
    let du = sigma.to_voxel(from + d * (0.5 / n as f32));
    let step = d.div_elem(sigma.spacing()) * (1.0 / n as f32);
    let mut depth = 0.0f32;
    for i in 0..n {
        depth += sigma.trilinear(du + step * i as f32);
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
    let g = ambient.grid();
    let mut lf = 1.0f32;
    for i in 0..k {
        let p = x0 + dir * (i as f32 * step);
        lf *= slice.forward(radius * g.trilinear(g.to_voxel(p)));
        if lf < 1e-6 {
            return 0.0;
        }
    }
    let pk = x0 + dir * (k as f32 * step);
    let next = lf * slice.forward(radius * g.trilinear(g.to_voxel(pk)));
    (1.0 - eta) * lf + eta * next
}
