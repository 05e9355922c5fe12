//! The storage the importer writes through: zarrs' filesystem store for reads, with plain writes
//! that skip its per-file `fsync`, and the one durability barrier an import takes before it is
//! published ([`sync_tree`]).
//!
//! `zarrs_filesystem` syncs every chunk file before returning, which made a 256³ import spend
//! most of its time in `fsync` (~300 files). An import is published by renaming (or, over an
//! old dataset, atomically exchanging) a temporary directory (`crate::publish`), so a crash
//! before that leaves only a temporary directory that the next `Store::open` removes; chunk
//! files need no individual barrier while they are written. Before the rename the whole
//! temporary tree is made durable at once (`syncfs` on Linux, one `fsync` per file elsewhere),
//! and after it the store directory is synced, so a crash at any point leaves either the old
//! dataset or the complete new one.

use std::path::Path;
use zarrs::filesystem::FilesystemStore;
use zarrs::storage::byte_range::ByteRangeIterator;
use zarrs::storage::{
    Bytes, MaybeBytesIterator, OffsetBytesIterator, ReadableStorageTraits, StorageError, StoreKey,
    StorePrefix, WritableStorageTraits,
};

/// A filesystem store whose whole-value writes are not synced.
pub(crate) struct ImportStore {
    inner: FilesystemStore,
}

impl ImportStore {
    pub fn new(dir: &Path) -> Result<Self, String> {
        Ok(ImportStore {
            inner: FilesystemStore::new(dir).map_err(|e| e.to_string())?,
        })
    }
}

impl ReadableStorageTraits for ImportStore {
    fn get_partial_many<'a>(
        &'a self,
        key: &StoreKey,
        byte_ranges: ByteRangeIterator<'a>,
    ) -> Result<MaybeBytesIterator<'a>, StorageError> {
        self.inner.get_partial_many(key, byte_ranges)
    }
    fn size_key(&self, key: &StoreKey) -> Result<Option<u64>, StorageError> {
        self.inner.size_key(key)
    }
    fn supports_get_partial(&self) -> bool {
        self.inner.supports_get_partial()
    }
}

impl WritableStorageTraits for ImportStore {
    fn set(&self, key: &StoreKey, value: Bytes) -> Result<(), StorageError> {
        let path = self.inner.key_to_fspath(key);
        // Write first; create the directory only when it is missing (saves a stat per chunk).
        match std::fs::write(&path, &value) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent)?;
                }
                std::fs::write(&path, &value)?;
            }
            r => r?,
        }
        Ok(())
    }
    fn set_partial_many(
        &self,
        key: &StoreKey,
        offset_values: OffsetBytesIterator,
    ) -> Result<(), StorageError> {
        self.inner.set_partial_many(key, offset_values)
    }
    fn erase(&self, key: &StoreKey) -> Result<(), StorageError> {
        self.inner.erase(key)
    }
    fn erase_prefix(&self, prefix: &StorePrefix) -> Result<(), StorageError> {
        self.inner.erase_prefix(prefix)
    }
    fn supports_set_partial(&self) -> bool {
        false
    }
}

/// Makes every file under `dir` durable: on Linux one `syncfs` of the filesystem holding it
/// (measured: ~3 ms against ~0.1 s for 300 per-file `fsync`s of a 256³ import), elsewhere an
/// `fsync` of each file and directory.
pub(crate) fn sync_tree(dir: &Path) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    {
        let d = std::fs::File::open(dir)?;
        rustix::fs::syncfs(&d)?;
        Ok(())
    }
    #[cfg(not(target_os = "linux"))]
    {
        for entry in std::fs::read_dir(dir)? {
            let entry = entry?;
            if entry.file_type()?.is_dir() {
                sync_tree(&entry.path())?;
            } else {
                std::fs::File::open(entry.path())?.sync_all()?;
            }
        }
        sync_dir(dir)
    }
}

/// Makes a directory's entries (a rename into it) durable.
pub(crate) fn sync_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}
