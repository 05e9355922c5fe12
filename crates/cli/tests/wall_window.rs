//! `voltile wall` with window tiles, on a real X server (Xvfb): each tile's window shows its
//! picture pixel for pixel where its monitor is (read back from Xvfb's framebuffer file), a
//! fullscreen tile covers its screen with the picture centred on black, the master's keys and
//! mouse (sent by xdotool) steer the scene — a zoom key gives exactly the scene zoomed by
//! `voltile render` — and Esc stops the wall with exit 0. Without a display the wall stops
//! with one error before rendering.
//!
//! Needs `Xvfb` and `xdotool` (Debian's `xvfb`, `xdotool`; the README's test command installs
//! them and sets `VOLTILE_REQUIRE_XVFB=1`, so that a missing one fails instead of skipping).
#![allow(clippy::unwrap_used)]

mod wall_common;

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wall_common::*;

/// Whether Xvfb and xdotool are here; `false` skips (unless they are required).
fn have_x_tools() -> bool {
    let found = |tool: &str| {
        Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    let have = found("Xvfb") && found("xdotool");
    if !have {
        assert!(
            std::env::var_os("VOLTILE_REQUIRE_XVFB").is_none(),
            "VOLTILE_REQUIRE_XVFB is set but Xvfb or xdotool is missing (apt-get install xvfb xdotool)"
        );
        eprintln!("skipping: Xvfb or xdotool not installed");
    }
    have
}

/// An Xvfb server on a free display number, its framebuffer in a file; killed on drop.
struct Xvfb {
    display: String,
    fbdir: tempfile::TempDir,
    child: Child,
}

impl Xvfb {
    fn start(width: u32, height: u32) -> Xvfb {
        let fbdir = tempfile::tempdir().unwrap();
        for n in 90..190 {
            // A display in use: its lock names a live process. (A lock left by a killed
            // server is stale, and Xvfb takes the number over; skipping those ran out of
            // numbers on a machine where a hundred test runs had been killed.)
            let lock = std::fs::read_to_string(format!("/tmp/.X{n}-lock")).ok();
            let owner_alive = lock.as_ref().is_some_and(|l| {
                l.trim()
                    .parse::<u32>()
                    .map_or(true, |pid| Path::new(&format!("/proc/{pid}")).exists())
            });
            if owner_alive {
                continue;
            }
            let mut child = Command::new("Xvfb")
                .arg(format!(":{n}"))
                .args(["-screen", "0", &format!("{width}x{height}x24")])
                .args(["-fbdir", fbdir.path().to_str().unwrap()])
                .args(["-nolisten", "tcp"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            let socket = PathBuf::from(format!("/tmp/.X11-unix/X{n}"));
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(15) {
                if socket.exists() && fbdir.path().join("Xvfb_screen0").exists() {
                    return Xvfb {
                        display: format!(":{n}"),
                        fbdir,
                        child,
                    };
                }
                if child.try_wait().unwrap().is_some() {
                    break; // Lost the race for this number: try the next.
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        panic!("no Xvfb display could be started");
    }

    /// The screen as RGB rows, from the XWD file Xvfb keeps its framebuffer in.
    fn screen(&self) -> Image {
        let bytes = std::fs::read(self.fbdir.path().join("Xvfb_screen0")).unwrap();
        let word = |i: usize| u32::from_be_bytes(bytes[i * 4..i * 4 + 4].try_into().unwrap());
        let (header, width, height) = (word(0) as usize, word(4), word(5));
        let (bits_per_pixel, bytes_per_line, colours) = (word(11), word(12) as usize, word(19));
        assert_eq!(
            bits_per_pixel, 32,
            "a 24-bit Xvfb screen keeps 32-bit pixels"
        );
        let start = header + colours as usize * 12;
        let mut rgba = Vec::with_capacity((width * height * 4) as usize);
        for y in 0..height as usize {
            let row = &bytes[start + y * bytes_per_line..];
            for x in 0..width as usize {
                // Little-endian 0RGB words: B, G, R, 0.
                let p = &row[x * 4..x * 4 + 4];
                rgba.extend_from_slice(&[p[2], p[1], p[0], 255]);
            }
        }
        Image {
            width,
            height,
            rgba,
        }
    }

    fn xdotool(&self, args: &[&str]) -> String {
        let out = Command::new("xdotool")
            .args(args)
            .env("DISPLAY", &self.display)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "xdotool {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A picture as the screen shows it: composited over black.
fn over_black(im: &Image) -> Image {
    let mut out = im.clone();
    for p in out.rgba.chunks_exact_mut(4) {
        let a = p[3] as u32;
        for c in &mut p[..3] {
            *c = ((*c as u32 * a + 127) / 255) as u8;
        }
        p[3] = 255;
    }
    out
}

/// A wall file `name` of `display` (a `[grid]` or `[[tile]]` text) whose tiles are windows,
/// `fullscreen` as given (`None`: the default).
fn window_wall(d: &Data, name: &str, display: &str, fullscreen: Option<bool>) -> PathBuf {
    let fullscreen = fullscreen.map_or(String::new(), |f| format!("fullscreen = {f}\n"));
    wall_file(
        d,
        name,
        &format!("{display}[output]\nkind = \"window\"\n{fullscreen}"),
    )
}

/// A running wall with its stderr collected line by line.
struct RunningWall {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
}

impl RunningWall {
    fn start(display: &str, args: &[&str]) -> RunningWall {
        let mut child = voltile()
            .args(args)
            .env("DISPLAY", display)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let lines = log.clone();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                lines.lock().unwrap().push(line);
            }
        });
        RunningWall { child, log }
    }

    fn log(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }

    /// Waits (at most a minute) for a line holding `text`; the wall must still run.
    fn wait_for(&mut self, text: &str) {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(60) {
            if self.log.lock().unwrap().iter().any(|l| l.contains(text)) {
                return;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!("the wall ended ({status}) before {text:?}:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("no {text:?} within a minute:\n{}", self.log());
    }

    /// Waits (at most a minute) for the wall to end, and its exit status.
    fn wait_end(&mut self) -> std::process::ExitStatus {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(60) {
            if let Some(status) = self.child.try_wait().unwrap() {
                std::thread::sleep(Duration::from_millis(100)); // the last lines
                return status;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("the wall did not end within a minute:\n{}", self.log());
    }

    /// The last frame number the master logged as presented at full quality.
    fn last_full_frame(&self) -> u64 {
        let log = self.log.lock().unwrap();
        let line = log
            .iter()
            .rev()
            .find(|l| l.starts_with("wall frame ") && l.contains("(full "))
            .unwrap();
        line["wall frame ".len()..]
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    }
}

impl Drop for RunningWall {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Asserts that the screen shows `picture` (over black) at (`x`, `y`), allowing the X server
/// a moment to draw what was presented.
fn assert_on_screen(x11: &Xvfb, picture: &Image, x: u32, y: u32, what: &str) {
    let want = over_black(picture);
    let t0 = Instant::now();
    loop {
        let got = x11.screen().crop(x, y, picture.width, picture.height);
        if got == want {
            return;
        }
        if t0.elapsed() > Duration::from_secs(5) {
            let differ = got
                .rgba
                .chunks(4)
                .zip(want.rgba.chunks(4))
                .filter(|(a, b)| a != b)
                .count();
            panic!(
                "{what}: {differ} of {} pixels on screen differ from the tile's frame",
                picture.width * picture.height
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn window_tiles_show_their_frames_where_their_monitors_are_and_the_masters_input_steers() {
    if !have_x_tools() {
        return;
    }
    let d = data();
    let scene = scene(&d, "persp", false);
    let (tw, th) = (80, 96);
    let x11 = Xvfb::start(320, 200);
    // Two monitors side by side with a mullion; one process shows both windows, side by side
    // on its screen (the mullion is the monitors' bezels, not screen pixels).
    let wall = window_wall(&d, "desk", &grid(2, 1, tw, th, 8, 0, "mono"), Some(false));
    let frames = d.dir.path().join("desk-frames");
    let mut w = RunningWall::start(
        &x11.display,
        &[
            "wall",
            s(&wall),
            "--scene-file",
            s(&scene),
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
        ],
    );
    w.wait_for("presented revision 7 as frame 0000");
    let frame =
        |n: u64, tile: &str| Image::read(&frames.join(format!("tile-{tile}/frame_{n:04}.png")));
    // The frames are the wall's tiles (the PNG path's own test stitches them against one
    // render), and the windows show them pixel for pixel.
    let full = render_full(&d, &scene, 2 * tw + 8, th);
    assert_grid_stitches(&frames, &full, (2, 1, tw, th, 8, 0));
    assert_on_screen(&x11, &frame(0, "r0c0"), 0, 0, "tile r0c0 at revision 7");
    assert_on_screen(&x11, &frame(0, "r0c1"), tw, 0, "tile r0c1 at revision 7");
    // Nothing outside the two windows.
    let screen = x11.screen();
    assert!(
        screen.crop(2 * tw, 0, 320 - 2 * tw, 200).lit() == 0
            && screen.crop(0, th, 320, 200 - th).lit() == 0,
        "pixels lit outside the windows"
    );

    // `z` in the master's window zooms 1.2×: the refined frame is the saved scene zoomed,
    // rendered by `voltile render`.
    let window = x11.xdotool(&["search", "--name", "voltile wall desk: tile r0c1"]);
    x11.xdotool(&["windowfocus", "--sync", &window, "key", "z"]);
    w.wait_for("presented revision 8");
    w.wait_for("revision 8 (full");
    let zoomed = {
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&scene).unwrap()).unwrap();
        let mut st: voltile_protocol::SceneState =
            serde_json::from_value(doc["state"].clone()).unwrap();
        st.apply(&voltile_protocol::SceneEvent::Zoom { factor: 1.2 })
            .unwrap();
        let path = d.dir.path().join("zoomed.json");
        let doc = serde_json::json!({"id": "zoomed", "rev": 8, "state": st});
        std::fs::write(&path, doc.to_string()).unwrap();
        path
    };
    let n = w.last_full_frame();
    let full = render_full(&d, &zoomed, 2 * tw + 8, th);
    let left = frame(n, "r0c0");
    assert!(
        left == full.crop(0, 0, tw, th),
        "the zoomed left tile (a key that counted twice zooms 1.44×)"
    );
    assert!(
        frame(n, "r0c1") == full.crop(tw + 8, 0, tw, th),
        "the zoomed right tile"
    );
    assert!(left != frame(0, "r0c0"), "the zoom changed nothing");
    assert_on_screen(&x11, &left, 0, 0, "tile r0c0 zoomed");

    // A left drag across the left window rotates the scene: a new revision, another picture.
    x11.xdotool(&["mousemove", "--sync", "30", "48"]);
    x11.xdotool(&["mousedown", "1"]);
    x11.xdotool(&["mousemove", "--sync", "70", "52"]);
    x11.xdotool(&["mouseup", "1"]);
    w.wait_for("revision 9 (full");
    let rotated = frame(w.last_full_frame(), "r0c0");
    assert!(rotated != left, "the drag changed nothing");
    assert_on_screen(&x11, &rotated, 0, 0, "tile r0c0 rotated");

    // Esc stops the wall, with exit 0.
    x11.xdotool(&["windowfocus", "--sync", &window, "key", "Escape"]);
    let status = w.wait_end();
    assert!(status.success(), "{status}:\n{}", w.log());
    assert!(
        w.log().contains("wall: stopped from the master's window"),
        "{}",
        w.log()
    );
}

#[test]
fn a_fullscreen_tile_covers_its_screen_with_the_picture_centred_and_needs_no_frames_folder() {
    if !have_x_tools() {
        return;
    }
    let d = data();
    let scene = scene(&d, "persp", false);
    let (tw, th) = (80, 60);
    // A monitor larger than the tile: the picture sits in its middle, on black.
    let x11 = Xvfb::start(120, 90);
    // Without a frames folder the master's timings go where `--timings` says.
    let timings = d.dir.path().join("kiosk-timings.jsonl");
    let wall = window_wall(&d, "kiosk", &grid(1, 1, tw, th, 0, 0, "mono"), None);
    let mut w = RunningWall::start(
        &x11.display,
        &[
            "wall",
            s(&wall),
            "--scene-file",
            s(&scene),
            "--store",
            s(&d.store),
            "--timings",
            s(&timings),
        ],
    );
    w.wait_for("presented revision 7 as frame 0000");
    let full = render_full(&d, &scene, tw, th);
    assert_on_screen(&x11, &full, 20, 15, "the fullscreen tile");
    let screen = x11.screen();
    let black_border = [
        screen.crop(0, 0, 120, 15),
        screen.crop(0, 75, 120, 15),
        screen.crop(0, 0, 20, 90),
        screen.crop(100, 0, 20, 90),
    ];
    assert!(
        black_border.iter().all(|b| b.lit() == 0),
        "the screen around the picture is not black"
    );
    // The window's close button (as a window manager sends it) stops the wall too.
    let window = x11.xdotool(&["search", "--name", "voltile wall kiosk: tile r0c0"]);
    x11.xdotool(&["windowclose", &window]);
    let status = w.wait_end();
    assert!(status.success(), "{status}:\n{}", w.log());
    let log = std::fs::read_to_string(&timings).unwrap();
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    assert_eq!(
        (first["frame"].as_u64(), first["rev"].as_u64()),
        (Some(0), Some(7)),
        "{log}"
    );
}

/// A wall that follows a served scene shows it in its window; the scene is the viewers' to
/// edit, so the master's keys do not change it, but Esc still stops the wall.
#[test]
fn a_window_wall_following_a_served_scene_ignores_its_keys_but_stops_on_esc() {
    if !have_x_tools() {
        return;
    }
    let d = data();
    let server = serve(&d.store);
    let (id, rev) = served_scene(&server);
    let (saved, _) = save_served_scene(&d, &server, &id);
    let (tw, th) = (64, 48);
    let x11 = Xvfb::start(100, 80);
    let wall = window_wall(&d, "live", &grid(1, 1, tw, th, 0, 0, "mono"), Some(false));
    let url = format!("http://{}/?scene={id}", server.addr);
    let mut w = RunningWall::start(
        &x11.display,
        &["wall", s(&wall), "--scene", &url, "--store", s(&d.store)],
    );
    w.wait_for(&format!("presented revision {rev} as frame 0000"));
    let full = render_full(&d, &saved, tw, th);
    assert_on_screen(&x11, &full, 0, 0, "the live tile");
    let window = x11.xdotool(&["search", "--name", "voltile wall live: tile r0c0"]);
    x11.xdotool(&["windowfocus", "--sync", &window, "key", "z"]);
    std::thread::sleep(Duration::from_millis(500));
    x11.xdotool(&["windowfocus", "--sync", &window, "key", "Escape"]);
    let status = w.wait_end();
    assert!(status.success(), "{status}:\n{}", w.log());
    let log = w.log();
    assert!(
        log.contains("wall: stopped from the master's window"),
        "{log}"
    );
    assert!(
        !log.contains(&format!("presented revision {}", rev + 1)),
        "a key changed the served scene's wall:\n{log}"
    );
}

#[test]
fn window_tiles_without_a_display_and_png_tiles_without_a_folder_stop_before_rendering() {
    let d = data();
    let scene = scene(&d, "persp", false);
    let windows = window_wall(&d, "win", &grid(1, 1, 40, 30, 0, 0, "mono"), None);
    let pngs = wall_file(&d, "pngs", &grid(1, 1, 40, 30, 0, 0, "mono"));
    let run = |wall: &Path, display: Option<&str>| {
        let mut c = voltile();
        c.args([
            "wall",
            s(wall),
            "--scene-file",
            s(&scene),
            "--store",
            s(&d.store),
        ]);
        match display {
            Some(v) => c.env("DISPLAY", v),
            None => c.env_remove("DISPLAY"),
        };
        let out = c.output().unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    for display in [None, Some("")] {
        let log = run(&windows, display);
        assert!(
            log.contains("win.toml: tile \"r0c0\" is shown in a window (rank 0): no X display")
                && !log.contains("presented"),
            "{log}"
        );
    }
    let log = run(&pngs, Some(":0"));
    assert!(
        log.contains("pngs.toml: tile \"r0c0\" presents numbered PNG frames (its output is \"png\"): give --frames DIR")
            && !log.contains("presented"),
        "{log}"
    );
}
