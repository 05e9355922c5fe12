//! `voltile wall`: a wall of display tiles (`crates/cluster`, `docs/wall.md`) showing a scene:
//! one saved from the viewer (`--scene-file`), or a scene of a running `voltile serve`
//! followed live over its WebSocket (`--scene URL`, [`crate::scene_socket`]), every edit of
//! every viewer. Built with the `mpi` feature and started by `mpirun`, every rank renders its
//! own tiles; otherwise one process renders them all. Argument syntax, the store and the
//! master's feed only: the frame loop is `voltile_cluster::run_rank`.
//!
//! Tiles whose output is a window are shown in windows of this process ([`TileWindows`],
//! `voltile-window`), opened at the first picture; the master's windows are then its controls
//! ([`crate::wall_input`]) when it shows a saved scene.
//!
//! ```text
//! voltile wall docs/walls/2x2-mullions.toml --scene-file scene.json --frames out/
//! voltile wall docs/walls/desk-2x1-windows.toml --scene-file scene.json
//! mpirun -np 4 voltile wall docs/walls/2x2-mullions.toml --scene-file scene.json --frames out/
//! mpirun -np 4 voltile wall docs/walls/2x2-mullions.toml --scene http://host:8080/?scene=ID --frames out/
//! ```

use crate::cli::StoreArg;
use crate::cmd_render::{
    check_scene_dims, frame_limits, read_scene_revision, scene_path, shade_isosurfaces,
};
use crate::commands::open_store;
use crate::scene_socket::{SceneSocket, SceneUrl};
use crate::wall_input::Steered;
use anyhow::Result;
use clap::{ArgGroup, Args};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::Duration;
use voltile_cluster::{
    Fabric, FeedPoll, NoScreens, OneScene, Output, RankSettings, SceneFeed, Screens, Tile, Wall,
};
use voltile_protocol::SceneState;
use voltile_render::Frame;
use voltile_store::Store;
use voltile_view::{ContextLoad, FrameLimits, FrameService};
use voltile_window::{Input, Picture, WindowSpec, Windows};

#[derive(Debug, Args)]
#[command(group(ArgGroup::new("source").required(true).args(["scene", "scene_file"])))]
pub struct WallArgs {
    /// The wall file (TOML; see docs/wall.md).
    pub wall: PathBuf,
    /// A scene of a running `voltile serve` to follow: its WebSocket,
    /// `ws://HOST:PORT/ws/scene/ID`, or the viewer's address of it,
    /// `http://HOST:PORT/?scene=ID` (a `token=` is passed on). The master (rank 0) attaches and
    /// shows every revision until the socket closes or a stop below.
    #[arg(long, value_name = "URL")]
    pub scene: Option<String>,
    /// The scene to show: a file holding the JSON of `GET /api/scenes/ID` (or its `state`),
    /// or the ID of a scene the store's server keeps (as `voltile render --scene`). Read by
    /// the master (rank 0) only.
    #[arg(long, value_name = "FILE")]
    pub scene_file: Option<PathBuf>,
    /// The folder of the frames: `tile-<id>/frame_NNNN.png` for each tile (window tiles
    /// too), and the master's `wall-timings.jsonl`. Needed when a tile's output is "png".
    #[arg(long, value_name = "DIR")]
    pub frames: Option<PathBuf>,
    /// The master's timings log, a JSON line per frame (default: DIR/wall-timings.jsonl of
    /// --frames; without either, none).
    #[arg(long, value_name = "FILE")]
    pub timings: Option<PathBuf>,
    /// Memory budget of each rank for the loaded volumes, bytes (as `voltile render`'s).
    #[arg(long, default_value_t = 1 << 30)]
    pub memory_budget: u64,
    /// Stop once a revision ≥ REV has been presented at full quality.
    #[arg(long, value_name = "REV")]
    pub exit_after_revision: Option<u64>,
    /// Stop after N presents.
    #[arg(long, value_name = "N")]
    pub max_presents: Option<u64>,
    /// After the scene file's revision, N more, each orbiting the camera by 360/N degrees
    /// about the vertical (a turntable: the benchmark's frames, `bench/run-wall.sh`).
    #[arg(long, value_name = "N", requires = "scene_file")]
    pub turntable: Option<u64>,
    /// Seconds the master waits for a rank at the swap barrier (beyond twice its own time for
    /// the step) before it names the rank and ends the job.
    #[arg(long, value_name = "SECONDS", default_value = "10", value_parser = seconds)]
    pub rank_timeout: Duration,
    /// Milliseconds the scene must stay quiet after an interactive frame before it is refined.
    #[arg(long, value_name = "MS", default_value_t = 150)]
    pub refine_after_ms: u64,
    /// Sort-last (data-parallel; a power of two of ranks): every rank reads and ray casts only
    /// its brick of the level drawn, for every tile, and the bricks are composited onto each
    /// tile's display rank (radix-k). For data no one rank should hold. Composite mode, no
    /// lens, no overlays, no cut faces or slices in the view; always at image scale 1 (while
    /// the scene changes, fewer samples per voxel instead), early ray termination off.
    #[arg(long)]
    pub distributed: bool,
    /// Seconds the master waits for the server of `--scene` to accept and welcome it.
    #[arg(long, value_name = "SECONDS", default_value = "10", value_parser = seconds)]
    pub connect_timeout: Duration,
    #[command(flatten)]
    pub store: StoreArg,
}

/// The job's fabric: MPI when built with it (a plain process is a job of one), else one
/// process.
#[cfg(feature = "mpi")]
pub(crate) fn fabric() -> Result<Box<dyn Fabric>> {
    Ok(Box::new(voltile_cluster::MpiFabric::init()?))
}

#[cfg(not(feature = "mpi"))]
pub(crate) fn fabric() -> Result<Box<dyn Fabric>> {
    Ok(Box::new(voltile_cluster::SingleProcess))
}

/// A positive number of seconds.
pub(crate) fn seconds(s: &str) -> Result<Duration, String> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v > 0.0 && *v <= 86_400.0)
        .map(Duration::from_secs_f64)
        .ok_or_else(|| format!("{s:?}: expected seconds, a number > 0 and ≤ 86400"))
}

/// The master's feed with each revision prepared as `voltile render --scene` prepares a
/// scene: its dataset looked up in the store and checked (whenever the dataset changes),
/// isosurfaces shaded.
struct Prepared<'s> {
    inner: Box<dyn SceneFeed>,
    store: &'s Store,
    /// The scene's file or address, for the errors.
    what: PathBuf,
    checked: Option<String>,
}

impl SceneFeed for Prepared<'_> {
    fn report(&mut self, frame: &voltile_cluster::FrameLog) {
        self.inner.report(frame);
    }

    fn poll(&mut self, wait: Duration) -> Result<FeedPoll, String> {
        let (rev, mut state, at) = match self.inner.poll(wait)? {
            FeedPoll::Revision { rev, state, at } => (rev, state, at),
            other => return Ok(other),
        };
        if self.checked.as_deref() != Some(state.dataset.as_str()) {
            let path = &self.what;
            let info = self.store.info(&state.dataset).map_err(|e| {
                format!(
                    "{}: opening its dataset {}: {e}",
                    path.display(),
                    state.dataset
                )
            })?;
            check_scene_dims(path, &state, &state.dataset, &info).map_err(|e| format!("{e:#}"))?;
            self.checked = Some(state.dataset.clone());
        }
        shade_isosurfaces(&mut state);
        Ok(FeedPoll::Revision { rev, state, at })
    }
}

/// A saved scene, then `left` more revisions, each one orbit of `degrees` from the last.
struct Turntable {
    first: OneScene,
    last: Option<(u64, SceneState)>,
    left: u64,
    degrees: f64,
}

impl SceneFeed for Turntable {
    fn report(&mut self, frame: &voltile_cluster::FrameLog) {
        self.first.report(frame);
    }

    fn poll(&mut self, wait: Duration) -> Result<FeedPoll, String> {
        if let FeedPoll::Revision { rev, state, at } = self.first.poll(wait)? {
            self.last = Some((rev, (*state).clone()));
            return Ok(FeedPoll::Revision { rev, state, at });
        }
        let Some((rev, state)) = self.last.as_mut().filter(|_| self.left > 0) else {
            return Ok(FeedPoll::End);
        };
        self.left -= 1;
        let orbit = voltile_protocol::SceneEvent::Orbit {
            dx_degrees: self.degrees,
            dy_degrees: 0.0,
        };
        state.apply(&orbit).map_err(|e| format!("turntable: {e}"))?;
        *rev += 1;
        Ok(FeedPoll::Revision {
            rev: *rev,
            state: Box::new(state.clone()),
            at: std::time::Instant::now(),
        })
    }
}

/// How long a picture may take to reach the screen before the wall stops with an error.
const SHOW_TIMEOUT: Duration = Duration::from_secs(10);

/// The windows of the tiles this rank presents whose output is a window, one each, opened at
/// the first picture: every error of the setup and of the first scene comes before any window
/// opens.
struct TileWindows {
    specs: Vec<WindowSpec>,
    /// Each tile's window, by its index in `specs`.
    index: HashMap<String, usize>,
    input: Sender<(usize, Input)>,
    windows: Option<Windows>,
    /// Each window's picture converted before the swap barrier, shown after it.
    prepared: HashMap<String, Picture>,
}

impl TileWindows {
    /// The windows of rank `rank`'s window tiles (in the wall file's order), their input to
    /// `input`; `None` when it presents none.
    fn of(
        wall: &Wall,
        wall_name: &str,
        rank: usize,
        world: usize,
        input: Sender<(usize, Input)>,
    ) -> Option<TileWindows> {
        let tiles = window_tiles(wall, rank, world);
        if tiles.is_empty() {
            return None;
        }
        let specs = tiles
            .iter()
            .map(|t| {
                let (x, y) = wall.window_position(t, world);
                WindowSpec {
                    title: format!("voltile wall {wall_name}: tile {}", t.id),
                    width: t.rect.width,
                    height: t.rect.height,
                    x,
                    y,
                    fullscreen: matches!(t.output, Output::Window { fullscreen: true }),
                }
            })
            .collect();
        let index = tiles
            .iter()
            .enumerate()
            .map(|(i, t)| (t.id.clone(), i))
            .collect();
        Some(TileWindows {
            specs,
            index,
            input,
            windows: None,
            prepared: HashMap::new(),
        })
    }
}

impl Screens for TileWindows {
    fn prepare(&mut self, tile: &Tile, picture: &Frame) -> Result<(), String> {
        let converted = Picture::from_rgba(&picture.pixels, picture.width, picture.height)
            .map_err(|why| format!("tile {:?}: {why}", tile.id))?;
        self.prepared.insert(tile.id.clone(), converted);
        Ok(())
    }

    fn show(&mut self, tile: &Tile) -> Result<(), String> {
        let Some(&window) = self.index.get(&tile.id) else {
            return Err(format!("tile {:?} has no window on this rank", tile.id));
        };
        let Some(picture) = self.prepared.remove(&tile.id) else {
            return Err(format!("tile {:?} has no picture to show", tile.id));
        };
        let windows = match &mut self.windows {
            Some(w) => w,
            slot => slot.insert(
                Windows::open(self.specs.clone(), self.input.clone()).map_err(|e| e.to_string())?,
            ),
        };
        windows
            .show_picture(window, picture, SHOW_TIMEOUT)
            .map_err(|e| e.to_string())
    }
}

/// One window's input, with the window's index.
type WindowInput = (usize, Input);

/// Where the input of rank `rank`'s windows goes: the master's feed reads it (its drags and
/// keys steer a saved scene, Esc or a close stops the wall); the other ranks keep no
/// receiver, so their windows' input is dropped at once instead of piling up unread for as
/// long as the wall runs.
fn input_channel(rank: usize) -> (Sender<WindowInput>, Option<Receiver<WindowInput>>) {
    let (tx, rx) = channel();
    (tx, (rank == 0).then_some(rx))
}

/// The tiles rank `rank` presents in windows, in the wall file's order.
fn window_tiles(wall: &Wall, rank: usize, world: usize) -> Vec<Tile> {
    wall.tiles
        .iter()
        .filter(|t| world == 1 || t.display_rank() == rank)
        .filter(|t| matches!(t.output, Output::Window { .. }))
        .cloned()
        .collect()
}

/// What the wall's outputs need of the command line and of this rank's machine: a frames
/// folder for PNG tiles, an X display for this rank's window tiles.
fn check_outputs(a: &WallArgs, wall: &Wall, rank: usize, world: usize) -> Result<()> {
    if a.frames.is_none()
        && let Some(t) = wall.tiles.iter().find(|t| t.output == Output::PngFrames)
    {
        anyhow::bail!(
            "{}: tile {:?} presents numbered PNG frames (its output is \"png\"): give --frames DIR",
            a.wall.display(),
            t.id
        );
    }
    if let Some(t) = window_tiles(wall, rank, world).first() {
        voltile_window::display().map_err(|e| {
            anyhow::anyhow!(
                "{}: tile {:?} is shown in a window (rank {rank}): {e}",
                a.wall.display(),
                t.id
            )
        })?;
    }
    Ok(())
}

/// The master's feed: the scene socket it attached to at the start, or the saved scene (its
/// one revision, or the error reading it).
fn master_feed<'s>(a: &WallArgs, store: &'s Store, socket: Option<SceneSocket>) -> Prepared<'s> {
    let (inner, what): (Box<dyn SceneFeed>, PathBuf) = match (socket, &a.scene_file) {
        (Some(socket), _) => {
            let what = PathBuf::from(socket.url());
            (Box::new(socket), what)
        }
        (None, file) => {
            let path = scene_path(store, file.as_deref().unwrap_or(Path::new("")));
            let read = read_scene_revision(&path).map_err(|e| format!("{e:#}"));
            let first = OneScene(Some(read));
            let feed: Box<dyn SceneFeed> = match a.turntable {
                Some(n) => Box::new(Turntable {
                    first,
                    last: None,
                    left: n,
                    degrees: 360.0 / n.max(1) as f64,
                }),
                None => Box::new(first),
            };
            (feed, path)
        }
    };
    Prepared {
        inner,
        store,
        what,
        checked: None,
    }
}

pub fn run(a: WallArgs, quiet: bool) -> Result<()> {
    let fabric = fabric()?;
    // Every rank reads and checks the wall itself, and opens the store; all agree on the start,
    // so that a bad file or a wrong rank count stops each of them with its error.
    // The master also attaches to its scene's server here: one that does not answer stops
    // every rank before anything is rendered.
    let setup = voltile_cluster::read_wall(&a.wall)
        .map_err(anyhow::Error::from)
        .and_then(|wall| {
            wall.check_world(fabric.size())?;
            check_outputs(&a, &wall, fabric.rank(), fabric.size())?;
            Ok((wall, open_store(&a.store)?))
        })
        .and_then(|(wall, store)| {
            let socket = match (&a.scene, fabric.rank()) {
                (Some(url), 0) => {
                    let url = SceneUrl::parse(url)?;
                    let name = voltile_cluster::wall_name(&a.wall).unwrap_or_default();
                    Some(SceneSocket::connect(&url, a.connect_timeout, name)?)
                }
                _ => None,
            };
            Ok((wall, store, socket))
        })
        .map_err(|e| format!("{e:#}"));
    let (wall, store, socket) = voltile_cluster::start_together(fabric.as_ref(), setup)?;

    // One frame service per dataset (and lens presence, which sets the budgets' split).
    let mut service: Option<((String, bool), Arc<FrameService>)> = None;
    let rank = fabric.rank();
    let mut service_for = |state: &SceneState| -> Result<Arc<FrameService>, String> {
        // Test-only (`VOLTILE_FAULT`, the binary's test builds): a rank whose data is gone.
        if voltile_store::fault::armed(&format!("wall:rank-{rank}-loses-its-data")) {
            return Err(format!("fault wall:rank-{rank}-loses-its-data: no data"));
        }
        let key = (state.dataset.clone(), state.lens.is_some());
        if let Some((k, s)) = &service
            && *k == key
        {
            return Ok(s.clone());
        }
        let info = store
            .info(&state.dataset)
            .map_err(|e| format!("opening dataset {}: {e}", state.dataset))?;
        let limits = FrameLimits {
            // A rank reads only the chunks its tiles' frusta see.
            context_load: ContextLoad::Seen,
            ..frame_limits(&info, a.memory_budget, key.1).map_err(|e| e.to_string())?
        };
        let s = Arc::new(
            FrameService::new(Arc::new(store.clone()), limits).map_err(|e| e.to_string())?,
        );
        service = Some((key, s.clone()));
        Ok(s)
    };
    // This rank's windows; the master's are its controls when it shows a saved scene (a
    // scene it follows is steered from the viewers: its windows only stop the wall).
    let (input_tx, input_rx) = input_channel(rank);
    let wall_name = voltile_cluster::wall_name(&a.wall).unwrap_or_default();
    let mut windows = TileWindows::of(&wall, &wall_name, rank, fabric.size(), input_tx);
    // Only the master's feed is read; the other ranks pass an empty one.
    let mut feed: Box<dyn SceneFeed + '_> = if rank == 0 {
        let master = master_feed(&a, &store, socket);
        match (&windows, input_rx) {
            (Some(w), Some(input_rx)) => {
                let tiles = window_tiles(&wall, rank, fabric.size());
                debug_assert_eq!(tiles.len(), w.specs.len());
                Box::new(Prepared {
                    inner: Box::new(Steered {
                        inner: master.inner,
                        input: input_rx,
                        tiles,
                        frame: (wall.frame_width, wall.frame_height),
                        last: None,
                        inner_ended: false,
                        steers: a.scene.is_none(),
                    }),
                    ..master
                })
            }
            _ => Box::new(master),
        }
    } else {
        Box::new(OneScene(None))
    };
    let mut no_screens = NoScreens;
    let screens: &mut dyn Screens = match windows.as_mut() {
        Some(w) => w,
        None => &mut no_screens,
    };
    let presented = voltile_cluster::run_rank(
        &wall,
        fabric.as_ref(),
        &mut service_for,
        feed.as_mut(),
        screens,
        RankSettings {
            frames_dir: a.frames.as_deref(),
            timings_log: a.timings.as_deref(),
            overlays: None,
            log: !quiet,
            rank_timeout: a.rank_timeout,
            refine_after: Duration::from_millis(a.refine_after_ms),
            exit_after_revision: a.exit_after_revision,
            max_presents: a.max_presents,
            distributed: a.distributed,
        },
    )?;
    if !quiet && fabric.rank() == 0 {
        let frames = match &a.frames {
            Some(dir) => format!(" in {}", dir.display()),
            None => String::new(),
        };
        voltile_cluster::log_line(&format!(
            "wall: {} tiles, {} frame(s){frames}",
            wall.tiles.len(),
            presented.len(),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only the master keeps its windows' input: on another rank a drag or a key is refused at
    /// once (the window thread drops it), so nothing accumulates unread.
    #[test]
    fn only_the_masters_window_input_is_kept() {
        let key = || {
            (
                0,
                Input::Key {
                    key: voltile_window::Key::Escape,
                    shift: false,
                },
            )
        };
        let (tx, rx) = input_channel(0);
        tx.send(key()).unwrap();
        assert!(matches!(rx.unwrap().try_recv(), Ok((0, Input::Key { .. }))));
        for rank in [1, 3] {
            let (tx, rx) = input_channel(rank);
            assert!(rx.is_none());
            assert!(tx.send(key()).is_err(), "rank {rank} kept its input");
        }
    }
}
