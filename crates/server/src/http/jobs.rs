//! `POST /api/jobs`, `POST /api/movies`, `GET /api/jobs`, `GET /api/jobs/{id}` and
//! `GET /api/jobs/{id}/{file}`: derived datasets and movies as jobs (the job table and the
//! work are in [`crate::jobs`] and [`crate::movies`]).

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::http::files::send_file;
use crate::http::json::JsonBody;
use crate::http::params::Params;
use crate::jobs::{JobContext, JobRequest};
use crate::movies::MovieRequest;
use axum::Json;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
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

/// `POST /api/movies`: 202 with the queued movie job.
pub async fn create_movie(app: AppState, body: JsonBody<MovieRequest>) -> ApiResult<Response> {
    let view = crate::movies::submit(&app, &body.what, body.value).await?;
    Ok((StatusCode::ACCEPTED, Json(view)).into_response())
}

fn job_id(what: &str, id: &str) -> ApiResult<u64> {
    id.parse()
        .map_err(|_| ServerError::BadRequest(format!("{what}: job id {id:?} is not a number")))
}

/// `GET /api/jobs/{id}/{file}`: a finished job's file (a movie's `movie.mp4`, `keys.toml`),
/// with byte ranges (a `<video>` seeks with them).
pub async fn job_file(
    app: AppState,
    Path((id, name)): Path<(String, String)>,
    p: Params,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let what = p.what;
    let n = job_id(&what, &id)?;
    let file = app.jobs.download(&what, n, &name)?;
    let mut base = HeaderMap::new();
    let kind = if name.ends_with(".mp4") {
        "video/mp4"
    } else {
        "application/toml"
    };
    base.insert(header::CONTENT_TYPE, HeaderValue::from_static(kind));
    if let Ok(v) = HeaderValue::from_str(&format!("inline; filename=\"voltile-job-{n}-{name}\"")) {
        base.insert(header::CONTENT_DISPOSITION, v);
    }
    send_file(&what, &file, &headers, base, "the file is gone").await
}

/// `GET /api/jobs/{id}`
pub async fn get_job(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let what = p.what;
    let n = job_id(&what, &id)?;
    let j = app
        .jobs
        .get(n)
        .ok_or_else(|| ServerError::NotFound(format!("{what}: no job {n}")))?;
    Ok(Json(j).into_response())
}
