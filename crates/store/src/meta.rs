//! Dataset metadata: [`DatasetInfo`] (what the catalog says about a dataset), the per-level chunk
//! layout, and the group attributes that carry both: the OME-NGFF 0.5 `ome` object (so other tools
//! read the pyramid) and the `voltile` object (statistics, histogram, provenance).

use crate::StoreError;
use serde::{Deserialize, Serialize};
use std::path::Path;
use voltile_core::{Dims, Histogram, Space, Spacing, Stats, VoxelType};

/// One resolution level of a dataset (level 0 is full resolution).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct LevelInfo {
    pub dims: Dims,
    pub spacing: Spacing,
    pub stats: Stats,
}

/// Statistics and histogram of one time step of a series (`<dataset>/steps.json`, written by
/// the import for datasets of more than one step): the level-0 samples of that step, the
/// histogram over the step's own value range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepSummary {
    pub t: u64,
    pub stats: Stats,
    pub histogram: Histogram,
}

/// The file of a dataset's per-step summaries.
pub const STEPS_FILE: &str = "steps.json";

/// What the catalog knows about a dataset.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct DatasetInfo {
    pub name: String,
    pub dims: Dims,
    pub spacing: Spacing,
    pub voxel_type: VoxelType,
    pub bytes_per_sample: usize,
    pub time_steps: u64,
    pub time_step_seconds: Option<f64>,
    pub levels: Vec<LevelInfo>,
    /// Statistics of level 0 (all time steps).
    pub stats: Stats,
    /// 256-bin histogram of level 0 over `[stats.min, stats.max]` (all time steps).
    pub histogram: Histogram,
    /// (min, max) of the data.
    pub value_range: (f64, f64),
    /// Chunk shape of level 0, x, y, z (the configured edge, clipped to small axes).
    pub chunk: [u64; 3],
    /// `zstd:1`, `gzip:6` or `none`.
    pub compression: String,
    /// Chunks per shard along each axis, when sharded.
    pub shard_chunks: Option<u64>,
    pub size_on_disk_bytes: u64,
    pub source: String,
    /// RFC 3339, UTC.
    pub created: String,
    /// Where level 0's voxels are in the world: origin, directions, frame, units (datasets
    /// imported before it was kept read as the identity without units).
    #[serde(default)]
    pub space: Space,
}

impl DatasetInfo {
    pub fn level(&self, level: usize) -> Option<&LevelInfo> {
        self.levels.get(level)
    }
    pub fn has_time(&self) -> bool {
        self.time_steps > 1
    }

    /// The space of a grid whose first voxel centre is at `index` in the voxel coordinates of
    /// `level` (fractional allowed): a region of that level, or a resampling of one. A voxel of
    /// level `l` averages `f = spacing_l / spacing_0` voxels of level 0 along each axis, so its
    /// centre lies at `f · i + (f − 1) / 2` in level-0 coordinates.
    pub fn space_at(&self, level: usize, index: [f64; 3]) -> Space {
        let s0 = self.spacing.to_array();
        let sl = self
            .levels
            .get(level)
            .map_or(self.spacing, |l| l.spacing)
            .to_array();
        let index0: [f64; 3] = std::array::from_fn(|a| {
            let f = sl[a] / s0[a];
            f * index[a] + (f - 1.0) / 2.0
        });
        self.space.at(self.spacing, index0)
    }
}

/// The `voltile` group attribute: the info plus what only the store needs.
#[derive(Serialize, Deserialize, Clone, Debug)]
pub(crate) struct VoltileAttrs {
    pub format_version: u32,
    /// Unique per import: keys the chunk cache so a re-imported name never hits stale chunks.
    pub uid: String,
    #[serde(flatten)]
    pub info: DatasetInfo,
}

/// Chunk layout of one level, all shapes x, y, z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LevelLayout {
    pub dims: Dims,
    /// Inner chunk (the unit of caching and reading).
    pub chunk: [u64; 3],
    /// Shard shape (the unit of writing) when sharded.
    pub shard: Option<[u64; 3]>,
}

impl LevelLayout {
    /// The shape written at once: the shard, or the chunk.
    pub fn write_chunk(&self) -> [u64; 3] {
        self.shard.unwrap_or(self.chunk)
    }
}

/// Pyramid dims: level 0, then halved until the longest axis is ≤ 64 voxels.
pub(crate) fn pyramid_dims(dims: Dims) -> Vec<Dims> {
    let mut v = vec![dims];
    let mut d = dims;
    while d.max_axis() > 64 {
        d = d.halved();
        v.push(d);
    }
    v
}

pub(crate) fn layouts(dims: Dims, chunk: u64, shard_chunks: Option<u64>) -> Vec<LevelLayout> {
    pyramid_dims(dims)
        .into_iter()
        .map(|d| {
            let da = d.to_array();
            let c = [0, 1, 2].map(|i| chunk.min(da[i]).max(1));
            let shard =
                shard_chunks.map(|s| [0, 1, 2].map(|i| c[i] * s.min(da[i].div_ceil(c[i])).max(1)));
            LevelLayout {
                dims: d,
                chunk: c,
                shard,
            }
        })
        .collect()
}

/// The OME-NGFF 0.5 `ome` attribute for a pyramid.
pub(crate) fn ome_attrs(name: &str, info: &DatasetInfo) -> serde_json::Value {
    use serde_json::json;
    let has_t = info.has_time();
    let mut axes = Vec::new();
    if has_t {
        axes.push(json!({"name": "t", "type": "time", "unit": "second"}));
    }
    // A space axis carries its unit when it is a length (NGFF allows only those on space
    // axes); a seismic time axis keeps its unit in the `voltile` attribute's `space`.
    for (a, k) in [("z", 2), ("y", 1), ("x", 0)] {
        let mut axis = json!({"name": a, "type": "space"});
        if let Some(u) = info.space.units[k].as_deref().filter(|u| is_length_unit(u)) {
            axis["unit"] = json!(u);
        }
        axes.push(axis);
    }
    let datasets: Vec<serde_json::Value> = info
        .levels
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let mut scale = Vec::new();
            let mut translation = Vec::new();
            if has_t {
                scale.push(info.time_step_seconds.unwrap_or(1.0));
                translation.push(0.0);
            }
            scale.extend([l.spacing.z, l.spacing.y, l.spacing.x]);
            // Where the level's first voxel centre lies; exact for unrotated data (a rotation
            // is in the `voltile` attribute, which NGFF 0.5 has no transform for).
            let o = info.space_at(i, [0.0; 3]).origin;
            translation.extend([o[2], o[1], o[0]]);
            let mut transforms = vec![json!({"type": "scale", "scale": scale})];
            if translation.iter().any(|v| *v != 0.0) {
                transforms.push(json!({"type": "translation", "translation": translation}));
            }
            json!({"path": i.to_string(), "coordinateTransformations": transforms})
        })
        .collect();
    json!({"version": "0.5", "multiscales": [{"name": name, "axes": axes, "datasets": datasets}]})
}

/// Whether `unit` is one of the UDUNITS-2 length names that OME-NGFF allows on space axes.
fn is_length_unit(unit: &str) -> bool {
    matches!(
        unit,
        "angstrom"
            | "attometer"
            | "centimeter"
            | "decimeter"
            | "exameter"
            | "femtometer"
            | "foot"
            | "gigameter"
            | "hectometer"
            | "inch"
            | "kilometer"
            | "megameter"
            | "meter"
            | "micrometer"
            | "mile"
            | "millimeter"
            | "nanometer"
            | "parsec"
            | "petameter"
            | "picometer"
            | "terameter"
            | "yard"
            | "yoctometer"
            | "yottameter"
            | "zeptometer"
            | "zettameter"
    )
}

/// Reads `<dir>/zarr.json` and returns the voltile attributes.
pub(crate) fn read_attrs(dir: &Path) -> Result<VoltileAttrs, StoreError> {
    let p = dir.join("zarr.json");
    let text = std::fs::read(&p).map_err(|e| StoreError::io(&p, e))?;
    parse_attrs(&text, &p)
}

/// The `voltile` attribute of a group's `zarr.json` text (read from `p`: a file or a URL).
pub(crate) fn parse_attrs(text: &[u8], p: &Path) -> Result<VoltileAttrs, StoreError> {
    let v: serde_json::Value =
        serde_json::from_slice(text).map_err(|e| StoreError::meta(p, e.to_string()))?;
    let attrs = v
        .get("attributes")
        .and_then(|a| a.get("voltile"))
        .ok_or_else(|| StoreError::meta(p, "no \"voltile\" attribute: not a Voltile dataset"))?;
    let a: VoltileAttrs = serde_json::from_value(attrs.clone())
        .map_err(|e| StoreError::meta(p, format!("\"voltile\" attribute: {e}")))?;
    if a.info.levels.is_empty() {
        return Err(StoreError::meta(p, "\"voltile\" attribute lists no levels"));
    }
    Ok(a)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn pyramid_stops_at_64() {
        let p = pyramid_dims(Dims::new(513, 200, 10));
        assert_eq!(
            p,
            vec![
                Dims::new(513, 200, 10),
                Dims::new(257, 100, 5),
                Dims::new(129, 50, 3),
                Dims::new(65, 25, 2),
                Dims::new(33, 13, 1)
            ]
        );
        assert_eq!(pyramid_dims(Dims::new(64, 64, 64)).len(), 1);
        let l = layouts(Dims::new(67, 33, 5), 64, Some(2));
        assert_eq!(l[0].chunk, [64, 33, 5]);
        assert_eq!(l[0].shard, Some([128, 33, 5]));
    }
}
