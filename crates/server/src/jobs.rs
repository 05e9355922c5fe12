//! Derived datasets as jobs ([`Jobs`]): a crop, resample or gradient magnitude of a dataset,
//! stored under a new name through `voltile-ops`, is checked and queued at once
//! ([`Jobs::submit`], answered 202 by `POST /api/jobs`); the work runs on the compute pool and
//! each job reports its state, phase (queued, starting, computing, finishing, done / failed)
//! and progress: monotonic over all phases, 1.0 once done.

use crate::config::Limits;
use crate::error::{ApiResult, ServerError};
use crate::sync::lock;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use voltile_core::{Dims, Region};
use voltile_store::{ImportOptions, Progress, Store, validate_name};
use voltile_view::{FrameService, WorkPool};

/// Operation of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobOp {
    /// Streams a region (all time steps unless `t` is given) into a new dataset.
    Crop,
    /// Resamples a region of one time step to `dims`.
    Resample,
    /// Gradient magnitude (f32) of a region of one time step.
    Gradient,
}

/// Body of `POST /api/jobs`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    pub op: JobOp,
    pub source: String,
    pub output: String,
    #[serde(default)]
    pub level: usize,
    #[serde(default)]
    pub t: Option<u64>,
    /// `x0,y0,z0:x1,y1,z1` in voxels of `level`; default the whole level.
    #[serde(default)]
    pub region: Option<String>,
    /// Target dims of a resample, `[x, y, z]`.
    #[serde(default)]
    pub dims: Option<[u64; 3]>,
    #[serde(default)]
    pub overwrite: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
}

/// Phases of a job, in order.
const PHASES: [&str; 6] = [
    "queued",
    "starting",
    "computing",
    "finishing",
    "done",
    "failed",
];
const QUEUED: u8 = 0;
const STARTING: u8 = 1;
const COMPUTING: u8 = 2;
const FINISHING: u8 = 3;
const DONE: u8 = 4;
const FAILED: u8 = 5;

/// A job's progress over all its phases: queued and starting (opening the source, creating the
/// output) count 0–2 %; computing — the store's import pulling computed slabs (reading the
/// source and computing) and encoding and writing chunks as they come — 2–95 % by bytes; finishing
/// (statistics, metadata, publishing the dataset) 95 %; done 100 %. Reported values never go
/// down, even if the import restarts its byte count.
#[derive(Debug, Default)]
pub(crate) struct JobProgress {
    total: AtomicU64,
    done: AtomicU64,
    phase: AtomicU8,
    /// The highest progress reported so far, in millionths.
    best: AtomicU64,
}

impl JobProgress {
    fn set_phase(&self, p: u8) {
        self.phase.fetch_max(p.min(FAILED), Ordering::SeqCst);
    }

    fn phase(&self) -> u8 {
        self.phase.load(Ordering::SeqCst)
    }

    /// Progress in [0, 1], monotonic across calls.
    fn fraction(&self) -> f64 {
        let total = self.total.load(Ordering::Relaxed);
        let done = self.done.load(Ordering::Relaxed);
        let f = match self.phase() {
            QUEUED => 0.0,
            STARTING => 0.02,
            COMPUTING if total > 0 => 0.02 + 0.93 * (done as f64 / total as f64).min(1.0),
            COMPUTING => 0.02,
            FINISHING => 0.95,
            DONE => 1.0,
            _ => 0.0, // failed: the best value so far stands
        };
        let m = (f * 1e6).round() as u64;
        self.best.fetch_max(m, Ordering::SeqCst).max(m) as f64 / 1e6
    }
}

impl Progress for JobProgress {
    fn start(&self, total_bytes: u64, _what: &str) {
        self.total.store(total_bytes, Ordering::Relaxed);
        self.done.store(0, Ordering::Relaxed);
        self.set_phase(COMPUTING);
    }
    fn advance(&self, bytes: u64) {
        self.done.fetch_add(bytes, Ordering::Relaxed);
    }
    fn finish(&self) {
        let t = self.total.load(Ordering::Relaxed);
        self.done.store(t, Ordering::Relaxed);
        self.set_phase(FINISHING);
    }
}

/// What a job makes, for its JSON view: the operation (`crop`, `resample`, `gradient`,
/// `movie`), the dataset it reads and what it writes (a dataset's name, or a movie's file).
#[derive(Debug, Clone)]
pub struct JobSummary {
    pub op: String,
    pub source: String,
    pub output: String,
}

#[derive(Debug)]
struct Job {
    summary: JobSummary,
    state: JobState,
    error: Option<String>,
    counter: Arc<JobProgress>,
    started: std::time::Instant,
    seconds: Option<f64>,
    /// A movie job's folder (its MP4 and saved keyframes), removed when the job leaves the
    /// table or makes room for newer movies.
    files: Option<std::path::PathBuf>,
    /// The files a finished job offers for download, by name (`movie.mp4`, `keys.toml`).
    downloads: Vec<&'static str>,
}

/// The job table: bounded number of active jobs, finished ones kept (the newest 256). Cheap
/// to clone (a running job holds a clone to report its end).
#[derive(Debug, Clone)]
pub struct Jobs {
    max_active: usize,
    table: Arc<Mutex<BTreeMap<u64, Job>>>,
    next_id: Arc<AtomicU64>,
}

/// What a job needs besides its request: the store, the compute pool it runs on, the frame
/// service whose cached volumes of the output it drops, the limits.
#[derive(Debug, Clone)]
pub struct JobContext {
    pub store: Store,
    pub compute: WorkPool,
    pub frames: Arc<FrameService>,
    pub limits: Limits,
}

impl Jobs {
    pub fn new(max_active: usize) -> Jobs {
        Jobs {
            max_active: max_active.max(1),
            table: Arc::new(Mutex::new(BTreeMap::new())),
            next_id: Arc::new(AtomicU64::new(1)),
        }
    }

    /// Every job, oldest first, as JSON.
    pub fn list(&self) -> serde_json::Value {
        let t = lock(&self.table);
        json!(
            t.iter()
                .map(|(id, j)| Jobs::view(*id, j))
                .collect::<Vec<_>>()
        )
    }

    /// Job `id` as JSON.
    pub fn get(&self, id: u64) -> Option<serde_json::Value> {
        lock(&self.table).get(&id).map(|j| Jobs::view(id, j))
    }

    pub fn active(&self) -> usize {
        count_active(&lock(&self.table))
    }

    fn set(&self, id: u64, state: JobState, error: Option<String>) {
        if let Some(j) = lock(&self.table).get_mut(&id) {
            j.state = state;
            j.error = error;
            j.counter.set_phase(match state {
                JobState::Queued => QUEUED,
                JobState::Running => STARTING,
                JobState::Done => DONE,
                JobState::Failed => FAILED,
            });
            if matches!(state, JobState::Done | JobState::Failed) {
                j.seconds = Some(j.started.elapsed().as_secs_f64());
            }
        }
    }

    fn view(id: u64, j: &Job) -> serde_json::Value {
        let progress = j.counter.fraction();
        let phase = PHASES[j.counter.phase() as usize];
        let mut v = json!({
            "id": id,
            "url": format!("/api/jobs/{id}"),
            "op": j.summary.op,
            "source": j.summary.source,
            "output": j.summary.output,
            "state": j.state,
            "progress": progress,
            "phase": phase,
            "error": j.error,
            "seconds": j.seconds,
        });
        if !j.downloads.is_empty() {
            v["downloads"] = json!(
                j.downloads
                    .iter()
                    .map(|n| (n.to_string(), json!(format!("/api/jobs/{id}/{n}"))))
                    .collect::<serde_json::Map<_, _>>()
            );
        }
        v
    }

    /// Puts a new job in the table, queued (refused with 429 when `max_jobs` are queued or
    /// running). The oldest finished jobs leave the table beyond 256, and beyond
    /// `keep_movies` finished movies the oldest movie's files are removed. A job that writes
    /// files gets the folder `job-<id>` of `files_root`. Returns its id, progress counter and
    /// folder.
    pub(crate) fn queue(
        &self,
        what: &str,
        summary: JobSummary,
        files_root: Option<&std::path::Path>,
        keep_movies: usize,
    ) -> ApiResult<(u64, Arc<JobProgress>, Option<std::path::PathBuf>)> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let files = files_root.map(|r| r.join(format!("job-{id}")));
        let counter = Arc::new(JobProgress::default());
        let mut t = lock(&self.table);
        let active = count_active(&t);
        if active >= self.max_active {
            return Err(ServerError::Busy(format!(
                "{what}: {active} jobs are already queued or running (max_jobs {}); try again later",
                self.max_active
            )));
        }
        let finished = |j: &Job| matches!(j.state, JobState::Done | JobState::Failed);
        let mut gone = Vec::new();
        while t.len() >= 256 {
            let Some((&old, _)) = t.iter().find(|(_, j)| finished(j)) else {
                break;
            };
            gone.extend(t.remove(&old).and_then(|j| j.files));
        }
        if files.is_some() {
            let kept: Vec<u64> = t
                .iter()
                .filter(|(_, j)| finished(j) && j.files.is_some())
                .map(|(id, _)| *id)
                .collect();
            for old in kept
                .iter()
                .take(kept.len().saturating_sub(keep_movies.saturating_sub(1)))
            {
                if let Some(j) = t.get_mut(old) {
                    gone.extend(j.files.take());
                    j.downloads.clear();
                    j.error.get_or_insert_with(|| {
                        format!("its files were removed to make room for newer movies (at most {keep_movies} are kept)")
                    });
                }
            }
        }
        t.insert(
            id,
            Job {
                summary,
                state: JobState::Queued,
                error: None,
                counter: counter.clone(),
                started: std::time::Instant::now(),
                seconds: None,
                files: files.clone(),
                downloads: Vec::new(),
            },
        );
        drop(t);
        for dir in gone {
            if let Err(e) = std::fs::remove_dir_all(&dir) {
                tracing::warn!("removing the old job files {}: {e}", dir.display());
            }
        }
        Ok((id, counter, files))
    }

    /// Runs job `id` on `pool`: `work` returns the files it offers for download.
    pub(crate) fn start(
        &self,
        id: u64,
        pool: &WorkPool,
        work: impl FnOnce() -> Result<Vec<&'static str>, ServerError> + Send + 'static,
    ) {
        let (pool, jobs) = (pool.clone(), self.clone());
        tokio::spawn(async move {
            let jobs2 = jobs.clone();
            let r = pool
                .run("job", move || {
                    jobs2.set(id, JobState::Running, None);
                    work()
                })
                .await
                .map_err(|e| ServerError::from_view("job", e));
            match r {
                Ok(Ok(downloads)) => {
                    if let Some(j) = lock(&jobs.table).get_mut(&id) {
                        j.downloads = downloads;
                    }
                    jobs.set(id, JobState::Done, None)
                }
                Ok(Err(e)) | Err(e) => {
                    tracing::warn!(job = id, error = %e, "job failed");
                    jobs.set(id, JobState::Failed, Some(e.to_string()));
                }
            }
        });
    }

    /// The file `name` a finished job `id` offers (`what` names the request in errors): 404
    /// for no such job or file, 409 while the job has not finished.
    pub fn download(&self, what: &str, id: u64, name: &str) -> ApiResult<std::path::PathBuf> {
        let t = lock(&self.table);
        let j = t
            .get(&id)
            .ok_or_else(|| ServerError::NotFound(format!("{what}: no job {id}")))?;
        match (j.state, &j.files) {
            (JobState::Queued | JobState::Running, Some(_)) => Err(ServerError::Conflict(format!(
                "{what}: job {id} is still {} ({:.0} %): its files come when it is done",
                PHASES[j.counter.phase() as usize],
                j.counter.fraction() * 100.0
            ))),
            (_, Some(dir)) if j.downloads.contains(&name) => Ok(dir.join(name)),
            _ => Err(ServerError::NotFound(format!(
                "{what}: job {id} offers no file {name:?}{}",
                match (&j.error, j.downloads.is_empty()) {
                    (Some(e), _) => format!(" ({e})"),
                    (None, true) => String::new(),
                    (None, false) => format!(" (it offers {})", j.downloads.join(", ")),
                }
            ))),
        }
    }
}

impl Jobs {
    /// Checks `req` (named `what` in errors) and queues it on the compute pool; the job's JSON
    /// view. Needs a tokio runtime.
    pub fn submit(
        &self,
        cx: &JobContext,
        what: &str,
        req: JobRequest,
    ) -> ApiResult<serde_json::Value> {
        let app = cx;
        let src = app
            .store
            .dataset(&req.source)
            .map_err(|e| ServerError::from_store(what, e))?;
        validate_name(&req.output)
            .map_err(|e| ServerError::BadRequest(format!("{what}: output: {e}")))?;
        if !req.overwrite && app.store.info(&req.output).is_ok() {
            return Err(ServerError::Conflict(format!(
                "{what}: a dataset named {:?} already exists (set \"overwrite\": true to replace it)",
                req.output
            )));
        }
        if req.output == req.source {
            return Err(ServerError::Unprocessable(format!(
                "{what}: output must differ from source"
            )));
        }
        let info = src.info().clone();
        let Some(li) = info.level(req.level).cloned() else {
            return Err(ServerError::Unprocessable(format!(
                "{what}: level {} does not exist (dataset {:?} has {} levels)",
                req.level,
                req.source,
                info.levels.len()
            )));
        };
        let region = match &req.region {
            None => li.dims.full_region(),
            Some(s) => Region::parse_corners(s).map_err(|e| {
                ServerError::BadRequest(format!(
                    "{what}: region {s:?}: {e} (expected x0,y0,z0:x1,y1,z1)"
                ))
            })?,
        };
        let d = li.dims.to_array();
        if region.is_empty() || (0..3).any(|a| region.max[a] > d[a]) {
            return Err(ServerError::Unprocessable(format!(
                "{what}: region {region} is outside {:?} at level {}, which is {}",
                req.source, req.level, li.dims
            )));
        }
        if let Some(t) = req.t
            && t >= info.time_steps
        {
            return Err(ServerError::Unprocessable(format!(
                "{what}: time step {t} does not exist ({:?} has {})",
                req.source, info.time_steps
            )));
        }
        let limit = app.limits.max_region_voxels;
        match req.op {
            JobOp::Crop => {}
            JobOp::Resample | JobOp::Gradient => {
                if region.voxels() > limit {
                    return Err(ServerError::TooLarge(format!(
                        "{what}: region {region} has {} voxels, more than max_region_voxels {limit}",
                        region.voxels()
                    )));
                }
            }
        }
        let to = if req.op == JobOp::Resample {
            let Some(dims) = req.dims else {
                return Err(ServerError::BadRequest(format!(
                    "{what}: resample needs \"dims\": [x, y, z]"
                )));
            };
            let to = Dims::from_array(dims);
            if to.is_empty() || to.checked_voxels().is_none_or(|v| v > limit) {
                return Err(ServerError::TooLarge(format!(
                    "{what}: resample dims {to} must be non-empty with at most max_region_voxels {limit} voxels"
                )));
            }
            Some(to)
        } else {
            None
        };
        let summary = JobSummary {
            op: serde_json::to_value(req.op)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
            source: req.source.clone(),
            output: req.output.clone(),
        };
        let (id, counter, _) = self.queue(what, summary, None, 0)?;
        let cx = app.clone();
        self.start(id, &app.compute, move || {
            run_job(&cx, &req, src, region, to, &counter).map(|()| Vec::new())
        });
        self.get(id)
            .ok_or_else(|| ServerError::Internal("job vanished".into()))
    }
}

/// Jobs queued or running in a job table.
fn count_active(t: &BTreeMap<u64, Job>) -> usize {
    t.values()
        .filter(|j| matches!(j.state, JobState::Queued | JobState::Running))
        .count()
}

fn run_job(
    app: &JobContext,
    req: &JobRequest,
    src: voltile_store::Dataset,
    region: Region,
    to: Option<Dims>,
    counter: &JobProgress,
) -> Result<(), ServerError> {
    let what = format!("job {:?} → {:?}", req.source, req.output);
    let opts = ImportOptions {
        overwrite: req.overwrite,
        source: Some(format!(
            "{:?} of {:?} level {} region {region}",
            req.op, req.source, req.level
        )),
        ..ImportOptions::default()
    };
    let times = match req.t {
        Some(t) => t..t + 1,
        None => 0..src.info().time_steps,
    };
    let ops_err = |e: voltile_ops::OpsError| ServerError::from_ops(&what, e);
    match req.op {
        JobOp::Crop | JobOp::Gradient => {
            // Both stream the region slab by slab into the new dataset.
            let derive = if req.op == JobOp::Crop {
                voltile_ops::derive_crop
            } else {
                voltile_ops::derive_gradient_magnitude
            };
            derive(
                &app.store,
                &src,
                req.level,
                times,
                region,
                &req.output,
                &opts,
                counter,
            )
        }
        JobOp::Resample => {
            // The request's region is in its level's voxels; resampling reads whichever level
            // suits the target, so hand it the region in level-0 voxels.
            let scale = 1u64 << req.level.min(62);
            let d0 = src.info().dims.to_array();
            let r0 = Region::new(
                region.min.map(|v| v * scale),
                std::array::from_fn(|a| (region.max[a] * scale).min(d0[a])),
            );
            let to = to.unwrap_or(region.dims());
            let limit = app.limits.max_region_voxels.saturating_mul(8);
            voltile_ops::derive_resample(
                &app.store,
                &src,
                r0,
                to,
                times,
                &req.output,
                &opts,
                counter,
                limit,
            )
        }
    }
    .map_err(ops_err)?;
    app.frames.forget(&req.output);
    tracing::info!(output = %req.output, "job done");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_covers_every_phase_and_never_goes_down() {
        let p = JobProgress::default();
        let mut seen = vec![p.fraction()];
        p.set_phase(STARTING);
        seen.push(p.fraction());
        p.start(1000, "import");
        seen.push(p.fraction());
        for _ in 0..4 {
            p.advance(200);
            seen.push(p.fraction());
        }
        // An import that restarts its byte count does not move the reported progress back.
        p.start(1000, "import");
        seen.push(p.fraction());
        p.advance(900);
        seen.push(p.fraction());
        p.finish();
        seen.push(p.fraction());
        assert_eq!(PHASES[p.phase() as usize], "finishing");
        p.set_phase(DONE);
        seen.push(p.fraction());
        assert!(seen.windows(2).all(|w| w[0] <= w[1]), "{seen:?}");
        assert_eq!(seen[0], 0.0);
        assert!((seen[6] - (0.02 + 0.93 * 0.8)).abs() < 1e-6, "{seen:?}");
        assert!(seen[seen.len() - 2] < 1.0);
        assert_eq!(*seen.last().unwrap_or(&0.0), 1.0);
        // A phase never goes back either.
        p.set_phase(COMPUTING);
        assert_eq!(PHASES[p.phase() as usize], "done");
    }
}
