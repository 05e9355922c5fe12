//! Server benchmarks over loopback, printed as a table (run with
//! `cargo bench -p voltile-server --bench serve`). The datasets are generated once into a store
//! under Cargo's target tmp dir (`target/.../tmp/serve-bench-store`, or `$VOLTILE_BENCH_STORE`)
//! and reused by later runs. `VOLTILE_BENCH_SIZE` sets the edge of the dataset of sections
//! region/drag/viewers (default 512), `VOLTILE_BENCH_ROAM_SIZE` the roam dataset's (default 1024),
//! `VOLTILE_BENCH_STEP` the lens step per key press (default 64, what the viewer's arrow keys send
//! for a 256³ lens), `VOLTILE_BENCH_ONLY=roam,region,drag,viewers` a subset of sections.
//! - region endpoint throughput for a 256³ u8 region vs a raw TCP socket sending the same bytes
//!   in the same run;
//! - interactive frame rate and frame times at 1024×768 while events stream in;
//! - roam latency on the 1024³ dataset, a 256³ lens at level 0, view 1024×768: `move-lens` sent →
//!   (a) the first frame of that revision (it shows the new lens data at level 0), (b) the
//!   `settled` frame (best quality within the server's roam budget, if the server sends one) and
//!   (c) the final full-quality `refined` frame; once with every press in the same direction
//!   (the server's prefetch predicts it), pressed as soon as the final frame arrives and
//!   `VOLTILE_BENCH_QUICK_MS` (default 150) later, and twice changing direction on every press:
//!   pressed as soon as the final frame arrives, and `VOLTILE_BENCH_PAUSE_MS` (default 500)
//!   later; one line per press (its stages, and whether the final frame was the settled one);
//!   and the process's peak resident memory over the roam (counted from after the dataset is
//!   made). `VOLTILE_BENCH_BUDGET_MIB` sets the server's memory in all, as `--memory` does: one
//!   pool lent between the chunk cache, render volumes and requests (frames, analyses) —
//!   `bench/scale/larger-than-ram.sh` roams a 32 GiB dataset with 2048; with
//!   `VOLTILE_BENCH_FIXED=1` the same memory in three fixed budgets instead (a quarter, a quarter,
//!   half: what `--memory` did before the pool), to compare the two in one session;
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

/// The median (the mean of the two middle values of an even count).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

fn rss_mib() -> f64 {
    status_mib("VmRSS:")
}

/// The process's peak resident memory since the last [`reset_peak_rss`].
fn peak_rss_mib() -> f64 {
    status_mib("VmHWM:")
}

/// Starts the peak-RSS count afresh (Linux: `5` to `/proc/self/clear_refs`), so that the
/// dataset's generation is not counted; false where the kernel refuses.
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn status_mib(field: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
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

/// The bench store (kept between runs) with `blobs{n}` for each edge in `sizes`.
/// A new scene of `dataset` with one 1024×768 view attached, once its first refined frame came
/// (its volumes are loaded).
async fn open_view(addr: std::net::SocketAddr, dataset: &str) -> (String, Ws) {
    let id = new_scene(addr, dataset).await;
    let mut ws = ws_connect(addr, &id).await;
    ws_until(&mut ws, "welcome").await;
    ws_send(
        &mut ws,
        json!({"type": "view", "width": 1024, "height": 768}),
    )
    .await;
    while !frame_of(&mut ws).await.refined {}
    (id, ws)
}

fn bench_store(sizes: &[u64]) -> std::path::PathBuf {
    let root = std::env::var_os("VOLTILE_BENCH_STORE")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("serve-bench-store")
        });
    std::fs::create_dir_all(&root).unwrap();
    // Scenes of earlier runs are not part of the measurement.
    let _ = std::fs::remove_dir_all(root.join("scenes"));
    let store = Store::open(&root).unwrap();
    for &n in sizes {
        let name = format!("blobs{n}");
        if store.info(&name).is_ok() {
            println!("dataset: {name} ({n}³ u8) reused from {}", root.display());
            continue;
        }
        let t0 = Instant::now();
        let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(n, n, n), VoxelType::U8);
        let mut r = generator(&spec).unwrap();
        store
            .import(&name, r.as_mut(), &ImportOptions::default(), &NoProgress)
            .unwrap();
        println!(
            "dataset: {name} ({n}³ u8) imported into {} in {:.1} s",
            root.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    root
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// One key press: times from sending it to the first frame of the revision, to the `settled`
/// frame (if any) and to the final refined frame; the first frame's stage timings.
struct Press {
    first_ms: f64,
    settled_ms: Option<f64>,
    final_ms: f64,
    first: voltile_protocol::FrameHeader,
    settled: Option<voltile_protocol::FrameHeader>,
    last: voltile_protocol::FrameHeader,
}

async fn press(ws: &mut Ws, rev: &mut u64, delta: [i64; 3]) -> Press {
    let t = Instant::now();
    ws_send(ws, json!({"type": "move-lens", "delta": delta})).await;
    *rev += 1;
    let mut first = None;
    let mut settled = None;
    loop {
        let h = frame_of(ws).await;
        if h.rev != *rev {
            continue;
        }
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if first.is_none() {
            first = Some((ms, h.clone()));
        }
        if h.settled && settled.is_none() {
            settled = Some((ms, h.clone()));
        }
        if h.refined {
            let (first_ms, first) = first.unwrap();
            return Press {
                first_ms,
                settled_ms: settled.as_ref().map(|s| s.0),
                final_ms: ms,
                first,
                settled: settled.map(|s| s.1),
                last: h,
            };
        }
    }
}

fn report_presses(label: &str, p: &[Press]) {
    let med = |f: &dyn Fn(&Press) -> f64| {
        let mut v: Vec<f64> = p.iter().map(f).collect();
        median(&mut v)
    };
    let s = |g: fn(&voltile_protocol::StageTimings) -> f64| med(&|x: &Press| g(&x.first.timings));
    println!("  {label} ({} presses):", p.len());
    for (i, x) in p.iter().enumerate() {
        let st = x.settled.as_ref().unwrap_or(&x.first);
        let t = &x.first.timings;
        let fin = if x.last.seq == st.seq {
            "the same frame (settled = final, one render)".to_string()
        } else {
            format!("a second frame, render {:.1} ms", x.last.timings.render_ms)
        };
        println!(
            "    press {i}: first {:.0} ms (scale {:.2}, {:.1} spv, {:?}; read {:.1} transfer {:.1} render {:.1} encode {:.1}), final {:.0} ms: {fin}",
            x.first_ms,
            st.image_scale,
            st.samples_per_voxel,
            st.format,
            t.read_ms,
            t.transfer_ms,
            t.render_ms,
            t.encode_ms,
            x.final_ms,
        );
    }
    println!(
        "    key → first frame of the new revision (lens level {:?}, image_scale {:.2}, {:.1} samples/voxel, {}): median {:.0} ms; its stages: server wait (event applied → render start) {:.1}, read {:.1}, transfer {:.1}, histogram {:.1}, render {:.1}, encode {:.1} ms",
        p[0].first.lens_level,
        med(&|x: &Press| x.first.image_scale as f64),
        med(&|x: &Press| x.first.samples_per_voxel as f64),
        if p[0].first.settled {
            "settled: the best quality within the roam budget"
        } else {
            "interactive"
        },
        med(&|x: &Press| x.first_ms),
        s(|t| t.wait_ms),
        s(|t| t.read_ms),
        s(|t| t.transfer_ms),
        s(|t| t.histogram_ms),
        s(|t| t.render_ms),
        s(|t| t.encode_ms),
    );
    if p.iter().all(|x| x.settled_ms.is_some()) {
        let sq = |x: &Press| x.settled.as_ref().map_or(0.0, |h| h.image_scale as f64);
        println!(
            "    key → settled frame (called \"refined\" for the ≤ 150 ms goal: best quality the adaptive controller predicted within the roam budget, image_scale median {:.2}): median {:.0} ms",
            med(&sq),
            med(&|x: &Press| x.settled_ms.unwrap_or(0.0)),
        );
    } else {
        println!("    (no settled frames: this server sends only interactive and final frames)");
    }
    let one = p
        .iter()
        .filter(|x| x.settled.as_ref().is_some_and(|s| s.seq == x.last.seq))
        .count();
    println!(
        "    key → final full-quality frame (PNG, image_scale {:.2}; the settled frame itself for {one} of {} presses; final-frame render {:.1} ms, encode {:.1} ms): median {:.0} ms",
        p[0].last.image_scale,
        p.len(),
        med(&|x: &Press| x.last.timings.render_ms),
        med(&|x: &Press| x.last.timings.encode_ms),
        med(&|x: &Press| x.final_ms),
    );
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let n = env_u64("VOLTILE_BENCH_SIZE", 512);
    let roam_n = env_u64("VOLTILE_BENCH_ROAM_SIZE", 1024);
    let step = env_u64("VOLTILE_BENCH_STEP", 64) as i64;
    let only = std::env::var("VOLTILE_BENCH_ONLY").unwrap_or_default();
    let want = |s: &str| only.is_empty() || only.split(',').any(|x| x.trim() == s);
    let mut sizes = Vec::new();
    if want("region") || want("drag") || want("viewers") {
        sizes.push(n);
    }
    if want("roam") && !sizes.contains(&roam_n) {
        sizes.push(roam_n);
    }
    let root = bench_store(&sizes);
    let name = format!("blobs{n}");
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), &root);
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = None;
    let budget_mib = env_u64("VOLTILE_BENCH_BUDGET_MIB", 0);
    if budget_mib > 0 && env_u64("VOLTILE_BENCH_FIXED", 0) == 1 {
        let total = budget_mib << 20;
        cfg.limits = voltile_server::Limits {
            chunk_cache_bytes: total / 4,
            volume_cache_bytes: (total / 4) as usize,
            memory_budget_bytes: total / 2,
            ..cfg.limits
        };
        println!(
            "memory: {budget_mib} MiB in three fixed budgets — chunk cache {} MiB, render volumes {} MiB, requests {} MiB",
            total >> 22,
            total >> 22,
            total >> 21
        );
    } else if budget_mib > 0 {
        cfg.limits = cfg.limits.with_memory(budget_mib << 20);
        let l = &cfg.limits;
        println!(
            "memory: one pool of {budget_mib} MiB — the chunk cache keeps at least {} MiB, render volumes at least {} MiB, one request may hold {} MiB",
            l.chunk_cache_bytes >> 20,
            l.volume_cache_bytes >> 20,
            l.memory_budget_bytes >> 20
        );
    }
    let peak_counted = reset_peak_rss();
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());

    // 1. Region throughput.
    if want("region") {
        let e = 256.min(n);
        let o = (n - e) / 2;
        let path = format!(
            "/api/datasets/{name}/region?region={o},{o},{o}:{},{},{}",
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
            let store = Store::open(&root).unwrap();
            let ds = store.dataset(&name).unwrap();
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
            "region {e}³ u8 of {n}³ over loopback (warm cache): {region_rate:.0} MB/s; raw TCP same bytes: {raw_rate:.0} MB/s; ratio {:.2}",
            region_rate / raw_rate
        );
    }

    // 2. Interactive frame rate at 1024×768 while dragging.
    if want("drag") {
        let (id, mut a) = open_view(addr, &name).await;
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
            "dragging at 1024×768 on {n}³: {:.1} interactive frames/s over {secs:.1} s; render median {:.1} ms, frame total median {:.1} ms, image_scale median {:.2}",
            frames as f64 / secs,
            median(&mut render_ms),
            median(&mut total_ms),
            median(&mut scales)
        );
    }

    // 3. Roam latency on the large dataset.
    if want("roam") {
        let rname = format!("blobs{roam_n}");
        let (_, mut a) = open_view(addr, &rname).await;
        let mut rev = 0u64;
        // A 256³ lens (level 0) at a chunk corner, 1/4 into the volume.
        let e = 256.min(roam_n);
        let l0 = (roam_n / 4).min(roam_n - e);
        ws_send(
            &mut a,
            json!({"type": "set-lens", "region": {"min": [l0, l0, l0], "max": [l0 + e, l0 + e, l0 + e]}}),
        )
        .await;
        rev += 1;
        loop {
            let h = frame_of(&mut a).await;
            if h.rev == rev && h.refined {
                break;
            }
        }
        println!(
            "roam on {rname} ({roam_n}³ u8), lens {e}³ at level 0 moved {step} voxels per key press, view 1024×768, times measured by the client over loopback (browser decode not included):"
        );
        let mut same = Vec::new();
        for _ in 0..6 {
            same.push(press(&mut a, &mut rev, [step, 0, 0]).await);
        }
        report_presses("every press in the same direction (+x)", &same);
        let quick = env_u64("VOLTILE_BENCH_QUICK_MS", 150);
        let mut same = Vec::new();
        for _ in 0..6 {
            tokio::time::sleep(Duration::from_millis(quick)).await;
            same.push(press(&mut a, &mut rev, [0, step, 0]).await);
        }
        report_presses(
            &format!(
                "every press in the same direction (+y), {quick} ms after the final frame (a quick next press)"
            ),
            &same,
        );
        let turns = [
            [0, step, 0],
            [0, 0, step],
            [-step, 0, 0],
            [0, -step, 0],
            [0, 0, -step],
            [step, 0, 0],
        ];
        let mut turning = Vec::new();
        for d in turns {
            turning.push(press(&mut a, &mut rev, d).await);
        }
        report_presses(
            "a new direction on every press, pressed as soon as the final frame arrives",
            &turning,
        );
        let pause = env_u64("VOLTILE_BENCH_PAUSE_MS", 500);
        let mut turning = Vec::new();
        for d in turns {
            tokio::time::sleep(Duration::from_millis(pause)).await;
            turning.push(press(&mut a, &mut rev, d).await);
        }
        report_presses(
            &format!(
                "a new direction on every press, {pause} ms after the final frame (time for the server to prefetch the neighbours)"
            ),
            &turning,
        );
        println!(
            "  peak resident memory {} the roam: {:.0} MiB{}",
            if peak_counted {
                "from server start to the end of"
            } else {
                "of the process, generation included, to the end of"
            },
            peak_rss_mib(),
            if budget_mib > 0 {
                format!(" (budget {budget_mib} MiB; goal ≤ budget + 256 MiB)")
            } else {
                String::new()
            }
        );
    }

    // 4. 20 viewers at 640×480, one driver, API latency and memory.
    if want("viewers") {
        let rss0 = rss_mib();
        let id = new_scene(addr, &name).await;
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
        let info_path = format!("/api/datasets/{name}");
        while t.elapsed().as_secs_f64() < 5.0 {
            let t1 = Instant::now();
            let r = get(addr, &info_path).await;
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
            "20 viewers at 640×480 + driver on {n}³: API GET {info_path} p50 {:.1} ms, p99 {:.1} ms ({} requests); {frames} frames delivered; RSS {rss0:.0} → peak {peak:.0} MiB",
            pct(&mut api, 0.5),
            pct(&mut api, 0.99),
            api.len()
        );
    }
}
