use thiserror::Error;

/// Errors of operations on stored datasets.
#[derive(Debug, Error)]
pub enum OpsError {
    #[error(transparent)]
    Store(#[from] voltile_store::StoreError),
    #[error(transparent)]
    Process(#[from] voltile_process::ProcessError),
    #[error(transparent)]
    Format(#[from] voltile_formats::FormatError),
    #[error(transparent)]
    Core(#[from] voltile_core::CoreError),
    #[error(
        "{what} needs {needed_bytes} bytes in memory, over the limit of {limit_bytes} bytes; {hint}"
    )]
    TooLarge {
        what: String,
        needed_bytes: u64,
        limit_bytes: u64,
        hint: String,
    },
    #[error("{0}")]
    Invalid(String),
}
