//! Volumes as 3D textures. A sample's value comes back as the same `f32`
//! the CPU reads (`unorm` formats scaled back by 255 or 65535 in the
//! shader), filtered by the texture unit where the format allows it.

use super::Gpu;
use crate::grid::{Grid, Scalar};
use crate::{Error, Result};

/// A volume on the device.
pub(crate) struct VolumeTexture {
    pub(crate) view: wgpu::TextureView,
    /// Multiplies a texel to the sample's value (255, 65535 or 1).
    pub(crate) value_scale: f32,
    /// The texture unit filters this format (else the shader interpolates
    /// the eight texels itself, to the same weights as the CPU).
    pub(crate) filterable: bool,
}

/// Refuse a 3D texture the device cannot hold, before allocating it.
pub(crate) fn check_dims(gpu: &Gpu, dims: [usize; 3], what: &str) -> Result<()> {
    let max = gpu.limits().max_texture_dimension_3d as usize;
    if dims.iter().any(|&n| n > max) {
        return Err(Error::Device(format!(
            "{what}: {dims:?} samples along (x, y, z) exceed the GPU's 3D texture limit of \
             {max} per axis ({}); use device=\"cpu\" (or \"auto\", which falls back)",
            gpu.info.name
        )));
    }
    Ok(())
}

/// Upload `bytes` (C order, x fastest) as a 3D texture of `dims` texels of
/// `format`, after checking the device's 3D limit.
pub(crate) fn texture_3d(
    gpu: &Gpu,
    dims: [usize; 3],
    format: wgpu::TextureFormat,
    texel_bytes: usize,
    bytes: &[u8],
    label: &'static str,
) -> Result<wgpu::TextureView> {
    check_dims(gpu, dims, label)?;
    upload(
        gpu,
        wgpu::TextureDimension::D3,
        dims,
        format,
        texel_bytes,
        bytes,
        label,
    )
}

/// A texture of `dimension` and `size` (width, height, depth or 1) of
/// `format` holding `bytes`, rows of `size[0]` texels; the caller checked
/// the device's limit for that dimension.
pub(crate) fn upload(
    gpu: &Gpu,
    dimension: wgpu::TextureDimension,
    size: [usize; 3],
    format: wgpu::TextureFormat,
    texel_bytes: usize,
    bytes: &[u8],
    label: &'static str,
) -> Result<wgpu::TextureView> {
    let extent = wgpu::Extent3d {
        width: size[0] as u32,
        height: size[1] as u32,
        depth_or_array_layers: size[2] as u32,
    };
    gpu.checked(label, || {
        let tex = gpu.device.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size: extent,
            mip_level_count: 1,
            sample_count: 1,
            dimension,
            format,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        gpu.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &tex,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            bytes,
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some((size[0] * texel_bytes) as u32),
                rows_per_image: Some(size[1] as u32),
            },
            extent,
        );
        tex.create_view(&wgpu::TextureViewDescriptor::default())
    })
}

/// Little-endian bytes read back from the device as `f32`s.
pub(crate) fn floats(raw: &[u8]) -> Vec<f32> {
    raw.chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The bytes of a slice of plain numbers.
/// Append one `vec4` member of a uniform block (`vec4f`, `vec4u` or
/// `vec4i`: 16 bytes), the unit every parameter block here is built of.
pub(crate) fn put4<T: Copy>(block: &mut Vec<u8>, v: [T; 4]) {
    debug_assert_eq!(std::mem::size_of::<T>(), 4, "a 32-bit member");
    block.extend_from_slice(as_bytes(&v));
}

pub(crate) fn as_bytes<T: Copy>(v: &[T]) -> &[u8] {
    // SAFETY: T is a plain number type (u8, i8, u16, u32, f32 and arrays of
    // them here): no padding, every byte initialized.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) }
}

impl VolumeTexture {
    pub(crate) fn new<T: Scalar>(gpu: &Gpu, grid: &Grid<T>) -> Result<Self> {
        use wgpu::TextureFormat as F;
        let dims = grid.dims();
        let data = grid.data();
        let (view, value_scale, filterable) = match T::BITS {
            // uint8 as r16unorm, v·257 (= v / 255 of the unorm range, so
            // the scale stays 255): some texture units (lavapipe's) return
            // a filtered r8unorm at 8-bit precision, whole sample values
            // only, which drops every feature of a transfer function
            // between two of them.
            8 if gpu.unorm16 => {
                let wide: Vec<u16> = data.iter().map(|v| v.to_f32() as u16 * 257).collect();
                (
                    texture_3d(gpu, dims, F::R16Unorm, 2, as_bytes(&wide), "volume")?,
                    255.0,
                    true,
                )
            }
            16 if gpu.unorm16 => (
                texture_3d(gpu, dims, F::R16Unorm, 2, as_bytes(data), "volume")?,
                65535.0,
                true,
            ),
            _ => {
                // float32, and uint8 and uint16 where r16unorm is missing
                // (r16float would round values above 2048).
                let owned: Vec<f32>;
                let floats: &[u8] = if T::BITS == 32 {
                    as_bytes(data)
                } else {
                    owned = data.iter().map(|v| v.to_f32()).collect();
                    as_bytes(&owned)
                };
                (
                    texture_3d(gpu, dims, F::R32Float, 4, floats, "volume")?,
                    1.0,
                    gpu.float32_filterable,
                )
            }
        };
        Ok(Self {
            view,
            value_scale,
            filterable,
        })
    }
}
