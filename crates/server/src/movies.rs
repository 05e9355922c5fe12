//! Movies as jobs: `POST /api/movies` takes a scene and its keyframes (the viewer's keyframe
//! list), checks them as `voltile movie` checks a keyframe file — they are written as that
//! TOML file and read back through [`movie::keyframes_from_json`], then resolved against the
//! scene's state through the scene's own events — and renders the movie on the compute pool
//! through the frame service at full quality, encoded by ffmpeg. The job's files are
//! `<store>/movies/job-<id>/`: `movie.mp4` and `keys.toml` (the keyframe file itself, naming
//! the scene and its dataset, which `voltile movie keys.toml -o out.mp4` renders again); the
//! PNG frames are removed once the MP4 is written. A *preview* is the same movie at most 480
//! pixels wide, 12 fps and half a sample per voxel. The newest `kept_movies` finished movies
//! keep their files; the folder is emptied at start-up (the job table does not outlive the
//! server).

use crate::app::AppState;
use crate::error::{ApiResult, ServerError};
use crate::jobs::JobSummary;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use voltile_core::tf::TransferFunction;
use voltile_protocol::SceneState;
use voltile_view::movie::{self, KeyAssets, MovieError, MovieOutput, MovieSpec};

/// Body of `POST /api/movies`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MovieRequest {
    /// The scene whose state the first keyframe starts from (and whose dataset it shows).
    pub scene: String,
    /// The keyframes, as a keyframe file's `[[key]]` entries (`time`, `camera`, `lens`, `tf`,
    /// `clip_planes`, `slices`, `mode`, `step`, ...).
    pub keys: Vec<serde_json::Value>,
    /// Seconds (default: the last keyframe's time).
    #[serde(default)]
    pub duration: Option<f64>,
    #[serde(default = "default_width")]
    pub width: u32,
    #[serde(default = "default_height")]
    pub height: u32,
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// A quick look: at most 480 pixels wide, 12 fps, half a sample per voxel.
    #[serde(default)]
    pub preview: bool,
    /// Draw the bounding box, lens box and axes.
    #[serde(default)]
    pub overlays: bool,
}

fn default_width() -> u32 {
    1280
}
fn default_height() -> u32 {
    720
}
fn default_fps() -> f64 {
    30.0
}

/// Widest preview, pixels.
const PREVIEW_WIDTH: u32 = 480;
/// Highest preview frame rate.
const PREVIEW_FPS: f64 = 12.0;
/// Samples per voxel of a preview.
const PREVIEW_SAMPLES: f32 = 0.5;
/// Bytes an image reserves in the memory budget per pixel while it is rendered and written.
const IMAGE_BYTES_PER_PIXEL: u64 = 12;

/// The folder of every movie job's files.
pub fn movies_dir(store_root: &Path) -> PathBuf {
    store_root.join("movies")
}

/// Removes the movie files of an earlier run (their jobs are gone with it).
pub fn clear_old_movies(store_root: &Path) {
    let dir = movies_dir(store_root);
    match std::fs::remove_dir_all(&dir) {
        Ok(()) => tracing::info!(
            "removed the movie files of an earlier run ({})",
            dir.display()
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => tracing::warn!("removing old movie files {}: {e}", dir.display()),
    }
}

/// An even size no larger than `v` (H.264 in yuv420p needs even sides).
fn even(v: u32) -> u32 {
    (v & !1).max(2)
}

/// The size and rate a request renders at: as asked, or the preview's.
fn frame_size(req: &MovieRequest) -> (u32, u32, f64) {
    if !req.preview {
        return (req.width, req.height, req.fps);
    }
    let scale = (PREVIEW_WIDTH as f64 / req.width.max(1) as f64).min(1.0);
    let w = even((req.width as f64 * scale).round() as u32);
    let h = even((req.height as f64 * scale).round() as u32);
    (w, h, req.fps.min(PREVIEW_FPS))
}

/// A movie error of a request: the keyframes' and the settings' errors are the client's
/// (422, 413 over a limit), a frame's error is the frame service's, the rest the server's.
fn movie_error(what: &str, e: MovieError) -> ServerError {
    let msg = format!("{what}: {e}");
    match e {
        MovieError::Syntax { .. } | MovieError::Field { .. } | MovieError::Settings(_) => {
            ServerError::Unprocessable(msg)
        }
        MovieError::TooLarge(_) => ServerError::TooLarge(msg),
        MovieError::Frame { source, .. } => ServerError::from_view(what, source),
        MovieError::FfmpegMissing(_) => ServerError::Unprocessable(msg),
        _ => ServerError::Internal(msg),
    }
}

/// What the keyframes may name on a server: its scenes; transfer functions are presets or
/// given inline.
struct ServerAssets<'a>(&'a AppState);

impl KeyAssets for ServerAssets<'_> {
    fn scene(&self, name: &str) -> Result<SceneState, String> {
        self.0
            .scenes
            .get("scene", name)
            .map(|h| (*h.snapshot().1).clone())
            .map_err(|e| e.to_string())
    }

    fn transfer_function(&self, name: &str) -> Result<TransferFunction, String> {
        Err(format!(
            "{name:?}: a movie job takes a preset's name or the transfer function itself"
        ))
    }
}

/// What a movie job renders: the resolved keyframes, the size and rate, the keyframe file's
/// text (saved beside the MP4) and what the movie shows.
struct MovieJob {
    movie: movie::Movie,
    width: u32,
    height: u32,
    fps: f64,
    text: String,
    label: String,
}

impl MovieJob {
    fn spec<'a>(&'a self, output: &'a MovieOutput) -> MovieSpec<'a> {
        MovieSpec {
            movie: &self.movie,
            width: self.width,
            height: self.height,
            fps: self.fps,
            output,
            resume: false,
            keys_text: &self.text,
            dataset: &self.label,
        }
    }
}

/// Checks a movie request and queues its job; the job's JSON view.
pub async fn submit(app: &AppState, what: &str, req: MovieRequest) -> ApiResult<serde_json::Value> {
    let base = ServerAssets(app)
        .scene(&req.scene)
        .map_err(|e| ServerError::NotFound(format!("{what}: {e}")))?;
    let (width, height, fps) = frame_size(&req);
    let mut file = serde_json::json!({
        "scene": req.scene,
        "dataset": base.dataset,
        "overlays": req.overlays,
        "key": req.keys,
    });
    if let Some(d) = req.duration {
        file["duration"] = d.into();
    }
    if req.preview {
        file["samples_per_voxel"] = PREVIEW_SAMPLES.into();
    }
    let path = Path::new("keyframes");
    let (keys, text) = movie::keyframes_from_json(path, &file).map_err(|e| movie_error(what, e))?;
    let info = app
        .store
        .info(&base.dataset)
        .map_err(|e| ServerError::from_store(what, e))?;
    let movie = keys
        .resolve(path, base.clone(), &ServerAssets(app))
        .map_err(|e| movie_error(what, e))?;
    let job = MovieJob {
        label: format!("{} ({} {})", info.name, info.dims, info.voxel_type),
        movie,
        width,
        height,
        fps,
        text,
    };
    let frames = movie::check_spec(&job.spec(&MovieOutput::Mp4(PathBuf::from("movie.mp4"))))
        .map_err(|e| movie_error(what, e))?;
    let limit = app.limits.max_movie_frames;
    if frames > limit {
        return Err(ServerError::TooLarge(format!(
            "{what}: {frames} frames ({} s at {fps} fps) is more than max_movie_frames {limit}",
            job.movie.duration
        )));
    }
    let pixels = width as u64 * height as u64;
    if pixels > app.limits.max_image_pixels {
        return Err(ServerError::TooLarge(format!(
            "{what}: frames of {width}×{height} exceed max_image_pixels {}",
            app.limits.max_image_pixels
        )));
    }
    movie::check_ffmpeg().map_err(|e| movie_error(what, e))?;
    let held = app
        .memory
        .reserve(what, pixels * IMAGE_BYTES_PER_PIXEL)
        .await?;
    let summary = JobSummary {
        op: "movie".into(),
        source: info.name.clone(),
        output: if req.preview {
            format!("preview {width}×{height} at {fps} fps, {frames} frames")
        } else {
            format!("movie {width}×{height} at {fps} fps, {frames} frames")
        },
    };
    let root = movies_dir(&app.state_dir);
    let (id, counter, dir) = app
        .jobs
        .queue(what, summary, Some(&root), app.limits.kept_movies)?;
    let dir = dir.ok_or_else(|| ServerError::Internal(format!("{what}: no job folder")))?;
    let frames_service = app.frames.clone();
    let job_what = format!("movie job {id}");
    app.jobs.start(id, &app.compute, move || {
        let _held = held;
        let output = MovieOutput::Mp4(dir.join("movie.mp4"));
        std::fs::create_dir_all(&dir)
            .map_err(|e| ServerError::Internal(format!("{job_what}: {}: {e}", dir.display())))?;
        let report = movie::render_movie(&frames_service, &job.spec(&output), counter.as_ref())
            .map_err(|e| movie_error(&job_what, e))?;
        if let Err(e) = std::fs::rename(&report.keys_copy, dir.join("keys.toml")) {
            tracing::warn!("{job_what}: keeping the keyframes: {e}");
        }
        // The MP4 holds every frame: the PNGs would only fill the disk.
        if let Err(e) = std::fs::remove_dir_all(&report.frames_dir) {
            tracing::warn!("{job_what}: removing the frames: {e}");
        }
        tracing::info!(
            job = id,
            frames = report.frames,
            seconds = report.render_seconds + report.encode_seconds,
            "movie done"
        );
        Ok(vec!["movie.mp4", "keys.toml"])
    });
    app.jobs
        .get(id)
        .ok_or_else(|| ServerError::Internal("job vanished".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(w: u32, h: u32, fps: f64, preview: bool) -> MovieRequest {
        MovieRequest {
            scene: "s1".into(),
            keys: Vec::new(),
            duration: None,
            width: w,
            height: h,
            fps,
            preview,
            overlays: false,
        }
    }

    #[test]
    fn a_preview_is_small_even_and_slow() {
        assert_eq!(
            frame_size(&req(1920, 1080, 30.0, false)),
            (1920, 1080, 30.0)
        );
        assert_eq!(frame_size(&req(1920, 1080, 30.0, true)), (480, 270, 12.0));
        assert_eq!(frame_size(&req(320, 241, 8.0, true)), (320, 240, 8.0));
        assert_eq!(frame_size(&req(3840, 2160, 60.0, true)), (480, 270, 12.0));
    }
}
