//! Optistore-style predictive fetching of lens positions: after the lens moved, the next
//! position in the same direction, and once the user pauses the six neighbouring positions, are
//! built as render volumes in the background so that the next key press is served from memory.
//!
//! Cooperative: every step (a chunk-thick z-slab read, building the render volume, classifying
//! it) first waits until no frame is loading or rendering ([`crate::FrameGate`]), so a prefetch
//! never competes with a frame for the cores; it resumes between frames. One prefetch runs at a
//! time (a one-thread queue), from a helper thread of its own so that its parallel loops use
//! every core. A position is given up once the view no longer wants it.

use crate::ViewError;
use crate::cache::VolumeCache;
use crate::service::{FrameService, scene_overlays, settings};
use crate::source::SourceDataset;
use std::sync::Arc;
use std::time::{Duration, Instant};
use voltile_core::{AnyVolume, Region, Volume, with_voxel_type};
use voltile_protocol::{SceneState, StageTimings};
use voltile_render::{Quality, RenderVolume, Scene, View};

/// The lens positions `state.lens` moved by each of `deltas` (level-0 voxels, clamped to the
/// volume like `move-lens`), without the unmoved ones.
fn shifted_lenses(state: &SceneState, dims: [u64; 3], deltas: &[[i64; 3]]) -> Vec<Region> {
    let Some(cur) = state.lens else {
        return Vec::new();
    };
    deltas
        .iter()
        .map(|d| {
            let mut n = cur;
            for a in 0..3 {
                let size = cur.max[a] - cur.min[a];
                let lo =
                    (cur.min[a] as i128 + d[a] as i128).clamp(0, (dims[a] - size) as i128) as u64;
                n.min[a] = lo;
                n.max[a] = lo + size;
            }
            n
        })
        .filter(|n| *n != cur)
        .collect()
}

impl FrameService {
    /// Runs a lens prefetch in the background, after `idle`: queued on the one-thread prefetch
    /// queue and run from a helper thread of its own. Failures are only logged: a prefetch is
    /// an optimisation. Needs a tokio runtime (for the idle wait).
    pub fn spawn_prefetch(
        self: &Arc<Self>,
        idle: Duration,
        f: impl FnOnce(&FrameService) -> Result<usize, ViewError> + Send + 'static,
    ) {
        let fs = self.clone();
        tokio::spawn(async move {
            if !idle.is_zero() {
                tokio::time::sleep(idle).await;
            }
            let a = fs.clone();
            fs.prefetch.spawn(move || {
                // Not a rayon worker: the prefetch's parallel loops run on the global pool.
                let res = std::thread::scope(|s| s.spawn(|| f(&a)).join());
                match res {
                    Ok(Ok(n)) => tracing::trace!(volumes = n, "lens prefetch"),
                    Ok(Err(e)) => tracing::debug!("lens prefetch: {e}"),
                    Err(_) => tracing::warn!("lens prefetch panicked"),
                }
            });
        });
    }

    /// After the lens moved by `delta` (level-0 voxels) to `state.lens`: the next position in
    /// the same direction, built and cached so that a repeated key press finds it ready, while
    /// `wanted(position)`. Blocking: run it through [`FrameService::spawn_prefetch`]. Returns
    /// the volumes built.
    pub fn prefetch_next_lens(
        &self,
        state: &SceneState,
        delta: [i64; 3],
        wanted: &dyn Fn(&Region) -> bool,
    ) -> Result<usize, ViewError> {
        self.prefetch_positions(
            state,
            |ds| shifted_lenses(state, ds.info().dims.to_array(), &[delta]),
            wanted,
        )
    }

    /// After the lens arrived at `state.lens` and its final frame is out: the six neighbouring
    /// positions one step away along each axis (the step of the last move, or a quarter of the
    /// lens, which is what the viewer's arrow keys send), each while `wanted(position)`.
    pub fn prefetch_neighbour_lenses(
        &self,
        state: &SceneState,
        delta: Option<[i64; 3]>,
        wanted: &dyn Fn(&Region) -> bool,
    ) -> Result<usize, ViewError> {
        let Some(cur) = state.lens else {
            return Ok(0);
        };
        let moved = delta.map_or(0, |d| d.iter().map(|v| v.unsigned_abs()).max().unwrap_or(0));
        let step = |a: usize| {
            if moved > 0 {
                moved as i64
            } else {
                ((cur.max[a] - cur.min[a]) / 4).max(1) as i64
            }
        };
        let mut deltas = Vec::new();
        for a in 0..3 {
            for sign in [1i64, -1] {
                let mut d = [0i64; 3];
                d[a] = sign * step(a);
                deltas.push(d);
            }
        }
        // The reverse of the last move is cached already (the previous position).
        if let Some(dl) = delta {
            deltas.retain(|d| *d != dl);
        }
        self.prefetch_positions(
            state,
            |ds| shifted_lenses(state, ds.info().dims.to_array(), &deltas),
            wanted,
        )
    }

    /// Builds and caches the render volumes of the lens at each of `positions` (level-0
    /// voxels) that is neither cached nor being loaded, each with its macro cells classified
    /// for the scene's transfer function (a tiny frame with the scene's settings makes the
    /// renderer do it, as a full frame would otherwise do first). A position is read privately
    /// — a frame that needs it meanwhile loads it itself and the prefetch drops it — and then
    /// built registered as loading: a frame that needs it during that last step waits for it.
    fn prefetch_positions(
        &self,
        state: &SceneState,
        positions: impl Fn(&dyn SourceDataset) -> Vec<Region>,
        wanted: &dyn Fn(&Region) -> bool,
    ) -> Result<usize, ViewError> {
        let ds = self.open("lens prefetch", &state.dataset)?;
        let ds = ds.as_ref();
        let t = FrameService::time_step(ds, state);
        let cl = self.levels(ds, state).context;
        let mut built = 0;
        for lens in positions(ds) {
            if !wanted(&lens) {
                continue;
            }
            let Some((ll, lr)) = self.lens_target(ds, state, lens, cl) else {
                continue;
            };
            let key = FrameService::key(ds, ll, t, Some(lr));
            let cache: &VolumeCache = self.volumes();
            if cache.has_or_loading(&key) {
                continue;
            }
            let t0 = Instant::now();
            let step = || self.gate().wait_idle(&|| !wanted(&lens));
            let mine = || step() && !cache.has_or_loading(&key);
            let Some(vol) = read_cooperatively(ds, ll, t, lr, cache.best_overlap(&key), &mine)?
            else {
                tracing::trace!(region = %lr, "lens prefetch given up while reading");
                continue;
            };
            if !mine() {
                continue;
            }
            // Build registered as loading: a frame that needs it now waits for the short rest.
            let res = cache.get_or_load(&key, || {
                RenderVolume::new(vol, ds.placement(ll, &lr))
                    .map(Arc::new)
                    .map_err(|e| ViewError::from_render("lens prefetch", e))
            });
            let lens_vol = match res? {
                (v, true) => v,
                (_, false) => continue,
            };
            built += 1;
            // Classify it for the transfer function (a frame would do it first otherwise).
            if !step() {
                continue;
            }
            let mut scratch = StageTimings::default();
            let (context, _) = self.load(ds, cl, t, None, &mut scratch, false)?;
            let scene = Scene {
                context: &context,
                lens: Some(&lens_vol),
                settings: settings(state, Quality::default(), scene_overlays(true)),
            };
            voltile_render::render(&scene, &View::new(state.camera, 8, 8))
                .map_err(|e| ViewError::from_render("lens prefetch", e))?;
            tracing::trace!(region = %lr, ms = t0.elapsed().as_secs_f64() * 1e3, "lens prefetched");
        }
        Ok(built)
    }
}

/// Reads region `lr` of level `ll` in z-slabs one chunk thick (the voxels it shares with
/// `prev`, the cached region that overlaps it most, are copied from there, the rest read),
/// calling `step()` before each slab; `None` once `step()` says stop.
fn read_cooperatively(
    ds: &dyn SourceDataset,
    ll: usize,
    t: u64,
    lr: Region,
    prev: Option<(Region, Arc<RenderVolume>)>,
    step: &dyn Fn() -> bool,
) -> Result<Option<AnyVolume>, ViewError> {
    let thick = ds.info().chunk[2].max(1);
    let ty = ds.info().voxel_type;
    let err = |e: String| ViewError::Internal(format!("lens prefetch of {lr}: {e}"));
    with_voxel_type!(ty, T => {
        let mut data: Vec<T> = Vec::with_capacity(lr.voxels() as usize);
        let mut z = lr.min[2];
        while z < lr.max[2] {
            if !step() {
                return Ok(None);
            }
            // Slab ends on chunk boundaries (absolute z), so no chunk is decoded twice.
            let z1 = ((z / thick + 1) * thick).min(lr.max[2]);
            let mut slab = lr;
            slab.min[2] = z;
            slab.max[2] = z1;
            let part: AnyVolume = match &prev {
                Some((old, pv)) => ds.read_reusing(ll, t, &slab, old, pv)?,
                None => ds.read(ll, t, &slab)?,
            };
            let typed = part
                .downcast_ref::<T>()
                .ok_or_else(|| err(format!("slab {slab} came back as {}", part.voxel_type())))?;
            data.extend_from_slice(typed.data());
            z = z1;
        }
        let v = Volume::from_vec(lr.dims(), data).map_err(|e| err(e.to_string()))?;
        Ok(Some(AnyVolume::from(v)))
    })
}
