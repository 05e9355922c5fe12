//! `voltile render`: batch images of a stored dataset with the CPU ray caster (voltile-render):
//! one PNG, or a numbered turntable sequence, with an optional high-resolution lens region.
//! Argument syntax and file output only; the store adapter is `voltile_ops::StoreSource`.
//!
//! ```text
//! voltile render blobs --tf ct.json --camera az=30,el=20,dist=2.2 --size 1920x1080 -o blobs.png
//! voltile render blobs --mode mip --turntable 72 -o frames/
//! voltile render seismic --lens 200,200,100:456,456,356 --level auto --size 3840x2160 -o big.png
//! ```
//!
//! Wiring (for the lead): `mod cmd_render;`, a `Render(cmd_render::RenderArgs)` variant in
//! `cli::Command`, `Command::Render(a) => cmd_render::run(a, quiet)`, and
//! `voltile-render.workspace = true` in crates/cli/Cargo.toml.

use crate::cli::StoreArg;
use crate::commands::open_store;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};
use voltile_core::Region;
use voltile_core::camera::Camera;
use voltile_core::tf::{Preset, TransferFunction};
use voltile_ops::StoreSource;
use voltile_render::{
    BrickSource, Overlays, Quality, RenderMode, RenderSettings, RenderVolume, Scene, Shading, View,
    choose_level, load_context, load_lens, render,
};

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The dataset to render.
    pub dataset: String,
    /// Transfer function: a JSON file, or a preset (grayscale, hot, cool-warm, seismic, ct).
    /// Default: grayscale over the dataset's value range.
    #[arg(long)]
    pub tf: Option<String>,
    /// Camera orbit around the volume centre: az, el in degrees, dist in units of the volume's
    /// largest extent.
    #[arg(long, default_value = "az=30,el=20,dist=2.2")]
    pub camera: String,
    /// Image size, e.g. 1920x1080.
    #[arg(long, default_value = "1024x768")]
    pub size: String,
    /// composite | mip | iso=VALUE
    #[arg(long, default_value = "composite")]
    pub mode: String,
    /// Blinn-Phong shading with gradient normals (isosurfaces are always shaded).
    #[arg(long)]
    pub shade: bool,
    /// Samples per voxel along each ray.
    #[arg(long, default_value_t = 1.0)]
    pub samples_per_voxel: f32,
    /// Render N frames turning the camera once around; -o is then a folder.
    #[arg(long)]
    pub turntable: Option<u32>,
    /// A lens region x0,y0,z0:x1,y1,z1 (level-0 voxels) shown at a finer level.
    #[arg(long)]
    pub lens: Option<Region>,
    /// Context level, or `auto`: the finest level that fits --memory-budget.
    #[arg(long, default_value = "auto")]
    pub level: String,
    /// Memory budget for the loaded volumes, bytes (context and lens share it).
    #[arg(long, default_value_t = 1 << 30)]
    pub memory_budget: u64,
    /// Draw the bounding box, lens box and axes.
    #[arg(long)]
    pub overlays: bool,
    /// Time step.
    #[arg(long, default_value_t = 0)]
    pub time: u64,
    /// Output PNG (or folder with --turntable).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub store: StoreArg,
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X', '×'])
        .context("--size: expected WIDTHxHEIGHT, e.g. 1920x1080")?;
    let w: u32 = w
        .trim()
        .parse()
        .with_context(|| format!("--size: {w:?} is not a whole number"))?;
    let h: u32 = h
        .trim()
        .parse()
        .with_context(|| format!("--size: {h:?} is not a whole number"))?;
    Ok((w, h))
}

/// `az=30,el=20,dist=2.2` → (azimuth°, elevation°, distance in largest extents).
fn parse_camera(s: &str) -> Result<(f64, f64, f64)> {
    let (mut az, mut el, mut dist) = (30.0, 20.0, 2.2);
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (k, v) = part
            .split_once('=')
            .with_context(|| format!("--camera: {part:?} is not key=value"))?;
        let v: f64 = v
            .trim()
            .parse()
            .with_context(|| format!("--camera: {v:?} is not a number"))?;
        match k.trim() {
            "az" => az = v,
            "el" => el = v,
            "dist" => dist = v,
            other => bail!("--camera: unknown key {other:?} (expected az, el, dist)"),
        }
    }
    if !(dist > 0.0 && dist.is_finite()) {
        bail!("--camera: dist must be positive");
    }
    Ok((az, el, dist))
}

fn parse_mode(s: &str) -> Result<RenderMode> {
    Ok(match s.trim() {
        "composite" => RenderMode::Composite,
        "mip" => RenderMode::Mip,
        m if m.starts_with("iso=") => RenderMode::Isosurface {
            value: m[4..]
                .parse()
                .with_context(|| format!("--mode: {m:?}: the isovalue is not a number"))?,
        },
        m => bail!("--mode: {m:?} (expected composite, mip or iso=VALUE)"),
    })
}

fn load_tf(spec: Option<&str>, range: (f64, f64)) -> Result<TransferFunction> {
    let domain = if range.1 > range.0 {
        [range.0, range.1]
    } else {
        [range.0, range.0 + 1.0]
    };
    let Some(spec) = spec else {
        return Ok(TransferFunction::preset(Preset::Grayscale, domain));
    };
    if let Ok(p) = spec.parse::<Preset>() {
        return Ok(TransferFunction::preset(p, domain));
    }
    let text = std::fs::read_to_string(spec)
        .with_context(|| format!("reading transfer function {spec}"))?;
    TransferFunction::from_json(&text).with_context(|| format!("transfer function {spec}"))
}

pub fn run(a: RenderArgs, quiet: bool) -> Result<()> {
    let store = open_store(&a.store)?;
    let ds = store
        .dataset(&a.dataset)
        .with_context(|| format!("opening dataset {}", a.dataset))?;
    let info = ds.info().clone();
    if a.time >= info.time_steps.max(1) {
        bail!(
            "{}: time step {} requested, the dataset has {}",
            info.name,
            a.time,
            info.time_steps
        );
    }
    let (w, h) = parse_size(&a.size)?;
    let (az, el, dist) = parse_camera(&a.camera)?;
    let mode = parse_mode(&a.mode)?;
    let src = StoreSource::new(ds, a.time);

    // Levels: the lens gets half the budget at the finest level that fits, the context the rest,
    // always coarser than the lens.
    let full = info.dims.full_region();
    let lens_level = a.lens.map(|r| choose_level(&src, &r, a.memory_budget / 2));
    let ctx_level = match a.level.as_str() {
        "auto" => {
            let budget = if a.lens.is_some() {
                a.memory_budget / 2
            } else {
                a.memory_budget
            };
            let l = choose_level(&src, &full, budget);
            match lens_level {
                Some(ll) => l.max(ll + 1).min(src.levels() - 1),
                None => l,
            }
        }
        s => s
            .parse()
            .with_context(|| format!("--level: {s:?} (expected a number or auto)"))?,
    };
    let context = load_context(&src, ctx_level)
        .with_context(|| format!("loading level {ctx_level} of {}", info.name))?;
    let lens: Option<RenderVolume> = match (a.lens, lens_level) {
        (Some(r), Some(l)) => {
            Some(load_lens(&src, l, &r).with_context(|| format!("loading lens {r} at level {l}"))?)
        }
        _ => None,
    };
    if !quiet {
        eprintln!(
            "{}: context level {ctx_level} ({}){}",
            info.name,
            context.dims(),
            lens.as_ref()
                .map(|l| format!(", lens level {} ({})", lens_level.unwrap_or(0), l.dims()))
                .unwrap_or_default()
        );
    }

    let mut settings = RenderSettings::new(load_tf(a.tf.as_deref(), info.value_range)?);
    settings.mode = mode;
    settings.shading = if a.shade || matches!(mode, RenderMode::Isosurface { .. }) {
        Shading::on()
    } else {
        Shading::default()
    };
    settings.quality = Quality {
        image_scale: 1.0,
        samples_per_voxel: a.samples_per_voxel,
    };
    // Opacities refer to level-0 voxels, so the look does not depend on the level shown.
    let s0 = src.spacing(0);
    settings.opacity_unit_length = Some(s0.x.min(s0.y).min(s0.z));
    if a.overlays {
        settings.overlays = Overlays {
            bounding_box: true,
            lens_box: true,
            axes: true,
        };
    }
    let scene = Scene {
        context: &context,
        lens: lens.as_ref(),
        settings,
    };

    let (lo, hi) = context.bounds();
    let centre = [
        (lo[0] + hi[0]) / 2.0,
        (lo[1] + hi[1]) / 2.0,
        (lo[2] + hi[2]) / 2.0,
    ];
    let extent = (0..3).map(|i| hi[i] - lo[i]).fold(0.0, f64::max);
    let camera_at = |azimuth: f64| {
        let mut c = Camera::orbit(centre, dist * extent, azimuth, el);
        c.near = extent * 1e-3;
        c.far = extent * (dist + 4.0);
        c
    };
    let write = |path: &Path, azimuth: f64| -> Result<()> {
        let frame = render(&scene, &View::new(camera_at(azimuth), w, h))?;
        voltile_formats::image::write_png(
            path,
            w,
            h,
            voltile_formats::image::PixelFormat::Rgba8,
            &frame.pixels,
        )
        .with_context(|| format!("writing {}", path.display()))?;
        if !quiet {
            eprintln!("{} ({:.0} ms)", path.display(), frame.stats.seconds * 1e3);
        }
        Ok(())
    };
    match a.turntable {
        None => write(&a.output, az),
        Some(0) => bail!("--turntable needs at least 1 frame"),
        Some(n) => {
            std::fs::create_dir_all(&a.output)
                .with_context(|| format!("creating {}", a.output.display()))?;
            for i in 0..n {
                write(
                    &a.output.join(format!("frame_{i:04}.png")),
                    az + 360.0 * i as f64 / n as f64,
                )?;
            }
            Ok(())
        }
    }
}
