//! `voltile render`: batch images of a stored dataset: one PNG, or a numbered turntable
//! sequence, with an optional high-resolution lens region, or the view of a scene saved from the
//! viewer (`--scene`). It renders through the frame service (voltile-view), the path the
//! server's frames take, so a scene renders here exactly as in the browser. Argument syntax and
//! file output only.
//!
//! ```text
//! voltile render blobs --tf ct.json --camera az=30,el=20,dist=2.2 --size 1920x1080 -o blobs.png
//! voltile render blobs --mode mip --turntable 72 -o frames/
//! voltile render seismic --lens 200,200,100:456,456,356 --level auto --size 3840x2160 -o big.png
//! voltile render --scene scene.json --size 3840x2160 -o big.png
//! mpirun -np 8 voltile render big --distributed --camera az=40,el=25 -o big.png
//! ```
//!
//! `--distributed` (sort-last, data-parallel; built with the `mpi` feature and started by
//! `mpirun`, a power of two of ranks): each rank reads only its brick of the level drawn (its
//! voxels and a ghost layer) and ray casts it, and the ranks composite the bricks' images by
//! radix-k (`voltile_cluster::composite_radix_k`), rank 0 writing the PNG. The image equals
//! `voltile render --no-early-termination` with the same options within one level per
//! channel (early ray termination is off in a sort-last render: a brick cannot know the
//! opacity in front of it).

mod distributed;

/// `--radix`: a power of two from 2 to the most bricks of a split.
fn radix(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(k) if k >= 2 && k.is_power_of_two() && k <= voltile_render::MAX_BRICKS => Ok(k),
        _ => Err(format!(
            "{s:?}: a power of two from 2 to {}",
            voltile_render::MAX_BRICKS
        )),
    }
}

use crate::cli::StoreArg;
use crate::commands::open_store;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use voltile_core::Region;
use voltile_core::camera::Camera;
use voltile_core::tf::{Preset, TransferFunction};
use voltile_protocol::{LevelChoice, QualityChoice, RenderMode, SceneState, ViewSpec};
use voltile_render::{Overlays, Quality};
use voltile_store::{DatasetInfo, Store};
use voltile_view::{ContextLoad, FrameLimits, FrameService};

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The dataset to render (with --scene: the scene's dataset when left out).
    pub dataset: Option<String>,
    /// A scene of the viewer: a file holding the JSON of `GET /api/scenes/ID` (or its
    /// `state`), or the ID of a scene the store's server keeps (`<store>/scenes/ID.json`). The
    /// image shows what the viewer shows (camera, lens, transfer function, clipping, mode,
    /// samples per voxel, fixed levels; levels left on auto are the finest that fit
    /// --memory-budget); the options given here override it.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Transfer function: a JSON file, or a preset (grayscale, hot, cool-warm, seismic, ct,
    /// ct-soft-tissue, ct-bone, ct-vessels). Default: the scene's, or the dataset's first look
    /// (computed from its histograms, as a new scene in the viewer).
    #[arg(long)]
    pub tf: Option<String>,
    /// Camera orbit around the volume centre: az, el in degrees, dist in units of the volume's
    /// largest extent (keys left out: az=30, el=20, dist=2.2). Default: the scene's camera, or
    /// the viewer's first camera (the front of the object, `voltile_protocol::front_camera`).
    #[arg(long)]
    pub camera: Option<String>,
    /// Image size, e.g. 1920x1080.
    #[arg(long, default_value = "1024x768")]
    pub size: String,
    /// composite | mip | iso=VALUE [default: composite]
    #[arg(long)]
    pub mode: Option<String>,
    /// Blinn-Phong shading with gradient normals (isosurfaces are always shaded).
    #[arg(long)]
    pub shade: bool,
    /// Samples per voxel along each ray [default: 1, or the scene's].
    #[arg(long)]
    pub samples_per_voxel: Option<f32>,
    /// Render N frames turning the camera once around; -o is then a folder.
    #[arg(long)]
    pub turntable: Option<u32>,
    /// A lens region x0,y0,z0:x1,y1,z1 (level-0 voxels) shown at a finer level.
    #[arg(long)]
    pub lens: Option<Region>,
    /// Context level, or `auto`: the finest level that fits --memory-budget [default: auto].
    #[arg(long)]
    pub level: Option<String>,
    /// Memory budget for the loaded volumes, bytes (context and lens share it).
    #[arg(long, default_value_t = 1 << 30)]
    pub memory_budget: u64,
    /// Draw the bounding box, lens box and axes (default: none; with --scene the viewer's
    /// outlines).
    #[arg(long)]
    pub overlays: bool,
    /// Time step [default: 0, or the scene's].
    #[arg(long)]
    pub time: Option<u64>,
    /// Output PNG (or folder with --turntable).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Sort-last (data-parallel) rendering under `mpirun -np N` (N a power of two; the binary
    /// built with the `mpi` feature): every rank reads and ray casts only its brick of the
    /// volume, the bricks are composited by radix-k and rank 0 writes the image, equal to
    /// `--no-early-termination`'s within one level per channel. Composite mode, no lens, no
    /// overlays, no cut faces or slices in the view; `--level auto` is the finest level
    /// whose largest brick fits --memory-budget. Rank 0 prints each frame's read, render and
    /// compositing times.
    #[arg(long)]
    pub distributed: bool,
    /// Early ray termination off: rays go through the whole volume instead of stopping at 99 %
    /// opacity (what a --distributed render does; this is the single-process image it equals).
    #[arg(long)]
    pub no_early_termination: bool,
    /// With --distributed: seconds a rank waits for another before it names the rank and ends
    /// the job (at the meeting before compositing beyond twice the longer of its own read and
    /// render time and the slowest rank's of the frame before; longer in later rounds of
    /// compositing).
    #[arg(long, value_name = "SECONDS", default_value = "30", value_parser = crate::cmd_wall::seconds)]
    pub rank_timeout: std::time::Duration,
    /// With --distributed: the largest group of radix-k compositing, a power of two: 2 is
    /// binary swap (log2 N rounds), the job's size or more direct send (one round).
    #[arg(long, value_name = "K", default_value_t = voltile_cluster::DEFAULT_RADIX, value_parser = radix)]
    pub radix: usize,
    #[command(flatten)]
    pub store: StoreArg,
}

pub(crate) fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X', '×'])
        .context("--size: expected WIDTHxHEIGHT, e.g. 1920x1080")?;
    let w: u32 = w
        .trim()
        .parse()
        .with_context(|| format!("--size: {w:?} is not a whole number"))?;
    let h: u32 = h
        .trim()
        .parse()
        .with_context(|| format!("--size: {h:?} is not a whole number"))?;
    Ok((w, h))
}

/// `az=30,el=20,dist=2.2` → (azimuth°, elevation°, distance in largest extents).
fn parse_camera(s: &str) -> Result<(f64, f64, f64)> {
    let (mut az, mut el, mut dist) = (30.0, 20.0, 2.2);
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (k, v) = part
            .split_once('=')
            .with_context(|| format!("--camera: {part:?} is not key=value"))?;
        let v: f64 = v
            .trim()
            .parse()
            .with_context(|| format!("--camera: {v:?} is not a number"))?;
        match k.trim() {
            "az" => az = v,
            "el" => el = v,
            "dist" => dist = v,
            other => bail!("--camera: unknown key {other:?} (expected az, el, dist)"),
        }
    }
    if !(dist > 0.0 && dist.is_finite()) {
        bail!("--camera: dist must be positive");
    }
    Ok((az, el, dist))
}

fn parse_mode(s: &str) -> Result<RenderMode> {
    Ok(match s.trim() {
        "composite" => RenderMode::Composite,
        "mip" => RenderMode::Mip,
        m if m.starts_with("iso=") => RenderMode::Isosurface {
            value: m[4..]
                .parse()
                .with_context(|| format!("--mode: {m:?}: the isovalue is not a number"))?,
        },
        m => bail!("--mode: {m:?} (expected composite, mip or iso=VALUE)"),
    })
}

fn load_tf(spec: Option<&str>, range: (f64, f64)) -> Result<TransferFunction> {
    let domain = if range.1 > range.0 {
        [range.0, range.1]
    } else {
        [range.0, range.0 + 1.0]
    };
    let Some(spec) = spec else {
        return Ok(TransferFunction::preset(Preset::Grayscale, domain));
    };
    if let Ok(p) = spec.parse::<Preset>() {
        return Ok(TransferFunction::preset(p, domain));
    }
    let text = std::fs::read_to_string(spec)
        .with_context(|| format!("reading transfer function {spec}"))?;
    TransferFunction::from_json(&text).with_context(|| format!("transfer function {spec}"))
}

/// The file a scene argument names: the file itself, or the scene the store's server keeps
/// under that ID (`<store>/scenes/ID.json`) when no such file exists.
pub(crate) fn scene_path(store: &Store, p: &Path) -> PathBuf {
    let kept = store.root().join("scenes").join(p).with_extension("json");
    if !p.exists() && p.components().count() == 1 && kept.is_file() {
        kept
    } else {
        p.to_path_buf()
    }
}

/// The scene a `--scene` file holds: a scene state, or the document `GET /api/scenes/ID`
/// answers (`{"id", "rev", "state"}`), with its revision (0 when the file has none).
pub(crate) fn read_scene_revision(path: &Path) -> Result<(u64, SceneState)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let (rev, state) = match v.get("state") {
        Some(s) if v.get("version").is_none() => (
            v.get("rev").and_then(|r| r.as_u64()).unwrap_or(0),
            s.clone(),
        ),
        _ => (0, v),
    };
    let state = serde_json::from_value(state)
        .with_context(|| format!("{}: not a Voltile scene state", path.display()))?;
    Ok((rev, state))
}

/// Checks that a saved scene fits the dataset it is shown with (`name`, described by `info`).
pub(crate) fn check_scene_dims(
    path: &Path,
    scene: &SceneState,
    name: &str,
    info: &DatasetInfo,
) -> Result<()> {
    if scene.dims != info.dims {
        bail!(
            "{}: the scene was made for a {} dataset, {name} is {}",
            path.display(),
            scene.dims,
            info.dims
        );
    }
    Ok(())
}

/// The frame service's limits under a memory budget: the lens gets half when there is one,
/// the context the rest.
pub(crate) fn frame_limits(
    info: &DatasetInfo,
    budget_bytes: u64,
    has_lens: bool,
) -> Result<FrameLimits> {
    let voxel = info.voxel_type.size_bytes().max(1) as u64;
    // The coarsest level is what any frame holds at least.
    if let Some(coarsest) = info.levels.last() {
        let need = coarsest.dims.voxels().saturating_mul(voxel);
        if need > budget_bytes {
            bail!(
                "--memory-budget {budget_bytes} bytes cannot hold even the coarsest level of \
                 dataset {:?} (level {}, {}, {need} bytes): give at least --memory-budget {need}",
                info.name,
                info.levels.len() - 1,
                coarsest.dims
            );
        }
    }
    let share = if has_lens {
        budget_bytes / 2
    } else {
        budget_bytes
    };
    Ok(FrameLimits {
        context_voxels: share / voxel,
        lens_voxels: (budget_bytes / 2) / voxel,
        volume_cache_bytes: usize::try_from(budget_bytes).unwrap_or(usize::MAX),
        context_load: ContextLoad::Whole,
    })
}

/// A saved scene's state as `voltile render` and `voltile wall` show it: isosurfaces are
/// always shaded.
pub(crate) fn shade_isosurfaces(state: &mut SceneState) {
    state.shading |= matches!(state.mode, RenderMode::Isosurface { .. });
}

pub fn run(a: RenderArgs, quiet: bool) -> Result<()> {
    if a.turntable.is_none() {
        crate::commands::output_format(&a.output, "an image", &[("png", ())])?;
    }
    let store = open_store(&a.store)?;
    let scene_file = a.scene.as_deref().map(|p| scene_path(&store, p));
    let scene = scene_file
        .as_deref()
        .map(read_scene_revision)
        .transpose()?
        .map(|(_, s)| s);
    let name = match (&a.dataset, &scene) {
        (Some(d), _) => d.clone(),
        (None, Some(s)) => s.dataset.clone(),
        (None, None) => bail!("name the dataset to render, or give --scene"),
    };
    let ds = store
        .dataset(&name)
        .with_context(|| format!("opening dataset {name}"))?;
    let info = ds.info().clone();
    let (w, h) = parse_size(&a.size)?;

    // The scene: the saved one (for this dataset), or the viewer's default state; then the
    // options given.
    let mut state = match scene {
        Some(mut s) => {
            check_scene_dims(
                scene_file.as_deref().unwrap_or(Path::new("")),
                &s,
                &name,
                &info,
            )?;
            s.dataset = name.clone();
            s
        }
        None => {
            // The viewer's first state for this dataset: its first look (a transfer function
            // computed from its histograms) and the front camera.
            let mut s = voltile_view::first_state(&ds);
            s.lens = None;
            s
        }
    };
    if let Some(t) = a.time {
        state.t = t;
    }
    if state.t >= info.time_steps.max(1) {
        bail!(
            "{name}: time step {} requested, the dataset has {}",
            state.t,
            info.time_steps.max(1)
        );
    }
    if let Some(tf) = &a.tf {
        state.tf = load_tf(Some(tf), info.value_range)?;
    }
    if let Some(m) = &a.mode {
        state.mode = parse_mode(m)?;
    }
    state.shading |= a.shade;
    shade_isosurfaces(&mut state);
    if a.lens.is_some() {
        state.lens = a.lens;
    }
    let levels = info.levels.len();
    match a.level.as_deref() {
        None | Some("auto") if a.scene.is_none() => state.context_level = LevelChoice::Auto,
        None => {}
        Some("auto") => state.context_level = LevelChoice::Auto,
        Some(s) => {
            let l: usize = s
                .parse()
                .with_context(|| format!("--level: {s:?} (expected a number or auto)"))?;
            if l >= levels {
                bail!("--level {l}: {name} has levels 0 to {}", levels - 1);
            }
            state.context_level = LevelChoice::Fixed(l);
        }
    }
    let spv = a
        .samples_per_voxel
        .unwrap_or(state.quality.samples_per_voxel);
    if !(spv > 0.0 && spv.is_finite()) {
        bail!("--samples-per-voxel must be positive");
    }
    let quality = Quality {
        image_scale: 1.0,
        samples_per_voxel: spv,
    };
    state.quality = QualityChoice {
        adaptive: false,
        image_scale: 1.0,
        samples_per_voxel: spv,
        ..state.quality
    };
    // The camera of frame `turn` (a fraction of a full turn): an orbit as --camera says, or
    // the scene's camera turned about its up vector.
    let orbit = match &a.camera {
        Some(c) => Some(parse_camera(c)?),
        // The scene's camera, or the viewer's first camera (the front of the object).
        None => None,
    };
    let camera_at = |turn: f64| -> Camera {
        let Some((az, el, dist)) = orbit else {
            let mut c = state.camera;
            c.orbit_by(std::f64::consts::TAU * turn, 0.0);
            return c;
        };
        // About the box as the scene shows it (stretched by its exaggeration), mirrored as its
        // cameras are.
        Camera {
            mirror: state.camera.mirror,
            ..voltile_view::movie::orbit_camera(
                info.dims,
                state.spacing,
                az + 360.0 * turn,
                el,
                dist,
            )
        }
    };

    let frames = FrameService::new(
        Arc::new(store.clone()),
        frame_limits(&info, a.memory_budget, state.lens.is_some())?,
    )?;
    let overlays = if a.overlays {
        Some(Overlays {
            bounding_box: true,
            lens_box: true,
            axes: true,
        })
    } else if a.scene.is_some() {
        None
    } else {
        Some(Overlays::default())
    };
    let view = ViewSpec::new(w, h);
    view.validate()?;
    if a.distributed {
        if a.overlays {
            bail!("--distributed draws no overlays (leave out --overlays)");
        }
        return distributed::run(
            &a,
            &state,
            &frames,
            &view,
            &camera_at,
            quiet,
            &info.levels.iter().map(|l| l.dims).collect::<Vec<_>>(),
        );
    }
    let no_et = a.no_early_termination;
    let mut announced = false;
    let mut write = |path: &Path, turn: f64| -> Result<()> {
        let mut st = state.clone();
        st.camera = camera_at(turn);
        let drawn = frames.draw_with(
            &st,
            &view,
            overlays,
            voltile_view::LensNeed::Load,
            |_| quality,
            |s| {
                if no_et {
                    s.early_termination = voltile_render::NO_EARLY_TERMINATION;
                }
            },
        )?;
        if !quiet && !announced {
            announced = true;
            let lv = drawn.levels;
            let lens = match (lv.lens, st.lens) {
                (Some((l, r)), _) => format!(", lens level {l} ({})", r.dims()),
                (None, Some(_)) => ", lens at the context's level".to_string(),
                (None, None) => String::new(),
            };
            eprintln!(
                "{name}: context level {} ({}){lens}",
                lv.context, info.levels[lv.context].dims
            );
        }
        // The error names the file.
        voltile_view::save_png(&drawn.frame, path).context("writing the image")?;
        if !quiet {
            eprintln!("{} ({:.0} ms)", path.display(), drawn.render_seconds * 1e3);
        }
        Ok(())
    };
    match a.turntable {
        None => write(&a.output, 0.0),
        Some(0) => bail!("--turntable needs at least 1 frame"),
        Some(n) => {
            std::fs::create_dir_all(&a.output)
                .with_context(|| format!("creating {}", a.output.display()))?;
            for i in 0..n {
                write(
                    &a.output.join(format!("frame_{i:04}.png")),
                    i as f64 / n as f64,
                )?;
            }
            Ok(())
        }
    }
}
