//! One rank of a sort-last render of a stored scene (`voltile render --distributed`): which
//! level is drawn and which brick of it this rank owns ([`SortLastRank::new`]), the brick read
//! alone — its voxels and ghost layer, never the whole level — and rendered through the frame
//! service's volume cache and settings ([`SortLastRank::render`]), then the bounded meeting
//! ([`crate::ready_together`]) and the composite ([`composite_bricks`]: radix-k, the frame
//! finished over the background on rank 0).

use crate::sortlast::{SwapStats, composite_radix_k};
use crate::{Fabric, WallError};
use std::sync::Arc;
use std::time::{Duration, Instant};
use voltile_core::Region;
use voltile_protocol::{LevelChoice, SceneState, ViewSpec};
use voltile_render::{
    Frame, KdBricks, Overlays, PremultipliedImage, Quality, Scene, ghost_voxels, render_brick,
};
use voltile_view::{FrameService, SourceDataset, ViewError, render_view, settings};

/// The ghost layer the automatic level choice allows for (the larger of [`ghost_voxels`]).
const GHOST_MAX: u64 = 2;

/// This rank's part of a sort-last render: the dataset, the level drawn, its kd split into
/// one brick per rank, and this rank's brick.
pub struct SortLastRank {
    ds: Arc<dyn SourceDataset>,
    level: usize,
    bricks: KdBricks,
    rank: usize,
}

impl std::fmt::Debug for SortLastRank {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SortLastRank")
            .field("dataset", &self.ds.info().name)
            .field("level", &self.level)
            .field("brick", &self.brick())
            .finish()
    }
}

/// One rank's rendered brick, ready to composite.
#[derive(Debug)]
pub struct RenderedBrick {
    image: PremultipliedImage,
    /// The bricks front to back in the view (rank `r` holds brick `r`).
    order: Vec<usize>,
    background: [f32; 4],
    /// Reading the brick (0 when it was in the cache) and ray casting it.
    pub read_ms: f64,
    pub render_ms: f64,
    /// Bytes of the brick's render volume (samples and macro cells): all the volume this rank
    /// holds.
    pub volume_bytes: u64,
}

impl SortLastRank {
    /// Rank `rank` of a job of `ranks` (a power of two) drawing `state`'s dataset (a state
    /// with a lens is refused): at the
    /// state's fixed level, or on `auto` the finest level whose largest brick (with two voxels
    /// of ghost layer) fits the service's context budget (so a level too large for any one
    /// process is drawn by enough ranks).
    pub fn new(
        service: &FrameService,
        state: &SceneState,
        rank: usize,
        ranks: usize,
    ) -> Result<SortLastRank, ViewError> {
        if state.lens.is_some() {
            return Err(ViewError::Invalid(
                "a sort-last render draws one level of the whole volume: the scene's lens \
                 cannot be shown (give a scene without one)"
                    .into(),
            ));
        }
        let ds = service.open_scene("frame", state)?;
        let info = ds.info();
        let nlev = info.levels.len();
        let split = |level: usize| -> Result<KdBricks, ViewError> {
            let li = info.level(level).ok_or_else(|| {
                ViewError::Invalid(format!("dataset {:?} has no level {level}", info.name))
            })?;
            KdBricks::new(li.dims, ds.placement(level, &li.dims.full_region()), ranks)
                .map_err(|e| ViewError::from_render(&format!("level {level}"), e))
        };
        let (level, bricks) = match state.context_level {
            LevelChoice::Fixed(l) => {
                let l = l.min(nlev.saturating_sub(1));
                (l, split(l)?)
            }
            LevelChoice::Auto => {
                let budget = service.limits().context_voxels;
                let fits = |kd: &KdBricks| {
                    (0..kd.len()).all(|b| {
                        let d = kd.ghosted(b, GHOST_MAX).dims();
                        d.x.saturating_mul(d.y).saturating_mul(d.z) <= budget
                    })
                };
                let mut pick = None;
                for l in 0..nlev {
                    if let Ok(kd) = split(l) {
                        let ok = fits(&kd);
                        pick = Some((l, kd));
                        if ok {
                            break;
                        }
                    }
                }
                match pick {
                    Some(p) => p,
                    None => (0, split(0)?),
                }
            }
        };
        if rank >= bricks.len() {
            return Err(ViewError::Invalid(format!(
                "rank {rank} of a job of {ranks}"
            )));
        }
        Ok(SortLastRank {
            ds,
            level,
            bricks,
            rank,
        })
    }

    /// The level drawn.
    pub fn level(&self) -> usize {
        self.level
    }

    /// The split of that level.
    pub fn bricks(&self) -> &KdBricks {
        &self.bricks
    }

    /// The voxels this rank owns (of the level drawn).
    pub fn brick(&self) -> Region {
        self.bricks.brick(self.rank)
    }

    /// Reads this rank's brick with its ghost layer (once: the service caches it) and ray
    /// casts it for `state` (composite mode; what a brick cannot draw is refused, see
    /// [`render_brick`]) and `view` at full quality, without overlays.
    pub fn render(
        &self,
        service: &FrameService,
        state: &SceneState,
        view: &ViewSpec,
    ) -> Result<RenderedBrick, ViewError> {
        let quality = Quality {
            image_scale: 1.0,
            samples_per_voxel: state.quality.samples_per_voxel,
        };
        let s = settings(state, quality, Overlays::default());
        let region = self.bricks.ghosted(self.rank, ghost_voxels(&s));
        let t = FrameService::time_step(self.ds.as_ref(), state);
        let t0 = Instant::now();
        let vol = service.volume(self.ds.as_ref(), self.level, t, Some(region))?;
        let read_ms = t0.elapsed().as_secs_f64() * 1e3;
        let background = s.background;
        let volume_bytes = vol.bytes() as u64;
        let scene = Scene {
            context: &vol,
            lens: None,
            settings: s,
        };
        let rview = render_view(state.camera, view);
        let t1 = Instant::now();
        let image = render_brick(&scene, &rview, &self.bricks, self.rank)
            .map_err(|e| ViewError::from_render(&format!("brick {}", self.rank), e))?;
        let render_ms = t1.elapsed().as_secs_f64() * 1e3;
        let order = self.bricks.front_to_back(&rview);
        Ok(RenderedBrick {
            image,
            order,
            background,
            read_ms,
            render_ms,
            volume_bytes,
        })
    }
}

/// Composites every rank's brick by radix-k in groups of at most `radix` ranks
/// ([`crate::radix_rounds`]; each wait at most `timeout`): the frame on rank `display`
/// (finished over the background), `None` on the others, and this rank's bytes sent.
pub fn composite_bricks(
    fabric: &dyn Fabric,
    brick: RenderedBrick,
    radix: usize,
    display: usize,
    timeout: Duration,
) -> Result<(Option<Frame>, SwapStats), WallError> {
    composite_radix_k(
        fabric,
        brick.image,
        &brick.order,
        radix,
        display,
        brick.background,
        timeout,
    )
}
