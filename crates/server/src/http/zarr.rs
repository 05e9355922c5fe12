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
//! - Files are sent by [`send_file`]: single byte ranges (`Range: bytes=a-b`, `a-`, `-n`) are
//!   answered with 206 and `Content-Range`; a range past the end with 416 and
//!   `Content-Range: bytes */<size>`; several ranges with the whole file (RFC 9110 lets a
//!   server ignore `Range`).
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
use crate::http::files::send_file;
use crate::http::guard::Guard;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::Response;
use std::path::PathBuf;
use voltile_store::DATASET_SUFFIX;

/// `GET /zarr/`: the names of the datasets, `{"datasets": [...]}` (on the light pool: no
/// metadata is read).
pub async fn index(app: AppState) -> Result<axum::Json<serde_json::Value>, ServerError> {
    not_reexported(&app, "GET /zarr/")?;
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
    not_reexported(&app, &what)?;
    let file = resolve(&app, &path).map_err(|e| match e {
        Resolve::Bad(m) => ServerError::BadRequest(format!("{what}: {m}")),
        Resolve::Missing(m) => ServerError::NotFound(format!("{what}: {m}")),
    })?;
    let mut base = HeaderMap::new();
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
    send_file(&what, &file, &headers, base, "no such key").await
}

/// A server whose datasets come from a remote store does not pass that store on: its readers
/// are sent to it.
fn not_reexported(app: &AppState, what: &str) -> Result<(), ServerError> {
    match app.store.url() {
        Some(url) => Err(ServerError::NotFound(format!(
            "{what}: this server reads its datasets from {url}; read them there"
        ))),
        None => Ok(()),
    }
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
