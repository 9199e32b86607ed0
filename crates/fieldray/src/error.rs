//! The core's error type. Every variant names the argument and what was
//! expected, so the bindings can pass the message to Python unchanged.

/// Errors returned by the core. No core function panics on bad input.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum Error {
    /// An argument has the wrong shape or size.
    #[error("{arg}: expected {expected}, got {got}")]
    Shape {
        arg: &'static str,
        expected: String,
        got: String,
    },
    /// An argument has a value outside its domain (NaN, negative, ...).
    #[error("{arg}: expected {expected}, got {got}")]
    Value {
        arg: &'static str,
        expected: String,
        got: String,
    },
    /// The caller asked the kernel to stop (Ctrl-C).
    #[error("interrupted")]
    Interrupted,
    /// A rendered pixel came out NaN or infinite (a defect, never written
    /// silently); the pixel is named so it can be re-rendered alone.
    #[error(
        "render: pixel (x={x}, y={y}) came out NaN or infinite; render it alone with \
         Renderer.render_pixel(camera, size, {x}, {y}) to trace its ray, and please report it"
    )]
    NonFinite { x: usize, y: usize },
    /// The GPU could not do the work: no adapter, a limit of the device
    /// exceeded, the device lost. The message says what and how to go on
    /// (`device="cpu"`, or `"auto"`, which falls back).
    #[error("{0}")]
    Device(String),
}

impl Error {
    /// The argument the error is about (`None` for an interruption, a
    /// failed pixel or the device).
    pub fn arg(&self) -> Option<&'static str> {
        match self {
            Error::Shape { arg, .. } | Error::Value { arg, .. } => Some(arg),
            Error::Interrupted | Error::NonFinite { .. } | Error::Device(_) => None,
        }
    }
}

pub type Result<T> = std::result::Result<T, Error>;

/// Return `Error::Value` unless `cond` holds.
#[macro_export]
macro_rules! ensure_value {
    ($cond:expr, $arg:expr, $expected:expr, $got:expr) => {{
        // Bound first, so a NaN comparison (false) fails the check.
        let ok: bool = $cond;
        if !ok {
            return Err($crate::Error::Value {
                arg: $arg,
                expected: ($expected).to_string(),
                got: ($got).to_string(),
            });
        }
    }};
}

/// Return `Error::Shape` unless `cond` holds.
#[macro_export]
macro_rules! ensure_shape {
    ($cond:expr, $arg:expr, $expected:expr, $got:expr) => {{
        // Bound first, so a NaN comparison (false) fails the check.
        let ok: bool = $cond;
        if !ok {
            return Err($crate::Error::Shape {
                arg: $arg,
                expected: ($expected).to_string(),
                got: ($got).to_string(),
            });
        }
    }};
}
