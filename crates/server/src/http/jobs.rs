//! `POST /api/jobs`, `GET /api/jobs`, `GET /api/jobs/{id}`: derived datasets as jobs (the
//! job table and the work are in [`crate::jobs`]).

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::http::json::read_json;
use crate::http::params::Params;
use crate::jobs::{JobContext, JobRequest};
use axum::Json;
use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

/// `POST /api/jobs`: 202 with the queued job.
pub async fn create_job(State(app): State<AppState>, body: Body) -> ApiResult<Response> {
    let what = "POST /api/jobs";
    let req: JobRequest = read_json(body, app.limits.max_upload_bytes, what, None).await?;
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
pub async fn list_jobs(State(app): State<AppState>) -> Json<serde_json::Value> {
    Json(app.jobs.list())
}

/// `GET /api/jobs/{id}`
pub async fn get_job(
    State(app): State<AppState>,
    Path(id): Path<String>,
    p: Params,
) -> ApiResult<Response> {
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
