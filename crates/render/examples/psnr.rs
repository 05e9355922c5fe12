//! Image quality of jittered ray starts: PSNR of renders at 1, 2 and 4 samples per voxel against
//! a reference at 8 samples per voxel, with jitter off (samples at whole steps from the eye: the
//! wood-grain rings) and on, on a CT head phantom (i16 HU, `voltile_formats::synth_ct`) and on
//! the blobs volume of the profiler, shaded and unshaded. Prints a Markdown table (and the CPU
//! time per frame of each render, process user + system time).
//!
//! `cargo run --release -p voltile-render --example psnr -- [SIZE] [IMAGE]` (volume side,
//! default 160; image side, default 400). `PSNR_PNG=DIR` also writes every image as a PNG.
//! `bench/render/psnr.sh` runs it and is what `bench/render/PSNR.md` reports.
#![allow(clippy::unwrap_used)]

use voltile_core::Dims;
use voltile_core::camera::Camera;
use voltile_core::tf::{ControlPoint, TransferFunction};
use voltile_render::*;

mod common;
use common::{blobs, cpu_seconds, ct_head, ct_tf, psnr};

fn point(value: f64, rgba: [f32; 4]) -> ControlPoint {
    ControlPoint { value, rgba }
}

fn blobs_tf() -> TransferFunction {
    TransferFunction::from_points(
        [0.0, 255.0],
        vec![
            point(40.0, [0.2, 0.3, 0.9, 0.0]),
            point(70.0, [0.3, 0.6, 1.0, 0.08]),
            point(140.0, [1.0, 0.7, 0.3, 0.1]),
            point(170.0, [1.0, 0.9, 0.8, 0.7]),
            point(255.0, [1.0, 1.0, 1.0, 0.9]),
        ],
    )
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let n: u64 = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(160);
    let side: u32 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(400);
    let png_dir = std::env::var_os("PSNR_PNG").map(std::path::PathBuf::from);
    if let Some(d) = &png_dir {
        std::fs::create_dir_all(d).unwrap();
    }
    let c = n as f64 / 2.0;
    let vols = [
        (
            "CT head (i16 HU)",
            "ct",
            RenderVolume::from_volume(ct_head(Dims::new(n, n, n))).unwrap(),
            ct_tf(),
            // From the front (+y), a little to the side and above.
            Camera::orbit([c; 3], n as f64 * 1.9, 160.0, 15.0),
        ),
        (
            "blobs (u8)",
            "blobs",
            RenderVolume::from_volume(blobs(n)).unwrap(),
            blobs_tf(),
            Camera::orbit([c; 3], n as f64 * 1.9, 30.0, 20.0),
        ),
    ];
    println!(
        "{}; volumes {n}³, images {side}×{side}",
        voltile_core::cpu::Machine::detect(rayon::current_num_threads()).describe()
    );
    println!();
    println!(
        "| volume | shading | samples/voxel | PSNR off (dB) | PSNR on (dB) | gain | 4×4 low-pass PSNR off | on | gain | CPU ms off | CPU ms on |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (label, tag, vol, tf, cam) in &vols {
        let view = View::new(*cam, side, side);
        for shaded in [false, true] {
            let draw = |spv: f32, jitter: bool| {
                let mut s = RenderSettings::new(tf.clone());
                s.quality.samples_per_voxel = spv;
                s.jitter = jitter;
                if shaded {
                    s.shading = Shading::on();
                }
                let scene = Scene {
                    context: vol,
                    lens: None,
                    settings: s,
                };
                let t0 = cpu_seconds();
                let f = render(&scene, &view).unwrap();
                let ms = (cpu_seconds() - t0) * 1e3;
                if let Some(d) = &png_dir {
                    let name = format!(
                        "{tag}_{}_spv{spv}_{}.png",
                        if shaded { "shaded" } else { "unshaded" },
                        if jitter { "jitter" } else { "nojitter" }
                    );
                    voltile_formats::image::write_png(
                        &d.join(name),
                        f.width,
                        f.height,
                        voltile_formats::image::PixelFormat::Rgba8,
                        &f.pixels,
                    )
                    .unwrap();
                }
                (f, ms)
            };
            let (reference, _) = draw(8.0, true);
            for spv in [1.0f32, 2.0, 4.0] {
                let (off, ms_off) = draw(spv, false);
                let (on, ms_on) = draw(spv, true);
                let (p_off, p_on) = (psnr(&off, &reference, 1), psnr(&on, &reference, 1));
                let (l_off, l_on) = (psnr(&off, &reference, 4), psnr(&on, &reference, 4));
                println!(
                    "| {label} | {} | {spv} | {p_off:.2} | {p_on:.2} | {:+.2} | {l_off:.2} | {l_on:.2} | {:+.2} | {ms_off:.0} | {ms_on:.0} |",
                    if shaded { "shaded" } else { "unshaded" },
                    p_on - p_off,
                    l_on - l_off
                );
            }
        }
    }
}
