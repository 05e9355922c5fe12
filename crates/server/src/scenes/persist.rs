//! Scene persistence: every scene is saved as `<store root>/scenes/<id>.json` (`{"id", "rev",
//! "state"}`) after it changes, debounced — changes within [`SAVE_DEBOUNCE`] are written once,
//! with the latest state, so a stream of 1000 drag events costs a handful of writes — and
//! atomically (temporary file + rename, readers never see half a file). Scenes are reloaded when
//! the server starts; a file that does not parse, names another scene, or refers to a dataset
//! that is gone or changed shape is skipped with a warning naming the file. Deleting a scene
//! (or evicting an idle one at `max_scenes`) removes its file.
//!
//! Locks: the pending set and the file lock are leaves; a save takes the file lock and then
//! checks the hub's own `removed` flag (set by the registry before it removes the file), so it
//! never needs the registry and never resurrects a removed scene.

use crate::scenes::hub::SceneHub;
use crate::sync::lock;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use voltile_protocol::SceneState;
use voltile_store::Store;

/// Changes of a scene within this time after the first are saved together.
pub const SAVE_DEBOUNCE: Duration = Duration::from_millis(200);

/// A scene as saved on disk.
#[derive(Debug, Serialize, Deserialize)]
struct SavedScene {
    id: String,
    rev: u64,
    state: SceneState,
}

/// The scenes folder of a store and the scenes waiting to be saved. Cheap to clone (the
/// debounce task holds a clone).
#[derive(Debug, Clone)]
pub struct ScenePersist(Arc<PersistInner>);

#[derive(Debug)]
struct PersistInner {
    dir: PathBuf,
    /// Scenes changed since their last save, by id.
    pending: Mutex<HashMap<String, Arc<SceneHub>>>,
    scheduled: AtomicBool,
    /// Held while a file is written or removed.
    io: Mutex<()>,
}

/// The number of a scene id `s<n>`.
pub fn scene_number(id: &str) -> Option<u64> {
    id.strip_prefix('s')?.parse().ok()
}

impl ScenePersist {
    pub fn new(store_root: &Path) -> ScenePersist {
        ScenePersist(Arc::new(PersistInner {
            dir: store_root.join("scenes"),
            pending: Mutex::new(HashMap::new()),
            scheduled: AtomicBool::new(false),
            io: Mutex::new(()),
        }))
    }

    fn path(&self, id: &str) -> PathBuf {
        self.0.dir.join(format!("{id}.json"))
    }

    /// Marks `hub` changed and schedules a save (on the tokio runtime when there is one, else
    /// at once).
    pub fn changed(&self, hub: &Arc<SceneHub>) {
        lock(&self.0.pending).insert(hub.id.clone(), hub.clone());
        if self.0.scheduled.swap(true, Ordering::SeqCst) {
            return;
        }
        let me = self.clone();
        match tokio::runtime::Handle::try_current() {
            Ok(h) => {
                h.spawn(async move {
                    tokio::time::sleep(SAVE_DEBOUNCE).await;
                    if let Err(e) = tokio::task::spawn_blocking(move || me.flush()).await {
                        tracing::warn!("saving scenes: {e}");
                    }
                });
            }
            Err(_) => me.flush(),
        }
    }

    /// Saves every scene marked changed, now.
    pub fn flush(&self) {
        // Cleared first: a change during the writes schedules another flush.
        self.0.scheduled.store(false, Ordering::SeqCst);
        let hubs: Vec<Arc<SceneHub>> = lock(&self.0.pending).drain().map(|(_, h)| h).collect();
        for hub in hubs {
            self.save(&hub);
        }
    }

    fn save(&self, hub: &SceneHub) {
        let _io = lock(&self.0.io);
        if hub.is_removed() {
            return; // deleted or evicted meanwhile: its file is gone and stays gone
        }
        let (rev, state) = hub.snapshot();
        let saved = SavedScene {
            id: hub.id.clone(),
            rev,
            state: (*state).clone(),
        };
        let dir = &self.0.dir;
        let path = self.path(&hub.id);
        let res = serde_json::to_vec_pretty(&saved)
            .map_err(|e| e.to_string())
            .and_then(|json| {
                std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
                voltile_formats::image::write_file_atomic(&path, &json).map_err(|e| e.to_string())
            });
        if let Err(e) = res {
            tracing::warn!("saving scene {} to {}: {e}", hub.id, path.display());
        }
    }

    /// Removes the file of scene `id` (and forgets a pending save).
    pub fn remove(&self, id: &str) {
        lock(&self.0.pending).remove(id);
        let _io = lock(&self.0.io);
        let path = self.path(id);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => tracing::warn!("removing scene file {}: {e}", path.display()),
        }
    }

    /// The highest scene number among the saved files, valid for the store or not (a scene
    /// skipped at start — its dataset unreachable for now — keeps its file, and a new scene
    /// must not take its id).
    pub fn highest_saved(&self) -> Option<u64> {
        let rd = std::fs::read_dir(&self.0.dir).ok()?;
        rd.flatten()
            .filter_map(|e| {
                let name = e.file_name();
                scene_number(name.to_str()?.strip_suffix(".json")?)
            })
            .max()
    }

    /// The saved scenes that are still valid for `store`, lowest id first, at most `max`.
    pub fn load_all(&self, store: &Store, max: usize) -> Vec<SceneHub> {
        let Ok(rd) = std::fs::read_dir(&self.0.dir) else {
            return Vec::new();
        };
        let mut out: Vec<(u64, SceneHub)> = Vec::new();
        for entry in rd.flatten() {
            let path = entry.path();
            let Some(stem) = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix(".json"))
            else {
                continue; // temporary files and anything else
            };
            let skip = |why: String| {
                tracing::warn!("skipping scene file {}: {why}", path.display());
            };
            let Some(n) = scene_number(stem) else {
                skip("the name is not a scene id (s<number>.json)".into());
                continue;
            };
            let saved: SavedScene = match std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
            {
                Ok(s) => s,
                Err(e) => {
                    skip(format!("not a saved scene: {e}"));
                    continue;
                }
            };
            if saved.id != stem {
                skip(format!("it holds scene {:?}, not {stem:?}", saved.id));
                continue;
            }
            match store.info(&saved.state.dataset) {
                Ok(info) if info.dims == saved.state.dims => {}
                Ok(info) => {
                    skip(format!(
                        "dataset {:?} is now {}, the scene was made for {}",
                        saved.state.dataset, info.dims, saved.state.dims
                    ));
                    continue;
                }
                Err(e) => {
                    skip(format!("its dataset: {e}"));
                    continue;
                }
            }
            out.push((n, SceneHub::new(saved.id, saved.rev, saved.state)));
        }
        out.sort_by_key(|(n, _)| *n);
        out.truncate(max);
        out.into_iter().map(|(_, h)| h).collect()
    }
}
