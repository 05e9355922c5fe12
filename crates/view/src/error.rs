//! The frame service's one error type: what went wrong, named by the request ("frame", "lens
//! prefetch", a route), with a kind that the transport maps to its own status.

use thiserror::Error;

/// Errors of the frame service.
#[derive(Debug, Error)]
pub enum ViewError {
    /// The dataset (or a level of it) does not exist.
    #[error("{0}")]
    NotFound(String),
    /// Well-formed but impossible: a level that does not exist, a view or camera the renderer
    /// refuses.
    #[error("{0}")]
    Invalid(String),
    /// More than a configured limit (an image too large to encode).
    #[error("{0}")]
    TooLarge(String),
    /// Every work slot stayed busy for the queue timeout.
    #[error("{0}")]
    Busy(String),
    /// Reading the data failed.
    #[error("{0}")]
    Data(String),
    /// Something failed inside (an encoder, a worker).
    #[error("{0}")]
    Internal(String),
}

impl ViewError {
    /// Maps a store error for the request described by `what`.
    pub fn from_store(what: &str, e: voltile_store::StoreError) -> ViewError {
        use voltile_store::StoreError as S;
        let msg = format!("{what}: {e}");
        match e {
            S::NotFound { .. } => ViewError::NotFound(msg),
            S::BadName { .. } | S::Region { .. } | S::Options(_) => ViewError::Invalid(msg),
            _ => ViewError::Data(msg),
        }
    }

    /// A renderer refusal (bad view, camera or volume) for `what`.
    pub fn from_render(what: &str, e: voltile_render::RenderError) -> ViewError {
        ViewError::Invalid(format!("{what}: {e}"))
    }
}
