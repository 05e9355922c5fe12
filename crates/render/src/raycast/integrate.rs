//! The integrators: what happens at the samples of a ray. Front-to-back compositing with
//! early termination and the probe threshold ([`Composite`], 1D or 2D tables, shaded or not),
//! maximum intensity projection ([`Mip`]) and the first isosurface crossing refined by
//! bisection ([`Iso`]), each a [`Marcher`] for [`traverse`], and Blinn-Phong lighting
//! ([`ShadeRay`]).

use super::classify::{Prep, SPEC_N};
use super::traverse::{Marcher, VoxRay, clamp3, run_visits, traverse};
use crate::volume::{Grid, SampleValue};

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
    pub(super) fn light(&self, g: [f32; 3], spec: &[f32; SPEC_N + 1]) -> Option<(f32, f32)> {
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
                // The two samples in order (a loop of two, unrolled by the compiler).
                for (v, ts, next_k) in [(v1, t, k + 1.0), (v2, t2, k + 2.0)] {
                    n += 1;
                    comp(&mut acc, v);
                    if !(acc[3] < lim) {
                        if self.hit.is_none() && acc[3] >= probe {
                            self.hit = Some(ts);
                        }
                        self.acc = acc;
                        self.samples += n as u64;
                        return (next_k, false);
                    }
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

pub(super) struct Mip<'g, 'p, T> {
    pub g: &'g Grid<'g, T>,
    pub p: &'p Prep<'p>,
    pub max: f32,
    pub t_max: f32,
    pub samples: u64,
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

/// The isosurface crossing between the sample `(pt, pv)` and the sample at `t` on the other
/// side of `iso`, by bisection. The two samples may lie far apart when the walk skipped cells
/// between them; those cells hold no crossing (their value range misses the isovalue), so the
/// crossing is still between the two samples: it is refined to the same precision as for
/// neighbouring samples `dt` apart (a missed crossing was a hole). Counts its samples.
pub(super) fn iso_refine<T: SampleValue>(
    g: &Grid<'_, T>,
    ray: &VoxRay,
    dt: f32,
    iso: f32,
    (pt, pv): (f32, f32),
    t: f32,
    samples: &mut u64,
) -> f32 {
    let (mut a, mut b) = (pt, t);
    let below_a = pv < iso;
    let mut iters = 8;
    let mut gap = t - pt;
    while gap > 1.5 * dt && iters < 24 {
        gap *= 0.5;
        iters += 1;
    }
    for _ in 0..iters {
        let m = 0.5 * (a + b);
        let vm = g.sample(ray.at(m));
        *samples += 1;
        if (vm < iso) == below_a {
            a = m;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}

pub(super) struct Iso<'g, 'p, T> {
    pub g: &'g Grid<'g, T>,
    pub p: &'p Prep<'p>,
    pub ray: VoxRay,
    pub iso: f32,
    pub prev: Option<(f32, f32)>,
    pub hit: Option<f32>,
    pub samples: u64,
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
        if let Some(prev) = self.prev
            && (prev.1 < self.iso) != (v < self.iso)
        {
            self.hit = Some(iso_refine(
                self.g,
                &self.ray,
                self.p.dt,
                self.iso,
                prev,
                t,
                &mut self.samples,
            ));
            return false;
        }
        self.prev = Some((t, v));
        true
    }
}

// Kept out of line: inlined into the (large) `cast`, the loop's state spills to the stack.
#[inline(never)]
#[allow(clippy::too_many_arguments)]
pub(super) fn run_composite<T: SampleValue, const TWO_D: bool, const SHADE: bool>(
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
