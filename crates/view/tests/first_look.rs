//! The first look of a dataset (`voltile_view::first_state`: the transfer function computed from
//! its histograms, and the front camera) rendered through the real frame service, checked by
//! pixel statistics on phantoms with known materials: each boundary is visible (the skin does
//! not hide the bone; the bone changes the picture), and dense f32 data no longer give a uniform
//! grey cube.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use voltile_core::{AnyVolume, Dims, Spacing, Volume, VoxelType};
use voltile_formats::memory::MemoryReader;
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_formats::synth_ct::{self, CtPhantom, hu};
use voltile_ops::FirstLookRule;
use voltile_protocol::{SceneState, ViewSpec};
use voltile_render::{Frame, Overlays, Quality};
use voltile_store::{ImportOptions, NoProgress, Store};
use voltile_view::{FrameLimits, FrameService, first_state};

const N: u64 = 64;
const SIDE: u32 = 128;

fn import(store: &Store, name: &str, vol: AnyVolume) {
    let mut r = MemoryReader::new(vol, Spacing::default(), "test phantom");
    let opts = ImportOptions {
        chunk: 16,
        ..ImportOptions::default()
    };
    store.import(name, &mut r, &opts, &NoProgress).unwrap();
}

/// Nested spheres (as `synth_ct`'s `ct-spheres`) with the given values of air, tissue and
/// bone.
fn spheres<T: voltile_core::Voxel>(v: [f64; 3], to: impl Fn(f64) -> T) -> Volume<T> {
    let d = Dims::new(N, N, N);
    Volume::from_fn(d, |x, y, z| {
        // The phantom's partial-volume mix, re-expressed with these three values.
        let h = synth_ct::value(CtPhantom::Spheres, d, x as f64, y as f64, z as f64);
        let val = if h <= hu::SOFT_TISSUE {
            let t = (h - hu::AIR) / (hu::SOFT_TISSUE - hu::AIR);
            v[0] + (v[1] - v[0]) * t
        } else {
            let t = (h - hu::SOFT_TISSUE) / (hu::BONE - hu::SOFT_TISSUE);
            v[1] + (v[2] - v[1]) * t
        };
        to(val)
    })
}

fn draw(fs: &FrameService, st: &SceneState, name: &str) -> Frame {
    draw_sized(fs, st, name, SIDE)
}

fn draw_sized(fs: &FrameService, st: &SceneState, name: &str, side: u32) -> Frame {
    let view = ViewSpec {
        width: side,
        height: side,
        tile: None,
        eye: None,
        stereo: None,
    };
    // No overlays: only the volume's pixels.
    let f = fs
        .draw(st, &view, Some(Overlays::default()), |_| Quality::default())
        .unwrap()
        .frame;
    // FIRST_LOOK_PNG=DIR: keep the pictures to look at.
    if let Some(dir) = std::env::var_os("FIRST_LOOK_PNG") {
        let path = std::path::Path::new(&dir).join(format!("{name}.png"));
        voltile_view::save_png(&f, &path).unwrap();
    }
    f
}

fn luma(p: [u8; 4]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

/// Mean RGB of the pixels within `r0..r1` pixels of the image centre.
fn ring_mean(f: &Frame, r0: f64, r1: f64) -> [f64; 3] {
    let c = f.width as f64 / 2.0;
    let (mut s, mut n) = ([0.0; 3], 0.0f64);
    for y in 0..f.height {
        for x in 0..f.width {
            let r = ((x as f64 + 0.5 - c).powi(2) + (y as f64 + 0.5 - c).powi(2)).sqrt();
            if r >= r0 && r < r1 {
                let p = f.pixel(x, y);
                for k in 0..3 {
                    s[k] += p[k] as f64;
                }
                n += 1.0;
            }
        }
    }
    s.map(|v| v / n.max(1.0))
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// The radius (pixels from the centre) of the lit disc: the farthest pixel brighter than the
/// background.
fn disc_radius(f: &Frame) -> f64 {
    let c = f.width as f64 / 2.0;
    let mut r = 0.0f64;
    for y in 0..f.height {
        for x in 0..f.width {
            if luma(f.pixel(x, y)) > 8.0 {
                r = r.max(((x as f64 + 0.5 - c).powi(2) + (y as f64 + 0.5 - c).powi(2)).sqrt());
            }
        }
    }
    r
}

/// Renders the dataset with bone and the same one without (bone replaced by tissue), both with
/// the first look of the one with bone, and checks that the skin is seen (the tissue ring is
/// lit), that the bone shows through it (the centre of the picture changes with the bone) and
/// that the bone does not look like the skin.
fn check_boundaries(store: &Store, fs: &FrameService, with: &str, without: &str) -> FirstLookRule {
    let ds = store.dataset(with).unwrap();
    let st = first_state(&ds);
    let rule = voltile_ops::first_look(&ds).rule;
    let mut st_without = st.clone();
    st_without.dataset = without.to_string();
    let (a, b) = (draw(fs, &st, with), draw(fs, &st_without, without));
    let skin = disc_radius(&b);
    assert!(skin > 20.0, "{rule:?}: the tissue ball is seen ({skin} px)");
    // The bone ball's radius is 0.2 / 0.42 of the tissue ball's (a little more in perspective).
    let bone = skin * 0.2 / 0.42;
    let centre_with = ring_mean(&a, 0.0, 0.6 * bone);
    let centre_without = ring_mean(&b, 0.0, 0.6 * bone);
    let tissue_ring = ring_mean(&b, 1.4 * bone, 0.85 * skin);
    eprintln!(
        "{with}: {rule:?}, skin {skin:.1} px; centre with bone {centre_with:?}, without \
         {centre_without:?}; tissue ring {tissue_ring:?}"
    );
    // The skin boundary is visible, but not opaque: through it the bone changes the picture.
    assert!(
        tissue_ring.iter().sum::<f64>() / 3.0 > 15.0,
        "{with}: skin invisible {tissue_ring:?}"
    );
    assert!(
        dist(centre_with, centre_without) > 40.0,
        "{with}: the bone is hidden: {centre_with:?} vs {centre_without:?}"
    );
    // Not a uniform picture: the bone's disc differs from the ring of skin around it.
    assert!(
        dist(centre_with, ring_mean(&a, 1.4 * bone, 0.85 * skin)) > 25.0,
        "{with}: bone and skin look alike"
    );
    rule
}

#[test]
fn each_boundary_of_nested_spheres_is_visible() {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    // CT: air, soft tissue, bone in HU (i16).
    let hu_i16 = |v: f64| v.round() as i16;
    import(
        &store,
        "ct",
        spheres([hu::AIR, hu::SOFT_TISSUE, hu::BONE], hu_i16).into(),
    );
    import(
        &store,
        "ct-nobone",
        spheres([hu::AIR, hu::SOFT_TISSUE, hu::SOFT_TISSUE], hu_i16).into(),
    );
    // The same materials in other units (u8 0 / 100 / 200): no CT preset, the generic window
    // and the Kindlmann–Durkin boundaries of the gradient histogram must find them.
    let u8v = |v: f64| v.round() as u8;
    import(&store, "u8", spheres([0.0, 100.0, 200.0], u8v).into());
    import(
        &store,
        "u8-nobone",
        spheres([0.0, 100.0, 100.0], u8v).into(),
    );
    let fs = FrameService::new(Arc::new(store.clone()), FrameLimits::default()).unwrap();
    assert_eq!(
        check_boundaries(&store, &fs, "ct", "ct-nobone"),
        FirstLookRule::Hounsfield
    );
    let rule = check_boundaries(&store, &fs, "u8", "u8-nobone");
    assert!(
        matches!(rule, FirstLookRule::Window { boundaries } if boundaries >= 2),
        "{rule:?}"
    );
}

/// The standard deviation of the luminance over the pixels where the volume is (those not
/// plain background), and the fraction of those pixels.
fn spread(f: &Frame) -> (f64, usize) {
    let l: Vec<f64> = (0..f.height)
        .flat_map(|y| (0..f.width).map(move |x| (x, y)))
        .map(|(x, y)| luma(f.pixel(x, y)))
        .filter(|v| *v > 2.0)
        .collect();
    let m = l.iter().sum::<f64>() / l.len().max(1) as f64;
    let var = l.iter().map(|v| (v - m).powi(2)).sum::<f64>() / l.len().max(1) as f64;
    (var.sqrt(), l.len())
}

/// Dense f32 data (blobs over their whole box) and signed seismic amplitudes: the old default
/// (grayscale over the value range) made a nearly uniform grey box of the blobs; the first
/// look shows structure (a wide spread of brightness), and for the seismic cube both polarities.
#[test]
fn dense_f32_data_are_not_a_uniform_cube() {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    for (name, kind) in [("blobs", SynthKind::Blobs), ("seismic", SynthKind::Seismic)] {
        let spec = SynthSpec::new(kind, Dims::new(N, N, N), VoxelType::F32);
        let mut r = generator(&spec).unwrap();
        store
            .import(name, r.as_mut(), &ImportOptions::default(), &NoProgress)
            .unwrap();
    }
    let fs = FrameService::new(Arc::new(store.clone()), FrameLimits::default()).unwrap();
    let ds = store.dataset("blobs").unwrap();
    let st = first_state(&ds);
    let i = ds.info();
    let old = SceneState {
        tf: SceneState::for_dataset(&i.name, i.dims, i.spacing, 1, i.value_range).tf,
        ..st.clone()
    };

    let (new_f, old_f) = (
        draw(&fs, &st, "blobs"),
        draw(&fs, &old, "blobs-old-default"),
    );
    let ((s_new, n_new), (s_old, _)) = (spread(&new_f), spread(&old_f));
    eprintln!("blobs f32: spread first look {s_new:.1} over {n_new} px, old default {s_old:.1}");
    assert!(s_new > 1.5 * s_old && s_new > 20.0, "{s_new} vs {s_old}");
    let look = voltile_ops::first_look(&ds);
    assert!(
        matches!(look.rule, FirstLookRule::Window { .. }),
        "{:?}",
        look.rule
    );

    let ds = store.dataset("seismic").unwrap();
    assert_eq!(voltile_ops::first_look(&ds).rule, FirstLookRule::Signed);
    let f = draw(&fs, &first_state(&ds), "seismic");
    let px: Vec<[u8; 4]> = f
        .pixels
        .chunks(4)
        .map(|p| [p[0], p[1], p[2], p[3]])
        .collect();
    let red = px.iter().filter(|p| p[0] as i32 > p[2] as i32 + 30).count();
    let blue = px.iter().filter(|p| p[2] as i32 > p[0] as i32 + 30).count();
    eprintln!("seismic: {red} red px, {blue} blue px");
    assert!(red > 200 && blue > 200, "red {red} blue {blue}");
}

/// The first camera looks at the front: on the head phantom (face towards +y), the camera
/// stands on the +y side with +z up.
#[test]
fn the_first_camera_faces_the_front() {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    let mut r = synth_ct::generator(CtPhantom::Head, Dims::new(32, 32, 32)).unwrap();
    store
        .import("head", r.as_mut(), &ImportOptions::default(), &NoProgress)
        .unwrap();
    let st = first_state(&store.dataset("head").unwrap());
    let c = st.camera;
    assert!(c.eye[1] > c.target[1] + 30.0, "in front (+y): {:?}", c.eye);
    assert!(c.up[2] > 0.9, "head up: {:?}", c.up);
    assert!(st.shading, "CT is shaded");
    assert_eq!(st.tf.name, "ct");
}

/// With an orientation, "front" is the patient's anterior whatever the storage order: the same
/// head stored as an LPS series (as DICOM stores an axial scan: x towards the patient's left,
/// y posterior) faces −y, and a head whose voxel z runs inferior (feet first) keeps superior up.
#[test]
fn the_first_camera_follows_the_orientation() {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    let cases = [
        // (name, frame, directions, which voxel-axis sign the eye is on, up axis and sign)
        (
            "lps",
            voltile_core::Frame::Lps,
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            (1, -1.0),
            (2, 1.0),
        ),
        (
            "feet-first",
            voltile_core::Frame::Ras,
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            (1, -1.0),
            (2, -1.0),
        ),
    ];
    for (name, frame, directions, (front_axis, front_sign), (up_axis, up_sign)) in cases {
        let vol: AnyVolume = spheres([-1000.0, 40.0, 1000.0], |v| v as i16).into();
        let space = voltile_core::Space {
            frame,
            directions,
            ..voltile_core::Space::default()
        };
        let mut r =
            MemoryReader::new(vol, Spacing::default(), "oriented phantom").with_space(space);
        store
            .import(name, &mut r, &ImportOptions::default(), &NoProgress)
            .unwrap();
        let c = first_state(&store.dataset(name).unwrap()).camera;
        let toward = (c.eye[front_axis] - c.target[front_axis]) * front_sign;
        assert!(
            toward > 30.0,
            "{name}: eye {:?}, target {:?}",
            c.eye,
            c.target
        );
        assert!(c.up[up_axis] * up_sign > 0.9, "{name}: up {:?}", c.up);
    }
}

/// A dataset whose index axes are left-handed in physical space is drawn as the object is, not
/// as its mirror image. The same head, with a bone ball on the patient's right, is stored twice:
/// in RAS order, and with x reversed (x towards the patient's left, as a radiological NIfTI stores
/// it; the directions' determinant is −1). Drawn in index space the second is the mirror image
/// of the first; its first camera is mirrored, so both first pictures agree. The truth for "as
/// it is" is the RAS picture; that the test can tell is shown by the second drawn unmirrored,
/// which is the RAS picture flipped left to right.
#[test]
fn a_left_handed_dataset_is_drawn_as_it_is_not_its_mirror_image() {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    let d = Dims::new(N, N, N);
    let value = |x: f64, y: f64, z: f64| {
        let h = synth_ct::value(CtPhantom::Head, d, x, y, z);
        // The ball: on the patient's right (+x in RAS), at eye height, in front.
        let c = [0.8 * N as f64, 0.62 * N as f64, 0.6 * N as f64];
        let r2 = (x - c[0]).powi(2) + (y - c[1]).powi(2) + (z - c[2]).powi(2);
        if r2 < (0.14 * N as f64).powi(2) {
            hu::BONE
        } else {
            h
        }
        .round() as i16
    };
    for (name, dir_x) in [("ras", 1.0), ("las", -1.0)] {
        let vol = Volume::<i16>::from_fn(d, |x, y, z| {
            let xr = if dir_x > 0.0 { x } else { N - 1 - x };
            value(xr as f64, y as f64, z as f64)
        });
        let space = voltile_core::Space {
            frame: voltile_core::Frame::Ras,
            directions: [[dir_x, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            ..voltile_core::Space::default()
        };
        let mut r =
            MemoryReader::new(vol.into(), Spacing::default(), "oriented head").with_space(space);
        store
            .import(name, &mut r, &ImportOptions::default(), &NoProgress)
            .unwrap();
    }
    let fs = FrameService::new(Arc::new(store.clone()), FrameLimits::default()).unwrap();
    // Unshaded: the tetrahedral gradient is not mirror-symmetric (its four samples go to the
    // other four corners of the cube), which would add noise of its own.
    let unshaded = |name: &str| SceneState {
        shading: false,
        ..first_state(&store.dataset(name).unwrap())
    };
    let (ras, las) = (unshaded("ras"), unshaded("las"));
    assert!(!ras.camera.mirror && las.camera.mirror);
    let a = draw_sized(&fs, &ras, "ras", 160);
    let b = draw_sized(&fs, &las, "las", 160);
    let mut plain = las.clone();
    plain.camera.mirror = false;
    let c = draw_sized(&fs, &plain, "las-unmirrored", 160);
    let flipped = |f: &Frame| {
        let mut g = f.clone();
        for y in 0..f.height {
            for x in 0..f.width {
                let p = f.pixel(f.width - 1 - x, y);
                let i = 4 * (y * f.width + x) as usize;
                g.pixels[i..i + 4].copy_from_slice(&p);
            }
        }
        g
    };
    let diff = |p: &Frame, q: &Frame| {
        let n = (p.width * p.height) as f64;
        let mut s = 0.0;
        for y in 0..p.height {
            for x in 0..p.width {
                s += (luma(p.pixel(x, y)) - luma(q.pixel(x, y))).abs();
            }
        }
        s / n
    };
    let same = diff(&a, &b);
    let mirror_image = diff(&a, &flipped(&c));
    let unmirrored = diff(&a, &c);
    assert!(same < 1.0, "mirrored first look vs RAS: {same}");
    assert!(
        mirror_image < 1.0,
        "unmirrored = RAS flipped: {mirror_image}"
    );
    // The ball makes the head asymmetric: its mirror image is another picture.
    assert!(
        unmirrored > 8.0 * same.max(0.5),
        "unmirrored vs RAS: {unmirrored}"
    );
}

/// The CT head phantom at its first look (no click): the skin is seen, and the skull shows
/// through it (the acceptance of issue 12: bone and skin visible at 0 clicks). The same head with its bone replaced by soft tissue, drawn with the same scene,
/// is the truth to compare with: where the skull is, the picture must change.
#[test]
fn a_ct_head_shows_skin_and_bone_at_first_look() {
    const HEAD: u64 = 160;
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    let d = Dims::new(HEAD, HEAD, HEAD);
    let space =
        voltile_formats::VolumeReader::header(&*synth_ct::generator(CtPhantom::Head, d).unwrap())
            .space
            .clone();
    for (name, bone) in [("head", true), ("head-nobone", false)] {
        let vol = Volume::<i16>::from_fn(d, |x, y, z| {
            let h = synth_ct::value(CtPhantom::Head, d, x as f64, y as f64, z as f64);
            (if bone { h } else { h.min(hu::SOFT_TISSUE) }).round() as i16
        });
        let mut r = MemoryReader::new(vol.into(), Spacing::default(), "CT head phantom")
            .with_space(space.clone());
        store
            .import(name, &mut r, &ImportOptions::default(), &NoProgress)
            .unwrap();
    }
    let fs = FrameService::new(Arc::new(store.clone()), FrameLimits::default()).unwrap();
    let ds = store.dataset("head").unwrap();
    assert_eq!(voltile_ops::first_look(&ds).rule, FirstLookRule::Hounsfield);
    let st = first_state(&ds);
    let mut st_without = st.clone();
    st_without.dataset = "head-nobone".to_string();
    let (a, b) = (
        draw_sized(&fs, &st, "head", 320),
        draw_sized(&fs, &st_without, "head-nobone", 320),
    );
    // The skull alone (the `ct-bone` preset on the same scene): the first look must show its
    // shapes, so the two pictures' luminances correlate over the head.
    let mut st_bone = st.clone();
    st_bone.tf =
        voltile_core::tf::TransferFunction::preset(voltile_core::tf::Preset::CtBone, st.tf.domain);
    let skull = draw_sized(&fs, &st_bone, "head-bone-only", 320);
    let corr = {
        let pts: Vec<(f64, f64)> = (0..a.height)
            .flat_map(|y| (0..a.width).map(move |x| (x, y)))
            .filter(|&(x, y)| luma(a.pixel(x, y)) > 8.0 || luma(skull.pixel(x, y)) > 8.0)
            .map(|(x, y)| (luma(a.pixel(x, y)), luma(skull.pixel(x, y))))
            .collect();
        let n = pts.len().max(1) as f64;
        let (ma, mb) = (
            pts.iter().map(|p| p.0).sum::<f64>() / n,
            pts.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let cov: f64 = pts.iter().map(|p| (p.0 - ma) * (p.1 - mb)).sum();
        let va: f64 = pts.iter().map(|p| (p.0 - ma).powi(2)).sum();
        let vb: f64 = pts.iter().map(|p| (p.1 - mb).powi(2)).sum();
        cov / (va * vb).sqrt().max(1e-9)
    };
    eprintln!("correlation with the skull alone: {corr:.3}");
    // Over the head (the pixels the bone-less head lights): how lit and warm the skin is, and
    // how much the skull changes the picture.
    let (mut head, mut warm, mut changed, mut diff) = (0usize, 0usize, 0usize, 0.0f64);
    for y in 0..b.height {
        for x in 0..b.width {
            let (pa, pb) = (a.pixel(x, y), b.pixel(x, y));
            if luma(pb) <= 8.0 {
                continue;
            }
            head += 1;
            if pb[0] as f64 > pb[2] as f64 + 20.0 {
                warm += 1;
            }
            let dl = (luma(pa) - luma(pb)).abs() + (pa[2] as f64 - pb[2] as f64).abs();
            diff += dl;
            if dl > 25.0 {
                changed += 1;
            }
        }
    }
    let n = (b.width * b.height) as f64;
    let (head_f, warm_f, changed_f, diff_m) = (
        head as f64 / n,
        warm as f64 / head.max(1) as f64,
        changed as f64 / head.max(1) as f64,
        diff / head.max(1) as f64,
    );
    eprintln!(
        "head {head_f:.3} of the picture, warm {warm_f:.3}, changed by the bone {changed_f:.3}, \
         mean change {diff_m:.1}"
    );
    assert!(head_f > 0.05, "the head fills part of the view: {head_f}");
    assert!(warm_f > 0.6, "the skin is seen, in skin tones: {warm_f}");
    // The skull shows through the skin: it changes most of the head, by much, and the picture
    // has the skull's shapes. Measured (160³ at level 0, the default context budget of 192³):
    // 192.8 and 0.981; with the previous preset (skin 0.35 per voxel, tissue 0.004) 148.2 and
    // 0.960 — a skin-coloured head with the bone a glow behind it — and 119.8 and 0.929 when
    // that was drawn at level 1 (the former 128³ budget).
    assert!(
        changed_f > 0.6 && diff_m > 170.0,
        "the skull shows through the skin: {changed_f} of the head changed, by {diff_m} on average"
    );
    assert!(
        corr > 0.97,
        "the picture has the skull's shapes: correlation {corr}"
    );
}
