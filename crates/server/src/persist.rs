//! Scene persistence: every scene is saved as `<store root>/scenes/<id>.json` (`{"id", "rev",
//! "state"}`) after it changes, debounced — changes within [`SAVE_DEBOUNCE`] are written once,
//! with the latest state, so a stream of 1000 drag events costs a handful of writes — and
//! atomically (temporary file + rename, readers never see half a file). Scenes are reloaded when
//! the server starts; a file that does not parse, names another scene, or refers to a dataset
//! that is gone or changed shape is skipped with a warning naming the file. Deleting a scene
//! (or evicting an idle one at `max_scenes`) removes its file.

use crate::scene::SceneHub;
use crate::state::{AppState, lock};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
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

/// The scenes folder of a store and the scenes waiting to be saved.
#[derive(Debug)]
pub struct ScenePersist {
    dir: PathBuf,
    dirty: Mutex<HashSet<String>>,
    scheduled: AtomicBool,
    /// Held while a file is written or removed, so a save never resurrects a deleted scene.
    io: Mutex<()>,
}

/// The number of a scene id `s<n>`.
pub fn scene_number(id: &str) -> Option<u64> {
    id.strip_prefix('s')?.parse().ok()
}

impl ScenePersist {
    pub fn new(store_root: &Path) -> ScenePersist {
        ScenePersist {
            dir: store_root.join("scenes"),
            dirty: Mutex::new(HashSet::new()),
            scheduled: AtomicBool::new(false),
            io: Mutex::new(()),
        }
    }

    fn path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.json"))
    }

    /// Marks scene `id` changed and schedules a save (on the tokio runtime when there is one,
    /// else at once).
    pub fn changed(app: &AppState, id: &str) {
        let p = &app.persist;
        lock(&p.dirty).insert(id.to_string());
        if p.scheduled.swap(true, Ordering::SeqCst) {
            return;
        }
        let app = app.clone();
        match tokio::runtime::Handle::try_current() {
            Ok(h) => {
                h.spawn(async move {
                    tokio::time::sleep(SAVE_DEBOUNCE).await;
                    let a = app.clone();
                    if let Err(e) = tokio::task::spawn_blocking(move || a.persist.flush(&a)).await {
                        tracing::warn!("saving scenes: {e}");
                    }
                });
            }
            Err(_) => app.persist.flush(&app),
        }
    }

    /// Saves every scene marked changed, now.
    pub fn flush(&self, app: &AppState) {
        // Cleared first: a change during the writes schedules another flush.
        self.scheduled.store(false, Ordering::SeqCst);
        let ids: Vec<String> = lock(&self.dirty).drain().collect();
        for id in ids {
            self.save(app, &id);
        }
    }

    fn save(&self, app: &AppState, id: &str) {
        let _io = lock(&self.io);
        let Some(hub) = lock(&app.scenes).get(id).cloned() else {
            return; // deleted meanwhile
        };
        let (rev, state) = hub.snapshot();
        let saved = SavedScene {
            id: id.to_string(),
            rev,
            state: (*state).clone(),
        };
        let path = self.path(id);
        let res = serde_json::to_vec_pretty(&saved)
            .map_err(|e| e.to_string())
            .and_then(|json| {
                std::fs::create_dir_all(&self.dir)
                    .map_err(|e| format!("{}: {e}", self.dir.display()))?;
                voltile_formats::image::write_file_atomic(&path, &json).map_err(|e| e.to_string())
            });
        if let Err(e) = res {
            tracing::warn!("saving scene {id} to {}: {e}", path.display());
        }
    }

    /// Removes the file of scene `id` (and forgets a pending save).
    pub fn remove(&self, id: &str) {
        lock(&self.dirty).remove(id);
        let _io = lock(&self.io);
        let path = self.path(id);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => tracing::warn!("removing scene file {}: {e}", path.display()),
        }
    }

    /// The saved scenes that are still valid for `store`, lowest id first, at most `max`.
    pub fn load_all(&self, store: &Store, max: usize) -> Vec<SceneHub> {
        let Ok(rd) = std::fs::read_dir(&self.dir) else {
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
            out.push((n, SceneHub::restore(saved.id, saved.rev, saved.state)));
        }
        out.sort_by_key(|(n, _)| *n);
        out.truncate(max);
        out.into_iter().map(|(_, h)| h).collect()
    }
}
