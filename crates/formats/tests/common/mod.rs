//! What the interoperability tests of this crate share.
#![allow(clippy::unwrap_used, dead_code)]

use std::path::{Path, PathBuf};

/// A Python that imports `modules` (e.g. `"nrrd, numpy"`): `$VOLTILE_PYTHON`, else the
/// repository's `.venv` (made by `scripts/python-venv.sh`). `None` when neither does; then the
/// test is skipped, unless `VOLTILE_REQUIRE_PYTHON=1` (as the test command sets), when it fails.
pub fn python_with(modules: &str, test: &str) -> Option<PathBuf> {
    let mut candidates: Vec<PathBuf> = std::env::var_os("VOLTILE_PYTHON")
        .map(PathBuf::from)
        .into_iter()
        .collect();
    candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"));
    let found = candidates.into_iter().find(|py| {
        std::process::Command::new(py)
            .args(["-c", &format!("import {modules}")])
            .output()
            .is_ok_and(|o| o.status.success())
    });
    if found.is_none() {
        assert!(
            std::env::var("VOLTILE_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "VOLTILE_REQUIRE_PYTHON=1 but no python with {modules} was found (VOLTILE_PYTHON)"
        );
        eprintln!("{test} skipped: no python with {modules} (set VOLTILE_PYTHON)");
    }
    found
}

/// Runs `script` with `py` and `args`, fails the test with its output when it fails, and
/// returns what it printed.
pub fn run_python(py: &Path, script: &str, args: &[&Path]) -> Vec<u8> {
    let out = std::process::Command::new(py)
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}
