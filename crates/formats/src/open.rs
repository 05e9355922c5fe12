//! Choosing a reader for a path: by extension and magic bytes, with flags for headerless formats.
//! (Being written: the dispatcher's signatures are fixed, the bodies land with the readers.)

use crate::{FormatError, VolumeReader};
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
    /// Bytes to skip at the start of a raw file.
    pub header_bytes: u64,
    /// Seconds between time steps (for sequences and 4D files).
    pub time_step_seconds: Option<f64>,
}

/// Opens one file (or a TIFF directory) as a reader.
pub fn open_reader(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let _ = (path, opts);
    Err(FormatError::Usage("readers are being written".into()))
}

/// Opens several files as the time steps of one dataset (every file must have the same dims,
/// type and spacing). A single TIFF-slice glob is a stack, not a time series: see
/// [`crate::tiff_stack`].
pub fn open_sequence(
    paths: &[PathBuf],
    opts: &OpenOptions,
) -> Result<Box<dyn VolumeReader>, FormatError> {
    let _ = (paths, opts);
    Err(FormatError::Usage("readers are being written".into()))
}

/// How to write a file; the format is usually taken from the extension
/// (`.raw`, `.gz`, `.rle`, `.nrrd`, `.nhdr`).
#[derive(Debug, Clone, Default)]
pub struct WriteOptions {
    pub format: Option<FileFormat>,
    pub endian: Option<Endian>,
}

/// Creates a streaming writer for a volume described by `header` (raw, gzip, RLE or NRRD),
/// publishing the file atomically on `finish`.
pub fn create_writer(
    path: &Path,
    header: &crate::VolumeHeader,
    opts: &WriteOptions,
) -> Result<Box<dyn crate::VolumeWriter>, FormatError> {
    let _ = (path, header, opts);
    Err(FormatError::Usage("writers are being written".into()))
}
