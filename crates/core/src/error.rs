use thiserror::Error;

/// Errors from parsing or validating Voltile's basic vocabulary (dims, regions, types).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CoreError {
    #[error("invalid dims {text:?}: {why} (expected e.g. 512x512x256)")]
    BadDims { text: String, why: String },
    #[error("invalid region {text:?}: {why} (expected x0,y0,z0:x1,y1,z1, half-open)")]
    BadRegion { text: String, why: String },
    #[error("invalid spacing {text:?}: {why} (expected e.g. 1,1,2.5 — positive, finite)")]
    BadSpacing { text: String, why: String },
    #[error("invalid orientation: {0}")]
    BadSpace(String),
    #[error("unknown voxel type {0:?} (expected one of u8 i8 u16 i16 u32 i32 f32 f64)")]
    BadVoxelType(String),
    #[error("region {region} is outside the volume {dims}")]
    RegionOutside { region: String, dims: String },
    #[error("region {0} is empty")]
    EmptyRegion(String),
    #[error("buffer of {got} voxels does not match dims {dims} ({expected} voxels)")]
    BufferSize {
        dims: String,
        expected: u64,
        got: u64,
    },
    #[error("{0}")]
    TooLarge(String),
}
