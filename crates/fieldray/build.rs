//! Build-time switches, decided once here so the sources test one name:
//!
//! - `fieldray_x86`: the x86-64 SIMD kernels are compiled in (target
//!   x86_64 and the default `x86-simd` feature). Without it the portable
//!   paths are the whole renderer, as on aarch64.
//! - `fieldray_host_avx2`: the machine running the build has AVX2 + FMA,
//!   so the tests comparing the SIMD kernels with the portable ones can run
//!   (elsewhere they are reported as ignored, with the reason).

fn main() {
    println!("cargo::rustc-check-cfg=cfg(fieldray_x86)");
    println!("cargo::rustc-check-cfg=cfg(fieldray_host_avx2)");
    println!("cargo::rerun-if-changed=build.rs");
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let simd = std::env::var_os("CARGO_FEATURE_X86_SIMD").is_some();
    if arch == "x86_64" && simd {
        println!("cargo::rustc-cfg=fieldray_x86");
        if host_has_avx2() {
            println!("cargo::rustc-cfg=fieldray_host_avx2");
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn host_has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(not(target_arch = "x86_64"))]
fn host_has_avx2() -> bool {
    false
}
