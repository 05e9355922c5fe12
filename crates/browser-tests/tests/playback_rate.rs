//! Playback rate measured in the browser (issue 13's goal: ≥ 15 steps/s in complete-frame
//! mode at the context level, 1024×768 interactive quality). `#[ignore]`d: a benchmark.
//!
//! ```text
//! VOLTILE_BENCH_STORE=target/bench-time/store VOLTILE_BENCH_DATASET=wave256x169 \
//!   cargo test --release -p voltile-browser-tests --test playback_rate -- --ignored --nocapture
//! ```
//!
//! The viewer plays the series as a user would: the rate chosen in its menu, complete-frame
//! mode, looping, through the Play button. Its playback log has each step's `set-time` → frame
//! drawn on the canvas, the moment it was drawn, the frame's server stages and its image scale.
//! The test plays without the lens, then with it, and prints steps/s over the steps played
//! after a warm-up of a few steps (the first frames load the first step and classify it),
//! the median and p90 of each step's latency and the median server stages.
//!
//! Environment: `VOLTILE_BENCH_STORE` (a store holding the series; without it a small wave
//! series is generated in a temporary one), `VOLTILE_BENCH_DATASET` (default: the generated
//! `wave`), `VOLTILE_BENCH_STEPS` (steps measured per run, default the series' length less
//! the warm-up, at most 160), `VOLTILE_BENCH_RATE` (the menu's rate, default 15),
//! `VOLTILE_BENCH_VIEW` (default 1024x768).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{browser, click, env_u64, js, settled_frame, start_server, wait_js};
use serde_json::{Value, json};
use std::time::Instant;
use voltile_core::{Dims, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec};
use voltile_server::Limits;
use voltile_store::Store;

/// Steps played before the measured ones.
const WARM_UP: u64 = 4;

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "benchmark: plays a time series in Chromium; run with --ignored --nocapture"]
async fn playback_rate_in_the_browser() {
    let _serial = common::serial().await;
    let view = std::env::var("VOLTILE_BENCH_VIEW").unwrap_or_else(|_| "1024x768".into());
    let rate = env_u64("VOLTILE_BENCH_RATE", 15);
    let tmp = tempfile::tempdir().unwrap();
    let root = std::env::var_os("VOLTILE_BENCH_STORE")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| tmp.path().to_path_buf());
    let name = std::env::var("VOLTILE_BENCH_DATASET").unwrap_or_else(|_| "wave".into());
    let store = Store::open(&root).unwrap();
    if store.info(&name).is_err() {
        let t0 = Instant::now();
        let mut spec = SynthSpec::new(SynthKind::Wave, Dims::new(128, 128, 128), VoxelType::F32);
        spec.steps = 24;
        let mut r = voltile_formats::synth::generator(&spec).unwrap();
        store
            .import(
                &name,
                r.as_mut(),
                &voltile_store::ImportOptions::default(),
                &voltile_store::NoProgress,
            )
            .unwrap();
        println!(
            "generated {name} (128³ f32 × 24 wave steps) into {} in {:.1} s",
            root.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    let info = store.info(&name).unwrap();
    drop(store);
    let steps = env_u64(
        "VOLTILE_BENCH_STEPS",
        info.time_steps.saturating_sub(WARM_UP),
    )
    .min(160);
    assert!(
        info.time_steps > WARM_UP && steps > 1,
        "{name} has {} steps: too few to measure playback",
        info.time_steps
    );
    let addr = start_server(&root, Limits::default()).await;
    let Some(br) = browser(1280, 900, false).await else {
        return;
    };
    let c = &br.c;
    c.goto(&format!("http://{addr}/?dataset={name}&view={view}"))
        .await
        .unwrap();
    settled_frame(c, 0).await;
    js(
        c,
        &format!(
            "for (const [id, v] of [['speed', '{rate}'], ['play-mode', 'complete'], ['repeat', 'loop']]) {{
               const e = document.getElementById(id); e.value = v; e.dispatchEvent(new Event('change'));
             }} return 1;"
        ),
    )
    .await;
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    println!(
        "playback in Chromium: {name} ({}×{}×{} {} × {} steps), view {view}, rate {rate} steps/s, complete frames; {cpu}, {} threads",
        info.dims.x,
        info.dims.y,
        info.dims.z,
        info.voxel_type,
        info.time_steps,
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!(
        "| run | steps/s | median ms per step | p90 ms | server stages, median ms | image scale, median |"
    );
    println!("|---|---:|---:|---:|---|---:|");
    for lens in [false, true] {
        let on = js(c, "return document.getElementById('lens-on').checked;").await;
        if on != json!(lens) {
            click(c, "lens-on").await;
            wait_js(
                c,
                "the lens switched",
                &format!("return (window.voltileTest.state().lens !== null) === {lens};"),
                |v| v == &json!(true),
            )
            .await;
        }
        let start = js(c, "return window.voltileTest.playback().steps;")
            .await
            .as_u64()
            .unwrap();
        click(c, "play").await;
        let want = start + WARM_UP + steps;
        let log = wait_js(
            c,
            &format!("{want} played steps"),
            &format!(
                "const p = window.voltileTest.playback(); return p.steps >= {want} ? p.log.slice(-{steps}) : null;"
            ),
            |v| v.is_array(),
        )
        .await;
        click(c, "play").await;
        wait_js(
            c,
            "playback paused",
            "return window.voltileTest.playback().on === false;",
            |v| v == &json!(true),
        )
        .await;
        let log = log.as_array().unwrap();
        let at: Vec<f64> = log.iter().filter_map(|e| e["at"].as_f64()).collect();
        let span_s = (at[at.len() - 1] - at[0]) / 1e3;
        let per_s = (at.len() - 1) as f64 / span_s;
        let take =
            |f: &dyn Fn(&Value) -> Option<f64>| -> Vec<f64> { log.iter().filter_map(f).collect() };
        let mut ms = take(&|e| e["ms"].as_f64());
        let mut stages = String::new();
        for s in ["read_ms", "render_ms", "encode_ms", "wait_ms"] {
            let mut v = take(&|e| e["timings"][s].as_f64());
            stages += &format!(
                "{}{} {:.1}",
                if stages.is_empty() { "" } else { ", " },
                s.trim_end_matches("_ms"),
                quantile(&mut v, 0.5)
            );
        }
        let mut scale = take(&|e| e["image_scale"].as_f64());
        println!(
            "| complete frames, {} | {per_s:.1} | {:.1} | {:.1} | {stages} | {:.2} |",
            if lens {
                "with the lens"
            } else {
                "context level only"
            },
            quantile(&mut ms.clone(), 0.5),
            quantile(&mut ms, 0.9),
            quantile(&mut scale, 0.5)
        );
    }
    common::assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}
