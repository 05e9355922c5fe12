//! The server-wide memory budget ([`MemoryBudget`]): every request that allocates more than a
//! few kilobytes of voxels or results (region reads, histograms, statistics, isosurfaces,
//! isopoints) reserves the bytes it will hold *before* it allocates them, and holds the
//! [`Reservation`] until they are freed. A request that cannot get its bytes within the queue
//! timeout is answered 429, one that asks for more than the whole budget 413, so that memory
//! stays bounded whatever the concurrency: at most the chunk cache, the render-volume cache and
//! this budget, plus the server's own small change.
//!
//! Analyses do not ask for their whole selection: they reserve at most a share of the budget
//! ([`MemoryBudget::share_bytes`]) and hand the reservation to `voltile-ops` as its memory
//! limit, which streams a larger selection in z-slabs that fit it (same results).

use crate::error::{ApiResult, ServerError};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// Reservations are counted in units of this many bytes.
const UNIT: u64 = 1 << 20;

/// A budget of bytes shared by every request (see the module docs).
#[derive(Debug, Clone)]
pub struct MemoryBudget {
    units: u32,
    sem: Arc<Semaphore>,
    timeout: Duration,
}

/// Bytes held by one request until dropped.
#[derive(Debug)]
pub struct Reservation {
    bytes: u64,
    _permit: OwnedSemaphorePermit,
}

impl Reservation {
    /// The bytes reserved (whole units, at least what was asked).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

impl MemoryBudget {
    /// A budget of `total_bytes` (at least one unit); waits for room at most `timeout`.
    pub fn new(total_bytes: u64, timeout: Duration) -> MemoryBudget {
        let units = (total_bytes / UNIT).clamp(1, u32::MAX as u64 >> 4) as u32;
        MemoryBudget {
            units,
            sem: Arc::new(Semaphore::new(units as usize)),
            timeout,
        }
    }

    pub fn total_bytes(&self) -> u64 {
        self.units as u64 * UNIT
    }

    /// Bytes not reserved now.
    pub fn available_bytes(&self) -> u64 {
        self.sem.available_permits() as u64 * UNIT
    }

    /// The most one analysis reserves when `slots` of them may run at once: an equal share,
    /// so that every slot can be busy without one waiting for another's bytes.
    pub fn share_bytes(&self, slots: usize) -> u64 {
        (self.total_bytes() / slots.max(1) as u64).max(UNIT)
    }

    /// Reserves `bytes` for the request `what`, waiting for room up to the queue timeout.
    pub async fn reserve(&self, what: &str, bytes: u64) -> ApiResult<Reservation> {
        let units = bytes.div_ceil(UNIT).max(1);
        if units > self.units as u64 {
            return Err(ServerError::TooLarge(format!(
                "{what}: needs {bytes} bytes in memory, more than the server's whole memory budget \
                 of {} bytes (--memory-budget); ask for a smaller region or a coarser level",
                self.total_bytes()
            )));
        }
        let acquire = self.sem.clone().acquire_many_owned(units as u32);
        match tokio::time::timeout(self.timeout, acquire).await {
            Ok(Ok(permit)) => Ok(Reservation {
                bytes: units * UNIT,
                _permit: permit,
            }),
            Ok(Err(_)) => Err(ServerError::Internal(format!(
                "{what}: memory budget closed"
            ))),
            Err(_) => Err(ServerError::Busy(format!(
                "{what}: the server's memory budget ({} bytes) stayed taken by other requests for \
                 {} ms; try again later",
                self.total_bytes(),
                self.timeout.as_millis()
            ))),
        }
    }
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
}
