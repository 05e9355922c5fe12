//! Side-by-side benchmark, Voltile half: generates the shared test volumes (written as raw files
//! that the Python peers load with `numpy.fromfile`, so both sides see identical bytes), times
//! each kernel and prints one JSON line per measurement (median of several runs).
//!
//! `cargo bench -p voltile-process --bench peers -- <data dir> [quick]`; see bench/run-process.sh.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use voltile_core::cpu::{self, Machine};
use voltile_core::{Dims, Region, Spacing, Volume, Voxel};
use voltile_process::{
    DEFAULT_LIMIT_BYTES, Hist2dOptions, IsoOptions, crop, crop_into, gradient_magnitude,
    histogram_2d, isosurface, resample, statistics, summary,
};

/// The benchmark field in [0, 1]: smooth waves plus a deterministic ±2% ripple. Python never
/// recomputes it: it reads the raw files written here.
fn field(n: u64, x: u64, y: u64, z: u64) -> f64 {
    let tau = std::f64::consts::TAU;
    let (u, v, w) = (
        x as f64 / n as f64,
        y as f64 / n as f64,
        z as f64 / n as f64,
    );
    let smooth = (tau * 3.0 * u).sin() * (tau * 2.0 * v).sin() * (tau * 2.5 * w + 0.3).cos();
    let blob = (-((u - 0.4).powi(2) + (v - 0.6).powi(2) + (w - 0.5).powi(2)) * 20.0).exp();
    let h = (x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663) ^ z.wrapping_mul(83_492_791))
        % 1000;
    (0.5 + 0.3 * smooth + 0.25 * blob + 0.02 * (h as f64 / 1000.0 - 0.5)).clamp(0.0, 1.0)
}

fn make<T: Voxel>(n: u64, scale: f64) -> Volume<T> {
    use rayon::prelude::*;
    let d = Dims::new(n, n, n);
    let slice = (n * n) as usize;
    let mut data = vec![T::default(); d.voxels() as usize];
    data.par_chunks_mut(slice).enumerate().for_each(|(z, s)| {
        for (i, v) in s.iter_mut().enumerate() {
            let (x, y) = (i as u64 % n, i as u64 / n);
            *v = T::from_f64(field(n, x, y, z as u64) * scale);
        }
    });
    Volume::from_vec(d, data).expect("dims match")
}

/// `VOLTILE_BENCH_ONLY=crop,iso` limits the run to ops whose name contains one of the words.
fn want(op: &str) -> bool {
    match std::env::var("VOLTILE_BENCH_ONLY") {
        Ok(v) if !v.is_empty() => v.split(',').any(|w| op.contains(w)),
        _ => true,
    }
}

/// CPU time of the whole process (all threads) in seconds, from /proc (Linux), so that runs
/// on a shared, loaded machine can be compared by work done as well as by wall time.
fn cpu_seconds() -> f64 {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return 0.0;
    };
    let mut ns = 0u64;
    for e in dir.flatten() {
        if let Ok(s) = std::fs::read_to_string(e.path().join("schedstat")) {
            ns += s
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
        }
    }
    ns as f64 * 1e-9
}

/// Median wall and CPU seconds over `reps` runs after one warm-up.
fn median_time(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    f();
    let mut wall = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..reps {
        let c = cpu_seconds();
        let s = Instant::now();
        f();
        wall.push(s.elapsed().as_secs_f64());
        cpu.push(cpu_seconds() - c);
    }
    wall.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    (wall[wall.len() / 2], cpu[cpu.len() / 2])
}

/// The load average as the table prints it.
fn load_text(l: Option<[f64; 3]>) -> String {
    l.map_or_else(
        || "unknown".into(),
        |l| format!("{:.2} {:.2} {:.2}", l[0], l[1], l[2]),
    )
}

/// Writes `machine.json` for the table: what the run ran on, and the load average before
/// (`before`, taken at the start) and after.
fn write_machine(dir: &Path, before: &Machine) {
    let after = cpu::load_average();
    eprintln!("load average after: {}", load_text(after));
    let esc = |s: &str| s.replace('\\', "\\\\").replace('"', "\\\"");
    let json = format!(
        "{{\"cpu\":\"{}\",\"vendor\":\"{}\",\"isa\":\"{}\",\"table_loads\":{},\"threads\":{},\"load_before\":\"{}\",\"load_after\":\"{}\"}}",
        esc(&before.cpu),
        esc(&before.vendor),
        before.isa,
        before.table_loads,
        before.threads,
        load_text(before.load_average),
        load_text(after)
    );
    std::fs::write(dir.join("machine.json"), format!("{json}\n")).expect("write machine.json");
}

struct Out {
    lines: Vec<String>,
}
impl Out {
    fn emit(&mut self, op: &str, size: &str, (median_s, cpu_s): (f64, f64), extra: &str) {
        let line = format!(
            "{{\"impl\":\"voltile\",\"op\":\"{op}\",\"size\":\"{size}\",\"median_s\":{median_s:.6},\"cpu_s\":{cpu_s:.6}{}{extra}}}",
            if extra.is_empty() { "" } else { "," }
        );
        eprintln!("{line}");
        self.lines.push(line);
    }
}

fn run<T: Voxel>(out: &mut Out, dir: &Path, n: u64, tag: &str, level: f64, reps: usize) {
    let size = format!("{n}^3 {tag}");
    let t0 = Instant::now();
    let vol: Volume<T> = make(n, if tag == "u8" { 255.0 } else { 1000.0 });
    eprintln!("generated {size} in {:.2}s", t0.elapsed().as_secs_f64());
    let path = dir.join(format!("vol_{n}_{tag}.raw"));
    std::fs::write(&path, vol.as_bytes()).expect("write raw volume");

    if want("crop") {
        // Crop: a centred box of half the edge (128³ of 256³, 256³ of 512³), and memcpy of as many bytes.
        let h = n / 2;
        let region = Region::new(
            [n / 4 + 1, n / 4 + 3, n / 4 - 1],
            [n / 4 + 1 + h, n / 4 + 3 + h, n / 4 - 1 + h],
        );
        let t = median_time(reps * 3, || {
            black_box(crop(&vol, &region).expect("crop"));
        });
        out.emit("crop", &size, t, &format!("\"region\":\"{region}\""));
        // memcpy of as many bytes into a fresh allocation, as the crop gets (malloc, no zeroing).
        let bytes = region.voxels() as usize * size_of::<T>();
        let src = &vol.as_bytes()[..bytes];
        let t = median_time(reps * 3, || {
            let mut dst: Vec<u8> = Vec::with_capacity(bytes);
            dst.extend_from_slice(src);
            black_box(dst);
        });
        out.emit("crop-memcpy", &size, t, "");
        // Both into a buffer reused from run to run.
        let mut buf = vec![T::default(); region.voxels() as usize];
        let t = median_time(reps * 3, || {
            crop_into(&vol, &region, &mut buf).expect("crop into");
            black_box(&buf);
        });
        out.emit("crop-into", &size, t, &format!("\"region\":\"{region}\""));
        let mut dst = vec![0u8; bytes];
        let t = median_time(reps * 3, || {
            dst.copy_from_slice(src);
            black_box(&dst);
        });
        out.emit("crop-into-memcpy", &size, t, "");
    }

    if want("resample") {
        // Resample: trilinear to 0.7× per axis (non-integer), and the 2× box filter.
        let to = Dims::new(n * 7 / 10, n * 7 / 10, n * 7 / 10);
        let t = median_time(reps, || {
            black_box(resample(&vol, to, DEFAULT_LIMIT_BYTES).expect("resample"));
        });
        out.emit("resample-trilinear", &size, t, &format!("\"to\":\"{to}\""));
        let t = median_time(reps, || {
            black_box(resample(&vol, vol.dims().halved(), DEFAULT_LIMIT_BYTES).expect("box"));
        });
        out.emit("resample-box2", &size, t, "");
    }

    // Gradient magnitude volume.
    let sp = Spacing::default();
    if want("gradient") {
        let t = median_time(reps, || {
            black_box(gradient_magnitude(&vol, sp, DEFAULT_LIMIT_BYTES).expect("gradient"));
        });
        out.emit("gradient-magnitude", &size, t, "");
    }

    // Fused gradient + 2D histogram, 256×256, ranges from the statistics (given, as stored in
    // the dataset's metadata) and the gradient range the peers use too.
    if want("hist2d") {
        let st = summary(vol.data());
        let gmax = voltile_process::max_gradient_magnitude(&vol, sp).expect("max grad");
        let opts = Hist2dOptions {
            value_range: Some((st.min, st.max)),
            grad_range: Some((0.0, gmax)),
            ..Hist2dOptions::default()
        };
        let t = median_time(reps, || {
            black_box(histogram_2d(&vol, &opts).expect("hist2d"));
        });
        out.emit(
            "hist2d-fused",
            &size,
            t,
            &format!("\"vmin\":{},\"vmax\":{},\"gmax\":{gmax}", st.min, st.max),
        );
        let t = median_time(reps, || {
            black_box(histogram_2d(&vol, &Hist2dOptions::default()).expect("hist2d"));
        });
        out.emit("hist2d-fused-default-ranges", &size, t, "");
    }

    if want("stats") {
        // Statistics.
        let t = median_time(reps, || {
            black_box(summary(vol.data()));
        });
        out.emit("stats-minmaxmeanstd", &size, t, "");
        let t = median_time(reps, || {
            black_box(statistics(vol.data()));
        });
        out.emit("stats-all-percentiles", &size, t, "");
    }

    if want("iso") {
        // Isosurface.
        let iso = IsoOptions::new(level);
        let mut tris = 0;
        let t = median_time(reps, || {
            let m = isosurface(&vol, &iso).expect("iso").mesh;
            tris = m.triangle_count();
            black_box(m);
        });
        out.emit(
            "isosurface",
            &size,
            t,
            &format!("\"triangles\":{tris},\"level\":{level}"),
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let dir = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("target/bench-process"),
    );
    let quick = args.iter().any(|a| a == "quick");
    std::fs::create_dir_all(&dir).expect("create data dir");
    let mut out = Out { lines: Vec::new() };
    let machine = Machine::detect(rayon::current_num_threads());
    eprintln!("{}", machine.describe());
    run::<u8>(&mut out, &dir, 256, "u8", 128.5, 7);
    if !quick {
        run::<u8>(&mut out, &dir, 512, "u8", 128.5, 5);
        run::<f32>(&mut out, &dir, 512, "f32", 500.0, 5);
    }
    let mut f = std::fs::File::create(dir.join("voltile.jsonl")).expect("results file");
    for l in &out.lines {
        writeln!(f, "{l}").expect("write results");
    }
    write_machine(&dir, &machine);
}
