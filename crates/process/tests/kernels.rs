//! Crop, resample, gradient, histogram and statistics tests against independent truths: direct
//! indexing, analytic linear fields, brute-force references in f64, and bad input.
#![allow(clippy::unwrap_used)]

use voltile_core::{AnyVolume, CoreError, Dims, Region, Spacing, Volume};
use voltile_process::{
    GradRow, GradientField, Hist2dOptions, ProcessError, ResampleMethod, any, crop,
    gradient_magnitude, histogram_1d, histogram_2d, resample, resample_method, statistics, summary,
};

/// A small deterministic generator (SplitMix64).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn crop_equals_direct_indexing() {
    let d = Dims::new(130, 70, 40);
    let vol = Volume::<u16>::from_fn(d, |x, y, z| (x * 7 + y * 131 + z * 1009) as u16);
    for r in [
        Region::new([3, 5, 7], [130, 69, 40]),
        Region::new([0, 0, 0], [130, 70, 40]),
        Region::new([129, 0, 39], [130, 1, 40]),
    ] {
        let c = crop(&vol, &r).unwrap();
        assert_eq!(c.dims(), r.dims());
        for z in 0..r.dims().z {
            for y in 0..r.dims().y {
                for x in 0..r.dims().x {
                    assert_eq!(
                        c.get(x, y, z),
                        vol.get(x + r.min[0], y + r.min[1], z + r.min[2])
                    );
                }
            }
        }
    }
    // 32 MiB and more: a fresh `mmap` advised to use huge pages; `crop_into` on all threads.
    let big = Volume::<f32>::from_fn(Dims::new(258, 260, 130), |x, y, z| (x ^ y ^ z) as f32);
    let r = Region::new([1, 3, 1], [257, 259, 129]);
    let want = big.crop(&r).unwrap();
    assert_eq!(crop(&big, &r).unwrap(), want);
    let mut buf = vec![0f32; r.voxels() as usize];
    voltile_process::crop_into(&big, &r, &mut buf).unwrap();
    assert_eq!(buf, want.data());
}

#[test]
fn crop_refuses_outside_and_empty_regions() {
    let vol = Volume::<u8>::zeros(Dims::new(8, 8, 8));
    let e = crop(&vol, &Region::new([0, 0, 0], [9, 8, 8])).unwrap_err();
    assert!(
        matches!(e, ProcessError::Core(CoreError::RegionOutside { .. })),
        "{e}"
    );
    let e = crop(&vol, &Region::new([4, 0, 0], [4, 8, 8])).unwrap_err();
    assert!(
        matches!(e, ProcessError::Core(CoreError::EmptyRegion(_))),
        "{e}"
    );
    let any = AnyVolume::from(vol);
    assert!(any::crop(&any, &Region::new([7, 7, 7], [20, 20, 20])).is_err());
}

#[test]
fn resample_reproduces_a_linear_field() {
    let f = |x: f64, y: f64, z: f64| 3.0 + 0.5 * x - 0.25 * y + 2.0 * z;
    let d = Dims::new(40, 33, 21);
    let vol = Volume::<f64>::from_fn(d, |x, y, z| f(x as f64, y as f64, z as f64));
    for to in [
        Dims::new(25, 20, 13),
        Dims::new(64, 50, 30),
        Dims::new(40, 17, 21),
    ] {
        assert_eq!(resample_method(d, to), ResampleMethod::Trilinear);
        let r = resample(&vol, to, 1 << 30).unwrap();
        let s = [
            d.x as f64 / to.x as f64,
            d.y as f64 / to.y as f64,
            d.z as f64 / to.z as f64,
        ];
        let dn = d.to_array();
        for z in 0..to.z {
            for y in 0..to.y {
                for x in 0..to.x {
                    // Cell-centred source coordinate; compare only where no clamping happens.
                    let u = [x, y, z]
                        .iter()
                        .enumerate()
                        .map(|(k, &i)| (i as f64 + 0.5) * s[k] - 0.5)
                        .collect::<Vec<_>>();
                    if (0..3).any(|k| u[k] < 0.0 || u[k] > (dn[k] - 1) as f64) {
                        continue;
                    }
                    let got = r.get(x, y, z);
                    let want = f(u[0], u[1], u[2]);
                    assert!(
                        (got - want).abs() < 1e-9,
                        "{to} at {x},{y},{z}: {got} vs {want}"
                    );
                }
            }
        }
    }
}

#[test]
fn box_downsample_is_the_block_mean() {
    let mut rng = Rng(7);
    let d = Dims::new(32, 18, 10);
    let data: Vec<u16> = (0..d.voxels())
        .map(|_| (rng.next() % 60000) as u16)
        .collect();
    let vol = Volume::from_vec(d, data).unwrap();
    let to = Dims::new(16, 9, 5);
    assert_eq!(resample_method(d, to), ResampleMethod::Box);
    let r = resample(&vol, to, 1 << 30).unwrap();
    for z in 0..to.z {
        for y in 0..to.y {
            for x in 0..to.x {
                let mut s = 0.0;
                for k in 0..8u64 {
                    s += vol.get(2 * x + (k & 1), 2 * y + (k >> 1 & 1), 2 * z + (k >> 2)) as f64;
                }
                assert_eq!(r.get(x, y, z), (s / 8.0).round() as u16);
            }
        }
    }
    // Mixed factors (4, 1, 2) on f32.
    let vf = Volume::<f32>::from_fn(Dims::new(8, 3, 4), |x, y, z| (x * x + 3 * y + 5 * z) as f32);
    let r = resample(&vf, Dims::new(2, 3, 2), 1 << 20).unwrap();
    let want: f64 = (0..4)
        .flat_map(|x| (0..2).map(move |z| (x * x + 5 * z) as f64))
        .sum::<f64>()
        / 8.0;
    assert!((r.get(0, 0, 0) as f64 - want).abs() < 1e-5);
}

#[test]
fn resample_refuses_absurd_and_zero_dims_before_allocating() {
    let vol = Volume::<u8>::zeros(Dims::new(4, 4, 4));
    let e = resample(&vol, Dims::new(1_000_000, 1_000_000, 1_000_000), 16 << 30).unwrap_err();
    assert!(
        matches!(e, ProcessError::TooLarge { needed_bytes, .. } if needed_bytes == 1_000_000_000_000_000_000),
        "{e}"
    );
    assert!(e.to_string().contains("1000000×1000000×1000000"), "{e}");
    assert!(resample(&vol, Dims::new(0, 4, 4), 1 << 20).is_err());
    assert!(resample(&vol, Dims::new(u64::MAX, u64::MAX, 2), u64::MAX).is_err());
    assert!(
        gradient_magnitude(&vol, Spacing::default(), 10).is_err(),
        "over the byte limit"
    );
}

#[test]
fn gradient_of_a_linear_field_is_constant() {
    let sp = Spacing {
        x: 0.5,
        y: 2.0,
        z: 1.25,
    };
    let (a, b, c) = (3.0, -2.0, 0.5);
    // Values per voxel index; physical gradient = coefficient / spacing.
    let vol = Volume::<f32>::from_fn(Dims::new(9, 7, 5), |x, y, z| {
        (100.0 + a * x as f64 + b * y as f64 + c * z as f64) as f32
    });
    let field = GradientField::new(&vol, sp).unwrap();
    let want = [a / sp.x, b / sp.y, c / sp.z];
    let mut row = GradRow::new(9);
    for z in 0..5 {
        for y in 0..7 {
            field.grad_row(y, z, &mut row);
            for x in 0..9 {
                let g = field.grad_at(x, y, z);
                for k in 0..3 {
                    assert!((g[k] as f64 - want[k]).abs() < 1e-5, "{x},{y},{z}: {g:?}");
                }
                assert_eq!([row.gx[x], row.gy[x], row.gz[x]], g);
            }
        }
    }
    let m = gradient_magnitude(&vol, sp, 1 << 20).unwrap();
    let wm = (want[0].powi(2) + want[1].powi(2) + want[2].powi(2)).sqrt();
    assert!(m.data().iter().all(|&v| (v as f64 - wm).abs() < 1e-4));
}

#[test]
fn gradient_of_a_distance_field_points_radially() {
    let c = [15.3, 16.1, 14.7];
    let vol = Volume::<f64>::from_fn(Dims::new(32, 32, 32), |x, y, z| {
        ((x as f64 - c[0]).powi(2) + (y as f64 - c[1]).powi(2) + (z as f64 - c[2]).powi(2)).sqrt()
    });
    let field = GradientField::new(&vol, Spacing::default()).unwrap();
    for (x, y, z) in [
        (5usize, 5usize, 5u64),
        (25, 10, 20),
        (16, 28, 3),
        (0, 0, 0),
        (31, 31, 31),
    ] {
        let g = field.grad_at(x, y, z);
        let d = [x as f64 - c[0], y as f64 - c[1], z as f64 - c[2]];
        let dl = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let gl = (g.iter().map(|v| (*v as f64).powi(2)).sum::<f64>()).sqrt();
        let cos: f64 = (0..3).map(|k| d[k] / dl * g[k] as f64 / gl).sum();
        assert!(cos > 0.99, "at {x},{y},{z}: cos {cos}");
        assert!((gl - 1.0).abs() < 0.1, "|∇r| = {gl}");
    }
}

#[test]
fn histograms_sum_to_the_voxel_count() {
    let mut rng = Rng(11);
    let d = Dims::new(37, 29, 23);
    let mut data: Vec<f32> = (0..d.voxels())
        .map(|_| (rng.unit() * 10.0 - 3.0) as f32)
        .collect();
    data[5] = f32::NAN;
    data[77] = f32::INFINITY;
    data[99] = f32::NEG_INFINITY;
    let h = histogram_1d(&data, 64, None).unwrap();
    assert_eq!(h.total() + h.outside + h.non_finite, d.voxels());
    assert_eq!(h.non_finite, 3);
    assert_eq!(h.outside, 0);
    let h = histogram_1d(&data, 10, Some((0.0, 5.0))).unwrap();
    assert_eq!(h.total() + h.outside + h.non_finite, d.voxels());
    assert!(h.outside > 0);
    let vol = Volume::from_vec(d, data).unwrap();
    let h2 = histogram_2d(&vol, &Hist2dOptions::default()).unwrap();
    assert_eq!(h2.total() + h2.outside + h2.non_finite, d.voxels());
    assert!(
        h2.non_finite >= 3,
        "NaN/Inf and their neighbours are counted"
    );
    assert_eq!(h2.outside, 0, "default ranges cover every finite sample");
    assert!(histogram_1d(&[1u8], 0, None).is_err());
    assert!(
        histogram_2d(
            &vol,
            &Hist2dOptions {
                value_range: Some((f64::NAN, 1.0)),
                ..Default::default()
            }
        )
        .is_err()
    );
}

/// Brute-force 2D histogram: gradient per voxel in f64 from the definition, bins from the rule.
/// A voxel whose value or stencil neighbour is NaN / Inf counts as non-finite.
fn brute_2d_nf<T: voltile_core::Voxel>(
    vol: &Volume<T>,
    sp: Spacing,
    nv: usize,
    ng: usize,
    vr: (f64, f64),
    gr: (f64, f64),
) -> (Vec<u64>, u64, u64) {
    let d = vol.dims();
    let dn = d.to_array();
    let s = sp.to_array();
    let mut counts = vec![0u64; nv * ng];
    let mut outside = 0;
    let mut non_finite = 0;
    let val = |p: [u64; 3]| vol.get(p[0], p[1], p[2]).to_f64();
    for z in 0..d.z {
        for y in 0..d.y {
            for x in 0..d.x {
                let p = [x, y, z];
                let mut g2 = 0.0;
                for k in 0..3 {
                    let (mut lo, mut hi) = (p, p);
                    lo[k] = p[k].saturating_sub(1);
                    hi[k] = (p[k] + 1).min(dn[k] - 1);
                    let g = if hi[k] == lo[k] {
                        0.0
                    } else {
                        (val(hi) - val(lo)) / ((hi[k] - lo[k]) as f64 * s[k])
                    };
                    g2 += g * g;
                }
                let (v, g) = (val(p), g2.sqrt());
                if !(v.is_finite() && g.is_finite()) {
                    non_finite += 1;
                    continue;
                }
                if v < vr.0 || v > vr.1 || g < gr.0 || g > gr.1 {
                    outside += 1;
                    continue;
                }
                let vb = (((v - vr.0) / (vr.1 - vr.0) * nv as f64) as usize).min(nv - 1);
                let gb = (((g - gr.0) / (gr.1 - gr.0) * ng as f64) as usize).min(ng - 1);
                counts[gb * nv + vb] += 1;
            }
        }
    }
    (counts, outside, non_finite)
}

fn brute_2d(
    vol: &Volume<u8>,
    sp: Spacing,
    nv: usize,
    ng: usize,
    vr: (f64, f64),
    gr: (f64, f64),
) -> (Vec<u64>, u64) {
    let (c, o, _) = brute_2d_nf(vol, sp, nv, ng, vr, gr);
    (c, o)
}

#[test]
fn histogram_2d_of_float_rows_with_nan_and_inf_matches_brute_force() {
    // Integer-valued f32 data with NaN / ±Inf in a few rows:
    // those rows take the counting path, the others the vectorised one.
    let d = Dims::new(41, 23, 17);
    let mut vol = Volume::<f32>::from_fn(d, |x, y, z| {
        let f = (x as f64 * 0.23).sin() * 60.0 + (y as f64 * 0.11 + z as f64 * 0.09).cos() * 50.0;
        (f + 128.0).round() as f32
    });
    for (k, &(x, y, z)) in [(0, 0, 0), (40, 5, 3), (17, 22, 16), (20, 11, 8)]
        .iter()
        .enumerate()
    {
        let v = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::NAN][k];
        let i = d.index(x, y, z);
        vol.data_mut()[i] = v;
    }
    // Bin widths and spacings that are powers of two: f32 and f64 bin every sample alike.
    let sp = Spacing {
        x: 1.0,
        y: 0.5,
        z: 2.0,
    };
    let (nv, ng, vr, gr) = (56, 64, (16.0, 240.0), (0.0, 64.0));
    let h = histogram_2d(
        &vol,
        &Hist2dOptions {
            value_bins: nv,
            grad_bins: ng,
            value_range: Some(vr),
            grad_range: Some(gr),
            spacing: sp,
        },
    )
    .unwrap();
    let (counts, outside, non_finite) = brute_2d_nf(&vol, sp, nv, ng, vr, gr);
    assert_eq!(h.non_finite, non_finite);
    assert_eq!(h.outside, outside);
    let diff: u64 = h
        .counts
        .iter()
        .zip(&counts)
        .map(|(a, b)| a.abs_diff(*b))
        .sum();
    assert_eq!(diff, 0, "{diff} counts differ");
}

#[test]
fn histogram_2d_matches_brute_force() {
    let d = Dims::new(45, 38, 31);
    let vol = Volume::<u8>::from_fn(d, |x, y, z| {
        let f = (x as f64 * 0.21).sin() * 60.0
            + (y as f64 * 0.13 + z as f64 * 0.07).cos() * 50.0
            + 128.0;
        f.clamp(0.0, 255.0) as u8
    });
    let sp = Spacing {
        x: 1.0,
        y: 1.3,
        z: 0.7,
    };
    for (nv, ng, vr, gr) in [
        (256, 256, (0.0, 255.0), (0.0, 91.7)),
        (50, 17, (20.0, 230.0), (3.3, 40.1)),
    ] {
        let opts = Hist2dOptions {
            value_bins: nv,
            grad_bins: ng,
            value_range: Some(vr),
            grad_range: Some(gr),
            spacing: sp,
        };
        let h = histogram_2d(&vol, &opts).unwrap();
        let (counts, outside) = brute_2d(&vol, sp, nv, ng, vr, gr);
        let diff: u64 = h
            .counts
            .iter()
            .zip(&counts)
            .map(|(a, b)| a.abs_diff(*b))
            .sum();
        assert_eq!(diff, 0, "{nv}×{ng}: {diff} counts differ");
        assert_eq!(h.outside, outside);
    }
    // Default ranges: value min..max, gradient 0..max.
    let h = histogram_2d(
        &vol,
        &Hist2dOptions {
            spacing: sp,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(h.total(), d.voxels());
    let max_grad = voltile_process::max_gradient_magnitude(&vol, sp).unwrap();
    assert_eq!(h.grad_max, max_grad);
    assert!(
        h.log_counts()
            .iter()
            .zip(&h.counts)
            .all(|(l, &c)| (*l as f64 - (1.0 + c as f64).ln()).abs() < 1e-4)
    );
}

/// Reference statistics in f64 by sorting.
fn reference(data: &[f64]) -> (f64, f64, f64, f64, Vec<f64>) {
    let mut s: Vec<f64> = data.iter().copied().filter(|v| v.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    let n = s.len() as f64;
    let mean = s.iter().sum::<f64>() / n;
    let var = s.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let pct = [1.0, 5.0, 50.0, 95.0, 99.0]
        .iter()
        .map(|p| {
            let pos = p / 100.0 * (n - 1.0);
            let i = pos.floor() as usize;
            let j = (i + 1).min(s.len() - 1);
            s[i] + (pos - i as f64) * (s[j] - s[i])
        })
        .collect();
    (s[0], s[s.len() - 1], mean, var.sqrt(), pct)
}

#[test]
fn statistics_match_f64_reference_with_large_offsets() {
    let mut rng = Rng(3);
    let n = 300_001;
    let mut f: Vec<f32> = (0..n)
        .map(|_| (1.0e6 + rng.unit() * 8.0 - 4.0) as f32)
        .collect();
    f[10] = f32::NAN;
    f[20] = f32::INFINITY;
    let st = statistics(&f);
    let as64: Vec<f64> = f.iter().map(|&v| v as f64).collect();
    let (mn, mx, mean, std, pct) = reference(&as64);
    assert_eq!(st.stats.count, n as u64 - 2);
    assert_eq!(st.stats.non_finite, 2);
    assert_eq!((st.stats.min, st.stats.max), (mn, mx));
    assert!((st.stats.mean - mean).abs() < 1e-9 * mean.abs());
    assert!(
        (st.stats.std - std).abs() < 1e-9 * std,
        "{} vs {std}",
        st.stats.std
    );
    let p = st.percentiles.unwrap().to_array();
    for k in 0..5 {
        assert!(
            (p[k] - pct[k]).abs() <= 1e-9 * pct[k].abs(),
            "p{k}: {} vs {}",
            p[k],
            pct[k]
        );
    }
    assert_eq!(summary(&f), st.stats);

    // u16 (count-table path) and i8, and f64 with a huge spike of equal values.
    let u: Vec<u16> = (0..n).map(|_| (rng.next() % 5000 + 30000) as u16).collect();
    let su = statistics(&u);
    let (mn, mx, mean, std, pct) = reference(&u.iter().map(|&v| v as f64).collect::<Vec<_>>());
    assert_eq!((su.stats.min, su.stats.max), (mn, mx));
    assert!((su.stats.mean - mean).abs() < 1e-9 && (su.stats.std - std).abs() < 1e-9);
    assert_eq!(su.percentiles.unwrap().to_array().to_vec(), pct);
    let i: Vec<i8> = (0..1000)
        .map(|k| (k % 256) as i64 as i8)
        .collect::<Vec<_>>();
    let si = statistics(&i);
    let (mn, mx, _, _, pct) = reference(&i.iter().map(|&v| v as f64).collect::<Vec<_>>());
    assert_eq!((si.stats.min, si.stats.max), (mn, mx));
    assert_eq!(si.percentiles.unwrap().to_array().to_vec(), pct);
    let mut spike: Vec<f64> = vec![-7.25; 5_000_000];
    for k in 0..200_000 {
        spike[k * 25] = rng.unit() * 1000.0;
    }
    let ss = statistics(&spike);
    let (_, _, _, _, pct) = reference(&spike);
    assert_eq!(ss.percentiles.unwrap().to_array().to_vec(), pct);
}

#[test]
fn statistics_of_nothing_finite() {
    let st = statistics(&[f32::NAN, f32::INFINITY]);
    assert_eq!(st.stats.count, 0);
    assert_eq!(st.stats.non_finite, 2);
    assert!(st.percentiles.is_none());
    assert!(statistics::<u8>(&[]).percentiles.is_none());
}

#[test]
fn edge_gradients_equal_point_gradients() {
    let mut rng = Rng(5);
    let d = Dims::new(7, 6, 5);
    let data: Vec<i16> = (0..d.voxels())
        .map(|_| (rng.next() % 2000) as i16 - 1000)
        .collect();
    let vol = Volume::from_vec(d, data).unwrap();
    let field = GradientField::new(
        &vol,
        Spacing {
            x: 0.3,
            y: 1.0,
            z: 2.5,
        },
    )
    .unwrap();
    for z in 0..5u64 {
        for y in 0..6 {
            for x in 0..7 {
                for axis in 0..3 {
                    let q = [
                        x + (axis == 0) as usize,
                        y + (axis == 1) as usize,
                        z as usize + (axis == 2) as usize,
                    ];
                    if q[0] >= 7 || q[1] >= 6 || q[2] >= 5 {
                        continue;
                    }
                    let (a, b) = field.edge_gradients(x, y, z, axis);
                    assert_eq!(a, field.grad_at(x, y, z));
                    assert_eq!(b, field.grad_at(q[0], q[1], q[2] as u64));
                }
            }
        }
    }
}

#[test]
fn float_summary_equals_core_running_stats() {
    // The vectorised block path must agree with RunningStats::from_slice on every block.
    let mut rng = Rng(9);
    let data: Vec<f64> = (0..200_003).map(|_| 1e9 + rng.unit() * 1e-3).collect();
    let s = summary(&data);
    let mut r = voltile_core::RunningStats::new();
    for c in data.chunks(1 << 16) {
        r.merge(&voltile_core::RunningStats::from_slice(c));
    }
    let want = r.finish();
    assert_eq!((s.count, s.min, s.max), (want.count, want.min, want.max));
    assert!((s.mean - want.mean).abs() <= 1e-12 * want.mean.abs());
    assert!(
        (s.std - want.std).abs() <= 1e-7 * want.std,
        "{} vs {}",
        s.std,
        want.std
    );
    let ints: Vec<i32> = (0..70_000).map(|k| k * 7 - 100_000).collect();
    let (mn, mx, mean, std, _) = reference(&ints.iter().map(|&v| v as f64).collect::<Vec<_>>());
    let si = summary(&ints);
    assert_eq!((si.min, si.max), (mn, mx));
    assert!((si.mean - mean).abs() < 1e-9 && (si.std - std).abs() < 1e-6);
}

#[test]
fn float_summary_survives_far_first_samples() {
    // Each block starts with a fill value far from the rest: the shifted single pass must notice
    // the cancellation and fall back to the two-pass block summary.
    let mut rng = Rng(21);
    let mut data: Vec<f32> = (0..300_000)
        .map(|_| (1.0 + rng.unit() * 1e-3) as f32)
        .collect();
    for k in (0..data.len()).step_by(1 << 16) {
        data[k] = -1.0e20;
    }
    let s = summary(&data);
    let (mn, mx, mean, std, _) = reference(&data.iter().map(|&v| v as f64).collect::<Vec<_>>());
    assert_eq!((s.min, s.max), (mn, mx));
    assert!((s.mean - mean).abs() <= 1e-9 * mean.abs());
    assert!((s.std - std).abs() <= 1e-9 * std, "{} vs {std}", s.std);
}

#[test]
fn percentiles_refine_a_crowded_bin_and_stream_in_pieces() {
    // 4.5 M distinct values crowd the first of 65 536 bins over 0..1e6: the refinement must
    // bound that bin and histogram it again, and feeding pieces must give the same answer.
    let mut rng = Rng(11);
    let mut v: Vec<f32> = (0..4_500_000).map(|_| (rng.unit() * 1e-3) as f32).collect();
    for k in 0..1000 {
        v[k * 4000] = 1.0e6 - k as f32;
    }
    let st = statistics(&v);
    let (_, _, _, _, pct) = reference(&v.iter().map(|&x| x as f64).collect::<Vec<_>>());
    assert_eq!(st.percentiles.unwrap().to_array().to_vec(), pct);
    let mut s = voltile_process::StatsStream::<f32>::new();
    let mut passes = 0;
    loop {
        for piece in v.chunks(1_000_003).rev() {
            s.push(piece);
        }
        passes += 1;
        if !s.end_pass() {
            break;
        }
    }
    assert!(
        passes >= 4,
        "stats, histogram, bound, histogram, collect: {passes}"
    );
    let streamed = s.finish();
    assert_eq!(streamed.percentiles, st.percentiles);
    assert_eq!(streamed.stats.count, st.stats.count);
}

#[test]
fn histogram_2d_of_8_bit_data_equals_the_same_values_as_16_bit() {
    // The 8-bit path looks value slots up in a table; the 16-bit one computes them.
    let d = Dims::new(33, 21, 17);
    let f = |x: u64, y: u64, z: u64| ((x * 37 + y * 11 + z * z * 3) % 240) as i64 - 120;
    let a = Volume::<i8>::from_fn(d, |x, y, z| f(x, y, z) as i8);
    let b = Volume::<i16>::from_fn(d, |x, y, z| f(x, y, z) as i16);
    let u = Volume::<u8>::from_fn(d, |x, y, z| (f(x, y, z) + 120) as u8);
    let w = Volume::<u16>::from_fn(d, |x, y, z| (f(x, y, z) + 120) as u16);
    for (vr, gr) in [(None, None), (Some((-100.0, 90.5)), Some((2.0, 80.0)))] {
        let opts = Hist2dOptions {
            value_bins: 77,
            grad_bins: 40,
            value_range: vr,
            grad_range: gr,
            ..Hist2dOptions::default()
        };
        assert_eq!(
            histogram_2d(&a, &opts).unwrap(),
            histogram_2d(&b, &opts).unwrap()
        );
        let shifted = Hist2dOptions {
            value_range: vr.map(|(lo, hi)| (lo + 120.0, hi + 120.0)),
            ..opts
        };
        assert_eq!(
            histogram_2d(&u, &shifted).unwrap(),
            histogram_2d(&w, &shifted).unwrap()
        );
    }
}

#[test]
fn box_downsample_rounds_half_away_from_zero() {
    // Blocks whose means end in .5 (and negative ones for i16): the rounding of the integer path
    // must match f64's `round`.
    let d = Dims::new(16, 8, 6);
    let f = |x: u64, y: u64, z: u64| ((x * 7 + y * 3 + z * 5) % 23) as i64 * 9 - 100;
    let v = Volume::<i16>::from_fn(d, |x, y, z| f(x, y, z) as i16);
    let u = Volume::<u8>::from_fn(d, |x, y, z| (f(x, y, z) + 100) as u8);
    let to = d.halved();
    let (rv, ru) = (
        resample(&v, to, 1 << 20).unwrap(),
        resample(&u, to, 1 << 20).unwrap(),
    );
    let mut halves = 0;
    for z in 0..to.z {
        for y in 0..to.y {
            for x in 0..to.x {
                let mut sum = 0i64;
                for (dx, dy, dz) in (0..8).map(|i| (i & 1, (i >> 1) & 1, i >> 2)) {
                    sum += f(2 * x + dx, 2 * y + dy, 2 * z + dz);
                }
                let mean = sum as f64 / 8.0;
                halves += (mean.fract().abs() == 0.5) as u32;
                assert_eq!(rv.get(x, y, z) as f64, mean.round(), "i16 at {x},{y},{z}");
                assert_eq!(
                    ru.get(x, y, z) as f64,
                    (mean + 100.0).round(),
                    "u8 at {x},{y},{z}"
                );
            }
        }
    }
    assert!(halves > 0, "the field must produce half-way means");
}
