//! The tomography projector's general 3D path on the GPU (`project.wgsl`):
//! [`crate::tomo::Projector::forward_channels`] and `adjoint_channels` with
//! the same layouts, the same walk and the same Eq. 7.5 weights per
//! ray–cell pair, so the forward images are the CPU's to float rounding and
//! the adjoint is exact to float32 rounding (its sums are added in another
//! order, by atomic float additions).

use super::volume::{as_bytes, floats};
use super::Gpu;
use crate::cancel::Cancel;
use crate::tomo::Projector;
use crate::{Error, Result};
use std::sync::Arc;

const COMMON: &str = include_str!("project.wgsl");

const FORWARD: &str = "
@group(0) @binding(2) var<storage, read> volume: array<f32>;
@group(0) @binding(3) var<storage, read_write> images: array<f32>;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) id: vec3u) {
    let col = id.x;
    let row = id.y;
    let view = id.z;
    if (col >= P.image.y || row >= P.image.x) {
        return;
    }
    let ray = pixel_ray(view, row, col);
    let plane = P.dims.x * P.dims.y;
    var sum = vec4f(0.0);
    var w = start(ray[0], ray[1]);
    if (w.ok) {
        loop {
            let s = segment(w);
            if (s.l > 0.0) {
                let wt = weights(s.e, ray[1], s.l);
                for (var c = 0; c < P.dims.w; c++) {
                    var acc = sum[c];
                    for (var n = 0u; n < 8u; n++) {
                        acc += wt[n] * volume[s.index + c * plane + corner(n)];
                    }
                    sum[c] = acc;
                }
            }
            if (!advance(&w)) {
                break;
            }
        }
    }
    for (var c = 0; c < P.dims.w; c++) {
        images[pixel_index(view, row, u32(c), col)] = sum[c];
    }
}";

const ADJOINT: &str = "
@group(0) @binding(2) var<storage, read_write> volume: array<atomic<u32>>;
@group(0) @binding(3) var<storage, read> images: array<f32>;

// volume[i] += v, as a compare-and-swap loop on the float's bits.
fn add(i: i32, v: f32) {
    var old = atomicLoad(&volume[i]);
    loop {
        let r = atomicCompareExchangeWeak(&volume[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if (r.exchanged) {
            break;
        }
        old = r.old_value;
    }
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) id: vec3u) {
    let col = id.x;
    let row = id.y;
    let view = id.z;
    if (col >= P.image.y || row >= P.image.x) {
        return;
    }
    var px = vec4f(0.0);
    var any = false;
    for (var c = 0; c < P.dims.w; c++) {
        px[c] = images[pixel_index(view, row, u32(c), col)];
        any = any || px[c] != 0.0;
    }
    if (!any) {
        return;
    }
    let ray = pixel_ray(view, row, col);
    let plane = P.dims.x * P.dims.y;
    var w = start(ray[0], ray[1]);
    if (!w.ok) {
        return;
    }
    loop {
        let s = segment(w);
        if (s.l > 0.0) {
            let wt = weights(s.e, ray[1], s.l);
            for (var c = 0; c < P.dims.w; c++) {
                for (var n = 0u; n < 8u; n++) {
                    add(s.index + c * plane + corner(n), px[c] * wt[n]);
                }
            }
        }
        if (!advance(&w)) {
            break;
        }
    }
}";

/// A projector's geometry on the device, with its two compiled passes.
pub struct GpuProjector {
    gpu: Arc<Gpu>,
    uniform: wgpu::Buffer,
    frames: wgpu::Buffer,
    forward: wgpu::ComputePipeline,
    adjoint: wgpu::ComputePipeline,
    dims: [usize; 3],
    image: [usize; 2],
    views: usize,
    /// The uniform block, its channel count patched per call.
    params: Vec<u8>,
}

impl std::fmt::Debug for GpuProjector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuProjector")
            .field("gpu", &self.gpu.info.name)
            .field("dims", &self.dims)
            .finish()
    }
}

impl GpuProjector {
    pub fn new(p: &Projector) -> Result<Self> {
        let gpu = Gpu::shared()?;
        let g = p.geometry();
        // Refused here rather than on the first projection, so that
        // device="auto" falls back when the projector is made.
        let limits = gpu.limits();
        let views = g.frames.len();
        if views > limits.max_compute_workgroups_per_dimension as usize {
            return Err(Error::Device(format!(
                "views: {views} views exceed the {} one GPU dispatch takes ({}); use \
                 device=\"cpu\"",
                limits.max_compute_workgroups_per_dimension, gpu.info.name
            )));
        }
        let largest = gpu.largest_buffer() as usize;
        let volume = g.dims.iter().product::<usize>() * 4;
        let images = views * g.image[0] * g.image[1] * 4;
        if volume.max(images) > largest {
            return Err(Error::Device(format!(
                "volume_shape/image_shape: {} bytes exceed the GPU's largest buffer ({largest} \
                 bytes, {}); use device=\"cpu\"",
                volume.max(images),
                gpu.info.name
            )));
        }
        let mut params = Vec::with_capacity(112);
        let mut ints = |v: [i32; 4]| v.iter().for_each(|x| params.extend(x.to_le_bytes()));
        let i = |v: usize| v as i32;
        ints([i(g.dims[0]), i(g.dims[1]), i(g.dims[2]), 1]);
        ints([i(g.offset[0]), i(g.offset[1]), i(g.offset[2]), 0]);
        let t = g.open_top.map(i32::from);
        ints([t[0], t[1], t[2], i(g.frames.len())]);
        ints([i(g.image[0]), i(g.image[1]), 0, 0]);
        let mut floats = |v: [f32; 4]| v.iter().for_each(|x| params.extend(x.to_le_bytes()));
        floats([g.centre[0], g.centre[1], g.centre[2], g.pixel]);
        floats([g.lo[0], g.lo[1], g.lo[2], g.distance]);
        floats([g.hi[0], g.hi[1], g.hi[2], 0.0]);
        let frames: Vec<[f32; 4]> = g
            .frames
            .iter()
            .flat_map(|f| f.map(|v| [v[0], v[1], v[2], 0.0]))
            .collect();
        let dev = &gpu.device;
        let pipeline = |label, pass: &str| -> Result<wgpu::ComputePipeline> {
            let source = COMMON.replace("//PASS//", pass);
            Ok(gpu.entry_points(label, &source, &["main"])?.remove(0))
        };
        let forward = pipeline("forward projection", FORWARD)?;
        let adjoint = pipeline("back projection", ADJOINT)?;
        let (uniform, frames_b) = gpu.checked("projector", || {
            use wgpu::BufferUsages as U;
            let uniform = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("projector params"),
                size: params.len() as u64,
                usage: U::UNIFORM | U::COPY_DST,
                mapped_at_creation: false,
            });
            let frames_b = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("views"),
                size: (frames.len() * 16) as u64,
                usage: U::STORAGE | U::COPY_DST,
                mapped_at_creation: false,
            });
            gpu.queue.write_buffer(&frames_b, 0, as_bytes(&frames));
            (uniform, frames_b)
        })?;
        Ok(Self {
            gpu,
            uniform,
            frames: frames_b,
            forward,
            adjoint,
            dims: g.dims,
            image: g.image,
            views: g.frames.len(),
            params,
        })
    }

    /// Whether this projector's buffers are on the shared device as it is
    /// now (after a device loss they must be made again).
    pub fn current(&self) -> bool {
        Gpu::shared().is_ok_and(|g| Arc::ptr_eq(&g, &self.gpu))
    }

    /// [`Projector::forward_channels`] on the GPU (`p` is the projector
    /// this one was made from: it checks the input).
    pub fn forward_channels(
        &mut self,
        p: &Projector,
        v: &[f32],
        channels: usize,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        p.check_input(v.len(), channels, false)?;
        let out = self.views * self.image[0] * self.image[1] * channels;
        self.run(true, v, out, channels, cancel)
    }

    /// [`Projector::adjoint_channels`] on the GPU.
    pub fn adjoint_channels(
        &mut self,
        p: &Projector,
        b: &[f32],
        channels: usize,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        p.check_input(b.len(), channels, true)?;
        let out = self.dims.iter().product::<usize>() * channels;
        self.run(false, b, out, channels, cancel)
    }

    fn run(
        &mut self,
        forward: bool,
        input: &[f32],
        out_len: usize,
        channels: usize,
        cancel: &Cancel,
    ) -> Result<Vec<f32>> {
        cancel.check()?;
        let gpu = self.gpu.clone();
        let largest = gpu.largest_buffer();
        let big = (input.len().max(out_len) * 4) as u64;
        if big > largest {
            return Err(Error::Device(format!(
                "{}: {big} bytes exceed the GPU's largest buffer ({largest} bytes, {}); \
                 use device=\"cpu\"",
                if forward { "x" } else { "b" },
                gpu.info.name
            )));
        }
        self.params[12..16].copy_from_slice(&(channels as i32).to_le_bytes());
        let pipeline = if forward {
            &self.forward
        } else {
            &self.adjoint
        };
        let dev = &gpu.device;
        let out = gpu.checked(if forward { "forward" } else { "adjoint" }, || {
            use wgpu::BufferUsages as U;
            gpu.queue.write_buffer(&self.uniform, 0, &self.params);
            let inp = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("input"),
                size: (input.len() * 4).max(4) as u64,
                usage: U::STORAGE | U::COPY_DST,
                mapped_at_creation: false,
            });
            gpu.queue.write_buffer(&inp, 0, as_bytes(input));
            // (Created zeroed: the adjoint adds into it.)
            let out = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("output"),
                size: (out_len * 4).max(4) as u64,
                usage: U::STORAGE | U::COPY_SRC,
                mapped_at_creation: false,
            });
            let (vol, img) = if forward { (&inp, &out) } else { (&out, &inp) };
            let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("projector"),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: self.uniform.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: self.frames.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: vol.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: img.as_entire_binding(),
                    },
                ],
            });
            let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, &bind, &[]);
                let [h, w] = self.image;
                pass.dispatch_workgroups(
                    w.div_ceil(8) as u32,
                    h.div_ceil(8) as u32,
                    self.views as u32,
                );
            }
            gpu.queue.submit([enc.finish()]);
            out
        })?;
        let raw = gpu.read_back(&out, 0, (out_len * 4) as u64)?;
        cancel.check()?;
        Ok(floats(&raw))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tomo::View;

    #[test]
    #[ignore = "needs a GPU adapter (CI installs lavapipe and runs it with --ignored)"]
    fn gpu_projector_is_the_cpu_projector_and_its_adjoint_is_exact() {
        let dims = [13, 11, 9];
        let views: Vec<View> = (0..7)
            .map(|k| {
                let a = k as f32 * 0.45 + 0.1;
                View {
                    direction: [a.cos(), a.sin(), 0.3 * (k as f32 - 3.0)],
                    up: [0.0, 0.0, 1.0],
                }
            })
            .chain([View {
                // Along an axis: rays in cell faces.
                direction: [0.0, 1.0, 0.0],
                up: [0.0, 0.0, 1.0],
            }])
            .collect();
        let n: usize = dims.iter().product();
        let cancel = Cancel::new();
        for (channels, distance) in [(1usize, None), (3, Some(40.0f32))] {
            let mut p = Projector::new(dims, &views, [12, 15], 0.9).unwrap();
            if let Some(d) = distance {
                p = p.with_distance(d).unwrap();
            }
            let mut g = GpuProjector::new(&p).unwrap();
            let x: Vec<f32> = (0..n * channels)
                .map(|i| ((i * 37) % 17) as f32 / 17.0)
                .collect();
            let fc = p.forward_channels(&x, channels, &cancel).unwrap();
            let fg = g.forward_channels(&p, &x, channels, &cancel).unwrap();
            let scale = fc.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            assert!(scale > 1.0);
            let diff = fc
                .iter()
                .zip(&fg)
                .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(diff <= 1e-5 * scale, "forward: {diff} of {scale}");
            let y: Vec<f32> = (0..fc.len()).map(|i| ((i * 13) % 7) as f32 - 3.0).collect();
            let ac = p.adjoint_channels(&y, channels, &cancel).unwrap();
            let ag = g.adjoint_channels(&p, &y, channels, &cancel).unwrap();
            let scale = ac.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let diff = ac
                .iter()
                .zip(&ag)
                .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(diff <= 1e-5 * scale, "adjoint: {diff} of {scale}");
            // <M x, y> = <x, Mᵀ y>, in f64 over the GPU's own results.
            let lhs: f64 = fg.iter().zip(&y).map(|(a, b)| *a as f64 * *b as f64).sum();
            let rhs: f64 = x.iter().zip(&ag).map(|(a, b)| *a as f64 * *b as f64).sum();
            // (Relative to the sum of magnitudes: y has both signs.)
            let mag: f64 = fg
                .iter()
                .zip(&y)
                .map(|(a, b)| (*a as f64 * *b as f64).abs())
                .sum();
            assert!((lhs - rhs).abs() <= 1e-6 * mag, "{lhs} vs {rhs} of {mag}");
        }
    }
}
