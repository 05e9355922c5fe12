//! `voltile movie`: a keyframed movie of a stored dataset (`voltile_view::movie`, the keyframe
//! file in `docs/movie.md`): every frame rendered at full quality through the frame service,
//! as numbered PNGs or an H.264 MP4 (ffmpeg), resumable. Argument syntax, the store, where the
//! keyframe file's names are found, and the progress bar only.
//!
//! ```text
//! voltile movie keys.toml -o out.mp4 --size 3840x2160 --fps 30
//! voltile movie keys.toml -o frames/ --size 1920x1080 --fps 24
//! voltile movie keys.toml -o out.mp4 --size 3840x2160 --fps 30 --resume
//! ```

use crate::cli::StoreArg;
use crate::cmd_render::{
    check_scene_dims, frame_limits, parse_size, read_scene_revision, scene_path,
};
use crate::commands::open_store;
use crate::progress::Bar;
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use voltile_core::tf::TransferFunction;
use voltile_protocol::SceneState;
use voltile_store::Store;
use voltile_view::FrameService;
use voltile_view::movie::{self, KeyAssets, MovieError, MovieOutput, MovieSpec};

#[derive(Debug, Args)]
pub struct MovieArgs {
    /// The keyframe file (TOML; see docs/movie.md).
    pub keys: PathBuf,
    /// A folder of numbered PNGs (DIR/), or an .mp4 file (H.264 by ffmpeg; its frames are
    /// kept in the folder beside it, `NAME.frames/`). The keyframes are saved beside it.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Frame size, e.g. 3840x2160 (even sizes for an MP4).
    #[arg(long, default_value = "1920x1080")]
    pub size: String,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Keep the frames of an interrupted run of the same movie and render the rest (refused
    /// when the keyframes, size or rate differ from the saved ones).
    #[arg(long)]
    pub resume: bool,
    /// Memory budget for the loaded volumes, bytes (as `voltile render`'s).
    #[arg(long, default_value_t = 1 << 30)]
    pub memory_budget: u64,
    #[command(flatten)]
    pub store: StoreArg,
}

/// The names of a keyframe file: files beside it first, then the store's saved scenes.
struct StoreAssets<'a> {
    keys: &'a Path,
    store: &'a Store,
}

impl KeyAssets for StoreAssets<'_> {
    fn scene(&self, name: &str) -> Result<SceneState, String> {
        let beside = movie::relative_to(self.keys, name);
        let path = if beside.exists() {
            beside
        } else {
            scene_path(self.store, Path::new(name))
        };
        read_scene_revision(&path)
            .map(|(_, s)| s)
            .map_err(|e| format!("{e:#}"))
    }

    fn transfer_function(&self, name: &str) -> Result<TransferFunction, String> {
        let path = movie::relative_to(self.keys, name);
        let text =
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        TransferFunction::from_json(&text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

pub fn run(a: MovieArgs, quiet: bool) -> Result<()> {
    let text = std::fs::read_to_string(&a.keys)
        .with_context(|| format!("reading the keyframe file {}", a.keys.display()))?;
    let file = movie::parse_keyframes(&a.keys, &text)?;
    let output = MovieOutput::from_path(&a.output)?;
    let (width, height) = parse_size(&a.size)?;
    let store = open_store(&a.store)?;
    let assets = StoreAssets {
        keys: &a.keys,
        store: &store,
    };
    let field = |f: &str, why: String| MovieError::Field {
        path: a.keys.clone(),
        field: f.into(),
        why,
    };
    let scene = match &file.scene {
        Some(name) => Some(assets.scene(name).map_err(|e| field("scene", e))?),
        None => None,
    };
    let name = match (&file.dataset, &scene) {
        (Some(d), _) => d.clone(),
        (None, Some(s)) => s.dataset.clone(),
        (None, None) => Err(field(
            "dataset",
            "name the dataset the movie shows (or a scene of it)".into(),
        ))?,
    };
    let ds = store.dataset(&name).map_err(|e| {
        field(
            "dataset",
            format!("{e} (in the store at {})", store.root().display()),
        )
    })?;
    let info = ds.info().clone();
    let base = match scene {
        Some(mut s) => {
            check_scene_dims(&a.keys, &s, &name, &info)?;
            s.dataset = name.clone();
            s
        }
        None => {
            let mut s = voltile_view::first_state(&ds);
            s.lens = None;
            s
        }
    };
    let movie = file.resolve(&a.keys, base, &assets)?;
    let has_lens = movie.keys().iter().any(|k| k.state.lens.is_some());
    let frames = FrameService::new(
        Arc::new(store.clone()),
        frame_limits(&info, a.memory_budget, has_lens)?,
    )?;
    let dataset = format!("{name} ({} {})", info.dims, info.voxel_type);
    let spec = MovieSpec {
        movie: &movie,
        width,
        height,
        fps: a.fps,
        output: &output,
        resume: a.resume,
        keys_text: &text,
        dataset: &dataset,
    };
    let report = movie::render_movie(&frames, &spec, &Bar::counting(quiet, "frames"))?;
    if !quiet {
        let per_frame = if report.rendered > 0 {
            format!(
                ", {:.0} ms a frame",
                report.render_seconds * 1e3 / report.rendered as f64
            )
        } else {
            String::new()
        };
        let out: PathBuf = match &output {
            MovieOutput::Frames(d) => d.clone(),
            MovieOutput::Mp4(f) => f.clone(),
        };
        eprintln!(
            "{}: {} frames of {width}x{height} at {} fps: rendered {}, kept {} from before \
             ({:.1} s{per_frame}); keyframes saved in {}",
            out.display(),
            report.frames,
            a.fps,
            report.rendered,
            report.kept,
            report.render_seconds,
            report.keys_copy.display()
        );
        if let MovieOutput::Mp4(_) = output {
            eprintln!(
                "encoded by ffmpeg in {:.1} s; the PNG frames are in {}/",
                report.encode_seconds,
                report.frames_dir.display()
            );
        }
    }
    Ok(())
}
