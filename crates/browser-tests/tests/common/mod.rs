//! Shared harness of the end-to-end tests: stores filled with generated data, the server
//! in-process, chromedriver + headless Chromium through `fantoccini`, polling helpers that read
//! the pages' state (through their test hook `window.voltileTest`, web/README.md) and pixels
//! back through JavaScript, and a tiny HTTP/1.1 client for API tests
//! over real sockets. Without Chromium / chromedriver the browser tests print a skip notice and
//! pass, unless `VOLTILE_REQUIRE_BROWSER=1`, where they fail.
#![allow(clippy::unwrap_used, clippy::expect_used, dead_code)]

use fantoccini::{Client, ClientBuilder};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use voltile_core::{Dims, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_server::{Demo, Limits, Server, ServerConfig};
use voltile_store::{ImportOptions, NoProgress, Store};

pub const TIMEOUT: Duration = Duration::from_secs(60);

/// One browser session at a time per test binary (2 cores; parallel Chromiums only thrash).
pub static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

pub async fn serial() -> tokio::sync::MutexGuard<'static, ()> {
    SERIAL.lock().await
}

/// Kills (and reaps) a child process started as the leader of its own process group
/// (`process_group(0)`) when dropped, with everything it started: chromedriver's Chromium
/// would otherwise outlive a test that panics before it closes its session.
pub struct Reaper(pub Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{}", self.0.id())])
            .stderr(Stdio::null())
            .status();
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn find_exe(candidates: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    for c in candidates {
        let p = Path::new(c);
        if p.is_absolute() {
            if p.is_file() {
                return Some(p.to_path_buf());
            }
            continue;
        }
        for dir in std::env::split_paths(&path) {
            let f = dir.join(c);
            if f.is_file() {
                return Some(f);
            }
        }
    }
    None
}

pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .unwrap()
        .to_path_buf()
}

/// The synthetic datasets of the tests: `blobs` 64³ u8, and `wave` 24³ f32 with 4 time steps.
pub fn blobs_spec() -> SynthSpec {
    SynthSpec::new(SynthKind::Blobs, Dims::new(64, 64, 64), VoxelType::U8)
}

pub fn wave_spec() -> SynthSpec {
    let mut s = SynthSpec::new(SynthKind::Wave, Dims::new(24, 24, 24), VoxelType::F32);
    s.steps = 4;
    s
}

pub fn import(root: &Path, name: &str, spec: &SynthSpec, chunk: u64) {
    let store = Store::open(root).unwrap();
    let opts = ImportOptions {
        chunk,
        ..ImportOptions::default()
    };
    let mut r = generator(spec).unwrap();
    store.import(name, r.as_mut(), &opts, &NoProgress).unwrap();
}

/// A store with `blobs` (and `wave` when `with_wave`).
pub fn fill_store(root: &Path, with_wave: bool) {
    import(root, "blobs", &blobs_spec(), 16);
    if with_wave {
        import(root, "wave", &wave_spec(), 16);
    }
}

/// Starts the server in-process over `root`, serving web/; returns its address.
pub async fn start_server(root: &Path, limits: Limits) -> SocketAddr {
    start_server_with(root, limits, |_| {}).await
}

/// [`start_server`] with its configuration changed by `adjust` (walls, for instance).
pub async fn start_server_with(
    root: &Path,
    limits: Limits,
    adjust: impl FnOnce(&mut ServerConfig),
) -> SocketAddr {
    let mut cfg = ServerConfig::new("127.0.0.1:0".parse().unwrap(), root);
    cfg.demo = Demo::Off;
    cfg.web_root = Some(workspace_root().join("web"));
    cfg.limits = limits;
    adjust(&mut cfg);
    let server = Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    addr
}

/// Limits of the browser tests: quick refinement.
pub fn test_limits() -> Limits {
    Limits {
        refine_after_ms: 100,
        ..Limits::default()
    }
}

/// A WebDriver session with headless Chromium (and the chromedriver it talks to).
pub struct Browser {
    pub c: Client,
    _driver: Reaper,
    _profile: tempfile::TempDir,
}

/// Starts chromedriver and a headless Chromium with a window of `width`×`height`; `None` (after
/// a skip notice) when they are not installed and `VOLTILE_REQUIRE_BROWSER` is not 1.
pub async fn browser(width: u32, height: u32, touch: bool) -> Option<Browser> {
    let require = std::env::var("VOLTILE_REQUIRE_BROWSER").is_ok_and(|v| v == "1");
    let chrome = find_exe(&[
        "chromium",
        "chromium-browser",
        "google-chrome",
        "/usr/lib/chromium/chromium",
    ]);
    let driver = find_exe(&["chromedriver", "/usr/lib/chromium/chromedriver"]);
    let (Some(chrome), Some(driver)) = (chrome, driver) else {
        assert!(
            !require,
            "VOLTILE_REQUIRE_BROWSER=1 but chromium or chromedriver is not installed \
             (apt-get install chromium chromium-driver)"
        );
        eprintln!(
            "SKIPPED: chromium and chromedriver not found (set VOLTILE_REQUIRE_BROWSER=1 to fail instead)"
        );
        return None;
    };
    let port = free_port();
    let driver = Reaper(
        Command::new(&driver)
            .arg(format!("--port={port}"))
            .process_group(0)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", driver.display())),
    );
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "chromedriver did not listen on {port}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let profile = tempfile::tempdir().unwrap();
    let mut args: Vec<String> = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--hide-scrollbars",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.push(format!("--window-size={width},{height}"));
    args.push(format!("--user-data-dir={}", profile.path().display()));
    if touch {
        args.push("--touch-events=enabled".into());
    }
    let mut opts = json!({"binary": chrome.to_string_lossy(), "args": args});
    if touch {
        opts["mobileEmulation"] = json!({"deviceMetrics": {"width": width, "height": height, "pixelRatio": 1.0, "touch": true}});
    }
    let mut caps = serde_json::Map::new();
    caps.insert("goog:chromeOptions".into(), opts);
    let c = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{port}"))
        .await
        .expect("a WebDriver session with headless chromium");
    Some(Browser {
        c,
        _driver: driver,
        _profile: profile,
    })
}

/// Polls `script` (a function body returning JSON) until `ok` accepts its value.
pub async fn wait_js(c: &Client, what: &str, script: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let start = Instant::now();
    let mut last = Value::Null;
    while start.elapsed() < TIMEOUT {
        match c.execute(script, vec![]).await {
            Ok(v) => {
                if ok(&v) {
                    return v;
                }
                last = v;
            }
            Err(e) => last = json!(format!("script error: {e}")),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let status = c
        .execute(
            "const s = document.getElementById('status') || document.getElementById('tf-status'); return s ? s.textContent : null;",
            vec![],
        )
        .await
        .unwrap_or(Value::Null);
    panic!("timed out waiting for {what}: last value {last}, page status {status}");
}

/// Runs a script and returns its value (panics on a script error).
/// Clicks the element with id `id`.
#[allow(dead_code)] // (not every test binary clicks)
pub async fn click(c: &Client, id: &str) {
    c.find(fantoccini::Locator::Id(id))
        .await
        .unwrap_or_else(|e| panic!("no element #{id}: {e}"))
        .click()
        .await
        .unwrap_or_else(|e| panic!("clicking #{id}: {e}"));
}

/// A benchmark's setting from the environment, or `default`.
#[allow(dead_code)] // (the benchmarks only)
pub fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Runs an async script (`done(value)` answers) and returns its value.
pub async fn js_async(c: &Client, body: &str) -> Value {
    let script = format!(
        "const done = arguments[arguments.length - 1]; (async () => {{ {body} }})().then(done, (e) => done('error: ' + e));"
    );
    let v = c
        .execute_async(&script, vec![])
        .await
        .unwrap_or_else(|e| panic!("async script failed: {e}"));
    if let Some(s) = v.as_str() {
        assert!(!s.starts_with("error: "), "{s}");
    }
    v
}

pub async fn js(c: &Client, script: &str) -> Value {
    c.execute(script, vec![])
        .await
        .unwrap_or_else(|e| panic!("script failed: {e}\n{script}"))
}

/// Waits until the viewer has drawn a refined frame of scene revision ≥ `rev`; returns it.
pub async fn settled_frame(c: &Client, rev: u64) -> Value {
    let script = "const v = window.voltileTest; if (!v) return null; const f = v.frame(); \
                  return f.header ? {rev: f.header.rev, refined: f.header.refined, frames: f.count, scene_rev: v.scene().rev} : null;";
    wait_js(
        c,
        &format!("a refined frame of revision >= {rev}"),
        script,
        |v| {
            v["refined"] == json!(true)
                && v["rev"].as_u64().unwrap_or(0) >= rev
                && v["rev"] == v["scene_rev"]
        },
    )
    .await
}

/// Waits for a refined frame of the scene's current revision.
pub async fn settle(c: &Client) -> Value {
    let rev = js(c, "return window.voltileTest.scene().rev;").await;
    settled_frame(c, rev.as_u64().unwrap_or(0)).await
}

/// The viewer canvas: colour sums over non-black pixels and a 16×16 grid of brightness.
pub async fn pixels(c: &Client) -> Value {
    js(
        c,
        r#"const c = document.getElementById('canvas');
           const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
           let r = 0, g = 0, b = 0, n = 0; const grid = new Array(256).fill(0);
           for (let y = 0; y < c.height; y += 2) for (let x = 0; x < c.width; x += 2) {
             const o = (y * c.width + x) * 4; const s = d[o] + d[o + 1] + d[o + 2];
             if (s > 30) { r += d[o]; g += d[o + 1]; b += d[o + 2]; n++; }
             grid[Math.floor(y * 16 / c.height) * 16 + Math.floor(x * 16 / c.width)] += s;
           }
           return {r, g, b, n, grid, w: c.width, h: c.height};"#,
    )
    .await
}

pub fn grid_difference(a: &Value, b: &Value) -> f64 {
    let ga = a["grid"].as_array().unwrap();
    let gb = b["grid"].as_array().unwrap();
    let total: f64 = ga.iter().map(|v| v.as_f64().unwrap()).sum::<f64>().max(1.0);
    let diff: f64 = ga
        .iter()
        .zip(gb)
        .map(|(x, y)| (x.as_f64().unwrap() - y.as_f64().unwrap()).abs())
        .sum();
    diff / total
}

/// Fails when the page recorded script errors, rejections or console errors (web/errors.js).
pub async fn assert_no_console_errors(c: &Client, page: &str) {
    let e = js(
        c,
        "return window.voltileErrors || ['errors.js was not loaded'];",
    )
    .await;
    assert_eq!(
        e.as_array().map(|a| a.len()),
        Some(0),
        "{page}: console errors {e}"
    );
}

// ---------------------------------------------------------------- plain HTTP

/// A response of [`http`].
pub struct Reply {
    pub status: u16,
    pub headers: HashMap<String, String>,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "not JSON ({e}): {}",
                String::from_utf8_lossy(&self.body[..self.body.len().min(300)])
            )
        })
    }
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .get(&name.to_ascii_lowercase())
            .map(|s| s.as_str())
    }
}

/// One HTTP/1.1 request over a fresh connection (`Connection: close`), blocking.
pub fn http(addr: SocketAddr, method: &str, path: &str, body: Option<&str>) -> Reply {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(TIMEOUT)).unwrap();
    let body = body.unwrap_or("");
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP header");
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut lines = head.split("\r\n");
    let status = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|s| s.parse().ok())
        .expect("a status line");
    let headers: HashMap<String, String> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    if headers
        .get("transfer-encoding")
        .is_some_and(|v| v.contains("chunked"))
    {
        let mut out = Vec::new();
        let mut rest = &body[..];
        loop {
            let nl = rest.windows(2).position(|w| w == b"\r\n").unwrap();
            let n = usize::from_str_radix(String::from_utf8_lossy(&rest[..nl]).trim(), 16).unwrap();
            if n == 0 {
                break;
            }
            out.extend_from_slice(&rest[nl + 2..nl + 2 + n]);
            rest = &rest[nl + 2 + n + 2..];
        }
        body = out;
    }
    Reply {
        status,
        headers,
        body,
    }
}

/// [`http`] on a blocking thread.
pub async fn http_async(addr: SocketAddr, method: &str, path: &str, body: Option<&str>) -> Reply {
    let (m, p, b) = (
        method.to_string(),
        path.to_string(),
        body.map(|s| s.to_string()),
    );
    tokio::task::spawn_blocking(move || http(addr, &m, &p, b.as_deref()))
        .await
        .unwrap()
}

/// A press at `at` (pixels from `element`'s centre), `moves` steps of `by` pixels 30 ms apart, and
/// a release: a click or tap when `moves` is 0.
fn press_moves(
    element: &fantoccini::elements::Element,
    at: (f64, f64),
    moves: usize,
    by: (f64, f64),
) -> Vec<fantoccini::actions::PointerAction> {
    use fantoccini::actions::PointerAction;
    let mut v = vec![
        PointerAction::MoveToElement {
            element: element.clone(),
            duration: None,
            x: at.0,
            y: at.1,
        },
        PointerAction::Down { button: 0 },
    ];
    v.extend((0..moves).map(|_| PointerAction::MoveBy {
        duration: Some(Duration::from_millis(30)),
        x: by.0,
        y: by.1,
    }));
    v.push(PointerAction::Up { button: 0 });
    v
}

/// A mouse drag (see [`press_moves`]); a click when `moves` is 0.
pub async fn mouse_drag(
    c: &Client,
    element: &fantoccini::elements::Element,
    at: (f64, f64),
    moves: usize,
    by: (f64, f64),
) {
    use fantoccini::actions::InputSource;
    let mut a = fantoccini::actions::MouseActions::new("mouse".into());
    for p in press_moves(element, at, moves, by) {
        a = a.then(p);
    }
    c.perform_actions(a).await.unwrap();
}

/// A one-finger touch drag (see [`press_moves`]); a tap when `moves` is 0.
pub async fn touch_drag(
    c: &Client,
    element: &fantoccini::elements::Element,
    at: (f64, f64),
    moves: usize,
    by: (f64, f64),
) {
    use fantoccini::actions::InputSource;
    let mut a = fantoccini::actions::TouchActions::new("finger".into());
    for p in press_moves(element, at, moves, by) {
        a = a.then(p);
    }
    c.perform_actions(a).await.unwrap();
}
