//! Mesh writers: each format is parsed back by an independent minimal reader written here and
//! compared with the mesh that was written.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use voltile_core::{Mesh, PointCloud};
use voltile_formats::mesh::{
    MeshFormat, encode_glb, encode_mesh, encode_obj, encode_ply, encode_points_ply, encode_stl,
    write_mesh, write_points,
};

/// A unit cube, 8 shared vertices, 12 triangles wound counter-clockwise from outside.
fn cube() -> Mesh {
    let positions: Vec<[f32; 3]> = (0..8)
        .map(|i| [(i & 1) as f32, (i >> 1 & 1) as f32, (i >> 2) as f32 + 0.5])
        .collect();
    let normals = positions
        .iter()
        .map(|p| {
            let c = [p[0] - 0.5, p[1] - 0.5, p[2] - 1.0];
            let l = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            c.map(|v| v / l)
        })
        .collect();
    #[rustfmt::skip]
    let indices = vec![
        0, 2, 1, 1, 2, 3, // z = 0.5 (−z)
        4, 5, 6, 5, 7, 6, // z = 1.5 (+z)
        0, 1, 4, 1, 5, 4, // y = 0 (−y)
        2, 6, 3, 3, 6, 7, // y = 1 (+y)
        0, 4, 2, 2, 4, 6, // x = 0 (−x)
        1, 3, 5, 3, 7, 5, // x = 1 (+x)
    ];
    Mesh {
        positions,
        normals,
        indices,
    }
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}
fn le_f32(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// Minimal binary PLY reader: (header lines, vertex floats per vertex, vertices, faces).
fn read_ply(b: &[u8]) -> (Vec<String>, Vec<Vec<f32>>, Vec<[u32; 3]>) {
    let end = b.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header: Vec<String> = std::str::from_utf8(&b[..end])
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    assert_eq!(header[0], "ply");
    assert_eq!(header[1], "format binary_little_endian 1.0");
    let count = |el: &str| {
        header
            .iter()
            .find_map(|l| l.strip_prefix(&format!("element {el} ")))
            .map(|n| n.parse::<usize>().unwrap())
    };
    let nv = count("vertex").unwrap();
    let nf = count("face").unwrap_or(0);
    let props = header
        .iter()
        .filter(|l| l.starts_with("property float"))
        .count();
    let mut at = end;
    let mut verts = Vec::new();
    for _ in 0..nv {
        verts.push((0..props).map(|k| le_f32(b, at + 4 * k)).collect());
        at += 4 * props;
    }
    let mut faces = Vec::new();
    for _ in 0..nf {
        assert_eq!(b[at], 3);
        faces.push([le_u32(b, at + 1), le_u32(b, at + 5), le_u32(b, at + 9)]);
        at += 13;
    }
    assert_eq!(at, b.len(), "no trailing bytes");
    (header, verts, faces)
}

#[test]
fn ply_round_trip() {
    let m = cube();
    let (header, verts, faces) = read_ply(&encode_ply(&m).unwrap());
    assert!(header.contains(&"property float nz".to_string()));
    assert_eq!(verts.len(), 8);
    for (i, v) in verts.iter().enumerate() {
        assert_eq!(&v[..3], &m.positions[i]);
        assert_eq!(&v[3..], &m.normals[i]);
    }
    let flat: Vec<u32> = faces.iter().flatten().copied().collect();
    assert_eq!(flat, m.indices);
}

#[test]
fn points_ply_round_trip() {
    let p = PointCloud {
        positions: vec![[1.0, 2.0, 3.0], [-4.5, 0.0, 1e6]],
        normals: vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]],
    };
    let bytes = encode_points_ply(&p).unwrap();
    let (header, verts, faces) = read_ply(&bytes);
    assert!(!header.iter().any(|l| l.contains("face")));
    assert!(faces.is_empty());
    assert_eq!(verts[1], vec![-4.5, 0.0, 1e6, 1.0, 0.0, 0.0]);
    let bad = PointCloud {
        positions: vec![[0.0; 3]],
        normals: vec![[0.0; 3]; 2],
    };
    assert!(encode_points_ply(&bad).is_err());
}

#[test]
fn obj_round_trip() {
    let m = cube();
    let text = String::from_utf8(encode_obj(&m).unwrap()).unwrap();
    let mut v = Vec::new();
    let mut vn = Vec::new();
    let mut f = Vec::new();
    for line in text.lines() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => v.push(it.map(|t| t.parse::<f32>().unwrap()).collect::<Vec<_>>()),
            Some("vn") => vn.push(it.map(|t| t.parse::<f32>().unwrap()).collect::<Vec<_>>()),
            Some("f") => {
                for t in it {
                    let (a, b) = t.split_once("//").unwrap();
                    assert_eq!(a, b);
                    f.push(a.parse::<u32>().unwrap() - 1);
                }
            }
            _ => {}
        }
    }
    assert_eq!(
        v.iter().map(|p| [p[0], p[1], p[2]]).collect::<Vec<_>>(),
        m.positions
    );
    assert_eq!(
        vn.iter().map(|p| [p[0], p[1], p[2]]).collect::<Vec<_>>(),
        m.normals
    );
    assert_eq!(f, m.indices);
}

#[test]
fn stl_facets_and_normals() {
    let m = cube();
    let b = encode_stl(&m).unwrap();
    assert_eq!(b.len(), 84 + 50 * 12);
    assert_eq!(le_u32(&b, 80), 12);
    for (k, t) in m.indices.chunks_exact(3).enumerate() {
        let at = 84 + 50 * k;
        let n = [le_f32(&b, at), le_f32(&b, at + 4), le_f32(&b, at + 8)];
        // Facet normal points away from the cube centre (0.5, 0.5, 1.0).
        let c = m.positions[t[0] as usize];
        let out = (c[0] - 0.5) * n[0] + (c[1] - 0.5) * n[1] + (c[2] - 1.0) * n[2];
        assert!(out > 0.0, "facet {k} normal {n:?} points inward");
        assert!((n.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-6);
        for (j, &i) in t.iter().enumerate() {
            let p = [
                le_f32(&b, at + 12 + 12 * j),
                le_f32(&b, at + 16 + 12 * j),
                le_f32(&b, at + 20 + 12 * j),
            ];
            assert_eq!(p, m.positions[i as usize]);
        }
    }
}

#[test]
fn glb_structure_and_buffers() {
    let m = cube();
    let b = encode_glb(&m).unwrap();
    assert_eq!(&b[..4], b"glTF");
    assert_eq!(le_u32(&b, 4), 2);
    assert_eq!(le_u32(&b, 8) as usize, b.len());
    let jlen = le_u32(&b, 12) as usize;
    assert_eq!(&b[16..20], b"JSON");
    assert_eq!(jlen % 4, 0);
    let json: serde_json::Value = serde_json::from_slice(&b[20..20 + jlen]).unwrap();
    let bin_at = 20 + jlen;
    let blen = le_u32(&b, bin_at) as usize;
    assert_eq!(&b[bin_at + 4..bin_at + 8], b"BIN\0");
    let bin = &b[bin_at + 8..bin_at + 8 + blen];
    assert_eq!(bin_at + 8 + blen, b.len());
    assert_eq!(json["asset"]["version"], "2.0");
    assert_eq!(
        json["buffers"][0]["byteLength"].as_u64().unwrap() as usize,
        blen
    );
    let prim = &json["meshes"][0]["primitives"][0];
    assert_eq!(prim["mode"], 4);
    let acc = |i: &serde_json::Value| &json["accessors"][i.as_u64().unwrap() as usize];
    let read = |a: &serde_json::Value| -> Vec<u8> {
        let v = &json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
        let off = v["byteOffset"].as_u64().unwrap() as usize;
        bin[off..off + v["byteLength"].as_u64().unwrap() as usize].to_vec()
    };
    let pos = acc(&prim["attributes"]["POSITION"]);
    assert_eq!(pos["count"], 8);
    assert_eq!(pos["min"], serde_json::json!([0.0, 0.0, 0.5]));
    assert_eq!(pos["max"], serde_json::json!([1.0, 1.0, 1.5]));
    let p = read(pos);
    for (i, q) in m.positions.iter().enumerate() {
        for (k, &c) in q.iter().enumerate() {
            assert_eq!(le_f32(&p, 12 * i + 4 * k), c);
        }
    }
    let nrm = read(acc(&prim["attributes"]["NORMAL"]));
    assert_eq!(le_f32(&nrm, 12 * 7 + 8), m.normals[7][2]);
    let ia = acc(&prim["indices"]);
    assert_eq!(ia["componentType"], 5125);
    let idx = read(ia);
    assert_eq!(
        (0..36).map(|i| le_u32(&idx, 4 * i)).collect::<Vec<_>>(),
        m.indices
    );
    // An empty mesh is still a valid file.
    let e = encode_glb(&Mesh::default()).unwrap();
    assert_eq!(le_u32(&e, 8) as usize, e.len());
}

#[test]
fn bad_meshes_are_refused() {
    let mut m = cube();
    m.indices.push(99);
    m.indices.push(0);
    m.indices.push(1);
    for f in [
        MeshFormat::Ply,
        MeshFormat::Obj,
        MeshFormat::Stl,
        MeshFormat::Glb,
    ] {
        let e = encode_mesh(&m, f).unwrap_err();
        assert!(e.to_string().contains("99"), "{e}");
    }
    let mut m = cube();
    m.normals.pop();
    assert!(encode_ply(&m).is_err());
}

#[test]
fn files_are_written_atomically_by_extension() {
    let dir = tempfile::tempdir().unwrap();
    let m = cube();
    for name in ["a.ply", "b.OBJ", "c.stl", "d.glb"] {
        let p = dir.path().join(name);
        write_mesh(&p, &m, None).unwrap();
        let f = MeshFormat::from_path(&p).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), encode_mesh(&m, f).unwrap());
    }
    write_points(&dir.path().join("p.ply"), &PointCloud::default()).unwrap();
    let e = write_mesh(&dir.path().join("x.vtk"), &m, None).unwrap_err();
    assert!(e.to_string().contains("x.vtk"), "{e}");
    let e = write_mesh(Path::new("/nonexistent-dir/q.ply"), &m, None).unwrap_err();
    assert!(e.to_string().contains("/nonexistent-dir/q.ply"), "{e}");
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 5, "no temporary files left: {left:?}");
}
