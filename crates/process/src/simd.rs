//! Run-time choice of an AVX2 build for the hottest loops. Voltile is built for baseline x86-64
//! (SSE2); a kernel whose inner loops are plain safe Rust can be compiled a second time inside a
//! `#[target_feature(enable = "avx2")]` function and called when the CPU has AVX2. Both builds
//! compute the same values (no fused multiply-adds are introduced, IEEE rounding is the same),
//! which the kernels' tests check. Each AVX2 entry takes an [`Avx2`] token, which only the
//! cached detection of [`voltile_core::cpu`] hands out (`VOLTILE_NO_AVX2=1` forces the baseline
//! build), so safe code cannot call one on a CPU without AVX2.

pub(crate) use voltile_core::cpu::{Avx2, avx2};
