//! The part of a context level that one view sees, in whole chunks ([`ChunkSet`]), and the
//! render volume that holds just those chunks ([`read_seen`]): what a wall rank loads instead
//! of the whole level ([`crate::ContextLoad::Seen`]).
//!
//! The volume keeps the level's full extent and placement, so rays, sample positions and the
//! macro-cell grid are those of the whole level and the pixels are the same bit for bit; the
//! chunks no view sees stay zero. That is exact because a chunk is left out only when the
//! chunk grown by [`SEEN_MARGIN_VOXELS`] on every side is not seen: every voxel a seen sample
//! reads (its trilinear cell, the gradient's neighbours one voxel further) and every voxel
//! that decides whether a crossed macro cell is skipped lies in a loaded chunk. Macro cells
//! made of zeros elsewhere only change which empty cells a ray skips, never a sample it takes
//! (skipping leaves out only samples of zero opacity).

use crate::{SourceDataset, ViewError};
use std::any::Any;
use voltile_core::{AnyVolume, Dims, Region, Volume, Voxel, VoxelType};
use voltile_render::{MACRO_CELL, Placement, RenderVolume, View};

/// Voxels a chunk's box is grown by before it is tested against a view: a macro cell and its
/// one-voxel border (what decides whether a crossed cell is sampled), plus the gradient's
/// reach past a sample's cell.
pub const SEEN_MARGIN_VOXELS: u64 = MACRO_CELL as u64 + 2;

/// At most this many blocks are tested per view: a level with more chunks is tested in blocks
/// of 2, 4, … chunks along each axis, so that the test stays a fraction of a millisecond.
const MAX_BLOCKS: u64 = 32 * 32 * 32;

/// A set of blocks of one level's grid (a block: one chunk of the store, or a few along each
/// axis on a level of very many chunks).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct ChunkSet {
    /// The level's voxels.
    dims: [u64; 3],
    /// A block's voxels along each axis.
    block: [u64; 3],
    /// Blocks along each axis.
    grid: [u64; 3],
    /// One bit per block, x fastest.
    bits: Vec<u64>,
}

impl ChunkSet {
    /// No block of a level of `dims` read in chunks of `chunk` voxels.
    pub fn empty(dims: Dims, chunk: [u64; 3]) -> ChunkSet {
        let dims = dims.to_array();
        let mut block: [u64; 3] = std::array::from_fn(|a| chunk[a].clamp(1, dims[a].max(1)));
        let grid_of =
            |b: &[u64; 3]| -> [u64; 3] { std::array::from_fn(|a| dims[a].div_ceil(b[a])) };
        while grid_of(&block).iter().product::<u64>() > MAX_BLOCKS {
            block = std::array::from_fn(|a| (block[a] * 2).min(dims[a].max(1)));
        }
        let grid = grid_of(&block);
        let n = grid.iter().product::<u64>() as usize;
        ChunkSet {
            dims,
            block,
            grid,
            bits: vec![0; n.div_ceil(64)],
        }
    }

    /// The blocks of `level` of `ds` that `view` may see, each grown by
    /// [`SEEN_MARGIN_VOXELS`] ([`View::may_see_box`], conservative).
    pub fn seen(ds: &dyn SourceDataset, level: usize, view: &View) -> ChunkSet {
        let info = ds.info();
        let dims = info.level(level).map_or(info.dims, |l| l.dims);
        let mut set = ChunkSet::empty(dims, ds.chunk_shape(level));
        let placement = ds.placement(level, &dims.full_region());
        for i in 0..set.blocks() {
            let r = set.region(i);
            let (lo, hi) = grown_box(&placement, r.min, r.max, SEEN_MARGIN_VOXELS as f64);
            if view.may_see_box(lo, hi) {
                set.bits[i / 64] |= 1 << (i % 64);
            }
        }
        set
    }

    /// The voxels of block `i`.
    fn region(&self, i: usize) -> Region {
        let i = i as u64;
        let c = [
            i % self.grid[0],
            i / self.grid[0] % self.grid[1],
            i / (self.grid[0] * self.grid[1]),
        ];
        let min: [u64; 3] = std::array::from_fn(|a| c[a] * self.block[a]);
        Region::new(
            min,
            std::array::from_fn(|a| (min[a] + self.block[a]).min(self.dims[a])),
        )
    }

    /// Blocks in the set.
    pub fn len(&self) -> usize {
        self.bits.iter().map(|w| w.count_ones() as usize).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.bits.iter().all(|&w| w == 0)
    }

    /// Blocks of the level's grid, in the set or not.
    pub fn blocks(&self) -> usize {
        self.grid.iter().product::<u64>() as usize
    }

    /// Whether the two sets are of the same grid.
    fn same_grid(&self, other: &ChunkSet) -> bool {
        self.dims == other.dims && self.block == other.block
    }

    /// Whether every block of `other` is in this set.
    pub fn covers(&self, other: &ChunkSet) -> bool {
        self.same_grid(other)
            && self
                .bits
                .iter()
                .zip(&other.bits)
                .all(|(&a, &b)| b & !a == 0)
    }

    /// The blocks of either set (`other` of another grid adds nothing).
    pub fn union(&self, other: &ChunkSet) -> ChunkSet {
        let mut out = self.clone();
        if self.same_grid(other) {
            for (a, b) in out.bits.iter_mut().zip(&other.bits) {
                *a |= b;
            }
        }
        out
    }

    /// The regions of the blocks in this set and not in `other` (`None`: all of them), in
    /// grid order.
    pub fn regions_outside(&self, other: Option<&ChunkSet>) -> Vec<Region> {
        let other = other.filter(|o| self.same_grid(o));
        (0..self.blocks())
            .filter(|&i| {
                let bit = |s: &ChunkSet| s.bits[i / 64] >> (i % 64) & 1 == 1;
                bit(self) && !other.is_some_and(bit)
            })
            .map(|i| self.region(i))
            .collect()
    }
}

/// The world box of voxels `min`..`max` of a grid placed by `p` (the outer corner of its
/// voxel 0), grown by `grow` voxels on every side: what a view must not see for the voxels to
/// be left out.
pub(crate) fn grown_box(
    p: &Placement,
    min: [u64; 3],
    max: [u64; 3],
    grow: f64,
) -> ([f64; 3], [f64; 3]) {
    let s = p.spacing.to_array();
    (
        std::array::from_fn(|a| p.origin[a] + (min[a] as f64 - grow) * s[a]),
        std::array::from_fn(|a| p.origin[a] + (max[a] as f64 + grow) * s[a]),
    )
}

/// The render volume of `level` (time step `t`) of `ds` that holds the blocks of `want`, all
/// other voxels zero: the blocks `prev` holds (a volume of the same level and step made by
/// this function for `have`) are copied from it, the rest read.
pub fn read_seen(
    ds: &dyn SourceDataset,
    level: usize,
    t: u64,
    want: &ChunkSet,
    prev: Option<(&ChunkSet, &RenderVolume)>,
) -> Result<AnyVolume, ViewError> {
    let info = ds.info();
    let dims = info.level(level).map_or(info.dims, |l| l.dims);
    let ty = info.voxel_type;
    voltile_core::with_voxel_type!(ty, T => {
        let mut out = vec![T::default(); dims.voxels() as usize];
        let have = prev.and_then(|(have, v)| {
            let same = v.dims() == dims && v.original_type() == ty;
            let data = if same { stored::<T>(v) } else { None };
            data.map(|d| {
                out.copy_from_slice(d);
                have
            })
        });
        let full = dims.full_region();
        let reads = want.regions_outside(have);
        for r in &reads {
            let mut part = vec![T::default(); r.voxels() as usize];
            ds.read_into(level, t, r, bytemuck::cast_slice_mut(&mut part))?;
            voltile_ops::copy_box(&mut out, &full, &part, r, r);
        }
        let vol = Volume::from_vec(dims, out)
            .map_err(|e| ViewError::Internal(format!("seen part of level {level}: {e}")))?;
        Ok(AnyVolume::from(vol))
    })
}

/// The samples of `v` as `T`, when the renderer keeps them in the type they were read in
/// (u8, u16, i16 and f32; other types it converts on loading).
fn stored<T: Voxel>(v: &RenderVolume) -> Option<&[T]> {
    let d: &dyn Any = match v.data() {
        voltile_render::VolumeData::U8(d) => d,
        voltile_render::VolumeData::U16(d) => d,
        voltile_render::VolumeData::I16(d) => d,
        voltile_render::VolumeData::F32(d) => d,
    };
    let ok = matches!(
        v.original_type(),
        VoxelType::U8 | VoxelType::U16 | VoxelType::I16 | VoxelType::F32
    );
    d.downcast_ref::<Vec<T>>()
        .filter(|_| ok)
        .map(|d| d.as_slice())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn sets_cover_and_join_block_by_block() {
        let dims = Dims::new(40, 20, 10);
        let mut a = ChunkSet::empty(dims, [16, 16, 16]);
        assert_eq!(a.blocks(), 3 * 2);
        assert!(a.is_empty());
        let mut b = a.clone();
        a.bits[0] = 0b000011;
        b.bits[0] = 0b100001;
        let u = a.union(&b);
        assert_eq!(u.len(), 3);
        assert!(u.covers(&a) && u.covers(&b) && !a.covers(&b));
        // The last block of each axis is clipped to the level.
        let outside = u.regions_outside(Some(&a));
        assert_eq!(outside, vec![Region::new([32, 16, 0], [40, 20, 10])]);
        assert_eq!(u.regions_outside(None).len(), 3);
        // Another grid covers nothing and adds nothing.
        let other = ChunkSet::empty(dims, [8, 8, 8]);
        assert!(!other.covers(&a) && !a.covers(&other));
        assert_eq!(a.union(&other), a);
    }

    #[test]
    fn a_level_of_very_many_chunks_is_tested_in_larger_blocks() {
        let s = ChunkSet::empty(Dims::new(4096, 4096, 2048), [32, 32, 32]);
        assert!(s.blocks() as u64 <= MAX_BLOCKS, "{}", s.blocks());
        assert_eq!(s.block, [128, 128, 128]);
        assert_eq!(
            ChunkSet::empty(Dims::new(3, 2, 1), [0, 64, 64]).block,
            [1, 2, 1]
        );
    }
}
