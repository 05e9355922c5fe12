//! The first transfer function of a dataset, computed from its data: what a new scene (the
//! server's) and `voltile render` without `--tf` show, so both give the same first picture.
//!
//! The rules, in order:
//! - **Hounsfield units** (the value range runs from air, −1000 or scanner padding down to
//!   −3024, to at least bone-like values; [`looks_like_hounsfield`]): the `ct` preset (skin
//!   surface faint, bone opaque) in HU, with shading.
//! - **Signed data centred on zero** (seismic amplitudes, waves): both tails opaque (blue
//!   negative, red positive), from the 85th to the 99.5th percentile of |v| (from the stored
//!   histogram), the middle transparent.
//! - **Anything else**: a percentile window of the stored histogram: opacity rises from the
//!   80th to the 99.5th percentile on the side away from the histogram's mode (the background),
//!   colours from a sequential map over the 1st..99.5th percentiles; plus **boundary emphasis**
//!   in the manner of Kindlmann & Durkin's semi-automatic transfer functions (1998): from the
//!   value × gradient-magnitude histogram of a coarse level, the mean gradient magnitude of each
//!   value bin; values where it peaks lie between materials (a boundary's middle value has the
//!   largest gradient across it), and each such peak gets an opacity tent centred on it.
//!
//! Opacities are then scaled down, if needed, so that a ray through the volume's mean extent
//! accumulates an optical depth of about [`TARGET_DEPTH`] on average: dense data give a
//! translucent cloud with its boundaries and high values picked out, not a solid or foggy
//! cube.

use crate::selection::{ReadLevel, Selection};
use voltile_core::Histogram;
use voltile_core::tf::{ControlPoint, Preset, TransferFunction, looks_like_hounsfield};
use voltile_process::{Hist2dOptions, Histogram2d};
use voltile_store::Dataset;

/// The mean optical depth (Σ per-voxel opacity along the mean extent) the generic rules aim
/// at, at most.
pub const TARGET_DEPTH: f64 = 2.5;

/// Bytes of a coarse level read for the gradient histogram (the finest level under this).
const GRADIENT_LEVEL_BYTES: u64 = 8 << 20;

/// Which rule made a first look.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FirstLookRule {
    /// CT in Hounsfield units: the `ct` preset.
    Hounsfield,
    /// Signed data around zero: both tails.
    Signed,
    /// A percentile window, with boundary tents where the gradient histogram found boundaries.
    Window { boundaries: usize },
    /// No usable histogram (one value, or none): grayscale over the range.
    Flat,
}

/// A dataset's first transfer function and whether to shade it.
#[derive(Debug, Clone, PartialEq)]
pub struct FirstLook {
    pub tf: TransferFunction,
    pub shading: bool,
    pub rule: FirstLookRule,
}

/// The first look of a stored dataset, from its stored histogram and (for the generic rule) the
/// gradient histogram of its finest level under 8 MiB, time step 0. Never fails: when the
/// gradient histogram cannot be made, the window is used without boundary tents.
pub fn first_look(ds: &Dataset) -> FirstLook {
    let info = ds.info();
    let (lo, hi) = info.value_range;
    let grads = if looks_like_hounsfield(lo, hi) {
        None
    } else {
        gradient_histogram(ds)
    };
    let d = info.dims.to_array();
    let extent = (d[0] + d[1] + d[2]) as f64 / 3.0;
    compose(&info.histogram, grads.as_ref(), extent)
}

fn gradient_histogram(ds: &Dataset) -> Option<Histogram2d> {
    let info = ds.info();
    let sel = Selection::resolve(info, ReadLevel::Auto, Some(0), None, GRADIENT_LEVEL_BYTES)
        .map_err(|e| tracing::debug!("first look of {}: no gradient level: {e}", info.name))
        .ok()?;
    let opts = Hist2dOptions {
        value_bins: 128,
        grad_bins: 64,
        value_range: Some((info.stats.min, info.stats.max)),
        grad_range: None,
        ..Hist2dOptions::default()
    };
    crate::histogram_2d(ds, &sel, &opts, GRADIENT_LEVEL_BYTES)
        .map_err(|e| tracing::debug!("first look of {}: gradient histogram: {e}", info.name))
        .ok()
}

/// The first look from a value histogram, an optional value × gradient-magnitude histogram
/// over the same value range, and the mean extent of the volume in (level-0) voxels.
pub fn compose(hist: &Histogram, grads: Option<&Histogram2d>, extent: f64) -> FirstLook {
    let (lo, hi) = (hist.min, hist.max);
    let total: u64 = hist.counts.iter().sum();
    if !(lo.is_finite() && hi.is_finite() && hi > lo) || total == 0 {
        let lo = if lo.is_finite() { lo } else { 0.0 };
        return FirstLook {
            tf: TransferFunction::preset(Preset::Grayscale, [lo, lo + 1.0]),
            shading: false,
            rule: FirstLookRule::Flat,
        };
    }
    let domain = [lo, hi];
    if looks_like_hounsfield(lo, hi) {
        return FirstLook {
            tf: TransferFunction::preset(Preset::CtBoneSkin, domain),
            shading: true,
            rule: FirstLookRule::Hounsfield,
        };
    }
    let q = |p: f64| percentile(hist, p);
    let median = q(0.5);
    let range = hi - lo;
    let signed = lo < 0.0
        && hi > 0.0
        && median.abs() < 0.1 * range
        && lo.abs().min(hi) > 0.25 * lo.abs().max(hi);
    let (pieces, colour, rule): (Vec<Piece>, Colours, FirstLookRule) = if signed {
        let (a0, a1) = (abs_percentile(hist, 0.85), abs_percentile(hist, 0.995));
        let a1 = a1.max(a0 + 1e-9 * range);
        let pieces = vec![
            Piece::Ramp {
                from: -a0,
                to: -a1,
                alpha: 0.8,
            },
            Piece::Ramp {
                from: a0,
                to: a1,
                alpha: 0.8,
            },
        ];
        let colour = move |v: f64| {
            let t = (v.abs() / a1).min(1.0) as f32;
            let far = if v < 0.0 {
                [0.1, 0.3, 0.9]
            } else {
                [0.9, 0.15, 0.1]
            };
            mix3([0.95, 0.95, 0.95], far, t)
        };
        (pieces, Box::new(colour), FirstLookRule::Signed)
    } else {
        let mode = mode_value(hist);
        let (c0, c1) = (q(0.01), q(0.995).max(q(0.01) + 1e-9 * range));
        // Opacity rises away from the background (the mode) towards the far tail.
        let high_side = mode <= 0.5 * (c0 + c1);
        let ramp = if high_side {
            let from = q(0.8).max(mode + 0.02 * range).min(c1);
            Piece::Ramp {
                from,
                to: c1,
                alpha: 0.6,
            }
        } else {
            let to = c0;
            let from = q(0.2).min(mode - 0.02 * range).max(to);
            Piece::Ramp {
                from,
                to,
                alpha: 0.6,
            }
        };
        let mut pieces = vec![ramp];
        let found = grads.map(|g| boundaries(g, mode)).unwrap_or_default();
        let n = found.len();
        for (i, b) in found.iter().enumerate() {
            // Outer boundaries (nearer the background) fainter than inner ones.
            let rank = if n > 1 {
                i as f64 / (n - 1) as f64
            } else {
                1.0
            };
            let rank = if high_side { rank } else { 1.0 - rank };
            pieces.push(Piece::Tent {
                centre: b.centre,
                half: b.half,
                alpha: (0.25 + 0.5 * rank) as f32,
            });
        }
        let colour = move |v: f64| sequential(((v - c0) / (c1 - c0)).clamp(0.0, 1.0));
        (
            pieces,
            Box::new(colour),
            FirstLookRule::Window { boundaries: n },
        )
    };
    // Breakpoints: the domain's ends, every piece's corners, and a few points for the colours.
    let mut at: Vec<f64> = vec![lo, hi];
    for p in &pieces {
        at.extend(p.corners());
    }
    at.extend((1..8).map(|i| lo + range * i as f64 / 8.0));
    at.retain(|v| *v >= lo && *v <= hi);
    at.sort_by(f64::total_cmp);
    at.dedup_by(|a, b| (*a - *b).abs() <= 1e-9 * range);
    let alpha = |v: f64| pieces.iter().map(|p| p.at(v)).fold(0.0f32, f32::max);
    // Mean opacity per voxel, from the histogram's bin centres, times the extent.
    let bins = hist.counts.len();
    let mean_alpha: f64 = hist
        .counts
        .iter()
        .enumerate()
        .map(|(i, &c)| c as f64 * alpha(lo + range * (i as f64 + 0.5) / bins as f64) as f64)
        .sum::<f64>()
        / total as f64;
    let depth = mean_alpha * extent.max(1.0);
    let scale = if depth > TARGET_DEPTH {
        (TARGET_DEPTH / depth) as f32
    } else {
        1.0
    };
    let points = at
        .iter()
        .map(|&v| {
            let c = colour(v);
            ControlPoint {
                value: v,
                rgba: [c[0], c[1], c[2], (alpha(v) * scale).clamp(0.0, 1.0)],
            }
        })
        .collect();
    let mut tf = TransferFunction::from_points(domain, points);
    tf.name = "first look".into();
    FirstLook {
        tf,
        shading: false,
        rule,
    }
}

/// A colour map: value → RGB.
type Colours = Box<dyn Fn(f64) -> [f32; 3]>;

/// One part of an opacity curve.
enum Piece {
    /// 0 at `from`, rising linearly to `alpha` at `to` and staying there beyond it (either
    /// direction).
    Ramp { from: f64, to: f64, alpha: f32 },
    /// 0 outside `centre ± half`, `alpha` at the centre.
    Tent { centre: f64, half: f64, alpha: f32 },
}

impl Piece {
    fn at(&self, v: f64) -> f32 {
        match *self {
            Piece::Ramp { from, to, alpha } => {
                let t = if to == from {
                    if v >= from { 1.0 } else { 0.0 }
                } else {
                    ((v - from) / (to - from)).clamp(0.0, 1.0)
                };
                alpha * t as f32
            }
            Piece::Tent {
                centre,
                half,
                alpha,
            } => alpha * (1.0 - ((v - centre).abs() / half).min(1.0)) as f32,
        }
    }
    fn corners(&self) -> Vec<f64> {
        match *self {
            Piece::Ramp { from, to, .. } => vec![from, to],
            Piece::Tent { centre, half, .. } => vec![centre - half, centre, centre + half],
        }
    }
}

/// A boundary found in the gradient histogram: its middle value and the half-width of its
/// opacity tent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Boundary {
    pub centre: f64,
    pub half: f64,
}

/// Kindlmann & Durkin's boundary emphasis, from the mean gradient magnitude g(v) of each value
/// bin: runs of bins where g (smoothed over three bins) is at least 40 % of its maximum are
/// boundaries; each one's middle value is the g-weighted centroid of its run and its tent's
/// half-width half the run's width (at least 1.5 bins). Runs that hold the background value
/// (`mode`) are not boundaries. At most three, the strongest, sorted by value.
pub fn boundaries(h: &Histogram2d, mode: f64) -> Vec<Boundary> {
    let (nv, ng) = (h.value_bins, h.grad_bins);
    if nv < 3
        || ng == 0
        || h.counts.len() != nv * ng
        || h.value_max.partial_cmp(&h.value_min) != Some(std::cmp::Ordering::Greater)
    {
        return Vec::new();
    }
    let gstep = (h.grad_max - h.grad_min) / ng as f64;
    let mut count = vec![0u64; nv];
    let mut gsum = vec![0.0f64; nv];
    for g in 0..ng {
        let gm = h.grad_min + (g as f64 + 0.5) * gstep;
        for v in 0..nv {
            let c = h.counts[g * nv + v];
            count[v] += c;
            gsum[v] += c as f64 * gm;
        }
    }
    let total: u64 = count.iter().sum();
    let min_count = (total as f64 * 1e-5).max(1.0);
    let mean: Vec<f64> = (0..nv)
        .map(|v| {
            if (count[v] as f64) < min_count {
                0.0
            } else {
                gsum[v] / count[v] as f64
            }
        })
        .collect();
    let smooth: Vec<f64> = (0..nv)
        .map(|v| {
            let a = mean[v.saturating_sub(1)];
            let c = mean[(v + 1).min(nv - 1)];
            0.25 * a + 0.5 * mean[v] + 0.25 * c
        })
        .collect();
    let top = smooth.iter().cloned().fold(0.0f64, f64::max);
    if top.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Vec::new();
    }
    let vstep = (h.value_max - h.value_min) / nv as f64;
    let centre_of = |v: f64| h.value_min + (v + 0.5) * vstep;
    let mode_bin = ((mode - h.value_min) / vstep).floor();
    let mut found: Vec<(f64, Boundary)> = Vec::new();
    let mut v = 0;
    while v < nv {
        if smooth[v] < 0.4 * top {
            v += 1;
            continue;
        }
        let start = v;
        while v < nv && smooth[v] >= 0.4 * top {
            v += 1;
        }
        let end = v; // exclusive
        if (start as f64..end as f64).contains(&mode_bin) {
            continue;
        }
        let w: f64 = (start..end).map(|i| smooth[i]).sum();
        let c = (start..end).map(|i| smooth[i] * i as f64).sum::<f64>() / w;
        let strength = (start..end).map(|i| smooth[i]).fold(0.0, f64::max);
        found.push((
            strength,
            Boundary {
                centre: centre_of(c),
                half: (0.5 * (end - start) as f64).max(1.5) * vstep,
            },
        ));
    }
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    found.truncate(3);
    let mut out: Vec<Boundary> = found.into_iter().map(|(_, b)| b).collect();
    out.sort_by(|a, b| a.centre.total_cmp(&b.centre));
    out
}

/// The value below which a fraction `p` of the histogram's samples lie (linear within a bin).
pub fn percentile(h: &Histogram, p: f64) -> f64 {
    let total: u64 = h.counts.iter().sum();
    let n = h.counts.len();
    if total == 0 || n == 0 {
        return h.min;
    }
    let want = p.clamp(0.0, 1.0) * total as f64;
    let w = (h.max - h.min) / n as f64;
    let mut acc = 0.0;
    for (i, &c) in h.counts.iter().enumerate() {
        let next = acc + c as f64;
        if next >= want && c > 0 {
            let f = ((want - acc) / c as f64).clamp(0.0, 1.0);
            return h.min + (i as f64 + f) * w;
        }
        acc = next;
    }
    h.max
}

/// [`percentile`] of |v|, from the same histogram folded at zero (bin centres).
fn abs_percentile(h: &Histogram, p: f64) -> f64 {
    let n = h.counts.len();
    let w = (h.max - h.min) / n as f64;
    let mut vals: Vec<(f64, u64)> = h
        .counts
        .iter()
        .enumerate()
        .filter(|(_, c)| **c > 0)
        .map(|(i, &c)| ((h.min + (i as f64 + 0.5) * w).abs(), c))
        .collect();
    vals.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: u64 = vals.iter().map(|x| x.1).sum();
    let want = p.clamp(0.0, 1.0) * total as f64;
    let mut acc = 0.0;
    for (v, c) in &vals {
        acc += *c as f64;
        if acc >= want {
            return *v;
        }
    }
    vals.last().map(|x| x.0).unwrap_or(0.0)
}

/// The centre of the histogram's fullest bin.
fn mode_value(h: &Histogram) -> f64 {
    let n = h.counts.len();
    let (i, _) = h
        .counts
        .iter()
        .enumerate()
        .max_by_key(|(_, c)| **c)
        .unwrap_or((0, &0));
    h.min + (i as f64 + 0.5) * (h.max - h.min) / n as f64
}

fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t)
}

/// A sequential colour map for t in [0, 1]: deep blue, teal, gold, near white.
fn sequential(t: f64) -> [f32; 3] {
    const STOPS: [[f32; 3]; 4] = [
        [0.2, 0.3, 0.75],
        [0.15, 0.65, 0.7],
        [0.95, 0.78, 0.3],
        [1.0, 0.97, 0.9],
    ];
    let x = (t.clamp(0.0, 1.0) * 3.0) as f32;
    let i = (x as usize).min(2);
    mix3(STOPS[i], STOPS[i + 1], x - i as f32)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn hist(min: f64, max: f64, f: impl Fn(f64) -> u64) -> Histogram {
        let mut h = Histogram::new(256, min, max);
        for (i, c) in h.counts.iter_mut().enumerate() {
            *c = f(min + (i as f64 + 0.5) * (max - min) / 256.0);
        }
        h
    }

    #[test]
    fn percentiles_of_a_flat_histogram_are_linear() {
        let h = hist(0.0, 256.0, |_| 10);
        assert!((percentile(&h, 0.5) - 128.0).abs() < 1e-9);
        assert!((percentile(&h, 0.25) - 64.0).abs() < 1e-9);
        assert_eq!(percentile(&h, 0.0), 0.0);
        assert!((percentile(&h, 1.0) - 256.0).abs() < 1e-9);
    }

    #[test]
    fn hounsfield_ranges_get_the_ct_preset_and_others_do_not() {
        let ct = compose(&hist(-1024.0, 3071.0, |_| 5), None, 64.0);
        assert_eq!(ct.rule, FirstLookRule::Hounsfield);
        assert!(ct.shading);
        let u8s = compose(
            &hist(0.0, 255.0, |v| if v < 20.0 { 100 } else { 5 }),
            None,
            64.0,
        );
        assert_eq!(u8s.rule, FirstLookRule::Window { boundaries: 0 });
        // The background (the mode, at 0..20) is transparent, the high tail opaque.
        assert_eq!(u8s.tf.eval_1d(5.0)[3], 0.0);
        assert!(u8s.tf.eval_1d(254.0)[3] > 0.05);
        let flat = compose(&hist(3.0, 3.0, |_| 0), None, 64.0);
        assert_eq!(flat.rule, FirstLookRule::Flat);
        flat.tf.clone().validate().unwrap();
    }

    #[test]
    fn signed_data_show_both_tails() {
        // A Laplacian-like amplitude distribution around zero.
        let h = hist(-1.0, 1.0, |v| {
            (1000.0 * (-(v.abs()) * 8.0).exp()) as u64 + 1
        });
        let fl = compose(&h, None, 64.0);
        assert_eq!(fl.rule, FirstLookRule::Signed);
        let tf = &fl.tf;
        assert_eq!(tf.eval_1d(0.0)[3], 0.0);
        assert!(tf.eval_1d(0.9)[3] > 0.0 && tf.eval_1d(-0.9)[3] > 0.0);
        assert!(tf.eval_1d(-0.9)[2] > tf.eval_1d(-0.9)[0], "negative blue");
        assert!(tf.eval_1d(0.9)[0] > tf.eval_1d(0.9)[2], "positive red");
    }

    #[test]
    fn dense_data_are_scaled_to_the_target_depth() {
        // Every value equally common: the plain window would give a depth far above the target.
        let h = hist(0.0, 1.0, |_| 100);
        let fl = compose(&h, None, 256.0);
        let lut = fl.tf.rasterize_1d(256);
        let mean: f64 = lut.rgba.iter().map(|c| c[3] as f64).sum::<f64>() / 256.0;
        assert!(
            (mean * 256.0 - TARGET_DEPTH).abs() < 0.3,
            "{}",
            mean * 256.0
        );
    }

    /// A value × gradient histogram of three materials (0, 100, 200) with blurred boundaries
    /// between them: the two boundaries are found at their middle values (50, 150).
    #[test]
    fn boundaries_sit_between_materials() {
        let (nv, ng) = (128usize, 64usize);
        let mut h = Histogram2d {
            value_min: 0.0,
            value_max: 256.0,
            grad_min: 0.0,
            grad_max: 64.0,
            value_bins: nv,
            grad_bins: ng,
            counts: vec![0; nv * ng],
            outside: 0,
            non_finite: 0,
        };
        for v in 0..nv {
            let val = (v as f64 + 0.5) * 2.0;
            // Across a blurred step from a to b, the gradient is highest at the middle value.
            let bump = |a: f64, b: f64| {
                if val > a && val < b {
                    let u = (val - a) / (b - a);
                    (4.0 * u * (1.0 - u)) * 40.0
                } else {
                    0.0
                }
            };
            let g = bump(0.0, 100.0).max(bump(100.0, 200.0));
            let gi = ((g / 1.0) as usize).min(ng - 1);
            let plateau = [0.0, 100.0, 200.0].iter().any(|m| (val - m).abs() < 3.0);
            h.counts[gi * nv + v] += if plateau { 10000 } else { 50 };
        }
        let b = boundaries(&h, 0.0);
        assert_eq!(b.len(), 2, "{b:?}");
        assert!((b[0].centre - 50.0).abs() < 6.0, "{b:?}");
        assert!((b[1].centre - 150.0).abs() < 6.0, "{b:?}");
    }
}
