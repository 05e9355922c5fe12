//! NIfTI-1, TIFF stack and SEG-Y readers, against files built byte by byte (or with the tiff
//! crate's encoder) in the test.

use std::io::Write;
use std::path::{Path, PathBuf};
use voltile_core::{Dims, Spacing, Voxel, VoxelType, with_voxel_type};
use voltile_formats::{OpenOptions, VolumeReader};

fn read_all(r: &mut dyn VolumeReader, per_read: u64) -> Vec<u8> {
    let h = r.header().clone();
    let total = h.dims.z * h.time_steps;
    let sb = h.slice_bytes();
    let mut out = vec![0u8; sb * total as usize];
    let mut done = 0u64;
    while done < total {
        let n = per_read.min(total - done);
        let a = done as usize * sb;
        r.read_slices(&mut out[a..a + n as usize * sb]).unwrap();
        done += n;
    }
    out
}

fn as_f64(bytes: &[u8], vt: VoxelType) -> Vec<f64> {
    with_voxel_type!(vt, T => bytes
        .chunks_exact(std::mem::size_of::<T>())
        .map(|c| bytemuck::pod_read_unaligned::<T>(c).to_f64())
        .collect())
}

fn err_text(r: Result<Box<dyn VolumeReader>, voltile_formats::FormatError>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

// -----------------------------------------------------------------------------------------------
// NIfTI-1

struct Nii {
    big: bool,
    dim: Vec<i16>,
    datatype: i16,
    bitpix: i16,
    pixdim: [f32; 8],
    vox_offset: f32,
    slope: f32,
    inter: f32,
    units: u8,
    magic: [u8; 4],
}

impl Nii {
    fn new(dim: &[i16], datatype: i16, bitpix: i16) -> Nii {
        Nii {
            big: false,
            dim: dim.to_vec(),
            datatype,
            bitpix,
            pixdim: [1.0, 0.5, -0.75, 2.0, 1.0, 0.0, 0.0, 0.0],
            vox_offset: 352.0,
            slope: 0.0,
            inter: 0.0,
            units: 2,
            magic: *b"n+1\0",
        }
    }

    /// The 348-byte header, written field by field at the NIfTI-1 offsets.
    fn header(&self) -> Vec<u8> {
        let mut h = vec![0u8; 348];
        let big = self.big;
        let put_i32 = |h: &mut Vec<u8>, o: usize, v: i32| {
            h[o..o + 4].copy_from_slice(&if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            })
        };
        let put_i16 = |h: &mut Vec<u8>, o: usize, v: i16| {
            h[o..o + 2].copy_from_slice(&if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            })
        };
        let put_f32 = |h: &mut Vec<u8>, o: usize, v: f32| {
            h[o..o + 4].copy_from_slice(&if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            })
        };
        put_i32(&mut h, 0, 348);
        put_i16(&mut h, 40, self.dim.len() as i16);
        for (i, d) in self.dim.iter().enumerate() {
            put_i16(&mut h, 42 + 2 * i, *d);
        }
        put_i16(&mut h, 70, self.datatype);
        put_i16(&mut h, 72, self.bitpix);
        for (i, p) in self.pixdim.iter().enumerate() {
            put_f32(&mut h, 76 + 4 * i, *p);
        }
        put_f32(&mut h, 108, self.vox_offset);
        put_f32(&mut h, 112, self.slope);
        put_f32(&mut h, 116, self.inter);
        h[123] = self.units;
        h[344..348].copy_from_slice(&self.magic);
        h
    }

    /// A single `.nii` file: header, 4 bytes of extension flag, padding to vox_offset, data.
    fn file(&self, data: &[u8]) -> Vec<u8> {
        let mut f = self.header();
        f.resize(self.vox_offset as usize, 0);
        f.extend_from_slice(data);
        f
    }
}

/// Samples of `T` as bytes in the chosen order.
fn encode<T: Voxel>(v: &[T], big: bool) -> Vec<u8> {
    let mut out = Vec::new();
    for x in v {
        let mut b = bytemuck::bytes_of(x).to_vec();
        if big == cfg!(target_endian = "little") {
            b.reverse();
        }
        out.extend(b);
    }
    out
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

#[test]
fn nifti_3d_little_endian_u8() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<u8> = (0..5 * 4 * 3).map(|i| (i * 3) as u8).collect();
    let p = write(dir.path(), "a.nii", &Nii::new(&[5, 4, 3], 2, 8).file(&data));
    let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
    let h = r.header().clone();
    assert_eq!(h.dims, Dims::new(5, 4, 3));
    assert_eq!(h.voxel_type, VoxelType::U8);
    assert_eq!(
        h.spacing,
        Spacing {
            x: 0.5,
            y: 0.75,
            z: 2.0
        }
    );
    assert_eq!(h.time_steps, 1);
    assert_eq!(read_all(r.as_mut(), 2), data);
}

#[test]
fn nifti_every_type_both_endians_and_slab_sizes() {
    let cases: [(i16, VoxelType); 8] = [
        (2, VoxelType::U8),
        (256, VoxelType::I8),
        (4, VoxelType::I16),
        (512, VoxelType::U16),
        (8, VoxelType::I32),
        (768, VoxelType::U32),
        (16, VoxelType::F32),
        (64, VoxelType::F64),
    ];
    let dir = tempfile::tempdir().unwrap();
    let n = 6 * 5 * 4;
    for (code, vt) in cases {
        for big in [false, true] {
            let values: Vec<f64> = (0..n)
                .map(|i| (i as f64 - 20.0) * if vt.is_float() { 0.25 } else { 1.0 })
                .collect();
            let values: Vec<f64> = if vt.range().0 >= 0.0 {
                values.iter().map(|v| v.abs()).collect()
            } else {
                values
            };
            let bytes = with_voxel_type!(vt, T => {
                let v: Vec<T> = values.iter().map(|&x| T::from_f64(x)).collect();
                encode(&v, big)
            });
            let mut nii = Nii::new(&[6, 5, 4], code, (vt.size_bytes() * 8) as i16);
            nii.big = big;
            let p = write(dir.path(), &format!("t{code}{big}.nii"), &nii.file(&bytes));
            for per in [1, 3, 4] {
                let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
                assert_eq!(r.header().voxel_type, vt);
                let got = as_f64(&read_all(r.as_mut(), per), vt);
                assert_eq!(got, values, "{vt} big={big} per={per}");
            }
        }
    }
}

#[test]
fn nifti_4d_big_endian_time_series() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<i16> = (0..3 * 2 * 2 * 4).map(|i| (i as i16 - 10) * 100).collect();
    let mut nii = Nii::new(&[3, 2, 2, 4], 4, 16);
    nii.big = true;
    nii.pixdim[4] = 250.0;
    nii.units = 2 | 16; // mm, ms
    let p = write(dir.path(), "ts.nii", &nii.file(&encode(&vals, true)));
    let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
    let h = r.header().clone();
    assert_eq!(h.time_steps, 4);
    assert_eq!(h.time_step_seconds, Some(0.25));
    assert_eq!(h.voxel_type, VoxelType::I16);
    let got = as_f64(&read_all(r.as_mut(), 3), VoxelType::I16);
    assert_eq!(got, vals.iter().map(|&v| v as f64).collect::<Vec<_>>());
}

#[test]
fn nifti_scaling_gives_f32() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<u16> = (0..4 * 4 * 2).map(|i| i * 7).collect();
    let mut nii = Nii::new(&[4, 4, 2], 512, 16);
    nii.slope = 0.5;
    nii.inter = -3.0;
    let p = write(dir.path(), "s.nii", &nii.file(&encode(&vals, false)));
    let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
    assert_eq!(r.header().voxel_type, VoxelType::F32);
    let got = as_f64(&read_all(r.as_mut(), 1), VoxelType::F32);
    let want: Vec<f64> = vals.iter().map(|&v| v as f64 * 0.5 - 3.0).collect();
    assert_eq!(got, want);
    // (1, 0) and slope 0 mean "no scaling": raw type kept.
    for (s, i) in [(1.0, 0.0), (0.0, 5.0)] {
        nii.slope = s;
        nii.inter = i;
        let p = write(dir.path(), "u.nii", &nii.file(&encode(&vals, false)));
        let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
        assert_eq!(r.header().voxel_type, VoxelType::U16);
        assert_eq!(
            as_f64(&read_all(r.as_mut(), 2), VoxelType::U16),
            vals.iter().map(|&v| v as f64).collect::<Vec<_>>()
        );
    }
}

#[test]
fn nifti_gzip_and_hdr_img_pair() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<f32> = (0..7 * 3 * 5).map(|i| i as f32 * 0.5).collect();
    let bytes = encode(&vals, false);
    let nii = Nii::new(&[7, 3, 5], 16, 32);
    let p = write(dir.path(), "g.nii.gz", &gzip(&nii.file(&bytes)));
    let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
    assert!(r.header().source.contains("gzip"));
    assert_eq!(read_all(r.as_mut(), 2), bytes);

    let mut pair = Nii::new(&[7, 3, 5], 16, 32);
    pair.magic = *b"ni1\0";
    pair.vox_offset = 0.0;
    let hdr = write(dir.path(), "p.hdr", &pair.header());
    write(dir.path(), "p.img", &bytes);
    for open_path in [hdr.clone(), dir.path().join("p.img")] {
        let mut r = voltile_formats::nifti::open(&open_path, &OpenOptions::default()).unwrap();
        assert_eq!(read_all(r.as_mut(), 5), bytes);
    }
    // Gzipped image beside a plain header.
    std::fs::remove_file(dir.path().join("p.img")).unwrap();
    write(dir.path(), "p.img.gz", &gzip(&bytes));
    let mut r = voltile_formats::nifti::open(&hdr, &OpenOptions::default()).unwrap();
    assert_eq!(read_all(r.as_mut(), 5), bytes);
}

#[test]
fn nifti_bad_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let data = vec![1u8; 4 * 4 * 4];
    let o = OpenOptions::default();

    let mut nii = Nii::new(&[4, 4, 4], 2, 8);
    nii.magic = *b"abc\0";
    let p = write(dir.path(), "m.nii", &nii.file(&data));
    let e = err_text(voltile_formats::nifti::open(&p, &o));
    assert!(e.contains("m.nii") && e.contains("magic"), "{e}");

    // Truncated data: 60 of 64 bytes.
    let nii = Nii::new(&[4, 4, 4], 2, 8);
    let p = write(dir.path(), "t.nii", &nii.file(&data[..60]));
    let e = err_text(voltile_formats::nifti::open(&p, &o));
    assert!(
        e.contains("t.nii") && e.contains("412") && e.contains("416"),
        "{e}"
    );

    // Truncated gzip data: the error comes at read time, naming the file.
    let p = write(dir.path(), "t.nii.gz", &gzip(&nii.file(&data[..60])));
    let mut r = voltile_formats::nifti::open(&p, &o).unwrap();
    let mut buf = vec![0u8; 64];
    let e = r.read_slices(&mut buf).unwrap_err().to_string();
    assert!(e.contains("t.nii.gz") && e.contains("ends early"), "{e}");

    // Truncated header.
    let p = write(dir.path(), "h.nii", &nii.header()[..200]);
    let e = err_text(voltile_formats::nifti::open(&p, &o));
    assert!(e.contains("348"), "{e}");

    // Not a header at all.
    let p = write(dir.path(), "z.nii", &vec![7u8; 400]);
    assert!(err_text(voltile_formats::nifti::open(&p, &o)).contains("sizeof_hdr"));

    // Unsupported datatype, 5D, zero dim, bad vox_offset.
    let p = write(
        dir.path(),
        "c.nii",
        &Nii::new(&[4, 4, 4], 32, 64).file(&data),
    );
    assert!(err_text(voltile_formats::nifti::open(&p, &o)).contains("datatype 32"));
    let p = write(
        dir.path(),
        "5.nii",
        &Nii::new(&[2, 2, 2, 2, 2], 2, 8).file(&data),
    );
    assert!(err_text(voltile_formats::nifti::open(&p, &o)).contains("dim[5]"));
    let p = write(dir.path(), "0.nii", &Nii::new(&[4, 0, 4], 2, 8).file(&data));
    assert!(err_text(voltile_formats::nifti::open(&p, &o)).contains("dim[2]"));
    let mut nii = Nii::new(&[4, 4, 4], 2, 8);
    nii.vox_offset = 100.0;
    let mut f = nii.header();
    f.extend_from_slice(&data);
    let p = write(dir.path(), "v.nii", &f);
    assert!(err_text(voltile_formats::nifti::open(&p, &o)).contains("vox_offset"));

    // Reading past the end.
    let p = write(
        dir.path(),
        "ok.nii",
        &Nii::new(&[4, 4, 4], 2, 8).file(&data),
    );
    let mut r = voltile_formats::nifti::open(&p, &o).unwrap();
    let mut buf = vec![0u8; 64];
    r.read_slices(&mut buf).unwrap();
    assert!(r.read_slices(&mut buf[..16]).is_err());
}
