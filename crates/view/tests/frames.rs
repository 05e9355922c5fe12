//! The frame service over a real store: wall tiles of a virtual frame stitch into exactly the
//! full frame, stereo eyes differ from each other and tile the same way, the levels follow
//! the budgets, and a moved lens is assembled from the previous one with the same pixels as a
//! fresh read.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use voltile_core::{Dims, Region, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_protocol::{FrameFormat, LevelChoice, SceneEvent, SceneState, ViewSpec, ViewTile};
use voltile_render::{Frame, Quality};
use voltile_store::{ImportOptions, NoProgress, Store};
use voltile_view::{FrameLimits, FrameService};

fn service(limits: FrameLimits) -> (tempfile::TempDir, Store, FrameService) {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(80, 72, 66), VoxelType::U8);
    let mut r = generator(&spec).unwrap();
    let opts = ImportOptions {
        chunk: 16,
        ..ImportOptions::default()
    };
    store.import("b", r.as_mut(), &opts, &NoProgress).unwrap();
    let fs = FrameService::new(Arc::new(store.clone()), limits).unwrap();
    (root, store, fs)
}

fn state(store: &Store) -> SceneState {
    let i = store.info("b").unwrap();
    SceneState::for_dataset(&i.name, i.dims, i.spacing, i.time_steps, i.value_range)
}

fn pixels(fs: &FrameService, st: &SceneState, view: ViewSpec) -> Frame {
    let r = fs
        .render(st, &view, |_| (Quality::default(), FrameFormat::Png))
        .unwrap();
    assert_eq!(&r.image[..8], b"\x89PNG\r\n\x1a\n");
    let f = r.pixels.unwrap();
    assert_eq!((f.width, f.height), (view.width, view.height));
    f
}

/// The tiles of a `cols` × `rows` wall of a `w` × `h` virtual frame, stitched.
fn stitched(
    fs: &FrameService,
    st: &SceneState,
    w: u32,
    h: u32,
    cols: u32,
    rows: u32,
    eye: Option<voltile_core::camera::Eye>,
) -> Frame {
    let mut out = Frame::new(w, h);
    for r in 0..rows {
        for c in 0..cols {
            let (x0, x1) = (w * c / cols, w * (c + 1) / cols);
            let (y0, y1) = (h * r / rows, h * (r + 1) / rows);
            let view = ViewSpec {
                width: x1 - x0,
                height: y1 - y0,
                tile: Some(ViewTile {
                    x: x0,
                    y: y0,
                    full_width: w,
                    full_height: h,
                }),
                eye,
                stereo: None,
            };
            out.blit(&pixels(fs, st, view), x0, y0);
        }
    }
    out
}

#[test]
fn wall_tiles_stitch_into_the_full_frame_for_each_eye() {
    let (_root, store, fs) = service(FrameLimits::default());
    let mut st = state(&store);
    st.apply(&SceneEvent::SetLens {
        region: Some(Region::new([8, 8, 8], [24, 24, 24])),
    })
    .unwrap();
    let (w, h) = (90, 64);
    let full = pixels(&fs, &st, ViewSpec::new(w, h));
    assert!(
        full.pixels.iter().any(|&p| p != 0),
        "the frame shows something"
    );
    assert_eq!(stitched(&fs, &st, w, h, 3, 2, None).pixels, full.pixels);
    use voltile_core::camera::Eye;
    let eye = |e| ViewSpec {
        eye: Some(e),
        ..ViewSpec::new(w, h)
    };
    let left = pixels(&fs, &st, eye(Eye::Left));
    let right = pixels(&fs, &st, eye(Eye::Right));
    assert_ne!(left.pixels, right.pixels, "the eyes see different pictures");
    assert_ne!(left.pixels, full.pixels);
    assert_eq!(
        stitched(&fs, &st, w, h, 2, 1, Some(Eye::Left)).pixels,
        left.pixels
    );
    assert_eq!(
        stitched(&fs, &st, w, h, 1, 2, Some(Eye::Right)).pixels,
        right.pixels
    );
}

#[test]
fn levels_follow_the_budgets_and_the_scene_choice() {
    // 80×72×66 = 380160 voxels; level 1 is 40×36×33 = 47520.
    let (_root, store, fs) = service(FrameLimits {
        context_voxels: 50_000,
        lens_voxels: 16 * 16 * 16,
        volume_cache_bytes: 64 << 20,
    });
    let mut st = state(&store);
    st.apply(&SceneEvent::SetLens { region: None }).unwrap();
    let ds = fs.open("test", "b").unwrap();
    let lv = fs.levels(ds.as_ref(), &st);
    assert_eq!(lv.context, 1);
    assert_eq!(lv.lens, None);
    // A 16³ lens fits the lens budget at level 0, finer than the context: shown.
    let lens = Region::new([4, 4, 4], [20, 20, 20]);
    st.apply(&SceneEvent::SetLens { region: Some(lens) })
        .unwrap();
    assert_eq!(fs.levels(ds.as_ref(), &st).lens, Some((0, lens)));
    // A context fixed at level 0: the lens is not finer, so not shown.
    st.apply(&SceneEvent::SetLevels {
        context: LevelChoice::Fixed(0),
        lens: LevelChoice::Auto,
    })
    .unwrap();
    let lv = fs.levels(ds.as_ref(), &st);
    assert_eq!((lv.context, lv.lens), (0, None));
}

#[test]
fn a_moved_lens_is_assembled_from_the_previous_one_with_the_same_pixels() {
    let (_root, store, fs) = service(FrameLimits::default());
    let mut st = state(&store);
    st.apply(&SceneEvent::SetLens {
        region: Some(Region::new([8, 8, 8], [24, 24, 24])),
    })
    .unwrap();
    let view = ViewSpec::new(64, 48);
    pixels(&fs, &st, view);
    st.apply(&SceneEvent::MoveLens { delta: [4, 0, 2] })
        .unwrap();
    // This frame reuses the overlap with the cached lens before the move ...
    let reused = pixels(&fs, &st, view);
    // ... and equals a frame from a service that reads everything afresh.
    let fresh = FrameService::new(Arc::new(store.clone()), FrameLimits::default()).unwrap();
    assert_eq!(pixels(&fresh, &st, view).pixels, reused.pixels);
}

/// A scene's exaggeration draws the dataset as if its voxels were that much longer: the frame
/// of the blobs stretched ×2.5 along z equals the frame of the same blobs imported with z
/// spacing 2.5 (the independent truth: a placement the store gives), seen by the same camera.
/// The stretched volumes are cached apart, and going back to 1 gives the first picture again.
#[test]
fn an_exaggerated_scene_is_drawn_as_longer_voxels() {
    let (_root, store, fs) = service(FrameLimits::default());
    let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(80, 72, 66), VoxelType::U8);
    // The same voxels as the service's "b".
    let vol = voltile_core::Volume::<u8>::from_fn(spec.dims, |x, y, z| {
        voltile_formats::synth::voxel_value(&spec, x, y, z, 0) as u8
    });
    let mut r = voltile_formats::memory::MemoryReader::new(
        vol.into(),
        voltile_core::Spacing::from_array([1.0, 1.0, 2.5]),
        "tall blobs",
    );
    let opts = ImportOptions {
        chunk: 16,
        ..ImportOptions::default()
    };
    store.import("tall", &mut r, &opts, &NoProgress).unwrap();
    let view = ViewSpec {
        width: 96,
        height: 80,
        tile: None,
        eye: None,
        stereo: None,
    };
    let mut st = state(&store);
    let plain = pixels(&fs, &st, view);
    st.apply(&SceneEvent::SetExaggeration {
        factors: [1.0, 1.0, 2.5],
    })
    .unwrap();
    let stretched = pixels(&fs, &st, view);
    let mut tall = st.clone();
    tall.dataset = "tall".into();
    tall.exaggeration = [1.0; 3];
    assert_eq!(tall.spacing, store.info("tall").unwrap().spacing);
    let truth = pixels(&fs, &tall, view);
    assert_eq!(stretched.pixels, truth.pixels, "stretched vs imported tall");
    assert_ne!(stretched.pixels, plain.pixels);
    st.apply(&SceneEvent::SetExaggeration { factors: [1.0; 3] })
        .unwrap();
    let again = pixels(&fs, &st, view);
    let most = plain
        .pixels
        .iter()
        .zip(&again.pixels)
        .map(|(a, b)| a.abs_diff(*b))
        .max()
        .unwrap();
    // The camera went there and back through a stretch: equal to rounding.
    assert!(most <= 2, "back to 1: differs by {most}");
}

/// A wall tile that cannot see the lens neither loads nor draws it: each tile drawn by a
/// service of its own (as each wall rank has its own), the tiles away from the lens hold no
/// lens volume, and all the tiles still stitch into the full frame, lens and all, bit for bit.
#[test]
fn a_tile_away_from_the_lens_does_not_load_it() {
    // Context at level 1, the lens at level 0 (as in the levels test).
    let limits = FrameLimits {
        context_voxels: 50_000,
        lens_voxels: 16 * 16 * 16,
        volume_cache_bytes: 64 << 20,
    };
    let (_root, store, fs) = service(limits);
    let mut st = state(&store);
    st.apply(&SceneEvent::SetLens {
        region: Some(Region::new([4, 4, 4], [20, 20, 20])),
    })
    .unwrap();
    let (w, h, cols, rows) = (96, 72, 4, 4);
    let full = pixels(&fs, &st, ViewSpec::new(w, h));
    let ds = fs.open("test", "b").unwrap();
    let (ll, lr) = fs
        .levels(ds.as_ref(), &st)
        .lens
        .expect("the scene shows a lens");
    let t = FrameService::time_step(ds.as_ref(), &st);
    let mut out = Frame::new(w, h);
    let (mut with, mut without) = (0, 0);
    for r in 0..rows {
        for c in 0..cols {
            let (x0, y0, tw, th) = (c * w / cols, r * h / rows, w / cols, h / rows);
            let view = ViewSpec {
                width: tw,
                height: th,
                tile: Some(ViewTile {
                    x: x0,
                    y: y0,
                    full_width: w,
                    full_height: h,
                }),
                eye: None,
                stereo: None,
            };
            let rank = FrameService::new(Arc::new(store.clone()), limits).unwrap();
            let drawn = rank.draw(&st, &view, None, |_| Quality::default()).unwrap();
            let rds = rank.open("test", "b").unwrap();
            let held = rank.cached(rds.as_ref(), ll, t, Some(lr)).is_some();
            match drawn.levels.lens {
                Some(l) => {
                    assert_eq!(l, (ll, lr));
                    assert!(held, "tile ({c}, {r}) drew a lens it does not hold");
                    with += 1;
                }
                None => {
                    assert!(!held, "tile ({c}, {r}) loaded a lens it does not draw");
                    without += 1;
                }
            }
            out.blit(&drawn.frame, x0, y0);
        }
    }
    assert!(
        with >= 1 && without >= 4,
        "{with} tiles with the lens, {without} without"
    );
    assert_eq!(out.pixels, full.pixels, "the tiles stitched");
}
