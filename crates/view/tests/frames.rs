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
use voltile_view::{ContextLoad, FrameLimits, FrameService};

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

/// Tile (`c`, `r`) of a `cols` × `rows` wall of a `w` × `h` virtual frame: its view and its
/// top-left corner in the frame.
fn tile_view(w: u32, h: u32, cols: u32, rows: u32, c: u32, r: u32) -> (ViewSpec, u32, u32) {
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
        eye: None,
        stereo: None,
    };
    (view, x0, y0)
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
            let (view, x0, y0) = tile_view(w, h, cols, rows, c, r);
            out.blit(&pixels(fs, st, ViewSpec { eye, ..view }), x0, y0);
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
        context_load: ContextLoad::Whole,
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
        context_load: ContextLoad::Whole,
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
            let (view, x0, y0) = tile_view(w, h, cols, rows, c, r);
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

/// A store that records the regions read from it (every level).
struct Recorded {
    store: Store,
    reads: Arc<std::sync::Mutex<Vec<(usize, Region)>>>,
}

struct RecordedDataset {
    inner: Arc<dyn voltile_view::SourceDataset>,
    reads: Arc<std::sync::Mutex<Vec<(usize, Region)>>>,
}

impl voltile_view::DataSource for Recorded {
    fn open(
        &self,
        dataset: &str,
    ) -> Result<Arc<dyn voltile_view::SourceDataset>, voltile_view::ViewError> {
        Ok(Arc::new(RecordedDataset {
            inner: voltile_view::DataSource::open(&self.store, dataset)?,
            reads: self.reads.clone(),
        }))
    }
}

impl voltile_view::SourceDataset for RecordedDataset {
    fn info(&self) -> &voltile_store::DatasetInfo {
        self.inner.info()
    }
    fn read(
        &self,
        level: usize,
        t: u64,
        region: &Region,
    ) -> Result<voltile_core::AnyVolume, voltile_view::ViewError> {
        self.reads.lock().unwrap().push((level, *region));
        self.inner.read(level, t, region)
    }
    fn read_into(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        out: &mut [u8],
    ) -> Result<(), voltile_view::ViewError> {
        self.reads.lock().unwrap().push((level, *region));
        self.inner.read_into(level, t, region, out)
    }
    fn chunk_shape(&self, level: usize) -> [u64; 3] {
        self.inner.chunk_shape(level)
    }
}

/// A wall rank (`ContextLoad::Seen`) reads only the chunks of the context level that its
/// tiles see, and its tiles still stitch into the full frame bit for bit — shaded, with a
/// clip plane, with and without a lens, perspective and orthographic, and again after the
/// camera turns, when each rank reads only chunks it did not hold. The truth for "only what
/// it sees": cameras looking straight down z, whose left half of the frame shows only the
/// volume's x below the camera's x, so the left tiles read no chunk a chunk and the margins
/// beyond it, and the right tiles none as far before it. The orthographic case is zoomed in
/// to 40 pixels a voxel, with its centre half a voxel before a chunk's edge, so that a chunk
/// left out for lack of the gradient's reach would change pixels at the tiles' seam.
#[test]
fn a_wall_rank_reads_only_the_chunks_its_tiles_see() {
    // Chunks of 8, so that level 1 (40×36×33) has 5×5×5 of them.
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(80, 72, 66), VoxelType::U8);
    let opts = ImportOptions {
        chunk: 8,
        ..ImportOptions::default()
    };
    let mut r = generator(&spec).unwrap();
    store.import("b", r.as_mut(), &opts, &NoProgress).unwrap();
    let k = 8;
    assert_eq!(store.dataset("b").unwrap().chunk_shape(1), Some([k; 3]));
    use voltile_core::camera::{Camera, Projection};
    let down_z = |x: f64| Camera::look_at([x, 36.0, 240.0], [x, 36.0, 33.0], [0.0, 1.0, 0.0]);
    let zoomed = Camera {
        projection: Projection::Orthographic { height: 8.0 },
        ..down_z(47.5)
    };
    // (lens, camera, the left tiles read chunks starting before, the right tiles chunks ending
    // after: level-0 voxels)
    let cases = [
        (false, down_z(40.0), 64, 16),
        (true, down_z(40.0), 64, 16),
        (false, zoomed, 56, 40),
    ];
    for (lens, camera, left_below, right_above) in cases {
        let limits = FrameLimits {
            // Level 0 as the context without a lens; level 1 under a level-0 lens.
            context_voxels: if lens { 50_000 } else { 400_000 },
            lens_voxels: 16 * 16 * 16,
            volume_cache_bytes: 64 << 20,
            context_load: ContextLoad::Whole,
        };
        let whole = FrameService::new(Arc::new(store.clone()), limits).unwrap();
        let mut st = state(&store);
        st.camera = camera;
        st.shading = true;
        st.clip_planes = vec![voltile_protocol::ClipPlane {
            point: [40.0, 20.0, 33.0],
            normal: [0.2, 1.0, 0.1],
        }];
        st.lens = lens.then(|| Region::new([8, 8, 8], [24, 24, 24]));
        let (w, h, cols, rows) = (480u32, 320u32, 2u32, 2u32);
        let seen_limits = FrameLimits {
            context_load: ContextLoad::Seen,
            ..limits
        };
        let ranks: Vec<_> = (0..cols * rows)
            .map(|_| {
                let reads = Arc::new(std::sync::Mutex::new(Vec::new()));
                let source = Recorded {
                    store: store.clone(),
                    reads: reads.clone(),
                };
                (
                    FrameService::new(Arc::new(source), seen_limits).unwrap(),
                    reads,
                )
            })
            .collect();
        let context = whole
            .levels(whole.open("test", "b").unwrap().as_ref(), &st)
            .context;
        assert_eq!(context, usize::from(lens));
        let level_dims = store.info("b").unwrap().levels[context].dims;
        let blocks = level_dims
            .to_array()
            .map(|n| n.div_ceil(k))
            .iter()
            .product::<u64>();
        for turn in [0.0, 0.15] {
            st.camera.orbit_by(turn, 0.0);
            let full = pixels(&whole, &st, ViewSpec::new(w, h));
            assert!(
                full.pixels.chunks(4).filter(|p| p[3] > 0).count() > 1000,
                "{camera:?}"
            );
            let mut out = Frame::new(w, h);
            for (i, (rank, reads)) in ranks.iter().enumerate() {
                let (c, r) = (i as u32 % cols, i as u32 / cols);
                let (view, x0, y0) = tile_view(w, h, cols, rows, c, r);
                let before = reads.lock().unwrap().len();
                let drawn = rank.draw(&st, &view, None, |_| Quality::default()).unwrap();
                assert_eq!(drawn.levels.context, context);
                out.blit(&drawn.frame, x0, y0);
                let reads = reads.lock().unwrap();
                let of_context = |r: &[(usize, Region)]| -> Vec<Region> {
                    r.iter()
                        .filter(|(l, _)| *l == context)
                        .map(|(_, r)| *r)
                        .collect()
                };
                let mut all = of_context(&reads);
                let now = of_context(&reads[before..]);
                all.sort_by_key(|r| (r.min, r.max));
                let n = all.len();
                all.dedup();
                assert_eq!(
                    all.len(),
                    n,
                    "lens {lens}, turn {turn}: tile {i} read a chunk twice"
                );
                let d = level_dims.to_array();
                for r in &now {
                    assert!(
                        (0..3)
                            .all(|a| r.min[a] % k == 0
                                && (r.max[a] == r.min[a] + k || r.max[a] == d[a])),
                        "tile {i} read {r}, not one chunk"
                    );
                }
                if turn == 0.0 {
                    // The left column sees x below the camera's only (level-0 voxels; f at level 1).
                    let f = 1 << context;
                    for r in &now {
                        if c == 0 {
                            assert!(
                                r.min[0] * f < left_below,
                                "{camera:?}: left tile {i} read {r}"
                            );
                        } else {
                            assert!(
                                r.max[0] * f > right_above,
                                "{camera:?}: right tile {i} read {r}"
                            );
                        }
                    }
                    assert!(
                        !now.is_empty() && (now.len() as u64) < blocks,
                        "lens {lens}: tile {i} read {} of {blocks} chunks",
                        now.len()
                    );
                }
            }
            assert_eq!(
                out.pixels, full.pixels,
                "lens {lens}, turn {turn}: stitched"
            );
        }
    }
}
