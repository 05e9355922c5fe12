//! Reading Zarr data written by other tools: a Zarr v3 array, an OME-Zarr 0.5 (Zarr v3) image or
//! an OME-Zarr 0.4 (Zarr v2, e.g. Blosc-compressed) image. Only level 0 is read; the result is a
//! [`VolumeReader`], so it can be imported like any file.
//!
//! The last three axes are z, y, x (a 2D array is one slice); every leading axis (t, c) is
//! flattened, in order, into time steps.

use crate::StoreError;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use voltile_core::space::unit_name;
use voltile_core::{Dims, Space, Spacing, VoxelType};
use voltile_formats::{FormatError, VolumeHeader, VolumeReader};
use zarrs::array::{Array, ArrayBytes, ArraySubset, data_type};
use zarrs::filesystem::FilesystemStore;

fn read_json(p: &Path) -> Result<Option<serde_json::Value>, StoreError> {
    match std::fs::read(p) {
        Ok(b) => serde_json::from_slice(&b)
            .map(Some)
            .map_err(|e| StoreError::meta(p, e.to_string())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(StoreError::io(p, e)),
    }
}

/// Level 0 of an OME multiscales attribute.
struct Level0 {
    /// Array path inside the image.
    path: String,
    /// Scale of the last three axes (z, y, x).
    scale: Option<[f64; 3]>,
    /// Scale of the time axis converted to seconds, where the axes name one with a known unit.
    time_step_seconds: Option<f64>,
    /// The translation of the last three axes (the origin) and their units.
    space: Space,
}

/// Seconds per unit of an OME-NGFF time-axis unit (UDUNITS-2 names the spec allows).
fn seconds_per_time_unit(unit: &str) -> Option<f64> {
    Some(match unit {
        "attosecond" => 1e-18,
        "femtosecond" => 1e-15,
        "picosecond" => 1e-12,
        "nanosecond" => 1e-9,
        "microsecond" => 1e-6,
        "millisecond" => 1e-3,
        "centisecond" => 1e-2,
        "decisecond" => 1e-1,
        "second" => 1.0,
        "minute" => 60.0,
        "hour" => 3600.0,
        "day" => 86400.0,
        _ => return None,
    })
}

/// The numbers of a dataset's coordinate transformation of `kind` (`scale`, `translation`),
/// one per axis, when all are numbers.
fn transform_of(dataset: &serde_json::Value, kind: &str) -> Option<Vec<f64>> {
    let t = dataset
        .get("coordinateTransformations")?
        .as_array()?
        .iter()
        .find(|t| t.get("type").and_then(|v| v.as_str()) == Some(kind))?;
    let s = t.get(kind)?.as_array()?;
    let v: Vec<f64> = s.iter().filter_map(|x| x.as_f64()).collect();
    (v.len() == s.len()).then_some(v)
}

/// Finds level 0 in a multiscales attribute.
fn multiscale_level0(ms: &serde_json::Value, p: &Path) -> Result<Level0, StoreError> {
    let d0 = ms
        .get(0)
        .and_then(|m| m.get("datasets"))
        .and_then(|d| d.get(0))
        .ok_or_else(|| StoreError::meta(p, "multiscales has no datasets"))?;
    let path = d0
        .get("path")
        .and_then(|v| v.as_str())
        .ok_or_else(|| StoreError::meta(p, "multiscales dataset 0 has no path"))?;
    if path.split('/').any(|c| c == "..") {
        return Err(StoreError::meta(
            p,
            format!("dataset path {path:?} leaves the image"),
        ));
    }
    let full_scale = transform_of(d0, "scale");
    let scale = full_scale
        .as_ref()
        .and_then(|v| (v.len() >= 3).then(|| [v[v.len() - 3], v[v.len() - 2], v[v.len() - 1]]));
    let axes = ms
        .get(0)
        .and_then(|m| m.get("axes"))
        .and_then(|a| a.as_array());
    let time_step_seconds = axes.zip(full_scale.as_ref()).and_then(|(axes, sc)| {
        let i = axes
            .iter()
            .position(|a| a.get("type").and_then(|t| t.as_str()) == Some("time"))?;
        let unit = axes[i].get("unit").and_then(|u| u.as_str())?;
        let dt = sc.get(i)? * seconds_per_time_unit(unit)?;
        (dt.is_finite() && dt > 0.0).then_some(dt)
    });
    let translation = transform_of(d0, "translation")
        .and_then(|v| (v.len() >= 3).then(|| [v[v.len() - 1], v[v.len() - 2], v[v.len() - 3]]))
        .filter(|o| o.iter().all(|x| x.is_finite()));
    let units: [Option<String>; 3] = std::array::from_fn(|k| {
        // x, y, z are the last three axes, in reverse.
        let axes = axes?;
        let axis = axes.get(axes.len().checked_sub(1 + k)?)?;
        unit_name(axis.get("unit")?.as_str()?).map(str::to_string)
    });
    Ok(Level0 {
        path: path.to_string(),
        scale,
        time_step_seconds,
        space: Space {
            origin: translation.unwrap_or_default(),
            units,
            ..Space::default()
        },
    })
}

/// Opens level 0 of a foreign Zarr array or OME-Zarr image as a reader.
pub fn open_foreign(path: &Path) -> Result<Box<dyn VolumeReader>, StoreError> {
    if !path.is_dir() {
        return Err(StoreError::meta(
            path,
            "not a directory (expected a Zarr array or OME-Zarr image)",
        ));
    }
    let (array_path, level0, kind) = if let Some(v) = read_json(&path.join("zarr.json"))? {
        match v.get("node_type").and_then(|n| n.as_str()) {
            Some("array") => ("/".to_string(), None, "zarr v3 array"),
            Some("group") => {
                let attrs = v.get("attributes");
                let ms = attrs
                    .and_then(|a| a.get("ome"))
                    .and_then(|o| o.get("multiscales"))
                    .or_else(|| attrs.and_then(|a| a.get("multiscales")))
                    .ok_or_else(|| {
                        StoreError::meta(
                            path.join("zarr.json"),
                            "group has no OME multiscales attribute",
                        )
                    })?;
                let l0 = multiscale_level0(ms, &path.join("zarr.json"))?;
                (
                    format!("/{}", l0.path.trim_matches('/')),
                    Some(l0),
                    "OME-Zarr 0.5 image",
                )
            }
            _ => {
                return Err(StoreError::meta(
                    path.join("zarr.json"),
                    "node_type is neither array nor group",
                ));
            }
        }
    } else if path.join(".zarray").is_file() {
        ("/".to_string(), None, "zarr v2 array")
    } else if let Some(a) = read_json(&path.join(".zattrs"))? {
        let ms = a
            .get("multiscales")
            .ok_or_else(|| StoreError::meta(path.join(".zattrs"), "no multiscales attribute"))?;
        let l0 = multiscale_level0(ms, &path.join(".zattrs"))?;
        (
            format!("/{}", l0.path.trim_matches('/')),
            Some(l0),
            "OME-Zarr 0.4 image",
        )
    } else {
        return Err(StoreError::meta(
            path,
            "no zarr.json, .zarray or .zattrs: not a Zarr array or OME-Zarr image",
        ));
    };
    let storage = Arc::new(FilesystemStore::new(path).map_err(|e| StoreError::zarr(path, e))?);
    let apath: PathBuf = path.join(array_path.trim_start_matches('/'));
    let array = Array::open(storage, &array_path).map_err(|e| StoreError::zarr(&apath, e))?;
    let dt = array.data_type();
    let voxel_type = [
        (data_type::uint8(), VoxelType::U8),
        (data_type::int8(), VoxelType::I8),
        (data_type::uint16(), VoxelType::U16),
        (data_type::int16(), VoxelType::I16),
        (data_type::uint32(), VoxelType::U32),
        (data_type::int32(), VoxelType::I32),
        (data_type::float32(), VoxelType::F32),
        (data_type::float64(), VoxelType::F64),
    ]
    .into_iter()
    .find(|(d, _)| d == dt)
    .map(|(_, v)| v)
    .ok_or_else(|| {
        StoreError::meta(
            &apath,
            format!(
                "data type {dt} is not supported (expected an 8/16/32-bit integer or float32/64)"
            ),
        )
    })?;
    let shape = array.shape().to_vec();
    let nd = shape.len();
    if !(2..=6).contains(&nd) {
        return Err(StoreError::meta(
            &apath,
            format!("array has {nd} dimensions (expected 2 to 6)"),
        ));
    }
    let dims = if nd == 2 {
        Dims::new(shape[1], shape[0], 1)
    } else {
        Dims::new(shape[nd - 1], shape[nd - 2], shape[nd - 3])
    };
    let lead: Vec<u64> = if nd > 3 {
        shape[..nd - 3].to_vec()
    } else {
        vec![]
    };
    let time_steps = lead.iter().try_fold(1u64, |a, &n| a.checked_mul(n));
    if dims.is_empty() || time_steps == Some(0) {
        return Err(StoreError::meta(
            &apath,
            format!("array shape {shape:?} is empty"),
        ));
    }
    let bytes = time_steps.and_then(|t| {
        dims.checked_voxels()?
            .checked_mul(t)?
            .checked_mul(voxel_type.size_bytes() as u64)
    });
    let (Some(time_steps), Some(_)) = (time_steps, bytes) else {
        return Err(StoreError::meta(
            &apath,
            format!("array shape {shape:?} holds more bytes than fit in 64 bits"),
        ));
    };
    let (scale, time_step_seconds, space) = match level0 {
        Some(l0) => (l0.scale, l0.time_step_seconds, l0.space),
        None => (None, None, Space::default()),
    };
    let spacing = scale
        .map(|s| Spacing {
            x: s[2],
            y: s[1],
            z: s[0],
        })
        .filter(|s| s.is_valid())
        .unwrap_or_default();
    let header = VolumeHeader {
        dims,
        voxel_type,
        spacing,
        time_steps,
        time_step_seconds,
        source: format!("{} ({kind})", path.display()),
        space,
    };
    Ok(Box::new(ForeignReader {
        array,
        apath,
        header,
        lead,
        nd,
        step: 0,
        z: 0,
    }))
}

struct ForeignReader {
    array: Array<FilesystemStore>,
    apath: PathBuf,
    header: VolumeHeader,
    lead: Vec<u64>,
    nd: usize,
    step: u64,
    z: u64,
}

impl VolumeReader for ForeignReader {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }

    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        self.header.whole_slices(out.len())?;
        let sb = self.header.slice_bytes();
        let d = self.header.dims;
        let mut off = 0;
        while off < out.len() {
            if self.step >= self.header.time_steps {
                return Err(FormatError::invalid(
                    &self.apath,
                    "read past the last slice",
                ));
            }
            let k = (((out.len() - off) / sb) as u64).min(d.z - self.z);
            // Unravel the step index over the leading axes (C order).
            let mut ranges = Vec::with_capacity(self.nd);
            let mut rem = self.step;
            let mut idx = vec![0u64; self.lead.len()];
            for (i, n) in self.lead.iter().enumerate().rev() {
                idx[i] = rem % n;
                rem /= n;
            }
            ranges.extend(idx.iter().map(|&i| i..i + 1));
            if self.nd >= 3 {
                ranges.push(self.z..self.z + k);
            }
            ranges.push(0..d.y);
            ranges.push(0..d.x);
            let subset = ArraySubset::new_with_ranges(&ranges);
            let bytes: ArrayBytes<'static> = self
                .array
                .retrieve_array_subset(&subset)
                .map_err(|e| FormatError::invalid(&self.apath, e.to_string()))?;
            let raw = bytes
                .into_fixed()
                .map_err(|e| FormatError::invalid(&self.apath, e.to_string()))?;
            let n = k as usize * sb;
            if raw.len() != n {
                return Err(FormatError::invalid(
                    &self.apath,
                    format!("decoded {} bytes, expected {n}", raw.len()),
                ));
            }
            out[off..off + n].copy_from_slice(&raw);
            off += n;
            self.z += k;
            if self.z == d.z {
                self.z = 0;
                self.step += 1;
            }
        }
        Ok(())
    }
}
