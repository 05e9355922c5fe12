//! Frames for scene views: loading a context level and a lens region as render volumes through
//! the store adapter `voltile_ops::StoreSource` (cached; a moved lens reuses the voxels it
//! shares with the previous one and reads only the rest), predictive prefetching of the next
//! lens positions — cooperative: in chunk-sized steps that wait while any frame loads or
//! renders ([`crate::state::FrameGate`]), so it never slows a frame — the mapping from
//! [`SceneState`] to the renderer's settings, and JPEG / PNG encoding, each stage timed.

use crate::error::ServerError;
use crate::state::{AppState, VolumeKey};
use std::sync::Arc;
use std::time::Instant;
use voltile_core::Region;
use voltile_ops::StoreSource;
use voltile_protocol::{FrameFormat, LevelChoice, RenderMode, SceneState, StageTimings};
use voltile_render::{
    Axis, ClipPlane, Overlays, Quality, RenderSettings, RenderVolume, Scene, Shading, View,
};
use voltile_store::Dataset;

/// A rendered, encoded frame with what it took.
#[derive(Debug)]
pub struct Rendered {
    pub image: Vec<u8>,
    pub pixels: Option<voltile_render::Frame>,
    pub format: FrameFormat,
    pub quality: Quality,
    pub context_level: usize,
    pub lens_level: Option<usize>,
    pub timings: StageTimings,
    pub render_seconds: f64,
    /// The lens region when it was loaded anew (for a following histogram).
    pub lens_volume: Option<(Region, Arc<RenderVolume>)>,
}

/// The cache generation of a dataset (a re-import under the same name differs).
fn generation(ds: &Dataset) -> String {
    let i = ds.info();
    format!("{}|{}|{}", i.created, i.size_on_disk_bytes, i.source)
}

/// The volume-cache key of one level (or a region of it, `None`: the whole level) of a time
/// step: the one key every user of [`AppState::volumes`] builds (frames, prefetches, the scene
/// views' slices and probes).
pub(crate) fn volume_key(ds: &Dataset, level: usize, t: u64, region: Option<Region>) -> VolumeKey {
    VolumeKey {
        dataset: ds.name().to_string(),
        generation: generation(ds),
        level,
        t,
        region,
    }
}

/// Loads (or takes from the cache) one level, or a region of it, as a render volume, through
/// the one store→renderer adapter ([`StoreSource`]). A region not cached is assembled from the
/// cached region of the same level that overlaps it most (the lens before a move): the shared
/// voxels are copied from it and only the rest is read from the store. A volume another thread
/// is loading (a prefetch, another view's frame) is waited for, not read twice; the wait counts
/// as read time. A frame (`frame`) holds the frame gate while it loads itself, not while it
/// waits, so a prefetch it waits for goes on.
fn load(
    app: &AppState,
    ds: &Dataset,
    level: usize,
    t: u64,
    region: Option<Region>,
    timings: &mut StageTimings,
    frame: bool,
) -> Result<(Arc<RenderVolume>, bool), ServerError> {
    let key = volume_key(ds, level, t, region);
    if let Some(v) = app.volumes.get(&key) {
        return Ok((v, false));
    }
    let t_all = Instant::now();
    let mut own = 0.0;
    let res = app.volumes.get_or_load(&key, || {
        let _busy = frame.then(|| app.frames.enter());
        let info = ds.info();
        let li = info.level(level).ok_or_else(|| {
            ServerError::Unprocessable(format!("dataset {:?} has no level {level}", ds.name()))
        })?;
        let r = region.unwrap_or_else(|| li.dims.full_region());
        let src = StoreSource::new(ds.clone(), t);
        let t0 = Instant::now();
        let vol = match region.and_then(|_| app.volumes.best_overlap(&key)) {
            Some((old, prev)) => src
                .read_reusing(level, &r, &old, &prev)
                .map_err(|e| ServerError::from_ops("render", e))?,
            None => ds
                .read_region(level, t, &r)
                .map_err(|e| ServerError::from_store("render", e))?,
        };
        timings.read_ms += t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let rv = RenderVolume::new(vol, src.placement(level, &r))
            .map_err(|e| ServerError::Unprocessable(format!("render volume: {e}")))?;
        timings.transfer_ms += t1.elapsed().as_secs_f64() * 1e3;
        own = t0.elapsed().as_secs_f64() * 1e3;
        Ok(Arc::new(rv))
    });
    // Time spent waiting for another loader (before this call loaded it, or instead).
    timings.read_ms += (t_all.elapsed().as_secs_f64() * 1e3 - own).max(0.0);
    res
}

/// Finest level whose whole extent fits `budget` voxels.
fn auto_context_level(ds: &Dataset, budget: u64) -> usize {
    let lv = &ds.info().levels;
    (0..lv.len())
        .find(|&l| lv[l].dims.voxels() <= budget)
        .unwrap_or(lv.len().saturating_sub(1))
}

fn pick(choice: LevelChoice, auto: usize, levels: usize) -> usize {
    match choice {
        LevelChoice::Auto => auto,
        LevelChoice::Fixed(l) => l.min(levels.saturating_sub(1)),
    }
}

/// The renderer's settings for a scene state at a quality.
pub fn settings(state: &SceneState, quality: Quality, has_lens: bool) -> RenderSettings {
    let mut s = RenderSettings::new(state.tf.clone());
    s.mode = match state.mode {
        RenderMode::Composite => voltile_render::RenderMode::Composite,
        RenderMode::Mip => voltile_render::RenderMode::Mip,
        RenderMode::Isosurface { value } => voltile_render::RenderMode::Isosurface { value },
    };
    s.shading = if state.shading {
        Shading::on()
    } else {
        Shading::default()
    };
    s.clip_planes = state
        .clip_planes
        .iter()
        .map(|p| ClipPlane {
            point: p.point,
            normal: p.normal,
        })
        .collect();
    // "Cut face shows data": 0 is off (the renderer's `None` keeps its empty-space skipping).
    s.cut_face_opacity = (state.cut_face_opacity > 0.0).then_some(state.cut_face_opacity);
    if state.slices.show_in_3d {
        let sp = state.spacing.to_array();
        let p = [state.slices.x, state.slices.y, state.slices.z];
        s.slices_in_view = [Axis::X, Axis::Y, Axis::Z]
            .iter()
            .enumerate()
            .map(|(a, &ax)| (ax, (p[a] as f64 + 0.5) * sp[a]))
            .collect();
    }
    s.quality = quality;
    s.overlays = Overlays {
        bounding_box: true,
        lens_box: has_lens,
        axes: false,
    };
    s
}

/// The level and the region (in that level's voxels) at which a lens of `lens` (level-0
/// voxels) is shown over context level `cl`; `None` when it is not finer than the context.
pub(crate) fn lens_target(
    app: &AppState,
    ds: &Dataset,
    state: &SceneState,
    lens: Region,
    cl: usize,
) -> Option<(usize, Region)> {
    let nlev = ds.info().levels.len();
    let auto = (0..nlev)
        .find(|&l| lens.at_coarser_level(l as u32).voxels() <= app.limits.lens_voxels)
        .unwrap_or(nlev.saturating_sub(1));
    let ll = pick(state.lens_level, auto, nlev);
    if ll >= cl {
        return None;
    }
    let lr = lens
        .at_coarser_level(ll as u32)
        .intersect(&ds.info().levels[ll].dims.full_region());
    (!lr.is_empty()).then_some((ll, lr))
}

/// The context level a frame of `state` shows (the scene's choice, or the finest level whose
/// whole extent fits the context budget).
pub(crate) fn context_level(app: &AppState, ds: &Dataset, state: &SceneState) -> usize {
    pick(
        state.context_level,
        auto_context_level(ds, app.limits.context_voxels),
        ds.info().levels.len(),
    )
}

/// Renders one frame of `state` at `width`×`height`, encoded as `format`. The quality is chosen
/// by `quality` once the volumes are loaded, from what loading them took (so a roam frame can
/// spend on rendering what reading did not). Blocking: call it on the render pool.
pub fn render_frame(
    app: &AppState,
    state: &SceneState,
    width: u32,
    height: u32,
    quality: impl FnOnce(&StageTimings) -> Quality,
    format: FrameFormat,
) -> Result<Rendered, ServerError> {
    render_frame_as(app, state, width, height, |t| (quality(t), format))
}

/// [`render_frame`] with the encoding chosen together with the quality (a roam frame that
/// reaches full quality goes out as the lossless final frame at once). While it loads its
/// volumes itself and while it renders, the frame holds the frame gate
/// ([`crate::state::FrameGate`]), so that background prefetches pause.
pub fn render_frame_as(
    app: &AppState,
    state: &SceneState,
    width: u32,
    height: u32,
    choose: impl FnOnce(&StageTimings) -> (Quality, FrameFormat),
) -> Result<Rendered, ServerError> {
    let mut timings = StageTimings::default();
    let ds = app
        .store
        .dataset(&state.dataset)
        .map_err(|e| ServerError::from_store("render", e))?;
    let t = state.t.min(ds.info().time_steps.saturating_sub(1));
    let cl = context_level(app, &ds, state);
    let (context, _) = load(app, &ds, cl, t, None, &mut timings, true)?;
    let mut lens_level = None;
    let mut lens_volume = None;
    let lens = match state
        .lens
        .and_then(|r| lens_target(app, &ds, state, r, cl).map(|x| (r, x)))
    {
        Some((r, (ll, lr))) => {
            let (v, fresh) = load(app, &ds, ll, t, Some(lr), &mut timings, true)?;
            lens_level = Some(ll);
            if fresh {
                lens_volume = Some((r, v.clone()));
            }
            Some(v)
        }
        None => None,
    };
    let (quality, format) = choose(&timings);
    let scene = Scene {
        context: &context,
        lens: lens.as_deref(),
        settings: settings(state, quality, lens.is_some()),
    };
    let view = View::new(state.camera, width, height);
    let busy = app.frames.enter();
    let t2 = Instant::now();
    let frame = voltile_render::render(&scene, &view)
        .map_err(|e| ServerError::Unprocessable(format!("render: {e}")))?;
    let render_seconds = t2.elapsed().as_secs_f64();
    timings.render_ms = render_seconds * 1e3;
    // Encoding runs on one core: a prefetch may use the other one meanwhile.
    drop(busy);
    let t3 = Instant::now();
    let image = encode(&frame, format)?;
    timings.encode_ms = t3.elapsed().as_secs_f64() * 1e3;
    Ok(Rendered {
        image,
        pixels: Some(frame),
        format,
        quality,
        context_level: cl,
        lens_level,
        timings,
        render_seconds,
        lens_volume,
    })
}

/// The lens positions `state.lens` moved by each of `deltas` (level-0 voxels, clamped to the
/// volume like `move-lens`), without the unmoved ones.
fn shifted_lenses(state: &SceneState, dims: [u64; 3], deltas: &[[i64; 3]]) -> Vec<Region> {
    let Some(cur) = state.lens else {
        return Vec::new();
    };
    deltas
        .iter()
        .map(|d| {
            let mut n = cur;
            for a in 0..3 {
                let size = cur.max[a] - cur.min[a];
                let lo =
                    (cur.min[a] as i128 + d[a] as i128).clamp(0, (dims[a] - size) as i128) as u64;
                n.min[a] = lo;
                n.max[a] = lo + size;
            }
            n
        })
        .filter(|n| *n != cur)
        .collect()
}

/// Builds and caches the render volumes of the lens at each of `positions` (level-0 voxels)
/// that is neither cached nor being loaded, each with its macro cells classified for the
/// scene's transfer function (a tiny frame with the scene's settings makes the renderer do it,
/// as a full frame would otherwise do first). Cooperative: every step (a chunk-thick z-slab
/// read, building the render volume, classifying it) first waits until no frame is loading or
/// rendering ([`crate::state::FrameGate`]), so a prefetch never competes with a frame for the
/// cores; it resumes between frames. A position is skipped or given up once `wanted(lens)` is
/// false (the view asked for something else). It is read privately — a frame that needs it
/// meanwhile loads it itself and the prefetch drops it — and then built registered as loading:
/// a frame that needs it during that last step waits for it (not counting as in progress, so
/// the step is not held up).
fn prefetch_positions(
    app: &AppState,
    state: &SceneState,
    positions: impl Fn(&Dataset) -> Vec<Region>,
    wanted: &dyn Fn(&Region) -> bool,
) -> Result<usize, ServerError> {
    let ds = app
        .store
        .dataset(&state.dataset)
        .map_err(|e| ServerError::from_store("lens prefetch", e))?;
    let t = state.t.min(ds.info().time_steps.saturating_sub(1));
    let cl = context_level(app, &ds, state);
    let mut built = 0;
    for lens in positions(&ds) {
        if !wanted(&lens) {
            continue;
        }
        let Some((ll, lr)) = lens_target(app, &ds, state, lens, cl) else {
            continue;
        };
        let key = volume_key(&ds, ll, t, Some(lr));
        if app.volumes.has_or_loading(&key) {
            continue;
        }
        let t0 = Instant::now();
        let step = || app.frames.wait_idle(&|| !wanted(&lens));
        // Read privately: a frame that needs this position meanwhile loads it itself (in
        // parallel, faster than waiting for the rest of a background read) and the prefetch
        // gives it up.
        let mine = || step() && !app.volumes.has_or_loading(&key);
        let Some(vol) = read_lens_cooperatively(&ds, ll, t, lr, &key, app, &mine)? else {
            tracing::trace!(region = %lr, "lens prefetch given up while reading");
            continue;
        };
        if !mine() {
            continue;
        }
        // Build registered as loading: a frame that needs it now waits for the short rest.
        let res = app.volumes.get_or_load(&key, || {
            let src = StoreSource::new(ds.clone(), t);
            RenderVolume::new(vol, src.placement(ll, &lr))
                .map(Arc::new)
                .map_err(|e| ServerError::Unprocessable(format!("lens prefetch: {e}")))
        });
        let lens_vol = match res? {
            (v, true) => v,
            (_, false) => continue,
        };
        built += 1;
        // Classify it for the scene's transfer function (a frame would do it first otherwise).
        if !step() {
            continue;
        }
        let mut scratch = StageTimings::default();
        let (context, _) = load(app, &ds, cl, t, None, &mut scratch, false)?;
        let scene = Scene {
            context: &context,
            lens: Some(&lens_vol),
            settings: settings(state, Quality::default(), true),
        };
        voltile_render::render(&scene, &View::new(state.camera, 8, 8))
            .map_err(|e| ServerError::Unprocessable(format!("lens prefetch: {e}")))?;
        tracing::trace!(region = %lr, ms = t0.elapsed().as_secs_f64() * 1e3, "lens prefetched");
    }
    Ok(built)
}

/// Reads region `lr` of level `ll` in z-slabs one chunk thick (the voxels it shares with the
/// cached region that overlaps it most are copied from there, the rest read from the store),
/// calling `step()` before each slab; `None` once `step()` says stop.
fn read_lens_cooperatively(
    ds: &Dataset,
    ll: usize,
    t: u64,
    lr: Region,
    key: &VolumeKey,
    app: &AppState,
    step: &dyn Fn() -> bool,
) -> Result<Option<voltile_core::AnyVolume>, ServerError> {
    use voltile_core::{AnyVolume, Volume, with_voxel_type};
    let src = StoreSource::new(ds.clone(), t);
    let prev = app.volumes.best_overlap(key);
    let thick = ds.info().chunk[2].max(1);
    let ty = ds.info().voxel_type;
    let err = |e: String| ServerError::Internal(format!("lens prefetch of {lr}: {e}"));
    with_voxel_type!(ty, T => {
        let mut data: Vec<T> = Vec::with_capacity(lr.voxels() as usize);
        let mut z = lr.min[2];
        while z < lr.max[2] {
            if !step() {
                return Ok(None);
            }
            // Slab ends on chunk boundaries (absolute z), so no chunk is decoded twice.
            let z1 = ((z / thick + 1) * thick).min(lr.max[2]);
            let mut slab = lr;
            slab.min[2] = z;
            slab.max[2] = z1;
            let part: AnyVolume = match &prev {
                Some((old, pv)) => src
                    .read_reusing(ll, &slab, old, pv)
                    .map_err(|e| ServerError::from_ops("lens prefetch", e))?,
                None => ds
                    .read_region(ll, t, &slab)
                    .map_err(|e| ServerError::from_store("lens prefetch", e))?,
            };
            let typed = part
                .downcast_ref::<T>()
                .ok_or_else(|| err(format!("slab {slab} came back as {}", part.voxel_type())))?;
            data.extend_from_slice(typed.data());
            z = z1;
        }
        let v = Volume::from_vec(lr.dims(), data).map_err(|e| err(e.to_string()))?;
        Ok(Some(AnyVolume::from(v)))
    })
}

/// Optistore-style predictive fetching after the lens moved by `delta` (level-0 voxels) to
/// `state.lens`: the next position in the same direction, built and cached so that a repeated
/// key press finds it ready, while `wanted(position)`. Blocking: run it on the prefetch pool.
/// Returns the volumes built.
pub fn prefetch_next_lens(
    app: &AppState,
    state: &SceneState,
    delta: [i64; 3],
    wanted: &dyn Fn(&Region) -> bool,
) -> Result<usize, ServerError> {
    prefetch_positions(
        app,
        state,
        |ds| shifted_lenses(state, ds.info().dims.to_array(), &[delta]),
        wanted,
    )
}

/// After the lens arrived at `state.lens` and its final frame is out: the six neighbouring
/// positions one step away along each axis (the step of the last move, or a quarter of the
/// lens, which is what the viewer's arrow keys send), built and cached like
/// [`prefetch_next_lens`], so that a press in a new direction is served from memory too; each
/// while `wanted(position)`. Blocking: run it on the prefetch pool.
pub fn prefetch_neighbour_lenses(
    app: &AppState,
    state: &SceneState,
    delta: Option<[i64; 3]>,
    wanted: &dyn Fn(&Region) -> bool,
) -> Result<usize, ServerError> {
    let Some(cur) = state.lens else {
        return Ok(0);
    };
    let moved = delta.map_or(0, |d| d.iter().map(|v| v.unsigned_abs()).max().unwrap_or(0));
    let step = |a: usize| {
        if moved > 0 {
            moved as i64
        } else {
            ((cur.max[a] - cur.min[a]) / 4).max(1) as i64
        }
    };
    // The reverse of the last move first (it is cached already: the previous position), then
    // the other axes.
    let mut deltas = Vec::new();
    for a in 0..3 {
        for sign in [1i64, -1] {
            let mut d = [0i64; 3];
            d[a] = sign * step(a);
            deltas.push(d);
        }
    }
    if let Some(dl) = delta {
        deltas.retain(|d| *d != dl);
    }
    prefetch_positions(
        app,
        state,
        |ds| shifted_lenses(state, ds.info().dims.to_array(), &deltas),
        wanted,
    )
}

/// Encodes an RGBA frame (alpha dropped) as JPEG (quality 80) or PNG.
pub fn encode(frame: &voltile_render::Frame, format: FrameFormat) -> Result<Vec<u8>, ServerError> {
    let rgb = frame.to_rgb8();
    match format {
        FrameFormat::Png => voltile_formats::image::encode_png(
            frame.width,
            frame.height,
            voltile_formats::image::PixelFormat::Rgb8,
            &rgb,
        )
        .map_err(|e| ServerError::Internal(format!("PNG encoder: {e}"))),
        FrameFormat::Jpeg => {
            let (w, h) = (
                u16::try_from(frame.width).map_err(|_| {
                    ServerError::TooLarge(format!("JPEG width {} exceeds 65535", frame.width))
                })?,
                u16::try_from(frame.height).map_err(|_| {
                    ServerError::TooLarge(format!("JPEG height {} exceeds 65535", frame.height))
                })?,
            );
            let mut out = Vec::with_capacity(rgb.len() / 10 + 1024);
            let enc = jpeg_encoder::Encoder::new(&mut out, 80);
            enc.encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb)
                .map_err(|e| ServerError::Internal(format!("JPEG encoder: {e}")))?;
            Ok(out)
        }
    }
}
