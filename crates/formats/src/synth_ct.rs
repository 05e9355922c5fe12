//! CT-like phantoms in Hounsfield units, streamed as i16 [`VolumeReader`]s: test and demo data
//! whose materials are known (air −1000, fat −90, soft tissue 40, brain 35, CSF 8, bone up to
//! 1400, enamel 2500).
//!
//! - [`CtPhantom::Head`]: a head and neck in RAS voxel axes (+x the patient's right, +y
//!   anterior: the face looks towards +y, +z superior): scalp, a skull of
//!   two cortical tables around cancellous diploë, brain with two ventricles, eyes in bony
//!   orbits, a nose, maxillary sinuses, ears, a jaw with teeth and a cervical spine, plus a
//!   little deterministic noise.
//! - [`CtPhantom::Spheres`]: nested spheres: air, a soft-tissue ball of radius 0.42 and a bone
//!   ball of radius 0.2 at its centre (radii as fractions of the largest extent).
//!
//! Every edge is a smooth step over about 2.4 voxels (partial volume and the scanner's blur), so
//! the phantoms are band-limited enough for gradients and ray casting. The same dims always give the same
//! bytes, whatever slab sizes they are read in. Values are the HU themselves (no type mapping).

use crate::{FormatError, VolumeHeader, VolumeReader};
use rayon::prelude::*;
use voltile_core::{Dims, Spacing, VoxelType};

/// Which CT phantom.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CtPhantom {
    Head,
    Spheres,
}

impl CtPhantom {
    pub fn name(self) -> &'static str {
        match self {
            CtPhantom::Head => "ct-head",
            CtPhantom::Spheres => "ct-spheres",
        }
    }

    /// The phantom of a name (`ct-head`, `ct-spheres`), `None` for any other.
    pub fn from_name(s: &str) -> Option<CtPhantom> {
        match s.trim().to_ascii_lowercase().replace('_', "-").as_str() {
            "ct-head" | "head" => Some(CtPhantom::Head),
            "ct-spheres" | "spheres" => Some(CtPhantom::Spheres),
            _ => None,
        }
    }
}

/// Hounsfield units of the materials.
pub mod hu {
    pub const AIR: f64 = -1000.0;
    pub const FAT: f64 = -90.0;
    pub const SOFT_TISSUE: f64 = 40.0;
    pub const BRAIN: f64 = 35.0;
    pub const CSF: f64 = 8.0;
    pub const EYE: f64 = 12.0;
    pub const CANCELLOUS: f64 = 450.0;
    pub const CORTICAL: f64 = 1400.0;
    pub const BONE: f64 = 1000.0;
    pub const ENAMEL: f64 = 2500.0;
}

/// The phantom's value in HU at voxel (x, y, z) (voxel centres at integers) of a volume of
/// `dims`, before rounding to i16.
pub fn value(phantom: CtPhantom, dims: Dims, x: f64, y: f64, z: f64) -> f64 {
    let l = dims.x.max(dims.y).max(dims.z).max(1) as f64;
    // Centred coordinates in units of the largest extent.
    let q = [
        (x + 0.5 - dims.x as f64 / 2.0) / l,
        (y + 0.5 - dims.y as f64 / 2.0) / l,
        (z + 0.5 - dims.z as f64 / 2.0) / l,
    ];
    // One voxel, and the partial-volume weight of a signed distance (negative inside).
    let w = 1.0 / l;
    // A smooth step over 2.4 voxels, like a scanner's blur: sharper edges alias into terraces
    // (contour rings in shaded renders, whatever the sampling).
    let inside = |d: f64| {
        let t = (0.5 - d / (2.4 * w)).clamp(0.0, 1.0);
        t * t * (3.0 - 2.0 * t)
    };
    match phantom {
        CtPhantom::Spheres => {
            let r = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
            let mut v = hu::AIR;
            v = mix(v, hu::SOFT_TISSUE, inside(r - 0.42));
            mix(v, hu::BONE, inside(r - 0.2))
        }
        CtPhantom::Head => head(q, inside) + noise(x, y, z),
    }
}

fn mix(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// Approximate signed distance to an axis-aligned ellipsoid (exact for spheres).
fn ellipsoid(q: [f64; 3], c: [f64; 3], r: [f64; 3]) -> f64 {
    let k: f64 = (0..3)
        .map(|a| ((q[a] - c[a]) / r[a]).powi(2))
        .sum::<f64>()
        .sqrt();
    (k - 1.0) * r[0].min(r[1]).min(r[2])
}

/// Smooth union of two signed distances (blend radius `k`).
fn smin(a: f64, b: f64, k: f64) -> f64 {
    let h = (0.5 + 0.5 * (b - a) / k).clamp(0.0, 1.0);
    b + (a - b) * h - k * h * (1.0 - h)
}

fn head(q: [f64; 3], inside: impl Fn(f64) -> f64) -> f64 {
    let [x, y, z] = q;
    let above = |z0: f64| inside(z0 - z);
    let below = |z0: f64| inside(z - z0);
    // The vault of the skull (above its base) and the face in front of and below it.
    let cranium = |s: f64| ellipsoid(q, [0.0, -0.04, 0.08], [0.27 - s, 0.32 - s, 0.28 - s]);
    let face = |s: f64| ellipsoid(q, [0.0, 0.1, -0.1], [0.2 - s, 0.21 - s, 0.2 - s]);
    let nose = ellipsoid(q, [0.0, 0.31, -0.05], [0.03, 0.06, 0.075]);
    let ears = ellipsoid(q, [x.signum() * 0.27, -0.03, 0.0], [0.025, 0.05, 0.065]);
    let neck = {
        let radial = (x * x / 0.12f64.powi(2) + (y + 0.03).powi(2) / 0.13f64.powi(2)).sqrt();
        ((radial - 1.0) * 0.12).max(z + 0.1)
    };
    let body = smin(
        smin(smin(cranium(0.0), face(0.0), 0.06), neck, 0.05),
        smin(nose, ears, 0.001),
        0.015,
    );
    let mut v = hu::AIR;
    v = mix(v, hu::SOFT_TISSUE, inside(body));
    // A thin layer of subcutaneous fat under the scalp.
    v = mix(
        v,
        hu::FAT,
        inside(cranium(0.01)) * (1.0 - inside(cranium(0.018))),
    );
    // The eyes and their orbits.
    let eye_c = [x.signum() * 0.095, 0.235, 0.0];
    let eye = ellipsoid(q, eye_c, [0.038; 3]);
    let orbit = ellipsoid(q, eye_c, [0.05; 3]);
    // Skull: outer and inner cortical tables around the diploë, above the skull base, open
    // where the orbits are.
    let base = above(-0.06);
    let skull = inside(cranium(0.02)) * (1.0 - inside(cranium(0.05))) * (1.0 - inside(orbit));
    let diploe = inside(cranium(0.028)) * (1.0 - inside(cranium(0.042)));
    v = mix(v, mix(hu::CORTICAL, hu::CANCELLOUS, diploe), skull * base);
    // The skull base: a plate under the brain.
    let plate = inside(cranium(0.02)) * above(-0.07) * below(-0.04);
    v = mix(v, hu::BONE, plate);
    // Facial bones: a shell under the skin of the face (cheekbones, maxilla), the orbits'
    // rims.
    let facial = inside(face(0.02)) * (1.0 - inside(face(0.035)));
    v = mix(
        v,
        hu::BONE,
        facial * inside(0.06 - y) * above(-0.17) * below(0.03),
    );
    let rim = inside(ellipsoid(q, eye_c, [0.06; 3])) * (1.0 - inside(orbit));
    v = mix(v, hu::BONE, rim * (y > 0.2) as u8 as f64);
    v = mix(v, hu::EYE, inside(eye));
    // Brain with two ventricles.
    v = mix(v, hu::BRAIN, inside(cranium(0.05)) * above(-0.04));
    for sx in [-1.0, 1.0] {
        let vent = ellipsoid(q, [sx * 0.04, -0.02, 0.1], [0.028, 0.1, 0.04]);
        v = mix(v, hu::CSF, inside(vent));
    }
    // Maxillary sinuses (air) behind the cheeks.
    for sx in [-1.0, 1.0] {
        let sinus = ellipsoid(q, [sx * 0.065, 0.2, -0.1], [0.035, 0.04, 0.035]);
        v = mix(v, hu::AIR, inside(sinus));
    }
    // The jaw: a U of bone low in the face, with a row of teeth above it.
    let u_shape = inside(face(0.025)) * (1.0 - inside(face(0.05))) * (y > 0.0) as u8 as f64;
    v = mix(v, hu::BONE, u_shape * above(-0.27) * below(-0.21));
    v = mix(
        v,
        hu::ENAMEL,
        u_shape * above(-0.2) * below(-0.17) * (y > 0.12) as u8 as f64,
    );
    // The cervical spine: vertebral bodies with discs between them.
    let spine = ((x * x + (y + 0.06).powi(2)).sqrt() - 0.032).max(z + 0.09);
    let disc = ((z * 40.0).fract().abs() < 0.2) as u8 as f64;
    v = mix(v, mix(hu::BONE, hu::SOFT_TISSUE, disc), inside(spine));
    v
}

/// Deterministic noise of about ±6 HU (a hash of the voxel position).
fn noise(x: f64, y: f64, z: f64) -> f64 {
    let mut h = (x as i64 as u64)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((y as i64 as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F))
        .wrapping_add((z as i64 as u64).wrapping_mul(0x1656_67B1_9E37_79F9));
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    // Sum of two uniforms: a triangular distribution on [−6, 6].
    let a = (h & 0xFFFF) as f64 / 65535.0;
    let b = ((h >> 16) & 0xFFFF) as f64 / 65535.0;
    (a + b - 1.0) * 6.0
}

/// The i16 value the reader emits at voxel (x, y, z).
pub fn voxel_value(phantom: CtPhantom, dims: Dims, x: u64, y: u64, z: u64) -> i16 {
    value(phantom, dims, x as f64, y as f64, z as f64)
        .round()
        .clamp(-1024.0, 3071.0) as i16
}

/// Streams a phantom of `dims` as i16 HU, unit spacing, one time step.
pub fn generator(phantom: CtPhantom, dims: Dims) -> Result<Box<dyn VolumeReader>, FormatError> {
    if dims.is_empty() || dims.checked_voxels().is_none_or(|v| v > 1 << 40) {
        return Err(FormatError::Usage(format!(
            "synthetic {}: dims {dims} must be at least 1 and at most 2^40 voxels",
            phantom.name()
        )));
    }
    Ok(Box::new(CtReader {
        header: VolumeHeader {
            dims,
            voxel_type: VoxelType::I16,
            spacing: Spacing::default(),
            time_steps: 1,
            time_step_seconds: None,
            source: format!("synthetic {} {dims} i16 (HU)", phantom.name()),
            // A patient lying in RAS: x to the right, the face towards +y, the top at +z.
            space: voltile_core::Space {
                frame: voltile_core::Frame::Ras,
                ..voltile_core::Space::default()
            }
            .with_unit(Some("millimeter")),
        },
        phantom,
        next: 0,
    }))
}

struct CtReader {
    header: VolumeHeader,
    phantom: CtPhantom,
    next: u64,
}

impl VolumeReader for CtReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let n = self.header.slices_to_read(out.len(), self.next)?;
        let sb = self.header.slice_bytes();
        let dims = self.header.dims;
        let (start, phantom) = (self.next, self.phantom);
        out.par_chunks_mut(sb).enumerate().for_each(|(i, slice)| {
            let z = (start + i as u64) % dims.z;
            for (j, px) in slice.chunks_exact_mut(2).enumerate() {
                let (x, y) = (j as u64 % dims.x, j as u64 / dims.x);
                px.copy_from_slice(&voxel_value(phantom, dims, x, y, z).to_ne_bytes());
            }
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
    fn materials_sit_where_they_should() {
        let d = Dims::new(64, 64, 64);
        // Spheres: centre bone, between the radii tissue, corners air.
        assert_eq!(voxel_value(CtPhantom::Spheres, d, 32, 32, 32), 1000);
        assert_eq!(voxel_value(CtPhantom::Spheres, d, 32, 32, 52), 40);
        assert_eq!(voxel_value(CtPhantom::Spheres, d, 0, 0, 0), -1000);
        // Head: brain in the middle of the vault, air in the corners, bone on the top of the
        // skull, a nose towards +y.
        let v = |x, y, z| voxel_value(CtPhantom::Head, d, x, y, z) as f64;
        assert!(
            (v(32, 30, 40) - hu::BRAIN).abs() < 10.0,
            "{}",
            v(32, 30, 40)
        );
        assert!((v(0, 0, 63) - hu::AIR).abs() < 10.0);
        let top = (40..64).map(|z| v(32, 30, z)).fold(f64::MIN, f64::max);
        assert!(top > 400.0, "skull top {top}");
        assert!(
            (v(32, 52, 27) - hu::SOFT_TISSUE).abs() < 15.0,
            "nose {}",
            v(32, 52, 27)
        );
        assert!((v(32, 9, 27) - hu::AIR).abs() < 10.0, "behind the head");
    }

    #[test]
    fn slabs_read_the_same_bytes() {
        let d = Dims::new(20, 18, 16);
        let mut whole = vec![0u8; 20 * 18 * 16 * 2];
        generator(CtPhantom::Head, d)
            .unwrap()
            .read_slices(&mut whole)
            .unwrap();
        let mut r = generator(CtPhantom::Head, d).unwrap();
        let mut parts = Vec::new();
        for n in [3usize, 5, 8] {
            let mut b = vec![0u8; n * 20 * 18 * 2];
            r.read_slices(&mut b).unwrap();
            parts.extend(b);
        }
        assert_eq!(parts, whole);
        assert!(generator(CtPhantom::Head, Dims::new(0, 1, 1)).is_err());
    }
}
