//! Store benchmark: `cargo bench -p voltile-store --bench store` (`VOLTILE_BENCH_QUICK=1`: 256³ only).
//!
//! On generated volumes (synthetic `blobs` field) it prints medians over ≥ 5 runs of:
//! import raw file → store (zstd, pyramid, stats) next to plainly reading the raw file; a 256³
//! region read at level 0 with the cache cleared (warm disk) and cached, next to a memcpy of the
//! same bytes; raw / gzip / RLE reader speeds next to `std::fs::read`; and the peak memory of
//! importing a volume 4× the cache budget (measured in a child process, VmHWM).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::Instant;
use voltile_core::{Dims, Region, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_formats::{
    FileFormat, OpenOptions, VolumeReader, WriteOptions, create_writer, open_reader,
};
use voltile_store::{ImportOptions, NoProgress, Store};

const RUNS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// CPU time (user + system, all threads) of this process so far, in seconds.
fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of stat are utime and stime; `after` starts at field 3.
    let ticks: f64 = [11, 12]
        .iter()
        .filter_map(|&i| f.get(i)?.parse::<f64>().ok())
        .sum();
    ticks / 100.0
}

/// A measurement: median wall seconds, mean CPU seconds (all threads) per run.
#[derive(Clone, Copy)]
struct M {
    wall: f64,
    cpu: f64,
}

impl std::ops::Div for M {
    type Output = f64;
    fn div(self, o: M) -> f64 {
        self.wall / o.wall
    }
}

fn time_runs(runs: usize, mut f: impl FnMut()) -> M {
    let c0 = cpu_seconds();
    let v: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    M {
        wall: median(v),
        cpu: (cpu_seconds() - c0) / runs as f64,
    }
}

fn spec(d: Dims, ty: VoxelType) -> SynthSpec {
    SynthSpec::new(SynthKind::Blobs, d, ty)
}

/// Streams a generated volume into a file of the given format.
fn write_file(path: &Path, s: &SynthSpec, format: FileFormat) {
    let mut g = generator(s).expect("generator");
    let h = g.header().clone();
    let mut w = create_writer(
        path,
        &h,
        &WriteOptions {
            format: Some(format),
            endian: None,
        },
    )
    .expect("writer");
    let slab = 32.min(h.dims.z) as usize;
    let mut buf = vec![0u8; h.slice_bytes() * slab];
    let mut z = 0u64;
    while z < h.dims.z {
        let n = (slab as u64).min(h.dims.z - z) as usize;
        g.read_slices(&mut buf[..n * h.slice_bytes()])
            .expect("generate");
        w.write_slices(&buf[..n * h.slice_bytes()]).expect("write");
        z += n as u64;
    }
    w.finish().expect("finish");
}

fn open_opts(s: &SynthSpec, format: FileFormat) -> OpenOptions {
    OpenOptions {
        format: Some(format),
        dims: Some(s.dims),
        voxel_type: Some(s.voxel_type),
        ..Default::default()
    }
}

/// Reads a whole file through a reader, 64 slices at a time.
fn drain(mut r: Box<dyn VolumeReader>) -> u64 {
    let h = r.header().clone();
    let slab = 64.min(h.dims.z);
    let mut buf = vec![0u8; h.slice_bytes() * slab as usize];
    let total = h.dims.z * h.time_steps;
    let mut z = 0;
    let mut sum = 0u64;
    while z < total {
        let n = slab.min(total - z) as usize;
        r.read_slices(&mut buf[..n * h.slice_bytes()])
            .expect("read");
        sum = sum.wrapping_add(buf[0] as u64);
        z += n as u64;
    }
    sum
}

/// Prints one table row: median wall time, and CPU time per run (all threads).
/// Prints one table row: median wall time, and CPU time per run (all threads).
fn row(what: &str, data: &str, m: M, bytes: u64, note: String) {
    let per_cpu = if m.cpu > 0.0 {
        format!("{:.0}", bytes as f64 / m.cpu / 1e6)
    } else {
        "—".into()
    };
    println!(
        "| {what} | {data} | {:.1} | {:.0} | {:.1} | {per_cpu} | {note} |",
        m.wall * 1e3,
        bytes as f64 / m.wall / 1e6,
        m.cpu * 1e3,
    );
}

fn bench_case(tmp: &Path, d: Dims, ty: VoxelType) {
    let s = spec(d, ty);
    let label = format!("{}³ {}", d.x, ty);
    let bytes = d.voxels() * ty.size_bytes() as u64;
    let raw = tmp.join(format!("v{}-{}.raw", d.x, ty));
    write_file(&raw, &s, FileFormat::Raw);
    // Warm the page cache.
    let _ = std::fs::read(&raw).expect("read raw");

    let t_read = time_runs(RUNS, || {
        drain(open_reader(&raw, &open_opts(&s, FileFormat::Raw)).expect("open"));
    });
    row(
        "raw reader (plain read)",
        &label,
        t_read,
        bytes,
        String::new(),
    );

    let store = Store::open(&tmp.join("store")).expect("store");
    let opts = ImportOptions {
        overwrite: true,
        ..Default::default()
    };
    let mut size = 0;
    // Fresh names, so that removing the previous dataset is not timed.
    let mut k = 0;
    let t_imp = time_runs(RUNS, || {
        let mut r = open_reader(&raw, &open_opts(&s, FileFormat::Raw)).expect("open");
        k += 1;
        let info = store
            .import(&format!("bench{k}"), r.as_mut(), &opts, &NoProgress)
            .expect("import");
        size = info.size_on_disk_bytes;
    });
    for i in 1..k {
        store.remove(&format!("bench{i}")).expect("remove");
    }
    let mut r = open_reader(&raw, &open_opts(&s, FileFormat::Raw)).expect("open");
    store
        .import("bench", r.as_mut(), &opts, &NoProgress)
        .expect("import");
    store.remove(&format!("bench{k}")).expect("remove");
    row(
        "import raw → store (zstd:1, pyramid, stats)",
        &label,
        t_imp,
        bytes,
        format!(
            "{:.2}× plain read time; ratio {:.2}",
            t_imp / t_read,
            bytes as f64 / size as f64
        ),
    );

    // 256³ region reads at level 0.
    let ds = store.dataset("bench").expect("dataset");
    let e = 256.min(d.x);
    let off = if d.x > 256 { 128 } else { 0 };
    let region = Region::new([off; 3], [off + e; 3]);
    let rbytes = region.voxels() * ty.size_bytes() as u64;
    let mut out = vec![0u8; rbytes as usize];
    let t_cold = time_runs(RUNS, || {
        store.clear_cache();
        ds.read_region_bytes(0, 0, &region, &mut out).expect("read");
    });
    let src = vec![1u8; rbytes as usize];
    let mut dst = vec![0u8; rbytes as usize];
    let t_memcpy = time_runs(RUNS * 8, || {
        dst.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&dst);
    });
    ds.read_region_bytes(0, 0, &region, &mut out).expect("read");
    let t_hot = time_runs(RUNS * 8, || {
        ds.read_region_bytes(0, 0, &region, &mut out).expect("read");
    });
    // The same on one thread: compares with the (single-threaded) memcpy even when other
    // processes compete for the cores.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let t_hot1 = pool.install(|| {
        time_runs(RUNS * 8, || {
            ds.read_region_bytes(0, 0, &region, &mut out).expect("read");
        })
    });
    let rl = format!("{label}, region {e}³ @{off}");
    row(
        "read region, cache cleared (warm disk)",
        &rl,
        t_cold,
        rbytes,
        String::new(),
    );
    row(
        "read region, cached",
        &rl,
        t_hot,
        rbytes,
        format!("{:.0}% of memcpy", t_memcpy / t_hot * 100.0),
    );
    row(
        "read region, cached, 1 thread",
        &rl,
        t_hot1,
        rbytes,
        format!("{:.0}% of memcpy", t_memcpy / t_hot1 * 100.0),
    );
    row(
        "memcpy of the same bytes",
        &rl,
        t_memcpy,
        rbytes,
        String::new(),
    );
    if d.x > 256 {
        let un = Region::new([100, 37, 61], [356, 293, 317]);
        let t_un = time_runs(RUNS, || {
            store.clear_cache();
            ds.read_region_bytes(0, 0, &un, &mut out).expect("read");
        });
        row(
            "read region unaligned, cache cleared",
            &format!("{label}, region 256³ @100,37,61"),
            t_un,
            rbytes,
            String::new(),
        );
    }
    store.remove("bench").expect("remove");
    let _ = std::fs::remove_file(&raw);
}

fn bench_readers(tmp: &Path, d: Dims) {
    let s = spec(d, VoxelType::U8);
    let label = format!("{}³ u8", d.x);
    let bytes = d.voxels();
    let raw = tmp.join("r.raw");
    let gz = tmp.join("r.raw.gz");
    let rle = tmp.join("r.rle");
    write_file(&raw, &s, FileFormat::Raw);
    write_file(&gz, &s, FileFormat::RawGzip);
    write_file(&rle, &s, FileFormat::Rle);
    let _ = std::fs::read(&raw);
    let t_fs = time_runs(RUNS, || {
        std::hint::black_box(std::fs::read(&raw).expect("read"));
    });
    row(
        "std::fs::read (raw file into memory)",
        &label,
        t_fs,
        bytes,
        String::new(),
    );
    for (name, p, f) in [
        ("raw", &raw, FileFormat::Raw),
        ("gzip", &gz, FileFormat::RawGzip),
        ("RLE", &rle, FileFormat::Rle),
    ] {
        let fsize = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        let t = time_runs(RUNS, || {
            drain(open_reader(p, &open_opts(&s, f)).expect("open"));
        });
        row(
            &format!("{name} reader"),
            &label,
            t,
            bytes,
            format!(
                "{:.2}× fs::read time; file {:.1} MB",
                t / t_fs,
                fsize as f64 / 1e6
            ),
        );
    }
    // Import straight from the gzip file: decompression overlaps chunk encoding.
    let store = Store::open(&tmp.join("gz-store")).expect("store");
    let opts = ImportOptions {
        overwrite: true,
        ..Default::default()
    };
    let t_gz = time_runs(RUNS, || {
        drain(open_reader(&gz, &open_opts(&s, FileFormat::RawGzip)).expect("open"));
    });
    let mut k = 0;
    let t_imp = time_runs(RUNS, || {
        let mut r = open_reader(&gz, &open_opts(&s, FileFormat::RawGzip)).expect("open");
        k += 1;
        store
            .import(&format!("gz{k}"), r.as_mut(), &opts, &NoProgress)
            .expect("import");
    });
    row(
        "import gzip file → store",
        &label,
        t_imp,
        bytes,
        format!("{:.2}× gzip reader time", t_imp / t_gz),
    );
    let _ = std::fs::remove_dir_all(tmp.join("gz-store"));
    for p in [raw, gz, rle] {
        let _ = std::fs::remove_file(p);
    }
}

fn vm_hwm_kib() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// Child process: import a generated volume of 4× the budget, then read it back region by region.
fn peak_child(dir: &Path, budget: u64) {
    let d = Dims::new(512, 512, 4 * budget / (512 * 512));
    let store = Store::open(dir).expect("store").with_cache_budget(budget);
    let mut g = generator(&spec(d, VoxelType::U8)).expect("generator");
    let after_start = vm_hwm_kib();
    store
        .import("peak", g.as_mut(), &ImportOptions::default(), &NoProgress)
        .expect("import");
    let after_import = vm_hwm_kib();
    let ds = store.dataset("peak").expect("dataset");
    let mut out = vec![0u8; 256 * 256 * 256];
    for z in (0..d.z).step_by(256) {
        for y in (0..512).step_by(256) {
            for x in (0..512).step_by(256) {
                let r = Region::new([x, y, z], [x + 256, y + 256, (z + 256).min(d.z)]);
                let n = r.voxels() as usize;
                ds.read_region_bytes(0, 0, &r, &mut out[..n]).expect("read");
            }
        }
    }
    let after_read = vm_hwm_kib();
    println!(
        "PEAK {} {after_start} {after_import} {after_read} {}",
        d.voxels(),
        store.cache_stats().bytes
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--peak-child") {
        let dir = PathBuf::from(&args[i + 1]);
        let budget: u64 = args[i + 2].parse().expect("budget");
        peak_child(&dir, budget);
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "--profile-import") {
        // For profilers: import one in-memory volume repeatedly (no file or generator cost).
        let n: u64 = args.get(i + 1).and_then(|v| v.parse().ok()).unwrap_or(256);
        let ty: VoxelType = args
            .get(i + 2)
            .and_then(|v| v.parse().ok())
            .unwrap_or(VoxelType::U8);
        let d = Dims::new(n, n, n);
        let mut g = generator(&spec(d, ty)).expect("generator");
        let mut bytes = vec![0u8; g.header().step_bytes() as usize];
        g.read_slices(&mut bytes).expect("generate");
        let vol = voltile_core::AnyVolume::from_bytes(ty, d, &bytes).expect("volume");
        let tmp = tempfile::tempdir().expect("tempdir");
        let store = Store::open(tmp.path()).expect("store");
        let compression = args
            .iter()
            .position(|a| a == "--compression")
            .and_then(|k| args.get(k + 1))
            .and_then(|c| c.parse().ok())
            .unwrap_or_default();
        let opts = ImportOptions {
            overwrite: true,
            compression,
            ..Default::default()
        };
        let read = args.iter().any(|a| a == "--read");
        for _ in 0..if read { 1 } else { 10 } {
            let t = Instant::now();
            let mut r = voltile_formats::MemoryReader::new(vol.clone(), Default::default(), "mem");
            store
                .import("p", &mut r, &opts, &NoProgress)
                .expect("import");
            println!("import {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
            if !read {
                store.remove("p").expect("remove");
            }
        }
        if read {
            let ds = store.dataset("p").expect("dataset");
            let region = d.full_region();
            let mut out = vec![0u8; bytes.len()];
            let cached = args.iter().any(|a| a == "--cached");
            for _ in 0..if cached { 200 } else { 20 } {
                if !cached {
                    store.clear_cache();
                }
                ds.read_region_bytes(0, 0, &region, &mut out).expect("read");
            }
            assert_eq!(out, bytes);
        }
        return;
    }
    if args.iter().any(|a| a == "--list") {
        return;
    }
    let quick = std::env::var("VOLTILE_BENCH_QUICK").as_deref() == Ok("1");
    let tmp = tempfile::tempdir_in(
        std::env::var_os("VOLTILE_BENCH_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(std::env::temp_dir),
    )
    .expect("tempdir");
    println!(
        "voltile-store bench, {} threads, medians of ≥{RUNS} runs{}",
        rayon::current_num_threads(),
        if quick { " (quick)" } else { "" }
    );
    println!();
    println!("| what | data | median wall ms | MB/s (wall) | CPU ms/run | MB per CPU-s | note |");
    println!("|---|---|---|---|---|---|---|");
    let mut cases = vec![(Dims::new(256, 256, 256), VoxelType::U8)];
    if !quick {
        cases.push((Dims::new(512, 512, 512), VoxelType::U8));
        cases.push((Dims::new(512, 512, 512), VoxelType::F32));
    }
    for (d, ty) in cases {
        bench_case(tmp.path(), d, ty);
    }
    bench_readers(tmp.path(), Dims::new(256, 256, 256));
    if !quick {
        bench_readers(tmp.path(), Dims::new(512, 512, 512));
    }
    // Peak memory in a child process.
    let budget: u64 = if quick { 32 << 20 } else { 128 << 20 };
    let exe = std::env::current_exe().expect("exe");
    let out = std::process::Command::new(exe)
        .arg("--peak-child")
        .arg(tmp.path().join("peak-store"))
        .arg(budget.to_string())
        .output()
        .expect("child");
    let text = String::from_utf8_lossy(&out.stdout);
    if let Some(l) = text.lines().find(|l| l.starts_with("PEAK")) {
        let v: Vec<u64> = l
            .split_whitespace()
            .skip(1)
            .filter_map(|x| x.parse().ok())
            .collect();
        let mib = |k: u64| k as f64 / 1024.0;
        println!();
        println!(
            "peak memory: import of {:.0} MiB u8 (4× a {} MiB cache budget): VmHWM {:.0} MiB after import, {:.0} MiB after reading it all back in 256³ regions (limit budget + 256 = {} MiB; cache held {:.0} MiB)",
            v[0] as f64 / 1048576.0,
            budget >> 20,
            mib(v[2]),
            mib(v[3]),
            (budget >> 20) + 256,
            v[4] as f64 / 1048576.0
        );
    } else {
        println!(
            "peak memory child failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
