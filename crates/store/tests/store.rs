//! Integration tests of the store: import → read round trips for every voxel type, pyramid values
//! against a brute-force 2×2×2 mean, statistics and histograms against a direct computation, the
//! catalog's naming and atomicity rules, the chunk cache, and derived datasets.

#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use voltile_core::{
    AnyVolume, Dims, Histogram, Region, RunningStats, Spacing, Voxel, VoxelType, with_voxel_type,
};
use voltile_formats::{FormatError, MemoryReader, VolumeHeader, VolumeReader};
use voltile_store::{Compression, ImportOptions, NoProgress, Progress, Store, StoreError};

/// A reader over the bytes of several time steps, optionally failing after some bytes.
struct StepsReader {
    header: VolumeHeader,
    data: Vec<u8>,
    off: usize,
    fail_after: Option<usize>,
}

impl VolumeReader for StepsReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }
    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        if let Some(f) = self.fail_after
            && self.off + out.len() > f
        {
            return Err(FormatError::Usage("simulated read failure half way".into()));
        }
        let end = self.off + out.len();
        if !out.len().is_multiple_of(self.header.slice_bytes()) || end > self.data.len() {
            return Err(FormatError::Usage("bad read".into()));
        }
        out.copy_from_slice(&self.data[self.off..end]);
        self.off = end;
        Ok(())
    }
}

/// A deterministic field with both signs, fractions for floats and the full range for 8-bit.
fn value<T: Voxel>(x: u64, y: u64, z: u64, t: u64) -> T {
    let h = (x.wrapping_mul(73_856_093)
        ^ y.wrapping_mul(19_349_663)
        ^ z.wrapping_mul(83_492_791)
        ^ t.wrapping_mul(2_654_435_761))
        % 1000;
    let smooth = (x as f64 * 0.7 + y as f64 * 1.3 + z as f64 * 2.1 + t as f64 * 5.0) % 200.0;
    let v = match T::TYPE {
        VoxelType::U8 => (h % 256) as f64,
        VoxelType::I8 => (h % 256) as f64 - 128.0,
        VoxelType::U16 => smooth * 300.0 + h as f64,
        VoxelType::I16 => smooth * 100.0 - 10_000.0 + h as f64,
        VoxelType::U32 => smooth * 1.0e6 + h as f64,
        VoxelType::I32 => smooth * 1.0e6 - 5.0e7 + h as f64,
        VoxelType::F32 | VoxelType::F64 => smooth * 0.37 - 20.0 + h as f64 * 1.0e-3,
    };
    T::from_f64(v)
}

fn volume<T: Voxel>(d: Dims, t: u64) -> Vec<T> {
    let mut v = Vec::with_capacity(d.voxels() as usize);
    for z in 0..d.z {
        for y in 0..d.y {
            for x in 0..d.x {
                v.push(value::<T>(x, y, z, t));
            }
        }
    }
    v
}

fn reader<T: Voxel>(d: Dims, steps: u64) -> (StepsReader, Vec<Vec<T>>) {
    let vols: Vec<Vec<T>> = (0..steps).map(|t| volume::<T>(d, t)).collect();
    let mut data = Vec::new();
    for v in &vols {
        data.extend_from_slice(bytemuck::cast_slice(v));
    }
    let header = VolumeHeader {
        dims: d,
        voxel_type: T::TYPE,
        spacing: Spacing {
            x: 0.5,
            y: 1.0,
            z: 2.0,
        },
        time_steps: steps,
        time_step_seconds: (steps > 1).then_some(0.25),
        source: "test field".into(),
        space: Default::default(),
    };
    (
        StepsReader {
            header,
            data,
            off: 0,
            fail_after: None,
        },
        vols,
    )
}

/// Brute-force next pyramid level: mean of the existing voxels of each 2×2×2 block.
fn reference_down<T: Voxel>(v: &[T], d: Dims) -> (Vec<T>, Dims) {
    let c = d.halved();
    let mut out = Vec::with_capacity(c.voxels() as usize);
    for z in 0..c.z {
        for y in 0..c.y {
            for x in 0..c.x {
                let mut s = 0.0;
                let mut n = 0.0;
                for dz in 0..2 {
                    for dy in 0..2 {
                        for dx in 0..2 {
                            let (xx, yy, zz) = (2 * x + dx, 2 * y + dy, 2 * z + dz);
                            if xx < d.x && yy < d.y && zz < d.z {
                                s += v[d.index(xx, yy, zz)].to_f64();
                                n += 1.0;
                            }
                        }
                    }
                }
                out.push(T::from_f64(s / n));
            }
        }
    }
    (out, c)
}

fn temp_store() -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&dir.path().join("store")).unwrap();
    (dir, store)
}

/// Imports the generated volume `reader::<T>(d, steps)` under `name` with `chunk`-sized chunks;
/// returns the dataset and the source time steps.
fn import_chunked<T: Voxel>(
    store: &Store,
    name: &str,
    d: Dims,
    steps: u64,
    chunk: u64,
) -> (voltile_store::Dataset, Vec<Vec<T>>) {
    let (mut r, vols) = reader::<T>(d, steps);
    let opts = ImportOptions {
        chunk,
        ..Default::default()
    };
    store.import(name, &mut r, &opts, &NoProgress).unwrap();
    (store.dataset(name).unwrap(), vols)
}

fn read_all<T: Voxel>(ds: &voltile_store::Dataset, level: usize, t: u64) -> Vec<T> {
    let d = ds.info().levels[level].dims;
    let mut out = vec![T::default(); d.voxels() as usize];
    ds.read_region_into(level, t, &d.full_region(), &mut out)
        .unwrap();
    out
}

fn same<T: Voxel>(a: &[T], b: &[T]) -> bool {
    // Bitwise equality (NaN-safe).
    bytemuck::cast_slice::<T, u8>(a) == bytemuck::cast_slice::<T, u8>(b)
}

fn check_round_trip<T: Voxel>(
    store: &Store,
    name: &str,
    d: Dims,
    steps: u64,
    opts: &ImportOptions,
) {
    let (mut r, vols) = reader::<T>(d, steps);
    let info = store.import(name, &mut r, opts, &NoProgress).unwrap();
    assert_eq!(info.dims, d);
    assert_eq!(info.voxel_type, T::TYPE);
    assert_eq!(info.time_steps, steps);
    assert_eq!(info, store.info(name).unwrap());
    let ds = store.dataset(name).unwrap();
    // Every level of every step equals the brute-force pyramid.
    let mut level_stats = vec![RunningStats::new(); info.levels.len()];
    for (t, v0) in vols.iter().enumerate() {
        let mut v = v0.clone();
        let mut dims = d;
        for (l, li) in info.levels.iter().enumerate() {
            assert_eq!(li.dims, dims, "{name} level {l} dims");
            let got = read_all::<T>(&ds, l, t as u64);
            if l == 0 || !T::TYPE.is_float() {
                assert!(
                    same(&got, &v),
                    "{name}: level {l} t {t} differs from the reference"
                );
            } else {
                // Means of floats may differ in the last bit with the summation order.
                for (a, b) in got.iter().zip(&v) {
                    let (a, b) = (a.to_f64(), b.to_f64());
                    assert!(
                        (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
                        "{name}: level {l} t {t}: {a} vs {b}"
                    );
                }
            }
            level_stats[l].merge(&RunningStats::from_slice(&got));
            if l + 1 < info.levels.len() {
                let (n, nd) = reference_down(&v, dims);
                v = n;
                dims = nd;
            }
        }
        assert!(dims.max_axis() <= 64);
    }
    // Statistics per level and the level-0 histogram.
    for (l, li) in info.levels.iter().enumerate() {
        let r = level_stats[l].finish();
        let s = li.stats;
        assert_eq!(
            (s.count, s.min, s.max),
            (r.count, r.min, r.max),
            "{name} level {l}"
        );
        let tol = 1e-9 * (1.0 + r.mean.abs().max(r.std));
        assert!(
            (s.mean - r.mean).abs() <= tol,
            "{name} level {l} mean {} vs {}",
            s.mean,
            r.mean
        );
        assert!(
            (s.std - r.std).abs() <= tol,
            "{name} level {l} std {} vs {}",
            s.std,
            r.std
        );
    }
    assert_eq!(info.stats, info.levels[0].stats);
    assert_eq!(info.value_range, (info.stats.min, info.stats.max));
    let mut h = Histogram::new(256, info.stats.min, info.stats.max);
    for v in &vols {
        h.add_slice(v);
    }
    assert_eq!(info.histogram, h, "{name} histogram");
    assert_eq!(info.histogram.total(), d.voxels() * steps);
}

#[test]
fn every_voxel_type_round_trips_with_odd_dims() {
    let (_tmp, store) = temp_store();
    for ty in VoxelType::ALL {
        let name = format!("odd-{ty}");
        with_voxel_type!(ty, T => check_round_trip::<T>(&store, &name, Dims::new(67, 33, 5), 1, &ImportOptions::default()));
    }
    let info = store.info("odd-u8").unwrap();
    assert_eq!(info.levels.len(), 2);
    assert_eq!(info.levels[1].dims, Dims::new(34, 17, 3));
    assert_eq!(
        info.levels[1].spacing,
        Spacing {
            x: 1.0,
            y: 2.0,
            z: 4.0
        }
    );
    assert_eq!(info.chunk, [64, 33, 5]);
    assert_eq!(info.compression, "zstd:1");
    assert_eq!(store.list().unwrap().len(), 8);
}

#[test]
fn time_series_round_trip() {
    let (_tmp, store) = temp_store();
    for ty in [VoxelType::U8, VoxelType::I16, VoxelType::F32] {
        let name = format!("ts-{ty}");
        let opts = ImportOptions {
            chunk: 8,
            ..Default::default()
        };
        with_voxel_type!(ty, T => check_round_trip::<T>(&store, &name, Dims::new(70, 9, 13), 3, &opts));
    }
    let info = store.info("ts-u8").unwrap();
    assert_eq!(info.time_steps, 3);
    assert_eq!(info.time_step_seconds, Some(0.25));
}

#[test]
fn deep_pyramid_with_odd_chunks_and_many_slabs() {
    let (_tmp, store) = temp_store();
    // Chunk 5 is odd: slabs end between the slices of a 2×2×2 block.
    let opts = ImportOptions {
        chunk: 5,
        ..Default::default()
    };
    check_round_trip::<u16>(&store, "deep", Dims::new(261, 7, 37), 1, &opts);
    let info = store.info("deep").unwrap();
    let dims: Vec<Dims> = info.levels.iter().map(|l| l.dims).collect();
    assert_eq!(
        dims,
        vec![
            Dims::new(261, 7, 37),
            Dims::new(131, 4, 19),
            Dims::new(66, 2, 10),
            Dims::new(33, 1, 5)
        ]
    );
    let opts = ImportOptions {
        chunk: 8,
        ..Default::default()
    };
    check_round_trip::<f64>(&store, "deep-f64", Dims::new(130, 20, 37), 2, &opts);
}

#[test]
fn compressions_and_sharding_round_trip() {
    let (_tmp, store) = temp_store();
    let cases = [
        (
            "gzip",
            ImportOptions {
                chunk: 16,
                compression: Compression::Gzip { level: 6 },
                ..Default::default()
            },
        ),
        (
            "none",
            ImportOptions {
                chunk: 16,
                compression: Compression::None,
                ..Default::default()
            },
        ),
        (
            "zstd5",
            ImportOptions {
                chunk: 16,
                compression: Compression::Zstd { level: 5 },
                ..Default::default()
            },
        ),
        (
            "sharded",
            ImportOptions {
                chunk: 8,
                shard_chunks: Some(2),
                ..Default::default()
            },
        ),
        (
            "sharded3",
            ImportOptions {
                chunk: 4,
                shard_chunks: Some(3),
                compression: Compression::None,
                ..Default::default()
            },
        ),
    ];
    for (name, opts) in &cases {
        check_round_trip::<i16>(&store, name, Dims::new(67, 33, 21), 1, opts);
        check_round_trip::<f32>(
            &store,
            &format!("{name}-f32-t"),
            Dims::new(67, 10, 9),
            2,
            opts,
        );
    }
    let info = store.info("sharded").unwrap();
    assert_eq!(info.shard_chunks, Some(2));
    assert_eq!(store.info("gzip").unwrap().compression, "gzip:6");
    assert_eq!(store.info("none").unwrap().compression, "none");
    // Uncompressed is the largest.
    assert!(
        store.info("none").unwrap().size_on_disk_bytes
            > store.info("zstd5").unwrap().size_on_disk_bytes
    );
}

/// A dataset over `shard_above_bytes` is sharded without being asked (4³ chunks a shard when
/// the slab fits), one at or under it is not, and `--no-shard` (`None`) never shards; the
/// values round-trip either way. The files on disk are the truth: far fewer when sharded.
#[test]
fn large_datasets_are_sharded_without_being_asked() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(67, 40, 36);
    let bytes = d.voxels() * 2;
    let auto = |limit: Option<u64>| ImportOptions {
        chunk: 8,
        shard_above_bytes: limit,
        ..Default::default()
    };
    check_round_trip::<i16>(&store, "over", d, 1, &auto(Some(bytes - 1)));
    check_round_trip::<i16>(&store, "at", d, 1, &auto(Some(bytes)));
    check_round_trip::<i16>(&store, "never", d, 1, &auto(None));
    assert_eq!(store.info("over").unwrap().shard_chunks, Some(4));
    assert_eq!(store.info("at").unwrap().shard_chunks, None);
    assert_eq!(store.info("never").unwrap().shard_chunks, None);
    let files = |name: &str| {
        fn count(p: &Path) -> usize {
            std::fs::read_dir(p)
                .unwrap()
                .map(|e| {
                    let p = e.unwrap().path();
                    if p.is_dir() { count(&p) } else { 1 }
                })
                .sum()
        }
        count(&store.root().join(format!("{name}.ome.zarr")))
    };
    // Level 0 alone is 9×5×5 = 225 chunks; its shards, 3×2×2 = 12.
    assert!(files("at") > 225, "{}", files("at"));
    assert!(files("over") < 60, "{}", files("over"));

    // The rule itself: the default threshold is 4 GiB, and the slab must fit in 2 GiB.
    let opts = ImportOptions::default();
    assert_eq!(opts.shards_for(Dims::new(1024, 1024, 1024), 1, 1), None);
    assert_eq!(opts.shards_for(Dims::new(2048, 2048, 2048), 1, 1), Some(4));
    assert_eq!(opts.shards_for(Dims::new(4096, 4096, 2048), 1, 1), Some(2));
    assert_eq!(opts.shards_for(Dims::new(16384, 16384, 64), 1, 1), None);
    assert_eq!(opts.shards_for(Dims::new(512, 512, 512), 169, 4), Some(4));
    let asked = ImportOptions {
        shard_chunks: Some(3),
        ..Default::default()
    };
    assert_eq!(asked.shards_for(Dims::new(8, 8, 8), 1, 1), Some(3));
}

#[test]
fn names_are_validated() {
    let (tmp, store) = temp_store();
    let long = "x".repeat(129);
    for bad in [
        "../x",
        "a/b",
        ".hidden",
        "",
        long.as_str(),
        "-x",
        "a..b",
        "a\\b",
        "a b",
    ] {
        let (mut r, _) = reader::<u8>(Dims::new(4, 4, 4), 1);
        let e = store
            .import(bad, &mut r, &ImportOptions::default(), &NoProgress)
            .unwrap_err();
        assert!(matches!(e, StoreError::BadName { .. }), "{bad:?}: {e}");
        assert!(matches!(store.info(bad), Err(StoreError::BadName { .. })));
        assert!(matches!(
            store.dataset(bad),
            Err(StoreError::BadName { .. })
        ));
        assert!(matches!(store.remove(bad), Err(StoreError::BadName { .. })));
    }
    assert!(store.list().unwrap().is_empty());
    // Nothing escaped the root.
    let outside: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(outside, vec![std::ffi::OsString::from("store")]);
    let e = store.info("missing").unwrap_err();
    assert!(matches!(e, StoreError::NotFound { .. }));
    assert!(e.to_string().contains("missing"));
}

fn entries(root: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn failed_import_leaves_nothing() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(40, 30, 200);
    let (mut r, _) = reader::<u16>(d, 1);
    r.fail_after = Some(r.data.len() / 2);
    let opts = ImportOptions {
        chunk: 16,
        ..Default::default()
    };
    let e = store
        .import("half", &mut r, &opts, &NoProgress)
        .unwrap_err();
    assert!(
        matches!(e, StoreError::Import { ref name, .. } if name == "half"),
        "{e}"
    );
    assert!(e.to_string().contains("half"), "{e}");
    assert!(store.list().unwrap().is_empty());
    assert!(
        entries(store.root()).is_empty(),
        "{:?}",
        entries(store.root())
    );
    assert!(matches!(
        store.info("half"),
        Err(StoreError::NotFound { .. })
    ));
}

#[test]
fn overwrite_is_refused_unless_asked_and_remove_works() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(20, 20, 20);
    let a = AnyVolume::from(voltile_core::Volume::<u8>::from_fn(d, |x, _, _| x as u8));
    let b = AnyVolume::from(voltile_core::Volume::<u8>::from_fn(d, |_, y, _| {
        100 + y as u8
    }));
    let opts = ImportOptions::default();
    store
        .import(
            "v",
            &mut MemoryReader::new(a.clone(), Spacing::default(), "a"),
            &opts,
            &NoProgress,
        )
        .unwrap();
    let ds = store.dataset("v").unwrap();
    assert_eq!(ds.read_region(0, 0, &d.full_region()).unwrap(), a);
    let e = store
        .import(
            "v",
            &mut MemoryReader::new(b.clone(), Spacing::default(), "b"),
            &opts,
            &NoProgress,
        )
        .unwrap_err();
    assert!(matches!(e, StoreError::Exists { .. }), "{e}");
    assert_eq!(store.info("v").unwrap().source, "a");
    let over = ImportOptions {
        overwrite: true,
        ..Default::default()
    };
    store
        .import(
            "v",
            &mut MemoryReader::new(b.clone(), Spacing::default(), "b"),
            &over,
            &NoProgress,
        )
        .unwrap();
    assert_eq!(store.info("v").unwrap().source, "b");
    // A fresh handle sees the new data (no stale cached chunks).
    let ds2 = store.dataset("v").unwrap();
    assert_eq!(ds2.read_region(0, 0, &d.full_region()).unwrap(), b);
    assert_eq!(entries(store.root()), vec!["v.ome.zarr".to_string()]);
    store.remove("v").unwrap();
    assert!(matches!(store.info("v"), Err(StoreError::NotFound { .. })));
    assert!(matches!(
        store.remove("v"),
        Err(StoreError::NotFound { .. })
    ));
    assert!(store.list().unwrap().is_empty());
    assert!(entries(store.root()).is_empty());
}

#[test]
fn stale_temp_dirs_are_removed_and_hidden_entries_ignored() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("s");
    std::fs::create_dir_all(root.join(".tmp-x-4000000-0/0")).unwrap();
    std::fs::create_dir_all(root.join(".tmp-y-z-4000001-3")).unwrap();
    let mine = format!(".tmp-live-{}-0", std::process::id());
    std::fs::create_dir_all(root.join(&mine)).unwrap();
    std::fs::create_dir_all(root.join(".hidden.ome.zarr")).unwrap();
    std::fs::write(root.join("notes.txt"), "hi").unwrap();
    let store = Store::open(&root).unwrap();
    let left = entries(&root);
    assert_eq!(
        left,
        vec![
            ".hidden.ome.zarr".to_string(),
            mine,
            "notes.txt".to_string()
        ]
    );
    assert!(store.list().unwrap().is_empty());
    assert!(store.names().unwrap().is_empty());
    // `names` gives the names `list` gives, sorted, without reading metadata.
    for name in ["zeta", "alpha"] {
        let (mut r, _) = reader::<u8>(Dims::new(4, 4, 4), 1);
        store
            .import(name, &mut r, &ImportOptions::default(), &NoProgress)
            .unwrap();
    }
    let listed: Vec<String> = store.list().unwrap().into_iter().map(|i| i.name).collect();
    assert_eq!(listed, ["alpha", "zeta"]);
    assert_eq!(store.names().unwrap(), listed);
}

#[derive(Default)]
struct Counting {
    total: AtomicU64,
    done: AtomicU64,
    finished: AtomicU64,
    what: Mutex<String>,
    described: Mutex<Vec<String>>,
}
impl Progress for Counting {
    fn start(&self, total: u64, what: &str) {
        self.total.store(total, Ordering::SeqCst);
        *self.what.lock().unwrap() = what.to_string();
    }
    fn advance(&self, b: u64) {
        self.done.fetch_add(b, Ordering::SeqCst);
    }
    fn finish(&self) {
        self.finished.fetch_add(1, Ordering::SeqCst);
    }
    fn describe(&self, what: &str) {
        self.described.lock().unwrap().push(what.to_string());
    }
}

#[test]
fn progress_counts_every_byte() {
    let (_tmp, store) = temp_store();
    let (mut r, _) = reader::<f32>(Dims::new(30, 20, 70), 2);
    let p = Counting::default();
    store
        .import(
            "p",
            &mut r,
            &ImportOptions {
                chunk: 16,
                ..Default::default()
            },
            &p,
        )
        .unwrap();
    // Floating-point samples: the source's bytes of both steps, then the histograms' second
    // pass over the same voxels; the bar names the step it is at.
    let total = 30 * 20 * 70 * 4 * 2 * 2;
    assert_eq!(p.total.load(Ordering::SeqCst), total);
    assert_eq!(p.done.load(Ordering::SeqCst), total);
    assert_eq!(p.finished.load(Ordering::SeqCst), 1);
    assert!(p.what.lock().unwrap().contains('p'));
    assert_eq!(
        *p.described.lock().unwrap(),
        [
            "import p · step 1/2",
            "import p · step 2/2",
            "import p · histograms",
            "import p · histogram of step 1/2",
            "import p · histogram of step 2/2",
        ]
    );

    // Integer samples count their histograms as they go: one pass.
    let (mut r, _) = reader::<u16>(Dims::new(30, 20, 70), 3);
    let p = Counting::default();
    store
        .import("q", &mut r, &ImportOptions::default(), &p)
        .unwrap();
    let total = 30 * 20 * 70 * 2 * 3;
    assert_eq!(p.total.load(Ordering::SeqCst), total);
    assert_eq!(p.done.load(Ordering::SeqCst), total);
    assert_eq!(
        *p.described.lock().unwrap(),
        [
            "import q · step 1/3",
            "import q · step 2/3",
            "import q · step 3/3"
        ]
    );
}

#[test]
fn region_reads_touch_only_intersecting_chunks() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(64, 64, 64);
    let (ds, vols) = import_chunked::<u16>(&store, "c", d, 1, 16);
    assert_eq!(ds.chunk_shape(0), Some([16, 16, 16]));
    let region = Region::new([5, 0, 17], [40, 16, 33]);
    let before = store.cache_stats();
    assert_eq!(before.misses, 0);
    let v = ds.read_region(0, 0, &region).unwrap();
    let s = store.cache_stats();
    // x: chunks 0,1,2; y: 0; z: 1,2 (z 17..33 spans 16..32 and 32..48).
    assert_eq!((s.misses, s.hits, s.entries), (6, 0, 6));
    assert_eq!(s.bytes, 6 * 16 * 16 * 16 * 2);
    let full = voltile_core::Volume::from_vec(d, vols[0].clone()).unwrap();
    assert_eq!(v, AnyVolume::from(full.crop(&region).unwrap()));
    ds.read_region(0, 0, &region).unwrap();
    let s = ds.cache_stats();
    assert_eq!((s.misses, s.hits), (6, 6));
    // Errors name the dataset and the region.
    let e = ds
        .read_region(0, 0, &Region::new([0, 0, 0], [65, 1, 1]))
        .unwrap_err();
    assert!(
        matches!(e, StoreError::Region { .. }) && e.to_string().contains("\"c\""),
        "{e}"
    );
    assert!(ds.read_region(5, 0, &region).is_err());
    assert!(ds.read_region(0, 1, &region).is_err());
    let mut wrong = vec![0u8; region.voxels() as usize];
    assert!(ds.read_region_into(0, 0, &region, &mut wrong).is_err());
}

#[test]
fn cache_budget_is_respected_with_lru_eviction() {
    let (_tmp, store) = temp_store();
    let chunk_bytes = 16 * 16 * 16;
    let store = store.with_cache_budget(3 * chunk_bytes);
    let d = Dims::new(64, 16, 16);
    let (ds, vols) = import_chunked::<u8>(&store, "lru", d, 1, 16);
    let chunk = |i: u64| Region::new([16 * i, 0, 0], [16 * i + 16, 16, 16]);
    for i in 0..4 {
        ds.read_region(0, 0, &chunk(i)).unwrap();
        assert!(store.cache_stats().bytes <= 3 * chunk_bytes);
    }
    let s = store.cache_stats();
    assert_eq!((s.entries, s.misses), (3, 4));
    // Chunk 0 was evicted, 1..3 are held.
    ds.read_region(0, 0, &chunk(3)).unwrap();
    assert_eq!(store.cache_stats().hits, 1);
    ds.read_region(0, 0, &chunk(0)).unwrap();
    assert_eq!(store.cache_stats().misses, 5);
    // Now 1 (least recently used) is gone, 2 stays.
    ds.read_region(0, 0, &chunk(2)).unwrap();
    assert_eq!(store.cache_stats().hits, 2);
    ds.read_region(0, 0, &chunk(1)).unwrap();
    assert_eq!(store.cache_stats().misses, 6);
    // Whole-volume read through a cache smaller than the volume is still correct.
    assert!(same(&read_all::<u8>(&ds, 0, 0), &vols[0]));
    assert!(store.cache_stats().bytes <= 3 * chunk_bytes);
    store.clear_cache();
    assert_eq!(store.cache_stats(), voltile_store::CacheStats::default());
    // A region of many chunk rows through a cache of three chunks: read in several batches.
    let d = Dims::new(40, 20, 70);
    let (ds, vols) = import_chunked::<u16>(&store, "rows", d, 1, 16);
    assert!(same(&read_all::<u16>(&ds, 0, 0), &vols[0]));
    let region = Region::new([3, 1, 5], [39, 19, 66]);
    let full = voltile_core::Volume::from_vec(d, vols[0].clone()).unwrap();
    assert_eq!(
        ds.read_region(0, 0, &region).unwrap(),
        AnyVolume::from(full.crop(&region).unwrap())
    );
    assert!(store.cache_stats().bytes <= 3 * chunk_bytes);
}

#[test]
fn concurrent_reads_from_threads() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(96, 50, 40);
    let (mut r, vols) = reader::<f32>(d, 1);
    store
        .import(
            "cc",
            &mut r,
            &ImportOptions {
                chunk: 16,
                ..Default::default()
            },
            &NoProgress,
        )
        .unwrap();
    let store = store.with_cache_budget(8 * 16 * 16 * 16 * 4);
    let ds = store.dataset("cc").unwrap();
    let full = voltile_core::Volume::from_vec(d, vols[0].clone()).unwrap();
    std::thread::scope(|s| {
        for k in 0..4u64 {
            let ds = ds.clone();
            let full = &full;
            s.spawn(move || {
                for i in 0..12u64 {
                    let a = (k * 7 + i * 13) % 60;
                    let region = Region::new(
                        [a, i % 30, (k + i) % 20],
                        [a + 30, i % 30 + 17, (k + i) % 20 + 19],
                    );
                    let v = ds.read_region(0, 0, &region).unwrap();
                    assert_eq!(v, AnyVolume::from(full.crop(&region).unwrap()));
                }
            });
        }
    });
}

#[test]
fn derived_dataset_from_region_reader() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(70, 40, 30);
    let (ds, vols) = import_chunked::<i16>(&store, "src", d, 2, 16);
    let region = Region::new([3, 5, 7], [68, 33, 29]);
    let mut rr = ds.region_reader(0, 1..2, region).unwrap();
    assert_eq!(rr.header().dims, region.dims());
    assert_eq!(rr.header().time_steps, 1);
    let info = store
        .import(
            "crop",
            rr.as_mut(),
            &ImportOptions {
                source: Some("crop of src".into()),
                ..Default::default()
            },
            &NoProgress,
        )
        .unwrap();
    assert_eq!(info.source, "crop of src");
    let crop = store.dataset("crop").unwrap();
    let full = voltile_core::Volume::from_vec(d, vols[1].clone()).unwrap();
    assert_eq!(
        crop.read_region(0, 0, &region.dims().full_region())
            .unwrap(),
        AnyVolume::from(full.crop(&region).unwrap())
    );
    // A time-series region reader streams every step in order.
    let mut rr = ds
        .region_reader(1, 0..2, ds.info().levels[1].dims.full_region())
        .unwrap();
    let mut buf = vec![0u8; rr.header().step_bytes() as usize * 2];
    rr.read_slices(&mut buf).unwrap();
    assert!(
        rr.read_slices(&mut vec![0u8; rr.header().slice_bytes()])
            .is_err()
    );
    let l1: Vec<i16> = bytemuck::pod_collect_to_vec(&buf);
    let n = l1.len() / 2;
    assert!(same(&l1[..n], &read_all::<i16>(&ds, 1, 0)));
    assert!(same(&l1[n..], &read_all::<i16>(&ds, 1, 1)));
    assert_eq!(
        store
            .list()
            .unwrap()
            .iter()
            .map(|i| i.name.as_str())
            .collect::<Vec<_>>(),
        vec!["crop", "src"]
    );
}

#[test]
fn ome_metadata_is_written_without_zarrs_attributes() {
    let (_tmp, store) = temp_store();
    let (mut r, _) = reader::<u8>(Dims::new(130, 20, 9), 3);
    store
        .import(
            "meta",
            &mut r,
            &ImportOptions {
                chunk: 8,
                ..Default::default()
            },
            &NoProgress,
        )
        .unwrap();
    let dir = store.root().join("meta.ome.zarr");
    let g: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("zarr.json")).unwrap()).unwrap();
    assert_eq!(g["node_type"], "group");
    let ome = &g["attributes"]["ome"];
    assert_eq!(ome["version"], "0.5");
    let ms = &ome["multiscales"][0];
    assert_eq!(ms["name"], "meta");
    let axes: Vec<&str> = ms["axes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["name"].as_str().unwrap())
        .collect();
    assert_eq!(axes, vec!["t", "z", "y", "x"]);
    assert_eq!(ms["axes"][0]["type"], "time");
    assert_eq!(ms["axes"][0]["unit"], "second");
    let ds = ms["datasets"].as_array().unwrap();
    assert_eq!(ds.len(), 3);
    assert_eq!(ds[2]["path"], "2");
    assert_eq!(
        ds[2]["coordinateTransformations"][0]["scale"],
        serde_json::json!([0.25, 8.0, 4.0, 2.0])
    );
    let v = &g["attributes"]["voltile"];
    assert_eq!(v["voxel_type"], "u8");
    assert_eq!(v["histogram"]["counts"].as_array().unwrap().len(), 256);
    assert!(v["created"].as_str().unwrap().ends_with('Z'));
    for l in 0..3 {
        let a: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(format!("{l}/zarr.json"))).unwrap())
                .unwrap();
        assert_eq!(
            a["dimension_names"],
            serde_json::json!(["t", "z", "y", "x"])
        );
        assert_eq!(a["chunk_grid"]["configuration"]["chunk_shape"][0], 1);
    }
    let all = std::fs::read_to_string(dir.join("zarr.json")).unwrap()
        + &std::fs::read_to_string(dir.join("0/zarr.json")).unwrap();
    assert!(!all.contains("_zarrs"), "{all}");
}

#[test]
fn handles_are_thread_safe_and_bad_sources_are_refused() {
    fn check<T: Send + Sync + Clone + 'static>() {}
    check::<Store>();
    check::<voltile_store::Dataset>();
    let (_tmp, store) = temp_store();
    // A slab of this volume would not fit in memory: refused before anything is written.
    let header = VolumeHeader {
        dims: Dims::new(200_000, 200_000, 64),
        voxel_type: VoxelType::U8,
        spacing: Spacing::default(),
        time_steps: 1,
        time_step_seconds: None,
        source: "huge.raw".into(),
        space: Default::default(),
    };
    let mut r = StepsReader {
        header: header.clone(),
        data: vec![],
        off: 0,
        fail_after: None,
    };
    let e = store
        .import("huge", &mut r, &ImportOptions::default(), &NoProgress)
        .unwrap_err();
    assert!(
        e.to_string().contains("huge.raw") && e.to_string().contains("slab"),
        "{e}"
    );
    let mut r = StepsReader {
        header: VolumeHeader {
            spacing: Spacing {
                x: 0.0,
                y: 1.0,
                z: 1.0,
            },
            dims: Dims::new(4, 4, 4),
            ..header
        },
        data: vec![0; 64],
        off: 0,
        fail_after: None,
    };
    assert!(
        store
            .import(
                "bad-spacing",
                &mut r,
                &ImportOptions::default(),
                &NoProgress
            )
            .is_err()
    );
    let bad = ImportOptions {
        chunk: 0,
        ..Default::default()
    };
    let (mut r, _) = reader::<u8>(Dims::new(4, 4, 4), 1);
    assert!(matches!(
        store.import("c0", &mut r, &bad, &NoProgress),
        Err(StoreError::Options(_))
    ));
    assert!(entries(store.root()).is_empty());
}

#[test]
fn all_zero_chunks_are_not_stored_and_read_as_fill() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(32, 16, 16);
    // The left half (x < 16) is zero: its chunk is never written.
    let v =
        voltile_core::Volume::<i16>::from_fn(
            d,
            |x, y, z| if x < 16 { 0 } else { (x + y + z) as i16 - 20 },
        );
    let a = AnyVolume::from(v);
    let opts = ImportOptions {
        chunk: 16,
        ..Default::default()
    };
    store
        .import(
            "z",
            &mut MemoryReader::new(a.clone(), Spacing::default(), "zeros"),
            &opts,
            &NoProgress,
        )
        .unwrap();
    let dir = store.root().join("z.ome.zarr/0/c/0/0");
    assert!(!dir.join("0").exists(), "an all-zero chunk was written");
    assert!(dir.join("1").exists());
    let ds = store.dataset("z").unwrap();
    assert_eq!(ds.read_region(0, 0, &d.full_region()).unwrap(), a);
    let r = Region::new([3, 2, 1], [20, 9, 15]);
    assert_eq!(ds.read_region(0, 0, &r).unwrap(), a.crop(&r).unwrap());
    let info = store.info("z").unwrap();
    assert_eq!(info.stats.count, d.voxels());
    assert_eq!(info.histogram.total(), d.voxels());
}

#[test]
fn large_region_reads_match_the_source() {
    // ≥ 4 MiB of output: the copy runs on the thread pool.
    let (_tmp, store) = temp_store();
    let d = Dims::new(130, 128, 66);
    let (ds, vols) = import_chunked::<f32>(&store, "big", d, 1, 32);
    assert!(same(&read_all::<f32>(&ds, 0, 0), &vols[0]));
    let region = Region::new([1, 0, 2], [130, 127, 66]);
    let full = voltile_core::Volume::from_vec(d, vols[0].clone()).unwrap();
    assert_eq!(
        ds.read_region(0, 0, &region).unwrap(),
        AnyVolume::from(full.crop(&region).unwrap())
    );
}

/// Imports `vol` under `name` (overwriting) with `source` as its provenance.
fn import_u8(store: &Store, name: &str, vol: &AnyVolume, source: &str) {
    let opts = ImportOptions {
        overwrite: true,
        chunk: 8,
        ..Default::default()
    };
    let mut r = MemoryReader::new(vol.clone(), Spacing::default(), source);
    store.import(name, &mut r, &opts, &NoProgress).unwrap();
}

#[test]
fn a_parked_old_dataset_of_a_dead_process_is_restored_or_removed() {
    // The state an overwrite without RENAME_EXCHANGE leaves when killed between its renames:
    // the old dataset parked as `.old-<name>-<pid>-<n>`, the new one not in place.
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("s");
    let store = Store::open(&root).unwrap();
    let d = Dims::new(12, 10, 9);
    let old = AnyVolume::from(voltile_core::Volume::<u8>::from_fn(d, |x, y, z| {
        (x + 3 * y + 7 * z) as u8
    }));
    let new = AnyVolume::from(voltile_core::Volume::<u8>::from_fn(d, |x, _, _| {
        200 - x as u8
    }));
    import_u8(&store, "v", &old, "old");
    import_u8(&store, "w", &old, "old");
    std::fs::rename(root.join("v.ome.zarr"), root.join(".old-v-4000000-0")).unwrap();
    // A half-written temporary of the same dead process is debris either way.
    std::fs::create_dir_all(root.join(".tmp-v-4000000-1/0")).unwrap();
    // `w`: killed after the new copy was renamed in; the parked old copy must go.
    std::fs::rename(root.join("w.ome.zarr"), root.join(".old-w-4000002-0")).unwrap();
    import_u8(&store, "w", &new, "new");
    // Parked by this (live) process: left alone.
    let mine = format!(".old-x-{}-0", std::process::id());
    std::fs::create_dir_all(root.join(&mine)).unwrap();

    let store = Store::open(&root).unwrap();
    assert_eq!(
        entries(&root),
        vec![
            mine.clone(),
            "v.ome.zarr".to_string(),
            "w.ome.zarr".to_string()
        ]
    );
    let names: Vec<String> = store.list().unwrap().into_iter().map(|i| i.name).collect();
    assert_eq!(names, ["v", "w"]);
    let v = store.dataset("v").unwrap();
    assert_eq!(v.info().source, "old");
    assert_eq!(v.read_region(0, 0, &d.full_region()).unwrap(), old);
    let w = store.dataset("w").unwrap();
    assert_eq!(w.info().source, "new");
    assert_eq!(w.read_region(0, 0, &d.full_region()).unwrap(), new);
    // A second open changes nothing.
    drop(Store::open(&root).unwrap());
    assert_eq!(entries(&root).len(), 3);
}

#[test]
fn overwrite_swaps_in_place_and_leaves_no_hidden_entries() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(9, 11, 13);
    let a = AnyVolume::from(voltile_core::Volume::<u8>::from_fn(d, |x, y, _| {
        (x * y) as u8
    }));
    let b = AnyVolume::from(voltile_core::Volume::<u8>::from_fn(d, |_, _, z| z as u8));
    import_u8(&store, "v", &a, "a");
    let before = store.dataset("v").unwrap();
    for (vol, src) in [(&b, "b"), (&a, "a2"), (&b, "b2")] {
        import_u8(&store, "v", vol, src);
        assert_eq!(entries(store.root()), vec!["v.ome.zarr".to_string()]);
        let ds = store.dataset("v").unwrap();
        assert_eq!(ds.info().source, src);
        assert_eq!(ds.read_region(0, 0, &d.full_region()).unwrap(), *vol);
    }
    drop(before);
}

/// The message the binary prints for an error: it and its sources joined by ": " (what
/// `anyhow`'s `{:#}` writes).
fn printed_chain(e: &dyn std::error::Error) -> String {
    let mut parts = vec![e.to_string()];
    let mut cur = e.source();
    while let Some(s) = cur {
        parts.push(s.to_string());
        cur = s.source();
    }
    parts.join(": ")
}

#[test]
fn printed_error_chains_state_their_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    // An I/O error of the store: its root below a file.
    let file = dir.path().join("file");
    std::fs::write(&file, "x").unwrap();
    let cause = std::fs::create_dir(file.join("s")).unwrap_err().to_string();
    let e = Store::open(&file.join("s")).unwrap_err();
    let chain = printed_chain(&e);
    assert_eq!(chain.matches(&cause).count(), 1, "{chain}");
    assert!(chain.contains("file"), "{chain}");

    // An import failing on a truncated gzip file (a reader's I/O error inside an import error).
    let d = Dims::new(64, 64, 32);
    let (r, _) = reader::<u16>(d, 1);
    let gz = dir.path().join("v.gz");
    let mut w =
        voltile_formats::create_writer(&gz, &r.header, &voltile_formats::WriteOptions::default())
            .unwrap();
    w.write_slices(&r.data).unwrap();
    w.finish().unwrap();
    let bytes = std::fs::read(&gz).unwrap();
    std::fs::write(&gz, &bytes[..bytes.len() / 2]).unwrap();
    let mut rd = voltile_formats::open_reader(&gz, &Default::default()).unwrap();
    let store = Store::open(&dir.path().join("store")).unwrap();
    let e = store
        .import("t", rd.as_mut(), &ImportOptions::default(), &NoProgress)
        .unwrap_err();
    let chain = printed_chain(&e);
    let shown = e.to_string();
    let at = format!("{}: ", gz.display());
    let cause = &shown[shown.find(&at).expect("the message names the file") + at.len()..];
    assert!(!cause.is_empty(), "{shown}");
    assert_eq!(chain.matches(cause).count(), 1, "{chain}");
    assert_eq!(chain.matches(&at).count(), 1, "{chain}");
    assert!(chain.contains("\"t\""), "{chain}");
}

/// The orientation survives an import: kept in the dataset's info, written as NGFF units and
/// per-level translations (the first voxel centre of each level), carried into region reads,
/// and read back from the OME-Zarr by the foreign reader.
#[test]
fn orientation_is_kept_written_as_ngff_and_read_back() {
    let (_dir, store) = temp_store();
    let d = Dims::new(130, 70, 10);
    let space = voltile_core::Space {
        origin: [-100.0, 50.0, 12.5],
        directions: [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        frame: voltile_core::Frame::Lps,
        units: std::array::from_fn(|_| Some("millimeter".to_string())),
    };
    let spacing = Spacing::from_array([0.5, 0.75, 2.0]);
    let vol = voltile_core::AnyVolume::U8(
        voltile_core::Volume::from_vec(d, vec![7u8; d.voxels() as usize]).unwrap(),
    );
    let mut r = MemoryReader::new(vol, spacing, "oriented").with_space(space.clone());
    let info = store
        .import("oriented", &mut r, &ImportOptions::default(), &NoProgress)
        .unwrap();
    assert_eq!(info.space, space);
    let ds = store.dataset("oriented").unwrap();
    assert_eq!(ds.info().space, space);
    assert!(ds.info().levels.len() >= 2);

    let zarr: serde_json::Value = serde_json::from_slice(
        &std::fs::read(store.dataset_path("oriented").unwrap().join("zarr.json")).unwrap(),
    )
    .unwrap();
    let ms = &zarr["attributes"]["ome"]["multiscales"][0];
    for axis in ms["axes"].as_array().unwrap() {
        assert_eq!(axis["unit"], "millimeter", "{axis}");
    }
    for (level, ngff) in ms["datasets"].as_array().unwrap().iter().enumerate() {
        let t = ngff["coordinateTransformations"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["type"] == "translation")
            .unwrap();
        let got: Vec<f64> = serde_json::from_value(t["translation"].clone()).unwrap();
        // Level l's first voxel averages 2^l voxels of level 0 along each halved axis.
        let f = ds.info().levels[level].spacing.to_array();
        let centre: [f64; 3] = std::array::from_fn(|a| (f[a] / spacing.to_array()[a] - 1.0) / 2.0);
        let want = space.to_physical(spacing, centre);
        assert_eq!(got, vec![want[2], want[1], want[0]], "level {level}");
    }

    // A region of level 1 starts at its first voxel's centre.
    let region = voltile_core::Region::new([2, 3, 1], [10, 9, 3]);
    let rr = ds.region_reader(1, 0..1, region).unwrap();
    let f = ds.info().levels[1].spacing.to_array();
    let s0 = spacing.to_array();
    let centre: [f64; 3] = std::array::from_fn(|a| {
        let k = f[a] / s0[a];
        k * region.min[a] as f64 + (k - 1.0) / 2.0
    });
    let want = space.to_physical(spacing, centre);
    for (g, w) in rr.header().space.origin.iter().zip(want) {
        assert!(
            (g - w).abs() < 1e-9,
            "{:?} vs {want:?}",
            rr.header().space.origin
        );
    }
    assert_eq!(rr.header().space.directions, space.directions);

    // The foreign reader takes the translation and the units from the NGFF metadata.
    let foreign = voltile_store::open_foreign(&store.dataset_path("oriented").unwrap()).unwrap();
    assert_eq!(foreign.header().space.origin, space.origin);
    assert_eq!(foreign.header().space.units, space.units);
}

/// A series stores each step's statistics and histogram (over the step's own range), equal to
/// those of the step's voxels computed here; a single volume stores none. Through the table
/// path (u8, i16) and the second-pass path (f32).
#[test]
fn each_time_step_has_its_statistics_and_histogram() {
    let (_tmp, store) = temp_store();
    let d = Dims::new(21, 9, 13);
    for ty in [VoxelType::U8, VoxelType::I16, VoxelType::F32] {
        with_voxel_type!(ty, T => {
            let name = format!("steps-{ty}");
            let (mut r, steps) = reader::<T>(d, 3);
            let opts = ImportOptions {
                chunk: 8,
                ..Default::default()
            };
            store.import(&name, &mut r, &opts, &NoProgress).unwrap();
            let got = store.dataset(&name).unwrap().step_summaries().unwrap().unwrap();
            assert_eq!(got.len(), 3, "{name}");
            for (t, (s, data)) in got.iter().zip(&steps).enumerate() {
                assert_eq!(s.t, t as u64);
                let v: Vec<f64> = data.iter().map(|x| x.to_f64()).collect();
                let (lo, hi) = v.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                assert_eq!(s.stats.count, d.voxels(), "{name} t {t}");
                assert_eq!((s.stats.min, s.stats.max), (lo, hi), "{name} t {t}");
                assert!((s.stats.mean - mean).abs() <= 1e-9 * mean.abs().max(1.0), "{name} t {t}");
                let mut want = voltile_core::Histogram::new(256, lo, hi);
                want.add_slice(data);
                assert_eq!(s.histogram.counts, want.counts, "{name} t {t}");
                assert_eq!((s.histogram.min, s.histogram.max), (lo, hi), "{name} t {t}");
            }
        });
    }
    let (mut r, _) = reader::<u8>(d, 1);
    store
        .import("single", &mut r, &ImportOptions::default(), &NoProgress)
        .unwrap();
    assert!(
        store
            .dataset("single")
            .unwrap()
            .step_summaries()
            .unwrap()
            .is_none()
    );
}
