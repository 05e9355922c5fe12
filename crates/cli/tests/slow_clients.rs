//! Regression test of issue 15 defect 5: `voltile serve` under a 256-descriptor limit (set with
//! the shell's `ulimit -n` before `exec`, so the server cannot raise it) while 300 clients open
//! connections, send part of a request line and stall. The server must keep answering
//! `/api/status` (within 1 s: a bound for a wedged server, not a performance figure) and must
//! not run out of descriptors (`accept error: Too many open files`).
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Kills (and reaps) the server when dropped, also when an assertion fails.
struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn status(addr: SocketAddr, within: Duration) -> Result<u16, String> {
    let mut s = TcpStream::connect_timeout(&addr, within).map_err(|e| format!("connect: {e}"))?;
    s.set_read_timeout(Some(within))
        .map_err(|e| e.to_string())?;
    s.set_write_timeout(Some(within))
        .map_err(|e| e.to_string())?;
    s.write_all(
        format!("GET /api/status HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes(),
    )
    .map_err(|e| format!("write: {e}"))?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).map_err(|e| format!("read: {e}"))?;
    let head = String::from_utf8_lossy(&buf);
    head.split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| format!("no status line in {head:?}"))
}

#[test]
fn slow_clients_cannot_exhaust_the_server_under_a_256_descriptor_limit() {
    let store = tempfile::tempdir().expect("temp dir");
    let child = Command::new("sh")
        .arg("-c")
        .arg("ulimit -n 256 && exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_voltile"))
        .args(["serve", "--bind", "127.0.0.1:0", "--no-demo"])
        .arg("--store")
        .arg(store.path())
        .env_remove("VOLTILE_STORE")
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sh");
    let mut server = Reaper(child);
    let stderr_text = Arc::new(Mutex::new(String::new()));
    {
        let mut err = server.0.stderr.take().expect("stderr");
        let text = stderr_text.clone();
        std::thread::spawn(move || {
            let mut b = [0u8; 4096];
            while let Ok(n) = err.read(&mut b) {
                if n == 0 {
                    break;
                }
                if let Ok(mut t) = text.lock() {
                    t.push_str(&String::from_utf8_lossy(&b[..n]));
                }
            }
        });
    }
    let mut out = BufReader::new(server.0.stdout.take().expect("stdout"));
    let mut addr = None;
    let mut line = String::new();
    while addr.is_none() && out.read_line(&mut line).is_ok_and(|n| n > 0) {
        if let Some(url) = line.trim().strip_prefix("Open http://") {
            addr = url.trim_end_matches('/').parse::<SocketAddr>().ok();
        }
        line.clear();
    }
    let addr = addr.unwrap_or_else(|| {
        panic!(
            "the server printed no URL; stderr: {}",
            stderr_text.lock().map(|t| t.clone()).unwrap_or_default()
        )
    });
    std::thread::spawn(move || {
        let mut sink = String::new();
        while out.read_line(&mut sink).is_ok_and(|n| n > 0) {
            sink.clear();
        }
    });
    assert_eq!(status(addr, Duration::from_secs(30)), Ok(200));

    let mut slow = Vec::new();
    for i in 0..300 {
        match TcpStream::connect_timeout(&addr, Duration::from_secs(5)) {
            Ok(mut s) => {
                let _ = s.write_all(b"GET /api/status HTTP/1.1\r\nHo");
                slow.push(s);
            }
            // Before the fix the backlog fills and further connects time out; that is the
            // defect itself, shown by the probes below.
            Err(e) => {
                eprintln!("slow client {i}: {e}");
                break;
            }
        }
    }
    // Let the server see them all.
    std::thread::sleep(Duration::from_millis(500));
    let started = Instant::now();
    for probe in 0..5 {
        let r = status(addr, Duration::from_secs(1));
        assert_eq!(
            r,
            Ok(200),
            "probe {probe} with {} slow clients open ({:?} into the probes); server stderr: {}",
            slow.len(),
            started.elapsed(),
            stderr_text.lock().map(|t| t.clone()).unwrap_or_default()
        );
    }
    let log = stderr_text.lock().map(|t| t.clone()).unwrap_or_default();
    assert!(
        !log.contains("Too many open files"),
        "the server ran out of descriptors: {log}"
    );
    drop(slow);
}
