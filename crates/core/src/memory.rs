//! One pool of memory lent between a process's caches and its requests ([`MemoryPool`]).
//!
//! A server holds three kinds of memory for data: decoded chunks (the store's chunk cache),
//! render volumes (the frame service's volume cache), and what requests allocate (frames,
//! slices, region reads, analyses), which they reserve before they allocate. With fixed shares
//! a request is refused while the caches sit on memory nobody uses, and a cache throws away
//! entries while the request share is idle. The pool lends instead:
//!
//! - **Caches** hold an account ([`Share`]) with a floor and a cap. A cache may grow into any
//!   memory nobody holds ([`Share::admit`]); when there is none, it may take from another cache
//!   that holds more than its fair share (an equal part of what requests leave), and otherwise
//!   evicts its own least recently used entries.
//! - **Requests** reserve bytes ([`MemoryPool::try_reserve`]). When the free memory is short,
//!   the caches are told to evict, largest excess over its floor first, never below their
//!   floors, *before* the reservation is granted, so the request's allocation does not come on
//!   top of the caches. The most one request may hold is the total less the caches' floors
//!   ([`MemoryPool::request_cap`]). A request that finds every cache at its floor and the rest
//!   reserved is refused as full; the caller waits for another request to release and tries
//!   again.
//!
//! Fixed shares are the same pool with each cache's floor equal to its cap: then nobody lends.
//!
//! What the pool counts is what the caches report holding; an entry evicted while a reader still
//! holds it (an `Arc`) stays in memory until the reader drops it, and a cache may keep one entry
//! above its limit when that entry is in use (the render volume of the frame being drawn). So the
//! bound is the pool's total plus what is in use outside the caches, as it was with fixed shares.
//!
//! Locks: a cache's own lock may be held while it calls its [`Share`] (cache → pool); the pool's
//! lock is never held while the pool calls a cache ([`Evict::evict_to`] runs after it is
//! released), and a cache calls [`Admission::shed_others`] only after releasing its own lock, so
//! no cache's lock is ever taken while another's is held.

use std::sync::{Arc, Mutex, MutexGuard, Weak};

/// What a cache does when the pool takes memory back: evicts its least recently used entries
/// until it holds at most `target` bytes (or as close as entries in use allow), then reports
/// what it holds ([`Share::report`]).
pub trait Evict: Send + Sync {
    fn evict_to(&self, target: u64);
}

/// One cache's account in the pool.
struct Account {
    name: &'static str,
    floor: u64,
    cap: u64,
    held: u64,
    /// Of `held`, what eviction cannot free (room kept for a load in progress).
    pinned: u64,
    evict: Option<Weak<dyn Evict>>,
    /// The share was dropped: the account holds nothing and takes no part.
    closed: bool,
}

impl Account {
    /// What this account could give back without going below `keep`.
    fn spare(&self, keep: u64) -> u64 {
        self.held.saturating_sub(keep.max(self.pinned))
    }
}

struct State {
    total: u64,
    /// Bytes reserved by requests.
    reserved: u64,
    accounts: Vec<Account>,
}

impl State {
    fn held(&self) -> u64 {
        self.accounts.iter().map(|a| a.held).sum()
    }

    fn free(&self) -> u64 {
        self.total.saturating_sub(self.reserved + self.held())
    }

    fn floors(&self) -> u64 {
        self.accounts.iter().map(|a| a.floor).sum()
    }

    /// What each cache is owed when another takes from it: an equal part of what requests leave.
    fn fair(&self) -> u64 {
        let open = self.accounts.iter().filter(|a| !a.closed).count().max(1) as u64;
        self.total.saturating_sub(self.reserved) / open
    }

    /// Lowers account `j` by up to `want` bytes, not below `keep`; records the eviction it owes
    /// in `shed` and returns the bytes taken.
    fn take(
        &mut self,
        j: usize,
        keep: u64,
        want: u64,
        shed: &mut Vec<(Arc<dyn Evict>, u64)>,
    ) -> u64 {
        let a = &mut self.accounts[j];
        let t = a.spare(keep).min(want);
        if t == 0 {
            return 0;
        }
        // Only a cache that can be told to evict gives anything back. (Upgraded only when it
        // will be kept: the `Arc` goes to `shed`, dropped after the pool's lock, so a cache's
        // last owner never drops it, and its share, while that lock is held.)
        let Some(e) = a.evict.as_ref().and_then(Weak::upgrade) else {
            return 0;
        };
        a.held -= t;
        shed.push((e, a.held));
        t
    }

    /// What requests may take from the caches: what each that can evict holds above its floor.
    fn lendable(&self) -> u64 {
        self.accounts
            .iter()
            .filter(|a| a.evict.as_ref().is_some_and(|e| e.strong_count() > 0))
            .map(|a| a.spare(a.floor))
            .sum()
    }
}

/// Memory lent between caches and requests; see the module docs.
pub struct MemoryPool {
    state: Mutex<State>,
}

impl std::fmt::Debug for MemoryPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.lock();
        let mut d = f.debug_struct("MemoryPool");
        d.field("total", &s.total).field("reserved", &s.reserved);
        for a in s.accounts.iter().filter(|a| !a.closed) {
            d.field(a.name, &a.held);
        }
        d.finish()
    }
}

/// Why [`MemoryPool::try_reserve`] said no.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// More than one request may ever hold ([`MemoryPool::request_cap`]).
    TooLarge { cap: u64 },
    /// Not now: the rest is reserved by other requests or held by caches at their floors.
    Full { available: u64 },
}

/// Bytes reserved by one request, given back when dropped.
#[derive(Debug)]
pub struct PoolReservation {
    pool: Arc<MemoryPool>,
    bytes: u64,
}

impl PoolReservation {
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

impl Drop for PoolReservation {
    fn drop(&mut self) {
        let mut s = self.pool.lock();
        s.reserved = s.reserved.saturating_sub(self.bytes);
    }
}

/// What one account holds now (for status pages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Holding {
    pub name: &'static str,
    pub held: u64,
    pub floor: u64,
    pub cap: u64,
}

impl MemoryPool {
    /// A pool of `total` bytes with no accounts yet.
    pub fn new(total: u64) -> Arc<MemoryPool> {
        Arc::new(MemoryPool {
            state: Mutex::new(State {
                total,
                reserved: 0,
                accounts: Vec::new(),
            }),
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // Every update is complete before anything can panic, so a poisoned lock is usable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// An account for a cache named `name` (in messages and status): it is never made to
    /// evict below `floor` bytes and never holds more than `cap`.
    pub fn share(self: &Arc<Self>, name: &'static str, floor: u64, cap: u64) -> Share {
        let mut s = self.lock();
        s.accounts.push(Account {
            name,
            floor: floor.min(cap),
            cap,
            held: 0,
            pinned: 0,
            evict: None,
            closed: false,
        });
        Share {
            pool: self.clone(),
            id: s.accounts.len() - 1,
        }
    }

    pub fn total_bytes(&self) -> u64 {
        self.lock().total
    }

    /// The most one request may reserve: the total less the caches' floors.
    pub fn request_cap(&self) -> u64 {
        let s = self.lock();
        s.total.saturating_sub(s.floors())
    }

    /// Bytes requests hold now.
    pub fn reserved_bytes(&self) -> u64 {
        self.lock().reserved
    }

    /// What a request could reserve now: the free memory and what the caches hold above their
    /// floors.
    pub fn available_bytes(&self) -> u64 {
        let s = self.lock();
        let unreserved = s.total.saturating_sub(s.floors() + s.reserved);
        (s.free() + s.lendable()).min(unreserved)
    }

    /// Every open account, in the order they were made.
    pub fn holdings(&self) -> Vec<Holding> {
        self.lock()
            .accounts
            .iter()
            .filter(|a| !a.closed)
            .map(|a| Holding {
                name: a.name,
                held: a.held,
                floor: a.floor,
                cap: a.cap,
            })
            .collect()
    }

    /// Reserves `bytes` for a request, making caches evict first when the free memory is short
    /// (see the module docs). Never waits.
    pub fn try_reserve(self: &Arc<Self>, bytes: u64) -> Result<PoolReservation, Refused> {
        let mut shed = Vec::new();
        {
            let mut s = self.lock();
            let cap = s.total.saturating_sub(s.floors());
            if bytes > cap {
                return Err(Refused::TooLarge { cap });
            }
            let free = s.free();
            // Requests together never eat into the caches' floors.
            let unreserved = cap.saturating_sub(s.reserved);
            if bytes > unreserved {
                return Err(Refused::Full {
                    available: unreserved.min(free + s.lendable()),
                });
            }
            if bytes > free {
                let need = bytes - free;
                let lendable = s.lendable();
                if lendable < need {
                    return Err(Refused::Full {
                        available: free + lendable,
                    });
                }
                // Largest excess over its floor first.
                let mut order: Vec<usize> = (0..s.accounts.len()).collect();
                order.sort_by_key(|&j| std::cmp::Reverse(s.accounts[j].spare(s.accounts[j].floor)));
                let mut left = need;
                for j in order {
                    let keep = s.accounts[j].floor;
                    left -= s.take(j, keep, left, &mut shed);
                    if left == 0 {
                        break;
                    }
                }
            }
            s.reserved += bytes;
        }
        for (cache, target) in shed {
            cache.evict_to(target);
        }
        Ok(PoolReservation {
            pool: self.clone(),
            bytes,
        })
    }
}

/// One cache's account in a [`MemoryPool`]. Dropped, the account holds nothing.
#[derive(Debug)]
pub struct Share {
    pool: Arc<MemoryPool>,
    id: usize,
}

impl Drop for Share {
    fn drop(&mut self) {
        let mut s = self.pool.lock();
        let a = &mut s.accounts[self.id];
        (a.held, a.pinned, a.floor, a.cap, a.closed, a.evict) = (0, 0, 0, 0, true, None);
    }
}

/// The pool's answer to a cache that wants room for an entry ([`Share::admit`]).
#[must_use = "call `shed_others` once the cache's own lock is released"]
pub struct Admission {
    /// The most the cache may hold with the new entry in it: it evicts its own least recently
    /// used entries until the new entry fits under this, or does not cache the entry when it
    /// is larger than this.
    pub limit: u64,
    shed: Vec<(Arc<dyn Evict>, u64)>,
}

impl Admission {
    /// Makes the caches the room was taken from evict what they owe. Call it after releasing
    /// the asking cache's own lock (see the module docs on locks).
    pub fn shed_others(self) {
        for (cache, target) in self.shed {
            cache.evict_to(target);
        }
    }
}

impl Share {
    /// A fixed budget of `bytes`: the only account of a pool of its own, so nobody lends to
    /// it or borrows from it.
    pub fn fixed(name: &'static str, bytes: u64) -> Share {
        MemoryPool::new(bytes).share(name, bytes, bytes)
    }

    /// The cache the pool tells to evict when a request or another cache takes memory back
    /// (held weakly: the cache owns its share, not the other way round).
    pub fn set_evict<E: Evict + 'static>(&self, cache: &Arc<E>) {
        let weak: Weak<E> = Arc::downgrade(cache);
        let weak: Weak<dyn Evict> = weak;
        self.pool.lock().accounts[self.id].evict = Some(weak);
    }

    /// The cache holds `held` bytes and wants room for `bytes` more. The pool counts the cache
    /// as holding the smaller of the two together and the answer's limit until the cache
    /// reports ([`Share::report`]).
    pub fn admit(&self, held: u64, bytes: u64) -> Admission {
        let mut s = self.pool.lock();
        let i = self.id;
        let want = held.saturating_add(bytes).min(s.accounts[i].cap);
        s.accounts[i].held = 0;
        let room = |s: &State| s.total.saturating_sub(s.reserved + s.held());
        let mut shed = Vec::new();
        if want > room(&s) {
            // From the caches above their fair share (never below their floors); and, while
            // this cache is below its own floor, from the others down to theirs.
            let fair = s.fair();
            let own_floor = want.min(s.accounts[i].floor);
            for pass_fair in [true, false] {
                let goal = if pass_fair { want } else { own_floor };
                let mut left = goal.saturating_sub(room(&s));
                for j in (0..s.accounts.len()).filter(|&j| j != i) {
                    let floor = s.accounts[j].floor;
                    let keep = if pass_fair { floor.max(fair) } else { floor };
                    left -= s.take(j, keep, left, &mut shed);
                }
            }
        }
        let limit = room(&s).min(s.accounts[i].cap);
        s.accounts[i].held = held.saturating_add(bytes).min(limit);
        Admission { limit, shed }
    }

    /// The cache holds `held` bytes now, all of which it could evict.
    pub fn report(&self, held: u64) {
        self.report_pinned(held, 0);
    }

    /// The cache holds `held` bytes now, of which eviction cannot free `pinned` (room kept for
    /// a load in progress): the pool lends none of those.
    pub fn report_pinned(&self, held: u64, pinned: u64) {
        let mut s = self.pool.lock();
        let a = &mut s.accounts[self.id];
        (a.held, a.pinned) = (held.max(pinned), pinned);
    }

    /// The most this cache could hold now: its cap, or less where requests hold memory and the
    /// other caches hold what [`Share::admit`] would leave them (their fair shares, their
    /// floors, or less where they hold less).
    pub fn limit(&self) -> u64 {
        let s = self.pool.lock();
        let fair = s.fair();
        let others: u64 = (0..s.accounts.len())
            .filter(|&j| j != self.id)
            .map(|j| {
                let a = &s.accounts[j];
                a.held.min(a.floor.max(fair).max(a.pinned))
            })
            .sum();
        s.total
            .saturating_sub(s.reserved + others)
            .min(s.accounts[self.id].cap)
    }

    /// The pool this account is in.
    pub fn pool(&self) -> &Arc<MemoryPool> {
        &self.pool
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A cache of equal-sized entries that follows the pool's rules, as the real caches do.
    struct Toy {
        share: Share,
        entries: Mutex<Vec<u64>>,
    }

    impl Toy {
        fn new(pool: &Arc<MemoryPool>, name: &'static str, floor: u64, cap: u64) -> Arc<Toy> {
            let t = Arc::new(Toy {
                share: pool.share(name, floor, cap),
                entries: Mutex::new(Vec::new()),
            });
            t.share.set_evict(&t);
            t
        }

        fn insert(&self, bytes: u64) -> bool {
            let mut e = self.entries.lock().unwrap();
            let held: u64 = e.iter().sum();
            let a = self.share.admit(held, bytes);
            let cached = bytes <= a.limit;
            if cached {
                while e.iter().sum::<u64>() + bytes > a.limit {
                    e.remove(0);
                }
                e.push(bytes);
            }
            self.share.report(e.iter().sum());
            drop(e);
            a.shed_others();
            cached
        }

        fn held(&self) -> u64 {
            self.entries.lock().unwrap().iter().sum()
        }
    }

    impl Evict for Toy {
        fn evict_to(&self, target: u64) {
            let mut e = self.entries.lock().unwrap();
            while e.iter().sum::<u64>() > target {
                e.remove(0);
            }
            self.share.report(e.iter().sum());
        }
    }

    fn pool_total(pool: &MemoryPool) -> u64 {
        pool.reserved_bytes() + pool.holdings().iter().map(|h| h.held).sum::<u64>()
    }

    #[test]
    fn requests_borrow_what_the_caches_hold_above_their_floors() {
        let pool = MemoryPool::new(1000);
        let chunks = Toy::new(&pool, "chunks", 100, 1000);
        let volumes = Toy::new(&pool, "volumes", 100, 1000);
        assert_eq!(pool.request_cap(), 800);
        // Idle: one cache grows into all of it.
        for _ in 0..10 {
            assert!(chunks.insert(100));
        }
        assert_eq!(chunks.held(), 1000);
        // A request takes most of it back, before it is granted.
        let r = pool.try_reserve(700).unwrap();
        assert_eq!(chunks.held(), 300);
        assert!(pool_total(&pool) <= 1000);
        // Requests together never eat into the floors.
        assert_eq!(
            pool.try_reserve(300).unwrap_err(),
            Refused::Full { available: 100 }
        );
        let r2 = pool.try_reserve(100).unwrap();
        assert_eq!(chunks.held(), 200);
        // More than one request may ever hold: too large, whatever is free.
        assert_eq!(
            pool.try_reserve(801).unwrap_err(),
            Refused::TooLarge { cap: 800 }
        );
        // The other cache still gets its floor, from the first one's share above the fair one.
        assert!(volumes.insert(100));
        assert_eq!(chunks.held(), 100);
        assert!(!volumes.insert(200), "above what is left");
        assert_eq!(volumes.held(), 100);
        drop((r, r2));
        assert_eq!(pool.reserved_bytes(), 0);
        assert_eq!(pool.available_bytes(), 800);
    }

    #[test]
    fn a_cache_takes_from_another_only_down_to_its_fair_share() {
        let pool = MemoryPool::new(1000);
        let chunks = Toy::new(&pool, "chunks", 100, 1000);
        let volumes = Toy::new(&pool, "volumes", 100, 1000);
        for _ in 0..10 {
            assert!(chunks.insert(100));
        }
        // The volume cache fills up: the chunk cache gives back down to half, then the volume
        // cache evicts its own.
        for _ in 0..8 {
            assert!(volumes.insert(100));
        }
        assert_eq!((chunks.held(), volumes.held()), (500, 500));
        assert!(pool_total(&pool) <= 1000);
        // With a request holding 400, the fair share is 300 each.
        let r = pool.try_reserve(400).unwrap();
        assert_eq!(chunks.held() + volumes.held(), 600);
        for _ in 0..4 {
            assert!(chunks.insert(100));
        }
        assert_eq!(chunks.held().max(volumes.held()), 300);
        drop(r);
        // Freed memory is there for whoever asks.
        assert!(volumes.insert(400));
        assert_eq!(volumes.held(), 700);
    }

    #[test]
    fn a_cache_below_its_floor_takes_from_another_down_to_that_ones_floor() {
        let pool = MemoryPool::new(1000);
        let chunks = Toy::new(&pool, "chunks", 100, 1000);
        let volumes = Toy::new(&pool, "volumes", 300, 1000);
        for _ in 0..4 {
            assert!(chunks.insert(100));
        }
        let r = pool.try_reserve(600).unwrap();
        // Fair share (1000 − 600) / 2 = 200 is below the volume cache's floor of 300.
        assert_eq!(volumes.share.limit(), 200);
        assert!(volumes.insert(300));
        assert_eq!((chunks.held(), volumes.held()), (100, 300));
        drop(r);
        assert!(volumes.insert(300));
        assert_eq!(volumes.held(), 600);
        // With nothing reserved, what the other holds above its fair share (500) counts as
        // room: a prefetch sized by the limit is not stopped by a cache that would give way.
        assert_eq!(chunks.share.limit(), 500);
        assert_eq!(volumes.share.limit(), 900);
    }

    #[test]
    fn pinned_bytes_are_not_lent() {
        let pool = MemoryPool::new(1000);
        let cache = Toy::new(&pool, "volumes", 100, 1000);
        assert!(cache.insert(300));
        // 500 more are room for a load in progress: counted, and not given to requests.
        cache.share.report_pinned(800, 500);
        // Free 200, and the 300 cached (the room alone is above the floor).
        assert_eq!(pool.available_bytes(), 200 + 300);
        assert_eq!(
            pool.try_reserve(600).unwrap_err(),
            Refused::Full { available: 500 }
        );
        // The 200 free go without eviction.
        let r = pool.try_reserve(200).unwrap();
        assert_eq!(cache.held(), 300);
        drop(r);
    }

    #[test]
    fn fixed_shares_lend_nothing() {
        let pool = MemoryPool::new(1000);
        let chunks = Toy::new(&pool, "chunks", 250, 250);
        let volumes = Toy::new(&pool, "volumes", 250, 250);
        for _ in 0..5 {
            assert!(chunks.insert(100));
            assert!(volumes.insert(100));
        }
        assert_eq!((chunks.held(), volumes.held()), (200, 200));
        assert_eq!(pool.request_cap(), 500);
        let r = pool.try_reserve(500).unwrap();
        assert_eq!((chunks.held(), volumes.held()), (200, 200));
        // The caches' unused floors stay theirs.
        assert!(pool.try_reserve(1).is_err());
        assert!(chunks.insert(50) && volumes.insert(50));
        assert_eq!((chunks.held(), volumes.held()), (250, 250));
        drop(r);
        // A dropped account holds nothing.
        drop(volumes);
        assert_eq!(pool.holdings().len(), 1);
        assert_eq!(pool_total(&pool), 250);
    }

    #[test]
    fn caches_and_requests_from_many_threads_stay_within_the_pool() {
        let pool = MemoryPool::new(10_000);
        let chunks = Toy::new(&pool, "chunks", 1000, 10_000);
        let volumes = Toy::new(&pool, "volumes", 1000, 10_000);
        std::thread::scope(|sc| {
            for t in 0..4u64 {
                let (pool, chunks, volumes) = (&pool, &chunks, &volumes);
                sc.spawn(move || {
                    for i in 0..2000u64 {
                        match (i + t) % 3 {
                            0 => {
                                chunks.insert(100 + (i % 7) * 50);
                            }
                            1 => {
                                volumes.insert(300 + (i % 5) * 100);
                            }
                            _ => {
                                if let Ok(r) = pool.try_reserve(500 + (i % 11) * 300) {
                                    assert!(pool.reserved_bytes() <= 8000);
                                    drop(r);
                                }
                            }
                        }
                    }
                });
            }
        });
        // At rest, what is counted is what the caches hold, within the pool.
        assert_eq!(pool.reserved_bytes(), 0);
        let counted: u64 = pool.holdings().iter().map(|h| h.held).sum();
        assert_eq!(counted, chunks.held() + volumes.held());
        assert!(counted <= 10_000, "{counted}");
    }
}
