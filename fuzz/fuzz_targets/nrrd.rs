//! Fuzzes the NRRD reader through `open_reader`: the input is `v.nrrd`; the bytes after its
//! first blank line are also written as `v.raw`, so that a detached header naming `v.raw` finds
//! data.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, report, write_input};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let body = data
        .windows(2)
        .position(|w| w == b"\n\n")
        .map_or(data, |i| &data[i + 2..]);
    let path = write_input(&[("v.nrrd", data), ("v.raw", body)]).join("v.nrrd");
    let opened = open_reader(&path, &OpenOptions::default());
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
