//! The one mutex helper of the server.

use std::sync::{Mutex, MutexGuard};

/// Locks a mutex, recovering the data if a holder panicked (the data are simple state).
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}
