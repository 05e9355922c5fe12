//! Round trips and bad-input handling for the raw, gzip, RLE (PackBits) and NRRD formats.

#![allow(clippy::unwrap_used)]

mod common;

use flate2::Compression;
use flate2::write::GzEncoder;
use std::io::Write;
use std::path::{Path, PathBuf};
use voltile_core::{Dims, Endian, Spacing, Voxel, VoxelType, with_voxel_type};

use voltile_formats::{
    FileFormat, FormatError, OpenOptions, VolumeHeader, VolumeReader, WriteOptions, create_writer,
    open_reader,
};

/// Native-endian samples with runs (for RLE) and varied values (negative, fractional).
fn sample_bytes(vt: VoxelType, dims: Dims, steps: u64) -> Vec<u8> {
    let n = (dims.voxels() * steps) as usize;
    with_voxel_type!(vt, T => {
        let v: Vec<T> = (0..n)
            .map(|i| {
                let f = if (i / 40) % 3 == 0 { 7.0 } else { ((i * 37 % 101) as f64 - 50.0) * 1.25 };
                T::from_f64(f)
            })
            .collect();
        bytemuck::cast_slice::<T, u8>(&v).to_vec()
    })
}

fn header(vt: VoxelType, dims: Dims, steps: u64) -> VolumeHeader {
    VolumeHeader {
        dims,
        voxel_type: vt,
        spacing: Spacing {
            x: 0.5,
            y: 1.0,
            z: 2.25,
        },
        time_steps: steps,
        time_step_seconds: if steps > 1 { Some(0.5) } else { None },
        source: "test".into(),
        space: Default::default(),
    }
}

fn write(path: &Path, h: &VolumeHeader, data: &[u8], opts: &WriteOptions) {
    let mut w = create_writer(path, h, opts).unwrap();
    let sb = h.slice_bytes();
    for c in data.chunks(sb * 2) {
        w.write_slices(c).unwrap();
    }
    w.finish().unwrap();
}

fn read_all(r: &mut dyn VolumeReader) -> Result<Vec<u8>, FormatError> {
    let h = r.header().clone();
    let total = (h.step_bytes() * h.time_steps) as usize;
    let mut out = vec![0u8; total];
    for c in out.chunks_mut(h.slice_bytes()) {
        r.read_slices(c)?;
    }
    Ok(out)
}

fn open_all(path: &Path, opts: &OpenOptions) -> Result<(VolumeHeader, Vec<u8>), FormatError> {
    let mut r = open_reader(path, opts)?;
    let d = read_all(r.as_mut())?;
    Ok((r.header().clone(), d))
}

/// Asserts that opening and reading `path` fails with a message naming `name`.
fn expect_err(path: &Path, opts: &OpenOptions, name: &str, contains: &str) -> String {
    let e = match open_all(path, opts) {
        Ok(_) => panic!("{} was accepted", path.display()),
        Err(e) => e.to_string(),
    };
    eprintln!("ERR {e}");
    assert!(e.contains(name), "message does not name {name}: {e}");
    assert!(e.contains(contains), "message lacks {contains:?}: {e}");
    e
}

fn raw_opts(dims: Dims, vt: VoxelType) -> OpenOptions {
    OpenOptions {
        dims: Some(dims),
        voxel_type: Some(vt),
        ..Default::default()
    }
}

#[test]
fn round_trip_every_type_endian_and_format() {
    let dir = tempfile::tempdir().unwrap();
    let dims = Dims::new(7, 5, 3);
    let cases: [(&str, Option<FileFormat>); 6] = [
        ("raw", None),
        ("raw.gz", None),
        ("rle", None),
        ("nrrd", None),
        ("nhdr", None),
        ("nrrd", Some(FileFormat::RawGzip)),
    ];
    for vt in VoxelType::ALL {
        for endian in [Endian::Little, Endian::Big] {
            for (ci, (ext, format)) in cases.iter().enumerate() {
                for steps in [1, 3] {
                    let h = header(vt, dims, steps);
                    let data = sample_bytes(vt, dims, steps);
                    let p = dir
                        .path()
                        .join(format!("v_{vt}_{endian:?}_{ci}_{steps}.{ext}"));
                    write(
                        &p,
                        &h,
                        &data,
                        &WriteOptions {
                            format: *format,
                            endian: Some(endian),
                        },
                    );
                    let (rh, back) = open_all(&p, &OpenOptions::default())
                        .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                    assert_eq!(back, data, "{}", p.display());
                    assert_eq!(rh.dims, dims);
                    assert_eq!(rh.voxel_type, vt);
                    assert_eq!(rh.spacing, h.spacing, "{}", p.display());
                    assert_eq!(rh.time_steps, steps);
                    if steps > 1 {
                        assert_eq!(rh.time_step_seconds, Some(0.5), "{}", p.display());
                    }
                }
            }
        }
    }
}

#[test]
fn big_endian_raw_is_big_endian_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("be.raw");
    let h = header(VoxelType::U16, Dims::new(2, 1, 1), 1);
    let data: Vec<u8> = bytemuck::cast_slice(&[0x0102u16, 0x0304]).to_vec();
    write(
        &p,
        &h,
        &data,
        &WriteOptions {
            format: None,
            endian: Some(Endian::Big),
        },
    );
    assert_eq!(std::fs::read(&p).unwrap(), vec![1, 2, 3, 4]);
    let sc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("be.raw.json")).unwrap()).unwrap();
    assert_eq!(sc["dtype"], "u16");
    assert_eq!(sc["endian"], "big");
    assert_eq!(sc["dims"], serde_json::json!([2, 1, 1]));
    // Flags override the sidecar: read as little endian gives swapped values.
    let o = OpenOptions {
        endian: Some(Endian::Little),
        ..Default::default()
    };
    let (_, back) = open_all(&p, &o).unwrap();
    assert_eq!(bytemuck::cast_slice::<u8, u16>(&back), &[0x0201u16, 0x0403]);
}

#[test]
fn raw_with_flags_header_skip_and_handwritten_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("vol.dat");
    let mut bytes = b"HEADER!!".to_vec();
    let vals: [i16; 6] = [1, -2, 300, -400, 5, 6];
    for v in vals {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    std::fs::write(&p, &bytes).unwrap();
    let o = OpenOptions {
        dims: Some(Dims::new(3, 2, 1)),
        voxel_type: Some(VoxelType::I16),
        endian: Some(Endian::Big),
        header_bytes: 8,
        ..Default::default()
    };
    let (h, back) = open_all(&p, &o).unwrap();
    assert_eq!(h.dims, Dims::new(3, 2, 1));
    assert_eq!(bytemuck::cast_slice::<u8, i16>(&back), &vals);
    // Same through a sidecar.
    std::fs::write(
        dir.path().join("vol.dat.json"),
        r#"{"dims":[3,2,1],"dtype":"i16","endian":"big","spacing":[1,1,2],"header_bytes":8}"#,
    )
    .unwrap();
    let (h, back) = open_all(&p, &OpenOptions::default()).unwrap();
    assert_eq!(
        h.spacing,
        Spacing {
            x: 1.0,
            y: 1.0,
            z: 2.0
        }
    );
    assert_eq!(bytemuck::cast_slice::<u8, i16>(&back), &vals);
    // Header skip inside a gzip stream.
    let gz = dir.path().join("vol.gz");
    std::fs::write(&gz, gzip(&bytes)).unwrap();
    let (_, back) = open_all(&gz, &o).unwrap();
    assert_eq!(bytemuck::cast_slice::<u8, i16>(&back), &vals);
}

fn gzip(data: &[u8]) -> Vec<u8> {
    let mut e = GzEncoder::new(Vec::new(), Compression::default());
    e.write_all(data).unwrap();
    e.finish().unwrap()
}

#[test]
fn multi_member_gzip_is_read_whole() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("multi.gz");
    let data = sample_bytes(VoxelType::U8, Dims::new(10, 10, 4), 1);
    let mut bytes = gzip(&data[..150]);
    bytes.extend(gzip(&data[150..]));
    std::fs::write(&p, bytes).unwrap();
    let (_, back) = open_all(&p, &raw_opts(Dims::new(10, 10, 4), VoxelType::U8)).unwrap();
    assert_eq!(back, data);
}

/// `allow_trailing` (the option NIfTI got for data past its dims) accepts the extra bytes of
/// a raw file, a gzip stream and an NRRD file too, reading the declared samples; without it
/// each is refused as before.
#[test]
fn allow_trailing_reads_the_declared_samples_of_longer_files() {
    let dir = tempfile::tempdir().unwrap();
    let dims = Dims::new(5, 4, 3);
    let data = sample_bytes(VoxelType::U8, dims, 1);
    let mut longer = data.clone();
    longer.extend_from_slice(b"trailing");
    let strict = raw_opts(dims, VoxelType::U8);
    let allow = OpenOptions {
        allow_trailing: true,
        ..strict.clone()
    };
    let raw = dir.path().join("t.raw");
    std::fs::write(&raw, &longer).unwrap();
    let e = open_reader(&raw, &strict).err().unwrap().to_string();
    assert!(e.contains("t.raw") && e.contains("8 bytes too many"), "{e}");
    assert_eq!(open_all(&raw, &allow).unwrap().1, data);

    let gz = dir.path().join("t.gz");
    std::fs::write(&gz, gzip(&longer)).unwrap();
    let e = open_all(&gz, &strict).err().unwrap().to_string();
    assert!(e.contains("t.gz") && e.contains("trailing data"), "{e}");
    assert_eq!(open_all(&gz, &allow).unwrap().1, data);

    let rle = dir.path().join("t.rle");
    let mut bytes = voltile_formats::rle::container_header(data.len() as u64).to_vec();
    voltile_formats::rle::packbits_encode(&data, &mut bytes);
    voltile_formats::rle::packbits_encode(b"trailing", &mut bytes);
    std::fs::write(&rle, &bytes).unwrap();
    // RLE stays strict: its container declares the decoded length, so packets past it are a
    // broken container, not padding.
    for o in [&strict, &allow] {
        let e = open_all(&rle, o).err().unwrap().to_string();
        assert!(e.contains("t.rle") && e.contains("trailing data"), "{e}");
    }

    let nrrd = dir.path().join("t.nrrd");
    let mut bytes =
        b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 5 4 3\nencoding: raw\n\n".to_vec();
    bytes.extend_from_slice(&longer);
    std::fs::write(&nrrd, &bytes).unwrap();
    let e = open_reader(&nrrd, &OpenOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("t.nrrd") && e.contains("8 bytes too many"),
        "{e}"
    );
    let o = OpenOptions {
        allow_trailing: true,
        ..Default::default()
    };
    assert_eq!(open_all(&nrrd, &o).unwrap().1, data);
}

#[test]
fn raw_size_mismatches_are_refused_at_open() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("volume.raw");
    std::fs::write(&p, vec![0u8; 1000]).unwrap();
    let short = OpenOptions {
        dims: Some(Dims::new(10, 10, 11)),
        voxel_type: Some(VoxelType::U8),
        ..Default::default()
    };
    let e = open_reader(&p, &short).err().unwrap().to_string();
    assert!(
        e.contains("volume.raw: file has 1000 bytes, dims 10×10×11 u8 need 1100"),
        "{e}"
    );
    assert!(e.contains("100 bytes short"), "{e}");
    let long = raw_opts(Dims::new(10, 10, 9), VoxelType::U8);
    let e = open_reader(&p, &long).err().unwrap().to_string();
    assert!(
        e.contains("need 900") && e.contains("100 bytes too many"),
        "{e}"
    );
    // Wrong type size.
    let e = open_reader(&p, &raw_opts(Dims::new(10, 10, 10), VoxelType::U16))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("volume.raw") && e.contains("need 2000"), "{e}");
    // No dims at all.
    let e = open_reader(&p, &OpenOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("volume.raw") && e.contains("dims"), "{e}");
    // Bad sidecar.
    std::fs::write(dir.path().join("volume.raw.json"), "{\"dims\": [10, 10]}").unwrap();
    let e = open_reader(&p, &OpenOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("volume.raw.json"), "{e}");
    std::fs::write(
        dir.path().join("volume.raw.json"),
        r#"{"dims":[10,10,10],"dtype":"u64"}"#,
    )
    .unwrap();
    let e = open_reader(&p, &OpenOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("volume.raw.json") && e.contains("dtype"), "{e}");
}

#[test]
fn gzip_bad_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let dims = Dims::new(16, 16, 8);
    let o = raw_opts(dims, VoxelType::U8);
    let data = sample_bytes(VoxelType::U8, dims, 1);

    let p = dir.path().join("short.gz");
    std::fs::write(&p, gzip(&data[..data.len() - 10])).unwrap();
    expect_err(&p, &o, "short.gz", "ends after 2038 bytes");

    let p = dir.path().join("long.gz");
    let mut more = data.clone();
    more.extend_from_slice(&[1, 2, 3]);
    std::fs::write(&p, gzip(&more)).unwrap();
    expect_err(&p, &o, "long.gz", "trailing data");

    let p = dir.path().join("extra_member.gz");
    let mut bytes = gzip(&data);
    bytes.extend(gzip(b"xyz"));
    std::fs::write(&p, bytes).unwrap();
    expect_err(&p, &o, "extra_member.gz", "trailing");

    let p = dir.path().join("garbage_after.gz");
    let mut bytes = gzip(&data);
    bytes.extend_from_slice(b"not gzip at all");
    std::fs::write(&p, bytes).unwrap();
    expect_err(&p, &o, "garbage_after.gz", "");

    let p = dir.path().join("corrupt.gz");
    let mut bytes = gzip(&data);
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 8] {
        *b ^= 0x5a;
    }
    std::fs::write(&p, bytes).unwrap();
    expect_err(&p, &o, "corrupt.gz", "");

    let p = dir.path().join("cut.gz");
    let bytes = gzip(&data);
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    expect_err(&p, &o, "cut.gz", "");

    let p = dir.path().join("notgz.gz");
    std::fs::write(&p, &data).unwrap();
    expect_err(&p, &o, "notgz.gz", "1f 8b");
}

fn rle_file(declared: u64, packets: &[u8]) -> Vec<u8> {
    let mut v = voltile_formats::rle::container_header(declared).to_vec();
    v.extend_from_slice(packets);
    v
}

#[test]
fn rle_bad_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let dims = Dims::new(4, 4, 1); // 16 bytes
    let o = raw_opts(dims, VoxelType::U8);

    let p = dir.path().join("ok.rle");
    std::fs::write(&p, rle_file(16, &[0xF1, 9])).unwrap(); // 9 × 16
    assert_eq!(open_all(&p, &o).unwrap().1, vec![9u8; 16]);

    let p = dir.path().join("bomb.rle");
    // Declares 16 bytes but a packet would expand to 128 (then millions more).
    let mut packets = vec![0x81, 0];
    for _ in 0..1000 {
        packets.extend_from_slice(&[0x81, 0]);
    }
    std::fs::write(&p, rle_file(16, &packets)).unwrap();
    expect_err(&p, &o, "bomb.rle", "past the declared 16");

    let p = dir.path().join("huge_declared.rle");
    std::fs::write(&p, rle_file(1 << 40, &[0x81, 0])).unwrap();
    expect_err(&p, &o, "huge_declared.rle", "declares 1099511627776");

    let p = dir.path().join("truncated.rle");
    std::fs::write(&p, rle_file(16, &[0xF9, 1, 0x05, 1, 2])).unwrap(); // 8 + (6 of which 2 present)
    expect_err(&p, &o, "truncated.rle", "truncated");

    let p = dir.path().join("trailing.rle");
    std::fs::write(&p, rle_file(16, &[0xF1, 9, 0x00, 1])).unwrap();
    expect_err(&p, &o, "trailing.rle", "trailing");

    let p = dir.path().join("badmagic.rle");
    std::fs::write(&p, b"RLE?????????????????????").unwrap();
    expect_err(&p, &o, "badmagic.rle", "magic");

    let p = dir.path().join("short_header.rle");
    std::fs::write(&p, voltile_formats::rle::MAGIC).unwrap();
    expect_err(&p, &o, "short_header.rle", "truncated");

    let p = dir.path().join("version.rle");
    let mut v = rle_file(16, &[0xF1, 9]);
    v[8] = 9;
    std::fs::write(&p, v).unwrap();
    expect_err(&p, &o, "version.rle", "version 9");
}

#[test]
fn rle_compresses_runs() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("zeros.rle");
    let dims = Dims::new(64, 64, 16);
    let h = header(VoxelType::U8, dims, 1);
    write(&p, &h, &vec![0u8; 64 * 64 * 16], &WriteOptions::default());
    let len = std::fs::metadata(&p).unwrap().len();
    assert!(len < 2000, "65536 zeros encoded to {len} bytes");
}

// ---------------------------------------------------------------------------------------------
// Hand-written NRRD files

fn nrrd_file(dir: &Path, name: &str, header: &str, data: &[u8]) -> PathBuf {
    let p = dir.join(name);
    let mut b = header.as_bytes().to_vec();
    b.extend_from_slice(data);
    std::fs::write(&p, b).unwrap();
    p
}

#[test]
fn nrrd_attached_raw_little() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<u16> = (0..24).map(|i| i * 1000).collect();
    let mut data = Vec::new();
    for v in &vals {
        data.extend_from_slice(&v.to_le_bytes());
    }
    let hdr = "NRRD0004\n# Complete NRRD file format specification at:\n\
               type: unsigned short\ndimension: 3\nsizes: 4 3 2\nspacings: 0.5 0.5 3\n\
               endian: little\nencoding: raw\ncontent: test:=x\nmy key:=my value\n\n";
    let p = nrrd_file(dir.path(), "a.nrrd", hdr, &data);
    let (h, back) = open_all(&p, &OpenOptions::default()).unwrap();
    assert_eq!(h.dims, Dims::new(4, 3, 2));
    assert_eq!(h.voxel_type, VoxelType::U16);
    assert_eq!(
        h.spacing,
        Spacing {
            x: 0.5,
            y: 0.5,
            z: 3.0
        }
    );
    assert_eq!(bytemuck::cast_slice::<u8, u16>(&back), &vals[..]);
    // CRLF line ends work too.
    let p = nrrd_file(dir.path(), "crlf.nrrd", &hdr.replace('\n', "\r\n"), &data);
    assert_eq!(open_all(&p, &OpenOptions::default()).unwrap().1, back);
}

#[test]
fn nrrd_detached_big_endian_space_directions() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<f32> = (0..30).map(|i| i as f32 * -0.25).collect();
    let mut data = Vec::new();
    for v in &vals {
        data.extend_from_slice(&v.to_be_bytes());
    }
    std::fs::write(dir.path().join("d.raw"), &data).unwrap();
    let hdr = "NRRD0005\ntype: float\ndimension: 3\nspace: right-anterior-superior\nsizes: 5 3 2\n\
               space directions: (0,0.6,0.8) (2, 0, 0) (0,0,-1.5)\nspace origin: (10,-5,3.5)\n\
               kinds: domain domain domain\nendian: big\nencoding: raw\ndata file: ./d.raw\n";
    let p = dir.path().join("d.nhdr");
    std::fs::write(&p, hdr).unwrap();
    let (h, back) = open_all(&p, &OpenOptions::default()).unwrap();
    assert_eq!(h.dims, Dims::new(5, 3, 2));
    assert!(
        (h.spacing.x - 1.0).abs() < 1e-12 && h.spacing.y == 2.0 && h.spacing.z == 1.5,
        "{:?}",
        h.spacing
    );
    assert_eq!(bytemuck::cast_slice::<u8, f32>(&back), &vals[..]);
}

/// An oblique LPS volume: written with space directions, origin, space and units, read back
/// the same; pynrrd sees the directions (spacing included) and the origin; a handwritten LAS
/// header comes out in RAS, and a sheared one falls back to the identity.
#[test]
fn nrrd_orientation_round_trips_and_pynrrd_agrees() {
    let dir = tempfile::tempdir().unwrap();
    let (c, s) = (0.6f64, 0.8f64);
    let mut h = header(VoxelType::I16, Dims::new(4, 3, 2), 1);
    h.space = voltile_core::Space {
        origin: [-120.5, 80.0, 33.25],
        directions: [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]],
        frame: voltile_core::Frame::Lps,
        units: std::array::from_fn(|_| Some("millimeter".to_string())),
    };
    let data = sample_bytes(h.voxel_type, h.dims, 1);
    let p = dir.path().join("lps.nrrd");
    write(&p, &h, &data, &WriteOptions::default());
    let (back, bytes) = open_all(&p, &OpenOptions::default()).unwrap();
    assert_eq!(bytes, data);
    assert_eq!(back.space.frame, voltile_core::Frame::Lps);
    assert_eq!(back.space.units, h.space.units);
    for (a, b) in back.space.origin.iter().zip(h.space.origin) {
        assert!((a - b).abs() < 1e-12);
    }
    for a in 0..3 {
        assert!((back.spacing.to_array()[a] - h.spacing.to_array()[a]).abs() < 1e-12);
        for k in 0..3 {
            assert!((back.space.directions[a][k] - h.space.directions[a][k]).abs() < 1e-12);
        }
    }
    if let Some(py) = common::python_with("nrrd, numpy", "nrrd_orientation_pynrrd") {
        let check = r#"
import sys, nrrd, numpy as np
d, h = nrrd.read(sys.argv[1])
assert h['space'] == 'left-posterior-superior', h['space']
want = np.array([[0.6 * 0.5, 0.8 * 0.5, 0], [-0.8, 0.6, 0], [0, 0, 2.25]])
assert np.allclose(h['space directions'], want), h['space directions']
assert np.allclose(h['space origin'], [-120.5, 80.0, 33.25]), h['space origin']
"#;
        common::run_python(&py, check, &[&p]);
    }
    // LAS is RAS with x flipped.
    let las = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspace: left-anterior-superior\n\
               space directions: (1.5,0,0) (0,1,0) (0,0,1)\nspace origin: (10,0,0)\n\
               space units: \"mm\" \"mm\" \"mm\"\nencoding: raw\n\n";
    let p = nrrd_file(dir.path(), "las.nrrd", las, &[0u8; 8]);
    let (h, _) = open_all(&p, &OpenOptions::default()).unwrap();
    assert_eq!(h.space.frame, voltile_core::Frame::Ras);
    assert_eq!(h.space.directions[0], [-1.0, 0.0, 0.0]);
    assert_eq!(h.space.origin, [-10.0, 0.0, 0.0]);
    assert_eq!(h.space.axis_labels(0), Some(("R", "L")));
    assert_eq!(h.space.units[2].as_deref(), Some("millimeter"));
    // Sheared directions: the spacing still comes from their lengths, the orientation is not used.
    let sheared = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspace: RAS\n\
                   space directions: (1,0,0) (1,1,0) (0,0,1)\nencoding: raw\n\n";
    let p = nrrd_file(dir.path(), "shear.nrrd", sheared, &[0u8; 8]);
    let (h, _) = open_all(&p, &OpenOptions::default()).unwrap();
    assert!(h.space.is_identity() && h.space.frame == voltile_core::Frame::Unspecified);
}

#[test]
fn nrrd_gzip_with_skips() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<i32> = (0..60).map(|i| i * i - 500).collect();
    let mut data = b"SKIP".to_vec(); // byte skip inside the decompressed stream
    for v in &vals {
        data.extend_from_slice(&v.to_le_bytes());
    }
    let hdr = "NRRD0004\ntype: int\ndimension: 3\nsizes: 5 4 3\nendian: little\nencoding: gzip\n\
               byte skip: 4\n\n";
    let p = nrrd_file(dir.path(), "g.nrrd", hdr, &gzip(&data));
    let (h, back) = open_all(&p, &OpenOptions::default()).unwrap();
    assert_eq!(h.spacing, Spacing::default());
    assert_eq!(bytemuck::cast_slice::<u8, i32>(&back), &vals[..]);

    // Detached, with line skip in the data file and byte skip -1 (data at the end).
    let mut df = b"line one\nline two\n".to_vec();
    df.extend_from_slice(b"junk");
    for v in &vals {
        df.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(dir.path().join("ls.dat"), &df).unwrap();
    let p = dir.path().join("ls.nhdr");
    std::fs::write(
        &p,
        "NRRD0004\ntype: int32\ndimension: 3\nsizes: 5 4 3\nendian: little\nencoding: raw\n\
         line skip: 2\nbyte skip: -1\ndatafile: ls.dat\n",
    )
    .unwrap();
    assert_eq!(
        bytemuck::cast_slice::<u8, i32>(&open_all(&p, &OpenOptions::default()).unwrap().1),
        &vals[..]
    );
}

#[test]
fn nrrd_4d_time_last_and_list_first() {
    let dir = tempfile::tempdir().unwrap();
    // 3×2×2 voxels, 3 time steps; value = 100*t + voxel index.
    let nvox = 12usize;
    let step_major: Vec<u8> = (0..3)
        .flat_map(|t| (0..nvox).map(move |i| (100 * t + i) as u8))
        .collect();
    let hdr = "NRRD0004\ntype: uchar\ndimension: 4\nsizes: 3 2 2 3\nspacings: 1 2 3 0.25\n\
               kinds: domain domain domain time\nencoding: raw\n\n";
    let p = nrrd_file(dir.path(), "t_last.nrrd", hdr, &step_major);
    let (h, back) = open_all(&p, &OpenOptions::default()).unwrap();
    assert_eq!(
        (h.dims, h.time_steps, h.time_step_seconds),
        (Dims::new(3, 2, 2), 3, Some(0.25))
    );
    assert_eq!(
        h.spacing,
        Spacing {
            x: 1.0,
            y: 2.0,
            z: 3.0
        }
    );
    assert_eq!(back, step_major);

    // Same data stored list-first: for each voxel, its 3 values.
    let interleaved: Vec<u8> = (0..nvox)
        .flat_map(|i| (0..3).map(move |t| (100 * t + i) as u8))
        .collect();
    for (name, hdr) in [
        (
            "list_kinds.nrrd",
            "NRRD0004\ntype: uchar\ndimension: 4\nsizes: 3 3 2 2\nkinds: list domain domain domain\nencoding: raw\n\n",
        ),
        (
            "list_dirs.nrrd",
            "NRRD0004\ntype: uchar\ndimension: 4\nsizes: 3 3 2 2\nspace dimension: 3\nspace directions: none (1,0,0) (0,2,0) (0,0,3)\nencoding: raw\n\n",
        ),
    ] {
        let p = nrrd_file(dir.path(), name, hdr, &interleaved);
        let (h, back) = open_all(&p, &OpenOptions::default()).unwrap();
        assert_eq!((h.dims, h.time_steps), (Dims::new(3, 2, 2), 3), "{name}");
        assert_eq!(back, step_major, "{name}");
    }
    // And gzip-encoded list-first (restarts decompression per step), u16 big endian.
    let mut be = Vec::new();
    for &v in &interleaved {
        be.extend_from_slice(&(v as u16 * 3).to_be_bytes());
    }
    let p = nrrd_file(
        dir.path(),
        "list_gz.nrrd",
        "NRRD0004\ntype: ushort\ndimension: 4\nsizes: 3 3 2 2\nkinds: vector domain domain domain\nendian: big\nencoding: gzip\n\n",
        &gzip(&be),
    );
    let (_, back) = open_all(&p, &OpenOptions::default()).unwrap();
    let want: Vec<u16> = step_major.iter().map(|&v| v as u16 * 3).collect();
    assert_eq!(bytemuck::cast_slice::<u8, u16>(&back), &want[..]);
}

#[test]
fn nrrd_bad_headers() {
    let dir = tempfile::tempdir().unwrap();
    let o = OpenOptions::default();
    let good = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n";
    let p = nrrd_file(dir.path(), "good.nrrd", good, &[0u8; 8]);
    assert!(open_all(&p, &o).is_ok());
    let cases: [(&str, String, &str); 12] = [
        (
            "nosizes.nrrd",
            good.replace("sizes: 2 2 2\n", ""),
            "\"sizes\"",
        ),
        (
            "badtype.nrrd",
            good.replace("uchar", "quaternion"),
            "\"type\"",
        ),
        ("int64.nrrd", good.replace("uchar", "int64"), "\"type\""),
        (
            "dim2.nrrd",
            good.replace("dimension: 3", "dimension: 2")
                .replace("2 2 2", "4 2"),
            "dimension 2",
        ),
        ("nonnum.nrrd", good.replace("2 2 2", "2 two 2"), "\"sizes\""),
        ("count.nrrd", good.replace("2 2 2", "2 2"), "\"sizes\""),
        (
            "bzip2.nrrd",
            good.replace("encoding: raw", "encoding: bzip2"),
            "\"encoding\"",
        ),
        (
            "noenc.nrrd",
            good.replace("encoding: raw\n", ""),
            "\"encoding\"",
        ),
        (
            "noendian.nrrd",
            good.replace("uchar", "short"),
            "\"endian\"",
        ),
        (
            "baddirs.nrrd",
            good.replace("encoding", "space directions: (1,0,0) (0,1,0)\nencoding"),
            "\"space directions\"",
        ),
        (
            "badspacing.nrrd",
            good.replace("encoding", "spacings: 1 x 1\nencoding"),
            "\"spacings\"",
        ),
        ("magic.nrrd", good.replace("NRRD0004", "NRDR0004"), "magic"),
    ];
    for (name, text, what) in cases {
        let p = nrrd_file(dir.path(), name, &text, &[0u8; 16]);
        let e = open_reader(&p, &o)
            .err()
            .unwrap_or_else(|| panic!("{name} accepted"))
            .to_string();
        eprintln!("ERR {e}");
        assert!(e.contains(name) && e.contains(what), "{name}: {e}");
    }
    // Data size problems.
    let p = nrrd_file(dir.path(), "shortdata.nrrd", good, &[0u8; 5]);
    expect_err(&p, &o, "shortdata.nrrd", "3 bytes short");
    let p = nrrd_file(dir.path(), "longdata.nrrd", good, &[0u8; 9]);
    expect_err(&p, &o, "longdata.nrrd", "too many");
    let p = dir.path().join("missing.nhdr");
    std::fs::write(
        &p,
        good.trim_end().to_string() + "\ndata file: nowhere.raw\n",
    )
    .unwrap();
    expect_err(&p, &o, "missing.nhdr", "nowhere.raw");
    let hdr = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\n\n";
    let p = nrrd_file(dir.path(), "shortgz.nrrd", hdr, &gzip(&[1u8; 7]));
    expect_err(&p, &o, "shortgz.nrrd", "ends after 7 bytes");
    let p = nrrd_file(dir.path(), "empty.nrrd", "", &[]);
    expect_err(&p, &o, "empty.nrrd", "");
    let p = nrrd_file(
        dir.path(),
        "binary.nrrd",
        "NRRD0004\n",
        &[0xff, 0xfe, 0x00, b'\n'],
    );
    expect_err(&p, &o, "binary.nrrd", "");
}

#[test]
fn nrrd_written_header_is_standard() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("w.nhdr");
    let h = header(VoxelType::I16, Dims::new(3, 2, 1), 2);
    write(
        &p,
        &h,
        &sample_bytes(VoxelType::I16, h.dims, 2),
        &WriteOptions {
            format: None,
            endian: Some(Endian::Big),
        },
    );
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.starts_with("NRRD000"), "{text}");
    for line in [
        "type: int16",
        "dimension: 4",
        "sizes: 3 2 1 2",
        "endian: big",
        "encoding: raw",
        "data file: w.raw",
    ] {
        assert!(
            text.lines().any(|l| l == line),
            "missing {line:?} in\n{text}"
        );
    }
    assert_eq!(
        std::fs::metadata(dir.path().join("w.raw")).unwrap().len(),
        3 * 2 * 2 * 2
    );
}

#[test]
fn unfinished_and_short_writers_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let h = header(VoxelType::U8, Dims::new(4, 4, 4), 1);
    for name in ["a.raw", "b.gz", "c.rle", "d.nrrd", "e.nhdr"] {
        let p = dir.path().join(name);
        let mut w = create_writer(&p, &h, &WriteOptions::default()).unwrap();
        w.write_slices(&[0u8; 16]).unwrap();
        assert!(
            w.write_slices(&[0u8; 15]).is_err(),
            "partial slice accepted"
        );
        drop(w);
        let mut w = create_writer(&p, &h, &WriteOptions::default()).unwrap();
        w.write_slices(&[0u8; 32]).unwrap();
        assert!(w.finish().is_err(), "{name}: short write finished");
        let mut w = create_writer(&p, &h, &WriteOptions::default()).unwrap();
        assert!(
            w.write_slices(&[0u8; 80]).is_err(),
            "{name}: over-long write accepted"
        );
    }
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn read_past_end_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let h = header(VoxelType::U8, Dims::new(2, 2, 2), 1);
    for name in ["a.raw", "b.gz", "c.rle", "d.nrrd"] {
        let p = dir.path().join(name);
        write(&p, &h, &[3u8; 8], &WriteOptions::default());
        let mut r = open_reader(&p, &OpenOptions::default()).unwrap();
        let mut buf = [0u8; 8];
        r.read_slices(&mut buf).unwrap();
        assert_eq!(buf, [3u8; 8]);
        assert!(r.read_slices(&mut buf[..4]).is_err(), "{name}");
        assert!(r.read_slices(&mut buf[..3]).is_err(), "{name}");
    }
}

/// Throughput report (not an assertion): `cargo test --release -p voltile-formats --test
/// raw_rle_nrrd -- --ignored --nocapture throughput`. Prints, for a noisy and a smooth
/// 512×512×128 u8 field, write and read speed per format next to baselines measured in the same
/// run (plain `File::read` of the raw file; a bare flate2 decoder over the `.gz` bytes in memory).
#[test]
#[ignore]
fn throughput() {
    use std::io::Read;
    use std::time::Instant;
    let dir = tempfile::tempdir().unwrap();
    let dims = Dims::new(512, 512, 128); // 32 MiB u8
    let h = header(VoxelType::U8, dims, 1);
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    for noisy in [true, false] {
        let mut state = 0x1234_5678_u64;
        let data: Vec<u8> = (0..dims.voxels())
            .map(|i| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let (x, y, z) = (i % 512, (i / 512) % 512, i / (512 * 512));
                let v =
                    ((x as f64 / 40.0).sin() + (y as f64 / 30.0).cos() + (z as f64 / 20.0).sin())
                        * 40.0
                        + 128.0;
                (v as u8) ^ if noisy { state as u8 & 7 } else { 0 }
            })
            .collect();
        let mb = data.len() as f64 / 1e6;
        let slab = h.slice_bytes() * 16;
        println!(
            "{} field, {mb:.1} MB:",
            if noisy { "noisy" } else { "smooth" }
        );
        for name in ["t.raw", "t.raw.gz", "t.rle", "t.nrrd"] {
            let p = dir.path().join(name);
            let t = Instant::now();
            let mut w = create_writer(&p, &h, &WriteOptions::default()).unwrap();
            for c in data.chunks(slab) {
                w.write_slices(c).unwrap();
            }
            w.finish().unwrap();
            let wt = t.elapsed().as_secs_f64();
            let size = std::fs::metadata(&p).unwrap().len();
            let mut buf = vec![0u8; slab];
            let mut reads = Vec::new();
            for _ in 0..5 {
                let t = Instant::now();
                let mut r = open_reader(&p, &OpenOptions::default()).unwrap();
                for _ in 0..dims.z / 16 {
                    r.read_slices(&mut buf).unwrap();
                }
                reads.push(t.elapsed().as_secs_f64());
            }
            println!(
                "  {name:9} ratio {:.2}  write {:5.0} MB/s  read median {:6.0} MB/s",
                size as f64 / mb / 1e6,
                mb / wt,
                mb / median(reads)
            );
        }
        let raw = dir.path().join("t.raw");
        let mut buf = vec![0u8; slab];
        let mut times = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let mut f = std::fs::File::open(&raw).unwrap();
            while f.read(&mut buf).unwrap() > 0 {}
            times.push(t.elapsed().as_secs_f64());
        }
        println!(
            "  baseline File::read of t.raw: median {:.0} MB/s",
            mb / median(times)
        );
        let gz = std::fs::read(dir.path().join("t.raw.gz")).unwrap();
        let mut times = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let mut d = flate2::bufread::MultiGzDecoder::new(&gz[..]);
            while d.read(&mut buf).unwrap() > 0 {}
            times.push(t.elapsed().as_secs_f64());
        }
        println!(
            "  baseline flate2 decode of t.raw.gz in memory: median {:.0} MB/s",
            mb / median(times)
        );
        // With consumer work per slab (a histogram, as an import does): the reader decodes ahead
        // on its own thread, the bare decoder does not.
        let work = |b: &[u8], hist: &mut [u64; 256]| {
            for _ in 0..4 {
                for &v in b {
                    hist[v as usize] += 1;
                }
            }
        };
        let mut hist = [0u64; 256];
        let mut ours = Vec::new();
        let mut bare = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let mut r = open_reader(&dir.path().join("t.raw.gz"), &OpenOptions::default()).unwrap();
            for _ in 0..dims.z / 16 {
                r.read_slices(&mut buf).unwrap();
                work(&buf, &mut hist);
            }
            ours.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            let mut d = flate2::bufread::MultiGzDecoder::new(&gz[..]);
            for _ in 0..dims.z / 16 {
                d.read_exact(&mut buf).unwrap();
                work(&buf, &mut hist);
            }
            bare.push(t.elapsed().as_secs_f64());
        }
        println!(
            "  gzip read + histogram per slab: ours {:.0} MB/s, bare flate2 {:.0} MB/s",
            mb / median(ours),
            mb / median(bare)
        );
        assert!(hist.iter().sum::<u64>() > 0);
    }
}

#[test]
fn nrrd_list_first_with_very_many_steps() {
    // 1.1 M steps of u8 per voxel: a voxel's samples are more than the 1 MiB read at once.
    let dir = tempfile::tempdir().unwrap();
    let steps = 1_100_000usize;
    let mut data = Vec::with_capacity(steps * 2);
    for v in 0..2usize {
        for t in 0..steps {
            data.push((t * 7 + v * 3) as u8);
        }
    }
    let hdr = format!(
        "NRRD0004\ntype: uint8\ndimension: 4\nsizes: {steps} 1 1 2\nkinds: list domain domain domain\nencoding: raw\n\n"
    );
    let p = nrrd_file(dir.path(), "many.nrrd", &hdr, &data);
    let mut r = open_reader(&p, &OpenOptions::default()).unwrap();
    assert_eq!(r.header().time_steps, steps as u64);
    let mut out = [0u8; 6];
    r.read_slices(&mut out).unwrap(); // steps 0, 1, 2 of both voxels
    assert_eq!(out, [0, 3, 7, 10, 14, 17]);
}

#[test]
fn damaged_nrrd_headers_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let hdr = "NRRD0004\ntype: short\ndimension: 4\nsizes: 2 2 2 2\nspace directions: (1,0,0) (0,1,0) (0,0,1) none\n\
               space origin: (0,0,0)\nkinds: domain domain domain list\nendian: big\nencoding: raw\nbyte skip: 0\n\n";
    let data = [1u8; 32];
    let o = OpenOptions::default();
    let p = nrrd_file(dir.path(), "ok.nrrd", hdr, &data);
    assert!(open_all(&p, &o).is_ok());
    let bytes = hdr.as_bytes();
    for cut in 0..bytes.len() {
        // Truncated header (with and without data after it).
        let mut b = bytes[..cut].to_vec();
        std::fs::write(&p, &b).unwrap();
        let _ = open_all(&p, &o);
        b.extend_from_slice(&data);
        std::fs::write(&p, &b).unwrap();
        let _ = open_all(&p, &o);
        // One byte replaced by something odd.
        for odd in [0xFFu8, b'(', b'-', b'9', b' ', b'\n'] {
            let mut b = bytes.to_vec();
            b[cut] = odd;
            b.extend_from_slice(&data);
            std::fs::write(&p, &b).unwrap();
            let _ = open_all(&p, &o);
        }
    }
}

/// v(x, y, z, t) = x + 3y + 7z + 11t, exact in every voxel type.
fn formula(vt: VoxelType, dims: Dims, steps: u64) -> Vec<u8> {
    let mut vals = Vec::new();
    for t in 0..steps {
        for z in 0..dims.z {
            for y in 0..dims.y {
                for x in 0..dims.x {
                    vals.push((x + 3 * y + 7 * z + 11 * t) as f64);
                }
            }
        }
    }
    with_voxel_type!(vt, T => {
        let v: Vec<T> = vals.iter().map(|&f| T::from_f64(f)).collect();
        bytemuck::cast_slice::<T, u8>(&v).to_vec()
    })
}

/// Independent check against pynrrd (skipped, with a message, when no Python has it; set
/// `VOLTILE_PYTHON` to a python with `pip install pynrrd numpy`): pynrrd reads what we write,
/// and we read what pynrrd writes (gzip, big endian, detached, space directions).
#[test]
fn pynrrd_interop() {
    let Some(py) = common::python_with("nrrd, numpy", "pynrrd_interop") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let dims = Dims::new(5, 4, 3);
    // 1. pynrrd reads ours and checks values and spacing against the formula.
    let check = r#"
import sys, nrrd, numpy as np
path, steps = sys.argv[1], int(sys.argv[2])
data, h = nrrd.read(path, index_order='C')
t, z, y, x = np.meshgrid(np.arange(steps), np.arange(3), np.arange(4), np.arange(5), indexing='ij')
want = (x + 3*y + 7*z + 11*t).astype(np.float64)
if steps == 1: want = want[0]
assert data.shape == want.shape, (data.shape, want.shape)
assert np.array_equal(data.astype(np.float64), want), path
assert list(h['spacings'][:3]) == [0.5, 1.0, 2.25], h
"#;
    let mut n = 0;
    for vt in VoxelType::ALL {
        for (i, (ext, format, endian, steps)) in [
            ("nrrd", None, Endian::Little, 1),
            ("nrrd", Some(FileFormat::RawGzip), Endian::Big, 2),
            ("nhdr", None, Endian::Big, 1),
            ("nhdr", Some(FileFormat::RawGzip), Endian::Little, 2),
        ]
        .into_iter()
        .enumerate()
        {
            let p = dir.path().join(format!("ours_{vt}_{i}.{ext}"));
            let h = header(vt, dims, steps);
            write(
                &p,
                &h,
                &formula(vt, dims, steps),
                &WriteOptions {
                    format,
                    endian: Some(endian),
                },
            );
            common::run_python(&py, check, &[&p, Path::new(&steps.to_string())]);
            n += 1;
        }
    }
    assert_eq!(n, 32);

    // 2. We read what pynrrd writes.
    let make = r#"
import sys, nrrd, numpy as np
out = sys.argv[1]
z, y, x = np.meshgrid(np.arange(3), np.arange(4), np.arange(5), indexing='ij')
v = (x + 3*y + 7*z).astype(np.float64)
for name, dt, enc, endian, detached in [('a', 'int16', 'gzip', 'big', False), ('b', 'float32', 'raw', 'little', True),
                                        ('c', 'uint8', 'raw', 'little', False), ('d', 'float64', 'gzip', 'little', True),
                                        ('e', 'uint32', 'raw', 'big', False)]:
    hdr = {'encoding': enc, 'endian': endian, 'space': 'left-posterior-superior',
           'space directions': np.array([[0, 0, 2.0], [0, 1.5, 0], [0.5, 0, 0]]), 'space origin': np.array([1.0, 2.0, 3.0])}
    ext = '.nhdr' if detached else '.nrrd'
    nrrd.write(out + '/' + name + ext, v.astype(dt), hdr, detached_header=detached, index_order='C')
"#;
    common::run_python(&py, make, &[dir.path()]);
    for (name, vt) in [
        ("a.nrrd", VoxelType::I16),
        ("b.nhdr", VoxelType::F32),
        ("c.nrrd", VoxelType::U8),
        ("d.nhdr", VoxelType::F64),
        ("e.nrrd", VoxelType::U32),
    ] {
        let (h, back) = open_all(&dir.path().join(name), &OpenOptions::default()).unwrap();
        assert_eq!((h.dims, h.voxel_type), (dims, vt), "{name}");
        // pynrrd writes the direction rows in header (axis) order: axis 0 = x is (0,0,2).
        assert_eq!(
            h.spacing,
            Spacing {
                x: 2.0,
                y: 1.5,
                z: 0.5
            },
            "{name}"
        );
        assert_eq!(back, formula(vt, dims, 1), "{name}");
    }
}

/// A detached header could name a FIFO or a device (`data file: /dev/stdin`) as its data:
/// opening it blocked until a writer came, for ever on a server. Now refused at once.
#[test]
fn nrrd_data_file_that_is_a_fifo_is_refused_not_waited_on() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.raw");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let hdr = dir.path().join("f.nhdr");
    std::fs::write(
        &hdr,
        "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\ndata file: pipe.raw\n",
    )
    .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let h = hdr.clone();
    std::thread::spawn(move || {
        let r = open_reader(&h, &OpenOptions::default()).map(|_| ());
        let _ = tx.send(r.map_err(|e| e.to_string()));
    });
    let e = rx
        .recv_timeout(std::time::Duration::from_secs(30))
        .expect("opening a header whose data file is a FIFO blocked")
        .unwrap_err();
    assert!(
        e.contains("f.nhdr") && e.contains("pipe.raw") && e.contains("not a regular file"),
        "{e}"
    );
}
