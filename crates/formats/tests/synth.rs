//! Synthetic generators: determinism, analytic values, slab independence, every type.
#![allow(clippy::unwrap_used)]

use std::f64::consts::PI;
use voltile_core::{Dims, Voxel, VoxelType, with_voxel_type};
use voltile_formats::VolumeReader;
use voltile_formats::synth::{SynthKind, SynthSpec, generator, natural_range, sample, voxel_value};

fn read_all(r: &mut dyn VolumeReader, slices_per_read: u64) -> Vec<u8> {
    let h = r.header().clone();
    let total = h.dims.z * h.time_steps;
    let sb = h.slice_bytes();
    let mut out = vec![0u8; sb * total as usize];
    let mut done = 0u64;
    while done < total {
        let n = slices_per_read.min(total - done);
        let a = done as usize * sb;
        r.read_slices(&mut out[a..a + n as usize * sb]).unwrap();
        done += n;
    }
    out
}

fn spec(kind: SynthKind, dims: Dims, vt: VoxelType) -> SynthSpec {
    SynthSpec::new(kind, dims, vt)
}

fn values<T: Voxel>(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(std::mem::size_of::<T>())
        .map(|c| bytemuck::pod_read_unaligned::<T>(c).to_f64())
        .collect()
}

fn as_f64(bytes: &[u8], vt: VoxelType) -> Vec<f64> {
    with_voxel_type!(vt, T => values::<T>(bytes))
}

#[test]
fn same_spec_gives_same_bytes_and_seed_matters() {
    for kind in SynthKind::ALL {
        let mut s = spec(kind, Dims::new(23, 17, 11), VoxelType::F32);
        s.steps = 2;
        let a = read_all(generator(&s).unwrap().as_mut(), 3);
        let b = read_all(generator(&s).unwrap().as_mut(), 3);
        assert_eq!(a, b, "{kind}");
        if matches!(kind, SynthKind::Blobs | SynthKind::Seismic) {
            s.seed = 99;
            let c = read_all(generator(&s).unwrap().as_mut(), 3);
            assert_ne!(a, c, "{kind}: the seed must change the volume");
        }
    }
}

#[test]
fn slab_size_does_not_change_bytes() {
    for kind in SynthKind::ALL {
        let mut s = spec(kind, Dims::new(19, 13, 9), VoxelType::U16);
        s.steps = 3;
        let one = read_all(generator(&s).unwrap().as_mut(), 1);
        for n in [2, 4, 27] {
            assert_eq!(
                one,
                read_all(generator(&s).unwrap().as_mut(), n),
                "{kind}, {n} per read"
            );
        }
    }
}

#[test]
fn generator_equals_voxel_value_for_every_kind_and_type() {
    let dims = Dims::new(14, 9, 7);
    for kind in SynthKind::ALL {
        for vt in VoxelType::ALL {
            let mut s = spec(kind, dims, vt);
            s.steps = 2;
            s.seed = 7;
            let mut r = generator(&s).unwrap();
            assert_eq!(r.header().voxel_type, vt);
            assert_eq!(r.header().time_steps, 2);
            let v = as_f64(&read_all(r.as_mut(), 4), vt);
            let mut i = 0;
            for t in 0..2 {
                for z in 0..dims.z {
                    for y in 0..dims.y {
                        for x in 0..dims.x {
                            let want = voxel_value(&s, x, y, z, t);
                            assert_eq!(v[i], want, "{kind} {vt} at ({x},{y},{z},{t})");
                            i += 1;
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn values_stay_in_natural_range() {
    let dims = Dims::new(32, 24, 20);
    for kind in SynthKind::ALL {
        let mut s = spec(kind, dims, VoxelType::F64);
        s.steps = 3;
        let (lo, hi) = natural_range(kind, dims);
        let v = as_f64(
            &read_all(generator(&s).unwrap().as_mut(), 5),
            VoxelType::F64,
        );
        let (mn, mx) = v
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(
            mn >= lo && mx <= hi,
            "{kind}: [{mn}, {mx}] outside [{lo}, {hi}]"
        );
        // Not constant: real structure.
        assert!(
            mx - mn > 0.2 * (hi - lo),
            "{kind}: range [{mn}, {mx}] too flat"
        );
    }
}

#[test]
fn sphere_is_the_exact_distance() {
    let dims = Dims::new(20, 15, 10);
    let s = spec(SynthKind::Sphere, dims, VoxelType::F64);
    let v = as_f64(
        &read_all(generator(&s).unwrap().as_mut(), 3),
        VoxelType::F64,
    );
    let c = [9.5, 7.0, 4.5];
    for z in 0..10u64 {
        for y in 0..15u64 {
            for x in 0..20u64 {
                let d = ((x as f64 - c[0]).powi(2)
                    + (y as f64 - c[1]).powi(2)
                    + (z as f64 - c[2]).powi(2))
                .sqrt();
                assert!((v[dims.index(x, y, z)] - d).abs() < 1e-12);
            }
        }
    }
    // u8: 255 at the centre-most voxel side, 0 at the corners, 255 - 255 d / d_max in between.
    let s8 = spec(SynthKind::Sphere, dims, VoxelType::U8);
    let b = read_all(generator(&s8).unwrap().as_mut(), 10);
    let dmax = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    assert_eq!(b[dims.index(0, 0, 0)], 0);
    assert_eq!(b[dims.index(19, 14, 9)], 0);
    let d = v[dims.index(3, 4, 5)];
    assert_eq!(
        b[dims.index(3, 4, 5)],
        (255.0 - 255.0 * d / dmax).round() as u8
    );
    // An odd-sized cube has its centre on a voxel: distance 0 there.
    let odd = spec(SynthKind::Sphere, Dims::new(9, 9, 9), VoxelType::F32);
    assert_eq!(sample(&odd, 4.0, 4.0, 4.0, 0.0), 0.0);
    assert_eq!(voxel_value(&odd, 4, 4, 8, 0), 4.0);
}

#[test]
fn marschner_lobb_formula() {
    let dims = Dims::new(41, 41, 41);
    let s = spec(SynthKind::MarschnerLobb, dims, VoxelType::F64);
    let ml = |x: f64, y: f64, z: f64| {
        let (fm, a) = (6.0, 0.25);
        let r = (x * x + y * y).sqrt();
        let rho = (2.0 * PI * fm * (PI * r / 2.0).cos()).cos();
        (1.0 - (PI * z / 2.0).sin() + a * (1.0 + rho)) / (2.0 * (1.0 + a))
    };
    let v = as_f64(
        &read_all(generator(&s).unwrap().as_mut(), 8),
        VoxelType::F64,
    );
    for (x, y, z) in [
        (0u64, 0u64, 0u64),
        (20, 20, 20),
        (40, 3, 17),
        (10, 30, 39),
        (5, 5, 40),
    ] {
        let c = |i: u64| -1.0 + 2.0 * i as f64 / 40.0;
        let want = ml(c(x), c(y), c(z));
        assert!(
            (v[dims.index(x, y, z)] - want).abs() < 1e-12,
            "({x},{y},{z})"
        );
    }
    // Known values: at the centre (0,0,0): r = 0, rho = cos(12π) = 1 → (1 + 0.5) / 2.5 = 0.6.
    assert!((sample(&s, 20.0, 20.0, 20.0, 0.0) - 0.6).abs() < 1e-12);
    // At the top centre (z = 1): (1 - 1 + 0.5) / 2.5 = 0.2.
    assert!((sample(&s, 20.0, 20.0, 40.0, 0.0) - 0.2).abs() < 1e-12);
}

#[test]
fn wave_moves_outward_over_time() {
    let dims = Dims::new(33, 33, 33);
    let mut s = spec(SynthKind::Wave, dims, VoxelType::F32);
    s.steps = 5;
    let mut r = generator(&s).unwrap();
    assert_eq!(r.header().time_steps, 5);
    let all = as_f64(&read_all(r.as_mut(), 7), VoxelType::F32);
    let n = dims.voxels() as usize;
    let steps: Vec<&[f64]> = all.chunks(n).collect();
    for t in 1..5 {
        assert_ne!(steps[t], steps[t - 1], "step {t} equals step {}", t - 1);
    }
    // The front (value 1) sits at s = d / d_max = r(t) = 0.1 + 0.8 t / 4.
    let dmax = 16.0; // half the largest extent, (33 - 1) / 2
    for t in 0..5u64 {
        let rt = 0.1 + 0.8 * t as f64 / 4.0;
        let d = rt * dmax;
        assert!((sample(&s, 16.0 + d, 16.0, 16.0, t as f64) - 1.0).abs() < 1e-12);
        // Along the x axis, the largest value on the grid is at the voxel nearest the front
        // (while the front is still inside the volume along that axis).
        let row: Vec<f64> = (16..33)
            .map(|x| steps[t as usize][dims.index(x, 16, 16)])
            .collect();
        let best = row
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0 as f64;
        assert!(
            (best - d).abs() <= 1.0,
            "t={t}: peak at {best}, front at {d}"
        );
    }
}

#[test]
fn seismic_is_layered_along_depth() {
    // Reflectivity varies much faster along depth (z) than laterally.
    let dims = Dims::new(40, 40, 80);
    let s = spec(SynthKind::Seismic, dims, VoxelType::F32);
    let v = as_f64(
        &read_all(generator(&s).unwrap().as_mut(), 16),
        VoxelType::F32,
    );
    let (mut dz, mut dx) = (0.0, 0.0);
    for z in 1..80 {
        for y in 0..40 {
            for x in 1..40 {
                dz += (v[dims.index(x, y, z)] - v[dims.index(x, y, z - 1)]).abs();
                dx += (v[dims.index(x, y, z)] - v[dims.index(x - 1, y, z)]).abs();
            }
        }
    }
    assert!(dz > 2.0 * dx, "dz {dz} dx {dx}");
}

#[test]
fn integer_mapping_is_linear_and_symmetric() {
    let dims = Dims::new(16, 16, 16);
    let s = spec(SynthKind::Wave, dims, VoxelType::I16);
    let f = spec(SynthKind::Wave, dims, VoxelType::F64);
    for (x, y, z) in [(0, 0, 0), (3, 9, 12), (15, 15, 15), (8, 8, 8)] {
        let v = voxel_value(&f, x, y, z, 0);
        assert_eq!(voxel_value(&s, x, y, z, 0), (v * 32767.0).round());
    }
    let s = spec(SynthKind::MarschnerLobb, dims, VoxelType::U16);
    let f = spec(SynthKind::MarschnerLobb, dims, VoxelType::F64);
    assert_eq!(
        voxel_value(&s, 2, 3, 4, 0),
        (voxel_value(&f, 2, 3, 4, 0) * 65535.0).round()
    );
}

#[test]
fn bad_specs_and_over_reads_are_errors() {
    let mut s = spec(SynthKind::Blobs, Dims::new(4, 4, 4), VoxelType::U8);
    s.steps = 0;
    assert!(generator(&s).is_err());
    s.steps = 1;
    s.dims = Dims::new(0, 4, 4);
    assert!(generator(&s).is_err());
    s.dims = Dims::new(4, 4, 4);
    let mut r = generator(&s).unwrap();
    let mut buf = vec![0u8; 15];
    assert!(r.read_slices(&mut buf).is_err(), "not a whole slice");
    let mut buf = vec![0u8; 16 * 4];
    r.read_slices(&mut buf).unwrap();
    let mut one = vec![0u8; 16];
    assert!(r.read_slices(&mut one).is_err(), "past the end");
}

#[test]
fn huge_volume_is_streamed() {
    // 2048³ u8 = 8 GiB: only the slices asked for are computed.
    let s = spec(SynthKind::Blobs, Dims::new(2048, 2048, 2048), VoxelType::U8);
    let mut r = generator(&s).unwrap();
    let mut slice = vec![0u8; 2048 * 2048];
    r.read_slices(&mut slice).unwrap();
    assert_eq!(slice[5], voxel_value(&s, 5, 0, 0, 0) as u8);
}

/// CPU seconds (user + system, all threads) of this process so far, from /proc (Linux only).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    // After the command name: state is field 3, utime 14, stime 15 (1-based in proc(5)).
    let tick = |i: usize| {
        fields
            .get(i - 3)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (tick(14) + tick(15)) / 100.0
}

/// Speed probe (run with `--release -- --ignored --nocapture`): every kind at 512³ u8, wall and
/// CPU time (CPU time is the steadier figure on a shared machine).
#[test]
#[ignore]
fn speed_blobs_512() {
    for kind in SynthKind::ALL {
        let s = spec(kind, Dims::new(512, 512, 512), VoxelType::U8);
        let mut r = generator(&s).unwrap();
        let mut buf = vec![0u8; 512 * 512 * 16];
        let t0 = std::time::Instant::now();
        let c0 = cpu_seconds();
        for _ in 0..32 {
            r.read_slices(&mut buf).unwrap();
        }
        println!(
            "{kind} 512³ u8: {:.2} s wall, {:.2} s CPU",
            t0.elapsed().as_secs_f64(),
            cpu_seconds() - c0
        );
    }
}

/// Writes a z-slice and a y-slice of every kind as PNG into `$VOLTILE_PREVIEW_DIR` (run with
/// `-- --ignored`), to look at the fields.
#[test]
#[ignore]
fn preview_pngs() {
    let Ok(dir) = std::env::var("VOLTILE_PREVIEW_DIR") else {
        return;
    };
    let n = 192u64;
    for kind in SynthKind::ALL {
        let mut s = spec(kind, Dims::new(n, n, n), VoxelType::U8);
        s.steps = 3;
        let v = read_all(generator(&s).unwrap().as_mut(), 16);
        let vol = (n * n * n) as usize;
        let z = &v[(n * n * (n / 2)) as usize..][..(n * n) as usize];
        let y: Vec<u8> = (0..n)
            .flat_map(|zz| (0..n).map(move |x| (x, zz)))
            .map(|(x, zz)| v[(x + n * (n / 2 + n * zz)) as usize])
            .collect();
        let t2 = &v[2 * vol + (n * n * (n / 2)) as usize..][..(n * n) as usize];
        for (name, img) in [("z", z), ("y", &y[..]), ("z_t2", t2)] {
            let f = std::fs::File::create(format!("{dir}/{kind}_{name}.png")).unwrap();
            let mut e = png::Encoder::new(f, n as u32, n as u32);
            e.set_color(png::ColorType::Grayscale);
            e.write_header().unwrap().write_image_data(img).unwrap();
        }
    }
}
