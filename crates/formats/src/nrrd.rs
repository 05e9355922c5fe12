//! NRRD ("nearly raw raster data", teem): a text header followed by raw or gzip-compressed samples,
//! either in the same file (`.nrrd`, attached) or in a data file named by the header (`.nhdr`,
//! detached).
//!
//! Read: dimension 3 (x, y, z), and dimension 4 where the first or the last axis is time (or a
//! list / vector axis), taken as time steps. The non-spatial axis is found from `kinds`, else
//! from a `none` entry of `space directions`, else it is the last axis. A first-axis time is
//! interleaved per voxel: one pass over the data gathers as many steps as fit in 128 MiB, so
//! the data is read (raw: re-seeked, gzip: re-decompressed) once per such batch of steps. Fields used: `type` (every NRRD spelling of our 8 types), `sizes`,
//! `endian`, `encoding` (raw, gzip), `spacings` or `space directions` (spacing = norm of each
//! direction vector), `space origin`, `space` and `space units` (the orientation: [`Space`]), `kinds`, `byte skip` (-1 for raw: the data
//! ends the file), `line skip`, `data file`. For gzip, `line skip` counts lines of the file before
//! the compressed stream and `byte skip` counts decompressed bytes. Key/value pairs (`key:=value`),
//! comments and other fields are skipped.
//!
//! Write: an attached `.nrrd` (header, blank line, samples) or a detached pair (`x.nhdr` naming
//! `x.raw` / `x.raw.gz`), raw or gzip, little or big endian; several time steps are written as
//! dimension 4 with time the slowest axis.

use crate::raw::{
    Encoding, READ_BUFFER_BYTES, SampleStream, StreamKind, StreamReader, StreamWriter,
    check_gzip_magic, check_plain_size, check_whole_slices, describe_data, endian_name,
    gzip_source,
};
use crate::{FormatError, OpenOptions, VolumeHeader, VolumeReader, VolumeWriter};
use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use voltile_core::space::unit_name;
use voltile_core::{Dims, Endian, Frame, Space, Spacing, VoxelType};

/// Scratch bytes used to de-interleave a first-axis time (more steps than fit are skipped
/// sample by sample instead).
const INTERLEAVED_CHUNK_BYTES: usize = 1 << 20;

/// Largest header we read before deciding the file is not NRRD.
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// How the samples are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NrrdEncoding {
    Raw,
    Gzip,
}

/// The parsed header fields Voltile uses.
#[derive(Debug, Clone, PartialEq)]
pub struct NrrdHeader {
    pub dimension: usize,
    pub sizes: Vec<u64>,
    pub voxel_type: VoxelType,
    pub encoding: NrrdEncoding,
    pub endian: Option<Endian>,
    pub spacings: Option<Vec<f64>>,
    /// One entry per axis; `None` for a `none` (non-spatial) axis.
    pub space_directions: Option<Vec<Option<Vec<f64>>>>,
    pub space_origin: Option<Vec<f64>>,
    /// The `space` field (`left-posterior-superior`, `RAS`, `scanner-xyz`, ...), lower case.
    pub space: Option<String>,
    /// The `space units` field, one unit per space axis, unquoted.
    pub space_units: Option<Vec<String>>,
    pub kinds: Option<Vec<String>>,
    pub byte_skip: i64,
    pub line_skip: u64,
    pub data_file: Option<String>,
    /// Bytes of the header up to and including the blank line (where attached data starts).
    pub header_bytes: u64,
}

/// Maps an NRRD `type` spelling to our voxel types.
pub fn parse_type(s: &str) -> Option<VoxelType> {
    let t = match s.trim().to_ascii_lowercase().as_str() {
        "signed char" | "int8" | "int8_t" => VoxelType::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => VoxelType::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            VoxelType::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => {
            VoxelType::U16
        }
        "int" | "signed int" | "int32" | "int32_t" => VoxelType::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => VoxelType::U32,
        "float" => VoxelType::F32,
        "double" => VoxelType::F64,
        _ => return None,
    };
    Some(t)
}

/// The NRRD spelling we write for a voxel type.
pub fn type_name(t: VoxelType) -> &'static str {
    match t {
        VoxelType::U8 => "uint8",
        VoxelType::I8 => "int8",
        VoxelType::U16 => "uint16",
        VoxelType::I16 => "int16",
        VoxelType::U32 => "uint32",
        VoxelType::I32 => "int32",
        VoxelType::F32 => "float",
        VoxelType::F64 => "double",
    }
}

fn field_err(path: &Path, field: &str, msg: impl std::fmt::Display) -> FormatError {
    FormatError::invalid(path, format!("NRRD field \"{field}\": {msg}"))
}

fn parse_num<T: std::str::FromStr>(path: &Path, field: &str, s: &str) -> Result<T, FormatError> {
    s.trim()
        .parse::<T>()
        .map_err(|_| field_err(path, field, format!("{:?} is not a valid number", s.trim())))
}

fn parse_list<T: std::str::FromStr>(
    path: &Path,
    field: &str,
    s: &str,
    n: usize,
) -> Result<Vec<T>, FormatError> {
    let v: Vec<&str> = s.split_whitespace().collect();
    if v.len() != n {
        return Err(field_err(
            path,
            field,
            format!(
                "expected {n} values (one per axis), found {}: {s:?}",
                v.len()
            ),
        ));
    }
    v.iter().map(|t| parse_num(path, field, t)).collect()
}

/// Parses `(1,0,0)` vectors and `none` entries.
fn parse_vectors(path: &Path, field: &str, s: &str) -> Result<Vec<Option<Vec<f64>>>, FormatError> {
    let mut out = Vec::new();
    let mut rest = s.trim();
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix('(') {
            let end = r
                .find(')')
                .ok_or_else(|| field_err(path, field, format!("unclosed '(' in {s:?}")))?;
            let comps: Result<Vec<f64>, _> = r[..end]
                .split(',')
                .map(|c| parse_num::<f64>(path, field, c))
                .collect();
            let comps = comps?;
            if comps.iter().any(|c| !c.is_finite()) {
                return Err(field_err(
                    path,
                    field,
                    format!("non-finite component in {s:?}"),
                ));
            }
            out.push(Some(comps));
            rest = r[end + 1..].trim_start();
        } else if rest
            .get(..4)
            .is_some_and(|w| w.eq_ignore_ascii_case("none"))
        {
            out.push(None);
            rest = rest[4..].trim_start();
        } else {
            return Err(field_err(
                path,
                field,
                format!("expected vectors like (1,0,0) or none, found {rest:?}"),
            ));
        }
    }
    Ok(out)
}

/// Reads and parses the header of an NRRD file.
pub fn read_header(path: &Path) -> Result<NrrdHeader, FormatError> {
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut r = BufReader::new(f);
    parse_header(path, &mut r)
}

/// Parses an NRRD header from `r` (positioned at the magic), stopping after the blank line that
/// ends an attached header, or at the end of a detached one.
pub fn parse_header<R: BufRead>(path: &Path, r: &mut R) -> Result<NrrdHeader, FormatError> {
    let mut consumed: u64 = 0;
    let mut line = Vec::new();
    let mut read_line = |line: &mut Vec<u8>, consumed: &mut u64| -> Result<bool, FormatError> {
        line.clear();
        let n = (&mut *r)
            .take(MAX_HEADER_BYTES.saturating_sub(*consumed) + 1)
            .read_until(b'\n', line)
            .map_err(|e| FormatError::io(path, e))?;
        *consumed += n as u64;
        if *consumed > MAX_HEADER_BYTES {
            return Err(FormatError::invalid(
                path,
                format!("NRRD header is longer than {MAX_HEADER_BYTES} bytes"),
            ));
        }
        Ok(n > 0)
    };
    if !read_line(&mut line, &mut consumed)? {
        return Err(FormatError::invalid(
            path,
            "empty file, expected an NRRD header (NRRD0001..NRRD0005)",
        ));
    }
    let magic = String::from_utf8_lossy(&line).trim_end().to_string();
    if !magic.starts_with("NRRD") {
        return Err(FormatError::invalid(
            path,
            format!("not an NRRD file: expected magic NRRD000x, found {magic:?}"),
        ));
    }
    let mut dimension: Option<usize> = None;
    let mut sizes_s: Option<String> = None;
    let mut type_s: Option<String> = None;
    let mut encoding_s: Option<String> = None;
    let mut endian_s: Option<String> = None;
    let mut spacings_s: Option<String> = None;
    let mut dirs_s: Option<String> = None;
    let mut origin_s: Option<String> = None;
    let mut kinds_s: Option<String> = None;
    let mut space: Option<String> = None;
    let mut space_units: Option<Vec<String>> = None;
    let mut byte_skip: i64 = 0;
    let mut line_skip: u64 = 0;
    let mut data_file: Option<String> = None;
    loop {
        if !read_line(&mut line, &mut consumed)? {
            break; // end of a detached header
        }
        let text = std::str::from_utf8(&line).map_err(|_| {
            FormatError::invalid(path, "NRRD header line is not valid text (UTF-8)")
        })?;
        let text = text.trim_end_matches(['\n', '\r']);
        if text.is_empty() {
            break; // attached data follows
        }
        if text.starts_with('#') || text.contains(":=") && !text.contains(": ") {
            continue;
        }
        let Some((field, value)) = text.split_once(": ").or_else(|| text.split_once(':')) else {
            return Err(FormatError::invalid(
                path,
                format!("NRRD header line {text:?} is not \"field: value\""),
            ));
        };
        let field = field.trim().to_ascii_lowercase();
        let value = value.trim().to_string();
        match field.as_str() {
            "dimension" => {
                let d: usize = parse_num(path, "dimension", &value)?;
                dimension = Some(d);
            }
            "sizes" => sizes_s = Some(value),
            "type" => type_s = Some(value),
            "encoding" => encoding_s = Some(value),
            "endian" => endian_s = Some(value),
            "spacings" => spacings_s = Some(value),
            "space directions" => dirs_s = Some(value),
            "space origin" => origin_s = Some(value),
            "kinds" => kinds_s = Some(value),
            "space" => space = Some(value.to_ascii_lowercase()),
            "space units" => {
                space_units = Some(
                    value
                        .split('"')
                        .map(str::trim)
                        .filter(|u| !u.is_empty())
                        .map(str::to_string)
                        .collect(),
                )
            }
            "byte skip" | "byteskip" => byte_skip = parse_num(path, "byte skip", &value)?,
            "line skip" | "lineskip" => line_skip = parse_num(path, "line skip", &value)?,
            "data file" | "datafile" => data_file = Some(value),
            _ => {}
        }
    }
    let dimension = dimension.ok_or_else(|| field_err(path, "dimension", "missing (required)"))?;
    if dimension != 3 && dimension != 4 {
        return Err(field_err(
            path,
            "dimension",
            format!("dimension {dimension} is not supported (need 3, or 4 with a time/list axis)"),
        ));
    }
    let sizes_s = sizes_s.ok_or_else(|| field_err(path, "sizes", "missing (required)"))?;
    let sizes: Vec<u64> = parse_list(path, "sizes", &sizes_s, dimension)?;
    if sizes.contains(&0) {
        return Err(field_err(
            path,
            "sizes",
            format!("every size must be at least 1, found {sizes_s:?}"),
        ));
    }
    let type_s = type_s.ok_or_else(|| field_err(path, "type", "missing (required)"))?;
    let voxel_type = parse_type(&type_s).ok_or_else(|| {
        field_err(
            path,
            "type",
            format!("unknown or unsupported type {type_s:?} (supported: 8-, 16-, 32-bit integers, float, double)"),
        )
    })?;
    let encoding_s = encoding_s.ok_or_else(|| field_err(path, "encoding", "missing (required)"))?;
    let encoding = match encoding_s.to_ascii_lowercase().as_str() {
        "raw" => NrrdEncoding::Raw,
        "gzip" | "gz" => NrrdEncoding::Gzip,
        other => {
            return Err(field_err(
                path,
                "encoding",
                format!("encoding {other:?} is not supported (supported: raw, gzip)"),
            ));
        }
    };
    let endian = match &endian_s {
        Some(s) => Some(match s.to_ascii_lowercase().as_str() {
            "little" => Endian::Little,
            "big" => Endian::Big,
            _ => {
                return Err(field_err(
                    path,
                    "endian",
                    format!("expected little or big, found {s:?}"),
                ));
            }
        }),
        None if voxel_type.size_bytes() > 1 => {
            return Err(field_err(
                path,
                "endian",
                format!("missing (required for type {type_s})"),
            ));
        }
        None => None,
    };
    let spacings = match &spacings_s {
        Some(s) => Some(parse_list::<f64>(path, "spacings", s, dimension)?),
        None => None,
    };
    let space_directions = match &dirs_s {
        Some(s) => {
            let v = parse_vectors(path, "space directions", s)?;
            if v.len() != dimension {
                return Err(field_err(
                    path,
                    "space directions",
                    format!(
                        "expected {dimension} entries (one per axis), found {}",
                        v.len()
                    ),
                ));
            }
            Some(v)
        }
        None => None,
    };
    let space_origin = match &origin_s {
        Some(s) => match parse_vectors(path, "space origin", s)?.as_slice() {
            [Some(v)] => Some(v.clone()),
            _ => {
                return Err(field_err(
                    path,
                    "space origin",
                    format!("expected one vector like (0,0,0), found {s:?}"),
                ));
            }
        },
        None => None,
    };
    let kinds = match &kinds_s {
        Some(s) => {
            let v: Vec<String> = s
                .split_whitespace()
                .map(|k| k.to_ascii_lowercase())
                .collect();
            if v.len() != dimension {
                return Err(field_err(
                    path,
                    "kinds",
                    format!("expected {dimension} entries, found {}", v.len()),
                ));
            }
            Some(v)
        }
        None => None,
    };
    if byte_skip < -1 {
        return Err(field_err(
            path,
            "byte skip",
            format!("must be -1 or more, found {byte_skip}"),
        ));
    }
    if byte_skip == -1 && encoding != NrrdEncoding::Raw {
        return Err(field_err(
            path,
            "byte skip",
            "-1 is only valid with raw encoding",
        ));
    }
    if let Some(df) = &data_file
        && (df.starts_with("LIST") || df.contains('%'))
    {
        return Err(field_err(
            path,
            "data file",
            format!("multi-file data ({df:?}) is not supported"),
        ));
    }
    Ok(NrrdHeader {
        dimension,
        sizes,
        voxel_type,
        encoding,
        endian,
        spacings,
        space_directions,
        space_origin,
        space,
        space_units,
        kinds,
        byte_skip,
        line_skip,
        data_file,
        header_bytes: consumed,
    })
}

/// Where the time / list axis of a 4D file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TimeAxis {
    None,
    First,
    Last,
}

fn kind_is_spatial(k: &str) -> Option<bool> {
    match k {
        "domain" | "space" => Some(true),
        "???" | "none" | "" => None,
        _ => Some(false),
    }
}

fn time_axis(path: &Path, h: &NrrdHeader) -> Result<TimeAxis, FormatError> {
    if h.dimension == 3 {
        return Ok(TimeAxis::None);
    }
    if let Some(k) = &h.kinds {
        let ns: Vec<bool> = k
            .iter()
            .map(|k| kind_is_spatial(k) == Some(false))
            .collect();
        if ns[1] || ns[2] {
            return Err(field_err(
                path,
                "kinds",
                format!("the time/list axis must be the first or last, found {k:?}"),
            ));
        }
        match (ns[0], ns[3]) {
            (true, true) => {
                return Err(field_err(
                    path,
                    "kinds",
                    format!("only one non-spatial axis is supported, found {k:?}"),
                ));
            }
            (true, false) => return Ok(TimeAxis::First),
            (false, true) => return Ok(TimeAxis::Last),
            (false, false) => {}
        }
    }
    if let Some(d) = &h.space_directions {
        match (d[0].is_none(), d[3].is_none()) {
            (true, false) => return Ok(TimeAxis::First),
            (false, true) => return Ok(TimeAxis::Last),
            _ => {}
        }
    }
    Ok(TimeAxis::Last)
}

/// Where and how the samples of a file are read; can be opened again (for interleaved time).
#[derive(Debug, Clone)]
struct DataPlan {
    data_path: PathBuf,
    /// Byte offset in the data file where the raw samples / the gzip stream start.
    offset: u64,
    encoding: NrrdEncoding,
    /// Decompressed bytes to skip (gzip only).
    skip_decoded: u64,
    total: u64,
    voxel_type: VoxelType,
    endian: Endian,
    need: String,
    allow_trailing: bool,
}

impl DataPlan {
    fn open_stream(&self) -> Result<SampleStream, FormatError> {
        let p = &self.data_path;
        let mut f = File::open(p).map_err(|e| FormatError::io(p, e))?;
        f.seek(SeekFrom::Start(self.offset))
            .map_err(|e| FormatError::io(p, e))?;
        match self.encoding {
            NrrdEncoding::Raw => Ok(SampleStream::new(
                p,
                Box::new(f),
                StreamKind::Plain,
                self.voxel_type,
                self.endian,
                self.total,
                self.need.clone(),
            )
            .allow_trailing(self.allow_trailing)),
            NrrdEncoding::Gzip => {
                let mut r = BufReader::with_capacity(READ_BUFFER_BYTES, f);
                check_gzip_magic(p, &mut r)?;
                let mut s = SampleStream::new(
                    p,
                    gzip_source(r),
                    StreamKind::Gzip,
                    self.voxel_type,
                    self.endian,
                    self.total,
                    self.need.clone(),
                )
                .allow_trailing(self.allow_trailing);
                s.skip(self.skip_decoded)?;
                Ok(s)
            }
        }
    }
}

/// Counts the bytes of `lines` newline-terminated lines starting at `offset`.
fn skip_lines(path: &Path, offset: u64, lines: u64) -> Result<u64, FormatError> {
    if lines == 0 {
        return Ok(offset);
    }
    let mut f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    f.seek(SeekFrom::Start(offset))
        .map_err(|e| FormatError::io(path, e))?;
    let mut r = BufReader::new(f);
    let mut pos = offset;
    let mut buf = Vec::new();
    for i in 0..lines {
        buf.clear();
        let n = r
            .read_until(b'\n', &mut buf)
            .map_err(|e| FormatError::io(path, e))?;
        if n == 0 || buf.last() != Some(&b'\n') {
            return Err(field_err(
                path,
                "line skip",
                format!("file ends after {i} of the {lines} lines to skip"),
            ));
        }
        pos += n as u64;
    }
    Ok(pos)
}

/// The orientation of the spatial axes: `space directions` (in RAS or LPS as `space` names
/// it, LAS turned into RAS) and `space origin`, with `space units`; the identity when the
/// directions are missing, not 3-vectors, or sheared (with a warning).
fn nrrd_space(path: &Path, h: &NrrdHeader, spatial: [usize; 3]) -> Space {
    let unit = h.space_units.as_ref().and_then(|u| {
        let first = u.first()?;
        u.iter()
            .all(|v| v == first)
            .then(|| unit_name(first))
            .flatten()
    });
    let Some(dirs) = &h.space_directions else {
        return Space::default().with_unit(unit);
    };
    let (frame, flip_x) = match h.space.as_deref() {
        Some("right-anterior-superior" | "ras") => (Frame::Ras, false),
        Some("left-anterior-superior" | "las") => (Frame::Ras, true),
        Some("left-posterior-superior" | "lps") => (Frame::Lps, false),
        _ => (Frame::Unspecified, false),
    };
    let flip = |v: &[f64]| -> Option<[f64; 3]> {
        let v: [f64; 3] = v.try_into().ok()?;
        Some(if flip_x { [-v[0], v[1], v[2]] } else { v })
    };
    let steps: Option<Vec<[f64; 3]>> = spatial
        .iter()
        .map(|&ax| dirs.get(ax)?.as_deref().and_then(flip))
        .collect();
    let origin = match &h.space_origin {
        Some(o) => flip(o),
        None => Some([0.0; 3]),
    };
    let found = match (steps, origin) {
        (Some(s), Some(o)) => Space::from_steps([s[0], s[1], s[2]], o, frame),
        _ => None,
    };
    match found {
        Some((space, _)) => space.with_unit(unit),
        None => {
            tracing::warn!(
                path = %path.display(),
                "NRRD space directions / origin are not three perpendicular 3-vectors; orientation ignored"
            );
            Space::default().with_unit(unit)
        }
    }
}

/// Opens an NRRD file (`.nrrd` attached or `.nhdr` detached).
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    Ok(open_with_batch(path, opts, INTERLEAVED_BATCH_BYTES)?.0)
}

/// [`open`], with the memory a pass over a time-first file gathers its steps in; also returns
/// that reader's count of passes (for the tests).
fn open_with_batch(
    path: &Path,
    opts: &OpenOptions,
    batch_bytes: usize,
) -> Result<(Box<dyn VolumeReader>, Arc<AtomicU64>), FormatError> {
    let h = read_header(path)?;
    let taxis = time_axis(path, &h)?;
    let (spatial, t_idx): ([usize; 3], Option<usize>) = match taxis {
        TimeAxis::None => ([0, 1, 2], None),
        TimeAxis::First => ([1, 2, 3], Some(0)),
        TimeAxis::Last => ([0, 1, 2], Some(3)),
    };
    let dims = Dims::new(
        h.sizes[spatial[0]],
        h.sizes[spatial[1]],
        h.sizes[spatial[2]],
    );
    let steps = t_idx.map_or(1, |i| h.sizes[i]);
    let vt = h.voxel_type;
    let total = crate::raw::checked_data_bytes(dims, vt, steps)
        .ok_or_else(|| field_err(path, "sizes", format!("{:?} is too large", h.sizes)))?;
    if dims.checked_voxels().is_none_or(|v| v > 1 << 48) {
        return Err(field_err(
            path,
            "sizes",
            format!("{:?} is too large", h.sizes),
        ));
    }

    // Spacing: direction norms, else spacings, else the caller's, else 1.
    let mut sp = opts.spacing.unwrap_or_default().to_array();
    for (out, &ax) in sp.iter_mut().zip(spatial.iter()) {
        let from_dirs = h
            .space_directions
            .as_ref()
            .and_then(|d| d[ax].as_ref())
            .map(|v| v.iter().map(|c| c * c).sum::<f64>().sqrt());
        let from_spacings = h.spacings.as_ref().map(|s| s[ax].abs());
        if let Some(v) = from_dirs
            .or(from_spacings)
            .filter(|v| v.is_finite() && *v > 0.0)
        {
            *out = v;
        }
    }
    let spacing = Spacing::from_array(sp);
    if !spacing.is_valid() {
        return Err(field_err(
            path,
            "spacings",
            format!("spacing {spacing} is not positive and finite"),
        ));
    }
    let space = nrrd_space(path, &h, spatial);
    let time_step_seconds = opts.time_step_seconds.or_else(|| {
        let i = t_idx?;
        h.spacings
            .as_ref()
            .map(|s| s[i])
            .filter(|v| v.is_finite() && *v > 0.0)
    });

    // The data file and where the samples start.
    let (data_path, start) = match &h.data_file {
        Some(df) => {
            let p = Path::new(df);
            let p = if p.is_absolute() {
                p.to_path_buf()
            } else {
                path.parent().map_or_else(|| p.to_path_buf(), |d| d.join(p))
            };
            (p, 0)
        }
        None => (path.to_path_buf(), h.header_bytes),
    };
    if h.data_file.is_some() {
        match std::fs::metadata(&data_path) {
            Err(e) => {
                return Err(FormatError::invalid(
                    path,
                    format!(
                        "cannot open the data file {} that the header names: {e}",
                        data_path.display()
                    ),
                ));
            }
            // A FIFO or a device (`data file: /dev/stdin`) would block or never end.
            Ok(m) if !m.is_file() => {
                return Err(FormatError::invalid(
                    path,
                    format!(
                        "the data file {} that the header names is not a regular file",
                        data_path.display()
                    ),
                ));
            }
            Ok(_) => {}
        }
    }
    let after_lines = skip_lines(&data_path, start, h.line_skip)?;
    let data_len = std::fs::metadata(&data_path)
        .map_err(|e| FormatError::io(&data_path, e))?
        .len();
    let need = describe_data(dims, vt, steps);
    let endian = h.endian.unwrap_or(Endian::Little);
    let (offset, skip_decoded) = match h.encoding {
        NrrdEncoding::Raw => {
            let off = if h.byte_skip == -1 {
                if data_len < after_lines.saturating_add(total) {
                    return Err(FormatError::invalid(
                        &data_path,
                        format!(
                            "file has {data_len} bytes, {need} need {total} after the {after_lines}-byte header"
                        ),
                    ));
                }
                data_len - total
            } else {
                after_lines.saturating_add(h.byte_skip as u64)
            };
            check_plain_size(&data_path, data_len, off, total, &need, opts.allow_trailing)?;
            (off, 0)
        }
        NrrdEncoding::Gzip => (after_lines, h.byte_skip.max(0) as u64),
    };
    let plan = DataPlan {
        data_path: data_path.clone(),
        offset,
        encoding: h.encoding,
        skip_decoded,
        total,
        voxel_type: vt,
        endian,
        need,
        allow_trailing: opts.allow_trailing,
    };
    let enc = match h.encoding {
        NrrdEncoding::Raw => "raw",
        NrrdEncoding::Gzip => "gzip",
    };
    let header = VolumeHeader {
        dims,
        voxel_type: vt,
        spacing,
        time_steps: steps,
        time_step_seconds,
        source: format!(
            "{} (NRRD {enc} {vt}{})",
            path.display(),
            if h.data_file.is_some() {
                ", detached"
            } else {
                ""
            }
        ),
        space,
    };
    let stream = plan.open_stream()?;
    let passes = Arc::new(AtomicU64::new(0));
    if taxis == TimeAxis::First && steps > 1 {
        let r = InterleavedReader::new(header, plan, stream, steps, batch_bytes, passes.clone());
        Ok((Box::new(r), passes))
    } else {
        Ok((Box::new(StreamReader::new(header, stream)), passes))
    }
}

/// Reads a 4D file whose first (fastest) axis is time: each voxel of the file holds all its
/// time steps, so time step `t` is every `steps`-th sample. One pass over the data gathers as
/// many steps as fit in [`INTERLEAVED_BATCH_BYTES`] (a batch: each voxel's samples of those
/// steps, kept interleaved as in the file), and the batch's steps are then handed out slice by
/// slice; the next pass gathers the next batch. A file whose steps all fit is read once, and
/// the reads grow as steps / batch, not as steps² (a 128×128×60 f32 series of 300 steps is read
/// 3 times, not 300). A step larger than half the batch is streamed from the file on its own
/// pass.
struct InterleavedReader {
    header: VolumeHeader,
    plan: DataPlan,
    stream: SampleStream,
    steps: u64,
    step: u64,
    z: u64,
    /// Steps gathered per pass (1: each step streamed straight from the file).
    batch_steps: u64,
    /// The steps `batch_start..batch_start + batch_len` of every voxel read so far in this pass,
    /// interleaved (`voxel × batch_len + k`); empty when streaming.
    batch: Vec<u8>,
    batch_start: u64,
    batch_len: u64,
    /// Whether the stream is at the start of the data (a fresh pass needs no reopening).
    fresh: bool,
    /// Passes over the data so far.
    passes: Arc<AtomicU64>,
    scratch: Vec<u8>,
}

/// Memory that gathers the steps of one pass over a time-first 4D file.
const INTERLEAVED_BATCH_BYTES: usize = 128 << 20;

impl InterleavedReader {
    fn new(
        header: VolumeHeader,
        plan: DataPlan,
        stream: SampleStream,
        steps: u64,
        batch_bytes: usize,
        passes: Arc<AtomicU64>,
    ) -> Self {
        let step_bytes = header.dims.voxels() * header.voxel_type.size_bytes() as u64;
        let batch_steps = (batch_bytes as u64 / step_bytes.max(1)).clamp(1, steps);
        InterleavedReader {
            header,
            plan,
            stream,
            steps,
            step: 0,
            z: 0,
            batch_steps: if batch_steps >= 2 { batch_steps } else { 1 },
            batch: Vec::new(),
            batch_start: 0,
            batch_len: 0,
            fresh: true,
            passes,
            scratch: Vec::new(),
        }
    }

    /// Starts a pass over the data at its first sample.
    fn rewind(&mut self) -> Result<(), FormatError> {
        if !self.fresh {
            self.stream = self.plan.open_stream()?;
        }
        self.fresh = false;
        self.passes.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Reads the steps `batch_start..batch_start + batch_len` of the next `voxels` voxels of the
    /// pass into `batch` (a z-slice at a time, so a short file fails where it ends).
    fn gather(&mut self, voxels: usize) -> Result<(), FormatError> {
        let es = self.header.voxel_type.size_bytes();
        let group = es * self.steps as usize;
        let (k0, kn) = (self.batch_start as usize * es, self.batch_len as usize * es);
        let per = (INTERLEAVED_CHUNK_BYTES / group).max(1);
        let mut left = voxels;
        while left > 0 {
            let n = left.min(per);
            self.scratch.resize(n * group, 0);
            self.stream.read(&mut self.scratch)?;
            for src in self.scratch.chunks_exact(group) {
                self.batch.extend_from_slice(&src[k0..k0 + kn]);
            }
            left -= n;
        }
        Ok(())
    }

    /// Streams slice `self.z` of step `self.step` straight from the file into `slice`.
    fn stream_slice(&mut self, slice: &mut [u8]) -> Result<(), FormatError> {
        let es = self.header.voxel_type.size_bytes();
        let t = self.steps as usize;
        let step = self.step as usize;
        let group = es * t; // bytes of one voxel, all steps
        if group <= INTERLEAVED_CHUNK_BYTES {
            // Read whole voxel groups in chunks and pick this step's sample.
            let per = INTERLEAVED_CHUNK_BYTES / group;
            for dst in slice.chunks_mut(per * es) {
                let n = dst.len() / es;
                self.scratch.resize(n * group, 0);
                self.stream.read(&mut self.scratch)?;
                for (d, src) in dst
                    .chunks_exact_mut(es)
                    .zip(self.scratch.chunks_exact(group))
                {
                    d.copy_from_slice(&src[step * es..(step + 1) * es]);
                }
            }
        } else {
            // Very many steps: skip to this step's sample in each voxel group.
            for d in slice.chunks_exact_mut(es) {
                self.stream.discard((step * es) as u64)?;
                self.stream.read(d)?;
                self.stream.discard(((t - step - 1) * es) as u64)?;
            }
        }
        Ok(())
    }
}

impl VolumeReader for InterleavedReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        check_whole_slices(&self.header, out.len())?;
        let sb = self.header.slice_bytes();
        let es = self.header.voxel_type.size_bytes();
        let slice_voxels = sb / es;
        for slice in out.chunks_exact_mut(sb) {
            if self.z == self.header.dims.z {
                self.z = 0;
                self.step += 1;
            }
            if self.step >= self.steps {
                return Err(FormatError::Usage(format!(
                    "{}: read past the last time step",
                    self.header.source
                )));
            }
            if self.z == 0
                && (self.batch_steps == 1 || self.step >= self.batch_start + self.batch_len)
            {
                // A new pass: this step (and, batched, the ones after it that fit).
                self.rewind()?;
                self.batch.clear();
                self.batch_start = self.step;
                self.batch_len = self.batch_steps.min(self.steps - self.step);
            }
            if self.batch_steps == 1 {
                self.stream_slice(slice)?;
            } else {
                // The first step of a batch reads its slice from the file; later steps find it.
                let (k, b) = (
                    (self.step - self.batch_start) as usize,
                    self.batch_len as usize,
                );
                let first = slice_voxels * self.z as usize;
                if k == 0 {
                    self.gather(slice_voxels)?;
                }
                let rows = &self.batch[first * b * es..(first + slice_voxels) * b * es];
                for (d, src) in slice.chunks_exact_mut(es).zip(rows.chunks_exact(b * es)) {
                    d.copy_from_slice(&src[k * es..(k + 1) * es]);
                }
            }
            self.z += 1;
        }
        Ok(())
    }
}

/// The header text Voltile writes for `header` (ends with the line before the blank line).
pub fn header_text(
    header: &VolumeHeader,
    endian: Endian,
    encoding: NrrdEncoding,
    data_file: Option<&str>,
) -> String {
    let d = header.dims;
    let s = header.spacing;
    let mut t = String::from("NRRD0004\n# written by Voltile\n");
    t += &format!("type: {}\n", type_name(header.voxel_type));
    // An oriented volume is written with space directions (which carry the spacing), others
    // with spacings, as before.
    let space = &header.space;
    let plain = Space::default();
    let oriented = space.frame != Frame::Unspecified
        || space.origin != plain.origin
        || space.directions != plain.directions
        || space.units.iter().any(|u| *u != space.units[0]);
    let spatial_spacings = if oriented {
        "nan nan nan".to_string()
    } else {
        format!("{} {} {}", s.x, s.y, s.z)
    };
    if header.time_steps > 1 {
        let ts = header
            .time_step_seconds
            .map_or("nan".to_string(), |v| v.to_string());
        t += "dimension: 4\n";
        t += &format!("sizes: {} {} {} {}\n", d.x, d.y, d.z, header.time_steps);
        t += &format!("spacings: {spatial_spacings} {ts}\n");
        t += "kinds: domain domain domain time\n";
    } else {
        t += "dimension: 3\n";
        t += &format!("sizes: {} {} {}\n", d.x, d.y, d.z);
        if !oriented {
            t += &format!("spacings: {spatial_spacings}\n");
        }
        t += "kinds: domain domain domain\n";
    }
    if oriented {
        let vector = |v: [f64; 3]| format!("({},{},{})", v[0], v[1], v[2]);
        t += match space.frame {
            Frame::Ras => "space: right-anterior-superior\n",
            Frame::Lps => "space: left-posterior-superior\n",
            Frame::Unspecified => "space: 3D-right-handed\n",
        };
        let sp = s.to_array();
        let dirs: Vec<String> = (0..3)
            .map(|a| vector(space.directions[a].map(|c| c * sp[a])))
            .collect();
        let none = if header.time_steps > 1 { " none" } else { "" };
        t += &format!("space directions: {}{none}\n", dirs.join(" "));
        t += &format!("space origin: {}\n", vector(space.origin));
        if let Some(u) = &space.units[0]
            && space.units.iter().all(|v| v.as_ref() == Some(u))
        {
            t += &format!("space units: \"{u}\" \"{u}\" \"{u}\"\n");
        }
    }
    if header.voxel_type.size_bytes() > 1 {
        t += &format!("endian: {}\n", endian_name(endian));
    }
    t += match encoding {
        NrrdEncoding::Raw => "encoding: raw\n",
        NrrdEncoding::Gzip => "encoding: gzip\n",
    };
    if let Some(df) = data_file {
        t += &format!("data file: {df}\n");
    }
    t
}

/// Creates an NRRD writer: attached (`x.nrrd`: header, blank line, data) or detached (`x.nhdr`
/// plus `x.raw` / `x.raw.gz`, both published on finish).
pub fn create(
    path: &Path,
    header: &VolumeHeader,
    endian: Endian,
    encoding: NrrdEncoding,
    detached: bool,
) -> Result<Box<dyn VolumeWriter>, FormatError> {
    let enc = match encoding {
        NrrdEncoding::Raw => Encoding::Plain,
        NrrdEncoding::Gzip => Encoding::Gzip,
    };
    if detached {
        let stem = path
            .file_stem()
            .ok_or_else(|| FormatError::Usage(format!("{}: not a file path", path.display())))?
            .to_string_lossy()
            .to_string();
        let data_name = match encoding {
            NrrdEncoding::Raw => format!("{stem}.raw"),
            NrrdEncoding::Gzip => format!("{stem}.raw.gz"),
        };
        let data_path = path.with_file_name(&data_name);
        let text = header_text(header, endian, encoding, Some(&data_name));
        let w = StreamWriter::create(
            &data_path,
            header,
            endian,
            enc,
            &[],
            vec![(path.to_path_buf(), text.into_bytes())],
        )?;
        Ok(Box::new(w))
    } else {
        let mut text = header_text(header, endian, encoding, None);
        text.push('\n');
        let w = StreamWriter::create(path, header, endian, enc, text.as_bytes(), Vec::new())?;
        Ok(Box::new(w))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A time-first file of `steps` steps of 4×3×2 u16, each voxel's samples together, read
    /// with a batch of `batch_steps` steps: every step equals the step-major truth, and the
    /// data is read once per batch (the last partial), or once per step when a step does not
    /// fit in half the batch (streamed).
    #[test]
    fn time_first_files_are_read_once_per_batch_of_steps() {
        let dir = std::env::temp_dir().join(format!("voltile-nrrd-batch-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (nvox, steps) = (24usize, 10usize);
        let value = |t: usize, v: usize| (t * 1000 + v * 7) as u16;
        let mut body = Vec::new();
        for v in 0..nvox {
            for t in 0..steps {
                body.extend_from_slice(&value(t, v).to_le_bytes());
            }
        }
        let mut file = format!(
            "NRRD0004\ntype: ushort\ndimension: 4\nsizes: {steps} 4 3 2\nkinds: time domain domain domain\nendian: little\nencoding: raw\n\n"
        )
        .into_bytes();
        file.extend(&body);
        let path = dir.join("tfirst.nrrd");
        std::fs::write(&path, &file).unwrap();
        let step_bytes = nvox * 2;
        // (batch in steps, passes expected); 1 step per batch means streamed.
        for (batch, passes) in [(10, 1), (16, 1), (4, 3), (2, 5), (1, 10)] {
            let (mut r, count) =
                open_with_batch(&path, &OpenOptions::default(), batch * step_bytes).unwrap();
            assert_eq!(r.header().time_steps, steps as u64);
            let mut slice = vec![0u8; 4 * 3 * 2];
            for t in 0..steps {
                for z in 0..2 {
                    r.read_slices(&mut slice).unwrap();
                    let got: Vec<u16> = slice
                        .chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]]))
                        .collect();
                    let want: Vec<u16> = (0..12).map(|i| value(t, z * 12 + i)).collect();
                    assert_eq!(got, want, "batch {batch}, step {t}, z {z}");
                }
            }
            assert!(r.read_slices(&mut slice).is_err(), "past the last step");
            assert_eq!(
                count.load(Ordering::Relaxed),
                passes,
                "batch of {batch} steps"
            );
        }
        // A file cut short fails where it ends, in any mode.
        std::fs::write(&path, &file[..file.len() - 5]).unwrap();
        for batch in [10, 1] {
            let opened = open_with_batch(&path, &OpenOptions::default(), batch * step_bytes);
            if let Ok((mut r, _)) = opened {
                let mut all = vec![0u8; 4 * 3 * 2 * 2 * steps];
                assert!(r.read_slices(&mut all).is_err(), "batch {batch}");
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn type_spellings() {
        for (s, t) in [
            ("unsigned char", VoxelType::U8),
            ("signed char", VoxelType::I8),
            ("short int", VoxelType::I16),
            ("unsigned short int", VoxelType::U16),
            ("uint", VoxelType::U32),
            ("int32_t", VoxelType::I32),
            ("float", VoxelType::F32),
            ("double", VoxelType::F64),
        ] {
            assert_eq!(parse_type(s), Some(t), "{s}");
        }
        assert_eq!(parse_type("int64"), None);
        assert_eq!(parse_type("block"), None);
        for t in VoxelType::ALL {
            assert_eq!(parse_type(type_name(t)), Some(t));
        }
    }

    #[test]
    fn vectors() {
        let p = Path::new("x.nrrd");
        let v = parse_vectors(p, "space directions", "none (1, 0,0) (0,2,0)  (0,0,3.5)").unwrap();
        assert_eq!(v.len(), 4);
        assert!(v[0].is_none());
        assert_eq!(v[3], Some(vec![0.0, 0.0, 3.5]));
        assert!(parse_vectors(p, "space directions", "(1,0,0").is_err());
        assert!(parse_vectors(p, "space directions", "(1,a,0)").is_err());
    }
}
