//! (being written by fmtB)

use crate::{FormatError, OpenOptions, VolumeReader};
use std::path::Path;

/// Opens a file of this format as a streaming reader.
pub fn open(path: &Path, opts: &OpenOptions) -> Result<Box<dyn VolumeReader>, FormatError> {
    let _ = opts;
    Err(FormatError::invalid(path, "reader not written yet"))
}
