//! `voltile render --distributed`: the ranks' loop of a sort-last render (the work is
//! `voltile_cluster`'s: [`SortLastRank`], `ready_together`, `composite_bricks`). Every rank
//! prepares the same scene from the same arguments, agrees on the start, and per frame
//! renders its brick, meets the others (bounded), composites; rank 0 writes the PNG and prints
//! the frame's times.

use super::RenderArgs;
use anyhow::{Result, bail};
use std::path::Path;
use std::time::{Duration, Instant};
use voltile_cluster::{ReadyReport, SortLastRank, WallError, log_line};
use voltile_core::Dims;
use voltile_core::camera::Camera;
use voltile_protocol::{SceneState, ViewSpec};
use voltile_view::FrameService;

/// Runs this rank's part; `camera_at(turn)` is the camera of each frame, `levels` the
/// dataset's level dims (for the first line).
pub(super) fn run(
    a: &RenderArgs,
    state: &SceneState,
    frames: &FrameService,
    view: &ViewSpec,
    camera_at: &dyn Fn(f64) -> Camera,
    quiet: bool,
    levels: &[Dims],
) -> Result<()> {
    let fabric = crate::cmd_wall::fabric()?;
    let (rank, size) = (fabric.rank(), fabric.size());
    let setup = SortLastRank::new(frames, state, rank, size).map_err(|e| format!("{e:#}"));
    let sl = voltile_cluster::start_together(fabric.as_ref(), setup)?;
    if rank == 0 && !quiet {
        let b = sl.brick();
        log_line(&format!(
            "{}: sort-last over {size} rank(s), level {} ({}), rank 0's brick {} ({})",
            state.dataset,
            sl.level(),
            levels
                .get(sl.level())
                .map_or_else(String::new, ToString::to_string),
            b,
            b.dims()
        ));
    }
    let paths: Vec<(std::path::PathBuf, f64)> = match a.turntable {
        None => vec![(a.output.clone(), 0.0)],
        Some(0) => bail!("--turntable needs at least 1 frame"),
        Some(n) => {
            if rank == 0 {
                std::fs::create_dir_all(&a.output)
                    .map_err(|e| anyhow::anyhow!("creating {}: {e}", a.output.display()))?;
            }
            (0..n)
                .map(|i| {
                    (
                        a.output.join(format!("frame_{i:04}.png")),
                        i as f64 / n as f64,
                    )
                })
                .collect()
        }
    };
    // The slowest rank's read + render time of the last frame (every rank learns it at the
    // meeting): the next meeting may wait that long for it.
    let mut slowest = Duration::ZERO;
    for (i, (path, turn)) in paths.iter().enumerate() {
        let mut st = state.clone();
        st.camera = camera_at(*turn);
        let rendered = sl.render(frames, &st, view);
        let report = match &rendered {
            Ok(r) => ReadyReport {
                error: None,
                read_ms: r.read_ms,
                render_ms: r.render_ms,
                volume_bytes: r.volume_bytes,
            },
            Err(e) => ReadyReport {
                error: Some(format!("{e}")),
                read_ms: 0.0,
                render_ms: 0.0,
                volume_bytes: 0,
            },
        };
        let own = Duration::from_secs_f64((report.read_ms + report.render_ms).max(0.0) / 1e3);
        let wait = a.rank_timeout + 2 * own.max(slowest);
        let met = match voltile_cluster::ready_together(fabric.as_ref(), report, wait) {
            Ok(m) => m,
            Err(e @ WallError::Failed { .. }) => {
                // Every rank knows; rank 0 says why, then all stop together.
                if rank == 0 {
                    log_line(&format!("error: {e}"));
                }
                let _ = fabric.first_failure(false);
                return Err(WallError::Reported(Box::new(e)).into());
            }
            Err(e) => return Err(e.into()),
        };
        slowest = Duration::from_secs_f64(met.slowest_ms.max(0.0) / 1e3);
        let reports = met.reports;
        fault_points(rank);
        let brick = rendered?;
        let t0 = Instant::now();
        let (frame, stats) =
            voltile_cluster::composite_bricks(fabric.as_ref(), brick, a.radix, 0, a.rank_timeout)?;
        let composite_ms = t0.elapsed().as_secs_f64() * 1e3;
        if let Some(frame) = frame {
            voltile_view::save_png(&frame, path)
                .map_err(|e| anyhow::anyhow!("writing the image: {e}"))?;
            let (worst, render_ms) = reports
                .iter()
                .enumerate()
                .map(|(r, rep)| (r, rep.render_ms))
                .fold((0, 0.0f64), |m, x| if x.1 > m.1 { x } else { m });
            let read_ms = reports.iter().map(|r| r.read_ms).fold(0.0f64, f64::max);
            let held = reports.iter().map(|r| r.volume_bytes).max().unwrap_or(0);
            if !quiet {
                log_line(&format!(
                    "sort-last frame {i:04}: {size} ranks, read {read_ms:.1} ms, render \
                     {render_ms:.1} ms (slowest: rank {worst}), composite {composite_ms:.2} ms \
                     (rank 0 sent {} KiB), at most {held} bytes of volume per rank → {}",
                    stats.bytes_sent / 1024,
                    show(path)
                ));
            }
        }
    }
    Ok(())
}

fn show(p: &Path) -> String {
    p.display().to_string()
}

/// Test-only faults (`VOLTILE_FAULT`, the binary's test builds): a rank that dies or hangs
/// after the meeting, when the others are compositing.
fn fault_points(rank: usize) {
    voltile_store::fault::point(&format!("sort-last:rank-{rank}-dies-compositing"));
    if voltile_store::fault::armed(&format!("sort-last:rank-{rank}-hangs-compositing")) {
        loop {
            std::thread::sleep(Duration::from_secs(3600));
        }
    }
}
