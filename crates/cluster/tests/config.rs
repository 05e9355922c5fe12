//! Wall files: every form becomes the tiles, ranks and views that hand arithmetic gives, the
//! example files of `docs/walls/` parse, and each kind of bad file is refused with one error
//! naming the file and the field.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use voltile_cluster::{StereoMode, Wall, WallError, parse_wall};
use voltile_core::camera::{Eye, PixelRect};
use voltile_protocol::{StereoSpec, ViewTile};

fn wall(text: &str) -> Wall {
    parse_wall(Path::new("test.toml"), text).unwrap()
}

/// The error of a bad wall file, as the user sees it.
fn refused(text: &str) -> String {
    let e = parse_wall(Path::new("bad.toml"), text).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with("bad.toml: "), "{msg}");
    msg
}

fn rects(w: &Wall) -> Vec<(String, PixelRect, usize)> {
    w.tiles
        .iter()
        .map(|t| (t.id.clone(), t.rect, t.display_rank()))
        .collect()
}

#[test]
fn a_grid_with_mullions_places_each_tile_past_the_hidden_pixels() {
    let w = wall(
        "[grid]\ncolumns = 2\nrows = 2\ntile_width = 960\ntile_height = 540\nmullion_x = 40\nmullion_y = 30\n",
    );
    // 2 · 960 + 40 = 1960 wide, 2 · 540 + 30 = 1110 high.
    assert_eq!((w.frame_width, w.frame_height), (1960, 1110));
    assert_eq!(
        rects(&w),
        vec![
            ("r0c0".into(), PixelRect::new(0, 0, 960, 540), 0),
            ("r0c1".into(), PixelRect::new(1000, 0, 960, 540), 1),
            ("r1c0".into(), PixelRect::new(0, 570, 960, 540), 2),
            ("r1c1".into(), PixelRect::new(1000, 570, 960, 540), 3),
        ]
    );
    assert_eq!(w.ranks, 4);
    // Each tile is one mono view: its rectangle of the whole virtual frame.
    let v = w.views(&w.tiles[3]);
    assert_eq!(v.len(), 1);
    assert_eq!((v[0].view.width, v[0].view.height), (960, 540));
    assert_eq!(
        v[0].view.tile,
        Some(ViewTile {
            x: 1000,
            y: 570,
            full_width: 1960,
            full_height: 1110
        })
    );
    assert_eq!((v[0].view.eye, v[0].view.stereo), (None, None));
    // One process renders every tile; rank 2 of 4 renders r1c0 only.
    assert_eq!(w.tiles_of(0, 1).count(), 4);
    let mine: Vec<&str> = w.tiles_of(2, 4).map(|t| t.id.as_str()).collect();
    assert_eq!(mine, ["r1c0"]);
    assert!(w.check_world(1).is_ok() && w.check_world(4).is_ok());
    let e = w.check_world(3).unwrap_err().to_string();
    assert!(e.contains("4 ranks") && e.contains("has 3"), "{e}");
}

#[test]
fn mullions_in_millimetres_are_converted_with_the_tiles_pixel_pitch() {
    // 960 px over 480 mm: 2 px/mm, so 10 mm → 20 px; 540 px over 270 mm: 7.5 mm → 15 px.
    let w = wall(
        "[grid]\ncolumns = 3\nrows = 1\ntile_width = 960\ntile_height = 540\ntile_width_mm = 480\ntile_height_mm = 270\nmullion_x_mm = 10\nmullion_y_mm = 7.5\n",
    );
    assert_eq!((w.frame_width, w.frame_height), (3 * 960 + 2 * 20, 540));
    assert_eq!(w.tiles[2].rect, PixelRect::new(2 * 980, 0, 960, 540));
}

#[test]
fn a_list_of_tiles_in_millimetres_lands_on_the_pixel_grid() {
    // 0.5 mm per pixel; the second screen starts 10 mm (20 px) after the first ends, the
    // third sits below the first with a 5 mm (10 px) gap. The wall's origin is its top-left.
    let w = wall(
        r#"
[[tile]]
id = "a"
width = 1000
height = 500
x_mm = 100
y_mm = 40
width_mm = 500
height_mm = 250
[[tile]]
id = "b"
width = 1000
height = 500
x_mm = 610
y_mm = 40
width_mm = 500
height_mm = 250
[[tile]]
id = "c"
width = 1000
height = 500
x_mm = 100
y_mm = 295
width_mm = 500
height_mm = 250
"#,
    );
    assert_eq!(
        rects(&w),
        vec![
            ("a".into(), PixelRect::new(0, 0, 1000, 500), 0),
            ("b".into(), PixelRect::new(1020, 0, 1000, 500), 1),
            ("c".into(), PixelRect::new(0, 510, 1000, 500), 2),
        ]
    );
    assert_eq!((w.frame_width, w.frame_height), (2020, 1010));
}

#[test]
fn a_mapping_gives_several_tiles_to_one_rank_and_idle_ranks_are_allowed() {
    let w = wall(
        "ranks = 3\n[grid]\ncolumns = 2\nrows = 1\ntile_width = 64\ntile_height = 48\n[mapping]\nr0c0 = 1\nr0c1 = [1]\n",
    );
    assert_eq!(w.ranks, 3);
    assert_eq!(w.tiles_of(1, 3).count(), 2);
    assert_eq!(w.tiles_of(0, 3).count(), 0);
    assert_eq!(w.tiles_of(2, 3).count(), 0);
}

#[test]
fn a_passive_pair_shares_the_screen_and_stereo_tiles_render_both_eyes() {
    let w = wall(
        r#"
[stereo]
eye_separation = 0.05
focal_distance = 1.2
[[tile]]
id = "left"
width = 800
height = 600
x = 0
y = 0
mode = "left"
[[tile]]
id = "right"
width = 800
height = 600
x = 0
y = 0
mode = "right"
"#,
    );
    let spec = StereoSpec {
        eye_separation: 0.05,
        focal_distance: 1.2,
    };
    assert_eq!((w.frame_width, w.frame_height), (800, 600));
    let l = w.views(&w.tiles[0]);
    let r = w.views(&w.tiles[1]);
    assert_eq!((l.len(), r.len()), (1, 1));
    assert_eq!(
        (l[0].view.eye, l[0].view.stereo),
        (Some(Eye::Left), Some(spec))
    );
    assert_eq!(r[0].view.eye, Some(Eye::Right));
    // Packed modes render both eyes over the tile's whole rectangle.
    for mode in ["side-by-side", "top-bottom", "anaglyph"] {
        let w = wall(&format!(
            "[grid]\ncolumns = 1\nrows = 1\ntile_width = 64\ntile_height = 48\nmode = \"{mode}\"\n"
        ));
        assert_eq!(w.tiles[0].mode, StereoMode::from_name(mode).unwrap());
        let v = w.views(&w.tiles[0]);
        let eyes: Vec<_> = v.iter().map(|v| v.view.eye).collect();
        assert_eq!(eyes, [Some(Eye::Left), Some(Eye::Right)]);
        assert!(v.iter().all(|v| (v.view.width, v.view.height) == (64, 48)));
        assert!(
            v.iter()
                .all(|v| v.view.stereo == Some(StereoSpec::default()))
        );
    }
}

/// A tile may be rendered by several ranks, each a strip of its rows (the first rank presents
/// it); the strips cover the tile's rows once, top to bottom, as evenly as whole rows allow.
#[test]
fn ranks_that_share_a_tile_split_its_rows_into_strips() {
    let text = "[grid]\ncolumns = 2\nrows = 1\ntile_width = 64\ntile_height = 50\n\
                [mapping]\nr0c0 = [2, 0, 1]\nr0c1 = 1\n";
    let w = voltile_cluster::parse_wall(Path::new("strips.toml"), text).unwrap();
    assert_eq!(w.ranks, 3);
    let shared = &w.tiles[0];
    assert_eq!(shared.ranks, [2, 0, 1]);
    assert_eq!(shared.display_rank(), 2);
    let strips: Vec<(u32, u32)> = (0..3).map(|i| shared.strip(i)).collect();
    assert_eq!(strips, [(0, 16), (16, 33), (33, 50)]);
    let r = shared.strip_rect(1);
    assert_eq!((r.x, r.y, r.width, r.height), (0, 16, 64, 17));
    // Every rank of the tile renders it (a strip of it); rank 1 also its own tile.
    let of = |rank| -> Vec<&str> { w.tiles_of(rank, 3).map(|t| t.id.as_str()).collect() };
    assert_eq!(of(0), ["r0c0"]);
    assert_eq!(of(1), ["r0c0", "r0c1"]);
    assert_eq!(of(2), ["r0c0"]);
    // A tile of one rank is one strip, the whole tile.
    assert_eq!(w.tiles[1].strip(0), (0, 50));
    // As many ranks as rows: a row each.
    let text =
        "[[tile]]\nid = \"a\"\nwidth = 8\nheight = 3\nx = 0\ny = 0\n[mapping]\na = [0, 1, 2]\n";
    let w = voltile_cluster::parse_wall(Path::new("rows.toml"), text).unwrap();
    let strips: Vec<(u32, u32)> = (0..3).map(|i| w.tiles[0].strip(i)).collect();
    assert_eq!(strips, [(0, 1), (1, 2), (2, 3)]);
}

#[test]
fn window_tiles_sit_where_their_monitors_are_on_the_screen_of_the_process_that_shows_them() {
    use voltile_cluster::{Output, Screen};
    // A 2×2 grid of windows with mullions: one tile per rank under mpirun, each window at its
    // screen's corner; in one process, the four side by side as four monitors of one board,
    // mullions left out (they are the monitors' bezels, not pixels of the screen).
    let w = wall(
        "[grid]\ncolumns = 2\nrows = 2\ntile_width = 64\ntile_height = 48\nmullion_x = 10\nmullion_y = 6\n[output]\nkind = \"window\"\nfullscreen = false\n",
    );
    assert!(
        w.tiles
            .iter()
            .all(|t| t.output == Output::Window { fullscreen: false })
    );
    let at = |world: usize| -> Vec<(i32, i32)> {
        w.tiles
            .iter()
            .map(|t| w.window_position(t, world))
            .collect()
    };
    assert_eq!(at(4), vec![(0, 0); 4]);
    assert_eq!(at(1), vec![(0, 0), (64, 0), (0, 48), (64, 48)]);
    // Fullscreen is the default; tiles of one rank sit side by side from its corner.
    let w = wall(
        "[grid]\ncolumns = 3\nrows = 1\ntile_width = 64\ntile_height = 48\n[mapping]\nr0c0 = 0\nr0c1 = 1\nr0c2 = 1\n[output]\nkind = \"window\"\n",
    );
    assert_eq!(w.tiles[0].output, Output::Window { fullscreen: true });
    let at: Vec<_> = w.tiles.iter().map(|t| w.window_position(t, 2)).collect();
    assert_eq!(at, vec![(0, 0), (0, 0), (64, 0)]);
    // A listed tile may name its own output and its window's place; the others take the
    // wall's output and their corner in the wall.
    let w = wall(concat!(
        "[[tile]]\nid = \"a\"\nwidth = 40\nheight = 30\nx = 100\ny = 50\noutput = \"png\"\n",
        "[[tile]]\nid = \"b\"\nwidth = 40\nheight = 30\nx = 140\ny = 50\nscreen_x = 1920\nscreen_y = 8\n",
        "[[tile]]\nid = \"c\"\nwidth = 40\nheight = 30\nx = 180\ny = 80\n",
        "[mapping]\na = 0\nb = 0\nc = 0\n[output]\nkind = \"window\"\nfullscreen = false\n",
    ));
    let outputs: Vec<_> = w.tiles.iter().map(|t| t.output).collect();
    assert_eq!(
        outputs,
        vec![
            Output::PngFrames,
            Output::Window { fullscreen: false },
            Output::Window { fullscreen: false }
        ]
    );
    assert_eq!(w.tiles[1].screen, Screen::At(1920, 8));
    // c's place among the tiles placed automatically (a at (0, 0), c at (80, 30)).
    assert_eq!(w.window_position(&w.tiles[2], 1), (80, 30));
    assert_eq!(w.window_position(&w.tiles[1], 1), (1920, 8));
    // Without [output] every tile writes PNG frames.
    let w = wall("[grid]\ncolumns = 1\nrows = 1\ntile_width = 8\ntile_height = 8\n");
    assert_eq!(w.tiles[0].output, Output::PngFrames);
}

#[test]
fn bad_walls_are_refused_naming_the_field() {
    let grid = "[grid]\ncolumns = 2\nrows = 1\ntile_width = 64\ntile_height = 48\n";
    let cases: Vec<(String, &str)> = vec![
        // Overlapping tiles.
        (
            "[[tile]]\nid = \"a\"\nwidth = 100\nheight = 100\nx = 0\ny = 0\n[[tile]]\nid = \"b\"\nwidth = 100\nheight = 100\nx = 99\ny = 0\n".into(),
            "tile[1] (id \"b\"): overlaps tile \"a\"",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 100\nheight = 100\nx = 0\ny = 0\nmode = \"left\"\n[[tile]]\nid = \"b\"\nwidth = 100\nheight = 100\nx = 50\ny = 50\nmode = \"left\"\n".into(),
            "overlaps tile \"a\"",
        ),
        // Unknown stereo mode.
        (
            format!("{grid}mode = \"sideways\"\n"),
            "grid.mode: unknown stereo mode \"sideways\" (expected one of: mono, left, right, side-by-side, top-bottom, anaglyph)",
        ),
        // Zero sizes.
        (
            "[grid]\ncolumns = 2\nrows = 1\ntile_width = 0\ntile_height = 48\n".into(),
            "grid.tile_width: 0: must be 1 to",
        ),
        (
            "[grid]\ncolumns = 0\nrows = 1\ntile_width = 8\ntile_height = 8\n".into(),
            "grid.columns: 0",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 0\nx = 0\ny = 0\n".into(),
            "tile[0] (id \"a\").height: 0",
        ),
        // The rank mapping.
        (format!("ranks = 1\n{grid}"), "ranks: 1, but the mapping gives a tile to rank 1"),
        (
            format!("{grid}[mapping]\nr0c0 = 0\n"),
            "mapping: tile \"r0c1\" has no rank",
        ),
        (
            format!("{grid}[mapping]\nr0c0 = 0\nr0c1 = 1\nr9c9 = 2\n"),
            "mapping.r9c9: no tile has the id",
        ),
        (
            format!("{grid}[mapping]\nr0c0 = [0, 1, 0]\nr0c1 = 2\n"),
            "mapping.r0c0: rank 0 is listed twice",
        ),
        (format!("{grid}[mapping]\nr0c0 = []\nr0c1 = 0\n"), "mapping.r0c0: an empty list of ranks"),
        (
            format!("{grid}[mapping]\nr0c0 = [0, \"one\"]\nr0c1 = 0\n"),
            "mapping.r0c0: \"one\": expected a rank number",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 2\nx = 0\ny = 0\n[mapping]\na = [0, 1, 2]\n".into(),
            "mapping.a: 3 ranks share the tile in strips of its rows, but it has only 2 rows",
        ),
        (
            format!("ranks = 3\n{grid}[mapping]\nr0c0 = [1, 3]\nr0c1 = 0\n"),
            "ranks: 3, but the mapping gives a tile to rank 3",
        ),
        (format!("{grid}[mapping]\nr0c0 = -1\nr0c1 = 0\n"), "mapping.r0c0: -1"),
        // Stereo geometry and packing.
        (
            format!("{grid}[stereo]\neye_separation = -0.1\n"),
            "stereo.eye_separation: eye_separation -0.1",
        ),
        (format!("{grid}[stereo]\nfocal_distance = 0\n"), "stereo.focal_distance"),
        (
            "[grid]\ncolumns = 1\nrows = 1\ntile_width = 63\ntile_height = 48\nmode = \"side-by-side\"\n".into(),
            "grid.mode: side-by-side halves the tile's width, which must be even (it is 63)",
        ),
        // Shape of the file.
        ("ranks = 2\n".into(), "grid: the file describes no display"),
        (format!("{grid}colour = \"red\"\n"), "unknown field `colour`"),
        (
            format!("{grid}[output]\nkind = \"browser\"\n"),
            "output.kind: \"browser\": the tiles of a wall are shown in browsers by `voltile serve --wall FILE`",
        ),
        (
            format!("{grid}[output]\nkind = \"hdmi\"\n"),
            "output.kind: unknown output \"hdmi\" (expected \"png\" or \"window\")",
        ),
        (
            format!("{grid}[output]\nfullscreen = \"yes\"\n"),
            "invalid type",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 10\nx = 0\ny = 0\noutput = \"vga\"\n".into(),
            "tile[0] (id \"a\").output: unknown output \"vga\"",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 10\nx = 0\ny = 0\nscreen_x = 5\n".into(),
            "tile[0] (id \"a\").screen_x: give both screen_x and screen_y",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 10\nx = 0\ny = 0\nscreen_x = 5\nscreen_y = 99999999999\n".into(),
            "tile[0] (id \"a\").screen_y: 99999999999: not a position on a screen",
        ),
        (
            "[[tile]]\nid = \"a b\"\nwidth = 10\nheight = 10\nx = 0\ny = 0\n".into(),
            "tile[0].id: \"a b\"",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 10\nx = 0\ny = 0\n[[tile]]\nid = \"a\"\nwidth = 10\nheight = 10\nx = 20\ny = 0\n".into(),
            "tile[1] (id \"a\").id: tile[0] has the same id",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 10\n".into(),
            "tile[0] (id \"a\").x: give the tile's place",
        ),
        (
            "[[tile]]\nid = \"a\"\nwidth = 10\nheight = 10\nx_mm = 0\ny_mm = 0\nwidth_mm = 5\nheight_mm = 5\n[[tile]]\nid = \"b\"\nwidth = 10\nheight = 10\nx_mm = 6\ny_mm = 0\nwidth_mm = 8\nheight_mm = 5\n".into(),
            "tile[1] (id \"b\").width_mm: its pixels are",
        ),
        (
            format!("{grid}mullion_x_mm = 3\n"),
            "grid.tile_width_mm: mullion_x_mm needs the tile's physical width",
        ),
        (
            "[grid]\ncolumns = 3\nrows = 1\ntile_width = 8000\ntile_height = 100\n".into(),
            "the virtual frame of the wall is 24000×100 pixels",
        ),
    ];
    for (text, expected) in cases {
        let msg = refused(&text);
        assert!(
            msg.contains(expected),
            "for\n{text}\nexpected {expected:?} in\n{msg}"
        );
    }
    // A file that is not TOML names its line.
    let msg = refused("[grid\ncolumns = 2\n");
    assert!(msg.contains("line 1"), "{msg}");
    // A missing file names the file.
    let e = voltile_cluster::read_wall(Path::new("/nonexistent/wall.toml")).unwrap_err();
    assert!(matches!(e, WallError::Read { .. }));
    assert!(e.to_string().starts_with("/nonexistent/wall.toml: "), "{e}");
}

/// The example walls of the documentation are valid, and are what their text says.
#[test]
fn the_documented_example_walls_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/walls");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let w = voltile_cluster::read_wall(&path).unwrap();
            assert!(!w.tiles.is_empty());
            names.push((path.file_name().unwrap().to_string_lossy().into_owned(), w));
        }
    }
    names.sort_by(|a, b| a.0.cmp(&b.0));
    let get = |n: &str| &names.iter().find(|(f, _)| f == n).unwrap().1;
    assert!(
        names.len() >= 3,
        "{:?}",
        names.iter().map(|n| &n.0).collect::<Vec<_>>()
    );
    assert_eq!(get("2x2-mullions.toml").tiles.len(), 4);
    assert_eq!(get("4x2.toml").tiles.len(), 8);
    assert_eq!(get("4x2.toml").ranks, 8);
    let pair = get("passive-stereo-pair.toml");
    let modes: Vec<StereoMode> = pair.tiles.iter().map(|t| t.mode).collect();
    assert_eq!(modes, [StereoMode::Left, StereoMode::Right]);
    assert_eq!(pair.tiles[0].rect, pair.tiles[1].rect);
}
