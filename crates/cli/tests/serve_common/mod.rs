//! A real `voltile serve` child for the tests that talk to it over HTTP (served.rs,
//! schemathesis.rs, the wall tests): started on a free loopback port, found by the address it prints, killed
//! on drop; and its peak memory.
#![allow(clippy::unwrap_used, dead_code)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// A `voltile serve` child, killed on drop.
pub struct Served {
    pub child: Child,
    /// `127.0.0.1:PORT`.
    pub addr: String,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `voltile serve` on a free loopback port over `store`, with `extra` flags: the command to
/// adjust (working directory, stderr) before [`start`].
pub fn serve_command(store: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_voltile"));
    c.args(["serve", "--bind", "127.0.0.1:0", "--no-demo", "--store"])
        .arg(store)
        .args(extra);
    c
}

/// Starts `serve` and waits at most a minute for its "Open http://127.0.0.1:PORT/" line (read
/// on a thread, so a server that prints nothing cannot hang the test).
pub fn start(mut serve: Command) -> Served {
    let mut child = serve.stdout(Stdio::piped()).spawn().unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(url) = line.strip_prefix("Open http://") {
                let _ = tx.send(url.trim_end_matches('/').to_string());
            }
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the server never said where it listens");
    Served { child, addr }
}

/// Peak resident memory of a process, bytes (`VmHWM`).
pub fn peak_rss(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: u64 = s
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    kb << 10
}
