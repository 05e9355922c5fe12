//! `voltile-cluster` drives walls: tiled displays and passive-stereo projector pairs, one or
//! many processes (MPI ranks) rendering parts of one picture (seed §3.4, §4.2).
//!
//! - `config`: the wall file (TOML, [`read_wall`]) — a grid with mullions, or a list of tiles
//!   placed in pixels or millimetres; the rank of each tile; per-tile stereo modes; the eye
//!   separation and focal distance — validated into one model, with errors that name the file
//!   and the field.
//! - `layout`: that model ([`Wall`], [`Tile`], [`StereoMode`]) and its math: the virtual frame
//!   spans the wall mullions included and each tile shows its own rectangle of it (so the
//!   picture is hidden behind a mullion, not squeezed); each tile becomes one [`ViewSpec`] per
//!   eye ([`Wall::views`]) and the eyes are packed into its picture ([`pack_eyes`]).
//! - `frame_loop`: the frame loop every rank runs ([`run_rank`]): the master takes the newest
//!   scene revision from its [`SceneFeed`] (a scene file, or in the binary a server's scene
//!   WebSocket), chooses one quality for all tiles from the slowest rank's render times
//!   (interactive while the scene changes, then refined) and broadcasts it; every rank renders
//!   its tiles through the frame service ([`voltile_view::FrameService::draw`] — walls have no
//!   render loop of their own), or its strip of a tile that several ranks share (the strips go
//!   to the tile's first rank, which puts it together, [`join_strips`]), meets the others at the swap barrier (its report and stage
//!   timings to the master, the master's verdict back; a rank that does not answer in time is
//!   named and the job ends), presents (numbered PNG frames, and windows through the caller's
//!   [`Screens`]) and logs the revision it
//!   presented; the master logs every rank's stage timings ([`FrameLog`]).
//! - `fabric`: the collectives the loop needs ([`Fabric`]); [`SingleProcess`] renders every
//!   tile in one process, and the `mpi` feature adds `MpiFabric` (rsmpi). Without the feature
//!   this crate does not link MPI, so a plain `cargo build` needs no MPI installed.
//!
//! - `sortlast`: sort-last (data-parallel) compositing: every rank renders its brick of the
//!   volume ([`voltile_render::render_brick`]) and [`composite_radix_k`] composites the
//!   bricks' images in visibility order over the fabric's point-to-point messages, gathering the frame
//!   on rank 0; [`ready_together`] is the bounded meeting before it. `distributed`: one
//!   rank of `voltile render --distributed` ([`SortLastRank`]: the level, the kd split, this
//!   rank's brick read alone through the frame service, [`composite_bricks`]).
//!
//! It knows no HTTP and no store: the caller hands it a frame service over its data and a
//! scene feed.
//!
//! [`ViewSpec`]: voltile_protocol::ViewSpec

mod config;
mod distributed;
mod error;
mod fabric;
mod frame_loop;
mod layout;
#[cfg(feature = "mpi")]
mod mpi_fabric;
mod sortlast;

pub use config::{parse_wall, read_wall, wall_name};
pub use distributed::{RenderedBrick, SortLastRank, composite_bricks};
pub use error::WallError;
pub use fabric::{Fabric, SingleProcess};
pub use frame_loop::{
    FeedPoll, FrameLog, NoScreens, OneScene, Presented, RankSettings, RankTimings, SceneFeed,
    Screens, ServiceFor, TIMINGS_LOG, WallMessage, frame_path, log_line, run_rank, start_together,
    stop_together,
};
pub use layout::{Output, Screen, StereoMode, Tile, TileView, Wall, join_strips, pack_eyes};
#[cfg(feature = "mpi")]
pub use mpi_fabric::MpiFabric;
pub use sortlast::{
    DEFAULT_RADIX, Meeting, ReadyReport, SwapStats, composite_radix_k, radix_rounds, ready_together,
};
