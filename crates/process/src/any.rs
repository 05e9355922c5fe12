//! The kernels over [`AnyVolume`]: one match on the voxel type, then the typed kernel.

use crate::iso::{IsoOptions, Isopoints, Isosurface};
use crate::{Hist2dOptions, Histogram2d, Result, VolumeStats};
use voltile_core::{AnyVolume, Dims, Histogram, Region, Spacing, Stats, Volume, with_any_volume};

pub fn crop(vol: &AnyVolume, region: &Region) -> Result<AnyVolume> {
    Ok(with_any_volume!(vol, v => AnyVolume::from(crate::crop(v, region)?)))
}

pub fn resample(vol: &AnyVolume, to: Dims, limit_bytes: u64) -> Result<AnyVolume> {
    Ok(with_any_volume!(vol, v => AnyVolume::from(crate::resample(v, to, limit_bytes)?)))
}

pub fn gradient_magnitude(
    vol: &AnyVolume,
    spacing: Spacing,
    limit_bytes: u64,
) -> Result<Volume<f32>> {
    with_any_volume!(vol, v => crate::gradient_magnitude(v, spacing, limit_bytes))
}

pub fn histogram_1d(vol: &AnyVolume, bins: usize, range: Option<(f64, f64)>) -> Result<Histogram> {
    with_any_volume!(vol, v => crate::histogram_1d(v.data(), bins, range))
}

pub fn histogram_2d(vol: &AnyVolume, opts: &Hist2dOptions) -> Result<Histogram2d> {
    with_any_volume!(vol, v => crate::histogram_2d(v, opts))
}

pub fn summary(vol: &AnyVolume) -> Stats {
    with_any_volume!(vol, v => crate::summary(v.data()))
}

pub fn statistics(vol: &AnyVolume) -> VolumeStats {
    with_any_volume!(vol, v => crate::statistics(v.data()))
}

pub fn isosurface(vol: &AnyVolume, opts: &IsoOptions) -> Result<Isosurface> {
    with_any_volume!(vol, v => crate::isosurface(v, opts))
}

pub fn isopoints(vol: &AnyVolume, opts: &IsoOptions) -> Result<Isopoints> {
    with_any_volume!(vol, v => crate::isopoints(v, opts))
}
