//! The web viewer and the transfer-function editor, built into the binary: every file of the
//! repository's `web/` folder is embedded at compile time and served at `/` (`index.html` for
//! a folder), so `voltile serve` shows the viewer from any working directory and after
//! `cargo install`. `--web-dir DIR` serves a folder from disk instead, for live editing.

use axum::http::{HeaderValue, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use include_dir::{Dir, include_dir};

static WEB: Dir<'static> = include_dir!("$CARGO_MANIFEST_DIR/../../web");

/// The embedded file at `path` (a folder gives its `index.html`).
fn file(path: &str) -> Option<&'static include_dir::File<'static>> {
    let path = path.trim_matches('/');
    if path.is_empty() {
        return WEB.get_file("index.html");
    }
    WEB.get_file(path).or_else(|| {
        WEB.get_dir(path)
            .and_then(|d| d.get_file(d.path().join("index.html")))
    })
}

/// Serves one embedded asset (GET/HEAD fallback of the router).
pub async fn embedded(uri: Uri) -> Response {
    match file(uri.path()) {
        Some(f) => {
            let mime = mime_guess::from_path(f.path()).first_or_octet_stream();
            let mut r = f.contents().into_response();
            let h = r.headers_mut();
            if let Ok(v) = HeaderValue::from_str(mime.as_ref()) {
                h.insert(header::CONTENT_TYPE, v);
            }
            // The viewer is small and changes with the binary: revalidate every time.
            h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
            r
        }
        None => (
            StatusCode::NOT_FOUND,
            axum::Json(serde_json::json!({
                "error": format!("GET {}: no such file in the web viewer", uri.path())
            })),
        )
            .into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_viewer_and_the_editor_are_embedded() {
        for p in ["/", "/index.html", "/viewer.js", "/tf.html", "/style.css"] {
            assert!(file(p).is_some(), "{p}");
        }
        assert!(file("/nope.js").is_none());
        assert!(file("/../Cargo.toml").is_none());
    }
}
