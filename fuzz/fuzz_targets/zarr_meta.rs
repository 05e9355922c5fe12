//! Fuzzes the foreign Zarr reader (`voltile_store::open_foreign`): its parsing of `zarr.json`,
//! `.zarray` and the OME multiscales attributes, then a read of every slice. The first byte
//! chooses which metadata file the input is (the others are fixed valid files); input bytes
//! after the first NUL are written as the chunk at the origin (`c/0/0/0` and `0.0.0`, at the
//! root and in `0/`).
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_fuzz::{LimitAlloc, drain, report, write_input};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

/// A valid Zarr v3 uint8 array of 4×3×2 in one chunk.
const V3_ARRAY: &str = r#"{"zarr_format":3,"node_type":"array","shape":[4,3,2],"data_type":"uint8","chunk_grid":{"name":"regular","configuration":{"chunk_shape":[4,3,2]}},"chunk_key_encoding":{"name":"default","configuration":{"separator":"/"}},"fill_value":0,"codecs":[{"name":"bytes"}]}"#;
/// A valid OME-Zarr 0.5 group whose level 0 is the array `0`.
const V3_GROUP: &str = r#"{"zarr_format":3,"node_type":"group","attributes":{"ome":{"version":"0.5","multiscales":[{"axes":[{"name":"z","type":"space"},{"name":"y","type":"space"},{"name":"x","type":"space"}],"datasets":[{"path":"0","coordinateTransformations":[{"type":"scale","scale":[2.0,1.0,1.0]}]}]}]}}}"#;
/// A valid Zarr v2 uint16 array of 4×3×2 in one chunk.
const V2_ARRAY: &str = r#"{"zarr_format":2,"shape":[4,3,2],"chunks":[4,3,2],"dtype":"<u2","compressor":null,"fill_value":0,"order":"C","filters":null}"#;
/// A valid OME-Zarr 0.4 `.zattrs` whose level 0 is the array `0`.
const V2_ATTRS: &str = r#"{"multiscales":[{"version":"0.4","axes":[{"name":"z","type":"space"},{"name":"y","type":"space"},{"name":"x","type":"space"}],"datasets":[{"path":"0","coordinateTransformations":[{"type":"scale","scale":[2.0,1.0,1.0]}]}]}]}"#;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let (meta, chunk) = match rest.iter().position(|&b| b == 0) {
        Some(i) => (&rest[..i], Some(&rest[i + 1..])),
        None => (rest, None),
    };
    let mut files: Vec<(&str, &[u8])> = match mode % 5 {
        // An array, or a group whose level 0 is the fixed array `0`.
        0 => vec![
            ("img/zarr.json", meta),
            ("img/0/zarr.json", V3_ARRAY.as_bytes()),
        ],
        1 => vec![
            ("img/zarr.json", V3_GROUP.as_bytes()),
            ("img/0/zarr.json", meta),
        ],
        2 => vec![("img/.zarray", meta)],
        3 => vec![
            ("img/.zgroup", br#"{"zarr_format":2}"#),
            ("img/.zattrs", meta),
            ("img/0/.zarray", V2_ARRAY.as_bytes()),
        ],
        _ => vec![
            ("img/.zgroup", br#"{"zarr_format":2}"#),
            ("img/.zattrs", V2_ATTRS.as_bytes()),
            ("img/0/.zarray", meta),
        ],
    };
    if let Some(c) = chunk {
        for key in ["img/c/0/0/0", "img/0.0.0", "img/0/c/0/0/0", "img/0/0.0.0"] {
            files.push((key, c));
        }
    }
    let img = write_input(&files).join("img");
    let opened = voltile_store::open_foreign(&img);
    report(&opened);
    if let Ok(mut r) = opened {
        drain(r.as_mut());
    }
});
