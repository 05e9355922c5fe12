//! The bounded, thread-safe chunk cache shared by every dataset of a [`crate::Store`].
//!
//! Entries are decoded chunks (native-endian bytes) in an `Arc`, keyed by dataset (its path plus
//! the import's unique id, so a re-imported name never sees stale chunks), level, time step and
//! chunk index. When the byte budget is exceeded the least-recently-used entries go. One mutex
//! guards the map; it is taken once per chunk, never per voxel, and decoding happens outside it.
//!
//! The budget is an account in a [`MemoryPool`]: a pool of its own by default (a fixed budget),
//! or a server's pool ([`ChunkCache::lend_from`]), which lends the memory between this cache, the
//! render volumes and the requests and may tell this cache to evict ([`Evict`]). The cache's lock
//! is taken before the pool's, never after.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, MutexGuard};
use voltile_core::memory::{Evict, MemoryPool, Share};

/// Counters of a [`ChunkCache`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CacheStats {
    pub hits: u64,
    pub misses: u64,
    /// Decoded bytes held now.
    pub bytes: u64,
    /// Chunks held now.
    pub entries: u64,
}

/// Identifies one decoded chunk.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub(crate) struct ChunkKey {
    pub dataset: Arc<str>,
    pub level: u32,
    pub t: u64,
    /// Chunk index `[z, y, x]` (inner chunks when sharded).
    pub chunk: [u64; 3],
}

/// A decoded chunk; `None` data means the chunk is absent on disk (all fill value).
pub(crate) type ChunkData = Arc<Option<Vec<u8>>>;

struct Entry {
    data: ChunkData,
    tick: u64,
    bytes: u64,
}

struct Inner {
    map: HashMap<ChunkKey, Entry>,
    order: BTreeMap<u64, ChunkKey>,
    tick: u64,
    bytes: u64,
    share: Share,
    hits: u64,
    misses: u64,
}

/// Byte-budgeted LRU cache of decoded chunks.
pub(crate) struct ChunkCache {
    inner: Mutex<Inner>,
}

impl ChunkCache {
    pub fn new(budget: u64) -> Self {
        ChunkCache {
            inner: Mutex::new(Inner {
                map: HashMap::new(),
                order: BTreeMap::new(),
                tick: 0,
                bytes: 0,
                share: Share::fixed(NAME, budget),
                hits: 0,
                misses: 0,
            }),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves consistent data (every update is complete
        // before anything can panic), so a poisoned lock is still usable.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A fixed budget of `budget` bytes (leaving any pool it was lent from).
    pub fn set_budget(&self, budget: u64) {
        let mut g = self.lock();
        g.share = Share::fixed(NAME, budget);
        g.evict_to(budget);
    }

    /// Holds this cache's chunks in `pool`: never made to evict below `floor` bytes, and free to
    /// grow into whatever the pool's other users leave.
    pub fn lend_from(self: &Arc<Self>, pool: &Arc<MemoryPool>, floor: u64) {
        let share = pool.share(NAME, floor, pool.total_bytes());
        share.set_evict(self);
        let mut g = self.lock();
        g.share = share;
        let limit = g.share.limit();
        g.evict_to(limit);
    }

    /// The most this cache could hold now.
    pub fn budget(&self) -> u64 {
        self.lock().share.limit()
    }

    pub fn get(&self, key: &ChunkKey) -> Option<ChunkData> {
        let mut g = self.lock();
        g.tick += 1;
        let tick = g.tick;
        let Some(e) = g.map.get_mut(key) else {
            g.misses += 1;
            return None;
        };
        let old = std::mem::replace(&mut e.tick, tick);
        let data = e.data.clone();
        g.order.remove(&old);
        g.order.insert(tick, key.clone());
        g.hits += 1;
        Some(data)
    }

    /// Inserts a chunk (bytes counted as its decoded size; an absent chunk costs a little).
    pub fn insert(&self, key: ChunkKey, data: ChunkData) {
        let bytes = data.as_ref().as_ref().map_or(64, |v| v.len() as u64);
        let mut g = self.lock();
        if let Some(old) = g.map.remove(&key) {
            g.order.remove(&old.tick);
            g.bytes -= old.bytes;
        }
        let room = g.share.admit(g.bytes, bytes);
        if bytes <= room.limit {
            // The older entries make room (reported once, with the new entry in: a report
            // without it would show its bytes free to the pool meanwhile).
            g.evict_lru(room.limit - bytes);
            g.tick += 1;
            let tick = g.tick;
            g.map.insert(key.clone(), Entry { data, tick, bytes });
            g.order.insert(tick, key);
            g.bytes += bytes;
        }
        g.share.report(g.bytes);
        drop(g);
        room.shed_others();
    }

    pub fn stats(&self) -> CacheStats {
        let g = self.lock();
        CacheStats {
            hits: g.hits,
            misses: g.misses,
            bytes: g.bytes,
            entries: g.map.len() as u64,
        }
    }

    /// Drops every entry and resets the counters.
    pub fn clear(&self) {
        let mut g = self.lock();
        g.map.clear();
        g.order.clear();
        g.bytes = 0;
        g.hits = 0;
        g.misses = 0;
        g.share.report(0);
    }

    /// Drops the entries of the dataset at a path (after remove or overwrite).
    pub fn evict_prefix(&self, path: &str) {
        let mut g = self.lock();
        let keys: Vec<(u64, ChunkKey)> = g
            .map
            .iter()
            .filter(|(k, _)| {
                k.dataset
                    .strip_prefix(path)
                    .is_some_and(|r| r.starts_with('#'))
            })
            .map(|(k, e)| (e.tick, k.clone()))
            .collect();
        for (tick, k) in keys {
            if let Some(e) = g.map.remove(&k) {
                g.bytes -= e.bytes;
            }
            g.order.remove(&tick);
        }
        g.share.report(g.bytes);
    }
}

/// The name of the cache's account in a pool.
const NAME: &str = "chunk cache";

impl Evict for ChunkCache {
    fn evict_to(&self, target: u64) {
        self.lock().evict_to(target);
    }
}

impl Inner {
    /// Drops least recently used entries until at most `target` bytes are held, and tells the
    /// pool what is held then.
    fn evict_to(&mut self, target: u64) {
        self.evict_lru(target);
        self.share.report(self.bytes);
    }

    /// Drops least recently used entries until at most `target` bytes are held.
    fn evict_lru(&mut self, target: u64) {
        while self.bytes > target {
            let Some((_, key)) = self.order.pop_first() else {
                break;
            };
            if let Some(e) = self.map.remove(&key) {
                self.bytes -= e.bytes;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn key(i: u64) -> ChunkKey {
        ChunkKey {
            dataset: Arc::from("d#1"),
            level: 0,
            t: 0,
            chunk: [0, 0, i],
        }
    }

    #[test]
    fn lru_eviction_by_bytes() {
        let c = ChunkCache::new(300);
        for i in 0..3 {
            c.insert(key(i), Arc::new(Some(vec![0u8; 100])));
        }
        assert_eq!(c.stats().entries, 3);
        // Touch 0 so that 1 is the least recently used.
        assert!(c.get(&key(0)).is_some());
        c.insert(key(3), Arc::new(Some(vec![0u8; 100])));
        assert!(c.get(&key(1)).is_none());
        assert!(c.get(&key(0)).is_some());
        assert!(c.get(&key(2)).is_some());
        assert!(c.get(&key(3)).is_some());
        let s = c.stats();
        assert_eq!((s.bytes, s.entries, s.hits, s.misses), (300, 3, 4, 1));
        // Larger than the budget: not cached at all.
        c.insert(key(9), Arc::new(Some(vec![0u8; 301])));
        assert!(c.get(&key(9)).is_none());
        c.evict_prefix("d");
        assert_eq!(c.stats().entries, 0);
        assert_eq!(c.stats().bytes, 0);
    }

    #[test]
    fn a_pool_takes_chunks_back_for_a_request_least_recently_used_first() {
        let pool = MemoryPool::new(1000);
        let c = Arc::new(ChunkCache::new(0));
        c.lend_from(&pool, 200);
        for i in 0..10 {
            c.insert(key(i), Arc::new(Some(vec![0u8; 100])));
        }
        // Idle, the cache has all of the pool.
        assert_eq!(c.stats().bytes, 1000);
        assert!(c.get(&key(0)).is_some());
        let r = pool.try_reserve(650).unwrap();
        // Evicted before the grant, least recently used first (0 was used last).
        assert_eq!(c.stats().bytes, 300);
        assert!(c.get(&key(0)).is_some());
        assert!(c.get(&key(1)).is_none());
        assert!(c.get(&key(9)).is_some());
        // New chunks fit in what is left, evicting the cache's own.
        c.insert(key(20), Arc::new(Some(vec![0u8; 100])));
        assert_eq!(c.stats().bytes, 300);
        assert_eq!(pool.holdings()[0].held, 300);
        drop(r);
        c.insert(key(21), Arc::new(Some(vec![0u8; 100])));
        assert_eq!(c.stats().bytes, 400);
        // A fixed budget again leaves the pool.
        c.set_budget(150);
        assert_eq!(c.stats().bytes, 100);
        assert_eq!(pool.holdings().len(), 0);
    }
}
