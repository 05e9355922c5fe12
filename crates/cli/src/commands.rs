//! One function per subcommand: glue between the parsed arguments and the libraries.

use crate::cli::{
    Cli, Command, ExportArgs, GenerateArgs, ImportArgs, InfoArgs, ListArgs, RemoveArgs, StoreArg,
};
use crate::cmd_process;
use crate::progress::Bar;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use voltile_formats::synth::{SynthKind, SynthSpec};
use voltile_formats::{OpenOptions, VolumeReader, WriteOptions};
use voltile_store::{Compression, DatasetInfo, ImportOptions, Progress, Store};

pub fn run(cli: Cli) -> Result<()> {
    let quiet = cli.quiet;
    match cli.command {
        Command::Generate(a) => generate(a, quiet),
        Command::Import(a) => import(a, quiet),
        Command::List(a) => list(a),
        Command::Info(a) => info(a),
        Command::Export(a) => export(a, quiet),
        Command::Remove(a) => remove(a),
        Command::Crop(a) => cmd_process::crop(a, quiet),
        Command::Resample(a) => cmd_process::resample(a, quiet),
        Command::Gradient(a) => cmd_process::gradient(a, quiet),
        Command::Histogram(a) => cmd_process::histogram(a, quiet),
        Command::Stats(a) => cmd_process::stats(a, quiet),
        Command::Isosurface(a) => cmd_process::isosurface(a, quiet),
        Command::Render(a) => crate::cmd_render::run(a, quiet),
        Command::Movie(a) => crate::cmd_movie::run(a, quiet),
        Command::Serve(a) => crate::cmd_serve::run(&a),
        Command::Wall(a) => crate::cmd_wall::run(a, quiet),
    }
}

/// The format an output path asks for by its extension (compared without regard to case),
/// among `choices` of (extension, format); an error names the path, the `what` and the
/// extensions accepted. Checked before any work, so a typo costs nothing.
pub fn output_format<T: Copy>(path: &Path, what: &str, choices: &[(&str, T)]) -> Result<T> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if let Some(ext) = &ext
        && let Some((_, format)) = choices.iter().find(|(e, _)| e == ext)
    {
        return Ok(*format);
    }
    let accepted: Vec<String> = choices.iter().map(|(e, _)| format!(".{e}")).collect();
    let given = match &ext {
        Some(e) => format!("a .{e} file"),
        None => "a file without an extension".to_string(),
    };
    bail!(
        "{}: {what} is written as {}, not as {given}; the extension of -o chooses the format",
        path.display(),
        accepted.join(" or ")
    )
}

/// Whether a `--store` value is a URL (`http://`, `https://`, `s3://`) rather than a directory.
pub fn is_store_url(p: &std::path::Path) -> bool {
    p.to_str().is_some_and(|s| {
        s.starts_with("http://") || s.starts_with("https://") || s.starts_with("s3://")
    })
}

/// The store named by `--store` / `VOLTILE_STORE`, else `<data dir>/voltile/store`; an HTTP
/// URL is a server's `/zarr/` export, read with the token in `VOLTILE_TOKEN`, and an `s3://`
/// URL a prefix in object storage, reached with the AWS environment variables.
pub fn open_store(arg: &StoreArg) -> Result<Store> {
    if let Some(url) = arg.store.as_deref().filter(|p| is_store_url(p)) {
        let url = url.to_string_lossy();
        let token = std::env::var("VOLTILE_TOKEN")
            .ok()
            .filter(|t| !t.is_empty());
        return Store::open_url(&url, token).with_context(|| format!("opening the store at {url}"));
    }
    let root = match &arg.store {
        Some(p) => p.clone(),
        None => dirs::data_dir()
            .map(|d| d.join("voltile").join("store"))
            .context("no --store given, VOLTILE_STORE unset, and no per-user data directory")?,
    };
    Store::open(&root).with_context(|| format!("opening the store at {}", root.display()))
}

/// Streams every slice of `reader` into `writer` in slabs of about 64 MiB.
fn copy_slices(
    reader: &mut dyn VolumeReader,
    writer: &mut dyn voltile_formats::VolumeWriter,
    progress: &dyn Progress,
    what: &str,
) -> Result<()> {
    let h = reader.header().clone();
    let slice = h.slice_bytes().max(1);
    let total_slices = h.dims.z * h.time_steps;
    let per_slab = ((64usize << 20) / slice).clamp(1, h.dims.z.max(1) as usize) as u64;
    progress.start(total_slices * slice as u64, what);
    let mut buf = vec![0u8; per_slab as usize * slice];
    let mut done = 0u64;
    while done < total_slices {
        let n = per_slab.min(total_slices - done) as usize;
        let part = &mut buf[..n * slice];
        reader.read_slices(part)?;
        writer.write_slices(part)?;
        done += n as u64;
        progress.advance((n * slice) as u64);
    }
    progress.finish();
    Ok(())
}

fn generate(a: GenerateArgs, quiet: bool) -> Result<()> {
    let mut reader = match voltile_formats::synth_ct::CtPhantom::from_name(&a.kind) {
        // The CT phantoms are i16 Hounsfield units, one step.
        Some(ph) => voltile_formats::synth_ct::generator(ph, a.dims)?,
        None => {
            let kind: SynthKind = a.kind.parse().map_err(anyhow::Error::msg)?;
            let spec = SynthSpec {
                kind,
                dims: a.dims,
                voxel_type: a.dtype,
                steps: a.steps,
                seed: a.seed,
            };
            voltile_formats::synth::generator(&spec)?
        }
    };
    let header = reader.header().clone();
    let Some(output) = &a.output else {
        // (clap requires one of --output and --name.)
        let name = a.name.as_deref().unwrap_or_default();
        let store = open_store(&a.store)?;
        let opts = ImportOptions {
            overwrite: a.overwrite,
            source: Some(header.source.clone()),
            ..ImportOptions::default()
        };
        let started = std::time::Instant::now();
        let info = store
            .import(name, reader.as_mut(), &opts, &Bar::new(quiet))
            .with_context(|| format!("generating {} as {name:?}", a.kind))?;
        if !quiet {
            report_import(&format!("generated {}", a.kind), &info, started);
        }
        return Ok(());
    };
    let wopts = WriteOptions {
        format: None,
        endian: a.endian,
    };
    let mut writer = voltile_formats::create_writer(output, &header, &wopts)?;
    copy_slices(
        reader.as_mut(),
        writer.as_mut(),
        &Bar::new(quiet),
        "generate",
    )?;
    writer.finish()?;
    if !quiet {
        eprintln!(
            "wrote {} ({} {}, {} step{}, {})",
            output.display(),
            header.dims,
            header.voxel_type,
            header.time_steps,
            if header.time_steps == 1 { "" } else { "s" },
            human_bytes(header.step_bytes() * header.time_steps)
        );
    }
    Ok(())
}

/// True for a directory holding a Zarr hierarchy (v3 `zarr.json` or v2 `.zgroup` / `.zarray`).
fn is_zarr_dir(p: &Path) -> bool {
    p.is_dir()
        && ["zarr.json", ".zgroup", ".zarray"]
            .iter()
            .any(|f| p.join(f).exists())
}

fn is_tiff(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("tif") || e.eq_ignore_ascii_case("tiff"))
}

fn open_inputs(a: &ImportArgs) -> Result<Box<dyn VolumeReader>> {
    let opts = OpenOptions {
        format: None,
        dims: a.dims,
        voxel_type: a.dtype,
        endian: a.endian,
        spacing: a.spacing,
        header_bytes: a.header_bytes,
        time_step_seconds: a.time_step,
        allow_trailing: a.allow_trailing,
        series: a.series.clone(),
    };
    let paths: Vec<PathBuf> = voltile_formats::open::expand_inputs(&a.inputs)?;
    let reader = match paths.as_slice() {
        [] => bail!("no input files match {}", a.inputs.join(" ")),
        [one] if is_zarr_dir(one) => voltile_store::open_foreign(one)?,
        [one] => voltile_formats::open_reader(one, &opts)?,
        many if many.iter().all(|p| is_tiff(p)) => {
            voltile_formats::tiff_stack::open_files(many, &opts)?
        }
        many if many
            .iter()
            .all(|p| p.is_dir() || voltile_formats::dicom::is_dicom_file(p)) =>
        {
            voltile_formats::dicom::open(many, &opts)?
        }
        many => voltile_formats::open_sequence(many, &opts)?,
    };
    Ok(reader)
}

/// A dataset's `source`: what the reader says of its input (which names the file), with what
/// the user typed in front only when the reader's text does not already start with it (a glob,
/// a list of files).
fn provenance(typed: &str, reader: &str) -> String {
    if reader.starts_with(typed) {
        reader.to_string()
    } else {
        format!("{typed} ({reader})")
    }
}

fn import(a: ImportArgs, quiet: bool) -> Result<()> {
    let store = open_store(&a.store)?;
    let compression: Compression = a.compression.parse().map_err(anyhow::Error::msg)?;
    let mut reader = open_inputs(&a)?;
    let source = a.inputs.join(" ");
    let opts = ImportOptions {
        chunk: a.chunk,
        compression,
        shard_chunks: a.shard,
        shard_above_bytes: (!a.no_shard).then_some(voltile_store::AUTO_SHARD_ABOVE_BYTES),
        overwrite: a.overwrite,
        source: Some(provenance(&source, &reader.header().source)),
    };
    let started = std::time::Instant::now();
    let info = store
        .import(&a.name, reader.as_mut(), &opts, &Bar::new(quiet))
        .with_context(|| format!("importing {source} as {:?}", a.name))?;
    if !quiet {
        report_import(&format!("imported {source}"), &info, started);
    }
    Ok(())
}

/// The line an import into the store ends with: `what` (`imported FILE`), then the dataset,
/// its size on disk and the rate since `started`.
fn report_import(what: &str, info: &DatasetInfo, started: std::time::Instant) {
    let secs = started.elapsed().as_secs_f64();
    let bytes = info.dims.voxels() * info.bytes_per_sample as u64 * info.time_steps;
    eprintln!(
        "{what} as {:?}: {} {}, {} level{}, {} on disk, {:.1} s ({}/s)",
        info.name,
        info.dims,
        info.voxel_type,
        info.levels.len(),
        if info.levels.len() == 1 { "" } else { "s" },
        human_bytes(info.size_on_disk_bytes),
        secs,
        human_bytes((bytes as f64 / secs.max(1e-9)) as u64)
    );
}

fn list(a: ListArgs) -> Result<()> {
    let store = open_store(&a.store)?;
    let all = store.list()?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&all)?);
        return Ok(());
    }
    if all.is_empty() {
        println!("no datasets in {}", store.root().display());
        return Ok(());
    }
    println!(
        "{:<24} {:>16} {:>5} {:>6} {:>7} {:>10}",
        "NAME", "DIMS", "TYPE", "STEPS", "LEVELS", "ON DISK"
    );
    for d in &all {
        println!(
            "{:<24} {:>16} {:>5} {:>6} {:>7} {:>10}",
            d.name,
            d.dims.to_string(),
            d.voxel_type.name(),
            d.time_steps,
            d.levels.len(),
            human_bytes(d.size_on_disk_bytes)
        );
    }
    Ok(())
}

fn info(a: InfoArgs) -> Result<()> {
    let store = open_store(&a.store)?;
    let d = store.info(&a.name)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&d)?);
    } else {
        print!("{}", describe(&d));
    }
    Ok(())
}

/// The human-readable form of `voltile info`.
fn describe(d: &DatasetInfo) -> String {
    let raw_bytes = d.dims.voxels() * d.bytes_per_sample as u64 * d.time_steps;
    let mut s = String::new();
    let mut line = |k: &str, v: String| s.push_str(&format!("{k:<14}{v}\n"));
    line("name", d.name.clone());
    line(
        "dims",
        format!("{} (x×y×z), {} voxels", d.dims, d.dims.voxels()),
    );
    let units: Vec<&str> = d
        .space
        .units
        .iter()
        .map(|u| u.as_deref().unwrap_or("?"))
        .collect();
    let units = if units.iter().all(|u| *u == "?") {
        String::new()
    } else {
        format!(" {}", units.join(" / "))
    };
    line("spacing", format!("{} (x,y,z){units}", d.spacing));
    line("orientation", d.space.describe());
    line(
        "dtype",
        format!(
            "{} ({} byte{}/sample)",
            d.voxel_type,
            d.bytes_per_sample,
            if d.bytes_per_sample == 1 { "" } else { "s" }
        ),
    );
    let steps = match d.time_step_seconds {
        Some(dt) if d.time_steps > 1 => format!("{} (every {dt} s)", d.time_steps),
        _ => d.time_steps.to_string(),
    };
    line("time steps", steps);
    let levels: Vec<String> = d.levels.iter().map(|l| l.dims.to_string()).collect();
    line(
        "levels",
        format!("{}: {}", d.levels.len(), levels.join(", ")),
    );
    let shard = d
        .shard_chunks
        .map(|n| format!(", sharded {n}³ chunks"))
        .unwrap_or_default();
    line(
        "chunking",
        format!(
            "{}×{}×{} voxels, {}{shard}",
            d.chunk[0], d.chunk[1], d.chunk[2], d.compression
        ),
    );
    line(
        "value range",
        format!("[{}, {}]", d.value_range.0, d.value_range.1),
    );
    let st = &d.stats;
    line("min / max", format!("{} / {}", st.min, st.max));
    line("mean / std", format!("{:.6} / {:.6}", st.mean, st.std));
    if st.non_finite > 0 {
        line(
            "non-finite",
            format!("{} samples (NaN/Inf) skipped in statistics", st.non_finite),
        );
    }
    line(
        "size on disk",
        format!(
            "{} ({} raw, ratio {:.2})",
            human_bytes(d.size_on_disk_bytes),
            human_bytes(raw_bytes),
            raw_bytes as f64 / d.size_on_disk_bytes.max(1) as f64
        ),
    );
    line("source", d.source.clone());
    line("created", d.created.clone());
    s
}

fn export(a: ExportArgs, quiet: bool) -> Result<()> {
    let store = open_store(&a.store)?;
    let ds = store.dataset(&a.name)?;
    let info = ds.info();
    let level = info.levels.get(a.level).with_context(|| {
        format!(
            "{:?} has levels 0..{}, not {}",
            a.name,
            info.levels.len().saturating_sub(1),
            a.level
        )
    })?;
    let region = a.region.unwrap_or(level.dims.full_region());
    region
        .check_within(level.dims)
        .with_context(|| format!("--region for level {} of {:?}", a.level, a.name))?;
    let times = match a.time {
        Some(t) if t >= info.time_steps => {
            bail!(
                "{:?} has time steps 0..{}, not {t}",
                a.name,
                info.time_steps.saturating_sub(1)
            )
        }
        Some(t) => t..t + 1,
        None => 0..info.time_steps,
    };
    let mut reader = ds.region_reader(a.level, times, region)?;
    let header = reader.header().clone();
    let mut writer = voltile_formats::create_writer(
        &a.output,
        &header,
        &WriteOptions {
            format: None,
            endian: a.endian,
        },
    )?;
    copy_slices(reader.as_mut(), writer.as_mut(), &Bar::new(quiet), "export")?;
    writer.finish()?;
    if !quiet {
        eprintln!(
            "wrote {} ({} {}, level {}, region {region})",
            a.output.display(),
            header.dims,
            header.voxel_type,
            a.level
        );
    }
    Ok(())
}

fn remove(a: RemoveArgs) -> Result<()> {
    let store = open_store(&a.store)?;
    store.remove(&a.name)?;
    Ok(())
}

/// `1.5 GiB`-style sizes.
pub fn human_bytes(b: u64) -> String {
    const UNITS: [&str; 6] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn human_bytes() {
        assert_eq!(super::human_bytes(12), "12 B");
        assert_eq!(super::human_bytes(1536), "1.5 KiB");
        assert_eq!(super::human_bytes(3 << 30), "3.0 GiB");
    }
}
