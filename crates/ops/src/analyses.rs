//! The analyses of a selection: statistics with exact percentiles, 1D and 2D histograms (read
//! whole when the selection fits the memory limit, streamed in z-slabs otherwise, with the
//! same results), isosurfaces (slab-streamed, any size) and isopoints (in memory).

use crate::OpsError;
use crate::selection::{Selection, physical_origin};
use voltile_core::{Histogram, Region, Voxel, with_voxel_type};
use voltile_process::{Hist2dOptions, Histogram2d, IsoOptions, Isopoints, Isosurface, VolumeStats};
use voltile_store::{Dataset, DatasetInfo};

/// Slices per slab when an isosurface streams a level.
const SLAB_SLICES: u64 = 64;

/// Whether a selection is read in one piece (it fits the limit) or streamed in z-slabs.
fn fits(sel: &Selection, info: &DatasetInfo, limit_bytes: u64) -> bool {
    sel.bytes(info) <= limit_bytes
}

/// The statistics of every step the import stored (level 0), when `level` is unasked or 0 and
/// there are: no voxel is read.
pub fn stored_time_statistics(
    ds: &Dataset,
    level: Option<usize>,
) -> Result<Option<Vec<voltile_core::Stats>>, OpsError> {
    if level.unwrap_or(0) != 0 {
        return Ok(None);
    }
    Ok(ds
        .step_summaries()?
        .filter(|s| s.len() as u64 == ds.info().time_steps)
        .map(|s| s.into_iter().map(|s| s.stats).collect()))
}

/// Statistics of every time step of a dataset at a level: what the import stored (level 0,
/// exact) when `level` is unasked or 0 and it stored them; otherwise each step computed at the
/// level (unasked: the coarsest), whole or streamed within `limit_bytes`. Returns the level.
pub fn time_statistics(
    ds: &Dataset,
    level: Option<usize>,
    limit_bytes: u64,
) -> Result<(usize, Vec<voltile_core::Stats>), OpsError> {
    let info = ds.info();
    if let Some(stored) = stored_time_statistics(ds, level)? {
        return Ok((0, stored));
    }
    let level = level.unwrap_or(info.levels.len().saturating_sub(1));
    let steps = (0..info.time_steps)
        .map(|t| {
            let sel =
                Selection::resolve_streamed(info, crate::ReadLevel::Level(level), Some(t), None)?;
            Ok(statistics(ds, &sel, limit_bytes)?.stats)
        })
        .collect::<Result<Vec<_>, OpsError>>()?;
    Ok((level, steps))
}

/// Statistics and exact percentiles of a selection: read whole when it fits `limit_bytes`,
/// streamed in z-slabs otherwise (same results; see the `stream` module).
pub fn statistics(
    ds: &Dataset,
    sel: &Selection,
    limit_bytes: u64,
) -> Result<VolumeStats, OpsError> {
    let info = ds.info();
    if fits(sel, info, limit_bytes) {
        return Ok(voltile_process::any::statistics(&sel.read(ds)?));
    }
    with_voxel_type!(info.voxel_type, T => crate::stream::statistics::<T>(ds, sel, limit_bytes))
}

/// 1D histogram of a selection; the range defaults to the dataset's value range. Streamed in
/// z-slabs when the selection is larger than `limit_bytes`.
pub fn histogram_1d(
    ds: &Dataset,
    sel: &Selection,
    bins: usize,
    range: Option<(f64, f64)>,
    limit_bytes: u64,
) -> Result<Histogram, OpsError> {
    let info = ds.info();
    let range = range.unwrap_or((info.stats.min, info.stats.max));
    if fits(sel, info, limit_bytes) {
        return Ok(voltile_process::any::histogram_1d(
            &sel.read(ds)?,
            bins,
            Some(range),
        )?);
    }
    with_voxel_type!(info.voxel_type, T => {
        crate::stream::histogram_1d::<T>(ds, sel, bins, range, limit_bytes)
    })
}

/// The fused value × gradient-magnitude histogram of a selection, with the level's spacing and,
/// unless given, the dataset's value range. Streamed in z-slabs with a one-slice halo when the
/// selection is larger than `limit_bytes` (identical counts).
pub fn histogram_2d(
    ds: &Dataset,
    sel: &Selection,
    opts: &Hist2dOptions,
    limit_bytes: u64,
) -> Result<Histogram2d, OpsError> {
    let info = ds.info();
    let mut o = *opts;
    o.spacing = info.levels[sel.level].spacing;
    if o.value_range.is_none() {
        o.value_range = Some((info.stats.min, info.stats.max));
    }
    if fits(sel, info, limit_bytes) {
        return Ok(voltile_process::any::histogram_2d(&sel.read(ds)?, &o)?);
    }
    with_voxel_type!(info.voxel_type, T => {
        crate::stream::histogram_2d::<T>(ds, sel, &o, limit_bytes)
    })
}

/// The isosurface `value` of a selection, in physical coordinates, streamed slab by slab (64
/// slices with one slice of overlap), so any size works; the result is identical to extracting
/// from the whole region at once.
pub fn isosurface(ds: &Dataset, sel: &Selection, value: f64) -> Result<Isosurface, OpsError> {
    let info = ds.info();
    let opts = IsoOptions {
        level: value,
        spacing: info.levels[sel.level].spacing,
        origin: physical_origin(info, sel.level, &sel.region),
    };
    with_voxel_type!(info.voxel_type, T => isosurface_typed::<T>(ds, sel, opts))
}

fn isosurface_typed<T: Voxel>(
    ds: &Dataset,
    sel: &Selection,
    opts: IsoOptions,
) -> Result<Isosurface, OpsError> {
    let r = sel.region;
    let dims = r.dims();
    let mut iso = voltile_process::SlabIsosurfacer::<T>::new(dims, opts)?;
    let mut buf: Vec<T> = Vec::new();
    let mut z = 0u64;
    while z < dims.z {
        // After the first slab, start one slice early so each cell layer sees both its slices.
        let z0 = if z == 0 { 0 } else { z - 1 };
        let z1 = (z + SLAB_SLICES).min(dims.z);
        let slab = Region::new(
            [r.min[0], r.min[1], r.min[2] + z0],
            [r.max[0], r.max[1], r.min[2] + z1],
        );
        buf.resize(slab.voxels() as usize, T::default());
        ds.read_region_into::<T>(sel.level, sel.t, &slab, &mut buf)?;
        iso.push(z0, &buf)?;
        z = z1;
    }
    Ok(iso.finish()?)
}

/// Isopoints (one per crossing cell, with normal) of a selection held in memory.
pub fn isopoints(
    ds: &Dataset,
    sel: &Selection,
    value: f64,
    limit_bytes: u64,
) -> Result<Isopoints, OpsError> {
    let info = ds.info();
    sel.check_fits(info, 1.0, limit_bytes, "isopoints")?;
    let opts = IsoOptions {
        level: value,
        spacing: info.levels[sel.level].spacing,
        origin: physical_origin(info, sel.level, &sel.region),
    };
    Ok(voltile_process::any::isopoints(&sel.read(ds)?, &opts)?)
}
