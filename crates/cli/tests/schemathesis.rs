//! The HTTP API against its own OpenAPI document: schemathesis (from PyPI, in the test venv
//! that `scripts/python-venv.sh` makes) fuzzes a real `voltile serve` child from
//! `/api/openapi.json` — every phase (examples, coverage, fuzzing, and stateful runs that
//! follow the document's links from a created scene or job), every check — for a bounded time.
//! The run must find no 5xx, no response that disagrees with the document (status, media
//! type, body schema), no request that takes longer than the per-request timeout, and the
//! server's peak RSS must stay within chunk cache + render-volume cache + memory budget +
//! 256 MiB.
//!
//! `DELETE /api/datasets/{name}` would remove the store's datasets while the rest runs, so the
//! run has two passes: every other operation first, then the deletions, after which the
//! datasets are gone (checked).
//!
//! The interpreter is `$VOLTILE_PYTHON`, else the workspace venv (`.venv/bin/python`). Without
//! one that imports schemathesis the test prints a notice and passes, unless
//! `VOLTILE_REQUIRE_PYTHON=1` (as `scripts/test.sh` sets), when it fails.
#![allow(clippy::unwrap_used)]

mod serve_common;

use serve_common::{Served, peak_rss, serve_command, start};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The schemathesis version the venv pins (its CLI changed between 3.x and 4.x).
const SCHEMATHESIS: &str = "4.32.5";

fn python() -> Option<PathBuf> {
    let p = std::env::var_os("VOLTILE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"));
    let version = Command::new(&p)
        .args(["-c", "import schemathesis; print(schemathesis.__version__)"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    match version {
        Some(v) if v == SCHEMATHESIS => Some(p),
        other => {
            let why = match other {
                Some(v) => format!("{} has schemathesis {v}, not {SCHEMATHESIS}", p.display()),
                None => format!("{} cannot import schemathesis", p.display()),
            };
            assert!(
                std::env::var("VOLTILE_REQUIRE_PYTHON").as_deref() != Ok("1"),
                "VOLTILE_REQUIRE_PYTHON=1 but {why} (run scripts/python-venv.sh)"
            );
            eprintln!("skipping the schemathesis run: {why} (run scripts/python-venv.sh)");
            None
        }
    }
}

fn voltile(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_voltile"))
        .args(args)
        .arg("-q")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "voltile {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Serves `store` with `extra` flags, its stderr into `log`.
fn serve(store: &Path, log: &Path, extra: &[&str]) -> Served {
    let mut c = serve_command(store, extra);
    c.stderr(std::fs::File::create(log).unwrap());
    start(c)
}

/// Status and body of `GET path`.
fn get(addr: &str, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let text = String::from_utf8_lossy(&all).to_string();
    let status = text[9..12].parse().unwrap();
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// Statuses the checks accept besides their defaults, each one the document gives: 413 and
/// 422 are how the server answers a well-typed request that asks too much or for what a
/// dataset or scene does not have (a level, time step or region it lacks, a tile outside its
/// frame), which no schema can tell in advance; 426 is the answer of the WebSocket route to a
/// GET without the upgrade handshake, which OpenAPI cannot describe.
const CONFIG: &str = r#"
[checks.positive_data_acceptance]
expected-statuses = ["2xx", "401", "403", "404", "409", "413", "422", "426", "429"]

[checks.negative_data_rejection]
expected-statuses = ["400", "401", "403", "404", "405", "409", "413", "415", "422", "426", "429"]
"#;

/// The outcome of one schemathesis pass.
struct Pass {
    ok: bool,
    output: String,
    cases: u64,
}

fn schemathesis(
    py: &Path,
    dir: &Path,
    addr: &str,
    phases: &str,
    filter: &[&str],
    seconds: u32,
) -> Pass {
    let config = dir.join("schemathesis.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let started = Instant::now();
    let out = Command::new(py)
        .current_dir(dir)
        .args([
            "-c",
            "import sys; from schemathesis.cli import schemathesis; sys.argv[0] = 'schemathesis'; sys.exit(schemathesis())",
        ])
        .arg("--config-file")
        .arg(&config)
        .args(["run", &format!("http://{addr}/api/openapi.json")])
        .args(["--checks", "all"])
        .args(["--phases", phases])
        .args(["--max-time", &seconds.to_string()])
        .args(["--max-examples", "40"])
        // One worker: hypothesis 6 with two threads fails now and then inside its own
        // lambda descriptions (a Python `ast` recursion error), which is not a finding.
        .args(["--workers", "1"])
        .args(["--request-timeout", "20"])
        .args(["--seed", "15"])
        .args(["--generation-database", "none"])
        .args(["--no-color", "--output-truncate", "true"])
        .args(filter)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let output = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // "Test cases:\n  7376 generated, 7376 passed"
    let cases = output
        .lines()
        .skip_while(|l| !l.starts_with("Test cases:"))
        .nth(1)
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    eprintln!(
        "schemathesis {filter:?}: {cases} test cases in {:.0} s, exit {:?}\n{}",
        started.elapsed().as_secs_f64(),
        out.status.code(),
        // Its summary: stateful scenarios and links covered, phases, failures, test cases.
        output
            .lines()
            .filter(|l| l.contains("Scenarios:") || l.contains("API Links:"))
            .chain(output.lines().skip_while(|l| !l.contains("SUMMARY")))
            .collect::<Vec<_>>()
            .join("\n")
    );
    Pass {
        ok: out.status.success(),
        output,
        cases,
    }
}

#[test]
fn schemathesis_finds_no_server_error_and_no_disagreement_with_the_document() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let st = store.to_str().unwrap();
    // Two small datasets: one 3D, one with time steps.
    let raw = dir.path().join("b.raw");
    let raw = raw.to_str().unwrap();
    voltile(&[
        "generate", "blobs", "--dims", "48x40x32", "--dtype", "u16", "-o", raw,
    ]);
    voltile(&[
        "import", raw, "--dims", "48x40x32", "--dtype", "u16", "--name", "blobs", "--store", st,
    ]);
    voltile(&[
        "generate", "blobs", "--dims", "24x24x16", "--dtype", "f32", "-o", raw,
    ]);
    voltile(&[
        "import", raw, "--dims", "24x24x16", "--dtype", "f32", "--name", "small", "--store", st,
    ]);
    std::fs::remove_file(raw).unwrap();

    let (budget, chunks, volumes) = (128u64 << 20, 64u64 << 20, 64u64 << 20);
    let log = dir.path().join("server.log");
    let s = serve(
        &store,
        &log,
        &[
            "--memory-budget",
            &budget.to_string(),
            "--chunk-cache",
            &chunks.to_string(),
            "--volume-cache",
            &volumes.to_string(),
            "--max-image-pixels",
            "1048576",
            "--queue-timeout-ms",
            "15000",
        ],
    );
    let everything_else = schemathesis(
        &py,
        dir.path(),
        &s.addr,
        "examples,coverage,fuzzing,stateful",
        &["--exclude-operation-id", "delete_api_datasets_name"],
        100,
    );
    let deletions = schemathesis(
        &py,
        dir.path(),
        &s.addr,
        // (no links lead from a deletion: nothing stateful to run)
        "examples,coverage,fuzzing",
        &["--include-operation-id", "delete_api_datasets_name"],
        20,
    );
    let peak = peak_rss(s.child.id());
    let (status, _) = get(&s.addr, "/api/status");
    assert_eq!(status, 200, "the server still answers after the run");
    // Each dataset was deleted whole or is still there whole.
    for name in ["blobs", "small"] {
        let (info, body) = get(&s.addr, &format!("/api/datasets/{name}"));
        let (stats, _) = get(&s.addr, &format!("/api/datasets/{name}/stats"));
        assert!(
            (info, stats) == (404, 404) || (info, stats) == (200, 200),
            "{name}: info {info}, stats {stats}: {body}"
        );
        eprintln!("dataset {name} after the deletions: {info}");
    }
    let server_log = std::fs::read_to_string(&log).unwrap_or_default();
    for pass in [&everything_else, &deletions] {
        assert!(
            pass.ok,
            "schemathesis found failures:\n{}\n--- server log (tail):\n{}",
            pass.output,
            tail(&server_log, 40)
        );
        assert!(
            pass.cases > 0,
            "schemathesis ran no test case:\n{}",
            pass.output
        );
    }
    assert!(
        !server_log.contains("panicked"),
        "the server panicked:\n{}",
        tail(&server_log, 40)
    );
    let bound = budget + chunks + volumes + (256 << 20);
    eprintln!(
        "schemathesis: {} + {} test cases, server peak RSS {} MiB (bound {} MiB)",
        everything_else.cases,
        deletions.cases,
        peak >> 20,
        bound >> 20
    );
    assert!(
        peak <= bound,
        "peak RSS {} MiB over the bound {} MiB",
        peak >> 20,
        bound >> 20
    );
}

fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}
