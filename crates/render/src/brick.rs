//! Sort-last (data-parallel) rendering: the volume cut into bricks, each rendered on its own
//! into a premultiplied image, the images composited in visibility order with "over".
//!
//! - [`KdBricks`]: a kd split of a volume into 2^k bricks (every level of the tree cuts every
//!   node along one axis, the longest, at its middle voxel, so the bricks form a grid of
//!   `2^kx × 2^ky × 2^kz`), the brick of each rank, and the visibility order from a view
//!   ([`KdBricks::front_to_back`], built from [`KdBricks::low_in_front`] per node: the order
//!   in which radix-k compositing puts the bricks' images together).
//! - [`render_brick`]: one brick's image. The brick's volume holds its own voxels and a ghost
//!   layer ([`ghost_voxels`]) so that every sample inside the brick interpolates (and takes its
//!   gradient from) the same voxels as in the whole volume. Each ray is clipped against the
//!   *whole* volume's box, as the single-process render clips it, and keeps only the samples
//!   whose index lies in its window through the brick's own box: the samples of a ray sit at
//!   the same `t = k·dt` in every brick (same camera, jitter and step), and the index ranges of
//!   neighbouring bricks meet at one number per face, so the bricks partition the samples of
//!   the single-process ray exactly.
//! - [`PremultipliedImage`], [`composite_over`] / [`composite_under`] and
//!   [`PremultipliedImage::finish`]: premultiplied RGBA as f32, "over" with the formula the
//!   rays accumulate with, and the background put under at the end as a frame's pixels are.
//!
//! Why the composite is not bit-identical to the single-process render (it agrees within one
//! level of 255 per channel, which the tests check): a brick samples in its own voxel
//! coordinates (the ray's origin converted relative to the brick's corner, in f32), so sample
//! positions and hence trilinear values differ in the last bits; and "over" of partial
//! results, `(a over b) over c` against `a over (b over c)`, is associative in exact
//! arithmetic only. Early ray termination is off in a brick (a brick cannot know the opacity in
//! front of it), so the single-process render to compare with must have it off too (`voltile
//! render --no-early-termination`); with it on, the single-process ray stops at 99 % opacity
//! and its image differs by up to 1 % of the colour behind that point.

use crate::RenderError;
use crate::raycast::{BrickClip, FramePrep, finish_pixel, render_window_into};
use crate::scene::{Frame, RenderMode, RenderSettings, Scene, View};
use crate::volume::Placement;
use voltile_core::camera::PixelRect;
use voltile_core::{Dims, Region};

/// The accumulated opacity at which a brick's rays stop: never (opacity stays ≤ 1).
pub const NO_EARLY_TERMINATION: f32 = 2.0;

/// Most bricks of a split.
pub const MAX_BRICKS: usize = 1 << 12;

/// Voxels of ghost layer a brick needs around its own voxels for `settings`: one for the
/// trilinear footprint of its samples, two when gradients are taken (shading or a 2D transfer
/// function: the gradient's four samples lie one voxel further out than the sample).
pub fn ghost_voxels(settings: &RenderSettings) -> u64 {
    if settings.shading.enabled || settings.tf.is_2d() {
        2
    } else {
        1
    }
}

/// A kd split of a volume of `dims` voxels into `2^k` bricks (see the module notes). Brick
/// `b`'s side at tree level `l` is bit `k − 1 − l` of `b`, so bricks `b` and `b ^ 1` are the
/// deepest siblings and `b ^ (1 << r)` is `b`'s partner in round `r` of binary swap.
#[derive(Debug, Clone, PartialEq)]
pub struct KdBricks {
    dims: Dims,
    placement: Placement,
    /// The axis cut at each level, root first.
    axes: Vec<usize>,
}

impl KdBricks {
    /// Splits a volume of `dims` voxels placed at `placement` into `n` bricks; `n` must be a
    /// power of two with every brick at least one voxel along every axis.
    pub fn new(dims: Dims, placement: Placement, n: usize) -> Result<KdBricks, RenderError> {
        if n == 0 || !n.is_power_of_two() || n > MAX_BRICKS {
            return Err(RenderError::Invalid(format!(
                "sort-last rendering needs a power of two of bricks (1, 2, 4, 8, … up to \
                 {MAX_BRICKS}), not {n}"
            )));
        }
        let d = dims.to_array();
        let s = placement.spacing.to_array();
        let mut cuts = [0u32; 3];
        let mut axes = Vec::new();
        for _ in 0..n.trailing_zeros() {
            // The shortest node along each axis after the cuts so far: the split halves with
            // floor and ceil, so floor(d / 2^c) voxels.
            let shortest = |a: usize| d[a] >> cuts[a];
            let best = (0..3)
                .filter(|&a| shortest(a) >= 2)
                .max_by(|&a, &b| {
                    (shortest(a) as f64 * s[a])
                        .total_cmp(&(shortest(b) as f64 * s[b]))
                        .then(b.cmp(&a))
                })
                .ok_or_else(|| {
                    RenderError::Invalid(format!(
                        "a {dims} volume cannot be cut into {n} bricks of at least one voxel"
                    ))
                })?;
            cuts[best] += 1;
            axes.push(best);
        }
        Ok(KdBricks {
            dims,
            placement,
            axes,
        })
    }

    /// The number of bricks.
    pub fn len(&self) -> usize {
        1 << self.axes.len()
    }

    /// Whether there are no bricks (never: a split has at least one).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The tree's depth: log2 of the bricks (binary swap's rounds).
    pub fn rounds(&self) -> usize {
        self.axes.len()
    }

    /// The voxels of the whole volume.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// The node containing brick `b` at tree level `level` (the root at 0, the brick itself at
    /// [`Self::rounds`]).
    fn node(&self, b: usize, level: usize) -> Region {
        let k = self.axes.len();
        let mut r = self.dims.full_region();
        for (l, &a) in self.axes.iter().enumerate().take(level) {
            let mid = r.min[a] + (r.max[a] - r.min[a]) / 2;
            if (b >> (k - 1 - l)) & 1 == 0 {
                r.max[a] = mid;
            } else {
                r.min[a] = mid;
            }
        }
        r
    }

    /// The voxels brick `b` owns (`b < len()`).
    pub fn brick(&self, b: usize) -> Region {
        self.node(b, self.axes.len())
    }

    /// Brick `b`'s voxels with `ghost` voxels more on every side, within the volume.
    pub fn ghosted(&self, b: usize, ghost: u64) -> Region {
        let r = self.brick(b);
        let d = self.dims.to_array();
        Region::new(
            r.min.map(|v| v.saturating_sub(ghost)),
            std::array::from_fn(|a| (r.max[a] + ghost).min(d[a])),
        )
    }

    /// World position of the plane at voxel boundary `i` along `axis`.
    fn plane(&self, axis: usize, i: u64) -> f64 {
        self.placement.origin[axis] + i as f64 * self.placement.spacing.to_array()[axis]
    }

    /// At round `round` of binary swap (tree level `rounds − 1 − round`), whether the low
    /// half of the node that holds brick `b` (the side with bit `round` of the brick index
    /// clear) lies in front of the high half for every ray of `view`: a perspective eye on
    /// the low side of the cut (rays cross it from low to high), or orthographic rays that
    /// run towards the high side.
    pub fn low_in_front(&self, b: usize, round: usize, view: &View) -> bool {
        let level = self.axes.len() - 1 - round;
        let a = self.axes[level];
        let node = self.node(b, level);
        let mid = node.min[a] + (node.max[a] - node.min[a]) / 2;
        if view.frustum.orthographic {
            // The rays' direction (a camera that does not validate renders nothing).
            view.camera
                .validate()
                .map_or(true, |basis| basis.forward[a] >= 0.0)
        } else {
            view.camera.eye[a] < self.plane(a, mid)
        }
    }

    /// Every brick, front to back for `view`: at each node the half in front first.
    pub fn front_to_back(&self, view: &View) -> Vec<usize> {
        let mut order = vec![0usize];
        // Level by level, each node's two halves in their order: bit `k − 1 − l` of the index.
        let k = self.axes.len();
        for level in 0..k {
            let bit = 1 << (k - 1 - level);
            order = order
                .into_iter()
                .flat_map(|b| {
                    if self.low_in_front(b, k - 1 - level, view) {
                        [b, b | bit]
                    } else {
                        [b | bit, b]
                    }
                })
                .collect();
        }
        order
    }

    /// The clip of brick `b`'s rays ([`BrickClip`]).
    fn clip(&self, b: usize) -> BrickClip {
        let own = self.brick(b);
        let d = self.dims.to_array();
        let o = self.placement.origin;
        let s = self.placement.spacing.to_array();
        BrickClip {
            // As `RenderVolume::bounds` computes the whole volume's box.
            volume_box: (o, std::array::from_fn(|a| o[a] + d[a] as f64 * s[a])),
            lo: std::array::from_fn(|a| {
                if own.min[a] == 0 {
                    f64::NEG_INFINITY
                } else {
                    self.plane(a, own.min[a])
                }
            }),
            hi: std::array::from_fn(|a| {
                if own.max[a] >= d[a] {
                    f64::INFINITY
                } else {
                    self.plane(a, own.max[a])
                }
            }),
        }
    }
}

/// A premultiplied RGBA image as f32, rows top first, four values per pixel: a brick's rays
/// as they ended (no background), or a composite of several.
#[derive(Debug, Clone, PartialEq)]
pub struct PremultipliedImage {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<f32>,
    /// The pixels that may hold anything (image coordinates; width or height 0 when none):
    /// every pixel outside is transparent. A brick's image is its projection's rectangle, so
    /// compositing need only look there.
    pub busy: PixelRect,
}

impl PremultipliedImage {
    /// A transparent image (`busy` the whole image: what it holds is for the caller to write).
    pub fn new(width: u32, height: u32) -> PremultipliedImage {
        PremultipliedImage {
            width,
            height,
            rgba: vec![0.0; width as usize * height as usize * 4],
            busy: PixelRect::full(width, height),
        }
    }

    /// The frame: every pixel over the straight RGBA `background`, as a single-process
    /// frame's pixels are finished.
    pub fn finish(&self, background: [f32; 4]) -> Frame {
        let mut f = Frame::new(self.width, self.height);
        finish_into(&self.rgba, background, &mut f.pixels);
        f
    }
}

/// Premultiplied RGBA `rgba` (four values per pixel) over the straight RGBA `background`
/// into RGBA8 `out` (as long), as a single-process frame's pixels are finished; in parallel.
pub fn finish_into(rgba: &[f32], background: [f32; 4], out: &mut [u8]) {
    use rayon::prelude::*;
    // In blocks of 16 Ki pixels over the threads.
    const BLOCK: usize = 1 << 16;
    out.par_chunks_mut(BLOCK)
        .zip(rgba.par_chunks(BLOCK))
        .for_each(|(out, rgba)| finish_span(rgba, background, out));
}

/// [`finish_into`] on this thread alone (for short spans, where handing work to the thread
/// pool costs more than it saves). Eight pixels at a time, as separate lanes of red, green,
/// blue and alpha that the compiler can put in vector registers, with the arithmetic of
/// [`finish_pixel`] step for step (so the bytes are the same; a test checks it).
pub fn finish_span(rgba: &[f32], background: [f32; 4], out: &mut [u8]) {
    const LANES: usize = 8;
    let bg = background;
    let mut outs = out.chunks_exact_mut(4 * LANES);
    let mut ins = rgba.chunks_exact(4 * LANES);
    for (o, c) in (&mut outs).zip(&mut ins) {
        let lane = |k: usize| -> [f32; LANES] { std::array::from_fn(|i| c[4 * i + k]) };
        let (r, g, b, a) = (lane(0), lane(1), lane(2), lane(3));
        let w: [f32; LANES] = std::array::from_fn(|i| 1.0 - a[i].min(1.0));
        let aa: [f32; LANES] = std::array::from_fn(|i| a[i] + w[i] * bg[3]);
        // 0 where nothing is there: every byte of the pixel is then 0, as finish_pixel says.
        let inv: [f32; LANES] =
            std::array::from_fn(|i| if aa[i] > 0.0 { 1.0 / aa[i] } else { 0.0 });
        // Through i32, which converts in vector registers: after the clamp a value is in
        // 0.5..=255.5 (or NaN, which both casts make 0), so the byte is that of `as u8`.
        let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as i32 as u8;
        let channel = |v: [f32; LANES], k: usize| -> [u8; LANES] {
            std::array::from_fn(|i| q((v[i] + w[i] * bg[k] * bg[3]) * inv[i]))
        };
        let (qr, qg, qb) = (channel(r, 0), channel(g, 1), channel(b, 2));
        let qa: [u8; LANES] = std::array::from_fn(|i| q(aa[i]));
        for i in 0..LANES {
            o[4 * i..4 * i + 4].copy_from_slice(&[qr[i], qg[i], qb[i], qa[i]]);
        }
    }
    for (px, c) in outs
        .into_remainder()
        .chunks_exact_mut(4)
        .zip(ins.remainder().chunks_exact(4))
    {
        px.copy_from_slice(&finish_pixel([c[0], c[1], c[2], c[3]], background));
    }
}

/// `front` ← `front` over `back` (premultiplied RGBA, four values per pixel, equal lengths):
/// `f + (1 − f.a)·b`, the step a ray accumulates its samples with.
pub fn composite_over(front: &mut [f32], back: &[f32]) {
    for (f, b) in front.chunks_exact_mut(4).zip(back.chunks_exact(4)) {
        let w = 1.0 - f[3];
        f[0] += w * b[0];
        f[1] += w * b[1];
        f[2] += w * b[2];
        f[3] += w * b[3];
    }
}

/// `back` ← `front` over `back`: [`composite_over`] with the result in the back image.
pub fn composite_under(back: &mut [f32], front: &[f32]) {
    for (b, f) in back.chunks_exact_mut(4).zip(front.chunks_exact(4)) {
        let w = 1.0 - f[3];
        b[0] = f[0] + w * b[0];
        b[1] = f[1] + w * b[1];
        b[2] = f[2] + w * b[2];
        b[3] = f[3] + w * b[3];
    }
}

/// One brick's image for a sort-last render: `scene.context` holds brick `b` of `bricks` with
/// at least [`ghost_voxels`] of ghost layer (placed where it lies in the volume), the image is
/// the view's window, premultiplied, without background or overlays. Early ray termination is
/// off ([`NO_EARLY_TERMINATION`]). Composite mode only, at image scale 1, without a lens, cut
/// faces or slice planes in the view (what a brick alone cannot decide); clip planes and the
/// crop box work as in a single-process frame.
pub fn render_brick(
    scene: &Scene<'_>,
    view: &View,
    bricks: &KdBricks,
    b: usize,
) -> Result<PremultipliedImage, RenderError> {
    view.validate()?;
    let s = &scene.settings;
    let refuse = |why: &str| Err(RenderError::Invalid(format!("sort-last rendering: {why}")));
    if b >= bricks.len() {
        return refuse(&format!("brick {b} of {}", bricks.len()));
    }
    if s.mode != RenderMode::Composite {
        return refuse("composite mode only (not MIP or isosurfaces)");
    }
    if scene.lens.is_some() {
        return refuse("no lens (the bricks are of one level)");
    }
    if s.cut_face_opacity.is_some() {
        return refuse("cut faces are not drawn (turn them off)");
    }
    if !s.slices_in_view.is_empty() {
        return refuse("slice planes in the view are not drawn (turn them off)");
    }
    if s.quality.image_scale != 1.0 {
        return refuse("image scale 1 only");
    }
    // The brick's volume must cover its voxels and the ghost layer (where the volume has one).
    let need = bricks.ghosted(b, ghost_voxels(s));
    let (clo, chi) = scene.context.bounds();
    let sp = bricks.placement.spacing.to_array();
    let covered = (0..3).all(|a| {
        let tol = 1e-6 * sp[a];
        clo[a] <= bricks.plane(a, need.min[a]) + tol && chi[a] >= bricks.plane(a, need.max[a]) - tol
    });
    if !covered || scene.context.placement().spacing != bricks.placement.spacing {
        return refuse(&format!(
            "brick {b}'s volume must hold voxels {need} of the {} volume at its spacing",
            bricks.dims
        ));
    }
    let mut settings = s.clone();
    settings.early_termination = NO_EARLY_TERMINATION;
    let brick_scene = Scene {
        context: scene.context,
        lens: None,
        settings,
    };
    let mut prep = FramePrep::new(&brick_scene, view)?;
    prep.brick = Some(bricks.clip(b));
    let win = view.window;
    let mut img = PremultipliedImage::new(win.width, win.height);
    render_window_into(&prep, &mut img.rgba);
    // Rays outside the projection of the brick's busy cells end as they began.
    let (x0, y0, x1, y1) = prep.screen_bounds();
    let clip = |lo: i64, hi: i64, start: u32, len: u32| -> (u32, u32) {
        let a = lo.max(start as i64).min(start as i64 + len as i64);
        let b = hi.saturating_add(1).max(a).min(start as i64 + len as i64);
        ((a - start as i64) as u32, (b - a) as u32)
    };
    let (bx, bw) = clip(x0, x1, win.x, win.width);
    let (by, bh) = clip(y0, y1, win.y, win.height);
    img.busy = PixelRect::new(bx, by, bw, bh);
    Ok(img)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::scene::{ClipPlane, Shading};
    use crate::volume::RenderVolume;
    use voltile_core::camera::Camera;
    use voltile_core::tf::{ControlPoint, TransferFunction};
    use voltile_core::{Spacing, Volume};

    fn tf() -> TransferFunction {
        TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 30.0,
                    rgba: [0.2, 0.3, 0.9, 0.0],
                },
                ControlPoint {
                    value: 90.0,
                    rgba: [0.3, 0.8, 0.4, 0.15],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 0.9, 0.6, 0.8],
                },
            ],
        )
    }

    fn placement() -> Placement {
        Placement {
            origin: [1.5, -2.0, 0.25],
            spacing: Spacing {
                x: 1.0,
                y: 1.25,
                z: 0.8,
            },
        }
    }

    /// A u8 volume with structure to the borders (blobs and a ramp, nothing transparent at
    /// the faces), so that every brick face and every volume face is crossed by visible data.
    fn field(d: Dims) -> Volume<u8> {
        Volume::from_fn(d, |x, y, z| {
            let p = [
                x as f64 / d.x as f64,
                y as f64 / d.y as f64,
                z as f64 / d.z as f64,
            ];
            let b = |c: [f64; 3], r: f64| {
                (-((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)) / r).exp()
            };
            let v = 200.0 * b([0.45, 0.5, 0.55], 0.03)
                + 160.0 * b([0.7, 0.3, 0.3], 0.01)
                + 60.0 * p[0]
                + 20.0 * ((x * 7 + y * 3 + z * 5) % 4) as f64;
            v.min(255.0) as u8
        })
    }

    /// A sub-volume of `v` at `r`, placed where it lies.
    fn crop(v: &Volume<u8>, r: Region, pl: Placement) -> RenderVolume {
        let d = r.dims();
        let sub = Volume::from_fn(d, |x, y, z| v.get(x + r.min[0], y + r.min[1], z + r.min[2]));
        let s = pl.spacing.to_array();
        RenderVolume::new(
            voltile_core::AnyVolume::from(sub),
            Placement {
                origin: std::array::from_fn(|a| pl.origin[a] + r.min[a] as f64 * s[a]),
                spacing: pl.spacing,
            },
        )
        .unwrap()
    }

    /// The views of the tests: perspective from outside at oblique angles, orthographic, and
    /// a camera inside the volume.
    fn views(d: Dims, pl: Placement) -> Vec<(&'static str, View)> {
        let s = pl.spacing.to_array();
        let c: [f64; 3] =
            std::array::from_fn(|a| pl.origin[a] + 0.5 * d.to_array()[a] as f64 * s[a]);
        let size = 2.5 * d.x.max(d.y).max(d.z) as f64;
        let orbit = |az: f64, el: f64| Camera::orbit(c, size, az, el);
        vec![
            (
                "perspective az 33 el 21",
                View::new(orbit(33.0, 21.0), 61, 47),
            ),
            (
                "perspective az 215 el -40",
                View::new(orbit(215.0, -40.0), 52, 44),
            ),
            (
                "orthographic az 120 el 35",
                View::new(orbit(120.0, 35.0).orthographic(0.9 * size), 50, 40),
            ),
            (
                "camera inside",
                View::new(
                    Camera::look_at(
                        [c[0] - 3.0, c[1] + 2.5, c[2] - 1.0],
                        [c[0] + 10.0, c[1] - 4.0, c[2] + 3.0],
                        [0.0, 0.0, 1.0],
                    ),
                    48,
                    40,
                ),
            ),
        ]
    }

    /// The composite of every brick front to back, finished over the background, and how
    /// many bricks' images said that less than the whole window may hold anything (every
    /// pixel outside an image's `busy` rectangle is checked to be transparent).
    fn sort_last(
        v: &Volume<u8>,
        pl: Placement,
        settings: &RenderSettings,
        view: &View,
        n: usize,
    ) -> (Frame, usize) {
        let kd = KdBricks::new(v.dims(), pl, n).unwrap();
        let order = kd.front_to_back(view);
        let mut acc = PremultipliedImage::new(view.window.width, view.window.height);
        let mut tight = 0;
        for &b in &order {
            let vol = crop(v, kd.ghosted(b, ghost_voxels(settings)), pl);
            let scene = Scene {
                context: &vol,
                lens: None,
                settings: settings.clone(),
            };
            let img = render_brick(&scene, view, &kd, b).unwrap();
            let r = img.busy;
            let w = img.width as usize;
            for (i, px) in img.rgba.chunks_exact(4).enumerate() {
                let (x, y) = ((i % w) as u32, (i / w) as u32);
                let inside = x >= r.x && x < r.x + r.width && y >= r.y && y < r.y + r.height;
                assert!(
                    inside || px == [0.0; 4],
                    "brick {b}: pixel ({x}, {y}) outside {r:?}"
                );
            }
            tight += usize::from(r.pixels() < view.window.pixels());
            composite_over(&mut acc.rgba, &img.rgba);
        }
        (acc.finish(settings.background), tight)
    }

    fn max_difference(a: &Frame, b: &Frame) -> u8 {
        a.pixels
            .iter()
            .zip(&b.pixels)
            .map(|(x, y)| x.abs_diff(*y))
            .max()
            .unwrap_or(0)
    }

    /// Bricks rendered alone and composited in visibility order equal the single-process
    /// render (early termination off in both) within one level per channel: 1, 2, 4 and 8
    /// bricks of a non-cubic volume with anisotropic spacing and an offset origin, perspective
    /// and orthographic views, a camera inside, unshaded and shaded, with jitter, at 1 and 1.7
    /// samples per voxel, with a clip plane and a crop box.
    #[test]
    fn composited_bricks_equal_the_single_process_render() {
        let d = Dims::new(37, 30, 26);
        let pl = placement();
        let v = field(d);
        let whole = crop(&v, d.full_region(), pl);
        let mut cases = Vec::new();
        for shading in [false, true] {
            let mut s = RenderSettings::new(tf());
            s.early_termination = NO_EARLY_TERMINATION;
            if shading {
                s.shading = Shading::on();
            }
            cases.push((format!("shading {shading}"), s.clone()));
            s.quality.samples_per_voxel = 1.7;
            s.clip_planes = vec![ClipPlane {
                point: [20.0, 18.0, 10.0],
                normal: [0.5, -0.3, 0.8],
            }];
            s.crop = Some(([4.0, 0.0, 2.0], [35.0, 30.0, 19.0]));
            cases.push((format!("clipped, 1.7 samples, shading {shading}"), s));
        }
        let mut visible = 0;
        let mut tight = 0;
        for (name, s) in &cases {
            for (vname, view) in views(d, pl) {
                let scene = Scene {
                    context: &whole,
                    lens: None,
                    settings: s.clone(),
                };
                let single = crate::render(&scene, &view).unwrap();
                visible += single.pixels.chunks(4).filter(|p| p[0] > 40).count();
                for n in [1, 2, 4, 8] {
                    let (composite, t) = sort_last(&v, pl, s, &view, n);
                    tight += t;
                    let diff = max_difference(&single, &composite);
                    assert!(diff <= 1, "{name}, {vname}, {n} bricks: differs by {diff}");
                }
            }
        }
        // Guard against a vacuous pass: the images show the data, and most bricks' images
        // name a rectangle smaller than the window.
        assert!(visible > 5000, "{visible}");
        assert!(tight > 100, "{tight}");
    }

    /// A brick's rays in packets of eight (AVX2 / AVX-512, the fast path for scenes without
    /// clipping included) give the same premultiplied values as one by one, bit for bit.
    #[test]
    fn brick_packets_equal_single_rays() {
        let d = Dims::new(37, 30, 26);
        let pl = placement();
        let v = field(d);
        let mut clipped = RenderSettings::new(tf());
        clipped.clip_planes = vec![ClipPlane {
            point: [20.0, 18.0, 10.0],
            normal: [0.5, -0.3, 0.8],
        }];
        let mut shaded = RenderSettings::new(tf());
        shaded.shading = Shading::on();
        let mut compared = 0;
        for s in [RenderSettings::new(tf()), clipped, shaded] {
            let kd = KdBricks::new(d, pl, 4).unwrap();
            for b in 0..4 {
                let vol = crop(&v, kd.ghosted(b, ghost_voxels(&s)), pl);
                let mut settings = s.clone();
                settings.early_termination = NO_EARLY_TERMINATION;
                let scene = Scene {
                    context: &vol,
                    lens: None,
                    settings,
                };
                for (_, view) in views(d, pl) {
                    let image = |simd| {
                        let mut prep = FramePrep::new(&scene, &view).unwrap();
                        prep.brick = Some(kd.clip(b));
                        prep.simd = simd;
                        let mut px =
                            vec![
                                0.0f32;
                                view.window.width as usize * view.window.height as usize * 4
                            ];
                        render_window_into(&prep, &mut px);
                        px
                    };
                    let slow = image(None);
                    for isa in crate::raycast::packet_builds() {
                        assert_eq!(slow, image(Some(isa)), "brick {b}, {isa:?}");
                        compared += 1;
                    }
                }
            }
        }
        if crate::raycast::packet_builds().is_empty() {
            eprintln!("no packet build on this CPU: nothing compared");
        } else {
            assert!(compared >= 48, "{compared}");
        }
    }

    /// The order of [`KdBricks::front_to_back`] is the order in which rays meet the bricks:
    /// for many pixel rays, the bricks a ray enters, sorted by the distance where it enters
    /// each (brute force against the bricks' boxes), appear in that order in the list.
    #[test]
    fn visibility_order_is_the_order_rays_meet_the_bricks() {
        let d = Dims::new(40, 33, 27);
        let pl = placement();
        let mut checked = 0;
        for n in [2, 4, 8, 16] {
            let kd = KdBricks::new(d, pl, n).unwrap();
            for (vname, view) in views(d, pl) {
                let order = kd.front_to_back(&view);
                let mut sorted = order.clone();
                sorted.sort_unstable();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>());
                let pos: Vec<usize> = (0..n)
                    .map(|b| order.iter().position(|&o| o == b).unwrap())
                    .collect();
                let basis = view.camera.validate().unwrap();
                for py in (0..view.full_height).step_by(3) {
                    for px in (0..view.full_width).step_by(3) {
                        let (o, dir) = view.camera.ray(
                            &basis,
                            &view.frustum,
                            (px as f64 + 0.5) / view.full_width as f64,
                            (py as f64 + 0.5) / view.full_height as f64,
                        );
                        let mut hits: Vec<(f64, usize)> = (0..n)
                            .filter_map(|b| {
                                let r = kd.brick(b);
                                let lo: [f64; 3] = std::array::from_fn(|a| kd.plane(a, r.min[a]));
                                let hi: [f64; 3] = std::array::from_fn(|a| kd.plane(a, r.max[a]));
                                let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                                for a in 0..3 {
                                    if dir[a] == 0.0 {
                                        if o[a] < lo[a] || o[a] > hi[a] {
                                            return None;
                                        }
                                        continue;
                                    }
                                    let (ta, tb) =
                                        ((lo[a] - o[a]) / dir[a], (hi[a] - o[a]) / dir[a]);
                                    t0 = t0.max(ta.min(tb));
                                    t1 = t1.min(ta.max(tb));
                                }
                                // A real crossing, not a graze of an edge.
                                (t1 - t0 > 1e-6).then_some((t0, b))
                            })
                            .collect();
                        hits.sort_by(|a, b| a.0.total_cmp(&b.0));
                        for w in hits.windows(2) {
                            assert!(
                                pos[w[0].1] < pos[w[1].1],
                                "{n} bricks, {vname}, pixel {px},{py}: {hits:?} vs {order:?}"
                            );
                            checked += 1;
                        }
                    }
                }
            }
        }
        assert!(checked > 1000, "{checked}");
    }

    /// The split: 2^k bricks that tile the volume, cut along the longest axis (world units),
    /// partners of round r differing in bit r, refused counts named.
    #[test]
    fn kd_split_tiles_the_volume() {
        let d = Dims::new(41, 20, 9);
        let pl = placement();
        for n in [1, 2, 4, 8, 16, 32] {
            let kd = KdBricks::new(d, pl, n).unwrap();
            assert_eq!(kd.len(), n);
            let mut count = vec![0u8; (d.x * d.y * d.z) as usize];
            for b in 0..n {
                let r = kd.brick(b);
                assert!(!r.is_empty(), "{n}: brick {b} empty");
                for z in r.min[2]..r.max[2] {
                    for y in r.min[1]..r.max[1] {
                        for x in r.min[0]..r.max[0] {
                            count[(x + d.x * (y + d.y * z)) as usize] += 1;
                        }
                    }
                }
                let g = kd.ghosted(b, 2);
                assert!(g.min.iter().zip(&r.min).all(|(a, b)| a <= b));
                assert!(g.max.iter().zip(d.to_array()).all(|(a, b)| *a <= b));
            }
            assert!(count.iter().all(|&c| c == 1), "{n} bricks do not tile");
        }
        // 41 × 1 × 1.25 world: x first, then y (25 > 20.5), then x again.
        let kd = KdBricks::new(d, pl, 8).unwrap();
        assert_eq!(kd.axes, vec![0, 1, 0]);
        assert_eq!(kd.brick(0), Region::new([0, 0, 0], [10, 10, 9]));
        assert_eq!(kd.brick(7), Region::new([30, 10, 0], [41, 20, 9]));
        for bad in [0, 3, 12] {
            let e = KdBricks::new(d, pl, bad).unwrap_err().to_string();
            assert!(e.contains("power of two"), "{e}");
        }
        let e = KdBricks::new(Dims::new(2, 1, 1), pl, 4)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot be cut into 4"), "{e}");
    }

    /// What a brick cannot decide alone is refused with a message, not rendered wrongly.
    #[test]
    fn bricks_refuse_what_they_cannot_render() {
        let d = Dims::new(16, 16, 16);
        let pl = placement();
        let v = field(d);
        let kd = KdBricks::new(d, pl, 2).unwrap();
        let vol = crop(&v, kd.ghosted(0, 1), pl);
        let (_, view) = views(d, pl).remove(0);
        let try_with = |f: &dyn Fn(&mut RenderSettings)| {
            let mut s = RenderSettings::new(tf());
            f(&mut s);
            let scene = Scene {
                context: &vol,
                lens: None,
                settings: s,
            };
            render_brick(&scene, &view, &kd, 0).map(|_| ())
        };
        assert!(try_with(&|_| {}).is_ok());
        for (want, f) in [
            (
                "composite mode",
                &(|s: &mut RenderSettings| s.mode = RenderMode::Mip)
                    as &dyn Fn(&mut RenderSettings),
            ),
            ("cut faces", &|s: &mut RenderSettings| {
                s.cut_face_opacity = Some(0.5)
            }),
            ("image scale", &|s: &mut RenderSettings| {
                s.quality.image_scale = 0.5
            }),
            // Shading needs two voxels of ghost layer; this volume has one.
            ("must hold voxels", &|s: &mut RenderSettings| {
                s.shading = Shading::on()
            }),
        ] {
            let e = try_with(f).unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
    }

    /// "over" and "under" are the same operation with the result in either image, and
    /// composite like a ray: two samples accumulated one after the other.
    /// Finishing eight pixels at a time gives the bytes of one pixel at a time, for values in
    /// and out of range, transparent, opaque and NaN, over several backgrounds, at lengths
    /// that leave a remainder.
    #[test]
    fn finishing_in_lanes_equals_finishing_pixel_by_pixel() {
        let specials = [0.0f32, 1.0, 0.5, 1e-7, 1.5, -0.25, f32::NAN, 0.999_999];
        let mut rgba = Vec::new();
        for i in 0..203usize {
            let a = specials[i % 8].min(1.6) * if i % 3 == 0 { 1.0 } else { 0.37 };
            let v = |k: usize| {
                let s = specials[(i / 8 + k) % 8];
                if s.is_nan() { s } else { s * a.abs().min(1.0) }
            };
            rgba.extend_from_slice(&[v(0), v(1), v(2), if i % 11 == 0 { f32::NAN } else { a }]);
        }
        for bg in [
            [0.1, 0.2, 0.3, 1.0],
            [1.0, 1.0, 1.0, 0.0],
            [0.05, 0.9, 0.4, 0.6],
        ] {
            for n in [0usize, 1, 7, 8, 9, 64, 203] {
                let mut got = vec![0u8; n * 4];
                finish_span(&rgba[..n * 4], bg, &mut got);
                for (i, px) in got.chunks_exact(4).enumerate() {
                    let c = &rgba[i * 4..i * 4 + 4];
                    let want = finish_pixel([c[0], c[1], c[2], c[3]], bg);
                    assert_eq!(px, want, "pixel {i} of {n}, {c:?} over {bg:?}");
                }
            }
        }
    }

    #[test]
    fn over_is_the_rays_accumulation() {
        let a = [0.1f32, 0.2, 0.05, 0.3];
        let b = [0.4f32, 0.1, 0.3, 0.6];
        let mut f = a.to_vec();
        composite_over(&mut f, &b);
        let mut k = b.to_vec();
        composite_under(&mut k, &a);
        assert_eq!(f, k);
        for c in 0..4 {
            assert!((f[c] - (a[c] + (1.0 - a[3]) * b[c])).abs() < 1e-7);
        }
        assert!((f[3] - 0.72).abs() < 1e-6);
    }
}
