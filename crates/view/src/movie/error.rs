//! The movie's one error type: the keyframe file's errors name the file and the field; the
//! frame loop's name the frame; ffmpeg's name the frame it stopped at.

use std::path::PathBuf;
use thiserror::Error;

/// Errors of a movie: its keyframes, its settings, its frames and its encoding.
#[derive(Debug, Error)]
pub enum MovieError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The keyframe file is not valid TOML or not of the expected shape.
    #[error("{}: {why}", path.display())]
    Syntax { path: PathBuf, why: String },
    /// A field of the keyframe file has an unusable value (or is not a field at all).
    #[error("{}: {field}: {why}", path.display())]
    Field {
        path: PathBuf,
        field: String,
        why: String,
    },
    /// A setting of the movie (size, rate, output) is unusable.
    #[error("{0}")]
    Settings(String),
    /// The movie asks for more than a limit allows (frame size, frame count).
    #[error("{0}")]
    TooLarge(String),
    /// `resume` found a movie started with other keyframes or settings, or none to resume.
    #[error("{}: {why}", path.display())]
    Resume { path: PathBuf, why: String },
    /// A frame could not be rendered.
    #[error("frame {index} ({}): {source}", path.display())]
    Frame {
        index: u64,
        path: PathBuf,
        source: crate::ViewError,
    },
    /// A frame could not be written.
    #[error("frame {index} ({}): {why}", path.display())]
    WriteFrame {
        index: u64,
        path: PathBuf,
        why: String,
    },
    /// ffmpeg is not installed.
    #[error("{0}")]
    FfmpegMissing(String),
    /// ffmpeg failed; the message names the frame and keeps ffmpeg's own words.
    #[error("{0}")]
    Ffmpeg(String),
}
