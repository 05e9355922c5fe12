//! The cache of render volumes ([`VolumeCache`]): whole levels and lens regions, bounded in
//! bytes, least recently used out first, each loaded once however many frames, prefetches or
//! panels ask for it at the same time.

use crate::locks::lock;
use crate::seen::ChunkSet;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use voltile_core::memory::{Evict, MemoryPool, Share};
use voltile_render::RenderVolume;

/// Key of a cached render volume: one level (and time step) of one import of a dataset, and the
/// region read (None: the whole level), or the chunks of the whole level it holds (a wall
/// rank's context, [`crate::ContextLoad::Seen`]).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct VolumeKey {
    pub dataset: String,
    /// Distinguishes re-imports under the same name.
    pub generation: String,
    pub level: usize,
    pub t: u64,
    pub region: Option<voltile_core::Region>,
    /// The blocks held of a level read in part (`region` is then `None`); `None`: all of it.
    pub seen: Option<ChunkSet>,
}

impl VolumeKey {
    /// Whether `other` is of the same import, level and time step (any region or part).
    fn same_level(&self, other: &VolumeKey) -> bool {
        self.dataset == other.dataset
            && self.generation == other.generation
            && self.level == other.level
            && self.t == other.t
    }
}

/// A small LRU of render volumes, bounded in bytes. A volume being loaded is loaded once:
/// [`VolumeCache::get_or_load`] makes a second asker (a frame needing the lens a prefetch is
/// building) wait for the first instead of reading it again, and a background loader holding
/// a [`Claim`] sees that someone waits for it ([`Claim::waited_for`]) and stops yielding to
/// frames.
///
/// The budget is an account in a [`MemoryPool`]: a pool of its own (a fixed budget,
/// [`VolumeCache::new`]) or a server's, which lends memory between the caches and the requests
/// and may tell this cache to evict ([`VolumeCache::in_pool`]). The newest entry is kept even
/// when it alone is over the budget: it is the volume a frame is drawing.
///
/// Lock order: `loading` before `entries`, never the other way round; `entries` before the
/// pool's lock.
#[derive(Debug)]
pub struct VolumeCache {
    share: Share,
    entries: Mutex<Vec<(VolumeKey, Arc<RenderVolume>)>>,
    /// Keys being loaded now, each with its load's ticket and how many askers wait for it.
    loading: Mutex<HashMap<VolumeKey, InFlight>>,
    loaded: Condvar,
    tickets: AtomicU64,
    /// Bytes of room kept for loads in progress ([`VolumeCache::room_for`]); changed with
    /// `entries` locked.
    pending: AtomicU64,
}

/// Room in the cache's account for a volume being loaded ([`VolumeCache::room_for`]), given
/// back when dropped.
#[derive(Debug)]
pub struct Room<'a> {
    cache: &'a VolumeCache,
    bytes: u64,
}

impl Drop for Room<'_> {
    fn drop(&mut self) {
        let e = self.cache.entries();
        self.cache.pending.fetch_sub(self.bytes, Ordering::Relaxed);
        self.cache.report(&e);
    }
}

/// One load in flight: its ticket (told apart from a later load of the same key) and the
/// askers waiting for it.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    ticket: u64,
    waiters: usize,
}

/// The right to load one key ([`VolumeCache::claim`], or inside
/// [`VolumeCache::get_or_load`]): others asking for the key wait until it is finished or
/// dropped. Dropped unfinished (the load was given up, failed or panicked), it wakes the
/// waiters and one of them loads the key itself.
#[derive(Debug)]
pub struct Claim<'a> {
    cache: &'a VolumeCache,
    key: VolumeKey,
    ticket: u64,
}

impl Drop for Claim<'_> {
    fn drop(&mut self) {
        let mut l = lock(&self.cache.loading);
        if l.get(&self.key).is_some_and(|f| f.ticket == self.ticket) {
            l.remove(&self.key);
        }
        drop(l);
        self.cache.loaded.notify_all();
    }
}

impl Claim<'_> {
    /// Whether someone waits for this load now (a frame that needs the volume).
    pub fn waited_for(&self) -> bool {
        lock(&self.cache.loading)
            .get(&self.key)
            .is_some_and(|f| f.ticket == self.ticket && f.waiters > 0)
    }

    /// Caches the loaded volume and wakes the waiters, who find it.
    pub fn finish(self, v: Arc<RenderVolume>) {
        // Inserted before the claim leaves the loading set (on drop), so a waiter finds it.
        self.cache.insert(self.key.clone(), v);
    }
}

impl VolumeCache {
    /// A cache with a fixed budget of `budget_bytes`.
    pub fn new(budget_bytes: usize) -> Self {
        Self::with_share(Share::fixed(NAME, budget_bytes as u64))
    }

    /// A cache whose volumes are held in `pool`: never made to evict below `floor` bytes, and
    /// free to grow into whatever the pool's other users leave.
    pub fn in_pool(pool: &Arc<MemoryPool>, floor: u64) -> Arc<Self> {
        let cache = Arc::new(Self::with_share(pool.share(
            NAME,
            floor,
            pool.total_bytes(),
        )));
        cache.share.set_evict(&cache);
        cache
    }

    fn with_share(share: Share) -> Self {
        VolumeCache {
            share,
            entries: Mutex::new(Vec::new()),
            loading: Mutex::new(HashMap::new()),
            loaded: Condvar::new(),
            tickets: AtomicU64::new(0),
            pending: AtomicU64::new(0),
        }
    }

    /// Keeps room for a volume of about `bytes` that is about to be loaded, so that its memory
    /// is in the cache's account (older volumes evicted to make it, the newest kept) while the
    /// load allocates, before the volume is inserted: in a pool, requests then cannot be lent
    /// those bytes meanwhile. Drop the room before inserting the volume.
    pub fn room_for(&self, bytes: u64) -> Room<'_> {
        let mut e = self.entries();
        let pending = self.pending.load(Ordering::Relaxed);
        let room = self.share.admit(held(&e) + pending, bytes);
        while held(&e) + pending + bytes > room.limit && e.len() > 1 {
            e.remove(0);
        }
        self.pending.fetch_add(bytes, Ordering::Relaxed);
        self.report(&e);
        drop(e);
        room.shed_others();
        Room { cache: self, bytes }
    }

    /// The most this cache could hold now (all of a fixed budget; in a pool, what the others
    /// leave).
    pub fn budget_bytes(&self) -> u64 {
        self.share.limit()
    }

    fn entries(&self) -> MutexGuard<'_, Vec<(VolumeKey, Arc<RenderVolume>)>> {
        lock(&self.entries)
    }

    /// Tells the pool what `entries` and the loads in progress hold (called with the entries'
    /// lock held).
    fn report(&self, entries: &[(VolumeKey, Arc<RenderVolume>)]) {
        let pending = self.pending.load(Ordering::Relaxed);
        self.share.report_pinned(held(entries) + pending, pending);
    }

    /// The right to load `key`, unless it is cached or being loaded already. Never waits.
    pub fn claim(&self, key: &VolumeKey) -> Option<Claim<'_>> {
        let mut l = lock(&self.loading);
        if l.contains_key(key) || self.contains(key) {
            return None;
        }
        Some(self.claim_locked(&mut l, key))
    }

    fn claim_locked(&self, l: &mut HashMap<VolumeKey, InFlight>, key: &VolumeKey) -> Claim<'_> {
        let ticket = self.tickets.fetch_add(1, Ordering::Relaxed);
        l.insert(key.clone(), InFlight { ticket, waiters: 0 });
        Claim {
            cache: self,
            key: key.clone(),
            ticket,
        }
    }

    /// The cached volume for `key`, or the one `load` builds (cached when it succeeds); `true`
    /// when it was loaded by this call. Waits while another thread loads the same key (counted
    /// as its waiter, see [`Claim::waited_for`]).
    pub fn get_or_load<E>(
        &self,
        key: &VolumeKey,
        load: impl FnOnce() -> Result<Arc<RenderVolume>, E>,
    ) -> Result<(Arc<RenderVolume>, bool), E> {
        let claim = {
            let mut l = lock(&self.loading);
            loop {
                let Some(f) = l.get_mut(key) else {
                    // Loaders insert before leaving the set, so a finished load is seen here.
                    if let Some(v) = self.get(key) {
                        return Ok((v, false));
                    }
                    break self.claim_locked(&mut l, key);
                };
                f.waiters += 1;
                let ticket = f.ticket;
                l = self.loaded.wait(l).unwrap_or_else(|p| p.into_inner());
                if let Some(f) = l.get_mut(key)
                    && f.ticket == ticket
                {
                    f.waiters -= 1;
                }
            }
        };
        let v = load()?;
        claim.finish(v.clone());
        Ok((v, true))
    }

    /// The cached region volume of the same dataset, level and time step as `key` that shares
    /// the most voxels with `key`'s region, with its region.
    pub fn best_overlap(
        &self,
        key: &VolumeKey,
    ) -> Option<(voltile_core::Region, Arc<RenderVolume>)> {
        let want = key.region?;
        let e = self.entries();
        e.iter()
            .filter(|(k, _)| k.same_level(key))
            .filter_map(|(k, v)| {
                let r = k.region?;
                let n = r.intersect(&want).voxels();
                (n > 0).then(|| (n, r, v.clone()))
            })
            .max_by_key(|(n, _, _)| *n)
            .map(|(_, r, v)| (r, v))
    }

    /// The cached partial volumes of `key`'s dataset, level and time step
    /// ([`VolumeKey::seen`]): one whose blocks cover `need` (taken as used), else the one
    /// holding the most blocks, with its blocks, to build on.
    pub fn seen(
        &self,
        key: &VolumeKey,
        need: &ChunkSet,
    ) -> Result<Arc<RenderVolume>, Option<(ChunkSet, Arc<RenderVolume>)>> {
        let mut e = self.entries();
        let same = |k: &VolumeKey| k.same_level(key) && k.region.is_none();
        if let Some(i) = e
            .iter()
            .position(|(k, _)| same(k) && k.seen.as_ref().is_some_and(|s| s.covers(need)))
        {
            let item = e.remove(i);
            let v = item.1.clone();
            e.push(item);
            return Ok(v);
        }
        Err(e
            .iter()
            .filter_map(|(k, v)| Some((k.seen.as_ref().filter(|_| same(k))?, v)))
            .max_by_key(|(s, _)| s.len())
            .map(|(s, v)| (s.clone(), v.clone())))
    }

    /// Drops the partial volumes that `key` (a partial volume just cached) covers.
    pub fn forget_covered(&self, key: &VolumeKey) {
        let Some(holds) = &key.seen else { return };
        let mut e = self.entries();
        e.retain(|(k, _)| {
            k == key || !(k.same_level(key) && k.seen.as_ref().is_some_and(|s| holds.covers(s)))
        });
        self.report(&e);
    }

    pub fn get(&self, key: &VolumeKey) -> Option<Arc<RenderVolume>> {
        let mut e = self.entries();
        let i = e.iter().position(|(k, _)| k == key)?;
        let item = e.remove(i);
        let v = item.1.clone();
        e.push(item);
        Some(v)
    }

    pub fn insert(&self, key: VolumeKey, v: Arc<RenderVolume>) {
        let mut e = self.entries();
        e.retain(|(k, _)| k != &key);
        let pending = self.pending.load(Ordering::Relaxed);
        let room = self.share.admit(held(&e) + pending, v.bytes() as u64);
        e.push((key, v));
        // Least recently used out first; the newest stays.
        while held(&e) + pending > room.limit && e.len() > 1 {
            e.remove(0);
        }
        self.report(&e);
        drop(e);
        room.shed_others();
    }

    /// Whether `key` is cached (without touching its LRU place).
    pub fn contains(&self, key: &VolumeKey) -> bool {
        self.entries().iter().any(|(k, _)| k == key)
    }

    /// Whether a region volume of `dataset` at `level` and time step `t` is cached.
    pub fn has_region(
        &self,
        dataset: &str,
        level: usize,
        t: u64,
        region: voltile_core::Region,
    ) -> bool {
        self.entries().iter().any(|(k, _)| {
            k.dataset == dataset && k.level == level && k.t == t && k.region == Some(region)
        })
    }

    /// Drops every entry of a dataset (after it was removed or replaced).
    pub fn forget(&self, dataset: &str) {
        let mut e = self.entries();
        e.retain(|(k, _)| k.dataset != dataset);
        self.report(&e);
    }
}

/// The name of the cache's account in a pool.
const NAME: &str = "render volumes";

/// Bytes of the volumes in `entries`.
fn held(entries: &[(VolumeKey, Arc<RenderVolume>)]) -> u64 {
    entries.iter().map(|(_, v)| v.bytes() as u64).sum()
}

impl Evict for VolumeCache {
    fn evict_to(&self, target: u64) {
        let mut e = self.entries();
        let pending = self.pending.load(Ordering::Relaxed);
        while held(&e) + pending > target && !e.is_empty() {
            e.remove(0);
        }
        self.report(&e);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A zero u8 volume of `n`³ voxels.
    fn cube(n: u64) -> Arc<RenderVolume> {
        Arc::new(
            RenderVolume::from_volume(voltile_core::Volume::<u8>::zeros(voltile_core::Dims::new(
                n, n, n,
            )))
            .unwrap(),
        )
    }

    /// The key of level `i` of one dataset.
    fn key(i: usize) -> VolumeKey {
        VolumeKey {
            dataset: "d".into(),
            generation: "g".into(),
            level: i,
            t: 0,
            region: None,
            seen: None,
        }
    }

    #[test]
    fn volume_cache_stays_within_budget() {
        let one = cube(32).bytes();
        let cache = VolumeCache::new(one * 2 + one / 2);
        for i in 0..5 {
            cache.insert(key(i), cube(32));
        }
        assert!(cache.get(&key(0)).is_none());
        assert!(cache.get(&key(4)).is_some());
        assert!(cache.get(&key(3)).is_some());
        assert!(cache.get(&key(2)).is_none());
        cache.forget("d");
        assert!(cache.get(&key(4)).is_none());
    }

    #[test]
    fn a_pool_takes_volumes_back_and_the_newest_stays() {
        let one = cube(32).bytes() as u64;
        let pool = MemoryPool::new(10 * one);
        let cache = VolumeCache::in_pool(&pool, one);
        for i in 0..10 {
            cache.insert(key(i), cube(32));
        }
        assert_eq!(cache.budget_bytes(), 10 * one);
        assert!(cache.contains(&key(0)));
        // A request takes six volumes' worth: the six least recently used go before the grant.
        let r = pool.try_reserve(6 * one).unwrap();
        assert!(!cache.contains(&key(5)) && cache.contains(&key(6)));
        assert_eq!(pool.holdings()[0].held, 4 * one);
        assert_eq!(cache.budget_bytes(), 4 * one);
        // While it holds them, new volumes evict older ones, down to the newest alone.
        for i in 10..14 {
            cache.insert(key(i), cube(32));
        }
        assert!(!cache.contains(&key(9)) && cache.contains(&key(10)));
        cache.insert(key(20), cube(64));
        assert!(cache.contains(&key(20)) && !cache.contains(&key(13)));
        drop(r);
        assert_eq!(cache.budget_bytes(), 10 * one);
        cache.forget("d");
        // Room for a load is counted before the volume exists, and not lent to requests.
        for i in 0..4 {
            cache.insert(key(i), cube(32));
        }
        let room = cache.room_for(5 * one);
        assert_eq!(pool.holdings()[0].held, 9 * one);
        // One free, and the four cached (the room alone is above the floor).
        assert_eq!(pool.available_bytes(), 5 * one);
        let r = pool.try_reserve(4 * one).unwrap();
        // Three of the four cached volumes went for it; the room stayed.
        assert_eq!(pool.holdings()[0].held, 6 * one);
        assert!(cache.contains(&key(3)) && !cache.contains(&key(2)));
        drop(room);
        assert_eq!(pool.holdings()[0].held, one);
        drop(r);
    }
}
