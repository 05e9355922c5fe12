//! What the wall tests share: a small stored dataset, saved scenes (perspective and
//! orthographic, with a lens and a clip plane), wall files, and the independent truth: the
//! rectangle of one `voltile render` of the whole virtual frame.
#![allow(dead_code)]

#[path = "../serve_common/mod.rs"]
mod serve_common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use voltile_protocol::{SceneEvent, SceneState};

pub fn voltile() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_voltile"));
    c.env_remove("VOLTILE_STORE").env_remove("RUST_LOG");
    c
}

/// Runs `voltile` and asserts that it succeeded.
pub fn ok(args: &[&str]) -> Output {
    let out = voltile().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "voltile {} failed:\n{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A temporary folder with a store holding the 64×56×48 blobs dataset `b`.
pub struct Data {
    pub dir: tempfile::TempDir,
    pub store: PathBuf,
}

pub fn data() -> Data {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let raw = dir.path().join("b.raw");
    ok(&["generate", "blobs", "--dims", "64x56x48", "-o", s(&raw)]);
    ok(&[
        "import",
        s(&raw),
        "--dims",
        "64x56x48",
        "--dtype",
        "u8",
        "--name",
        "b",
        "--store",
        s(&store),
        "--chunk",
        "16",
        "--spacing",
        "1,1.25,1",
    ]);
    Data { dir, store }
}

/// Writes a scene of `b` as the server saves it (`{"id", "rev", "state"}`): a lens shown at
/// level 0 over a level-1 context, a clip plane, an orbited camera, orthographic when asked.
pub fn scene(d: &Data, name: &str, orthographic: bool) -> PathBuf {
    let store = voltile_store::Store::open(&d.store).unwrap();
    let i = store.info("b").unwrap();
    let mut st = SceneState::for_dataset(&i.name, i.dims, i.spacing, i.time_steps, i.value_range);
    let events = r#"[
        {"type":"set-preset","preset":"hot"},
        {"type":"set-levels","context":{"kind":"fixed","level":1},"lens":{"kind":"fixed","level":0}},
        {"type":"set-lens","region":{"min":[16,12,10],"max":[44,40,34]}},
        {"type":"set-clip-planes","planes":[{"point":[32,36,24],"normal":[0.6,0,-0.8]}]},
        {"type":"orbit","dx_degrees":25,"dy_degrees":-10}
    ]"#;
    let events: Vec<SceneEvent> = serde_json::from_str(events).unwrap();
    for e in &events {
        st.apply(e).unwrap();
    }
    if orthographic {
        st.camera = st.camera.orthographic(80.0);
    }
    assert!(st.lens.is_some() && !st.clip_planes.is_empty());
    let path = d.dir.path().join(format!("{name}.json"));
    let doc = serde_json::json!({"id": name, "rev": 7, "state": st});
    std::fs::write(&path, doc.to_string()).unwrap();
    path
}

/// Writes a scene of `b` without a lens or clip planes (what a sort-last render can draw):
/// the `hot` preset, shaded, an orbited camera.
pub fn plain_scene(d: &Data, name: &str) -> PathBuf {
    let store = voltile_store::Store::open(&d.store).unwrap();
    let i = store.info("b").unwrap();
    let mut st = SceneState::for_dataset(&i.name, i.dims, i.spacing, i.time_steps, i.value_range);
    let events = r#"[
        {"type":"set-preset","preset":"hot"},
        {"type":"set-lens","region":null},
        {"type":"orbit","dx_degrees":35,"dy_degrees":-15}
    ]"#;
    let events: Vec<SceneEvent> = serde_json::from_str(events).unwrap();
    for e in &events {
        st.apply(e).unwrap();
    }
    assert!(st.lens.is_none() && st.clip_planes.is_empty());
    let path = d.dir.path().join(format!("{name}.json"));
    let doc = serde_json::json!({"id": name, "rev": 3, "state": st});
    std::fs::write(&path, doc.to_string()).unwrap();
    path
}

/// Writes a wall file.
pub fn wall_file(d: &Data, name: &str, text: &str) -> PathBuf {
    let path = d.dir.path().join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// An RGBA image.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl Image {
    pub fn read(path: &Path) -> Image {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut r = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgba);
        buf.truncate(info.buffer_size());
        Image {
            width: info.width,
            height: info.height,
            rgba: buf,
        }
    }

    /// The `w` × `h` rectangle at (`x`, `y`).
    pub fn crop(&self, x: u32, y: u32, w: u32, h: u32) -> Image {
        let mut rgba = Vec::new();
        for row in y..y + h {
            let start = ((row * self.width + x) * 4) as usize;
            rgba.extend_from_slice(&self.rgba[start..start + (w * 4) as usize]);
        }
        Image {
            width: w,
            height: h,
            rgba,
        }
    }

    pub fn pixel(&self, x: u32, y: u32) -> [u8; 4] {
        let i = ((y * self.width + x) * 4) as usize;
        [
            self.rgba[i],
            self.rgba[i + 1],
            self.rgba[i + 2],
            self.rgba[i + 3],
        ]
    }

    /// Pixels brighter than the background somewhere.
    pub fn lit(&self) -> usize {
        self.rgba
            .chunks(4)
            .filter(|p| p[..3].iter().any(|&c| c > 40))
            .count()
    }
}

/// One `voltile render --scene` of the whole `w` × `h` virtual frame.
pub fn render_full(d: &Data, scene: &Path, w: u32, h: u32) -> Image {
    let out = d.dir.path().join(format!(
        "full-{}-{w}x{h}.png",
        scene.file_stem().unwrap().to_string_lossy()
    ));
    ok(&[
        "render",
        "--scene",
        s(scene),
        "--size",
        &format!("{w}x{h}"),
        "-o",
        s(&out),
        "--store",
        s(&d.store),
    ]);
    Image::read(&out)
}

/// A grid wall: `columns` × `rows` tiles of `tw` × `th` with mullions `mx`, `my`, in `mode`.
pub fn grid(columns: u32, rows: u32, tw: u32, th: u32, mx: u32, my: u32, mode: &str) -> String {
    format!(
        "[grid]\ncolumns = {columns}\nrows = {rows}\ntile_width = {tw}\ntile_height = {th}\nmullion_x = {mx}\nmullion_y = {my}\nmode = \"{mode}\"\n"
    )
}

/// Asserts that every tile of a grid wall's frames equals its rectangle of `full`, and that
/// the tiles show different parts of a picture that is not blank. Returns the tiles compared.
pub fn assert_grid_stitches(
    frames: &Path,
    full: &Image,
    (columns, rows, tw, th, mx, my): (u32, u32, u32, u32, u32, u32),
) -> usize {
    assert_eq!(
        (full.width, full.height),
        (
            columns * tw + (columns - 1) * mx,
            rows * th + (rows - 1) * my
        )
    );
    assert!(
        full.lit() > (full.width * full.height / 20) as usize,
        "the picture is blank"
    );
    let mut seen = Vec::new();
    for r in 0..rows {
        for c in 0..columns {
            let folder = frames.join(format!("tile-r{r}c{c}"));
            // Only the presented frame is there: the file written before the swap barrier
            // was renamed to it.
            let names: Vec<String> = std::fs::read_dir(&folder)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            assert_eq!(names, ["frame_0000.png"], "in {}", folder.display());
            let tile = Image::read(&folder.join("frame_0000.png"));
            let (x, y) = (c * (tw + mx), r * (th + my));
            let expected = full.crop(x, y, tw, th);
            assert!(
                tile == expected,
                "tile r{r}c{c} differs from the full frame's {tw}×{th} at ({x}, {y})"
            );
            seen.push(tile);
        }
    }
    // Guard against a vacuous pass: the tiles are not all the same picture.
    assert!(seen.windows(2).any(|w| w[0] != w[1]), "all tiles are alike");
    seen.len()
}

/// Asserts that every tile of a grid wall's frame `frame` equals its rectangle of `full`.
pub fn assert_grid_frame_stitches(
    frames: &Path,
    frame: u64,
    full: &Image,
    (columns, rows, tw, th, mx, my): (u32, u32, u32, u32, u32, u32),
) {
    for r in 0..rows {
        for c in 0..columns {
            let path = frames.join(format!("tile-r{r}c{c}/frame_{frame:04}.png"));
            let (x, y) = (c * (tw + mx), r * (th + my));
            assert!(
                Image::read(&path) == full.crop(x, y, tw, th),
                "{} differs from the full frame's {tw}×{th} at ({x}, {y})",
                path.display()
            );
        }
    }
}

/// A `voltile serve` of a store on a free loopback port, killed on drop.
pub use serve_common::Served as Server;

/// Serves `store`, once it says where it listens (at most a minute).
pub fn serve(store: &Path) -> Server {
    let mut c = serve_common::serve_command(store, &[]);
    c.stderr(std::process::Stdio::null());
    serve_common::start(c)
}

/// Status and JSON body of one request to `addr` (`body`: a JSON request body).
pub fn http(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, serde_json::Value) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(std::time::Duration::from_secs(60)))
        .unwrap();
    let body = body.unwrap_or("");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let text = String::from_utf8_lossy(&all);
    let (head, rest) = text.split_once("\r\n\r\n").unwrap();
    let status = head[9..12].parse().unwrap();
    // The body may be chunked: the JSON is between the first '{' and the last '}'.
    let json = match (rest.find('{'), rest.rfind('}')) {
        (Some(a), Some(b)) => serde_json::from_str(&rest[a..=b]).unwrap_or_default(),
        _ => serde_json::Value::Null,
    };
    (status, json)
}

/// A scene of `b` on the server (the perspective scene of [`scene`]'s events), with its id
/// and revision.
pub fn served_scene(server: &Server) -> (String, u64) {
    let body = r#"{"dataset": "b", "events": [
        {"type":"set-preset","preset":"hot"},
        {"type":"set-levels","context":{"kind":"fixed","level":1},"lens":{"kind":"fixed","level":0}},
        {"type":"set-lens","region":{"min":[16,12,10],"max":[44,40,34]}},
        {"type":"set-clip-planes","planes":[{"point":[32,36,24],"normal":[0.6,0,-0.8]}]},
        {"type":"orbit","dx_degrees":25,"dy_degrees":-10}
    ]}"#;
    let (status, v) = http(&server.addr, "POST", "/api/scenes", Some(body));
    assert!(status == 200 || status == 201, "{status} {v}");
    let id = v["id"].as_str().unwrap().to_string();
    let (_, v) = http(&server.addr, "GET", &format!("/api/scenes/{id}"), None);
    (id, v["rev"].as_u64().unwrap())
}

/// Saves the server's scene `id` as a file (`GET /api/scenes/ID`), for `voltile render`.
pub fn save_served_scene(d: &Data, server: &Server, id: &str) -> (PathBuf, u64) {
    let (status, v) = http(&server.addr, "GET", &format!("/api/scenes/{id}"), None);
    assert_eq!(status, 200, "{v}");
    let path = d.dir.path().join(format!("served-{id}.json"));
    std::fs::write(&path, v.to_string()).unwrap();
    (path, v["rev"].as_u64().unwrap())
}

/// The `(revision, frame)` lines `wall rank R/N: presented revision V as frame F` of each
/// rank in `log`, in order.
pub fn presented_by_rank(log: &str, ranks: usize) -> Vec<Vec<(u64, u64)>> {
    let mut out = vec![Vec::new(); ranks];
    for line in log.lines() {
        let Some(rest) = line.strip_prefix("wall rank ") else {
            continue;
        };
        let Some((rank, rest)) = rest.split_once('/') else {
            continue;
        };
        let Some((_, rest)) = rest.split_once(": presented revision ") else {
            continue;
        };
        let mut words = rest.split(' ');
        let rev: u64 = words.next().unwrap().parse().unwrap();
        let frame: u64 = words.nth(2).unwrap().parse().unwrap();
        out[rank.parse::<usize>().unwrap()].push((rev, frame));
    }
    out
}
