//! Scenes over real WebSockets: events applied once and broadcast to every client, frames
//! (interactive JPEG, then a refined PNG) with stage timings, and misuse — malformed events,
//! huge views, 1000 rapid events, clients that vanish mid-frame or never read — without
//! disturbing the other clients.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use futures_util::SinkExt;
use serde_json::json;
use std::time::Duration;
use voltile_protocol::{FrameFormat, decode_frame};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_are_applied_once_and_broadcast_to_all() {
    let s = start().await;
    let id = new_scene(s.addr, "blobs").await;
    let mut a = ws_connect(s.addr, &id).await;
    let mut b = ws_connect(s.addr, &id).await;
    let wa = ws_until(&mut a, "welcome").await;
    let wb = ws_until(&mut b, "welcome").await;
    assert_ne!(wa["client"], wb["client"]);
    assert_eq!(wa["state"], wb["state"]);
    let d0 = {
        let c = &wa["state"]["camera"];
        let e: Vec<f64> = (0..3).map(|i| c["eye"][i].as_f64().unwrap()).collect();
        let t: Vec<f64> = (0..3).map(|i| c["target"][i].as_f64().unwrap()).collect();
        ((e[0] - t[0]).powi(2) + (e[1] - t[1]).powi(2) + (e[2] - t[2]).powi(2)).sqrt()
    };
    ws_send(&mut a, json!({"type": "zoom", "factor": 2.0})).await;
    ws_send(&mut a, json!({"type": "move-lens", "delta": [1, 0, 0]})).await;
    for ws in [&mut a, &mut b] {
        let s1 = ws_until(ws, "state").await;
        assert_eq!(s1["rev"], 1);
        assert_eq!(s1["cause"], "zoom");
        assert_eq!(s1["from"], wa["client"]);
        let c = &s1["state"]["camera"];
        let e: Vec<f64> = (0..3).map(|i| c["eye"][i].as_f64().unwrap()).collect();
        let t: Vec<f64> = (0..3).map(|i| c["target"][i].as_f64().unwrap()).collect();
        let d = ((e[0] - t[0]).powi(2) + (e[1] - t[1]).powi(2) + (e[2] - t[2]).powi(2)).sqrt();
        assert!((d - d0 / 2.0).abs() < 1e-9 * d0);
        let s2 = ws_until(ws, "state").await;
        assert_eq!(s2["rev"], 2);
        assert_eq!(
            s2["state"]["lens"]["min"][0].as_u64().unwrap(),
            wa["state"]["lens"]["min"][0].as_u64().unwrap() + 1
        );
    }
    // HTTP sees the same state; events posted over HTTP reach the sockets.
    let g = get(s.addr, &format!("/api/scenes/{id}")).await.json();
    assert_eq!(g["rev"], 2);
    assert_eq!(g["clients"], 2);
    let r = request(
        s.addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        &[],
        json!([{"type": "set-shading", "enabled": true}, {"type": "set-time", "t": 0}])
            .to_string()
            .as_bytes(),
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["rev"], 4);
    let s3 = ws_until(&mut b, "state").await;
    assert_eq!(s3["rev"], 3);
    assert_eq!(s3["state"]["shading"], true);
    assert!(s3["from"].is_null());
}

async fn next_frame(ws: &mut Ws) -> (voltile_protocol::FrameHeader, Vec<u8>) {
    loop {
        match ws_next(ws).await {
            Incoming::Binary(b) => {
                let (h, img) = decode_frame(&b).unwrap();
                return (h, img.to_vec());
            }
            Incoming::Text(v) => assert_ne!(v["type"], "error", "{v}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_view_gets_an_interactive_frame_then_a_refined_one() {
    let s = start().await;
    let id = new_scene(s.addr, "blobs").await;
    let mut a = ws_connect(s.addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_send(&mut a, json!({"type": "view", "width": 96, "height": 64})).await;
    let (h1, img1) = next_frame(&mut a).await;
    assert_eq!((h1.width, h1.height), (96, 64));
    assert_eq!(h1.format, FrameFormat::Jpeg);
    assert!(!h1.refined);
    assert_eq!(&img1[..2], &[0xFF, 0xD8]);
    assert!(h1.timings.render_ms > 0.0);
    assert!(h1.timings.read_ms > 0.0, "first frame reads the context");
    let (h2, img2) = next_frame(&mut a).await;
    assert!(h2.refined);
    assert_eq!(h2.format, FrameFormat::Png);
    assert_eq!(h2.rev, h1.rev);
    assert_eq!(&img2[..4], b"\x89PNG");
    assert!(h2.seq > h1.seq);
    // A change gives a new frame of the new revision; the volumes now come from the cache.
    ws_send(
        &mut a,
        json!({"type": "orbit", "dx_degrees": 10.0, "dy_degrees": 0.0}),
    )
    .await;
    let (h3, _) = next_frame(&mut a).await;
    assert_eq!(h3.rev, 1);
    assert_eq!(h3.timings.read_ms, 0.0);
    // The lens histogram follows the lens when asked.
    ws_send(
        &mut a,
        json!({"type": "set-histogram-follows-lens", "enabled": true}),
    )
    .await;
    let hist = ws_until(&mut a, "lens-histogram").await;
    let n = hist["value_bins"].as_u64().unwrap() * hist["grad_bins"].as_u64().unwrap();
    assert_eq!(hist["log_counts"].as_array().unwrap().len() as u64, n);
    // Views off: no more frames, state still flows.
    ws_send(&mut a, json!({"type": "view", "width": 0, "height": 0})).await;
    ws_send(&mut a, json!({"type": "ping", "id": 42})).await;
    let p = ws_until(&mut a, "pong").await;
    assert_eq!(p["id"], 42);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_events_and_huge_views_get_error_messages() {
    let s = start().await;
    let id = new_scene(s.addr, "wave").await;
    let mut a = ws_connect(s.addr, &id).await;
    let mut b = ws_connect(s.addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_until(&mut b, "welcome").await;
    for bad in [
        "not json",
        "{\"type\": \"warp\"}",
        "{\"type\": \"zoom\", \"factor\": -2}",
        "{\"type\": \"set-time\", \"t\": 99}",
        "{\"type\": \"set-lens\", \"region\": {\"min\": [0,0,0], \"max\": [17,1,1]}}",
        "{\"type\": \"set-dataset\", \"dataset\": \"nope\"}",
        "{\"type\": \"view\", \"width\": 100000, \"height\": 100000}",
        "[1,2,3]",
    ] {
        a.send(tokio_tungstenite::tungstenite::Message::Text(bad.into()))
            .await
            .unwrap();
        let e = ws_until(&mut a, "error").await;
        assert!(!e["message"].as_str().unwrap().is_empty(), "{bad}");
    }
    a.send(tokio_tungstenite::tungstenite::Message::Binary(
        vec![1u8, 2, 3].into(),
    ))
    .await
    .unwrap();
    ws_until(&mut a, "error").await;
    // Nothing was applied; both connections work.
    ws_send(&mut a, json!({"type": "set-time", "t": 2})).await;
    for ws in [&mut a, &mut b] {
        let st = ws_until(ws, "state").await;
        assert_eq!(st["rev"], 1);
        assert_eq!(st["state"]["t"], 2);
    }
    // Switching dataset resets the state for it.
    ws_send(&mut b, json!({"type": "set-dataset", "dataset": "blobs"})).await;
    let st = ws_until(&mut a, "state").await;
    assert_eq!(st["state"]["dataset"], "blobs");
    assert_eq!(st["state"]["dims"]["x"], 80);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_thousand_rapid_events_are_all_applied() {
    let s = start().await;
    let id = new_scene(s.addr, "blobs").await;
    let mut a = ws_connect(s.addr, &id).await;
    let mut b = ws_connect(s.addr, &id).await;
    ws_until(&mut a, "welcome").await;
    let w = ws_until(&mut b, "welcome").await;
    ws_send(&mut b, json!({"type": "view", "width": 64, "height": 48})).await;
    let lens0 = w["state"]["lens"]["min"][2].as_u64().unwrap();
    let lens_size = w["state"]["lens"]["max"][2].as_u64().unwrap() - lens0;
    // 1000 moves along z alternating +1, -1 except every 10th is +1 twice: net +100 clamped.
    let mut expect = lens0 as i64;
    for i in 0..1000 {
        let d = if i % 2 == 0 { 1 } else { -1 };
        ws_send(&mut a, json!({"type": "move-lens", "delta": [0, 0, d]})).await;
        expect = (expect + d).clamp(0, 66 - lens_size as i64);
    }
    // `a` reads everything; `b` also renders and may lag, then catches up.
    let mut last = json!(null);
    while last["rev"] != 1000 {
        last = ws_until(&mut a, "state").await;
    }
    assert_eq!(last["state"]["lens"]["min"][2].as_i64().unwrap(), expect);
    let mut last_b = json!(null);
    while last_b["rev"] != 1000 {
        last_b = ws_until(&mut b, "state").await;
    }
    assert_eq!(last_b["state"], last["state"]);
    // Frames for b are coalesced: b settles on a refined frame of the final revision.
    loop {
        let (h, _) = next_frame(&mut b).await;
        if h.refined && h.rev == 1000 {
            break;
        }
    }
    let g = get(s.addr, &format!("/api/scenes/{id}")).await.json();
    assert_eq!(g["rev"], 1000);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vanishing_and_silent_clients_do_not_disturb_others() {
    let limits = voltile_server::Limits {
        send_timeout_ms: 300,
        ..test_limits()
    };
    let s = start_with(limits, None, true).await;
    let id = new_scene(s.addr, "blobs").await;
    // A client that asks for a big frame and disconnects at once (mid-render).
    for _ in 0..3 {
        let mut gone = ws_connect(s.addr, &id).await;
        ws_send(
            &mut gone,
            json!({"type": "view", "width": 800, "height": 600}),
        )
        .await;
        drop(gone);
    }
    // A client that asks for frames and never reads.
    let mut silent = ws_connect(s.addr, &id).await;
    ws_send(
        &mut silent,
        json!({"type": "view", "width": 1024, "height": 768}),
    )
    .await;
    // A normal client keeps working while events flow.
    let mut a = ws_connect(s.addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_send(&mut a, json!({"type": "view", "width": 64, "height": 48})).await;
    for i in 0..40 {
        ws_send(
            &mut a,
            json!({"type": "orbit", "dx_degrees": 3.0, "dy_degrees": 0.0}),
        )
        .await;
        if i % 10 == 0 {
            assert_eq!(get(s.addr, "/api/status").await.status, 200);
        }
    }
    loop {
        let (h, _) = next_frame(&mut a).await;
        if h.refined && h.rev == 40 {
            break;
        }
    }
    ws_send(&mut a, json!({"type": "ping", "id": 7})).await;
    ws_until(&mut a, "pong").await;
    // The vanished clients are detached (the silent one may still be attached or cut off).
    let mut clients = u64::MAX;
    for _ in 0..100 {
        clients = get(s.addr, &format!("/api/scenes/{id}")).await.json()["clients"]
            .as_u64()
            .unwrap();
        if clients <= 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(clients <= 2, "{clients} clients still attached");
    drop(silent);
}

/// Frames of revision `rev` until the refined one: (first, refined).
async fn frames_of_rev(
    ws: &mut Ws,
    rev: u64,
) -> (voltile_protocol::FrameHeader, voltile_protocol::FrameHeader) {
    let mut first = None;
    loop {
        let (h, _) = next_frame(ws).await;
        if h.rev != rev {
            continue;
        }
        if h.refined {
            return (first.unwrap_or(h.clone()), h);
        }
        first.get_or_insert(h);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_key_press_settles_and_refines_at_once_and_the_next_lens_is_prefetched() {
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path());
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = None;
    cfg.limits = voltile_server::Limits {
        // Longer than the test's timeout: a refinement that waited for quiet would never come.
        refine_after_ms: 600_000,
        // The context at level 1, so a lens is loaded at level 0.
        context_voxels: 50_000,
        ..test_limits()
    };
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let app = server.state().clone();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    let id = new_scene(addr, "blobs").await;
    let mut a = ws_connect(addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_send(&mut a, json!({"type": "view", "width": 64, "height": 48})).await;
    frames_of_rev(&mut a, 0).await;
    ws_send(
        &mut a,
        json!({"type": "set-lens", "region": {"min": [8, 8, 8], "max": [40, 40, 40]}}),
    )
    .await;
    let (f1, r1) = frames_of_rev(&mut a, 1).await;
    assert!(f1.settled);
    assert_eq!(f1.lens_level, Some(0));
    if f1.refined {
        // Settled at full quality: that frame is the final one.
        assert_eq!(
            (f1.seq, f1.format, f1.image_scale),
            (r1.seq, FrameFormat::Png, 1.0)
        );
    } else {
        assert!(r1.refined && !r1.settled);
    }
    assert!(f1.timings.read_ms > 0.0, "a new lens is read");
    ws_send(&mut a, json!({"type": "move-lens", "delta": [8, 0, 0]})).await;
    let (f2, _) = frames_of_rev(&mut a, 2).await;
    assert!(f2.settled);
    // After the move the next position in the same direction is prefetched.
    let next = voltile_core::Region::new([24, 8, 8], [56, 40, 40]);
    let t0 = std::time::Instant::now();
    while !app.frames.volumes().has_region("blobs", 0, 0, next) {
        assert!(
            t0.elapsed() < TIMEOUT,
            "the next lens position was not prefetched"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Once the user pauses after the final frame, the neighbours one step away are prefetched.
    let up = voltile_core::Region::new([16, 16, 8], [48, 48, 40]);
    while !app.frames.volumes().has_region("blobs", 0, 0, up) {
        assert!(
            t0.elapsed() < TIMEOUT,
            "the neighbouring lens position was not prefetched"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    ws_send(&mut a, json!({"type": "move-lens", "delta": [8, 0, 0]})).await;
    let (f3, _) = frames_of_rev(&mut a, 3).await;
    assert_eq!(
        f3.timings.read_ms, 0.0,
        "the prefetched lens is not read again"
    );
    assert_eq!(f3.timings.transfer_ms, 0.0);
    // A drag event is not settled (it waits for quiet, here longer than the test).
    ws_send(
        &mut a,
        json!({"type": "orbit", "dx_degrees": 5.0, "dy_degrees": 0.0}),
    )
    .await;
    loop {
        let (h, _) = next_frame(&mut a).await;
        if h.rev == 4 {
            assert!(!h.settled && !h.refined);
            break;
        }
    }
}

/// A server on the small test store with `limits`, and its shared state.
async fn start_roam(
    root: &std::path::Path,
    limits: voltile_server::Limits,
) -> (std::net::SocketAddr, voltile_server::AppState) {
    fill_store(root);
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root);
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = None;
    cfg.limits = limits;
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let app = server.state().clone();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    (addr, app)
}

/// Every frame until the refined frame of revision `last`.
async fn frames_until_refined(ws: &mut Ws, last: u64) -> Vec<voltile_protocol::FrameHeader> {
    let mut all = Vec::new();
    loop {
        let (h, _) = next_frame(ws).await;
        let done = h.refined && h.rev == last;
        all.push(h);
        if done {
            return all;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_settled_frame_at_full_quality_is_the_final_one() {
    let root = tempfile::tempdir().unwrap();
    let (addr, _app) = start_roam(
        root.path(),
        voltile_server::Limits {
            // Any full-quality frame of this tiny view fits: the settled frame is full quality
            // as soon as the controller has measured one frame.
            roam_budget_ms: 600_000,
            refine_after_ms: 600_000,
            context_voxels: 50_000,
            ..test_limits()
        },
    )
    .await;
    let id = new_scene(addr, "blobs").await;
    let mut a = ws_connect(addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_send(&mut a, json!({"type": "view", "width": 64, "height": 48})).await;
    frames_of_rev(&mut a, 0).await;
    ws_send(
        &mut a,
        json!({"type": "set-lens", "region": {"min": [8, 8, 8], "max": [40, 40, 40]}}),
    )
    .await;
    frames_of_rev(&mut a, 1).await;
    let mut rev = 1;
    for d in [[8, 0, 0], [0, 8, 0], [-8, 0, 0], [0, 0, 8]] {
        ws_send(&mut a, json!({"type": "move-lens", "delta": d})).await;
        rev += 1;
        // The next press only after this one's final frame: any second frame of this revision
        // would come before the next revision's.
        let frames = frames_until_refined(&mut a, rev).await;
        let mine: Vec<_> = frames.iter().filter(|h| h.rev == rev).collect();
        assert_eq!(
            mine.len(),
            1,
            "press {rev}: one frame, settled = final: {mine:?}"
        );
        let h = mine[0];
        assert!(h.settled && h.refined, "{h:?}");
        assert_eq!(h.format, FrameFormat::Png);
        assert_eq!((h.image_scale, h.samples_per_voxel), (1.0, 1.0));
        assert_eq!(h.lens_level, Some(0));
        assert!(h.timings.render_ms > 0.0, "it was rendered once: {h:?}");
        assert!(h.timings.encode_ms > 0.0);
    }
    // The next revision after these, while nothing is pending: no stray frame of an old one.
    ws_send(&mut a, json!({"type": "move-lens", "delta": [0, -8, 0]})).await;
    rev += 1;
    let frames = frames_until_refined(&mut a, rev).await;
    assert!(frames.iter().all(|h| h.rev == rev), "{frames:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_settled_frame_below_full_quality_is_followed_by_a_rendered_final_one() {
    let root = tempfile::tempdir().unwrap();
    let (addr, _app) = start_roam(
        root.path(),
        voltile_server::Limits {
            // Nothing fits: the settled frame takes the cheapest quality on the ladder.
            roam_budget_ms: 0,
            refine_after_ms: 600_000,
            context_voxels: 50_000,
            ..test_limits()
        },
    )
    .await;
    let id = new_scene(addr, "blobs").await;
    let mut a = ws_connect(addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_send(
        &mut a,
        json!({"type": "set-quality", "quality": {"adaptive": true, "target_ms": 0.001,
               "image_scale": 1.0, "samples_per_voxel": 2.0}}),
    )
    .await;
    ws_send(&mut a, json!({"type": "view", "width": 64, "height": 48})).await;
    ws_send(
        &mut a,
        json!({"type": "set-lens", "region": {"min": [8, 8, 8], "max": [40, 40, 40]}}),
    )
    .await;
    frames_until_refined(&mut a, 2).await;
    ws_send(&mut a, json!({"type": "move-lens", "delta": [8, 0, 0]})).await;
    let frames = frames_until_refined(&mut a, 3).await;
    let mine: Vec<_> = frames.iter().filter(|h| h.rev == 3).collect();
    assert_eq!(mine.len(), 2, "{mine:?}");
    let (s, f) = (mine[0], mine[1]);
    assert!(
        s.settled && !s.refined && s.format == FrameFormat::Jpeg,
        "{s:?}"
    );
    assert!(s.image_scale < 1.0 || s.samples_per_voxel < 2.0, "{s:?}");
    assert!(
        f.refined && !f.settled && f.format == FrameFormat::Png,
        "{f:?}"
    );
    assert_eq!((f.image_scale, f.samples_per_voxel), (1.0, 2.0));
    assert!(
        f.timings.render_ms > 0.0,
        "the final frame is a second render: {f:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drag_frame_at_full_quality_is_reused_as_the_final_one() {
    let root = tempfile::tempdir().unwrap();
    let (addr, _app) = start_roam(root.path(), test_limits()).await;
    let id = new_scene(addr, "blobs").await;
    let mut a = ws_connect(addr, &id).await;
    ws_until(&mut a, "welcome").await;
    // Not adaptive: every frame is at the scene's full quality.
    ws_send(
        &mut a,
        json!({"type": "set-quality", "quality": {"adaptive": false, "target_ms": 60.0,
               "image_scale": 1.0, "samples_per_voxel": 1.0}}),
    )
    .await;
    ws_send(&mut a, json!({"type": "view", "width": 64, "height": 48})).await;
    frames_until_refined(&mut a, 1).await;
    ws_send(
        &mut a,
        json!({"type": "orbit", "dx_degrees": 5.0, "dy_degrees": 0.0}),
    )
    .await;
    let frames = frames_until_refined(&mut a, 2).await;
    let mine: Vec<_> = frames.iter().filter(|h| h.rev == 2).collect();
    assert_eq!(mine.len(), 2, "{mine:?}");
    let (i, f) = (mine[0], mine[1]);
    assert!(
        !i.settled && !i.refined && i.format == FrameFormat::Jpeg,
        "{i:?}"
    );
    assert_eq!(i.image_scale, 1.0);
    assert!(i.timings.render_ms > 0.0);
    assert!(f.refined && f.format == FrameFormat::Png, "{f:?}");
    assert_eq!(
        f.timings.render_ms, 0.0,
        "the drag frame's pixels are reused: {f:?}"
    );
    assert!(f.timings.encode_ms > 0.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lens_prefetch_waits_while_a_frame_is_in_progress() {
    let root = tempfile::tempdir().unwrap();
    let (addr, app) = start_roam(
        root.path(),
        voltile_server::Limits {
            context_voxels: 50_000,
            ..test_limits()
        },
    )
    .await;
    let id = new_scene(addr, "blobs").await;
    let mut a = ws_connect(addr, &id).await;
    ws_until(&mut a, "welcome").await;
    ws_send(&mut a, json!({"type": "view", "width": 64, "height": 48})).await;
    frames_of_rev(&mut a, 0).await;
    ws_send(
        &mut a,
        json!({"type": "set-lens", "region": {"min": [8, 8, 8], "max": [40, 40, 40]}}),
    )
    .await;
    frames_of_rev(&mut a, 1).await;
    // A frame of some other view "in progress" for as long as the test says.
    let busy = app.frames.gate().enter();
    let yields = app.frames.gate().yields();
    ws_send(&mut a, json!({"type": "move-lens", "delta": [8, 0, 0]})).await;
    // Frames are not held up by the gate ...
    frames_of_rev(&mut a, 2).await;
    // ... but the prefetch of the next position is.
    let next = voltile_core::Region::new([24, 8, 8], [56, 40, 40]);
    let t0 = std::time::Instant::now();
    while app.frames.gate().yields() == yields {
        assert!(t0.elapsed() < TIMEOUT, "the prefetch never waited");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        !app.frames.volumes().has_region("blobs", 0, 0, next),
        "prefetched while a frame was in progress"
    );
    drop(busy);
    while !app.frames.volumes().has_region("blobs", 0, 0, next) {
        assert!(
            t0.elapsed() < TIMEOUT,
            "the prefetch did not resume after the frame"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

async fn start_on(root: &std::path::Path) -> std::net::SocketAddr {
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root);
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = None;
    cfg.limits = test_limits();
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    addr
}

/// Waits until the saved file of scene `id` holds revision `rev`.
async fn saved_rev(root: &std::path::Path, id: &str, rev: u64) -> serde_json::Value {
    let path = root.join("scenes").join(format!("{id}.json"));
    let t0 = std::time::Instant::now();
    loop {
        if let Ok(b) = std::fs::read(&path)
            && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&b)
            && v["rev"] == rev
        {
            return v;
        }
        assert!(
            t0.elapsed() < TIMEOUT,
            "scene {id} was not saved at rev {rev}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scenes_persist_across_restarts_and_corrupt_files_are_skipped() {
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path());
    let a = start_on(root.path()).await;
    let id = new_scene(a, "blobs").await;
    let other = new_scene(a, "wave").await;
    let r = request(
        a,
        "POST",
        &format!("/api/scenes/{id}/events"),
        &[],
        json!([{"type": "zoom", "factor": 1.5}, {"type": "move-lens", "delta": [2, 1, 0]},
               {"type": "set-shading", "enabled": true}])
        .to_string()
        .as_bytes(),
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let before = get(a, &format!("/api/scenes/{id}")).await.json();
    assert_eq!(before["rev"], 3);
    saved_rev(root.path(), &id, 3).await;
    saved_rev(root.path(), &other, 0).await;
    // DELETE removes the file.
    let r = request(a, "DELETE", &format!("/api/scenes/{other}"), &[], b"").await;
    assert_eq!(r.status, 200);
    assert!(
        !root
            .path()
            .join("scenes")
            .join(format!("{other}.json"))
            .exists()
    );
    // A corrupt file and one for a dataset that does not exist are skipped.
    let dir = root.path().join("scenes");
    std::fs::write(dir.join("s900.json"), b"{not json").unwrap();
    let mut ghost = saved_rev(root.path(), &id, 3).await;
    ghost["id"] = json!("s901");
    ghost["state"]["dataset"] = json!("gone");
    std::fs::write(dir.join("s901.json"), ghost.to_string()).unwrap();

    // A second server on the same store: the scene is back, same revision and state.
    let b = start_on(root.path()).await;
    let after = get(b, &format!("/api/scenes/{id}")).await;
    assert_eq!(
        after.status,
        200,
        "{}",
        String::from_utf8_lossy(&after.body)
    );
    let after = after.json();
    assert_eq!(after["rev"], before["rev"]);
    assert_eq!(after["state"], before["state"]);
    let list = get(b, "/api/scenes").await.json();
    let ids: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, vec![id.as_str()], "{list}");
    // Events continue from the saved revision; new scenes get fresh ids.
    let mut ws = ws_connect(b, &id).await;
    let w = ws_until(&mut ws, "welcome").await;
    assert_eq!(w["rev"], 3);
    ws_send(&mut ws, json!({"type": "zoom", "factor": 1.1})).await;
    assert_eq!(ws_until(&mut ws, "state").await["rev"], 4);
    let fresh = new_scene(b, "blobs").await;
    assert_ne!(fresh, id);
}

async fn post_events(addr: std::net::SocketAddr, id: &str, events: serde_json::Value) -> Resp {
    request(
        addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        &[("Content-Type", "application/json")],
        events.to_string().as_bytes(),
    )
    .await
}

/// The playback settings are scene state (every client and a saved scene know them), checked
/// like any event; the cached-steps route lists exactly the steps whose volumes a frame of the
/// scene has loaded.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn playback_is_scene_state_and_the_cached_steps_are_listed() {
    let s = start().await;
    let a = s.addr;
    let id = new_scene(a, "wave").await;
    let st = get(a, &format!("/api/scenes/{id}")).await.json();
    assert_eq!(
        st["state"]["playback"],
        json!({"playing": false, "mode": "complete", "rate": 5.0, "repeat": "loop"})
    );
    let play = json!({"type": "set-playback", "playback": {"playing": true, "mode": "fixed-rate", "rate": 12.0, "repeat": "bounce"}});
    assert_eq!(post_events(a, &id, play.clone()).await.status, 200);
    let st = get(a, &format!("/api/scenes/{id}")).await.json();
    assert_eq!(st["state"]["playback"], play["playback"]);
    for (rate, why) in [(0.0, "zero"), (-1.0, "negative"), (500.0, "over 120")] {
        let bad = json!({"type": "set-playback", "playback": {"playing": true, "rate": rate}});
        let r = post_events(a, &id, bad).await;
        assert_eq!(r.status, 422, "rate {why}: {}", r.error());
        assert!(r.error().contains("rate"), "{}", r.error());
    }
    let paused = json!({"type": "set-playback", "playback": {"playing": false}});
    assert_eq!(post_events(a, &id, paused).await.status, 200);

    // The steps the route lists now; a frame of the scene's current step.
    let cached = || async {
        let body = get(a, &format!("/api/scenes/{id}/cached-steps"))
            .await
            .json();
        assert_eq!(body["time_steps"], 3, "{body}");
        let steps: Vec<u64> = body["cached"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        steps
    };
    let frame = || async {
        let r = get(a, &format!("/api/scenes/{id}/frame?width=32&height=24")).await;
        assert_eq!(r.status, 200, "{}", r.error());
    };
    assert_eq!(cached().await, Vec::<u64>::new());
    frame().await;
    assert_eq!(cached().await, [0]);
    let r = post_events(a, &id, json!({"type": "set-time", "t": 2})).await;
    assert_eq!(r.status, 200);
    assert_eq!(cached().await, [0]);
    frame().await;
    assert_eq!(cached().await, [0, 2]);
    assert_eq!(get(a, "/api/scenes/nope/cached-steps").await.status, 404);
}

/// Deleting a scene tells its attached clients and closes their sockets (they used to stay
/// open on a scene that no longer existed, waiting for changes that never came).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deleting_a_scene_closes_its_clients() {
    use futures_util::StreamExt;
    let s = start().await;
    let id = new_scene(s.addr, "blobs").await;
    let mut ws = ws_connect(s.addr, &id).await;
    ws_until(&mut ws, "welcome").await;
    let r = request(s.addr, "DELETE", &format!("/api/scenes/{id}"), &[], b"").await;
    assert_eq!(r.status, 200, "{}", r.error());
    let e = ws_until(&mut ws, "error").await;
    assert!(
        e["message"].as_str().unwrap().contains("was removed"),
        "{e}"
    );
    let closed = tokio::time::timeout(TIMEOUT, async {
        loop {
            match ws.next().await {
                None | Some(Err(_)) => return None,
                Some(Ok(tokio_tungstenite::tungstenite::Message::Close(f))) => return f,
                Some(Ok(_)) => {}
            }
        }
    })
    .await
    .expect("the socket closes");
    let f = closed.expect("a close frame");
    assert_eq!(u16::from(f.code), 1001);
    assert_eq!(f.reason.as_str(), "scene removed");
}

/// `reset-camera` takes a scene back to the camera it started with — the dataset's first
/// camera, which follows its orientation (a feet-first head: superior is −z, so the camera's
/// up points down the voxel z axis), not the plain front of the box.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reset_camera_returns_to_the_first_camera_of_an_oriented_dataset() {
    let s = start().await;
    let vol =
        voltile_core::Volume::<i16>::from_fn(voltile_core::Dims::new(24, 20, 16), |x, y, z| {
            ((x + y + z) % 7) as i16 * 100
        });
    let space = voltile_core::Space {
        frame: voltile_core::Frame::Ras,
        directions: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        ..voltile_core::Space::default()
    };
    let mut r = voltile_formats::memory::MemoryReader::new(
        vol.into(),
        voltile_core::Spacing::default(),
        "feet-first head",
    )
    .with_space(space);
    s.store()
        .import(
            "feet-first",
            &mut r,
            &voltile_store::ImportOptions::default(),
            &voltile_store::NoProgress,
        )
        .unwrap();
    let id = new_scene(s.addr, "feet-first").await;
    let first = get(s.addr, &format!("/api/scenes/{id}")).await.json()["state"]["camera"].clone();
    assert!(first["up"][2].as_f64().unwrap() < -0.9, "{first}");
    events(s.addr, &id, json!([{"type": "orbit", "dx_degrees": 40.0, "dy_degrees": 10.0}, {"type": "zoom", "factor": 1.5}])).await;
    let moved = get(s.addr, &format!("/api/scenes/{id}")).await.json()["state"]["camera"].clone();
    assert_ne!(moved, first);
    events(s.addr, &id, json!([{"type": "reset-camera"}])).await;
    let back = get(s.addr, &format!("/api/scenes/{id}")).await.json()["state"]["camera"].clone();
    assert_eq!(back, first);
}

/// `copy_of` makes an independent scene from another's current state; a missing scene is a
/// 404 and a dataset beside it a 400.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scene_copy_starts_from_the_state_of_the_other_and_stays_apart() {
    let s = start().await;
    let a = new_scene(s.addr, "blobs").await;
    let post = |body: serde_json::Value| {
        let addr = s.addr;
        async move { post_json(addr, "/api/scenes", &body).await }
    };
    events(
        s.addr,
        &a,
        json!([{"type": "set-shading", "enabled": true}, {"type": "zoom", "factor": 2.0}]),
    )
    .await;
    let r = post(json!({"copy_of": a, "events": [{"type": "set-mode", "mode": {"mode": "mip"}}]}))
        .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let b = r.json()["id"].as_str().unwrap().to_string();
    assert_ne!(a, b);
    let sa = get(s.addr, &format!("/api/scenes/{a}")).await.json()["state"].clone();
    let sb = get(s.addr, &format!("/api/scenes/{b}")).await.json()["state"].clone();
    assert_eq!(sb["camera"], sa["camera"]);
    assert_eq!(sb["shading"], true);
    assert_eq!(sb["mode"]["mode"], "mip");
    assert_eq!(sa["mode"]["mode"], "composite");
    events(s.addr, &b, json!([{"type": "zoom", "factor": 2.0}])).await;
    let sa2 = get(s.addr, &format!("/api/scenes/{a}")).await.json()["state"].clone();
    assert_eq!(
        sa2["camera"], sa["camera"],
        "the copy's changes stay in the copy"
    );
    let r = post(json!({"copy_of": "s9999"})).await;
    assert_eq!(r.status, 404, "{}", r.error());
    let r = post(json!({"copy_of": a, "dataset": "wave"})).await;
    assert_eq!(r.status, 400, "{}", r.error());
    assert!(r.error().contains("copy_of"), "{}", r.error());
}

/// Posts scene events to scene `id` over HTTP; they must be taken.
async fn events(addr: std::net::SocketAddr, id: &str, events: serde_json::Value) {
    let r = post_json(addr, &format!("/api/scenes/{id}/events"), &events).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
}
