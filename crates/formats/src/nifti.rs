//! NIfTI-1 reader: `.nii`, `.nii.gz`, and the `.hdr`/`.img` pair (either may be gzipped), 3D and
//! 4D (time series), both byte orders, streamed slice by slice.
//!
//! The 348-byte header is parsed here (no external crate). The byte order is found from
//! `sizeof_hdr` (348 in one order or the other); the magic must be `n+1\0` (single file, data at
//! `vox_offset`) or `ni1\0` (header and `.img` pair). Gzip is recognised by its magic bytes, not
//! by the extension. Supported datatypes: uint8, int8, int16, uint16, int32, uint32, float32,
//! float64. Spacing is `|pixdim[1..=3]|` (the column lengths of the sform when that is used) in the file's spatial unit (`xyzt_units`); a 4D file has
//! `dim[4]` time steps, `pixdim[4]` apart (converted to seconds from the temporal unit, seconds
//! assumed when the unit is unset). 5D and higher files are refused.
//!
//! Scaling: when `scl_slope` is non-zero and finite and `(scl_slope, scl_inter)` is not `(1, 0)`,
//! the reader outputs f32 values `v·slope + inter` (the header's voxel type becomes F32);
//! otherwise it outputs the raw samples in their own type. Voxels come out in file order, i
//! fastest; the orientation goes into the header's [`Space`] (RAS): the sform when
//! `sform_code > 0`, else the qform (quaternion, offsets and `qfac = pixdim[0]`) when
//! `qform_code > 0`, else the identity ("method 1"). A sheared or degenerate matrix is ignored
//! with a warning.

use crate::{FormatError, OpenOptions, VolumeHeader, VolumeReader};
use flate2::read::MultiGzDecoder;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use voltile_core::{Dims, Frame, Space, Spacing, Voxel, VoxelType};

/// What the NIfTI-1 header says, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct NiftiInfo {
    pub big_endian: bool,
    /// True for `n+1` (data in the same file), false for `ni1` (a `.hdr`/`.img` pair).
    pub single_file: bool,
    pub dims: Dims,
    pub time_steps: u64,
    /// The type of the samples stored in the file.
    pub stored_type: VoxelType,
    pub spacing: Spacing,
    pub time_step_seconds: Option<f64>,
    pub vox_offset: u64,
    /// `(slope, intercept)` when scaling applies.
    pub scaling: Option<(f64, f64)>,
    /// Spatial unit name from `xyzt_units` (`"mm"`, `"m"`, `"um"`), if set.
    pub spatial_unit: Option<&'static str>,
    /// The orientation (RAS), from the sform, else the qform; the identity when neither is
    /// set or usable. Its units are the spatial unit's.
    pub space: Space,
    /// Which transform `space` came from: `"sform"`, `"qform"` or `"none"`.
    pub orientation_from: &'static str,
}

const HEADER_BYTES: usize = 348;

fn is_gzip(path: &Path) -> Result<bool, FormatError> {
    let mut f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut m = [0u8; 2];
    let n = read_full(&mut f, &mut m).map_err(|e| FormatError::io(path, e))?;
    Ok(n == 2 && m == [0x1f, 0x8b])
}

/// Opens a file as a byte stream, decompressing it when it is gzip.
fn open_stream(path: &Path) -> Result<Box<dyn Read + Send>, FormatError> {
    let gz = is_gzip(path)?;
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let r = BufReader::with_capacity(1 << 20, f);
    Ok(if gz {
        Box::new(MultiGzDecoder::new(r))
    } else {
        Box::new(r)
    })
}

/// Reads until `buf` is full or the stream ends; returns the bytes read.
fn read_full(r: &mut dyn Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

fn datatype_name(code: i16) -> &'static str {
    match code {
        1 => "binary",
        32 => "complex64",
        128 => "rgb24",
        1024 => "int64",
        1280 => "uint64",
        1536 => "float128",
        1792 => "complex128",
        2048 => "complex256",
        2304 => "rgba32",
        _ => "unknown",
    }
}

/// Parses and validates a 348-byte NIfTI-1 header. `path` is used in messages only.
pub fn parse_header(path: &Path, h: &[u8]) -> Result<NiftiInfo, FormatError> {
    let bad = |m: String| FormatError::invalid(path, m);
    if h.len() < HEADER_BYTES {
        return Err(bad(format!(
            "file has {} bytes, a NIfTI-1 header needs {HEADER_BYTES}",
            h.len()
        )));
    }
    let le = i32::from_le_bytes([h[0], h[1], h[2], h[3]]);
    let be = i32::from_be_bytes([h[0], h[1], h[2], h[3]]);
    let big = match (le, be) {
        (348, _) => false,
        (_, 348) => true,
        (540, _) | (_, 540) => {
            return Err(bad(
                "this is a NIfTI-2 file (sizeof_hdr 540); only NIfTI-1 is read".into(),
            ));
        }
        _ => {
            return Err(bad(format!(
                "sizeof_hdr is {le} (little-endian) / {be} (big-endian), expected 348: not a NIfTI-1 file"
            )));
        }
    };
    let i16_at = |o: usize| {
        let b = [h[o], h[o + 1]];
        if big {
            i16::from_be_bytes(b)
        } else {
            i16::from_le_bytes(b)
        }
    };
    let f32_at = |o: usize| {
        let b = [h[o], h[o + 1], h[o + 2], h[o + 3]];
        if big {
            f32::from_be_bytes(b)
        } else {
            f32::from_le_bytes(b)
        }
    };
    let magic = &h[344..348];
    let single_file = match magic {
        b"n+1\0" => true,
        b"ni1\0" => false,
        _ => {
            return Err(bad(format!(
                "magic is {:?}, expected \"n+1\\0\" or \"ni1\\0\"",
                String::from_utf8_lossy(magic)
            )));
        }
    };
    let dim: Vec<i16> = (0..8).map(|i| i16_at(40 + 2 * i)).collect();
    let nd = dim[0];
    if !(1..=7).contains(&nd) {
        return Err(bad(format!("dim[0] is {nd}, expected 1..7 dimensions")));
    }
    let nd = nd as usize;
    let mut size = [1u64; 5];
    for i in 1..=nd {
        if dim[i] < 1 {
            return Err(bad(format!("dim[{i}] is {}, expected at least 1", dim[i])));
        }
        if i <= 4 {
            size[i] = dim[i] as u64;
        } else if dim[i] != 1 {
            return Err(bad(format!(
                "dim[{i}] is {}: files with more than 4 dimensions are not supported",
                dim[i]
            )));
        }
    }
    let dims = Dims::new(size[1], size[2], size[3]);
    let time_steps = size[4];
    let datatype = i16_at(70);
    let stored_type = match datatype {
        2 => VoxelType::U8,
        4 => VoxelType::I16,
        8 => VoxelType::I32,
        16 => VoxelType::F32,
        64 => VoxelType::F64,
        256 => VoxelType::I8,
        512 => VoxelType::U16,
        768 => VoxelType::U32,
        other => {
            return Err(bad(format!(
                "datatype {other} ({}) is not supported; expected uint8, int8, int16, uint16, int32, uint32, float32 or float64",
                datatype_name(other)
            )));
        }
    };
    let bitpix = i16_at(72);
    if bitpix as usize != stored_type.size_bytes() * 8 {
        tracing::warn!(
            path = %path.display(),
            bitpix,
            datatype,
            "NIfTI bitpix disagrees with datatype; trusting datatype"
        );
    }
    let pixdim: Vec<f32> = (0..8).map(|i| f32_at(76 + 4 * i)).collect();
    let mut sp = [1.0f64; 3];
    for i in 0..3 {
        let v = (pixdim[i + 1] as f64).abs();
        if v.is_finite() && v > 0.0 {
            sp[i] = v;
        } else if i < nd {
            tracing::warn!(path = %path.display(), "pixdim[{}] = {} is unusable; using 1", i + 1, pixdim[i + 1]);
        }
    }
    let units = h[123];
    let spatial_unit = match units & 0x07 {
        1 => Some("m"),
        2 => Some("mm"),
        3 => Some("um"),
        _ => None,
    };
    let time_factor = match units & 0x38 {
        16 => 1e-3,
        24 => 1e-6,
        _ => 1.0,
    };
    let dt = pixdim[4] as f64 * time_factor;
    let time_step_seconds = (time_steps > 1 && dt.is_finite() && dt > 0.0).then_some(dt);

    let vox_offset = f32_at(108);
    if !vox_offset.is_finite() || vox_offset < 0.0 || vox_offset.fract() != 0.0 {
        return Err(bad(format!(
            "vox_offset is {vox_offset}, expected a whole number of bytes ≥ 0"
        )));
    }
    let vox_offset = vox_offset as u64;
    if single_file && vox_offset < HEADER_BYTES as u64 {
        return Err(bad(format!(
            "vox_offset is {vox_offset}, but a single-file (n+1) NIfTI needs at least {HEADER_BYTES}"
        )));
    }
    let slope = f32_at(112) as f64;
    let inter = f32_at(116) as f64;
    let inter = if inter.is_finite() { inter } else { 0.0 };
    let scaling = (slope != 0.0 && slope.is_finite() && (slope, inter) != (1.0, 0.0))
        .then_some((slope, inter));

    if dims
        .checked_voxels()
        .and_then(|v| v.checked_mul(time_steps))
        .is_none_or(|v| v > 1 << 48)
    {
        return Err(bad(format!(
            "dims {dims} × {time_steps} steps exceed 2^48 voxels"
        )));
    }
    // Orientation: the sform (an affine of three rows), else the qform (a rotation given by a
    // quaternion, with qfac flipping z), in RAS.
    let qfac = if pixdim[0] < 0.0 { -1.0 } else { 1.0 };
    let mut orientation_from = "none";
    let mut space = Space::default();
    let row = |o: usize| -> [f64; 4] { std::array::from_fn(|k| f32_at(o + 4 * k) as f64) };
    // (name, code, (steps of x, y, z; origin)).
    type Affine = ([[f64; 3]; 3], [f64; 3]);
    let candidates: [(&'static str, i16, Affine); 2] = [
        ("sform", i16_at(254), {
            let (x, y, z) = (row(280), row(296), row(312));
            (
                std::array::from_fn(|a| [x[a], y[a], z[a]]),
                [x[3], y[3], z[3]],
            )
        }),
        ("qform", i16_at(252), {
            let (b, c, d) = (f32_at(256) as f64, f32_at(260) as f64, f32_at(264) as f64);
            let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
            let r = [
                [
                    a * a + b * b - c * c - d * d,
                    2.0 * (b * c - a * d),
                    2.0 * (b * d + a * c),
                ],
                [
                    2.0 * (b * c + a * d),
                    a * a + c * c - b * b - d * d,
                    2.0 * (c * d - a * b),
                ],
                [
                    2.0 * (b * d - a * c),
                    2.0 * (c * d + a * b),
                    a * a + d * d - c * c - b * b,
                ],
            ];
            // Column k of r is the direction of index axis k; z is flipped by qfac.
            let steps = std::array::from_fn(|k| {
                let f = if k == 2 { qfac } else { 1.0 };
                std::array::from_fn(|row| r[row][k] * f * sp[k])
            });
            (
                steps,
                [f32_at(268) as f64, f32_at(272) as f64, f32_at(276) as f64],
            )
        }),
    ];
    for (name, code, m) in candidates {
        if code <= 0 {
            continue;
        }
        match Space::from_steps(m.0, m.1, Frame::Ras) {
            Some((s, steps)) => {
                // The sform's columns carry the voxel size; pixdim may describe the qform.
                space = s;
                sp = steps.to_array();
                orientation_from = name;
                break;
            }
            None => tracing::warn!(
                path = %path.display(),
                "NIfTI {name} (code {code}) is sheared, degenerate or not finite; ignored"
            ),
        }
    }
    let space = space.with_unit(spatial_unit.and_then(voltile_core::space::unit_name));
    Ok(NiftiInfo {
        space,
        orientation_from,
        big_endian: big,
        single_file,
        dims,
        time_steps,
        stored_type,
        spacing: Spacing::from_array(sp),
        time_step_seconds,
        vox_offset,
        scaling,
        spatial_unit,
    })
}

/// Finds the file next to `path` with another extension (`.hdr` ↔ `.img`, keeping a `.gz`).
fn sibling(path: &Path, from: &str, to: &str) -> Option<PathBuf> {
    let name = path.file_name()?.to_str()?;
    let lower = name.to_ascii_lowercase();
    for gz in ["", ".gz"] {
        let suffix = format!(".{from}{gz}");
        if lower.ends_with(&suffix) {
            let stem = &name[..name.len() - suffix.len()];
            // Match the case of the extension; prefer the same compression, then the other.
            let start = name.len() - suffix.len();
            let upper = name[start + 1..].starts_with(|c: char| c.is_ascii_uppercase());
            let ext = if upper {
                to.to_ascii_uppercase()
            } else {
                to.to_string()
            };
            let first = path.with_file_name(format!("{stem}.{ext}{gz}"));
            let other = path.with_file_name(format!(
                "{stem}.{ext}{}",
                if gz.is_empty() { ".gz" } else { "" }
            ));
            return Some(if first.exists() || !other.exists() {
                first
            } else {
                other
            });
        }
    }
    None
}

/// Opens a NIfTI-1 file (`.nii`, `.nii.gz`, `.hdr`, `.img`) as a streaming reader.
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    // An `.img` names the data of a pair: the header is in the `.hdr`.
    let header_path = sibling(path, "img", "hdr").unwrap_or_else(|| path.to_path_buf());
    let mut s = open_stream(&header_path)?;
    let mut h = [0u8; HEADER_BYTES];
    let n = read_full(s.as_mut(), &mut h).map_err(|e| FormatError::io(&header_path, e))?;
    drop(s);
    let info = parse_header(&header_path, &h[..n])?;
    let data_path = if info.single_file {
        header_path.clone()
    } else {
        sibling(&header_path, "hdr", "img").ok_or_else(|| {
            FormatError::invalid(
                &header_path,
                "header says the data is in a separate .img file (magic \"ni1\"), but this file is not named .hdr",
            )
        })?
    };
    NiftiReader::new(info, &header_path, data_path, opts)
        .map(|r| Box::new(r) as Box<dyn VolumeReader>)
}

struct NiftiReader {
    header: VolumeHeader,
    info: NiftiInfo,
    path: PathBuf,
    src: Box<dyn Read + Send>,
    swap: bool,
    next_slice: u64,
    total_slices: u64,
    scratch: Vec<u8>,
    /// The data is gzip: its end is only found by reading past the last slice.
    gzip: bool,
    allow_trailing: bool,
}

impl NiftiReader {
    fn new(
        info: NiftiInfo,
        header_path: &Path,
        data_path: PathBuf,
        opts: &OpenOptions,
    ) -> Result<NiftiReader, FormatError> {
        let gz = is_gzip(&data_path)?;
        let data_bytes =
            info.dims.voxels() * info.time_steps * info.stored_type.size_bytes() as u64;
        let src: Box<dyn Read + Send> = if gz {
            let mut s = open_stream(&data_path)?;
            let skipped =
                std::io::copy(&mut s.as_mut().take(info.vox_offset), &mut std::io::sink())
                    .map_err(|e| FormatError::io(&data_path, e))?;
            if skipped < info.vox_offset {
                return Err(FormatError::invalid(
                    &data_path,
                    format!(
                        "decompressed data ends at {skipped} bytes, before vox_offset {}",
                        info.vox_offset
                    ),
                ));
            }
            s
        } else {
            let mut f = File::open(&data_path).map_err(|e| FormatError::io(&data_path, e))?;
            let len = f
                .metadata()
                .map_err(|e| FormatError::io(&data_path, e))?
                .len();
            let need = info.vox_offset.saturating_add(data_bytes);
            if len < need {
                return Err(FormatError::invalid(
                    &data_path,
                    format!(
                        "file has {len} bytes, but dims {} × {} steps of {} at vox_offset {} need {need}",
                        info.dims, info.time_steps, info.stored_type, info.vox_offset
                    ),
                ));
            }
            if len > need {
                let what = format!(
                    "file has {len} bytes, but dims {} × {} steps of {} at vox_offset {} need {need}",
                    info.dims, info.time_steps, info.stored_type, info.vox_offset
                );
                if !opts.allow_trailing {
                    return Err(FormatError::invalid(
                        &data_path,
                        format!(
                            "{what}: {} bytes of trailing data (allow_trailing accepts them)",
                            len - need
                        ),
                    ));
                }
                tracing::warn!(path = %data_path.display(), "{what}: the last {} bytes are ignored (allow_trailing)", len - need);
            }
            f.seek(SeekFrom::Start(info.vox_offset))
                .map_err(|e| FormatError::io(&data_path, e))?;
            Box::new(BufReader::with_capacity(1 << 20, f))
        };
        let voxel_type = if info.scaling.is_some() {
            VoxelType::F32
        } else {
            info.stored_type
        };
        let mut source = format!(
            "{} (NIfTI-1{}, {}-endian {}",
            header_path.display(),
            if gz { " gzip" } else { "" },
            if info.big_endian { "big" } else { "little" },
            info.stored_type
        );
        if let Some((s, i)) = info.scaling {
            source += &format!(", scaled ×{s} + {i} to f32");
        }
        if let Some(u) = info.spatial_unit {
            source += &format!(", spacing in {u}");
        }
        if info.orientation_from != "none" {
            source += &format!(", orientation from the {}", info.orientation_from);
        }
        source += ")";
        let header = VolumeHeader {
            dims: info.dims,
            voxel_type,
            spacing: info.spacing,
            time_steps: info.time_steps,
            time_step_seconds: info.time_step_seconds.or(opts.time_step_seconds),
            source,
            space: info.space.clone(),
        };
        let swap =
            info.big_endian != cfg!(target_endian = "big") && info.stored_type.size_bytes() > 1;
        Ok(NiftiReader {
            total_slices: info.dims.z * info.time_steps,
            header,
            info,
            path: data_path,
            src,
            swap,
            next_slice: 0,
            scratch: Vec::new(),
            gzip: gz,
            allow_trailing: opts.allow_trailing,
        })
    }

    /// After the last slice of a gzip stream: the decompressed data must end there.
    fn check_end(&mut self) -> Result<(), FormatError> {
        let mut probe = [0u8; 1];
        let n =
            read_full(self.src.as_mut(), &mut probe).map_err(|e| FormatError::io(&self.path, e))?;
        if n == 0 {
            return Ok(());
        }
        let data = self.info.dims.voxels()
            * self.info.time_steps
            * self.info.stored_type.size_bytes() as u64;
        let need = self.info.vox_offset.saturating_add(data);
        let what = format!(
            "decompressed data continues past the {need} bytes that dims {} × {} steps of {} at vox_offset {} need",
            self.info.dims, self.info.time_steps, self.info.stored_type, self.info.vox_offset
        );
        if self.allow_trailing {
            tracing::warn!(path = %self.path.display(), "{what}; the rest is ignored (allow_trailing)");
            return Ok(());
        }
        Err(FormatError::invalid(
            &self.path,
            format!("{what} (trailing data; allow_trailing accepts it)"),
        ))
    }

    fn read_raw(&mut self, buf: &mut [u8], first_slice: u64) -> Result<(), FormatError> {
        let got = read_full(self.src.as_mut(), buf).map_err(|e| FormatError::io(&self.path, e))?;
        if got < buf.len() {
            let slice_raw =
                self.info.dims.slice_voxels() * self.info.stored_type.size_bytes() as u64;
            let at = self
                .info
                .vox_offset
                .saturating_add(first_slice * slice_raw + got as u64);
            let need = self
                .info
                .vox_offset
                .saturating_add(self.total_slices * slice_raw);
            return Err(FormatError::invalid(
                &self.path,
                format!(
                    "data ends early at byte {at}: dims {} × {} steps of {} need {need} bytes",
                    self.info.dims, self.info.time_steps, self.info.stored_type
                ),
            ));
        }
        if self.swap {
            for c in buf.chunks_exact_mut(self.info.stored_type.size_bytes()) {
                c.reverse();
            }
        }
        Ok(())
    }
}

fn scale_into<T: Voxel>(raw: &[u8], out: &mut [u8], slope: f64, inter: f64) {
    for (c, o) in raw
        .chunks_exact(std::mem::size_of::<T>())
        .zip(out.chunks_exact_mut(4))
    {
        let v = bytemuck::pod_read_unaligned::<T>(c).to_f64() * slope + inter;
        o.copy_from_slice(&(v as f32).to_ne_bytes());
    }
}

impl VolumeReader for NiftiReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let n = self.header.slices_to_read(out.len(), self.next_slice)?;
        let sb = self.header.slice_bytes();
        match self.info.scaling {
            None => {
                self.read_raw(out, self.next_slice)?;
            }
            Some((slope, inter)) => {
                let raw_slice =
                    self.info.dims.slice_voxels() as usize * self.info.stored_type.size_bytes();
                let mut scratch = std::mem::take(&mut self.scratch);
                scratch.resize(raw_slice, 0);
                for (i, o) in out.chunks_exact_mut(sb).enumerate() {
                    if let Err(e) = self.read_raw(&mut scratch, self.next_slice + i as u64) {
                        self.scratch = scratch;
                        return Err(e);
                    }
                    voltile_core::with_voxel_type!(self.info.stored_type, T => {
                        scale_into::<T>(&scratch, o, slope, inter)
                    });
                }
                self.scratch = scratch;
            }
        }
        self.next_slice += n;
        if self.gzip && self.next_slice == self.total_slices {
            self.check_end()?;
        }
        Ok(())
    }
}
