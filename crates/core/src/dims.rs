use crate::CoreError;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The size of a 3D grid in voxels, x fastest-varying.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Dims {
    pub x: u64,
    pub y: u64,
    pub z: u64,
}

impl Dims {
    pub const fn new(x: u64, y: u64, z: u64) -> Dims {
        Dims { x, y, z }
    }

    /// `[x, y, z]`.
    pub fn to_array(self) -> [u64; 3] {
        [self.x, self.y, self.z]
    }

    pub fn from_array(a: [u64; 3]) -> Dims {
        Dims {
            x: a[0],
            y: a[1],
            z: a[2],
        }
    }

    /// `[z, y, x]`: the array shape in storage order.
    pub fn zyx(self) -> [u64; 3] {
        [self.z, self.y, self.x]
    }

    /// Number of voxels, or `None` on overflow.
    pub fn checked_voxels(self) -> Option<u64> {
        self.x.checked_mul(self.y)?.checked_mul(self.z)
    }

    /// Number of voxels (saturating; dims are validated against overflow at parse time).
    pub fn voxels(self) -> u64 {
        self.checked_voxels().unwrap_or(u64::MAX)
    }

    /// Voxels in one z-slice.
    pub fn slice_voxels(self) -> u64 {
        self.x.saturating_mul(self.y)
    }

    pub fn is_empty(self) -> bool {
        self.x == 0 || self.y == 0 || self.z == 0
    }

    pub fn max_axis(self) -> u64 {
        self.x.max(self.y).max(self.z)
    }

    /// The whole grid as a region.
    pub fn full_region(self) -> Region {
        Region {
            min: [0; 3],
            max: self.to_array(),
        }
    }

    /// Dims of the next-coarser pyramid level (2×2×2 averaging, odd sizes rounded up).
    pub fn halved(self) -> Dims {
        Dims {
            x: self.x.div_ceil(2),
            y: self.y.div_ceil(2),
            z: self.z.div_ceil(2),
        }
    }

    /// Linear index of (x, y, z) in a dense z,y,x-ordered buffer.
    #[inline(always)]
    pub fn index(self, x: u64, y: u64, z: u64) -> usize {
        (x + self.x * (y + self.y * z)) as usize
    }
}

impl fmt::Display for Dims {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}×{}×{}", self.x, self.y, self.z)
    }
}

impl FromStr for Dims {
    type Err = CoreError;
    /// Parses `512x512x256` (also `×`, `*` or `,` as separators).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| CoreError::BadDims {
            text: s.to_string(),
            why: why.to_string(),
        };
        let parts: Vec<&str> = s.split(['x', 'X', '×', '*', ',']).map(str::trim).collect();
        if parts.len() != 3 {
            return Err(bad("need exactly three sizes"));
        }
        let mut a = [0u64; 3];
        for (i, p) in parts.iter().enumerate() {
            a[i] = p
                .parse()
                .map_err(|_| bad(&format!("{p:?} is not a whole number")))?;
            if a[i] == 0 {
                return Err(bad("sizes must be at least 1"));
            }
        }
        let d = Dims::from_array(a);
        if d.checked_voxels().is_none_or(|v| v > 1 << 48) {
            return Err(bad("more than 2^48 voxels"));
        }
        Ok(d)
    }
}

/// A half-open box of voxels, `[min, max)`, in x, y, z order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Region {
    pub min: [u64; 3],
    pub max: [u64; 3],
}

impl Region {
    pub fn new(min: [u64; 3], max: [u64; 3]) -> Region {
        Region { min, max }
    }

    pub fn dims(&self) -> Dims {
        Dims {
            x: self.max[0].saturating_sub(self.min[0]),
            y: self.max[1].saturating_sub(self.min[1]),
            z: self.max[2].saturating_sub(self.min[2]),
        }
    }

    pub fn is_empty(&self) -> bool {
        (0..3).any(|i| self.max[i] <= self.min[i])
    }

    pub fn voxels(&self) -> u64 {
        if self.is_empty() {
            0
        } else {
            self.dims().voxels()
        }
    }

    /// Checks that the region is non-empty and lies inside `dims`.
    pub fn check_within(&self, dims: Dims) -> Result<(), CoreError> {
        if self.is_empty() {
            return Err(CoreError::EmptyRegion(self.to_string()));
        }
        let d = dims.to_array();
        if (0..3).any(|i| self.max[i] > d[i]) {
            return Err(CoreError::RegionOutside {
                region: self.to_string(),
                dims: dims.to_string(),
            });
        }
        Ok(())
    }

    /// The intersection with another region (may be empty).
    pub fn intersect(&self, other: &Region) -> Region {
        let mut r = *self;
        for i in 0..3 {
            r.min[i] = self.min[i].max(other.min[i]);
            r.max[i] = self.max[i].min(other.max[i]).max(r.min[i]);
        }
        r
    }

    /// The same box at the next coarser pyramid level (covering every voxel it touched).
    pub fn halved(&self) -> Region {
        Region {
            min: self.min.map(|v| v / 2),
            max: self.max.map(|v| v.div_ceil(2)),
        }
    }

    /// The same box `levels` levels coarser.
    pub fn at_coarser_level(&self, levels: u32) -> Region {
        (0..levels).fold(*self, |r, _| r.halved())
    }

    /// The finest of a pyramid's `levels` levels (0 = full resolution, each coarser level
    /// halving every axis) at which this region, given in level-0 voxels, holds at most
    /// `max_voxels` voxels; the coarsest level when none does. The one rule behind every
    /// "finest level under a budget" choice (context and lens levels, analyses under a memory
    /// limit, `--level auto`); a budget in bytes is `budget_bytes / voxel size` voxels.
    pub fn finest_level_within(&self, levels: usize, max_voxels: u64) -> usize {
        (0..levels)
            .find(|&l| self.at_coarser_level(l as u32).voxels() <= max_voxels)
            .unwrap_or(levels.saturating_sub(1))
    }
}

impl fmt::Display for Region {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{}:{},{},{}",
            self.min[0], self.min[1], self.min[2], self.max[0], self.max[1], self.max[2]
        )
    }
}

impl FromStr for Region {
    type Err = CoreError;
    /// Parses `x0,y0,z0:x1,y1,z1` (half-open), refusing an empty region.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let r = Region::parse_corners(s)?;
        if r.is_empty() {
            return Err(CoreError::BadRegion {
                text: s.to_string(),
                why: "max must exceed min on every axis".to_string(),
            });
        }
        Ok(r)
    }
}

impl Region {
    /// Parses the two corners `x0,y0,z0:x1,y1,z1`, which may make an empty region (a caller
    /// that tells a malformed text from an empty box checks [`Region::is_empty`] itself).
    pub fn parse_corners(s: &str) -> Result<Region, CoreError> {
        let bad = |why: &str| CoreError::BadRegion {
            text: s.to_string(),
            why: why.to_string(),
        };
        let (a, b) = s
            .split_once(':')
            .ok_or_else(|| bad("missing ':' between corners"))?;
        let corner = |t: &str| -> Result<[u64; 3], CoreError> {
            let p: Vec<&str> = t.split(',').map(str::trim).collect();
            if p.len() != 3 {
                return Err(bad("each corner needs three coordinates"));
            }
            let mut c = [0u64; 3];
            for i in 0..3 {
                c[i] = p[i]
                    .parse()
                    .map_err(|_| bad(&format!("{:?} is not a whole number", p[i])))?;
            }
            Ok(c)
        };
        Ok(Region {
            min: corner(a)?,
            max: corner(b)?,
        })
    }
}

/// Physical size of one voxel along x, y, z (units are the dataset's, usually mm or m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spacing {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Default for Spacing {
    fn default() -> Self {
        Spacing {
            x: 1.0,
            y: 1.0,
            z: 1.0,
        }
    }
}

impl Spacing {
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
    pub fn from_array(a: [f64; 3]) -> Spacing {
        Spacing {
            x: a[0],
            y: a[1],
            z: a[2],
        }
    }
    pub fn is_valid(self) -> bool {
        self.to_array().iter().all(|v| v.is_finite() && *v > 0.0)
    }
    /// Spacing at the next coarser level (each voxel covers twice the distance).
    pub fn doubled(self) -> Spacing {
        Spacing {
            x: self.x * 2.0,
            y: self.y * 2.0,
            z: self.z * 2.0,
        }
    }
}

impl fmt::Display for Spacing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{},{},{}", self.x, self.y, self.z)
    }
}

impl FromStr for Spacing {
    type Err = CoreError;
    /// Parses `1,1,2.5` (a single number means isotropic).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| CoreError::BadSpacing {
            text: s.to_string(),
            why: why.to_string(),
        };
        let p: Result<Vec<f64>, _> = s
            .split([',', 'x'])
            .map(|t| t.trim().parse::<f64>())
            .collect();
        let p = p.map_err(|_| bad("not a number"))?;
        let sp = match p.as_slice() {
            [v] => Spacing {
                x: *v,
                y: *v,
                z: *v,
            },
            [x, y, z] => Spacing {
                x: *x,
                y: *y,
                z: *z,
            },
            _ => return Err(bad("need one or three values")),
        };
        if !sp.is_valid() {
            return Err(bad("values must be positive and finite"));
        }
        Ok(sp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_finest_level_within_a_budget() {
        // 100³ at levels 0..4: 100³, 50³, 25³, 13³.
        let r = Dims::new(100, 100, 100).full_region();
        assert_eq!(r.finest_level_within(4, 1_000_000), 0);
        assert_eq!(r.finest_level_within(4, 999_999), 1);
        assert_eq!(r.finest_level_within(4, 25 * 25 * 25), 2);
        assert_eq!(r.finest_level_within(4, 13 * 13 * 13), 3);
        // Nothing fits: the coarsest level; an empty pyramid: level 0.
        assert_eq!(r.finest_level_within(4, 10), 3);
        assert_eq!(r.finest_level_within(0, 10), 0);
        // A region off the origin rounds outwards at each level.
        let lens = Region::new([1, 1, 1], [5, 5, 5]);
        assert_eq!(lens.at_coarser_level(1).voxels(), 27);
        assert_eq!(lens.finest_level_within(3, 27), 1);
    }

    #[test]
    fn dims_parse() {
        assert_eq!("512x256x3".parse::<Dims>().unwrap(), Dims::new(512, 256, 3));
        assert_eq!("4×5×6".parse::<Dims>().unwrap(), Dims::new(4, 5, 6));
        assert!("0x1x1".parse::<Dims>().is_err());
        assert!("1x1".parse::<Dims>().is_err());
        assert!("99999999x99999999x99999999".parse::<Dims>().is_err());
        assert_eq!(Dims::new(5, 4, 1).halved(), Dims::new(3, 2, 1));
    }

    #[test]
    fn region_parse_and_check() {
        let r: Region = "0,0,0:256,128,64".parse().unwrap();
        assert_eq!(r.dims(), Dims::new(256, 128, 64));
        assert!(r.check_within(Dims::new(256, 128, 64)).is_ok());
        assert!(r.check_within(Dims::new(255, 128, 64)).is_err());
        assert!("5,5,5:5,6,6".parse::<Region>().is_err());
        assert!("1,2:3,4".parse::<Region>().is_err());
        let h = Region::new([1, 2, 3], [5, 6, 7]).halved();
        assert_eq!(h, Region::new([0, 1, 1], [3, 3, 4]));
        assert_eq!(r.to_string().parse::<Region>().unwrap(), r);
    }

    #[test]
    fn spacing_parse() {
        assert_eq!(
            "2".parse::<Spacing>().unwrap(),
            Spacing {
                x: 2.0,
                y: 2.0,
                z: 2.0
            }
        );
        assert!("1,0,1".parse::<Spacing>().is_err());
        assert!("1,nan,1".parse::<Spacing>().is_err());
    }
}
