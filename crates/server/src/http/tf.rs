//! Transfer functions over HTTP: the built-in presets and saved functions, stored as JSON files
//! `<store root>/tf/<name>.json` (names validated like dataset names, written atomically).

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::http::json::JsonBody;
use crate::http::params::Params;
use axum::Json;
use axum::extract::Path;
use axum::response::{IntoResponse, Response};
use serde_json::json;
use std::path::PathBuf;
use voltile_core::tf::{Preset, TransferFunction};

fn tf_dir(app: &AppState) -> PathBuf {
    app.state_dir.join("tf")
}

fn check_name(what: &str, name: &str) -> ApiResult<()> {
    voltile_store::validate_name(name).map_err(|e| {
        ServerError::BadRequest(format!(
            "{what}: invalid transfer-function name: {}",
            e.to_string().replace("dataset name", "name")
        ))
    })
}

fn saved_names(app: &AppState) -> Vec<String> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(tf_dir(app)) {
        for e in rd.flatten() {
            let n = e.file_name();
            if let Some(s) = n.to_str().and_then(|s| s.strip_suffix(".json"))
                && voltile_store::validate_name(s).is_ok()
            {
                out.push(s.to_string());
            }
        }
    }
    out.sort();
    out
}

/// `GET /api/tf`: preset and saved names.
pub async fn list_tf(app: AppState) -> Json<serde_json::Value> {
    let presets: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
    Json(json!({"presets": presets, "saved": saved_names(&app)}))
}

/// `GET /api/tf/{name}?dataset=&domain=lo,hi`: a saved function, else a preset over the
/// dataset's value range (or `domain`, default 0,1).
pub async fn get_tf(app: AppState, p: Params, Path(name): Path<String>) -> ApiResult<Response> {
    check_name(&p.what, &name)?;
    // Every parameter is checked, whether or not a saved function makes it moot.
    let domain = match p.list::<f64, 2>("domain", "two numbers lo,hi")? {
        Some([lo, hi]) if !(lo.is_finite() && hi.is_finite() && hi > lo) => {
            return Err(ServerError::Unprocessable(format!(
                "{}: parameter domain={lo},{hi} must be lo,hi with hi > lo",
                p.what
            )));
        }
        d => d,
    };
    let dataset = p.str("dataset");
    if let Some(ds) = dataset {
        voltile_store::validate_name(ds).map_err(|e| ServerError::from_store(&p.what, e))?;
    }
    let path = tf_dir(&app).join(format!("{name}.json"));
    if let Ok(text) = std::fs::read_to_string(&path) {
        let tf = TransferFunction::from_json(&text).map_err(|e| {
            ServerError::Internal(format!("{}: saved file {}: {e}", p.what, path.display()))
        })?;
        return Ok(Json(tf).into_response());
    }
    let preset: Preset = name.parse().map_err(|_| {
        ServerError::NotFound(format!(
            "{}: no saved transfer function {name:?} and no preset of that name (presets: {})",
            p.what,
            Preset::ALL.map(|p| p.name()).join(", ")
        ))
    })?;
    let domain = if let Some(ds) = dataset {
        let info = app
            .store
            .info(ds)
            .map_err(|e| ServerError::from_store(&p.what, e))?;
        let (lo, hi) = info.value_range;
        if hi > lo { [lo, hi] } else { [lo, lo + 1.0] }
    } else {
        domain.unwrap_or([0.0, 1.0])
    };
    Ok(Json(TransferFunction::preset(preset, domain)).into_response())
}

/// `PUT /api/tf/{name}`: validates and saves a transfer function.
pub async fn put_tf(
    app: AppState,
    Path(name): Path<String>,
    body: JsonBody<serde_json::Value>,
) -> ApiResult<Response> {
    check_name(&body.what, &name)?;
    let (what, v) = (body.what, body.value);
    let tf = TransferFunction::from_json(&v.to_string())
        .map_err(|e| ServerError::Unprocessable(format!("{what}: {e}")))?;
    let dir = tf_dir(&app);
    std::fs::create_dir_all(&dir)
        .map_err(|e| ServerError::Internal(format!("{what}: {}: {e}", dir.display())))?;
    let path = dir.join(format!("{name}.json"));
    voltile_formats::image::write_file_atomic(&path, tf.to_json().as_bytes())
        .map_err(|e| ServerError::Internal(format!("{what}: {e}")))?;
    Ok(Json(json!({"saved": name})).into_response())
}

/// `DELETE /api/tf/{name}`
pub async fn delete_tf(app: AppState, Path(name): Path<String>, p: Params) -> ApiResult<Response> {
    let what = p.what;
    check_name(&what, &name)?;
    let path = tf_dir(&app).join(format!("{name}.json"));
    match std::fs::remove_file(&path) {
        Ok(()) => Ok(Json(json!({"removed": name})).into_response()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(ServerError::NotFound(format!(
            "{what}: no saved transfer function {name:?}"
        ))),
        Err(e) => Err(ServerError::Internal(format!("{what}: {e}"))),
    }
}
