//! The ray caster, by layer (each in its own file, below this one):
//! - [`classify`]: per-frame lookup tables (opacity-corrected for the step, 1D or 2D) and which
//!   macro cells can contribute for the current transfer function or mode;
//! - [`traverse`]: a ray in voxel coordinates and the macro-cell walk (distance-field jumps,
//!   3D DDA, sample runs);
//! - [`integrate`]: the marchers at the samples (composite, MIP, isosurface) and lighting;
//! - [`intervals`]: ray–box tests, clip planes, crop box, the context / lens segments, slice
//!   planes;
//! - [`frame`]: frame preparation (validation, per-volume prep, screen bounds) and the cast of
//!   one ray;
//! - [`packet`]: eight rays in lockstep with AVX2 (its `driver` sets packets up from pixels, its
//!   `kernels` march them);
//!
//! and here, [`render_window`]: a window's pixels, by packets where they can run, else one ray
//! at a time, parallel over bands of rows.
//!
//! Samples along a ray sit at `t = k · dt` from the ray origin (k integer), each volume with its own
//! `dt` (its smallest voxel edge / samples per voxel); a frame's pixel rays have their origins
//! moved back from the eye by a per-pixel fraction of the context's step (jittered starts,
//! [`FramePrep::pixel_ray`]), so neighbouring rays sample at different depths; a segment `[a, b)` takes the samples with
//! `a ≤ t < b`, so context and lens segments that meet at the lens box neither overlap nor leave a
//! gap. Every pixel is computed independently from its full-image position: the output is
//! deterministic and independent of tiling and thread count.

// NaN-aware comparisons (`!(a < b)`) are intended throughout.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod classify;
mod frame;
mod integrate;
mod intervals;
mod packet;
mod traverse;

pub(crate) use frame::{BrickClip, FramePrep, PixelOut, finish_pixel};
#[cfg(test)]
pub(crate) use packet::builds as packet_builds;

use crate::scene::{Frame, FrameStats};
use rayon::prelude::*;

/// Rows per parallel band.
const BAND: usize = 8;

/// Ray casts the view's window at full resolution (no image scaling, no overlays).
pub(crate) fn render_window(prep: &FramePrep<'_>) -> Frame {
    let win = prep.view.window;
    let mut frame = Frame::new(win.width, win.height);
    let samples = render_window_into(prep, &mut frame.pixels);
    frame.stats = FrameStats {
        rays: win.width as u64 * win.height as u64,
        samples,
        seconds: 0.0,
    };
    frame
}

/// Ray casts the view's window into `pixels` (four values per pixel, rows top first, the
/// window's size): RGBA8 over the background, or premultiplied RGBA as the rays ended
/// ([`PixelOut`]). Returns the samples taken.
pub(crate) fn render_window_into<P: PixelOut>(prep: &FramePrep<'_>, pixels: &mut [P]) -> u64 {
    let win = prep.view.window;
    let w = win.width as usize;
    let s = &prep.scene.settings;
    let bg = s.background;
    // Full-image pixel rectangle that can see any volume; rays outside it miss every box.
    let bounds = prep.screen_bounds();
    // Packets of 4 × 2 pixels (every mode) where this CPU runs them.
    let packets = prep
        .simd
        .and_then(|isa| packet::render_packets(prep, isa, bounds, pixels));
    match packets {
        Some(samples) => samples,
        None => {
            let (cx0, cy0, cx1, cy1) = bounds;
            pixels
                .par_chunks_mut(BAND * w * 4)
                .enumerate()
                .map(|(band, chunk)| {
                    let mut n = 0u64;
                    for (r, row) in chunk.chunks_exact_mut(w * 4).enumerate() {
                        let yi = win.y as i64 + (band * BAND + r) as i64;
                        for (x, px) in row.chunks_exact_mut(4).enumerate() {
                            let xi = win.x as i64 + x as i64;
                            if xi < cx0 || xi > cx1 || yi < cy0 || yi > cy1 {
                                P::put(px, [0.0; 4], bg);
                                continue;
                            }
                            let (o, d, lead) = prep.pixel_ray(xi, yi);
                            let res = prep.cast(o, d, lead, None);
                            n += res.samples;
                            P::put(px, res.rgba, bg);
                        }
                    }
                    n
                })
                .sum()
        }
    }
}

/// Volumes and frames that the tests of several layers share.
#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod fixtures {
    use super::*;
    use crate::scene::{Scene, View};
    use voltile_core::{Dims, Volume};

    /// Two Gaussian blobs and a thin spherical shell (like the benchmark volume), u8.
    pub(super) fn blobs(n: u64) -> Volume<u8> {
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

    /// The frame of `view` with composite rays in packets (`simd`) or one by one.
    pub(super) fn frame_with(scene: &Scene<'_>, view: &View, simd: Option<packet::Isa>) -> Frame {
        let mut prep = FramePrep::new(scene, view).unwrap();
        prep.simd = simd;
        render_window(&prep)
    }
}
