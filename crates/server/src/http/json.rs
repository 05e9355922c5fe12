//! JSON request bodies: read with the upload limit, parsed, every error naming the request
//! (413 past `max_upload_bytes`, 400 for a body that is not the expected JSON).

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use axum::body::Body;
use axum::extract::{FromRequest, Request};

/// A handler's JSON body, read within `max_upload_bytes` and parsed as `T`, with the request's
/// name (`METHOD /path`) for its errors. An empty body (only whitespace) is JSON `null`: `None`
/// for an optional body, refused otherwise. JSON does not tell `3.0` from `3` (nor does the
/// JSON Schema of the OpenAPI document: both are integers), so whole numbers written with a
/// fraction are read as integers wherever one is expected.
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
            whole_numbers_as_integers(&mut v);
            serde_json::from_value(v).map_err(malformed)?
        };
        Ok(JsonBody { what, value })
    }
}

/// Rewrites every number of `v` that is a whole number in the range of `i64` or `u64` but was
/// written with a fraction or an exponent (`3.0`, `1e3`) as that integer.
fn whole_numbers_as_integers(v: &mut serde_json::Value) {
    use serde_json::Value;
    match v {
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            // -2^63 and 2^64 are exact in f64. An integer literal outside the integer types
            // is read as a float that rounds to a bound or beyond, so the open range leaves it
            // a float (and refused where an integer is expected).
            if x.fract() == 0.0 && x > -9.223_372_036_854_776e18 && x < 1.844_674_407_370_955_2e19 {
                *v = if x < 0.0 {
                    Value::from(x as i64)
                } else {
                    Value::from(x as u64)
                };
            }
        }
        Value::Array(a) => a.iter_mut().for_each(whole_numbers_as_integers),
        Value::Object(o) => o.values_mut().for_each(whole_numbers_as_integers),
        _ => {}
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses `text` as `JsonBody` parses a body.
    fn parse<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, serde_json::Error> {
        let mut v: serde_json::Value = serde_json::from_str(text)?;
        whole_numbers_as_integers(&mut v);
        serde_json::from_value(v)
    }

    #[test]
    fn whole_numbers_with_a_fraction_are_integers() {
        #[derive(serde::Deserialize, Debug, PartialEq)]
        struct T {
            t: u64,
            d: [i64; 2],
            x: f64,
        }
        let t: T = parse(r#"{"t": 3.0, "d": [-2.0, 1e3], "x": 0.5}"#).unwrap();
        assert_eq!(
            t,
            T {
                t: 3,
                d: [-2, 1000],
                x: 0.5
            }
        );
        // An integer literal beyond i64 is not clamped into it.
        assert!(parse::<T>(r#"{"t": 1, "d": [-9223372036854775809, 0], "x": 1}"#).is_err());
        // A fraction is still not an integer.
        assert!(parse::<T>(r#"{"t": 3.5, "d": [0, 0], "x": 1}"#).is_err());
    }
}
