//! The load client of `bench/run-load.sh`: many concurrent clients against a running
//! `voltile serve` (given by address; the server is a separate process so that its RSS is its
//! own), for a fixed time, then a Markdown report: p50 / p99 latency and errors per route, and
//! the server's resident memory sampled over the run.
//!
//! Clients: a quarter hold a scene WebSocket (one scene per four such clients), declare a
//! small view and loop: send an `orbit` event, time it to the `state` message of that
//! revision ("ws event → state") and to the first frame showing it ("ws event → frame"),
//! then keep reading for the think time. The others loop over HTTP on one kept-alive
//! connection each, choosing per request: the catalog (`GET /api/datasets`), the status, a
//! random 32³ region of level 0, or a 1D histogram of a random 64³ region; then think.
//!
//! Environment: `VOLTILE_LOAD_ADDR` (host:port, required), `VOLTILE_LOAD_PID` (the server's
//! pid, for RSS), `VOLTILE_LOAD_DATASET` (required), `VOLTILE_LOAD_CLIENTS` (100),
//! `VOLTILE_LOAD_SECONDS` (60), `VOLTILE_LOAD_WARMUP_SECONDS` (10: RSS growth is measured
//! from the first sample after it), `VOLTILE_LOAD_SAMPLE_SECONDS` (5), `VOLTILE_LOAD_THINK_MS`
//! (100: each client waits a random 0..=that between requests), `VOLTILE_LOAD_OUT` (a file
//! the Markdown report is written to, besides stdout).
#![allow(clippy::unwrap_used)]

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

/// Longest wait for any one answer: longer counts as an error (a hang).
const TIMEOUT: Duration = Duration::from_secs(10);

fn env<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Latencies (ms) and errors per route.
#[derive(Default)]
struct Stats {
    routes: BTreeMap<&'static str, Route>,
}

#[derive(Default)]
struct Route {
    ms: Vec<f64>,
    errors: u64,
    first_error: Option<String>,
}

type Shared = Arc<Mutex<Stats>>;

fn record(stats: &Shared, route: &'static str, r: Result<f64, String>) {
    let mut s = stats.lock().unwrap();
    let e = s.routes.entry(route).or_default();
    match r {
        Ok(ms) => e.ms.push(ms),
        Err(why) => {
            e.errors += 1;
            e.first_error.get_or_insert(why);
        }
    }
}

/// A tiny deterministic generator (xorshift), one per client.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        if n == 0 { 0 } else { self.next() % n }
    }
}

/// One kept-alive HTTP/1.1 connection.
struct Http {
    addr: String,
    conn: Option<BufReader<TcpStream>>,
}

impl Http {
    /// `GET path`: the status and body, reconnecting when the server closed the connection.
    async fn get(&mut self, path: &str) -> Result<(u16, Vec<u8>), String> {
        if self.conn.is_none() {
            let s = TcpStream::connect(&self.addr)
                .await
                .map_err(|e| format!("connect: {e}"))?;
            s.set_nodelay(true).ok();
            self.conn = Some(BufReader::new(s));
        }
        let r = self.exchange(path).await;
        if r.is_err() {
            self.conn = None;
        }
        r
    }

    async fn exchange(&mut self, path: &str) -> Result<(u16, Vec<u8>), String> {
        let c = self.conn.as_mut().unwrap();
        let head = format!("GET {path} HTTP/1.1\r\nHost: {}\r\n\r\n", self.addr);
        c.get_mut()
            .write_all(head.as_bytes())
            .await
            .map_err(|e| format!("write: {e}"))?;
        let mut line = String::new();
        c.read_line(&mut line)
            .await
            .map_err(|e| format!("read: {e}"))?;
        let status: u16 = line
            .split(' ')
            .nth(1)
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| format!("bad status line {line:?}"))?;
        let (mut length, mut chunked, mut close) = (None, false, false);
        loop {
            line.clear();
            c.read_line(&mut line)
                .await
                .map_err(|e| format!("read: {e}"))?;
            let l = line.trim_end();
            if l.is_empty() {
                break;
            }
            if let Some((k, v)) = l.split_once(':') {
                let (k, v) = (k.trim().to_ascii_lowercase(), v.trim().to_ascii_lowercase());
                match k.as_str() {
                    "content-length" => length = v.parse::<usize>().ok(),
                    "transfer-encoding" => chunked = v.contains("chunked"),
                    "connection" => close = v.contains("close"),
                    _ => {}
                }
            }
        }
        let mut body = Vec::new();
        if chunked {
            loop {
                line.clear();
                c.read_line(&mut line)
                    .await
                    .map_err(|e| format!("read: {e}"))?;
                let n = usize::from_str_radix(line.trim().split(';').next().unwrap_or(""), 16)
                    .map_err(|_| format!("bad chunk size {line:?}"))?;
                let start = body.len();
                body.resize(start + n + 2, 0);
                c.read_exact(&mut body[start..])
                    .await
                    .map_err(|e| format!("read: {e}"))?;
                body.truncate(start + n);
                if n == 0 {
                    break;
                }
            }
        } else if let Some(n) = length {
            body.resize(n, 0);
            c.read_exact(&mut body)
                .await
                .map_err(|e| format!("read: {e}"))?;
        }
        if close {
            self.conn = None;
        }
        Ok((status, body))
    }
}

/// Times one GET; non-2xx, transport errors and time-outs are errors.
async fn timed_get(http: &mut Http, path: &str) -> Result<f64, String> {
    let t0 = Instant::now();
    match tokio::time::timeout(TIMEOUT, http.get(path)).await {
        Err(_) => {
            http.conn = None;
            Err(format!("GET {path}: no answer in {TIMEOUT:?}"))
        }
        Ok(Err(e)) => Err(format!("GET {path}: {e}")),
        Ok(Ok((status, body))) if !(200..300).contains(&status) => Err(format!(
            "GET {path}: {status} {}",
            String::from_utf8_lossy(&body[..body.len().min(200)])
        )),
        Ok(Ok(_)) => Ok(t0.elapsed().as_secs_f64() * 1e3),
    }
}

struct Setup {
    addr: String,
    dataset: String,
    dims: [u64; 3],
    scenes: Vec<String>,
    think_ms: u64,
    until: Instant,
}

async fn think(rng: &mut Rng, ms: u64) {
    tokio::time::sleep(Duration::from_millis(rng.below(ms + 1))).await;
}

async fn http_client(id: u64, setup: Arc<Setup>, stats: Shared) {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15 ^ (id + 1).wrapping_mul(0x2545_F491_4F6C_DD1D));
    let mut http = Http {
        addr: setup.addr.clone(),
        conn: None,
    };
    let d = setup.dims;
    // A random cube of `edge` voxels inside the dataset, as a `region=` value.
    let cube = |rng: &mut Rng, edge: u64| -> String {
        let c: [u64; 3] = std::array::from_fn(|a| rng.below(d[a].saturating_sub(edge) + 1));
        let e: [u64; 3] = std::array::from_fn(|a| (c[a] + edge).min(d[a]));
        format!("{},{},{}:{},{},{}", c[0], c[1], c[2], e[0], e[1], e[2])
    };
    while Instant::now() < setup.until {
        let (route, path) = match rng.below(10) {
            0..=1 => ("GET /api/datasets", "/api/datasets".to_string()),
            2..=3 => ("GET /api/status", "/api/status".to_string()),
            4..=7 => (
                "GET region 32³",
                format!(
                    "/api/datasets/{}/region?region={}",
                    setup.dataset,
                    cube(&mut rng, 32)
                ),
            ),
            _ => (
                "GET histogram 64³",
                format!(
                    "/api/datasets/{}/histogram?region={}",
                    setup.dataset,
                    cube(&mut rng, 64)
                ),
            ),
        };
        let r = timed_get(&mut http, &path).await;
        record(&stats, route, r);
        think(&mut rng, setup.think_ms).await;
    }
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The next text (parsed) or binary message.
async fn ws_next(ws: &mut Ws) -> Result<Result<Value, Vec<u8>>, String> {
    loop {
        match ws.next().await {
            None => return Err("socket closed".into()),
            Some(Err(e)) => return Err(format!("socket: {e}")),
            Some(Ok(Message::Text(t))) => {
                return serde_json::from_str(t.as_str())
                    .map(Ok)
                    .map_err(|e| format!("bad JSON message: {e}"));
            }
            Some(Ok(Message::Binary(b))) => return Ok(Err(b.to_vec())),
            Some(Ok(_)) => continue,
        }
    }
}

async fn ws_client(id: u64, setup: Arc<Setup>, stats: Shared) {
    let mut rng = Rng(0xD1B5_4A32_D192_ED03 ^ (id + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let scene = &setup.scenes[id as usize % setup.scenes.len()];
    let url = format!("ws://{}/ws/scene/{scene}", setup.addr);
    while Instant::now() < setup.until {
        let t0 = Instant::now();
        let mut ws =
            match tokio::time::timeout(TIMEOUT, tokio_tungstenite::connect_async(&url)).await {
                Ok(Ok((ws, _))) => ws,
                Ok(Err(e)) => {
                    record(&stats, "ws connect", Err(format!("{url}: {e}")));
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    continue;
                }
                Err(_) => {
                    record(&stats, "ws connect", Err(format!("{url}: no answer")));
                    continue;
                }
            };
        // The welcome, then the view; frames follow every change.
        let welcome = tokio::time::timeout(TIMEOUT, ws_next(&mut ws)).await;
        match welcome {
            Ok(Ok(Ok(v))) if v["type"] == "welcome" => {
                record(&stats, "ws connect", Ok(t0.elapsed().as_secs_f64() * 1e3));
            }
            other => {
                let why = match other {
                    Err(_) => "no welcome in time".to_string(),
                    Ok(Err(e)) => e,
                    Ok(Ok(m)) => format!("first message is not a welcome: {m:?}"),
                };
                record(&stats, "ws connect", Err(why));
                continue;
            }
        }
        let view = json!({"type": "view", "width": 320, "height": 240}).to_string();
        if ws.send(Message::Text(view.into())).await.is_err() {
            record(&stats, "ws connect", Err("view not sent".into()));
            continue;
        }
        if !drive(&mut ws, &mut rng, &setup, &stats).await {
            continue; // reconnect after an error
        }
        let _ = ws.close(None).await;
    }
}

/// Sends orbit events until the end of the run; false after an error.
async fn drive(ws: &mut Ws, rng: &mut Rng, setup: &Setup, stats: &Shared) -> bool {
    let mut seen_rev = 0u64;
    while Instant::now() < setup.until {
        let ev =
            json!({"type": "orbit", "dx_degrees": 1.0 + rng.below(5) as f64, "dy_degrees": 0.0});
        let t0 = Instant::now();
        if let Err(e) = ws.send(Message::Text(ev.to_string().into())).await {
            record(stats, "ws event → state", Err(format!("send: {e}")));
            return false;
        }
        // Other clients drive the same scene: the first state caused by this client
        // (`from` is its id, but any newer revision will do) and the first frame showing it.
        let deadline = t0 + TIMEOUT;
        let (mut state_rev, mut framed) = (None::<u64>, false);
        while !framed {
            let left = deadline.saturating_duration_since(Instant::now());
            let msg = match tokio::time::timeout(left, ws_next(ws)).await {
                Err(_) => {
                    let route = if state_rev.is_none() {
                        "ws event → state"
                    } else {
                        "ws event → frame"
                    };
                    record(stats, route, Err(format!("no answer in {TIMEOUT:?}")));
                    return false;
                }
                Ok(Err(e)) => {
                    record(stats, "ws event → state", Err(e));
                    return false;
                }
                Ok(Ok(m)) => m,
            };
            match msg {
                Ok(v) if v["type"] == "state" => {
                    let rev = v["rev"].as_u64().unwrap_or(0);
                    if state_rev.is_none() && rev > seen_rev {
                        state_rev = Some(rev);
                        seen_rev = rev;
                        record(stats, "ws event → state", Ok(ms(t0)));
                    }
                }
                Ok(v) if v["type"] == "error" => {
                    record(
                        stats,
                        "ws event → state",
                        Err(format!("error message: {v}")),
                    );
                    return false;
                }
                Ok(_) => {}
                Err(bytes) => {
                    if let (Some(want), Ok((h, _))) =
                        (state_rev, voltile_protocol::decode_frame(&bytes))
                        && h.rev >= want
                    {
                        record(stats, "ws event → frame", Ok(ms(t0)));
                        framed = true;
                    }
                }
            }
        }
        // Think, reading what comes meanwhile (refined frames, other clients' states).
        let pause = Duration::from_millis(rng.below(setup.think_ms + 1));
        let until = Instant::now() + pause;
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            match tokio::time::timeout(left, ws_next(ws)).await {
                Err(_) => break,
                Ok(Err(e)) => {
                    record(stats, "ws event → state", Err(e));
                    return false;
                }
                Ok(Ok(Ok(v))) if v["type"] == "state" => {
                    seen_rev = seen_rev.max(v["rev"].as_u64().unwrap_or(0));
                }
                Ok(Ok(_)) => {}
            }
        }
    }
    true
}

fn ms(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

fn rss_kib(pid: u32, field: &str) -> Option<u64> {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

fn pct(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

/// A setup request that must succeed.
async fn must(http: &mut Http, path: &str) -> Value {
    let (status, body) = http.get(path).await.unwrap();
    assert_eq!(
        status,
        200,
        "GET {path}: {}",
        String::from_utf8_lossy(&body)
    );
    serde_json::from_slice(&body).unwrap()
}

async fn post_scene(addr: &str, dataset: &str) -> String {
    let body = json!({"dataset": dataset}).to_string();
    let mut s = TcpStream::connect(addr).await.unwrap();
    let req = format!(
        "POST /api/scenes HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).await.unwrap();
    let text = String::from_utf8_lossy(&all);
    assert!(text.starts_with("HTTP/1.1 201"), "POST /api/scenes: {text}");
    let (_, b) = text.split_once("\r\n\r\n").unwrap();
    let v: Value = serde_json::from_str(b).unwrap();
    v["id"].as_str().unwrap().to_string()
}

#[tokio::main]
async fn main() {
    let addr: String = std::env::var("VOLTILE_LOAD_ADDR").expect("VOLTILE_LOAD_ADDR=host:port");
    let dataset: String = std::env::var("VOLTILE_LOAD_DATASET").expect("VOLTILE_LOAD_DATASET");
    let pid: u32 = env("VOLTILE_LOAD_PID", 0);
    let clients: u64 = env("VOLTILE_LOAD_CLIENTS", 100);
    let seconds: u64 = env("VOLTILE_LOAD_SECONDS", 60);
    let warmup: u64 = env("VOLTILE_LOAD_WARMUP_SECONDS", 10);
    let sample: u64 = env("VOLTILE_LOAD_SAMPLE_SECONDS", 5).max(1);
    let think_ms: u64 = env("VOLTILE_LOAD_THINK_MS", 100);

    let mut http = Http {
        addr: addr.clone(),
        conn: None,
    };
    let info = must(&mut http, &format!("/api/datasets/{dataset}")).await;
    let dims = ["x", "y", "z"].map(|a| info["dims"][a].as_u64().unwrap());
    let ws_clients = clients / 4;
    let mut scenes = Vec::new();
    for _ in 0..ws_clients.div_ceil(4).max(1) {
        scenes.push(post_scene(&addr, &dataset).await);
    }
    let setup = Arc::new(Setup {
        addr: addr.clone(),
        dataset: dataset.clone(),
        dims,
        scenes,
        think_ms,
        until: Instant::now() + Duration::from_secs(seconds),
    });
    let stats: Shared = Arc::default();
    let started = Instant::now();
    // RSS over time, with the chunk cache's bytes (from /api/status) to tell cache growth from
    // the rest.
    let status_addr = addr.clone();
    let sampler = tokio::spawn(async move {
        let mut status = Http {
            addr: status_addr,
            conn: None,
        };
        let mut samples = Vec::new();
        loop {
            let t = started.elapsed().as_secs();
            let cache = match status.get("/api/status").await {
                Ok((200, body)) => serde_json::from_slice::<Value>(&body)
                    .ok()
                    .and_then(|v| v["chunk_cache"]["bytes"].as_u64()),
                _ => None,
            };
            if let Some(kib) = rss_kib(pid, "VmRSS:") {
                samples.push((t, kib, cache));
            }
            if t >= seconds {
                break;
            }
            tokio::time::sleep(Duration::from_secs(sample)).await;
        }
        samples
    });
    let mut tasks = Vec::new();
    for id in 0..clients {
        let (setup, stats) = (setup.clone(), stats.clone());
        tasks.push(if id < ws_clients {
            tokio::spawn(ws_client(id, setup, stats))
        } else {
            tokio::spawn(http_client(id, setup, stats))
        });
    }
    let mut panicked = 0;
    for t in tasks {
        if t.await.is_err() {
            panicked += 1;
        }
    }
    let samples = sampler.await.unwrap();
    let elapsed = started.elapsed().as_secs_f64();
    let peak = rss_kib(pid, "VmHWM:").unwrap_or(0);

    let mut out = String::new();
    out.push_str(&format!(
        "{clients} clients ({ws_clients} on scene WebSockets over {} scenes, {} over HTTP), {seconds} s, think time 0..={think_ms} ms, dataset {dataset} {}×{}×{}\n\n",
        setup.scenes.len(),
        clients - ws_clients,
        dims[0],
        dims[1],
        dims[2]
    ));
    out.push_str("| route | requests | req/s | p50 ms | p99 ms | max ms | errors |\n|---|---:|---:|---:|---:|---:|---:|\n");
    let mut errors_total = 0;
    let mut first_errors = Vec::new();
    {
        let mut s = stats.lock().unwrap();
        for (name, r) in s.routes.iter_mut() {
            r.ms.sort_by(|a, b| a.partial_cmp(b).unwrap());
            errors_total += r.errors;
            if let Some(e) = &r.first_error {
                first_errors.push(format!("- {name}: {e}"));
            }
            out.push_str(&format!(
                "| {name} | {} | {:.0} | {:.1} | {:.1} | {:.1} | {} |\n",
                r.ms.len(),
                r.ms.len() as f64 / elapsed,
                pct(&r.ms, 0.5),
                pct(&r.ms, 0.99),
                r.ms.last().copied().unwrap_or(f64::NAN),
                r.errors
            ));
        }
    }
    out.push_str(&format!(
        "\nErrors: {errors_total} (client tasks that panicked: {panicked})\n"
    ));
    for e in &first_errors {
        out.push_str(e);
        out.push('\n');
    }
    out.push_str(
        "\nServer RSS (VmRSS) over time, and the chunk cache's bytes:\n\n| t (s) | RSS MiB | chunk cache MiB |\n|---:|---:|---:|\n",
    );
    for (t, kib, cache) in &samples {
        out.push_str(&format!(
            "| {t} | {:.0} | {} |\n",
            *kib as f64 / 1024.0,
            cache.map_or("?".to_string(), |b| format!("{:.1}", b as f64 / 1048576.0))
        ));
    }
    let after_warmup = samples.iter().find(|(t, _, _)| *t >= warmup).map(|s| s.1);
    let last = samples.last().map(|s| s.1);
    if let (Some(a), Some(b)) = (after_warmup, last) {
        out.push_str(&format!(
            "\nRSS after warm-up ({warmup} s): {:.0} MiB; at the end: {:.0} MiB; growth {:+.1} %; peak (VmHWM) {:.0} MiB\n",
            a as f64 / 1024.0,
            b as f64 / 1024.0,
            (b as f64 / a as f64 - 1.0) * 100.0,
            peak as f64 / 1024.0
        ));
    }
    print!("{out}");
    if let Ok(path) = std::env::var("VOLTILE_LOAD_OUT") {
        std::fs::write(path, &out).unwrap();
    }
}
