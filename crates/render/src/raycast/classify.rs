//! Classification: what the transfer function makes of the data, per volume and frame. The
//! lookup tables the marching loops read ([`Lut`]: premultiplied, opacity-corrected for the
//! volume's step, 1D or value × gradient magnitude, with a sparse max-alpha table), the
//! specular table, and which macro cells can contribute ([`Prep::class`], a Chebyshev distance
//! field cached in the volume by the table's alpha support or the isovalue) and the busy cells'
//! world box.

use crate::scene::{RenderMode, Scene};
use crate::volume::{MACRO_CELL, RenderVolume, fclamp, round_index};
use rayon::prelude::*;
use std::hash::{Hash, Hasher};
use voltile_core::camera::Vec3;
use voltile_core::tf::opacity_correct;

/// Entries of the renderer's 1D lookup table (finer than the 256 of the model so that nearest
/// lookup after trilinear interpolation shows no banding).
const LUT_N: usize = 1024;
/// Values × gradient magnitudes of the 2D table.
const LUT2_N: usize = 256;

/// Entries of the specular table x^shininess, x in [0, 1].
pub(super) const SPEC_N: usize = 512;

/// Lookup table in the form the hot loop wants: premultiplied RGBA, opacity already corrected
/// for the volume's step.
pub(crate) struct Lut {
    pub d0: f32,
    pub scale: f32,
    pub n: usize,
    /// `n − 1` as a float (upper clamp of scaled values).
    pub top: f32,
    /// Premultiplied, corrected (1D: n entries; 2D: n × n, row = gradient magnitude).
    pub rgba: Vec<[f32; 4]>,
    /// Straight colour, uncorrected alpha (1D), for cut faces, slices, MIP and isosurfaces.
    pub straight: Vec<[f32; 4]>,
    /// 2D: gradient magnitude → row scale.
    pub gscale: Option<f32>,
    /// Sparse table of max alpha over index ranges (for empty-space tests), level-major.
    max_alpha: Vec<Vec<f32>>,
}

impl Lut {
    pub(super) fn new(tf: &voltile_core::TransferFunction, exponent: f64) -> Lut {
        let two_d = tf.is_2d();
        let n = if two_d { LUT2_N } else { LUT_N };
        let d0 = tf.domain[0] as f32;
        let scale = ((n - 1) as f64 / (tf.domain[1] - tf.domain[0])) as f32;
        let correct = |c: [f32; 4]| {
            let a = opacity_correct(c[3], 1.0, 1.0 / exponent);
            [c[0] * a, c[1] * a, c[2] * a, a]
        };
        // Straight colours for cut faces, slices, MIP and isosurfaces: the strongest colour a
        // value can take over all gradient magnitudes (the 1D layer alone for 1D functions).
        let straight = tf.rasterize_1d_max(n, n).rgba;
        let (rgba, gscale, alpha_max) = if two_d {
            let l2 = tf.rasterize_2d(n, n);
            let m = tf.rasterize_1d_max(n, n);
            let g = ((n - 1) as f64 / tf.gradient_max) as f32;
            (
                l2.rgba.into_iter().map(correct).collect(),
                Some(g),
                m.rgba.iter().map(|c| c[3]).collect::<Vec<_>>(),
            )
        } else {
            let rgba: Vec<[f32; 4]> = straight.iter().copied().map(correct).collect();
            let am = rgba.iter().map(|c| c[3]).collect();
            (rgba, None, am)
        };
        // Sparse table: level j holds max over [i, i + 2^j).
        let mut max_alpha = vec![alpha_max];
        let mut w = 1;
        while 2 * w <= n {
            let prev = &max_alpha[max_alpha.len() - 1];
            let next: Vec<f32> = (0..=n - 2 * w).map(|i| prev[i].max(prev[i + w])).collect();
            max_alpha.push(next);
            w *= 2;
        }
        Lut {
            d0,
            scale,
            n,
            top: (n - 1) as f32,
            rgba,
            straight,
            gscale,
            max_alpha,
        }
    }

    fn domain_bits(&self) -> (u32, u32) {
        (self.d0.to_bits(), self.scale.to_bits())
    }

    /// LUT index of a value (nearest; below the domain → 0, above → n − 1, NaN → 0).
    #[inline(always)]
    pub fn index(&self, v: f32) -> usize {
        // NaN → 0 and negatives → 0 through the clamp; rounding by the magic constant (ties to
        // even) instead of a saturating float → int conversion.
        round_index(fclamp((v - self.d0) * self.scale, self.top)).min(self.n - 1)
    }

    /// Max (corrected) alpha over values in `[lo, hi]`.
    fn max_alpha(&self, lo: f32, hi: f32) -> f32 {
        if lo > hi {
            return 0.0;
        }
        let (a, b) = (self.index(lo), self.index(hi));
        let len = b - a + 1;
        let j = (usize::BITS - 1 - len.leading_zeros()) as usize;
        let t = &self.max_alpha[j];
        t[a].max(t[b + 1 - (1 << j)])
    }
}

/// Per-volume state of one frame.
pub(crate) struct Prep<'a> {
    pub vol: &'a RenderVolume,
    pub dt: f32,
    pub lut: Lut,
    /// Per macro cell: Chebyshev distance (in cells) to the nearest cell that can contribute for
    /// the current transfer function / mode; 0 = sample it.
    pub class: std::sync::Arc<crate::volume::Classification>,
    pub cells_n: [usize; 3],
    /// World-space spacing, for gradients → normals.
    pub inv_spacing: [f32; 3],
    /// x^shininess for x = i / SPEC_N.
    pub spec: Box<[f32; SPEC_N + 1]>,
    /// World box outside which every sample lies in a cell that need not be sampled (the busy
    /// cells' bounding box plus half a voxel, reaching the volume's faces where the busy cells
    /// touch them); `None` when no cell needs sampling.
    pub busy_box: Option<(Vec3, Vec3)>,
}

pub(super) fn prepare<'a>(vol: &'a RenderVolume, scene: &Scene, unit: f64) -> Prep<'a> {
    let s = &scene.settings;
    let spv = s.quality.samples_per_voxel.clamp(0.05, 64.0) as f64;
    let dt = vol.min_spacing() / spv;
    let lut = Lut::new(&s.tf, dt / unit);
    let cells = vol.cells();
    // Which cells can contribute depends only on where the table's alpha is non-zero (not on the
    // opacity correction), or on the isovalue: that is the cache key.
    let mut h = std::hash::DefaultHasher::new();
    match s.mode {
        RenderMode::Composite => {
            0u8.hash(&mut h);
            lut.domain_bits().hash(&mut h);
            for a in &lut.max_alpha[0] {
                (*a > 0.0).hash(&mut h);
            }
        }
        RenderMode::Mip => 1u8.hash(&mut h),
        RenderMode::Isosurface { value } => {
            2u8.hash(&mut h);
            value.to_bits().hash(&mut h);
        }
    }
    let key = h.finish();
    let class = vol.classification(key, || {
        let busy: Vec<bool> = match s.mode {
            RenderMode::Composite => cells
                .minmax
                .par_iter()
                .map(|c| lut.max_alpha(c[0], c[1]) > 0.0)
                .collect(),
            RenderMode::Mip => cells.minmax.iter().map(|c| c[0] <= c[1]).collect(),
            RenderMode::Isosurface { value } => {
                let v = value as f32;
                cells
                    .minmax
                    .iter()
                    .map(|c| c[0] <= v && v <= c[1])
                    .collect()
            }
        };
        crate::volume::chebyshev_distance(&busy, cells.n)
    });
    let sp = vol.placement().spacing.to_array();
    let shin = s.shading.shininess.max(0.0);
    let spec = Box::new(std::array::from_fn(|i| {
        (i as f32 / SPEC_N as f32).powf(shin)
    }));
    let busy_box = class.busy.map(|(lo, hi)| {
        let n = vol.dims().to_array();
        let last = cells.n.map(|c| c - 1);
        // Continuous voxel coordinates (centres at integers) of the busy cells' footprint.
        let vlo: [f64; 3] = std::array::from_fn(|a| {
            if lo[a] == 0 {
                -0.5
            } else {
                (lo[a] * MACRO_CELL) as f64 - 0.5
            }
        });
        let vhi: [f64; 3] = std::array::from_fn(|a| {
            if hi[a] == last[a] {
                n[a] as f64 - 0.5
            } else {
                ((hi[a] + 1) * MACRO_CELL) as f64 + 0.5
            }
        });
        let (blo, bhi) = vol.bounds();
        let wlo = vol.voxel_to_world(vlo);
        let whi = vol.voxel_to_world(vhi);
        (
            std::array::from_fn(|a| wlo[a].max(blo[a])),
            std::array::from_fn(|a| whi[a].min(bhi[a])),
        )
    });
    Prep {
        busy_box,
        vol,
        dt: dt as f32,
        lut,
        class,
        cells_n: cells.n,
        inv_spacing: sp.map(|v| (1.0 / v) as f32),
        spec,
    }
}
