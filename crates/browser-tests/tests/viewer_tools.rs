//! End-to-end tests of the viewer's tools in headless Chromium: server-rendered slice panels
//! (checked pixel by pixel against the raw voxels), the probe and "iso from probe", clip planes,
//! time playback, the help overlay and layout at 1280×800, touch input, and the editor's
//! gradient axis and "histogram follows lens". Every page must stay free of console errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{
    assert_no_console_errors, browser, click, fill_store, grid_difference, js, js_async,
    mouse_drag, pixels, settle, settled_frame, start_server, test_limits, touch_drag, wait_js,
};
use fantoccini::Locator;
use fantoccini::actions::{
    ActionSequence, Actions, InputSource, KeyAction, KeyActions, MouseActions, PointerAction,
    TouchActions,
};
use fantoccini::key::Key;
use serde_json::{Value, json};
use std::time::Duration;

/// Colour sums of a slice panel's canvas.
async fn panel_colour(c: &fantoccini::Client, id: &str) -> Value {
    js(
        c,
        &format!(
            r#"const c = document.getElementById('{id}');
           const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
           let r = 0, g = 0, b = 0, n = 0;
           for (let o = 0; o < d.length; o += 4) if (d[o] + d[o + 1] + d[o + 2] > 30) {{ r += d[o]; g += d[o + 1]; b += d[o + 2]; n++; }}
           return {{r, g, b, n}};"#
        ),
    )
    .await
}

async fn open_viewer(c: &fantoccini::Client, base: &str, dataset: &str) -> Value {
    c.goto(&format!("{base}/?dataset={dataset}")).await.unwrap();
    let f = settled_frame(c, 0).await;
    wait_js(
        c,
        "three slices",
        "return window.voltileTest.slices().loads;",
        |v| v.as_u64().unwrap_or(0) >= 3,
    )
    .await;
    f
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slice_panels_are_server_rendered_through_the_scene_tf_or_window_level() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "blobs").await;

    // The server's gray window/level image equals the raw voxels mapped by hand.
    let err = js_async(
        c,
        r#"const V = window.voltileTest; const z = V.state().slices.z;
           const r = await fetch(`/api/scenes/${V.scene().id}/slice?axis=z&index=${z}&color=gray&window=100&center=120&width=64&height=64`);
           const bmp = await createImageBitmap(await r.blob());
           const cv = new OffscreenCanvas(64, 64); const g = cv.getContext('2d'); g.drawImage(bmp, 0, 0);
           const px = g.getImageData(0, 0, 64, 64).data;
           const raw = new Uint8Array(await (await fetch(`/api/datasets/blobs/region?level=0&region=0,0,${z}:64,64,${z + 1}`)).arrayBuffer());
           let max = 0, lit = 0;
           for (let y = 0; y < 64; y++) for (let x = 0; x < 64; x++) {
             const v = raw[y * 64 + x];
             const want = Math.round(Math.min(1, Math.max(0, (v - 70) / 100)) * 255);
             const got = px[(y * 64 + x) * 4];
             max = Math.max(max, Math.abs(got - want)); if (got > 0) lit++;
           }
           return {max, lit};"#,
    )
    .await;
    assert!(
        err["max"].as_f64().unwrap() <= 1.0,
        "gray slice vs raw voxels: {err}"
    );
    assert!(
        err["lit"].as_u64().unwrap() > 100,
        "the slice is not empty: {err}"
    );

    // The panels show the scene's transfer function: grey first, red-hot after the "hot" preset.
    let grey = panel_colour(c, "slice-z").await;
    assert!(grey["n"].as_u64().unwrap() > 100, "{grey}");
    let ratio = |p: &Value| p["r"].as_f64().unwrap() / p["b"].as_f64().unwrap().max(1.0);
    assert!(ratio(&grey) < 1.1, "grayscale panel: {grey}");
    let loads = js(c, "return window.voltileTest.slices().loads;")
        .await
        .as_u64()
        .unwrap();
    js(c, "const s = document.getElementById('preset'); s.value = 'hot'; s.dispatchEvent(new Event('change')); return 1;").await;
    wait_js(
        c,
        "the panels to reload for the new TF",
        "return window.voltileTest.slices().loads;",
        |v| v.as_u64().unwrap_or(0) >= loads + 3,
    )
    .await;
    let hot = panel_colour(c, "slice-z").await;
    assert!(ratio(&hot) > 2.0, "hot panel is red-dominant: {hot}");
    // The preset menu shows the active preset (it used to snap back to "—"), and a function
    // that is no preset shows as "custom".
    wait_js(
        c,
        "the preset menu to show hot",
        "return document.getElementById('preset').value;",
        |v| v == "hot",
    )
    .await;
    js_async(
        c,
        r#"const V = window.voltileTest; const tf = structuredClone(V.state().tf); tf.name = "mine";
           await fetch(`/api/scenes/${V.scene().id}/events`, {method: "POST", headers: {"content-type": "application/json"},
             body: JSON.stringify({type: "set-tf", tf})}); return 1;"#,
    )
    .await;
    wait_js(
        c,
        "the preset menu to show custom",
        "return document.getElementById('preset').value;",
        |v| v == "",
    )
    .await;

    // The gray window/level alternative, from the panel's own controls.
    let loads = js(c, "return window.voltileTest.slices().loads;")
        .await
        .as_u64()
        .unwrap();
    js(c, "const s = document.getElementById('slice-color'); s.value = 'gray'; s.dispatchEvent(new Event('change')); return 1;").await;
    wait_js(
        c,
        "gray panels",
        "return window.voltileTest.slices().loads;",
        |v| v.as_u64().unwrap_or(0) >= loads + 3,
    )
    .await;
    let gray = panel_colour(c, "slice-z").await;
    assert!(
        ratio(&gray) < 1.1,
        "window/level panel is grey again: {gray}"
    );

    // Fast wheel steps: one request in flight per panel, stale ones never sent, the last shown.
    let before = js(
        c,
        "return {req: window.voltileTest.slices().requests, z: window.voltileTest.state().slices.z};",
    )
    .await;
    js(
        c,
        "const c = document.getElementById('slice-z'); const r = c.getBoundingClientRect();
         for (let i = 0; i < 12; i++) c.dispatchEvent(new WheelEvent('wheel', {deltaY: -100, clientX: r.left + 10, clientY: r.top + 10, bubbles: true, cancelable: true}));
         return 1;",
    )
    .await;
    let z_want = before["z"].as_u64().unwrap() + 12;
    let after = wait_js(
        c,
        "the axial panel at the last wheel position",
        &format!("const V = window.voltileTest; const s = V.slices(); return V.state().slices.z === {z_want} && document.getElementById('pos-z').textContent.startsWith('z = {z_want}') && s.inFlight.z === 0 ? {{req: s.requests, max: s.maxInFlight}} : null;"),
        |v| v.is_object(),
    )
    .await;
    // Let any deferred reload happen, then check the last image is the one asked for last.
    settle(c).await;
    wait_js(c, "the final axial slice", &format!("const s = window.voltileTest; return s.slices().inFlight.z === 0 && s.state().slices.z === {z_want};"), |v| v == &json!(true)).await;
    assert_eq!(
        after["max"],
        json!(1),
        "at most one slice request in flight per panel"
    );
    let sent = after["req"].as_u64().unwrap() - before["req"].as_u64().unwrap();
    assert!(
        sent < 12 * 3,
        "stale slice requests were dropped: {sent} requests for 12 wheel steps"
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// The level-0 value of a voxel of `blobs`, read through the region endpoint.
async fn raw_voxel(c: &fantoccini::Client, v: &Value) -> f64 {
    let (x, y, z) = (
        v[0].as_u64().unwrap(),
        v[1].as_u64().unwrap(),
        v[2].as_u64().unwrap(),
    );
    js_async(
        c,
        &format!(
            "const r = await fetch('/api/datasets/blobs/region?level=0&region={x},{y},{z}:{},{},{}'); return new Uint8Array(await r.arrayBuffer())[0];",
            x + 1,
            y + 1,
            z + 1
        ),
    )
    .await
    .as_f64()
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn probe_shows_voxel_position_and_value_and_sets_the_isosurface() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "blobs").await;
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();

    // Hovering the middle of the 3D view probes what the ray reaches there.
    let n0 = js(c, "return window.voltileTest.probe().count;")
        .await
        .as_u64()
        .unwrap();
    c.perform_actions(
        MouseActions::new("mouse".into()).then(PointerAction::MoveToElement {
            element: canvas.clone(),
            duration: None,
            x: 3.0,
            y: 2.0,
        }),
    )
    .await
    .unwrap();
    let p = wait_js(
        c,
        "a hover probe",
        &format!("const p = window.voltileTest.probe(); return p.count > {n0} ? p.last : null;"),
        |v| v.is_object(),
    )
    .await;
    assert_eq!(p["hit"], json!(true), "the centre ray hits the blobs: {p}");
    assert_eq!(
        p["value"].as_f64().unwrap(),
        raw_voxel(c, &p["voxel"]).await,
        "probe value = raw voxel: {p}"
    );
    for a in 0..3 {
        let (v, w) = (
            p["voxel"][a].as_f64().unwrap(),
            p["world"][a].as_f64().unwrap(),
        );
        assert!(
            (w - (v + 0.5)).abs() <= 0.5 + 1e-9,
            "voxel and physical position agree (unit spacing): {p}"
        );
    }
    let text = js(
        c,
        "return document.getElementById('probe-text').textContent;",
    )
    .await;
    let t = text.as_str().unwrap();
    let want_voxel = format!(
        "voxel ({}, {}, {})",
        p["voxel"][0], p["voxel"][1], p["voxel"][2]
    );
    assert!(
        t.contains(&want_voxel) && t.contains("position (") && t.contains("value "),
        "probe box: {t}"
    );

    // A click pins the probe; "iso from probe" makes an isosurface at its value.
    mouse_drag(c, &canvas, (3.0, 2.0), 0, (0.0, 0.0)).await;
    wait_js(
        c,
        "a pinned probe",
        "return document.getElementById('probe-text').textContent.includes('pinned · ');",
        |v| v == &json!(true),
    )
    .await;
    let pinned = js(c, "return window.voltileTest.probe().last;").await;
    let before = pixels(c).await;
    click(c, "iso-from-probe").await;
    let rev = wait_js(
        c,
        "isosurface mode at the probed value",
        "const s = window.voltileTest.state(); return s.mode.mode === 'isosurface' ? {v: s.mode.value, rev: window.voltileTest.scene().rev} : null;",
        |v| v.is_object(),
    )
    .await;
    assert_eq!(
        rev["v"].as_f64(),
        pinned["value"].as_f64(),
        "iso value from the probe"
    );
    settled_frame(c, rev["rev"].as_u64().unwrap()).await;
    let iso = pixels(c).await;
    assert!(
        common::grid_difference(&before, &iso) > 0.05,
        "the isosurface looks different"
    );

    // Hovering a slice panel (after Esc unpins) probes the voxel under the pointer.
    c.find(Locator::Css("body"))
        .await
        .unwrap()
        .send_keys(&Key::Escape.to_string())
        .await
        .unwrap();
    let axial = c.find(Locator::Id("slice-z")).await.unwrap();
    let n1 = js(c, "return window.voltileTest.probe().count;")
        .await
        .as_u64()
        .unwrap();
    c.perform_actions(
        MouseActions::new("mouse".into()).then(PointerAction::MoveToElement {
            element: axial,
            duration: None,
            x: 12.0,
            y: -9.0,
        }),
    )
    .await
    .unwrap();
    let s = wait_js(c, "a slice probe", &format!("const p = window.voltileTest.probe(); return p.count > {n1} && p.last.source === 'voxel' ? p.last : null;"), |v| v.is_object()).await;
    let z = js(c, "return window.voltileTest.state().slices.z;").await;
    assert_eq!(
        s["voxel"][2], z,
        "the axial panel's voxel lies on its slice: {s}"
    );
    assert_eq!(
        s["value"].as_f64().unwrap(),
        raw_voxel(c, &s["voxel"]).await
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// Sets a range/number input's value and fires its `input` and `change` events.
async fn set_input(c: &fantoccini::Client, id: &str, value: f64) {
    js(
        c,
        &format!(
            "const e = document.getElementById('{id}'); e.value = {value}; e.dispatchEvent(new Event('input')); e.dispatchEvent(new Event('change')); return 1;"
        ),
    )
    .await;
}

async fn overlay_pixels(c: &fantoccini::Client) -> u64 {
    js(
        c,
        "const c = document.getElementById('overlay'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
         let n = 0; for (let o = 3; o < d.length; o += 4) if (d[o] > 100) n++; return n;",
    )
    .await
    .as_u64()
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clip_planes_are_placed_oriented_and_switched_interactively() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "blobs").await;
    let full = pixels(c).await;
    // Without a lens the picture is one level throughout (simpler to compare).
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    canvas.click().await.unwrap();
    // C opens the panel with one plane through the centre, facing the camera, that cuts the
    // near half away: the first plane already changes the picture.
    canvas.send_keys("c").await.unwrap();
    let st = wait_js(
        c,
        "one clip plane in the scene",
        "const s = window.voltileTest.state(); return s.clip_planes.length === 1 ? s : null;",
        |v| v.is_object(),
    )
    .await;
    let pl = &st["clip_planes"][0];
    for a in 0..3 {
        assert!(
            (pl["point"][a].as_f64().unwrap() - 32.0).abs() < 1e-6,
            "through the centre: {pl}"
        );
    }
    let eye = &st["camera"]["eye"];
    let towards: f64 = (0..3)
        .map(|a| pl["normal"][a].as_f64().unwrap() * (eye[a].as_f64().unwrap() - 32.0))
        .sum();
    assert!(
        towards < 0.0,
        "the normal points away from the camera (the near half is cut away): {pl}"
    );
    settle(c).await;
    let first = pixels(c).await;
    let d = common::grid_difference(&full, &first);
    assert!(
        d > 0.005,
        "the first plane visibly opens the volume: {d} ({full} vs {first})"
    );
    assert!(
        overlay_pixels(c).await > 50,
        "the plane's outline is drawn over the 3D view"
    );

    // Normal along +x and offset 0.6 keep only a thin slab at high x: most of the picture goes.
    click(c, "clip-x").await;
    set_input(c, "clip-offset", 0.6).await;
    let st = wait_js(c, "the plane along +x, moved", "const p = window.voltileTest.state().clip_planes[0]; return p && p.normal[0] > 0.999 && p.point[0] > 50 ? window.voltileTest.scene().rev : null;", |v| v.is_u64()).await;
    settled_frame(c, st.as_u64().unwrap()).await;
    let cut = pixels(c).await;
    let n = |p: &Value| p["n"].as_f64().unwrap();
    assert!(
        n(&cut) < 0.6 * n(&full),
        "the clip plane removed most of the volume: {} of {} pixels left",
        n(&cut),
        n(&full)
    );
    // Azimuth 90° turns the normal to +y.
    set_input(c, "clip-az", 90.0).await;
    wait_js(
        c,
        "the normal along +y",
        "const p = window.voltileTest.state().clip_planes[0]; return p && p.normal[1] > 0.999;",
        |v| v == &json!(true),
    )
    .await;
    set_input(c, "clip-el", 90.0).await;
    wait_js(
        c,
        "the normal along +z",
        "const p = window.voltileTest.state().clip_planes[0]; return p && p.normal[2] > 0.999;",
        |v| v == &json!(true),
    )
    .await;

    // Dragging on the orientation sphere towards its right edge points the normal along the
    // camera's right vector.
    let sphere = c.find(Locator::Id("clip-sphere")).await.unwrap();
    c.perform_actions(
        MouseActions::new("mouse".into())
            .then(PointerAction::MoveToElement {
                element: sphere.clone(),
                duration: None,
                x: 0.0,
                y: 0.0,
            })
            .then(PointerAction::Down { button: 0 })
            .then(PointerAction::MoveBy {
                duration: Some(Duration::from_millis(50)),
                x: 20.0,
                y: 0.0,
            })
            .then(PointerAction::MoveBy {
                duration: Some(Duration::from_millis(50)),
                x: 19.0,
                y: 0.0,
            })
            .then(PointerAction::Up { button: 0 }),
    )
    .await
    .unwrap();
    let right = wait_js(
        c,
        "the normal along the camera's right",
        "const s = window.voltileTest.state(); const c = s.camera; const f = [0,1,2].map(a => c.target[a] - c.eye[a]);
         const r = [f[1]*c.up[2]-f[2]*c.up[1], f[2]*c.up[0]-f[0]*c.up[2], f[0]*c.up[1]-f[1]*c.up[0]];
         const l = Math.hypot(...r); const n = s.clip_planes[0].normal;
         return (n[0]*r[0] + n[1]*r[1] + n[2]*r[2]) / l;",
        |v| v.as_f64().unwrap_or(0.0) > 0.9,
    )
    .await;
    assert!(right.as_f64().unwrap() > 0.9);

    // "cut face shows data": a plane through the centre keeping the far half ("view"; flip
    // turns it round and back); its face, seen from the removed side, is textured with the data
    // (opaque pixels over the 3D view).
    click(c, "clip-view").await;
    let facing =
        "const s = window.voltileTest.state(); const p = s.clip_planes[0]; const c = s.camera;
        const f = [0,1,2].map(a => c.target[a] - c.eye[a]); const l = Math.hypot(...f);
        return p ? (p.normal[0]*f[0] + p.normal[1]*f[1] + p.normal[2]*f[2]) / l : null;";
    wait_js(c, "the plane facing away", facing, |v| {
        v.as_f64().unwrap_or(0.0) > 0.99
    })
    .await;
    for want in [-1.0, 1.0] {
        click(c, "clip-flip").await;
        wait_js(c, "the flipped plane", facing, |v| {
            (v.as_f64().unwrap_or(0.0) - want).abs() < 0.01
        })
        .await;
    }
    set_input(c, "clip-offset", 0.0).await;
    wait_js(c, "the plane facing away through the centre", "const s = window.voltileTest.state(); const p = s.clip_planes[0]; const c = s.camera;
        const f = [0,1,2].map(a => c.target[a] - c.eye[a]); const l = Math.hypot(...f);
        return p && Math.abs(p.point[0] - 32) < 1e-6 && (p.normal[0]*f[0] + p.normal[1]*f[1] + p.normal[2]*f[2]) / l > 0.99;", |v| v == &json!(true)).await;
    let rev = wait_js(
        c,
        "the face-away plane's frame",
        "return window.voltileTest.scene().rev;",
        |v| v.is_u64(),
    )
    .await;
    settled_frame(c, rev.as_u64().unwrap()).await;
    let before_face = pixels(c).await;
    let overlay_before_face = overlay_pixels(c).await;
    click(c, "clip-cutface").await;
    // The scene now asks the ray caster for cut faces; its refined frame shows the data on the
    // face (opaque where the transfer function colours it) instead of the far half seen through.
    let rev = wait_js(
        c,
        "the cut-face setting in the scene",
        "const s = window.voltileTest.state(); return s.cut_face_opacity === 1 ? window.voltileTest.scene().rev : null;",
        |v| v.is_u64(),
    )
    .await;
    settled_frame(c, rev.as_u64().unwrap()).await;
    let face = pixels(c).await;
    let cells = |p: &Value| -> Vec<f64> {
        p["grid"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (g0, g1) = (cells(&before_face), cells(&face));
    let changed = g0
        .iter()
        .zip(&g1)
        .filter(|(a, b)| (*a - *b).abs() > 0.1 * a.max(**b) + 100.0)
        .count();
    eprintln!(
        "cut face: n {} -> {}, {changed} of 256 cells changed",
        n(&before_face),
        n(&face)
    );
    assert!(
        changed >= 8,
        "the cut face shows data: {changed} of 256 cells changed ({} -> {} lit pixels)",
        n(&before_face),
        n(&face)
    );
    // Nothing is drawn over the 3D view for it (the renderer draws the face): the overlay is
    // the same plane outline as before.
    assert_eq!(
        overlay_pixels(c).await,
        overlay_before_face,
        "no page-side cut-face texturing over the 3D view"
    );
    std::fs::write(
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-cutface.png"),
        c.screenshot().await.unwrap(),
    )
    .unwrap();
    click(c, "clip-cutface").await;
    wait_js(
        c,
        "the cut-face setting off",
        "return window.voltileTest.state().cut_face_opacity === 0;",
        |v| v == &json!(true),
    )
    .await;

    // Off: the scene has no plane, the picture is whole again; a second plane can be added.
    click(c, "clip-on").await;
    let rev = wait_js(c, "no clip planes", "const s = window.voltileTest.state(); return s.clip_planes.length === 0 ? window.voltileTest.scene().rev : null;", |v| v.is_u64()).await;
    settled_frame(c, rev.as_u64().unwrap()).await;
    let whole = pixels(c).await;
    assert!(
        (n(&whole) - n(&full)).abs() < 0.1 * n(&full),
        "switched off, the volume is whole: {} vs {}",
        n(&whole),
        n(&full)
    );
    click(c, "clip-add").await;
    wait_js(c, "the second plane on", "return window.voltileTest.state().clip_planes.length === 1 && window.voltileTest.clipPlanes().planes.length === 2;", |v| v == &json!(true)).await;

    // A stable list: the off plane keeps its place and the selection its plane when another
    // client moves the planes. Planes: 1 off, 2 facing the camera, 3 along +z (selected).
    click(c, "clip-add").await;
    click(c, "clip-z").await;
    wait_js(c, "planes 2 and 3 in the scene", "const s = window.voltileTest.state(); return s.clip_planes.length === 2 && s.clip_planes[1].normal[2] > 0.999;", |v| v == &json!(true)).await;
    let model = js(c, "return window.voltileTest.clipPlanes();").await;
    assert_eq!(model["sel"], json!(2), "the new plane is selected: {model}");
    assert_eq!(model["planes"][0]["on"], json!(false), "{model}");
    // Another client pushes both scene planes 5 units along their normals.
    js_async(
        c,
        "const id = window.voltileTest.scene().id;
         const planes = window.voltileTest.state().clip_planes.map((p) => ({normal: p.normal, point: p.point.map((v, a) => v + 5 * p.normal[a])}));
         const ws = new WebSocket(`ws://${location.host}/ws/scene/${id}`);
         await new Promise((ok, fail) => { ws.onmessage = (m) => { if (JSON.parse(m.data).type === 'welcome') ok(); }; ws.onerror = fail; });
         ws.send(JSON.stringify({type: 'set-clip-planes', planes}));
         await new Promise((ok) => { ws.onmessage = (m) => { if (typeof m.data === 'string' && JSON.parse(m.data).type === 'state') ok(); }; });
         ws.close(); return 1;",
    )
    .await;
    let moved = wait_js(
        c,
        "the moved planes in the panel",
        "const m = window.voltileTest.clipPlanes(); return m.planes.length === 3 && m.planes.some((p) => p.on && p.offset > 0.05) ? m : null;",
        |v| v.is_object(),
    )
    .await;
    assert_eq!(
        moved["planes"][0]["on"],
        json!(false),
        "the off plane keeps its place: {moved}"
    );
    assert_eq!(moved["sel"], json!(2), "{moved}");
    let p3 = &moved["planes"][2];
    assert!(
        p3["on"] == json!(true)
            && (p3["el"].as_f64().unwrap() - 90.0).abs() < 1e-6
            && p3["offset"].as_f64().unwrap() > 0.05,
        "the selection stays on the moved +z plane: {moved}"
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn time_playback_steps_through_frames_one_at_a_time() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), true);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "wave").await;
    // The counter gives the time in seconds too: the dataset's step duration (the API's).
    let dt = js_async(
        c,
        "const i = await (await fetch('/api/datasets/wave')).json(); return i.time_step_seconds;",
    )
    .await
    .as_f64()
    .expect("the wave series has a step duration");
    let at = |t: u64| format!("t {t} / 3 · {} s", t as f64 * dt);
    wait_js(
        c,
        "the time bar for a 4-step dataset",
        &format!(
            "return !document.getElementById('time-bar').hidden && document.getElementById('time-counter').textContent === {:?};",
            at(0)
        ),
        |v| v == &json!(true),
    )
    .await;
    let t0 = pixels(c).await;
    // ] steps forward; the picture of step 1 differs from step 0.
    c.find(Locator::Id("canvas"))
        .await
        .unwrap()
        .send_keys("]")
        .await
        .unwrap();
    let rev = wait_js(
        c,
        "step 1",
        "return window.voltileTest.state().t === 1 ? window.voltileTest.scene().rev : null;",
        |v| v.is_u64(),
    )
    .await;
    settled_frame(c, rev.as_u64().unwrap()).await;
    let t1 = pixels(c).await;
    let d = common::grid_difference(&t0, &t1);
    assert!(
        d > 0.005,
        "time step 1 looks different from 0: {d} ({t0} vs {t1})"
    );

    // Play at 30 steps/s with loop: it wraps around, and every step waited for its frame.
    js(
        c,
        "document.getElementById('speed').value = '30'; return 1;",
    )
    .await;
    click(c, "play").await;
    let log = wait_js(
        c,
        "six played steps",
        "const p = window.voltileTest.playback(); return p.steps >= 6 ? p.log : null;",
        |v| v.is_array(),
    )
    .await;
    let mut ts = Vec::new();
    for e in log.as_array().unwrap() {
        assert!(
            e["frame_rev"].as_u64() >= e["rev"].as_u64(),
            "a step ended only with its frame: {e}"
        );
        ts.push(e["t"].as_u64().unwrap());
    }
    assert!(
        ts.windows(2).all(|w| w[1] == (w[0] + 1) % 4),
        "steps advance by one and loop: {ts:?}"
    );
    assert!(
        ts.contains(&0) && ts.contains(&3),
        "the loop wrapped: {ts:?}"
    );
    // The steps keep to the rate's clock: step k goes no sooner than k periods after the
    // first (a quick frame waits; a slow one is made up, never more than the clock allows).
    let sent: Vec<f64> = log
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["at"].as_f64().unwrap() - e["ms"].as_f64().unwrap())
        .collect();
    for (k, s) in sent.iter().enumerate() {
        assert!(
            s - sent[0] >= k as f64 * 1000.0 / 30.0 - 0.5,
            "step {k} of the log went {} ms after the first, sooner than 30 steps/s allow: {sent:?}",
            s - sent[0]
        );
    }
    // Playing is scene state: the server knows the page plays, in complete-frame mode.
    let pb = js(c, "return window.voltileTest.state().playback;").await;
    assert_eq!(
        pb,
        json!({"playing": true, "mode": "complete", "rate": 30, "repeat": "loop"})
    );
    // The plot above the slider has every step's statistics, as the API gives them.
    let plotted = wait_js(
        c,
        "the time plot",
        "const p = window.voltileTest.playback(); return p.timeStats;",
        |v| v.is_array(),
    )
    .await;
    let api = js_async(
        c,
        "return (await (await fetch('/api/datasets/wave/time-stats')).json()).steps;",
    )
    .await;
    assert_eq!(plotted, api);
    assert_eq!(plotted.as_array().unwrap().len(), 4);
    let inked = js(
        c,
        "const c = document.getElementById('time-plot'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
         let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n / (c.width * c.height);",
    )
    .await
    .as_f64()
    .unwrap();
    assert!(
        inked > 0.05,
        "the plot draws the steps' range and mean: {inked}"
    );
    // Every step played is in memory now: the strip under the slider shows all four.
    wait_js(
        c,
        "every step in the cached strip",
        "const p = window.voltileTest.playback(); return p.cached.length === 4 ? p.cached : null;",
        |v| v == &json!([0, 1, 2, 3]),
    )
    .await;
    // Pause: the time step stays put.
    click(c, "play").await;
    wait_js(
        c,
        "paused in the scene state",
        "return window.voltileTest.state().playback.playing === false;",
        |v| v == &json!(true),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let a = js(c, "return window.voltileTest.state().t;").await;
    tokio::time::sleep(Duration::from_millis(700)).await;
    let b = js(c, "return [window.voltileTest.state().t, document.getElementById('time-counter').textContent, window.voltileTest.playback().on];").await;
    assert_eq!(b[0], a, "paused");
    assert_eq!(b[1], json!(at(a.as_u64().unwrap())));
    assert_eq!(b[2], json!(false));
    // The step buttons move one step and stay paused.
    let t = a.as_u64().unwrap();
    let (button, want) = if t == 3 {
        ("step-back", 2)
    } else {
        ("step-fwd", t + 1)
    };
    c.find(Locator::Id(button))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    wait_js(
        c,
        "one step",
        &format!("return window.voltileTest.state().t === {want};"),
        |v| v == &json!(true),
    )
    .await;
    // Fixed rate, bounce: steps come at the rate and turn round at the ends.
    js(
        c,
        "document.getElementById('speed').value = '5';
         const m = document.getElementById('play-mode'); m.value = 'fixed-rate'; m.dispatchEvent(new Event('change'));
         const r = document.getElementById('repeat'); r.value = 'bounce'; r.dispatchEvent(new Event('change')); return 1;",
    )
    .await;
    click(c, "play").await;
    let seen = wait_js(
        c,
        "a bounce at both ends",
        "window.seenT = window.seenT || []; const t = window.voltileTest.state().t;
         if (window.seenT[window.seenT.length - 1] !== t) window.seenT.push(t);
         const s = window.seenT; const i3 = s.indexOf(3);
         return i3 >= 0 && s.indexOf(0, i3) > i3 ? s : null;",
        |v| v.is_array(),
    )
    .await;
    let seen: Vec<i64> = seen
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    let i3 = seen.iter().position(|&t| t == 3).unwrap();
    let i0 = i3 + seen[i3..].iter().position(|&t| t == 0).unwrap();
    assert_eq!(
        seen[i3..=i0],
        [3, 2, 1, 0],
        "after the last step it goes back down, a step at a time: {seen:?}"
    );
    let pb = js(c, "return window.voltileTest.state().playback;").await;
    assert_eq!(
        pb,
        json!({"playing": true, "mode": "fixed-rate", "rate": 5, "repeat": "bounce"})
    );
    click(c, "play").await;
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn editor_gradient_axis_and_histogram_following_the_lens() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "blobs").await;
    let scene = js(c, "return window.voltileTest.scene().id;").await;
    let viewer = c.window().await.unwrap();
    let w = c.new_window(false).await.unwrap();
    c.switch_to_window(w.handle.clone()).await.unwrap();
    c.goto(&format!("{base}/tf.html?scene={}", scene.as_str().unwrap()))
        .await
        .unwrap();
    let h = wait_js(
        c,
        "the editor's histogram",
        "const e = window.voltileTest; return e && e.ready() && e.histogram() ? e.histogram() : null;",
        |v| v.is_object(),
    )
    .await;
    assert_eq!(h["source"], json!("dataset"));
    // Numbers on the histogram's axes: round values inside the value domain along the bottom,
    // inside the gradient axis up the left, increasing.
    let axes = js(c, "return window.voltileTest.axes();").await;
    let (tf, grad) = (
        js(c, "return window.voltileTest.tf().domain;").await,
        js(c, "return window.voltileTest.gradAxis();").await,
    );
    for (ticks, range) in [(&axes["value"], &tf), (&axes["gradient"], &grad)] {
        let t: Vec<f64> = ticks
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let (lo, hi) = (range[0].as_f64().unwrap(), range[1].as_f64().unwrap());
        assert!(t.len() >= 3, "{axes} over {range}");
        assert!(t.windows(2).all(|w| w[0] < w[1]), "{axes}");
        assert!(
            t.iter().all(|&v| v >= lo - 1e-9 && v <= hi + 1e-9),
            "{axes} over {range}"
        );
    }
    assert_eq!(
        js(
            c,
            "return document.getElementById('hist-source').textContent;"
        )
        .await,
        json!("dataset · level 0")
    );
    let gfull = h["gmax"].as_f64().unwrap();
    assert!(gfull > 0.0);

    // The gradient axis: max = half the data's largest gradient.
    let loads = js(c, "return window.voltileTest.histLoads();")
        .await
        .as_u64()
        .unwrap();
    set_input(c, "g-max", gfull / 2.0).await;
    let axis = wait_js(
        c,
        "the zoomed gradient axis",
        &format!(
            "const e = window.voltileTest; return e.histLoads() > {loads} ? e.gradAxis() : null;"
        ),
        |v| v.is_array(),
    )
    .await;
    assert!(
        (axis[0].as_f64().unwrap()).abs() < 1e-12
            && (axis[1].as_f64().unwrap() - gfull / 2.0).abs() < 1e-9 * gfull,
        "{axis}"
    );
    // A widget up to a quarter of the data's gradient range reaches half-way up the axis, and
    // the transfer function still spans the data's whole gradient range.
    js(c, &format!("window.voltileTest.addWidget({{value_range: [50, 200], gradient_range: [0, {}], color: [0, 1, 0], opacity: 0.8}}); return 1;", gfull / 4.0)).await;
    let b = wait_js(
        c,
        "the widget box",
        "return window.voltileTest.widgetBox(0);",
        |v| v.is_object(),
    )
    .await;
    let f = |k: &str| b[k].as_f64().unwrap();
    assert!(
        (f("y0") - f("h") / 2.0).abs() <= 2.0,
        "top edge at half height: {b}"
    );
    assert!(
        (f("y1") - f("h")).abs() <= 2.0,
        "bottom edge at the bottom: {b}"
    );
    let sent = wait_js(
        c,
        "the widget sent",
        "const e = window.voltileTest; return e.sent() > 0 ? e.tf().gradient_max : null;",
        |v| v.is_number(),
    )
    .await;
    assert!(
        (sent.as_f64().unwrap() - gfull).abs() < 1e-9 * gfull,
        "gradient_max stays the data's: {sent} vs {gfull}"
    );
    // The selected widget's colour, opacity and profile controls edit it, and the scene (as
    // the server sends it back) holds the edit.
    set_input(c, "w-opacity", 0.25).await;
    js(c, "const p = document.getElementById('w-profile'); p.value = 'tent'; p.dispatchEvent(new Event('change'));
           const k = document.getElementById('w-color'); k.value = '#0000ff'; k.dispatchEvent(new Event('input')); return 1;").await;
    c.switch_to_window(viewer.clone()).await.unwrap();
    wait_js(
        c,
        "the edited widget in the scene",
        "const w = window.voltileTest.state().tf.widgets[0];
         return !!w && w.opacity === 0.25 && w.profile === 'tent' && w.color[0] === 0 && w.color[1] === 0 && w.color[2] === 1;",
        |v| v == &json!(true),
    )
    .await;
    c.switch_to_window(w.handle.clone()).await.unwrap();
    click(c, "g-auto").await;
    wait_js(
        c,
        "the whole gradient axis",
        &format!(
            "const a = window.voltileTest.gradAxis(); return Math.abs(a[1] - {gfull}) < 1e-9 * {gfull};"
        ),
        |v| v == &json!(true),
    )
    .await;

    // Histogram follows lens: the lens region's histogram, and again after the lens moved.
    click(c, "follow-lens").await;
    wait_js(
        c,
        "the lens histogram",
        "return document.getElementById('hist-source').textContent;",
        |v| v == &json!("lens 24,24,24:40,40,40 · level 0"),
    )
    .await;
    assert_no_console_errors(c, "editor").await;
    c.switch_to_window(viewer.clone()).await.unwrap();
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    canvas.send_keys(&Key::Right.to_string()).await.unwrap();
    let lens = wait_js(
        c,
        "the moved lens",
        "const l = window.voltileTest.state().lens; return l.min[0] > 24 ? l : null;",
        |v| v.is_object(),
    )
    .await;
    let want = format!(
        "lens {},{},{}:{},{},{} · level 0",
        lens["min"][0],
        lens["min"][1],
        lens["min"][2],
        lens["max"][0],
        lens["max"][1],
        lens["max"][2]
    );
    c.switch_to_window(w.handle.clone()).await.unwrap();
    wait_js(
        c,
        "the editor's histogram to follow the lens",
        "return document.getElementById('hist-source').textContent;",
        |v| v == &json!(want),
    )
    .await;
    let h = js(c, "return window.voltileTest.histogram().source;").await;
    assert_eq!(h, json!("lens"));
    assert_no_console_errors(c, "editor").await;
    c.switch_to_window(viewer).await.unwrap();
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn layout_at_1280x800_help_overlay_and_touch() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), true);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    {
        let Some(br) = browser(1280, 800, false).await else {
            return;
        };
        let c = &br.c;
        open_viewer(c, &base, "wave").await;
        // Every control is on screen, nothing overflows sideways.
        let lay = js(
            c,
            "const ids = ['dataset', 'new-scene', 'open-tf', 'help-button', 'mode', 'shading', 'adaptive', 'scale', 'spv', 'preset',
                          'lens-on', 'slices-3d', 'clip-button', 'canvas', 'slice-color', 'slice-z', 'slice-y', 'slice-x', 'status',
                          'step-back', 'play', 'step-fwd', 'time-plot', 'time', 'time-cache', 'speed', 'play-mode', 'repeat'];
             const bad = [];
             for (const id of ids) { const r = document.getElementById(id).getBoundingClientRect();
               if (!(r.width > 0 && r.height > 0 && r.left >= 0 && r.top >= 0 && r.right <= innerWidth && r.bottom <= innerHeight)) bad.push(id + ' ' + JSON.stringify(r)); }
             const v = document.getElementById('canvas').getBoundingClientRect();
             return {bad, overflow: document.documentElement.scrollWidth > innerWidth, view: [v.width, v.height], inner: [innerWidth, innerHeight]};",
        )
        .await;
        assert_eq!(
            lay["bad"],
            json!([]),
            "controls off screen at 1280×800: {lay}"
        );
        assert_eq!(lay["overflow"], json!(false), "{lay}");
        assert!(
            lay["view"][0].as_f64().unwrap() > 600.0 && lay["view"][1].as_f64().unwrap() > 450.0,
            "the 3D view keeps most of the window: {lay}"
        );
        std::fs::write(
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-1280x800.png"),
            c.screenshot().await.unwrap(),
        )
        .unwrap();
        // ? opens the help overlay listing the shortcuts; Esc closes it.
        let canvas = c.find(Locator::Id("canvas")).await.unwrap();
        canvas.send_keys("?").await.unwrap();
        let help = wait_js(
            c,
            "the help overlay",
            "const h = document.getElementById('help'); return h.hidden ? null : h.textContent;",
            |v| v.is_string(),
        )
        .await;
        for k in ["PageUp", "iso", "clip", "play", "probe", "orbit"] {
            assert!(help.as_str().unwrap().contains(k), "help mentions {k}");
        }
        std::fs::write(
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-help.png"),
            c.screenshot().await.unwrap(),
        )
        .unwrap();
        c.find(Locator::Css("body"))
            .await
            .unwrap()
            .send_keys(&Key::Escape.to_string())
            .await
            .unwrap();
        wait_js(
            c,
            "help closed",
            "return document.getElementById('help').hidden;",
            |v| v == &json!(true),
        )
        .await;
        canvas.send_keys("c").await.unwrap();
        wait_js(
            c,
            "a clip plane",
            "return window.voltileTest.state().clip_planes.length;",
            |v| v == &json!(1),
        )
        .await;
        settle(c).await;
        std::fs::write(
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-clip.png"),
            c.screenshot().await.unwrap(),
        )
        .unwrap();
        assert_no_console_errors(c, "viewer").await;
        br.c.clone().close().await.unwrap();
    }
    // A touch screen: one finger rotates, a tap pins a probe.
    let Some(br) = browser(1024, 768, true).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "blobs").await;
    let cam0 = js(c, "return window.voltileTest.state().camera.eye;").await;
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    touch_drag(c, &canvas, (-60.0, 0.0), 6, (25.0, 3.0)).await;
    wait_js(c, "the touch drag to rotate the camera", &format!("const e = window.voltileTest.state().camera.eye; const o = {cam0}; return Math.hypot(e[0]-o[0], e[1]-o[1], e[2]-o[2]);"), |v| v.as_f64().unwrap_or(0.0) > 1.0).await;
    settle(c).await;
    touch_drag(c, &canvas, (0.0, 0.0), 0, (0.0, 0.0)).await;
    wait_js(
        c,
        "a tap to pin a probe",
        "return document.getElementById('probe-text').textContent.includes('pinned · ');",
        |v| v == &json!(true),
    )
    .await;
    // Two fingers spreading apart zoom in: the eye comes closer to the target.
    let dist = "const c = window.voltileTest.state().camera; return Math.hypot(...[0,1,2].map(a => c.eye[a] - c.target[a]));";
    let d0 = js(c, dist).await.as_f64().unwrap();
    let finger = |name: &str, dx: f64| {
        let mut t = TouchActions::new(name.into())
            .then(PointerAction::MoveToElement {
                element: canvas.clone(),
                duration: None,
                x: dx,
                y: 0.0,
            })
            .then(PointerAction::Down { button: 0 });
        for _ in 0..5 {
            t = t.then(PointerAction::MoveBy {
                duration: Some(Duration::from_millis(30)),
                x: dx.signum() * 20.0,
                y: 0.0,
            });
        }
        t.then(PointerAction::Up { button: 0 })
    };
    c.perform_actions(
        fantoccini::actions::Actions::from(finger("f1", -30.0)).and(finger("f2", 30.0)),
    )
    .await
    .unwrap();
    wait_js(c, "the pinch to zoom in", dist, |v| {
        v.as_f64().unwrap_or(f64::MAX) < 0.8 * d0
    })
    .await;
    assert_no_console_errors(c, "viewer (touch)").await;
    br.c.clone().close().await.unwrap();
}

/// The camera of the viewer's scene state: eye, target, up.
async fn camera(c: &fantoccini::Client) -> Value {
    js(c, "return window.voltileTest.state().camera;").await
}

fn vec3(v: &Value) -> [f64; 3] {
    [0, 1, 2].map(|a| v[a].as_f64().unwrap())
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn len3(a: [f64; 3]) -> f64 {
    dot3(a, a).sqrt()
}

/// Waits for a scene revision after `rev` and returns it.
async fn next_rev(c: &fantoccini::Client, what: &str, rev: u64) -> u64 {
    wait_js(c, what, "return window.voltileTest.scene().rev;", |v| {
        v.as_u64().unwrap_or(0) > rev
    })
    .await
    .as_u64()
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keyboard_and_mouse_shortcuts_drive_the_scene() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    let f = open_viewer(c, &base, "blobs").await;
    let mut rev = f["rev"].as_u64().unwrap();
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    canvas.click().await.unwrap();
    rev = js(c, "return window.voltileTest.scene().rev;")
        .await
        .as_u64()
        .unwrap()
        .max(rev);

    // M cycles the render mode: composite → MIP → isosurface → composite.
    for want in ["mip", "isosurface", "composite"] {
        canvas.send_keys("m").await.unwrap();
        rev = next_rev(c, "the next render mode", rev).await;
        let st = js(c, "return window.voltileTest.state().mode.mode;").await;
        assert_eq!(st, json!(want));
        assert_eq!(
            js(c, "return document.getElementById('mode').value;").await,
            json!(want),
            "the control follows"
        );
    }
    // L switches the lens off and on again; S shows the slices in 3D.
    canvas.send_keys("l").await.unwrap();
    rev = next_rev(c, "the lens off", rev).await;
    assert_eq!(
        js(c, "return window.voltileTest.state().lens;").await,
        Value::Null
    );
    canvas.send_keys("L").await.unwrap();
    rev = next_rev(c, "the lens on", rev).await;
    let lens = js(c, "return window.voltileTest.state().lens;").await;
    assert!(lens.is_object(), "{lens}");
    canvas.send_keys("s").await.unwrap();
    rev = next_rev(c, "slices in 3D", rev).await;
    assert_eq!(
        js(c, "return window.voltileTest.state().slices.show_in_3d;").await,
        json!(true)
    );
    // PageUp moves the lens up in z by a quarter of its side; + grows it.
    canvas.send_keys(&Key::PageUp.to_string()).await.unwrap();
    rev = next_rev(c, "the lens up in z", rev).await;
    let up = js(c, "return window.voltileTest.state().lens;").await;
    let side = lens["max"][2].as_u64().unwrap() - lens["min"][2].as_u64().unwrap();
    assert_eq!(
        up["min"][2].as_u64().unwrap(),
        lens["min"][2].as_u64().unwrap() + (side as f64 / 4.0).round().max(1.0) as u64,
        "{lens} → {up}"
    );
    assert_eq!(up["min"][0], lens["min"][0]);
    canvas.send_keys("+").await.unwrap();
    rev = next_rev(c, "a larger lens", rev).await;
    let grown = js(c, "return window.voltileTest.state().lens;").await;
    assert!(
        grown["max"][0].as_u64().unwrap() - grown["min"][0].as_u64().unwrap()
            > up["max"][0].as_u64().unwrap() - up["min"][0].as_u64().unwrap(),
        "{up} → {grown}"
    );
    // L off and on again brings the moved, grown lens back (not a new centred one).
    canvas.send_keys("l").await.unwrap();
    rev = next_rev(c, "the lens off again", rev).await;
    canvas.send_keys("l").await.unwrap();
    rev = next_rev(c, "the lens back", rev).await;
    assert_eq!(
        js(c, "return window.voltileTest.state().lens;").await,
        grown
    );

    // With the volume itself at full resolution the lens cannot add detail, and the status
    // line says so.
    let fixed = js_async(
        c,
        "const id = window.voltileTest.scene().id;
         const r = await fetch(`/api/scenes/${id}/events`, {method: 'POST', headers: {'Content-Type': 'application/json'},
           body: JSON.stringify([{type: 'set-levels', context: {kind: 'fixed', level: 0}, lens: {kind: 'auto'}}])});
         return r.status;",
    )
    .await;
    assert_eq!(fixed, json!(200));
    wait_js(
        c,
        "the lens note",
        "return document.getElementById('status').textContent;",
        |v| {
            v.as_str().is_some_and(|t| {
                t.contains(
                    "the lens adds no detail: the whole volume is already at full resolution",
                )
            })
        },
    )
    .await;
    rev = next_rev(c, "context at level 0", rev).await;

    // z zooms in: the eye comes 1.2 times closer to the target.
    let cam0 = camera(c).await;
    let dist = |cam: &Value| len3(sub3(vec3(&cam["eye"]), vec3(&cam["target"])));
    canvas.send_keys("z").await.unwrap();
    rev = next_rev(c, "the zoom", rev).await;
    let cam1 = camera(c).await;
    assert!(
        (dist(&cam1) - dist(&cam0) / 1.2).abs() < 1e-6 * dist(&cam0),
        "{cam0} → {cam1}"
    );
    // Shift+→ orbits by 5° at the same distance.
    canvas
        .send_keys(&format!("{}{}", Key::Shift, Key::Right))
        .await
        .unwrap();
    rev = next_rev(c, "the orbit", rev).await;
    let cam2 = camera(c).await;
    let (r1, r2) = (
        sub3(vec3(&cam1["eye"]), vec3(&cam1["target"])),
        sub3(vec3(&cam2["eye"]), vec3(&cam2["target"])),
    );
    let angle = (dot3(r1, r2) / (len3(r1) * len3(r2)))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    assert!((angle - 5.0).abs() < 0.01, "orbit by {angle}°");
    assert!((len3(r2) - len3(r1)).abs() < 1e-6 * len3(r1));
    // A right-button drag to the right pans: the target moves against the camera's right.
    let right = {
        let f = sub3(vec3(&cam2["target"]), vec3(&cam2["eye"]));
        let u = vec3(&cam2["up"]);
        [
            f[1] * u[2] - f[2] * u[1],
            f[2] * u[0] - f[0] * u[2],
            f[0] * u[1] - f[1] * u[0],
        ]
    };
    let mut a = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement {
            element: canvas.clone(),
            duration: None,
            x: 0.0,
            y: 0.0,
        })
        .then(PointerAction::Down { button: 2 });
    for _ in 0..4 {
        a = a.then(PointerAction::MoveBy {
            duration: Some(Duration::from_millis(30)),
            x: 15.0,
            y: 0.0,
        });
    }
    c.perform_actions(a.then(PointerAction::Up { button: 2 }))
        .await
        .unwrap();
    next_rev(c, "the pan", rev).await;
    let moved = wait_js(
        c,
        "the panned target",
        &format!(
            "const t = window.voltileTest.state().camera.target; const o = {}; return [t[0] - o[0], t[1] - o[1], t[2] - o[2]];",
            cam2["target"]
        ),
        |v| len3(vec3(v)) > 0.5,
    )
    .await;
    assert!(
        dot3(vec3(&moved), right) < 0.0,
        "the scene follows the pointer: target moved {moved}, right {right:?}"
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// The smallest window the viewer is laid out for, 1024×640: every control and panel on
/// screen, no panel under another or under the status line, the colour legend clear of the
/// time bar, nothing overflowing, and the 3D view the largest.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_panel_is_on_screen_at_1024x640() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), true);
    let addr = start_server(root.path(), test_limits()).await;
    let Some(br) = browser(1024, 640, false).await else {
        return;
    };
    let c = &br.c;
    // A page of 1024×640 CSS pixels: the window is that plus the browser's own frame.
    c.goto(&format!("http://{addr}/api/status")).await.unwrap();
    let frame = js(
        c,
        "return [outerWidth - innerWidth, outerHeight - innerHeight];",
    )
    .await;
    c.set_window_size(
        1024 + frame[0].as_u64().unwrap() as u32,
        640 + frame[1].as_u64().unwrap() as u32,
    )
    .await
    .unwrap();
    open_viewer(c, &format!("http://{addr}"), "wave").await;
    let layout = "const ids = ['dataset', 'new-scene', 'open-tf', 'help-button', 'mode', 'shading', 'adaptive', 'scale', 'spv', 'preset',
                      'lens-on', 'slices-3d', 'clip-button', 'canvas', 'slice-color', 'slice-z', 'slice-y', 'slice-x', 'status',
                      'step-back', 'play', 'step-fwd', 'time-plot', 'time', 'time-cache', 'speed', 'play-mode', 'repeat'];
         const bad = []; const rect = {};
         for (const id of ids) { const r = document.getElementById(id).getBoundingClientRect(); rect[id] = r;
           if (!(r.width > 0 && r.height > 0 && r.left >= 0 && r.top >= 0 && r.right <= innerWidth + 0.5 && r.bottom <= innerHeight + 0.5)) bad.push(id + ' ' + JSON.stringify(r)); }
         const panels = ['canvas', 'slice-z', 'slice-y', 'slice-x'];
         rect.legend = document.getElementById('legend').getBoundingClientRect();
         rect.timebar = document.getElementById('time-bar').getBoundingClientRect();
         rect.footer = document.querySelector('footer.status').getBoundingClientRect();
         const pairs = [['legend', 'timebar']];
         for (const a of panels) { pairs.push([a, 'footer']); for (const b of panels) if (a < b) pairs.push([a, b]); }
         const overlaps = [];
         for (const [a, b] of pairs) { const p = rect[a], q = rect[b];
           if (Math.min(p.right, q.right) - Math.max(p.left, q.left) > 1 && Math.min(p.bottom, q.bottom) - Math.max(p.top, q.top) > 1) overlaps.push(a + '/' + b); }
         const area = (id) => rect[id].width * rect[id].height;
         return {bad, overlaps, overflow: document.documentElement.scrollWidth > innerWidth || document.documentElement.scrollHeight > innerHeight,
                 view: [rect.canvas.width, rect.canvas.height], slice: [rect['slice-x'].width, rect['slice-x'].height],
                 largest: panels.every((p) => area('canvas') >= area(p)), inner: [innerWidth, innerHeight]};";
    let lay = js(c, layout).await;
    std::fs::write(
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer-1024x640.png"),
        c.screenshot().await.unwrap(),
    )
    .unwrap();
    assert_eq!(lay["inner"], json!([1024, 640]), "{lay}");
    assert_eq!(
        lay["bad"],
        json!([]),
        "controls off screen at 1024×640: {lay}"
    );
    assert_eq!(lay["overlaps"], json!([]), "{lay}");
    assert_eq!(lay["overflow"], json!(false), "{lay}");
    assert_eq!(
        lay["largest"],
        json!(true),
        "the 3D view is the largest panel: {lay}"
    );
    assert!(
        lay["slice"][0].as_f64().unwrap() >= 120.0 && lay["slice"][1].as_f64().unwrap() >= 90.0,
        "the slice panels stay usable: {lay}"
    );
    // The isosurface mode adds its value field to the control bar: the bar does not grow a
    // line, so the 3D view keeps its size, and everything stays on screen.
    js(c, "const m = document.getElementById('mode'); m.value = 'isosurface'; m.dispatchEvent(new Event('change')); return 1;").await;
    wait_js(c, "the iso field", "const r = document.getElementById('iso').getBoundingClientRect(); return r.width > 0 && getComputedStyle(document.getElementById('iso-label')).visibility === 'visible';", |v| v == &json!(true)).await;
    let iso = js(
        c,
        &layout.replace("const ids = ['dataset',", "const ids = ['iso', 'dataset',"),
    )
    .await;
    assert_eq!(
        iso["bad"],
        json!([]),
        "controls off screen in iso mode: {iso}"
    );
    assert_eq!(iso["overlaps"], json!([]), "{iso}");
    assert_eq!(iso["overflow"], json!(false), "{iso}");
    assert_eq!(
        iso["view"], lay["view"],
        "the 3D view keeps its size in iso mode: {iso} vs {lay}"
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// Where the camera of `cam` (scene JSON) projects world point `p`, as fractions of a frame of
/// aspect `aspect` from its top left (the pinhole model, perspective or parallel).
fn project(cam: &Value, aspect: f64, p: [f64; 3]) -> [f64; 2] {
    let (eye, target, up0) = (vec3(&cam["eye"]), vec3(&cam["target"]), vec3(&cam["up"]));
    let unit = |a: [f64; 3]| {
        let l = len3(a);
        [a[0] / l, a[1] / l, a[2] / l]
    };
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let f = unit(sub3(target, eye));
    let r = unit(cross(f, up0));
    let u = cross(r, f);
    let d = sub3(p, eye);
    let (x, y) = (dot3(d, r), dot3(d, u));
    let proj = &cam["projection"];
    let half = if proj["kind"] == json!("orthographic") {
        proj["height"].as_f64().unwrap() / 2.0
    } else {
        dot3(d, f) * (proj["fovy_degrees"].as_f64().unwrap_or(45.0).to_radians() / 2.0).tan()
    };
    [0.5 + x / (2.0 * half * aspect), 0.5 - y / (2.0 * half)]
}

/// The lens follows a ctrl-drag (alt works too) in the view plane: its centre stays under the
/// pointer, to the voxel, while the camera stays put; a plain drag still rotates.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ctrl_drag_moves_the_lens_with_the_pointer() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &format!("http://{addr}"), "blobs").await;
    let before = js(c, "return window.voltileTest.state();").await;
    let rect = js(
        c,
        "const r = document.getElementById('canvas').getBoundingClientRect(); const v = window.voltileTest.view(); return [r.width, r.height, v.width / v.height];",
    )
    .await;
    let (w, h, aspect) = (
        rect[0].as_f64().unwrap(),
        rect[1].as_f64().unwrap(),
        rect[2].as_f64().unwrap(),
    );
    let spacing = |st: &Value| {
        let s = &st["spacing"];
        [
            s["x"].as_f64().unwrap(),
            s["y"].as_f64().unwrap(),
            s["z"].as_f64().unwrap(),
        ]
    };
    // The lens's centre (world) and where it is on the canvas (CSS pixels).
    let centre = |st: &Value, shift: [f64; 3]| -> [f64; 3] {
        let s = spacing(st);
        std::array::from_fn(|a| {
            let (lo, hi) = (
                st["lens"]["min"][a].as_f64().unwrap(),
                st["lens"]["max"][a].as_f64().unwrap(),
            );
            ((lo + hi) / 2.0 + shift[a]) * s[a]
        })
    };
    let on_canvas = |st: &Value, shift: [f64; 3]| {
        let f = project(&st["camera"], aspect, centre(st, shift));
        [f[0] * w, f[1] * h]
    };
    let p0 = on_canvas(&before, [0.0; 3]);
    // How far one voxel moves the centre on the canvas, at most (the rounding allowed).
    let voxel_px = (0..3)
        .map(|a| {
            let mut e = [0.0; 3];
            e[a] = 1.0;
            let q = on_canvas(&before, e);
            (q[0] - p0[0]).hypot(q[1] - p0[1])
        })
        .fold(0.0, f64::max);
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    let (dx, dy) = (90.0, -45.0);
    let mut mouse = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement {
            element: canvas.clone(),
            duration: None,
            x: p0[0] - w / 2.0,
            y: p0[1] - h / 2.0,
        })
        .then(PointerAction::Down { button: 0 });
    let mut keys = KeyActions::new("keys".into())
        .then(KeyAction::Down {
            value: Key::Control.into(),
        })
        .then(KeyAction::Pause {
            duration: Duration::ZERO,
        });
    for _ in 0..3 {
        mouse = mouse.then(PointerAction::MoveBy {
            duration: Some(Duration::from_millis(60)),
            x: dx / 3.0,
            y: dy / 3.0,
        });
        keys = keys.then(KeyAction::Pause {
            duration: Duration::ZERO,
        });
    }
    let mouse = mouse.then(PointerAction::Up { button: 0 });
    let keys = keys.then(KeyAction::Up {
        value: Key::Control.into(),
    });
    c.perform_actions(Actions::from(vec![
        ActionSequence::from(mouse),
        ActionSequence::from(keys),
    ]))
    .await
    .unwrap();
    wait_js(
        c,
        "the dragged lens",
        &format!(
            "return JSON.stringify(window.voltileTest.state().lens) !== {:?};",
            before["lens"].to_string()
        ),
        |v| v == &json!(true),
    )
    .await;
    settle(c).await;
    let after = js(c, "return window.voltileTest.state();").await;
    assert_eq!(
        after["camera"], before["camera"],
        "a lens drag leaves the camera"
    );
    assert_eq!(
        (after["lens"]["max"][0].as_u64().unwrap() - after["lens"]["min"][0].as_u64().unwrap()),
        (before["lens"]["max"][0].as_u64().unwrap() - before["lens"]["min"][0].as_u64().unwrap()),
        "a drag moves the lens, it does not resize it"
    );
    let p1 = on_canvas(&after, [0.0; 3]);
    let off = ((p1[0] - p0[0] - dx).hypot(p1[1] - p0[1] - dy), voxel_px);
    assert!(
        off.0 <= 1.5 * off.1 + 1.0,
        "the lens centre moved from {p0:?} to {p1:?} for a drag of ({dx}, {dy}) px: {:.1} px off (a voxel is {:.1} px)",
        off.0,
        off.1
    );
    // The centre stays in the plane facing the camera: no move along the view direction.
    let cam = &before["camera"];
    let f = sub3(vec3(&cam["target"]), vec3(&cam["eye"]));
    let moved = sub3(centre(&after, [0.0; 3]), centre(&before, [0.0; 3]));
    let along = dot3(moved, f) / len3(f);
    let s = spacing(&before);
    assert!(
        along.abs() <= 1.5 * s.iter().fold(0.0f64, |m, v| m.max(*v)),
        "the lens moved {along} along the view direction ({moved:?})"
    );
    // Without the modifier the same drag rotates, as before.
    let rev = js(c, "return window.voltileTest.scene().rev;")
        .await
        .as_u64()
        .unwrap();
    c.perform_actions(
        MouseActions::new("mouse".into())
            .then(PointerAction::MoveToElement {
                element: canvas.clone(),
                duration: None,
                x: 0.0,
                y: 0.0,
            })
            .then(PointerAction::Down { button: 0 })
            .then(PointerAction::MoveBy {
                duration: Some(Duration::from_millis(60)),
                x: 60.0,
                y: 0.0,
            })
            .then(PointerAction::Up { button: 0 }),
    )
    .await
    .unwrap();
    next_rev(c, "the rotation", rev).await;
    settle(c).await;
    let rotated = js(c, "return window.voltileTest.state();").await;
    assert_ne!(rotated["camera"], after["camera"], "a plain drag rotates");
    assert_eq!(
        rotated["lens"], after["lens"],
        "a plain drag leaves the lens"
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// The movie panel: keyframes taken from the scene (V opens the panel, K or "+ keyframe" adds
/// one), kept across a reload, "go to" sends a keyframe back to the scene, and the preview and
/// the movie come back from the server's jobs as MP4s of the right size and length, played in
/// the panel's video when this Chromium decodes H.264, with links to the MP4 and keys.toml.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn movie_keyframes_preview_and_render_in_the_viewer() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    let f = open_viewer(c, &base, "blobs").await;
    let mut rev = f["rev"].as_u64().unwrap();
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    canvas.click().await.unwrap();
    rev = js(c, "return window.voltileTest.scene().rev;")
        .await
        .as_u64()
        .unwrap()
        .max(rev);
    canvas.send_keys("v").await.unwrap();
    assert_eq!(
        js(c, "return document.getElementById('movie-panel').hidden;").await,
        json!(false)
    );
    // Numbers beside the quality sliders, following a drag.
    assert_eq!(
        js(c, "const s = document.getElementById('scale'); s.value = '0.45'; s.dispatchEvent(new Event('input')); return [document.getElementById('scale-out').value, document.getElementById('spv-out').value];").await,
        json!(["0.45", "1.00"])
    );
    let start_camera = camera(c).await;
    click(c, "movie-add").await;
    assert_eq!(
        js(c, "return [document.getElementById('movie-preview').disabled, document.getElementById('movie-hint').textContent];").await,
        json!([true, "add at least two keyframes"])
    );
    // A quarter turn (shift+arrow orbits by 5°), then K takes the second keyframe.
    for _ in 0..18 {
        canvas
            .send_keys(&format!("{}{}", Key::Shift, Key::Right))
            .await
            .unwrap();
    }
    wait_js(
        c,
        "the orbit",
        "return window.voltileTest.state().camera.eye;",
        |v| len3(sub3(vec3(v), vec3(&start_camera["eye"]))) > 1.0,
    )
    .await;
    rev = next_rev(c, "the orbit", rev).await;
    canvas.send_keys("k").await.unwrap();
    let keys = wait_js(
        c,
        "two keyframes",
        "const m = window.voltileTest.movie(); return m.keys.length === 2 ? m.keys : null;",
        |v| v.is_array(),
    )
    .await;
    assert_eq!(keys[0]["time"], json!(0));
    assert_eq!(keys[1]["time"], json!(2));
    assert_eq!(keys[0]["camera"], start_camera);
    assert_eq!(keys[1]["camera"], camera(c).await);
    assert_eq!(keys[1]["mode"], json!("composite"));
    // The second keyframe at 1 s instead.
    js(
        c,
        "const t = document.querySelectorAll('.movie-time')[1]; t.value = '1'; t.dispatchEvent(new Event('change')); return 1;",
    )
    .await;
    // Kept across a reload of the scene's page.
    let url = c.current_url().await.unwrap();
    c.goto(url.as_str()).await.unwrap();
    settled_frame(c, 0).await;
    let times = wait_js(
        c,
        "the keyframes after a reload",
        "const m = window.voltileTest.movie(); return m && m.keys.length === 2 ? m.keys.map((k) => k.time) : null;",
        |v| v.is_array(),
    )
    .await;
    assert_eq!(times, json!([0, 1]));
    rev = js(c, "return window.voltileTest.scene().rev;")
        .await
        .as_u64()
        .unwrap()
        .max(rev);
    // "go to" the first keyframe: the scene's camera is the first keyframe's again.
    js(
        c,
        "document.getElementById('movie-panel').hidden = false; document.querySelectorAll('#movie-keys button')[0].click(); return 1;",
    )
    .await;
    next_rev(c, "go to the first keyframe", rev).await;
    wait_js(
        c,
        "the first keyframe's camera",
        "return window.voltileTest.state().camera;",
        |v| v == &start_camera,
    )
    .await;

    let h264 = js(
        c,
        "return document.createElement('video').canPlayType('video/mp4; codecs=\"avc1.42E01E\"');",
    )
    .await;
    let plays = h264.as_str().is_some_and(|s| !s.is_empty());
    // Preview (of 1280×720 at 30 fps: 480×270 at 12 fps), then the movie at 640×360, 24 fps.
    for (button, size, fps, want) in [
        ("movie-preview", "1280x720", "30", (480, 270, 12)),
        ("movie-render", "640x360", "24", (640, 360, 24)),
    ] {
        let before = js(
            c,
            "const m = window.voltileTest.movie(); return m.job ? m.job.id : 0;",
        )
        .await;
        js(
            c,
            &format!(
                "document.getElementById('movie-size').value = '{size}'; document.getElementById('movie-fps').value = '{fps}'; document.getElementById('{button}').click(); return 1;"
            ),
        )
        .await;
        let job = wait_js(
            c,
            button,
            &format!(
                "const j = window.voltileTest.movie().job; return j && j.id !== {before} && (j.state === 'done' || j.state === 'failed') ? j : null;"
            ),
            |v| v.is_object(),
        )
        .await;
        assert_eq!(job["state"], json!("done"), "{job}");
        assert_eq!(job["op"], json!("movie"));
        let status = js(
            c,
            "return document.getElementById('movie-status').textContent;",
        )
        .await;
        assert!(status.as_str().unwrap().contains("done"), "{status}");
        // The links: the MP4 (an ISO media file) and the keyframe file.
        let got = js_async(
            c,
            "const a = document.getElementById('movie-download'); const k = document.getElementById('movie-keys-file');
             const mp4 = new Uint8Array(await (await fetch(a.href)).arrayBuffer());
             const keys = await (await fetch(k.href)).text();
             return {hidden: a.hidden || k.hidden, ftyp: String.fromCharCode(...mp4.slice(4, 8)), bytes: mp4.length, keys: keys.includes('[[key]]') && keys.includes('time = 1')};",
        )
        .await;
        assert_eq!(got["hidden"], json!(false), "{got}");
        assert_eq!(got["ftyp"], json!("ftyp"), "{got}");
        assert_eq!(got["keys"], json!(true), "{got}");
        assert!(
            job["output"]
                .as_str()
                .unwrap()
                .contains(&format!("{}×{} at {} fps", want.0, want.1, want.2)),
            "{job}"
        );
        if plays {
            let v = wait_js(
                c,
                "the video's metadata",
                "const v = document.getElementById('movie-video'); return v.readyState >= 1 ? [v.videoWidth, v.videoHeight, v.duration] : (v.error ? 'error ' + v.error.code : null);",
                |v| !v.is_null(),
            )
            .await;
            assert_eq!(v[0], json!(want.0), "{v}");
            assert_eq!(v[1], json!(want.1), "{v}");
            let seconds = v[2].as_f64().unwrap();
            assert!((seconds - 1.0).abs() < 0.1, "{v}");
        } else {
            eprintln!("this Chromium does not decode H.264 ({h264}): the video is not played");
        }
    }
    assert_no_console_errors(c, "viewer").await;
}

/// The dataset information panel (D) shows what the API says of the dataset, the orientation
/// of each data axis in words; reset view (R, or its button) goes back to the first camera; and
/// the screenshot button (P) downloads a server-rendered PNG of the chosen size (the view's size
/// by default).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dataset_information_reset_view_and_screenshots_at_a_chosen_size() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), true);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "wave").await;
    let canvas = c.find(Locator::Id("canvas")).await.unwrap();
    canvas.click().await.unwrap();
    canvas.send_keys("d").await.unwrap();
    let rows = wait_js(
        c,
        "the information panel",
        "if (document.getElementById('info-panel').hidden) return null;
         const r = {}; for (const tr of document.querySelectorAll('#info-table tr')) r[tr.cells[0].textContent] = tr.cells[1].textContent;
         return r.dataset ? r : null;",
        |v| v.is_object(),
    )
    .await;
    let info = js_async(
        c,
        "return await (await fetch('/api/datasets/wave')).json();",
    )
    .await;
    let d = &info["dims"];
    assert_eq!(
        rows["dimensions"],
        json!(format!("{} × {} × {} voxels", d["x"], d["y"], d["z"]))
    );
    assert_eq!(rows["type"], info["voxel_type"]);
    assert_eq!(
        rows["time steps"],
        json!(format!(
            "{}, {} s apart",
            info["time_steps"],
            info["time_step_seconds"].as_f64().unwrap()
        ))
    );
    assert_eq!(rows["orientation"], json!("not given (x +x, y +y, z +z)"));
    assert_eq!(rows["source"], info["source"]);
    // The orientation words for anatomical frames.
    let runs = js_async(
        c,
        "const m = await import('/viewer/info.js');
         return [m.axisRuns([-1, 0, 0], 'lps'), m.axisRuns([0, 1, 0], 'lps'), m.axisRuns([1, 0, 0], 'ras'), m.axisRuns([0, 0.6, -0.8], 'ras')];",
    )
    .await;
    assert_eq!(runs, json!(["L→R", "A→P", "L→R", "S→I (oblique)"]));

    // The axes marker and the scale bar: x to the right and z up from the first camera; a
    // zoom by 1.2 makes a unit 1.2 times longer on the screen.
    let marks = wait_js(c, "the marks", "return window.voltileTest.marks();", |v| {
        v["scale"].is_object()
    })
    .await;
    // Each axis on the screen is its component along the camera's right and up.
    let cam = camera(c).await;
    let fwd = sub3(vec3(&cam["target"]), vec3(&cam["eye"]));
    let up0 = vec3(&cam["up"]);
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let unit = |a: [f64; 3]| {
        let l = len3(a);
        [a[0] / l, a[1] / l, a[2] / l]
    };
    let right = unit(cross(fwd, up0));
    let up = cross(right, unit(fwd));
    for k in 0..3 {
        let dx = marks["axes"][k]["dx"].as_f64().unwrap();
        let dy = marks["axes"][k]["dy"].as_f64().unwrap();
        assert!(
            (dx - right[k]).abs() < 1e-9 && (dy + up[k]).abs() < 1e-9,
            "{marks} {cam}"
        );
    }
    assert_eq!(marks["scale"]["unit"], json!("units"), "{marks}");
    let per_unit =
        |m: &Value| m["scale"]["px"].as_f64().unwrap() / m["scale"]["length"].as_f64().unwrap();
    let rev0 = js(c, "return window.voltileTest.scene().rev;")
        .await
        .as_u64()
        .unwrap();
    canvas.send_keys("z").await.unwrap();
    next_rev(c, "zoom in", rev0).await;
    let zoomed = wait_js(
        c,
        "the marks after a zoom",
        "return window.voltileTest.marks();",
        |v| {
            (v["scale"]["px"].as_f64().unwrap_or(0.0)
                / v["scale"]["length"].as_f64().unwrap_or(1.0)
                - per_unit(&marks))
            .abs()
                > 1e-9
        },
    )
    .await;
    let ratio = per_unit(&zoomed) / per_unit(&marks);
    assert!((ratio - 1.2).abs() < 0.02, "{marks} → {zoomed}");
    let corner = js(
        c,
        "const o = document.getElementById('overlay'); const b = document.getElementById('time-bar');
         const lift = b.hidden ? 0 : Math.round((b.offsetHeight + 8) * devicePixelRatio);
         const d = o.getContext('2d').getImageData(0, o.height - lift - 90, 90, 90).data;
         let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;",
    )
    .await;
    assert!(
        corner.as_u64().unwrap() > 50,
        "the axes marker is drawn: {corner}"
    );

    // The colour legend: the scene's transfer function over its domain, labelled in data
    // units; it follows a new transfer function and shows a 2D widget's value span.
    let legend = wait_js(
        c,
        "the legend",
        "return window.voltileTest.legend();",
        |v| v.is_object(),
    )
    .await;
    let tf = js(c, "return window.voltileTest.state().tf;").await;
    assert_eq!(legend["domain"], tf["domain"], "{legend}");
    let id = js(c, "return window.voltileTest.scene().id;").await;
    let id = id.as_str().unwrap();
    let mut hot = tf.clone();
    hot["domain"] = json!([-2.0, 6.0]);
    hot["points"] = json!([{"value": -2.0, "rgba": [0.0, 0.0, 1.0, 0.0]}, {"value": 6.0, "rgba": [1.0, 0.0, 0.0, 1.0]}]);
    hot["widgets"] = json!([{"value_range": [0.0, 2.0], "gradient_range": [0.0, 1.0], "color": [0.0, 1.0, 0.0], "opacity": 0.5}]);
    hot["gradient_max"] = json!(1.0);
    let r = common::http_async(
        addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        Some(&json!([{"type": "set-tf", "tf": hot}]).to_string()),
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let legend = wait_js(
        c,
        "the legend of the new function",
        "const l = window.voltileTest.legend(); return l.domain[0] === -2 ? l : null;",
        |v| v.is_object(),
    )
    .await;
    assert_eq!(legend["labels"], json!(["-2", "2", "6"]), "{legend}");
    assert_eq!(legend["widgets"], json!([[0, 2]]), "{legend}");
    // The right end is the last point's red at full opacity, the left end transparent (the
    // dark background).
    let ends = js(
        c,
        "const l = document.getElementById('legend'); const g = l.getContext('2d'); const y = Math.round(12 * devicePixelRatio);
         return [Array.from(g.getImageData(l.width - 1, y, 1, 1).data), Array.from(g.getImageData(0, y, 1, 1).data)];",
    )
    .await;
    let right = &ends[0];
    assert!(
        right[0].as_u64().unwrap() > 240 && right[1].as_u64().unwrap() < 20,
        "{ends}"
    );
    let left = &ends[1];
    assert!(left[2].as_u64().unwrap() < 60, "{ends}");

    // A transfer function of 2D widgets only colours no slice: the panels go gray, and say so.
    assert_eq!(
        js(c, "return document.getElementById('slice-note').hidden;").await,
        json!(true)
    );
    let loads = js(c, "return window.voltileTest.slices().loads;")
        .await
        .as_u64()
        .unwrap();
    let mut widgets_only = hot.clone();
    widgets_only["points"] = json!([{"value": -2.0, "rgba": [0.0, 0.0, 0.0, 0.0]}, {"value": 6.0, "rgba": [1.0, 1.0, 1.0, 0.0]}]);
    let r = common::http_async(
        addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        Some(&json!([{"type": "set-tf", "tf": widgets_only}]).to_string()),
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    wait_js(
        c,
        "gray slices for a 2D-only function",
        &format!("return !document.getElementById('slice-note').hidden && window.voltileTest.slices().loads >= {} ? 1 : null;", loads + 3),
        |v| !v.is_null(),
    )
    .await;
    // Gray pixels that are not black: the data in gray (a 2D-only function would leave the
    // slice black but for its coloured crosshair).
    let gray = js(
        c,
        "const p = document.getElementById('slice-z'); const d = p.getContext('2d').getImageData(0, 0, p.width, p.height).data;
         let n = 0; for (let o = 0; o < d.length; o += 4) if (d[o] > 30 && Math.abs(d[o] - d[o + 1]) < 6 && Math.abs(d[o + 1] - d[o + 2]) < 6) n++; return n;",
    )
    .await;
    assert!(
        gray.as_u64().unwrap() > 1000,
        "the slice shows the data in gray: {gray}"
    );

    // Reset view (R, or the button) after an orbit: the scene's first camera again.
    canvas.send_keys("r").await.unwrap();
    next_rev(c, "reset after the zoom", rev0 + 1).await;
    let first = camera(c).await;
    let rev = js(c, "return window.voltileTest.scene().rev;")
        .await
        .as_u64()
        .unwrap();
    canvas
        .send_keys(&format!("{}{}", Key::Shift, Key::Left))
        .await
        .unwrap();
    let rev = next_rev(c, "an orbit", rev).await;
    assert_ne!(camera(c).await, first);
    canvas.send_keys("r").await.unwrap();
    let rev = next_rev(c, "reset view", rev).await;
    assert_eq!(camera(c).await, first);
    canvas.send_keys("z").await.unwrap();
    let rev = next_rev(c, "a zoom", rev).await;
    click(c, "reset-view").await;
    next_rev(c, "reset view by the button", rev).await;
    assert_eq!(camera(c).await, first);

    // Screenshots: the chosen size, then the view's.
    let view = js(c, "const c = document.getElementById('canvas'); return [Math.round(c.clientWidth * devicePixelRatio), Math.round(c.clientHeight * devicePixelRatio)];").await;
    for (choice, want) in [("1920x1080", json!([1920, 1080])), ("view", view.clone())] {
        js(
            c,
            &format!("document.getElementById('shot-size').value = '{choice}'; return 1;"),
        )
        .await;
        canvas.send_keys("p").await.unwrap();
        let got = js_async(
            c,
            "const a = document.getElementById('shot-link');
             const r = await fetch(a.href); const b = new DataView(await r.arrayBuffer());
             return {type: r.headers.get('content-type'), png: b.getUint32(0) === 0x89504e47, w: b.getUint32(16), h: b.getUint32(20), name: a.download};",
        )
        .await;
        assert_eq!(got["type"], json!("image/png"), "{got}");
        assert_eq!(got["png"], json!(true), "{got}");
        assert_eq!(json!([got["w"], got["h"]]), want, "{got}");
        assert!(got["name"].as_str().unwrap().starts_with("wave-"), "{got}");
    }
    assert_no_console_errors(c, "viewer").await;
}

/// Scene links: the join link opens the live scene itself; the copy link an independent copy
/// of it (the page says so, and changes to the copy do not reach the original); a stale link
/// says the scene no longer exists; the editor opened without a scene offers the scenes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scene_links_join_or_copy_and_a_stale_link_says_so() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &base, "blobs").await;
    let a = js(c, "return window.voltileTest.scene().id;").await;
    let a = a.as_str().unwrap().to_string();
    let links = js(
        c,
        "return [document.getElementById('share').href, document.getElementById('share-copy').href, document.getElementById('notice').hidden];",
    )
    .await;
    assert!(
        links[0].as_str().unwrap().ends_with(&format!("?scene={a}")),
        "{links}"
    );
    assert!(
        links[1].as_str().unwrap().ends_with(&format!("?copy={a}")),
        "{links}"
    );
    assert_eq!(links[2], json!(true), "no notice on a plain start");
    let state_a = js(c, "return window.voltileTest.state();").await;

    // The copy link: a new scene with the same state, which says it is a copy.
    c.goto(links[1].as_str().unwrap()).await.unwrap();
    settled_frame(c, 0).await;
    let b = js(c, "return window.voltileTest.scene().id;").await;
    let b = b.as_str().unwrap().to_string();
    assert_ne!(b, a);
    assert!(
        c.current_url()
            .await
            .unwrap()
            .as_str()
            .ends_with(&format!("?scene={b}"))
    );
    let notice = js(
        c,
        "const n = document.getElementById('notice'); return n.hidden ? null : n.textContent;",
    )
    .await;
    assert!(
        notice
            .as_str()
            .unwrap()
            .contains(&format!("a copy of scene {a}")),
        "{notice}"
    );
    assert_eq!(js(c, "return window.voltileTest.state();").await, state_a);
    // Changing the copy leaves the original as it was.
    let rev = js(c, "return window.voltileTest.scene().rev;")
        .await
        .as_u64()
        .unwrap();
    c.find(Locator::Id("canvas"))
        .await
        .unwrap()
        .send_keys("z")
        .await
        .unwrap();
    next_rev(c, "a zoom of the copy", rev).await;
    let original = common::http_async(addr, "GET", &format!("/api/scenes/{a}"), None)
        .await
        .json();
    for k in ["eye", "target", "up"] {
        assert_eq!(
            vec3(&original["state"]["camera"][k]),
            vec3(&state_a["camera"][k]),
            "{k}"
        );
    }

    // The join link: the live scene itself, no notice.
    c.goto(links[0].as_str().unwrap()).await.unwrap();
    settled_frame(c, 0).await;
    assert_eq!(
        js(c, "return window.voltileTest.scene().id;").await,
        json!(a)
    );
    assert_eq!(
        js(c, "return document.getElementById('notice').hidden;").await,
        json!(true)
    );

    // A stale link says so, and opens a new scene.
    c.goto(&format!("{base}/?scene=s999")).await.unwrap();
    settled_frame(c, 0).await;
    let notice = js(
        c,
        "const n = document.getElementById('notice'); return n.hidden ? null : n.textContent;",
    )
    .await;
    assert!(
        notice
            .as_str()
            .unwrap()
            .contains("scene s999 of this link no longer exists"),
        "{notice}"
    );
    let fresh = js(c, "return window.voltileTest.scene().id;").await;
    assert!(
        fresh != json!(a) && fresh != json!(b) && fresh != json!("s999"),
        "{fresh}"
    );

    // The editor without a scene: the scenes to attach to.
    c.goto(&format!("{base}/tf.html")).await.unwrap();
    let options = wait_js(
        c,
        "the scene chooser",
        "const p = document.getElementById('scene-pick'); return p.hidden ? null : [...document.querySelectorAll('#scene-choice option')].map((o) => o.value);",
        |v| v.is_array(),
    )
    .await;
    for id in [&a, &b] {
        assert!(
            options.as_array().unwrap().contains(&json!(id)),
            "{options}"
        );
    }
    js(
        c,
        &format!("document.getElementById('scene-choice').value = '{a}'; document.getElementById('scene-attach').click(); return 1;"),
    )
    .await;
    wait_js(
        c,
        "attached to the chosen scene",
        "return document.getElementById('scene-id').textContent;",
        |v| v == &json!(format!("scene {a}")),
    )
    .await;
    assert!(
        c.current_url()
            .await
            .unwrap()
            .as_str()
            .ends_with(&format!("?scene={a}"))
    );
    assert_no_console_errors(c, "editor").await;
}

/// A 32 × 24 × 16 u8 volume, 40 but for its high octant (x ≥ 22, y ≥ 16, z ≥ 10) at 200, placed
/// with `directions` in `frame`; `flip_x`: stored with x reversed (the octant at x ≤ 9).
fn octant_dataset(
    root: &std::path::Path,
    name: &str,
    frame: voltile_core::Frame,
    directions: [[f64; 3]; 3],
    flip_x: bool,
) {
    let vol =
        voltile_core::Volume::<u8>::from_fn(voltile_core::Dims::new(32, 24, 16), |x, y, z| {
            let x = if flip_x { 31 - x } else { x };
            if x >= 22 && y >= 16 && z >= 10 {
                200
            } else {
                40
            }
        });
    let space = voltile_core::Space {
        frame,
        directions,
        ..voltile_core::Space::default()
    };
    let mut r = voltile_formats::memory::MemoryReader::new(
        vol.into(),
        voltile_core::Spacing::default(),
        name,
    )
    .with_space(space);
    voltile_store::Store::open(root)
        .unwrap()
        .import(
            name,
            &mut r,
            &voltile_store::ImportOptions::default(),
            &voltile_store::NoProgress,
        )
        .unwrap();
}

/// Per panel (z, y, x): its plane name, edge letters, the rectangle's width / height, and on
/// which side of the rectangle's centre the bright octant's pixels lie (−1 left / top, 1 right /
/// bottom), from the canvas pixels.
async fn panel_orientation(c: &fantoccini::Client) -> Value {
    js(
        c,
        r#"const out = {};
           for (const a of ['z', 'y', 'x']) {
             const L = window.voltileTest.slices().layouts[a];
             const cv = document.getElementById('slice-' + a);
             const d = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
             let sx = 0, sy = 0, n = 0;
             for (let y = 0; y < cv.height; y++) for (let x = 0; x < cv.width; x++) {
               const o = (y * cv.width + x) * 4;
               if (d[o] > 150 && Math.abs(d[o] - d[o + 1]) < 8 && Math.abs(d[o + 1] - d[o + 2]) < 8) { sx += x; sy += y; n++; }
             }
             const r = L.rect;
             out[a] = {plane: document.getElementById('plane-' + a).textContent, labels: L.labels,
                       aspect: r.w / r.h, n,
                       side: n ? [Math.sign(sx / n - (r.x + r.w / 2)), Math.sign(sy / n - (r.y + r.h / 2))] : null};
           }
           return out;"#,
    )
    .await
}

/// Opens `dataset` with gray slices through (26, 20, 13), inside the bright octant.
async fn open_octant(c: &fantoccini::Client, base: &str, dataset: &str) {
    open_viewer(c, base, dataset).await;
    js_async(
        c,
        r#"const V = window.voltileTest;
           await fetch(`/api/scenes/${V.scene().id}/events`, {method: "POST", headers: {"content-type": "application/json"},
             body: JSON.stringify({type: "set-slices", slices: {x: 26, y: 20, z: 13, show_in_3d: false}})}); return 1;"#,
    )
    .await;
    wait_js(c, "the slices at the octant", "return document.getElementById('pos-z').textContent.startsWith('z = 13') && document.getElementById('pos-x').textContent.startsWith('x = 26');", |v| v == &json!(true)).await;
    let loads = js(c, "return window.voltileTest.slices().loads;")
        .await
        .as_u64()
        .unwrap();
    js(c, "const s = document.getElementById('slice-color'); s.value = 'gray'; s.dispatchEvent(new Event('change')); return 1;").await;
    wait_js(
        c,
        "gray panels through the octant",
        &format!("const s = window.voltileTest.slices(); return s.loads >= {} && s.inFlight.x + s.inFlight.y + s.inFlight.z === 0;", loads + 3),
        |v| v == &json!(true),
    )
    .await;
}

/// The expected placement of one panel: plane, letters (left, right, top, bottom), the
/// rectangle's aspect and the octant's side.
fn expect_panel(
    got: &Value,
    axis: &str,
    plane: &str,
    letters: [&str; 4],
    aspect: f64,
    side: [i64; 2],
    what: &str,
) {
    let p = &got[axis];
    assert_eq!(p["plane"], json!(plane), "{what}, panel {axis}: {got}");
    assert_eq!(
        p["labels"],
        json!({"left": letters[0], "right": letters[1], "top": letters[2], "bottom": letters[3]}),
        "{what}, panel {axis}: {got}"
    );
    assert!(
        (p["aspect"].as_f64().unwrap() - aspect).abs() < 0.05,
        "{what}, panel {axis} aspect {aspect}: {got}"
    );
    assert!(
        p["n"].as_u64().unwrap() > 20,
        "{what}, panel {axis}: the octant shows: {got}"
    );
    assert_eq!(
        p["side"],
        json!(side),
        "{what}, panel {axis}: the octant's side: {got}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slice_panels_are_lettered_and_oriented_in_either_convention() {
    use voltile_core::Frame;
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    octant_dataset(root.path(), "ras", Frame::Ras, id, false);
    octant_dataset(root.path(), "lps", Frame::Lps, id, false);
    // A sagittal acquisition: x runs P→A, y S→I, z L→R.
    octant_dataset(
        root.path(),
        "sag",
        Frame::Ras,
        [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],
        false,
    );
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;

    // RAS, radiological (the default): the octant (patient right, anterior, superior) is on the
    // viewer's left in the axial and coronal panels (the patient's right is drawn on the left),
    // at the top of the axial panel (anterior up), and on the left of the sagittal panel
    // (anterior on the left); superior up in both vertical panels.
    open_octant(c, &base, "ras").await;
    assert_eq!(
        js(
            c,
            "return document.getElementById('slice-convention').value;"
        )
        .await,
        json!("radiological")
    );
    assert_eq!(
        js(
            c,
            "return document.getElementById('convention-label').hidden;"
        )
        .await,
        json!(false)
    );
    let got = panel_orientation(c).await;
    let what = "RAS radiological";
    expect_panel(
        &got,
        "z",
        "axial",
        ["R", "L", "A", "P"],
        32.0 / 24.0,
        [-1, -1],
        what,
    );
    expect_panel(
        &got,
        "y",
        "coronal",
        ["R", "L", "S", "I"],
        32.0 / 16.0,
        [-1, -1],
        what,
    );
    expect_panel(
        &got,
        "x",
        "sagittal",
        ["A", "P", "S", "I"],
        24.0 / 16.0,
        [-1, -1],
        what,
    );

    // Neurological: right and left change places in the axial and coronal panels, and the
    // choice is kept when the page is opened again.
    js(c, "const s = document.getElementById('slice-convention'); s.value = 'neurological'; s.dispatchEvent(new Event('change')); return 1;").await;
    let got = panel_orientation(c).await;
    let what = "RAS neurological";
    expect_panel(
        &got,
        "z",
        "axial",
        ["L", "R", "A", "P"],
        32.0 / 24.0,
        [1, -1],
        what,
    );
    expect_panel(
        &got,
        "y",
        "coronal",
        ["L", "R", "S", "I"],
        32.0 / 16.0,
        [1, -1],
        what,
    );
    expect_panel(
        &got,
        "x",
        "sagittal",
        ["A", "P", "S", "I"],
        24.0 / 16.0,
        [-1, -1],
        what,
    );
    c.refresh().await.unwrap();
    wait_js(
        c,
        "the convention kept",
        "return window.voltileTest && document.getElementById('slice-convention').value;",
        |v| v == "neurological",
    )
    .await;
    js(c, "const s = document.getElementById('slice-convention'); s.value = 'radiological'; s.dispatchEvent(new Event('change')); return 1;").await;

    // LPS, the same voxels: the octant is now the patient's left, posterior, superior.
    open_octant(c, &base, "lps").await;
    let got = panel_orientation(c).await;
    let what = "LPS radiological";
    expect_panel(
        &got,
        "z",
        "axial",
        ["R", "L", "A", "P"],
        32.0 / 24.0,
        [1, 1],
        what,
    );
    expect_panel(
        &got,
        "y",
        "coronal",
        ["R", "L", "S", "I"],
        32.0 / 16.0,
        [1, -1],
        what,
    );
    expect_panel(
        &got,
        "x",
        "sagittal",
        ["A", "P", "S", "I"],
        24.0 / 16.0,
        [1, -1],
        what,
    );

    // The sagittal acquisition: the panel of z is sagittal, that of y axial (its image turned
    // a quarter: z across, x down), that of x coronal. The octant is right, anterior, inferior.
    open_octant(c, &base, "sag").await;
    let got = panel_orientation(c).await;
    let what = "sagittal acquisition";
    expect_panel(
        &got,
        "z",
        "sagittal",
        ["A", "P", "S", "I"],
        32.0 / 24.0,
        [-1, 1],
        what,
    );
    expect_panel(
        &got,
        "y",
        "axial",
        ["R", "L", "A", "P"],
        16.0 / 32.0,
        [-1, -1],
        what,
    );
    expect_panel(
        &got,
        "x",
        "coronal",
        ["R", "L", "S", "I"],
        16.0 / 24.0,
        [-1, 1],
        what,
    );

    // A click in the axial panel's top-left quarter (right, anterior: 22 % across, 23.5 % down) moves the slice point to
    // high z (right) and high x (anterior); the panel's own y stays.
    let at = js(
        c,
        "const cv = document.getElementById('slice-y'); const r = window.voltileTest.slices().layouts.y.rect;
         const k = cv.width / cv.clientWidth;
         return [(r.x + 0.22 * r.w) / k - cv.clientWidth / 2, (r.y + 0.235 * r.h) / k - cv.clientHeight / 2];",
    )
    .await;
    let axial = c.find(Locator::Id("slice-y")).await.unwrap();
    mouse_drag(
        c,
        &axial,
        (at[0].as_f64().unwrap(), at[1].as_f64().unwrap()),
        0,
        (0.0, 0.0),
    )
    .await;
    let s = wait_js(
        c,
        "the slice point to move",
        "const s = window.voltileTest.state().slices; return s.z !== 13 ? s : null;",
        |v| v.is_object(),
    )
    .await;
    assert_eq!(s["y"], json!(20), "the axial panel's own slice stays: {s}");
    assert_eq!(
        s["z"],
        json!(12),
        "22 % in from the left edge (R) is z = 12 of 16: {s}"
    );
    assert_eq!(
        s["x"],
        json!(24),
        "23.5 % down from the top (A) is x = 24 of 32: {s}"
    );

    // Without an anatomical frame the panels keep the data's own layout and no letters.
    fill_store(root.path(), false);
    open_viewer(c, &base, "blobs").await;
    let got = js(c, "const s = window.voltileTest.slices().layouts; return [s.z.plane, s.z.labels, s.z.right, s.z.down, document.getElementById('convention-label').hidden];").await;
    assert_eq!(
        got,
        json!(["x–y", null, {"axis": 0, "sign": 1}, {"axis": 1, "sign": 1}, true])
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// Where a slice crosses the lens it is drawn from the lens's finer level: a one-voxel
/// checkerboard (0 / 200, 128³) averages to a flat 100 at level 1, so at level-0 resolution the
/// slice alternates inside the lens's footprint and is flat outside it; a slice past the lens
/// is flat everywhere.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slices_are_drawn_at_the_lens_level_where_they_cross_the_lens() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    {
        let vol = voltile_core::Volume::<u8>::from_fn(
            voltile_core::Dims::new(128, 128, 128),
            |x, y, z| {
                if (x + y + z) % 2 == 0 { 0 } else { 200 }
            },
        );
        let mut r = voltile_formats::memory::MemoryReader::new(
            vol.into(),
            voltile_core::Spacing::default(),
            "checkerboard",
        );
        let opts = voltile_store::ImportOptions {
            chunk: 16,
            ..voltile_store::ImportOptions::default()
        };
        voltile_store::Store::open(root.path())
            .unwrap()
            .import("checker", &mut r, &opts, &voltile_store::NoProgress)
            .unwrap();
    }
    let addr = start_server(root.path(), test_limits()).await;
    let Some(br) = browser(800, 600, false).await else {
        return;
    };
    let c = &br.c;
    c.goto(&format!("http://{addr}/api/status")).await.unwrap();
    let got = js_async(
        c,
        r#"const post = (url, body) => fetch(url, {method: "POST", headers: {"content-type": "application/json"}, body: JSON.stringify(body)});
           const id = (await (await post('/api/scenes', {dataset: 'checker'})).json()).id;
           const ev = await post(`/api/scenes/${id}/events`, [
             {type: 'set-levels', context: {kind: 'fixed', level: 1}, lens: {kind: 'fixed', level: 0}},
             {type: 'set-lens', region: {min: [32, 32, 0], max: [96, 96, 64]}}]);
           if (!ev.ok) return 'error: ' + await ev.text();
           const slice = async (index) => {
             const r = await fetch(`/api/scenes/${id}/slice?axis=z&index=${index}&color=gray&window=200&center=100&width=128&height=128`);
             const cv = new OffscreenCanvas(128, 128); const g = cv.getContext('2d'); g.drawImage(await createImageBitmap(await r.blob()), 0, 0);
             const px = g.getImageData(0, 0, 128, 128).data;
             // Mean |difference| of horizontal neighbours inside the lens footprint and outside.
             let inside = 0, ni = 0, outside = 0, no = 0;
             for (let y = 1; y < 127; y++) for (let x = 1; x < 126; x++) {
               const d = Math.abs(px[(y * 128 + x) * 4] - px[(y * 128 + x + 1) * 4]);
               if (x >= 36 && x < 91 && y >= 36 && y < 92) { inside += d; ni++; }
               else if (x < 26 || x > 102 || y < 26 || y > 102) { outside += d; no++; }
             }
             return {level: r.headers.get('x-voltile-level'), lens: r.headers.get('x-voltile-lens-level'), inside: inside / ni, outside: outside / no};
           };
           const info = await (await fetch('/api/datasets/checker')).json();
           const st = (await (await fetch(`/api/scenes/${id}`)).json()).state;
           return {crossing: await slice(40), past: await slice(80), levels: info.levels.length, cl: st.context_level, lens: st.lens};"#,
    )
    .await;
    let f = |k: &str, v: &str| got[k][v].as_f64().unwrap();
    assert_eq!(got["crossing"]["level"], json!("1"), "{got}");
    assert_eq!(got["crossing"]["lens"], json!("0"), "{got}");
    assert!(
        f("crossing", "inside") > 200.0,
        "the checkerboard at full resolution in the lens: {got}"
    );
    assert!(
        f("crossing", "outside") < 5.0,
        "the flat level 1 around it: {got}"
    );
    assert_eq!(
        got["past"]["lens"],
        json!(null),
        "a slice past the lens: {got}"
    );
    assert!(
        f("past", "inside") < 5.0 && f("past", "outside") < 5.0,
        "{got}"
    );
    br.c.clone().close().await.unwrap();
}

/// The crop box (in the clip-plane panel): dragging "x to" down to voxel 31 crops the scene to
/// x < 32, and the picture is the one a clip plane keeping x < 32 makes (the renderer's other
/// way of cutting, the truth here); "whole volume" takes the crop away.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_crop_box_draws_only_the_voxels_inside_it() {
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path(), false);
    let addr = start_server(root.path(), test_limits()).await;
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    open_viewer(c, &format!("http://{addr}"), "blobs").await;
    let whole = pixels(c).await;
    click(c, "clip-button").await;
    // Opening the panel adds a first plane facing the camera: removed, so that only the crop
    // cuts.
    wait_js(
        c,
        "the panel's first plane",
        "return window.voltileTest.state().clip_planes.length;",
        |v| v == &json!(1),
    )
    .await;
    click(c, "clip-remove").await;
    wait_js(
        c,
        "no clip plane",
        "return window.voltileTest.state().clip_planes.length;",
        |v| v == &json!(0),
    )
    .await;
    assert_eq!(
        js(c, "return document.getElementById('crop-on').checked;").await,
        json!(false)
    );
    assert_eq!(
        js(c, "return document.getElementById('crop-x-max').max;").await,
        json!("63")
    );
    // A drag of the slider: a few input events, then the change.
    js(
        c,
        "const s = document.getElementById('crop-x-max');
         for (const v of [50, 40, 31]) { s.value = String(v); s.dispatchEvent(new Event('input', {bubbles: true})); }
         s.dispatchEvent(new Event('change', {bubbles: true})); return 1;",
    )
    .await;
    wait_js(
        c,
        "the crop in the scene",
        "return window.voltileTest.state().crop;",
        |v| v == &json!({"min": [0, 0, 0], "max": [32, 64, 64]}),
    )
    .await;
    assert_eq!(
        js(c, "return document.getElementById('crop-on').checked;").await,
        json!(true)
    );
    settle(c).await;
    let cropped = pixels(c).await;
    assert!(
        common::grid_difference(&whole, &cropped) > 0.1,
        "the crop changes the picture: {whole} vs {cropped}"
    );
    // Back to the whole volume, then the same cut as a clip plane.
    click(c, "crop-reset").await;
    wait_js(
        c,
        "no crop",
        "return window.voltileTest.state().crop;",
        |v| v.is_null(),
    )
    .await;
    assert_eq!(js(c, "return [document.getElementById('crop-on').checked, document.getElementById('crop-x-max').value];").await, json!([false, "63"]));
    js_async(
        c,
        r#"const V = window.voltileTest;
           await fetch(`/api/scenes/${V.scene().id}/events`, {method: "POST", headers: {"content-type": "application/json"},
             body: JSON.stringify({type: "set-clip-planes", planes: [{point: [32, 32, 32], normal: [-1, 0, 0]}]})}); return 1;"#,
    )
    .await;
    wait_js(
        c,
        "the clip plane",
        "return window.voltileTest.state().clip_planes.length;",
        |v| v == &json!(1),
    )
    .await;
    settle(c).await;
    let clipped = pixels(c).await;
    let d = common::grid_difference(&cropped, &clipped);
    assert!(
        d < 0.02,
        "crop x < 32 and the clip plane x < 32 draw the same: {d}"
    );
    assert_no_console_errors(c, "viewer").await;
    br.c.clone().close().await.unwrap();
}

/// The 16 × 16 brightness grid of `pixels` mirrored left to right.
fn mirrored_grid(p: &Value) -> Value {
    let g = p["grid"].as_array().unwrap();
    let m: Vec<Value> = (0..256)
        .map(|i| g[i / 16 * 16 + 15 - i % 16].clone())
        .collect();
    json!({"grid": m})
}

/// A left-handed dataset (the same anatomy stored with x towards the patient's left) looks in
/// the viewer as it does stored right-handed: the same picture, not its mirror image, and the
/// axes marker's x (towards L) points to the right. The vertical-exaggeration control (dataset
/// panel) stretches the chosen axis: z by default, the axis in a unit of time for a seismic
/// cube; the scene's exaggeration and world spacing follow, and so does the picture.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_left_handed_dataset_is_not_mirrored_and_an_axis_can_be_exaggerated() {
    use voltile_core::Frame;
    let _serial = common::serial().await;
    let root = tempfile::tempdir().unwrap();
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    octant_dataset(root.path(), "ras", Frame::Ras, id, false);
    let las = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    octant_dataset(root.path(), "las", Frame::Ras, las, true);
    let addr = start_server(root.path(), test_limits()).await;
    let base = format!("http://{addr}");
    let Some(br) = browser(1280, 800, false).await else {
        return;
    };
    let c = &br.c;
    let x_mark = |m: &Value| {
        let x = &m["axes"][0];
        (
            x["label"].as_str().unwrap().to_string(),
            x["dx"].as_f64().unwrap(),
        )
    };
    let marks = "return window.voltileTest.marks();";

    open_viewer(c, &base, "ras").await;
    let p_ras = pixels(c).await;
    let m = wait_js(c, "the marks", marks, |v| v["axes"].is_array()).await;
    let (label, dx) = x_mark(&m);
    // Seen from the front, the patient's right is on the viewer's left.
    assert!(label == "x R" && dx < -0.5, "RAS: {m}");

    open_viewer(c, &base, "las").await;
    let p_las = pixels(c).await;
    let m = wait_js(c, "the marks", marks, |v| v["axes"].is_array()).await;
    let (label, dx) = x_mark(&m);
    assert!(label == "x L" && dx > 0.5, "LAS: {m}");
    let state = js(c, "return window.voltileTest.state();").await;
    assert_eq!(state["camera"]["mirror"], json!(true), "{state}");
    let same = grid_difference(&p_ras, &p_las);
    let mirror_image = grid_difference(&p_ras, &mirrored_grid(&p_las));
    assert!(
        same < 0.03 && mirror_image > 5.0 * same.max(0.01),
        "LAS vs RAS {same}, vs RAS mirrored {mirror_image}"
    );

    // The exaggeration: z by default here, "x (ms)" first for a seismic cube's samples.
    let vertical = js_async(
        c,
        "const m = await import('/viewer/info.js');
         return [m.verticalAxis({space: {units: ['millisecond', 'meter', 'meter']}}), m.verticalAxis({space: {units: [null, null, null]}}), m.verticalAxis(null)];",
    )
    .await;
    assert_eq!(vertical, json!([0, 2, 2]));
    click(c, "info-button").await;
    let axis = js(
        c,
        "const s = document.getElementById('exaggeration-axis'); return [s.value, s.options[2].textContent];",
    )
    .await;
    assert_eq!(axis, json!(["2", "z"]));
    let rev = js(c, "return window.voltileTest.scene().rev;").await;
    js(
        c,
        "const e = document.getElementById('exaggeration'); e.value = '2'; e.dispatchEvent(new Event('change')); return 1;",
    )
    .await;
    let st = wait_js(
        c,
        "the exaggerated scene",
        "return window.voltileTest.state();",
        |v| v["exaggeration"][2].as_f64() == Some(2.0),
    )
    .await;
    let nums = |v: &Value, keys: &[&str]| -> Vec<f64> {
        keys.iter().map(|k| v[*k].as_f64().unwrap()).collect()
    };
    let ex: Vec<f64> = st["exaggeration"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(ex, [1.0, 1.0, 2.0], "{st}");
    assert_eq!(
        nums(&st["spacing"], &["x", "y", "z"]),
        [1.0, 1.0, 2.0],
        "{st}"
    );
    settled_frame(c, rev.as_u64().unwrap() + 1).await;
    let p_tall = pixels(c).await;
    let changed = grid_difference(&p_las, &p_tall);
    assert!(changed > 0.1, "the picture after stretching z: {changed}");
    assert_no_console_errors(c, "viewer").await;
}
