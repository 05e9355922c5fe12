//! Fuzzes the PackBits RLE reader through `open_reader`: the first 6 bytes choose the layout (see
//! `voltile_fuzz::headerless_opts`), the rest is the file.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{FileFormat, OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, headerless_opts, report, write_input};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let Some((opts, file)) = headerless_opts(data) else {
        return;
    };
    let path = write_input(&[("v.rle", file)]).join("v.rle");
    let opts = OpenOptions {
        format: Some(FileFormat::Rle),
        ..opts
    };
    let opened = open_reader(&path, &opts);
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
