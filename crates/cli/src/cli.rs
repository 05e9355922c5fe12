//! Command-line syntax (clap derive). Values are parsed into Voltile's own types here, so a typo
//! is reported by clap with the offending flag before any work starts.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use voltile_core::{Dims, Endian, Region, Spacing, VoxelType};

#[derive(Debug, Parser)]
#[command(
    name = "voltile",
    version,
    about = "Interactive browsing of volume data too big for one viewer"
)]
pub struct Cli {
    /// More log output (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// No progress bars, errors only.
    #[arg(short, long, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Args, Clone)]
pub struct StoreArg {
    /// The dataset store (default: $VOLTILE_STORE, else the per-user data directory): a
    /// directory; a Voltile server's datasets read over HTTP, `http://host:port` (its
    /// export `/zarr/`; read only; the server's access token from $VOLTILE_TOKEN); or a
    /// prefix in S3-compatible object storage, `s3://bucket/prefix` (read and written;
    /// credentials, region and endpoint from the AWS_* variables). `--data` is another name
    /// for it.
    #[arg(long, alias = "data", env = "VOLTILE_STORE", global = true)]
    pub store: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write a deterministic synthetic volume (blobs, marschner-lobb, seismic, sphere, wave).
    Generate(GenerateArgs),
    /// Import a volume file (or files: time steps, TIFF slices) into the store under a name.
    Import(ImportArgs),
    /// List the datasets in the store.
    List(ListArgs),
    /// Show everything known about one dataset.
    Info(InfoArgs),
    /// Write a region of a dataset (any level, time step) to a file (.raw, .gz, .rle, .nrrd, .nhdr).
    Export(ExportArgs),
    /// Remove a dataset from the store.
    Remove(RemoveArgs),
    /// Store a region of a dataset (any level, time steps) as a new dataset.
    Crop(crate::cmd_process::CropArgs),
    /// Store a dataset resampled to new dims (extent kept) as a new dataset.
    Resample(crate::cmd_process::ResampleArgs),
    /// Store the gradient magnitude (f32, physical units) of a dataset as a new dataset.
    Gradient(crate::cmd_process::GradientArgs),
    /// 1D or 2D (value × gradient magnitude) histogram as JSON or a labelled PNG.
    Histogram(crate::cmd_process::HistogramArgs),
    /// Min, max, mean, std and percentiles of a dataset or region.
    Stats(crate::cmd_process::StatsArgs),
    /// Extract an isosurface (glb, ply, obj, stl) or isopoints (ply).
    Isosurface(crate::cmd_process::IsosurfaceArgs),
    /// Render images of a dataset with the CPU ray caster (PNG, or a turntable of PNGs).
    Render(crate::cmd_render::RenderArgs),
    /// Render a keyframed movie (TOML keyframes, docs/movie.md) at full quality: numbered
    /// PNGs, or an H.264 MP4 through ffmpeg; resumable.
    Movie(crate::cmd_movie::MovieArgs),
    /// Serve the store over HTTP and WebSocket: API, scenes, streamed frames, the web viewer.
    Serve(crate::cmd_serve::ServeArgs),
    /// Show a scene on a wall of tiles (tiled displays, passive stereo): each tile in a window
    /// or as numbered PNG frames; under `mpirun` (built with the `mpi` feature) each rank
    /// renders its tiles.
    Wall(crate::cmd_wall::WallArgs),
}

#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// blobs | marschner-lobb | seismic | sphere | wave | ct-head | ct-spheres (the CT phantoms
    /// are always i16 Hounsfield units, one step: --dtype, --steps and --seed do not apply)
    pub kind: String,
    #[arg(long, default_value = "256x256x256")]
    pub dims: Dims,
    #[arg(long, default_value = "u8")]
    pub dtype: VoxelType,
    /// Time steps (for `wave`; other kinds are static).
    #[arg(long, default_value_t = 1)]
    pub steps: u64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Byte order of raw/NRRD output.
    #[arg(long)]
    pub endian: Option<Endian>,
    /// Output file; the extension picks the format (.raw .gz .rle .nrrd .nhdr). A raw, gz or rle
    /// file gets a sidecar `<file>.json` describing its layout.
    #[arg(short, long, required_unless_present = "name", conflicts_with = "name")]
    pub output: Option<PathBuf>,
    /// Instead of a file, stream the volume straight into the store under this name (no file
    /// in between: how a dataset larger than memory or disk-twice is made), with the import's
    /// defaults (64³ chunks, zstd, sharded over 4 GiB).
    #[arg(long)]
    pub name: Option<String>,
    /// Replace a dataset of that name (with --name).
    #[arg(long, requires = "name")]
    pub overwrite: bool,
    #[command(flatten)]
    pub store: StoreArg,
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// Input file(s) or glob pattern(s). Several files are the time steps of one dataset (TIFF
    /// files are the slices of one stack). A directory of TIFFs is a stack; a directory (or a list)
    /// of DICOM files is a series; a .zarr directory is an existing (OME-)Zarr image.
    #[arg(required = true)]
    pub inputs: Vec<String>,
    /// Symbolic name of the new dataset.
    #[arg(long)]
    pub name: String,
    #[command(flatten)]
    pub store: StoreArg,
    /// Grid size of headerless files (raw, gz, rle), e.g. 512x512x256.
    #[arg(long)]
    pub dims: Option<Dims>,
    /// Sample type of headerless files.
    #[arg(long)]
    pub dtype: Option<VoxelType>,
    /// Byte order of headerless files (default little).
    #[arg(long)]
    pub endian: Option<Endian>,
    /// Voxel spacing x,y,z (overrides the file's).
    #[arg(long)]
    pub spacing: Option<Spacing>,
    /// Bytes to skip at the start of a raw file.
    #[arg(long, default_value_t = 0)]
    pub header_bytes: u64,
    /// Time between steps, e.g. 10s, 250ms, 2min.
    #[arg(long, value_parser = parse_duration_seconds)]
    pub time_step: Option<f64>,
    /// Accept bytes after the declared samples (a raw, NRRD or NIfTI file longer than its
    /// data) with a warning, instead of refusing the file.
    #[arg(long)]
    pub allow_trailing: bool,
    /// The DICOM series to import (its SeriesInstanceUID) when the inputs hold several; without
    /// it, such inputs are refused with the list of their series.
    #[arg(long, value_name = "UID")]
    pub series: Option<String>,
    /// Chunk edge in voxels.
    #[arg(long, default_value_t = 64)]
    pub chunk: u64,
    /// zstd[:level] | gzip[:level] | none
    #[arg(long, default_value = "zstd")]
    pub compression: String,
    /// Group chunks into shards of N×N×N chunks (default: datasets over 4 GiB are sharded,
    /// 4³ or 2³ chunks a shard, so that they are not millions of files).
    #[arg(long, conflicts_with = "no_shard")]
    pub shard: Option<u64>,
    /// Never shard, whatever the size.
    #[arg(long)]
    pub no_shard: bool,
    /// Replace an existing dataset of the same name.
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Debug, Args)]
pub struct ListArgs {
    #[command(flatten)]
    pub store: StoreArg,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct InfoArgs {
    pub name: String,
    #[command(flatten)]
    pub store: StoreArg,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    pub name: String,
    #[command(flatten)]
    pub store: StoreArg,
    /// Pyramid level (0 = full resolution).
    #[arg(long, default_value_t = 0)]
    pub level: usize,
    /// Region x0,y0,z0:x1,y1,z1 in the chosen level's voxels (default: all).
    #[arg(long)]
    pub region: Option<Region>,
    /// Time step (default: all steps).
    #[arg(long)]
    pub time: Option<u64>,
    /// Byte order of raw/NRRD output.
    #[arg(long)]
    pub endian: Option<Endian>,
    #[arg(short, long)]
    pub output: PathBuf,
}

#[derive(Debug, Args)]
pub struct RemoveArgs {
    pub name: String,
    #[command(flatten)]
    pub store: StoreArg,
}

/// Parses `10s`, `250ms`, `2min`, `1h`, `3us` or a bare number of seconds.
pub fn parse_duration_seconds(s: &str) -> Result<f64, String> {
    let t = s.trim();
    let split =
        t.find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-' || c == '+'));
    let (num, unit) = match split {
        Some(i) => t.split_at(i),
        None => (t, "s"),
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("{s:?}: not a duration (e.g. 10s, 250ms)"))?;
    let scale = match unit.trim() {
        "s" | "sec" => 1.0,
        "ms" => 1e-3,
        "us" | "µs" => 1e-6,
        "ns" => 1e-9,
        "min" | "m" => 60.0,
        "h" => 3600.0,
        "d" => 86400.0,
        other => {
            return Err(format!(
                "{s:?}: unknown time unit {other:?} (use s, ms, us, min, h)"
            ));
        }
    };
    let secs = v * scale;
    if !(secs.is_finite() && secs > 0.0) {
        return Err(format!("{s:?}: the time step must be positive"));
    }
    Ok(secs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations() {
        assert_eq!(parse_duration_seconds("10s").unwrap(), 10.0);
        assert_eq!(parse_duration_seconds("250ms").unwrap(), 0.25);
        assert_eq!(parse_duration_seconds("2min").unwrap(), 120.0);
        assert_eq!(parse_duration_seconds("3").unwrap(), 3.0);
        assert!(parse_duration_seconds("0s").is_err());
        assert!(parse_duration_seconds("5 parsecs").is_err());
    }

    #[test]
    fn cli_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
