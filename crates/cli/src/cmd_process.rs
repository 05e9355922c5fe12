//! The processing subcommands (crop, resample, gradient, histogram, stats, isosurface): argument
//! syntax and output formatting only; the work is `voltile-ops` over `voltile-process`.
//! (Owned by the lead engineer: helpers report changes they need instead of editing.)

use crate::cli::StoreArg;
use crate::commands::{open_store, output_format};
use crate::progress::Bar;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::PathBuf;
use voltile_core::{Dims, Region};
use voltile_ops::{DEFAULT_MEMORY_LIMIT, ReadLevel, Selection};
use voltile_process::EmptyReason;
use voltile_store::{Compression, Dataset, ImportOptions, Store};

/// Options shared by the commands that store a derived dataset.
#[derive(Debug, Args)]
pub struct DeriveOut {
    /// Symbolic name of the new dataset.
    #[arg(long = "name", value_name = "NEW_NAME")]
    pub new_name: String,
    /// Replace an existing dataset of that name.
    #[arg(long)]
    pub overwrite: bool,
    /// zstd[:level] | gzip[:level] | none
    #[arg(long, default_value = "zstd")]
    pub compression: String,
    /// Chunk edge in voxels.
    #[arg(long, default_value_t = 64)]
    pub chunk: u64,
}

impl DeriveOut {
    fn import_options(&self) -> Result<ImportOptions> {
        let compression: Compression = self.compression.parse().map_err(anyhow::Error::msg)?;
        Ok(ImportOptions {
            chunk: self.chunk,
            compression,
            overwrite: self.overwrite,
            ..ImportOptions::default()
        })
    }
}

#[derive(Debug, Args)]
pub struct CropArgs {
    /// The dataset to crop.
    pub dataset: String,
    /// Region x0,y0,z0:x1,y1,z1 in the chosen level's voxels.
    #[arg(long)]
    pub region: Region,
    /// Pyramid level to crop from.
    #[arg(long, default_value_t = 0)]
    pub level: usize,
    /// Only this time step (default: all).
    #[arg(long)]
    pub time: Option<u64>,
    #[command(flatten)]
    pub out: DeriveOut,
    #[command(flatten)]
    pub store: StoreArg,
}

#[derive(Debug, Args)]
pub struct ResampleArgs {
    pub dataset: String,
    /// Region x0,y0,z0:x1,y1,z1 in level-0 voxels (default: the whole volume).
    #[arg(long)]
    pub region: Option<Region>,
    /// Target size, e.g. 128x128x128 (trilinear, cell-centred; whole-factor shrinking is a box filter).
    #[arg(long)]
    pub dims: Dims,
    /// Only this time step (default: all).
    #[arg(long)]
    pub time: Option<u64>,
    /// Most bytes to hold in memory (source level plus result).
    #[arg(long, default_value_t = DEFAULT_MEMORY_LIMIT)]
    pub memory_limit: u64,
    #[command(flatten)]
    pub out: DeriveOut,
    #[command(flatten)]
    pub store: StoreArg,
}

#[derive(Debug, Args)]
pub struct GradientArgs {
    pub dataset: String,
    /// Region x0,y0,z0:x1,y1,z1 in the level's voxels (default: the whole level).
    #[arg(long)]
    pub region: Option<Region>,
    /// Pyramid level to differentiate.
    #[arg(long, default_value_t = 0)]
    pub level: usize,
    /// Only this time step (default: all).
    #[arg(long)]
    pub time: Option<u64>,
    #[command(flatten)]
    pub out: DeriveOut,
    #[command(flatten)]
    pub store: StoreArg,
}

/// Where an analysis reads: level, region, time step, memory limit.
#[derive(Debug, Args)]
pub struct SelectArgs {
    /// Pyramid level, or `auto`: level 0, full resolution (selections larger than the memory
    /// limit are streamed in z-slabs; regions are given in level-0 voxels).
    #[arg(long, default_value = "auto", value_parser = parse_level_choice)]
    pub level: ReadLevel,
    /// Region x0,y0,z0:x1,y1,z1 (default: the whole volume).
    #[arg(long)]
    pub region: Option<Region>,
    /// Time step.
    #[arg(long)]
    pub time: Option<u64>,
    /// Most bytes to hold in memory; a larger selection is read in z-slabs (statistics of
    /// 32-bit and float data then read it three or more times).
    #[arg(long, default_value_t = DEFAULT_MEMORY_LIMIT)]
    pub memory_limit: u64,
}

impl SelectArgs {
    fn resolve(&self, ds: &Dataset) -> Result<Selection> {
        Ok(Selection::resolve_streamed(
            ds.info(),
            self.level,
            self.time,
            self.region,
        )?)
    }
}

fn parse_level_choice(s: &str) -> Result<ReadLevel, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(ReadLevel::Auto);
    }
    s.parse::<usize>()
        .map(ReadLevel::Level)
        .map_err(|_| format!("{s:?}: expected a level number or `auto`"))
}

#[derive(Debug, Args)]
pub struct HistogramArgs {
    pub dataset: String,
    /// Value × gradient-magnitude histogram instead of values only.
    #[arg(long = "2d")]
    pub two_d: bool,
    /// Bins: N (1D) or VxG (2D), e.g. 256x256.
    #[arg(long)]
    pub bins: Option<String>,
    /// Log-scaled counts, ln(1 + count), in the JSON and the picture (bar heights of a 1D
    /// picture, colours of a 2D one).
    #[arg(long)]
    pub log: bool,
    #[command(flatten)]
    pub select: SelectArgs,
    /// Write the histogram to a file, in the format its extension names: .json (the JSON that
    /// is otherwise printed) or .png (a picture with labelled axes: bars for 1D, colours for
    /// --2d). Without it, JSON goes to stdout.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Also print the JSON to stdout when -o is given.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub store: StoreArg,
}

#[derive(Debug, Args)]
pub struct StatsArgs {
    pub dataset: String,
    #[command(flatten)]
    pub select: SelectArgs,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub store: StoreArg,
}

#[derive(Debug, Args)]
pub struct IsosurfaceArgs {
    pub dataset: String,
    /// The isovalue k of F(x, y, z) = k.
    #[arg(long = "level", value_name = "VALUE", allow_negative_numbers = true)]
    pub value: f64,
    /// Output mesh: .glb, .ply, .obj or .stl (with --points: .ply).
    #[arg(short, long)]
    pub output: PathBuf,
    /// One point (with normal) per crossing cell instead of triangles.
    #[arg(long)]
    pub points: bool,
    /// Pyramid level to extract from (0 = full resolution).
    #[arg(long, default_value_t = 0)]
    pub resolution: usize,
    /// Region x0,y0,z0:x1,y1,z1 in that level's voxels.
    #[arg(long)]
    pub region: Option<Region>,
    #[arg(long)]
    pub time: Option<u64>,
    /// Most bytes to hold in memory (isopoints only; surfaces stream).
    #[arg(long, default_value_t = DEFAULT_MEMORY_LIMIT)]
    pub memory_limit: u64,
    #[command(flatten)]
    pub store: StoreArg,
}

fn times_of(ds: &Dataset, time: Option<u64>) -> std::ops::Range<u64> {
    match time {
        Some(t) => t..t + 1,
        None => 0..ds.info().time_steps,
    }
}

fn open(store: &StoreArg, name: &str) -> Result<(Store, Dataset)> {
    let store = open_store(store)?;
    let ds = store.dataset(name)?;
    Ok((store, ds))
}

fn report(quiet: bool, info: &voltile_store::DatasetInfo) {
    if !quiet {
        eprintln!(
            "stored {:?}: {} {}, {} level{}",
            info.name,
            info.dims,
            info.voxel_type,
            info.levels.len(),
            if info.levels.len() == 1 { "" } else { "s" }
        );
    }
}

pub fn crop(a: CropArgs, quiet: bool) -> Result<()> {
    let (store, ds) = open(&a.store, &a.dataset)?;
    let info = voltile_ops::derive_crop(
        &store,
        &ds,
        a.level,
        times_of(&ds, a.time),
        a.region,
        &a.out.new_name,
        &a.out.import_options()?,
        &Bar::new(quiet),
    )?;
    report(quiet, &info);
    Ok(())
}

pub fn resample(a: ResampleArgs, quiet: bool) -> Result<()> {
    let (store, ds) = open(&a.store, &a.dataset)?;
    let region = a.region.unwrap_or(ds.info().dims.full_region());
    let info = voltile_ops::derive_resample(
        &store,
        &ds,
        region,
        a.dims,
        times_of(&ds, a.time),
        &a.out.new_name,
        &a.out.import_options()?,
        &Bar::new(quiet),
        a.memory_limit,
    )?;
    report(quiet, &info);
    Ok(())
}

pub fn gradient(a: GradientArgs, quiet: bool) -> Result<()> {
    let (store, ds) = open(&a.store, &a.dataset)?;
    let dims = ds.info().level(a.level).map(|l| l.dims).with_context(|| {
        format!(
            "{:?} has levels 0..{}, not {}",
            a.dataset,
            ds.info().levels.len().saturating_sub(1),
            a.level
        )
    })?;
    let info = voltile_ops::derive_gradient_magnitude(
        &store,
        &ds,
        a.level,
        times_of(&ds, a.time),
        a.region.unwrap_or(dims.full_region()),
        &a.out.new_name,
        &a.out.import_options()?,
        &Bar::new(quiet),
    )?;
    report(quiet, &info);
    Ok(())
}

fn parse_bins(s: Option<&str>, two_d: bool) -> Result<(usize, usize)> {
    let Some(s) = s else {
        return Ok(if two_d {
            voltile_ops::HIST2D_DEFAULT_BINS
        } else {
            (voltile_ops::HIST1D_DEFAULT_BINS, 1)
        });
    };
    let parts: Vec<&str> = s.split(['x', 'X', '×']).collect();
    let n = |t: &str| -> Result<usize> {
        let v: usize = t
            .trim()
            .parse()
            .with_context(|| format!("--bins {s:?}: {t:?} is not a number"))?;
        if !(1..=4096).contains(&v) {
            bail!("--bins {s:?}: each count must be 1..=4096");
        }
        Ok(v)
    };
    match (parts.as_slice(), two_d) {
        ([v], false) => Ok((n(v)?, 1)),
        ([v], true) => Ok((n(v)?, n(v)?)),
        ([v, g], true) => Ok((n(v)?, n(g)?)),
        _ => bail!("--bins {s:?}: expected N for a 1D histogram or VxG for --2d"),
    }
}

/// What `histogram -o` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HistogramFile {
    Json,
    Picture,
}

pub fn histogram(a: HistogramArgs, quiet: bool) -> Result<()> {
    let file = match &a.output {
        Some(path) => Some(output_format(
            path,
            "a histogram",
            &[
                ("json", HistogramFile::Json),
                ("png", HistogramFile::Picture),
            ],
        )?),
        None => None,
    };
    let (_store, ds) = open(&a.store, &a.dataset)?;
    let sel = a.select.resolve(&ds)?;
    let (vb, gb) = parse_bins(a.bins.as_deref(), a.two_d)?;
    if !quiet {
        eprintln!(
            "histogram of {:?} at level {} region {} time {}",
            a.dataset, sel.level, sel.region, sel.t
        );
    }
    let (json, picture) = if a.two_d {
        let opts = voltile_process::Hist2dOptions {
            value_bins: vb,
            grad_bins: gb,
            ..Default::default()
        };
        let h = voltile_ops::histogram_2d(&ds, &sel, &opts, a.select.memory_limit)?;
        let json = voltile_ops::histogram_2d_json(&a.dataset, &sel, &h, a.log);
        let plot = voltile_process::plot::PlotOptions {
            log: a.log,
            title: format!("{} level {} region {}", a.dataset, sel.level, sel.region),
            ..Default::default()
        };
        let picture = (file == Some(HistogramFile::Picture))
            .then(|| voltile_process::plot::plot_histogram_2d(&h, &plot));
        (json, picture)
    } else {
        let h = voltile_ops::histogram_1d(&ds, &sel, vb, None, a.select.memory_limit)?;
        let json = voltile_ops::histogram_1d_json(&a.dataset, &sel, &h, a.log);
        let plot = voltile_process::plot::PlotOptions {
            log: a.log,
            title: format!("{} level {} region {}", a.dataset, sel.level, sel.region),
            ..Default::default()
        };
        let picture = (file == Some(HistogramFile::Picture))
            .then(|| voltile_process::plot::plot_histogram_1d(&h, &plot));
        (json, picture)
    };
    if let Some(path) = &a.output {
        match picture {
            Some(pic) => voltile_formats::image::write_png(
                path,
                pic.width,
                pic.height,
                voltile_formats::image::PixelFormat::Rgb8,
                &pic.pixels,
            )?,
            None => {
                let mut text = serde_json::to_string(&json)?;
                text.push('\n');
                voltile_formats::image::write_file_atomic(path, text.as_bytes())?;
            }
        }
        if !quiet {
            eprintln!("wrote {}", path.display());
        }
    }
    if a.output.is_none() || a.json {
        println!("{}", serde_json::to_string(&json)?);
    }
    Ok(())
}

pub fn stats(a: StatsArgs, quiet: bool) -> Result<()> {
    let (_store, ds) = open(&a.store, &a.dataset)?;
    let sel = a.select.resolve(&ds)?;
    let vs = voltile_ops::statistics(&ds, &sel, a.select.memory_limit)?;
    let st = vs.stats;
    let pct = vs.percentiles.map(|p| p.to_array());
    if a.json {
        let json = voltile_ops::statistics_json(&a.dataset, &sel, &vs);
        println!("{}", serde_json::to_string(&json)?);
        return Ok(());
    }
    let _ = quiet;
    println!(
        "{:<14}{:?} level {} region {} time {}",
        "selection", a.dataset, sel.level, sel.region, sel.t
    );
    println!("{:<14}{}", "count", st.count);
    if st.non_finite > 0 {
        println!(
            "{:<14}{} NaN/Inf samples skipped",
            "non-finite", st.non_finite
        );
    }
    println!("{:<14}{} / {}", "min / max", st.min, st.max);
    println!("{:<14}{:.6} / {:.6}", "mean / std", st.mean, st.std);
    if let Some(p) = pct {
        println!(
            "{:<14}p1 {}  p5 {}  p50 {}  p95 {}  p99 {}",
            "percentiles", p[0], p[1], p[2], p[3], p[4]
        );
    }
    Ok(())
}

pub fn isosurface(a: IsosurfaceArgs, quiet: bool) -> Result<()> {
    use voltile_formats::mesh::MeshFormat;
    let mesh_format = if a.points {
        output_format(&a.output, "a point cloud", &[("ply", ())])?;
        None
    } else {
        Some(output_format(
            &a.output,
            "a mesh",
            &[
                ("glb", MeshFormat::Glb),
                ("ply", MeshFormat::Ply),
                ("obj", MeshFormat::Obj),
                ("stl", MeshFormat::Stl),
            ],
        )?)
    };
    let (_store, ds) = open(&a.store, &a.dataset)?;
    let sel = Selection::resolve(
        ds.info(),
        ReadLevel::Level(a.resolution),
        a.time,
        a.region,
        a.memory_limit,
    )?;
    let (count, what, empty) = if a.points {
        let p = voltile_ops::isopoints(&ds, &sel, a.value, a.memory_limit)?;
        voltile_formats::mesh::write_points(&a.output, &p.points)?;
        (p.points.positions.len(), "points", p.empty_reason)
    } else {
        let s = voltile_ops::isosurface(&ds, &sel, a.value)?;
        voltile_formats::mesh::write_mesh(&a.output, &s.mesh, mesh_format)?;
        (s.mesh.indices.len() / 3, "triangles", s.empty_reason)
    };
    if let Some(why) = empty {
        let why = match why {
            EmptyReason::LevelOutsideRange { min, max } => {
                format!("the value lies outside the data range [{min}, {max}]")
            }
            EmptyReason::NoCells => "the selection is thinner than 2 voxels on some axis".into(),
            EmptyReason::NoCrossing => "no cell crosses the value".into(),
        };
        eprintln!(
            "warning: isosurface {} of {:?} is empty: {why}; wrote an empty {}",
            a.value,
            a.dataset,
            a.output.display()
        );
    } else if !quiet {
        eprintln!(
            "wrote {} ({count} {what}, level {} region {})",
            a.output.display(),
            sel.level,
            sel.region
        );
    }
    Ok(())
}
