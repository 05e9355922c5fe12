//! `voltile serve` started from a folder that is not the repository shows the web viewer (the
//! assets are built into the binary), and `--web-dir` serves a folder instead. Uses the real
//! binary and raw HTTP over loopback.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A `voltile serve` child on a free loopback port, killed on drop.
struct Served {
    child: Child,
    addr: String,
    _store: tempfile::TempDir,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(cwd: &std::path::Path, extra: &[&str]) -> Served {
    let store = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_voltile"))
        .current_dir(cwd)
        .args(["serve", "--bind", "127.0.0.1:0", "--no-demo", "--store"])
        .arg(store.path())
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The server prints "Open http://127.0.0.1:PORT/".
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let deadline = Instant::now() + Duration::from_secs(60);
    let addr = loop {
        assert!(
            Instant::now() < deadline,
            "the server never said where it listens"
        );
        let line = lines.next().unwrap().unwrap();
        if let Some(url) = line.strip_prefix("Open http://") {
            break url.trim_end_matches('/').to_string();
        }
    };
    Served {
        child,
        addr,
        _store: store,
    }
}

/// Status line, headers (lower-cased) and body of `GET path`.
fn get(addr: &str, path: &str) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let split = all.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&all[..split]).to_ascii_lowercase();
    let status = head[9..12].parse().unwrap();
    (status, head, all[split + 4..].to_vec())
}

#[test]
fn the_built_in_viewer_is_served_from_any_folder() {
    let elsewhere = tempfile::tempdir().unwrap();
    let s = serve(elsewhere.path(), &[]);
    let (status, head, body) = get(&s.addr, "/");
    assert_eq!(status, 200, "{head}");
    assert!(head.contains("content-type: text/html"), "{head}");
    let page = String::from_utf8_lossy(&body);
    // The very page of the repository's web/ folder, and the files it loads.
    let want = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../web/index.html"),
    )
    .unwrap();
    assert_eq!(page, want);
    for asset in ["/viewer.js", "/style.css", "/tf.html"] {
        let (status, head, body) = get(&s.addr, asset);
        assert_eq!(status, 200, "{asset}: {head}");
        assert!(!body.is_empty(), "{asset}");
    }
    let (_, head, _) = get(&s.addr, "/viewer.js");
    assert!(head.contains("javascript"), "{head}");
    assert_eq!(get(&s.addr, "/nope.js").0, 404);
    assert_eq!(get(&s.addr, "/api/status").0, 200);
}

#[test]
fn web_dir_serves_a_folder_instead() {
    let web = tempfile::tempdir().unwrap();
    std::fs::write(web.path().join("index.html"), "<!doctype html><p>mine").unwrap();
    let s = serve(web.path(), &["--web-dir", web.path().to_str().unwrap()]);
    let (status, _, body) = get(&s.addr, "/");
    assert_eq!(status, 200);
    assert_eq!(body, b"<!doctype html><p>mine");
    // A folder that does not exist is refused at start.
    let out = Command::new(env!("CARGO_BIN_EXE_voltile"))
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--no-demo",
            "--web-dir",
            "/nonexistent-web",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--web-dir"));
}
