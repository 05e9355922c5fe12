//! Files sent as they are on disk ([`send_file`]): the `/zarr/` export's keys and a movie
//! job's MP4. Bodies stream in 64 KiB pieces; single byte ranges (206, or 416 past the end),
//! strong `ETag`s (size, modification time, inode) with `If-None-Match` (304) and `If-Range`,
//! and `Cache-Control: no-cache`.

use super::views::header_value;
use crate::error::ServerError;
use axum::body::Body;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use std::path::Path;
use tokio::io::{AsyncReadExt, AsyncSeekExt};

/// Bytes read from the file per piece of a streamed body.
const PIECE: usize = 64 << 10;

/// Answers a `GET` / `HEAD` of `file` (`what` names the request in errors, `missing` says what a
/// file that is not there is: "no such key"), with the caller's `base` headers (its
/// `Content-Type`, CORS) and `headers`' conditions and range.
pub(crate) async fn send_file(
    what: &str,
    file: &Path,
    headers: &HeaderMap,
    mut base: HeaderMap,
    missing: &str,
) -> Result<Response, ServerError> {
    let opened = tokio::fs::File::open(&file).await;
    let mut f = match opened {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ServerError::NotFound(format!("{what}: {missing}")));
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
            "{what}: {missing} (a directory, not a file)"
        )));
    }
    let size = meta.len();
    let etag = entity_tag(&meta);
    base.insert(header::ETAG, etag.clone());
    base.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    base.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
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
            let msg = format!("{what}: the range is outside the file's {size} bytes");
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
    // Fused: a layer that polls once more after the end gets `None` again, not a panic.
    let body = Body::from_stream(futures_util::StreamExt::fuse(futures_util::stream::unfold(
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
    )));
    Ok((status, base, body).into_response())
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
