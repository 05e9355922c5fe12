//! Crash safety of dataset publication: the real `voltile` binary (built with the store's
//! `fault-points` feature, see this crate's dev-dependencies) is killed at every step of
//! publication — `import` of a new name, `import --overwrite`, and a `voltile serve` job with
//! `"overwrite": true` — by `VOLTILE_FAULT=<point>`, which makes it `abort()` there (no
//! destructor runs, as with `kill -9`). After each kill, two fresh `voltile list` runs must show
//! exactly the old or the new dataset, never neither; its level 0 exported must equal the bytes
//! of the old or the new source file (the independent truth: the generator's own output); and no
//! hidden debris may stay in the store. Each publication path is run with the atomic exchange
//! (`RENAME_EXCHANGE`) and with the fallback the store takes where a filesystem refuses it
//! (forced by the `no-exchange` switch).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Which copy a kill at a point must leave.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Want {
    Old,
    New,
}

/// Publication steps of an import whose name is new.
const NEW_NAME: &[(&str, Want)] = &[
    ("publish:before", Want::Old),
    ("publish:after-rename", Want::New),
    ("publish:after-sync", Want::New),
    ("publish:after-cleanup", Want::New),
];
/// Steps of an overwrite by atomic exchange.
const EXCHANGE: &[(&str, Want)] = &[
    ("publish:before", Want::Old),
    ("publish:after-exchange", Want::New),
    ("publish:after-sync", Want::New),
    ("publish:after-cleanup", Want::New),
];
/// Steps of an overwrite where the exchange is refused: the old copy is parked first.
const FALLBACK: &[(&str, Want)] = &[
    ("publish:before", Want::Old),
    ("publish:after-park", Want::Old),
    ("publish:after-rename", Want::New),
    ("publish:after-sync", Want::New),
    ("publish:after-cleanup", Want::New),
];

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

fn check(out: &Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what} failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn ok(args: &[&str]) -> String {
    let out = voltile().args(args).output().expect("spawn voltile");
    check(&out, &format!("voltile {}", args.join(" ")))
}

/// A generated u8 raw file and its bytes.
struct Source {
    path: PathBuf,
    dims: [usize; 3],
    bytes: Vec<u8>,
}

fn generate(dir: &Path, kind: &str, dims: [usize; 3]) -> Source {
    let path = dir.join(format!("{kind}.raw"));
    let d = format!("{}x{}x{}", dims[0], dims[1], dims[2]);
    ok(&["generate", kind, "--dims", &d, "-o", s(&path)]);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes.len(), dims.iter().product::<usize>());
    Source { path, dims, bytes }
}

fn import_args<'a>(src: &'a Source, dims: &'a str, name: &'a str, store: &'a Path) -> Vec<&'a str> {
    vec![
        "import",
        s(&src.path),
        "--dims",
        dims,
        "--dtype",
        "u8",
        "--name",
        name,
        "--store",
        s(store),
        "--chunk",
        "8",
        "-q",
    ]
}

fn dims_arg(d: [usize; 3]) -> String {
    format!("{}x{}x{}", d[0], d[1], d[2])
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), &dst).unwrap();
        }
    }
}

/// Asserts the process died at `point` (so the point exists and was reached).
fn assert_killed_at(out: &Output, point: &str, what: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.signal(),
        Some(6),
        "{what}: expected to abort at {point}, got {:?}; stderr: {stderr}",
        out.status
    );
    assert!(
        stderr.contains(&format!("fault point {point} reached")),
        "{what}: died elsewhere than {point}: {stderr}"
    );
}

/// After a kill: two fresh `list` runs agree, `name` is there exactly when `want` has a dataset,
/// its level 0 equals the wanted bytes, and nothing hidden is left in the store.
fn check_store(
    store: &Path,
    name: &str,
    others: &[&str],
    want: Option<&[u8]>,
    tmp: &Path,
    what: &str,
) {
    for pass in 0..2 {
        let out = ok(&["list", "--json", "--store", s(store)]);
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        let mut names: Vec<&str> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d["name"].as_str().unwrap())
            .collect();
        names.sort();
        let mut expect: Vec<&str> = others.to_vec();
        if want.is_some() {
            expect.push(name);
        }
        expect.sort();
        assert_eq!(names, expect, "{what}: list pass {pass}");
    }
    if let Some(bytes) = want {
        let out = tmp.join(format!("export-{}.raw", std::process::id()));
        ok(&["export", name, "--store", s(store), "-o", s(&out)]);
        let got = std::fs::read(&out).unwrap();
        assert!(
            got == bytes,
            "{what}: the dataset's data is neither the old nor the new ({} bytes, want {})",
            got.len(),
            bytes.len()
        );
        let _ = std::fs::remove_file(&out);
        let _ = std::fs::remove_file(out.with_extension("raw.json"));
    }
    let debris: Vec<String> = std::fs::read_dir(store)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(debris.is_empty(), "{what}: left in the store: {debris:?}");
}

#[test]
fn import_killed_at_every_publication_step_keeps_old_or_new() {
    let dir = tempfile::tempdir().unwrap();
    let old = generate(dir.path(), "sphere", [20, 16, 12]);
    let new = generate(dir.path(), "blobs", [14, 18, 10]);
    let (od, nd) = (dims_arg(old.dims), dims_arg(new.dims));
    // A store holding the old dataset, copied afresh for each overwrite kill.
    let seed = dir.path().join("seed");
    ok(&import_args(&old, &od, "v", &seed));
    let mut runs = 0;

    for (point, want) in NEW_NAME {
        let store = dir.path().join(format!("new-{runs}"));
        runs += 1;
        std::fs::create_dir_all(&store).unwrap();
        let what = format!("import of a new name killed at {point}");
        let out = voltile()
            .args(import_args(&new, &nd, "v", &store))
            .env("VOLTILE_FAULT", point)
            .output()
            .unwrap();
        assert_killed_at(&out, point, &what);
        let bytes = (*want == Want::New).then_some(&new.bytes[..]);
        check_store(&store, "v", &[], bytes, dir.path(), &what);
    }

    for (mode, points) in [("exchange", EXCHANGE), ("no-exchange", FALLBACK)] {
        for (point, want) in points {
            let store = dir.path().join(format!("over-{runs}"));
            runs += 1;
            copy_dir(&seed, &store);
            let what = format!("import --overwrite ({mode}) killed at {point}");
            let mut args = import_args(&new, &nd, "v", &store);
            args.push("--overwrite");
            let fault = if mode == "exchange" {
                point.to_string()
            } else {
                format!("no-exchange,{point}")
            };
            let out = voltile()
                .args(&args)
                .env("VOLTILE_FAULT", fault)
                .output()
                .unwrap();
            assert_killed_at(&out, point, &what);
            let bytes = match want {
                Want::Old => &old.bytes,
                Want::New => &new.bytes,
            };
            check_store(&store, "v", &[], Some(bytes), dir.path(), &what);
            // The store still works: a later overwrite succeeds and is read back.
            ok(&args);
            check_store(&store, "v", &[], Some(&new.bytes), dir.path(), &what);
        }
    }
}

/// Crop of a z,y,x u8 volume (half-open region, x fastest).
fn crop(src: &Source, min: [usize; 3], max: [usize; 3]) -> Vec<u8> {
    let [nx, ny, _] = src.dims;
    let mut out = Vec::new();
    for z in min[2]..max[2] {
        for y in min[1]..max[1] {
            let row = (z * ny + y) * nx;
            out.extend_from_slice(&src.bytes[row + min[0]..row + max[0]]);
        }
    }
    out
}

/// Starts `voltile serve` on a free loopback port; returns the child and its base URL's address.
fn serve(
    store: &Path,
    fault: &str,
) -> (std::process::Child, String, std::thread::JoinHandle<String>) {
    let mut child = voltile()
        .args([
            "serve",
            "--store",
            s(store),
            "--no-demo",
            "--bind",
            "127.0.0.1:0",
        ])
        .env("VOLTILE_FAULT", fault)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn voltile serve");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let Some(line) = lines.next() else {
            let _ = child.kill();
            let mut err = String::new();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut err)
                .unwrap();
            panic!("voltile serve exited before printing its address: {err}");
        };
        let line = line.unwrap();
        if let Some(url) = line.strip_prefix("Open http://") {
            break url.split('/').next().unwrap().to_string();
        }
    };
    // Keep draining stdout; collect stderr for the fault message.
    std::thread::spawn(move || for _ in lines {});
    let mut stderr = child.stderr.take().unwrap();
    let err = std::thread::spawn(move || {
        let mut e = String::new();
        let _ = stderr.read_to_string(&mut e);
        e
    });
    (child, addr, err)
}

/// One HTTP/1.1 request with a JSON body; returns the status code and the body.
fn post_json(addr: &str, path: &str, body: &str) -> (u16, String) {
    let mut c = std::net::TcpStream::connect(addr).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    write!(
        c,
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut resp = String::new();
    let _ = c.read_to_string(&mut resp);
    let code = resp
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = resp.split("\r\n\r\n").nth(1).unwrap_or("").to_string();
    (code, body)
}

#[test]
fn server_job_killed_at_every_publication_step_keeps_old_or_new() {
    let dir = tempfile::tempdir().unwrap();
    let src = generate(dir.path(), "blobs", [24, 20, 16]);
    let old = generate(dir.path(), "sphere", [12, 10, 8]);
    let seed = dir.path().join("seed");
    ok(&import_args(&src, &dims_arg(src.dims), "src", &seed));
    ok(&import_args(&old, &dims_arg(old.dims), "out", &seed));
    let (min, max) = ([2, 3, 1], [20, 17, 13]);
    let new = crop(&src, min, max);
    let job = format!(
        r#"{{"op": "crop", "source": "src", "output": "out", "region": "{},{},{}:{},{},{}", "overwrite": true}}"#,
        min[0], min[1], min[2], max[0], max[1], max[2]
    );
    let mut runs = 0;
    for (mode, points) in [("exchange", EXCHANGE), ("no-exchange", FALLBACK)] {
        for (point, want) in points {
            let store = dir.path().join(format!("job-{runs}"));
            runs += 1;
            copy_dir(&seed, &store);
            let what = format!("server job ({mode}) killed at {point}");
            let fault = if mode == "exchange" {
                point.to_string()
            } else {
                format!("no-exchange,{point}")
            };
            let (mut child, addr, stderr) = serve(&store, &fault);
            let (code, body) = post_json(&addr, "/api/jobs", &job);
            assert_eq!(code, 202, "{what}: POST /api/jobs answered {body}");
            // The job runs in the background; the server must die at the point.
            let t0 = Instant::now();
            let status = loop {
                if let Some(st) = child.try_wait().unwrap() {
                    break st;
                }
                if t0.elapsed() > Duration::from_secs(60) {
                    let _ = child.kill();
                    let _ = child.wait();
                    panic!("{what}: the server did not die at the fault point within 60 s");
                }
                std::thread::sleep(Duration::from_millis(10));
            };
            let out = Output {
                status,
                stdout: Vec::new(),
                stderr: stderr.join().unwrap().into_bytes(),
            };
            assert_killed_at(&out, point, &what);
            let bytes = match want {
                Want::Old => &old.bytes,
                Want::New => &new,
            };
            check_store(&store, "out", &["src"], Some(bytes), dir.path(), &what);
        }
    }
}
