//! `voltile serve` as a user runs it: started from a folder that is not the repository it
//! shows the web viewer (the assets are built into the binary), `--web-dir` serves a folder
//! instead, and its HTTP API answers analyses with the very bytes the CLI prints. Uses the real
//! binary and raw HTTP over loopback.
#![allow(clippy::unwrap_used)]

mod serve_common;

use serve_common::{peak_rss, serve_command, start};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Serves `store` (a fresh empty one when `None`, kept with the server) from the working
/// directory `cwd`.
fn serve(cwd: &std::path::Path, store: Option<&std::path::Path>, extra: &[&str]) -> Served {
    let empty = tempfile::tempdir().unwrap();
    let mut c = serve_command(store.unwrap_or(empty.path()), extra);
    c.current_dir(cwd).stderr(Stdio::null());
    Served {
        server: start(c),
        _store: empty,
    }
}

/// The server and the empty store it may serve.
struct Served {
    server: serve_common::Served,
    _store: tempfile::TempDir,
}

impl std::ops::Deref for Served {
    type Target = serve_common::Served;
    fn deref(&self) -> &serve_common::Served {
        &self.server
    }
}

/// Status line, headers (lower-cased) and body of `GET path`.
fn get(addr: &str, path: &str) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let split = all.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&all[..split]).to_ascii_lowercase();
    let status = head[9..12].parse().unwrap();
    (status, head, all[split + 4..].to_vec())
}

#[test]
fn the_built_in_viewer_is_served_from_any_folder() {
    let elsewhere = tempfile::tempdir().unwrap();
    let s = serve(elsewhere.path(), None, &[]);
    let (status, head, body) = get(&s.addr, "/");
    assert_eq!(status, 200, "{head}");
    assert!(head.contains("content-type: text/html"), "{head}");
    let page = String::from_utf8_lossy(&body);
    // The very page of the repository's web/ folder, and the files it loads.
    let want = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../web/index.html"),
    )
    .unwrap();
    assert_eq!(page, want);
    for asset in ["/viewer.js", "/style.css", "/tf.html"] {
        let (status, head, body) = get(&s.addr, asset);
        assert_eq!(status, 200, "{asset}: {head}");
        assert!(!body.is_empty(), "{asset}");
    }
    let (_, head, _) = get(&s.addr, "/viewer.js");
    assert!(head.contains("javascript"), "{head}");
    assert_eq!(get(&s.addr, "/nope.js").0, 404);
    assert_eq!(get(&s.addr, "/api/status").0, 200);
}

#[test]
fn web_dir_serves_a_folder_instead() {
    let web = tempfile::tempdir().unwrap();
    std::fs::write(web.path().join("index.html"), "<!doctype html><p>mine").unwrap();
    let s = serve(
        web.path(),
        None,
        &["--web-dir", web.path().to_str().unwrap()],
    );
    let (status, _, body) = get(&s.addr, "/");
    assert_eq!(status, 200);
    assert_eq!(body, b"<!doctype html><p>mine");
    // A folder that does not exist is refused at start.
    let out = Command::new(env!("CARGO_BIN_EXE_voltile"))
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--no-demo",
            "--web-dir",
            "/nonexistent-web",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--web-dir"));
}

fn voltile(args: &[&str]) -> Vec<u8> {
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
    out.stdout
}

/// The same analysis asked of the CLI and of a server over HTTP gives the same bytes: JSON
/// documents (statistics, 1D and 2D histograms, with selections) and meshes.
#[test]
fn the_http_api_and_the_cli_answer_with_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let st = store.to_str().unwrap();
    for (name, dtype) in [("b", "u8"), ("f", "f32")] {
        let raw = dir.path().join(format!("{name}.raw"));
        let raw = raw.to_str().unwrap();
        voltile(&[
            "generate", "blobs", "--dims", "80x72x66", "--dtype", dtype, "-o", raw,
        ]);
        voltile(&[
            "import", raw, "--dims", "80x72x66", "--dtype", dtype, "--name", name, "--store", st,
            "--chunk", "16",
        ]);
    }
    let s = serve(dir.path(), Some(&store), &[]);
    let http = |path: &str| {
        let (status, head, body) = get(&s.addr, path);
        assert_eq!(
            status,
            200,
            "{path}: {head} {}",
            String::from_utf8_lossy(&body)
        );
        body
    };
    let cli = |args: &[&str]| {
        let mut a = args.to_vec();
        a.extend(["--store", st]);
        let mut out = voltile(&a);
        assert_eq!(out.pop(), Some(b'\n'));
        out
    };
    let cases: &[(&[&str], &str)] = &[
        (&["stats", "b", "--json"], "/api/datasets/b/stats"),
        (&["stats", "f", "--json"], "/api/datasets/f/stats"),
        (
            &[
                "stats",
                "b",
                "--json",
                "--level",
                "1",
                "--region",
                "2,3,1:17,15,12",
            ],
            "/api/datasets/b/stats?level=1&region=2,3,1:17,15,12",
        ),
        (&["histogram", "b"], "/api/datasets/b/histogram?kind=1d"),
        (
            &["histogram", "f", "--bins", "50"],
            "/api/datasets/f/histogram?kind=1d&bins=50",
        ),
        (
            &["histogram", "b", "--2d"],
            "/api/datasets/b/histogram?kind=2d",
        ),
        (
            &[
                "histogram",
                "f",
                "--2d",
                "--bins",
                "64x32",
                "--log",
                "--time",
                "0",
            ],
            "/api/datasets/f/histogram?kind=2d&bins=64&gbins=32&log=true&t=0",
        ),
    ];
    for (args, path) in cases {
        let (a, b) = (cli(args), http(path));
        assert_eq!(
            String::from_utf8_lossy(&a),
            String::from_utf8_lossy(&b),
            "voltile {args:?} vs GET {path}"
        );
    }
    // Meshes: the file `voltile isosurface` writes is the body the API sends.
    for (ext, format) in [("glb", "glb"), ("ply", "ply")] {
        let out = dir.path().join(format!("m.{ext}"));
        voltile(&[
            "isosurface",
            "b",
            "--level",
            "100",
            "-o",
            out.to_str().unwrap(),
            "--store",
            st,
        ]);
        let file = std::fs::read(&out).unwrap();
        let body = http(&format!(
            "/api/datasets/b/isosurface?value=100&format={format}"
        ));
        assert!(file.len() > 1000, "{ext}: {} bytes", file.len());
        assert!(file == body, "{ext}: the CLI's mesh differs from the API's");
    }
}

/// Regression: each concurrent histogram or statistics request held its whole selection in
/// memory (reading under one compute slot, then waiting for a second one while holding the
/// volume), so 20 parallel requests on a 512³ f32 dataset took the server to 11 GB. Now every
/// request reserves its bytes in the memory budget first and analyses stream within their
/// share: the peak stays below chunk cache + memory budget + 256 MiB whatever the concurrency.
#[test]
fn twenty_parallel_analyses_stay_within_the_memory_budget() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let st = store.to_str().unwrap();
    let raw = dir.path().join("c.raw");
    let raw = raw.to_str().unwrap();
    // 256³ f32: 64 MiB a copy.
    voltile(&[
        "generate",
        "blobs",
        "--dims",
        "256x256x256",
        "--dtype",
        "f32",
        "-o",
        raw,
    ]);
    voltile(&[
        "import",
        raw,
        "--dims",
        "256x256x256",
        "--dtype",
        "f32",
        "--name",
        "c",
        "--store",
        st,
    ]);
    std::fs::remove_file(raw).unwrap();
    let (budget, cache) = (96u64 << 20, 64u64 << 20);
    let s = serve(
        dir.path(),
        Some(&store),
        &[
            "--memory-budget",
            &budget.to_string(),
            "--chunk-cache",
            &cache.to_string(),
            "--queue-timeout-ms",
            "600000",
        ],
    );
    let base = peak_rss(s.child.id());
    let paths = [
        "/api/datasets/c/histogram?kind=2d",
        "/api/datasets/c/stats",
        "/api/datasets/c/histogram?kind=1d",
        "/api/datasets/c/isopoints?value=100&level=1&format=json",
    ];
    let workers: Vec<_> = (0..20)
        .map(|i| {
            let (addr, path) = (s.addr.clone(), paths[i % paths.len()]);
            std::thread::spawn(move || get(&addr, path))
        })
        .collect();
    for w in workers {
        let (status, head, body) = w.join().unwrap();
        assert_eq!(status, 200, "{head} {}", String::from_utf8_lossy(&body));
    }
    let peak = peak_rss(s.child.id());
    let bound = cache + budget + (256 << 20);
    eprintln!(
        "20 parallel analyses of a 256³ f32 dataset: peak RSS {} MiB (idle {} MiB, bound {} MiB)",
        peak >> 20,
        base >> 20,
        bound >> 20
    );
    assert!(
        peak <= bound,
        "peak RSS {} MiB over the bound {} MiB (started at {} MiB)",
        peak >> 20,
        bound >> 20,
        base >> 20
    );
}

/// Status and body of a request with a JSON body.
fn send_json(addr: &str, method: &str, path: &str, body: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let split = all.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let status = String::from_utf8_lossy(&all[9..12]).parse().unwrap();
    (status, all[split + 4..].to_vec())
}

/// Width, height and RGB pixels of a PNG (RGB or RGBA).
fn png_rgb(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut r = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    let n = info.color_type.samples();
    let rgb = buf[..info.buffer_size()]
        .chunks(n)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    (info.width, info.height, rgb)
}

/// Creates a scene of `dataset` on the server at `addr`, applies `events` and returns its
/// 160×120 frame.
fn scene_over_http(addr: &str, dataset: &str, events: &str) -> (u32, u32, Vec<u8>) {
    let (status, body) = send_json(
        addr,
        "POST",
        "/api/scenes",
        &format!(r#"{{"dataset":"{dataset}"}}"#),
    );
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&body));
    let created: serde_json::Value = serde_json::from_slice(&body).unwrap();
    let id = created["id"].as_str().unwrap().to_string();
    let (status, body) = send_json(addr, "POST", &format!("/api/scenes/{id}/events"), events);
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let (status, head, body) = get(
        addr,
        &format!("/api/scenes/{id}/frame?width=160&height=120"),
    );
    assert_eq!(status, 200, "{head} {}", String::from_utf8_lossy(&body));
    png_rgb(&body)
}

/// Waits (at most 20 s: saves are debounced) for a saved scene under `state/scenes`.
fn saved_scene_appears(state: &std::path::Path) {
    let dir = state.join("scenes");
    for _ in 0..200 {
        let saved = std::fs::read_dir(&dir).map_or(0, |d| {
            d.filter_map(Result::ok)
                .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
                .count()
        });
        if saved > 0 {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("no scene was saved under {}", dir.display());
}

/// A scene edited over HTTP renders to the same pixels through `GET /api/scenes/{id}/frame`
/// and through `voltile render --scene` of the scene's JSON: both go through the frame service.
/// The picture is the scene's: its clip plane, lens and eye change it.
#[test]
fn a_scene_renders_the_same_over_http_and_from_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let st = store.to_str().unwrap();
    let raw = dir.path().join("b.raw");
    let raw = raw.to_str().unwrap();
    voltile(&["generate", "blobs", "--dims", "96x80x72", "-o", raw]);
    voltile(&[
        "import",
        raw,
        "--dims",
        "96x80x72",
        "--dtype",
        "u8",
        "--name",
        "b",
        "--store",
        st,
        "--chunk",
        "16",
        "--spacing",
        "1,1.25,1.5",
    ]);
    let s = serve(dir.path(), Some(&store), &[]);
    let (status, body) = send_json(&s.addr, "POST", "/api/scenes", r#"{"dataset":"b"}"#);
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&body));
    let created: serde_json::Value = serde_json::from_slice(&body).unwrap();
    let id = created["id"].as_str().unwrap().to_string();
    let events = r#"[
        {"type":"set-preset","preset":"hot"},
        {"type":"set-shading","enabled":true},
        {"type":"set-levels","context":{"kind":"fixed","level":1},"lens":{"kind":"fixed","level":0}},
        {"type":"set-lens","region":{"min":[30,20,20],"max":[70,60,50]}},
        {"type":"set-clip-planes","planes":[{"point":[48,50,54],"normal":[0.6,0,-0.8]}]},
        {"type":"orbit","dx_degrees":25,"dy_degrees":-10}
    ]"#;
    let (status, body) = send_json(&s.addr, "POST", &format!("/api/scenes/{id}/events"), events);
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let (status, _, doc) = get(&s.addr, &format!("/api/scenes/{id}"));
    assert_eq!(status, 200);
    let scene = dir.path().join("scene.json");
    std::fs::write(&scene, &doc).unwrap();

    let frame = |query: &str| {
        let (status, head, body) = get(&s.addr, &format!("/api/scenes/{id}/frame?{query}"));
        assert_eq!(status, 200, "{head} {}", String::from_utf8_lossy(&body));
        (head, png_rgb(&body))
    };
    let (head, http) = frame("width=160&height=120");
    assert!(head.contains("x-voltile-level: 1"), "{head}");
    assert!(head.contains("x-voltile-lens-level: 0"), "{head}");
    // `voltile render --scene` of the saved scene from `store` (a directory or a URL).
    let render_scene = |png: &str, store: &str| {
        let out = dir.path().join(png);
        voltile(&[
            "render",
            "--scene",
            scene.to_str().unwrap(),
            "--size",
            "160x120",
            "-o",
            out.to_str().unwrap(),
            "--store",
            store,
        ]);
        png_rgb(&std::fs::read(&out).unwrap())
    };
    let cli = render_scene("cli.png", st);
    assert_eq!((cli.0, cli.1), (160, 120));
    assert!(
        cli.2 == http.2,
        "voltile render --scene differs from the HTTP frame"
    );
    // Not a blank picture: the blobs cover a part of it.
    let lit = cli
        .2
        .chunks(3)
        .filter(|p| p.iter().any(|&c| c > 40))
        .count();
    assert!(lit > 160 * 120 / 20, "{lit} lit pixels");

    // The same render with the store read over HTTP from the server's /zarr/ export, as the
    // ranks of a wall on other machines read it; `list` lists it; `serve` wants a directory.
    let url = format!("http://{}/zarr/", s.addr);
    let remote = render_scene("remote.png", &url);
    assert!(
        remote.2 == cli.2,
        "voltile render over --store {url} differs from the local store's"
    );
    let listed =
        String::from_utf8(voltile(&["list", "--data", &format!("http://{}", s.addr)])).unwrap();
    assert!(listed.lines().any(|l| l.starts_with('b')), "{listed}");
    // A second server whose datasets are this one's, read over HTTP (the seed's render node
    // with its link to the data server), its own scenes in --state-dir: the same scene edits
    // give the same picture.
    let state = dir.path().join("state-b");
    let second = serve(
        dir.path(),
        Some(std::path::Path::new(&url)),
        &["--state-dir", state.to_str().unwrap()],
    );
    let same = scene_over_http(&second.addr, "b", events);
    assert!(
        same.2 == http.2,
        "a server over --store {url} renders another picture"
    );
    saved_scene_appears(&state);
    let (status, _, body) = get(&second.addr, "/zarr/");
    let msg = String::from_utf8_lossy(&body);
    assert_eq!(status, 404, "{msg}");
    assert!(
        msg.contains(&url) && msg.contains("read them there"),
        "{msg}"
    );

    // The scene's state is what the picture shows: without the clip plane (CLI) and for the
    // left eye (HTTP) it changes.
    let (status, _) = send_json(
        &s.addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        r#"{"type":"set-clip-planes","planes":[]}"#,
    );
    assert_eq!(status, 200);
    let (_, unclipped) = frame("width=160&height=120");
    assert!(
        unclipped.2 != http.2,
        "the clip plane did not change the frame"
    );
    let (_, left) = frame("width=160&height=120&eye=left");
    assert!(
        left.2 != unclipped.2,
        "the left eye looks like the mono view"
    );
    // A tile of a virtual frame is that part of the whole frame.
    let (_, tile) = frame("width=80&height=60&tile=80,60,160,120");
    let part: Vec<u8> = (60..120)
        .flat_map(|y| unclipped.2[(y * 160 + 80) * 3..(y * 160 + 160) * 3].to_vec())
        .collect();
    assert!(
        tile.2 == part,
        "the tile is not the bottom-right quarter of the frame"
    );
    // Bad requests are named.
    let (status, _, body) = get(&s.addr, &format!("/api/scenes/{id}/frame?tile=1,2"));
    assert_eq!(status, 400);
    assert!(String::from_utf8_lossy(&body).contains("tile"));
    let (status, _, _) = get(
        &s.addr,
        &format!("/api/scenes/{id}/frame?width=100000&height=100000"),
    );
    assert!(status == 400 || status == 413, "{status}");
}

/// A port already taken is refused with one message that names the address and says why,
/// once (the I/O error is not repeated as a cause).
#[test]
fn a_taken_port_is_named_once() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let store = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_voltile"))
        .args(["serve", "--no-demo", "--bind", &addr, "--store"])
        .arg(store.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("cannot listen on {addr}")), "{err}");
    assert_eq!(err.matches("in use").count(), 1, "{err}");
    assert_eq!(err.matches(&addr).count(), 1, "{err}");
}

#[path = "../../store/tests/s3_server/mod.rs"]
mod s3_server;

/// `voltile serve --store s3://…`: a server whose datasets are in S3-compatible object storage
/// (a real s3s-fs on loopback), with its own files in `--state-dir`, shows the picture a server
/// over a directory holding the same import shows.
#[test]
fn a_server_over_s3_renders_what_a_server_over_a_directory_renders() {
    let Some(bucket) = s3_server::Server::start() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("b.raw");
    let raw = raw.to_str().unwrap();
    voltile(&["generate", "blobs", "--dims", "64x56x48", "-o", raw]);
    let store = dir.path().join("store");
    let url = format!("s3://{}/lab", s3_server::BUCKET);
    let with_aws = |args: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_voltile"));
        bucket.with_env(&mut c, s3_server::SECRET).args(args);
        c
    };
    for st in [store.to_str().unwrap(), url.as_str()] {
        let import = [
            "import", raw, "--dims", "64x56x48", "--dtype", "u8", "--name", "b",
        ];
        let out = with_aws(&import)
            .args(["--chunk", "16", "-q", "--store", st])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let local = serve(dir.path(), Some(&store), &[]);
    let state = dir.path().join("state");
    let mut c = with_aws(&[
        "serve",
        "--bind",
        "127.0.0.1:0",
        "--store",
        &url,
        "--state-dir",
        state.to_str().unwrap(),
    ]);
    c.stderr(Stdio::null());
    let remote = start(c);

    let (status, _, body) = get(&remote.addr, "/api/datasets");
    assert_eq!(status, 200);
    let listed: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(listed[0]["name"], "b", "{listed}");
    let events = r#"[
        {"type":"set-preset","preset":"hot"},
        {"type":"set-shading","enabled":true},
        {"type":"set-levels","context":{"kind":"fixed","level":1},"lens":{"kind":"fixed","level":0}},
        {"type":"set-lens","region":{"min":[10,10,10],"max":[40,40,30]}},
        {"type":"orbit","dx_degrees":30,"dy_degrees":-15}
    ]"#;
    let want = scene_over_http(&local.addr, "b", events);
    let got = scene_over_http(&remote.addr, "b", events);
    assert!(
        got.2 == want.2,
        "the server over {url} renders another picture"
    );
    let lit = got
        .2
        .chunks(3)
        .filter(|p| p.iter().any(|&c| c > 40))
        .count();
    assert!(lit > 160 * 120 / 20, "{lit} lit pixels");
    saved_scene_appears(&state);
    // No demo data went into the bucket, and the store is not re-exported.
    let objects = std::fs::read_dir(bucket.object("lab")).unwrap().count();
    assert_eq!(objects, 1, "only b.ome.zarr under the prefix");
    let (status, _, body) = get(&remote.addr, "/zarr/b.ome.zarr/zarr.json");
    assert_eq!(status, 404);
    assert!(
        String::from_utf8_lossy(&body).contains(&url),
        "{}",
        String::from_utf8_lossy(&body)
    );
}

/// `--memory` sets the server's memory for data in one number, one pool lent between the
/// chunk cache, render volumes and requests: each cache keeps an eighth (its floor), one
/// request may hold the other three quarters, as `/api/status` reports; it cannot be mixed with
/// the three fixed budgets it replaces.
#[test]
fn one_memory_flag_splits_the_servers_memory() {
    let dir = tempfile::tempdir().unwrap();
    let s = serve(dir.path(), None, &["--memory", "2G"]);
    let (status, _, body) = get(&s.addr, "/api/status");
    assert_eq!(status, 200);
    let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
    let limits = &v["limits"];
    assert_eq!(limits["chunk_cache_bytes"], 256u64 << 20, "{v}");
    assert_eq!(limits["volume_cache_bytes"], 256u64 << 20, "{v}");
    assert_eq!(limits["memory_budget_bytes"], 3u64 << 29, "{v}");
    assert_eq!(v["memory_budget"]["bytes"], 3u64 << 29, "{v}");
    let pool = &v["memory_pool"];
    assert_eq!(pool["bytes"], 2u64 << 30, "{v}");
    let names: Vec<&str> = pool["caches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["chunk cache", "render volumes"], "{v}");
    for (args, why) in [
        (
            &["--memory", "2G", "--chunk-cache", "1G"][..],
            "cannot be used with",
        ),
        (&["--memory", "2X"][..], "the unit is K, M, G or T"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_voltile"))
            .args(["serve", "--bind", "127.0.0.1:0", "--no-demo", "--store"])
            .arg(dir.path())
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let msg = String::from_utf8_lossy(&out.stderr);
        assert!(msg.contains(why), "{args:?}: {msg}");
    }
}
