//! `voltile wall` under real OpenMPI (`mpirun`, ranks oversubscribed on the test machine),
//! built with the `mpi` feature (`cargo test --features voltile/mpi --test wall_mpi`): the
//! master broadcasts the scene, each rank renders its own tiles, and the stitched tiles equal
//! one `voltile render` of the virtual frame bit for bit; every rank logs the revision it
//! presented; a rank count that does not match the wall stops every rank with one error.
//! Sort-last rendering (`voltile render --distributed`) at 2, 4 and 8 ranks equals the
//! single-process render with early termination off within one level per channel, each rank
//! holding only its brick; a rank that dies or hangs while the others composite ends the job
//! with its rank named, never a hang.
#![cfg(feature = "mpi")]
#![allow(clippy::unwrap_used)]

mod wall_common;

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wall_common::*;

/// A running `mpirun -np N voltile ARGS`, its output (stdout and stderr, line by line) collected
/// as it comes; on drop, or when it outlives a wait, mpirun and every process under it are
/// killed (a hung job fails the test instead of hanging it).
struct Job {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    what: String,
}

fn start(np: usize, args: &[&str]) -> Job {
    start_with(np, args, &[])
}

/// [`start`] with more environment variables (`VOLTILE_FAULT` for the test build's faults).
fn start_with(np: usize, args: &[&str], env: &[(&str, &str)]) -> Job {
    let mut child = Command::new("mpirun")
        .args(["-np", &np.to_string(), env!("CARGO_BIN_EXE_voltile")])
        .args(args)
        .envs(env.iter().copied())
        .env_remove("VOLTILE_STORE")
        .env_remove("RUST_LOG")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_rmaps_base_oversubscribe", "1")
        // Containers often forbid the cross-memory attach of shared-memory transfers.
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("mpirun (OpenMPI) must be installed: apt-get install openmpi-bin libopenmpi-dev");
    let lines = Arc::new(Mutex::new(Vec::new()));
    let out: Box<dyn Read + Send> = Box::new(child.stdout.take().unwrap());
    let err: Box<dyn Read + Send> = Box::new(child.stderr.take().unwrap());
    for pipe in [out, err] {
        let lines = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                lines.lock().unwrap().push(line);
            }
        });
    }
    Job {
        child,
        lines,
        what: format!("mpirun -np {np} voltile {}", args.join(" ")),
    }
}

impl Job {
    fn log(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    /// Waits until `done` holds for the output so far, at most `limit`.
    fn wait_for(&mut self, what: &str, limit: Duration, done: impl Fn(&str) -> bool) {
        let deadline = Instant::now() + limit;
        while !done(&self.log()) {
            let ended = self.child.try_wait().unwrap().is_some();
            if ended || Instant::now() > deadline {
                // The last lines may still be on their way.
                std::thread::sleep(Duration::from_millis(200));
                if done(&self.log()) {
                    return;
                }
                panic!("{}: {what} never came:\n{}", self.what, self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for the job's end, at most `limit`: its status and its whole output.
    fn finish(mut self, limit: Duration) -> (ExitStatus, String) {
        let deadline = Instant::now() + limit;
        let status = loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                break st;
            }
            if Instant::now() > deadline {
                kill_tree(self.child.id());
                panic!("{} hung:\n{}", self.what, self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        // The readers end with the pipes.
        let deadline = Instant::now() + Duration::from_secs(5);
        while Arc::strong_count(&self.lines) > 1 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        (status, self.log())
    }
}

impl Drop for Job {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            kill_tree(self.child.id());
            let _ = self.child.wait();
        }
    }
}

/// `pid` and every process below it (from `/proc`), children first.
fn process_tree(pid: u32) -> Vec<u32> {
    let parents: Vec<(u32, u32)> = std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(|p| {
            let stat = std::fs::read_to_string(format!("/proc/{p}/stat")).ok()?;
            // pid (comm) state ppid …: the command may hold spaces and parentheses.
            let after = &stat[stat.rfind(')')? + 2..];
            Some((p, after.split(' ').nth(1)?.parse().ok()?))
        })
        .collect();
    let mut tree = vec![pid];
    let mut i = 0;
    while i < tree.len() {
        let p = tree[i];
        tree.extend(parents.iter().filter(|(_, pp)| *pp == p).map(|(c, _)| *c));
        i += 1;
    }
    tree.reverse();
    tree
}

fn signal(pid: u32, sig: &str) {
    let _ = Command::new("kill")
        .args([sig, &pid.to_string()])
        .stderr(Stdio::null())
        .status();
}

fn kill_tree(pid: u32) {
    for p in process_tree(pid) {
        signal(p, "-KILL");
    }
}

/// The output of a job that must have failed, without a panic.
fn failed(out: &Output) -> String {
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{log}");
    assert!(!log.contains("panicked"), "{log}");
    log
}

/// `mpirun -np N voltile ARGS` to its end (at most five minutes).
fn mpirun(np: usize, args: &[&str]) -> Output {
    let (status, log) = start(np, args).finish(Duration::from_secs(300));
    Output {
        status,
        stdout: Vec::new(),
        stderr: log.into_bytes(),
    }
}

#[test]
fn ranks_render_their_tiles_and_the_wall_equals_the_single_render() {
    let d = data();
    // A 2×2 wall with mullions, one rank per tile, perspective.
    let persp = scene(&d, "persp", false);
    let g = (2, 2, 48, 36, 6, 4);
    let wall = wall_file(&d, "2x2", &grid(2, 2, 48, 36, 6, 4, "mono"));
    let frames = d.dir.path().join("mpi-2x2");
    let args = [
        "wall",
        s(&wall),
        "--scene-file",
        s(&persp),
        "--frames",
        s(&frames),
        "--store",
        s(&d.store),
    ];
    let out = mpirun(4, &args);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    let full = render_full(&d, &persp, 2 * 48 + 6, 2 * 36 + 4);
    assert_eq!(assert_grid_stitches(&frames, &full, g), 4);
    // Every rank presented revision 7 (the scene file's), each its own tile.
    for (rank, tile) in ["r0c0", "r0c1", "r1c0", "r1c1"].iter().enumerate() {
        let line =
            format!("wall rank {rank}/4: presented revision 7 as frame 0000 (tiles: {tile})");
        assert!(log.contains(&line), "no {line:?} in\n{log}");
    }

    // A 3×1 wall, orthographic, on two ranks: rank 1 drives two tiles.
    let ortho = scene(&d, "ortho", true);
    let text = format!(
        "{}[mapping]\nr0c0 = 0\nr0c1 = 1\nr0c2 = 1\n",
        grid(3, 1, 30, 64, 5, 0, "mono")
    );
    let wall = wall_file(&d, "3x1", &text);
    let frames = d.dir.path().join("mpi-3x1");
    let args = [
        "wall",
        s(&wall),
        "--scene-file",
        s(&ortho),
        "--frames",
        s(&frames),
        "--store",
        s(&d.store),
    ];
    let out = mpirun(2, &args);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("wall rank 1/2: presented revision 7 as frame 0000 (tiles: r0c1, r0c2)"),
        "{log}"
    );
    let full = render_full(&d, &ortho, 3 * 30 + 2 * 5, 64);
    assert_eq!(
        assert_grid_stitches(&frames, &full, (3, 1, 30, 64, 5, 0)),
        3
    );
}

/// Several ranks per tile: each renders a strip of the tile's rows and sends it to the tile's
/// first rank, which presents the picture put together. Mono, top-bottom and anaglyph tiles,
/// a rank that helps two tiles and a rank that displays one tile and helps another: every
/// tile equals the tile that one process renders whole, and the mono tile equals its
/// rectangle of one render of the virtual frame, bit for bit.
#[test]
fn ranks_that_share_a_tile_render_it_in_strips_and_it_equals_the_whole_tile() {
    let d = data();
    let persp = scene(&d, "persp", false);
    let text = r#"
[stereo]
eye_separation = 0.05

[[tile]]
id = "a"
width = 40
height = 33
x = 0
y = 0

[[tile]]
id = "b"
width = 40
height = 34
x = 46
y = 0
mode = "top-bottom"

[[tile]]
id = "c"
width = 86
height = 20
x = 0
y = 40
mode = "anaglyph"

[mapping]
a = [0, 1, 2]
b = [2, 1]
c = [1, 0]
"#;
    let wall = wall_file(&d, "strips", text);
    let run = |np: usize, dir: &str| {
        let frames = d.dir.path().join(dir);
        let args = [
            "wall",
            s(&wall),
            "--scene-file",
            s(&persp),
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
        ];
        let out = mpirun(np, &args);
        let log = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{log}");
        (frames, log)
    };
    let (strips, log) = run(3, "strips-3");
    let (whole, _) = run(1, "strips-1");
    for line in [
        "wall rank 0/3: presented revision 7 as frame 0000 (tiles: a; strips of: c)",
        "wall rank 1/3: presented revision 7 as frame 0000 (tiles: c; strips of: a, b)",
        "wall rank 2/3: presented revision 7 as frame 0000 (tiles: b; strips of: a)",
    ] {
        assert!(log.contains(line), "no {line:?} in\n{log}");
    }
    for id in ["a", "b", "c"] {
        let path = |dir: &std::path::Path| dir.join(format!("tile-{id}/frame_0000.png"));
        let (got, expected) = (Image::read(&path(&strips)), Image::read(&path(&whole)));
        assert!(expected.lit() > 50, "tile {id} is blank");
        assert!(
            got == expected,
            "tile {id} rendered in strips differs from the whole tile"
        );
    }
    let full = render_full(&d, &persp, 86, 60);
    assert!(Image::read(&strips.join("tile-a/frame_0000.png")) == full.crop(0, 0, 40, 33));

    // A rank that cannot render its strip sends why; the tile's display rank fails with it,
    // and every rank stops with an error: none waits for a strip that will not come.
    let frames = d.dir.path().join("strips-fault");
    let args = [
        "wall",
        s(&wall),
        "--scene-file",
        s(&persp),
        "--frames",
        s(&frames),
        "--store",
        s(&d.store),
    ];
    let fault = [("VOLTILE_FAULT", "wall:rank-1-loses-its-data")];
    let (status, log) = start_with(3, &args, &fault).finish(Duration::from_secs(60));
    assert!(!status.success(), "{log}");
    for line in [
        "error: rank 1: fault wall:rank-1-loses-its-data: no data",
        "error: rank 0, tile \"a\": the strip of rank 1: rank 1: fault wall:rank-1-loses-its-data: no data",
        "error: rank 2, tile \"b\": the strip of rank 1: rank 1: fault",
    ] {
        assert!(log.contains(line), "no {line:?} in\n{log}");
    }
    assert!(
        !log.contains("panicked") && !log.contains("presented"),
        "{log}"
    );
}

#[test]
fn a_rank_count_that_does_not_match_the_wall_stops_every_rank() {
    let d = data();
    let scene = scene(&d, "persp", false);
    let wall = wall_file(&d, "2x2", &grid(2, 2, 16, 16, 0, 0, "mono"));
    let frames = d.dir.path().join("never");
    let out = mpirun(
        3,
        &[
            "wall",
            s(&wall),
            "--scene-file",
            s(&scene),
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
        ],
    );
    let log = failed(&out);
    let expected = "2x2.toml: the wall is driven by 4 ranks (its `ranks`, or its mapping's highest rank + 1), but this job has 3";
    assert_eq!(
        log.matches(expected).count(),
        3,
        "one error per rank expected in\n{log}"
    );
    assert!(!frames.exists(), "a refused wall presented frames");
}

/// The wall follows a served scene: the master attaches to its WebSocket, a client sends 200
/// events, and at every present index all four ranks presented the same revision; the last
/// present is the server's final state at full quality, equal to one `voltile render` of it.
#[test]
fn four_ranks_present_the_same_revision_across_200_events_from_a_websocket_client() {
    let d = data();
    let server = serve(&d.store);
    let (id, rev0) = served_scene(&server);
    const EVENTS: u64 = 200;
    let last = rev0 + EVENTS;
    let g = (2, 2, 48, 36, 6, 4);
    let wall = wall_file(&d, "2x2", &grid(2, 2, 48, 36, 6, 4, "mono"));
    let frames = d.dir.path().join("live");
    let url = format!("ws://{}/ws/scene/{id}", server.addr);
    let last_s = last.to_string();
    let mut job = start(
        4,
        &[
            "wall",
            s(&wall),
            "--scene",
            &url,
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
            "--exit-after-revision",
            &last_s,
        ],
    );
    // Every rank shows the scene as it is before the first event.
    job.wait_for("the first presents", Duration::from_secs(120), |log| {
        (0..4).all(|r| log.contains(&format!("wall rank {r}/4: presented revision {rev0} ")))
    });

    // The master reports each frame's stage times to the server: the scene shows them for
    // all four ranks, under the wall's name (within a second or so of a present).
    let start_wait = std::time::Instant::now();
    loop {
        let (code, scene) = http(&server.addr, "GET", &format!("/api/scenes/{id}"), None);
        assert_eq!(code, 200, "{scene}");
        if let Some(w) = scene["walls"].as_array().and_then(|w| w.first()) {
            let st = &w["status"];
            assert_eq!(st["wall"], "2x2", "{scene}");
            let ranks = st["ranks"].as_array().unwrap();
            assert_eq!(ranks.len(), 4, "{scene}");
            for (r, t) in ranks.iter().enumerate() {
                assert_eq!(t["rank"].as_u64(), Some(r as u64));
                assert!(t["render_ms"].as_f64().is_some_and(|v| v >= 0.0), "{t}");
            }
            break;
        }
        assert!(
            start_wait.elapsed() < Duration::from_secs(30),
            "no wall status on the server: {scene}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    // A viewer's edits: orbits, zooms, lens moves and presets, each sent once the server has
    // broadcast the one before.
    let (mut ws, _) = tungstenite::connect(&url).unwrap();
    let welcome = ws.read().unwrap();
    assert!(welcome.to_text().unwrap().contains("\"welcome\""));
    for i in 0..EVENTS {
        let ev = match i % 10 {
            3 => r#"{"type":"zoom","factor":1.02}"#.to_string(),
            5 => format!(
                r#"{{"type":"move-lens","delta":[{},0,0]}}"#,
                if i % 20 == 5 { 1 } else { -1 }
            ),
            7 => format!(
                r#"{{"type":"set-preset","preset":"{}"}}"#,
                if i % 20 == 7 { "grayscale" } else { "hot" }
            ),
            _ => r#"{"type":"orbit","dx_degrees":1.5,"dy_degrees":0.5}"#.to_string(),
        };
        ws.send(tungstenite::Message::text(ev)).unwrap();
        let want = format!("\"rev\":{}", rev0 + i + 1);
        loop {
            let m = ws.read().unwrap();
            let t = m.to_text().unwrap_or("");
            assert!(!t.contains("\"type\":\"error\""), "event {i} refused: {t}");
            if t.contains(&want) {
                break;
            }
        }
    }
    let (status, log) = job.finish(Duration::from_secs(300));
    assert!(status.success(), "{log}");
    assert!(!log.contains("panicked"), "{log}");

    // The swap barrier: the same revision at every present index on every rank.
    let by_rank = presented_by_rank(&log, 4);
    let master = &by_rank[0];
    for (r, seq) in by_rank.iter().enumerate() {
        assert_eq!(
            seq, master,
            "rank {r} presented otherwise than rank 0:\n{log}"
        );
    }
    let revs: Vec<u64> = master.iter().map(|&(rev, _)| rev).collect();
    assert_eq!(revs.first(), Some(&rev0), "{log}");
    assert_eq!(revs.last(), Some(&last), "{log}");
    assert!(revs.windows(2).all(|w| w[0] <= w[1]), "{revs:?}");
    let mut distinct = revs.clone();
    distinct.dedup();
    eprintln!(
        "{} presents of {} distinct revisions for {EVENTS} events",
        revs.len(),
        distinct.len()
    );
    let frames_seen: Vec<u64> = master.iter().map(|&(_, f)| f).collect();
    assert_eq!(frames_seen, (0..master.len() as u64).collect::<Vec<_>>());

    // The master's timings log: one line per present, with every rank's stages.
    let timings = std::fs::read_to_string(frames.join("wall-timings.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = timings
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), master.len());
    for (l, &(rev, frame)) in lines.iter().zip(master) {
        assert_eq!(
            (l["rev"].as_u64(), l["frame"].as_u64()),
            (Some(rev), Some(frame))
        );
        let ranks = l["ranks"].as_array().unwrap();
        assert_eq!(ranks.len(), 4);
        for (r, t) in ranks.iter().enumerate() {
            assert_eq!(t["rank"].as_u64(), Some(r as u64));
            for k in ["read_ms", "render_ms", "encode_ms", "sync_ms", "present_ms"] {
                assert!(t[k].as_f64().is_some_and(|v| v >= 0.0), "{k} of {t}");
            }
        }
    }
    let final_line = lines.last().unwrap();
    assert_eq!(final_line["refined"], true, "{final_line}");

    // The last frame is the server's final state, as one render of the virtual frame shows it.
    let (saved, rev) = save_served_scene(&d, &server, &id);
    assert_eq!(rev, last);
    let full = render_full(&d, &saved, 2 * 48 + 6, 2 * 36 + 4);
    assert!(full.lit() > 100, "the picture is blank");
    let (_, frame) = *master.last().unwrap();
    assert_grid_frame_stitches(&frames, frame, &full, g);
}

/// A master that cannot reach its server stops every rank with one error, before anything is
/// rendered.
#[test]
fn a_server_that_does_not_answer_stops_every_rank() {
    let d = data();
    let wall = wall_file(&d, "2x1", &grid(2, 1, 16, 16, 0, 0, "mono"));
    let frames = d.dir.path().join("never");
    // A port nobody listens on: 1 (tcpmux), outside the ephemeral range. (A port bound and
    // released here could be taken at once by OpenMPI's own TCP transport, which then got the
    // wall's handshake: the test failed that way once.)
    let port = 1;
    let url = format!("http://127.0.0.1:{port}/?scene=abc");
    let out = mpirun(
        2,
        &[
            "wall",
            s(&wall),
            "--scene",
            &url,
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
        ],
    );
    let log = failed(&out);
    let master = format!(
        "error: cannot attach to the scene at ws://127.0.0.1:{port}/ws/scene/abc: connecting to 127.0.0.1:{port}: "
    );
    assert_eq!(log.matches(&master).count(), 1, "{log}");
    assert!(
        log.contains("error: rank 0 could not start; rank 1 stops too"),
        "{log}"
    );
    assert!(!frames.exists(), "a refused wall presented frames");
}

/// The pid each rank logs at its start.
fn rank_pid(log: &str, rank: usize, ranks: usize) -> u32 {
    let prefix = format!("wall rank {rank}/{ranks}: started, pid ");
    log.lines()
        .find_map(|l| l.strip_prefix(&prefix))
        .and_then(|p| p.trim().parse().ok())
        .unwrap_or_else(|| panic!("no pid of rank {rank} in\n{log}"))
}

/// A wall attached to a served scene, all four ranks having presented its first revision.
fn live_wall(d: &Data, server: &Server, extra: &[&str]) -> (Job, String, u64) {
    let (id, rev0) = served_scene(server);
    let wall = wall_file(d, "2x2", &grid(2, 2, 24, 18, 2, 2, "mono"));
    let frames = d.dir.path().join(format!("live-{id}"));
    let url = format!("http://{}/?scene={id}", server.addr);
    let mut args = vec![
        "wall",
        s(&wall),
        "--scene",
        &url,
        "--frames",
        s(&frames),
        "--store",
        s(&d.store),
    ];
    args.extend_from_slice(extra);
    let mut job = start(4, &args);
    job.wait_for("the first presents", Duration::from_secs(120), |log| {
        (0..4).all(|r| log.contains(&format!("wall rank {r}/4: presented revision {rev0} ")))
    });
    (job, id, rev0)
}

/// A rank killed while the wall runs ends the job within seconds, with the dead rank named
/// (by `mpirun`, which ends the others at once); a rank that stops answering is named by the
/// master, which ends the job after its rank timeout. Nothing hangs.
#[test]
fn a_dead_or_stopped_rank_is_named_and_the_wall_ends() {
    let d = data();
    let server = serve(&d.store);

    // Killed.
    let (job, _, _) = live_wall(&d, &server, &[]);
    let pid = rank_pid(&job.log(), 2, 4);
    signal(pid, "-KILL");
    let (status, log) = job.finish(Duration::from_secs(30));
    assert!(!status.success(), "{log}");
    assert!(!log.contains("panicked"), "{log}");
    // OpenMPI 4.1 names the rank (its PID field reads 0).
    assert!(
        log.contains("mpirun noticed that process rank 2 with PID")
            && log.contains("exited on signal 9 (Killed)"),
        "{log}"
    );

    // Stopped (SIGSTOP: alive, but it never answers): the next event's frame finds it.
    let (job, id, _) = live_wall(&d, &server, &["--rank-timeout", "2"]);
    let pid = rank_pid(&job.log(), 2, 4);
    signal(pid, "-STOP");
    let (st, v) = http(
        &server.addr,
        "POST",
        &format!("/api/scenes/{id}/events"),
        Some(r#"{"type":"orbit","dx_degrees":10,"dy_degrees":0}"#),
    );
    assert_eq!(st, 200, "{v}");
    let (status, log) = job.finish(Duration::from_secs(60));
    signal(pid, "-KILL");
    assert!(!status.success(), "{log}");
    assert!(!log.contains("panicked"), "{log}");
    assert!(
        log.contains("rank 2 did not answer the master within"),
        "the master did not name rank 2:\n{log}"
    );
}

/// The largest difference of two images of one size, per channel.
fn max_channel_difference(a: &Image, b: &Image) -> u8 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    a.rgba
        .iter()
        .zip(&b.rgba)
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

/// The bytes of volume the frame line of a sort-last render says each rank holds at most.
fn held_bytes(log: &str) -> u64 {
    let at = log
        .find("at most ")
        .unwrap_or_else(|| panic!("no frame line in\n{log}"));
    log[at + 8..]
        .split(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no byte count in\n{log}"))
}

/// `mpirun -np N voltile render --distributed` at 2, 4 and 8 ranks (radix-k in one round,
/// and at 8 ranks also in rounds of 2 and of 4 then 2) writes the image of one
/// `voltile render --no-early-termination` with the same options, within one level per
/// channel (the bricks sample in their own voxel coordinates and "over" is associated
/// otherwise: not bit for bit), at oblique angles, unshaded and shaded (two voxels of ghost
/// layer for the gradients), perspective; every rank holds only its brick: the largest
/// volume a rank holds shrinks with the rank count.
#[test]
fn sort_last_renders_equal_the_single_process_render_at_2_4_8_ranks() {
    let d = data();
    let cases: [(&str, &[&str]); 2] = [
        ("unshaded", &["--camera", "az=37,el=23,dist=1.5"]),
        (
            "shaded",
            &[
                "--camera",
                "az=212,el=-31,dist=1.7",
                "--shade",
                "--samples-per-voxel",
                "1.5",
            ],
        ),
    ];
    for (name, opts) in cases {
        let single = d.dir.path().join(format!("single-{name}.png"));
        let mut args = vec!["render", "b", "--size", "200x150", "--store", s(&d.store)];
        args.extend_from_slice(opts);
        let mut one = args.clone();
        one.extend_from_slice(&["--no-early-termination", "-o", s(&single)]);
        ok(&one);
        let truth = Image::read(&single);
        let visible = truth
            .rgba
            .chunks(4)
            .filter(|p| p[..3].iter().any(|&c| c > 40))
            .count();
        eprintln!("{name}: {visible} pixels visible");
        assert!(
            visible > 2000,
            "{name}: the image shows little ({visible} pixels)"
        );
        let mut held = Vec::new();
        // Radix-k in one round (the default up to 8 ranks), in rounds of 2 (binary swap) and
        // in a round of 4 then one of 2.
        for (np, radix) in [(2, "8"), (4, "8"), (8, "8"), (8, "2"), (8, "4")] {
            let out_png = d.dir.path().join(format!("sort-last-{name}-{np}.png"));
            let mut dist = args.clone();
            dist.extend_from_slice(&["--distributed", "--radix", radix, "-o", s(&out_png)]);
            let out = mpirun(np, &dist);
            let log = String::from_utf8_lossy(&out.stderr).into_owned();
            assert!(out.status.success(), "{log}");
            assert!(
                log.contains(&format!("sort-last over {np} rank(s), level 0 (64×56×48)")),
                "{log}"
            );
            let got = Image::read(&out_png);
            let diff = max_channel_difference(&truth, &got);
            assert!(
                diff <= 1,
                "{name}, {np} ranks, radix {radix}: differs by {diff} levels\n{log}"
            );
            held.push(held_bytes(&log));
        }
        // A 64×56×48 u8 level is 172 032 bytes of samples; a rank's brick with its ghost
        // layer holds a fraction of it that halves (nearly) with each doubling of the ranks.
        assert!(held[0] < 172_032 * 2 / 3, "{held:?}");
        assert!(
            held[1] < held[0] * 2 / 3 && held[2] < held[1] * 2 / 3,
            "{held:?}"
        );
        assert!(held[3] == held[2] && held[4] == held[2], "{held:?}");
    }
    // The early termination the single-process render has by default is what differs.
    let et = d.dir.path().join("single-et.png");
    ok(&[
        "render",
        "b",
        "--size",
        "200x150",
        "--store",
        s(&d.store),
        "--camera",
        "az=37,el=23",
        "-o",
        s(&et),
    ]);
    let unshaded = Image::read(&d.dir.path().join("sort-last-unshaded-2.png"));
    assert!(max_channel_difference(&Image::read(&et), &unshaded) > 1);
}

/// `voltile wall --distributed`: a 2×2 wall with mullions on 4 ranks, each rank rendering its
/// brick for every tile and the bricks composited onto each tile's display rank. Every tile
/// equals its rectangle of one sort-last render of the whole virtual frame by a job of one
/// (which `sort_last_renders_equal_the_single_process_render_at_2_4_8_ranks` ties to the
/// single-process render), within one level per channel; a scene with a lens, and a job of
/// three ranks, are refused on every rank with the reason, and no tile is presented.
#[test]
fn a_distributed_wall_composites_every_tile_onto_its_display_rank() {
    let d = data();
    let plain = plain_scene(&d, "plain");
    let (tw, th, mx, my) = (48, 36, 6, 4);
    let wall = wall_file(&d, "2x2-dist", &grid(2, 2, tw, th, mx, my, "mono"));
    // `voltile wall WALL --distributed` on `np` ranks, its frames in a folder of `name`.
    let distributed_wall = |np: usize, wall: &Path, scene: &Path, name: &str| {
        let frames = d.dir.path().join(name);
        let args = [
            "wall",
            s(wall),
            "--scene-file",
            s(scene),
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
            "--distributed",
        ];
        (mpirun(np, &args), frames)
    };
    let (out, frames) = distributed_wall(4, &wall, &plain, "mpi-dist");
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{log}");
    let (fw, fh) = (2 * tw + mx, 2 * th + my);
    let truth_png = d.dir.path().join("dist-full.png");
    let size = format!("{fw}x{fh}");
    let out = mpirun(
        1,
        &[
            "render",
            "--scene",
            s(&plain),
            "--size",
            &size,
            "--store",
            s(&d.store),
            "--distributed",
            "-o",
            s(&truth_png),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let full = Image::read(&truth_png);
    assert!(full.lit() > (fw * fh / 20) as usize, "the picture is blank");
    let mut tiles = Vec::new();
    for (rank, (r, c)) in [(0, 0), (0, 1), (1, 0), (1, 1)].into_iter().enumerate() {
        let id = format!("r{r}c{c}");
        let line = format!("wall rank {rank}/4: presented revision 3 as frame 0000 (tiles: {id})");
        assert!(log.contains(&line), "no {line:?} in\n{log}");
        let tile = Image::read(&frames.join(format!("tile-{id}/frame_0000.png")));
        let want = full.crop(c * (tw + mx), r * (th + my), tw, th);
        let diff = max_channel_difference(&want, &tile);
        assert!(diff <= 1, "tile {id} differs by {diff} levels\n{log}");
        tiles.push(tile);
    }
    // The tiles show different parts of the picture.
    assert!(tiles.windows(2).all(|t| t[0] != t[1]));

    let lens = scene(&d, "lens", false);
    let (out, frames) = distributed_wall(4, &wall, &lens, "mpi-dist-lens");
    let log = failed(&out);
    assert!(log.contains("lens"), "{log}");
    assert!(!frames.join("tile-r0c0/frame_0000.png").exists(), "{log}");

    // Three ranks cannot split the volume into a kd tree of bricks: refused with why.
    let wall3 = wall_file(&d, "3x1-dist", &grid(3, 1, 30, 40, 0, 0, "mono"));
    let (out, frames) = distributed_wall(3, &wall3, &plain, "mpi-dist-3");
    let log = failed(&out);
    assert!(log.contains("power of two"), "{log}");
    assert!(!frames.join("tile-r0c0/frame_0000.png").exists(), "{log}");
}

/// A rank that dies after the ranks met, while the others composite, ends the job (mpirun
/// names it); one that hangs there is named by its partner after --rank-timeout and the job
/// is aborted. Neither leaves a rank waiting: both jobs end, non-zero, within a minute. A
/// lens the sort-last render cannot draw is refused on every rank before anything is read.
#[test]
fn a_rank_that_dies_or_hangs_while_compositing_ends_the_job_with_its_rank_named() {
    let d = data();
    let out_png = d.dir.path().join("never.png");
    let args = [
        "render",
        "b",
        "--size",
        "120x90",
        "--store",
        s(&d.store),
        "--distributed",
        "--rank-timeout",
        "2",
        "-o",
        s(&out_png),
    ];
    let dies = [("VOLTILE_FAULT", "sort-last:rank-3-dies-compositing")];
    let (status, log) = start_with(4, &args, &dies).finish(Duration::from_secs(60));
    assert!(!status.success(), "{log}");
    assert!(
        log.contains("fault point sort-last:rank-3-dies-compositing reached"),
        "{log}"
    );
    assert!(
        log.contains("rank 3"),
        "mpirun names the rank that died:\n{log}"
    );
    assert!(!log.contains("panicked"), "{log}");

    let hangs = [("VOLTILE_FAULT", "sort-last:rank-1-hangs-compositing")];
    let start_at = Instant::now();
    let (status, log) = start_with(4, &args, &hangs).finish(Duration::from_secs(60));
    assert!(!status.success(), "{log}");
    // Every other rank waits on rank 1 in the one round of direct send; the first to give
    // up names it.
    assert!(
        [0, 2, 3].iter().any(|r| log.contains(&format!(
            "error: rank {r}: rank 1 did not answer within 2.0 s (killed, stopped or hung); the job stops"
        ))),
        "{log}"
    );
    assert!(!log.contains("panicked"), "{log}");
    assert!(start_at.elapsed() < Duration::from_secs(60));
    assert!(!out_png.exists(), "a failed job wrote its image");

    let lens = scene(&d, "lens", false);
    let out = mpirun(
        2,
        &[
            "render",
            "--scene",
            s(&lens),
            "--store",
            s(&d.store),
            "--distributed",
            "-o",
            s(&out_png),
        ],
    );
    let log = failed(&out);
    assert!(log.contains("the scene's lens cannot be shown"), "{log}");
}
