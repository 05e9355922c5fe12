//! Transfer functions: the mapping from data values (and gradient magnitudes) to colour and
//! opacity, shared by the renderer, the server and the web editor.
//!
//! A [`TransferFunction`] has two layers that add up:
//! - a **1D** layer of [`ControlPoint`]s (value → RGBA, linearly interpolated between points), and
//! - a **2D** layer of rectangular classification [`Widget`]s, the tfUI model of the seed (§3.5.1):
//!   each widget covers a value range × a gradient-magnitude range with a constant colour and an
//!   opacity that is constant or a linear ramp. The contributions of all widgets (and of the 1D
//!   layer) are summed, colour weighted by opacity, opacity clamped to 1.
//!
//! Both layers are rasterised to lookup tables ([`Lut1d`], 256 entries by default, and [`Lut2d`],
//! 256 values × 256 gradient magnitudes) over [`TransferFunction::domain`] and
//! `[0, gradient_max]`. Opacities in a transfer function are defined for a sample distance of one
//! reference voxel; when a renderer samples at another rate it corrects them with
//! [`opacity_correct`], the formula of seed §3.2.3.1: α_new = 1 − (1 − α_old)^(sr_old / sr_new).
//!
//! Transfer functions save to and load from JSON ([`TransferFunction::to_json`],
//! [`TransferFunction::from_json`]); loading validates the content and never panics. Presets:
//! [`Preset`] (grayscale, hot, cool-warm, seismic blue-white-red, and CT in Hounsfield units:
//! skin + bone, soft tissue, bone, vessels; stretched over domains that are not HU).

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors from loading or validating a transfer function.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TfError {
    #[error("transfer function JSON is invalid: {0}")]
    Json(String),
    #[error("transfer function is invalid: {0}")]
    Invalid(String),
    #[error(
        "unknown transfer-function preset {0:?} (expected grayscale, hot, cool-warm, seismic, ct, ct-soft-tissue, ct-bone or ct-vessels)"
    )]
    UnknownPreset(String),
}

/// One point of the 1D layer: at `value`, colour `rgba` (each component in [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlPoint {
    pub value: f64,
    pub rgba: [f32; 4],
}

/// How a widget's opacity varies across its value range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OpacityProfile {
    /// The same opacity over the whole rectangle.
    #[default]
    Constant,
    /// Rises linearly from 0 at the low value edge to `opacity` at the high edge.
    RampUp,
    /// Falls linearly from `opacity` at the low value edge to 0 at the high edge.
    RampDown,
    /// Rises to `opacity` at the centre of the value range and falls back to 0 (a tent).
    Tent,
}

/// A rectangular classification widget of the 2D layer (seed §3.5.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Widget {
    /// `[low, high]` data values covered.
    pub value_range: [f64; 2],
    /// `[low, high]` gradient magnitudes covered (data units per voxel).
    pub gradient_range: [f64; 2],
    /// Constant colour, RGB in [0, 1].
    pub color: [f32; 3],
    /// Peak opacity in [0, 1].
    pub opacity: f32,
    #[serde(default)]
    pub profile: OpacityProfile,
}

impl Widget {
    /// Opacity of this widget at (value, gradient magnitude); 0 outside the rectangle.
    pub fn opacity_at(&self, value: f64, gradient: f64) -> f32 {
        let [v0, v1] = self.value_range;
        let [g0, g1] = self.gradient_range;
        if !(value >= v0 && value <= v1 && gradient >= g0 && gradient <= g1) {
            return 0.0;
        }
        let w = v1 - v0;
        let u = if w > 0.0 {
            ((value - v0) / w).clamp(0.0, 1.0)
        } else {
            0.5
        };
        let shape = match self.profile {
            OpacityProfile::Constant => 1.0,
            OpacityProfile::RampUp => u,
            OpacityProfile::RampDown => 1.0 - u,
            OpacityProfile::Tent => 1.0 - (2.0 * u - 1.0).abs(),
        };
        self.opacity * shape as f32
    }
}

/// A transfer function: a 1D layer of control points plus a 2D layer of widgets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransferFunction {
    /// Optional name (presets set it).
    #[serde(default)]
    pub name: String,
    /// `[min, max]` data values spanned by the lookup tables; values outside are clamped.
    pub domain: [f64; 2],
    /// Gradient magnitude mapped to the last row of the 2D table (data units per voxel).
    #[serde(default = "default_gradient_max")]
    pub gradient_max: f64,
    /// The 1D layer, sorted by value on validation. Empty means no 1D contribution.
    #[serde(default)]
    pub points: Vec<ControlPoint>,
    /// The 2D layer. Empty means the transfer function is purely 1D.
    #[serde(default)]
    pub widgets: Vec<Widget>,
}

fn default_gradient_max() -> f64 {
    1.0
}

/// A 1D lookup table: `rgba[i]` is the colour at value `domain[0] + i * (domain[1] - domain[0]) /
/// (n - 1)`. Colours are straight (not premultiplied); alpha is for the table's sample distance.
#[derive(Debug, Clone, PartialEq)]
pub struct Lut1d {
    pub domain: [f64; 2],
    pub rgba: Vec<[f32; 4]>,
}

/// A 2D lookup table, `values` columns × `gradients` rows, row-major:
/// `rgba[g * values + v]`. Row `g` is gradient magnitude `g * gradient_max / (gradients - 1)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Lut2d {
    pub domain: [f64; 2],
    pub gradient_max: f64,
    pub values: usize,
    pub gradients: usize,
    pub rgba: Vec<[f32; 4]>,
}

/// Opacity correction for a change of sample rate (seed §3.2.3.1):
/// α_new = 1 − (1 − α_old)^(sr_old / sr_new). Sample rates are samples per unit length, so
/// doubling the rate makes each sample more transparent and the accumulated look stays the same.
pub fn opacity_correct(alpha_old: f32, sr_old: f64, sr_new: f64) -> f32 {
    let a = alpha_old.clamp(0.0, 1.0) as f64;
    if a >= 1.0 {
        return 1.0;
    }
    if !(sr_old > 0.0 && sr_new > 0.0) {
        return a as f32;
    }
    (1.0 - (1.0 - a).powf(sr_old / sr_new)) as f32
}

impl Lut1d {
    /// Number of entries.
    pub fn len(&self) -> usize {
        self.rgba.len()
    }
    pub fn is_empty(&self) -> bool {
        self.rgba.is_empty()
    }
    /// A copy with every alpha corrected from sample rate `sr_old` to `sr_new`.
    pub fn opacity_corrected(&self, sr_old: f64, sr_new: f64) -> Lut1d {
        let mut out = self.clone();
        for c in &mut out.rgba {
            c[3] = opacity_correct(c[3], sr_old, sr_new);
        }
        out
    }
    /// The table as RGBA8 bytes (for the web editor or a colour-bar image).
    pub fn to_rgba8(&self) -> Vec<u8> {
        self.rgba.iter().flat_map(|c| c.map(unit_to_u8)).collect()
    }
}

impl Lut2d {
    /// A copy with every alpha corrected from sample rate `sr_old` to `sr_new`.
    pub fn opacity_corrected(&self, sr_old: f64, sr_new: f64) -> Lut2d {
        let mut out = self.clone();
        for c in &mut out.rgba {
            c[3] = opacity_correct(c[3], sr_old, sr_new);
        }
        out
    }
    pub fn to_rgba8(&self) -> Vec<u8> {
        self.rgba.iter().flat_map(|c| c.map(unit_to_u8)).collect()
    }
}

fn unit_to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

impl TransferFunction {
    /// An empty (fully transparent) transfer function over `domain`.
    pub fn new(domain: [f64; 2]) -> TransferFunction {
        TransferFunction {
            name: String::new(),
            domain,
            gradient_max: 1.0,
            points: Vec::new(),
            widgets: Vec::new(),
        }
    }

    /// A purely 1D transfer function from control points (sorted by value).
    pub fn from_points(domain: [f64; 2], mut points: Vec<ControlPoint>) -> TransferFunction {
        points.sort_by(|a, b| a.value.total_cmp(&b.value));
        TransferFunction {
            points,
            ..TransferFunction::new(domain)
        }
    }

    /// True when the 2D layer is in use (the renderer then needs gradient magnitudes).
    pub fn is_2d(&self) -> bool {
        !self.widgets.is_empty()
    }

    /// Checks the content: finite numbers, a non-empty domain, components in [0, 1].
    /// Also sorts the control points by value.
    pub fn validate(&mut self) -> Result<(), TfError> {
        let bad = |s: String| Err(TfError::Invalid(s));
        let [d0, d1] = self.domain;
        if !(d0.is_finite() && d1.is_finite() && d1 > d0) {
            return bad(format!("domain [{d0}, {d1}] must be finite with max > min"));
        }
        if !(self.gradient_max.is_finite() && self.gradient_max > 0.0) {
            return bad(format!(
                "gradient_max {} must be positive and finite",
                self.gradient_max
            ));
        }
        for (i, p) in self.points.iter().enumerate() {
            if !p.value.is_finite() {
                return bad(format!(
                    "control point {i}: value {} is not finite",
                    p.value
                ));
            }
            if p.rgba.iter().any(|c| !(0.0..=1.0).contains(c)) {
                return bad(format!(
                    "control point {i}: rgba {:?} must lie in [0, 1]",
                    p.rgba
                ));
            }
        }
        for (i, w) in self.widgets.iter().enumerate() {
            let ok_range = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[1] >= r[0];
            if !ok_range(w.value_range) || !ok_range(w.gradient_range) {
                return bad(format!(
                    "widget {i}: ranges {:?} × {:?} must be finite with high ≥ low",
                    w.value_range, w.gradient_range
                ));
            }
            if w.color
                .iter()
                .chain([&w.opacity])
                .any(|c| !(0.0..=1.0).contains(c))
            {
                return bad(format!("widget {i}: colour and opacity must lie in [0, 1]"));
            }
        }
        self.points.sort_by(|a, b| a.value.total_cmp(&b.value));
        Ok(())
    }

    /// Parses and validates JSON.
    pub fn from_json(text: &str) -> Result<TransferFunction, TfError> {
        let mut tf: TransferFunction =
            serde_json::from_str(text).map_err(|e| TfError::Json(e.to_string()))?;
        tf.validate()?;
        Ok(tf)
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        // Serialising plain numbers, strings and vectors cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The 1D layer at `value` (straight RGBA; transparent black with no points).
    pub fn eval_1d(&self, value: f64) -> [f32; 4] {
        let p = &self.points;
        match p.len() {
            0 => [0.0; 4],
            _ if value <= p[0].value => p[0].rgba,
            n if value >= p[n - 1].value => p[n - 1].rgba,
            _ => {
                // First point strictly above value; exists because value < last.value.
                let hi = p
                    .partition_point(|q| q.value <= value)
                    .min(p.len() - 1)
                    .max(1);
                let (a, b) = (&p[hi - 1], &p[hi]);
                let w = b.value - a.value;
                let t = if w > 0.0 {
                    ((value - a.value) / w) as f32
                } else {
                    1.0
                };
                std::array::from_fn(|k| a.rgba[k] + (b.rgba[k] - a.rgba[k]) * t)
            }
        }
    }

    /// Both layers at (value, gradient magnitude): colours weighted by opacity and summed,
    /// opacity summed and clamped to 1.
    pub fn eval(&self, value: f64, gradient: f64) -> [f32; 4] {
        let base = self.eval_1d(value);
        if self.widgets.is_empty() {
            return base;
        }
        let mut c = [base[0] * base[3], base[1] * base[3], base[2] * base[3]];
        let mut a = base[3];
        for w in &self.widgets {
            let o = w.opacity_at(value, gradient);
            if o > 0.0 {
                for (ck, wk) in c.iter_mut().zip(w.color) {
                    *ck += wk * o;
                }
                a += o;
            }
        }
        if a <= 0.0 {
            return [0.0; 4];
        }
        [c[0] / a, c[1] / a, c[2] / a, a.min(1.0)]
    }

    fn value_at(&self, i: usize, n: usize) -> f64 {
        let [d0, d1] = self.domain;
        if n <= 1 {
            d0
        } else {
            d0 + (d1 - d0) * i as f64 / (n - 1) as f64
        }
    }

    /// The 1D layer rasterised to `n` entries (`n` ≥ 2; 256 is the usual size). Widgets are not
    /// included — see [`TransferFunction::rasterize_2d`] (or [`TransferFunction::rasterize_1d_max`]
    /// for a gradient-independent summary).
    pub fn rasterize_1d(&self, n: usize) -> Lut1d {
        let n = n.max(2);
        Lut1d {
            domain: self.domain,
            rgba: (0..n).map(|i| self.eval_1d(self.value_at(i, n))).collect(),
        }
    }

    /// Both layers rasterised to a `values` × `gradients` table (256 × 256 is the usual size).
    pub fn rasterize_2d(&self, values: usize, gradients: usize) -> Lut2d {
        let (nv, ng) = (values.max(2), gradients.max(2));
        let mut rgba = Vec::with_capacity(nv * ng);
        for g in 0..ng {
            let gm = self.gradient_max * g as f64 / (ng - 1) as f64;
            for v in 0..nv {
                rgba.push(self.eval(self.value_at(v, nv), gm));
            }
        }
        Lut2d {
            domain: self.domain,
            gradient_max: self.gradient_max,
            values: nv,
            gradients: ng,
            rgba,
        }
    }

    /// A preset over a data domain.
    pub fn preset(preset: Preset, domain: [f64; 2]) -> TransferFunction {
        let [d0, d1] = domain;
        let at = |t: f64| d0 + (d1 - d0) * t;
        let pts = |list: &[(f64, [f32; 4])]| -> Vec<ControlPoint> {
            list.iter()
                .map(|&(t, rgba)| ControlPoint { value: at(t), rgba })
                .collect()
        };
        let points = match preset {
            Preset::Grayscale => pts(&[(0.0, [0.0, 0.0, 0.0, 0.0]), (1.0, [1.0, 1.0, 1.0, 1.0])]),
            Preset::Hot => pts(&[
                (0.0, [0.0, 0.0, 0.0, 0.0]),
                (0.375, [1.0, 0.0, 0.0, 0.3]),
                (0.75, [1.0, 1.0, 0.0, 0.7]),
                (1.0, [1.0, 1.0, 1.0, 1.0]),
            ]),
            Preset::CoolWarm => pts(&[
                (0.0, [0.23, 0.299, 0.754, 0.0]),
                (0.5, [0.865, 0.865, 0.865, 0.5]),
                (1.0, [0.706, 0.016, 0.15, 1.0]),
            ]),
            Preset::Seismic => pts(&[
                (0.0, [0.0, 0.0, 0.6, 1.0]),
                (0.25, [0.2, 0.4, 1.0, 0.6]),
                (0.45, [0.9, 0.9, 1.0, 0.0]),
                (0.55, [1.0, 0.9, 0.9, 0.0]),
                (0.75, [1.0, 0.3, 0.2, 0.6]),
                (1.0, [0.6, 0.0, 0.0, 1.0]),
            ]),
            Preset::CtBoneSkin | Preset::CtSoftTissue | Preset::CtBone | Preset::CtVessels => {
                // Defined in Hounsfield units; on a domain that is not HU the same shape is
                // stretched over it (see `hounsfield_map`).
                let map = hounsfield_map(domain);
                ct_points(preset)
                    .iter()
                    .map(|&(v, rgba)| ControlPoint {
                        value: map(v),
                        rgba,
                    })
                    .collect()
            }
        };
        TransferFunction::from_points(domain, points).named(preset.name())
    }

    fn named(mut self, name: &str) -> TransferFunction {
        self.name = name.to_string();
        self
    }

    /// The 2D table's maximum over gradient magnitudes, as a 1D table of `n` entries: the
    /// opacity any sample of a value can reach. Renderers use it for empty-space skipping.
    pub fn rasterize_1d_max(&self, n: usize, gradients: usize) -> Lut1d {
        if !self.is_2d() {
            return self.rasterize_1d(n);
        }
        let l2 = self.rasterize_2d(n, gradients);
        let mut rgba = vec![[0.0f32; 4]; l2.values];
        for g in 0..l2.gradients {
            for (v, out) in rgba.iter_mut().enumerate() {
                let c = l2.rgba[g * l2.values + v];
                if c[3] >= out[3] {
                    *out = c;
                }
            }
        }
        Lut1d {
            domain: self.domain,
            rgba,
        }
    }
}

/// Whether a value range looks like CT in Hounsfield units: air (−1000, or the −1024 / −2048 /
/// −3024 padding of scanners) at the bottom and at least bone-like values at the top.
pub fn looks_like_hounsfield(lo: f64, hi: f64) -> bool {
    (-3100.0..=-900.0).contains(&lo) && (250.0..=33000.0).contains(&hi)
}

/// How a preset's HU values land on `domain`: unchanged when the domain covers air to bone
/// (it is HU, or at least spans those values), else the HU range −1024..3071 stretched
/// linearly over the domain, so a CT preset keeps its shape on data in other units.
fn hounsfield_map(domain: [f64; 2]) -> impl Fn(f64) -> f64 {
    let [d0, d1] = domain;
    let hu = d0 <= -900.0 && d1 >= 250.0;
    move |v: f64| {
        if hu {
            v
        } else {
            d0 + (v + 1024.0) / 4095.0 * (d1 - d0)
        }
    }
}

/// The control points of the CT presets, in HU. The skin is drawn where air meets tissue
/// (−700..−150 HU occur only in that thin partial-volume layer), not over the tissue plateau
/// around 0..80 HU, which is centimetres thick and would hide everything inside it.
fn ct_points(preset: Preset) -> Vec<(f64, [f32; 4])> {
    const SKIN: [f32; 3] = [0.95, 0.72, 0.6];
    const BONE: [f32; 3] = [1.0, 0.97, 0.9];
    fn c(rgb: [f32; 3], a: f32) -> [f32; 4] {
        [rgb[0], rgb[1], rgb[2], a]
    }
    match preset {
        Preset::CtSoftTissue => vec![
            (-1024.0, c(SKIN, 0.0)),
            (-700.0, c(SKIN, 0.0)),
            (-400.0, c(SKIN, 0.12)),
            (-150.0, c([0.95, 0.85, 0.45], 0.0)),
            (-90.0, c([0.95, 0.85, 0.45], 0.02)),
            (-30.0, c([0.8, 0.3, 0.25], 0.0)),
            (30.0, c([0.8, 0.25, 0.2], 0.02)),
            (90.0, c([0.9, 0.4, 0.3], 0.03)),
            (250.0, c(BONE, 0.0)),
            (700.0, c(BONE, 0.15)),
            (3071.0, c([1.0; 3], 0.2)),
        ],
        Preset::CtBone => vec![
            (-1024.0, c(BONE, 0.0)),
            (180.0, c([0.85, 0.6, 0.45], 0.0)),
            (450.0, c(BONE, 0.85)),
            (3071.0, c([1.0; 3], 1.0)),
        ],
        Preset::CtVessels => vec![
            (-1024.0, c([0.8, 0.1, 0.1], 0.0)),
            (120.0, c([0.8, 0.1, 0.1], 0.0)),
            (220.0, c([0.9, 0.15, 0.12], 0.6)),
            (380.0, c([0.95, 0.3, 0.2], 0.6)),
            (480.0, c(BONE, 0.1)),
            (3071.0, c([1.0; 3], 0.3)),
        ],
        // Skin and bone.
        _ => vec![
            (-1024.0, c(SKIN, 0.0)),
            (-700.0, c(SKIN, 0.0)),
            (-420.0, c(SKIN, 0.2)),
            (-150.0, c(SKIN, 0.0)),
            (-100.0, c([0.85, 0.45, 0.4], 0.0)),
            (80.0, c([0.85, 0.45, 0.4], 0.0025)),
            (200.0, c([0.9, 0.75, 0.6], 0.0)),
            (450.0, c(BONE, 0.9)),
            (3071.0, c([1.0; 3], 1.0)),
        ],
    }
}

/// Built-in transfer functions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Black transparent → white opaque.
    Grayscale,
    /// Black → red → yellow → white, opacity rising.
    Hot,
    /// Moreland's diverging blue → grey → red, opacity rising.
    CoolWarm,
    /// Blue-white-red with the middle (zero amplitude) transparent and both extremes opaque.
    Seismic,
    /// CT in Hounsfield units: the skin surface faint, bone opaque. Also read as `ct`, its
    /// [`Preset::name`] (the name `GET /api/tf` and the CLI give it). The CT presets keep HU
    /// values on a domain that spans air to bone and are stretched over any other domain.
    #[serde(alias = "ct")]
    CtBoneSkin,
    /// CT soft tissue: fat and muscle faintly, skin and bone a little.
    CtSoftTissue,
    /// CT bone only.
    CtBone,
    /// CT angiography: contrast-filled vessels (about 150..400 HU) red, bone faint.
    CtVessels,
}

impl Preset {
    pub const ALL: [Preset; 8] = [
        Preset::Grayscale,
        Preset::Hot,
        Preset::CoolWarm,
        Preset::Seismic,
        Preset::CtBoneSkin,
        Preset::CtSoftTissue,
        Preset::CtBone,
        Preset::CtVessels,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Grayscale => "grayscale",
            Preset::Hot => "hot",
            Preset::CoolWarm => "cool-warm",
            Preset::Seismic => "seismic",
            Preset::CtBoneSkin => "ct",
            Preset::CtSoftTissue => "ct-soft-tissue",
            Preset::CtBone => "ct-bone",
            Preset::CtVessels => "ct-vessels",
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = TfError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        let p = match t.as_str() {
            "grayscale" | "greyscale" | "gray" | "grey" => Preset::Grayscale,
            "hot" => Preset::Hot,
            "cool-warm" | "coolwarm" => Preset::CoolWarm,
            "seismic" | "bwr" => Preset::Seismic,
            "ct" | "ct-bone-skin" | "ct-skin-bone" => Preset::CtBoneSkin,
            "ct-soft-tissue" | "soft-tissue" => Preset::CtSoftTissue,
            "ct-bone" | "bone" => Preset::CtBone,
            "ct-vessels" | "vessels" | "cta" => Preset::CtVessels,
            _ => return Err(TfError::UnknownPreset(s.to_string())),
        };
        Ok(p)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn opacity_correction_formula() {
        // Same rate: unchanged.
        assert!((opacity_correct(0.3, 1.0, 1.0) - 0.3).abs() < 1e-7);
        // Doubling the rate: two corrected samples composite to the original alpha.
        let a = opacity_correct(0.3, 1.0, 2.0);
        let two = 1.0 - (1.0 - a) * (1.0 - a);
        assert!((two - 0.3).abs() < 1e-6, "{two}");
        assert!((a as f64 - (1.0 - 0.7f64.sqrt())).abs() < 1e-7);
        // Halving: 1 − (1 − α)².
        assert!((opacity_correct(0.5, 2.0, 1.0) - 0.75).abs() < 1e-7);
        assert_eq!(opacity_correct(1.0, 1.0, 4.0), 1.0);
        assert_eq!(opacity_correct(0.0, 1.0, 4.0), 0.0);
        // Four samples at 4× the rate give back the original.
        let q = opacity_correct(0.8, 1.0, 4.0) as f64;
        assert!((1.0 - (1.0 - q).powi(4) - 0.8).abs() < 1e-6);
    }

    #[test]
    fn lut_1d_interpolates_points() {
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 1.0, 1.0, 1.0],
                },
                ControlPoint {
                    value: 0.0,
                    rgba: [0.0, 0.0, 0.0, 0.0],
                },
            ],
        );
        let lut = tf.rasterize_1d(256);
        assert_eq!(lut.len(), 256);
        for (i, c) in lut.rgba.iter().enumerate() {
            assert!((c[3] - i as f32 / 255.0).abs() < 1e-6);
        }
        let mid = tf.eval_1d(127.5);
        assert!((mid[0] - 0.5).abs() < 1e-6);
        assert_eq!(tf.eval_1d(-10.0), [0.0; 4]);
        assert_eq!(tf.eval_1d(1e9), [1.0; 4]);
    }

    #[test]
    fn widgets_sum() {
        let mut tf = TransferFunction::new([0.0, 100.0]);
        tf.gradient_max = 10.0;
        let red = Widget {
            value_range: [10.0, 50.0],
            gradient_range: [0.0, 5.0],
            color: [1.0, 0.0, 0.0],
            opacity: 0.25,
            profile: OpacityProfile::Constant,
        };
        let blue = Widget {
            value_range: [30.0, 70.0],
            gradient_range: [2.0, 10.0],
            color: [0.0, 0.0, 1.0],
            opacity: 0.5,
            profile: OpacityProfile::RampUp,
        };
        tf.widgets = vec![red, blue];
        // Only red.
        assert_eq!(tf.eval(20.0, 1.0), [1.0, 0.0, 0.0, 0.25]);
        // Both: blue ramp at value 50 is 0.5 * (20/40) = 0.25, equal weights.
        let c = tf.eval(50.0, 3.0);
        assert!(
            (c[3] - 0.5).abs() < 1e-6 && (c[0] - 0.5).abs() < 1e-6 && (c[2] - 0.5).abs() < 1e-6
        );
        // Outside both.
        assert_eq!(tf.eval(90.0, 1.0), [0.0; 4]);
        // Clamped sum.
        tf.widgets.push(Widget {
            opacity: 1.0,
            ..red
        });
        assert_eq!(tf.eval(20.0, 1.0)[3], 1.0);
        // The 2D table samples the same function.
        let l2 = tf.rasterize_2d(101, 11);
        assert_eq!(l2.rgba.len(), 101 * 11);
        assert_eq!(l2.rgba[20], tf.eval(20.0, 0.0)); // row 0 = gradient 0
        assert_eq!(l2.rgba[3 * 101 + 50], tf.eval(50.0, 3.0));
        assert!(tf.is_2d());
        let m = tf.rasterize_1d_max(101, 11);
        assert!(m.rgba[50][3] >= 0.5);
    }

    #[test]
    fn json_round_trip_and_bad_input() {
        let mut tf = TransferFunction::preset(Preset::Seismic, [-1.0, 1.0]);
        tf.gradient_max = 0.5;
        tf.widgets.push(Widget {
            value_range: [0.1, 0.2],
            gradient_range: [0.0, 0.3],
            color: [0.2, 0.3, 0.4],
            opacity: 0.6,
            profile: OpacityProfile::Tent,
        });
        let back = TransferFunction::from_json(&tf.to_json()).unwrap();
        // serde_json's default float parser may differ from the printed value in the last bit.
        assert_eq!(back.points.len(), tf.points.len());
        for (a, b) in back.points.iter().zip(&tf.points) {
            assert!((a.value - b.value).abs() <= 1e-15 * b.value.abs().max(1.0));
            assert_eq!(a.rgba, b.rgba);
        }
        assert_eq!(back.widgets, tf.widgets);
        assert_eq!(
            (back.domain, back.gradient_max, &back.name),
            (tf.domain, tf.gradient_max, &tf.name)
        );
        assert!(matches!(
            TransferFunction::from_json("{"),
            Err(TfError::Json(_))
        ));
        assert!(matches!(
            TransferFunction::from_json("[1,2]"),
            Err(TfError::Json(_))
        ));
        let bad_domain = r#"{"domain":[5,5]}"#;
        assert!(matches!(
            TransferFunction::from_json(bad_domain),
            Err(TfError::Invalid(_))
        ));
        let bad_rgba = r#"{"domain":[0,1],"points":[{"value":0,"rgba":[2,0,0,1]}]}"#;
        assert!(matches!(
            TransferFunction::from_json(bad_rgba),
            Err(TfError::Invalid(_))
        ));
        let minimal = TransferFunction::from_json(r#"{"domain":[0,255]}"#).unwrap();
        assert_eq!(minimal.rasterize_1d(256).rgba[100], [0.0; 4]);
    }

    /// Every preset is read by its serde name and by [`Preset::name`] (what `GET /api/tf`
    /// lists): `ct` was refused in a `set-preset` event.
    #[test]
    fn presets_are_read_by_either_name() {
        for p in Preset::ALL {
            let by_name: Preset = serde_json::from_str(&format!("\"{}\"", p.name())).unwrap();
            assert_eq!(by_name, p);
            let round: Preset = serde_json::from_value(serde_json::to_value(p).unwrap()).unwrap();
            assert_eq!(round, p);
        }
    }

    #[test]
    fn presets_are_valid() {
        for p in Preset::ALL {
            let mut tf = TransferFunction::preset(p, [0.0, 255.0]);
            tf.validate().unwrap();
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
            let lut = tf.rasterize_1d(256);
            // Every preset shows something, also the CT ones on a u8 domain (stretched).
            assert!(lut.rgba.iter().any(|c| c[3] > 0.0), "{p:?}");
        }
        let ct = TransferFunction::preset(Preset::CtBoneSkin, [-1024.0, 3071.0]);
        assert!(ct.eval_1d(1000.0)[3] > 0.5, "bone opaque");
        assert!(ct.eval_1d(-1000.0)[3] == 0.0, "air transparent");
        assert!(
            ct.eval_1d(-400.0)[3] > 0.15,
            "the skin's partial-volume layer visible"
        );
        assert!(
            ct.eval_1d(40.0)[3] < 0.01,
            "the soft-tissue plateau nearly transparent, so it does not hide the bone"
        );
        // A CT preset on a domain in other units keeps its shape, stretched: bone-like values
        // (the same fraction of the domain) opaque, the bottom transparent.
        let u8ct = TransferFunction::preset(Preset::CtBoneSkin, [0.0, 255.0]);
        let at = |hu: f64| (hu + 1024.0) / 4095.0 * 255.0;
        assert!((u8ct.eval_1d(at(1000.0))[3] - ct.eval_1d(1000.0)[3]).abs() < 1e-6);
        assert_eq!(u8ct.eval_1d(0.0)[3], 0.0);
        // On a wider HU range (scanner padding at −3024) the HU values stay.
        let wide = TransferFunction::preset(Preset::CtBone, [-3024.0, 3071.0]);
        assert_eq!(wide.eval_1d(100.0)[3], 0.0);
        assert!(wide.eval_1d(600.0)[3] > 0.8);
        assert!(looks_like_hounsfield(-1024.0, 3071.0));
        assert!(looks_like_hounsfield(-3024.0, 1800.0));
        assert!(!looks_like_hounsfield(0.0, 255.0));
        assert!(!looks_like_hounsfield(-1.0, 1.0));
        let lut = TransferFunction::preset(Preset::Grayscale, [0.0, 1.0]).rasterize_1d(256);
        let corrected = lut.opacity_corrected(1.0, 2.0);
        assert!(corrected.rgba[200][3] < lut.rgba[200][3]);
        assert_eq!(lut.to_rgba8().len(), 1024);
    }
}
