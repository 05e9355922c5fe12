//! The scene's "cut face shows data" setting reaches the renderer: a frame with it on differs
//! from the same frame with it off exactly where the cut plane's face is seen (an orthographic
//! view straight at an axis-aligned cut, so the face's pixels are known analytically), and a
//! scene over a real WebSocket carries the setting in its state.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use serde_json::json;
use voltile_core::camera::Camera;
use voltile_protocol::{ClipPlane, FrameFormat, LevelChoice, SceneEvent, SceneState};
use voltile_render::Quality;
use voltile_server::{AppState, Demo, ServerConfig};

#[test]
fn a_frame_with_cut_faces_differs_from_one_without_exactly_on_the_face() {
    let root = tempfile::tempdir().unwrap();
    fill_store(root.path());
    let mut cfg = ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = Demo::Off;
    let app = AppState::new(&cfg).unwrap();
    let info = app.store.dataset("blobs").unwrap().info().clone();
    // blobs: 80×72×66 voxels of unit size, the box [0, 80]×[0, 72]×[0, 66].
    assert_eq!(info.dims.to_array(), [80, 72, 66]);
    assert_eq!(info.spacing.to_array(), [1.0, 1.0, 1.0]);
    let mut st = SceneState::for_dataset("blobs", info.dims, info.spacing, 1, info.value_range);
    let centre = [40.0, 36.0, 33.0];
    // Looking along +x from the removed side of the plane x = 40 (which keeps x ≥ 40); 100 world
    // units on 100 pixels, centred on the box's centre in y and z.
    let camera = Camera::look_at([-300.0, 36.0, 33.0], centre, [0.0, 0.0, 1.0]).orthographic(100.0);
    for ev in [
        SceneEvent::SetCamera { camera },
        SceneEvent::SetLens { region: None },
        SceneEvent::SetLevels {
            context: LevelChoice::Fixed(0),
            lens: LevelChoice::Fixed(0),
        },
        SceneEvent::SetClipPlanes {
            planes: vec![ClipPlane {
                point: centre,
                normal: [1.0, 0.0, 0.0],
            }],
            cut_face_opacity: None,
        },
    ] {
        st.apply(&ev).unwrap();
    }
    let frame = |st: &SceneState| {
        app.frames
            .render(st, &voltile_protocol::ViewSpec::new(100, 100), |_| {
                (Quality::default(), FrameFormat::Png)
            })
            .unwrap()
            .pixels
            .unwrap()
    };
    let off = frame(&st);
    st.apply(&SceneEvent::SetClipPlanes {
        planes: st.clip_planes.clone(),
        cut_face_opacity: Some(1.0),
    })
    .unwrap();
    let on = frame(&st);
    // The face x = 40, y ∈ [0, 72], z ∈ [0, 66] covers the pixel columns whose centres lie in
    // [14, 86) and the rows in [17, 83) (symmetric about the image centre, so the same whichever
    // way the image's rows and columns run). Pixels within one of its edge may go either way.
    let (mut inside, mut inside_differ) = (0u32, 0u32);
    for y in 0..100u32 {
        for x in 0..100u32 {
            let (cx, cy) = (x as f64 + 0.5, y as f64 + 0.5);
            let differ = on.pixel(x, y) != off.pixel(x, y);
            let core = (15.0..85.0).contains(&cx) && (18.0..82.0).contains(&cy);
            let outside = !(13.0..87.0).contains(&cx) || !(16.0..84.0).contains(&cy);
            if outside {
                assert!(!differ, "pixel ({x}, {y}) off the cut face changed");
            }
            if core {
                inside += 1;
                inside_differ += u32::from(differ);
            }
        }
    }
    // Where the data on the face are near the bottom of the grayscale ramp the opaque face is
    // as black as the background, so not every face pixel changes (about 89 % do).
    assert!(
        inside_differ * 4 >= inside * 3,
        "the cut face shows data: {inside_differ} of {inside} pixels on it changed"
    );
    // Opacity 0 is "off": the same picture as without the setting.
    st.apply(&SceneEvent::SetClipPlanes {
        planes: st.clip_planes.clone(),
        cut_face_opacity: Some(0.0),
    })
    .unwrap();
    let again = frame(&st);
    assert_eq!(again.pixel(50, 50), off.pixel(50, 50));
    assert!((0..100).all(|y| (0..100).all(|x| again.pixel(x, y) == off.pixel(x, y))));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cut_face_setting_travels_in_the_scene_state() {
    let s = start().await;
    let id = new_scene(s.addr, "blobs").await;
    let mut a = ws_connect(s.addr, &id).await;
    let w = ws_until(&mut a, "welcome").await;
    assert_eq!(w["state"]["cut_face_opacity"], 0.0);
    let plane = json!({"point": [40, 36, 33], "normal": [1, 0, 0]});
    ws_send(
        &mut a,
        json!({"type": "set-clip-planes", "planes": [plane], "cut_face_opacity": 1.0}),
    )
    .await;
    let st = ws_until(&mut a, "state").await;
    assert_eq!(st["state"]["cut_face_opacity"], 1.0);
    // Without the field the planes move and the setting stays; out of range is refused.
    ws_send(&mut a, json!({"type": "set-clip-planes", "planes": []})).await;
    let st = ws_until(&mut a, "state").await;
    assert_eq!(st["state"]["cut_face_opacity"], 1.0);
    assert_eq!(st["state"]["clip_planes"], json!([]));
    ws_send(
        &mut a,
        json!({"type": "set-clip-planes", "planes": [], "cut_face_opacity": 2.0}),
    )
    .await;
    let e = ws_until(&mut a, "error").await;
    assert!(
        e["message"].as_str().unwrap().contains("cut_face_opacity"),
        "{e}"
    );
}
