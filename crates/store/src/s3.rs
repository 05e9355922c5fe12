//! A store in S3-compatible object storage (`--store s3://bucket/prefix`): the datasets are the
//! same OME-Zarr trees as in a directory, as objects `<prefix>/<name>.ome.zarr/<key>`, read
//! through `zarrs` over the `object_store` crate's S3 client and written by uploading a finished
//! import.
//!
//! Settings come from the usual AWS environment variables (`AWS_ACCESS_KEY_ID`,
//! `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`, `AWS_REGION`, `AWS_ENDPOINT_URL` for a server
//! other than AWS, `AWS_ALLOW_HTTP=true` for one without TLS, …), as every S3 tool reads them.
//! Requests are path-style unless `AWS_VIRTUAL_HOSTED_STYLE_REQUEST=true`.
//!
//! Waits are bounded: 10 s to connect, 60 s for a request (unless `AWS_CONNECT_TIMEOUT` /
//! `AWS_TIMEOUT` say otherwise), and at most two retries within 15 s, so an unreachable store
//! is an error in seconds, not minutes.
//!
//! **Publication.** Object storage has no rename, so an import cannot appear at once as a
//! directory does. Instead a dataset *is* its root `zarr.json`: it is listed and opened only
//! when that object exists, and [`S3Root::publish`] writes it last, after every array's
//! metadata and chunks. Before uploading, everything left under the dataset's prefix (an older
//! copy being overwritten, or an upload a crash cut short) is deleted, root `zarr.json` first:
//! no stale chunk of another import can be read as data of the new one. So a reader never sees
//! a half-written dataset; while an overwrite uploads, the name is absent, and an overwrite
//! whose upload fails leaves it absent (the old copy was deleted first). An import without
//! overwrite checks again, just before it uploads, that the name did not appear while it was
//! written; beyond that, two imports of one name into one prefix at the same time are not
//! guarded against.

use crate::StoreError;
use crate::dataset::ReadStorage;
use futures::{StreamExt, TryStreamExt};
use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey};
use object_store::path::Path as ObjectPath;
use object_store::prefix::PrefixStore;
use object_store::{ClientConfigKey, ObjectStore, ObjectStoreExt, RetryConfig};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use zarrs_object_store::AsyncObjectStore;
use zarrs_storage::storage_adapter::async_to_sync::{
    AsyncToSyncBlockOn, AsyncToSyncStorageAdapter,
};

/// The largest JSON document read (metadata).
const MAX_JSON_BYTES: u64 = 64 << 20;
/// Files up to this size are uploaded in one request; larger ones (shards) in parts of
/// [`PART_BYTES`]. Small enough that one request fits the 60 s request limit on a link of
/// 150 kB/s; parts of 16 MiB let one file reach 156 GiB within S3's 10 000 parts.
const SINGLE_PUT_BYTES: u64 = 8 << 20;
const PART_BYTES: usize = 16 << 20;
/// Uploads in flight at once.
const UPLOADS_IN_FLIGHT: usize = 8;
/// Datasets' root metadata asked for at once when the catalog is listed.
const LIST_HEADS: usize = 16;

/// The client of one S3 location: a bucket and a key prefix.
pub struct S3Root {
    /// `s3://bucket/prefix/`, for messages.
    url: String,
    /// The prefix inside the bucket, `""` or ending in `/`.
    prefix: String,
    store: Arc<dyn ObjectStore>,
    runtime: Arc<Runtime>,
}

impl std::fmt::Debug for S3Root {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("S3Root").field("url", &self.url).finish()
    }
}

/// The tokio runtime the S3 client's requests run on (two worker threads drive its sockets).
/// It is shut down without waiting, so it may be dropped anywhere, inside another runtime too.
struct Runtime(Option<tokio::runtime::Runtime>);

impl Drop for Runtime {
    fn drop(&mut self) {
        if let Some(rt) = self.0.take() {
            rt.shutdown_background();
        }
    }
}

/// Runs a request's future to its end on the calling thread, with the store's runtime entered
/// for its sockets and timers. Unlike `Runtime::block_on`, this may be called from any thread,
/// a worker of another tokio runtime included (it then blocks that worker, as a plain-HTTP
/// read does). It holds the runtime, so a dataset's storage keeps it running however long the
/// dataset outlives its store.
#[derive(Clone)]
struct BlockOn(Arc<Runtime>);

impl AsyncToSyncBlockOn for BlockOn {
    fn block_on<F: Future>(&self, future: F) -> F::Output {
        match &self.0.0 {
            Some(rt) => {
                let _entered = rt.enter();
                futures::executor::block_on(future)
            }
            None => unreachable!("the runtime lives until its last holder drops"),
        }
    }
}

impl S3Root {
    /// A client of `url` (`s3://bucket` or `s3://bucket/prefix`), configured from the AWS
    /// environment variables and then `settings`: more of them, as (variable name, value)
    /// pairs, e.g. `("AWS_ENDPOINT_URL", "http://127.0.0.1:9000")`. Nothing is asked of the
    /// server until it is used.
    pub fn new(url: &str, settings: &[(String, String)]) -> Result<S3Root, StoreError> {
        let bad = |why: String| StoreError::Remote {
            url: url.to_string(),
            why,
        };
        let Some(rest) = url.strip_prefix("s3://") else {
            return Err(bad("an object store is an s3://bucket/prefix URL".into()));
        };
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        if bucket.is_empty() {
            return Err(bad("the URL names no bucket".into()));
        }
        if url.contains(['?', '#']) {
            return Err(bad("the URL has a query or fragment".into()));
        }
        let prefix = prefix.trim_matches('/');
        if prefix.split('/').any(|p| p == "." || p == "..") || prefix.contains("//") {
            return Err(bad("the prefix has an empty, '.' or '..' part".into()));
        }
        let prefix = if prefix.is_empty() {
            String::new()
        } else {
            format!("{prefix}/")
        };
        // rustls needs one crypto provider for the process; ring's is ours (another caller may
        // have installed one first, which is as good). rustls marks it deprecated because it
        // has no post-quantum key exchange; aws-lc-rs, which has, would add a large C build to
        // every build of Voltile for a link that carries voxels, not secrets that must outlive
        // a quantum computer.
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        // Bounded waits by default; the AWS variables (AWS_TIMEOUT, AWS_CONNECT_TIMEOUT, …) may
        // say otherwise, and `settings` have the last word. (What `from_env` does, after
        // these defaults.)
        let mut builder = AmazonS3Builder::new()
            .with_config(
                AmazonS3ConfigKey::Client(ClientConfigKey::ConnectTimeout),
                "10s",
            )
            .with_config(AmazonS3ConfigKey::Client(ClientConfigKey::Timeout), "60s");
        for (k, v) in std::env::vars_os() {
            let (Some(k), Some(v)) = (k.to_str(), v.to_str()) else {
                continue;
            };
            if k.starts_with("AWS_")
                && let Ok(key) = k.to_ascii_lowercase().parse::<AmazonS3ConfigKey>()
            {
                builder = builder.with_config(key, v);
            }
        }
        for (k, v) in settings {
            let key: AmazonS3ConfigKey = k
                .to_ascii_lowercase()
                .parse()
                .map_err(|_| bad(format!("{k} is not an S3 setting")))?;
            builder = builder.with_config(key, v);
        }
        let store = builder
            .with_bucket_name(bucket)
            .with_retry(RetryConfig {
                max_retries: 2,
                retry_timeout: Duration::from_secs(15),
                ..RetryConfig::default()
            })
            .build()
            .map_err(|e| bad(format!("the S3 client could not be set up: {e}")))?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("voltile-s3")
            .enable_all()
            .build()
            .map_err(|e| bad(format!("could not start the S3 client's threads: {e}")))?;
        Ok(S3Root {
            url: format!("s3://{bucket}/{prefix}"),
            prefix,
            store: Arc::new(store),
            runtime: Arc::new(Runtime(Some(runtime))),
        })
    }

    /// The store's URL, `s3://bucket/prefix/`.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The URL as the store's "path" in messages.
    pub(crate) fn label(&self) -> PathBuf {
        PathBuf::from(&self.url)
    }

    fn block_on<F: Future>(&self, future: F) -> F::Output {
        BlockOn(self.runtime.clone()).block_on(future)
    }

    /// The object path of `key` under the prefix.
    fn path(&self, key: &str) -> ObjectPath {
        ObjectPath::from(format!("{}{key}", self.prefix))
    }

    /// The error for a failed request about `key` ("" for the store itself), in words.
    fn failure(&self, key: &str, e: object_store::Error) -> StoreError {
        StoreError::Remote {
            url: format!("{}{key}", self.url),
            why: describe(&e),
        }
    }

    /// A whole small object (metadata); `None` when it does not exist.
    pub(crate) fn get_json(&self, key: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let path = self.path(key);
        let got = self.block_on(async {
            let r = self.store.get(&path).await?;
            if r.meta.size > MAX_JSON_BYTES {
                return Ok(Err(r.meta.size));
            }
            r.bytes().await.map(Ok)
        });
        match got {
            Ok(Ok(b)) => Ok(Some(b.to_vec())),
            Ok(Err(size)) => Err(StoreError::Remote {
                url: format!("{}{key}", self.url),
                why: format!("{size} bytes is too large for metadata (at most {MAX_JSON_BYTES})"),
            }),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.failure(key, e)),
        }
    }

    /// The names of the datasets: the `<name>.ome.zarr/` prefixes directly under the store's
    /// prefix whose root `zarr.json` exists (an upload still under way, or cut short, has none).
    pub(crate) fn names(&self) -> Result<Vec<String>, StoreError> {
        let prefix = (!self.prefix.is_empty()).then(|| ObjectPath::from(self.prefix.as_str()));
        let listed = self
            .block_on(self.store.list_with_delimiter(prefix.as_ref()))
            .map_err(|e| self.failure("", e))?;
        let dirs: Vec<(String, String)> = listed
            .common_prefixes
            .iter()
            .filter_map(|p| {
                let dir = p.filename()?;
                let name = dir.strip_suffix(crate::DATASET_SUFFIX)?;
                crate::validate_name(name)
                    .is_ok()
                    .then(|| (dir.to_string(), name.to_string()))
            })
            .collect();
        // A dataset is a prefix with its root metadata: one HEAD each, `LIST_HEADS` at a time
        // (one after another they took a round trip per dataset).
        let heads = futures::stream::iter(dirs.into_iter().map(|(dir, name)| async move {
            let key = format!("{dir}/zarr.json");
            let head = self.store.head(&self.path(&key)).await;
            (key, name, head)
        }))
        .buffer_unordered(LIST_HEADS)
        .collect::<Vec<_>>();
        let mut names = Vec::new();
        for (key, name, head) in self.block_on(heads) {
            match head {
                Ok(_) => names.push(name),
                Err(object_store::Error::NotFound { .. }) => {}
                Err(e) => return Err(self.failure(&key, e)),
            }
        }
        names.sort();
        Ok(names)
    }

    /// The keys of one dataset (`<name>.ome.zarr`) as `zarrs` storage.
    pub(crate) fn storage(&self, dir: &str) -> ReadStorage {
        let inner: Arc<dyn ObjectStore> = Arc::new(PrefixStore::new(
            self.store.clone(),
            format!("{}{dir}", self.prefix),
        ));
        Arc::new(AsyncToSyncStorageAdapter::new(
            Arc::new(AsyncObjectStore::new(inner)),
            BlockOn(self.runtime.clone()),
        ))
    }

    /// Fails unless the store's bucket and prefix can be listed with these credentials: asked
    /// before an import spends its time writing (a missing bucket answers a probe for one key
    /// as "no such key").
    pub(crate) fn check_reachable(&self) -> Result<(), StoreError> {
        let prefix = (!self.prefix.is_empty()).then(|| ObjectPath::from(self.prefix.as_str()));
        self.block_on(self.store.list_with_delimiter(prefix.as_ref()))
            .map(|_| ())
            .map_err(|e| self.failure("", e))
    }

    /// Whether the dataset `dir` is there (its root `zarr.json` exists).
    pub(crate) fn exists(&self, dir: &str) -> Result<bool, StoreError> {
        let key = format!("{dir}/zarr.json");
        match self.block_on(self.store.head(&self.path(&key))) {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(self.failure(&key, e)),
        }
    }

    /// Deletes every object of `dir`, its root `zarr.json` first (so the dataset is gone
    /// before its chunks are). Returns whether anything was there.
    pub(crate) fn remove(&self, dir: &str) -> Result<bool, StoreError> {
        // (S3 answers a delete of a missing key as done: whether it was there is asked first.)
        let had_root = self.exists(dir)?;
        self.delete_all(dir, had_root)
    }

    /// Deletes every object of `dir`, its root `zarr.json` first when `had_root` (what
    /// [`S3Root::exists`] said). Returns whether anything was there.
    fn delete_all(&self, dir: &str, had_root: bool) -> Result<bool, StoreError> {
        if had_root {
            let root = self.path(&format!("{dir}/zarr.json"));
            self.block_on(self.store.delete(&root))
                .map_err(|e| self.failure(&format!("{dir}/zarr.json"), e))?;
        }
        let under = self.path(&format!("{dir}/"));
        let mut any = had_root;
        self.block_on(async {
            let listed = self.store.list(Some(&under)).map_ok(|m| m.location).boxed();
            let mut deleted = self.store.delete_stream(listed);
            while let Some(r) = deleted.next().await {
                match r {
                    Ok(_) => any = true,
                    Err(object_store::Error::NotFound { .. }) => {}
                    Err(e) => return Err(e),
                }
            }
            Ok(())
        })
        .map_err(|e| self.failure(&format!("{dir}/"), e))?;
        Ok(any)
    }

    /// Uploads the finished dataset directory `local` as `dir` (the dataset `name`): whatever
    /// is under `dir` is deleted first — unless a dataset is there and `overwrite` is off,
    /// which is refused — then every file but the root `zarr.json` (several at a time), then
    /// the root `zarr.json`, which makes the dataset appear.
    pub(crate) fn publish(
        &self,
        local: &Path,
        dir: &str,
        name: &str,
        overwrite: bool,
    ) -> Result<(), StoreError> {
        let there = self.exists(dir)?;
        if there && !overwrite {
            return Err(StoreError::Exists {
                name: name.to_string(),
            });
        }
        self.delete_all(dir, there)?;
        let mut files = crate::import::files_under(local)?;
        let root = Path::new("zarr.json");
        let Some(at) = files.iter().position(|(f, _)| f == root) else {
            return Err(StoreError::meta(local, "the import wrote no zarr.json"));
        };
        let root_size = files.swap_remove(at).1;
        let uploads = files
            .iter()
            .map(|(rel, size)| self.upload(local, dir, rel, *size));
        self.block_on(
            futures::stream::iter(uploads)
                .buffer_unordered(UPLOADS_IN_FLIGHT)
                .try_collect::<Vec<()>>(),
        )?;
        self.block_on(self.upload(local, dir, root, root_size))
    }

    /// Uploads `local/rel` (`size` bytes) as `dir/rel`: in one request, or in parts when it is
    /// large.
    async fn upload(
        &self,
        local: &Path,
        dir: &str,
        rel: &Path,
        size: u64,
    ) -> Result<(), StoreError> {
        let file = local.join(rel);
        let rel_key = rel
            .components()
            .map(|c| c.as_os_str().to_string_lossy())
            .collect::<Vec<_>>()
            .join("/");
        let key = format!("{dir}/{rel_key}");
        let path = self.path(&key);
        let put = async {
            if size <= SINGLE_PUT_BYTES {
                let bytes = std::fs::read(&file).map_err(|e| StoreError::io(&file, e))?;
                self.store
                    .put(&path, bytes.into())
                    .await
                    .map_err(|e| self.failure(&key, e))?;
                return Ok(());
            }
            let upload = self
                .store
                .put_multipart(&path)
                .await
                .map_err(|e| self.failure(&key, e))?;
            let mut w = object_store::WriteMultipart::new_with_chunk_size(upload, PART_BYTES);
            let sent: Result<(), StoreError> = async {
                let mut f = std::fs::File::open(&file).map_err(|e| StoreError::io(&file, e))?;
                let mut buf = vec![0u8; 8 << 20];
                loop {
                    let n = std::io::Read::read(&mut f, &mut buf)
                        .map_err(|e| StoreError::io(&file, e))?;
                    if n == 0 {
                        return Ok(());
                    }
                    w.wait_for_capacity(2)
                        .await
                        .map_err(|e| self.failure(&key, e))?;
                    w.write(&buf[..n]);
                }
            }
            .await;
            match sent {
                Ok(()) => w
                    .finish()
                    .await
                    .map(|_| ())
                    .map_err(|e| self.failure(&key, e)),
                // An upload that cannot finish is aborted, so that its parts are not kept
                // (and billed) by the object store.
                Err(e) => {
                    let _ = w.abort().await;
                    Err(e)
                }
            }
        };
        put.await
    }
}

/// An `object_store` error in words a user can act on: its message with the causes under it
/// (where "connection refused" is), and what to check for refused credentials or an
/// unreachable server.
fn describe(e: &object_store::Error) -> String {
    let mut text = e.to_string();
    let mut cause = std::error::Error::source(e);
    while let Some(c) = cause {
        let s = c.to_string();
        if !text.contains(&s) {
            text = format!("{text}: {s}");
        }
        cause = c.source();
    }
    // (Phrases of the status line, S3's error codes and the socket's errors, not single
    // words: the text holds the request's URL, whose keys are the user's names.)
    let low = text.to_ascii_lowercase();
    let has = |phrases: &[&str]| phrases.iter().any(|k| low.contains(k));
    if has(&[
        "403 forbidden",
        "<code>signaturedoesnotmatch</code>",
        "<code>accessdenied</code>",
        "<code>invalidaccesskeyid</code>",
    ]) {
        format!(
            "the credentials were refused (check AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY): {text}"
        )
    } else if has(&["<code>nosuchbucket</code>"]) {
        format!("the bucket does not exist: {text}")
    } else if has(&[
        "tcp connect error",
        "connection refused",
        "dns error",
        "operation timed out",
        "error sending request",
    ]) {
        format!("the object store could not be reached (check AWS_ENDPOINT_URL): {text}")
    } else {
        text
    }
}
