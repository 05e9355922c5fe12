//! The walls of `voltile serve --wall FILE`, whose tiles browsers show (`wall.html`): the tiles'
//! pictures are their rectangles of one render of the wall's whole virtual frame (mullions left
//! out), the tiles of a revision go out together, a tile asking for the next revision waits for
//! it, and every bad request names what was wrong.
#![allow(clippy::unwrap_used)]

mod common;

use common::{TIMEOUT, get, new_scene, post_json, start_config};
use serde_json::json;
use std::time::{Duration, Instant};

const WALL: &str =
    "ranks = 2\n[grid]\ncolumns = 2\nrows = 1\ntile_width = 40\ntile_height = 36\nmullion_x = 6\n";

/// RGB pixels of a PNG.
fn rgb(png: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut d = png::Decoder::new(std::io::Cursor::new(png))
        .read_info()
        .unwrap();
    let mut buf = vec![0; d.output_buffer_size().unwrap()];
    let info = d.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// A server that shows the wall `two` ([`WALL`], read from its file), and a scene of the blobs.
async fn serve_two() -> (common::TestServer, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("two.toml");
    std::fs::write(&path, WALL).unwrap();
    let wall = voltile_cluster::read_wall(&path).unwrap();
    let s = start_config(true, |cfg| {
        cfg.walls.insert("two".into(), wall);
    })
    .await;
    let id = new_scene(s.addr, "blobs").await;
    (s, id)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn browser_tiles_are_their_part_of_the_wall_and_go_out_together() {
    let (s, id) = serve_two().await;

    let w = get(s.addr, "/api/walls/two").await;
    assert_eq!(w.status, 200);
    let w = w.json();
    assert_eq!(
        (w["frame_width"].clone(), w["frame_height"].clone()),
        (json!(86), json!(36))
    );
    let ids: Vec<&str> = w["tiles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["r0c0", "r0c1"]);
    assert_eq!(w["tiles"][1]["x"], json!(46));
    let list = get(s.addr, "/api/walls").await.json();
    assert_eq!(list.as_array().unwrap().len(), 1);

    // The truth: the whole virtual frame in one render.
    let full = get(
        s.addr,
        &format!("/api/scenes/{id}/frame?width=86&height=36&format=png"),
    )
    .await;
    assert_eq!(full.status, 200);
    let (fw, _, full) = rgb(&full.body);
    let addr = s.addr;
    let tile = |t: &str, q: &str| {
        let path = format!("/api/walls/two/tiles/{t}/frame?scene={id}{q}");
        async move { get(addr, &path).await }
    };
    // Both tiles asked at once: each is its rectangle of the whole frame, and they go out
    // together.
    let (a, b) = tokio::join!(tile("r0c0", ""), tile("r0c1", ""));
    for (r, x0) in [(&a, 0usize), (&b, 46)] {
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(r.header("x-voltile-rev"), Some("0"));
        assert_eq!(r.header("x-voltile-synced"), Some("true"));
        let (w, h, px) = rgb(&r.body);
        assert_eq!((w, h), (40, 36));
        for y in 0..36usize {
            let row = &px[y * 120..(y + 1) * 120];
            let want = &full[(y * fw as usize + x0) * 3..(y * fw as usize + x0 + 40) * 3];
            assert_eq!(row, want, "tile at x {x0}, row {y}");
        }
    }

    // Asking for the revision after 0 waits for the next change; the other tile, showing but
    // not asking, holds it back for the barrier's wait at most, then it goes out alone.
    let id2 = id.clone();
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(400)).await;
        let ev = json!({"type": "orbit", "dx_degrees": 20.0, "dy_degrees": 0.0});
        post_json(addr, &format!("/api/scenes/{id2}/events"), &ev).await;
    });
    let t0 = Instant::now();
    let next = tokio::time::timeout(TIMEOUT, tile("r0c0", "&after=0"))
        .await
        .unwrap();
    let waited = t0.elapsed();
    assert_eq!(next.status, 200);
    assert_eq!(next.header("x-voltile-rev"), Some("1"));
    assert_eq!(next.header("x-voltile-synced"), Some("false"));
    assert!(waited >= Duration::from_millis(350), "{waited:?}");
    assert_ne!(
        rgb(&next.body).2,
        rgb(&a.body).2,
        "the orbit changed the picture"
    );

    // Bad requests name what was wrong.
    let r = get(
        s.addr,
        &format!("/api/walls/nope/tiles/r0c0/frame?scene={id}"),
    )
    .await;
    assert_eq!(r.status, 404);
    assert!(
        r.error().contains("no wall \"nope\"") && r.error().contains("two"),
        "{}",
        r.error()
    );
    let r = tile("r9c9", "").await;
    assert_eq!(r.status, 404);
    assert!(r.error().contains("r0c0, r0c1"), "{}", r.error());
    let r = get(s.addr, "/api/walls/two/tiles/r0c0/frame").await;
    assert_eq!(r.status, 400);
    assert!(r.error().contains("scene"), "{}", r.error());
    let r = tile("r0c0", "&after=soon").await;
    assert_eq!(r.status, 400);
    assert!(r.error().contains("after"), "{}", r.error());
    let r = get(s.addr, "/api/walls/two/tiles/r0c0/frame?scene=999").await;
    assert_eq!(r.status, 404);
}

/// While the scene changes, a wall's browser tiles get drafts, all at one interactive quality;
/// a tile showing a draft gets its refined picture once the scene is quiet (the tile's part of
/// one render of the virtual frame), and a revision on a quiet wall comes refined at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn browser_tiles_show_drafts_while_the_scene_moves_and_refine_when_it_rests() {
    let (s, id) = serve_two().await;
    let addr = s.addr;
    let event = |ev: serde_json::Value| {
        let path = format!("/api/scenes/{id}/events");
        async move { assert_eq!(post_json(addr, &path, &ev).await.status, 200) }
    };
    // A frame time no frame meets: every draft is at the controller's lowest quality.
    event(
        json!({"type": "set-quality", "quality": {"adaptive": true, "target_ms": 0.001,
        "image_scale": 1.0, "samples_per_voxel": 1.0}}),
    )
    .await;
    let tile = |t: &str, q: String| {
        let path = format!("/api/walls/two/tiles/{t}/frame?scene={id}{q}");
        async move { get(addr, &path).await }
    };
    let both = |q: String| async move { tokio::join!(tile("r0c0", q.clone()), tile("r0c1", q)) };
    let look = |r: &common::Resp| {
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        (
            r.header("x-voltile-rev").unwrap().parse::<u64>().unwrap(),
            r.header("x-voltile-refined").unwrap().to_string(),
            r.header("x-voltile-synced").unwrap().to_string(),
        )
    };
    // A quiet wall: the first pictures are refined.
    let (a, b) = both(String::new()).await;
    let rev = look(&a).0;
    assert_eq!(look(&a), (rev, "true".into(), "true".into()));
    assert_eq!(look(&b), (rev, "true".into(), "true".into()));

    // Two events before the tiles ask: the scene moves, so both tiles get a draft of the
    // newest revision.
    let orbit = json!({"type": "orbit", "dx_degrees": 20.0, "dy_degrees": 0.0});
    event(orbit.clone()).await;
    event(orbit.clone()).await;
    let (a, b) = both(format!("&after={rev}")).await;
    let moved = rev + 2;
    assert_eq!(look(&a), (moved, "false".into(), "true".into()));
    assert_eq!(look(&b), (moved, "false".into(), "true".into()));

    // Quiet now: asked for with draft=true, the same revision refined, after the quiet time.
    let t0 = Instant::now();
    let (ra, rb) = both(format!("&after={moved}&draft=true")).await;
    assert!(
        t0.elapsed() >= Duration::from_millis(140),
        "{:?}",
        t0.elapsed()
    );
    assert_eq!(look(&ra), (moved, "true".into(), "true".into()));
    assert_eq!(look(&rb), (moved, "true".into(), "true".into()));
    let full = get(
        addr,
        &format!("/api/scenes/{id}/frame?width=86&height=36&format=png"),
    )
    .await;
    let (fw, _, full) = rgb(&full.body);
    for (r, draft, x0) in [(&ra, &a, 0usize), (&rb, &b, 46)] {
        let (w, h, px) = rgb(&r.body);
        assert_eq!((w, h), (40, 36));
        for y in 0..36usize {
            let want = &full[(y * fw as usize + x0) * 3..(y * fw as usize + x0 + 40) * 3];
            assert_eq!(
                &px[y * 120..(y + 1) * 120],
                want,
                "refined tile at x {x0}, row {y}"
            );
        }
        assert_ne!(
            rgb(&draft.body).2,
            px,
            "the draft equals the refined picture"
        );
    }

    // A draft whose scene moves on while it waits: the newer revision, a draft again.
    let events = format!("/api/scenes/{id}/events");
    let later = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(50)).await;
        post_json(addr, &events, &orbit).await.status
    });
    let r = tile("r0c0", format!("&after={moved}&draft=true")).await;
    assert_eq!(later.await.unwrap(), 200);
    assert_eq!(look(&r).0, moved + 1);
    assert_eq!(look(&r).1, "false");
    // And a bad draft flag is named.
    let r = tile("r0c0", "&after=1&draft=maybe".into()).await;
    assert_eq!(r.status, 400);
    assert!(r.error().contains("draft"), "{}", r.error());
}

/// A wall master attached to a scene (`voltile wall --scene`) reports each frame's stage times
/// per rank; the scene's JSON shows the latest report of each attached master, a bad report
/// is refused with what was wrong, and the report goes when its master detaches.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wall_masters_stage_times_show_on_the_scene() {
    use common::{ws_connect, ws_send, ws_until};
    let s = start_config(true, |_| {}).await;
    let id = new_scene(s.addr, "blobs").await;
    let mut ws = ws_connect(s.addr, &id).await;
    let welcome = ws_until(&mut ws, "welcome").await;
    let rank = |r: u64, render: f64| {
        json!({"rank": r, "read_ms": 2.5, "transfer_ms": 0.5, "render_ms": render,
               "encode_ms": 4.0, "sync_ms": 0.25, "present_ms": 1.0})
    };
    let status = json!({"wall": "2x2", "frame": 3, "rev": 1, "refined": true,
        "image_scale": 1.0, "samples_per_voxel": 1.0, "frame_ms": 40.0,
        "slowest_frame_ms": 36.0, "event_to_present_ms": 42.0,
        "ranks": [rank(0, 30.0), rank(1, 33.0)]});
    ws_send(&mut ws, json!({"type": "wall-status", "status": status})).await;
    // Messages are handled in order: once the pong is back, the status is in.
    ws_send(&mut ws, json!({"type": "ping", "id": 9})).await;
    ws_until(&mut ws, "pong").await;
    let scene = get(s.addr, &format!("/api/scenes/{id}")).await.json();
    let walls = scene["walls"].as_array().unwrap();
    assert_eq!(walls.len(), 1, "{scene}");
    assert_eq!(walls[0]["client"], welcome["client"]);
    assert_eq!(walls[0]["status"], status);
    assert!(walls[0]["age_s"].as_f64().unwrap() < TIMEOUT.as_secs_f64());

    // A time that is not one: refused, named, and the last good status stays.
    let mut bad = status.clone();
    bad["ranks"][1]["render_ms"] = json!(-4.0);
    ws_send(&mut ws, json!({"type": "wall-status", "status": bad})).await;
    let e = ws_until(&mut ws, "error").await;
    let m = e["message"].as_str().unwrap();
    assert!(
        m.contains("wall-status") && m.contains("rank 1 render_ms -4"),
        "{m}"
    );
    let scene = get(s.addr, &format!("/api/scenes/{id}")).await.json();
    assert_eq!(scene["walls"][0]["status"], status);

    // The master detaches: its status goes.
    drop(ws);
    let start = Instant::now();
    loop {
        let scene = get(s.addr, &format!("/api/scenes/{id}")).await.json();
        if scene["walls"].as_array().unwrap().is_empty() {
            break;
        }
        assert!(
            start.elapsed() < TIMEOUT,
            "the status outlived its client: {scene}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
