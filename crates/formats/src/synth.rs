//! Deterministic synthetic volumes, streamed as a [`VolumeReader`]: test data of any size and
//! type without a file.
//!
//! A [`SynthSpec`] names a field ([`SynthKind`]), the dims, the voxel type, the number of time
//! steps and a seed. [`generator`] returns a reader that computes each requested z-slice on the fly
//! (rayon-parallel over slices and over the rows of a slice), so memory stays at a few slices
//! whatever the size: a 2048³ volume is fine. The same spec always gives the same bytes, and
//! reading in different slab sizes gives the same bytes.
//!
//! [`sample`] evaluates the continuous field at any point in its natural value range, and
//! [`voxel_value`] gives the exact number the generator emits at a voxel (after the type mapping),
//! so tests and other crates can check results analytically.
//!
//! Fields (coordinates in voxels, x fastest; "normalised" means `u = (x + 0.5) / dims.x` etc.):
//! - `blobs`: about 20 seeded Gaussian blobs of various sizes (each cut off beyond 4σ per axis) plus
//!   a fine band-limited pattern (three products of sines), clamped to [0, 1]. With `steps > 1` the
//!   blob centres drift smoothly over time.
//! - `marschner-lobb`: the Marschner–Lobb test signal (fM = 6, α = 0.25) on [-1, 1]³, voxel i of n
//!   at `-1 + 2i/(n-1)` (grid ends on the cube faces), values in [0, 1].
//! - `seismic`: a layered reflectivity cube with depth along **z**: about 40 gently folded
//!   horizons with random reflectivity, each convolved with a Ricker wavelet along depth, three
//!   inclined faults that offset the layers, plus a little per-voxel noise; values in [-1, 1].
//! - `sphere`: Euclidean distance in voxels from the volume centre `((n-1)/2, ...)`, natural range
//!   [0, d_max] where d_max is the centre-to-corner distance. Floats hold the exact distance;
//!   integer types hold `1 - d/d_max` mapped onto the type's range (u8: `255 - 255·d/d_max`,
//!   rounded), so the centre is brightest and an isosurface at level `L` is a sphere of radius
//!   `d_max·(1 - L/255)` for u8.
//! - `wave`: an expanding spherical wave front: with `s = d/h`, `h = max((n-1)/2)` over the axes
//!   (half the largest extent; in a cube the front ends at 0.9 of the half-width), front radius
//!   `r(t) = 0.1 + 0.8·t/(steps-1)` (0.5 for one step), the value is
//!   `cos(6π(s - r))·exp(-((s - r)/0.12)²)`, in [-1, 1].
//!
//! `sphere`, `marschner-lobb` and `seismic` are static: every time step is the same volume.
//!
//! Type mapping: floats keep the natural value. Integer types map the natural range `[lo, hi]`
//! linearly onto `[0, MAX]` (unsigned) or the symmetric `[-MAX, MAX]` (signed), rounding to nearest
//! (so for i16 a [-1, 1] field maps 0 to 0 and ±1 to ±32767).

use crate::{FormatError, VolumeHeader, VolumeReader};
use rayon::prelude::*;
use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;
use std::sync::OnceLock;
use voltile_core::{Dims, Spacing, Voxel, VoxelType};

/// Which synthetic field to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SynthKind {
    Blobs,
    MarschnerLobb,
    Seismic,
    Sphere,
    Wave,
}

impl SynthKind {
    pub const ALL: [SynthKind; 5] = [
        SynthKind::Blobs,
        SynthKind::MarschnerLobb,
        SynthKind::Seismic,
        SynthKind::Sphere,
        SynthKind::Wave,
    ];

    /// The name accepted by [`FromStr`] (`blobs`, `marschner-lobb`, ...).
    pub fn name(self) -> &'static str {
        match self {
            SynthKind::Blobs => "blobs",
            SynthKind::MarschnerLobb => "marschner-lobb",
            SynthKind::Seismic => "seismic",
            SynthKind::Sphere => "sphere",
            SynthKind::Wave => "wave",
        }
    }
}

impl fmt::Display for SynthKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SynthKind {
    type Err = FormatError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let k = match s.trim().to_ascii_lowercase().replace('_', "-").as_str() {
            "blobs" => SynthKind::Blobs,
            "marschner-lobb" | "ml" | "marschnerlobb" => SynthKind::MarschnerLobb,
            "seismic" => SynthKind::Seismic,
            "sphere" => SynthKind::Sphere,
            "wave" => SynthKind::Wave,
            _ => {
                return Err(FormatError::Usage(format!(
                    "unknown synthetic volume {s:?} (expected blobs, marschner-lobb, seismic, sphere or wave)"
                )));
            }
        };
        Ok(k)
    }
}

/// What to generate.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct SynthSpec {
    pub kind: SynthKind,
    pub dims: Dims,
    pub voxel_type: VoxelType,
    /// Number of time steps (at least 1).
    pub steps: u64,
    pub seed: u64,
}

impl SynthSpec {
    /// One time step, seed 0.
    pub fn new(kind: SynthKind, dims: Dims, voxel_type: VoxelType) -> SynthSpec {
        SynthSpec {
            kind,
            dims,
            voxel_type,
            steps: 1,
            seed: 0,
        }
    }

    fn validate(&self) -> Result<(), FormatError> {
        let bad = |why: String| FormatError::Usage(format!("synthetic {}: {why}", self.kind));
        if self.dims.is_empty() {
            return Err(bad(format!(
                "dims {} must be at least 1 on every axis",
                self.dims
            )));
        }
        if self.dims.checked_voxels().is_none_or(|v| v > 1 << 48) {
            return Err(bad(format!("dims {} exceed 2^48 voxels", self.dims)));
        }
        if self.steps == 0 {
            return Err(bad("steps must be at least 1".into()));
        }
        if self.dims.slice_voxels() > (isize::MAX as u64) / 8 {
            return Err(bad(format!(
                "a z-slice of {} is too large for memory",
                self.dims
            )));
        }
        Ok(())
    }
}

/// The natural value range `[lo, hi]` of a field (before the type mapping).
pub fn natural_range(kind: SynthKind, dims: Dims) -> (f64, f64) {
    match kind {
        SynthKind::Blobs | SynthKind::MarschnerLobb => (0.0, 1.0),
        SynthKind::Seismic | SynthKind::Wave => (-1.0, 1.0),
        SynthKind::Sphere => (0.0, sphere_dmax(dims)),
    }
}

/// Streams the volume described by `spec`.
pub fn generator(spec: &SynthSpec) -> Result<Box<dyn VolumeReader>, FormatError> {
    spec.validate()?;
    let field = Field::new(spec);
    let header = VolumeHeader {
        dims: spec.dims,
        voxel_type: spec.voxel_type,
        spacing: Spacing::default(),
        time_steps: spec.steps,
        time_step_seconds: if spec.steps > 1 { Some(1.0) } else { None },
        source: format!(
            "synthetic {} {} {} seed {}{}",
            spec.kind,
            spec.dims,
            spec.voxel_type,
            spec.seed,
            if spec.steps > 1 {
                format!(" × {} steps", spec.steps)
            } else {
                String::new()
            }
        ),
        space: Default::default(),
    };
    Ok(Box::new(SynthReader {
        header,
        field,
        next: 0,
    }))
}

/// The continuous field at (x, y, z) in voxel coordinates and time step `t`, in its natural range
/// (see the module docs). At integer coordinates this is what the generator computes before the
/// type mapping.
pub fn sample(spec: &SynthSpec, x: f64, y: f64, z: f64, t: f64) -> f64 {
    Field::new(spec).point(x, y, z, t)
}

/// The exact value the generator emits at voxel (x, y, z) of step `t`, as f64 (for integer types:
/// the mapped, rounded integer; for f32 the value rounded to f32).
pub fn voxel_value(spec: &SynthSpec, x: u64, y: u64, z: u64, t: u64) -> f64 {
    let f = Field::new(spec);
    let v = f.point(x as f64, y as f64, z as f64, t as f64);
    voltile_core::with_voxel_type!(spec.voxel_type, T => f.quantize::<T>(v).to_f64())
}

// ---------------------------------------------------------------------------------------------
// Deterministic randomness.

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// splitmix64's output function.
#[inline(always)]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stateless hash: one splitmix64 step from state `x`.
#[inline(always)]
fn splitmix64(x: u64) -> u64 {
    mix64(x.wrapping_add(GOLDEN_GAMMA))
}

/// Uniform in [0, 1).
#[inline(always)]
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Uniform in [-1, 1).
#[inline(always)]
fn signed_unit(h: u64) -> f64 {
    unit(h) * 2.0 - 1.0
}

/// A seeded sequence of uniform numbers (splitmix64 stream).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GOLDEN_GAMMA);
        mix64(self.0)
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * unit(self.next())
    }
}

// ---------------------------------------------------------------------------------------------
// Field definitions.

/// The Ricker wavelet is tabulated over |τ| < RICKER_HALF_WIDTH layer spacings (beyond it
/// |ricker| < 1e-5) and interpolated linearly (error < 1e-6), saving five exps per voxel.
const RICKER_HALF_WIDTH: f64 = 2.5;
const RICKER_STEPS: usize = 8192;

fn ricker_table() -> &'static [f64] {
    static TABLE: OnceLock<Vec<f64>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..=RICKER_STEPS + 1)
            .map(|i| {
                Field::ricker(
                    -RICKER_HALF_WIDTH + 2.0 * RICKER_HALF_WIDTH * i as f64 / RICKER_STEPS as f64,
                )
            })
            .collect()
    })
}

#[inline(always)]
fn ricker_lut(tau: f64) -> f64 {
    // NaN and |τ| beyond the table are both 0.
    if tau.is_nan() || tau.abs() >= RICKER_HALF_WIDTH {
        return 0.0;
    }
    let table = ricker_table();
    let p = (tau + RICKER_HALF_WIDTH) * (RICKER_STEPS as f64 / (2.0 * RICKER_HALF_WIDTH));
    let i = p as usize;
    let f = p - i as f64;
    match (table.get(i), table.get(i + 1)) {
        (Some(a), Some(b)) => a + (b - a) * f,
        _ => 0.0,
    }
}

/// The wave's length unit: half the largest extent, `max((n - 1) / 2)` (1 for a single voxel).
fn wave_half_width(dims: Dims) -> f64 {
    let h = (dims.max_axis() as f64 - 1.0) / 2.0;
    if h > 0.0 { h } else { 1.0 }
}

fn sphere_dmax(dims: Dims) -> f64 {
    let c = [dims.x, dims.y, dims.z].map(|n| (n as f64 - 1.0) / 2.0);
    let d = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    if d > 0.0 { d } else { 1.0 }
}

const BLOB_COUNT: usize = 20;
const BLOB_CUTOFF_SIGMAS: f64 = 4.0;

#[derive(Debug, Clone)]
struct Blob {
    centre: [f64; 3],
    /// Phase of the drift on each axis.
    phase: [f64; 3],
    sigma: f64,
    amplitude: f64,
}

#[derive(Debug, Clone)]
struct SineTerm {
    amplitude: f64,
    freq: [f64; 3],
    phase: [f64; 3],
}

#[derive(Debug, Clone)]
struct Fault {
    normal: [f64; 3],
    point: [f64; 3],
    throw: f64,
}

#[derive(Debug, Clone)]
struct Field {
    kind: SynthKind,
    dims: Dims,
    steps: u64,
    seed: u64,
    range: (f64, f64),
    blobs: Vec<Blob>,
    sines: Vec<SineTerm>,
    faults: Vec<Fault>,
    fold_phase: [f64; 3],
    /// Seismic: interface parameters for k in LAYER_TABLE_FIRST.. (others computed on demand).
    layers: Vec<(f64, f64)>,
    noise_key: u64,
    /// [`Field::xy_term`] over the whole (x, y) plane, computed on first use when it is small.
    xy_plane: OnceLock<Option<Vec<f64>>>,
}

const LAYER_TABLE_FIRST: i64 = -64;
const LAYER_TABLE_LEN: usize = 192;
const XY_PLANE_MAX: u64 = 1 << 22;

const ML_FM: f64 = 6.0;
const ML_ALPHA: f64 = 0.25;
const SEIS_LAYERS: f64 = 40.0;
const RICKER_F: f64 = 0.5;

impl Field {
    fn new(spec: &SynthSpec) -> Field {
        let mut rng = Rng(splitmix64(spec.seed ^ 0x05EE_D0FB_10B5));
        let mut blobs = Vec::new();
        let mut sines = Vec::new();
        let mut faults = Vec::new();
        let mut fold_phase = [0.0; 3];
        match spec.kind {
            SynthKind::Blobs => {
                for i in 0..BLOB_COUNT {
                    // A few big soft blobs, then smaller ones.
                    let sigma = if i < 4 {
                        rng.range(0.08, 0.14)
                    } else {
                        rng.range(0.02, 0.07)
                    };
                    blobs.push(Blob {
                        centre: [
                            rng.range(0.15, 0.85),
                            rng.range(0.15, 0.85),
                            rng.range(0.15, 0.85),
                        ],
                        phase: [
                            rng.range(0.0, 2.0 * PI),
                            rng.range(0.0, 2.0 * PI),
                            rng.range(0.0, 2.0 * PI),
                        ],
                        sigma,
                        amplitude: rng.range(0.3, 0.9),
                    });
                }
                for _ in 0..3 {
                    sines.push(SineTerm {
                        amplitude: rng.range(0.015, 0.03),
                        freq: [
                            rng.range(6.0, 20.0),
                            rng.range(6.0, 20.0),
                            rng.range(6.0, 20.0),
                        ],
                        phase: [
                            rng.range(0.0, 2.0 * PI),
                            rng.range(0.0, 2.0 * PI),
                            rng.range(0.0, 2.0 * PI),
                        ],
                    });
                }
            }
            SynthKind::Seismic => {
                fold_phase = [
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 2.0 * PI),
                ];
                for _ in 0..3 {
                    // Steep planes: mostly horizontal normal, a little vertical component.
                    let a = rng.range(0.0, 2.0 * PI);
                    let nz = rng.range(0.2, 0.45);
                    let h = (1.0 - nz * nz).sqrt();
                    let sign = if rng.next() & 1 == 0 { 1.0 } else { -1.0 };
                    faults.push(Fault {
                        normal: [h * a.cos(), h * a.sin(), nz],
                        point: [rng.range(0.25, 0.75), rng.range(0.25, 0.75), 0.5],
                        throw: sign * rng.range(0.6, 1.6) / SEIS_LAYERS,
                    });
                }
            }
            _ => {}
        }
        Field {
            kind: spec.kind,
            dims: spec.dims,
            steps: spec.steps,
            seed: spec.seed,
            range: natural_range(spec.kind, spec.dims),
            blobs,
            sines,
            faults,
            fold_phase,
            layers: if spec.kind == SynthKind::Seismic {
                (0..LAYER_TABLE_LEN as i64)
                    .map(|i| Self::layer_params(spec.seed, LAYER_TABLE_FIRST + i))
                    .collect()
            } else {
                Vec::new()
            },
            noise_key: splitmix64(spec.seed ^ 0x0005_E15A_1C00),
            xy_plane: OnceLock::new(),
        }
    }

    /// Maps a natural value onto type `T` (see the module docs).
    #[inline(always)]
    fn quantize<T: Voxel>(&self, v: f64) -> T {
        if T::TYPE.is_float() {
            return T::from_f64(v);
        }
        let (lo, hi) = self.range;
        let mut t = (v - lo) / (hi - lo);
        if self.kind == SynthKind::Sphere {
            t = 1.0 - t;
        }
        let t = t.clamp(0.0, 1.0);
        if T::MIN_F64 < 0.0 {
            T::from_f64(-T::MAX_F64 + 2.0 * T::MAX_F64 * t)
        } else {
            T::from_f64(T::MAX_F64 * t)
        }
    }

    fn norm(&self, x: f64, axis: usize) -> f64 {
        let n = self.dims.to_array()[axis] as f64;
        (x + 0.5) / n
    }

    fn blob_centre(&self, b: &Blob, t: f64) -> [f64; 3] {
        if self.steps <= 1 {
            return b.centre;
        }
        let w = 2.0 * PI * t / self.steps as f64;
        [0, 1, 2].map(|i| b.centre[i] + 0.08 * (w + b.phase[i]).sin())
    }

    /// Gaussian factor along one axis, or 0 beyond the cut-off.
    #[inline(always)]
    fn gauss(u: f64, c: f64, sigma: f64) -> f64 {
        let d = (u - c) / sigma;
        if d.abs() > BLOB_CUTOFF_SIGMAS {
            0.0
        } else {
            (-0.5 * d * d).exp()
        }
    }

    #[inline(always)]
    fn sine_axis(term: &SineTerm, u: f64, axis: usize) -> f64 {
        (2.0 * PI * term.freq[axis] * u + term.phase[axis]).sin()
    }

    fn point(&self, x: f64, y: f64, z: f64, t: f64) -> f64 {
        match self.kind {
            SynthKind::Blobs => {
                let u = [self.norm(x, 0), self.norm(y, 1), self.norm(z, 2)];
                let mut acc = 0.0;
                for b in &self.blobs {
                    let c = self.blob_centre(b, t);
                    let gz = Self::gauss(u[2], c[2], b.sigma);
                    let gy = Self::gauss(u[1], c[1], b.sigma);
                    let gx = Self::gauss(u[0], c[0], b.sigma);
                    if gz == 0.0 || gy == 0.0 || gx == 0.0 {
                        continue;
                    }
                    acc += (b.amplitude * gz) * gy * gx;
                }
                for s in &self.sines {
                    let syz =
                        s.amplitude * Self::sine_axis(s, u[2], 2) * Self::sine_axis(s, u[1], 1);
                    acc += syz * Self::sine_axis(s, u[0], 0);
                }
                acc.clamp(0.0, 1.0)
            }
            SynthKind::MarschnerLobb => {
                let zc = self.ml_coord(z, 2);
                let zterm = self.ml_z(zc);
                self.ml(self.ml_coord(x, 0), self.ml_coord(y, 1), zterm)
            }
            SynthKind::Sphere => self.sphere_d(x, y, z),
            SynthKind::Wave => self.wave(self.sphere_d(x, y, z), t),
            SynthKind::Seismic => {
                let u = [self.norm(x, 0), self.norm(y, 1), self.norm(z, 2)];
                let fold = self.seis_fold(u[0], u[1]);
                let noise =
                    signed_unit(self.voxel_hash(x.round(), y.round(), z.round(), t.round()));
                self.seis(u, fold, noise)
            }
        }
    }

    // Marschner–Lobb.
    fn ml_coord(&self, x: f64, axis: usize) -> f64 {
        let n = self.dims.to_array()[axis];
        if n <= 1 {
            0.0
        } else {
            -1.0 + 2.0 * x / (n - 1) as f64
        }
    }
    #[inline(always)]
    fn ml_z(&self, zc: f64) -> f64 {
        1.0 - (PI * zc / 2.0).sin()
    }
    #[inline(always)]
    fn ml(&self, xc: f64, yc: f64, zterm: f64) -> f64 {
        Self::ml_combine(zterm, Self::ml_radial(xc, yc))
    }
    /// `α(1 + ρr(√(x² + y²)))`, which depends on x and y only.
    #[inline(always)]
    fn ml_radial(xc: f64, yc: f64) -> f64 {
        let r = (xc * xc + yc * yc).sqrt();
        let rho_r = (2.0 * PI * ML_FM * (PI * r / 2.0).cos()).cos();
        ML_ALPHA * (1.0 + rho_r)
    }
    #[inline(always)]
    fn ml_combine(zterm: f64, radial: f64) -> f64 {
        (zterm + radial) / (2.0 * (1.0 + ML_ALPHA))
    }

    // Sphere and wave.
    #[inline(always)]
    fn sphere_d(&self, x: f64, y: f64, z: f64) -> f64 {
        let dx = x - (self.dims.x as f64 - 1.0) / 2.0;
        let dy = y - (self.dims.y as f64 - 1.0) / 2.0;
        let dz = z - (self.dims.z as f64 - 1.0) / 2.0;
        (dx * dx + dy * dy + dz * dz).sqrt()
    }
    fn wave_radius(&self, t: f64) -> f64 {
        if self.steps <= 1 {
            0.5
        } else {
            0.1 + 0.8 * t / (self.steps - 1) as f64
        }
    }
    #[inline(always)]
    fn wave(&self, d: f64, t: f64) -> f64 {
        let s = d / wave_half_width(self.dims) - self.wave_radius(t);
        (6.0 * PI * s).cos() * (-(s / 0.12) * (s / 0.12)).exp()
    }

    // Seismic.
    #[inline(always)]
    fn voxel_hash(&self, x: f64, y: f64, z: f64, t: f64) -> u64 {
        let d = self.dims;
        let linear =
            (x as u64).wrapping_add(d.x.wrapping_mul((y as u64).wrapping_add(
                d.y.wrapping_mul((z as u64).wrapping_add(d.z.wrapping_mul(t as u64))),
            )));
        splitmix64(self.noise_key ^ linear)
    }
    #[inline(always)]
    fn seis_fold(&self, ux: f64, uy: f64) -> f64 {
        let p = self.fold_phase;
        0.04 * (2.0 * PI * (0.8 * ux + p[0])).sin() * (2.0 * PI * (0.6 * uy + p[1])).cos()
            + 0.02 * (2.0 * PI * (1.7 * ux + 1.3 * uy) + p[2]).sin()
    }
    #[inline(always)]
    fn layer_hash(seed: u64, k: i64, salt: u64) -> u64 {
        splitmix64(splitmix64(seed ^ salt) ^ k as u64)
    }
    /// Position (in layer spacings) and reflectivity of interface `k`.
    fn layer_params(seed: u64, k: i64) -> (f64, f64) {
        let pos = k as f64 + 0.3 * signed_unit(Self::layer_hash(seed, k, 0x1A7E));
        let refl = signed_unit(Self::layer_hash(seed, k, 0x2EF1));
        (pos, refl)
    }
    #[inline(always)]
    fn layer(&self, k: i64) -> (f64, f64) {
        match self.layers.get((k - LAYER_TABLE_FIRST) as usize) {
            Some(&p) if k >= LAYER_TABLE_FIRST => p,
            _ => Self::layer_params(self.seed, k),
        }
    }
    #[inline(always)]
    fn ricker(tau: f64) -> f64 {
        let a = PI * RICKER_F * tau;
        let a2 = a * a;
        (1.0 - 2.0 * a2) * (-a2).exp()
    }
    /// `u`: normalised coordinates, `fold`: the fold at (ux, uy), `noise` in [-1, 1].
    #[inline(always)]
    fn seis(&self, u: [f64; 3], fold: f64, noise: f64) -> f64 {
        let mut w = u[2] - fold * (0.5 + u[2]);
        for f in &self.faults {
            let side = f.normal[0] * (u[0] - f.point[0])
                + f.normal[1] * (u[1] - f.point[1])
                + f.normal[2] * (u[2] - f.point[2]);
            if side > 0.0 {
                w += f.throw;
            }
        }
        let l = w * SEIS_LAYERS;
        let k0 = l.floor() as i64;
        let mut acc = 0.0;
        for k in (k0 - 2)..=(k0 + 2) {
            let (pos, refl) = self.layer(k);
            acc += refl * ricker_lut(l - pos);
        }
        (0.7 * acc + 0.05 * noise).clamp(-1.0, 1.0)
    }

    /// The part of the field that depends on (x, y) only: the seismic fold, the Marschner–Lobb
    /// radial term.
    fn xy_term(&self, x: f64, y: f64) -> f64 {
        match self.kind {
            SynthKind::Seismic => self.seis_fold(self.norm(x, 0), self.norm(y, 1)),
            SynthKind::MarschnerLobb => Self::ml_radial(self.ml_coord(x, 0), self.ml_coord(y, 1)),
            _ => 0.0,
        }
    }

    /// Computes one z-slice of step `t` as natural values into `out` (dims.x × dims.y), rows in
    /// parallel. Bit-identical to [`Field::point`] at integer coordinates.
    fn fill_slice_typed<T: Voxel>(&self, t: u64, z: u64, out: &mut [u8]) {
        let nx = self.dims.x as usize;
        let size = std::mem::size_of::<T>();
        let tf = t as f64;
        let zf = z as f64;
        // Per-slice tables, shared by all rows.
        struct BlobRow {
            amp_gz: f64,
            cy: f64,
            sigma: f64,
            gx: Vec<f64>,
            x_lo: usize,
            x_hi: usize,
        }
        let mut blob_rows: Vec<BlobRow> = Vec::new();
        let mut sine_x: Vec<Vec<f64>> = Vec::new();
        let mut sine_z: Vec<f64> = Vec::new();
        if self.kind == SynthKind::Blobs {
            let uz = self.norm(zf, 2);
            for b in &self.blobs {
                let c = self.blob_centre(b, tf);
                let gz = Self::gauss(uz, c[2], b.sigma);
                if gz == 0.0 {
                    continue;
                }
                let gx: Vec<f64> = (0..nx)
                    .map(|x| Self::gauss(self.norm(x as f64, 0), c[0], b.sigma))
                    .collect();
                let x_lo = gx.iter().position(|&g| g != 0.0).unwrap_or(nx);
                let x_hi = gx.iter().rposition(|&g| g != 0.0).map_or(x_lo, |i| i + 1);
                if x_lo >= x_hi {
                    continue;
                }
                blob_rows.push(BlobRow {
                    amp_gz: b.amplitude * gz,
                    cy: c[1],
                    sigma: b.sigma,
                    gx,
                    x_lo,
                    x_hi,
                });
            }
            for s in &self.sines {
                sine_x.push(
                    (0..nx)
                        .map(|x| Self::sine_axis(s, self.norm(x as f64, 0), 0))
                        .collect(),
                );
                sine_z.push(s.amplitude * Self::sine_axis(s, self.norm(zf, 2), 2));
            }
        }
        let ml_zterm = self.ml_z(self.ml_coord(zf, 2));

        // Terms that depend on (x, y) only, computed once for the whole plane when it is small.
        let plane = match self.kind {
            SynthKind::Seismic | SynthKind::MarschnerLobb => self
                .xy_plane
                .get_or_init(|| {
                    (self.dims.slice_voxels() <= XY_PLANE_MAX).then(|| {
                        let ny = self.dims.y as usize;
                        (0..nx * ny)
                            .into_par_iter()
                            .map(|i| self.xy_term((i % nx) as f64, (i / nx) as f64))
                            .collect()
                    })
                })
                .as_deref(),
            _ => None,
        };

        out.par_chunks_mut(nx * size).enumerate().for_each_init(
            || vec![0.0f64; nx],
            |row, (y, bytes)| {
                let yf = y as f64;
                match self.kind {
                    SynthKind::Blobs => {
                        row.fill(0.0);
                        let uy = self.norm(yf, 1);
                        for b in &blob_rows {
                            let gy = Self::gauss(uy, b.cy, b.sigma);
                            if gy == 0.0 {
                                continue;
                            }
                            let a = b.amp_gz * gy;
                            for (r, g) in row[b.x_lo..b.x_hi].iter_mut().zip(&b.gx[b.x_lo..b.x_hi])
                            {
                                if *g != 0.0 {
                                    *r += a * g;
                                }
                            }
                        }
                        for (i, s) in self.sines.iter().enumerate() {
                            let syz = sine_z[i] * Self::sine_axis(s, uy, 1);
                            for (r, sx) in row.iter_mut().zip(&sine_x[i]) {
                                *r += syz * sx;
                            }
                        }
                        for r in row.iter_mut() {
                            *r = r.clamp(0.0, 1.0);
                        }
                    }
                    SynthKind::MarschnerLobb => match plane {
                        Some(p) => {
                            for (r, a) in row.iter_mut().zip(&p[y * nx..(y + 1) * nx]) {
                                *r = Self::ml_combine(ml_zterm, *a);
                            }
                        }
                        None => {
                            let yc = self.ml_coord(yf, 1);
                            for (x, r) in row.iter_mut().enumerate() {
                                *r = self.ml(self.ml_coord(x as f64, 0), yc, ml_zterm);
                            }
                        }
                    },
                    SynthKind::Sphere => {
                        for (x, r) in row.iter_mut().enumerate() {
                            *r = self.sphere_d(x as f64, yf, zf);
                        }
                    }
                    SynthKind::Wave => {
                        for (x, r) in row.iter_mut().enumerate() {
                            *r = self.wave(self.sphere_d(x as f64, yf, zf), tf);
                        }
                    }
                    SynthKind::Seismic => {
                        let uy = self.norm(yf, 1);
                        let uz = self.norm(zf, 2);
                        let folds = plane.map(|p| &p[y * nx..(y + 1) * nx]);
                        for (x, r) in row.iter_mut().enumerate() {
                            let ux = self.norm(x as f64, 0);
                            let fold = match folds {
                                Some(f) => f[x],
                                None => self.seis_fold(ux, uy),
                            };
                            let noise = signed_unit(self.voxel_hash(x as f64, yf, zf, tf));
                            *r = self.seis([ux, uy, uz], fold, noise);
                        }
                    }
                }
                for (v, b) in row.iter().zip(bytes.chunks_exact_mut(size)) {
                    b.copy_from_slice(bytemuck::bytes_of(&self.quantize::<T>(*v)));
                }
            },
        );
    }
}

struct SynthReader {
    header: VolumeHeader,
    field: Field,
    /// Index of the next slice over all time steps.
    next: u64,
}

impl VolumeReader for SynthReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let n = self.header.slices_to_read(out.len(), self.next)?;
        let sb = self.header.slice_bytes();
        let nz = self.header.dims.z;
        let start = self.next;
        let field = &self.field;
        voltile_core::with_voxel_type!(self.header.voxel_type, T => {
            out.par_chunks_mut(sb).enumerate().for_each(|(i, slice)| {
                let g = start + i as u64;
                field.fill_slice_typed::<T>(g / nz, g % nz, slice);
            });
        });
        self.next += n;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_reference_values() {
        // First outputs of the reference splitmix64 stream seeded with 0.
        let mut r = Rng(0);
        assert_eq!(r.next(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next(), 0x6E78_9E6A_A1B9_65F4);
    }

    #[test]
    fn names_round_trip() {
        for k in SynthKind::ALL {
            assert_eq!(k.name().parse::<SynthKind>().unwrap(), k);
        }
        assert!("cube".parse::<SynthKind>().is_err());
    }

    #[test]
    fn ricker_table_matches_formula() {
        for i in -2000..=2000 {
            let tau = i as f64 * 0.00123;
            assert!((ricker_lut(tau) - Field::ricker(tau)).abs() < 1e-6, "{tau}");
        }
        assert_eq!(ricker_lut(2.6), 0.0);
        assert!(Field::ricker(2.5).abs() < 1e-5);
    }

    #[test]
    fn ricker_peak_and_zero_crossing() {
        assert_eq!(Field::ricker(0.0), 1.0);
        let zc = 1.0 / (2.0f64.sqrt() * PI * RICKER_F);
        assert!(Field::ricker(zc).abs() < 1e-12);
    }
}
