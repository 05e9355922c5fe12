//! A bounded pool for CPU-heavy work ([`WorkPool`]): at most a fixed number of closures run at
//! once on tokio's blocking threads, and a caller that cannot get a slot within the queue
//! timeout is told [`ViewError::Busy`] (the server answers 429). Frames use one (the render
//! pool), the server's analyses another (the compute pool), so one kind cannot starve the other.

use crate::ViewError;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Semaphore;

/// A bounded pool for CPU-heavy work: at most `slots` closures run at once on tokio's blocking
/// threads; a request that cannot get a slot within the queue timeout is answered 429. The slot
/// is held by the closure itself, so work whose client went away still counts until it ends.
#[derive(Debug, Clone)]
pub struct WorkPool {
    name: &'static str,
    slots: usize,
    sem: Arc<Semaphore>,
    timeout: Duration,
}

impl WorkPool {
    pub fn new(name: &'static str, slots: usize, timeout: Duration) -> WorkPool {
        let slots = slots.max(1);
        WorkPool {
            name,
            slots,
            sem: Arc::new(Semaphore::new(slots)),
            timeout,
        }
    }

    /// Runs `f` on a blocking thread once a slot is free.
    pub async fn run<R: Send + 'static>(
        &self,
        what: &str,
        f: impl FnOnce() -> R + Send + 'static,
    ) -> Result<R, ViewError> {
        let permit =
            match tokio::time::timeout(self.timeout, self.sem.clone().acquire_owned()).await {
                Ok(Ok(p)) => p,
                Ok(Err(_)) => return Err(ViewError::Internal(format!("{what}: pool closed"))),
                Err(_) => {
                    return Err(ViewError::Busy(format!(
                        "{what}: all {} {} slots stayed busy for {} ms; try again later",
                        self.slots,
                        self.name,
                        self.timeout.as_millis()
                    )));
                }
            };
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            f()
        })
        .await
        .map_err(|e| ViewError::Internal(format!("{what}: worker failed: {e}")))
    }

    /// Slots currently free.
    pub fn available(&self) -> usize {
        self.sem.available_permits()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_pool_answers_busy_then_recovers() {
        let pool = WorkPool::new("compute", 1, Duration::from_millis(50));
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let p2 = pool.clone();
        let held = tokio::spawn(async move { p2.run("holder", move || rx.recv().is_ok()).await });
        // Wait until the holder has the slot.
        while pool.available() > 0 {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let e = pool.run("GET /x", || 1).await.unwrap_err();
        assert!(matches!(e, ViewError::Busy(_)), "{e}");
        assert!(e.to_string().contains("GET /x"), "{e}");
        tx.send(()).unwrap();
        assert!(held.await.unwrap().unwrap());
        assert_eq!(pool.run("GET /x", || 2).await.unwrap(), 2);
    }
}
