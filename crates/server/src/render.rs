//! Frames for scene views: the store adapter that loads a context level and a lens region as
//! render volumes (cached), the mapping from [`SceneState`] to the renderer's settings, and
//! JPEG / PNG encoding, each stage timed.

use crate::error::ServerError;
use crate::state::{AppState, VolumeKey};
use std::sync::Arc;
use std::time::Instant;
use voltile_core::Region;
use voltile_protocol::{FrameFormat, LevelChoice, RenderMode, SceneState, StageTimings};
use voltile_render::{
    Axis, ClipPlane, Overlays, Placement, Quality, RenderSettings, RenderVolume, Scene, Shading,
    View,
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

fn generation(ds: &Dataset) -> String {
    let i = ds.info();
    format!("{}|{}|{}", i.created, i.size_on_disk_bytes, i.source)
}

/// Loads (or takes from the cache) one level, or a region of it, as a render volume.
fn load(
    app: &AppState,
    ds: &Dataset,
    level: usize,
    t: u64,
    region: Option<Region>,
    timings: &mut StageTimings,
) -> Result<(Arc<RenderVolume>, bool), ServerError> {
    let key = VolumeKey {
        dataset: ds.name().to_string(),
        generation: generation(ds),
        level,
        t,
        region,
    };
    if let Some(v) = app.volumes.get(&key) {
        return Ok((v, false));
    }
    let info = ds.info();
    let li = info.level(level).ok_or_else(|| {
        ServerError::Unprocessable(format!("dataset {:?} has no level {level}", ds.name()))
    })?;
    let r = region.unwrap_or_else(|| li.dims.full_region());
    let t0 = Instant::now();
    let vol = ds
        .read_region(level, t, &r)
        .map_err(|e| ServerError::from_store("render", e))?;
    timings.read_ms += t0.elapsed().as_secs_f64() * 1e3;
    let t1 = Instant::now();
    let s = li.spacing.to_array();
    let placement = Placement {
        origin: std::array::from_fn(|a| r.min[a] as f64 * s[a]),
        spacing: li.spacing,
    };
    let rv = RenderVolume::new(vol, placement)
        .map_err(|e| ServerError::Unprocessable(format!("render volume: {e}")))?;
    timings.transfer_ms += t1.elapsed().as_secs_f64() * 1e3;
    let rv = Arc::new(rv);
    app.volumes.insert(key, rv.clone());
    Ok((rv, true))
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

/// Renders one frame of `state` at `width`×`height` and `quality`, encoded as `format`.
/// Blocking: call it on the render pool.
pub fn render_frame(
    app: &AppState,
    state: &SceneState,
    width: u32,
    height: u32,
    quality: Quality,
    format: FrameFormat,
) -> Result<Rendered, ServerError> {
    let mut timings = StageTimings::default();
    let ds = app
        .store
        .dataset(&state.dataset)
        .map_err(|e| ServerError::from_store("render", e))?;
    let nlev = ds.info().levels.len();
    let t = state.t.min(ds.info().time_steps.saturating_sub(1));
    let cl = pick(
        state.context_level,
        auto_context_level(&ds, app.limits.context_voxels),
        nlev,
    );
    let (context, _) = load(app, &ds, cl, t, None, &mut timings)?;
    let mut lens_level = None;
    let mut lens_volume = None;
    let lens = match state.lens {
        Some(r) => {
            let auto = (0..nlev)
                .find(|&l| r.at_coarser_level(l as u32).voxels() <= app.limits.lens_voxels)
                .unwrap_or(nlev - 1);
            let ll = pick(state.lens_level, auto, nlev);
            if ll < cl {
                let lr = r
                    .at_coarser_level(ll as u32)
                    .intersect(&ds.info().levels[ll].dims.full_region());
                if lr.is_empty() {
                    None
                } else {
                    let (v, fresh) = load(app, &ds, ll, t, Some(lr), &mut timings)?;
                    lens_level = Some(ll);
                    if fresh {
                        lens_volume = Some((r, v.clone()));
                    }
                    Some(v)
                }
            } else {
                None
            }
        }
        None => None,
    };
    let scene = Scene {
        context: &context,
        lens: lens.as_deref(),
        settings: settings(state, quality, lens.is_some()),
    };
    let view = View::new(state.camera, width, height);
    let t2 = Instant::now();
    let frame = voltile_render::render(&scene, &view)
        .map_err(|e| ServerError::Unprocessable(format!("render: {e}")))?;
    let render_seconds = t2.elapsed().as_secs_f64();
    timings.render_ms = render_seconds * 1e3;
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
