use thiserror::Error;

/// Errors from the processing kernels. Every one is raised before any large allocation.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ProcessError {
    /// Region outside the volume, empty region, or a buffer that does not match its dims.
    #[error(transparent)]
    Core(#[from] voltile_core::CoreError),
    /// A result would exceed the caller's memory limit; refused before allocating.
    #[error(
        "{what}: result of {dims} would need {needed_bytes} bytes, more than the limit of {limit_bytes} bytes"
    )]
    TooLarge {
        what: String,
        dims: String,
        needed_bytes: u128,
        limit_bytes: u64,
    },
    /// A parameter out of its domain (zero bins, zero dims, NaN level, bad range, ...).
    #[error("{0}")]
    BadParameter(String),
    /// Slabs handed to a streaming kernel out of order or with the wrong shape.
    #[error("slab stream: {0}")]
    BadSlab(String),
}

pub type Result<T, E = ProcessError> = std::result::Result<T, E>;
