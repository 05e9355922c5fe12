//! `GET /ws/scene/{id}`: a client attached to a scene over a WebSocket. The socket task sends
//! the welcome, forwards every broadcast change, applies the client's events through the
//! registry, and — once the client declares a view ([`voltile_protocol::ViewSpec`]: a size,
//! optionally a tile of a larger virtual frame and an eye) — hands the view's latest request
//! to the frame service's progressive loop ([`voltile_view::stream_frames`]) and sends the
//! frames it makes. Transport only: what a frame is and when it is refined is decided there.
//!
//! A client that does not read is disconnected after `send_timeout_ms`; one that lags behind
//! the broadcast gets the latest state. When the scene is deleted, its clients get an error
//! message saying so and the socket is closed (code 1001, "scene removed").
//!
//! A view's frames count in the server's memory budget: declaring a view reserves what one of
//! its frames holds while it is rendered, encoded and queued (the same bytes per pixel as an
//! HTTP frame), for as long as the view is on; the loop keeps at most one frame of a view in
//! flight. A view the budget cannot hold within the queue timeout is refused with an error
//! message, and the client stays attached.

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::http::params::Params;
use crate::scenes::SceneHub;
use axum::extract::Path;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, mpsc, watch};
use voltile_core::Region;
use voltile_protocol::{ClientMessage, PROTOCOL_VERSION, SceneState, ServerMessage, ViewSpec};
use voltile_view::{FrameOut, FrameRequest, LensHistogramFn, StreamSettings, stream_frames};

/// `GET /ws/scene/{id}`: attach to a scene.
pub async fn ws_scene(
    app: AppState,
    Path(id): Path<String>,
    p: Params,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> ApiResult<Response> {
    let what = p.what;
    let hub = app.scenes.get(&what, &id)?;
    let ws = ws.map_err(|e| {
        ServerError::UpgradeRequired(format!("{what}: not a WebSocket upgrade request: {e}"))
    })?;
    let max = app.limits.max_clients_per_scene;
    if hub.clients() >= max {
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

async fn send_timed(socket: &mut WebSocket, msg: Message, timeout: Duration) -> bool {
    matches!(
        tokio::time::timeout(timeout, socket.send(msg)).await,
        Ok(Ok(()))
    )
}

/// The lens histogram of the transfer-function editor, computed like every 2D histogram of
/// the server (see [`crate::http::views::lens_histogram_message`]).
fn lens_histogram(app: &AppState) -> LensHistogramFn {
    let app = app.clone();
    Arc::new(move |state: Arc<SceneState>, lens: Region, rev: u64| {
        let app = app.clone();
        Box::pin(async move {
            crate::http::views::lens_histogram_message(&app, &state, lens, rev)
                .await
                .map_err(|e| tracing::debug!("lens histogram: {e}"))
                .ok()
        })
    })
}

async fn client(app: AppState, hub: Arc<SceneHub>, mut socket: WebSocket) {
    let (client_id, mut rx, _attached) = hub.attach();
    let mut removed = hub.removed_signal();
    let timeout = Duration::from_millis(app.limits.send_timeout_ms);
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
    let (out_tx, mut out_rx) = mpsc::channel::<FrameOut>(1);
    let settings = StreamSettings {
        refine_after: Duration::from_millis(app.limits.refine_after_ms),
        roam_budget_ms: app.limits.roam_budget_ms as f64,
        lens_histogram: Some(lens_histogram(&app)),
        lens_wait: app.limits.lens_wait_ms.map(Duration::from_millis),
    };
    let worker = tokio::spawn(stream_frames(
        app.frames.clone(),
        app.render.clone(),
        settings,
        req_rx,
        out_tx,
    ));
    let mut view: Option<ViewSpec> = None;
    // The memory budget held for the view's frames while it is on.
    let mut view_memory: Option<crate::budget::Reservation> = None;
    let mut latest = (rev, state);
    let request = |view: ViewSpec, rev: u64, state: &Arc<SceneState>, continuous, at| {
        Some(FrameRequest {
            rev,
            state: state.clone(),
            view,
            continuous,
            at,
        })
    };
    let error = |m: String| Message::Text(ServerMessage::Error { message: m }.to_json().into());
    loop {
        if *removed.borrow() {
            // The scene was deleted: say so, and close.
            let m = format!("scene {:?} was removed; this connection closes", hub.id);
            let _ = send_timed(&mut socket, error(m), timeout).await;
            let close = axum::extract::ws::CloseFrame {
                code: axum::extract::ws::close_code::AWAY,
                reason: "scene removed".into(),
            };
            let _ = send_timed(&mut socket, Message::Close(Some(close)), timeout).await;
            break;
        }
        let out: Option<Message> = tokio::select! {
            _ = removed.changed() => continue,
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
                            view_memory = None;
                            let _ = req_tx.send(None);
                            None
                        } else if width > voltile_render::MAX_IMAGE_SIDE
                            || height > voltile_render::MAX_IMAGE_SIDE
                        {
                            Some(error(format!(
                                "view {width}×{height} refused: a side over {}",
                                voltile_render::MAX_IMAGE_SIDE
                            )))
                        } else {
                            // The old view's bytes are given back before the new one asks.
                            view_memory = None;
                            let what = format!("view {width}×{height}");
                            match crate::http::views::reserve_image(&app, &what, width, height).await {
                                Ok(r) => {
                                    view_memory = Some(r);
                                    view = Some(spec);
                                    let _ = req_tx.send(request(spec, latest.0, &latest.1, false, Instant::now()));
                                    None
                                }
                                Err(e) => {
                                    view = None;
                                    let _ = req_tx.send(None);
                                    Some(error(format!("{e} (the view is off)")))
                                }
                            }
                        }
                    }
                    Ok(ClientMessage::WallStatus(status)) => {
                        hub.set_wall_status(client_id, *status);
                        None
                    }
                    Ok(ClientMessage::Event(ev)) => match app.scenes.apply(&app.store, &hub, &ev, Some(client_id)) {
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
                    if let Some(v) = view {
                        let _ = req_tx.send(request(v, change.rev, &change.state, change.continuous, change.at));
                    }
                    Some(Message::Text(change.json.clone()))
                }
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    // Too slow for every change: send the newest state only.
                    let (rev, st) = hub.snapshot();
                    latest = (rev, st.clone());
                    if let Some(v) = view {
                        let _ = req_tx.send(request(v, rev, &st, true, Instant::now()));
                    }
                    let m = ServerMessage::State { rev, from: None, cause: "catch-up".into(), state: (*st).clone() };
                    Some(Message::Text(m.to_json().into()))
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            o = out_rx.recv() => match o {
                Some(FrameOut::Frame(b)) => Some(Message::Binary(b.into())),
                Some(FrameOut::Text(t)) => Some(Message::Text(t.into())),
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
    drop(view_memory);
    tracing::debug!(scene = %hub.id, client = client_id, "client detached");
}
