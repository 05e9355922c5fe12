//! The walls whose tiles browsers show (`voltile serve --wall FILE`, page `wall.html`): each
//! wall's layout ([`voltile_cluster::Wall`], the same file `voltile wall` reads) and the present
//! barrier of its browser tiles ([`WallShown::ready`]).
//!
//! A browser tile asks for its picture of a scene revision; the server draws it with
//! [`voltile_cluster::Wall::picture`] (what a wall rank draws) and holds it until every tile of
//! the wall that is showing (it asked within [`ACTIVE`]) has its picture of that revision or a
//! later one, at most [`PRESENT_WAIT`]. So the tiles of a revision go out together, and a tile
//! whose browser went away holds the others back for one wait at most. The barrier's lock is a
//! leaf: taken alone, never across an await.
//!
//! While the scene changes, the tiles show drafts: each revision's quality is chosen once for
//! the whole wall ([`WallShown::quality_of`], by the first tile to draw it), at the interactive
//! quality of an adaptive controller fed with the slowest tile's render time of the revision
//! before, so that no tile is sharper than its neighbour; a draft is then refined to full
//! quality once the scene is quiet. Drafts and refined pictures pass the barrier as separate
//! steps ([`present_step`]). The quality lock is a leaf too, and never held with the barrier's.

use crate::sync::lock;
use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use tokio::sync::Notify;
use voltile_cluster::Wall;
use voltile_protocol::SceneState;
use voltile_render::{AdaptiveQuality, Quality};

/// A tile that asked for a picture within this long is showing: the barrier waits for it.
pub const ACTIVE: Duration = Duration::from_secs(10);
/// The longest a tile's picture waits at the barrier for the other tiles.
pub const PRESENT_WAIT: Duration = Duration::from_secs(2);
/// How long the scene must stay quiet before a draft is refined (as `voltile wall`'s default
/// `--refine-after-ms`).
pub const REFINE_AFTER: Duration = Duration::from_millis(150);
/// Revisions whose quality is remembered (a tile further behind draws at full quality).
const CHOICES_KEPT: usize = 16;

/// The barrier's step of a picture: a revision's draft comes before its refined picture, and
/// both before the next revision's.
pub fn present_step(rev: u64, refined: bool) -> u64 {
    rev.saturating_mul(2).saturating_add(refined as u64)
}

/// The walls of the server, by name (the wall file's stem).
#[derive(Debug, Default)]
pub struct Walls(BTreeMap<String, WallShown>);

impl Walls {
    pub fn new(walls: BTreeMap<String, Wall>) -> Walls {
        Walls(
            walls
                .into_iter()
                .map(|(name, wall)| (name, WallShown::new(wall)))
                .collect(),
        )
    }

    pub fn get(&self, name: &str) -> Option<&WallShown> {
        self.0.get(name)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&String, &WallShown)> {
        self.0.iter()
    }
}

/// One wall and the barrier of its browser tiles.
#[derive(Debug)]
pub struct WallShown {
    pub wall: Wall,
    tiles: Mutex<HashMap<String, TileSeen>>,
    changed: Notify,
    qualities: Mutex<Qualities>,
}

/// The quality chosen for each recent revision, and the controller that chooses drafts.
#[derive(Debug, Default)]
struct Qualities {
    /// (revision, quality of its first pictures), newest last.
    chosen: Vec<(u64, Quality)>,
    adaptive: Option<AdaptiveQuality>,
    /// The slowest draw of the newest draft revision so far: (revision, quality, seconds).
    slowest: Option<(u64, Quality, f64)>,
}

#[derive(Debug, Clone, Copy)]
struct TileSeen {
    /// When the tile last asked for a picture.
    asked: Instant,
    /// The newest revision it has a picture of.
    ready: Option<u64>,
}

impl WallShown {
    fn new(wall: Wall) -> WallShown {
        WallShown {
            wall,
            tiles: Mutex::new(HashMap::new()),
            changed: Notify::new(),
            qualities: Mutex::new(Qualities::default()),
        }
    }

    /// The quality of revision `rev`'s first pictures (`state`: the scene at it), the same for
    /// every tile: chosen by the first tile that draws it, at the interactive quality when the
    /// scene is `moving` (a newer revision was waiting when the tile asked) and the scene's
    /// quality is adaptive, else at full quality. A quality below full is a draft.
    pub fn quality_of(&self, rev: u64, state: &SceneState, moving: bool) -> Quality {
        let full = voltile_view::best_quality(state);
        let mut guard = lock(&self.qualities);
        let q = &mut *guard;
        if let Some(&(_, chosen)) = q.chosen.iter().find(|(r, _)| *r == rev) {
            return chosen;
        }
        let a = AdaptiveQuality::retarget(&mut q.adaptive, state.quality.target_ms / 1e3, full);
        if let Some((_, drawn, seconds)) = q.slowest.take() {
            a.record(drawn, seconds);
        }
        let chosen = if moving && state.quality.adaptive {
            a.choose()
        } else {
            full
        };
        q.chosen.push((rev, chosen));
        if q.chosen.len() > CHOICES_KEPT {
            q.chosen.remove(0);
        }
        chosen
    }

    /// A tile drew revision `rev` at `quality` in `seconds`: the slowest of a draft revision
    /// sets the next draft's quality.
    pub fn drawn(&self, rev: u64, quality: Quality, seconds: f64) {
        let mut q = lock(&self.qualities);
        let slower = match q.slowest {
            Some((r, _, s)) => r < rev || (r == rev && seconds > s),
            None => true,
        };
        if slower {
            q.slowest = Some((rev, quality, seconds));
        }
    }

    /// Tile `id` asks for a picture: it is showing, and the barrier waits for it.
    pub fn asked(&self, id: &str) {
        let mut t = lock(&self.tiles);
        let e = t.entry(id.to_string()).or_insert(TileSeen {
            asked: Instant::now(),
            ready: None,
        });
        e.asked = Instant::now();
    }

    /// Tile `id` has its picture of step `rev` ([`present_step`]): waits until every showing
    /// tile has one of `rev` or later, at most `limit`. True when they all had it (false: the
    /// picture goes out alone, a tile being late or gone).
    pub async fn ready(&self, id: &str, rev: u64, limit: Duration) -> bool {
        {
            let mut t = lock(&self.tiles);
            let e = t.entry(id.to_string()).or_insert(TileSeen {
                asked: Instant::now(),
                ready: None,
            });
            e.ready = Some(e.ready.map_or(rev, |r| r.max(rev)));
        }
        self.changed.notify_waiters();
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            // Registered before the check, so a tile that becomes ready in between still
            // wakes this one.
            let woken = self.changed.notified();
            tokio::pin!(woken);
            woken.as_mut().enable();
            if self.all_ready(rev) {
                return true;
            }
            if tokio::time::timeout_at(deadline, woken).await.is_err() {
                return self.all_ready(rev);
            }
        }
    }

    /// Whether every showing tile has a picture of `rev` or later.
    fn all_ready(&self, rev: u64) -> bool {
        let now = Instant::now();
        lock(&self.tiles)
            .values()
            .filter(|s| now.duration_since(s.asked) < ACTIVE)
            .all(|s| s.ready.is_some_and(|r| r >= rev))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn shown() -> Arc<WallShown> {
        let wall = voltile_cluster::parse_wall(
            std::path::Path::new("w.toml"),
            "ranks = 2\n[grid]\ncolumns = 2\nrows = 1\ntile_width = 8\ntile_height = 8\n",
        )
        .unwrap();
        Arc::new(WallShown::new(wall))
    }

    /// A tile's picture waits for the other showing tile's picture of the same revision, and
    /// goes out alone after the limit when that tile is late.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn tiles_of_a_revision_go_out_together() {
        let w = shown();
        w.asked("r0c0");
        w.asked("r0c1");
        let w2 = w.clone();
        let first = tokio::spawn(async move {
            let t0 = Instant::now();
            let together = w2.ready("r0c0", 3, Duration::from_secs(5)).await;
            (together, t0.elapsed())
        });
        tokio::time::sleep(Duration::from_millis(200)).await;
        assert!(!first.is_finished(), "r0c0 waits for r0c1");
        assert!(w.ready("r0c1", 3, Duration::from_secs(5)).await);
        let (together, waited) = first.await.unwrap();
        assert!(
            together && waited >= Duration::from_millis(150),
            "{waited:?}"
        );
        // A later revision of one tile: the other is late, so it goes out alone.
        let t0 = Instant::now();
        assert!(!w.ready("r0c0", 4, Duration::from_millis(300)).await);
        assert!(t0.elapsed() >= Duration::from_millis(250));
        // A tile ahead counts as ready for an older revision.
        assert!(w.ready("r0c1", 2, Duration::from_millis(300)).await);
    }
}
