//! The illumination models of ch. 4 on the GPU: their caches built by
//! `illum_caches.wgsl` (the CPU's [`crate::illum::Caches`], kernel for
//! loop body, each rebuilt only when what it depends on changes), and the
//! ray casting of `illum.wgsl`, run by the emission–absorption frame
//! machinery of [`super::ea`], reading them as storage buffers in the
//! CPU's trilinear order.

use super::volume::{as_bytes, put4, VolumeTexture};
use super::{Gpu, MAX_LIGHTS};
use crate::cache::Keyed;
use crate::cancel::Cancel;
use crate::grid::{Grid, Scalar};
use crate::illum::table::{AmbientTable, PhaseSlice};
use crate::illum::{cube_half_side, Field, IllumStats, Illumination, Kind, LightKey, SceneLight};
use crate::transfer::Lut;
use crate::{Error, Result};

/// The illuminated ray caster (appended to `ea.wgsl`), and the cache
/// kernels, each after the lattice and light helpers they share.
pub(crate) fn shader() -> String {
    [LATTICE, include_str!("illum.wgsl")].concat()
}

fn caches_shader() -> String {
    [LATTICE, include_str!("illum_caches.wgsl")].concat()
}

const LATTICE: &str = include_str!("lattice.wgsl");

/// A lattice over the volume's box ([`Field`]'s: points `origin + i ·
/// spacing`, `channels` values each, interleaved).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Lattice {
    pub dims: [usize; 3],
    pub channels: usize,
    pub origin: [f32; 3],
    pub spacing: [f32; 3],
}

impl Lattice {
    /// [`Field::over`]'s lattice at `scale` of a whole volume.
    pub(crate) fn over<T: Scalar>(grid: &Grid<T>, scale: f32, channels: usize) -> Self {
        let f = Field::over(grid, scale, 0);
        Self {
            dims: f.dims,
            channels,
            origin: f.origin,
            spacing: f.spacing,
        }
    }

    fn points(&self) -> usize {
        self.dims.iter().product()
    }

    fn bytes(&self) -> u64 {
        (self.points() * self.channels * 4) as u64
    }

    /// `illum_caches.wgsl`'s `Lattice` (and the head of `illum.wgsl`'s
    /// field descriptors).
    fn put(&self, v: &mut Vec<u8>) {
        let d = self.dims.map(|n| n as u32);
        put4(v, [d[0], d[1], d[2], self.channels as u32]);
        let (o, s) = (self.origin, self.spacing);
        put4(v, [o[0], o[1], o[2], 0.0]);
        put4(v, [1.0 / s[0], 1.0 / s[1], 1.0 / s[2], 0.0]);
        put4(v, [s[0], s[1], s[2], 0.0]);
    }
}

/// A cache on the device.
pub(crate) struct DeviceField {
    lattice: Lattice,
    buffer: wgpu::Buffer,
}

/// One illuminated frame's model, as the render core describes it.
pub(crate) struct IllumFrame<'a> {
    pub illum: &'a Illumination,
    pub lights: &'a [SceneLight],
    pub tf_version: u64,
    pub lut: &'a Lut,
    /// The ambient table and its version (the ambient model).
    pub table: Option<(u64, &'a AmbientTable)>,
    /// The volume's samples, the light caches' lattice (ambient) and the
    /// cache lattice at `cache_scale` (shadow, occlusion).
    pub voxels: Lattice,
    pub light: Lattice,
    pub cache: Lattice,
    /// The volume's box (world) and spacing.
    pub bounds: ([f32; 3], [f32; 3]),
    pub spacing: [f32; 3],
    pub radius_world: f32,
}

/// The illumination caches on the device, keyed as the CPU's.
#[derive(Default)]
pub(crate) struct DeviceCaches {
    /// σ_t per voxel. Key: TF version.
    extinction: Keyed<u64, DeviceField>,
    /// σ̄_t on the light lattice. Key: TF version, radius, lattice.
    ambient: Keyed<(u64, f32, [usize; 3]), DeviceField>,
    /// Occlusion at the cache lattice. Key: TF version, radius, scale.
    occlusion: Keyed<(u64, f32, f32), DeviceField>,
    transmittance: Keyed<LightKey, DeviceField>,
    /// `[r σ̄_t, L̄_d per light]` on the light lattice.
    radiance: Keyed<LightKey, DeviceField>,
    /// The phase slice `[θ][τ]` and its forward factors. Key: table
    /// version, g.
    slice: Keyed<(u64, f32), DeviceSlice>,
    kernels: Option<Kernels>,
    dummy: Option<wgpu::Buffer>,
}

/// A phase slice on the device: `4π L̄o` `[θ][τ]`, the forward factor
/// per τ, `[n_theta, n_tau]` and τ entries per unit.
struct DeviceSlice {
    values: wgpu::Buffer,
    forward: wgpu::Buffer,
    dims: [usize; 2],
    tau_scale: f32,
}

/// The compiled cache kernels.
#[derive(Clone)]
struct Kernels {
    extinction: wgpu::ComputePipeline,
    box_axis: wgpu::ComputePipeline,
    shell: wgpu::ComputePipeline,
    transmit: wgpu::ComputePipeline,
    resample: wgpu::ComputePipeline,
    shadow: wgpu::ComputePipeline,
    tube: wgpu::ComputePipeline,
    view: wgpu::ComputePipeline,
}

/// What one frame's ray caster reads.
pub(crate) struct Bound<'a> {
    field: &'a DeviceField,
    fill: Option<&'a DeviceField>,
    slice: Option<(&'a wgpu::Buffer, [usize; 2], f32)>,
    dummy: &'a wgpu::Buffer,
}

/// Dispatches into one encoder, one job each.
struct Jobs<'g> {
    gpu: &'g Gpu,
    cancel: &'g Cancel,
    /// `None` only while a flush swaps it.
    enc: Option<wgpu::CommandEncoder>,
}

/// The parameters of one cache kernel (`illum_caches.wgsl`'s `Job`).
#[derive(Clone, Copy)]
struct Job<'a> {
    out: Lattice,
    src: Lattice,
    a: [f32; 4],
    u: [u32; 4],
    frame: &'a IllumFrame<'a>,
}

impl Job<'_> {
    fn bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(320);
        self.out.put(&mut v);
        self.src.put(&mut v);
        put4(&mut v, self.a);
        put4(&mut v, self.u);
        let (lo, hi) = self.frame.bounds;
        put4(&mut v, [lo[0], lo[1], lo[2], 0.0]);
        put4(&mut v, [hi[0], hi[1], hi[2], 0.0]);
        put_lights(&mut v, self.frame.lights);
        v
    }
}

/// Each light as the kernels take it: a point light's position (w = 1),
/// a directional light's unit travel (w = 0).
fn put_lights(v: &mut Vec<u8>, lights: &[SceneLight]) {
    for i in 0..MAX_LIGHTS {
        let p = match lights.get(i).map(|l| (l.point, l.dir)) {
            Some((Some(q), _)) => [q.x, q.y, q.z, 1.0],
            Some((None, d)) => [d.x, d.y, d.z, 0.0],
            None => [0.0; 4],
        };
        put4(v, p);
    }
}

/// Lattice points per dispatch: a kernel's work is cut into chunks, each
/// waited for before the next with a check of the frame's cancel (a cache
/// at 512³ with a large radius or many lights would otherwise be one
/// dispatch of many seconds, past a GPU watchdog, and not cancellable).
const CHUNK: usize = 1 << 20;

impl<'g> Jobs<'g> {
    fn new(gpu: &'g Gpu, cancel: &'g Cancel) -> Self {
        Self {
            gpu,
            cancel,
            enc: Some(Self::encoder(gpu)),
        }
    }

    fn encoder(gpu: &Gpu) -> wgpu::CommandEncoder {
        gpu.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default())
    }

    /// Run `pipeline` over the points of `job.out` with these buffers
    /// bound (binding 0 is the job's uniform), chunk by chunk.
    fn run(
        &mut self,
        pipeline: &wgpu::ComputePipeline,
        job: &Job,
        buffers: &[(u32, wgpu::BindingResource<'_>)],
    ) -> Result<()> {
        let total = job.out.points();
        let mut start = 0;
        while start < total {
            let end = (start + CHUNK).min(total);
            self.dispatch(pipeline, job, buffers, start, end);
            if end < total {
                self.flush()?;
            }
            start = end;
        }
        Ok(())
    }

    fn dispatch(
        &mut self,
        pipeline: &wgpu::ComputePipeline,
        job: &Job,
        buffers: &[(u32, wgpu::BindingResource<'_>)],
        start: usize,
        end: usize,
    ) {
        let dev = &self.gpu.device;
        let mut u = job.u;
        (u[2], u[3]) = (end as u32, start as u32);
        let params = Job { u, ..*job }.bytes();
        let uniform = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("cache job"),
            size: params.len() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.gpu.queue.write_buffer(&uniform, 0, &params);
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: uniform.as_entire_binding(),
        }];
        entries.extend(
            buffers
                .iter()
                .map(|(binding, resource)| wgpu::BindGroupEntry {
                    binding: *binding,
                    resource: resource.clone(),
                }),
        );
        let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("cache job"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let groups = (end - start).div_ceil(64) as u32;
        let (gx, gy) = (groups.min(65535), groups.div_ceil(65535));
        let Some(enc) = self.enc.as_mut() else {
            unreachable!("an encoder between flushes")
        };
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(gx, gy.max(1), 1);
    }

    /// Submit what is recorded, wait for it, and check the cancel.
    fn flush(&mut self) -> Result<()> {
        if let Some(enc) = self.enc.replace(Self::encoder(self.gpu)) {
            self.gpu.queue.submit([enc.finish()]);
        }
        self.gpu
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| {
                Error::Device(format!(
                    "illumination caches: waiting for the GPU failed: {e}"
                ))
            })?;
        self.cancel.check()
    }

    fn submit(mut self) -> Result<()> {
        if let Some(enc) = self.enc.take() {
            self.gpu.queue.submit([enc.finish()]);
        }
        self.cancel.check()
    }
}

fn buffer(gpu: &Gpu, lattice: Lattice, label: &str) -> Result<wgpu::Buffer> {
    let bytes = lattice.bytes();
    let max = gpu.largest_buffer();
    if bytes > max {
        return Err(Error::Device(format!(
            "cache_scale: an illumination cache of {:?} points x {} channels ({bytes} bytes) \
             exceeds the GPU's largest buffer ({max} bytes, {}); lower cache_scale, render a \
             smaller volume or use device=\"cpu\"",
            lattice.dims, lattice.channels, gpu.info.name
        )));
    }
    Ok(gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(4),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    }))
}

fn whole(b: &wgpu::Buffer) -> wgpu::BindingResource<'_> {
    b.as_entire_binding()
}

impl Kernels {
    fn new(gpu: &Gpu, volume: &VolumeTexture) -> Result<Self> {
        let names = [
            "box_axis", "shell", "transmit", "resample", "shadow", "tube", "view",
        ];
        let source = caches_shader();
        let mut p = gpu.entry_points("illumination caches", &source, &names)?;
        gpu.checked("illumination cache kernels", || {
            // The extinction kernel reads the volume's texels: its layout
            // says whether the format filters (a derived one would claim it).
            let layout = extinction_layout(gpu, volume.filterable);
            let module = gpu
                .device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some("illumination caches"),
                    source: wgpu::ShaderSource::Wgsl(source.as_str().into()),
                });
            let pl = gpu
                .device
                .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("extinction"),
                    bind_group_layouts: &[Some(&layout)],
                    immediate_size: 0,
                });
            let extinction = gpu
                .device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some("extinction"),
                    layout: Some(&pl),
                    module: &module,
                    entry_point: Some("extinction"),
                    compilation_options: Default::default(),
                    cache: None,
                });
            let view = p.pop();
            let tube = p.pop();
            let shadow = p.pop();
            let resample = p.pop();
            let transmit = p.pop();
            let shell = p.pop();
            let box_axis = p.pop();
            match (box_axis, shell, transmit, resample, shadow, tube, view) {
                (
                    Some(box_axis),
                    Some(shell),
                    Some(transmit),
                    Some(resample),
                    Some(shadow),
                    Some(tube),
                    Some(view),
                ) => Self {
                    extinction,
                    box_axis,
                    shell,
                    transmit,
                    resample,
                    shadow,
                    tube,
                    view,
                },
                _ => unreachable!("one pipeline per entry point"),
            }
        })
    }
}

fn extinction_layout(gpu: &Gpu, filterable: bool) -> wgpu::BindGroupLayout {
    use wgpu::{BindingType as B, BufferBindingType as T};
    let buffer = |binding, ty| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: B::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    };
    gpu.device
        .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("extinction"),
            entries: &[
                buffer(0, T::Uniform),
                buffer(2, T::Storage { read_only: true }),
                buffer(3, T::Storage { read_only: false }),
                wgpu::BindGroupLayoutEntry {
                    binding: 4,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: B::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable },
                        view_dimension: wgpu::TextureViewDimension::D3,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        })
}

impl DeviceCaches {
    /// How often each cache was built on the device.
    pub(crate) fn stats(&self) -> IllumStats {
        IllumStats {
            extinction_builds: self.extinction.builds(),
            ambient_extinction_builds: self.ambient.builds(),
            occlusion_builds: self.occlusion.builds(),
            transmittance_builds: self.transmittance.builds(),
            radiance_builds: self.radiance.builds(),
        }
    }

    /// Build what `f`'s model needs (reusing everything else) and say what
    /// its ray caster reads.
    pub(crate) fn prepare<'s>(
        &'s mut self,
        gpu: &Gpu,
        volume: &VolumeTexture,
        f: &IllumFrame,
        cancel: &Cancel,
    ) -> Result<Bound<'s>> {
        let il = f.illum;
        if self.kernels.is_none() {
            let key = format!(
                "illumination cache kernels, filterable {}",
                volume.filterable
            );
            self.kernels = Some(gpu.memo(&key, || Kernels::new(gpu, volume))?);
            self.dummy = Some(gpu.checked("dummy", || {
                gpu.storage("none", &[0; 16], wgpu::BufferUsages::empty())
            })?);
        }
        let (Some(k), Some(dummy)) = (self.kernels.as_ref(), self.dummy.as_ref()) else {
            unreachable!("made above")
        };
        let tf = f.tf_version;
        let ext = self.extinction.get_or_build(tf, || {
            let (lo, scale, entries) = f.lut.raw();
            let sigma: Vec<f32> = entries.iter().map(|e| e[3]).collect();
            gpu.checked("extinction", || {
                let lut = gpu.storage("sigma_t", as_bytes(&sigma), wgpu::BufferUsages::empty());
                let out = buffer(gpu, f.voxels, "extinction")?;
                let mut jobs = Jobs::new(gpu, cancel);
                let job = Job {
                    out: f.voxels,
                    src: f.voxels,
                    a: [lo, scale, sigma.len() as f32, volume.value_scale],
                    u: [0; 4],
                    frame: f,
                };
                jobs.run(
                    &k.extinction,
                    &job,
                    &[
                        (2, whole(&lut)),
                        (3, whole(&out)),
                        (4, wgpu::BindingResource::TextureView(&volume.view)),
                    ],
                )?;
                jobs.submit()?;
                Ok(DeviceField {
                    lattice: f.voxels,
                    buffer: out,
                })
            })?
        })?;
        let half = f.radius_world * cube_half_side();
        let half_voxels = |h: f32| [0, 1, 2].map(|a| h / f.spacing[a]);
        let occlusion = |cache: &'s mut Keyed<(u64, f32, f32), DeviceField>| {
            cache.get_or_build((tf, il.radius, il.cache_scale), || {
                gpu.checked("occlusion", || {
                    let v = f.voxels;
                    let depth = buffer(gpu, v, "depth")?;
                    let mut inner = buffer(gpu, v, "inner mean")?;
                    let mut mean = buffer(gpu, v, "box mean")?;
                    let tmp = buffer(gpu, v, "box pass")?;
                    let mut inner_vol = 0.0f32;
                    let shells = crate::illum::SHELLS;
                    for s in 1..=shells {
                        let h = half * s as f32 / shells as f32;
                        let mut jobs = Jobs::new(gpu, cancel);
                        box_average(&mut jobs, k, f, &ext.buffer, &tmp, &mean, half_voxels(h))?;
                        let vol = h * h * h;
                        let job = Job {
                            out: v,
                            src: v,
                            a: [vol, inner_vol, f.radius_world / shells as f32, 0.0],
                            u: [0; 4],
                            frame: f,
                        };
                        // (The first shell has no inner box: its mean times 0.)
                        let im = if s == 1 { &mean } else { &inner };
                        jobs.run(
                            &k.shell,
                            &job,
                            &[(1, whole(&mean)), (2, whole(im)), (3, whole(&depth))],
                        )?;
                        jobs.submit()?;
                        std::mem::swap(&mut inner, &mut mean);
                        inner_vol = vol;
                    }
                    let mut jobs = Jobs::new(gpu, cancel);
                    let job = Job {
                        out: v,
                        src: v,
                        a: [0.0; 4],
                        u: [0; 4],
                        frame: f,
                    };
                    jobs.run(&k.transmit, &job, &[(3, whole(&depth))])?;
                    let out = buffer(gpu, f.cache, "occlusion")?;
                    let job = Job {
                        out: f.cache,
                        src: v,
                        ..job
                    };
                    jobs.run(&k.resample, &job, &[(1, whole(&depth)), (3, whole(&out))])?;
                    jobs.submit()?;
                    Ok(DeviceField {
                        lattice: f.cache,
                        buffer: out,
                    })
                })?
            })
        };
        let nl = f.lights.len();
        let (field, fill, slice) = match il.kind {
            Kind::Ao => (occlusion(&mut self.occlusion)?, None, None),
            Kind::Shadow => {
                let key = LightKey {
                    tf_version: tf,
                    table_version: 0,
                    lights: crate::illum::light_paths(&il.lights),
                    scale: il.cache_scale,
                    step: il.shadow_step,
                    g: 0.0,
                    radius: 0.0,
                    within: None,
                };
                let t = self.transmittance.get_or_build(key, || {
                    gpu.checked("transmittance", || {
                        let lattice = Lattice {
                            channels: nl,
                            ..f.cache
                        };
                        let out = buffer(gpu, lattice, "transmittance")?;
                        let h = il.shadow_step * f.spacing.iter().copied().fold(f32::MAX, f32::min);
                        let mut jobs = Jobs::new(gpu, cancel);
                        let job = Job {
                            out: lattice,
                            src: f.voxels,
                            a: [h, 0.0, 0.0, 0.0],
                            u: [nl as u32, 0, 0, 0],
                            frame: f,
                        };
                        jobs.run(
                            &k.shadow,
                            &job,
                            &[(1, whole(&ext.buffer)), (3, whole(&out))],
                        )?;
                        jobs.submit()?;
                        Ok(DeviceField {
                            lattice,
                            buffer: out,
                        })
                    })?
                })?;
                (t, None, None)
            }
            Kind::Ambient => {
                let (table_version, table) = f.table.ok_or_else(|| Error::Value {
                    arg: "table",
                    expected: "a pre-integrated ambient table for the ambient model".into(),
                    got: "none".into(),
                })?;
                let light = f.light;
                let amb = self.ambient.get_or_build((tf, il.radius, light.dims), || {
                    gpu.checked("ambient extinction", || {
                        let v = f.voxels;
                        let mean = buffer(gpu, v, "box mean")?;
                        let tmp = buffer(gpu, v, "box pass")?;
                        let out = buffer(gpu, light, "ambient extinction")?;
                        let mut jobs = Jobs::new(gpu, cancel);
                        box_average(&mut jobs, k, f, &ext.buffer, &tmp, &mean, half_voxels(half))?;
                        let job = Job {
                            out: light,
                            src: v,
                            a: [0.0; 4],
                            u: [0; 4],
                            frame: f,
                        };
                        jobs.run(&k.resample, &job, &[(1, whole(&mean)), (3, whole(&out))])?;
                        jobs.submit()?;
                        Ok(DeviceField {
                            lattice: light,
                            buffer: out,
                        })
                    })?
                })?;
                let sl = self.slice.get_or_build((table_version, il.g), || {
                    let s: PhaseSlice = table.slice(il.g);
                    let (values, n_theta, n_tau, tau_scale) = s.raw();
                    let fw = s.forward_factors();
                    Ok(DeviceSlice {
                        values: gpu.storage_checked("phase slice", as_bytes(values), "table")?,
                        forward: gpu.storage_checked("forward factors", as_bytes(fw), "table")?,
                        dims: [n_theta, n_tau],
                        tau_scale,
                    })
                })?;
                let key = LightKey {
                    tf_version: tf,
                    table_version,
                    lights: crate::illum::light_paths(&il.lights),
                    scale: il.cache_scale,
                    step: 0.0,
                    g: il.g,
                    radius: il.radius,
                    within: None,
                };
                let lit = self.radiance.get_or_build(key, || {
                    gpu.checked("radiance", || {
                        let per_light = Lattice {
                            channels: nl,
                            ..light
                        };
                        let view = Lattice {
                            channels: nl + 1,
                            ..light
                        };
                        let radiance = buffer(gpu, per_light, "radiance")?;
                        let out = buffer(gpu, view, "ambient view")?;
                        let mut jobs = Jobs::new(gpu, cancel);
                        let job = Job {
                            out: per_light,
                            src: light,
                            a: [
                                2.0 * f.radius_world,
                                f.radius_world,
                                sl.tau_scale,
                                sl.dims[1] as f32,
                            ],
                            u: [nl as u32, 0, 0, 0],
                            frame: f,
                        };
                        jobs.run(
                            &k.tube,
                            &job,
                            &[
                                (1, whole(&amb.buffer)),
                                (2, whole(&sl.forward)),
                                (3, whole(&radiance)),
                            ],
                        )?;
                        let job = Job { out: view, ..job };
                        jobs.run(
                            &k.view,
                            &job,
                            &[
                                (1, whole(&amb.buffer)),
                                (2, whole(&radiance)),
                                (3, whole(&out)),
                            ],
                        )?;
                        jobs.submit()?;
                        Ok(DeviceField {
                            lattice: view,
                            buffer: out,
                        })
                    })?
                })?;
                let fill = if il.ao_fill > 0.0 {
                    Some(occlusion(&mut self.occlusion)?)
                } else {
                    None
                };
                (lit, fill, Some((&sl.values, sl.dims, sl.tau_scale)))
            }
        };
        Ok(Bound {
            field,
            fill,
            slice,
            dummy,
        })
    }
}

/// The box average of `src` (voxels) with half-widths `half` (voxels per
/// axis) into `out`, through `tmp`: sat::box_average's three passes.
#[allow(clippy::too_many_arguments)]
fn box_average(
    jobs: &mut Jobs,
    k: &Kernels,
    f: &IllumFrame,
    src: &wgpu::Buffer,
    tmp: &wgpu::Buffer,
    out: &wgpu::Buffer,
    half: [f32; 3],
) -> Result<()> {
    let vol = 8.0 * half[0] * half[1] * half[2];
    for (axis, from, to, scale) in [
        (0u32, src, out, 1.0),
        (1, out, tmp, 1.0),
        (2, tmp, out, 1.0 / vol),
    ] {
        let job = Job {
            out: f.voxels,
            src: f.voxels,
            a: [half[axis as usize], scale, 0.0, 0.0],
            u: [axis, 0, 0, 0],
            frame: f,
        };
        jobs.run(&k.box_axis, &job, &[(1, whole(from)), (3, whole(to))])?;
    }
    Ok(())
}

impl Bound<'_> {
    /// The entries of `illum.wgsl`'s group 1 after its uniform.
    pub(crate) fn entries(&self) -> [wgpu::BindGroupEntry<'_>; 3] {
        let fill = self.fill.map_or(self.dummy, |o| &o.buffer);
        let slice = self.slice.map_or(self.dummy, |s| s.0);
        [(1, &self.field.buffer), (2, fill), (3, slice)].map(|(binding, b)| wgpu::BindGroupEntry {
            binding,
            resource: b.as_entire_binding(),
        })
    }

    /// The uniform block of `illum.wgsl` (`Illum`), little-endian.
    pub(crate) fn params(&self, f: &IllumFrame) -> Vec<u8> {
        let il = f.illum;
        let mut v: Vec<u8> = Vec::with_capacity(384);
        let lattice = |l: Option<&Lattice>| match l {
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
        let (fd, flo, finv) = lattice(Some(&self.field.lattice));
        let (od, olo, oinv) = lattice(self.fill.map(|o| &o.lattice));
        put4(&mut v, fd);
        put4(&mut v, [flo[0], flo[1], flo[2], f.radius_world]);
        put4(&mut v, [finv[0], finv[1], finv[2], il.albedo]);
        put4(&mut v, od);
        put4(&mut v, [olo[0], olo[1], olo[2], il.ao_fill]);
        put4(&mut v, [oinv[0], oinv[1], oinv[2], il.emission]);
        let ([n_theta, n_tau], tau_scale) = self.slice.map_or(([2, 2], 1.0), |s| (s.1, s.2));
        put4(&mut v, [n_theta as f32, n_tau as f32, tau_scale, il.g]);
        let model = match il.kind {
            Kind::Shadow => 0,
            Kind::Ao => 1,
            Kind::Ambient => 2,
        };
        put4(
            &mut v,
            [
                f.lights.len().min(MAX_LIGHTS) as u32,
                model,
                self.fill.is_some() as u32,
                0,
            ],
        );
        put_lights(&mut v, f.lights);
        for i in 0..MAX_LIGHTS {
            let c = f.lights.get(i).map_or([0.0; 3], |l| l.color);
            put4(&mut v, [c[0], c[1], c[2], 0.0]);
        }
        v
    }
}
