//! `voltile-view` is Voltile's frame service: the one loop from a scene to frames. Its input
//! is a scene state ([`voltile_protocol::SceneState`]), one view
//! ([`voltile_protocol::ViewSpec`]: an image size, an optional tile of a larger virtual frame,
//! an eye) and a [`DataSource`]; its output is encoded frames with stage timings. The server
//! streams them to browsers, `voltile render` writes them to files, and the wall ranks and the
//! movie renderer build on the same service — none of them has a render loop of its own.
//!
//! - [`FrameService`] (`service`): picks the levels a state shows (the scene's choice, or the
//!   finest level under the context and lens budgets), loads them as render volumes through
//!   the data source into a bounded, load-once [`VolumeCache`] (a moved lens reuses its
//!   overlap with the previous one), maps the state onto the renderer's settings, renders the
//!   view's tile and eye and encodes the pixels.
//! - [`stream_frames`] (`stream`): the progressive loop of one view — the adaptive quality
//!   controller, interactive frames during drags, the settled / final frames of a roam step,
//!   the refinement — with at most one frame per view in flight.
//! - `prefetch`: predictive lens prefetch (the next position, then the six neighbours), in
//!   steps that wait while any frame loads or renders ([`FrameGate`]).
//! - [`first_state`] (`first`): the state a new scene of a dataset starts from (its first
//!   look: a transfer function from its histograms, the front camera).
//! - [`WorkPool`] (`pool`): a bounded pool for blocking work with a queue timeout.
//! - [`movie`]: keyframed movies — the keyframe file, interpolation between keyframes (the
//!   camera on an orbit), and the frame loop that renders every frame through
//!   [`FrameService::draw`] into PNGs or an MP4 (ffmpeg), resumably.
//!
//! The data comes through a trait so that a store, an HTTP data server or a test can feed the
//! service; the store implements it here. This crate knows no transport: no HTTP, no
//! WebSocket, no MPI.

mod cache;
mod error;
mod first;
mod gate;
mod locks;
pub mod movie;
mod partial;
mod pool;
mod prefetch;
mod seen;
mod service;
mod source;
mod stream;

pub use cache::{VolumeCache, VolumeKey};
pub use error::ViewError;
pub use first::{first_camera, first_state};
pub use gate::{FrameActive, FrameGate};
pub use pool::WorkPool;
pub use seen::{ChunkSet, SEEN_MARGIN_VOXELS};
pub use service::{
    ContextLoad, Drawn, FrameCacheStats, FrameLevels, FrameLimits, FrameService, LensNeed,
    Rendered, best_quality, default_stereo, encode, render_view, save_png, scene_overlays,
    settings, view_stereo,
};
pub use source::{DataSource, SourceDataset};
pub use stream::{FrameOut, FrameRequest, LensHistogramFn, StreamSettings, stream_frames};
