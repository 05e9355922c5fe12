//! Test fixtures: a store with small synthetic datasets, a server on an ephemeral loopback port,
//! a minimal HTTP/1.1 client over a raw socket (so the tests see exactly what goes over the wire)
//! and WebSocket helpers.
#![allow(dead_code, clippy::unwrap_used)]

use futures_util::{SinkExt, StreamExt};
use std::net::SocketAddr;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;
use voltile_core::{Dims, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_server::{Demo, Limits, Server, ServerConfig};
use voltile_store::{ImportOptions, NoProgress, Store};

pub const TIMEOUT: Duration = Duration::from_secs(60);

pub struct TestServer {
    pub addr: SocketAddr,
    pub root: tempfile::TempDir,
    pub token: Option<String>,
}

impl TestServer {
    pub fn store(&self) -> Store {
        Store::open(self.root.path()).unwrap()
    }
}

/// Imports `blobs` (80×72×66 u8, two levels, chunks of 16 so it has levels and several chunks) and `wave`
/// (16³ f32 × 3 steps).
pub fn fill_store(root: &std::path::Path) {
    let store = Store::open(root).unwrap();
    let opts = ImportOptions {
        chunk: 16,
        ..ImportOptions::default()
    };
    let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(80, 72, 66), VoxelType::U8);
    let mut r = generator(&spec).unwrap();
    store
        .import("blobs", r.as_mut(), &opts, &NoProgress)
        .unwrap();
    let mut spec = SynthSpec::new(SynthKind::Wave, Dims::new(16, 16, 16), VoxelType::F32);
    spec.steps = 3;
    let mut r = generator(&spec).unwrap();
    store
        .import("wave", r.as_mut(), &opts, &NoProgress)
        .unwrap();
}

pub async fn start_with(limits: Limits, token: Option<String>, fill: bool) -> TestServer {
    let root = tempfile::tempdir().unwrap();
    if fill {
        fill_store(root.path());
    }
    let mut cfg = ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = Demo::Off;
    cfg.limits = limits;
    cfg.token = token.clone();
    cfg.web_root = None;
    let server = Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    TestServer { addr, root, token }
}

pub async fn start() -> TestServer {
    start_with(test_limits(), None, true).await
}

/// Limits for tests: quick refinement and short send timeouts.
pub fn test_limits() -> Limits {
    Limits {
        refine_after_ms: 100,
        send_timeout_ms: 2000,
        ..Limits::default()
    }
}

#[derive(Debug)]
pub struct Resp {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Resp {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "response is not JSON ({e}): {}",
                String::from_utf8_lossy(&self.body)
            )
        })
    }
    /// The `error` field of a JSON error body (panics when the body is not one).
    pub fn error(&self) -> String {
        assert!(
            self.header("content-type")
                .is_some_and(|c| c.starts_with("application/json")),
            "error response without JSON content type: {:?}",
            self.headers
        );
        self.json()["error"]
            .as_str()
            .expect("error field")
            .to_string()
    }
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(p) = b.windows(2).position(|w| w == b"\r\n") {
        let line = std::str::from_utf8(&b[..p]).unwrap();
        let n = usize::from_str_radix(line.split(';').next().unwrap().trim(), 16).unwrap();
        b = &b[p + 2..];
        if n == 0 {
            break;
        }
        out.extend_from_slice(&b[..n]);
        b = &b[n + 2..];
    }
    out
}

/// One HTTP/1.1 request on a fresh connection (`Connection: close`).
pub async fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> Resp {
    let fut = async {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        let mut head = format!(
            "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
            body.len()
        );
        for (k, v) in headers {
            head.push_str(&format!("{k}: {v}\r\n"));
        }
        // The API takes JSON bodies only when declared JSON (see `voltile_server::guard`).
        if !body.is_empty()
            && !headers
                .iter()
                .any(|(k, _)| k.eq_ignore_ascii_case("content-type"))
        {
            head.push_str("Content-Type: application/json\r\n");
        }
        head.push_str("\r\n");
        s.write_all(head.as_bytes()).await.unwrap();
        s.write_all(body).await.unwrap();
        let mut buf = Vec::new();
        s.read_to_end(&mut buf).await.unwrap();
        let p = buf
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .expect("end of headers");
        let head = String::from_utf8_lossy(&buf[..p]).to_string();
        let mut lines = head.split("\r\n");
        let status: u16 = lines
            .next()
            .unwrap()
            .split(' ')
            .nth(1)
            .unwrap()
            .parse()
            .unwrap();
        let headers: Vec<(String, String)> = lines
            .filter_map(|l| l.split_once(':'))
            .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
            .collect();
        let raw = &buf[p + 4..];
        let chunked = headers
            .iter()
            .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"));
        let body = if chunked { dechunk(raw) } else { raw.to_vec() };
        Resp {
            status,
            headers,
            body,
        }
    };
    tokio::time::timeout(TIMEOUT, fut)
        .await
        .expect("HTTP request timed out")
}

pub async fn get(addr: SocketAddr, path: &str) -> Resp {
    request(addr, "GET", path, &[], b"").await
}

/// `POST path` with a JSON body.
pub async fn post_json(addr: SocketAddr, path: &str, body: &serde_json::Value) -> Resp {
    let headers = [("content-type", "application/json")];
    request(addr, "POST", path, &headers, body.to_string().as_bytes()).await
}

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

pub async fn ws_connect(addr: SocketAddr, scene: &str) -> Ws {
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws/scene/{scene}"))
        .await
        .unwrap();
    ws
}

pub async fn ws_send(ws: &mut Ws, v: serde_json::Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

pub enum Incoming {
    Text(serde_json::Value),
    Binary(Vec<u8>),
}

/// The next text or binary message (pings skipped).
pub async fn ws_next(ws: &mut Ws) -> Incoming {
    let fut = async {
        loop {
            match ws.next().await.expect("socket closed").unwrap() {
                Message::Text(t) => {
                    return Incoming::Text(serde_json::from_str(t.as_str()).unwrap());
                }
                Message::Binary(b) => return Incoming::Binary(b.to_vec()),
                _ => continue,
            }
        }
    };
    tokio::time::timeout(TIMEOUT, fut)
        .await
        .expect("no WebSocket message in time")
}

/// Skips messages until a text message of `type` arrives.
pub async fn ws_until(ws: &mut Ws, ty: &str) -> serde_json::Value {
    loop {
        if let Incoming::Text(v) = ws_next(ws).await
            && v["type"] == ty
        {
            return v;
        }
    }
}

/// Creates a scene on `dataset`, returning its id.
pub async fn new_scene(addr: SocketAddr, dataset: &str) -> String {
    let r = request(
        addr,
        "POST",
        "/api/scenes",
        &[("content-type", "application/json")],
        serde_json::json!({"dataset": dataset})
            .to_string()
            .as_bytes(),
    )
    .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    r.json()["id"].as_str().unwrap().to_string()
}

/// A server over a fresh store (filled as by [`fill_store`] when `fill`) whose configuration
/// `adjust` changes (bind, token, allowed origins and hosts, limits). `addr` is the address to
/// connect to (loopback for an unspecified bind).
pub async fn start_config(fill: bool, adjust: impl FnOnce(&mut ServerConfig)) -> TestServer {
    let root = tempfile::tempdir().unwrap();
    if fill {
        fill_store(root.path());
    }
    let mut cfg = ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = Demo::Off;
    cfg.limits = test_limits();
    cfg.web_root = None;
    adjust(&mut cfg);
    let server = Server::bind(cfg).await.unwrap();
    let mut addr = server.local_addr();
    if addr.ip().is_unspecified() {
        addr.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
    }
    let token = server.token().map(String::from);
    tokio::spawn(server.run());
    TestServer { addr, root, token }
}

/// Parses a whole HTTP/1.1 response (chunked bodies decoded).
pub fn parse_response(buf: &[u8]) -> Resp {
    let p = buf
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| panic!("no end of headers in {:?}", String::from_utf8_lossy(buf)));
    let head = String::from_utf8_lossy(&buf[..p]).to_string();
    let mut lines = head.split("\r\n");
    let status: u16 = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|s| s.parse().ok())
        .expect("a status line");
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let raw = &buf[p + 4..];
    let chunked = headers
        .iter()
        .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"));
    let body = if chunked { dechunk(raw) } else { raw.to_vec() };
    Resp {
        status,
        headers,
        body,
    }
}

/// Sends `raw` exactly as given on a fresh connection and reads the response to the end (so
/// `raw` should ask for `Connection: close`).
pub async fn raw_request(addr: SocketAddr, raw: &[u8]) -> Resp {
    let fut = async {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        s.write_all(raw).await.unwrap();
        let mut buf = Vec::new();
        s.read_to_end(&mut buf).await.unwrap();
        parse_response(&buf)
    };
    tokio::time::timeout(TIMEOUT, fut)
        .await
        .expect("HTTP request timed out")
}
