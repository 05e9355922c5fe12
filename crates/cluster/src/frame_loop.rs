//! The wall's frame loop, the same on every rank (seed §4.2): the master takes the newest scene
//! revision from its [`SceneFeed`], chooses one quality for every tile, and broadcasts both
//! ([`WallMessage`], serde JSON bytes); every rank renders its tiles through the frame service
//! ([`FrameService::draw`], one render per eye), packs the eyes into each tile's picture (a
//! tile shared by several ranks: each renders a strip of it and sends it to the tile's first
//! rank, which puts the tile together), and
//! meets the others at the swap barrier: its report (did it render, what reading and rendering
//! took) goes to the master, which answers every rank with one verdict. Then each presents —
//! writes `tile-<id>/frame_NNNN.png` and logs the revision it presented — and reports its
//! sync and present times. A rank that fails stops every rank, each with an error; a rank that
//! does not answer the master in time is named by it, and the job ends (`MPI_Abort`).
//!
//! Quality: while the scene changes (a revision is already waiting when a frame ends) frames
//! are rendered at the interactive quality that the adaptive controller predicts to fit the
//! scene's target frame time from the *slowest* rank's render times; once the scene is quiet
//! for `refine_after`, the same revision is refined up the progressive sequence to full quality.
//! A revision that arrives on a quiet wall renders at full quality at once.

use crate::layout::{Output, Tile, Wall, join_strips, pack_eyes};
use crate::sortlast::{DEFAULT_RADIX, ReadyReport, ready_together};
use crate::{Fabric, SortLastRank, WallError, composite_bricks};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};
use voltile_protocol::SceneState;
use voltile_render::{AdaptiveQuality, Frame, Overlays, Quality, progressive_sequence};
use voltile_view::FrameService;

/// What the master broadcasts before each frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum WallMessage {
    /// Render and present `state` (scene revision `rev`) as frame number `frame`, at the
    /// quality the master chose (the same on every tile, so none is sharper than its
    /// neighbour); `refined`: that quality is the revision's full one.
    Frame {
        rev: u64,
        frame: u64,
        image_scale: f32,
        samples_per_voxel: f32,
        refined: bool,
        state: Box<SceneState>,
    },
    /// No more revisions: every rank ends without an error.
    Stop,
    /// The master stopped the wall (its scene could not be read, a rank could not present):
    /// every rank ends with this error.
    Abort { why: String },
}

/// What a [`SceneFeed`] has for the master.
#[derive(Debug, Clone, PartialEq)]
pub enum FeedPoll {
    /// The newest revision not taken yet (older ones that were never taken are skipped), and
    /// when the feed received it (the start of its event → present time).
    Revision {
        rev: u64,
        state: Box<SceneState>,
        at: Instant,
    },
    /// Nothing new within the wait.
    Nothing,
    /// No revision will come any more.
    End,
}

/// Where the master's revisions come from: a scene file ([`OneScene`]), or the scene
/// WebSocket of a running server (`voltile wall --scene URL`, in the binary: this crate knows
/// no HTTP).
pub trait SceneFeed {
    /// The newest revision not taken yet, waiting at most `wait` for one. An error is a
    /// message naming what failed; it stops the wall.
    fn poll(&mut self, wait: Duration) -> Result<FeedPoll, String>;
    /// The master's record of a frame it presented, for whoever the feed comes from (a
    /// server shows it); must not block. No default: a feed that wraps another passes it on.
    fn report(&mut self, frame: &FrameLog);
}

/// One scene revision (or the error reading it), then the end: `voltile wall --scene-file`.
#[derive(Debug)]
pub struct OneScene(pub Option<Result<(u64, SceneState), String>>);

impl SceneFeed for OneScene {
    /// A scene file has nobody to tell.
    fn report(&mut self, _frame: &FrameLog) {}

    fn poll(&mut self, _wait: Duration) -> Result<FeedPoll, String> {
        match self.0.take() {
            None => Ok(FeedPoll::End),
            Some(Ok((rev, state))) => Ok(FeedPoll::Revision {
                rev,
                state: Box::new(state),
                at: Instant::now(),
            }),
            Some(Err(why)) => Err(why),
        }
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

/// How this rank renders and presents, and when the master stops.
#[derive(Debug, Clone, Copy)]
pub struct RankSettings<'a> {
    /// The folder of the frames (`tile-<id>/` under it, and the master's `wall-timings.jsonl`):
    /// every tile presented is also written there. `None`: only the window tiles are
    /// presented (a PNG tile is then an error).
    pub frames_dir: Option<&'a Path>,
    /// The master's timings log (a line per frame, [`TIMINGS_LOG`]); `None`: the one in
    /// `frames_dir`, if any.
    pub timings_log: Option<&'a Path>,
    /// `None`: the viewer's overlays.
    pub overlays: Option<Overlays>,
    /// Print a line per present on stderr (and the master's status line).
    pub log: bool,
    /// How long the master waits for a rank at the swap barrier and after presenting, beyond
    /// twice the longer of its own time for that step and the slowest rank's last frame,
    /// before it names the rank and ends the job.
    pub rank_timeout: Duration,
    /// After an interactive frame, how long the scene must stay quiet before it is refined.
    pub refine_after: Duration,
    /// The master stops once it has presented a revision ≥ this one at full quality.
    pub exit_after_revision: Option<u64>,
    /// The master stops after this many presents.
    pub max_presents: Option<u64>,
    /// Sort-last: every rank renders its brick of the volume for every tile, and the bricks
    /// are composited onto each tile's display rank ([`composite_tiles`]) instead of each rank
    /// rendering its own tiles from all of the data.
    pub distributed: bool,
}

impl<'a> RankSettings<'a> {
    /// Frames into `frames_dir`, logged, with the defaults: the viewer's overlays, 10 s of
    /// rank timeout, 150 ms of quiet before refining, no stop before the feed ends.
    pub fn new(frames_dir: &'a Path) -> RankSettings<'a> {
        RankSettings {
            frames_dir: Some(frames_dir),
            timings_log: None,
            overlays: None,
            log: true,
            rank_timeout: Duration::from_secs(10),
            refine_after: Duration::from_millis(150),
            exit_after_revision: None,
            max_presents: None,
            distributed: false,
        }
    }
}

/// What one rank presented: (revision, frame number) in order.
pub type Presented = Vec<(u64, u64)>;

/// The frame service a rank renders a state with (built by the caller over its data, e.g.
/// for the state's dataset); an error is a message naming what failed.
pub type ServiceFor<'a> = dyn FnMut(&SceneState) -> Result<Arc<FrameService>, String> + 'a;

pub use voltile_protocol::RankTimings;

/// A rank's report to the master, at the swap barrier and after presenting.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Report {
    error: Option<String>,
    timings: RankTimings,
}

/// The master's answer at the swap barrier: the lowest rank that failed, and why.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Verdict {
    failed: Option<(usize, String)>,
}

/// The full quality of a state: the one `voltile render --scene` uses.
fn full_quality(state: &SceneState) -> Quality {
    Quality {
        image_scale: 1.0,
        samples_per_voxel: state.quality.samples_per_voxel,
    }
}

/// What the master does next.
enum Plan {
    Frame {
        rev: u64,
        state: Box<SceneState>,
        quality: Quality,
        arrived: Option<Instant>,
    },
    Stop,
    Abort(String),
}

/// The master's side of the loop: its feed, the revision shown, the refinement steps left for
/// it, and the adaptive controller fed with the slowest rank's render times.
struct Master<'f> {
    feed: &'f mut dyn SceneFeed,
    current: Option<(u64, SceneState)>,
    /// Qualities still to render for `current`, rising to its full one; empty: `current` was
    /// presented at full quality.
    steps: Vec<Quality>,
    last_interactive: bool,
    adaptive: Option<AdaptiveQuality>,
    ended: bool,
    /// Sort-last ([`RankSettings::distributed`]): bricks render at image scale 1 only, so
    /// every quality planned has it (interactive frames save by samples per voxel alone).
    distributed: bool,
}

impl Master<'_> {
    fn controller(&mut self, state: &SceneState) -> &mut AdaptiveQuality {
        AdaptiveQuality::retarget(
            &mut self.adaptive,
            state.quality.target_ms / 1e3,
            full_quality(state),
        )
    }

    /// A new revision: at full quality on a quiet wall, at the interactive quality while the
    /// scene changes (`busy`: it was waiting when the last frame ended).
    fn take(&mut self, rev: u64, state: Box<SceneState>, at: Instant, busy: bool) -> Plan {
        let full = full_quality(&state);
        let quality = if busy && state.quality.adaptive {
            let q = self.controller(&state).choose();
            self.drawable(q)
        } else {
            full
        };
        self.steps = if quality == full {
            Vec::new()
        } else {
            let mut steps: Vec<Quality> = progressive_sequence(full)
                .into_iter()
                .map(|s| self.drawable(s))
                .filter(|s| s.cost() > quality.cost())
                .collect();
            steps.dedup();
            steps
        };
        self.last_interactive = quality != full;
        self.current = Some((rev, (*state).clone()));
        Plan::Frame {
            rev,
            state,
            quality,
            arrived: Some(at),
        }
    }

    /// `q` as this wall can draw it: at image scale 1 when it is sort-last.
    fn drawable(&self, q: Quality) -> Quality {
        if self.distributed {
            Quality {
                image_scale: 1.0,
                ..q
            }
        } else {
            q
        }
    }

    /// Polls the feed; `Err` is the plan that stops the wall (an error), `Ok(None)` nothing.
    fn poll(&mut self, wait: Duration) -> Result<Option<(u64, Box<SceneState>, Instant)>, Plan> {
        if self.ended {
            return Ok(None);
        }
        match self.feed.poll(wait) {
            Ok(FeedPoll::Revision { rev, state, at }) => Ok(Some((rev, state, at))),
            Ok(FeedPoll::Nothing) => Ok(None),
            Ok(FeedPoll::End) => {
                self.ended = true;
                Ok(None)
            }
            Err(why) => Err(Plan::Abort(why)),
        }
    }

    fn next(&mut self, presents: u64, s: &RankSettings<'_>) -> Plan {
        if s.max_presents.is_some_and(|m| presents >= m) {
            return Plan::Stop;
        }
        let settled = self.steps.is_empty();
        if settled
            && let (Some(n), Some((rev, _))) = (s.exit_after_revision, &self.current)
            && *rev >= n
        {
            return Plan::Stop;
        }
        // A revision waiting already: the scene is changing.
        match self.poll(Duration::ZERO) {
            Err(p) => return p,
            Ok(Some((rev, state, at))) => {
                let busy = self.current.is_some();
                return self.take(rev, state, at, busy);
            }
            Ok(None) => {}
        }
        if !settled {
            // Refine once the scene has been quiet for a moment.
            if self.last_interactive {
                match self.poll(s.refine_after) {
                    Err(p) => return p,
                    Ok(Some((rev, state, at))) => return self.take(rev, state, at, true),
                    Ok(None) => {}
                }
            }
            self.last_interactive = false;
            if let Some((rev, state)) = &self.current {
                let quality = self.steps.remove(0);
                return Plan::Frame {
                    rev: *rev,
                    state: Box::new(state.clone()),
                    quality,
                    arrived: None,
                };
            }
        }
        // Quiet: wait for the next revision, a bounded wait at a time.
        loop {
            if self.ended {
                return Plan::Stop;
            }
            match self.poll(Duration::from_millis(250)) {
                Err(p) => return p,
                Ok(Some((rev, state, at))) => return self.take(rev, state, at, false),
                Ok(None) => {}
            }
        }
    }

    /// Records a frame at `quality` whose slowest rank rendered for `seconds`.
    fn record(&mut self, state: &SceneState, quality: Quality, seconds: f64) {
        self.controller(state).record(quality, seconds);
    }
}

/// The name of the master's timings log under the frames folder (JSON lines, one per frame).
pub const TIMINGS_LOG: &str = "wall-timings.jsonl";

/// Runs the wall's frame loop on this rank until the master stops it: its feed ends, or a
/// stop in `settings` is reached. Only the master's `feed` is read. Every rank must call it
/// (it is a sequence of collectives).
pub fn run_rank(
    wall: &Wall,
    fabric: &dyn Fabric,
    service_for: &mut ServiceFor<'_>,
    feed: &mut dyn SceneFeed,
    screens: &mut dyn Screens,
    settings: RankSettings<'_>,
) -> Result<Presented, WallError> {
    let (rank, world) = (fabric.rank(), fabric.size());
    wall.check_world(world)?;
    let tiles: Vec<&Tile> = wall.tiles_of(rank, world).collect();
    if settings.log {
        log_line(&format!(
            "wall rank {rank}/{world}: started, pid {}",
            std::process::id()
        ));
    }
    let mut master = (rank == 0).then(|| Master {
        feed,
        current: None,
        steps: Vec::new(),
        last_interactive: false,
        adaptive: None,
        ended: false,
        distributed: settings.distributed,
    });
    // The master's timings log, created with the first present.
    let mut timings_log: Option<std::fs::File> = None;
    let mut pending_abort = None;
    let mut presented = Vec::new();
    let mut next_frame = 0;
    let mut slowest_ms = 0.0f64;
    loop {
        // How long the master waits for the ranks at a step it took `own_ms` for itself.
        let timeout = |own_ms: f64| {
            settings.rank_timeout + Duration::from_secs_f64(2.0 * own_ms.max(slowest_ms) / 1e3)
        };
        // The master's next message, on every rank.
        let mut bytes = Vec::new();
        let mut arrived = None;
        if let Some(m) = master.as_mut() {
            let plan = match pending_abort.take() {
                Some(why) => Plan::Abort(why),
                None => m.next(presented.len() as u64, &settings),
            };
            let msg = match plan {
                Plan::Frame {
                    rev,
                    state,
                    quality,
                    arrived: at,
                } => {
                    arrived = at;
                    WallMessage::Frame {
                        rev,
                        frame: next_frame,
                        image_scale: quality.image_scale,
                        samples_per_voxel: quality.samples_per_voxel,
                        refined: quality == full_quality(&state),
                        state,
                    }
                }
                Plan::Stop => WallMessage::Stop,
                Plan::Abort(why) => WallMessage::Abort { why },
            };
            bytes = serde_json::to_vec(&msg)
                .map_err(|e| WallError::Fabric(format!("encoding the broadcast: {e}")))?;
        }
        let t_frame = Instant::now();
        fabric.broadcast(&mut bytes, timeout(0.0))?;
        let msg: WallMessage = serde_json::from_slice(&bytes)
            .map_err(|e| WallError::Fabric(format!("rank {rank}: the master's broadcast: {e}")))?;
        let (rev, frame, quality, refined, state) = match msg {
            WallMessage::Stop => return Ok(presented),
            WallMessage::Abort { why } => {
                return Err(stop_together(fabric, WallError::Master(why)));
            }
            WallMessage::Frame {
                rev,
                frame,
                image_scale,
                samples_per_voxel,
                refined,
                state,
            } => (
                rev,
                frame,
                Quality {
                    image_scale,
                    samples_per_voxel,
                },
                refined,
                state,
            ),
        };
        next_frame = frame + 1;

        // Render this rank's tiles, then the swap barrier: nobody presents unless all rendered.
        let t_render = Instant::now();
        let mut timings = RankTimings {
            rank,
            ..RankTimings::default()
        };
        let service = service_for(&state).map_err(|why| WallError::Data { rank, why });
        // The time spent moving pictures between ranks (compositing, or strips): a transfer.
        let (rendered, moved_ms) = if settings.distributed {
            let t_composite = Instant::now();
            let rendered = composite_tiles(
                wall,
                fabric,
                service,
                &state,
                quality,
                timeout(slowest_ms),
                &mut timings,
            )?;
            // Reading and rendering the bricks are counted apart.
            let all_ms = t_composite.elapsed().as_secs_f64() * 1e3;
            let composite_ms = (all_ms - timings.read_ms - timings.render_ms).max(0.0);
            timings.transfer_ms += composite_ms;
            (rendered, composite_ms)
        } else {
            let rendered = service.and_then(|frames| {
                render_tiles(
                    wall,
                    rank,
                    world,
                    &tiles,
                    &frames,
                    &state,
                    quality,
                    settings,
                    &mut timings,
                )
            });
            // The strips of tiles shared by several ranks go to the tile's display rank, even
            // when this rank could not render (it sends why), so that no rank waits in vain.
            let t_strips = Instant::now();
            let rendered = join_tiles(wall, fabric, rank, rendered, timeout(0.0))?;
            let strips_ms = t_strips.elapsed().as_secs_f64() * 1e3;
            timings.transfer_ms += strips_ms;
            (rendered, strips_ms)
        };
        // Each picture made ready for its output before the barrier (a PNG written under a
        // temporary name, a window's picture converted), so that presenting after it is only
        // the swap: a rename, a copy to the screen.
        let t_encode = Instant::now();
        let rendered = rendered.and_then(|pictures| {
            let ready = prepare_present(rank, settings.frames_dir, screens, frame, &pictures)?;
            Ok((pictures, ready))
        });
        timings.encode_ms = t_encode.elapsed().as_secs_f64() * 1e3;
        let own = t_render.elapsed().as_secs_f64() * 1e3 - moved_ms;
        let t_sync = Instant::now();
        let report = Report {
            error: rendered.as_ref().err().map(|e| e.to_string()),
            timings,
        };
        let reports = gather_reports(fabric, &report, timeout(own))?;
        let mut verdict = Vec::new();
        if let Some(m) = master.as_mut() {
            let slowest = reports
                .iter()
                .map(|r| r.timings.render_ms)
                .fold(0.0, f64::max);
            m.record(&state, quality, slowest / 1e3);
            let failed = reports
                .iter()
                .enumerate()
                .find_map(|(r, rep)| rep.error.clone().map(|why| (r, why)));
            verdict = serde_json::to_vec(&Verdict { failed })
                .map_err(|e| WallError::Fabric(format!("encoding the verdict: {e}")))?;
        }
        fabric.broadcast(&mut verdict, timeout(0.0))?;
        let verdict: Verdict = serde_json::from_slice(&verdict)
            .map_err(|e| WallError::Fabric(format!("rank {rank}: the master's verdict: {e}")))?;
        timings.sync_ms = t_sync.elapsed().as_secs_f64() * 1e3;
        if let Some((failed, _)) = verdict.failed {
            let e = match rendered {
                Err(e) => e,
                Ok((_, ready)) => {
                    for w in ready {
                        let _ = std::fs::remove_file(w.part);
                    }
                    WallError::Peer {
                        rank: failed,
                        rev,
                        this: rank,
                    }
                }
            };
            return Err(stop_together(fabric, e));
        }
        let (pictures, ready) = rendered?;

        // Present, and tell the master (a failure stops every rank at the next message).
        let t_present = Instant::now();
        let written = present(rank, screens, ready, &pictures);
        timings.present_ms = t_present.elapsed().as_secs_f64() * 1e3;
        if written.is_ok() {
            if settings.log {
                let ids: Vec<&str> = pictures.iter().map(|(t, _)| t.id.as_str()).collect();
                let ids = if ids.is_empty() {
                    "none".to_string()
                } else {
                    ids.join(", ")
                };
                let strips: Vec<&str> = tiles
                    .iter()
                    .filter(|t| world > 1 && t.display_rank() != rank)
                    .map(|t| t.id.as_str())
                    .collect();
                let strips = if strips.is_empty() {
                    String::new()
                } else {
                    format!("; strips of: {}", strips.join(", "))
                };
                log_line(&format!(
                    "wall rank {rank}/{world}: presented revision {rev} as frame {frame:04} (tiles: {ids}{strips})"
                ));
            }
            presented.push((rev, frame));
        }
        let report = Report {
            error: written.err().map(|e| e.to_string()),
            timings,
        };
        let reports = gather_reports(fabric, &report, timeout(timings.present_ms))?;
        if rank == 0 {
            if let Some((r, why)) = reports
                .iter()
                .enumerate()
                .find_map(|(r, rep)| rep.error.clone().map(|why| (r, why)))
            {
                pending_abort = Some(format!("rank {r} could not present frame {frame}: {why}"));
                continue;
            }
            let all: Vec<RankTimings> = reports.iter().map(|r| r.timings).collect();
            slowest_ms = all
                .iter()
                .map(|t| t.read_ms + t.transfer_ms + t.render_ms + t.encode_ms)
                .fold(0.0, f64::max);
            let line = FrameLog {
                frame,
                rev,
                refined,
                image_scale: quality.image_scale,
                samples_per_voxel: quality.samples_per_voxel,
                event_to_present_ms: arrived.map(|a| a.elapsed().as_secs_f64() * 1e3),
                frame_ms: t_frame.elapsed().as_secs_f64() * 1e3,
                slowest_frame_ms: slowest_ms,
                ranks: all,
            };
            if settings.log {
                log_line(&line.status());
            }
            if let Some(m) = master.as_mut() {
                m.feed.report(&line);
            }
            let log_path = match (settings.timings_log, settings.frames_dir) {
                (Some(path), _) => Some(path.to_path_buf()),
                (None, Some(dir)) => Some(dir.join(TIMINGS_LOG)),
                (None, None) => None,
            };
            if let Some(log_path) = log_path {
                let written = match timings_log.as_mut() {
                    Some(f) => line.append(f),
                    None => open_timings_log(&log_path).and_then(|mut f| {
                        let w = line.append(&mut f);
                        timings_log = Some(f);
                        w
                    }),
                };
                if let Err(why) = written {
                    pending_abort = Some(format!("writing {}: {why}", log_path.display()));
                }
            }
        }
    }
}

/// The master's record of one presented frame (a line of [`TIMINGS_LOG`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameLog {
    pub frame: u64,
    pub rev: u64,
    /// Rendered at the revision's full quality.
    pub refined: bool,
    pub image_scale: f32,
    pub samples_per_voxel: f32,
    /// From the feed receiving the revision to every rank having presented it (the first
    /// frame of a revision only).
    pub event_to_present_ms: Option<f64>,
    /// From the master's broadcast of the frame to every rank having presented it.
    pub frame_ms: f64,
    /// The slowest rank's read + transfer + render + encode: its frame, up to the barrier.
    pub slowest_frame_ms: f64,
    pub ranks: Vec<RankTimings>,
}

impl FrameLog {
    /// This record as the status a wall's master sends the server (`wall`: the wall's name).
    pub fn wall_status(&self, wall: &str) -> voltile_protocol::WallStatus {
        voltile_protocol::WallStatus {
            wall: wall.to_string(),
            frame: self.frame,
            rev: self.rev,
            refined: self.refined,
            image_scale: self.image_scale,
            samples_per_voxel: self.samples_per_voxel,
            frame_ms: self.frame_ms,
            slowest_frame_ms: self.slowest_frame_ms,
            event_to_present_ms: self.event_to_present_ms,
            ranks: self.ranks.clone(),
        }
    }

    /// The master's status line.
    pub fn status(&self) -> String {
        let mut s = format!(
            "wall frame {:04} revision {} ({} {:.2}× {} spv)",
            self.frame,
            self.rev,
            if self.refined { "full" } else { "interactive" },
            self.image_scale,
            self.samples_per_voxel
        );
        s += &format!(", frame {:.1} ms", self.frame_ms);
        if let Some(e) = self.event_to_present_ms {
            s += &format!(", event → present {e:.1} ms");
        }
        for t in &self.ranks {
            s += &format!(
                "; rank {}: read {:.1} render {:.1} encode {:.1} sync {:.1} present {:.1} ms",
                t.rank,
                t.read_ms + t.transfer_ms,
                t.render_ms,
                t.encode_ms,
                t.sync_ms,
                t.present_ms
            );
        }
        s
    }

    fn append(&self, f: &mut std::fs::File) -> Result<(), String> {
        use std::io::Write;
        let mut line = serde_json::to_vec(self).map_err(|e| e.to_string())?;
        line.push(b'\n');
        f.write_all(&line).map_err(|e| e.to_string())
    }
}

/// Creates (truncates) the master's timings log.
fn open_timings_log(path: &Path) -> Result<std::fs::File, String> {
    std::fs::File::create(path).map_err(|e| format!("creating it: {e}"))
}

/// Gathers every rank's report at the master (a rank that does not answer in time: the
/// master names it and ends the job, see [`Fabric::gather`]).
fn gather_reports(
    fabric: &dyn Fabric,
    report: &Report,
    timeout: Duration,
) -> Result<Vec<Report>, WallError> {
    let bytes = serde_json::to_vec(report)
        .map_err(|e| WallError::Fabric(format!("encoding a report: {e}")))?;
    fabric
        .gather(&bytes, timeout)?
        .iter()
        .map(|b| {
            serde_json::from_slice(b)
                .map_err(|e| WallError::Fabric(format!("a rank's report: {e}")))
        })
        .collect()
}

/// The pictures a rank presents, or why it cannot (the swap barrier tells the others).
type Pictures<'t> = Result<Vec<(&'t Tile, Frame)>, WallError>;

/// What a rank rendered of one of its tiles.
enum Part {
    /// The tile's picture (the rank renders all of it).
    Whole(Frame),
    /// The eye renders of the rank's strip of a tile that several ranks share
    /// ([`Tile::strip_rect`]), not packed yet.
    Strip(Vec<Frame>),
}

/// This rank's part of each of `tiles` for `state`: the picture of a tile it renders alone
/// (each eye through the frame service, packed as the tile's mode says), the eyes of its strip
/// of a tile shared with other ranks (in a job of several); adds what reading and rendering
/// took to `timings`.
#[allow(clippy::too_many_arguments)]
fn render_tiles<'t>(
    wall: &Wall,
    rank: usize,
    world: usize,
    tiles: &[&'t Tile],
    frames: &FrameService,
    state: &SceneState,
    quality: Quality,
    settings: RankSettings<'_>,
    timings: &mut RankTimings,
) -> Result<Vec<(&'t Tile, Part)>, WallError> {
    let mut out = Vec::with_capacity(tiles.len());
    for &tile in tiles {
        let t0 = Instant::now();
        let failed = |source| WallError::Render {
            rank,
            tile: tile.id.clone(),
            source,
        };
        let strip = tile.ranks.iter().position(|&r| r == rank);
        let (part, t) = match strip {
            Some(i) if world > 1 && tile.ranks.len() > 1 => {
                let rect = tile.strip_rect(i);
                let (eyes, t) = wall
                    .eyes(tile, rect, frames, state, quality, settings.overlays)
                    .map_err(failed)?;
                (Part::Strip(eyes), t)
            }
            _ => {
                let (picture, t) = wall
                    .picture(tile, frames, state, quality, settings.overlays)
                    .map_err(failed)?;
                (Part::Whole(picture), t)
            }
        };
        timings.read_ms += t.read_ms;
        timings.transfer_ms += t.transfer_ms;
        out.push((tile, part));
        let loading = t.read_ms + t.transfer_ms;
        timings.render_ms += (t0.elapsed().as_secs_f64() * 1e3 - loading).max(0.0);
    }
    Ok(out)
}

/// The pictures this rank presents, from what it `rendered`: its whole tiles as they are, and
/// each tile shared by several ranks that it displays put together from every rank's strip
/// ([`join_strips`]); the strips of tiles displayed elsewhere are sent there. The strips move
/// tile by tile in the wall's order, every rank of a tile sending to its display rank, which
/// receives them in rank order: so every send meets its receive, and no two ranks wait for
/// each other. A rank that could not render sends why instead of its strip, and its display
/// rank fails with that (the error of the lowest failing rank stops the wall at the barrier).
fn join_tiles<'t>(
    wall: &'t Wall,
    fabric: &dyn Fabric,
    rank: usize,
    rendered: Result<Vec<(&'t Tile, Part)>, WallError>,
    timeout: Duration,
) -> Result<Pictures<'t>, WallError> {
    let (mut parts, mut failure) = match rendered {
        Ok(parts) => (parts, None),
        Err(e) => (Vec::new(), Some(e)),
    };
    if fabric.size() > 1 {
        for tile in wall.tiles.iter().filter(|t| t.ranks.len() > 1) {
            let Some(i) = tile.ranks.iter().position(|&r| r == rank) else {
                continue;
            };
            let mine = parts.iter().position(|(t, _)| t.id == tile.id);
            if i > 0 {
                let bytes = match (mine.map(|m| &parts[m].1), &failure) {
                    (Some(Part::Strip(eyes)), _) => encode_strip(eyes),
                    (_, Some(e)) => encode_strip_error(&e.to_string()),
                    _ => encode_strip_error("it rendered no strip"),
                };
                fabric.send(tile.display_rank(), &bytes, timeout)?;
                continue;
            }
            let Some(m) = mine else {
                // This rank failed already; it still takes the strips sent to it.
                for &r in &tile.ranks[1..] {
                    fabric.receive(r, timeout)?;
                }
                continue;
            };
            let own = match parts.remove(m).1 {
                Part::Strip(eyes) => eyes,
                Part::Whole(_) => unreachable!("a shared tile is rendered in strips"),
            };
            let mut strips = vec![own];
            for (j, &r) in tile.ranks.iter().enumerate().skip(1) {
                let bytes = fabric.receive(r, timeout)?;
                match decode_strip(tile, j, &bytes) {
                    Ok(eyes) => strips.push(eyes),
                    Err(why) => {
                        failure.get_or_insert(WallError::Strip {
                            rank,
                            tile: tile.id.clone(),
                            from: r,
                            why,
                        });
                    }
                }
            }
            if strips.len() == tile.ranks.len() {
                parts.push((tile, Part::Whole(join_strips(tile, strips))));
            }
        }
    }
    if let Some(e) = failure {
        return Ok(Err(e));
    }
    // The display's pictures in the wall's order.
    let mut out: Vec<(&Tile, Frame)> = parts
        .into_iter()
        .filter_map(|(t, p)| match p {
            Part::Whole(f) => Some((t, f)),
            Part::Strip(_) => None,
        })
        .collect();
    out.sort_by_key(|(t, _)| wall.tiles.iter().position(|w| w.id == t.id));
    Ok(Ok(out))
}

/// The pictures this rank presents, sort-last: every rank renders its brick of the scene's
/// level ([`SortLastRank`]) for every eye of every tile (composite mode at image scale 1
/// without overlays, early ray termination off: what a brick can draw; the quality's samples
/// per voxel), the ranks meet ([`ready_together`]: one rank that could not render fails every
/// rank's frame with its reason), then each tile's eyes are composited by radix-k onto the
/// tile's display rank, tile by tile in the wall's order, and packed there. Adds reading and
/// rendering to `timings`. An `Err` is a failure of the fabric (the job ends).
fn composite_tiles<'t>(
    wall: &'t Wall,
    fabric: &dyn Fabric,
    service: Result<Arc<FrameService>, WallError>,
    state: &SceneState,
    quality: Quality,
    timeout: Duration,
    timings: &mut RankTimings,
) -> Result<Pictures<'t>, WallError> {
    let (rank, world) = (fabric.rank(), fabric.size());
    let mut st = state.clone();
    st.quality.samples_per_voxel = quality.samples_per_voxel;
    let failed = |tile: &str, source| WallError::Render {
        rank,
        tile: tile.to_string(),
        source,
    };
    let mut volume_bytes = 0;
    let rendered = service.and_then(|frames| {
        let sl = SortLastRank::new(&frames, &st, rank, world).map_err(|e| failed("(all)", e))?;
        let mut bricks = Vec::new();
        for tile in &wall.tiles {
            for v in wall.views(tile) {
                let b = sl
                    .render(&frames, &st, &v.view)
                    .map_err(|e| failed(&tile.id, e))?;
                timings.read_ms += b.read_ms;
                timings.render_ms += b.render_ms;
                volume_bytes = volume_bytes.max(b.volume_bytes);
                bricks.push(b);
            }
        }
        Ok(bricks)
    });
    let report = ReadyReport {
        error: rendered.as_ref().err().map(|e| e.to_string()),
        read_ms: timings.read_ms,
        render_ms: timings.render_ms,
        volume_bytes,
    };
    match ready_together(fabric, report, timeout) {
        Ok(_) => {}
        // Every rank knows; the barrier after this stops the wall with it.
        Err(e @ WallError::Failed { .. }) => return Ok(Err(rendered.err().unwrap_or(e))),
        Err(e) => return Err(e),
    }
    let mut bricks = match rendered {
        Ok(b) => b.into_iter(),
        Err(e) => return Ok(Err(e)),
    };
    let mut out = Vec::new();
    for tile in &wall.tiles {
        let mut eyes = Vec::new();
        for _ in tile.mode.eyes() {
            let Some(b) = bricks.next() else {
                return Err(WallError::Fabric("fewer bricks than views".into()));
            };
            let (frame, _) =
                composite_bricks(fabric, b, DEFAULT_RADIX, tile.display_rank(), timeout)?;
            eyes.extend(frame);
        }
        if tile.display_rank() == rank {
            out.push((tile, pack_eyes(tile.mode, eyes)));
        }
    }
    Ok(Ok(out))
}

/// A strip's eye renders as one message: a 0 byte, then each eye's RGBA rows in turn.
fn encode_strip(eyes: &[Frame]) -> Vec<u8> {
    let mut out = Vec::with_capacity(1 + eyes.iter().map(|e| e.pixels.len()).sum::<usize>());
    out.push(0);
    for e in eyes {
        out.extend_from_slice(&e.pixels);
    }
    out
}

/// A rank's word that it has no strip: a 1 byte, then why (UTF-8).
fn encode_strip_error(why: &str) -> Vec<u8> {
    let mut out = vec![1];
    out.extend_from_slice(why.as_bytes());
    out
}

/// The eyes of the `i`-th strip of `tile` from its message (or the sender's reason).
fn decode_strip(tile: &Tile, i: usize, bytes: &[u8]) -> Result<Vec<Frame>, String> {
    let rect = tile.strip_rect(i);
    let eyes = tile.mode.eyes().len();
    let size = rect.width as usize * rect.height as usize * 4;
    match bytes.split_first() {
        Some((0, pixels)) if pixels.len() == eyes * size => Ok(pixels
            .chunks_exact(size.max(1))
            .map(|p| {
                let mut f = Frame::new(rect.width, rect.height);
                f.pixels.copy_from_slice(p);
                f
            })
            .collect()),
        Some((0, pixels)) => Err(format!(
            "{} bytes of pixels, expected {} ({} eye(s) of {}×{})",
            pixels.len(),
            eyes * size,
            eyes,
            rect.width,
            rect.height
        )),
        Some((1, why)) => Err(String::from_utf8_lossy(why).into_owned()),
        _ => Err("a message that is not a strip".to_string()),
    }
}

/// The file of frame `frame` of tile `id` under `dir`.
pub fn frame_path(dir: &Path, id: &str, frame: u64) -> PathBuf {
    dir.join(format!("tile-{id}"))
        .join(format!("frame_{frame:04}.png"))
}

/// Where a rank shows the tiles whose output is a window (the binary's windows: this crate
/// opens none).
pub trait Screens {
    /// Makes `picture` ready for the window of `tile` (before the swap barrier: converted to
    /// the window's pixels) and keeps it for [`Screens::show`]; an error is a message naming
    /// what failed (it stops the wall).
    fn prepare(&mut self, tile: &Tile, picture: &Frame) -> Result<(), String>;

    /// Shows the picture prepared for `tile` in its window and returns once it is on screen.
    fn show(&mut self, tile: &Tile) -> Result<(), String>;
}

/// A rank without windows: every tile it presents writes PNG frames.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoScreens;

impl NoScreens {
    fn none(tile: &Tile) -> String {
        format!(
            "tile {:?} is shown in a window, but this rank opened none",
            tile.id
        )
    }
}

impl Screens for NoScreens {
    fn prepare(&mut self, tile: &Tile, _picture: &Frame) -> Result<(), String> {
        Err(NoScreens::none(tile))
    }

    fn show(&mut self, tile: &Tile) -> Result<(), String> {
        Err(NoScreens::none(tile))
    }
}

/// Makes each tile's picture ready to present, before the swap barrier: the next numbered PNG
/// of its folder under `dir` (every tile, when there is a folder) written under a temporary
/// name beside it, and the picture of a window tile converted ([`Screens::prepare`]). Returns
/// the PNGs written.
fn prepare_present(
    rank: usize,
    dir: Option<&Path>,
    screens: &mut dyn Screens,
    frame: u64,
    pictures: &[(&Tile, Frame)],
) -> Result<Vec<Written>, WallError> {
    let mut ready = Vec::new();
    for (tile, picture) in pictures {
        let failed = |why: String| WallError::Present {
            rank,
            tile: tile.id.clone(),
            why,
        };
        if let Some(dir) = dir {
            let path = frame_path(dir, &tile.id, frame);
            let folder = path.parent().unwrap_or(dir);
            std::fs::create_dir_all(folder)
                .map_err(|e| failed(format!("creating {}: {e}", folder.display())))?;
            let name = path.file_name().unwrap_or_default().to_string_lossy();
            let part = folder.join(format!(".{name}.part"));
            voltile_view::save_png(picture, &part)
                .map_err(|e| failed(format!("writing the frame: {e}")))?;
            ready.push(Written {
                tile: tile.id.clone(),
                part,
                path,
            });
        }
        match tile.output {
            Output::Window { .. } => screens.prepare(tile, picture).map_err(failed)?,
            Output::PngFrames if dir.is_none() => {
                return Err(failed(
                    "its output is numbered PNG frames, and no folder was given for them".into(),
                ));
            }
            Output::PngFrames => {}
        }
    }
    Ok(ready)
}

/// A tile's PNG written under a temporary name (`part`), to be renamed to its numbered name.
struct Written {
    tile: String,
    part: PathBuf,
    path: PathBuf,
}

/// Presents what [`prepare_present`] made ready, after the swap barrier: the PNGs renamed to
/// their numbered names, the window tiles' pictures shown.
fn present(
    rank: usize,
    screens: &mut dyn Screens,
    ready: Vec<Written>,
    pictures: &[(&Tile, Frame)],
) -> Result<(), WallError> {
    for w in ready {
        std::fs::rename(&w.part, &w.path).map_err(|e| WallError::Present {
            rank,
            tile: w.tile,
            why: format!("renaming {} to {}: {e}", w.part.display(), w.path.display()),
        })?;
    }
    for (tile, _) in pictures {
        if let Output::Window { .. } = tile.output {
            screens.show(tile).map_err(|why| WallError::Present {
                rank,
                tile: tile.id.clone(),
                why,
            })?;
        }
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use voltile_core::{Dims, Spacing};

    /// While the scene changes, a sort-last wall plans its interactive frame and the steps up
    /// to full quality at image scale 1 (what a brick draws), rising in cost; a wall that is
    /// not sort-last plans a smaller image scale first.
    #[test]
    fn a_sort_last_master_plans_image_scale_1_only() {
        let d = Dims::new(64, 64, 64);
        let mut state = SceneState::for_dataset("d", d, Spacing::default(), 1, (0.0, 255.0));
        state.quality.samples_per_voxel = 2.0;
        let plan = |distributed: bool| {
            let mut feed = OneScene(None);
            let mut m = Master {
                feed: &mut feed,
                current: None,
                steps: Vec::new(),
                last_interactive: false,
                adaptive: None,
                ended: false,
                distributed,
            };
            // A slow first frame, so that the controller aims below full quality.
            m.record(&state, full_quality(&state), 2.0);
            let Plan::Frame { quality, .. } =
                m.take(2, Box::new(state.clone()), Instant::now(), true)
            else {
                panic!("not a frame");
            };
            let mut all = vec![quality];
            all.extend(m.steps.iter().copied());
            all
        };
        let plain = plan(false);
        assert!(plain[0].image_scale < 1.0, "{plain:?}");
        let sl = plan(true);
        assert!(sl.iter().all(|q| q.image_scale == 1.0), "{sl:?}");
        assert!(sl.len() >= 2 && sl[0] != full_quality(&state), "{sl:?}");
        assert!(sl.windows(2).all(|w| w[1].cost() > w[0].cost()), "{sl:?}");
        assert_eq!(sl.last(), Some(&full_quality(&state)));
    }
}
