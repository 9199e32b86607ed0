//! PyO3 bindings of the fieldray core, imported as `fieldray._native`.
//! Only conversion and dispatch live here; every algorithm is in the core.

mod flow;
mod gpu;
mod kernel;
mod poisson;
mod render;
mod rrte;
mod tomo;

use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // Classes
    m.add_class::<render::PyRenderer>()?;
    m.add_class::<poisson::PyDomain>()?;
    m.add_class::<poisson::PyMultigrid>()?;
    m.add_class::<poisson::PyTransfer>()?;
    m.add_class::<tomo::PyProjector>()?;
    m.add_class::<tomo::PySliceProjector>()?;
    // Functions
    m.add_function(wrap_pyfunction!(render::preintegrate, m)?)?;
    m.add_function(wrap_pyfunction!(render::ambient_table, m)?)?;
    m.add_function(wrap_pyfunction!(render::fingerprint, m)?)?;
    m.add_function(wrap_pyfunction!(render::cpu_paths, m)?)?;
    m.add_function(wrap_pyfunction!(render::srgb8, m)?)?;
    m.add_function(wrap_pyfunction!(tomo::fista_prox, m)?)?;
    m.add_function(wrap_pyfunction!(tomo::fista_momentum, m)?)?;
    m.add_function(wrap_pyfunction!(tomo::squared_distances, m)?)?;
    m.add_function(wrap_pyfunction!(flow::advect_mac, m)?)?;
    m.add_function(wrap_pyfunction!(flow::advect_points, m)?)?;
    m.add_function(wrap_pyfunction!(flow::flow_ghost, m)?)?;
    m.add_function(wrap_pyfunction!(flow::flow_diffuse, m)?)?;
    m.add_function(wrap_pyfunction!(rrte::rrte_trace, m)?)?;
    m.add_function(wrap_pyfunction!(rrte::rrte_index, m)?)?;
    m.add_function(wrap_pyfunction!(rrte::rrte_photons, m)?)?;
    m.add_function(wrap_pyfunction!(rrte::rrte_render, m)?)?;
    m.add_function(wrap_pyfunction!(rrte::phase_eval, m)?)?;
    m.add_function(wrap_pyfunction!(rrte::phase_sample, m)?)?;
    m.add_function(wrap_pyfunction!(gpu::gpu_adapters, m)?)?;
    m.add_function(wrap_pyfunction!(gpu::gpu_device, m)?)?;
    m.add("GpuError", m.py().get_type::<kernel::GpuError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
