//! The scenes' REST routes: create (`POST /api/scenes`), list, get, delete, and events posted
//! over HTTP (`POST /api/scenes/{id}/events`). The registry ([`crate::scenes`]) owns the
//! scenes; the WebSocket of a scene is in [`crate::http::ws`].

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::http::json::JsonBody;
use crate::http::params::Params;
use axum::Json;
use axum::extract::Path;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::json;
use voltile_protocol::{SceneEvent, SceneState};

/// The body of `POST /api/scenes` (all optional): a JSON object (an array is refused, though
/// serde would read one as the struct's fields in order).
#[derive(serde::Deserialize, Default)]
#[serde(try_from = "serde_json::Map<String, serde_json::Value>")]
pub struct NewScene {
    dataset: Option<String>,
    /// Start from a copy of this scene's current state (the viewer's "share a copy" link): an
    /// independent scene, not joined to it.
    copy_of: Option<String>,
    /// Events applied to the default state before the scene is published.
    events: Vec<SceneEvent>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NewSceneFields {
    #[serde(default)]
    dataset: Option<String>,
    #[serde(default)]
    copy_of: Option<String>,
    #[serde(default)]
    events: Vec<SceneEvent>,
}

impl TryFrom<serde_json::Map<String, serde_json::Value>> for NewScene {
    type Error = serde_json::Error;
    fn try_from(m: serde_json::Map<String, serde_json::Value>) -> Result<Self, Self::Error> {
        let f: NewSceneFields = serde_json::from_value(serde_json::Value::Object(m))?;
        Ok(NewScene {
            dataset: f.dataset,
            copy_of: f.copy_of,
            events: f.events,
        })
    }
}

/// `POST /api/scenes {"dataset": "...", "events": [...]}` or `{"copy_of": "s3", "events": [...]}`:
/// a new scene (dataset defaults to the first in the store; a copy starts from the other scene's
/// state as it is now).
pub async fn create_scene(app: AppState, body: JsonBody<Option<NewScene>>) -> ApiResult<Response> {
    let what = body.what.as_str();
    let req = body.value.unwrap_or_default();
    if let Some(src) = &req.copy_of {
        if req.dataset.is_some() {
            return Err(ServerError::BadRequest(format!(
                "{what}: give \"dataset\" or \"copy_of\", not both (a copy shows its scene's dataset)"
            )));
        }
        let state = (*app.scenes.get(what, src)?.snapshot().1).clone();
        return publish_scene(&app, what, state, &req.events);
    }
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
    let ds = app
        .store
        .dataset(&name)
        .map_err(|e| ServerError::from_store(what, e))?;
    // The first look reads a coarse level (at most 8 MiB) for its gradient histogram.
    let state = app
        .compute
        .run(what, move || voltile_view::first_state(&ds))
        .await
        .map_err(|e| ServerError::from_view(what, e))?;
    publish_scene(&app, what, state, &req.events)
}

/// Applies a new scene's `events` to its first `state` and publishes it: 201 with its id.
fn publish_scene(
    app: &AppState,
    what: &str,
    mut state: SceneState,
    events: &[SceneEvent],
) -> ApiResult<Response> {
    for (i, ev) in events.iter().enumerate() {
        if matches!(ev, SceneEvent::SetDataset { .. }) {
            return Err(ServerError::BadRequest(format!(
                "{what}: events[{i}]: give the dataset as \"dataset\", not as an event"
            )));
        }
        state
            .apply(ev)
            .map_err(|e| ServerError::Unprocessable(format!("{what}: events[{i}]: {e}")))?;
    }
    let hub = app.scenes.create(what, state.clone())?;
    let id = &hub.id;
    Ok((
        StatusCode::CREATED,
        Json(json!({"id": id, "rev": 0, "ws": format!("/ws/scene/{id}"), "state": state})),
    )
        .into_response())
}

/// `GET /api/scenes`
pub async fn list_scenes(app: AppState) -> Json<serde_json::Value> {
    let v: Vec<_> = app
        .scenes
        .list()
        .iter()
        .map(|h| {
            let (rev, st) = h.snapshot();
            json!({"id": h.id, "rev": rev, "dataset": st.dataset, "clients": h.clients()})
        })
        .collect();
    Json(json!(v))
}

/// `GET /api/scenes/{id}`
pub async fn get_scene(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let hub = app.scenes.get(&p.what, &id)?;
    let (rev, st) = hub.snapshot();
    let walls: Vec<_> = hub
        .wall_statuses()
        .into_iter()
        .map(|(client, age, status)| json!({"client": client, "age_s": age, "status": status}))
        .collect();
    Ok(
        Json(json!({"id": id, "rev": rev, "clients": hub.clients(), "walls": walls, "state": *st}))
            .into_response(),
    )
}

/// `DELETE /api/scenes/{id}`
pub async fn delete_scene(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    app.scenes.remove(&p.what, &id)?;
    Ok(Json(json!({"removed": id})).into_response())
}

/// `POST /api/scenes/{id}/events`: one event or an array of events, applied in order (stops at
/// the first invalid one).
pub async fn post_events(
    app: AppState,
    Path(id): Path<String>,
    body: JsonBody<serde_json::Value>,
) -> ApiResult<Response> {
    let (what, v) = (body.what, body.value);
    let hub = app.scenes.get(&what, &id)?;
    let list = match v {
        serde_json::Value::Array(a) => a,
        other => vec![other],
    };
    let mut rev = hub.snapshot().0;
    for (i, e) in list.into_iter().enumerate() {
        let ev: SceneEvent = serde_json::from_value(e)
            .map_err(|e| ServerError::BadRequest(format!("{what}: event {i}: {e}")))?;
        rev = app
            .scenes
            .apply(&app.store, &hub, &ev, None)
            .map_err(|e| ServerError::Unprocessable(format!("{what}: event {i}: {e}")))?;
    }
    Ok(Json(json!({"rev": rev})).into_response())
}
