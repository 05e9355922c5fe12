//! The ray caster: per-frame preparation (opacity-corrected lookup tables, empty-cell flags for
//! the current transfer function), ray setup (volume boxes, clip planes, crop box, lens segments)
//! and the three marching loops (composite, MIP, isosurface), parallel over bands of pixels.
//!
//! Samples along a ray sit at `t = k · dt` from the ray origin (k integer), each volume with its own
//! `dt` (its smallest voxel edge / samples per voxel); a segment `[a, b)` takes the samples with
//! `a ≤ t < b`, so context and lens segments that meet at the lens box neither overlap nor leave a
//! gap. Every pixel is computed independently from its full-image position: the output is
//! deterministic and independent of tiling and thread count.

// NaN-aware comparisons (`!(a < b)`) are intended throughout.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod packet;

use crate::RenderError;
use crate::scene::{Frame, FrameStats, Light, RenderMode, Scene, View};
use crate::volume::{Grid, MACRO_CELL, RenderVolume, SampleValue, VolumeData, fclamp, round_index};
use rayon::prelude::*;
use std::hash::{Hash, Hasher};
use voltile_core::camera::{Basis, Vec3, dot, length, sub};
use voltile_core::tf::opacity_correct;

/// Entries of the renderer's 1D lookup table (finer than the 256 of the model so that nearest
/// lookup after trilinear interpolation shows no banding).
const LUT_N: usize = 1024;
/// Values × gradient magnitudes of the 2D table.
const LUT2_N: usize = 256;
/// Rows per parallel band.
const BAND: usize = 8;

/// Lookup table in the form the hot loop wants: premultiplied RGBA, opacity already corrected
/// for the volume's step.
pub(crate) struct Lut {
    pub d0: f32,
    pub scale: f32,
    pub n: usize,
    /// `n − 1` as a float (upper clamp of scaled values).
    top: f32,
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
    fn new(tf: &voltile_core::TransferFunction, exponent: f64) -> Lut {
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

fn prepare<'a>(vol: &'a RenderVolume, scene: &Scene, unit: f64) -> Prep<'a> {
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

/// A ray in one volume's continuous voxel coordinates, per unit of world distance.
#[derive(Clone, Copy)]
pub(crate) struct VoxRay {
    pub o: [f32; 3],
    pub d: [f32; 3],
    pub inv_d: [f32; 3],
}

impl VoxRay {
    fn new(vol: &RenderVolume, o: Vec3, d: Vec3) -> VoxRay {
        let c = vol.world_to_voxel(o);
        let s = vol.placement().spacing.to_array();
        let dv: [f64; 3] = std::array::from_fn(|a| d[a] / s[a]);
        VoxRay {
            o: c.map(|v| v as f32),
            d: dv.map(|v| v as f32),
            inv_d: dv.map(|v| {
                if v != 0.0 {
                    (1.0 / v) as f32
                } else {
                    f32::INFINITY
                }
            }),
        }
    }
    #[inline(always)]
    fn at(&self, t: f32) -> [f32; 3] {
        [
            self.o[0] + self.d[0] * t,
            self.o[1] + self.d[1] * t,
            self.o[2] + self.d[2] * t,
        ]
    }
}

/// What a marching loop does at each sample.
trait Marcher {
    /// 0 when the cell must be sampled; otherwise the Chebyshev radius (in cells) of an empty
    /// cube around it that the ray may jump across.
    fn skip(&self, cell: usize) -> u8;
    /// For a cell that must be sampled: the Chebyshev radius (in cells) of a cube around it
    /// that must be sampled throughout (0 or 1: none).
    #[inline(always)]
    fn inside(&self, _cell: usize) -> u8 {
        0
    }
    /// Processes the sample at `t` (coordinates already clamped). False stops the ray.
    fn visit(&mut self, t: f32, c: [f32; 3]) -> bool;
    /// Visits the samples `t = k·dt` from `k` while `t < tend`; returns the next `k` and false
    /// when the ray stopped.
    #[inline(always)]
    fn run(&mut self, ray: &VoxRay, cmax: [f32; 3], dt: f32, k: f32, tend: f32) -> (f32, bool) {
        run_visits(self, ray, cmax, dt, k, tend)
    }
}

/// The sample run of [`Marcher::run`] through [`Marcher::visit`].
#[inline(always)]
fn run_visits<M: Marcher + ?Sized>(
    m: &mut M,
    ray: &VoxRay,
    cmax: [f32; 3],
    dt: f32,
    mut k: f32,
    tend: f32,
) -> (f32, bool) {
    let mut t = k * dt;
    while t < tend {
        if !m.visit(t, clamp3(ray.at(t), cmax)) {
            return (k, false);
        }
        k += 1.0;
        t = k * dt;
    }
    (k, true)
}

/// Empty cells at least this far (Chebyshev, in cells) from data are jumped over by
/// relocating past the whole empty cube; nearer ones are crossed by the DDA.
const JUMP_RADIUS: u8 = 3;
/// Sampled cells at least this far from any skippable cell are crossed as a whole cube.
const INSIDE_RADIUS: u8 = 2;

/// `x.ceil()` without a libm call (baseline x86-64 has no rounding instruction); |x| < 2³¹.
#[inline(always)]
pub(crate) fn fast_ceil(x: f32) -> f32 {
    let i = x as i32 as f32;
    if i < x { i + 1.0 } else { i }
}

/// Walks the samples `t = k·dt` in `[t0, t1)`. Empty macro cells are jumped over a whole empty
/// cube at a time (by the distance field); through non-empty cells the walk is an incremental
/// 3D DDA, so crossing a cell costs a few compares. Consecutive cells of one kind (to be sampled,
/// or empty near data) are merged into one stretch with a select for the axis choice, so one
/// sample run covers a whole stretch of data and the loop's branches change direction only
/// where the kind changes.
#[inline(always)]
fn traverse<M: Marcher>(
    p: &Prep,
    cmax: [f32; 3],
    ray: &VoxRay,
    t0: f32,
    t1: f32,
    m: &mut M,
) -> bool {
    let dt = p.dt;
    let inv_dt = 1.0 / dt;
    let g = [
        p.cells_n[0] as i32,
        p.cells_n[1] as i32,
        p.cells_n[2] as i32,
    ];
    let stride = [1usize, p.cells_n[0], p.cells_n[0] * p.cells_n[1]];
    let inv_cell = 1.0 / MACRO_CELL as f32;
    let cs = MACRO_CELL as f32;
    // Per axis: +1 / −1 / 0 step, the boundary offset (in cells) of the exit face, tDelta.
    let mut step = [0i32; 3];
    let mut tdelta = [f32::INFINITY; 3];
    for a in 0..3 {
        if ray.d[a] > 0.0 {
            step[a] = 1;
            tdelta[a] = cs * ray.inv_d[a];
        } else if ray.d[a] < 0.0 {
            step[a] = -1;
            tdelta[a] = -cs * ray.inv_d[a];
        }
    }
    // Signed cell-index step per axis.
    let dstride: [isize; 3] = std::array::from_fn(|a| step[a] as isize * stride[a] as isize);
    let mut k = fast_ceil(t0 * inv_dt);
    let mut last_locate = f32::NEG_INFINITY;
    'locate: loop {
        // Progress guarantee: rounding can put a sample on the far side of a cell face, so the
        // DDA may hand back the same sample it was located from; never locate twice at one k.
        if k <= last_locate {
            k = last_locate + 1.0;
        }
        last_locate = k;
        let mut t = k * dt;
        if !(t < t1) {
            return true;
        }
        let c = clamp3(ray.at(t), cmax);
        let mut ci = [
            ((c[0] * inv_cell) as i32).min(g[0] - 1),
            ((c[1] * inv_cell) as i32).min(g[1] - 1),
            ((c[2] * inv_cell) as i32).min(g[2] - 1),
        ];
        let mut cell = ci[0] as usize + stride[1] * ci[1] as usize + stride[2] * ci[2] as usize;
        let mut r = m.skip(cell);
        if r == 0 {
            let big = m.inside(cell);
            if big >= INSIDE_RADIUS {
                // Sample straight through the cube of cells [ci − R + 1, ci + R − 1], all of
                // which must be sampled, without stepping cell by cell.
                let rf = big as f32;
                let mut exit = f32::INFINITY;
                for a in 0..3 {
                    if step[a] > 0 {
                        exit = exit.min(((ci[a] as f32 + rf) * cs - ray.o[a]) * ray.inv_d[a]);
                    } else if step[a] < 0 {
                        exit = exit.min(((ci[a] as f32 + 1.0 - rf) * cs - ray.o[a]) * ray.inv_d[a]);
                    }
                }
                let (next_k, alive) = m.run(ray, cmax, dt, k, exit.min(t1));
                if !alive {
                    return false;
                }
                if next_k > k {
                    k = next_k;
                    continue 'locate;
                }
                // No sample before the cube's exit (rounding): step through by the DDA.
            }
        }
        if r >= JUMP_RADIUS {
            // Leave the empty cube of cells [ci − r + 1, ci + r].
            let rf = r as f32;
            let mut exit = f32::INFINITY;
            for a in 0..3 {
                if step[a] > 0 {
                    exit = exit.min(((ci[a] as f32 + rf) * cs - ray.o[a]) * ray.inv_d[a]);
                } else if step[a] < 0 {
                    exit = exit.min(((ci[a] as f32 + 1.0 - rf) * cs - ray.o[a]) * ray.inv_d[a]);
                }
            }
            k = (k + 1.0).max(fast_ceil(exit * inv_dt));
            continue 'locate;
        }
        // DDA from this cell.
        let mut tmax = [f32::INFINITY; 3];
        for a in 0..3 {
            if step[a] != 0 {
                let face = (ci[a] + (step[a] > 0) as i32) as f32 * cs;
                tmax[a] = (face - ray.o[a]) * ray.inv_d[a];
            }
        }
        loop {
            let tcell = tmax[0].min(tmax[1]).min(tmax[2]);
            if r == 0 {
                // Extend the run over the following cells that must be sampled too, so one
                // run covers a whole stretch of data instead of one cell (the per-cell loop
                // exits were the main source of mispredicted branches). The axis choice is
                // a select, not a branch.
                let mut end = tcell;
                while end < t1 {
                    let m01 = tmax[1] < tmax[0];
                    let t01 = if m01 { tmax[1] } else { tmax[0] };
                    let a = if tmax[2] < t01 { 2 } else { m01 as usize };
                    let next = ci[a] + step[a];
                    if next < 0 || next >= g[a] {
                        break;
                    }
                    let ncell = cell.wrapping_add_signed(dstride[a]);
                    if m.skip(ncell) != 0 {
                        break;
                    }
                    ci[a] = next;
                    tmax[a] += tdelta[a];
                    cell = ncell;
                    end = tmax[0].min(tmax[1]).min(tmax[2]);
                }
                let (next_k, alive) = m.run(ray, cmax, dt, k, end.min(t1));
                if !alive {
                    return false;
                }
                k = next_k;
                t = k * dt;
            } else {
                // An empty cell near data: cross it, and the empty cells near data after it,
                // without sampling (up to the next cell to sample or to jump from).
                let mut end = tcell;
                while end < t1 {
                    let m01 = tmax[1] < tmax[0];
                    let t01 = if m01 { tmax[1] } else { tmax[0] };
                    let a = if tmax[2] < t01 { 2 } else { m01 as usize };
                    let next = ci[a] + step[a];
                    if next < 0 || next >= g[a] {
                        break;
                    }
                    let ncell = cell.wrapping_add_signed(dstride[a]);
                    let nr = m.skip(ncell);
                    if nr == 0 || nr >= JUMP_RADIUS {
                        break;
                    }
                    ci[a] = next;
                    tmax[a] += tdelta[a];
                    cell = ncell;
                    r = nr;
                    end = tmax[0].min(tmax[1]).min(tmax[2]);
                }
                let tend = end.min(t1);
                if t < tend {
                    k = k.max(fast_ceil(tend * inv_dt));
                    t = k * dt;
                }
            }
            if !(t < t1) {
                return true;
            }
            // Step into the next cell along the axis whose face comes first.
            let a = if tmax[0] <= tmax[1] && tmax[0] <= tmax[2] {
                0
            } else if tmax[1] <= tmax[2] {
                1
            } else {
                2
            };
            let next = ci[a] + step[a];
            if next < 0 || next >= g[a] {
                // Past the last cell: the half-voxel border clamps into it; stay.
                tmax[a] = f32::INFINITY;
                continue;
            }
            ci[a] = next;
            tmax[a] += tdelta[a];
            cell = if step[a] > 0 {
                cell + stride[a]
            } else {
                cell - stride[a]
            };
            r = m.skip(cell);
            if r >= JUMP_RADIUS {
                // Jump across the empty cube around the cell just entered.
                let rf = r as f32;
                let mut exit = f32::INFINITY;
                for a in 0..3 {
                    if step[a] > 0 {
                        exit = exit.min(((ci[a] as f32 + rf) * cs - ray.o[a]) * ray.inv_d[a]);
                    } else if step[a] < 0 {
                        exit = exit.min(((ci[a] as f32 + 1.0 - rf) * cs - ray.o[a]) * ray.inv_d[a]);
                    }
                }
                k = k.max(fast_ceil(exit * inv_dt));
                continue 'locate;
            }
        }
    }
}

#[inline(always)]
fn clamp3(c: [f32; 3], cmax: [f32; 3]) -> [f32; 3] {
    [
        fclamp(c[0], cmax[0]),
        fclamp(c[1], cmax[1]),
        fclamp(c[2], cmax[2]),
    ]
}

/// Entries of the specular table x^shininess, x in [0, 1].
const SPEC_N: usize = 512;

/// Lighting constants of one ray.
#[derive(Clone, Copy)]
pub(crate) struct ShadeRay {
    pub ka: f32,
    pub kd: f32,
    pub ks: f32,
    /// Towards the light.
    pub l: [f32; 3],
    /// Half vector.
    pub h: [f32; 3],
}

impl ShadeRay {
    /// (diffuse factor incl. ambient, specular) for a world-space gradient; two-sided.
    #[inline(always)]
    fn light(&self, g: [f32; 3], spec: &[f32; SPEC_N + 1]) -> Option<(f32, f32)> {
        let len2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2];
        if !(len2 > 1e-12) {
            return None;
        }
        let inv = 1.0 / len2.sqrt();
        let ndl = ((g[0] * self.l[0] + g[1] * self.l[1] + g[2] * self.l[2]) * inv).abs();
        let ndh = ((g[0] * self.h[0] + g[1] * self.h[1] + g[2] * self.h[2]) * inv).abs();
        let si = ((ndh * SPEC_N as f32 + 0.5) as i32).clamp(0, SPEC_N as i32) as usize;
        Some((self.ka + self.kd * ndl, self.ks * spec[si]))
    }
}

struct Composite<'g, 'p, T, const TWO_D: bool, const SHADE: bool> {
    g: &'g Grid<'g, T>,
    p: &'p Prep<'p>,
    shade: ShadeRay,
    acc: [f32; 4],
    stop: f32,
    samples: u64,
    /// Probe: accumulated-opacity threshold and the t where it was passed.
    probe: f32,
    hit: Option<f32>,
}

impl<T: SampleValue, const TWO_D: bool, const SHADE: bool> Marcher
    for Composite<'_, '_, T, TWO_D, SHADE>
{
    #[inline(always)]
    fn skip(&self, cell: usize) -> u8 {
        self.p.class.dist[cell]
    }
    #[inline(always)]
    fn inside(&self, cell: usize) -> u8 {
        self.p.class.inside[cell]
    }
    #[inline(always)]
    fn run(&mut self, ray: &VoxRay, cmax: [f32; 3], dt: f32, k: f32, tend: f32) -> (f32, bool) {
        if TWO_D {
            return run_visits(self, ray, cmax, dt, k, tend);
        }
        // 1D: the whole run in locals, one exit test per sample (early termination and probe
        // threshold folded into one limit; a NaN limit stops at once, as before).
        let (g, lut) = (self.g, &self.p.lut);
        let rgba = &lut.rgba[..];
        let (stop, probe) = (self.stop, self.probe);
        let lim = if stop.is_nan() {
            f32::NEG_INFINITY
        } else {
            stop.min(probe)
        };
        let mut acc = self.acc;
        let mut k = k;
        let mut n = 0u32;
        let mut t = k * dt;
        let (shade, spec, is) = (self.shade, &*self.p.spec, self.p.inv_spacing);
        let mut alive = true;
        if !SHADE {
            // Two samples per iteration: both lookups are issued before the first composite,
            // so the latency of one sample's loads overlaps the other's.
            let comp = |acc: &mut [f32; 4], v: f32| {
                if T::IS_FLOAT && v.is_nan() {
                    return;
                }
                let s = rgba[lut.index(v)];
                let w = 1.0 - acc[3];
                acc[0] += w * s[0];
                acc[1] += w * s[1];
                acc[2] += w * s[2];
                acc[3] += w * s[3];
            };
            loop {
                let t2 = (k + 1.0) * dt;
                if !(t2 < tend) {
                    break;
                }
                let c1 = clamp3(ray.at(t), cmax);
                let c2 = clamp3(ray.at(t2), cmax);
                let v1 = g.sample_clamped(c1[0], c1[1], c1[2]);
                let v2 = g.sample_clamped(c2[0], c2[1], c2[2]);
                n += 1;
                comp(&mut acc, v1);
                if !(acc[3] < lim) {
                    if self.hit.is_none() && acc[3] >= probe {
                        self.hit = Some(t);
                    }
                    self.acc = acc;
                    self.samples += n as u64;
                    return (k + 1.0, false);
                }
                n += 1;
                comp(&mut acc, v2);
                if !(acc[3] < lim) {
                    if self.hit.is_none() && acc[3] >= probe {
                        self.hit = Some(t2);
                    }
                    self.acc = acc;
                    self.samples += n as u64;
                    return (k + 2.0, false);
                }
                k += 2.0;
                t = k * dt;
            }
        }
        while t < tend {
            let c = clamp3(ray.at(t), cmax);
            let (v, cell) = g.sample_cell(c[0], c[1], c[2]);
            n += 1;
            if !(T::IS_FLOAT && v.is_nan()) {
                let s = rgba[lut.index(v)];
                let mut rgb = [s[0], s[1], s[2]];
                if SHADE {
                    if s[3] <= 0.0 {
                        k += 1.0;
                        t = k * dt;
                        continue;
                    }
                    let gr = g.gradient_in(cell, c);
                    n += 4;
                    let gw = [gr[0] * is[0], gr[1] * is[1], gr[2] * is[2]];
                    if let Some((diff, sp)) = shade.light(gw, spec) {
                        let sp = sp * s[3];
                        rgb = [rgb[0] * diff + sp, rgb[1] * diff + sp, rgb[2] * diff + sp];
                    }
                }
                let w = 1.0 - acc[3];
                acc[0] += w * rgb[0];
                acc[1] += w * rgb[1];
                acc[2] += w * rgb[2];
                acc[3] += w * s[3];
                if !(acc[3] < lim) {
                    if self.hit.is_none() && acc[3] >= probe {
                        self.hit = Some(t);
                    }
                    alive = false;
                    k += 1.0;
                    break;
                }
            }
            k += 1.0;
            t = k * dt;
        }
        self.acc = acc;
        self.samples += n as u64;
        (k, alive)
    }
    #[inline(always)]
    fn visit(&mut self, t: f32, c: [f32; 3]) -> bool {
        let v = self.g.sample_clamped(c[0], c[1], c[2]);
        self.samples += 1;
        if T::IS_FLOAT && v.is_nan() {
            return true;
        }
        let lut = &self.p.lut;
        let vi = lut.index(v);
        let mut grad = [0.0f32; 3];
        let have_grad = TWO_D || SHADE;
        let s = if TWO_D {
            grad = self.g.gradient(c);
            self.samples += 4;
            let gm = (grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2]).sqrt();
            let gi = ((gm * lut.gscale.unwrap_or(0.0) + 0.5) as usize).min(lut.n - 1);
            lut.rgba[gi * lut.n + vi]
        } else {
            lut.rgba[vi]
        };
        // Unshaded 1D samples composite without a branch (a transparent sample adds nothing);
        // the data-dependent branch mispredicts a lot in thin, partly transparent structures.
        if (SHADE || TWO_D) && s[3] <= 0.0 {
            return true;
        }
        let mut rgb = [s[0], s[1], s[2]];
        if SHADE {
            if !TWO_D {
                grad = self.g.gradient(c);
                self.samples += 4;
            }
            let is = self.p.inv_spacing;
            let gw = [grad[0] * is[0], grad[1] * is[1], grad[2] * is[2]];
            if let Some((diff, spec)) = self.shade.light(gw, &self.p.spec) {
                let sp = spec * s[3];
                rgb = [rgb[0] * diff + sp, rgb[1] * diff + sp, rgb[2] * diff + sp];
            }
        }
        let _ = have_grad;
        let w = 1.0 - self.acc[3];
        self.acc[0] += w * rgb[0];
        self.acc[1] += w * rgb[1];
        self.acc[2] += w * rgb[2];
        self.acc[3] += w * s[3];
        if self.hit.is_none() && self.acc[3] >= self.probe {
            self.hit = Some(t);
            return false;
        }
        self.acc[3] < self.stop
    }
}

struct Mip<'g, 'p, T> {
    g: &'g Grid<'g, T>,
    p: &'p Prep<'p>,
    max: f32,
    t_max: f32,
    samples: u64,
}

impl<T: SampleValue> Marcher for Mip<'_, '_, T> {
    #[inline(always)]
    fn skip(&self, cell: usize) -> u8 {
        let d = self.p.class.dist[cell];
        if d == 0 && self.p.vol.cells().minmax[cell][1] <= self.max {
            1
        } else {
            d
        }
    }
    #[inline(always)]
    fn visit(&mut self, t: f32, c: [f32; 3]) -> bool {
        let v = self.g.sample_clamped(c[0], c[1], c[2]);
        self.samples += 1;
        if v > self.max {
            self.max = v;
            self.t_max = t;
        }
        true
    }
}

struct Iso<'g, 'p, T> {
    g: &'g Grid<'g, T>,
    p: &'p Prep<'p>,
    ray: VoxRay,
    iso: f32,
    prev: Option<(f32, f32)>,
    hit: Option<f32>,
    samples: u64,
}

impl<T: SampleValue> Marcher for Iso<'_, '_, T> {
    #[inline(always)]
    fn skip(&self, cell: usize) -> u8 {
        self.p.class.dist[cell]
    }
    #[inline(always)]
    fn visit(&mut self, t: f32, c: [f32; 3]) -> bool {
        let v = self.g.sample_clamped(c[0], c[1], c[2]);
        self.samples += 1;
        if v.is_nan() {
            self.prev = None;
            return true;
        }
        if let Some((pt, pv)) = self.prev
            && (pv < self.iso) != (v < self.iso)
        {
            // Bisection on [pt, t]. The two samples may lie far apart when the walk skipped
            // cells between them; those cells hold no crossing (their value range misses the
            // isovalue), so the crossing is still between the two samples: refine it to the
            // same precision as for neighbouring samples (a missed crossing was a hole).
            let (mut a, mut b) = (pt, t);
            let below_a = pv < self.iso;
            let mut iters = 8;
            let mut gap = t - pt;
            while gap > 1.5 * self.p.dt && iters < 24 {
                gap *= 0.5;
                iters += 1;
            }
            for _ in 0..iters {
                let m = 0.5 * (a + b);
                let vm = self.g.sample(self.ray.at(m));
                self.samples += 1;
                if (vm < self.iso) == below_a {
                    a = m;
                } else {
                    b = m;
                }
            }
            self.hit = Some(0.5 * (a + b));
            return false;
        }
        self.prev = Some((t, v));
        true
    }
}

/// A per-ray segment: which volume, `[t0, t1)`.
#[derive(Clone, Copy)]
struct Segment {
    vol: usize,
    t0: f64,
    t1: f64,
}

/// Up to three segments, without allocating.
#[derive(Default)]
struct Segs {
    s: [Option<Segment>; 3],
    n: usize,
}

impl Segs {
    fn push(&mut self, g: Segment) {
        if self.n < 3 {
            self.s[self.n] = Some(g);
            self.n += 1;
        }
    }
    fn len(&self) -> usize {
        self.n
    }
    fn is_empty(&self) -> bool {
        self.n == 0
    }
    fn iter(&self) -> impl Iterator<Item = &Segment> {
        self.s[..self.n].iter().flatten()
    }
    fn iter_mut(&mut self) -> impl Iterator<Item = &mut Segment> {
        self.s[..self.n].iter_mut().flatten()
    }
    fn retain(&mut self, f: impl Fn(&Segment) -> bool) {
        let mut out = Segs::default();
        for g in self.iter() {
            if f(g) {
                out.push(*g);
            }
        }
        *self = out;
    }
}

impl std::ops::Index<usize> for Segs {
    type Output = Segment;
    fn index(&self, i: usize) -> &Segment {
        self.s[i].as_ref().unwrap_or(&EMPTY_SEGMENT)
    }
}

const EMPTY_SEGMENT: Segment = Segment {
    vol: 0,
    t0: 0.0,
    t1: 0.0,
};

/// Ray–box slab test: `(t_enter, t_exit)` or `None`.
fn ray_box(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3) -> Option<(f64, f64)> {
    ray_box_axis(o, d, lo, hi).map(|(t0, t1, _)| (t0, t1))
}

/// [`ray_box`] with the reciprocals `inv` of the direction's components given (the same
/// operations).
#[inline(always)]
fn ray_box_inv(o: Vec3, d: Vec3, inv: Vec3, lo: Vec3, hi: Vec3) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for a in 0..3 {
        if d[a] == 0.0 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
        } else {
            let (mut ta, mut tb) = ((lo[a] - o[a]) * inv[a], (hi[a] - o[a]) * inv[a]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            if ta > t0 {
                t0 = ta;
            }
            t1 = t1.min(tb);
        }
    }
    (t0 < t1).then_some((t0, t1))
}

/// [`ray_box`] plus the axis of the entry face (3 when the ray starts inside every slab).
fn ray_box_axis(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3) -> Option<(f64, f64, usize)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut axis = 3;
    for a in 0..3 {
        if d[a] == 0.0 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
        } else {
            let inv = 1.0 / d[a];
            let (mut ta, mut tb) = ((lo[a] - o[a]) * inv, (hi[a] - o[a]) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            if ta > t0 {
                t0 = ta;
                axis = a;
            }
            t1 = t1.min(tb);
        }
    }
    (t0 < t1).then_some((t0, t1, axis))
}

/// A ray's segments and what the marching loops need to know about its ends.
struct RaySegs {
    segs: Segs,
    /// Where the first segment starts.
    first: f64,
    /// Whether the ray enters through a clip plane or the crop box.
    cut: bool,
    /// The first slice plane shown in the view that the ray meets (the segments end there).
    slice_t: Option<f64>,
    /// The near plane's distance along the ray.
    tmin: f64,
}

/// The part `[t0, t1)` of a composite segment inside the volume's busy cells' box (only that
/// part can contribute), or `None`.
fn busy_range(p: &Prep<'_>, o: Vec3, d: Vec3, seg: &Segment) -> Option<(f32, f32)> {
    let (b0, b1) = p.busy_box.and_then(|(lo, hi)| ray_box(o, d, lo, hi))?;
    let (t0, t1) = (seg.t0.max(b0) as f32, seg.t1.min(b1) as f32);
    (t0 < t1).then_some((t0, t1))
}

/// Everything prepared for one frame.
pub(crate) struct FramePrep<'a> {
    pub preps: Vec<Prep<'a>>,
    /// Composite and MIP rays go in packets of eight where they can, with this build (`None`:
    /// one by one; AVX2 missing or switched off).
    pub simd: Option<packet::Isa>,
    pub scene: &'a Scene<'a>,
    pub view: View,
    pub basis: Basis,
}

/// Result of casting one ray.
pub(crate) struct RayResult {
    /// Premultiplied RGBA, before the background.
    pub rgba: [f32; 4],
    pub samples: u64,
    /// (volume index, world t) of the probe / isosurface hit / MIP maximum.
    pub hit: Option<(usize, f64)>,
}

macro_rules! with_grid {
    ($prep:expr, $g:ident => $body:expr) => {
        match $prep.vol.data() {
            VolumeData::U8(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
            VolumeData::U16(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
            VolumeData::I16(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
            VolumeData::F32(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
        }
    };
}

// Kept out of line: inlined into the (large) `cast`, the loop's state spills to the stack.
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn run_composite<T: SampleValue, const TWO_D: bool, const SHADE: bool>(
    g: &Grid<'_, T>,
    p: &Prep<'_>,
    ray: &VoxRay,
    t0: f32,
    t1: f32,
    acc: &mut [f32; 4],
    shade: ShadeRay,
    stop: f32,
    probe: f32,
) -> (bool, u64, Option<f32>) {
    let mut m = Composite::<T, TWO_D, SHADE> {
        g,
        p,
        shade,
        acc: *acc,
        stop,
        samples: 0,
        probe,
        hit: None,
    };
    let alive = traverse(p, g.cmax, ray, t0, t1, &mut m);
    *acc = m.acc;
    (alive && m.hit.is_none(), m.samples, m.hit)
}

impl<'a> FramePrep<'a> {
    pub fn new(scene: &'a Scene<'a>, view: &View) -> Result<FramePrep<'a>, RenderError> {
        let s = &scene.settings;
        if s.clip_planes.len() > 6 {
            return Err(RenderError::Invalid(format!(
                "{} clip planes given, at most 6",
                s.clip_planes.len()
            )));
        }
        for (i, c) in s.clip_planes.iter().enumerate() {
            if voltile_core::camera::normalize(c.normal).is_none()
                || c.point.iter().any(|v| !v.is_finite())
            {
                return Err(RenderError::Invalid(format!(
                    "clip plane {i} needs a finite point and a non-zero normal"
                )));
            }
        }
        let q = s.quality;
        if !(q.image_scale > 0.0
            && q.image_scale <= 1.0
            && q.samples_per_voxel > 0.0
            && q.samples_per_voxel <= 64.0)
        {
            return Err(RenderError::Invalid(format!(
                "quality: image scale {} must lie in (0, 1], samples per voxel {} in (0, 64]",
                q.image_scale, q.samples_per_voxel
            )));
        }
        if let RenderMode::Isosurface { value } = s.mode
            && !value.is_finite()
        {
            return Err(RenderError::Invalid(format!(
                "isovalue {value} is not finite"
            )));
        }
        let mut tf = s.tf.clone();
        tf.validate()?;
        let basis = view.camera.validate()?;
        let unit = s
            .opacity_unit_length
            .filter(|u| *u > 0.0 && u.is_finite())
            .unwrap_or(scene.context.min_spacing());
        let mut preps = vec![prepare(scene.context, scene, unit)];
        if let Some(l) = scene.lens {
            preps.push(prepare(l, scene, unit));
        }
        // Samples sit at t = k·dt along a ray from the eye (or its near-plane point) with k
        // counted in f32, exact only below 2²⁴: a camera so far away that the volume's far
        // corner lies beyond that would step at one k for ever.
        for p in &preps {
            let (lo, hi) = p.vol.bounds();
            let far = (0..8)
                .map(|c: usize| {
                    let q: Vec3 =
                        std::array::from_fn(|a| if c >> a & 1 == 0 { lo[a] } else { hi[a] });
                    length(sub(q, view.camera.eye))
                })
                .fold(0.0f64, f64::max);
            let most = packet::MAX_K as f64 * p.dt as f64;
            if !(far < most) {
                return Err(RenderError::Invalid(format!(
                    "camera {far:.4e} from the volume's far corner: at most {most:.4e} at a \
                     sample distance of {}",
                    p.dt
                )));
            }
        }
        Ok(FramePrep {
            preps,
            simd: packet::detect(),
            scene,
            view: *view,
            basis,
        })
    }

    /// Inclusive full-image pixel bounds `(x0, y0, x1, y1)` of the projection of every volume
    /// box (one pixel of margin); the whole image when a box reaches behind the near plane.
    pub fn screen_bounds(&self) -> (i64, i64, i64, i64) {
        let s = &self.scene.settings;
        // In composite mode without cut faces or slice planes, a ray that misses every busy
        // cells' box ends as it began (nothing to composite): only those boxes are projected.
        let busy_only = s.mode == RenderMode::Composite
            && s.cut_face_opacity.is_none()
            && s.slices_in_view.is_empty();
        let (w, h) = (self.view.full_width as f64, self.view.full_height as f64);
        let all = (i64::MIN, i64::MIN, i64::MAX, i64::MAX);
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        let mut any = false;
        for p in &self.preps {
            let (lo, hi) = if busy_only {
                match p.busy_box {
                    Some(b) => b,
                    None => continue,
                }
            } else {
                p.vol.bounds()
            };
            any = true;
            for i in 0..8 {
                let c = [
                    if i & 1 != 0 { hi[0] } else { lo[0] },
                    if i & 2 != 0 { hi[1] } else { lo[1] },
                    if i & 4 != 0 { hi[2] } else { lo[2] },
                ];
                let Some((fx, fy, _)) =
                    self.view.camera.project(&self.basis, &self.view.frustum, c)
                else {
                    return all;
                };
                x0 = x0.min(fx * w);
                x1 = x1.max(fx * w);
                y0 = y0.min(fy * h);
                y1 = y1.max(fy * h);
            }
        }
        if !any {
            // Nothing can be seen: an empty rectangle.
            return (0, 0, -1, -1);
        }
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return all;
        }
        let clamp = |v: f64| v.clamp(-1e9, 1e9) as i64;
        (
            clamp(x0.floor()) - 1,
            clamp(y0.floor()) - 1,
            clamp(x1.ceil()) + 1,
            clamp(y1.ceil()) + 1,
        )
    }

    /// The world ray of full-image pixel centre (`x`, `y`) (may be fractional).
    pub fn ray(&self, x: f64, y: f64) -> (Vec3, Vec3) {
        let fx = x / self.view.full_width as f64;
        let fy = y / self.view.full_height as f64;
        self.view
            .camera
            .ray(&self.basis, &self.view.frustum, fx, fy)
    }

    /// The clipped interval of a ray against a box, clip planes and crop box: `(t0, t1,
    /// entered_through_a_cut)`.
    fn interval(
        &self,
        o: Vec3,
        d: Vec3,
        lo: Vec3,
        hi: Vec3,
        tmin: f64,
    ) -> Option<(f64, f64, bool)> {
        let s = &self.scene.settings;
        let (b0, b1) = ray_box(o, d, lo, hi)?;
        let entry = b0.max(tmin);
        let (mut t0, mut t1) = (entry, b1);
        if let Some((clo, chi)) = s.crop {
            let (c0, c1) = ray_box(o, d, clo, chi)?;
            t0 = t0.max(c0);
            t1 = t1.min(c1);
        }
        for c in &s.clip_planes {
            // Keep dot(o + t d − p, n) ≥ 0.
            let n = c.normal;
            let a = dot(voltile_core::camera::sub(o, c.point), n);
            let b = dot(d, n);
            if b == 0.0 {
                if a < 0.0 {
                    return None;
                }
            } else {
                let tc = -a / b;
                if b > 0.0 {
                    t0 = t0.max(tc);
                } else {
                    t1 = t1.min(tc);
                }
            }
        }
        (t0 < t1).then_some((t0, t1, t0 > entry))
    }

    /// The normal of the face through which a ray enters the clipped part of a box at `t0`
    /// (as [`Self::interval`] computes it): the clip plane, crop-box face or box face that sets
    /// `t0`, or the view direction when the ray starts inside (camera inside, near plane).
    fn entry_normal(&self, o: Vec3, d: Vec3, lo: Vec3, hi: Vec3, tmin: f64) -> Vec3 {
        let s = &self.scene.settings;
        let axis_normal = |a: usize| {
            let mut n = [0.0; 3];
            if a < 3 {
                n[a] = 1.0;
                n
            } else {
                self.basis.forward
            }
        };
        let (mut t0, mut n) = match ray_box_axis(o, d, lo, hi) {
            Some((b0, _, a)) if b0 > tmin => (b0, axis_normal(a)),
            _ => (tmin, self.basis.forward),
        };
        if let Some((clo, chi)) = s.crop
            && let Some((c0, _, a)) = ray_box_axis(o, d, clo, chi)
            && c0 > t0
        {
            (t0, n) = (c0, axis_normal(a));
        }
        for c in &s.clip_planes {
            let b = dot(d, c.normal);
            if b > 0.0 {
                let tc = -dot(voltile_core::camera::sub(o, c.point), c.normal) / b;
                if tc > t0 {
                    (t0, n) = (tc, c.normal);
                }
            }
        }
        n
    }

    fn shade_ray(&self, d: Vec3) -> ShadeRay {
        let sh = &self.scene.settings.shading;
        let v = [-d[0], -d[1], -d[2]];
        let l = match sh.light {
            Light::Headlight => v,
            Light::Direction(dir) => voltile_core::camera::normalize(dir).unwrap_or(v),
        };
        let h = voltile_core::camera::normalize(voltile_core::camera::add(l, v)).unwrap_or(l);
        ShadeRay {
            ka: sh.ambient,
            kd: sh.diffuse,
            ks: sh.specular,
            l: l.map(|x| x as f32),
            h: h.map(|x| x as f32),
        }
    }

    /// Which volume holds world point `p` (the lens wins inside its box).
    fn volume_at(&self, p: Vec3) -> usize {
        if let Some(l) = self.preps.get(1) {
            let (lo, hi) = l.vol.bounds();
            if (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]) {
                return 1;
            }
        }
        0
    }

    /// Straight TF colour of the data at world point `p`.
    fn straight_at(&self, p: Vec3) -> Option<[f32; 4]> {
        let pr = &self.preps[self.volume_at(p)];
        let v = pr.vol.sample_world(p);
        if v.is_nan() {
            return None;
        }
        Some(pr.lut.straight[pr.lut.index(v)])
    }

    /// The ray's segments through the context and the lens, clipped, and ended at the first
    /// slice plane shown in the view; `None` when the ray misses both volumes.
    fn ray_segments(&self, o: Vec3, d: Vec3) -> Option<RaySegs> {
        let s = &self.scene.settings;
        let tmin = if self.view.frustum.orthographic {
            0.0
        } else {
            self.view.frustum.near / dot(d, self.basis.forward).max(1e-12)
        };
        let ctx = &self.preps[0];
        let (clo, chi) = ctx.vol.bounds();
        let ci = self.interval(o, d, clo, chi, tmin);
        let li = self.preps.get(1).and_then(|l| {
            let (lo, hi) = l.vol.bounds();
            self.interval(o, d, lo, hi, tmin)
        });
        let mut segs = Segs::default();
        match (ci, li) {
            (Some((c0, c1, _)), Some((l0, l1, _))) => {
                if c0 < l0.min(c1) {
                    segs.push(Segment {
                        vol: 0,
                        t0: c0,
                        t1: l0.min(c1),
                    });
                }
                segs.push(Segment {
                    vol: 1,
                    t0: l0,
                    t1: l1,
                });
                if l1.max(c0) < c1 {
                    segs.push(Segment {
                        vol: 0,
                        t0: l1.max(c0),
                        t1: c1,
                    });
                }
            }
            (Some((c0, c1, _)), None) => segs.push(Segment {
                vol: 0,
                t0: c0,
                t1: c1,
            }),
            (None, Some((l0, l1, _))) => segs.push(Segment {
                vol: 1,
                t0: l0,
                t1: l1,
            }),
            (None, None) => {}
        }
        if segs.is_empty() {
            return None;
        }
        let first = segs[0].t0;
        let cut = match (ci, li) {
            (Some(c), Some(l)) => {
                if l.0 <= c.0 {
                    l.2
                } else {
                    c.2
                }
            }
            (Some(c), None) => c.2,
            (None, Some(l)) => l.2,
            (None, None) => false,
        };
        // Slice planes shown in the view: the first one hit ends the ray.
        let hull1 = segs[segs.len() - 1].t1;
        let mut slice_t: Option<f64> = None;
        for &(axis, pos) in &s.slices_in_view {
            let a = axis.index();
            if d[a] != 0.0 {
                let t = (pos - o[a]) / d[a];
                if t >= first && t < hull1 && slice_t.is_none_or(|x| t < x) {
                    slice_t = Some(t);
                }
            }
        }
        if let Some(ts) = slice_t {
            segs.retain(|g| g.t0 < ts);
            for g in segs.iter_mut() {
                g.t1 = g.t1.min(ts);
            }
        }
        Some(RaySegs {
            segs,
            first,
            cut,
            slice_t,
            tmin,
        })
    }

    /// The premultiplied colour a composite ray starts with: the cut face's data where the ray
    /// enters through a clip plane or the crop box and cut faces are shown, else nothing.
    fn composite_start(&self, o: Vec3, d: Vec3, first: f64, cut: bool) -> [f32; 4] {
        let at = |t: f64| voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        if let (true, Some(op)) = (cut, self.scene.settings.cut_face_opacity)
            && let Some(c) = self.straight_at(at(first))
        {
            let a = op.clamp(0.0, 1.0);
            return [c[0] * a, c[1] * a, c[2] * a, a];
        }
        [0.0; 4]
    }

    /// A composite ray's end: a slice plane shown in the view, under what was accumulated.
    fn composite_end(
        &self,
        o: Vec3,
        d: Vec3,
        acc: [f32; 4],
        alive: bool,
        slice_t: Option<f64>,
    ) -> [f32; 4] {
        let at = |t: f64| voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        if let (true, Some(ts)) = (alive, slice_t)
            && let Some(c) = self.straight_at(at(ts))
        {
            let w = 1.0 - acc[3];
            return [acc[0] + w * c[0], acc[1] + w * c[1], acc[2] + w * c[2], 1.0];
        }
        acc
    }

    /// Casts one world ray. `probe`: an accumulated-opacity threshold (composite) at which to
    /// stop and report the hit.
    pub fn cast(&self, o: Vec3, d: Vec3, probe: Option<f32>) -> RayResult {
        let s = &self.scene.settings;
        let Some(RaySegs {
            segs,
            first,
            cut,
            slice_t,
            tmin,
        }) = self.ray_segments(o, d)
        else {
            return RayResult {
                rgba: [0.0; 4],
                samples: 0,
                hit: None,
            };
        };
        let at = |t: f64| voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        let shade = self.shade_ray(d);
        let mut samples = 0u64;
        match s.mode {
            RenderMode::Composite => {
                let mut acc = self.composite_start(o, d, first, cut);
                let probe_t = probe.unwrap_or(f32::INFINITY);
                if probe.is_some_and(|p| acc[3] >= p) {
                    return RayResult {
                        rgba: acc,
                        samples,
                        hit: Some((self.volume_at(at(first)), first)),
                    };
                }
                let mut alive = acc[3] < s.early_termination;
                let shading = s.shading.enabled;
                let two_d = s.tf.is_2d();
                for seg in segs.iter() {
                    if !alive {
                        break;
                    }
                    let p = &self.preps[seg.vol];
                    let Some((t0, t1)) = busy_range(p, o, d, seg) else {
                        continue;
                    };
                    let ray = VoxRay::new(p.vol, o, d);
                    let stop = s.early_termination;
                    let (a, n, hit) = with_grid!(p, g => match (two_d, shading) {
                        (false, false) => run_composite::<_, false, false>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                        (false, true) => run_composite::<_, false, true>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                        (true, false) => run_composite::<_, true, false>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                        (true, true) => run_composite::<_, true, true>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                    });
                    samples += n;
                    alive = a;
                    if let Some(t) = hit {
                        return RayResult {
                            rgba: acc,
                            samples,
                            hit: Some((seg.vol, t as f64)),
                        };
                    }
                }
                acc = self.composite_end(o, d, acc, alive, slice_t);
                RayResult {
                    rgba: acc,
                    samples,
                    hit: None,
                }
            }
            RenderMode::Mip => {
                let mut max = f32::NEG_INFINITY;
                let mut best: Option<(usize, f64)> = None;
                for seg in segs.iter() {
                    let p = &self.preps[seg.vol];
                    let ray = VoxRay::new(p.vol, o, d);
                    let (m, tm, n) = with_grid!(p, g => {
                        let mut m = Mip { g: &g, p, max, t_max: f32::NAN, samples: 0 };
                        traverse(p, g.cmax, &ray, seg.t0 as f32, seg.t1 as f32, &mut m);
                        (m.max, m.t_max, m.samples)
                    });
                    samples += n;
                    if m > max {
                        max = m;
                        best = Some((seg.vol, tm as f64));
                    }
                }
                let rgba = match best {
                    Some((v, _)) => {
                        let lut = &self.preps[v].lut;
                        let c = lut.straight[lut.index(max)];
                        [c[0] * c[3], c[1] * c[3], c[2] * c[3], c[3]]
                    }
                    None => [0.0; 4],
                };
                RayResult {
                    rgba,
                    samples,
                    hit: best,
                }
            }
            RenderMode::Isosurface { value } => {
                let iso = value as f32;
                // A ray that starts inside the surface (value ≥ isovalue where it enters the
                // volume: camera inside, or a clip plane / crop box / the volume's box cutting
                // the surface) shows the cut face as a cap, shaded with the face's normal.
                let v0 = {
                    let p = &self.preps[segs[0].vol];
                    let ray = VoxRay::new(p.vol, o, d);
                    with_grid!(p, g => g.sample(ray.at(first as f32)))
                };
                if v0 >= iso {
                    let p = &self.preps[segs[0].vol];
                    let (lo, hi) = p.vol.bounds();
                    let nrm = self.entry_normal(o, d, lo, hi, tmin);
                    let c = p.lut.straight[p.lut.index(iso)];
                    let mut rgb = [c[0], c[1], c[2]];
                    if s.shading.enabled
                        && let Some((diff, spec)) = shade.light(nrm.map(|x| x as f32), &p.spec)
                    {
                        rgb = rgb.map(|x| x * diff + spec);
                    }
                    return RayResult {
                        rgba: [rgb[0], rgb[1], rgb[2], 1.0],
                        samples: 1,
                        hit: Some((segs[0].vol, first)),
                    };
                }
                // The last sample of one segment pairs with the first of the next, so a
                // crossing at a context / lens boundary is not lost.
                let mut carry: Option<(f32, f32)> = None;
                for seg in segs.iter() {
                    let p = &self.preps[seg.vol];
                    let ray = VoxRay::new(p.vol, o, d);
                    let (hit, n, grad) = with_grid!(p, g => {
                        let mut m = Iso { g: &g, p, ray, iso, prev: carry, hit: None, samples: 0 };
                        traverse(p, g.cmax, &ray, seg.t0 as f32, seg.t1 as f32, &mut m);
                        carry = m.prev;
                        let grad = m.hit.map(|t| g.gradient(g_clamp(&g, ray.at(t))));
                        (m.hit, m.samples + 4, grad)
                    });
                    samples += n;
                    if let (Some(t), Some(gr)) = (hit, grad) {
                        let c = p.lut.straight[p.lut.index(iso)];
                        let is = p.inv_spacing;
                        let gw = [gr[0] * is[0], gr[1] * is[1], gr[2] * is[2]];
                        let mut rgb = [c[0], c[1], c[2]];
                        if s.shading.enabled
                            && let Some((diff, spec)) = shade.light(gw, &p.spec)
                        {
                            rgb = rgb.map(|x| x * diff + spec);
                        }
                        return RayResult {
                            rgba: [rgb[0], rgb[1], rgb[2], 1.0],
                            samples,
                            hit: Some((seg.vol, t as f64)),
                        };
                    }
                }
                if let Some(ts) = slice_t
                    && let Some(c) = self.straight_at(at(ts))
                {
                    return RayResult {
                        rgba: [c[0], c[1], c[2], 1.0],
                        samples,
                        hit: None,
                    };
                }
                RayResult {
                    rgba: [0.0; 4],
                    samples,
                    hit: None,
                }
            }
        }
    }
}

fn g_clamp<T: SampleValue>(g: &Grid<'_, T>, c: [f32; 3]) -> [f32; 3] {
    clamp3(c, g.cmax)
}

/// Converts premultiplied RGBA over a straight background to straight RGBA8.
#[inline]
pub(crate) fn finish_pixel(c: [f32; 4], bg: [f32; 4]) -> [u8; 4] {
    let w = 1.0 - c[3].min(1.0);
    let a = c[3] + w * bg[3];
    let rgb = [
        c[0] + w * bg[0] * bg[3],
        c[1] + w * bg[1] * bg[3],
        c[2] + w * bg[2] * bg[3],
    ];
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    if a <= 0.0 {
        return [0, 0, 0, 0];
    }
    let inv = 1.0 / a;
    [q(rgb[0] * inv), q(rgb[1] * inv), q(rgb[2] * inv), q(a)]
}

/// The parts of a composite ray to march, in order: volume and `[t0, t1)` (at most three: context,
/// lens, context).
#[derive(Clone, Copy, Default)]
struct Runs {
    r: [(usize, f32, f32); 3],
    n: usize,
}

/// How a composite ray starts on the packet path.
enum LaneStart {
    /// Finished without marching: premultiplied RGBA.
    Done([f32; 4]),
    /// Needs the scalar cast (a part in a volume the packets do not handle).
    Scalar,
    /// Parts to march from `acc`, then the slice plane at `slice_t`.
    March {
        acc: [f32; 4],
        runs: Runs,
        slice_t: Option<f64>,
    },
}

impl FramePrep<'_> {
    /// [`Self::composite_lane`] for scenes without a lens, clip planes, a crop box or slice
    /// planes: the same operations on the same values, without building the segment list (the
    /// per-ray setup is a third of a packet frame).
    fn composite_lane_simple(&self, o: Vec3, d: Vec3) -> LaneStart {
        let tmin = if self.view.frustum.orthographic {
            0.0
        } else {
            self.view.frustum.near / dot(d, self.basis.forward).max(1e-12)
        };
        let p = &self.preps[0];
        let inv = d.map(|v| 1.0 / v);
        let (lo, hi) = p.vol.bounds();
        let Some((b0, b1)) = ray_box_inv(o, d, inv, lo, hi) else {
            return LaneStart::Done([0.0; 4]);
        };
        let entry = b0.max(tmin);
        if !(entry < b1) || !(0.0 < self.scene.settings.early_termination) {
            return LaneStart::Done([0.0; 4]);
        }
        let Some((c0, c1)) = p
            .busy_box
            .and_then(|(lo, hi)| ray_box_inv(o, d, inv, lo, hi))
        else {
            return LaneStart::Done([0.0; 4]);
        };
        let (t0, t1) = (entry.max(c0) as f32, b1.min(c1) as f32);
        if !(t0 < t1) {
            return LaneStart::Done([0.0; 4]);
        }
        let mut runs = Runs::default();
        runs.r[0] = (0, t0, t1);
        runs.n = 1;
        LaneStart::March {
            acc: [0.0; 4],
            runs,
            slice_t: None,
        }
    }

    /// [`Self::cast`] of a MIP ray up to its marching: the segments, unclipped.
    fn mip_lane(&self, o: Vec3, d: Vec3, ok: [bool; 2]) -> LaneStart {
        let Some(rs) = self.ray_segments(o, d) else {
            return LaneStart::Done([0.0; 4]);
        };
        let mut runs = Runs::default();
        for seg in rs.segs.iter() {
            if !ok.get(seg.vol).copied().unwrap_or(false) || runs.n == runs.r.len() {
                return LaneStart::Scalar;
            }
            runs.r[runs.n] = (seg.vol, seg.t0 as f32, seg.t1 as f32);
            runs.n += 1;
        }
        LaneStart::March {
            acc: [0.0; 4],
            runs,
            slice_t: None,
        }
    }

    /// [`Self::cast`] of a composite ray without a probe, up to its marching: what the scalar
    /// cast does before its segment loop, split so that packets can march the segments. `ok`:
    /// the volumes the packets handle.
    fn composite_lane(&self, o: Vec3, d: Vec3, ok: [bool; 2]) -> LaneStart {
        let Some(rs) = self.ray_segments(o, d) else {
            return LaneStart::Done([0.0; 4]);
        };
        let acc = self.composite_start(o, d, rs.first, rs.cut);
        if !(acc[3] < self.scene.settings.early_termination) {
            return LaneStart::Done(acc);
        }
        let mut runs = Runs::default();
        for seg in rs.segs.iter() {
            if let Some((t0, t1)) = busy_range(&self.preps[seg.vol], o, d, seg) {
                if !ok.get(seg.vol).copied().unwrap_or(false) || runs.n == runs.r.len() {
                    return LaneStart::Scalar;
                }
                runs.r[runs.n] = (seg.vol, t0, t1);
                runs.n += 1;
            }
        }
        if runs.n == 0 {
            return LaneStart::Done(self.composite_end(o, d, acc, true, rs.slice_t));
        }
        LaneStart::March {
            acc,
            runs,
            slice_t: rs.slice_t,
        }
    }
}

/// A pixel of a packet: where it goes in the band, its world ray, its parts and slice plane.
#[derive(Clone, Copy, Default)]
struct LaneMeta {
    off: usize,
    o: Vec3,
    d: Vec3,
    runs: Runs,
    slice_t: Option<f64>,
}

/// Geometry shared by the pixel blocks of one window.
struct Block {
    w: usize,
    x0: i64,
    y0: i64,
    bounds: (i64, i64, i64, i64),
    bg: [f32; 4],
    shading: bool,
    two_d: bool,
    /// Maximum intensity projection (else composite).
    mip: bool,
    /// The packet build.
    isa: packet::Isa,
    /// No lens, clip planes, crop box or slice planes.
    simple: bool,
}

/// Renders the pixels `xs × rows` of a band (full-image row of the band's first row: `y0`) as
/// one packet of up to eight composite rays; returns the samples taken. `ctxs`: the packet
/// context of each volume (context, lens) the packets handle.
#[allow(clippy::too_many_arguments)]
fn packet_block<T: packet::PacketVoxel>(
    prep: &FramePrep<'_>,
    ctxs: &[Option<packet::Ctx<'_, T>>; 2],
    geo: &Block,
    chunk: &mut [u8],
    y0: i64,
    rows: std::ops::Range<usize>,
    xs: std::ops::Range<usize>,
) -> u64 {
    let ok = [ctxs[0].is_some(), ctxs[1].is_some()];
    let (cx0, cy0, cx1, cy1) = geo.bounds;
    let mut pk = packet::Packet {
        max: [f32::NEG_INFINITY; packet::LANES],
        ..Default::default()
    };
    // MIP: the volume whose segment gave each lane's maximum.
    let mut best: [Option<usize>; packet::LANES] = [None; packet::LANES];
    let mut meta = [LaneMeta::default(); packet::LANES];
    let mut nl = 0;
    let mut n = 0u64;
    for r in rows {
        let yi = y0 + r as i64;
        for x in xs.clone() {
            let xi = geo.x0 + x as i64;
            let off = (r * geo.w + x) * 4;
            let px = &mut chunk[off..off + 4];
            if xi < cx0 || xi > cx1 || yi < cy0 || yi > cy1 {
                px.copy_from_slice(&finish_pixel([0.0; 4], geo.bg));
                continue;
            }
            let (o, d) = prep.ray(xi as f64 + 0.5, yi as f64 + 0.5);
            let start = if geo.mip {
                prep.mip_lane(o, d, ok)
            } else if geo.simple {
                prep.composite_lane_simple(o, d)
            } else {
                prep.composite_lane(o, d, ok)
            };
            match start {
                LaneStart::Done(c) => px.copy_from_slice(&finish_pixel(c, geo.bg)),
                LaneStart::Scalar => {
                    let res = prep.cast(o, d, None);
                    n += res.samples;
                    px.copy_from_slice(&finish_pixel(res.rgba, geo.bg));
                }
                LaneStart::March { acc, runs, slice_t } => {
                    pk.live[nl] = true;
                    for (c, v) in acc.iter().enumerate() {
                        pk.acc[c][nl] = *v;
                    }
                    if geo.shading {
                        let sr = prep.shade_ray(d);
                        for a in 0..3 {
                            pk.l[a][nl] = sr.l[a];
                            pk.h[a][nl] = sr.h[a];
                        }
                    }
                    meta[nl] = LaneMeta {
                        off,
                        o,
                        d,
                        runs,
                        slice_t,
                    };
                    nl += 1;
                }
            }
        }
    }
    // Rounds: each marches, for one volume, the next part of every live lane whose next part
    // lies in that volume (one round without a lens; up to three with one), so each lane
    // composites its parts in its own front-to-back order.
    let mut next = [0usize; packet::LANES];
    loop {
        let pending: [bool; packet::LANES] =
            std::array::from_fn(|l| l < nl && pk.live[l] && next[l] < meta[l].runs.n);
        let Some(vol) = (0..nl)
            .find(|&l| pending[l])
            .map(|l| meta[l].runs.r[next[l]].0)
        else {
            break;
        };
        let (Some(ctx), p) = (&ctxs[vol], &prep.preps[vol]) else {
            break;
        };
        let inv_dt = 1.0 / p.dt;
        let mut aside = [false; packet::LANES];
        for l in 0..nl {
            if pending[l] && meta[l].runs.r[next[l]].0 == vol {
                let (_, t0, t1) = meta[l].runs.r[next[l]];
                let ray = VoxRay::new(p.vol, meta[l].o, meta[l].d);
                for a in 0..3 {
                    pk.o[a][l] = ray.o[a];
                    pk.d[a][l] = ray.d[a];
                    pk.inv_d[a][l] = ray.inv_d[a];
                }
                pk.k0[l] = fast_ceil(t0 * inv_dt);
                pk.t1[l] = t1;
                next[l] += 1;
            } else if pk.live[l] {
                // Not in this round: kept out of the march, live again after it.
                aside[l] = true;
                pk.live[l] = false;
            }
        }
        if geo.mip {
            let before = pk.max;
            packet::march_mip(ctx, &p.vol.cells().minmax, &mut pk, geo.isa);
            for l in 0..nl {
                if pk.live[l] && pk.max[l] > before[l] {
                    best[l] = Some(vol);
                }
            }
        } else {
            packet::march(ctx, &mut pk, geo.shading, geo.two_d, geo.isa);
        }
        for (l, a) in aside.iter().enumerate() {
            pk.live[l] |= *a;
        }
    }
    n += pk.samples;
    for (lane, m) in meta[..nl].iter().enumerate() {
        if geo.mip {
            let c = match best[lane] {
                Some(v) => {
                    let lut = &prep.preps[v].lut;
                    let c = lut.straight[lut.index(pk.max[lane])];
                    [c[0] * c[3], c[1] * c[3], c[2] * c[3], c[3]]
                }
                None => [0.0; 4],
            };
            chunk[m.off..m.off + 4].copy_from_slice(&finish_pixel(c, geo.bg));
            continue;
        }
        let acc = [
            pk.acc[0][lane],
            pk.acc[1][lane],
            pk.acc[2][lane],
            pk.acc[3][lane],
        ];
        let c = prep.composite_end(m.o, m.d, acc, pk.live[lane], m.slice_t);
        chunk[m.off..m.off + 4].copy_from_slice(&finish_pixel(c, geo.bg));
    }
    n
}

/// The packet context of one volume, when the packets handle it (voxel type `T`, sizes).
fn packet_ctx<'a, T: packet::PacketVoxel>(
    prep: &'a FramePrep<'_>,
    p: &'a Prep<'_>,
    grid: &'a Grid<'a, T>,
) -> Option<packet::Ctx<'a, T>> {
    if !packet::Ctx::supported(grid, &p.class.dist) {
        return None;
    }
    let sh = &prep.scene.settings.shading;
    Some(packet::Ctx {
        grid,
        dist: &p.class.dist,
        cells_n: p.cells_n,
        dt: p.dt,
        lut: &p.lut,
        spec: &p.spec,
        inv_spacing: p.inv_spacing,
        ka: sh.ambient,
        kd: sh.diffuse,
        ks: sh.specular,
        lim: prep.scene.settings.early_termination,
    })
}

/// The window's pixels by packets, band by band in parallel; `None` when the context volume is
/// one the packet code does not handle. Returns the samples taken.
fn packet_frame<T: packet::PacketVoxel>(
    prep: &FramePrep<'_>,
    grid: &Grid<'_, T>,
    geo: &Block,
    pixels: &mut [u8],
) -> Option<u64> {
    let c0 = packet_ctx(prep, &prep.preps[0], grid)?;
    // The lens in packets too when it has the context's voxel type.
    let lens = prep.preps.get(1);
    let lens_grid = lens.and_then(|l| T::slice(l.vol.data()).map(|d| l.vol.grid(d)));
    let c1 = match (lens, &lens_grid) {
        (Some(l), Some(g)) => packet_ctx(prep, l, g),
        _ => None,
    };
    let ctxs = [Some(c0), c1];
    let w = geo.w;
    Some(
        pixels
            .par_chunks_mut(BAND * w * 4)
            .enumerate()
            .map(|(band, chunk)| {
                let mut n = 0u64;
                let rows = chunk.len() / (w * 4);
                let y0 = geo.y0 + (band * BAND) as i64;
                for r in (0..rows).step_by(2) {
                    for x in (0..w).step_by(4) {
                        n += packet_block(
                            prep,
                            &ctxs,
                            geo,
                            chunk,
                            y0,
                            r..(r + 2).min(rows),
                            x..(x + 4).min(w),
                        );
                    }
                }
                n
            })
            .sum(),
    )
}

/// Ray casts the view's window at full resolution (no image scaling, no overlays).
pub(crate) fn render_window(prep: &FramePrep<'_>) -> Frame {
    let win = prep.view.window;
    let (w, h) = (win.width as usize, win.height as usize);
    let s = &prep.scene.settings;
    let bg = s.background;
    let mut frame = Frame::new(win.width, win.height);
    let empty_px = finish_pixel([0.0; 4], bg);
    // Full-image pixel rectangle that can see any volume; rays outside it miss every box.
    let (cx0, cy0, cx1, cy1) = prep.screen_bounds();
    let geo = Block {
        w,
        x0: win.x as i64,
        y0: win.y as i64,
        bounds: (cx0, cy0, cx1, cy1),
        bg,
        shading: s.shading.enabled,
        two_d: s.tf.is_2d(),
        mip: s.mode == RenderMode::Mip,
        isa: packet::Isa::Avx2,
        simple: prep.preps.len() == 1
            && s.clip_planes.is_empty()
            && s.crop.is_none()
            && s.slices_in_view.is_empty(),
    };
    // Packets of 4 × 2 pixels for composite and MIP rays.
    if let (Some(isa), RenderMode::Composite | RenderMode::Mip) = (prep.simd, s.mode) {
        let geo = Block { isa, ..geo };
        let p0 = &prep.preps[0];
        let done = match p0.vol.data() {
            VolumeData::U8(d) => packet_frame(prep, &p0.vol.grid(d), &geo, &mut frame.pixels),
            VolumeData::U16(d) => packet_frame(prep, &p0.vol.grid(d), &geo, &mut frame.pixels),
            VolumeData::I16(d) => packet_frame(prep, &p0.vol.grid(d), &geo, &mut frame.pixels),
            VolumeData::F32(d) => packet_frame(prep, &p0.vol.grid(d), &geo, &mut frame.pixels),
        };
        if let Some(samples) = done {
            frame.stats = FrameStats {
                rays: (w * h) as u64,
                samples,
                seconds: 0.0,
            };
            return frame;
        }
    }
    let samples: u64 = frame
        .pixels
        .par_chunks_mut(BAND * w * 4)
        .enumerate()
        .map(|(band, chunk)| {
            let mut n = 0u64;
            for (r, row) in chunk.chunks_exact_mut(w * 4).enumerate() {
                let yi = win.y as i64 + (band * BAND + r) as i64;
                let y = yi as f64 + 0.5;
                for (x, px) in row.chunks_exact_mut(4).enumerate() {
                    let xi = win.x as i64 + x as i64;
                    if xi < cx0 || xi > cx1 || yi < cy0 || yi > cy1 {
                        px.copy_from_slice(&empty_px);
                        continue;
                    }
                    let (o, d) = prep.ray(xi as f64 + 0.5, y);
                    let res = prep.cast(o, d, None);
                    n += res.samples;
                    px.copy_from_slice(&finish_pixel(res.rgba, bg));
                }
            }
            n
        })
        .sum();
    frame.stats = FrameStats {
        rays: (w * h) as u64,
        samples,
        seconds: 0.0,
    };
    frame
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::scene::{RenderSettings, Shading};
    use crate::volume::Classification;
    use voltile_core::camera::Camera;
    use voltile_core::tf::{ControlPoint, TransferFunction};
    use voltile_core::{Dims, Volume};

    /// Two Gaussian blobs and a thin spherical shell (like the benchmark volume), u8.
    fn blobs(n: u64) -> Volume<u8> {
        let inv = 1.0 / n as f32;
        Volume::from_fn(Dims::new(n, n, n), |x, y, z| {
            let p = [x, y, z].map(|v| (v as f32 + 0.5) * inv);
            let d2 = |c: [f32; 3]| (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f32>();
            let rr = d2([0.5; 3]).sqrt();
            let f = (-d2([0.4, 0.45, 0.5]) / 0.02).exp()
                + 0.8 * (-d2([0.65, 0.6, 0.4]) / 0.01).exp()
                + 0.35 * (-((rr - 0.42) / 0.02).powi(2)).exp();
            (f.min(1.0) * 255.0).round() as u8
        })
    }

    /// The frame prep of `scene` with skipping disabled: every cell must be sampled.
    fn sample_everywhere<'a>(scene: &'a Scene<'a>, view: &View) -> FramePrep<'a> {
        let mut prep = FramePrep::new(scene, view).unwrap();
        for p in prep.preps.iter_mut() {
            let n = p.cells_n;
            let len = n[0] * n[1] * n[2];
            p.class = std::sync::Arc::new(Classification {
                key: 0,
                dist: vec![0; len],
                inside: vec![0; len],
                busy: Some(([0; 3], n.map(|c| c - 1))),
            });
            p.busy_box = Some(p.vol.bounds());
        }
        prep
    }

    /// Empty-space skipping (distance-field jumps, DDA stretches, the busy cells' box and the
    /// screen culling by it) leaves out only samples of zero opacity: every pixel equals the
    /// render that samples every position of every ray.
    #[test]
    fn skipping_changes_no_pixel() {
        let n = 40u64;
        let vol = RenderVolume::from_volume(blobs(n)).unwrap();
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 60.0,
                    rgba: [0.2, 0.3, 0.9, 0.0],
                },
                ControlPoint {
                    value: 90.0,
                    rgba: [0.3, 0.6, 1.0, 0.05],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 1.0, 0.9, 0.6],
                },
            ],
        );
        let c = n as f64 / 2.0;
        for (shading, spv) in [(false, 1.0), (true, 1.0), (false, 2.5)] {
            let mut s = RenderSettings::new(tf.clone());
            if shading {
                s.shading = Shading::on();
            }
            s.quality.samples_per_voxel = spv;
            let scene = Scene {
                context: &vol,
                lens: None,
                settings: s,
            };
            for az in [10.0, 77.0, 200.0] {
                let view = View::new(Camera::orbit([c; 3], 2.0 * n as f64, az, 25.0), 56, 44);
                let fast = render_window(&FramePrep::new(&scene, &view).unwrap());
                let slow = render_window(&sample_everywhere(&scene, &view));
                assert_eq!(
                    fast.pixels, slow.pixels,
                    "shading {shading} spv {spv} az {az}"
                );
                assert!(fast.pixels.chunks(4).any(|p| p[0] > 40));
                assert!(fast.stats.samples < slow.stats.samples);
            }
        }
    }

    /// The frame of `view` with composite rays in packets (`simd`) or one by one.
    fn frame_with(scene: &Scene<'_>, view: &View, simd: Option<packet::Isa>) -> Frame {
        let mut prep = FramePrep::new(scene, view).unwrap();
        prep.simd = simd;
        render_window(&prep)
    }

    /// Packets of rays (AVX2) give bit-identical pixels to the scalar path: perspective and
    /// orthographic cameras, shaded and unshaded, several sample rates, clip planes with cut
    /// faces, a crop box, slice planes in the view, a lens, early termination, a camera inside
    /// the volume, odd window sizes and tiles, non-cubic and thin volumes, a 2D function.
    #[test]
    fn packets_equal_the_scalar_path() {
        use crate::scene::{Axis, ClipPlane};
        use voltile_core::camera::PixelRect;
        use voltile_core::tf::Widget;
        let n = 40u64;
        let vol = RenderVolume::from_volume(blobs(n)).unwrap();
        let odd =
            RenderVolume::from_volume(Volume::<u8>::from_fn(Dims::new(37, 29, 23), |x, y, z| {
                ((x * 7 + y * 3 + z * 5) % 200) as u8
            }))
            .unwrap();
        let thin =
            RenderVolume::from_volume(Volume::<u8>::from_fn(Dims::new(1, 30, 30), |_, y, z| {
                (y * 8 + z) as u8
            }))
            .unwrap();
        // Thin along y or z (steps zeroed: the packets handle those), two voxels along x.
        let flat = |d: Dims| {
            RenderVolume::from_volume(Volume::<u8>::from_fn(d, |x, y, z| {
                (60 + (x * 5 + y * 7 + z * 3) % 190) as u8
            }))
            .unwrap()
        };
        // Two slabs of data far apart, seen straight along x: the packets' jumps across the
        // empty cells between them end exactly at the far slab's cells.
        let slab = RenderVolume::from_volume(Volume::<u8>::from_fn(
            Dims::new(64, 20, 20),
            |x, y, z| match x {
                0 | 1 => 80,
                57 | 58 => (120 + (y * 5 + z * 3) % 130) as u8,
                _ => 0,
            },
        ))
        .unwrap();
        let along_x = View::new(
            Camera::look_at([-30.0, 10.2, 9.9], [20.0, 10.2, 9.9], [0.0, 0.0, 1.0])
                .orthographic(24.0),
            36,
            30,
        );
        let thin_y = flat(Dims::new(30, 1, 30));
        let thin_z = flat(Dims::new(30, 30, 1));
        let two_x = flat(Dims::new(2, 30, 30));
        let src =
            crate::volume::MemorySource::pyramid_u8(blobs(n), 2, voltile_core::Spacing::default());
        let coarse = crate::volume::load_context(&src, 1).unwrap();
        let lens =
            crate::volume::load_lens(&src, 0, &voltile_core::Region::new([8, 8, 8], [28, 30, 26]))
                .unwrap();
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 50.0,
                    rgba: [0.2, 0.3, 0.9, 0.0],
                },
                ControlPoint {
                    value: 90.0,
                    rgba: [0.3, 0.6, 1.0, 0.08],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 1.0, 0.9, 0.7],
                },
            ],
        );
        let c = n as f64 / 2.0;
        let persp = |az: f64| View::new(Camera::orbit([c; 3], 2.0 * n as f64, az, 25.0), 57, 43);
        let ortho = View::new(
            Camera::orbit([c; 3], 2.0 * n as f64, 140.0, -30.0).orthographic(1.3 * n as f64),
            50,
            38,
        );
        let inside = View::new(
            Camera::look_at([c - 3.0, c - 12.0, c + 2.0], [c; 3], [0.0, 0.0, 1.0]),
            48,
            36,
        );
        let mut cases: Vec<(
            String,
            RenderSettings,
            &RenderVolume,
            Option<&RenderVolume>,
            View,
        )> = Vec::new();
        for shading in [false, true] {
            for spv in [1.0, 2.5, 0.6] {
                let mut s = RenderSettings::new(tf.clone());
                if shading {
                    s.shading = Shading::on();
                }
                s.quality.samples_per_voxel = spv;
                for az in [10.0, 77.0, 200.0] {
                    cases.push((
                        format!("shading {shading} spv {spv} az {az}"),
                        s.clone(),
                        &vol,
                        None,
                        persp(az),
                    ));
                }
                cases.push((
                    format!("ortho shading {shading} spv {spv}"),
                    s.clone(),
                    &vol,
                    None,
                    ortho,
                ));
            }
            let mut s = RenderSettings::new(tf.clone());
            s.shading.enabled = shading;
            s.clip_planes = vec![
                ClipPlane {
                    point: [c; 3],
                    normal: [0.3, -1.0, 0.2],
                },
                ClipPlane {
                    point: [c + 8.0, c, c],
                    normal: [-1.0, 0.1, 0.0],
                },
            ];
            s.cut_face_opacity = Some(0.6);
            s.crop = Some(([3.0, 2.0, 5.0], [36.0, 38.0, 33.0]));
            cases.push((
                format!("clipped shading {shading}"),
                s.clone(),
                &vol,
                None,
                persp(35.0),
            ));
            cases.push((
                format!("clipped ortho shading {shading}"),
                s,
                &vol,
                None,
                ortho,
            ));
            let mut s = RenderSettings::new(tf.clone());
            s.shading.enabled = shading;
            s.slices_in_view = vec![(Axis::Z, c + 3.0), (Axis::X, c - 6.0)];
            s.early_termination = 0.6;
            cases.push((
                format!("slices, early stop, shading {shading}"),
                s.clone(),
                &vol,
                None,
                persp(120.0),
            ));
            cases.push((
                format!("camera inside, shading {shading}"),
                s.clone(),
                &vol,
                None,
                inside,
            ));
            cases.push((
                format!("lens shading {shading}"),
                s.clone(),
                &coarse,
                Some(&lens),
                persp(60.0),
            ));
            let mut sl = RenderSettings::new(tf.clone());
            sl.shading.enabled = shading;
            for (i, az) in [15.0, 160.0, 290.0].into_iter().enumerate() {
                cases.push((
                    format!("lens az {az} shading {shading}"),
                    sl.clone(),
                    &coarse,
                    Some(&lens),
                    persp(az),
                ));
                sl.quality.samples_per_voxel = [2.3, 0.8, 1.0][i];
            }
            sl.clip_planes = vec![ClipPlane {
                point: [c; 3],
                normal: [0.2, 0.9, -0.3],
            }];
            sl.cut_face_opacity = Some(0.4);
            cases.push((
                format!("lens clipped ortho shading {shading}"),
                sl,
                &coarse,
                Some(&lens),
                ortho,
            ));
            cases.push((
                format!("non-cubic shading {shading}"),
                s.clone(),
                &odd,
                None,
                persp(300.0),
            ));
            cases.push((
                format!("thin shading {shading}"),
                s.clone(),
                &thin,
                None,
                persp(90.0),
            ));
            cases.push((
                format!("slab along x shading {shading}"),
                s.clone(),
                &slab,
                None,
                along_x,
            ));
            for (label, v) in [("y", &thin_y), ("z", &thin_z), ("2 x", &two_x)] {
                cases.push((
                    format!("thin {label} shading {shading}"),
                    s.clone(),
                    v,
                    None,
                    persp(70.0),
                ));
            }
        }
        // Other voxel types: the same field as u16 (scaled), i16 (scaled, shifted negative)
        // and f32 with NaN voxels, each with the transfer function mapped onto its values.
        let b = blobs(n);
        let wide = RenderVolume::from_volume(Volume::<u16>::from_fn(b.dims(), |x, y, z| {
            b.get(x, y, z) as u16 * 201 + (x as u16 % 3)
        }))
        .unwrap();
        let signed = RenderVolume::from_volume(Volume::<i16>::from_fn(b.dims(), |x, y, z| {
            b.get(x, y, z) as i16 * 90 - 9000 - (y as i16 % 2)
        }))
        .unwrap();
        let float = RenderVolume::from_volume(Volume::<f32>::from_fn(b.dims(), |x, y, z| {
            if (x * 7 + y * 13 + z * 3) % 61 == 0 {
                f32::NAN
            } else {
                b.get(x, y, z) as f32 / 255.0 + 0.001 * z as f32
            }
        }))
        .unwrap();
        let mapped = |lo: f64, hi: f64| {
            let mut t = tf.clone();
            t.domain = [lo, hi];
            for p in t.points.iter_mut() {
                p.value = lo + (hi - lo) * p.value / 255.0;
            }
            t
        };
        for (label, v, t) in [
            ("u16", &wide, mapped(0.0, 255.0 * 201.0 + 2.0)),
            ("i16", &signed, mapped(-9001.0, 255.0 * 90.0 - 9000.0)),
            ("f32", &float, mapped(0.0, 1.04)),
        ] {
            for shading in [false, true] {
                let mut s = RenderSettings::new(t.clone());
                s.shading.enabled = shading;
                cases.push((
                    format!("{label} shading {shading}"),
                    s.clone(),
                    v,
                    None,
                    persp(250.0),
                ));
                s.quality.samples_per_voxel = 1.7;
                cases.push((
                    format!("{label} ortho shading {shading}"),
                    s,
                    v,
                    None,
                    ortho,
                ));
            }
        }
        let mut two_d = tf.clone();
        two_d.widgets.push(Widget {
            value_range: [100.0, 255.0],
            gradient_range: [0.0, 40.0],
            color: [1.0, 0.4, 0.2],
            opacity: 0.5,
            profile: Default::default(),
        });
        two_d.widgets.push(Widget {
            value_range: [40.0, 120.0],
            gradient_range: [10.0, 200.0],
            color: [0.2, 0.9, 0.4],
            opacity: 0.3,
            profile: voltile_core::tf::OpacityProfile::Tent,
        });
        for shading in [false, true] {
            let mut s = RenderSettings::new(two_d.clone());
            s.shading.enabled = shading;
            cases.push((
                format!("2D shading {shading}"),
                s.clone(),
                &vol,
                None,
                persp(45.0),
            ));
            cases.push((
                format!("2D ortho shading {shading}"),
                s.clone(),
                &vol,
                None,
                ortho,
            ));
            s.quality.samples_per_voxel = 1.6;
            cases.push((
                format!("2D lens shading {shading}"),
                s,
                &coarse,
                Some(&lens),
                persp(200.0),
            ));
        }
        // Maximum intensity projection.
        for (label, v, t, lens_vol) in [
            ("u8", &vol, tf.clone(), None),
            ("lens", &coarse, tf.clone(), Some(&lens)),
            ("u16", &wide, mapped(0.0, 255.0 * 201.0 + 2.0), None),
            ("i16", &signed, mapped(-9001.0, 255.0 * 90.0 - 9000.0), None),
            ("f32", &float, mapped(0.0, 1.04), None),
        ] {
            let mut s = RenderSettings::new(t);
            s.mode = RenderMode::Mip;
            cases.push((format!("MIP {label}"), s.clone(), v, lens_vol, persp(130.0)));
            s.clip_planes = vec![ClipPlane {
                point: [c; 3],
                normal: [-0.4, 0.5, 0.8],
            }];
            s.quality.samples_per_voxel = 1.4;
            cases.push((format!("MIP {label} clipped ortho"), s, v, lens_vol, ortho));
        }
        let mut differ = 0;
        for (name, settings, context, lens, view) in cases {
            let scene = Scene {
                context,
                lens,
                settings,
            };
            let slow = frame_with(&scene, &view, None);
            // Every packet build this CPU runs.
            let mut builds = vec![packet::detect()];
            if packet::available() && packet::has_avx512() {
                builds = vec![Some(packet::Isa::Avx2), Some(packet::Isa::Avx512)];
            }
            let mut fast = slow.clone();
            for isa in builds {
                fast = frame_with(&scene, &view, isa);
                let bad = fast
                    .pixels
                    .chunks(4)
                    .zip(slow.pixels.chunks(4))
                    .filter(|(a, b)| a != b)
                    .count();
                assert_eq!(
                    bad, 0,
                    "{name} ({isa:?}): pixels differ between packets and single rays"
                );
            }
            assert!(
                fast.pixels.chunks(4).any(|p| p[0] > 20),
                "{name}: something visible"
            );
            differ += (fast.stats.samples != slow.stats.samples) as usize;
            // An odd tile of the packet render is the same part of the full frame.
            let tile = view.tile(PixelRect::new(7, 5, 23, 19));
            let t = frame_with(&scene, &tile, packet::detect());
            for y in 0..19u32 {
                for x in 0..23u32 {
                    assert_eq!(
                        t.pixel(x, y),
                        fast.pixel(x + 7, y + 5),
                        "{name}: tile pixel {x},{y}"
                    );
                }
            }
        }
        if packet::available() {
            // The packets did run (they take the union of their lanes' samples).
            assert!(differ > 10, "{differ}");
        }
    }

    /// A camera so far away that the sample indices along its rays would pass 2²³ (both paths
    /// used to step at one `k` for ever past 2²⁴) is refused; one just inside the limit
    /// (orthographic, so the volume fills the image) renders, packets equal to single rays.
    #[test]
    fn far_cameras_are_refused_or_finish() {
        let vol = RenderVolume::from_volume(blobs(24)).unwrap();
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 0.0,
                    rgba: [1.0, 1.0, 1.0, 0.0],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 0.8, 0.6, 0.3],
                },
            ],
        );
        let view = |dist: f64| {
            View::new(
                Camera::orbit([12.0; 3], dist, 30.0, 20.0).orthographic(30.0),
                12,
                10,
            )
        };
        for mode in [RenderMode::Composite, RenderMode::Mip] {
            let mut settings = RenderSettings::new(tf.clone());
            settings.mode = mode;
            let scene = Scene {
                context: &vol,
                lens: None,
                settings: settings.clone(),
            };
            // dt = 1 here: the limit is 2²³ world units to the far corner.
            for dist in [8.5e6, 3e7, 1e12] {
                assert!(FramePrep::new(&scene, &view(dist)).is_err(), "{dist}");
            }
            let (tx, rx) = std::sync::mpsc::channel();
            let vol = vol.clone();
            let v = view(8.3e6);
            std::thread::spawn(move || {
                let scene = Scene {
                    context: &vol,
                    lens: None,
                    settings,
                };
                let slow = frame_with(&scene, &v, None);
                let fast = frame_with(&scene, &v, packet::detect());
                let _ = tx.send((slow.pixels, fast.pixels));
            });
            // A liveness guard, not a timing: the frames take well under a second.
            let (slow, fast) = rx
                .recv_timeout(std::time::Duration::from_secs(300))
                .expect("the far-camera frames finish");
            assert!(
                slow.chunks(4).any(|p| p[0] > 20),
                "{mode:?}: something visible"
            );
            assert_eq!(slow, fast, "{mode:?}");
        }
    }
}
