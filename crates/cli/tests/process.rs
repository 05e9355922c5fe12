//! End-to-end tests of the processing subcommands against values computed here from the
//! generator's raw bytes.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn voltile(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_voltile"))
        .args(args)
        .env_remove("VOLTILE_STORE")
        .env_remove("RUST_LOG")
        .output()
        .expect("spawn voltile")
}

fn ok(args: &[&str]) -> String {
    let out = voltile(args);
    assert!(
        out.status.success(),
        "voltile {} failed: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let out = voltile(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "voltile {} should fail",
        args.join(" ")
    );
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A store holding `blobs` (48×40×36 u8) and the raw bytes it was imported from.
fn setup() -> (tempfile::TempDir, PathBuf, Vec<u8>) {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("b.raw");
    let store = dir.path().join("store");
    ok(&["generate", "blobs", "--dims", "48x40x36", "-o", s(&raw)]);
    ok(&[
        "import",
        s(&raw),
        "--name",
        "blobs",
        "--store",
        s(&store),
        "-q",
    ]);
    let bytes = std::fs::read(&raw).unwrap();
    (dir, store, bytes)
}

fn at(bytes: &[u8], x: usize, y: usize, z: usize) -> u8 {
    bytes[x + 48 * (y + 40 * z)]
}

#[test]
fn crop_resample_gradient_store_new_datasets() {
    let (dir, store, bytes) = setup();
    ok(&[
        "crop",
        "blobs",
        "--region",
        "4,6,8:36,30,33",
        "--name",
        "roi",
        "--store",
        s(&store),
        "-q",
    ]);
    let out = dir.path().join("roi.raw");
    ok(&["export", "roi", "-o", s(&out), "--store", s(&store), "-q"]);
    let roi = std::fs::read(&out).unwrap();
    assert_eq!(roi.len(), 32 * 24 * 25);
    for (i, &v) in roi.iter().enumerate() {
        let (x, y, z) = (i % 32, (i / 32) % 24, i / (32 * 24));
        assert_eq!(v, at(&bytes, x + 4, y + 6, z + 8));
    }

    ok(&[
        "resample",
        "blobs",
        "--dims",
        "24x20x18",
        "--name",
        "half",
        "--store",
        s(&store),
        "-q",
    ]);
    let info: serde_json::Value =
        serde_json::from_str(&ok(&["info", "half", "--json", "--store", s(&store)])).unwrap();
    assert_eq!(info["dims"]["x"], 24);
    assert_eq!(info["spacing"]["x"], 2.0);
    // A 2× shrink is a box filter: voxel (0,0,0) is the rounded mean of the first 2×2×2 block.
    let out = dir.path().join("half.raw");
    ok(&["export", "half", "-o", s(&out), "--store", s(&store), "-q"]);
    let half = std::fs::read(&out).unwrap();
    let mut sum = 0u32;
    for (x, y, z) in (0..8).map(|i| (i & 1, (i >> 1) & 1, i >> 2)) {
        sum += at(&bytes, x, y, z) as u32;
    }
    assert!(
        (half[0] as f64 - sum as f64 / 8.0).abs() <= 0.5 + 1e-9,
        "{} vs {}",
        half[0],
        sum as f64 / 8.0
    );

    ok(&[
        "gradient",
        "blobs",
        "--name",
        "grad",
        "--store",
        s(&store),
        "-q",
    ]);
    let info: serde_json::Value =
        serde_json::from_str(&ok(&["info", "grad", "--json", "--store", s(&store)])).unwrap();
    assert_eq!(info["voxel_type"], "f32");
    let out = dir.path().join("grad.raw");
    ok(&["export", "grad", "-o", s(&out), "--store", s(&store), "-q"]);
    let g: Vec<f32> = std::fs::read(&out)
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    // Central differences at an interior voxel, computed here.
    let (x, y, z) = (20, 17, 11);
    let d = |a: u8, b: u8| (a as f64 - b as f64) / 2.0;
    let gx = d(at(&bytes, x + 1, y, z), at(&bytes, x - 1, y, z));
    let gy = d(at(&bytes, x, y + 1, z), at(&bytes, x, y - 1, z));
    let gz = d(at(&bytes, x, y, z + 1), at(&bytes, x, y, z - 1));
    let want = (gx * gx + gy * gy + gz * gz).sqrt();
    assert!((g[x + 48 * (y + 40 * z)] as f64 - want).abs() < 1e-4);

    let names: serde_json::Value =
        serde_json::from_str(&ok(&["list", "--json", "--store", s(&store)])).unwrap();
    assert_eq!(names.as_array().unwrap().len(), 4);
}

#[test]
fn stats_and_histograms_match_the_bytes() {
    let (dir, store, bytes) = setup();
    let st: serde_json::Value =
        serde_json::from_str(&ok(&["stats", "blobs", "--json", "--store", s(&store)])).unwrap();
    let n = bytes.len() as f64;
    let mean = bytes.iter().map(|&b| b as f64).sum::<f64>() / n;
    assert_eq!(st["count"], bytes.len());
    assert_eq!(
        st["min"].as_f64().unwrap(),
        *bytes.iter().min().unwrap() as f64
    );
    assert!((st["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
    let mut sorted = bytes.clone();
    sorted.sort_unstable();
    let p50 = st["percentiles"]["p50"].as_f64().unwrap();
    let lo = sorted[(bytes.len() - 1) / 2] as f64;
    let hi = sorted[bytes.len() / 2] as f64;
    assert!(p50 >= lo && p50 <= hi, "p50 {p50} not in [{lo}, {hi}]");

    let h: serde_json::Value = serde_json::from_str(&ok(&[
        "histogram",
        "blobs",
        "--bins",
        "64",
        "--store",
        s(&store),
    ]))
    .unwrap();
    let total: u64 = h["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .sum();
    assert_eq!(total, bytes.len() as u64);

    let png = dir.path().join("h2.png");
    let out = ok(&[
        "histogram",
        "blobs",
        "--2d",
        "--bins",
        "128x64",
        "--log",
        "-o",
        s(&png),
        "--json",
        "--store",
        s(&store),
    ]);
    let h2: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(h2["value_bins"], 128);
    assert_eq!(h2["counts"].as_array().unwrap().len(), 128 * 64);
    let head = std::fs::read(&png).unwrap();
    assert_eq!(&head[..8], b"\x89PNG\r\n\x1a\n");

    // Region statistics, and regions that are not inside the volume.
    let st: serde_json::Value = serde_json::from_str(&ok(&[
        "stats",
        "blobs",
        "--level",
        "0",
        "--region",
        "0,0,0:2,2,2",
        "--json",
        "--store",
        s(&store),
    ]))
    .unwrap();
    assert_eq!(st["count"], 8);
    let msg = fails(&[
        "stats",
        "blobs",
        "--level",
        "0",
        "--region",
        "0,0,0:49,2,2",
        "--store",
        s(&store),
    ]);
    assert!(msg.contains("outside"), "{msg}");
    fails(&["histogram", "blobs", "--bins", "0", "--store", s(&store)]);

    // -o chooses the format from the extension: .json writes the JSON that stdout gets...
    let json_file = dir.path().join("h.json");
    let printed = ok(&["histogram", "blobs", "--bins", "64", "--store", s(&store)]);
    ok(&[
        "histogram",
        "blobs",
        "--bins",
        "64",
        "-o",
        s(&json_file),
        "--store",
        s(&store),
    ]);
    let written = std::fs::read_to_string(&json_file).unwrap();
    assert_eq!(written.trim(), printed.trim());
    // ...and an extension that is neither is refused before any work, naming the file.
    for bad in ["h.txt", "h", "h.jpg"] {
        let path = dir.path().join(bad);
        let msg = fails(&["histogram", "blobs", "-o", s(&path), "--store", s(&store)]);
        assert!(msg.contains(bad) && msg.contains(".json or .png"), "{msg}");
        assert!(!path.exists());
    }
    let msg = fails(&[
        "render",
        "blobs",
        "-o",
        s(&dir.path().join("r.json")),
        "--store",
        s(&store),
    ]);
    assert!(msg.contains("r.json") && msg.contains(".png"), "{msg}");
    // A memory budget that cannot hold the coarsest level is refused, naming what it needs.
    let png = dir.path().join("tiny.png");
    let msg = fails(&[
        "render",
        "blobs",
        "--memory-budget",
        "1000",
        "-o",
        s(&png),
        "--store",
        s(&store),
    ]);
    assert!(
        msg.contains("cannot hold even the coarsest level") && msg.contains("\"blobs\""),
        "{msg}"
    );
    assert!(!png.exists());
    let msg = fails(&[
        "isosurface",
        "blobs",
        "--level",
        "100",
        "--points",
        "-o",
        s(&dir.path().join("p.glb")),
        "--store",
        s(&store),
    ]);
    assert!(msg.contains("p.glb") && msg.contains(".ply"), "{msg}");
}

#[test]
fn isosurface_and_points_files() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let raw = dir.path().join("s.raw");
    ok(&[
        "generate",
        "sphere",
        "--dims",
        "40x40x40",
        "--dtype",
        "f32",
        "-o",
        s(&raw),
    ]);
    ok(&[
        "import",
        s(&raw),
        "--name",
        "sphere",
        "--store",
        s(&store),
        "-q",
    ]);
    for ext in ["glb", "ply", "obj", "stl"] {
        let out = dir.path().join(format!("s.{ext}"));
        ok(&[
            "isosurface",
            "sphere",
            "--level",
            "12",
            "-o",
            s(&out),
            "--store",
            s(&store),
            "-q",
        ]);
        assert!(
            std::fs::metadata(&out).unwrap().len() > 1000,
            "{ext} too small"
        );
    }
    let glb = std::fs::read(dir.path().join("s.glb")).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    let pts = dir.path().join("p.ply");
    ok(&[
        "isosurface",
        "sphere",
        "--level",
        "12",
        "--points",
        "-o",
        s(&pts),
        "--store",
        s(&store),
        "-q",
    ]);
    assert!(std::fs::read(&pts).unwrap().starts_with(b"ply"));
    // A value outside the data range: an empty mesh, said clearly, exit 0.
    let out = voltile(&[
        "isosurface",
        "sphere",
        "--level",
        "1000",
        "-o",
        s(&dir.path().join("e.ply")),
        "--store",
        s(&store),
    ]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("outside the data range"));
    // Absurd resample targets are refused before allocating.
    let msg = fails(&[
        "resample",
        "sphere",
        "--dims",
        "50000x50000x50000",
        "--name",
        "x",
        "--store",
        s(&store),
    ]);
    assert!(msg.contains("limit"), "{msg}");
}

#[test]
fn stats_and_histograms_over_the_memory_limit_stream_level_0() {
    let (_dir, store, bytes) = setup();
    // 48×40×36 u8 is 69 120 bytes: a 10 000-byte limit holds five slices at a time.
    let limit = ["--memory-limit", "10000"];
    let st: serde_json::Value = serde_json::from_str(&ok(&[
        "stats",
        "blobs",
        "--json",
        limit[0],
        limit[1],
        "--store",
        s(&store),
    ]))
    .unwrap();
    assert_eq!(st["level"], 0);
    assert_eq!(st["count"], bytes.len());
    let mut sorted = bytes.clone();
    sorted.sort_unstable();
    for (key, p) in [("p1", 1.0), ("p50", 50.0), ("p99", 99.0)] {
        let pos = p / 100.0 * (bytes.len() - 1) as f64;
        let (lo, hi) = (
            pos.floor() as usize,
            (pos.floor() as usize + 1).min(bytes.len() - 1),
        );
        let want = sorted[lo] as f64 + (pos - lo as f64) * (sorted[hi] as f64 - sorted[lo] as f64);
        assert_eq!(st["percentiles"][key].as_f64().unwrap(), want, "{key}");
    }
    let hist = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "histogram",
            "blobs",
            "--2d",
            "--bins",
            "64x32",
            "--store",
            s(&store),
        ];
        args.extend_from_slice(extra);
        serde_json::from_str(&ok(&args)).unwrap()
    };
    let streamed = hist(&limit);
    let whole = hist(&[]);
    assert_eq!(streamed["level"], 0);
    assert_eq!(streamed["counts"], whole["counts"]);
    assert_eq!(streamed["gradient_range"], whole["gradient_range"]);
    let one_d = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["histogram", "blobs", "--bins", "50", "--store", s(&store)];
        args.extend_from_slice(extra);
        serde_json::from_str(&ok(&args)).unwrap()
    };
    assert_eq!(one_d(&limit)["counts"], one_d(&[])["counts"]);
}

#[test]
fn histogram_1d_picture() {
    let (dir, store, _bytes) = setup();
    for log in [false, true] {
        let png = dir.path().join(format!("h1-{log}.png"));
        let mut args = vec![
            "histogram",
            "blobs",
            "--bins",
            "64",
            "-o",
            s(&png),
            "--store",
            s(&store),
        ];
        if log {
            args.push("--log");
        }
        let out = ok(&args);
        assert!(out.is_empty(), "no JSON without --json: {out}");
        let head = std::fs::read(&png).unwrap();
        assert_eq!(&head[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR: 64 bins × 8 px plus margins.
        let w = u32::from_be_bytes(head[16..20].try_into().unwrap());
        assert_eq!(w, 86 + 512 + 24);
    }
}

#[test]
fn bad_input_is_refused_or_reported() {
    let (dir, store, _bytes) = setup();
    // Absurd and zero resample targets are refused before anything is allocated.
    let msg = fails(&[
        "resample",
        "blobs",
        "--dims",
        "1000000x1000000x1000000",
        "--name",
        "huge",
        "--store",
        s(&store),
    ]);
    assert!(msg.contains("voxels") || msg.contains("limit"), "{msg}");
    let msg = fails(&[
        "resample",
        "blobs",
        "--dims",
        "100000x100000x1000",
        "--name",
        "big",
        "--store",
        s(&store),
    ]);
    assert!(msg.contains("limit"), "{msg}");
    fails(&[
        "resample",
        "blobs",
        "--dims",
        "0x4x4",
        "--name",
        "z",
        "--store",
        s(&store),
    ]);
    // Empty and outside regions.
    for region in ["4,4,4:4,8,8", "0,0,0:49,2,2", "10,10,10:5,20,20"] {
        let msg = fails(&[
            "crop",
            "blobs",
            "--region",
            region,
            "--name",
            "r",
            "--store",
            s(&store),
        ]);
        assert!(!msg.is_empty(), "{region}");
        fails(&[
            "stats",
            "blobs",
            "--level",
            "0",
            "--region",
            region,
            "--store",
            s(&store),
        ]);
    }

    // Float data with NaN / Inf: statistics and histograms say how many were skipped.
    let (nx, ny, nz) = (16usize, 12usize, 10usize);
    let mut vals: Vec<f32> = (0..nx * ny * nz).map(|i| (i % 97) as f32 * 0.5).collect();
    vals[3] = f32::NAN;
    vals[500] = f32::INFINITY;
    vals[1000] = f32::NEG_INFINITY;
    let raw = dir.path().join("f.raw");
    std::fs::write(
        &raw,
        vals.iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>(),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("f.raw.json"),
        format!(
            r#"{{"dims":[{nx},{ny},{nz}],"dtype":"f32","endian":"little","spacing":[1,1,1],"header_bytes":0,"time_steps":1}}"#
        ),
    )
    .unwrap();
    ok(&["import", s(&raw), "--name", "f", "--store", s(&store), "-q"]);
    let st: serde_json::Value =
        serde_json::from_str(&ok(&["stats", "f", "--json", "--store", s(&store)])).unwrap();
    assert_eq!(st["non_finite"], 3);
    assert_eq!(st["count"], nx * ny * nz - 3);
    assert_eq!(st["max"].as_f64().unwrap(), 48.0);
    let text = ok(&["stats", "f", "--store", s(&store)]);
    assert!(text.contains("3 NaN/Inf samples skipped"), "{text}");
    // The same over a memory limit that streams it.
    let st: serde_json::Value = serde_json::from_str(&ok(&[
        "stats",
        "f",
        "--json",
        "--memory-limit",
        "2000",
        "--store",
        s(&store),
    ]))
    .unwrap();
    assert_eq!(st["non_finite"], 3);
    let h: serde_json::Value =
        serde_json::from_str(&ok(&["histogram", "f", "--store", s(&store)])).unwrap();
    assert_eq!(h["non_finite"], 3);
    let h2: serde_json::Value =
        serde_json::from_str(&ok(&["histogram", "f", "--2d", "--store", s(&store)])).unwrap();
    let nf = h2["non_finite"].as_u64().unwrap();
    assert!(
        nf >= 3,
        "NaN/Inf and the voxels whose gradient they spoil: {nf}"
    );
    let total: u64 = h2["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .sum();
    assert_eq!(
        total + h2["outside"].as_u64().unwrap() + nf,
        (nx * ny * nz) as u64
    );
}
