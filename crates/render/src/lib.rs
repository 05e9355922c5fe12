//! CPU volume ray caster for Voltile (seed §3.2–3.5): direct volume rendering (front-to-back
//! compositing, trilinear sampling, post-classification through the transfer function, early ray
//! termination, empty-space skipping over 4³ macro cells checked against the current transfer
//! function), maximum intensity projection, shaded isosurfaces (first hit + bisection), all
//! three marched in AVX2 packets of eight where the CPU has it, bit-identical to the scalar
//! path, Blinn-Phong shading with gradient normals, a context volume plus a finer lens
//! volume in one image, up to six clip planes and a crop box with optional cut faces,
//! axis-aligned and oblique slice images, probing, overlays, tiles and stereo (through [`View`]), and quality control (image scale ×
//! samples per voxel, a progressive sequence and an adaptive controller).
//!
//! The renderer works on in-memory typed volumes ([`RenderVolume`]: u8, u16, i16 and f32 are
//! sampled in their own type, never converted to f32 as a whole). It never sees the store: the
//! [`BrickSource`] trait is how a context level and a lens region are loaded, by the store adapter
//! in the CLI, by a network client, or by [`MemorySource`] in tests. Output is plain RGBA8 pixels
//! ([`Frame`]); encoding is someone else's job. Depends only on `voltile-core` (camera and
//! transfer-function model live there), `rayon`, `serde` and `tracing`.
//!
//! Sort-last (data-parallel) rendering: [`KdBricks`] cuts a volume into bricks and orders them
//! for a view, [`render_brick`] renders one brick (with its ghost layer) into a
//! [`PremultipliedImage`] holding exactly its share of every ray's samples, and
//! [`composite_over`] puts the images together (the transport is the cluster crate's).
//!
//! Main entry points: [`render`], [`probe`], [`slice_image`], [`AdaptiveQuality`],
//! [`progressive_sequence`], [`render_brick`].

mod brick;
mod overlay;
mod quality;
mod raycast;
mod scene;
mod slice;
mod volume;

pub use brick::{
    KdBricks, MAX_BRICKS, NO_EARLY_TERMINATION, PremultipliedImage, composite_over,
    composite_under, finish_into, finish_span, ghost_voxels, render_brick,
};
pub use quality::{AdaptiveQuality, progressive_sequence};
pub use scene::{
    Axis, ClipPlane, Frame, FrameStats, Light, MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE, Overlays, Quality,
    RenderMode, RenderSettings, Scene, Shading, View,
};
pub use slice::{SliceColor, SlicePlane, slice_image};
pub use volume::{
    BrickSource, MACRO_CELL, MacroCells, MemorySource, Placement, RenderVolume, SampleValue,
    VolumeData, choose_level, load_context, load_lens,
};

use thiserror::Error;
use voltile_core::camera::{CameraError, PixelRect};
use voltile_core::tf::TfError;

/// Errors from the renderer. Bad input (sizes, cameras, transfer functions) is refused here with
/// a message; nothing in this crate panics on it.
#[derive(Debug, Error)]
pub enum RenderError {
    #[error("image size {width}×{height} refused: {why}")]
    ImageSize {
        width: u32,
        height: u32,
        why: String,
    },
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error(transparent)]
    TransferFunction(#[from] TfError),
    #[error("render volume: {0}")]
    Volume(String),
    #[error("brick source: {0}")]
    Source(String),
    #[error("render settings: {0}")]
    Invalid(String),
}

/// Renders a view of a scene: ray casting at the settings' quality (rendering smaller and
/// upscaling when `image_scale` < 1), then overlays. The frame has the view window's size.
///
/// Tiles: a view whose window is a tile of the full image gives exactly those pixels of the
/// full-image render, at every image scale. At scale `s` the full image is ray cast at
/// `round(w·s) × round(h·s)` pixels and bilinearly upscaled; a tile ray casts only its part of
/// that small image (plus one pixel of margin) and upscales from full-image positions, so the
/// stitched tiles are bit-identical to the whole frame.
pub fn render(scene: &Scene<'_>, view: &View) -> Result<Frame, RenderError> {
    view.validate()?;
    let start = std::time::Instant::now();
    let scale = scene.settings.quality.image_scale;
    let mut frame = if scale < 1.0 {
        let inner = scaled_view(view, scale);
        let prep = raycast::FramePrep::new(scene, &inner)?;
        let small = raycast::render_window(&prep);
        let mut f = upscale(&small, &inner, view);
        f.stats = small.stats;
        f
    } else {
        let prep = raycast::FramePrep::new(scene, view)?;
        raycast::render_window(&prep)
    };
    overlay::draw(scene, view, &mut frame);
    frame.stats.seconds = start.elapsed().as_secs_f64();
    tracing::debug!(
        width = frame.width,
        height = frame.height,
        samples = frame.stats.samples,
        ms = frame.stats.seconds * 1e3,
        "rendered frame"
    );
    Ok(frame)
}

/// The same view at a lower resolution: the full image scaled (at least 1 pixel) and the window
/// scaled outwards with one pixel of margin on every side (clamped to the small image), so that
/// every bilinear tap the upscale of this window needs lies inside it.
fn scaled_view(view: &View, s: f32) -> View {
    let s = s as f64;
    let fw = ((view.full_width as f64 * s).round() as u32).max(1);
    let fh = ((view.full_height as f64 * s).round() as u32).max(1);
    let (sx, sy) = (
        fw as f64 / view.full_width as f64,
        fh as f64 / view.full_height as f64,
    );
    let w = view.window;
    let lo =
        |v: u32, sc: f64, n: u32| (((v as f64 * sc).floor() as i64 - 1).max(0) as u32).min(n - 1);
    let hi = |v: u32, sc: f64, n: u32, l: u32| {
        (((v as f64 * sc).ceil() as i64 + 1).min(n as i64) as u32).max(l + 1)
    };
    let x0 = lo(w.x, sx, fw);
    let y0 = lo(w.y, sy, fh);
    let x1 = hi(w.x + w.width, sx, fw, x0);
    let y1 = hi(w.y + w.height, sy, fh, y0);
    View {
        full_width: fw,
        full_height: fh,
        window: PixelRect::new(x0, y0, x1 - x0, y1 - y0),
        ..*view
    }
}

/// Bilinear upscale of a frame rendered for `inner` (a window of the small image) to `outer`'s
/// window. Each output pixel is computed from its position in the whole output image and the
/// small image's pixels, clamped at the small image's edges only (never at the window's), so a
/// tile of a scaled render equals the same pixels of the whole scaled render.
fn upscale(small: &Frame, inner: &View, outer: &View) -> Frame {
    use rayon::prelude::*;
    let ow = outer.window;
    let mut out = Frame::new(ow.width, ow.height);
    let sx = inner.full_width as f64 / outer.full_width as f64;
    let sy = inner.full_height as f64 / outer.full_height as f64;
    // Whole-small-image coordinate → (index into the window, weight of the next pixel /256).
    let taps = |o: u32, sc: f64, n: u32, w0: u32, wn: u32| {
        let f = (o as f64 + 0.5) * sc - 0.5;
        let f0 = f.floor();
        let t = ((f - f0) * 256.0).round() as u32;
        let last = n as i64 - 1;
        let local = |i: i64| (i.clamp(0, last) - w0 as i64).clamp(0, wn as i64 - 1) as usize;
        (local(f0 as i64), local(f0 as i64 + 1), t)
    };
    let (iw, ih) = (small.width, small.height);
    // Per output column: the two source columns (byte offsets) and the weight.
    let cols: Vec<(usize, usize, u32)> = (0..ow.width)
        .map(|x| {
            let (a, b, t) = taps(ow.x + x, sx, inner.full_width, inner.window.x, iw);
            (a * 4, b * 4, t)
        })
        .collect();
    let row_bytes = small.width as usize * 4;
    let width = ow.width as usize * 4;
    // Across, once per row of the small image: each output column's two taps blended, 8-bit
    // fixed point (at most 255 · 256, so it fits u16). Each small row serves 1 / scale output
    // rows, and the pass down them is then a plain loop over arrays (it vectorises).
    let mut across = vec![0u16; ih as usize * width];
    across
        .par_chunks_mut(width)
        .zip(small.pixels.par_chunks(row_bytes))
        .for_each(|(h, src)| {
            for (hp, &(xa, xb, tx)) in h.chunks_exact_mut(4).zip(&cols) {
                for k in 0..4 {
                    hp[k] = (src[xa + k] as u32 * (256 - tx) + src[xb + k] as u32 * tx) as u16;
                }
            }
        });
    out.pixels
        .par_chunks_mut(width)
        .enumerate()
        .for_each(|(y, row)| {
            let (ya, yb, ty) = taps(ow.y + y as u32, sy, inner.full_height, inner.window.y, ih);
            let (top, bot) = (
                &across[ya * width..(ya + 1) * width],
                &across[yb * width..(yb + 1) * width],
            );
            let (wa, wb) = (256 - ty, ty);
            for ((px, &a), &b) in row.iter_mut().zip(top).zip(bot) {
                *px = ((a as u32 * wa + b as u32 * wb + (1 << 15)) >> 16) as u8;
            }
        });
    out
}

/// Which volume a probe hit came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProbeSource {
    Context,
    Lens,
}

/// The result of [`probe`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeHit {
    /// World (physical) position of the hit.
    pub world: [f64; 3],
    /// Continuous voxel coordinates in the volume that was hit (voxel centres at integers).
    pub voxel: [f64; 3],
    /// The nearest voxel's index.
    pub voxel_index: [u64; 3],
    /// The original data value at that voxel.
    pub value: f64,
    pub source: ProbeSource,
    /// Distance along the ray from its origin.
    pub t: f64,
}

/// Probes full-image pixel (`x`, `y`) (pixel centres at +0.5): the first point along its ray
/// where the accumulated opacity reaches `opacity_threshold` (composite mode), the isosurface hit
/// (isosurface mode), or the maximum (MIP). `Ok(None)` when the ray finds nothing.
pub fn probe(
    scene: &Scene<'_>,
    view: &View,
    x: f64,
    y: f64,
    opacity_threshold: f32,
) -> Result<Option<ProbeHit>, RenderError> {
    view.validate()?;
    if !(x >= 0.0 && y >= 0.0 && x <= view.full_width as f64 && y <= view.full_height as f64) {
        return Err(RenderError::Invalid(format!(
            "probe position ({x}, {y}) lies outside the {}×{} image",
            view.full_width, view.full_height
        )));
    }
    let prep = raycast::FramePrep::new(scene, view)?;
    let (o, d) = prep.ray(x, y);
    let th = opacity_threshold.clamp(1e-6, 1.0);
    let res = prep.cast(o, d, 0.0, Some(th));
    Ok(res.hit.map(|(vi, t)| {
        let vol = if vi == 0 {
            scene.context
        } else {
            scene.lens.unwrap_or(scene.context)
        };
        let world = voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        let (value, voxel_index) = vol.value_at_world(world);
        ProbeHit {
            world,
            voxel: vol.world_to_voxel(world),
            voxel_index,
            value,
            source: if vi == 0 {
                ProbeSource::Context
            } else {
                ProbeSource::Lens
            },
            t,
        }
    }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use voltile_core::camera::{Camera, PixelRect};

    /// The two-pass upscale (across once per small row, then down) gives, byte for byte, the
    /// bilinear blend written out per output pixel: the two taps of the whole-image position in
    /// each direction (clamped at the small image's edges), 8-bit weights, rounded once. For
    /// the whole image and for a tile, at several scales.
    #[test]
    fn the_upscale_is_the_bilinear_blend_of_each_pixel() {
        let cam = Camera::look_at([0.0, -5.0, 0.0], [0.0; 3], [0.0, 0.0, 1.0]);
        let whole = View::new(cam, 203, 131);
        for view in [whole, whole.tile(PixelRect::new(37, 20, 90, 77))] {
            for scale in [0.35f32, 0.5, 0.77] {
                let inner = scaled_view(&view, scale);
                let mut small = Frame::new(inner.window.width, inner.window.height);
                let mut seed = 12345u32;
                for b in small.pixels.iter_mut() {
                    seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    *b = (seed >> 24) as u8;
                }
                let out = upscale(&small, &inner, &view);
                // One direction's taps: small-window indices of the two pixels and the weight.
                let tap = |o: u32, full_out: u32, full_in: u32, w0: u32, wn: u32| {
                    let f = (o as f64 + 0.5) * full_in as f64 / full_out as f64 - 0.5;
                    let t = ((f - f.floor()) * 256.0).round() as u32;
                    let at = |i: f64| {
                        let i = (i as i64).clamp(0, full_in as i64 - 1) - w0 as i64;
                        i.clamp(0, wn as i64 - 1) as u32
                    };
                    (at(f.floor()), at(f.floor() + 1.0), t)
                };
                let w = view.window;
                for y in 0..w.height {
                    let (ya, yb, ty) = tap(
                        w.y + y,
                        view.full_height,
                        inner.full_height,
                        inner.window.y,
                        small.height,
                    );
                    for x in 0..w.width {
                        let (xa, xb, tx) = tap(
                            w.x + x,
                            view.full_width,
                            inner.full_width,
                            inner.window.x,
                            small.width,
                        );
                        let (a, b) = (small.pixel(xa, ya), small.pixel(xb, ya));
                        let (c, d) = (small.pixel(xa, yb), small.pixel(xb, yb));
                        let want: [u8; 4] = std::array::from_fn(|k| {
                            let top = a[k] as u32 * (256 - tx) + b[k] as u32 * tx;
                            let bot = c[k] as u32 * (256 - tx) + d[k] as u32 * tx;
                            ((top * (256 - ty) + bot * ty + (1 << 15)) >> 16) as u8
                        });
                        assert_eq!(out.pixel(x, y), want, "scale {scale} pixel ({x}, {y})");
                    }
                }
            }
        }
    }
}
