//! `GET /api/walls`, `GET /api/walls/{name}` and `GET /api/walls/{name}/tiles/{tile}/frame`: the
//! walls of `voltile serve --wall FILE` and the pictures of their tiles, for `wall.html` (one
//! browser per tile). A tile's picture is drawn as a wall rank draws it
//! ([`voltile_cluster::Wall::picture`]: the tile's rectangle of the virtual frame, each eye of
//! its stereo mode, packed) and goes out through the wall's present barrier
//! ([`crate::walls::WallShown::ready`]).

use super::openapi::{E400, E413, E422, E429, Param, Resp, Route, Schema, U64, ok_json};
use super::params::Params;
use super::views::{header_value, reserve_image, view_err};
use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::walls::{PRESENT_WAIT, REFINE_AFTER, WallShown, present_step};
use axum::extract::Path;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Json, Response};
use serde_json::{Value, json};
use std::time::Duration;
use voltile_cluster::{Tile, Wall};
use voltile_protocol::FrameFormat;

const WALL: Param = Param::path(
    "name",
    Schema::Name,
    "the wall's name (its file's name without .toml)",
);

/// The routes of this module, for the OpenAPI document.
pub const ROUTES: &[Route] = &[
    Route::get("/api/walls", "The walls of `voltile serve --wall FILE` whose tiles browsers may show (wall.html?wall=NAME&tile=ID&scene=ID)")
        .responds(&[ok_json!("WallList", "the walls")]),
    Route::get("/api/walls/{name}", "One wall: its virtual frame, stereo geometry and tiles (id, rectangle in the virtual frame, stereo mode, rank)")
        .params(&[WALL])
        .responds(&[ok_json!("Wall", "the wall"), E400, Resp::error(404, "no such wall")]),
    Route::get("/api/walls/{name}/tiles/{tile}/frame", "PNG picture of one tile of a wall for a scene: the tile's rectangle of the wall's virtual frame, each eye of its stereo mode, packed, as `voltile wall` draws it; held until every showing tile of the wall has its picture of the revision (at most 2 s). With after=REV, the first revision after REV, waiting at most 20 s (then 204). While the scene changes (a newer revision already waiting) the wall's tiles get drafts at one interactive quality (X-Voltile-Refined: false), refined with draft=true. X-Voltile-Rev, X-Voltile-Refined and X-Voltile-Synced headers")
        .params(&[
            WALL,
            Param::path("tile", Schema::Name, "the tile's id"),
            Param::query("scene", Schema::Name, "the scene to show").required(),
            Param::query("after", U64, "a revision: answer with the first one after it"),
            Param::query("draft", Schema::Bool, "true: the tile shows a draft of `after` (X-Voltile-Refined: false), so answer with its refined picture once the scene has been quiet for 150 ms, or with a newer revision"),
        ])
        .responds(&[
            Resp::ok("the picture", &[("image/png", None)]),
            Resp::ok("no revision after `after` within 20 s: ask again", &[]).status(204),
            E400,
            Resp::error(404, "no such wall, tile or scene"),
            E413,
            E422,
            E429,
        ]),
];

/// The longest a tile's request waits for a revision after `after` (then 204: ask again).
const LONG_POLL: Duration = Duration::from_secs(20);

fn wall_json(name: &str, wall: &Wall) -> Value {
    json!({
        "name": name,
        "frame_width": wall.frame_width,
        "frame_height": wall.frame_height,
        "stereo": wall.stereo,
        "tiles": wall.tiles.iter().map(|t| json!({
            "id": t.id,
            "x": t.rect.x,
            "y": t.rect.y,
            "width": t.rect.width,
            "height": t.rect.height,
            "mode": t.mode.name(),
            "ranks": t.ranks,
        })).collect::<Vec<_>>(),
    })
}

fn find<'a>(app: &'a AppState, what: &str, name: &str) -> ApiResult<&'a WallShown> {
    app.walls.get(name).ok_or_else(|| {
        let known: Vec<&str> = app.walls.iter().map(|(n, _)| n.as_str()).collect();
        ServerError::NotFound(format!(
            "{what}: no wall {name:?} (this server shows {}; start it with --wall FILE)",
            if known.is_empty() {
                "none".to_string()
            } else {
                known.join(", ")
            }
        ))
    })
}

/// `GET /api/walls`: every wall, with its tiles.
pub async fn list(app: AppState) -> Json<Value> {
    Json(json!(
        app.walls
            .iter()
            .map(|(n, w)| wall_json(n, &w.wall))
            .collect::<Vec<_>>()
    ))
}

/// `GET /api/walls/{name}`.
pub async fn get_wall(
    app: AppState,
    Path(name): Path<String>,
    p: Params,
) -> ApiResult<Json<Value>> {
    Ok(Json(wall_json(&name, &find(&app, &p.what, &name)?.wall)))
}

/// `GET /api/walls/{name}/tiles/{tile}/frame?scene=ID&after=REV`: the tile's picture (PNG) of
/// the scene's revision (header `x-voltile-rev`); with `after`, of the first revision after
/// it, waiting for one at most 20 s (then 204). `x-voltile-synced: false` when the picture
/// went out without the wall's other showing tiles (one of them late or gone).
pub async fn tile_frame(
    app: AppState,
    Path((name, tile_id)): Path<(String, String)>,
    p: Params,
) -> ApiResult<Response> {
    let what = p.what.clone();
    let shown = find(&app, &what, &name)?;
    let tile: Tile = shown
        .wall
        .tiles
        .iter()
        .find(|t| t.id == tile_id)
        .cloned()
        .ok_or_else(|| {
            let ids: Vec<&str> = shown.wall.tiles.iter().map(|t| t.id.as_str()).collect();
            ServerError::NotFound(format!(
                "{what}: wall {name:?} has no tile {tile_id:?} (its tiles: {})",
                ids.join(", ")
            ))
        })?;
    let scene = p
        .str("scene")
        .ok_or_else(|| p.bad("parameter scene (the id of the scene to show) is missing".into()))?
        .to_string();
    let after: Option<u64> = p.get("after", "a revision (a whole number)")?;
    let draft: bool = p.get("draft", "true or false")?.unwrap_or(false);
    if draft && after.is_none() {
        return Err(
            p.bad("parameter draft needs after (the revision whose draft the tile shows)".into())
        );
    }
    let hub = app.scenes.get(&what, &scene)?;
    shown.asked(&tile.id);
    // The scene is moving when a newer revision is already waiting, or comes while a draft
    // waits to be refined; a draft is refined once the scene has been quiet for a moment.
    let mut moving = false;
    let mut refine = false;
    if let Some(after) = after {
        let mut changes = hub.changes();
        let deadline = tokio::time::Instant::now() + LONG_POLL;
        moving = hub.snapshot().0 > after;
        let quiet = tokio::time::Instant::now() + REFINE_AFTER;
        while hub.snapshot().0 <= after {
            let until = if draft { quiet } else { deadline };
            match tokio::time::timeout_at(until, changes.recv()).await {
                Err(_) if draft => {
                    refine = true;
                    break;
                }
                Err(_) => {
                    let mut r = StatusCode::NO_CONTENT.into_response();
                    let rev = hub.snapshot().0.to_string();
                    r.headers_mut().insert("x-voltile-rev", header_value(&rev));
                    return Ok(r);
                }
                Ok(Err(tokio::sync::broadcast::error::RecvError::Closed)) => {
                    return Err(ServerError::NotFound(format!(
                        "{what}: scene {scene} was removed"
                    )));
                }
                // A change, or changes missed while lagging: look at the revision again.
                Ok(_) => moving |= draft,
            }
        }
    }
    let (rev, st) = hub.snapshot();
    // A draft whose revision has meanwhile gone is not refined: the newest revision is drawn.
    let refine = refine && after == Some(rev);
    let eyes = tile.mode.eyes().len() as u32;
    let _memory = reserve_image(&app, &what, tile.rect.width, tile.rect.height * eyes).await?;
    let full = voltile_view::best_quality(&st);
    let quality = if refine {
        full
    } else {
        shown.quality_of(rev, &st, moving)
    };
    let refined = quality == full;
    let wall = shown.wall.clone();
    let frames = app.frames.clone();
    let (image, seconds) = app
        .render
        .run(&what, move || {
            let t0 = std::time::Instant::now();
            let (picture, _) = wall.picture(&tile, &frames, &st, quality, None)?;
            let seconds = t0.elapsed().as_secs_f64();
            Ok::<_, voltile_view::ViewError>((
                voltile_view::encode(&picture, FrameFormat::Png)?,
                seconds,
            ))
        })
        .await
        .map_err(view_err(&what))?
        .map_err(view_err(&what))?;
    shown.drawn(rev, quality, seconds);
    let synced = shown
        .ready(&tile_id, present_step(rev, refined), PRESENT_WAIT)
        .await;
    let mut resp = ([(header::CONTENT_TYPE, "image/png")], image).into_response();
    let h = resp.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert("x-voltile-rev", header_value(&rev.to_string()));
    h.insert(
        "x-voltile-refined",
        HeaderValue::from_static(if refined { "true" } else { "false" }),
    );
    h.insert(
        "x-voltile-synced",
        HeaderValue::from_static(if synced { "true" } else { "false" }),
    );
    Ok(resp)
}
