//! Side-by-side benchmark, Voltile half (run by bench/run-render.sh, which then runs the VTK half
//! in bench/render/peers.py on the same data).
//!
//! For each size (256³, 512³ u8 by default) it generates the deterministic "blobs" volume, writes
//! it as a raw file plus a scene description (camera, transfer function, image size) for the
//! peer script, and measures at 1024×768: full quality unshaded and shaded (1 sample per voxel =
//! sample distance 1.0 world units at unit spacing), interactive quality, the renderer's working
//! set, and the PSNR of each quality against a reference at 8 samples per voxel. Prints one JSON
//! object per size on stdout.
//!
//! `cargo bench -p voltile-render --bench peers -- [--sizes 256,512] [--frames 5] [--out DIR]`
#![allow(clippy::unwrap_used)]

use std::time::Instant;
use voltile_core::camera::Camera;
use voltile_core::tf::{ControlPoint, TransferFunction};
use voltile_core::{Dims, Volume};
use voltile_render::*;

const W: u32 = 1024;
const H: u32 = 768;
/// The quality used while the user interacts.
const INTERACTIVE: Quality = Quality {
    image_scale: 0.35,
    samples_per_voxel: 0.5,
};

/// Six Gaussian blobs plus a faint shell, scaled to 0..255. The same formula is documented in
/// peers.py, which reads the raw file rather than recomputing it.
fn blobs(n: u64) -> Volume<u8> {
    let blobs: [([f32; 3], f32, f32); 6] = [
        ([0.35, 0.4, 0.45], 0.16, 1.0),
        ([0.65, 0.55, 0.4], 0.12, 0.9),
        ([0.5, 0.7, 0.65], 0.1, 0.8),
        ([0.3, 0.7, 0.3], 0.08, 0.85),
        ([0.7, 0.3, 0.7], 0.09, 0.95),
        ([0.55, 0.45, 0.75], 0.07, 0.7),
    ];
    let inv = 1.0 / n as f32;
    let mut data = vec![0u8; (n * n * n) as usize];
    use rayon::prelude::*;
    data.par_chunks_mut((n * n) as usize)
        .enumerate()
        .for_each(|(z, slab)| {
            let w = (z as f32 + 0.5) * inv;
            for y in 0..n as usize {
                let v = (y as f32 + 0.5) * inv;
                for x in 0..n as usize {
                    let u = (x as f32 + 0.5) * inv;
                    let mut f = 0.0f32;
                    for (c, r, a) in blobs {
                        let d2 = (u - c[0]).powi(2) + (v - c[1]).powi(2) + (w - c[2]).powi(2);
                        f += a * (-d2 / (r * r)).exp();
                    }
                    let rr = ((u - 0.5).powi(2) + (v - 0.5).powi(2) + (w - 0.5).powi(2)).sqrt();
                    f += 0.35 * (-((rr - 0.42) / 0.015).powi(2)).exp();
                    slab[y * n as usize + x] = (f.min(1.0) * 255.0).round() as u8;
                }
            }
        });
    Volume::from_vec(Dims::new(n, n, n), data).expect("sizes match")
}

fn tf() -> TransferFunction {
    TransferFunction::from_points(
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
    )
}

fn camera(n: u64, i: usize) -> Camera {
    let c = n as f64 / 2.0;
    Camera::orbit([c, c, c], 2.2 * n as f64, 30.0 + i as f64 * 2.0, 20.0)
}

fn rss_kib(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

/// Process CPU seconds (user + system, all threads), from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|x| x.1).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// PSNR over RGB; `foreground_only` restricts it to pixels where either image is not black
/// background (the volume's footprint), which is the honest figure for a mostly empty frame.
fn psnr(a: &Frame, b: &Frame, foreground_only: bool) -> f64 {
    let (mut se, mut count) = (0.0f64, 0usize);
    for (p, q) in a.pixels.chunks_exact(4).zip(b.pixels.chunks_exact(4)) {
        if foreground_only && p[..3] == [0, 0, 0] && q[..3] == [0, 0, 0] {
            continue;
        }
        se += (0..3)
            .map(|k| (p[k] as f64 - q[k] as f64).powi(2))
            .sum::<f64>();
        count += 3;
    }
    let mse = se / count.max(1) as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// (median wall seconds, CPU seconds per frame, first frame).
fn time_frames(vol: &RenderVolume, s: &RenderSettings, n: u64, frames: usize) -> (f64, f64, Frame) {
    let scene = Scene {
        context: vol,
        lens: None,
        settings: s.clone(),
    };
    // One warm-up frame (also the image kept), then `frames` timed ones at turning azimuths.
    let first = render(&scene, &View::new(camera(n, 0), W, H)).expect("render");
    let mut times = Vec::new();
    let c0 = cpu_seconds();
    for i in 1..=frames {
        let t = Instant::now();
        let _f = render(&scene, &View::new(camera(n, i), W, H)).expect("render");
        times.push(t.elapsed().as_secs_f64());
    }
    let cpu = (cpu_seconds() - c0) / frames.max(1) as f64;
    (median(times), cpu, first)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let sizes: Vec<u64> = arg("--sizes")
        .unwrap_or_else(|| "256,512".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let frames: usize = arg("--frames").and_then(|s| s.parse().ok()).unwrap_or(5);
    let out =
        std::path::PathBuf::from(arg("--out").unwrap_or_else(|| "target/bench-render".into()));
    std::fs::create_dir_all(&out).expect("create output dir");
    for n in sizes {
        let base_rss = rss_kib("VmRSS:");
        let t0 = Instant::now();
        let v = blobs(n);
        let gen_s = t0.elapsed().as_secs_f64();
        let raw = out.join(format!("blobs{n}.raw"));
        if std::fs::metadata(&raw).map(|m| m.len()).unwrap_or(0) != n * n * n {
            std::fs::write(&raw, v.as_bytes()).expect("write raw");
        }
        let volume_bytes = (n * n * n) as f64;
        let vol = RenderVolume::from_volume(v).expect("volume");
        let tf = tf();
        let cam = camera(n, 0);
        let scene_json = serde_json::json!({
            "dims": [n, n, n], "raw": raw.file_name().map(|s| s.to_string_lossy().to_string()),
            "width": W, "height": H,
            "eye": cam.eye, "target": cam.target, "up": cam.up, "fovy_degrees": 45.0,
            "azimuth_step_degrees": 2.0, "frames": frames,
            "sample_distance": 1.0,
            "tf": tf,
        });
        std::fs::write(
            out.join(format!("scene{n}.json")),
            serde_json::to_string_pretty(&scene_json).expect("json"),
        )
        .expect("write scene");

        let mut full = RenderSettings::new(tf.clone());
        full.quality = Quality {
            image_scale: 1.0,
            samples_per_voxel: 1.0,
        };
        let (t_full, c_full, f_full) = time_frames(&vol, &full, n, frames);
        // Working set of volume + renderer (macro cells, classification, tables, one frame).
        let ws_bytes = (rss_kib("VmHWM:").saturating_sub(base_rss)) as f64 * 1024.0;
        let mut shaded = full.clone();
        shaded.shading = Shading::on();
        let (t_shaded, c_shaded, f_shaded) = time_frames(&vol, &shaded, n, frames);
        let mut inter = full.clone();
        inter.quality = INTERACTIVE;
        let (t_inter, c_inter, f_inter) = time_frames(&vol, &inter, n, frames);
        let mut reference = full.clone();
        reference.quality.samples_per_voxel = 8.0;
        let (_, _, f_ref) = time_frames(&vol, &reference, n, 1);
        let mut shaded_ref = shaded.clone();
        shaded_ref.quality.samples_per_voxel = 8.0;
        let (_, _, f_sref) = time_frames(&vol, &shaded_ref, n, 1);
        for (name, f) in [
            ("full", &f_full),
            ("shaded", &f_shaded),
            ("interactive", &f_inter),
            ("reference8", &f_ref),
        ] {
            let _ = voltile_formats::image::write_png(
                &out.join(format!("voltile_{name}_{n}.png")),
                f.width,
                f.height,
                voltile_formats::image::PixelFormat::Rgba8,
                &f.pixels,
            );
        }
        let result = serde_json::json!({
            "size": n,
            "generate_s": gen_s,
            "fps_full": 1.0 / t_full,
            "fps_shaded": 1.0 / t_shaded,
            "fps_interactive": 1.0 / t_inter,
            "cpu_ms_full": c_full * 1e3,
            "cpu_ms_shaded": c_shaded * 1e3,
            "cpu_ms_interactive": c_inter * 1e3,
            "interactive_quality": {"image_scale": INTERACTIVE.image_scale, "samples_per_voxel": INTERACTIVE.samples_per_voxel},
            "psnr_full_vs_ref8": psnr(&f_full, &f_ref, false),
            "psnr_shaded_vs_ref8": psnr(&f_shaded, &f_sref, false),
            "psnr_interactive_vs_ref8": psnr(&f_inter, &f_ref, false),
            "psnr_fg_full_vs_ref8": psnr(&f_full, &f_ref, true),
            "psnr_fg_shaded_vs_ref8": psnr(&f_shaded, &f_sref, true),
            "psnr_fg_interactive_vs_ref8": psnr(&f_inter, &f_ref, true),
            "renderer_bytes": vol.bytes(),
            "volume_bytes": volume_bytes,
            "working_set_ratio": vol.bytes() as f64 / volume_bytes,
            "peak_working_set_ratio": ws_bytes / volume_bytes,
            "samples_full": f_full.stats.samples,
        });
        println!("{}", serde_json::to_string(&result).expect("json"));
        drop(vol);
    }
}
