//! What the render examples (and the jitter test) share: CPU time, the benchmark volume and
//! PSNR. Not an example itself (cargo finds examples as `examples/*.rs`).
#![allow(dead_code)]

use voltile_core::tf::{ControlPoint, TransferFunction};
use voltile_core::{Dims, Volume};
use voltile_render::Frame;

/// Process CPU seconds (user + system), from `/proc/self/stat`.
pub fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|x| x.1).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 (utime, stime, in ticks) are the 12th and 13th after the command name.
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

/// The "blobs" field of the benchmarks: six Gaussian blobs plus a faint shell, 0..255 as f32
/// (before rounding), computed slab by slab on the rayon pool.
pub fn blobs_field(n: u64) -> Volume<f32> {
    let blobs: [([f32; 3], f32, f32); 6] = [
        ([0.35, 0.4, 0.45], 0.16, 1.0),
        ([0.65, 0.55, 0.4], 0.12, 0.9),
        ([0.5, 0.7, 0.65], 0.1, 0.8),
        ([0.3, 0.7, 0.3], 0.08, 0.85),
        ([0.7, 0.3, 0.7], 0.09, 0.95),
        ([0.55, 0.45, 0.75], 0.07, 0.7),
    ];
    let inv = 1.0 / n as f32;
    let side = n as usize;
    let mut data = vec![0f32; side * side * side];
    use rayon::prelude::*;
    data.par_chunks_mut(side * side)
        .enumerate()
        .for_each(|(z, slab)| {
            let w = (z as f32 + 0.5) * inv;
            for y in 0..side {
                let v = (y as f32 + 0.5) * inv;
                for x in 0..side {
                    let u = (x as f32 + 0.5) * inv;
                    let mut f = 0.0f32;
                    for (c, r, a) in blobs {
                        let d2 = (u - c[0]).powi(2) + (v - c[1]).powi(2) + (w - c[2]).powi(2);
                        f += a * (-d2 / (r * r)).exp();
                    }
                    let rr = ((u - 0.5).powi(2) + (v - 0.5).powi(2) + (w - 0.5).powi(2)).sqrt();
                    f += 0.35 * (-((rr - 0.42) / 0.015).powi(2)).exp();
                    slab[y * side + x] = f.min(1.0) * 255.0;
                }
            }
        });
    Volume::from_vec(Dims::new(n, n, n), data).expect("sizes match")
}

/// The "blobs" volume of the benchmarks and the profiler: [`blobs_field`] rounded to u8.
pub fn blobs(n: u64) -> Volume<u8> {
    let f = blobs_field(n);
    let data = f.data().iter().map(|v| v.round() as u8).collect();
    Volume::from_vec(f.dims(), data).expect("sizes match")
}

/// The CT head phantom (`voltile_formats::synth_ct`, i16 HU) at `dims`, unit spacing.
pub fn ct_head(dims: Dims) -> Volume<i16> {
    use voltile_formats::synth_ct::{self, CtPhantom};
    Volume::from_fn(dims, |x, y, z| {
        synth_ct::voxel_value(CtPhantom::Head, dims, x, y, z)
    })
}

fn point(value: f64, rgba: [f32; 4]) -> ControlPoint {
    ControlPoint { value, rgba }
}

/// Skin faint, bone opaque (HU): the kind of function that shows rings (a narrow opacity rise).
pub fn ct_tf() -> TransferFunction {
    TransferFunction::from_points(
        [-1024.0, 3071.0],
        vec![
            point(-1024.0, [0.0, 0.0, 0.0, 0.0]),
            point(-300.0, [0.0, 0.0, 0.0, 0.0]),
            point(-100.0, [0.9, 0.6, 0.5, 0.12]),
            point(100.0, [0.9, 0.6, 0.5, 0.12]),
            point(200.0, [0.9, 0.6, 0.5, 0.0]),
            point(300.0, [0.95, 0.92, 0.85, 0.0]),
            point(500.0, [0.97, 0.95, 0.9, 0.9]),
            point(3071.0, [1.0, 1.0, 1.0, 1.0]),
        ],
    )
}

/// PSNR (dB) of the RGB channels of `a` against `r`, after a `k`×`k` box filter of both (`k` =
/// 1: plain PSNR; 4: the low-frequency error, i.e. rings and bands, with fine noise averaged
/// away as the eye does at a distance).
pub fn psnr(a: &Frame, r: &Frame, k: u32) -> f64 {
    let (w, h) = (a.width, a.height);
    let blur = |f: &Frame, x0: u32, y0: u32, c: usize| -> f64 {
        let mut s = 0.0;
        for y in y0..y0 + k {
            for x in x0..x0 + k {
                s += f.pixel(x, y)[c] as f64;
            }
        }
        s / (k * k) as f64
    };
    let (mut se, mut n) = (0.0f64, 0.0f64);
    for y0 in (0..=h - k).step_by(k as usize) {
        for x0 in (0..=w - k).step_by(k as usize) {
            for c in 0..3 {
                let d = blur(a, x0, y0, c) - blur(r, x0, y0, c);
                se += d * d;
                n += 1.0;
            }
        }
    }
    let mse = se / n.max(1.0);
    if mse == 0.0 {
        return f64::INFINITY;
    }
    10.0 * (255.0f64 * 255.0 / mse).log10()
}
