//! The movie's frame loop ([`render_movie`]): the frames a movie needs, the saved copy of its
//! keyframes, resuming, and every frame through [`FrameService::draw`] at full quality.
//!
//! The output is a folder of numbered PNGs (`frame_00000.png`, ...), or an MP4: its frames are
//! then kept in a work folder beside it (`out.frames/` for `out.mp4`) and encoded at the end.
//! Before the first frame the keyframe file is saved beside the output (`DIR/keys.toml`, or
//! `out.mp4.keys.toml`) under a header naming what it was rendered with: size, rate, frame
//! count, dataset and a digest of the resolved keyframes (so a saved scene a keyframe names
//! that changed is noticed too). Each frame is written to a temporary name and renamed, so a
//! frame file that exists is whole; `resume` keeps those and renders the rest, after checking
//! that the saved copy equals the one this run would write.

use super::MovieError;
use super::encode::{check_ffmpeg, encode_mp4};
use super::keys::Movie;
use crate::FrameService;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::time::Instant;
use voltile_protocol::ViewSpec;
use voltile_render::{MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE, Overlays, Quality};
use voltile_store::Progress;

/// The most frames of one movie (an hour at 240 fps, about).
pub const MAX_MOVIE_FRAMES: u64 = 1_000_000;

/// The highest frame rate.
pub const MAX_MOVIE_FPS: f64 = 1000.0;

/// Where a movie goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MovieOutput {
    /// A folder of numbered PNGs.
    Frames(PathBuf),
    /// An H.264 MP4 (frames kept in the work folder beside it).
    Mp4(PathBuf),
}

impl MovieOutput {
    /// The output a path names: a folder (written with a trailing `/`, or an existing folder)
    /// or a `.mp4` file.
    pub fn from_path(p: &Path) -> Result<MovieOutput, MovieError> {
        let text = p.to_string_lossy();
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if text.ends_with('/') || p.is_dir() {
            Ok(MovieOutput::Frames(p.to_path_buf()))
        } else if ext.as_deref() == Some("mp4") {
            Ok(MovieOutput::Mp4(p.to_path_buf()))
        } else {
            Err(MovieError::Settings(format!(
                "{}: a movie is written as a folder of PNGs (DIR/) or as an .mp4 file",
                p.display()
            )))
        }
    }

    /// The folder the PNG frames go to.
    pub fn frames_dir(&self) -> PathBuf {
        match self {
            MovieOutput::Frames(d) => d.clone(),
            MovieOutput::Mp4(f) => f.with_extension("frames"),
        }
    }

    /// The saved copy of the keyframes.
    pub fn keys_copy(&self) -> PathBuf {
        match self {
            MovieOutput::Frames(d) => d.join("keys.toml"),
            MovieOutput::Mp4(f) => {
                let mut name = f.file_name().unwrap_or_default().to_os_string();
                name.push(".keys.toml");
                f.with_file_name(name)
            }
        }
    }
}

/// What to render.
#[derive(Debug, Clone, Copy)]
pub struct MovieSpec<'a> {
    pub movie: &'a Movie,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub output: &'a MovieOutput,
    /// Keep the frames of an earlier run of the same movie and render the rest.
    pub resume: bool,
    /// The keyframe file's text, saved beside the output.
    pub keys_text: &'a str,
    /// What the movie shows, for the saved copy's header (e.g. `blobs (64x64x64 u8)`).
    pub dataset: &'a str,
}

/// What a movie run did.
#[derive(Debug, Clone, PartialEq)]
pub struct MovieReport {
    pub frames: u64,
    /// Frames rendered by this run.
    pub rendered: u64,
    /// Frames kept from an earlier run.
    pub kept: u64,
    /// Seconds spent in `draw` and writing the frames.
    pub render_seconds: f64,
    /// Seconds spent encoding (0 for PNG output).
    pub encode_seconds: f64,
    pub frames_dir: PathBuf,
    pub keys_copy: PathBuf,
}

/// The file name of frame `i` of `frames` (`frame_00042.png`; wider for a longer movie).
pub fn frame_name(i: u64, frames: u64) -> String {
    let width = frames.saturating_sub(1).max(1).ilog10() as usize + 1;
    format!("frame_{i:0w$}.png", w = width.max(5))
}

/// Checks the size, rate and frame count of a movie (as [`render_movie`] does before any
/// work); returns its frame count.
pub fn check_spec(spec: &MovieSpec) -> Result<u64, MovieError> {
    let (w, h) = (spec.width, spec.height);
    if w == 0 || h == 0 {
        return Err(MovieError::Settings(format!(
            "movie size {w}x{h}: both sides must be at least 1"
        )));
    }
    if w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE || w as u64 * h as u64 > MAX_IMAGE_PIXELS {
        return Err(MovieError::TooLarge(format!(
            "movie size {w}x{h} is over the limit: a frame is at most {MAX_IMAGE_SIDE} pixels \
             per side and {MAX_IMAGE_PIXELS} pixels (8192x8192) in all"
        )));
    }
    if matches!(spec.output, MovieOutput::Mp4(_)) && (w % 2 == 1 || h % 2 == 1) {
        return Err(MovieError::Settings(format!(
            "movie size {w}x{h}: an H.264 MP4 (yuv420p) needs even sizes; try {}x{}",
            w + w % 2,
            h + h % 2
        )));
    }
    if !(spec.fps.is_finite() && spec.fps > 0.0 && spec.fps <= MAX_MOVIE_FPS) {
        return Err(MovieError::Settings(format!(
            "frame rate {}: expected more than 0 and at most {MAX_MOVIE_FPS} fps",
            spec.fps
        )));
    }
    let frames = spec.movie.frame_count(spec.fps);
    if frames > MAX_MOVIE_FRAMES {
        return Err(MovieError::TooLarge(format!(
            "{frames} frames ({} s at {} fps) is over the limit of {MAX_MOVIE_FRAMES}",
            spec.movie.duration, spec.fps
        )));
    }
    Ok(frames)
}

/// FNV-1a, 64 bits: a digest of the resolved keyframes for the saved copy's header.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The saved copy of the keyframes: a header of what the movie is rendered with, then the
/// keyframe file as given (the header is TOML comments, so the copy is a keyframe file too).
fn keys_document(spec: &MovieSpec, frames: u64) -> String {
    let resolved: Vec<String> = spec
        .movie
        .keys()
        .iter()
        .map(|k| {
            format!(
                "{}:{}",
                k.time,
                serde_json::to_string(&k.state).unwrap_or_default()
            )
        })
        .collect();
    let digest = fnv1a(
        format!(
            "{}|{}|{}",
            resolved.join("|"),
            spec.movie.duration,
            spec.movie.overlays
        )
        .as_bytes(),
    );
    let mut s = format!(
        "# voltile movie: the keyframes this movie was rendered from (a keyframe file too).\n\
         # size {}x{}, {} fps, {frames} frames ({} s), dataset {}\n\
         # resolved keyframes: {digest:016x}\n",
        spec.width, spec.height, spec.fps, spec.movie.duration, spec.dataset
    );
    s.push_str(spec.keys_text);
    if !s.ends_with('\n') {
        s.push('\n');
    }
    s
}

/// Whether a file is a whole PNG: it ends with the IEND chunk.
fn is_whole_png(path: &Path) -> bool {
    const IEND: [u8; 12] = [0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82];
    let Ok(mut f) = std::fs::File::open(path) else {
        return false;
    };
    let mut tail = [0u8; 12];
    f.seek(SeekFrom::End(-12)).is_ok() && f.read_exact(&mut tail).is_ok() && tail == IEND
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> MovieError + '_ {
    move |source| MovieError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Prepares the frames folder and the saved keyframes: a fresh movie, or (with `resume`) the
/// same movie as the saved copy. Removes temporary files of killed runs.
fn prepare(
    spec: &MovieSpec,
    dir: &Path,
    copy: &Path,
    document: &str,
    names: &[String],
) -> Result<(), MovieError> {
    let saved = match std::fs::read_to_string(copy) {
        Ok(t) => Some(t),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(io(copy)(e)),
    };
    let any_frame = names.iter().any(|n| dir.join(n).exists());
    match (&saved, spec.resume) {
        (Some(_), false) => {
            return Err(MovieError::Resume {
                path: copy.to_path_buf(),
                why: format!(
                    "a movie was started here already: give --resume to finish it, or remove \
                     {} and {}/ to start again",
                    copy.display(),
                    dir.display()
                ),
            });
        }
        (Some(old), true) if old != document => {
            let (was, now) = old
                .lines()
                .zip(document.lines())
                .find(|(a, b)| a != b)
                .unwrap_or(("(the end)", "(more lines)"));
            return Err(MovieError::Resume {
                path: copy.to_path_buf(),
                why: format!(
                    "the movie was started with other keyframes or settings, so it is not \
                     resumed: the saved copy has `{was}`, this run `{now}` (remove {} and {}/ \
                     to start again)",
                    copy.display(),
                    dir.display()
                ),
            });
        }
        (None, _) if any_frame => {
            return Err(MovieError::Resume {
                path: dir.to_path_buf(),
                why: format!(
                    "holds frames but no saved keyframes ({}) to check them against: remove \
                     them, or choose another output",
                    copy.display()
                ),
            });
        }
        _ => {}
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    // Temporary frames of a killed run (`.frame_00003.png.tmp-<pid>`).
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(".frame_") && name.contains(".png.tmp-") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    if saved.is_none() {
        voltile_formats::image::write_file_atomic(copy, document.as_bytes()).map_err(|e| {
            MovieError::Io {
                path: copy.to_path_buf(),
                source: std::io::Error::other(e.to_string()),
            }
        })?;
    }
    Ok(())
}

/// Renders a movie: every frame missing from its frames folder through `frames` (the frame
/// service's `draw`, full quality, the scene's levels or the finest under its budgets), then
/// for an MP4 output the encoding by ffmpeg (checked to be installed before any work).
/// `progress` counts frames. Blocking.
pub fn render_movie(
    frames: &FrameService,
    spec: &MovieSpec,
    progress: &dyn Progress,
) -> Result<MovieReport, MovieError> {
    let count = check_spec(spec)?;
    if matches!(spec.output, MovieOutput::Mp4(_)) {
        check_ffmpeg()?;
    }
    let dir = spec.output.frames_dir();
    let copy = spec.output.keys_copy();
    let names: Vec<String> = (0..count).map(|i| frame_name(i, count)).collect();
    let document = keys_document(spec, count);
    prepare(spec, &dir, &copy, &document, &names)?;

    let missing: Vec<u64> = (0..count)
        .filter(|&i| !is_whole_png(&dir.join(&names[i as usize])))
        .collect();
    let kept = count - missing.len() as u64;
    if kept > 0 {
        tracing::info!(kept, of = count, "resuming a movie");
    }
    let view = ViewSpec::new(spec.width, spec.height);
    let overlays = if spec.movie.overlays {
        Overlays {
            bounding_box: true,
            lens_box: true,
            axes: true,
        }
    } else {
        Overlays::default()
    };
    progress.start(count, "movie");
    progress.advance(kept);
    let t0 = Instant::now();
    for &i in &missing {
        let path = dir.join(&names[i as usize]);
        let state = spec.movie.state_at(Movie::frame_time(i, spec.fps));
        let quality = Quality {
            image_scale: 1.0,
            samples_per_voxel: state.quality.samples_per_voxel,
        };
        let drawn = frames
            .draw(&state, &view, Some(overlays), |_| quality)
            .map_err(|source| MovieError::Frame {
                index: i,
                path: path.clone(),
                source,
            })?;
        crate::save_png(&drawn.frame, &path).map_err(|e| MovieError::WriteFrame {
            index: i,
            path: path.clone(),
            why: e.to_string(),
        })?;
        voltile_store::fault::point(&format!("movie:after-frame-{i}"));
        progress.advance(1);
    }
    let render_seconds = t0.elapsed().as_secs_f64();
    progress.finish();
    let mut encode_seconds = 0.0;
    if let MovieOutput::Mp4(file) = spec.output {
        let t1 = Instant::now();
        let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
        let comment = format!(
            "voltile movie; keyframes in {}",
            copy.file_name().unwrap_or_default().to_string_lossy()
        );
        encode_mp4(&paths, spec.fps, file, &comment)?;
        encode_seconds = t1.elapsed().as_secs_f64();
    }
    Ok(MovieReport {
        frames: count,
        rendered: missing.len() as u64,
        kept,
        render_seconds,
        encode_seconds,
        frames_dir: dir,
        keys_copy: copy,
    })
}
