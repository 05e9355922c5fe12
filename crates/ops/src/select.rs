//! What an operation reads ([`Selection`]) and the analyses that read it.

use crate::OpsError;
use voltile_core::{AnyVolume, Histogram, Region, Voxel, with_voxel_type};
use voltile_process::{Hist2dOptions, Histogram2d, IsoOptions, Isopoints, Isosurface, VolumeStats};
use voltile_store::{Dataset, DatasetInfo};

/// Default limit on the bytes one operation holds in memory (source plus result).
pub const DEFAULT_MEMORY_LIMIT: u64 = 4 << 30;

/// Slices per slab when an operation streams a level.
const SLAB_SLICES: u64 = 64;

/// Which pyramid level to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LevelChoice {
    /// This level; regions are given in its voxels.
    Level(usize),
    /// The finest level whose selection fits the memory limit; regions are given in level-0
    /// voxels and mapped onto the chosen level.
    Auto,
}

/// A level, a time step and a region (in that level's voxels) of one dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Selection {
    pub level: usize,
    pub t: u64,
    pub region: Region,
}

impl Selection {
    /// Resolves user choices against a dataset: checks the level, time step and region, and for
    /// [`LevelChoice::Auto`] picks the finest level whose region fits in `limit_bytes`.
    pub fn resolve(
        info: &DatasetInfo,
        level: LevelChoice,
        t: Option<u64>,
        region: Option<Region>,
        limit_bytes: u64,
    ) -> Result<Selection, OpsError> {
        let t = t.unwrap_or(0);
        if t >= info.time_steps {
            return Err(OpsError::Invalid(format!(
                "{:?} has time steps 0..{}, not {t}",
                info.name,
                info.time_steps.saturating_sub(1)
            )));
        }
        let bytes_per = info.voxel_type.size_bytes() as u64;
        let chosen = match level {
            LevelChoice::Level(k) => {
                if k >= info.levels.len() {
                    return Err(OpsError::Invalid(format!(
                        "{:?} has levels 0..{}, not {k}",
                        info.name,
                        info.levels.len().saturating_sub(1)
                    )));
                }
                k
            }
            LevelChoice::Auto => {
                let r0 = region.unwrap_or(info.dims.full_region());
                r0.check_within(info.dims)?;
                r0.finest_level_within(info.levels.len(), limit_bytes / bytes_per.max(1))
            }
        };
        let dims = info.levels[chosen].dims;
        let region = match (level, region) {
            (_, None) => dims.full_region(),
            (LevelChoice::Level(_), Some(r)) => r,
            (LevelChoice::Auto, Some(r)) => r.at_coarser_level(chosen as u32),
        };
        region.check_within(dims)?;
        Ok(Selection {
            level: chosen,
            t,
            region,
        })
    }

    /// Like [`Selection::resolve`] for analyses that stream (statistics, histograms, isosurfaces):
    /// any size works, so [`LevelChoice::Auto`] means level 0, full resolution.
    pub fn resolve_streamed(
        info: &DatasetInfo,
        level: LevelChoice,
        t: Option<u64>,
        region: Option<Region>,
    ) -> Result<Selection, OpsError> {
        let level = match level {
            LevelChoice::Auto => LevelChoice::Level(0),
            l => l,
        };
        Selection::resolve(info, level, t, region, u64::MAX)
    }

    /// Bytes of the selection at its level.
    pub fn bytes(&self, info: &DatasetInfo) -> u64 {
        self.region.voxels() * info.voxel_type.size_bytes() as u64
    }

    /// Refuses the selection if holding it (times `factor`, for results) exceeds the limit.
    pub fn check_fits(
        &self,
        info: &DatasetInfo,
        factor: f64,
        limit_bytes: u64,
        what: &str,
    ) -> Result<(), OpsError> {
        let needed = (self.bytes(info) as f64 * factor) as u64;
        if needed > limit_bytes {
            return Err(OpsError::TooLarge {
                what: format!(
                    "{what} of {} at level {} region {}",
                    info.name, self.level, self.region
                ),
                needed_bytes: needed,
                limit_bytes,
                hint: "choose a coarser level, a smaller region, or raise the memory limit".into(),
            });
        }
        Ok(())
    }

    fn read(&self, ds: &Dataset) -> Result<AnyVolume, OpsError> {
        Ok(ds.read_region(self.level, self.t, &self.region)?)
    }
}

/// Physical position of the centre of voxel `region.min` of `level`, with level 0's voxel
/// (0, 0, 0) at the origin (see the crate docs).
pub fn physical_origin(info: &DatasetInfo, level: usize, region: &Region) -> [f64; 3] {
    let s0 = info.spacing.to_array();
    let sk = info.levels.get(level).map_or(s0, |l| l.spacing.to_array());
    let f = ((1u64 << level.min(62)) as f64 - 1.0) / 2.0;
    std::array::from_fn(|i| region.min[i] as f64 * sk[i] + f * s0[i])
}

/// Whether a selection is read in one piece (it fits the limit) or streamed in z-slabs.
fn fits(sel: &Selection, info: &DatasetInfo, limit_bytes: u64) -> bool {
    sel.bytes(info) <= limit_bytes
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
