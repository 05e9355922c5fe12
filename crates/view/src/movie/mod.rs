//! Keyframed movies: a keyframe file (TOML) in, every frame rendered at full quality through
//! the [`FrameService`](crate::FrameService) out, as numbered PNGs or an H.264 MP4.
//!
//! - `keys`: the keyframe file — its schema, [`parse_keyframes`] (text only: the fuzz target's
//!   entry), and [`KeyFile::resolve`], which turns each keyframe into a whole scene state
//!   through the scene's own events, so a keyframe is checked as the viewer checks a change.
//! - `interp`: the state at any time ([`Movie::state_at`]): the camera on an orbit about its
//!   look-at point (slerp), the lens, transfer-function widgets, clip planes, slices and the
//!   time step interpolated, discrete settings stepped.
//! - `render`: [`render_movie`], the frame loop: frames written atomically (a killed run never
//!   leaves a half frame under a frame's name), the keyframes saved beside the output so the
//!   movie documents itself, and `resume`, which renders only the frames missing and refuses
//!   keyframes or settings that differ from the saved ones.
//! - `encode`: the MP4, by Debian's `ffmpeg` as a child process fed the PNGs; an error names
//!   the frame it stopped at and leaves the PNGs.
//!
//! No transport: `voltile movie` runs it, and the server can run it as a job.

mod encode;
mod error;
mod interp;
mod keys;
mod render;

pub use encode::{check_ffmpeg, encode_mp4};
pub use error::MovieError;
pub use interp::{Key, interpolate, interpolate_camera, interpolate_tf, tf_matches};
pub use keys::{
    KeyAssets, KeyFile, KeyFrame, LensKey, MAX_MOVIE_SECONDS, ModeKey, Movie, NoLens, Orbit, TfKey,
    keyframes_from_json, orbit_camera, parse_keyframes, relative_to,
};
pub use render::{
    MAX_MOVIE_FPS, MAX_MOVIE_FRAMES, MovieOutput, MovieReport, MovieSpec, check_spec, frame_name,
    render_movie,
};
