//! The frame gate ([`FrameGate`]): background work (lens prefetches) runs only while no frame
//! is loading or rendering, so it never slows one down.

use crate::locks::lock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// Frames in progress, for background work that must never slow one down: a frame holds a
/// [`FrameActive`] from [`FrameGate::enter`] while it loads its volumes itself and while it
/// renders (the phases that use every core; not while it waits for a volume another thread
/// is loading), and a lens prefetch calls [`FrameGate::wait_idle`] between its chunk-sized
/// steps, so it runs only while no frame of any view is being made and resumes between
/// frames.
#[derive(Debug, Default)]
pub struct FrameGate {
    active: Mutex<usize>,
    idle: Condvar,
    /// Times a background step found a frame in progress and waited.
    yields: AtomicU64,
}

/// A frame in progress (see [`FrameGate`]); leaving on drop.
#[derive(Debug)]
pub struct FrameActive<'a>(&'a FrameGate);

impl Drop for FrameActive<'_> {
    fn drop(&mut self) {
        let mut n = lock(&self.0.active);
        *n = n.saturating_sub(1);
        if *n == 0 {
            self.0.idle.notify_all();
        }
    }
}

impl FrameGate {
    /// Marks a frame in progress until the returned guard drops.
    pub fn enter(&self) -> FrameActive<'_> {
        *lock(&self.active) += 1;
        FrameActive(self)
    }

    /// Frames in progress now.
    pub fn active(&self) -> usize {
        *lock(&self.active)
    }

    /// Times a background step waited for frames so far.
    pub fn yields(&self) -> u64 {
        self.yields.load(Ordering::Relaxed)
    }

    /// Waits until no frame is in progress. Returns `false` (at once, or while waiting) when
    /// `stale()` says the background work is no longer wanted; `stale` is polled every few
    /// milliseconds while waiting.
    pub fn wait_idle(&self, stale: &dyn Fn() -> bool) -> bool {
        self.wait_idle_unless(stale, &|| false)
    }

    /// [`FrameGate::wait_idle`], but returning `true` without waiting further once `urgent()`
    /// (polled like `stale`) says a frame is waiting for this very work.
    pub fn wait_idle_unless(&self, stale: &dyn Fn() -> bool, urgent: &dyn Fn() -> bool) -> bool {
        let mut n = lock(&self.active);
        if *n > 0 {
            self.yields.fetch_add(1, Ordering::Relaxed);
        }
        while *n > 0 {
            if urgent() {
                return true;
            }
            if stale() {
                return false;
            }
            n = self
                .idle
                .wait_timeout(n, Duration::from_millis(5))
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        drop(n);
        urgent() || !stale()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    use std::sync::Arc;

    #[test]
    fn the_frame_gate_holds_background_steps_until_frames_finish() {
        let gate = Arc::new(FrameGate::default());
        assert!(gate.wait_idle(&|| false), "idle at once");
        assert!(!gate.wait_idle(&|| true), "stale work is not wanted");
        let a = gate.enter();
        let b = gate.enter();
        assert_eq!(gate.active(), 2);
        let passed = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (g2, p2) = (gate.clone(), passed.clone());
        let waiter = std::thread::spawn(move || {
            let ok = g2.wait_idle(&|| false);
            p2.store(true, Ordering::SeqCst);
            ok
        });
        while gate.yields() == 0 {
            std::thread::yield_now();
        }
        drop(a);
        std::thread::sleep(Duration::from_millis(30));
        assert!(
            !passed.load(Ordering::SeqCst),
            "one frame is still in progress"
        );
        drop(b);
        assert!(waiter.join().unwrap());
        assert!(passed.load(Ordering::SeqCst));
        assert_eq!(gate.active(), 0);
        // Stale while waiting: gives up without the frame ending.
        let _c = gate.enter();
        let n = std::sync::atomic::AtomicUsize::new(0);
        assert!(!gate.wait_idle(&|| n.fetch_add(1, Ordering::SeqCst) > 2));
        // Urgent while waiting (a frame waits for this work): goes on without the frame ending.
        let n = std::sync::atomic::AtomicUsize::new(0);
        assert!(gate.wait_idle_unless(&|| false, &|| n.fetch_add(1, Ordering::SeqCst) > 2));
        assert_eq!(gate.active(), 1);
    }
}
