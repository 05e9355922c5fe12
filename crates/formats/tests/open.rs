//! The dispatchers: format detection, time sequences, glob expansion and natural order.

#![allow(clippy::unwrap_used)]

use std::cmp::Ordering;
use std::path::Path;
use voltile_core::{Dims, Spacing, VoxelType};
use voltile_formats::open::{detect_format, expand_inputs, natural_cmp};
use voltile_formats::{
    FileFormat, OpenOptions, VolumeHeader, WriteOptions, create_writer, open_reader, open_sequence,
};

fn header(dims: Dims, vt: VoxelType, spacing: Spacing, steps: u64) -> VolumeHeader {
    VolumeHeader {
        dims,
        voxel_type: vt,
        spacing,
        time_steps: steps,
        time_step_seconds: None,
        source: "t".into(),
        space: Default::default(),
    }
}

fn write(path: &Path, h: &VolumeHeader, data: &[u8]) {
    let mut w = create_writer(path, h, &WriteOptions::default()).unwrap();
    w.write_slices(data).unwrap();
    w.finish().unwrap();
}

#[test]
fn natural_order() {
    assert_eq!(natural_cmp("step_2", "step_10"), Ordering::Less);
    assert_eq!(natural_cmp("step_10", "step_2"), Ordering::Greater);
    assert_eq!(natural_cmp("a", "a"), Ordering::Equal);
    assert_eq!(natural_cmp("a9b", "a10a"), Ordering::Less);
    assert_eq!(natural_cmp("x", "x1"), Ordering::Less);
    assert_eq!(natural_cmp("img007.tif", "img8.tif"), Ordering::Less);
    // Leading zeros: equal value, a total order still (plain string order decides).
    assert_ne!(natural_cmp("a01", "a1"), Ordering::Equal);
    assert_eq!(natural_cmp("a01", "a1"), natural_cmp("a1", "a01").reverse());
    // Huge numbers do not overflow.
    assert_eq!(
        natural_cmp("t99999999999999999999999", "t100000000000000000000000"),
        Ordering::Less
    );
    let mut v = vec![
        "s10.raw", "s1.raw", "s2.raw", "s100.raw", "s20.raw", "s02.raw", "é3", "é20",
    ];
    v.sort_by(|a, b| natural_cmp(a, b));
    assert_eq!(
        v,
        [
            "s1.raw", "s02.raw", "s2.raw", "s10.raw", "s20.raw", "s100.raw", "é3", "é20"
        ]
    );
}

#[test]
fn glob_expansion_sorts_naturally() {
    let dir = tempfile::tempdir().unwrap();
    for i in [1, 2, 10, 11, 3] {
        std::fs::write(dir.path().join(format!("step_{i}.raw")), b"").unwrap();
    }
    std::fs::write(dir.path().join("other.txt"), b"").unwrap();
    let pat = dir.path().join("step_*.raw").to_string_lossy().to_string();
    let got = expand_inputs(std::slice::from_ref(&pat)).unwrap();
    let names: Vec<String> = got
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().to_string())
        .collect();
    assert_eq!(
        names,
        [
            "step_1.raw",
            "step_2.raw",
            "step_3.raw",
            "step_10.raw",
            "step_11.raw"
        ]
    );
    // Literal paths pass through; duplicates are removed.
    let lit = dir.path().join("step_2.raw").to_string_lossy().to_string();
    assert_eq!(expand_inputs(&[lit.clone(), pat.clone()]).unwrap().len(), 5);
    // A pattern matching nothing is an error naming it.
    let none = dir
        .path()
        .join("nothing_*.raw")
        .to_string_lossy()
        .to_string();
    let e = expand_inputs(&[none]).unwrap_err().to_string();
    assert!(e.contains("nothing_*.raw"), "{e}");
}

#[test]
fn sequence_of_files() {
    let dir = tempfile::tempdir().unwrap();
    let dims = Dims::new(3, 2, 2);
    let h = header(dims, VoxelType::U16, Spacing::default(), 1);
    let mut all = Vec::new();
    let mut paths = Vec::new();
    for t in 0..4u16 {
        let vals: Vec<u16> = (0..12).map(|i| t * 100 + i).collect();
        let bytes: Vec<u8> = bytemuck::cast_slice(&vals).to_vec();
        // Mix formats: a sequence only needs matching dims / type / spacing.
        let ext = ["raw", "gz", "rle", "nrrd"][t as usize];
        let p = dir.path().join(format!("step_{t}.{ext}"));
        write(&p, &h, &bytes);
        all.extend_from_slice(&bytes);
        paths.push(p);
    }
    let opts = OpenOptions {
        time_step_seconds: Some(2.0),
        ..Default::default()
    };
    let mut r = open_sequence(&paths, &opts).unwrap();
    assert_eq!(r.header().time_steps, 4);
    assert_eq!(r.header().dims, dims);
    assert_eq!(r.header().time_step_seconds, Some(2.0));
    // Read 3 slices at a time: reads straddle file boundaries.
    let sb = r.header().slice_bytes();
    let mut out = vec![0u8; all.len()];
    for c in out.chunks_mut(3 * sb) {
        r.read_slices(c).unwrap();
    }
    assert_eq!(out, all);
    assert!(r.read_slices(&mut vec![0u8; sb]).is_err());

    // A file with different dims is named in the error.
    let odd = dir.path().join("odd.raw");
    write(
        &odd,
        &header(Dims::new(3, 2, 3), VoxelType::U16, Spacing::default(), 1),
        &[0u8; 36],
    );
    let mut bad = paths.clone();
    bad.insert(2, odd);
    let e = open_sequence(&bad, &opts).err().unwrap().to_string();
    assert!(e.contains("odd.raw") && e.contains("dims 3×2×3"), "{e}");
    // Different type, different spacing.
    let t8 = dir.path().join("u8.raw");
    write(
        &t8,
        &header(dims, VoxelType::U8, Spacing::default(), 1),
        &[0u8; 12],
    );
    let e = open_sequence(&[paths[0].clone(), t8], &opts)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("u8.raw") && e.contains("voxel type"), "{e}");
    let sp = dir.path().join("sp.raw");
    write(
        &sp,
        &header(
            dims,
            VoxelType::U16,
            Spacing {
                x: 1.0,
                y: 1.0,
                z: 2.0,
            },
            1,
        ),
        &[0u8; 24],
    );
    let e = open_sequence(&[paths[0].clone(), sp], &opts)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("sp.raw") && e.contains("spacing"), "{e}");
    assert!(open_sequence(&[], &opts).is_err());
}

#[test]
fn format_detection() {
    let dir = tempfile::tempdir().unwrap();
    let o = OpenOptions::default();
    let by_ext = [
        ("a.raw", FileFormat::Raw),
        ("a.BIN", FileFormat::Raw),
        ("a.vol", FileFormat::Raw),
        ("a.raw.gz", FileFormat::RawGzip),
        ("a.rle", FileFormat::Rle),
        ("a.nhdr", FileFormat::Nrrd),
        ("a.nii.gz", FileFormat::Nifti),
        ("a.nii", FileFormat::Nifti),
        ("a.tiff", FileFormat::Tiff),
        ("a.segy", FileFormat::SegY),
    ];
    for (name, f) in by_ext {
        assert_eq!(
            detect_format(&dir.path().join(name), &o).unwrap(),
            f,
            "{name}"
        );
    }
    assert_eq!(detect_format(dir.path(), &o).unwrap(), FileFormat::Tiff);
    // An .img is NIfTI / Analyze only beside a .hdr; otherwise it needs flags (raw).
    std::fs::write(dir.path().join("pair.img"), [0u8; 8]).unwrap();
    assert!(detect_format(&dir.path().join("pair.img"), &o).is_err());
    std::fs::write(dir.path().join("pair.hdr"), [0u8; 348]).unwrap();
    assert_eq!(
        detect_format(&dir.path().join("pair.img"), &o).unwrap(),
        FileFormat::Nifti
    );
    assert_eq!(
        detect_format(&dir.path().join("pair.img.gz"), &o).unwrap(),
        FileFormat::Nifti
    );
    assert_eq!(
        detect_format(&dir.path().join("pair.hdr"), &o).unwrap(),
        FileFormat::Nifti
    );
    let forced = OpenOptions {
        format: Some(FileFormat::Raw),
        ..Default::default()
    };
    assert_eq!(
        detect_format(&dir.path().join("a.nrrd"), &forced).unwrap(),
        FileFormat::Raw
    );

    // Magic bytes for files without a known extension.
    let h = header(Dims::new(2, 2, 2), VoxelType::U8, Spacing::default(), 1);
    let data: Vec<u8> = (0..8).collect();
    for (src, f) in [
        ("m.nrrd", FileFormat::Nrrd),
        ("m.rle", FileFormat::Rle),
        ("m.gz", FileFormat::RawGzip),
    ] {
        let p = dir.path().join(src);
        write(&p, &h, &data);
        let q = dir.path().join(format!("{src}.noext"));
        std::fs::rename(&p, &q).unwrap();
        assert_eq!(detect_format(&q, &o).unwrap(), f, "{src}");
        if f == FileFormat::Nrrd {
            let mut r = open_reader(&q, &o).unwrap();
            let mut out = [0u8; 8];
            r.read_slices(&mut out).unwrap();
            assert_eq!(out.to_vec(), data);
        }
    }
    // A gzipped NIfTI header under an unhelpful name is NIfTI, not gzip raw.
    let mut nii = vec![0u8; 352];
    nii[..4].copy_from_slice(&348i32.to_le_bytes());
    nii[344..348].copy_from_slice(b"n+1\0");
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut e, &nii).unwrap();
    let q = dir.path().join("scan.data");
    std::fs::write(&q, e.finish().unwrap()).unwrap();
    assert_eq!(detect_format(&q, &o).unwrap(), FileFormat::Nifti);

    let unknown = dir.path().join("mystery.xyz");
    std::fs::write(&unknown, b"hello world").unwrap();
    let e = open_reader(&unknown, &o).err().unwrap().to_string();
    assert!(e.contains("mystery.xyz") && e.contains("format"), "{e}");
    // With dims it is raw.
    let raw = OpenOptions {
        dims: Some(Dims::new(11, 1, 1)),
        voxel_type: Some(VoxelType::U8),
        ..Default::default()
    };
    assert!(open_reader(&unknown, &raw).is_ok());
    // A missing file is an I/O error naming it.
    let e = open_reader(&dir.path().join("gone.raw"), &raw)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("gone.raw"), "{e}");
}

#[test]
fn writer_format_choice() {
    let dir = tempfile::tempdir().unwrap();
    let h = header(Dims::new(2, 2, 2), VoxelType::U8, Spacing::default(), 1);
    let e = create_writer(&dir.path().join("x.png"), &h, &WriteOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("x.png"), "{e}");
    let e = create_writer(&dir.path().join("x.nii"), &h, &WriteOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("not supported"), "{e}");
    // Explicit format beats the extension; gzip + .nrrd is a gzip-encoded NRRD.
    let p = dir.path().join("x.out");
    let mut w = create_writer(
        &p,
        &h,
        &WriteOptions {
            format: Some(FileFormat::Nrrd),
            endian: None,
        },
    )
    .unwrap();
    w.write_slices(&[1u8; 8]).unwrap();
    w.finish().unwrap();
    assert!(std::fs::read(&p).unwrap().starts_with(b"NRRD"));
    let p = dir.path().join("z.nrrd");
    let mut w = create_writer(
        &p,
        &h,
        &WriteOptions {
            format: Some(FileFormat::RawGzip),
            endian: None,
        },
    )
    .unwrap();
    w.write_slices(&[1u8; 8]).unwrap();
    w.finish().unwrap();
    let text = std::fs::read(&p).unwrap();
    assert!(String::from_utf8_lossy(&text).contains("encoding: gzip"));
    let mut r = open_reader(&p, &OpenOptions::default()).unwrap();
    let mut out = [0u8; 8];
    r.read_slices(&mut out).unwrap();
    assert_eq!(out, [1u8; 8]);
}
