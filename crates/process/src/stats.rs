//! Statistics of a volume or region: count, min, max, mean, standard deviation, NaN/Inf count and
//! the 1st, 5th, 50th, 95th and 99th percentiles.
//!
//! - 8- and 16-bit data: **one pass** into per-thread count tables (one bin per representable
//!   value); everything, percentiles included, follows exactly from the table with integer sums.
//! - 32-bit integer and float data: one pass of [`RunningStats`] (two-pass mean / variance per
//!   block, Chan's pairwise merge: stable for billions of samples and for large offsets), then the
//!   percentiles by histogram refinement: a 65 536-bin histogram locates the bin of each wanted
//!   rank, and one more pass collects just those bins and selects exactly (bins still too full are
//!   refined again; a bin whose samples are all equal is answered directly). Memory stays bounded.
//!
//! [`StatsStream`] runs the same passes over data given in pieces (the z-slabs of a dataset larger
//! than memory): [`statistics`] is a stream fed the whole slice in each pass it asks for.
//!
//! Percentiles interpolate linearly between order statistics, as numpy's default does:
//! `p` → position `p/100 · (n − 1)` in the sorted finite samples.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use voltile_core::{RunningStats, Stats, Voxel, VoxelType};

/// The percentiles reported, in percent.
pub const PERCENTILES: [f64; 5] = [1.0, 5.0, 50.0, 95.0, 99.0];

/// Percentiles of the finite samples (linear interpolation between order statistics).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    pub p1: f64,
    pub p5: f64,
    pub p50: f64,
    pub p95: f64,
    pub p99: f64,
}

impl Percentiles {
    fn from_array(a: [f64; 5]) -> Self {
        Percentiles {
            p1: a[0],
            p5: a[1],
            p50: a[2],
            p95: a[3],
            p99: a[4],
        }
    }
    pub fn to_array(&self) -> [f64; 5] {
        [self.p1, self.p5, self.p50, self.p95, self.p99]
    }
}

/// Summary statistics plus percentiles (`None` when there is no finite sample).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VolumeStats {
    pub stats: Stats,
    pub percentiles: Option<Percentiles>,
}

const BLOCK: usize = 1 << 16;

/// Count, min, max, mean, std and non-finite count in one parallel pass.
pub fn summary<T: Voxel>(data: &[T]) -> Stats {
    if let Some(t) = small_int_table(data) {
        return t.stats();
    }
    running(data).finish()
}

fn running<T: Voxel>(data: &[T]) -> RunningStats {
    let merge = |mut a: RunningStats, b: RunningStats| {
        a.merge(&b);
        a
    };
    if T::TYPE == VoxelType::F32 {
        let f: &[f32] = bytemuck::cast_slice(data);
        let avx2 = crate::simd::avx2();
        return f
            .par_chunks(BLOCK)
            .map(|b| {
                let r = match avx2 {
                    Some(token) => simd::f32_block_sums_avx2(token, b),
                    None => f32_block_sums(b),
                };
                r.unwrap_or_else(|| block_stats(b))
            })
            .reduce(RunningStats::new, merge);
    }
    data.par_chunks(BLOCK)
        .map(shifted_block_stats)
        .reduce(RunningStats::new, merge)
}

/// The AVX2 build of [`f32_block_sums`], chosen at run time (see [`crate::simd`]).
mod simd {
    use super::{RunningStats, f32_block_sums};
    use crate::simd::Avx2;

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn avx2(s: &[f32]) -> Option<RunningStats> {
        f32_block_sums(s)
    }

    /// [`f32_block_sums`] compiled for AVX2 (the token proves the CPU runs it).
    #[inline]
    pub(super) fn f32_block_sums_avx2(token: Avx2, s: &[f32]) -> Option<RunningStats> {
        let _ = token;
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx2` token exists only when the cached run-time detection found AVX2
        // (`voltile_core::cpu::avx2`), so the CPU executes the AVX2 instructions this build of
        // the same safe code contains. Unsafe only because calling a `#[target_feature]`
        // function from code without the feature needs it; it is used because the AVX2 build
        // was measured faster (see bench/process/RESULTS.md).
        #[allow(unsafe_code)]
        unsafe {
            avx2(s)
        }
        #[cfg(not(target_arch = "x86_64"))]
        f32_block_sums(s)
    }
}

/// One f32 block's summary in a single pass: minimum and maximum compared as f32 (exact, and
/// eight f32 lanes per AVX2 instruction), shifted sums `Σ(v − K)` and `Σ(v − K)²` in f64 with
/// `K` the block's first sample, in eight lanes written so that each lane array vectorises on
/// its own (the generic [`shifted_block_stats`] let LLVM pair `Σd` with `Σd²` per sample in
/// scalar arithmetic). The same operations in the same order in both builds, so SSE2 and AVX2
/// give identical bits. `None` (the caller redoes the block in two passes) when the sums are
/// not finite (NaN / Inf) or more than three significant digits cancel, as in
/// [`shifted_block_stats`].
#[inline(always)]
fn f32_block_sums(s: &[f32]) -> Option<RunningStats> {
    const L: usize = 8;
    let &first = s.first()?;
    let k = first as f64;
    let mut s1 = [0f64; L];
    let mut s2 = [0f64; L];
    let mut lo = [f32::INFINITY; L];
    let mut hi = [f32::NEG_INFINITY; L];
    let (chunks, rest) = s.as_chunks::<L>();
    // Two loops: in one loop LLVM's SLP vectoriser pairs `Σd` with `Σd²` per lane in scalar
    // arithmetic; the second reads the block again from L2.
    for c in chunks {
        for l in 0..L {
            lo[l] = if c[l] < lo[l] { c[l] } else { lo[l] };
            hi[l] = if c[l] > hi[l] { c[l] } else { hi[l] };
            s1[l] += c[l] as f64 - k;
        }
    }
    for c in chunks {
        for l in 0..L {
            let d = c[l] as f64 - k;
            s2[l] += d * d;
        }
    }
    for &v in rest {
        let d = v as f64 - k;
        s1[0] += d;
        s2[0] += d * d;
        lo[0] = if v < lo[0] { v } else { lo[0] };
        hi[0] = if v > hi[0] { v } else { hi[0] };
    }
    let (t1, t2): (f64, f64) = (s1.iter().sum(), s2.iter().sum());
    let n = s.len() as f64;
    let m2 = t2 - t1 * t1 / n;
    if !(t1.is_finite() && t2.is_finite()) || (t2 > 0.0 && m2 <= t2 * 1e-3) {
        return None;
    }
    // The lanes' extremes folded with the same select as the loop (a `min` fold here made LLVM
    // reverse the lanes inside the loop).
    let (mut min, mut max) = (lo[0], hi[0]);
    for l in 1..L {
        min = if lo[l] < min { lo[l] } else { min };
        max = if hi[l] > max { hi[l] } else { max };
    }
    Some(RunningStats::from_parts(
        s.len() as u64,
        0,
        min as f64,
        max as f64,
        k + t1 / n,
        m2,
    ))
}

/// One block's summary in a single pass of shifted sums, `Σ(v − K)` and `Σ(v − K)²` with `K`
/// the block's first sample (eight lanes, no branches). The shift keeps cancellation small
/// unless the first sample lies very far from the block's mean relative to its spread; when
/// more than three significant digits cancel (or a NaN / Inf shows up) the block is redone
/// by the two-pass [`block_stats`].
fn shifted_block_stats<T: Voxel>(s: &[T]) -> RunningStats {
    const L: usize = 8;
    let Some(first) = s.first() else {
        return RunningStats::new();
    };
    let k = first.to_f64();
    let mut s1 = [0f64; L];
    let mut s2 = [0f64; L];
    let mut lo = [f64::INFINITY; L];
    let mut hi = [f64::NEG_INFINITY; L];
    let mut chunks = s.chunks_exact(L);
    for c in &mut chunks {
        for l in 0..L {
            let f = c[l].to_f64();
            let d = f - k;
            s1[l] += d;
            s2[l] += d * d;
            lo[l] = if f < lo[l] { f } else { lo[l] };
            hi[l] = if f > hi[l] { f } else { hi[l] };
        }
    }
    for &v in chunks.remainder() {
        let f = v.to_f64();
        let d = f - k;
        s1[0] += d;
        s2[0] += d * d;
        lo[0] = if f < lo[0] { f } else { lo[0] };
        hi[0] = if f > hi[0] { f } else { hi[0] };
    }
    let (t1, t2): (f64, f64) = (s1.iter().sum(), s2.iter().sum());
    let n = s.len() as f64;
    let m2 = t2 - t1 * t1 / n;
    if !(t1.is_finite() && t2.is_finite()) || (t2 > 0.0 && m2 <= t2 * 1e-3) {
        return block_stats(s);
    }
    let min = lo.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    let max = hi.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
    RunningStats::from_parts(s.len() as u64, 0, min, max, k + t1 / n, m2)
}

/// One block's summary with the same two-pass arithmetic as [`RunningStats::from_slice`]
/// (mean, then squared deviations with the compensation term) but in eight independent lanes
/// without per-sample branches, so it vectorises. A block holding NaN / Inf (its sum is then not
/// finite) goes through `from_slice`, which counts and skips them.
fn block_stats<T: Voxel>(s: &[T]) -> RunningStats {
    const L: usize = 8;
    if s.is_empty() {
        return RunningStats::new();
    }
    let mut sum = [0f64; L];
    let mut lo = [f64::INFINITY; L];
    let mut hi = [f64::NEG_INFINITY; L];
    let mut quads = s.chunks_exact(L);
    for q in &mut quads {
        for l in 0..L {
            let f = q[l].to_f64();
            sum[l] += f;
            lo[l] = if f < lo[l] { f } else { lo[l] };
            hi[l] = if f > hi[l] { f } else { hi[l] };
        }
    }
    for &v in quads.remainder() {
        let f = v.to_f64();
        sum[0] += f;
        lo[0] = if f < lo[0] { f } else { lo[0] };
        hi[0] = if f > hi[0] { f } else { hi[0] };
    }
    let total: f64 = sum.iter().sum();
    if !total.is_finite() {
        return RunningStats::from_slice(s);
    }
    let n = s.len() as f64;
    let mean = total / n;
    let mut m2 = [0f64; L];
    let mut comp = [0f64; L];
    let mut quads = s.chunks_exact(L);
    for q in &mut quads {
        for l in 0..L {
            let d = q[l].to_f64() - mean;
            m2[l] += d * d;
            comp[l] += d;
        }
    }
    for &v in quads.remainder() {
        let d = v.to_f64() - mean;
        m2[0] += d * d;
        comp[0] += d;
    }
    let c: f64 = comp.iter().sum();
    let m2 = m2.iter().sum::<f64>() - c * c / n;
    let min = lo.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    let max = hi.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
    RunningStats::from_parts(s.len() as u64, 0, min, max, mean + c / n, m2)
}

/// All statistics and percentiles (one pass for 8/16-bit data, about three otherwise): a
/// [`StatsStream`] fed the whole slice in every pass it asks for.
pub fn statistics<T: Voxel>(data: &[T]) -> VolumeStats {
    let mut s = StatsStream::<T>::new();
    loop {
        s.push(data);
        if !s.end_pass() {
            break;
        }
    }
    s.finish()
}

/// Statistics and exact percentiles of data given in pieces (z-slabs of a dataset larger than
/// memory), with the same results as [`statistics`] of all the pieces at once.
///
/// Feed every piece with [`StatsStream::push`], then call [`StatsStream::end_pass`]; while it
/// returns `true`, feed all the pieces again (in any order). 8/16-bit data needs one pass (count
/// tables); other types need one pass of running sums, then two or more for the histogram
/// refinement of the percentiles. Memory stays bounded (count tables, 65 536-bin histograms, and
/// at most 2²² collected samples per wanted rank).
#[derive(Debug, Clone)]
pub struct StatsStream<T: Voxel> {
    table: Option<CountTable>,
    running: RunningStats,
    stats: Option<Stats>,
    search: Option<RankSearch>,
    _type: std::marker::PhantomData<T>,
}

impl<T: Voxel> Default for StatsStream<T> {
    fn default() -> Self {
        Self::new()
    }
}

fn is_small_int(t: VoxelType) -> bool {
    matches!(
        t,
        VoxelType::U8 | VoxelType::I8 | VoxelType::U16 | VoxelType::I16
    )
}

impl<T: Voxel> StatsStream<T> {
    pub fn new() -> Self {
        StatsStream {
            table: None,
            running: RunningStats::new(),
            stats: None,
            search: None,
            _type: std::marker::PhantomData,
        }
    }

    /// Adds one piece of the data to the current pass.
    pub fn push(&mut self, data: &[T]) {
        if let Some(search) = &mut self.search {
            search.push(data);
        } else if self.stats.is_none() {
            if let Some(t) = small_int_table(data) {
                match &mut self.table {
                    Some(a) => a.merge(&t),
                    None => self.table = Some(t),
                }
            } else {
                self.running.merge(&running(data));
            }
        }
    }

    /// Ends a pass over all the pieces; `true` when another pass is needed.
    pub fn end_pass(&mut self) -> bool {
        if let Some(search) = &mut self.search {
            search.end_pass();
            return !search.done();
        }
        if self.stats.is_some() {
            return false;
        }
        if is_small_int(T::TYPE) {
            let t = self.table.get_or_insert_with(CountTable::empty::<T>);
            self.stats = Some(t.stats());
            return false;
        }
        let st = self.running.finish();
        self.stats = Some(st);
        if st.count == 0 {
            return false;
        }
        let ranks = wanted_ranks(st.count);
        let flat: Vec<u64> = ranks.iter().flat_map(|r| [r.0, r.1]).collect();
        self.search = Some(RankSearch::new(flat, st.min, st.max));
        true
    }

    /// The statistics, after the last [`StatsStream::end_pass`]. (Percentiles are `None` if
    /// the passes asked for were not all made.)
    pub fn finish(self) -> VolumeStats {
        let stats = self.stats.unwrap_or_else(|| match &self.table {
            Some(t) => t.stats(),
            None => self.running.finish(),
        });
        let ranks = (stats.count > 0).then(|| wanted_ranks(stats.count));
        let values = match (&ranks, &self.table, &self.search) {
            (Some(r), Some(t), _) => {
                Some(t.order_statistics(&r.iter().flat_map(|r| [r.0, r.1]).collect::<Vec<_>>()))
            }
            (Some(_), None, Some(s)) if s.done() => Some(s.out.clone()),
            _ => None,
        };
        VolumeStats {
            stats,
            percentiles: ranks
                .zip(values)
                .map(|(r, v)| Percentiles::from_array(interpolate(&r, &v))),
        }
    }
}

/// For each percentile: (lower rank, upper rank, fraction), 0-based among `n` sorted samples.
fn wanted_ranks(n: u64) -> [(u64, u64, f64); 5] {
    PERCENTILES.map(|p| {
        let pos = p / 100.0 * (n - 1) as f64;
        let lo = (pos.floor() as u64).min(n - 1);
        let hi = (lo + 1).min(n - 1);
        (lo, hi, pos - lo as f64)
    })
}

fn interpolate(ranks: &[(u64, u64, f64); 5], values: &[f64]) -> [f64; 5] {
    std::array::from_fn(|i| {
        let (a, b) = (values[2 * i], values[2 * i + 1]);
        let f = ranks[i].2;
        if f == 0.0 { a } else { a + f * (b - a) }
    })
}

/// A count table over every representable value of an 8- or 16-bit type.
#[derive(Debug, Clone)]
struct CountTable {
    min: f64,
    counts: Vec<u64>,
}

/// Adds the keys (value − type minimum) of a chunk to four interleaved count tables (so runs of
/// equal values do not serialise on one counter).
#[inline(always)]
fn count_keys(keys: impl ExactSizeIterator<Item = usize>, t: &mut [u64], size: usize) {
    let (t0, rest) = t.split_at_mut(size);
    let (t1, rest) = rest.split_at_mut(size);
    let (t2, t3) = rest.split_at_mut(size);
    let mask = size - 1;
    let mut keys = keys;
    while keys.len() >= 4 {
        let (a, b, c, d) = (keys.next(), keys.next(), keys.next(), keys.next());
        t0[a.unwrap_or(0) & mask] += 1;
        t1[b.unwrap_or(0) & mask] += 1;
        t2[c.unwrap_or(0) & mask] += 1;
        t3[d.unwrap_or(0) & mask] += 1;
    }
    for k in keys {
        t0[k & mask] += 1;
    }
}

fn small_int_table<T: Voxel>(data: &[T]) -> Option<CountTable> {
    let size = match T::TYPE {
        VoxelType::U8 | VoxelType::I8 => 256,
        VoxelType::U16 | VoxelType::I16 => 65536,
        _ => return None,
    };
    let min = T::MIN_F64;
    let counts = data
        .par_chunks(1 << 18)
        .fold(
            || vec![0u64; 4 * size],
            |mut t, c| {
                // Keys straight from the bits: flipping the sign bit orders signed values.
                match T::TYPE {
                    VoxelType::U8 => {
                        let b: &[u8] = bytemuck::cast_slice(c);
                        count_keys(b.iter().map(|&v| v as usize), &mut t, size);
                    }
                    VoxelType::I8 => {
                        let b: &[u8] = bytemuck::cast_slice(c);
                        count_keys(b.iter().map(|&v| (v ^ 0x80) as usize), &mut t, size);
                    }
                    VoxelType::U16 => {
                        let b: &[u16] = bytemuck::cast_slice(c);
                        count_keys(b.iter().map(|&v| v as usize), &mut t, size);
                    }
                    _ => {
                        let b: &[u16] = bytemuck::cast_slice(c);
                        count_keys(b.iter().map(|&v| (v ^ 0x8000) as usize), &mut t, size);
                    }
                }
                t
            },
        )
        .map(|t| {
            let mut s = t[..size].to_vec();
            for k in 1..4 {
                for (a, b) in s.iter_mut().zip(&t[k * size..(k + 1) * size]) {
                    *a += b;
                }
            }
            s
        })
        .reduce(
            || vec![0u64; size],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        );
    Some(CountTable { min, counts })
}

impl CountTable {
    fn empty<T: Voxel>() -> Self {
        let size = if T::TYPE.size_bytes() == 1 {
            256
        } else {
            65536
        };
        CountTable {
            min: T::MIN_F64,
            counts: vec![0; size],
        }
    }

    fn merge(&mut self, o: &CountTable) {
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
    }

    fn stats(&self) -> Stats {
        let n: u64 = self.counts.iter().sum();
        if n == 0 {
            return RunningStats::new().finish();
        }
        let first = self.counts.iter().position(|&c| c > 0).unwrap_or(0);
        let last = self.counts.iter().rposition(|&c| c > 0).unwrap_or(0);
        // Exact integer sum of keys, then deviations in f64 over the (≤ 65 536) table entries.
        let sum: u128 = self
            .counts
            .iter()
            .enumerate()
            .map(|(k, &c)| k as u128 * c as u128)
            .sum();
        let mean_key = sum as f64 / n as f64;
        let m2: f64 = self
            .counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(k, &c)| {
                let d = k as f64 - mean_key;
                c as f64 * d * d
            })
            .sum();
        Stats {
            count: n,
            non_finite: 0,
            min: self.min + first as f64,
            max: self.min + last as f64,
            mean: self.min + mean_key,
            std: (m2 / n as f64).sqrt(),
        }
    }

    /// Values at the given 0-based ranks.
    fn order_statistics(&self, ranks: &[u64]) -> Vec<f64> {
        ranks
            .iter()
            .map(|&r| {
                let mut cum = 0u64;
                for (k, &c) in self.counts.iter().enumerate() {
                    cum += c;
                    if cum > r {
                        return self.min + k as f64;
                    }
                }
                self.min + (self.counts.len() - 1) as f64
            })
            .collect()
    }
}

const REFINE_BINS: usize = 1 << 16;
/// Most samples collected for one exact selection.
const COLLECT_CAP: u64 = 1 << 22;
/// Deepest refinement: a bin this deep is collected however full it is.
const MAX_DEPTH: usize = 4;
/// Samples per parallel task of a refinement pass.
const TASK: usize = 1 << 18;
/// Samples whose slots are computed together (a stack buffer of u32).
const SUB: usize = 1024;

/// One level of histogram refinement: samples belong when they fall in `bin` of `lo..=hi`.
#[derive(Debug, Clone, Copy)]
struct Level {
    lo: f64,
    hi: f64,
    /// `REFINE_BINS / (hi − lo)`, or 0 for a degenerate range.
    scale: f64,
    bin: usize,
}

/// A value range split into [`REFINE_BINS`] bins.
#[derive(Debug, Clone, Copy)]
struct Bins {
    lo: f64,
    hi: f64,
    scale: f64,
}

impl Bins {
    fn new(lo: f64, hi: f64) -> Self {
        let scale = if hi > lo {
            REFINE_BINS as f64 / (hi - lo)
        } else {
            0.0
        };
        Bins { lo, hi, scale }
    }

    #[inline(always)]
    fn bin_of(&self, v: f64) -> Option<usize> {
        if !(v >= self.lo && v <= self.hi) {
            return None;
        }
        Some((((v - self.lo) * self.scale) as usize).min(REFINE_BINS - 1))
    }

    /// [`Bins::bin_of`] without branches, for whole sub-blocks at once (vectorises): the bin,
    /// or [`REFINE_BINS`] for a sample outside the range (NaN and ±Inf included).
    #[inline(always)]
    fn slot_of(&self, v: f64) -> u32 {
        let inside = v >= self.lo && v <= self.hi;
        let b = (((v - self.lo) * self.scale) as u32).min(REFINE_BINS as u32 - 1);
        if inside { b } else { REFINE_BINS as u32 }
    }

    /// The slots of `data` into `out` (same length).
    #[inline(always)]
    fn slots<T: Voxel>(&self, data: &[T], out: &mut [u32]) {
        for (o, &v) in out.iter_mut().zip(data) {
            *o = self.slot_of(v.to_f64());
        }
    }

    fn level(&self, bin: usize) -> Level {
        Level {
            lo: self.lo,
            hi: self.hi,
            scale: self.scale,
            bin,
        }
    }
}

#[inline(always)]
fn in_path(v: f64, path: &[Level]) -> bool {
    path.iter().all(|l| {
        Bins {
            lo: l.lo,
            hi: l.hi,
            scale: l.scale,
        }
        .bin_of(v)
            == Some(l.bin)
    })
}

/// A wanted rank: its index in the caller's list and its rank among the samples of a node.
type Member = (usize, u64);

/// What one bin of a [`Work::Split`] node gathers in a pass.
#[derive(Debug, Clone)]
enum BinAcc {
    /// Every sample of the bin (few enough to sort).
    Collect(Vec<f64>),
    /// The smallest and largest sample of a bin too full to collect.
    MinMax(f64, f64),
}

impl BinAcc {
    /// Takes one sample of the bin.
    #[inline]
    fn add(&mut self, f: f64) {
        match self {
            BinAcc::Collect(v) => v.push(f),
            BinAcc::MinMax(lo, hi) => {
                *lo = lo.min(f);
                *hi = hi.max(f);
            }
        }
    }
}

#[derive(Debug, Clone)]
struct BinTask {
    members: Vec<Member>,
    acc: BinAcc,
}

#[derive(Debug, Clone)]
enum Work {
    /// Count the node's samples per bin.
    Hist {
        members: Vec<Member>,
        counts: Vec<u64>,
    },
    /// For the bins holding wanted ranks (`slot[bin]` indexes `tasks`), collect or bound them.
    Split { slot: Vec<u8>, tasks: Vec<BinTask> },
}

/// The finite samples inside `path` (all of which lie in `bins`), and what to do with them.
#[derive(Debug, Clone)]
struct Node {
    path: Vec<Level>,
    bins: Bins,
    work: Work,
}

/// Exact order statistics by histogram refinement, over data seen in passes: a histogram of the
/// samples' range locates the bin of each wanted rank; the next pass collects those bins (or,
/// for a bin too full to collect, finds its range to refine it again) and selects exactly.
#[derive(Debug, Clone)]
struct RankSearch {
    out: Vec<f64>,
    nodes: Vec<Node>,
}

impl RankSearch {
    /// Ranks (0-based among the finite samples, which all lie in `lo..=hi`).
    fn new(ranks: Vec<u64>, lo: f64, hi: f64) -> Self {
        let members = ranks.iter().copied().enumerate().collect();
        RankSearch {
            out: vec![lo; ranks.len()],
            nodes: vec![Node {
                path: Vec::new(),
                bins: Bins::new(lo, hi),
                work: Work::Hist {
                    members,
                    counts: vec![0; REFINE_BINS],
                },
            }],
        }
    }

    fn done(&self) -> bool {
        self.nodes.is_empty()
    }

    fn push<T: Voxel>(&mut self, data: &[T]) {
        for node in &mut self.nodes {
            let (path, bins) = (&node.path[..], node.bins);
            match &mut node.work {
                // The first level (every finite sample belongs): slots of sub-blocks in one
                // vectorised loop, then the counts; out-of-range samples land in an extra slot.
                Work::Hist { counts, .. } if path.is_empty() => {
                    let h = data
                        .par_chunks(TASK)
                        .fold(
                            || vec![0u64; REFINE_BINS + 1],
                            |mut h, c| {
                                let mut idx = [0u32; SUB];
                                for sub in c.chunks(SUB) {
                                    let idx = &mut idx[..sub.len()];
                                    bins.slots(sub, idx);
                                    for &i in idx.iter() {
                                        h[i as usize] += 1;
                                    }
                                }
                                h
                            },
                        )
                        .reduce(|| vec![0u64; REFINE_BINS + 1], add_counts);
                    add_into(counts, &h[..REFINE_BINS]);
                }
                Work::Hist { counts, .. } => {
                    let h = data
                        .par_chunks(TASK)
                        .fold(
                            || vec![0u64; REFINE_BINS],
                            |mut h, c| {
                                for &v in c {
                                    if v.is_non_finite() {
                                        continue;
                                    }
                                    let f = v.to_f64();
                                    if let Some(b) = bins.bin_of(f)
                                        && in_path(f, path)
                                    {
                                        h[b] += 1;
                                    }
                                }
                                h
                            },
                        )
                        .reduce(|| vec![0u64; REFINE_BINS], add_counts);
                    add_into(counts, &h);
                }
                Work::Split { slot, tasks } => {
                    let empty: Vec<BinAcc> = tasks
                        .iter()
                        .map(|t| match t.acc {
                            BinAcc::Collect(_) => BinAcc::Collect(Vec::new()),
                            BinAcc::MinMax(..) => BinAcc::MinMax(f64::INFINITY, f64::NEG_INFINITY),
                        })
                        .collect();
                    let slot = &slot[..];
                    if path.is_empty() {
                        // First level: slots vectorised as above, the scalar loop only looks
                        // them up (the extra slot REFINE_BINS is never wanted).
                        let accs = data
                            .par_chunks(TASK)
                            .fold(
                                || empty.clone(),
                                |mut acc, c| {
                                    let mut idx = [0u32; SUB];
                                    for sub in c.chunks(SUB) {
                                        let idx = &mut idx[..sub.len()];
                                        bins.slots(sub, idx);
                                        for (&b, &v) in idx.iter().zip(sub) {
                                            let Some(&s) = slot.get(b as usize) else {
                                                continue;
                                            };
                                            if s == u8::MAX {
                                                continue;
                                            }
                                            acc[s as usize].add(v.to_f64());
                                        }
                                    }
                                    acc
                                },
                            )
                            .reduce(|| empty.clone(), merge_accs);
                        for (t, a) in tasks.iter_mut().zip(accs) {
                            merge_acc(&mut t.acc, a);
                        }
                        continue;
                    }
                    let accs = data
                        .par_chunks(TASK)
                        .fold(
                            || empty.clone(),
                            |mut acc, c| {
                                for &v in c {
                                    if v.is_non_finite() {
                                        continue;
                                    }
                                    let f = v.to_f64();
                                    let Some(b) = bins.bin_of(f) else { continue };
                                    let s = slot[b];
                                    if s == u8::MAX || !in_path(f, path) {
                                        continue;
                                    }
                                    acc[s as usize].add(f);
                                }
                                acc
                            },
                        )
                        .reduce(|| empty.clone(), merge_accs);
                    for (t, a) in tasks.iter_mut().zip(accs) {
                        merge_acc(&mut t.acc, a);
                    }
                }
            }
        }
    }

    /// Turns what the pass gathered into answers and the next pass's nodes.
    fn end_pass(&mut self) {
        let mut next = Vec::new();
        for node in std::mem::take(&mut self.nodes) {
            match node.work {
                Work::Hist { members, counts } => {
                    let mut start = vec![0u64; REFINE_BINS + 1];
                    for b in 0..REFINE_BINS {
                        start[b + 1] = start[b] + counts[b];
                    }
                    let mut slot = vec![u8::MAX; REFINE_BINS];
                    let mut tasks: Vec<BinTask> = Vec::new();
                    for (i, r) in members {
                        let b = start[1..].partition_point(|&s| s <= r).min(REFINE_BINS - 1);
                        let rel = r.saturating_sub(start[b]);
                        if slot[b] == u8::MAX {
                            slot[b] = tasks.len() as u8;
                            let heavy = counts[b] > COLLECT_CAP && node.path.len() < MAX_DEPTH;
                            tasks.push(BinTask {
                                members: Vec::new(),
                                acc: if heavy {
                                    BinAcc::MinMax(f64::INFINITY, f64::NEG_INFINITY)
                                } else {
                                    BinAcc::Collect(Vec::new())
                                },
                            });
                        }
                        tasks[slot[b] as usize].members.push((i, rel));
                    }
                    next.push(Node {
                        path: node.path,
                        bins: node.bins,
                        work: Work::Split { slot, tasks },
                    });
                }
                Work::Split { slot, tasks } => {
                    for (b, &s) in slot.iter().enumerate() {
                        if s == u8::MAX {
                            continue;
                        }
                        let task = &tasks[s as usize];
                        match &task.acc {
                            BinAcc::Collect(v) => {
                                let mut v = v.clone();
                                v.sort_unstable_by(f64::total_cmp);
                                for &(i, r) in &task.members {
                                    self.out[i] = v
                                        .get((r as usize).min(v.len().saturating_sub(1)))
                                        .copied()
                                        .unwrap_or(node.bins.lo);
                                }
                            }
                            &BinAcc::MinMax(lo, hi) => {
                                if lo >= hi {
                                    // All equal (or, impossibly, empty): that value.
                                    let v = if lo == hi { lo } else { node.bins.lo };
                                    for &(i, _) in &task.members {
                                        self.out[i] = v;
                                    }
                                    continue;
                                }
                                let mut path = node.path.clone();
                                path.push(node.bins.level(b));
                                next.push(Node {
                                    path,
                                    bins: Bins::new(lo, hi),
                                    work: Work::Hist {
                                        members: task.members.clone(),
                                        counts: vec![0; REFINE_BINS],
                                    },
                                });
                            }
                        }
                    }
                }
            }
        }
        self.nodes = next;
    }
}

fn add_into(a: &mut [u64], b: &[u64]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

fn add_counts(mut a: Vec<u64>, b: Vec<u64>) -> Vec<u64> {
    add_into(&mut a, &b);
    a
}

fn merge_acc(a: &mut BinAcc, b: BinAcc) {
    match (a, b) {
        (BinAcc::Collect(x), BinAcc::Collect(y)) => x.extend(y),
        (BinAcc::MinMax(lo, hi), BinAcc::MinMax(l, h)) => {
            *lo = lo.min(l);
            *hi = hi.max(h);
        }
        _ => {}
    }
}

fn merge_accs(mut a: Vec<BinAcc>, b: Vec<BinAcc>) -> Vec<BinAcc> {
    for (x, y) in a.iter_mut().zip(b) {
        merge_acc(x, y);
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (xorshift) for test data.
    fn samples(n: usize, offset: f64, spread: f64, seed: u64) -> Vec<f32> {
        let mut s = seed | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (offset + spread * ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5)) as f32
            })
            .collect()
    }

    /// Two-pass f64 reference of one block: (count, min, max, mean, m2).
    fn reference(s: &[f32]) -> (u64, f64, f64, f64, f64) {
        let f: Vec<f64> = s.iter().map(|&v| v as f64).collect();
        let n = f.len() as f64;
        let mean = f.iter().sum::<f64>() / n;
        let m2 = f.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>();
        let min = f.iter().copied().fold(f64::INFINITY, f64::min);
        let max = f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (s.len() as u64, min, max, mean, m2)
    }

    #[test]
    fn f32_block_sums_match_the_f64_reference_and_both_builds_agree() {
        // Blocks of several lengths (remainders of the 8 lanes), offsets up to 1e7 with a spread
        // of 1 (about seven digits of the shifted sums cancel without the shift).
        for (k, &(offset, spread)) in [(0.0, 1.0), (1.0e6, 8.0), (1.0e7, 1.0), (-3.0e4, 1e3)]
            .iter()
            .enumerate()
        {
            for len in [1usize, 7, 8, 9, 1000, BLOCK - 3, BLOCK] {
                let s = samples(len, offset, spread, 17 + k as u64 * 31 + len as u64);
                let got = f32_block_sums(&s).expect("no cancellation with these offsets");
                let st = got.finish();
                let (n, min, max, mean, m2) = reference(&s);
                assert_eq!((st.count, st.min, st.max), (n, min, max));
                assert!((st.mean - mean).abs() <= 1e-12 * mean.abs().max(1.0));
                let std = (m2 / n as f64).sqrt();
                assert!(
                    (st.std - std).abs() <= 1e-9 * std.max(1e-300),
                    "offset {offset}, len {len}: {} vs {std}",
                    st.std
                );
                if let Some(token) = crate::simd::avx2() {
                    let avx = simd::f32_block_sums_avx2(token, &s).expect("same as plain");
                    assert_eq!(avx.finish(), st, "offset {offset}, len {len}");
                }
            }
        }
    }

    #[test]
    fn branchless_slots_equal_bin_of() {
        let mut vals: Vec<f64> = vec![f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0, 0.0];
        for (lo, hi) in [(-3.5f64, 1.0e6), (0.25, 0.25), (1.0e-3, 1.0e-3 + 1e-9)] {
            vals.extend([
                lo,
                hi,
                lo - 1e-12,
                hi + 1e-9,
                f64::from_bits(hi.to_bits() - 1),
            ]);
            vals.extend(
                samples(2000, (lo + hi) / 2.0, (hi - lo) * 1.2, 3)
                    .iter()
                    .map(|&v| v as f64),
            );
            let b = Bins::new(lo, hi);
            for &v in &vals {
                let want = b.bin_of(v).map_or(REFINE_BINS as u32, |k| k as u32);
                assert_eq!(b.slot_of(v), want, "{v} in {lo}..={hi}");
            }
        }
    }

    #[test]
    fn f32_block_sums_hand_nan_inf_and_cancellation_to_the_two_pass_path() {
        let mut s = samples(5000, 10.0, 1.0, 5);
        s[77] = f32::NAN;
        assert!(f32_block_sums(&s).is_none());
        s[77] = f32::NEG_INFINITY;
        assert!(f32_block_sums(&s).is_none());
        let mut far = samples(5000, 1.0, 1e-3, 9);
        far[0] = -1.0e20;
        assert!(f32_block_sums(&far).is_none());
        // And the whole summary still counts and skips them.
        s[78] = f32::NAN;
        let st = summary(&s);
        assert_eq!((st.count, st.non_finite), (4998, 2));
    }
}
