//! Isosurfaces (marching cubes with shared vertices) and isopoints.
//!
//! **Orientation.** The solid is where values exceed the level. Triangles wind counter-clockwise
//! seen from outside the solid; vertex normals are `−∇v / |∇v|` (central differences, interpolated
//! along the edge), so they point outward too. Positions are physical: `origin + (x, y, z) ·
//! spacing`, with voxel centres at integer (x, y, z).
//!
//! **Shared vertices.** Every vertex lies on a grid edge and is created once; its id is its
//! place in the canonical order below, so triangles refer to ids that are known before any vertex
//! is written (no hashing, no per-slice id maps).
//!
//! **Passes** (the shape of flying edges, on bit masks; `extract.rs`). Each part (a run of
//! layers) is first *counted*: its slices become one bit per voxel (inside or not), and
//! crossing x-, y- and z-edges and active cells are found 64 voxels at a time with a few bit
//! operations and counted (triangles from the case table, for active cells only). The counts of
//! all parts give every part its offsets into the preallocated mesh (a prefix sum). The *fill*
//! pass then walks each layer row by row, numbering each row's crossings from running counters
//! and computing its vertices a row at a time (samples and end gradients gathered, then the
//! interpolation and the normals in vectorising loops), writing them and the triangles of the
//! row of cells straight into the part's slices of the mesh. Both passes run in parallel over
//! parts. Compared with `vtkFlyingEdges3D`, which classifies every x-edge into a byte array the
//! size of the volume, the bits are one eighth of a u8 volume and the empty runs of a row cost
//! one word test per 64 voxels.
//!
//! **Order, slabs and threads.** The output is canonical: vertices of slice 0's in-slice edges
//! (row by row, x-edge before y-edge at each voxel), then layer 0's z-edges, then slice 1's
//! in-slice edges, and so on; triangles by layer, then row, then cell. A run over layers `a..b`
//! (a *part*) emits its own vertices in that order and then slice `b`'s in-slice vertices, which
//! belong to the next part: since they come first there too, a reference to them becomes a
//! reference into the next part just by adding the part's global offset. So parts computed on
//! different threads, or from successive slabs of a volume that never fits in memory
//! ([`SlabIsosurfacer`]), concatenate into exactly the one-piece mesh: no cracks, no duplicates.

mod extract;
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
    written_indices: usize,
}

struct Ctx<'f, 'a, T: Voxel> {
    field: &'f GradientField<'a, T>,
    level: f64,
    spacing: [f64; 3],
    origin: [f64; 3],
    nx: usize,
    ny: usize,
    threshold: Threshold<T>,
}

impl<T: Voxel> Ctx<'_, '_, T> {
    fn fill_mask(&self, z: u64, mask: &mut [u8]) {
        let n = self.nx * self.ny;
        let slice = &self.field.slice(z)[..n];
        let mask = &mut mask[..n];
        match self.threshold {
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
        let e = self.field.edge(p[0], p[1], z, axis);
        let (a, b) = (e.a.to_f64(), e.b.to_f64());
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
        let tf = t as f32;
        let (ga, gb) = (e.grad_a, e.grad_b);
        let g = [0, 1, 2].map(|k| ga[k] + tf * (gb[k] - ga[k]));
        // One division for the three components (the normal is within an ulp of g / |g|).
        let inv = 1.0 / (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let n = if inv.is_finite() && inv > 0.0 {
            g.map(|c| -c * inv)
        } else {
            [0.0; 3]
        };
        (pos, n)
    }
}

/// How "inside" (`v > level`, compared in f64) reads in the voxel type itself, so that the
/// mask loop compares native values and vectorises.
#[derive(Clone, Copy)]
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

/// Grows a vector by `n` zeroed elements (a fresh allocation stays lazily zeroed). The new
/// memory is advised to use huge pages: a 256³ mesh of this benchmark is 130 MB of fresh output,
/// and its 4 KiB page faults were a fifth of the extraction's CPU time.
fn grow<T: Copy + Default + bytemuck::Zeroable>(v: &mut Vec<T>, n: usize) {
    if v.is_empty() {
        *v = crate::alloc::zeroed_vec(n);
    } else {
        v.reserve(n);
        crate::alloc::advise_huge_pages(&v.spare_capacity_mut()[..n]);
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
        threshold: inside_threshold(opts.level),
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
    let (counts, bits): (Vec<Counts>, Vec<extract::Bits>) =
        ranges.par_iter().map(|r| ctx.count(r.clone())).unzip();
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
    for ((r, c), b) in ranges.into_iter().zip(&counts).zip(&bits) {
        let (p, rest_p) = std::mem::take(&mut pos).split_at_mut(c.own);
        let (q, rest_n) = std::mem::take(&mut nrm).split_at_mut(c.own);
        let (t, rest_i) = std::mem::take(&mut idx).split_at_mut(3 * c.triangles);
        pos = rest_p;
        nrm = rest_n;
        idx = rest_i;
        jobs.push((
            r,
            b,
            Sink {
                positions: p,
                normals: q,
                indices: t,
                base,
                written_indices: 0,
            },
        ));
        base += c.own as u32;
    }
    jobs.into_par_iter()
        .for_each(|(r, b, mut sink)| ctx.fill(r, b, &mut sink));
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
            threshold: inside_threshold(opts.level),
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

#[cfg(test)]
mod tests {
    use super::tables::{CORNERS, EDGES, table};
    use super::*;

    /// A small deterministic generator (no dependency for a handful of test volumes).
    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        *seed >> 33
    }

    /// Marching cubes the slow way: every cell on its own, its case from the eight corners
    /// compared in f64, each triangle's corners interpolated on the spot (no shared vertices, no
    /// bit masks, no parts, no batches). Returns the triangles in layer, row, cell order as
    /// (position, grid edge: lower voxel and axis) per corner, and the number of distinct
    /// crossing grid edges.
    #[allow(clippy::type_complexity)]
    fn brute_force<T: Voxel>(
        vol: &Volume<T>,
        level: f64,
    ) -> (Vec<[([f32; 3], [u64; 3], usize); 3]>, usize) {
        let d = vol.dims();
        let inside = |x: u64, y: u64, z: u64| vol.get(x, y, z).to_f64() > level;
        let point = |p: [u64; 3], axis: usize| {
            let mut q = p;
            q[axis] += 1;
            let a = vol.get(p[0], p[1], p[2]).to_f64();
            let b = vol.get(q[0], q[1], q[2]).to_f64();
            let mut t = (level - a) / (b - a);
            if !t.is_finite() {
                t = 0.5;
            }
            let t = t.clamp(0.0, 1.0);
            [0, 1, 2].map(|k| (p[k] as f64 + if k == axis { t } else { 0.0 }) as f32)
        };
        let mut tris = Vec::new();
        for z in 0..d.z - 1 {
            for y in 0..d.y - 1 {
                for x in 0..d.x - 1 {
                    let corner = |c: [u8; 3]| [x + c[0] as u64, y + c[1] as u64, z + c[2] as u64];
                    let mut case = 0;
                    for (k, &c) in CORNERS.iter().enumerate() {
                        let p = corner(c);
                        case |= (inside(p[0], p[1], p[2]) as usize) << k;
                    }
                    for tri in table().triangles(case) {
                        tris.push(tri.map(|e| {
                            let (a, b) = EDGES[e as usize];
                            let (ca, cb) = (CORNERS[a as usize], CORNERS[b as usize]);
                            let axis = (0..3).find(|&k| ca[k] != cb[k]).unwrap_or(0);
                            let lo = corner(if ca[axis] < cb[axis] { ca } else { cb });
                            (point(lo, axis), lo, axis)
                        }));
                    }
                }
            }
        }
        let mut edges = 0;
        for z in 0..d.z {
            for y in 0..d.y {
                for x in 0..d.x {
                    let v = inside(x, y, z);
                    edges += (x + 1 < d.x && inside(x + 1, y, z) != v) as usize;
                    edges += (y + 1 < d.y && inside(x, y + 1, z) != v) as usize;
                    edges += (z + 1 < d.z && inside(x, y, z + 1) != v) as usize;
                }
            }
        }
        (tris, edges)
    }

    /// The mesh against [`brute_force`]: the same triangles, vertex positions equal to the
    /// brute force's, normals bit-identical to the one-vertex-at-a-time [`Ctx::vertex`] (the
    /// batched path computes them row by row).
    fn check_against_brute_force<T: Voxel>(vol: &Volume<T>, level: f64) -> usize {
        let opts = IsoOptions::new(level);
        let m = isosurface(vol, &opts).unwrap().mesh;
        let (tris, edges) = brute_force(vol, level);
        let field = GradientField::new(vol, opts.spacing).unwrap();
        let ctx = Ctx {
            field: &field,
            level,
            spacing: opts.spacing.to_array(),
            origin: opts.origin,
            nx: field.nx(),
            ny: field.ny(),
            threshold: inside_threshold(level),
        };
        assert_eq!(
            m.triangle_count(),
            tris.len(),
            "{} level {level}",
            vol.dims()
        );
        for (t, want) in m.indices.chunks_exact(3).zip(&tris) {
            for (&id, &(pos, p, axis)) in t.iter().zip(want) {
                assert_eq!(
                    m.positions[id as usize],
                    pos,
                    "{} level {level}",
                    vol.dims()
                );
                let (p2, n2) = ctx.vertex([p[0] as usize, p[1] as usize], p[2], axis);
                assert_eq!(p2, pos);
                let bits = |v: [f32; 3]| v.map(f32::to_bits);
                assert_eq!(
                    bits(m.normals[id as usize]),
                    bits(n2),
                    "normal at {p:?} {axis}"
                );
            }
        }
        assert_eq!(m.vertex_count(), edges, "one vertex per crossing edge");
        tris.len()
    }

    #[test]
    fn cases_match_brute_force_marching_cubes_on_random_volumes() {
        let mut seed = 7u64;
        let mut total = 0;
        // Rows shorter than, equal to and longer than one 64-bit word, and thin volumes.
        for (nx, ny, nz) in [
            (2, 2, 2),
            (3, 5, 4),
            (7, 2, 9),
            (63, 3, 4),
            (64, 4, 3),
            (65, 5, 4),
            (129, 3, 3),
            (130, 6, 5),
        ] {
            let d = Dims::new(nx, ny, nz);
            let bytes: Vec<u8> = (0..d.voxels())
                .map(|_| (lcg(&mut seed) % 4) as u8)
                .collect();
            let vol = Volume::from_vec(d, bytes).unwrap();
            for level in [0.5, 1.5, 2.5, -1.0, 3.0] {
                total += check_against_brute_force(&vol, level);
            }
            let floats: Vec<f32> = (0..d.voxels())
                .map(|_| (lcg(&mut seed) % 2001) as f32 / 1000.0 - 1.0)
                .collect();
            let vol = Volume::from_vec(d, floats).unwrap();
            total += check_against_brute_force(&vol, 0.0);
            total += check_against_brute_force(&vol, 0.25);
        }
        assert!(
            total > 10_000,
            "the volumes cross the levels ({total} triangles)"
        );
    }

    #[test]
    fn one_and_two_threads_give_identical_meshes() {
        let mut seed = 11u64;
        let d = Dims::new(70, 33, 41);
        let data: Vec<u8> = (0..d.voxels()).map(|_| lcg(&mut seed) as u8).collect();
        let vol = Volume::from_vec(d, data).unwrap();
        let opts = IsoOptions::new(127.5);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| isosurface(&vol, &opts).unwrap().mesh)
        };
        let one = run(1);
        assert!(one.triangle_count() > 10_000);
        for threads in [2, 3] {
            let m = run(threads);
            assert_eq!(m.indices, one.indices, "{threads} threads");
            let bits = |v: &[[f32; 3]]| v.iter().flatten().map(|c| c.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&m.positions),
                bits(&one.positions),
                "{threads} threads"
            );
            assert_eq!(bits(&m.normals), bits(&one.normals), "{threads} threads");
        }
    }
}
