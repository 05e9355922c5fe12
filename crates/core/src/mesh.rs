//! Triangle meshes and point clouds in physical coordinates: the output of isosurface and
//! isopoint extraction, and the input of the mesh writers in `voltile-formats`.
//!
//! A [`Mesh`] is indexed: `positions` and `normals` are per-vertex (same length), `indices` holds
//! three vertex indices per triangle, wound counter-clockwise when seen from the side the normals
//! point to (the outside of the enclosed solid). A [`PointCloud`] is a set of oriented points.
//! Both carry only plain data plus a few geometric checks (area, enclosed volume, closedness) that
//! tests and tools use.

use crate::camera::{cross, dot, sub};
use std::collections::HashMap;

/// An indexed triangle mesh. `normals` is either empty or as long as `positions`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Three vertex indices per triangle.
    pub indices: Vec<u32>,
}

/// Result of [`Mesh::edge_report`]: how the triangle edges are shared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EdgeReport {
    /// Distinct undirected edges.
    pub edges: usize,
    /// Edges used by exactly one triangle (holes, or the volume border).
    pub boundary: usize,
    /// Edges used by more than two triangles.
    pub non_manifold: usize,
    /// Edges used twice in the same direction (neighbouring triangles wound inconsistently).
    pub misoriented: usize,
}

impl EdgeReport {
    /// Every edge is shared by exactly two triangles that traverse it in opposite directions.
    pub fn is_closed_and_oriented(&self) -> bool {
        self.boundary == 0 && self.non_manifold == 0 && self.misoriented == 0
    }
}

impl Mesh {
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The triangles as index triples.
    pub fn triangles(&self) -> impl Iterator<Item = [u32; 3]> + '_ {
        self.indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]])
    }

    /// Appends another mesh, offsetting its indices.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.indices.extend(other.indices.iter().map(|i| i + base));
    }

    /// Axis-aligned bounds `(min, max)` of the vertices, or `None` for an empty mesh.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        bounds_of(&self.positions)
    }

    /// Total triangle area (f64 accumulation).
    pub fn area(&self) -> f64 {
        self.triangles()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertex_f64(i));
                let n = cross(sub(b, a), sub(c, a));
                0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
            })
            .sum()
    }

    /// Signed enclosed volume by the divergence theorem: positive when a closed mesh is wound
    /// counter-clockwise seen from outside.
    pub fn signed_volume(&self) -> f64 {
        self.triangles()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertex_f64(i));
                dot(a, cross(b, c)) / 6.0
            })
            .sum()
    }

    /// Counts how triangle edges are shared (see [`EdgeReport`]).
    pub fn edge_report(&self) -> EdgeReport {
        // key: (lo, hi) → (uses as lo→hi, uses as hi→lo)
        let mut map: HashMap<(u32, u32), (u32, u32)> = HashMap::with_capacity(self.indices.len());
        for t in self.triangles() {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let e = map.entry((a.min(b), a.max(b))).or_default();
                if a < b {
                    e.0 += 1;
                } else {
                    e.1 += 1;
                }
            }
        }
        let mut r = EdgeReport {
            edges: map.len(),
            ..EdgeReport::default()
        };
        for &(f, b) in map.values() {
            match f + b {
                1 => r.boundary += 1,
                2 if f == 1 => {}
                2 => r.misoriented += 1,
                _ => r.non_manifold += 1,
            }
        }
        r
    }

    fn vertex_f64(&self, i: u32) -> [f64; 3] {
        self.positions[i as usize].map(f64::from)
    }
}

/// A set of points with unit normals (`normals` is empty or as long as `positions`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
    /// Appends another point cloud.
    pub fn append(&mut self, other: &PointCloud) {
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
    }
    /// Axis-aligned bounds `(min, max)`, or `None` when empty.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        bounds_of(&self.positions)
    }
}

fn bounds_of(p: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    let first = *p.first()?;
    Some(p.iter().fold((first, first), |(lo, hi), v| {
        (
            [lo[0].min(v[0]), lo[1].min(v[1]), lo[2].min(v[2])],
            [hi[0].max(v[0]), hi[1].max(v[1]), hi[2].max(v[2])],
        )
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit tetrahedron wound counter-clockwise seen from outside.
    fn tetra() -> Mesh {
        Mesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            normals: vec![],
            indices: vec![0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3],
        }
    }

    #[test]
    fn tetra_volume_area_closed() {
        let m = tetra();
        assert!((m.signed_volume() - 1.0 / 6.0).abs() < 1e-12);
        let area = 1.5 + 3f64.sqrt() / 2.0;
        assert!((m.area() - area).abs() < 1e-6);
        let r = m.edge_report();
        assert_eq!(r.edges, 6);
        assert!(r.is_closed_and_oriented());
        let mut open = m.clone();
        open.indices.truncate(9);
        assert_eq!(open.edge_report().boundary, 3);
        let mut flipped = m.clone();
        flipped.indices.swap(0, 1);
        assert!(flipped.edge_report().misoriented > 0);
    }

    #[test]
    fn append_offsets_indices() {
        let mut a = tetra();
        a.append(&tetra());
        assert_eq!(a.vertex_count(), 8);
        assert_eq!(a.indices[12], 4);
        assert!((a.signed_volume() - 2.0 / 6.0).abs() < 1e-12);
    }
}
