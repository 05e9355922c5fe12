//! What the render examples (and the jitter test) share: CPU time, the benchmark volume and
//! PSNR. Not an example itself (cargo finds examples as `examples/*.rs`).
#![allow(dead_code)]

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

/// The "blobs" volume of benches/peers.rs (six Gaussian blobs plus a faint shell).
pub fn blobs(n: u64) -> Volume<u8> {
    let blobs: [([f32; 3], f32, f32); 6] = [
        ([0.35, 0.4, 0.45], 0.16, 1.0),
        ([0.65, 0.55, 0.4], 0.12, 0.9),
        ([0.5, 0.7, 0.65], 0.1, 0.8),
        ([0.3, 0.7, 0.3], 0.08, 0.85),
        ([0.7, 0.3, 0.7], 0.09, 0.95),
        ([0.55, 0.45, 0.75], 0.07, 0.7),
    ];
    let inv = 1.0 / n as f32;
    Volume::from_fn(Dims::new(n, n, n), |x, y, z| {
        let (u, v, w) = (
            (x as f32 + 0.5) * inv,
            (y as f32 + 0.5) * inv,
            (z as f32 + 0.5) * inv,
        );
        let mut f = 0.0f32;
        for (c, r, a) in blobs {
            let d2 = (u - c[0]).powi(2) + (v - c[1]).powi(2) + (w - c[2]).powi(2);
            f += a * (-d2 / (r * r)).exp();
        }
        let rr = ((u - 0.5).powi(2) + (v - 0.5).powi(2) + (w - 0.5).powi(2)).sqrt();
        f += 0.35 * (-((rr - 0.42) / 0.015).powi(2)).exp();
        (f.min(1.0) * 255.0).round() as u8
    })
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
