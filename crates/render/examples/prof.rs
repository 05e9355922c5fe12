//! Profiling helper: renders the bench scene repeatedly and prints CPU milliseconds per frame
//! (process user + system time, so it is meaningful on a loaded machine).
//! `cargo run --release -p voltile-render --example prof -- SIZE FRAMES [shaded] [spv] [scale]`
//! (`VOXEL=u16|i16|f32`: the volume in another type; `ZOOM=out|in`: zoomed in from outside
//! or inside; `LENS=1`: a level-1 context with a level-0
//! lens over the middle half; `TF_2D=1`: a 2D transfer function; `MIP=1`: maximum intensity
//! projection; `ISO=v`: an isosurface at v of 0..255; `JITTER=0`: no jittered ray starts; `VOLTILE_NO_AVX2=1`: the scalar path).
#![allow(clippy::unwrap_used)]

use voltile_core::Volume;
use voltile_core::camera::Camera;
use voltile_core::tf::{ControlPoint, TransferFunction};
use voltile_render::*;

mod common;
use common::{blobs, cpu_seconds};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let n: u64 = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let frames: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    let shaded = a.get(3).is_some_and(|s| s == "shaded");
    let spv: f32 = a.get(4).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let scale: f32 = a.get(5).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let c = n as f32 / 2.0;
    let v = blobs(n);
    // VOXEL=u16 | i16 | f32: the same field in another type (u16 ×257, i16 ×128 − 16384,
    // f32 / 255), with the transfer function's domain mapped to match.
    let voxel = std::env::var("VOXEL").unwrap_or_default();
    let (vol, lo, hi) = match voxel.as_str() {
        "u16" => (
            RenderVolume::from_volume(Volume::<u16>::from_fn(v.dims(), |x, y, z| {
                v.get(x, y, z) as u16 * 257
            })),
            0.0,
            65535.0,
        ),
        "i16" => (
            RenderVolume::from_volume(Volume::<i16>::from_fn(v.dims(), |x, y, z| {
                (v.get(x, y, z) as i32 * 128 - 16384) as i16
            })),
            -16384.0,
            16256.0,
        ),
        "f32" => (
            RenderVolume::from_volume(Volume::<f32>::from_fn(v.dims(), |x, y, z| {
                v.get(x, y, z) as f32 / 255.0
            })),
            0.0,
            1.0,
        ),
        _ => (RenderVolume::from_volume(v.clone()), 0.0, 255.0),
    };
    let mut vol = vol.expect("volume");
    // LENS=1: the context from level 1 and a lens over the middle half from level 0 (u8).
    let lens = if std::env::var_os("LENS").is_some() {
        let src = MemorySource::pyramid_u8(v, 2, voltile_core::Spacing::default());
        vol = load_context(&src, 1).expect("context");
        let (a, b) = (n / 4, 3 * n / 4);
        Some(load_lens(&src, 0, &voltile_core::Region::new([a; 3], [b; 3])).expect("lens"))
    } else {
        None
    };
    let tf = TransferFunction::from_points(
        [0.0, 255.0],
        vec![
            ControlPoint {
                value: 0.0,
                rgba: [0.0, 0.0, 0.0, 0.0],
            },
            ControlPoint {
                value: 60.0,
                rgba: [0.2, 0.3, 0.9, 0.0],
            },
            ControlPoint {
                value: 90.0,
                rgba: [0.3, 0.6, 1.0, 0.03],
            },
            ControlPoint {
                value: 150.0,
                rgba: [1.0, 0.5, 0.1, 0.15],
            },
            ControlPoint {
                value: 255.0,
                rgba: [1.0, 1.0, 0.9, 0.5],
            },
        ],
    );
    let tf = if std::env::var("TF_EMPTY").is_ok() {
        TransferFunction::new([0.0, 255.0])
    } else if std::env::var("TF_FOG").is_ok() {
        // Every voxel visible and nearly transparent: measures the raw sample loop.
        TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 0.0,
                    rgba: [0.5, 0.5, 0.5, 0.0005],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 1.0, 1.0, 0.001],
                },
            ],
        )
    } else {
        tf
    };
    let mut tf = tf;
    // TF_2D=1: add a 2D widget (value × gradient magnitude), so every sample needs a gradient.
    if std::env::var_os("TF_2D").is_some() {
        tf.widgets.push(voltile_core::tf::Widget {
            value_range: [120.0, 255.0],
            gradient_range: [0.0, 30.0],
            color: [1.0, 0.5, 0.2],
            opacity: 0.2,
            profile: Default::default(),
        });
    }
    if hi != 255.0 {
        tf.domain = [lo, hi];
        for p in tf.points.iter_mut() {
            p.value = lo + (hi - lo) * p.value / 255.0;
        }
    }
    let mut s = RenderSettings::new(tf);
    s.quality = Quality {
        image_scale: scale,
        samples_per_voxel: spv,
    };
    if shaded {
        s.shading = Shading::on();
    }
    // JITTER=0: samples at whole steps from the eye (the renderer's default jitters them).
    s.jitter = std::env::var("JITTER").map_or(true, |v| v != "0");
    // MIP=1: maximum intensity projection instead of compositing.
    if std::env::var_os("MIP").is_some() {
        s.mode = RenderMode::Mip;
    }
    // ISO=value: an isosurface at that value (of the 0..255 field).
    if let Some(v) = std::env::var("ISO")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
    {
        s.mode = RenderMode::Isosurface {
            value: lo + (hi - lo) * v / 255.0,
        };
    }
    let scene = Scene {
        context: &vol,
        lens: lens.as_ref(),
        settings: s,
    };
    // ZOOM=out / in: the volume filling the frame, the eye just outside it or inside it (the
    // render bench's zoomed-in cameras).
    let distance = match std::env::var("ZOOM").as_deref() {
        Ok("out") => 0.72,
        Ok("in") => 0.25,
        _ => 2.2,
    };
    let cam = Camera::orbit([c as f64; 3], distance * n as f64, 30.0, 20.0);
    let view = View::new(cam, 1024, 768);
    let _ = render(&scene, &view).expect("render");
    let t0 = cpu_seconds();
    let w0 = std::time::Instant::now();
    let mut samples = 0;
    let mut last = None;
    for _ in 0..frames {
        let f = render(&scene, &view).expect("render");
        samples = f.stats.samples;
        last = Some(f);
    }
    // PROF_SAVE=file: the last frame's RGBA8 pixels, raw, for image comparisons.
    if let (Ok(path), Some(f)) = (std::env::var("PROF_SAVE"), last) {
        std::fs::write(path, &f.pixels).expect("write frame");
    }
    let cpu = (cpu_seconds() - t0) / frames as f64;
    let wall = w0.elapsed().as_secs_f64() / frames as f64;
    println!(
        "{n}³ shaded={shaded} spv={spv} scale={scale}: cpu {:.1} ms/frame, wall {:.1} ms, {samples} samples, {:.1} ns cpu/sample",
        cpu * 1e3,
        wall * 1e3,
        cpu * 1e9 / samples as f64
    );
}
