//! Volumes as the renderer sees them: a typed dense grid, its physical placement, and a macro-cell
//! grid of min/max values used for empty-space skipping. Also the [`BrickSource`] trait through
//! which a context level and a lens region are loaded, and an in-memory source for tests.
//!
//! Voxels are cells: voxel (i, j, k) covers the physical box `origin + [i, i+1) × spacing` (and so
//! on per axis) and its sample sits at the cell centre. A volume's physical box is therefore
//! `origin .. origin + dims × spacing`, and a coarser pyramid level (2×2×2 averaging) with doubled
//! spacing covers the same box — which is what lets a context and a lens line up without seams.

use crate::RenderError;
use rayon::prelude::*;
use voltile_core::{AnyVolume, Dims, Region, Spacing, Volume, VoxelType};

/// Edge length, in voxels, of one macro cell of the empty-space-skipping grid.
pub const MACRO_CELL: usize = 4;

/// Where a volume sits in physical (world) space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Physical position of the outer corner of voxel (0, 0, 0).
    pub origin: [f64; 3],
    pub spacing: Spacing,
}

impl Default for Placement {
    fn default() -> Self {
        Placement {
            origin: [0.0; 3],
            spacing: Spacing::default(),
        }
    }
}

/// A scalar type the ray caster samples directly, in its own type.
pub trait SampleValue: Copy + Send + Sync + 'static {
    const IS_FLOAT: bool;
    fn to_f32(self) -> f32;
}
/// `v as f32` for every byte: a load instead of an int → float conversion (two µops and a false
/// dependency on the destination register each; eight per trilinear sample).
static U8_TO_F32: [f32; 256] = {
    let mut t = [0.0f32; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = i as f32;
        i += 1;
    }
    t
};
impl SampleValue for u8 {
    const IS_FLOAT: bool = false;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        U8_TO_F32[self as usize]
    }
}
impl SampleValue for u16 {
    const IS_FLOAT: bool = false;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
}
impl SampleValue for i16 {
    const IS_FLOAT: bool = false;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
}
impl SampleValue for f32 {
    const IS_FLOAT: bool = true;
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
}

/// The samples of a render volume. u8, u16, i16 and f32 are kept as they are; i8 is widened to
/// i16 and u32 / i32 / f64 are narrowed to f32 when the volume is built (those types are rare in
/// practice; the four common ones are never converted).
#[derive(Debug, Clone)]
pub enum VolumeData {
    U8(Vec<u8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    F32(Vec<f32>),
}

/// `v` clamped to `[0, hi]`; NaN becomes 0. Compiles to maxss/minss (no NaN fix-ups, no
/// assertion as in `f32::clamp`).
#[inline(always)]
pub(crate) fn fclamp(v: f32, hi: f32) -> f32 {
    let v = if v > 0.0 { v } else { 0.0 };
    if v < hi { v } else { hi }
}

/// 1.5 · 2²³: adding it to |x| < 2²² rounds x to an integer held in the low mantissa bits.
pub(crate) const ROUND_MAGIC: f32 = 12_582_912.0;

/// `round_half_even(x)` for `0 ≤ x < 2²²` (NaN and larger values give some index, which the
/// callers bound); no saturating conversion.
#[inline(always)]
pub(crate) fn round_index(x: f32) -> usize {
    ((x + ROUND_MAGIC)
        .to_bits()
        .wrapping_sub(ROUND_MAGIC.to_bits())
        & 0x007f_ffff) as usize
}

/// Trilinear base index (≤ `max`) and fraction in `[0, 1]` for a coordinate `0 ≤ x ≤ max + 1`.
#[inline(always)]
fn base_and_fraction(x: f32, max: usize) -> (usize, f32) {
    let i = round_index(x - 0.5).min(max);
    (i, x - i as f32)
}

/// The trilinear cell of a sample: base voxel indices and fractions.
#[derive(Clone, Copy)]
pub(crate) struct CellPos {
    pub base: [usize; 3],
    pub f: [f32; 3],
}

/// A typed view used by the hot loops.
pub(crate) struct Grid<'a, T> {
    pub data: &'a [T],
    pub n: [usize; 3],
    /// Largest valid base index per axis for trilinear interpolation (n − 2, or 0 when n = 1).
    pub base_max: [usize; 3],
    /// Strides (1, nx, nx·ny), each zeroed on an axis of size 1 so that the +1 neighbour stays
    /// inside the grid.
    pub step: [usize; 3],
    pub stride: [usize; 3],
    /// Upper clamp of continuous coordinates (n − 1).
    pub cmax: [f32; 3],
}

impl<T: SampleValue> Grid<'_, T> {
    /// Trilinear sample at continuous voxel coordinates (voxel centres at integers), clamped to
    /// the grid.
    #[inline(always)]
    pub fn sample(&self, c: [f32; 3]) -> f32 {
        let x = fclamp(c[0], self.cmax[0]);
        let y = fclamp(c[1], self.cmax[1]);
        let z = fclamp(c[2], self.cmax[2]);
        self.sample_clamped(x, y, z)
    }

    /// Trilinear sample; coordinates must already lie in [0, n − 1].
    #[inline(always)]
    pub fn sample_clamped(&self, x: f32, y: f32, z: f32) -> f32 {
        // Base cell by the round-to-nearest magic constant instead of saturating float → int
        // conversions (each of those costs seven instructions): any base with a fraction in
        // [0, 1] interpolates the same field, so round(x − 0.5) serves as well as floor(x).
        let (xi, fx) = base_and_fraction(x, self.base_max[0]);
        let (yi, fy) = base_and_fraction(y, self.base_max[1]);
        let (zi, fz) = base_and_fraction(z, self.base_max[2]);
        let i = xi + yi * self.stride[1] + zi * self.stride[2];
        self.trilinear(i, fx, fy, fz)
    }

    /// Trilinear interpolation in the cell with base sample `i` at fractions `fx, fy, fz`.
    #[inline(always)]
    fn trilinear(&self, i: usize, fx: f32, fy: f32, fz: f32) -> f32 {
        let (sx, sy, sz) = (self.step[0], self.step[1], self.step[2]);
        let d = self.data;
        let c000 = d[i].to_f32();
        let c100 = d[i + sx].to_f32();
        let c010 = d[i + sy].to_f32();
        let c110 = d[i + sx + sy].to_f32();
        let c001 = d[i + sz].to_f32();
        let c101 = d[i + sx + sz].to_f32();
        let c011 = d[i + sy + sz].to_f32();
        let c111 = d[i + sx + sy + sz].to_f32();
        let c00 = c000 + (c100 - c000) * fx;
        let c10 = c010 + (c110 - c010) * fx;
        let c01 = c001 + (c101 - c001) * fx;
        let c11 = c011 + (c111 - c011) * fx;
        let c0 = c00 + (c10 - c00) * fy;
        let c1 = c01 + (c11 - c01) * fy;
        c0 + (c1 - c0) * fz
    }

    /// [`Self::sample_clamped`] that also hands back the sample's cell (base indices and
    /// fractions) for [`Self::gradient_in`].
    #[inline(always)]
    pub fn sample_cell(&self, x: f32, y: f32, z: f32) -> (f32, CellPos) {
        let (xi, fx) = base_and_fraction(x, self.base_max[0]);
        let (yi, fy) = base_and_fraction(y, self.base_max[1]);
        let (zi, fz) = base_and_fraction(z, self.base_max[2]);
        let i = xi + yi * self.stride[1] + zi * self.stride[2];
        (
            self.trilinear(i, fx, fy, fz),
            CellPos {
                base: [xi, yi, zi],
                f: [fx, fy, fz],
            },
        )
    }

    /// [`Self::gradient`] at clamped coordinates `c` whose cell [`Self::sample_cell`] already
    /// found (bit-identical, without computing the cell again).
    #[inline(always)]
    pub fn gradient_in(&self, cell: CellPos, c: [f32; 3]) -> [f32; 3] {
        match self.interior_gradient(cell.base, cell.f) {
            Some(g) => g,
            None => self.gradient(c),
        }
    }

    /// The tetrahedral gradient of [`Self::gradient`] for a cell whose four neighbour cells lie
    /// inside the volume (they share the fractions `f`); `None` next to the border.
    #[inline(always)]
    fn interior_gradient(&self, base: [usize; 3], f: [f32; 3]) -> Option<[f32; 3]> {
        let [xi, yi, zi] = base;
        let [fx, fy, fz] = f;
        let m = self.base_max;
        if xi >= 1 && yi >= 1 && zi >= 1 && xi < m[0] && yi < m[1] && zi < m[2] {
            let (sy, sz) = (self.stride[1], self.stride[2]);
            let i = xi + yi * sy + zi * sz;
            let a = self.trilinear(i + 1 + sy + sz, fx, fy, fz);
            let b = self.trilinear(i + 1 - sy - sz, fx, fy, fz);
            let e = self.trilinear(i - 1 + sy - sz, fx, fy, fz);
            let f = self.trilinear(i - 1 - sy + sz, fx, fy, fz);
            return Some([
                0.25 * (a + b - e - f),
                0.25 * (a - b + e - f),
                0.25 * (a - b - e + f),
            ]);
        }
        None
    }

    /// Central-difference gradient of the trilinear field, in data units per voxel.
    #[inline(always)]
    pub fn gradient(&self, c: [f32; 3]) -> [f32; 3] {
        // Tetrahedral differences: four samples at alternate corners of the cube c ± 1 give
        // the gradient with the footprint of central differences at two-thirds of the cost.
        // Away from the border the four samples share the fractions of `c` (their cells are
        // the neighbours of its cell), so only the cell index moves.
        let (xi, fx) = base_and_fraction(fclamp(c[0], self.cmax[0]), self.base_max[0]);
        let (yi, fy) = base_and_fraction(fclamp(c[1], self.cmax[1]), self.base_max[1]);
        let (zi, fz) = base_and_fraction(fclamp(c[2], self.cmax[2]), self.base_max[2]);
        if let Some(g) = self.interior_gradient([xi, yi, zi], [fx, fy, fz]) {
            return g;
        }
        let s = |dx: f32, dy: f32, dz: f32| self.sample([c[0] + dx, c[1] + dy, c[2] + dz]);
        let a = s(1.0, 1.0, 1.0);
        let b = s(1.0, -1.0, -1.0);
        let e = s(-1.0, 1.0, -1.0);
        let f = s(-1.0, -1.0, 1.0);
        [
            0.25 * (a + b - e - f),
            0.25 * (a - b + e - f),
            0.25 * (a - b - e + f),
        ]
    }

    /// The voxel value nearest to continuous coordinates `c`.
    pub fn nearest(&self, c: [f32; 3]) -> (f32, [usize; 3]) {
        let idx: [usize; 3] = std::array::from_fn(|a| {
            (c[a].clamp(0.0, self.cmax[a]).round() as usize).min(self.n[a] - 1)
        });
        let i = idx[0] + idx[1] * self.stride[1] + idx[2] * self.stride[2];
        (self.data[i].to_f32(), idx)
    }
}

/// The macro-cell grid: min and max of the samples each cell's trilinear footprint can reach.
#[derive(Debug, Clone)]
pub struct MacroCells {
    /// Cells per axis.
    pub n: [usize; 3],
    /// `(min, max)` per cell, x fastest. NaN samples are ignored; an all-NaN cell has
    /// min = +∞, max = −∞.
    pub minmax: Vec<[f32; 2]>,
}

/// A volume ready to render: samples, placement, macro cells and value range.
#[derive(Debug, Clone)]
pub struct RenderVolume {
    dims: Dims,
    data: VolumeData,
    placement: Placement,
    cells: MacroCells,
    /// Finite value range `[min, max]` (or `[0, 0]` when there is no finite sample).
    range: [f64; 2],
    original_type: VoxelType,
    /// The last empty-space classification (per transfer function / mode), reused across frames.
    cache: ClassCache,
}

/// Chebyshev distance, in macro cells, from each cell to the nearest cell that must be sampled
/// (0 = sample this cell), capped at 255. Keyed by what it was computed for.
#[derive(Debug)]
pub(crate) struct Classification {
    pub key: u64,
    pub dist: Vec<u8>,
    /// Per macro cell: Chebyshev distance (in cells) to the nearest cell that need not be
    /// sampled (0 for those cells, 255 when there is none): a sampled cell with `inside = R`
    /// sits in a cube of `2R − 1` cells, all sampled, which a ray can cross without the DDA.
    pub inside: Vec<u8>,
    /// Inclusive macro-cell index range `(lo, hi)` per axis of the cells that must be sampled
    /// (`None`: no such cell).
    pub busy: Option<([usize; 3], [usize; 3])>,
}

#[derive(Default)]
struct ClassCache(std::sync::Mutex<Option<std::sync::Arc<Classification>>>);

impl Clone for ClassCache {
    fn clone(&self) -> Self {
        ClassCache::default()
    }
}

impl std::fmt::Debug for ClassCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ClassCache")
    }
}

/// Exact Chebyshev (chessboard) distance transform of `busy` cells over a grid, by the two-pass
/// 26-neighbour chamfer with unit weights. The grid is padded by one far cell on every side, so
/// the 13 neighbours a scan has already visited are fixed offsets without bounds tests.
pub(crate) fn chebyshev_distance(busy: &[bool], n: [usize; 3]) -> Vec<u8> {
    let p = [n[0] + 2, n[1] + 2, n[2] + 2];
    let at = |x: usize, y: usize, z: usize| x + p[0] * (y + p[1] * z);
    let mut d = vec![255u8; p[0] * p[1] * p[2]];
    for z in 0..n[2] {
        for y in 0..n[1] {
            let row = n[0] * (y + n[1] * z);
            for x in 0..n[0] {
                if busy[row + x] {
                    d[at(x + 1, y + 1, z + 1)] = 0;
                }
            }
        }
    }
    // The neighbours before a cell in forward scan order (z, then y, then x increasing).
    let mut before = Vec::with_capacity(13);
    let (sx, sy) = (1isize, p[0] as isize);
    let sz = sy * p[1] as isize;
    for dy in -1..=1 {
        for dx in -1..=1 {
            before.push(-sz + dy * sy + dx * sx);
        }
    }
    before.extend([-sy - sx, -sy, -sy + sx, -sx]);
    for pass in 0..2 {
        let sign: isize = if pass == 0 { 1 } else { -1 };
        for zz in 0..n[2] {
            let z = if pass == 0 { zz } else { n[2] - 1 - zz };
            for yy in 0..n[1] {
                let y = if pass == 0 { yy } else { n[1] - 1 - yy };
                for xx in 0..n[0] {
                    let x = if pass == 0 { xx } else { n[0] - 1 - xx };
                    let here = at(x + 1, y + 1, z + 1);
                    if d[here] == 0 {
                        continue;
                    }
                    let mut best = d[here];
                    for &o in &before {
                        best = best.min(d[here.wrapping_add_signed(sign * o)].saturating_add(1));
                    }
                    d[here] = best;
                }
            }
        }
    }
    let mut out = Vec::with_capacity(busy.len());
    for z in 0..n[2] {
        for y in 0..n[1] {
            let r = at(1, y + 1, z + 1);
            out.extend_from_slice(&d[r..r + n[0]]);
        }
    }
    out
}

fn cells_per_axis(n: usize) -> usize {
    (n.saturating_sub(1)).div_ceil(MACRO_CELL).max(1)
}

fn build_cells<T: SampleValue>(data: &[T], n: [usize; 3]) -> MacroCells {
    let g = [
        cells_per_axis(n[0]),
        cells_per_axis(n[1]),
        cells_per_axis(n[2]),
    ];
    let (nx, ny) = (n[0], n[1]);
    let none = [f32::INFINITY, f32::NEG_INFINITY];
    // One rayon task per z-layer of cells. Border voxels belong to both neighbouring cells.
    // Each voxel row is reduced once to its cells' min/max in x, then merged into the one or
    // two cell rows (in y) it belongs to: whole-row element-wise work, and `f32::min`/`max`
    // rather than branches (which noisy data mispredicts; they skip NaN alike).
    let rows: Vec<Vec<[f32; 2]>> = (0..g[2])
        .into_par_iter()
        .map(|cz| {
            let mut out = vec![none; g[0] * g[1]];
            let mut in_row = vec![none; g[0]];
            let z0 = cz * MACRO_CELL;
            let z1 = (z0 + MACRO_CELL).min(n[2] - 1);
            for z in z0..=z1 {
                for y in 0..ny {
                    let row = &data[(z * ny + y) * nx..(z * ny + y + 1) * nx];
                    for (cx, cell) in in_row.iter_mut().enumerate() {
                        let x0 = cx * MACRO_CELL;
                        let x1 = (x0 + MACRO_CELL).min(nx - 1);
                        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                        for &v in &row[x0..=x1] {
                            let f = v.to_f32();
                            lo = lo.min(f);
                            hi = hi.max(f);
                        }
                        *cell = [lo, hi];
                    }
                    // Cell row cy spans voxel rows cy·M ..= cy·M + M.
                    let last = (y / MACRO_CELL).min(g[1] - 1);
                    let first = if y % MACRO_CELL == 0 && y >= MACRO_CELL {
                        y / MACRO_CELL - 1
                    } else {
                        last
                    };
                    for cy in first..=last {
                        for (c, r) in out[cy * g[0]..(cy + 1) * g[0]].iter_mut().zip(&in_row) {
                            *c = [c[0].min(r[0]), c[1].max(r[1])];
                        }
                    }
                }
            }
            out
        })
        .collect();
    MacroCells {
        n: g,
        minmax: rows.into_iter().flatten().collect(),
    }
}

impl RenderVolume {
    /// Builds a render volume (computes the macro cells; a 512³ u8 volume takes a few tens of ms).
    pub fn new(volume: AnyVolume, placement: Placement) -> Result<RenderVolume, RenderError> {
        let dims = volume.dims();
        if dims.is_empty() {
            return Err(RenderError::Volume(format!("volume {dims} is empty")));
        }
        if !placement.spacing.is_valid() || placement.origin.iter().any(|v| !v.is_finite()) {
            return Err(RenderError::Volume(format!(
                "placement origin {:?} spacing {} must be finite with positive spacing",
                placement.origin, placement.spacing
            )));
        }
        if dims.max_axis() > (1 << 24) {
            return Err(RenderError::Volume(format!(
                "volume {dims} is too large to render directly"
            )));
        }
        let original_type = volume.voxel_type();
        let to_f32 = |v: Vec<f32>| VolumeData::F32(v);
        let data = match volume {
            AnyVolume::U8(v) => VolumeData::U8(v.into_vec()),
            AnyVolume::U16(v) => VolumeData::U16(v.into_vec()),
            AnyVolume::I16(v) => VolumeData::I16(v.into_vec()),
            AnyVolume::F32(v) => VolumeData::F32(v.into_vec()),
            AnyVolume::I8(v) => VolumeData::I16(v.into_vec().into_iter().map(i16::from).collect()),
            AnyVolume::U32(v) => to_f32(v.into_vec().into_iter().map(|x| x as f32).collect()),
            AnyVolume::I32(v) => to_f32(v.into_vec().into_iter().map(|x| x as f32).collect()),
            AnyVolume::F64(v) => to_f32(v.into_vec().into_iter().map(|x| x as f32).collect()),
        };
        let n = [dims.x as usize, dims.y as usize, dims.z as usize];
        let cells = match &data {
            VolumeData::U8(d) => build_cells(d, n),
            VolumeData::U16(d) => build_cells(d, n),
            VolumeData::I16(d) => build_cells(d, n),
            VolumeData::F32(d) => build_cells(d, n),
        };
        let (lo, hi) = cells
            .minmax
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), c| {
                (l.min(c[0]), h.max(c[1]))
            });
        let range = if lo <= hi {
            [lo as f64, hi as f64]
        } else {
            [0.0, 0.0]
        };
        Ok(RenderVolume {
            dims,
            data,
            placement,
            cells,
            range,
            original_type,
            cache: ClassCache::default(),
        })
    }

    /// A render volume from a typed volume at unit spacing, origin 0.
    pub fn from_volume<T: voltile_core::Voxel>(v: Volume<T>) -> Result<RenderVolume, RenderError>
    where
        AnyVolume: From<Volume<T>>,
    {
        RenderVolume::new(AnyVolume::from(v), Placement::default())
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// The classification for `key`, from the cache or computed by `f` (and cached).
    pub(crate) fn classification(
        &self,
        key: u64,
        f: impl FnOnce() -> Vec<u8>,
    ) -> std::sync::Arc<Classification> {
        let mut guard = self.cache.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(c) = guard.as_ref()
            && c.key == key
        {
            return c.clone();
        }
        let dist = f();
        let empty: Vec<bool> = dist.iter().map(|&d| d != 0).collect();
        let inside = chebyshev_distance(&empty, self.cells.n);
        let n = self.cells.n;
        let mut busy: Option<([usize; 3], [usize; 3])> = None;
        for (i, _) in dist.iter().enumerate().filter(|(_, d)| **d == 0) {
            let c = [i % n[0], (i / n[0]) % n[1], i / (n[0] * n[1])];
            busy = Some(match busy {
                None => (c, c),
                Some((lo, hi)) => (
                    std::array::from_fn(|a| lo[a].min(c[a])),
                    std::array::from_fn(|a| hi[a].max(c[a])),
                ),
            });
        }
        let c = std::sync::Arc::new(Classification {
            key,
            dist,
            inside,
            busy,
        });
        *guard = Some(c.clone());
        c
    }

    pub fn placement(&self) -> Placement {
        self.placement
    }
    pub fn data(&self) -> &VolumeData {
        &self.data
    }
    pub fn cells(&self) -> &MacroCells {
        &self.cells
    }
    /// The type the volume was given in.
    pub fn original_type(&self) -> VoxelType {
        self.original_type
    }
    /// Finite `[min, max]` of the samples.
    pub fn value_range(&self) -> [f64; 2] {
        self.range
    }
    /// Bytes held: samples plus macro cells.
    pub fn bytes(&self) -> usize {
        let s = match &self.data {
            VolumeData::U8(d) => d.len(),
            VolumeData::U16(d) => d.len() * 2,
            VolumeData::I16(d) => d.len() * 2,
            VolumeData::F32(d) => d.len() * 4,
        };
        s + self.cells.minmax.len() * 8
    }

    /// Physical box `[min, max]`.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let o = self.placement.origin;
        let s = self.placement.spacing.to_array();
        let d = self.dims.to_array();
        (o, std::array::from_fn(|a| o[a] + d[a] as f64 * s[a]))
    }

    /// Smallest voxel edge, in world units.
    pub fn min_spacing(&self) -> f64 {
        let s = self.placement.spacing;
        s.x.min(s.y).min(s.z)
    }

    /// Continuous voxel coordinates (centres at integers) of a world point.
    pub fn world_to_voxel(&self, p: [f64; 3]) -> [f64; 3] {
        let o = self.placement.origin;
        let s = self.placement.spacing.to_array();
        std::array::from_fn(|a| (p[a] - o[a]) / s[a] - 0.5)
    }

    /// World position of continuous voxel coordinates.
    pub fn voxel_to_world(&self, c: [f64; 3]) -> [f64; 3] {
        let o = self.placement.origin;
        let s = self.placement.spacing.to_array();
        std::array::from_fn(|a| o[a] + (c[a] + 0.5) * s[a])
    }

    pub(crate) fn grid<'a, T>(&self, data: &'a [T]) -> Grid<'a, T> {
        let n = [
            self.dims.x as usize,
            self.dims.y as usize,
            self.dims.z as usize,
        ];
        let stride = [1, n[0], n[0] * n[1]];
        Grid {
            data,
            n,
            base_max: n.map(|v| v.saturating_sub(2)),
            step: std::array::from_fn(|a| if n[a] > 1 { stride[a] } else { 0 }),
            stride,
            cmax: n.map(|v| (v - 1) as f32),
        }
    }

    /// The original value at the voxel nearest to world point `p` and that voxel's index.
    pub fn value_at_world(&self, p: [f64; 3]) -> (f64, [u64; 3]) {
        let c = self.world_to_voxel(p).map(|v| v as f32);
        let (v, idx) = match &self.data {
            VolumeData::U8(d) => self.grid(d).nearest(c),
            VolumeData::U16(d) => self.grid(d).nearest(c),
            VolumeData::I16(d) => self.grid(d).nearest(c),
            VolumeData::F32(d) => self.grid(d).nearest(c),
        };
        (v as f64, idx.map(|i| i as u64))
    }

    /// Trilinear sample at a world point (clamped to the volume).
    pub fn sample_world(&self, p: [f64; 3]) -> f32 {
        let c = self.world_to_voxel(p).map(|v| v as f32);
        match &self.data {
            VolumeData::U8(d) => self.grid(d).sample(c),
            VolumeData::U16(d) => self.grid(d).sample(c),
            VolumeData::I16(d) => self.grid(d).sample(c),
            VolumeData::F32(d) => self.grid(d).sample(c),
        }
    }
}

/// Where the renderer gets its bricks: a multi-resolution volume by level, read by region.
/// Level 0 is the finest; level `l + 1` halves every axis (rounding up) and doubles the spacing.
/// Implemented by the store adapter (CLI), a network client, or [`MemorySource`] in tests.
pub trait BrickSource: Send + Sync {
    /// Number of resolution levels (at least 1).
    fn levels(&self) -> usize;
    /// Dims of a level.
    fn dims(&self, level: usize) -> Dims;
    /// Voxel size of a level, in world units.
    fn spacing(&self, level: usize) -> Spacing;
    /// Physical position of the outer corner of voxel (0, 0, 0) (the same for every level).
    fn origin(&self) -> [f64; 3] {
        [0.0; 3]
    }
    fn voxel_type(&self) -> VoxelType;
    /// Reads a region of a level as a dense volume of `voxel_type()`.
    fn read(&self, level: usize, region: &Region) -> Result<AnyVolume, RenderError>;
}

/// A [`BrickSource`] over in-memory levels.
#[derive(Debug, Clone)]
pub struct MemorySource {
    levels: Vec<AnyVolume>,
    spacing0: Spacing,
    origin: [f64; 3],
}

impl MemorySource {
    /// Levels finest first; all of one voxel type, each the halved dims of the previous.
    pub fn new(levels: Vec<AnyVolume>, spacing0: Spacing) -> Result<MemorySource, RenderError> {
        let Some(first) = levels.first() else {
            return Err(RenderError::Source(
                "a memory source needs at least one level".into(),
            ));
        };
        let ty = first.voxel_type();
        for (l, v) in levels.iter().enumerate() {
            if v.voxel_type() != ty {
                return Err(RenderError::Source(format!(
                    "level {l} is {} but level 0 is {ty}",
                    v.voxel_type()
                )));
            }
            if l > 0 && v.dims() != levels[l - 1].dims().halved() {
                return Err(RenderError::Source(format!(
                    "level {l} has dims {}, expected {}",
                    v.dims(),
                    levels[l - 1].dims().halved()
                )));
            }
        }
        Ok(MemorySource {
            levels,
            spacing0,
            origin: [0.0; 3],
        })
    }

    /// Builds a pyramid by 2×2×2 averaging down to `levels` levels.
    pub fn pyramid_u8(v: Volume<u8>, levels: usize, spacing0: Spacing) -> MemorySource {
        let mut out = vec![AnyVolume::from(v.clone())];
        let mut cur = v;
        for _ in 1..levels.max(1) {
            let d = cur.dims();
            let h = d.halved();
            let next = Volume::from_fn(h, |x, y, z| {
                let mut sum = 0u32;
                let mut cnt = 0u32;
                for dz in 0..2 {
                    for dy in 0..2 {
                        for dx in 0..2 {
                            let (a, b, c) = (2 * x + dx, 2 * y + dy, 2 * z + dz);
                            if a < d.x && b < d.y && c < d.z {
                                sum += cur.get(a, b, c) as u32;
                                cnt += 1;
                            }
                        }
                    }
                }
                ((sum + cnt / 2) / cnt) as u8
            });
            out.push(AnyVolume::from(next.clone()));
            cur = next;
        }
        MemorySource {
            levels: out,
            spacing0,
            origin: [0.0; 3],
        }
    }
}

impl BrickSource for MemorySource {
    fn levels(&self) -> usize {
        self.levels.len()
    }
    fn dims(&self, level: usize) -> Dims {
        self.levels
            .get(level)
            .map(|v| v.dims())
            .unwrap_or(Dims::new(0, 0, 0))
    }
    fn spacing(&self, level: usize) -> Spacing {
        let f = (1u64 << level.min(62)) as f64;
        let s = self.spacing0;
        Spacing {
            x: s.x * f,
            y: s.y * f,
            z: s.z * f,
        }
    }
    fn origin(&self) -> [f64; 3] {
        self.origin
    }
    fn voxel_type(&self) -> VoxelType {
        self.levels[0].voxel_type()
    }
    fn read(&self, level: usize, region: &Region) -> Result<AnyVolume, RenderError> {
        let v = self.levels.get(level).ok_or_else(|| {
            RenderError::Source(format!(
                "level {level} does not exist ({} levels)",
                self.levels.len()
            ))
        })?;
        v.crop(region)
            .map_err(|e| RenderError::Source(e.to_string()))
    }
}

/// Loads the whole extent of `level` as the context volume.
pub fn load_context(src: &dyn BrickSource, level: usize) -> Result<RenderVolume, RenderError> {
    check_level(src, level)?;
    let d = src.dims(level);
    let v = src.read(level, &d.full_region())?;
    RenderVolume::new(
        v,
        Placement {
            origin: src.origin(),
            spacing: src.spacing(level),
        },
    )
}

/// Loads the lens: `region_level0` (in level-0 voxels) read at `level`, placed where it belongs.
pub fn load_lens(
    src: &dyn BrickSource,
    level: usize,
    region_level0: &Region,
) -> Result<RenderVolume, RenderError> {
    check_level(src, level)?;
    region_level0
        .check_within(src.dims(0))
        .map_err(|e| RenderError::Source(e.to_string()))?;
    let r = region_level0
        .at_coarser_level(level as u32)
        .intersect(&src.dims(level).full_region());
    let v = src.read(level, &r)?;
    let sp = src.spacing(level);
    let o = src.origin();
    let s = sp.to_array();
    let origin = std::array::from_fn(|a| o[a] + r.min[a] as f64 * s[a]);
    RenderVolume::new(
        v,
        Placement {
            origin,
            spacing: sp,
        },
    )
}

fn check_level(src: &dyn BrickSource, level: usize) -> Result<(), RenderError> {
    if level >= src.levels() {
        return Err(RenderError::Source(format!(
            "level {level} requested, the source has {}",
            src.levels()
        )));
    }
    Ok(())
}

/// `--level auto`: the finest level whose region (in level-0 voxels) fits `budget_bytes`.
pub fn choose_level(src: &dyn BrickSource, region_level0: &Region, budget_bytes: u64) -> usize {
    let ty = (src.voxel_type().size_bytes() as u64).max(1);
    region_level0.finest_level_within(src.levels(), budget_bytes / ty)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Each cell's min/max against the voxels `[m·b, min(m·b + m, n − 1)]` along each axis
    /// (brute force), NaN left out.
    fn check_cells(v: &Volume<f32>, c: &MacroCells) {
        let m = MACRO_CELL;
        let d = v.dims();
        let n = [d.x as usize, d.y as usize, d.z as usize];
        let per = |k: usize| (n[k] - 1).div_ceil(m).max(1);
        assert_eq!(c.n, [per(0), per(1), per(2)], "cell grid of {d}");
        for cz in 0..c.n[2] {
            for cy in 0..c.n[1] {
                for cx in 0..c.n[0] {
                    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                    for z in cz * m..=(cz * m + m).min(n[2] - 1) {
                        for y in cy * m..=(cy * m + m).min(n[1] - 1) {
                            for x in cx * m..=(cx * m + m).min(n[0] - 1) {
                                let s = v.get(x as u64, y as u64, z as u64);
                                if s < lo {
                                    lo = s;
                                }
                                if s > hi {
                                    hi = s;
                                }
                            }
                        }
                    }
                    assert_eq!(
                        c.minmax[(cz * c.n[1] + cy) * c.n[0] + cx],
                        [lo, hi],
                        "cell {cx},{cy},{cz} of {d}"
                    );
                }
            }
        }
    }

    #[test]
    fn macro_cells_bound_every_sample() {
        let d = Dims::new(19, 9, 17);
        let v = Volume::<u8>::from_fn(d, |x, y, z| ((x * 7 + y * 13 + z * 29) % 251) as u8);
        let rv = RenderVolume::from_volume(v.clone()).unwrap();
        let as_f32 = Volume::<f32>::from_fn(d, |x, y, z| v.get(x, y, z) as f32);
        check_cells(&as_f32, rv.cells());
        // Floating point with NaN (left out of the bounds), sizes that end on a cell border or
        // not, and one-voxel axes.
        for d in [
            Dims::new(21, 6, 13),
            Dims::new(5, 1, 9),
            Dims::new(1, 1, 1),
            Dims::new(2, 17, 3),
        ] {
            let v = Volume::<f32>::from_fn(d, |x, y, z| {
                let h = (x * 7 + y * 13 + z * 29) % 31;
                if h == 5 { f32::NAN } else { h as f32 - 10.5 }
            });
            let rv = RenderVolume::from_volume(v.clone()).unwrap();
            check_cells(&v, rv.cells());
        }
    }

    #[test]
    fn trilinear_is_exact_on_linear_fields_and_thin_volumes() {
        let d = Dims::new(6, 5, 4);
        let v = Volume::<f32>::from_fn(d, |x, y, z| 2.0 * x as f32 - y as f32 + 0.5 * z as f32);
        let rv = RenderVolume::from_volume(v).unwrap();
        for c in [
            [0.0, 0.0, 0.0],
            [2.3, 1.7, 2.9],
            [5.0, 4.0, 3.0],
            [4.99, 0.01, 1.5],
        ] {
            let w = rv.voxel_to_world(c);
            let expect = 2.0 * c[0] - c[1] + 0.5 * c[2];
            assert!((rv.sample_world(w) as f64 - expect).abs() < 1e-4);
        }
        // One voxel thick along z.
        let thin =
            RenderVolume::from_volume(Volume::<u8>::from_fn(Dims::new(3, 3, 1), |x, _, _| {
                x as u8 * 10
            }))
            .unwrap();
        assert!((thin.sample_world([1.5, 1.5, 0.9]) - 10.0).abs() < 1e-5);
        let one = RenderVolume::from_volume(Volume::<u8>::from_fn(Dims::new(1, 1, 1), |_, _, _| 7))
            .unwrap();
        assert_eq!(one.sample_world([0.2, 0.7, 0.5]), 7.0);
    }

    #[test]
    fn chebyshev_distance_matches_brute_force() {
        for (n, every) in [
            ([7usize, 5, 6], 37),
            ([1, 1, 1], 2),
            ([3, 1, 4], 5),
            ([4, 3, 2], 1000),
        ] {
            check_chebyshev(n, every);
        }
    }

    fn check_chebyshev(n: [usize; 3], every: usize) {
        let busy: Vec<bool> = (0..n[0] * n[1] * n[2])
            .map(|i| i % every == 3 || i == 100)
            .collect();
        let d = chebyshev_distance(&busy, n);
        for z in 0..n[2] {
            for y in 0..n[1] {
                for x in 0..n[0] {
                    let mut best = 255usize;
                    for (i, &b) in busy.iter().enumerate() {
                        if b {
                            let (bx, by, bz) = (i % n[0], (i / n[0]) % n[1], i / (n[0] * n[1]));
                            best = best.min(x.abs_diff(bx).max(y.abs_diff(by)).max(z.abs_diff(bz)));
                        }
                    }
                    assert_eq!(d[x + n[0] * (y + n[1] * z)] as usize, best, "({x},{y},{z})");
                }
            }
        }
    }

    #[test]
    fn nan_is_ignored_by_macro_cells() {
        let d = Dims::new(4, 4, 4);
        let v = Volume::<f32>::from_fn(d, |x, _, _| if x == 1 { f32::NAN } else { x as f32 });
        let rv = RenderVolume::from_volume(v).unwrap();
        assert_eq!(rv.value_range(), [0.0, 3.0]);
    }

    #[test]
    fn lens_placement_lines_up_with_context() {
        let v = Volume::<u8>::from_fn(Dims::new(32, 32, 32), |x, y, z| (x + y + z) as u8);
        let src = MemorySource::pyramid_u8(v, 3, Spacing::default());
        let ctx = load_context(&src, 2).unwrap();
        assert_eq!(ctx.dims(), Dims::new(8, 8, 8));
        assert_eq!(ctx.bounds(), ([0.0; 3], [32.0; 3]));
        let lens = load_lens(&src, 0, &Region::new([8, 8, 8], [24, 20, 16])).unwrap();
        assert_eq!(lens.bounds(), ([8.0; 3], [24.0, 20.0, 16.0]));
        let lens1 = load_lens(&src, 1, &Region::new([8, 8, 8], [24, 20, 16])).unwrap();
        assert_eq!(lens1.bounds(), ([8.0; 3], [24.0, 20.0, 16.0]));
        assert!(load_context(&src, 3).is_err());
        assert_eq!(
            choose_level(&src, &Region::new([0; 3], [32; 3]), 32 * 32 * 32),
            0
        );
        assert_eq!(choose_level(&src, &Region::new([0; 3], [32; 3]), 5000), 1);
    }
}
