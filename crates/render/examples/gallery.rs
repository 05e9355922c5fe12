//! Renders a few small pictures of generated volumes for the docs:
//! `cargo run --release -p voltile-render --example gallery -- docs/render`
//! (composite, shaded composite with a clip plane and cut face, MIP, isosurface, context + lens,
//! a stereo pair side by side, and an axial slice).
#![allow(clippy::unwrap_used)]

use voltile_core::camera::{Camera, Eye, Stereo};
use voltile_core::tf::{ControlPoint, Preset, TransferFunction};
use voltile_core::{Dims, Region, Spacing, Volume};
use voltile_formats::image::{PixelFormat, write_png};
use voltile_render::*;

fn blobs(n: u64) -> Volume<u8> {
    let c = [
        (0.35f32, 0.4f32, 0.45f32, 0.16f32),
        (0.65, 0.55, 0.4, 0.12),
        (0.5, 0.7, 0.65, 0.1),
        (0.7, 0.3, 0.7, 0.09),
    ];
    Volume::from_fn(Dims::new(n, n, n), |x, y, z| {
        let p = [
            (x as f32 + 0.5) / n as f32,
            (y as f32 + 0.5) / n as f32,
            (z as f32 + 0.5) / n as f32,
        ];
        let mut f = 0.0;
        for (cx, cy, cz, r) in c {
            f += (-((p[0] - cx).powi(2) + (p[1] - cy).powi(2) + (p[2] - cz).powi(2)) / (r * r))
                .exp();
        }
        // Fine ripples that only the full-resolution level resolves.
        f *= 1.0 + 0.15 * (p[0] * 90.0).sin() * (p[1] * 90.0).sin();
        (f.min(1.0) * 255.0) as u8
    })
}

fn main() {
    let out = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "docs/render".into()),
    );
    std::fs::create_dir_all(&out).expect("output folder");
    let n = 128u64;
    let src = MemorySource::pyramid_u8(blobs(n), 3, Spacing::default());
    let full = load_context(&src, 0).expect("level 0");
    let coarse = load_context(&src, 2).expect("level 2");
    let lens = load_lens(&src, 0, &Region::new([24, 24, 24], [80, 80, 80])).expect("lens");
    let tf = TransferFunction::from_points(
        [0.0, 255.0],
        vec![
            ControlPoint {
                value: 40.0,
                rgba: [0.1, 0.2, 0.8, 0.0],
            },
            ControlPoint {
                value: 90.0,
                rgba: [0.2, 0.6, 1.0, 0.05],
            },
            ControlPoint {
                value: 160.0,
                rgba: [1.0, 0.5, 0.1, 0.25],
            },
            ControlPoint {
                value: 255.0,
                rgba: [1.0, 1.0, 0.9, 0.8],
            },
        ],
    );
    let c = n as f64 / 2.0;
    let cam = Camera::orbit([c, c, c], 2.4 * n as f64, 35.0, 25.0);
    let (w, h) = (384u32, 288u32);
    let save = |name: &str, f: &Frame| {
        write_png(
            &out.join(format!("{name}.png")),
            f.width,
            f.height,
            PixelFormat::Rgba8,
            &f.pixels,
        )
        .expect("png");
    };
    let base = RenderSettings::new(tf.clone());
    let shot = |vol: &RenderVolume, lens: Option<&RenderVolume>, s: RenderSettings| {
        render(
            &Scene {
                context: vol,
                lens,
                settings: s,
            },
            &View::new(cam, w, h),
        )
        .expect("render")
    };
    save("composite", &shot(&full, None, base.clone()));
    let mut s = base.clone();
    s.shading = Shading::on();
    s.clip_planes.push(ClipPlane {
        point: [c, c, c],
        normal: [-0.5, 1.0, -0.3],
    });
    s.cut_face_opacity = Some(1.0);
    s.overlays = Overlays {
        bounding_box: true,
        lens_box: false,
        axes: true,
    };
    save("shaded_clipped", &shot(&full, None, s));
    let mut s = RenderSettings::new(TransferFunction::preset(Preset::Hot, [0.0, 255.0]));
    s.mode = RenderMode::Mip;
    save("mip", &shot(&full, None, s));
    let mut s = RenderSettings::new(TransferFunction::preset(Preset::CoolWarm, [0.0, 255.0]));
    s.mode = RenderMode::Isosurface { value: 140.0 };
    s.shading = Shading::on();
    save("isosurface", &shot(&full, None, s));
    let mut s = base.clone();
    s.overlays = Overlays {
        bounding_box: true,
        lens_box: true,
        axes: false,
    };
    save("context_lens", &shot(&coarse, Some(&lens), s));
    // Stereo pair, left | right.
    let st = Stereo {
        eye_separation: 0.06 * cam.distance(),
        focal_distance: cam.distance(),
    };
    let scene = Scene {
        context: &full,
        lens: None,
        settings: base.clone(),
    };
    let mut pair = Frame::new(2 * w, h);
    for (i, eye) in [Eye::Left, Eye::Right].into_iter().enumerate() {
        let f = render(&scene, &View::eye(cam, w, h, eye, st)).expect("render");
        pair.blit(&f, i as u32 * w, 0);
    }
    save("stereo_pair", &pair);
    let sl = slice_image(
        &scene,
        &SlicePlane::Axial { z: c },
        SliceColor::TransferFunction,
        256,
        256,
    )
    .expect("slice");
    save("slice_axial", &sl);
    println!("wrote {}", out.display());
}
