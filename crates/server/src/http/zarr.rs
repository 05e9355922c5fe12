//! `GET /zarr/<name>.ome.zarr/<key>`: every dataset, read-only, as the plain Zarr v3 /
//! OME-Zarr (NGFF 0.5) store it is on disk, so that zarr-python (fsspec's HTTP filesystem),
//! napari and Neuroglancer open a dataset straight from a Voltile server.
//!
//! - `GET /zarr/` is the index: `{"datasets": [names]}` (what `--store http://…/zarr/` lists).
//! - A key is a path of the dataset's store: `zarr.json` (the group: multiscales and the
//!   `voltile` attribute), `<level>/zarr.json`, `<level>/c/<z>/<y>/<x>` (chunks or shards).
//!   A key that names no file is a 404, which Zarr readers take as a chunk of fill values.
//! - Only published datasets are served: the catalog's `<name>.ome.zarr` directories. A
//!   component that is empty, `.` or `..` or holds a backslash is a 400, and a hidden one (a
//!   leading `.`, such as Zarr v2's `.zgroup` that readers probe) a 404 without a look at the
//!   disk, so nothing outside the dataset (nor an import in progress) can be named.
//! - Single byte ranges (`Range: bytes=a-b`, `a-`, `-n`) are answered with 206 and
//!   `Content-Range`; a range past the end with 416 and `Content-Range: bytes */<size>`;
//!   several ranges with the whole file (RFC 9110 lets a server ignore `Range`).
//! - The `ETag` names the file's size, modification time and inode: a dataset replaced by a new
//!   import (a new directory tree) gets new tags. `If-None-Match` gives 304; `If-Range` with
//!   another tag gives the whole file. `Cache-Control: no-cache` makes clients revalidate.
//! - Bodies stream from the file in 64 KiB pieces, so a large shard costs no more memory than a
//!   small chunk. Nothing is compressed on the way (chunks are compressed already, and ranges
//!   address the stored bytes).
//! - The request guards apply as to the API ([`super::guard`]): with an access token a client
//!   sends `Authorization: Bearer <token>` (fsspec: `storage_options={"headers": ...}`), the
//!   page's cookie, or `?token=`. An `--allow-origin` page (Neuroglancer's, say) gets the CORS
//!   headers it needs to read the store; other origins get none.

use crate::app::AppState;
use crate::error::ServerError;
use crate::http::guard::Guard;
use axum::body::Body;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use std::path::PathBuf;
use tokio::io::{AsyncReadExt, AsyncSeekExt};
use voltile_store::DATASET_SUFFIX;

/// Bytes read from the file per piece of a streamed body.
const PIECE: usize = 64 << 10;

/// `GET /zarr/`: the names of the datasets, `{"datasets": [...]}` (on the light pool: no
/// metadata is read).
pub async fn index(app: AppState) -> Result<axum::Json<serde_json::Value>, ServerError> {
    let store = app.store.clone();
    let names = app
        .light
        .run("GET /zarr/", move || store.names())
        .await?
        .map_err(|e| ServerError::from_store("GET /zarr/", e))?;
    Ok(axum::Json(serde_json::json!({ "datasets": names })))
}

/// `GET` / `HEAD /zarr/{*path}`.
pub async fn get_key(
    app: AppState,
    guard: Guard,
    Path(path): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ServerError> {
    let what = format!("GET /zarr/{path}");
    let file = resolve(&app, &path).map_err(|e| match e {
        Resolve::Bad(m) => ServerError::BadRequest(format!("{what}: {m}")),
        Resolve::Missing(m) => ServerError::NotFound(format!("{what}: {m}")),
    })?;
    let opened = tokio::fs::File::open(&file).await;
    let mut f = match opened {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ServerError::NotFound(format!("{what}: no such key")));
        }
        Err(e) => return Err(ServerError::Internal(format!("{what}: {e}"))),
    };
    let meta = f
        .metadata()
        .await
        .map_err(|e| ServerError::Internal(format!("{what}: {e}")))?;
    if !meta.is_file() {
        // A directory (a level, `c/`): Zarr v3 has no key there.
        return Err(ServerError::NotFound(format!(
            "{what}: no such key (a directory of the store, not a file)"
        )));
    }
    let size = meta.len();
    let etag = entity_tag(&meta);
    let mut base = HeaderMap::new();
    base.insert(header::ETAG, etag.clone());
    base.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    base.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    let json = file.file_name().is_some_and(|n| n == "zarr.json");
    base.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(if json {
            "application/json"
        } else {
            "application/octet-stream"
        }),
    );
    if let Some(origin) = headers
        .get(header::ORIGIN)
        .filter(|o| o.to_str().is_ok_and(|o| guard.allows_origin(o)))
    {
        base.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, origin.clone());
        base.insert(
            header::ACCESS_CONTROL_EXPOSE_HEADERS,
            HeaderValue::from_static("Content-Range, Content-Length, ETag, Accept-Ranges"),
        );
        base.insert(header::VARY, HeaderValue::from_static("Origin"));
    }

    if headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| tag_matches(v, &etag))
    {
        return Ok((StatusCode::NOT_MODIFIED, base).into_response());
    }
    let range_applies = match headers.get(header::IF_RANGE).and_then(|v| v.to_str().ok()) {
        Some(v) => etag.to_str().is_ok_and(|t| v.trim() == t),
        None => true,
    };
    let range = headers
        .get(header::RANGE)
        .and_then(|v| v.to_str().ok())
        .filter(|_| range_applies)
        .map(|v| parse_range(v, size));
    let (status, start, len) = match range {
        None | Some(RangeAsk::Ignore) => (StatusCode::OK, 0, size),
        Some(RangeAsk::Unsatisfiable) => {
            base.insert(
                header::CONTENT_RANGE,
                header_value(&format!("bytes */{size}")),
            );
            let msg = format!("{what}: the range is outside the key's {size} bytes");
            let body = serde_json::json!({ "error": msg }).to_string();
            base.insert(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/json"),
            );
            return Ok((StatusCode::RANGE_NOT_SATISFIABLE, base, body).into_response());
        }
        Some(RangeAsk::Bytes { first, last }) => {
            base.insert(
                header::CONTENT_RANGE,
                header_value(&format!("bytes {first}-{last}/{size}")),
            );
            (StatusCode::PARTIAL_CONTENT, first, last - first + 1)
        }
    };
    base.insert(header::CONTENT_LENGTH, header_value(&len.to_string()));
    if start > 0 {
        f.seek(std::io::SeekFrom::Start(start))
            .await
            .map_err(|e| ServerError::Internal(format!("{what}: {e}")))?;
    }
    let body = Body::from_stream(futures_util::stream::unfold(
        (f, len),
        |(mut f, left)| async move {
            if left == 0 {
                return None;
            }
            let want = usize::try_from(left).map_or(PIECE, |l| l.min(PIECE));
            let mut buf = vec![0u8; want];
            match f.read(&mut buf).await {
                // The file shrank under us (it cannot in a published dataset): end the body
                // short, which the client sees as a truncated response.
                Ok(0) => None,
                Ok(n) => {
                    buf.truncate(n);
                    Some((Ok::<_, std::io::Error>(buf), (f, left - n as u64)))
                }
                Err(e) => Some((Err(e), (f, 0))),
            }
        },
    ));
    Ok((status, base, body).into_response())
}

/// Why a key path names no file.
enum Resolve {
    /// A malformed path (400).
    Bad(String),
    /// A dataset that does not exist (404).
    Missing(String),
}

/// The file of `<name>.ome.zarr/<key>`, checked component by component.
fn resolve(app: &AppState, path: &str) -> Result<PathBuf, Resolve> {
    let (dir, key) = path.split_once('/').unwrap_or((path, ""));
    let Some(name) = dir.strip_suffix(DATASET_SUFFIX) else {
        return Err(Resolve::Bad(format!(
            "a store path is '<name>{DATASET_SUFFIX}/<key>', e.g. '<name>{DATASET_SUFFIX}/zarr.json'"
        )));
    };
    let root = app
        .store
        .dataset_path(name)
        .map_err(|e| Resolve::Bad(e.to_string()))?;
    if !root.is_dir() {
        return Err(Resolve::Missing(format!("no dataset named '{name}'")));
    }
    if key.is_empty() {
        return Err(Resolve::Missing(
            "the store's root is a directory: its group metadata is the key 'zarr.json'".into(),
        ));
    }
    let mut file = root;
    for part in key.split('/') {
        if part.is_empty() || part == "." || part == ".." || part.contains('\\') {
            return Err(Resolve::Bad(format!(
                "'{part}' is not a key component (empty, '.', '..' or with '\\')"
            )));
        }
        if part.starts_with('.') {
            // Zarr v2's `.zgroup` / `.zattrs` / `.zarray`, which readers probe: a Voltile store
            // has no hidden keys, and none is looked up on disk.
            return Err(Resolve::Missing("no such key".into()));
        }
        file.push(part);
    }
    Ok(file)
}

/// What a `Range` header asks of a file of `size` bytes.
#[derive(Debug, PartialEq, Eq)]
enum RangeAsk {
    /// Bytes `first..=last`, within the file.
    Bytes { first: u64, last: u64 },
    /// A byte range that starts at or past the end (416).
    Unsatisfiable,
    /// Not one byte range we answer (several ranges, another unit, a malformed value): the
    /// whole file.
    Ignore,
}

/// RFC 9110 §14.1.2 for one range: `bytes=a-b`, `bytes=a-`, `bytes=-n`.
fn parse_range(value: &str, size: u64) -> RangeAsk {
    let Some(spec) = value.trim().strip_prefix("bytes=") else {
        return RangeAsk::Ignore;
    };
    if spec.contains(',') {
        return RangeAsk::Ignore;
    }
    let Some((a, b)) = spec.trim().split_once('-') else {
        return RangeAsk::Ignore;
    };
    let (a, b) = (a.trim(), b.trim());
    let num = |s: &str| -> Option<u64> {
        (!s.is_empty() && s.bytes().all(|c| c.is_ascii_digit()))
            .then(|| s.parse().ok())
            .flatten()
    };
    match (a.is_empty(), num(a), num(b)) {
        // A suffix: the last n bytes.
        (true, _, Some(n)) => {
            if n == 0 || size == 0 {
                RangeAsk::Unsatisfiable
            } else {
                RangeAsk::Bytes {
                    first: size.saturating_sub(n),
                    last: size - 1,
                }
            }
        }
        (false, Some(first), last) if b.is_empty() || last.is_some() => {
            if first >= size {
                return RangeAsk::Unsatisfiable;
            }
            match last {
                Some(l) if l < first => RangeAsk::Ignore,
                Some(l) => RangeAsk::Bytes {
                    first,
                    last: l.min(size - 1),
                },
                None => RangeAsk::Bytes {
                    first,
                    last: size - 1,
                },
            }
        }
        _ => RangeAsk::Ignore,
    }
}

/// A strong tag from the file's size, modification time and inode.
fn entity_tag(meta: &std::fs::Metadata) -> HeaderValue {
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    #[cfg(unix)]
    let ino = std::os::unix::fs::MetadataExt::ino(meta);
    #[cfg(not(unix))]
    let ino = 0u64;
    header_value(&format!("\"{:x}-{mtime:x}-{ino:x}\"", meta.len()))
}

/// Whether an `If-None-Match` list names `etag` (or is `*`); weak tags compare weakly.
fn tag_matches(list: &str, etag: &HeaderValue) -> bool {
    let Ok(tag) = etag.to_str() else {
        return false;
    };
    list.split(',')
        .map(str::trim)
        .any(|t| t == "*" || t.strip_prefix("W/").unwrap_or(t) == tag)
}

fn header_value(s: &str) -> HeaderValue {
    // Only ASCII digits, letters, quotes, '-', '/', '*' and spaces are formatted here.
    HeaderValue::from_str(s).unwrap_or_else(|_| HeaderValue::from_static(""))
}

#[cfg(test)]
mod tests {
    use super::{RangeAsk, parse_range};

    #[test]
    fn byte_ranges_follow_rfc_9110() {
        let b = |first, last| RangeAsk::Bytes { first, last };
        assert_eq!(parse_range("bytes=0-9", 100), b(0, 9));
        assert_eq!(parse_range("bytes=90-", 100), b(90, 99));
        assert_eq!(parse_range("bytes=90-1000", 100), b(90, 99));
        assert_eq!(parse_range("bytes=-10", 100), b(90, 99));
        assert_eq!(parse_range("bytes=-1000", 100), b(0, 99));
        assert_eq!(parse_range("bytes=100-", 100), RangeAsk::Unsatisfiable);
        assert_eq!(parse_range("bytes=-0", 100), RangeAsk::Unsatisfiable);
        assert_eq!(parse_range("bytes=0-0", 0), RangeAsk::Unsatisfiable);
        assert_eq!(parse_range("bytes=5-2", 100), RangeAsk::Ignore);
        assert_eq!(parse_range("bytes=0-1,5-6", 100), RangeAsk::Ignore);
        assert_eq!(parse_range("items=0-1", 100), RangeAsk::Ignore);
        assert_eq!(parse_range("bytes=x-1", 100), RangeAsk::Ignore);
        assert_eq!(parse_range("bytes=+1-2", 100), RangeAsk::Ignore);
        assert_eq!(parse_range("bytes=-", 100), RangeAsk::Ignore);
    }
}
