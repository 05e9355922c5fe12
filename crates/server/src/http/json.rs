//! JSON request bodies: read with the upload limit, parsed, every error naming the request
//! (413 past `max_upload_bytes`, 400 for a body that is not the expected JSON).

use crate::error::{ApiResult, ServerError};
use axum::body::Body;

/// Reads a request body with the upload limit; errors name the request.
pub async fn read_body(body: Body, limit: usize, what: &str) -> ApiResult<axum::body::Bytes> {
    axum::body::to_bytes(body, limit).await.map_err(|e| {
        if std::error::Error::source(&e).is_some_and(|s| s.to_string().contains("length limit"))
            || e.to_string().contains("length limit")
        {
            ServerError::TooLarge(format!(
                "{what}: the request body is larger than the limit of {limit} bytes (max_upload_bytes)"
            ))
        } else {
            ServerError::BadRequest(format!("{what}: could not read the request body: {e}"))
        }
    })
}

/// Reads and parses a JSON body with the upload limit; an empty body (only whitespace) is
/// `empty()` when given, else refused.
pub async fn read_json<T: serde::de::DeserializeOwned>(
    body: Body,
    limit: usize,
    what: &str,
    empty: Option<fn() -> T>,
) -> ApiResult<T> {
    let bytes = read_body(body, limit, what).await?;
    if let Some(f) = empty
        && bytes.iter().all(|b| b.is_ascii_whitespace())
    {
        return Ok(f());
    }
    serde_json::from_slice(&bytes)
        .map_err(|e| ServerError::BadRequest(format!("{what}: malformed JSON body: {e}")))
}
