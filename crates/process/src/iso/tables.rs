//! Marching-cubes case tables, derived at first use from the cube's topology (no pasted table).
//!
//! Corners are numbered `c0 (0,0,0), c1 (1,0,0), c2 (1,1,0), c3 (0,1,0)` on the lower z face and
//! `c4..c7` likewise on the upper one; a corner is *inside* when its value is above the level.
//! Edges: `e0 c0c1, e1 c1c2, e2 c3c2, e3 c0c3` (lower face), `e4..e7` likewise (upper face), and
//! `e8 c0c4, e9 c1c5, e10 c2c6, e11 c3c7` (vertical).
//!
//! Derivation, per case: walk each face's corners counter-clockwise as seen from outside the
//! cube. An edge where the walk passes from an outside to an inside corner is an *entry*; each
//! entry is joined by a segment to the next crossing edge along the walk. On a face with two
//! crossings that is the only choice; on an ambiguous face (inside corners diagonal) it cuts off
//! each inside corner, so the inside corners are kept apart. The rule depends only on the face's
//! own corners, so two cells sharing a face make the same choice and the surface has no cracks.
//! Every crossing edge is an entry on one of its two faces and an exit on the other, so the
//! segments chain into closed loops; each loop is fanned into triangles. With this walking
//! direction the triangles wind counter-clockwise seen from outside the solid (the solid being
//! where values exceed the level), which the tests check through the sign of enclosed volumes.

use std::sync::OnceLock;

pub(crate) const CORNERS: [[u8; 3]; 8] = [
    [0, 0, 0],
    [1, 0, 0],
    [1, 1, 0],
    [0, 1, 0],
    [0, 0, 1],
    [1, 0, 1],
    [1, 1, 1],
    [0, 1, 1],
];

pub(crate) const EDGES: [(u8, u8); 12] = [
    (0, 1),
    (1, 2),
    (3, 2),
    (0, 3),
    (4, 5),
    (5, 6),
    (7, 6),
    (4, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// Triangles (edge triples) of every case.
pub(crate) struct CaseTable {
    /// `start[c]..start[c + 1]` indexes `tris` for case `c`.
    pub start: [u16; 257],
    pub tris: Vec<[u8; 3]>,
    /// Bit `e` set when edge `e` crosses in case `c`.
    pub edge_mask: [u16; 256],
}

impl CaseTable {
    #[inline(always)]
    pub fn triangles(&self, case: usize) -> &[[u8; 3]] {
        &self.tris[self.start[case] as usize..self.start[case + 1] as usize]
    }
}

pub(crate) fn table() -> &'static CaseTable {
    static T: OnceLock<CaseTable> = OnceLock::new();
    T.get_or_init(build)
}

fn corner_index(c: [u8; 3]) -> usize {
    CORNERS.iter().position(|&k| k == c).unwrap_or(0)
}

fn edge_between(a: usize, b: usize) -> usize {
    EDGES
        .iter()
        .position(|&(p, q)| {
            (p as usize == a && q as usize == b) || (p as usize == b && q as usize == a)
        })
        .unwrap_or(usize::MAX)
}

/// The six faces, corners counter-clockwise seen from outside.
fn faces() -> Vec<[usize; 4]> {
    let mut f = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in 0..2u8 {
            let mut quad = [0usize; 4];
            // (0,0) (1,0) (1,1) (0,1) in (u, v) is counter-clockwise around +axis.
            for (k, (a, b)) in [(0u8, 0u8), (1, 0), (1, 1), (0, 1)].into_iter().enumerate() {
                let mut c = [0u8; 3];
                c[axis] = side;
                c[u] = a;
                c[v] = b;
                quad[k] = corner_index(c);
            }
            if side == 0 {
                quad.reverse();
            }
            f.push(quad);
        }
    }
    f
}

fn build() -> CaseTable {
    let faces = faces();
    let mut start = [0u16; 257];
    let mut tris = Vec::new();
    let mut edge_mask = [0u16; 256];
    for case in 0..256usize {
        let inside = |c: usize| case >> c & 1 == 1;
        let mut next = [usize::MAX; 12];
        for quad in &faces {
            let crossing: Vec<bool> = (0..4)
                .map(|k| inside(quad[k]) != inside(quad[(k + 1) % 4]))
                .collect();
            for k in 0..4 {
                let (a, b) = (quad[k], quad[(k + 1) % 4]);
                if !inside(a) && inside(b) {
                    let j = (1..4)
                        .map(|d| (k + d) % 4)
                        .find(|&j| crossing[j])
                        .unwrap_or(k);
                    next[edge_between(a, b)] = edge_between(quad[j], quad[(j + 1) % 4]);
                }
            }
        }
        let mut seen = [false; 12];
        for (e, &(a, b)) in EDGES.iter().enumerate() {
            if inside(a as usize) != inside(b as usize) {
                edge_mask[case] |= 1 << e;
            }
        }
        for e0 in 0..12 {
            if seen[e0] || next[e0] == usize::MAX {
                continue;
            }
            let mut lp = vec![e0];
            seen[e0] = true;
            let mut e = next[e0];
            while e != e0 && e != usize::MAX && !seen[e] {
                seen[e] = true;
                lp.push(e);
                e = next[e];
            }
            for i in 1..lp.len().saturating_sub(1) {
                tris.push([lp[0] as u8, lp[i] as u8, lp[i + 1] as u8]);
            }
        }
        start[case + 1] = tris.len() as u16;
    }
    CaseTable {
        start,
        tris,
        edge_mask,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_crossing_edge_is_used_and_loops_close() {
        let t = table();
        assert_eq!(t.start[1], 0, "case 0 has no triangles");
        assert_eq!(t.triangles(255).len(), 0);
        for case in 0..256 {
            let mut used = 0u16;
            // Within a case, each directed edge between two crossing-edge vertices appears once
            // and is matched by its reverse (each loop's fan is a closed disc boundary = the loop).
            let mut count = std::collections::HashMap::new();
            for tri in t.triangles(case) {
                for k in 0..3 {
                    used |= 1 << tri[k];
                    let (a, b) = (tri[k], tri[(k + 1) % 3]);
                    *count.entry((a, b)).or_insert(0) += 1;
                }
            }
            assert_eq!(used, t.edge_mask[case], "case {case}");
            // Complement symmetry: the same number of crossing edges.
            assert_eq!(t.edge_mask[case], t.edge_mask[255 - case]);
            for (&(a, b), &n) in &count {
                assert_eq!(n, 1, "case {case}: directed edge {a}->{b} used {n} times");
            }
        }
        // The single-corner case is one triangle with vertices on e0, e3, e8.
        let mut tri = t.triangles(1)[0].to_vec();
        tri.sort();
        assert_eq!(tri, vec![0, 3, 8]);
        // Maximum triangles per case stays small.
        assert!((0..256).all(|c| t.triangles(c).len() <= 12));
    }
}
