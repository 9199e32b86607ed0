//! The tomography projector's general 3D path on the GPU (`project.wgsl`):
//! [`crate::tomo::Projector::forward_channels`] and `adjoint_channels` with
//! the same layouts, the same walk and the same Eq. 7.5 weights per
//! ray–cell pair, so the forward images are the CPU's to float rounding and
//! the adjoint is exact to float32 rounding. The adjoint's sums are added
//! by atomics in whatever order the threads run, so it adds in 64-bit
//! fixed point, whose sums do not depend on the order: the same input gives
//! the same volume, bit for bit, on every run (with float atomics it would
//! differ in the last bits from run to run).

use super::volume::{as_bytes, floats, put4};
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
@group(0) @binding(2) var<storage, read_write> low: array<atomic<u32>>;
@group(0) @binding(3) var<storage, read> images: array<f32>;
@group(0) @binding(4) var<storage, read_write> high: array<atomic<u32>>;

// voxel i += v, in 64-bit two's-complement fixed point (v 2^k rounded to
// an integer, k the channel's P.scale) kept as two 32-bit words: integer addition
// is associative, so the sums do not depend on the order the threads add
// in, and the adjoint is the same on every run. The split of |x| into
// words is exact in f32 (the low word keeps some of x's 24 mantissa bits).
fn add(i: i32, v: f32, k: i32) {
    let x = round(ldexp(v, k));
    let a = abs(x);
    let ha = floor(ldexp(a, -32));
    var lo = u32(a - ldexp(ha, 32));
    var hi = u32(ha);
    if (x < 0.0) {
        // -(hi 2^32 + lo) mod 2^64
        if (lo == 0u) {
            hi = 0u - hi;
        } else {
            lo = 0u - lo;
            hi = ~hi;
        }
    }
    var carry = 0u;
    if (lo != 0u) {
        let old = atomicAdd(&low[i], lo);
        carry = select(0u, 1u, old > 0xffffffffu - lo);
    }
    if (hi + carry != 0u) {
        atomicAdd(&high[i], hi + carry);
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
                    add(s.index + c * plane + corner(n), px[c] * wt[n], P.scale[c]);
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
    /// The uniform block, its channel count and scales patched per call.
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
        let mut params = Vec::with_capacity(128);
        let mut ints = |v: [i32; 4]| put4(&mut params, v);
        let i = |v: usize| v as i32;
        ints([i(g.dims[0]), i(g.dims[1]), i(g.dims[2]), 1]);
        ints([i(g.offset[0]), i(g.offset[1]), i(g.offset[2]), 0]);
        let t = g.open_top.map(i32::from);
        ints([t[0], t[1], t[2], i(g.frames.len())]);
        ints([i(g.image[0]), i(g.image[1]), 0, 0]);
        let mut floats = |v: [f32; 4]| put4(&mut params, v);
        floats([g.centre[0], g.centre[1], g.centre[2], g.pixel]);
        floats([g.lo[0], g.lo[1], g.lo[2], g.distance]);
        floats([g.hi[0], g.hi[1], g.hi[2], 0.0]);
        put4(&mut params, [0i32; 4]); // the adjoint's scales, set per call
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
        // The adjoint's fixed point, per channel: 2^k with every voxel's
        // sum below 2^62 in magnitude. A ray adds at most the integral of
        // one voxel's trilinear basis along it, at most its support's
        // diagonal 2√3, so |sum| <= 2√3 Σ|b| over the channel's pixels.
        let mut k = [0i32; 4];
        if !forward {
            let mut sums = [0f64; 4];
            // [view][row][channel][col]
            for (r, row) in input.chunks_exact(self.image[1]).enumerate() {
                sums[r % channels] += row.iter().map(|v| v.abs() as f64).sum::<f64>();
            }
            crate::ensure_value!(
                sums.iter().all(|v| v.is_finite()),
                "b",
                "finite values",
                "inf or NaN"
            );
            if sums.iter().all(|&v| v == 0.0) {
                return Ok(vec![0.0; out_len]);
            }
            for (k, sum) in k.iter_mut().zip(sums) {
                if sum > 0.0 {
                    // (ldexp's exponent must stay within f32's.)
                    let bound = 2.0 * 3f64.sqrt() * sum;
                    *k = ((62.0 - bound.log2()).floor() as i32).clamp(-126, 127);
                }
            }
        }
        self.params[12..16].copy_from_slice(&(channels as i32).to_le_bytes());
        self.params[112..128].copy_from_slice(as_bytes(&k));
        let pipeline = if forward {
            &self.forward
        } else {
            &self.adjoint
        };
        let dev = &gpu.device;
        let (out, high) = gpu.checked(if forward { "forward" } else { "adjoint" }, || {
            use wgpu::BufferUsages as U;
            gpu.queue.write_buffer(&self.uniform, 0, &self.params);
            let buffer = |label, len: usize, usage| {
                dev.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: (len * 4).max(4) as u64,
                    usage,
                    mapped_at_creation: false,
                })
            };
            let inp = buffer("input", input.len(), U::STORAGE | U::COPY_DST);
            gpu.queue.write_buffer(&inp, 0, as_bytes(input));
            // (Created zeroed: the adjoint adds into them.)
            let out = buffer("output", out_len, U::STORAGE | U::COPY_SRC);
            let high =
                (!forward).then(|| buffer("output, high words", out_len, U::STORAGE | U::COPY_SRC));
            let (vol, img) = if forward { (&inp, &out) } else { (&out, &inp) };
            let mut entries: Vec<wgpu::BindGroupEntry> = [
                self.uniform.as_entire_binding(),
                self.frames.as_entire_binding(),
                vol.as_entire_binding(),
                img.as_entire_binding(),
            ]
            .into_iter()
            .enumerate()
            .map(|(binding, resource)| wgpu::BindGroupEntry {
                binding: binding as u32,
                resource,
            })
            .collect();
            if let Some(h) = &high {
                entries.push(wgpu::BindGroupEntry {
                    binding: 4,
                    resource: h.as_entire_binding(),
                });
            }
            let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("projector"),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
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
            (out, high)
        })?;
        let raw = gpu.read_back(&out, 0, (out_len * 4) as u64)?;
        let out = match high {
            None => floats(&raw),
            Some(h) => {
                let raw_high = gpu.read_back(&h, 0, (out_len * 4) as u64)?;
                fixed_to_floats(&raw, &raw_high, k, self.dims[0] * self.dims[1], channels)
            }
        };
        cancel.check()?;
        Ok(out)
    }
}

/// The adjoint's 64-bit fixed-point sums (low and high words, little
/// endian; `[z][channel][y][x]`, `plane` voxels per xy plane) as floats:
/// `value · 2^-k` with the channel's `k`.
fn fixed_to_floats(
    low: &[u8],
    high: &[u8],
    k: [i32; 4],
    plane: usize,
    channels: usize,
) -> Vec<f32> {
    low.chunks_exact(4)
        .zip(high.chunks_exact(4))
        .enumerate()
        .map(|(i, (l, h))| {
            let word = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64;
            let v = ((word(h) << 32) | word(l)) as i64;
            (v as f64 * 2f64.powi(-k[(i / plane) % channels])) as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tomo::View;

    /// The largest `|want − got|` and the largest `|want|`.
    fn off_by(want: &[f32], got: &[f32]) -> (f32, f32) {
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let diff = want
            .iter()
            .zip(got)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        (diff, scale)
    }

    /// Two views of one direction with images +1e8 and −1e8, and a third of
    /// small values: in exact arithmetic the first two cancel. Float atomics
    /// add the small terms to partial sums near 1e8 (ulp 8) in whatever
    /// order the threads run and lose them; the fixed-point sums cancel the
    /// large terms exactly, whatever the order, and give the third view's
    /// adjoint, the same bits on every run.
    #[test]
    #[ignore = "needs a GPU adapter (CI installs lavapipe and runs it with --ignored)"]
    fn the_gpu_adjoint_sums_exactly_in_any_order() {
        let dims = [9, 10, 11];
        let along = View {
            direction: [0.6, 0.7, 0.3],
            up: [0.0, 0.0, 1.0],
        };
        let other = View {
            direction: [-0.2, 0.9, -0.4],
            up: [0.0, 0.0, 1.0],
        };
        let p = Projector::new(dims, &[along, along, other], [12, 15], 0.8).unwrap();
        let mut g = GpuProjector::new(&p).unwrap();
        let plane = 12 * 15;
        let small: Vec<f32> = (0..plane)
            .map(|i| ((i * 7) % 5) as f32 * 0.25 + 0.5)
            .collect();
        let mut y = vec![1e8f32; plane];
        y.extend(vec![-1e8f32; plane]);
        y.extend(&small);
        let mut only_small = vec![0.0f32; 2 * plane];
        only_small.extend(&small);
        let cancel = Cancel::new();
        let want = p.adjoint_channels(&only_small, 1, &cancel).unwrap();
        let got = g.adjoint_channels(&p, &y, 1, &cancel).unwrap();
        let (diff, scale) = off_by(&want, &got);
        assert!(scale > 0.5);
        assert!(diff <= 1e-5 * scale, "{diff} of {scale}");
        for _ in 0..3 {
            let again = g.adjoint_channels(&p, &y, 1, &cancel).unwrap();
            assert!(again
                .iter()
                .zip(&got)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
        }
        // Nothing to add: zeros, without a dispatch.
        let zero = g
            .adjoint_channels(&p, &vec![0.0; 3 * plane], 1, &cancel)
            .unwrap();
        assert!(zero.iter().all(|&v| v == 0.0));
        // Channels 10^12 apart in brightness: each has its own scale, so the
        // dim one is as exact as the bright one (one scale for all would
        // round it at 1e-10 absolute, 1e-4 of its values).
        let gains = [1e6f32, 1.0, 1e-6];
        let y3: Vec<f32> = (0..3 * 12)
            .flat_map(|vr| {
                gains.iter().flat_map(move |&gain| {
                    (0..15).map(move |col| gain * (((vr * 15 + col) * 7) % 5 + 1) as f32)
                })
            })
            .collect();
        let want = p.adjoint_channels(&y3, 3, &cancel).unwrap();
        let got = g.adjoint_channels(&p, &y3, 3, &cancel).unwrap();
        let n = dims.iter().product::<usize>();
        let [nx, ny, _] = dims;
        for (c, gain) in gains.iter().enumerate() {
            // [z][channel][y][x]
            let pick = |v: &[f32]| -> Vec<f32> {
                (0..n)
                    .map(|i| v[(i / (nx * ny)) * 3 * nx * ny + c * nx * ny + i % (nx * ny)])
                    .collect()
            };
            let (diff, scale) = off_by(&pick(&want), &pick(&got));
            assert!(scale > 0.1 * gain, "channel {c}: {scale}");
            assert!(diff <= 1e-5 * scale, "channel {c}: {diff} of {scale}");
        }
    }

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
            let (diff, scale) = off_by(&fc, &fg);
            assert!(scale > 1.0);
            assert!(diff <= 1e-5 * scale, "forward: {diff} of {scale}");
            let y: Vec<f32> = (0..fc.len()).map(|i| ((i * 13) % 7) as f32 - 3.0).collect();
            let ac = p.adjoint_channels(&y, channels, &cancel).unwrap();
            let ag = g.adjoint_channels(&p, &y, channels, &cancel).unwrap();
            let (diff, scale) = off_by(&ac, &ag);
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
