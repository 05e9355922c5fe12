//! `voltile wall` under real OpenMPI (`mpirun`, ranks oversubscribed on the test machine),
//! built with the `mpi` feature (`cargo test --features voltile/mpi --test wall_mpi`): the
//! master broadcasts the scene, each rank renders its own tiles, and the stitched tiles equal
//! one `voltile render` of the virtual frame bit for bit; every rank logs the revision it
//! presented; a rank count that does not match the wall stops every rank with one error.
#![cfg(feature = "mpi")]
#![allow(clippy::unwrap_used)]

mod wall_common;

use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};
use wall_common::*;

/// `mpirun -np N voltile ARGS`, killed if it is still running after a generous guard time (a
/// hung job fails the test instead of hanging it).
fn mpirun(np: usize, args: &[&str]) -> Output {
    let mut child = Command::new("mpirun")
        .args(["-np", &np.to_string(), env!("CARGO_BIN_EXE_voltile")])
        .args(args)
        .env_remove("VOLTILE_STORE")
        .env_remove("RUST_LOG")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_rmaps_base_oversubscribe", "1")
        // Containers often forbid the cross-memory attach of shared-memory transfers.
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("mpirun (OpenMPI) must be installed: apt-get install openmpi-bin libopenmpi-dev");
    let deadline = Instant::now() + Duration::from_secs(300);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("mpirun -np {np} voltile {} hung", args.join(" "));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn ranks_render_their_tiles_and_the_wall_equals_the_single_render() {
    let d = data();
    // A 2×2 wall with mullions, one rank per tile, perspective.
    let persp = scene(&d, "persp", false);
    let g = (2, 2, 48, 36, 6, 4);
    let wall = wall_file(&d, "2x2", &grid(2, 2, 48, 36, 6, 4, "mono"));
    let frames = d.dir.path().join("mpi-2x2");
    let args = [
        "wall",
        s(&wall),
        "--scene-file",
        s(&persp),
        "--frames",
        s(&frames),
        "--store",
        s(&d.store),
    ];
    let out = mpirun(4, &args);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    let full = render_full(&d, &persp, 2 * 48 + 6, 2 * 36 + 4);
    assert_eq!(assert_grid_stitches(&frames, &full, g), 4);
    // Every rank presented revision 7 (the scene file's), each its own tile.
    for (rank, tile) in ["r0c0", "r0c1", "r1c0", "r1c1"].iter().enumerate() {
        let line =
            format!("wall rank {rank}/4: presented revision 7 as frame 0000 (tiles: {tile})");
        assert!(log.contains(&line), "no {line:?} in\n{log}");
    }

    // A 3×1 wall, orthographic, on two ranks: rank 1 drives two tiles.
    let ortho = scene(&d, "ortho", true);
    let text = format!(
        "{}[mapping]\nr0c0 = 0\nr0c1 = 1\nr0c2 = 1\n",
        grid(3, 1, 30, 64, 5, 0, "mono")
    );
    let wall = wall_file(&d, "3x1", &text);
    let frames = d.dir.path().join("mpi-3x1");
    let args = [
        "wall",
        s(&wall),
        "--scene-file",
        s(&ortho),
        "--frames",
        s(&frames),
        "--store",
        s(&d.store),
    ];
    let out = mpirun(2, &args);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("wall rank 1/2: presented revision 7 as frame 0000 (tiles: r0c1, r0c2)"),
        "{log}"
    );
    let full = render_full(&d, &ortho, 3 * 30 + 2 * 5, 64);
    assert_eq!(
        assert_grid_stitches(&frames, &full, (3, 1, 30, 64, 5, 0)),
        3
    );
}

#[test]
fn a_rank_count_that_does_not_match_the_wall_stops_every_rank() {
    let d = data();
    let scene = scene(&d, "persp", false);
    let wall = wall_file(&d, "2x2", &grid(2, 2, 16, 16, 0, 0, "mono"));
    let frames = d.dir.path().join("never");
    let out = mpirun(
        3,
        &[
            "wall",
            s(&wall),
            "--scene-file",
            s(&scene),
            "--frames",
            s(&frames),
            "--store",
            s(&d.store),
        ],
    );
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{log}");
    assert!(!log.contains("panicked"), "{log}");
    let expected = "2x2.toml: the wall is driven by 4 ranks (its `ranks`, or its mapping's highest rank + 1), but this job has 3";
    assert_eq!(
        log.matches(expected).count(),
        3,
        "one error per rank expected in\n{log}"
    );
    assert!(!frames.exists(), "a refused wall presented frames");
}
