//! `voltile movie` end to end: the real binary on a generated dataset, the MP4 checked by
//! ffprobe (frame count and duration as another tool reads them), a run killed half way
//! (`VOLTILE_FAULT=movie:after-frame-N`, an `abort()` like `kill -9`) resumed without
//! rendering again what it had written, ffmpeg missing and ffmpeg failing half way, and bad
//! keyframe files. Needs ffmpeg / ffprobe (the test command installs Debian's); without them
//! the MP4 tests are skipped unless `VOLTILE_REQUIRE_FFMPEG=1`.
#![allow(clippy::unwrap_used)]

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn voltile() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_voltile"));
    c.env_remove("VOLTILE_STORE")
        .env_remove("RUST_LOG")
        .env_remove("VOLTILE_FAULT");
    c
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

fn check(out: Output, what: &str) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{what} failed: {stderr}");
    stderr
}

fn fails(out: Output, what: &str) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{what} should have failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{what} panicked: {stderr}");
    stderr
}

/// Whether ffmpeg and ffprobe are here (else the test is skipped, or fails when required).
fn have_ffmpeg() -> bool {
    let found = ["ffmpeg", "ffprobe"].iter().all(|t| {
        Command::new(t)
            .arg("-version")
            .output()
            .is_ok_and(|o| o.status.success())
    });
    if !found {
        assert!(
            std::env::var_os("VOLTILE_REQUIRE_FFMPEG").is_none(),
            "ffmpeg / ffprobe not found and VOLTILE_REQUIRE_FFMPEG is set"
        );
        eprintln!("skipped: ffmpeg / ffprobe not found (apt-get install ffmpeg)");
    }
    found
}

struct Env {
    _dir: tempfile::TempDir,
    root: PathBuf,
    store: PathBuf,
}

/// A store with `ball`, a 32³ u8 sphere, and a keyframe file of a 90° orbit over 1 s.
fn env() -> Env {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let store = root.join("store");
    let raw = root.join("ball.raw");
    check(
        voltile()
            .args([
                "generate",
                "sphere",
                "--dims",
                "32x32x32",
                "-q",
                "-o",
                s(&raw),
            ])
            .output()
            .unwrap(),
        "generate",
    );
    check(
        voltile()
            .args(["import", s(&raw), "--dims", "32x32x32", "--dtype", "u8"])
            .args(["--name", "ball", "--store", s(&store), "-q"])
            .output()
            .unwrap(),
        "import",
    );
    std::fs::write(root.join("keys.toml"), ORBIT).unwrap();
    Env {
        _dir: dir,
        root,
        store,
    }
}

/// The 10-frame MP4 of [`ORBIT`]: 64×48 at 10 fps.
const TO_MP4: [&str; 7] = [
    "keys.toml",
    "-o",
    "out.mp4",
    "--size",
    "64x48",
    "--fps",
    "10",
];

const ORBIT: &str = "dataset = \"ball\"\n\
[[key]]\ntime = 0\norbit = { azimuth_degrees = 0, elevation_degrees = 20, distance = 2.2 }\n\
[[key]]\ntime = 1\norbit = { azimuth_degrees = 90, elevation_degrees = 20, distance = 2.2 }\n";

impl Env {
    fn movie(&self, args: &[&str]) -> Output {
        self.movie_with(args, |_| {})
    }
    fn movie_with(&self, args: &[&str], f: impl FnOnce(&mut Command)) -> Output {
        let mut c = voltile();
        c.arg("movie")
            .args(args)
            .args(["--store", s(&self.store)])
            .current_dir(&self.root);
        f(&mut c);
        c.output().unwrap()
    }
}

fn pngs(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".png"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// ffprobe's frame count (decoding every frame) and duration of the video stream.
fn ffprobe(mp4: &Path) -> (u64, f64, serde_json::Value) {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args([
            "-show_entries",
            "stream=nb_read_frames,width,height,codec_name,pix_fmt:format=duration",
            "-of",
            "json",
        ])
        .arg(mp4)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "ffprobe: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let stream = v["streams"][0].clone();
    let frames = stream["nb_read_frames"].as_str().unwrap().parse().unwrap();
    let duration = v["format"]["duration"].as_str().unwrap().parse().unwrap();
    (frames, duration, stream)
}

#[test]
fn a_two_keyframe_movie_of_10_frames_is_10_pngs_and_an_mp4_ffprobe_agrees_with() {
    if !have_ffmpeg() {
        return;
    }
    let e = env();
    let stderr = check(e.movie(&TO_MP4), "movie");
    assert!(stderr.contains("rendered 10, kept 0"), "{stderr}");
    let frames = e.root.join("out.frames");
    let names = pngs(&frames);
    let expected: Vec<String> = (0..10).map(|i| format!("frame_{i:05}.png")).collect();
    assert_eq!(names, expected);
    let (w, h, _) = decode(&frames.join("frame_00000.png"));
    assert_eq!((w, h), (64, 48));
    let (n, duration, stream) = ffprobe(&e.root.join("out.mp4"));
    assert_eq!(n, 10, "{stream}");
    assert!((duration - 1.0).abs() < 0.05, "duration {duration}");
    assert_eq!(stream["codec_name"], "h264");
    assert_eq!(stream["pix_fmt"], "yuv420p");
    assert_eq!(
        (stream["width"].as_u64(), stream["height"].as_u64()),
        (Some(64), Some(48))
    );
    // The movie documents itself: the keyframes as given, under what they were rendered with.
    let copy = std::fs::read_to_string(e.root.join("out.mp4.keys.toml")).unwrap();
    assert!(copy.ends_with(ORBIT), "{copy}");
    assert!(copy.contains("size 64x48, 10 fps, 10 frames (1 s), dataset ball (32×32×32 u8)"));
    // ... and the copy is a keyframe file that renders the same frames again.
    check(
        e.movie(&[
            "out.mp4.keys.toml",
            "-o",
            "again/",
            "--size",
            "64x48",
            "--fps",
            "10",
            "-q",
        ]),
        "movie of the saved copy",
    );
    assert_eq!(pngs(&e.root.join("again")), expected);
    for n in &expected {
        assert_eq!(
            std::fs::read(frames.join(n)).unwrap(),
            std::fs::read(e.root.join("again").join(n)).unwrap(),
            "{n}"
        );
    }
    // The midpoint frame (azimuth 45°) is what `voltile render` draws from that orbit.
    check(
        voltile()
            .args([
                "render",
                "ball",
                "--camera",
                "az=45,el=20,dist=2.2",
                "--size",
                "64x48",
            ])
            .args([
                "-o",
                s(&e.root.join("mid.png")),
                "-q",
                "--store",
                s(&e.store),
            ])
            .output()
            .unwrap(),
        "render",
    );
    let (_, _, movie_mid) = decode(&frames.join("frame_00005.png"));
    let (_, _, render_mid) = decode(&e.root.join("mid.png"));
    assert_eq!(movie_mid.len(), render_mid.len());
    let diff: u64 = movie_mid
        .iter()
        .zip(&render_mid)
        .map(|(a, b)| a.abs_diff(*b) as u64)
        .sum();
    let lit = render_mid.iter().filter(|&&v| v > 0).count();
    assert!(
        lit > 100,
        "the sphere is in the frame ({lit} non-zero bytes)"
    );
    assert!(
        (diff as f64) / (movie_mid.len() as f64) < 0.5,
        "mean difference {}",
        diff as f64 / movie_mid.len() as f64
    );
}

#[test]
fn resume_after_a_kill_renders_only_the_missing_frames() {
    if !have_ffmpeg() {
        return;
    }
    let e = env();
    let args = TO_MP4;
    let stderr = fails(
        e.movie_with(&args, |c| {
            c.env("VOLTILE_FAULT", "movie:after-frame-3");
        }),
        "movie killed after frame 3",
    );
    assert!(
        stderr.contains("fault point movie:after-frame-3 reached"),
        "{stderr}"
    );
    let frames = e.root.join("out.frames");
    let before: Vec<String> = (0..4).map(|i| format!("frame_{i:05}.png")).collect();
    assert_eq!(pngs(&frames), before);
    assert!(!e.root.join("out.mp4").exists());
    let stamp = |n: &str| {
        let m = std::fs::metadata(frames.join(n)).unwrap();
        (m.ino(), m.mtime(), m.mtime_nsec())
    };
    let stamps: Vec<_> = before.iter().map(|n| stamp(n)).collect();

    // Without --resume the started movie is not overwritten.
    let stderr = fails(e.movie(&args), "movie again without --resume");
    assert!(stderr.contains("--resume"), "{stderr}");
    // Other settings or other keyframes are not resumed.
    let mut other = args.to_vec();
    other[4] = "64x64";
    other.push("--resume");
    let stderr = fails(e.movie(&other), "resume at another size");
    assert!(
        stderr.contains("out.mp4.keys.toml")
            && stderr.contains("64x48")
            && stderr.contains("64x64"),
        "{stderr}"
    );
    std::fs::write(e.root.join("keys.toml"), ORBIT.replace("90", "80")).unwrap();
    let stderr = fails(
        e.movie(&[&args[..], &["--resume"]].concat()),
        "resume other keys",
    );
    assert!(stderr.contains("not resumed"), "{stderr}");
    std::fs::write(e.root.join("keys.toml"), ORBIT).unwrap();

    let stderr = check(
        e.movie(&[&args[..], &["--resume"]].concat()),
        "movie --resume",
    );
    assert!(stderr.contains("rendered 6, kept 4"), "{stderr}");
    let all: Vec<String> = (0..10).map(|i| format!("frame_{i:05}.png")).collect();
    assert_eq!(pngs(&frames), all);
    let after: Vec<_> = before.iter().map(|n| stamp(n)).collect();
    assert_eq!(
        stamps, after,
        "the frames of the killed run were rendered again"
    );
    let (n, _, _) = ffprobe(&e.root.join("out.mp4"));
    assert_eq!(n, 10);
    // Nothing temporary is left.
    let leftovers: Vec<_> = std::fs::read_dir(&frames)
        .unwrap()
        .chain(std::fs::read_dir(&e.root).unwrap())
        .flatten()
        .map(|d| d.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// An `ffmpeg` that reports 4 frames encoded and then fails as a full disk would.
fn failing_ffmpeg(dir: &Path) -> PathBuf {
    let bin = dir.join("fake-bin");
    std::fs::create_dir_all(&bin).unwrap();
    let script = bin.join("ffmpeg");
    std::fs::write(
        &script,
        "#!/bin/sh\n\
         if [ \"$1\" = -version ]; then echo 'ffmpeg version fake'; exit 0; fi\n\
         head -c 100 >/dev/null\n\
         printf 'frame=4\\nprogress=continue\\n'\n\
         echo 'av_interleaved_write_frame(): No space left on device' >&2\n\
         exit 1\n",
    )
    .unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    bin
}

#[test]
fn ffmpeg_failing_half_way_keeps_the_pngs_and_names_the_frame() {
    if !have_ffmpeg() {
        return;
    }
    let e = env();
    let bin = failing_ffmpeg(&e.root);
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let args = TO_MP4;
    let stderr = fails(
        e.movie_with(&args, |c| {
            c.env("PATH", &path);
        }),
        "movie with a failing ffmpeg",
    );
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(
        stderr.contains("out.frames/frame_000") && stderr.contains("frame "),
        "the frame is named: {stderr}"
    );
    assert!(stderr.contains("kept"), "{stderr}");
    assert_eq!(pngs(&e.root.join("out.frames")).len(), 10);
    let left: Vec<_> = std::fs::read_dir(&e.root)
        .unwrap()
        .flatten()
        .map(|d| d.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("out.mp4") && n != "out.mp4.keys.toml")
        .collect();
    assert!(left.is_empty(), "no MP4, whole or partial: {left:?}");
    // The real ffmpeg then encodes the kept frames without rendering them again.
    let stderr = check(e.movie(&[&args[..], &["--resume"]].concat()), "resume");
    assert!(stderr.contains("rendered 0, kept 10"), "{stderr}");
    assert_eq!(ffprobe(&e.root.join("out.mp4")).0, 10);
}

#[test]
fn bad_movies_fail_naming_the_file_and_the_field_and_write_nothing() {
    let e = env();
    let write = |name: &str, text: &str| std::fs::write(e.root.join(name), text).unwrap();
    write("unknown.toml", &format!("{ORBIT}speed = 3\n"));
    write(
        "times.toml",
        "dataset = \"ball\"\n[[key]]\ntime = 1\n[[key]]\ntime = 0.5\n",
    );
    write("range.toml", "dataset = \"ball\"\n[[key]]\ntime = -2\n");
    write("nodata.toml", &ORBIT.replace("\"ball\"", "\"nothing\""));
    write("step.toml", &format!("{ORBIT}step = 3\n"));
    for (file, named) in [
        ("unknown.toml", "key[1].speed"),
        ("times.toml", "key[1].time"),
        ("range.toml", "key[0].time"),
        ("nodata.toml", "dataset"),
        ("step.toml", "key[1].step"),
    ] {
        let stderr = fails(e.movie(&[file, "-o", "out/", "--size", "64x48"]), file);
        assert!(
            stderr.contains(&format!("{file}: {named}")),
            "{file}: {named} not named in {stderr}"
        );
    }
    // A movie size over the limit, an odd size for an MP4, an output that is neither.
    let stderr = fails(
        e.movie(&["keys.toml", "-o", "out/", "--size", "9000x9000"]),
        "size",
    );
    assert!(stderr.contains("9000x9000 is over the limit"), "{stderr}");
    let stderr = fails(
        e.movie(&["keys.toml", "-o", "o.mp4", "--size", "65x48"]),
        "odd",
    );
    assert!(stderr.contains("even sizes"), "{stderr}");
    let stderr = fails(
        e.movie(&["keys.toml", "-o", "o.avi", "--size", "64x48"]),
        "avi",
    );
    assert!(stderr.contains("o.avi"), "{stderr}");
    // ffmpeg missing: said before any frame is rendered.
    let empty = e.root.join("empty-bin");
    std::fs::create_dir_all(&empty).unwrap();
    let stderr = fails(
        e.movie_with(&["keys.toml", "-o", "o.mp4", "--size", "64x48"], |c| {
            c.env("PATH", &empty);
        }),
        "no ffmpeg",
    );
    assert!(stderr.contains("ffmpeg was not found"), "{stderr}");
    for left in ["out", "o.frames", "o.mp4", "o.mp4.keys.toml"] {
        assert!(!e.root.join(left).exists(), "{left} was written");
    }
}
