//! One scene ([`SceneHub`]): a [`SceneState`] shared by any number of clients. Each event is
//! applied once, under the hub's state lock, and the new state is broadcast (tokio broadcast,
//! bounded) to every attached client — the seed's master broadcasting interaction to its
//! slaves. The hub knows nothing of the registry, the store or the disk: the registry resolves
//! dataset switches and schedules saves (see `scenes/mod.rs`).

use crate::error::{ApiResult, ServerError};
use crate::sync::lock;
use axum::extract::ws::Utf8Bytes;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::{broadcast, watch};
use voltile_protocol::{SceneEvent, SceneState, ServerMessage, WallStatus};

/// One broadcast change.
#[derive(Debug)]
pub struct Change {
    pub rev: u64,
    pub state: Arc<SceneState>,
    /// The event is one of a stream sent while dragging ([`SceneEvent::is_continuous`]).
    pub continuous: bool,
    /// When the event was applied.
    pub at: std::time::Instant,
    /// The `state` server message, serialised once for all clients.
    pub json: Utf8Bytes,
}

#[derive(Debug)]
struct Current {
    rev: u64,
    state: Arc<SceneState>,
}

/// A scene and its attached clients.
#[derive(Debug)]
pub struct SceneHub {
    pub id: String,
    current: Mutex<Current>,
    tx: broadcast::Sender<Arc<Change>>,
    clients: AtomicUsize,
    next_client: AtomicU64,
    /// Set once the scene left the registry (deleted or evicted): a pending save skips it,
    /// and its attached clients are told and closed.
    removed: watch::Sender<bool>,
    /// The latest status of each attached wall master (`voltile wall --scene`), by client id,
    /// with when it came; an entry goes when its client detaches. Its lock is never held with
    /// `current`'s.
    walls: Mutex<BTreeMap<u64, (Instant, WallStatus)>>,
}

/// Counts a client attached until dropped (and then forgets its wall status).
#[derive(Debug)]
pub struct Attached<'a>(&'a SceneHub, u64);

impl Drop for Attached<'_> {
    fn drop(&mut self) {
        lock(&self.0.walls).remove(&self.1);
        self.0.clients.fetch_sub(1, Ordering::Relaxed);
    }
}

impl SceneHub {
    pub(crate) fn new(id: String, rev: u64, state: SceneState) -> SceneHub {
        let (tx, _) = broadcast::channel(256);
        SceneHub {
            id,
            current: Mutex::new(Current {
                rev,
                state: Arc::new(state),
            }),
            tx,
            clients: AtomicUsize::new(0),
            next_client: AtomicU64::new(1),
            removed: watch::Sender::new(false),
            walls: Mutex::default(),
        }
    }

    /// The current revision and state.
    pub fn snapshot(&self) -> (u64, Arc<SceneState>) {
        let c = lock(&self.current);
        (c.rev, c.state.clone())
    }

    /// Clients attached now.
    pub fn clients(&self) -> usize {
        self.clients.load(Ordering::Relaxed)
    }

    /// Attaches a client: its id, a receiver of every later change, and the guard that counts
    /// it attached.
    pub fn attach(&self) -> (u64, broadcast::Receiver<Arc<Change>>, Attached<'_>) {
        self.clients.fetch_add(1, Ordering::Relaxed);
        let id = self.next_client.fetch_add(1, Ordering::Relaxed);
        (id, self.tx.subscribe(), Attached(self, id))
    }

    /// Keeps `status` as the latest of the wall master attached as `client`.
    pub fn set_wall_status(&self, client: u64, status: WallStatus) {
        lock(&self.walls).insert(client, (Instant::now(), status));
    }

    /// The latest status of each attached wall master: (client id, seconds since it came,
    /// status), by client id.
    pub fn wall_statuses(&self) -> Vec<(u64, f64, WallStatus)> {
        lock(&self.walls)
            .iter()
            .map(|(c, (at, s))| (*c, at.elapsed().as_secs_f64(), s.clone()))
            .collect()
    }

    /// A receiver of every later change, without attaching as a client (a wall tile waiting
    /// for the next revision).
    pub fn changes(&self) -> broadcast::Receiver<Arc<Change>> {
        self.tx.subscribe()
    }

    pub(crate) fn mark_removed(&self) {
        self.removed.send_replace(true);
    }

    pub(crate) fn is_removed(&self) -> bool {
        *self.removed.borrow()
    }

    /// Changes to `true` once the scene is removed (a client's socket then closes).
    pub fn removed_signal(&self) -> watch::Receiver<bool> {
        self.removed.subscribe()
    }

    /// Applies one event — or, for a dataset switch, replaces the state by `fresh`, the
    /// default state of the new dataset — and broadcasts the new state. Returns the new
    /// revision.
    pub(crate) fn apply(
        &self,
        ev: &SceneEvent,
        from: Option<u64>,
        fresh: Option<SceneState>,
    ) -> ApiResult<u64> {
        let mut c = lock(&self.current);
        let next = match fresh {
            Some(s) => s,
            None => {
                let mut next = (*c.state).clone();
                next.apply(ev)
                    .map_err(|e| ServerError::Unprocessable(format!("scene {}: {e}", self.id)))?;
                next
            }
        };
        c.rev += 1;
        c.state = Arc::new(next);
        let msg = ServerMessage::State {
            rev: c.rev,
            from,
            cause: ev.name().to_string(),
            state: (*c.state).clone(),
        };
        let change = Arc::new(Change {
            rev: c.rev,
            state: c.state.clone(),
            continuous: ev.is_continuous(),
            at: std::time::Instant::now(),
            json: msg.to_json().into(),
        });
        // Sent under the lock so that every client sees revisions in order.
        let _ = self.tx.send(change);
        Ok(c.rev)
    }
}
