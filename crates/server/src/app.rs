//! The application state ([`AppState`]): the services the HTTP layer calls, each built once
//! here and owning its own state. Only `http/` sees the whole of it; services take what they
//! need explicitly (the scene registry owns the scenes and their persistence, the frame
//! service owns the render volumes, the job table owns the jobs, the memory budget owns its
//! bytes).
//!
//! Lock order (the only nesting there is): a scene hub's state lock is taken alone, or before
//! the broadcast send it guards; the scene registry's map lock, the persistence's pending set,
//! its file lock, the job table, the volume cache, the demo status and a wall's
//! present barrier are leaves, never held
//! while another lock is taken. See `scenes/mod.rs` for why the registry never holds its map
//! while it touches files.

use crate::budget::MemoryBudget;
use crate::config::{Limits, ServerConfig};
use crate::demo::DemoStatus;
use crate::error::ServerError;
use crate::jobs::Jobs;
use crate::scenes::SceneRegistry;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use voltile_core::memory::MemoryPool;
use voltile_store::Store;
use voltile_view::{ContextLoad, FrameLimits, FrameService, WorkPool};

/// Everything the handlers share.
#[derive(Debug)]
pub struct Services {
    pub store: Store,
    /// The server's own files: `scenes/`, `tf/`, `movies/` (the store directory, or for a
    /// remote store the directory `ServerConfig::store_root` names).
    pub state_dir: std::path::PathBuf,
    pub limits: Limits,
    /// Analyses, large region reads and jobs: bounded in number of slots...
    pub compute: WorkPool,
    /// The catalog and small region reads: a few slots of their own, so that a quick request
    /// never waits for a heavy one.
    pub light: WorkPool,
    /// ...and in bytes: every heavy request reserves what it will hold before it reads
    /// (`--memory-budget`).
    pub memory: MemoryBudget,
    /// Frames of every view: bounded in number of slots.
    pub render: WorkPool,
    /// Scene → frame: levels, render volumes, prefetch, encoding.
    pub frames: Arc<FrameService>,
    /// Every scene: its state, its clients, its saved file.
    pub scenes: SceneRegistry,
    /// Derived-dataset jobs (crop, resample, gradient) and their progress.
    pub jobs: Jobs,
    /// Progress of the demo datasets generated into an empty store.
    pub demo: Mutex<DemoStatus>,
    /// The walls browsers show tiles of, and their present barriers.
    pub walls: crate::walls::Walls,
    /// When the server started (`uptime_seconds` in the status).
    started: std::time::Instant,
}

/// Cheap-to-clone handle on the services; build it with [`AppState::new`] and pass it to
/// [`crate::router`].
#[derive(Debug, Clone)]
pub struct AppState(pub Arc<Services>);

/// Handlers take the application as a plain `app: AppState` argument: the router's state.
impl axum::extract::FromRequestParts<AppState> for AppState {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(
        _parts: &mut axum::http::request::Parts,
        state: &AppState,
    ) -> Result<Self, Self::Rejection> {
        Ok(state.clone())
    }
}

impl std::ops::Deref for AppState {
    type Target = Services;
    fn deref(&self) -> &Services {
        &self.0
    }
}

impl AppState {
    /// Opens the store, reloads the saved scenes and sets up the pools (the access token and
    /// the other request guards are the router's, [`crate::http::guard`]).
    pub fn new(cfg: &ServerConfig) -> Result<AppState, ServerError> {
        let l = &cfg.limits;
        let opened = match &cfg.store_url {
            Some(url) => Store::open_url(url, cfg.store_token.clone())
                .map_err(|e| ServerError::Internal(format!("cannot open the store at {url}: {e}"))),
            None => Store::open(&cfg.store_root).map_err(|e| {
                ServerError::Internal(format!(
                    "cannot open the store at {}: {e}",
                    cfg.store_root.display()
                ))
            }),
        };
        // One pool lent between the caches and the requests, or three fixed budgets.
        let pool = l.memory_pool_bytes.map(MemoryPool::new);
        let store = match &pool {
            Some(pool) => opened?.with_memory_pool(pool, l.chunk_cache_bytes),
            None => opened?.with_cache_budget(l.chunk_cache_bytes),
        };
        let state_dir = cfg.store_root.clone();
        std::fs::create_dir_all(&state_dir).map_err(|e| {
            ServerError::Internal(format!(
                "cannot create the server's directory {}: {e}",
                state_dir.display()
            ))
        })?;
        let timeout = Duration::from_millis(l.queue_timeout_ms);
        let frames = FrameService::new(
            Arc::new(store.clone()),
            FrameLimits {
                context_voxels: l.context_voxels,
                lens_voxels: l.lens_voxels,
                volume_cache_bytes: l.volume_cache_bytes,
                context_load: ContextLoad::Whole,
            },
        )
        .map_err(ServerError::from_view_plain)?;
        let (frames, memory) = match pool {
            Some(pool) => (
                frames.with_memory_pool(&pool, l.volume_cache_bytes as u64),
                MemoryBudget::in_pool(pool, timeout),
            ),
            None => (frames, MemoryBudget::new(l.memory_budget_bytes, timeout)),
        };
        let scenes = SceneRegistry::open(&store, &state_dir, l.max_scenes);
        crate::movies::clear_old_movies(&state_dir);
        Ok(AppState(Arc::new(Services {
            limits: l.clone(),
            compute: WorkPool::new("compute", l.max_concurrent_compute, timeout),
            light: WorkPool::new("light", l.max_concurrent_light, timeout),
            memory,
            render: WorkPool::new("render", l.max_concurrent_renders, timeout),
            frames: Arc::new(frames),
            scenes,
            jobs: Jobs::new(l.max_jobs),
            demo: Mutex::new(DemoStatus::default()),
            walls: crate::walls::Walls::new(cfg.walls.clone()),
            started: std::time::Instant::now(),
            store,
            state_dir,
        })))
    }

    pub fn uptime_seconds(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}
