//! The scene registry ([`SceneRegistry`]): the one owner of the scenes and of their
//! persistence. It creates scenes (evicting the oldest one nobody is attached to at
//! `max_scenes`), finds, lists and removes them, applies events (resolving a dataset switch
//! through the store) and schedules each change's save.
//!
//! Lock order: the registry's map lock is a leaf. It is held only to look up, insert or take
//! out a hub, never while a file is written or removed and never while a hub's state lock is
//! taken; a removed hub is marked `removed` *before* its file is deleted, and a save checks that
//! mark under the persistence's file lock, so a save can neither resurrect a removed scene nor
//! need the map. (Before this design, `create` held the map while eviction waited for the file
//! lock, and a save held the file lock while it waited for the map: after about 256 scenes
//! every route hung.)

pub mod hub;
pub mod persist;

use crate::error::{ApiResult, ServerError};
use crate::sync::lock;
pub use hub::{Change, SceneHub};
use persist::{ScenePersist, scene_number};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use voltile_protocol::{SceneEvent, SceneState};
use voltile_store::Store;

/// Every scene of the server, with its persistence.
#[derive(Debug)]
pub struct SceneRegistry {
    map: Mutex<HashMap<String, Arc<SceneHub>>>,
    persist: ScenePersist,
    max_scenes: usize,
    next: AtomicU64,
}

impl SceneRegistry {
    /// The registry of `store`'s scenes, saved under `state_dir/scenes`, with the scenes saved
    /// by an earlier run that are still valid.
    pub fn open(store: &Store, state_dir: &std::path::Path, max_scenes: usize) -> SceneRegistry {
        let persist = ScenePersist::new(state_dir);
        let saved = persist.load_all(store, max_scenes);
        let next = saved
            .iter()
            .filter_map(|h| scene_number(&h.id))
            .chain(persist.highest_saved())
            .max()
            .map_or(1, |n| n + 1);
        if !saved.is_empty() {
            tracing::info!(scenes = saved.len(), "scenes reloaded");
        }
        let map = saved
            .into_iter()
            .map(|h| (h.id.clone(), Arc::new(h)))
            .collect();
        SceneRegistry {
            map: Mutex::new(map),
            persist,
            max_scenes: max_scenes.max(1),
            next: AtomicU64::new(next),
        }
    }

    /// Scene `id`; `what` names the request in the 404.
    pub fn get(&self, what: &str, id: &str) -> ApiResult<Arc<SceneHub>> {
        lock(&self.map)
            .get(id)
            .cloned()
            .ok_or_else(|| ServerError::NotFound(format!("{what}: no scene {id:?}")))
    }

    /// Every scene, lowest id first.
    pub fn list(&self) -> Vec<Arc<SceneHub>> {
        let mut v: Vec<_> = lock(&self.map).values().cloned().collect();
        v.sort_by_key(|h| scene_number(&h.id).unwrap_or(u64::MAX));
        v
    }

    pub fn len(&self) -> usize {
        lock(&self.map).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Publishes a new scene showing `state`. At `max_scenes`, the oldest scene nobody is
    /// attached to is evicted first (429 when every scene has clients).
    pub fn create(&self, what: &str, state: SceneState) -> ApiResult<Arc<SceneHub>> {
        let id = format!("s{}", self.next.fetch_add(1, Ordering::Relaxed));
        let hub = Arc::new(SceneHub::new(id.clone(), 0, state));
        let evicted = {
            let mut map = lock(&self.map);
            let evicted = if map.len() >= self.max_scenes {
                let idle = map
                    .values()
                    .filter(|h| h.clients() == 0)
                    .min_by_key(|h| scene_number(&h.id).unwrap_or(0))
                    .map(|h| h.id.clone());
                match idle {
                    Some(k) => map.remove(&k),
                    None => {
                        return Err(ServerError::Busy(format!(
                            "{what}: {} scenes exist, all with clients attached (max_scenes)",
                            map.len()
                        )));
                    }
                }
            } else {
                None
            };
            map.insert(id, hub.clone());
            evicted
        };
        if let Some(old) = evicted {
            self.forget(&old);
        }
        self.persist.changed(&hub);
        Ok(hub)
    }

    /// Removes scene `id` and its file.
    pub fn remove(&self, what: &str, id: &str) -> ApiResult<()> {
        let hub = lock(&self.map)
            .remove(id)
            .ok_or_else(|| ServerError::NotFound(format!("{what}: no scene {id:?}")))?;
        self.forget(&hub);
        Ok(())
    }

    /// A hub out of the map: marked removed, then its file deleted (the order matters, see the
    /// module docs).
    fn forget(&self, hub: &SceneHub) {
        hub.mark_removed();
        self.persist.remove(&hub.id);
    }

    /// Applies one event to `hub` (a dataset switch starts from the new dataset's default
    /// state, looked up in `store`; `reset-camera` goes to the dataset's first camera, which
    /// knows its orientation), broadcasts it and schedules the save. Returns the new revision.
    pub fn apply(
        &self,
        store: &Store,
        hub: &Arc<SceneHub>,
        ev: &SceneEvent,
        from: Option<u64>,
    ) -> ApiResult<u64> {
        let fresh = match ev {
            SceneEvent::SetDataset { dataset } => {
                let ds = store.dataset(dataset).map_err(|e| {
                    ServerError::from_store(&format!("event set-dataset on scene {}", hub.id), e)
                })?;
                Some(voltile_view::first_state(&ds))
            }
            SceneEvent::ResetCamera {} => {
                let (_, st) = hub.snapshot();
                let info = store.info(&st.dataset).map_err(|e| {
                    ServerError::from_store(&format!("event reset-camera on scene {}", hub.id), e)
                })?;
                let camera = voltile_protocol::stretch_camera(
                    voltile_view::first_camera(&info),
                    st.exaggeration,
                );
                let rev = hub.apply(&SceneEvent::SetCamera { camera }, from, None)?;
                self.persist.changed(hub);
                return Ok(rev);
            }
            _ => None,
        };
        let rev = hub.apply(ev, from, fresh)?;
        self.persist.changed(hub);
        Ok(rev)
    }

    /// Saves every pending change now (the debounce otherwise waits a moment).
    pub fn flush(&self) {
        self.persist.flush();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::time::Duration;
    use voltile_core::{Dims, Spacing};

    fn state() -> SceneState {
        SceneState::for_dataset("d", Dims::new(8, 8, 8), Spacing::default(), 1, (0.0, 1.0))
    }

    /// A saved scene skipped at start (its dataset not there for now — a remote store that
    /// does not answer, a dataset removed) keeps its file, and a new scene does not take its
    /// id and overwrite it.
    #[test]
    fn a_new_scene_does_not_take_the_id_of_a_skipped_saved_one() {
        let root = tempfile::tempdir().unwrap();
        let store = Store::open(root.path()).unwrap();
        let dir = root.path().join("scenes");
        std::fs::create_dir_all(&dir).unwrap();
        let kept = dir.join("s7.json");
        std::fs::write(&kept, "{\"not\": \"a scene of this store\"}").unwrap();
        let reg = SceneRegistry::open(&store, root.path(), 32);
        assert_eq!(reg.len(), 0, "the file is skipped");
        let hub = reg.create("POST /api/scenes", state()).unwrap();
        assert_eq!(hub.id, "s8");
        reg.flush();
        assert_eq!(
            std::fs::read_to_string(&kept).unwrap(),
            "{\"not\": \"a scene of this store\"}"
        );
    }

    /// Regression: creating scenes past `max_scenes` (which evicts) while saves of other
    /// scenes run deadlocked the map lock against the file lock, and every route hung after
    /// about 256 scenes.
    #[test]
    fn thousands_of_scenes_are_created_and_evicted_while_saves_run() {
        let root = tempfile::tempdir().unwrap();
        let store = Store::open(root.path()).unwrap();
        let reg = Arc::new(SceneRegistry::open(&store, root.path(), 32));
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let mut workers = Vec::new();
        for w in 0..3 {
            let (reg, done, store) = (reg.clone(), done_tx.clone(), store.clone());
            workers.push(std::thread::spawn(move || {
                for i in 0..1500 {
                    let hub = reg.create("POST /api/scenes", state()).unwrap();
                    if i % 3 == w {
                        // Saves of scenes that may be evicted at any moment.
                        reg.apply(&store, &hub, &SceneEvent::Zoom { factor: 1.1 }, None)
                            .unwrap();
                        reg.flush();
                    }
                    if i % 7 == 0 {
                        let _ = reg.remove("DELETE", &hub.id);
                    }
                }
                done.send(()).unwrap();
            }));
        }
        for _ in 0..3 {
            done_rx
                .recv_timeout(Duration::from_secs(120))
                .expect("a worker hung: lock-order deadlock between the registry and its saves");
        }
        for w in workers {
            w.join().unwrap();
        }
        reg.flush();
        assert!(reg.len() <= 32);
        // Exactly the registered scenes are on disk: none resurrected, none lost.
        let mut on_disk: Vec<String> = std::fs::read_dir(root.path().join("scenes"))
            .unwrap()
            .filter_map(|e| {
                let n = e.unwrap().file_name().into_string().unwrap();
                n.strip_suffix(".json").map(str::to_string)
            })
            .collect();
        on_disk.sort();
        let mut live: Vec<String> = reg.list().iter().map(|h| h.id.clone()).collect();
        live.sort();
        assert_eq!(on_disk, live);
    }
}
