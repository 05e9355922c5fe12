//! Optistore-style predictive fetching of lens positions: after the lens moved, the next
//! position in the same direction, and once the user pauses the six neighbouring positions, are
//! built as render volumes in the background so that the next key press is served from memory.
//! Likewise for time: while a scene plays (its time step moved), the context level and the
//! lens of the next steps in playback order ([`FrameService::prefetch_steps`]), within half
//! the render-volume cache, so that the played steps are served from memory.
//!
//! Cooperative: every step (a chunk-thick z-slab read, building the render volume, classifying
//! it) first waits until no frame is loading or rendering ([`crate::FrameGate`]), so a prefetch
//! never competes with a frame for the cores; it resumes between frames. A volume being
//! prefetched is claimed in the cache, so a frame that needs it waits for the prefetch rather
//! than reading it again, and the prefetch stops yielding while a frame waits for it (during
//! back-to-back playback the next step is read while the last frame is encoded and sent, and
//! finished when the frame for it asks). One prefetch runs at a time (a one-thread queue),
//! from a helper thread of its own so that its parallel loops use every core. A position is
//! given up once the view no longer wants it and no frame waits for it.

use crate::ViewError;
use crate::cache::VolumeCache;
use crate::partial::{PartialRead, slab_order};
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

    /// While a scene plays: the context level and the lens (when finer) of time steps
    /// `steps` (in playback order), each built while `wanted(step)`, as many as fit in half
    /// the render-volume cache (what one step's volumes take is known from the current step's
    /// levels). Each step's volumes are classified for the scene's transfer function as a
    /// frame would do first. Blocking: run it through [`FrameService::spawn_prefetch`].
    /// Returns the volumes built.
    pub fn prefetch_steps(
        &self,
        state: &SceneState,
        steps: &[u64],
        wanted: &dyn Fn(u64) -> bool,
    ) -> Result<usize, ViewError> {
        let ds = self.open_scene("time prefetch", state)?;
        let ds = ds.as_ref();
        let info = ds.info();
        let levels = self.levels(ds, state);
        let cl = levels.context;
        let lens = levels.lens;
        let voxel = info.voxel_type.size_bytes() as u64;
        let step_bytes = info
            .level(cl)
            .map_or(0, |l| l.dims.voxels() * voxel)
            .saturating_add(lens.map_or(0, |(_, r)| r.voxels() * voxel));
        let fit = (self.volumes().budget_bytes() / 2) / step_bytes.max(1);
        let mut targets = vec![(cl, None)];
        targets.extend(lens.map(|(ll, lr)| (ll, Some(lr))));
        let mut built = 0;
        for &t in steps.iter().take(fit as usize) {
            if t >= info.time_steps || !wanted(t) {
                continue;
            }
            let step = || self.gate().wait_idle(&|| !wanted(t));
            let mut fresh = false;
            for &(level, region) in &targets {
                match self.build_ahead(ds, level, t, region, &|| wanted(t), Ahead::Prefetch)? {
                    Some(_) => {
                        built += 1;
                        fresh = true;
                    }
                    None if !wanted(t) => break,
                    None => {}
                }
            }
            if !fresh || !step() {
                continue;
            }
            // Classify them for the transfer function (a frame would do it first otherwise).
            let mut scratch = StageTimings::default();
            let (context, _) = self.load(ds, cl, t, None, &mut scratch, false)?;
            let lens_vol = match lens {
                Some((ll, lr)) => Some(self.load(ds, ll, t, Some(lr), &mut scratch, false)?.0),
                None => None,
            };
            let scene = Scene {
                context: &context,
                lens: lens_vol.as_deref(),
                settings: settings(state, Quality::default(), scene_overlays(lens.is_some())),
            };
            voltile_render::render(&scene, &View::new(state.camera, 8, 8))
                .map_err(|e| ViewError::from_render("time prefetch", e))?;
            tracing::trace!(t, "time step prefetched");
        }
        Ok(built)
    }

    /// Builds one render volume ahead of the frames that will want it, for `reader`: a level
    /// (`region` `None`: all of it) of step `t`, unless it is cached or being loaded. The key
    /// is claimed in the cache first, so a frame that needs it meanwhile waits for this read
    /// instead of reading it again. Read in slabs; before each, a prefetch waits until no frame
    /// is in progress (the frame gate), unless a frame is waiting for this very volume, and the
    /// read is given up once nobody waits and `wanted()` says no more. While a view's lens
    /// ([`Ahead::ViewLens`]) is read, frames may show the slabs read so far
    /// ([`crate::partial`]). `Some` when this call built it.
    pub(crate) fn build_ahead(
        &self,
        ds: &dyn SourceDataset,
        level: usize,
        t: u64,
        region: Option<Region>,
        wanted: &dyn Fn() -> bool,
        reader: Ahead,
    ) -> Result<Option<Arc<RenderVolume>>, ViewError> {
        let gated = reader == Ahead::Prefetch;
        let key = FrameService::key(ds, level, t, region);
        let cache: &VolumeCache = self.volumes();
        let Some(li) = ds.info().level(level) else {
            return Ok(None);
        };
        let Some(claim) = cache.claim(&key) else {
            return Ok(None);
        };
        let r = region.unwrap_or_else(|| li.dims.full_region());
        let urgent = || claim.waited_for();
        let go = || {
            urgent()
                || if gated {
                    self.gate().wait_idle_unless(&|| !wanted(), &urgent)
                } else {
                    wanted()
                }
        };
        let prev = region.and_then(|_| cache.best_overlap(&key));
        let room = cache.room_for(r.voxels() * ds.info().voxel_type.size_bytes() as u64);
        let partial = (reader == Ahead::ViewLens)
            .then(|| self.partials.start(key.clone(), ds.info().voxel_type, r));
        let Some(vol) = read_cooperatively(ds, level, t, r, prev, &go, partial)? else {
            tracing::trace!(region = %r, t, "prefetch given up while reading");
            return Ok(None);
        };
        let v = RenderVolume::new(vol, ds.placement(level, &r))
            .map(Arc::new)
            .map_err(|e| ViewError::from_render("prefetch", e))?;
        drop(room);
        claim.finish(v.clone());
        Ok(Some(v))
    }

    /// Builds and caches the render volumes of the lens at each of `positions` (level-0
    /// voxels) that is neither cached nor being loaded, each with its macro cells classified
    /// for the scene's transfer function (a tiny frame with the scene's settings makes the
    /// renderer do it, as a full frame would otherwise do first). A position is claimed before
    /// it is read ([`FrameService::build_ahead`]): a frame that needs it meanwhile waits for the
    /// read, which then goes on without yielding.
    fn prefetch_positions(
        &self,
        state: &SceneState,
        positions: impl Fn(&dyn SourceDataset) -> Vec<Region>,
        wanted: &dyn Fn(&Region) -> bool,
    ) -> Result<usize, ViewError> {
        let ds = self.open_scene("lens prefetch", state)?;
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
            let t0 = Instant::now();
            let step = || self.gate().wait_idle(&|| !wanted(&lens));
            let Some(lens_vol) =
                self.build_ahead(ds, ll, t, Some(lr), &|| wanted(&lens), Ahead::Prefetch)?
            else {
                continue;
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

/// Who builds a volume ahead of the frames that want it ([`FrameService::build_ahead`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Ahead {
    /// A prefetch: before each slab it waits until no frame is in progress (the frame gate).
    Prefetch,
    /// A view's own lens on a slow link: not gated, and frames may show the slabs read so far
    /// ([`crate::partial`]).
    ViewLens,
}

/// Reads region `lr` of level `ll` in z-slabs one chunk thick, the middle slab first and then
/// outwards ([`slab_order`]; the voxels it shares with `prev`, the cached region that overlaps
/// it most, are copied from there, the rest read), calling `step()` before each slab; `None`
/// once `step()` says stop. With `partial`, each slab goes there as it arrives (a frame may
/// show the run read so far) and the volume comes from there at the end.
fn read_cooperatively(
    ds: &dyn SourceDataset,
    ll: usize,
    t: u64,
    lr: Region,
    prev: Option<(Region, Arc<RenderVolume>)>,
    step: &dyn Fn() -> bool,
    partial: Option<PartialRead<'_>>,
) -> Result<Option<AnyVolume>, ViewError> {
    let thick = ds.info().chunk[2].max(1);
    let ty = ds.info().voxel_type;
    let err = |e: String| ViewError::Internal(format!("lens prefetch of {lr}: {e}"));
    with_voxel_type!(ty, T => {
        let slice = (lr.dims().x * lr.dims().y) as usize;
        // The whole region here, or with `partial` one slab at a time (the region is there).
        let mut data: Vec<T> = match partial {
            None => vec![T::default(); lr.voxels() as usize],
            Some(_) => Vec::new(),
        };
        let mut staging: Vec<T> = Vec::new();
        for (z, z1) in slab_order(&lr, thick) {
            if !step() {
                return Ok(None);
            }
            let mut slab = lr;
            slab.min[2] = z;
            slab.max[2] = z1;
            // The slab's samples are one contiguous run of the region's (z is the slowest).
            let out: &mut [T] = match partial {
                None => &mut data[(z - lr.min[2]) as usize * slice..(z1 - lr.min[2]) as usize * slice],
                Some(_) => {
                    staging.resize((z1 - z) as usize * slice, T::default());
                    &mut staging[..]
                }
            };
            match &prev {
                Some((old, pv)) => {
                    let part = ds.read_reusing(ll, t, &slab, old, pv)?;
                    let typed = part
                        .downcast_ref::<T>()
                        .filter(|v| v.data().len() == out.len())
                        .ok_or_else(|| {
                            err(format!(
                                "slab {slab} came back as {} {}",
                                part.dims(),
                                part.voxel_type()
                            ))
                        })?;
                    out.copy_from_slice(typed.data());
                }
                None => ds.read_into(ll, t, &slab, bytemuck::cast_slice_mut(out))?,
            }
            if let Some(p) = &partial {
                p.put(z, z1, bytemuck::cast_slice(out))?;
            }
        }
        match partial {
            Some(p) => p.finish().map(Some),
            None => {
                let v = Volume::from_vec(lr.dims(), data).map_err(|e| err(e.to_string()))?;
                Ok(Some(AnyVolume::from(v)))
            }
        }
    })
}
