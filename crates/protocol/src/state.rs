//! The shared scene: [`SceneState`] (everything a view of a dataset depends on), the
//! [`SceneEvent`]s that change it, and the JSON envelopes of a scene WebSocket
//! ([`ClientMessage`], [`ServerMessage`]).

use crate::{PROTOCOL_VERSION, ProtocolError};
use serde::{Deserialize, Serialize};
use voltile_core::camera::{Camera, dot, length};
use voltile_core::tf::{Preset, TransferFunction};
use voltile_core::{Dims, Region, Spacing};

/// Most clip planes a scene can hold (the renderer's limit).
pub const MAX_CLIP_PLANES: usize = 6;

/// Which resolution level to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "kind", content = "level")]
pub enum LevelChoice {
    /// The server picks the finest level that fits its memory/speed budget.
    #[default]
    Auto,
    /// A fixed level (0 = full resolution); clamped to the coarsest level that exists.
    Fixed(usize),
}

/// How samples along a ray combine (mirrors the renderer's modes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case", tag = "mode")]
pub enum RenderMode {
    #[default]
    Composite,
    Mip,
    Isosurface {
        value: f64,
    },
}

/// A clip plane in world units: keeps the points `p` with `dot(p − point, normal) ≥ 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClipPlane {
    pub point: [f64; 3],
    pub normal: [f64; 3],
}

/// The shared point of the three slice panels, in level-0 voxels, and whether the slice planes
/// are also drawn in the 3D view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct SlicePositions {
    pub x: u64,
    pub y: u64,
    pub z: u64,
    #[serde(default)]
    pub show_in_3d: bool,
}

/// Rendering quality policy of a scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QualityChoice {
    /// Let the server's adaptive controller choose the interactive quality.
    pub adaptive: bool,
    /// Target interactive frame time, milliseconds.
    pub target_ms: f64,
    /// Best image scale, in (0, 1] (the final refinement uses it; fixed when not adaptive).
    pub image_scale: f32,
    /// Samples per voxel of the final refinement (and of every frame when not adaptive).
    pub samples_per_voxel: f32,
}

impl Default for QualityChoice {
    fn default() -> Self {
        QualityChoice {
            adaptive: true,
            target_ms: 60.0,
            image_scale: 1.0,
            samples_per_voxel: 1.0,
        }
    }
}

/// How a scene's time steps are shown while it plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlaybackMode {
    /// Every step is shown only once all its volumes (context level and lens) are loaded; the
    /// rate adapts (the viewer sends the next step when the frame of this one is drawn).
    #[default]
    Complete,
    /// Steps are shown at the chosen rate with what is loaded: a lens not in memory yet is left
    /// out of that frame, and the frame says it is incomplete.
    FixedRate,
}

/// What happens at the end of the series.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlaybackRepeat {
    /// Stop at the last step.
    Once,
    /// Go on from the first.
    #[default]
    Loop,
    /// Turn round, and back.
    Bounce,
}

/// A scene's playback: whether it plays, how, and how fast. Part of the state, so that every
/// client of the scene (a wall's ranks too) and a saved or shared scene know it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Playback {
    #[serde(default)]
    pub playing: bool,
    #[serde(default)]
    pub mode: PlaybackMode,
    /// Steps per second: the pace of fixed-rate playback, the most of complete-frame playback.
    #[serde(default = "default_rate")]
    pub rate: f64,
    #[serde(default)]
    pub repeat: PlaybackRepeat,
}

fn default_rate() -> f64 {
    5.0
}

/// The fastest playback rate, steps per second.
pub const MAX_PLAYBACK_RATE: f64 = 120.0;

impl Default for Playback {
    fn default() -> Self {
        Playback {
            playing: false,
            mode: PlaybackMode::default(),
            rate: default_rate(),
            repeat: PlaybackRepeat::default(),
        }
    }
}

impl Playback {
    /// Whether frames may leave out what is not loaded yet (fixed-rate playback, playing).
    pub fn shows_what_is_loaded(&self) -> bool {
        self.playing && self.mode == PlaybackMode::FixedRate
    }
}

/// Everything a view of a dataset depends on. One state per scene, held by the server; every
/// attached client receives it after each change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneState {
    /// [`PROTOCOL_VERSION`] of the writer.
    pub version: u32,
    /// Symbolic name of the dataset.
    pub dataset: String,
    /// Level-0 dims of the dataset (filled by the server; events are validated against it).
    pub dims: Dims,
    /// Level-0 voxel size in world units: the dataset's spacing times `exaggeration`.
    pub spacing: Spacing,
    /// How much the scene stretches each axis of the dataset (1: as it is). A seismic cube,
    /// whose sample axis is in milliseconds and whose trace axes are in metres, is often seen
    /// with its time axis exaggerated. Absent in older saved scenes: 1, 1, 1.
    #[serde(default = "unit_scale")]
    pub exaggeration: [f64; 3],
    /// Number of time steps of the dataset.
    pub time_steps: u64,
    /// Current time step.
    pub t: u64,
    pub camera: Camera,
    /// The lens box in level-0 voxels (shown at the finer level); `None`: no lens.
    pub lens: Option<Region>,
    pub context_level: LevelChoice,
    pub lens_level: LevelChoice,
    pub tf: TransferFunction,
    pub mode: RenderMode,
    pub shading: bool,
    pub clip_planes: Vec<ClipPlane>,
    /// The crop box in level-0 voxels: only what lies inside it is drawn (the renderer's ray
    /// interval is cut to it); `None`, also when absent from the JSON: the whole volume.
    #[serde(default)]
    pub crop: Option<Region>,
    /// "Cut face shows data": where the clip planes cut the volume, the renderer draws the cut
    /// face with the data's transfer-function colour at this opacity, in [0, 1]; 0 (the default,
    /// also when absent from the JSON): no cut face.
    #[serde(default)]
    pub cut_face_opacity: f32,
    pub slices: SlicePositions,
    pub quality: QualityChoice,
    /// The transfer-function editor's histogram follows the lens region.
    #[serde(default)]
    pub histogram_follows_lens: bool,
    /// Playback of the time steps (absent in older saved scenes: paused, complete frames).
    #[serde(default)]
    pub playback: Playback,
}

/// One change to a scene. JSON: `{"type": "<kebab-case name>", ...fields}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case", deny_unknown_fields)]
pub enum SceneEvent {
    /// Switch to another dataset: resolved by the server, which resets the state for it.
    SetDataset {
        dataset: String,
    },
    SetTime {
        t: u64,
    },
    /// Play or pause, and how: mode, rate (steps per second, in (0, 120]) and repeat.
    SetPlayback {
        playback: Playback,
    },
    SetCamera {
        camera: Camera,
    },
    /// Virtual trackball drag between two points in normalized window coordinates ([−1, 1]).
    Rotate {
        from: [f64; 2],
        to: [f64; 2],
    },
    /// Rotation by angles in degrees about the camera's up and right vectors.
    Orbit {
        dx_degrees: f64,
        dy_degrees: f64,
    },
    /// Pan by fractions of the window (x right, y up), for a window of aspect `aspect`.
    Pan {
        dx: f64,
        dy: f64,
        #[serde(default = "one")]
        aspect: f64,
    },
    /// Zoom by `factor` (> 1 closer).
    Zoom {
        factor: f64,
    },
    /// Place the lens box (level-0 voxels), or remove it with `null`.
    SetLens {
        region: Option<Region>,
    },
    /// Crop the view to a box of level-0 voxels (non-empty, inside the volume), or show the
    /// whole volume again with `null`.
    SetCrop {
        region: Option<Region>,
    },
    /// Move the lens by whole voxels; it is clamped to stay inside the volume.
    MoveLens {
        delta: [i64; 3],
    },
    /// Scale the lens about its centre by `factor` (clamped to the volume, at least 1 voxel).
    ResizeLens {
        factor: f64,
    },
    SetLevels {
        context: LevelChoice,
        lens: LevelChoice,
    },
    SetTf {
        tf: TransferFunction,
    },
    /// A built-in transfer function over the dataset's value range.
    SetPreset {
        preset: Preset,
    },
    /// Replace the clip planes; `cut_face_opacity` (optional, in [0, 1], 0 = off) also sets
    /// the scene's cut-face setting, left as it is when absent.
    SetClipPlanes {
        planes: Vec<ClipPlane>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        cut_face_opacity: Option<f32>,
    },
    SetSlices {
        slices: SlicePositions,
    },
    SetMode {
        mode: RenderMode,
    },
    SetShading {
        enabled: bool,
    },
    SetQuality {
        quality: QualityChoice,
    },
    /// Back to the dataset's first camera, the one a new scene of it starts with (servers look
    /// the dataset's orientation up; without it, [`front_camera`] of the volume's box).
    ResetCamera {},
    SetHistogramFollowsLens {
        enabled: bool,
    },
    /// Stretch the dataset's axes by these factors (each in [0.01, 100]; 1 is as it is): the
    /// vertical exaggeration of a seismic section. The camera and the clip planes stretch with
    /// the world, so the view keeps its place on the data.
    SetExaggeration {
        factors: [f64; 3],
    },
}

fn one() -> f64 {
    1.0
}

fn unit_scale() -> [f64; 3] {
    [1.0; 3]
}

/// `v` scaled to unit length, or `old` when that is not possible.
fn unit_or(v: [f64; 3], old: [f64; 3]) -> [f64; 3] {
    let l = length(v);
    if l > 1e-300 && l.is_finite() {
        v.map(|x| x / l)
    } else {
        old
    }
}

/// World point (or direction along the view) `p` in a world stretched by `r` per axis.
fn stretch_point(p: [f64; 3], r: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|a| p[a] * r[a])
}

/// `camera` in a world stretched by `r` per axis: its eye and target stretched, its up as a
/// direction in the stretched world (kept when the stretch would make it parallel to the view).
/// A dataset's first camera is made in its unstretched world; a scene with an exaggeration
/// takes it through this.
pub fn stretch_camera(camera: Camera, r: [f64; 3]) -> Camera {
    let c = Camera {
        eye: stretch_point(camera.eye, r),
        target: stretch_point(camera.target, r),
        up: unit_or(stretch_point(camera.up, r), camera.up),
        ..camera
    };
    if c.basis().is_some() {
        c
    } else {
        Camera { up: camera.up, ..c }
    }
}

/// The range of an axis's [`SceneState::exaggeration`].
pub const EXAGGERATION_RANGE: (f64, f64) = (0.01, 100.0);

/// Whether `r` is a non-empty box inside a volume of `dims` (voxels).
fn inside(r: &Region, dims: [u64; 3]) -> bool {
    !r.is_empty() && (0..3).all(|a| r.max[a] <= dims[a])
}

impl SceneEvent {
    /// The event's wire name (`rotate`, `set-lens`, ...).
    /// Whether clients send this event in streams while something is being dragged (camera
    /// moves, transfer-function edits, clip planes and slice positions, the time slider). The
    /// server waits for such a stream to pause before refining; after any other event (a key
    /// press moving the lens, a lens placed, a mode switch) it refines at once.
    pub fn is_continuous(&self) -> bool {
        matches!(
            self,
            SceneEvent::SetCamera { .. }
                | SceneEvent::Rotate { .. }
                | SceneEvent::Orbit { .. }
                | SceneEvent::Pan { .. }
                | SceneEvent::Zoom { .. }
                | SceneEvent::SetTf { .. }
                | SceneEvent::SetClipPlanes { .. }
                | SceneEvent::SetCrop { .. }
                | SceneEvent::SetSlices { .. }
                | SceneEvent::SetTime { .. }
        )
    }

    pub fn name(&self) -> &'static str {
        match self {
            SceneEvent::SetDataset { .. } => "set-dataset",
            SceneEvent::SetTime { .. } => "set-time",
            SceneEvent::SetPlayback { .. } => "set-playback",
            SceneEvent::SetCamera { .. } => "set-camera",
            SceneEvent::Rotate { .. } => "rotate",
            SceneEvent::Orbit { .. } => "orbit",
            SceneEvent::Pan { .. } => "pan",
            SceneEvent::Zoom { .. } => "zoom",
            SceneEvent::SetLens { .. } => "set-lens",
            SceneEvent::SetCrop { .. } => "set-crop",
            SceneEvent::MoveLens { .. } => "move-lens",
            SceneEvent::ResizeLens { .. } => "resize-lens",
            SceneEvent::SetLevels { .. } => "set-levels",
            SceneEvent::SetTf { .. } => "set-tf",
            SceneEvent::SetPreset { .. } => "set-preset",
            SceneEvent::SetClipPlanes { .. } => "set-clip-planes",
            SceneEvent::SetSlices { .. } => "set-slices",
            SceneEvent::SetMode { .. } => "set-mode",
            SceneEvent::SetShading { .. } => "set-shading",
            SceneEvent::SetQuality { .. } => "set-quality",
            SceneEvent::SetHistogramFollowsLens { .. } => "set-histogram-follows-lens",
            SceneEvent::ResetCamera {} => "reset-camera",
            SceneEvent::SetExaggeration { .. } => "set-exaggeration",
        }
    }

    /// Whether the event changes only how the view looks from where it is (camera, quality),
    /// not which data are loaded. Used by servers to tell interaction from data changes.
    pub fn is_camera_only(&self) -> bool {
        matches!(
            self,
            SceneEvent::SetCamera { .. }
                | SceneEvent::Rotate { .. }
                | SceneEvent::Orbit { .. }
                | SceneEvent::Pan { .. }
                | SceneEvent::Zoom { .. }
                | SceneEvent::ResetCamera {}
        )
    }
}

/// The first camera of a volume of `dims` × `spacing`: looking at its centre from the front of
/// the object, a little from its right and above (20° and 15°), far enough (2.8 bounding-sphere
/// radii) that the whole volume is in view.
///
/// "Front" and "up" are anatomical: anterior and superior. `orientation` gives the volume's
/// axes in patient space: column `j` is the unit RAS direction (+x the patient's right, +y
/// anterior, +z superior, as in NIfTI) of voxel axis `j` (a rotation); the camera then stands
/// on the anterior side with superior up, whatever the storage order. `None` (no orientation known,
/// today for every dataset) takes the voxel axes as RAS: the face towards +y, the top of the
/// head towards +z, which is how the CT head of issue 12 (and NIfTI files without a rotation)
/// store it; so the camera stands on the +y side, and +x shows on the left of the image,
/// as the patient's right does when facing them.
pub fn front_camera(dims: Dims, spacing: Spacing, orientation: Option<[[f64; 3]; 3]>) -> Camera {
    let s = spacing.to_array();
    let d = dims.to_array();
    let size: [f64; 3] = std::array::from_fn(|a| d[a] as f64 * s[a]);
    let centre: [f64; 3] = std::array::from_fn(|a| size[a] / 2.0);
    let radius = 0.5 * length(size).max(1e-9);
    // World (voxel-axis) directions of anterior, superior and the patient's right: rows of the
    // inverse of the orthonormal rotation, i.e. the columns' components.
    let m = orientation
        .filter(|m| m.iter().flatten().all(|v| v.is_finite()))
        .unwrap_or([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    let world = |ras: [f64; 3]| -> [f64; 3] {
        std::array::from_fn(|j| (0..3).map(|i| m[i][j] * ras[i]).sum())
    };
    let unit = |v: [f64; 3], fallback: [f64; 3]| {
        let l = length(v);
        if l > 1e-12 && l.is_finite() {
            v.map(|x| x / l)
        } else {
            fallback
        }
    };
    let anterior = unit(world([0.0, 1.0, 0.0]), [0.0, 1.0, 0.0]);
    let superior = unit(world([0.0, 0.0, 1.0]), [0.0, 0.0, 1.0]);
    let right = unit(world([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]);
    let (az, el) = (20f64.to_radians(), 15f64.to_radians());
    let dir: [f64; 3] = std::array::from_fn(|a| {
        el.cos() * (az.cos() * anterior[a] + az.sin() * right[a]) + el.sin() * superior[a]
    });
    let dir = unit(dir, anterior);
    let eye: [f64; 3] = std::array::from_fn(|a| centre[a] + dir[a] * radius * 2.8);
    // The up hint must not be parallel to the view (a degenerate orientation): fall back.
    let up = if dot(superior, dir).abs() > 0.999 {
        anterior
    } else {
        superior
    };
    Camera::look_at(eye, centre, up)
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl SceneState {
    /// Sets the scene's exaggeration to `factors`: the world spacing, and the camera and clip
    /// planes (world points) with it, stretched by the ratio to the present one.
    fn stretch(&mut self, factors: [f64; 3]) {
        let r: [f64; 3] = std::array::from_fn(|a| factors[a] / self.exaggeration[a]);
        let s = self.spacing.to_array();
        self.spacing = Spacing::from_array(std::array::from_fn(|a| s[a] * r[a]));
        self.camera = stretch_camera(self.camera, r);
        for p in &mut self.clip_planes {
            p.point = stretch_point(p.point, r);
            // A plane's normal takes the inverse stretch (it still cuts the same voxels).
            let n: [f64; 3] = std::array::from_fn(|a| p.normal[a] / r[a]);
            p.normal = unit_or(n, p.normal);
        }
        self.exaggeration = factors;
    }

    /// The default state for a dataset: the [`front_camera`] (no orientation known yet), a
    /// centred lens of a quarter of each extent, grayscale over the value range (servers and
    /// `voltile render` replace it by the dataset's first look, `voltile_ops::first_look`,
    /// which needs the data).
    pub fn for_dataset(
        dataset: &str,
        dims: Dims,
        spacing: Spacing,
        time_steps: u64,
        value_range: (f64, f64),
    ) -> SceneState {
        let d = dims.to_array();
        let camera = front_camera(dims, spacing, None);
        let lens = {
            let half: [u64; 3] = std::array::from_fn(|a| (d[a] / 8).max(1));
            let mid: [u64; 3] = std::array::from_fn(|a| d[a] / 2);
            Region::new(
                std::array::from_fn(|a| mid[a].saturating_sub(half[a])),
                std::array::from_fn(|a| (mid[a] + half[a]).min(d[a]).max(1)),
            )
        };
        let (lo, hi) = value_range;
        let domain = if lo.is_finite() && hi.is_finite() && hi > lo {
            [lo, hi]
        } else if lo.is_finite() {
            [lo, lo + 1.0]
        } else {
            [0.0, 1.0]
        };
        SceneState {
            version: PROTOCOL_VERSION,
            dataset: dataset.to_string(),
            dims,
            spacing,
            exaggeration: unit_scale(),
            time_steps: time_steps.max(1),
            t: 0,
            camera,
            lens: Some(lens),
            context_level: LevelChoice::Auto,
            lens_level: LevelChoice::Auto,
            tf: TransferFunction::preset(Preset::Grayscale, domain),
            mode: RenderMode::Composite,
            shading: false,
            clip_planes: Vec::new(),
            crop: None,
            cut_face_opacity: 0.0,
            slices: SlicePositions {
                x: d[0] / 2,
                y: d[1] / 2,
                z: d[2] / 2,
                show_in_3d: false,
            },
            quality: QualityChoice::default(),
            histogram_follows_lens: false,
            playback: Playback::default(),
        }
    }

    /// Applies one event. On error the state is unchanged. [`SceneEvent::SetDataset`] is refused
    /// here: only the server knows the new dataset's dims (it builds a fresh state with
    /// [`SceneState::for_dataset`]).
    pub fn apply(&mut self, ev: &SceneEvent) -> Result<(), ProtocolError> {
        let name = ev.name();
        let bad = |why: String| Err(ProtocolError::Invalid { event: name, why });
        let dims = self.dims.to_array();
        match ev {
            SceneEvent::SetDataset { dataset } => {
                return bad(format!(
                    "switching to dataset {dataset:?} must be resolved by the server"
                ));
            }
            SceneEvent::SetTime { t } => {
                if *t >= self.time_steps {
                    return bad(format!(
                        "time step {t} does not exist (the dataset has {})",
                        self.time_steps
                    ));
                }
                self.t = *t;
            }
            SceneEvent::SetCamera { camera } => {
                if let Err(e) = camera.validate() {
                    return bad(e.to_string());
                }
                // Whether the view is mirrored belongs to the dataset (its handedness), not to
                // the camera a client sends.
                self.camera = Camera {
                    mirror: self.camera.mirror,
                    ..*camera
                };
            }
            SceneEvent::Rotate { from, to } => {
                if !finite(from) || !finite(to) {
                    return bad("from/to must be finite".into());
                }
                let mut c = self.camera;
                c.trackball_rotate(*from, *to);
                self.set_camera_checked(c, name)?;
            }
            SceneEvent::Orbit {
                dx_degrees,
                dy_degrees,
            } => {
                if !finite(&[*dx_degrees, *dy_degrees]) {
                    return bad("angles must be finite".into());
                }
                let mut c = self.camera;
                c.orbit_by(dx_degrees.to_radians(), dy_degrees.to_radians());
                self.set_camera_checked(c, name)?;
            }
            SceneEvent::Pan { dx, dy, aspect } => {
                if !finite(&[*dx, *dy, *aspect]) || *aspect <= 0.0 {
                    return bad("dx, dy must be finite and aspect positive".into());
                }
                let mut c = self.camera;
                c.pan(*dx, *dy, *aspect);
                self.set_camera_checked(c, name)?;
            }
            SceneEvent::Zoom { factor } => {
                if !(factor.is_finite() && *factor > 0.0) {
                    return bad(format!("factor {factor} must be positive and finite"));
                }
                let mut c = self.camera;
                c.zoom(*factor);
                self.set_camera_checked(c, name)?;
            }
            SceneEvent::SetLens { region } => {
                if let Some(r) = region.filter(|r| !inside(r, dims)) {
                    return bad(format!(
                        "lens {r} must be non-empty and inside the volume {}",
                        self.dims
                    ));
                }
                self.lens = *region;
            }
            SceneEvent::SetCrop { region } => {
                if let Some(r) = region.filter(|r| !inside(r, dims)) {
                    return bad(format!(
                        "crop box {r} must be non-empty and inside the volume {}",
                        self.dims
                    ));
                }
                self.crop = *region;
            }
            SceneEvent::MoveLens { delta } => {
                let Some(r) = self.lens else {
                    return bad("the scene has no lens to move".into());
                };
                let mut n = r;
                for (a, (&d, &dl)) in dims.iter().zip(delta).enumerate() {
                    let size = r.max[a] - r.min[a];
                    let lo = (r.min[a] as i128 + dl as i128).clamp(0, (d - size) as i128) as u64;
                    n.min[a] = lo;
                    n.max[a] = lo + size;
                }
                self.lens = Some(n);
            }
            SceneEvent::ResizeLens { factor } => {
                let Some(r) = self.lens else {
                    return bad("the scene has no lens to resize".into());
                };
                if !(factor.is_finite() && *factor > 0.0) {
                    return bad(format!("factor {factor} must be positive and finite"));
                }
                let mut n = r;
                for (a, &d) in dims.iter().enumerate() {
                    let size = (r.max[a] - r.min[a]) as f64;
                    let new = (size * factor).round().clamp(1.0, d as f64) as u64;
                    let centre2 = r.min[a] + r.max[a]; // twice the centre
                    let lo = (centre2.saturating_sub(new) / 2).min(d - new);
                    n.min[a] = lo;
                    n.max[a] = lo + new;
                }
                self.lens = Some(n);
            }
            SceneEvent::SetLevels { context, lens } => {
                self.context_level = *context;
                self.lens_level = *lens;
            }
            SceneEvent::SetTf { tf } => {
                let mut tf = tf.clone();
                if let Err(e) = tf.validate() {
                    return bad(e.to_string());
                }
                self.tf = tf;
            }
            SceneEvent::SetPreset { preset } => {
                self.tf = TransferFunction::preset(*preset, self.tf.domain);
            }
            SceneEvent::SetClipPlanes {
                planes,
                cut_face_opacity,
            } => {
                if planes.len() > MAX_CLIP_PLANES {
                    return bad(format!(
                        "{} clip planes given, at most {MAX_CLIP_PLANES} allowed",
                        planes.len()
                    ));
                }
                for (i, p) in planes.iter().enumerate() {
                    if !finite(&p.point) || !finite(&p.normal) || length(p.normal) < 1e-12 {
                        return bad(format!(
                            "plane {i}: point and normal must be finite, normal non-zero"
                        ));
                    }
                }
                if let Some(op) = cut_face_opacity
                    && !(0.0..=1.0).contains(op)
                {
                    return bad(format!("cut_face_opacity {op} must be in [0, 1]"));
                }
                self.clip_planes = planes.clone();
                if let Some(op) = cut_face_opacity {
                    self.cut_face_opacity = *op;
                }
            }
            SceneEvent::SetSlices { slices } => {
                let p = [slices.x, slices.y, slices.z];
                if (0..3).any(|a| p[a] >= dims[a]) {
                    return bad(format!(
                        "slice point ({}, {}, {}) must lie inside the volume {}",
                        p[0], p[1], p[2], self.dims
                    ));
                }
                self.slices = *slices;
            }
            SceneEvent::SetMode { mode } => {
                if let RenderMode::Isosurface { value } = mode
                    && !value.is_finite()
                {
                    return bad(format!("isosurface value {value} must be finite"));
                }
                self.mode = *mode;
            }
            SceneEvent::SetShading { enabled } => self.shading = *enabled,
            SceneEvent::SetQuality { quality } => {
                let q = quality;
                if !(q.target_ms.is_finite() && q.target_ms > 0.0 && q.target_ms <= 10_000.0) {
                    return bad(format!("target_ms {} must be in (0, 10000]", q.target_ms));
                }
                if !(q.image_scale > 0.0 && q.image_scale <= 1.0) {
                    return bad(format!("image_scale {} must be in (0, 1]", q.image_scale));
                }
                if !(q.samples_per_voxel >= 0.05 && q.samples_per_voxel <= 16.0) {
                    return bad(format!(
                        "samples_per_voxel {} must be in [0.05, 16]",
                        q.samples_per_voxel
                    ));
                }
                self.quality = *q;
            }
            SceneEvent::ResetCamera {} => {
                // `spacing` is the stretched one: the front of the box as the scene shows it.
                self.camera = Camera {
                    mirror: self.camera.mirror,
                    ..front_camera(self.dims, self.spacing, None)
                };
            }
            SceneEvent::SetHistogramFollowsLens { enabled } => {
                self.histogram_follows_lens = *enabled
            }
            SceneEvent::SetExaggeration { factors } => {
                let (lo, hi) = EXAGGERATION_RANGE;
                if !factors.iter().all(|f| (lo..=hi).contains(f)) {
                    return bad(format!(
                        "exaggeration {factors:?}: each factor must lie in [{lo}, {hi}]"
                    ));
                }
                self.stretch(*factors);
            }
            SceneEvent::SetPlayback { playback } => {
                let r = playback.rate;
                if !(r.is_finite() && r > 0.0 && r <= MAX_PLAYBACK_RATE) {
                    return bad(format!(
                        "rate {r} must be in (0, {MAX_PLAYBACK_RATE}] steps per second"
                    ));
                }
                self.playback = *playback;
            }
        }
        Ok(())
    }

    fn set_camera_checked(&mut self, c: Camera, event: &'static str) -> Result<(), ProtocolError> {
        if let Err(e) = c.validate() {
            return Err(ProtocolError::Invalid {
                event,
                why: format!("the camera would become invalid: {e}"),
            });
        }
        // Refuse degenerate results (eye collapsing onto the target).
        let rel = voltile_core::camera::sub(c.eye, c.target);
        if dot(rel, rel) < 1e-18 {
            return Err(ProtocolError::Invalid {
                event,
                why: "the eye would coincide with the target".into(),
            });
        }
        self.camera = c;
        Ok(())
    }
}

/// What a client sends over a scene WebSocket (text messages, JSON).
///
/// `{"type": "view", "width": 800, "height": 600}` declares (or changes) the client's view size:
/// from then on the server streams frames to it; `{"type": "view", "width": 0, "height": 0}`
/// stops them. A view may also be one tile of a larger virtual frame (`"tile": {"x", "y",
/// "full_width", "full_height"}`, a wall tile) and one eye of a stereo pair (`"eye": "left"` or
/// `"right"`), see [`ViewSpec`]. `{"type": "ping", "id": 1}` is answered by a pong. Any other
/// `type` is a [`SceneEvent`]. A wall's master sends `{"type": "wall-status", "status":
/// {…}}` after each frame it presents ([`crate::WallStatus`]).
#[derive(Debug, Clone, PartialEq)]
pub enum ClientMessage {
    View(ViewSpec),
    Ping { id: u64 },
    Event(SceneEvent),
    WallStatus(Box<crate::WallStatus>),
}

/// Largest virtual frame a tile may belong to, per side (a 16-tile 4K wall is 15360 wide).
pub const MAX_VIRTUAL_FRAME_SIDE: u32 = 65536;

/// Where a view's pixels lie in a larger virtual frame: the view is the `width` × `height`
/// window at (`x`, `y`) (from the top-left corner) of a `full_width` × `full_height` frame, so
/// the rays and the off-axis frustum are those of the whole frame (seed §3.4.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewTile {
    pub x: u32,
    pub y: u32,
    pub full_width: u32,
    pub full_height: u32,
}

/// The geometry of a stereo pair relative to the scene's camera, so that one setting fits
/// every camera: both distances are in units of the camera's distance to its target. The
/// default, a separation of 1/30 with the zero-parallax plane through the target, is a
/// comfortable one; a separation of 0 gives both eyes exactly the mono picture.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoSpec {
    /// Distance between the eyes / the camera's distance to its target, ≥ 0.
    pub eye_separation: f64,
    /// Distance of the zero-parallax plane from the eyes / the camera's distance, > 0.
    pub focal_distance: f64,
}

impl Default for StereoSpec {
    fn default() -> Self {
        StereoSpec {
            eye_separation: 1.0 / 30.0,
            focal_distance: 1.0,
        }
    }
}

impl StereoSpec {
    /// Checks that the separation is finite and not negative and the focal distance positive.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.eye_separation.is_finite() && self.eye_separation >= 0.0) {
            return Err(format!(
                "eye_separation {} must be a finite number ≥ 0",
                self.eye_separation
            ));
        }
        if !(self.focal_distance.is_finite() && self.focal_distance > 0.0) {
            return Err(format!(
                "focal_distance {} must be a finite number > 0",
                self.focal_distance
            ));
        }
        Ok(())
    }
}

/// One view of a scene: the image size, optionally the tile of a larger virtual frame it
/// shows, and the eye (none: mono) with the stereo geometry (none: [`StereoSpec::default`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewSpec {
    pub width: u32,
    pub height: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tile: Option<ViewTile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eye: Option<voltile_core::camera::Eye>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stereo: Option<StereoSpec>,
}

impl ViewSpec {
    /// A plain full-frame mono view.
    pub fn new(width: u32, height: u32) -> ViewSpec {
        ViewSpec {
            width,
            height,
            tile: None,
            eye: None,
            stereo: None,
        }
    }

    /// Whether the view asks for no frames (a zero size).
    pub fn is_off(&self) -> bool {
        self.width == 0 || self.height == 0
    }

    /// The virtual frame's size: the tile's frame, or the view itself.
    pub fn full_size(&self) -> (u32, u32) {
        match self.tile {
            Some(t) => (t.full_width, t.full_height),
            None => (self.width, self.height),
        }
    }

    /// Checks that the tile lies inside its virtual frame, the frame is of a sane size and the
    /// stereo geometry is usable.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        let bad = |why: String| ProtocolError::Malformed { what: "view", why };
        if let Some(s) = self.stereo {
            s.validate().map_err(|why| bad(format!("stereo: {why}")))?;
        }
        if let Some(t) = self.tile {
            if t.full_width == 0
                || t.full_height == 0
                || t.full_width > MAX_VIRTUAL_FRAME_SIDE
                || t.full_height > MAX_VIRTUAL_FRAME_SIDE
            {
                return Err(bad(format!(
                    "tile's virtual frame {}x{} must be 1..={MAX_VIRTUAL_FRAME_SIDE} on each side",
                    t.full_width, t.full_height
                )));
            }
            if t.x as u64 + self.width as u64 > t.full_width as u64
                || t.y as u64 + self.height as u64 > t.full_height as u64
            {
                return Err(bad(format!(
                    "tile {}x{} at ({}, {}) does not lie inside its virtual frame {}x{}",
                    self.width, self.height, t.x, t.y, t.full_width, t.full_height
                )));
            }
        }
        Ok(())
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewMsg {
    #[allow(dead_code)]
    r#type: String,
    width: u32,
    height: u32,
    #[serde(default)]
    tile: Option<ViewTile>,
    #[serde(default)]
    eye: Option<voltile_core::camera::Eye>,
    #[serde(default)]
    stereo: Option<StereoSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PingMsg {
    #[allow(dead_code)]
    r#type: String,
    #[serde(default)]
    id: u64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WallStatusMsg {
    #[allow(dead_code)]
    r#type: String,
    status: crate::WallStatus,
}

impl ClientMessage {
    /// Parses one text message; the error says what was wrong.
    pub fn from_json(text: &str) -> Result<ClientMessage, ProtocolError> {
        let malformed = |why: String| ProtocolError::Malformed {
            what: "client message",
            why,
        };
        let mut v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| malformed(format!("not JSON: {e}")))?;
        crate::whole_numbers_as_integers(&mut v);
        let ty = v
            .get("type")
            .and_then(|t| t.as_str())
            .ok_or_else(|| malformed("expected an object with a string field \"type\"".into()))?
            .to_string();
        match ty.as_str() {
            "view" => {
                let m: ViewMsg =
                    serde_json::from_value(v).map_err(|e| malformed(format!("view: {e}")))?;
                let spec = ViewSpec {
                    width: m.width,
                    height: m.height,
                    tile: m.tile,
                    eye: m.eye,
                    stereo: m.stereo,
                };
                spec.validate()?;
                Ok(ClientMessage::View(spec))
            }
            "ping" => {
                let m: PingMsg =
                    serde_json::from_value(v).map_err(|e| malformed(format!("ping: {e}")))?;
                Ok(ClientMessage::Ping { id: m.id })
            }
            "wall-status" => {
                let m: WallStatusMsg = serde_json::from_value(v)
                    .map_err(|e| malformed(format!("wall-status: {e}")))?;
                m.status
                    .validate()
                    .map_err(|e| malformed(format!("wall-status: {e}")))?;
                Ok(ClientMessage::WallStatus(Box::new(m.status)))
            }
            _ => serde_json::from_value::<SceneEvent>(v)
                .map(ClientMessage::Event)
                .map_err(|e| malformed(format!("event {ty:?}: {e}"))),
        }
    }

    /// The JSON text of this message.
    pub fn to_json(&self) -> String {
        match self {
            ClientMessage::View(spec) => {
                let mut v = serde_json::to_value(spec).unwrap_or_default();
                if let Some(o) = v.as_object_mut() {
                    o.insert("type".into(), "view".into());
                }
                v.to_string()
            }
            ClientMessage::Ping { id } => serde_json::json!({"type": "ping", "id": id}).to_string(),
            ClientMessage::WallStatus(s) => {
                serde_json::json!({"type": "wall-status", "status": s}).to_string()
            }
            ClientMessage::Event(e) => serde_json::to_string(e).unwrap_or_default(),
        }
    }
}

/// What the server sends over a scene WebSocket as text (frames are binary, see
/// [`crate::encode_frame`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
pub enum ServerMessage {
    /// First message after attaching: this client's id and the current state.
    Welcome {
        protocol: u32,
        scene: String,
        client: u64,
        rev: u64,
        state: SceneState,
    },
    /// The state after event number `rev`, caused by client `from` (None: the server).
    State {
        rev: u64,
        from: Option<u64>,
        cause: String,
        state: SceneState,
    },
    /// A request from this client was refused; the connection stays open.
    Error {
        message: String,
    },
    Pong {
        id: u64,
    },
    /// The 2D histogram (value × gradient magnitude, log-scaled counts) of the lens region, sent
    /// when the scene's histogram follows the lens and the lens has moved.
    LensHistogram {
        rev: u64,
        region: Region,
        value_range: [f64; 2],
        grad_range: [f64; 2],
        value_bins: usize,
        grad_bins: usize,
        /// `ln(1 + count)`, row-major by gradient bin: `log_counts[g * value_bins + v]`.
        log_counts: Vec<f32>,
    },
}

impl ServerMessage {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
    pub fn from_json(text: &str) -> Result<ServerMessage, ProtocolError> {
        serde_json::from_str(text).map_err(|e| ProtocolError::Malformed {
            what: "server message",
            why: e.to_string(),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn state() -> SceneState {
        SceneState::for_dataset(
            "d",
            Dims::new(64, 32, 16),
            Spacing::default(),
            3,
            (0.0, 255.0),
        )
    }

    /// An exaggeration stretches the world: the spacing, the camera's points and up, and the
    /// clip planes (points by the stretch, normals by its inverse, so that a plane still cuts
    /// the same voxels); going back to 1 restores them; out-of-range factors are refused; old
    /// saved scenes read as unstretched.
    #[test]
    fn an_exaggeration_stretches_the_world_and_what_lies_in_it() {
        let mut st = state();
        st.clip_planes = vec![ClipPlane {
            point: [10.0, 8.0, 4.0],
            normal: [0.0, 0.6, 0.8],
        }];
        let before = st.clone();
        let ev: SceneEvent =
            serde_json::from_str(r#"{"type": "set-exaggeration", "factors": [1, 1, 3]}"#).unwrap();
        st.apply(&ev).unwrap();
        assert_eq!(st.exaggeration, [1.0, 1.0, 3.0]);
        assert_eq!(st.spacing, Spacing::from_array([1.0, 1.0, 3.0]));
        assert_eq!(st.camera.target[2], before.camera.target[2] * 3.0);
        assert_eq!(st.camera.eye[2], before.camera.eye[2] * 3.0);
        assert_eq!(st.camera.eye[0], before.camera.eye[0]);
        // The plane keeps the voxels it cut: a voxel's world centre is on the same side, at a
        // distance stretched the same way.
        let side = |s: &SceneState, v: [f64; 3]| {
            let sp = s.spacing.to_array();
            let p = &s.clip_planes[0];
            (0..3)
                .map(|a| ((v[a] + 0.5) * sp[a] - p.point[a]) * p.normal[a])
                .sum::<f64>()
        };
        for v in [
            [3.0, 2.0, 1.0],
            [30.0, 9.0, 5.0],
            [0.0, 20.0, 0.0],
            [60.0, 1.0, 15.0],
        ] {
            assert_eq!(side(&before, v) > 0.0, side(&st, v) > 0.0, "{v:?}");
        }
        let back: SceneEvent =
            serde_json::from_str(r#"{"type": "set-exaggeration", "factors": [1, 1, 1]}"#).unwrap();
        st.apply(&back).unwrap();
        assert_eq!(st.spacing, before.spacing);
        for a in 0..3 {
            assert!((st.camera.eye[a] - before.camera.eye[a]).abs() < 1e-9);
            assert!((st.clip_planes[0].normal[a] - before.clip_planes[0].normal[a]).abs() < 1e-12);
        }
        for bad in [[0.0, 1.0, 1.0], [1.0, 1.0, 101.0], [1.0, f64::NAN, 1.0]] {
            let ev = SceneEvent::SetExaggeration { factors: bad };
            assert!(st.clone().apply(&ev).is_err(), "{bad:?}");
        }
        let mut old = serde_json::to_value(&st).unwrap();
        old.as_object_mut().unwrap().remove("exaggeration");
        assert_eq!(
            serde_json::from_value::<SceneState>(old)
                .unwrap()
                .exaggeration,
            [1.0; 3]
        );
    }

    #[test]
    fn a_crop_box_is_set_inside_the_volume_and_taken_away_with_null() {
        let mut st = state();
        let ev: SceneEvent = serde_json::from_str(
            r#"{"type": "set-crop", "region": {"min": [0, 4, 2], "max": [32, 32, 16]}}"#,
        )
        .unwrap();
        assert!(ev.is_continuous());
        st.apply(&ev).unwrap();
        assert_eq!(st.crop, Some(Region::new([0, 4, 2], [32, 32, 16])));
        // Saved scenes from before the crop box read as uncropped.
        let mut old = serde_json::to_value(&st).unwrap();
        old.as_object_mut().unwrap().remove("crop");
        assert_eq!(
            serde_json::from_value::<SceneState>(old).unwrap().crop,
            None
        );
        for bad in [
            r#"{"type": "set-crop", "region": {"min": [0, 0, 0], "max": [65, 32, 16]}}"#,
            r#"{"type": "set-crop", "region": {"min": [3, 0, 0], "max": [3, 32, 16]}}"#,
        ] {
            let e = st
                .apply(&serde_json::from_str(bad).unwrap())
                .unwrap_err()
                .to_string();
            assert!(e.contains("crop box"), "{e}");
        }
        assert_eq!(
            st.crop,
            Some(Region::new([0, 4, 2], [32, 32, 16])),
            "refused: unchanged"
        );
        st.apply(&serde_json::from_str(r#"{"type": "set-crop", "region": null}"#).unwrap())
            .unwrap();
        assert_eq!(st.crop, None);
    }

    #[test]
    fn events_round_trip_through_json() {
        let evs = vec![
            SceneEvent::Zoom { factor: 1.5 },
            SceneEvent::MoveLens { delta: [1, -2, 3] },
            SceneEvent::SetLevels {
                context: LevelChoice::Fixed(2),
                lens: LevelChoice::Auto,
            },
            SceneEvent::SetMode {
                mode: RenderMode::Isosurface { value: 3.0 },
            },
            SceneEvent::SetPreset {
                preset: Preset::Hot,
            },
            SceneEvent::SetLens { region: None },
        ];
        for e in evs {
            let text = ClientMessage::Event(e.clone()).to_json();
            assert_eq!(
                ClientMessage::from_json(&text).unwrap(),
                ClientMessage::Event(e)
            );
        }
        let st = state();
        let m = ServerMessage::State {
            rev: 3,
            from: Some(1),
            cause: "zoom".into(),
            state: st,
        };
        assert_eq!(ServerMessage::from_json(&m.to_json()).unwrap(), m);
    }

    /// A wall master's status goes to JSON and back; a bad one is refused with what was
    /// wrong.
    #[test]
    fn a_wall_status_round_trips_and_bad_ones_are_named() {
        let rank = |r: usize| crate::RankTimings {
            rank: r,
            read_ms: 1.5,
            transfer_ms: 0.25,
            render_ms: 30.0 + r as f64,
            encode_ms: 3.0,
            sync_ms: 0.5,
            present_ms: 2.0,
        };
        let s = crate::WallStatus {
            wall: "2x2".into(),
            frame: 12,
            rev: 7,
            refined: false,
            image_scale: 0.5,
            samples_per_voxel: 0.5,
            frame_ms: 41.0,
            slowest_frame_ms: 35.0,
            event_to_present_ms: Some(44.0),
            ranks: vec![rank(0), rank(1)],
        };
        let m = ClientMessage::WallStatus(Box::new(s.clone()));
        assert_eq!(ClientMessage::from_json(&m.to_json()).unwrap(), m);
        let refused = |f: &dyn Fn(&mut crate::WallStatus)| {
            let mut bad = s.clone();
            f(&mut bad);
            let text = ClientMessage::WallStatus(Box::new(bad)).to_json();
            ClientMessage::from_json(&text).unwrap_err().to_string()
        };
        let e = refused(&|b| b.ranks[1].render_ms = -1.0);
        assert!(e.contains("rank 1 render_ms -1"), "{e}");
        let e = refused(&|b| b.ranks[0].encode_ms = -2.0);
        assert!(e.contains("rank 0 encode_ms -2"), "{e}");
        // A rank's times without encode_ms (a master from before it was kept) read as 0.
        let old = m.to_json().replace(r#""encode_ms":3.0,"#, "");
        assert!(!old.contains("encode_ms"), "{old}");
        let ClientMessage::WallStatus(read) = ClientMessage::from_json(&old).unwrap() else {
            panic!("not a wall status: {old}");
        };
        assert_eq!(read.ranks[1].encode_ms, 0.0);
        assert_eq!(read.ranks[1].render_ms, 31.0);
        // JSON has no infinity (it goes out as null, which is refused as such); the check
        // itself names the field.
        let e = refused(&|b| b.frame_ms = f64::INFINITY);
        assert!(e.contains("wall-status: invalid type: null"), "{e}");
        let mut inf = s.clone();
        inf.frame_ms = f64::INFINITY;
        assert_eq!(
            inf.validate().unwrap_err(),
            "frame_ms inf is not a time in milliseconds"
        );
        let e = refused(&|b| b.wall = "w".repeat(crate::MAX_WALL_NAME + 1));
        assert!(e.contains("wall name of 257 bytes"), "{e}");
        let e = refused(&|b| b.ranks = vec![rank(0); crate::MAX_WALL_RANKS + 1]);
        assert!(e.contains("4097 ranks"), "{e}");
        let e = ClientMessage::from_json(r#"{"type": "wall-status", "status": {"wall": "w"}}"#)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("malformed client message: wall-status:"),
            "{e}"
        );
    }

    /// As in HTTP bodies, `64.0` is the integer 64 (a JavaScript client may well send it);
    /// `64.5` is still refused where an integer is expected.
    #[test]
    fn whole_numbers_with_a_fraction_are_integers_on_the_socket_too() {
        assert_eq!(
            ClientMessage::from_json(r#"{"type": "view", "width": 64.0, "height": 4.8e1}"#)
                .unwrap(),
            ClientMessage::View(ViewSpec::new(64, 48))
        );
        assert_eq!(
            ClientMessage::from_json(r#"{"type": "set-time", "t": 2.0}"#).unwrap(),
            ClientMessage::Event(SceneEvent::SetTime { t: 2 })
        );
        assert_eq!(
            ClientMessage::from_json(r#"{"type": "ping", "id": 7.0}"#).unwrap(),
            ClientMessage::Ping { id: 7 }
        );
        assert!(ClientMessage::from_json(r#"{"type": "set-time", "t": 2.5}"#).is_err());
    }

    #[test]
    fn views_carry_an_optional_tile_and_eye() {
        let plain =
            ClientMessage::from_json(r#"{"type": "view", "width": 800, "height": 600}"#).unwrap();
        assert_eq!(plain, ClientMessage::View(ViewSpec::new(800, 600)));
        let text = r#"{"type": "view", "width": 960, "height": 540,
            "tile": {"x": 960, "y": 540, "full_width": 1920, "full_height": 1080}, "eye": "left"}"#;
        let ClientMessage::View(v) = ClientMessage::from_json(text).unwrap() else {
            panic!("not a view");
        };
        assert_eq!(v.full_size(), (1920, 1080));
        assert_eq!(v.eye, Some(voltile_core::camera::Eye::Left));
        assert_eq!(
            ClientMessage::from_json(&ClientMessage::View(v).to_json()).unwrap(),
            ClientMessage::View(v)
        );
        // The stereo geometry of a wall tile travels with the view.
        let text = r#"{"type": "view", "width": 64, "height": 48, "eye": "right",
            "stereo": {"eye_separation": 0.05, "focal_distance": 1.5}}"#;
        let ClientMessage::View(v) = ClientMessage::from_json(text).unwrap() else {
            panic!("not a view");
        };
        let stereo = StereoSpec {
            eye_separation: 0.05,
            focal_distance: 1.5,
        };
        assert_eq!(v.stereo, Some(stereo));
        assert_eq!(
            ClientMessage::from_json(&ClientMessage::View(v).to_json()).unwrap(),
            ClientMessage::View(v)
        );
        // A tile reaching past its frame, an empty or absurd frame, an unknown eye, unusable
        // stereo geometry.
        for t in [
            r#"{"type": "view", "width": 961, "height": 540, "tile": {"x": 960, "y": 0, "full_width": 1920, "full_height": 1080}}"#,
            r#"{"type": "view", "width": 10, "height": 10, "tile": {"x": 0, "y": 0, "full_width": 0, "full_height": 10}}"#,
            r#"{"type": "view", "width": 10, "height": 10, "tile": {"x": 0, "y": 0, "full_width": 10, "full_height": 99999999}}"#,
            r#"{"type": "view", "width": 10, "height": 10, "eye": "middle"}"#,
            r#"{"type": "view", "width": 10, "height": 10, "tile": {"x": 4294967295, "y": 0, "full_width": 10, "full_height": 10}}"#,
            r#"{"type": "view", "width": 10, "height": 10, "stereo": {"eye_separation": -1, "focal_distance": 1}}"#,
            r#"{"type": "view", "width": 10, "height": 10, "stereo": {"eye_separation": 0.1, "focal_distance": 0}}"#,
        ] {
            let e = ClientMessage::from_json(t).unwrap_err();
            assert!(e.to_string().contains("view"), "{t}: {e}");
        }
    }

    #[test]
    fn malformed_messages_are_errors_not_panics() {
        for t in [
            "",
            "{",
            "[]",
            "{\"type\": 3}",
            "{\"type\": \"nope\"}",
            "{\"type\": \"zoom\"}",
            "{\"type\": \"zoom\", \"factor\": \"x\"}",
            "{\"type\": \"view\", \"width\": -1, \"height\": 3}",
            "{\"type\": \"zoom\", \"factor\": 2, \"extra\": 1}",
        ] {
            assert!(ClientMessage::from_json(t).is_err(), "{t}");
        }
    }

    #[test]
    fn lens_moves_stay_inside_the_volume() {
        let mut s = state();
        s.apply(&SceneEvent::SetLens {
            region: Some(Region::new([0, 0, 0], [16, 8, 4])),
        })
        .unwrap();
        s.apply(&SceneEvent::MoveLens {
            delta: [1000, -5, 7],
        })
        .unwrap();
        assert_eq!(s.lens, Some(Region::new([48, 0, 7], [64, 8, 11])));
        s.apply(&SceneEvent::ResizeLens { factor: 100.0 }).unwrap();
        assert_eq!(s.lens, Some(Region::new([0, 0, 0], [64, 32, 16])));
        s.apply(&SceneEvent::ResizeLens { factor: 0.25 }).unwrap();
        assert_eq!(s.lens, Some(Region::new([24, 12, 6], [40, 20, 10])));
    }

    #[test]
    fn invalid_events_leave_the_state_unchanged() {
        let mut s = state();
        let before = s.clone();
        for e in [
            SceneEvent::SetTime { t: 3 },
            SceneEvent::Zoom { factor: -1.0 },
            SceneEvent::Zoom { factor: f64::NAN },
            SceneEvent::SetLens {
                region: Some(Region::new([0, 0, 0], [65, 1, 1])),
            },
            SceneEvent::SetSlices {
                slices: SlicePositions {
                    x: 0,
                    y: 32,
                    z: 0,
                    show_in_3d: false,
                },
            },
            SceneEvent::SetClipPlanes {
                planes: vec![
                    ClipPlane {
                        point: [0.0; 3],
                        normal: [0.0; 3],
                    };
                    1
                ],
                cut_face_opacity: None,
            },
            SceneEvent::SetClipPlanes {
                planes: Vec::new(),
                cut_face_opacity: Some(1.5),
            },
            SceneEvent::SetClipPlanes {
                planes: Vec::new(),
                cut_face_opacity: Some(f32::NAN),
            },
        ] {
            assert!(s.apply(&e).is_err(), "{e:?}");
            assert_eq!(s, before);
        }
    }

    #[test]
    fn cut_face_setting_is_optional_on_the_wire_and_kept_when_absent() {
        let mut s = state();
        assert_eq!(s.cut_face_opacity, 0.0);
        let plane = r#"{"point": [1, 2, 3], "normal": [0, 0, 1]}"#;
        let on =
            format!(r#"{{"type": "set-clip-planes", "planes": [{plane}], "cut_face_opacity": 1}}"#);
        let ClientMessage::Event(e) = ClientMessage::from_json(&on).unwrap() else {
            panic!("not an event");
        };
        s.apply(&e).unwrap();
        assert_eq!(s.cut_face_opacity, 1.0);
        // An older client's message without the field moves the planes, keeps the setting.
        let old = format!(r#"{{"type": "set-clip-planes", "planes": [{plane}, {plane}]}}"#);
        let ClientMessage::Event(e) = ClientMessage::from_json(&old).unwrap() else {
            panic!("not an event");
        };
        assert_eq!(
            e,
            SceneEvent::SetClipPlanes {
                planes: vec![
                    ClipPlane {
                        point: [1.0, 2.0, 3.0],
                        normal: [0.0, 0.0, 1.0]
                    };
                    2
                ],
                cut_face_opacity: None
            }
        );
        // ... and serialises back without it.
        assert!(
            !ClientMessage::Event(e.clone())
                .to_json()
                .contains("cut_face")
        );
        s.apply(&e).unwrap();
        assert_eq!((s.clip_planes.len(), s.cut_face_opacity), (2, 1.0));
        s.apply(&SceneEvent::SetClipPlanes {
            planes: Vec::new(),
            cut_face_opacity: Some(0.0),
        })
        .unwrap();
        assert_eq!(s.cut_face_opacity, 0.0);
        // A state written before the setting existed reads as "off".
        let mut v = serde_json::to_value(&s).unwrap();
        v.as_object_mut().unwrap().remove("cut_face_opacity");
        let back: SceneState = serde_json::from_value(v).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn zoom_brings_the_eye_closer_by_the_factor() {
        let mut s = state();
        let d0 = s.camera.distance();
        s.apply(&SceneEvent::Zoom { factor: 2.0 }).unwrap();
        assert!((s.camera.distance() - d0 / 2.0).abs() < 1e-9 * d0);
    }
}
