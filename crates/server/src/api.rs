//! The data half of the HTTP API: datasets (list, info, remove), region reads, histograms,
//! statistics, isosurfaces and isopoints, and the server status.

use crate::error::{ApiResult, ServerError};
use crate::params::{Params, level_spacing, open_dataset, selection};
use crate::state::{AppState, lock};
use axum::Json;
use axum::body::Body;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde_json::json;
use voltile_core::AnyVolume;
use voltile_formats::image::{PixelFormat, encode_png};
use voltile_ops::Selection;
use voltile_process::{Hist2dOptions, IsoOptions, any};
use voltile_store::Dataset;

/// `GET /api/status`
pub async fn status(State(app): State<AppState>) -> Json<serde_json::Value> {
    let cache = app.store.cache_stats();
    let scenes = lock(&app.scenes).len();
    Json(json!({
        "name": "voltile",
        "version": env!("CARGO_PKG_VERSION"),
        "protocol": voltile_protocol::PROTOCOL_VERSION,
        "uptime_seconds": app.uptime_seconds(),
        "demo": *lock(&app.demo),
        "scenes": scenes,
        "jobs_active": app.jobs.active(),
        "free_render_slots": app.render.available(),
        "free_compute_slots": app.compute.available(),
        "chunk_cache": {"hits": cache.hits, "misses": cache.misses, "bytes": cache.bytes, "entries": cache.entries},
        "limits": {
            "max_region_voxels": app.limits.max_region_voxels,
            "max_image_pixels": app.limits.max_image_pixels,
            "max_concurrent_renders": app.limits.max_concurrent_renders,
            "max_concurrent_compute": app.limits.max_concurrent_compute,
            "max_upload_bytes": app.limits.max_upload_bytes,
        },
    }))
}

/// `GET /api/datasets`
pub async fn list_datasets(State(app): State<AppState>) -> ApiResult<Response> {
    let a = app.clone();
    let list = app
        .compute
        .run("GET /api/datasets", move || a.store.list())
        .await?
        .map_err(|e| ServerError::from_store("GET /api/datasets", e))?;
    Ok(Json(list).into_response())
}

/// `GET /api/datasets/{name}`
pub async fn dataset_info(
    State(app): State<AppState>,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let what = format!("GET /api/datasets/{name}");
    let info = app
        .store
        .info(&name)
        .map_err(|e| ServerError::from_store(&what, e))?;
    Ok(Json(info).into_response())
}

/// `DELETE /api/datasets/{name}`
pub async fn remove_dataset(
    State(app): State<AppState>,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let what = format!("DELETE /api/datasets/{name}");
    app.store
        .remove(&name)
        .map_err(|e| ServerError::from_store(&what, e))?;
    app.volumes.forget(&name);
    tracing::info!(dataset = %name, "removed");
    Ok(Json(json!({"removed": name})).into_response())
}

/// The best encoding the client accepts for binary data: zstd, then gzip (q=0 means refused).
fn pick_encoding(headers: &HeaderMap) -> Option<&'static str> {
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
    ["zstd", "gzip"].into_iter().find(|n| accepted(n))
}

fn header_str(s: &str) -> HeaderValue {
    HeaderValue::from_str(s).unwrap_or_else(|_| HeaderValue::from_static("?"))
}

/// One data request on a dataset: its query parameters and the selection they name. Every data
/// endpoint goes through it (parameters, selection, reading, response headers).
struct DataQuery {
    p: Params,
    ds: Dataset,
    sel: Selection,
}

impl DataQuery {
    /// Resolves the selection parameters of `p` on dataset `name` (see [`selection`]).
    fn new(app: &AppState, p: Params, name: &str, auto_level: bool) -> ApiResult<DataQuery> {
        let (ds, sel) = selection(app, &p, name, auto_level)?;
        Ok(DataQuery { p, ds, sel })
    }

    /// Reads the selection on the compute pool.
    async fn read(&self, app: &AppState) -> ApiResult<AnyVolume> {
        let (s, ds) = (self.sel, self.ds.clone());
        let w = self.p.what.clone();
        app.compute
            .run(&self.p.what, move || {
                ds.read_region(s.level, s.t, &s.region)
            })
            .await?
            .map_err(|e| ServerError::from_store(&w, e))
    }

    /// The selection as JSON, for analysis results.
    fn json(&self) -> serde_json::Value {
        json!({"dataset": self.ds.name(), "level": self.sel.level, "t": self.sel.t,
               "region": self.sel.region.to_string()})
    }

    /// `X-Voltile-*` headers describing the selection.
    fn headers(&self, resp: &mut Response) {
        selection_headers(resp, &self.ds, &self.sel);
    }

    /// The isosurface options: the required `value` and the physical frame of the CLI (level
    /// 0's voxel (0,0,0) centre at the origin, coarse voxels centred over the level-0 voxels
    /// they average).
    fn iso_options(&self) -> ApiResult<IsoOptions> {
        let p = &self.p;
        let value = p
            .f64("value")?
            .ok_or_else(|| p.bad("parameter value (the iso level) is required".into()))?;
        Ok(IsoOptions {
            level: value,
            spacing: level_spacing(&self.ds, self.sel.level),
            origin: voltile_ops::physical_origin(self.ds.info(), self.sel.level, &self.sel.region),
        })
    }
}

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

/// `GET /api/datasets/{name}/region?level=&t=&region=x0,y0,z0:x1,y1,z1`: the voxels as little
/// endian binary, z,y,x order, shape and type in the `X-Voltile-*` headers.
pub async fn region(
    State(app): State<AppState>,
    p: Params,
    headers: HeaderMap,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let q = DataQuery::new(&app, p, &name, false)?;
    let (ds, sel, p) = (&q.ds, q.sel, &q.p);
    let (s, sds) = (sel, ds.clone());
    let what = p.what.clone();
    let encoding = pick_encoding(&headers);
    let total = sel.region.voxels() * ds.info().voxel_type.size_bytes() as u64;
    if encoding.is_none() && total > app.limits.stream_above_bytes {
        return Ok(stream_region(&app, &p.what, ds.clone(), sel, total));
    }
    let (bytes, encoding) = app
        .compute
        .run(
            &p.what,
            move || -> ApiResult<(Vec<u8>, Option<&'static str>)> {
                let ty = sds.info().voxel_type;
                let n = (s.region.voxels() as usize)
                    .checked_mul(ty.size_bytes())
                    .ok_or_else(|| ServerError::TooLarge(format!("{what}: region too large")))?;
                let mut out = vec![0u8; n];
                sds.read_region_bytes(s.level, s.t, &s.region, &mut out)
                    .map_err(|e| ServerError::from_store(&what, e))?;
                if cfg!(target_endian = "big") {
                    let w = ty.size_bytes();
                    if w > 1 {
                        for c in out.chunks_exact_mut(w) {
                            c.reverse();
                        }
                    }
                }
                // Compressed here, on the bounded pool, rather than by the compression layer on
                // the async threads (which leaves responses that carry an encoding alone).
                let enc =
                    |e: std::io::Error| ServerError::Internal(format!("{what}: compressing: {e}"));
                match encoding {
                    Some("zstd") if out.len() > 1024 => {
                        Ok((zstd::bulk::compress(&out, 1).map_err(enc)?, Some("zstd")))
                    }
                    Some("gzip") if out.len() > 1024 => {
                        let mut e = flate2::write::GzEncoder::new(
                            Vec::with_capacity(out.len() / 2),
                            flate2::Compression::fast(),
                        );
                        std::io::Write::write_all(&mut e, &out).map_err(enc)?;
                        Ok((e.finish().map_err(enc)?, Some("gzip")))
                    }
                    _ => Ok((out, None)),
                }
            },
        )
        .await??;
    let mut resp = Response::new(Body::from(bytes));
    resp.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    if let Some(e) = encoding {
        resp.headers_mut()
            .insert(header::CONTENT_ENCODING, HeaderValue::from_static(e));
    }
    resp.headers_mut()
        .insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    q.headers(&mut resp);
    Ok(resp)
}

/// Streams a region in z-slabs aligned to the chunk grid: each slab is read on the compute pool
/// (the slot is held only while reading) and queued (at most two slabs ahead) for the socket,
/// so reading the next slab overlaps sending the previous one and memory stays at a few slabs.
fn stream_region(
    app: &AppState,
    what: &str,
    dataset: Dataset,
    sel: Selection,
    total: u64,
) -> Response {
    use axum::body::Bytes;
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(2);
    let app = app.clone();
    let what = what.to_string();
    let ch_z = dataset
        .chunk_shape(sel.level)
        .map(|c| c[2])
        .unwrap_or(64)
        .max(1);
    let r = sel.region;
    let (s2, ds2) = (sel, dataset.clone());
    tokio::spawn(async move {
        let mut z = r.min[2];
        while z < r.max[2] {
            let z1 = ((z / ch_z + 1) * ch_z).min(r.max[2]);
            let mut slab = r;
            slab.min[2] = z;
            slab.max[2] = z1;
            let ds = ds2.clone();
            let (level, t) = (s2.level, s2.t);
            let w = what.clone();
            let res = app
                .compute
                .run(&what, move || -> Result<Vec<u8>, String> {
                    let ty = ds.info().voxel_type;
                    let mut out = vec![0u8; slab.voxels() as usize * ty.size_bytes()];
                    ds.read_region_bytes(level, t, &slab, &mut out)
                        .map_err(|e| format!("{w}: {e}"))?;
                    if cfg!(target_endian = "big") && ty.size_bytes() > 1 {
                        for c in out.chunks_exact_mut(ty.size_bytes()) {
                            c.reverse();
                        }
                    }
                    Ok(out)
                })
                .await;
            let item = match res {
                Ok(Ok(v)) => Ok(Bytes::from(v)),
                Ok(Err(e)) => Err(std::io::Error::other(e)),
                Err(e) => Err(std::io::Error::other(e.to_string())),
            };
            let failed = item.is_err();
            if let Err(e) = &item {
                tracing::warn!(error = %e, "region stream aborted");
            }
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
    h.insert(header::CONTENT_LENGTH, header_str(&total.to_string()));
    h.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    selection_headers(&mut resp, &dataset, &sel);
    resp
}

/// Log-scaled grey picture of a 2D histogram: value along x, gradient magnitude up.
fn hist2d_png(h: &voltile_process::Histogram2d) -> ApiResult<Vec<u8>> {
    let (w, ht) = (h.value_bins, h.grad_bins);
    let logs = h.log_counts();
    let max = logs.iter().cloned().fold(0.0f32, f32::max).max(1e-12);
    let mut px = vec![0u8; w * ht];
    for g in 0..ht {
        let row = ht - 1 - g;
        for v in 0..w {
            let c = logs.get(g * w + v).copied().unwrap_or(0.0);
            px[row * w + v] = (255.0 * c / max).round().clamp(0.0, 255.0) as u8;
        }
    }
    encode_png(w as u32, ht as u32, PixelFormat::Gray8, &px)
        .map_err(|e| ServerError::Internal(format!("PNG: {e}")))
}

/// Bar chart of a 1D histogram, log-scaled counts, one column per bin.
fn hist1d_png(counts: &[u64]) -> ApiResult<Vec<u8>> {
    let (w, ht) = (counts.len().max(1), 128usize);
    let max = counts.iter().copied().max().unwrap_or(0) as f64;
    let lmax = (1.0 + max).ln().max(1e-12);
    let mut px = vec![255u8; w * ht];
    for (x, &c) in counts.iter().enumerate() {
        let bar = ((1.0 + c as f64).ln() / lmax * ht as f64).round() as usize;
        for y in ht - bar.min(ht)..ht {
            px[y * w + x] = 40;
        }
    }
    encode_png(w as u32, ht as u32, PixelFormat::Gray8, &px)
        .map_err(|e| ServerError::Internal(format!("PNG: {e}")))
}

fn png_response(bytes: Vec<u8>) -> Response {
    ([(header::CONTENT_TYPE, "image/png")], bytes).into_response()
}

/// `GET /api/datasets/{name}/histogram?kind=1d|2d&bins=&gbins=&vmin=&vmax=&format=json|png`
/// plus the selection parameters (`level` defaults to the finest that fits the region limit).
pub async fn histogram(
    State(app): State<AppState>,
    p: Params,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let kind = p.choice("kind", &["1d", "2d"])?;
    let format = p.choice("format", &["json", "png"])?;
    let bins = p.usize_in("bins", 256, 1..=4096)?;
    let gbins = p.usize_in("gbins", 256, 1..=4096)?;
    let range = match (p.f64("vmin")?, p.f64("vmax")?) {
        (Some(a), Some(b)) if b > a => Some((a, b)),
        (None, None) => None,
        _ => return Err(p.bad("vmin and vmax must be given together with vmax > vmin".into())),
    };
    let q = DataQuery::new(&app, p, &name, true)?;
    let vol = q.read(&app).await?;
    let (p, sel_json) = (&q.p, q.json());
    let what = p.what.clone();
    let spacing = level_spacing(&q.ds, q.sel.level);
    if kind == "1d" {
        let h = app
            .compute
            .run(&p.what, move || any::histogram_1d(&vol, bins, range))
            .await?
            .map_err(|e| ServerError::from_process(&what, e))?;
        if format == "png" {
            return Ok(png_response(hist1d_png(&h.counts)?));
        }
        let total = h.total();
        return Ok(Json(json!({
            "kind": "1d", "selection": sel_json, "min": h.min, "max": h.max, "bins": h.bins(),
            "counts": h.counts, "outside": h.outside, "non_finite": h.non_finite, "total": total,
        }))
        .into_response());
    }
    let opts = Hist2dOptions {
        value_bins: bins,
        grad_bins: gbins,
        value_range: range,
        grad_range: None,
        spacing,
    };
    let h = app
        .compute
        .run(&p.what, move || any::histogram_2d(&vol, &opts))
        .await?
        .map_err(|e| ServerError::from_process(&what, e))?;
    if format == "png" {
        return Ok(png_response(hist2d_png(&h)?));
    }
    let total = h.total();
    let mut v = serde_json::to_value(&h).map_err(|e| ServerError::Internal(e.to_string()))?;
    if let Some(o) = v.as_object_mut() {
        o.insert("kind".into(), json!("2d"));
        o.insert("selection".into(), sel_json);
        o.insert("total".into(), json!(total));
    }
    Ok(Json(v).into_response())
}

/// `GET /api/datasets/{name}/stats` (selection parameters; `level` defaults as for histograms).
pub async fn stats(
    State(app): State<AppState>,
    p: Params,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let q = DataQuery::new(&app, p, &name, true)?;
    let vol = q.read(&app).await?;
    let s = app
        .compute
        .run(&q.p.what, move || any::statistics(&vol))
        .await?;
    Ok(Json(json!({
        "selection": q.json(),
        "stats": s.stats,
        "percentiles": s.percentiles,
    }))
    .into_response())
}

/// The shared start of the isosurface and isopoints endpoints: the `format` (one of
/// `formats`, the first the default), the selection, the iso options and the voxels.
async fn iso_query(
    app: &AppState,
    p: Params,
    name: &str,
    formats: &[&'static str],
) -> ApiResult<(DataQuery, &'static str, IsoOptions, AnyVolume)> {
    let format = p.choice("format", formats)?;
    let q = DataQuery::new(app, p, name, true)?;
    let opts = q.iso_options()?;
    let vol = q.read(app).await?;
    Ok((q, format, opts, vol))
}

/// `GET /api/datasets/{name}/isosurface?value=&format=glb|ply` (selection parameters).
pub async fn isosurface(
    State(app): State<AppState>,
    p: Params,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let (q, format, opts, vol) = iso_query(&app, p, &name, &["glb", "ply"]).await?;
    let what = q.p.what.clone();
    let (bytes, verts, tris, empty) = app
        .compute
        .run(&q.p.what, move || -> ApiResult<_> {
            let iso =
                any::isosurface(&vol, &opts).map_err(|e| ServerError::from_process(&what, e))?;
            let enc = if format == "glb" {
                voltile_formats::mesh::encode_glb(&iso.mesh)
            } else {
                voltile_formats::mesh::encode_ply(&iso.mesh)
            }
            .map_err(|e| ServerError::Internal(format!("{what}: encoding the mesh: {e}")))?;
            Ok((
                enc,
                iso.mesh.vertex_count(),
                iso.mesh.triangle_count(),
                iso.empty_reason.map(|r| format!("{r:?}")),
            ))
        })
        .await??;
    let ctype = if format == "glb" {
        "model/gltf-binary"
    } else {
        "application/octet-stream"
    };
    let mut resp = ([(header::CONTENT_TYPE, ctype)], bytes).into_response();
    q.headers(&mut resp);
    let h = resp.headers_mut();
    h.insert("x-voltile-vertices", header_str(&verts.to_string()));
    h.insert("x-voltile-triangles", header_str(&tris.to_string()));
    if let Some(r) = empty {
        h.insert("x-voltile-empty", header_str(&r));
    }
    Ok(resp)
}

/// `GET /api/datasets/{name}/isopoints?value=&format=ply|json` (selection parameters).
pub async fn isopoints(
    State(app): State<AppState>,
    p: Params,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    let (q, format, opts, vol) = iso_query(&app, p, &name, &["ply", "json"]).await?;
    let what = q.p.what.clone();
    let pts = app
        .compute
        .run(&q.p.what, move || any::isopoints(&vol, &opts))
        .await?
        .map_err(|e| ServerError::from_process(&what, e))?;
    if format == "json" {
        return Ok(Json(json!({
            "count": pts.points.positions.len(),
            "positions": pts.points.positions,
            "empty": pts.empty_reason.map(|r| format!("{r:?}")),
        }))
        .into_response());
    }
    let bytes = voltile_formats::mesh::encode_points_ply(&pts.points)
        .map_err(|e| ServerError::Internal(format!("{what}: encoding points: {e}")))?;
    let mut resp = ([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response();
    q.headers(&mut resp);
    Ok(resp)
}

/// Checks that a dataset exists (for handlers that only need its info).
pub fn require_dataset(app: &AppState, what: &str, name: &str) -> ApiResult<()> {
    open_dataset(app, what, name).map(|_| ())
}
