//! The wall file (TOML): its schema and its validation into a [`Wall`].
//!
//! A display is written in one of two forms, and both become the same list of tiles:
//!
//! - `[grid]`: `columns` × `rows` tiles of `tile_width` × `tile_height` pixels with `mullion_x`
//!   / `mullion_y` pixels hidden between neighbours (or the mullions in millimetres,
//!   `mullion_x_mm`, with the tile's physical size `tile_width_mm` / `tile_height_mm`, as a
//!   monitor's data sheet gives them). Tile ids are `r<row>c<column>`, row by row.
//! - `[[tile]]`: a list of tiles, each with an `id`, its pixel size `width` × `height` and its
//!   place in the wall: `x`, `y` in pixels of the virtual frame, or `x_mm`, `y_mm` with its
//!   physical size `width_mm` × `height_mm` (converted with the wall's pixel pitch).
//!
//! `ranks` (the job's rank count), `[mapping]` (tile id → rank, or a list of ranks that
//! render the tile in strips, the first presenting it), `[stereo]` (`eye_separation`,
//! `focal_distance`) and `[output]` (`kind = "png"` or `"window"`, `fullscreen`) are shared by
//! both; a listed tile may name its own `output` and its window's `screen_x`, `screen_y`. Every error names the
//! file and the field ([`WallError::Field`]).

use crate::WallError;
use crate::layout::{Output, Screen, StereoMode, Tile, Wall};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use voltile_core::camera::PixelRect;
use voltile_protocol::StereoSpec;
use voltile_render::{MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE};

/// Relative difference in pixel pitch tolerated between the tiles of a physical layout.
const PITCH_TOLERANCE: f64 = 0.01;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WallFile {
    ranks: Option<i64>,
    grid: Option<GridFile>,
    #[serde(default)]
    tile: Vec<TileFile>,
    mapping: Option<BTreeMap<String, toml::Value>>,
    stereo: Option<StereoFile>,
    output: Option<OutputFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    columns: i64,
    rows: i64,
    tile_width: i64,
    tile_height: i64,
    mullion_x: Option<i64>,
    mullion_y: Option<i64>,
    tile_width_mm: Option<f64>,
    tile_height_mm: Option<f64>,
    mullion_x_mm: Option<f64>,
    mullion_y_mm: Option<f64>,
    mode: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TileFile {
    id: String,
    width: i64,
    height: i64,
    x: Option<i64>,
    y: Option<i64>,
    x_mm: Option<f64>,
    y_mm: Option<f64>,
    width_mm: Option<f64>,
    height_mm: Option<f64>,
    mode: Option<String>,
    output: Option<String>,
    screen_x: Option<i64>,
    screen_y: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StereoFile {
    eye_separation: Option<f64>,
    focal_distance: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct OutputFile {
    kind: Option<String>,
    fullscreen: Option<bool>,
}

/// A wall's name: its file's stem (`walls/2x2.toml` is `2x2`), as `voltile serve --wall` and a
/// wall's status on the server call it; `None` for a path without one.
pub fn wall_name(path: &Path) -> Option<String> {
    path.file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .map(str::to_string)
}

/// Reads and validates a wall file.
pub fn read_wall(path: &Path) -> Result<Wall, WallError> {
    let text = std::fs::read_to_string(path).map_err(|source| WallError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_wall(path, &text)
}

/// Parses and validates the text of a wall file; `path` names it in errors.
pub fn parse_wall(path: &Path, text: &str) -> Result<Wall, WallError> {
    let file: WallFile = toml::from_str(text).map_err(|e| WallError::Syntax {
        path: path.to_path_buf(),
        why: e.to_string().trim_end().to_string(),
    })?;
    Checker {
        path: path.to_path_buf(),
    }
    .wall(file)
}

/// Validation with the file's name at hand.
struct Checker {
    path: PathBuf,
}

/// A window's place as the file gives it (`Ok`: `screen_x`, `screen_y`), or `Err` of the
/// tile's place in the virtual frame, to be placed among the tiles ([`Screen::Auto`]).
type ScreenPlace = Result<(i64, i64), (u32, u32)>;

/// A tile placed in pixels, before the frame is moved to the origin.
struct Placed {
    id: String,
    field: String,
    x: i64,
    y: i64,
    width: u32,
    height: u32,
    mode: StereoMode,
    /// Its output, when the tile names one (else the wall's).
    output: Option<String>,
    /// Its window's place on its X screen: given (a listed tile's `screen_x`, `screen_y`), or
    /// `Err` of its place among the tiles ([`Screen::Auto`]), before the frame is moved to the
    /// origin.
    screen: Result<(i64, i64), (i64, i64)>,
}

impl Checker {
    fn bad(&self, field: impl Into<String>, why: impl Into<String>) -> WallError {
        WallError::Field {
            path: self.path.clone(),
            field: field.into(),
            why: why.into(),
        }
    }

    fn wall(&self, file: WallFile) -> Result<Wall, WallError> {
        let placed = match (file.grid, file.tile.is_empty()) {
            (Some(g), true) => self.grid(g)?,
            (None, false) => self.list(file.tile)?,
            (Some(_), false) => {
                return Err(self.bad(
                    "grid",
                    "give the display either as [grid] or as [[tile]] entries, not both",
                ));
            }
            (None, true) => {
                return Err(self.bad(
                    "grid",
                    "the file describes no display: add a [grid] table or [[tile]] entries",
                ));
            }
        };
        // The virtual frame is the bounding box of the tiles, moved to the origin.
        let x0 = placed.iter().map(|t| t.x).min().unwrap_or(0);
        let y0 = placed.iter().map(|t| t.y).min().unwrap_or(0);
        let x1 = placed
            .iter()
            .map(|t| t.x + t.width as i64)
            .max()
            .unwrap_or(0);
        let y1 = placed
            .iter()
            .map(|t| t.y + t.height as i64)
            .max()
            .unwrap_or(0);
        let (fw, fh) = (x1 - x0, y1 - y0);
        if fw > MAX_IMAGE_SIDE as i64
            || fh > MAX_IMAGE_SIDE as i64
            || (fw as u64) * (fh as u64) > MAX_IMAGE_PIXELS
        {
            return Err(self.bad(
                if placed.len() > 1 { "tile" } else { "grid" },
                format!(
                    "the virtual frame of the wall is {fw}×{fh} pixels (mullions included); the renderer takes at most {MAX_IMAGE_SIDE} per side and {MAX_IMAGE_PIXELS} pixels"
                ),
            ));
        }
        let (default_output, fullscreen) = match &file.output {
            None => (None, None),
            Some(o) => (o.kind.clone(), o.fullscreen),
        };
        let fullscreen = fullscreen.unwrap_or(true);
        let default_output = self.output("output.kind", default_output.as_deref(), fullscreen)?;
        let mut screens = Vec::with_capacity(placed.len());
        let mut tiles: Vec<(String, Tile)> = Vec::with_capacity(placed.len());
        for p in placed {
            let rect = PixelRect::new((p.x - x0) as u32, (p.y - y0) as u32, p.width, p.height);
            let output = match &p.output {
                None => default_output,
                Some(name) => {
                    self.output(&format!("{}.output", p.field), Some(name), fullscreen)?
                }
            };
            screens.push(
                p.screen
                    .map_err(|(x, y)| ((x - x0) as u32, (y - y0) as u32)),
            );
            tiles.push((
                p.field,
                Tile {
                    id: p.id,
                    rect,
                    mode: p.mode,
                    ranks: vec![0],
                    output,
                    screen: Screen::Auto(0, 0),
                },
            ));
        }
        self.no_overlaps(&tiles)?;
        self.map_ranks(&mut tiles, file.mapping)?;
        self.place_windows(&mut tiles, &screens)?;
        let highest = tiles
            .iter()
            .flat_map(|(_, t)| t.ranks.iter().copied())
            .max()
            .unwrap_or(0);
        let ranks = match file.ranks {
            None => highest + 1,
            Some(n) if n < 1 => return Err(self.bad("ranks", format!("{n}: must be at least 1"))),
            Some(n) if (n as u64) <= highest as u64 => {
                return Err(self.bad(
                    "ranks",
                    format!("{n}, but the mapping gives a tile to rank {highest}"),
                ));
            }
            Some(n) => n as usize,
        };
        let stereo = self.stereo(file.stereo)?;
        Ok(Wall {
            source: self.path.clone(),
            frame_width: fw as u32,
            frame_height: fh as u32,
            tiles: tiles.into_iter().map(|(_, t)| t).collect(),
            ranks,
            stereo,
        })
    }

    /// An output by its name in the file (`None`: numbered PNG frames).
    fn output(
        &self,
        field: &str,
        name: Option<&str>,
        fullscreen: bool,
    ) -> Result<Output, WallError> {
        match name {
            None | Some("png") => Ok(Output::PngFrames),
            Some("window") => Ok(Output::Window { fullscreen }),
            Some("browser") => Err(self.bad(
                field,
                "\"browser\": the tiles of a wall are shown in browsers by `voltile serve --wall FILE` (wall.html?wall=NAME&tile=ID), whatever their output; `voltile wall` presents \"png\" or \"window\"",
            )),
            Some(k) => Err(self.bad(
                field,
                format!("unknown output {k:?} (expected \"png\" or \"window\")"),
            )),
        }
    }

    /// Gives each tile its window's place: as given (checked to be a position on a screen),
    /// or its place among the tiles ([`Screen::Auto`]).
    fn place_windows(
        &self,
        tiles: &mut [(String, Tile)],
        screens: &[ScreenPlace],
    ) -> Result<(), WallError> {
        let fits = |field: &str, v: i64| -> Result<i32, WallError> {
            i32::try_from(v)
                .ok()
                .filter(|v| v.abs() <= 1 << 20)
                .ok_or_else(|| self.bad(field, format!("{v}: not a position on a screen")))
        };
        for ((field, t), s) in tiles.iter_mut().zip(screens) {
            t.screen = match *s {
                Ok((x, y)) => Screen::At(
                    fits(&format!("{field}.screen_x"), x)?,
                    fits(&format!("{field}.screen_y"), y)?,
                ),
                Err((x, y)) => Screen::Auto(x, y),
            };
        }
        Ok(())
    }

    /// A pixel count ≥ 1 (≥ 0 when `zero_ok`) that fits the renderer.
    fn pixels(&self, field: &str, v: i64, zero_ok: bool) -> Result<u32, WallError> {
        let min = if zero_ok { 0 } else { 1 };
        if v < min || v > MAX_IMAGE_SIDE as i64 {
            return Err(self.bad(
                field,
                format!("{v}: must be {min} to {MAX_IMAGE_SIDE} pixels"),
            ));
        }
        Ok(v as u32)
    }

    /// A physical length in millimetres, > 0 (≥ 0 when `zero_ok`).
    fn millimetres(&self, field: &str, v: f64, zero_ok: bool) -> Result<f64, WallError> {
        if !v.is_finite() || v < 0.0 || (v == 0.0 && !zero_ok) {
            let what = if zero_ok { "≥ 0" } else { "> 0" };
            return Err(self.bad(field, format!("{v}: must be a length in mm {what}")));
        }
        Ok(v)
    }

    fn mode(&self, field: &str, name: Option<&str>) -> Result<StereoMode, WallError> {
        let Some(name) = name else {
            return Ok(StereoMode::Mono);
        };
        StereoMode::from_name(name).ok_or_else(|| {
            let names: Vec<&str> = StereoMode::ALL.iter().map(|(n, _)| *n).collect();
            self.bad(
                field,
                format!(
                    "unknown stereo mode {name:?} (expected one of: {})",
                    names.join(", ")
                ),
            )
        })
    }

    /// A mode's needs of the tile size: the packed modes halve a side, which must be even.
    fn mode_fits(&self, field: &str, mode: StereoMode, w: u32, h: u32) -> Result<(), WallError> {
        match mode {
            StereoMode::SideBySide if !w.is_multiple_of(2) => Err(self.bad(
                field,
                format!("side-by-side halves the tile's width, which must be even (it is {w})"),
            )),
            StereoMode::TopBottom if !h.is_multiple_of(2) => Err(self.bad(
                field,
                format!("top-bottom halves the tile's height, which must be even (it is {h})"),
            )),
            _ => Ok(()),
        }
    }

    fn grid(&self, g: GridFile) -> Result<Vec<Placed>, WallError> {
        let columns = self.pixels("grid.columns", g.columns, false)?;
        let rows = self.pixels("grid.rows", g.rows, false)?;
        let tw = self.pixels("grid.tile_width", g.tile_width, false)?;
        let th = self.pixels("grid.tile_height", g.tile_height, false)?;
        let mode = self.mode("grid.mode", g.mode.as_deref())?;
        self.mode_fits("grid.mode", mode, tw, th)?;
        let mullion = |px: Option<i64>,
                       mm: Option<f64>,
                       tile_mm: Option<f64>,
                       tile_px: u32,
                       axis: &str,
                       side: &str|
         -> Result<u32, WallError> {
            let field = format!("grid.mullion_{axis}");
            match (px, mm) {
                (Some(_), Some(_)) => Err(self.bad(
                    &field,
                    format!("give mullion_{axis} (pixels) or mullion_{axis}_mm, not both"),
                )),
                (Some(p), None) => self.pixels(&field, p, true),
                (None, None) => Ok(0),
                (None, Some(mm)) => {
                    let mm = self.millimetres(&format!("{field}_mm"), mm, true)?;
                    let tile_field = format!("grid.tile_{side}_mm");
                    let tile_mm = tile_mm.ok_or_else(|| {
                        self.bad(
                            &tile_field,
                            format!("mullion_{axis}_mm needs the tile's physical {side} to convert millimetres to pixels"),
                        )
                    })?;
                    let tile_mm = self.millimetres(&tile_field, tile_mm, false)?;
                    let px = (mm * tile_px as f64 / tile_mm).round();
                    self.pixels(&format!("{field}_mm"), px as i64, true)
                }
            }
        };
        let mx = mullion(
            g.mullion_x,
            g.mullion_x_mm,
            g.tile_width_mm,
            tw,
            "x",
            "width",
        )?;
        let my = mullion(
            g.mullion_y,
            g.mullion_y_mm,
            g.tile_height_mm,
            th,
            "y",
            "height",
        )?;
        let mut out = Vec::new();
        for r in 0..rows {
            for c in 0..columns {
                out.push(Placed {
                    id: format!("r{r}c{c}"),
                    field: format!("grid (tile r{r}c{c})"),
                    x: c as i64 * (tw as i64 + mx as i64),
                    y: r as i64 * (th as i64 + my as i64),
                    width: tw,
                    height: th,
                    mode,
                    output: None,
                    screen: Err((c as i64 * tw as i64, r as i64 * th as i64)),
                });
            }
        }
        Ok(out)
    }

    fn list(&self, tiles: Vec<TileFile>) -> Result<Vec<Placed>, WallError> {
        let physical = tiles[0].x_mm.is_some();
        let mut out = Vec::new();
        let mut measured = Vec::new();
        for (i, t) in tiles.iter().enumerate() {
            let field = |name: &str| format!("tile[{i}] (id {:?}).{name}", t.id);
            if t.id.is_empty()
                || !t
                    .id
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                return Err(self.bad(
                    format!("tile[{i}].id"),
                    format!("{:?}: a tile id is letters, digits, '-' and '_' (it names the tile's folder)", t.id),
                ));
            }
            if let Some(j) = tiles[..i].iter().position(|o| o.id == t.id) {
                return Err(self.bad(field("id"), format!("tile[{j}] has the same id")));
            }
            let w = self.pixels(&field("width"), t.width, false)?;
            let h = self.pixels(&field("height"), t.height, false)?;
            let mode = self.mode(&field("mode"), t.mode.as_deref())?;
            self.mode_fits(&field("mode"), mode, w, h)?;
            let (x, y) = match (physical, t.x, t.y, t.x_mm, t.y_mm) {
                (false, Some(x), Some(y), None, None) => {
                    if t.width_mm.is_some() || t.height_mm.is_some() {
                        return Err(self.bad(
                            field("width_mm"),
                            "a physical size places a tile by x_mm, y_mm (the wall's tiles are placed by x, y pixels)",
                        ));
                    }
                    (x, y)
                }
                (true, None, None, Some(xm), Some(ym)) => {
                    for (name, v) in [("x_mm", xm), ("y_mm", ym)] {
                        if !v.is_finite() {
                            return Err(self.bad(field(name), format!("{v}: not a position in mm")));
                        }
                    }
                    let wm = t.width_mm.ok_or_else(|| {
                        self.bad(
                            field("width_mm"),
                            "a tile placed in mm needs its physical width_mm",
                        )
                    })?;
                    let hm = t.height_mm.ok_or_else(|| {
                        self.bad(
                            field("height_mm"),
                            "a tile placed in mm needs its physical height_mm",
                        )
                    })?;
                    let wm = self.millimetres(&field("width_mm"), wm, false)?;
                    let hm = self.millimetres(&field("height_mm"), hm, false)?;
                    measured.push((xm, ym, wm / w as f64, hm / h as f64));
                    (0, 0)
                }
                _ if physical => {
                    return Err(self.bad(
                        field("x_mm"),
                        "the wall's first tile is placed in millimetres: give every tile x_mm, y_mm, width_mm, height_mm (and no x, y)",
                    ));
                }
                _ => {
                    return Err(self.bad(
                        field("x"),
                        "give the tile's place in the wall as x, y (pixels of the virtual frame), or every tile's as x_mm, y_mm with width_mm, height_mm",
                    ));
                }
            };
            let screen = match (t.screen_x, t.screen_y) {
                (Some(sx), Some(sy)) => Ok((sx, sy)),
                (None, None) => Err((x, y)),
                _ => {
                    return Err(self.bad(
                        field("screen_x"),
                        "give both screen_x and screen_y (the window's place on its X screen), or neither",
                    ));
                }
            };
            out.push(Placed {
                id: t.id.clone(),
                field: format!("tile[{i}] (id {:?})", t.id),
                x,
                y,
                width: w,
                height: h,
                mode,
                output: t.output.clone(),
                screen,
            });
        }
        if physical {
            // The wall's pixel pitch is its first tile's; the others must agree with it.
            let (px, py) = (measured[0].2, measured[0].3);
            for (i, (p, (xm, ym, tx, ty))) in out.iter_mut().zip(&measured).enumerate() {
                if ((tx - px) / px).abs() > PITCH_TOLERANCE
                    || ((ty - py) / py).abs() > PITCH_TOLERANCE
                {
                    return Err(self.bad(
                        format!("tile[{i}] (id {:?}).width_mm", p.id),
                        format!(
                            "its pixels are {tx:.4} × {ty:.4} mm, the wall's {px:.4} × {py:.4} mm: tiles of different pixel sizes are not supported yet"
                        ),
                    ));
                }
                p.x = (xm / px).round() as i64;
                p.y = (ym / py).round() as i64;
                if p.screen.is_err() {
                    p.screen = Err((p.x, p.y));
                }
            }
        }
        Ok(out)
    }

    /// Two tiles may not show the same pixels of the virtual frame, except a left-eye and a
    /// right-eye tile (the projectors of a passive pair).
    fn no_overlaps(&self, tiles: &[(String, Tile)]) -> Result<(), WallError> {
        for (i, (field, a)) in tiles.iter().enumerate() {
            for (_, b) in &tiles[..i] {
                if intersects(a.rect, b.rect) && !a.mode.may_overlap(b.mode) {
                    let r = |t: &Tile| {
                        format!(
                            "{}×{} at ({}, {})",
                            t.rect.width, t.rect.height, t.rect.x, t.rect.y
                        )
                    };
                    return Err(self.bad(
                        field,
                        format!(
                            "overlaps tile {:?} ({} and {} in the virtual frame; only a left-eye and a right-eye tile may share pixels)",
                            b.id,
                            r(a),
                            r(b)
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Gives each tile its ranks: the `[mapping]` (every tile named once, with a rank or a list
    /// of distinct ranks, at most one per row of the tile), or one tile per rank in the order of
    /// the file.
    fn map_ranks(
        &self,
        tiles: &mut [(String, Tile)],
        mapping: Option<BTreeMap<String, toml::Value>>,
    ) -> Result<(), WallError> {
        let Some(mapping) = mapping else {
            for (i, (_, t)) in tiles.iter_mut().enumerate() {
                t.ranks = vec![i];
            }
            return Ok(());
        };
        for key in mapping.keys() {
            if !tiles.iter().any(|(_, t)| &t.id == key) {
                return Err(self.bad(
                    format!("mapping.{key}"),
                    format!("no tile has the id {key:?}"),
                ));
            }
        }
        for (_, t) in tiles.iter_mut() {
            let field = format!("mapping.{}", t.id);
            let value = mapping.get(&t.id).ok_or_else(|| {
                self.bad(
                    "mapping",
                    format!("tile {:?} has no rank (a [mapping] names every tile)", t.id),
                )
            })?;
            let rank = |v: &toml::Value| match v {
                toml::Value::Integer(r) if *r >= 0 => Ok(*r as usize),
                toml::Value::Integer(r) => {
                    Err(self.bad(&field, format!("{r}: ranks count from 0")))
                }
                other => Err(self.bad(&field, format!("{other}: expected a rank number"))),
            };
            let ranks = match value {
                toml::Value::Array(a) if a.is_empty() => {
                    return Err(self.bad(&field, "an empty list of ranks"));
                }
                toml::Value::Array(a) => a.iter().map(rank).collect::<Result<Vec<_>, _>>()?,
                one => vec![rank(one)?],
            };
            for (i, r) in ranks.iter().enumerate() {
                if ranks[..i].contains(r) {
                    return Err(self.bad(&field, format!("rank {r} is listed twice")));
                }
            }
            if ranks.len() > t.rect.height as usize {
                return Err(self.bad(
                    &field,
                    format!(
                        "{} ranks share the tile in strips of its rows, but it has only {} rows",
                        ranks.len(),
                        t.rect.height
                    ),
                ));
            }
            t.ranks = ranks;
        }
        Ok(())
    }

    fn stereo(&self, s: Option<StereoFile>) -> Result<StereoSpec, WallError> {
        let d = StereoSpec::default();
        let Some(s) = s else { return Ok(d) };
        let spec = StereoSpec {
            eye_separation: s.eye_separation.unwrap_or(d.eye_separation),
            focal_distance: s.focal_distance.unwrap_or(d.focal_distance),
        };
        spec.validate().map_err(|why| {
            let field = if why.starts_with("eye") {
                "stereo.eye_separation"
            } else {
                "stereo.focal_distance"
            };
            self.bad(field, why)
        })?;
        Ok(spec)
    }
}

/// Whether two rectangles share a pixel.
fn intersects(a: PixelRect, b: PixelRect) -> bool {
    let (ax1, ay1) = (a.x as u64 + a.width as u64, a.y as u64 + a.height as u64);
    let (bx1, by1) = (b.x as u64 + b.width as u64, b.y as u64 + b.height as u64);
    (a.x as u64) < bx1 && (b.x as u64) < ax1 && (a.y as u64) < by1 && (b.y as u64) < ay1
}
