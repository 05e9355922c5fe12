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
    data.par_chunks(BLOCK)
        .map(shifted_block_stats)
        .reduce(RunningStats::new, |mut a, b| {
            a.merge(&b);
            a
        })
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

/// All statistics and percentiles (one pass for 8/16-bit data, about three otherwise).
pub fn statistics<T: Voxel>(data: &[T]) -> VolumeStats {
    if let Some(t) = small_int_table(data) {
        let stats = t.stats();
        let percentiles = (stats.count > 0).then(|| {
            let ranks = wanted_ranks(stats.count);
            let values =
                t.order_statistics(&ranks.iter().flat_map(|r| [r.0, r.1]).collect::<Vec<_>>());
            Percentiles::from_array(interpolate(&ranks, &values))
        });
        return VolumeStats { stats, percentiles };
    }
    let stats = running(data).finish();
    if stats.count == 0 {
        return VolumeStats {
            stats,
            percentiles: None,
        };
    }
    let ranks = wanted_ranks(stats.count);
    let flat: Vec<u64> = ranks.iter().flat_map(|r| [r.0, r.1]).collect();
    let values = select_ranks(data, &flat, stats.min, stats.max);
    VolumeStats {
        stats,
        percentiles: Some(Percentiles::from_array(interpolate(&ranks, &values))),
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

/// One level of histogram refinement: samples belong when they fall in `bin` of `lo..=hi`.
#[derive(Debug, Clone, Copy)]
struct Level {
    lo: f64,
    hi: f64,
    bin: usize,
}

#[inline(always)]
fn bin_of(v: f64, lo: f64, hi: f64) -> Option<usize> {
    if !(v >= lo && v <= hi) {
        return None;
    }
    if hi <= lo {
        return Some(0);
    }
    // The scale is loop-invariant, so the division is hoisted out of the callers' loops.
    Some((((v - lo) * (REFINE_BINS as f64 / (hi - lo))) as usize).min(REFINE_BINS - 1))
}

#[inline(always)]
fn in_path(v: f64, path: &[Level]) -> bool {
    path.iter().all(|l| bin_of(v, l.lo, l.hi) == Some(l.bin))
}

/// Exact order statistics (0-based ranks among finite samples) by histogram refinement.
fn select_ranks<T: Voxel>(data: &[T], ranks: &[u64], lo: f64, hi: f64) -> Vec<f64> {
    let mut out = vec![0.0; ranks.len()];
    let idx: Vec<usize> = (0..ranks.len()).collect();
    refine(data, ranks, &idx, &[], lo, hi, &mut out);
    out
}

/// Resolves `ranks[i]` for `i` in `which` (ranks relative to the samples in `path`) among the
/// samples in `path` that lie in `lo..=hi` (all of them do).
fn refine<T: Voxel>(
    data: &[T],
    ranks: &[u64],
    which: &[usize],
    path: &[Level],
    lo: f64,
    hi: f64,
    out: &mut [f64],
) {
    // Histogram of the samples on `path` over lo..=hi.
    let hist = data
        .par_chunks(1 << 18)
        .fold(
            || vec![0u64; REFINE_BINS],
            |mut h, c| {
                for &v in c {
                    if v.is_non_finite() {
                        continue;
                    }
                    let f = v.to_f64();
                    if !in_path(f, path) {
                        continue;
                    }
                    if let Some(b) = bin_of(f, lo, hi) {
                        h[b] += 1;
                    }
                }
                h
            },
        )
        .reduce(
            || vec![0u64; REFINE_BINS],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        );
    let mut start = vec![0u64; REFINE_BINS + 1];
    for b in 0..REFINE_BINS {
        start[b + 1] = start[b] + hist[b];
    }
    // Group the wanted ranks by bin.
    let mut groups: Vec<(usize, Vec<usize>)> = Vec::new();
    for &i in which {
        let r = ranks[i];
        let b = start[1..].partition_point(|&s| s <= r).min(REFINE_BINS - 1);
        match groups.iter_mut().find(|g| g.0 == b) {
            Some(g) => g.1.push(i),
            None => groups.push((b, vec![i])),
        }
    }
    let mut collect: Vec<(usize, Vec<usize>)> = Vec::new();
    for (b, members) in groups {
        let mut sub = path.to_vec();
        sub.push(Level { lo, hi, bin: b });
        let heavy = hist[b] > COLLECT_CAP && path.len() < 4;
        if heavy {
            // All equal? Then every wanted rank in this bin has that value.
            let (mn, mx) = path_min_max(data, &sub);
            if mn == mx {
                for &i in &members {
                    out[i] = mn;
                }
                continue;
            }
            let rel: Vec<u64> = ranks.iter().map(|&r| r.saturating_sub(start[b])).collect();
            // Refine over the bin's actual sample range.
            refine(data, &rel, &members, &sub, mn, mx, out);
        } else {
            collect.push((b, members));
        }
    }
    if collect.is_empty() {
        return;
    }
    // One pass collects every remaining bin's samples.
    let mut slot = vec![u8::MAX; REFINE_BINS];
    for (k, (b, _)) in collect.iter().enumerate() {
        slot[*b] = k as u8;
    }
    let nslots = collect.len();
    let mut vals = data
        .par_chunks(1 << 18)
        .fold(
            || vec![Vec::<f64>::new(); nslots],
            |mut acc, c| {
                for &v in c {
                    if v.is_non_finite() {
                        continue;
                    }
                    let f = v.to_f64();
                    if let Some(b) = bin_of(f, lo, hi) {
                        let s = slot[b];
                        if s != u8::MAX && in_path(f, path) {
                            acc[s as usize].push(f);
                        }
                    }
                }
                acc
            },
        )
        .reduce(
            || vec![Vec::new(); nslots],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(b) {
                    x.extend(y);
                }
                a
            },
        );
    for (k, (b, members)) in collect.iter().enumerate() {
        let v = &mut vals[k];
        v.sort_unstable_by(f64::total_cmp);
        for &i in members {
            let r = (ranks[i] - start[*b]) as usize;
            out[i] = v
                .get(r.min(v.len().saturating_sub(1)))
                .copied()
                .unwrap_or(lo);
        }
    }
}

fn path_min_max<T: Voxel>(data: &[T], path: &[Level]) -> (f64, f64) {
    data.par_chunks(1 << 18)
        .map(|c| {
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for &v in c {
                if v.is_non_finite() {
                    continue;
                }
                let f = v.to_f64();
                if in_path(f, path) {
                    lo = lo.min(f);
                    hi = hi.max(f);
                }
            }
            (lo, hi)
        })
        .reduce(
            || (f64::INFINITY, f64::NEG_INFINITY),
            |a, b| (a.0.min(b.0), a.1.max(b.1)),
        )
}
