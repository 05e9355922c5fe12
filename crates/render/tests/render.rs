#![allow(clippy::unwrap_used)]
//! Integration tests of the ray caster against independent truths: brute-force MIP, analytic
//! sphere radii, tiles vs full frame, stereo vs mono, opacity correction across sample rates, and
//! golden images (regenerate with `VOLTILE_BLESS=1 cargo test -p voltile-render --test render`).

use voltile_core::camera::{Camera, Eye, PixelRect, Stereo};
use voltile_core::tf::{ControlPoint, Preset, TransferFunction};
use voltile_core::{Dims, Spacing, Volume};
use voltile_render::*;

const N: u64 = 48;

/// A ball of radius R with a linear radial ramp: v = 255·(1 − r/R) inside, 0 outside, plus a
/// small cube offset from the centre (to see orientation).
fn ball_u8(n: u64) -> Volume<u8> {
    let c = n as f64 / 2.0;
    let r0 = n as f64 * 0.4;
    Volume::from_fn(Dims::new(n, n, n), |x, y, z| {
        let (dx, dy, dz) = (x as f64 + 0.5 - c, y as f64 + 0.5 - c, z as f64 + 0.5 - c);
        let r = (dx * dx + dy * dy + dz * dz).sqrt();
        let mut v = (255.0 * (1.0 - r / r0)).clamp(0.0, 255.0);
        if x < n / 5 && y < n / 5 && z < n / 5 {
            v = 180.0;
        }
        v.round() as u8
    })
}

fn tf_ramp() -> TransferFunction {
    TransferFunction::from_points(
        [0.0, 255.0],
        vec![
            ControlPoint {
                value: 30.0,
                rgba: [0.0, 0.0, 0.0, 0.0],
            },
            ControlPoint {
                value: 120.0,
                rgba: [1.0, 0.6, 0.2, 0.15],
            },
            ControlPoint {
                value: 255.0,
                rgba: [1.0, 1.0, 1.0, 0.6],
            },
        ],
    )
}

fn camera(n: u64) -> Camera {
    let c = n as f64 / 2.0;
    Camera::orbit([c, c, c], n as f64 * 2.2, 30.0, 20.0)
}

fn diff_stats(a: &Frame, b: &Frame) -> (f64, u8) {
    let (mean, _, max) = diff_p99(a, b);
    (mean, max)
}

/// (mean, 99th percentile, max) of per-channel absolute differences.
fn diff_p99(a: &Frame, b: &Frame) -> (f64, u8, u8) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let mut d: Vec<u8> = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(x, y)| x.abs_diff(*y))
        .collect();
    let mean = d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64;
    d.sort_unstable();
    (mean, d[d.len() * 99 / 100], d[d.len() - 1])
}

fn settings(tf: TransferFunction) -> RenderSettings {
    RenderSettings::new(tf)
}

#[test]
fn opacity_correction_keeps_the_look_across_sample_rates() {
    let vol = RenderVolume::from_volume(ball_u8(N)).unwrap();
    let view = View::new(camera(N), 96, 72);
    let mut frames = Vec::new();
    for spv in [1.0, 2.0, 4.0] {
        let mut s = settings(tf_ramp());
        s.quality.samples_per_voxel = spv;
        let scene = Scene {
            context: &vol,
            lens: None,
            settings: s,
        };
        frames.push(render(&scene, &view).unwrap());
    }
    let (m12, p12, _) = diff_p99(&frames[0], &frames[1]);
    let (m24, p24, _) = diff_p99(&frames[1], &frames[2]);
    assert!(m12 < 1.5 && m24 < 1.0, "mean abs diff {m12} {m24}");
    assert!(
        p12 <= 12 && p24 <= 8,
        "99th percentile abs diff {p12} {p24}"
    );
    // Uncorrected opacities (the 1-sample table used at 4 samples per voxel) would be far off.
    let mut s = settings(tf_ramp());
    s.quality.samples_per_voxel = 4.0;
    s.opacity_unit_length = Some(0.25);
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s,
    };
    let wrong = render(&scene, &view).unwrap();
    let (mw, pw, _) = diff_p99(&frames[0], &wrong);
    eprintln!(
        "spv 1 vs 2: mean {m12:.3} p99 {p12}; 2 vs 4: mean {m24:.3} p99 {p24}; uncorrected 4: mean {mw:.3} p99 {pw}"
    );
    assert!(
        mw > 2.0 * m12 && pw > 2 * p12,
        "uncorrected differs clearly: {mw} {pw}"
    );
    // Without correction the images would differ a lot: check that sampling more does change the
    // number of samples taken, so the test is not trivially comparing identical renders.
    assert!(frames[2].stats.samples > 3 * frames[0].stats.samples);
}

#[test]
fn quadrant_tiles_stitch_bit_identically() {
    let src = MemorySource::pyramid_u8(ball_u8(N), 2, Spacing::default());
    let ctx = load_context(&src, 1).unwrap();
    let lens = load_lens(&src, 0, &voltile_core::Region::new([8, 8, 8], [30, 34, 28])).unwrap();
    for mode in [
        RenderMode::Composite,
        RenderMode::Mip,
        RenderMode::Isosurface { value: 100.0 },
    ] {
        let mut s = settings(tf_ramp());
        s.mode = mode;
        s.shading = Shading::on();
        s.overlays = Overlays {
            bounding_box: true,
            lens_box: true,
            axes: true,
        };
        let scene = Scene {
            context: &ctx,
            lens: Some(&lens),
            settings: s,
        };
        let (w, h) = (90u32, 70u32);
        let view = View::new(camera(N), w, h);
        let full = render(&scene, &view).unwrap();
        let mut stitched = Frame::new(w, h);
        for (x, y, tw, th) in [
            (0, 0, 45, 35),
            (45, 0, 45, 35),
            (0, 35, 45, 35),
            (45, 35, 45, 35),
        ] {
            let tile = render(&scene, &view.tile(PixelRect::new(x, y, tw, th))).unwrap();
            stitched.blit(&tile, x, y);
        }
        assert_eq!(stitched.pixels, full.pixels, "{mode:?}");
        assert!(
            full.pixels.chunks(4).any(|p| p[0] > 50),
            "something visible in {mode:?}"
        );
    }
}

#[test]
fn tiles_stitch_bit_identically_without_a_lens() {
    // Odd tile widths and a clip plane, shaded and unshaded: every pixel is computed from its
    // full-image position only.
    let vol = RenderVolume::from_volume(ball_u8(N)).unwrap();
    for shading in [Shading::default(), Shading::on()] {
        let mut s = settings(tf_ramp());
        s.shading = shading;
        s.clip_planes.push(ClipPlane {
            point: [20.0, 20.0, 20.0],
            normal: [0.2, 1.0, 0.1],
        });
        let scene = Scene {
            context: &vol,
            lens: None,
            settings: s,
        };
        let (w, h) = (91u32, 67u32);
        let view = View::new(camera(N), w, h);
        let full = render(&scene, &view).unwrap();
        let mut stitched = Frame::new(w, h);
        for (x, y, tw, th) in [
            (0, 0, 45, 30),
            (45, 0, 46, 30),
            (0, 30, 13, 37),
            (13, 30, 78, 37),
        ] {
            let tile = render(&scene, &view.tile(PixelRect::new(x, y, tw, th))).unwrap();
            stitched.blit(&tile, x, y);
        }
        assert_eq!(stitched.pixels, full.pixels);
        assert!(full.pixels.chunks(4).any(|p| p[0] > 50));
    }
}

#[test]
fn tiles_stitch_bit_identically_at_image_scales_below_one() {
    // A tiled render at image scale s is defined as the same pixels of the whole image rendered
    // at scale s: the small image is the whole image scaled, each tile ray casts its part of it
    // (plus a pixel of margin) and upscales from whole-image positions.
    let src = MemorySource::pyramid_u8(ball_u8(N), 2, Spacing::default());
    let ctx = load_context(&src, 1).unwrap();
    let lens = load_lens(&src, 0, &voltile_core::Region::new([8, 8, 8], [30, 34, 28])).unwrap();
    for (scale, shading) in [
        (0.5f32, Shading::default()),
        (0.35, Shading::on()),
        (0.73, Shading::default()),
    ] {
        let mut s = settings(tf_ramp());
        s.shading = shading;
        s.quality = Quality {
            image_scale: scale,
            samples_per_voxel: 1.0,
        };
        s.overlays = Overlays {
            bounding_box: true,
            lens_box: true,
            axes: false,
        };
        let scene = Scene {
            context: &ctx,
            lens: Some(&lens),
            settings: s,
        };
        let (w, h) = (91u32, 67u32);
        let view = View::new(camera(N), w, h);
        let full = render(&scene, &view).unwrap();
        let mut stitched = Frame::new(w, h);
        for (x, y, tw, th) in [
            (0, 0, 45, 30),
            (45, 0, 46, 30),
            (0, 30, 13, 37),
            (13, 30, 1, 37),
            (14, 30, 77, 1),
            (14, 31, 77, 36),
        ] {
            let tile = render(&scene, &view.tile(PixelRect::new(x, y, tw, th))).unwrap();
            assert_eq!((tile.width, tile.height), (tw, th));
            stitched.blit(&tile, x, y);
        }
        assert_eq!(stitched.pixels, full.pixels, "scale {scale}");
        assert!(full.pixels.chunks(4).any(|p| p[0] > 50), "scale {scale}");
    }
}

#[test]
fn zero_separation_stereo_equals_mono() {
    let vol = RenderVolume::from_volume(ball_u8(N)).unwrap();
    let mut s = settings(tf_ramp());
    s.shading = Shading::on();
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s,
    };
    let cam = camera(N);
    let mono = render(&scene, &View::new(cam, 64, 48)).unwrap();
    let st = Stereo {
        eye_separation: 0.0,
        focal_distance: cam.distance(),
    };
    for eye in [Eye::Left, Eye::Right] {
        let f = render(&scene, &View::eye(cam, 64, 48, eye, st)).unwrap();
        assert_eq!(f.pixels, mono.pixels);
    }
    // With separation the eyes differ from each other.
    let st = Stereo {
        eye_separation: 4.0,
        focal_distance: cam.distance(),
    };
    let l = render(&scene, &View::eye(cam, 64, 48, Eye::Left, st)).unwrap();
    let r = render(&scene, &View::eye(cam, 64, 48, Eye::Right, st)).unwrap();
    assert_ne!(l.pixels, r.pixels);
}

#[test]
fn mip_equals_brute_force_max_along_axis_rays() {
    let n = 32u64;
    // A deterministic pseudo-random volume with sparse bright spots.
    let v = Volume::<u8>::from_fn(Dims::new(n, n, n), |x, y, z| {
        let h = (x * 73856093) ^ (y * 19349663) ^ (z * 83492791);
        if h % 17 == 0 {
            (h % 256) as u8
        } else {
            (h % 40) as u8
        }
    });
    let vol = RenderVolume::from_volume(v.clone()).unwrap();
    let mut s = settings(TransferFunction::preset(Preset::Grayscale, [0.0, 255.0]));
    s.mode = RenderMode::Mip;
    // Samples on voxel centres: without the jittered starts, which move them off by a
    // per-pixel fraction of a step.
    s.jitter = false;
    // Fully opaque gray: pixel = value.
    s.tf.points = vec![
        ControlPoint {
            value: 0.0,
            rgba: [0.0, 0.0, 0.0, 1.0],
        },
        ControlPoint {
            value: 255.0,
            rgba: [1.0, 1.0, 1.0, 1.0],
        },
    ];
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s,
    };
    // Orthographic, looking down −z, pixel centres on voxel centres, samples on voxel centres.
    let c = n as f64 / 2.0;
    // Looking along +z with up = −y puts +x to the right and +y down the image.
    let cam = Camera::look_at([c, c, -99.5], [c, c, 0.5], [0.0, -1.0, 0.0]).orthographic(n as f64);
    let b = cam.basis().unwrap();
    assert_eq!((b.right, b.up), ([1.0, 0.0, 0.0], [0.0, -1.0, 0.0]));
    let view = View::new(cam, n as u32, n as u32);
    let f = render(&scene, &view).unwrap();
    let mut worst = 0i32;
    for py in 0..n {
        for px in 0..n {
            let truth = (0..n).map(|z| v.get(px, py, z)).max().unwrap() as i32;
            let got = f.pixel(px as u32, py as u32)[0] as i32;
            worst = worst.max((got - truth).abs());
        }
    }
    assert!(worst <= 1, "worst MIP error {worst}");
}

#[test]
fn probe_hits_the_sphere_at_the_analytic_radius() {
    let n = 64u64;
    let c = n as f64 / 2.0;
    let r0 = 20.0;
    // v = 100 + 5·(r0 − r): the 100-isosurface is the sphere of radius r0.
    let v = Volume::<f32>::from_fn(Dims::new(n, n, n), |x, y, z| {
        let (dx, dy, dz) = (x as f64 + 0.5 - c, y as f64 + 0.5 - c, z as f64 + 0.5 - c);
        (100.0 + 5.0 * (r0 - (dx * dx + dy * dy + dz * dz).sqrt())) as f32
    });
    let vol = RenderVolume::from_volume(v).unwrap();
    let cam = Camera::orbit([c, c, c], 150.0, 40.0, 25.0);
    let view = View::new(cam, 64, 64);
    // Isosurface mode: the hit is on the sphere.
    let mut s = settings(TransferFunction::preset(Preset::Grayscale, [0.0, 300.0]));
    s.mode = RenderMode::Isosurface { value: 100.0 };
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s,
    };
    for (px, py) in [(32.0, 32.0), (25.5, 30.5), (40.0, 38.0)] {
        let hit = probe(&scene, &view, px, py, 0.5).unwrap().expect("hit");
        let r =
            ((hit.world[0] - c).powi(2) + (hit.world[1] - c).powi(2) + (hit.world[2] - c).powi(2))
                .sqrt();
        assert!((r - r0).abs() < 0.05, "iso radius {r}");
        assert!((hit.value - 100.0).abs() < 8.0, "value {}", hit.value);
        assert_eq!(hit.source, ProbeSource::Context);
    }
    // A miss.
    assert!(probe(&scene, &view, 0.5, 0.5, 0.5).unwrap().is_none());
    // Composite mode with an opaque step at 100: accumulated opacity passes 0.5 at the surface.
    let mut s = settings(TransferFunction::from_points(
        [0.0, 300.0],
        vec![
            ControlPoint {
                value: 99.0,
                rgba: [1.0, 1.0, 1.0, 0.0],
            },
            ControlPoint {
                value: 100.0,
                rgba: [1.0, 1.0, 1.0, 1.0],
            },
        ],
    ));
    s.quality.samples_per_voxel = 8.0;
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s,
    };
    let hit = probe(&scene, &view, 32.0, 32.0, 0.5).unwrap().expect("hit");
    let r = ((hit.world[0] - c).powi(2) + (hit.world[1] - c).powi(2) + (hit.world[2] - c).powi(2))
        .sqrt();
    assert!((r - r0).abs() < 0.2, "composite radius {r}");
    // Out-of-image probe positions are refused.
    assert!(probe(&scene, &view, -1.0, 3.0, 0.5).is_err());
}

#[test]
fn isosurface_cut_by_a_clip_plane_or_the_camera_shows_a_cap() {
    let n = 64u64;
    let c = n as f64 / 2.0;
    let r0 = 20.0;
    // v = 100 + 5·(r0 − r): the 100-isosurface is the sphere of radius r0, values inside > 100.
    let v = Volume::<f32>::from_fn(Dims::new(n, n, n), |x, y, z| {
        let (dx, dy, dz) = (x as f64 + 0.5 - c, y as f64 + 0.5 - c, z as f64 + 0.5 - c);
        (100.0 + 5.0 * (r0 - (dx * dx + dy * dy + dz * dz).sqrt())) as f32
    });
    let vol = RenderVolume::from_volume(v).unwrap();
    let mut s = settings(TransferFunction::preset(Preset::Grayscale, [0.0, 300.0]));
    s.mode = RenderMode::Isosurface { value: 100.0 };
    s.shading = Shading::on();
    // Looking down −z (orthographic, headlight); the plane z = c keeps z ≤ c and cuts the sphere.
    s.clip_planes.push(ClipPlane {
        point: [c, c, c],
        normal: [0.0, 0.0, -1.0],
    });
    let cam = Camera::look_at([c, c, 200.0], [c, c, c], [0.0, 1.0, 0.0]).orthographic(n as f64);
    let view = View::new(cam, 64, 64);
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s.clone(),
    };
    let f = render(&scene, &view).unwrap();
    // The cap: the disc of radius r0 on the plane, grey 1/3 lit head-on: 1/3·(ka + kd) + ks.
    let expect = ((1.0f64 / 3.0 * (0.3 + 0.7) + 0.3) * 255.0).round() as i32;
    let mut inside = 0;
    for y in 0..64u32 {
        for x in 0..64u32 {
            let (dx, dy) = (x as f64 + 0.5 - c, y as f64 + 0.5 - c);
            if (dx * dx + dy * dy).sqrt() < 0.85 * r0 {
                let p = f.pixel(x, y);
                assert!(
                    (p[0] as i32 - expect).abs() <= 2,
                    "({x},{y}) {p:?} vs {expect}"
                );
                assert_eq!(p[3], 255);
                inside += 1;
            }
        }
    }
    assert!(inside > 800);
    // The probe reports the point on the cut face, with the data value there.
    let hit = probe(&scene, &view, 32.0, 32.0, 0.5)
        .unwrap()
        .expect("cap hit");
    assert!((hit.world[2] - c).abs() < 1e-6, "hit {:?}", hit.world);
    assert!(hit.value > 190.0, "value {}", hit.value);
    // Rays that miss the disc but cross the plane inside the box still see nothing.
    assert_eq!(f.pixel(1, 1), [0, 0, 0, 255]);
    // A crop box cutting the sphere at the same plane gives the same cap.
    let mut sc = s.clone();
    sc.clip_planes.clear();
    sc.crop = Some(([0.0; 3], [n as f64, n as f64, c]));
    let cropped = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: sc,
        },
        &view,
    )
    .unwrap();
    assert_eq!(cropped.pixel(32, 32), f.pixel(32, 32));
    assert_eq!(cropped.pixel(20, 40), f.pixel(20, 40));

    // Camera inside the surface: every pixel shows the cap at the near plane.
    let mut s2 = s.clone();
    s2.clip_planes.clear();
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s2,
    };
    let inner = Camera::look_at([c, c, c + 2.0], [c, c, c], [0.0, 1.0, 0.0]);
    let view = View::new(inner, 32, 24);
    let f = render(&scene, &view).unwrap();
    assert!(
        f.pixels.chunks(4).all(|p| p[3] == 255 && p[0] > 40),
        "camera inside: a hole in the cap"
    );
    let hit = probe(&scene, &view, 16.0, 12.0, 0.5)
        .unwrap()
        .expect("cap hit");
    let r = ((hit.world[0] - c).powi(2) + (hit.world[1] - c).powi(2) + (hit.world[2] - c).powi(2))
        .sqrt();
    assert!(r < 3.0, "cap at the camera, found r = {r}");
}

#[test]
fn clip_plane_removes_half() {
    let vol = RenderVolume::from_volume(ball_u8(N)).unwrap();
    let c = N as f64 / 2.0;
    // Look down −z with x to the right; clip away x < centre.
    let cam = Camera::look_at([c, c, 200.0], [c, c, c], [0.0, 1.0, 0.0]).orthographic(N as f64);
    let view = View::new(cam, 48, 48);
    let mut s = settings(tf_ramp());
    let full = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: s.clone(),
        },
        &view,
    )
    .unwrap();
    s.clip_planes.push(ClipPlane {
        point: [c, c, c],
        normal: [1.0, 0.0, 0.0],
    });
    let clipped = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: s.clone(),
        },
        &view,
    )
    .unwrap();
    let lum = |f: &Frame, x0: u32, x1: u32| -> u64 {
        (0..f.height)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .map(|(x, y)| f.pixel(x, y)[0] as u64)
            .sum()
    };
    // The camera's right vector is −x here (looking down −z with +y up gives right = −x? check):
    let b = cam.basis().unwrap();
    let (kept, gone) = if b.right[0] > 0.0 {
        ((24, 48), (0, 24))
    } else {
        ((0, 24), (24, 48))
    };
    assert_eq!(lum(&clipped, gone.0, gone.1), 0, "clipped half is empty");
    assert!(lum(&full, gone.0, gone.1) > 1000);
    let (a, bb) = (lum(&clipped, kept.0, kept.1), lum(&full, kept.0, kept.1));
    assert!(a > 0 && a <= bb, "kept half still visible: {a} vs {bb}");
    // A plane facing the camera, keeping z ≤ centre: rays enter through it, and the cut face
    // shows the data there (bright ball centre) only when asked to.
    let mut s = settings(tf_ramp());
    s.clip_planes.push(ClipPlane {
        point: [c, c, c],
        normal: [0.0, 0.0, -1.0],
    });
    let open = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: s.clone(),
        },
        &view,
    )
    .unwrap();
    s.cut_face_opacity = Some(1.0);
    let faced = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: s,
        },
        &view,
    )
    .unwrap();
    assert!(
        faced.pixel(24, 24)[0] >= 250,
        "cut face shows the dense centre: {:?}",
        faced.pixel(24, 24)
    );
    assert!(open.pixel(24, 24)[0] < faced.pixel(24, 24)[0]);
    // A crop box keeps only its inside.
    let mut s = settings(tf_ramp());
    s.crop = Some(([0.0, 0.0, 0.0], [N as f64, c, N as f64]));
    let cropped = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: s,
        },
        &view,
    )
    .unwrap();
    let rows = |f: &Frame, y0: u32, y1: u32| -> u64 {
        (y0..y1)
            .flat_map(|y| (0..48).map(move |x| (x, y)))
            .map(|(x, y)| f.pixel(x, y)[0] as u64)
            .sum()
    };
    let (top, bottom) = (rows(&cropped, 0, 24), rows(&cropped, 24, 48));
    assert!(
        top == 0 || bottom == 0,
        "one half cropped away ({top}, {bottom})"
    );
    assert!(top + bottom > 0);
}

#[test]
fn lens_region_shows_fine_data() {
    // Fine level: a checkerboard of 1-voxel stripes; its coarse level averages them to gray.
    let n = 32u64;
    let fine = Volume::<u8>::from_fn(
        Dims::new(n, n, n),
        |x, _, _| if x % 2 == 0 { 250 } else { 10 },
    );
    let src = MemorySource::pyramid_u8(fine, 2, Spacing::default());
    let ctx = load_context(&src, 1).unwrap();
    let lens = load_lens(&src, 0, &voltile_core::Region::new([8, 8, 0], [24, 24, 32])).unwrap();
    let mut s = settings(TransferFunction::preset(Preset::Grayscale, [0.0, 255.0]));
    s.tf.points = vec![
        ControlPoint {
            value: 0.0,
            rgba: [0.0, 0.0, 0.0, 1.0],
        },
        ControlPoint {
            value: 255.0,
            rgba: [1.0, 1.0, 1.0, 1.0],
        },
    ];
    let c = n as f64 / 2.0;
    // One pixel per fine voxel, pixel centres on voxel centres.
    let cam = Camera::look_at([c, c, -100.0], [c, c, 0.0], [0.0, -1.0, 0.0]).orthographic(n as f64);
    let view = View::new(cam, 32, 32);
    let with = render(
        &Scene {
            context: &ctx,
            lens: Some(&lens),
            settings: s.clone(),
        },
        &view,
    )
    .unwrap();
    let without = render(
        &Scene {
            context: &ctx,
            lens: None,
            settings: s,
        },
        &view,
    )
    .unwrap();
    // Inside the lens (x, y in 8..24): full-contrast stripes; outside: flat coarse gray.
    let contrast = |f: &Frame, x0: u32, x1: u32, y: u32| -> i32 {
        let v: Vec<i32> = (x0..x1).map(|x| f.pixel(x, y)[0] as i32).collect();
        v.iter().max().unwrap() - v.iter().min().unwrap()
    };
    assert!(
        contrast(&with, 10, 22, 16) > 200,
        "fine stripes in the lens"
    );
    assert!(contrast(&without, 10, 22, 16) < 20, "coarse data is flat");
    assert!(
        contrast(&with, 0, 6, 2) < 20,
        "outside the lens stays coarse"
    );
    assert!(
        contrast(&with, 0, 6, 16) < 20,
        "left of the lens stays coarse"
    );
}

#[test]
fn voxel_types_render_alike() {
    let v8 = ball_u8(32);
    let view = View::new(camera(32), 48, 40);
    let tf = tf_ramp();
    let render_vol = |rv: RenderVolume, tf: TransferFunction| {
        let mut s = settings(tf);
        s.shading = Shading::on();
        render(
            &Scene {
                context: &rv,
                lens: None,
                settings: s,
            },
            &view,
        )
        .unwrap()
    };
    let base = render_vol(RenderVolume::from_volume(v8.clone()).unwrap(), tf.clone());
    let d = v8.dims();
    let v16 =
        Volume::<u16>::from_vec(d, v8.data().iter().map(|&x| x as u16 * 256).collect()).unwrap();
    let mut tf16 = tf.clone();
    tf16.domain = [0.0, 255.0 * 256.0];
    for p in &mut tf16.points {
        p.value *= 256.0;
    }
    let vi16 =
        Volume::<i16>::from_vec(d, v8.data().iter().map(|&x| x as i16 - 1000).collect()).unwrap();
    let mut tfi = tf.clone();
    tfi.domain = [-1000.0, -745.0];
    for p in &mut tfi.points {
        p.value -= 1000.0;
    }
    let vf =
        Volume::<f32>::from_vec(d, v8.data().iter().map(|&x| x as f32 / 255.0).collect()).unwrap();
    let mut tff = tf.clone();
    tff.domain = [0.0, 1.0];
    for p in &mut tff.points {
        p.value /= 255.0;
    }
    for (name, f) in [
        (
            "u16",
            render_vol(RenderVolume::from_volume(v16).unwrap(), tf16),
        ),
        (
            "i16",
            render_vol(RenderVolume::from_volume(vi16).unwrap(), tfi),
        ),
        (
            "f32",
            render_vol(RenderVolume::from_volume(vf).unwrap(), tff),
        ),
    ] {
        let (mean, max) = diff_stats(&base, &f);
        assert!(mean < 0.5 && max < 12, "{name}: mean {mean} max {max}");
    }
}

#[test]
fn bad_input_is_refused_or_rendered_sensibly() {
    let vol = RenderVolume::from_volume(ball_u8(16)).unwrap();
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: settings(tf_ramp()),
    };
    // Image sizes.
    for (w, h) in [(0, 10), (10, 0), (100_000, 100_000), (20_000, 10)] {
        let e = render(&scene, &View::new(camera(16), w, h));
        assert!(matches!(e, Err(RenderError::ImageSize { .. })), "{w}×{h}");
    }
    // Invalid transfer functions.
    assert!(TransferFunction::from_json("{\"domain\": [1, 0]}").is_err());
    assert!(TransferFunction::from_json("not json").is_err());
    let mut bad = settings(tf_ramp());
    bad.tf.domain = [5.0, 5.0];
    assert!(matches!(
        render(
            &Scene {
                context: &vol,
                lens: None,
                settings: bad
            },
            &View::new(camera(16), 8, 8)
        ),
        Err(RenderError::TransferFunction(_))
    ));
    // Degenerate camera.
    let mut cam = camera(16);
    cam.target = cam.eye;
    assert!(matches!(
        render(&scene, &View::new(cam, 8, 8)),
        Err(RenderError::Camera(_))
    ));
    // Camera inside the volume: renders what is in front.
    let inside = Camera::look_at([8.0, 8.0, 8.0], [8.0, 16.0, 8.0], [0.0, 0.0, 1.0]);
    let f = render(&scene, &View::new(inside, 32, 32)).unwrap();
    assert!(f.pixels.chunks(4).any(|p| p[0] > 0));
    // One voxel thick volume, every mode (face-on, the isosurface of a z-constant field is
    // edge-on and may show nothing).
    let thin = RenderVolume::from_volume(Volume::<u8>::from_fn(Dims::new(16, 16, 1), |x, y, _| {
        (x * 16 + y) as u8
    }))
    .unwrap();
    for mode in [
        RenderMode::Composite,
        RenderMode::Mip,
        RenderMode::Isosurface { value: 100.0 },
    ] {
        let mut s = settings(TransferFunction::preset(Preset::Hot, [0.0, 255.0]));
        s.mode = mode;
        s.shading = Shading::on();
        let cam = Camera::look_at([8.0, 8.0, 30.0], [8.0, 8.0, 0.5], [0.0, 1.0, 0.0]);
        let f = render(
            &Scene {
                context: &thin,
                lens: None,
                settings: s,
            },
            &View::new(cam, 24, 24),
        )
        .unwrap();
        assert!(
            matches!(mode, RenderMode::Isosurface { .. }) || f.pixels.chunks(4).any(|p| p[0] > 0),
            "{mode:?}"
        );
    }
    // NaN in float data: transparent there, no panic, neighbours still render.
    let nan = Volume::<f32>::from_fn(Dims::new(16, 16, 16), |x, y, z| {
        if (x + y + z) % 3 == 0 {
            f32::NAN
        } else {
            200.0
        }
    });
    let nv = RenderVolume::from_volume(nan).unwrap();
    for mode in [
        RenderMode::Composite,
        RenderMode::Mip,
        RenderMode::Isosurface { value: 100.0 },
    ] {
        let mut s = settings(tf_ramp());
        s.mode = mode;
        s.shading = Shading::on();
        let f = render(
            &Scene {
                context: &nv,
                lens: None,
                settings: s,
            },
            &View::new(camera(16), 24, 24),
        )
        .unwrap();
        assert_eq!(f.pixels.len(), 24 * 24 * 4);
    }
    let all_nan =
        RenderVolume::from_volume(Volume::<f32>::from_fn(Dims::new(4, 4, 4), |_, _, _| {
            f32::NAN
        }))
        .unwrap();
    let f = render(
        &Scene {
            context: &all_nan,
            lens: None,
            settings: settings(tf_ramp()),
        },
        &View::new(camera(4), 8, 8),
    )
    .unwrap();
    assert!(f.pixels.chunks(4).all(|p| p == [0, 0, 0, 255]));
    // Bad settings.
    let mut s = settings(tf_ramp());
    s.quality.image_scale = 0.0;
    assert!(
        render(
            &Scene {
                context: &vol,
                lens: None,
                settings: s
            },
            &View::new(camera(16), 8, 8)
        )
        .is_err()
    );
    let mut s = settings(tf_ramp());
    s.clip_planes = vec![
        ClipPlane {
            point: [0.0; 3],
            normal: [1.0, 0.0, 0.0]
        };
        7
    ];
    assert!(
        render(
            &Scene {
                context: &vol,
                lens: None,
                settings: s
            },
            &View::new(camera(16), 8, 8)
        )
        .is_err()
    );
}

#[test]
fn image_scale_and_slices() {
    let v = ball_u8(32);
    let vol = RenderVolume::from_volume(v.clone()).unwrap();
    let mut s = settings(tf_ramp());
    s.quality.image_scale = 0.5;
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s.clone(),
    };
    let view = View::new(camera(32), 64, 48);
    let low = render(&scene, &view).unwrap();
    assert_eq!((low.width, low.height), (64, 48));
    assert!(low.stats.rays == 32 * 24);
    s.quality.image_scale = 1.0;
    let full = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: s.clone(),
        },
        &view,
    )
    .unwrap();
    let (mean, _) = diff_stats(&low, &full);
    assert!(
        mean < 6.0,
        "upscaled half-resolution image close to full: {mean}"
    );
    // Axial slice at z = 10.5 (voxel centre 10), one pixel per voxel, window/level = identity.
    let scene = Scene {
        context: &vol,
        lens: None,
        settings: s,
    };
    let sl = slice_image(
        &scene,
        &SlicePlane::Axial { z: 10.5 },
        SliceColor::WindowLevel {
            window: 255.0,
            level: 127.5,
        },
        32,
        32,
    )
    .unwrap();
    for (x, y) in [(0u32, 0u32), (16, 16), (20, 9), (31, 31)] {
        assert_eq!(
            sl.pixel(x, y)[0],
            v.get(x as u64, y as u64, 10),
            "({x},{y})"
        );
    }
    // Oblique plane equal to the axial one.
    let ob = slice_image(
        &scene,
        &SlicePlane::Oblique {
            center: [16.0, 16.0, 10.5],
            normal: [0.0, 0.0, 1.0],
            up: [0.0, -1.0, 0.0],
            width: 32.0,
        },
        SliceColor::WindowLevel {
            window: 255.0,
            level: 127.5,
        },
        32,
        32,
    )
    .unwrap();
    assert_eq!(ob.pixels, sl.pixels);
    let tfs = slice_image(
        &scene,
        &SlicePlane::Coronal { y: 16.0 },
        SliceColor::TransferFunction,
        40,
        20,
    )
    .unwrap();
    assert_eq!(tfs.pixels.len(), 40 * 20 * 4);
    assert!(
        slice_image(
            &scene,
            &SlicePlane::Sagittal { x: 3.0 },
            SliceColor::TransferFunction,
            0,
            5
        )
        .is_err()
    );
    // Slices inside the 3D view are opaque.
    let mut s = settings(tf_ramp());
    s.slices_in_view = vec![(Axis::Z, 16.0)];
    let f = render(
        &Scene {
            context: &vol,
            lens: None,
            settings: s,
        },
        &View::new(camera(32), 32, 32),
    )
    .unwrap();
    assert!(f.pixels.chunks(4).filter(|p| p[3] == 255).count() > 100);
}

/// Compares a frame with a stored golden PNG (mean abs difference ≤ 1.0, 99th percentile ≤ 8),
/// or rewrites it when VOLTILE_BLESS=1.
fn golden(name: &str, f: &Frame) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let path = dir.join(format!("{name}.png"));
    if std::env::var("VOLTILE_BLESS").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(&dir).unwrap();
        voltile_formats::image::write_png(
            &path,
            f.width,
            f.height,
            voltile_formats::image::PixelFormat::Rgba8,
            &f.pixels,
        )
        .unwrap();
        return;
    }
    let file = std::fs::File::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run with VOLTILE_BLESS=1)", path.display()));
    let dec = png::Decoder::new(std::io::BufReader::new(file));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(
        (info.width, info.height),
        (f.width, f.height),
        "{name}: size"
    );
    let mut d: Vec<u8> = buf[..info.buffer_size()]
        .iter()
        .zip(&f.pixels)
        .map(|(a, b)| a.abs_diff(*b))
        .collect();
    let mean = d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64;
    d.sort_unstable();
    let p99 = d[d.len() * 99 / 100];
    assert!(
        mean <= 1.0 && p99 <= 8,
        "{name}: mean {mean} p99 {p99} vs golden"
    );
}

#[test]
fn golden_images() {
    let vol = RenderVolume::from_volume(ball_u8(N)).unwrap();
    let c = N as f64 / 2.0;
    let view = View::new(
        Camera::orbit([c, c, c], N as f64 * 1.5, 30.0, 20.0),
        128,
        96,
    );
    let mut cases: Vec<(&str, RenderSettings)> = Vec::new();
    let mut s = settings(tf_ramp());
    cases.push(("composite", s.clone()));
    s.shading = Shading::on();
    s.overlays = Overlays {
        bounding_box: true,
        lens_box: false,
        axes: true,
    };
    cases.push(("composite_shaded", s.clone()));
    let mut m = settings(TransferFunction::preset(Preset::Hot, [0.0, 255.0]));
    m.mode = RenderMode::Mip;
    cases.push(("mip_hot", m));
    let mut i = settings(TransferFunction::preset(Preset::CoolWarm, [0.0, 255.0]));
    i.mode = RenderMode::Isosurface { value: 128.0 };
    i.shading = Shading::on();
    cases.push(("iso", i));
    let mut c = settings(tf_ramp());
    c.clip_planes.push(ClipPlane {
        point: [24.0, 24.0, 24.0],
        normal: [-0.3, 1.0, -0.2],
    });
    c.cut_face_opacity = Some(1.0);
    cases.push(("clip_cutface", c));
    for (name, s) in cases {
        let f = render(
            &Scene {
                context: &vol,
                lens: None,
                settings: s,
            },
            &view,
        )
        .unwrap();
        golden(name, &f);
    }
}

#[test]
fn two_d_transfer_function_selects_by_gradient_magnitude() {
    use voltile_core::tf::{OpacityProfile, Widget};
    let vol = RenderVolume::from_volume(ball_u8(N)).unwrap();
    let view = View::new(camera(N), 64, 48);
    // The ramp inside the ball has |∇v| = 255 / (0.4 N) ≈ 13.3 per voxel.
    let widget = |g0: f64, g1: f64| {
        let mut tf = TransferFunction::new([0.0, 255.0]);
        tf.gradient_max = 40.0;
        tf.widgets.push(Widget {
            value_range: [40.0, 250.0],
            gradient_range: [g0, g1],
            color: [0.2, 0.9, 0.3],
            opacity: 0.3,
            profile: OpacityProfile::Constant,
        });
        tf
    };
    let lit = |tf: TransferFunction| {
        let f = render(
            &Scene {
                context: &vol,
                lens: None,
                settings: settings(tf),
            },
            &view,
        )
        .unwrap();
        f.pixels.chunks(4).filter(|p| p[1] > 20).count()
    };
    let matching = lit(widget(10.0, 16.0));
    let too_steep = lit(widget(25.0, 40.0));
    assert!(
        matching > 200,
        "widget over the ramp's gradient shows the ball: {matching}"
    );
    assert!(
        too_steep < matching / 4,
        "a gradient range the ramp never reaches shows little: {too_steep}"
    );
    // JSON round trip of the settings (the form a scene event travels in).
    let s = settings(widget(10.0, 16.0));
    let back: RenderSettings = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!(back.tf.widgets, s.tf.widgets);
}

#[test]
fn lens_boundary_has_no_seam() {
    // A linear field: its 2×2×2 box-filtered coarse level samples the same function, so a render
    // with a fine lens inside a coarse context must match the coarse-only render — any crack,
    // double-counted or missing stretch at the lens box would show as a band.
    let n = 64u64;
    let v = Volume::<u8>::from_fn(Dims::new(n, n, n), |x, y, z| (40 + x + y + z / 2) as u8);
    let src = MemorySource::pyramid_u8(v, 2, Spacing::default());
    let ctx = load_context(&src, 1).unwrap();
    let lens = load_lens(
        &src,
        0,
        &voltile_core::Region::new([16, 16, 16], [48, 48, 48]),
    )
    .unwrap();
    let mut s = settings(TransferFunction::from_points(
        [0.0, 255.0],
        vec![
            ControlPoint {
                value: 0.0,
                rgba: [0.2, 0.2, 0.2, 0.0],
            },
            ControlPoint {
                value: 255.0,
                rgba: [1.0, 0.8, 0.6, 0.05],
            },
        ],
    ));
    s.opacity_unit_length = Some(1.0);
    let view = View::new(camera(n), 96, 72);
    let with = render(
        &Scene {
            context: &ctx,
            lens: Some(&lens),
            settings: s.clone(),
        },
        &view,
    )
    .unwrap();
    let without = render(
        &Scene {
            context: &ctx,
            lens: None,
            settings: s,
        },
        &view,
    )
    .unwrap();
    let (mean, p99, max) = diff_p99(&with, &without);
    assert!(
        mean < 0.5 && p99 <= 2 && max <= 4,
        "lens vs context: mean {mean} p99 {p99} max {max}"
    );
}

#[path = "../examples/common/mod.rs"]
mod common;

/// Jittered ray starts remove the wood-grain rings: a ball whose surface is a narrow opacity
/// step, seen close up in perspective, at 1 sample per voxel. Without jitter every ray samples
/// at whole steps from the eye, so the sampled depth of the surface jumps by a step along
/// concentric rings; with jitter the error becomes fine noise. Against an 8-samples-per-voxel
/// reference, the jittered image is much closer after a 4×4 box filter, which keeps the rings
/// and averages the noise away, and no farther as it is. The same frame with jitter is also the
/// same with packets or single rays (tested with the packet path), and tiles of it stitch (the
/// stitching tests run with jitter on, the default).
#[test]
fn jitter_removes_wood_grain_rings() {
    let vol = RenderVolume::from_volume(ball_u8(N)).unwrap();
    // A thin shell: opacity only in a narrow band of values (the ball's radial ramp crosses
    // it in about 0.8 voxel).
    let point = |value: f64, a: f32| ControlPoint {
        value,
        rgba: [1.0, 0.8, 0.5, a],
    };
    let tf = TransferFunction::from_points(
        [0.0, 255.0],
        vec![point(95.0, 0.0), point(100.0, 0.8), point(105.0, 0.0)],
    );
    let c = N as f64 / 2.0;
    let view = View::new(Camera::orbit([c; 3], N as f64 * 1.2, 30.0, 20.0), 96, 96);
    for shading in [Shading::default(), Shading::on()] {
        let draw = |spv: f32, jitter: bool| {
            let mut s = settings(tf.clone());
            s.shading = shading;
            s.quality.samples_per_voxel = spv;
            s.jitter = jitter;
            render(
                &Scene {
                    context: &vol,
                    lens: None,
                    settings: s,
                },
                &view,
            )
            .unwrap()
        };
        let reference = draw(8.0, true);
        let (off, on) = (draw(1.0, false), draw(1.0, true));
        let (p_off, p_on) = (
            common::psnr(&off, &reference, 1),
            common::psnr(&on, &reference, 1),
        );
        let (l_off, l_on) = (
            common::psnr(&off, &reference, 4),
            common::psnr(&on, &reference, 4),
        );
        eprintln!(
            "shading {}: PSNR off {p_off:.2} on {p_on:.2}; 4×4 low-pass off {l_off:.2} on {l_on:.2}",
            shading.enabled
        );
        // The error per pixel is about as large either way (jitter moves it, it does not
        // remove it), but without jitter it is coherent across pixels (rings), with jitter it
        // is fine noise that a low-pass filter (or the eye) averages away.
        assert!(p_on > p_off - 0.5, "PSNR {p_on} vs {p_off} without jitter");
        assert!(
            l_on > l_off + 3.0,
            "low-pass PSNR {l_on} vs {l_off} without jitter"
        );
        // Jitter off is exactly the old sampling: the reference without jitter differs.
        assert_ne!(off.pixels, on.pixels);
    }
}
