//! The one error type of the store: every variant names the dataset or path it is about.

use std::path::PathBuf;
use thiserror::Error;

/// Errors from the catalog, import and region reads.
#[derive(Debug, Error)]
pub enum StoreError {
    #[error("no dataset named {name:?} in the store")]
    NotFound { name: String },
    #[error("invalid dataset name {name:?}: {why}")]
    BadName { name: String, why: String },
    #[error("a dataset named {name:?} already exists (use overwrite to replace it)")]
    Exists { name: String },
    #[error(transparent)]
    Format(#[from] voltile_formats::FormatError),
    #[error("{path}: zarr: {message}")]
    Zarr { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("dataset {name:?}: region {region} {why}")]
    Region {
        name: String,
        region: String,
        why: String,
    },
    #[error("dataset {name:?}: {why}")]
    Invalid { name: String, why: String },
    #[error("{path}: invalid metadata: {why}")]
    Metadata { path: PathBuf, why: String },
    #[error("invalid option: {0}")]
    Options(String),
    #[error("import of dataset {name:?} failed: {source}")]
    Import {
        name: String,
        source: Box<StoreError>,
    },
}

impl StoreError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        StoreError::Io {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn zarr(path: impl Into<PathBuf>, e: impl std::fmt::Display) -> Self {
        StoreError::Zarr {
            path: path.into(),
            message: e.to_string(),
        }
    }
    pub(crate) fn meta(path: impl Into<PathBuf>, why: impl Into<String>) -> Self {
        StoreError::Metadata {
            path: path.into(),
            why: why.into(),
        }
    }
}
