//! Histograms: 1D (value) and 2D (value × gradient magnitude, the "2D logarithmic histogram"
//! a transfer-function editor draws).
//!
//! The 2D histogram is one fused parallel pass: each z-slice computes its gradient rows on the fly
//! (see [`crate::gradient`]), bins value and |∇v| together and scatters into a per-thread table;
//! no gradient volume is ever made; [`Hist2dBuilder`] accumulates it slab by slab (z-windows with
//! a one-slice halo) with the same counts. 8-bit data looks value slots up in a table, and CPUs
//! with AVX2 run an AVX2 build of the per-slice kernel. Every sample is accounted for:
//! `total() + outside + non_finite` equals the voxel count.
//!
//! Bin rule (both axes): `bin = ⌊(v − min) · bins / (max − min)⌋`, the maximum itself falling in
//! the last bin; a degenerate range (`min == max`) puts everything equal to `min` in bin 0. The 2D
//! histogram computes it in f32 "bin units" (the offset `v − min` in f64 for 32-bit integer and
//! f64 data), with 1..=4096 bins per axis.

use crate::gradient::{GradientField, max_gradient_magnitude};
use crate::{ProcessError, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// The AVX2 build of the per-slice kernel, chosen at run time (see [`crate::simd`]).
mod simd {
    use super::{Acc, BinParams, GradientField, Voxel, bin_slice};

    use crate::simd::Avx2;

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn avx2<T: Voxel>(
        field: &GradientField<'_, T>,
        z: u64,
        acc: &mut Acc,
        params: BinParams,
        byte_slots: Option<&[u32]>,
        stride: usize,
    ) {
        bin_slice(field, z, acc, params, byte_slots, stride);
    }

    /// [`bin_slice`] compiled for AVX2 (the token proves the CPU runs it).
    #[inline]
    pub(super) fn bin_slice_avx2<T: Voxel>(
        token: Avx2,
        field: &GradientField<'_, T>,
        z: u64,
        acc: &mut Acc,
        params: BinParams,
        byte_slots: Option<&[u32]>,
        stride: usize,
    ) {
        let _ = token;
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx2` token exists only when the cached run-time detection found AVX2
        // (`voltile_core::cpu::avx2`), so the CPU executes the AVX2 instructions this build of
        // the same safe code contains. Unsafe only because calling a
        // `#[target_feature]` function from code without the feature needs it; it is used because
        // the AVX2 build was measured 33 % faster (256³ u8: 32.5 -> 21.8 ms CPU with native code).
        #[allow(unsafe_code)]
        unsafe {
            avx2(field, z, acc, params, byte_slots, stride)
        }
        #[cfg(not(target_arch = "x86_64"))]
        bin_slice(field, z, acc, params, byte_slots, stride)
    }
}
use voltile_core::{Histogram, Spacing, Volume, Voxel, VoxelType};

/// Smallest and largest finite sample (one parallel pass), or `None` when there is none.
pub fn finite_min_max<T: Voxel>(data: &[T]) -> Option<(f64, f64)> {
    let (lo, hi) = data
        .par_chunks(1 << 16)
        .map(|c| {
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for &v in c {
                if !v.is_non_finite() {
                    let f = v.to_f64();
                    lo = lo.min(f);
                    hi = hi.max(f);
                }
            }
            (lo, hi)
        })
        .reduce(
            || (f64::INFINITY, f64::NEG_INFINITY),
            |a, b| (a.0.min(b.0), a.1.max(b.1)),
        );
    (lo <= hi).then_some((lo, hi))
}

fn check_range(what: &str, r: (f64, f64)) -> Result<()> {
    if !(r.0.is_finite() && r.1.is_finite() && r.0 <= r.1) {
        return Err(ProcessError::BadParameter(format!(
            "{what} range {}..{} must be finite with min ≤ max",
            r.0, r.1
        )));
    }
    Ok(())
}

/// 1D histogram of `data` with `bins` equal bins over `range` (default: the finite min..max).
pub fn histogram_1d<T: Voxel>(
    data: &[T],
    bins: usize,
    range: Option<(f64, f64)>,
) -> Result<Histogram> {
    if bins == 0 {
        return Err(ProcessError::BadParameter(
            "histogram needs at least one bin".into(),
        ));
    }
    let (lo, hi) = match range {
        Some(r) => {
            check_range("value", r)?;
            r
        }
        None => finite_min_max(data).unwrap_or((0.0, 0.0)),
    };
    let empty = Histogram::new(bins, lo, hi);
    Ok(data
        .par_chunks(1 << 18)
        .fold(
            || empty.clone(),
            |mut h, c| {
                h.add_slice(c);
                h
            },
        )
        .reduce(
            || empty.clone(),
            |mut a, b| {
                a.merge(&b);
                a
            },
        ))
}

fn check_bins(nv: usize, ng: usize) -> Result<()> {
    if nv == 0 || ng == 0 || nv > 1 << 12 || ng > 1 << 12 {
        return Err(ProcessError::BadParameter(format!(
            "2D histogram bins {nv}×{ng}: each axis needs 1..=4096 bins"
        )));
    }
    Ok(())
}

/// A 2D histogram of value (x axis) × gradient magnitude (y axis).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Histogram2d {
    pub value_min: f64,
    pub value_max: f64,
    pub grad_min: f64,
    pub grad_max: f64,
    pub value_bins: usize,
    pub grad_bins: usize,
    /// `grad_bins` rows of `value_bins` counts: `counts[g * value_bins + v]`.
    pub counts: Vec<u64>,
    /// Finite samples whose value or gradient magnitude fell outside the ranges.
    pub outside: u64,
    /// Samples that are NaN / ±Inf, or whose gradient is (a non-finite neighbour).
    pub non_finite: u64,
}

impl Histogram2d {
    /// Count of one cell.
    pub fn get(&self, value_bin: usize, grad_bin: usize) -> u64 {
        self.counts[grad_bin * self.value_bins + value_bin]
    }
    /// Samples inside both ranges.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
    pub fn max_count(&self) -> u64 {
        self.counts.iter().copied().max().unwrap_or(0)
    }
    /// `ln(1 + count)` per cell, same layout as `counts`.
    pub fn log_counts(&self) -> Vec<f32> {
        self.counts
            .iter()
            .map(|&c| (c as f64).ln_1p() as f32)
            .collect()
    }
    /// The value histogram (sum over gradient rows).
    pub fn value_marginal(&self) -> Vec<u64> {
        let mut m = vec![0u64; self.value_bins];
        for row in self.counts.chunks_exact(self.value_bins) {
            for (a, b) in m.iter_mut().zip(row) {
                *a += b;
            }
        }
        m
    }
}

/// Options of [`histogram_2d`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hist2dOptions {
    /// 1..=4096 (default 256).
    pub value_bins: usize,
    /// 1..=4096 (default 256).
    pub grad_bins: usize,
    /// Default: the finite min..max of the data (its statistics).
    pub value_range: Option<(f64, f64)>,
    /// Default: 0..the largest gradient magnitude (an extra pass that stores nothing).
    pub grad_range: Option<(f64, f64)>,
    pub spacing: Spacing,
}

impl Default for Hist2dOptions {
    fn default() -> Self {
        Hist2dOptions {
            value_bins: 256,
            grad_bins: 256,
            value_range: None,
            grad_range: None,
            spacing: Spacing::default(),
        }
    }
}

/// `⌊t⌋` for `t` in `[0, 2²²]`, exactly, with plain float and integer arithmetic: adding 2²³
/// leaves the rounded integer in the low mantissa bits, corrected by one where it rounded up.
/// (A saturating `as` cast does not vectorise; this does.)
#[inline(always)]
fn floor_small(t: f32) -> u32 {
    let big = t + 8_388_608.0;
    let k = big.to_bits().wrapping_sub(0x4B00_0000);
    k.wrapping_sub(((big - 8_388_608.0) > t) as u32)
}

/// Bin arithmetic of one axis in f32, in "bin units" `t = (v − min) · scale`: bins
/// `⌊t⌋` for `0 ≤ t < n`, the maximum (`t = n`) in the last bin, and two border slots
/// (0: below, n + 1: above) so that range checks need no branches.
#[derive(Debug, Clone, Copy)]
struct Axis {
    scale: f32,
    n: f32,
    /// The largest f32 below `n`.
    below_n: f32,
}

impl Axis {
    fn new(bins: usize, width: f64) -> Axis {
        let n = bins as f32;
        let width32 = width as f32;
        // A degenerate range keeps only `d = 0` (bin 0): any other offset scales out of range.
        let mut scale = if width32 > 0.0 {
            (bins as f64 / width) as f32
        } else {
            f32::MAX
        };
        // The range maximum must land inside: shrink the scale by ulps until width·scale ≤ n.
        while width32 * scale > n {
            scale = f32::from_bits(scale.to_bits() - 1);
        }
        Axis {
            scale,
            n,
            below_n: f32::from_bits(n.to_bits() - 1),
        }
    }

    /// Slot 0 (below), 1..=n (bins), n + 1 (above) of an offset `d = v − min`.
    #[inline(always)]
    fn slot(&self, d: f32) -> u32 {
        let t = d * self.scale;
        let t = if t > self.n {
            self.n + 0.5
        } else if t < self.below_n {
            t
        } else {
            self.below_n
        };
        let below = (t < 0.0) as u32;
        let t = if t > 0.0 { t } else { 0.0 };
        (floor_small(t) + 1).wrapping_sub(below)
    }
}

/// Table entries per gradient row: `nv + 2` rounded up to whole 64-byte lines, an odd number of
/// them. (A power of two made rows two apart share their low 12 address bits, so counters of
/// neighbouring voxels falsely waited on each other's stores, and it spread the table over
/// twice the pages.)
fn row_pitch(nv: usize) -> usize {
    let lines = (nv + 2).div_ceil(16);
    (lines | 1) * 16
}

/// Everything [`bin_row`] needs, passed by value so that the compiler sees no aliasing with
/// the output and keeps it in registers (the loop then vectorises).
#[derive(Debug, Clone, Copy)]
struct BinParams {
    vaxis: Axis,
    gaxis: Axis,
    vmin: f64,
    vmin32: f32,
    gmin32: f32,
    /// Table entries per gradient row (see [`row_pitch`]).
    pitch: u32,
    slot_nf: u32,
}

/// Table slots of one row of samples and their gradient magnitudes.
#[inline(always)]
fn bin_row<T: Voxel>(row: &[T], mag: &[f32], idx: &mut [u32], p: BinParams) {
    let BinParams {
        vaxis,
        gaxis,
        vmin,
        vmin32,
        gmin32,
        pitch,
        slot_nf,
    } = p;
    let wide = matches!(T::TYPE, VoxelType::F64 | VoxelType::I32 | VoxelType::U32);
    let offset = |v: T| -> f32 {
        if wide {
            (v.to_f64() - vmin) as f32
        } else {
            v.to_f64() as f32 - vmin32
        }
    };
    if !T::TYPE.is_float() {
        for ((i, &v), &m) in idx.iter_mut().zip(row).zip(mag) {
            *i = gaxis.slot(m - gmin32) * pitch + vaxis.slot(offset(v));
        }
        return;
    }
    // Float rows: the slots and a flag for NaN / Inf in one vectorised loop (an OR reduction,
    // where a short-circuiting check before the loop was a scalar pass over row and |∇v|); a
    // flagged row is redone by the counting path below.
    let mut bad = false;
    for ((i, &v), &m) in idx.iter_mut().zip(row).zip(mag) {
        bad |= v.is_non_finite() | !m.is_finite();
        *i = gaxis.slot(m - gmin32) * pitch + vaxis.slot(offset(v));
    }
    if bad {
        for ((i, &v), &m) in idx.iter_mut().zip(row).zip(mag) {
            *i = if v.is_non_finite() || !m.is_finite() {
                slot_nf
            } else {
                gaxis.slot(m - gmin32) * pitch + vaxis.slot(offset(v))
            };
        }
    }
}

/// The 2D value × gradient-magnitude histogram of a volume in one fused parallel pass.
///
/// Each row: |∇v| (vectorised), then the slot of every voxel in a table with a border row and
/// column for out-of-range samples (vectorised, no branches), then the scatter into two per-task
/// u32 tables. Rows holding a NaN / Inf sample or gradient take a scalar path that counts them.
pub fn histogram_2d<T: Voxel>(vol: &Volume<T>, opts: &Hist2dOptions) -> Result<Histogram2d> {
    check_bins(opts.value_bins, opts.grad_bins)?;
    let field = GradientField::new(vol, opts.spacing)?;
    let value_range = match opts.value_range {
        Some(r) => r,
        None => finite_min_max(vol.data()).unwrap_or((0.0, 0.0)),
    };
    let grad_range = match opts.grad_range {
        Some(r) => r,
        None => (0.0, max_gradient_magnitude(vol, opts.spacing)?),
    };
    let mut b = Hist2dBuilder::new(opts.value_bins, opts.grad_bins, value_range, grad_range)?;
    b.add(&field, 0..vol.dims().z)?;
    Ok(b.finish())
}

/// A 2D histogram accumulated slab by slab (for datasets larger than memory): [`Hist2dBuilder::add`]
/// bins the slices of a [`GradientField`] window (which must hold one slice of halo on each side
/// that has a neighbour), and the sum over slabs equals [`histogram_2d`] of the whole volume.
#[derive(Debug, Clone)]
pub struct Hist2dBuilder {
    params: BinParams,
    nv: usize,
    ng: usize,
    value_range: (f64, f64),
    grad_range: (f64, f64),
    /// Counts per table slot (see [`Hist2dBuilder::new`]).
    totals: Vec<u64>,
}

impl Hist2dBuilder {
    /// `nv × ng` bins (1..=4096 each) over the given (finite) value and gradient ranges.
    pub fn new(
        nv: usize,
        ng: usize,
        value_range: (f64, f64),
        grad_range: (f64, f64),
    ) -> Result<Self> {
        check_bins(nv, ng)?;
        check_range("value", value_range)?;
        check_range("gradient", grad_range)?;
        let (vmin, vmax) = value_range;
        let (gmin, gmax) = grad_range;
        // Table: (ng + 2) rows of `pitch` ≥ nv + 2 slots, plus one slot for non-finite samples.
        let pitch = row_pitch(nv);
        let slot_nf = (ng + 2) * pitch;
        Ok(Hist2dBuilder {
            params: BinParams {
                vaxis: Axis::new(nv, vmax - vmin),
                gaxis: Axis::new(ng, gmax - gmin),
                vmin,
                vmin32: vmin as f32,
                gmin32: gmin as f32,
                pitch: pitch as u32,
                slot_nf: slot_nf as u32,
            },
            nv,
            ng,
            value_range,
            grad_range,
            totals: vec![0; slot_nf + 1],
        })
    }

    /// Bins slices `zs` (global z, inside `field`'s window with their z neighbours) in parallel.
    pub fn add<T: Voxel>(&mut self, field: &GradientField<'_, T>, zs: Range<u64>) -> Result<()> {
        let w = field.z_range();
        let lo_ok = zs.start == 0 || zs.start > w.start;
        let hi_ok = zs.end >= field.total_z() || zs.end < w.end;
        if zs.start < w.start || zs.end > w.end || !lo_ok || !hi_ok {
            return Err(ProcessError::BadSlab(format!(
                "slices {}..{} and their neighbours are not all in the window {}..{}",
                zs.start, zs.end, w.start, w.end
            )));
        }
        let t = accumulate(
            field,
            zs,
            self.params,
            self.totals.len(),
            crate::simd::avx2(),
        );
        for (a, b) in self.totals.iter_mut().zip(&t) {
            *a += b;
        }
        Ok(())
    }

    /// The histogram of everything added.
    pub fn finish(self) -> Histogram2d {
        let (nv, ng) = (self.nv, self.ng);
        let totals = &self.totals;
        let non_finite = totals[self.params.slot_nf as usize];
        let width = self.params.pitch as usize;
        let mut counts = vec![0u64; nv * ng];
        let mut outside = 0u64;
        for kg in 0..ng + 2 {
            for kv in 0..width {
                let c = totals[kg * width + kv];
                if (1..=ng).contains(&kg) && (1..=nv).contains(&kv) {
                    counts[(kg - 1) * nv + kv - 1] = c;
                } else {
                    outside += c;
                }
            }
        }
        Histogram2d {
            value_min: self.value_range.0,
            value_max: self.value_range.1,
            grad_min: self.grad_range.0,
            grad_max: self.grad_range.1,
            value_bins: nv,
            grad_bins: ng,
            counts,
            outside,
            non_finite,
        }
    }
}

/// Per-task state: two u32 tables (even / odd x, so runs of equal slots do not serialise on
/// one counter), flushed into u64 totals before they could overflow.
struct Acc {
    tables: Vec<u32>,
    since_flush: u64,
    totals: Vec<u64>,
    mag: Vec<f32>,
    idx: Vec<u32>,
}
impl Acc {
    fn flush(&mut self, stride: usize) {
        let (t0, t1) = split_tables(&mut self.tables, stride);
        for ((t, a), b) in self.totals.iter_mut().zip(t0.iter_mut()).zip(t1.iter_mut()) {
            *t += *a as u64 + *b as u64;
            *a = 0;
            *b = 0;
        }
        self.since_flush = 0;
    }
}

/// Entries between the two tables of a task, so that `t0[i]` and `t1[i]` never share their low
/// 12 address bits: the CPU compares only those bits when it checks a load against the stores
/// in flight ("4K aliasing") and would hold one voxel's counter load behind its neighbour's
/// store whenever both fall in one slot (with power-of-two row pitches the table strides were
/// multiples of 4 KiB).
const TABLE_GAP: usize = 16;

/// The two tables of a task (`stride` entries each, [`TABLE_GAP`] apart).
#[inline(always)]
fn split_tables(tables: &mut [u32], stride: usize) -> (&mut [u32], &mut [u32]) {
    let (t0, rest) = tables.split_at_mut(stride);
    (t0, &mut rest[TABLE_GAP..TABLE_GAP + stride])
}

/// Bins slice `z` of `field` into `acc` (see [`accumulate`]); inlined into a plain and an AVX2
/// build ([`simd`]), which give identical counts (no fused multiply-adds, same rounding).
#[inline(always)]
fn bin_slice<T: Voxel>(
    field: &GradientField<'_, T>,
    z: u64,
    acc: &mut Acc,
    params: BinParams,
    byte_slots: Option<&[u32]>,
    stride: usize,
) {
    let (nx, ny) = (field.nx(), field.ny());
    for y in 0..ny {
        let row = field.row(y, z);
        let (t0, t1) = split_tables(&mut acc.tables, stride);
        if let Some(lut) = byte_slots {
            // 8-bit data: |∇v| and its slot in one vectorised loop, the value slot
            // from the table as the counts are scattered.
            let (gaxis, gmin32, pitch) = (params.gaxis, params.gmin32, params.pitch);
            field.magnitude_row(y, z, &mut acc.mag);
            for (i, &m) in acc.idx.iter_mut().zip(&acc.mag) {
                *i = gaxis.slot(m - gmin32) * pitch;
            }
            let bytes: &[u8] = bytemuck::cast_slice(row);
            let mut pairs = acc.idx.chunks_exact(2).zip(bytes.chunks_exact(2));
            for (p, b) in &mut pairs {
                t0[(p[0] + lut[b[0] as usize]) as usize] += 1;
                t1[(p[1] + lut[b[1] as usize]) as usize] += 1;
            }
            if nx % 2 == 1 {
                t0[(acc.idx[nx - 1] + lut[bytes[nx - 1] as usize]) as usize] += 1;
            }
            continue;
        }
        field.magnitude_row(y, z, &mut acc.mag);
        bin_row(row, &acc.mag, &mut acc.idx, params);
        let mut pairs = acc.idx.chunks_exact(2);
        for p in &mut pairs {
            t0[p[0] as usize] += 1;
            t1[p[1] as usize] += 1;
        }
        for &i in pairs.remainder() {
            t0[i as usize] += 1;
        }
    }
}

/// Counts per table slot of slices `zs` of `field`, z-slices in parallel.
fn accumulate<T: Voxel>(
    field: &GradientField<'_, T>,
    zs: Range<u64>,
    params: BinParams,
    stride: usize,
    avx2: Option<crate::simd::Avx2>,
) -> Vec<u64> {
    let nx = field.nx();
    let ny = field.ny();
    let slice_voxels = (nx * ny) as u64;

    // 8-bit data: the value slot of every possible byte, looked up instead of computed.
    let byte_slots: Option<Vec<u32>> =
        matches!(T::TYPE, VoxelType::U8 | VoxelType::I8).then(|| {
            (0..=255u8)
                .map(|b| {
                    let v = if T::TYPE == VoxelType::U8 {
                        b as f64
                    } else {
                        b as i8 as f64
                    };
                    params.vaxis.slot(v as f32 - params.vmin32)
                })
                .collect()
        });
    // Each task's tables are megabytes to allocate, flush and merge: two tasks per thread
    // balance the load without making many of them.
    let min_len = (zs.end - zs.start).div_ceil(2 * rayon::current_num_threads() as u64);
    let z0 = zs.start;
    (0..(zs.end - zs.start) as usize)
        .into_par_iter()
        .with_min_len(min_len.max(1) as usize)
        .map(|k| z0 + k as u64)
        .fold(
            || Acc {
                tables: vec![0u32; 2 * stride + TABLE_GAP],
                since_flush: 0,
                totals: vec![0u64; stride],
                mag: vec![0f32; nx],
                idx: vec![0u32; nx],
            },
            |mut acc, z| {
                if acc.since_flush + slice_voxels > u32::MAX as u64 {
                    acc.flush(stride);
                }
                let lut = byte_slots.as_deref();
                match avx2 {
                    Some(token) => {
                        simd::bin_slice_avx2(token, field, z, &mut acc, params, lut, stride)
                    }
                    None => bin_slice(field, z, &mut acc, params, lut, stride),
                }
                acc.since_flush += slice_voxels;
                acc
            },
        )
        .map(|mut acc| {
            acc.flush(stride);
            acc.totals
        })
        .reduce(
            || vec![0u64; stride],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn floor_small_is_floor() {
        for k in 0..3_000_000u32 {
            let t = k as f32 * 0.0371;
            assert_eq!(floor_small(t), t.floor() as u32, "{t}");
        }
        for t in [0.0f32, 0.5, 0.999_999_94, 1.0, 255.0, 255.999_98, 4097.5] {
            assert_eq!(floor_small(t), t.floor() as u32, "{t}");
        }
    }

    #[test]
    fn avx2_and_plain_builds_count_the_same() {
        let Some(token) = crate::simd::avx2() else {
            return;
        };
        let d = voltile_core::Dims::new(67, 31, 19);
        let f =
            |x: u64, y: u64, z: u64| ((x * x + 3 * y * z) % 251) as f64 * 0.9 + (y as f64).sin();
        let u = Volume::<u8>::from_fn(d, |x, y, z| f(x, y, z) as u8);
        let w = Volume::<f32>::from_fn(d, |x, y, z| {
            if (x, y, z) == (5, 6, 7) {
                f32::NAN
            } else {
                f(x, y, z) as f32
            }
        });
        fn both<T: Voxel>(v: &Volume<T>, token: crate::simd::Avx2) {
            let sp = Spacing {
                x: 1.0,
                y: 0.7,
                z: 1.3,
            };
            let field = GradientField::new(v, sp).unwrap();
            let b = Hist2dBuilder::new(100, 60, (0.0, 250.0), (0.5, 150.0)).unwrap();
            let n = b.totals.len();
            let zs = 0..v.dims().z;
            let plain = accumulate(&field, zs.clone(), b.params, n, None);
            assert_eq!(plain, accumulate(&field, zs, b.params, n, Some(token)));
            assert_eq!(plain.iter().sum::<u64>(), v.dims().voxels());
        }
        both(&u, token);
        both(&w, token);
    }

    #[test]
    fn axis_slots() {
        let a = Axis::new(4, 8.0);
        assert_eq!(a.slot(-0.1), 0);
        assert_eq!(a.slot(0.0), 1);
        assert_eq!(a.slot(1.99), 1);
        assert_eq!(a.slot(2.0), 2);
        assert_eq!(a.slot(8.0), 4, "the maximum is in the last bin");
        assert_eq!(a.slot(8.01), 5);
        let z = Axis::new(3, 0.0);
        assert_eq!((z.slot(0.0), z.slot(1.0), z.slot(-1.0)), (1, 4, 0));
        let odd = Axis::new(256, 0.1 + 0.2);
        assert_eq!(odd.slot((0.1f64 + 0.2) as f32), 256);
    }
}
