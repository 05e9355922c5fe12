//! Scenes: one [`SceneState`] shared by any number of clients. Each event is applied once,
//! under the scene's lock, and the new state is broadcast (tokio broadcast, bounded) to every
//! attached client — the seed's master broadcasting interaction to its slaves.
//!
//! A client that declares a view size gets frames: a per-client render worker watches the
//! latest request (a `watch` channel, so stale requests are coalesced, never queued), renders on
//! the bounded render pool with the adaptive controller choosing the quality (JPEG), then the
//! final refinement (PNG, full quality): during a drag (a continuous event) after
//! `refine_after_ms` without a change; after a discrete event (a key press roaming the lens) at
//! once, the first frame being the `settled` one. The settled frame is rendered at full quality
//! when that is predicted to fit `roam_budget_ms` (volumes loaded + render + PNG encode); it is
//! then sent as PNG flagged `refined` too — the final frame itself, one render per press.
//! Otherwise it is the best quality predicted to fit, and the final frame follows. After the
//! lens moves, the next position in the same direction and, once the user pauses, the six
//! neighbouring positions are prefetched as render volumes in the background, pausing whenever
//! any frame is being loaded or rendered (see [`crate::render`]). At most one frame per view is
//! rendered or waiting to be sent at any time.
//! A client that does not read is disconnected after `send_timeout_ms`; one that lags behind the
//! broadcast gets the latest state. Every change is also saved to disk ([`crate::persist`]).

use crate::error::{ApiResult, ServerError};
use crate::jobs::read_json;
use crate::render::render_frame;
use crate::state::{AppState, lock};
use axum::Json;
use axum::body::Body;
use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::json;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, watch};
use voltile_protocol::{
    ClientMessage, FrameFormat, FrameHeader, PROTOCOL_VERSION, SceneEvent, SceneState,
    ServerMessage, encode_frame,
};
use voltile_render::{AdaptiveQuality, Quality};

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
}

impl SceneHub {
    fn new(id: String, state: SceneState) -> SceneHub {
        let (tx, _) = broadcast::channel(256);
        SceneHub {
            id,
            current: Mutex::new(Current {
                rev: 0,
                state: Arc::new(state),
            }),
            tx,
            clients: AtomicUsize::new(0),
            next_client: AtomicU64::new(1),
        }
    }

    /// A scene saved by an earlier run, at its revision.
    pub(crate) fn restore(id: String, rev: u64, state: SceneState) -> SceneHub {
        let hub = SceneHub::new(id, state);
        lock(&hub.current).rev = rev;
        hub
    }

    /// The current revision and state.
    pub fn snapshot(&self) -> (u64, Arc<SceneState>) {
        let c = lock(&self.current);
        (c.rev, c.state.clone())
    }

    /// Applies one event (resolving a dataset switch through the store) and broadcasts the new
    /// state. Returns the new revision.
    pub fn apply(&self, app: &AppState, ev: &SceneEvent, from: Option<u64>) -> ApiResult<u64> {
        let fresh = if let SceneEvent::SetDataset { dataset } = ev {
            let info = app.store.info(dataset).map_err(|e| {
                ServerError::from_store(&format!("event set-dataset on scene {}", self.id), e)
            })?;
            Some(SceneState::for_dataset(
                &info.name,
                info.dims,
                info.spacing,
                info.time_steps,
                info.value_range,
            ))
        } else {
            None
        };
        let mut c = lock(&self.current);
        let mut next = (*c.state).clone();
        match fresh {
            Some(s) => next = s,
            None => next
                .apply(ev)
                .map_err(|e| ServerError::Unprocessable(format!("scene {}: {e}", self.id)))?,
        }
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
        let rev = c.rev;
        drop(c);
        crate::persist::ScenePersist::changed(app, &self.id);
        Ok(rev)
    }
}

fn get_hub(app: &AppState, what: &str, id: &str) -> ApiResult<Arc<SceneHub>> {
    lock(&app.scenes)
        .get(id)
        .cloned()
        .ok_or_else(|| ServerError::NotFound(format!("{what}: no scene {id:?}")))
}

#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct NewScene {
    #[serde(default)]
    dataset: Option<String>,
    /// Events applied to the default state before the scene is published.
    #[serde(default)]
    events: Vec<SceneEvent>,
}

/// `POST /api/scenes {"dataset": "...", "events": [...]}`: a new scene (dataset defaults to the
/// first in the store).
pub async fn create_scene(State(app): State<AppState>, body: Body) -> ApiResult<Response> {
    let what = "POST /api/scenes";
    let bytes = axum::body::to_bytes(body, app.limits.max_upload_bytes)
        .await
        .map_err(|_| {
            ServerError::TooLarge(format!(
                "{what}: body larger than max_upload_bytes {}",
                app.limits.max_upload_bytes
            ))
        })?;
    let req: NewScene = if bytes.iter().all(|b| b.is_ascii_whitespace()) {
        NewScene::default()
    } else {
        serde_json::from_slice(&bytes)
            .map_err(|e| ServerError::BadRequest(format!("{what}: malformed JSON body: {e}")))?
    };
    let name = match req.dataset {
        Some(n) => n,
        None => app
            .store
            .list()
            .map_err(|e| ServerError::from_store(what, e))?
            .first()
            .map(|i| i.name.clone())
            .ok_or_else(|| {
                ServerError::Unprocessable(format!(
                    "{what}: the store holds no dataset yet (demo data may still be generating)"
                ))
            })?,
    };
    let info = app
        .store
        .info(&name)
        .map_err(|e| ServerError::from_store(what, e))?;
    let mut state = SceneState::for_dataset(
        &info.name,
        info.dims,
        info.spacing,
        info.time_steps,
        info.value_range,
    );
    for (i, ev) in req.events.iter().enumerate() {
        if matches!(ev, SceneEvent::SetDataset { .. }) {
            return Err(ServerError::BadRequest(format!(
                "{what}: events[{i}]: give the dataset as \"dataset\", not as an event"
            )));
        }
        state
            .apply(ev)
            .map_err(|e| ServerError::Unprocessable(format!("{what}: events[{i}]: {e}")))?;
    }
    let id = format!("s{}", app.next_id());
    {
        let mut scenes = lock(&app.scenes);
        if scenes.len() >= app.limits.max_scenes {
            // Drop the oldest scene nobody is attached to.
            let idle = scenes
                .iter()
                .filter(|(_, h)| h.clients.load(Ordering::Relaxed) == 0)
                .map(|(k, _)| k.clone())
                .min_by_key(|k| crate::persist::scene_number(k).unwrap_or(0));
            match idle {
                Some(k) => {
                    scenes.remove(&k);
                    app.persist.remove(&k);
                }
                None => {
                    return Err(ServerError::Busy(format!(
                        "{what}: {} scenes exist, all with clients attached (max_scenes)",
                        scenes.len()
                    )));
                }
            }
        }
        scenes.insert(
            id.clone(),
            Arc::new(SceneHub::new(id.clone(), state.clone())),
        );
    }
    crate::persist::ScenePersist::changed(&app, &id);
    Ok((
        StatusCode::CREATED,
        Json(json!({"id": id, "rev": 0, "ws": format!("/ws/scene/{id}"), "state": state})),
    )
        .into_response())
}

/// `GET /api/scenes`
pub async fn list_scenes(State(app): State<AppState>) -> Json<serde_json::Value> {
    let scenes = lock(&app.scenes);
    let mut v: Vec<_> = scenes
        .values()
        .map(|h| {
            let (rev, st) = h.snapshot();
            json!({"id": h.id, "rev": rev, "dataset": st.dataset, "clients": h.clients.load(Ordering::Relaxed)})
        })
        .collect();
    v.sort_by(|a, b| a["id"].as_str().cmp(&b["id"].as_str()));
    Json(json!(v))
}

/// `GET /api/scenes/{id}`
pub async fn get_scene(State(app): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    let hub = get_hub(&app, &format!("GET /api/scenes/{id}"), &id)?;
    let (rev, st) = hub.snapshot();
    Ok(Json(
        json!({"id": id, "rev": rev, "clients": hub.clients.load(Ordering::Relaxed), "state": *st}),
    )
    .into_response())
}

/// `DELETE /api/scenes/{id}`
pub async fn delete_scene(
    State(app): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let what = format!("DELETE /api/scenes/{id}");
    lock(&app.scenes)
        .remove(&id)
        .ok_or_else(|| ServerError::NotFound(format!("{what}: no scene {id:?}")))?;
    app.persist.remove(&id);
    Ok(Json(json!({"removed": id})).into_response())
}

/// `POST /api/scenes/{id}/events`: one event or an array of events, applied in order (stops at
/// the first invalid one).
pub async fn post_events(
    State(app): State<AppState>,
    Path(id): Path<String>,
    body: Body,
) -> ApiResult<Response> {
    let what = format!("POST /api/scenes/{id}/events");
    let hub = get_hub(&app, &what, &id)?;
    let v: serde_json::Value = read_json(body, app.limits.max_upload_bytes, &what).await?;
    let list = match v {
        serde_json::Value::Array(a) => a,
        other => vec![other],
    };
    let mut rev = hub.snapshot().0;
    for (i, e) in list.into_iter().enumerate() {
        let ev: SceneEvent = serde_json::from_value(e)
            .map_err(|e| ServerError::BadRequest(format!("{what}: event {i}: {e}")))?;
        rev = hub
            .apply(&app, &ev, None)
            .map_err(|e| ServerError::Unprocessable(format!("{what}: event {i}: {e}")))?;
    }
    Ok(Json(json!({"rev": rev})).into_response())
}

/// `GET /ws/scene/{id}`: attach to a scene.
pub async fn ws_scene(
    State(app): State<AppState>,
    Path(id): Path<String>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> ApiResult<Response> {
    let what = format!("GET /ws/scene/{id}");
    let hub = get_hub(&app, &what, &id)?;
    let ws = ws.map_err(|e| {
        ServerError::BadRequest(format!("{what}: not a WebSocket upgrade request: {e}"))
    })?;
    let max = app.limits.max_clients_per_scene;
    if hub.clients.load(Ordering::Relaxed) >= max {
        return Err(ServerError::Busy(format!(
            "{what}: the scene already has {max} clients (max_clients_per_scene)"
        )));
    }
    let limit = app.limits.max_upload_bytes;
    Ok(ws
        .max_message_size(limit)
        .max_frame_size(limit)
        .on_upgrade(move |socket| client(app, hub, socket)))
}

/// A request for a frame: the state to show and the view size.
#[derive(Debug, Clone)]
struct FrameRequest {
    rev: u64,
    state: Arc<SceneState>,
    width: u32,
    height: u32,
    /// Caused by an event of a drag stream (refine only once the stream pauses).
    continuous: bool,
    /// When the change that asks for it was applied.
    at: std::time::Instant,
}

/// What the render worker hands to the socket task.
enum Outgoing {
    Binary(Vec<u8>),
    Text(String),
}

struct Detach<'a>(&'a SceneHub);
impl Drop for Detach<'_> {
    fn drop(&mut self) {
        self.0.clients.fetch_sub(1, Ordering::Relaxed);
    }
}

async fn send_timed(socket: &mut WebSocket, msg: Message, timeout: Duration) -> bool {
    matches!(
        tokio::time::timeout(timeout, socket.send(msg)).await,
        Ok(Ok(()))
    )
}

async fn client(app: AppState, hub: Arc<SceneHub>, mut socket: WebSocket) {
    hub.clients.fetch_add(1, Ordering::Relaxed);
    let _detach = Detach(&hub);
    let client_id = hub.next_client.fetch_add(1, Ordering::Relaxed);
    let timeout = Duration::from_millis(app.limits.send_timeout_ms);
    let mut rx = hub.tx.subscribe();
    let (rev, state) = hub.snapshot();
    let welcome = ServerMessage::Welcome {
        protocol: PROTOCOL_VERSION,
        scene: hub.id.clone(),
        client: client_id,
        rev,
        state: (*state).clone(),
    };
    if !send_timed(
        &mut socket,
        Message::Text(welcome.to_json().into()),
        timeout,
    )
    .await
    {
        return;
    }
    tracing::debug!(scene = %hub.id, client = client_id, "client attached");
    let (req_tx, req_rx) = watch::channel::<Option<FrameRequest>>(None);
    let (out_tx, mut out_rx) = mpsc::channel::<Outgoing>(1);
    let worker = tokio::spawn(render_worker(app.clone(), req_rx, out_tx));
    let mut view: Option<(u32, u32)> = None;
    let mut latest = (rev, state);
    let error = |m: String| Message::Text(ServerMessage::Error { message: m }.to_json().into());
    loop {
        let out: Option<Message> = tokio::select! {
            m = socket.recv() => match m {
                None | Some(Err(_)) => break,
                Some(Ok(Message::Close(_))) => break,
                Some(Ok(Message::Text(t))) => match ClientMessage::from_json(t.as_str()) {
                    Err(e) => Some(error(e.to_string())),
                    Ok(ClientMessage::Ping { id }) => Some(Message::Text(ServerMessage::Pong { id }.to_json().into())),
                    Ok(ClientMessage::View(spec)) => {
                        let (width, height) = (spec.width, spec.height);
                        if spec.is_off() {
                            view = None;
                            let _ = req_tx.send(None);
                            None
                        } else if (width as u64) * (height as u64) > app.limits.max_image_pixels
                            || width > voltile_render::MAX_IMAGE_SIDE
                            || height > voltile_render::MAX_IMAGE_SIDE
                        {
                            Some(error(format!(
                                "view {width}×{height} refused: more than max_image_pixels {} (or a side over {})",
                                app.limits.max_image_pixels, voltile_render::MAX_IMAGE_SIDE
                            )))
                        } else {
                            view = Some((width, height));
                            let _ = req_tx.send(Some(FrameRequest { rev: latest.0, state: latest.1.clone(), width, height, continuous: false, at: std::time::Instant::now() }));
                            None
                        }
                    }
                    Ok(ClientMessage::Event(ev)) => match hub.apply(&app, &ev, Some(client_id)) {
                        Ok(_) => None,
                        Err(e) => Some(error(e.to_string())),
                    },
                },
                Some(Ok(Message::Binary(_))) => Some(error("binary messages from clients are not understood; send JSON text".into())),
                Some(Ok(_)) => None,
            },
            c = rx.recv() => match c {
                Ok(change) => {
                    latest = (change.rev, change.state.clone());
                    if let Some((width, height)) = view {
                        let _ = req_tx.send(Some(FrameRequest { rev: change.rev, state: change.state.clone(), width, height, continuous: change.continuous, at: change.at }));
                    }
                    Some(Message::Text(change.json.clone()))
                }
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    // Too slow for every change: send the newest state only.
                    let (rev, st) = hub.snapshot();
                    latest = (rev, st.clone());
                    if let Some((width, height)) = view {
                        let _ = req_tx.send(Some(FrameRequest { rev, state: st.clone(), width, height, continuous: true, at: std::time::Instant::now() }));
                    }
                    let m = ServerMessage::State { rev, from: None, cause: "catch-up".into(), state: (*st).clone() };
                    Some(Message::Text(m.to_json().into()))
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            o = out_rx.recv() => match o {
                Some(Outgoing::Binary(b)) => Some(Message::Binary(b.into())),
                Some(Outgoing::Text(t)) => Some(Message::Text(t.into())),
                None => None,
            },
        };
        if let Some(m) = out
            && !send_timed(&mut socket, m, timeout).await
        {
            tracing::debug!(scene = %hub.id, client = client_id, "client too slow or gone; disconnecting");
            break;
        }
    }
    drop(req_tx);
    worker.abort();
    tracing::debug!(scene = %hub.id, client = client_id, "client detached");
}

/// The header of a frame of `req` rendered at `q`.
fn frame_header(
    req: &FrameRequest,
    seq: u64,
    format: FrameFormat,
    q: Quality,
    (refined, settled): (bool, bool),
    levels: (usize, Option<usize>),
    timings: voltile_protocol::StageTimings,
) -> FrameHeader {
    FrameHeader {
        protocol: PROTOCOL_VERSION,
        seq,
        rev: req.rev,
        width: req.width,
        height: req.height,
        format,
        refined,
        settled,
        image_scale: q.image_scale,
        samples_per_voxel: q.samples_per_voxel,
        context_level: levels.0,
        lens_level: levels.1,
        timings,
    }
}

/// The lens moved by whole voxels between two states (same size, same dataset and level choice).
fn lens_delta(prev: &SceneState, next: &SceneState) -> Option<[i64; 3]> {
    let (a, b) = (prev.lens?, next.lens?);
    if prev.dataset != next.dataset || prev.t != next.t || a.dims() != b.dims() || a == b {
        return None;
    }
    Some(std::array::from_fn(|i| b.min[i] as i64 - a.min[i] as i64))
}

/// Quiet time after a final frame before the lens's neighbours are prefetched.
const NEIGHBOUR_PREFETCH_IDLE: Duration = Duration::from_millis(100);

/// Runs a lens prefetch in the background, after `idle`: queued on the one-thread prefetch
/// pool (one prefetch at a time, holding no compute slot that API requests wait for), and run
/// from a helper thread of its own, so that its parallel loops use every core — it only works
/// while no frame is loading or rendering ([`crate::state::FrameGate`]). Failures are only
/// logged: a prefetch is an optimisation.
fn spawn_prefetch(
    app: &AppState,
    idle: Duration,
    f: impl FnOnce(&AppState) -> Result<usize, ServerError> + Send + 'static,
) {
    let app = app.clone();
    tokio::spawn(async move {
        if !idle.is_zero() {
            tokio::time::sleep(idle).await;
        }
        let a = app.clone();
        app.prefetch.spawn(move || {
            // Not a rayon worker: the prefetch's parallel loops run on the global pool.
            let res = std::thread::scope(|s| s.spawn(|| f(&a)).join());
            match res {
                Ok(Ok(n)) => tracing::trace!(volumes = n, "lens prefetch"),
                Ok(Err(e)) => tracing::debug!("lens prefetch: {e}"),
                Err(_) => tracing::warn!("lens prefetch panicked"),
            }
        });
    });
}

/// Whether a view still wants the lens at `target` prefetched from `base`: its latest request
/// shows the same dataset and time step with the lens still where `base` has it, or at
/// `target` (the predicted press came: its frame waits for the prefetch to finish it).
fn still_wanted(
    rx: &watch::Receiver<Option<FrameRequest>>,
    base: &SceneState,
    target: &voltile_core::Region,
) -> bool {
    match &*rx.borrow() {
        Some(r) => {
            r.state.dataset == base.dataset
                && r.state.t == base.t
                && (r.state.lens == base.lens || r.state.lens == Some(*target))
        }
        None => false,
    }
}

/// The lens arrived somewhere new and its final frame is out: prefetch its six neighbours
/// while the user looks at it, so that a press in a new direction is served from memory too.
/// After a moment of quiet (a quick next press in the same direction, whose lens the next-lens
/// prefetch builds first, does not wait behind them), each while the view still wants it.
fn spawn_neighbour_prefetch(
    app: &AppState,
    rx: &watch::Receiver<Option<FrameRequest>>,
    state: &Arc<SceneState>,
    delta: Option<[i64; 3]>,
) {
    let st = state.clone();
    let w = rx.clone();
    spawn_prefetch(app, NEIGHBOUR_PREFETCH_IDLE, move |app| {
        let wanted = |target: &voltile_core::Region| still_wanted(&w, &st, target);
        crate::render::prefetch_neighbour_lenses(app, &st, delta, &wanted)
    });
}

/// Renders frames for one client. For each new request: one frame at the quality the adaptive
/// controller chooses (JPEG). During a drag (a continuous event) that is the interactive frame,
/// aimed at the scene's target frame time, and the final refinement (PNG, full quality) follows
/// once requests stop for `refine_after_ms` (the interactive pixels re-encoded when they are
/// full quality already). After a discrete event (a key press, a lens placed) with nothing
/// else queued, it is the `settled` frame: at full quality, as PNG and final, when the
/// controller predicts that to fit `roam_budget_ms` after loading the volumes; otherwise at
/// the best quality that fits, and the final refinement follows at once. After the lens moved,
/// the next position in the same direction is prefetched in the background.
async fn render_worker(
    app: AppState,
    mut rx: watch::Receiver<Option<FrameRequest>>,
    out: mpsc::Sender<Outgoing>,
) {
    let refine_after = Duration::from_millis(app.limits.refine_after_ms);
    let roam_budget_ms = app.limits.roam_budget_ms as f64;
    let mut adaptive: Option<AdaptiveQuality> = None;
    let mut seq = 0u64;
    let mut pending: Option<FrameRequest> = None;
    let mut last_hist_lens = None;
    let mut prev_state: Option<Arc<SceneState>> = None;
    // Recent JPEG and PNG encode times, reserved out of the roam budget.
    let mut encode_ms = 10.0f64;
    let mut png_encode_ms = 10.0f64;
    loop {
        let req = match pending.take() {
            Some(r) => r,
            None => {
                if rx.changed().await.is_err() {
                    return;
                }
                match rx.borrow_and_update().clone() {
                    Some(r) => r,
                    None => continue,
                }
            }
        };
        let prev = prev_state.replace(req.state.clone());
        let delta = prev.as_ref().and_then(|p| lens_delta(p, &req.state));
        let lens_moved = req.state.lens.is_some()
            && prev.as_ref().is_some_and(|p| {
                p.lens != req.state.lens || p.dataset != req.state.dataset || p.t != req.state.t
            });
        let q = req.state.quality;
        let max = Quality {
            image_scale: q.image_scale,
            samples_per_voxel: q.samples_per_voxel,
        };
        let a = adaptive.get_or_insert_with(|| AdaptiveQuality::new(q.target_ms / 1e3, max));
        a.target_seconds = q.target_ms / 1e3;
        a.max = max;
        // Settle at once after a discrete event when nothing else is queued.
        let settle = !req.continuous && !rx.has_changed().unwrap_or(true);
        let controller = a.clone();
        let (jpeg_ms, png_ms) = (encode_ms, png_encode_ms);
        let choose = move |t: &voltile_protocol::StageTimings| {
            if !q.adaptive {
                return (
                    max,
                    if settle {
                        FrameFormat::Png
                    } else {
                        FrameFormat::Jpeg
                    },
                );
            }
            if !settle {
                return (controller.choose(), FrameFormat::Jpeg);
            }
            let loaded = t.read_ms + t.transfer_ms;
            // Full quality when it is predicted to fit the roam budget: that frame is the
            // final one (lossless, sent once), so a press costs one render.
            if let Some(p) = controller.predict(max)
                && loaded + p * 1e3 + png_ms <= roam_budget_ms
            {
                return (max, FrameFormat::Png);
            }
            let left = roam_budget_ms - loaded - jpeg_ms;
            let mut c = controller.clone();
            c.target_seconds = (left / 1e3).max(controller.target_seconds);
            let best = c.choose();
            let format = if best == max {
                FrameFormat::Png
            } else {
                FrameFormat::Jpeg
            };
            (best, format)
        };
        let Ok(permit) = out.reserve().await else {
            return;
        };
        let app2 = app.clone();
        let r2 = req.clone();
        let res =
            app.render
                .run("render", move || {
                    let wait_ms = r2.at.elapsed().as_secs_f64() * 1e3;
                    crate::render::render_frame_as(&app2, &r2.state, r2.width, r2.height, choose)
                        .map(|mut r| {
                            r.timings.wait_ms = wait_ms;
                            r
                        })
                })
                .await
                .and_then(|r| r);
        let rendered = match res {
            Ok(r) => r,
            Err(e) => {
                permit.send(Outgoing::Text(
                    ServerMessage::Error {
                        message: format!("frame for rev {}: {e}", req.rev),
                    }
                    .to_json(),
                ));
                continue;
            }
        };
        let interactive = rendered.quality;
        if let Some(a) = adaptive.as_mut() {
            a.record(interactive, rendered.render_seconds);
        }
        // A settled frame at full quality went out as PNG: it is the final frame itself.
        let settled_final = settle && interactive == max && rendered.format == FrameFormat::Png;
        match rendered.format {
            FrameFormat::Png => png_encode_ms = rendered.timings.encode_ms,
            FrameFormat::Jpeg => encode_ms = rendered.timings.encode_ms,
        }
        let mut timings = rendered.timings;
        // The lens histogram for the transfer-function editor, when asked for.
        let mut hist_msg = None;
        if req.state.histogram_follows_lens
            && let Some(r) = req.state.lens
            && last_hist_lens != Some((req.state.dataset.clone(), r))
        {
            let app3 = app.clone();
            let st = req.state.clone();
            let rev = req.rev;
            let t0 = std::time::Instant::now();
            if let Ok(Ok(m)) = app
                .compute
                .run("lens histogram", move || lens_histogram(&app3, &st, r, rev))
                .await
            {
                hist_msg = Some(m);
                last_hist_lens = Some((req.state.dataset.clone(), r));
            }
            timings.histogram_ms = t0.elapsed().as_secs_f64() * 1e3;
        }
        seq += 1;
        let levels = (rendered.context_level, rendered.lens_level);
        let header = frame_header(
            &req,
            seq,
            rendered.format,
            interactive,
            (settled_final, settle),
            levels,
            timings,
        );
        permit.send(Outgoing::Binary(encode_frame(&header, &rendered.image)));
        if let Some(m) = hist_msg {
            let Ok(p) = out.reserve().await else { return };
            p.send(Outgoing::Text(m));
        }
        // Predictive fetching of the next lens position, in the background (it waits while
        // any frame is in progress, and gives up once this view wants another position).
        if let Some(d) = delta {
            let st = req.state.clone();
            let w = rx.clone();
            spawn_prefetch(&app, Duration::ZERO, move |app| {
                let wanted = |target: &voltile_core::Region| still_wanted(&w, &st, target);
                crate::render::prefetch_next_lens(app, &st, d, &wanted)
            });
        }
        if settled_final {
            if lens_moved {
                spawn_neighbour_prefetch(&app, &rx, &req.state, delta);
            }
            continue;
        }
        if settle {
            if rx.has_changed().unwrap_or(true) {
                pending = rx.borrow_and_update().clone();
                continue;
            }
        } else {
            // Wait for quiet, then refine.
            match tokio::time::timeout(refine_after, rx.changed()).await {
                Ok(Ok(())) => {
                    pending = rx.borrow_and_update().clone();
                    continue;
                }
                Ok(Err(_)) => return,
                Err(_) => {}
            }
        }
        let Ok(permit) = out.reserve().await else {
            return;
        };
        if rx.has_changed().unwrap_or(true) {
            continue; // stale before it started
        }
        let app2 = app.clone();
        let r2 = req.clone();
        let reuse = (interactive == max).then_some(rendered.pixels);
        let res = app
            .render
            .run("refine", move || match reuse.flatten() {
                Some(frame) => {
                    let t0 = std::time::Instant::now();
                    let image = crate::render::encode(&frame, FrameFormat::Png)?;
                    Ok((image, None, t0.elapsed().as_secs_f64() * 1e3))
                }
                None => render_frame(
                    &app2,
                    &r2.state,
                    r2.width,
                    r2.height,
                    |_| max,
                    FrameFormat::Png,
                )
                .map(|r| {
                    (
                        r.image,
                        Some((r.timings, r.render_seconds)),
                        r.timings.encode_ms,
                    )
                }),
            })
            .await
            .and_then(|r| r);
        if rx.has_changed().unwrap_or(true) {
            continue; // stale: drop it, the next request is waiting
        }
        match res {
            Ok((image, t, encode_ms)) => {
                seq += 1;
                let mut timings = t.map(|x| x.0).unwrap_or_default();
                if let (Some((_, secs)), Some(a)) = (t, adaptive.as_mut()) {
                    a.record(max, secs);
                }
                timings.encode_ms = encode_ms;
                let header = frame_header(
                    &req,
                    seq,
                    FrameFormat::Png,
                    max,
                    (true, false),
                    levels,
                    timings,
                );
                permit.send(Outgoing::Binary(encode_frame(&header, &image)));
                if lens_moved {
                    spawn_neighbour_prefetch(&app, &rx, &req.state, delta);
                }
            }
            Err(e) => permit.send(Outgoing::Text(
                ServerMessage::Error {
                    message: format!("refined frame for rev {}: {e}", req.rev),
                }
                .to_json(),
            )),
        }
    }
}

/// The 2D histogram of the lens region at the finest level that fits the lens budget.
fn lens_histogram(
    app: &AppState,
    state: &SceneState,
    lens: voltile_core::Region,
    rev: u64,
) -> Result<String, ServerError> {
    let ds = app
        .store
        .dataset(&state.dataset)
        .map_err(|e| ServerError::from_store("lens histogram", e))?;
    let info = ds.info();
    let nlev = info.levels.len();
    let level = (0..nlev)
        .find(|&l| lens.at_coarser_level(l as u32).voxels() <= app.limits.lens_voxels)
        .unwrap_or(nlev - 1);
    let r = lens
        .at_coarser_level(level as u32)
        .intersect(&info.levels[level].dims.full_region());
    let vol = ds
        .read_region(level, state.t, &r)
        .map_err(|e| ServerError::from_store("lens histogram", e))?;
    let opts = voltile_process::Hist2dOptions {
        value_bins: 256,
        grad_bins: 128,
        value_range: Some((state.tf.domain[0], state.tf.domain[1])),
        grad_range: None,
        spacing: info.levels[level].spacing,
    };
    let h = voltile_process::any::histogram_2d(&vol, &opts)
        .map_err(|e| ServerError::from_process("lens histogram", e))?;
    Ok(ServerMessage::LensHistogram {
        rev,
        region: lens,
        value_range: [h.value_min, h.value_max],
        grad_range: [h.grad_min, h.grad_max],
        value_bins: h.value_bins,
        grad_bins: h.grad_bins,
        log_counts: h.log_counts(),
    }
    .to_json())
}
