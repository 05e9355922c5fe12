//! Zip archives of DICOM series (how PACS exports and download sites hand series out): the
//! archive's files are extracted into a private temporary folder (under `TMPDIR`), read there as
//! a folder of slices, and removed when the reader is dropped. Paths in errors and in the
//! dataset's source name the file inside the archive (`head.zip/series/IM0001`), not the
//! temporary copy.
//!
//! Extraction is bounded: entries whose names would leave the folder (`../`, absolute paths)
//! are refused, an entry that inflates past its declared size is refused (a zip bomb lies about
//! it), as is an archive declaring more than [`MAX_ENTRIES`] entries or [`MAX_BYTES`] in all;
//! encrypted entries are refused with the entry named.

use crate::FormatError;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The most entries an archive may declare (a series has one file per slice).
pub const MAX_ENTRIES: usize = 200_000;
/// The most bytes an archive's files may declare in all, uncompressed.
pub const MAX_BYTES: u64 = 256 << 30;

/// True when `path` is a file that starts with a zip local-file header (`PK\3\4`), or is an
/// empty archive (`PK\5\6`).
pub fn is_zip_file(path: &Path) -> bool {
    let Ok(mut f) = std::fs::File::open(path) else {
        return false;
    };
    let mut head = [0u8; 4];
    f.read_exact(&mut head).is_ok() && (head == *b"PK\x03\x04" || head == *b"PK\x05\x06")
}

/// An archive extracted into a temporary folder, removed with this value.
pub(crate) struct Extracted {
    dir: tempfile::TempDir,
    archive: PathBuf,
}

impl Extracted {
    /// The folder holding the archive's files.
    pub(crate) fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// `path` (inside the temporary folder) as the archive's path joined with the entry's
    /// name; other paths unchanged.
    fn outside(&self, path: &Path) -> PathBuf {
        match path.strip_prefix(self.dir.path()) {
            Ok(rest) => self.archive.join(rest),
            Err(_) => path.to_path_buf(),
        }
    }

    /// The same text with the temporary folder replaced by the archive's path.
    pub(crate) fn rebase_text(&self, text: &str) -> String {
        text.replace(
            &self.dir.path().display().to_string(),
            &self.archive.display().to_string(),
        )
    }

    /// An error of the reader with its paths, and the paths in its text, named through the
    /// archive.
    pub(crate) fn rebase(&self, e: FormatError) -> FormatError {
        match e {
            FormatError::Io { path, error } => FormatError::Io {
                path: self.outside(&path),
                error: std::io::Error::new(error.kind(), self.rebase_text(&error.to_string())),
            },
            FormatError::Invalid { path, message } => FormatError::Invalid {
                path: self.outside(&path),
                message: self.rebase_text(&message),
            },
            e => e,
        }
    }
}

/// Extracts the files of the zip archive at `path` into a new temporary folder.
pub(crate) fn extract(path: &Path) -> Result<Extracted, FormatError> {
    let bad = |m: String| FormatError::invalid(path, m);
    let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| bad(format!("not a readable zip archive: {e}")))?;
    if zip.len() > MAX_ENTRIES {
        return Err(bad(format!(
            "the archive declares {} entries, more than the {MAX_ENTRIES} a series archive may hold",
            zip.len()
        )));
    }
    let dir = tempfile::Builder::new()
        .prefix("voltile-dicom-zip-")
        .tempdir()
        .map_err(|e| FormatError::io(std::env::temp_dir(), e))?;
    let mut total = 0u64;
    for i in 0..zip.len() {
        let mut entry = zip
            .by_index(i)
            .map_err(|e| bad(format!("entry {i}: {e}")))?;
        let name = entry
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| format!("entry {i}"));
        if entry.is_dir() {
            continue;
        }
        let Some(rel) = entry.enclosed_name() else {
            return Err(bad(format!(
                "entry {name:?} would be written outside the archive's folder"
            )));
        };
        let declared = entry.size();
        total = total.saturating_add(declared);
        if total > MAX_BYTES {
            return Err(bad(format!(
                "the archive's files declare more than {} GiB",
                MAX_BYTES >> 30
            )));
        }
        let to = dir.path().join(&rel);
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
        }
        let mut out = std::fs::File::create(&to).map_err(|e| FormatError::io(&to, e))?;
        // One byte more than declared: an entry that gives it inflates past its size.
        let copied = std::io::copy(&mut (&mut entry).take(declared + 1), &mut out)
            .map_err(|e| bad(format!("entry {name:?}: {e}")))?;
        if copied > declared {
            return Err(bad(format!(
                "entry {name:?} inflates past its declared {declared} bytes"
            )));
        }
    }
    Ok(Extracted {
        dir,
        archive: path.to_path_buf(),
    })
}
