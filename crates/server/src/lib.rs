//! `voltile-server` is Voltile's network service (the seed's Optistore transport and
//! Vol-a-Tile's frame source, §3.1.3, §4.1, §4.3): an axum + tokio HTTP API over a
//! `voltile-store` catalog — datasets by symbolic name, region reads as little-endian binary
//! (gzip/zstd when accepted), histograms, statistics, isosurfaces, derived datasets run as jobs,
//! transfer functions saved as JSON — and shared scenes over WebSockets with server-rendered,
//! progressively refined frames (wire types in `voltile-protocol`).
//!
//! Design: CPU-heavy work never runs on the async threads; it goes through two bounded
//! [`state::Pool`]s (compute and render, `spawn_blocking` behind a semaphore) so that one heavy
//! request cannot starve the rest, and a request that waits too long is answered 429. Every
//! error is JSON `{"error": "..."}` naming the request (a middleware rewrites axum's own plain
//! text rejections). Off loopback an access token is required on every request and WebSocket.
//!
//! Entry points: [`ServerConfig`], [`Server::bind`] / [`Server::run`] (or [`serve`]) and the
//! testable [`router`] over an [`AppState`].

pub mod api;
pub mod config;
pub mod demo;
mod error;
pub mod guard;
pub mod jobs;
pub mod listener;
pub mod openapi;
mod params;
pub mod persist;
pub mod render;
pub mod scene;
pub mod state;
pub mod tf;
mod views;

pub use config::{Demo, Limits, ServerConfig};
pub use error::{ApiResult, ServerError};
pub use state::AppState;

use axum::Router;
use axum::extract::Request;
use axum::http::header;
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use std::net::SocketAddr;
use tower_http::compression::CompressionLayer;

/// The application: every route, the JSON-error middleware and the request guards of `guard`
/// (Host, Origin, access token, JSON bodies), compression on `/api`, and the static `web/`
/// folder at `/` when it exists.
pub fn router(state: AppState, web_root: Option<&std::path::Path>, guard: guard::Guard) -> Router {
    let api = Router::new()
        .route(
            "/api/openapi.json",
            get(|| async { axum::Json(openapi::document()) }),
        )
        .route("/api/status", get(api::status))
        .route("/api/datasets", get(api::list_datasets))
        .route(
            "/api/datasets/{name}",
            get(api::dataset_info).delete(api::remove_dataset),
        )
        .route("/api/datasets/{name}/histogram", get(api::histogram))
        .route("/api/datasets/{name}/stats", get(api::stats))
        .route("/api/datasets/{name}/isosurface", get(api::isosurface))
        .route("/api/datasets/{name}/isopoints", get(api::isopoints))
        .route("/api/jobs", get(jobs::list_jobs).post(jobs::create_job))
        .route("/api/jobs/{id}", get(jobs::get_job))
        .route("/api/tf", get(tf::list_tf))
        .route(
            "/api/tf/{name}",
            get(tf::get_tf).put(tf::put_tf).delete(tf::delete_tf),
        )
        .route(
            "/api/scenes",
            get(scene::list_scenes).post(scene::create_scene),
        )
        .route(
            "/api/scenes/{id}",
            get(scene::get_scene).delete(scene::delete_scene),
        )
        .route(
            "/api/scenes/{id}/events",
            axum::routing::post(scene::post_events),
        )
        .route("/api/scenes/{id}/slice", get(views::slice))
        .route("/api/scenes/{id}/oblique", get(views::oblique))
        .route("/api/scenes/{id}/probe", get(views::probe_scene))
        .route("/api/scenes/{id}/histogram", get(views::histogram))
        .fallback(|| async {
            ServerError::NotFound("no such API route (see /api/openapi.json)".into())
        })
        .layer(CompressionLayer::new());
    // The region endpoint compresses on the compute pool itself (see `api::region`), so it sits
    // outside the compression layer.
    let mut app = Router::new()
        .route("/api/datasets/{name}/region", get(api::region))
        .merge(api)
        .route("/ws/scene/{id}", get(scene::ws_scene));
    if let Some(w) = web_root
        && w.is_dir()
    {
        app = app.fallback_service(tower_http::services::ServeDir::new(w));
    }
    app.layer(middleware::from_fn(json_errors))
        .layer(middleware::from_fn_with_state(guard, guard::check))
        .with_state(state)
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

/// A bound, not yet running server.
pub struct Server {
    listener: tokio::net::TcpListener,
    state: AppState,
    router: Router,
    local_addr: SocketAddr,
    demo: Option<u64>,
    conn_limits: listener::ConnLimits,
}

impl Server {
    /// Opens the store, binds the socket and prepares the router. Off loopback without a
    /// token, a token is generated ([`Server::token`]).
    pub async fn bind(mut cfg: ServerConfig) -> Result<Server, ServerError> {
        if !cfg.bind.ip().is_loopback() && cfg.token.is_none() {
            cfg.token = Some(generate_token());
        }
        let state = AppState::new(&cfg)?;
        let listener =
            tokio::net::TcpListener::bind(cfg.bind)
                .await
                .map_err(|e| ServerError::Io {
                    what: format!("cannot listen on {}", cfg.bind),
                    source: e,
                })?;
        let local_addr = listener.local_addr().map_err(|e| ServerError::Io {
            what: "local address".into(),
            source: e,
        })?;
        let empty = state.store.list().map(|l| l.is_empty()).unwrap_or(false);
        let demo = match cfg.demo {
            Demo::On => Some(cfg.demo_size),
            Demo::IfEmpty if empty => Some(cfg.demo_size),
            _ => None,
        };
        let guard = guard::Guard::new(&cfg, local_addr, state.token.clone());
        let router = router(state.clone(), cfg.web_root.as_deref(), guard);
        let fd_limit = listener::raise_fd_limit();
        let conn_limits = listener::ConnLimits::new(&cfg.limits, fd_limit);
        if conn_limits.max_connections < cfg.limits.max_connections {
            tracing::info!(
                max_connections = conn_limits.max_connections,
                fd_limit = fd_limit.unwrap_or(0),
                "connection limit lowered below the open-file limit"
            );
        }
        Ok(Server {
            listener,
            state,
            router,
            local_addr,
            demo,
            conn_limits,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The access token in force, if any.
    pub fn token(&self) -> Option<&str> {
        self.state.token.as_deref()
    }

    /// The URL to open (with `?token=` when a token is required).
    pub fn url(&self) -> String {
        let host = if self.local_addr.ip().is_unspecified() {
            SocketAddr::new(std::net::Ipv4Addr::LOCALHOST.into(), self.local_addr.port())
        } else {
            self.local_addr
        };
        match self.token() {
            Some(t) => format!("http://{host}/?token={t}"),
            None => format!("http://{host}/"),
        }
    }

    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Serves until the process ends (demo data, if due, is generated in the background).
    pub async fn run(self) -> Result<(), ServerError> {
        self.run_until(std::future::pending()).await
    }

    /// Serves until `shutdown` completes, then stops accepting and lets in-flight requests
    /// finish (see [`listener`]).
    pub async fn run_until(
        self,
        shutdown: impl std::future::Future<Output = ()> + Send,
    ) -> Result<(), ServerError> {
        if let Some(size) = self.demo {
            let st = self.state.clone();
            tokio::task::spawn_blocking(move || demo::generate(&st, size));
        }
        tracing::info!(addr = %self.local_addr, max_connections = self.conn_limits.max_connections, "serving");
        listener::serve(self.listener, self.router, self.conn_limits, shutdown).await;
        Ok(())
    }
}

/// Binds and serves `cfg` until the process ends.
pub async fn serve(cfg: ServerConfig) -> Result<(), ServerError> {
    Server::bind(cfg).await?.run().await
}
