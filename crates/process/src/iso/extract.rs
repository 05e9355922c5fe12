//! The two passes of one part (layers `a..b`) on bit masks of the inside voxels.
//!
//! Every slice of the part is first turned into one bit per voxel (row `y` is `words_per_row`
//! `u64` words, bit `x % 64` of word `x / 64`; bits past the row's end are 0). On those words
//! everything the passes ask is a few bit operations per 64 voxels: the x-edges that cross are
//! `r ^ (r >> 1)`, the y-edges `r ^ r_next_row`, the z-edges `r ^ r_next_slice`, each counted with
//! `count_ones`; a cell is *active* (some corner differs) where the OR of its eight corner words
//! is set and their AND is not. The passes then visit only the set bits, i.e. the crossing edges
//! and the active cells, never the empty space in between (flying edges gets the same effect by
//! trimming each row to the extent of its crossings).
//!
//! The counting pass keeps the part's bits, so the fill pass reads the samples only where it
//! interpolates a vertex.

use super::tables::table;
use super::{Counts, Ctx, NONE, Sink};
use crate::gradient::GradientField;
use std::ops::Range;
use voltile_core::Voxel;

/// Bytes 0/1 of a little-endian word → their 8 bits (bit `k` = byte `k`). No carries: the
/// product of byte `i` with the constant's byte `j` (= 2^(7 − j)) lands on bit 8(i + j) + 7 − j,
/// which is bit 56 + i of the top byte exactly when i + j = 7, and distinct bits below it otherwise.
const PACK: u64 = 0x0102_0408_1020_4080;

/// Inside bits of slices `z0 .. z0 + n` of a part.
pub(super) struct Bits {
    z0: u64,
    /// Words per slice.
    slice_words: usize,
    words: Vec<u64>,
}

impl Bits {
    #[inline(always)]
    fn slice(&self, z: u64) -> &[u64] {
        let s = (z - self.z0) as usize * self.slice_words;
        &self.words[s..s + self.slice_words]
    }
}

/// Word `w` of a row shifted down by one voxel: bit `x` = voxel `x + 1`.
#[inline(always)]
fn shifted(r: &[u64], w: usize) -> u64 {
    r[w] >> 1 | r.get(w + 1).map_or(0, |n| n << 63)
}

/// Iterates the set bits of `m`, lowest first, as `64 * w + bit`.
#[inline(always)]
fn for_bits(mut m: u64, w: usize, mut f: impl FnMut(usize, u32)) {
    while m != 0 {
        let b = m.trailing_zeros();
        m &= m - 1;
        f(64 * w + b as usize, b);
    }
}

/// The four corner rows of a row of cells: (slice z, row y), (z, y + 1), (z + 1, y), (z + 1, y + 1).
struct CellRows<'a> {
    a0: &'a [u64],
    a1: &'a [u64],
    b0: &'a [u64],
    b1: &'a [u64],
}

impl<T: Voxel> Ctx<'_, '_, T> {
    fn words_per_row(&self) -> usize {
        self.nx.div_ceil(64)
    }

    /// Word `w` of the mask of valid x-edges and cells (x < nx − 1).
    #[inline(always)]
    fn valid(&self, w: usize) -> u64 {
        let cells = self.nx - 1;
        let lo = 64 * w;
        if lo + 64 <= cells {
            !0
        } else if lo >= cells {
            0
        } else {
            (1u64 << (cells - lo)) - 1
        }
    }

    /// The inside bits of one row of samples.
    fn row_bits(&self, row: &[T], out: &mut [u64]) {
        match self.threshold {
            super::Threshold::Above(thr) => {
                for (w, chunk) in out.iter_mut().zip(row.chunks(64)) {
                    let mut bytes = [0u8; 64];
                    for (m, &v) in bytes.iter_mut().zip(chunk) {
                        *m = (v > thr) as u8;
                    }
                    let mut word = 0u64;
                    for (k, q) in bytes.chunks_exact(8).enumerate() {
                        let q = <[u8; 8]>::try_from(q).map_or(0, u64::from_le_bytes);
                        word |= (q.wrapping_mul(PACK) >> 56) << (8 * k);
                    }
                    *w = word;
                }
            }
            super::Threshold::All => {
                for (w, o) in out.iter_mut().enumerate() {
                    let left = self.nx - 64 * w;
                    *o = if left >= 64 { !0 } else { (1u64 << left) - 1 };
                }
            }
            super::Threshold::None => out.fill(0),
        }
    }

    /// Bits of slices `zs`.
    fn bits(&self, zs: Range<u64>) -> Bits {
        let wpr = self.words_per_row();
        let slice_words = wpr * self.ny;
        let mut words = vec![0u64; slice_words * (zs.end - zs.start) as usize];
        for (k, s) in words.chunks_exact_mut(slice_words).enumerate() {
            let z = zs.start + k as u64;
            for (y, r) in s.chunks_exact_mut(wpr).enumerate() {
                self.row_bits(self.field.row(y, z), r);
            }
        }
        Bits {
            z0: zs.start,
            slice_words,
            words,
        }
    }

    /// Crossing in-slice (x and y) edges of a slice.
    fn count_slice(&self, s: &[u64]) -> usize {
        let wpr = self.words_per_row();
        let mut n = 0usize;
        for y in 0..self.ny {
            let r = &s[y * wpr..(y + 1) * wpr];
            for w in 0..wpr {
                n += ((r[w] ^ shifted(r, w)) & self.valid(w)).count_ones() as usize;
            }
            if y + 1 < self.ny {
                let q = &s[(y + 1) * wpr..(y + 2) * wpr];
                n += r
                    .iter()
                    .zip(q)
                    .map(|(a, b)| (a ^ b).count_ones() as usize)
                    .sum::<usize>();
            }
        }
        n
    }

    /// Calls `f(x, case)` for every active cell of a row of cells, in x order.
    #[inline(always)]
    fn active_cells(&self, c: &CellRows, mut f: impl FnMut(usize, usize)) {
        for w in 0..self.words_per_row() {
            let (p0, p1, q0, q1) = (c.a0[w], c.a1[w], c.b0[w], c.b1[w]);
            let (p0s, p1s) = (shifted(c.a0, w), shifted(c.a1, w));
            let (q0s, q1s) = (shifted(c.b0, w), shifted(c.b1, w));
            let any = p0 | p0s | p1 | p1s | q0 | q0s | q1 | q1s;
            let all = p0 & p0s & p1 & p1s & q0 & q0s & q1 & q1s;
            for_bits(any & !all & self.valid(w), w, |x, b| {
                // Corner order c0..c7 of the case tables.
                let case = (p0 >> b & 1)
                    | (p0s >> b & 1) << 1
                    | (p1s >> b & 1) << 2
                    | (p1 >> b & 1) << 3
                    | (q0 >> b & 1) << 4
                    | (q0s >> b & 1) << 5
                    | (q1s >> b & 1) << 6
                    | (q1 >> b & 1) << 7;
                f(x, case as usize);
            });
        }
    }

    fn cell_rows<'b>(&self, s0: &'b [u64], s1: &'b [u64], y: usize) -> CellRows<'b> {
        let wpr = self.words_per_row();
        CellRows {
            a0: &s0[y * wpr..(y + 1) * wpr],
            a1: &s0[(y + 1) * wpr..(y + 2) * wpr],
            b0: &s1[y * wpr..(y + 1) * wpr],
            b1: &s1[(y + 1) * wpr..(y + 2) * wpr],
        }
    }

    /// Counting pass over `layers` (layer `z` lies between slices `z` and `z + 1`); returns the
    /// part's sizes and its bits, which the fill pass reuses.
    pub(super) fn count(&self, layers: Range<u64>) -> (Counts, Bits) {
        let mut c = Counts::default();
        if layers.is_empty() {
            return (
                c,
                Bits {
                    z0: layers.start,
                    slice_words: 0,
                    words: Vec::new(),
                },
            );
        }
        let bits = self.bits(layers.start..layers.end + 1);
        let total_z = self.field.total_z();
        let ntri = &table().start;
        c.own += self.count_slice(bits.slice(layers.start));
        for z in layers.clone() {
            let (s0, s1) = (bits.slice(z), bits.slice(z + 1));
            c.own += s0
                .iter()
                .zip(s1)
                .map(|(a, b)| (a ^ b).count_ones() as usize)
                .sum::<usize>();
            if z + 1 < layers.end || z + 2 == total_z {
                c.own += self.count_slice(s1);
            }
            for y in 0..self.ny - 1 {
                self.active_cells(&self.cell_rows(s0, s1, y), |_, case| {
                    c.triangles += (ntri[case + 1] - ntri[case]) as usize;
                });
            }
        }
        (c, bits)
    }

    /// Numbers the crossing in-slice edges of row `y` of slice `z` from `*next` on, in
    /// canonical order (x-edge before y-edge at each voxel), into `ids.x` / `ids.y` by voxel;
    /// with `WRITE`, also computes their vertices and writes them into the sink. (A constant,
    /// not a run-time flag: the numbering-only copy then has no vertex code in its loop; the
    /// run-time choice measured 5 % slower.)
    fn in_slice_row<const WRITE: bool>(
        &self,
        (z, y): (u64, usize),
        s: &[u64],
        (ids, next): (&mut RowIds, &mut u32),
        (batch, sink): (&mut Batch, &mut Sink),
    ) {
        let wpr = self.words_per_row();
        let r = &s[y * wpr..(y + 1) * wpr];
        let below = (y + 1 < self.ny).then(|| &s[(y + 1) * wpr..(y + 2) * wpr]);
        let first = *next;
        batch.clear();
        for w in 0..wpr {
            let xc = (r[w] ^ shifted(r, w)) & self.valid(w);
            let yc = below.map_or(0, |q| r[w] ^ q[w]);
            for_bits(xc | yc, w, |x, b| {
                if xc >> b & 1 != 0 {
                    ids.x[x] = *next;
                    *next += 1;
                    if WRITE {
                        batch.push(self.field, (x, y, z), 0);
                    }
                }
                if yc >> b & 1 != 0 {
                    ids.y[x] = *next;
                    *next += 1;
                    if WRITE {
                        batch.push(self.field, (x, y, z), 1);
                    }
                }
            });
        }
        if WRITE {
            batch.write(self, (y, z), first, sink);
        }
    }

    /// Numbers and writes the vertical edge vertices of row `y` between slices `z` and `z + 1`.
    fn z_row(
        &self,
        (z, y): (u64, usize),
        s: (&[u64], &[u64]),
        ids: &mut [u32],
        next: &mut u32,
        (batch, sink): (&mut Batch, &mut Sink),
    ) {
        let wpr = self.words_per_row();
        let first = *next;
        batch.clear();
        for w in 0..wpr {
            let i = y * wpr + w;
            for_bits(s.0[i] ^ s.1[i], w, |x, _| {
                ids[x] = *next;
                *next += 1;
                batch.push(self.field, (x, y, z), 2);
            });
        }
        batch.write(self, (y, z), first, sink);
    }

    /// Triangles of cell row `y` of the layer between slices `z` and `z + 1`, from the ids of
    /// rows `y` (`r0`) and `y + 1` (`r1`).
    fn cell_row(
        &self,
        bits: (&[u64], &[u64]),
        y: usize,
        r0: &LayerRow,
        r1: &LayerRow,
        sink: &mut Sink,
    ) {
        let tab = table();
        let arrays: [&[u32]; 8] = [
            &r0.lo.x, &r1.lo.x, &r0.lo.y, &r0.hi.x, &r1.hi.x, &r0.hi.y, &r0.z, &r1.z,
        ];
        let out = &mut *sink.indices;
        let mut w = sink.written_indices;
        self.active_cells(&self.cell_rows(bits.0, bits.1, y), |x, case| {
            for tri in tab.triangles(case) {
                for (k, &e) in tri.iter().enumerate() {
                    let (a, dx) = EDGE_SRC[e as usize];
                    out[w + k] = arrays[a as usize][x + dx as usize];
                }
                w += 3;
            }
        });
        sink.written_indices = w;
    }

    /// Fill pass over `layers`, from the counting pass's bits, writing into `sink`.
    ///
    /// Vertex ids follow the canonical order (slice `a`'s in-slice edges, layer `a`'s z-edges,
    /// slice `a + 1`'s in-slice edges, …), but the pass walks each layer row by row: three
    /// running counters (the lower slice's, the layer's z-edges', the upper slice's) number the
    /// crossings of each row as it goes, and every vertex is written at its id. So the ids a
    /// row of cells needs are in two rows' buffers, never in slice-sized arrays, and each row
    /// of samples is read while it is in cache. The lower slice's ids are numbered again
    /// (cheaply, from its bits) rather than kept from the layer before.
    pub(super) fn fill(&self, layers: Range<u64>, bits: &Bits, sink: &mut Sink) {
        if layers.is_empty() {
            return;
        }
        let (nx, ny) = (self.nx, self.ny);
        let total_z = self.field.total_z();
        let mut rows = [LayerRow::new(nx), LayerRow::new(nx)];
        let mut batch = Batch::new(2 * nx);
        // The lower slice's first id and size.
        let mut lo_base = sink.base;
        let mut lo_count = self.count_slice(bits.slice(layers.start)) as u32;
        for z in layers.clone() {
            let (s0, s1) = (bits.slice(z), bits.slice(z + 1));
            let z_base = lo_base + lo_count;
            let z_count: u32 = s0.iter().zip(s1).map(|(a, b)| (a ^ b).count_ones()).sum();
            let hi_base = z_base + z_count;
            let ghost = z + 1 == layers.end && z + 2 != total_z;
            let (mut lo_next, mut z_next, mut hi_next) = (lo_base, z_base, hi_base);
            for y in 0..ny {
                let row = &mut rows[y & 1];
                let lo = (&mut row.lo, &mut lo_next);
                if z == layers.start {
                    self.in_slice_row::<true>((z, y), s0, lo, (&mut batch, sink));
                } else {
                    self.in_slice_row::<false>((z, y), s0, lo, (&mut batch, sink));
                }
                let z_out = (&mut batch, &mut *sink);
                self.z_row((z, y), (s0, s1), &mut row.z, &mut z_next, z_out);
                let hi = (&mut row.hi, &mut hi_next);
                if ghost {
                    self.in_slice_row::<false>((z + 1, y), s1, hi, (&mut batch, sink));
                } else {
                    self.in_slice_row::<true>((z + 1, y), s1, hi, (&mut batch, sink));
                }
                if y >= 1 {
                    let (r0, r1) = if y & 1 == 1 {
                        (&rows[0], &rows[1])
                    } else {
                        (&rows[1], &rows[0])
                    };
                    self.cell_row((s0, s1), y - 1, r0, r1, sink);
                }
            }
            debug_assert_eq!((lo_next, z_next), (z_base, hi_base));
            lo_base = hi_base;
            lo_count = hi_next - hi_base;
        }
        debug_assert_eq!(
            sink.written_indices,
            sink.indices.len(),
            "count and fill passes agree"
        );
    }
}

/// Vertex ids of one row's crossing in-slice edges, by voxel (only crossing edges are ever
/// read, so stale ids elsewhere do no harm).
struct RowIds {
    x: Vec<u32>,
    y: Vec<u32>,
}

/// The ids of one row of a layer: its lower slice's, its upper slice's and its z-edges.
struct LayerRow {
    lo: RowIds,
    hi: RowIds,
    z: Vec<u32>,
}

impl LayerRow {
    fn new(nx: usize) -> Self {
        let ids = || RowIds {
            x: vec![NONE; nx],
            y: vec![NONE; nx],
        };
        LayerRow {
            lo: ids(),
            hi: ids(),
            z: vec![NONE; nx],
        }
    }
}

/// Where each cube edge's id is, relative to the cell's corner c0: (array of
/// [`Ctx::cell_row`]'s eight — lower slice x-edges of rows y and y + 1, its y-edges of row y,
/// the same three for the upper slice, z-edges of rows y and y + 1 — and dx).
const EDGE_SRC: [(u8, u8); 12] = [
    (0, 0),
    (2, 1),
    (1, 0),
    (2, 0),
    (3, 0),
    (5, 1),
    (4, 0),
    (5, 0),
    (6, 0),
    (6, 1),
    (7, 1),
    (7, 0),
];

/// The vertices of one row of one stream (consecutive ids), computed in three steps: gather
/// the edge's samples and end gradients (scalar loads), then the interpolation parameters and
/// the normals in loops over the whole row, which vectorise (one vertex at a time, the
/// divide → square root → divide chain of each vertex was its cost), then the positions,
/// written with the normals at their ids. The arithmetic is [`Ctx::vertex`]'s, operation for
/// operation, so the results are the same bits.
pub(super) struct Batch {
    len: usize,
    x: Vec<u32>,
    axis: Vec<u8>,
    a: Vec<f64>,
    b: Vec<f64>,
    t: Vec<f64>,
    /// Gradient components at the edge's two ends: a.x, a.y, a.z, b.x, b.y, b.z.
    g: [Vec<f32>; 6],
    n: [Vec<f32>; 3],
}

impl Batch {
    fn new(cap: usize) -> Self {
        Batch {
            len: 0,
            x: vec![0; cap],
            axis: vec![0; cap],
            a: vec![0.0; cap],
            b: vec![0.0; cap],
            t: vec![0.0; cap],
            g: std::array::from_fn(|_| vec![0.0; cap]),
            n: std::array::from_fn(|_| vec![0.0; cap]),
        }
    }

    fn clear(&mut self) {
        self.len = 0;
    }

    #[inline(always)]
    fn push<T: Voxel>(
        &mut self,
        field: &GradientField<T>,
        (x, y, z): (usize, usize, u64),
        axis: usize,
    ) {
        let i = self.len;
        let e = field.edge(x, y, z, axis);
        self.x[i] = x as u32;
        self.axis[i] = axis as u8;
        self.a[i] = e.a.to_f64();
        self.b[i] = e.b.to_f64();
        for k in 0..3 {
            self.g[k][i] = e.grad_a[k];
            self.g[3 + k][i] = e.grad_b[k];
        }
        self.len = i + 1;
    }

    /// Computes the batch's vertices and writes them at ids `first ..`.
    fn write<T: Voxel>(&mut self, ctx: &Ctx<T>, (y, z): (usize, u64), first: u32, sink: &mut Sink) {
        let n = self.len;
        if n == 0 {
            return;
        }
        let level = ctx.level;
        let t = &mut self.t[..n];
        for ((t, &a), &b) in t.iter_mut().zip(&self.a[..n]).zip(&self.b[..n]) {
            let v = (level - a) / (b - a);
            let v = if v.is_finite() { v } else { 0.5 };
            *t = v.clamp(0.0, 1.0);
        }
        let [ax, ay, az, bx, by, bz] = &self.g;
        let [nx, ny, nz] = &mut self.n;
        let (nx, ny, nz) = (&mut nx[..n], &mut ny[..n], &mut nz[..n]);
        for i in 0..n {
            let tf = t[i] as f32;
            let gx = ax[i] + tf * (bx[i] - ax[i]);
            let gy = ay[i] + tf * (by[i] - ay[i]);
            let gz = az[i] + tf * (bz[i] - az[i]);
            let inv = 1.0 / (gx * gx + gy * gy + gz * gz).sqrt();
            let ok = inv.is_finite() && inv > 0.0;
            nx[i] = if ok { -gx * inv } else { 0.0 };
            ny[i] = if ok { -gy * inv } else { 0.0 };
            nz[i] = if ok { -gz * inv } else { 0.0 };
        }
        let start = (first - sink.base) as usize;
        let pos = &mut sink.positions[start..start + n];
        let nrm = &mut sink.normals[start..start + n];
        let (o, sp) = (ctx.origin, ctx.spacing);
        let (yf, zf) = (y as f64, z as f64);
        for i in 0..n {
            let (t, axis) = (t[i], self.axis[i]);
            let c = [
                self.x[i] as f64 + if axis == 0 { t } else { 0.0 },
                yf + if axis == 1 { t } else { 0.0 },
                zf + if axis == 2 { t } else { 0.0 },
            ];
            pos[i] = [0, 1, 2].map(|k| (o[k] + c[k] * sp[k]) as f32);
            nrm[i] = [nx[i], ny[i], nz[i]];
        }
    }
}
