//! The GPU backend's adapters and device, as `fieldray.gpu` lists them.

use crate::kernel::to_pyerr;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn summary<'py>(
    py: Python<'py>,
    a: &fieldray::gpu::AdapterSummary,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &a.name)?;
    d.set_item("backend", &a.backend)?;
    d.set_item("device_type", &a.device_type)?;
    d.set_item("software", a.software)?;
    d.set_item("driver", &a.driver)?;
    Ok(d)
}

/// `gpu_adapters()`: every adapter wgpu finds, as dicts (none without the
/// GPU backend).
#[pyfunction]
pub fn gpu_adapters(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    let found = py.detach(fieldray::gpu::adapters);
    found.iter().map(|a| summary(py, a)).collect()
}

/// `gpu_device()`: the adapter kernels run on, opening it if needed;
/// `GpuError` if there is none.
#[pyfunction]
pub fn gpu_device(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let info = py.detach(fieldray::gpu::device_info).map_err(to_pyerr)?;
    summary(py, &info)
}
