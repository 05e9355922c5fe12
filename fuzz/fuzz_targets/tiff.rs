//! Fuzzes the TIFF reader through `open_reader`: the input is `v.tif`.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, report, write_input};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let path = write_input(&[("v.tif", data)]).join("v.tif");
    let opened = open_reader(&path, &OpenOptions::default());
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
