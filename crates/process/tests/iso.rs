//! Isosurface and isopoint tests against analytic truths (sphere volume / area / normals),
//! topology (closed, consistently oriented) and the one-piece == slab-by-slab identity.
#![allow(clippy::unwrap_used)]

use voltile_core::{Dims, Spacing, Volume};
use voltile_process::{EmptyReason, IsoOptions, SlabIsosurfacer, isopoints, isosurface};

/// `R − |p − c|`: positive inside a sphere of radius `r` centred at `c` (voxel units).
fn sphere(n: u64, c: [f64; 3], r: f64) -> Volume<f32> {
    Volume::from_fn(Dims::new(n, n, n), |x, y, z| {
        let d = ((x as f64 - c[0]).powi(2) + (y as f64 - c[1]).powi(2) + (z as f64 - c[2]).powi(2))
            .sqrt();
        (r - d) as f32
    })
}

#[test]
fn sphere_volume_area_closed_at_128() {
    let r = 50.0;
    let c = [63.7, 64.2, 63.9];
    let vol = sphere(128, c, r);
    let iso = isosurface(&vol, &IsoOptions::new(0.0)).unwrap();
    assert!(iso.empty_reason.is_none());
    let m = &iso.mesh;
    let v = m.signed_volume();
    let a = m.area();
    let tv = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    let ta = 4.0 * std::f64::consts::PI * r * r;
    assert!((v / tv - 1.0).abs() < 0.01, "volume {v} vs {tv}");
    assert!((a / ta - 1.0).abs() < 0.01, "area {a} vs {ta}");
    let rep = m.edge_report();
    assert!(rep.is_closed_and_oriented(), "{rep:?}");
    // Shared vertices: a closed genus-0 triangle mesh has V − E + F = 2.
    let euler = m.vertex_count() as i64 - rep.edges as i64 + m.triangle_count() as i64;
    assert_eq!(euler, 2);
    // Vertices on the sphere, normals radial and outward.
    for (p, n) in m.positions.iter().zip(&m.normals) {
        let d: Vec<f64> = (0..3).map(|k| p[k] as f64 - c[k]).collect();
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((len - r).abs() < 0.05, "vertex at radius {len}");
        let cos: f64 = (0..3).map(|k| d[k] / len * n[k] as f64).sum();
        assert!(cos > 0.999, "normal not radial: cos {cos}");
    }
}

#[test]
fn physical_spacing_and_origin_scale_the_mesh() {
    let vol = sphere(40, [19.5, 20.0, 19.0], 12.0);
    let opts = IsoOptions {
        level: 0.0,
        spacing: Spacing {
            x: 0.5,
            y: 2.0,
            z: 1.5,
        },
        origin: [10.0, -5.0, 3.0],
    };
    let a = isosurface(&vol, &IsoOptions::new(0.0)).unwrap().mesh;
    let b = isosurface(&vol, &opts).unwrap().mesh;
    assert_eq!(a.indices, b.indices);
    for (p, q) in a.positions.iter().zip(&b.positions) {
        let expect = [10.0 + p[0] * 0.5, -5.0 + p[1] * 2.0, 3.0 + p[2] * 1.5];
        for k in 0..3 {
            assert!((q[k] - expect[k]).abs() < 1e-4);
        }
    }
    assert!((b.signed_volume() / a.signed_volume() - 1.5).abs() < 1e-4);
}

#[test]
fn one_piece_equals_slab_by_slab() {
    // Two blobs and a torus-ish ring, u8, touching nothing.
    let n = 48;
    let vol = Volume::<u8>::from_fn(Dims::new(n, n - 5, n + 3), |x, y, z| {
        let f = |cx: f64, cy: f64, cz: f64, r: f64| {
            let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) + (z as f64 - cz).powi(2))
                .sqrt();
            (255.0 * (1.0 - d / r)).max(0.0)
        };
        (f(15.0, 15.0, 15.0, 12.0) + f(30.0, 28.0, 33.0, 14.0)).min(255.0) as u8
    });
    let opts = IsoOptions::new(100.5);
    let whole = isosurface(&vol, &opts).unwrap().mesh;
    assert!(whole.triangle_count() > 1000);
    assert!(whole.edge_report().is_closed_and_oriented());
    let d = vol.dims();
    let slice = d.slice_voxels() as usize;
    for slab in [1u64, 2, 3, 7, 16, 100] {
        for overlap in [true, false] {
            let mut s = SlabIsosurfacer::<u8>::new(d, opts).unwrap();
            let mut z0 = 0u64;
            loop {
                let z1 = (z0 + slab).min(d.z);
                s.push(z0, &vol.data()[z0 as usize * slice..z1 as usize * slice])
                    .unwrap();
                if z1 == d.z {
                    break;
                }
                z0 = if overlap && z1 - z0 > 1 { z1 - 1 } else { z1 };
            }
            let m = s.finish().unwrap().mesh;
            assert_eq!(m, whole, "slab {slab}, overlap {overlap}");
        }
    }
}

#[test]
fn slab_stream_rejects_bad_order() {
    let d = Dims::new(4, 4, 6);
    let data = [0u8; 16 * 6];
    let mut s = SlabIsosurfacer::<u8>::new(d, IsoOptions::new(1.0)).unwrap();
    assert!(s.push(1, &data[..32]).is_err());
    s.push(0, &data[..32]).unwrap();
    assert!(s.push(4, &data[..16]).is_err());
    assert!(s.push(1, &data[..17]).is_err());
    assert!(s.push(1, &data[..16 * 6]).is_err(), "runs past the end");
    s.push(1, &data[..16]).unwrap();
    assert!(s.finish().is_err(), "incomplete");
}

#[test]
fn level_outside_range_gives_empty_mesh_with_reason() {
    let vol = sphere(16, [8.0, 8.0, 8.0], 5.0);
    let iso = isosurface(&vol, &IsoOptions::new(100.0)).unwrap();
    assert!(iso.mesh.is_empty());
    assert!(
        matches!(iso.empty_reason, Some(EmptyReason::LevelOutsideRange { max, .. }) if max == 5.0)
    );
    let thin = Volume::<u8>::zeros(Dims::new(5, 5, 1));
    assert_eq!(
        isosurface(&thin, &IsoOptions::new(0.5))
            .unwrap()
            .empty_reason,
        Some(EmptyReason::NoCells)
    );
    assert!(isosurface(&vol, &IsoOptions::new(f64::NAN)).is_err());
    let p = isopoints(&vol, &IsoOptions::new(-100.0)).unwrap();
    assert!(p.points.is_empty() && p.empty_reason.is_some());
}

#[test]
fn nan_samples_do_not_poison_positions() {
    let mut vol = sphere(24, [12.0, 12.0, 12.0], 7.0);
    vol.data_mut()[12 + 24 * (12 + 24 * 5)] = f32::NAN;
    let m = isosurface(&vol, &IsoOptions::new(0.0)).unwrap().mesh;
    assert!(m.positions.iter().all(|p| p.iter().all(|c| c.is_finite())));
}

#[test]
fn isopoints_one_per_crossing_cell_on_the_sphere() {
    let c = [20.3, 19.6, 20.1];
    let r = 13.0;
    let vol = sphere(41, c, r);
    let pts = isopoints(&vol, &IsoOptions::new(0.0)).unwrap().points;
    // Brute-force count of crossing cells.
    let d = vol.dims();
    let mut cells = 0;
    for z in 0..d.z - 1 {
        for y in 0..d.y - 1 {
            for x in 0..d.x - 1 {
                let mut inside = 0;
                for k in 0..8u64 {
                    inside += (vol.get(x + (k & 1), y + (k >> 1 & 1), z + (k >> 2)) > 0.0) as u32;
                }
                cells += (inside != 0 && inside != 8) as usize;
            }
        }
    }
    assert_eq!(pts.len(), cells);
    for (p, n) in pts.positions.iter().zip(&pts.normals) {
        let d: Vec<f64> = (0..3).map(|k| p[k] as f64 - c[k]).collect();
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((len - r).abs() < 0.3, "point at radius {len}");
        let cos: f64 = (0..3).map(|k| d[k] / len * n[k] as f64).sum();
        assert!(cos > 0.99);
    }
}

#[test]
fn inside_test_matches_f64_comparison_for_every_type() {
    // Levels at, between and beyond representable values: the mesh must equal the one from a
    // volume converted to f64 (where the comparison is the plain f64 one).
    fn check<T: voltile_core::Voxel>(vals: &[f64], levels: &[f64]) {
        let d = Dims::new(4, 3, 3);
        let n = d.voxels() as usize;
        let data: Vec<T> = (0..n).map(|i| T::from_f64(vals[i % vals.len()])).collect();
        let as64: Vec<f64> = data.iter().map(|v| v.to_f64()).collect();
        let a = Volume::from_vec(d, data).unwrap();
        let b = Volume::from_vec(d, as64).unwrap();
        for &l in levels {
            let ma = isosurface(&a, &IsoOptions::new(l)).unwrap().mesh;
            let mb = isosurface(&b, &IsoOptions::new(l)).unwrap().mesh;
            assert_eq!(ma.indices, mb.indices, "{:?} level {l}", T::TYPE);
        }
    }
    let ints = [0.0, 1.0, 2.0, 3.0, 255.0, 7.0, 2.0];
    let lv = [
        -1e9, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 2.999, 254.5, 255.0, 1e9,
    ];
    check::<u8>(&ints, &lv);
    check::<i8>(
        &[-128.0, -1.0, 0.0, 1.0, 127.0, 5.0],
        &[-129.0, -128.0, -127.5, -0.5, 0.0, 126.9, 127.0],
    );
    check::<u16>(&ints, &lv);
    check::<i32>(&[-5.0, 0.0, 3.0, 1e9], &[-5.0, -4.5, 2.5, 3.0, 1e10]);
    let fl = [0.1, 0.2, 0.30000001192092896, 1e-40, -0.0, 3.0];
    let flv = [
        0.1,
        0.2,
        0.3,
        0.30000001192092896,
        0.0,
        -1e-45,
        1e-40,
        2.9999999999,
    ];
    check::<f32>(&fl, &flv);
    check::<f64>(&fl, &flv);
}
