//! `POST /api/jobs`, `GET /api/jobs`, `GET /api/jobs/{id}`: derived datasets as jobs (the
//! job table and the work are in [`crate::jobs`]).

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::http::json::JsonBody;
use crate::http::params::Params;
use crate::jobs::{JobContext, JobRequest};
use axum::Json;
use axum::extract::Path;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

/// `POST /api/jobs`: 202 with the queued job.
pub async fn create_job(app: AppState, body: JsonBody<JobRequest>) -> ApiResult<Response> {
    let (what, req) = (body.what.as_str(), body.value);
    let cx = JobContext {
        store: app.store.clone(),
        compute: app.compute.clone(),
        frames: app.frames.clone(),
        limits: app.limits.clone(),
    };
    let view = app.jobs.submit(&cx, what, req)?;
    Ok((StatusCode::ACCEPTED, Json(view)).into_response())
}

/// `GET /api/jobs`
pub async fn list_jobs(app: AppState) -> Json<serde_json::Value> {
    Json(app.jobs.list())
}

/// `GET /api/jobs/{id}`
pub async fn get_job(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let what = p.what;
    let n: u64 = id
        .parse()
        .map_err(|_| ServerError::BadRequest(format!("{what}: job id {id:?} is not a number")))?;
    let j = app
        .jobs
        .get(n)
        .ok_or_else(|| ServerError::NotFound(format!("{what}: no job {n}")))?;
    Ok(Json(j).into_response())
}
