//! Issue 15 in headless Chromium: a page of another origin (another local port, or a `file://`
//! page) cannot write through the API or read a scene over the WebSocket, while the viewer's own
//! page works; and a token-protected server (`--bind 0.0.0.0:PORT --token T`) serves the viewer
//! to a browser that opened `/?token=T` once (the cookie exchange), and nothing to one that did
//! not. Each attack is first run against a server that allows the attacking origin
//! (`--allow-origin`), whose WebSocket opens: the browser does send it, the refusal is the
//! server's.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{Browser, browser, fill_store, http_async, js, settled_frame, test_limits, wait_js};
use serde_json::{Value, json};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener};
use std::path::Path;
use voltile_server::{Demo, Server, ServerConfig};

/// The attack: a write through `POST /api/jobs` sent as `text/plain` (a request the browser
/// sends to any origin without asking first), and a WebSocket to the scene. The target and the
/// scene come from the page's query; the outcome lands in `window.attack`.
const ATTACK: &str = r#"<!doctype html><html><body><script>
const q = new URLSearchParams(location.search);
const target = q.get("target"), scene = q.get("scene");
window.attack = {post: null, wsOpen: false, wsMessages: 0, wsClosed: false};
fetch("http://" + target + "/api/jobs", {
  method: "POST",
  headers: {"Content-Type": "text/plain"},
  body: JSON.stringify({op: "crop", source: "blobs", output: "evil", overwrite: true}),
}).then(r => { window.attack.post = "status " + r.status; },
        e => { window.attack.post = "rejected " + e; });
const ws = new WebSocket("ws://" + target + "/ws/scene/" + scene);
ws.onopen = () => { window.attack.wsOpen = true; };
ws.onmessage = () => { window.attack.wsMessages++; ws.close(); };
ws.onclose = () => { window.attack.wsClosed = true; };
</script></body></html>"#;

/// A tiny HTTP server on another port that answers every request with `html`: the origin of
/// the attacking page.
fn foreign_site(html: &'static str) -> SocketAddr {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    std::thread::spawn(move || {
        for s in l.incoming() {
            let Ok(mut s) = s else { continue };
            let mut head = Vec::new();
            let mut b = [0u8; 1024];
            while !head.windows(4).any(|w| w == b"\r\n\r\n") && head.len() < 64 << 10 {
                match s.read(&mut b) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => head.extend_from_slice(&b[..n]),
                }
            }
            let _ = s.write_all(
                format!(
                    "HTTP/1.1 200 OK\r\nContent-Type: text/html\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{html}",
                    html.len()
                )
                .as_bytes(),
            );
        }
    });
    addr
}

/// Starts a server over `root` serving web/, after `adjust`; returns the address to open.
async fn start(root: &Path, adjust: impl FnOnce(&mut ServerConfig)) -> SocketAddr {
    let mut cfg = ServerConfig::new("127.0.0.1:0".parse().unwrap(), root);
    cfg.demo = Demo::Off;
    cfg.web_root = Some(common::workspace_root().join("web"));
    cfg.limits = test_limits();
    adjust(&mut cfg);
    let server = Server::bind(cfg).await.unwrap();
    let mut addr = server.local_addr();
    if addr.ip().is_unspecified() {
        addr.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
    }
    tokio::spawn(server.run());
    addr
}

async fn new_scene(addr: SocketAddr, query: &str) -> String {
    let r = http_async(
        addr,
        "POST",
        &format!("/api/scenes{query}"),
        Some(r#"{"dataset": "blobs"}"#),
    )
    .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    r.json()["id"].as_str().unwrap().to_string()
}

async fn jobs(addr: SocketAddr, query: &str) -> usize {
    let r = http_async(addr, "GET", &format!("/api/jobs{query}"), None).await;
    assert_eq!(r.status, 200);
    r.json().as_array().unwrap().len()
}

/// Opens the attack page at `page` against `target` and waits until its write has been
/// answered and its WebSocket has closed; returns `window.attack`.
async fn run_attack(br: &Browser, page: &str, target: SocketAddr, scene: &str) -> Value {
    br.c.goto(&format!("{page}?target={target}&scene={scene}"))
        .await
        .unwrap();
    wait_js(
        &br.c,
        "the attack page's write and WebSocket",
        "return window.attack || null;",
        |v| !v["post"].is_null() && v["wsClosed"] == json!(true),
    )
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pages_of_other_origins_cannot_write_or_read_scenes() {
    let _serial = common::serial().await;
    let site = foreign_site(ATTACK);
    let site_origin = format!("http://{site}");
    let dir = tempfile::tempdir().unwrap();
    let file_page = dir.path().join("attack.html");
    std::fs::write(&file_page, ATTACK).unwrap();
    let file_url = format!("file://{}", file_page.display());

    // The control: a server that allows both attacking origins.
    let open_root = tempfile::tempdir().unwrap();
    fill_store(open_root.path(), false);
    let open = start(open_root.path(), |c| {
        c.allow_origins = vec![site_origin.clone(), "null".into()];
    })
    .await;
    // The server under test: default rules.
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let guarded = start(root.path(), |_| {}).await;

    let Some(br) = browser(800, 600, false).await else {
        return;
    };
    for page in [format!("{site_origin}/attack.html"), file_url] {
        // (Its text/plain write is refused all the same, as 415: that guard does not depend
        // on the origin.)
        let scene = new_scene(open, "").await;
        let a = run_attack(&br, &page, open, &scene).await;
        assert_eq!(jobs(open, "").await, 0, "{page}: {a}");
        assert_eq!(a["wsOpen"], json!(true), "{page}: control WebSocket: {a}");
        assert!(a["wsMessages"].as_u64().unwrap() >= 1, "{page}: {a}");

        let scene = new_scene(guarded, "").await;
        let a = run_attack(&br, &page, guarded, &scene).await;
        assert_eq!(
            jobs(guarded, "").await,
            0,
            "{page}: a page of another origin wrote through the API: {a}"
        );
        assert_eq!(
            a["wsOpen"],
            json!(false),
            "{page}: a page of another origin opened the scene's WebSocket: {a}"
        );
        assert_eq!(a["wsMessages"], json!(0), "{page}: {a}");
    }

    // The viewer's own page (same origin) still creates its scene, streams and draws frames.
    br.c.goto(&format!("http://{guarded}/?dataset=blobs"))
        .await
        .unwrap();
    let f = settled_frame(&br.c, 0).await;
    assert_eq!(f["refined"], json!(true));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_loads_on_a_token_protected_server() {
    let _serial = common::serial().await;
    let token = "0123456789abcdef0123456789abcdef";
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start(root.path(), |c| {
        c.bind = "0.0.0.0:0".parse().unwrap();
        c.token = Some(token.into());
    })
    .await;
    let base = format!("http://{addr}");

    {
        let Some(br) = browser(1000, 700, false).await else {
            return;
        };
        let c = &br.c;
        // The printed URL: the page, its scripts and styles, its API calls and its WebSocket
        // all pass on the cookie the first response set.
        c.goto(&format!("{base}/?token={token}&dataset=blobs"))
            .await
            .unwrap();
        let f = settled_frame(c, 0).await;
        assert_eq!(f["refined"], json!(true));
        let url = c.current_url().await.unwrap();
        assert!(
            !url.as_str().contains(token),
            "the token stayed in the address bar: {url}"
        );
        let styled = js(
            c,
            "return [...document.styleSheets].some(s => s.href && s.href.endsWith('style.css') && s.cssRules.length > 0);",
        )
        .await;
        assert_eq!(styled, json!(true), "style.css did not load");
        // HttpOnly: the page's scripts cannot read the token.
        let cookie = js(c, "return document.cookie;").await;
        assert!(!cookie.as_str().unwrap_or("").contains(token), "{cookie}");

        // Cookies do not tell ports apart: a page on another local port sends this one too,
        // and only the Origin check stops it.
        let site = foreign_site(ATTACK);
        let q = format!("?token={token}");
        let scene = new_scene(addr, &q).await;
        let a = run_attack(&br, &format!("http://{site}/"), addr, &scene).await;
        assert_eq!(jobs(addr, &q).await, 0, "{a}");
        assert_eq!(a["wsOpen"], json!(false), "{a}");
    }

    // A fresh profile without the token gets nothing.
    let Some(br) = browser(1000, 700, false).await else {
        return;
    };
    let c = &br.c;
    c.goto(&format!("{base}/?dataset=blobs")).await.unwrap();
    let text = js(c, "return document.body ? document.body.innerText : '';").await;
    assert!(
        text.as_str()
            .unwrap_or("")
            .contains("requires its access token"),
        "the page without a token was not refused: {text}"
    );
    let viewer = js(c, "return typeof window.voltile;").await;
    assert_eq!(viewer, json!("undefined"));
}
