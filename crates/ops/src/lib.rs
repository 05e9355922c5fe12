//! `voltile-ops`: operations on *stored* datasets, shared by the CLI and the server.
//!
//! The kernels in `voltile-process` work on in-memory volumes and the store in `voltile-store`
//! reads and writes chunks; this crate is the bridge between them. It decides how much of a
//! dataset an operation reads at once (a whole level when it fits a memory limit, z-slabs with a
//! one-slice halo otherwise), runs the kernel, and stores results back as new named datasets
//! through the store's one import path (Optistore's "storing": results of data operations get a
//! symbolic name).
//!
//! - [`Selection`]: which level, time step and region of a dataset an operation reads, with
//!   [`ReadLevel::Auto`] picking the finest level that fits the memory limit.
//! - Derived datasets: [`derive_crop`], [`derive_resample`], [`derive_gradient_magnitude`].
//!   Crop and gradient stream slab by slab, so they work on datasets larger than memory;
//!   resample holds one source level and one result in memory, both checked against the limit.
//! - Analyses: [`statistics`] (exact percentiles), [`histogram_1d`], [`histogram_2d`] (read
//!   whole when the selection fits the memory limit, streamed in z-slabs otherwise, with the same
//!   results), [`isosurface`] (slab-streamed, any size) and [`isopoints`] (in memory).
//!
//! - The first look of a dataset ([`first_look`]): its first transfer function, from the stored
//!   histogram's percentiles, Kindlmann–Durkin boundary emphasis from a coarse level's gradient
//!   histogram, and the CT preset for data in Hounsfield units; new scenes and `voltile render`
//!   without `--tf` both start from it.
//!
//! - The JSON documents of the analyses ([`statistics_json`], [`histogram_1d_json`],
//!   [`histogram_2d_json`]), one for every caller: the CLI and the HTTP API answer the same
//!   selection with the same bytes.
//!
//! Physical coordinates: the centre of voxel (0, 0, 0) of level 0 is the origin; a voxel of level
//! `k` covers 2^k level-0 voxels per axis, so its centre is offset by (2^k − 1)/2 level-0 voxels
//! ([`physical_origin`]).

mod analyses;
mod bricks;
mod derive;
mod error;
pub mod first_look;
mod report;
mod selection;
mod stream;

pub use analyses::{
    histogram_1d, histogram_2d, isopoints, isosurface, statistics, stored_time_statistics,
    time_statistics,
};
pub use bricks::{StoreSource, copy_box, region_difference};
pub use derive::{derive_crop, derive_gradient_magnitude, derive_resample};
pub use error::OpsError;
pub use first_look::{FirstLook, FirstLookRule, first_look};
pub use report::{
    HIST1D_DEFAULT_BINS, HIST2D_DEFAULT_BINS, histogram_1d_json, histogram_2d_json,
    statistics_json, time_statistics_json,
};
pub use selection::{DEFAULT_MEMORY_LIMIT, ReadLevel, Selection, physical_origin};
