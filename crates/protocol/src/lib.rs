//! `voltile-protocol` owns the wire vocabulary spoken between the Voltile server, the cluster
//! nodes and the clients (browser viewer, transfer-function editor, scripts): the shared
//! [`SceneState`], the [`SceneEvent`]s that change it, the [`ClientMessage`] / [`ServerMessage`]
//! JSON envelopes of a scene WebSocket, the binary frame message ([`FrameHeader`] +
//! image bytes, see [`encode_frame`]) and the binary framing of a region of voxels
//! ([`RegionHeader`], [`encode_region`]).
//!
//! Everything is plain serde data, versioned by [`PROTOCOL_VERSION`]; JSON messages are tagged
//! enums (`{"type": "rotate", ...}`) with kebab-case names. Applying an event to a state
//! ([`SceneState::apply`]) is deterministic and validates its input, so every node that applies
//! the same events in the same order holds the same state (the seed's master/slave broadcast).
//! Decoding never panics on bad bytes: it returns a [`ProtocolError`] saying what was expected.
//!
//! This crate depends on `voltile-core` only (cameras, transfer functions, regions); it must not
//! depend on the store, the renderer or any transport.

mod frame;
mod json;
mod state;
mod wall;

pub use frame::{
    FRAME_MAGIC, FrameFormat, FrameHeader, REGION_MAGIC, RegionHeader, StageTimings, decode_frame,
    decode_region, encode_frame, encode_region,
};
pub use json::whole_numbers_as_integers;
pub use state::{
    ClientMessage, ClipPlane, EXAGGERATION_RANGE, LevelChoice, MAX_CLIP_PLANES, MAX_PLAYBACK_RATE,
    MAX_VIRTUAL_FRAME_SIDE, Playback, PlaybackMode, PlaybackRepeat, QualityChoice, RenderMode,
    SceneEvent, SceneState, ServerMessage, SlicePositions, StereoSpec, ViewSpec, ViewTile,
    front_camera, stretch_camera,
};
pub use wall::{MAX_WALL_NAME, MAX_WALL_RANKS, RankTimings, WallStatus};

use thiserror::Error;

/// Version of the wire format; bumped on any incompatible change. Sent in the welcome message
/// and in every binary header.
pub const PROTOCOL_VERSION: u32 = 1;

/// Errors from decoding messages or applying events.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ProtocolError {
    /// A JSON message that does not parse as the expected type.
    #[error("malformed {what}: {why}")]
    Malformed { what: &'static str, why: String },
    /// A binary message that is too short, has the wrong magic or a bad header.
    #[error("bad {what} message: {why}")]
    Binary { what: &'static str, why: String },
    /// A well-formed event whose values are out of range for the scene.
    #[error("event {event}: {why}")]
    Invalid { event: &'static str, why: String },
}
