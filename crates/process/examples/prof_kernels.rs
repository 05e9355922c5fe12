//! Profiling driver for the statistics, fused 2D histogram and crop kernels on the benchmark's
//! 512³ volumes (not a benchmark harness: see benches/peers.rs).
//!
//! `cargo run --release -p voltile-process --example prof_kernels -- <op> [reps] [raw dir]` with
//! `<op>` one of `stats-f32`, `stats-u8`, `stats-all-f32`, `hist2d-f32`, `hist2d-u8`, `crop-u8`, `crop-into-u8`, `memcpy-u8`, `memcpy-into-u8`,
//! `crop-bound-u8`; the volumes are
//! the raw files `bench/run-process.sh` writes (`target/bench-process/vol_512_{u8,f32}.raw`), or a
//! generated field when they are missing; `PROF_N=256` for the 256³ ones. Prints the median wall and CPU time per call.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::time::Instant;
use voltile_core::{Dims, Region, Spacing, Volume, Voxel};
use voltile_process::{Hist2dOptions, crop, crop_into, histogram_2d, statistics, summary};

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

fn load<T: Voxel>(dir: &str, tag: &str, scale: f64, n: u64) -> Volume<T> {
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
    // `PROF_N=256` for the 256³ volumes (the crop is then 128³ at (65, 67, 63)).
    let n: u64 = std::env::var("PROF_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(512);
    let (q, h) = (n / 4, n / 2);
    let region = Region::new([q + 1, q + 3, q - 1], [q + 1 + h, q + 3 + h, q - 1 + h]);
    match op {
        "stats-f32" => {
            let vol = load::<f32>(dir, "f32", 1000.0, n);
            time(op, &mut || {
                black_box(summary(vol.data()));
            });
        }
        "stats-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0, n);
            time(op, &mut || {
                black_box(summary(vol.data()));
            });
        }
        "stats-all-f32" => {
            // All statistics with the exact percentiles, and the passes they take.
            let vol = load::<f32>(dir, "f32", 1000.0, n);
            time(op, &mut || {
                black_box(statistics(vol.data()));
            });
            let mut s = voltile_process::StatsStream::<f32>::new();
            let mut pass = 0;
            loop {
                let t = Instant::now();
                s.push(vol.data());
                let more = s.end_pass();
                pass += 1;
                println!("pass {pass}: {:.2} ms", t.elapsed().as_secs_f64() * 1e3);
                if !more {
                    break;
                }
            }
        }
        "hist2d-f32" => {
            let vol = load::<f32>(dir, "f32", 1000.0, n);
            let opts = full_range_options(&vol);
            time(op, &mut || {
                black_box(histogram_2d(&vol, &opts).expect("hist2d"));
            });
        }
        "hist2d-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0, n);
            let opts = full_range_options(&vol);
            time(op, &mut || {
                black_box(histogram_2d(&vol, &opts).expect("hist2d"));
            });
        }
        "crop-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0, n);
            time(op, &mut || {
                black_box(crop(&vol, &region).expect("crop"));
            });
        }
        "crop-into-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0, n);
            let mut buf = vec![0u8; region.voxels() as usize];
            time(op, &mut || {
                crop_into(&vol, &region, &mut buf).expect("crop");
                black_box(&buf);
            });
        }
        "memcpy-into-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0, n);
            let src = &vol.data()[..region.voxels() as usize];
            let mut dst = vec![0u8; src.len()];
            time(op, &mut || {
                dst.copy_from_slice(src);
                black_box(&dst);
            });
        }
        "crop-bound-u8" => {
            // What bounds the crop: the same number of row copies (one `copy_from_slice` per
            // row, as the crop makes) from a contiguous source and from rows at the crop's
            // source stride, against one contiguous copy; all into a reused buffer.
            let vol = load::<u8>(dir, "u8", 255.0, n);
            let src = vol.data();
            let (row, rows) = (
                region.dims().x as usize,
                (region.dims().y * region.dims().z) as usize,
            );
            let mut dst = vec![0u8; row * rows];
            time("one contiguous copy", &mut || {
                dst.copy_from_slice(&src[..row * rows]);
                black_box(&dst);
            });
            time("row copies, contiguous source", &mut || {
                for (r, d) in dst.chunks_exact_mut(row).enumerate() {
                    d.copy_from_slice(&src[r * row..(r + 1) * row]);
                }
                black_box(&dst);
            });
            let stride = n as usize;
            time(
                "row copies, source rows at the volume's row stride",
                &mut || {
                    for (r, d) in dst.chunks_exact_mut(row).enumerate() {
                        d.copy_from_slice(&src[r * stride..r * stride + row]);
                    }
                    black_box(&dst);
                },
            );
            time("crop_into (same rows, the region's slices)", &mut || {
                crop_into(&vol, &region, &mut dst).expect("crop");
                black_box(&dst);
            });
        }
        "memcpy-u8" => {
            let vol = load::<u8>(dir, "u8", 255.0, n);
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

/// 2D histogram options over the volume's whole value and gradient-magnitude ranges (what the
/// bench's `hist2d-fused` row uses).
fn full_range_options<T: Voxel>(vol: &Volume<T>) -> Hist2dOptions {
    let st = summary(vol.data());
    let gmax = voltile_process::max_gradient_magnitude(vol, Spacing::default()).expect("max grad");
    Hist2dOptions {
        value_range: Some((st.min, st.max)),
        grad_range: Some((0.0, gmax)),
        ..Hist2dOptions::default()
    }
}
