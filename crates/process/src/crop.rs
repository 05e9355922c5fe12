//! Crop: copy an axis-aligned box out of a volume, one contiguous row copy (`memcpy`) per row;
//! results from 1 MiB (`PARALLEL_FROM`) are copied z-slices in parallel, straight into the
//! uninitialised capacity of the fresh result (no zeroing pass).

use crate::{ProcessError, Result};
use rayon::prelude::*;
use std::mem::MaybeUninit;
use voltile_core::{Region, Volume, Voxel};

/// Results from this many bytes are copied by all threads, smaller ones by the calling thread.
/// Measured with `tests/crop_timing.rs` against a one-threaded row append on the 2-core
/// machine: at 864 KiB two threads lost (waking the pool and the caller costs tens of µs); from
/// 2 MiB, when the other core was free, they won (2 MiB 0.17 vs 0.21 ms, 6.75 MiB 0.51 vs 0.71,
/// 16 MiB 1.08 vs 1.79, medians); with both cores busy with other work they were 5–10 % slower.
const PARALLEL_FROM: usize = 1 << 20;

/// Results from this many bytes are fresh `mmap`ed memory on every call.
const FRESH_FROM: usize = 32 << 20;

/// `crop_into` copies with all threads from this many bytes (the destination is reused, so its
/// lines are often in cache and one thread copied as fast as two below this). Quiet machine,
/// `VOLTILE_BENCH_ONLY=crop bench/run-process.sh`: 16 MiB into a reused buffer 1.66 → 0.98 ms with
/// two threads; 2 MiB 0.22 ms with one thread, 0.30 ms with two.
const INTO_PARALLEL_FROM: usize = 4 << 20;

/// Copies `region` out of `vol` into a new volume. The region must be non-empty and inside.
pub fn crop<T: Voxel>(vol: &Volume<T>, region: &Region) -> Result<Volume<T>> {
    region.check_within(vol.dims())?;
    let rd = region.dims();
    let n = rd.voxels() as usize;
    let (row, slice) = (rd.x as usize, rd.x as usize * rd.y as usize);
    let d = vol.dims();
    let src = vol.data();
    let mut out: Vec<T> = Vec::with_capacity(n);
    let spare = &mut out.spare_capacity_mut()[..n];
    // Results this large come fresh from `mmap` on every call (glibc's mmap threshold stops
    // rising at 32 MiB), so their page faults are worth making huge ones.
    if size_of_val(spare) >= FRESH_FROM {
        crate::alloc::advise_huge_pages(spare);
    }
    // Each z-slice of the result is written row by row; returns the samples it wrote.
    let copy_slice = |(k, dst): (usize, &mut [MaybeUninit<T>])| -> usize {
        let z = region.min[2] + k as u64;
        let mut start = d.index(region.min[0], region.min[1], z);
        let mut written = 0;
        for dst_row in dst.chunks_exact_mut(row) {
            // (`write_copy_of_slice` is newer than the workspace's MSRV; this loop over two
            // slices of equal length compiles to the same `memcpy`.)
            for (o, s) in dst_row.iter_mut().zip(&src[start..start + row]) {
                o.write(*s);
            }
            written += row;
            start += d.x as usize;
        }
        written
    };
    // `spare` is exactly `rd.z` slices of exactly `rd.y` rows of `row` samples, so the exact
    // chunks below tile it with no remainder and every sample is written once.
    assert!(spare.len() == slice * rd.z as usize && slice == row * rd.y as usize);
    let written: usize = if n * size_of::<T>() >= PARALLEL_FROM {
        spare
            .par_chunks_exact_mut(slice)
            .enumerate()
            .map(copy_slice)
            .sum()
    } else {
        spare
            .chunks_exact_mut(slice)
            .enumerate()
            .map(copy_slice)
            .sum()
    };
    assert_eq!(written, n, "crop wrote {written} of {n} samples");
    // SAFETY: `out` has capacity for `n` samples, and its first `n` (the whole of `spare`) were
    // each written above with an initialised `T`: the exact chunks tile `spare` (asserted before
    // the copy) and the rows written add up to `n` (asserted after it). `T: Copy` has no drop.
    // Unsafe because writing a fresh result from several threads without first zeroing it
    // needs it: the zeroing pass was measured to cost more than the second thread saves, and
    // two threads without it copy up to 1.7x faster (see `PARALLEL_FROM`).
    #[allow(unsafe_code)]
    unsafe {
        out.set_len(n);
    }
    Ok(Volume::from_vec(rd, out)?)
}

/// Copies `region` out of `vol` into `out`, which must hold exactly `region.voxels()` samples
/// (z, y, x order). Lets a caller reuse one buffer for many crops.
pub fn crop_into<T: Voxel>(vol: &Volume<T>, region: &Region, out: &mut [T]) -> Result<()> {
    region.check_within(vol.dims())?;
    let rd = region.dims();
    if out.len() as u64 != rd.voxels() {
        return Err(ProcessError::BadParameter(format!(
            "crop into a buffer of {} samples, region {region} needs {}",
            out.len(),
            rd.voxels()
        )));
    }
    let d = vol.dims();
    let src = vol.data();
    let row = rd.x as usize;
    let slice = row * rd.y as usize;
    let copy_slice = |(k, dst): (usize, &mut [T])| {
        let z = region.min[2] + k as u64;
        let mut start = d.index(region.min[0], region.min[1], z);
        for dst_row in dst.chunks_exact_mut(row) {
            copy_row(dst_row, &src[start..start + row]);
            start += d.x as usize;
        }
    };
    // Below INTO_PARALLEL_FROM one thread copies as fast as two here (the rows come from cache and
    // waking the pool costs as much as it saves).
    if std::mem::size_of_val(out) < INTO_PARALLEL_FROM {
        out.chunks_exact_mut(slice).enumerate().for_each(copy_slice);
    } else {
        out.par_chunks_exact_mut(slice)
            .enumerate()
            .for_each(copy_slice);
    }
    Ok(())
}

/// Copies a row. (Inline fixed-size block copies for short rows were tried and measured no
/// better than `memcpy`, and worse for 256-byte rows.)
#[inline(always)]
fn copy_row<T: Copy>(dst: &mut [T], src: &[T]) {
    dst.copy_from_slice(src);
}
