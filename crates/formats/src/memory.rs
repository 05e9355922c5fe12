//! A [`VolumeReader`] over an in-memory volume: the path by which computed results (crops,
//! resamples, gradient magnitudes) are written to the store like any imported file.

use crate::{FormatError, VolumeHeader, VolumeReader};
use voltile_core::AnyVolume;

/// Streams the slices of an in-memory volume (one time step).
pub struct MemoryReader {
    header: VolumeHeader,
    volume: AnyVolume,
    offset: usize,
}

impl MemoryReader {
    pub fn new(
        volume: AnyVolume,
        spacing: voltile_core::Spacing,
        source: impl Into<String>,
    ) -> Self {
        let header = VolumeHeader {
            dims: volume.dims(),
            voxel_type: volume.voxel_type(),
            spacing,
            time_steps: 1,
            time_step_seconds: None,
            source: source.into(),
            space: Default::default(),
        };
        MemoryReader {
            header,
            volume,
            offset: 0,
        }
    }
}

impl MemoryReader {
    /// The same reader, placing its voxels in `space`.
    pub fn with_space(mut self, space: voltile_core::Space) -> Self {
        self.header.space = space;
        self
    }
}

impl VolumeReader for MemoryReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let bytes = self.volume.as_bytes();
        self.header.whole_slices(out.len())?;
        let end = self.offset + out.len();
        if end > bytes.len() {
            return Err(FormatError::Usage(format!(
                "{}: read past the last slice ({} of {} bytes)",
                self.header.source,
                end,
                bytes.len()
            )));
        }
        out.copy_from_slice(&bytes[self.offset..end]);
        self.offset = end;
        Ok(())
    }
}
