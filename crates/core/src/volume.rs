use crate::{CoreError, Dims, Region, Voxel, VoxelType};

/// A dense in-memory volume of one scalar type, z,y,x-ordered (x fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct Volume<T: Voxel> {
    dims: Dims,
    data: Vec<T>,
}

impl<T: Voxel> Volume<T> {
    /// Wraps a buffer; its length must equal `dims.voxels()`.
    pub fn from_vec(dims: Dims, data: Vec<T>) -> Result<Self, CoreError> {
        if data.len() as u64 != dims.voxels() {
            return Err(CoreError::BufferSize {
                dims: dims.to_string(),
                expected: dims.voxels(),
                got: data.len() as u64,
            });
        }
        Ok(Volume { dims, data })
    }

    /// A volume filled with `T::default()` (zero).
    pub fn zeros(dims: Dims) -> Self {
        Volume {
            dims,
            data: vec![T::default(); dims.voxels() as usize],
        }
    }

    /// Fills a volume from a function of (x, y, z).
    pub fn from_fn(dims: Dims, mut f: impl FnMut(u64, u64, u64) -> T) -> Self {
        let mut data = Vec::with_capacity(dims.voxels() as usize);
        for z in 0..dims.z {
            for y in 0..dims.y {
                for x in 0..dims.x {
                    data.push(f(x, y, z));
                }
            }
        }
        Volume { dims, data }
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }
    pub fn data(&self) -> &[T] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
    pub fn as_bytes(&self) -> &[u8] {
        bytemuck::cast_slice(&self.data)
    }
    pub fn as_bytes_mut(&mut self) -> &mut [u8] {
        bytemuck::cast_slice_mut(&mut self.data)
    }

    /// The voxel at (x, y, z); panics if outside (callers index with validated coordinates).
    #[inline(always)]
    pub fn get(&self, x: u64, y: u64, z: u64) -> T {
        self.data[self.dims.index(x, y, z)]
    }

    /// Copies a sub-box out. The region must lie inside the volume.
    pub fn crop(&self, region: &Region) -> Result<Volume<T>, CoreError> {
        region.check_within(self.dims)?;
        let rd = region.dims();
        let mut out = Vec::with_capacity(rd.voxels() as usize);
        let row = rd.x as usize;
        for z in region.min[2]..region.max[2] {
            for y in region.min[1]..region.max[1] {
                let start = self.dims.index(region.min[0], y, z);
                out.extend_from_slice(&self.data[start..start + row]);
            }
        }
        Ok(Volume {
            dims: rd,
            data: out,
        })
    }
}

/// A volume of any of the eight voxel types.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyVolume {
    U8(Volume<u8>),
    I8(Volume<i8>),
    U16(Volume<u16>),
    I16(Volume<i16>),
    U32(Volume<u32>),
    I32(Volume<i32>),
    F32(Volume<f32>),
    F64(Volume<f64>),
}

/// Applies `$body` to the typed volume inside an [`AnyVolume`].
#[macro_export]
macro_rules! with_any_volume {
    ($v:expr, $name:ident => $body:expr) => {
        match $v {
            $crate::AnyVolume::U8($name) => $body,
            $crate::AnyVolume::I8($name) => $body,
            $crate::AnyVolume::U16($name) => $body,
            $crate::AnyVolume::I16($name) => $body,
            $crate::AnyVolume::U32($name) => $body,
            $crate::AnyVolume::I32($name) => $body,
            $crate::AnyVolume::F32($name) => $body,
            $crate::AnyVolume::F64($name) => $body,
        }
    };
}

macro_rules! impl_into_any {
    ($t:ty, $var:ident) => {
        impl From<Volume<$t>> for AnyVolume {
            fn from(v: Volume<$t>) -> AnyVolume {
                AnyVolume::$var(v)
            }
        }
    };
}
impl_into_any!(u8, U8);
impl_into_any!(i8, I8);
impl_into_any!(u16, U16);
impl_into_any!(i16, I16);
impl_into_any!(u32, U32);
impl_into_any!(i32, I32);
impl_into_any!(f32, F32);
impl_into_any!(f64, F64);

impl AnyVolume {
    pub fn voxel_type(&self) -> VoxelType {
        match self {
            AnyVolume::U8(_) => VoxelType::U8,
            AnyVolume::I8(_) => VoxelType::I8,
            AnyVolume::U16(_) => VoxelType::U16,
            AnyVolume::I16(_) => VoxelType::I16,
            AnyVolume::U32(_) => VoxelType::U32,
            AnyVolume::I32(_) => VoxelType::I32,
            AnyVolume::F32(_) => VoxelType::F32,
            AnyVolume::F64(_) => VoxelType::F64,
        }
    }

    pub fn dims(&self) -> Dims {
        with_any_volume!(self, v => v.dims())
    }

    /// The samples as native-endian bytes.
    pub fn as_bytes(&self) -> &[u8] {
        with_any_volume!(self, v => v.as_bytes())
    }

    /// The samples as native-endian bytes, to write in place.
    pub fn as_bytes_mut(&mut self) -> &mut [u8] {
        with_any_volume!(self, v => v.as_bytes_mut())
    }

    /// A volume of type `ty` filled with zeros.
    pub fn zeros(ty: VoxelType, dims: Dims) -> AnyVolume {
        crate::with_voxel_type!(ty, T => AnyVolume::from(Volume::<T>::zeros(dims)))
    }

    /// Builds a volume from native-endian bytes of the given type.
    pub fn from_bytes(ty: VoxelType, dims: Dims, bytes: &[u8]) -> Result<AnyVolume, CoreError> {
        let expected = dims.voxels().saturating_mul(ty.size_bytes() as u64);
        if bytes.len() as u64 != expected {
            return Err(CoreError::BufferSize {
                dims: dims.to_string(),
                expected: dims.voxels(),
                got: bytes.len() as u64 / ty.size_bytes() as u64,
            });
        }
        Ok(crate::with_voxel_type!(ty, T => {
            let data: Vec<T> = bytemuck::pod_collect_to_vec(bytes);
            AnyVolume::from(Volume::<T>::from_vec(dims, data)?)
        }))
    }

    /// Typed access; `None` when the type differs.
    pub fn downcast_ref<T: Voxel>(&self) -> Option<&Volume<T>> {
        with_any_volume!(self, v => (v as &dyn std::any::Any).downcast_ref::<Volume<T>>())
    }

    pub fn crop(&self, region: &Region) -> Result<AnyVolume, CoreError> {
        Ok(with_any_volume!(self, v => AnyVolume::from(v.crop(region)?)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_equals_direct_indexing() {
        let d = Dims::new(7, 5, 3);
        let v = Volume::<u16>::from_fn(d, |x, y, z| (x + 10 * y + 100 * z) as u16);
        let r = Region::new([2, 1, 1], [6, 4, 3]);
        let c = v.crop(&r).unwrap();
        assert_eq!(c.dims(), Dims::new(4, 3, 2));
        for z in 0..2 {
            for y in 0..3 {
                for x in 0..4 {
                    assert_eq!(c.get(x, y, z), v.get(x + 2, y + 1, z + 1));
                }
            }
        }
        assert!(v.crop(&Region::new([0, 0, 0], [8, 1, 1])).is_err());
    }

    #[test]
    fn any_volume_bytes_round_trip() {
        let d = Dims::new(3, 2, 2);
        let v = Volume::<f32>::from_fn(d, |x, y, z| x as f32 * 0.5 - y as f32 + z as f32);
        let a = AnyVolume::from(v.clone());
        let b = AnyVolume::from_bytes(VoxelType::F32, d, a.as_bytes()).unwrap();
        assert_eq!(b.downcast_ref::<f32>().unwrap(), &v);
        assert!(b.downcast_ref::<u8>().is_none());
        assert!(AnyVolume::from_bytes(VoxelType::F32, d, &[0u8; 3]).is_err());
    }
}
