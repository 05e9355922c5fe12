//! Where the frame service gets its voxels: a [`DataSource`] opens a dataset by name as a
//! [`SourceDataset`], which describes itself with the store's [`DatasetInfo`] and reads regions
//! of a level and time step. The store implements it here ([`voltile_store::Store`], through
//! the one store→renderer adapter [`voltile_ops::StoreSource`], which also assembles a moved
//! lens from its overlap with the previous one); an HTTP data server or a test can feed the
//! service the same way.

use crate::ViewError;
use std::sync::Arc;
use voltile_core::{AnyVolume, Region};
use voltile_ops::StoreSource;
use voltile_render::{Placement, RenderVolume};
use voltile_store::{Dataset, DatasetInfo, Store};

/// Opens datasets by name.
pub trait DataSource: Send + Sync {
    fn open(&self, dataset: &str) -> Result<Arc<dyn SourceDataset>, ViewError>;
}

/// One opened dataset: its description and region reads.
pub trait SourceDataset: Send + Sync {
    fn info(&self) -> &DatasetInfo;

    /// Reads `region` (voxels of `level`) of time step `t`.
    fn read(&self, level: usize, t: u64, region: &Region) -> Result<AnyVolume, ViewError>;

    /// Reads `region` into `out`: its samples in the dataset's type, native-endian, x fastest
    /// then y then z (`region.voxels()` × the sample size bytes). The default reads a volume
    /// and copies it; the store decodes straight into `out`.
    fn read_into(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        out: &mut [u8],
    ) -> Result<(), ViewError> {
        let v = self.read(level, t, region)?;
        let b = v.as_bytes();
        if b.len() != out.len() {
            return Err(ViewError::Internal(format!(
                "reading {region}: {} bytes came back for a buffer of {}",
                b.len(),
                out.len()
            )));
        }
        out.copy_from_slice(b);
        Ok(())
    }

    /// Reads `region`, taking the voxels it shares with `old` from `prev` (a render volume
    /// holding exactly `old` of the same level and time step) where the source can; the
    /// default reads everything.
    fn read_reusing(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        _old: &Region,
        _prev: &RenderVolume,
    ) -> Result<AnyVolume, ViewError> {
        self.read(level, t, region)
    }

    /// The voxels of one chunk of `level` along each axis (x, y, z): the unit a read decodes.
    /// The default is the dataset's level-0 chunk shape.
    fn chunk_shape(&self, _level: usize) -> [u64; 3] {
        self.info().chunk
    }

    /// Distinguishes re-imports under the same name (render volumes are cached by it).
    fn generation(&self) -> String {
        let i = self.info();
        format!("{}|{}|{}", i.created, i.size_on_disk_bytes, i.source)
    }

    /// Where `region` (voxels of `level`) sits in world space: the outer corner of its first
    /// voxel, as the renderer places a lens.
    fn placement(&self, level: usize, region: &Region) -> Placement {
        let info = self.info();
        let spacing = info.level(level).map_or(info.spacing, |l| l.spacing);
        let s = spacing.to_array();
        Placement {
            origin: std::array::from_fn(|a| region.min[a] as f64 * s[a]),
            spacing,
        }
    }
}

impl DataSource for Store {
    fn open(&self, dataset: &str) -> Result<Arc<dyn SourceDataset>, ViewError> {
        let ds = self
            .dataset(dataset)
            .map_err(|e| ViewError::from_store(&format!("dataset {dataset:?}"), e))?;
        Ok(Arc::new(ds))
    }
}

impl SourceDataset for Dataset {
    fn info(&self) -> &DatasetInfo {
        Dataset::info(self)
    }

    fn read(&self, level: usize, t: u64, region: &Region) -> Result<AnyVolume, ViewError> {
        self.read_region(level, t, region)
            .map_err(|e| read_error(self, region, e))
    }

    fn read_into(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        out: &mut [u8],
    ) -> Result<(), ViewError> {
        self.read_region_bytes(level, t, region, out)
            .map_err(|e| read_error(self, region, e))
    }

    fn read_reusing(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        old: &Region,
        prev: &RenderVolume,
    ) -> Result<AnyVolume, ViewError> {
        StoreSource::new(self.clone(), t)
            .read_reusing(level, region, old, prev)
            .map_err(|e| ViewError::Data(format!("reading {region} of {:?}: {e}", self.name())))
    }

    fn chunk_shape(&self, level: usize) -> [u64; 3] {
        Dataset::chunk_shape(self, level).unwrap_or(Dataset::info(self).chunk)
    }

    fn placement(&self, level: usize, region: &Region) -> Placement {
        StoreSource::new(self.clone(), 0).placement(level, region)
    }
}

/// `ds` with its axes stretched by `factors` (a scene's exaggeration): the same voxels, placed
/// with the spacing (and origin) times the factors. Its generation differs, so its render
/// volumes are cached apart from the unstretched ones. `ds` itself for 1, 1, 1.
pub fn stretched(ds: Arc<dyn SourceDataset>, factors: [f64; 3]) -> Arc<dyn SourceDataset> {
    if factors == [1.0; 3] {
        ds
    } else {
        Arc::new(Stretched { inner: ds, factors })
    }
}

struct Stretched {
    inner: Arc<dyn SourceDataset>,
    factors: [f64; 3],
}

impl SourceDataset for Stretched {
    fn info(&self) -> &DatasetInfo {
        self.inner.info()
    }

    fn read(&self, level: usize, t: u64, region: &Region) -> Result<AnyVolume, ViewError> {
        self.inner.read(level, t, region)
    }

    fn read_into(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        out: &mut [u8],
    ) -> Result<(), ViewError> {
        self.inner.read_into(level, t, region, out)
    }

    fn read_reusing(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        old: &Region,
        prev: &RenderVolume,
    ) -> Result<AnyVolume, ViewError> {
        self.inner.read_reusing(level, t, region, old, prev)
    }

    fn chunk_shape(&self, level: usize) -> [u64; 3] {
        self.inner.chunk_shape(level)
    }

    fn generation(&self) -> String {
        format!("{}|stretched {:?}", self.inner.generation(), self.factors)
    }

    fn placement(&self, level: usize, region: &Region) -> Placement {
        let p = self.inner.placement(level, region);
        let s = p.spacing.to_array();
        Placement {
            origin: std::array::from_fn(|a| p.origin[a] * self.factors[a]),
            spacing: voltile_core::Spacing::from_array(std::array::from_fn(|a| {
                s[a] * self.factors[a]
            })),
        }
    }
}

/// A store error reading `region` of `ds`, naming both.
fn read_error(ds: &Dataset, region: &Region, e: voltile_store::StoreError) -> ViewError {
    ViewError::from_store(&format!("reading {region} of {:?}", ds.name()), e)
}
