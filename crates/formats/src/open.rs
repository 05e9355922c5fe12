//! Choosing a reader or writer for a path (by option, extension, then magic bytes, with flags
//! or a sidecar JSON for headerless formats), time sequences of several files, and glob
//! expansion with natural ordering ([`expand_inputs`], [`natural_cmp`]).

use crate::{FormatError, VolumeHeader, VolumeReader};
use std::cmp::Ordering;
use std::path::{Path, PathBuf};
use voltile_core::{Dims, Endian, Spacing, VoxelType};

/// The file formats Voltile reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileFormat {
    Raw,
    RawGzip,
    Rle,
    Nrrd,
    Nifti,
    Tiff,
    SegY,
    /// A DICOM series: a folder of slices, or `.dcm` files.
    Dicom,
}

/// What the user said about a file on the command line. Header formats ignore the layout fields
/// unless the header lacks them; headerless formats (raw, gz, RLE) need `dims` and `voxel_type`
/// from here or from a sidecar JSON (`volume.raw.json`).
#[derive(Debug, Clone, Default)]
pub struct OpenOptions {
    pub format: Option<FileFormat>,
    pub dims: Option<Dims>,
    pub voxel_type: Option<VoxelType>,
    pub endian: Option<Endian>,
    pub spacing: Option<Spacing>,
    /// Bytes to skip at the start of a raw file (of the decompressed stream for gzip and RLE).
    pub header_bytes: u64,
    /// Seconds between time steps (for sequences and 4D files).
    pub time_step_seconds: Option<f64>,
    /// Accept bytes after the declared samples (a raw, NRRD or NIfTI file longer than its data,
    /// a gzip stream that continues past it) with a warning, instead of refusing the file. An
    /// RLE container is always strict: it declares its decoded length itself.
    pub allow_trailing: bool,
    /// The SeriesInstanceUID to read when DICOM inputs hold several series.
    pub series: Option<String>,
}

impl FileFormat {
    /// Guesses the format from a file name (`None` for an unknown extension). A directory is a
    /// DICOM series when it holds DICOM files, else a TIFF stack.
    pub fn from_path(path: &Path) -> Option<FileFormat> {
        if path.is_dir() {
            if crate::dicom::is_dicom_dir(path) {
                return Some(FileFormat::Dicom);
            }
            return Some(FileFormat::Tiff);
        }
        let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
        let ext = name.rsplit_once('.').map(|(_, e)| e)?;
        let f = match ext {
            "raw" | "bin" | "dat" | "vol" => FileFormat::Raw,
            "gz" if name.ends_with(".nii.gz") => FileFormat::Nifti,
            "gz" if name.ends_with(".img.gz") && has_sibling_hdr(path) => FileFormat::Nifti,
            "gz" => FileFormat::RawGzip,
            "rle" => FileFormat::Rle,
            "nrrd" | "nhdr" => FileFormat::Nrrd,
            "nii" | "hdr" => FileFormat::Nifti,
            "img" if has_sibling_hdr(path) => FileFormat::Nifti,
            "tif" | "tiff" => FileFormat::Tiff,
            "sgy" | "segy" => FileFormat::SegY,
            "dcm" | "dicom" => FileFormat::Dicom,
            // The one archive read: a zipped DICOM series (dicom_zip.rs).
            "zip" => FileFormat::Dicom,
            _ => return None,
        };
        Some(f)
    }

    /// Recognises a format from the first bytes of a file.
    pub fn from_magic(head: &[u8]) -> Option<FileFormat> {
        if head.starts_with(b"NRRD") {
            Some(FileFormat::Nrrd)
        } else if head.starts_with(&crate::rle::MAGIC) {
            Some(FileFormat::Rle)
        } else if head.starts_with(b"II*\0")
            || head.starts_with(b"MM\0*")
            || head.starts_with(b"II+\0")
            || head.starts_with(b"MM\0+")
        {
            Some(FileFormat::Tiff)
        } else if head.len() >= 348 && (&head[344..348] == b"n+1\0" || &head[344..348] == b"ni1\0")
            || head.len() >= 8 && (&head[4..8] == b"n+2\0" || &head[4..8] == b"ni2\0")
        {
            Some(FileFormat::Nifti)
        } else if head.len() >= 132 && &head[128..132] == b"DICM"
            // A zip archive: the one archive read, a zipped DICOM series.
            || head.starts_with(b"PK\x03\x04")
        {
            Some(FileFormat::Dicom)
        } else if head.starts_with(&[0x1f, 0x8b]) {
            Some(FileFormat::RawGzip)
        } else {
            None
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            FileFormat::Raw => "raw",
            FileFormat::RawGzip => "gzip raw",
            FileFormat::Rle => "RLE",
            FileFormat::Nrrd => "NRRD",
            FileFormat::Nifti => "NIfTI",
            FileFormat::Tiff => "TIFF",
            FileFormat::SegY => "SEG-Y",
            FileFormat::Dicom => "DICOM",
        }
    }
}

impl std::str::FromStr for FileFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let f = match s.trim().to_ascii_lowercase().as_str() {
            "raw" | "bin" => FileFormat::Raw,
            "gz" | "gzip" | "raw.gz" => FileFormat::RawGzip,
            "rle" | "packbits" => FileFormat::Rle,
            "nrrd" | "nhdr" => FileFormat::Nrrd,
            "nii" | "nifti" | "nii.gz" => FileFormat::Nifti,
            "tif" | "tiff" => FileFormat::Tiff,
            "sgy" | "segy" | "seg-y" => FileFormat::SegY,
            "dcm" | "dicom" => FileFormat::Dicom,
            _ => {
                return Err(format!(
                    "unknown format {s:?} (expected raw, gz, rle, nrrd, nifti, tiff, segy or dicom)"
                ));
            }
        };
        Ok(f)
    }
}

/// The first `n` decompressed bytes of a gzip file (fewer if it is shorter), `None` if unreadable.
fn gunzip_head(path: &Path, n: usize) -> Option<Vec<u8>> {
    use std::io::Read;
    let f = std::fs::File::open(path).ok()?;
    let mut head = Vec::with_capacity(n);
    flate2::read::MultiGzDecoder::new(f)
        .take(n as u64)
        .read_to_end(&mut head)
        .ok()?;
    Some(head)
}

/// True when `x.img` / `x.img.gz` has an `x.hdr` beside it (an Analyze / NIfTI pair).
fn has_sibling_hdr(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let lower = name.to_ascii_lowercase();
    let stem_len = if lower.ends_with(".img.gz") {
        name.len() - 7
    } else {
        name.len() - 4
    };
    let stem = &name[..stem_len.min(name.len())];
    ["hdr", "HDR"]
        .iter()
        .any(|e| path.with_file_name(format!("{stem}.{e}")).is_file())
}

fn read_head(path: &Path, n: usize) -> Result<Vec<u8>, FormatError> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut head = Vec::with_capacity(n);
    f.take(n as u64)
        .read_to_end(&mut head)
        .map_err(|e| FormatError::io(path, e))?;
    Ok(head)
}

/// Decides the format of `path`: `opts.format`, else the extension, else magic bytes, else raw
/// when the caller gave dims (or a sidecar exists).
pub fn detect_format(path: &Path, opts: &OpenOptions) -> Result<FileFormat, FormatError> {
    if let Some(f) = opts.format {
        return Ok(f);
    }
    if let Some(f) = FileFormat::from_path(path) {
        return Ok(f);
    }
    let head = read_head(path, 352)?;
    if let Some(f) = FileFormat::from_magic(&head) {
        // A gzipped NIfTI without its usual name: look inside the first member.
        if f == FileFormat::RawGzip
            && gunzip_head(path, 352)
                .is_some_and(|h| FileFormat::from_magic(&h) == Some(FileFormat::Nifti))
        {
            return Ok(FileFormat::Nifti);
        }
        return Ok(f);
    }
    if opts.dims.is_some() || crate::raw::sidecar_path(path).is_file() {
        return Ok(FileFormat::Raw);
    }
    Err(FormatError::invalid(
        path,
        "cannot tell the file format: unknown extension and no recognised magic bytes \
         (give a format, or dims and a voxel type for headerless raw data)",
    ))
}

/// Opens one file (or a TIFF directory) as a reader, choosing the format by `opts.format`, else
/// the extension (`.raw .bin .dat .vol`, `.gz`, `.rle`, `.nrrd .nhdr`, `.nii .nii.gz .hdr`, `.img`
/// or `.img.gz` beside a `.hdr`,
/// `.tif .tiff` or a directory, `.sgy .segy`), else magic bytes.
pub fn open_reader(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let format = detect_format(path, opts)?;
    tracing::debug!(path = %path.display(), format = format.name(), "opening");
    match format {
        FileFormat::Raw => crate::raw::open(path, opts),
        FileFormat::RawGzip => crate::raw::open_gzip(path, opts),
        FileFormat::Rle => crate::rle::open(path, opts),
        FileFormat::Nrrd => crate::nrrd::open(path, opts),
        FileFormat::Nifti => crate::nifti::open(path, opts),
        FileFormat::Tiff => crate::tiff_stack::open(path, opts),
        FileFormat::SegY => crate::segy::open(path, opts),
        FileFormat::Dicom => crate::dicom::open(&[path.to_path_buf()], opts),
    }
}

fn spacing_close(a: Spacing, b: Spacing) -> bool {
    a.to_array()
        .iter()
        .zip(b.to_array())
        .all(|(x, y)| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()))
}

/// Opens several files as the time steps of one dataset (every file must have the same dims,
/// type and spacing). A file with several time steps contributes all of them. A single TIFF-slice
/// glob is a stack, not a time series: see [`crate::tiff_stack`].
///
/// Every file's header is checked at open time (the error names the file that differs); the
/// files are then opened one at a time while streaming, so only one is open at once.
pub fn open_sequence(
    paths: &[PathBuf],
    opts: &OpenOptions,
) -> Result<Box<dyn VolumeReader>, FormatError> {
    let Some(first_path) = paths.first() else {
        return Err(FormatError::Usage(
            "a time sequence needs at least one file".into(),
        ));
    };
    let first = open_reader(first_path, opts)?;
    let h0 = first.header().clone();
    let mut steps_per_file = vec![h0.time_steps];
    for p in &paths[1..] {
        let r = open_reader(p, opts)?;
        let h = r.header();
        let differs = if h.dims != h0.dims {
            Some(format!("dims {} differ from {}", h.dims, h0.dims))
        } else if h.voxel_type != h0.voxel_type {
            Some(format!(
                "voxel type {} differs from {}",
                h.voxel_type, h0.voxel_type
            ))
        } else if !spacing_close(h.spacing, h0.spacing) {
            Some(format!("spacing {} differs from {}", h.spacing, h0.spacing))
        } else {
            None
        };
        if let Some(d) = differs {
            return Err(FormatError::invalid(
                p,
                format!(
                    "{d} of the first file of the sequence, {}",
                    first_path.display()
                ),
            ));
        }
        steps_per_file.push(h.time_steps);
    }
    let total_steps: u64 = steps_per_file.iter().sum();
    let header = VolumeHeader {
        time_steps: total_steps,
        time_step_seconds: opts.time_step_seconds.or(h0.time_step_seconds),
        source: format!(
            "sequence of {} files, {} … {}",
            paths.len(),
            first_path.display(),
            paths
                .last()
                .map_or(String::new(), |p| p.display().to_string())
        ),
        ..h0
    };
    Ok(Box::new(SequenceReader {
        header,
        paths: paths.to_vec(),
        opts: opts.clone(),
        steps_per_file,
        current: Some(first),
        index: 0,
        slices_left: 0,
        started: false,
    }))
}

/// Streams the files of a time sequence one after another.
struct SequenceReader {
    header: VolumeHeader,
    paths: Vec<PathBuf>,
    opts: OpenOptions,
    steps_per_file: Vec<u64>,
    current: Option<Box<dyn VolumeReader>>,
    index: usize,
    slices_left: u64,
    started: bool,
}

impl VolumeReader for SequenceReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        crate::raw::check_whole_slices(&self.header, out.len())?;
        let sb = self.header.slice_bytes();
        let mut rest = out;
        if !self.started {
            self.started = true;
            self.slices_left = self.steps_per_file[0] * self.header.dims.z;
        }
        while !rest.is_empty() {
            if self.slices_left == 0 {
                self.current = None;
                self.index += 1;
                if self.index >= self.paths.len() {
                    return Err(FormatError::Usage(format!(
                        "{}: read past the last time step",
                        self.header.source
                    )));
                }
                self.slices_left = self.steps_per_file[self.index] * self.header.dims.z;
            }
            if self.current.is_none() {
                let p = &self.paths[self.index];
                let r = open_reader(p, &self.opts)?;
                let h = r.header();
                if h.dims != self.header.dims
                    || h.voxel_type != self.header.voxel_type
                    || h.time_steps != self.steps_per_file[self.index]
                {
                    return Err(FormatError::invalid(
                        p,
                        "file changed while the sequence was being read",
                    ));
                }
                self.current = Some(r);
            }
            let n = (rest.len() / sb).min(self.slices_left as usize);
            let (now, later) = rest.split_at_mut(n * sb);
            if let Some(r) = self.current.as_mut() {
                r.read_slices(now)?;
            }
            self.slices_left -= n as u64;
            rest = later;
        }
        Ok(())
    }
}

/// How to write a file; the format is usually taken from the extension
/// (`.raw`, `.gz`, `.rle`, `.nrrd`, `.nhdr`). `endian` applies to raw, gzip, RLE and NRRD output
/// (default little). NRRD is written with raw encoding unless `format` is
/// [`FileFormat::RawGzip`] and the path ends in `.nrrd` / `.nhdr`, which writes gzip encoding.
#[derive(Debug, Clone, Default)]
pub struct WriteOptions {
    pub format: Option<FileFormat>,
    pub endian: Option<Endian>,
}

/// Creates a streaming writer for a volume described by `header` (raw, gzip, RLE or NRRD),
/// publishing the file atomically on `finish`. Headerless formats get a sidecar JSON
/// (`<file>.json`) so that they reopen without flags; `.nhdr` writes a detached pair
/// (`x.nhdr` + `x.raw`). Several time steps: raw / gzip / RLE concatenate them, NRRD writes
/// dimension 4 with time the slowest axis.
pub fn create_writer(
    path: &Path,
    header: &crate::VolumeHeader,
    opts: &WriteOptions,
) -> Result<Box<dyn crate::VolumeWriter>, FormatError> {
    let endian = opts.endian.unwrap_or(Endian::Little);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let nrrd_ext = name.ends_with(".nrrd") || name.ends_with(".nhdr");
    let format = match opts.format {
        Some(FileFormat::RawGzip) if nrrd_ext => FileFormat::Nrrd,
        Some(f) => f,
        None => FileFormat::from_path(path).ok_or_else(|| {
            FormatError::Usage(format!(
                "{}: cannot tell which format to write from the extension (use .raw, .gz, .rle, .nrrd or .nhdr)",
                path.display()
            ))
        })?,
    };
    match format {
        FileFormat::Raw => crate::raw::create(path, header, endian),
        FileFormat::RawGzip => crate::raw::create_gzip(path, header, endian),
        FileFormat::Rle => crate::rle::create(path, header, endian),
        FileFormat::Nrrd => {
            let enc = if opts.format == Some(FileFormat::RawGzip) {
                crate::nrrd::NrrdEncoding::Gzip
            } else {
                crate::nrrd::NrrdEncoding::Raw
            };
            crate::nrrd::create(path, header, endian, enc, name.ends_with(".nhdr"))
        }
        other => Err(FormatError::Usage(format!(
            "{}: writing {} is not supported (write .raw, .gz, .rle, .nrrd or .nhdr)",
            path.display(),
            other.name()
        ))),
    }
}

/// Compares two names in natural order: runs of ASCII digits compare by numeric value
/// (`step_2` < `step_10`), everything else character by character. Names that compare equal
/// that way (`a01` vs `a1`) fall back to plain string order, so the order is total.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (ab, bb) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    while i < ab.len() && j < bb.len() {
        if ab[i].is_ascii_digit() && bb[j].is_ascii_digit() {
            let (si, sj) = (i, j);
            while i < ab.len() && ab[i].is_ascii_digit() {
                i += 1;
            }
            while j < bb.len() && bb[j].is_ascii_digit() {
                j += 1;
            }
            // Strip leading zeros, then a longer digit run is a larger number.
            let na = trim_zeros(&ab[si..i]);
            let nb = trim_zeros(&bb[sj..j]);
            let ord = na.len().cmp(&nb.len()).then_with(|| na.cmp(nb));
            if ord != Ordering::Equal {
                return ord;
            }
        } else {
            // Compare one UTF-8 character at a time (byte order of UTF-8 is code point order).
            let ca = char_at(a, i);
            let cb = char_at(b, j);
            if ca != cb {
                return ca.cmp(&cb);
            }
            i += ca.len_utf8();
            j += cb.len_utf8();
        }
    }
    (ab.len() - i).cmp(&(bb.len() - j)).then_with(|| a.cmp(b))
}

fn trim_zeros(d: &[u8]) -> &[u8] {
    let n = d.iter().take_while(|&&c| c == b'0').count();
    &d[n..]
}

fn char_at(s: &str, i: usize) -> char {
    s.get(i..).and_then(|t| t.chars().next()).unwrap_or('\0')
}

/// Expands shell-style patterns (`*`, `?`, `[...]`, via the `glob` crate) into paths. A
/// pattern without wildcards is taken as a literal path. The whole list is sorted in natural
/// order ([`natural_cmp`], so `step_2` comes before `step_10` however the shell ordered them) and
/// duplicates are removed. A wildcard pattern that matches nothing is an error naming it.
pub fn expand_inputs(patterns: &[String]) -> Result<Vec<PathBuf>, FormatError> {
    let mut out = Vec::new();
    for pat in patterns {
        if !pat.contains(['*', '?', '[']) {
            out.push(PathBuf::from(pat));
            continue;
        }
        let paths = glob::glob(pat)
            .map_err(|e| FormatError::Usage(format!("invalid pattern {pat:?}: {e}")))?;
        let before = out.len();
        for entry in paths {
            match entry {
                Ok(p) => out.push(p),
                Err(e) => {
                    let path = e.path().to_path_buf();
                    return Err(FormatError::io(path, e.into()));
                }
            }
        }
        if out.len() == before {
            return Err(FormatError::Usage(format!(
                "pattern {pat:?} matches no files"
            )));
        }
    }
    out.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    out.dedup();
    Ok(out)
}
