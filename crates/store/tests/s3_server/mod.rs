//! A real S3-compatible server for tests: `s3s-fs` from crates.io, which `scripts/test.sh`
//! builds once into a cache and names in `VOLTILE_S3S_FS`. Each test starts its own on a
//! loopback port over a fresh directory; the server keeps every object as a file
//! `<root>/<bucket>/<key>`, which a test can read as the independent truth of what was uploaded.
//! Without the binary a test is skipped, unless `VOLTILE_REQUIRE_S3=1`. (Shared by the store's
//! tests and the command line's, by `#[path]`.)

#![allow(dead_code)]

use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

pub const ACCESS: &str = "voltile-test";
pub const SECRET: &str = "voltile-test-secret";
pub const BUCKET: &str = "scans";

/// A running `s3s-fs` over a temporary directory, stopped on drop.
pub struct Server {
    child: Child,
    pub root: tempfile::TempDir,
    pub endpoint: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    /// Starts the server with one bucket, or `None` (test skipped) where it is not installed.
    pub fn start() -> Option<Server> {
        let exe = std::env::var_os("VOLTILE_S3S_FS").map(PathBuf::from);
        let Some(exe) = exe.filter(|p| p.is_file()) else {
            assert!(
                std::env::var("VOLTILE_REQUIRE_S3").as_deref() != Ok("1"),
                "VOLTILE_REQUIRE_S3=1 but VOLTILE_S3S_FS names no s3s-fs binary"
            );
            eprintln!("skipped: no S3 server (set VOLTILE_S3S_FS to an s3s-fs binary)");
            return None;
        };
        let root = tempfile::tempdir().unwrap();
        std::fs::create_dir(root.path().join(BUCKET)).unwrap();
        let mut child = Command::new(&exe)
            .args(["--host", "127.0.0.1", "--port", "0"])
            .args(["--access-key", ACCESS, "--secret-key", SECRET])
            .arg(root.path())
            .env("NO_COLOR", "1")
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // It says where it listens: "server is running at http://127.0.0.1:PORT".
        let out = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if let Some(i) = line.find("http://127.0.0.1:") {
                    let addr: String = line[i..]
                        .chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || ":/.".contains(*c))
                        .collect();
                    let _ = tx.send(addr);
                }
            }
        });
        let endpoint = rx
            .recv_timeout(std::time::Duration::from_secs(30))
            .expect("s3s-fs did not say where it listens within 30 s");
        Some(Server {
            child,
            root,
            endpoint,
        })
    }

    /// The settings a user puts in the AWS environment variables for this server.
    pub fn settings(&self, secret: &str) -> Vec<(String, String)> {
        [
            ("AWS_ENDPOINT_URL", self.endpoint.as_str()),
            ("AWS_ALLOW_HTTP", "true"),
            ("AWS_REGION", "us-east-1"),
            ("AWS_ACCESS_KEY_ID", ACCESS),
            ("AWS_SECRET_ACCESS_KEY", secret),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    /// `command` with those variables set, as a user's shell would have them (`secret` as the
    /// secret key).
    pub fn with_env<'c>(&self, command: &'c mut Command, secret: &str) -> &'c mut Command {
        command.envs(self.settings(secret))
    }

    /// The server's file for `key` of the bucket.
    pub fn object(&self, key: &str) -> PathBuf {
        self.root.path().join(BUCKET).join(key)
    }
}
