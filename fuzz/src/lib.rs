//! Shared harness code for the fuzz targets in `fuzz_targets/`: a scratch directory per process
//! where each input is written as a real file, a reader drain that reads every slice under the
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
use std::path::{Path, PathBuf};
use voltile_core::{Dims, Endian, VoxelType};
use voltile_formats::{OpenOptions, VolumeReader};

/// Largest slice the harness asks a reader for.
pub const MAX_SLICE_BYTES: usize = 16 << 20;
/// Most bytes the harness reads from one input (the declared size may be larger: then only the
/// first slices are read).
pub const MAX_TOTAL_BYTES: u64 = 64 << 20;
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

/// A scratch directory for this process (under `/dev/shm` when it exists, so that writing each
/// input costs no disk I/O), emptied of what a previous input left.
pub fn scratch_dir() -> PathBuf {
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

/// Writes `bytes` to `dir/name` (creating parent folders) and returns the path.
pub fn put(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    if let Some(parent) = p.parent() {
        let _ = std::fs::create_dir_all(parent);
    }
    let _ = std::fs::write(&p, bytes);
    p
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
    let budget = MAX_TOTAL_BYTES / sb as u64;
    let mut buf = vec![0u8; sb];
    let mut read = 0u64;
    for _ in 0..slices.min(budget.max(1)) {
        if r.read_slices(&mut buf).is_err() {
            return read;
        }
        read += sb as u64;
    }
    // Past the end must be an error, not a panic.
    if slices <= budget {
        let _ = r.read_slices(&mut buf);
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
