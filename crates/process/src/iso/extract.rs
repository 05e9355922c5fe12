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

    /// In-slice edge vertices of slice `z`, in canonical order (row by row, x-edge before
    /// y-edge at each voxel); ghosts are numbered only.
    fn slice_vertices(&self, z: u64, s: &[u64], ids: &mut EdgeIds, sink: &mut Sink, ghost: bool) {
        let (nx, ny, wpr) = (self.nx, self.ny, self.words_per_row());
        for y in 0..ny {
            let r = &s[y * wpr..(y + 1) * wpr];
            let below = (y + 1 < ny).then(|| &s[(y + 1) * wpr..(y + 2) * wpr]);
            for w in 0..wpr {
                let xc = (r[w] ^ shifted(r, w)) & self.valid(w);
                let yc = below.map_or(0, |q| r[w] ^ q[w]);
                for_bits(xc | yc, w, |x, b| {
                    let i = y * nx + x;
                    if xc >> b & 1 != 0 {
                        ids.x[i] = if ghost {
                            sink.ghost()
                        } else {
                            let (p, n) = self.vertex([x, y], z, 0);
                            sink.push(p, n)
                        };
                    }
                    if yc >> b & 1 != 0 {
                        ids.y[i] = if ghost {
                            sink.ghost()
                        } else {
                            let (p, n) = self.vertex([x, y], z, 1);
                            sink.push(p, n)
                        };
                    }
                });
            }
        }
    }

    /// Vertical edge vertices between slices `z` and `z + 1`.
    fn z_vertices(&self, z: u64, s0: &[u64], s1: &[u64], zid: &mut [u32], sink: &mut Sink) {
        let (nx, wpr) = (self.nx, self.words_per_row());
        for y in 0..self.ny {
            for w in 0..wpr {
                let i = y * wpr + w;
                for_bits(s0[i] ^ s1[i], w, |x, _| {
                    let (p, n) = self.vertex([x, y], z, 2);
                    zid[y * nx + x] = sink.push(p, n);
                });
            }
        }
    }

    /// Triangles of the layer between slices `z` and `z + 1`.
    fn cells(&self, bits: (&[u64], &[u64]), ids: (&EdgeIds, &EdgeIds, &[u32]), sink: &mut Sink) {
        let nx = self.nx;
        let tab = table();
        let (lo, hi, zid) = ids;
        let arrays: [&[u32]; 5] = [&lo.x, &lo.y, &hi.x, &hi.y, zid];
        let edge_off: [(usize, usize); 12] = EDGE_SRC.map(|(a, dx, dy)| (a, dy * nx + dx));
        let out = &mut *sink.indices;
        let mut w = sink.written_indices;
        for y in 0..self.ny - 1 {
            self.active_cells(&self.cell_rows(bits.0, bits.1, y), |x, case| {
                let base = y * nx + x;
                for tri in tab.triangles(case) {
                    for (k, &e) in tri.iter().enumerate() {
                        let (arr, o) = edge_off[e as usize];
                        out[w + k] = arrays[arr][base + o];
                    }
                    w += 3;
                }
            });
        }
        sink.written_indices = w;
    }

    /// Fill pass over `layers`, from the counting pass's bits, writing into `sink`.
    pub(super) fn fill(&self, layers: Range<u64>, bits: &Bits, sink: &mut Sink) {
        if layers.is_empty() {
            return;
        }
        let n = self.nx * self.ny;
        let total_z = self.field.total_z();
        let mut cur = EdgeIds::new(n);
        let mut nxt = EdgeIds::new(n);
        let mut zid = vec![NONE; n];
        self.slice_vertices(
            layers.start,
            bits.slice(layers.start),
            &mut cur,
            sink,
            false,
        );
        for z in layers.clone() {
            let (s0, s1) = (bits.slice(z), bits.slice(z + 1));
            self.z_vertices(z, s0, s1, &mut zid, sink);
            let ghost = z + 1 == layers.end && z + 2 != total_z;
            self.slice_vertices(z + 1, s1, &mut nxt, sink, ghost);
            self.cells((s0, s1), (&cur, &nxt, &zid), sink);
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

/// Vertex ids of the crossing in-slice edges of one slice, by voxel (only crossing edges are
/// ever read, so stale ids elsewhere do no harm).
struct EdgeIds {
    x: Vec<u32>,
    y: Vec<u32>,
}

impl EdgeIds {
    fn new(n: usize) -> Self {
        EdgeIds {
            x: vec![NONE; n],
            y: vec![NONE; n],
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
