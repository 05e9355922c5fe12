//! Foreign Zarr metadata declaring more data than fits in 64 bits is refused with a message
//! naming the array, found by the `zarr_meta` fuzz target: the leading axes' product overflowed
//! (a panic with overflow checks, a wrong time-step count without), and a shape whose voxels
//! did not fit u64 opened.

#![allow(clippy::unwrap_used)]

fn zarray(dir: &std::path::Path, shape: &str) -> String {
    let chunks = vec!["1"; shape.split(',').count()].join(",");
    let meta = format!(
        r#"{{"zarr_format":2,"shape":{shape},"chunks":[{chunks}],"dtype":"|u1","compressor":null,"fill_value":0,"order":"C","filters":null}}"#
    );
    std::fs::write(dir.join(".zarray"), meta).unwrap();
    match voltile_store::open_foreign(dir) {
        Ok(r) => format!("opened {}", r.header().dims),
        Err(e) => e.to_string(),
    }
}

#[test]
fn foreign_zarr_shape_beyond_64_bits_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let e = zarray(dir.path(), "[4294967296,4294967296,1,1,1]");
    assert!(
        e.contains(".zarray") || e.contains(&dir.path().display().to_string()),
        "{e}"
    );
    assert!(e.contains("64 bits"), "{e}");
    let e = zarray(dir.path(), "[4294967296,4294967296,8]");
    assert!(e.contains("64 bits"), "{e}");
    // The largest shapes that fit still open (nothing is allocated for them).
    assert_eq!(
        zarray(dir.path(), "[1048576,1048576,1048576]"),
        "opened 1048576×1048576×1048576"
    );
}
