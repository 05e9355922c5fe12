//! The catalog: symbolic names mapped to datasets under a root directory
//! (`<root>/<name>.ome.zarr`), with crash-safe import (temporary hidden directory, published by
//! [`crate::publish`]), removal, listing, and the shared chunk cache. A store can also be a
//! server's `/zarr/` export read over HTTP ([`Store::open_url`], [`crate::remote`]): listing,
//! metadata and reads then go to the server, and changes are refused. Or it is a prefix in
//! S3-compatible object storage ([`crate::s3`]): read the same way, and imports are written in a
//! local temporary directory, then uploaded with the root `zarr.json` last.

use crate::StoreError;
use crate::cache::{CacheStats, ChunkCache};
use crate::dataset::Dataset;
use crate::import::write_dataset;
use crate::meta::{DatasetInfo, read_attrs};
use crate::options::{ImportOptions, Progress, validate_name};
use crate::publish::{Published, TMP_PREFIX, hidden_path, publish, recover};
use crate::remote::{HttpRoot, HttpStorage};
use crate::s3::S3Root;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use voltile_core::memory::MemoryPool;
use voltile_formats::VolumeReader;

/// Suffix of a dataset directory.
pub const DATASET_SUFFIX: &str = ".ome.zarr";
/// Default chunk-cache budget: 1 GiB.
pub const DEFAULT_CACHE_BUDGET: u64 = 1 << 30;

/// A catalog of named datasets under one root directory.
#[derive(Clone)]
pub struct Store {
    /// The directory, or for a remote store its URL (in messages).
    root: PathBuf,
    /// Where a store that is not a directory lives; `None` for a directory.
    remote: Option<Remote>,
    cache: Arc<ChunkCache>,
    /// Open dataset handles by name, reused while the dataset's import id is unchanged (keeps
    /// `dataset()` cheap and shares zarrs' shard-index caches between callers), with when
    /// that id was last checked.
    handles: Arc<Mutex<HashMap<String, Handle>>>,
}

/// Where a store that is not a directory lives.
#[derive(Clone)]
enum Remote {
    /// A Voltile server's `/zarr/` export, read-only.
    Http(Arc<HttpRoot>),
    /// A prefix in S3-compatible object storage, read and written.
    S3(Arc<S3Root>),
}

impl Remote {
    fn url(&self) -> &str {
        match self {
            Remote::Http(r) => r.url(),
            Remote::S3(r) => r.url(),
        }
    }

    fn names(&self) -> Result<Vec<String>, StoreError> {
        match self {
            Remote::Http(r) => r.names(),
            Remote::S3(r) => r.names(),
        }
    }

    fn get_json(&self, key: &str) -> Result<Option<Vec<u8>>, StoreError> {
        match self {
            Remote::Http(r) => r.get_json(key),
            Remote::S3(r) => r.get_json(key),
        }
    }

    /// The keys of the dataset `dir` as `zarrs` storage.
    fn storage(&self, dir: &str) -> crate::dataset::ReadStorage {
        match self {
            Remote::Http(r) => Arc::new(HttpStorage::new(r.clone(), dir)),
            Remote::S3(r) => r.storage(dir),
        }
    }
}

/// An open dataset: its import id, the handle, and when the id was last read.
struct Handle {
    uid: String,
    ds: Dataset,
    checked: Instant,
}

/// How long a remote store (HTTP or S3) reuses an open dataset without asking the server whether
/// it was imported again: a wall rank opens its dataset for every tile and eye of every frame,
/// and each check is a request (`zarr.json`). A re-import on the server is seen within this.
pub const REMOTE_RECHECK: Duration = Duration::from_secs(1);

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("root", &self.root).finish()
    }
}

/// The name of a dataset's directory (and of its keys' prefix in a remote store).
fn dir_name(name: &str) -> String {
    format!("{name}{DATASET_SUFFIX}")
}

/// Removes a temporary directory on drop unless disarmed (also on panic).
struct TempGuard(Option<PathBuf>);

impl Drop for TempGuard {
    fn drop(&mut self) {
        if let Some(p) = self.0.take()
            && let Err(e) = std::fs::remove_dir_all(&p)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(path = %p.display(), error = %e, "could not remove temporary directory");
        }
    }
}

impl Store {
    /// Opens (creating if missing) a store root, finishing or undoing the publications of
    /// processes that are gone (a parked old dataset is put back when its replacement never
    /// arrived) and removing their temporary directories.
    pub fn open(root: &Path) -> Result<Store, StoreError> {
        std::fs::create_dir_all(root).map_err(|e| StoreError::io(root, e))?;
        let store = Store {
            root: root.to_path_buf(),
            remote: None,
            cache: Arc::new(ChunkCache::new(DEFAULT_CACHE_BUDGET)),
            handles: Arc::new(Mutex::new(HashMap::new())),
        };
        recover(root, DATASET_SUFFIX).map_err(|e| StoreError::io(root, e))?;
        Ok(store)
    }

    /// A store that is not a directory: a server's `/zarr/` export read over HTTP
    /// (`http://host:port/zarr/`, with the server's access token if it has one), or a prefix
    /// in S3-compatible object storage (`s3://bucket/prefix`, configured by the AWS
    /// environment variables; `token` is not used). Nothing is fetched until it is used.
    pub fn open_url(url: &str, token: Option<String>) -> Result<Store, StoreError> {
        if url.starts_with("s3://") {
            return Store::open_s3(url, &[]);
        }
        let r = HttpRoot::new(url, token)?;
        Ok(Store::remote(r.label(), Remote::Http(Arc::new(r))))
    }

    /// A store in S3-compatible object storage (`s3://bucket/prefix`), configured by the AWS
    /// environment variables and then by `settings`, more of them as (name, value) pairs
    /// (`AWS_ENDPOINT_URL`, `AWS_ACCESS_KEY_ID`, …). Nothing is fetched until it is used.
    pub fn open_s3(url: &str, settings: &[(String, String)]) -> Result<Store, StoreError> {
        let r = S3Root::new(url, settings)?;
        Ok(Store::remote(r.label(), Remote::S3(Arc::new(r))))
    }

    fn remote(root: PathBuf, remote: Remote) -> Store {
        Store {
            root,
            remote: Some(remote),
            cache: Arc::new(ChunkCache::new(DEFAULT_CACHE_BUDGET)),
            handles: Arc::new(Mutex::new(HashMap::new())),
        }
    }

    /// The URL of a store read over HTTP or in S3, `None` for a directory.
    pub fn url(&self) -> Option<&str> {
        self.remote.as_ref().map(Remote::url)
    }

    /// The refusal of a change to a store read over HTTP.
    fn refuse_remote(&self, what: &str) -> Result<(), StoreError> {
        match &self.remote {
            Some(r @ Remote::Http(_)) => Err(StoreError::ReadOnly {
                url: r.url().to_string(),
                what: what.to_string(),
            }),
            _ => Ok(()),
        }
    }

    /// Sets the chunk-cache budget in bytes (shared by every dataset of this store).
    pub fn with_cache_budget(self, bytes: u64) -> Store {
        self.cache.set_budget(bytes);
        self
    }

    /// Holds the chunk cache in `pool` (a server's memory, lent between the caches and the
    /// requests; see `voltile_core::memory`): never made to evict below `floor` bytes.
    pub fn with_memory_pool(self, pool: &Arc<MemoryPool>, floor: u64) -> Store {
        self.cache.lend_from(pool, floor);
        self
    }

    /// The store's directory (for a remote store, its URL as a path: for messages only).
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Counters of the shared chunk cache.
    pub fn cache_stats(&self) -> CacheStats {
        self.cache.stats()
    }

    /// Empties the chunk cache and resets its counters.
    pub fn clear_cache(&self) {
        self.cache.clear();
    }

    /// Directory of a (validated) dataset name.
    pub fn dataset_path(&self, name: &str) -> Result<PathBuf, StoreError> {
        validate_name(name)?;
        Ok(self.root.join(dir_name(name)))
    }

    fn temp_path(&self, name: &str) -> PathBuf {
        hidden_path(&self.root, TMP_PREFIX, name)
    }

    /// Every dataset, sorted by name. Entries that are hidden, badly named or not readable
    /// Voltile datasets are skipped (with a warning for the unreadable ones). Publications that
    /// crashed since the store was opened (another process's) are recovered first, as by `open`.
    pub fn list(&self) -> Result<Vec<DatasetInfo>, StoreError> {
        if self.remote.is_some() {
            // One request per dataset, on the remote fetch pool: many in flight at once, not
            // a round trip each.
            let names = self.names()?;
            return crate::dataset::on_remote_pool(|| {
                use rayon::prelude::*;
                names.par_iter().map(|n| self.info(n)).collect()
            });
        }
        if let Err(e) = recover(&self.root, DATASET_SUFFIX) {
            tracing::warn!(path = %self.root.display(), error = %e, "could not recover interrupted imports");
        }
        let rd = std::fs::read_dir(&self.root).map_err(|e| StoreError::io(&self.root, e))?;
        let mut out = Vec::new();
        for e in rd {
            let e = e.map_err(|err| StoreError::io(&self.root, err))?;
            let fname = e.file_name();
            let Some(n) = fname.to_str() else { continue };
            let Some(name) = n.strip_suffix(DATASET_SUFFIX) else {
                continue;
            };
            if validate_name(name).is_err() {
                continue;
            }
            match self.info(name) {
                Ok(i) => out.push(i),
                Err(err) => {
                    tracing::warn!(dataset = name, error = %err, "skipping unreadable dataset")
                }
            }
        }
        out.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(out)
    }

    /// The names of the datasets, sorted, without reading their metadata (nor recovering
    /// interrupted imports, as [`Store::list`] does): what the OpenAPI document gives as
    /// examples.
    pub fn names(&self) -> Result<Vec<String>, StoreError> {
        if let Some(r) = &self.remote {
            return r.names();
        }
        let rd = std::fs::read_dir(&self.root).map_err(|e| StoreError::io(&self.root, e))?;
        let mut out: Vec<String> = rd
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let n = e
                    .file_name()
                    .to_str()?
                    .strip_suffix(DATASET_SUFFIX)?
                    .to_string();
                validate_name(&n).is_ok().then_some(n)
            })
            .collect();
        out.sort();
        Ok(out)
    }

    /// Metadata of one dataset.
    pub fn info(&self, name: &str) -> Result<DatasetInfo, StoreError> {
        Ok(self.load(name)?.0)
    }

    fn load(&self, name: &str) -> Result<(DatasetInfo, String, PathBuf), StoreError> {
        let path = self.dataset_path(name)?;
        if let Some(r) = &self.remote {
            let Some(text) = r.get_json(&format!("{}/zarr.json", dir_name(name)))? else {
                return Err(StoreError::NotFound {
                    name: name.to_string(),
                    remote: Some(r.url().to_string()),
                });
            };
            let a = crate::meta::parse_attrs(&text, &path.join("zarr.json"))?;
            let mut info = a.info;
            info.name = name.to_string();
            return Ok((info, a.uid, path));
        }
        if !path.join("zarr.json").is_file() {
            return Err(StoreError::NotFound {
                name: name.to_string(),
                remote: None,
            });
        }
        let a = read_attrs(&path)?;
        let mut info = a.info;
        info.name = name.to_string();
        Ok((info, a.uid, path))
    }

    /// Opens a dataset for reading (cheap; shares the store's chunk cache).
    pub fn dataset(&self, name: &str) -> Result<Dataset, StoreError> {
        if self.remote.is_some()
            && let Some(h) = self.handles().get(name)
            && h.checked.elapsed() < REMOTE_RECHECK
        {
            return Ok(h.ds.clone());
        }
        let (info, uid, path) = self.load(name)?;
        let mut handles = self.handles();
        if let Some(h) = handles.get_mut(name)
            && h.uid == uid
        {
            h.checked = Instant::now();
            return Ok(h.ds.clone());
        }
        let storage: crate::dataset::ReadStorage = match &self.remote {
            Some(r) => r.storage(&dir_name(name)),
            None => Arc::new(
                zarrs::filesystem::FilesystemStore::new(&path)
                    .map_err(|e| StoreError::zarr(&path, e))?,
            ),
        };
        let fetch = match self.remote {
            Some(_) => crate::dataset::Fetch::Remote,
            None => crate::dataset::Fetch::Local,
        };
        let ds = Dataset::open(storage, fetch, &path, info, &uid, self.cache.clone())?;
        handles.insert(
            name.to_string(),
            Handle {
                uid,
                ds: ds.clone(),
                checked: Instant::now(),
            },
        );
        Ok(ds)
    }

    fn handles(&self) -> std::sync::MutexGuard<'_, HashMap<String, Handle>> {
        self.handles.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn forget_handle(&self, name: &str) {
        self.handles().remove(name);
    }

    /// The S3 location of a store in object storage.
    fn s3(&self) -> Option<&S3Root> {
        match &self.remote {
            Some(Remote::S3(r)) => Some(r),
            _ => None,
        }
    }

    /// Imports a volume under `name`: streams it into a temporary hidden directory and publishes
    /// it by rename (in S3: the directory is written locally, under the system's temporary
    /// directory, and uploaded with its root `zarr.json` last). On any error nothing is left
    /// behind and the error names the dataset.
    pub fn import(
        &self,
        name: &str,
        reader: &mut dyn VolumeReader,
        opts: &ImportOptions,
        progress: &dyn Progress,
    ) -> Result<DatasetInfo, StoreError> {
        self.refuse_remote(&format!("importing {name:?}"))?;
        let path = self.dataset_path(name)?;
        opts.validate()?;
        let s3 = self.s3();
        if let Some(r) = s3 {
            r.check_reachable()?;
        }
        let exists = match s3 {
            Some(r) => r.exists(&dir_name(name))?,
            None => path.exists(),
        };
        if exists && !opts.overwrite {
            return Err(StoreError::Exists {
                name: name.to_string(),
            });
        }
        let tmp = match s3 {
            Some(_) => {
                let staging = std::env::temp_dir();
                crate::publish::sweep_left_behind(&staging, S3_STAGING_PREFIX);
                hidden_path(&staging, S3_STAGING_PREFIX, name)
            }
            None => self.temp_path(name),
        };
        let mut guard = TempGuard(Some(tmp.clone()));
        // (A dataset that appeared meanwhile is refused as `Exists`, not as a failed import.)
        let wrap = |e: StoreError| match e {
            e @ StoreError::Exists { .. } => e,
            e => StoreError::Import {
                name: name.to_string(),
                source: Box::new(e),
            },
        };
        let t0 = std::time::Instant::now();
        let attrs = write_dataset(&tmp, name, reader, opts, progress).map_err(wrap)?;
        if let Some(r) = s3 {
            // The local copy is removed by the guard, whatever the upload did.
            r.publish(&tmp, &dir_name(name), name, opts.overwrite)
                .map_err(wrap)?;
        } else {
            self.publish_dir(&tmp, &path, name, opts.overwrite, &mut guard)
                .map_err(wrap)?;
        }
        if opts.overwrite {
            self.cache.evict_prefix(&path.display().to_string());
            self.forget_handle(name);
        }
        let mut info = attrs.info;
        info.name = name.to_string();
        tracing::info!(
            dataset = name,
            bytes = info.size_on_disk_bytes,
            seconds = t0.elapsed().as_secs_f64(),
            "imported"
        );
        Ok(info)
    }

    /// Makes the complete import directory `tmp` durable and publishes it as `path`.
    fn publish_dir(
        &self,
        tmp: &Path,
        path: &Path,
        name: &str,
        overwrite: bool,
        guard: &mut TempGuard,
    ) -> Result<(), StoreError> {
        crate::fsstore::sync_tree(tmp).map_err(|e| StoreError::io(tmp, e))?;
        match publish(&self.root, tmp, path, name, overwrite) {
            Ok(Published::Done) => {
                guard.0 = None;
                Ok(())
            }
            Ok(Published::Exists) => Err(StoreError::Exists {
                name: name.to_string(),
            }),
            Err(e) => Err(StoreError::io(path, e)),
        }
    }

    /// Removes a dataset (renamed away first, so it disappears from `list` at once).
    pub fn remove(&self, name: &str) -> Result<(), StoreError> {
        self.refuse_remote(&format!("removing {name:?}"))?;
        let path = self.dataset_path(name)?;
        if let Some(r) = self.s3() {
            // The root `zarr.json` goes first, so the dataset disappears before its chunks.
            if !r.remove(&dir_name(name))? {
                return Err(StoreError::NotFound {
                    name: name.to_string(),
                    remote: Some(r.url().to_string()),
                });
            }
            self.forget_handle(name);
            self.cache.evict_prefix(&path.display().to_string());
            return Ok(());
        }
        if !path.exists() {
            return Err(StoreError::NotFound {
                name: name.to_string(),
                remote: None,
            });
        }
        let tmp = self.temp_path(name);
        std::fs::rename(&path, &tmp).map_err(|e| StoreError::io(&path, e))?;
        self.forget_handle(name);
        std::fs::remove_dir_all(&tmp).map_err(|e| StoreError::io(&tmp, e))?;
        self.cache.evict_prefix(&path.display().to_string());
        Ok(())
    }
}

/// Prefix of the local copy (in `$TMPDIR`) an import into object storage writes before it
/// uploads it.
const S3_STAGING_PREFIX: &str = ".voltile-s3-";
