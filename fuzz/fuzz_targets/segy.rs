//! Fuzzes the SEG-Y reader through `open_reader`: the input is `v.sgy`.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, put, scratch_dir};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let dir = scratch_dir();
    let path = put(&dir, "v.sgy", data);
    if let Ok(mut r) = open_reader(&path, &OpenOptions::default()) {
        drain(r.as_mut());
    }
});
