//! Resample a volume to new dims.
//!
//! **Convention: cell-centred.** Each voxel is a cell; output voxel `i` of an axis with `n_in`
//! input and `n_out` output voxels covers input cells `[i·n_in/n_out, (i+1)·n_in/n_out)`, and its
//! centre sits at input coordinate `u = (i + ½)·n_in/n_out − ½`, where input voxel centres are at
//! integer `u`. Trilinear interpolation samples there, clamping `u` to `[0, n_in − 1]` (edge
//! voxels extend half a cell outward). When every axis shrinks by a whole factor (`n_in` a
//! multiple of `n_out`, factor 1 allowed) the output is instead the **box filter**: the mean of
//! each `f_x × f_y × f_z` block, which is what a pyramid level is.
//!
//! Integer outputs are rounded to nearest and saturated. The result's size is checked against a
//! byte limit before anything is allocated.

use crate::{ProcessError, Result};
use rayon::prelude::*;
use voltile_core::{Dims, Volume, Voxel, VoxelType};

/// Default limit on the bytes of a resampled (or any other freshly allocated) result: 16 GiB.
pub const DEFAULT_LIMIT_BYTES: u64 = 16 << 30;

/// How a resample is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResampleMethod {
    /// Mean of each block (every axis shrinks by a whole factor).
    Box,
    /// Trilinear, cell-centred.
    Trilinear,
}

/// The method [`resample`] uses for `from` → `to`.
pub fn resample_method(from: Dims, to: Dims) -> ResampleMethod {
    let f = from.to_array();
    let t = to.to_array();
    if (0..3).all(|i| t[i] > 0 && t[i] <= f[i] && f[i].is_multiple_of(t[i])) {
        ResampleMethod::Box
    } else {
        ResampleMethod::Trilinear
    }
}

/// Checks that a result of `dims` voxels of `ty` is non-empty and fits in `limit_bytes`.
pub fn check_result_size(what: &str, dims: Dims, ty: VoxelType, limit_bytes: u64) -> Result<()> {
    if dims.is_empty() {
        return Err(ProcessError::BadParameter(format!(
            "{what}: target dims {dims} have a zero axis"
        )));
    }
    let needed = (dims.x as u128)
        .checked_mul(dims.y as u128)
        .and_then(|v| v.checked_mul(dims.z as u128))
        .and_then(|v| v.checked_mul(ty.size_bytes() as u128))
        .unwrap_or(u128::MAX);
    if needed > limit_bytes as u128 || needed > usize::MAX as u128 {
        return Err(ProcessError::TooLarge {
            what: what.to_string(),
            dims: dims.to_string(),
            needed_bytes: needed,
            limit_bytes,
        });
    }
    Ok(())
}

/// Resamples `vol` to `to` (see the module docs for the convention). Refuses, before allocating,
/// a result larger than `limit_bytes`.
pub fn resample<T: Voxel>(vol: &Volume<T>, to: Dims, limit_bytes: u64) -> Result<Volume<T>> {
    check_result_size("resample", to, T::TYPE, limit_bytes)?;
    if vol.dims().is_empty() {
        return Err(ProcessError::BadParameter(
            "resample: the source volume is empty".into(),
        ));
    }
    if to == vol.dims() {
        return Ok(vol.clone());
    }
    let data = match resample_method(vol.dims(), to) {
        ResampleMethod::Box => {
            if T::TYPE == VoxelType::F64 {
                box_filter::<T, f64>(vol, to)
            } else {
                box_filter::<T, f32>(vol, to)
            }
        }
        ResampleMethod::Trilinear => {
            if T::TYPE == VoxelType::F64 {
                trilinear::<T, f64>(vol, to)
            } else {
                trilinear::<T, f32>(vol, to)
            }
        }
    };
    Ok(Volume::from_vec(to, data)?)
}

/// The float type the kernels compute in (f32, or f64 for f64 volumes).
trait Acc:
    Copy
    + Send
    + Sync
    + Default
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::AddAssign
{
    fn of<T: Voxel>(v: T) -> Self;
    fn from_f64(v: f64) -> Self;
    fn to_voxel<T: Voxel>(self) -> T;
}
impl Acc for f32 {
    #[inline(always)]
    fn of<T: Voxel>(v: T) -> Self {
        v.to_f64() as f32
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_voxel<T: Voxel>(self) -> T {
        match T::TYPE {
            VoxelType::F32 | VoxelType::F64 => T::from_f64(self as f64),
            VoxelType::U8 | VoxelType::I8 | VoxelType::U16 | VoxelType::I16 => {
                // Round half away from zero without a libm call (`round` is not an SSE2
                // instruction): exact for |x| < 2²³, and the clamp keeps the cast in range.
                let x = self.clamp(-1.0e6, 1.0e6);
                let t = x as i32;
                let f = x - t as f32;
                let r = t + (f >= 0.5) as i32 - (f <= -0.5) as i32;
                T::from_f64(r as f64)
            }
            // Round half away from zero, saturate (the `as` casts saturate).
            _ => T::from_f64(self.round() as f64),
        }
    }
}
impl Acc for f64 {
    #[inline(always)]
    fn of<T: Voxel>(v: T) -> Self {
        v.to_f64()
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_voxel<T: Voxel>(self) -> T {
        T::from_f64(self)
    }
}

/// Per-output-index source indices and weight of the upper one, along one axis.
fn axis_table(n_in: u64, n_out: u64) -> Vec<(usize, usize, f64)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|i| {
            let u = ((i as f64 + 0.5) * scale - 0.5).clamp(0.0, (n_in - 1) as f64);
            let i0 = (u.floor() as u64).min(n_in - 1);
            let i1 = (i0 + 1).min(n_in - 1);
            (i0 as usize, i1 as usize, u - i0 as f64)
        })
        .collect()
}

fn trilinear<T: Voxel, F: Acc>(vol: &Volume<T>, to: Dims) -> Vec<T> {
    let d = vol.dims();
    let (nx, ny) = (d.x as usize, d.y as usize);
    let src = vol.data();
    let tx: Vec<(usize, usize, F, F)> = axis_table(d.x, to.x)
        .into_iter()
        .map(|(a, b, w)| (a, b, F::from_f64(1.0 - w), F::from_f64(w)))
        .collect();
    let ty = axis_table(d.y, to.y);
    let tz = axis_table(d.z, to.z);
    let out_slice = (to.x * to.y) as usize;
    let mut out = vec![T::default(); to.voxels() as usize];
    out.par_chunks_mut(out_slice).enumerate().for_each_init(
        || vec![F::default(); nx],
        |tmp, (k, dst)| {
            let (z0, z1, wz) = tz[k];
            for (j, dst_row) in dst.chunks_exact_mut(to.x as usize).enumerate() {
                let (y0, y1, wy) = ty[j];
                let w = [
                    (1.0 - wz) * (1.0 - wy),
                    (1.0 - wz) * wy,
                    wz * (1.0 - wy),
                    wz * wy,
                ]
                .map(F::from_f64);
                let r = |z: usize, y: usize| &src[(z * ny + y) * nx..(z * ny + y + 1) * nx];
                let (r00, r01, r10, r11) = (r(z0, y0), r(z0, y1), r(z1, y0), r(z1, y1));
                // Blend the four source rows in y and z (vectorises), then interpolate along x.
                for ((((t, &a), &b), &c), &e) in tmp.iter_mut().zip(r00).zip(r01).zip(r10).zip(r11)
                {
                    *t = F::of(a) * w[0] + F::of(b) * w[1] + F::of(c) * w[2] + F::of(e) * w[3];
                }
                for (o, &(i0, i1, w0, w1)) in dst_row.iter_mut().zip(&tx) {
                    *o = (tmp[i0] * w0 + tmp[i1] * w1).to_voxel();
                }
            }
        },
    );
    out
}

fn box_filter<T: Voxel, F: Acc>(vol: &Volume<T>, to: Dims) -> Vec<T> {
    let d = vol.dims();
    let (nx, ny) = (d.x as usize, d.y as usize);
    let (fx, fy, fz) = (
        (d.x / to.x) as usize,
        (d.y / to.y) as usize,
        (d.z / to.z) as usize,
    );
    let inv = F::from_f64(1.0 / (fx * fy * fz) as f64);
    let src = vol.data();
    let out_slice = (to.x * to.y) as usize;
    let mut out = vec![T::default(); to.voxels() as usize];
    out.par_chunks_mut(out_slice).enumerate().for_each_init(
        || vec![F::default(); nx],
        |sum, (k, dst)| {
            for (j, dst_row) in dst.chunks_exact_mut(to.x as usize).enumerate() {
                sum.iter_mut().for_each(|s| *s = F::default());
                for z in k * fz..(k + 1) * fz {
                    for y in j * fy..(j + 1) * fy {
                        let row = &src[(z * ny + y) * nx..(z * ny + y + 1) * nx];
                        for (s, &v) in sum.iter_mut().zip(row) {
                            *s += F::of(v);
                        }
                    }
                }
                for (o, block) in dst_row.iter_mut().zip(sum.chunks_exact(fx)) {
                    let mut acc = F::default();
                    for &b in block {
                        acc += b;
                    }
                    *o = (acc * inv).to_voxel();
                }
            }
        },
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_table_is_cell_centred() {
        // 4 → 2: centres at 0.5 and 2.5.
        let t = axis_table(4, 2);
        assert_eq!(t[0], (0, 1, 0.5));
        assert_eq!(t[1], (2, 3, 0.5));
        // 2 → 4: centres at -0.25 (clamped), 0.25, 0.75, 1.25 (clamped to 1).
        let t = axis_table(2, 4);
        assert_eq!(t[0], (0, 1, 0.0));
        assert_eq!(t[1], (0, 1, 0.25));
        assert_eq!(t[3], (1, 1, 0.0));
    }
}
