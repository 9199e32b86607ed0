//! The illumination models of ch. 4 on the GPU (`illum.wgsl`, run by the
//! emission–absorption frame machinery of [`super::ea`]): the shadow, AO
//! and ambient models' caches as storage buffers, read in the CPU's
//! trilinear order, each uploaded again only when what it was built from
//! changes.

use super::volume::as_bytes;
use super::{Gpu, MAX_LIGHTS};
use crate::illum::table::PhaseSlice;
use crate::illum::{Field, Kind, SceneLight};
use crate::{Error, Result};

pub(crate) const SHADER: &str = include_str!("illum.wgsl");

/// One illuminated frame's model, as the render core prepared it.
pub(crate) struct IllumFrame<'a> {
    pub kind: Kind,
    /// The model's cache: transmittance per light (shadow), occlusion (AO),
    /// or `[r σ̄_t, L̄_d per light]` (ambient).
    pub field: &'a Field,
    /// The ambient model's fill-light occlusion.
    pub fill: Option<&'a Field>,
    /// The ambient model's phase slice.
    pub slice: Option<&'a PhaseSlice>,
    pub lights: &'a [SceneLight],
    pub radius_world: f32,
    pub albedo: f32,
    pub emission: f32,
    pub ao_fill: f32,
    pub g: f32,
    /// What the caches were built from (their device copies are kept
    /// while it is equal).
    pub key: Vec<u64>,
}

/// The device copies of one frame's caches.
pub(crate) struct IllumBuffers {
    field: wgpu::Buffer,
    fill: wgpu::Buffer,
    slice: wgpu::Buffer,
}

impl IllumBuffers {
    pub(crate) fn new(gpu: &Gpu, f: &IllumFrame) -> Result<Self> {
        let max = gpu.largest_buffer();
        let fields = [Some(f.field), f.fill];
        for field in fields.iter().flatten() {
            let bytes = (field.data.len() * 4) as u64;
            if bytes > max {
                return Err(Error::Device(format!(
                    "cache_scale: a light cache of {:?} points x {} channels ({bytes} bytes) \
                     exceeds the GPU's largest buffer ({max} bytes, {}); lower cache_scale or \
                     use device=\"cpu\"",
                    field.dims, field.channels, gpu.info.name
                )));
            }
        }
        let slice = f.slice.map_or(&[0.0f32][..], |s| s.raw().0);
        gpu.checked("illumination caches", || Self {
            field: gpu.storage(
                "light cache",
                as_bytes(&f.field.data),
                wgpu::BufferUsages::empty(),
            ),
            fill: gpu.storage(
                "fill occlusion",
                as_bytes(f.fill.map_or(&[0.0f32][..], |o| &o.data)),
                wgpu::BufferUsages::empty(),
            ),
            slice: gpu.storage("phase slice", as_bytes(slice), wgpu::BufferUsages::empty()),
        })
    }

    /// The entries of `illum.wgsl`'s group 1 after its uniform.
    pub(crate) fn entries(&self) -> [wgpu::BindGroupEntry<'_>; 3] {
        [(1, &self.field), (2, &self.fill), (3, &self.slice)].map(|(binding, b)| {
            wgpu::BindGroupEntry {
                binding,
                resource: b.as_entire_binding(),
            }
        })
    }
}

/// The layout of `illum.wgsl`'s group 1: a uniform and three read-only
/// storage buffers.
pub(crate) fn layout(gpu: &Gpu) -> wgpu::BindGroupLayout {
    let buffer = |binding, ty| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    };
    let read = wgpu::BufferBindingType::Storage { read_only: true };
    gpu.device
        .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("illumination"),
            entries: &[
                buffer(0, wgpu::BufferBindingType::Uniform),
                buffer(1, read),
                buffer(2, read),
                buffer(3, read),
            ],
        })
}

/// The uniform block of `illum.wgsl` (`Illum`), little-endian.
pub(crate) fn params(f: &IllumFrame) -> Vec<u8> {
    let mut v: Vec<u8> = Vec::with_capacity(384);
    let lattice = |field: Option<&Field>| match field {
        Some(x) => (
            [
                x.dims[0] as u32,
                x.dims[1] as u32,
                x.dims[2] as u32,
                x.channels as u32,
            ],
            x.origin,
            x.spacing.map(|s| 1.0 / s),
        ),
        None => ([2, 2, 2, 1], [0.0; 3], [1.0; 3]),
    };
    let (fd, flo, finv) = lattice(Some(f.field));
    let (od, olo, oinv) = lattice(f.fill);
    let put_u = |v: &mut Vec<u8>, a: [u32; 4]| a.iter().for_each(|x| v.extend(x.to_le_bytes()));
    let put_f = |v: &mut Vec<u8>, a: [f32; 4]| a.iter().for_each(|x| v.extend(x.to_le_bytes()));
    put_u(&mut v, fd);
    put_f(&mut v, [flo[0], flo[1], flo[2], f.radius_world]);
    put_f(&mut v, [finv[0], finv[1], finv[2], f.albedo]);
    put_u(&mut v, od);
    put_f(&mut v, [olo[0], olo[1], olo[2], f.ao_fill]);
    put_f(&mut v, [oinv[0], oinv[1], oinv[2], f.emission]);
    let (n_theta, n_tau, tau_scale) = f.slice.map_or((2, 2, 1.0), |s| {
        let (_, a, b, c) = s.raw();
        (a, b, c)
    });
    put_f(&mut v, [n_theta as f32, n_tau as f32, tau_scale, f.g]);
    let model = match f.kind {
        Kind::Shadow => 0,
        Kind::Ao => 1,
        Kind::Ambient => 2,
    };
    put_u(
        &mut v,
        [
            f.lights.len().min(MAX_LIGHTS) as u32,
            model,
            f.fill.is_some() as u32,
            0,
        ],
    );
    for i in 0..MAX_LIGHTS {
        let l = f.lights.get(i);
        let p = match l.map(|l| (l.point, l.dir)) {
            Some((Some(q), _)) => [q.x, q.y, q.z, 1.0],
            Some((None, d)) => [d.x, d.y, d.z, 0.0],
            None => [0.0; 4],
        };
        put_f(&mut v, p);
    }
    for i in 0..MAX_LIGHTS {
        let c = f.lights.get(i).map_or([0.0; 3], |l| l.color);
        put_f(&mut v, [c[0], c[1], c[2], 0.0]);
    }
    v
}
