//! Scene-based views for the web viewer and editor: HTTP handlers that read a scene's current
//! state and answer with what a panel shows — a slice image rendered through the scene's
//! transfer function (or a grayscale window/level) at the scene's level and time step, a probe
//! of the 3D view (through the scene's camera and level/lens choice) or of a voxel, and the 2D
//! histogram (value × gradient magnitude) of the dataset or of the scene's lens region with a
//! chosen gradient range. They are plain GETs so that a panel can keep one request in flight
//! and drop stale ones, and they never change the scene.
//!
//! Volumes come from the shared render-volume cache with the renderer's keys, so a probe or a
//! slice right after a frame reads nothing from the store; what is not cached is read as thin
//! slabs (slices) or single voxels (probe values). All work runs on the bounded compute pool.

use crate::app::AppState;
use crate::budget::Reservation;
use crate::error::{ApiResult, ServerError};
use crate::http::openapi::{
    E400, E404_SCENE, E413, E422, E429, NUM, Param, Resp, Route, Schema, U64, UINT3, UINT4, VEC3,
    ok_json,
};
use crate::http::params::Params;
use axum::Json;
use axum::extract::Path;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};
use std::sync::Arc;
use voltile_core::camera::Eye;
use voltile_core::{AnyVolume, Region, Voxel, with_any_volume};
use voltile_protocol::{
    FrameFormat, MAX_VIRTUAL_FRAME_SIDE, SceneState, ServerMessage, ViewSpec, ViewTile,
};
use voltile_render::{
    ProbeSource, Quality, Scene, SliceColor, SlicePlane, View, probe, slice_image,
};
use voltile_view::{FrameLevels, FrameService, SourceDataset, scene_overlays, settings};

const SCENE: Param = Param::path("id", Schema::Str, "scene id (from POST /api/scenes)");
const PIXELS: Schema = Schema::Int { min: 1, max: 4096 };
const COLOR: Param = Param::query(
    "color",
    Schema::Enum(&["tf", "gray"]),
    "tf (the scene's transfer function, the default) or gray (window / level)",
);
const WINDOW: Param = Param::query(
    "window",
    Schema::Positive { max: None },
    "gray: window width in data values, > 0 (default: the transfer function's domain)",
);

/// A 200 with one body of `media`.
const fn image(media: &'static [(&'static str, Option<&'static str>)]) -> Resp {
    Resp::ok("the image", media)
}

/// The answers of a scene view route: `ok`, or one of the errors every such route can give.
const fn scene_view_responses(ok: Resp) -> [Resp; 6] {
    [ok, E400, E404_SCENE, E413, E422, E429]
}

/// The routes of this module, for the OpenAPI document.
pub const ROUTES: &[Route] = &[
    Route::get("/api/scenes/{id}/frame", "One full-quality frame of the scene's 3D view, rendered through the frame service exactly as the viewer's final frame and `voltile render --scene` (the scene's camera, lens, levels, transfer function, clipping, mode, samples per voxel); PNG or JPEG; X-Voltile-Rev, X-Voltile-Level, X-Voltile-Lens-Level, X-Voltile-Render-Ms headers")
        .params(&[
            SCENE,
            Param::query("width", Schema::Int { min: 1, max: MAX_VIRTUAL_FRAME_SIDE as u64, }, "image width in pixels (default 1024); width × height at most max_image_pixels (else 413)"),
            Param::query("height", Schema::Int { min: 1, max: MAX_VIRTUAL_FRAME_SIDE as u64, }, "image height in pixels (default 768)"),
            Param::format(&["png", "jpeg"], "png (default) or jpeg"),
            Param::query("eye", Schema::Enum(&["mono", "left", "right"]), "mono (default), or left or right: one eye of the scene's stereo pair"),
            Param::query("tile", UINT4, "x,y,W,H: the image is the width×height tile at (x, y) of a W×H virtual frame (W, H in 1..=65536, the tile inside it)"),
        ])
        .responds(&scene_view_responses(image(&[("image/png", None), ("image/jpeg", None)]))),
    Route::get("/api/scenes/{id}/slice", "PNG slice image of the scene at its time step and context level (finer lens level where the plane crosses the lens), coloured by the scene's transfer function or a grayscale window/level; X-Voltile-Rev, X-Voltile-Index, X-Voltile-Level, X-Voltile-Lens-Level headers")
        .params(&[
            SCENE,
            Param::query(
                "axis",
                Schema::Enum(&["z", "y", "x", "axial", "coronal", "sagittal"]),
                "z (axial), y (coronal) or x (sagittal)",
            )
            .required(),
            Param::query("index", U64, "level-0 voxel index of the plane along the axis (default: the scene's slice point); outside the volume is 422"),
            COLOR,
            WINDOW,
            Param::query("center", NUM, "gray: window centre in data values (default: the domain's middle)"),
            Param::query("width", PIXELS, "image width in pixels (default: the level's voxels along the image's x)"),
            Param::query("height", PIXELS, "image height in pixels (default: the level's voxels along the image's y)"),
        ])
        .responds(&scene_view_responses(image(&[("image/png", None)]))),
    Route::get("/api/scenes/{id}/oblique", "RGBA PNG of an arbitrary plane through the scene's volume (the viewer's textured cut face): sampled from the context level and, where the plane crosses it, the lens; transparent off the volume; coloured like /slice")
        .params(&[
            SCENE,
            Param::query("center", VEC3, "x,y,z: world point at the image centre").required(),
            Param::query("normal", VEC3, "x,y,z: plane normal").required(),
            Param::query(
                "up",
                VEC3,
                "x,y,z: direction shown upwards, projected into the plane",
            )
            .required(),
            Param::query(
                "extent",
                Schema::Positive { max: None },
                "world units across the image width, > 0",
            )
            .required(),
            Param::query("width", PIXELS, "image width in pixels (default 256)"),
            Param::query("height", PIXELS, "image height in pixels (default: width)"),
            COLOR,
            WINDOW,
            Param::query("level_center", NUM, "gray: window centre"),
        ])
        .responds(&scene_view_responses(image(&[("image/png", None)]))),
    Route::get("/api/scenes/{id}/probe", "Probe the scene: the first point a 3D-view pixel's ray reaches (through the scene's camera, mode, transfer function, clip planes, context and lens levels), or a level-0 voxel; returns voxel and physical coordinates and the original (level-0) data value. Give x, y, width and height, or voxel")
        .params(&[
            SCENE,
            Param::query("x", Schema::Num { min: Some(0.0), max: Some(16384.0), }, "3D view pixel column from the left, 0..=width"),
            Param::query("y", Schema::Num { min: Some(0.0), max: Some(16384.0), }, "3D view pixel row from the top, 0..=height"),
            Param::query("width", Schema::Num { min: Some(1.0), max: Some(16384.0), }, "3D view width in pixels"),
            Param::query("height", Schema::Num { min: Some(1.0), max: Some(16384.0), }, "3D view height in pixels"),
            Param::query("opacity", Schema::Positive { max: Some(1.0) }, "accumulated opacity in (0, 1] that counts as a hit in composite mode (default 0.5)"),
            Param::query("voxel", UINT3, "x,y,z: probe this level-0 voxel instead of a ray; outside the volume is 422"),
        ])
        .responds(&scene_view_responses(ok_json!("Probe", "what the probe found"))),
    Route::get("/api/scenes/{id}/histogram", "2D histogram (value × gradient magnitude) of the scene's dataset or lens region at its time step, over the transfer function's domain and a chosen gradient range, as JSON")
        .params(&[
            SCENE,
            Param::query("source", Schema::Enum(&["dataset", "lens"]), "dataset (default) or lens (422 when the scene has none)"),
            Param::query("bins", Schema::Int { min: 1, max: 4096 }, "value bins (default 256)"),
            Param::query("gbins", Schema::Int { min: 1, max: 4096 }, "gradient bins (default 128)"),
            Param::query("gmin", NUM, "low end of the gradient-magnitude axis (default 0; with gmax)"),
            Param::query("gmax", NUM, "high end of the gradient-magnitude axis, > gmin (default: 0..the largest gradient)"),
            Param::query("level", Schema::Int { min: 0, max: usize::MAX as u64, }, "resolution level (default: the finest that fits the context / lens budget); one the dataset does not have is 422"),
        ])
        .responds(&scene_view_responses(ok_json!("SceneHistogram", "the histogram"))),
];

/// The revision and state of scene `id` now.
fn scene_snapshot(app: &AppState, what: &str, id: &str) -> ApiResult<(u64, Arc<SceneState>)> {
    Ok(app.scenes.get(what, id)?.snapshot())
}

/// The scene's dataset, opened through the frame service (stretched by the scene's
/// exaggeration, as its frames draw it).
fn open(app: &AppState, what: &str, st: &SceneState) -> ApiResult<Arc<dyn SourceDataset>> {
    app.frames
        .open_scene(what, st)
        .map_err(|e| ServerError::from_view(what, e))
}

/// The volumes a frame of `st` shows (cached, loaded once): its levels, time step, context
/// and lens.
type SceneVolumes = (
    FrameLevels,
    u64,
    Arc<voltile_render::RenderVolume>,
    Option<Arc<voltile_render::RenderVolume>>,
);

fn scene_volumes(
    app: &AppState,
    what: &str,
    ds: &dyn SourceDataset,
    st: &SceneState,
) -> ApiResult<SceneVolumes> {
    let t = FrameService::time_step(ds, st);
    let lv = app.frames.levels(ds, st);
    let context = app
        .frames
        .volume(ds, lv.context, t, None)
        .map_err(view_err(what))?;
    let lens = match lv.lens {
        Some((ll, lr)) => Some(
            app.frames
                .volume(ds, ll, t, Some(lr))
                .map_err(view_err(what))?,
        ),
        None => None,
    };
    Ok((lv, t, context, lens))
}

pub(crate) fn view_err(what: &str) -> impl Fn(voltile_view::ViewError) -> ServerError + '_ {
    move |e| ServerError::from_view(what, e)
}

/// The original value of one voxel of a level.
fn voxel_value(
    ds: &dyn SourceDataset,
    what: &str,
    level: usize,
    t: u64,
    v: [u64; 3],
) -> ApiResult<f64> {
    let r = Region::new(v, [v[0] + 1, v[1] + 1, v[2] + 1]);
    let vol: AnyVolume = ds.read(level, t, &r).map_err(view_err(what))?;
    Ok(with_any_volume!(&vol, x => x.data().first().map(|s| s.to_f64()).unwrap_or(f64::NAN)))
}

/// Bytes an image holds per pixel while it is made and encoded: the RGBA frame, its RGB copy
/// and the encoder's buffers (at most about as much again).
const IMAGE_BYTES_PER_PIXEL: u64 = 12;

/// Checks an image of `w`×`h` against `max_image_pixels` and reserves the bytes it will hold in
/// the memory budget (held until the returned reservation is dropped).
pub(crate) async fn reserve_image(
    app: &AppState,
    what: &str,
    w: u32,
    h: u32,
) -> ApiResult<Reservation> {
    let pixels = w as u64 * h as u64;
    if pixels > app.limits.max_image_pixels {
        return Err(ServerError::TooLarge(format!(
            "{what}: image {w}×{h} exceeds max_image_pixels {}",
            app.limits.max_image_pixels
        )));
    }
    app.memory
        .reserve(what, pixels * IMAGE_BYTES_PER_PIXEL)
        .await
}

/// A response header's value from text the server formats itself (numbers, ETags, byte
/// ranges: visible ASCII), "?" should one ever not be one.
pub(crate) fn header_value(s: &str) -> HeaderValue {
    HeaderValue::from_str(s).unwrap_or_else(|_| HeaderValue::from_static("?"))
}

// ---------------------------------------------------------------- cached steps

/// `GET /api/scenes/{id}/cached-steps`: the time steps whose volumes, at the scene's levels,
/// are in memory (the viewer's playback timeline).
pub async fn cached_steps(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let (rev, st) = scene_snapshot(&app, &p.what, &id)?;
    let ds = open(&app, &p.what, &st)?;
    let cached = app.frames.cached_steps(ds.as_ref(), &st);
    Ok(
        Json(json!({"rev": rev, "time_steps": ds.info().time_steps, "cached": cached}))
            .into_response(),
    )
}

// ---------------------------------------------------------------- frame

/// `GET /api/scenes/{id}/frame?width=&height=&format=png|jpeg&eye=&tile=x,y,W,H`: the final
/// frame of the scene's view, on the render pool.
pub async fn frame(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let (rev, st) = scene_snapshot(&app, &p.what, &id)?;
    let width: u32 = p
        .int_in("width", 1..=MAX_VIRTUAL_FRAME_SIDE)?
        .unwrap_or(1024);
    let height: u32 = p
        .int_in("height", 1..=MAX_VIRTUAL_FRAME_SIDE)?
        .unwrap_or(768);
    let format = match p.choice("format", &["png", "jpeg"])? {
        "jpeg" => FrameFormat::Jpeg,
        _ => FrameFormat::Png,
    };
    let eye = match p.choice("eye", &["mono", "left", "right"])? {
        "left" => Some(Eye::Left),
        "right" => Some(Eye::Right),
        _ => None,
    };
    let tile =
        p.list::<u32, 4>("tile", "x,y,W,H in pixels")?
            .map(|[x, y, full_width, full_height]| ViewTile {
                x,
                y,
                full_width,
                full_height,
            });
    let view = ViewSpec {
        width,
        height,
        tile,
        eye,
        stereo: None,
    };
    view.validate().map_err(|e| {
        ServerError::Unprocessable(format!("{}: view {width}×{height}: {e}", p.what))
    })?;
    let _memory = reserve_image(&app, &p.what, width, height).await?;
    let what = p.what.clone();
    let frames = app.frames.clone();
    let r = app
        .render
        .run(&p.what, move || {
            let best = voltile_view::best_quality(&st);
            frames.render(&st, &view, |_| (best, format))
        })
        .await
        .map_err(view_err(&what))?
        .map_err(view_err(&what))?;
    let mime = match format {
        FrameFormat::Png => "image/png",
        FrameFormat::Jpeg => "image/jpeg",
    };
    let mut resp = ([(header::CONTENT_TYPE, mime)], r.image).into_response();
    let h = resp.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert("x-voltile-rev", header_value(&rev.to_string()));
    h.insert(
        "x-voltile-level",
        header_value(&r.context_level.to_string()),
    );
    if let Some(l) = r.lens_level {
        h.insert("x-voltile-lens-level", header_value(&l.to_string()));
    }
    h.insert(
        "x-voltile-render-ms",
        header_value(&format!("{:.1}", r.render_seconds * 1e3)),
    );
    Ok(resp)
}

// ---------------------------------------------------------------- slice

/// `GET /api/scenes/{id}/slice?axis=z&index=&color=tf|gray&window=&center=&width=&height=`
pub async fn slice(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let (rev, st) = scene_snapshot(&app, &p.what, &id)?;
    let axis = match p.str("axis") {
        Some(s) => match s.to_ascii_lowercase().as_str() {
            "x" | "sagittal" => 0,
            "y" | "coronal" => 1,
            "z" | "axial" => 2,
            _ => {
                return Err(p.bad(format!(
                    "parameter axis={s:?} is not x, y or z (sagittal, coronal, axial)"
                )));
            }
        },
        None => return Err(p.bad("parameter axis (x, y or z) is required".into())),
    };
    let d0 = st.dims.to_array();
    let index: u64 = p
        .get("index", "a whole number")?
        .unwrap_or([st.slices.x, st.slices.y, st.slices.z][axis]);
    if index >= d0[axis] {
        return Err(ServerError::Unprocessable(format!(
            "{}: index {index} lies outside the volume {} along {}",
            p.what,
            st.dims,
            ["x", "y", "z"][axis]
        )));
    }
    let color = slice_color(&p, &st, "center")?;
    let width: Option<u32> = p.int_in("width", 1..=4096)?;
    let height: Option<u32> = p.int_in("height", 1..=4096)?;
    // At most the level-0 voxels across the plane when the size is left to the level.
    let (u, v) = in_plane(axis);
    let (wmax, hmax) = (
        width.unwrap_or(d0[u].min(4096) as u32),
        height.unwrap_or(d0[v].min(4096) as u32),
    );
    let _memory = reserve_image(&app, &p.what, wmax, hmax).await?;
    let what = p.what.clone();
    let app2 = app.clone();
    let (png, cl, ll) = app
        .compute
        .run(&p.what, move || {
            render_slice(&app2, &what, &st, axis, index, color, width, height)
        })
        .await??;
    let mut resp = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
    let h = resp.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert("x-voltile-rev", header_value(&rev.to_string()));
    h.insert("x-voltile-index", header_value(&index.to_string()));
    h.insert("x-voltile-level", header_value(&cl.to_string()));
    if let Some(l) = ll {
        h.insert("x-voltile-lens-level", header_value(&l.to_string()));
    }
    Ok(resp)
}

/// The colouring of a slice or oblique image: `color=tf|gray`, and for gray the `window`
/// (default: the transfer function's domain) and its centre (parameter `center_name`, default
/// the domain's middle). Both are checked whichever colouring is asked for.
fn slice_color(p: &Params, st: &SceneState, center_name: &str) -> ApiResult<SliceColor> {
    let [lo, hi] = st.tf.domain;
    let color = p.choice("color", &["tf", "gray"])?;
    let window = p.f64("window")?;
    let center = p.f64(center_name)?;
    if let Some(w) = window
        && w <= 0.0
    {
        return Err(p.bad(format!("parameter window={w} must be positive")));
    }
    Ok(match color {
        "gray" => SliceColor::WindowLevel {
            window: window.unwrap_or(hi - lo),
            level: center.unwrap_or((lo + hi) / 2.0),
        },
        _ => SliceColor::TransferFunction,
    })
}

/// The two in-plane axes of a slice across `axis` (image x, image y), as `slice_image` lays
/// them out: axial x→, y↓; coronal x→, z↑; sagittal y→, z↑.
fn in_plane(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// One voxel thick slab of `region` at `index` (voxels of the region's level) across `axis`.
fn slab(region: Region, axis: usize, index: u64) -> Region {
    let mut r = region;
    r.min[axis] = index;
    r.max[axis] = index + 1;
    r
}

#[allow(clippy::too_many_arguments)]
fn render_slice(
    app: &AppState,
    what: &str,
    st: &SceneState,
    axis: usize,
    index: u64,
    color: SliceColor,
    width: Option<u32>,
    height: Option<u32>,
) -> ApiResult<(Vec<u8>, usize, Option<usize>)> {
    let ds = open(app, what, st)?;
    let ds = ds.as_ref();
    let t = FrameService::time_step(ds, st);
    let lv = app.frames.levels(ds, st);
    let info = ds.info();
    let s0 = st.spacing.to_array();
    // The plane through the level-0 voxel's centre.
    let pos = (index as f64 + 0.5) * s0[axis];
    // The context: the cached whole level if the renderer has it, else a slab.
    let cdims = info.levels[lv.context].dims;
    let context = match app.frames.cached(ds, lv.context, t, None) {
        Some(v) => v,
        None => {
            let il = (index >> lv.context).min(cdims.to_array()[axis].saturating_sub(1));
            let r = slab(cdims.full_region(), axis, il);
            Arc::new(
                app.frames
                    .read_volume(ds, lv.context, t, &r)
                    .map_err(view_err(what))?,
            )
        }
    };
    // The lens, where the plane crosses it.
    let mut lens_level = None;
    let lens = match (st.lens, lv.lens) {
        (Some(r0), Some((ll, lr))) if index >= r0.min[axis] && index < r0.max[axis] => {
            lens_level = Some(ll);
            Some(match app.frames.cached(ds, ll, t, Some(lr)) {
                Some(v) => v,
                None => {
                    let il = (index >> ll).clamp(lr.min[axis], lr.max[axis] - 1);
                    let r = slab(lr, axis, il);
                    Arc::new(
                        app.frames
                            .read_volume(ds, ll, t, &r)
                            .map_err(view_err(what))?,
                    )
                }
            })
        }
        _ => None,
    };
    let (u, v) = in_plane(axis);
    let cd = cdims.to_array();
    let w = width.unwrap_or(cd[u] as u32).clamp(1, 4096);
    let h = height.unwrap_or(cd[v] as u32).clamp(1, 4096);
    if w as u64 * h as u64 > app.limits.max_image_pixels {
        return Err(ServerError::TooLarge(format!(
            "{what}: slice image {w}×{h} exceeds max_image_pixels {}",
            app.limits.max_image_pixels
        )));
    }
    let plane = match axis {
        0 => SlicePlane::Sagittal { x: pos },
        1 => SlicePlane::Coronal { y: pos },
        _ => SlicePlane::Axial { z: pos },
    };
    let scene = Scene {
        context: &context,
        lens: lens.as_deref(),
        settings: settings(st, Quality::default(), scene_overlays(lens.is_some())),
    };
    let frame = slice_image(&scene, &plane, color, w, h)
        .map_err(|e| ServerError::Unprocessable(format!("{what}: {e}")))?;
    let png = voltile_view::encode(&frame, FrameFormat::Png).map_err(view_err(what))?;
    Ok((png, lv.context, lens_level))
}

// ---------------------------------------------------------------- oblique planes

fn vec3(p: &Params, name: &str) -> ApiResult<[f64; 3]> {
    let expected = "x,y,z (three finite numbers)";
    match p.list::<f64, 3>(name, expected)? {
        Some(v) if v.iter().all(|x| x.is_finite()) => Ok(v),
        Some(_) => Err(p.bad(format!(
            "parameter {name}={:?} is not {expected}",
            p.str(name).unwrap_or_default()
        ))),
        None => Err(p.bad(format!("parameter {name}=x,y,z is required"))),
    }
}

/// `GET /api/scenes/{id}/oblique?center=&normal=&up=&extent=&width=&height=&color=`
pub async fn oblique(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let (rev, st) = scene_snapshot(&app, &p.what, &id)?;
    let center = vec3(&p, "center")?;
    let normal = vec3(&p, "normal")?;
    let up = vec3(&p, "up")?;
    let extent = p
        .f64("extent")?
        .ok_or_else(|| p.bad("parameter extent (world units) is required".into()))?;
    if extent <= 0.0 {
        return Err(p.bad(format!("extent {extent} must be positive")));
    }
    let width: u32 = p.get("width", "a whole number of pixels")?.unwrap_or(256);
    let height: u32 = p
        .get("height", "a whole number of pixels")?
        .unwrap_or(width);
    if width == 0 || height == 0 || width > 4096 || height > 4096 {
        return Err(p.bad(format!(
            "image {width}×{height} must be 1..=4096 pixels per side"
        )));
    }
    let _memory = reserve_image(&app, &p.what, width, height).await?;
    let color = slice_color(&p, &st, "level_center")?;
    let plane = SlicePlane::Oblique {
        center,
        normal,
        up,
        width: extent,
    };
    let what = p.what.clone();
    let app2 = app.clone();
    let png = app
        .compute
        .run(&p.what, move || -> ApiResult<Vec<u8>> {
            let ds = open(&app2, &what, &st)?;
            let (_, _, context, lens) = scene_volumes(&app2, &what, ds.as_ref(), &st)?;
            let scene = Scene {
                context: &context,
                lens: lens.as_deref(),
                settings: settings(&st, Quality::default(), scene_overlays(lens.is_some())),
            };
            // A zero normal, or an up along it: no plane to show.
            let mut frame = slice_image(&scene, &plane, color, width, height)
                .map_err(|e| ServerError::Unprocessable(format!("{what}: {e}")))?;
            clip_out(&mut frame, &st, center, normal, up, extent);
            voltile_formats::image::encode_png(
                frame.width,
                frame.height,
                voltile_formats::image::PixelFormat::Rgba8,
                &frame.pixels,
            )
            .map_err(|e| ServerError::Internal(format!("{what}: PNG encoder: {e}")))
        })
        .await??;
    let mut resp = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
    let h = resp.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert("x-voltile-rev", header_value(&rev.to_string()));
    Ok(resp)
}

/// Makes the pixels of an oblique image transparent where the scene's clip planes remove the
/// volume (points on a plane itself are kept), so that a cut face shows only what remains.
fn clip_out(
    frame: &mut voltile_render::Frame,
    st: &SceneState,
    center: [f64; 3],
    normal: [f64; 3],
    up: [f64; 3],
    extent: f64,
) {
    use voltile_core::camera::{add, cross, dot, normalize, scale, sub};
    if st.clip_planes.is_empty() {
        return;
    }
    let (Some(n), w, h) = (
        normalize(normal),
        frame.width as usize,
        frame.height as usize,
    ) else {
        return;
    };
    let Some(right) = normalize(cross(up, n)) else {
        return;
    };
    let upv = cross(n, right);
    let px = extent / w as f64;
    let (du, dv) = (scale(right, px), scale(upv, -px));
    let corner = add(
        add(center, scale(du, -(w as f64) / 2.0)),
        scale(dv, -(h as f64) / 2.0),
    );
    let eps = 1e-6 * extent.max(1e-300);
    let planes: Vec<([f64; 3], [f64; 3])> = st
        .clip_planes
        .iter()
        .filter_map(|p| normalize(p.normal).map(|n| (p.point, n)))
        .collect();
    for (y, row) in frame.pixels.chunks_exact_mut(w * 4).enumerate() {
        for (x, px) in row.chunks_exact_mut(4).enumerate() {
            let p = add(
                add(corner, scale(du, x as f64 + 0.5)),
                scale(dv, y as f64 + 0.5),
            );
            if planes.iter().any(|(q, m)| dot(sub(p, *q), *m) < -eps) {
                px.copy_from_slice(&[0, 0, 0, 0]);
            }
        }
    }
}

// ---------------------------------------------------------------- probe

/// `GET /api/scenes/{id}/probe?x=&y=&width=&height=[&opacity=]` or `?voxel=x,y,z`
pub async fn probe_scene(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let (rev, st) = scene_snapshot(&app, &p.what, &id)?;
    let what = p.what.clone();
    let d0 = st.dims.to_array();
    // Every parameter is checked against its bounds, whichever kind of probe it is.
    let within = |n: &str, lo: f64, hi: f64| -> ApiResult<Option<f64>> {
        match p.f64(n)? {
            Some(v) if !(lo..=hi).contains(&v) => {
                Err(p.bad(format!("parameter {n}={v} is outside {lo}..={hi}")))
            }
            v => Ok(v),
        }
    };
    let (x, y) = (within("x", 0.0, 16384.0)?, within("y", 0.0, 16384.0)?);
    let (w, h) = (
        within("width", 1.0, 16384.0)?,
        within("height", 1.0, 16384.0)?,
    );
    let opacity = within("opacity", 0.0, 1.0)?;
    if opacity == Some(0.0) {
        return Err(p.bad("parameter opacity must be in (0, 1]".into()));
    }
    let request = if let Some(v) = p.list::<u64, 3>("voxel", "x,y,z (three whole numbers)")? {
        if (0..3).any(|a| v[a] >= d0[a]) {
            return Err(ServerError::Unprocessable(format!(
                "{what}: voxel ({}, {}, {}) lies outside the volume {}",
                v[0], v[1], v[2], st.dims
            )));
        }
        ProbeRequest::Voxel(v)
    } else {
        let (Some(x), Some(y), Some(w), Some(h)) = (x, y, w, h) else {
            return Err(ServerError::Unprocessable(format!(
                "{what}: parameters x, y, width and height are required (or give voxel=x,y,z)"
            )));
        };
        if !(x <= w && y <= h) {
            return Err(ServerError::Unprocessable(format!(
                "{what}: pixel ({x}, {y}) lies outside the {w}×{h} view"
            )));
        }
        ProbeRequest::Pixel {
            x,
            y,
            width: w as u32,
            height: h as u32,
            opacity: opacity.unwrap_or(0.5) as f32,
        }
    };
    let app2 = app.clone();
    let mut out = app
        .compute
        .run(&p.what, move || run_probe(&app2, &what, &st, request))
        .await??;
    out["rev"] = json!(rev);
    Ok(Json(out).into_response())
}

#[derive(Debug, Clone, Copy)]
enum ProbeRequest {
    Pixel {
        x: f64,
        y: f64,
        width: u32,
        height: u32,
        opacity: f32,
    },
    Voxel([u64; 3]),
}

fn run_probe(app: &AppState, what: &str, st: &SceneState, req: ProbeRequest) -> ApiResult<Value> {
    let ds = open(app, what, st)?;
    let ds = ds.as_ref();
    let t = FrameService::time_step(ds, st);
    let s0 = st.spacing.to_array();
    let d0 = st.dims.to_array();
    let base = json!({"dataset": st.dataset, "t": t});
    let (voxel, world, extra) = match req {
        ProbeRequest::Voxel(v) => {
            let world: [f64; 3] = std::array::from_fn(|a| (v[a] as f64 + 0.5) * s0[a]);
            (v, world, json!({"source": "voxel", "level": 0}))
        }
        ProbeRequest::Pixel {
            x,
            y,
            width,
            height,
            opacity,
        } => {
            let (lv, _, context, lens) = scene_volumes(app, what, ds, st)?;
            let scene = Scene {
                context: &context,
                lens: lens.as_deref(),
                settings: settings(st, Quality::default(), scene_overlays(lens.is_some())),
            };
            let view = View::new(st.camera, width, height);
            let hit = probe(&scene, &view, x, y, opacity)
                .map_err(|e| ServerError::Unprocessable(format!("{what}: {e}")))?;
            let Some(hit) = hit else {
                let mut b = base;
                b["hit"] = json!(false);
                return Ok(b);
            };
            let (level, vol) = match (hit.source, lv.lens) {
                (ProbeSource::Lens, Some((ll, _))) => (ll, lens.as_deref().unwrap_or(&context)),
                _ => (lv.context, &*context),
            };
            let (level_value, level_voxel) = vol.value_at_world(hit.world);
            let r0 = vol.placement().origin;
            let sl = vol.placement().spacing.to_array();
            let level_index: [u64; 3] =
                std::array::from_fn(|a| level_voxel[a] + (r0[a] / sl[a]).round() as u64);
            let v: [u64; 3] = std::array::from_fn(|a| {
                ((hit.world[a] / s0[a]).floor().max(0.0) as u64).min(d0[a].saturating_sub(1))
            });
            let source = match hit.source {
                ProbeSource::Lens => "lens",
                ProbeSource::Context => "context",
            };
            (
                v,
                hit.world,
                json!({"source": source, "level": level, "level_voxel": level_index,
                       "level_value": level_value, "distance": hit.t}),
            )
        }
    };
    let value = voxel_value(ds, what, 0, t, voxel)?;
    let mut b = base;
    b["hit"] = json!(true);
    b["voxel"] = json!(voxel);
    // The dataset's own world position (index × spacing), not the scene's stretched one.
    let world: [f64; 3] = std::array::from_fn(|a| world[a] / st.exaggeration[a]);
    b["world"] = json!(world);
    b["value"] = json!(value);
    if let (Value::Object(m), Value::Object(e)) = (&mut b, extra) {
        m.extend(e);
    }
    Ok(b)
}

// ---------------------------------------------------------------- histogram

/// The 2D histogram of a region of the scene's dataset at its time step, through the one
/// 2D-histogram path (`voltile_ops::histogram_2d`, streamed within a reserved share of the
/// memory budget): `region0` in level-0 voxels, at `level` or else the finest level at which it
/// holds at most `budget_voxels`, over the transfer function's domain. Returns the selection
/// and the histogram.
#[allow(clippy::too_many_arguments)]
async fn scene_histogram(
    app: &AppState,
    what: &str,
    st: &SceneState,
    region0: Region,
    level: Option<usize>,
    budget_voxels: u64,
    bins: (usize, usize),
    grad_range: Option<(f64, f64)>,
) -> ApiResult<(voltile_ops::Selection, voltile_process::Histogram2d)> {
    let ds = app
        .store
        .dataset(&st.dataset)
        .map_err(|e| ServerError::from_store(what, e))?;
    let info = ds.info();
    let nlev = info.levels.len();
    if let Some(l) = level
        && l >= nlev
    {
        return Err(ServerError::Unprocessable(format!(
            "{what}: level {l} does not exist (dataset {:?} has {nlev} levels)",
            st.dataset
        )));
    }
    let level = level.unwrap_or_else(|| region0.finest_level_within(nlev, budget_voxels));
    let region = region0
        .at_coarser_level(level as u32)
        .intersect(&info.levels[level].dims.full_region());
    if region.voxels() > app.limits.max_region_voxels {
        return Err(ServerError::TooLarge(format!(
            "{what}: region {region} at level {level} has more than max_region_voxels {}",
            app.limits.max_region_voxels
        )));
    }
    let t = st.t.min(info.time_steps.saturating_sub(1));
    let sel = voltile_ops::Selection { level, t, region };
    let [lo, hi] = st.tf.domain;
    let opts = voltile_process::Hist2dOptions {
        value_bins: bins.0,
        grad_bins: bins.1,
        value_range: (hi > lo).then_some((lo, hi)),
        grad_range,
        spacing: info.levels[level].spacing,
    };
    let (reserved, limit) = crate::http::datasets::reserve_for(app, what, &ds, &sel, 1).await?;
    let w = what.to_string();
    let h = crate::http::datasets::compute(app, what, reserved, move || {
        voltile_ops::histogram_2d(&ds, &sel, &opts, limit).map_err(|e| ServerError::from_ops(&w, e))
    })
    .await?;
    Ok((sel, h))
}

/// The `lens-histogram` message of the transfer-function editor when the scene's histogram
/// follows the lens: the lens region at the finest level within the lens budget, default bins.
pub async fn lens_histogram_message(
    app: &AppState,
    st: &SceneState,
    lens: Region,
    rev: u64,
) -> ApiResult<String> {
    let (_, h) = scene_histogram(
        app,
        "lens histogram",
        st,
        lens,
        None,
        app.limits.lens_voxels,
        voltile_ops::HIST2D_DEFAULT_BINS,
        None,
    )
    .await?;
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

/// `GET /api/scenes/{id}/histogram?source=dataset|lens&bins=&gbins=&gmin=&gmax=&level=`
pub async fn histogram(app: AppState, Path(id): Path<String>, p: Params) -> ApiResult<Response> {
    let (rev, st) = scene_snapshot(&app, &p.what, &id)?;
    let source = p.choice("source", &["dataset", "lens"])?;
    let (dv, dg) = voltile_ops::HIST2D_DEFAULT_BINS;
    let bins = p.usize_in("bins", dv, 1..=4096)?;
    let gbins = p.usize_in("gbins", dg, 1..=4096)?;
    let grad_range = match (p.f64("gmin")?, p.f64("gmax")?) {
        (None, None) => None,
        (a, Some(b)) if b > a.unwrap_or(0.0) => Some((a.unwrap_or(0.0), b)),
        _ => {
            return Err(ServerError::Unprocessable(format!(
                "{}: gmax must be given (with an optional gmin) and be larger than gmin",
                p.what
            )));
        }
    };
    let level: Option<usize> = p.get("level", "a whole number")?;
    let (region0, budget) = if source == "lens" {
        let lens = st.lens.ok_or_else(|| {
            ServerError::Unprocessable(format!("{}: the scene has no lens", p.what))
        })?;
        (lens, app.limits.lens_voxels)
    } else {
        (st.dims.full_region(), app.limits.context_voxels)
    };
    let (sel, h) = scene_histogram(
        &app,
        &p.what,
        &st,
        region0,
        level,
        budget,
        (bins, gbins),
        grad_range,
    )
    .await?;
    let mut v = serde_json::to_value(&h).map_err(|e| ServerError::Internal(e.to_string()))?;
    if let Value::Object(o) = &mut v {
        o.insert("kind".into(), json!("2d"));
        o.insert("rev".into(), json!(rev));
        o.insert(
            "selection".into(),
            json!({"dataset": st.dataset, "source": source, "level": sel.level, "t": sel.t,
                   "region": sel.region.to_string(), "lens": st.lens.map(|r| r.to_string())}),
        );
        o.insert("total".into(), json!(h.total()));
    }
    Ok(Json(v).into_response())
}
