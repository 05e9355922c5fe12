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

/// The output of one part (layers `a..b`).
#[derive(Debug, Default)]
struct Part {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    indices: Vec<u32>,
    /// Vertices this part owns (the rest are the next part's first vertices).
    own: usize,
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

impl<T: Voxel> Ctx<'_, '_, T> {
    #[inline(always)]
    fn inside(&self, v: T) -> u8 {
        (v.to_f64() > self.level) as u8
    }

    fn fill_mask(&self, z: u64, mask: &mut [u8]) {
        for y in 0..self.ny {
            let row = self.field.row(y, z);
            for (m, &v) in mask[y * self.nx..(y + 1) * self.nx].iter_mut().zip(row) {
                *m = self.inside(v);
            }
        }
    }

    /// Adds the vertex on the edge from voxel `p` to `p + unit(axis)`.
    #[inline]
    fn vertex(&self, part: &mut Part, p: [usize; 3], z: u64, axis: usize) -> u32 {
        let f = self.field;
        let mut q = p;
        q[axis] += 1;
        let zq = if axis == 2 { z + 1 } else { z };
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
        let ga = f.grad_at(p[0], p[1], z);
        let gb = f.grad_at(q[0], q[1], zq);
        let tf = t as f32;
        let g = [0, 1, 2].map(|k| ga[k] + tf * (gb[k] - ga[k]));
        let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let n = if len > 0.0 && len.is_finite() {
            g.map(|c| -c / len)
        } else {
            [0.0; 3]
        };
        part.positions.push(pos);
        part.normals.push(n);
        (part.positions.len() - 1) as u32
    }

    /// In-slice (x and y) edge vertices of slice `z`, in canonical order.
    fn slice_vertices(&self, z: u64, s: &mut SliceIds, part: &mut Part) {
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
                    s.xid[y * nx + x] = self.vertex(part, [x, y, 0], z, 0);
                }
                if let Some(b) = below
                    && b[x] != m
                {
                    s.yid[y * nx + x] = self.vertex(part, [x, y, 0], z, 1);
                }
            }
        }
    }

    /// Vertical edge vertices between slices `z` and `z + 1`.
    fn z_vertices(&self, z: u64, m0: &[u8], m1: &[u8], zid: &mut [u32], part: &mut Part) {
        let nx = self.nx;
        for (i, (&a, &b)) in m0.iter().zip(m1).enumerate() {
            if a != b {
                zid[i] = self.vertex(part, [i % nx, i / nx, 0], z, 2);
            }
        }
    }

    fn cells(&self, s0: &SliceIds, s1: &SliceIds, zid: &[u32], cases: &mut [u8], part: &mut Part) {
        let (nx, ny) = (self.nx, self.ny);
        let tab = table();
        let ids: [&[u32]; 5] = [&s0.xid, &s0.yid, &s1.xid, &s1.yid, zid];
        // (id array, dx, dy) of each edge relative to the cell's corner c0.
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
        let edge_off: [(usize, usize); 12] = EDGE_SRC.map(|(a, dx, dy)| (a, dy * nx + dx));
        for y in 0..ny - 1 {
            let (a0, a1) = (
                &s0.mask[y * nx..(y + 1) * nx],
                &s0.mask[(y + 1) * nx..(y + 2) * nx],
            );
            let (b0, b1) = (
                &s1.mask[y * nx..(y + 1) * nx],
                &s1.mask[(y + 1) * nx..(y + 2) * nx],
            );
            let cases = &mut cases[..nx - 1];
            for (x, c) in cases.iter_mut().enumerate() {
                *c = a0[x]
                    | a0[x + 1] << 1
                    | a1[x + 1] << 2
                    | a1[x] << 3
                    | b0[x] << 4
                    | b0[x + 1] << 5
                    | b1[x + 1] << 6
                    | b1[x] << 7;
            }
            for (x, &c) in cases.iter().enumerate() {
                if c == 0 || c == 255 {
                    continue;
                }
                let base = y * nx + x;
                for tri in tab.triangles(c as usize) {
                    for &e in tri {
                        let (arr, o) = edge_off[e as usize];
                        part.indices.push(ids[arr][base + o]);
                    }
                }
            }
        }
    }

    /// Extracts layers `layers` (layer `z` lies between slices `z` and `z + 1`).
    fn part(&self, layers: Range<u64>) -> Part {
        let mut part = Part::default();
        let n = self.nx * self.ny;
        let total_z = self.field.total_z();
        let mut cur = SliceIds::new(n);
        let mut nxt = SliceIds::new(n);
        let mut zid = vec![NONE; n];
        let mut cases = vec![0u8; self.nx];
        if layers.is_empty() {
            return part;
        }
        self.fill_mask(layers.start, &mut cur.mask);
        self.slice_vertices(layers.start, &mut cur, &mut part);
        for z in layers.clone() {
            self.fill_mask(z + 1, &mut nxt.mask);
            self.z_vertices(z, &cur.mask, &nxt.mask, &mut zid, &mut part);
            if z + 1 == layers.end {
                part.own = if z + 2 == total_z {
                    usize::MAX
                } else {
                    part.positions.len()
                };
            }
            self.slice_vertices(z + 1, &mut nxt, &mut part);
            self.cells(&cur, &nxt, &zid, &mut cases, &mut part);
            std::mem::swap(&mut cur, &mut nxt);
        }
        if part.own == usize::MAX {
            part.own = part.positions.len();
        }
        part
    }
}

/// Appends parts (consecutive, in order) to a mesh.
fn append_parts(mesh: &mut Mesh, parts: Vec<Part>) {
    let own: usize = parts.iter().map(|p| p.own).sum();
    let idx: usize = parts.iter().map(|p| p.indices.len()).sum();
    mesh.positions.reserve(own);
    mesh.normals.reserve(own);
    mesh.indices.reserve(idx);
    for p in parts {
        let base = mesh.positions.len() as u32;
        mesh.positions.extend_from_slice(&p.positions[..p.own]);
        mesh.normals.extend_from_slice(&p.normals[..p.own]);
        mesh.indices.extend(p.indices.iter().map(|&i| i + base));
    }
}

/// Extracts `layers` of `field`, split over threads, appending to `mesh`.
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
    let parts: Vec<Part> = ranges.into_par_iter().map(|r| ctx.part(r)).collect();
    append_parts(mesh, parts);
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
        if slab.is_empty() || slab.len() % slice != 0 {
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
        let empty_reason = self.mesh.is_empty().then(|| {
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
        let mut scratch = Part::default();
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
                scratch.positions.clear();
                scratch.normals.clear();
                let mask = tab.edge_mask[case];
                for (e, &(a, b)) in EDGES.iter().enumerate() {
                    if mask >> e & 1 == 0 {
                        continue;
                    }
                    let (ca, cb) = (CORNERS[a as usize], CORNERS[b as usize]);
                    let axis = (0..3).find(|&k| ca[k] != cb[k]).unwrap_or(0);
                    let p = [x + ca[0] as usize, y + ca[1] as usize, 0];
                    self.vertex(&mut scratch, p, z + ca[2] as u64, axis);
                }
                let k = scratch.positions.len() as f32;
                let mut pos = [0f32; 3];
                let mut nrm = [0f32; 3];
                for (p, n) in scratch.positions.iter().zip(&scratch.normals) {
                    for i in 0..3 {
                        pos[i] += p[i] / k;
                        nrm[i] += n[i];
                    }
                }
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
