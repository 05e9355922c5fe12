//! Server benchmarks over loopback, printed as a table (run with
//! `cargo bench -p voltile-server --bench serve`; `VOLTILE_BENCH_SIZE` sets the dataset edge,
//! default 512):
//! - region endpoint throughput for a 256³ u8 region vs a raw TCP socket sending the same bytes
//!   in the same run;
//! - interactive frame rate and frame times at 1024×768 while events stream in;
//! - roam latency: `move-lens` sent → refined frame of that revision received, with the stage
//!   timings the frames carry;
//! - 20 viewers at 640×480 on one scene while one drives it: API latency p50 / p99 and the
//!   process's resident memory.
#![allow(clippy::unwrap_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use common::*;
use serde_json::json;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use voltile_core::{Dims, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_protocol::decode_frame;
use voltile_store::{ImportOptions, NoProgress, Store};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|k| k.parse::<f64>().ok())
        })
        .map(|k| k / 1024.0)
        .unwrap_or(f64::NAN)
}

async fn raw_tcp_mb_s(bytes: usize, reps: usize) -> f64 {
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap();
    let data = vec![7u8; bytes];
    tokio::spawn(async move {
        loop {
            let (mut s, _) = l.accept().await.unwrap();
            let d = data.clone();
            tokio::spawn(async move {
                let mut req = [0u8; 1];
                let _ = s.read(&mut req).await;
                let _ = s.write_all(&d).await;
            });
        }
    });
    let mut rates = Vec::new();
    for _ in 0..reps {
        let t0 = Instant::now();
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        s.write_all(b"g").await.unwrap();
        // Read like the HTTP client of the region measurement (growing buffer, one copy out),
        // so the two differ only by the server side.
        let mut buf = Vec::new();
        s.read_to_end(&mut buf).await.unwrap();
        let buf = buf[..].to_vec();
        assert_eq!(buf.len(), bytes);
        rates.push(bytes as f64 / 1e6 / t0.elapsed().as_secs_f64());
    }
    median(&mut rates)
}

async fn frame_of(ws: &mut Ws) -> voltile_protocol::FrameHeader {
    loop {
        if let Incoming::Binary(b) = ws_next(ws).await {
            return decode_frame(&b).unwrap().0;
        }
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let n: u64 = std::env::var("VOLTILE_BENCH_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(512);
    let root = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    {
        let store = Store::open(root.path()).unwrap();
        let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(n, n, n), VoxelType::U8);
        let mut r = generator(&spec).unwrap();
        store
            .import("blobs", r.as_mut(), &ImportOptions::default(), &NoProgress)
            .unwrap();
    }
    println!(
        "dataset: blobs {n}³ u8, imported in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = None;
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());

    // 1. Region throughput.
    let e = 256.min(n);
    let o = (n - e) / 2;
    let path = format!(
        "/api/datasets/blobs/region?region={o},{o},{o}:{},{},{}",
        o + e,
        o + e,
        o + e
    );
    let _warm = get(addr, &path).await;
    let mut rates = Vec::new();
    for _ in 0..7 {
        let t = Instant::now();
        let r = get(addr, &path).await;
        assert_eq!(r.status, 200);
        rates.push(r.body.len() as f64 / 1e6 / t.elapsed().as_secs_f64());
    }
    let region_rate = median(&mut rates);
    let raw_rate = raw_tcp_mb_s((e * e * e) as usize, 7).await;
    let direct_rate = {
        let store = Store::open(root.path()).unwrap();
        let ds = store.dataset("blobs").unwrap();
        let reg = voltile_core::Region::new([o; 3], [o + e; 3]);
        let mut buf = vec![0u8; (e * e * e) as usize];
        let mut v = Vec::new();
        for _ in 0..7 {
            let t = Instant::now();
            ds.read_region_bytes(0, 0, &reg, &mut buf).unwrap();
            v.push(buf.len() as f64 / 1e6 / t.elapsed().as_secs_f64());
        }
        median(&mut v)
    };
    println!("  (store read_region_bytes alone, warm: {direct_rate:.0} MB/s)");
    println!(
        "region {e}³ u8 over loopback (warm cache): {region_rate:.0} MB/s; raw TCP same bytes: {raw_rate:.0} MB/s; ratio {:.2}",
        region_rate / raw_rate
    );

    // 2. Interactive frame rate at 1024×768 while dragging.
    let id = new_scene(addr, "blobs").await;
    let mut a = ws_connect(addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_send(
        &mut a,
        json!({"type": "view", "width": 1024, "height": 768}),
    )
    .await;
    // Wait for the first refined frame (volumes loaded).
    loop {
        if frame_of(&mut a).await.refined {
            break;
        }
    }
    let (ev_tx, mut ev_rx) = tokio::sync::mpsc::channel::<()>(1);
    let drag_secs = 4.0;
    let mut b = ws_connect(addr, &id).await;
    ws_until(&mut b, "welcome").await;
    let driver = tokio::spawn(async move {
        let t = Instant::now();
        while t.elapsed().as_secs_f64() < drag_secs {
            ws_send(
                &mut b,
                json!({"type": "orbit", "dx_degrees": 1.0, "dy_degrees": 0.0}),
            )
            .await;
            tokio::time::sleep(Duration::from_millis(16)).await;
        }
        drop(ev_tx);
        b
    });
    let t = Instant::now();
    let mut frames = 0u32;
    let mut render_ms = Vec::new();
    let mut total_ms = Vec::new();
    let mut scales = Vec::new();
    loop {
        tokio::select! {
            m = ws_next(&mut a) => if let Incoming::Binary(bytes) = m {
                let h = decode_frame(&bytes).unwrap().0;
                if !h.refined {
                    frames += 1;
                    render_ms.push(h.timings.render_ms);
                    total_ms.push(h.timings.total_ms());
                    scales.push(h.image_scale as f64);
                }
            },
            _ = ev_rx.recv() => break,
        }
    }
    let secs = t.elapsed().as_secs_f64();
    let _b = driver.await.unwrap();
    println!(
        "dragging at 1024×768: {:.1} interactive frames/s over {secs:.1} s; render median {:.1} ms, frame total median {:.1} ms, image_scale median {:.2}",
        frames as f64 / secs,
        median(&mut render_ms),
        median(&mut total_ms),
        median(&mut scales)
    );

    // 3. Roam latency: move-lens → refined frame of that revision.
    let mut lat = Vec::new();
    let mut stages: Vec<voltile_protocol::StageTimings> = Vec::new();
    let mut rev = {
        let g = get(addr, &format!("/api/scenes/{id}")).await.json();
        g["rev"].as_u64().unwrap()
    };
    // Let the drag's frames drain.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    while let Ok(Some(_)) = tokio::time::timeout(
        Duration::from_millis(300),
        futures_util::StreamExt::next(&mut a),
    )
    .await
    {}
    // A 256³ lens (level 0), moved by 16 voxels per key press to fresh positions.
    let l0 = (n / 4).min(n.saturating_sub(256.min(n)));
    let l1 = l0 + 256.min(n);
    ws_send(
        &mut a,
        json!({"type": "set-lens", "region": {"min": [0, l0, l0], "max": [l1 - l0, l1, l1]}}),
    )
    .await;
    rev += 1;
    loop {
        let h = frame_of(&mut a).await;
        if h.rev == rev && h.refined {
            break;
        }
    }
    for _ in 0..6 {
        let d = 16;
        let t = Instant::now();
        ws_send(&mut a, json!({"type": "move-lens", "delta": [d, 0, 0]})).await;
        rev += 1;
        let mut inter = None;
        loop {
            let h = frame_of(&mut a).await;
            if h.rev == rev && !h.refined {
                inter = Some(h.timings);
            }
            if h.rev == rev && h.refined {
                lat.push(t.elapsed().as_secs_f64() * 1e3);
                if let Some(x) = inter {
                    stages.push(x);
                }
                break;
            }
        }
    }
    let f = |g: fn(&voltile_protocol::StageTimings) -> f64| {
        let mut v: Vec<f64> = stages.iter().map(g).collect();
        median(&mut v)
    };
    println!(
        "roam (lens 256³ at level 0 moved 16 voxels, 1024×768): key → refined frame median {:.0} ms (includes the {} ms idle wait before refining); interactive frame stages median: read {:.1}, transfer {:.1}, histogram {:.1}, render {:.1}, encode {:.1} ms",
        median(&mut lat),
        voltile_server::Limits::default().refine_after_ms,
        f(|s| s.read_ms),
        f(|s| s.transfer_ms),
        f(|s| s.histogram_ms),
        f(|s| s.render_ms),
        f(|s| s.encode_ms),
    );
    drop(a);

    // 4. 20 viewers at 640×480, one driver, API latency and memory.
    let rss0 = rss_mib();
    let id = new_scene(addr, "blobs").await;
    let mut viewers = Vec::new();
    for _ in 0..20 {
        let mut v = ws_connect(addr, &id).await;
        ws_until(&mut v, "welcome").await;
        ws_send(&mut v, json!({"type": "view", "width": 640, "height": 480})).await;
        viewers.push(tokio::spawn(async move {
            let mut n = 0u32;
            let t = Instant::now();
            while t.elapsed().as_secs_f64() < 6.0 {
                if let Ok(Some(Ok(m))) = tokio::time::timeout(
                    Duration::from_millis(500),
                    futures_util::StreamExt::next(&mut v),
                )
                .await
                    && m.is_binary()
                {
                    n += 1;
                }
            }
            n
        }));
    }
    let mut d = ws_connect(addr, &id).await;
    ws_until(&mut d, "welcome").await;
    let driver = tokio::spawn(async move {
        let t = Instant::now();
        while t.elapsed().as_secs_f64() < 5.0 {
            ws_send(
                &mut d,
                json!({"type": "orbit", "dx_degrees": 2.0, "dy_degrees": 0.0}),
            )
            .await;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    let mut api = Vec::new();
    let t = Instant::now();
    let mut peak = rss0;
    while t.elapsed().as_secs_f64() < 5.0 {
        let t1 = Instant::now();
        let r = get(addr, "/api/datasets/blobs").await;
        assert_eq!(r.status, 200);
        api.push(t1.elapsed().as_secs_f64() * 1e3);
        peak = peak.max(rss_mib());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    driver.await.unwrap();
    let mut frames = 0;
    for v in viewers {
        frames += v.await.unwrap();
    }
    println!(
        "20 viewers at 640×480 + driver: API GET /api/datasets/blobs p50 {:.1} ms, p99 {:.1} ms ({} requests); {frames} frames delivered; RSS {rss0:.0} → peak {peak:.0} MiB",
        pct(&mut api, 0.5),
        pct(&mut api, 0.99),
        api.len()
    );
}
