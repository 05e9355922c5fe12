//! Mesh and point-cloud writers: binary PLY, OBJ, binary STL, glTF 2.0 binary (`.glb`, written by
//! hand: a JSON chunk and a BIN chunk) and point PLY. Each format has an `encode_*` function that
//! returns the file's bytes, and [`write_mesh`] / [`write_points`] publish a file atomically
//! (temporary sibling, then rename), so a failed export leaves nothing behind.
//!
//! Meshes come from `voltile_core::Mesh`: positions in physical units, optional per-vertex
//! normals, counter-clockwise triangles seen from outside. Every writer keeps shared vertices
//! except STL, which has none (one facet normal per triangle, computed from its winding).

use crate::FormatError;
use crate::image::write_file_atomic;
use std::fmt::Write as _;
use std::path::Path;
use voltile_core::{Mesh, PointCloud};

/// A mesh file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// Binary little-endian PLY with positions, normals and triangle faces.
    Ply,
    /// Wavefront OBJ (text), `v`, `vn` and `f` lines.
    Obj,
    /// Binary STL.
    Stl,
    /// glTF 2.0 binary container.
    Glb,
}

impl MeshFormat {
    /// The format named by a file extension (`.ply`, `.obj`, `.stl`, `.glb`), case-insensitive.
    pub fn from_path(path: &Path) -> Option<MeshFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "ply" => MeshFormat::Ply,
            "obj" => MeshFormat::Obj,
            "stl" => MeshFormat::Stl,
            "glb" => MeshFormat::Glb,
            _ => return None,
        })
    }

    pub fn extension(self) -> &'static str {
        match self {
            MeshFormat::Ply => "ply",
            MeshFormat::Obj => "obj",
            MeshFormat::Stl => "stl",
            MeshFormat::Glb => "glb",
        }
    }
}

/// Checks the invariants every writer relies on.
fn check_mesh(mesh: &Mesh) -> Result<(), FormatError> {
    let n = mesh.positions.len();
    if !mesh.normals.is_empty() && mesh.normals.len() != n {
        return Err(FormatError::Usage(format!(
            "mesh has {n} positions but {} normals (expected 0 or {n})",
            mesh.normals.len()
        )));
    }
    if !mesh.indices.len().is_multiple_of(3) {
        return Err(FormatError::Usage(format!(
            "mesh has {} indices, not a whole number of triangles",
            mesh.indices.len()
        )));
    }
    if let Some(&bad) = mesh.indices.iter().find(|&&i| i as usize >= n) {
        return Err(FormatError::Usage(format!(
            "mesh index {bad} is out of range (only {n} vertices)"
        )));
    }
    Ok(())
}

fn check_points(p: &PointCloud) -> Result<(), FormatError> {
    if !p.normals.is_empty() && p.normals.len() != p.positions.len() {
        return Err(FormatError::Usage(format!(
            "point cloud has {} positions but {} normals",
            p.positions.len(),
            p.normals.len()
        )));
    }
    Ok(())
}

fn push_f32s(out: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// Binary little-endian PLY: `vertex` (x y z [nx ny nz] as float) and `face` (uchar count, uint
/// indices).
pub fn encode_ply(mesh: &Mesh) -> Result<Vec<u8>, FormatError> {
    check_mesh(mesh)?;
    let has_n = !mesh.normals.is_empty();
    let mut h = String::from("ply\nformat binary_little_endian 1.0\ncomment written by voltile\n");
    let _ = writeln!(h, "element vertex {}", mesh.positions.len());
    h.push_str("property float x\nproperty float y\nproperty float z\n");
    if has_n {
        h.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    let _ = writeln!(h, "element face {}", mesh.triangle_count());
    h.push_str("property list uchar uint vertex_indices\nend_header\n");
    let vsize = if has_n { 24 } else { 12 };
    let mut out =
        Vec::with_capacity(h.len() + mesh.positions.len() * vsize + mesh.triangle_count() * 13);
    out.extend_from_slice(h.as_bytes());
    for (i, p) in mesh.positions.iter().enumerate() {
        push_f32s(&mut out, p);
        if has_n {
            push_f32s(&mut out, &mesh.normals[i]);
        }
    }
    for t in mesh.indices.chunks_exact(3) {
        out.push(3);
        for i in t {
            out.extend_from_slice(&i.to_le_bytes());
        }
    }
    Ok(out)
}

/// Binary little-endian PLY of points (x y z [nx ny nz]), no faces.
pub fn encode_points_ply(points: &PointCloud) -> Result<Vec<u8>, FormatError> {
    check_points(points)?;
    let mesh = Mesh {
        positions: points.positions.clone(),
        normals: points.normals.clone(),
        indices: vec![],
    };
    let mut bytes = encode_ply(&mesh)?;
    // Drop the empty face element from the header: a point file has only vertices.
    let face = b"element face 0\nproperty list uchar uint vertex_indices\n";
    if let Some(at) = bytes.windows(face.len()).position(|w| w == face) {
        bytes.drain(at..at + face.len());
    }
    Ok(bytes)
}

/// Wavefront OBJ: `v x y z`, `vn x y z` (when there are normals) and `f a//a b//b c//c`
/// (1-based).
pub fn encode_obj(mesh: &Mesh) -> Result<Vec<u8>, FormatError> {
    check_mesh(mesh)?;
    let mut s = String::with_capacity(mesh.positions.len() * 60 + mesh.indices.len() * 12);
    s.push_str("# written by voltile\n");
    for p in &mesh.positions {
        let _ = writeln!(s, "v {} {} {}", p[0], p[1], p[2]);
    }
    for n in &mesh.normals {
        let _ = writeln!(s, "vn {} {} {}", n[0], n[1], n[2]);
    }
    let has_n = !mesh.normals.is_empty();
    for t in mesh.indices.chunks_exact(3) {
        let [a, b, c] = [t[0] + 1, t[1] + 1, t[2] + 1];
        if has_n {
            let _ = writeln!(s, "f {a}//{a} {b}//{b} {c}//{c}");
        } else {
            let _ = writeln!(s, "f {a} {b} {c}");
        }
    }
    Ok(s.into_bytes())
}

/// Binary STL: 80-byte header, triangle count, then per triangle the facet normal (from the
/// winding; zero for a degenerate triangle), three vertices and a zero attribute word.
pub fn encode_stl(mesh: &Mesh) -> Result<Vec<u8>, FormatError> {
    check_mesh(mesh)?;
    let n = mesh.triangle_count();
    let count = u32::try_from(n).map_err(|_| {
        FormatError::Usage(format!("{n} triangles are more than binary STL can hold"))
    })?;
    let mut out = Vec::with_capacity(84 + 50 * n);
    let mut header = [b' '; 80];
    header[..20].copy_from_slice(b"voltile binary STL  ");
    out.extend_from_slice(&header);
    out.extend_from_slice(&count.to_le_bytes());
    for t in mesh.indices.chunks_exact(3) {
        let [a, b, c] = [t[0], t[1], t[2]].map(|i| mesh.positions[i as usize].map(f64::from));
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let nrm = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        let len = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
        let nrm = if len > 0.0 {
            nrm.map(|x| (x / len) as f32)
        } else {
            [0.0; 3]
        };
        push_f32s(&mut out, &nrm);
        for i in t {
            push_f32s(&mut out, &mesh.positions[*i as usize]);
        }
        out.extend_from_slice(&0u16.to_le_bytes());
    }
    Ok(out)
}

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"

/// glTF 2.0 binary: one mesh, one triangle primitive with `POSITION`, `NORMAL` (when present)
/// and u32 `indices`, all in the BIN chunk. An empty mesh gives a valid file with an empty scene.
pub fn encode_glb(mesh: &Mesh) -> Result<Vec<u8>, FormatError> {
    check_mesh(mesh)?;
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut json = serde_json::json!({
        "asset": { "version": "2.0", "generator": "voltile" },
        "scene": 0,
    });
    if !mesh.is_empty() {
        let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        let mut add_view = |bytes: &[u8], target: u32| -> usize {
            let offset = bin.len();
            bin.extend_from_slice(bytes);
            while bin.len() % 4 != 0 {
                bin.push(0);
            }
            views.push(serde_json::json!({
                "buffer": 0, "byteOffset": offset, "byteLength": bytes.len(), "target": target
            }));
            views.len() - 1
        };
        let pos: Vec<u8> = mesh
            .positions
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let pv = add_view(&pos, 34962);
        accessors.push(serde_json::json!({
            "bufferView": pv, "componentType": 5126, "count": mesh.positions.len(), "type": "VEC3",
            "min": lo, "max": hi
        }));
        let mut attributes = serde_json::json!({ "POSITION": 0 });
        if !mesh.normals.is_empty() {
            let nrm: Vec<u8> = mesh
                .normals
                .iter()
                .flatten()
                .flat_map(|v| v.to_le_bytes())
                .collect();
            let nv = add_view(&nrm, 34962);
            accessors.push(serde_json::json!({
                "bufferView": nv, "componentType": 5126, "count": mesh.normals.len(), "type": "VEC3"
            }));
            attributes["NORMAL"] = serde_json::json!(accessors.len() - 1);
        }
        let idx: Vec<u8> = mesh.indices.iter().flat_map(|v| v.to_le_bytes()).collect();
        let iv = add_view(&idx, 34963);
        accessors.push(serde_json::json!({
            "bufferView": iv, "componentType": 5125, "count": mesh.indices.len(), "type": "SCALAR"
        }));
        json["scenes"] = serde_json::json!([{ "nodes": [0] }]);
        json["nodes"] = serde_json::json!([{ "mesh": 0, "name": "isosurface" }]);
        json["meshes"] = serde_json::json!([{
            "primitives": [{ "attributes": attributes, "indices": accessors.len() - 1, "mode": 4 }]
        }]);
        json["buffers"] = serde_json::json!([{ "byteLength": bin.len() }]);
        json["bufferViews"] = serde_json::Value::Array(views);
        json["accessors"] = serde_json::Value::Array(accessors);
    } else {
        json["scenes"] = serde_json::json!([{ "nodes": [] }]);
    }
    let mut js =
        serde_json::to_vec(&json).map_err(|e| FormatError::Usage(format!("glTF JSON: {e}")))?;
    while js.len() % 4 != 0 {
        js.push(b' ');
    }
    let total = 12 + 8 + js.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let total32 = u32::try_from(total).map_err(|_| {
        FormatError::Usage(format!(
            "a .glb of {total} bytes exceeds the format's 4 GiB limit"
        ))
    })?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&GLB_MAGIC.to_le_bytes());
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(js.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&js);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(&bin);
    }
    Ok(out)
}

/// Encodes a mesh in `format`.
pub fn encode_mesh(mesh: &Mesh, format: MeshFormat) -> Result<Vec<u8>, FormatError> {
    match format {
        MeshFormat::Ply => encode_ply(mesh),
        MeshFormat::Obj => encode_obj(mesh),
        MeshFormat::Stl => encode_stl(mesh),
        MeshFormat::Glb => encode_glb(mesh),
    }
}

/// Writes a mesh atomically; `format` `None` picks it from the extension.
pub fn write_mesh(path: &Path, mesh: &Mesh, format: Option<MeshFormat>) -> Result<(), FormatError> {
    let format = match format.or_else(|| MeshFormat::from_path(path)) {
        Some(f) => f,
        None => {
            return Err(FormatError::invalid(
                path,
                "unknown mesh format: expected a .ply, .obj, .stl or .glb file name",
            ));
        }
    };
    let bytes = encode_mesh(mesh, format)?;
    write_file_atomic(path, &bytes)
}

/// Writes a point cloud as binary PLY, atomically.
pub fn write_points(path: &Path, points: &PointCloud) -> Result<(), FormatError> {
    let bytes = encode_points_ply(points)?;
    write_file_atomic(path, &bytes)
}
