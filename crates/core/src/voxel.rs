use crate::CoreError;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The scalar type of a volume's samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VoxelType {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    F32,
    F64,
}

impl VoxelType {
    pub const ALL: [VoxelType; 8] = [
        VoxelType::U8,
        VoxelType::I8,
        VoxelType::U16,
        VoxelType::I16,
        VoxelType::U32,
        VoxelType::I32,
        VoxelType::F32,
        VoxelType::F64,
    ];

    /// Bytes per sample.
    pub fn size_bytes(self) -> usize {
        match self {
            VoxelType::U8 | VoxelType::I8 => 1,
            VoxelType::U16 | VoxelType::I16 => 2,
            VoxelType::U32 | VoxelType::I32 | VoxelType::F32 => 4,
            VoxelType::F64 => 8,
        }
    }

    /// The lowercase name (`u8`, `f32`, ...), which is also the Zarr v3 data type name
    /// after mapping (`uint8`, `float32`, ...) — see [`VoxelType::zarr_name`].
    pub fn name(self) -> &'static str {
        match self {
            VoxelType::U8 => "u8",
            VoxelType::I8 => "i8",
            VoxelType::U16 => "u16",
            VoxelType::I16 => "i16",
            VoxelType::U32 => "u32",
            VoxelType::I32 => "i32",
            VoxelType::F32 => "f32",
            VoxelType::F64 => "f64",
        }
    }

    /// The Zarr v3 core data type name.
    pub fn zarr_name(self) -> &'static str {
        match self {
            VoxelType::U8 => "uint8",
            VoxelType::I8 => "int8",
            VoxelType::U16 => "uint16",
            VoxelType::I16 => "int16",
            VoxelType::U32 => "uint32",
            VoxelType::I32 => "int32",
            VoxelType::F32 => "float32",
            VoxelType::F64 => "float64",
        }
    }

    pub fn is_float(self) -> bool {
        matches!(self, VoxelType::F32 | VoxelType::F64)
    }

    /// The full representable range, as f64 (for floats: the finite range).
    pub fn range(self) -> (f64, f64) {
        crate::with_voxel_type!(self, T => (T::MIN_F64, T::MAX_F64))
    }
}

impl fmt::Display for VoxelType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for VoxelType {
    type Err = CoreError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = match s.trim().to_ascii_lowercase().as_str() {
            "u8" | "uint8" | "uchar" | "unsigned char" => VoxelType::U8,
            "i8" | "int8" | "char" | "signed char" => VoxelType::I8,
            "u16" | "uint16" | "ushort" | "unsigned short" => VoxelType::U16,
            "i16" | "int16" | "short" => VoxelType::I16,
            "u32" | "uint32" | "uint" | "unsigned int" => VoxelType::U32,
            "i32" | "int32" | "int" => VoxelType::I32,
            "f32" | "float32" | "float" => VoxelType::F32,
            "f64" | "float64" | "double" => VoxelType::F64,
            _ => return Err(CoreError::BadVoxelType(s.to_string())),
        };
        Ok(t)
    }
}

/// Byte order of samples in a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    #[default]
    Little,
    Big,
}

impl Endian {
    pub fn native() -> Endian {
        if cfg!(target_endian = "little") {
            Endian::Little
        } else {
            Endian::Big
        }
    }
}

impl FromStr for Endian {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "little" | "le" => Ok(Endian::Little),
            "big" | "be" => Ok(Endian::Big),
            _ => Err(format!("unknown byte order {s:?} (expected little or big)")),
        }
    }
}

/// A Rust scalar type that can be a voxel. Implemented for the eight [`VoxelType`]s.
pub trait Voxel:
    bytemuck::Pod + Copy + Send + Sync + PartialOrd + Default + fmt::Debug + 'static
{
    const TYPE: VoxelType;
    const MIN_F64: f64;
    const MAX_F64: f64;
    /// Widening conversion to f64 (exact for every type but u64-sized integers, which we don't have).
    fn to_f64(self) -> f64;
    /// Conversion from f64: rounds to nearest and saturates for integer types; NaN becomes 0.
    fn from_f64(v: f64) -> Self;
    /// True for NaN or ±Inf (always false for integers).
    fn is_non_finite(self) -> bool;
    /// Reverses the byte order of a slice of samples in place.
    fn swap_bytes_slice(s: &mut [Self]);
}

macro_rules! impl_int_voxel {
    ($t:ty, $vt:expr) => {
        impl Voxel for $t {
            const TYPE: VoxelType = $vt;
            const MIN_F64: f64 = <$t>::MIN as f64;
            const MAX_F64: f64 = <$t>::MAX as f64;
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn from_f64(v: f64) -> Self {
                // `as` saturates and maps NaN to 0.
                v.round() as $t
            }
            #[inline(always)]
            fn is_non_finite(self) -> bool {
                false
            }
            fn swap_bytes_slice(s: &mut [Self]) {
                for v in s {
                    *v = v.swap_bytes();
                }
            }
        }
    };
}
impl_int_voxel!(u8, VoxelType::U8);
impl_int_voxel!(i8, VoxelType::I8);
impl_int_voxel!(u16, VoxelType::U16);
impl_int_voxel!(i16, VoxelType::I16);
impl_int_voxel!(u32, VoxelType::U32);
impl_int_voxel!(i32, VoxelType::I32);

macro_rules! impl_float_voxel {
    ($t:ty, $bits:ty, $vt:expr) => {
        impl Voxel for $t {
            const TYPE: VoxelType = $vt;
            const MIN_F64: f64 = <$t>::MIN as f64;
            const MAX_F64: f64 = <$t>::MAX as f64;
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn is_non_finite(self) -> bool {
                !self.is_finite()
            }
            fn swap_bytes_slice(s: &mut [Self]) {
                for v in s {
                    *v = <$t>::from_bits(v.to_bits().swap_bytes());
                }
            }
        }
    };
}
impl_float_voxel!(f32, u32, VoxelType::F32);
impl_float_voxel!(f64, u64, VoxelType::F64);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_size() {
        for t in VoxelType::ALL {
            assert_eq!(t.name().parse::<VoxelType>().unwrap(), t);
            assert_eq!(t.zarr_name().parse::<VoxelType>().unwrap(), t);
            assert_eq!(
                crate::with_voxel_type!(t, T => std::mem::size_of::<T>()),
                t.size_bytes()
            );
        }
        assert!("u64".parse::<VoxelType>().is_err());
    }

    #[test]
    fn from_f64_saturates_and_rounds() {
        assert_eq!(u8::from_f64(300.0), 255);
        assert_eq!(u8::from_f64(-5.0), 0);
        assert_eq!(u8::from_f64(2.5), 3);
        assert_eq!(i16::from_f64(f64::NAN), 0);
        assert!(f32::from_f64(f64::NAN).is_nan());
    }

    #[test]
    fn swap_bytes() {
        let mut v = [1.5f32, -2.0];
        let orig = v;
        f32::swap_bytes_slice(&mut v);
        assert_ne!(v[0].to_bits(), orig[0].to_bits());
        f32::swap_bytes_slice(&mut v);
        assert_eq!(v, orig);
        let mut w = [0x0102u16];
        u16::swap_bytes_slice(&mut w);
        assert_eq!(w[0], 0x0201);
    }
}
