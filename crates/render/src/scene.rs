//! What to render and from where: [`Scene`] (volumes + [`RenderSettings`]), [`View`] (camera,
//! frustum, image size and the window of it to produce) and the output [`Frame`].

use crate::RenderError;
use crate::volume::RenderVolume;
use serde::{Deserialize, Serialize};
use voltile_core::camera::{Camera, Eye, Frustum, PixelRect, Stereo};
use voltile_core::tf::TransferFunction;

/// Largest accepted image side, in pixels.
pub const MAX_IMAGE_SIDE: u32 = 16384;
/// Largest accepted image, in pixels (e.g. 8K × 8K).
pub const MAX_IMAGE_PIXELS: u64 = 8192 * 8192;

/// How samples along a ray combine.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "mode")]
pub enum RenderMode {
    /// Front-to-back emission-absorption compositing through the transfer function.
    Composite,
    /// Maximum intensity projection; the maximum is coloured through the transfer function.
    Mip,
    /// First crossing of `value`, refined by bisection and shaded; coloured by the transfer
    /// function's colour at `value`.
    Isosurface { value: f64 },
}

/// Where the light is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Light {
    /// A headlight at the camera: follows it.
    Headlight,
    /// A directional light; the vector points from the scene towards the light (world space).
    Direction([f64; 3]),
}

/// Blinn-Phong shading with gradient normals.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Shading {
    pub enabled: bool,
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
    pub light: Light,
}

impl Default for Shading {
    fn default() -> Self {
        Shading {
            enabled: false,
            ambient: 0.3,
            diffuse: 0.7,
            specular: 0.3,
            shininess: 24.0,
            light: Light::Headlight,
        }
    }
}

impl Shading {
    pub fn on() -> Shading {
        Shading {
            enabled: true,
            ..Shading::default()
        }
    }
}

/// A clip plane: keeps the points `p` with `dot(p − point, normal) ≥ 0` (the normal points into
/// the kept half).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClipPlane {
    pub point: [f64; 3],
    pub normal: [f64; 3],
}

/// Axis of an axis-aligned slice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// Rendering quality: image scale (render smaller, upscale) × samples per voxel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quality {
    /// Fraction of the output resolution actually ray cast, in (0, 1].
    pub image_scale: f32,
    /// Samples per voxel along each ray (of the volume being sampled).
    pub samples_per_voxel: f32,
}

impl Default for Quality {
    fn default() -> Self {
        Quality {
            image_scale: 1.0,
            samples_per_voxel: 1.0,
        }
    }
}

impl Quality {
    /// The relative cost: pixels cast × samples.
    pub fn cost(&self) -> f64 {
        (self.image_scale as f64).powi(2) * self.samples_per_voxel as f64
    }
}

/// Overlays drawn over the rendered image.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Overlays {
    /// Outline of the context volume.
    pub bounding_box: bool,
    /// Outline of the lens box.
    pub lens_box: bool,
    /// Orientation axes (x red, y green, z blue) at the volume's origin corner.
    pub axes: bool,
}

/// Everything about a frame except the camera: transfer function, mode, shading, clipping,
/// quality, overlays. Serialisable so that a scene can travel as one JSON event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderSettings {
    pub tf: TransferFunction,
    pub mode: RenderMode,
    pub shading: Shading,
    /// Up to six clip planes.
    #[serde(default)]
    pub clip_planes: Vec<ClipPlane>,
    /// Axis-aligned crop box `[min, max]` in world units.
    #[serde(default)]
    pub crop: Option<([f64; 3], [f64; 3])>,
    /// When clipping cuts the volume, draw the cut face with the data's transfer-function colour
    /// at this opacity (the seed's texture-mapped clipping polygon). `None`: no cut face.
    #[serde(default)]
    pub cut_face_opacity: Option<f32>,
    /// Axis-aligned slice planes shown inside the 3D view (opaque, coloured by the TF).
    #[serde(default)]
    pub slices_in_view: Vec<(Axis, f64)>,
    pub quality: Quality,
    /// Straight RGBA background.
    pub background: [f32; 4],
    /// Accumulated opacity at which a ray stops.
    pub early_termination: f32,
    /// The length (world units) a transfer-function opacity refers to; `None`: the context
    /// volume's smallest voxel edge. Opacities are corrected for the actual step.
    #[serde(default)]
    pub opacity_unit_length: Option<f64>,
    #[serde(default)]
    pub overlays: Overlays,
    /// Jittered ray starts: each pixel's samples start early by a fraction of the step that
    /// varies from pixel to pixel (a fixed pattern of the pixel's position in the full image,
    /// so tiles and stereo eyes still stitch bit for bit), which turns the concentric
    /// "wood-grain" rings of samples at equal distances from the eye into fine noise. On by
    /// default; off gives every ray its samples at whole steps from its origin.
    #[serde(default = "jitter_default")]
    pub jitter: bool,
}

fn jitter_default() -> bool {
    true
}

impl RenderSettings {
    pub fn new(tf: TransferFunction) -> RenderSettings {
        RenderSettings {
            tf,
            mode: RenderMode::Composite,
            shading: Shading::default(),
            clip_planes: Vec::new(),
            crop: None,
            cut_face_opacity: None,
            slices_in_view: Vec::new(),
            quality: Quality::default(),
            background: [0.0, 0.0, 0.0, 1.0],
            early_termination: 0.99,
            opacity_unit_length: None,
            overlays: Overlays::default(),
            jitter: true,
        }
    }
}

/// Volumes plus settings.
#[derive(Debug, Clone)]
pub struct Scene<'a> {
    /// The whole extent, usually from a coarse level.
    pub context: &'a RenderVolume,
    /// A finer sub-box shown inside the context.
    pub lens: Option<&'a RenderVolume>,
    pub settings: RenderSettings,
}

/// The camera, the frustum of the whole image, the whole image size and the window of it to
/// render. A wall tile is the same view with a smaller window; a stereo eye is a view built with
/// [`View::eye`]. Rays are generated from the full frustum and full-image pixel positions, so a
/// tiled render is bit-identical to the full one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub camera: Camera,
    pub frustum: Frustum,
    pub full_width: u32,
    pub full_height: u32,
    pub window: PixelRect,
}

/// Pixels around a window within which [`View::may_see_box`] counts a box as seen: more than
/// a reduced-resolution frame's upscale reaches past the window, and an outline's width.
pub const SEES_MARGIN: f64 = 16.0;

impl View {
    /// A full-frame view with the camera's symmetric frustum.
    pub fn new(camera: Camera, width: u32, height: u32) -> View {
        let aspect = width.max(1) as f64 / height.max(1) as f64;
        View {
            camera,
            frustum: camera.frustum(aspect),
            full_width: width,
            full_height: height,
            window: PixelRect::full(width, height),
        }
    }

    /// One eye of a passive-stereo pair (parallel axes, asymmetric frusta).
    pub fn eye(camera: Camera, width: u32, height: u32, eye: Eye, stereo: Stereo) -> View {
        let aspect = width.max(1) as f64 / height.max(1) as f64;
        let (cam, frustum) = camera.eye_view(aspect, eye, stereo);
        View {
            camera: cam,
            frustum,
            full_width: width,
            full_height: height,
            window: PixelRect::full(width, height),
        }
    }

    /// The same view restricted to a tile of the image.
    pub fn tile(&self, window: PixelRect) -> View {
        View { window, ..*self }
    }

    /// Whether the box `lo`..`hi` (world) may show in this view's window, within
    /// [`SEES_MARGIN`] pixels around it: the bounding rectangle of the box's projected corners
    /// against the window. Conservative: a corner behind the near plane (or a camera without a
    /// basis) counts as seen. A box it says is not seen is crossed by no ray of the window, so
    /// leaving it out changes no pixel.
    pub fn may_see_box(&self, lo: [f64; 3], hi: [f64; 3]) -> bool {
        let Some(basis) = self.camera.basis() else {
            return true;
        };
        let (w, h) = (self.full_width as f64, self.full_height as f64);
        let (mut x0, mut y0) = (f64::INFINITY, f64::INFINITY);
        let (mut x1, mut y1) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for c in 0..8usize {
            let p = std::array::from_fn(|a| if c >> a & 1 == 0 { lo[a] } else { hi[a] });
            match self.camera.project(&basis, &self.frustum, p) {
                Some((fx, fy, _)) if fx.is_finite() && fy.is_finite() => {
                    (x0, x1) = (x0.min(fx * w), x1.max(fx * w));
                    (y0, y1) = (y0.min(fy * h), y1.max(fy * h));
                }
                _ => return true,
            }
        }
        let r = self.window;
        let m = SEES_MARGIN;
        x1 + m >= r.x as f64
            && x0 - m <= (r.x + r.width) as f64
            && y1 + m >= r.y as f64
            && y0 - m <= (r.y + r.height) as f64
    }

    /// Checks the sizes (0 and absurd sizes refused) and that the window lies in the image.
    pub fn validate(&self) -> Result<(), RenderError> {
        let (w, h) = (self.full_width, self.full_height);
        let refuse = |why: &str| {
            Err(RenderError::ImageSize {
                width: w,
                height: h,
                why: why.to_string(),
            })
        };
        if w == 0 || h == 0 {
            return refuse("width and height must be at least 1");
        }
        if w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE || (w as u64) * (h as u64) > MAX_IMAGE_PIXELS {
            return refuse(&format!(
                "at most {MAX_IMAGE_SIDE} per side and {MAX_IMAGE_PIXELS} pixels"
            ));
        }
        let r = self.window;
        if r.width == 0
            || r.height == 0
            || r.x as u64 + r.width as u64 > w as u64
            || r.y as u64 + r.height as u64 > h as u64
        {
            return refuse(&format!(
                "window {}×{} at ({}, {}) must be non-empty and inside the image",
                r.width, r.height, r.x, r.y
            ));
        }
        self.camera.validate()?;
        Ok(())
    }
}

/// Counters of one render.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameStats {
    /// Rays cast (pixels at the internal resolution).
    pub rays: u64,
    /// Volume samples taken (including gradient samples).
    pub samples: u64,
    /// Wall time of the render, seconds (for the adaptive controller; not used in tests).
    pub seconds: f64,
}

/// An RGBA8 image, rows top first, straight (non-premultiplied) alpha.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
    pub stats: FrameStats,
}

impl Frame {
    pub fn new(width: u32, height: u32) -> Frame {
        Frame {
            width,
            height,
            pixels: vec![0; width as usize * height as usize * 4],
            stats: FrameStats::default(),
        }
    }
    /// The RGBA of pixel (x, y).
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 4] {
        let i = (y as usize * self.width as usize + x as usize) * 4;
        [
            self.pixels[i],
            self.pixels[i + 1],
            self.pixels[i + 2],
            self.pixels[i + 3],
        ]
    }
    /// Copies `tile` into this frame at (x, y) (tiles of a wall, stereo halves side by side).
    pub fn blit(&mut self, tile: &Frame, x: u32, y: u32) {
        for row in 0..tile.height {
            let ty = y + row;
            if ty >= self.height {
                break;
            }
            let w = tile.width.min(self.width.saturating_sub(x)) as usize;
            let src = row as usize * tile.width as usize * 4;
            let dst = (ty as usize * self.width as usize + x as usize) * 4;
            self.pixels[dst..dst + w * 4].copy_from_slice(&tile.pixels[src..src + w * 4]);
        }
    }
    /// RGB8 bytes (alpha dropped).
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.pixels
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect()
    }
}
