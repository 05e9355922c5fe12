//! `voltile wall` in one process (no MPI): the real binary renders every tile of a wall file
//! for a saved scene, and each tile's PNG equals its rectangle of one `voltile render` of the
//! wall's whole virtual frame, bit for bit (mullions excluded); the stereo modes are what they
//! say against renders of each eye (which differ horizontally only); bad wall files stop it with one error naming the field.
#![allow(clippy::unwrap_used)]

mod wall_common;

use wall_common::*;

fn run_wall(
    d: &Data,
    wall: &std::path::Path,
    scene: &std::path::Path,
    frames: &str,
) -> std::path::PathBuf {
    let dir = d.dir.path().join(frames);
    let out = ok(&[
        "wall",
        s(wall),
        "--scene-file",
        s(scene),
        "--frames",
        s(&dir),
        "--store",
        s(&d.store),
    ]);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        log.contains("wall rank 0/1: presented revision 7 as frame 0000"),
        "{log}"
    );
    dir
}

#[test]
fn tiles_of_a_wall_equal_the_full_frame_for_perspective_and_orthographic_cameras() {
    let d = data();
    for ortho in [false, true] {
        let scene = scene(&d, if ortho { "ortho" } else { "persp" }, ortho);
        // A 2×2 wall with mullions and a 3×1 wall with mullions between the columns.
        for (name, g) in [("2x2", (2, 2, 48, 36, 6, 4)), ("3x1", (3, 1, 30, 64, 5, 0))] {
            let (c, r, tw, th, mx, my) = g;
            let wall = wall_file(&d, name, &grid(c, r, tw, th, mx, my, "mono"));
            let frames = run_wall(&d, &wall, &scene, &format!("{name}-{ortho}"));
            let full = render_full(&d, &scene, c * tw + (c - 1) * mx, r * th + (r - 1) * my);
            assert_eq!(assert_grid_stitches(&frames, &full, g), (c * r) as usize);
        }
    }
}

#[test]
fn stereo_modes_are_made_of_the_eyes() {
    let d = data();
    let scene = scene(&d, "persp", false);
    let (w, h) = (80, 60);
    let mono = render_full(&d, &scene, w, h);
    let one = |mode: &str, extra: &str, name: &str| {
        let wall = wall_file(
            &d,
            name,
            &format!("{}{extra}", grid(1, 1, w, h, 0, 0, mode)),
        );
        Image::read(&run_wall(&d, &wall, &scene, name).join("tile-r0c0/frame_0000.png"))
    };
    // Zero eye separation: each eye is exactly the mono picture.
    let flat = "[stereo]\neye_separation = 0\n";
    assert!(
        one("left", flat, "left0") == mono,
        "a left eye at separation 0 is not mono"
    );
    assert!(
        one("right", flat, "right0") == mono,
        "a right eye at separation 0 is not mono"
    );
    // A passive pair: two projectors on the same screen, one rank.
    let pair = wall_file(
        &d,
        "pair",
        &format!(
            "[[tile]]\nid = \"l\"\nwidth = {w}\nheight = {h}\nx = 0\ny = 0\nmode = \"left\"\n[[tile]]\nid = \"r\"\nwidth = {w}\nheight = {h}\nx = 0\ny = 0\nmode = \"right\"\n[stereo]\neye_separation = 0.05\n"
        ),
    );
    let frames = run_wall(&d, &pair, &scene, "pair");
    let left = Image::read(&frames.join("tile-l/frame_0000.png"));
    let right = Image::read(&frames.join("tile-r/frame_0000.png"));
    assert!(left != right, "the eyes see the same picture");
    assert!(left != mono && right != mono);
    assert!(left.lit() > 100 && right.lit() > 100);
    // Parallel view axes: the eyes differ horizontally, never vertically, so each row shows
    // something in one eye exactly when it does in the other.
    let rows_lit = |im: &Image| -> Vec<bool> {
        (0..h)
            .map(|y| (0..w).any(|x| im.pixel(x, y)[..3].iter().any(|&c| c > 40)))
            .collect()
    };
    assert_eq!(
        rows_lit(&left),
        rows_lit(&right),
        "the eyes differ vertically"
    );
    assert!(
        rows_lit(&left).iter().any(|&r| !r),
        "every row is lit: a vacuous check"
    );
    let two_rows_down: Vec<bool> = [false, false]
        .into_iter()
        .chain(rows_lit(&left))
        .take(h as usize)
        .collect();
    assert_ne!(
        two_rows_down,
        rows_lit(&left),
        "the check misses a 2-row shift"
    );
    // Anaglyph: red from the left eye, green and blue from the right.
    let sep = "[stereo]\neye_separation = 0.05\n";
    let ana = one("anaglyph", sep, "anaglyph");
    for y in 0..h {
        for x in 0..w {
            let (a, l, r) = (ana.pixel(x, y), left.pixel(x, y), right.pixel(x, y));
            assert_eq!(
                (a[0], a[1], a[2], a[3]),
                (l[0], r[1], r[2], l[3].max(r[3])),
                "anaglyph pixel ({x}, {y})"
            );
        }
    }
    // Side by side: each eye squeezed into its half, pairs of columns averaged (halves up).
    let sbs = one("side-by-side", sep, "sbs");
    for (eye, x0) in [(&left, 0), (&right, w / 2)] {
        for y in 0..h {
            for x in 0..w / 2 {
                let (p, q) = (eye.pixel(2 * x, y), eye.pixel(2 * x + 1, y));
                let mean: Vec<u8> = (0..4)
                    .map(|c| (p[c] as u16 + q[c] as u16).div_ceil(2) as u8)
                    .collect();
                assert_eq!(
                    sbs.pixel(x0 + x, y).to_vec(),
                    mean,
                    "side-by-side ({}, {y})",
                    x0 + x
                );
            }
        }
    }
}

#[test]
fn bad_walls_and_scenes_stop_with_one_error_naming_them() {
    let d = data();
    let scene = scene(&d, "persp", false);
    let frames = d.dir.path().join("bad-frames");
    let fails = |wall: &std::path::Path, scene: &std::path::Path| -> String {
        wall_fails(&[
            s(wall),
            "--scene-file",
            s(scene),
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
        ])
    };
    let bad_mode = wall_file(&d, "bad-mode", &grid(2, 1, 20, 20, 0, 0, "holographic"));
    let err = fails(&bad_mode, &scene);
    assert!(
        err.contains("bad-mode.toml: grid.mode: unknown stereo mode \"holographic\""),
        "{err}"
    );
    let overlap = wall_file(
        &d,
        "overlap",
        "[[tile]]\nid = \"a\"\nwidth = 20\nheight = 20\nx = 0\ny = 0\n[[tile]]\nid = \"b\"\nwidth = 20\nheight = 20\nx = 10\ny = 10\n",
    );
    let err = fails(&overlap, &scene);
    assert!(
        err.contains("overlap.toml: tile[1] (id \"b\"): overlaps tile \"a\""),
        "{err}"
    );
    let good = wall_file(&d, "good", &grid(2, 1, 20, 20, 0, 0, "mono"));
    let missing = d.dir.path().join("no-such-scene.json");
    let err = fails(&good, &missing);
    assert!(err.contains("no-such-scene.json"), "{err}");
    assert!(!frames.exists(), "a failed wall presented frames");
}

/// `voltile wall` with one error line and a non-zero exit, nothing rendered.
fn wall_fails(args: &[&str]) -> String {
    let out = voltile().arg("wall").args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "should fail: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(
        err.lines().filter(|l| l.starts_with("error:")).count(),
        1,
        "{err}"
    );
    err
}

/// `--scene URL`: a scene the server does not have, a server that accepts but never answers,
/// and an address that is not a scene's each stop the wall with one clear error, in bounded
/// time (the test's own guard: the connect timeout).
#[test]
fn a_scene_url_that_leads_nowhere_stops_the_wall() {
    let d = data();
    let wall = wall_file(&d, "good", &grid(2, 1, 20, 20, 0, 0, "mono"));
    let frames = d.dir.path().join("never");
    let server = serve(&d.store);
    let common = ["--frames", s(&frames), "--store", s(&d.store)];
    let url = format!("http://{}/?scene=nope", server.addr);
    let mut args = vec![s(&wall), "--scene", &url];
    args.extend(common);
    let err = wall_fails(&args);
    assert!(
        err.contains(&format!(
            "cannot attach to the scene at ws://{}/ws/scene/nope: the server answered 404 Not Found",
            server.addr
        )),
        "{err}"
    );

    // Accepts connections (the kernel's backlog) but never answers the handshake.
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("ws://{}/ws/scene/x", silent.local_addr().unwrap());
    let mut args = vec![s(&wall), "--scene", &url, "--connect-timeout", "1"];
    args.extend(common);
    let err = wall_fails(&args);
    assert!(err.contains("cannot attach to the scene at"), "{err}");
    drop(silent);

    let mut args = vec![s(&wall), "--scene", "ftp://h:1/x"];
    args.extend(common);
    let err = wall_fails(&args);
    assert!(err.contains("the scheme must be ws or http"), "{err}");
    assert!(!frames.exists(), "a failed wall presented frames");
}

/// A turntable (`--turntable`): every revision is presented in order, at the interactive
/// quality the adaptive controller picks while the scene changes (a quiet wall's first frame
/// at full quality), then refined up the progressive sequence; the master logs each frame with
/// its quality and stage timings, and the last frame is one render of the final state.
#[test]
fn a_changing_scene_is_presented_revision_by_revision_and_ends_refined() {
    let d = data();
    let scene = scene(&d, "persp", false);
    // A target frame time no frame meets: the controller picks its cheapest interactive
    // quality while the scene turns.
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
    doc["state"]["quality"]["target_ms"] = 0.001.into();
    std::fs::write(&scene, doc.to_string()).unwrap();
    let wall = wall_file(&d, "2x1", &grid(2, 1, 40, 30, 4, 0, "mono"));
    let frames = d.dir.path().join("turn");
    let out = ok(&[
        "wall",
        s(&wall),
        "--scene-file",
        s(&scene),
        "--turntable",
        "3",
        "--frames",
        s(&frames),
        "--store",
        s(&d.store),
    ]);
    let log = String::from_utf8_lossy(&out.stderr);
    let seq = presented_by_rank(&log, 1).remove(0);
    let revs: Vec<u64> = seq.iter().map(|&(r, _)| r).collect();
    // Revision 7 (the file's) and three turns of 120°, each at least once, in order.
    let mut distinct = revs.clone();
    distinct.dedup();
    assert_eq!(distinct, vec![7, 8, 9, 10], "{log}");
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(frames.join("wall-timings.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), seq.len());
    assert_eq!(
        lines[0]["refined"], true,
        "a quiet wall's first frame is full quality"
    );
    let last = lines.last().unwrap();
    assert_eq!(
        (last["rev"].as_u64(), &last["refined"]),
        (Some(10), &true.into())
    );
    for l in &lines {
        let q = (
            l["image_scale"].as_f64().unwrap(),
            l["samples_per_voxel"].as_f64().unwrap(),
        );
        assert!(q.0 > 0.0 && q.0 <= 1.0 && q.1 > 0.0, "{l}");
        assert_eq!(
            l["refined"].as_bool(),
            Some(q.0 == 1.0 && q.1 == 1.0),
            "{l}"
        );
        assert_eq!(l["ranks"].as_array().unwrap().len(), 1);
    }
    assert!(log.contains("wall frame 0000 revision 7 (full"), "{log}");
    // While it turns, the interactive quality; once it stops, refined up the progressive
    // sequence: half resolution, then full.
    let q: Vec<(u64, f64, f64)> = lines
        .iter()
        .map(|l| {
            let f = |k: &str| l[k].as_f64().unwrap();
            (
                l["rev"].as_u64().unwrap(),
                f("image_scale"),
                f("samples_per_voxel"),
            )
        })
        .collect();
    assert_eq!(
        q,
        vec![
            (7, 1.0, 1.0),
            (8, 0.25, 0.5),
            (9, 0.25, 0.5),
            (10, 0.25, 0.5),
            (10, 0.5, 1.0),
            (10, 1.0, 1.0)
        ],
        "{log}"
    );

    // The final state: the scene file's, turned three times by 120°.
    let text = std::fs::read_to_string(&scene).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut st: voltile_protocol::SceneState =
        serde_json::from_value(doc["state"].clone()).unwrap();
    for _ in 0..3 {
        st.apply(&voltile_protocol::SceneEvent::Orbit {
            dx_degrees: 120.0,
            dy_degrees: 0.0,
        })
        .unwrap();
    }
    doc["state"] = serde_json::to_value(&st).unwrap();
    let turned = d.dir.path().join("turned.json");
    std::fs::write(&turned, doc.to_string()).unwrap();
    let full = render_full(&d, &turned, 2 * 40 + 4, 30);
    let (_, frame) = *seq.last().unwrap();
    assert_grid_frame_stitches(&frames, frame, &full, (2, 1, 40, 30, 4, 0));
}

/// The wall's ranks read the store over HTTP from a server's `/zarr/` export (`--store
/// http://…/zarr/`, as on a cluster whose display nodes do not hold the data): every tile
/// equals its rectangle of the full frame rendered from the local store.
#[test]
fn a_wall_reads_its_store_over_http() {
    let d = data();
    let scene = scene(&d, "persp", false);
    let server = serve(&d.store);
    let url = format!("http://{}/zarr/", server.addr);
    let g = (2, 2, 48, 36, 6, 4);
    let wall = wall_file(&d, "2x2-http", &grid(2, 2, 48, 36, 6, 4, "mono"));
    let frames = d.dir.path().join("over-http");
    let out = ok(&[
        "wall",
        s(&wall),
        "--scene-file",
        s(&scene),
        "--frames",
        s(&frames),
        "--store",
        &url,
    ]);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("presented revision 7 as frame 0000"), "{log}");
    let full = render_full(&d, &scene, 2 * 48 + 6, 2 * 36 + 4);
    assert_eq!(assert_grid_stitches(&frames, &full, g), 4);

    // The same as `--data http://HOST:PORT` (the server's address; its `/zarr/` export).
    let frames = d.dir.path().join("over-data");
    let data_url = format!("http://{}", server.addr);
    ok(&[
        "wall",
        s(&wall),
        "--scene-file",
        s(&scene),
        "--frames",
        s(&frames),
        "--data",
        &data_url,
    ]);
    assert_eq!(assert_grid_stitches(&frames, &full, g), 4);

    // A scene of a dataset the data server does not have: one error naming it, no frame.
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
    doc["state"]["dataset"] = "not-served".into();
    let elsewhere = d.dir.path().join("elsewhere.json");
    std::fs::write(&elsewhere, doc.to_string()).unwrap();
    let frames = d.dir.path().join("not-served");
    let err = wall_fails(&[
        s(&wall),
        "--scene-file",
        s(&elsewhere),
        "--frames",
        s(&frames),
        "--data",
        &data_url,
    ]);
    assert!(
        err.contains(&format!(
            "no dataset named \"not-served\" in the store at {data_url}/zarr/"
        )),
        "{err}"
    );
    assert!(!frames.exists(), "a wall without its data presented frames");
}
