//! The progressive frame loop of one view ([`stream_frames`]): it watches the view's latest
//! [`FrameRequest`] (a `watch` channel, so stale requests are coalesced, never queued) and
//! answers each with frames on an `mpsc` channel of capacity one (at most one frame per view
//! is rendered or waiting to be sent at any time).
//!
//! For each request: one frame at the quality the adaptive controller chooses. During a drag
//! (a continuous event) that is the interactive frame (JPEG), aimed at the scene's target frame
//! time, and the final refinement (PNG, full quality) follows once requests stop for
//! `refine_after` (the interactive pixels re-encoded when they are full quality already).
//! After a discrete event (a key press, a lens placed) with nothing else queued, it is the
//! `settled` frame: at full quality, as PNG and final, when the controller predicts that to fit
//! the roam budget after loading the volumes; otherwise at the best quality that fits, and the
//! final refinement follows at once. After the lens moved, the next position in the same
//! direction and, once the final frame is out and the user pauses, the six neighbours are
//! prefetched in the background ([`crate::prefetch`]); after the time step moved, the next
//! steps in the same direction.
//!
//! On a slow link ([`StreamSettings::lens_wait`]) a frame waits at most that long for a lens
//! that is not in memory: the lens is read in the background (one read at a time per view),
//! slab by slab from its middle out, and a frame goes out marked incomplete that shows the
//! slabs that have arrived as its lens, in front of the coarser context that stands in for the
//! rest ([`crate::partial`]; the context alone before the first slab). Every `lens_wait` while
//! more arrives, another such frame; the complete frame follows as soon as the whole lens has
//! arrived (or the next request is answered instead).

use crate::ViewError;
use crate::pool::WorkPool;
use crate::prefetch::Ahead;
use crate::service::{FrameService, LensNeed, Rendered, encode};
use crate::source::SourceDataset;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use voltile_core::Region;
use voltile_protocol::{
    FrameFormat, FrameHeader, PROTOCOL_VERSION, SceneState, StageTimings, ViewSpec, encode_frame,
};
use voltile_render::{AdaptiveQuality, Quality};

/// A request for a frame: the state to show and the view to show it in.
#[derive(Debug, Clone)]
pub struct FrameRequest {
    pub rev: u64,
    pub state: Arc<SceneState>,
    pub view: ViewSpec,
    /// Caused by an event of a drag stream (refine only once the stream pauses).
    pub continuous: bool,
    /// When the change that asks for it was applied.
    pub at: Instant,
}

/// What the loop hands to the transport.
#[derive(Debug)]
pub enum FrameOut {
    /// A binary frame message ([`voltile_protocol::encode_frame`]).
    Frame(Vec<u8>),
    /// A JSON text message: an error naming the revision, or the lens histogram.
    Text(String),
}

/// The JSON message (the lens histogram of the transfer-function editor) sent after a frame
/// whose state asks for it when the lens moved: given the state, the lens and the revision.
pub type LensHistogramFn = Arc<
    dyn Fn(Arc<SceneState>, Region, u64) -> Pin<Box<dyn Future<Output = Option<String>> + Send>>
        + Send
        + Sync,
>;

/// How one view's loop behaves.
#[derive(Clone)]
pub struct StreamSettings {
    /// Quiet time after the last change of a drag before the final refinement.
    pub refine_after: Duration,
    /// Key press → settled frame budget, in milliseconds.
    pub roam_budget_ms: f64,
    /// Sends the lens histogram after frames whose lens moved (None: never).
    pub lens_histogram: Option<LensHistogramFn>,
    /// The longest a frame waits for a lens that is not in memory before it goes out without
    /// it (then the complete frame follows once the lens is read); `None`: frames wait for
    /// their lens.
    pub lens_wait: Option<Duration>,
}

/// The background read of a lens for one view: its task, done or not.
type LensRead = tokio::task::JoinHandle<Result<(), ViewError>>;

/// Whether the lens `state` shows is in memory, after waiting at most `wait` for it: a lens
/// that is not is read in the background, unless this view's previous read is still going on
/// (one at a time per view), and the read is kept in `read`. The read goes slab by slab and
/// stops once the view's latest request shows another lens (a lens moved on is not read to
/// the end); a lens another thread is loading is waited for. A lens whose read failed counts
/// as there: the frame then reads it itself and reports the error.
async fn lens_in_memory(
    fs: &Arc<FrameService>,
    rx: &watch::Receiver<Option<FrameRequest>>,
    state: &SceneState,
    read: &mut Option<LensRead>,
    wait: Duration,
) -> bool {
    let Some((ds, ll, t, lr)) = lens_watch(fs, state) else {
        return true;
    };
    if fs.cached(ds.as_ref(), ll, t, Some(lr)).is_some() {
        return true;
    }
    if read.as_ref().is_none_or(|h| h.is_finished()) {
        let (fs2, ds2, w) = (fs.clone(), ds.clone(), rx.clone());
        let (dataset, lens) = (state.dataset.clone(), state.lens);
        *read = Some(tokio::task::spawn_blocking(move || {
            let wanted = || match &*w.borrow() {
                Some(r) => r.state.dataset == dataset && r.state.t == t && r.state.lens == lens,
                None => false,
            };
            let ds = ds2.as_ref();
            if fs2
                .build_ahead(ds, ll, t, Some(lr), &wanted, Ahead::ViewLens)?
                .is_none()
                && wanted()
            {
                // Cached or being loaded by another thread meanwhile: wait for it.
                fs2.volume(ds, ll, t, Some(lr))?;
            }
            Ok(())
        }));
    }
    if let Some(h) = read.as_mut()
        && let Ok(done) = tokio::time::timeout(wait, h).await
    {
        *read = None;
        if !matches!(done, Ok(Ok(()))) {
            return true;
        }
    }
    fs.cached(ds.as_ref(), ll, t, Some(lr)).is_some()
}

/// Where a view's lens is read from: its dataset, the lens's level, time step and region.
type LensWatch = (Arc<dyn SourceDataset>, usize, u64, Region);

/// The [`LensWatch`] of `state`; `None` when it shows no lens (or its dataset cannot be
/// opened: the frame then reports that).
fn lens_watch(fs: &FrameService, state: &SceneState) -> Option<LensWatch> {
    let ds = fs.open_scene("frame", state).ok()?;
    let (ll, lr) = fs.levels(ds.as_ref(), state).lens?;
    let t = FrameService::time_step(ds.as_ref(), state);
    Some((ds, ll, t, lr))
}

/// The render time an interactive frame of `state` aims at: the scene's target, or while it
/// plays what is left of a step at the playback rate (its most in complete-frame mode, its
/// pace at a fixed rate) once `overhead_ms` — loading and encoding, as the last frame took —
/// are taken off, times `pace` (see [`next_pace`]), so that the quality adapts to the rate
/// asked for. At least a tenth of the scene's target.
pub fn render_target_seconds(state: &SceneState, overhead_ms: f64, pace: f64) -> f64 {
    let target = state.quality.target_ms / 1e3;
    let p = &state.playback;
    if !p.playing || state.time_steps < 2 || p.rate.is_nan() || p.rate <= 0.0 {
        return target;
    }
    let left = (1.0 / p.rate - overhead_ms.max(0.0) / 1e3) * pace.clamp(MIN_PACE, 1.0);
    left.clamp(target / 10.0, target)
}

/// The least share of a step's render time [`next_pace`] goes down to.
const MIN_PACE: f64 = 0.2;

/// The share of what is left of a step that a played frame renders in, after a step that came
/// `period_s` after the one before while the rate asks for `want_s`. What the server does not
/// see of a step (the event's and the frame's way, the browser's decode and draw, another
/// program on the same cores) makes the steps come slower than the frames take; the share then
/// shrinks in proportion (by at most 30 % a step). Steps that come on time (the client waits
/// for the rate's clock) let it grow back by 5 % a step, up to 1.
pub fn next_pace(pace: f64, period_s: f64, want_s: f64) -> f64 {
    let next = if period_s > want_s {
        (pace * want_s / period_s).max(pace * 0.7)
    } else {
        pace * 1.05
    };
    next.clamp(MIN_PACE, 1.0)
}

/// Quiet time after a final frame before the lens's neighbours are prefetched.
const NEIGHBOUR_PREFETCH_IDLE: Duration = Duration::from_millis(100);

/// The lens moved by whole voxels between two states (same size, same dataset and time).
fn lens_delta(prev: &SceneState, next: &SceneState) -> Option<[i64; 3]> {
    let (a, b) = (prev.lens?, next.lens?);
    if prev.dataset != next.dataset || prev.t != next.t || a.dims() != b.dims() || a == b {
        return None;
    }
    Some(std::array::from_fn(|i| b.min[i] as i64 - a.min[i] as i64))
}

/// Time steps prefetched ahead of a playing scene (fewer when they do not fit in half the
/// render-volume cache).
const TIME_PREFETCH_STEPS: u64 = 3;

/// The time step moved by one between two states of the same dataset: +1 forward (from the
/// last step to the first too: a looping scene), −1 backward (a bounce, or stepping back). A
/// jump to another step is not playback, and prefetches nothing.
fn time_delta(prev: &SceneState, next: &SceneState) -> Option<i64> {
    let n = next.time_steps as i64;
    if prev.dataset != next.dataset || prev.t == next.t || n < 2 {
        return None;
    }
    match (next.t as i64 - prev.t as i64).rem_euclid(n) {
        1 => Some(1),
        k if k == n - 1 => Some(-1),
        _ => None,
    }
}

/// The `count` steps after `t` in playback order: `d` steps at a time, wrapping round the
/// series (a looping scene goes on at the start).
fn steps_ahead(t: u64, d: i64, n: u64, count: u64) -> Vec<u64> {
    (1..=count.min(n.saturating_sub(1)))
        .map(|k| (t as i64 + d * k as i64).rem_euclid(n as i64) as u64)
        .collect()
}

/// Whether a view that was at step `base` of `dataset` (with the lens of `lens`) still wants
/// step `target` prefetched: its latest request shows the same dataset and lens at a step no
/// further from `target`, in playback direction `d`, than `base` was (a jump elsewhere, or
/// playing the other way, makes it stale).
fn still_playing_towards(
    rx: &watch::Receiver<Option<FrameRequest>>,
    base: &SceneState,
    d: i64,
    target: u64,
) -> bool {
    let n = base.time_steps.max(1) as i64;
    let ahead = |from: u64| ((target as i64 - from as i64) * d.signum()).rem_euclid(n);
    match &*rx.borrow() {
        Some(r) => {
            r.state.dataset == base.dataset
                && r.state.lens == base.lens
                && ahead(r.state.t) <= ahead(base.t)
        }
        None => false,
    }
}

/// The scene's time moved by `d` steps: prefetch the next steps in the same direction, at
/// once, each while the view still plays towards it.
fn spawn_time_prefetch(
    fs: &Arc<FrameService>,
    rx: &watch::Receiver<Option<FrameRequest>>,
    state: &Arc<SceneState>,
    d: i64,
) {
    let (st, w) = (state.clone(), rx.clone());
    let steps = steps_ahead(state.t, d, state.time_steps, TIME_PREFETCH_STEPS);
    fs.spawn_prefetch(Duration::ZERO, move |fs| {
        let wanted = |t: u64| still_playing_towards(&w, &st, d, t);
        fs.prefetch_steps(&st, &steps, &wanted)
    });
}

/// Whether a view still wants the lens at `target` prefetched from `base`: its latest request
/// shows the same dataset and time step with the lens still where `base` has it, or at
/// `target` (the predicted press came: its frame waits for the prefetch to finish it).
fn still_wanted(
    rx: &watch::Receiver<Option<FrameRequest>>,
    base: &SceneState,
    target: &Region,
) -> bool {
    match &*rx.borrow() {
        Some(r) => {
            r.state.dataset == base.dataset
                && r.state.t == base.t
                && (r.state.lens == base.lens || r.state.lens == Some(*target))
        }
        None => false,
    }
}

/// Prefetches the next lens position (after the lens moved by `delta`) at once, while the view
/// wants it.
fn spawn_next_prefetch(
    fs: &Arc<FrameService>,
    rx: &watch::Receiver<Option<FrameRequest>>,
    state: &Arc<SceneState>,
    delta: [i64; 3],
) {
    let (st, w) = (state.clone(), rx.clone());
    fs.spawn_prefetch(Duration::ZERO, move |fs| {
        let wanted = |target: &Region| still_wanted(&w, &st, target);
        fs.prefetch_next_lens(&st, delta, &wanted)
    });
}

/// The lens arrived somewhere new and its final frame is out: prefetch its six neighbours
/// after a moment of quiet (a quick next press in the same direction, whose lens the next-lens
/// prefetch builds first, does not wait behind them), each while the view still wants it.
fn spawn_neighbour_prefetch(
    fs: &Arc<FrameService>,
    rx: &watch::Receiver<Option<FrameRequest>>,
    state: &Arc<SceneState>,
    delta: Option<[i64; 3]>,
) {
    let (st, w) = (state.clone(), rx.clone());
    fs.spawn_prefetch(NEIGHBOUR_PREFETCH_IDLE, move |fs| {
        let wanted = |target: &Region| still_wanted(&w, &st, target);
        fs.prefetch_neighbour_lenses(&st, delta, &wanted)
    });
}

/// The header of a frame of `req` rendered at `q`.
fn frame_header(
    req: &FrameRequest,
    seq: u64,
    format: FrameFormat,
    q: Quality,
    (refined, settled): (bool, bool),
    (levels, complete): ((usize, Option<usize>), bool),
    timings: StageTimings,
) -> FrameHeader {
    FrameHeader {
        protocol: PROTOCOL_VERSION,
        seq,
        rev: req.rev,
        width: req.view.width,
        height: req.view.height,
        format,
        refined,
        settled,
        image_scale: q.image_scale,
        samples_per_voxel: q.samples_per_voxel,
        context_level: levels.0,
        lens_level: levels.1,
        timings,
        complete,
    }
}

fn error_text(message: String) -> FrameOut {
    FrameOut::Text(voltile_protocol::ServerMessage::Error { message }.to_json())
}

/// Renders frames for one view until `rx` or `out` closes (see the module docs). Heavy work
/// runs on `pool` (a request that cannot get a slot in time is answered with an error message).
pub async fn stream_frames(
    fs: Arc<FrameService>,
    pool: WorkPool,
    settings: StreamSettings,
    mut rx: watch::Receiver<Option<FrameRequest>>,
    out: mpsc::Sender<FrameOut>,
) {
    let refine_after = settings.refine_after;
    let roam_budget_ms = settings.roam_budget_ms;
    let mut adaptive: Option<AdaptiveQuality> = None;
    let mut seq = 0u64;
    let mut pending: Option<FrameRequest> = None;
    let mut last_hist_lens = None;
    let mut prev_state: Option<Arc<SceneState>> = None;
    // Recent JPEG and PNG encode times, reserved out of the roam budget.
    let mut encode_ms = 10.0f64;
    let mut png_encode_ms = 10.0f64;
    // What the last frame took to load its volumes (a played step's share besides rendering).
    let mut loaded_ms = 0.0f64;
    // While the scene plays: the share of a step's render time (`next_pace`), and when the
    // last step's request came.
    let mut pace = 1.0f64;
    let mut last_step_at: Option<Instant> = None;
    let mut lens_read: Option<LensRead> = None;
    loop {
        let req = match pending.take() {
            Some(r) => r,
            None => {
                if rx.changed().await.is_err() {
                    return;
                }
                match rx.borrow_and_update().clone() {
                    Some(r) => r,
                    None => continue,
                }
            }
        };
        let prev = prev_state.replace(req.state.clone());
        let delta = prev.as_ref().and_then(|p| lens_delta(p, &req.state));
        let time_moved = prev.as_ref().and_then(|p| time_delta(p, &req.state));
        let lens_moved = req.state.lens.is_some()
            && prev.as_ref().is_some_and(|p| {
                p.lens != req.state.lens || p.dataset != req.state.dataset || p.t != req.state.t
            });
        let max = crate::best_quality(&req.state);
        let playing = req.state.playback.playing && req.state.playback.rate > 0.0;
        if !playing {
            (pace, last_step_at) = (1.0, None);
        } else if time_moved.is_some() {
            if let Some(at) = last_step_at {
                let period = req.at.saturating_duration_since(at).as_secs_f64();
                pace = next_pace(pace, period, 1.0 / req.state.playback.rate);
            }
            last_step_at = Some(req.at);
        }
        let target = render_target_seconds(&req.state, loaded_ms + encode_ms, pace);
        let a = AdaptiveQuality::retarget(&mut adaptive, target, max);
        // Settle at once after a discrete event when nothing else is queued.
        let settle = !req.continuous && !rx.has_changed().unwrap_or(true);
        let controller = a.clone();
        let (jpeg_ms, png_ms) = (encode_ms, png_encode_ms);
        let adaptive_on = req.state.quality.adaptive;
        let choose = move |t: &StageTimings| {
            if !adaptive_on {
                let format = if settle {
                    FrameFormat::Png
                } else {
                    FrameFormat::Jpeg
                };
                return (max, format);
            }
            if !settle {
                return (controller.choose(), FrameFormat::Jpeg);
            }
            let loaded = t.read_ms + t.transfer_ms;
            // Full quality when it is predicted to fit the roam budget: that frame is the
            // final one (lossless, sent once), so a press costs one render.
            if let Some(p) = controller.predict(max)
                && loaded + p * 1e3 + png_ms <= roam_budget_ms
            {
                return (max, FrameFormat::Png);
            }
            let left = roam_budget_ms - loaded - jpeg_ms;
            let mut c = controller.clone();
            c.target_seconds = (left / 1e3).max(controller.target_seconds);
            let best = c.choose();
            let format = if best == max {
                FrameFormat::Png
            } else {
                FrameFormat::Jpeg
            };
            (best, format)
        };
        // A slow link: the frame does not wait longer than `lens_wait` for its lens.
        let lens_need = match settings.lens_wait {
            Some(wait) if !req.state.playback.shows_what_is_loaded() => {
                if lens_in_memory(&fs, &rx, &req.state, &mut lens_read, wait).await {
                    LensNeed::Load
                } else {
                    LensNeed::InMemory
                }
            }
            _ => LensNeed::Load,
        };
        let Ok(permit) = out.reserve().await else {
            return;
        };
        let (fs2, r2) = (fs.clone(), req.clone());
        let res = pool
            .run("render", move || {
                let wait_ms = r2.at.elapsed().as_secs_f64() * 1e3;
                fs2.render_with(&r2.state, &r2.view, lens_need, choose)
                    .map(|mut r| {
                        r.timings.wait_ms = wait_ms;
                        r
                    })
            })
            .await
            .and_then(|r| r);
        let rendered: Rendered = match res {
            Ok(r) => r,
            Err(e) => {
                permit.send(error_text(format!("frame for rev {}: {e}", req.rev)));
                continue;
            }
        };
        let interactive = rendered.quality;
        if let Some(a) = adaptive.as_mut() {
            a.record(interactive, rendered.render_seconds);
        }
        // A settled frame at full quality went out as PNG: it is the final frame itself.
        let lens_left_out = lens_need == LensNeed::InMemory && !rendered.complete;
        let drawn_lens = rendered.lens_region;
        let settled_final =
            settle && interactive == max && rendered.format == FrameFormat::Png && !lens_left_out;
        match rendered.format {
            FrameFormat::Png => png_encode_ms = rendered.timings.encode_ms,
            FrameFormat::Jpeg => encode_ms = rendered.timings.encode_ms,
        }
        loaded_ms = rendered.timings.read_ms + rendered.timings.transfer_ms;
        let mut timings = rendered.timings;
        // The lens histogram for the transfer-function editor, when asked for.
        let mut hist_msg = None;
        if let Some(hist) = &settings.lens_histogram
            && req.state.histogram_follows_lens
            && let Some(r) = req.state.lens
            && last_hist_lens != Some((req.state.dataset.clone(), r))
        {
            let t0 = Instant::now();
            if let Some(m) = hist(req.state.clone(), r, req.rev).await {
                hist_msg = Some(m);
                last_hist_lens = Some((req.state.dataset.clone(), r));
            }
            timings.histogram_ms = t0.elapsed().as_secs_f64() * 1e3;
        }
        seq += 1;
        let levels = (
            (rendered.context_level, rendered.lens_level),
            rendered.complete,
        );
        let header = frame_header(
            &req,
            seq,
            rendered.format,
            interactive,
            (settled_final, settle),
            levels,
            timings,
        );
        permit.send(FrameOut::Frame(encode_frame(&header, &rendered.image)));
        if let Some(m) = hist_msg {
            let Ok(p) = out.reserve().await else { return };
            p.send(FrameOut::Text(m));
        }
        // Predictive fetching of the next lens position, in the background (it waits while
        // any frame is in progress, and gives up once this view wants another position).
        if let Some(d) = delta {
            spawn_next_prefetch(&fs, &rx, &req.state, d);
        }
        // Likewise the next time steps of a playing scene.
        if let Some(d) = time_moved {
            spawn_time_prefetch(&fs, &rx, &req.state, d);
        }
        if lens_left_out {
            // The lens comes later: the complete frame as soon as it has been read, unless
            // another request comes first; meanwhile, every `lens_wait`, a frame showing more
            // of it when more has arrived.
            let Some(read) = lens_read.as_mut() else {
                pending = Some(req);
                continue;
            };
            let tick = settings.lens_wait.unwrap_or(Duration::from_millis(100));
            // More has arrived than the frame showed.
            let watched = lens_watch(&fs, &req.state);
            let arrived_more = || {
                watched.as_ref().is_some_and(|(ds, ll, t, lr)| {
                    let now = fs.arrived_extent(ds.as_ref(), *ll, *t, *lr);
                    now.is_some() && now != drawn_lens
                })
            };
            let mut read_done = false;
            loop {
                tokio::select! {
                    changed = rx.changed() => {
                        if changed.is_err() {
                            return;
                        }
                        pending = rx.borrow_and_update().clone();
                        break;
                    }
                    _ = &mut *read => {
                        read_done = true;
                        pending = Some(req);
                        break;
                    }
                    _ = tokio::time::sleep(tick) => {
                        if arrived_more() {
                            pending = Some(req);
                            break;
                        }
                    }
                }
            }
            if read_done {
                lens_read = None;
            }
            continue;
        }
        if settled_final {
            if lens_moved {
                spawn_neighbour_prefetch(&fs, &rx, &req.state, delta);
            }
            continue;
        }
        if settle {
            if rx.has_changed().unwrap_or(true) {
                pending = rx.borrow_and_update().clone();
                continue;
            }
        } else {
            // Wait for quiet, then refine.
            match tokio::time::timeout(refine_after, rx.changed()).await {
                Ok(Ok(())) => {
                    pending = rx.borrow_and_update().clone();
                    continue;
                }
                Ok(Err(_)) => return,
                Err(_) => {}
            }
        }
        let Ok(permit) = out.reserve().await else {
            return;
        };
        if rx.has_changed().unwrap_or(true) {
            continue; // stale before it started
        }
        let (fs2, r2) = (fs.clone(), req.clone());
        let reuse = (interactive == max).then_some(rendered.pixels);
        let res = pool
            .run("refine", move || -> Result<_, ViewError> {
                match reuse.flatten() {
                    Some(frame) => {
                        let t0 = Instant::now();
                        let image = encode(&frame, FrameFormat::Png)?;
                        Ok((image, None, t0.elapsed().as_secs_f64() * 1e3, levels))
                    }
                    None => fs2
                        .render(&r2.state, &r2.view, |_| (max, FrameFormat::Png))
                        .map(|r| {
                            let encode_ms = r.timings.encode_ms;
                            let drawn = ((r.context_level, r.lens_level), r.complete);
                            (
                                r.image,
                                Some((r.timings, r.render_seconds)),
                                encode_ms,
                                drawn,
                            )
                        }),
                }
            })
            .await
            .and_then(|r| r);
        if rx.has_changed().unwrap_or(true) {
            continue; // stale: drop it, the next request is waiting
        }
        match res {
            Ok((image, t, encode_ms, levels)) => {
                seq += 1;
                let mut timings = t.map(|x| x.0).unwrap_or_default();
                if let (Some((_, secs)), Some(a)) = (t, adaptive.as_mut()) {
                    a.record(max, secs);
                }
                timings.encode_ms = encode_ms;
                let header = frame_header(
                    &req,
                    seq,
                    FrameFormat::Png,
                    max,
                    (true, false),
                    levels,
                    timings,
                );
                permit.send(FrameOut::Frame(encode_frame(&header, &image)));
                if lens_moved {
                    spawn_neighbour_prefetch(&fs, &rx, &req.state, delta);
                }
            }
            Err(e) => permit.send(error_text(format!(
                "refined frame for rev {}: {e}",
                req.rev
            ))),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use voltile_core::{Dims, Spacing};

    fn at(t: u64) -> SceneState {
        let mut s =
            SceneState::for_dataset("d", Dims::new(8, 8, 8), Spacing::default(), 10, (0.0, 1.0));
        s.t = t;
        s
    }

    #[test]
    fn playback_is_a_step_of_one_either_way_round_the_series() {
        assert_eq!(time_delta(&at(3), &at(4)), Some(1));
        assert_eq!(time_delta(&at(9), &at(0)), Some(1));
        assert_eq!(time_delta(&at(4), &at(3)), Some(-1));
        assert_eq!(time_delta(&at(0), &at(9)), Some(-1));
        assert_eq!(time_delta(&at(3), &at(7)), None, "a jump");
        assert_eq!(time_delta(&at(3), &at(3)), None);
        assert_eq!(steps_ahead(8, 1, 10, 3), [9, 0, 1]);
        assert_eq!(steps_ahead(1, -1, 10, 3), [0, 9, 8]);
        assert_eq!(steps_ahead(0, 1, 2, 3), [1]);
    }

    #[test]
    fn a_playing_scene_renders_within_its_step_at_the_rate_asked_for() {
        let mut s = at(0);
        s.quality.target_ms = 60.0;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        // Paused: the scene's own target, whatever loading took.
        assert!(close(render_target_seconds(&s, 30.0, 1.0), 0.060));
        s.playback.playing = true;
        s.playback.rate = 15.0;
        // 1/15 s a step, 20 ms of it loading and encoding: 46.7 ms to render.
        assert!(close(
            render_target_seconds(&s, 20.0, 1.0),
            1.0 / 15.0 - 0.020
        ));
        // Slow rates keep the scene's target; fast ones go down to a tenth of it.
        s.playback.rate = 2.0;
        assert!(close(render_target_seconds(&s, 20.0, 1.0), 0.060));
        s.playback.rate = 120.0;
        assert!(close(render_target_seconds(&s, 20.0, 1.0), 0.006));
        // One step is not a series.
        let mut one = s.clone();
        one.time_steps = 1;
        assert!(close(render_target_seconds(&one, 20.0, 1.0), 0.060));
        // At a pace of one half, half of what is left.
        s.playback.rate = 15.0;
        assert!(close(
            render_target_seconds(&s, 20.0, 0.5),
            0.5 * (1.0 / 15.0 - 0.020)
        ));
    }

    #[test]
    fn the_pace_follows_the_steps_that_come_late_and_recovers_when_they_come_on_time() {
        let want = 1.0 / 15.0;
        // A step 25 % late: the share shrinks by that much; one twice as late by at most 30 %.
        assert!((next_pace(1.0, want * 1.25, want) - 0.8).abs() < 1e-12);
        assert!((next_pace(1.0, want * 2.0, want) - 0.7).abs() < 1e-12);
        // On time (or early: a step made up for a late one): it grows back by 5 % a step, to 1
        // at most.
        assert!((next_pace(0.5, want, want) - 0.525).abs() < 1e-12);
        assert!((next_pace(0.5, want * 0.8, want) - 0.525).abs() < 1e-12);
        assert_eq!(next_pace(0.97, want, want), 1.0);
        // Never below a fifth, however late.
        let mut p = 1.0;
        for _ in 0..50 {
            p = next_pace(p, 1.0, want);
        }
        assert_eq!(p, MIN_PACE);
        // Steps of 40 ms besides 40 ms of rendering at full share: the pace settles where they
        // keep to the rate, on average within 1 % (the clock never lets one come early).
        let (mut p, fixed, per_share): (f64, f64, f64) = (1.0, 0.040, 0.040);
        let mut periods = Vec::new();
        for _ in 0..200 {
            let period = (fixed + per_share * p).max(want);
            periods.push(period);
            p = next_pace(p, period, want);
        }
        let mean = periods[100..].iter().sum::<f64>() / 100.0;
        assert!(
            mean < want * 1.01,
            "steps of {mean} s on average, at pace {p}"
        );
    }
}
