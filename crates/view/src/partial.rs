//! Lens reads in progress that frames may show in part ([`PartialReads`]): on a slow link
//! ([`crate::StreamSettings::lens_wait`]) a view's lens is read in the background slab by slab,
//! the slab holding the lens centre first and then outwards ([`slab_order`]), so what has
//! arrived is always one run of whole slabs around the centre. A frame that may not wait for
//! the lens draws that run as its lens, in front of the coarser context, which stands in for
//! the slabs still to come; each later frame shows more of it, until the whole lens is in the
//! cache and the complete frame goes out.
//!
//! The volume of a read in progress lives here, not in the volume cache: the read's claim in
//! the cache holds its place there (a frame that needs the whole lens waits for it), and the
//! volume, filled in place slab by slab, becomes the cached render volume when the last slab is
//! in (moved out, not copied).

use crate::cache::VolumeKey;
use crate::error::ViewError;
use crate::locks::lock;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use voltile_core::{AnyVolume, Region, VoxelType};

/// The order in which a read of `region` goes through its z-slabs (`(z0, z1)`, absolute z,
/// ends on multiples of `thick`): by the distance of the slab's middle from the region's
/// middle, the lower first on a tie. Each side is taken nearest first, so the slabs read so
/// far are always one run around the middle slab.
pub(crate) fn slab_order(region: &Region, thick: u64) -> Vec<(u64, u64)> {
    let thick = thick.max(1);
    let mut slabs = Vec::new();
    let mut z = region.min[2];
    while z < region.max[2] {
        let z1 = ((z / thick + 1) * thick).min(region.max[2]);
        slabs.push((z, z1));
        z = z1;
    }
    // Twice the middles, to stay in whole numbers.
    let mid = region.min[2] + region.max[2];
    slabs.sort_by_key(|&(a, b)| ((a + b).abs_diff(mid), a));
    slabs
}

/// One read in progress: the region's volume (`None` once finished) and the run of z it holds
/// so far.
struct Partial {
    ty: VoxelType,
    region: Region,
    vol: Option<AnyVolume>,
    /// The z read so far, `[z0, z1)`; empty (`z0 == z1`) before the first slab.
    z0: u64,
    z1: u64,
}

impl Partial {
    /// Bytes of one z-slice of the region.
    fn slice_bytes(&self) -> usize {
        (self.region.dims().x * self.region.dims().y) as usize * self.ty.size_bytes()
    }

    /// The region read so far; `None` before the first slab.
    fn run(&self) -> Option<Region> {
        let mut sub = self.region;
        (sub.min[2], sub.max[2]) = (self.z0, self.z1);
        (self.z1 > self.z0).then_some(sub)
    }

    /// Where z `z` starts in `bytes`.
    fn at(&self, z: u64) -> usize {
        z.saturating_sub(self.region.min[2]) as usize * self.slice_bytes()
    }
}

/// The lens reads in progress of a frame service, by volume key (one per key: the cache's
/// claim makes a read the only one of its volume).
#[derive(Default)]
pub(crate) struct PartialReads {
    reads: Mutex<HashMap<VolumeKey, Arc<Mutex<Partial>>>>,
}

/// A read registered in [`PartialReads`]: slabs go in with [`PartialRead::put`], the whole
/// volume comes out with [`PartialRead::finish`]; dropped, it leaves the registry.
pub(crate) struct PartialRead<'a> {
    reads: &'a PartialReads,
    key: VolumeKey,
    part: Arc<Mutex<Partial>>,
}

impl PartialReads {
    /// Registers the read of `region` (samples of type `ty`) under `key`, its volume made now
    /// (zeros, so its pages are taken as the slabs come in).
    pub(crate) fn start(&self, key: VolumeKey, ty: VoxelType, region: Region) -> PartialRead<'_> {
        let part = Arc::new(Mutex::new(Partial {
            ty,
            region,
            vol: Some(AnyVolume::zeros(ty, region.dims())),
            z0: region.min[2],
            z1: region.min[2],
        }));
        lock(&self.reads).insert(key.clone(), part.clone());
        PartialRead {
            reads: self,
            key,
            part,
        }
    }

    /// What has arrived of the read under `key`: the run of slabs read so far (its region,
    /// of the read's level) as a volume, copied out; `None` when no such read is going on or
    /// nothing has arrived yet.
    pub(crate) fn arrived(&self, key: &VolumeKey) -> Option<(Region, AnyVolume)> {
        let part = lock(&self.reads).get(key).cloned()?;
        let p = lock(&part);
        let sub = p.run()?;
        let bytes = &p.vol.as_ref()?.as_bytes()[p.at(p.z0)..p.at(p.z1)];
        let vol = AnyVolume::from_bytes(p.ty, sub.dims(), bytes).ok()?;
        Some((sub, vol))
    }

    /// The region read so far under `key` (of the read's level; `None` when no such read is
    /// going on or nothing has arrived): a view's loop compares it with its last frame's lens
    /// to tell whether more has arrived.
    pub(crate) fn extent(&self, key: &VolumeKey) -> Option<Region> {
        let part = lock(&self.reads).get(key).cloned()?;
        lock(&part).run()
    }
}

impl PartialRead<'_> {
    /// The slab `z0..z1` (absolute z, next to the run read so far, or the first) in: its
    /// native-endian bytes.
    pub(crate) fn put(&self, z0: u64, z1: u64, slab: &[u8]) -> Result<(), ViewError> {
        let mut p = lock(&self.part);
        let at = p.at(z0);
        let fits = z0 < z1
            && z0 >= p.region.min[2]
            && z1 <= p.region.max[2]
            && slab.len() == (z1 - z0) as usize * p.slice_bytes()
            && (p.z0 == p.z1 || z1 == p.z0 || z0 == p.z1);
        if !fits {
            return Err(ViewError::Internal(format!(
                "lens read of {}: slab {z0}..{z1} ({} bytes) after {}..{}",
                p.region,
                slab.len(),
                p.z0,
                p.z1
            )));
        }
        let Some(vol) = p.vol.as_mut() else {
            return Err(ViewError::Internal(format!(
                "lens read of {}: a slab after the read finished",
                p.region
            )));
        };
        vol.as_bytes_mut()[at..at + slab.len()].copy_from_slice(slab);
        if p.z0 == p.z1 {
            (p.z0, p.z1) = (z0, z1);
        } else {
            p.z0 = p.z0.min(z0);
            p.z1 = p.z1.max(z1);
        }
        Ok(())
    }

    /// The whole volume, once every slab is in.
    pub(crate) fn finish(self) -> Result<AnyVolume, ViewError> {
        let mut p = lock(&self.part);
        if (p.z0, p.z1) != (p.region.min[2], p.region.max[2]) {
            return Err(ViewError::Internal(format!(
                "lens read of {}: only z {}..{} arrived",
                p.region, p.z0, p.z1
            )));
        }
        let region = p.region;
        p.vol
            .take()
            .ok_or_else(|| ViewError::Internal(format!("lens read of {region}: finished twice")))
    }
}

impl Drop for PartialRead<'_> {
    fn drop(&mut self) {
        lock(&self.reads.reads).remove(&self.key);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Slabs go from the middle out, each side nearest first, so what has been read is one
    /// run; the run comes out as a volume of those samples, the whole once all are in.
    #[test]
    fn slabs_go_from_the_middle_out_and_the_run_read_comes_out() {
        let r = Region::new([0, 0, 8], [2, 3, 40]);
        assert_eq!(
            slab_order(&r, 16),
            vec![(16, 32), (8, 16), (32, 40)],
            "middle 24: 16..32 first, then the tie 8..16 (lower) and 32..40"
        );
        let r5 = Region::new([0, 0, 0], [1, 1, 10]);
        let order = slab_order(&r5, 2);
        assert_eq!(order[0], (4, 6));
        for k in 1..=order.len() {
            let mut zs: Vec<u64> = order[..k].iter().flat_map(|s| [s.0, s.1]).collect();
            zs.sort();
            let (lo, hi) = (zs[0], zs[zs.len() - 1]);
            let covered: u64 = order[..k].iter().map(|s| s.1 - s.0).sum();
            assert_eq!(
                covered,
                hi - lo,
                "the first {k} slabs are one run: {order:?}"
            );
        }

        let reads = PartialReads::default();
        let key = VolumeKey {
            dataset: "d".into(),
            generation: "g".into(),
            level: 0,
            t: 0,
            region: Some(r),
            seen: None,
        };
        let sample = |z: u64, i: usize| (z as u16) * 10 + i as u16;
        let slab_bytes = |z0: u64, z1: u64| -> Vec<u8> {
            let v: Vec<u16> = (z0..z1)
                .flat_map(|z| (0..6).map(move |i| sample(z, i)))
                .collect();
            bytemuck::cast_slice(&v).to_vec()
        };
        {
            let read = reads.start(key.clone(), VoxelType::U16, r);
            assert!(reads.arrived(&key).is_none(), "nothing yet");
            read.put(16, 32, &slab_bytes(16, 32)).unwrap();
            let (sub, v) = reads.arrived(&key).unwrap();
            assert_eq!(sub, Region::new([0, 0, 16], [2, 3, 32]));
            let v = v.downcast_ref::<u16>().unwrap();
            assert_eq!(v.get(1, 2, 3), sample(19, 5));
            // A slab that is not next to the run is refused.
            assert!(read.put(36, 40, &slab_bytes(36, 40)).is_err());
            read.put(8, 16, &slab_bytes(8, 16)).unwrap();
            read.put(32, 40, &slab_bytes(32, 40)).unwrap();
            assert_eq!(reads.extent(&key), Some(r));
            let whole = read.finish().unwrap();
            let whole = whole.downcast_ref::<u16>().unwrap();
            assert_eq!(whole.get(0, 1, 31), sample(39, 2));
        }
        assert!(
            reads.extent(&key).is_none(),
            "a read gone leaves the registry"
        );
    }
}
