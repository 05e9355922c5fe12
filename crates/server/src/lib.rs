//! `voltile-server` is Voltile's network service (the seed's Optistore transport and
//! Vol-a-Tile's frame source, §3.1.3, §4.1, §4.3): an axum + tokio HTTP API over a
//! `voltile-store` catalog — datasets by symbolic name, region reads as little-endian binary
//! (gzip/zstd when accepted), histograms, statistics, isosurfaces, derived datasets run as jobs,
//! transfer functions saved as JSON — and shared scenes over WebSockets with progressively
//! refined frames from the frame service (`voltile-view`; wire types in `voltile-protocol`).
//!
//! Layout, bottom to top: infrastructure (`config`, `error`, `budget` — the memory budget every
//! heavy request reserves from), services that take their dependencies explicitly (`scenes` —
//! the registry that owns the scenes and their persistence, `jobs`, `demo`; frames come from
//! [`voltile_view::FrameService`]), the application state that bundles them (`app`), and the
//! HTTP / WebSocket layer on top (`http`), the only code that sees the whole state.
//!
//! Design: CPU-heavy work never runs on the async threads; it goes through bounded
//! [`voltile_view::WorkPool`]s (compute and render, `spawn_blocking` behind a semaphore) so that
//! one heavy request cannot starve the rest, and a request that waits too long is answered
//! 429. Every error is JSON `{"error": "..."}` naming the request (a middleware rewrites axum's
//! own plain text rejections). Every request passes the guards of [`http::guard`] first (Host
//! allowlist on a loopback bind, Origin on writes and WebSocket upgrades, the access token —
//! required off loopback — and JSON bodies), and connections are served by [`listener`]
//! (header-read and stall timeouts, a connection limit below the open-file limit).
//!
//! Entry points: [`ServerConfig`], [`Server::bind`] / [`Server::run`] (or [`serve`]) and the
//! testable [`router`] over an [`AppState`].

pub mod app;
pub mod budget;
pub mod config;
pub mod demo;
mod error;
pub mod http;
pub mod jobs;
pub mod listener;
pub mod movies;
pub mod scenes;
mod sync;
pub mod walls;

pub use app::AppState;
pub use config::{Demo, Limits, ServerConfig};
pub use error::{ApiResult, ServerError};
pub use http::{generate_token, router};

use axum::Router;
use std::net::SocketAddr;

/// A bound, not yet running server.
pub struct Server {
    listener: tokio::net::TcpListener,
    state: AppState,
    router: Router,
    local_addr: SocketAddr,
    demo: Option<u64>,
    conn_limits: listener::ConnLimits,
    /// The access token in force (the request guard checks it).
    token: Option<String>,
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
                    error: e,
                })?;
        let local_addr = listener.local_addr().map_err(|e| ServerError::Io {
            what: "local address".into(),
            error: e,
        })?;
        let demo = match cfg.demo {
            // Demo data is never written into a remote store (a user's bucket, or another
            // server's read-only export).
            _ if cfg.store_url.is_some() => None,
            Demo::On => Some(cfg.demo_size),
            Demo::IfEmpty if state.store.list().is_ok_and(|l| l.is_empty()) => Some(cfg.demo_size),
            Demo::Off | Demo::IfEmpty => None,
        };
        let guard = http::guard::Guard::new(&cfg, local_addr, cfg.token.clone());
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
            token: cfg.token,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The access token in force, if any.
    pub fn token(&self) -> Option<&str> {
        self.token.as_deref()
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
            tokio::task::spawn_blocking(move || demo::generate(&st.store, &st.demo, size));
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
