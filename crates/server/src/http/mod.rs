//! The HTTP / WebSocket layer, the only code that sees the whole [`AppState`]: the router,
//! the middleware (JSON errors, access token), and one module per group of routes. Handlers
//! parse the request, call a service and shape the answer; they hold no state of their own.
//!
//! - `datasets`: catalog, region reads, histograms, statistics, isosurfaces (through
//!   `voltile-ops`, within the memory budget), status.
//! - `jobs`, `tf`, `scenes` (REST), `ws` (a scene's WebSocket and its frames), `views` (slices,
//!   oblique planes, probes, histograms of a scene), `walls` (the tiles of `--wall` walls for
//!   browsers), `openapi`, `assets` (the built-in viewer),
//!   `zarr` (every dataset as a read-only Zarr v3 / OME-Zarr store under `/zarr/`).
//! - `params` (query strings and region selections), `json` (request bodies).

pub mod assets;
pub mod datasets;
pub(crate) mod files;
pub mod guard;
pub mod jobs;
pub mod json;
pub mod openapi;
pub mod params;
pub mod scenes;
pub mod tf;
pub mod views;
pub mod walls;
pub mod ws;
pub mod zarr;

use crate::app::AppState;
use crate::error::ServerError;
use axum::Router;
use axum::extract::Request;
use axum::http::header;
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use tower_http::compression::CompressionLayer;

/// The application: every route, the JSON-error middleware and the request guards of
/// [`guard`] (Host, Origin, access token, JSON bodies), compression on `/api`, and the web
/// viewer at `/` (built in, or the folder `web_root`).
pub fn router(state: AppState, web_root: Option<&std::path::Path>, guard: guard::Guard) -> Router {
    let api = Router::new()
        .route("/api/openapi.json", {
            let cookie = guard.cookie_name().to_string();
            get(move |app: AppState| openapi_document(app, cookie.clone()))
        })
        .route("/api/status", get(datasets::status))
        .route("/api/datasets", get(datasets::list))
        .route(
            "/api/datasets/{name}",
            get(datasets::info).delete(datasets::remove),
        )
        .route("/api/datasets/{name}/histogram", get(datasets::histogram))
        .route("/api/datasets/{name}/stats", get(datasets::stats))
        .route("/api/datasets/{name}/time-stats", get(datasets::time_stats))
        .route("/api/datasets/{name}/isosurface", get(datasets::isosurface))
        .route("/api/datasets/{name}/isopoints", get(datasets::isopoints))
        .route("/api/jobs", get(jobs::list_jobs).post(jobs::create_job))
        .route("/api/jobs/{id}", get(jobs::get_job))
        .route("/api/movies", axum::routing::post(jobs::create_movie))
        .route("/api/tf", get(tf::list_tf))
        .route(
            "/api/tf/{name}",
            get(tf::get_tf).put(tf::put_tf).delete(tf::delete_tf),
        )
        .route(
            "/api/scenes",
            get(scenes::list_scenes).post(scenes::create_scene),
        )
        .route(
            "/api/scenes/{id}",
            get(scenes::get_scene).delete(scenes::delete_scene),
        )
        .route(
            "/api/scenes/{id}/events",
            axum::routing::post(scenes::post_events),
        )
        .route("/api/scenes/{id}/frame", get(views::frame))
        .route("/api/scenes/{id}/cached-steps", get(views::cached_steps))
        .route("/api/scenes/{id}/slice", get(views::slice))
        .route("/api/scenes/{id}/oblique", get(views::oblique))
        .route("/api/scenes/{id}/probe", get(views::probe_scene))
        .route("/api/scenes/{id}/histogram", get(views::histogram))
        .route("/api/walls", get(walls::list))
        .route("/api/walls/{name}", get(walls::get_wall))
        // Unknown API paths are API errors, not files of the viewer.
        .route(
            "/api/{*rest}",
            axum::routing::any(|| async {
                ServerError::NotFound("no such API route (see /api/openapi.json)".into())
            }),
        )
        .layer(CompressionLayer::new());
    // The region endpoint compresses on the compute pool itself (see `datasets::region`), so it sits
    // outside the compression layer, and so do a job's files (an MP4 is compressed already, and
    // its byte ranges address the file as stored).
    let mut app = Router::new()
        .route("/api/datasets/{name}/region", get(datasets::region))
        .route("/api/jobs/{id}/{file}", get(jobs::job_file))
        // PNG already, and long-polled: outside compression too.
        .route(
            "/api/walls/{name}/tiles/{tile}/frame",
            get(walls::tile_frame),
        )
        .merge(api)
        .route("/ws/scene/{id}", get(ws::ws_scene))
        // The datasets as plain Zarr stores: files streamed as stored, outside compression.
        .route("/zarr/", get(zarr::index))
        .route("/zarr/{*path}", {
            let guard = guard.clone();
            get(move |app: AppState, path, headers| {
                zarr::get_key(app, guard.clone(), path, headers)
            })
        });
    app = match web_root {
        Some(w) => app.fallback_service(tower_http::services::ServeDir::new(w)),
        None => app.fallback(assets::embedded),
    };
    app.layer(middleware::from_fn(json_errors))
        .layer(middleware::from_fn_with_state(guard, guard::check))
        .with_state(state)
}

/// `GET /api/openapi.json`: the document, with the store's dataset names as examples and the
/// server's token cookie.
async fn openapi_document(app: AppState, cookie: String) -> axum::Json<serde_json::Value> {
    // The names only (no metadata read), on the light pool: bounded like the catalog.
    let store = app.store.clone();
    let names: Vec<String> = app
        .light
        .run("GET /api/openapi.json", move || store.names())
        .await
        .ok()
        .and_then(Result::ok)
        .unwrap_or_default();
    let mut doc = openapi::document(&names);
    doc["components"]["securitySchemes"]["cookie"]["name"] = cookie.into();
    axum::Json(doc)
}

/// Rewrites error responses that are not JSON (axum's extractor rejections, 404/405) into
/// `{"error": "<METHOD> <path>: <text>"}`.
async fn json_errors(req: Request, next: Next) -> Response {
    let what = format!("{} {}", req.method(), req.uri().path());
    let resp = next.run(req).await;
    let status = resp.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return resp;
    }
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if is_json {
        return resp;
    }
    let (parts, body) = resp.into_parts();
    let text = axum::body::to_bytes(body, 64 << 10)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let text = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_string()
    } else {
        text
    };
    let mut r = (
        parts.status,
        axum::Json(serde_json::json!({"error": format!("{what}: {text}")})),
    )
        .into_response();
    if let Some(a) = parts.headers.get(header::ALLOW) {
        r.headers_mut().insert(header::ALLOW, a.clone());
    }
    r
}

/// A random access token (32 hex digits from the OS's random source).
pub fn generate_token() -> String {
    let mut b = [0u8; 16];
    let ok = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut b))
        .is_ok();
    if !ok {
        // Fallback: std's randomly keyed hasher, twice.
        use std::hash::{BuildHasher, Hasher};
        for half in 0..2 {
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_u128(
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_nanos())
                    .unwrap_or(0),
            );
            b[half * 8..half * 8 + 8].copy_from_slice(&h.finish().to_le_bytes());
        }
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}
