//! Voltile's shared vocabulary. Everything here is plain data and arithmetic, with no I/O, so that
//! every other crate (formats, store, process, render, server) can depend on it without pulling in
//! anything heavy.
//!
//! Conventions used throughout Voltile:
//! - Coordinates and extents are written **x, y, z** (x fastest-varying), as users type them
//!   (`--dims 512x256x128`, `--region 0,0,0:256,256,256`).
//! - Voxel buffers are dense and C-ordered **z, y, x**: the voxel at (x, y, z) is at index
//!   `x + dims.x * (y + dims.y * z)`. That is the byte order of a raw volume file and the axis order
//!   (`t, z, y, x`) of the OME-Zarr arrays in the store.
//! - Regions are half-open boxes `[min, max)` in voxels.
//!
//! Main types: [`VoxelType`] and the [`Voxel`] trait, [`Dims`], [`Region`], [`Spacing`],
//! [`Volume`] / [`AnyVolume`], [`RunningStats`] and [`Histogram`].

pub mod camera;
pub mod cpu;
mod dims;
mod error;
pub mod memory;
pub mod mesh;
pub mod space;
mod stats;
pub mod tf;
mod volume;
mod voxel;

pub use camera::{Camera, Frustum, PixelRect, Projection};
pub use dims::{Dims, Region, Spacing};
pub use error::CoreError;
pub use mesh::{EdgeReport, Mesh, PointCloud};
pub use space::{Frame, Space};
pub use stats::{Histogram, RunningStats, Stats};
pub use tf::TransferFunction;
pub use volume::{AnyVolume, Volume};
pub use voxel::{Endian, Voxel, VoxelType};

/// Applies `$body` with `$t` bound to the Rust type of a [`VoxelType`] value.
///
/// ```
/// use voltile_core::{with_voxel_type, VoxelType, Voxel};
/// let size = with_voxel_type!(VoxelType::U16, T => std::mem::size_of::<T>());
/// assert_eq!(size, 2);
/// ```
#[macro_export]
macro_rules! with_voxel_type {
    ($ty:expr, $t:ident => $body:expr) => {
        match $ty {
            $crate::VoxelType::U8 => {
                type $t = u8;
                $body
            }
            $crate::VoxelType::I8 => {
                type $t = i8;
                $body
            }
            $crate::VoxelType::U16 => {
                type $t = u16;
                $body
            }
            $crate::VoxelType::I16 => {
                type $t = i16;
                $body
            }
            $crate::VoxelType::U32 => {
                type $t = u32;
                $body
            }
            $crate::VoxelType::I32 => {
                type $t = i32;
                $body
            }
            $crate::VoxelType::F32 => {
                type $t = f32;
                $body
            }
            $crate::VoxelType::F64 => {
                type $t = f64;
                $body
            }
        }
    };
}
