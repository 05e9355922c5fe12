//! Slice images: axial, coronal and sagittal planes at a position, or an arbitrary oblique plane,
//! sampled trilinearly from the context (or the lens where the plane passes through it) and shown
//! in grayscale window/level or through the transfer function.

use crate::scene::{Frame, MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE, Scene};
use crate::{RenderError, RenderVolume};
use rayon::prelude::*;
use voltile_core::camera::{Vec3, add, cross, normalize, scale};

/// Which plane to cut. Positions are world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SlicePlane {
    /// z = const; image x → right, y → down.
    Axial { z: f64 },
    /// y = const; image x → right, z → up.
    Coronal { y: f64 },
    /// x = const; image y → right, z → up.
    Sagittal { x: f64 },
    /// A plane through `center` with `normal`; `up` (projected into the plane) points up in the
    /// image; the image spans `width` world units horizontally.
    Oblique {
        center: Vec3,
        normal: Vec3,
        up: Vec3,
        width: f64,
    },
}

/// How a slice is coloured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SliceColor {
    /// Gray = (value − (level − window/2)) / window, clamped.
    WindowLevel { window: f64, level: f64 },
    /// The scene's transfer function (straight colour, alpha forced to 1 where there is data).
    TransferFunction,
}

/// Renders a slice image of `width` × `height` pixels. Pixels off the volume are transparent.
pub fn slice_image(
    scene: &Scene<'_>,
    plane: &SlicePlane,
    color: SliceColor,
    width: u32,
    height: u32,
) -> Result<Frame, RenderError> {
    if width == 0
        || height == 0
        || width > MAX_IMAGE_SIDE
        || height > MAX_IMAGE_SIDE
        || width as u64 * height as u64 > MAX_IMAGE_PIXELS
    {
        return Err(RenderError::ImageSize {
            width,
            height,
            why: "slice images need 1..=16384 pixels per side".into(),
        });
    }
    if let SliceColor::WindowLevel { window, level } = color
        && !(window > 0.0 && window.is_finite() && level.is_finite())
    {
        return Err(RenderError::Invalid(format!(
            "window {window} / level {level}: window must be positive"
        )));
    }
    let (lo, hi) = scene.context.bounds();
    // Origin of pixel (0, 0)'s top-left corner, and the world step per pixel along x and y.
    let (corner, du, dv) = match *plane {
        SlicePlane::Axial { z } => {
            let du = [(hi[0] - lo[0]) / width as f64, 0.0, 0.0];
            let dv = [0.0, (hi[1] - lo[1]) / height as f64, 0.0];
            ([lo[0], lo[1], z], du, dv)
        }
        SlicePlane::Coronal { y } => {
            let du = [(hi[0] - lo[0]) / width as f64, 0.0, 0.0];
            let dv = [0.0, 0.0, -(hi[2] - lo[2]) / height as f64];
            ([lo[0], y, hi[2]], du, dv)
        }
        SlicePlane::Sagittal { x } => {
            let du = [0.0, (hi[1] - lo[1]) / width as f64, 0.0];
            let dv = [0.0, 0.0, -(hi[2] - lo[2]) / height as f64];
            ([x, lo[1], hi[2]], du, dv)
        }
        SlicePlane::Oblique {
            center,
            normal,
            up,
            width: ww,
        } => {
            let bad = || {
                RenderError::Invalid(
                    "oblique slice needs a non-zero normal and an up not parallel to it".into(),
                )
            };
            let n = normalize(normal).ok_or_else(bad)?;
            let right = normalize(cross(up, n)).ok_or_else(bad)?;
            let upv = cross(n, right);
            if !(ww > 0.0 && ww.is_finite()) {
                return Err(RenderError::Invalid(format!(
                    "oblique slice width {ww} must be positive"
                )));
            }
            let px = ww / width as f64;
            let du = scale(right, px);
            let dv = scale(upv, -px);
            let corner = add(
                add(center, scale(du, -(width as f64) / 2.0)),
                scale(dv, -(height as f64) / 2.0),
            );
            (corner, du, dv)
        }
    };
    let tf_lut = scene.settings.tf.rasterize_1d(1024);
    let (d0, d1) = (scene.settings.tf.domain[0], scene.settings.tf.domain[1]);
    let inside = |v: &RenderVolume, p: Vec3| {
        let (a, b) = v.bounds();
        (0..3).all(|k| p[k] >= a[k] && p[k] <= b[k])
    };
    let mut frame = Frame::new(width, height);
    let w = width as usize;
    frame
        .pixels
        .par_chunks_mut(w * 4)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, px) in row.chunks_exact_mut(4).enumerate() {
                let p = add(
                    add(corner, scale(du, x as f64 + 0.5)),
                    scale(dv, y as f64 + 0.5),
                );
                let vol = match scene.lens {
                    Some(l) if inside(l, p) => l,
                    _ if inside(scene.context, p) => scene.context,
                    _ => continue,
                };
                let v = vol.sample_world(p) as f64;
                if v.is_nan() {
                    continue;
                }
                let out = match color {
                    SliceColor::WindowLevel { window, level } => {
                        let g = ((v - (level - window / 2.0)) / window).clamp(0.0, 1.0);
                        let q = (g * 255.0 + 0.5) as u8;
                        [q, q, q, 255]
                    }
                    SliceColor::TransferFunction => {
                        let t = ((v - d0) / (d1 - d0) * 1023.0 + 0.5).clamp(0.0, 1023.0) as usize;
                        let c = tf_lut.rgba[t];
                        let q = |f: f32| (f.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                        [q(c[0]), q(c[1]), q(c[2]), 255]
                    }
                };
                px.copy_from_slice(&out);
            }
        });
    Ok(frame)
}
