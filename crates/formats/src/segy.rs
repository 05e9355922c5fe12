//! SEG-Y (rev 0 / rev 1) reader: a post-stack 3D survey as an f32 cube, streamed one inline at a
//! time.
//!
//! Layout read: a 3200-byte textual header (EBCDIC or ASCII, detected), a 400-byte binary header
//! (sample interval, samples per trace, data format code, revision, number of extended textual
//! headers), the extended textual headers (rev 1; a count of -1 means "until the
//! `((SEG: EndText))` stanza"), then traces of a 240-byte header plus samples. Big-endian as the
//! standard says; a file whose format code only makes sense little-endian is read little-endian.
//! Sample formats: 1 = IBM float (converted here, [`ibm_to_f32`]), 2 = i32, 3 = i16, 5 = IEEE
//! f32, 6 = IEEE f64, 8 = i8, 10 = u32, 11 = u16, 16 = u8. Output is always F32.
//!
//! **Axis convention.** SEG-Y is trace-ordered, and Voltile streams z-slices, so the volume axes are
//! **x = time/depth sample, y = crossline, z = inline**: each z-slice is one inline, a contiguous
//! block of traces in an inline-sorted file, and streaming needs no transpose. (A viewer wanting
//! time slices swaps axes after import.)
//!
//! Geometry: inline and crossline numbers come from trace-header bytes 189 and 193 (rev 1). When
//! they are present (not all zero) and consistent (no two traces share a position, steps are
//! regular, the grid is not much larger than the trace count), y and z span the crossline and
//! inline ranges at their steps, in any trace order; **positions with no trace (an irregular
//! survey) are filled with 0**. Otherwise traces are taken in file order: dims from
//! `OpenOptions::dims` (x must equal the samples per trace, y·z the trace count), else y = traces
//! per ensemble from the binary header when it divides the count, else one inline of all traces.
//! `OpenOptions::dims` also overrides the headers. Spacing is `OpenOptions::spacing`; else, when
//! the grid came from the headers and the traces carry coordinates (CDP X/Y, else source X/Y,
//! with the coordinate scalar), the distances between neighbouring crosslines and inlines, and
//! the sample interval in ms as the x spacing (1 ms per length unit: the aspect of a time
//! section at 2000 m/s two-way); else 1,1,1. The source text names which.
//!
//! **Tolerance.** Real files often carry trace headers whose sample count (bytes 115-116)
//! disagrees with the binary header's. As segyio does, the binary header's count is used when
//! the file size fits it, with a warning that names the first disagreeing trace; the first
//! trace header's count when only it fits the size; an error when neither does.
//!
//! Opening scans every trace header (240 bytes each) to check the sample counts and build the
//! grid; the grid map costs 4 bytes per (inline, crossline) position. Reading holds one trace.

use crate::{FormatError, OpenOptions, VolumeHeader, VolumeReader};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use voltile_core::{Dims, Frame, Space, Spacing, VoxelType};

const TEXT_BYTES: u64 = 3200;
const BINARY_BYTES: u64 = 400;
const TRACE_HEADER_BYTES: u64 = 240;

/// Converts an IBM System/360 single-precision float (given as its 32 bits, already in native
/// order) to the nearest IEEE f32. Values beyond f32's range become ±infinity, tiny ones
/// denormals or zero.
pub fn ibm_to_f32(bits: u32) -> f32 {
    let negative = bits >> 31 == 1;
    let exponent = ((bits >> 24) & 0x7f) as i64;
    let fraction = bits & 0x00ff_ffff;
    // value = 0.fraction (24 bits) × 16^(exponent − 64) = fraction × 2^(4·(exponent − 64) − 24).
    // The product is exact in f64 (24-bit mantissa, exponent within ±300); the one rounding is
    // the final conversion to f32.
    let e2 = 4 * (exponent - 64) - 24;
    let scale = f64::from_bits(((e2 + 1023) as u64) << 52);
    let v = fraction as f64 * scale;
    (if negative { -v } else { v }) as f32
}

/// Decodes EBCDIC (code page 037) text to ASCII; unprintable bytes become spaces.
pub fn ebcdic_to_ascii(b: &[u8]) -> String {
    b.iter().map(|&c| ebcdic_char(c).unwrap_or(' ')).collect()
}

fn ebcdic_char(c: u8) -> Option<char> {
    let ch = match c {
        0x40 => ' ',
        0x4B => '.',
        0x4C => '<',
        0x4D => '(',
        0x4E => '+',
        0x4F => '|',
        0x50 => '&',
        0x5A => '!',
        0x5B => '$',
        0x5C => '*',
        0x5D => ')',
        0x5E => ';',
        0x60 => '-',
        0x61 => '/',
        0x6B => ',',
        0x6C => '%',
        0x6D => '_',
        0x6E => '>',
        0x6F => '?',
        0x7A => ':',
        0x7B => '#',
        0x7C => '@',
        0x7D => '\'',
        0x7E => '=',
        0x7F => '"',
        0x81..=0x89 => (b'a' + (c - 0x81)) as char,
        0x91..=0x99 => (b'j' + (c - 0x91)) as char,
        0xA2..=0xA9 => (b's' + (c - 0xA2)) as char,
        0xC1..=0xC9 => (b'A' + (c - 0xC1)) as char,
        0xD1..=0xD9 => (b'J' + (c - 0xD1)) as char,
        0xE2..=0xE9 => (b'S' + (c - 0xE2)) as char,
        0xF0..=0xF9 => (b'0' + (c - 0xF0)) as char,
        _ => return None,
    };
    Some(ch)
}

/// Textual header bytes as text, detecting EBCDIC vs ASCII by which reading has more letters,
/// digits and spaces.
pub fn decode_text(b: &[u8]) -> String {
    let ascii = b
        .iter()
        .filter(|c| c.is_ascii_alphanumeric() || **c == b' ')
        .count();
    let ebcdic = b
        .iter()
        .filter(|&&c| ebcdic_char(c).is_some_and(|ch| ch.is_ascii_alphanumeric() || ch == ' '))
        .count();
    if ebcdic > ascii {
        ebcdic_to_ascii(b)
    } else {
        b.iter()
            .map(|&c| {
                if (0x20..0x7f).contains(&c) {
                    c as char
                } else {
                    ' '
                }
            })
            .collect()
    }
}

/// Sample formats: (bytes per sample, name).
fn format_info(code: i16) -> Option<(usize, &'static str)> {
    Some(match code {
        1 => (4, "IBM float"),
        2 => (4, "int32"),
        3 => (2, "int16"),
        5 => (4, "IEEE float32"),
        6 => (8, "IEEE float64"),
        8 => (1, "int8"),
        10 => (4, "uint32"),
        11 => (2, "uint16"),
        16 => (1, "uint8"),
        _ => return None,
    })
}

/// What the headers of a SEG-Y file say, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct SegyInfo {
    /// The 3200-byte textual header as ASCII (40 lines of 80 characters, no line breaks).
    pub text: String,
    pub big_endian: bool,
    pub revision: u16,
    pub format_code: i16,
    pub sample_interval_us: u32,
    pub samples_per_trace: u64,
    pub trace_count: u64,
    /// Byte offset of the first trace.
    pub data_start: u64,
    /// `(first, last, step)` of the inline and crossline numbers, when the grid came from the
    /// trace headers.
    pub inlines: Option<(i64, i64, i64)>,
    pub crosslines: Option<(i64, i64, i64)>,
    /// Grid positions without a trace (filled with 0).
    pub missing_traces: u64,
    pub dims: Dims,
    /// Distance between neighbouring crosslines and between neighbouring inlines, from the
    /// trace coordinates (CDP X/Y, bytes 181-188, else source X/Y, bytes 73-80, scaled by
    /// bytes 71-72), in `length_unit`; when the grid came from the headers and they are set.
    pub trace_spacing: Option<(f64, f64)>,
    /// Where the traces are: origin at the first grid position (map coordinates, time 0),
    /// samples downwards, crosslines and inlines along their coordinate steps; when the
    /// coordinates give both steps and they are perpendicular.
    pub orientation: Option<Space>,
    /// The unit of the coordinates: binary header bytes 3255-3256 (1 metre, 2 foot).
    pub length_unit: Option<&'static str>,
    /// What the reader tolerated (trace headers that disagree with the sample count the file
    /// size fits), each naming where; also logged as warnings and kept in the source text.
    pub warnings: Vec<String>,
}

fn gcd(a: i64, b: i64) -> i64 {
    if b == 0 { a.abs() } else { gcd(b, a % b) }
}

/// One axis of the grid: sorted unique values → (first, last, step, count).
fn axis(values: &mut [i64]) -> Option<(i64, i64, i64, u64)> {
    values.sort_unstable();
    let mut step = 0;
    for w in values.windows(2) {
        if w[1] != w[0] {
            step = gcd(step, w[1] - w[0]);
        }
    }
    let (first, last) = (*values.first()?, *values.last()?);
    if step == 0 {
        return Some((first, last, 1, 1));
    }
    Some((first, last, step, ((last - first) / step + 1) as u64))
}

struct Layout {
    info: SegyInfo,
    /// Trace number for each (inline, crossline) position, z-major; `None` = file order.
    map: Option<Vec<u32>>,
}

const NO_TRACE: u32 = u32::MAX;

fn scan(path: &Path, opts: &OpenOptions) -> Result<Layout, FormatError> {
    let bad = |m: String| FormatError::invalid(path, m);
    let io = |e| FormatError::io(path, e);
    let mut f = File::open(path).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    if len < TEXT_BYTES + BINARY_BYTES {
        return Err(bad(format!(
            "file has {len} bytes; a SEG-Y file needs at least {} (3200-byte textual and 400-byte binary headers)",
            TEXT_BYTES + BINARY_BYTES
        )));
    }
    let mut head = vec![0u8; (TEXT_BYTES + BINARY_BYTES) as usize];
    f.read_exact(&mut head).map_err(io)?;
    let text = decode_text(&head[..TEXT_BYTES as usize]);
    let bin = &head[TEXT_BYTES as usize..];
    let be16 = |o: usize| i16::from_be_bytes([bin[o], bin[o + 1]]);
    let le16 = |o: usize| i16::from_le_bytes([bin[o], bin[o + 1]]);
    // Offsets within the binary header (file bytes 3213, 3217, 3221, 3225, 3501, 3505).
    let big = if format_info(be16(24)).is_some() {
        true
    } else if format_info(le16(24)).is_some() {
        false
    } else {
        return Err(bad(format!(
            "binary header data sample format code (bytes 3225-3226) is {}, expected 1, 2, 3, 5, 6, 8, 10, 11 or 16",
            be16(24)
        )));
    };
    let get16 = |o: usize| if big { be16(o) } else { le16(o) };
    let format_code = get16(24);
    let (sample_bytes, format_name) = format_info(format_code).unwrap_or((4, "?"));
    let tpe = get16(12);
    let sample_interval_us = get16(16) as u16 as u32;
    let mut ns = get16(20) as u16 as u64;
    let revision = get16(300) as u16;
    // Rev 1 writes 0x0100 (some writers write 1 or 2); rev 0 leaves the count unassigned.
    let rev1 = revision >= 0x0100 || revision == 1 || revision == 2;
    let n_ext = if rev1 { get16(304) } else { 0 };

    let mut data_start = TEXT_BYTES + BINARY_BYTES;
    if n_ext > 0 {
        data_start += n_ext as u64 * TEXT_BYTES;
    } else if n_ext == -1 {
        // Variable number of extended headers: up to and including the one that ends the text.
        let mut block = vec![0u8; TEXT_BYTES as usize];
        loop {
            if data_start + TEXT_BYTES > len {
                return Err(bad(
                    "extended textual headers (count -1) have no ((SEG: EndText)) stanza before the end of the file"
                        .into(),
                ));
            }
            f.read_exact(&mut block).map_err(io)?;
            data_start += TEXT_BYTES;
            let t = decode_text(&block).to_ascii_uppercase();
            if t.contains("SEG: ENDTEXT") || t.contains("SEG:ENDTEXT") {
                break;
            }
        }
    } else if n_ext < -1 {
        return Err(bad(format!(
            "number of extended textual headers (bytes 3505-3506) is {n_ext}"
        )));
    }
    if data_start + TRACE_HEADER_BYTES > len {
        return Err(bad(format!(
            "file has {len} bytes: no trace after the headers (traces start at byte {data_start})"
        )));
    }
    let mut th = [0u8; TRACE_HEADER_BYTES as usize];
    let th_i32 = |th: &[u8], o: usize| {
        let b = [th[o], th[o + 1], th[o + 2], th[o + 3]];
        if big {
            i32::from_be_bytes(b)
        } else {
            i32::from_le_bytes(b)
        }
    };
    let th_u16 = |th: &[u8], o: usize| {
        let b = [th[o], th[o + 1]];
        if big {
            u16::from_be_bytes(b)
        } else {
            u16::from_le_bytes(b)
        }
    };
    f.seek(SeekFrom::Start(data_start)).map_err(io)?;
    f.read_exact(&mut th).map_err(io)?;
    if ns == 0 {
        ns = th_u16(&th, 114) as u64;
        if ns == 0 {
            return Err(bad(
                "samples per trace is 0 in the binary header (bytes 3221-3222) and in the first trace header (bytes 115-116)"
                    .into(),
            ));
        }
    }
    // The sample count: the binary header's when the file size fits it (as segyio trusts it),
    // else the first trace header's when the size fits that; strict when it fits neither.
    let data_len = len - data_start;
    let fits = |n: u64| data_len.is_multiple_of(TRACE_HEADER_BYTES + n * sample_bytes as u64);
    let first_ns = th_u16(&th, 114) as u64;
    let mut warnings = Vec::new();
    if !fits(ns) {
        let trace_bytes = TRACE_HEADER_BYTES + ns * sample_bytes as u64;
        if first_ns != 0 && first_ns != ns && fits(first_ns) {
            warnings.push(format!(
                "the binary header says {ns} samples per trace (bytes 3221-3222), but the file size fits the \
                 {first_ns} of the first trace header (bytes 115-116); read as {first_ns}"
            ));
            ns = first_ns;
        } else {
            return Err(bad(format!(
                "file size is not a whole number of traces: {data_len} bytes after the headers, {trace_bytes} per trace \
                 (240 + {ns} samples × {sample_bytes} bytes) leaves {} over",
                data_len % trace_bytes
            )));
        }
    }
    let trace_bytes = TRACE_HEADER_BYTES + ns * sample_bytes as u64;
    let count = data_len / trace_bytes;
    if count >= NO_TRACE as u64 {
        return Err(bad(format!(
            "{count} traces: more than this reader supports"
        )));
    }
    // Scan every trace header: sample counts and positions.
    let (mut disagreeing, mut first_disagreeing) = (0u64, (0u64, 0u64));
    let mut il = Vec::with_capacity(count as usize);
    let mut xl = Vec::with_capacity(count as usize);
    let mut r = BufReader::with_capacity(1 << 16, f);
    r.seek(SeekFrom::Start(data_start)).map_err(io)?;
    for i in 0..count {
        if i > 0 {
            r.seek_relative((trace_bytes - TRACE_HEADER_BYTES) as i64)
                .map_err(io)?;
        }
        r.read_exact(&mut th).map_err(io)?;
        let tns = th_u16(&th, 114) as u64;
        if tns != 0 && tns != ns {
            disagreeing += 1;
            if disagreeing == 1 {
                first_disagreeing = (i, tns);
            }
        }
        il.push(th_i32(&th, 188));
        xl.push(th_i32(&th, 192));
    }
    if disagreeing > 0 {
        let (i, tns) = first_disagreeing;
        warnings.push(format!(
            "{disagreeing} of {count} trace headers disagree with the {ns} samples per trace that the file size \
             fits, the first trace {} (at byte {}): {tns} samples (bytes 115-116); read as {ns}",
            i + 1,
            data_start + i * trace_bytes
        ));
    }
    for w in &warnings {
        tracing::warn!(path = %path.display(), "SEG-Y: {w}");
    }

    let mut info = SegyInfo {
        text,
        big_endian: big,
        revision,
        format_code,
        sample_interval_us,
        samples_per_trace: ns,
        trace_count: count,
        data_start,
        inlines: None,
        crosslines: None,
        missing_traces: 0,
        dims: Dims::new(ns, count, 1),
        trace_spacing: None,
        orientation: None,
        length_unit: match get16(54) {
            1 => Some("meter"),
            2 => Some("foot"),
            _ => None,
        },
        warnings,
    };
    let _ = format_name;

    if let Some(d) = opts.dims {
        if d.x != ns || d.y * d.z != count {
            return Err(bad(format!(
                "dims {d} given, but the file has {count} traces of {ns} samples (need x = {ns} and y × z = {count})"
            )));
        }
        info.dims = d;
        return Ok(Layout { info, map: None });
    }
    if let Some(mut layout) = grid_from_headers(&il, &xl, &mut info) {
        let map = layout.map.as_deref().unwrap_or_default();
        let nx = layout.info.dims.y as usize;
        // The coordinates of the trace at grid cell (crossline index, inline index).
        let mut at = |cx: usize, ci: usize| -> Result<Option<(f64, f64)>, FormatError> {
            let t = map.get(ci * nx + cx).copied().unwrap_or(NO_TRACE);
            if t == NO_TRACE {
                return Ok(None);
            }
            r.seek(SeekFrom::Start(data_start + t as u64 * trace_bytes))
                .map_err(io)?;
            r.read_exact(&mut th).map_err(io)?;
            let scalar = th_u16(&th, 70) as i16;
            let scale = match scalar {
                0 => 1.0,
                s if s < 0 => 1.0 / -(s as f64),
                s => s as f64,
            };
            let xy = |o: usize| {
                (
                    th_i32(&th, o) as f64 * scale,
                    th_i32(&th, o + 4) as f64 * scale,
                )
            };
            Ok(match (xy(180), xy(72)) {
                (c, _) if c != (0.0, 0.0) => Some(c),
                (_, s) if s != (0.0, 0.0) => Some(s),
                _ => None,
            })
        };
        // The step to a neighbouring trace, (dx, dy, length), measured to the farthest trace
        // on the axis that has one (coordinates are rounded, often to the metre).
        let origin = at(0, 0)?;
        let nz = layout.info.dims.z as usize;
        let mut step_along = |cells: &mut dyn Iterator<Item = (usize, usize, usize)>| {
            for (cx, ci, n) in cells {
                if let (Some(a), Some(b)) = (origin, at(cx, ci)?) {
                    let (dx, dy) = ((b.0 - a.0) / n as f64, (b.1 - a.1) / n as f64);
                    let d = (dx * dx + dy * dy).sqrt();
                    if d > 0.0 && d.is_finite() {
                        return Ok::<_, FormatError>(Some((dx, dy, d)));
                    }
                }
            }
            Ok(None)
        };
        let along_crossline = step_along(&mut (1..nx).rev().map(|k| (k, 0, k)))?;
        let along_inline = step_along(&mut (1..nz).rev().map(|k| (0, k, k)))?;
        layout.info.trace_spacing = match (along_crossline, along_inline) {
            (Some(a), Some(b)) => Some((a.2, b.2)),
            (Some(a), None) => Some((a.2, a.2)),
            (None, Some(b)) => Some((b.2, b.2)),
            (None, None) => None,
        };
        // Map coordinates (easting, northing, up): samples go down, crosslines and inlines
        // along their steps. Steps within 1° of perpendicular are made exactly so (rounding);
        // a skewed survey keeps the identity.
        if let (Some(o), Some(xl), Some(il)) = (origin, along_crossline, along_inline) {
            let (ux, uy) = (xl.0 / xl.2, xl.1 / xl.2);
            let (vx, vy) = (il.0 / il.2, il.1 / il.2);
            let cos = ux * vx + uy * vy;
            if cos.abs() < 1f64.to_radians().sin() {
                let (wx, wy) = (vx - cos * ux, vy - cos * uy);
                let steps = [[0.0, 0.0, -1.0], [ux, uy, 0.0], [wx, wy, 0.0]];
                layout.info.orientation =
                    Space::from_steps(steps, [o.0, o.1, 0.0], Frame::Unspecified).map(|(s, _)| s);
            } else {
                layout.info.warnings.push(format!(
                    "crosslines and inlines are {:.1}° apart, not perpendicular: a skewed survey, \
                     shown unrotated",
                    cos.clamp(-1.0, 1.0).acos().to_degrees()
                ));
            }
        }
        return Ok(layout);
    }
    if il.iter().chain(&xl).any(|&v| v != 0) {
        tracing::warn!(
            path = %path.display(),
            "SEG-Y inline/crossline numbers (bytes 189/193) are inconsistent; using trace order"
        );
    }
    if tpe > 0 && count.is_multiple_of(tpe as u64) {
        info.dims = Dims::new(ns, tpe as u64, count / tpe as u64);
    }
    Ok(Layout { info, map: None })
}

fn grid_from_headers(il: &[i32], xl: &[i32], info: &mut SegyInfo) -> Option<Layout> {
    let count = il.len() as u64;
    if il.iter().chain(xl).all(|&v| v == 0) {
        return None;
    }
    let mut sorted: Vec<i64> = il.iter().map(|&v| v as i64).collect();
    let (i0, i1, istep, ni) = axis(&mut sorted)?;
    sorted.clear();
    sorted.extend(xl.iter().map(|&v| v as i64));
    let (x0, x1, xstep, nx) = axis(&mut sorted)?;
    drop(sorted);
    let cells = ni.checked_mul(nx)?;
    if cells > count.saturating_mul(4).max(count + 1024) {
        return None;
    }
    let mut map = vec![NO_TRACE; cells as usize];
    for (t, (&a, &b)) in il.iter().zip(xl).enumerate() {
        let cell = ((a as i64 - i0) / istep) as u64 * nx + ((b as i64 - x0) / xstep) as u64;
        let slot = map.get_mut(cell as usize)?;
        if *slot != NO_TRACE {
            return None; // two traces at one position
        }
        *slot = t as u32;
    }
    info.inlines = Some((i0, i1, istep));
    info.crosslines = Some((x0, x1, xstep));
    info.missing_traces = cells - count;
    info.dims = Dims::new(info.samples_per_trace, nx, ni);
    Some(Layout {
        info: info.clone(),
        map: Some(map),
    })
}

/// Reads the headers of a SEG-Y file and works out the cube, without reading samples.
pub fn inspect(path: &Path, opts: &OpenOptions) -> Result<SegyInfo, FormatError> {
    scan(path, opts).map(|l| l.info)
}

/// Opens a SEG-Y file as a streaming f32 reader (x = sample, y = crossline, z = inline).
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let Layout { info, map } = scan(path, opts)?;
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let (sample_bytes, format_name) = format_info(info.format_code).unwrap_or((4, "?"));
    let mut source = format!(
        "{} (SEG-Y rev {}.{}, {}, {} traces × {} samples at {} µs",
        path.display(),
        if info.revision < 0x0100 {
            info.revision
        } else {
            info.revision >> 8
        },
        if info.revision < 0x0100 {
            0
        } else {
            info.revision & 0xff
        },
        format_name,
        info.trace_count,
        info.samples_per_trace,
        info.sample_interval_us
    );
    if let (Some(i), Some(x)) = (info.inlines, info.crosslines) {
        source += &format!(
            ", inlines {}..={} step {}, crosslines {}..={} step {}",
            i.0, i.1, i.2, x.0, x.1, x.2
        );
        if info.missing_traces > 0 {
            source += &format!(", {} missing traces filled with 0", info.missing_traces);
        }
    } else {
        source += ", trace order";
    }
    source += "; axes x = sample, y = crossline, z = inline";
    // Trace spacing from the coordinates, with the sample axis at 1 ms (or 1 mm in depth) per
    // length unit: the aspect of a time section at 2000 m/s two-way, the usual first look.
    let spacing = match (opts.spacing, info.trace_spacing) {
        (Some(s), _) => s,
        (None, Some((sy, sz))) if info.sample_interval_us > 0 => {
            let unit = info.length_unit.unwrap_or("coordinate unit");
            source += &format!(
                "; spacing from the trace coordinates: {sy} ({unit}) between crosslines, {sz} between inlines, \
                 samples {} ms apart shown as {} ({unit})",
                info.sample_interval_us as f64 / 1000.0,
                info.sample_interval_us as f64 / 1000.0
            );
            Spacing {
                x: info.sample_interval_us as f64 / 1000.0,
                y: sy,
                z: sz,
            }
        }
        (None, _) => Spacing::default(),
    };
    // Units: the sample axis in ms (µs in the header), the trace axes in the coordinates' unit.
    let units = [
        (info.sample_interval_us > 0).then(|| "millisecond".to_string()),
        info.length_unit.map(str::to_string),
        info.length_unit.map(str::to_string),
    ];
    let space = Space {
        units,
        ..info.orientation.clone().unwrap_or_default()
    };
    for w in &info.warnings {
        source += &format!("; tolerated: {w}");
    }
    source += ")";
    let header = VolumeHeader {
        dims: info.dims,
        voxel_type: VoxelType::F32,
        spacing,
        time_steps: 1,
        time_step_seconds: None,
        source,
        space,
    };
    let trace_bytes = TRACE_HEADER_BYTES + info.samples_per_trace * sample_bytes as u64;
    Ok(Box::new(SegyReader {
        header,
        path: path.to_path_buf(),
        file: BufReader::with_capacity(1 << 20, f),
        pos: 0,
        trace_bytes,
        sample_bytes,
        map,
        next_slice: 0,
        scratch: vec![0u8; info.samples_per_trace as usize * sample_bytes],
        info,
    }))
}

struct SegyReader {
    header: VolumeHeader,
    info: SegyInfo,
    path: PathBuf,
    file: BufReader<File>,
    /// Current byte offset of `file`.
    pos: u64,
    trace_bytes: u64,
    sample_bytes: usize,
    map: Option<Vec<u32>>,
    next_slice: u64,
    scratch: Vec<u8>,
}

impl SegyReader {
    fn read_trace(&mut self, trace: u64, out: &mut [u8]) -> Result<(), FormatError> {
        let io = |p: &Path, e| FormatError::io(p, e);
        let target = self.info.data_start + trace * self.trace_bytes + TRACE_HEADER_BYTES;
        if target != self.pos {
            if target > self.pos && target - self.pos < (1 << 16) {
                self.file
                    .seek_relative((target - self.pos) as i64)
                    .map_err(|e| io(&self.path, e))?;
            } else {
                self.file
                    .seek(SeekFrom::Start(target))
                    .map_err(|e| io(&self.path, e))?;
            }
        }
        if let Err(e) = self.file.read_exact(&mut self.scratch) {
            // The file was checked at open; it must have changed since.
            self.pos = u64::MAX;
            return Err(FormatError::invalid(
                &self.path,
                format!(
                    "trace {} ends early (file changed since it was opened?): {e}",
                    trace + 1
                ),
            ));
        }
        self.pos = target + self.scratch.len() as u64;
        let big = self.info.big_endian;
        let s = &self.scratch;
        let n = self.sample_bytes;
        macro_rules! conv {
            ($t:ty, $f:expr) => {
                for (c, o) in s.chunks_exact(n).zip(out.chunks_exact_mut(4)) {
                    let a: [u8; std::mem::size_of::<$t>()] = c.try_into().unwrap_or_default();
                    let v: $t = if big {
                        <$t>::from_be_bytes(a)
                    } else {
                        <$t>::from_le_bytes(a)
                    };
                    let f: fn($t) -> f32 = $f;
                    o.copy_from_slice(&f(v).to_ne_bytes());
                }
            };
        }
        match self.info.format_code {
            1 => conv!(u32, ibm_to_f32),
            2 => conv!(i32, |v| v as f32),
            3 => conv!(i16, |v| v as f32),
            5 => conv!(f32, |v| v),
            6 => conv!(f64, |v| v as f32),
            8 => conv!(i8, |v| v as f32),
            10 => conv!(u32, |v| v as f32),
            11 => conv!(u16, |v| v as f32),
            _ => conv!(u8, |v| v as f32),
        }
        Ok(())
    }
}

impl VolumeReader for SegyReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let n = self.header.slices_to_read(out.len(), self.next_slice)?;
        let sb = self.header.slice_bytes();
        let d = self.header.dims;
        let trace_out = d.x as usize * 4;
        for (i, slice) in out.chunks_exact_mut(sb).enumerate() {
            let z = self.next_slice + i as u64;
            for (y, t) in slice.chunks_exact_mut(trace_out).enumerate() {
                let cell = z * d.y + y as u64;
                let trace = match &self.map {
                    None => cell,
                    Some(m) => match m.get(cell as usize) {
                        Some(&NO_TRACE) | None => {
                            t.fill(0);
                            continue;
                        }
                        Some(&tr) => tr as u64,
                    },
                };
                self.read_trace(trace, t)?;
            }
        }
        self.next_slice += n;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn ibm_known_values() {
        assert_eq!(ibm_to_f32(0xC276_A000), -118.625);
        assert_eq!(ibm_to_f32(0x4264_0000), 100.0);
        assert_eq!(ibm_to_f32(0x4110_0000), 1.0);
        assert_eq!(ibm_to_f32(0x4080_0000), 0.5);
        assert_eq!(ibm_to_f32(0x3F80_0000), 0.031_25);
        assert_eq!(ibm_to_f32(0xC110_0000), -1.0);
        assert_eq!(ibm_to_f32(0), 0.0);
        assert!(ibm_to_f32(0x7FFF_FFFF).is_infinite());
        assert_eq!(ibm_to_f32(0x0010_0000), 0.0); // 16^-65: far below f32's range
    }

    #[test]
    fn ebcdic_text() {
        // "C 1 CLIENT" in EBCDIC.
        let b = [0xC3, 0x40, 0xF1, 0x40, 0xC3, 0xD3, 0xC9, 0xC5, 0xD5, 0xE3];
        assert_eq!(decode_text(&b), "C 1 CLIENT");
        assert_eq!(decode_text(b"C 1 CLIENT"), "C 1 CLIENT");
    }

    #[test]
    fn axis_steps() {
        assert_eq!(axis(&mut [10, 30, 20, 50]), Some((10, 50, 10, 5)));
        assert_eq!(axis(&mut [7, 7, 7]), Some((7, 7, 1, 1)));
    }
}
