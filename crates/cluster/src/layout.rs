//! The wall model every configuration form becomes ([`Wall`], [`Tile`], [`StereoMode`]) and
//! its layout math: which rectangle of the virtual frame a tile shows, the views
//! ([`ViewSpec`]) that render it, and how the eye images of a stereo tile are packed into the
//! tile's picture ([`pack_eyes`]).
//!
//! The virtual frame spans the whole wall, mullions included: a tile shows its own rectangle
//! of it, and the pixels behind a mullion belong to no tile, so the picture continues across a
//! mullion as it would through a window frame instead of being squeezed together.

use std::path::PathBuf;
use voltile_core::camera::{Eye, PixelRect};
use voltile_protocol::{StereoSpec, ViewSpec, ViewTile};
use voltile_render::Frame;

/// What a tile shows of the stereo pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StereoMode {
    /// One picture from the mono camera.
    Mono,
    /// The left eye only (one projector of a passive pair).
    Left,
    /// The right eye only.
    Right,
    /// Both eyes in one picture: the left eye in the left half, the right eye in the right
    /// half, each squeezed to half the width (the "side-by-side half" input of passive 3D
    /// projectors and TVs, which stretch each half back over the whole screen).
    SideBySide,
    /// Both eyes in one picture: the left eye in the top half, the right eye in the bottom
    /// half, each squeezed to half the height.
    TopBottom,
    /// Red-cyan anaglyph: red from the left eye, green and blue from the right eye.
    Anaglyph,
}

impl StereoMode {
    /// Every mode with its name in the wall file.
    pub const ALL: [(&'static str, StereoMode); 6] = [
        ("mono", StereoMode::Mono),
        ("left", StereoMode::Left),
        ("right", StereoMode::Right),
        ("side-by-side", StereoMode::SideBySide),
        ("top-bottom", StereoMode::TopBottom),
        ("anaglyph", StereoMode::Anaglyph),
    ];

    /// The mode named `name` in a wall file.
    pub fn from_name(name: &str) -> Option<StereoMode> {
        Self::ALL.iter().find(|(n, _)| *n == name).map(|(_, m)| *m)
    }

    /// The name of the mode in a wall file.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(_, m)| *m == self)
            .map(|(n, _)| *n)
            .unwrap_or("mono")
    }

    /// The eyes the tile's picture is made of, in packing order (`None`: the mono camera).
    pub fn eyes(self) -> &'static [Option<Eye>] {
        match self {
            StereoMode::Mono => &[None],
            StereoMode::Left => &[Some(Eye::Left)],
            StereoMode::Right => &[Some(Eye::Right)],
            StereoMode::SideBySide | StereoMode::TopBottom | StereoMode::Anaglyph => {
                &[Some(Eye::Left), Some(Eye::Right)]
            }
        }
    }

    /// Whether two tiles in these modes may show the same part of the wall: only a left and
    /// a right tile may (the two projectors of a passive stereo pair).
    pub fn may_overlap(self, other: StereoMode) -> bool {
        matches!(
            (self, other),
            (StereoMode::Left, StereoMode::Right) | (StereoMode::Right, StereoMode::Left)
        )
    }
}

/// One display tile: an id, the rectangle of the virtual frame it shows (its picture has that
/// size), its stereo mode and the ranks that render it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tile {
    /// The tile's name; its frames go to `tile-<id>/`.
    pub id: String,
    /// Where the tile lies in the virtual frame, pixels from the top-left corner.
    pub rect: PixelRect,
    pub mode: StereoMode,
    /// The ranks that render it, distinct, at least one: the first presents it; with several,
    /// each renders a strip of its rows ([`Tile::strip`]) and the others send theirs to the
    /// first, which puts the picture together (several machines rendering one display).
    pub ranks: Vec<usize>,
    /// How its display rank presents it.
    pub output: Output,
    /// With a window output: where its window goes on the X screen of the process that
    /// presents it ([`Wall::window_position`]).
    pub screen: Screen,
}

/// Where a tile's window goes on its X screen (with fullscreen: which monitor it fills).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    /// At this top-left corner, as the wall file says.
    At(i32, i32),
    /// At this place among the wall's tiles (a grid tile's column and row times the tile's
    /// size, mullions left out; a listed tile's corner in the virtual frame), moved to the
    /// origin with the other tiles of the same process: one tile per machine fills its screen
    /// from the top-left corner, the tiles of one board sit side by side as its monitors do.
    Auto(u32, u32),
}

impl Tile {
    /// The rank that presents the tile (its display's machine).
    pub fn display_rank(&self) -> usize {
        self.ranks[0]
    }

    /// The rows `[top, bottom)` of the tile that its `i`-th rank renders: the height split as
    /// evenly as whole rows allow, the first strip at the top.
    pub fn strip(&self, i: usize) -> (u32, u32) {
        let (h, n) = (self.rect.height as u64, self.ranks.len().max(1) as u64);
        let row = |k: u64| (k * h / n) as u32;
        (row(i as u64), row(i as u64 + 1))
    }

    /// The rectangle of the virtual frame that the tile's `i`-th rank renders.
    pub fn strip_rect(&self, i: usize) -> PixelRect {
        let (top, bottom) = self.strip(i);
        PixelRect::new(
            self.rect.x,
            self.rect.y + top,
            self.rect.width,
            bottom - top,
        )
    }
}

/// How a tile is presented. Either way, `voltile wall --frames DIR` also writes every tile's
/// frames as numbered PNGs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// `tile-<id>/frame_NNNN.png` under the folder given at run time.
    PngFrames,
    /// A window on the display rank's X screen, at the tile's `screen` position: `fullscreen`,
    /// borderless over the monitor there, else the tile's size.
    Window { fullscreen: bool },
}

impl Output {
    /// The output's name in a wall file.
    pub fn name(self) -> &'static str {
        match self {
            Output::PngFrames => "png",
            Output::Window { .. } => "window",
        }
    }
}

/// A validated wall: the virtual frame, its tiles, the rank count and the stereo geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Wall {
    /// The file it was read from (named in errors).
    pub source: PathBuf,
    /// Size of the virtual frame, mullions included.
    pub frame_width: u32,
    pub frame_height: u32,
    /// In the order of the file (a grid: row by row).
    pub tiles: Vec<Tile>,
    /// Ranks that drive the wall (`mpirun -np`); a rank may have no tile.
    pub ranks: usize,
    pub stereo: StereoSpec,
}

/// One render of a tile: the view, and where its picture goes in the tile's picture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TileView {
    pub view: ViewSpec,
    pub eye: Option<Eye>,
}

impl Wall {
    /// The top-left corner of `tile`'s window on the X screen of the process that presents it,
    /// in a job of `world` processes (with one, that process presents every tile).
    pub fn window_position(&self, tile: &Tile, world: usize) -> (i32, i32) {
        let (x, y) = match tile.screen {
            Screen::At(x, y) => return (x, y),
            Screen::Auto(x, y) => (x as i64, y as i64),
        };
        let (mut x0, mut y0) = (x, y);
        for t in &self.tiles {
            if let Screen::Auto(tx, ty) = t.screen
                && (world == 1 || t.display_rank() == tile.display_rank())
            {
                x0 = x0.min(tx as i64);
                y0 = y0.min(ty as i64);
            }
        }
        let clamp = |v: i64| v.clamp(0, i32::MAX as i64) as i32;
        (clamp(x - x0), clamp(y - y0))
    }

    /// The tiles rank `rank` renders all or a strip of; in a job of one process (`world` = 1),
    /// every tile.
    pub fn tiles_of(&self, rank: usize, world: usize) -> impl Iterator<Item = &Tile> {
        self.tiles
            .iter()
            .filter(move |t| world == 1 || t.ranks.contains(&rank))
    }

    /// Checks a job's rank count: one process renders every tile; otherwise the job must have
    /// exactly the wall's ranks.
    pub fn check_world(&self, world: usize) -> Result<(), crate::WallError> {
        if world == 1 || world == self.ranks {
            Ok(())
        } else {
            Err(crate::WallError::RankCount {
                path: self.source.clone(),
                expected: self.ranks,
                world,
            })
        }
    }

    /// The renders a tile's picture is made of: one per eye of its mode, each the tile's
    /// rectangle of the virtual frame with the whole frame's (off-axis) frustum.
    pub fn views(&self, tile: &Tile) -> Vec<TileView> {
        self.views_of(tile, tile.rect)
    }

    /// The renders of `rect` (the tile's, or a strip of it) for each eye of the tile's mode.
    fn views_of(&self, tile: &Tile, rect: PixelRect) -> Vec<TileView> {
        tile.mode
            .eyes()
            .iter()
            .map(|&eye| TileView {
                view: ViewSpec {
                    width: rect.width,
                    height: rect.height,
                    tile: Some(ViewTile {
                        x: rect.x,
                        y: rect.y,
                        full_width: self.frame_width,
                        full_height: self.frame_height,
                    }),
                    eye,
                    stereo: eye.map(|_| self.stereo),
                },
                eye,
            })
            .collect()
    }
}

impl Wall {
    /// The picture of `tile` for `state`: each of its views ([`Wall::views`]) drawn by the frame
    /// service at `quality` with `overlays` (`None`: the viewer's), packed as its mode says
    /// ([`pack_eyes`]). The one way a tile's picture is made: by a wall rank and by the
    /// server's browser tiles. Also returns the reading and handing-over time (ms) of its
    /// volumes.
    pub fn picture(
        &self,
        tile: &Tile,
        frames: &voltile_view::FrameService,
        state: &voltile_protocol::SceneState,
        quality: voltile_render::Quality,
        overlays: Option<voltile_render::Overlays>,
    ) -> Result<(Frame, voltile_protocol::StageTimings), voltile_view::ViewError> {
        let (eyes, timings) = self.eyes(tile, tile.rect, frames, state, quality, overlays)?;
        Ok((pack_eyes(tile.mode, eyes), timings))
    }

    /// The eye renders of `rect` — a tile's rectangle ([`Wall::picture`]) or the strip of it
    /// that one of its ranks renders ([`Tile::strip_rect`]) — in the order of
    /// [`StereoMode::eyes`], not packed yet; and the reading and handing-over time (ms).
    pub fn eyes(
        &self,
        tile: &Tile,
        rect: PixelRect,
        frames: &voltile_view::FrameService,
        state: &voltile_protocol::SceneState,
        quality: voltile_render::Quality,
        overlays: Option<voltile_render::Overlays>,
    ) -> Result<(Vec<Frame>, voltile_protocol::StageTimings), voltile_view::ViewError> {
        let mut eyes = Vec::new();
        let mut timings = voltile_protocol::StageTimings::default();
        for v in self.views_of(tile, rect) {
            let d = frames.draw(state, &v.view, overlays, |_| quality)?;
            timings.read_ms += d.timings.read_ms;
            timings.transfer_ms += d.timings.transfer_ms;
            eyes.push(d.frame);
        }
        Ok((eyes, timings))
    }
}

/// A tile's eye renders put together from the strips of its ranks (`strips[i]`: the eyes of
/// the `i`-th rank's strip, [`Wall::eyes`]), then packed as its mode says ([`pack_eyes`]).
pub fn join_strips(tile: &Tile, strips: Vec<Vec<Frame>>) -> Frame {
    let eyes = (0..tile.mode.eyes().len())
        .map(|e| {
            let mut eye = Frame::new(tile.rect.width, tile.rect.height);
            for (i, strip) in strips.iter().enumerate() {
                eye.blit(&strip[e], 0, tile.strip(i).0);
            }
            eye
        })
        .collect();
    pack_eyes(tile.mode, eyes)
}

/// The picture of a tile in `mode` from its eye renders (in the order of
/// [`StereoMode::eyes`], each the size of the tile). Side-by-side and top-bottom halve each
/// eye by averaging pairs of columns (rows), rounding halves up; the tile's width (height) is
/// even, as the configuration checks.
pub fn pack_eyes(mode: StereoMode, mut eyes: Vec<Frame>) -> Frame {
    match (mode, eyes.len()) {
        (StereoMode::Mono | StereoMode::Left | StereoMode::Right, _) | (_, 0 | 1) => {
            eyes.swap_remove(0)
        }
        (StereoMode::Anaglyph, _) => {
            let right = eyes.swap_remove(1);
            let mut out = eyes.swap_remove(0);
            for (o, r) in out
                .pixels
                .chunks_exact_mut(4)
                .zip(right.pixels.chunks_exact(4))
            {
                o[1] = r[1];
                o[2] = r[2];
                o[3] = o[3].max(r[3]);
            }
            out
        }
        (StereoMode::SideBySide, _) => {
            let (w, h) = (eyes[0].width, eyes[0].height);
            let mut out = Frame::new(w, h);
            for (i, eye) in eyes.iter().enumerate() {
                out.blit(&halve(eye, Side::Width), i as u32 * (w / 2), 0);
            }
            out
        }
        (StereoMode::TopBottom, _) => {
            let (w, h) = (eyes[0].width, eyes[0].height);
            let mut out = Frame::new(w, h);
            for (i, eye) in eyes.iter().enumerate() {
                out.blit(&halve(eye, Side::Height), 0, i as u32 * (h / 2));
            }
            out
        }
    }
}

/// Mean of two channel values, halves rounded up.
fn mean2(a: u8, b: u8) -> u8 {
    (a as u16 + b as u16).div_ceil(2) as u8
}

/// Which side of a frame [`halve`] halves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Width,
    Height,
}

/// The frame at half its width (height): each pixel the mean of a pair of columns (rows).
fn halve(f: &Frame, side: Side) -> Frame {
    let mut out = match side {
        Side::Width => Frame::new(f.width / 2, f.height),
        Side::Height => Frame::new(f.width, f.height / 2),
    };
    for y in 0..out.height {
        for x in 0..out.width {
            let (a, b) = match side {
                Side::Width => (f.pixel(2 * x, y), f.pixel(2 * x + 1, y)),
                Side::Height => (f.pixel(x, 2 * y), f.pixel(x, 2 * y + 1)),
            };
            let i = (y as usize * out.width as usize + x as usize) * 4;
            for c in 0..4 {
                out.pixels[i + c] = mean2(a[c], b[c]);
            }
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 4]) -> Frame {
        let mut out = Frame::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize * 4;
                out.pixels[i..i + 4].copy_from_slice(&f(x, y));
            }
        }
        out
    }

    #[test]
    fn anaglyph_takes_red_from_the_left_eye_and_green_blue_from_the_right() {
        let left = frame(3, 2, |x, y| [10 + x as u8, 20, 30, 200 + y as u8]);
        let right = frame(3, 2, |x, _| [90, 100 + x as u8, 110, 100]);
        let out = pack_eyes(StereoMode::Anaglyph, vec![left, right]);
        assert_eq!(out.pixel(2, 1), [12, 102, 110, 201]);
        assert_eq!(out.pixel(0, 0), [10, 100, 110, 200]);
    }

    #[test]
    fn side_by_side_squeezes_each_eye_into_its_half() {
        // Left eye: columns alternate 0 and 255; right eye: value = 10 · column.
        let left = frame(4, 2, |x, _| [if x % 2 == 0 { 0 } else { 255 }; 4]);
        let right = frame(4, 2, |x, _| [10 * x as u8; 4]);
        let out = pack_eyes(StereoMode::SideBySide, vec![left, right]);
        assert_eq!((out.width, out.height), (4, 2));
        // (0 + 255 + 1) / 2 = 128 in both left columns; (0+10+1)/2 = 5, (20+30+1)/2 = 25.
        let row: Vec<u8> = (0..4).map(|x| out.pixel(x, 1)[0]).collect();
        assert_eq!(row, [128, 128, 5, 25]);
    }

    #[test]
    fn top_bottom_squeezes_each_eye_into_its_half() {
        let left = frame(1, 4, |_, y| [y as u8 * 2; 4]);
        let right = frame(1, 4, |_, y| [100 + y as u8; 4]);
        let out = pack_eyes(StereoMode::TopBottom, vec![left, right]);
        let col: Vec<u8> = (0..4).map(|y| out.pixel(0, y)[0]).collect();
        // (0+2+1)/2 = 1, (4+6+1)/2 = 5, (100+101+1)/2 = 101, (102+103+1)/2 = 103.
        assert_eq!(col, [1, 5, 101, 103]);
    }

    /// Strips of the eye renders, put together, give what packing the whole eye renders gives,
    /// in every mode (top-bottom halves pairs of rows that strips of odd heights split).
    #[test]
    fn a_tile_joined_from_strips_equals_the_tile_packed_whole() {
        let (w, h) = (6u32, 7u32);
        let left = frame(w, h, |x, y| [x as u8 * 40, y as u8 * 30, 7, 255]);
        let right = frame(w, h, |x, y| [3, x as u8 * 20 + y as u8, y as u8 * 35, 200]);
        for (_, mode) in StereoMode::ALL {
            let eyes: Vec<Frame> = match mode.eyes().len() {
                1 => vec![left.clone()],
                _ => vec![left.clone(), right.clone()],
            };
            let tile = Tile {
                id: "t".into(),
                rect: PixelRect::new(10, 20, w, h),
                mode,
                ranks: vec![4, 1, 2],
                output: Output::PngFrames,
                screen: Screen::Auto(0, 0),
            };
            let strips: Vec<Vec<Frame>> = (0..3)
                .map(|i| {
                    let (top, bottom) = tile.strip(i);
                    eyes.iter()
                        .map(|e| frame(w, bottom - top, |x, y| e.pixel(x, y + top)))
                        .collect()
                })
                .collect();
            let heights: Vec<u32> = strips.iter().map(|s| s[0].height).collect();
            assert_eq!(heights, [2, 2, 3]);
            if mode == StereoMode::TopBottom {
                // Packing halves the height, which must be even: checked below.
                continue;
            }
            assert_eq!(
                join_strips(&tile, strips),
                pack_eyes(mode, eyes),
                "{mode:?}"
            );
        }
        // Top-bottom and side-by-side on an even tile, split into odd strips.
        let (w, h) = (6u32, 6u32);
        let left = frame(w, h, |x, y| [x as u8 * 40, y as u8 * 30, 7, 255]);
        let right = frame(w, h, |x, y| [3, x as u8 * 20 + y as u8, y as u8 * 35, 200]);
        for mode in [StereoMode::TopBottom, StereoMode::SideBySide] {
            let tile = Tile {
                id: "t".into(),
                rect: PixelRect::new(0, 0, w, h),
                mode,
                ranks: vec![0, 1],
                output: Output::PngFrames,
                screen: Screen::Auto(0, 0),
            };
            let strips: Vec<Vec<Frame>> = [(0, 3), (3, 6)]
                .iter()
                .map(|&(top, bottom)| {
                    [&left, &right]
                        .iter()
                        .map(|e| frame(w, bottom - top, |x, y| e.pixel(x, y + top)))
                        .collect()
                })
                .collect();
            let whole = pack_eyes(mode, vec![left.clone(), right.clone()]);
            assert_eq!(join_strips(&tile, strips), whole, "{mode:?}");
        }
    }

    #[test]
    fn mode_names_round_trip_and_unknown_names_are_refused() {
        for (name, mode) in StereoMode::ALL {
            assert_eq!(StereoMode::from_name(name), Some(mode));
            assert_eq!(mode.name(), name);
        }
        assert_eq!(StereoMode::from_name("sideways"), None);
        assert!(StereoMode::Left.may_overlap(StereoMode::Right));
        assert!(!StereoMode::Left.may_overlap(StereoMode::Left));
        assert!(!StereoMode::Mono.may_overlap(StereoMode::Right));
    }
}
