//! API tests over real sockets for the scene-based view routes of `voltile-server`
//! (`crates/server/src/views.rs`): slice images, probes and 2D histograms, checked against the
//! synthetic generator's own values, the request's sizes and voxel counts, plus their errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{blobs_spec, fill_store, http_async as http, start_server};
use serde_json::{Value, json};
use voltile_formats::synth::voxel_value;
use voltile_server::Limits;

async fn setup() -> (tempfile::TempDir, std::net::SocketAddr, String) {
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let limits = Limits {
        max_image_pixels: 1 << 20,
        ..Limits::default()
    };
    let addr = start_server(root.path(), limits).await;
    let r = http(addr, "POST", "/api/scenes", Some(r#"{"dataset": "blobs"}"#)).await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["id"].as_str().unwrap().to_string();
    (root, addr, id)
}

/// Width and height from a PNG's IHDR chunk.
fn png_size(b: &[u8]) -> (u32, u32) {
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "a PNG signature");
    assert_eq!(&b[12..16], b"IHDR");
    let be = |o: usize| u32::from_be_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
    (be(16), be(20))
}

fn error_text(r: &common::Reply) -> String {
    r.json()["error"].as_str().unwrap_or("").to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slice_route_renders_png_at_the_scene_level_and_refuses_bad_requests() {
    let (_root, addr, id) = setup().await;
    let r = http(addr, "GET", &format!("/api/scenes/{id}/slice?axis=z"), None).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("content-type"), Some("image/png"));
    // Default size: the context level's voxels (64³ fits the context budget: level 0).
    assert_eq!(png_size(&r.body), (64, 64));
    assert_eq!(r.header("x-voltile-rev"), Some("0"));
    assert_eq!(
        r.header("x-voltile-index"),
        Some("32"),
        "the scene's slice point"
    );
    assert_eq!(r.header("x-voltile-level"), Some("0"));
    for (axis, q) in [
        ("x", "index=3&width=40&height=30"),
        ("y", "color=gray&window=10&center=100&width=17&height=9"),
    ] {
        let r = http(
            addr,
            "GET",
            &format!("/api/scenes/{id}/slice?axis={axis}&{q}"),
            None,
        )
        .await;
        assert_eq!(
            r.status,
            200,
            "{axis}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let (w, h) = png_size(&r.body);
        assert!(
            q.contains(&format!("width={w}")) && q.contains(&format!("height={h}")),
            "{axis}: {w}×{h}"
        );
    }
    // The revision header follows the scene.
    let e = http(
        addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        Some(r#"{"type": "set-slices", "slices": {"x": 1, "y": 2, "z": 5}}"#),
    )
    .await;
    assert_eq!(e.status, 200);
    let r = http(addr, "GET", &format!("/api/scenes/{id}/slice?axis=z"), None).await;
    assert_eq!(r.header("x-voltile-rev"), Some("1"));
    assert_eq!(r.header("x-voltile-index"), Some("5"));
    for (q, status, says) in [
        ("", 400, "axis"),
        ("axis=w", 400, "axis"),
        ("axis=z&index=64", 422, "outside"),
        ("axis=z&color=gray&window=0", 400, "window"),
        ("axis=z&color=pink", 400, "color"),
        ("axis=z&width=2000&height=2000", 413, "max_image_pixels"),
        ("axis=z&width=-3", 400, "width"),
    ] {
        let r = http(addr, "GET", &format!("/api/scenes/{id}/slice?{q}"), None).await;
        assert_eq!(
            r.status,
            status,
            "{q}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert!(error_text(&r).contains(says), "{q}: {}", error_text(&r));
    }
    let r = http(addr, "GET", "/api/scenes/nope/slice?axis=z", None).await;
    assert_eq!(r.status, 404);
    assert!(error_text(&r).contains("nope"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn probe_of_a_voxel_returns_the_generated_value() {
    let (_root, addr, id) = setup().await;
    let spec = blobs_spec();
    for v in [[10u64, 20, 30], [0, 0, 0], [63, 63, 63], [32, 40, 8]] {
        let r = http(
            addr,
            "GET",
            &format!("/api/scenes/{id}/probe?voxel={},{},{}", v[0], v[1], v[2]),
            None,
        )
        .await;
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let j = r.json();
        assert_eq!(j["hit"], json!(true));
        assert_eq!(j["voxel"], json!(v));
        assert_eq!(
            j["world"],
            json!([v[0] as f64 + 0.5, v[1] as f64 + 0.5, v[2] as f64 + 0.5])
        );
        assert_eq!(
            j["value"].as_f64().unwrap(),
            voxel_value(&spec, v[0], v[1], v[2], 0),
            "{v:?}"
        );
        assert_eq!(j["rev"], json!(0));
    }
    for (q, status) in [
        ("voxel=64,0,0", 422),
        ("voxel=1,2", 400),
        ("voxel=a,b,c", 400),
        // Well-formed but impossible here (no pixel, a pixel outside the view): 422.
        ("", 422),
        ("x=1&y=1&width=0&height=10", 400),
        ("x=20&y=1&width=10&height=10", 422),
        ("x=1&y=1&width=10&height=10&opacity=2", 400),
    ] {
        let r = http(addr, "GET", &format!("/api/scenes/{id}/probe?{q}"), None).await;
        assert_eq!(
            r.status,
            status,
            "{q}: {}",
            String::from_utf8_lossy(&r.body)
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn probe_of_a_pixel_hits_the_face_the_camera_looks_at() {
    let (_root, addr, id) = setup().await;
    // Looking straight down at the top face through an opaque transfer function: the centre
    // pixel's ray stops in the top layer of voxels (z = 63) above the centre.
    let events = json!([
        {"type": "set-camera", "camera": {"eye": [32.0, 32.0, 200.0], "target": [32.0, 32.0, 32.0], "up": [0.0, 1.0, 0.0]}},
        {"type": "set-tf", "tf": {"domain": [0.0, 255.0], "points": [{"value": 0.0, "rgba": [1.0, 1.0, 1.0, 1.0]}, {"value": 255.0, "rgba": [1.0, 1.0, 1.0, 1.0]}]}},
    ]);
    let r = http(
        addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        Some(&events.to_string()),
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let r = http(
        addr,
        "GET",
        &format!("/api/scenes/{id}/probe?x=50.5&y=50.5&width=101&height=101"),
        None,
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    assert_eq!(j["hit"], json!(true), "{j}");
    let v: Vec<u64> = j["voxel"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect();
    assert_eq!(v[2], 63, "the top layer: {j}");
    assert!(
        v[0].abs_diff(32) <= 1 && v[1].abs_diff(32) <= 1,
        "above the centre: {j}"
    );
    assert_eq!(
        j["value"].as_f64().unwrap(),
        voxel_value(&blobs_spec(), v[0], v[1], v[2], 0)
    );
    assert_eq!(j["source"], json!("context"));
    let w = j["world"].as_array().unwrap();
    assert!(
        (w[2].as_f64().unwrap() - 64.0).abs() < 1.0,
        "the hit lies on the top face: {j}"
    );
    assert_eq!(j["rev"], json!(2));
    // The corner pixel looks past the volume.
    let r = http(
        addr,
        "GET",
        &format!("/api/scenes/{id}/probe?x=0.5&y=0.5&width=101&height=101"),
        None,
    )
    .await;
    assert_eq!(
        r.json()["hit"],
        json!(false),
        "{}",
        String::from_utf8_lossy(&r.body)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn histogram_route_covers_the_dataset_or_the_lens_with_the_asked_gradient_axis() {
    let (_root, addr, id) = setup().await;
    let count = |j: &Value| {
        j["total"].as_u64().unwrap()
            + j["outside"].as_u64().unwrap()
            + j["non_finite"].as_u64().unwrap()
    };
    let r = http(
        addr,
        "GET",
        &format!("/api/scenes/{id}/histogram?bins=64&gbins=32&gmin=0&gmax=20"),
        None,
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    assert_eq!(
        (j["value_bins"].as_u64(), j["grad_bins"].as_u64()),
        (Some(64), Some(32))
    );
    assert_eq!(
        (j["grad_min"].as_f64(), j["grad_max"].as_f64()),
        (Some(0.0), Some(20.0))
    );
    assert_eq!(j["counts"].as_array().unwrap().len(), 64 * 32);
    assert_eq!(count(&j), 64 * 64 * 64, "every voxel is counted once");
    assert_eq!(j["selection"]["level"], json!(0));
    // The lens region (the default lens: a quarter of each axis, centred).
    let r = http(
        addr,
        "GET",
        &format!("/api/scenes/{id}/histogram?source=lens"),
        None,
    )
    .await;
    let j = r.json();
    assert_eq!(
        j["selection"]["region"],
        json!("24,24,24:40,40,40"),
        "{}",
        j["selection"]
    );
    assert_eq!(count(&j), 16 * 16 * 16);
    assert!(j["grad_max"].as_f64().unwrap() > 0.0);
    // It follows the lens.
    let e = http(
        addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        Some(r#"{"type": "move-lens", "delta": [8, 0, -16]}"#),
    )
    .await;
    assert_eq!(e.status, 200);
    let j = http(
        addr,
        "GET",
        &format!("/api/scenes/{id}/histogram?source=lens"),
        None,
    )
    .await
    .json();
    assert_eq!(j["selection"]["lens"], json!("32,24,8:48,40,24"), "{j}");
    assert_eq!(j["selection"]["region"], json!("32,24,8:48,40,24"));
    assert_eq!(count(&j), 16 * 16 * 16);
    for (q, status) in [
        ("gmin=5&gmax=1", 422),
        ("gmin=1", 422),
        ("source=moon", 400),
        ("level=1", 422),
        ("bins=0", 400),
    ] {
        let r = http(
            addr,
            "GET",
            &format!("/api/scenes/{id}/histogram?{q}"),
            None,
        )
        .await;
        assert_eq!(
            r.status,
            status,
            "{q}: {}",
            String::from_utf8_lossy(&r.body)
        );
    }
    let e = http(
        addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        Some(r#"{"type": "set-lens", "region": null}"#),
    )
    .await;
    assert_eq!(e.status, 200);
    let r = http(
        addr,
        "GET",
        &format!("/api/scenes/{id}/histogram?source=lens"),
        None,
    )
    .await;
    assert_eq!(r.status, 422);
    assert!(error_text(&r).contains("no lens"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_documents_the_view_routes() {
    let (_root, addr, _id) = setup().await;
    let doc = http(addr, "GET", "/api/openapi.json", None).await.json();
    for p in [
        "/api/scenes/{id}/slice",
        "/api/scenes/{id}/oblique",
        "/api/scenes/{id}/probe",
        "/api/scenes/{id}/histogram",
    ] {
        assert!(
            doc["paths"][p]["get"]["summary"].is_string(),
            "{p} documented"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oblique_route_renders_an_rgba_plane_and_refuses_bad_planes() {
    let (_root, addr, id) = setup().await;
    let plane = "center=32,32,32&normal=1,1,0&up=0,0,1&extent=110";
    let r = http(
        addr,
        "GET",
        &format!("/api/scenes/{id}/oblique?{plane}&width=96&height=48"),
        None,
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(png_size(&r.body), (96, 48));
    assert_eq!(
        r.body[25], 6,
        "colour type 6: RGBA (transparent off the volume)"
    );
    for (q, status) in [
        ("normal=1,0,0&up=0,0,1&extent=10", 400),
        ("center=1,2&normal=1,0,0&up=0,0,1&extent=10", 400),
        // A degenerate plane is well-formed but impossible: 422.
        ("center=1,2,3&normal=0,0,0&up=0,0,1&extent=10", 422),
        ("center=1,2,3&normal=0,0,1&up=0,0,1&extent=10", 422),
        ("center=1,2,3&normal=1,0,0&up=0,0,1&extent=0", 400),
        (
            "center=1,2,3&normal=1,0,0&up=0,0,1&extent=10&width=2000&height=2000",
            413,
        ),
    ] {
        let r = http(addr, "GET", &format!("/api/scenes/{id}/oblique?{q}"), None).await;
        assert_eq!(
            r.status,
            status,
            "{q}: {}",
            String::from_utf8_lossy(&r.body)
        );
    }
}
