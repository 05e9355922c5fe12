//! What the wall tests share: a small stored dataset, saved scenes (perspective and
//! orthographic, with a lens and a clip plane), wall files, and the independent truth: the
//! rectangle of one `voltile render` of the whole virtual frame.
#![allow(dead_code)]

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
            let tile = Image::read(&frames.join(format!("tile-r{r}c{c}/frame_0000.png")));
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
