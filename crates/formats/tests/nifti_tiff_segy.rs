//! NIfTI-1, TIFF stack and SEG-Y readers, against files built byte by byte (or with the tiff
//! crate's encoder) in the test.
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

mod common;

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

/// A NIfTI file with data past its declared dims used to import silently while a raw file with
/// extra bytes was refused. Now both refuse, naming the file and the byte counts, unless
/// `allow_trailing` (then the declared samples are read and the rest ignored).
#[test]
fn nifti_data_past_its_dims_is_refused_unless_allow_trailing() {
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<u8> = (0..4 * 3 * 2).map(|i| i as u8 * 3).collect();
    let mut longer = data.clone();
    longer.extend_from_slice(&[9u8; 10]);
    let nii = Nii::new(&[4, 3, 2], 2, 8);
    let allow = OpenOptions {
        allow_trailing: true,
        ..Default::default()
    };
    // Single file: 352 + 24 bytes needed, 10 more present.
    let p = write(dir.path(), "long.nii", &nii.file(&longer));
    let e = err_text(voltile_formats::nifti::open(&p, &OpenOptions::default()));
    assert!(
        e.contains("long.nii")
            && e.contains("file has 386 bytes")
            && e.contains("need 376")
            && e.contains("10 bytes of trailing data")
            && e.contains("allow_trailing"),
        "{e}"
    );
    let mut r = voltile_formats::nifti::open(&p, &allow).unwrap();
    assert_eq!(read_all(r.as_mut(), 2), data);
    // Gzip: found at the end of the stream, after the last slice.
    let p = write(dir.path(), "long.nii.gz", &gzip(&nii.file(&longer)));
    let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
    let mut first = vec![0u8; 12];
    r.read_slices(&mut first).unwrap();
    assert_eq!(first, data[..12]);
    let e = r.read_slices(&mut first).unwrap_err().to_string();
    assert!(
        e.contains("long.nii.gz")
            && e.contains("continues past the 376 bytes")
            && e.contains("allow_trailing"),
        "{e}"
    );
    let mut r = voltile_formats::nifti::open(&p, &allow).unwrap();
    assert_eq!(read_all(r.as_mut(), 1), data);
    // The exact size still opens without the option, plain and gzip.
    let p = write(dir.path(), "exact.nii.gz", &gzip(&nii.file(&data)));
    let mut r = voltile_formats::nifti::open(&p, &OpenOptions::default()).unwrap();
    assert_eq!(read_all(r.as_mut(), 2), data);
    // A .hdr / .img pair: the .img holds the extra bytes.
    let mut pair = Nii::new(&[4, 3, 2], 2, 8);
    pair.magic = *b"ni1\0";
    pair.vox_offset = 0.0;
    let hdr = write(dir.path(), "pair.hdr", &pair.header());
    write(dir.path(), "pair.img", &longer);
    let e = err_text(voltile_formats::nifti::open(&hdr, &OpenOptions::default()));
    assert!(
        e.contains("pair.img") && e.contains("file has 34 bytes") && e.contains("need 24"),
        "{e}"
    );
    let mut r = voltile_formats::nifti::open(&hdr, &allow).unwrap();
    assert_eq!(read_all(r.as_mut(), 2), data);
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

// -----------------------------------------------------------------------------------------------
// SEG-Y

/// IBM float bits for `v`, by repeated division (an implementation independent of the reader's).
fn to_ibm(v: f64) -> u32 {
    if v == 0.0 {
        return 0;
    }
    let sign = if v < 0.0 { 1u32 << 31 } else { 0 };
    let mut a = v.abs();
    let mut e = 64i32;
    while a >= 1.0 {
        a /= 16.0;
        e += 1;
    }
    while a < 1.0 / 16.0 {
        a *= 16.0;
        e -= 1;
    }
    let mut frac = (a * (1u64 << 24) as f64).round() as u32;
    if frac == 1 << 24 {
        frac >>= 4;
        e += 1;
    }
    sign | ((e as u32) << 24) | frac
}

/// Text to EBCDIC (letters, digits, brackets, colon; anything else becomes a space).
fn to_ebcdic(s: &str) -> Vec<u8> {
    s.bytes()
        .map(|c| match c {
            b'A'..=b'I' => 0xC1 + (c - b'A'),
            b'J'..=b'R' => 0xD1 + (c - b'J'),
            b'S'..=b'Z' => 0xE2 + (c - b'S'),
            b'a'..=b'i' => 0x81 + (c - b'a'),
            b'j'..=b'r' => 0x91 + (c - b'j'),
            b's'..=b'z' => 0xA2 + (c - b's'),
            b'0'..=b'9' => 0xF0 + (c - b'0'),
            b'(' => 0x4D,
            b')' => 0x5D,
            b':' => 0x7A,
            _ => 0x40,
        })
        .collect()
}

struct Trace {
    il: i32,
    xl: i32,
    samples: Vec<f64>,
    header_ns: u16,
    /// CDP X, Y (bytes 181-188) and the coordinate scalar (bytes 71-72).
    cdp: (i32, i32, i16),
}

struct SegyFile {
    ebcdic: bool,
    format: i16,
    ns: u16,
    interval_us: u16,
    traces_per_ensemble: i16,
    revision: u16,
    ext: Vec<String>,
    ext_count: i16,
    traces: Vec<Trace>,
}

impl SegyFile {
    fn new(format: i16, ns: u16) -> SegyFile {
        SegyFile {
            ebcdic: true,
            format,
            ns,
            interval_us: 4000,
            traces_per_ensemble: 0,
            revision: 0x0100,
            ext: Vec::new(),
            ext_count: 0,
            traces: Vec::new(),
        }
    }

    fn text_block(&self, s: &str) -> Vec<u8> {
        let mut t = format!("{s:<3200}");
        t.truncate(3200);
        if self.ebcdic {
            to_ebcdic(&t)
        } else {
            t.into_bytes()
        }
    }

    fn bytes(&self) -> Vec<u8> {
        let mut f = self.text_block("C 1 CLIENT VOLTILE TEST SURVEY");
        let mut bin = vec![0u8; 400];
        bin[12..14].copy_from_slice(&self.traces_per_ensemble.to_be_bytes());
        bin[16..18].copy_from_slice(&self.interval_us.to_be_bytes());
        bin[20..22].copy_from_slice(&self.ns.to_be_bytes());
        bin[24..26].copy_from_slice(&self.format.to_be_bytes());
        bin[300..302].copy_from_slice(&self.revision.to_be_bytes());
        bin[302..304].copy_from_slice(&1i16.to_be_bytes());
        bin[304..306].copy_from_slice(&self.ext_count.to_be_bytes());
        f.extend(bin);
        for e in &self.ext {
            f.extend(self.text_block(e));
        }
        for t in &self.traces {
            let mut th = vec![0u8; 240];
            th[70..72].copy_from_slice(&t.cdp.2.to_be_bytes());
            th[114..116].copy_from_slice(&t.header_ns.to_be_bytes());
            th[180..184].copy_from_slice(&t.cdp.0.to_be_bytes());
            th[184..188].copy_from_slice(&t.cdp.1.to_be_bytes());
            th[116..118].copy_from_slice(&self.interval_us.to_be_bytes());
            th[188..192].copy_from_slice(&t.il.to_be_bytes());
            th[192..196].copy_from_slice(&t.xl.to_be_bytes());
            f.extend(th);
            for &v in &t.samples {
                match self.format {
                    1 => f.extend(to_ibm(v).to_be_bytes()),
                    2 => f.extend((v as i32).to_be_bytes()),
                    3 => f.extend((v as i16).to_be_bytes()),
                    5 => f.extend((v as f32).to_be_bytes()),
                    8 => f.extend((v as i8).to_be_bytes()),
                    _ => unreachable!(),
                }
            }
        }
        f
    }

    fn add(&mut self, il: i32, xl: i32, samples: Vec<f64>) {
        let header_ns = self.ns;
        self.traces.push(Trace {
            il,
            xl,
            samples,
            header_ns,
            cdp: (0, 0, 0),
        });
    }
}

fn value(il: i32, xl: i32, s: usize) -> f64 {
    il as f64 * 10.0 + xl as f64 - s as f64 * 0.5
}

/// A regular survey: inlines 100, 102, 104; crosslines 10..=13; inline-sorted.
fn survey(format: i16, ns: u16) -> SegyFile {
    let mut f = SegyFile::new(format, ns);
    for il in [100, 102, 104] {
        for xl in 10..=13 {
            f.add(il, xl, (0..ns as usize).map(|s| value(il, xl, s)).collect());
        }
    }
    f
}

#[test]
fn ibm_float_exact_values() {
    use voltile_formats::segy::ibm_to_f32;
    assert_eq!(ibm_to_f32(0xC276_A000), -118.625);
    assert_eq!(ibm_to_f32(0x4264_0000), 100.0);
    for v in [1.0, -1.0, 0.5, 3.25, 1e-3, 123456.0, -0.15625, 1e20] {
        let got = ibm_to_f32(to_ibm(v));
        assert!((got as f64 - v).abs() <= v.abs() * 1e-6, "{v}: {got}");
    }
}

#[test]
fn segy_ibm_with_inline_crossline_headers() {
    let dir = tempfile::tempdir().unwrap();
    let s = survey(1, 6);
    let p = write(dir.path(), "ibm.sgy", &s.bytes());
    let info = voltile_formats::segy::inspect(&p, &OpenOptions::default()).unwrap();
    assert!(
        info.text.starts_with("C 1 CLIENT VOLTILE"),
        "{:?}",
        &info.text[..40]
    );
    assert_eq!(info.inlines, Some((100, 104, 2)));
    assert_eq!(info.crosslines, Some((10, 13, 1)));
    let mut r = voltile_formats::segy::open(&p, &OpenOptions::default()).unwrap();
    let h = r.header().clone();
    assert_eq!(h.dims, Dims::new(6, 4, 3));
    assert_eq!(h.voxel_type, VoxelType::F32);
    let v = as_f64(&read_all(r.as_mut(), 2), VoxelType::F32);
    for (zi, il) in [100, 102, 104].into_iter().enumerate() {
        for (yi, xl) in (10..=13).enumerate() {
            for x in 0..6 {
                assert_eq!(
                    v[h.dims.index(x, yi as u64, zi as u64)],
                    value(il, xl, x as usize)
                );
            }
        }
    }
}

#[test]
fn segy_ieee_and_ints_in_trace_order() {
    let dir = tempfile::tempdir().unwrap();
    for format in [5, 2, 3, 8] {
        let mut s = SegyFile::new(format, 4);
        s.ebcdic = false;
        s.traces_per_ensemble = 3;
        for t in 0..6 {
            s.add(0, 0, (0..4).map(|k| (t * 4 + k) as f64 - 7.0).collect());
        }
        let p = write(dir.path(), &format!("f{format}.segy"), &s.bytes());
        let mut r = voltile_formats::segy::open(&p, &OpenOptions::default()).unwrap();
        assert_eq!(r.header().dims, Dims::new(4, 3, 2), "format {format}");
        let v = as_f64(&read_all(r.as_mut(), 1), VoxelType::F32);
        assert_eq!(
            v,
            (0..24).map(|i| i as f64 - 7.0).collect::<Vec<_>>(),
            "format {format}"
        );
        // Dims from the options override: 6 traces as 1 × 6.
        let o = OpenOptions {
            dims: Some(Dims::new(4, 1, 6)),
            ..Default::default()
        };
        let r = voltile_formats::segy::open(&p, &o).unwrap();
        assert_eq!(r.header().dims, Dims::new(4, 1, 6));
        let o = OpenOptions {
            dims: Some(Dims::new(4, 4, 2)),
            ..Default::default()
        };
        assert!(err_text(voltile_formats::segy::open(&p, &o)).contains("6 traces"));
    }
    // No traces-per-ensemble: one inline of all traces.
    let mut s = SegyFile::new(5, 2);
    for t in 0..5 {
        s.add(0, 0, vec![t as f64, -(t as f64)]);
    }
    let p = write(dir.path(), "line.sgy", &s.bytes());
    let r = voltile_formats::segy::open(&p, &OpenOptions::default()).unwrap();
    assert_eq!(r.header().dims, Dims::new(2, 5, 1));
}

#[test]
fn segy_irregular_survey_fills_missing_traces_with_zero() {
    let dir = tempfile::tempdir().unwrap();
    // Crossline-sorted, with (102, 12) missing.
    let mut s = SegyFile::new(5, 3);
    for xl in 10..=13 {
        for il in [100, 102, 104] {
            if (il, xl) != (102, 12) {
                s.add(il, xl, (0..3).map(|k| value(il, xl, k)).collect());
            }
        }
    }
    let p = write(dir.path(), "irr.sgy", &s.bytes());
    let mut r = voltile_formats::segy::open(&p, &OpenOptions::default()).unwrap();
    let d = r.header().dims;
    assert_eq!(d, Dims::new(3, 4, 3));
    assert!(r.header().source.contains("1 missing"));
    let v = as_f64(&read_all(r.as_mut(), 3), VoxelType::F32);
    for (zi, il) in [100, 102, 104].into_iter().enumerate() {
        for (yi, xl) in (10..=13).enumerate() {
            for x in 0..3 {
                let want = if (il, xl) == (102, 12) {
                    0.0
                } else {
                    value(il, xl, x as usize)
                };
                assert_eq!(v[d.index(x, yi as u64, zi as u64)], want);
            }
        }
    }
}

#[test]
fn segy_extended_textual_headers() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = survey(5, 3);
    s.ext = vec!["EXTRA ONE".into(), "EXTRA TWO".into()];
    s.ext_count = 2;
    let p = write(dir.path(), "ext.sgy", &s.bytes());
    let info = voltile_formats::segy::inspect(&p, &OpenOptions::default()).unwrap();
    assert_eq!(info.data_start, 3600 + 6400);
    assert_eq!(info.dims, Dims::new(3, 4, 3));
    s.ext = vec!["EXTRA".into(), "((SEG: EndText))".into()];
    s.ext_count = -1;
    let p = write(dir.path(), "ext2.sgy", &s.bytes());
    let mut r = voltile_formats::segy::open(&p, &OpenOptions::default()).unwrap();
    let v = as_f64(&read_all(r.as_mut(), 3), VoxelType::F32);
    assert_eq!(v[0], value(100, 10, 0));
    assert_eq!(*v.last().unwrap(), value(104, 13, 2));
}

#[test]
fn segy_inconsistent_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let o = OpenOptions::default();
    // File size not a whole number of traces.
    let mut b = survey(1, 5).bytes();
    b.truncate(b.len() - 3);
    let p = write(dir.path(), "short.sgy", &b);
    let e = err_text(voltile_formats::segy::open(&p, &o));
    assert!(
        e.contains("short.sgy") && e.contains("whole number of traces"),
        "{e}"
    );
    // A size that fits neither the binary header's nor the trace headers' sample count.
    let mut s = survey(1, 5);
    for t in &mut s.traces {
        t.header_ns = 7;
    }
    let mut b = s.bytes();
    b.truncate(b.len() - 3);
    let p = write(dir.path(), "neither.sgy", &b);
    let e = err_text(voltile_formats::segy::open(&p, &o));
    assert!(
        e.contains("neither.sgy") && e.contains("whole number of traces"),
        "{e}"
    );
    // Unknown sample format.
    let mut b = survey(1, 5).bytes();
    b[3224..3226].copy_from_slice(&4i16.to_be_bytes());
    let p = write(dir.path(), "fmt.sgy", &b);
    assert!(err_text(voltile_formats::segy::open(&p, &o)).contains("format code"));
    // Too short for the headers.
    let p = write(dir.path(), "tiny.sgy", &[0u8; 1000]);
    assert!(err_text(voltile_formats::segy::open(&p, &o)).contains("3600"));
    // Duplicate positions: headers are not trusted, trace order is used.
    let mut s = survey(5, 2);
    s.traces[3].xl = 10;
    let p = write(dir.path(), "dup.sgy", &s.bytes());
    let r = voltile_formats::segy::open(&p, &o).unwrap();
    assert_eq!(r.header().dims, Dims::new(2, 12, 1));
}

/// Trace headers that disagree with the binary header, as in segyio's tutorial file: the file
/// size fits the binary header, so the file imports with a warning naming the first trace that
/// disagrees, and the values are those of the binary header's layout.
#[test]
fn segy_trace_headers_that_disagree_are_tolerated_when_the_size_fits() {
    let dir = tempfile::tempdir().unwrap();
    let o = OpenOptions::default();
    let mut s = survey(5, 6);
    for t in &mut s.traces[1..] {
        t.header_ns = 1500;
    }
    let p = write(dir.path(), "disagree.sgy", &s.bytes());
    let info = voltile_formats::segy::inspect(&p, &o).unwrap();
    assert_eq!(info.samples_per_trace, 6);
    assert_eq!(info.warnings.len(), 1, "{:?}", info.warnings);
    let w = &info.warnings[0];
    assert!(
        w.contains("11 of 12") && w.contains("trace 2") && w.contains("1500 samples"),
        "{w}"
    );
    let mut r = voltile_formats::segy::open(&p, &o).unwrap();
    assert!(
        r.header().source.contains("tolerated"),
        "{}",
        r.header().source
    );
    let h = r.header().clone();
    let v = as_f64(&read_all(r.as_mut(), 3), VoxelType::F32);
    for (zi, il) in [100, 102, 104].into_iter().enumerate() {
        for (yi, xl) in (10..=13).enumerate() {
            for x in 0..6 {
                let got = v[h.dims.index(x, yi as u64, zi as u64)];
                assert_eq!(got, value(il, xl, x as usize) as f32 as f64);
            }
        }
    }

    // The binary header's count does not fit the size, every trace header's does: read with
    // the trace headers' count, and say so.
    let mut s = survey(5, 4);
    s.ns = 9;
    let p = write(dir.path(), "binary-wrong.sgy", &s.bytes());
    let info = voltile_formats::segy::inspect(&p, &o).unwrap();
    assert_eq!(info.samples_per_trace, 4);
    assert!(
        info.warnings[0].contains("binary header says 9"),
        "{:?}",
        info.warnings
    );
}

/// Spacing from the trace coordinates: 25 m between crosslines and 12.5 m (scalar -10) between
/// inlines of a rotated grid, the 4 ms sample interval as the sample axis.
#[test]
fn segy_spacing_comes_from_the_trace_coordinates() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = survey(5, 3);
    s.interval_us = 4000;
    // The grid is rotated by 30°: crossline direction (cos, sin), inline direction (-sin, cos).
    let (c, sn) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    for t in &mut s.traces {
        let (ix, xx) = (((t.il - 100) / 2) as f64, (t.xl - 10) as f64);
        let x = 500_000.0 + xx * 25.0 * c - ix * 12.5 * sn;
        let y = 6_000_000.0 + xx * 25.0 * sn + ix * 12.5 * c;
        t.cdp = ((x * 10.0).round() as i32, (y * 10.0).round() as i32, -10);
    }
    let p = write(dir.path(), "coords.sgy", &s.bytes());
    let r = voltile_formats::segy::open(&p, &OpenOptions::default()).unwrap();
    let sp = r.header().spacing;
    assert_eq!(sp.x, 4.0);
    assert!((sp.y - 25.0).abs() < 0.1, "{sp:?}"); // coordinates rounded to 0.1
    assert!((sp.z - 12.5).abs() < 0.1, "{sp:?}");
    assert!(r.header().source.contains("trace coordinates"));
    // The orientation: samples down, crosslines along (cos, sin), inlines along (−sin, cos).
    let space = &r.header().space;
    let want = [[0.0, 0.0, -1.0], [c, sn, 0.0], [-sn, c, 0.0]];
    for a in 0..3 {
        for k in 0..3 {
            assert!(
                (space.directions[a][k] - want[a][k]).abs() < 0.01,
                "{space:?}"
            );
        }
    }
    assert!(
        (space.origin[0] - 500_000.0).abs() < 0.1 && (space.origin[1] - 6_000_000.0).abs() < 0.1
    );
    assert_eq!(space.units[0].as_deref(), Some("millisecond"));
    // Without coordinates: 1, 1, 1 as before.
    let p = write(dir.path(), "plain.sgy", &survey(5, 3).bytes());
    let r = voltile_formats::segy::open(&p, &OpenOptions::default()).unwrap();
    assert_eq!(r.header().spacing, voltile_core::Spacing::default());
}

/// A cube written by segyio (IBM floats, CDP coordinates with a scalar, 4 ms), with every trace
/// header claiming 1500 samples where the binary header and the file size say 50, as in the
/// file of segyio's tutorial: Voltile imports it with a warning, and reads what segyio reads.
#[test]
fn segyio_files_with_disagreeing_trace_headers_import() {
    let Some(py) = common::python_with("segyio, numpy", "segyio_interop") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let sgy = dir.path().join("tutorial.sgy");
    let cube = dir.path().join("cube.f32");
    let script = r#"
import sys, segyio, numpy as np
path, cube_path = sys.argv[1], sys.argv[2]
ilines, xlines, ns = [1, 2, 3, 4], [20, 21, 22, 23, 24], 50
spec = segyio.spec()
spec.format, spec.sorting = 1, 2
spec.iline, spec.xline = 189, 193
spec.samples, spec.ilines, spec.xlines = list(range(ns)), ilines, xlines
rng = np.random.default_rng(7)
data = rng.normal(size=(len(ilines), len(xlines), ns)).astype(np.float32)
with segyio.create(path, spec) as f:
    tr = 0
    for i, il in enumerate(ilines):
        for j, xl in enumerate(xlines):
            f.header[tr] = {
                segyio.su.iline: il, segyio.su.xline: xl,
                segyio.su.scalco: -100,
                segyio.su.cdpx: int(round((400000 + 25.0 * j) * 100)),
                segyio.su.cdpy: int(round((7000000 + 12.5 * i) * 100)),
                segyio.su.ns: 1500, segyio.su.dt: 4000,
            }
            f.trace[tr] = data[i, j]
            tr += 1
    f.bin.update(hns=ns, hdt=4000)
with segyio.open(path, ignore_geometry=False) as f:
    segyio.tools.cube(f).astype('<f4').tofile(cube_path)
"#;
    common::run_python(&py, script, &[&sgy, &cube]);
    let want: Vec<f64> = std::fs::read(&cube)
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
        .collect();
    let info = voltile_formats::segy::inspect(&sgy, &OpenOptions::default()).unwrap();
    assert_eq!(info.samples_per_trace, 50);
    assert!(
        info.warnings.len() == 1 && info.warnings[0].contains("trace 1"),
        "{:?}",
        info.warnings
    );
    let mut r = voltile_formats::segy::open(&sgy, &OpenOptions::default()).unwrap();
    assert_eq!(r.header().dims, Dims::new(50, 5, 4));
    let sp = r.header().spacing;
    assert!(
        sp.x == 4.0 && (sp.y - 25.0).abs() < 1e-9 && (sp.z - 12.5).abs() < 1e-9,
        "{sp:?}"
    );
    let got = as_f64(&read_all(r.as_mut(), 2), VoxelType::F32);
    assert_eq!(got, want);
}

/// The orientation nibabel writes: an oblique sform (which wins over the qform), and a file
/// with only a qform (a rotation and qfac = −1). Every voxel centre Voltile places must be
/// where nibabel's affine puts it.
#[test]
fn nibabel_orientations_place_voxels_where_nibabel_does() {
    let Some(py) = common::python_with("nibabel, numpy", "nibabel_orientation") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let script = r#"
import sys, json, nibabel as nib, numpy as np
out = sys.argv[1]
data = np.arange(4 * 3 * 2, dtype=np.int16).reshape((4, 3, 2), order='F')
t = np.deg2rad(20)
rot = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
sform = np.eye(4); sform[:3, :3] = rot @ np.diag([0.8, 0.9, 2.5]); sform[:3, 3] = [-90, 12.5, 40]
img = nib.Nifti1Image(data, sform)
img.header.set_xyzt_units('mm')
img.set_qform(np.diag([3.0, 3.0, 3.0, 1.0]), code=1)
img.set_sform(sform, code=2)
nib.save(img, out + '/sform.nii')
# Only a qform: a sagittal acquisition (x along anterior, y along -superior), z flipped.
q = np.array([[0, 0, -1.2, 10], [1.0, 0, 0, -20], [0, -1.1, 0, 30], [0, 0, 0, 1]])
img = nib.Nifti1Image(data, None)
img.set_qform(q, code=1)
img.set_sform(None, code=0)
nib.save(img, out + '/qform.nii')
res = {}
for name in ['sform', 'qform']:
    i = nib.load(out + '/' + name + '.nii')
    res[name] = i.affine.tolist()
print(json.dumps(res))
"#;
    let out = common::run_python(&py, script, &[dir.path()]);
    let affines: serde_json::Value = serde_json::from_slice(&out).unwrap();
    for name in ["sform", "qform"] {
        let a: Vec<Vec<f64>> = serde_json::from_value(affines[name].clone()).unwrap();
        let r = voltile_formats::open_reader(
            &dir.path().join(format!("{name}.nii")),
            &OpenOptions::default(),
        )
        .unwrap();
        let h = r.header();
        assert_eq!(h.space.frame, voltile_core::Frame::Ras, "{name}");
        for idx in [
            [0.0, 0.0, 0.0],
            [3.0, 0.0, 0.0],
            [0.0, 2.0, 1.0],
            [3.0, 2.0, 1.0],
        ] {
            let want: Vec<f64> = (0..3)
                .map(|c| a[c][3] + (0..3).map(|k| a[c][k] * idx[k]).sum::<f64>())
                .collect();
            let got = h.space.to_physical(h.spacing, idx);
            for c in 0..3 {
                assert!(
                    (got[c] - want[c]).abs() < 1e-4,
                    "{name} voxel {idx:?}: {got:?}, nibabel {want:?}"
                );
            }
        }
        assert!(h.source.contains(name), "{}", h.source);
    }
}

// -----------------------------------------------------------------------------------------------
// TIFF stacks

use tiff::encoder::{Compression, TiffEncoder, colortype};

fn page_u8(w: u32, h: u32, z: u32) -> Vec<u8> {
    (0..w * h).map(|i| (i * 7 + z * 31) as u8).collect()
}
fn page_u16(w: u32, h: u32, z: u32) -> Vec<u16> {
    (0..w * h).map(|i| (i * 1001 + z * 7919) as u16).collect()
}
fn page_f32(w: u32, h: u32, z: u32) -> Vec<f32> {
    (0..w * h)
        .map(|i| i as f32 * 0.25 - z as f32 * 3.5)
        .collect()
}

fn native<T: bytemuck::Pod>(pages: &[Vec<T>]) -> Vec<u8> {
    pages
        .iter()
        .flat_map(|p| bytemuck::cast_slice::<T, u8>(p).to_vec())
        .collect()
}

#[test]
fn tiff_multipage_u8_u16_f32() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h, n) = (13u32, 7u32, 5u32);
    // u8, LZW-compressed.
    let p = dir.path().join("s8.tif");
    let mut e = TiffEncoder::new(std::fs::File::create(&p).unwrap())
        .unwrap()
        .with_compression(Compression::Lzw);
    let pages: Vec<Vec<u8>> = (0..n).map(|z| page_u8(w, h, z)).collect();
    for pg in &pages {
        e.write_image::<colortype::Gray8>(w, h, pg).unwrap();
    }
    drop(e);
    let mut r = voltile_formats::tiff_stack::open(&p, &OpenOptions::default()).unwrap();
    assert_eq!(r.header().dims, Dims::new(13, 7, 5));
    assert_eq!(r.header().voxel_type, VoxelType::U8);
    assert_eq!(read_all(r.as_mut(), 2), native(&pages));

    // u16 and f32, uncompressed, read one slice at a time and all at once.
    let p16 = dir.path().join("s16.tiff");
    let mut e = TiffEncoder::new(std::fs::File::create(&p16).unwrap()).unwrap();
    let pages16: Vec<Vec<u16>> = (0..n).map(|z| page_u16(w, h, z)).collect();
    for pg in &pages16 {
        e.write_image::<colortype::Gray16>(w, h, pg).unwrap();
    }
    drop(e);
    let pf = dir.path().join("sf.tif");
    let mut e = TiffEncoder::new(std::fs::File::create(&pf).unwrap()).unwrap();
    let pagesf: Vec<Vec<f32>> = (0..n).map(|z| page_f32(w, h, z)).collect();
    for pg in &pagesf {
        e.write_image::<colortype::Gray32Float>(w, h, pg).unwrap();
    }
    drop(e);
    for per in [1, 5] {
        let mut r = voltile_formats::tiff_stack::open(&p16, &OpenOptions::default()).unwrap();
        assert_eq!(r.header().voxel_type, VoxelType::U16);
        assert_eq!(read_all(r.as_mut(), per), native(&pages16));
        let o = OpenOptions {
            spacing: Some(Spacing {
                x: 0.5,
                y: 0.5,
                z: 2.0,
            }),
            ..Default::default()
        };
        let mut r = voltile_formats::tiff_stack::open(&pf, &o).unwrap();
        assert_eq!(r.header().voxel_type, VoxelType::F32);
        assert_eq!(
            r.header().spacing,
            Spacing {
                x: 0.5,
                y: 0.5,
                z: 2.0
            }
        );
        assert_eq!(read_all(r.as_mut(), per), native(&pagesf));
    }
}

#[test]
fn tiff_directory_in_natural_order_and_file_list() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (9u32, 4u32);
    // Names that sort differently by bytes and naturally: slice_2 < slice_10.
    let order = [1u32, 2, 3, 10, 11, 20];
    for &k in &order {
        let p = dir.path().join(format!("slice_{k}.TIF"));
        let mut e = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
        e.write_image::<colortype::Gray16>(w, h, &page_u16(w, h, k))
            .unwrap();
    }
    std::fs::write(dir.path().join("notes.txt"), b"not a slice").unwrap();
    let mut r = voltile_formats::tiff_stack::open(dir.path(), &OpenOptions::default()).unwrap();
    assert_eq!(r.header().dims, Dims::new(9, 4, 6));
    let want: Vec<Vec<u16>> = order.iter().map(|&k| page_u16(w, h, k)).collect();
    assert_eq!(read_all(r.as_mut(), 4), native(&want));

    // An explicit list keeps the order given.
    let list: Vec<PathBuf> = [20u32, 1, 3]
        .iter()
        .map(|k| dir.path().join(format!("slice_{k}.TIF")))
        .collect();
    let mut r = voltile_formats::tiff_stack::open_files(&list, &OpenOptions::default()).unwrap();
    let want: Vec<Vec<u16>> = [20u32, 1, 3].iter().map(|&k| page_u16(w, h, k)).collect();
    assert_eq!(read_all(r.as_mut(), 1), native(&want));
}

#[test]
fn tiff_mismatched_pages_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    // A page of another size inside one file.
    let p = dir.path().join("mixed.tif");
    let mut e = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
    e.write_image::<colortype::Gray8>(8, 8, &page_u8(8, 8, 0))
        .unwrap();
    e.write_image::<colortype::Gray8>(8, 8, &page_u8(8, 8, 1))
        .unwrap();
    e.write_image::<colortype::Gray8>(8, 6, &page_u8(8, 6, 2))
        .unwrap();
    drop(e);
    let e = err_text(voltile_formats::tiff_stack::open(
        &p,
        &OpenOptions::default(),
    ));
    assert!(
        e.contains("mixed.tif") && e.contains("page 3") && e.contains("8×6"),
        "{e}"
    );

    // Files of different types in a directory.
    let d2 = dir.path().join("stack");
    std::fs::create_dir(&d2).unwrap();
    let mut e = TiffEncoder::new(std::fs::File::create(d2.join("a1.tif")).unwrap()).unwrap();
    e.write_image::<colortype::Gray8>(4, 4, &page_u8(4, 4, 0))
        .unwrap();
    drop(e);
    let mut e = TiffEncoder::new(std::fs::File::create(d2.join("a2.tif")).unwrap()).unwrap();
    e.write_image::<colortype::Gray16>(4, 4, &page_u16(4, 4, 0))
        .unwrap();
    drop(e);
    let e = err_text(voltile_formats::tiff_stack::open(
        &d2,
        &OpenOptions::default(),
    ));
    assert!(
        e.contains("a2.tif") && e.contains("u16") && e.contains("u8"),
        "{e}"
    );

    // RGB is refused; an empty directory and a non-TIFF file are errors.
    let p = dir.path().join("rgb.tif");
    let mut e = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
    e.write_image::<colortype::RGB8>(2, 2, &[0u8; 12]).unwrap();
    drop(e);
    assert!(
        err_text(voltile_formats::tiff_stack::open(
            &p,
            &OpenOptions::default()
        ))
        .contains("grayscale")
    );
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    assert!(
        err_text(voltile_formats::tiff_stack::open(
            &empty,
            &OpenOptions::default()
        ))
        .contains("no .tif")
    );
    let junk = write(dir.path(), "junk.tif", b"hello, not a tiff");
    assert!(
        err_text(voltile_formats::tiff_stack::open(
            &junk,
            &OpenOptions::default()
        ))
        .contains("junk.tif")
    );
}

// -----------------------------------------------------------------------------------------------
// Corrupted files: errors, never panics.

type OpenFn =
    fn(&Path, &OpenOptions) -> Result<Box<dyn VolumeReader>, voltile_formats::FormatError>;

/// Opens and reads `bytes` as a file; any error is fine, a panic fails the test.
fn open_and_drain(dir: &Path, name: &str, bytes: &[u8], open: OpenFn) {
    let p = write(dir, name, bytes);
    if let Ok(mut r) = open(&p, &OpenOptions::default()) {
        let h = r.header().clone();
        let sb = h.slice_bytes();
        if sb == 0 || sb > 1 << 24 {
            return;
        }
        let mut buf = vec![0u8; sb];
        for _ in 0..(h.dims.z * h.time_steps).min(64) {
            if r.read_slices(&mut buf).is_err() {
                break;
            }
        }
    }
}

#[test]
fn corrupted_headers_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let mut seed = 0x1234_5678_9abc_def0u64;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let nii = Nii::new(&[4, 3, 2, 2], 4, 16).file(&[1u8; 4 * 3 * 2 * 2 * 2]);
    let sgy = survey(1, 4).bytes();
    let tif = {
        let p = dir.path().join("base.tif");
        let mut e = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
        e.write_image::<colortype::Gray16>(5, 3, &page_u16(5, 3, 0))
            .unwrap();
        e.write_image::<colortype::Gray16>(5, 3, &page_u16(5, 3, 1))
            .unwrap();
        drop(e);
        std::fs::read(&p).unwrap()
    };
    let interesting = [0u8, 1, 0x7f, 0x80, 0xff];
    for round in 0..300 {
        for (base, name, limit, open) in [
            (
                &nii,
                "c.nii",
                352usize,
                voltile_formats::nifti::open as OpenFn,
            ),
            (
                &sgy,
                "c.sgy",
                3600 + 240,
                voltile_formats::segy::open as OpenFn,
            ),
            (
                &tif,
                "c.tif",
                tif.len(),
                voltile_formats::tiff_stack::open as OpenFn,
            ),
        ] {
            let mut b = base.clone();
            for _ in 0..1 + round % 4 {
                let pos = (next() as usize) % limit.min(b.len());
                let v = next();
                b[pos] = if v & 1 == 0 {
                    interesting[(v >> 1) as usize % 5]
                } else {
                    (v >> 8) as u8
                };
            }
            if round % 7 == 0 {
                b.truncate((next() as usize) % b.len());
            }
            open_and_drain(dir.path(), name, &b, open);
        }
    }
}

#[test]
fn nifti_huge_vox_offset_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut nii = Nii::new(&[2, 2, 2], 2, 8);
    nii.vox_offset = 3.0e38;
    let mut f = nii.header();
    f.extend_from_slice(&[0u8; 12]);
    let p = write(dir.path(), "big.nii", &f);
    assert!(
        err_text(voltile_formats::nifti::open(&p, &OpenOptions::default())).contains("big.nii")
    );
}

#[test]
fn open_reader_dispatches_to_these_readers() {
    let dir = tempfile::tempdir().unwrap();
    let o = OpenOptions::default();
    let data: Vec<u8> = (0..4 * 3 * 2).map(|i| i as u8).collect();
    let nii = Nii::new(&[4, 3, 2], 2, 8).file(&data);
    write(dir.path(), "a.nii", &nii);
    write(dir.path(), "b.nii.gz", &gzip(&nii));
    write(dir.path(), "noext", &nii);
    for name in ["a.nii", "b.nii.gz", "noext"] {
        let mut r = voltile_formats::open_reader(&dir.path().join(name), &o).unwrap();
        assert_eq!(read_all(r.as_mut(), 2), data, "{name}");
    }
    write(dir.path(), "s.segy", &survey(5, 3).bytes());
    let r = voltile_formats::open_reader(&dir.path().join("s.segy"), &o).unwrap();
    assert_eq!(r.header().dims, Dims::new(3, 4, 3));
    let stack = dir.path().join("stack");
    std::fs::create_dir(&stack).unwrap();
    for k in 0..3 {
        let mut e =
            TiffEncoder::new(std::fs::File::create(stack.join(format!("z{k}.tif"))).unwrap())
                .unwrap();
        e.write_image::<colortype::Gray8>(6, 5, &page_u8(6, 5, k))
            .unwrap();
    }
    let r = voltile_formats::open_reader(&stack, &o).unwrap();
    assert_eq!(r.header().dims, Dims::new(6, 5, 3));
}

/// Speed probe (run with `--release -- --ignored --nocapture`): 256³ reads in 16-slice slabs.
#[test]
#[ignore]
fn speed_readers_256() {
    let dir = tempfile::tempdir().unwrap();
    let n = 256usize;
    let o = OpenOptions::default();
    let time = |label: &str, p: &Path, open: OpenFn| {
        let mut best = f64::MAX;
        let mut out_bytes = 0u64;
        for _ in 0..3 {
            let t0 = std::time::Instant::now();
            let mut r = open(p, &o).unwrap();
            let sb = r.header().slice_bytes();
            out_bytes = r.header().step_bytes();
            let mut buf = vec![0u8; sb * 16];
            for _ in 0..r.header().dims.z / 16 {
                r.read_slices(&mut buf).unwrap();
            }
            best = best.min(t0.elapsed().as_secs_f64());
        }
        let file_mb = std::fs::metadata(p).unwrap().len() as f64 / 1e6;
        let out_mb = out_bytes as f64 / 1e6;
        println!(
            "{label}: {file_mb:.0} MB file, best of 3 {best:.3} s ({:.0} MB/s of output)",
            out_mb / best
        );
    };
    let vals: Vec<u16> = (0..n * n * n).map(|i| (i % 4093) as u16).collect();
    let nii = Nii::new(&[n as i16, n as i16, n as i16], 512, 16);
    let p = write(dir.path(), "v.nii", &nii.file(&encode(&vals, false)));
    time(
        "NIfTI 256³ u16 little-endian",
        &p,
        voltile_formats::nifti::open,
    );
    let mut nb = Nii::new(&[n as i16, n as i16, n as i16], 512, 16);
    nb.big = true;
    let p = write(dir.path(), "vb.nii", &nb.file(&encode(&vals, true)));
    time(
        "NIfTI 256³ u16 big-endian",
        &p,
        voltile_formats::nifti::open,
    );
    // gzip of a noisy seismic field (the periodic ramp would inflate unrealistically fast).
    let spec = voltile_formats::synth::SynthSpec::new(
        voltile_formats::synth::SynthKind::Seismic,
        Dims::new(n as u64, n as u64, n as u64),
        VoxelType::U16,
    );
    let mut g = voltile_formats::synth::generator(&spec).unwrap();
    let seismic = read_all(g.as_mut(), 32);
    let p = write(dir.path(), "v.nii.gz", &gzip(&nii.file(&seismic)));
    time("NIfTI 256³ u16 gzip", &p, voltile_formats::nifti::open);
    let mut s = SegyFile::new(1, n as u16);
    for il in 0..n as i32 {
        for xl in 0..n as i32 {
            s.add(
                il + 1,
                xl + 1,
                (0..n).map(|k| (k as f64 - 100.0) * 0.5).collect(),
            );
        }
    }
    let p = write(dir.path(), "v.sgy", &s.bytes());
    time(
        "SEG-Y 256×256 traces × 256 IBM samples",
        &p,
        voltile_formats::segy::open,
    );
    let p = dir.path().join("v.tif");
    let mut e = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
    for z in 0..n {
        e.write_image::<colortype::Gray16>(n as u32, n as u32, &vals[z * n * n..(z + 1) * n * n])
            .unwrap();
    }
    drop(e);
    time(
        "TIFF 256 pages 256×256 u16",
        &p,
        voltile_formats::tiff_stack::open,
    );
}
