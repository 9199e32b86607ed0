//! Cooperative cancellation: long kernels poll a [`Cancel`] token per tile or
//! iteration and return [`crate::Error::Interrupted`] instead of unwinding.

use std::sync::atomic::{AtomicBool, Ordering};

/// A flag set from outside (the bindings set it on Ctrl-C).
#[derive(Debug, Default)]
pub struct Cancel(AtomicBool);

impl Cancel {
    pub fn new() -> Self {
        Self(AtomicBool::new(false))
    }
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
    #[inline]
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
    /// `Err(Interrupted)` once cancelled.
    #[inline]
    pub fn check(&self) -> crate::Result<()> {
        if self.is_cancelled() {
            Err(crate::Error::Interrupted)
        } else {
            Ok(())
        }
    }
}
