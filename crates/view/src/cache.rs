//! The cache of render volumes ([`VolumeCache`]): whole levels and lens regions, bounded in
//! bytes, least recently used out first, each loaded once however many frames, prefetches or
//! panels ask for it at the same time.

use crate::locks::lock;
use std::collections::HashSet;
use std::sync::{Arc, Condvar, Mutex};
use voltile_render::RenderVolume;

/// Key of a cached render volume: one level (and time step) of one import of a dataset, and the
/// region read (None: the whole level).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct VolumeKey {
    pub dataset: String,
    /// Distinguishes re-imports under the same name.
    pub generation: String,
    pub level: usize,
    pub t: u64,
    pub region: Option<voltile_core::Region>,
}

/// A small LRU of render volumes, bounded in bytes. A volume being loaded is loaded once:
/// [`VolumeCache::get_or_load`] makes a second asker (a frame needing the lens a prefetch is
/// building) wait for the first instead of reading it again.
#[derive(Debug)]
pub struct VolumeCache {
    budget_bytes: usize,
    entries: Mutex<Vec<(VolumeKey, Arc<RenderVolume>)>>,
    loading: Mutex<HashSet<VolumeKey>>,
    loaded: Condvar,
}

/// Removes a key from the in-flight set (also when the loader panics) and wakes the waiters.
struct Loading<'a>(&'a VolumeCache, &'a VolumeKey);
impl Drop for Loading<'_> {
    fn drop(&mut self) {
        lock(&self.0.loading).remove(self.1);
        self.0.loaded.notify_all();
    }
}

impl VolumeCache {
    pub fn new(budget_bytes: usize) -> Self {
        VolumeCache {
            budget_bytes,
            entries: Mutex::new(Vec::new()),
            loading: Mutex::new(HashSet::new()),
            loaded: Condvar::new(),
        }
    }

    /// The cached volume for `key`, or the one `load` builds (cached when it succeeds); `true`
    /// when it was loaded by this call. Waits while another thread loads the same key.
    pub fn get_or_load<E>(
        &self,
        key: &VolumeKey,
        load: impl FnOnce() -> Result<Arc<RenderVolume>, E>,
    ) -> Result<(Arc<RenderVolume>, bool), E> {
        {
            let mut l = lock(&self.loading);
            loop {
                if !l.contains(key) {
                    // Loaders insert before leaving the set, so a finished load is seen here.
                    if let Some(v) = self.get(key) {
                        return Ok((v, false));
                    }
                    l.insert(key.clone());
                    break;
                }
                l = self.loaded.wait(l).unwrap_or_else(|p| p.into_inner());
            }
        }
        let _guard = Loading(self, key);
        let v = load()?;
        self.insert(key.clone(), v.clone());
        Ok((v, true))
    }

    /// The cached region volume of the same dataset, level and time step as `key` that shares
    /// the most voxels with `key`'s region, with its region.
    pub fn best_overlap(
        &self,
        key: &VolumeKey,
    ) -> Option<(voltile_core::Region, Arc<RenderVolume>)> {
        let want = key.region?;
        let e = lock(&self.entries);
        e.iter()
            .filter(|(k, _)| {
                k.dataset == key.dataset
                    && k.generation == key.generation
                    && k.level == key.level
                    && k.t == key.t
            })
            .filter_map(|(k, v)| {
                let r = k.region?;
                let n = r.intersect(&want).voxels();
                (n > 0).then(|| (n, r, v.clone()))
            })
            .max_by_key(|(n, _, _)| *n)
            .map(|(_, r, v)| (r, v))
    }

    pub fn get(&self, key: &VolumeKey) -> Option<Arc<RenderVolume>> {
        let mut e = lock(&self.entries);
        let i = e.iter().position(|(k, _)| k == key)?;
        let item = e.remove(i);
        let v = item.1.clone();
        e.push(item);
        Some(v)
    }

    pub fn insert(&self, key: VolumeKey, v: Arc<RenderVolume>) {
        let mut e = lock(&self.entries);
        e.retain(|(k, _)| k != &key);
        e.push((key, v));
        let mut total: usize = e.iter().map(|(_, v)| v.bytes()).sum();
        while total > self.budget_bytes && e.len() > 1 {
            let (_, old) = e.remove(0);
            total -= old.bytes();
        }
    }

    /// Whether `key` is cached (without touching its LRU place).
    pub fn contains(&self, key: &VolumeKey) -> bool {
        lock(&self.entries).iter().any(|(k, _)| k == key)
    }

    /// Whether `key` is cached or being loaded right now (without touching its LRU place).
    pub fn has_or_loading(&self, key: &VolumeKey) -> bool {
        lock(&self.loading).contains(key) || lock(&self.entries).iter().any(|(k, _)| k == key)
    }

    /// Caches `v` under `key` unless it is cached or being loaded already (a frame got there
    /// first); `true` when it was added.
    pub fn insert_if_absent(&self, key: &VolumeKey, v: Arc<RenderVolume>) -> bool {
        let l = lock(&self.loading);
        if l.contains(key) || self.get(key).is_some() {
            return false;
        }
        self.insert(key.clone(), v);
        drop(l);
        true
    }

    /// Whether a region volume of `dataset` at `level` and time step `t` is cached.
    pub fn has_region(
        &self,
        dataset: &str,
        level: usize,
        t: u64,
        region: voltile_core::Region,
    ) -> bool {
        lock(&self.entries).iter().any(|(k, _)| {
            k.dataset == dataset && k.level == level && k.t == t && k.region == Some(region)
        })
    }

    /// Drops every entry of a dataset (after it was removed or replaced).
    pub fn forget(&self, dataset: &str) {
        lock(&self.entries).retain(|(k, _)| k.dataset != dataset);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn volume_cache_stays_within_budget() {
        let v = |n: u64| {
            Arc::new(
                RenderVolume::from_volume(voltile_core::Volume::<u8>::zeros(
                    voltile_core::Dims::new(n, n, n),
                ))
                .unwrap(),
            )
        };
        let one = v(32).bytes();
        let cache = VolumeCache::new(one * 2 + one / 2);
        let key = |i: usize| VolumeKey {
            dataset: "d".into(),
            generation: "g".into(),
            level: i,
            t: 0,
            region: None,
        };
        for i in 0..5 {
            cache.insert(key(i), v(32));
        }
        assert!(cache.get(&key(0)).is_none());
        assert!(cache.get(&key(4)).is_some());
        assert!(cache.get(&key(3)).is_some());
        assert!(cache.get(&key(2)).is_none());
        cache.forget("d");
        assert!(cache.get(&key(4)).is_none());
    }
}
