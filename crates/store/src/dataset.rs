//! Reading a stored dataset: [`Dataset`] hands out regions of any level and time step, decoded
//! through the store's shared chunk cache, and streams regions as a [`VolumeReader`] (the source
//! of exports and derived datasets).
//!
//! A region read works one chunk-row of z at a time: the chunks of the row are fetched (cache
//! hit, or read + decoded) in parallel, then the output rows are copied straight out of the
//! decoded chunks in parallel. Only chunks that intersect the region are touched.

use crate::StoreError;
use crate::cache::{CacheStats, ChunkCache, ChunkData, ChunkKey};
use crate::meta::{DatasetInfo, LevelLayout};
use rayon::prelude::*;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use voltile_core::{AnyVolume, Region, Voxel, with_voxel_type};
use voltile_formats::{FormatError, VolumeHeader, VolumeReader};
use zarrs::array::{
    Array, ArrayBytes, ArrayShardedExt, ArrayShardedReadableExt, ArrayShardedReadableExtCache,
};
use zarrs::storage::{ReadableStorageTraits, StoreKey};

/// Where a dataset's keys are read from: a directory, or a remote store ([`crate::remote`]).
pub(crate) type ReadStorage = Arc<dyn ReadableStorageTraits>;

/// Decoded bytes fetched at once by one region read (bounds its extra memory).
const READ_BATCH_BYTES: usize = 256 << 20;
/// Outputs at least this large are copied by the thread pool.
const PARALLEL_COPY_BYTES: usize = 4 << 20;
/// Chunk requests a read of a remote store keeps in flight. Each waits mostly for the network
/// — an object store takes tens of milliseconds to a first byte — so a fetch per core would
/// leave the link idle: the misses of a read are fetched (and decoded) by a pool of this many
/// threads instead, most of them asleep on a socket.
const REMOTE_FETCHES_IN_FLIGHT: usize = 16;

/// Where the misses of a region read are fetched: the global pool for a directory, the wide
/// fetch pool ([`REMOTE_FETCHES_IN_FLIGHT`]) for a remote store (or the global pool should
/// its threads not start).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Fetch {
    Local,
    Remote,
}

fn remote_pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(REMOTE_FETCHES_IN_FLIGHT)
            .thread_name(|i| format!("voltile-fetch-{i}"))
            .build()
            .map_err(
                |e| tracing::warn!(error = %e, "no remote fetch pool; fetching on the global pool"),
            )
            .ok()
    })
    .as_ref()
}

/// Runs `f` on the remote fetch pool (on this thread should its threads not start), so that
/// its parallel iterators keep [`REMOTE_FETCHES_IN_FLIGHT`] blocking requests in flight.
pub(crate) fn on_remote_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    match remote_pool() {
        Some(pool) => pool.install(f),
        None => f(),
    }
}

struct LevelReader {
    layout: LevelLayout,
    array: Array<dyn ReadableStorageTraits>,
    shard_cache: Option<ArrayShardedReadableExtCache>,
}

struct Inner {
    info: DatasetInfo,
    /// The dataset's directory, or its URL for a remote one (in messages and cache keys).
    path: PathBuf,
    storage: ReadStorage,
    key: Arc<str>,
    levels: Vec<LevelReader>,
    cache: Arc<ChunkCache>,
    fetch: Fetch,
}

/// A handle on one stored dataset. Cheap to clone; shares the store's chunk cache.
#[derive(Clone)]
pub struct Dataset {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Dataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dataset")
            .field("name", &self.inner.info.name)
            .field("path", &self.inner.path)
            .finish()
    }
}

impl Dataset {
    /// Opens the levels of a dataset whose keys `storage` reads; `path` names it in messages.
    pub(crate) fn open(
        storage: ReadStorage,
        fetch: Fetch,
        path: &Path,
        info: DatasetInfo,
        uid: &str,
        cache: Arc<ChunkCache>,
    ) -> Result<Dataset, StoreError> {
        let mut levels = Vec::with_capacity(info.levels.len());
        for (i, li) in info.levels.iter().enumerate() {
            let apath = path.join(i.to_string());
            let array = Array::open(storage.clone(), &format!("/{i}"))
                .map_err(|e| StoreError::zarr(&apath, e))?;
            let sharded = ArrayShardedReadableExtCache::new(&array);
            let is_sharded = sharded.array_is_sharded();
            // The inner chunk shape and (if sharded) shard shape come from the array itself.
            let nd = array.dimensionality();
            let shape = array.shape().to_vec();
            let expect = crate::import::storage_shape(
                li.dims.to_array(),
                info.has_time().then_some(info.time_steps),
            );
            if shape != expect || !(nd == 3 || nd == 4) {
                return Err(StoreError::meta(
                    &apath,
                    format!("array shape {shape:?} does not match the dataset metadata {expect:?}"),
                ));
            }
            let zero = vec![0u64; nd];
            let write_shape: Vec<u64> = array
                .chunk_shape(&zero)
                .map_err(|e| StoreError::zarr(&apath, e))?
                .iter()
                .map(|v| v.get())
                .collect();
            let w = [
                write_shape[nd - 1],
                write_shape[nd - 2],
                write_shape[nd - 3],
            ];
            let chunk = if is_sharded {
                let inner = array.subchunk_shape().ok_or_else(|| {
                    StoreError::meta(&apath, "sharded array without an inner chunk shape")
                })?;
                let v: Vec<u64> = inner.iter().map(|v| v.get()).collect();
                [v[nd - 1], v[nd - 2], v[nd - 3]]
            } else {
                w
            };
            levels.push(LevelReader {
                layout: LevelLayout {
                    dims: li.dims,
                    chunk,
                    shard: is_sharded.then_some(w),
                },
                array,
                shard_cache: is_sharded.then_some(sharded),
            });
        }
        let key: Arc<str> = Arc::from(format!("{}#{uid}", path.display()));
        Ok(Dataset {
            inner: Arc::new(Inner {
                info,
                path: path.to_path_buf(),
                storage,
                key,
                levels,
                cache,
                fetch,
            }),
        })
    }

    pub fn info(&self) -> &DatasetInfo {
        &self.inner.info
    }

    /// The per-step statistics and histograms the import stored for a series (`None` for a
    /// single volume, a foreign dataset, or one imported before they were stored).
    pub fn step_summaries(&self) -> Result<Option<Vec<crate::StepSummary>>, StoreError> {
        let path = self.inner.path.join(crate::meta::STEPS_FILE);
        let key = StoreKey::new(crate::meta::STEPS_FILE).map_err(|e| StoreError::zarr(&path, e))?;
        let Some(text) = self
            .inner
            .storage
            .get(&key)
            .map_err(|e| StoreError::zarr(&path, e))?
        else {
            return Ok(None);
        };
        serde_json::from_slice(&text)
            .map(Some)
            .map_err(|e| StoreError::meta(&path, e.to_string()))
    }

    pub fn name(&self) -> &str {
        &self.inner.info.name
    }

    /// The dataset's directory (`<root>/<name>.ome.zarr`), or its URL when the store is remote.
    pub fn path(&self) -> &Path {
        &self.inner.path
    }

    /// Counters of the (store-wide) chunk cache.
    pub fn cache_stats(&self) -> CacheStats {
        self.inner.cache.stats()
    }

    /// Inner chunk shape (x, y, z) of a level.
    pub fn chunk_shape(&self, level: usize) -> Option<[u64; 3]> {
        self.inner.levels.get(level).map(|l| l.layout.chunk)
    }

    /// Reads a region of one level and time step.
    pub fn read_region(
        &self,
        level: usize,
        t: u64,
        region: &Region,
    ) -> Result<AnyVolume, StoreError> {
        let ty = self.inner.info.voxel_type;
        with_voxel_type!(ty, T => {
            let mut v = vec![T::default(); region.voxels() as usize];
            self.read_region_into::<T>(level, t, region, &mut v)?;
            let vol = voltile_core::Volume::from_vec(region.dims(), v)
                .map_err(|e| self.region_err(region, e.to_string()))?;
            Ok(AnyVolume::from(vol))
        })
    }

    /// Reads a region into `out` (z,y,x order, `region.voxels()` samples of the dataset's type).
    pub fn read_region_into<T: Voxel>(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        out: &mut [T],
    ) -> Result<(), StoreError> {
        if T::TYPE != self.inner.info.voxel_type {
            return Err(self.region_err(
                region,
                format!(
                    "asked for {} samples but the dataset holds {}",
                    T::TYPE,
                    self.inner.info.voxel_type
                ),
            ));
        }
        self.read_region_bytes(level, t, region, bytemuck::cast_slice_mut(out))
    }

    fn region_err(&self, region: &Region, why: String) -> StoreError {
        StoreError::Region {
            name: self.inner.info.name.clone(),
            region: region.to_string(),
            why,
        }
    }

    /// Reads a region as native-endian bytes.
    pub fn read_region_bytes(
        &self,
        level: usize,
        t: u64,
        region: &Region,
        out: &mut [u8],
    ) -> Result<(), StoreError> {
        let info = &self.inner.info;
        let Some(lr) = self.inner.levels.get(level) else {
            return Err(self.region_err(
                region,
                format!(
                    "level {level} does not exist (the dataset has {} levels)",
                    info.levels.len()
                ),
            ));
        };
        if t >= info.time_steps {
            return Err(self.region_err(
                region,
                format!(
                    "time step {t} does not exist (the dataset has {})",
                    info.time_steps
                ),
            ));
        }
        let dims = lr.layout.dims;
        region
            .check_within(dims)
            .map_err(|e| self.region_err(region, format!("at level {level}: {e}")))?;
        let bps = info.bytes_per_sample;
        let rd = region.dims();
        let need = rd.voxels() as usize * bps;
        if out.len() != need {
            return Err(self.region_err(
                region,
                format!(
                    "output buffer has {} bytes, the region needs {need}",
                    out.len()
                ),
            ));
        }
        let ch = lr.layout.chunk;
        let c0 = [0, 1, 2].map(|i| region.min[i] / ch[i]);
        let c1 = [0, 1, 2].map(|i| (region.max[i] - 1) / ch[i]);
        let ncx = (c1[0] - c0[0] + 1) as usize;
        let row_bytes = rd.x as usize * bps;
        let slice_bytes = row_bytes * rd.y as usize;
        let (chx, chy) = (ch[0] as usize, ch[1] as usize);
        let chunk_slice = chx * chy;
        // Chunk rows (in z) are handled in batches of at most READ_BATCH_BYTES (and at most the
        // cache budget) of decoded chunks, but at least one row: one parallel fetch, then one
        // parallel copy per batch.
        let chunk_bytes = (chx * chy * ch[2] as usize * bps).max(1);
        let row_chunks = ncx * (c1[1] - c0[1] + 1) as usize;
        let batch_bytes = READ_BATCH_BYTES.min(self.inner.cache.budget() as usize);
        let rows_per_batch = (batch_bytes / (chunk_bytes * row_chunks)).max(1) as u64;
        let (rx0, ry0) = (region.min[0], region.min[1]);
        let mut cz_a = c0[2];
        while cz_a <= c1[2] {
            let cz_b = (cz_a + rows_per_batch - 1).min(c1[2]);
            let tiles: Vec<[u64; 3]> = (cz_a..=cz_b)
                .flat_map(|cz| {
                    (c0[1]..=c1[1]).flat_map(move |cy| (c0[0]..=c1[0]).map(move |cx| [cz, cy, cx]))
                })
                .collect();
            let chunks = self.fetch_chunks(level, lr, t, &tiles)?;
            let z_lo = region.min[2].max(cz_a * ch[2]);
            let z_hi = region.max[2].min((cz_b + 1) * ch[2]);
            let o0 = (z_lo - region.min[2]) as usize * slice_bytes;
            let o1 = (z_hi - region.min[2]) as usize * slice_bytes;
            // One task per output z-slice; inside, whole chunk segments, row by row.
            let copy_slice = |(i, oslice): (usize, &mut [u8])| {
                let z = z_lo + i as u64;
                let cz = z / ch[2];
                let lz = (z - cz * ch[2]) as usize;
                let zrow = &chunks[(cz - cz_a) as usize * row_chunks..][..row_chunks];
                for (ty, cy) in (c0[1]..=c1[1]).enumerate() {
                    let y_lo = ry0.max(cy * ch[1]);
                    let y_hi = region.max[1].min((cy + 1) * ch[1]);
                    for (k, chunk) in zrow[ty * ncx..][..ncx].iter().enumerate() {
                        let cx = c0[0] + k as u64;
                        let x_lo = rx0.max(cx * ch[0]);
                        let x_hi = region.max[0].min((cx + 1) * ch[0]);
                        let w = (x_hi - x_lo) as usize * bps;
                        let mut d = (y_lo - ry0) as usize * row_bytes + (x_lo - rx0) as usize * bps;
                        match chunk.as_ref() {
                            Some(data) => {
                                let mut s = (lz * chunk_slice
                                    + (y_lo - cy * ch[1]) as usize * chx
                                    + (x_lo - cx * ch[0]) as usize)
                                    * bps;
                                for _ in y_lo..y_hi {
                                    oslice[d..d + w].copy_from_slice(&data[s..s + w]);
                                    d += row_bytes;
                                    s += chx * bps;
                                }
                            }
                            None => {
                                for _ in y_lo..y_hi {
                                    oslice[d..d + w].fill(0);
                                    d += row_bytes;
                                }
                            }
                        }
                    }
                }
            };
            // Small outputs are copied on the calling thread: waking the pool costs more.
            if o1 - o0 >= PARALLEL_COPY_BYTES {
                out[o0..o1]
                    .par_chunks_mut(slice_bytes)
                    .enumerate()
                    .for_each(copy_slice);
            } else {
                out[o0..o1]
                    .chunks_mut(slice_bytes)
                    .enumerate()
                    .for_each(copy_slice);
            }
            cz_a = cz_b + 1;
        }
        Ok(())
    }

    /// The decoded chunks at `tiles`, in order: cache hits first (probed on this thread), then
    /// the misses read and decoded in parallel and added to the cache.
    fn fetch_chunks(
        &self,
        level: usize,
        lr: &LevelReader,
        t: u64,
        tiles: &[[u64; 3]],
    ) -> Result<Vec<ChunkData>, StoreError> {
        let key = |c: [u64; 3]| ChunkKey {
            dataset: self.inner.key.clone(),
            level: level as u32,
            t,
            chunk: c,
        };
        let mut got: Vec<Option<ChunkData>> = tiles
            .iter()
            .map(|c| self.inner.cache.get(&key(*c)))
            .collect();
        let missing: Vec<usize> = (0..tiles.len()).filter(|&i| got[i].is_none()).collect();
        let decode = |&i: &usize| -> Result<(usize, ChunkData), StoreError> {
            let d = self.decode_chunk(level, lr, t, tiles[i])?;
            self.inner.cache.insert(key(tiles[i]), d.clone());
            Ok((i, d))
        };
        let pool = match self.inner.fetch {
            Fetch::Remote => remote_pool(),
            Fetch::Local => None,
        };
        let decoded: Vec<(usize, ChunkData)> = if missing.len() > 1 {
            let all = || missing.par_iter().map(decode).collect::<Result<_, _>>();
            match pool {
                Some(p) => p.install(all)?,
                None => all()?,
            }
        } else {
            missing.iter().map(decode).collect::<Result<_, _>>()?
        };
        for (i, d) in decoded {
            got[i] = Some(d);
        }
        Ok(got.into_iter().flatten().collect())
    }

    /// Reads and decodes one chunk (no cache lookup).
    fn decode_chunk(
        &self,
        level: usize,
        lr: &LevelReader,
        t: u64,
        c: [u64; 3],
    ) -> Result<ChunkData, StoreError> {
        let apath = || self.inner.path.join(level.to_string());
        let mut idx = Vec::with_capacity(4);
        if self.inner.info.has_time() {
            idx.push(t);
        }
        idx.extend(c);
        let bytes: Option<ArrayBytes<'static>> = match &lr.shard_cache {
            Some(sc) => Some(
                lr.array
                    .retrieve_subchunk_opt(sc, &idx, &zarrs::array::CodecOptions::default())
                    .map_err(|e| StoreError::zarr(apath(), e))?,
            ),
            None => lr
                .array
                .retrieve_chunk_if_exists(&idx)
                .map_err(|e| StoreError::zarr(apath(), e))?,
        };
        let data = match bytes {
            Some(b) => {
                let v = b
                    .into_fixed()
                    .map_err(|e| StoreError::zarr(apath(), e))?
                    .into_owned();
                let expect = (lr.layout.chunk.iter().product::<u64>()) as usize
                    * self.inner.info.bytes_per_sample;
                if v.len() != expect {
                    return Err(StoreError::zarr(
                        apath(),
                        format!(
                            "chunk {c:?} decoded to {} bytes, expected {expect}",
                            v.len()
                        ),
                    ));
                }
                Some(v)
            }
            None => None,
        };
        Ok(Arc::new(data))
    }

    /// Streams the z-slices of a region over a range of time steps (for export and for derived
    /// datasets: pass the reader to [`crate::Store::import`]).
    pub fn region_reader(
        &self,
        level: usize,
        times: Range<u64>,
        region: Region,
    ) -> Result<Box<dyn VolumeReader>, StoreError> {
        let info = &self.inner.info;
        let Some(li) = info.levels.get(level) else {
            return Err(self.region_err(
                &region,
                format!(
                    "level {level} does not exist (the dataset has {} levels)",
                    info.levels.len()
                ),
            ));
        };
        region
            .check_within(li.dims)
            .map_err(|e| self.region_err(&region, format!("at level {level}: {e}")))?;
        if times.is_empty() || times.end > info.time_steps {
            return Err(self.region_err(
                &region,
                format!("time steps {times:?} are not within 0..{}", info.time_steps),
            ));
        }
        let header = VolumeHeader {
            dims: region.dims(),
            voxel_type: info.voxel_type,
            spacing: li.spacing,
            time_steps: times.end - times.start,
            time_step_seconds: info.time_step_seconds,
            source: format!(
                "voltile dataset {} level {level} region {region} t {}..{}",
                info.name, times.start, times.end
            ),
            space: info.space_at(level, region.min.map(|v| v as f64)),
        };
        Ok(Box::new(RegionReader {
            ds: self.clone(),
            level,
            region,
            header,
            t: times.start,
            end: times.end,
            z: 0,
        }))
    }
}

struct RegionReader {
    ds: Dataset,
    level: usize,
    region: Region,
    header: VolumeHeader,
    t: u64,
    end: u64,
    z: u64,
}

impl VolumeReader for RegionReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        self.header.whole_slices(out.len())?;
        let sb = self.header.slice_bytes();
        let dz = self.region.dims().z;
        let mut off = 0;
        while off < out.len() {
            if self.t >= self.end {
                return Err(FormatError::Usage(format!(
                    "{}: read past the last slice",
                    self.header.source
                )));
            }
            let want = ((out.len() - off) / sb) as u64;
            let k = want.min(dz - self.z);
            let mut r = self.region;
            r.min[2] = self.region.min[2] + self.z;
            r.max[2] = r.min[2] + k;
            let n = k as usize * sb;
            self.ds
                .read_region_bytes(self.level, self.t, &r, &mut out[off..off + n])
                .map_err(|e| FormatError::Usage(e.to_string()))?;
            off += n;
            self.z += k;
            if self.z == dz {
                self.z = 0;
                self.t += 1;
            }
        }
        Ok(())
    }
}
