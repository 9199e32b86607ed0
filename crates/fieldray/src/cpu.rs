//! Which CPU code paths run, chosen once per process in this one place.
//!
//! The x86-64 kernels (AVX2 + FMA, AVX-512F) exist only where the build has
//! them (`cfg(fieldray_x86)`: target x86_64 with the default `x86-simd`
//! feature, see `build.rs`); on every other target, or with the feature
//! off, the portable paths are complete on their own. `FIELDRAY_SIMD=baseline`
//! turns the vector paths off at run time (to compare or test the portable
//! paths). Where a choice depends on more than the instruction set (whether
//! gathers are fast), it is measured once, when first needed.

use std::sync::OnceLock;

/// The vector instruction sets the kernels may use on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Features {
    /// AVX2 and FMA: the eight-lane kernels.
    pub avx2: bool,
    /// AVX-512F (with AVX2): the sixteen-lane slice product of `tomo`.
    pub avx512f: bool,
}

impl Features {
    /// What this build and CPU allow, before `FIELDRAY_SIMD`.
    fn detect() -> Self {
        #[cfg(fieldray_x86)]
        {
            let avx2 = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            Self {
                avx2,
                avx512f: avx2 && std::arch::is_x86_feature_detected!("avx512f"),
            }
        }
        #[cfg(not(fieldray_x86))]
        Self {
            avx2: false,
            avx512f: false,
        }
    }
}

/// The features the kernels use: detected once, `FIELDRAY_SIMD=baseline`
/// clears them.
pub fn features() -> Features {
    static CHOSEN: OnceLock<Features> = OnceLock::new();
    *CHOSEN.get_or_init(|| {
        let baseline = std::env::var("FIELDRAY_SIMD").is_ok_and(|v| v == "baseline");
        if baseline {
            Features {
                avx2: false,
                avx512f: false,
            }
        } else {
            Features::detect()
        }
    })
}

/// Whether the AVX2 + FMA paths run.
pub fn avx2() -> bool {
    features().avx2
}

/// Whether the ray packets load cell corners with hardware gathers rather
/// than one load per lane: measured the first time a packet asks
/// ([`crate::simd::gathers_win`], about a millisecond, so processes that
/// render nothing never pay it); `FIELDRAY_GATHER=on|off` overrides.
pub fn fast_gathers() -> bool {
    static CHOSEN: OnceLock<bool> = OnceLock::new();
    *CHOSEN.get_or_init(|| match std::env::var("FIELDRAY_GATHER").as_deref() {
        Ok("on") => true,
        Ok("off") => false,
        #[cfg(fieldray_x86)]
        // SAFETY: the CPU has AVX2 and FMA (checked first).
        _ => avx2() && unsafe { crate::simd::gathers_win() },
        #[cfg(not(fieldray_x86))]
        _ => false,
    })
}

/// Whether the AVX-512F paths run.
pub fn avx512f() -> bool {
    features().avx512f
}

/// A short name of the paths in use, for reports and benchmarks.
pub fn describe() -> &'static str {
    let f = features();
    match (f.avx512f, f.avx2, f.avx2 && fast_gathers()) {
        (true, _, true) => "avx512f+avx2, gathers",
        (true, _, false) => "avx512f+avx2, row loads",
        (false, true, true) => "avx2, gathers",
        (false, true, false) => "avx2, row loads",
        _ => "portable",
    }
}
