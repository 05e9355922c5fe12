//! What an operation reads: a [`Selection`] (level, time step, region) of one dataset, resolved
//! from the user's choices with [`ReadLevel`], and where it sits in physical space.

use crate::OpsError;
use voltile_core::{AnyVolume, Region};
use voltile_store::{Dataset, DatasetInfo};

/// Default limit on the bytes one operation holds in memory (source plus result).
pub const DEFAULT_MEMORY_LIMIT: u64 = 4 << 30;

/// Which pyramid level to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadLevel {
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
    /// [`ReadLevel::Auto`] picks the finest level whose region fits in `limit_bytes`.
    pub fn resolve(
        info: &DatasetInfo,
        level: ReadLevel,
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
            ReadLevel::Level(k) => {
                if k >= info.levels.len() {
                    return Err(OpsError::Invalid(format!(
                        "{:?} has levels 0..{}, not {k}",
                        info.name,
                        info.levels.len().saturating_sub(1)
                    )));
                }
                k
            }
            ReadLevel::Auto => {
                let r0 = region.unwrap_or(info.dims.full_region());
                r0.check_within(info.dims)?;
                r0.finest_level_within(info.levels.len(), limit_bytes / bytes_per.max(1))
            }
        };
        let dims = info.levels[chosen].dims;
        let region = match (level, region) {
            (_, None) => dims.full_region(),
            (ReadLevel::Level(_), Some(r)) => r,
            (ReadLevel::Auto, Some(r)) => r.at_coarser_level(chosen as u32),
        };
        region.check_within(dims)?;
        Ok(Selection {
            level: chosen,
            t,
            region,
        })
    }

    /// Like [`Selection::resolve`] for analyses that stream (statistics, histograms, isosurfaces):
    /// any size works, so [`ReadLevel::Auto`] means level 0, full resolution.
    pub fn resolve_streamed(
        info: &DatasetInfo,
        level: ReadLevel,
        t: Option<u64>,
        region: Option<Region>,
    ) -> Result<Selection, OpsError> {
        let level = match level {
            ReadLevel::Auto => ReadLevel::Level(0),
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

    pub(crate) fn read(&self, ds: &Dataset) -> Result<AnyVolume, OpsError> {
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
