//! Fuzzes the NIfTI-1 reader through `open_reader`. First byte even: the rest is `v.nii` (plain
//! or gzip, found by magic). Odd: a `.hdr`/`.img` pair, the first 348 bytes of the rest being
//! `v.hdr` and what follows `v.img`.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, report, write_input};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let path = if mode & 1 == 0 {
        write_input(&[("v.nii", rest)]).join("v.nii")
    } else {
        let (h, img) = rest.split_at(rest.len().min(348));
        write_input(&[("v.img", img), ("v.hdr", h)]).join("v.hdr")
    };
    let opened = open_reader(&path, &OpenOptions::default());
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
