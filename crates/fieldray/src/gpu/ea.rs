//! The emission–absorption ray caster on the GPU (`ea.wgsl`): the frame
//! comes from the render core as plain data ([`EaFrame`]: the same tables,
//! normals and occupancy the CPU path uses), and this module keeps their
//! device copies, each uploaded again only when its key changes.

use super::illum::{DeviceCaches, IllumFrame};
use super::interval::{DeviceIntervals, IntervalFrame};
use super::volume::{as_bytes, floats, put4, texture_3d, upload, VolumeTexture};
use super::{Gpu, MAX_LIGHTS};
use crate::cache::Keyed;
use crate::camera::{Camera, Projection};
use crate::cancel::Cancel;
use crate::grid::{Grid, Scalar};
use crate::normals::NormalVolume;
use crate::transfer::Classify;
use crate::{Error, Result};
use std::sync::Arc;

const SHADER: &str = include_str!("ea.wgsl");

/// Bytes of `illum.wgsl`'s uniform block.
const ILLUM_PARAMS: u64 = 384;

/// The volume and its gradient directions read through the texture unit's
/// trilinear filter.
const FILTERED: &str = "
fn value(u: vec3f) -> f32 {
    let n = vec3f(P.dims.xyz);
    let c = clamp(u, vec3f(0.0), n - 1.0);
    return textureSampleLevel(volume, linear, (c + 0.5) / n, 0.0).r * P.hi.w;
}

// The gradient direction (not renormalized), as NormalVolume::sample.
fn normal(u: vec3f) -> vec3f {
    let n = vec3f(P.dims.xyz);
    let c = clamp(u, vec3f(0.0), n - 1.0);
    return textureSampleLevel(normals, linear, (c + 0.5) / n, 0.0).xyz;
}";

/// The volume and its gradient directions interpolated by hand (exactly,
/// or a format the device cannot filter), in the order of
/// `grid::interpolate_cell`.
const MANUAL: &str = "
// The cell of u (clamped to the grid) and the fractions within it.
fn cell_of(u: vec3f) -> array<vec3f, 2> {
    let n = vec3i(P.dims.xyz);
    let c = clamp(u, vec3f(0.0), vec3f(n - 1));
    let i = min(vec3i(c), n - 2);
    return array<vec3f, 2>(vec3f(i), c - vec3f(i));
}

fn lerp_cell(v: array<vec4f, 8>, a: vec3f) -> vec4f {
    let c00 = v[0] + a.x * (v[1] - v[0]);
    let c10 = v[2] + a.x * (v[3] - v[2]);
    let c01 = v[4] + a.x * (v[5] - v[4]);
    let c11 = v[6] + a.x * (v[7] - v[6]);
    let c0 = c00 + a.y * (c10 - c00);
    let c1 = c01 + a.y * (c11 - c01);
    return c0 + a.z * (c1 - c0);
}

fn value(u: vec3f) -> f32 {
    let ca = cell_of(u);
    let i = vec3i(ca[0]);
    var v: array<vec4f, 8>;
    for (var k = 0; k < 8; k++) {
        v[k] = vec4f(texel_value(textureLoad(volume, i + vec3i(k & 1, (k >> 1) & 1, k >> 2), 0).r));
    }
    return lerp_cell(v, ca[1]).r;
}

fn normal(u: vec3f) -> vec3f {
    let ca = cell_of(u);
    let i = vec3i(ca[0]);
    var v: array<vec4f, 8>;
    for (var k = 0; k < 8; k++) {
        v[k] = textureLoad(normals, i + vec3i(k & 1, (k >> 1) & 1, k >> 2), 0);
    }
    return lerp_cell(v, ca[1]).xyz;
}";

/// Which kernel renders a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kernel {
    Ea = 0,
    Illuminated = 1,
    Interval = 2,
}

/// The part of a frame its optical model adds to its [`EaFrame`] (named
/// apart from [`crate::render::Model`], the model a user asks for).
pub(crate) enum ModelFrame<'a> {
    Ea,
    Illuminated(&'a IllumFrame<'a>),
    Interval(&'a IntervalFrame<'a>),
}

impl ModelFrame<'_> {
    fn kernel(&self) -> Kernel {
        match self {
            ModelFrame::Ea => Kernel::Ea,
            ModelFrame::Illuminated(_) => Kernel::Illuminated,
            ModelFrame::Interval(_) => Kernel::Interval,
        }
    }
}

/// Blinn–Phong as the shader takes it: unit vectors toward the lights.
pub(crate) struct Light {
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
    pub head_light: bool,
    pub lights: Vec<([f32; 3], [f32; 3])>,
}

/// One frame, as the render core describes it.
pub(crate) struct EaFrame<'a> {
    pub camera: &'a Camera,
    pub width: usize,
    pub height: usize,
    /// `[x0, y0, x1, y1]` of the full image.
    pub region: [usize; 4],
    /// The volume's box (world) and its spacing.
    pub bounds: ([f32; 3], [f32; 3], [f32; 3]),
    pub dt: f32,
    pub table: Classify<'a>,
    /// What the table was built from (transfer-function version, length).
    pub table_key: (u64, f32),
    pub light: Option<Light>,
    pub normals: Option<&'a NormalVolume>,
    /// The block occupancy (L∞ distances), its block size and its key.
    pub occupancy: Option<(&'a [u8], [usize; 3], usize, u64)>,
    /// Interpolate the volume in the kernel (else by the texture unit).
    pub exact: bool,
    pub early_termination: f32,
    pub background: [f32; 4],
    pub jitter: bool,
    pub seed: u64,
    pub exposure: f32,
}

/// The device copies of one volume and of what its frames last used.
pub(crate) struct EaCaches {
    gpu: Arc<Gpu>,
    volume: VolumeTexture,
    dims: [usize; 3],
    /// Key: (TF version, length, pre-integrated).
    table: Keyed<(u64, u32, bool), wgpu::TextureView>,
    normals: Keyed<(), wgpu::TextureView>,
    occupancy: Keyed<u64, wgpu::TextureView>,
    /// Bound where a frame does not shade or skip.
    dummy_normals: wgpu::TextureView,
    dummy_occupancy: wgpu::TextureView,
    sampler: wgpu::Sampler,
    layout: wgpu::BindGroupLayout,
    /// Compiled on first use, `[exact][kernel]`: by the texture unit's
    /// filter or exact, for each [`Kernel`].
    pipelines: [[Option<wgpu::ComputePipeline>; 3]; 2],
    /// The illuminated and interval kernels' group 1 (made on first use).
    layouts: [Option<wgpu::BindGroupLayout>; 3],
    /// The device copies of the illumination caches and of the interval
    /// model's inputs.
    illum: DeviceCaches,
    intervals: DeviceIntervals,
    /// The last frame's uniform, pixel and read-back buffers, kept for the
    /// next frame of as many bytes (an interactive loop allocates nothing).
    frame: Option<FrameBuffers>,
}

struct FrameBuffers {
    bytes: u64,
    uniform: wgpu::Buffer,
    /// The illuminated or interval kernel's uniform block.
    model_uniform: wgpu::Buffer,
    pixels: wgpu::Buffer,
    staging: wgpu::Buffer,
}

impl std::fmt::Debug for EaCaches {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EaCaches")
            .field("gpu", &self.gpu.info.name)
            .field("dims", &self.dims)
            .finish()
    }
}

fn layout(gpu: &Gpu, filterable: bool) -> wgpu::BindGroupLayout {
    use wgpu::{BindingType as B, ShaderStages as S, TextureSampleType as T};
    let texture = |binding, sample_type, dim| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: S::COMPUTE,
        ty: B::Texture {
            sample_type,
            view_dimension: dim,
            multisampled: false,
        },
        count: None,
    };
    let d3 = wgpu::TextureViewDimension::D3;
    gpu.device
        .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("ea"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: S::COMPUTE,
                    ty: B::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                texture(1, T::Float { filterable }, d3),
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: S::COMPUTE,
                    ty: B::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
                texture(
                    3,
                    T::Float { filterable: false },
                    wgpu::TextureViewDimension::D2,
                ),
                texture(4, T::Float { filterable: true }, d3),
                texture(5, T::Uint, d3),
                wgpu::BindGroupLayoutEntry {
                    binding: 6,
                    visibility: S::COMPUTE,
                    ty: B::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only: false },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
            ],
        })
}

impl EaCaches {
    /// Upload `grid` to the shared device.
    pub(crate) fn new<T: Scalar>(grid: &Grid<T>) -> Result<Self> {
        let gpu = Gpu::shared()?;
        let volume = VolumeTexture::new(&gpu, grid)?;
        let filterable = volume.filterable;
        let (layout, sampler) = gpu.memo(&format!("ea layout, filterable {filterable}"), || {
            gpu.checked("ea layout", || {
                let sampler = gpu.device.create_sampler(&wgpu::SamplerDescriptor {
                    label: Some("trilinear"),
                    address_mode_u: wgpu::AddressMode::ClampToEdge,
                    address_mode_v: wgpu::AddressMode::ClampToEdge,
                    address_mode_w: wgpu::AddressMode::ClampToEdge,
                    mag_filter: wgpu::FilterMode::Linear,
                    min_filter: wgpu::FilterMode::Linear,
                    ..Default::default()
                });
                (layout(&gpu, filterable), sampler)
            })
        })?;
        let dummy_normals = texture_3d(
            &gpu,
            [1, 1, 1],
            wgpu::TextureFormat::Rgba8Snorm,
            4,
            &[0; 4],
            "no normals",
        )?;
        let dummy_occupancy = texture_3d(
            &gpu,
            [1, 1, 1],
            wgpu::TextureFormat::R8Uint,
            1,
            &[0],
            "no occupancy",
        )?;
        Ok(Self {
            gpu,
            volume,
            dims: grid.dims(),
            table: Keyed::default(),
            normals: Keyed::default(),
            occupancy: Keyed::default(),
            dummy_normals,
            dummy_occupancy,
            sampler,
            layout,
            pipelines: Default::default(),
            layouts: Default::default(),
            illum: DeviceCaches::default(),
            intervals: DeviceIntervals::default(),
            frame: None,
        })
    }

    /// The pipeline of `kernel` that interpolates by the texture unit
    /// (where the format filters) or `exact`ly, compiled on first use.
    fn pipeline(&mut self, exact: bool, kernel: Kernel) -> Result<&wgpu::ComputePipeline> {
        let exact = exact || !self.volume.filterable;
        let k = kernel as usize;
        let gpu = &self.gpu;
        if kernel != Kernel::Ea && self.layouts[k].is_none() {
            // Group 1: a uniform block and the model's storage buffers.
            let storage = if kernel == Kernel::Interval { 5 } else { 3 };
            self.layouts[k] =
                Some(gpu.memo(&format!("model layout, {storage} buffers"), || {
                    gpu.checked("frame layout", || gpu.uniform_and_storage("model", storage))
                })?);
        }
        let slot = &mut self.pipelines[exact as usize][k];
        if slot.is_none() {
            let groups = [Some(&self.layout), self.layouts[k].as_ref()];
            let key = format!(
                "ea pipeline {kernel:?}, exact {exact}, filterable {}",
                self.volume.filterable
            );
            let p = gpu.memo(&key, || {
                gpu.checked("ea pipeline", || {
                    let mut source =
                        SHADER.replace("//SAMPLE//", if exact { MANUAL } else { FILTERED });
                    match kernel {
                        Kernel::Ea => {}
                        Kernel::Illuminated => source.push_str(&super::illum::shader()),
                        Kernel::Interval => source.push_str(super::interval::SHADER),
                    }
                    let module = gpu
                        .device
                        .create_shader_module(wgpu::ShaderModuleDescriptor {
                            label: Some("ea"),
                            source: wgpu::ShaderSource::Wgsl(source.into()),
                        });
                    let pl = gpu
                        .device
                        .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                            label: Some("ea"),
                            bind_group_layouts: &groups[..1 + (kernel != Kernel::Ea) as usize],
                            immediate_size: 0,
                        });
                    gpu.device
                        .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                            label: Some("ea"),
                            layout: Some(&pl),
                            module: &module,
                            entry_point: Some(match kernel {
                                Kernel::Ea => "main",
                                Kernel::Illuminated => "illuminated",
                                Kernel::Interval => "interval",
                            }),
                            compilation_options: Default::default(),
                            cache: None,
                        })
                })
            })?;
            *slot = Some(p);
        }
        match slot {
            Some(p) => Ok(p),
            None => unreachable!("compiled above"),
        }
    }

    /// How often each illumination cache was built on the device.
    pub(crate) fn illum_stats(&self) -> crate::illum::IllumStats {
        self.illum.stats()
    }

    /// Whether these copies are on the shared device as it is now (a lost
    /// device is replaced, and everything on it must be uploaded again).
    pub(crate) fn current(&self) -> bool {
        Gpu::shared().is_ok_and(|g| Arc::ptr_eq(&g, &self.gpu))
    }

    /// Render `f.region` into premultiplied RGBA, row-major.
    /// With `model`, the illumination model's frame (its classification
    /// is `f.table`'s per-step table) or the interval model's.
    pub(crate) fn render(
        &mut self,
        f: &EaFrame,
        model: ModelFrame,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        let out = self.render_once(f, model, cancel);
        if out.is_err() {
            self.frame = None; // (made again for the next frame)
        }
        out
    }

    fn render_once(&mut self, f: &EaFrame, model: ModelFrame, cancel: &Cancel) -> Result<Vec<f32>> {
        cancel.check()?;
        let kernel = model.kernel();
        self.pipeline(f.exact, kernel)?;
        let gpu = self.gpu.clone();
        let [x0, y0, x1, y1] = f.region;
        let (rw, rh) = (x1 - x0, y1 - y0);
        let bytes = (rw * rh * 16) as u64;
        let max = gpu.largest_buffer();
        if bytes > max {
            return Err(Error::Device(format!(
                "size: a {rw}x{rh}-pixel frame ({bytes} bytes) exceeds the GPU's largest \
                 buffer ({max} bytes, {}); render it in parts with region=, or use \
                 device=\"cpu\"",
                gpu.info.name
            )));
        }
        let preint = matches!(f.table, Classify::Preintegrated(_));
        let (lo, scale, entries) = match f.table {
            Classify::Steps(t) => {
                let (lo, scale, e) = t.raw();
                (lo, scale, e.len())
            }
            Classify::Preintegrated(t) => {
                let (lo, scale, n, _) = t.raw();
                (lo, scale, n)
            }
        };
        let key = (f.table_key.0, f.table_key.1.to_bits(), preint);
        let table = self.table.get_or_build(key, || match f.table {
            Classify::Steps(t) => table_2d(&gpu, t.raw().2, entries, 1),
            Classify::Preintegrated(t) => table_2d(&gpu, t.raw().3, entries, entries),
        })?;
        let normals = match f.normals {
            Some(nv) => self.normals.get_or_build((), || {
                texture_3d(
                    &gpu,
                    self.dims,
                    wgpu::TextureFormat::Rgba8Snorm,
                    4,
                    as_bytes(nv.raw()),
                    "normals",
                )
            })?,
            None => &self.dummy_normals,
        };
        let (occupancy, block) = match f.occupancy {
            Some((occ, dims, block, key)) => (
                self.occupancy.get_or_build(key, || {
                    texture_3d(&gpu, dims, wgpu::TextureFormat::R8Uint, 1, occ, "occupancy")
                })?,
                block,
            ),
            None => (&self.dummy_occupancy, 1),
        };
        let exact = f.exact || !self.volume.filterable;
        let Some(pipeline) = self.pipelines[exact as usize][kernel as usize].as_ref() else {
            unreachable!("compiled above")
        };
        let params = params(
            f,
            self.dims,
            self.volume.value_scale,
            lo,
            scale,
            entries,
            block,
        );
        if self.frame.as_ref().is_none_or(|fb| fb.bytes != bytes) {
            self.frame = None;
            self.frame = Some(gpu.checked("frame buffers", || FrameBuffers {
                bytes,
                uniform: gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("ea params"),
                    size: params.len() as u64,
                    usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                model_uniform: gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("model params"),
                    size: ILLUM_PARAMS.max(super::interval::PARAMS),
                    usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                pixels: gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("pixels"),
                    size: bytes,
                    usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                staging: gpu.staging(bytes),
            })?);
        }
        let Some(fb) = self.frame.as_ref() else {
            unreachable!("made above")
        };
        let layout = self.layouts[kernel as usize].as_ref();
        let group = |params: &[u8], rest: &[wgpu::BindGroupEntry]| {
            let Some(layout) = layout else {
                unreachable!("made with the pipeline")
            };
            gpu.checked("frame group", || {
                gpu.queue.write_buffer(&fb.model_uniform, 0, params);
                let mut entries = vec![entry(0, fb.model_uniform.as_entire_binding())];
                entries.extend(rest.iter().cloned());
                gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("model"),
                    layout,
                    entries: &entries,
                })
            })
        };
        let model_group = match model {
            ModelFrame::Ea => None,
            ModelFrame::Illuminated(il) => {
                let bound = self.illum.prepare(&gpu, &self.volume, il, cancel)?;
                Some(group(&bound.params(il), &bound.entries())?)
            }
            ModelFrame::Interval(iv) => {
                let bound = self.intervals.prepare(&gpu, iv, f.table_key.0)?;
                Some(group(&bound.params, &bound.entries())?)
            }
        };
        gpu.checked("render", || {
            gpu.queue.write_buffer(&fb.uniform, 0, &params);
            let bind = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("ea"),
                layout: &self.layout,
                entries: &[
                    entry(0, fb.uniform.as_entire_binding()),
                    entry(1, wgpu::BindingResource::TextureView(&self.volume.view)),
                    entry(2, wgpu::BindingResource::Sampler(&self.sampler)),
                    entry(3, wgpu::BindingResource::TextureView(table)),
                    entry(4, wgpu::BindingResource::TextureView(normals)),
                    entry(5, wgpu::BindingResource::TextureView(occupancy)),
                    entry(6, fb.pixels.as_entire_binding()),
                ],
            });
            let mut enc = gpu
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, &bind, &[]);
                if let Some(g) = &model_group {
                    pass.set_bind_group(1, g, &[]);
                }
                pass.dispatch_workgroups(rw.div_ceil(8) as u32, rh.div_ceil(8) as u32, 1);
            }
            // The read-back copy in the same submission.
            enc.copy_buffer_to_buffer(&fb.pixels, 0, &fb.staging, 0, bytes);
            gpu.queue.submit([enc.finish()]);
        })?;
        let raw = gpu.map_read(&fb.staging, bytes)?;
        cancel.check()?;
        Ok(floats(&raw))
    }
}

fn entry(binding: u32, resource: wgpu::BindingResource<'_>) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry { binding, resource }
}

/// A table of `[f32; 4]` as a `width × height` `rgba32float` texture
/// (read texel by texel: the shader interpolates as the CPU does).
fn table_2d(
    gpu: &Gpu,
    data: &[[f32; 4]],
    width: usize,
    height: usize,
) -> Result<wgpu::TextureView> {
    let max = gpu.limits().max_texture_dimension_2d as usize;
    if width > max || height > max {
        return Err(Error::Device(format!(
            "transfer function: a {width}x{height} table exceeds the GPU's 2D texture limit \
             of {max}; use device=\"cpu\""
        )));
    }
    upload(
        gpu,
        wgpu::TextureDimension::D2,
        [width, height, 1],
        wgpu::TextureFormat::Rgba32Float,
        16,
        as_bytes(data),
        "transfer function table",
    )
}

/// The uniform block of `ea.wgsl` (`Params`), little-endian.
#[allow(clippy::too_many_arguments)]
fn params(
    f: &EaFrame,
    dims: [usize; 3],
    value_scale: f32,
    lo: f32,
    scale: f32,
    entries: usize,
    block: usize,
) -> Vec<u8> {
    let c = f.camera;
    let ortho = matches!(c.projection, Projection::Orthographic { .. });
    let half = c.half_height();
    let mut v: Vec<u8> = Vec::with_capacity(480);
    let mut vec4 = |a: [f32; 4]| put4(&mut v, a);
    let aspect = f.width as f32 / f.height as f32;
    let (flo, fhi, sp) = f.bounds;
    vec4([c.eye.x, c.eye.y, c.eye.z, half]);
    vec4([c.forward.x, c.forward.y, c.forward.z, aspect]);
    vec4([c.right.x, c.right.y, c.right.z, f.dt]);
    vec4([c.up.x, c.up.y, c.up.z, 1.0 - f.early_termination]);
    vec4([flo[0], flo[1], flo[2], f.exposure]);
    vec4([fhi[0], fhi[1], fhi[2], value_scale]);
    vec4([sp[0], sp[1], sp[2], lo]);
    let b = f.background;
    vec4([b[0] * b[3], b[1] * b[3], b[2] * b[3], b[3]]);
    let l = f.light.as_ref();
    vec4([
        scale,
        (entries - 1) as f32,
        l.map_or(0.0, |l| l.ambient),
        l.map_or(0.0, |l| l.diffuse),
    ]);
    vec4([
        l.map_or(0.0, |l| l.specular),
        l.map_or(1.0, |l| l.shininess),
        0.0,
        0.0,
    ]);
    let lights: &[([f32; 3], [f32; 3])] = l.map_or(&[], |l| &l.lights);
    for i in 0..MAX_LIGHTS {
        let d = lights.get(i).map_or([0.0; 3], |x| x.0);
        vec4([d[0], d[1], d[2], 0.0]);
    }
    for i in 0..MAX_LIGHTS {
        let col = lights.get(i).map_or([0.0; 3], |x| x.1);
        vec4([col[0], col[1], col[2], 0.0]);
    }
    let mut flags = 0u32;
    for (on, bit) in [
        (ortho, 1),
        (f.jitter, 2),
        (l.is_some(), 4),
        (l.is_some_and(|l| l.head_light), 8),
        (f.occupancy.is_some(), 16),
        (matches!(f.table, Classify::Preintegrated(_)), 32),
    ] {
        if on {
            flags |= bit;
        }
    }
    let [x0, y0, x1, y1] = f.region;
    let seed = crate::rng::pcg_hash(crate::rng::pcg_hash(
        f.seed as u32 ^ crate::rng::pcg_hash((f.seed >> 32) as u32),
    ));
    let mut uvec4 = |a: [u32; 4]| put4(&mut v, a);
    uvec4([f.width as u32, f.height as u32, x0 as u32, y0 as u32]);
    uvec4([
        (x1 - x0) as u32,
        (y1 - y0) as u32,
        lights.len().min(MAX_LIGHTS) as u32,
        flags,
    ]);
    uvec4([dims[0] as u32, dims[1] as u32, dims[2] as u32, seed]);
    uvec4([block as u32, 0, 0, 0]);
    v
}
