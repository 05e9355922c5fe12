//! Fuzzes the DICOM series reader through `open_reader` on a folder: the input is split at
//! every [`SEPARATOR`] into up to eight files `s0.dcm`, `s1.dcm`, … (a series of slices, so that
//! grouping, sorting along the normal, spacing and the pixel decoders all see fuzzed values).
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, put, report, scratch_dir};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

/// Between two files of one input (the seed generator joins its slices with it).
const SEPARATOR: &[u8] = voltile_fuzz::DICOM_SEPARATOR;

fuzz_target!(|data: &[u8]| {
    let dir = scratch_dir();
    let series = dir.join("series");
    let mut rest = data;
    for i in 0..8 {
        let cut = rest
            .windows(SEPARATOR.len())
            .position(|w| w == SEPARATOR)
            .unwrap_or(rest.len());
        put(&series, &format!("s{i}.dcm"), &rest[..cut]);
        if cut == rest.len() {
            break;
        }
        rest = &rest[cut + SEPARATOR.len()..];
    }
    let opened = open_reader(&series, &OpenOptions::default());
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
