//! Roam latency measured in the browser (issue 5's performance goal: key press → refined frame
//! on screen for a 256³ lens of a 1024³ u8 dataset). `#[ignore]`d: it generates a large dataset.
//!
//! ```text
//! cargo test --release -p voltile-browser-tests --test roam_latency -- --ignored --nocapture
//! ```
//!
//! The viewer records `performance.now()` at each lens key press and again when the refined
//! frame of the resulting scene revision has been drawn on its canvas (also the first,
//! interactive frame); this test presses the lens keys N times along a serpentine (every lens
//! position new, so every roam reads from the store), waits for each refined frame, and prints
//! the medians with the server's per-stage times of those frames (read, transfer, histogram,
//! render, encode) and the viewer's last status line.
//!
//! Environment: `VOLTILE_BENCH_STORE` (a store to use and keep; the dataset is generated there
//! once), `VOLTILE_BENCH_SIZE` (edge, default 1024), `VOLTILE_BENCH_PRESSES` (default 20),
//! `VOLTILE_BENCH_VIEW` (default 1024x768).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{browser, env_u64, js, settle, start_server, wait_js};
use fantoccini::Locator;
use fantoccini::key::Key;
use serde_json::Value;
use std::time::Instant;
use voltile_core::{Dims, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec};
use voltile_server::Limits;
use voltile_store::Store;

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "benchmark: generates a 1024³ dataset; run with --ignored --nocapture"]
async fn roam_latency_in_the_browser() {
    let _serial = common::serial().await;
    let size = env_u64("VOLTILE_BENCH_SIZE", 1024);
    let presses = env_u64("VOLTILE_BENCH_PRESSES", 20) as usize;
    let view = std::env::var("VOLTILE_BENCH_VIEW").unwrap_or_else(|_| "1024x768".into());
    let tmp = tempfile::tempdir().unwrap();
    let root = std::env::var_os("VOLTILE_BENCH_STORE")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| tmp.path().to_path_buf());
    let name = format!("roam{size}");
    let store = Store::open(&root).unwrap();
    if store.info(&name).is_err() {
        let t0 = Instant::now();
        let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(size, size, size), VoxelType::U8);
        let opts = voltile_store::ImportOptions::default();
        let mut r = voltile_formats::synth::generator(&spec).unwrap();
        store
            .import(&name, r.as_mut(), &opts, &voltile_store::NoProgress)
            .unwrap();
        println!(
            "generated {name} ({size}³ u8 blobs) into {} in {:.1} s",
            root.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    drop(store);
    let addr = start_server(&root, Limits::default()).await;
    let Some(br) = browser(1280, 900, false).await else {
        return;
    };
    let c = &br.c;
    c.goto(&format!("http://{addr}/?dataset={name}&view={view}"))
        .await
        .unwrap();
    common::settled_frame(c, 0).await;
    let lens = js(c, "return window.voltileTest.state().lens;").await;
    println!(
        "viewer at {view}, lens {:?}..{:?}",
        lens["min"], lens["max"]
    );
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    canvas.click().await.unwrap();
    settle(c).await;
    // A serpentine in x and y: every lens position is new.
    let lens_min = |v: &Value, a: usize| v["min"][a].as_u64().unwrap();
    let lens_size = lens["max"][0].as_u64().unwrap() - lens_min(&lens, 0);
    let step = (lens_size / 4).max(1);
    let room = (size - lens_size) / step;
    let mut keys = Vec::new();
    let mut right = true;
    let mut x = lens_min(&lens, 0) / step;
    while keys.len() < presses {
        if (right && x < room) || (!right && x > 0) {
            keys.push(if right { Key::Right } else { Key::Left });
            x = if right { x + 1 } else { x - 1 };
        } else {
            keys.push(Key::Up);
            right = !right;
        }
    }
    for (i, k) in keys.iter().enumerate() {
        let n = js(c, "return window.voltileTest.roams().length;")
            .await
            .as_u64()
            .unwrap();
        canvas.send_keys(&k.to_string()).await.unwrap();
        wait_js(
            c,
            &format!("roam {i} to its refined frame"),
            &format!("return window.voltileTest.roams().length > {n};"),
            |v| v == &serde_json::json!(true),
        )
        .await;
        // Let the slice panels catch up before the next key, as a user would see them.
        wait_js(
            c,
            "the slice panels",
            "const s = window.voltileTest.slices().inFlight; return s.x + s.y + s.z === 0;",
            |v| v == &serde_json::json!(true),
        )
        .await;
    }
    let roams = js(c, "return window.voltileTest.roams();").await;
    let roams = roams.as_array().unwrap();
    let take =
        |f: &dyn Fn(&Value) -> Option<f64>| -> Vec<f64> { roams.iter().filter_map(f).collect() };
    let mut refined = take(&|r| r["ms"].as_f64());
    let mut first = take(&|r| r["first_ms"].as_f64());
    let (lo, hi) = (
        refined.iter().copied().fold(f64::INFINITY, f64::min),
        refined.iter().copied().fold(0.0, f64::max),
    );
    println!(
        "roam latency, {size}³ u8, lens {lens_size}³, view {view}, {} presses:",
        roams.len()
    );
    println!(
        "  key → refined frame drawn: median {:.1} ms (min {lo:.1}, max {hi:.1})",
        median(&mut refined)
    );
    println!(
        "  key → first frame drawn:   median {:.1} ms",
        median(&mut first)
    );
    for which in ["first_timings", "refined_timings"] {
        let mut line = format!(
            "  server stages, {:<15} (median ms):",
            which.replace('_', " ")
        );
        for s in [
            "read_ms",
            "transfer_ms",
            "histogram_ms",
            "render_ms",
            "encode_ms",
            "wait_ms",
        ] {
            let mut v = take(&|r| r[which][s].as_f64());
            line += &format!(" {} {:.1}", s.trim_end_matches("_ms"), median(&mut v));
        }
        println!("{line}");
    }
    // Where the stages do not cover a roam: the refined frame was the first one (settled =
    // final), so key → drawn minus the server's stages is the key event's way to the server,
    // the frame's transfer and the browser's decode and draw.
    let stages = |t: &Value| -> f64 {
        [
            "wait_ms",
            "read_ms",
            "transfer_ms",
            "histogram_ms",
            "render_ms",
            "encode_ms",
        ]
        .iter()
        .filter_map(|s| t[*s].as_f64())
        .sum()
    };
    let mut rest: Vec<f64> = roams
        .iter()
        .filter(|r| r["ms"].as_f64() == r["first_ms"].as_f64())
        .filter_map(|r| Some(r["ms"].as_f64()? - stages(&r["refined_timings"])))
        .collect();
    println!(
        "  refined frame = first frame (one render) in {} of {} roams; for those, key → drawn minus the server stages (event to the server, frame transfer, decode, draw): median {:.1} ms",
        rest.len(),
        roams.len(),
        median(&mut rest)
    );
    let status = js(c, "return document.getElementById('status').textContent + document.getElementById('roam').textContent;").await;
    println!("  status line: {}", status.as_str().unwrap_or(""));
    let shot = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-roam.png");
    std::fs::write(&shot, c.screenshot().await.unwrap()).unwrap();
    println!("  screenshot: {}", shot.display());
    common::assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}
