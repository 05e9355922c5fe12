//! Gradients by central differences, one-sided at the borders, in physical units (the voxel
//! spacing divides each difference), computed on the fly.
//!
//! A [`GradientField`] never stores a 3-component gradient volume: it produces the gradient of
//! one row (into caller scratch) or of one voxel on demand, so the fused 2D histogram, the
//! isosurface normals and [`gradient_magnitude`] all share the same arithmetic. A field can view a
//! whole volume or a z-window (slab) of a taller one, so the same code serves slab-by-slab work.
//!
//! For voxel `x` on an axis of `n` voxels and spacing `s`: `(v[x+1] − v[x−1]) / 2s` inside,
//! `(v[1] − v[0]) / s` and `(v[n−1] − v[n−2]) / s` at the ends, and `0` when `n = 1`.

use crate::simd::Avx2;
use crate::{ProcessError, Result};
use rayon::prelude::*;
use voltile_core::{Dims, Spacing, Volume, Voxel, VoxelType};

/// The sample as an `i32`, for the 8- and 16-bit types (exact), read straight from its bits.
#[inline(always)]
fn small_int<T: Voxel>(v: T) -> i32 {
    match T::TYPE {
        VoxelType::U8 => bytemuck::try_cast::<T, u8>(v).map_or(0, i32::from),
        VoxelType::I8 => bytemuck::try_cast::<T, i8>(v).map_or(0, i32::from),
        VoxelType::U16 => bytemuck::try_cast::<T, u16>(v).map_or(0, i32::from),
        _ => bytemuck::try_cast::<T, i16>(v).map_or(0, i32::from),
    }
}

/// Difference of two samples as f32: exact integer subtraction for 8/16-bit data, f32 for f32,
/// f64 for the types f32 cannot hold exactly. (Every path is exact before the final rounding,
/// and the integer one vectorises with a single conversion.)
#[inline(always)]
pub(crate) fn diff<T: Voxel>(a: T, b: T) -> f32 {
    match T::TYPE {
        VoxelType::U8 | VoxelType::I8 | VoxelType::U16 | VoxelType::I16 => {
            (small_int(a) - small_int(b)) as f32
        }
        VoxelType::F32 => {
            bytemuck::try_cast::<T, f32>(a).unwrap_or(0.0)
                - bytemuck::try_cast::<T, f32>(b).unwrap_or(0.0)
        }
        _ => (a.to_f64() - b.to_f64()) as f32,
    }
}

/// Neighbour indices and factor along one axis at index `i` of `n`.
#[inline(always)]
fn neighbours(i: u64, n: u64, spacing: f64) -> (u64, u64, f32) {
    if n < 2 {
        return (i, i, 0.0);
    }
    let lo = i.saturating_sub(1);
    let hi = (i + 1).min(n - 1);
    (lo, hi, (1.0 / ((hi - lo) as f64 * spacing)) as f32)
}

/// Scratch for one row of gradient components.
#[derive(Debug, Clone, Default)]
pub struct GradRow {
    pub gx: Vec<f32>,
    pub gy: Vec<f32>,
    pub gz: Vec<f32>,
}

impl GradRow {
    pub fn new(nx: usize) -> Self {
        GradRow {
            gx: vec![0.0; nx],
            gy: vec![0.0; nx],
            gz: vec![0.0; nx],
        }
    }
}

/// The two samples and gradients at the ends of one grid edge ([`GradientField::edge`]).
pub(crate) struct Edge<T> {
    pub a: T,
    pub b: T,
    pub grad_a: [f32; 3],
    pub grad_b: [f32; 3],
}

/// A view of samples (a whole volume, or slices `z0..z0 + n` of a volume `total_z` tall) that
/// yields gradients on demand.
#[derive(Debug, Clone, Copy)]
pub struct GradientField<'a, T: Voxel> {
    data: &'a [T],
    nx: usize,
    ny: usize,
    /// Global z of the first slice in `data`.
    z0: u64,
    /// Slices present in `data`.
    nz_local: u64,
    /// Slices in the whole volume (sets the borders).
    total_z: u64,
    spacing: Spacing,
    /// `1 / 2s` (central) and `1 / s` (one-sided) per axis.
    central: [f32; 3],
    one_sided: [f32; 3],
}

impl<'a, T: Voxel> GradientField<'a, T> {
    /// A field over a whole volume.
    pub fn new(vol: &'a Volume<T>, spacing: Spacing) -> Result<Self> {
        let d = vol.dims();
        Self::window(vol.data(), d, 0, d.z, spacing)
    }

    /// A field over slices `z0 .. z0 + n` of a volume `total_z` slices tall; `data` holds those
    /// `n` slices of `dims.x × dims.y` (the `dims.z` given is ignored except through `data.len()`).
    /// Gradients may be asked only where the neighbours in z are inside the window.
    pub fn window(
        data: &'a [T],
        dims: Dims,
        z0: u64,
        total_z: u64,
        spacing: Spacing,
    ) -> Result<Self> {
        if !spacing.is_valid() {
            return Err(ProcessError::BadParameter(format!(
                "spacing {spacing} must be positive and finite"
            )));
        }
        let slice = dims.slice_voxels() as usize;
        if slice == 0 || !data.len().is_multiple_of(slice) {
            return Err(ProcessError::BadSlab(format!(
                "{} samples are not whole {}×{} slices",
                data.len(),
                dims.x,
                dims.y
            )));
        }
        let nz_local = (data.len() / slice) as u64;
        if z0 + nz_local > total_z {
            return Err(ProcessError::BadSlab(format!(
                "slices {z0}..{} run past the volume's {total_z} slices",
                z0 + nz_local
            )));
        }
        let sp = spacing.to_array();
        Ok(GradientField {
            central: sp.map(|s| (0.5 / s) as f32),
            one_sided: sp.map(|s| (1.0 / s) as f32),
            data,
            nx: dims.x as usize,
            ny: dims.y as usize,
            z0,
            nz_local,
            total_z,
            spacing,
        })
    }

    pub fn nx(&self) -> usize {
        self.nx
    }
    pub fn ny(&self) -> usize {
        self.ny
    }
    /// Global z range of the slices held.
    pub fn z_range(&self) -> std::ops::Range<u64> {
        self.z0..self.z0 + self.nz_local
    }
    pub fn total_z(&self) -> u64 {
        self.total_z
    }

    /// One row of samples (global z).
    #[inline(always)]
    pub fn row(&self, y: usize, z: u64) -> &'a [T] {
        let start = ((z - self.z0) as usize * self.ny + y) * self.nx;
        &self.data[start..start + self.nx]
    }

    /// One whole slice of samples (global z).
    #[inline(always)]
    pub fn slice(&self, z: u64) -> &'a [T] {
        let n = self.nx * self.ny;
        let start = (z - self.z0) as usize * n;
        &self.data[start..start + n]
    }

    /// The sample at (x, y, global z).
    #[inline(always)]
    pub fn value(&self, x: usize, y: usize, z: u64) -> T {
        self.data[((z - self.z0) as usize * self.ny + y) * self.nx + x]
    }

    /// The gradient of row `y` of slice `z` (global), into `out` (each vector `nx` long).
    pub fn grad_row(&self, y: usize, z: u64, out: &mut GradRow) {
        let nx = self.nx;
        let (gx, gy, gz) = (&mut out.gx[..nx], &mut out.gy[..nx], &mut out.gz[..nx]);
        let c = self.row(y, z);
        // x
        if nx >= 2 {
            let fi = (0.5 / self.spacing.x) as f32;
            let fb = (1.0 / self.spacing.x) as f32;
            for ((g, &a), &b) in gx[1..nx - 1].iter_mut().zip(&c[2..]).zip(&c[..nx - 2]) {
                *g = diff(a, b) * fi;
            }
            gx[0] = diff(c[1], c[0]) * fb;
            gx[nx - 1] = diff(c[nx - 1], c[nx - 2]) * fb;
        } else {
            gx[0] = 0.0;
        }
        // y
        let (ylo, yhi, fy) = neighbours(y as u64, self.ny as u64, self.spacing.y);
        let (a, b) = (self.row(yhi as usize, z), self.row(ylo as usize, z));
        for ((g, &p), &m) in gy.iter_mut().zip(a).zip(b) {
            *g = diff(p, m) * fy;
        }
        // z
        let (zlo, zhi, fz) = neighbours(z, self.total_z, self.spacing.z);
        let (a, b) = (self.row(y, zhi), self.row(y, zlo));
        for ((g, &p), &m) in gz.iter_mut().zip(a).zip(b) {
            *g = diff(p, m) * fz;
        }
    }

    /// |∇v| of row `y` of slice `z` (global) into `out` (`nx` long), in one fused loop.
    /// (Always inlined, so that callers built for AVX2 get it vectorised for AVX2.)
    #[inline(always)]
    pub fn magnitude_row(&self, y: usize, z: u64, out: &mut [f32]) {
        let nx = self.nx;
        let out = &mut out[..nx];
        let c = self.row(y, z);
        let (ylo, yhi, fy) = neighbours(y as u64, self.ny as u64, self.spacing.y);
        let (zlo, zhi, fz) = neighbours(z, self.total_z, self.spacing.z);
        let (yp, ym) = (self.row(yhi as usize, z), self.row(ylo as usize, z));
        let (zp, zm) = (self.row(y, zhi), self.row(y, zlo));
        if nx >= 3 {
            let fx = (0.5 / self.spacing.x) as f32;
            let inner = out[1..nx - 1]
                .iter_mut()
                .zip(c[2..].iter().zip(&c[..nx - 2]))
                .zip(yp[1..].iter().zip(&ym[1..]))
                .zip(zp[1..].iter().zip(&zm[1..]));
            for (((o, (&xp, &xm)), (&a, &b)), (&p, &q)) in inner {
                let gx = diff(xp, xm) * fx;
                let gy = diff(a, b) * fy;
                let gz = diff(p, q) * fz;
                *o = (gx * gx + gy * gy + gz * gz).sqrt();
            }
        }
        for x in [0, nx - 1] {
            let g = self.grad_at(x, y, z);
            out[x] = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        }
    }

    /// The gradients at both ends of the grid edge from (x, y, z) along `axis` (0, 1, 2), as
    /// [`GradientField::grad_at`] gives them, with a direct-offset path away from the borders.
    #[inline]
    pub fn edge_gradients(&self, x: usize, y: usize, z: u64, axis: usize) -> ([f32; 3], [f32; 3]) {
        let e = self.edge(x, y, z, axis);
        (e.grad_a, e.grad_b)
    }

    /// The samples and gradients at both ends of the grid edge from (x, y, z) along `axis`
    /// (the isosurface's vertices need all four; the index is computed once).
    #[inline(always)]
    pub(crate) fn edge(&self, x: usize, y: usize, z: u64, axis: usize) -> Edge<T> {
        let (nx, ny) = (self.nx, self.ny);
        let slice = nx * ny;
        let i = ((z - self.z0) as usize * ny + y) * nx + x;
        let j = i + [1, nx, slice][axis];
        let d = self.data;
        let step = [
            (axis == 0) as usize,
            (axis == 1) as usize,
            (axis == 2) as usize,
        ];
        let interior = x >= 1
            && x + 1 + step[0] < nx
            && y >= 1
            && y + 1 + step[1] < ny
            && z >= 1
            && z + 1 + (step[2] as u64) < self.total_z;
        if !interior {
            let (x2, y2, z2) = match axis {
                0 => (x + 1, y, z),
                1 => (x, y + 1, z),
                _ => (x, y, z + 1),
            };
            return Edge {
                a: d[i],
                b: d[j],
                grad_a: self.grad_at(x, y, z),
                grad_b: self.grad_at(x2, y2, z2),
            };
        }
        let c = self.central;
        let g = |i: usize| {
            [
                diff(d[i + 1], d[i - 1]) * c[0],
                diff(d[i + nx], d[i - nx]) * c[1],
                diff(d[i + slice], d[i - slice]) * c[2],
            ]
        };
        Edge {
            a: d[i],
            b: d[j],
            grad_a: g(i),
            grad_b: g(j),
        }
    }

    /// The gradient at one voxel (global z).
    #[inline]
    pub fn grad_at(&self, x: usize, y: usize, z: u64) -> [f32; 3] {
        let nb = |i: u64, n: u64, k: usize| -> (u64, u64, f32) {
            if n < 2 {
                (i, i, 0.0)
            } else if i == 0 {
                (0, 1, self.one_sided[k])
            } else if i + 1 >= n {
                (n - 2, n - 1, self.one_sided[k])
            } else {
                (i - 1, i + 1, self.central[k])
            }
        };
        let (xlo, xhi, fx) = nb(x as u64, self.nx as u64, 0);
        let (ylo, yhi, fy) = nb(y as u64, self.ny as u64, 1);
        let (zlo, zhi, fz) = nb(z, self.total_z, 2);
        let at = |x: u64, y: u64, z: u64| {
            self.data[((z - self.z0) as usize * self.ny + y as usize) * self.nx + x as usize]
        };
        let (x64, y64) = (x as u64, y as u64);
        [
            diff(at(xhi, y64, z), at(xlo, y64, z)) * fx,
            diff(at(x64, yhi, z), at(x64, ylo, z)) * fy,
            diff(at(x64, y64, zhi), at(x64, y64, zlo)) * fz,
        ]
    }
}

/// |∇v| of one row, from a gradient row computed with [`GradientField::grad_row`].
#[inline(always)]
pub fn magnitude_row(g: &GradRow, out: &mut [f32]) {
    for (((o, &a), &b), &c) in out.iter_mut().zip(&g.gx).zip(&g.gy).zip(&g.gz) {
        *o = (a * a + b * b + c * c).sqrt();
    }
}

/// The gradient magnitude volume (f32, physical units), z-slices in parallel. Refuses a result
/// larger than `limit_bytes` before allocating.
pub fn gradient_magnitude<T: Voxel>(
    vol: &Volume<T>,
    spacing: Spacing,
    limit_bytes: u64,
) -> Result<Volume<f32>> {
    let d = vol.dims();
    crate::resample::check_result_size("gradient magnitude", d, VoxelType::F32, limit_bytes)?;
    let field = GradientField::new(vol, spacing)?;
    let nx = d.x as usize;
    // Huge pages: the page faults of the fresh 4-byte-per-voxel result cost more than the kernel.
    let mut out = crate::alloc::zeroed_vec::<f32>(d.voxels() as usize);
    let avx2 = crate::simd::avx2();
    out.par_chunks_mut(nx * d.y as usize)
        .enumerate()
        .for_each(|(z, slice)| match avx2 {
            Some(token) => magnitude_slice_avx2(token, &field, z as u64, slice),
            None => magnitude_slice(&field, z as u64, slice),
        });
    Ok(Volume::from_vec(d, out)?)
}

/// |∇v| of slice `z` into `out` (one slice), row by row.
#[inline(always)]
fn magnitude_slice<T: Voxel>(field: &GradientField<'_, T>, z: u64, out: &mut [f32]) {
    for (y, row) in out.chunks_exact_mut(field.nx()).enumerate() {
        field.magnitude_row(y, z, row);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn magnitude_slice_avx2_build<T: Voxel>(field: &GradientField<'_, T>, z: u64, out: &mut [f32]) {
    magnitude_slice(field, z, out);
}

/// [`magnitude_slice`] compiled for AVX2 (see [`crate::simd`]; the token proves the CPU runs
/// it).
fn magnitude_slice_avx2<T: Voxel>(
    token: Avx2,
    field: &GradientField<'_, T>,
    z: u64,
    out: &mut [f32],
) {
    let _ = token;
    #[cfg(target_arch = "x86_64")]
    // SAFETY: an `Avx2` token exists only when the cached run-time detection found AVX2
    // (`voltile_core::cpu::avx2`), so the CPU executes the AVX2 instructions of this build of
    // the same safe code. Unsafe only because a `#[target_feature]` function is called
    // from code without the feature; used because it was measured faster (256³ u8 gradient
    // magnitude, native build: 16 -> 11 ms CPU).
    #[allow(unsafe_code)]
    unsafe {
        magnitude_slice_avx2_build(field, z, out)
    }
    #[cfg(not(target_arch = "x86_64"))]
    magnitude_slice(field, z, out)
}

/// Largest finite value of a slice, starting from `m` (eight independent lanes, so it vectorises).
#[inline(always)]
pub(crate) fn finite_max(s: &[f32], m: f32) -> f32 {
    let mut lanes = [m; 8];
    let mut chunks = s.chunks_exact(8);
    for c in &mut chunks {
        for k in 0..8 {
            let v = if c[k] < f32::INFINITY {
                c[k]
            } else {
                f32::NEG_INFINITY
            };
            lanes[k] = if v > lanes[k] { v } else { lanes[k] };
        }
    }
    for &v in chunks.remainder() {
        if v < f32::INFINITY && v > lanes[0] {
            lanes[0] = v;
        }
    }
    lanes.iter().fold(m, |a, &b| if b > a { b } else { a })
}

/// The largest gradient magnitude (one parallel pass, nothing stored). Non-finite gradients
/// (next to NaN / Inf samples) are ignored.
pub fn max_gradient_magnitude<T: Voxel>(vol: &Volume<T>, spacing: Spacing) -> Result<f64> {
    let field = GradientField::new(vol, spacing)?;
    Ok(max_gradient_magnitude_in(&field, 0..vol.dims().z))
}

/// The largest finite gradient magnitude of slices `zs` (global z) of a field, whose window
/// must hold their z neighbours (for slab-by-slab work); 0 when there is none.
pub fn max_gradient_magnitude_in<T: Voxel>(
    field: &GradientField<'_, T>,
    zs: std::ops::Range<u64>,
) -> f64 {
    let nx = field.nx();
    let avx2 = crate::simd::avx2();
    let m = zs
        .into_par_iter()
        .map_init(
            || vec![0f32; nx],
            |mag, z| match avx2 {
                Some(token) => slice_max_avx2(token, field, z, mag),
                None => slice_max(field, z, mag),
            },
        )
        .reduce(|| 0f32, f32::max);
    m as f64
}

/// The largest finite |∇v| of slice `z` (0 when none), with `mag` as row scratch.
#[inline(always)]
fn slice_max<T: Voxel>(field: &GradientField<'_, T>, z: u64, mag: &mut [f32]) -> f32 {
    let mut m = 0f32;
    for y in 0..field.ny() {
        field.magnitude_row(y, z, mag);
        m = finite_max(mag, m);
    }
    m
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn slice_max_avx2_build<T: Voxel>(field: &GradientField<'_, T>, z: u64, mag: &mut [f32]) -> f32 {
    slice_max(field, z, mag)
}

/// [`slice_max`] compiled for AVX2 (the token proves the CPU runs it).
fn slice_max_avx2<T: Voxel>(
    token: Avx2,
    field: &GradientField<'_, T>,
    z: u64,
    mag: &mut [f32],
) -> f32 {
    let _ = token;
    #[cfg(target_arch = "x86_64")]
    // SAFETY: an `Avx2` token exists only when the cached run-time detection found AVX2, so the
    // CPU executes this AVX2 build of the same safe code (see `magnitude_slice_avx2`).
    #[allow(unsafe_code)]
    unsafe {
        slice_max_avx2_build(field, z, mag)
    }
    #[cfg(not(target_arch = "x86_64"))]
    slice_max(field, z, mag)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn avx2_and_plain_builds_give_the_same_magnitudes() {
        let Some(token) = crate::simd::avx2() else {
            return;
        };
        let d = Dims::new(45, 23, 9);
        let v = Volume::<f32>::from_fn(d, |x, y, z| {
            ((x * x * 7 + y * 13 + z * z * z) % 101) as f32 * 0.37
        });
        let u = Volume::<u16>::from_fn(d, |x, y, z| ((x * 31 + y * y * 5 + z * 977) % 6007) as u16);
        let sp = Spacing {
            x: 0.3,
            y: 1.0,
            z: 2.5,
        };
        let n = d.slice_voxels() as usize;
        let (fv, fu) = (
            GradientField::new(&v, sp).unwrap(),
            GradientField::new(&u, sp).unwrap(),
        );
        for z in 0..d.z {
            let (mut a, mut b) = (vec![0f32; n], vec![0f32; n]);
            magnitude_slice(&fv, z, &mut a);
            magnitude_slice_avx2(token, &fv, z, &mut b);
            assert_eq!(a, b);
            magnitude_slice(&fu, z, &mut a);
            magnitude_slice_avx2(token, &fu, z, &mut b);
            assert_eq!(a, b);
            let mut row = vec![0f32; d.x as usize];
            let m = slice_max(&fu, z, &mut row);
            assert_eq!(m, slice_max_avx2(token, &fu, z, &mut row));
            assert_eq!(m, a.iter().copied().fold(0f32, f32::max));
        }
    }
}
