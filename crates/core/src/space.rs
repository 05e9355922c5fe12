//! Where the voxels of a dataset are in the world: the index → physical mapping that NIfTI
//! (sform / qform), NRRD (space directions, origin), DICOM (ImageOrientationPatient /
//! ImagePositionPatient) and SEG-Y (trace coordinates) describe, and the unit of each axis.
//!
//! The centre of voxel `i = (i, j, k)` lies at
//! `p = origin + i·spacing.x·directions[0] + j·spacing.y·directions[1] + k·spacing.z·directions[2]`:
//! [`Spacing`] keeps the voxel size, this keeps the rest. The physical frame is named by
//! [`Frame`]: RAS (NIfTI: +x right, +y anterior, +z superior), LPS (DICOM and most NRRD: +x
//! left, +y posterior, +z superior), or unspecified (microscopy, seismic, simulations).

use crate::camera::{cross, dot, length as norm};
use crate::{CoreError, Spacing};
use serde::{Deserialize, Serialize};

/// The physical frame that coordinates are given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Frame {
    /// No anatomical meaning (or unknown): slices are labelled by axis, not by A/P, L/R, S/I.
    #[default]
    Unspecified,
    /// Patient coordinates, +x towards the patient's right, +y anterior, +z superior (NIfTI).
    Ras,
    /// Patient coordinates, +x towards the patient's left, +y posterior, +z superior (DICOM).
    Lps,
}

/// The index → physical mapping of a dataset (apart from its spacing) and its axes' units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Space {
    /// The physical position of the centre of voxel (0, 0, 0).
    pub origin: [f64; 3],
    /// The unit direction in physical space of the x, y and z index axes (one row each).
    pub directions: [[f64; 3]; 3],
    pub frame: Frame,
    /// The unit of the spacing along x, y and z, as UDUNITS-2 names the way OME-NGFF writes
    /// them (`millimeter`, `micrometer`, `meter`, `foot`, `millisecond`); `None` when unknown.
    pub units: [Option<String>; 3],
}

impl Default for Space {
    fn default() -> Space {
        Space {
            origin: [0.0; 3],
            directions: IDENTITY,
            frame: Frame::Unspecified,
            units: [None, None, None],
        }
    }
}

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// How far from unit length and from perpendicular the directions may be (files store them
/// rounded, often to 6 digits).
const TOLERANCE: f64 = 1e-3;

impl Space {
    /// The same units on every axis.
    pub fn with_unit(self, unit: Option<&str>) -> Space {
        Space {
            units: std::array::from_fn(|_| unit.map(str::to_string)),
            ..self
        }
    }

    /// A space from an index → physical matrix whose columns are the physical steps of one
    /// voxel along x, y and z (NIfTI's sform rows, NRRD's space directions): the spacing is
    /// the columns' lengths, the directions the columns normalised. `None` when a column is
    /// zero, not finite, or the columns are not perpendicular (a sheared grid).
    pub fn from_steps(
        steps: [[f64; 3]; 3],
        origin: [f64; 3],
        frame: Frame,
    ) -> Option<(Space, Spacing)> {
        let len: [f64; 3] = std::array::from_fn(|a| norm(steps[a]));
        if len.iter().any(|l| !(l.is_finite() && *l > 0.0)) || origin.iter().any(|o| !o.is_finite())
        {
            return None;
        }
        let directions: [[f64; 3]; 3] =
            std::array::from_fn(|a| std::array::from_fn(|c| steps[a][c] / len[a]));
        let space = Space {
            origin,
            directions,
            frame,
            units: [None, None, None],
        };
        space.validate().ok()?;
        Some((space, Spacing::from_array(len)))
    }

    /// Checks that the origin is finite and the directions are unit length and perpendicular
    /// (within 1e-3), so that the mapping is a rotation (or a reflection) of the index grid.
    pub fn validate(&self) -> Result<(), CoreError> {
        if self.origin.iter().any(|o| !o.is_finite()) {
            return Err(CoreError::BadSpace(format!(
                "space origin {:?} is not finite",
                self.origin
            )));
        }
        for (a, d) in self.directions.iter().enumerate() {
            let off = (norm(*d) - 1.0).abs();
            if off.is_nan() || off > TOLERANCE {
                return Err(CoreError::BadSpace(format!(
                    "direction of axis {} {d:?} is not a unit vector",
                    ["x", "y", "z"][a]
                )));
            }
        }
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            if dot(self.directions[a], self.directions[b]).abs() > TOLERANCE {
                return Err(CoreError::BadSpace(format!(
                    "directions of axes {} and {} are not perpendicular (a sheared grid)",
                    ["x", "y", "z"][a],
                    ["x", "y", "z"][b]
                )));
            }
        }
        Ok(())
    }

    /// Whether the index axes run along the physical axes, in order and in their positive
    /// sense (the directions are the identity within the tolerance).
    pub fn is_identity(&self) -> bool {
        (0..3).all(|a| (0..3).all(|c| (self.directions[a][c] - IDENTITY[a][c]).abs() <= TOLERANCE))
    }

    /// Whether the index axes x, y, z form a left-handed frame in physical space (the
    /// directions' determinant is negative): one axis (or all three) stored reversed, as in a
    /// radiological NIfTI whose x runs towards the patient's left. Drawn in index space such a
    /// dataset is mirrored ([`crate::camera::Camera::mirror`]).
    pub fn is_left_handed(&self) -> bool {
        let [a, b, c] = self.directions;
        dot(a, cross(b, c)) < 0.0
    }

    /// The physical position of the centre of voxel `index` (fractional indices allowed).
    pub fn to_physical(&self, spacing: Spacing, index: [f64; 3]) -> [f64; 3] {
        let s = spacing.to_array();
        std::array::from_fn(|c| {
            self.origin[c]
                + (0..3)
                    .map(|a| index[a] * s[a] * self.directions[a][c])
                    .sum::<f64>()
        })
    }

    /// The same space with its origin moved to the centre of voxel `index` (fractional
    /// indices allowed): the space of a region, a resampled or a coarser grid that starts
    /// there.
    pub fn at(&self, spacing: Spacing, index: [f64; 3]) -> Space {
        Space {
            origin: self.to_physical(spacing, index),
            ..self.clone()
        }
    }

    /// The direction of index axis `axis` (0 = x) in RAS patient coordinates, for a space
    /// with an anatomical frame.
    pub fn ras_direction(&self, axis: usize) -> Option<[f64; 3]> {
        let d = self.directions[axis];
        match self.frame {
            Frame::Ras => Some(d),
            Frame::Lps => Some([-d[0], -d[1], d[2]]),
            Frame::Unspecified => None,
        }
    }

    /// The anatomical labels of the low and the high end of index axis `axis` (0 = x): the
    /// patient direction the axis runs along most, e.g. `("L", "R")` for an axis that runs
    /// from the patient's left to the right. `None` without an anatomical frame.
    pub fn axis_labels(&self, axis: usize) -> Option<(&'static str, &'static str)> {
        let d = self.ras_direction(axis)?;
        let c = (0..3)
            .max_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs()))
            .unwrap_or(0);
        // (towards −, towards +) of each RAS axis.
        let ends = [("L", "R"), ("P", "A"), ("I", "S")][c];
        Some(if d[c] >= 0.0 { ends } else { (ends.1, ends.0) })
    }

    /// A one-line description: `RAS, x L→R, y P→A, z I→S, origin (…) mm`, or the unit and
    /// origin without an anatomical frame.
    pub fn describe(&self) -> String {
        let axes: Vec<String> = (0..3)
            .map(|a| {
                let name = ["x", "y", "z"][a];
                match self.axis_labels(a) {
                    Some((lo, hi)) => format!("{name} {lo}→{hi}"),
                    None => {
                        let d = self.directions[a];
                        format!("{name} ({:.3}, {:.3}, {:.3})", d[0], d[1], d[2])
                    }
                }
            })
            .collect();
        let frame = match self.frame {
            Frame::Ras => "RAS",
            Frame::Lps => "LPS",
            Frame::Unspecified => "no anatomical frame",
        };
        let units: Vec<&str> = self
            .units
            .iter()
            .map(|u| u.as_deref().unwrap_or("?"))
            .collect();
        format!(
            "{frame}, {}, origin ({}, {}, {}), units {}",
            axes.join(", "),
            self.origin[0],
            self.origin[1],
            self.origin[2],
            units.join(" / ")
        )
    }
}

/// The UDUNITS-2 name of a length or time unit as files abbreviate it (`mm`, `um`, `µm`,
/// `m`, `ft`, `ms`, `s`), or the name itself when it already is one; `None` for others.
pub fn unit_name(unit: &str) -> Option<&'static str> {
    Some(match unit.trim().to_ascii_lowercase().as_str() {
        "mm" | "millimeter" | "millimetre" | "millimeters" | "millimetres" => "millimeter",
        "um" | "µm" | "micron" | "micrometer" | "micrometre" => "micrometer",
        "nm" | "nanometer" | "nanometre" => "nanometer",
        "cm" | "centimeter" | "centimetre" => "centimeter",
        "m" | "meter" | "metre" | "meters" | "metres" => "meter",
        "km" | "kilometer" | "kilometre" => "kilometer",
        "ft" | "foot" | "feet" => "foot",
        "ms" | "millisecond" | "msec" => "millisecond",
        "us" | "µs" | "microsecond" => "microsecond",
        "s" | "second" | "sec" => "second",
        _ => return None,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn steps_give_spacing_directions_and_labels() {
        // An LPS axial series seen from the feet: x runs R→L, y A→P, z I→S at 0.5/0.5/2.5 mm.
        let (s, sp) = Space::from_steps(
            [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 2.5]],
            [-120.0, -130.0, 40.0],
            Frame::Lps,
        )
        .unwrap();
        assert_eq!(sp, Spacing::from_array([0.5, 0.5, 2.5]));
        assert!(s.is_identity());
        assert_eq!(s.axis_labels(0), Some(("R", "L")));
        assert_eq!(s.axis_labels(1), Some(("A", "P")));
        assert_eq!(s.axis_labels(2), Some(("I", "S")));
        assert_eq!(s.to_physical(sp, [2.0, 0.0, 1.0]), [-119.0, -130.0, 42.5]);
        // The same grid in RAS.
        let mut r = s.clone();
        r.frame = Frame::Ras;
        assert_eq!(r.axis_labels(0), Some(("L", "R")));
        // A sagittal grid: x runs posterior → anterior in RAS.
        let (sag, _) = Space::from_steps(
            [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],
            [0.0; 3],
            Frame::Ras,
        )
        .unwrap();
        assert_eq!(sag.axis_labels(0), Some(("P", "A")));
        assert_eq!(sag.axis_labels(1), Some(("S", "I")));
        assert_eq!(sag.axis_labels(2), Some(("L", "R")));
        assert!(!sag.is_identity());
        assert_eq!(Space::default().axis_labels(0), None);
    }

    #[test]
    fn sheared_or_degenerate_grids_are_refused() {
        let shear = [[1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(Space::from_steps(shear, [0.0; 3], Frame::Ras).is_none());
        let flat = [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(Space::from_steps(flat, [0.0; 3], Frame::Ras).is_none());
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(Space::from_steps(nan, [0.0; 3], Frame::Ras).is_none());
        let mut s = Space::default();
        s.origin[1] = f64::INFINITY;
        assert!(s.validate().is_err());
    }

    #[test]
    fn unit_names() {
        assert_eq!(unit_name("mm"), Some("millimeter"));
        assert_eq!(unit_name(" Metre "), Some("meter"));
        assert_eq!(unit_name("ms"), Some("millisecond"));
        assert_eq!(unit_name("parsec"), None);
    }
}
