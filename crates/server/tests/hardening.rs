//! Regression tests of issue 15's request guards and listener, over raw sockets: JSON bodies
//! must be declared JSON, cross-origin writes and WebSocket upgrades are refused, unknown `Host`
//! names are refused on loopback (DNS rebinding), the token can live in a cookie, the Bearer
//! scheme is case-insensitive, and slow or stalled clients are disconnected instead of holding
//! the server.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::*;
use serde_json::json;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use voltile_core::{Dims, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_server::Limits;
use voltile_store::{ImportOptions, NoProgress, Store};

const SCENE: &[u8] = br#"{"dataset": "blobs"}"#;

async fn scene_count(addr: SocketAddr) -> usize {
    get(addr, "/api/scenes")
        .await
        .json()
        .as_array()
        .unwrap()
        .len()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_bodies_need_a_json_content_type() {
    let s = start().await;
    let a = s.addr;
    // text/plain is what a page of any origin may send without asking the server first.
    for ct in [
        "text/plain",
        "text/plain;charset=UTF-8",
        "application/x-www-form-urlencoded",
    ] {
        let r = request(a, "POST", "/api/scenes", &[("Content-Type", ct)], SCENE).await;
        assert_eq!(r.status, 415, "{ct}: {}", String::from_utf8_lossy(&r.body));
        let e = r.error();
        assert!(e.contains("POST /api/scenes"), "{e}");
        assert!(e.contains("Content-Type: application/json"), "{e}");
        assert!(e.contains(ct), "{e}");
    }
    let job = json!({"op": "crop", "source": "blobs", "output": "evil", "overwrite": true});
    let r = request(
        a,
        "POST",
        "/api/jobs",
        &[("Content-Type", "text/plain")],
        job.to_string().as_bytes(),
    )
    .await;
    assert_eq!(r.status, 415);
    let r = request(
        a,
        "PUT",
        "/api/tf/x",
        &[("Content-Type", "text/plain")],
        b"{}",
    )
    .await;
    assert_eq!(r.status, 415);
    // No Content-Type at all (the shared helper adds one, so this request is written out).
    let r = raw_request(
        a,
        format!(
            "POST /api/scenes HTTP/1.1\r\nHost: {a}\r\nConnection: close\r\nContent-Length: {}\r\n\r\n",
            SCENE.len()
        )
        .into_bytes()
        .into_iter()
        .chain(SCENE.iter().copied())
        .collect::<Vec<u8>>()
        .as_slice(),
    )
    .await;
    assert_eq!(r.status, 415);
    assert!(r.error().contains("no Content-Type"), "{}", r.error());
    // Nothing was created by the refused requests.
    assert_eq!(scene_count(a).await, 0);
    assert_eq!(get(a, "/api/jobs").await.json(), json!([]));
    // JSON with parameters, in any case, is accepted.
    for ct in ["application/json; charset=utf-8", "Application/JSON"] {
        let r = request(a, "POST", "/api/scenes", &[("Content-Type", ct)], SCENE).await;
        assert_eq!(r.status, 201, "{ct}: {}", String::from_utf8_lossy(&r.body));
    }
    assert_eq!(scene_count(a).await, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cross_origin_writes_are_refused() {
    let s = start().await;
    let a = s.addr;
    let other = format!("http://127.0.0.1:{}", a.port() + 1);
    let r = request(a, "POST", "/api/scenes", &[("Origin", &other)], SCENE).await;
    assert_eq!(r.status, 403, "{}", String::from_utf8_lossy(&r.body));
    let e = r.error();
    assert!(e.contains("POST /api/scenes"), "{e}");
    assert!(e.contains(&format!("--allow-origin {other}")), "{e}");
    // A file:// page.
    let r = request(a, "POST", "/api/scenes", &[("Origin", "null")], SCENE).await;
    assert_eq!(r.status, 403);
    assert!(r.error().contains("Origin: null"), "{}", r.error());
    // DNS rebinding names are refused by the Host check before the Origin one; an origin of
    // another name with this server's own Host is just another origin.
    let r = request(
        a,
        "DELETE",
        "/api/datasets/blobs",
        &[("Origin", "http://evil.example")],
        b"",
    )
    .await;
    assert_eq!(r.status, 403);
    assert_eq!(get(a, "/api/datasets/blobs").await.status, 200);
    assert_eq!(scene_count(a).await, 0);
    // The server's own pages, and clients that send no Origin (curl, scripts), may.
    let own = format!("http://{a}");
    let r = request(a, "POST", "/api/scenes", &[("Origin", &own)], SCENE).await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let r = request(a, "POST", "/api/scenes", &[], SCENE).await;
    assert_eq!(r.status, 201);
    // Reads are the browser's business (CORS): a foreign Origin on a GET is answered.
    let r = request(a, "GET", "/api/status", &[("Origin", &other)], b"").await;
    assert_eq!(r.status, 200);

    // --allow-origin admits that origin.
    let s2 = start_config(true, |c| c.allow_origins = vec![format!("{other}/")]).await;
    let r = request(s2.addr, "POST", "/api/scenes", &[("Origin", &other)], SCENE).await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let r = request(
        s2.addr,
        "POST",
        "/api/scenes",
        &[("Origin", "http://127.0.0.1:1")],
        SCENE,
    )
    .await;
    assert_eq!(r.status, 403);
}

/// A WebSocket handshake to scene `id` with `extra` headers: the HTTP status of a refusal, or
/// 101 and the socket.
async fn ws_handshake(addr: SocketAddr, id: &str, extra: &[(&str, &str)]) -> (u16, Option<Ws>) {
    let mut req = format!("ws://{addr}/ws/scene/{id}")
        .into_client_request()
        .unwrap();
    for (k, v) in extra {
        let name =
            tokio_tungstenite::tungstenite::http::HeaderName::from_bytes(k.as_bytes()).unwrap();
        req.headers_mut().insert(name, header_value(v));
    }
    match tokio::time::timeout(TIMEOUT, tokio_tungstenite::connect_async(req))
        .await
        .expect("handshake in time")
    {
        Ok((ws, resp)) => (resp.status().as_u16(), Some(ws)),
        Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => (resp.status().as_u16(), None),
        Err(e) => panic!("handshake failed: {e}"),
    }
}

fn header_value(v: &str) -> tokio_tungstenite::tungstenite::http::HeaderValue {
    tokio_tungstenite::tungstenite::http::HeaderValue::from_str(v).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_upgrade_checks_the_origin() {
    let s = start().await;
    let a = s.addr;
    let id = new_scene(a, "blobs").await;
    let other = format!("http://127.0.0.1:{}", a.port() + 1);
    let (status, ws) = ws_handshake(a, &id, &[("Origin", &other)]).await;
    assert_eq!(status, 403, "a page of another origin read the scene");
    assert!(ws.is_none());
    let (status, _) = ws_handshake(a, &id, &[("Origin", "null")]).await;
    assert_eq!(status, 403);
    let own = format!("http://{a}");
    let (status, ws) = ws_handshake(a, &id, &[("Origin", &own)]).await;
    assert_eq!(status, 101);
    let mut ws = ws.unwrap();
    let w = ws_until(&mut ws, "welcome").await;
    assert_eq!(w["scene"], json!(id), "{w}");
}

/// `GET path` with the given `Host` header line (none when `None`).
async fn get_with_host(addr: SocketAddr, path: &str, host: Option<&str>) -> Resp {
    let host = host.map_or(String::new(), |h| format!("Host: {h}\r\n"));
    raw_request(
        addr,
        format!("GET {path} HTTP/1.1\r\n{host}Connection: close\r\n\r\n").as_bytes(),
    )
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_host_names_are_refused_on_loopback() {
    let s = start().await;
    let a = s.addr;
    let port = a.port();
    let evil = format!("evil.example:{port}");
    let r = get_with_host(a, "/api/status", Some(&evil)).await;
    assert_eq!(r.status, 403, "{}", String::from_utf8_lossy(&r.body));
    let e = r.error();
    assert!(e.contains("GET /api/status"), "{e}");
    assert!(e.contains(&format!("--allow-host {evil}")), "{e}");
    // The WebSocket and static files too.
    assert_eq!(
        get_with_host(a, "/ws/scene/x", Some(&evil)).await.status,
        403
    );
    assert_eq!(get_with_host(a, "/", Some(&evil)).await.status, 403);
    // A request without Host (HTTP/1.0 style) names nothing.
    let r = raw_request(a, b"GET /api/status HTTP/1.0\r\n\r\n").await;
    assert_eq!(r.status, 403);
    for ok in [
        format!("localhost:{port}"),
        format!("LOCALHOST:{port}"),
        format!("127.0.0.1:{port}"),
        format!("[::1]:{port}"),
    ] {
        let r = get_with_host(a, "/api/status", Some(&ok)).await;
        assert_eq!(r.status, 200, "{ok}: {}", String::from_utf8_lossy(&r.body));
    }
    // Another port of localhost is another server.
    let r = get_with_host(a, "/api/status", Some(&format!("localhost:{}", port + 1))).await;
    assert_eq!(r.status, 403);

    // --allow-host admits a name, with or without the port.
    let s2 = start_config(false, |c| c.allow_hosts = vec!["voltile.test".into()]).await;
    let p2 = s2.addr.port();
    for ok in ["voltile.test".to_string(), format!("voltile.test:{p2}")] {
        assert_eq!(
            get_with_host(s2.addr, "/api/status", Some(&ok))
                .await
                .status,
            200,
            "{ok}"
        );
    }
    assert_eq!(
        get_with_host(s2.addr, "/api/status", Some("evil.example"))
            .await
            .status,
        403
    );

    // Off loopback the token guards the server, and any name is answered.
    let s3 = start_config(false, |c| {
        c.bind = "0.0.0.0:0".parse().unwrap();
        c.token = Some("sesame".into());
    })
    .await;
    let r = get_with_host(s3.addr, "/api/status?token=sesame", Some("evil.example")).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
}

/// Two protected servers on one host, each visited with its own `?token=` in one browser: a
/// browser keeps one cookie per name and host whatever the port (RFC 6265 §8.5), so with one
/// cookie name the second visit overwrote the first server's token and its page went blank.
/// The jar here is keyed as a browser's is, by name only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_servers_of_one_host_keep_their_own_cookies() {
    let a = start_config(true, |c| c.token = Some("alpha".into())).await;
    let b = start_config(true, |c| c.token = Some("bravo".into())).await;
    let mut jar = std::collections::BTreeMap::new();
    for (s, token) in [(&a, "alpha"), (&b, "bravo")] {
        let r = get(s.addr, &format!("/?token={token}")).await;
        assert_eq!(r.status, 303);
        let cookie = r.header("set-cookie").expect("a cookie");
        let (name, value) = cookie.split(';').next().unwrap().split_once('=').unwrap();
        jar.insert(name.to_string(), value.to_string());
    }
    let sent: Vec<String> = jar.iter().map(|(k, v)| format!("{k}={v}")).collect();
    let sent = sent.join("; ");
    for s in [&a, &b] {
        let r = request(
            s.addr,
            "GET",
            "/api/status",
            &[("Cookie", sent.as_str())],
            b"",
        )
        .await;
        assert_eq!(r.status, 200, "{}: {sent}", s.addr);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_token_is_exchanged_for_a_cookie_on_a_page_url() {
    let s = start_config(true, |c| c.token = Some("sesame".into())).await;
    let a = s.addr;
    // The cookie is named by the port: two servers of one host keep their own tokens.
    let name = format!("voltile_token_{}", a.port());
    let r = get(a, "/?token=sesame&scene=s1").await;
    assert_eq!(r.status, 303, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("location"), Some("/?scene=s1"));
    let cookie = r.header("set-cookie").expect("a cookie");
    let parts: Vec<&str> = cookie.split(';').map(str::trim).collect();
    assert_eq!(parts[0], format!("{name}=sesame"), "{cookie}");
    for attr in ["HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(parts.contains(&attr), "{cookie} lacks {attr}");
    }
    let r = get(a, "/viewer.js?token=sesame").await;
    assert_eq!(r.status, 303);
    assert_eq!(r.header("location"), Some("/viewer.js"));
    // A wrong token gets no cookie.
    let r = get(a, "/?token=wrong").await;
    assert_eq!(r.status, 401);
    assert!(r.header("set-cookie").is_none());

    // The cookie is a credential on every route.
    let good = format!("{name}=sesame");
    fn with(c: &str) -> [(&'static str, &str); 1] {
        [("Cookie", c)]
    }
    let r = request(a, "GET", "/api/status", &with(&good), b"").await;
    assert_eq!(r.status, 200);
    let r = request(
        a,
        "GET",
        "/api/datasets",
        &with(&format!("other=1; {name}=sesame; more=2")),
        b"",
    )
    .await;
    assert_eq!(r.status, 200);
    let r = request(
        a,
        "GET",
        "/api/status",
        &with(&format!("{name}=sesamf")),
        b"",
    )
    .await;
    assert_eq!(r.status, 401);
    // Another port's cookie (another server of this host) is not this server's.
    let other = format!("voltile_token_{}=sesame", a.port().wrapping_add(1));
    let r = request(a, "GET", "/api/status", &with(&other), b"").await;
    assert_eq!(r.status, 401);
    let r = request(a, "POST", "/api/scenes", &with(&good), SCENE).await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["id"].as_str().unwrap().to_string();
    let (status, ws) = ws_handshake(a, &id, &[("Cookie", good.as_str())]).await;
    assert_eq!(status, 101);
    ws_until(&mut ws.unwrap(), "welcome").await;
    let (status, _) = ws_handshake(a, &id, &[]).await;
    assert_eq!(status, 401);

    // Scripts keep the query and the header; API URLs are not redirected.
    assert_eq!(get(a, "/api/status?token=sesame").await.status, 200);
    for auth in ["Bearer sesame", "bearer sesame", "BEARER  sesame"] {
        let r = request(a, "GET", "/api/status", &[("Authorization", auth)], b"").await;
        assert_eq!(r.status, 200, "{auth}");
    }
    for auth in ["Bearer sesamf", "Basic sesame", "Bearersesame"] {
        let r = request(a, "GET", "/api/status", &[("Authorization", auth)], b"").await;
        assert_eq!(r.status, 401, "{auth}");
        assert!(r.error().contains("cookie"), "{}", r.error());
    }
}

fn slow_limits() -> Limits {
    Limits {
        header_read_timeout_ms: 300,
        idle_timeout_ms: 500,
        ..test_limits()
    }
}

/// Reads until the server closes the connection; the bytes read.
async fn read_until_closed(s: &mut tokio::net::TcpStream) -> Vec<u8> {
    let mut buf = Vec::new();
    tokio::time::timeout(TIMEOUT, async {
        loop {
            let mut b = [0u8; 4096];
            match s.read(&mut b).await {
                Ok(0) | Err(_) => break,
                Ok(n) => buf.extend_from_slice(&b[..n]),
            }
        }
    })
    .await
    .expect("the server did not close the connection");
    buf
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_headers_and_idle_keep_alive_connections_are_closed() {
    let s = start_config(true, |c| c.limits = slow_limits()).await;
    // Headers that never end.
    let mut c = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    c.write_all(b"GET /api/status HTTP/1.1\r\nHo")
        .await
        .unwrap();
    read_until_closed(&mut c).await;
    // A connection that says nothing.
    let mut c = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    read_until_closed(&mut c).await;
    // A kept-alive connection, idle after its answer.
    let mut c = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    c.write_all(format!("GET /api/status HTTP/1.1\r\nHost: {}\r\n\r\n", s.addr).as_bytes())
        .await
        .unwrap();
    let got = read_until_closed(&mut c).await;
    assert_eq!(parse_response(&got).status, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_request_body_is_answered_and_closed() {
    let s = start_config(true, |c| c.limits = slow_limits()).await;
    let mut c = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    c.write_all(
        format!(
            "POST /api/scenes HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\n\
             Content-Length: 100\r\n\r\n{{\"dataset\"",
            s.addr
        )
        .as_bytes(),
    )
    .await
    .unwrap();
    let got = read_until_closed(&mut c).await;
    let r = parse_response(&got);
    // (The body readers answer every body error as 413 "larger than max_upload_bytes"; the
    // point here is that the stalled request is answered at all.)
    assert!(
        (400..500).contains(&r.status),
        "{} {}",
        r.status,
        String::from_utf8_lossy(&r.body)
    );
    assert!(r.error().contains("POST /api/scenes"), "{}", r.error());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_reads_nothing_is_disconnected() {
    // A response much larger than the socket buffers can hold: 256³ u8 = 16 MiB.
    let s = start_config(false, |c| {
        let store = Store::open(&c.store_root).unwrap();
        let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(256, 256, 256), VoxelType::U8);
        let mut r = generator(&spec).unwrap();
        store
            .import("big", r.as_mut(), &ImportOptions::default(), &NoProgress)
            .unwrap();
        c.limits = slow_limits();
    })
    .await;
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let mut c = sock.connect(s.addr).await.unwrap();
    c.write_all(
        format!(
            "GET /api/datasets/big/region HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
            s.addr
        )
        .as_bytes(),
    )
    .await
    .unwrap();
    // Read nothing for ten times the stall timeout, then take what is left.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let got = read_until_closed(&mut c).await;
    assert!(
        got.starts_with(b"HTTP/1.1 200"),
        "{:?}",
        String::from_utf8_lossy(&got[..got.len().min(200)])
    );
    assert!(
        got.len() < 16 << 20,
        "the server waited for the stalled reader: {} bytes arrived",
        got.len()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_connection_flood_cannot_lock_out_a_client() {
    let s = start_config(true, |c| {
        c.limits = Limits {
            max_connections: 32,
            ..test_limits()
        }
    })
    .await;
    let a = s.addr;
    // A WebSocket opened before the flood is not a victim of it.
    let id = new_scene(a, "blobs").await;
    let mut ws = ws_connect(a, &id).await;
    ws_until(&mut ws, "welcome").await;
    let mut flood = Vec::new();
    for _ in 0..100 {
        let mut c = tokio::net::TcpStream::connect(a).await.unwrap();
        c.write_all(b"GET /api/status HTTP/1.1\r\nHo")
            .await
            .unwrap();
        flood.push(c);
    }
    for _ in 0..5 {
        let r = tokio::time::timeout(Duration::from_secs(1), get(a, "/api/status"))
            .await
            .expect("/api/status answered within 1 s during the flood");
        assert_eq!(r.status, 200);
    }
    // The oldest idle connections were closed to make room: at most 32 - 1 (the WebSocket)
    // of the flood are still open.
    let mut closed = 0;
    for c in &mut flood {
        let mut b = [0u8; 16];
        if let Ok(r) = tokio::time::timeout(Duration::from_millis(200), c.read(&mut b)).await
            && matches!(r, Ok(0) | Err(_))
        {
            closed += 1;
        }
    }
    assert!(closed >= 100 - 31, "only {closed} of 100 were closed");
    ws_send(&mut ws, json!({"type": "ping", "id": 7})).await;
    let pong = ws_until(&mut ws, "pong").await;
    assert_eq!(pong["id"], json!(7));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_stops_accepting_and_finishes() {
    let root = tempfile::tempdir().unwrap();
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = None;
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let a = server.local_addr();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let run = tokio::spawn(server.run_until(async {
        let _ = rx.await;
    }));
    assert_eq!(get(a, "/api/status").await.status, 200);
    // An idle kept-alive connection does not hold the shutdown up.
    let _idle = tokio::net::TcpStream::connect(a).await.unwrap();
    tx.send(()).unwrap();
    tokio::time::timeout(TIMEOUT, run)
        .await
        .expect("the server stopped")
        .unwrap()
        .unwrap();
    assert!(tokio::net::TcpStream::connect(a).await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_documents_the_refusals() {
    let s = start().await;
    let doc = get(s.addr, "/api/openapi.json").await.json();
    let post = &doc["paths"]["/api/scenes"]["post"]["responses"];
    for code in ["401", "403", "415"] {
        assert!(post[code]["description"].is_string(), "{code}: {post}");
    }
    let ws = &doc["paths"]["/ws/scene/{id}"]["get"]["responses"]["403"]["description"];
    assert!(ws.as_str().unwrap().contains("--allow-origin"), "{ws}");
    assert!(doc["paths"]["/api/status"]["get"]["responses"]["415"].is_null());
    assert_eq!(
        doc["components"]["securitySchemes"]["cookie"]["name"],
        json!(format!("voltile_token_{}", s.addr.port()))
    );
}

/// The catalog and small regions have a pool of their own: with every compute slot held by
/// heavy work (here: closures that wait for the test), a histogram queues until its timeout
/// and is answered 429, while the catalog and a 32³ region are answered at once. (Before the
/// light pool they queued with the histogram: the load bench's catalog p99 was 122 ms at 100
/// clients.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn quick_requests_do_not_wait_for_heavy_ones() {
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path());
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = None;
    cfg.limits = Limits {
        max_concurrent_compute: 2,
        queue_timeout_ms: 500,
        ..test_limits()
    };
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let a = server.local_addr();
    let app = server.state().clone();
    tokio::spawn(server.run());
    // Hold both compute slots until the end of the test.
    let (release, held) = std::sync::mpsc::channel::<()>();
    let held = std::sync::Arc::new(std::sync::Mutex::new(held));
    let mut holders = Vec::new();
    for _ in 0..2 {
        let (pool, held) = (app.compute.clone(), held.clone());
        holders.push(tokio::spawn(async move {
            pool.run("held by the test", move || {
                let _ = held.lock().unwrap().recv();
            })
            .await
        }));
    }
    while app.compute.available() > 0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let r = get(a, "/api/datasets/blobs/histogram?level=1").await;
    assert_eq!(r.status, 429, "{}", r.error());
    let r = get(a, "/api/datasets").await;
    assert_eq!(r.status, 200, "{}", r.error());
    assert_eq!(r.json().as_array().unwrap().len(), 2);
    let r = get(a, "/api/datasets/blobs/region?region=0,0,0:32,32,32").await;
    assert_eq!(r.status, 200, "{}", r.error());
    assert_eq!(r.body.len(), 32 * 32 * 32);
    for _ in 0..2 {
        release.send(()).unwrap();
    }
    for h in holders {
        h.await.unwrap().unwrap();
    }
}

async fn free_budget(addr: SocketAddr) -> u64 {
    get(addr, "/api/status").await.json()["memory_budget"]["free_bytes"]
        .as_u64()
        .unwrap()
}

/// Waits until the budget's free bytes are `want` (a lens histogram may hold some for a
/// moment); panics with `why` after the tests' timeout.
async fn until_free(addr: SocketAddr, want: u64, why: &str) {
    let t0 = std::time::Instant::now();
    loop {
        let free = free_budget(addr).await;
        if free == want {
            return;
        }
        assert!(
            t0.elapsed() < TIMEOUT,
            "{why}: {free} bytes free, expected {want}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A WebSocket view's frames count in the memory budget while the view is on (12 bytes a
/// pixel, as an HTTP frame): a 1024×1024 view takes 12 MiB of a 32 MiB budget, gives it back
/// when it is turned off or the client leaves, and a view the budget cannot hold is refused
/// with a message while the client stays attached. (Before, the status showed the whole budget
/// free while views rendered.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_views_reserve_their_frames_in_the_memory_budget() {
    let s = start_with(
        Limits {
            memory_budget_bytes: 32 << 20,
            queue_timeout_ms: 300,
            ..test_limits()
        },
        None,
        true,
    )
    .await;
    let a = s.addr;
    let id = new_scene(a, "blobs").await;
    let total = 32u64 << 20;
    until_free(a, total, "no view yet").await;
    let mut ws = ws_connect(a, &id).await;
    ws_until(&mut ws, "welcome").await;
    ws_send(
        &mut ws,
        json!({"type": "view", "width": 1024, "height": 1024}),
    )
    .await;
    // The first frame comes after the reservation.
    loop {
        if let Incoming::Binary(_) = ws_next(&mut ws).await {
            break;
        }
    }
    until_free(a, total - (12 << 20), "a 1024×1024 view").await;
    // A second client's view that does not fit what is left: refused, still attached.
    let mut other = ws_connect(a, &id).await;
    ws_until(&mut other, "welcome").await;
    ws_send(
        &mut other,
        json!({"type": "view", "width": 2048, "height": 1024}),
    )
    .await;
    let e = ws_until(&mut other, "error").await;
    let m = e["message"].as_str().unwrap();
    assert!(
        m.contains("memory budget") && m.contains("view 2048×1024"),
        "{m}"
    );
    ws_send(&mut other, json!({"type": "ping", "id": 7})).await;
    assert_eq!(ws_until(&mut other, "pong").await["id"], 7);
    // Off: the bytes come back.
    ws_send(&mut ws, json!({"type": "view", "width": 0, "height": 0})).await;
    until_free(a, total, "the view turned off").await;
    // And when a client with a view leaves.
    ws_send(
        &mut other,
        json!({"type": "view", "width": 512, "height": 512}),
    )
    .await;
    loop {
        if let Incoming::Binary(_) = ws_next(&mut other).await {
            break;
        }
    }
    until_free(a, total - (3 << 20), "a 512×512 view").await;
    drop(other);
    until_free(a, total, "a closed client's view").await;
}

/// What `/api/status` says the pool's chunk cache holds.
async fn pooled_chunks(addr: SocketAddr) -> u64 {
    let v = get(addr, "/api/status").await.json();
    let caches = v["memory_pool"]["caches"].as_array().unwrap().clone();
    let c = caches.iter().find(|c| c["name"] == "chunk cache").unwrap();
    assert_eq!(c["bytes"], v["chunk_cache"]["bytes"], "{v}");
    c["bytes"].as_u64().unwrap()
}

/// With `--memory`, one pool is lent between the caches and the requests: a region request
/// that needs more than is free gets it from the chunk cache, which evicts before the request
/// is granted. (With fixed budgets of these sizes the cache could never hold more than 64 KiB,
/// and the whole pool could not serve the second request while the cache held the first.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_borrows_memory_from_the_chunk_cache() {
    // 4.5 MiB in all, floors of 64 KiB: a 4 MiB reservation fits only with the cache's bytes.
    let total = (9u64 << 20) / 2;
    let limits = Limits {
        queue_timeout_ms: 300,
        chunk_cache_bytes: 64 << 10,
        volume_cache_bytes: 64 << 10,
        memory_budget_bytes: total - (128 << 10),
        memory_pool_bytes: Some(total),
        ..test_limits()
    };
    let s = start_with(limits, None, false).await;
    let a = s.addr;
    let store = voltile_store::Store::open(s.root.path()).unwrap();
    let opts = voltile_store::ImportOptions {
        chunk: 32,
        ..voltile_store::ImportOptions::default()
    };
    let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(128, 128, 128), VoxelType::U8);
    store
        .import(
            "big",
            generator(&spec).unwrap().as_mut(),
            &opts,
            &voltile_store::NoProgress,
        )
        .unwrap();
    let status = get(a, "/api/status").await.json();
    assert_eq!(status["memory_pool"]["bytes"], total, "{status}");
    assert_eq!(status["memory_budget"]["bytes"], 4u64 << 20, "{status}");
    // Half of it (1 MiB; twice that reserved while it is read, 2.5 MiB left for the cache): its
    // chunks stay in the cache.
    let r = get(a, "/api/datasets/big/region?region=0,0,0:128,128,64").await;
    assert_eq!(r.status, 200, "{}", r.error());
    let cached = pooled_chunks(a).await;
    assert_eq!(cached, 1 << 20);
    // All of it reserves 4 MiB, and only 3.5 MiB is free: the cache gives back what the
    // request needs before it is granted, and while the request holds its bytes, the chunks it
    // reads fit in what is left (0.5 MiB), the older ones evicted first.
    let r = get(a, "/api/datasets/big/region?region=0,0,0:128,128,128").await;
    assert_eq!(r.status, 200, "{}", r.error());
    assert_eq!(r.body.len(), 128 * 128 * 128);
    let after = pooled_chunks(a).await;
    assert!(after <= 1 << 19, "{after}");
    let status = get(a, "/api/status").await.json();
    assert_eq!(status["memory_pool"]["requests_bytes"], 0, "{status}");
    // The bytes of the last chunks read are the ones kept: a read of them is served from the
    // cache.
    let hits = status["chunk_cache"]["hits"].as_u64().unwrap();
    let r = get(a, "/api/datasets/big/region?region=0,0,120:128,128,128").await;
    assert_eq!(r.status, 200, "{}", r.error());
    let status = get(a, "/api/status").await.json();
    assert!(
        status["chunk_cache"]["hits"].as_u64().unwrap() > hits,
        "{status}"
    );
}
