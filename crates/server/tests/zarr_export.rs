//! `/zarr/<name>.ome.zarr/<key>`: the store's files as they are on disk (the truth here is the
//! file read directly), byte ranges, entity tags, the request guards, CORS for allowed origins
//! only, and zarr-python reading a dataset over HTTP with the values the store holds.

#![allow(clippy::unwrap_used)]

mod common;

use common::{get, request, start, start_with, test_limits};
use std::path::{Path, PathBuf};
use voltile_core::Region;
use voltile_server::{Demo, Server, ServerConfig};

/// The first chunk file of `level` of `dataset` (walks the store directory).
fn some_chunk(store_root: &Path, dataset: &str, level: usize) -> (String, Vec<u8>) {
    let base = store_root.join(format!("{dataset}.ome.zarr"));
    let mut dir = base.join(level.to_string()).join("c");
    loop {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        let first = entries.into_iter().next().expect("a chunk");
        if first.is_file() {
            let key = first
                .strip_prefix(&base)
                .unwrap()
                .to_str()
                .unwrap()
                .to_string();
            let bytes = std::fs::read(&first).unwrap();
            return (key, bytes);
        }
        dir = first;
    }
}

#[tokio::test]
async fn the_store_is_served_as_files_with_ranges_and_entity_tags() {
    let s = start().await;
    let root = s.root.path();

    let meta = get(s.addr, "/zarr/blobs.ome.zarr/zarr.json").await;
    assert_eq!(meta.status, 200);
    assert_eq!(meta.header("content-type"), Some("application/json"));
    assert_eq!(
        meta.body,
        std::fs::read(root.join("blobs.ome.zarr/zarr.json")).unwrap()
    );
    assert!(meta.json()["attributes"]["ome"]["multiscales"].is_array());
    let etag = meta.header("etag").unwrap().to_string();
    assert!(etag.starts_with('"') && etag.ends_with('"'), "{etag}");
    let same = request(
        s.addr,
        "GET",
        "/zarr/blobs.ome.zarr/zarr.json",
        &[("If-None-Match", &etag)],
        b"",
    )
    .await;
    assert_eq!(same.status, 304);
    assert!(same.body.is_empty());
    let other = request(
        s.addr,
        "GET",
        "/zarr/blobs.ome.zarr/zarr.json",
        &[("If-None-Match", "\"something-else\"")],
        b"",
    )
    .await;
    assert_eq!(other.status, 200);

    let level = get(s.addr, "/zarr/blobs.ome.zarr/1/zarr.json").await;
    assert_eq!(level.status, 200);
    assert_eq!(level.json()["node_type"], "array");

    let (key, bytes) = some_chunk(root, "blobs", 0);
    let url = format!("/zarr/blobs.ome.zarr/{key}");
    let whole = get(s.addr, &url).await;
    assert_eq!(whole.status, 200);
    assert_eq!(
        whole.header("content-type"),
        Some("application/octet-stream")
    );
    assert_eq!(whole.header("accept-ranges"), Some("bytes"));
    assert_eq!(whole.body, bytes);
    let n = bytes.len();
    assert!(n > 12, "chunk of {n} bytes");

    let part = request(s.addr, "GET", &url, &[("Range", "bytes=2-9")], b"").await;
    assert_eq!(part.status, 206);
    assert_eq!(part.body, bytes[2..10]);
    assert_eq!(
        part.header("content-range"),
        Some(format!("bytes 2-9/{n}").as_str())
    );
    let tail = request(s.addr, "GET", &url, &[("Range", "bytes=-4")], b"").await;
    assert_eq!(tail.status, 206);
    assert_eq!(tail.body, bytes[n - 4..]);
    let open = request(s.addr, "GET", &url, &[("Range", "bytes=5-")], b"").await;
    assert_eq!(open.body, bytes[5..]);
    let past = request(
        s.addr,
        "GET",
        &url,
        &[("Range", &format!("bytes={n}-"))],
        b"",
    )
    .await;
    assert_eq!(past.status, 416);
    assert_eq!(
        past.header("content-range"),
        Some(format!("bytes */{n}").as_str())
    );
    assert!(past.error().contains("outside"), "{}", past.error());
    // Several ranges: the whole file.
    let many = request(s.addr, "GET", &url, &[("Range", "bytes=0-1,4-5")], b"").await;
    assert_eq!((many.status, many.body.len()), (200, n));
    // If-Range with a stale tag: the whole file, not a piece of a file that changed.
    let stale = request(
        s.addr,
        "GET",
        &url,
        &[("Range", "bytes=0-3"), ("If-Range", "\"old\"")],
        b"",
    )
    .await;
    assert_eq!((stale.status, stale.body.len()), (200, n));
    let head = request(s.addr, "HEAD", &url, &[], b"").await;
    assert_eq!(head.status, 200);
    assert_eq!(head.header("content-length"), Some(n.to_string().as_str()));
    assert!(head.body.is_empty());

    // A chunk that was never written (all fill values): 404, as Zarr readers expect.
    let missing = get(s.addr, "/zarr/blobs.ome.zarr/0/c/99/99/99").await;
    assert_eq!(missing.status, 404);
    assert!(
        missing.error().contains("no such key"),
        "{}",
        missing.error()
    );
    let dir = get(s.addr, "/zarr/blobs.ome.zarr/0").await;
    assert_eq!(dir.status, 404);
    let nobody = get(s.addr, "/zarr/nobody.ome.zarr/zarr.json").await;
    assert_eq!(nobody.status, 404);
    assert!(nobody.error().contains("nobody"), "{}", nobody.error());
}

#[tokio::test]
async fn nothing_outside_a_published_dataset_can_be_named() {
    let s = start().await;
    std::fs::write(s.root.path().join("secret.txt"), b"not data").unwrap();
    std::fs::create_dir_all(s.root.path().join(".tmp-blobs-1-1")).unwrap();
    std::fs::write(s.root.path().join(".tmp-blobs-1-1/zarr.json"), b"{}").unwrap();
    for path in [
        "/zarr/blobs.ome.zarr/../secret.txt",
        "/zarr/blobs.ome.zarr/%2e%2e/secret.txt",
        "/zarr/blobs.ome.zarr/0/..%2f..%2fsecret.txt",
        "/zarr/blobs.ome.zarr/.hidden",
        "/zarr/blobs.ome.zarr//zarr.json",
        "/zarr/.tmp-blobs-1-1/zarr.json",
        "/zarr/secret.txt",
        "/zarr/..%2fsecret.txt.ome.zarr/zarr.json",
    ] {
        let r = get(s.addr, path).await;
        assert!(
            r.status == 400 || r.status == 404,
            "{path}: {} {}",
            r.status,
            String::from_utf8_lossy(&r.body)
        );
        assert!(
            !String::from_utf8_lossy(&r.body).contains("not data"),
            "{path}"
        );
    }
    std::fs::write(s.root.path().join("blobs.ome.zarr/.hidden"), b"not data").unwrap();
    let r = get(s.addr, "/zarr/blobs.ome.zarr/.hidden").await;
    assert_eq!(r.status, 404);
    let r = get(s.addr, "/zarr/blobs.ome.zarr/0/../../secret.txt").await;
    assert_eq!(r.status, 400, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.error().contains("'..'"), "{}", r.error());
}

#[tokio::test]
async fn the_access_token_guards_the_store_without_redirects() {
    let s = start_with(test_limits(), Some("sesame".into()), true).await;
    let url = "/zarr/blobs.ome.zarr/zarr.json";
    let none = get(s.addr, url).await;
    assert_eq!(none.status, 401);
    let bearer = request(
        s.addr,
        "GET",
        url,
        &[("Authorization", "Bearer sesame")],
        b"",
    )
    .await;
    assert_eq!(bearer.status, 200);
    // A query token is accepted as on the API, not exchanged for a cookie with a redirect (a
    // Zarr client follows keys, not pages).
    let query = get(s.addr, &format!("{url}?token=sesame")).await;
    assert_eq!(query.status, 200);
    assert!(query.header("set-cookie").is_none());
    let wrong = get(s.addr, &format!("{url}?token=open")).await;
    assert_eq!(wrong.status, 401);
}

#[tokio::test]
async fn only_allowed_origins_get_cors_headers() {
    let root = tempfile::tempdir().unwrap();
    common::fill_store(root.path());
    let mut cfg = ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = Demo::Off;
    cfg.limits = test_limits();
    cfg.web_root = None;
    cfg.allow_origins = vec!["http://viewer.example:8080".into()];
    let server = Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    let url = "/zarr/blobs.ome.zarr/zarr.json";
    let allowed = request(
        addr,
        "GET",
        url,
        &[("Origin", "http://viewer.example:8080")],
        b"",
    )
    .await;
    assert_eq!(allowed.status, 200);
    assert_eq!(
        allowed.header("access-control-allow-origin"),
        Some("http://viewer.example:8080")
    );
    assert!(
        allowed
            .header("access-control-expose-headers")
            .is_some_and(|h| h.contains("Content-Range"))
    );
    let other = request(addr, "GET", url, &[("Origin", "http://evil.example")], b"").await;
    assert_eq!(other.status, 200);
    assert!(other.header("access-control-allow-origin").is_none());
}

fn python() -> Option<PathBuf> {
    let p = std::env::var_os("VOLTILE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"));
    let ok = p.exists()
        && std::process::Command::new(&p)
            .args(["-c", "import zarr, numpy, fsspec, aiohttp"])
            .status()
            .is_ok_and(|s| s.success());
    if ok {
        return Some(p);
    }
    assert!(
        std::env::var("VOLTILE_REQUIRE_PYTHON").as_deref() != Ok("1"),
        "VOLTILE_REQUIRE_PYTHON=1 but {} cannot import zarr, numpy, fsspec, aiohttp",
        p.display()
    );
    eprintln!(
        "skipping: no python with zarr and fsspec[http] at {} (run scripts/python-venv.sh)",
        p.display()
    );
    None
}

/// zarr-python opens each dataset over HTTP (fsspec), with the token in a header, and writes
/// every level's array out as raw bytes: they must be the store's own region reads.
#[tokio::test]
async fn zarr_python_reads_the_datasets_over_http() {
    let Some(py) = python() else { return };
    let s = start_with(test_limits(), Some("sesame".into()), true).await;
    let out = tempfile::tempdir().unwrap();
    let script = r#"
import sys, json, zarr, numpy as np
url, out = sys.argv[1], sys.argv[2]
opts = {"headers": {"Authorization": "Bearer sesame"}}
for name in ["blobs", "wave"]:
    g = zarr.open_group(f"{url}/zarr/{name}.ome.zarr", mode="r", storage_options=opts)
    ms = g.attrs["ome"]["multiscales"][0]
    paths = [d["path"] for d in ms["datasets"]]
    for p in paths:
        a = g[p][...]
        np.ascontiguousarray(a).tofile(f"{out}/{name}-{p}.bin")
    with open(f"{out}/{name}.json", "w") as f:
        json.dump({"paths": paths, "shape0": list(g[paths[0]].shape), "dtype": str(g[paths[0]].dtype)}, f)
"#;
    let url = format!("http://{}", s.addr);
    let (py2, out2) = (py.clone(), out.path().to_path_buf());
    let res = tokio::task::spawn_blocking(move || {
        std::process::Command::new(&py2)
            .arg("-c")
            .arg(script)
            .arg(&url)
            .arg(&out2)
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert!(
        res.status.success(),
        "zarr-python failed:\n{}\n{}",
        String::from_utf8_lossy(&res.stdout),
        String::from_utf8_lossy(&res.stderr)
    );
    let store = s.store();
    for name in ["blobs", "wave"] {
        let ds = store.dataset(name).unwrap();
        let info = ds.info().clone();
        let meta: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out.path().join(format!("{name}.json"))).unwrap(),
        )
        .unwrap();
        let paths: Vec<String> = meta["paths"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.as_str().unwrap().to_string())
            .collect();
        assert_eq!(paths.len(), info.levels.len(), "{name}: {meta}");
        let d = info.dims;
        let shape0: Vec<u64> = if info.time_steps > 1 {
            vec![info.time_steps, d.z, d.y, d.x]
        } else {
            vec![d.z, d.y, d.x]
        };
        assert_eq!(meta["shape0"], serde_json::json!(shape0), "{name}");
        for (level, p) in paths.iter().enumerate() {
            let got = std::fs::read(out.path().join(format!("{name}-{p}.bin"))).unwrap();
            let ld = info.levels[level].dims;
            let region = Region::new([0; 3], [ld.x, ld.y, ld.z]);
            let step = (region.voxels() as usize) * info.bytes_per_sample;
            assert_eq!(
                got.len() as u64,
                step as u64 * info.time_steps,
                "{name} {p}"
            );
            for t in 0..info.time_steps {
                let mut want = vec![0u8; step];
                ds.read_region_bytes(level, t, &region, &mut want).unwrap();
                let at = t as usize * step;
                assert!(
                    got[at..at + step] == want[..],
                    "{name} level {p} step {t}: zarr-python's values differ from the store's"
                );
            }
        }
    }
}

/// Every level and step of `name` read through `remote` equals the local store's read.
fn same_everywhere(local: &voltile_store::Store, remote: &voltile_store::Store, name: &str) {
    let (l, r) = (local.dataset(name).unwrap(), remote.dataset(name).unwrap());
    let (li, ri) = (l.info(), r.info());
    assert_eq!(
        serde_json::to_value(li).unwrap(),
        serde_json::to_value(ri).unwrap(),
        "{name}: metadata"
    );
    for (level, lev) in li.levels.iter().enumerate() {
        let d = lev.dims;
        // The whole level and an off-grid box inside it.
        let boxes = [
            Region::new([0; 3], [d.x, d.y, d.z]),
            Region::new(
                [d.x / 3, d.y / 4, d.z / 5],
                [d.x - d.x / 5, d.y - 1, d.z - d.z / 3],
            ),
        ];
        for region in boxes {
            for t in 0..li.time_steps {
                let n = region.voxels() as usize * li.bytes_per_sample;
                let (mut a, mut b) = (vec![0u8; n], vec![1u8; n]);
                l.read_region_bytes(level, t, &region, &mut a).unwrap();
                r.read_region_bytes(level, t, &region, &mut b).unwrap();
                assert!(a == b, "{name} level {level} step {t} {region}");
            }
        }
    }
    assert_eq!(
        serde_json::to_value(l.step_summaries().unwrap()).unwrap(),
        serde_json::to_value(r.step_summaries().unwrap()).unwrap(),
        "{name}: step summaries"
    );
}

/// `Store::open_url` on a server's `/zarr/`: the same names, metadata and voxels as the local
/// store, for plain, time-series and sharded datasets (shards are read by byte ranges), a chunk
/// that was never written reads as zeros on both sides, and changes are refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_remote_store_reads_what_the_server_holds() {
    let s = start_with(test_limits(), Some("sesame".into()), true).await;
    let local = s.store();
    let spec = voltile_formats::synth::SynthSpec::new(
        voltile_formats::synth::SynthKind::Blobs,
        voltile_core::Dims::new(70, 64, 40),
        voltile_core::VoxelType::I16,
    );
    let mut reader = voltile_formats::synth::generator(&spec).unwrap();
    let opts = voltile_store::ImportOptions {
        chunk: 16,
        shard_chunks: Some(2),
        ..voltile_store::ImportOptions::default()
    };
    local
        .import(
            "sharded",
            reader.as_mut(),
            &opts,
            &voltile_store::NoProgress,
        )
        .unwrap();
    assert!(local.info("sharded").unwrap().shard_chunks.is_some());
    // A chunk of blobs' level 0 that is not on disk any more: fill values on both sides.
    let (key, _) = some_chunk(s.root.path(), "blobs", 0);
    std::fs::remove_file(s.root.path().join("blobs.ome.zarr").join(&key)).unwrap();

    let url = format!("http://{}/zarr/", s.addr);
    let addr = s.addr;
    let index = request(
        s.addr,
        "GET",
        "/zarr/",
        &[("Authorization", "Bearer sesame")],
        b"",
    )
    .await;
    assert_eq!(
        index.json(),
        serde_json::json!({"datasets": ["blobs", "sharded", "wave"]})
    );
    tokio::task::spawn_blocking(move || {
        let remote = voltile_store::Store::open_url(&url, Some("sesame".into())).unwrap();
        assert_eq!(remote.url(), Some(url.as_str()));
        assert_eq!(remote.names().unwrap(), local.names().unwrap());
        // The server's address alone means its /zarr/ export.
        let bare = format!("http://{addr}");
        let by_address = voltile_store::Store::open_url(&bare, Some("sesame".into())).unwrap();
        assert_eq!(by_address.url(), Some(url.as_str()));
        assert_eq!(by_address.names().unwrap(), local.names().unwrap());
        assert_eq!(remote.list().unwrap().len(), 3);
        for name in ["blobs", "wave", "sharded"] {
            same_everywhere(&local, &remote, name);
        }
        let err = remote.info("nobody").unwrap_err().to_string();
        assert!(err.contains("nobody"), "{err}");
        let mut reader = voltile_formats::synth::generator(&spec).unwrap();
        let err = remote
            .import("new", reader.as_mut(), &opts, &voltile_store::NoProgress)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("read over HTTP") && err.contains(&url),
            "{err}"
        );
        let err = remote.remove("blobs").unwrap_err().to_string();
        assert!(err.contains("cannot be changed"), "{err}");
        assert!(local.info("blobs").is_ok());

        // An open dataset is reused for REMOTE_RECHECK without asking the server again (a wall
        // rank opens it for every tile of every frame); then the server's change is seen.
        let opened = std::time::Instant::now();
        let before = remote.dataset("sharded").unwrap();
        local.remove("sharded").unwrap();
        let again = remote.dataset("sharded");
        if opened.elapsed() < voltile_store::REMOTE_RECHECK {
            assert_eq!(again.unwrap().info(), before.info(), "reused");
        }
        let err = remote.info("sharded").unwrap_err().to_string();
        assert!(err.contains("sharded") && err.contains(&url), "{err}");
        std::thread::sleep(voltile_store::REMOTE_RECHECK);
        let err = remote.dataset("sharded").unwrap_err().to_string();
        assert!(err.contains("sharded") && err.contains(&url), "{err}");
    })
    .await
    .unwrap();
}

/// A remote store that cannot be read says which URL and why: nothing listening, refused
/// credentials, not a Voltile export, a body cut short, a URL it cannot use.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_remote_store_that_fails_says_why() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = start_with(test_limits(), Some("sesame".into()), true).await;
    // A port with nothing behind it: 1 (tcpmux), outside the ephemeral range, so that no other
    // test's listener can take it meanwhile.
    let dead: std::net::SocketAddr = "127.0.0.1:1".parse().unwrap();
    // A server that promises 100 bytes of every key and sends 10.
    let short = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let short_addr = short.local_addr().unwrap();
    let meta = std::fs::read(s.root.path().join("blobs.ome.zarr/zarr.json")).unwrap();
    tokio::spawn(async move {
        while let Ok((mut c, _)) = short.accept().await {
            let meta = meta.clone();
            tokio::spawn(async move {
                let mut buf = [0u8; 4096];
                let n = c.read(&mut buf).await.unwrap_or(0);
                let req = String::from_utf8_lossy(&buf[..n]).to_string();
                let body: Vec<u8> = if req.starts_with("GET /zarr/blobs.ome.zarr/zarr.json") {
                    meta
                } else {
                    vec![7u8; 10]
                };
                let declared = if body.len() == 10 { 100 } else { body.len() };
                let head = format!(
                    "HTTP/1.1 200 OK\r\nContent-Length: {declared}\r\nConnection: close\r\n\r\n"
                );
                let _ = c.write_all(head.as_bytes()).await;
                let _ = c.write_all(&body).await;
            });
        }
    });
    let addr = s.addr;
    tokio::task::spawn_blocking(move || {
        let err = |url: &str, token: Option<&str>| -> String {
            let store = match voltile_store::Store::open_url(url, token.map(String::from)) {
                Ok(st) => st,
                Err(e) => return e.to_string(),
            };
            match store.info("blobs").and_then(|_| {
                let ds = store.dataset("blobs")?;
                let mut out = vec![0u8; 16 * 16 * 16];
                ds.read_region_bytes(0, 0, &Region::new([0; 3], [16; 3]), &mut out)
            }) {
                Ok(()) => panic!("{url}: no error"),
                Err(e) => e.to_string(),
            }
        };
        let e = err(&format!("http://{dead}/zarr/"), None);
        assert!(
            e.contains(&format!("http://{dead}/zarr/")) && e.contains("reachable"),
            "{e}"
        );
        let e = err(&format!("http://{addr}/zarr/"), Some("wrong"));
        assert!(e.contains("refused the credentials"), "{e}");
        let e = err(&format!("http://{addr}/zarr/"), None);
        assert!(e.contains("refused the credentials"), "{e}");
        let e = err(&format!("http://{addr}/api/"), Some("sesame"));
        assert!(e.contains("blobs"), "{e}");
        let e = err(&format!("http://{short_addr}/zarr/"), None);
        assert!(
            e.contains("/zarr/blobs.ome.zarr/0/zarr.json") && e.contains("cut short"),
            "{e}"
        );
        let e = err("https://example.invalid/zarr/", None);
        assert!(e.contains("https is not supported"), "{e}");
        let e = err(&format!("http://{addr}/zarr/?token=sesame"), None);
        assert!(e.contains("VOLTILE_TOKEN"), "{e}");
    })
    .await
    .unwrap();
}
