//! Crop: copy an axis-aligned box out of a volume, one contiguous row copy (`memcpy`) per row;
//! large results z-slices in parallel.

use crate::{ProcessError, Result};
use rayon::prelude::*;
use voltile_core::{Region, Volume, Voxel};

/// Results from this size are copied by several threads into a zeroed buffer advised to use
/// huge pages (see [`crate::alloc`]); smaller ones by one thread appending rows to uninitialised
/// capacity, which needs no zeroing pass and, as allocators reuse memory of this size, usually
/// no page faults either.
const PARALLEL_FROM: usize = 32 << 20;

/// Copies `region` out of `vol` into a new volume. The region must be non-empty and inside.
pub fn crop<T: Voxel>(vol: &Volume<T>, region: &Region) -> Result<Volume<T>> {
    region.check_within(vol.dims())?;
    let rd = region.dims();
    let n = rd.voxels() as usize;
    if n * size_of::<T>() >= PARALLEL_FROM {
        let mut out = crate::alloc::zeroed_vec::<T>(n);
        crop_into(vol, region, &mut out)?;
        return Ok(Volume::from_vec(rd, out)?);
    }
    let d = vol.dims();
    let src = vol.data();
    let row = rd.x as usize;
    let mut out = Vec::with_capacity(n);
    for z in region.min[2]..region.max[2] {
        let mut start = d.index(region.min[0], region.min[1], z);
        for _ in 0..rd.y {
            out.extend_from_slice(&src[start..start + row]);
            start += d.x as usize;
        }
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
    // Below PARALLEL_FROM one thread copies as fast as two here (the rows come from cache and
    // waking the pool costs as much as it saves).
    if std::mem::size_of_val(out) < PARALLEL_FROM {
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
