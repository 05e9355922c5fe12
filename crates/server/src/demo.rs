//! Demo datasets generated on first start (seed-like data of each kind): a ≥ 512³ cube of blobs,
//! a time-varying spherical wave and a layered, faulted seismic cube, streamed from
//! `voltile_formats::synth` into the store in the background while the server already answers.

use crate::sync::lock;
use std::sync::Mutex;
use voltile_core::{Dims, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_store::{ImportOptions, NoProgress, Store};

/// Progress of demo-data generation, for `GET /api/status`.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct DemoStatus {
    pub pending: Vec<String>,
    pub done: Vec<String>,
    pub failed: Vec<String>,
}

/// The demo datasets for a largest edge of `size` voxels.
pub fn demo_specs(size: u64) -> Vec<(&'static str, SynthSpec)> {
    let s = size.max(8);
    let mut wave = SynthSpec::new(
        SynthKind::Wave,
        Dims::new(s / 4, s / 4, s / 4),
        VoxelType::F32,
    );
    wave.steps = 8;
    vec![
        (
            "blobs",
            SynthSpec::new(SynthKind::Blobs, Dims::new(s, s, s), VoxelType::U8),
        ),
        ("wave", wave),
        (
            "seismic",
            SynthSpec::new(
                SynthKind::Seismic,
                Dims::new(s / 2, s / 2, s * 3 / 8),
                VoxelType::I16,
            ),
        ),
    ]
}

/// Generates the missing demo datasets, one after the other (blocking; run it on a blocking
/// thread). Progress is visible in `GET /api/status`.
pub fn generate(store: &Store, status: &Mutex<DemoStatus>, size: u64) {
    let specs = demo_specs(size);
    let missing: Vec<_> = specs
        .into_iter()
        .filter(|(n, _)| store.info(n).is_err())
        .collect();
    lock(status).pending = missing.iter().map(|(n, _)| n.to_string()).collect();
    for (name, spec) in missing {
        tracing::info!(dataset = name, dims = %spec.dims, "generating demo dataset");
        let r = generator(&spec)
            .map_err(|e| e.to_string())
            .and_then(|mut rd| {
                store
                    .import(name, rd.as_mut(), &ImportOptions::default(), &NoProgress)
                    .map_err(|e| e.to_string())
            });
        let mut d = lock(status);
        d.pending.retain(|n| n != name);
        match r {
            Ok(_) => d.done.push(name.to_string()),
            Err(e) => {
                tracing::warn!(dataset = name, error = %e, "demo dataset failed");
                d.failed.push(name.to_string());
            }
        }
    }
}
