//! The server-wide memory budget ([`MemoryBudget`]): every request that allocates more than a
//! few kilobytes of voxels or results (region reads, histograms, statistics, isosurfaces,
//! isopoints) reserves the bytes it will hold *before* it allocates them, and holds the
//! [`Reservation`] until they are freed. A request that cannot get its bytes within the queue
//! timeout is answered 429, one that asks for more than one request may ever hold 413, so that
//! memory stays bounded whatever the concurrency: at most the chunk cache, the render-volume
//! cache and this budget, plus the server's own small change.
//!
//! The bytes come from a [`MemoryPool`]. With `--memory` it is one pool lent between the chunk
//! cache, the render volumes and the requests: a request that finds the free memory short makes
//! the caches evict (down to their floors) before it is granted, and the caches grow into what
//! requests leave ([`voltile_core::memory`]). Otherwise the pool holds the request budget alone
//! (`--memory-budget`) and the caches have fixed budgets of their own.
//!
//! Analyses do not ask for their whole selection: they reserve at most a share of the budget
//! ([`MemoryBudget::share_bytes`]) and hand the reservation to `voltile-ops` as its memory
//! limit, which streams a larger selection in z-slabs that fit it (same results).

use crate::error::{ApiResult, ServerError};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Notify;
use voltile_core::memory::{MemoryPool, PoolReservation, Refused};

/// Reservations are counted in units of this many bytes.
const UNIT: u64 = 1 << 20;

/// A waiting request looks again at least this often (caches may have shrunk meanwhile: a
/// dataset removed, a lens forgotten), besides whenever another request gives bytes back.
const RECHECK: Duration = Duration::from_millis(50);

/// A budget of bytes shared by every request (see the module docs).
#[derive(Debug, Clone)]
pub struct MemoryBudget {
    pool: Arc<MemoryPool>,
    /// Woken whenever a reservation is given back.
    released: Arc<Notify>,
    /// Held by the request that waits for room, so that others queue behind it in order (a
    /// fair mutex) instead of a stream of small requests starving a large one.
    turn: Arc<tokio::sync::Mutex<()>>,
    timeout: Duration,
}

/// Bytes held by one request until dropped.
#[derive(Debug)]
pub struct Reservation {
    held: Option<PoolReservation>,
    released: Arc<Notify>,
}

impl Reservation {
    /// The bytes reserved (whole units, at least what was asked).
    pub fn bytes(&self) -> u64 {
        self.held.as_ref().map_or(0, PoolReservation::bytes)
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        // Given back to the pool first, then the waiters are woken to find the bytes.
        drop(self.held.take());
        self.released.notify_waiters();
    }
}

impl MemoryBudget {
    /// A budget of `total_bytes` (at least one unit) for requests alone; waits for room at most
    /// `timeout`.
    pub fn new(total_bytes: u64, timeout: Duration) -> MemoryBudget {
        let units = (total_bytes / UNIT).clamp(1, u32::MAX as u64 >> 4);
        Self::in_pool(MemoryPool::new(units * UNIT), timeout)
    }

    /// The requests' side of `pool`, which the caches may share (see the module docs).
    pub fn in_pool(pool: Arc<MemoryPool>, timeout: Duration) -> MemoryBudget {
        MemoryBudget {
            pool,
            released: Arc::new(Notify::new()),
            turn: Arc::new(tokio::sync::Mutex::new(())),
            timeout,
        }
    }

    /// The most one request may hold (the pool less the caches' floors), in whole units.
    pub fn total_bytes(&self) -> u64 {
        self.pool.request_cap() / UNIT * UNIT
    }

    /// Bytes a request could reserve now (what is free, and what the caches could give back).
    pub fn available_bytes(&self) -> u64 {
        self.pool.available_bytes() / UNIT * UNIT
    }

    /// The pool the bytes come from.
    pub fn pool(&self) -> &Arc<MemoryPool> {
        &self.pool
    }

    /// The most one analysis reserves when `slots` of them may run at once: an equal share,
    /// so that every slot can be busy without one waiting for another's bytes.
    pub fn share_bytes(&self, slots: usize) -> u64 {
        (self.total_bytes() / slots.max(1) as u64).max(UNIT)
    }

    /// Reserves `bytes` for the request `what`, waiting for room up to the queue timeout.
    /// Requests get their bytes in the order they asked: while one waits, later ones queue
    /// behind it even where they would fit.
    pub async fn reserve(&self, what: &str, bytes: u64) -> ApiResult<Reservation> {
        let want = bytes.div_ceil(UNIT).max(1) * UNIT;
        let deadline = tokio::time::Instant::now() + self.timeout;
        let busy = || {
            ServerError::Busy(format!(
                "{what}: the server's memory budget ({} bytes for requests) stayed taken by \
                 other requests for {} ms; try again later",
                self.total_bytes(),
                self.timeout.as_millis()
            ))
        };
        // Too large is said at once, not after waiting for a turn.
        let cap = self.pool.request_cap();
        if want > cap {
            return Err(too_large(what, bytes, cap));
        }
        let _turn = match self.turn.try_lock() {
            Ok(turn) => turn,
            Err(_) => tokio::time::timeout_at(deadline, self.turn.lock())
                .await
                .map_err(|_| busy())?,
        };
        loop {
            // Registered before the attempt, so a release between the two is not missed.
            let released = self.released.notified();
            tokio::pin!(released);
            released.as_mut().enable();
            match self.pool.try_reserve(want) {
                Ok(held) => {
                    return Ok(Reservation {
                        held: Some(held),
                        released: self.released.clone(),
                    });
                }
                Err(Refused::TooLarge { cap }) => return Err(too_large(what, bytes, cap)),
                Err(Refused::Full { .. }) => {}
            }
            let now = tokio::time::Instant::now();
            if now >= deadline {
                return Err(busy());
            }
            let _ = tokio::time::timeout((deadline - now).min(RECHECK), released).await;
        }
    }
}

/// The refusal of a request for more than one request may hold (413).
fn too_large(what: &str, bytes: u64, cap: u64) -> ServerError {
    ServerError::TooLarge(format!(
        "{what}: needs {bytes} bytes in memory, more than one request may hold ({cap} bytes: the \
         server's memory budget, --memory-budget, or --memory less what the caches keep); ask for \
         a smaller region or a coarser level"
    ))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use axum::http::StatusCode;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn reservations_wait_for_room_and_are_refused_past_the_budget() {
        let b = MemoryBudget::new(10 * UNIT, Duration::from_millis(50));
        assert_eq!(b.total_bytes(), 10 * UNIT);
        let big = b.reserve("GET /a", 6 * UNIT).await.unwrap();
        assert_eq!(big.bytes(), 6 * UNIT);
        assert_eq!(b.available_bytes(), 4 * UNIT);
        // A second 6-unit request cannot fit until the first is dropped: 429 after the wait.
        let e = b.reserve("GET /b", 6 * UNIT).await.unwrap_err();
        assert_eq!(e.status(), StatusCode::TOO_MANY_REQUESTS, "{e}");
        assert!(e.to_string().contains("GET /b"), "{e}");
        // More than the whole budget can never fit: 413 at once.
        let e = b.reserve("GET /c", 11 * UNIT).await.unwrap_err();
        assert_eq!(e.status(), StatusCode::PAYLOAD_TOO_LARGE, "{e}");
        // A waiter gets its bytes as soon as they are released.
        let b2 = b.clone();
        let waiter =
            tokio::spawn(async move { b2.reserve("GET /d", 5 * UNIT).await.map(|r| r.bytes()) });
        tokio::time::sleep(Duration::from_millis(5)).await;
        drop(big);
        assert_eq!(waiter.await.unwrap().unwrap(), 5 * UNIT);
        // Small requests round up to one unit.
        assert_eq!(b.reserve("GET /e", 1).await.unwrap().bytes(), UNIT);
        assert_eq!(b.share_bytes(2), 5 * UNIT);
    }

    /// A large request that waits is not overtaken by a small one that would fit: requests
    /// get their bytes in the order they asked (as the semaphore this replaced gave them).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_waiting_request_is_not_overtaken() {
        let b = MemoryBudget::new(10 * UNIT, Duration::from_secs(5));
        let held = b.reserve("GET /a", 6 * UNIT).await.unwrap();
        let order = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (b2, o2) = (b.clone(), order.clone());
        let big = tokio::spawn(async move {
            let r = b2.reserve("GET /big", 8 * UNIT).await.unwrap();
            o2.lock().unwrap().push("big");
            r
        });
        tokio::time::sleep(Duration::from_millis(30)).await;
        let (b3, o3) = (b.clone(), order.clone());
        let small = tokio::spawn(async move {
            let r = b3.reserve("GET /small", 2 * UNIT).await.unwrap();
            o3.lock().unwrap().push("small");
            r
        });
        // The small one would fit in the 4 units left, but waits its turn.
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert!(order.lock().unwrap().is_empty());
        drop(held);
        let (big, small) = (big.await.unwrap(), small.await.unwrap());
        assert_eq!(*order.lock().unwrap(), ["big", "small"]);
        assert_eq!(big.bytes() + small.bytes(), 10 * UNIT);
    }

    /// A toy cache in the pool: what it holds, evicted on the pool's word.
    struct Held {
        share: voltile_core::memory::Share,
        bytes: std::sync::Mutex<u64>,
    }

    impl voltile_core::memory::Evict for Held {
        fn evict_to(&self, target: u64) {
            let mut b = self.bytes.lock().unwrap();
            *b = (*b).min(target);
            self.share.report(*b);
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn requests_borrow_from_the_caches_of_a_shared_pool() {
        let pool = MemoryPool::new(16 * UNIT);
        let cache = Arc::new(Held {
            share: pool.share("cache", 4 * UNIT, 16 * UNIT),
            bytes: std::sync::Mutex::new(0),
        });
        cache.share.set_evict(&cache);
        // The cache filled all of it while nothing else ran.
        let a = cache.share.admit(0, 16 * UNIT);
        *cache.bytes.lock().unwrap() = a.limit;
        cache.share.report(a.limit);
        a.shed_others();
        let b = MemoryBudget::in_pool(pool.clone(), Duration::from_millis(50));
        assert_eq!(b.total_bytes(), 12 * UNIT);
        assert_eq!(b.available_bytes(), 12 * UNIT);
        // A request gets 10 units at once, the cache giving them back first.
        let r = b.reserve("GET /big", 10 * UNIT).await.unwrap();
        assert_eq!(*cache.bytes.lock().unwrap(), 6 * UNIT);
        // The cache's floor is not lent: 3 more units wait, then 429.
        let e = b.reserve("GET /more", 3 * UNIT).await.unwrap_err();
        assert_eq!(e.status(), StatusCode::TOO_MANY_REQUESTS, "{e}");
        // Past what one request may ever hold: 413.
        let e = b.reserve("GET /huge", 13 * UNIT).await.unwrap_err();
        assert_eq!(e.status(), StatusCode::PAYLOAD_TOO_LARGE, "{e}");
        assert!(e.to_string().contains("GET /huge"), "{e}");
        drop(r);
        assert_eq!(pool.reserved_bytes(), 0);
    }
}
