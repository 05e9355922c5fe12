//! TIFF stacks: a multi-page TIFF (each page one z-slice), a directory of single-slice TIFFs, or
//! an explicit list of files (a glob), read through the `tiff` crate and streamed one page per
//! slice.
//!
//! The stack is the pages of every file in order (a directory is sorted naturally, so
//! `slice2.tif` comes before `slice10.tif`); a file with several pages contributes them all.
//! Pages must be single-sample grayscale: 8-, 16- or 32-bit unsigned or signed integers, 32- or
//! 64-bit IEEE floats (`SampleFormat`), any compression the `tiff` crate decodes. Every page must
//! have the size and type of the first; opening checks all of them (reading only the page
//! directories) and names the first that differs. Spacing comes from `OpenOptions::spacing`
//! (resolution tags are ignored); photometric interpretation is ignored (values are as stored).

use crate::{FormatError, OpenOptions, VolumeHeader, VolumeReader};
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use tiff::decoder::{Decoder, Limits};
use tiff::tags::Tag;
use tiff::{ColorType, TiffError};
use voltile_core::{Dims, VoxelType};

type Dec = Decoder<BufReader<File>>;

fn tiff_err(path: &Path, page: u64, e: TiffError) -> FormatError {
    match e {
        TiffError::IoError(io) => FormatError::io(path, io),
        other => FormatError::invalid(path, format!("page {}: {other}", page + 1)),
    }
}

fn open_decoder(path: &Path) -> Result<Dec, FormatError> {
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    // The default `decoding_buffer_size` bounds what a corrupt tag can make the decoder
    // allocate; pixels are decoded straight into the caller's slice buffer, which it does not
    // cap. One strip or tile may hold up to 1 GiB of compressed data (a whole large slice).
    let mut limits = Limits::default();
    limits.intermediate_buffer_size = 1 << 30;
    Decoder::new(BufReader::with_capacity(1 << 20, f))
        .map(|d| d.with_limits(limits))
        .map_err(|e| match e {
            TiffError::IoError(io) => FormatError::io(path, io),
            other => FormatError::invalid(path, format!("not a readable TIFF: {other}")),
        })
}

/// The (width, height, type) of the current page.
fn page_layout(d: &mut Dec, path: &Path, page: u64) -> Result<(u32, u32, VoxelType), FormatError> {
    let (w, h) = d.dimensions().map_err(|e| tiff_err(path, page, e))?;
    let ct = d.colortype().map_err(|e| tiff_err(path, page, e))?;
    let bits = match ct {
        ColorType::Gray(b) => b,
        other => {
            return Err(FormatError::invalid(
                path,
                format!(
                    "page {}: colour type {other:?}, expected single-sample grayscale",
                    page + 1
                ),
            ));
        }
    };
    let fmt = d
        .find_tag_unsigned_vec::<u16>(Tag::SampleFormat)
        .map_err(|e| tiff_err(path, page, e))?
        .and_then(|v| v.first().copied())
        .unwrap_or(1);
    let vt = match (bits, fmt) {
        (8, 1) => VoxelType::U8,
        (8, 2) => VoxelType::I8,
        (16, 1) => VoxelType::U16,
        (16, 2) => VoxelType::I16,
        (32, 1) => VoxelType::U32,
        (32, 2) => VoxelType::I32,
        (32, 3) => VoxelType::F32,
        (64, 3) => VoxelType::F64,
        _ => {
            let kind = match fmt {
                1 => "unsigned integer",
                2 => "signed integer",
                3 => "float",
                _ => "unknown-format",
            };
            return Err(FormatError::invalid(
                path,
                format!(
                    "page {}: {bits}-bit {kind} samples are not supported; expected 8/16/32-bit integers or 32/64-bit floats",
                    page + 1
                ),
            ));
        }
    };
    Ok((w, h, vt))
}

fn is_tiff_name(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("tif") || e.eq_ignore_ascii_case("tiff"))
}

/// Lists the `.tif`/`.tiff` files of a directory in natural order.
pub fn list_dir(dir: &Path) -> Result<Vec<PathBuf>, FormatError> {
    let rd = std::fs::read_dir(dir).map_err(|e| FormatError::io(dir, e))?;
    let mut files = Vec::new();
    for entry in rd {
        let p = entry.map_err(|e| FormatError::io(dir, e))?.path();
        if p.is_file() && is_tiff_name(&p) {
            files.push(p);
        }
    }
    files.sort_by(|a, b| {
        let name = |p: &PathBuf| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        crate::open::natural_cmp(&name(a), &name(b))
    });
    if files.is_empty() {
        return Err(FormatError::invalid(
            dir,
            "directory holds no .tif or .tiff files",
        ));
    }
    Ok(files)
}

/// Opens a multi-page TIFF, or every `.tif`/`.tiff` in a directory (natural order), as a stack.
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    if path.is_dir() {
        let files = list_dir(path)?;
        open_files(&files, opts)
    } else {
        open_files(&[path.to_path_buf()], opts)
    }
}

/// Opens a list of TIFF files (in the order given) as one stack of their pages.
pub fn open_files(
    paths: &[PathBuf],
    opts: &OpenOptions,
) -> Result<Box<dyn VolumeReader>, FormatError> {
    let Some(first_path) = paths.first() else {
        return Err(FormatError::Usage(
            "no TIFF files given for the stack".into(),
        ));
    };
    let mut layout: Option<(u32, u32, VoxelType)> = None;
    let mut pages = Vec::with_capacity(paths.len());
    for p in paths {
        let mut d = open_decoder(p)?;
        let mut n = 0u64;
        loop {
            let l = page_layout(&mut d, p, n)?;
            match layout {
                None => layout = Some(l),
                Some(first) if first != l => {
                    return Err(FormatError::invalid(
                        p,
                        format!(
                            "page {} is {}×{} {}, but the stack's first page ({} page 1) is {}×{} {}",
                            n + 1,
                            l.0,
                            l.1,
                            l.2,
                            first_path.display(),
                            first.0,
                            first.1,
                            first.2
                        ),
                    ));
                }
                Some(_) => {}
            }
            n += 1;
            if !d.more_images() {
                break;
            }
            d.next_image().map_err(|e| tiff_err(p, n, e))?;
        }
        pages.push(n);
    }
    let (w, h, vt) = layout.ok_or_else(|| FormatError::invalid(first_path, "no pages"))?;
    let total: u64 = pages.iter().sum();
    let dims = Dims::new(w as u64, h as u64, total);
    if dims.is_empty() {
        return Err(FormatError::invalid(
            first_path,
            format!("pages are {w}×{h}: empty"),
        ));
    }
    let source = if paths.len() == 1 {
        format!(
            "{} (TIFF, {total} pages of {w}×{h} {vt})",
            first_path.display()
        )
    } else {
        format!(
            "{} … {} (TIFF stack of {} files, {total} pages of {w}×{h} {vt})",
            first_path.display(),
            paths
                .last()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            paths.len()
        )
    };
    let header = VolumeHeader {
        dims,
        voxel_type: vt,
        spacing: opts.spacing.unwrap_or_default(),
        time_steps: 1,
        time_step_seconds: None,
        source,
        space: Default::default(),
    };
    Ok(Box::new(TiffStackReader {
        header,
        layout: (w, h, vt),
        files: paths.iter().cloned().zip(pages).collect(),
        file: 0,
        page: 0,
        decoder: None,
        next_slice: 0,
    }))
}

struct TiffStackReader {
    header: VolumeHeader,
    layout: (u32, u32, VoxelType),
    files: Vec<(PathBuf, u64)>,
    /// The file and page of the next slice.
    file: usize,
    page: u64,
    /// Decoder of `file`, positioned at `page`.
    decoder: Option<Dec>,
    next_slice: u64,
}

impl TiffStackReader {
    fn read_page(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let Some((path, pages)) = self.files.get(self.file).cloned() else {
            return Err(FormatError::Usage(format!(
                "{}: no more pages",
                self.header.source
            )));
        };
        let page = self.page;
        let mut d = match self.decoder.take() {
            Some(d) => d,
            None => open_decoder(&path)?,
        };
        // Re-check the page: the file may have changed since it was opened.
        let l = page_layout(&mut d, &path, page)?;
        if l != self.layout {
            return Err(FormatError::invalid(
                &path,
                format!(
                    "page {} is now {}×{} {}, expected {}×{} {} (file changed since it was opened?)",
                    page + 1,
                    l.0,
                    l.1,
                    l.2,
                    self.layout.0,
                    self.layout.1,
                    self.layout.2
                ),
            ));
        }
        d.read_image_bytes(out)
            .map_err(|e| tiff_err(&path, page, e))?;
        if page + 1 < pages {
            d.next_image().map_err(|e| tiff_err(&path, page + 1, e))?;
            self.page += 1;
            self.decoder = Some(d);
        } else {
            self.file += 1;
            self.page = 0;
        }
        Ok(())
    }
}

impl VolumeReader for TiffStackReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        self.header.slices_to_read(out.len(), self.next_slice)?;
        let sb = self.header.slice_bytes();
        for s in out.chunks_exact_mut(sb) {
            self.read_page(s)?;
            self.next_slice += 1;
        }
        Ok(())
    }
}
