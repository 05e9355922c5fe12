//! Derived datasets: results of operations stored under new names through the store's import.
//!
//! Progress: each derive reports through the one [`Progress`] it is given. Crop and gradient
//! stream slab by slab, so the import's byte count moves while they compute. A resample
//! computes a whole time step at once, so [`derive_resample`] counts the work before the import
//! sees it too: it starts the progress with the source bytes to read, the result bytes to
//! compute and the import's bytes together, advances while it reads the source (in slabs) and
//! when a step is computed, and hands the import a view of the same count (the import's own
//! `start` is absorbed so the count does not restart).

use crate::OpsError;
use rayon::prelude::*;
use std::ops::Range;
use voltile_core::{Dims, Region, Spacing, Voxel, VoxelType, with_voxel_type};
use voltile_formats::{FormatError, VolumeHeader, VolumeReader};
use voltile_process::GradientField;
use voltile_store::{Dataset, DatasetInfo, ImportOptions, Progress, Store};

/// Slices computed at a time when a derived dataset streams.
const SLAB_SLICES: u64 = 64;

/// A [`VolumeReader`] whose slices are computed on demand, slab by slab: `produce(t, z0, z1)`
/// returns the native-endian bytes of slices `z0..z1` of time step `t`.
struct ComputedReader<F> {
    header: VolumeHeader,
    produce: F,
    slab_slices: u64,
    next_t: u64,
    next_z: u64,
    buf: Vec<u8>,
    pos: usize,
}

impl<F> ComputedReader<F>
where
    F: FnMut(u64, u64, u64) -> Result<Vec<u8>, OpsError> + Send,
{
    fn new(header: VolumeHeader, slab_slices: u64, produce: F) -> Self {
        ComputedReader {
            header,
            produce,
            slab_slices: slab_slices.max(1),
            next_t: 0,
            next_z: 0,
            buf: Vec::new(),
            pos: 0,
        }
    }
}

impl<F> VolumeReader for ComputedReader<F>
where
    F: FnMut(u64, u64, u64) -> Result<Vec<u8>, OpsError> + Send,
{
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        let mut filled = 0;
        while filled < out.len() {
            if self.pos == self.buf.len() {
                if self.next_t >= self.header.time_steps {
                    return Err(FormatError::Usage(format!(
                        "{}: read past the last slice",
                        self.header.source
                    )));
                }
                let (t, z0) = (self.next_t, self.next_z);
                let z1 = (z0 + self.slab_slices).min(self.header.dims.z);
                self.buf = (self.produce)(t, z0, z1)
                    .map_err(|e| FormatError::Usage(format!("{}: {e}", self.header.source)))?;
                self.pos = 0;
                self.next_z = z1;
                if z1 == self.header.dims.z {
                    self.next_z = 0;
                    self.next_t += 1;
                }
            }
            let n = (out.len() - filled).min(self.buf.len() - self.pos);
            out[filled..filled + n].copy_from_slice(&self.buf[self.pos..self.pos + n]);
            filled += n;
            self.pos += n;
        }
        Ok(())
    }
}

/// The [`Progress`] an import sees when its caller counted work of its own first: the import's
/// `start` is absorbed (the caller started the count with the whole total), its advances and
/// its finish go through.
struct Continued<'a>(&'a dyn Progress);

impl Progress for Continued<'_> {
    fn start(&self, _total_bytes: u64, _what: &str) {}
    fn advance(&self, bytes: u64) {
        self.0.advance(bytes);
    }
    fn finish(&self) {
        self.0.finish();
    }
}

/// Reads `region` of one level and time step in slabs of [`SLAB_SLICES`] slices, advancing
/// `progress` by each slab's bytes.
fn read_with_progress<T: Voxel>(
    ds: &Dataset,
    level: usize,
    t: u64,
    region: &Region,
    progress: &dyn Progress,
) -> Result<voltile_core::AnyVolume, OpsError>
where
    voltile_core::AnyVolume: From<voltile_core::Volume<T>>,
{
    let dims = region.dims();
    let plane = (dims.x * dims.y) as usize;
    let mut data = vec![T::default(); region.voxels() as usize];
    if plane > 0 {
        for (i, slab) in data.chunks_mut(plane * SLAB_SLICES as usize).enumerate() {
            let z0 = region.min[2] + i as u64 * SLAB_SLICES;
            let nz = (slab.len() / plane) as u64;
            let r = Region::new(
                [region.min[0], region.min[1], z0],
                [region.max[0], region.max[1], z0 + nz],
            );
            ds.read_region_into::<T>(level, t, &r, slab)?;
            progress.advance(std::mem::size_of_val(slab) as u64);
        }
    }
    Ok(voltile_core::Volume::from_vec(dims, data)?.into())
}

fn check_times(info: &DatasetInfo, times: &Range<u64>) -> Result<(), OpsError> {
    if times.is_empty() || times.end > info.time_steps {
        return Err(OpsError::Invalid(format!(
            "time steps {}..{} are not within 0..{} of {:?}",
            times.start, times.end, info.time_steps, info.name
        )));
    }
    Ok(())
}

fn check_level(info: &DatasetInfo, level: usize) -> Result<(), OpsError> {
    if level >= info.levels.len() {
        return Err(OpsError::Invalid(format!(
            "{:?} has levels 0..{}, not {level}",
            info.name,
            info.levels.len().saturating_sub(1)
        )));
    }
    Ok(())
}

/// Stores `region` of `level` (time steps `times`) of `ds` as a new dataset `name`, streamed.
#[allow(clippy::too_many_arguments)]
pub fn derive_crop(
    store: &Store,
    ds: &Dataset,
    level: usize,
    times: Range<u64>,
    region: Region,
    name: &str,
    opts: &ImportOptions,
    progress: &dyn Progress,
) -> Result<DatasetInfo, OpsError> {
    let mut reader = ds.region_reader(level, times.clone(), region)?;
    let mut opts = opts.clone();
    opts.source.get_or_insert_with(|| {
        format!(
            "crop of {} level {level} region {region} steps {}..{}",
            ds.name(),
            times.start,
            times.end
        )
    });
    Ok(store.import(name, reader.as_mut(), &opts, progress)?)
}

/// Resamples `region` (level-0 voxels) of `ds` to `to` voxels (time steps `times`) and stores the
/// result as `name`. The physical extent is kept, so the spacing changes by the ratio of sizes.
/// The source is the coarsest pyramid level at which the region is still at least `to` on every
/// axis (so nothing is upsampled from a coarse level); it and the result must fit `limit_bytes`.
#[allow(clippy::too_many_arguments)]
pub fn derive_resample(
    store: &Store,
    ds: &Dataset,
    region: Region,
    to: Dims,
    times: Range<u64>,
    name: &str,
    opts: &ImportOptions,
    progress: &dyn Progress,
    limit_bytes: u64,
) -> Result<DatasetInfo, OpsError> {
    let info = ds.info().clone();
    check_times(&info, &times)?;
    if to.is_empty() {
        return Err(OpsError::Invalid(format!("resample target {to} is empty")));
    }
    region.check_within(info.dims)?;
    let level = (0..info.levels.len())
        .rev()
        .find(|&k| {
            let d = region.at_coarser_level(k as u32).dims();
            d.x >= to.x && d.y >= to.y && d.z >= to.z
        })
        .unwrap_or(0);
    let src_region = region.at_coarser_level(level as u32);
    let src_dims = src_region.dims();
    let bytes = info.voxel_type.size_bytes() as u64;
    let needed = src_dims.voxels().saturating_mul(bytes).saturating_add(
        to.checked_voxels()
            .unwrap_or(u64::MAX)
            .saturating_mul(bytes),
    );
    if needed > limit_bytes {
        return Err(OpsError::TooLarge {
            what: format!(
                "resampling {:?} level {level} ({src_dims}) to {to}",
                info.name
            ),
            needed_bytes: needed,
            limit_bytes,
            hint: "choose smaller target dims, crop first, or raise the memory limit".into(),
        });
    }
    let s0 = info.spacing;
    let extent = region.dims();
    let spacing = Spacing {
        x: s0.x * extent.x as f64 / to.x as f64,
        y: s0.y * extent.y as f64 / to.y as f64,
        z: s0.z * extent.z as f64 / to.z as f64,
    };
    let header = VolumeHeader {
        dims: to,
        voxel_type: info.voxel_type,
        spacing,
        time_steps: times.end - times.start,
        time_step_seconds: info.time_step_seconds,
        source: format!(
            "resample of {} region {region} (level {level}) to {to}",
            info.name
        ),
        // The first new voxel's centre, in level 0's voxels (the region's).
        space: info.space_at(
            0,
            std::array::from_fn(|a| {
                let (min, n, to) = (region.min[a], extent.to_array()[a], to.to_array()[a]);
                min as f64 + 0.5 * n as f64 / to as f64 - 0.5
            }),
        ),
    };
    // One count over reading the source, computing each step and the import's bytes.
    let steps = times.end - times.start;
    let out_bytes = to.voxels().saturating_mul(bytes);
    let src_bytes = src_dims.voxels().saturating_mul(bytes);
    progress.start(
        steps.saturating_mul(src_bytes.saturating_add(out_bytes.saturating_mul(2))),
        &format!("resample {} to {name}", info.name),
    );
    let src = ds.clone();
    let first = times.start;
    let ty = info.voxel_type;
    let mut reader = ComputedReader::new(header, to.z, move |t, _z0, _z1| {
        let vol = with_voxel_type!(ty, T => read_with_progress::<T>(&src, level, first + t, &src_region, progress))?;
        let out = voltile_process::any::resample(&vol, to, limit_bytes)?;
        progress.advance(out_bytes);
        Ok(out.as_bytes().to_vec())
    });
    let mut opts = opts.clone();
    opts.source
        .get_or_insert_with(|| reader.header.source.clone());
    Ok(store.import(name, &mut reader, &opts, &Continued(progress))?)
}

/// Stores the gradient magnitude |∇v| (f32, physical units: the level's spacing divides each
/// central difference) of `region` of `level` of `ds` as `name`, the region taken as a volume of
/// its own (one-sided differences at its faces). Computed slab by slab with a one-slice halo, so
/// it works on datasets larger than memory and equals the whole-region computation.
#[allow(clippy::too_many_arguments)]
pub fn derive_gradient_magnitude(
    store: &Store,
    ds: &Dataset,
    level: usize,
    times: Range<u64>,
    region: Region,
    name: &str,
    opts: &ImportOptions,
    progress: &dyn Progress,
) -> Result<DatasetInfo, OpsError> {
    let info = ds.info().clone();
    check_level(&info, level)?;
    check_times(&info, &times)?;
    region.check_within(info.levels[level].dims)?;
    let dims = region.dims();
    let spacing = info.levels[level].spacing;
    let header = VolumeHeader {
        dims,
        voxel_type: VoxelType::F32,
        spacing,
        time_steps: times.end - times.start,
        time_step_seconds: info.time_step_seconds,
        source: format!(
            "gradient magnitude of {} level {level} region {region}",
            info.name
        ),
        space: info.space_at(level, region.min.map(|v| v as f64)),
    };
    let src = ds.clone();
    let first = times.start;
    let mut reader = ComputedReader::new(
        header,
        SLAB_SLICES,
        move |t, z0, z1| with_voxel_type!(src.info().voxel_type, T => gradient_slab::<T>(&src, level, first + t, &region, spacing, z0, z1)),
    );
    let mut opts = opts.clone();
    opts.source
        .get_or_insert_with(|| reader.header.source.clone());
    Ok(store.import(name, &mut reader, &opts, progress)?)
}

/// |∇v| of slices `z0..z1` (relative to the region) of one level and time step, reading one halo
/// slice on each side within the region.
fn gradient_slab<T: Voxel>(
    ds: &Dataset,
    level: usize,
    t: u64,
    region: &Region,
    spacing: Spacing,
    z0: u64,
    z1: u64,
) -> Result<Vec<u8>, OpsError> {
    let dims = region.dims();
    let h0 = z0.saturating_sub(1);
    let h1 = (z1 + 1).min(dims.z);
    let (lo, hi) = (region.min, region.max);
    let halo = Region::new([lo[0], lo[1], lo[2] + h0], [hi[0], hi[1], lo[2] + h1]);
    let mut data = vec![T::default(); halo.voxels() as usize];
    ds.read_region_into::<T>(level, t, &halo, &mut data)?;
    let field = GradientField::window(&data, dims, h0, dims.z, spacing)?;
    let (nx, ny) = (dims.x as usize, dims.y as usize);
    let mut out = vec![0f32; nx * ny * (z1 - z0) as usize];
    out.par_chunks_mut(nx * ny)
        .enumerate()
        .for_each(|(i, slice)| {
            let z = z0 + i as u64;
            for (y, row) in slice.chunks_mut(nx).enumerate() {
                field.magnitude_row(y, z, row);
            }
        });
    Ok(bytemuck::cast_slice(&out).to_vec())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::sync::Mutex;
    use voltile_formats::synth::{SynthKind, SynthSpec, generator};
    use voltile_store::NoProgress;

    /// Records every call.
    #[derive(Default)]
    struct Recorder(Mutex<Vec<(&'static str, u64)>>);

    impl Progress for Recorder {
        fn start(&self, total_bytes: u64, _what: &str) {
            self.0.lock().unwrap().push(("start", total_bytes));
        }
        fn advance(&self, bytes: u64) {
            self.0.lock().unwrap().push(("advance", bytes));
        }
        fn finish(&self) {
            self.0.lock().unwrap().push(("finish", 0));
        }
    }

    #[test]
    fn a_resample_counts_reading_and_computing_before_the_import_writes() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        // 40×30×150 u16, no coarser level at least 40×30×2: level 0 is the source.
        let spec = SynthSpec::new(SynthKind::Blobs, Dims::new(40, 30, 150), VoxelType::U16);
        let opts = ImportOptions {
            chunk: 16,
            ..ImportOptions::default()
        };
        store
            .import(
                "src",
                generator(&spec).unwrap().as_mut(),
                &opts,
                &NoProgress,
            )
            .unwrap();
        let ds = store.dataset("src").unwrap();
        let to = Dims::new(40, 30, 2);
        let rec = Recorder::default();
        derive_resample(
            &store,
            &ds,
            Region::new([0, 0, 0], [40, 30, 150]),
            to,
            0..1,
            "out",
            &ImportOptions::default(),
            &rec,
            1 << 30,
        )
        .unwrap();
        let calls = rec.0.into_inner().unwrap();
        let (src, out) = (40 * 30 * 150 * 2u64, 40 * 30 * 2 * 2u64);
        // One start with the whole count: source read + result computed + result imported.
        assert_eq!(calls[0], ("start", src + 2 * out));
        assert_eq!(calls.iter().filter(|c| c.0 == "start").count(), 1);
        assert_eq!(*calls.last().unwrap(), ("finish", 0));
        // The source comes in slabs of 64 slices (64, 64, 22), then the computed step, then the
        // import's bytes; they add up to the total.
        let plane = 40 * 30 * 2u64;
        assert_eq!(
            &calls[1..4],
            &[
                ("advance", 64 * plane),
                ("advance", 64 * plane),
                ("advance", 22 * plane)
            ]
        );
        assert_eq!(calls[4], ("advance", out));
        let advanced: u64 = calls.iter().filter(|c| c.0 == "advance").map(|c| c.1).sum();
        assert_eq!(advanced, src + 2 * out);
        // And the result is the kernel's.
        let want = voltile_process::any::resample(
            &ds.read_region(0, 0, &Dims::new(40, 30, 150).full_region())
                .unwrap(),
            to,
            1 << 30,
        )
        .unwrap();
        let got = store.dataset("out").unwrap();
        assert_eq!(got.read_region(0, 0, &to.full_region()).unwrap(), want);
    }
}
