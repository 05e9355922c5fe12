//! The frame service proper ([`FrameService`]): a scene state and one view in, an encoded
//! frame with its stage timings out. It owns the render-volume cache, the frame gate and the
//! prefetch queue; it picks the levels a state shows (the one rule, [`FrameService::levels`]),
//! loads them through the [`DataSource`] (a moved lens reuses the voxels it shares with the
//! previous one), maps the state onto the renderer's settings, renders the view's tile and eye
//! and encodes the pixels (JPEG while interacting, PNG when final).

use crate::ViewError;
use crate::cache::{VolumeCache, VolumeKey};
use crate::gate::FrameGate;
use crate::partial::PartialReads;
use crate::seen::{ChunkSet, grown_box, read_seen};
use crate::source::{DataSource, SourceDataset};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;
use voltile_core::camera::{Camera, PixelRect, Stereo};
use voltile_core::{AnyVolume, Region};
use voltile_protocol::{
    FrameFormat, LevelChoice, RenderMode, SceneState, StageTimings, StereoSpec, ViewSpec,
};
use voltile_render::{
    Axis, ClipPlane, Frame, Overlays, Placement, Quality, RenderSettings, RenderVolume, Scene,
    Shading, View,
};

/// How much a frame may load when the scene leaves its levels on `auto`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameLimits {
    /// Voxels of the context volume (the whole volume at one level).
    pub context_voxels: u64,
    /// Voxels of the lens region at its level.
    pub lens_voxels: u64,
    /// Bytes of render volumes kept in the cache.
    pub volume_cache_bytes: usize,
    /// How much of the context level a frame loads.
    pub context_load: ContextLoad,
}

/// How much of the context level a frame loads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ContextLoad {
    /// The whole level: what a viewer keeps, which sees all of it sooner or later.
    #[default]
    Whole,
    /// The chunks of the level that the frame's view sees, kept in a volume of the level's
    /// extent that grows as later views see more ([`crate::seen`]): a wall rank's, whose
    /// tiles each see a part of the volume. The pixels are those of the whole level.
    Seen,
}

impl Default for FrameLimits {
    fn default() -> Self {
        FrameLimits {
            // 192³ (7.1 M voxels): a 160³ CT is drawn whole at full resolution (at level 1, its
            // 1–1.5-voxel cortical shell shows terraces), while a 256³ series stays at level 1 and
            // plays as fast as before. 160³ i16 at 600², AMD EPYC: 27 ms at level 0, 20 ms at 1.
            context_voxels: 192 * 192 * 192,
            lens_voxels: 256 * 256 * 256,
            volume_cache_bytes: 512 << 20,
            context_load: ContextLoad::Whole,
        }
    }
}

/// The levels a frame of a state shows: the context level and, when the lens is shown finer
/// than the context, its level and its region at that level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLevels {
    pub context: usize,
    pub lens: Option<(usize, Region)>,
}

/// What a frame does about a lens that is not in memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LensNeed {
    /// Loads it, however long that takes (every frame but the ones below).
    Load,
    /// Leaves it out and says so ([`Drawn::complete`]): a frame on a slow link that may not
    /// wait for it ([`crate::StreamSettings::lens_wait`]), while it goes on loading.
    InMemory,
}

/// A rendered frame, not encoded ([`FrameService::draw`]), with what it took.
#[derive(Debug)]
pub struct Drawn {
    /// RGBA pixels of the view (its tile, when it has one).
    pub frame: Frame,
    pub quality: Quality,
    /// The levels drawn (without the lens when it was left out).
    pub levels: FrameLevels,
    /// Read, transfer and render times (no encoding).
    pub timings: StageTimings,
    pub render_seconds: f64,
    /// Everything the state asks for was drawn: false when fixed-rate playback
    /// ([`voltile_protocol::Playback::shows_what_is_loaded`]) or [`LensNeed::InMemory`] left
    /// out a lens that was not in memory.
    pub complete: bool,
}

/// A rendered, encoded frame with what it took.
#[derive(Debug)]
pub struct Rendered {
    pub image: Vec<u8>,
    pub pixels: Option<Frame>,
    pub format: FrameFormat,
    pub quality: Quality,
    pub context_level: usize,
    pub lens_level: Option<usize>,
    /// The voxels of the lens drawn (of `lens_level`): the lens's, or of an incomplete frame
    /// the part of it that had arrived.
    pub lens_region: Option<Region>,
    pub timings: StageTimings,
    pub render_seconds: f64,
    /// See [`Drawn::complete`].
    pub complete: bool,
}

/// Scene + view + data → frames. Shared (`Arc`) by every view of every scene of a process.
pub struct FrameService {
    data: Arc<dyn DataSource>,
    limits: FrameLimits,
    volumes: Arc<VolumeCache>,
    gate: FrameGate,
    /// The queue of background lens prefetches: one at a time (see [`crate::prefetch`]).
    pub(crate) prefetch: rayon::ThreadPool,
    /// Render volumes frames found in the cache / had to load or wait for.
    frame_hits: AtomicU64,
    frame_misses: AtomicU64,
    /// Lens reads in progress that frames may show in part (slow links).
    pub(crate) partials: PartialReads,
}

/// How often frames found their render volumes in memory ([`FrameService::frame_cache_stats`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameCacheStats {
    /// Volumes a frame took from the cache.
    pub hits: u64,
    /// Volumes a frame had to read, or wait for while another thread (a prefetch) read them.
    pub misses: u64,
}

impl std::fmt::Debug for FrameService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameService")
            .field("limits", &self.limits)
            .field("volumes", &self.volumes)
            .finish_non_exhaustive()
    }
}

impl FrameService {
    pub fn new(data: Arc<dyn DataSource>, limits: FrameLimits) -> Result<FrameService, ViewError> {
        let prefetch = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "voltile-prefetch".into())
            .build()
            .map_err(|e| ViewError::Internal(format!("prefetch thread: {e}")))?;
        Ok(FrameService {
            data,
            limits,
            volumes: Arc::new(VolumeCache::new(limits.volume_cache_bytes)),
            gate: FrameGate::default(),
            prefetch,
            frame_hits: AtomicU64::new(0),
            frame_misses: AtomicU64::new(0),
            partials: PartialReads::default(),
        })
    }

    /// Holds the render volumes in `pool` (a server's memory, lent between the caches and the
    /// requests; see `voltile_core::memory`) instead of the fixed `volume_cache_bytes`: never
    /// made to evict below `floor` bytes. Call before the first frame (the cache starts empty).
    pub fn with_memory_pool(
        mut self,
        pool: &Arc<voltile_core::memory::MemoryPool>,
        floor: u64,
    ) -> Self {
        self.volumes = VolumeCache::in_pool(pool, floor);
        self
    }

    /// The time steps of `state`'s dataset whose volumes, at the levels a frame of `state`
    /// shows (its context level and, when shown, its lens), are all in memory now: the
    /// viewer's playback timeline. Does not change what the cache keeps.
    pub fn cached_steps(&self, ds: &dyn SourceDataset, state: &SceneState) -> Vec<u64> {
        let levels = self.levels(ds, state);
        (0..ds.info().time_steps)
            .filter(|&t| {
                self.volumes
                    .contains(&Self::key(ds, levels.context, t, None))
                    && levels.lens.is_none_or(|(ll, lr)| {
                        self.volumes.contains(&Self::key(ds, ll, t, Some(lr)))
                    })
            })
            .collect()
    }

    /// What has arrived of the background read of lens `lr` (level `ll`, step `t`), as a
    /// render volume of the run of slabs read so far, and that run's region
    /// ([`crate::partial`]); `None` when no such read is going on or nothing has arrived.
    pub(crate) fn arrived_lens(
        &self,
        ds: &dyn SourceDataset,
        ll: usize,
        t: u64,
        lr: Region,
    ) -> Option<(Region, Arc<RenderVolume>)> {
        let (sub, vol) = self.partials.arrived(&Self::key(ds, ll, t, Some(lr)))?;
        let v = RenderVolume::new(vol, ds.placement(ll, &sub)).ok()?;
        Some((sub, Arc::new(v)))
    }

    /// The region that has arrived of the background read of lens `lr` ([`Self::arrived_lens`]).
    pub(crate) fn arrived_extent(
        &self,
        ds: &dyn SourceDataset,
        ll: usize,
        t: u64,
        lr: Region,
    ) -> Option<Region> {
        self.partials.extent(&Self::key(ds, ll, t, Some(lr)))
    }

    /// Counts a frame's look for one of its volumes in the cache ([`FrameCacheStats`]).
    fn count_frame_lookup(&self, found: bool) {
        let counter = if found {
            &self.frame_hits
        } else {
            &self.frame_misses
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// How often frames found their volumes in memory, since the service started.
    pub fn frame_cache_stats(&self) -> FrameCacheStats {
        FrameCacheStats {
            hits: self.frame_hits.load(Ordering::Relaxed),
            misses: self.frame_misses.load(Ordering::Relaxed),
        }
    }

    pub fn limits(&self) -> &FrameLimits {
        &self.limits
    }

    /// Blocks until every prefetch queued so far has run (the queue is one thread, first in
    /// first out). Not from a prefetch itself.
    pub fn wait_for_queued_prefetches(&self) {
        self.prefetch.install(|| ());
    }

    /// The render volumes held (frames, prefetches and panels share them).
    pub fn volumes(&self) -> &VolumeCache {
        &self.volumes
    }

    /// Frames in progress; background work waits for none.
    pub fn gate(&self) -> &FrameGate {
        &self.gate
    }

    /// Opens a dataset of the data source; `what` names the request in the error.
    pub fn open(&self, what: &str, dataset: &str) -> Result<Arc<dyn SourceDataset>, ViewError> {
        self.data.open(dataset).map_err(|e| match e {
            ViewError::NotFound(m) => ViewError::NotFound(format!("{what}: {m}")),
            ViewError::Invalid(m) => ViewError::Invalid(format!("{what}: {m}")),
            other => other,
        })
    }

    /// Opens the dataset of a scene as its frames draw it: stretched by the scene's
    /// exaggeration ([`crate::source::stretched`]). `what` names the request in the error.
    pub fn open_scene(
        &self,
        what: &str,
        state: &SceneState,
    ) -> Result<Arc<dyn SourceDataset>, ViewError> {
        Ok(crate::source::stretched(
            self.open(what, &state.dataset)?,
            state.exaggeration,
        ))
    }

    /// Drops every cached volume of a dataset (after it was removed or replaced).
    pub fn forget(&self, dataset: &str) {
        self.volumes.forget(dataset);
    }

    /// The levels a frame of `state` shows: the scene's choices, or on `auto` the finest level
    /// whose whole extent fits the context budget and the finest at which the lens region fits
    /// the lens budget; the lens only when it is finer than the context.
    pub fn levels(&self, ds: &dyn SourceDataset, state: &SceneState) -> FrameLevels {
        let info = ds.info();
        let nlev = info.levels.len();
        let auto = info
            .dims
            .full_region()
            .finest_level_within(nlev, self.limits.context_voxels);
        let context = pick_level(state.context_level, auto, nlev);
        let lens = state
            .lens
            .and_then(|lens| self.lens_target(ds, state, lens, context));
        FrameLevels { context, lens }
    }

    /// The level and the region (in that level's voxels) at which a lens at `lens` (level-0
    /// voxels) is shown over context level `context`; `None` when it is not finer.
    pub fn lens_target(
        &self,
        ds: &dyn SourceDataset,
        state: &SceneState,
        lens: Region,
        context: usize,
    ) -> Option<(usize, Region)> {
        let info = ds.info();
        let nlev = info.levels.len();
        let auto = lens.finest_level_within(nlev, self.limits.lens_voxels);
        let ll = pick_level(state.lens_level, auto, nlev);
        if ll >= context {
            return None;
        }
        let lr = lens
            .at_coarser_level(ll as u32)
            .intersect(&info.levels[ll].dims.full_region());
        (!lr.is_empty()).then_some((ll, lr))
    }

    /// The time step a frame of `state` shows (clamped to the dataset's).
    pub fn time_step(ds: &dyn SourceDataset, state: &SceneState) -> u64 {
        state.t.min(ds.info().time_steps.saturating_sub(1))
    }

    /// The cache key of one level (or a region of it, `None`: the whole level) of a time step:
    /// the one key every user of the cache builds.
    pub fn key(ds: &dyn SourceDataset, level: usize, t: u64, region: Option<Region>) -> VolumeKey {
        VolumeKey {
            dataset: ds.info().name.clone(),
            generation: ds.generation(),
            level,
            t,
            region,
            seen: None,
        }
    }

    /// A cached volume, if it is in memory now.
    pub fn cached(
        &self,
        ds: &dyn SourceDataset,
        level: usize,
        t: u64,
        region: Option<Region>,
    ) -> Option<Arc<RenderVolume>> {
        self.volumes.get(&Self::key(ds, level, t, region))
    }

    /// One level (or a region of it) as a cached render volume, loaded once whoever asks.
    pub fn volume(
        &self,
        ds: &dyn SourceDataset,
        level: usize,
        t: u64,
        region: Option<Region>,
    ) -> Result<Arc<RenderVolume>, ViewError> {
        let mut scratch = StageTimings::default();
        self.load(ds, level, t, region, &mut scratch, false)
            .map(|(v, _)| v)
    }

    /// A render volume of `region` of `level`, read now and not cached (a slice's thin slab).
    pub fn read_volume(
        &self,
        ds: &dyn SourceDataset,
        level: usize,
        t: u64,
        region: &Region,
    ) -> Result<RenderVolume, ViewError> {
        if ds.info().level(level).is_none() {
            return Err(no_level(ds, level));
        }
        let vol = ds.read(level, t, region)?;
        RenderVolume::new(vol, ds.placement(level, region))
            .map_err(|e| ViewError::from_render("render volume", e))
    }

    /// Loads (or takes from the cache) one level, or a region of it, as a render volume. A
    /// region not cached is assembled from the cached region of the same level that overlaps it
    /// most (the lens before a move): the shared voxels are copied from it and only the rest is
    /// read. A volume another thread is loading (a prefetch, another view's frame) is waited
    /// for, not read twice; the wait counts as read time. A frame (`frame`) holds the frame
    /// gate while it loads itself, not while it waits, so a prefetch it waits for goes on.
    /// Returns whether this call loaded it.
    pub(crate) fn load(
        &self,
        ds: &dyn SourceDataset,
        level: usize,
        t: u64,
        region: Option<Region>,
        timings: &mut StageTimings,
        frame: bool,
    ) -> Result<(Arc<RenderVolume>, bool), ViewError> {
        let key = Self::key(ds, level, t, region);
        let cached = self.volumes.get(&key);
        if frame {
            self.count_frame_lookup(cached.is_some());
        }
        if let Some(v) = cached {
            return Ok((v, false));
        }
        let li = ds.info().level(level).ok_or_else(|| no_level(ds, level))?;
        let r = region.unwrap_or_else(|| li.dims.full_region());
        let bytes = r.voxels() * ds.info().voxel_type.size_bytes() as u64;
        self.load_key(&key, bytes, timings, frame, || {
            let vol = match region.and_then(|_| self.volumes.best_overlap(&key)) {
                Some((old, prev)) => ds.read_reusing(level, t, &r, &old, &prev)?,
                None => ds.read(level, t, &r)?,
            };
            Ok((vol, ds.placement(level, &r)))
        })
    }

    /// The context level as far as `view` sees it ([`ContextLoad::Seen`]): the cached partial
    /// volume that holds every block the view sees, or a new one that adds those blocks to the
    /// largest cached one (its voxels copied, only the new blocks read), which then replaces
    /// the partial volumes it covers. So a rank's tiles and a moving camera grow one volume.
    fn load_seen(
        &self,
        ds: &dyn SourceDataset,
        level: usize,
        t: u64,
        view: &View,
        timings: &mut StageTimings,
    ) -> Result<Arc<RenderVolume>, ViewError> {
        let full = ds
            .info()
            .level(level)
            .ok_or_else(|| no_level(ds, level))?
            .dims
            .full_region();
        let need = ChunkSet::seen(ds, level, view);
        let base = Self::key(ds, level, t, None);
        let prev = match self.volumes.seen(&base, &need) {
            Ok(v) => {
                self.count_frame_lookup(true);
                return Ok(v);
            }
            Err(prev) => prev,
        };
        self.count_frame_lookup(false);
        let want = prev
            .as_ref()
            .map_or(need.clone(), |(have, _)| have.union(&need));
        let key = VolumeKey {
            seen: Some(want.clone()),
            ..base
        };
        let bytes = full.voxels() * ds.info().voxel_type.size_bytes() as u64;
        let (v, loaded) = self.load_key(&key, bytes, timings, true, || {
            let prev = prev.as_ref().map(|(have, v)| (have, v.as_ref()));
            Ok((
                read_seen(ds, level, t, &want, prev)?,
                ds.placement(level, &full),
            ))
        })?;
        if loaded {
            self.volumes.forget_covered(&key);
            tracing::debug!(
                dataset = %ds.info().name,
                level,
                t,
                chunks = want.len(),
                of = want.blocks(),
                "context held in part"
            );
        }
        Ok(v)
    }

    /// Loads `key` once however many ask ([`VolumeCache::get_or_load`]): `read` gives its
    /// voxels and placement, made into a render volume, with room for its `bytes` of samples
    /// kept in the cache while it is read ([`VolumeCache::room_for`]). The read counts as read
    /// time, making the render volume as transfer time, and waiting for another loader as read
    /// time.
    fn load_key(
        &self,
        key: &VolumeKey,
        bytes: u64,
        timings: &mut StageTimings,
        frame: bool,
        read: impl FnOnce() -> Result<(AnyVolume, Placement), ViewError>,
    ) -> Result<(Arc<RenderVolume>, bool), ViewError> {
        let t_all = Instant::now();
        let mut own = 0.0;
        let res = self.volumes.get_or_load(key, || {
            let _room = self.volumes.room_for(bytes);
            let _busy = frame.then(|| self.gate.enter());
            let t0 = Instant::now();
            let (vol, placement) = read()?;
            timings.read_ms += t0.elapsed().as_secs_f64() * 1e3;
            let t1 = Instant::now();
            let rv = RenderVolume::new(vol, placement)
                .map_err(|e| ViewError::from_render("render volume", e))?;
            timings.transfer_ms += t1.elapsed().as_secs_f64() * 1e3;
            own = t0.elapsed().as_secs_f64() * 1e3;
            Ok(Arc::new(rv))
        });
        // Time spent waiting for another loader (before this call loaded it, or instead).
        timings.read_ms += (t_all.elapsed().as_secs_f64() * 1e3 - own).max(0.0);
        res
    }

    /// Renders one frame of `state` for `view`, encoded as `choose` says. The quality and the
    /// encoding are chosen once the volumes are loaded, from what loading them took (so a roam
    /// frame can spend on rendering what reading did not; one that reaches full quality goes
    /// out as the lossless final frame at once). The overlays are the viewer's
    /// ([`scene_overlays`]). Blocking: call it on a work pool.
    pub fn render(
        &self,
        state: &SceneState,
        view: &ViewSpec,
        choose: impl FnOnce(&StageTimings) -> (Quality, FrameFormat),
    ) -> Result<Rendered, ViewError> {
        self.render_with(state, view, LensNeed::Load, choose)
    }

    /// [`FrameService::render`], with what to do about a lens that is not in memory.
    pub fn render_with(
        &self,
        state: &SceneState,
        view: &ViewSpec,
        lens: LensNeed,
        choose: impl FnOnce(&StageTimings) -> (Quality, FrameFormat),
    ) -> Result<Rendered, ViewError> {
        let mut format = FrameFormat::Png;
        let drawn = self.draw_with(
            state,
            view,
            None,
            lens,
            |t| {
                let (q, f) = choose(t);
                format = f;
                q
            },
            |_| {},
        )?;
        let mut timings = drawn.timings;
        let t3 = Instant::now();
        let image = encode(&drawn.frame, format)?;
        timings.encode_ms = t3.elapsed().as_secs_f64() * 1e3;
        Ok(Rendered {
            image,
            pixels: Some(drawn.frame),
            format,
            quality: drawn.quality,
            context_level: drawn.levels.context,
            lens_level: drawn.levels.lens.map(|(l, _)| l),
            lens_region: drawn.levels.lens.map(|(_, r)| r),
            timings,
            render_seconds: drawn.render_seconds,
            complete: drawn.complete,
        })
    }

    /// Renders one frame of `state` for `view` as RGBA pixels, not encoded: loads the levels
    /// the state shows, lets `choose` pick the quality from what loading took, and renders
    /// with `overlays` (`None`: the viewer's, [`scene_overlays`]). While it loads its volumes
    /// itself and while it renders, the frame holds the frame gate, so that background
    /// prefetches pause. Blocking.
    pub fn draw(
        &self,
        state: &SceneState,
        view: &ViewSpec,
        overlays: Option<Overlays>,
        choose: impl FnOnce(&StageTimings) -> Quality,
    ) -> Result<Drawn, ViewError> {
        self.draw_with(state, view, overlays, LensNeed::Load, choose, |_| {})
    }

    /// [`FrameService::draw`], with what to do about a lens that is not in memory, and the
    /// renderer's settings changed by `adjust` after they are made from the state (`voltile
    /// render --no-early-termination`: the single-process image a sort-last render equals).
    pub fn draw_with(
        &self,
        state: &SceneState,
        view: &ViewSpec,
        overlays: Option<Overlays>,
        lens_need: LensNeed,
        choose: impl FnOnce(&StageTimings) -> Quality,
        adjust: impl FnOnce(&mut RenderSettings),
    ) -> Result<Drawn, ViewError> {
        let mut timings = StageTimings::default();
        let ds = self.open_scene("frame", state)?;
        let ds = ds.as_ref();
        let t = Self::time_step(ds, state);
        let mut levels = self.levels(ds, state);
        let rview = render_view(state.camera, view);
        // A lens the view cannot see is neither loaded nor drawn (a wall tile away from it).
        if let Some((ll, lr)) = levels.lens
            && !sees_region(ds, &rview, ll, &lr)
        {
            levels.lens = None;
        }
        let context = match self.limits.context_load {
            ContextLoad::Whole => {
                self.load(ds, levels.context, t, None, &mut timings, true)?
                    .0
            }
            ContextLoad::Seen => self.load_seen(ds, levels.context, t, &rview, &mut timings)?,
        };
        let mut complete = true;
        let lens = match levels.lens {
            // Fixed-rate playback shows what is loaded, and so does a frame that may not wait
            // for its lens: a lens not in memory is left out.
            Some((ll, lr))
                if state.playback.shows_what_is_loaded() || lens_need == LensNeed::InMemory =>
            {
                let cached = self.cached(ds, ll, t, Some(lr));
                self.count_frame_lookup(cached.is_some());
                if cached.is_some() {
                    cached
                } else {
                    // What has arrived of a lens read in progress, in front of the context,
                    // which stands in for the rest; else the context alone.
                    complete = false;
                    let part = self.arrived_lens(ds, ll, t, lr);
                    levels.lens = part.as_ref().map(|(sub, _)| (ll, *sub));
                    part.map(|(_, v)| v)
                }
            }
            Some((ll, lr)) => Some(self.load(ds, ll, t, Some(lr), &mut timings, true)?.0),
            None => None,
        };
        let quality = choose(&timings);
        let overlays = overlays.unwrap_or_else(|| scene_overlays(lens.is_some()));
        let mut rsettings = settings(state, quality, overlays);
        adjust(&mut rsettings);
        let scene = Scene {
            context: &context,
            lens: lens.as_deref(),
            settings: rsettings,
        };
        let _busy = self.gate.enter();
        let t2 = Instant::now();
        let frame = voltile_render::render(&scene, &rview)
            .map_err(|e| ViewError::from_render("render", e))?;
        let render_seconds = t2.elapsed().as_secs_f64();
        timings.render_ms = render_seconds * 1e3;
        Ok(Drawn {
            frame,
            quality,
            levels,
            timings,
            render_seconds,
            complete,
        })
    }
}

/// The best quality of a scene (its `quality`'s image scale and samples per voxel): that of
/// its refined frames, of `voltile render` and of a wall's refined pictures.
pub fn best_quality(state: &SceneState) -> Quality {
    Quality {
        image_scale: state.quality.image_scale,
        samples_per_voxel: state.quality.samples_per_voxel,
    }
}

/// Whether `view` may see `region` (voxels of `level`) of `ds`: its box in the world, one voxel
/// larger on every side (the trilinear and gradient footprint), against the view's window.
fn sees_region(ds: &dyn SourceDataset, view: &View, level: usize, region: &Region) -> bool {
    let n = region.dims().to_array();
    let (lo, hi) = grown_box(&ds.placement(level, region), [0; 3], n, 1.0);
    view.may_see_box(lo, hi)
}

/// The error for a level `ds` does not have.
fn no_level(ds: &dyn SourceDataset, level: usize) -> ViewError {
    ViewError::Invalid(format!("dataset {:?} has no level {level}", ds.info().name))
}

/// A scene's level choice: its fixed level (clamped to the pyramid) or the automatic one.
fn pick_level(choice: LevelChoice, auto: usize, levels: usize) -> usize {
    match choice {
        LevelChoice::Auto => auto,
        LevelChoice::Fixed(l) => l.min(levels.saturating_sub(1)),
    }
}

/// The stereo geometry of a view for `camera`, in world units: the view's [`StereoSpec`]
/// (default: a thirtieth of the viewing distance, with the zero-parallax plane through the
/// target) scaled by the camera's distance to its target.
pub fn view_stereo(camera: &Camera, spec: Option<StereoSpec>) -> Stereo {
    let d = camera.distance().max(1e-9);
    let s = spec.unwrap_or_default();
    Stereo {
        eye_separation: s.eye_separation * d,
        focal_distance: s.focal_distance * d,
    }
}

/// The default stereo geometry for `camera` ([`view_stereo`] of no [`StereoSpec`]).
pub fn default_stereo(camera: &Camera) -> Stereo {
    view_stereo(camera, None)
}

/// The renderer's view of a [`ViewSpec`]: the whole virtual frame's camera and frustum (one
/// eye of a stereo pair when asked), restricted to the view's tile.
pub fn render_view(camera: Camera, spec: &ViewSpec) -> View {
    let (fw, fh) = spec.full_size();
    let full = match spec.eye {
        None => View::new(camera, fw, fh),
        Some(eye) => View::eye(camera, fw, fh, eye, view_stereo(&camera, spec.stereo)),
    };
    match spec.tile {
        Some(t) => full.tile(PixelRect::new(t.x, t.y, spec.width, spec.height)),
        None => full,
    }
}

/// The overlays of the viewer's frames: the volume's outline, and the lens box when a lens is
/// shown.
pub fn scene_overlays(has_lens: bool) -> Overlays {
    Overlays {
        bounding_box: true,
        lens_box: has_lens,
        axes: false,
    }
}

/// The renderer's settings for a scene state at a quality, with `overlays`. Opacities refer to
/// the dataset's smallest level-0 voxel edge, whatever level is shown, so that a frame looks
/// the same at every level (and the lens the same as the context around it).
pub fn settings(state: &SceneState, quality: Quality, overlays: Overlays) -> RenderSettings {
    let mut s = RenderSettings::new(state.tf.clone());
    s.mode = match state.mode {
        RenderMode::Composite => voltile_render::RenderMode::Composite,
        RenderMode::Mip => voltile_render::RenderMode::Mip,
        RenderMode::Isosurface { value } => voltile_render::RenderMode::Isosurface { value },
    };
    s.shading = if state.shading {
        Shading::on()
    } else {
        Shading::default()
    };
    s.clip_planes = state
        .clip_planes
        .iter()
        .map(|p| ClipPlane {
            point: p.point,
            normal: p.normal,
        })
        .collect();
    // The crop box: its level-0 voxels' outer corners in world units.
    let sp = state.spacing.to_array();
    s.crop = state.crop.map(|r| {
        (
            std::array::from_fn(|a| r.min[a] as f64 * sp[a]),
            std::array::from_fn(|a| r.max[a] as f64 * sp[a]),
        )
    });
    // "Cut face shows data": 0 is off (the renderer's `None` keeps its empty-space skipping).
    s.cut_face_opacity = (state.cut_face_opacity > 0.0).then_some(state.cut_face_opacity);
    if state.slices.show_in_3d {
        let p = [state.slices.x, state.slices.y, state.slices.z];
        s.slices_in_view = [Axis::X, Axis::Y, Axis::Z]
            .iter()
            .enumerate()
            .map(|(a, &ax)| (ax, (p[a] as f64 + 0.5) * sp[a]))
            .collect();
    }
    s.quality = quality;
    let unit = state
        .spacing
        .to_array()
        .into_iter()
        .fold(f64::INFINITY, f64::min);
    s.opacity_unit_length = (unit > 0.0 && unit.is_finite()).then_some(unit);
    s.overlays = overlays;
    s
}

/// Writes an RGBA frame to a PNG file, alpha kept (batch renders, wall tiles), atomically.
pub fn save_png(frame: &Frame, path: &std::path::Path) -> Result<(), voltile_formats::FormatError> {
    voltile_formats::image::write_png(
        path,
        frame.width,
        frame.height,
        voltile_formats::image::PixelFormat::Rgba8,
        &frame.pixels,
    )
}

/// Encodes an RGBA frame (alpha dropped) as JPEG (quality 80) or PNG.
pub fn encode(frame: &Frame, format: FrameFormat) -> Result<Vec<u8>, ViewError> {
    let rgb = frame.to_rgb8();
    match format {
        FrameFormat::Png => voltile_formats::image::encode_png(
            frame.width,
            frame.height,
            voltile_formats::image::PixelFormat::Rgb8,
            &rgb,
        )
        .map_err(|e| ViewError::Internal(format!("PNG encoder: {e}"))),
        FrameFormat::Jpeg => {
            let (w, h) = (
                u16::try_from(frame.width).map_err(|_| {
                    ViewError::TooLarge(format!("JPEG width {} exceeds 65535", frame.width))
                })?,
                u16::try_from(frame.height).map_err(|_| {
                    ViewError::TooLarge(format!("JPEG height {} exceeds 65535", frame.height))
                })?,
            );
            let mut out = Vec::with_capacity(rgb.len() / 10 + 1024);
            let enc = jpeg_encoder::Encoder::new(&mut out, 80);
            enc.encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb)
                .map_err(|e| ViewError::Internal(format!("JPEG encoder: {e}")))?;
            Ok(out)
        }
    }
}
