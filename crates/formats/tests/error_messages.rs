//! Error messages say each thing once. The binary prints an error with its chain of sources
//! (`{:#}` of anyhow, `error: a: b: c`); an error whose message already holds its source's text
//! printed it twice ("incomplete deflate stream: … incomplete deflate stream").

#![allow(clippy::unwrap_used)]

use std::error::Error;
use std::io::{Read, Write};
use voltile_core::{Dims, VoxelType};
use voltile_formats::{OpenOptions, open_reader};

/// The message and every source, joined as anyhow's `{:#}` does.
fn chain(e: &dyn Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        s += ": ";
        s += &c.to_string();
        cur = c.source();
    }
    s
}

#[test]
fn io_error_text_is_not_repeated_in_the_chain() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("missing.raw");
    let io_text = std::fs::File::open(&p).unwrap_err().to_string();
    let o = OpenOptions {
        dims: Some(Dims::new(2, 2, 2)),
        voxel_type: Some(VoxelType::U8),
        ..Default::default()
    };
    let e = open_reader(&p, &o).err().unwrap();
    let c = chain(&e);
    assert!(c.contains("missing.raw"), "{c}");
    assert_eq!(c.matches(&io_text).count(), 1, "{c}");
}

#[test]
fn truncated_nifti_gzip_names_the_deflate_error_once() {
    let dir = tempfile::tempdir().unwrap();
    // A NIfTI-1 u8 volume 64×64×4, vox_offset 352, noisy data so that it compresses poorly.
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    for (i, d) in [3i16, 64, 64, 4].iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&2i16.to_le_bytes());
    h[72..74].copy_from_slice(&8i16.to_le_bytes());
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[344..348].copy_from_slice(b"n+1\0");
    let mut x = 0x2545_f491u32;
    h.extend((0..64 * 64 * 4).map(|_| {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        x as u8
    }));
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(&h).unwrap();
    let mut gz = enc.finish().unwrap();
    gz.truncate(gz.len() * 3 / 5);
    // The independent truth: what the decoder itself says about these bytes.
    let mut sink = Vec::new();
    let deflate_text = flate2::read::MultiGzDecoder::new(&gz[..])
        .read_to_end(&mut sink)
        .unwrap_err()
        .to_string();

    let p = dir.path().join("cut.nii.gz");
    std::fs::write(&p, &gz).unwrap();
    let mut r = open_reader(&p, &OpenOptions::default()).unwrap();
    let mut buf = vec![0u8; 64 * 64 * 4];
    let e = r.read_slices(&mut buf).unwrap_err();
    let c = chain(&e);
    assert!(c.contains("cut.nii.gz"), "{c}");
    assert_eq!(c.matches(&deflate_text).count(), 1, "{c}");
}
