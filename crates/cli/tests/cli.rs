//! End-to-end tests of the `voltile` binary: the commands a user types, on files made here, with
//! exit codes and messages checked. Values are checked against the generator's own bytes (an
//! independent path: the generator never goes through the store).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn voltile() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_voltile"));
    c.env_remove("VOLTILE_STORE").env_remove("RUST_LOG");
    c
}

fn run(args: &[&str]) -> Output {
    voltile().args(args).output().expect("spawn voltile")
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "voltile {} failed:\nstdout: {}\nstderr: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs a command that must fail; returns its stderr.
fn fails(args: &[&str]) -> String {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "voltile {} should have failed; stderr: {stderr}",
        args.join(" ")
    );
    assert!(
        !stderr.contains("panicked"),
        "voltile {} panicked: {stderr}",
        args.join(" ")
    );
    stderr
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

struct Env {
    _dir: tempfile::TempDir,
    root: PathBuf,
    store: PathBuf,
}

fn env() -> Env {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path().to_path_buf();
    let store = root.join("store");
    Env {
        _dir: dir,
        root,
        store,
    }
}

fn list_names(store: &Path) -> Vec<String> {
    let out = ok(&["list", "--json", "--store", s(store)]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("list --json is JSON");
    v.as_array()
        .expect("an array")
        .iter()
        .map(|d| d["name"].as_str().unwrap_or_default().to_string())
        .collect()
}

#[test]
fn generate_import_info_export_round_trip() {
    let e = env();
    let raw = e.root.join("blobs.raw");
    ok(&[
        "generate",
        "blobs",
        "--dims",
        "70x40x33",
        "--dtype",
        "u16",
        "-o",
        s(&raw),
    ]);
    let bytes = std::fs::read(&raw).unwrap();
    assert_eq!(bytes.len(), 70 * 40 * 33 * 2);

    ok(&[
        "import",
        s(&raw),
        "--dims",
        "70x40x33",
        "--dtype",
        "u16",
        "--spacing",
        "1,1,2.5",
        "--name",
        "blobs",
        "--store",
        s(&e.store),
        "-q",
    ]);
    assert_eq!(list_names(&e.store), vec!["blobs"]);

    let info: serde_json::Value =
        serde_json::from_str(&ok(&["info", "blobs", "--json", "--store", s(&e.store)])).unwrap();
    assert_eq!(info["dims"]["x"], 70);
    assert_eq!(info["voxel_type"], "u16");
    assert_eq!(info["spacing"]["z"], 2.5);
    // 70 → 35 on the longest axis: two levels.
    assert_eq!(info["levels"].as_array().unwrap().len(), 2);
    let samples: Vec<u16> = bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    let min = *samples.iter().min().unwrap() as f64;
    let max = *samples.iter().max().unwrap() as f64;
    assert_eq!(info["stats"]["min"].as_f64().unwrap(), min);
    assert_eq!(info["stats"]["max"].as_f64().unwrap(), max);
    // The source names the file once (it read "f.raw (f.raw (raw …))").
    let source = info["source"].as_str().unwrap();
    let file = a_raw_path_in(source);
    assert_eq!(source.matches(file).count(), 1, "{source}");

    let text = ok(&["info", "blobs", "--store", s(&e.store)]);
    for key in [
        "dims",
        "spacing",
        "dtype",
        "time steps",
        "levels",
        "chunking",
        "min / max",
        "mean / std",
        "size on disk",
        "source",
        "created",
    ] {
        assert!(text.contains(key), "info lacks {key}:\n{text}");
    }

    // Full export at level 0 gives back the generator's bytes exactly.
    let back = e.root.join("back.raw");
    ok(&[
        "export",
        "blobs",
        "-o",
        s(&back),
        "--store",
        s(&e.store),
        "-q",
    ]);
    assert_eq!(std::fs::read(&back).unwrap(), bytes);

    // A region of level 1 as NRRD: the header states the region's size.
    let part = e.root.join("part.nrrd");
    ok(&[
        "export",
        "blobs",
        "--level",
        "1",
        "--region",
        "0,0,0:20,10,5",
        "-o",
        s(&part),
        "--store",
        s(&e.store),
        "-q",
    ]);
    let nrrd = std::fs::read(&part).unwrap();
    let head = String::from_utf8_lossy(&nrrd[..nrrd.len().min(400)]).into_owned();
    assert!(head.starts_with("NRRD"), "{head}");
    assert!(head.contains("sizes: 20 10 5"), "{head}");

    ok(&["remove", "blobs", "--store", s(&e.store)]);
    assert!(list_names(&e.store).is_empty());
    let msg = fails(&["info", "blobs", "--store", s(&e.store)]);
    assert!(msg.contains("blobs"), "{msg}");
}

#[test]
fn store_defaults_to_voltile_store_env() {
    let e = env();
    let raw = e.root.join("s.raw");
    ok(&["generate", "sphere", "--dims", "16x16x16", "-o", s(&raw)]);
    let out = voltile()
        .args([
            "import",
            s(&raw),
            "--dims",
            "16x16x16",
            "--dtype",
            "u8",
            "--name",
            "s",
            "-q",
        ])
        .env("VOLTILE_STORE", &e.store)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(list_names(&e.store), vec!["s"]);
}

#[test]
fn time_series_from_a_glob() {
    let e = env();
    let dir = e.root.join("steps");
    std::fs::create_dir_all(&dir).unwrap();
    // Three static volumes with different seeds stand in for time steps; step_10 sorts last.
    for (i, name) in [(0, "step_1.raw"), (1, "step_2.raw"), (2, "step_10.raw")] {
        let seed = (i + 1).to_string();
        ok(&[
            "generate",
            "blobs",
            "--dims",
            "16x16x8",
            "--dtype",
            "f32",
            "--seed",
            &seed,
            "-o",
            s(&dir.join(name)),
        ]);
    }
    let pattern = format!("{}/step_*.raw", dir.display());
    ok(&[
        "import",
        &pattern,
        "--dims",
        "16x16x8",
        "--dtype",
        "f32",
        "--time-step",
        "10s",
        "--name",
        "series",
        "--store",
        s(&e.store),
        "-q",
    ]);
    let info: serde_json::Value =
        serde_json::from_str(&ok(&["info", "series", "--json", "--store", s(&e.store)])).unwrap();
    assert_eq!(info["time_steps"], 3);
    assert_eq!(info["time_step_seconds"], 10.0);
    // Time step 2 is step_10.raw (natural order).
    let out = e.root.join("t2.raw");
    ok(&[
        "export",
        "series",
        "--time",
        "2",
        "-o",
        s(&out),
        "--store",
        s(&e.store),
        "-q",
    ]);
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(dir.join("step_10.raw")).unwrap()
    );
    fails(&[
        "export",
        "series",
        "--time",
        "3",
        "-o",
        s(&out),
        "--store",
        s(&e.store),
    ]);
}

#[test]
fn bad_names_are_refused() {
    let e = env();
    let raw = e.root.join("v.raw");
    ok(&["generate", "sphere", "--dims", "8x8x8", "-o", s(&raw)]);
    for name in ["../evil", "a/b", ".hidden", ""] {
        let msg = fails(&[
            "import",
            s(&raw),
            "--dims",
            "8x8x8",
            "--dtype",
            "u8",
            "--name",
            name,
            "--store",
            s(&e.store),
        ]);
        assert!(msg.contains("name"), "{name:?}: {msg}");
    }
    assert!(list_names(&e.store).is_empty());
    assert!(!e.root.join("evil").exists());
}

#[test]
fn truncated_and_mis_sized_raw_files_are_refused() {
    let e = env();
    let raw = e.root.join("t.raw");
    std::fs::write(&raw, vec![7u8; 16 * 16 * 16 - 16]).unwrap();
    let msg = fails(&[
        "import",
        s(&raw),
        "--dims",
        "16x16x16",
        "--dtype",
        "u8",
        "--name",
        "t",
        "--store",
        s(&e.store),
    ]);
    assert!(
        msg.contains("t.raw") && msg.contains("4080") && msg.contains("4096"),
        "{msg}"
    );
    let msg = fails(&[
        "import",
        s(&raw),
        "--dims",
        "16x16x15",
        "--dtype",
        "u16",
        "--name",
        "t",
        "--store",
        s(&e.store),
    ]);
    assert!(msg.contains("t.raw"), "{msg}");
    let msg = fails(&["import", s(&raw), "--name", "t", "--store", s(&e.store)]);
    assert!(msg.contains("dims") || msg.contains("--dims"), "{msg}");
    assert!(list_names(&e.store).is_empty());
}

#[test]
fn corrupt_gzip_is_refused_and_leaves_nothing() {
    let e = env();
    let gz = e.root.join("c.raw.gz");
    let good = e.root.join("g.raw.gz");
    ok(&["generate", "blobs", "--dims", "32x32x32", "-o", s(&good)]);
    let mut bytes = std::fs::read(&good).unwrap();
    let n = bytes.len();
    for b in &mut bytes[n / 3..n / 2] {
        *b ^= 0x5a;
    }
    std::fs::write(&gz, &bytes).unwrap();
    let msg = fails(&[
        "import",
        s(&gz),
        "--dims",
        "32x32x32",
        "--dtype",
        "u8",
        "--name",
        "c",
        "--store",
        s(&e.store),
    ]);
    assert!(msg.contains("c.raw.gz"), "{msg}");
    assert!(list_names(&e.store).is_empty());
    let leftovers: Vec<_> = std::fs::read_dir(&e.store).unwrap().collect();
    assert!(leftovers.is_empty(), "store has leftovers: {leftovers:?}");
}

#[test]
fn full_disk_during_import_leaves_nothing() {
    let e = env();
    let raw = e.root.join("big.raw");
    ok(&[
        "generate",
        "seismic",
        "--dims",
        "128x128x128",
        "--dtype",
        "f32",
        "-o",
        s(&raw),
    ]);
    std::fs::create_dir_all(&e.store).unwrap();
    // A file-size limit makes writes fail with EFBIG, as a full disk fails with ENOSPC; ignoring
    // SIGXFSZ turns the signal into an ordinary write error.
    let script = format!(
        "trap '' XFSZ; ulimit -f 64; exec {} import {} --dims 128x128x128 --dtype f32 --compression none --name big --store {}",
        env!("CARGO_BIN_EXE_voltile"),
        s(&raw),
        s(&e.store)
    );
    let out = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "import under a 64 KiB file limit succeeded: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("big"), "{stderr}");
    assert!(list_names(&e.store).is_empty());
    let leftovers: Vec<_> = std::fs::read_dir(&e.store).unwrap().collect();
    assert!(leftovers.is_empty(), "store has leftovers: {leftovers:?}");
}

#[test]
fn killed_import_leaves_no_dataset() {
    let e = env();
    let raw = e.root.join("k.raw");
    ok(&[
        "generate",
        "blobs",
        "--dims",
        "256x256x256",
        "--dtype",
        "f32",
        "-o",
        s(&raw),
    ]);
    std::fs::create_dir_all(&e.store).unwrap();
    let mut child = voltile()
        .args([
            "import",
            s(&raw),
            "--dims",
            "256x256x256",
            "--dtype",
            "f32",
            "--compression",
            "gzip:9",
            "--name",
            "k",
            "--store",
            s(&e.store),
            "-q",
        ])
        .spawn()
        .unwrap();
    // Wait until the import has started writing, then kill it.
    let started = std::time::Instant::now();
    while std::fs::read_dir(&e.store).unwrap().next().is_none() && started.elapsed().as_secs() < 30
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(std::time::Duration::from_millis(100));
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(
        !status.success(),
        "the import finished before it could be killed"
    );
    assert!(list_names(&e.store).is_empty());
    // Opening the store again removed the dead import's temporary directory.
    let leftovers: Vec<_> = std::fs::read_dir(&e.store).unwrap().collect();
    assert!(leftovers.is_empty(), "store has leftovers: {leftovers:?}");
    // And the name is free for a real import.
    ok(&[
        "import",
        s(&raw),
        "--dims",
        "256x256x256",
        "--dtype",
        "f32",
        "--name",
        "k",
        "--store",
        s(&e.store),
        "-q",
    ]);
    assert_eq!(list_names(&e.store), vec!["k"]);
}

#[test]
fn importing_over_an_existing_name_needs_overwrite() {
    let e = env();
    let raw = e.root.join("o.raw");
    ok(&["generate", "sphere", "--dims", "8x8x8", "-o", s(&raw)]);
    let args = [
        "import",
        s(&raw),
        "--dims",
        "8x8x8",
        "--dtype",
        "u8",
        "--name",
        "o",
        "--store",
        s(&e.store),
        "-q",
    ];
    ok(&args);
    let msg = fails(&args);
    assert!(msg.contains("o") && msg.contains("exists"), "{msg}");
    let mut with = args.to_vec();
    with.push("--overwrite");
    ok(&with);
    assert_eq!(list_names(&e.store), vec!["o"]);
}

#[test]
fn bad_arguments_are_usage_errors() {
    let out = run(&["generate", "blobs", "--dims", "0x1x1", "-o", "/dev/null"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--dims"));
    let out = run(&["generate", "nonsense", "-o", "/tmp/never.raw"]);
    assert!(!out.status.success());
    let e = env();
    let msg = fails(&[
        "export",
        "nothing",
        "-o",
        s(&e.root.join("x.raw")),
        "--store",
        s(&e.store),
    ]);
    assert!(msg.contains("nothing"), "{msg}");
}

#[test]
fn malformed_header_files_are_refused_with_their_names() {
    let e = env();
    std::fs::create_dir_all(&e.root).unwrap();
    // RLE whose packets expand past the declared 8×8×8 bytes (a decompression bomb).
    let mut rle = b"VOLTRLE\0".to_vec();
    rle.extend_from_slice(&1u32.to_le_bytes());
    rle.extend_from_slice(&512u64.to_le_bytes());
    for _ in 0..1000 {
        rle.extend_from_slice(&[0x81u8, 0xAB]); // repeat 0xAB 128 times
    }
    let bomb = e.root.join("bomb.rle");
    std::fs::write(&bomb, &rle).unwrap();
    // NRRD with an unknown type; NIfTI with a wrong magic; SEG-Y not a whole number of traces.
    let nrrd = e.root.join("bad.nrrd");
    std::fs::write(
        &nrrd,
        b"NRRD0004\ntype: quaternion\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n12345678",
    )
    .unwrap();
    let mut nii = vec![0u8; 352 + 8];
    nii[..4].copy_from_slice(&348i32.to_le_bytes());
    nii[344..348].copy_from_slice(b"xx1\0");
    let nifti = e.root.join("bad.nii");
    std::fs::write(&nifti, &nii).unwrap();
    let mut sgy = vec![0x40u8; 3200];
    let mut bin = vec![0u8; 400];
    bin[16..18].copy_from_slice(&4000u16.to_be_bytes()); // sample interval
    bin[20..22].copy_from_slice(&10u16.to_be_bytes()); // samples per trace
    bin[24..26].copy_from_slice(&5u16.to_be_bytes()); // IEEE floats
    sgy.extend_from_slice(&bin);
    sgy.extend_from_slice(&vec![0u8; 240 + 40 + 17]);
    let segy = e.root.join("bad.sgy");
    std::fs::write(&segy, &sgy).unwrap();
    for (file, extra) in [
        (&bomb, vec!["--dims", "8x8x8", "--dtype", "u8"]),
        (&nrrd, vec![]),
        (&nifti, vec![]),
        (&segy, vec![]),
    ] {
        let mut args = vec!["import", s(file), "--name", "bad", "--store", s(&e.store)];
        args.extend(extra);
        let msg = fails(&args);
        let name = file.file_name().unwrap().to_str().unwrap();
        assert!(msg.contains(name), "{name}: {msg}");
    }
    assert!(list_names(&e.store).is_empty());
}

/// The first word of a dataset's source text: the input path.
fn a_raw_path_in(source: &str) -> &str {
    source.split_whitespace().next().unwrap_or_default()
}

#[path = "../../store/tests/s3_server/mod.rs"]
mod s3_server;

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Runs `voltile` with the AWS variables a user sets for the test's S3 server.
fn with_s3(server: &s3_server::Server, secret: &str, args: &[&str]) -> Output {
    server
        .with_env(&mut voltile(), secret)
        .args(args)
        .output()
        .expect("spawn voltile")
}

#[test]
fn import_export_and_render_through_s3() {
    let Some(server) = s3_server::Server::start() else {
        return;
    };
    let e = env();
    let raw = e.root.join("blobs.raw");
    ok(&[
        "generate",
        "blobs",
        "--dims",
        "48x40x36",
        "--dtype",
        "u8",
        "-o",
        s(&raw),
    ]);
    let url = format!("s3://{}/lab/scans", s3_server::BUCKET);
    let import = |store: &str| -> Vec<String> {
        let dims = [
            "--dims", "48x40x36", "--dtype", "u8", "--name", "blobs", "-q",
        ];
        [&["import", s(&raw), "--store", store][..], &dims[..]]
            .concat()
            .into_iter()
            .map(String::from)
            .collect()
    };
    let succeeded = |out: Output| {
        assert!(
            out.status.success(),
            "stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    succeeded(with_s3(&server, s3_server::SECRET, &strs(&import(&url))));
    ok(&strs(&import(s(&e.store))));
    assert!(
        server
            .object("lab/scans/blobs.ome.zarr/zarr.json")
            .is_file()
    );

    let listed = succeeded(with_s3(
        &server,
        s3_server::SECRET,
        &["list", "--json", "--store", &url],
    ));
    let v: serde_json::Value = serde_json::from_str(&listed).unwrap();
    assert_eq!(v[0]["name"], "blobs");

    // Exported back from S3: the generator's own bytes.
    let back = e.root.join("back.raw");
    succeeded(with_s3(
        &server,
        s3_server::SECRET,
        &["export", "blobs", "-o", s(&back), "--store", &url, "-q"],
    ));
    assert_eq!(std::fs::read(&back).unwrap(), std::fs::read(&raw).unwrap());

    // A frame rendered from S3 is the frame rendered from the directory store.
    let (a, b) = (e.root.join("s3.png"), e.root.join("dir.png"));
    let render = ["render", "blobs", "--size", "160x120", "-o"];
    succeeded(with_s3(
        &server,
        s3_server::SECRET,
        &[&render[..], &[s(&a), "--store", &url]].concat(),
    ));
    ok(&[&render[..], &[s(&b), "--store", s(&e.store)]].concat());
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());

    // Refused credentials: a message that says so and names the store, no panic.
    let out = with_s3(&server, "wrong", &["list", "--store", &url]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("credentials were refused") && stderr.contains(&url),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    // `--state-dir` is for a store that is not a directory (a directory keeps scenes itself).
    let msg = fails(&["serve", "--store", s(&e.store), "--state-dir", s(&e.root)]);
    assert!(
        msg.contains("--state-dir is for a store that is not a directory"),
        "{msg}"
    );
}

#[test]
fn generate_streams_straight_into_the_store() {
    let e = env();
    let raw = e.root.join("ref.raw");
    let gen_args = [
        "generate",
        "marschner-lobb",
        "--dims",
        "41x30x22",
        "--dtype",
        "u16",
    ];
    ok(&[&gen_args[..], &["-o", s(&raw)]].concat());
    ok(&[
        &gen_args[..],
        &["--name", "ml", "--store", s(&e.store), "-q"],
    ]
    .concat());
    assert_eq!(list_names(&e.store), vec!["ml"]);
    // The same voxels as the file the generator writes.
    let back = e.root.join("back.raw");
    ok(&["export", "ml", "-o", s(&back), "--store", s(&e.store), "-q"]);
    assert_eq!(std::fs::read(&back).unwrap(), std::fs::read(&raw).unwrap());
    // A second time needs --overwrite; neither -o nor --name, or both, is a usage error.
    let msg = fails(&[&gen_args[..], &["--name", "ml", "--store", s(&e.store)]].concat());
    assert!(msg.contains("\"ml\"") && msg.contains("overwrite"), "{msg}");
    ok(&[
        &gen_args[..],
        &["--name", "ml", "--overwrite", "--store", s(&e.store), "-q"],
    ]
    .concat());
    assert!(fails(&gen_args).contains("--output"));
    let both = [&gen_args[..], &["--name", "x", "-o", s(&raw)]].concat();
    assert!(fails(&both).contains("cannot be used with"));
}
