//! Histograms: 1D (value) and 2D (value × gradient magnitude, the "2D logarithmic histogram"
//! a transfer-function editor draws).
//!
//! The 2D histogram is one fused parallel pass: each z-slice computes its gradient rows on the fly
//! (see [`crate::gradient`]), bins value and |∇v| together and scatters into a per-thread table;
//! no gradient volume is ever made. Every sample is accounted for: `total() + outside +
//! non_finite` equals the voxel count.
//!
//! Bin rule (both axes): `bin = ⌊(v − min) · bins / (max − min)⌋`, the maximum itself falling in
//! the last bin; a degenerate range (`min == max`) puts everything equal to `min` in bin 0. The 2D
//! histogram computes this in f32 (f64 for 32-bit integer and f64 data).

use crate::gradient::{GradRow, GradientField, magnitude_row, max_gradient_magnitude};
use crate::{ProcessError, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use voltile_core::{Histogram, Spacing, Volume, Voxel, VoxelType};

/// Smallest and largest finite sample (one parallel pass), or `None` when there is none.
pub fn finite_min_max<T: Voxel>(data: &[T]) -> Option<(f64, f64)> {
    let (lo, hi) = data
        .par_chunks(1 << 16)
        .map(|c| {
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for &v in c {
                if !v.is_non_finite() {
                    let f = v.to_f64();
                    lo = lo.min(f);
                    hi = hi.max(f);
                }
            }
            (lo, hi)
        })
        .reduce(
            || (f64::INFINITY, f64::NEG_INFINITY),
            |a, b| (a.0.min(b.0), a.1.max(b.1)),
        );
    (lo <= hi).then_some((lo, hi))
}

fn check_range(what: &str, r: (f64, f64)) -> Result<()> {
    if !(r.0.is_finite() && r.1.is_finite() && r.0 <= r.1) {
        return Err(ProcessError::BadParameter(format!(
            "{what} range {}..{} must be finite with min ≤ max",
            r.0, r.1
        )));
    }
    Ok(())
}

/// 1D histogram of `data` with `bins` equal bins over `range` (default: the finite min..max).
pub fn histogram_1d<T: Voxel>(
    data: &[T],
    bins: usize,
    range: Option<(f64, f64)>,
) -> Result<Histogram> {
    if bins == 0 {
        return Err(ProcessError::BadParameter(
            "histogram needs at least one bin".into(),
        ));
    }
    let (lo, hi) = match range {
        Some(r) => {
            check_range("value", r)?;
            r
        }
        None => finite_min_max(data).unwrap_or((0.0, 0.0)),
    };
    let empty = Histogram::new(bins, lo, hi);
    Ok(data
        .par_chunks(1 << 18)
        .fold(
            || empty.clone(),
            |mut h, c| {
                h.add_slice(c);
                h
            },
        )
        .reduce(
            || empty.clone(),
            |mut a, b| {
                a.merge(&b);
                a
            },
        ))
}

/// A 2D histogram of value (x axis) × gradient magnitude (y axis).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Histogram2d {
    pub value_min: f64,
    pub value_max: f64,
    pub grad_min: f64,
    pub grad_max: f64,
    pub value_bins: usize,
    pub grad_bins: usize,
    /// `grad_bins` rows of `value_bins` counts: `counts[g * value_bins + v]`.
    pub counts: Vec<u64>,
    /// Finite samples whose value or gradient magnitude fell outside the ranges.
    pub outside: u64,
    /// Samples that are NaN / ±Inf, or whose gradient is (a non-finite neighbour).
    pub non_finite: u64,
}

impl Histogram2d {
    /// Count of one cell.
    pub fn get(&self, value_bin: usize, grad_bin: usize) -> u64 {
        self.counts[grad_bin * self.value_bins + value_bin]
    }
    /// Samples inside both ranges.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
    pub fn max_count(&self) -> u64 {
        self.counts.iter().copied().max().unwrap_or(0)
    }
    /// `ln(1 + count)` per cell, same layout as `counts`.
    pub fn log_counts(&self) -> Vec<f32> {
        self.counts
            .iter()
            .map(|&c| (c as f64).ln_1p() as f32)
            .collect()
    }
    /// The value histogram (sum over gradient rows).
    pub fn value_marginal(&self) -> Vec<u64> {
        let mut m = vec![0u64; self.value_bins];
        for row in self.counts.chunks_exact(self.value_bins) {
            for (a, b) in m.iter_mut().zip(row) {
                *a += b;
            }
        }
        m
    }
}

/// Options of [`histogram_2d`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hist2dOptions {
    pub value_bins: usize,
    pub grad_bins: usize,
    /// Default: the finite min..max of the data (its statistics).
    pub value_range: Option<(f64, f64)>,
    /// Default: 0..the largest gradient magnitude (an extra pass that stores nothing).
    pub grad_range: Option<(f64, f64)>,
    pub spacing: Spacing,
}

impl Default for Hist2dOptions {
    fn default() -> Self {
        Hist2dOptions {
            value_bins: 256,
            grad_bins: 256,
            value_range: None,
            grad_range: None,
            spacing: Spacing::default(),
        }
    }
}

/// The 2D value × gradient-magnitude histogram of a volume in one fused parallel pass.
pub fn histogram_2d<T: Voxel>(vol: &Volume<T>, opts: &Hist2dOptions) -> Result<Histogram2d> {
    let (nv, ng) = (opts.value_bins, opts.grad_bins);
    if nv == 0 || ng == 0 || nv > 1 << 16 || ng > 1 << 16 {
        return Err(ProcessError::BadParameter(format!(
            "2D histogram bins {nv}×{ng}: each axis needs 1..=65536 bins"
        )));
    }
    let field = GradientField::new(vol, opts.spacing)?;
    let (vmin, vmax) = match opts.value_range {
        Some(r) => {
            check_range("value", r)?;
            r
        }
        None => finite_min_max(vol.data()).unwrap_or((0.0, 0.0)),
    };
    let (gmin, gmax) = match opts.grad_range {
        Some(r) => {
            check_range("gradient", r)?;
            r
        }
        None => (0.0, max_gradient_magnitude(vol, opts.spacing)?),
    };
    let cells = nv * ng;
    let (slot_out, slot_nf) = (cells, cells + 1);
    let wide = matches!(T::TYPE, VoxelType::F64 | VoxelType::I32 | VoxelType::U32);
    // Degenerate ranges: every in-range sample maps to t = 0.
    let vscale = if vmax > vmin {
        (nv as f64 / (vmax - vmin)) as f32
    } else {
        0.0
    };
    let gscale = if gmax > gmin {
        (ng as f64 / (gmax - gmin)) as f32
    } else {
        0.0
    };
    let (vwidth, gwidth) = ((vmax - vmin) as f32, (gmax - gmin) as f32);
    let (vmin32, gmin32) = (vmin as f32, gmin as f32);
    let d = vol.dims();
    let nx = d.x as usize;
    let ny = d.y as usize;

    let counts = (0..d.z)
        .into_par_iter()
        .fold(
            || {
                (
                    vec![0u64; cells + 2],
                    GradRow::new(nx),
                    vec![0f32; nx],
                    vec![0u32; nx],
                )
            },
            |(mut counts, mut g, mut mag, mut idx), z| {
                for y in 0..ny {
                    field.grad_row(y, z, &mut g);
                    magnitude_row(&g, &mut mag);
                    let row = field.row(y, z);
                    for ((i, &v), &m) in idx.iter_mut().zip(row).zip(&mag) {
                        let dv = if wide {
                            (v.to_f64() - vmin) as f32
                        } else {
                            v.to_f64() as f32 - vmin32
                        };
                        let dg = m - gmin32;
                        let inside = dv >= 0.0 && dv <= vwidth && dg >= 0.0 && dg <= gwidth;
                        let vb = ((dv * vscale) as u32).min(nv as u32 - 1);
                        let gb = ((dg * gscale) as u32).min(ng as u32 - 1);
                        let finite = !v.is_non_finite() && m.is_finite();
                        *i = if !finite {
                            slot_nf as u32
                        } else if inside {
                            gb * nv as u32 + vb
                        } else {
                            slot_out as u32
                        };
                    }
                    for &i in idx.iter() {
                        counts[i as usize] += 1;
                    }
                }
                (counts, g, mag, idx)
            },
        )
        .map(|t| t.0)
        .reduce(
            || vec![0u64; cells + 2],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    *x += y;
                }
                a
            },
        );
    let outside = counts[slot_out];
    let non_finite = counts[slot_nf];
    let mut counts = counts;
    counts.truncate(cells);
    Ok(Histogram2d {
        value_min: vmin,
        value_max: vmax,
        grad_min: gmin,
        grad_max: gmax,
        value_bins: nv,
        grad_bins: ng,
        counts,
        outside,
        non_finite,
    })
}
