//! Import options, chunk compression, progress reporting and dataset-name validation.

use crate::StoreError;
use std::fmt;
use std::str::FromStr;
use voltile_core::Dims;

/// How chunks are compressed on disk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Compression {
    /// Zstandard (the default, level 1: fast and close to level 3 in ratio on volume data).
    Zstd { level: i32 },
    /// Gzip (deflate), level 0–9.
    Gzip { level: u32 },
    /// No compression.
    None,
}

impl Compression {
    pub const DEFAULT_ZSTD_LEVEL: i32 = 1;
    pub const DEFAULT_GZIP_LEVEL: u32 = 6;
}

impl Default for Compression {
    fn default() -> Self {
        Compression::Zstd {
            level: Compression::DEFAULT_ZSTD_LEVEL,
        }
    }
}

impl fmt::Display for Compression {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Compression::Zstd { level } => write!(f, "zstd:{level}"),
            Compression::Gzip { level } => write!(f, "gzip:{level}"),
            Compression::None => f.write_str("none"),
        }
    }
}

impl FromStr for Compression {
    type Err = StoreError;
    /// Parses `zstd`, `zstd:5`, `gzip`, `gzip:9`, `none`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        let (kind, level) = match t.split_once(':') {
            Some((k, l)) => (k.to_string(), Some(l.trim().to_string())),
            None => (t.clone(), None),
        };
        let bad = |why: &str| {
            StoreError::Options(format!(
                "compression {s:?}: {why} (expected zstd, zstd:<1-22>, gzip, gzip:<0-9> or none)"
            ))
        };
        match kind.as_str() {
            "zstd" => {
                let level = match level {
                    Some(l) => l.parse::<i32>().map_err(|_| bad("level is not a number"))?,
                    None => Compression::DEFAULT_ZSTD_LEVEL,
                };
                if !(-7..=22).contains(&level) {
                    return Err(bad("zstd level out of range"));
                }
                Ok(Compression::Zstd { level })
            }
            "gzip" => {
                let level = match level {
                    Some(l) => l.parse::<u32>().map_err(|_| bad("level is not a number"))?,
                    None => Compression::DEFAULT_GZIP_LEVEL,
                };
                if level > 9 {
                    return Err(bad("gzip level out of range"));
                }
                Ok(Compression::Gzip { level })
            }
            "none" if level.is_none() => Ok(Compression::None),
            _ => Err(bad("unknown compression")),
        }
    }
}

/// Level-0 bytes (all time steps) above which an import without `shard_chunks` is sharded:
/// 4 GiB, so that a large dataset is thousands of files rather than millions.
pub const AUTO_SHARD_ABOVE_BYTES: u64 = 4 << 30;
/// The most an automatically chosen shard depth may make the importer hold in one slab (a
/// slab is `chunk × shard` slices deep).
pub const AUTO_SHARD_SLAB_BYTES: u64 = 2 << 30;

/// How to import a volume.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportOptions {
    /// Edge of the cubic chunks in voxels (default 64; clipped to the volume on small axes).
    pub chunk: u64,
    pub compression: Compression,
    /// Shard the arrays: each shard file holds `n×n×n` chunks. `None`: unsharded, unless the
    /// dataset is larger than `shard_above_bytes` ([`ImportOptions::shards_for`]).
    pub shard_chunks: Option<u64>,
    /// Level-0 bytes above which a dataset is sharded when `shard_chunks` is `None` (default
    /// [`AUTO_SHARD_ABOVE_BYTES`]); `None`: never.
    pub shard_above_bytes: Option<u64>,
    /// Replace an existing dataset of the same name.
    pub overwrite: bool,
    /// Description of the source; defaults to the reader's.
    pub source: Option<String>,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions {
            chunk: 64,
            compression: Compression::default(),
            shard_chunks: None,
            shard_above_bytes: Some(AUTO_SHARD_ABOVE_BYTES),
            overwrite: false,
            source: None,
        }
    }
}

impl ImportOptions {
    /// The shard depth an import of a volume of `dims` × `time_steps` with samples of
    /// `bytes_per_sample` uses: `shard_chunks` when given; else, for a dataset larger than
    /// `shard_above_bytes`, the deepest of 4 and 2 chunks per shard edge whose slab fits in
    /// [`AUTO_SHARD_SLAB_BYTES`] (none when neither does).
    pub fn shards_for(&self, dims: Dims, time_steps: u64, bytes_per_sample: usize) -> Option<u64> {
        if self.shard_chunks.is_some() {
            return self.shard_chunks;
        }
        let bps = bytes_per_sample as u64;
        let total = dims.voxels().saturating_mul(bps).saturating_mul(time_steps);
        if self.shard_above_bytes.is_none_or(|limit| total <= limit) {
            return None;
        }
        let chunk = self.chunk.max(1);
        let slice = dims.slice_voxels().saturating_mul(bps);
        // The importer's slab: `chunk × n` slices (see `import::write_dataset`).
        [4u64, 2]
            .into_iter()
            .find(|&n| slice.saturating_mul(chunk.min(dims.z) * n) <= AUTO_SHARD_SLAB_BYTES)
    }

    pub(crate) fn validate(&self) -> Result<(), StoreError> {
        if !(1..=1024).contains(&self.chunk) {
            return Err(StoreError::Options(format!(
                "chunk size {} is outside 1..=1024",
                self.chunk
            )));
        }
        if let Some(s) = self.shard_chunks
            && !(1..=64).contains(&s)
        {
            return Err(StoreError::Options(format!(
                "shard_chunks {s} is outside 1..=64"
            )));
        }
        Ok(())
    }
}

/// Progress of a long operation; the CLI implements it with a progress bar.
pub trait Progress: Send + Sync {
    fn start(&self, total_bytes: u64, what: &str);
    fn advance(&self, bytes: u64);
    fn finish(&self);
    /// Says what the operation does now (`import wave · step 3/169`), the count unchanged.
    fn describe(&self, _what: &str) {}
}

/// A [`Progress`] that reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn start(&self, _total_bytes: u64, _what: &str) {}
    fn advance(&self, _bytes: u64) {}
    fn finish(&self) {}
}

/// Checks a dataset name: 1–128 characters of `[A-Za-z0-9_.-]`, not starting with `.` or `-`,
/// and without `..`. Anything else could escape the store root or hide the dataset.
pub fn validate_name(name: &str) -> Result<(), StoreError> {
    let bad = |why: &str| StoreError::BadName {
        name: name.to_string(),
        why: why.to_string(),
    };
    if name.is_empty() {
        return Err(bad("the name is empty"));
    }
    if name.len() > 128 {
        return Err(bad("longer than 128 characters"));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-')))
    {
        return Err(bad(&format!(
            "character {c:?} is not allowed (use letters, digits, '_', '.', '-')"
        )));
    }
    if name.starts_with('.') || name.starts_with('-') {
        return Err(bad("must not start with '.' or '-'"));
    }
    if name.contains("..") {
        return Err(bad("must not contain \"..\""));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn compression_parse() {
        assert_eq!(
            "zstd".parse::<Compression>().unwrap(),
            Compression::Zstd { level: 1 }
        );
        assert_eq!(
            "zstd:5".parse::<Compression>().unwrap(),
            Compression::Zstd { level: 5 }
        );
        assert_eq!(
            "gzip".parse::<Compression>().unwrap(),
            Compression::Gzip { level: 6 }
        );
        assert_eq!(
            "GZIP:9".parse::<Compression>().unwrap(),
            Compression::Gzip { level: 9 }
        );
        assert_eq!("none".parse::<Compression>().unwrap(), Compression::None);
        for bad in ["lz4", "zstd:x", "gzip:10", "none:1", ""] {
            assert!(bad.parse::<Compression>().is_err(), "{bad}");
        }
        for c in [
            Compression::Zstd { level: 3 },
            Compression::Gzip { level: 2 },
            Compression::None,
        ] {
            assert_eq!(c.to_string().parse::<Compression>().unwrap(), c);
        }
    }

    #[test]
    fn names() {
        for ok in ["a", "ct_head.v2", "A-1", "x".repeat(128).as_str()] {
            validate_name(ok).unwrap();
        }
        for bad in [
            "",
            ".hidden",
            "-x",
            "../x",
            "a/b",
            "a..b",
            "a b",
            "é",
            &"x".repeat(129),
        ] {
            assert!(
                matches!(validate_name(bad), Err(StoreError::BadName { .. })),
                "{bad}"
            );
        }
    }
}
