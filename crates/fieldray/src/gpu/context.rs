//! The adapters, the one shared device, and the error handling every GPU
//! kernel goes through: wgpu reports errors asynchronously (its default
//! handler panics), so each piece of work runs inside error scopes and a
//! failure comes back as [`Error::Device`], never as a panic.

use super::AdapterSummary;
use crate::{Error, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// The backends fieldray uses (the GL backend lacks what the kernels need);
/// `WGPU_BACKEND` may narrow them.
fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::PRIMARY;
    wgpu::Instance::new(desc.with_env())
}

fn summary(info: &wgpu::AdapterInfo) -> AdapterSummary {
    use wgpu::DeviceType as D;
    let device_type = match info.device_type {
        D::DiscreteGpu => "discrete",
        D::IntegratedGpu => "integrated",
        D::VirtualGpu => "virtual",
        D::Cpu => "cpu",
        D::Other => "other",
    };
    AdapterSummary {
        name: info.name.clone(),
        backend: info.backend.to_str().to_string(),
        device_type: device_type.to_string(),
        software: info.device_type == D::Cpu,
        driver: format!("{} {}", info.driver, info.driver_info)
            .trim()
            .to_string(),
    }
}

pub(super) fn adapters() -> Vec<AdapterSummary> {
    let found = pollster::block_on(instance().enumerate_adapters(wgpu::Backends::PRIMARY));
    found.iter().map(|a| summary(&a.get_info())).collect()
}

/// A device and its queue, with what the kernels need to know of it.
pub struct Gpu {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) info: AdapterSummary,
    /// `r32float` textures filter in hardware.
    pub(crate) float32_filterable: bool,
    /// `r16unorm` textures exist (and filter).
    pub(crate) unorm16: bool,
    lost: Arc<AtomicBool>,
    /// The first error no scope caught (wgpu's default would panic).
    uncaptured: Arc<Mutex<Option<String>>>,
    /// What is made once per device (compiled pipelines, layouts), by key.
    memo: Mutex<Memo>,
}

type Memo = std::collections::HashMap<String, Box<dyn std::any::Any + Send + Sync>>;

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gpu").field("info", &self.info).finish()
    }
}

static SHARED: Mutex<Option<Arc<Gpu>>> = Mutex::new(None);

impl Gpu {
    /// The shared device: made on first use from the best adapter
    /// (`FIELDRAY_GPU` picks one by a part of its name), made again after a
    /// device loss.
    pub fn shared() -> Result<Arc<Gpu>> {
        let mut slot = SHARED.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(g) = slot.as_ref().filter(|g| !g.lost.load(Ordering::Acquire)) {
            return Ok(g.clone());
        }
        let g = Arc::new(Self::open()?);
        *slot = Some(g.clone());
        Ok(g)
    }

    fn open() -> Result<Self> {
        let inst = instance();
        let adapter = match std::env::var("FIELDRAY_GPU") {
            Ok(want) if !want.is_empty() => {
                let all = pollster::block_on(inst.enumerate_adapters(wgpu::Backends::PRIMARY));
                let names: Vec<String> = all.iter().map(|a| a.get_info().name).collect();
                all.into_iter()
                    .find(|a| {
                        a.get_info()
                            .name
                            .to_lowercase()
                            .contains(&want.to_lowercase())
                    })
                    .ok_or_else(|| {
                        Error::Device(format!(
                            "FIELDRAY_GPU: expected a part of an adapter's name ({}), got {want:?}",
                            if names.is_empty() {
                                "none found".to_string()
                            } else {
                                names.join(", ")
                            }
                        ))
                    })?
            }
            _ => pollster::block_on(inst.request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                ..Default::default()
            }))
            .map_err(|_| {
                Error::Device(
                    "device: no GPU adapter found (Vulkan, Metal or DX12); use device=\"cpu\", \
                     or device=\"auto\" to fall back by itself"
                        .into(),
                )
            })?,
        };
        let wanted = wgpu::Features::FLOAT32_FILTERABLE | wgpu::Features::TEXTURE_FORMAT_16BIT_NORM;
        let features = adapter.features() & wanted;
        let info = summary(&adapter.get_info());
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("fieldray"),
            required_features: features,
            // The adapter's own limits: large volumes need more than
            // WebGPU's defaults.
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| Error::Device(format!("device: could not open {}: {e}", info.name)))?;
        let lost = Arc::new(AtomicBool::new(false));
        let flag = lost.clone();
        device.set_device_lost_callback(move |_, _| flag.store(true, Ordering::Release));
        let uncaptured = Arc::new(Mutex::new(None));
        let sink = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut s = sink.lock().unwrap_or_else(|p| p.into_inner());
            s.get_or_insert_with(|| e.to_string());
        }));
        Ok(Self {
            device,
            queue,
            info,
            float32_filterable: features.contains(wgpu::Features::FLOAT32_FILTERABLE),
            unorm16: features.contains(wgpu::Features::TEXTURE_FORMAT_16BIT_NORM),
            lost,
            uncaptured,
            memo: Mutex::default(),
        })
    }

    pub fn info(&self) -> &AdapterSummary {
        &self.info
    }

    pub fn limits(&self) -> wgpu::Limits {
        self.device.limits()
    }

    /// The largest storage buffer one binding may hold, in bytes.
    pub(crate) fn largest_buffer(&self) -> u64 {
        let l = self.device.limits();
        l.max_storage_buffer_binding_size.min(l.max_buffer_size)
    }

    /// Run `f` (allocations, encoding, submission) inside out-of-memory and
    /// validation scopes; any error wgpu reports becomes `Error::Device`
    /// naming `what`.
    pub(crate) fn checked<R>(&self, what: &str, f: impl FnOnce() -> R) -> Result<R> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let valid = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let r = f();
        let v = pollster::block_on(valid.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = o {
            return Err(Error::Device(format!(
                "{what}: the GPU ({}) ran out of memory: {e}; use device=\"cpu\"",
                self.info.name
            )));
        }
        if let Some(e) = v {
            return Err(Error::Device(format!(
                "{what}: the GPU ({}) refused the work: {e}; please report it",
                self.info.name
            )));
        }
        self.healthy(what)?;
        Ok(r)
    }

    /// An error if the device was lost or reported an error no scope caught.
    fn healthy(&self, what: &str) -> Result<()> {
        if self.lost.load(Ordering::Acquire) {
            return Err(Error::Device(format!(
                "{what}: the GPU device ({}) was lost; the next call opens it again",
                self.info.name
            )));
        }
        let mut u = self.uncaptured.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(e) = u.take() {
            return Err(Error::Device(format!("{what}: GPU error: {e}")));
        }
        Ok(())
    }

    /// [`Self::storage`] (read-only use) after checking that `data` fits
    /// the device's largest buffer: else an error naming `arg`, the
    /// argument that sets the size.
    pub(crate) fn storage_checked(
        &self,
        label: &str,
        data: &[u8],
        arg: &str,
    ) -> Result<wgpu::Buffer> {
        let max = self.largest_buffer();
        if data.len() as u64 > max {
            return Err(Error::Device(format!(
                "{arg}: the {label} ({} bytes) exceeds the GPU's largest buffer ({max} bytes, \
                 {}); make it smaller or use device=\"cpu\"",
                data.len(),
                self.info.name
            )));
        }
        self.checked(label, || {
            self.storage(label, data, wgpu::BufferUsages::empty())
        })
    }

    /// A storage buffer holding `data` (at least 4 bytes), with `extra`
    /// usages; inside [`Self::checked`].
    pub(crate) fn storage(
        &self,
        label: &str,
        data: &[u8],
        extra: wgpu::BufferUsages,
    ) -> wgpu::Buffer {
        let b = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: data.len().max(4) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | extra,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&b, 0, data);
        b
    }

    /// A bind-group layout of a uniform block (binding 0) and `storage`
    /// read-only storage buffers (bindings 1 to `storage`).
    pub(crate) fn uniform_and_storage(&self, label: &str, storage: u32) -> wgpu::BindGroupLayout {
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
        let mut entries = vec![buffer(0, wgpu::BufferBindingType::Uniform)];
        entries.extend((1..=storage).map(|b| buffer(b, read)));
        self.device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries: &entries,
            })
    }

    /// One compute pipeline per entry point of the WGSL `source`, each
    /// with the layout derived from what it uses, compiled once per device
    /// (a solve or projector made again reuses them: compiling costs more
    /// than a small solve).
    pub(crate) fn entry_points(
        &self,
        label: &str,
        source: &str,
        entries: &[&str],
    ) -> Result<Vec<wgpu::ComputePipeline>> {
        let key = format!("pipelines {entries:?} of {source}");
        self.memo(&key, || {
            self.checked(label, || {
                let module = self
                    .device
                    .create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(label),
                        source: wgpu::ShaderSource::Wgsl(source.into()),
                    });
                entries
                    .iter()
                    .map(|&entry| {
                        self.device
                            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                                label: Some(entry),
                                layout: None,
                                module: &module,
                                entry_point: Some(entry),
                                compilation_options: Default::default(),
                                cache: None,
                            })
                    })
                    .collect::<Vec<_>>()
            })
        })
    }

    /// How many values [`Self::memo`] holds.
    #[cfg(test)]
    pub(crate) fn memo_len(&self) -> usize {
        self.memo.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    /// The value `make` gave for `key` on this device, made on first use
    /// (a failed `make` is not kept). Compiling a frame's pipelines costs
    /// more than a small frame: a renderer or solver made again reuses
    /// them.
    pub(crate) fn memo<T: Clone + Send + Sync + 'static>(
        &self,
        key: &str,
        make: impl FnOnce() -> Result<T>,
    ) -> Result<T> {
        let lock = || self.memo.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(v) = lock().get(key).and_then(|b| b.downcast_ref::<T>()) {
            return Ok(v.clone());
        }
        // (Not holding the lock: `make` may ask for other values.)
        let v = make()?;
        lock().insert(key.to_string(), Box::new(v.clone()));
        Ok(v)
    }

    /// Wait for the queue, then copy `bytes` bytes of `src` from `offset`
    /// back.
    pub(crate) fn read_back(&self, src: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<Vec<u8>> {
        let staging = self.checked("read-back", || {
            let staging = self.staging(bytes);
            let mut enc = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
            enc.copy_buffer_to_buffer(src, offset, &staging, 0, bytes);
            self.queue.submit([enc.finish()]);
            staging
        })?;
        self.map_read(&staging, bytes)
    }

    /// A `MAP_READ` buffer for [`Self::map_read`].
    pub(crate) fn staging(&self, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Wait for the queue, then the first `bytes` of the `MAP_READ`
    /// buffer `staging` (which the submitted work filled).
    pub(crate) fn map_read(&self, staging: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>> {
        let out = self.map_read_once(staging, bytes);
        // Unmapped whatever happened, so the buffer serves the next call.
        staging.unmap();
        out
    }

    fn map_read_once(&self, staging: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>> {
        let slice = staging.slice(..bytes);
        let done = Arc::new(Mutex::new(None));
        let d = done.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            *d.lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
        });
        // Another thread's poll may be the one that runs this callback, a
        // moment after our own poll returned: wait for it.
        let mut since: Option<std::time::Instant> = None;
        let status = loop {
            self.device
                .poll(wgpu::PollType::wait_indefinitely())
                .map_err(|e| {
                    Error::Device(format!("read-back: waiting for the GPU failed: {e}"))
                })?;
            let status = done.lock().unwrap_or_else(|p| p.into_inner()).take();
            let waited = since.get_or_insert_with(std::time::Instant::now).elapsed();
            if status.is_some() || waited > std::time::Duration::from_secs(60) {
                break status;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        };
        match status {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(Error::Device(format!("read-back: {e}"))),
            None => return Err(Error::Device("read-back: the GPU never finished".into())),
        }
        self.healthy("read-back")?;
        let out = slice
            .get_mapped_range()
            .map_err(|e| Error::Device(format!("read-back: {e}")))?
            .to_vec();
        Ok(out)
    }
}
