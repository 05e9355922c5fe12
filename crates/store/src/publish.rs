//! Publication of a finished dataset directory under its name, and recovery from publications a
//! crash interrupted. Every state a crash can leave holds either the old dataset or the complete
//! new one under `<name>.ome.zarr`, or a hidden directory that [`recover`] turns into one of them.
//!
//! A complete, durable temporary directory `.tmp-<name>-<pid>-<n>` is published:
//! - **new name:** renamed to `<name>.ome.zarr` (`RENAME_NOREPLACE` on Linux, so a dataset that
//!   appeared meanwhile is never replaced without `overwrite`);
//! - **overwrite, Linux:** swapped with the old dataset in one atomic `renameat2(RENAME_EXCHANGE)`;
//!   the temporary name then holds the old copy, which is removed;
//! - **overwrite where the exchange is refused** (`EINVAL` from a filesystem without it, other
//!   systems): the old dataset is first *parked* as `.old-<name>-<pid>-<n>`, then the new one is
//!   renamed in, then the parked copy is removed. The name is the marker: a parked copy whose
//!   process is gone is put back by [`recover`] if no dataset of its name exists (the crash came
//!   before the new one was in place), and removed otherwise.
//!
//! After the rename (or exchange) the store directory is synced, as the temporary tree was before
//! it. Between the steps sit the test-only fault points of [`crate::fault`]: `publish:before`,
//! `publish:after-exchange` | `publish:after-park`, `publish:after-rename`, `publish:after-sync`,
//! `publish:after-cleanup`.

use crate::fault;
use crate::fsstore::sync_dir;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Prefix of an import in progress (or, after an exchange, of the replaced copy being removed).
pub(crate) const TMP_PREFIX: &str = ".tmp-";
/// Prefix of an old dataset parked by the fallback publication while its replacement moves in.
pub(crate) const PARKED_PREFIX: &str = ".old-";

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh hidden sibling `<root>/<prefix><name>-<pid>-<n>` (not created).
pub(crate) fn hidden_path(root: &Path, prefix: &str, name: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    root.join(format!("{prefix}{name}-{}-{n}", std::process::id()))
}

/// What [`publish`] did.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum Published {
    /// `dest` now holds the new dataset.
    Done,
    /// `dest` exists and `overwrite` is off; nothing changed.
    Exists,
}

/// Publishes the complete, durable directory `tmp` as `dest` (a child of `root`), replacing an
/// existing `dest` only with `overwrite`. On an error `dest` holds what it held before (or, if
/// even putting it back failed, the old copy is parked for [`recover`]) and `tmp` still holds the
/// new copy for the caller to remove.
pub(crate) fn publish(
    root: &Path,
    tmp: &Path,
    dest: &Path,
    name: &str,
    overwrite: bool,
) -> io::Result<Published> {
    fault::point("publish:before");
    // A concurrent publisher or remover can change `dest` between the check and the rename;
    // each such race sends us round once more.
    for _ in 0..3 {
        if !exists(dest)? {
            match rename_noreplace(tmp, dest) {
                Ok(()) => {
                    fault::point("publish:after-rename");
                    finish(root, None);
                    return Ok(Published::Done);
                }
                Err(e) if is_taken(&e) => continue,
                Err(e) => return Err(e),
            }
        }
        if !overwrite {
            return Ok(Published::Exists);
        }
        if replace(root, tmp, dest, name)? {
            return Ok(Published::Done);
        }
    }
    Err(io::Error::other(format!(
        "{} kept appearing and disappearing during publication",
        dest.display()
    )))
}

/// Replaces the existing `dest` by `tmp`. `Ok(false)`: `dest` vanished first, nothing changed.
fn replace(root: &Path, tmp: &Path, dest: &Path, name: &str) -> io::Result<bool> {
    if !fault::armed("no-exchange") {
        match exchange(tmp, dest) {
            Ok(()) => {
                fault::point("publish:after-exchange");
                // `tmp` now holds the old copy.
                finish(root, Some(tmp));
                return Ok(true);
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound && !exists(dest)? => return Ok(false),
            Err(e) if !exchange_unsupported(&e) => return Err(e),
            Err(_) => {} // the filesystem cannot exchange: park the old copy instead
        }
    }
    let parked = hidden_path(root, PARKED_PREFIX, name);
    match std::fs::rename(dest, &parked) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(false),
        r => r?,
    }
    fault::point("publish:after-park");
    if let Err(e) = rename_noreplace(tmp, dest) {
        if let Err(back) = rename_noreplace(&parked, dest) {
            tracing::warn!(
                parked = %parked.display(),
                error = %back,
                "could not put the old dataset back; it is restored when the store is next opened"
            );
        }
        return Err(e);
    }
    fault::point("publish:after-rename");
    finish(root, Some(&parked));
    Ok(true)
}

/// After the new copy is in place: sync the store directory, then remove the old copy.
fn finish(root: &Path, old: Option<&Path>) {
    if let Err(e) = sync_dir(root) {
        // Published already; only the durability of the rename is in doubt.
        tracing::warn!(path = %root.display(), error = %e, "could not sync the store directory");
    }
    fault::point("publish:after-sync");
    if let Some(old) = old
        && let Err(e) = std::fs::remove_dir_all(old)
        && e.kind() != io::ErrorKind::NotFound
    {
        // Hidden; removed by `recover` once this process is gone.
        tracing::warn!(path = %old.display(), error = %e, "could not remove the replaced dataset");
    }
    fault::point("publish:after-cleanup");
}

/// Finishes or undoes the publications of processes that are gone, and removes their temporary
/// directories: a parked old copy goes back to `<name><suffix>` when that is absent and is
/// removed when it is present; `.tmp-*` directories are removed. Entries of live processes (this
/// one included) are left alone.
pub(crate) fn recover(root: &Path, suffix: &str) -> io::Result<()> {
    for e in std::fs::read_dir(root)?.flatten() {
        let fname = e.file_name();
        let Some(n) = fname.to_str() else { continue };
        let (parked, rest) = if let Some(r) = n.strip_prefix(PARKED_PREFIX) {
            (true, r)
        } else if let Some(r) = n.strip_prefix(TMP_PREFIX) {
            (false, r)
        } else {
            continue;
        };
        let Some(name) = left_behind(rest) else {
            continue;
        };
        let path = e.path();
        if parked {
            let dest = root.join(format!("{name}{suffix}"));
            if !exists(&dest)? {
                match rename_noreplace(&path, &dest) {
                    Ok(()) => {
                        tracing::warn!(
                            dataset = name,
                            "an interrupted overwrite left the old dataset parked; restored it"
                        );
                        sync_dir(root)?;
                        continue;
                    }
                    // Restored by a concurrent recovery, or a new dataset arrived: remove ours.
                    Err(e) if is_taken(&e) || e.kind() == io::ErrorKind::NotFound => {}
                    Err(e) => return Err(e),
                }
            }
        }
        tracing::info!(path = %path.display(), "removing a stale temporary directory");
        match std::fs::remove_dir_all(&path) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
            _ => {}
        }
    }
    Ok(())
}

/// The dataset name of a hidden path's `<name>-<pid>-<n>` (names may contain '-') when the
/// process `pid` that made it is gone, so that nothing will finish or remove it; `None` for
/// another form, or while its process runs (this one included).
fn left_behind(rest: &str) -> Option<&str> {
    let mut parts = rest.rsplitn(3, '-');
    let (_n, pid, name) = (parts.next()?, parts.next()?, parts.next()?);
    let pid = pid.parse::<u32>().ok()?;
    let running = pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists();
    (!running).then_some(name)
}

/// Removes the directories `<dir>/<prefix><name>-<pid>-<n>` whose process is gone: what an
/// import into object storage staged locally (in `$TMPDIR`) when it was killed before its
/// guard could remove it. Those of running processes, this one's included, are left alone.
pub(crate) fn sweep_left_behind(dir: &Path, prefix: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let fname = e.file_name();
        let Some(rest) = fname.to_str().and_then(|n| n.strip_prefix(prefix)) else {
            continue;
        };
        if left_behind(rest).is_none() {
            continue;
        }
        let path = e.path();
        tracing::info!(path = %path.display(), "removing a staging copy an interrupted import left behind");
        if let Err(err) = std::fs::remove_dir_all(&path) {
            tracing::warn!(path = %path.display(), error = %err, "could not remove a stale staging copy");
        }
    }
}

fn exists(p: &Path) -> io::Result<bool> {
    match std::fs::symlink_metadata(p) {
        Ok(_) => Ok(true),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(e),
    }
}

/// The rename target exists (`EEXIST` from `RENAME_NOREPLACE`, `ENOTEMPTY` from a plain rename).
fn is_taken(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::AlreadyExists | io::ErrorKind::DirectoryNotEmpty
    )
}

/// Renames `from` to `to`, failing if `to` exists.
fn rename_noreplace(from: &Path, to: &Path) -> io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use rustix::fs::{CWD, RenameFlags, renameat_with};
        match renameat_with(CWD, from, CWD, to, RenameFlags::NOREPLACE) {
            Ok(()) => return Ok(()),
            // No RENAME_NOREPLACE here: a plain rename, which still refuses a non-empty
            // directory (every published dataset holds files).
            Err(e) if e == rustix::io::Errno::INVAL || e == rustix::io::Errno::NOSYS => {}
            Err(e) => return Err(e.into()),
        }
    }
    if exists(to)? {
        return Err(io::Error::new(
            io::ErrorKind::AlreadyExists,
            format!("{} exists", to.display()),
        ));
    }
    std::fs::rename(from, to)
}

/// Swaps `a` and `b` atomically.
fn exchange(a: &Path, b: &Path) -> io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        use rustix::fs::{CWD, RenameFlags, renameat_with};
        renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE).map_err(io::Error::from)
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (a, b);
        Err(io::Error::from(io::ErrorKind::Unsupported))
    }
}

/// The exchange is not available on this filesystem or system (so the fallback must be used).
fn exchange_unsupported(e: &io::Error) -> bool {
    #[cfg(target_os = "linux")]
    {
        use rustix::io::Errno;
        [Errno::INVAL, Errno::NOSYS, Errno::OPNOTSUPP]
            .iter()
            .any(|n| e.raw_os_error() == Some(n.raw_os_error()))
    }
    #[cfg(not(target_os = "linux"))]
    {
        e.kind() == io::ErrorKind::Unsupported
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::sweep_left_behind;

    /// A staging copy whose process has exited is removed; those of a running process (this
    /// one), of another prefix, or of another form stay.
    #[test]
    fn staging_copies_of_gone_processes_are_swept_and_others_kept() {
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let gone = child.id();
        child.wait().unwrap();
        let make = |n: &str| {
            let p = dir.path().join(n);
            std::fs::create_dir_all(p.join("0/c")).unwrap();
            std::fs::write(p.join("zarr.json"), "{}").unwrap();
            p
        };
        let dead = make(&format!(".voltile-s3-my-scan-{gone}-3"));
        let mine = make(&format!(".voltile-s3-head-{}-0", std::process::id()));
        let other_prefix = make(&format!(".tmp-x-{gone}-1"));
        let other_form = make(".voltile-s3-notapid-x");
        sweep_left_behind(dir.path(), ".voltile-s3-");
        assert!(!dead.exists(), "the copy of process {gone} is still there");
        for p in [mine, other_prefix, other_form] {
            assert!(p.exists(), "{} was removed", p.display());
        }
    }
}
