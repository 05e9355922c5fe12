//! Movies as server jobs (`POST /api/movies`, `GET /api/jobs/{id}/{file}`) over a real server:
//! the MP4's frame count, size and duration as ffprobe reads them, byte ranges of it, the saved
//! keyframe file read back by the keyframe parser, a preview's size and rate, and every bad
//! request refused with the field or limit it broke. Needs ffmpeg / ffprobe (the test command
//! installs Debian's); without them the test is skipped unless `VOLTILE_REQUIRE_FFMPEG` is set.
#![allow(clippy::unwrap_used)]

mod common;

use common::{Resp, get, new_scene, post_json, request, start};
use serde_json::json;
use std::net::SocketAddr;
use std::process::Command;

fn have_ffmpeg() -> bool {
    let found = ["ffmpeg", "ffprobe"].iter().all(|t| {
        Command::new(t)
            .arg("-version")
            .output()
            .is_ok_and(|o| o.status.success())
    });
    if !found {
        assert!(
            std::env::var_os("VOLTILE_REQUIRE_FFMPEG").is_none(),
            "ffmpeg / ffprobe not found and VOLTILE_REQUIRE_FFMPEG is set"
        );
        eprintln!("skipped: ffmpeg / ffprobe not found (apt-get install ffmpeg)");
    }
    found
}

/// ffprobe's reading of an MP4: (frames counted, width, height, duration in seconds).
fn probe(bytes: &[u8]) -> (u64, u32, u32, f64) {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("m.mp4");
    std::fs::write(&file, bytes).unwrap();
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args([
            "-show_entries",
            "stream=nb_read_frames,width,height,duration",
        ])
        .args(["-of", "json"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let st = &v["streams"][0];
    let num = |k: &str| st[k].as_str().unwrap().parse::<f64>().unwrap();
    (
        num("nb_read_frames") as u64,
        st["width"].as_u64().unwrap() as u32,
        st["height"].as_u64().unwrap() as u32,
        num("duration"),
    )
}

async fn post_movie(addr: SocketAddr, body: serde_json::Value) -> Resp {
    post_json(addr, "/api/movies", &body).await
}

async fn wait_done(addr: SocketAddr, id: u64) -> serde_json::Value {
    for _ in 0..1200 {
        let j = get(addr, &format!("/api/jobs/{id}")).await.json();
        if j["state"] == "done" || j["state"] == "failed" {
            return j;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    panic!("movie job {id} did not finish");
}

/// Two keyframes of the scene's own camera, a quarter turn apart about +z.
async fn orbit_keys(addr: SocketAddr, scene: &str) -> serde_json::Value {
    let st = get(addr, &format!("/api/scenes/{scene}")).await.json()["state"].clone();
    let cam = st["camera"].clone();
    let mut turned = cam.clone();
    let (e, t) = (&cam["eye"], &cam["target"]);
    let d = [
        e[0].as_f64().unwrap() - t[0].as_f64().unwrap(),
        e[1].as_f64().unwrap() - t[1].as_f64().unwrap(),
    ];
    turned["eye"][0] = json!(t[0].as_f64().unwrap() - d[1]);
    turned["eye"][1] = json!(t[1].as_f64().unwrap() + d[0]);
    json!([{"time": 0.0, "camera": cam}, {"time": 1.0, "camera": turned, "tf": "hot"}])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_movie_job_renders_its_keyframes_into_an_mp4_beside_its_keyframe_file() {
    if !have_ffmpeg() {
        return;
    }
    let s = start().await;
    let scene = new_scene(s.addr, "blobs").await;
    let keys = orbit_keys(s.addr, &scene).await;
    let r = post_movie(
        s.addr,
        json!({"scene": scene, "keys": keys, "width": 64, "height": 48, "fps": 10}),
    )
    .await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let job = r.json();
    assert_eq!(job["op"], "movie");
    assert_eq!(job["source"], "blobs");
    let id = job["id"].as_u64().unwrap();
    let done = wait_done(s.addr, id).await;
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["progress"], 1.0);
    let url = done["downloads"]["movie.mp4"].as_str().unwrap().to_string();
    assert_eq!(url, format!("/api/jobs/{id}/movie.mp4"));

    let mp4 = get(s.addr, &url).await;
    assert_eq!(mp4.status, 200);
    assert_eq!(mp4.header("content-type"), Some("video/mp4"));
    let (frames, w, h, seconds) = probe(&mp4.body);
    assert_eq!((frames, w, h), (10, 64, 48));
    assert!((seconds - 1.0).abs() < 0.05, "{seconds} s");
    // A <video> element seeks with ranges.
    let part = request(s.addr, "GET", &url, &[("range", "bytes=4-99")], b"").await;
    assert_eq!(part.status, 206);
    assert_eq!(part.body, mp4.body[4..100]);
    // As a browser asks: the file as stored, never re-encoded (a compressed body would not be
    // the bytes its ranges address).
    let encodings = ("accept-encoding", "gzip, deflate, br, zstd");
    for (status, range) in [(200, None), (206, Some(("range", "bytes=0-")))] {
        let headers: Vec<(&str, &str)> = std::iter::once(encodings).chain(range).collect();
        let got = request(s.addr, "GET", &url, &headers, b"").await;
        assert_eq!(got.status, status);
        assert_eq!(got.header("content-encoding"), None);
        assert_eq!(got.body, mp4.body);
    }

    // The keyframes, saved as the keyframe file `voltile movie` reads.
    let keys = get(s.addr, done["downloads"]["keys.toml"].as_str().unwrap()).await;
    assert_eq!(keys.status, 200);
    let text = String::from_utf8(keys.body).unwrap();
    let file = voltile_view::movie::parse_keyframes(std::path::Path::new("keys.toml"), &text)
        .unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(file.scene.as_deref(), Some(scene.as_str()));
    assert_eq!(file.dataset.as_deref(), Some("blobs"));
    assert_eq!(file.keys.len(), 2);
    assert!(text.contains("64x48, 10 fps, 10 frames"), "{text}");
    // The PNG frames are not kept on the server once the MP4 holds them.
    let dir = s.root.path().join("movies").join(format!("job-{id}"));
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["keys.toml", "movie.mp4"]);

    // A preview: small, slow and quick.
    let keys = orbit_keys(s.addr, &scene).await;
    let r = post_movie(
        s.addr,
        json!({"scene": scene, "keys": keys, "width": 1920, "height": 1080, "fps": 30, "preview": true}),
    )
    .await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let id = r.json()["id"].as_u64().unwrap();
    let done = wait_done(s.addr, id).await;
    assert_eq!(done["state"], "done", "{done}");
    let mp4 = get(s.addr, done["downloads"]["movie.mp4"].as_str().unwrap()).await;
    let (frames, w, h, _) = probe(&mp4.body);
    assert_eq!((frames, w, h), (12, 480, 270));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_movie_requests_are_refused_naming_what_is_wrong() {
    if !have_ffmpeg() {
        return;
    }
    let s = start().await;
    let scene = new_scene(s.addr, "blobs").await;
    let keys = orbit_keys(s.addr, &scene).await;
    let refused = |body: serde_json::Value, status: u16, words: &'static str| {
        let addr = s.addr;
        async move {
            let r = post_movie(addr, body.clone()).await;
            assert_eq!(
                r.status,
                status,
                "{body}: {}",
                String::from_utf8_lossy(&r.body)
            );
            let e = r.error();
            assert!(e.contains(words), "{body}: {e:?} lacks {words:?}");
        }
    };
    refused(json!({"scene": "s999", "keys": keys}), 404, "s999").await;
    let mut odd = keys.clone();
    odd[0]["fov"] = json!(40);
    refused(json!({"scene": scene, "keys": odd}), 422, "key[0].fov").await;
    let mut back = keys.clone();
    back[1]["time"] = json!(0.0);
    refused(json!({"scene": scene, "keys": back}), 422, "key[1].time").await;
    let mut outside = keys.clone();
    outside[1]["lens"] = json!({"min": [0, 0, 0], "max": [500, 10, 10]});
    refused(json!({"scene": scene, "keys": outside}), 422, "key[1]").await;
    refused(
        json!({"scene": scene, "keys": keys, "duration": 3600.0}),
        413,
        "max_movie_frames",
    )
    .await;
    refused(
        json!({"scene": scene, "keys": keys, "width": 65, "height": 48}),
        422,
        "even",
    )
    .await;
    refused(
        json!({"scene": scene, "keys": keys, "width": 8192, "height": 8192}),
        413,
        "max_image_pixels",
    )
    .await;
    refused(json!({"scene": scene, "keys": []}), 422, "no [[key]]").await;
    let r = post_movie(s.addr, json!({"scene": scene, "keys": keys, "sound": true})).await;
    assert_eq!(r.status, 400, "{}", r.error());

    // A movie still rendering offers nothing yet; a crop job offers no movie; an unknown file
    // is not offered.
    let r = post_movie(
        s.addr,
        json!({"scene": scene, "keys": keys, "width": 64, "height": 48, "duration": 30.0}),
    )
    .await;
    assert_eq!(r.status, 202);
    let id = r.json()["id"].as_u64().unwrap();
    let early = get(s.addr, &format!("/api/jobs/{id}/movie.mp4")).await;
    assert_eq!(early.status, 409, "{}", early.error());
    assert!(early.error().contains("still"), "{}", early.error());
    let crop = post_json(
        s.addr,
        "/api/jobs",
        &json!({"op": "crop", "source": "wave", "output": "wave-c", "region": "0,0,0:4,4,4"}),
    )
    .await;
    assert_eq!(crop.status, 202);
    let cid = crop.json()["id"].as_u64().unwrap();
    assert_eq!(wait_done(s.addr, cid).await["state"], "done");
    let none = get(s.addr, &format!("/api/jobs/{cid}/movie.mp4")).await;
    assert_eq!(none.status, 404, "{}", none.error());
    assert_eq!(
        get(s.addr, &format!("/api/jobs/{cid}/frames.zip"))
            .await
            .status,
        404
    );
    assert_eq!(get(s.addr, "/api/jobs/424242/movie.mp4").await.status, 404);
}
