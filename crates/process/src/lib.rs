//! Voltile's compute kernels on in-memory volumes: crop, resample, gradient, histograms,
//! statistics, isosurfaces and isopoints. Pure computation: no I/O, no store, no formats — callers
//! (the CLI, the server) read volumes in and write results out.
//!
//! Every kernel is generic over [`voltile_core::Voxel`] and has an [`AnyVolume`] front door in
//! [`any`]. Kernels work on dense z,y,x slices, parallelise over z-slices or slabs with rayon and
//! allocate nothing per voxel. Sizes are validated before large allocations ([`ProcessError`]
//! says what was asked and what the limit is), and bad input never panics.
//!
//! Modules: [`crop`], [`resample`] (cell-centred trilinear; box filter for whole-factor
//! shrinking), [`gradient`] (central differences on the fly), [`histogram`] (1D, and the fused
//! value × |∇v| 2D histogram), [`stats`] (exact percentiles), [`iso`] (marching cubes with shared
//! vertices, slab streaming, isopoints) and [`plot`] (labelled 1D and 2D histogram pictures as
//! RGB pixels).

mod alloc;
pub mod any;
pub mod crop;
mod error;
pub mod gradient;
pub mod histogram;
pub mod iso;
pub mod plot;
pub mod resample;
mod simd;
pub mod stats;

pub use crop::{crop, crop_into};
pub use error::{ProcessError, Result};
pub use gradient::{
    GradRow, GradientField, gradient_magnitude, max_gradient_magnitude, max_gradient_magnitude_in,
};
pub use histogram::{
    Hist2dBuilder, Hist2dOptions, Histogram2d, finite_min_max, histogram_1d, histogram_2d,
};
pub use iso::{
    EmptyReason, IsoOptions, Isopoints, Isosurface, SlabIsosurfacer, isopoints, isosurface,
};
pub use plot::{PlotOptions, RgbImage, plot_histogram_1d, plot_histogram_2d};
pub use resample::{DEFAULT_LIMIT_BYTES, ResampleMethod, resample, resample_method};
pub use stats::{PERCENTILES, Percentiles, StatsStream, VolumeStats, statistics, summary};

pub use voltile_core::AnyVolume;
