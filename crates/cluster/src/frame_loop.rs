//! The wall's frame loop, the same on every rank (seed §4.2): the master takes the next scene
//! revision from its [`SceneFeed`] and broadcasts it ([`WallMessage`], serde JSON bytes);
//! every rank renders its tiles through the frame service ([`FrameService::draw`], one render
//! per eye), packs the eyes into each tile's picture, waits at the swap barrier (which also
//! tells it whether every rank rendered), and presents: writes `tile-<id>/frame_NNNN.png` and
//! logs the revision it presented. A rank that fails stops every rank, each with an error and
//! none hanging: a failure before or at the barrier is known to all of them from the barrier.

use crate::layout::{Tile, Wall, pack_eyes};
use crate::{Fabric, WallError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use voltile_protocol::SceneState;
use voltile_render::{Frame, Overlays, Quality};
use voltile_view::FrameService;

/// What the master broadcasts before each frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum WallMessage {
    /// Render and present `state` (scene revision `rev`) as frame number `frame`, at the
    /// quality the master chose (the same on every tile, so none is sharper than its
    /// neighbour).
    Frame {
        rev: u64,
        frame: u64,
        image_scale: f32,
        samples_per_voxel: f32,
        state: Box<SceneState>,
    },
    /// No more revisions: every rank ends without an error.
    Stop,
    /// The master failed (its scene could not be read): every rank ends with this error.
    Abort { why: String },
}

/// Where the master's revisions come from (a scene file; later a scene WebSocket).
pub trait SceneFeed {
    /// The next revision and its state, `None` when there is no more.
    fn next_revision(&mut self) -> Result<Option<(u64, SceneState)>, String>;
}

/// One scene revision (or the error reading it), then the end: `voltile wall --scene-file`.
#[derive(Debug)]
pub struct OneScene(pub Option<Result<(u64, SceneState), String>>);

impl SceneFeed for OneScene {
    fn next_revision(&mut self) -> Result<Option<(u64, SceneState)>, String> {
        self.0.take().transpose()
    }
}

/// The start of a wall, agreed by every rank: each passes the result of its own setup (reading
/// the wall file, checking the rank count, opening its data); when any rank failed, every rank
/// stops with an error ([`stop_together`]): its own, or which rank could not start.
pub fn start_together<T, E: std::fmt::Display>(
    fabric: &dyn Fabric,
    setup: Result<T, E>,
) -> Result<T, WallError> {
    let failed = fabric.first_failure(setup.is_ok())?;
    match (setup, failed) {
        (Ok(t), None) => Ok(t),
        (Err(e), _) => Err(stop_together(fabric, WallError::Setup(e.to_string()))),
        (Ok(_), Some(r)) => Err(stop_together(
            fabric,
            WallError::PeerSetup {
                rank: r,
                this: fabric.rank(),
            },
        )),
    }
}

/// Stops this rank with `e`, which every rank knows of (a collective told them): each rank
/// logs its error line, then all meet once more, so that none exits — which makes `mpirun`
/// kill the others — before every rank has said why it stops. The result is
/// [`WallError::Reported`], not to be printed again.
pub fn stop_together(fabric: &dyn Fabric, e: WallError) -> WallError {
    log_line(&format!("error: {e}"));
    // The last meeting; a failure of it changes nothing: this rank stops anyway.
    let _ = fabric.first_failure(false);
    WallError::Reported(Box::new(e))
}

/// How this rank renders and presents.
#[derive(Debug, Clone, Copy)]
pub struct RankSettings<'a> {
    /// The folder of the frames (`tile-<id>/` under it).
    pub frames_dir: &'a Path,
    /// `None`: the viewer's overlays.
    pub overlays: Option<Overlays>,
    /// Print a line per present on stderr.
    pub log: bool,
}

/// What one rank presented: (revision, frame number) in order.
pub type Presented = Vec<(u64, u64)>;

/// The frame service a rank renders a state with (built by the caller over its data, e.g.
/// for the state's dataset); an error is a message naming what failed.
pub type ServiceFor<'a> = dyn FnMut(&SceneState) -> Result<Arc<FrameService>, String> + 'a;

/// Runs the wall's frame loop on this rank until the master's feed ends. Only the master's
/// `feed` is read; each revision renders at full quality (the scene's samples per voxel).
/// Every rank must call it (it is a sequence of collectives).
pub fn run_rank(
    wall: &Wall,
    fabric: &dyn Fabric,
    service_for: &mut ServiceFor<'_>,
    feed: &mut dyn SceneFeed,
    settings: RankSettings<'_>,
) -> Result<Presented, WallError> {
    let (rank, world) = (fabric.rank(), fabric.size());
    wall.check_world(world)?;
    let tiles: Vec<&Tile> = wall.tiles_of(rank, world).collect();
    let mut presented = Vec::new();
    let mut next_frame = 0;
    loop {
        // The master's next message, on every rank.
        let mut bytes = Vec::new();
        let mut master_error = None;
        if rank == 0 {
            let msg = match feed.next_revision() {
                Ok(Some((rev, state))) => WallMessage::Frame {
                    rev,
                    frame: next_frame,
                    image_scale: 1.0,
                    samples_per_voxel: state.quality.samples_per_voxel,
                    state: Box::new(state),
                },
                Ok(None) => WallMessage::Stop,
                Err(why) => {
                    master_error = Some(why.clone());
                    WallMessage::Abort { why }
                }
            };
            bytes = serde_json::to_vec(&msg)
                .map_err(|e| WallError::Fabric(format!("encoding the broadcast: {e}")))?;
        }
        fabric.broadcast(&mut bytes)?;
        let msg: WallMessage = serde_json::from_slice(&bytes)
            .map_err(|e| WallError::Fabric(format!("rank {rank}: the master's broadcast: {e}")))?;
        let (rev, frame, quality, state) = match msg {
            WallMessage::Stop => return Ok(presented),
            WallMessage::Abort { why } => {
                let why = master_error.unwrap_or(why);
                return Err(stop_together(fabric, WallError::Master(why)));
            }
            WallMessage::Frame {
                rev,
                frame,
                image_scale,
                samples_per_voxel,
                state,
            } => (
                rev,
                frame,
                Quality {
                    image_scale,
                    samples_per_voxel,
                },
                state,
            ),
        };
        next_frame = frame + 1;

        // Render this rank's tiles, then the swap barrier: nobody presents unless all rendered.
        let rendered = service_for(&state)
            .map_err(|why| WallError::Data { rank, why })
            .and_then(|frames| {
                render_tiles(wall, rank, &tiles, &frames, &state, quality, settings)
            });
        if let Some(failed) = fabric.first_failure(rendered.is_ok())? {
            let e = match rendered {
                Err(e) => e,
                Ok(_) => WallError::Peer {
                    rank: failed,
                    rev,
                    this: rank,
                },
            };
            return Err(stop_together(fabric, e));
        }
        let pictures = rendered?;

        // Present, and agree that every rank did.
        let written = present(rank, settings.frames_dir, frame, &pictures);
        if let Some(failed) = fabric.first_failure(written.is_ok())? {
            let e = match written {
                Err(e) => e,
                Ok(()) => WallError::Peer {
                    rank: failed,
                    rev,
                    this: rank,
                },
            };
            return Err(stop_together(fabric, e));
        }
        if settings.log {
            let ids: Vec<&str> = tiles.iter().map(|t| t.id.as_str()).collect();
            let ids = if ids.is_empty() {
                "none".to_string()
            } else {
                ids.join(", ")
            };
            log_line(&format!(
                "wall rank {rank}/{world}: presented revision {rev} as frame {frame:04} (tiles: {ids})"
            ));
        }
        presented.push((rev, frame));
    }
}

/// The pictures of `tiles` for `state`: each eye of a tile rendered through the frame
/// service, packed as the tile's mode says.
fn render_tiles<'t>(
    wall: &Wall,
    rank: usize,
    tiles: &[&'t Tile],
    frames: &FrameService,
    state: &SceneState,
    quality: Quality,
    settings: RankSettings<'_>,
) -> Result<Vec<(&'t Tile, Frame)>, WallError> {
    tiles
        .iter()
        .map(|&tile| {
            let eyes = wall
                .views(tile)
                .iter()
                .map(|v| {
                    frames
                        .draw(state, &v.view, settings.overlays, |_| quality)
                        .map(|d| d.frame)
                        .map_err(|source| WallError::Render {
                            rank,
                            tile: tile.id.clone(),
                            source,
                        })
                })
                .collect::<Result<Vec<Frame>, WallError>>()?;
            Ok((tile, pack_eyes(tile.mode, eyes)))
        })
        .collect()
}

/// The file of frame `frame` of tile `id` under `dir`.
pub fn frame_path(dir: &Path, id: &str, frame: u64) -> PathBuf {
    dir.join(format!("tile-{id}"))
        .join(format!("frame_{frame:04}.png"))
}

/// Writes each tile's picture as the next numbered PNG of its folder.
fn present(
    rank: usize,
    dir: &Path,
    frame: u64,
    pictures: &[(&Tile, Frame)],
) -> Result<(), WallError> {
    for (tile, picture) in pictures {
        let path = frame_path(dir, &tile.id, frame);
        let failed = |why: String| WallError::Present {
            rank,
            tile: tile.id.clone(),
            why,
        };
        if let Some(folder) = path.parent() {
            std::fs::create_dir_all(folder)
                .map_err(|e| failed(format!("creating {}: {e}", folder.display())))?;
        }
        voltile_view::save_png(picture, &path)
            .map_err(|e| failed(format!("writing the frame: {e}")))?;
    }
    Ok(())
}

/// Writes one line to stderr in one write, so that the lines of ranks sharing a terminal
/// (`mpirun` forwards them all) do not interleave mid-line.
pub fn log_line(line: &str) {
    use std::io::Write;
    let _ = std::io::stderr()
        .lock()
        .write_all(format!("{line}\n").as_bytes());
}
