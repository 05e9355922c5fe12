//! Test-only fault injection: named points between the steps of publication where a process can
//! be told to die at once, so the crash-safety tests can kill it at exactly that step.
//!
//! With the `fault-points` feature the environment variable `VOLTILE_FAULT` is read once: a
//! comma-separated list of point names (e.g. `publish:after-exchange`) and switches
//! (`no-exchange`: behave as if the filesystem refused `RENAME_EXCHANGE`, to exercise the
//! fallback). Reaching an armed point calls [`std::process::abort`], which, like `kill -9`, skips
//! every destructor and cleanup. Without the feature (the default) every function here is an
//! empty inline function and the environment is never read. Public so that the crates above
//! can name points of their own (the movie's `movie:after-frame-N`).

/// Dies at once if `VOLTILE_FAULT` names `point`.
#[cfg(feature = "fault-points")]
pub fn point(point: &str) {
    if armed(point) {
        eprintln!("voltile: fault point {point} reached: aborting");
        std::process::abort();
    }
}

/// Whether `VOLTILE_FAULT` names `name` (a point or a switch).
#[cfg(feature = "fault-points")]
pub fn armed(name: &str) -> bool {
    static SET: std::sync::OnceLock<Vec<String>> = std::sync::OnceLock::new();
    SET.get_or_init(|| {
        std::env::var("VOLTILE_FAULT")
            .unwrap_or_default()
            .split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect()
    })
    .iter()
    .any(|s| s == name)
}

#[cfg(not(feature = "fault-points"))]
#[inline(always)]
pub fn point(_point: &str) {}

#[cfg(not(feature = "fault-points"))]
#[inline(always)]
pub fn armed(_name: &str) -> bool {
    false
}
