//! Run-time choice of an AVX2 build for the hottest loops. Voltile is built for baseline x86-64
//! (SSE2); a kernel whose inner loops are plain safe Rust can be compiled a second time inside a
//! `#[target_feature(enable = "avx2")]` function and called when the CPU has AVX2. Both builds
//! compute the same values (no fused multiply-adds are introduced, IEEE rounding is the same),
//! which the kernels' tests check. `VOLTILE_NO_AVX2=1` forces the baseline build.

/// Whether this CPU runs AVX2 and it is not switched off by `VOLTILE_NO_AVX2`.
pub(crate) fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::env::var_os("VOLTILE_NO_AVX2").is_none()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
