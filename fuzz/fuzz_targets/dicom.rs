//! Fuzzes the DICOM series reader through `open_reader` on a folder: the input is split at
//! every [`SEPARATOR`] into up to eight files `s0.dcm`, `s1.dcm`, … (a series of slices, so that
//! grouping, sorting along the normal, spacing and the pixel decoders all see fuzzed values).
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, report, write_input};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

/// Between two files of one input (the seed generator joins its slices with it).
const SEPARATOR: &[u8] = voltile_fuzz::DICOM_SEPARATOR;
/// The files of the series, in input order.
const NAMES: [&str; 8] = [
    "series/s0.dcm",
    "series/s1.dcm",
    "series/s2.dcm",
    "series/s3.dcm",
    "series/s4.dcm",
    "series/s5.dcm",
    "series/s6.dcm",
    "series/s7.dcm",
];

fuzz_target!(|data: &[u8]| {
    let mut files: Vec<(&str, &[u8])> = Vec::with_capacity(NAMES.len());
    let mut rest = data;
    for name in NAMES {
        let cut = rest
            .windows(SEPARATOR.len())
            .position(|w| w == SEPARATOR)
            .unwrap_or(rest.len());
        files.push((name, &rest[..cut]));
        if cut == rest.len() {
            break;
        }
        rest = &rest[cut + SEPARATOR.len()..];
    }
    let series = write_input(&files).join("series");
    let opened = open_reader(&series, &OpenOptions::default());
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
