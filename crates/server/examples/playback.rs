//! The playback client of `bench/run-time.sh`: plays a time series on a running `voltile
//! serve` over the scene WebSocket the way the viewer does, and prints a Markdown report.
//!
//! - **Complete frames** (the viewer's default): send `set-time`, wait for the first frame of
//!   that revision, send the next step at once, with the scene's playback rate (its most
//!   steps/s, to which the interactive quality adapts) `VOLTILE_PLAY_COMPLETE_RATE` (15, the
//!   goal): steps/s at the context level (no lens), and with a lens at level 0, and the image
//!   scale the frames had.
//! - **Jumps**: `set-time` to a random step, time to the first frame of that revision.
//! - **Fixed rate**: a step every 1/rate s whatever the frames do, with the lens: the share
//!   of frames drawn without their lens (`FrameHeader.complete` false).
//!
//! Environment: `VOLTILE_PLAY_ADDR` (host:port, required), `VOLTILE_PLAY_DATASET` (required),
//! `VOLTILE_PLAY_WIDTH` × `VOLTILE_PLAY_HEIGHT` (1024 × 768), `VOLTILE_PLAY_LENS` (the lens edge
//! in level-0 voxels, 128), `VOLTILE_PLAY_STEPS` (steps played per run, default the series),
//! `VOLTILE_PLAY_JUMPS` (20), `VOLTILE_PLAY_RATE` (fixed-rate steps/s, 15).
#![allow(clippy::unwrap_used)]

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

const TIMEOUT: Duration = Duration::from_secs(30);

fn env<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One HTTP/1.1 request on a fresh connection; the body of the answer.
async fn http(addr: &str, method: &str, path: &str, body: &str) -> Value {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let at = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap() + 4;
    let head = String::from_utf8_lossy(&buf[..at]).to_string();
    let mut body = buf[at..].to_vec();
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        let mut out = Vec::new();
        let mut rest = &body[..];
        while let Some(p) = rest.windows(2).position(|w| w == b"\r\n") {
            let n = usize::from_str_radix(String::from_utf8_lossy(&rest[..p]).trim(), 16).unwrap();
            if n == 0 {
                break;
            }
            out.extend_from_slice(&rest[p + 2..p + 2 + n]);
            rest = &rest[p + 2 + n + 2..];
        }
        body = out;
    }
    serde_json::from_slice(&body).unwrap_or(Value::Null)
}

/// The header of a binary frame message (magic, u32 LE length, JSON).
fn frame_header(b: &[u8]) -> Value {
    let n = u32::from_le_bytes([b[4], b[5], b[6], b[7]]) as usize;
    serde_json::from_slice(&b[8..8 + n]).unwrap()
}

/// Reads until the first frame of a revision ≥ `rev` (the `state` messages tell revisions).
async fn first_frame_of(ws: &mut Ws, rev: u64) -> Value {
    let fut = async {
        loop {
            match ws.next().await.expect("socket closed").unwrap() {
                Message::Binary(b) => {
                    let h = frame_header(&b);
                    if h["rev"].as_u64().unwrap() >= rev {
                        return h;
                    }
                }
                Message::Text(t) => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap();
                    assert_ne!(v["type"], "error", "{v}");
                }
                _ => {}
            }
        }
    };
    tokio::time::timeout(TIMEOUT, fut)
        .await
        .expect("no frame in time")
}

/// Sends an event and returns the revision it made (from the state message).
async fn event(ws: &mut Ws, ev: Value) -> u64 {
    ws.send(Message::Text(ev.to_string().into())).await.unwrap();
    loop {
        if let Message::Text(t) = ws.next().await.unwrap().unwrap() {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            assert_ne!(v["type"], "error", "{v}");
            if v["type"] == "state" && v["from"].is_u64() {
                return v["rev"].as_u64().unwrap();
            }
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// A scene of the dataset with the view declared, at step 0, its first frame received.
async fn scene(addr: &str, dataset: &str, lens: Option<u64>, view: (u32, u32)) -> Ws {
    let s = http(
        addr,
        "POST",
        "/api/scenes",
        &json!({"dataset": dataset}).to_string(),
    )
    .await;
    let id = s["id"].as_str().unwrap().to_string();
    let url = format!("ws://{addr}/ws/scene/{id}");
    let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let info = http(addr, "GET", &format!("/api/datasets/{dataset}"), "").await;
    let d: Vec<u64> = ["x", "y", "z"]
        .iter()
        .map(|k| info["dims"][k].as_u64().unwrap())
        .collect();
    let region = lens.map(|e| {
        let lo: Vec<u64> = d.iter().map(|&n| (n / 2).saturating_sub(e / 2)).collect();
        let hi: Vec<u64> = d.iter().zip(&lo).map(|(&n, &l)| (l + e).min(n)).collect();
        json!({"min": lo, "max": hi})
    });
    let ev = json!({"type": "set-lens", "region": region});
    ws.send(Message::Text(ev.to_string().into())).await.unwrap();
    let v = json!({"type": "view", "width": view.0, "height": view.1});
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
    first_frame_of(&mut ws, 1).await;
    ws
}

/// The stages of the frames of a run (the frame headers' timings), for the report.
#[derive(Default)]
struct Stages {
    read: Vec<f64>,
    render: Vec<f64>,
    encode: Vec<f64>,
    wait: Vec<f64>,
    scale: Vec<f64>,
}

impl Stages {
    fn add(&mut self, h: &Value) {
        let t = &h["timings"];
        let ms = |k: &str| t[k].as_f64().unwrap_or(0.0);
        self.read.push(ms("read_ms") + ms("transfer_ms"));
        self.render.push(ms("render_ms"));
        self.encode.push(ms("encode_ms"));
        self.wait.push(ms("wait_ms"));
        self.scale.push(h["image_scale"].as_f64().unwrap_or(0.0));
    }

    fn medians(&mut self) -> String {
        format!(
            "read {:.1}, render {:.1}, encode {:.1}, wait {:.1} | {:.2}",
            median(&mut self.read),
            median(&mut self.render),
            median(&mut self.encode),
            median(&mut self.wait),
            median(&mut self.scale)
        )
    }
}

/// Plays `steps` steps in complete-frame mode; returns steps/s, the per-step ms and the
/// frames' stage timings.
async fn play_complete(ws: &mut Ws, steps: u64, n: u64, rate: f64) -> (f64, Vec<f64>, Stages) {
    let rev = event(
        ws,
        json!({"type": "set-playback", "playback": {"playing": true, "mode": "complete", "rate": rate}}),
    )
    .await;
    first_frame_of(ws, rev).await;
    let mut per = Vec::new();
    let mut stages = Stages::default();
    let t0 = Instant::now();
    for k in 1..=steps {
        let s = Instant::now();
        let rev = event(ws, json!({"type": "set-time", "t": k % n})).await;
        stages.add(&first_frame_of(ws, rev).await);
        per.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let secs = t0.elapsed().as_secs_f64();
    (steps as f64 / secs, per, stages)
}

#[tokio::main]
async fn main() {
    let addr: String = std::env::var("VOLTILE_PLAY_ADDR").expect("VOLTILE_PLAY_ADDR");
    let dataset: String = std::env::var("VOLTILE_PLAY_DATASET").expect("VOLTILE_PLAY_DATASET");
    let view = (
        env("VOLTILE_PLAY_WIDTH", 1024u32),
        env("VOLTILE_PLAY_HEIGHT", 768u32),
    );
    let lens_edge = env("VOLTILE_PLAY_LENS", 128u64);
    let info = http(&addr, "GET", &format!("/api/datasets/{dataset}"), "").await;
    let n = info["time_steps"].as_u64().unwrap();
    let steps = env("VOLTILE_PLAY_STEPS", n);
    let jumps = env("VOLTILE_PLAY_JUMPS", 20u64);
    let rate = env("VOLTILE_PLAY_RATE", 15.0f64);
    let complete_rate = env("VOLTILE_PLAY_COMPLETE_RATE", 15.0f64);
    let mut out = String::new();
    out += &format!(
        "Dataset `{dataset}`: {}×{}×{} {} × {n} steps; view {}×{}, adaptive (interactive) quality.\n\n",
        info["dims"]["x"],
        info["dims"]["y"],
        info["dims"]["z"],
        info["voxel_type"].as_str().unwrap_or("?"),
        view.0,
        view.1
    );
    out += &format!(
        "Complete frames at a playback rate of {complete_rate} steps/s (the most; the interactive quality adapts to it).\n\n"
    );
    out += "| run | steps/s | median ms per step | p90 ms | frame stages, median ms | image scale, median |\n|---|---:|---:|---:|---|---:|\n";
    for (label, lens) in [
        ("complete frames, context level only", None),
        ("complete frames, with a lens at level 0", Some(lens_edge)),
    ] {
        let mut ws = scene(&addr, &dataset, lens, view).await;
        let (sps, mut per, mut stages) = play_complete(&mut ws, steps, n, complete_rate).await;
        let label = match lens {
            Some(e) => format!("{label} ({e}³)"),
            None => label.to_string(),
        };
        out += &format!(
            "| {label} | {sps:.1} | {:.1} | {:.1} | {} |\n",
            median(&mut per),
            pct(&mut per, 0.9),
            stages.medians()
        );
        let _ = ws.close(None).await;
    }
    // Jumps to random steps, with the lens: the first frame after each.
    let mut ws = scene(&addr, &dataset, Some(lens_edge), view).await;
    let mut seed = 0x9E37_79B9_7F4A_7C15u64;
    let mut t = 0;
    let mut ms = Vec::new();
    for _ in 0..jumps {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let mut next = seed % n;
        if next == t {
            next = (next + n / 2) % n;
        }
        t = next;
        let s = Instant::now();
        let rev = event(&mut ws, json!({"type": "set-time", "t": t})).await;
        first_frame_of(&mut ws, rev).await;
        ms.push(s.elapsed().as_secs_f64() * 1e3);
        // Let the refinement go before the next jump (a user looks at it).
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    out += &format!(
        "\nTime to the first frame after a jump to a random step (lens {lens_edge}³, {jumps} jumps): median {:.1} ms, p90 {:.1} ms.\n",
        median(&mut ms),
        pct(&mut ms, 0.9)
    );
    // Fixed rate with the lens: the share of frames drawn without it.
    let rev = event(
        &mut ws,
        json!({"type": "set-playback", "playback": {"playing": true, "mode": "fixed-rate", "rate": rate}}),
    )
    .await;
    first_frame_of(&mut ws, rev).await;
    let (mut frames, mut incomplete) = (0u64, 0u64);
    let period = Duration::from_secs_f64(1.0 / rate);
    let t0 = Instant::now();
    let mut next_at = Instant::now();
    let mut k = 0u64;
    let (mut tx, mut rx) = ws.split();
    while k < steps {
        tokio::select! {
            _ = tokio::time::sleep_until(next_at.into()) => {
                k += 1;
                let ev = json!({"type": "set-time", "t": (t + k) % n});
                tx.send(Message::Text(ev.to_string().into())).await.unwrap();
                next_at += period;
            }
            m = rx.next() => {
                if let Some(Ok(Message::Binary(b))) = m {
                    frames += 1;
                    if frame_header(&b)["complete"] == json!(false) {
                        incomplete += 1;
                    }
                }
            }
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    out += &format!(
        "\nFixed rate at {rate} steps/s with the lens, {steps} steps in {secs:.1} s: {frames} frames, {incomplete} without their lens ({:.0} %).\n",
        100.0 * incomplete as f64 / frames.max(1) as f64
    );
    println!("{out}");
}
