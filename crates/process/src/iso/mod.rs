//! Isosurfaces (marching cubes with shared vertices) and isopoints.
//!
//! **Orientation.** The solid is where values exceed the level. Triangles wind counter-clockwise
//! seen from outside the solid; vertex normals are `−∇v / |∇v|` (central differences, interpolated
//! along the edge), so they point outward too. Positions are physical: `origin + (x, y, z) ·
//! spacing`, with voxel centres at integer (x, y, z).
//!
//! **Shared vertices.** Every vertex lies on a grid edge and is created once, by an edge-indexed
//! map per slice (x- and y-edges) and per layer (z-edges); triangles refer to those ids.
//!
//! **Order, slabs and threads.** The output is canonical: vertices of slice 0's in-slice edges
//! (row by row, x-edge before y-edge at each voxel), then layer 0's z-edges, then slice 1's
//! in-slice edges, and so on; triangles by layer, then row, then cell. A run over layers `a..b`
//! (a *part*) emits its own vertices in that order and then slice `b`'s in-slice vertices, which
//! belong to the next part: since they come first there too, a reference to them becomes a
//! reference into the next part just by adding the part's global offset. So parts computed on
//! different threads, or from successive slabs of a volume that never fits in memory
//! ([`SlabIsosurfacer`]), concatenate into exactly the one-piece mesh: no cracks, no duplicates.

mod tables;

use crate::gradient::GradientField;
use crate::histogram::finite_min_max;
use crate::{ProcessError, Result};
use rayon::prelude::*;
use std::ops::Range;
use tables::{CORNERS, EDGES, table};
use voltile_core::{Dims, Mesh, PointCloud, Spacing, Volume, Voxel};

/// Where and how to extract.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsoOptions {
    pub level: f64,
    pub spacing: Spacing,
    /// Physical position of voxel (0, 0, 0).
    pub origin: [f64; 3],
}

impl IsoOptions {
    pub fn new(level: f64) -> Self {
        IsoOptions {
            level,
            spacing: Spacing::default(),
            origin: [0.0; 3],
        }
    }
}

/// Why a mesh came out empty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EmptyReason {
    /// The level lies outside the finite value range `[min, max]` (or there is no finite value:
    /// `min` and `max` are then NaN).
    LevelOutsideRange { min: f64, max: f64 },
    /// The volume is thinner than 2 voxels along some axis: it has no cells.
    NoCells,
    /// Values straddle the level somewhere but no cell crosses it (e.g. only at equal values).
    NoCrossing,
}

/// An isosurface and, when it is empty, why.
#[derive(Debug, Clone, PartialEq)]
pub struct Isosurface {
    pub mesh: Mesh,
    pub empty_reason: Option<EmptyReason>,
}

/// Isopoints and, when there are none, why.
#[derive(Debug, Clone, PartialEq)]
pub struct Isopoints {
    pub points: PointCloud,
    pub empty_reason: Option<EmptyReason>,
}

const NONE: u32 = u32::MAX;

/// Sizes of one part (layers `a..b`), from the counting pass.
#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    /// Vertices the part owns.
    own: usize,
    triangles: usize,
}

/// Where the fill pass of one part writes: its own slices of the output mesh.
struct Sink<'m> {
    positions: &'m mut [[f32; 3]],
    normals: &'m mut [[f32; 3]],
    indices: &'m mut [u32],
    /// Global id of the part's first vertex.
    base: u32,
    /// Vertices emitted so far (own, then ghosts, which are only numbered).
    next: usize,
    written_indices: usize,
}

impl Sink<'_> {
    #[inline(always)]
    fn push(&mut self, pos: [f32; 3], n: [f32; 3]) -> u32 {
        let i = self.next;
        self.positions[i] = pos;
        self.normals[i] = n;
        self.next += 1;
        self.base + i as u32
    }
    /// Numbers a vertex that the next part owns (and writes).
    #[inline(always)]
    fn ghost(&mut self) -> u32 {
        let i = self.next;
        self.next += 1;
        self.base + i as u32
    }
}

struct Ctx<'f, 'a, T: Voxel> {
    field: &'f GradientField<'a, T>,
    level: f64,
    spacing: [f64; 3],
    origin: [f64; 3],
    nx: usize,
    ny: usize,
}

/// Per-slice state: inside mask and in-slice edge ids.
struct SliceIds {
    mask: Vec<u8>,
    xid: Vec<u32>,
    yid: Vec<u32>,
}

impl SliceIds {
    fn new(n: usize) -> Self {
        SliceIds {
            mask: vec![0; n],
            xid: vec![NONE; n],
            yid: vec![NONE; n],
        }
    }
}

/// (id array, dx, dy) of each cube edge relative to the cell's corner c0; arrays are
/// 0: x-edges of the lower slice, 1: its y-edges, 2, 3: the same for the upper slice, 4: z-edges.
const EDGE_SRC: [(usize, usize, usize); 12] = [
    (0, 0, 0),
    (1, 1, 0),
    (0, 0, 1),
    (1, 0, 0),
    (2, 0, 0),
    (3, 1, 0),
    (2, 0, 1),
    (3, 0, 0),
    (4, 0, 0),
    (4, 1, 0),
    (4, 1, 1),
    (4, 0, 1),
];

/// The marching-cubes case of each cell of a row, from the four corner rows' masks.
#[inline(always)]
fn row_cases(a0: &[u8], a1: &[u8], b0: &[u8], b1: &[u8], cases: &mut [u8]) {
    let n = cases.len();
    let (a0l, a0r, a1l, a1r) = (&a0[..n], &a0[1..=n], &a1[..n], &a1[1..=n]);
    let (b0l, b0r, b1l, b1r) = (&b0[..n], &b0[1..=n], &b1[..n], &b1[1..=n]);
    for x in 0..n {
        cases[x] = a0l[x]
            | a0r[x] << 1
            | a1r[x] << 2
            | a1l[x] << 3
            | b0l[x] << 4
            | b0r[x] << 5
            | b1r[x] << 6
            | b1l[x] << 7;
    }
}

impl<T: Voxel> Ctx<'_, '_, T> {
    fn fill_mask(&self, z: u64, mask: &mut [u8]) {
        let n = self.nx * self.ny;
        let slice = &self.field.slice(z)[..n];
        let mask = &mut mask[..n];
        match inside_threshold::<T>(self.level) {
            Threshold::Above(thr) => {
                for (m, &v) in mask.iter_mut().zip(slice) {
                    *m = (v > thr) as u8;
                }
            }
            Threshold::All => mask.fill(1),
            Threshold::None => mask.fill(0),
        }
    }

    /// Position and outward normal of the vertex on the edge from voxel `p` to `p + unit(axis)`.
    #[inline]
    fn vertex(&self, p: [usize; 2], z: u64, axis: usize) -> ([f32; 3], [f32; 3]) {
        let f = self.field;
        let mut q = p;
        let mut zq = z;
        match axis {
            0 => q[0] += 1,
            1 => q[1] += 1,
            _ => zq += 1,
        }
        let a = f.value(p[0], p[1], z).to_f64();
        let b = f.value(q[0], q[1], zq).to_f64();
        let mut t = (self.level - a) / (b - a);
        if !t.is_finite() {
            t = 0.5;
        }
        let t = t.clamp(0.0, 1.0);
        let pz = [p[0] as f64, p[1] as f64, z as f64];
        let mut pos = [0f32; 3];
        for k in 0..3 {
            let c = pz[k] + if k == axis { t } else { 0.0 };
            pos[k] = (self.origin[k] + c * self.spacing[k]) as f32;
        }
        let (ga, gb) = f.edge_gradients(p[0], p[1], z, axis);
        let tf = t as f32;
        let g = [0, 1, 2].map(|k| ga[k] + tf * (gb[k] - ga[k]));
        let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let n = if len > 0.0 && len.is_finite() {
            g.map(|c| -c / len)
        } else {
            [0.0; 3]
        };
        (pos, n)
    }

    /// Number of in-slice (x and y) crossing edges of a slice mask.
    fn count_slice(&self, mask: &[u8]) -> usize {
        let (nx, ny) = (self.nx, self.ny);
        let mut n = 0usize;
        for y in 0..ny {
            let row = &mask[y * nx..(y + 1) * nx];
            n += row
                .windows(2)
                .map(|w| (w[0] != w[1]) as usize)
                .sum::<usize>();
            if y + 1 < ny {
                let below = &mask[(y + 1) * nx..(y + 2) * nx];
                n += row
                    .iter()
                    .zip(below)
                    .map(|(a, b)| (a != b) as usize)
                    .sum::<usize>();
            }
        }
        n
    }

    /// In-slice edge vertices of slice `z`, in canonical order (row by row, x-edge before
    /// y-edge at each voxel); ghosts are numbered only.
    fn slice_vertices(&self, z: u64, s: &mut SliceIds, sink: &mut Sink, ghost: bool) {
        let (nx, ny) = (self.nx, self.ny);
        for y in 0..ny {
            let row = &s.mask[y * nx..(y + 1) * nx];
            let below = if y + 1 < ny {
                Some(&s.mask[(y + 1) * nx..(y + 2) * nx])
            } else {
                None
            };
            for x in 0..nx {
                let m = row[x];
                if x + 1 < nx && row[x + 1] != m {
                    s.xid[y * nx + x] = if ghost {
                        sink.ghost()
                    } else {
                        let (p, n) = self.vertex([x, y], z, 0);
                        sink.push(p, n)
                    };
                }
                if let Some(b) = below
                    && b[x] != m
                {
                    s.yid[y * nx + x] = if ghost {
                        sink.ghost()
                    } else {
                        let (p, n) = self.vertex([x, y], z, 1);
                        sink.push(p, n)
                    };
                }
            }
        }
    }

    /// Vertical edge vertices between slices `z` and `z + 1`.
    fn z_vertices(&self, z: u64, m0: &[u8], m1: &[u8], zid: &mut [u32], sink: &mut Sink) {
        let nx = self.nx;
        for (i, (&a, &b)) in m0.iter().zip(m1).enumerate() {
            if a != b {
                let (p, n) = self.vertex([i % nx, i / nx], z, 2);
                zid[i] = sink.push(p, n);
            }
        }
    }

    /// Triangles of the layer between two slices.
    fn cells(&self, s0: &SliceIds, s1: &SliceIds, zid: &[u32], cases: &mut [u8], sink: &mut Sink) {
        let (nx, ny) = (self.nx, self.ny);
        let tab = table();
        let ids: [&[u32]; 5] = [&s0.xid, &s0.yid, &s1.xid, &s1.yid, zid];
        let edge_off: [(usize, usize); 12] = EDGE_SRC.map(|(a, dx, dy)| (a, dy * nx + dx));
        let out = &mut *sink.indices;
        let mut w = sink.written_indices;
        for y in 0..ny - 1 {
            let cases = &mut cases[..nx - 1];
            row_cases(
                &s0.mask[y * nx..(y + 1) * nx],
                &s0.mask[(y + 1) * nx..(y + 2) * nx],
                &s1.mask[y * nx..(y + 1) * nx],
                &s1.mask[(y + 1) * nx..(y + 2) * nx],
                cases,
            );
            for (x, &c) in cases.iter().enumerate() {
                if c == 0 || c == 255 {
                    continue;
                }
                let base = y * nx + x;
                for tri in tab.triangles(c as usize) {
                    for (k, &e) in tri.iter().enumerate() {
                        let (arr, o) = edge_off[e as usize];
                        out[w + k] = ids[arr][base + o];
                    }
                    w += 3;
                }
            }
        }
        sink.written_indices = w;
    }

    /// Counting pass over layers `layers` (layer `z` lies between slices `z` and `z + 1`).
    fn count(&self, layers: Range<u64>) -> Counts {
        let n = self.nx * self.ny;
        let total_z = self.field.total_z();
        let tab = table();
        let mut m0 = vec![0u8; n];
        let mut m1 = vec![0u8; n];
        let mut cases = vec![0u8; self.nx];
        let mut c = Counts::default();
        if layers.is_empty() {
            return c;
        }
        self.fill_mask(layers.start, &mut m0);
        c.own += self.count_slice(&m0);
        for z in layers.clone() {
            self.fill_mask(z + 1, &mut m1);
            c.own += m0
                .iter()
                .zip(&m1)
                .map(|(a, b)| (a != b) as usize)
                .sum::<usize>();
            if z + 1 < layers.end || z + 2 == total_z {
                c.own += self.count_slice(&m1);
            }
            let nx = self.nx;
            for y in 0..self.ny - 1 {
                let cases = &mut cases[..nx - 1];
                row_cases(
                    &m0[y * nx..(y + 1) * nx],
                    &m0[(y + 1) * nx..(y + 2) * nx],
                    &m1[y * nx..(y + 1) * nx],
                    &m1[(y + 1) * nx..(y + 2) * nx],
                    cases,
                );
                c.triangles += cases
                    .iter()
                    .map(|&k| (tab.start[k as usize + 1] - tab.start[k as usize]) as usize)
                    .sum::<usize>();
            }
            std::mem::swap(&mut m0, &mut m1);
        }
        c
    }

    /// Fill pass over `layers`, writing into `sink`.
    fn fill(&self, layers: Range<u64>, sink: &mut Sink) {
        let n = self.nx * self.ny;
        let total_z = self.field.total_z();
        let mut cur = SliceIds::new(n);
        let mut nxt = SliceIds::new(n);
        let mut zid = vec![NONE; n];
        let mut cases = vec![0u8; self.nx];
        if layers.is_empty() {
            return;
        }
        self.fill_mask(layers.start, &mut cur.mask);
        self.slice_vertices(layers.start, &mut cur, sink, false);
        for z in layers.clone() {
            self.fill_mask(z + 1, &mut nxt.mask);
            self.z_vertices(z, &cur.mask, &nxt.mask, &mut zid, sink);
            let ghost = z + 1 == layers.end && z + 2 != total_z;
            self.slice_vertices(z + 1, &mut nxt, sink, ghost);
            self.cells(&cur, &nxt, &zid, &mut cases, sink);
            std::mem::swap(&mut cur, &mut nxt);
        }
        debug_assert_eq!(
            sink.written_indices,
            sink.indices.len(),
            "count and fill passes agree"
        );
        debug_assert!(sink.next >= sink.positions.len());
    }
}

/// How "inside" (`v > level`, compared in f64) reads in the voxel type itself, so that the
/// mask loop compares native values and vectorises.
enum Threshold<T> {
    /// Inside exactly when `v > thr`.
    Above(T),
    All,
    None,
}

fn inside_threshold<T: Voxel>(level: f64) -> Threshold<T> {
    if T::TYPE.is_float() {
        // The largest T not above the level: v > level ⇔ v > thr for every T value v.
        let mut thr = T::from_f64(level);
        if thr.to_f64() > level {
            let below = if T::TYPE == voltile_core::VoxelType::F32 {
                let f = thr.to_f64() as f32;
                let b = if f > 0.0 {
                    f32::from_bits(f.to_bits() - 1)
                } else if f == 0.0 {
                    -f32::from_bits(1)
                } else {
                    f32::from_bits(f.to_bits() + 1)
                };
                b as f64
            } else {
                let f = thr.to_f64();
                if f > 0.0 {
                    f64::from_bits(f.to_bits() - 1)
                } else if f == 0.0 {
                    -f64::from_bits(1)
                } else {
                    f64::from_bits(f.to_bits() + 1)
                }
            };
            thr = T::from_f64(below);
        }
        return Threshold::Above(thr);
    }
    // Integers: v > level ⇔ v > ⌊level⌋.
    let f = level.floor();
    if f < T::MIN_F64 {
        Threshold::All
    } else if f >= T::MAX_F64 {
        Threshold::None
    } else {
        Threshold::Above(T::from_f64(f))
    }
}

/// Grows a vector by `n` zeroed elements (a fresh allocation stays lazily zeroed).
fn grow<T: Copy + Default>(v: &mut Vec<T>, n: usize) {
    if v.is_empty() {
        *v = vec![T::default(); n];
    } else {
        v.resize(v.len() + n, T::default());
    }
}

/// Extracts `layers` of `field`, split over threads, appending to `mesh`: a counting pass sizes
/// every part, then each part writes its vertices and triangles straight into its place.
fn extract<T: Voxel>(
    field: &GradientField<T>,
    opts: &IsoOptions,
    layers: Range<u64>,
    mesh: &mut Mesh,
) {
    let ctx = Ctx {
        field,
        level: opts.level,
        spacing: opts.spacing.to_array(),
        origin: opts.origin,
        nx: field.nx(),
        ny: field.ny(),
    };
    let n = layers.end.saturating_sub(layers.start);
    if n == 0 {
        return;
    }
    let pieces = (rayon::current_num_threads() as u64 * 4).min(n).max(1);
    let ranges: Vec<Range<u64>> = (0..pieces)
        .map(|i| layers.start + n * i / pieces..layers.start + n * (i + 1) / pieces)
        .filter(|r| !r.is_empty())
        .collect();
    let counts: Vec<Counts> = ranges.par_iter().map(|r| ctx.count(r.clone())).collect();
    let own: usize = counts.iter().map(|c| c.own).sum();
    let tris: usize = counts.iter().map(|c| c.triangles).sum();
    let (v0, i0) = (mesh.positions.len(), mesh.indices.len());
    grow(&mut mesh.positions, own);
    grow(&mut mesh.normals, own);
    grow(&mut mesh.indices, 3 * tris);
    let mut pos = &mut mesh.positions[v0..];
    let mut nrm = &mut mesh.normals[v0..];
    let mut idx = &mut mesh.indices[i0..];
    let mut base = v0 as u32;
    let mut jobs = Vec::with_capacity(ranges.len());
    for (r, c) in ranges.into_iter().zip(&counts) {
        let (p, rest_p) = std::mem::take(&mut pos).split_at_mut(c.own);
        let (q, rest_n) = std::mem::take(&mut nrm).split_at_mut(c.own);
        let (t, rest_i) = std::mem::take(&mut idx).split_at_mut(3 * c.triangles);
        pos = rest_p;
        nrm = rest_n;
        idx = rest_i;
        jobs.push((
            r,
            Sink {
                positions: p,
                normals: q,
                indices: t,
                base,
                next: 0,
                written_indices: 0,
            },
        ));
        base += c.own as u32;
    }
    jobs.into_par_iter()
        .for_each(|(r, mut sink)| ctx.fill(r, &mut sink));
}

fn check_level(level: f64) -> Result<()> {
    if level.is_nan() {
        return Err(ProcessError::BadParameter("isosurface level is NaN".into()));
    }
    Ok(())
}

fn empty_reason<T: Voxel>(data: &[T], dims: Dims, level: f64) -> EmptyReason {
    if dims.x < 2 || dims.y < 2 || dims.z < 2 {
        return EmptyReason::NoCells;
    }
    match finite_min_max(data) {
        None => EmptyReason::LevelOutsideRange {
            min: f64::NAN,
            max: f64::NAN,
        },
        Some((lo, hi)) if level < lo || level >= hi => {
            EmptyReason::LevelOutsideRange { min: lo, max: hi }
        }
        Some(_) => EmptyReason::NoCrossing,
    }
}

/// The isosurface `v = level` of a whole volume (threads over layers).
pub fn isosurface<T: Voxel>(vol: &Volume<T>, opts: &IsoOptions) -> Result<Isosurface> {
    check_level(opts.level)?;
    let d = vol.dims();
    let mut mesh = Mesh::default();
    if d.x >= 2 && d.y >= 2 && d.z >= 2 {
        let field = GradientField::new(vol, opts.spacing)?;
        extract(&field, opts, 0..d.z - 1, &mut mesh);
    }
    let empty_reason = mesh
        .is_empty()
        .then(|| empty_reason(vol.data(), d, opts.level));
    Ok(Isosurface { mesh, empty_reason })
}

/// Builds an isosurface from successive z-slabs of a volume that need not fit in memory.
///
/// Push slabs front to back: the first starts at z = 0, and each next one starts at the previous
/// slab's last slice (one slice of overlap) or right after it. The extractor keeps at most the
/// last two slices it has seen besides the slab being pushed, extracts every layer whose normals
/// are known, and appends to its mesh; [`SlabIsosurfacer::finish`] returns a mesh identical to
/// [`isosurface`] on the whole volume.
#[derive(Debug)]
pub struct SlabIsosurfacer<T: Voxel> {
    dims: Dims,
    opts: IsoOptions,
    window: Vec<T>,
    window_z0: u64,
    /// Slices received so far (global end).
    received: u64,
    next_layer: u64,
    mesh: Mesh,
    range: Option<(f64, f64)>,
}

impl<T: Voxel> SlabIsosurfacer<T> {
    /// An extractor for a volume of `dims` (all of it, z included).
    pub fn new(dims: Dims, opts: IsoOptions) -> Result<Self> {
        check_level(opts.level)?;
        if !opts.spacing.is_valid() {
            return Err(ProcessError::BadParameter(format!(
                "spacing {} must be positive and finite",
                opts.spacing
            )));
        }
        if dims.is_empty() {
            return Err(ProcessError::BadParameter(format!(
                "isosurface of an empty volume {dims}"
            )));
        }
        Ok(SlabIsosurfacer {
            dims,
            opts,
            window: Vec::new(),
            window_z0: 0,
            received: 0,
            next_layer: 0,
            mesh: Mesh::default(),
            range: None,
        })
    }

    /// The mesh so far.
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    /// Pushes slices `z0 .. z0 + slab.len() / (x·y)`.
    pub fn push(&mut self, z0: u64, slab: &[T]) -> Result<()> {
        let slice = self.dims.slice_voxels() as usize;
        if slab.is_empty() || !slab.len().is_multiple_of(slice) {
            return Err(ProcessError::BadSlab(format!(
                "a slab of {} samples is not a whole number of {}×{} slices",
                slab.len(),
                self.dims.x,
                self.dims.y
            )));
        }
        let n = (slab.len() / slice) as u64;
        let skip = if self.received == 0 {
            if z0 != 0 {
                return Err(ProcessError::BadSlab(format!(
                    "the first slab must start at z = 0, not {z0}"
                )));
            }
            0
        } else if z0 + 1 == self.received {
            1
        } else if z0 == self.received {
            0
        } else {
            return Err(ProcessError::BadSlab(format!(
                "slab at z = {z0}: expected it to start at {} (overlapping one slice) or {}",
                self.received - 1,
                self.received
            )));
        };
        if z0 + n > self.dims.z {
            return Err(ProcessError::BadSlab(format!(
                "slab z = {z0}..{} runs past the volume's {} slices",
                z0 + n,
                self.dims.z
            )));
        }
        let new = &slab[skip as usize * slice..];
        if let Some((lo, hi)) = finite_min_max(new) {
            self.range = Some(match self.range {
                Some((a, b)) => (a.min(lo), b.max(hi)),
                None => (lo, hi),
            });
        }
        self.window.extend_from_slice(new);
        self.received = z0 + n;
        self.run()
    }

    fn run(&mut self) -> Result<()> {
        let d = self.dims;
        if d.x < 2 || d.y < 2 || d.z < 2 {
            return Ok(());
        }
        let last = self.received - 1;
        // A layer z needs normals on slice z + 1, hence slice z + 2 (unless z + 1 is the last).
        let ready_end = if last == d.z - 1 {
            d.z - 1
        } else {
            last.saturating_sub(1)
        };
        if ready_end > self.next_layer {
            let field =
                GradientField::window(&self.window, d, self.window_z0, d.z, self.opts.spacing)?;
            extract(
                &field,
                &self.opts,
                self.next_layer..ready_end,
                &mut self.mesh,
            );
            self.next_layer = ready_end;
        }
        // Keep slices from next_layer − 1 on.
        let keep_from = self.next_layer.saturating_sub(1).max(self.window_z0);
        let slice = d.slice_voxels() as usize;
        let drop = (keep_from - self.window_z0) as usize * slice;
        if drop > 0 {
            self.window.drain(..drop);
            self.window_z0 = keep_from;
        }
        Ok(())
    }

    /// Finishes: every slice must have been pushed.
    pub fn finish(self) -> Result<Isosurface> {
        if self.received != self.dims.z {
            return Err(ProcessError::BadSlab(format!(
                "finished after {} of {} slices",
                self.received, self.dims.z
            )));
        }
        let d = self.dims;
        let empty_reason = self.mesh.is_empty().then_some({
            if d.x < 2 || d.y < 2 || d.z < 2 {
                EmptyReason::NoCells
            } else {
                match self.range {
                    None => EmptyReason::LevelOutsideRange {
                        min: f64::NAN,
                        max: f64::NAN,
                    },
                    Some((lo, hi)) if self.opts.level < lo || self.opts.level >= hi => {
                        EmptyReason::LevelOutsideRange { min: lo, max: hi }
                    }
                    Some(_) => EmptyReason::NoCrossing,
                }
            }
        });
        Ok(Isosurface {
            mesh: self.mesh,
            empty_reason,
        })
    }
}

/// Isopoints: one point per cell that the level crosses, at the mean of the cell's edge
/// crossings, with the outward normal `−∇v / |∇v|` there (interpolated gradient, averaged).
pub fn isopoints<T: Voxel>(vol: &Volume<T>, opts: &IsoOptions) -> Result<Isopoints> {
    check_level(opts.level)?;
    let d = vol.dims();
    let mut points = PointCloud::default();
    if d.x >= 2 && d.y >= 2 && d.z >= 2 {
        let field = GradientField::new(vol, opts.spacing)?;
        let ctx = Ctx {
            field: &field,
            level: opts.level,
            spacing: opts.spacing.to_array(),
            origin: opts.origin,
            nx: d.x as usize,
            ny: d.y as usize,
        };
        let parts: Vec<PointCloud> = (0..d.z - 1)
            .into_par_iter()
            .map(|z| ctx.layer_points(z))
            .collect();
        for p in parts {
            points.append(&p);
        }
    }
    let empty_reason = points
        .is_empty()
        .then(|| empty_reason(vol.data(), d, opts.level));
    Ok(Isopoints {
        points,
        empty_reason,
    })
}

impl<T: Voxel> Ctx<'_, '_, T> {
    fn layer_points(&self, z: u64) -> PointCloud {
        let tab = table();
        let (nx, ny) = (self.nx, self.ny);
        let mut m0 = vec![0u8; nx * ny];
        let mut m1 = vec![0u8; nx * ny];
        self.fill_mask(z, &mut m0);
        self.fill_mask(z + 1, &mut m1);
        let mut out = PointCloud::default();
        for y in 0..ny - 1 {
            for x in 0..nx - 1 {
                let mut case = 0usize;
                for (k, c) in CORNERS.iter().enumerate() {
                    let m = if c[2] == 0 { &m0 } else { &m1 };
                    case |= (m[(y + c[1] as usize) * nx + x + c[0] as usize] as usize) << k;
                }
                if case == 0 || case == 255 {
                    continue;
                }
                let mut pos = [0f32; 3];
                let mut nrm = [0f32; 3];
                let mut k = 0f32;
                let mask = tab.edge_mask[case];
                for (e, &(a, b)) in EDGES.iter().enumerate() {
                    if mask >> e & 1 == 0 {
                        continue;
                    }
                    let (ca, cb) = (CORNERS[a as usize], CORNERS[b as usize]);
                    let axis = (0..3).find(|&k| ca[k] != cb[k]).unwrap_or(0);
                    let p = [x + ca[0] as usize, y + ca[1] as usize, 0];
                    let (vp, vn) = self.vertex([p[0], p[1]], z + ca[2] as u64, axis);
                    for i in 0..3 {
                        pos[i] += vp[i];
                        nrm[i] += vn[i];
                    }
                    k += 1.0;
                }
                let pos = pos.map(|c| c / k);
                let len = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
                if len > 0.0 {
                    nrm = nrm.map(|c| c / len);
                }
                out.positions.push(pos);
                out.normals.push(nrm);
            }
        }
        out
    }
}
