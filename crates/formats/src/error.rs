//! [`FormatError`], the one error type of this crate.

use std::path::PathBuf;
use thiserror::Error;

/// Errors reading or writing volume files. Messages name the file, what was expected and what
/// was found.
///
/// Each message is whole in its `Display`, and no variant reports a `source()` whose text the
/// message already holds: a binary printing the chain (`{:#}` of anyhow) would otherwise repeat
/// it (`x.nii.gz: corrupt deflate stream: corrupt deflate stream`).
#[derive(Debug, Error)]
pub enum FormatError {
    /// An I/O error on `path` (its text is part of the message, so it is not a `source`).
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Core(#[from] voltile_core::CoreError),
}

impl FormatError {
    pub fn io(path: impl Into<PathBuf>, error: std::io::Error) -> Self {
        FormatError::Io {
            path: path.into(),
            error,
        }
    }
    pub fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        FormatError::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }
}
