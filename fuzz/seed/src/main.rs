//! Writes the seed corpora of the fuzz targets into `fuzz/corpus/<target>/`: small valid files
//! made by the project's own writers (raw, gzip, RLE, NRRD) and synthetic generators, the `tiff`
//! crate's encoder, NIfTI-1 and SEG-Y files laid out field by field, Zarr metadata, transfer
//! functions from the presets, scene events and encoded frame / region messages, DICOM series
//! written with `dicom-object` (slices joined by the `dicom` target's separator) and the wall
//! files of `docs/walls/` with a few variants.
//!
//! Run from the repository root: `cargo run --manifest-path fuzz/Cargo.toml -p voltile-fuzz-seed`
//! (`scripts/fuzz.sh --seeds` does). Output is deterministic; the corpus stays a few hundred KiB.

use std::io::Write;
use std::path::PathBuf;
use voltile_core::{Dims, Endian, Region, Spacing, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_formats::{FileFormat, VolumeHeader, WriteOptions, create_writer};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> Res<()> {
    let root = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "fuzz/corpus".into()),
    );
    let mut seeds = Seeds {
        root,
        scratch: std::env::temp_dir().join(format!("voltile-seed-{}", std::process::id())),
        count: 0,
        bytes: 0,
    };
    std::fs::create_dir_all(&seeds.scratch)?;
    headerless(&mut seeds)?;
    nrrd(&mut seeds)?;
    nifti(&mut seeds)?;
    tiff(&mut seeds)?;
    segy(&mut seeds)?;
    zarr(&mut seeds)?;
    tf_json(&mut seeds)?;
    scene_events(&mut seeds)?;
    frame_region(&mut seeds)?;
    dicom(&mut seeds)?;
    wall_toml(&mut seeds)?;
    let refused = check_file_seeds(&seeds)?;
    let _ = std::fs::remove_dir_all(&seeds.scratch);
    println!(
        "wrote {} seeds, {} bytes, under {}",
        seeds.count,
        seeds.bytes,
        seeds.root.display()
    );
    if refused > 0 {
        return Err(format!("{refused} file seeds are refused by their reader").into());
    }
    Ok(())
}

/// Opens every file seed the way its fuzz target does and reads it whole; prints and counts
/// the ones the reader refuses (a seed should be a valid file).
fn check_file_seeds(s: &Seeds) -> Res<usize> {
    use voltile_formats::{OpenOptions, open_reader};
    let mut refused = 0;
    for target in [
        "raw", "gzip", "rle", "nrrd", "nifti", "tiff", "segy", "dicom", "dicom_zip",
    ] {
        let mut names: Vec<_> = std::fs::read_dir(s.root.join(target))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        names.sort();
        for seed in names {
            let data = std::fs::read(&seed)?;
            let dir = s.scratch.join("check");
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir)?;
            let put = |name: &str, b: &[u8]| -> Res<PathBuf> {
                let p = dir.join(name);
                std::fs::write(&p, b)?;
                Ok(p)
            };
            let mut opts = OpenOptions::default();
            let path = match target {
                "raw" | "gzip" | "rle" => {
                    let (h, rest) = data.split_at(6);
                    let d = |b: u8| (b % 16) as u64 + 1;
                    opts.dims = Some(Dims::new(d(h[0]), d(h[1]), d(h[2])));
                    opts.voxel_type = Some(VoxelType::ALL[h[3] as usize % 8]);
                    opts.endian = Some(if h[4] & 1 == 0 {
                        Endian::Little
                    } else {
                        Endian::Big
                    });
                    opts.header_bytes = (h[5] % 8) as u64;
                    let ext = match target {
                        "raw" => "raw",
                        "gzip" => "gz",
                        _ => "rle",
                    };
                    put(&format!("v.{ext}"), rest)?
                }
                "nrrd" => {
                    let body = data
                        .windows(2)
                        .position(|w| w == b"\n\n")
                        .map_or(&data[..], |i| &data[i + 2..]);
                    put("v.raw", body)?;
                    put("v.nrrd", &data)?
                }
                "nifti" if data[0] & 1 == 1 => {
                    let (h, img) = data[1..].split_at(348.min(data.len() - 1));
                    put("v.img", img)?;
                    put("v.hdr", h)?
                }
                "nifti" => put("v.nii", &data[1..])?,
                "tiff" => put("v.tif", &data)?,
                "dicom" => {
                    let sep: &[u8] = b"--voltile-next-file--";
                    let series = dir.join("series");
                    std::fs::create_dir_all(&series)?;
                    let mut rest = &data[..];
                    for i in 0.. {
                        let cut = rest
                            .windows(sep.len())
                            .position(|w| w == sep)
                            .unwrap_or(rest.len());
                        std::fs::write(series.join(format!("s{i}.dcm")), &rest[..cut])?;
                        if cut == rest.len() {
                            break;
                        }
                        rest = &rest[cut + sep.len()..];
                    }
                    series
                }
                "dicom_zip" => put("series.zip", &data)?,
                _ => put("v.sgy", &data)?,
            };
            let result = open_reader(&path, &opts).and_then(|mut r| {
                let h = r.header().clone();
                let mut buf = vec![0u8; h.slice_bytes()];
                for _ in 0..h.dims.z * h.time_steps {
                    r.read_slices(&mut buf)?;
                }
                Ok(h)
            });
            match result {
                Ok(h) => println!(
                    "{target}/{}: {} {} × {} steps",
                    seed.file_name()
                        .map(|n| n.to_string_lossy())
                        .unwrap_or_default(),
                    h.dims,
                    h.voxel_type,
                    h.time_steps
                ),
                Err(e) => {
                    refused += 1;
                    println!("{target}/{}: REFUSED: {e}", seed.display());
                }
            }
        }
    }
    Ok(refused)
}

struct Seeds {
    root: PathBuf,
    scratch: PathBuf,
    count: usize,
    bytes: usize,
}

impl Seeds {
    fn put(&mut self, target: &str, name: &str, bytes: &[u8]) -> Res<()> {
        let dir = self.root.join(target);
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join(name), bytes)?;
        self.count += 1;
        self.bytes += bytes.len();
        Ok(())
    }

    /// Writes a synthetic volume with the project's writer for `file` and returns its bytes
    /// (and, for a detached NRRD, the data file's).
    fn written(&self, file: &str, spec: &SynthSpec, opts: &WriteOptions) -> Res<Vec<u8>> {
        let path = self.scratch.join(file);
        let mut src = generator(spec)?;
        let header = VolumeHeader {
            spacing: Spacing {
                x: 1.0,
                y: 0.5,
                z: 2.0,
            },
            ..src.header().clone()
        };
        let mut w = create_writer(&path, &header, opts)?;
        let mut buf = vec![0u8; header.slice_bytes()];
        for _ in 0..header.dims.z * header.time_steps {
            src.read_slices(&mut buf)?;
            w.write_slices(&buf)?;
        }
        w.finish()?;
        Ok(std::fs::read(&path)?)
    }
}

fn spec(kind: SynthKind, dims: Dims, vt: VoxelType, steps: u64) -> SynthSpec {
    SynthSpec {
        steps,
        ..SynthSpec::new(kind, dims, vt)
    }
}

/// The 6 option bytes the headerless targets decode (`voltile_fuzz::headerless_opts`).
fn prefix(dims: Dims, vt: VoxelType, endian: Endian, header_bytes: u8) -> Vec<u8> {
    let t = VoxelType::ALL.iter().position(|&v| v == vt).unwrap_or(0) as u8;
    vec![
        (dims.x - 1) as u8,
        (dims.y - 1) as u8,
        (dims.z - 1) as u8,
        t,
        u8::from(endian == Endian::Big),
        header_bytes,
    ]
}

fn headerless(s: &mut Seeds) -> Res<()> {
    let cases = [
        ("u8", Dims::new(4, 3, 2), VoxelType::U8, Endian::Little),
        ("u16be", Dims::new(3, 2, 2), VoxelType::U16, Endian::Big),
        ("f32", Dims::new(5, 2, 3), VoxelType::F32, Endian::Little),
        ("f64be", Dims::new(2, 2, 2), VoxelType::F64, Endian::Big),
        ("i16", Dims::new(16, 16, 4), VoxelType::I16, Endian::Little),
    ];
    for (target, ext, format) in [
        ("raw", "raw", FileFormat::Raw),
        ("gzip", "gz", FileFormat::RawGzip),
        ("rle", "rle", FileFormat::Rle),
    ] {
        for (name, dims, vt, endian) in cases {
            let opts = WriteOptions {
                format: Some(format),
                endian: Some(endian),
            };
            let file = s.written(
                &format!("{name}.{ext}"),
                &spec(SynthKind::Blobs, dims, vt, 1),
                &opts,
            )?;
            let mut input = prefix(dims, vt, endian, 0);
            input.extend_from_slice(&file);
            s.put(target, &format!("{name}.{ext}"), &input)?;
        }
    }
    // Header bytes to skip (raw: before the samples; gzip / RLE: of the decoded stream).
    let dims = Dims::new(3, 3, 1);
    let mut raw = prefix(dims, VoxelType::U8, Endian::Little, 3);
    raw.extend_from_slice(b"HDR");
    raw.extend((0u8..9).map(|v| v * 20));
    s.put("raw", "header_bytes.raw", &raw)?;
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&raw[6..])?; // the decoded stream: 3 header bytes, then 9 samples
    let mut input = prefix(dims, VoxelType::U8, Endian::Little, 3);
    input.extend(gz.finish()?);
    s.put("gzip", "header_bytes.gz", &input)?;
    let mut rle = prefix(dims, VoxelType::U8, Endian::Little, 3);
    rle.extend_from_slice(&voltile_formats::rle::container_header(12));
    voltile_formats::rle::packbits_encode(&raw[6..], &mut rle);
    s.put("rle", "header_bytes.rle", &rle)?;
    Ok(())
}

fn nrrd(s: &mut Seeds) -> Res<()> {
    let raw = WriteOptions {
        format: Some(FileFormat::Nrrd),
        endian: Some(Endian::Little),
    };
    let big = WriteOptions {
        format: Some(FileFormat::Nrrd),
        endian: Some(Endian::Big),
    };
    let gz = WriteOptions {
        format: Some(FileFormat::RawGzip),
        endian: Some(Endian::Little),
    };
    let d = Dims::new(4, 3, 2);
    let cases = [
        (
            "u8.nrrd",
            spec(SynthKind::Sphere, d, VoxelType::U8, 1),
            &raw,
        ),
        (
            "u16be.nrrd",
            spec(SynthKind::Wave, d, VoxelType::U16, 1),
            &big,
        ),
        (
            "f32gz.nrrd",
            spec(SynthKind::Blobs, d, VoxelType::F32, 1),
            &gz,
        ),
        (
            "i16_4d.nrrd",
            spec(SynthKind::Seismic, d, VoxelType::I16, 3),
            &raw,
        ),
    ];
    for (name, sp, opts) in cases {
        let f = s.written(name, &sp, opts)?;
        s.put("nrrd", name, &f)?;
    }
    // Hand-written headers for the fields the writer does not use.
    let samples: Vec<u8> = (0..2 * 4 * 3 * 2).map(|i| i as u8).collect();
    let mut interleaved = b"NRRD0005\n# time first, interleaved\ntype: uchar\ndimension: 4\nsizes: 2 4 3 2\nkinds: time domain domain domain\nspace directions: none (1,0,0) (0,1.5,0) (0,0,2)\nspace origin: (0,0,0)\nencoding: raw\nbyte skip: -1\nkey:=value\n\n".to_vec();
    interleaved.extend_from_slice(&samples);
    s.put("nrrd", "interleaved.nrrd", &interleaved)?;
    let mut detached = b"NRRD0004\ntype: unsigned short\ndimension: 3\nsizes: 2 3 2\nendian: big\nencoding: raw\nline skip: 1\nbyte skip: 2\ndata file: v.raw\n\n".to_vec();
    detached.extend_from_slice(b"a line to skip\nXX");
    detached.extend((0..12u16).flat_map(|v| (v * 300).to_be_bytes()));
    s.put("nrrd", "detached.nhdr", &detached)?;
    Ok(())
}

/// A NIfTI-1 header laid out field by field (the reader's test does the same).
struct Nii {
    big: bool,
    dim: Vec<i16>,
    datatype: i16,
    vox_offset: f32,
    slope: f32,
    inter: f32,
    units: u8,
    magic: [u8; 4],
}

impl Nii {
    fn header(&self) -> Vec<u8> {
        let mut h = vec![0u8; 348];
        let big = self.big;
        let put = |h: &mut Vec<u8>, o: usize, b: &[u8]| {
            let mut b = b.to_vec();
            if big {
                b.reverse();
            }
            h[o..o + b.len()].copy_from_slice(&b);
        };
        put(&mut h, 0, &348i32.to_le_bytes());
        put(&mut h, 40, &(self.dim.len() as i16).to_le_bytes());
        for (i, d) in self.dim.iter().enumerate() {
            put(&mut h, 42 + 2 * i, &d.to_le_bytes());
        }
        let bits = match self.datatype {
            2 | 256 => 8i16,
            4 | 512 => 16,
            8 | 16 | 768 => 32,
            _ => 64,
        };
        put(&mut h, 70, &self.datatype.to_le_bytes());
        put(&mut h, 72, &bits.to_le_bytes());
        for (i, p) in [1.0f32, 0.5, 0.75, 2.0, 1.5, 0.0, 0.0, 0.0]
            .iter()
            .enumerate()
        {
            put(&mut h, 76 + 4 * i, &p.to_le_bytes());
        }
        put(&mut h, 108, &self.vox_offset.to_le_bytes());
        put(&mut h, 112, &self.slope.to_le_bytes());
        put(&mut h, 116, &self.inter.to_le_bytes());
        h[123] = self.units;
        h[344..348].copy_from_slice(&self.magic);
        h
    }
}

fn nifti(s: &mut Seeds) -> Res<()> {
    let base = Nii {
        big: false,
        dim: vec![4, 3, 2],
        datatype: 2,
        vox_offset: 352.0,
        slope: 0.0,
        inter: 0.0,
        units: 2,
        magic: *b"n+1\0",
    };
    let single = |n: &Nii, data: &[u8]| {
        let mut f = vec![0u8]; // mode byte: single file
        f.extend(n.header());
        f.resize(1 + n.vox_offset as usize, 0);
        f.extend_from_slice(data);
        f
    };
    let u8s: Vec<u8> = (0..24).map(|i| i as u8 * 10).collect();
    s.put("nifti", "u8.nii", &single(&base, &u8s))?;
    let be4d = Nii {
        big: true,
        dim: vec![3, 2, 2, 2],
        datatype: 4,
        units: 2 | 8,
        ..base
    };
    let i16s: Vec<u8> = (0..24i16)
        .flat_map(|v| (v * 100 - 900).to_be_bytes())
        .collect();
    s.put("nifti", "i16be_4d.nii", &single(&be4d, &i16s))?;
    let scaled = Nii {
        dim: vec![2, 2, 2],
        datatype: 512,
        slope: 0.5,
        inter: -3.0,
        ..base
    };
    let u16s: Vec<u8> = (0..8u16).flat_map(|v| (v * 1000).to_le_bytes()).collect();
    s.put("nifti", "u16_scaled.nii", &single(&scaled, &u16s))?;
    let f64s = Nii {
        dim: vec![2, 1, 2],
        datatype: 64,
        ..base
    };
    let f: Vec<u8> = [1.5f64, -2.0, 3.25, 1e10]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    s.put("nifti", "f64.nii", &single(&f64s, &f))?;
    // gzip: the whole .nii compressed.
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&single(&base, &u8s)[1..])?;
    let mut input = vec![0u8];
    input.extend(gz.finish()?);
    s.put("nifti", "u8.nii.gz", &input)?;
    // A .hdr / .img pair (mode byte 1: 348 header bytes, then the .img).
    let pair = Nii {
        vox_offset: 0.0,
        magic: *b"ni1\0",
        datatype: 16,
        ..base
    };
    let mut input = vec![1u8];
    input.extend(pair.header());
    input.extend((0..24).flat_map(|i| (i as f32 * 0.25).to_le_bytes()));
    s.put("nifti", "f32_pair.hdr", &input)?;
    Ok(())
}

fn tiff(s: &mut Seeds) -> Res<()> {
    use std::io::Cursor;
    use tiff::encoder::{Compression, DeflateLevel, TiffEncoder, colortype};
    let (w, h) = (7u32, 5u32);
    let px = |z: u32| -> Vec<u32> { (0..w * h).map(|i| (i * 37 + z * 101) % 251).collect() };
    let u8p = |z| px(z).iter().map(|&v| v as u8).collect::<Vec<u8>>();
    let u16p = |z| {
        px(z)
            .iter()
            .map(|&v| (v * 250) as u16)
            .collect::<Vec<u16>>()
    };
    let i16p = |z| px(z).iter().map(|&v| v as i16 - 120).collect::<Vec<i16>>();
    let f32p = |z| px(z).iter().map(|&v| v as f32 * 0.5).collect::<Vec<f32>>();
    let f64p = |z| {
        px(z)
            .iter()
            .map(|&v| v as f64 * -0.25)
            .collect::<Vec<f64>>()
    };

    let mut c = Cursor::new(Vec::new());
    let mut e = TiffEncoder::new(&mut c)?.with_compression(Compression::Lzw);
    for z in 0..3 {
        e.write_image::<colortype::Gray8>(w, h, &u8p(z))?;
    }
    drop(e);
    s.put("tiff", "u8_lzw_3pages.tif", c.get_ref())?;

    let mut c = Cursor::new(Vec::new());
    let mut e = TiffEncoder::new(&mut c)?;
    for z in 0..2 {
        e.write_image::<colortype::Gray16>(w, h, &u16p(z))?;
    }
    drop(e);
    s.put("tiff", "u16_2pages.tif", c.get_ref())?;

    let mut c = Cursor::new(Vec::new());
    let mut e = TiffEncoder::new(&mut c)?.with_compression(Compression::Packbits);
    e.write_image::<colortype::GrayI16>(w, h, &i16p(0))?;
    drop(e);
    s.put("tiff", "i16_packbits.tif", c.get_ref())?;

    let mut c = Cursor::new(Vec::new());
    let mut e =
        TiffEncoder::new(&mut c)?.with_compression(Compression::Deflate(DeflateLevel::Fast));
    for z in 0..2 {
        e.write_image::<colortype::Gray32Float>(w, h, &f32p(z))?;
    }
    drop(e);
    s.put("tiff", "f32_deflate_2pages.tif", c.get_ref())?;

    let mut c = Cursor::new(Vec::new());
    let mut e = TiffEncoder::new(&mut c)?;
    e.write_image::<colortype::Gray64Float>(w, h, &f64p(0))?;
    drop(e);
    s.put("tiff", "f64.tif", c.get_ref())?;

    // Big-endian: the reader must swap. Built by hand (the encoder writes little-endian):
    // one 2×2 u16 strip.
    let mut b = Vec::new();
    b.extend_from_slice(b"MM\0*");
    b.extend_from_slice(&8u32.to_be_bytes());
    let entries: [(u16, u16, u32, u32); 8] = [
        (256, 3, 1, 2 << 16),            // ImageWidth = 2 (SHORT, left-justified)
        (257, 3, 1, 2 << 16),            // ImageLength = 2
        (258, 3, 1, 16 << 16),           // BitsPerSample = 16
        (259, 3, 1, 1 << 16),            // Compression = none
        (262, 3, 1, 1 << 16),            // PhotometricInterpretation = BlackIsZero
        (273, 4, 1, 8 + 2 + 8 * 12 + 4), // StripOffsets
        (278, 3, 1, 2 << 16),            // RowsPerStrip = 2
        (279, 4, 1, 8),                  // StripByteCounts
    ];
    b.extend_from_slice(&(entries.len() as u16).to_be_bytes());
    for (tag, ty, n, v) in entries {
        b.extend_from_slice(&tag.to_be_bytes());
        b.extend_from_slice(&ty.to_be_bytes());
        b.extend_from_slice(&n.to_be_bytes());
        b.extend_from_slice(&v.to_be_bytes());
    }
    b.extend_from_slice(&0u32.to_be_bytes());
    for v in [1u16, 256, 4096, 65535] {
        b.extend_from_slice(&v.to_be_bytes());
    }
    s.put("tiff", "u16_big_endian.tif", &b)?;
    Ok(())
}

fn to_ibm(v: f64) -> u32 {
    if v == 0.0 {
        return 0;
    }
    let sign = if v < 0.0 { 1u32 << 31 } else { 0 };
    let mut m = v.abs();
    let mut e = 64i32;
    while m >= 1.0 {
        m /= 16.0;
        e += 1;
    }
    while m < 1.0 / 16.0 {
        m *= 16.0;
        e -= 1;
    }
    sign | ((e as u32) << 24) | ((m * (1u32 << 24) as f64) as u32 & 0x00ff_ffff)
}

fn to_ebcdic(t: &str) -> Vec<u8> {
    t.bytes()
        .map(|c| match c {
            b'A'..=b'I' => 0xC1 + (c - b'A'),
            b'J'..=b'R' => 0xD1 + (c - b'J'),
            b'S'..=b'Z' => 0xE2 + (c - b'S'),
            b'0'..=b'9' => 0xF0 + (c - b'0'),
            b'(' => 0x4D,
            b')' => 0x5D,
            b':' => 0x7A,
            _ => 0x40,
        })
        .collect()
}

/// A SEG-Y file: textual header, binary header, optional extended headers, traces.
struct Segy {
    ebcdic: bool,
    little: bool,
    format: i16,
    ns: u16,
    tpe: i16,
    revision: u16,
    ext: Vec<String>,
    ext_count: i16,
    /// (inline, crossline) per trace.
    traces: Vec<(i32, i32)>,
}

impl Segy {
    fn block(&self, t: &str) -> Vec<u8> {
        let mut t = format!("{t:<3200}");
        t.truncate(3200);
        if self.ebcdic {
            to_ebcdic(&t)
        } else {
            t.into_bytes()
        }
    }

    fn bytes(&self) -> Vec<u8> {
        let o16 = |v: i16| {
            if self.little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            }
        };
        let o32 = |v: i32| {
            if self.little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            }
        };
        let mut f = self.block("C 1 CLIENT VOLTILE FUZZ SEED");
        let mut bin = vec![0u8; 400];
        bin[12..14].copy_from_slice(&o16(self.tpe));
        bin[16..18].copy_from_slice(&o16(2000));
        bin[20..22].copy_from_slice(&o16(self.ns as i16));
        bin[24..26].copy_from_slice(&o16(self.format));
        bin[300..302].copy_from_slice(&o16(self.revision as i16));
        bin[304..306].copy_from_slice(&o16(self.ext_count));
        f.extend(bin);
        for e in &self.ext {
            f.extend(self.block(e));
        }
        for (t, &(il, xl)) in self.traces.iter().enumerate() {
            let mut th = vec![0u8; 240];
            th[114..116].copy_from_slice(&o16(self.ns as i16));
            th[188..192].copy_from_slice(&o32(il));
            th[192..196].copy_from_slice(&o32(xl));
            f.extend(th);
            for k in 0..self.ns as usize {
                let v = il as f64 * 10.0 + xl as f64 - k as f64 * 0.5 + t as f64;
                match self.format {
                    1 => f.extend(o32(to_ibm(v) as i32)),
                    2 => f.extend(o32(v as i32)),
                    3 => f.extend(o16(v as i16)),
                    5 => f.extend(o32((v as f32).to_bits() as i32)),
                    8 => f.push(v as i8 as u8),
                    _ => f.extend(o16(v as u16 as i16)),
                }
            }
        }
        f
    }
}

fn segy(s: &mut Seeds) -> Res<()> {
    let grid: Vec<(i32, i32)> = [100, 102, 104]
        .iter()
        .flat_map(|&il| (10..=13).map(move |xl| (il, xl)))
        .collect();
    let base = Segy {
        ebcdic: true,
        little: false,
        format: 1,
        ns: 4,
        tpe: 0,
        revision: 0x0100,
        ext: Vec::new(),
        ext_count: 0,
        traces: grid.clone(),
    };
    s.put("segy", "ibm_grid.sgy", &base.bytes())?;
    let order = Segy {
        format: 3,
        tpe: 3,
        ebcdic: false,
        revision: 0,
        traces: vec![(0, 0); 6],
        ..base
    };
    s.put("segy", "i16_trace_order.sgy", &order.bytes())?;
    let mut irregular = grid.clone();
    irregular.remove(5);
    irregular.reverse();
    let ext = Segy {
        format: 5,
        ext: vec!["EXTENDED".into(), "((SEG: ENDTEXT))".into()],
        ext_count: -1,
        traces: irregular,
        ns: 3,
        ebcdic: true,
        little: false,
        tpe: 0,
        revision: 0x0100,
    };
    s.put("segy", "f32_irregular_exttext.sgy", &ext.bytes())?;
    let little = Segy {
        format: 8,
        little: true,
        ext: vec!["ONE EXTENDED HEADER".into()],
        ext_count: 1,
        traces: grid[..4].to_vec(),
        ns: 5,
        ebcdic: false,
        tpe: 2,
        revision: 0x0100,
    };
    s.put("segy", "i8_little_endian.sgy", &little.bytes())?;
    Ok(())
}

fn zarr(s: &mut Seeds) -> Res<()> {
    let v3 = |dtype: &str, codecs: &str| {
        format!(
            r#"{{"zarr_format":3,"node_type":"array","shape":[2,3,4],"data_type":"{dtype}","chunk_grid":{{"name":"regular","configuration":{{"chunk_shape":[2,3,4]}}}},"chunk_key_encoding":{{"name":"default","configuration":{{"separator":"/"}}}},"fill_value":0,"codecs":{codecs},"attributes":{{}}}}"#
        )
    };
    let bytes = r#"[{"name":"bytes","configuration":{"endian":"little"}}]"#;
    let gzip = r#"[{"name":"bytes","configuration":{"endian":"little"}},{"name":"gzip","configuration":{"level":1}}]"#;
    let samples: Vec<u8> = (0..24u16).flat_map(|v| (v * 7).to_le_bytes()).collect();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&samples)?;
    let gz = gz.finish()?;

    let with = |mode: u8, meta: &str, chunk: Option<&[u8]>| {
        let mut v = vec![mode];
        v.extend_from_slice(meta.as_bytes());
        if let Some(c) = chunk {
            v.push(0);
            v.extend_from_slice(c);
        }
        v
    };
    s.put(
        "zarr_meta",
        "v3_array_u8.json",
        &with(0, &v3("uint8", bytes), Some(&[5u8; 24])),
    )?;
    s.put(
        "zarr_meta",
        "v3_array_u16_gzip.json",
        &with(0, &v3("uint16", gzip), Some(&gz)),
    )?;
    s.put(
        "zarr_meta",
        "v3_array_f32_fill.json",
        &with(0, &v3("float32", bytes), None),
    )?;
    s.put(
        "zarr_meta",
        "ome05_level0.json",
        &with(1, &v3("int16", bytes), Some(&samples)),
    )?;
    let v2 = r#"{"zarr_format":2,"shape":[2,2,3,4],"chunks":[1,2,3,4],"dtype":"<u2","compressor":null,"fill_value":0,"order":"C","filters":null}"#;
    s.put("zarr_meta", "v2_array_4d.zarray", &with(2, v2, None))?;
    let v2z = r#"{"zarr_format":2,"shape":[2,3,4],"chunks":[2,3,4],"dtype":"<u2","compressor":{"id":"gzip","level":1},"fill_value":0,"order":"C","filters":null}"#;
    s.put(
        "zarr_meta",
        "v2_array_gzip.zarray",
        &with(2, v2z, Some(&gz)),
    )?;
    let v2s = r#"{"zarr_format":2,"shape":[2,3,4],"chunks":[1,3,4],"dtype":">i4","compressor":{"id":"zstd","level":1},"fill_value":-1,"order":"C","filters":null}"#;
    s.put("zarr_meta", "v2_array_zstd.zarray", &with(2, v2s, None))?;
    let group = r#"{"zarr_format":3,"node_type":"group","attributes":{"multiscales":[{"axes":[{"name":"c","type":"channel"},{"name":"z","type":"space"},{"name":"y","type":"space"},{"name":"x","type":"space"}],"datasets":[{"path":"0"}]}]}}"#;
    s.put(
        "zarr_meta",
        "v3_group_plain_multiscales.json",
        &with(0, group, None),
    )?;
    let attrs = r#"{"multiscales":[{"version":"0.4","axes":[{"name":"t","type":"time","unit":"millisecond"},{"name":"z","type":"space","unit":"micrometer"},{"name":"y","type":"space"},{"name":"x","type":"space"}],"datasets":[{"path":"0","coordinateTransformations":[{"type":"scale","scale":[50.0,2.0,1.0,1.0]}]},{"path":"1","coordinateTransformations":[{"type":"scale","scale":[50.0,4.0,2.0,2.0]}]}]}]}"#;
    s.put("zarr_meta", "ome04.zattrs", &with(3, attrs, None))?;
    let v2b = r#"{"zarr_format":2,"shape":[4,3,2],"chunks":[4,3,2],"dtype":"|u1","compressor":{"id":"blosc","cname":"lz4","clevel":5,"shuffle":1,"blocksize":0},"fill_value":0,"order":"C","filters":null}"#;
    s.put(
        "zarr_meta",
        "ome04_level0_blosc.zarray",
        &with(4, v2b, None),
    )?;
    // Billions of tiny slices (found by the fuzzer as a 26 s timeout; the harness now caps its
    // slice reads, `MAX_SLICE_READS`).
    let tiny = r#"{"zarr_format":2,"shape":[3555555555,6,4],"chunks":[2,2,1],"dtype":">i2","compressor":null,"fill_value":0,"order":"F","filters":null}"#;
    s.put(
        "zarr_meta",
        "regress_v2_billions_of_tiny_slices",
        &with(2, tiny, None),
    )?;
    Ok(())
}

fn tf_json(s: &mut Seeds) -> Res<()> {
    use voltile_core::tf::{Preset, TransferFunction};
    for p in Preset::ALL {
        let tf = TransferFunction::preset(p, [-10.0, 250.0]);
        s.put("tf_json", &format!("{p:?}.json"), tf.to_json().as_bytes())?;
    }
    let two_d = r#"{"name":"2d","domain":[0,255],"gradient_max":40,"points":[{"value":0,"rgba":[0,0,0,0]},{"value":255,"rgba":[1,1,1,0.5]}],"widgets":[{"value_range":[30,90],"gradient_range":[0,20],"color":[1,0,0],"opacity":0.8},{"value_range":[100,200],"gradient_range":[5,40],"color":[0,0.5,1],"opacity":0.4,"profile":"tent"}]}"#;
    s.put("tf_json", "widgets.json", two_d.as_bytes())?;
    Ok(())
}

fn scene_events(s: &mut Seeds) -> Res<()> {
    use voltile_core::tf::Preset;
    use voltile_protocol::{
        ClientMessage, ClipPlane, LevelChoice, RenderMode, SceneEvent, SceneState, SlicePositions,
    };
    let state = SceneState::for_dataset(
        "fuzz",
        Dims::new(64, 48, 32),
        Spacing {
            x: 1.0,
            y: 1.0,
            z: 2.0,
        },
        3,
        (0.0, 255.0),
    );
    let events = [
        SceneEvent::SetTime { t: 2 },
        SceneEvent::SetPlayback {
            playback: voltile_protocol::Playback {
                playing: true,
                mode: voltile_protocol::PlaybackMode::FixedRate,
                rate: 12.0,
                repeat: voltile_protocol::PlaybackRepeat::Bounce,
            },
        },
        SceneEvent::SetCamera {
            camera: state.camera,
        },
        SceneEvent::Rotate {
            from: [0.1, 0.2],
            to: [-0.3, 0.4],
        },
        SceneEvent::Orbit {
            dx_degrees: 15.0,
            dy_degrees: -5.0,
        },
        SceneEvent::Pan {
            dx: 0.1,
            dy: -0.2,
            aspect: 1.5,
        },
        SceneEvent::Zoom { factor: 1.25 },
        SceneEvent::SetLens {
            region: Some(Region::new([4, 4, 4], [20, 16, 12])),
        },
        SceneEvent::MoveLens { delta: [3, -2, 1] },
        SceneEvent::ResizeLens { factor: 0.5 },
        SceneEvent::SetLens { region: None },
        SceneEvent::SetLevels {
            context: LevelChoice::Auto,
            lens: LevelChoice::Fixed(0),
        },
        SceneEvent::SetTf {
            tf: state.tf.clone(),
        },
        SceneEvent::SetPreset {
            preset: Preset::Hot,
        },
        SceneEvent::SetClipPlanes {
            planes: vec![ClipPlane {
                point: [32.0, 24.0, 16.0],
                normal: [1.0, 0.0, 0.0],
            }],
            cut_face_opacity: Some(0.5),
        },
        SceneEvent::SetSlices {
            slices: SlicePositions {
                x: 10,
                y: 20,
                z: 5,
                show_in_3d: true,
            },
        },
        SceneEvent::SetMode {
            mode: RenderMode::Mip,
        },
        SceneEvent::SetMode {
            mode: RenderMode::Isosurface { value: 100.0 },
        },
        SceneEvent::SetShading { enabled: true },
        SceneEvent::SetQuality {
            quality: state.quality,
        },
        SceneEvent::SetHistogramFollowsLens { enabled: true },
        SceneEvent::SetDataset {
            dataset: "other".into(),
        },
    ];
    let mut lines = vec![
        r#"{"type":"view","width":640,"height":480}"#.to_string(),
        r#"{"type":"view","width":320,"height":240,"tile":{"x":320,"y":0,"full_width":1280,"full_height":480},"eye":"left"}"#.to_string(),
        r#"{"type":"ping","id":7}"#.to_string(),
    ];
    lines.extend(
        events
            .into_iter()
            .map(|e| ClientMessage::Event(e).to_json()),
    );
    s.put(
        "scene_events",
        "all_events.jsonl",
        lines.join("\n").as_bytes(),
    )?;
    for (i, l) in lines.iter().enumerate() {
        s.put(
            "scene_events",
            &format!("message_{i:02}.json"),
            l.as_bytes(),
        )?;
    }
    Ok(())
}

fn frame_region(s: &mut Seeds) -> Res<()> {
    use voltile_protocol::{FrameFormat, FrameHeader, RegionHeader, StageTimings};
    let frame = FrameHeader {
        protocol: voltile_protocol::PROTOCOL_VERSION,
        seq: 3,
        rev: 2,
        width: 4,
        height: 2,
        format: FrameFormat::Png,
        refined: true,
        settled: false,
        image_scale: 1.0,
        samples_per_voxel: 2.0,
        context_level: 1,
        lens_level: Some(0),
        timings: StageTimings::default(),
        complete: false,
    };
    let png = voltile_formats::image::encode_png(
        4,
        2,
        voltile_formats::image::PixelFormat::Gray8,
        &[0, 50, 100, 150, 200, 250, 25, 75],
    )?;
    s.put(
        "frame_region",
        "frame.bin",
        &voltile_protocol::encode_frame(&frame, &png),
    )?;
    for (name, vt, region) in [
        (
            "region_u8.bin",
            VoxelType::U8,
            Region::new([0, 0, 0], [4, 3, 2]),
        ),
        (
            "region_f32.bin",
            VoxelType::F32,
            Region::new([2, 1, 0], [4, 3, 1]),
        ),
    ] {
        let h = RegionHeader::new("fuzz", 0, 0, region, vt);
        let n = h.payload_bytes().unwrap_or(0) as usize;
        let voxels: Vec<u8> = (0..n).map(|i| i as u8).collect();
        s.put(
            "frame_region",
            name,
            &voltile_protocol::encode_region(&h, &voxels),
        )?;
    }
    Ok(())
}

/// A DICOM slice of a CT series: 6 × 5 pixels, explicit or implicit VR little endian, signed or
/// unsigned 16-bit (or 8-bit) samples with a rescale, at `z` along an oblique normal.
fn dicom_slice(series: &str, z: usize, syntax: &str, bits: u16, signed: bool) -> Res<Vec<u8>> {
    use dicom_core::{DataElement, PrimitiveValue, VR};
    use dicom_dictionary_std::tags;
    use dicom_object::{FileMetaTableBuilder, InMemDicomObject};
    let (rows, cols) = (6u16, 5u16);
    let pixels: Vec<u8> = (0..rows as usize * cols as usize)
        .flat_map(|i| {
            let v = ((i * 37 + z * 11) % 200) as u16;
            if bits == 8 {
                vec![v as u8]
            } else {
                v.to_le_bytes().to_vec()
            }
        })
        .collect();
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    let obj = InMemDicomObject::from_element_iter([
        DataElement::new(tags::SOP_CLASS_UID, VR::UI, "1.2.840.10008.5.1.4.1.1.2"),
        DataElement::new(tags::SOP_INSTANCE_UID, VR::UI, format!("{series}.{z}")),
        DataElement::new(tags::MODALITY, VR::CS, "CT"),
        DataElement::new(tags::SERIES_INSTANCE_UID, VR::UI, series.to_string()),
        DataElement::new(tags::INSTANCE_NUMBER, VR::IS, (z + 1).to_string()),
        DataElement::new(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            format!("-100\\20\\{}", 35.0 + 2.5 * z as f64),
        ),
        DataElement::new(
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            format!("{c}\\{s}\\0\\{}\\{c}\\0", -s),
        ),
        DataElement::new(tags::PIXEL_SPACING, VR::DS, "0.7\\0.6"),
        DataElement::new(tags::SLICE_THICKNESS, VR::DS, "2.5"),
        DataElement::new(tags::ROWS, VR::US, PrimitiveValue::from(rows)),
        DataElement::new(tags::COLUMNS, VR::US, PrimitiveValue::from(cols)),
        DataElement::new(tags::SAMPLES_PER_PIXEL, VR::US, PrimitiveValue::from(1u16)),
        DataElement::new(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"),
        DataElement::new(tags::BITS_ALLOCATED, VR::US, PrimitiveValue::from(bits)),
        DataElement::new(
            tags::BITS_STORED,
            VR::US,
            PrimitiveValue::from(bits.min(12)),
        ),
        DataElement::new(
            tags::HIGH_BIT,
            VR::US,
            PrimitiveValue::from(bits.min(12) - 1),
        ),
        DataElement::new(
            tags::PIXEL_REPRESENTATION,
            VR::US,
            PrimitiveValue::from(u16::from(signed)),
        ),
        DataElement::new(tags::RESCALE_SLOPE, VR::DS, "1"),
        DataElement::new(tags::RESCALE_INTERCEPT, VR::DS, "-1024"),
        DataElement::new(
            tags::PIXEL_DATA,
            if bits == 8 { VR::OB } else { VR::OW },
            PrimitiveValue::from(pixels),
        ),
    ]);
    let file = obj.with_meta(FileMetaTableBuilder::new().transfer_syntax(syntax))?;
    let mut bytes = Vec::new();
    file.write_all(&mut bytes)?;
    Ok(bytes)
}

/// Series of three slices, each input the slices joined by the target's separator, and a
/// single slice.
fn dicom(s: &mut Seeds) -> Res<()> {
    let explicit = "1.2.840.10008.1.2.1";
    let implicit = "1.2.840.10008.1.2";
    let cases = [
        ("explicit_u16", explicit, 16, false, 3),
        ("implicit_i16", implicit, 16, true, 3),
        ("explicit_u8", explicit, 8, false, 3),
        ("single", explicit, 16, true, 1),
    ];
    for (k, (name, syntax, bits, signed, slices)) in cases.into_iter().enumerate() {
        let series = format!("1.2.826.0.1.3680043.9.7777.{}", k + 1);
        let files = (0..slices)
            .map(|z| dicom_slice(&series, z, syntax, bits, signed))
            .collect::<Res<Vec<_>>>()?;
        s.put(
            "dicom",
            &format!("{name}.bin"),
            &files.join(&b"--voltile-next-file--"[..]),
        )?;
        // The same slices as a zip archive (the `dicom_zip` target), deflated, in a folder.
        let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        let deflated = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated);
        for (z, file) in files.iter().enumerate() {
            zip.start_file(format!("study/{name}/IM{z:04}"), deflated)?;
            zip.write_all(file)?;
        }
        s.put("dicom_zip", &format!("{name}.zip"), &zip.finish()?.into_inner())?;
    }
    // A stored (uncompressed) archive with a text file beside the slices.
    let series = "1.2.826.0.1.3680043.9.7777.9";
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zip.start_file("README.txt", stored)?;
    zip.write_all(b"a test export")?;
    for z in 0..2 {
        zip.start_file(format!("s{z}.dcm"), stored)?;
        zip.write_all(&dicom_slice(series, z, explicit, 16, true)?)?;
    }
    s.put("dicom_zip", "stored.zip", &zip.finish()?.into_inner())?;
    Ok(())
}

/// The wall files of `docs/walls/`, and variants: tiles placed in millimetres, anaglyph and
/// top-bottom stereo.
fn wall_toml(s: &mut Seeds) -> Res<()> {
    let mut names: Vec<_> = std::fs::read_dir("docs/walls")?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    names.sort();
    for p in names {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        s.put("wall_toml", &name, &std::fs::read(&p)?)?;
    }
    let variants = [
        (
            "anaglyph-grid.toml",
            "ranks = 2\n[grid]\ncolumns = 2\nrows = 1\ntile_width = 64\ntile_height = 48\nmullion_x = 4\nmode = \"anaglyph\"\n[stereo]\neye_separation = 0.05\nfocal_distance = 1.0\n[output]\nkind = \"png\"\n",
        ),
        (
            "top-bottom-mm.toml",
            "[[tile]]\nid = \"a\"\nwidth = 64\nheight = 48\nx_mm = 0.0\ny_mm = 0.0\nwidth_mm = 320.0\nheight_mm = 240.0\nmode = \"top-bottom\"\n[[tile]]\nid = \"b\"\nwidth = 64\nheight = 48\nx_mm = 330.0\ny_mm = 0.0\nwidth_mm = 320.0\nheight_mm = 240.0\nmode = \"side-by-side\"\n[mapping]\na = 0\nb = 1\n",
        ),
    ];
    for (name, text) in variants {
        s.put("wall_toml", name, text.as_bytes())?;
    }
    // Every wall seed must be a valid wall.
    for e in std::fs::read_dir(s.root.join("wall_toml"))? {
        let p = e?.path();
        let wall = voltile_cluster::read_wall(&p)?;
        println!(
            "wall_toml/{}: {} tiles, {} ranks",
            p.file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default(),
            wall.tiles.len(),
            wall.ranks
        );
    }
    Ok(())
}
