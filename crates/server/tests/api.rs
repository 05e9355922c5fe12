//! HTTP API over real sockets: catalog, region bytes against `Dataset::read_region`, compression,
//! histograms and statistics against brute force, isosurfaces, jobs, transfer functions, the
//! OpenAPI document, the access token and bad input.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::io::Read;
use voltile_core::Region;
use voltile_server::Limits;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn list_and_info_match_the_store() {
    let s = start().await;
    let r = get(s.addr, "/api/datasets").await;
    assert_eq!(r.status, 200);
    let names: Vec<String> = r
        .json()
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(names, ["blobs", "wave"]);
    let info = get(s.addr, "/api/datasets/blobs").await.json();
    let truth = s.store().info("blobs").unwrap();
    assert_eq!(info, serde_json::to_value(&truth).unwrap());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn region_bytes_equal_read_region_and_compression_is_negotiated() {
    let s = start().await;
    let store = s.store();
    for (name, level, t, region) in [
        ("blobs", 0usize, 0u64, "3,5,7:37,30,29"),
        ("blobs", 1, 0, "0,0,0:20,18,16"),
        ("wave", 0, 2, "1,2,3:15,14,13"),
    ] {
        let path = format!("/api/datasets/{name}/region?level={level}&t={t}&region={region}");
        let r = get(s.addr, &path).await;
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let reg: Region = region.parse().unwrap();
        let truth = store
            .dataset(name)
            .unwrap()
            .read_region(level, t, &reg)
            .unwrap();
        assert_eq!(r.body, truth.as_bytes(), "{path}");
        let d = reg.dims();
        assert_eq!(
            r.header("x-voltile-dims").unwrap(),
            format!("{},{},{}", d.x, d.y, d.z)
        );
        assert_eq!(
            r.header("x-voltile-dtype").unwrap(),
            truth.voxel_type().name()
        );
        assert_eq!(r.header("x-voltile-region").unwrap(), region);
        assert!(r.header("content-encoding").is_none());

        let g = request(s.addr, "GET", &path, &[("accept-encoding", "gzip")], b"").await;
        assert_eq!(g.header("content-encoding"), Some("gzip"));
        let mut out = Vec::new();
        flate2::read::GzDecoder::new(&g.body[..])
            .read_to_end(&mut out)
            .unwrap();
        assert_eq!(out, truth.as_bytes());

        let z = request(s.addr, "GET", &path, &[("accept-encoding", "zstd")], b"").await;
        assert_eq!(z.header("content-encoding"), Some("zstd"));
        assert_eq!(zstd::decode_all(&z.body[..]).unwrap(), truth.as_bytes());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streamed_regions_equal_read_region() {
    let limits = Limits {
        stream_above_bytes: 1000,
        ..test_limits()
    };
    let s = start_with(limits, None, true).await;
    let store = s.store();
    // Unaligned in z (chunks are 16 deep), several slabs, and a 2-byte type.
    for (name, region) in [("blobs", "1,2,3:79,70,61"), ("wave", "0,0,5:16,16,16")] {
        let path = format!("/api/datasets/{name}/region?region={region}&t=0");
        let r = get(s.addr, &path).await;
        assert_eq!(r.status, 200);
        let reg: Region = region.parse().unwrap();
        let truth = store
            .dataset(name)
            .unwrap()
            .read_region(0, 0, &reg)
            .unwrap();
        assert_eq!(r.body.len(), truth.as_bytes().len());
        assert_eq!(r.body, truth.as_bytes(), "{path}");
        assert_eq!(
            r.header("content-length").unwrap(),
            truth.as_bytes().len().to_string()
        );
    }
    // Encodings: q=0 refuses one; the other is used; still equal.
    let path = "/api/datasets/blobs/region?region=1,2,3:79,70,61";
    let r = request(
        s.addr,
        "GET",
        path,
        &[("accept-encoding", "zstd;q=0, gzip")],
        b"",
    )
    .await;
    assert_eq!(r.header("content-encoding"), Some("gzip"));
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(&r.body[..])
        .read_to_end(&mut out)
        .unwrap();
    let reg: Region = "1,2,3:79,70,61".parse().unwrap();
    assert_eq!(
        out,
        store
            .dataset("blobs")
            .unwrap()
            .read_region(0, 0, &reg)
            .unwrap()
            .as_bytes()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn histograms_and_stats_agree_with_brute_force() {
    let s = start().await;
    let reg: Region = "2,3,4:30,31,28".parse().unwrap();
    let vol = s
        .store()
        .dataset("blobs")
        .unwrap()
        .read_region(0, 0, &reg)
        .unwrap();
    let bytes = vol.as_bytes().to_vec();
    // 1D, 256 bins over 0..256: bin i counts value i exactly.
    let h = get(
        s.addr,
        "/api/datasets/blobs/histogram?level=0&region=2,3,4:30,31,28&bins=256&vmin=0&vmax=256",
    )
    .await;
    assert_eq!(h.status, 200, "{}", String::from_utf8_lossy(&h.body));
    let h = h.json();
    let counts: Vec<u64> = h["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect();
    let mut truth = vec![0u64; 256];
    for &b in &bytes {
        truth[b as usize] += 1;
    }
    assert_eq!(counts, truth);
    assert_eq!(h["total"].as_u64().unwrap(), reg.voxels());
    // 2D: every voxel counted once.
    let h2 = get(
        s.addr,
        "/api/datasets/blobs/histogram?kind=2d&level=0&region=2,3,4:30,31,28&bins=32&gbins=16",
    )
    .await
    .json();
    let sum: u64 = h2["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .sum();
    assert_eq!(
        sum + h2["outside"].as_u64().unwrap() + h2["non_finite"].as_u64().unwrap(),
        reg.voxels()
    );
    assert_eq!(h2["counts"].as_array().unwrap().len(), 32 * 16);
    // PNG pictures.
    for q in ["kind=2d&format=png", "format=png"] {
        let p = get(s.addr, &format!("/api/datasets/blobs/histogram?{q}")).await;
        assert_eq!(p.status, 200);
        assert_eq!(p.header("content-type"), Some("image/png"));
        assert_eq!(&p.body[..8], b"\x89PNG\r\n\x1a\n");
    }
    // Statistics.
    let st = get(s.addr, "/api/datasets/blobs/stats?region=2,3,4:30,31,28").await;
    assert_eq!(st.status, 200);
    let st = st.json();
    assert_eq!(st["count"].as_u64().unwrap(), reg.voxels());
    let min = *bytes.iter().min().unwrap() as f64;
    let max = *bytes.iter().max().unwrap() as f64;
    let mean = bytes.iter().map(|&b| b as f64).sum::<f64>() / bytes.len() as f64;
    assert_eq!(st["min"].as_f64().unwrap(), min);
    assert_eq!(st["max"].as_f64().unwrap(), max);
    assert!((st["mean"].as_f64().unwrap() - mean).abs() < 1e-9 * mean.max(1.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn isosurface_and_isopoints_formats() {
    let s = start().await;
    let g = get(
        s.addr,
        "/api/datasets/blobs/isosurface?value=100&format=glb",
    )
    .await;
    assert_eq!(g.status, 200, "{}", String::from_utf8_lossy(&g.body));
    assert_eq!(&g.body[..4], b"glTF");
    let tris: u64 = g.header("x-voltile-triangles").unwrap().parse().unwrap();
    assert!(tris > 0);
    let p = get(
        s.addr,
        "/api/datasets/blobs/isosurface?value=100&format=ply",
    )
    .await;
    assert!(p.body.starts_with(b"ply"));
    let j = get(
        s.addr,
        "/api/datasets/blobs/isopoints?value=100&format=json",
    )
    .await;
    assert_eq!(j.status, 200);
    assert!(j.json()["count"].as_u64().unwrap() > 0);
    let e = get(s.addr, "/api/datasets/blobs/isosurface").await;
    assert_eq!(e.status, 400);
    assert!(e.error().contains("value"), "{}", e.error());
}

async fn wait_job(addr: std::net::SocketAddr, id: u64) -> serde_json::Value {
    for _ in 0..600 {
        let j = get(addr, &format!("/api/jobs/{id}")).await.json();
        if j["state"] == "done" || j["state"] == "failed" {
            return j;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    panic!("job {id} did not finish");
}

/// Posts a job and polls it every 2 ms until done, checking that its phase and progress never
/// go back and that progress is 1 exactly when done; returns the (phase, progress) seen.
async fn poll_job_to_done(
    addr: std::net::SocketAddr,
    body: &serde_json::Value,
) -> Vec<(usize, f64)> {
    let r = request(
        addr,
        "POST",
        "/api/jobs",
        &[("content-type", "application/json")],
        body.to_string().as_bytes(),
    )
    .await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let first = r.json();
    let id = first["id"].as_u64().unwrap();
    let order = ["queued", "starting", "computing", "finishing", "done"];
    let mut seen: Vec<(usize, f64)> = Vec::new();
    let mut poll = |j: &serde_json::Value| {
        let phase = j["phase"].as_str().unwrap();
        let k = order
            .iter()
            .position(|p| *p == phase)
            .unwrap_or_else(|| panic!("unexpected phase {phase}: {j}"));
        let f = j["progress"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&f), "{j}");
        if let Some(&(k0, f0)) = seen.last() {
            assert!(k >= k0 && f >= f0, "went back: {seen:?} then {j}");
        }
        assert_eq!(f == 1.0, phase == "done", "{j}");
        seen.push((k, f));
        phase == "done"
    };
    poll(&first);
    let t0 = std::time::Instant::now();
    loop {
        let j = get(addr, &format!("/api/jobs/{id}")).await.json();
        assert_ne!(j["state"], "failed", "{j}");
        if poll(&j) {
            assert_eq!(j["state"], "done");
            break;
        }
        assert!(t0.elapsed() < TIMEOUT, "job did not finish: {j}");
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    seen
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn job_progress_is_monotonic_over_its_phases_and_ends_at_one() {
    let s = start().await;
    {
        let store = s.store();
        let spec = voltile_formats::synth::SynthSpec::new(
            voltile_formats::synth::SynthKind::Blobs,
            voltile_core::Dims::new(160, 160, 160),
            voltile_core::VoxelType::U8,
        );
        let mut r = voltile_formats::synth::generator(&spec).unwrap();
        let opts = voltile_store::ImportOptions {
            chunk: 32,
            ..voltile_store::ImportOptions::default()
        };
        store
            .import("big", r.as_mut(), &opts, &voltile_store::NoProgress)
            .unwrap();
    }
    // A gradient streams slab by slab; a resample computes a whole step at once and reports its
    // source reading and computing as well: both move between "starting" (2 %) and
    // "finishing" (95 %). The resample reads level 0 of the gradient (f32, 16 MB) and its result
    // is small (200 kB, written at once), so only progress counted while reading and computing
    // shows between the two.
    // Polling can miss a short compute on a fast machine, so each job gets up to five tries (with
    // the compute unreported, every try would show the 2 % → 95 % jump and the test fails).
    for (op, source, dims) in [
        ("gradient", "big", None),
        ("resample", "big-grad", Some([160, 160, 2])),
    ] {
        let mut tries = Vec::new();
        for i in 0..5 {
            let output = if op == "gradient" {
                "big-grad".to_string()
            } else {
                format!("big-small-{i}")
            };
            let mut body = serde_json::json!({"op": op, "source": source, "output": output, "overwrite": true});
            if let Some(d) = dims {
                body["dims"] = serde_json::json!(d);
            }
            let seen = poll_job_to_done(s.addr, &body).await;
            if seen.iter().any(|&(_, f)| f > 0.02 && f < 0.95) {
                tries.clear();
                break;
            }
            tries.push(seen);
        }
        assert!(
            tries.is_empty(),
            "{op}: no progress between 2 % and 95 % in 5 tries: {tries:?}"
        );
    }
    assert_eq!(s.store().info("big-small-0").unwrap().dims.z, 2);
    assert_eq!(s.store().info("big-grad").unwrap().dims.x, 160);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn derived_datasets_run_as_jobs() {
    let s = start().await;
    let post = |body: serde_json::Value| {
        let addr = s.addr;
        async move {
            request(
                addr,
                "POST",
                "/api/jobs",
                &[("content-type", "application/json")],
                body.to_string().as_bytes(),
            )
            .await
        }
    };
    let r = post(serde_json::json!({"op": "crop", "source": "wave", "output": "wave-crop", "region": "2,3,4:12,13,14"})).await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["id"].as_u64().unwrap();
    let j = wait_job(s.addr, id).await;
    assert_eq!(j["state"], "done", "{j}");
    assert_eq!(j["progress"].as_f64().unwrap(), 1.0);
    let store = s.store();
    let crop = store.dataset("wave-crop").unwrap();
    assert_eq!(crop.info().time_steps, 3);
    let src = store.dataset("wave").unwrap();
    let reg: Region = "2,3,4:12,13,14".parse().unwrap();
    for t in 0..3 {
        let a = crop
            .read_region(0, t, &crop.info().dims.full_region())
            .unwrap();
        let b = src.read_region(0, t, &reg).unwrap();
        assert_eq!(a.as_bytes(), b.as_bytes());
    }
    // Gradient and resample.
    let r = post(serde_json::json!({"op": "gradient", "source": "blobs", "output": "blobs-grad"}))
        .await;
    assert_eq!(r.status, 202);
    let j = wait_job(s.addr, r.json()["id"].as_u64().unwrap()).await;
    assert_eq!(j["state"], "done", "{j}");
    assert_eq!(store.info("blobs-grad").unwrap().voxel_type.name(), "f32");
    let r = post(serde_json::json!({"op": "resample", "source": "blobs", "output": "blobs-small", "dims": [20, 18, 16]})).await;
    assert_eq!(r.status, 202);
    let j = wait_job(s.addr, r.json()["id"].as_u64().unwrap()).await;
    assert_eq!(j["state"], "done", "{j}");
    assert_eq!(
        store.info("blobs-small").unwrap().dims,
        voltile_core::Dims::new(20, 18, 16)
    );
    // Refusals.
    let r = post(serde_json::json!({"op": "crop", "source": "blobs", "output": "wave"})).await;
    assert_eq!(r.status, 409, "{}", r.error());
    let r = post(serde_json::json!({"op": "crop", "source": "nope", "output": "x"})).await;
    assert_eq!(r.status, 404);
    let r = post(serde_json::json!({"op": "crop", "source": "blobs", "output": "x", "region": "0,0,0:99,1,1"})).await;
    assert_eq!(r.status, 422);
    let r = post(serde_json::json!({"op": "explode", "source": "blobs", "output": "x"})).await;
    assert_eq!(r.status, 400);
    let r = post(serde_json::json!({"op": "crop", "source": "blobs", "output": "../evil"})).await;
    assert_eq!(r.status, 400);
    assert_eq!(get(s.addr, "/api/jobs/999999").await.status, 404);
    // Remove.
    let d = request(s.addr, "DELETE", "/api/datasets/blobs-small", &[], b"").await;
    assert_eq!(d.status, 200);
    assert_eq!(get(s.addr, "/api/datasets/blobs-small").await.status, 404);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn transfer_functions_save_and_load() {
    let s = start().await;
    let l = get(s.addr, "/api/tf").await.json();
    assert!(l["presets"].as_array().unwrap().iter().any(|p| p == "hot"));
    let hot = get(s.addr, "/api/tf/hot?dataset=blobs").await;
    assert_eq!(hot.status, 200);
    let mut tf: voltile_core::TransferFunction = serde_json::from_slice(&hot.body).unwrap();
    let vr = s.store().info("blobs").unwrap().value_range;
    assert_eq!(tf.domain, [vr.0, vr.1]);
    tf.name = "mine".into();
    tf.widgets.push(voltile_core::tf::Widget {
        value_range: [10.0, 50.0],
        gradient_range: [0.0, 3.0],
        color: [1.0, 0.5, 0.0],
        opacity: 0.7,
        profile: voltile_core::tf::OpacityProfile::RampUp,
    });
    let put = request(
        s.addr,
        "PUT",
        "/api/tf/mine",
        &[("content-type", "application/json")],
        serde_json::to_string(&tf).unwrap().as_bytes(),
    )
    .await;
    assert_eq!(put.status, 200, "{}", String::from_utf8_lossy(&put.body));
    assert!(s.root.path().join("tf/mine.json").is_file());
    let back: voltile_core::TransferFunction =
        serde_json::from_slice(&get(s.addr, "/api/tf/mine").await.body).unwrap();
    let mut expect = tf.clone();
    expect.validate().unwrap();
    assert_eq!(back, expect);
    let l = get(s.addr, "/api/tf").await.json();
    assert_eq!(l["saved"], serde_json::json!(["mine"]));
    // Invalid names and contents.
    for bad in ["..", ".hidden", "a%2Fb", "x%20y"] {
        let r = request(s.addr, "PUT", &format!("/api/tf/{bad}"), &[], b"{}").await;
        assert_eq!(r.status, 400, "{bad}: {}", String::from_utf8_lossy(&r.body));
    }
    let r = request(
        s.addr,
        "PUT",
        "/api/tf/broken",
        &[],
        br#"{"domain": [1, 0]}"#,
    )
    .await;
    assert_eq!(r.status, 422, "{}", r.error());
    let r = request(s.addr, "PUT", "/api/tf/broken", &[], b"{not json").await;
    assert_eq!(r.status, 400);
    assert!(r.error().contains("PUT /api/tf/broken"), "{}", r.error());
    assert_eq!(get(s.addr, "/api/tf/unknown-thing").await.status, 404);
    let d = request(s.addr, "DELETE", "/api/tf/mine", &[], b"").await;
    assert_eq!(d.status, 200);
    assert_eq!(get(s.addr, "/api/tf/mine").await.status, 404);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_lists_every_route() {
    let s = start().await;
    let doc = get(s.addr, "/api/openapi.json").await.json();
    assert_eq!(doc["openapi"], "3.1.0");
    let expected = [
        ("get", "/api/openapi.json"),
        ("get", "/api/status"),
        ("get", "/api/datasets"),
        ("get", "/api/datasets/{name}"),
        ("delete", "/api/datasets/{name}"),
        ("get", "/api/datasets/{name}/region"),
        ("get", "/api/datasets/{name}/histogram"),
        ("get", "/api/datasets/{name}/stats"),
        ("get", "/api/datasets/{name}/time-stats"),
        ("get", "/api/datasets/{name}/isosurface"),
        ("get", "/api/datasets/{name}/isopoints"),
        ("get", "/api/jobs"),
        ("post", "/api/jobs"),
        ("get", "/api/jobs/{id}"),
        ("get", "/api/jobs/{id}/{file}"),
        ("post", "/api/movies"),
        ("get", "/api/tf"),
        ("get", "/api/tf/{name}"),
        ("put", "/api/tf/{name}"),
        ("delete", "/api/tf/{name}"),
        ("get", "/api/scenes"),
        ("post", "/api/scenes"),
        ("get", "/api/scenes/{id}"),
        ("delete", "/api/scenes/{id}"),
        ("post", "/api/scenes/{id}/events"),
        ("get", "/api/scenes/{id}/frame"),
        ("get", "/api/scenes/{id}/slice"),
        ("get", "/api/scenes/{id}/oblique"),
        ("get", "/api/scenes/{id}/probe"),
        ("get", "/api/scenes/{id}/histogram"),
        ("get", "/api/scenes/{id}/cached-steps"),
        ("get", "/api/walls"),
        ("get", "/api/walls/{name}"),
        ("get", "/api/walls/{name}/tiles/{tile}/frame"),
        ("get", "/ws/scene/{id}"),
    ];
    let paths = doc["paths"].as_object().unwrap();
    let mut count = 0;
    for (m, p) in expected {
        assert!(paths.get(p).and_then(|o| o.get(m)).is_some(), "{m} {p}");
        // Each documented route answers (not the JSON 404 of unknown routes).
        if m == "get" && !p.contains('{') {
            assert_ne!(get(s.addr, p).await.status, 404, "{p}");
        }
    }
    for (_, o) in paths {
        count += o.as_object().unwrap().len();
    }
    assert_eq!(count, expected.len(), "documented routes");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_are_answered_with_json_errors() {
    let limits = Limits {
        max_region_voxels: 50_000,
        max_upload_bytes: 1000,
        ..test_limits()
    };
    let s = start_with(limits, None, true).await;
    let cases: Vec<(&str, &str, u16, &str)> = vec![
        ("GET", "/api/datasets/nope", 404, "nope"),
        ("GET", "/api/datasets/nope/region", 404, "nope"),
        (
            "GET",
            "/api/datasets/blobs/region?region=0,0,0:81,1,1",
            422,
            "outside",
        ),
        (
            "GET",
            "/api/datasets/blobs/region?region=5,5,5:5,6,6",
            422,
            "region",
        ),
        (
            "GET",
            "/api/datasets/blobs/region?region=banana",
            400,
            "region",
        ),
        ("GET", "/api/datasets/blobs/region?level=9", 422, "level 9"),
        ("GET", "/api/datasets/blobs/region?t=3", 422, "time step"),
        ("GET", "/api/datasets/blobs/region?level=x", 400, "level"),
        (
            "GET",
            "/api/datasets/blobs/region",
            413,
            "max_region_voxels",
        ),
        ("GET", "/api/datasets/blobs/histogram?bins=0", 400, "bins"),
        ("GET", "/api/datasets/blobs/histogram?kind=3d", 400, "kind"),
        ("GET", "/api/nothing-here", 404, "no such API route"),
        ("DELETE", "/api/datasets/nope", 404, "nope"),
        ("POST", "/api/datasets", 405, "POST /api/datasets"),
        ("GET", "/api/scenes/zzz", 404, "zzz"),
        ("GET", "/ws/scene/zzz", 404, "zzz"),
    ];
    for (m, p, status, needle) in cases {
        let r = request(s.addr, m, p, &[], b"").await;
        assert_eq!(
            r.status,
            status,
            "{m} {p}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let e = r.error();
        assert!(e.contains(needle), "{m} {p}: {e}");
    }
    // Analyses of the whole dataset read level 0, as the CLI does (streamed when larger than
    // the memory they were given).
    let h = get(s.addr, "/api/datasets/blobs/histogram").await;
    assert_eq!(h.status, 200, "{}", String::from_utf8_lossy(&h.body));
    let h = h.json();
    assert_eq!(h["level"].as_u64().unwrap(), 0);
    assert_eq!(h["total"].as_u64().unwrap(), 80 * 72 * 66);
    // Bodies: malformed, too large.
    let r = request(s.addr, "POST", "/api/jobs", &[], b"{\"op\":").await;
    assert_eq!(r.status, 400);
    assert!(r.error().contains("malformed JSON"), "{}", r.error());
    let big = vec![b' '; 5000];
    let r = request(s.addr, "PUT", "/api/tf/x", &[], &big).await;
    assert_eq!(r.status, 413, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.error().contains("max_upload_bytes"), "{}", r.error());
    let r = request(s.addr, "POST", "/api/scenes", &[], b"{\"dataset\": 3}").await;
    assert_eq!(r.status, 400);
    let r = request(
        s.addr,
        "POST",
        "/api/scenes",
        &[],
        b"{\"dataset\": \"nope\"}",
    )
    .await;
    assert_eq!(r.status, 404);
    // The server still answers.
    assert_eq!(get(s.addr, "/api/datasets").await.status, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_is_required_when_configured() {
    let s = start_with(test_limits(), Some("sesame".into()), true).await;
    let r = get(s.addr, "/api/datasets").await;
    assert_eq!(r.status, 401);
    assert!(r.error().contains("token"));
    let r = request(
        s.addr,
        "GET",
        "/api/datasets",
        &[("authorization", "Bearer wrong")],
        b"",
    )
    .await;
    assert_eq!(r.status, 401);
    let r = request(
        s.addr,
        "GET",
        "/api/datasets",
        &[("authorization", "Bearer sesame")],
        b"",
    )
    .await;
    assert_eq!(r.status, 200);
    assert_eq!(get(s.addr, "/api/datasets?token=sesame").await.status, 200);
    // WebSocket too.
    let id = {
        let r = request(
            s.addr,
            "POST",
            "/api/scenes?token=sesame",
            &[],
            b"{\"dataset\": \"blobs\"}",
        )
        .await;
        assert_eq!(r.status, 201);
        r.json()["id"].as_str().unwrap().to_string()
    };
    let bad = tokio_tungstenite::connect_async(format!("ws://{}/ws/scene/{id}", s.addr)).await;
    assert!(bad.is_err());
    let ok =
        tokio_tungstenite::connect_async(format!("ws://{}/ws/scene/{id}?token=sesame", s.addr))
            .await;
    assert!(ok.is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn non_loopback_bind_generates_a_token() {
    let root = tempfile::tempdir().unwrap();
    let mut cfg = voltile_server::ServerConfig::new("0.0.0.0:0".parse().unwrap(), root.path());
    cfg.demo = voltile_server::Demo::Off;
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let token = server.token().expect("token generated").to_string();
    assert_eq!(token.len(), 32);
    assert!(server.url().contains(&format!("?token={token}")));
    let port = server.local_addr().port();
    tokio::spawn(server.run());
    let addr: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    assert_eq!(get(addr, "/api/status").await.status, 401);
    assert_eq!(
        get(addr, &format!("/api/status?token={token}"))
            .await
            .status,
        200
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_datasets_appear_in_the_background() {
    let root = tempfile::tempdir().unwrap();
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = voltile_server::Demo::IfEmpty;
    cfg.demo_size = 32;
    cfg.web_root = None;
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    // Answering at once.
    assert_eq!(get(addr, "/api/status").await.status, 200);
    let mut names = Vec::new();
    for _ in 0..600 {
        let l = get(addr, "/api/datasets").await.json();
        names = l
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d["name"].as_str().unwrap().to_string())
            .collect();
        if names.len() == 3 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    assert_eq!(names, ["blobs", "seismic", "wave"]);
    let wave = get(addr, "/api/datasets/wave").await.json();
    assert!(wave["time_steps"].as_u64().unwrap() > 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_web_folder_is_served_at_the_root() {
    let root = tempfile::tempdir().unwrap();
    let web = tempfile::tempdir().unwrap();
    std::fs::write(
        web.path().join("index.html"),
        "<!doctype html><title>v</title>",
    )
    .unwrap();
    let mut cfg = voltile_server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), root.path());
    cfg.demo = voltile_server::Demo::Off;
    cfg.web_root = Some(web.path().to_path_buf());
    let server = voltile_server::Server::bind(cfg).await.unwrap();
    let addr = server.local_addr();
    tokio::spawn(server.run());
    let r = get(addr, "/").await;
    assert_eq!(r.status, 200);
    assert!(r.body.starts_with(b"<!doctype html>"));
    assert_eq!(get(addr, "/index.html").await.status, 200);
    let missing = get(addr, "/nope.js").await;
    assert_eq!(missing.status, 404);
    assert!(missing.error().contains("/nope.js"));
    // The API still wins over the folder.
    assert_eq!(get(addr, "/api/datasets").await.status, 200);
}

/// What schemathesis found where the server and its OpenAPI document disagreed (see
/// `crates/cli/tests/schemathesis.rs`): each request here is answered as the document says.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_are_answered_as_the_openapi_document_says() {
    let s = start().await;
    let a = s.addr;
    let id = new_scene(a, "blobs").await;
    let status = |r: &Resp| r.status;
    let post = |path: String, body: &'static str| async move {
        request(a, "POST", &path, &[], body.as_bytes()).await
    };
    // JSON does not tell 3.0 from 3: a whole number written with a fraction is an integer.
    let r = post(
        "/api/scenes".into(),
        r#"{"dataset": "blobs", "events": [{"type": "set-time", "t": 0.0}]}"#,
    )
    .await;
    assert_eq!(status(&r), 201, "{}", r.error());
    // `"copy_of": null` is no copy, as an absent field: taken, and so documented (schemathesis
    // found the document refusing what the server took).
    let r = post("/api/scenes".into(), r#"{"copy_of": null, "events": []}"#).await;
    assert_eq!(status(&r), 201, "{}", r.error());
    let doc = get(a, "/api/openapi.json").await.json();
    let plain = &doc["components"]["schemas"]["NewScene"]["oneOf"][0];
    assert_eq!(plain["properties"]["copy_of"]["type"], "null", "{plain}");
    let r = post(
        format!("/api/scenes/{id}/events"),
        r#"{"type": "move-lens", "delta": [1.0, 0, -1e0]}"#,
    )
    .await;
    assert_eq!(status(&r), 200, "{}", r.error());
    // ... but an integer beyond i64 is not clamped into it.
    let r = post(
        format!("/api/scenes/{id}/events"),
        r#"{"type": "move-lens", "delta": [-9223372036854775809, 0, 0]}"#,
    )
    .await;
    assert_eq!(status(&r), 400, "{}", r.error());
    // The preset names GET /api/tf lists are the names set-preset takes.
    let presets = get(a, "/api/tf").await.json()["presets"].clone();
    for p in presets.as_array().unwrap() {
        let body = format!(r#"{{"type": "set-preset", "preset": {p}}}"#);
        let r = request(
            a,
            "POST",
            &format!("/api/scenes/{id}/events"),
            &[],
            body.as_bytes(),
        )
        .await;
        assert_eq!(status(&r), 200, "{p}: {}", r.error());
    }
    // A GET of the WebSocket route without the handshake: 426 Upgrade Required.
    let r = get(a, &format!("/ws/scene/{id}")).await;
    assert_eq!(status(&r), 426, "{}", r.error());
    assert_eq!(r.header("upgrade"), Some("websocket"));
    // Every parameter is checked, whether or not the request uses it.
    let cases: Vec<(String, u16)> = vec![
        (format!("/api/scenes/{id}/probe?voxel=1,1,1&width=0"), 400),
        (format!("/api/scenes/{id}/probe?voxel=1,1,1&opacity=2"), 400),
        (format!("/api/scenes/{id}/slice?axis=z&window=-1"), 400),
        (
            format!(
                "/api/scenes/{id}/oblique?center=1,1,1&normal=0,0,1&up=0,1,0&extent=10&window=0"
            ),
            400,
        ),
        ("/api/tf/grayscale?dataset=blobs&domain=x".into(), 400),
        ("/api/tf/grayscale?domain=0,1&dataset=..".into(), 400),
        // Out of their documented bounds: refused, not clamped.
        (format!("/api/scenes/{id}/slice?axis=z&width=0"), 400),
        (format!("/api/scenes/{id}/slice?axis=z&width=5000"), 400),
        (format!("/api/scenes/{id}/frame?width=0"), 400),
        // Well-formed but impossible: 422.
        (
            format!("/api/scenes/{id}/frame?width=8&height=8&tile=0,0,0,0"),
            422,
        ),
        (format!("/api/scenes/{id}/probe"), 422),
        (
            format!("/api/scenes/{id}/probe?x=20&y=1&width=10&height=10"),
            422,
        ),
        (
            format!("/api/scenes/{id}/oblique?center=1,1,1&normal=0,0,0&up=0,1,0&extent=10"),
            422,
        ),
        (format!("/api/scenes/{id}/histogram?gmin=5"), 422),
        ("/api/datasets/blobs/histogram?vmin=5".into(), 422),
        ("/api/tf/grayscale?domain=1,1".into(), 422),
        ("/api/datasets/blobs/stats?region=1,1,1:1,2,2".into(), 422),
    ];
    for (path, want) in cases {
        let r = get(a, &path).await;
        assert_eq!(status(&r), want, "GET {path}: {}", r.error());
    }
    let r = post(
        "/api/jobs".into(),
        r#"{"op": "crop", "source": "blobs", "output": "blobs", "overwrite": true}"#,
    )
    .await;
    assert_eq!(status(&r), 422, "{}", r.error());
    assert!(r.error().contains("differ"), "{}", r.error());
}

/// Per-step statistics: the stored level-0 ones for a series, each step equal to the
/// statistics route's answer for that step; a level asked for is computed, equal to the
/// statistics route at that level; a level the dataset lacks is 422.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn time_statistics_agree_with_the_statistics_of_each_step() {
    let s = start().await;
    let a = s.addr;
    let levels = get(a, "/api/datasets/wave").await.json()["levels"]
        .as_array()
        .unwrap()
        .len();
    for level in [None, Some(levels - 1)] {
        let q = level.map_or(String::new(), |l| format!("?level={l}"));
        let r = get(a, &format!("/api/datasets/wave/time-stats{q}")).await;
        assert_eq!(r.status, 200, "{}", r.error());
        let j = r.json();
        assert_eq!(j["time_steps"], 3);
        assert_eq!(j["level"], level.unwrap_or(0));
        let steps = j["steps"].as_array().unwrap();
        assert_eq!(steps.len(), 3);
        for (t, st) in steps.iter().enumerate() {
            let one = get(
                a,
                &format!(
                    "/api/datasets/wave/stats?t={t}&level={}",
                    level.unwrap_or(0)
                ),
            )
            .await
            .json();
            for k in ["count", "min", "max"] {
                assert_eq!(st[k], one[k], "{k} of step {t} at {level:?}");
            }
            for k in ["mean", "std"] {
                let (x, y) = (st[k].as_f64().unwrap(), one[k].as_f64().unwrap());
                assert!(
                    (x - y).abs() <= 1e-9 * y.abs().max(1.0),
                    "{k} of step {t}: {x} vs {y}"
                );
            }
        }
    }
    let r = get(a, "/api/datasets/wave/time-stats?level=99").await;
    assert_eq!(r.status, 422, "{}", r.error());
    assert_eq!(get(a, "/api/datasets/nope/time-stats").await.status, 404);
}
