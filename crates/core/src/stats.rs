use crate::Voxel;
use serde::{Deserialize, Serialize};

/// Summary statistics of a set of samples, as stored in dataset metadata.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Finite samples counted.
    pub count: u64,
    /// NaN / ±Inf samples skipped (always 0 for integer data).
    pub non_finite: u64,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
}

/// Mergeable running statistics: count, min, max, mean and the sum of squared deviations.
///
/// Blocks are summarised with a two-pass mean/variance (exact in f64 for any block that fits in
/// memory) and combined with Chan et al.'s pairwise update, so the result stays accurate for
/// billions of samples and for f32 data with a large offset, where a naive sum of squares fails.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunningStats {
    count: u64,
    non_finite: u64,
    min: f64,
    max: f64,
    mean: f64,
    m2: f64,
}

impl Default for RunningStats {
    fn default() -> Self {
        RunningStats {
            count: 0,
            non_finite: 0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            mean: 0.0,
            m2: 0.0,
        }
    }
}

impl RunningStats {
    pub fn new() -> Self {
        Self::default()
    }

    /// Statistics of one slice of samples (non-finite values are counted and skipped).
    pub fn from_slice<T: Voxel>(s: &[T]) -> Self {
        let mut r = RunningStats::default();
        // Pass 1: count, min, max, sum. Integers never hit the non-finite branch.
        let mut sum = 0.0f64;
        let mut n = 0u64;
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for &v in s {
            if v.is_non_finite() {
                r.non_finite += 1;
                continue;
            }
            let f = v.to_f64();
            sum += f;
            n += 1;
            lo = lo.min(f);
            hi = hi.max(f);
        }
        if n == 0 {
            return r;
        }
        let mean = sum / n as f64;
        // Pass 2: squared deviations from the block mean, plus the compensation term.
        let mut m2 = 0.0f64;
        let mut comp = 0.0f64;
        for &v in s {
            if v.is_non_finite() {
                continue;
            }
            let d = v.to_f64() - mean;
            m2 += d * d;
            comp += d;
        }
        m2 -= comp * comp / n as f64;
        r.count = n;
        r.min = lo;
        r.max = hi;
        r.mean = mean + comp / n as f64;
        r.m2 = m2.max(0.0);
        r
    }

    /// A summary from its parts: `count` finite samples with `mean` and `m2` (the sum of squared
    /// deviations from the mean), plus `non_finite` skipped ones. For kernels that summarise blocks
    /// their own (vectorised) way and merge with [`RunningStats::merge`].
    pub fn from_parts(count: u64, non_finite: u64, min: f64, max: f64, mean: f64, m2: f64) -> Self {
        if count == 0 {
            return RunningStats {
                non_finite,
                ..RunningStats::default()
            };
        }
        RunningStats {
            count,
            non_finite,
            min,
            max,
            mean,
            m2: m2.max(0.0),
        }
    }

    /// Combines two summaries (Chan, Golub & LeVeque's parallel update).
    pub fn merge(&mut self, o: &RunningStats) {
        self.non_finite += o.non_finite;
        if o.count == 0 {
            return;
        }
        if self.count == 0 {
            let nf = self.non_finite;
            *self = *o;
            self.non_finite = nf;
            return;
        }
        let n = self.count + o.count;
        let delta = o.mean - self.mean;
        let (na, nb) = (self.count as f64, o.count as f64);
        self.mean += delta * nb / n as f64;
        self.m2 += o.m2 + delta * delta * na * nb / n as f64;
        self.count = n;
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn finish(&self) -> Stats {
        let empty = self.count == 0;
        Stats {
            count: self.count,
            non_finite: self.non_finite,
            min: if empty { 0.0 } else { self.min },
            max: if empty { 0.0 } else { self.max },
            mean: self.mean,
            std: if empty {
                0.0
            } else {
                (self.m2 / self.count as f64).sqrt()
            },
        }
    }
}

/// A 1D histogram with equal-width bins over `[min, max]` (the last bin includes `max`).
/// Samples outside the range or non-finite are counted separately, never dropped silently.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Histogram {
    pub min: f64,
    pub max: f64,
    pub counts: Vec<u64>,
    /// Finite samples below `min` or above `max`.
    pub outside: u64,
    /// NaN / ±Inf samples.
    pub non_finite: u64,
}

impl Histogram {
    /// An empty histogram; `bins` must be ≥ 1. A degenerate range (`min == max`) puts every
    /// sample equal to `min` in bin 0.
    pub fn new(bins: usize, min: f64, max: f64) -> Self {
        Histogram {
            min,
            max,
            counts: vec![0; bins.max(1)],
            outside: 0,
            non_finite: 0,
        }
    }

    pub fn bins(&self) -> usize {
        self.counts.len()
    }

    /// The bin of a finite value, or `None` when outside the range.
    #[inline(always)]
    pub fn bin_of(&self, v: f64) -> Option<usize> {
        if !(v >= self.min && v <= self.max) {
            return None;
        }
        let width = self.max - self.min;
        if width <= 0.0 {
            return Some(0);
        }
        let n = self.counts.len();
        let b = ((v - self.min) / width * n as f64) as usize;
        Some(b.min(n - 1))
    }

    /// Lower edge of a bin.
    pub fn bin_start(&self, bin: usize) -> f64 {
        self.min + (self.max - self.min) * bin as f64 / self.counts.len() as f64
    }

    pub fn add_slice<T: Voxel>(&mut self, s: &[T]) {
        for &v in s {
            if v.is_non_finite() {
                self.non_finite += 1;
                continue;
            }
            match self.bin_of(v.to_f64()) {
                Some(b) => self.counts[b] += 1,
                None => self.outside += 1,
            }
        }
    }

    /// Adds another histogram with the same bins and range.
    pub fn merge(&mut self, o: &Histogram) {
        debug_assert_eq!(self.counts.len(), o.counts.len());
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
        self.outside += o.outside;
        self.non_finite += o.non_finite;
    }

    /// Samples inside the range.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_match_reference_with_large_offset() {
        // f32 data around 1e6 with unit variance: naive sum of squares loses everything.
        let data: Vec<f32> = (0..100_000)
            .map(|i| 1.0e6 + ((i % 7) as f32 - 3.0))
            .collect();
        let mut s = RunningStats::new();
        for chunk in data.chunks(999) {
            s.merge(&RunningStats::from_slice(chunk));
        }
        let f = s.finish();
        let n = data.len() as f64;
        let mean: f64 = data.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var: f64 = data.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!((f.mean - mean).abs() < 1e-9);
        assert!(
            (f.std - var.sqrt()).abs() < 1e-9,
            "{} vs {}",
            f.std,
            var.sqrt()
        );
        assert_eq!(f.min, 1.0e6 - 3.0);
        assert_eq!(f.max, 1.0e6 + 3.0);
        assert_eq!(f.count, 100_000);
    }

    #[test]
    fn stats_skip_non_finite() {
        let s = RunningStats::from_slice(&[1.0f32, f32::NAN, 3.0, f32::INFINITY]).finish();
        assert_eq!(s.count, 2);
        assert_eq!(s.non_finite, 2);
        assert_eq!(s.mean, 2.0);
        assert_eq!(s.std, 1.0);
        let e = RunningStats::new().finish();
        assert_eq!(e.count, 0);
    }

    #[test]
    fn histogram_counts_everything() {
        let mut h = Histogram::new(4, 0.0, 8.0);
        h.add_slice(&[0.0f64, 1.9, 2.0, 7.9, 8.0, -1.0, 9.0, f64::NAN]);
        assert_eq!(h.counts, vec![2, 1, 0, 2]);
        assert_eq!(h.outside, 2);
        assert_eq!(h.non_finite, 1);
        let mut d = Histogram::new(3, 5.0, 5.0);
        d.add_slice(&[5u8, 5, 6]);
        assert_eq!(d.counts, vec![2, 0, 0]);
        assert_eq!(d.outside, 1);
    }
}
