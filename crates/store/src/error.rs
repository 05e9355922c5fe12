//! The one error type of the store: every variant names the dataset or path it is about.
//!
//! Each message is complete on its own (`to_string()` is what the server answers and the logs
//! show), so a variant that prints its cause does not also return it from
//! [`std::error::Error::source`]: the binary prints the whole chain (`{:#}`), and a cause that is
//! both printed and chained would appear twice ("x.gz: incomplete deflate stream: incomplete
//! deflate stream"). Only the transparent [`StoreError::Format`] forwards its inner error's
//! source, as if it were that error.

use std::path::PathBuf;

/// Errors from the catalog, import and region reads.
#[derive(Debug)]
pub enum StoreError {
    NotFound {
        name: String,
        /// The root URL of a store read over HTTP (a local store's path is not named: a
        /// server passes these messages on to its clients).
        remote: Option<String>,
    },
    BadName {
        name: String,
        why: String,
    },
    Exists {
        name: String,
    },
    /// A reader's error, shown as itself.
    Format(voltile_formats::FormatError),
    Zarr {
        path: PathBuf,
        message: String,
    },
    /// An I/O error on `path`; the message includes `source` (not chained, see the module doc).
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    Region {
        name: String,
        region: String,
        why: String,
    },
    Invalid {
        name: String,
        why: String,
    },
    Metadata {
        path: PathBuf,
        why: String,
    },
    Options(String),
    /// A remote store (`http://…/zarr/`) that could not be read: unreachable, refused
    /// credentials, an answer that is not what was asked.
    Remote {
        url: String,
        why: String,
    },
    /// A change (import, removal) asked of a store that is read over HTTP.
    ReadOnly {
        url: String,
        what: String,
    },
    /// An import that failed; the message includes `source` (not chained, see the module doc).
    Import {
        name: String,
        source: Box<StoreError>,
    },
}

impl std::fmt::Display for StoreError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StoreError::NotFound { name, remote: None } => {
                write!(f, "no dataset named {name:?} in the store")
            }
            StoreError::NotFound {
                name,
                remote: Some(url),
            } => write!(f, "no dataset named {name:?} in the store at {url}"),
            StoreError::BadName { name, why } => write!(f, "invalid dataset name {name:?}: {why}"),
            StoreError::Exists { name } => write!(
                f,
                "a dataset named {name:?} already exists (use overwrite to replace it)"
            ),
            StoreError::Format(e) => e.fmt(f),
            StoreError::Zarr { path, message } => {
                write!(f, "{}: zarr: {message}", path.display())
            }
            StoreError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            StoreError::Region { name, region, why } => {
                write!(f, "dataset {name:?}: region {region} {why}")
            }
            StoreError::Invalid { name, why } => write!(f, "dataset {name:?}: {why}"),
            StoreError::Metadata { path, why } => {
                write!(f, "{}: invalid metadata: {why}", path.display())
            }
            StoreError::Options(why) => write!(f, "invalid option: {why}"),
            StoreError::Remote { url, why } => write!(f, "remote store {url}: {why}"),
            StoreError::ReadOnly { url, what } => write!(
                f,
                "the store at {url} is read over HTTP and cannot be changed: {what} needs a \
                 local store directory"
            ),
            StoreError::Import { name, source } => {
                write!(f, "import of dataset {name:?} failed: {source}")
            }
        }
    }
}

impl std::error::Error for StoreError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            StoreError::Format(e) => e.source(),
            _ => None,
        }
    }
}

impl From<voltile_formats::FormatError> for StoreError {
    fn from(e: voltile_formats::FormatError) -> Self {
        StoreError::Format(e)
    }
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
