//! Shared server state: the store, the limits, the bounded worker pools, the scenes, the jobs,
//! the cache of render volumes and the frame gate that background prefetches yield to.

use crate::config::{Limits, ServerConfig};
use crate::error::{ApiResult, ServerError};
use crate::jobs::Jobs;
use crate::persist::{ScenePersist, scene_number};
use crate::scene::SceneHub;
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::Semaphore;
use voltile_render::RenderVolume;
use voltile_store::Store;

/// A bounded pool for CPU-heavy work: at most `slots` closures run at once on tokio's blocking
/// threads; a request that cannot get a slot within the queue timeout is answered 429. The slot
/// is held by the closure itself, so work whose client went away still counts until it ends.
#[derive(Debug, Clone)]
pub struct Pool {
    name: &'static str,
    slots: usize,
    sem: Arc<Semaphore>,
    timeout: Duration,
}

impl Pool {
    pub fn new(name: &'static str, slots: usize, timeout: Duration) -> Pool {
        let slots = slots.max(1);
        Pool {
            name,
            slots,
            sem: Arc::new(Semaphore::new(slots)),
            timeout,
        }
    }

    /// Runs `f` on a blocking thread once a slot is free.
    pub async fn run<R: Send + 'static>(
        &self,
        what: &str,
        f: impl FnOnce() -> R + Send + 'static,
    ) -> ApiResult<R> {
        let permit =
            match tokio::time::timeout(self.timeout, self.sem.clone().acquire_owned()).await {
                Ok(Ok(p)) => p,
                Ok(Err(_)) => return Err(ServerError::Internal(format!("{what}: pool closed"))),
                Err(_) => {
                    return Err(ServerError::Busy(format!(
                        "{what}: all {} {} slots stayed busy for {} ms; try again later",
                        self.slots,
                        self.name,
                        self.timeout.as_millis()
                    )));
                }
            };
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            f()
        })
        .await
        .map_err(|e| ServerError::Internal(format!("{what}: worker failed: {e}")))
    }

    /// Slots currently free.
    pub fn available(&self) -> usize {
        self.sem.available_permits()
    }
}

/// Key of a cached render volume: one level (and time step) of one import of a dataset, and the
/// region read (None: the whole level).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct VolumeKey {
    pub dataset: String,
    /// Distinguishes re-imports under the same name.
    pub generation: String,
    pub level: usize,
    pub t: u64,
    pub region: Option<voltile_core::Region>,
}

/// A small LRU of render volumes, bounded in bytes. A volume being loaded is loaded once:
/// [`VolumeCache::get_or_load`] makes a second asker (a frame needing the lens a prefetch is
/// building) wait for the first instead of reading it again.
#[derive(Debug)]
pub struct VolumeCache {
    budget_bytes: usize,
    entries: Mutex<Vec<(VolumeKey, Arc<RenderVolume>)>>,
    loading: Mutex<HashSet<VolumeKey>>,
    loaded: Condvar,
}

/// Removes a key from the in-flight set (also when the loader panics) and wakes the waiters.
struct Loading<'a>(&'a VolumeCache, &'a VolumeKey);
impl Drop for Loading<'_> {
    fn drop(&mut self) {
        lock(&self.0.loading).remove(self.1);
        self.0.loaded.notify_all();
    }
}

impl VolumeCache {
    pub fn new(budget_bytes: usize) -> Self {
        VolumeCache {
            budget_bytes,
            entries: Mutex::new(Vec::new()),
            loading: Mutex::new(HashSet::new()),
            loaded: Condvar::new(),
        }
    }

    /// The cached volume for `key`, or the one `load` builds (cached when it succeeds); `true`
    /// when it was loaded by this call. Waits while another thread loads the same key.
    pub fn get_or_load<E>(
        &self,
        key: &VolumeKey,
        load: impl FnOnce() -> Result<Arc<RenderVolume>, E>,
    ) -> Result<(Arc<RenderVolume>, bool), E> {
        {
            let mut l = lock(&self.loading);
            loop {
                if !l.contains(key) {
                    // Loaders insert before leaving the set, so a finished load is seen here.
                    if let Some(v) = self.get(key) {
                        return Ok((v, false));
                    }
                    l.insert(key.clone());
                    break;
                }
                l = self.loaded.wait(l).unwrap_or_else(|p| p.into_inner());
            }
        }
        let _guard = Loading(self, key);
        let v = load()?;
        self.insert(key.clone(), v.clone());
        Ok((v, true))
    }

    /// The cached region volume of the same dataset, level and time step as `key` that shares
    /// the most voxels with `key`'s region, with its region.
    pub fn best_overlap(
        &self,
        key: &VolumeKey,
    ) -> Option<(voltile_core::Region, Arc<RenderVolume>)> {
        let want = key.region?;
        let e = lock(&self.entries);
        e.iter()
            .filter(|(k, _)| {
                k.dataset == key.dataset
                    && k.generation == key.generation
                    && k.level == key.level
                    && k.t == key.t
            })
            .filter_map(|(k, v)| {
                let r = k.region?;
                let n = r.intersect(&want).voxels();
                (n > 0).then(|| (n, r, v.clone()))
            })
            .max_by_key(|(n, _, _)| *n)
            .map(|(_, r, v)| (r, v))
    }

    pub fn get(&self, key: &VolumeKey) -> Option<Arc<RenderVolume>> {
        let mut e = lock(&self.entries);
        let i = e.iter().position(|(k, _)| k == key)?;
        let item = e.remove(i);
        let v = item.1.clone();
        e.push(item);
        Some(v)
    }

    pub fn insert(&self, key: VolumeKey, v: Arc<RenderVolume>) {
        let mut e = lock(&self.entries);
        e.retain(|(k, _)| k != &key);
        e.push((key, v));
        let mut total: usize = e.iter().map(|(_, v)| v.bytes()).sum();
        while total > self.budget_bytes && e.len() > 1 {
            let (_, old) = e.remove(0);
            total -= old.bytes();
        }
    }

    /// Whether `key` is cached or being loaded right now (without touching its LRU place).
    pub fn has_or_loading(&self, key: &VolumeKey) -> bool {
        lock(&self.loading).contains(key) || lock(&self.entries).iter().any(|(k, _)| k == key)
    }

    /// Caches `v` under `key` unless it is cached or being loaded already (a frame got there
    /// first); `true` when it was added.
    pub fn insert_if_absent(&self, key: &VolumeKey, v: Arc<RenderVolume>) -> bool {
        let l = lock(&self.loading);
        if l.contains(key) || self.get(key).is_some() {
            return false;
        }
        self.insert(key.clone(), v);
        drop(l);
        true
    }

    /// Whether a region volume of `dataset` at `level` and time step `t` is cached.
    pub fn has_region(
        &self,
        dataset: &str,
        level: usize,
        t: u64,
        region: voltile_core::Region,
    ) -> bool {
        lock(&self.entries).iter().any(|(k, _)| {
            k.dataset == dataset && k.level == level && k.t == t && k.region == Some(region)
        })
    }

    /// Drops every entry of a dataset (after it was removed or replaced).
    pub fn forget(&self, dataset: &str) {
        lock(&self.entries).retain(|(k, _)| k.dataset != dataset);
    }
}

/// Frames in progress, for background work that must never slow one down: a frame holds a
/// [`FrameActive`] from [`FrameGate::enter`] while it loads its volumes itself and while it
/// renders (the phases that use every core; not while it waits for a volume another thread
/// is loading), and a lens prefetch calls [`FrameGate::wait_idle`] between its chunk-sized
/// steps, so it runs only while no frame of any view is being made and resumes between
/// frames.
#[derive(Debug, Default)]
pub struct FrameGate {
    active: Mutex<usize>,
    idle: Condvar,
    /// Times a background step found a frame in progress and waited.
    yields: AtomicU64,
}

/// A frame in progress (see [`FrameGate`]); leaving on drop.
#[derive(Debug)]
pub struct FrameActive<'a>(&'a FrameGate);

impl Drop for FrameActive<'_> {
    fn drop(&mut self) {
        let mut n = lock(&self.0.active);
        *n = n.saturating_sub(1);
        if *n == 0 {
            self.0.idle.notify_all();
        }
    }
}

impl FrameGate {
    /// Marks a frame in progress until the returned guard drops.
    pub fn enter(&self) -> FrameActive<'_> {
        *lock(&self.active) += 1;
        FrameActive(self)
    }

    /// Frames in progress now.
    pub fn active(&self) -> usize {
        *lock(&self.active)
    }

    /// Times a background step waited for frames so far.
    pub fn yields(&self) -> u64 {
        self.yields.load(Ordering::Relaxed)
    }

    /// Waits until no frame is in progress. Returns `false` (at once, or while waiting) when
    /// `stale()` says the background work is no longer wanted; `stale` is polled every few
    /// milliseconds while waiting.
    pub fn wait_idle(&self, stale: &dyn Fn() -> bool) -> bool {
        let mut n = lock(&self.active);
        if *n > 0 {
            self.yields.fetch_add(1, Ordering::Relaxed);
        }
        while *n > 0 {
            if stale() {
                return false;
            }
            n = self
                .idle
                .wait_timeout(n, Duration::from_millis(5))
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        drop(n);
        !stale()
    }
}

/// Locks a mutex, recovering the data if a holder panicked (the data are simple state).
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Progress of demo-data generation, for `GET /api/status`.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct DemoStatus {
    pub pending: Vec<String>,
    pub done: Vec<String>,
    pub failed: Vec<String>,
}

/// Everything the handlers share.
#[derive(Debug)]
pub struct Inner {
    pub store: Store,
    pub limits: Limits,
    pub token: Option<String>,
    pub compute: Pool,
    pub render: Pool,
    pub jobs: Jobs,
    pub scenes: Mutex<HashMap<String, Arc<SceneHub>>>,
    pub volumes: VolumeCache,
    /// Saves scenes under `<store>/scenes/` (see [`crate::persist`]).
    pub persist: ScenePersist,
    /// The queue of background lens prefetches: one at a time (see `scene::spawn_prefetch`).
    pub prefetch: rayon::ThreadPool,
    /// Frames in progress; prefetches wait for none between their steps.
    pub frames: FrameGate,
    pub demo: Mutex<DemoStatus>,
    next_id: AtomicU64,
    started: std::time::Instant,
}

/// Cheap-to-clone handle on the shared state; build it with [`AppState::new`] and pass it to
/// [`crate::router`].
#[derive(Debug, Clone)]
pub struct AppState(pub Arc<Inner>);

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// Opens the store and sets up the pools. `token` is the effective access token (see
    /// [`crate::Server::bind`], which generates one off loopback).
    pub fn new(cfg: &ServerConfig) -> Result<AppState, ServerError> {
        let store = Store::open(&cfg.store_root).map_err(|e| {
            ServerError::Internal(format!(
                "cannot open the store at {}: {e}",
                cfg.store_root.display()
            ))
        })?;
        let l = &cfg.limits;
        let timeout = Duration::from_millis(l.queue_timeout_ms);
        let prefetch = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "voltile-prefetch".into())
            .build()
            .map_err(|e| ServerError::Internal(format!("prefetch thread: {e}")))?;
        let persist = ScenePersist::new(store.root());
        let saved = persist.load_all(&store, l.max_scenes);
        let next_id = saved
            .iter()
            .filter_map(|h| scene_number(&h.id))
            .max()
            .map_or(1, |n| n + 1);
        if !saved.is_empty() {
            tracing::info!(scenes = saved.len(), "scenes reloaded");
        }
        let scenes = saved
            .into_iter()
            .map(|h| (h.id.clone(), Arc::new(h)))
            .collect();
        Ok(AppState(Arc::new(Inner {
            store,
            limits: l.clone(),
            token: cfg.token.clone(),
            compute: Pool::new("compute", l.max_concurrent_compute, timeout),
            render: Pool::new("render", l.max_concurrent_renders, timeout),
            jobs: Jobs::new(l.max_jobs),
            scenes: Mutex::new(scenes),
            volumes: VolumeCache::new(512 << 20),
            persist,
            prefetch,
            frames: FrameGate::default(),
            demo: Mutex::new(DemoStatus::default()),
            next_id: AtomicU64::new(next_id),
            started: std::time::Instant::now(),
        })))
    }

    /// A fresh id, unique within this process.
    pub fn next_id(&self) -> u64 {
        self.next_id.fetch_add(1, Ordering::Relaxed)
    }

    pub fn uptime_seconds(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_pool_answers_busy_then_recovers() {
        let pool = Pool::new("compute", 1, Duration::from_millis(50));
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let p2 = pool.clone();
        let held = tokio::spawn(async move { p2.run("holder", move || rx.recv().is_ok()).await });
        // Wait until the holder has the slot.
        while pool.available() > 0 {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let e = pool.run("GET /x", || 1).await.unwrap_err();
        assert_eq!(e.status(), axum::http::StatusCode::TOO_MANY_REQUESTS);
        assert!(e.to_string().contains("GET /x"), "{e}");
        tx.send(()).unwrap();
        assert!(held.await.unwrap().unwrap());
        assert_eq!(pool.run("GET /x", || 2).await.unwrap(), 2);
    }

    #[test]
    fn the_frame_gate_holds_background_steps_until_frames_finish() {
        let gate = Arc::new(FrameGate::default());
        assert!(gate.wait_idle(&|| false), "idle at once");
        assert!(!gate.wait_idle(&|| true), "stale work is not wanted");
        let a = gate.enter();
        let b = gate.enter();
        assert_eq!(gate.active(), 2);
        let passed = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (g2, p2) = (gate.clone(), passed.clone());
        let waiter = std::thread::spawn(move || {
            let ok = g2.wait_idle(&|| false);
            p2.store(true, Ordering::SeqCst);
            ok
        });
        while gate.yields() == 0 {
            std::thread::yield_now();
        }
        drop(a);
        std::thread::sleep(Duration::from_millis(30));
        assert!(
            !passed.load(Ordering::SeqCst),
            "one frame is still in progress"
        );
        drop(b);
        assert!(waiter.join().unwrap());
        assert!(passed.load(Ordering::SeqCst));
        assert_eq!(gate.active(), 0);
        // Stale while waiting: gives up without the frame ending.
        let _c = gate.enter();
        let n = std::sync::atomic::AtomicUsize::new(0);
        assert!(!gate.wait_idle(&|| n.fetch_add(1, Ordering::SeqCst) > 2));
    }

    #[test]
    fn volume_cache_stays_within_budget() {
        let v = |n: u64| {
            Arc::new(
                RenderVolume::from_volume(voltile_core::Volume::<u8>::zeros(
                    voltile_core::Dims::new(n, n, n),
                ))
                .unwrap(),
            )
        };
        let one = v(32).bytes();
        let cache = VolumeCache::new(one * 2 + one / 2);
        let key = |i: usize| VolumeKey {
            dataset: "d".into(),
            generation: "g".into(),
            level: i,
            t: 0,
            region: None,
        };
        for i in 0..5 {
            cache.insert(key(i), v(32));
        }
        assert!(cache.get(&key(0)).is_none());
        assert!(cache.get(&key(4)).is_some());
        assert!(cache.get(&key(3)).is_some());
        assert!(cache.get(&key(2)).is_none());
        cache.forget("d");
        assert!(cache.get(&key(4)).is_none());
    }
}
