//! Fuzzes a zipped DICOM series through `open_reader`: the input is written as `series.zip`,
//! which the reader extracts (bounded: names that leave the folder, entries inflating past
//! their declared size, encrypted entries and oversized archives are refused) into a temporary
//! folder and reads as a series folder. The temporary folders go under
//! `$TMPDIR/voltile-fuzz-<pid>` (TMPDIR is set there once), which `scripts/fuzz.sh` removes
//! after the run.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::sync::Once;
use voltile_formats::{OpenOptions, open_reader};
use voltile_fuzz::{LimitAlloc, drain, report, write_input};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

static TMPDIR: Once = Once::new();

fuzz_target!(|data: &[u8]| {
    let archive = write_input(&[("series.zip", data)]).join("series.zip");
    TMPDIR.call_once(|| {
        // Beside the scratch directory, not in it (the smoke run checks that it holds only
        // the input's files); `scripts/fuzz.sh` removes it after the run.
        let tmp = std::env::temp_dir().join(format!("voltile-fuzz-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&tmp);
        // SAFETY: set once, before any reader runs, while libFuzzer's one thread is the only
        // one of this process that reads the environment.
        unsafe { std::env::set_var("TMPDIR", &tmp) };
    });
    let opened = open_reader(&archive, &OpenOptions::default());
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
