//! `voltile wall`: a wall of display tiles (`crates/cluster`, `docs/wall.md`) showing a scene
//! saved from the viewer. Built with the `mpi` feature and started by `mpirun`, every rank
//! renders its own tiles; otherwise one process renders them all. Argument syntax, the store
//! and the scene file only: the frame loop is `voltile_cluster::run_rank`.
//!
//! ```text
//! voltile wall docs/walls/2x2-mullions.toml --scene-file scene.json --frames out/
//! mpirun -np 4 voltile wall docs/walls/2x2-mullions.toml --scene-file scene.json --frames out/
//! ```

use crate::cli::StoreArg;
use crate::cmd_render::{
    check_scene_dims, frame_limits, read_scene_revision, scene_path, shade_isosurfaces,
};
use crate::commands::open_store;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;
use voltile_cluster::{Fabric, OneScene, RankSettings};
use voltile_protocol::SceneState;
use voltile_view::FrameService;

#[derive(Debug, Args)]
pub struct WallArgs {
    /// The wall file (TOML; see docs/wall.md).
    pub wall: PathBuf,
    /// The scene to show: a file holding the JSON of `GET /api/scenes/ID` (or its `state`),
    /// or the ID of a scene the store's server keeps (as `voltile render --scene`). Read by
    /// the master (rank 0) only.
    #[arg(long)]
    pub scene_file: PathBuf,
    /// The folder of the frames: `tile-<id>/frame_NNNN.png` for each tile.
    #[arg(long)]
    pub frames: PathBuf,
    /// Memory budget of each rank for the loaded volumes, bytes (as `voltile render`'s).
    #[arg(long, default_value_t = 1 << 30)]
    pub memory_budget: u64,
    #[command(flatten)]
    pub store: StoreArg,
}

/// The job's fabric: MPI when built with it (a plain process is a job of one), else one
/// process.
#[cfg(feature = "mpi")]
fn fabric() -> Result<Box<dyn Fabric>> {
    Ok(Box::new(voltile_cluster::MpiFabric::init()?))
}

#[cfg(not(feature = "mpi"))]
fn fabric() -> Result<Box<dyn Fabric>> {
    Ok(Box::new(voltile_cluster::SingleProcess))
}

pub fn run(a: WallArgs, quiet: bool) -> Result<()> {
    let fabric = fabric()?;
    // Every rank reads and checks the wall itself, and opens the store; all agree on the start,
    // so that a bad file or a wrong rank count stops each of them with its error.
    let setup = voltile_cluster::read_wall(&a.wall)
        .map_err(anyhow::Error::from)
        .and_then(|wall| {
            wall.check_world(fabric.size())?;
            Ok((wall, open_store(&a.store)?))
        })
        .map_err(|e| format!("{e:#}"));
    let (wall, store) = voltile_cluster::start_together(fabric.as_ref(), setup)?;

    // The master's one revision: the saved scene, for the dataset it names (an error reading
    // it stops every rank).
    let mut feed = OneScene(None);
    if fabric.rank() == 0 {
        let path = scene_path(&store, &a.scene_file);
        let read = read_scene_revision(&path).and_then(|(rev, mut state)| {
            let info = store
                .info(&state.dataset)
                .with_context(|| format!("{}: opening its dataset", path.display()))?;
            check_scene_dims(&path, &state, &state.dataset, &info)?;
            shade_isosurfaces(&mut state);
            Ok((rev, state))
        });
        feed.0 = Some(read.map_err(|e| format!("{e:#}")));
    }

    // One frame service per dataset (and lens presence, which sets the budgets' split).
    let mut service: Option<((String, bool), Arc<FrameService>)> = None;
    let mut service_for = |state: &SceneState| -> Result<Arc<FrameService>, String> {
        let key = (state.dataset.clone(), state.lens.is_some());
        if let Some((k, s)) = &service
            && *k == key
        {
            return Ok(s.clone());
        }
        let info = store
            .info(&state.dataset)
            .map_err(|e| format!("opening dataset {}: {e}", state.dataset))?;
        let limits = frame_limits(a.memory_budget, info.voxel_type.size_bytes() as u64, key.1);
        let s = Arc::new(
            FrameService::new(Arc::new(store.clone()), limits).map_err(|e| e.to_string())?,
        );
        service = Some((key, s.clone()));
        Ok(s)
    };
    let presented = voltile_cluster::run_rank(
        &wall,
        fabric.as_ref(),
        &mut service_for,
        &mut feed,
        RankSettings {
            frames_dir: &a.frames,
            overlays: None,
            log: !quiet,
        },
    )?;
    if !quiet && fabric.rank() == 0 {
        voltile_cluster::log_line(&format!(
            "wall: {} tiles, {} frame(s) in {}",
            wall.tiles.len(),
            presented.len(),
            a.frames.display()
        ));
    }
    Ok(())
}
