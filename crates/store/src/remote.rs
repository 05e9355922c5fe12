//! A store read over HTTP: the `/zarr/` export of a Voltile server
//! (`--store http://host:port/zarr/`), the seed's Optistore link and what the ranks of a wall
//! on other machines read through.
//!
//! [`HttpRoot`] is the client of one such root URL: plain HTTP/1.1 (no TLS stack: a store link
//! inside a cluster or through an SSH tunnel), an optional bearer token, bounded waits (10 s to
//! connect, 60 s for a whole request) and bounded bodies (what a range asked for, at most
//! [`MAX_VALUE_BYTES`] for a whole key). [`HttpStorage`] is one dataset's keys under it, as
//! `zarrs` storage, so [`crate::Dataset`] reads a remote dataset exactly as a local one, through
//! the same chunk cache. A 404 is a missing key (a chunk of fill values, as Zarr has it); any
//! other failure — unreachable, refused credentials, a truncated body — is an error that names
//! the URL.

use crate::StoreError;
use std::path::PathBuf;
use std::time::Duration;
use zarrs::storage::byte_range::{ByteRange, ByteRangeIterator};
use zarrs::storage::{Bytes, MaybeBytesIterator, ReadableStorageTraits, StorageError, StoreKey};

/// The largest value fetched whole (a chunk or shard index; shards are read by ranges).
pub const MAX_VALUE_BYTES: u64 = 1 << 30;
/// The largest JSON document read (metadata, the dataset index).
const MAX_JSON_BYTES: u64 = 64 << 20;

/// The client of one remote store root (a URL ending in `/`).
#[derive(Debug)]
pub struct HttpRoot {
    base: String,
    token: Option<String>,
    agent: ureq::Agent,
}

/// Why a request failed, with the URL it was for.
#[derive(Debug)]
pub(crate) struct HttpFailure {
    pub url: String,
    pub why: String,
}

impl HttpFailure {
    pub(crate) fn into_store_error(self) -> StoreError {
        StoreError::Remote {
            url: self.url,
            why: self.why,
        }
    }
}

impl From<HttpFailure> for StorageError {
    fn from(f: HttpFailure) -> StorageError {
        StorageError::Other(format!("{}: {}", f.url, f.why))
    }
}

impl HttpRoot {
    /// A client of `url` (`http://host:port/zarr/`; a missing trailing `/` is added, and a
    /// server's address alone, `http://host:port`, means its `/zarr/`), sending
    /// `Authorization: Bearer <token>` when a token is given.
    pub fn new(url: &str, token: Option<String>) -> Result<HttpRoot, StoreError> {
        let bad = |why: &str| StoreError::Remote {
            url: url.to_string(),
            why: why.to_string(),
        };
        if url.starts_with("https://") {
            return Err(bad(
                "https is not supported: serve the store over plain http on a trusted network \
                 or through an SSH tunnel (ssh -L)",
            ));
        }
        let Some(rest) = url.strip_prefix("http://") else {
            return Err(bad("a remote store is an http:// URL"));
        };
        if rest.is_empty() || rest.starts_with('/') {
            return Err(bad("the URL names no host"));
        }
        if url.contains(['?', '#']) {
            return Err(bad(
                "the URL has a query or fragment: give the token with VOLTILE_TOKEN instead",
            ));
        }
        // A server's address alone (`http://host:port`) means its export, `/zarr/`.
        let base = match rest.split_once('/') {
            None | Some((_, "")) => format!("http://{}/zarr/", rest.trim_end_matches('/')),
            Some(_) if url.ends_with('/') => url.to_string(),
            Some(_) => format!("{url}/"),
        };
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_connect(Some(Duration::from_secs(10)))
            .timeout_global(Some(Duration::from_secs(60)))
            .max_redirects(0)
            .build()
            .into();
        Ok(HttpRoot { base, token, agent })
    }

    /// The root URL, ending in `/`.
    pub fn url(&self) -> &str {
        &self.base
    }

    /// The root URL as the store's "path" in messages.
    pub(crate) fn label(&self) -> PathBuf {
        PathBuf::from(&self.base)
    }

    fn url_of(&self, key: &str) -> String {
        format!("{}{key}", self.base)
    }

    /// `req` with the bearer token, when the store has one.
    fn authorised(
        &self,
        req: ureq::RequestBuilder<ureq::typestate::WithoutBody>,
    ) -> ureq::RequestBuilder<ureq::typestate::WithoutBody> {
        match &self.token {
            Some(t) => req.header("Authorization", format!("Bearer {t}")),
            None => req,
        }
    }

    /// `GET <root><key>`: `None` on 404; with `range` (first, length) a 206 of exactly that
    /// many bytes (a server that ignores ranges is answered from the whole body).
    pub(crate) fn get(
        &self,
        key: &str,
        range: Option<(u64, u64)>,
        limit: u64,
    ) -> Result<Option<Vec<u8>>, HttpFailure> {
        let url = self.url_of(key);
        let fail = |why: String| HttpFailure {
            url: url.clone(),
            why,
        };
        let mut req = self.authorised(self.agent.get(&url));
        if let Some((first, len)) = range {
            if len == 0 {
                return Ok(Some(Vec::new()));
            }
            req = req.header("Range", format!("bytes={first}-{}", first + len - 1));
        }
        let mut resp = req.call().map_err(|e| fail(describe(&e)))?;
        let status = resp.status().as_u16();
        match status {
            200 | 206 => {}
            404 => return Ok(None),
            401 | 403 => {
                return Err(fail(format!(
                    "the server refused the credentials ({status}): give its access token with \
                     VOLTILE_TOKEN"
                )));
            }
            _ => {
                let text = resp
                    .body_mut()
                    .with_config()
                    .limit(4096)
                    .read_to_string()
                    .unwrap_or_default();
                return Err(fail(format!("HTTP {status}: {}", text.trim())));
            }
        }
        let declared = resp
            .headers()
            .get("content-length")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.parse::<u64>().ok());
        // What the answer may hold: the range asked for, or from a server that ignored the
        // range, the whole value up to the range's end.
        let most = match (status, range) {
            (200, Some((first, len))) => first + len,
            (_, Some((_, len))) => len,
            (_, None) => limit,
        };
        let body = resp
            .body_mut()
            .with_config()
            .limit(most.max(1))
            .read_to_vec()
            .map_err(|e| match e {
                ureq::Error::Io(io) => fail(format!("the body was cut short: {io}")),
                e => fail(format!("reading the body: {}", describe(&e))),
            })?;
        if let Some(n) = declared
            && body.len() as u64 != n
        {
            return Err(fail(format!(
                "the body was cut short after {} of {n} bytes",
                body.len()
            )));
        }
        let body = match (status, range) {
            (200, Some((first, len))) => {
                let a = usize::try_from(first).unwrap_or(usize::MAX);
                let b = usize::try_from(first + len).unwrap_or(usize::MAX);
                if b > body.len() {
                    return Err(fail(format!(
                        "the value has {} bytes, the range asked for {first}..{}",
                        body.len(),
                        first + len
                    )));
                }
                body[a..b].to_vec()
            }
            (206, Some((_, len))) if body.len() as u64 != len => {
                return Err(fail(format!(
                    "the server sent {} bytes for a range of {len}",
                    body.len()
                )));
            }
            _ => body,
        };
        Ok(Some(body))
    }

    /// `HEAD <root><key>`: the value's size, `None` on 404.
    pub(crate) fn size(&self, key: &str) -> Result<Option<u64>, HttpFailure> {
        let url = self.url_of(key);
        let fail = |why: String| HttpFailure {
            url: url.clone(),
            why,
        };
        let resp = self
            .authorised(self.agent.head(&url))
            .call()
            .map_err(|e| fail(describe(&e)))?;
        match resp.status().as_u16() {
            200 => resp
                .headers()
                .get("content-length")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.parse::<u64>().ok())
                .map(Some)
                .ok_or_else(|| fail("the answer to HEAD has no Content-Length".into())),
            404 => Ok(None),
            401 | 403 => Err(fail(
                "the server refused the credentials: give its access token with VOLTILE_TOKEN"
                    .into(),
            )),
            s => Err(fail(format!("HTTP {s} to HEAD"))),
        }
    }

    /// A JSON document at `key` (`None` on 404).
    pub(crate) fn get_json(&self, key: &str) -> Result<Option<Vec<u8>>, StoreError> {
        self.get(key, None, MAX_JSON_BYTES)
            .map_err(HttpFailure::into_store_error)
    }

    /// The names of the datasets under the root: the server's index (`GET /zarr/`).
    pub(crate) fn names(&self) -> Result<Vec<String>, StoreError> {
        let Some(text) = self.get_json("")? else {
            return Err(StoreError::Remote {
                url: self.base.clone(),
                why: "no dataset index here (is this a Voltile server's /zarr/ URL?)".into(),
            });
        };
        #[derive(serde::Deserialize)]
        struct Index {
            datasets: Vec<String>,
        }
        let idx: Index = serde_json::from_slice(&text).map_err(|e| StoreError::Remote {
            url: self.base.clone(),
            why: format!("the dataset index is not {{\"datasets\": [names]}}: {e}"),
        })?;
        let mut names: Vec<String> = idx
            .datasets
            .into_iter()
            .filter(|n| crate::validate_name(n).is_ok())
            .collect();
        names.sort();
        Ok(names)
    }
}

/// An error of `ureq` in words: the I/O cause (refused, timed out) where there is one.
fn describe(e: &ureq::Error) -> String {
    match e {
        ureq::Error::Io(io) => format!("{io} (is the server running and reachable?)"),
        ureq::Error::Timeout(t) => format!("timed out ({t:?})"),
        ureq::Error::BodyExceedsLimit(n) => format!("the body is larger than {n} bytes"),
        other => other.to_string(),
    }
}

/// One dataset's keys (`<name>.ome.zarr/...`) under a remote root, as `zarrs` storage.
pub(crate) struct HttpStorage {
    root: std::sync::Arc<HttpRoot>,
    prefix: String,
}

impl HttpStorage {
    pub(crate) fn new(root: std::sync::Arc<HttpRoot>, dir: &str) -> HttpStorage {
        HttpStorage {
            root,
            prefix: format!("{dir}/"),
        }
    }

    fn key(&self, key: &StoreKey) -> String {
        format!("{}{}", self.prefix, key.as_str())
    }
}

impl ReadableStorageTraits for HttpStorage {
    fn get_partial_many<'a>(
        &'a self,
        key: &StoreKey,
        byte_ranges: ByteRangeIterator<'a>,
    ) -> Result<MaybeBytesIterator<'a>, StorageError> {
        let k = self.key(key);
        let ranges: Vec<ByteRange> = byte_ranges.collect();
        // A suffix range needs the size first; whole reads need no request of their own.
        let mut size: Option<u64> = None;
        let mut out: Vec<Result<Bytes, StorageError>> = Vec::with_capacity(ranges.len());
        for r in ranges {
            let asked = match r {
                ByteRange::FromStart(0, None) => None,
                ByteRange::FromStart(first, Some(len)) => Some((first, len)),
                ByteRange::FromStart(_, None) | ByteRange::Suffix(_) => {
                    let n = match size {
                        Some(n) => n,
                        None => match self.root.size(&k)? {
                            Some(n) => *size.insert(n),
                            None => return Ok(None),
                        },
                    };
                    Some((r.start(n), r.length(n)))
                }
            };
            match self.root.get(&k, asked, MAX_VALUE_BYTES)? {
                Some(b) => out.push(Ok(Bytes::from(b))),
                None => return Ok(None),
            }
        }
        Ok(Some(Box::new(out.into_iter())))
    }

    fn size_key(&self, key: &StoreKey) -> Result<Option<u64>, StorageError> {
        Ok(self.root.size(&self.key(key))?)
    }

    fn supports_get_partial(&self) -> bool {
        true
    }
}
