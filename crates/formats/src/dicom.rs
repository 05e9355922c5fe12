//! DICOM series reader: a folder (searched recursively), a zip archive of one (extracted into
//! a temporary folder first, `dicom_zip.rs`) or a list of single-frame DICOM files, one series
//! of them, as one volume, streamed one slice (one file) at a time.
//!
//! Opening reads only the headers (everything before Pixel Data) of every file, groups the
//! files by SeriesInstanceUID, and, for the series chosen (the only one, or
//! [`OpenOptions::series`]), checks that every slice has the same size, pixel spacing,
//! orientation and pixel format. Slices are sorted by their position along the slice normal
//! (ImagePositionPatient · (row × column direction)), not by file name or InstanceNumber, and
//! the slice spacing is taken from those positions, not from SliceThickness. Two slices at one
//! position, a gap of about a whole number of spacings (missing slices) and otherwise uneven
//! spacing are errors that name the files.
//!
//! Values: RescaleSlope and RescaleIntercept (the modality LUT) are applied, so a CT series
//! comes out in Hounsfield units. The output type is i16 when every slope is 1, every
//! intercept a whole number and the rescaled range of the stored bits fits i16 (CT); the
//! stored type when there is no rescale; f32 otherwise.
//!
//! Pixel data is decoded by `dicom-pixeldata`: native (uncompressed) little-endian syntaxes,
//! deflate, RLE lossless, and JPEG baseline / extended / lossless. Other transfer syntaxes
//! (JPEG 2000, JPEG-LS, ...) are refused at open with the file and the syntax named.
//!
//! Orientation: the voxels' x axis runs along the rows (ImageOrientationPatient's first
//! direction), y down the columns (its second), z along the normal in the sorted order; the
//! origin is the first slice's ImagePositionPatient; the frame is LPS, in millimetres.

use crate::dicom_zip::Extracted;
use crate::{FormatError, OpenOptions, VolumeHeader, VolumeReader};
use dicom_dictionary_std::tags;
use dicom_object::{DefaultDicomObject, OpenFileOptions};
use dicom_pixeldata::PixelDecoder;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use voltile_core::camera::{cross, dot};
use voltile_core::{Dims, Frame, Space, Spacing, VoxelType};

/// The transfer syntaxes whose pixel data this build decodes.
const DECODABLE: &[(&str, &str)] = &[
    ("1.2.840.10008.1.2", "implicit VR little endian"),
    ("1.2.840.10008.1.2.1", "explicit VR little endian"),
    (
        "1.2.840.10008.1.2.1.99",
        "deflated explicit VR little endian",
    ),
    ("1.2.840.10008.1.2.5", "RLE lossless"),
    ("1.2.840.10008.1.2.4.50", "JPEG baseline"),
    ("1.2.840.10008.1.2.4.51", "JPEG extended"),
    ("1.2.840.10008.1.2.4.57", "JPEG lossless"),
    ("1.2.840.10008.1.2.4.70", "JPEG lossless SV1"),
];

/// One series found among the inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesSummary {
    pub uid: String,
    pub description: String,
    pub modality: String,
    pub files: usize,
    pub rows: u32,
    pub columns: u32,
}

impl std::fmt::Display for SeriesSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({} {:?}, {} file{}, {}×{})",
            self.uid,
            if self.modality.is_empty() {
                "?"
            } else {
                &self.modality
            },
            self.description,
            self.files,
            if self.files == 1 { "" } else { "s" },
            self.columns,
            self.rows
        )
    }
}

/// What one file's header says, as far as the volume needs.
#[derive(Debug, Clone)]
struct SliceHeader {
    path: PathBuf,
    series: String,
    description: String,
    modality: String,
    transfer_syntax: String,
    rows: u32,
    columns: u32,
    /// Row direction, then column direction (ImageOrientationPatient).
    orientation: [f64; 6],
    position: [f64; 3],
    /// Between rows, between columns (PixelSpacing), mm.
    pixel_spacing: [f64; 2],
    slice_thickness: Option<f64>,
    bits_allocated: u16,
    bits_stored: u16,
    signed: bool,
    samples_per_pixel: u16,
    frames: u32,
    slope: f64,
    intercept: f64,
}

fn bad(path: &Path, m: impl Into<String>) -> FormatError {
    FormatError::invalid(path, m)
}

/// True when `path` is a file with the DICOM preamble (`DICM` at byte 128).
pub fn is_dicom_file(path: &Path) -> bool {
    use std::io::Read;
    let Ok(mut f) = std::fs::File::open(path) else {
        return false;
    };
    let mut head = [0u8; 132];
    f.read_exact(&mut head).is_ok() && &head[128..132] == b"DICM"
}

/// The DICOM files below `dir` (recursively), in name order; with `first_only`, stops at the
/// first one found.
fn find_below(dir: &Path, first_only: bool) -> Result<Vec<PathBuf>, FormatError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| FormatError::io(&d, e))?;
        for e in entries {
            let p = e.map_err(|e| FormatError::io(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if is_dicom_file(&p) {
                out.push(p);
                if first_only {
                    return Ok(out);
                }
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The DICOM files below `dir` (recursively), in name order.
fn files_below(dir: &Path) -> Result<Vec<PathBuf>, FormatError> {
    find_below(dir, false)
}

/// True when `dir` holds at least one DICOM file (looked for recursively, up to the first).
pub fn is_dicom_dir(dir: &Path) -> bool {
    dir.is_dir() && find_below(dir, true).is_ok_and(|f| !f.is_empty())
}

fn read_header(path: &Path) -> Result<SliceHeader, FormatError> {
    crate::dicom_scan::check_lengths(path).map_err(|why| bad(path, why))?;
    let obj = OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .open_file(path)
        .map_err(|e| bad(path, format!("not a readable DICOM file: {e}")))?;
    let text = |tag, name: &str| -> Result<String, FormatError> {
        match obj.element_opt(tag) {
            Ok(Some(e)) => Ok(e
                .to_str()
                .map_err(|err| bad(path, format!("{name}: {err}")))?
                .trim_end_matches(['\0', ' '])
                .to_string()),
            _ => Ok(String::new()),
        }
    };
    let required_int = |tag, name: &str| -> Result<u32, FormatError> {
        obj.element(tag)
            .map_err(|_| bad(path, format!("{name} is missing")))?
            .to_int::<u32>()
            .map_err(|e| bad(path, format!("{name}: {e}")))
    };
    let optional_int = |tag, default: u32| -> u32 {
        obj.element_opt(tag)
            .ok()
            .flatten()
            .and_then(|e| e.to_int::<u32>().ok())
            .unwrap_or(default)
    };
    let floats = |tag, name: &str, n: usize| -> Result<Option<Vec<f64>>, FormatError> {
        match obj.element_opt(tag) {
            Ok(Some(e)) => {
                let v = e
                    .to_multi_float64()
                    .map_err(|err| bad(path, format!("{name}: {err}")))?;
                if v.len() != n || v.iter().any(|x| !x.is_finite()) {
                    return Err(bad(
                        path,
                        format!(
                            "{name} has {} values {v:?}, expected {n} finite numbers",
                            v.len()
                        ),
                    ));
                }
                Ok(Some(v))
            }
            _ => Ok(None),
        }
    };
    let float = |tag, name: &str| -> Result<Option<f64>, FormatError> {
        Ok(floats(tag, name, 1)?.map(|v| v[0]))
    };
    let series = text(tags::SERIES_INSTANCE_UID, "SeriesInstanceUID")?;
    if series.is_empty() {
        return Err(bad(path, "SeriesInstanceUID is missing"));
    }
    let orientation = floats(
        tags::IMAGE_ORIENTATION_PATIENT,
        "ImageOrientationPatient",
        6,
    )?
    .ok_or_else(|| {
        bad(
            path,
            "ImageOrientationPatient is missing: not a slice of a 3D series",
        )
    })?;
    let position =
        floats(tags::IMAGE_POSITION_PATIENT, "ImagePositionPatient", 3)?.ok_or_else(|| {
            bad(
                path,
                "ImagePositionPatient is missing: not a slice of a 3D series",
            )
        })?;
    let pixel_spacing = floats(tags::PIXEL_SPACING, "PixelSpacing", 2)?.unwrap_or(vec![1.0, 1.0]);
    if pixel_spacing.iter().any(|s| *s <= 0.0) {
        return Err(bad(
            path,
            format!("PixelSpacing {pixel_spacing:?} is not positive"),
        ));
    }
    let slope = float(tags::RESCALE_SLOPE, "RescaleSlope")?.unwrap_or(1.0);
    let intercept = float(tags::RESCALE_INTERCEPT, "RescaleIntercept")?.unwrap_or(0.0);
    if slope == 0.0 {
        return Err(bad(path, "RescaleSlope is 0"));
    }
    let bits_allocated = required_int(tags::BITS_ALLOCATED, "BitsAllocated")? as u16;
    Ok(SliceHeader {
        path: path.to_path_buf(),
        description: text(tags::SERIES_DESCRIPTION, "SeriesDescription")?,
        modality: text(tags::MODALITY, "Modality")?,
        transfer_syntax: obj
            .meta()
            .transfer_syntax()
            .trim_end_matches(['\0', ' '])
            .to_string(),
        rows: required_int(tags::ROWS, "Rows")?,
        columns: required_int(tags::COLUMNS, "Columns")?,
        orientation: std::array::from_fn(|k| orientation[k]),
        position: [position[0], position[1], position[2]],
        pixel_spacing: [pixel_spacing[0], pixel_spacing[1]],
        slice_thickness: float(tags::SLICE_THICKNESS, "SliceThickness")?,
        bits_allocated,
        bits_stored: optional_int(tags::BITS_STORED, bits_allocated as u32) as u16,
        signed: optional_int(tags::PIXEL_REPRESENTATION, 0) == 1,
        samples_per_pixel: optional_int(tags::SAMPLES_PER_PIXEL, 1) as u16,
        frames: optional_int(tags::NUMBER_OF_FRAMES, 1),
        slope,
        intercept,
        series,
    })
}

/// Reads the headers of every DICOM file among `inputs` (files, or folders searched
/// recursively) and groups them by series.
fn scan(inputs: &[PathBuf]) -> Result<BTreeMap<String, Vec<SliceHeader>>, FormatError> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let found = files_below(p)?;
            if found.is_empty() {
                return Err(bad(
                    p,
                    "no DICOM files (with the DICM preamble) in this folder",
                ));
            }
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    let mut series: BTreeMap<String, Vec<SliceHeader>> = BTreeMap::new();
    for f in &files {
        let h = read_header(f)?;
        series.entry(h.series.clone()).or_default().push(h);
    }
    Ok(series)
}

/// The series among `inputs`, each with its file count and slice size.
pub fn list_series(inputs: &[PathBuf]) -> Result<Vec<SeriesSummary>, FormatError> {
    let (inputs, zips) = unpack(inputs)?;
    scan(&inputs)
        .map(|all| list_summaries(&all))
        .map_err(|e| rebase(&zips, e))
}

/// `inputs` with each zip archive replaced by the folder it is extracted into, and those
/// extractions (the folders live as long as they do).
fn unpack(inputs: &[PathBuf]) -> Result<(Vec<PathBuf>, Vec<Extracted>), FormatError> {
    let mut out = Vec::with_capacity(inputs.len());
    let mut zips = Vec::new();
    for p in inputs {
        let zip = p.is_file() && crate::dicom_zip::is_zip_file(p);
        if !zip && p.extension().is_some_and(|e| e.eq_ignore_ascii_case("zip")) && p.is_file() {
            return Err(bad(
                p,
                "not a zip archive: the file does not start with a zip header (PK\\3\\4)",
            ));
        }
        if zip {
            let x = crate::dicom_zip::extract(p)?;
            if !is_dicom_dir(x.dir()) {
                return Err(bad(
                    p,
                    "no DICOM files (with the DICM preamble) in this archive",
                ));
            }
            out.push(x.dir().to_path_buf());
            zips.push(x);
        } else {
            out.push(p.clone());
        }
    }
    Ok((out, zips))
}

/// An error with the paths inside extracted archives named through the archives.
fn rebase(zips: &[Extracted], e: FormatError) -> FormatError {
    zips.iter().fold(e, |e, x| x.rebase(e))
}

/// How values come out: the stored samples converted to `out` after the rescale.
#[derive(Debug, Clone, Copy)]
struct Conversion {
    stored: VoxelType,
    out: VoxelType,
}

fn conversion(series: &[SliceHeader]) -> Result<Conversion, FormatError> {
    let h = &series[0];
    let stored = match (h.bits_allocated, h.signed) {
        (8, false) => VoxelType::U8,
        (8, true) => VoxelType::I8,
        (16, false) => VoxelType::U16,
        (16, true) => VoxelType::I16,
        (32, false) => VoxelType::U32,
        (32, true) => VoxelType::I32,
        (b, _) => {
            return Err(bad(
                &h.path,
                format!("BitsAllocated {b} is not supported (expected 8, 16 or 32)"),
            ));
        }
    };
    let bits = h.bits_stored.clamp(1, h.bits_allocated);
    let (lo, hi) = if h.signed {
        (
            -(2f64.powi(bits as i32 - 1)),
            2f64.powi(bits as i32 - 1) - 1.0,
        )
    } else {
        (0.0, 2f64.powi(bits as i32) - 1.0)
    };
    let identity = series.iter().all(|s| s.slope == 1.0 && s.intercept == 0.0);
    let fits_i16 = series.iter().all(|s| {
        let (a, b) = (lo * s.slope + s.intercept, hi * s.slope + s.intercept);
        s.slope == 1.0
            && s.intercept.fract() == 0.0
            && a.min(b) >= i16::MIN as f64
            && a.max(b) <= i16::MAX as f64
    });
    let out = if identity {
        stored
    } else if fits_i16 {
        VoxelType::I16
    } else {
        VoxelType::F32
    };
    Ok(Conversion { stored, out })
}

/// Picks the series, checks its slices agree, sorts them along the normal and works out the
/// volume's geometry.
fn plan(
    inputs: &[PathBuf],
    opts: &OpenOptions,
) -> Result<(Vec<SliceHeader>, VolumeHeader, Conversion), FormatError> {
    let where_ = inputs
        .first()
        .cloned()
        .unwrap_or_else(|| PathBuf::from("."));
    let mut all = scan(inputs)?;
    let mut series = match (&opts.series, all.len()) {
        (Some(uid), _) => all.remove(uid.as_str()).ok_or_else(|| {
            let have: Vec<String> = all.keys().cloned().collect();
            bad(
                &where_,
                format!("no series {uid:?}; the series here are {}", have.join(", ")),
            )
        })?,
        (None, 0) => return Err(bad(&where_, "no DICOM files")),
        (None, 1) => all.into_values().next().unwrap_or_default(),
        (None, n) => {
            let list: Vec<String> = list_summaries(&all)
                .iter()
                .map(|s| format!("  {s}"))
                .collect();
            return Err(bad(
                &where_,
                format!(
                    "{n} series are mixed here; choose one with --series UID:\n{}",
                    list.join("\n")
                ),
            ));
        }
    };
    let first = series[0].clone();
    for s in &series {
        if s.samples_per_pixel != 1 {
            return Err(bad(
                &s.path,
                format!(
                    "{} samples per pixel (colour): only single-sample (grey) images make a volume",
                    s.samples_per_pixel
                ),
            ));
        }
        if s.frames != 1 {
            return Err(bad(
                &s.path,
                format!(
                    "a multi-frame image ({} frames): only series of single-frame slices are read",
                    s.frames
                ),
            ));
        }
        if !DECODABLE.iter().any(|(uid, _)| *uid == s.transfer_syntax) {
            let known: Vec<&str> = DECODABLE.iter().map(|(_, n)| *n).collect();
            return Err(bad(
                &s.path,
                format!(
                    "transfer syntax {} cannot be decoded here (supported: {})",
                    s.transfer_syntax,
                    known.join(", ")
                ),
            ));
        }
        let differs = if (s.rows, s.columns) != (first.rows, first.columns) {
            Some(format!(
                "{}×{} pixels, but {} has {}×{}",
                s.columns,
                s.rows,
                first.path.display(),
                first.columns,
                first.rows
            ))
        } else if s
            .orientation
            .iter()
            .zip(first.orientation)
            .any(|(a, b)| (a - b).abs() > 1e-4)
        {
            Some(format!(
                "orientation {:?}, but {} has {:?}: slices of different planes",
                s.orientation,
                first.path.display(),
                first.orientation
            ))
        } else if s
            .pixel_spacing
            .iter()
            .zip(first.pixel_spacing)
            .any(|(a, b)| (a - b).abs() > 1e-6 * b.abs().max(1.0))
        {
            Some(format!(
                "pixel spacing {:?}, but {} has {:?}",
                s.pixel_spacing,
                first.path.display(),
                first.pixel_spacing
            ))
        } else if (s.bits_allocated, s.bits_stored, s.signed)
            != (first.bits_allocated, first.bits_stored, first.signed)
        {
            Some(format!(
                "{} bits ({} stored, {}), but {} has {} ({} stored, {})",
                s.bits_allocated,
                s.bits_stored,
                if s.signed { "signed" } else { "unsigned" },
                first.path.display(),
                first.bits_allocated,
                first.bits_stored,
                if first.signed { "signed" } else { "unsigned" }
            ))
        } else {
            None
        };
        if let Some(d) = differs {
            return Err(bad(&s.path, format!("series {}: {d}", s.series)));
        }
    }
    let o = first.orientation;
    let (row, col) = ([o[0], o[1], o[2]], [o[3], o[4], o[5]]);
    let normal = cross(row, col);
    series.sort_by(|a, b| dot(a.position, normal).total_cmp(&dot(b.position, normal)));
    let offsets: Vec<f64> = series.iter().map(|s| dot(s.position, normal)).collect();
    let gaps: Vec<f64> = offsets.windows(2).map(|w| w[1] - w[0]).collect();
    for (i, g) in gaps.iter().enumerate() {
        if *g < 1e-4 {
            return Err(bad(
                &series[i + 1].path,
                format!(
                    "lies at the same position as {} ({:.4} mm along the normal): two slices at one place",
                    series[i].path.display(),
                    offsets[i]
                ),
            ));
        }
    }
    let spacing_z = if gaps.is_empty() {
        first.slice_thickness.filter(|t| *t > 0.0).unwrap_or(1.0)
    } else {
        let mut sorted = gaps.clone();
        sorted.sort_by(f64::total_cmp);
        sorted[sorted.len() / 2]
    };
    for (i, g) in gaps.iter().enumerate() {
        if (g - spacing_z).abs() > (0.01 * spacing_z).max(1e-3) {
            let ratio = g / spacing_z;
            let (a, b) = (series[i].path.display(), series[i + 1].path.display());
            let what = if ratio > 1.5 && (ratio - ratio.round()).abs() < 0.1 {
                format!(
                    "about {} slice{} missing between {a} and {b}: they are {g:.4} mm apart, the series' spacing is {spacing_z:.4} mm",
                    ratio.round() as u64 - 1,
                    if ratio.round() as u64 == 2 {
                        " is"
                    } else {
                        "s are"
                    }
                )
            } else {
                format!(
                    "uneven slice spacing: {a} and {b} are {g:.4} mm apart, the series' spacing is {spacing_z:.4} mm"
                )
            };
            return Err(bad(&series[i + 1].path, what));
        }
    }
    // A tilted gantry moves the slices sideways as well: such a stack is sheared.
    let (p0, pn) = (series[0].position, series[series.len() - 1].position);
    let along = offsets[offsets.len() - 1] - offsets[0];
    let sideways: f64 = (0..3)
        .map(|c| (pn[c] - p0[c] - along * normal[c]).powi(2))
        .sum::<f64>()
        .sqrt();
    if along > 0.0 && sideways > 0.01 * along {
        tracing::warn!(
            path = %where_.display(),
            "DICOM slices shift sideways by {sideways:.2} mm over {along:.2} mm (gantry tilt?); shown unsheared"
        );
    }
    let conv = conversion(&series)?;
    let spacing = Spacing::from_array([first.pixel_spacing[1], first.pixel_spacing[0], spacing_z]);
    let space = Space {
        origin: p0,
        directions: [row, col, normal],
        frame: Frame::Lps,
        units: std::array::from_fn(|_| Some("millimeter".to_string())),
    };
    // Directions as stored are rounded; keep them only when they are a rotation.
    let space = if space.validate().is_ok() {
        space
    } else {
        tracing::warn!(path = %where_.display(), "ImageOrientationPatient is not orthonormal; orientation ignored");
        Space {
            units: space.units,
            ..Space::default()
        }
    };
    let dims = Dims::new(first.columns as u64, first.rows as u64, series.len() as u64);
    let syntax = DECODABLE
        .iter()
        .find(|(uid, _)| *uid == first.transfer_syntax)
        .map_or("?", |(_, n)| *n);
    let mut source = format!(
        "{} (DICOM series {}{}{}, {} slices, {syntax}, {} {} bits",
        where_.display(),
        first.series,
        if first.modality.is_empty() { "" } else { " " },
        first.modality,
        series.len(),
        if first.signed { "signed" } else { "unsigned" },
        first.bits_stored
    );
    if !matches!(conv.out, t if t == conv.stored) || first.slope != 1.0 || first.intercept != 0.0 {
        source += &format!(
            ", rescaled ×{} + {} to {}",
            first.slope, first.intercept, conv.out
        );
    }
    source += ")";
    let header = VolumeHeader {
        dims,
        voxel_type: conv.out,
        spacing,
        time_steps: 1,
        time_step_seconds: None,
        source,
        space,
    };
    Ok((series, header, conv))
}

fn list_summaries(all: &BTreeMap<String, Vec<SliceHeader>>) -> Vec<SeriesSummary> {
    all.iter()
        .map(|(uid, s)| SeriesSummary {
            uid: uid.clone(),
            description: s[0].description.clone(),
            modality: s[0].modality.clone(),
            files: s.len(),
            rows: s[0].rows,
            columns: s[0].columns,
        })
        .collect()
}

/// Opens one series among `inputs` (DICOM files, or folders searched recursively).
pub fn open(inputs: &[PathBuf], opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let (inputs, zips) = unpack(inputs)?;
    let (slices, mut header, conv) = plan(&inputs, opts).map_err(|e| rebase(&zips, e))?;
    for x in &zips {
        header.source = x.rebase_text(&header.source);
    }
    Ok(Box::new(DicomReader {
        slices,
        header,
        conv,
        next: 0,
        zips,
    }))
}

struct DicomReader {
    slices: Vec<SliceHeader>,
    header: VolumeHeader,
    conv: Conversion,
    next: u64,
    /// The archives the slices were extracted from (their folders are removed with the reader).
    zips: Vec<Extracted>,
}

/// The stored little-endian samples of a slice as f64 values after the rescale.
fn rescaled(
    bytes: &[u8],
    stored: VoxelType,
    slope: f64,
    intercept: f64,
) -> impl Iterator<Item = f64> + '_ {
    let size = stored.size_bytes();
    bytes.chunks_exact(size).map(move |b| {
        let v = match stored {
            VoxelType::U8 => b[0] as f64,
            VoxelType::I8 => b[0] as i8 as f64,
            VoxelType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            VoxelType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            VoxelType::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            VoxelType::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            VoxelType::F32 | VoxelType::F64 => f64::NAN,
        };
        v * slope + intercept
    })
}

impl DicomReader {
    fn read_slice(&self, s: &SliceHeader, out: &mut [u8]) -> Result<(), FormatError> {
        // Checked again: the file may have changed since the series was planned.
        crate::dicom_scan::check_lengths(&s.path).map_err(|why| bad(&s.path, why))?;
        let obj: DefaultDicomObject = OpenFileOptions::new()
            .open_file(&s.path)
            .map_err(|e| bad(&s.path, format!("not a readable DICOM file: {e}")))?;
        let pixels = obj
            .decode_pixel_data()
            .map_err(|e| bad(&s.path, format!("pixel data: {e}")))?;
        let data = pixels
            .frame_data(0)
            .map_err(|e| bad(&s.path, format!("pixel data: {e}")))?;
        let n = self.header.dims.slice_voxels() as usize;
        let need = n * self.conv.stored.size_bytes();
        if data.len() < need {
            return Err(bad(
                &s.path,
                format!(
                    "pixel data holds {} bytes, {}×{} {} pixels need {need}",
                    data.len(),
                    s.columns,
                    s.rows,
                    self.conv.stored
                ),
            ));
        }
        let data = &data[..need];
        // The bits above BitsStored may hold overlays: mask them off (sign-extending).
        let bits = s.bits_stored.clamp(1, s.bits_allocated) as u32;
        let masked: Vec<u8>;
        let data = if bits < s.bits_allocated as u32 && s.bits_allocated == 16 {
            masked = data
                .chunks_exact(2)
                .flat_map(|b| {
                    let v = u16::from_le_bytes([b[0], b[1]]) & ((1u32 << bits) - 1) as u16;
                    let v = if s.signed && v & (1 << (bits - 1)) != 0 {
                        v | !(((1u32 << bits) - 1) as u16)
                    } else {
                        v
                    };
                    v.to_le_bytes()
                })
                .collect();
            &masked[..]
        } else {
            data
        };
        let values = rescaled(data, self.conv.stored, s.slope, s.intercept);
        match self.conv.out {
            VoxelType::F32 => {
                for (o, v) in out.chunks_exact_mut(4).zip(values) {
                    o.copy_from_slice(&(v as f32).to_ne_bytes());
                }
            }
            VoxelType::I16 => {
                for (o, v) in out.chunks_exact_mut(2).zip(values) {
                    o.copy_from_slice(&(v as i16).to_ne_bytes());
                }
            }
            t => {
                // No rescale: the stored samples, in native byte order.
                let size = t.size_bytes();
                for (o, b) in out.chunks_exact_mut(size).zip(data.chunks_exact(size)) {
                    o.copy_from_slice(b);
                    if cfg!(target_endian = "big") {
                        o.reverse();
                    }
                }
            }
        }
        Ok(())
    }
}

impl VolumeReader for DicomReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let n = self.header.slices_to_read(out.len(), self.next)?;
        let sb = self.header.slice_bytes();
        for k in 0..n as usize {
            let i = self.next as usize + k;
            let s = self.slices[i].clone();
            self.read_slice(&s, &mut out[k * sb..(k + 1) * sb])
                .map_err(|e| rebase(&self.zips, e))?;
        }
        self.next += n;
        Ok(())
    }
}
