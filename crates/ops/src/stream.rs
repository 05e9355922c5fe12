//! Whole-selection analyses streamed in z-slabs, for selections larger than the memory limit:
//! statistics with exact percentiles, 1D histograms and the fused value × |∇v| 2D histogram.
//!
//! Each slab holds as many slices as fit the limit (at most [`SLAB_SLICES`], at least one) plus,
//! for the 2D histogram, one slice of halo on each side, so the gradient at a slab seam sees the
//! same neighbours as in one piece: every result equals the in-memory kernel's on the whole
//! selection (counts exactly; means and deviations to rounding, since blocks merge in another
//! order). Statistics of 32-bit and float data need several passes (see
//! [`voltile_process::StatsStream`]); each pass reads the selection again.

use crate::OpsError;
use crate::selection::Selection;
use voltile_core::{Histogram, Region, Voxel};
use voltile_process::{
    GradientField, Hist2dBuilder, Hist2dOptions, Histogram2d, StatsStream, VolumeStats,
};
use voltile_store::Dataset;

/// Most slices per slab.
const SLAB_SLICES: u64 = 64;

/// Slices per slab so that a slab with `halo` slices on each side stays within `limit_bytes`.
fn slab_slices(sel: &Selection, bytes_per: u64, halo: u64, limit_bytes: u64) -> u64 {
    let d = sel.region.dims();
    let slice = (d.slice_voxels() * bytes_per).max(1);
    (limit_bytes / slice)
        .saturating_sub(2 * halo)
        .clamp(1, SLAB_SLICES)
}

/// Calls `f(window_z0, zs, samples)` for each slab of the selection in z order: `zs` are the
/// slab's slices and `samples` hold slices `window_z0..` (the slab with up to `halo` slices on
/// each side), z counted from the selection's first slice.
fn for_each_slab<T: Voxel>(
    ds: &Dataset,
    sel: &Selection,
    halo: u64,
    limit_bytes: u64,
    mut f: impl FnMut(u64, std::ops::Range<u64>, &[T]) -> Result<(), OpsError>,
) -> Result<(), OpsError> {
    let r = sel.region;
    let nz = r.dims().z;
    let step = slab_slices(sel, size_of::<T>() as u64, halo, limit_bytes);
    let mut buf: Vec<T> = Vec::new();
    let mut z = 0;
    while z < nz {
        let z1 = (z + step).min(nz);
        let (w0, w1) = (z.saturating_sub(halo), (z1 + halo).min(nz));
        let slab = Region::new(
            [r.min[0], r.min[1], r.min[2] + w0],
            [r.max[0], r.max[1], r.min[2] + w1],
        );
        buf.resize(slab.voxels() as usize, T::default());
        ds.read_region_into::<T>(sel.level, sel.t, &slab, &mut buf)?;
        f(w0, z..z1, &buf)?;
        z = z1;
    }
    Ok(())
}

/// Statistics and exact percentiles of a selection, slab by slab (one pass for 8/16-bit data,
/// three or more otherwise).
pub(crate) fn statistics<T: Voxel>(
    ds: &Dataset,
    sel: &Selection,
    limit_bytes: u64,
) -> Result<VolumeStats, OpsError> {
    let mut s = StatsStream::<T>::new();
    let mut passes = 0;
    loop {
        for_each_slab::<T>(ds, sel, 0, limit_bytes, |_, _, slab| {
            s.push(slab);
            Ok(())
        })?;
        passes += 1;
        if !s.end_pass() {
            break;
        }
    }
    tracing::debug!(passes, region = %sel.region, "streamed statistics");
    Ok(s.finish())
}

/// 1D histogram of a selection over `range`, slab by slab.
pub(crate) fn histogram_1d<T: Voxel>(
    ds: &Dataset,
    sel: &Selection,
    bins: usize,
    range: (f64, f64),
    limit_bytes: u64,
) -> Result<Histogram, OpsError> {
    let mut h: Option<Histogram> = None;
    for_each_slab::<T>(ds, sel, 0, limit_bytes, |_, _, slab| {
        let part = voltile_process::histogram_1d(slab, bins, Some(range))?;
        match &mut h {
            Some(h) => h.merge(&part),
            None => h = Some(part),
        }
        Ok(())
    })?;
    match h {
        Some(h) => Ok(h),
        None => Ok(voltile_process::histogram_1d::<T>(&[], bins, Some(range))?),
    }
}

/// The fused 2D histogram of a selection, slab by slab with a one-slice halo; `opts` carries the
/// level's spacing and the value range. Without a gradient range, a first pass finds the largest
/// gradient magnitude.
pub(crate) fn histogram_2d<T: Voxel>(
    ds: &Dataset,
    sel: &Selection,
    opts: &Hist2dOptions,
    limit_bytes: u64,
) -> Result<Histogram2d, OpsError> {
    let dims = sel.region.dims();
    let value_range = opts.value_range.unwrap_or((0.0, 0.0));
    // Refuse bad bins or ranges before reading anything.
    let probe_grad = opts.grad_range.unwrap_or((0.0, 0.0));
    Hist2dBuilder::new(opts.value_bins, opts.grad_bins, value_range, probe_grad)?;
    let grad_range = match opts.grad_range {
        Some(r) => r,
        None => {
            let mut m = 0f64;
            for_each_slab::<T>(ds, sel, 1, limit_bytes, |w0, zs, slab| {
                let f = GradientField::window(slab, dims, w0, dims.z, opts.spacing)?;
                m = m.max(voltile_process::max_gradient_magnitude_in(&f, zs));
                Ok(())
            })?;
            (0.0, m)
        }
    };
    let mut b = Hist2dBuilder::new(opts.value_bins, opts.grad_bins, value_range, grad_range)?;
    for_each_slab::<T>(ds, sel, 1, limit_bytes, |w0, zs, slab| {
        let f = GradientField::window(slab, dims, w0, dims.z, opts.spacing)?;
        b.add(&f, zs)?;
        Ok(())
    })?;
    Ok(b.finish())
}
