//! JSON request bodies: read with the upload limit, parsed, every error naming the request
//! (413 past `max_upload_bytes`, 400 for a body that is not the expected JSON).

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use axum::body::Body;
use axum::extract::{FromRequest, Request};

/// A handler's JSON body, read within `max_upload_bytes` and parsed as `T`, with the request's
/// name (`METHOD /path`) for its errors. An empty body (only whitespace) is JSON `null`: `None`
/// for an optional body, refused otherwise. Whole numbers written with a fraction are read as
/// integers wherever one is expected, as in WebSocket messages
/// ([`voltile_protocol::whole_numbers_as_integers`]).
pub struct JsonBody<T> {
    pub what: String,
    pub value: T,
}

impl<T: serde::de::DeserializeOwned> FromRequest<AppState> for JsonBody<T> {
    type Rejection = ServerError;

    async fn from_request(req: Request, app: &AppState) -> Result<Self, Self::Rejection> {
        let what = format!("{} {}", req.method(), req.uri().path());
        let bytes = read_body(req.into_body(), app.limits.max_upload_bytes, &what).await?;
        let value = if bytes.iter().all(|b| b.is_ascii_whitespace()) {
            serde_json::from_value(serde_json::Value::Null).map_err(|_| {
                ServerError::BadRequest(format!(
                    "{what}: the request body is empty; a JSON document is expected"
                ))
            })?
        } else {
            let malformed = |e: serde_json::Error| {
                ServerError::BadRequest(format!("{what}: malformed JSON body: {e}"))
            };
            let mut v: serde_json::Value = serde_json::from_slice(&bytes).map_err(malformed)?;
            voltile_protocol::whole_numbers_as_integers(&mut v);
            serde_json::from_value(v).map_err(malformed)?
        };
        Ok(JsonBody { what, value })
    }
}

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
