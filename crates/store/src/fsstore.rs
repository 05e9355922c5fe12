//! The storage the importer writes through: zarrs' filesystem store for reads, with plain writes
//! that skip its per-file `fsync`.
//!
//! `zarrs_filesystem` syncs every chunk file before returning, which made a 256³ import spend
//! most of its time in `fsync` (~300 files). An import is published by renaming a temporary
//! directory, so a crash before the rename leaves only a temporary directory that the next
//! `Store::open` removes; chunk files need no individual durability barrier. (A crash *after* the
//! rename, before the page cache is written back, can lose data as with any unsynced write;
//! like zarr-python, we accept that.)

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
