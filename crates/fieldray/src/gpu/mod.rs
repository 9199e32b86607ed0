//! The GPU backend (wgpu: Vulkan, Metal, DX12), behind the `gpu` cargo
//! feature. The thesis ran every part on GPUs; here the CPU paths are the
//! reference and the GPU kernels reproduce them.
//!
//! | file | what it is |
//! |---|---|
//! | `context.rs` | the adapters found, the one shared device (chosen once, recreated after a loss), error scopes that turn wgpu's errors into [`crate::Error::Device`], buffer read-back |
//! | `volume.rs` | a volume as a hardware-filtered 3D texture (`r16unorm` for uint8 and uint16, `r32float` for float32 and where `r16unorm` is missing; the kernel interpolates where a format is unfilterable) |
//! | `pcg.rs`, `pcg.wgsl` | PCG (Algorithm 8.1) in float32 with the none, Jacobi, incomplete-Poisson and multigrid preconditioners: the CPU solver's iterates to rounding, the true residual checked in f64 |
//! | `mg.rs`, `mg.wgsl` | the multigrid V-cycle (the CPU's hierarchy, red–black Gauss–Seidel, transfers), recorded into the PCG iteration's command buffer |
//! | `project.rs`, `project.wgsl` | the tomography projector's general 3D path (ch. 7.5): forward per ray, adjoint by atomic float additions over the same walk and Eq. 7.5 weights |
//! | `ea.rs`, `ea.wgsl` | the emission–absorption ray caster (ch. 2.2.4, 2.3.2): per-step tables or pre-integration, Blinn–Phong, jitter, early termination, empty-space skipping over the occupancy texture; the CPU renderer's image to float rounding |
//! | `interval.rs`, `interval.wgsl` | the interval model (ch. 5) in the EA frame: the cell walk, the three reconstructions (the Newton cubic from three texture-filtered samples, Section 5.7), the monotonic pieces and Algorithm 5.2's traversal, the CPU's occupancy of blocks and cells for skipping |
//! | `illum.rs`, `illum.wgsl`, `illum_caches.wgsl`, `lattice.wgsl` | the shadow, ambient-occlusion and ambient-scattering models (ch. 4) in the EA frame: their caches (σ_t, box averages, occlusion shells, transmittance, tube marching) built by kernels and keyed as the CPU's, read as storage buffers; the ambient model's transmittance r behind the front by a second cursor |
//!
//! Without the feature, [`adapters`] is empty and `Device::Gpu` is refused.

#[cfg(feature = "gpu")]
mod context;
#[cfg(feature = "gpu")]
pub(crate) mod ea;
#[cfg(feature = "gpu")]
pub(crate) mod illum;
#[cfg(feature = "gpu")]
pub(crate) mod interval;
#[cfg(feature = "gpu")]
mod mg;
#[cfg(feature = "gpu")]
pub mod pcg;
#[cfg(feature = "gpu")]
pub mod project;
#[cfg(feature = "gpu")]
mod volume;

#[cfg(feature = "gpu")]
pub use context::Gpu;

/// Where a kernel runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Device {
    #[default]
    Cpu,
    Gpu,
}

/// How a GPU kernel interpolates the volume between samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Filter {
    /// The texture unit's trilinear filter, as the thesis's renderers do:
    /// the fastest, but its weights are fixed-point on most GPUs (8
    /// fractional bits), so a sample may move by up to 1/512 of its cell's
    /// range against the CPU.
    #[default]
    Hardware,
    /// The eight texels read and interpolated in float32 by the kernel, as
    /// the CPU does: the CPU's image to float rounding, at up to eight
    /// texture reads per sample.
    Exact,
}

/// An adapter wgpu found: what `fieldray.gpu.adapters()` lists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AdapterSummary {
    pub name: String,
    /// `vulkan`, `metal`, `dx12`.
    pub backend: String,
    /// `discrete`, `integrated`, `virtual`, `cpu`, `other`.
    pub device_type: String,
    /// A software rasterizer (lavapipe, SwiftShader, WARP): correct, slow.
    pub software: bool,
    pub driver: String,
}

/// The adapters this machine offers (none without the `gpu` feature).
pub fn adapters() -> Vec<AdapterSummary> {
    #[cfg(feature = "gpu")]
    {
        context::adapters()
    }
    #[cfg(not(feature = "gpu"))]
    {
        Vec::new()
    }
}

/// The adapter GPU kernels run on (opening the shared device if needed).
pub fn device_info() -> crate::Result<AdapterSummary> {
    #[cfg(feature = "gpu")]
    {
        Gpu::shared().map(|g| g.info().clone())
    }
    #[cfg(not(feature = "gpu"))]
    {
        Err(unavailable())
    }
}

/// The most lights a GPU frame shades or illuminates with (the WGSL
/// uniform blocks hold `array<vec4f, 8>` per light property).
pub const MAX_LIGHTS: usize = 8;

/// Whether this build has the GPU backend.
pub const BUILT: bool = cfg!(feature = "gpu");

#[cfg(not(feature = "gpu"))]
pub(crate) fn unavailable() -> crate::Error {
    crate::Error::Device(
        "device: fieldray was built without its GPU backend (cargo feature `gpu`); \
         use device=\"cpu\""
            .into(),
    )
}
