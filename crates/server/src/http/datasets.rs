//! The data half of the HTTP API: datasets (list, info, remove), region reads, histograms,
//! statistics, isosurfaces and isopoints, and the server status.
//!
//! Analyses go through `voltile-ops` exactly as the CLI does — the same selection rules
//! (`level` omitted: level 0, full resolution), the same kernels, streamed in z-slabs when the
//! selection is larger than the memory they were given, and the same JSON documents
//! (`voltile_ops::*_json`) and mesh encoders, so that `voltile stats --json`, `voltile
//! histogram` and `voltile isosurface` answer the same selection with the same bytes. Every
//! request reserves the bytes it will hold in the server's memory budget before it reads
//! (see [`crate::budget`]), and reads and computes under one compute slot. The catalog and
//! small regions run on the light pool instead, so that they never wait behind an analysis.

use crate::app::AppState;
use crate::budget::Reservation;
use crate::error::{ApiResult, ServerError};
use crate::http::params::{Params, selection};
use axum::Json;
use axum::body::Body;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde_json::json;
use voltile_core::Region;
use voltile_formats::mesh::MeshFormat;
use voltile_ops::{ReadLevel, Selection};
use voltile_process::Hist2dOptions;
use voltile_store::Dataset;

/// `GET /api/status`
pub async fn status(app: AppState) -> Json<serde_json::Value> {
    let cache = app.store.cache_stats();
    Json(json!({
        "name": "voltile",
        "version": env!("CARGO_PKG_VERSION"),
        "protocol": voltile_protocol::PROTOCOL_VERSION,
        "uptime_seconds": app.uptime_seconds(),
        "demo": *crate::sync::lock(&app.demo),
        "scenes": app.scenes.len(),
        "jobs_active": app.jobs.active(),
        "free_render_slots": app.render.available(),
        "free_compute_slots": app.compute.available(),
        "free_light_slots": app.light.available(),
        "memory_budget": {"bytes": app.memory.total_bytes(), "free_bytes": app.memory.available_bytes()},
        "memory_pool": memory_pool(&app),
        "chunk_cache": {"hits": cache.hits, "misses": cache.misses, "bytes": cache.bytes, "entries": cache.entries},
        "limits": {
            "max_region_voxels": app.limits.max_region_voxels,
            "max_image_pixels": app.limits.max_image_pixels,
            "max_concurrent_renders": app.limits.max_concurrent_renders,
            "max_concurrent_compute": app.limits.max_concurrent_compute,
            "max_concurrent_light": app.limits.max_concurrent_light,
            "max_upload_bytes": app.limits.max_upload_bytes,
            "memory_budget_bytes": app.limits.memory_budget_bytes,
            "chunk_cache_bytes": app.limits.chunk_cache_bytes,
            "volume_cache_bytes": app.limits.volume_cache_bytes,
        },
    }))
}

/// The pool of `--memory` in the status: its total, what requests hold, and what each cache
/// holds and keeps (its floor); `null` with fixed budgets.
fn memory_pool(app: &AppState) -> serde_json::Value {
    let Some(total) = app.limits.memory_pool_bytes else {
        return serde_json::Value::Null;
    };
    let pool = app.memory.pool();
    let caches: Vec<_> = pool
        .holdings()
        .iter()
        .map(|h| json!({"name": h.name, "bytes": h.held, "floor_bytes": h.floor}))
        .collect();
    json!({"bytes": total, "requests_bytes": pool.reserved_bytes(), "caches": caches})
}

/// `GET /api/datasets`
pub async fn list(app: AppState) -> ApiResult<Response> {
    let a = app.clone();
    let list = app
        .light
        .run("GET /api/datasets", move || a.store.list())
        .await
        .map_err(|e| ServerError::from_view("GET /api/datasets", e))?
        .map_err(|e| ServerError::from_store("GET /api/datasets", e))?;
    Ok(Json(list).into_response())
}

/// `GET /api/datasets/{name}`
pub async fn info(app: AppState, Path(name): Path<String>, p: Params) -> ApiResult<Response> {
    let what = p.what;
    let info = app
        .store
        .info(&name)
        .map_err(|e| ServerError::from_store(&what, e))?;
    Ok(Json(info).into_response())
}

/// `DELETE /api/datasets/{name}`
pub async fn remove(app: AppState, Path(name): Path<String>, p: Params) -> ApiResult<Response> {
    let what = p.what;
    app.store
        .remove(&name)
        .map_err(|e| ServerError::from_store(&what, e))?;
    app.frames.forget(&name);
    tracing::info!(dataset = %name, "removed");
    Ok(Json(json!({"removed": name})).into_response())
}

/// The best encoding the client accepts for binary data: zstd, then gzip (q=0 means refused).
fn pick_encoding(headers: &HeaderMap) -> Option<Encoding> {
    let accepted = |name: &str| {
        headers
            .get_all(header::ACCEPT_ENCODING)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
            .any(|item| {
                let mut parts = item.split(';').map(str::trim);
                let coding = parts.next().unwrap_or("");
                let q = parts
                    .find_map(|p| p.strip_prefix("q="))
                    .and_then(|q| q.parse::<f32>().ok())
                    .unwrap_or(1.0);
                coding.eq_ignore_ascii_case(name) && q > 0.0
            })
    };
    if accepted("zstd") {
        Some(Encoding::Zstd)
    } else if accepted("gzip") {
        Some(Encoding::Gzip)
    } else {
        None
    }
}

/// A content encoding of region responses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Zstd,
    Gzip,
}

impl Encoding {
    fn name(self) -> &'static str {
        match self {
            Encoding::Zstd => "zstd",
            Encoding::Gzip => "gzip",
        }
    }
}

/// A compressor fed slab by slab: each push returns the compressed bytes produced so far, so a
/// streamed response holds one slab and its output at a time.
enum Compressor {
    Zstd(zstd::stream::write::Encoder<'static, Vec<u8>>),
    Gzip(flate2::write::GzEncoder<Vec<u8>>),
}

impl Compressor {
    fn new(e: Encoding) -> std::io::Result<Compressor> {
        Ok(match e {
            Encoding::Zstd => Compressor::Zstd(zstd::stream::write::Encoder::new(Vec::new(), 1)?),
            Encoding::Gzip => Compressor::Gzip(flate2::write::GzEncoder::new(
                Vec::new(),
                flate2::Compression::fast(),
            )),
        })
    }

    fn push(&mut self, bytes: &[u8]) -> std::io::Result<Vec<u8>> {
        use std::io::Write;
        Ok(match self {
            Compressor::Zstd(e) => {
                e.write_all(bytes)?;
                std::mem::take(e.get_mut())
            }
            Compressor::Gzip(e) => {
                e.write_all(bytes)?;
                std::mem::take(e.get_mut())
            }
        })
    }

    fn finish(self) -> std::io::Result<Vec<u8>> {
        match self {
            Compressor::Zstd(e) => e.finish(),
            Compressor::Gzip(e) => e.finish(),
        }
    }
}

fn header_str(s: &str) -> HeaderValue {
    HeaderValue::from_str(s).unwrap_or_else(|_| HeaderValue::from_static("?"))
}

/// `X-Voltile-*` headers describing a selection.
fn selection_headers(resp: &mut Response, ds: &Dataset, sel: &Selection) {
    let h = resp.headers_mut();
    let d = sel.region.dims();
    h.insert(
        "x-voltile-dims",
        header_str(&format!("{},{},{}", d.x, d.y, d.z)),
    );
    h.insert("x-voltile-dtype", header_str(ds.info().voxel_type.name()));
    h.insert("x-voltile-region", header_str(&sel.region.to_string()));
    h.insert("x-voltile-level", header_str(&sel.level.to_string()));
    h.insert("x-voltile-t", header_str(&sel.t.to_string()));
}

/// Little-endian voxel bytes of `region` of `level`, time step `t`.
fn read_le(ds: &Dataset, level: usize, t: u64, region: &Region, what: &str) -> ApiResult<Vec<u8>> {
    let ty = ds.info().voxel_type;
    let n = (region.voxels() as usize)
        .checked_mul(ty.size_bytes())
        .ok_or_else(|| ServerError::TooLarge(format!("{what}: region too large")))?;
    let mut out = vec![0u8; n];
    ds.read_region_bytes(level, t, region, &mut out)
        .map_err(|e| ServerError::from_store(what, e))?;
    if cfg!(target_endian = "big") && ty.size_bytes() > 1 {
        for c in out.chunks_exact_mut(ty.size_bytes()) {
            c.reverse();
        }
    }
    Ok(out)
}

/// `GET /api/datasets/{name}/region?level=&t=&region=x0,y0,z0:x1,y1,z1`: the voxels as little
/// endian binary, z,y,x order, shape and type in the `X-Voltile-*` headers. Responses larger
/// than `stream_above_bytes` are streamed in chunk-aligned z-slabs (compressed slab by slab
/// when the client accepts zstd or gzip), so memory stays at a few slabs.
pub async fn region(
    app: AppState,
    p: Params,
    headers: HeaderMap,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let (ds, sel) = selection(&app, &p, &name)?;
    let encoding = pick_encoding(&headers);
    let total = sel.region.voxels() * ds.info().voxel_type.size_bytes() as u64;
    if total > app.limits.stream_above_bytes {
        return stream_region(&app, &p.what, ds, sel, total, encoding);
    }
    // The voxels and, compressed, at most as many bytes again.
    let reserved = app.memory.reserve(&p.what, total * 2).await?;
    let (what, sds) = (p.what.clone(), ds.clone());
    let pool = if total <= app.limits.light_region_bytes {
        &app.light
    } else {
        &app.compute
    };
    let (bytes, encoding) = pool
        .run(
            &p.what,
            move || -> ApiResult<(Vec<u8>, Option<Encoding>)> {
                let _reserved = reserved;
                let out = read_le(&sds, sel.level, sel.t, &sel.region, &what)?;
                let enc =
                    |e: std::io::Error| ServerError::Internal(format!("{what}: compressing: {e}"));
                match encoding {
                    Some(e) if out.len() > 1024 => {
                        let mut c = Compressor::new(e).map_err(enc)?;
                        let mut z = c.push(&out).map_err(enc)?;
                        z.extend(c.finish().map_err(enc)?);
                        Ok((z, Some(e)))
                    }
                    _ => Ok((out, None)),
                }
            },
        )
        .await
        .map_err(|e| ServerError::from_view(&p.what, e))??;
    let mut resp = Response::new(Body::from(bytes));
    resp.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    if let Some(e) = encoding {
        resp.headers_mut()
            .insert(header::CONTENT_ENCODING, HeaderValue::from_static(e.name()));
    }
    resp.headers_mut()
        .insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    selection_headers(&mut resp, &ds, &sel);
    Ok(resp)
}

/// Streams a region in z-slabs aligned to the chunk grid: each slab reserves its bytes, is
/// read (and compressed) on the compute pool and queued (at most two slabs ahead) for the
/// socket, so reading the next slab overlaps sending the previous one.
fn stream_region(
    app: &AppState,
    what: &str,
    dataset: Dataset,
    sel: Selection,
    total: u64,
    encoding: Option<Encoding>,
) -> ApiResult<Response> {
    use axum::body::Bytes;
    let mut compressor = match encoding {
        Some(e) => Some(
            Compressor::new(e)
                .map_err(|err| ServerError::Internal(format!("{what}: compressor: {err}")))?,
        ),
        None => None,
    };
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(2);
    let app = app.clone();
    let what = what.to_string();
    let ch_z = dataset
        .chunk_shape(sel.level)
        .map(|c| c[2])
        .unwrap_or(64)
        .max(1);
    let r = sel.region;
    let slice_bytes = r.dims().slice_voxels() * dataset.info().voxel_type.size_bytes() as u64;
    let ds2 = dataset.clone();
    tokio::spawn(async move {
        let mut z = r.min[2];
        while z < r.max[2] {
            let z1 = ((z / ch_z + 1) * ch_z).min(r.max[2]);
            let mut slab = r;
            slab.min[2] = z;
            slab.max[2] = z1;
            let bytes = slice_bytes * (z1 - z);
            let last = z1 >= r.max[2];
            let item: Result<Vec<u8>, String> = async {
                let reserved = app
                    .memory
                    .reserve(&what, bytes * 2)
                    .await
                    .map_err(|e| e.to_string())?;
                let (ds, w) = (ds2.clone(), what.clone());
                let mut comp = compressor.take();
                let (out, comp) = app
                    .compute
                    .run(&what, move || {
                        let _reserved = reserved;
                        let res = read_le(&ds, sel.level, sel.t, &slab, &w)
                            .map_err(|e| e.to_string())
                            .and_then(|raw| match comp.as_mut() {
                                Some(c) => {
                                    let mut o = c.push(&raw).map_err(|e| format!("{w}: {e}"))?;
                                    if last && let Some(c) = comp.take() {
                                        o.extend(c.finish().map_err(|e| format!("{w}: {e}"))?);
                                    }
                                    Ok(o)
                                }
                                None => Ok(raw),
                            });
                        (res, comp)
                    })
                    .await
                    .map_err(|e| e.to_string())?;
                compressor = comp;
                out
            }
            .await;
            let failed = item.is_err();
            if let Err(e) = &item {
                tracing::warn!(error = %e, "region stream aborted");
            }
            let item = item.map(Bytes::from).map_err(std::io::Error::other);
            if tx.send(item).await.is_err() || failed {
                return; // client gone, or the stream is cut short on error
            }
            z = z1;
        }
    });
    let stream = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|item| (item, rx))
    });
    let mut resp = Response::new(Body::from_stream(stream));
    let h = resp.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    match encoding {
        Some(e) => {
            h.insert(header::CONTENT_ENCODING, HeaderValue::from_static(e.name()));
        }
        None => {
            h.insert(header::CONTENT_LENGTH, header_str(&total.to_string()));
        }
    }
    h.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    selection_headers(&mut resp, &dataset, &sel);
    Ok(resp)
}

/// The analysis selection of a request, resolved as the CLI resolves its `--level`,
/// `--region` and `--time`: `level` omitted means level 0 (any size: analyses stream), a
/// region is given in voxels of the level.
fn analysis_selection(app: &AppState, p: &Params, name: &str) -> ApiResult<(Dataset, Selection)> {
    let ds = app
        .store
        .dataset(name)
        .map_err(|e| ServerError::from_store(&p.what, e))?;
    let level = match p.get::<usize>("level", "a whole number")? {
        Some(l) => ReadLevel::Level(l),
        None => ReadLevel::Auto,
    };
    let t: Option<u64> = p.get("t", "a whole number")?;
    let region = p.region()?;
    let sel = Selection::resolve_streamed(ds.info(), level, t, region)
        .map_err(|e| ServerError::from_ops(&p.what, e))?;
    Ok((ds, sel))
}

/// Reserves the memory an analysis of `sel` holds: `factor` times the selection when it fits
/// an equal share of the budget, else the share (the analysis then streams in slabs that fit
/// it). Returns the reservation and the memory limit to hand to `voltile-ops`.
pub(crate) async fn reserve_for(
    app: &AppState,
    what: &str,
    ds: &Dataset,
    sel: &Selection,
    factor: u64,
) -> ApiResult<(Reservation, u64)> {
    let share = app.memory.share_bytes(app.limits.max_concurrent_compute);
    let want = sel.bytes(ds.info()).saturating_mul(factor).min(share);
    let r = app.memory.reserve(what, want).await?;
    let limit = r.bytes() / factor.max(1);
    Ok((r, limit))
}

/// Runs `f` on the compute pool with the reservation held until it returns.
pub(crate) async fn compute<R: Send + 'static>(
    app: &AppState,
    what: &str,
    reserved: Reservation,
    f: impl FnOnce() -> ApiResult<R> + Send + 'static,
) -> ApiResult<R> {
    app.compute
        .run(what, move || {
            let _reserved = reserved;
            f()
        })
        .await
        .map_err(|e| ServerError::from_view(what, e))?
}

fn png_response(pic: voltile_process::plot::RgbImage, what: &str) -> ApiResult<Response> {
    let png = voltile_formats::image::encode_png(
        pic.width,
        pic.height,
        voltile_formats::image::PixelFormat::Rgb8,
        &pic.pixels,
    )
    .map_err(|e| ServerError::Internal(format!("{what}: PNG: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

fn bool_param(p: &Params, name: &str) -> ApiResult<bool> {
    Ok(p.choice(name, &["false", "true"])? == "true")
}

/// `GET /api/datasets/{name}/histogram?kind=1d|2d&bins=&gbins=&vmin=&vmax=&log=&format=json|png`
/// plus the selection parameters; the JSON of `voltile histogram`, the picture of
/// `voltile histogram -o h.png`.
pub async fn histogram(app: AppState, p: Params, Path(name): Path<String>) -> ApiResult<Response> {
    let kind = p.choice("kind", &["1d", "2d"])?;
    let format = p.choice("format", &["json", "png"])?;
    let log = bool_param(&p, "log")?;
    let (dv, dg) = voltile_ops::HIST2D_DEFAULT_BINS;
    let bins = p.usize_in("bins", dv, 1..=4096)?;
    let gbins = p.usize_in("gbins", dg, 1..=4096)?;
    let range = match (p.f64("vmin")?, p.f64("vmax")?) {
        (Some(a), Some(b)) if b > a => Some((a, b)),
        (None, None) => None,
        _ => {
            return Err(ServerError::Unprocessable(format!(
                "{}: vmin and vmax must be given together with vmax > vmin",
                p.what
            )));
        }
    };
    let (ds, sel) = analysis_selection(&app, &p, &name)?;
    let (reserved, limit) = reserve_for(&app, &p.what, &ds, &sel, 1).await?;
    let what = p.what.clone();
    let plot = voltile_process::plot::PlotOptions {
        log,
        title: format!("{name} level {} region {}", sel.level, sel.region),
        ..Default::default()
    };
    compute(&app, &p.what, reserved, move || {
        let ops = |e| ServerError::from_ops(&what, e);
        let (json, picture) = if kind == "1d" {
            let h = voltile_ops::histogram_1d(&ds, &sel, bins, range, limit).map_err(ops)?;
            let pic =
                (format == "png").then(|| voltile_process::plot::plot_histogram_1d(&h, &plot));
            (voltile_ops::histogram_1d_json(&name, &sel, &h, log), pic)
        } else {
            let opts = Hist2dOptions {
                value_bins: bins,
                grad_bins: gbins,
                value_range: range,
                ..Default::default()
            };
            let h = voltile_ops::histogram_2d(&ds, &sel, &opts, limit).map_err(ops)?;
            let pic =
                (format == "png").then(|| voltile_process::plot::plot_histogram_2d(&h, &plot));
            (voltile_ops::histogram_2d_json(&name, &sel, &h, log), pic)
        };
        match picture {
            Some(pic) => png_response(pic, &what),
            None => Ok(Json(json).into_response()),
        }
    })
    .await
}

/// `GET /api/datasets/{name}/stats` (selection parameters): the JSON of `voltile stats --json`.
pub async fn stats(app: AppState, p: Params, Path(name): Path<String>) -> ApiResult<Response> {
    let (ds, sel) = analysis_selection(&app, &p, &name)?;
    // Exact percentiles of a selection held whole collect up to a copy of it.
    let (reserved, limit) = reserve_for(&app, &p.what, &ds, &sel, 2).await?;
    let what = p.what.clone();
    compute(&app, &p.what, reserved, move || {
        let s = voltile_ops::statistics(&ds, &sel, limit)
            .map_err(|e| ServerError::from_ops(&what, e))?;
        Ok(Json(voltile_ops::statistics_json(&name, &sel, &s)).into_response())
    })
    .await
}

/// `GET /api/datasets/{name}/time-stats?level=`
pub async fn time_stats(app: AppState, p: Params, Path(name): Path<String>) -> ApiResult<Response> {
    let ds = app
        .store
        .dataset(&name)
        .map_err(|e| ServerError::from_store(&p.what, e))?;
    let level: Option<usize> = p.get("level", "a whole number")?;
    if let Some(l) = level
        && ds.info().level(l).is_none()
    {
        return Err(ServerError::Unprocessable(format!(
            "{}: dataset {name:?} has no level {l} (it has {})",
            p.what,
            ds.info().levels.len()
        )));
    }
    // Stored by the import: no voxel to read.
    let stored = voltile_ops::stored_time_statistics(&ds, level)
        .map_err(|e| ServerError::from_ops(&p.what, e))?;
    if let Some(steps) = stored {
        return Ok(Json(voltile_ops::time_statistics_json(ds.info(), 0, &steps)).into_response());
    }
    // Each step is analysed in turn, within one share of the budget.
    let share = app.memory.share_bytes(app.limits.max_concurrent_compute);
    let reserved = app.memory.reserve(&p.what, share).await?;
    let limit = reserved.bytes() / 2;
    let what = p.what.clone();
    compute(&app, &p.what, reserved, move || {
        let (level, steps) = voltile_ops::time_statistics(&ds, level, limit)
            .map_err(|e| ServerError::from_ops(&what, e))?;
        Ok(Json(voltile_ops::time_statistics_json(ds.info(), level, &steps)).into_response())
    })
    .await
}

/// The shared start of the isosurface and isopoints endpoints: the `format` (one of
/// `formats`, the first the default), the iso value, and the selection (`level` default 0, as
/// `voltile isosurface --resolution`).
fn iso_query(
    app: &AppState,
    p: &Params,
    name: &str,
    formats: &[&'static str],
) -> ApiResult<(&'static str, f64, Dataset, Selection)> {
    let format = p.choice("format", formats)?;
    let value = p
        .f64("value")?
        .ok_or_else(|| p.bad("parameter value (the iso level) is required".into()))?;
    let ds = app
        .store
        .dataset(name)
        .map_err(|e| ServerError::from_store(&p.what, e))?;
    let level = p.get::<usize>("level", "a whole number")?.unwrap_or(0);
    let t: Option<u64> = p.get("t", "a whole number")?;
    let sel = Selection::resolve_streamed(ds.info(), ReadLevel::Level(level), t, p.region()?)
        .map_err(|e| ServerError::from_ops(&p.what, e))?;
    Ok((format, value, ds, sel))
}

/// `GET /api/datasets/{name}/isosurface?value=&format=glb|ply` (selection parameters): the
/// mesh `voltile isosurface` writes.
pub async fn isosurface(app: AppState, p: Params, Path(name): Path<String>) -> ApiResult<Response> {
    let (format, value, ds, sel) = iso_query(&app, &p, &name, &["glb", "ply"])?;
    // Streamed in slabs of 64 slices: the slab, plus as much again for the mesh.
    let slab = sel.region.dims().slice_voxels() * 65 * ds.info().voxel_type.size_bytes() as u64;
    let (reserved, _) = reserve_for(&app, &p.what, &ds, &sel, 1).await?;
    let reserved = if reserved.bytes() < slab * 2 {
        drop(reserved);
        app.memory.reserve(&p.what, slab * 2).await?
    } else {
        reserved
    };
    let what = p.what.clone();
    let (ds2, mesh_format) = (
        ds.clone(),
        match format {
            "glb" => MeshFormat::Glb,
            _ => MeshFormat::Ply,
        },
    );
    let (bytes, verts, tris, empty) = compute(&app, &p.what, reserved, move || {
        let iso = voltile_ops::isosurface(&ds2, &sel, value)
            .map_err(|e| ServerError::from_ops(&what, e))?;
        let enc = voltile_formats::mesh::encode_mesh(&iso.mesh, mesh_format)
            .map_err(|e| ServerError::Internal(format!("{what}: encoding the mesh: {e}")))?;
        Ok((
            enc,
            iso.mesh.vertex_count(),
            iso.mesh.triangle_count(),
            iso.empty_reason.map(|r| format!("{r:?}")),
        ))
    })
    .await?;
    let ctype = if format == "glb" {
        "model/gltf-binary"
    } else {
        "application/octet-stream"
    };
    let mut resp = ([(header::CONTENT_TYPE, ctype)], bytes).into_response();
    selection_headers(&mut resp, &ds, &sel);
    let h = resp.headers_mut();
    h.insert("x-voltile-vertices", header_str(&verts.to_string()));
    h.insert("x-voltile-triangles", header_str(&tris.to_string()));
    if let Some(r) = empty {
        h.insert("x-voltile-empty", header_str(&r));
    }
    Ok(resp)
}

/// `GET /api/datasets/{name}/isopoints?value=&format=ply|json` (selection parameters; held in
/// memory, so the selection must fit a share of the memory budget).
pub async fn isopoints(app: AppState, p: Params, Path(name): Path<String>) -> ApiResult<Response> {
    let (format, value, ds, sel) = iso_query(&app, &p, &name, &["ply", "json"])?;
    // The selection and, as points, up to as much again.
    let (reserved, limit) = reserve_for(&app, &p.what, &ds, &sel, 2).await?;
    let what = p.what.clone();
    let ds2 = ds.clone();
    let pts = compute(&app, &p.what, reserved, move || {
        voltile_ops::isopoints(&ds2, &sel, value, limit)
            .map_err(|e| ServerError::from_ops(&what, e))
    })
    .await?;
    if format == "json" {
        return Ok(Json(json!({
            "count": pts.points.positions.len(),
            "positions": pts.points.positions,
            "empty": pts.empty_reason.map(|r| format!("{r:?}")),
        }))
        .into_response());
    }
    let bytes = voltile_formats::mesh::encode_points_ply(&pts.points)
        .map_err(|e| ServerError::Internal(format!("{}: encoding points: {e}", p.what)))?;
    let mut resp = ([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response();
    selection_headers(&mut resp, &ds, &sel);
    Ok(resp)
}
