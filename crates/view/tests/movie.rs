//! The keyframe file and the interpolation between keyframes, against truths computed here by
//! hand: the eye of a 90° orbit from trigonometry (an analytic slerp), linear means of the
//! numbers, rounded time steps; and every bad file refused with the file and field named.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use voltile_core::tf::TransferFunction;
use voltile_core::{Dims, Spacing};
use voltile_protocol::{RenderMode, SceneState};
use voltile_view::movie::{KeyAssets, Movie, MovieError, parse_keyframes};

const D: u64 = 64;

/// The state a movie of a 64³ dataset with 5 steps starts from.
fn base() -> SceneState {
    let mut s = SceneState::for_dataset(
        "ball",
        Dims::new(D, D, D),
        Spacing::default(),
        5,
        (0.0, 255.0),
    );
    s.lens = None;
    s
}

struct NoAssets;

impl KeyAssets for NoAssets {
    fn scene(&self, name: &str) -> Result<SceneState, String> {
        if name == "saved.json" {
            let mut s = base();
            s.shading = true;
            s.t = 3;
            Ok(s)
        } else {
            Err(format!("{name}: no such scene"))
        }
    }
    fn transfer_function(&self, name: &str) -> Result<TransferFunction, String> {
        Err(format!("{name}: no such file"))
    }
}

fn movie(text: &str) -> Movie {
    let path = Path::new("keys.toml");
    let file = parse_keyframes(path, text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    file.resolve(path, base(), &NoAssets)
        .unwrap_or_else(|e| panic!("{e}\n{text}"))
}

/// The error of a bad file: parsing, or resolving against the 64³ × 5 dataset.
fn refused(text: &str) -> String {
    let path = Path::new("keys.toml");
    let e: MovieError = match parse_keyframes(path, text) {
        Err(e) => e,
        Ok(f) => match f.resolve(path, base(), &NoAssets) {
            Err(e) => e,
            Ok(_) => panic!("accepted:\n{text}"),
        },
    };
    let msg = e.to_string();
    eprintln!("{msg}");
    assert!(msg.starts_with("keys.toml: "), "{msg}");
    msg
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    (0..3).all(|i| (a[i] - b[i]).abs() <= tol)
}

#[test]
fn a_90_degree_orbit_passes_through_the_analytic_slerp_at_the_midpoint_frame() {
    // Cameras given as eye / target / up: at t = 0 on −y of the centre, at t = 1 on +x.
    let (c, r) = (32.0, 100.0);
    let m = movie(&format!(
        "dataset = \"ball\"\n\
         [[key]]\ntime = 0\ncamera = {{ eye = [{c}, {}, {c}], target = [{c}, {c}, {c}], up = [0, 0, 1] }}\n\
         [[key]]\ntime = 1\ncamera = {{ eye = [{}, {c}, {c}], target = [{c}, {c}, {c}], up = [0, 0, 1] }}\n",
        c - r,
        c + r
    ));
    // 10 frames at 10 fps: frame 5 is the midpoint.
    assert_eq!(m.frame_count(10.0), 10);
    for (frame, angle_degrees) in [(5u64, 45.0f64), (2, 18.0), (9, 81.0)] {
        let cam = m.state_at(Movie::frame_time(frame, 10.0)).camera;
        let a = angle_degrees.to_radians();
        // Turning from −y towards +x about +z by `a`.
        let expected = [c + r * a.sin(), c - r * a.cos(), c];
        assert!(
            close(cam.eye, expected, 1e-9),
            "frame {frame}: eye {:?}, expected {expected:?}",
            cam.eye
        );
        assert!(close(cam.target, [c, c, c], 1e-12));
        assert!(close(cam.up, [0.0, 0.0, 1.0], 1e-12), "{:?}", cam.up);
        // On the orbit, not on the chord through the object (which passes at r/√2).
        assert!((cam.distance() - r).abs() < 1e-9);
    }
}

#[test]
fn an_orbit_with_elevation_and_a_zoom_interpolates_angle_and_distance() {
    // `orbit` keys: azimuth 0 → 90 at 30° elevation, distance 2 → 1 largest extents.
    let m = movie(
        "dataset = \"ball\"\n\
         [[key]]\ntime = 0\norbit = { azimuth_degrees = 0, elevation_degrees = 30, distance = 2 }\n\
         [[key]]\ntime = 2\norbit = { azimuth_degrees = 90, elevation_degrees = 30, distance = 1 }\n",
    );
    let cam = m.state_at(1.0).camera;
    let (az, el) = (45f64.to_radians(), 30f64.to_radians());
    let dist = 1.5 * D as f64;
    let c = D as f64 / 2.0;
    let expected = [
        c + dist * az.sin() * el.cos(),
        c - dist * az.cos() * el.cos(),
        c + dist * el.sin(),
    ];
    assert!(
        close(cam.eye, expected, 1e-9),
        "{:?} vs {expected:?}",
        cam.eye
    );
}

#[test]
fn numbers_are_linear_time_steps_rounded_and_discrete_settings_stepped() {
    let w = |lo: f64, hi: f64, op: f64| {
        format!(
            "{{ value_range = [{lo}, {hi}], gradient_range = [0, 10], color = [1, 0, 0], opacity = {op} }}"
        )
    };
    let m = movie(&format!(
        "dataset = \"ball\"\n\
         [[key]]\ntime = 0\nstep = 0\nmode = \"composite\"\nlens = {{ min = [0, 0, 0], max = [10, 10, 10] }}\n\
         tf = {{ domain = [0, 255], widgets = [{}] }}\n\
         slices = {{ x = 0, y = 10, z = 63 }}\n\
         [[key]]\ntime = 1\nstep = 4\nmode = \"mip\"\nlens = {{ min = [20, 20, 20], max = [40, 40, 40] }}\n\
         tf = {{ domain = [0, 255], widgets = [{}] }}\n\
         slices = {{ x = 63, y = 10, z = 1 }}\n",
        w(10.0, 50.0, 0.2),
        w(30.0, 90.0, 0.6)
    ));
    let s = m.state_at(0.5);
    let wd = &s.tf.widgets[0];
    assert_eq!(wd.value_range, [20.0, 70.0]);
    assert!((wd.opacity - 0.4).abs() < 1e-6);
    // Centre 5 → 30, size 10 → 20: at the midpoint centre 17.5, size 15.
    let lens = s.lens.unwrap();
    assert_eq!(lens.max[0] - lens.min[0], 15);
    assert!(((lens.min[0] + lens.max[0]) as f64 / 2.0 - 17.5).abs() <= 0.5);
    assert_eq!((s.slices.x, s.slices.y, s.slices.z), (32, 10, 32));
    // Step 0 → 4: 1.2 → 1, 1.6 → 2, 3.6 → 4.
    assert_eq!(m.state_at(0.3).t, 1);
    assert_eq!(m.state_at(0.4).t, 2);
    assert_eq!(m.state_at(0.9).t, 4);
    // The mode holds until the next keyframe's time, then changes.
    assert_eq!(m.state_at(0.999).mode, RenderMode::Composite);
    assert_eq!(m.state_at(1.0).mode, RenderMode::Mip);
    // Before the first and after the last keyframe their states hold.
    assert_eq!(m.state_at(-1.0), m.keys()[0].state);
    assert_eq!(m.state_at(7.0), m.keys()[1].state);
}

#[test]
fn transfer_functions_that_do_not_match_step_and_keyframes_inherit() {
    let m = movie(
        "dataset = \"ball\"\nsamples_per_voxel = 2\n\
         [[key]]\ntime = 0\ntf = \"hot\"\n\
         [[key]]\ntime = 1\ntf = { domain = [0, 255], widgets = [{ value_range = [0, 1], gradient_range = [0, 1], color = [1, 1, 1], opacity = 1 }] }\n\
         [[key]]\ntime = 2\nscene = \"saved.json\"\n\
         [[key]]\ntime = 3\nisovalue = 100\nmode = \"isosurface\"\n",
    );
    let hot = m.keys()[0].state.tf.clone();
    assert_eq!(hot.name, "hot");
    // Points vs one widget: no field-by-field match, so the first holds until the second.
    assert_eq!(m.state_at(0.9).tf, hot);
    assert_eq!(m.state_at(1.0).tf.widgets.len(), 1);
    // A keyframe's `scene` replaces what came before (its shading and step).
    let k2 = &m.keys()[2].state;
    assert!(k2.shading);
    assert_eq!(k2.t, 3);
    // Later keyframes inherit it; isosurfaces are shaded; every frame at full quality.
    let k3 = &m.keys()[3].state;
    assert_eq!(k3.t, 3);
    assert_eq!(k3.mode, RenderMode::Isosurface { value: 100.0 });
    assert!(!k3.quality.adaptive);
    assert_eq!(k3.quality.samples_per_voxel, 2.0);
}

#[test]
fn bad_keyframe_files_are_refused_naming_the_file_and_the_field() {
    let key = "[[key]]\ntime = 0\n[[key]]\ntime = 1\n";
    for (text, names) in [
        // Unknown fields at every depth, the shared types included.
        (format!("dataset = \"ball\"\nspeed = 2\n{key}"), "speed"),
        (
            "dataset = \"ball\"\n[[key]]\ntime = 0\nzoom = 2\n".to_string(),
            "zoom",
        ),
        (
            format!(
                "dataset = \"ball\"\n{key}camera = {{ eye = [0, -90, 0], target = [0, 0, 0], up = [0, 0, 1], fov = 30 }}\n"
            ),
            "key[1].camera.fov",
        ),
        (
            format!(
                "{key}tf = {{ domain = [0, 1], widgets = [{{ value_range = [0, 1], gradient_range = [0, 1], color = [1, 1, 1], opacity = 1, shape = \"x\" }}] }}\n"
            ),
            "key[1].tf.widgets[0].shape",
        ),
        (
            format!("{key}slices = {{ x = 1, y = 1, z = 1, w = 1 }}\n"),
            "key[1].slices.w",
        ),
        // Times: out of range, not increasing.
        ("[[key]]\ntime = -1\n".into(), "key[0].time"),
        ("[[key]]\ntime = nan\n".into(), "key[0].time"),
        ("[[key]]\ntime = 1e9\n".into(), "key[0].time"),
        (
            "[[key]]\ntime = 0\n[[key]]\ntime = 2\n[[key]]\ntime = 2\n".into(),
            "key[2].time",
        ),
        (
            "[[key]]\ntime = 0\n[[key]]\ntime = 2\n[[key]]\ntime = 1\n".into(),
            "key[2].time",
        ),
        ("duration = 3\n".into(), "key"),
        ("[[key]]\ntime = 0\n".into(), "duration"),
        (format!("duration = 0.5\n{key}"), "duration"),
        // Values.
        (format!("samples_per_voxel = 0\n{key}"), "samples_per_voxel"),
        (
            format!(
                "{key}orbit = {{ azimuth_degrees = 0, elevation_degrees = 0, distance = -1 }}\n"
            ),
            "key[1].orbit.distance",
        ),
        (format!("{key}step = 5\n"), "key[1].step"),
        (
            format!("{key}lens = {{ min = [0, 0, 0], max = [65, 1, 1] }}\n"),
            "key[1].lens",
        ),
        (format!("{key}isovalue = 3\n"), "key[1].isovalue"),
        (format!("{key}mode = \"isosurface\"\n"), "key[1].isovalue"),
        (format!("{key}tf = \"nope.json\"\n"), "key[1].tf"),
        (format!("{key}scene = \"other.json\"\n"), "key[1].scene"),
        (format!("{key}mode = \"volume\"\n"), "mode"),
        ("[[key]\ntime = 0\n".into(), "keys.toml"),
    ] {
        let msg = refused(&text);
        assert!(
            msg.contains(names),
            "{names:?} not named in {msg:?}\n{text}"
        );
    }
}

#[test]
fn parsing_never_panics_on_odd_text() {
    for text in [
        "",
        "\u{0}",
        "key = 3",
        "[[key]]",
        "[[key]]\ntime = \"now\"",
        "key = [[1]]",
        "[[key]]\ntime = 0\nlens = 3",
        "[[key]]\ntime = 0\nlens = \"some\"",
        "[[key]]\ntime = 0\ntf = []",
        "[[key]]\ntime = 0\ncamera = {}",
        "[[key]]\ntime = 0\nstep = -1",
        "[[key]]\ntime = 0\nclip_planes = [{ point = [0, 0], normal = [1, 0, 0] }]",
    ] {
        assert!(
            parse_keyframes(Path::new("k.toml"), text).is_err(),
            "{text:?}"
        );
    }
}

/// Keyframes given as JSON (the server's movie jobs) are the keyframe file they stand for: the
/// same movie as the TOML text, `null` read as absent, the TOML text handed back re-readable,
/// and unknown fields and bad values refused with the field named.
#[test]
fn keyframes_as_json_are_the_keyframe_file_they_stand_for() {
    use voltile_view::movie::keyframes_from_json;
    let path = Path::new("keyframes");
    let toml_text = r#"
[[key]]
time = 0.0
orbit = { azimuth_degrees = 0.0, elevation_degrees = 20.0, distance = 2.2 }
[[key]]
time = 2.0
orbit = { azimuth_degrees = 90.0, elevation_degrees = 20.0, distance = 2.2 }
tf = "hot"
step = 3
"#;
    let json = serde_json::json!({
        "duration": null,
        "key": [
            {"time": 0, "orbit": {"azimuth_degrees": 0, "elevation_degrees": 20, "distance": 2.2}, "lens": null},
            {"time": 2, "orbit": {"azimuth_degrees": 90, "elevation_degrees": 20, "distance": 2.2}, "tf": "hot", "step": 3},
        ],
    });
    let (file, text) = keyframes_from_json(path, &json).unwrap();
    let from_json = file.resolve(path, base(), &NoAssets).unwrap();
    assert_eq!(from_json, movie(toml_text));
    assert_eq!(parse_keyframes(path, &text).unwrap(), file, "{text}");

    let bad = |v: serde_json::Value| keyframes_from_json(path, &v).unwrap_err().to_string();
    let e = bad(serde_json::json!({"key": [{"time": 0, "fov": 40}]}));
    assert!(
        e.contains("key[0].fov") && e.contains("unknown field"),
        "{e}"
    );
    let e = bad(serde_json::json!({"key": [{"time": 1}, {"time": 0.5}]}));
    assert!(e.contains("key[1].time"), "{e}");
    let e = bad(serde_json::json!({"key": []}));
    assert!(e.contains("no [[key]]"), "{e}");
    let e = bad(serde_json::json!([1, 2]));
    assert!(e.contains("JSON object"), "{e}");
}
