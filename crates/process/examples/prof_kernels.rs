//! Profiling driver for the statistics, fused 2D histogram and crop kernels on the benchmark's
//! 512³ volumes (not a benchmark harness: see benches/peers.rs).
//!
//! `cargo run --release -p voltile-process --example prof_kernels -- <op> [reps] [raw dir]` with
//! `<op>` one of `stats-f32`, `hist2d-f32`, `crop-u8`, `crop-into-u8`, `memcpy-u8`; the volumes are
//! the raw files `bench/run-process.sh` writes (`target/bench-process/vol_512_{u8,f32}.raw`), or a
//! generated field when they are missing. Prints the median wall and CPU time per call.

use std::hint::black_box;
use std::time::Instant;
use voltile_core::{Dims, Region, Spacing, Volume, Voxel};
use voltile_process::{Hist2dOptions, crop, crop_into, histogram_2d, summary};

fn cpu() -> f64 {
    let mut ns = 0u64;
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for e in dir.flatten() {
            if let Ok(s) = std::fs::read_to_string(e.path().join("schedstat")) {
                ns += s
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(0);
            }
        }
    }
    ns as f64 * 1e-9
}

fn load<T: Voxel>(dir: &str, tag: &str, scale: f64) -> Volume<T> {
    let n = 512u64;
    let d = Dims::new(n, n, n);
    let path = format!("{dir}/vol_{n}_{tag}.raw");
    if let Ok(bytes) = std::fs::read(&path)
        && bytes.len() as u64 == d.voxels() * size_of::<T>() as u64
    {
        let data: Vec<T> = bytemuck::pod_collect_to_vec(&bytes);
        return Volume::from_vec(d, data).expect("dims match");
    }
    eprintln!("{path} missing: generating a field");
    Volume::from_fn(d, |x, y, z| {
        let (u, v, w) = (x as f64 / 81.0, y as f64 / 53.0, z as f64 / 67.0);
        T::from_f64((0.5 + 0.45 * (u.sin() * v.cos() + 0.1 * w.sin())) * scale)
    })
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let op = args.first().map(String::as_str).unwrap_or("stats-f32");
    let reps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(9);
    let dir = args
        .get(2)
        .map(String::as_str)
        .unwrap_or("target/bench-process");
    let time = |name: &str, f: &mut dyn FnMut()| {
        f();
        let mut w = Vec::new();
        let mut c = Vec::new();
        for _ in 0..reps {
            let (c0, t0) = (cpu(), Instant::now());
            f();
            w.push(t0.elapsed().as_secs_f64() * 1e3);
            c.push((cpu() - c0) * 1e3);
        }
        w.sort_by(f64::total_cmp);
        c.sort_by(f64::total_cmp);
        println!(
            "{name}: wall {:.2} ms, cpu {:.2} ms",
            w[reps / 2],
            c[reps / 2]
        );
    };
    let region = Region::new([129, 131, 127], [385, 387, 383]);
    match op {
        "stats-f32" => {
            let vol = load::<f32>(dir, "f32", 1000.0);
            time(op, &mut || {
                black_box(summary(vol.data()));
            });
        }
        "hist2d-f32" => {
            let vol = load::<f32>(dir, "f32", 1000.0);
            let st = summary(vol.data());
            let gmax = voltile_process::max_gradient_magnitude(&vol, Spacing::default())
                .expect("max grad");
            let opts = Hist2dOptions {
                value_range: Some((st.min, st.max)),
                grad_range: Some((0.0, gmax)),
                ..Hist2dOptions::default()
            };
            time(op, &mut || {
                black_box(histogram_2d(&vol, &opts).expect("hist2d"));
            });
        }
        "crop-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0);
            time(op, &mut || {
                black_box(crop(&vol, &region).expect("crop"));
            });
        }
        "crop-into-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0);
            let mut buf = vec![0u8; region.voxels() as usize];
            time(op, &mut || {
                crop_into(&vol, &region, &mut buf).expect("crop");
                black_box(&buf);
            });
        }
        "memcpy-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0);
            let src = &vol.data()[..region.voxels() as usize];
            time(op, &mut || {
                let mut dst: Vec<u8> = Vec::with_capacity(src.len());
                dst.extend_from_slice(src);
                black_box(dst);
            });
        }
        _ => eprintln!("unknown op {op}"),
    }
}
