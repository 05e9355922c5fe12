//! Shared harness code for the fuzz targets in `fuzz_targets/`: a scratch directory per process
//! where each input is written as real files ([`write_input`]), a reader drain that reads every slice under the
//! declared-size limit, a decoder of the option bytes that headerless formats need, and a
//! global allocator that aborts on any single allocation above [`MAX_ALLOC_BYTES`].
//!
//! The limit model: a [`VolumeReader`] hands out whole z-slices into the caller's buffer, so the
//! caller (the importer, here the harness) bounds that buffer. The harness refuses to read a
//! volume whose slice exceeds [`MAX_SLICE_BYTES`] or whose declared total exceeds
//! [`MAX_TOTAL_BYTES`] (it reads only the first slices then), exactly as an importer with a
//! memory budget would. Everything a reader allocates by itself must stay bounded whatever the
//! header declares; [`LimitAlloc`] turns any allocation above [`MAX_ALLOC_BYTES`] into a crash
//! that libFuzzer records, with or without a sanitizer.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::RefCell;
use std::collections::{BTreeSet, HashMap};
use std::fs::File;
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use voltile_core::{Dims, Endian, VoxelType};
use voltile_formats::{OpenOptions, VolumeReader};

/// Largest slice the harness asks a reader for.
pub const MAX_SLICE_BYTES: usize = 16 << 20;
/// Most bytes the harness reads from one input (the declared size may be larger: then only the
/// first slices are read).
pub const MAX_TOTAL_BYTES: u64 = 64 << 20;
/// Most slice reads the harness makes for one input. A declared size of billions of tiny
/// slices (a Zarr array of 3 555 555 555 × 6 × 4 `i2` in 2 × 2 × 1 chunks, found by `zarr_meta`)
/// made 1.4 M reads within the byte budget: 26 s, a libFuzzer timeout that measured only the
/// number of calls (each of them bounded: about 18 µs here).
pub const MAX_SLICE_READS: u64 = 256;
/// Between the files of one input of the `dicom` target (a series of slices).
pub const DICOM_SEPARATOR: &[u8] = b"--voltile-next-file--";

/// Largest single allocation any code under test may make.
pub const MAX_ALLOC_BYTES: usize = 256 << 20;

/// The system allocator, refusing (by aborting the process, which libFuzzer reports as a crash
/// and saves the input) any single allocation above [`MAX_ALLOC_BYTES`].
pub struct LimitAlloc;

fn too_big(size: usize) -> ! {
    // `eprintln!` of an integer formats on the stack: no allocation inside the allocator.
    eprintln!(
        "voltile-fuzz: an allocation of {size} bytes exceeds the {MAX_ALLOC_BYTES}-byte limit"
    );
    std::process::abort();
}

// SAFETY: every method forwards to `System` with the caller's own arguments, after a size check
// that only reads `layout.size()`; the contract of `GlobalAlloc` is therefore `System`'s.
unsafe impl GlobalAlloc for LimitAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOC_BYTES {
            too_big(layout.size());
        }
        // SAFETY: forwarded unchanged; the caller upholds `alloc`'s contract.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOC_BYTES {
            too_big(layout.size());
        }
        // SAFETY: forwarded unchanged; the caller upholds `alloc_zeroed`'s contract.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` through this allocator with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > MAX_ALLOC_BYTES {
            too_big(new_size);
        }
        // SAFETY: forwarded unchanged; `ptr` came from `System` with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// This process's scratch directory (under `/dev/shm` when it exists, so that writing each
/// input costs no disk I/O): `voltile-fuzz-<pid>`, made once, emptied of anything a previous
/// process with the same id left.
fn scratch_root() -> PathBuf {
    let base = if Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("voltile-fuzz-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::create_dir_all(&dir);
    dir
}

/// What the scratch directory holds between inputs: the files of the last input (each kept
/// open for writing) and the folders made for them.
struct Scratch {
    root: PathBuf,
    /// Relative name → the open file, for every file of the last input.
    files: HashMap<String, File>,
    /// Folders (relative, never the root) that exist now, made for some file.
    dirs: BTreeSet<String>,
}

static SCRATCH: Mutex<Option<Scratch>> = Mutex::new(None);

/// The folders above a relative name, outermost first (`a/b/c` → `a`, `a/b`).
fn ancestors(name: &str) -> impl Iterator<Item = &str> {
    name.match_indices('/').map(|(i, _)| &name[..i])
}

/// Makes the scratch directory hold exactly `files` (relative names, `/` between folders, each
/// with its bytes) and nothing else, then returns the directory: every input is read from real
/// files, as if written into a fresh, empty folder.
///
/// Cheaper than emptying and refilling the folder for every input (the cost that bounded the
/// file-reader targets at a few thousand executions per second): a file the previous input also
/// had is rewritten in place through a handle kept open (`pwrite` and `ftruncate`: no path walk,
/// no inode made or freed), only the files and folders this input lacks are removed, and only the
/// missing folders are made. A later name must not be a folder of an earlier one.
pub fn write_input(files: &[(&str, &[u8])]) -> PathBuf {
    let mut guard = SCRATCH.lock().unwrap_or_else(|e| e.into_inner());
    let s = guard.get_or_insert_with(|| Scratch {
        root: scratch_root(),
        files: HashMap::new(),
        dirs: BTreeSet::new(),
    });
    // What the last input had and this one lacks: its files, then its folders, innermost first.
    let root = &s.root;
    s.files.retain(|name, _| {
        let keep = files.iter().any(|(n, _)| n == name);
        if !keep {
            let _ = std::fs::remove_file(root.join(name));
        }
        keep
    });
    let needed: BTreeSet<&str> = files.iter().flat_map(|(n, _)| ancestors(n)).collect();
    let stale: Vec<String> = s
        .dirs
        .iter()
        .filter(|d| !needed.contains(d.as_str()))
        .cloned()
        .collect();
    for d in stale.iter().rev() {
        let _ = std::fs::remove_dir(s.root.join(d));
        s.dirs.remove(d);
    }
    for &(name, bytes) in files {
        if let Some(f) = s.files.get(name) {
            if f.write_all_at(bytes, 0).is_ok() && f.set_len(bytes.len() as u64).is_ok() {
                continue;
            }
            s.files.remove(name);
        }
        for d in ancestors(name) {
            if !s.dirs.contains(d) {
                let _ = std::fs::create_dir(s.root.join(d));
                s.dirs.insert(d.to_string());
            }
        }
        let p = s.root.join(name);
        if let Ok(mut f) = File::create(&p)
            && f.write_all(bytes).is_ok()
        {
            s.files.insert(name.to_string(), f);
        }
    }
    static CHECK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    if *CHECK.get_or_init(|| std::env::var_os("VOLTILE_FUZZ_CHECK_SCRATCH").is_some()) {
        check_scratch(&s.root, files);
    }
    s.root.clone()
}

/// Panics unless `root` holds exactly `files` (with their bytes) and the folders above them:
/// with `VOLTILE_FUZZ_CHECK_SCRATCH` set (the smoke run sets it), after every [`write_input`].
fn check_scratch(root: &Path, files: &[(&str, &[u8])]) {
    fn walk(root: &Path, rel: &str, found: &mut BTreeSet<String>) {
        let Ok(entries) = std::fs::read_dir(root.join(rel)) else {
            return;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let r = if rel.is_empty() {
                name
            } else {
                format!("{rel}/{name}")
            };
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(root, &r, found);
                found.insert(format!("{r}/"));
            } else {
                found.insert(r);
            }
        }
    }
    let mut found = BTreeSet::new();
    walk(root, "", &mut found);
    let mut want: BTreeSet<String> = files.iter().map(|(n, _)| n.to_string()).collect();
    want.extend(
        files
            .iter()
            .flat_map(|(n, _)| ancestors(n))
            .map(|d| format!("{d}/")),
    );
    assert_eq!(
        found, want,
        "the scratch directory does not hold exactly this input's files"
    );
    for (n, bytes) in files {
        let on_disk = std::fs::read(root.join(n)).unwrap_or_default();
        assert!(on_disk == *bytes, "{n} does not hold this input's bytes");
    }
}

/// With `VOLTILE_FUZZ_VERBOSE` set, prints what each input opened as (or why not): run a
/// target binary on a few files to see that seeds are accepted.
pub fn report<E: std::fmt::Display>(opened: &Result<Box<dyn VolumeReader>, E>) {
    static VERBOSE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    if !*VERBOSE.get_or_init(|| std::env::var_os("VOLTILE_FUZZ_VERBOSE").is_some()) {
        return;
    }
    match opened {
        Ok(r) => {
            let h = r.header();
            eprintln!(
                "opened: {} {} × {} steps ({})",
                h.dims, h.voxel_type, h.time_steps, h.source
            );
        }
        Err(e) => eprintln!("refused: {e}"),
    }
}

/// Reads every slice of `r` (one slice per call, then the rest in one call when it fits) under
/// the limits above; stops at the first error. Returns the bytes read.
pub fn drain(r: &mut dyn VolumeReader) -> u64 {
    let h = r.header().clone();
    let sb = h.slice_bytes();
    if sb == 0 || sb > MAX_SLICE_BYTES {
        return 0;
    }
    let slices = h.dims.z.saturating_mul(h.time_steps);
    let budget = (MAX_TOTAL_BYTES / sb as u64).min(MAX_SLICE_READS);
    // One buffer for the whole process, grown to the largest slice seen (at most
    // MAX_SLICE_BYTES): zero-filling a fresh slice buffer per input cost more than many reads.
    thread_local!(static BUF: RefCell<Vec<u8>> = const { RefCell::new(Vec::new()) });
    BUF.with_borrow_mut(|buf| {
        if buf.len() < sb {
            buf.resize(sb, 0);
        }
        drain_into(r, &mut buf[..sb], slices, budget)
    })
}

fn drain_into(r: &mut dyn VolumeReader, buf: &mut [u8], slices: u64, budget: u64) -> u64 {
    let sb = buf.len();
    let mut read = 0u64;
    for _ in 0..slices.min(budget.max(1)) {
        if r.read_slices(buf).is_err() {
            return read;
        }
        read += sb as u64;
    }
    // Past the end must be an error, not a panic.
    if slices <= budget {
        let _ = r.read_slices(buf);
    }
    read
}

/// Layout options for a headerless format, decoded from the first 6 bytes of an input
/// (dims 1..=16 each, any voxel type and byte order, up to 7 header bytes); returns them and
/// the rest of the input (the file).
pub fn headerless_opts(data: &[u8]) -> Option<(OpenOptions, &[u8])> {
    let (head, rest) = data.split_first_chunk::<6>()?;
    let d = |b: u8| (b % 16) as u64 + 1;
    let opts = OpenOptions {
        dims: Some(Dims::new(d(head[0]), d(head[1]), d(head[2]))),
        voxel_type: Some(VoxelType::ALL[head[3] as usize % VoxelType::ALL.len()]),
        endian: Some(if head[4] & 1 == 0 {
            Endian::Little
        } else {
            Endian::Big
        }),
        header_bytes: (head[5] % 8) as u64,
        ..Default::default()
    };
    Some((opts, rest))
}
