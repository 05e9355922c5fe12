//! The import pipeline: one streaming pass from a [`VolumeReader`] to a multiscale OME-Zarr.
//!
//! Level 0 is read in slabs of one write-chunk depth (64 slices by default). Each full slab is
//! cut into chunks that are encoded and written in parallel (rayon), its statistics and histogram
//! are accumulated, and it is downsampled 2×2×2 into the rolling slab buffer of level 1, which
//! flushes (and feeds level 2) whenever it holds a slab of its own, and so on. No level is ever
//! read back from disk and memory stays near 1.2 slabs whatever the volume size.
//!
//! Histograms: 8- and 16-bit integer data are counted by value in a table (exact, rebinned to 256
//! bins over the final `[min, max]` at the end, and the level-0 statistics come from the same
//! table). 32-bit and float data cannot be binned before the final range is known, so their
//! histogram is a second parallel pass over the level-0 chunks after they are written.

use crate::StoreError;
use crate::fsstore::ImportStore;
use crate::meta::{
    DatasetInfo, LevelInfo, LevelLayout, STEPS_FILE, StepSummary, VoltileAttrs, layouts, ome_attrs,
};
use crate::options::{Compression, ImportOptions, Progress};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use voltile_core::{Dims, Histogram, RunningStats, Stats, Voxel, with_voxel_type};
use voltile_formats::VolumeReader;
use zarrs::array::{Array, ArrayBuilder, ArrayBytes, ArrayMetadataOptions, codec, data_type};
use zarrs::group::GroupBuilder;

/// Largest level-0 slab the importer will hold in memory.
const MAX_SLAB_BYTES: u64 = 8 << 30;

type ImportArray = Array<ImportStore>;

/// Voxel types with a count-by-value histogram table (8/16-bit integers); the others have an
/// empty one and their histogram takes a second pass.
pub(crate) trait TableVoxel: Voxel {
    /// Table length (0: no table, histogram takes a second pass).
    const TABLE_LEN: usize;
    /// Value of table index 0.
    const TABLE_OFFSET: i64;
    fn table_index(self) -> usize;
}

/// Voxel types the pyramid is averaged in: each coarser voxel is the mean of (up to) 2×2×2 finer
/// ones.
pub(crate) trait MeanVoxel: Voxel {
    /// Accumulator for 2×2×2 means: exact integers for integer types, f64 for floats.
    type Acc: Copy + Default + std::ops::AddAssign + std::ops::Add<Output = Self::Acc> + Send + Sync;
    fn acc(self) -> Self::Acc;
    /// Mean of `n` samples summing to `sum`, rounded to nearest (half away from zero) for integers.
    fn mean_of(sum: Self::Acc, n: u32) -> Self;
}

macro_rules! int_acc {
    ($t:ty) => {
        type Acc = i64;
        #[inline(always)]
        fn acc(self) -> i64 {
            self as i64
        }
        #[inline(always)]
        fn mean_of(sum: i64, n: u32) -> Self {
            let n = n as i64;
            // Round half away from zero, like f64::round.
            let q = if sum >= 0 {
                (2 * sum + n) / (2 * n)
            } else {
                -((-2 * sum + n) / (2 * n))
            };
            q as $t
        }
    };
}
macro_rules! float_acc {
    ($t:ty) => {
        type Acc = f64;
        #[inline(always)]
        fn acc(self) -> f64 {
            self as f64
        }
        #[inline(always)]
        fn mean_of(sum: f64, n: u32) -> Self {
            (sum / n as f64) as $t
        }
    };
}
macro_rules! table_voxel {
    ($t:ty, $len:expr, $off:expr) => {
        impl TableVoxel for $t {
            const TABLE_LEN: usize = $len;
            const TABLE_OFFSET: i64 = $off;
            #[inline(always)]
            fn table_index(self) -> usize {
                (self as i64 - $off) as usize
            }
        }
        impl MeanVoxel for $t {
            int_acc!($t);
        }
    };
}
table_voxel!(u8, 256, 0);
table_voxel!(i8, 256, -128);
table_voxel!(u16, 65536, 0);
table_voxel!(i16, 65536, -32768);
macro_rules! no_table_voxel {
    ($t:ty, $($acc:tt)*) => {
        impl TableVoxel for $t {
            const TABLE_LEN: usize = 0;
            const TABLE_OFFSET: i64 = 0;
            #[inline(always)]
            fn table_index(self) -> usize {
                0
            }
        }
        impl MeanVoxel for $t {
            $($acc)*
        }
    };
}
no_table_voxel!(u32, int_acc!(u32););
no_table_voxel!(i32, int_acc!(i32););
no_table_voxel!(f32, float_acc!(f32););
no_table_voxel!(f64, float_acc!(f64););

pub(crate) fn zarr_data_type(t: voltile_core::VoxelType) -> zarrs::array::DataType {
    use voltile_core::VoxelType as V;
    match t {
        V::U8 => data_type::uint8(),
        V::I8 => data_type::int8(),
        V::U16 => data_type::uint16(),
        V::I16 => data_type::int16(),
        V::U32 => data_type::uint32(),
        V::I32 => data_type::int32(),
        V::F32 => data_type::float32(),
        V::F64 => data_type::float64(),
    }
}

/// Shape in storage order, with a leading `t` axis for time series.
pub(crate) fn storage_shape(xyz: [u64; 3], t: Option<u64>) -> Vec<u64> {
    let mut v = Vec::with_capacity(4);
    if let Some(t) = t {
        v.push(t);
    }
    v.extend([xyz[2], xyz[1], xyz[0]]);
    v
}

fn create_array(
    storage: &Arc<ImportStore>,
    dir: &Path,
    level: usize,
    layout: &LevelLayout,
    voxel_type: voltile_core::VoxelType,
    time_steps: Option<u64>,
    compression: Compression,
) -> Result<ImportArray, StoreError> {
    let zerr = |e: &dyn std::fmt::Display| StoreError::zarr(dir.join(level.to_string()), e);
    let t1 = time_steps.map(|_| 1);
    let mut b = ArrayBuilder::new(
        storage_shape(layout.dims.to_array(), time_steps),
        storage_shape(layout.write_chunk(), t1),
        zarr_data_type(voxel_type),
        zarrs::array::FillValue::new(vec![0u8; voxel_type.size_bytes()]),
    );
    let codecs: Vec<Arc<dyn zarrs::array::BytesToBytesCodecTraits>> = match compression {
        Compression::Zstd { level } => vec![Arc::new(codec::ZstdCodec::new(level, false))],
        Compression::Gzip { level } => vec![Arc::new(
            codec::GzipCodec::new(level).map_err(|e| zerr(&e))?,
        )],
        Compression::None => vec![],
    };
    b.bytes_to_bytes_codecs(codecs);
    if layout.shard.is_some() {
        b.subchunk_shape(storage_shape(layout.chunk, t1));
    }
    let names: Vec<&str> = if time_steps.is_some() {
        vec!["t", "z", "y", "x"]
    } else {
        vec!["z", "y", "x"]
    };
    b.dimension_names(Some(names));
    let array = b
        .build(storage.clone(), &format!("/{level}"))
        .map_err(|e| zerr(&e))?;
    array
        .store_metadata_opt(&ArrayMetadataOptions::default().with_include_zarrs_metadata(false))
        .map_err(|e| zerr(&e))?;
    Ok(array)
}

/// Rolling slab of one level.
struct LevelState<T> {
    level: usize,
    layout: LevelLayout,
    array: ImportArray,
    /// `depth` slices of this level's dims.
    buf: Vec<T>,
    depth: u64,
    filled: u64,
    /// z of the first slice in `buf`.
    z0: u64,
    /// A finer-level slice waiting for its pair (only with odd slab depths).
    carry: Option<Vec<T>>,
    stats: RunningStats,
}

impl<T: Voxel> LevelState<T> {
    fn slice_len(&self) -> usize {
        self.layout.dims.slice_voxels() as usize
    }
}

/// Shared, read-only context of one import.
struct Ctx<'a> {
    dir: &'a Path,
    /// Current time step when the dataset has a t axis.
    t: Option<u64>,
    /// Count-by-value table of level 0 (8/16-bit types).
    table: &'a mut Vec<u64>,
    level0_stats: &'a mut RunningStats,
    /// The same two for the current time step only.
    step_table: &'a mut Vec<u64>,
    step_stats: &'a mut RunningStats,
}

/// Writes a whole dataset into `dir` (which must be empty or absent) and returns its metadata.
pub(crate) fn write_dataset(
    dir: &Path,
    name: &str,
    reader: &mut dyn VolumeReader,
    opts: &ImportOptions,
    progress: &dyn Progress,
) -> Result<VoltileAttrs, StoreError> {
    opts.validate()?;
    let h = reader.header().clone();
    let invalid = |why: String| StoreError::Invalid {
        name: name.to_string(),
        why,
    };
    if h.dims.is_empty() || h.dims.checked_voxels().is_none() {
        return Err(invalid(format!(
            "{}: volume dims {} are empty",
            h.source, h.dims
        )));
    }
    if h.time_steps == 0 {
        return Err(invalid(format!(
            "{}: the source has no time steps",
            h.source
        )));
    }
    if !h.spacing.is_valid() {
        return Err(invalid(format!(
            "{}: invalid voxel spacing {}",
            h.source, h.spacing
        )));
    }
    let shard_chunks = opts.shards_for(h.dims, h.time_steps, h.voxel_type.size_bytes());
    let slab_bytes = h
        .dims
        .slice_voxels()
        .saturating_mul(opts.chunk.min(h.dims.z) * shard_chunks.unwrap_or(1))
        .saturating_mul(h.voxel_type.size_bytes() as u64);
    if slab_bytes > MAX_SLAB_BYTES {
        return Err(invalid(format!(
            "{}: one slab of {} slices of {} {} needs {:.1} GiB (limit {} GiB): use a smaller chunk or no sharding",
            h.source,
            opts.chunk * shard_chunks.unwrap_or(1),
            h.dims,
            h.voxel_type,
            slab_bytes as f64 / (1u64 << 30) as f64,
            MAX_SLAB_BYTES >> 30
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| StoreError::io(dir, e))?;
    let storage = Arc::new(ImportStore::new(dir).map_err(|e| StoreError::zarr(dir, e))?);
    let lays = layouts(h.dims, opts.chunk, shard_chunks);
    let time_axis = (h.time_steps > 1).then_some(h.time_steps);
    let arrays = lays
        .iter()
        .enumerate()
        .map(|(i, l)| {
            create_array(
                &storage,
                dir,
                i,
                l,
                h.voxel_type,
                time_axis,
                opts.compression,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let what = format!("import {name}");
    let levels = with_voxel_type!(h.voxel_type, T => run_pipeline::<T>(dir, reader, &lays, arrays, h.time_steps, (progress, &what))?);
    progress.finish();
    let (level_stats, histogram, step_summaries) = levels;
    if !step_summaries.is_empty() {
        let path = dir.join(STEPS_FILE);
        let text = serde_json::to_vec(&step_summaries)
            .map_err(|e| StoreError::meta(&path, e.to_string()))?;
        std::fs::write(&path, text).map_err(|e| StoreError::io(&path, e))?;
    }

    let mut spacing = h.spacing;
    let level_infos: Vec<LevelInfo> = lays
        .iter()
        .zip(&level_stats)
        .map(|(l, s)| {
            let li = LevelInfo {
                dims: l.dims,
                spacing,
                stats: *s,
            };
            spacing = spacing.doubled();
            li
        })
        .collect();
    let stats = level_stats[0];
    let created = now_rfc3339();
    let mut info = DatasetInfo {
        name: name.to_string(),
        dims: h.dims,
        spacing: h.spacing,
        voxel_type: h.voxel_type,
        bytes_per_sample: h.voxel_type.size_bytes(),
        time_steps: h.time_steps,
        time_step_seconds: h.time_step_seconds,
        levels: level_infos,
        stats,
        histogram,
        value_range: (stats.min, stats.max),
        chunk: lays[0].chunk,
        compression: opts.compression.to_string(),
        shard_chunks,
        size_on_disk_bytes: 0,
        source: opts.source.clone().unwrap_or_else(|| h.source.clone()),
        created: created.clone(),
        space: h.space.clone(),
    };
    info.size_on_disk_bytes = dir_size(dir)?;
    let attrs = VoltileAttrs {
        format_version: 1,
        uid: unique_id(&created),
        info,
    };
    let mut map = serde_json::Map::new();
    map.insert("ome".into(), ome_attrs(name, &attrs.info));
    map.insert(
        "voltile".into(),
        serde_json::to_value(&attrs).map_err(|e| StoreError::meta(dir, e.to_string()))?,
    );
    let group = GroupBuilder::new()
        .attributes(map)
        .build(storage.clone(), "/")
        .map_err(|e| StoreError::zarr(dir, e))?;
    group
        .store_metadata()
        .map_err(|e| StoreError::zarr(dir, e))?;
    Ok(attrs)
}

/// Per-level statistics, the level-0 histogram, and (for a series) each step's summary.
type PipelineOut = (Vec<Stats>, Histogram, Vec<StepSummary>);

fn run_pipeline<T: TableVoxel + MeanVoxel>(
    dir: &Path,
    reader: &mut dyn VolumeReader,
    lays: &[LevelLayout],
    arrays: Vec<ImportArray>,
    time_steps: u64,
    (progress, what): (&dyn Progress, &str),
) -> Result<PipelineOut, StoreError> {
    // The bar counts the source's bytes once, and once more when the histograms need a second
    // pass over the written chunks (floating-point data: its range is known only at the end).
    let step_bytes = lays[0].dims.voxels() * std::mem::size_of::<T>() as u64;
    let passes = if T::TABLE_LEN > 0 { 1 } else { 2 };
    progress.start(
        step_bytes.saturating_mul(time_steps).saturating_mul(passes),
        what,
    );
    let mut states: Vec<LevelState<T>> = lays
        .iter()
        .zip(arrays)
        .enumerate()
        .map(|(i, (l, a))| {
            let depth = l.write_chunk()[2].min(l.dims.z);
            LevelState {
                level: i,
                layout: *l,
                array: a,
                buf: vec![T::default(); (l.dims.slice_voxels() * depth) as usize],
                depth,
                filled: 0,
                z0: 0,
                carry: None,
                stats: RunningStats::new(),
            }
        })
        .collect();
    let mut table = vec![0u64; T::TABLE_LEN];
    let mut level0_stats = RunningStats::new();
    let mut step_table = vec![0u64; if time_steps > 1 { T::TABLE_LEN } else { 0 }];
    let mut step_stats = RunningStats::new();
    // Each finished step's statistics, and its histogram when a count table gives it now.
    let mut steps: Vec<(Stats, Option<Histogram>)> = Vec::new();
    let has_t = time_steps > 1;
    let nz = lays[0].dims.z;
    // Every level-0 slab in stream order: (time step, first z, slices).
    let depth0 = states[0].depth;
    let slabs: Vec<(u64, u64, u64)> = (0..time_steps)
        .flat_map(|t| {
            (0..nz)
                .step_by(depth0 as usize)
                .map(move |z| (t, z, depth0.min(nz - z)))
        })
        .collect();
    let sl0 = states[0].slice_len();
    // The next slab is read (or decompressed, for gzip/RLE sources) while the current one is
    // encoded: a second level-0 buffer.
    let mut spare: Vec<T> = vec![T::default(); states[0].buf.len()];
    let mut read = |buf: &mut [T], n: u64| -> Result<(), StoreError> {
        let dst = &mut buf[..n as usize * sl0];
        reader.read_slices(bytemuck::cast_slice_mut(dst))?;
        progress.advance(std::mem::size_of_val(dst) as u64);
        Ok(())
    };
    if let Some(&(_, _, n)) = slabs.first() {
        read(&mut states[0].buf, n)?;
    }
    for (i, &(t, z, n)) in slabs.iter().enumerate() {
        if z == 0 {
            if has_t {
                progress.describe(&format!("{what} · step {}/{time_steps}", t + 1));
            }
            for s in states.iter_mut() {
                s.filled = 0;
                s.z0 = 0;
                s.carry = None;
            }
        }
        states[0].filled = n;
        let mut ctx = Ctx {
            dir,
            t: has_t.then_some(t),
            table: &mut table,
            level0_stats: &mut level0_stats,
            step_table: &mut step_table,
            step_stats: &mut step_stats,
        };
        let last = z + n == nz;
        match slabs.get(i + 1) {
            Some(&(_, _, next_n)) => {
                let (r, f) = rayon::join(
                    || read(&mut spare, next_n),
                    || flush(&mut states, &mut ctx, last),
                );
                r?;
                f?;
                std::mem::swap(&mut states[0].buf, &mut spare);
            }
            None => flush(&mut states, &mut ctx, last)?,
        }
        if last && time_steps > 1 {
            // The step is whole: its summary, and a fresh start for the next.
            if T::TABLE_LEN > 0 {
                let (st, h) = table_stats_and_histogram::<T>(&step_table);
                steps.push((st, Some(h)));
                step_table.fill(0);
            } else {
                steps.push((step_stats.finish(), None));
                step_stats = RunningStats::new();
            }
        }
    }
    // Level statistics and the level-0 histogram.
    let mut out: Vec<Stats> = states.iter().map(|s| s.stats.finish()).collect();
    let (hist, step_hists) = if T::TABLE_LEN > 0 {
        let (st, h) = table_stats_and_histogram::<T>(&table);
        out[0] = st;
        (h, steps.iter().filter_map(|s| s.1.clone()).collect())
    } else {
        out[0] = level0_stats.finish();
        let ranges: Vec<Stats> = steps.iter().map(|s| s.0).collect();
        progress.describe(&format!("{what} · histograms"));
        second_pass_histogram::<T>(
            dir,
            &states[0],
            (time_steps, &out[0], &ranges),
            (progress, what),
        )?
    };
    let summaries = steps
        .into_iter()
        .zip(step_hists)
        .enumerate()
        .map(|(t, ((stats, _), histogram))| StepSummary {
            t: t as u64,
            stats,
            histogram,
        })
        .collect();
    Ok((out, hist, summaries))
}

/// Writes the slab of `states[0]`, accumulates its statistics and feeds the next level.
fn flush<T: TableVoxel + MeanVoxel>(
    states: &mut [LevelState<T>],
    ctx: &mut Ctx<'_>,
    last: bool,
) -> Result<(), StoreError> {
    let Some((cur, rest)) = states.split_first_mut() else {
        return Ok(());
    };
    let n = cur.filled as usize;
    let sl = cur.slice_len();
    if n > 0 {
        let slab = &cur.buf[..n * sl];
        let level = cur.level;
        let want_table = level == 0 && T::TABLE_LEN > 0;
        let (w, (st, tab)) = rayon::join(
            || write_slab(ctx.dir, cur, ctx.t),
            || {
                if want_table {
                    (RunningStats::new(), Some(count_table(slab)))
                } else {
                    (par_stats(slab), None)
                }
            },
        );
        w?;
        if level == 0 {
            if let Some(tab) = tab {
                for (a, b) in ctx.table.iter_mut().zip(&tab) {
                    *a += b;
                }
                for (a, b) in ctx.step_table.iter_mut().zip(&tab) {
                    *a += b;
                }
            } else {
                ctx.level0_stats.merge(&st);
                ctx.step_stats.merge(&st);
            }
        } else {
            cur.stats.merge(&st);
        }
    }
    // Feed the next level with pairs of slices (the carry first).
    if !rest.is_empty() {
        let fine = cur.layout.dims;
        let coarse = rest[0].layout.dims;
        let nsl = rest[0].slice_len();
        let mut seq: Vec<&[T]> = Vec::with_capacity(n + 1);
        if let Some(c) = &cur.carry {
            seq.push(c);
        }
        seq.extend(cur.buf[..n * sl].chunks_exact(sl));
        let pairs = seq.len() / 2;
        for p in 0..pairs {
            let next = &mut rest[0];
            let at = next.filled as usize * nsl;
            downsample(
                seq[2 * p],
                Some(seq[2 * p + 1]),
                fine,
                coarse,
                &mut next.buf[at..at + nsl],
            );
            next.filled += 1;
            if next.filled == next.depth {
                flush(rest, ctx, false)?;
            }
        }
        let leftover = (seq.len() % 2 == 1).then(|| seq[seq.len() - 1].to_vec());
        cur.carry = None;
        if let Some(odd) = leftover {
            if last {
                let next = &mut rest[0];
                let at = next.filled as usize * nsl;
                downsample(&odd, None, fine, coarse, &mut next.buf[at..at + nsl]);
                next.filled += 1;
            } else {
                cur.carry = Some(odd);
            }
        }
        if last || rest[0].filled == rest[0].depth {
            flush(rest, ctx, last)?;
        }
    }
    cur.z0 += cur.filled;
    cur.filled = 0;
    Ok(())
}

/// Cuts the filled slab into write chunks and stores them in parallel.
fn write_slab<T: Voxel>(dir: &Path, s: &LevelState<T>, t: Option<u64>) -> Result<(), StoreError> {
    let wc = s.layout.write_chunk();
    let d = s.layout.dims;
    let n = s.filled;
    let iz = s.z0 / wc[2];
    let gy = d.y.div_ceil(wc[1]);
    let gx = d.x.div_ceil(wc[0]);
    let slab: &[T] = &s.buf[..(n * d.slice_voxels()) as usize];
    let tiles: Vec<(u64, u64)> = (0..gy).flat_map(|y| (0..gx).map(move |x| (y, x))).collect();
    let bps = size_of::<T>();
    tiles.into_par_iter().try_for_each(|(iy, ix)| {
        let (cx, cy, cz) = (wc[0] as usize, wc[1] as usize, wc[2] as usize);
        let mut chunk = vec![0u8; cx * cy * cz * bps];
        let x0 = (ix * wc[0]) as usize;
        let y0 = (iy * wc[1]) as usize;
        let w = (wc[0] as usize).min(d.x as usize - x0);
        let hgt = (wc[1] as usize).min(d.y as usize - y0);
        for z in 0..n as usize {
            for y in 0..hgt {
                let src = x0 + d.x as usize * ((y0 + y) + d.y as usize * z);
                let row: &[u8] = bytemuck::cast_slice(&slab[src..src + w]);
                let dst = (y + cy * z) * cx * bps;
                chunk[dst..dst + w * bps].copy_from_slice(row);
            }
        }
        let mut idx = Vec::with_capacity(4);
        if let Some(t) = t {
            idx.push(t);
        }
        idx.extend([iz, iy, ix]);
        s.array
            .store_chunk(&idx, ArrayBytes::new_flen(chunk))
            .map_err(|e| StoreError::zarr(dir.join(s.level.to_string()), e))
    })
}

/// Mean of the existing voxels of each 2×2×2 block (`b` is the second slice, if any).
/// Integer types round to nearest (half away from zero).
pub(crate) fn downsample<T: MeanVoxel>(
    a: &[T],
    b: Option<&[T]>,
    fine: Dims,
    coarse: Dims,
    out: &mut [T],
) {
    let fx = fine.x as usize;
    let fy = fine.y as usize;
    let cx = coarse.x as usize;
    let full = fx / 2;
    out.par_chunks_mut(cx)
        .with_min_len(4)
        .enumerate()
        .for_each_init(
            || vec![T::Acc::default(); cx],
            |acc, (y, orow)| {
                acc.iter_mut().for_each(|v| *v = T::Acc::default());
                let mut rows = 0u32;
                for sl in [Some(a), b].into_iter().flatten() {
                    for yy in [2 * y, 2 * y + 1] {
                        if yy >= fy {
                            continue;
                        }
                        rows += 1;
                        let r = &sl[yy * fx..yy * fx + fx];
                        for (v, p) in acc[..full].iter_mut().zip(r.chunks_exact(2)) {
                            *v += p[0].acc() + p[1].acc();
                        }
                        if fx % 2 == 1 {
                            acc[full] += r[fx - 1].acc();
                        }
                    }
                }
                for (o, v) in orow[..full].iter_mut().zip(&acc[..full]) {
                    *o = T::mean_of(*v, 2 * rows);
                }
                if fx % 2 == 1 {
                    orow[full] = T::mean_of(acc[full], rows);
                }
            },
        );
}

fn par_stats<T: Voxel>(s: &[T]) -> RunningStats {
    s.par_chunks(1 << 18)
        .map(RunningStats::from_slice)
        .reduce(RunningStats::new, |mut a, b| {
            a.merge(&b);
            a
        })
}

fn count_table<T: TableVoxel>(s: &[T]) -> Vec<u64> {
    let len = T::TABLE_LEN;
    s.par_chunks(1 << 18)
        .map(|c| {
            let mut t = vec![0u64; len];
            if len <= 256 {
                // Four interleaved u32 tables: repeated values do not serialise on one counter.
                let mut q = vec![0u32; 4 * len];
                let mut it = c.chunks_exact(4);
                for v in &mut it {
                    q[v[0].table_index()] += 1;
                    q[len + v[1].table_index()] += 1;
                    q[2 * len + v[2].table_index()] += 1;
                    q[3 * len + v[3].table_index()] += 1;
                }
                for &v in it.remainder() {
                    q[v.table_index()] += 1;
                }
                for (i, x) in t.iter_mut().enumerate() {
                    *x = (q[i] + q[len + i] + q[2 * len + i] + q[3 * len + i]) as u64;
                }
            } else {
                for &v in c {
                    t[v.table_index()] += 1;
                }
            }
            t
        })
        .reduce(
            || vec![0u64; len],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        )
}

/// Exact statistics and the 256-bin histogram from a count-by-value table.
fn table_stats_and_histogram<T: TableVoxel>(table: &[u64]) -> (Stats, Histogram) {
    let value = |i: usize| (i as i64 + T::TABLE_OFFSET) as f64;
    let count: u64 = table.iter().sum();
    let lo = table.iter().position(|&c| c > 0).unwrap_or(0);
    let hi = table.iter().rposition(|&c| c > 0).unwrap_or(0);
    let mut mean = 0.0;
    let mut m2 = 0.0;
    if count > 0 {
        let sum: f64 = table
            .iter()
            .enumerate()
            .map(|(i, &c)| c as f64 * value(i))
            .sum();
        mean = sum / count as f64;
        m2 = table
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                let d = value(i) - mean;
                c as f64 * d * d
            })
            .sum();
    }
    let (min, max) = if count > 0 {
        (value(lo), value(hi))
    } else {
        (0.0, 0.0)
    };
    let stats = Stats {
        count,
        non_finite: 0,
        min,
        max,
        mean,
        std: if count > 0 {
            (m2 / count as f64).sqrt()
        } else {
            0.0
        },
    };
    let mut h = Histogram::new(256, min, max);
    if count > 0 {
        for (i, &c) in table.iter().enumerate().take(hi + 1).skip(lo) {
            if c > 0
                && let Some(b) = h.bin_of(value(i))
            {
                h.counts[b] += c;
            }
        }
    }
    (stats, h)
}

/// Histogram of level 0 over the final range, and (for a series) each step's over the range of
/// its `steps` statistics: decodes every written chunk once more, step by step.
fn second_pass_histogram<T: Voxel>(
    dir: &Path,
    s: &LevelState<T>,
    (time_steps, stats, steps): (u64, &Stats, &[Stats]),
    (progress, what): (&dyn Progress, &str),
) -> Result<(Histogram, Vec<Histogram>), StoreError> {
    let wc = s.layout.write_chunk();
    let d = s.layout.dims.to_array();
    let grid = [0, 1, 2].map(|i| d[i].div_ceil(wc[i]));
    let has_t = time_steps > 1;
    let mut chunks = Vec::new();
    for z in 0..grid[2] {
        for y in 0..grid[1] {
            for x in 0..grid[0] {
                chunks.push([x, y, z]);
            }
        }
    }
    let empty = |lo: f64, hi: f64| {
        let mut h = Histogram::new(256, lo, hi);
        h.non_finite = 0;
        h
    };
    let mut all = empty(stats.min, stats.max);
    let mut per_step = Vec::with_capacity(steps.len());
    for t in 0..time_steps {
        if has_t {
            progress.describe(&format!(
                "{what} · histogram of step {}/{time_steps}",
                t + 1
            ));
        }
        let range = steps.get(t as usize).map(|st| (st.min, st.max));
        let one = || {
            (
                empty(stats.min, stats.max),
                range.map(|(lo, hi)| empty(lo, hi)),
            )
        };
        let (a, step) = chunks
            .par_iter()
            .map(|c| -> Result<(Histogram, Option<Histogram>), StoreError> {
                let mut idx = Vec::with_capacity(4);
                if has_t {
                    idx.push(t);
                }
                idx.extend([c[2], c[1], c[0]]);
                let (mut h, mut hs) = one();
                let bytes: ArrayBytes<'static> = s
                    .array
                    .retrieve_chunk(&idx)
                    .map_err(|e| StoreError::zarr(dir.join("0"), e))?;
                let raw = bytes
                    .into_fixed()
                    .map_err(|e| StoreError::zarr(dir.join("0"), e))?;
                let data: Vec<T> = bytemuck::pod_collect_to_vec(&raw);
                let valid = [0, 1, 2].map(|i| (d[i] - c[i] * wc[i]).min(wc[i]) as usize);
                progress.advance((valid.iter().product::<usize>() * size_of::<T>()) as u64);
                let (cx, cy) = (wc[0] as usize, wc[1] as usize);
                for z in 0..valid[2] {
                    for y in 0..valid[1] {
                        let r = (y + cy * z) * cx;
                        h.add_slice(&data[r..r + valid[0]]);
                        if let Some(hs) = hs.as_mut() {
                            hs.add_slice(&data[r..r + valid[0]]);
                        }
                    }
                }
                Ok((h, hs))
            })
            .try_reduce(one, |(mut a, sa), (b, sb)| {
                a.merge(&b);
                let s = match (sa, sb) {
                    (Some(mut x), Some(y)) => {
                        x.merge(&y);
                        Some(x)
                    }
                    (x, _) => x,
                };
                Ok((a, s))
            })?;
        all.merge(&a);
        per_step.extend(step);
    }
    Ok((all, per_step))
}

fn now_rfc3339() -> String {
    time::OffsetDateTime::now_utc()
        .format(&time::format_description::well_known::Rfc3339)
        .unwrap_or_else(|_| "1970-01-01T00:00:00Z".to_string())
}

fn unique_id(created: &str) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!(
        "{created}/{}/{}/{nanos}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Total bytes of the files under `dir`.
pub(crate) fn dir_size(dir: &Path) -> Result<u64, StoreError> {
    Ok(files_under(dir)?.iter().map(|(_, size)| size).sum())
}

/// Every file under `dir`: its path relative to `dir` and its size.
pub(crate) fn files_under(dir: &Path) -> Result<Vec<(PathBuf, u64)>, StoreError> {
    let mut out = Vec::new();
    let mut stack: Vec<PathBuf> = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).map_err(|e| StoreError::io(&d, e))? {
            let e = e.map_err(|e| StoreError::io(&d, e))?;
            let md = e.metadata().map_err(|err| StoreError::io(e.path(), err))?;
            if md.is_dir() {
                stack.push(e.path());
            } else if let Ok(rel) = e.path().strip_prefix(dir) {
                out.push((rel.to_path_buf(), md.len()));
            }
        }
    }
    Ok(out)
}
