//! End-to-end test of the web pages in headless Chromium: the server runs in-process over a
//! generated dataset, chromedriver drives the browser, and the checks read the viewer canvas's
//! pixels back through JavaScript (`getImageData`). Without Chromium / chromedriver the test
//! prints a skip notice and passes, unless `VOLTILE_REQUIRE_BROWSER=1`, where it fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{
    assert_no_console_errors, browser, fill_store, grid_difference, js, js_async, mouse_drag,
    pixels, settled_frame, start_server, start_server_with, test_limits, wait_js, workspace_root,
};
use fantoccini::Locator;
use fantoccini::key::Key;
use serde_json::{Value, json};
use std::path::Path;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn viewer_and_editor_in_headless_chromium() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1200, 800, false).await else {
        return;
    };
    let c = &br.c;

    // 1. The viewer creates a scene for the dataset and shows a frame.
    c.goto(&format!("{base}/?dataset=blobs")).await.unwrap();
    let first = settled_frame(c, 0).await;
    let url = c.current_url().await.unwrap();
    let scene = url
        .query_pairs()
        .find(|(k, _)| k == "scene")
        .map(|(_, v)| v.to_string())
        .expect("the viewer URL names its scene");
    let before = pixels(c).await;
    assert!(
        before["n"].as_u64().unwrap() > 100,
        "the first frame is not blank: {before}"
    );
    // The three slice panels loaded their slices.
    wait_js(
        c,
        "three slices",
        "return window.voltileTest.slices().loads;",
        |v| v.as_u64().unwrap_or(0) >= 3,
    )
    .await;
    // Every module the page loaded was preloaded by index.html, and every preload was used.
    let modules = js(
        c,
        "const path = (u) => new URL(u, location.href).pathname;
         const pre = [...document.querySelectorAll('link[rel=modulepreload]')].map((l) => path(l.href)).sort();
         const used = [...new Set(performance.getEntriesByType('resource').map((e) => path(e.name)))]
           .filter((p) => p.endsWith('.js') && p !== '/errors.js').sort();
         return {pre, used};",
    )
    .await;
    assert_eq!(
        modules["pre"], modules["used"],
        "index.html's modulepreload list = the modules loaded"
    );
    assert!(modules["used"].as_array().unwrap().len() > 10, "{modules}");

    // 2. Rotating with a mouse drag changes the picture.
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    mouse_drag(c, &canvas, (-120.0, 0.0), 8, (30.0, 4.0)).await;
    let rev0 = first["rev"].as_u64().unwrap();
    let rotated = settled_frame(c, rev0 + 1).await;
    let after = pixels(c).await;
    let d = grid_difference(&before, &after);
    assert!(
        d > 0.05,
        "the drag did not change the picture (relative difference {d})"
    );

    // 3. Roaming the lens with the keyboard brings a new frame and moves the lens.
    let lens = |v: &Value| v["min"][0].as_u64();
    let lens_before = c
        .execute("return window.voltileTest.state().lens;", vec![])
        .await
        .unwrap();
    let frames_before = rotated["frames"].as_u64().unwrap();
    canvas.send_keys(&Key::Right.to_string()).await.unwrap();
    let roamed = settled_frame(c, rotated["rev"].as_u64().unwrap() + 1).await;
    assert!(roamed["frames"].as_u64().unwrap() > frames_before);
    let lens_after = c
        .execute("return window.voltileTest.state().lens;", vec![])
        .await
        .unwrap();
    assert!(
        lens(&lens_after) > lens(&lens_before),
        "the arrow key moved the lens to +x: {lens_before} → {lens_after}"
    );
    let grey = pixels(c).await;

    // 4. A click in the axial panel moves the coronal and sagittal slices (and only those).
    let loads = |v: &Value| v["loads"].as_u64().unwrap_or(0);
    let probe =
        "const v = window.voltileTest; return {loads: v.slices().loads, s: v.state().slices};";
    let s0 = c.execute(probe, vec![]).await.unwrap();
    let axial = c.find(Locator::Id("slice-z")).await.unwrap();
    mouse_drag(c, &axial, (30.0, -30.0), 0, (0.0, 0.0)).await;
    let s1 = wait_js(c, "the other two slices to reload", probe, |v| {
        loads(v) >= loads(&s0) + 2 && v["s"] != s0["s"]
    })
    .await;
    let pos = |v: &Value, k: &str| v["s"][k].as_u64().unwrap();
    assert!(
        pos(&s1, "x") > pos(&s0, "x"),
        "click right of the crosshair: x grows {s0} → {s1}"
    );
    assert!(
        pos(&s1, "y") < pos(&s0, "y"),
        "click above the crosshair: y shrinks (rows run down)"
    );
    assert_eq!(
        pos(&s1, "z"),
        pos(&s0, "z"),
        "the axial panel's own slice stays"
    );

    // 5. The editor, in a second window on the same scene, adds an opaque red widget; the
    //    viewer's picture turns red.
    let viewer = c.window().await.unwrap();
    let w = c.new_window(false).await.unwrap();
    c.switch_to_window(w.handle).await.unwrap();
    c.goto(&format!("{base}/tf.html?scene={scene}"))
        .await
        .unwrap();
    wait_js(
        c,
        "the editor and its histogram",
        "const e = window.voltileTest; return !!(e && e.ready() && e.histogram());",
        |v| v == &json!(true),
    )
    .await;
    c.execute(
        "const d = window.voltileTest.tf().domain; const g = window.voltileTest.histogram().gmax;
         window.voltileTest.addWidget({value_range: [d[0] + 0.15 * (d[1] - d[0]), d[1]],
           gradient_range: [0, g], color: [1, 0, 0], opacity: 1}); return true;",
        vec![],
    )
    .await
    .unwrap();
    // Drag the widget's top bar to the left: it moves to lower values, and the edit is sent.
    let sent0 = c
        .execute("return window.voltileTest.sent();", vec![])
        .await
        .unwrap();
    let b = wait_js(
        c,
        "the widget box",
        "return window.voltileTest.widgetBox(0);",
        |v| v.is_object(),
    )
    .await;
    let f = |k: &str| b[k].as_f64().unwrap();
    let hist = c.find(Locator::Id("hist")).await.unwrap();
    let at = (
        ((f("x0") + f("x1")) / 2.0 - f("w") / 2.0).round(),
        (f("y0") + 3.0 - f("h") / 2.0).round(),
    );
    mouse_drag(c, &hist, at, 5, (-10.0, 0.0)).await;
    let moved = wait_js(
        c,
        "the moved widget to be sent",
        "const e = window.voltileTest; return {sent: e.sent(), w: e.tf().widgets[0], d: e.tf().domain};",
        |v| v["sent"].as_u64() > sent0.as_u64(),
    )
    .await;
    let d = moved["d"].as_array().unwrap();
    let lo = moved["w"]["value_range"][0].as_f64().unwrap();
    let d0 = d[0].as_f64().unwrap();
    let d1 = d[1].as_f64().unwrap();
    assert!(
        lo < d0 + 0.14 * (d1 - d0) && lo > d0,
        "dragging the top bar left moved the widget to lower values: {moved}"
    );
    assert_no_console_errors(c, "editor").await;
    c.switch_to_window(viewer).await.unwrap();
    let st = wait_js(
        c,
        "the widget in the viewer's scene state",
        &format!("const w = window.voltileTest.state().tf.widgets; return w.length > 0 && w[0].value_range[0] < {lo} + 1e-9 ? window.voltileTest.scene().rev : null;"),
        |v| v.is_u64(),
    )
    .await;
    settled_frame(c, st.as_u64().unwrap()).await;
    let red = pixels(c).await;
    let ratio = |p: &Value| p["r"].as_f64().unwrap() / p["g"].as_f64().unwrap().max(1.0);
    assert!(
        ratio(&grey) < 1.2,
        "before the widget the picture is grey: {}",
        ratio(&grey)
    );
    assert!(
        ratio(&red) > 1.8,
        "after the red widget the picture is reddish: r/g = {}",
        ratio(&red)
    );

    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// The first look, with no click: the CT head phantom (i16 Hounsfield units) opened in the
/// viewer shows a shaded head from the front through the default transfer function (the `ct`
/// preset, named by the menu), in skin tones, not a grey fog. The screenshot goes under the target's
/// tmp dir, and to docs/viewer.png (the README's picture) when that is missing or
/// VOLTILE_UPDATE_SCREENSHOT=1, so a test run leaves the tree clean.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn first_look_at_a_ct_head_needs_no_click() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    {
        let store = voltile_store::Store::open(root.path()).unwrap();
        let mut r = voltile_formats::synth_ct::generator(
            voltile_formats::synth_ct::CtPhantom::Head,
            voltile_core::Dims::new(160, 160, 160),
        )
        .unwrap();
        store
            .import(
                "ct-head",
                r.as_mut(),
                &voltile_store::ImportOptions::default(),
                &voltile_store::NoProgress,
            )
            .unwrap();
    }
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1400, 900, false).await else {
        return;
    };
    let c = &br.c;
    c.goto(&format!("{base}/?dataset=ct-head")).await.unwrap();
    settled_frame(c, 0).await;
    wait_js(
        c,
        "three slices",
        "return window.voltileTest.slices().loads;",
        |v| v.as_u64().unwrap_or(0) >= 3,
    )
    .await;
    let tones = js(
        c,
        r#"const c = document.getElementById('canvas');
           const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
           let lit = 0, warm = 0, grey = 0, n = 0;
           for (let o = 0; o < d.length; o += 8) {
             const [r, g, b] = [d[o], d[o + 1], d[o + 2]]; n++;
             if (r + g + b <= 60) continue;
             lit++;
             if (r > b + 15) warm++;
             if (Math.abs(r - g) < 6 && Math.abs(g - b) < 6) grey++;
           }
           return {lit: lit / n, warm: warm / Math.max(lit, 1), grey: grey / Math.max(lit, 1),
                   preset: document.getElementById('preset').value};"#,
    )
    .await;
    let png = c.screenshot().await.unwrap();
    std::fs::write(
        Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer.png"),
        &png,
    )
    .unwrap();
    let doc = workspace_root().join("docs").join("viewer.png");
    if !doc.exists() || std::env::var("VOLTILE_UPDATE_SCREENSHOT").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(doc.parent().unwrap()).unwrap();
        std::fs::write(&doc, &png).unwrap();
    }
    let f = |k: &str| tones[k].as_f64().unwrap();
    // About 5 % of the 3D view's pixels at 1400×900 (the translucent skin's faint edges are
    // under the threshold); an empty or fogged view is 0 or 1.
    assert!(f("lit") > 0.04, "the head fills part of the view: {tones}");
    assert!(f("warm") > 0.5, "skin tones, not a grey fog: {tones}");
    assert_eq!(
        tones["preset"], "ct",
        "the menu names the first look's preset"
    );
    // The status line speaks plainly: no "level 1/0", no zero stages, no "0.0 fps" at rest.
    let status = wait_js(
        c,
        "the status line at rest",
        "return document.getElementById('status').textContent;",
        |v| v.as_str().is_some_and(|s| s.contains("idle")),
    )
    .await;
    let status = status.as_str().unwrap();
    println!("status line at rest: {status}");
    assert!(
        status.contains("sharp") && status.contains("resolution"),
        "{status}"
    );
    assert!(
        !status.contains(" 0.0") && !status.contains("level 1/0") && !status.contains("fps"),
        "{status}"
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// The page as one tile of a wall: `?tile=x,y,full_width,full_height&eye=` go into the view
/// message (the server checks the tile against its frame), and the probe casts the ray of the
/// tile's pixel in the whole virtual frame.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn viewer_as_one_tile_of_a_wall() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1200, 800, false).await else {
        return;
    };
    let c = &br.c;
    // The top-right quarter of a 640×480 frame, left eye.
    c.goto(&format!(
        "{base}/?dataset=blobs&view=320x240&tile=320,0,640,480&eye=left"
    ))
    .await
    .unwrap();
    let f = settled_frame(c, 0).await;
    let view = js(c, "return window.voltileTest.view();").await;
    assert_eq!(
        view,
        json!({"width": 320, "height": 240, "tile": {"x": 320, "y": 0, "full_width": 640, "full_height": 480}, "eye": "left"}),
        "{f}"
    );
    let header = js(c, "return window.voltileTest.frame().header;").await;
    assert_eq!(
        (header["width"].as_u64(), header["height"].as_u64()),
        (Some(320), Some(240)),
        "frames of the tile's size: {header}"
    );
    let status = js(c, "return document.getElementById('status').textContent;").await;
    assert!(
        !status.as_str().unwrap().contains('⚠'),
        "the server took the tile: {status}"
    );
    // Hovering near the tile's bottom-left corner probes the ray of that pixel of the whole
    // frame: the same answer as the probe route gives for the full frame's pixel.
    let (fx, fy) = (0.1, 0.9);
    let scene = js(c, "return window.voltileTest.scene().id;").await;
    let n0 = js(c, "return window.voltileTest.probe().count;").await;
    js(
        c,
        &format!(
            "const c = document.getElementById('canvas'); const r = c.getBoundingClientRect();
             c.dispatchEvent(new PointerEvent('pointermove', {{pointerType: 'mouse', bubbles: true,
               clientX: r.left + {fx} * r.width, clientY: r.top + {fy} * r.height}})); return 1;"
        ),
    )
    .await;
    let tile_probe = wait_js(
        c,
        "the tile's probe",
        &format!("const p = window.voltileTest.probe(); return p.count > {n0} ? p.last : null;"),
        |v| v.is_object(),
    )
    .await;
    let (x, y) = (320.0 + fx * 320.0, fy * 240.0);
    let truth = common::http_async(
        addr,
        "GET",
        &format!(
            "/api/scenes/{}/probe?x={x:.1}&y={y:.1}&width=640&height=480",
            scene.as_str().unwrap()
        ),
        None,
    )
    .await
    .json();
    assert_eq!(
        tile_probe["hit"],
        json!(true),
        "the ray near the frame's centre hits the blobs: {tile_probe}"
    );
    assert_eq!(
        (&tile_probe["voxel"], tile_probe["value"].as_f64()),
        (&truth["voxel"], truth["value"].as_f64()),
        "tile probe = the full frame's probe at ({x}, {y}): {tile_probe} vs {truth}"
    );
    assert_no_console_errors(c, "viewer (tile)").await;

    // A tile that does not fit its frame: the server's refusal shows in the status line.
    c.goto(&format!(
        "{base}/?scene={}&view=320x240&tile=400,0,640,480",
        scene.as_str().unwrap()
    ))
    .await
    .unwrap();
    wait_js(
        c,
        "the server's refusal of the tile",
        "return document.getElementById('status').textContent;",
        |v| {
            v.as_str()
                .is_some_and(|s| s.contains("does not lie inside its virtual frame"))
        },
    )
    .await;
    // A malformed tile parameter: the page says what is wrong and shows the whole frame.
    c.goto(&format!(
        "{base}/?scene={}&tile=1,2",
        scene.as_str().unwrap()
    ))
    .await
    .unwrap();
    settled_frame(c, 0).await;
    let status = js(c, "return document.getElementById('status').textContent;").await;
    assert!(
        status
            .as_str()
            .unwrap()
            .contains("?tile=1,2: expected x,y,full_width,full_height"),
        "{status}"
    );
    assert_eq!(
        js(c, "return window.voltileTest.view().tile || null;").await,
        Value::Null
    );
    assert_no_console_errors(c, "viewer (bad tile)").await;
    br.c.clone().close().await.unwrap();
}

/// The wall page's canvas (tile r0c1 of a 2×1 wall of 64×48 tiles, 8 px mullion) against its
/// columns 72..136 of one render of the virtual frame (136 × 48) of `scene`, decoded by the
/// same browser: the largest channel difference, the lit channels, the canvas's bytes.
async fn tile_against_the_wall(c: &fantoccini::Client, scene: &str) -> Value {
    js_async(
        c,
        &format!(
            "const r = await fetch('/api/scenes/{scene}/frame?width=136&height=48&format=png');
             const bmp = await createImageBitmap(await r.blob());
             const o = new OffscreenCanvas(136, 48); const og = o.getContext('2d'); og.drawImage(bmp, 0, 0);
             const want = og.getImageData(72, 0, 64, 48).data;
             const cv = document.getElementById('tile');
             const got = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
             let most = 0, lit = 0;
             for (let i = 0; i < want.length; i++) {{ most = Math.max(most, Math.abs(want[i] - got[i])); if (i % 4 < 3 && want[i] > 40) lit++; }}
             return {{most, lit, n: got.length}};"
        ),
    )
    .await
}

/// A tile of a wall of `voltile serve --wall`, shown by `wall.html` in Chromium, has the pixels
/// of its rectangle of one render of the wall's whole virtual frame (the truth, decoded by the
/// same browser), behind its mullion; after a scene event it shows the next revision. A page
/// without its parameters, or of a tile the wall lacks, says so.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wall_tile_in_a_browser_shows_its_part_of_the_wall() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let path = root.path().join("two.toml");
    std::fs::write(
        &path,
        "ranks = 2\n[grid]\ncolumns = 2\nrows = 1\ntile_width = 64\ntile_height = 48\nmullion_x = 8\n",
    )
    .unwrap();
    let wall = voltile_cluster::read_wall(&path).unwrap();
    let addr = start_server_with(root.path(), test_limits(), |cfg| {
        cfg.walls.insert("two".into(), wall);
    })
    .await;
    let base = format!("http://{addr}");
    let Some(br) = browser(800, 600, false).await else {
        return;
    };
    let c = &br.c;
    // A scene, made by the viewer.
    c.goto(&format!("{base}/?dataset=blobs")).await.unwrap();
    settled_frame(c, 0).await;
    let scene = js(c, "return window.voltileTest.scene().id;").await;
    let scene = scene.as_str().unwrap().to_string();

    c.goto(&format!(
        "{base}/wall.html?wall=two&tile=r0c1&scene={scene}"
    ))
    .await
    .unwrap();
    let t = wait_js(
        c,
        "the tile's first picture",
        "return window.voltileTest.tile();",
        |v| v["presents"].as_u64().unwrap_or(0) >= 1,
    )
    .await;
    assert_eq!(
        (t["width"].clone(), t["height"].clone(), t["rev"].clone()),
        (json!(64), json!(48), json!(0)),
        "{t}"
    );
    let diff = tile_against_the_wall(c, &scene).await;
    assert_eq!(diff["n"], json!(64 * 48 * 4), "{diff}");
    assert_eq!(diff["most"], json!(0), "{diff}");
    assert!(
        diff["lit"].as_u64().unwrap() > 200,
        "the tile shows data: {diff}"
    );
    // The next revision.
    js_async(
        c,
        &format!(
            "await fetch('/api/scenes/{scene}/events', {{method: 'POST', headers: {{'content-type': 'application/json'}},
               body: JSON.stringify({{type: 'orbit', dx_degrees: 15, dy_degrees: 0}})}}); return 1;"
        ),
    )
    .await;
    wait_js(
        c,
        "the next revision",
        "return window.voltileTest.tile();",
        |v| v["rev"].as_u64().unwrap_or(0) >= 1,
    )
    .await;
    // A burst of events at a frame time no frame meets: whatever drafts the tile got on the
    // way, it ends on the last revision, refined, with the wall's pixels.
    let last = js_async(
        c,
        &format!(
            "const post = (e) => fetch('/api/scenes/{scene}/events', {{method: 'POST', headers: {{'content-type': 'application/json'}}, body: JSON.stringify(e)}}).then((r) => r.json());
             await post({{type: 'set-quality', quality: {{adaptive: true, target_ms: 0.001, image_scale: 1, samples_per_voxel: 1}}}});
             let rev = 0;
             for (let i = 0; i < 12; i++) rev = (await post({{type: 'orbit', dx_degrees: 4, dy_degrees: 0}})).rev;
             return rev;"
        ),
    )
    .await;
    let t = wait_js(
        c,
        "the last revision, refined",
        "return window.voltileTest.tile();",
        |v| v["rev"] == last && v["refined"] == json!(true),
    )
    .await;
    let diff = tile_against_the_wall(c, &scene).await;
    assert_eq!(diff["most"], json!(0), "{diff} {t}");
    assert_no_console_errors(c, "wall tile").await;

    for (q, says) in [
        ("wall=two&tile=r0c1".to_string(), "missing: scene"),
        (format!("wall=two&tile=r5c5&scene={scene}"), "r0c0, r0c1"),
        (format!("wall=big&tile=r0c0&scene={scene}"), "no wall"),
    ] {
        c.goto(&format!("{base}/wall.html?{q}")).await.unwrap();
        let e = wait_js(
            c,
            "the page's error",
            "return window.voltileTest.tile().error;",
            |v| v.is_string(),
        )
        .await;
        assert!(e.as_str().unwrap().contains(says), "{q}: {e}");
    }
}
