//! The keyframe file (TOML): its schema, its parsing and validation ([`parse_keyframes`], which
//! needs nothing but the text), and its resolution against a dataset into a [`Movie`]
//! ([`KeyFile::resolve`]: each keyframe becomes a whole [`SceneState`]).
//!
//! ```toml
//! dataset = "blobs"             # or the dataset of `scene`
//! scene = "scene.json"          # optional: the state the first keyframe starts from
//! duration = 4.0                # optional: seconds (default: the last keyframe's time)
//! samples_per_voxel = 1.0       # optional: the quality of every frame
//!
//! [[key]]
//! time = 0.0
//! orbit = { azimuth_degrees = 0, elevation_degrees = 20, distance = 2.2 }
//! tf = "hot"
//!
//! [[key]]
//! time = 4.0
//! orbit = { azimuth_degrees = 90, elevation_degrees = 20, distance = 1.6 }
//! step = 7
//! ```
//!
//! A keyframe is the state of the keyframe before it (the first: the `scene`, or the dataset's
//! first look) with what it names overridden; `scene = "FILE"` in a keyframe starts it from
//! that saved scene instead. The overrides go through the scene's own events
//! ([`SceneState::apply`]), so a keyframe is checked exactly as the viewer checks a change.
//!
//! Strictness, as `deny_unknown_fields` but at every depth and with the field's whole path in
//! the error (`key[1].camera.fov`): the tables of the shared types (camera, transfer function,
//! clip planes, slices, lens) are read leniently by the wire protocol, so instead the parsed
//! file is written back and every key of the text must be found in it.

use super::MovieError;
use super::interp::Key;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use voltile_core::camera::Camera;
use voltile_core::tf::{Preset, TransferFunction};
use voltile_core::{Dims, Region, Spacing};
use voltile_protocol::{ClipPlane, RenderMode, SceneEvent, SceneState, SlicePositions};

/// The longest movie, seconds (a day).
pub const MAX_MOVIE_SECONDS: f64 = 86_400.0;

/// The file's top level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyFile {
    /// The dataset's name in the store (default: the `scene`'s dataset).
    pub dataset: Option<String>,
    /// A saved scene (a file, or a scene ID of the store) the first keyframe starts from.
    pub scene: Option<String>,
    /// Length of the movie in seconds (default: the last keyframe's time); after the last
    /// keyframe its state holds.
    pub duration: Option<f64>,
    /// Samples per voxel along each ray, every frame (default: the scene's).
    pub samples_per_voxel: Option<f32>,
    /// Draw the bounding box, the lens box and the axes (default: no overlays, as `voltile
    /// render`).
    pub overlays: Option<bool>,
    /// The keyframes, `[[key]]`, in increasing time.
    #[serde(default, rename = "key")]
    pub keys: Vec<KeyFrame>,
}

/// One `[[key]]`: its time and what it sets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyFrame {
    /// Seconds from the start of the movie.
    pub time: f64,
    /// Start this keyframe from a saved scene (a file, or a scene ID of the store) instead of
    /// the keyframe before it.
    pub scene: Option<String>,
    /// The camera as the scene holds it (eye, target, up, projection, near, far).
    pub camera: Option<Camera>,
    /// The camera on an orbit around the volume's centre (as `voltile render --camera`).
    pub orbit: Option<Orbit>,
    /// The lens box in level-0 voxels (`{ min = [...], max = [...] }`), or `"none"`.
    pub lens: Option<LensKey>,
    /// A preset name, a transfer-function JSON file, or the transfer function inline.
    pub tf: Option<TfKey>,
    pub clip_planes: Option<Vec<ClipPlane>>,
    /// Opacity of the clip planes' cut faces, in [0, 1] (0: none).
    pub cut_face_opacity: Option<f32>,
    /// The slice point (level-0 voxels) and whether the slices show in the 3D view.
    pub slices: Option<SlicePositions>,
    pub mode: Option<ModeKey>,
    /// The isosurface's value (with `mode = "isosurface"`).
    pub isovalue: Option<f64>,
    pub shading: Option<bool>,
    /// The dataset's time step.
    pub step: Option<u64>,
}

/// A camera on a sphere around the volume's centre, looking at it, z up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Orbit {
    /// About +z, from −y (0 looks along +y).
    pub azimuth_degrees: f64,
    /// Towards +z.
    pub elevation_degrees: f64,
    /// In units of the volume's largest extent.
    pub distance: f64,
}

/// A keyframe's lens: a box, or `"none"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum LensKey {
    Region(Region),
    Word(NoLens),
}

/// The word `"none"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoLens {
    None,
}

/// A keyframe's transfer function: a preset or file name, or the function itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum TfKey {
    Name(String),
    Inline(TransferFunction),
}

/// A keyframe's render mode (stepped: it changes at the keyframe).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModeKey {
    Composite,
    Mip,
    Isosurface,
}

/// What a keyframe file refers to by name: saved scenes and transfer-function files, found
/// as the caller decides (beside the keyframe file, in the store).
pub trait KeyAssets {
    /// The scene state a name refers to.
    fn scene(&self, name: &str) -> Result<SceneState, String>;
    /// The transfer function of a file name.
    fn transfer_function(&self, name: &str) -> Result<TransferFunction, String>;
}

/// A keyframe file resolved: whole scene states at increasing times.
#[derive(Debug, Clone, PartialEq)]
pub struct Movie {
    /// At least one, in increasing time.
    keys: Vec<Key>,
    /// Seconds.
    pub duration: f64,
    /// Draw the bounding box, lens box and axes.
    pub overlays: bool,
}

impl Movie {
    /// A movie of keyframes (`None` without any, or when their times do not increase).
    pub fn new(keys: Vec<Key>, duration: f64, overlays: bool) -> Option<Movie> {
        let increasing = keys.windows(2).all(|w| w[0].time < w[1].time);
        (!keys.is_empty() && increasing && duration.is_finite()).then_some(Movie {
            keys,
            duration,
            overlays,
        })
    }

    /// The keyframes, in increasing time.
    pub fn keys(&self) -> &[Key] {
        &self.keys
    }
}

fn field(path: &Path, field: impl Into<String>, why: impl Into<String>) -> MovieError {
    MovieError::Field {
        path: path.to_path_buf(),
        field: field.into(),
        why: why.into(),
    }
}

/// Parses and validates the text of a keyframe file (`path` names it in errors): its shape,
/// unknown fields at every depth, the times (finite, from 0 to [`MAX_MOVIE_SECONDS`], strictly
/// increasing), the duration and the values that need no dataset. Never panics.
pub fn parse_keyframes(path: &Path, text: &str) -> Result<KeyFile, MovieError> {
    let syntax = |why: String| MovieError::Syntax {
        path: path.to_path_buf(),
        why: why.trim_end().to_string(),
    };
    let file: KeyFile = toml::from_str(text).map_err(|e| syntax(e.to_string()))?;
    let raw: toml::Table = toml::from_str(text).map_err(|e| syntax(e.to_string()))?;
    let back =
        toml::Value::try_from(&file).map_err(|e| syntax(format!("cannot be written back: {e}")))?;
    if let Some(unknown) = unknown_field(&toml::Value::Table(raw), &back, "") {
        return Err(field(path, unknown, "unknown field"));
    }
    validate(path, &file)?;
    Ok(file)
}

/// A keyframe file given as JSON (the server's movie jobs: the viewer sends its keyframes so):
/// written as the TOML file it stands for — `null` meaning absent — and read back through
/// [`parse_keyframes`], so it is checked exactly as a file is. Returns the file and its TOML
/// text (the copy saved beside the movie, which `voltile movie` can render again).
pub fn keyframes_from_json(
    path: &Path,
    value: &serde_json::Value,
) -> Result<(KeyFile, String), MovieError> {
    fn without_nulls(v: &serde_json::Value) -> serde_json::Value {
        use serde_json::Value as J;
        match v {
            J::Object(m) => J::Object(
                m.iter()
                    .filter(|(_, v)| !v.is_null())
                    .map(|(k, v)| (k.clone(), without_nulls(v)))
                    .collect(),
            ),
            J::Array(a) => J::Array(a.iter().map(without_nulls).collect()),
            other => other.clone(),
        }
    }
    let syntax = |why: String| MovieError::Syntax {
        path: path.to_path_buf(),
        why,
    };
    let clean = without_nulls(value);
    if !clean.is_object() {
        return Err(syntax("the keyframes must be a JSON object".into()));
    }
    let text = toml::to_string(&clean)
        .map_err(|e| syntax(format!("cannot be written as a keyframe file: {e}")))?;
    let file = parse_keyframes(path, &text)?;
    Ok((file, text))
}

/// The first key of `given` (the text as read) that `known` (the parsed file written back)
/// lacks, as a dotted path (`key[1].camera.fov`).
fn unknown_field(given: &toml::Value, known: &toml::Value, at: &str) -> Option<String> {
    match (given, known) {
        (toml::Value::Table(g), toml::Value::Table(k)) => g.iter().find_map(|(name, gv)| {
            let here = if at.is_empty() {
                name.clone()
            } else {
                format!("{at}.{name}")
            };
            match k.get(name) {
                None => Some(here),
                Some(kv) => unknown_field(gv, kv, &here),
            }
        }),
        (toml::Value::Array(g), toml::Value::Array(k)) => g
            .iter()
            .zip(k)
            .enumerate()
            .find_map(|(i, (gv, kv))| unknown_field(gv, kv, &format!("{at}[{i}]"))),
        _ => None,
    }
}

fn validate(path: &Path, file: &KeyFile) -> Result<(), MovieError> {
    if file.keys.is_empty() {
        return Err(field(path, "key", "the file has no [[key]] entries"));
    }
    let mut last: Option<f64> = None;
    for (i, k) in file.keys.iter().enumerate() {
        let at = |f: &str| format!("key[{i}].{f}");
        if !(k.time.is_finite() && (0.0..=MAX_MOVIE_SECONDS).contains(&k.time)) {
            return Err(field(
                path,
                at("time"),
                format!("{} s is out of range (0 to {MAX_MOVIE_SECONDS} s)", k.time),
            ));
        }
        if let Some(prev) = last
            && k.time <= prev
        {
            return Err(field(
                path,
                at("time"),
                format!(
                    "{} s is not after key[{}]'s {prev} s (times must increase)",
                    k.time,
                    i - 1
                ),
            ));
        }
        last = Some(k.time);
        if k.camera.is_some() && k.orbit.is_some() {
            return Err(field(path, at("orbit"), "give camera or orbit, not both"));
        }
        if let Some(o) = k.orbit {
            if !(o.azimuth_degrees.is_finite() && o.elevation_degrees.is_finite()) {
                return Err(field(path, at("orbit"), "angles must be finite"));
            }
            if !(o.distance > 0.0 && o.distance.is_finite()) {
                return Err(field(
                    path,
                    at("orbit.distance"),
                    format!("{} must be positive", o.distance),
                ));
            }
            if o.elevation_degrees.abs() >= 90.0 {
                return Err(field(
                    path,
                    at("orbit.elevation_degrees"),
                    format!("{} must lie in (-90, 90)", o.elevation_degrees),
                ));
            }
        }
        if let Some(v) = k.isovalue
            && !v.is_finite()
        {
            return Err(field(path, at("isovalue"), format!("{v} must be finite")));
        }
    }
    let end = last.unwrap_or(0.0);
    if let Some(d) = file.duration {
        if !(d.is_finite() && d > 0.0 && d <= MAX_MOVIE_SECONDS) {
            return Err(field(
                path,
                "duration",
                format!("{d} s is out of range (more than 0, at most {MAX_MOVIE_SECONDS} s)"),
            ));
        }
        if d < end {
            return Err(field(
                path,
                "duration",
                format!("{d} s ends before the last keyframe ({end} s)"),
            ));
        }
    } else if end <= 0.0 {
        return Err(field(
            path,
            "duration",
            "a movie whose keyframes are all at 0 s needs a duration",
        ));
    }
    if let Some(s) = file.samples_per_voxel
        && !(0.05..=16.0).contains(&s)
    {
        return Err(field(
            path,
            "samples_per_voxel",
            format!("{s} must be in [0.05, 16]"),
        ));
    }
    Ok(())
}

/// The camera of an orbit around the centre of a volume of `dims` × `spacing` at `distance`
/// largest extents (the one definition of `voltile render --camera` and of a keyframe's
/// `orbit`).
pub fn orbit_camera(
    dims: Dims,
    spacing: Spacing,
    azimuth_degrees: f64,
    elevation_degrees: f64,
    distance: f64,
) -> Camera {
    let s = spacing.to_array();
    let d = dims.to_array();
    let size: [f64; 3] = std::array::from_fn(|i| d[i] as f64 * s[i]);
    let centre: [f64; 3] = std::array::from_fn(|i| size[i] / 2.0);
    let extent = size.into_iter().fold(0.0, f64::max);
    let mut c = Camera::orbit(
        centre,
        distance * extent,
        azimuth_degrees,
        elevation_degrees,
    );
    c.near = extent * 1e-3;
    c.far = extent * (distance + 4.0);
    c
}

impl KeyFile {
    /// Resolves the keyframes against `base` (the state of the dataset the movie shows: the
    /// file's `scene`, or the dataset's first look): each keyframe becomes a whole scene state,
    /// checked as the viewer checks a change (the time step exists, the lens and slices lie
    /// inside the volume, ...). `path` names the file in errors; `assets` finds the scenes and
    /// transfer-function files it names.
    pub fn resolve(
        &self,
        path: &Path,
        base: SceneState,
        assets: &dyn KeyAssets,
    ) -> Result<Movie, MovieError> {
        let mut state = base;
        if let Some(s) = self.samples_per_voxel {
            state.quality.samples_per_voxel = s;
        }
        let spv = state.quality.samples_per_voxel;
        let dims = state.dims;
        let mut keys = Vec::with_capacity(self.keys.len());
        for (i, k) in self.keys.iter().enumerate() {
            let at = |f: &str| format!("key[{i}].{f}");
            if let Some(name) = &k.scene {
                let s = assets
                    .scene(name)
                    .map_err(|e| field(path, at("scene"), e))?;
                if s.dims != dims || s.dataset != state.dataset {
                    return Err(field(
                        path,
                        at("scene"),
                        format!(
                            "{name} shows {} ({}), the movie shows {} ({dims})",
                            s.dataset, s.dims, state.dataset
                        ),
                    ));
                }
                state = s;
            }
            let mut events: Vec<(&str, SceneEvent)> = Vec::new();
            if let Some(c) = k.camera {
                events.push(("camera", SceneEvent::SetCamera { camera: c }));
            }
            if let Some(o) = k.orbit {
                let camera = orbit_camera(
                    state.dims,
                    state.spacing,
                    o.azimuth_degrees,
                    o.elevation_degrees,
                    o.distance,
                );
                events.push(("orbit", SceneEvent::SetCamera { camera }));
            }
            if let Some(l) = k.lens {
                let region = match l {
                    LensKey::Region(r) => Some(r),
                    LensKey::Word(NoLens::None) => None,
                };
                events.push(("lens", SceneEvent::SetLens { region }));
            }
            match &k.tf {
                None => {}
                Some(TfKey::Inline(tf)) => {
                    events.push(("tf", SceneEvent::SetTf { tf: tf.clone() }));
                }
                Some(TfKey::Name(name)) => match name.parse::<Preset>() {
                    Ok(preset) => events.push(("tf", SceneEvent::SetPreset { preset })),
                    Err(_) => {
                        let tf = assets.transfer_function(name).map_err(|e| {
                            field(
                                path,
                                at("tf"),
                                format!("{name:?} is not a preset, and as a file: {e}"),
                            )
                        })?;
                        events.push(("tf", SceneEvent::SetTf { tf }));
                    }
                },
            }
            if k.clip_planes.is_some() || k.cut_face_opacity.is_some() {
                let planes = k
                    .clip_planes
                    .clone()
                    .unwrap_or_else(|| state.clip_planes.clone());
                let name = if k.clip_planes.is_some() {
                    "clip_planes"
                } else {
                    "cut_face_opacity"
                };
                events.push((
                    name,
                    SceneEvent::SetClipPlanes {
                        planes,
                        cut_face_opacity: k.cut_face_opacity,
                    },
                ));
            }
            if let Some(slices) = k.slices {
                events.push(("slices", SceneEvent::SetSlices { slices }));
            }
            let iso_before = match state.mode {
                RenderMode::Isosurface { value } => Some(value),
                _ => None,
            };
            let mode = match (k.mode, k.isovalue) {
                (Some(ModeKey::Composite), None) => Some(RenderMode::Composite),
                (Some(ModeKey::Mip), None) => Some(RenderMode::Mip),
                (Some(ModeKey::Composite | ModeKey::Mip), Some(_)) => {
                    return Err(field(
                        path,
                        at("isovalue"),
                        "an isovalue goes with mode = \"isosurface\"",
                    ));
                }
                (Some(ModeKey::Isosurface), Some(value)) => Some(RenderMode::Isosurface { value }),
                (None, Some(value)) if iso_before.is_some() => {
                    Some(RenderMode::Isosurface { value })
                }
                (None, Some(_)) => {
                    return Err(field(
                        path,
                        at("isovalue"),
                        "the scene is not in isosurface mode here (set mode = \"isosurface\")",
                    ));
                }
                (Some(ModeKey::Isosurface), None) => match iso_before {
                    Some(value) => Some(RenderMode::Isosurface { value }),
                    None => {
                        return Err(field(
                            path,
                            at("isovalue"),
                            "mode = \"isosurface\" needs an isovalue",
                        ));
                    }
                },
                (None, None) => None,
            };
            if let Some(mode) = mode {
                events.push(("mode", SceneEvent::SetMode { mode }));
            }
            if let Some(enabled) = k.shading {
                events.push(("shading", SceneEvent::SetShading { enabled }));
            }
            if let Some(t) = k.step {
                events.push(("step", SceneEvent::SetTime { t }));
            }
            for (name, ev) in &events {
                state
                    .apply(ev)
                    .map_err(|e| field(path, at(name), refusal(e)))?;
            }
            let mut s = state.clone();
            // Isosurfaces are always shaded (as `voltile render` shows them); every frame at
            // full quality.
            s.shading |= matches!(s.mode, RenderMode::Isosurface { .. });
            s.quality.adaptive = false;
            s.quality.image_scale = 1.0;
            s.quality.samples_per_voxel = spv;
            keys.push(Key {
                time: k.time,
                state: s,
            });
        }
        let end = keys.last().map_or(0.0, |k| k.time);
        Movie::new(
            keys,
            self.duration.unwrap_or(end),
            self.overlays.unwrap_or(false),
        )
        .ok_or_else(|| field(path, "key", "the file has no [[key]] entries"))
    }
}

/// An event's refusal without the event's wire name (the error names the keyframe's field).
fn refusal(e: voltile_protocol::ProtocolError) -> String {
    match e {
        voltile_protocol::ProtocolError::Invalid { why, .. } => why,
        other => other.to_string(),
    }
}

/// Where the names of a keyframe file are looked for: beside the file first.
pub fn relative_to(keys_file: &Path, name: &str) -> PathBuf {
    let p = Path::new(name);
    if p.is_absolute() {
        return p.to_path_buf();
    }
    keys_file
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map_or_else(|| p.to_path_buf(), |d| d.join(p))
}
