//! The one adapter from the store to the renderer: [`StoreSource`], a
//! [`voltile_render::BrickSource`] over one time step of a stored [`Dataset`], used by the CLI's
//! `voltile render` and by the server's frames. Besides plain region reads it can assemble a
//! region from an overlapping one already in memory ([`StoreSource::read_reusing`]: the lens
//! after a move shares most of its voxels with the lens before it), reading only the rest.

use crate::OpsError;
use rayon::prelude::*;
use voltile_core::{AnyVolume, Dims, Region, Spacing, Volume, Voxel, VoxelType};
use voltile_render::{BrickSource, Placement, RenderError, RenderVolume, VolumeData};
use voltile_store::Dataset;

/// A [`BrickSource`] over one time step of a stored dataset.
#[derive(Debug, Clone)]
pub struct StoreSource {
    ds: Dataset,
    t: u64,
}

impl StoreSource {
    /// The levels of time step `t` of `ds`.
    pub fn new(ds: Dataset, t: u64) -> StoreSource {
        StoreSource { ds, t }
    }

    pub fn dataset(&self) -> &Dataset {
        &self.ds
    }

    pub fn time_step(&self) -> u64 {
        self.t
    }

    /// Where `region` (voxels of `level`) sits in physical space: the outer corner of its first
    /// voxel, as [`voltile_render::load_lens`] places a lens.
    pub fn placement(&self, level: usize, region: &Region) -> Placement {
        let sp = self.spacing(level);
        let s = sp.to_array();
        let o = self.origin();
        Placement {
            origin: std::array::from_fn(|a| o[a] + region.min[a] as f64 * s[a]),
            spacing: sp,
        }
    }

    /// Reads `region` of `level`, copying the voxels it shares with `old` from `prev` (a render
    /// volume holding exactly `old` of the same level and time step) and reading only the rest
    /// from the store. Falls back to a plain read when `prev` does not hold the dataset's own
    /// sample type (types the renderer widens or narrows) or does not match `old`.
    pub fn read_reusing(
        &self,
        level: usize,
        region: &Region,
        old: &Region,
        prev: &RenderVolume,
    ) -> Result<AnyVolume, OpsError> {
        let ty = self.ds.info().voxel_type;
        if prev.original_type() != ty || prev.dims() != old.dims() {
            return Ok(self.ds.read_region(level, self.t, region)?);
        }
        Ok(match prev.data() {
            VolumeData::U8(d) if ty == VoxelType::U8 => {
                AnyVolume::from(self.assemble(level, region, old, d)?)
            }
            VolumeData::U16(d) if ty == VoxelType::U16 => {
                AnyVolume::from(self.assemble(level, region, old, d)?)
            }
            VolumeData::I16(d) if ty == VoxelType::I16 => {
                AnyVolume::from(self.assemble(level, region, old, d)?)
            }
            VolumeData::F32(d) if ty == VoxelType::F32 => {
                AnyVolume::from(self.assemble(level, region, old, d)?)
            }
            _ => self.ds.read_region(level, self.t, region)?,
        })
    }

    /// `region` assembled from the overlap with `old` (samples `prev`) and store reads of the
    /// rest.
    fn assemble<T: Voxel>(
        &self,
        level: usize,
        region: &Region,
        old: &Region,
        prev: &[T],
    ) -> Result<Volume<T>, OpsError> {
        let overlap = region.intersect(old);
        let mut out = vec![T::default(); region.voxels() as usize];
        if !overlap.is_empty() {
            copy_box(&mut out, region, prev, old, &overlap);
        }
        let d = region.dims();
        for part in region_difference(region, &overlap) {
            let pd = part.dims();
            if pd.x == d.x && pd.y == d.y {
                // A whole z-slab is contiguous in the output: read straight into it.
                let slice = (d.x * d.y) as usize;
                let z0 = (part.min[2] - region.min[2]) as usize;
                let z1 = (part.max[2] - region.min[2]) as usize;
                self.ds
                    .read_region_into(level, self.t, &part, &mut out[z0 * slice..z1 * slice])?;
            } else {
                let mut tmp = vec![T::default(); part.voxels() as usize];
                self.ds.read_region_into(level, self.t, &part, &mut tmp)?;
                copy_box(&mut out, region, &tmp, &part, &part);
            }
        }
        Ok(Volume::from_vec(d, out)?)
    }
}

impl BrickSource for StoreSource {
    fn levels(&self) -> usize {
        self.ds.info().levels.len().max(1)
    }
    fn dims(&self, level: usize) -> Dims {
        self.ds
            .info()
            .level(level)
            .map(|l| l.dims)
            .unwrap_or(self.ds.info().dims)
    }
    fn spacing(&self, level: usize) -> Spacing {
        self.ds
            .info()
            .level(level)
            .map(|l| l.spacing)
            .unwrap_or(self.ds.info().spacing)
    }
    fn voxel_type(&self) -> VoxelType {
        self.ds.info().voxel_type
    }
    fn read(&self, level: usize, region: &Region) -> Result<AnyVolume, RenderError> {
        self.ds
            .read_region(level, self.t, region)
            .map_err(|e| RenderError::Source(e.to_string()))
    }
}

/// The boxes of `a` outside `b` (`b` within `a`, or empty): at most six, disjoint, z-slabs
/// first.
pub fn region_difference(a: &Region, b: &Region) -> Vec<Region> {
    if b.is_empty() {
        return vec![*a];
    }
    let (p, q) = (a.min, a.max);
    let (u, w) = (b.min, b.max);
    let boxes = [
        Region::new(p, [q[0], q[1], u[2]]),
        Region::new([p[0], p[1], w[2]], q),
        Region::new([p[0], p[1], u[2]], [q[0], u[1], w[2]]),
        Region::new([p[0], w[1], u[2]], [q[0], q[1], w[2]]),
        Region::new([p[0], u[1], u[2]], [u[0], w[1], w[2]]),
        Region::new([w[0], u[1], u[2]], [q[0], w[1], w[2]]),
    ];
    boxes.into_iter().filter(|r| !r.is_empty()).collect()
}

/// Copies the box `part` of the dense volume `src` (covering `src_region`) into `dst`
/// (covering `dst_region`), row by row, one z-slice per task.
pub fn copy_box<T: Voxel>(
    dst: &mut [T],
    dst_region: &Region,
    src: &[T],
    src_region: &Region,
    part: &Region,
) {
    let (dd, sd) = (dst_region.dims(), src_region.dims());
    let (dx, dy) = (dd.x as usize, dd.y as usize);
    let (sx, sy) = (sd.x as usize, sd.y as usize);
    let w = (part.max[0] - part.min[0]) as usize;
    let slice = dx * dy;
    let z0 = (part.min[2] - dst_region.min[2]) as usize;
    let z1 = (part.max[2] - dst_region.min[2]) as usize;
    dst[z0 * slice..z1 * slice]
        .par_chunks_mut(slice)
        .enumerate()
        .for_each(|(i, out)| {
            let z = part.min[2] + i as u64;
            let szi = (z - src_region.min[2]) as usize;
            for y in part.min[1]..part.max[1] {
                let d = (y - dst_region.min[1]) as usize * dx
                    + (part.min[0] - dst_region.min[0]) as usize;
                let s = (szi * sy + (y - src_region.min[1]) as usize) * sx
                    + (part.min[0] - src_region.min[0]) as usize;
                out[d..d + w].copy_from_slice(&src[s..s + w]);
            }
        });
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use voltile_formats::synth::{SynthKind, SynthSpec, generator};
    use voltile_store::{ImportOptions, NoProgress, Store};

    #[test]
    fn difference_tiles_the_rest_exactly() {
        let a = Region::new([2, 3, 4], [20, 17, 15]);
        for b in [
            Region::new([5, 6, 7], [9, 10, 11]),
            Region::new([2, 3, 4], [20, 17, 15]),
            Region::new([2, 3, 4], [10, 17, 15]),
            Region::new([4, 3, 9], [20, 12, 15]),
        ] {
            let parts = region_difference(&a, &b);
            let total: u64 = parts.iter().map(|p| p.voxels()).sum();
            assert_eq!(total + b.voxels(), a.voxels(), "{b}");
            for (i, p) in parts.iter().enumerate() {
                assert_eq!(p.intersect(&b).voxels(), 0);
                assert_eq!(p.intersect(&a), *p);
                for q in &parts[i + 1..] {
                    assert_eq!(p.intersect(q).voxels(), 0);
                }
            }
        }
    }

    #[test]
    fn a_moved_region_assembled_from_the_old_one_equals_a_fresh_read() {
        let root = tempfile::tempdir().unwrap();
        let store = Store::open(root.path()).unwrap();
        let opts = ImportOptions {
            chunk: 16,
            ..ImportOptions::default()
        };
        for ty in [VoxelType::U8, VoxelType::F32, VoxelType::I8] {
            let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(50, 44, 39), ty);
            let mut r = generator(&spec).unwrap();
            let name = format!("b{}", ty.name());
            store.import(&name, r.as_mut(), &opts, &NoProgress).unwrap();
            let src = StoreSource::new(store.dataset(&name).unwrap(), 0);
            let old = Region::new([10, 8, 6], [34, 30, 26]);
            let prev = voltile_render::load_lens(&src, 0, &old).unwrap();
            for new in [
                Region::new([16, 8, 6], [40, 30, 26]),
                Region::new([4, 8, 6], [28, 30, 26]),
                Region::new([10, 13, 6], [34, 35, 26]),
                Region::new([10, 8, 0], [34, 30, 20]),
                Region::new([13, 2, 11], [37, 24, 31]),
                Region::new([40, 30, 30], [50, 44, 39]),
            ] {
                let got = src.read_reusing(0, &new, &old, &prev).unwrap();
                let want = src.dataset().read_region(0, 0, &new).unwrap();
                assert_eq!(got.as_bytes(), want.as_bytes(), "{} {new}", ty.name());
            }
        }
    }

    #[test]
    fn placement_matches_the_renderers_lens_loader() {
        let root = tempfile::tempdir().unwrap();
        let store = Store::open(root.path()).unwrap();
        let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(80, 72, 66), VoxelType::U8);
        let mut r = generator(&spec).unwrap();
        let opts = ImportOptions {
            chunk: 16,
            ..ImportOptions::default()
        };
        store.import("b", r.as_mut(), &opts, &NoProgress).unwrap();
        let src = StoreSource::new(store.dataset("b").unwrap(), 0);
        let lens0 = Region::new([8, 4, 6], [24, 20, 22]);
        let lens = voltile_render::load_lens(&src, 1, &lens0).unwrap();
        assert_eq!(
            lens.placement(),
            src.placement(1, &lens0.at_coarser_level(1))
        );
    }
}
