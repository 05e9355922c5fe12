//! Operations on stored datasets against independent truths: the same kernels applied to the
//! whole level read in one piece, and direct region reads.
#![allow(clippy::unwrap_used)]

use voltile_core::{Dims, Region, Spacing, Volume, VoxelType};
use voltile_formats::MemoryReader;
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_ops::{ReadLevel, Selection};
use voltile_store::{Dataset, ImportOptions, NoProgress, Store};

fn store_with(
    kind: SynthKind,
    dims: Dims,
    ty: VoxelType,
    spacing: Spacing,
) -> (tempfile::TempDir, Store, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&dir.path().join("store")).unwrap();
    let mut reader = generator(&SynthSpec::new(kind, dims, ty)).unwrap();
    // Re-wrap to set the spacing: generators are isotropic.
    let mut buf = vec![0u8; reader.header().step_bytes() as usize];
    reader.read_slices(&mut buf).unwrap();
    let vol = voltile_core::AnyVolume::from_bytes(ty, dims, &buf).unwrap();
    let mut mem = MemoryReader::new(vol, spacing, "test");
    store
        .import("src", &mut mem, &ImportOptions::default(), &NoProgress)
        .unwrap();
    let ds = store.dataset("src").unwrap();
    (dir, store, ds)
}

#[test]
fn crop_equals_direct_region_read() {
    let (_d, store, ds) = store_with(
        SynthKind::Blobs,
        Dims::new(50, 40, 90),
        VoxelType::U16,
        Spacing::default(),
    );
    let region = Region::new([3, 5, 7], [47, 33, 88]);
    voltile_ops::derive_crop(
        &store,
        &ds,
        0,
        0..1,
        region,
        "roi",
        &ImportOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let roi = store.dataset("roi").unwrap();
    assert_eq!(roi.info().dims, region.dims());
    let got = roi.read_region(0, 0, &region.dims().full_region()).unwrap();
    let want = ds.read_region(0, 0, &region).unwrap();
    assert_eq!(got, want);
}

#[test]
fn streamed_gradient_equals_whole_volume_gradient() {
    // 150 slices: three slabs, so two slab seams with halos.
    let spacing = Spacing {
        x: 1.0,
        y: 0.5,
        z: 2.0,
    };
    let dims = Dims::new(33, 20, 150);
    let (_d, store, ds) = store_with(SynthKind::Blobs, dims, VoxelType::U8, spacing);
    voltile_ops::derive_gradient_magnitude(
        &store,
        &ds,
        0,
        0..1,
        dims.full_region(),
        "grad",
        &ImportOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let g = store.dataset("grad").unwrap();
    assert_eq!(g.info().voxel_type, VoxelType::F32);
    assert_eq!(g.info().spacing, spacing);
    let got = g.read_region(0, 0, &dims.full_region()).unwrap();
    let whole = ds.read_region(0, 0, &dims.full_region()).unwrap();
    let want = voltile_process::any::gradient_magnitude(&whole, spacing, u64::MAX).unwrap();
    assert_eq!(
        got.as_bytes(),
        voltile_core::AnyVolume::from(want).as_bytes()
    );

    // A region is differentiated as a volume of its own.
    let region = Region::new([4, 2, 30], [29, 18, 140]);
    voltile_ops::derive_gradient_magnitude(
        &store,
        &ds,
        0,
        0..1,
        region,
        "grad_roi",
        &ImportOptions::default(),
        &NoProgress,
    )
    .unwrap();
    let got = store
        .dataset("grad_roi")
        .unwrap()
        .read_region(0, 0, &region.dims().full_region())
        .unwrap();
    let part = ds.read_region(0, 0, &region).unwrap();
    let want = voltile_process::any::gradient_magnitude(&part, spacing, u64::MAX).unwrap();
    assert_eq!(
        got.as_bytes(),
        voltile_core::AnyVolume::from(want).as_bytes()
    );
}

#[test]
fn resample_keeps_extent_and_matches_the_kernel() {
    let dims = Dims::new(64, 48, 40);
    let (_d, store, ds) = store_with(
        SynthKind::MarschnerLobb,
        dims,
        VoxelType::F32,
        Spacing {
            x: 1.0,
            y: 1.0,
            z: 2.0,
        },
    );
    let to = Dims::new(20, 30, 50);
    voltile_ops::derive_resample(
        &store,
        &ds,
        dims.full_region(),
        to,
        0..1,
        "small",
        &ImportOptions::default(),
        &NoProgress,
        1 << 30,
    )
    .unwrap();
    let r = store.dataset("small").unwrap();
    let info = r.info();
    assert_eq!(info.dims, to);
    assert!((info.spacing.x * 20.0 - 64.0).abs() < 1e-9);
    assert!((info.spacing.z * 50.0 - 80.0).abs() < 1e-9);
    // z grows (40 → 50), so level 0 is the source.
    let src = ds.read_region(0, 0, &dims.full_region()).unwrap();
    let want = voltile_process::any::resample(&src, to, 1 << 30).unwrap();
    assert_eq!(r.read_region(0, 0, &to.full_region()).unwrap(), want);
    // Absurd targets are refused before anything is allocated.
    let err = voltile_ops::derive_resample(
        &store,
        &ds,
        dims.full_region(),
        Dims::new(1_000_000, 1_000_000, 1_000_000),
        0..1,
        "huge",
        &ImportOptions::default(),
        &NoProgress,
        1 << 30,
    )
    .unwrap_err();
    assert!(err.to_string().contains("limit"), "{err}");
    assert!(store.dataset("huge").is_err());
}

#[test]
fn streamed_isosurface_equals_one_piece() {
    let dims = Dims::new(40, 44, 140);
    let (_d, _store, ds) = store_with(SynthKind::Sphere, dims, VoxelType::F32, Spacing::default());
    let sel = Selection::resolve(ds.info(), ReadLevel::Level(0), None, None, u64::MAX).unwrap();
    let streamed = voltile_ops::isosurface(&ds, &sel, 18.0).unwrap();
    let whole = ds.read_region(0, 0, &dims.full_region()).unwrap();
    let opts = voltile_process::IsoOptions::new(18.0);
    let one = voltile_process::any::isosurface(&whole, &opts).unwrap();
    assert!(!one.mesh.indices.is_empty());
    assert_eq!(streamed.mesh, one.mesh);
    // Every vertex lies near the sphere of radius 18 about the centre ((n − 1) / 2).
    let c = [19.5f32, 21.5, 69.5];
    for p in &streamed.mesh.positions {
        let r = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
        assert!((r - 18.0).abs() < 0.6, "vertex {p:?} at radius {r}");
    }
}

#[test]
fn auto_level_fits_the_memory_limit() {
    let (_d, _store, ds) = store_with(
        SynthKind::Blobs,
        Dims::new(128, 128, 128),
        VoxelType::U8,
        Spacing::default(),
    );
    let info = ds.info();
    assert_eq!(info.levels.len(), 2);
    // Level-1 voxel 3 covers level-0 voxels 6 and 7: its centre sits at 6.5.
    let o = voltile_ops::physical_origin(info, 1, &Region::new([3, 0, 1], [4, 1, 2]));
    assert_eq!(o, [6.5, 0.5, 2.5]);
    assert_eq!(
        voltile_ops::physical_origin(info, 0, &Region::new([3, 0, 1], [4, 1, 2])),
        [3.0, 0.0, 1.0]
    );
    let s = Selection::resolve(info, ReadLevel::Auto, None, None, 300_000).unwrap();
    assert_eq!(s.level, 1);
    assert_eq!(s.region, Region::new([0; 3], [64, 64, 64]));
    let s = Selection::resolve(
        info,
        ReadLevel::Auto,
        None,
        Some(Region::new([0, 0, 0], [60, 60, 60])),
        300_000,
    )
    .unwrap();
    assert_eq!(s.level, 0);
    let s = Selection::resolve(
        info,
        ReadLevel::Auto,
        None,
        Some(Region::new([10, 10, 10], [128, 128, 128])),
        300_000,
    )
    .unwrap();
    assert_eq!(
        (s.level, s.region),
        (1, Region::new([5, 5, 5], [64, 64, 64]))
    );
    assert!(Selection::resolve(info, ReadLevel::Level(9), None, None, 1).is_err());
    assert!(Selection::resolve(info, ReadLevel::Level(0), Some(1), None, 1).is_err());
    assert!(
        Selection::resolve(
            info,
            ReadLevel::Level(0),
            None,
            Some(Region::new([0; 3], [129, 1, 1])),
            1
        )
        .is_err()
    );
    // Statistics of a selection over the limit stream it in slabs (see tests/stream.rs).
    let big = Selection::resolve(info, ReadLevel::Level(0), None, None, 1).unwrap();
    let st = voltile_ops::statistics(&ds, &big, 1000).unwrap();
    assert_eq!(st.stats.count, 128 * 128 * 128);
}

#[test]
fn statistics_and_histograms_of_a_region() {
    let dims = Dims::new(30, 20, 10);
    let (_d, _store, ds) = store_with(SynthKind::Blobs, dims, VoxelType::U8, Spacing::default());
    let region = Region::new([5, 5, 2], [25, 15, 9]);
    let sel =
        Selection::resolve(ds.info(), ReadLevel::Level(0), None, Some(region), u64::MAX).unwrap();
    let direct = ds.read_region(0, 0, &region).unwrap();
    let v: &Volume<u8> = direct.downcast_ref().unwrap();
    let st = voltile_ops::statistics(&ds, &sel, u64::MAX).unwrap();
    assert_eq!(st.stats.count, region.voxels());
    assert_eq!(st.stats.max, *v.data().iter().max().unwrap() as f64);
    let h = voltile_ops::histogram_1d(&ds, &sel, 64, None, u64::MAX).unwrap();
    assert_eq!(h.total() + h.outside, region.voxels());
    let h2 = voltile_ops::histogram_2d(&ds, &sel, &Default::default(), u64::MAX).unwrap();
    assert_eq!(h2.total() + h2.outside, region.voxels());
}
