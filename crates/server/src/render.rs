//! Frames for scene views: the store adapter that loads a context level and a lens region as
//! render volumes (cached; a moved lens reuses the voxels it shares with the previous one and
//! reads only the rest), predictive prefetching of the next lens position, the mapping from
//! [`SceneState`] to the renderer's settings, and JPEG / PNG encoding, each stage timed.

use crate::error::ServerError;
use crate::state::{AppState, VolumeKey};
use rayon::prelude::*;
use std::sync::Arc;
use std::time::Instant;
use voltile_core::{AnyVolume, Region, Volume, Voxel, VoxelType};
use voltile_protocol::{FrameFormat, LevelChoice, RenderMode, SceneState, StageTimings};
use voltile_render::{
    Axis, ClipPlane, Overlays, Placement, Quality, RenderSettings, RenderVolume, Scene, Shading,
    View, VolumeData,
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

/// Loads (or takes from the cache) one level, or a region of it, as a render volume. A region
/// not cached is assembled from the cached region of the same level that overlaps it most (the
/// lens before a move): the shared voxels are copied from it and only the rest is read from the
/// store. A volume another thread is loading (a prefetch) is waited for, not read twice.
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
    app.volumes.get_or_load(&key, || {
        let info = ds.info();
        let li = info.level(level).ok_or_else(|| {
            ServerError::Unprocessable(format!("dataset {:?} has no level {level}", ds.name()))
        })?;
        let r = region.unwrap_or_else(|| li.dims.full_region());
        let t0 = Instant::now();
        let reuse = region.and_then(|_| app.volumes.best_overlap(&key));
        let vol = match reuse {
            Some((old, prev)) => read_reusing(ds, level, t, &r, &old, &prev)?,
            None => None,
        };
        let vol = match vol {
            Some(v) => v,
            None => ds
                .read_region(level, t, &r)
                .map_err(|e| ServerError::from_store("render", e))?,
        };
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
        Ok(Arc::new(rv))
    })
}

/// `region` of `level`, with the voxels it shares with `old` (whose samples `prev` holds)
/// copied from `prev` and only the rest read from the store. `None` when `prev` does not hold
/// the dataset's own sample type (widened or narrowed types are read afresh).
fn read_reusing(
    ds: &Dataset,
    level: usize,
    t: u64,
    region: &Region,
    old: &Region,
    prev: &RenderVolume,
) -> Result<Option<AnyVolume>, ServerError> {
    let ty = ds.info().voxel_type;
    if prev.original_type() != ty || prev.dims() != old.dims() {
        return Ok(None);
    }
    let v = match prev.data() {
        VolumeData::U8(d) if ty == VoxelType::U8 => {
            AnyVolume::from(assemble(ds, level, t, region, old, d)?)
        }
        VolumeData::U16(d) if ty == VoxelType::U16 => {
            AnyVolume::from(assemble(ds, level, t, region, old, d)?)
        }
        VolumeData::I16(d) if ty == VoxelType::I16 => {
            AnyVolume::from(assemble(ds, level, t, region, old, d)?)
        }
        VolumeData::F32(d) if ty == VoxelType::F32 => {
            AnyVolume::from(assemble(ds, level, t, region, old, d)?)
        }
        _ => return Ok(None),
    };
    Ok(Some(v))
}

/// The boxes of `a` outside `b` (`b` within `a`): at most six, disjoint, z-slabs first.
fn difference(a: &Region, b: &Region) -> Vec<Region> {
    if b.is_empty() {
        return vec![*a];
    }
    let (p, q) = (a.min, a.max);
    let (u, w) = (b.min, b.max);
    let boxes = [
        Region::new(p, [q[0], q[1], u[2]]),
        Region::new([p[0], p[1], w[2]], q),
        Region::new([p[0], p[1], u[2]], [q[0], u[1], w[2]]),
        Region::new([p[0], w[1], u[2]], [q[0], q[1], w[2]]),
        Region::new([p[0], u[1], u[2]], [u[0], w[1], w[2]]),
        Region::new([w[0], u[1], u[2]], [q[0], w[1], w[2]]),
    ];
    boxes.into_iter().filter(|r| !r.is_empty()).collect()
}

/// Copies the box `part` of the dense volume `src` (covering `src_region`) into `dst`
/// (covering `dst_region`), row by row, one z-slice per task.
fn copy_box<T: Voxel>(
    dst: &mut [T],
    dst_region: &Region,
    src: &[T],
    src_region: &Region,
    part: &Region,
) {
    let (dd, sd) = (dst_region.dims(), src_region.dims());
    let (dx, dy) = (dd.x as usize, dd.y as usize);
    let (sx, sy) = (sd.x as usize, sd.y as usize);
    let w = (part.max[0] - part.min[0]) as usize;
    let slice = dx * dy;
    let z0 = (part.min[2] - dst_region.min[2]) as usize;
    let z1 = (part.max[2] - dst_region.min[2]) as usize;
    dst[z0 * slice..z1 * slice]
        .par_chunks_mut(slice)
        .enumerate()
        .for_each(|(i, out)| {
            let z = part.min[2] + i as u64;
            let szi = (z - src_region.min[2]) as usize;
            for y in part.min[1]..part.max[1] {
                let d = (y - dst_region.min[1]) as usize * dx
                    + (part.min[0] - dst_region.min[0]) as usize;
                let s = (szi * sy + (y - src_region.min[1]) as usize) * sx
                    + (part.min[0] - src_region.min[0]) as usize;
                out[d..d + w].copy_from_slice(&src[s..s + w]);
            }
        });
}

/// `region` assembled from the overlap with `old` (samples `prev`) and store reads of the rest.
fn assemble<T: Voxel>(
    ds: &Dataset,
    level: usize,
    t: u64,
    region: &Region,
    old: &Region,
    prev: &[T],
) -> Result<Volume<T>, ServerError> {
    let overlap = region.intersect(old);
    let mut out = vec![T::default(); region.voxels() as usize];
    if !overlap.is_empty() {
        copy_box(&mut out, region, prev, old, &overlap);
    }
    let d = region.dims();
    for part in difference(region, &overlap) {
        let pd = part.dims();
        if pd.x == d.x && pd.y == d.y {
            // A whole z-slab is contiguous in the output: read straight into it.
            let slice = (d.x * d.y) as usize;
            let z0 = (part.min[2] - region.min[2]) as usize;
            let z1 = (part.max[2] - region.min[2]) as usize;
            ds.read_region_into(level, t, &part, &mut out[z0 * slice..z1 * slice])
                .map_err(|e| ServerError::from_store("render", e))?;
        } else {
            let mut tmp = vec![T::default(); part.voxels() as usize];
            ds.read_region_into(level, t, &part, &mut tmp)
                .map_err(|e| ServerError::from_store("render", e))?;
            copy_box(&mut out, region, &tmp, &part, &part);
        }
    }
    Volume::from_vec(d, out).map_err(|e| ServerError::Internal(format!("lens assembly: {e}")))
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

/// The level and the region (in that level's voxels) at which a lens of `lens` (level-0
/// voxels) is shown over context level `cl`; `None` when it is not finer than the context.
fn lens_target(
    app: &AppState,
    ds: &Dataset,
    state: &SceneState,
    lens: Region,
    cl: usize,
) -> Option<(usize, Region)> {
    let nlev = ds.info().levels.len();
    let auto = (0..nlev)
        .find(|&l| lens.at_coarser_level(l as u32).voxels() <= app.limits.lens_voxels)
        .unwrap_or(nlev - 1);
    let ll = pick(state.lens_level, auto, nlev);
    if ll >= cl {
        return None;
    }
    let lr = lens
        .at_coarser_level(ll as u32)
        .intersect(&ds.info().levels[ll].dims.full_region());
    (!lr.is_empty()).then_some((ll, lr))
}

fn context_level(app: &AppState, ds: &Dataset, state: &SceneState) -> usize {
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
    let mut timings = StageTimings::default();
    let ds = app
        .store
        .dataset(&state.dataset)
        .map_err(|e| ServerError::from_store("render", e))?;
    let t = state.t.min(ds.info().time_steps.saturating_sub(1));
    let cl = context_level(app, &ds, state);
    let (context, _) = load(app, &ds, cl, t, None, &mut timings)?;
    let mut lens_level = None;
    let mut lens_volume = None;
    let lens = match state
        .lens
        .and_then(|r| lens_target(app, &ds, state, r, cl).map(|x| (r, x)))
    {
        Some((r, (ll, lr))) => {
            let (v, fresh) = load(app, &ds, ll, t, Some(lr), &mut timings)?;
            lens_level = Some(ll);
            if fresh {
                lens_volume = Some((r, v.clone()));
            }
            Some(v)
        }
        None => None,
    };
    let quality = quality(&timings);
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

/// Optistore-style predictive fetching after the lens moved by `delta` (level-0 voxels) to
/// `state.lens`: the render volume of the next position in the same direction is built and
/// cached (so a repeated key press finds it ready), and the chunks that a step of the same size
/// along any other axis direction would add are read into the store's chunk cache. Blocking: run
/// it on the compute pool.
pub fn prefetch_lens(
    app: &AppState,
    state: &SceneState,
    delta: [i64; 3],
) -> Result<(), ServerError> {
    let Some(cur) = state.lens else {
        return Ok(());
    };
    let ds = app
        .store
        .dataset(&state.dataset)
        .map_err(|e| ServerError::from_store("lens prefetch", e))?;
    let t = state.t.min(ds.info().time_steps.saturating_sub(1));
    let cl = context_level(app, &ds, state);
    let dims = ds.info().dims.to_array();
    let shifted = |d: [i64; 3]| {
        let mut n = cur;
        for a in 0..3 {
            let size = cur.max[a] - cur.min[a];
            let lo = (cur.min[a] as i128 + d[a] as i128).clamp(0, (dims[a] - size) as i128) as u64;
            n.min[a] = lo;
            n.max[a] = lo + size;
        }
        n
    };
    let next = shifted(delta);
    if next != cur
        && let Some((ll, lr)) = lens_target(app, &ds, state, next, cl)
    {
        let mut scratch = StageTimings::default();
        let (lens, fresh) = load(app, &ds, ll, t, Some(lr), &mut scratch)?;
        if fresh {
            // A tiny frame with the scene's settings makes the renderer classify the new lens's
            // macro cells for the current transfer function (cached in the volume), which a full
            // frame would otherwise do first.
            let (context, _) = load(app, &ds, cl, t, None, &mut scratch)?;
            let scene = Scene {
                context: &context,
                lens: Some(&lens),
                settings: settings(state, Quality::default(), true),
            };
            voltile_render::render(&scene, &View::new(state.camera, 8, 8))
                .map_err(|e| ServerError::Unprocessable(format!("lens prefetch: {e}")))?;
        }
    }
    let step = delta.iter().map(|d| d.unsigned_abs()).max().unwrap_or(0) as i64;
    let Some((ll, cur_l)) = lens_target(app, &ds, state, cur, cl) else {
        return Ok(());
    };
    if step == 0 {
        return Ok(());
    }
    for a in 0..3 {
        for sign in [-1i64, 1] {
            let mut d = [0i64; 3];
            d[a] = sign * step;
            if d == delta {
                continue;
            }
            let Some((_, nb)) = lens_target(app, &ds, state, shifted(d), cl) else {
                continue;
            };
            for part in difference(&nb, &nb.intersect(&cur_l)) {
                ds.read_region(ll, t, &part)
                    .map_err(|e| ServerError::from_store("lens prefetch", e))?;
            }
        }
    }
    Ok(())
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use voltile_core::Dims;
    use voltile_formats::synth::{SynthKind, SynthSpec, generator};
    use voltile_store::{ImportOptions, NoProgress, Store};

    #[test]
    fn difference_tiles_the_rest_exactly() {
        let a = Region::new([2, 3, 4], [20, 17, 15]);
        for b in [
            Region::new([5, 6, 7], [9, 10, 11]),
            Region::new([2, 3, 4], [20, 17, 15]),
            Region::new([2, 3, 4], [10, 17, 15]),
            Region::new([4, 3, 9], [20, 12, 15]),
        ] {
            let parts = difference(&a, &b);
            let total: u64 = parts.iter().map(|p| p.voxels()).sum();
            assert_eq!(total + b.voxels(), a.voxels(), "{b}");
            for (i, p) in parts.iter().enumerate() {
                assert_eq!(p.intersect(&b).voxels(), 0);
                assert_eq!(p.intersect(&a), *p);
                for q in &parts[i + 1..] {
                    assert_eq!(p.intersect(q).voxels(), 0);
                }
            }
        }
    }

    #[test]
    fn a_moved_lens_assembled_from_the_old_one_equals_a_fresh_read() {
        let root = tempfile::tempdir().unwrap();
        let store = Store::open(root.path()).unwrap();
        let opts = ImportOptions {
            chunk: 16,
            ..ImportOptions::default()
        };
        let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(50, 44, 39), VoxelType::U8);
        let mut r = generator(&spec).unwrap();
        store.import("b", r.as_mut(), &opts, &NoProgress).unwrap();
        let ds = store.dataset("b").unwrap();
        let old = Region::new([10, 8, 6], [34, 30, 26]);
        let prev = ds.read_region(0, 0, &old).unwrap();
        let prev = prev.downcast_ref::<u8>().unwrap().data().to_vec();
        for new in [
            Region::new([16, 8, 6], [40, 30, 26]),
            Region::new([4, 8, 6], [28, 30, 26]),
            Region::new([10, 13, 6], [34, 35, 26]),
            Region::new([10, 8, 0], [34, 30, 20]),
            Region::new([13, 2, 11], [37, 24, 31]),
            Region::new([40, 30, 30], [50, 44, 39]),
        ] {
            let got = assemble(&ds, 0, 0, &new, &old, &prev).unwrap();
            let want = ds.read_region(0, 0, &new).unwrap();
            assert_eq!(
                got.data(),
                want.downcast_ref::<u8>().unwrap().data(),
                "{new}"
            );
        }
    }
}
