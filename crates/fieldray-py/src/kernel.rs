//! The one helper every long call goes through: it runs the kernel without
//! the GIL, turns Ctrl-C into a cancel request the core polls, and maps core
//! errors (and, defensively, panics) to Python exceptions.

use fieldray::cancel::Cancel;
use pyo3::exceptions::{PyFloatingPointError, PyKeyboardInterrupt, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::time::Duration;

pyo3::create_exception!(
    _native,
    GpuError,
    PyRuntimeError,
    "The GPU could not do the work (no adapter, a device limit, a lost device); \
     device=\"auto\" falls back to the CPU on it."
);

/// Map a core error to the Python exception named in DESIGN.md.
pub fn to_pyerr(e: fieldray::Error) -> PyErr {
    match e {
        fieldray::Error::Shape { .. } | fieldray::Error::Value { .. } => {
            PyValueError::new_err(e.to_string())
        }
        fieldray::Error::Interrupted => PyKeyboardInterrupt::new_err("interrupted"),
        fieldray::Error::NonFinite { .. } => PyFloatingPointError::new_err(e.to_string()),
        fieldray::Error::Device(_) => GpuError::new_err(e.to_string()),
    }
}

/// Run `f` on a worker thread while this thread, holding the GIL only
/// briefly every 50 ms, checks for signals; a pending KeyboardInterrupt
/// cancels the kernel and is re-raised once it has stopped.
pub fn run_kernel<R, F>(py: Python<'_>, pool: Option<&rayon::ThreadPool>, f: F) -> PyResult<R>
where
    R: Send,
    F: FnOnce(&Cancel) -> fieldray::Result<R> + Send,
{
    let cancel = Cancel::new();
    let main = std::thread::current();
    let (joined, signal) = std::thread::scope(|s| {
        let cancel = &cancel;
        let main = main.clone();
        let handle = s.spawn(move || {
            let r = match pool {
                Some(p) => p.install(|| f(cancel)),
                None => f(cancel),
            };
            main.unpark();
            r
        });
        let mut signal: Option<PyErr> = None;
        loop {
            let done = py.detach(|| {
                if !handle.is_finished() {
                    std::thread::park_timeout(Duration::from_millis(50));
                }
                handle.is_finished()
            });
            if done {
                break;
            }
            if signal.is_none() {
                if let Err(e) = py.check_signals() {
                    cancel.cancel();
                    signal = Some(e);
                }
            }
        }
        (handle.join(), signal)
    });
    match (joined, signal) {
        (_, Some(sig)) => Err(sig),
        (Ok(r), None) => r.map_err(to_pyerr),
        (Err(_), None) => Err(PyRuntimeError::new_err(
            "fieldray internal error (a panic in the core); please report it with the input that caused it",
        )),
    }
}

/// A thread pool of `threads` workers, or `None` for rayon's global pool
/// (sized by `FIELDRAY_THREADS`, see the Python package).
pub fn make_pool(threads: Option<usize>) -> PyResult<Option<rayon::ThreadPool>> {
    match threads {
        None => Ok(None),
        Some(0) => Err(PyValueError::new_err(
            "threads: expected a positive integer, got 0",
        )),
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map(Some)
            .map_err(|e| {
                PyRuntimeError::new_err(format!("threads: could not start {n} threads: {e}"))
            }),
    }
}
