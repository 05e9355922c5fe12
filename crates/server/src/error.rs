//! The server's one error type. Every variant maps to an HTTP status and a JSON body
//! `{"error": "..."}` that names the request and what was wrong.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use thiserror::Error;

/// Errors answered to a client (4xx) or reported by [`crate::serve`].
#[derive(Debug, Error)]
pub enum ServerError {
    /// Malformed request: bad query, bad JSON, bad parameter (400).
    #[error("{0}")]
    BadRequest(String),
    /// Missing or wrong access token (401).
    #[error("{0}")]
    Unauthorized(String),
    /// Refused by a request guard: a foreign `Origin`, an unknown `Host` (403).
    #[error("{0}")]
    Forbidden(String),
    /// A request body that is not `application/json` (415).
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// A WebSocket route asked without the upgrade handshake (426, with `Upgrade: websocket`).
    #[error("{0}")]
    UpgradeRequired(String),
    /// Unknown dataset, scene, job or transfer function (404).
    #[error("{0}")]
    NotFound(String),
    /// The target already exists (409).
    #[error("{0}")]
    Conflict(String),
    /// The request asks for more than a configured limit (413).
    #[error("{0}")]
    TooLarge(String),
    /// Well-formed but impossible: region outside the volume, level that does not exist (422).
    #[error("{0}")]
    Unprocessable(String),
    /// All slots busy for longer than the queue timeout (429).
    #[error("{0}")]
    Busy(String),
    /// Something failed on the server's side (500).
    #[error("{0}")]
    Internal(String),
    /// Could not bind or serve (the I/O error's text is part of the message, so it is not a
    /// `source`: a caller printing the error chain prints it once).
    #[error("{what}: {error}")]
    Io { what: String, error: std::io::Error },
}

impl ServerError {
    pub fn status(&self) -> StatusCode {
        match self {
            ServerError::BadRequest(_) => StatusCode::BAD_REQUEST,
            ServerError::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            ServerError::Forbidden(_) => StatusCode::FORBIDDEN,
            ServerError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ServerError::UpgradeRequired(_) => StatusCode::UPGRADE_REQUIRED,
            ServerError::NotFound(_) => StatusCode::NOT_FOUND,
            ServerError::Conflict(_) => StatusCode::CONFLICT,
            ServerError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ServerError::Unprocessable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ServerError::Busy(_) => StatusCode::TOO_MANY_REQUESTS,
            ServerError::Internal(_) | ServerError::Io { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// Maps a store error for a request described by `what` (e.g. `GET /api/datasets/x`).
    pub fn from_store(what: &str, e: voltile_store::StoreError) -> ServerError {
        use voltile_store::StoreError as S;
        let msg = format!("{what}: {e}");
        match e {
            S::NotFound { .. } => ServerError::NotFound(msg),
            S::BadName { .. } | S::Options(_) => ServerError::BadRequest(msg),
            S::Exists { .. } => ServerError::Conflict(msg),
            S::Region { .. } => ServerError::Unprocessable(msg),
            S::Import { source, .. } if matches!(*source, S::Exists { .. }) => {
                ServerError::Conflict(msg)
            }
            _ => ServerError::Internal(msg),
        }
    }

    /// Maps a processing-kernel error.
    pub fn from_ops(what: &str, e: voltile_ops::OpsError) -> ServerError {
        use voltile_ops::OpsError as O;
        match e {
            O::Store(e) => ServerError::from_store(what, e),
            O::Process(e) => ServerError::from_process(what, e),
            O::TooLarge { .. } => ServerError::TooLarge(format!("{what}: {e}")),
            O::Invalid(_) | O::Core(_) => ServerError::Unprocessable(format!("{what}: {e}")),
            _ => ServerError::Internal(format!("{what}: {e}")),
        }
    }

    /// Maps a frame-service error (which already names what it was doing) for `what`.
    pub fn from_view(what: &str, e: voltile_view::ViewError) -> ServerError {
        use voltile_view::ViewError as V;
        let msg = |m: String| {
            if m.starts_with(what) {
                m
            } else {
                format!("{what}: {m}")
            }
        };
        match e {
            V::NotFound(m) => ServerError::NotFound(msg(m)),
            V::Invalid(m) => ServerError::Unprocessable(msg(m)),
            V::TooLarge(m) => ServerError::TooLarge(msg(m)),
            V::Busy(m) => ServerError::Busy(msg(m)),
            V::Data(m) | V::Internal(m) => ServerError::Internal(msg(m)),
        }
    }

    /// [`ServerError::from_view`] for errors outside any request (start-up).
    pub fn from_view_plain(e: voltile_view::ViewError) -> ServerError {
        ServerError::from_view("", e)
    }

    pub fn from_process(what: &str, e: voltile_process::ProcessError) -> ServerError {
        use voltile_process::ProcessError as P;
        let msg = format!("{what}: {e}");
        match e {
            P::TooLarge { .. } => ServerError::TooLarge(msg),
            P::BadParameter(_) => ServerError::BadRequest(msg),
            _ => ServerError::Unprocessable(msg),
        }
    }
}

/// Pool and frame-service errors carry the request's name already.
impl From<voltile_view::ViewError> for ServerError {
    fn from(e: voltile_view::ViewError) -> ServerError {
        ServerError::from_view("", e)
    }
}

impl IntoResponse for ServerError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status.is_server_error() {
            tracing::warn!(error = %self, "request failed");
        }
        let body = serde_json::json!({ "error": self.to_string() });
        let mut r = (status, axum::Json(body)).into_response();
        if matches!(self, ServerError::UpgradeRequired(_)) {
            r.headers_mut().insert(
                axum::http::header::UPGRADE,
                axum::http::HeaderValue::from_static("websocket"),
            );
        }
        r
    }
}

pub type ApiResult<T> = Result<T, ServerError>;
