//! Analyses of selections larger than the memory limit, streamed in z-slabs, against the same
//! kernels on the whole selection held in memory (and, for percentiles, a sorted reference).
#![allow(clippy::unwrap_used)]

use voltile_core::{AnyVolume, Dims, Region, Spacing, Volume, Voxel};
use voltile_formats::MemoryReader;
use voltile_ops::{ReadLevel, Selection};
use voltile_process::{Hist2dOptions, VolumeStats};
use voltile_store::{Dataset, ImportOptions, NoProgress, Store};

fn store_vol(vol: AnyVolume, spacing: Spacing) -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&dir.path().join("store")).unwrap();
    let mut mem = MemoryReader::new(vol, spacing, "test");
    let opts = ImportOptions {
        chunk: 16,
        ..ImportOptions::default()
    };
    store.import("big", &mut mem, &opts, &NoProgress).unwrap();
    let ds = store.dataset("big").unwrap();
    (dir, ds)
}

/// A deterministic hash in 0..1.
fn hash(x: u64, y: u64, z: u64) -> f64 {
    let mut h = x.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ y.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= z.wrapping_mul(0x94D0_49BB_1331_11EB);
    h = (h ^ (h >> 31)).wrapping_mul(0xD6E8_FEB8_6659_FD93);
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn field(x: u64, y: u64, z: u64) -> f64 {
    let s = ((x as f64) * 0.21).sin() * ((y as f64) * 0.13).cos() + (z as f64) * 0.02;
    s + 0.3 * hash(x, y, z)
}

/// Bytes of `slices` slices of the selection: a limit that forces slabs of a few slices.
fn limit_of(dims: Dims, bytes_per: u64, slices: u64) -> u64 {
    dims.slice_voxels() * bytes_per * slices
}

fn assert_stats_match(streamed: &VolumeStats, whole: &VolumeStats) {
    let (a, b) = (streamed.stats, whole.stats);
    assert_eq!(
        (a.count, a.non_finite, a.min, a.max),
        (b.count, b.non_finite, b.min, b.max)
    );
    assert!(
        (a.mean - b.mean).abs() <= 1e-9 * b.mean.abs().max(1.0),
        "{a:?} vs {b:?}"
    );
    assert!(
        (a.std - b.std).abs() <= 1e-9 * b.std.max(1.0),
        "{a:?} vs {b:?}"
    );
    assert_eq!(
        streamed.percentiles, whole.percentiles,
        "percentiles are exact"
    );
}

fn check_all<T: Voxel>(vol: Volume<T>, region: Option<Region>, slab_slices: u64)
where
    AnyVolume: From<Volume<T>>,
{
    let dims = vol.dims();
    let sp = Spacing::from_array([1.0, 0.5, 2.0]);
    let (_d, ds) = store_vol(AnyVolume::from(vol), sp);
    let info = ds.info();
    let sel = Selection::resolve_streamed(info, ReadLevel::Auto, None, region).unwrap();
    assert_eq!(sel.level, 0, "streamed analyses read level 0");
    let rd = sel.region.dims();
    let limit = limit_of(rd, info.voxel_type.size_bytes() as u64, slab_slices);
    assert!(sel.bytes(info) > limit, "the test must stream ({dims})");
    let whole = ds.read_region(0, 0, &sel.region).unwrap();

    // Statistics and exact percentiles.
    let streamed = voltile_ops::statistics(&ds, &sel, limit).unwrap();
    let direct = voltile_process::any::statistics(&whole);
    assert_stats_match(&streamed, &direct);
    assert_stats_match(
        &streamed,
        &voltile_ops::statistics(&ds, &sel, u64::MAX).unwrap(),
    );

    // 1D histogram.
    let h = voltile_ops::histogram_1d(&ds, &sel, 37, None, limit).unwrap();
    let range = (info.stats.min, info.stats.max);
    assert_eq!(
        h,
        voltile_process::any::histogram_1d(&whole, 37, Some(range)).unwrap()
    );
    assert_eq!(h.total() + h.outside + h.non_finite, sel.region.voxels());

    // 2D histogram, with the gradient range found by a streamed pass and given.
    let opts = Hist2dOptions {
        value_bins: 64,
        grad_bins: 48,
        ..Hist2dOptions::default()
    };
    let streamed = voltile_ops::histogram_2d(&ds, &sel, &opts, limit).unwrap();
    let o = Hist2dOptions {
        spacing: sp,
        value_range: Some(range),
        ..opts
    };
    let direct = voltile_process::any::histogram_2d(&whole, &o).unwrap();
    assert_eq!(
        streamed, direct,
        "2D histogram streamed in slabs of {slab_slices}"
    );
    assert!(streamed.grad_max > 0.0);
    assert_eq!(
        streamed.total() + streamed.outside + streamed.non_finite,
        sel.region.voxels()
    );
    let given = Hist2dOptions {
        grad_range: Some((streamed.grad_max * 0.1, streamed.grad_max * 0.7)),
        ..opts
    };
    let streamed = voltile_ops::histogram_2d(&ds, &sel, &given, limit).unwrap();
    let direct = voltile_process::any::histogram_2d(
        &whole,
        &Hist2dOptions {
            spacing: sp,
            value_range: Some(range),
            ..given
        },
    )
    .unwrap();
    assert_eq!(streamed, direct);
    assert!(streamed.outside > 0);
}

#[test]
fn u8_streams_equal_in_memory() {
    let d = Dims::new(37, 23, 61);
    let v = Volume::<u8>::from_fn(d, |x, y, z| (field(x, y, z) * 60.0 + 100.0) as u8);
    check_all(v, None, 3);
}

#[test]
fn u16_region_streams_equal_in_memory() {
    let d = Dims::new(33, 29, 50);
    let v = Volume::<u16>::from_fn(d, |x, y, z| (field(x, y, z) * 9000.0 + 20000.0) as u16);
    check_all(v, Some(Region::new([2, 3, 1], [31, 27, 47])), 4);
}

#[test]
fn f32_with_nan_inf_and_ties_streams_equal_in_memory() {
    let d = Dims::new(31, 27, 45);
    let v = Volume::<f32>::from_fn(d, |x, y, z| {
        let h = hash(x, y, z);
        if h < 0.002 {
            f32::NAN
        } else if h < 0.003 {
            f32::INFINITY
        } else if h < 0.2 {
            5.0 // a heavy tie
        } else {
            (field(x, y, z) * 1000.0 + 1.0e5) as f32
        }
    });
    // The streamed percentiles also match a sorted reference (numpy's linear rule).
    let mut finite: Vec<f64> = v
        .data()
        .iter()
        .filter(|x| x.is_finite())
        .map(|&x| x as f64)
        .collect();
    finite.sort_by(f64::total_cmp);
    let (_d, ds) = store_vol(AnyVolume::from(v.clone()), Spacing::default());
    let sel = Selection::resolve_streamed(ds.info(), ReadLevel::Auto, None, None).unwrap();
    let st = voltile_ops::statistics(&ds, &sel, limit_of(d, 4, 2)).unwrap();
    assert!(st.stats.non_finite > 0);
    assert_eq!(st.stats.count as usize, finite.len());
    let p = st.percentiles.unwrap().to_array();
    for (k, q) in voltile_process::PERCENTILES.iter().enumerate() {
        let pos = q / 100.0 * (finite.len() - 1) as f64;
        let lo = pos.floor() as usize;
        let hi = (lo + 1).min(finite.len() - 1);
        let want = finite[lo] + (pos - lo as f64) * (finite[hi] - finite[lo]);
        assert_eq!(p[k], want, "p{q}");
    }
    check_all(v, None, 2);
}

#[test]
fn f64_streams_equal_in_memory() {
    let d = Dims::new(20, 20, 70);
    let v = Volume::<f64>::from_fn(d, |x, y, z| field(x, y, z) * 1e-3 - 7.0);
    check_all(v, None, 5);
}

#[test]
fn one_slice_slabs_and_a_too_small_limit_still_work() {
    let d = Dims::new(16, 16, 20);
    let v = Volume::<i16>::from_fn(d, |x, y, z| (field(x, y, z) * 3000.0) as i16 - 1000);
    // A limit below one slice: slabs of one slice (plus halos), bounded memory, same results.
    check_all(v, None, 0);
}
