//! Fuzzes the TIFF reader through `open_reader`: the input is `v.tif`.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, put, report, scratch_dir};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let dir = scratch_dir();
    let path = put(&dir, "v.tif", data);
    let opened = open_reader(&path, &OpenOptions::default());
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
