//! Streaming readers and writers for volume files, and deterministic synthetic volumes.
//!
//! Everything here streams: a [`VolumeReader`] hands out whole z-slices in order (time step 0
//! slices 0..z, then time step 1, ...), so an importer holds a few slabs in memory whatever the file
//! size. A [`VolumeWriter`] takes slices in the same order and publishes the file atomically (written
//! under a temporary name, renamed on `finish`), so a failed export leaves nothing behind.
//!
//! Samples handed out by readers are always **native-endian** values of [`VolumeHeader::voxel_type`];
//! byte swapping, decompression and scaling (NIfTI slope/intercept) happen inside the reader.
//!
//! This crate knows nothing of the store; it depends only on `voltile-core`.

mod error;
pub use error::FormatError;

use voltile_core::{Dims, Space, Spacing, VoxelType};

/// What a reader knows about the volume it streams.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeHeader {
    pub dims: Dims,
    pub voxel_type: VoxelType,
    pub spacing: Spacing,
    /// Number of time steps (1 for a static volume).
    pub time_steps: u64,
    /// Time between steps in seconds, where the file says so.
    pub time_step_seconds: Option<f64>,
    /// Human-readable description of the source (file path, format, encoding).
    pub source: String,
    /// Where the voxels are in the world (origin, directions, frame, units), as far as the
    /// file says; the default (identity, no units) otherwise.
    pub space: Space,
}

impl VolumeHeader {
    /// Bytes in one z-slice.
    pub fn slice_bytes(&self) -> usize {
        self.dims.slice_voxels() as usize * self.voxel_type.size_bytes()
    }
    /// Bytes in one time step.
    pub fn step_bytes(&self) -> u64 {
        self.dims.voxels() * self.voxel_type.size_bytes() as u64
    }

    /// The number of z-slices in a [`VolumeReader::read_slices`] request of `bytes`, or an error
    /// naming the source when it is not a whole number of slices.
    pub fn whole_slices(&self, bytes: usize) -> Result<u64, FormatError> {
        let sb = self.slice_bytes();
        if sb == 0 || !bytes.is_multiple_of(sb) {
            return Err(FormatError::Usage(format!(
                "{}: read of {bytes} bytes is not a whole number of {sb}-byte slices",
                self.source
            )));
        }
        Ok((bytes / sb) as u64)
    }

    /// [`VolumeHeader::whole_slices`], and a check that the slices `next .. next + n` exist,
    /// counting through all time steps.
    pub fn slices_to_read(&self, bytes: usize, next: u64) -> Result<u64, FormatError> {
        let n = self.whole_slices(bytes)?;
        let total = self.dims.z.saturating_mul(self.time_steps);
        if next.saturating_add(n) > total {
            return Err(FormatError::Usage(format!(
                "{}: read of {n} slices from slice {next} goes past the last of {total} slices",
                self.source
            )));
        }
        Ok(n)
    }
}

/// A source of volume slices, read front to back.
pub trait VolumeReader: Send {
    fn header(&self) -> &VolumeHeader;

    /// Fills `out` with the next `out.len() / slice_bytes` z-slices, in (time step, z) order, as
    /// native-endian samples. `out.len()` must be a whole number of slices. Reading past the last
    /// slice of the last time step is an error, as is a file that ends early (the message names
    /// the file, what was expected and what was found).
    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError>;
}

/// A sink of volume slices, written front to back, published on `finish`.
pub trait VolumeWriter: Send {
    /// Appends whole z-slices (native-endian samples of the header's type).
    fn write_slices(&mut self, data: &[u8]) -> Result<(), FormatError>;
    /// Flushes and atomically publishes the file. Dropping a writer without finishing removes
    /// its temporary file.
    fn finish(self: Box<Self>) -> Result<(), FormatError>;
}

pub mod dicom;
mod dicom_scan;
pub mod dicom_zip;
pub mod image;
pub mod memory;
pub mod mesh;
pub mod nifti;
pub mod nrrd;
pub mod open;
pub mod raw;
pub mod rle;
pub mod segy;
pub mod synth;
pub mod synth_ct;
pub mod tiff_stack;

pub use memory::MemoryReader;
pub use open::{FileFormat, OpenOptions, WriteOptions, create_writer, open_reader, open_sequence};
