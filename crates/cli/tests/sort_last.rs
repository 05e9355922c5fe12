//! `voltile render --distributed` without `mpirun` (and in a build without MPI): a job of one
//! rank, one brick, composited by the same code as under MPI. Its image equals
//! `voltile render --no-early-termination` (the MPI test, `wall_mpi.rs`, does 2, 4 and 8
//! ranks), and what a sort-last render cannot draw is refused with a message.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

fn voltile(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_voltile"))
        .args(args)
        .env_remove("VOLTILE_STORE")
        .env_remove("RUST_LOG")
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = voltile(args);
    let log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "voltile {}:\n{log}", args.join(" "));
    log
}

fn rgba(path: &Path) -> Vec<u8> {
    let bytes = std::fs::read(path).unwrap();
    let mut r = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    buf
}

#[test]
fn one_rank_sort_last_equals_the_single_process_render() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let (raw, store) = (p("b.raw"), p("store"));
    ok(&["generate", "blobs", "--dims", "40x36x30", "-o", &raw]);
    ok(&[
        "import", &raw, "--dims", "40x36x30", "--dtype", "u8", "--name", "b", "--store", &store,
        "--chunk", "16",
    ]);
    let common = [
        "render",
        "b",
        "--store",
        &store,
        "--size",
        "96x72",
        "--camera",
        "az=140,el=-20,dist=1.6",
        "--shade",
    ];
    let (single, dist) = (p("single.png"), p("dist.png"));
    ok(&[&common[..], &["--no-early-termination", "-o", &single]].concat());
    let log = ok(&[&common[..], &["--distributed", "-o", &dist]].concat());
    assert!(log.contains("sort-last over 1 rank(s), level 0"), "{log}");
    assert!(log.contains("sort-last frame 0000: 1 ranks"), "{log}");
    let (a, b) = (rgba(Path::new(&single)), rgba(Path::new(&dist)));
    assert_eq!(a.len(), 96 * 72 * 4);
    let diff = a.iter().zip(&b).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
    assert!(diff <= 1, "differs by {diff}");
    assert!(
        a.chunks(4)
            .filter(|p| p[..3].iter().any(|&c| c > 40))
            .count()
            > 300
    );

    for (extra, want) in [
        (&["--mode", "mip"][..], "composite mode only"),
        (&["--overlays"][..], "--distributed draws no overlays"),
    ] {
        let out = voltile(&[&common[..], extra, &["--distributed", "-o", &p("no.png")]].concat());
        let log = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && log.contains(want), "{want}: {log}");
        assert!(!log.contains("panicked"), "{log}");
    }
}
