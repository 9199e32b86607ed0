//! The interval model of ch. 5 on the GPU (`interval.wgsl`, run by the
//! emission–absorption frame machinery of [`super::ea`]): the intervals,
//! the pre-integration table, the DVR part's visibility counts and the
//! CPU's occupancy (blocks, cells) as storage buffers, each uploaded again
//! only when what it was built from changes.

use super::volume::{as_bytes, put4};
use super::Gpu;
use crate::cache::Keyed;
use crate::interval::preint::IntervalTable;
use crate::interval::{Interval, Intervals, Reconstruction};
use crate::render::interval::Occupancy;
use crate::transfer::Lut;
use crate::Result;

pub(crate) const SHADER: &str = include_str!("interval.wgsl");

/// Bytes of `interval.wgsl`'s uniform block.
pub(crate) const PARAMS: u64 = 96;

/// One interval frame, as the render core describes it.
pub(crate) struct IntervalFrame<'a> {
    pub intervals: &'a Intervals,
    pub table: &'a IntervalTable,
    pub lut: &'a Lut,
    pub occupancy: Option<&'a Occupancy>,
    pub reconstruction: Reconstruction,
    /// Cells along x, y, z (the volume's samples − 1).
    pub cells: [usize; 3],
    /// What the intervals and table were built from (the renderer's key).
    pub table_key: TableKey,
}

/// What the intervals and the table were built from: TF version, the
/// intervals, the longest piece, the table's size (the renderer's key).
pub(crate) type TableKey = (u64, Vec<Interval>, f32, usize);

/// The device copies of the interval model's inputs.
#[derive(Default)]
pub(crate) struct DeviceIntervals {
    /// The intervals and the table. Key: the renderer's.
    table: Keyed<TableKey, (wgpu::Buffer, wgpu::Buffer)>,
    /// The LUT's visibility counts. Key: TF version.
    visible: Keyed<u64, wgpu::Buffer>,
    /// Block distances and cell bits. Key: TF version and intervals.
    occupancy: Keyed<(u64, Vec<Interval>), (wgpu::Buffer, wgpu::Buffer)>,
    dummy: Option<wgpu::Buffer>,
}

/// What one interval frame binds: its uniform block and buffers.
pub(crate) struct Bound<'a> {
    pub params: Vec<u8>,
    buffers: [&'a wgpu::Buffer; 5],
}

impl Bound<'_> {
    /// The entries of `interval.wgsl`'s group 1 after its uniform.
    pub(crate) fn entries(&self) -> [wgpu::BindGroupEntry<'_>; 5] {
        let mut k = 0;
        self.buffers.map(|b| {
            k += 1;
            wgpu::BindGroupEntry {
                binding: k,
                resource: b.as_entire_binding(),
            }
        })
    }
}

impl DeviceIntervals {
    pub(crate) fn prepare<'s>(
        &'s mut self,
        gpu: &Gpu,
        f: &IntervalFrame,
        tf_version: u64,
    ) -> Result<Bound<'s>> {
        let none = wgpu::BufferUsages::empty();
        if self.dummy.is_none() {
            self.dummy = Some(gpu.checked("dummy", || gpu.storage("none", &[0; 16], none))?);
        }
        let Some(dummy) = self.dummy.as_ref() else {
            unreachable!("made above")
        };
        let (n, n_d, lo, scale, d_min, log_ratio, entries) = f.table.raw();
        let (ivs, table) = self.table.get_or_build(f.table_key.clone(), || {
            let mut list: Vec<[f32; 4]> = f
                .intervals
                .list()
                .iter()
                .flat_map(|iv| {
                    let c = iv.color;
                    [[iv.lo, iv.hi, iv.alpha, 0.0], [c[0], c[1], c[2], 0.0]]
                })
                .collect();
            if list.is_empty() {
                list.push([0.0; 4]); // (a binding holds at least one element)
            }
            Ok((
                gpu.storage_checked("intervals", as_bytes(&list), "intervals")?,
                gpu.storage_checked("interval table", as_bytes(entries), "interval_table")?,
            ))
        })?;
        let counts = f.lut.visible_counts();
        let visible = self.visible.get_or_build(tf_version, || {
            gpu.storage_checked("transfer-function table", as_bytes(counts), "tf")
        })?;
        let key = (tf_version, f.table_key.1.clone());
        let occ = match f.occupancy {
            Some(o) => {
                let (dist, cells) = (&o.distance, &o.cells);
                Some(self.occupancy.get_or_build(key, || {
                    // Bytes packed four per word, the u64 cell words as
                    // pairs of u32 (little-endian: bit i of a row's u64
                    // word w is bit i mod 32 of u32 word 2w + i / 32).
                    let mut packed = dist.to_vec();
                    packed.resize(dist.len().div_ceil(4) * 4, 0);
                    Ok((
                        gpu.storage_checked("block occupancy", &packed, "volume")?,
                        gpu.storage_checked("cell occupancy", as_bytes(cells), "volume")?,
                    ))
                })?)
            }
            None => None,
        };
        let (a_lut, lut_scale, lut_entries) = f.lut.raw();
        let mut v = Vec::with_capacity(PARAMS as usize);
        let mode = match f.reconstruction {
            Reconstruction::None => 0u32,
            Reconstruction::Explicit => 1,
            Reconstruction::Cubic => 2,
        };
        let (shift, bdims, words) = f
            .occupancy
            .map_or((0, [1; 3], 0), |o| (o.shift, o.bdims, 2 * o.row_words));
        put4(
            &mut v,
            [
                f.intervals.list().len() as u32,
                mode,
                occ.is_some() as u32,
                shift,
            ],
        );
        put4(&mut v, [n as u32, n_d as u32, lut_entries.len() as u32, 0]);
        put4(&mut v, [lo, scale, d_min, log_ratio]);
        put4(&mut v, [a_lut, lut_scale, 0.0, 0.0]);
        let c = f.cells;
        put4(
            &mut v,
            [c[0] as u32, c[1] as u32, c[2] as u32, words as u32],
        );
        put4(
            &mut v,
            [bdims[0] as u32, bdims[1] as u32, bdims[2] as u32, 0],
        );
        debug_assert_eq!(v.len() as u64, PARAMS, "interval.wgsl's Iv");
        let (dist, bits) = match occ {
            Some((d, b)) => (d, b),
            None => (dummy, dummy),
        };
        Ok(Bound {
            params: v,
            buffers: [ivs, table, visible, bits, dist],
        })
    }
}
