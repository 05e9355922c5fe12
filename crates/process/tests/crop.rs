//! Crop into a fresh result against direct indexing, for every voxel type, at region sizes
//! below and above the size from which the copy runs on several threads, with odd offsets and
//! dims; and `crop_into` against the same truth.

#![allow(clippy::unwrap_used)]

use voltile_core::{Dims, Region, Volume, Voxel};
use voltile_process::{crop, crop_into};

/// Checks `crop(vol, r)` sample by sample against `vol.get` at the shifted position.
fn check<T: Voxel + std::fmt::Debug>(vol: &Volume<T>, r: &Region) {
    let c = crop(vol, r).unwrap();
    assert_eq!(c.dims(), r.dims());
    assert_eq!(c.data().len() as u64, r.voxels());
    let rd = r.dims();
    for z in 0..rd.z {
        for y in 0..rd.y {
            for x in 0..rd.x {
                let want = vol.get(x + r.min[0], y + r.min[1], z + r.min[2]);
                assert!(
                    c.get(x, y, z) == want,
                    "{r}: at ({x}, {y}, {z}) {:?} != {want:?}",
                    c.get(x, y, z)
                );
            }
        }
    }
    let mut buf = vec![T::default(); r.voxels() as usize];
    crop_into(vol, r, &mut buf).unwrap();
    assert!(buf == c.data(), "{r}: crop_into differs from crop");
}

/// For one voxel type: a small region, one just above 1 MiB (the parallel path starts at
/// 1 MiB), one of a single row and one of the whole volume.
fn all_sizes<T: Voxel + std::fmt::Debug>() {
    let sz = size_of::<T>() as u64;
    // Region edge so that edge^3 * size is about 1.3 MiB, odd; the volume a few samples larger.
    let e = (((1.3 * (1 << 20) as f64) / sz as f64).cbrt() as u64) | 1;
    let d = Dims::new(e + 6, e + 4, e + 3);
    // Distinct-ish values that fit every type (0..=100).
    let vol = Volume::<T>::from_fn(d, |x, y, z| {
        T::from_f64(((x * 7 + y * 13 + z * 31) % 101) as f64)
    });
    let big = Region::new([3, 1, 2], [3 + e, 1 + e, 2 + e]);
    assert!(big.voxels() * sz >= 1 << 20, "{} bytes", big.voxels() * sz);
    for r in [
        Region::new([5, 3, 1], [18, 10, 6]),
        Region::new([1, 1, 1], [2, 2, 2]),
        Region::new([0, d.y - 1, d.z - 1], [d.x, d.y, d.z]),
        Region::new([0, 0, 0], [d.x, d.y, d.z]),
        // just below 1 MiB
        Region::new([1, 2, 3], [1 + e, 2 + e, 3 + e - e / 4]),
        big,
    ] {
        check(&vol, &r);
    }
}

#[test]
fn fresh_crop_equals_direct_indexing_all_types_both_paths() {
    all_sizes::<u8>();
    all_sizes::<i8>();
    all_sizes::<u16>();
    all_sizes::<i16>();
    all_sizes::<u32>();
    all_sizes::<i32>();
    all_sizes::<f32>();
    all_sizes::<f64>();
}
