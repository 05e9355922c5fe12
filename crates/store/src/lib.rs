//! `voltile-store` owns Voltile's data at rest: the catalog of named datasets and the chunked
//! multi-resolution store behind it.
//!
//! A [`Store`] maps symbolic names to datasets under a root directory, one OME-Zarr (NGFF 0.5,
//! Zarr v3, written with `zarrs`) multiscale image per dataset: `<root>/<name>.ome.zarr`, axes
//! `t, z, y, x` (`t` only for time series), cubic chunks (64³ by default), zstd by default, optional
//! sharding, and a 2×2×2-mean pyramid down to ≤ 64 voxels on the longest axis. Besides the
//! standard `ome` attribute the group carries a `voltile` attribute: the [`DatasetInfo`]
//! (statistics per level, a 256-bin histogram of level 0, provenance, chunking).
//!
//! - **Import** ([`Store::import`]) streams any [`voltile_formats::VolumeReader`] slab by slab in
//!   one pass — chunks encoded in parallel, statistics, histogram and every pyramid level built on
//!   the fly — into a hidden temporary directory that is made durable (one `syncfs`) and
//!   published by rename, or for an overwrite by an atomic exchange with the old dataset
//!   (`publish`). A failed or interrupted import leaves nothing visible, and a crash at any
//!   step leaves the old dataset or the complete new one. Derived datasets (results of operations) are
//!   stored through the same path from a `MemoryReader` or a [`Dataset::region_reader`].
//! - **Read** ([`Dataset::read_region`]) decodes only the chunks a region touches, through one
//!   bounded LRU chunk cache shared by all datasets of a store ([`Store::cache_stats`]).
//! - **Remote stores** ([`Store::open_url`]) read a Voltile server's `/zarr/` export over
//!   HTTP with the same chunk cache and region reads; changes are refused. A store in
//!   S3-compatible object storage (`s3://bucket/prefix`, `crate::s3`) is read the same way,
//!   and imports into it are uploaded with the root `zarr.json` last.
//! - **Foreign data** ([`open_foreign`]) reads level 0 of Zarr v3 arrays and OME-Zarr 0.5 / 0.4
//!   images written by other tools.
//!
//! This crate depends on `voltile-core` and `voltile-formats` only; the renderer never sees it.

mod cache;
mod catalog;
mod dataset;
mod error;
pub mod fault;
mod foreign;
mod fsstore;
mod import;
mod meta;
mod options;
mod publish;
mod remote;
mod s3;

pub use cache::CacheStats;
pub use catalog::{DATASET_SUFFIX, DEFAULT_CACHE_BUDGET, REMOTE_RECHECK, Store};
pub use dataset::Dataset;
pub use error::StoreError;
pub use foreign::open_foreign;
pub use meta::{DatasetInfo, LevelInfo, StepSummary};
pub use options::{
    AUTO_SHARD_ABOVE_BYTES, AUTO_SHARD_SLAB_BYTES, Compression, ImportOptions, NoProgress,
    Progress, validate_name,
};
