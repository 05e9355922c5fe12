//! The OpenAPI 3.1 document of the HTTP API, written by hand from one route table ([`ROUTES`]),
//! served at `GET /api/openapi.json`.

use serde_json::{Map, Value, json};

/// A documented route: method, path (OpenAPI template syntax), summary, query parameters
/// (`name`, description), body description (if any), response media type.
pub struct Route {
    pub method: &'static str,
    pub path: &'static str,
    pub summary: &'static str,
    pub query: &'static [(&'static str, &'static str)],
    pub body: Option<&'static str>,
    pub response: &'static str,
}

const SEL: [(&str, &str); 3] = [
    (
        "level",
        "resolution level (0 = full); default 0, or for analyses the finest that fits max_region_voxels",
    ),
    ("t", "time step (default 0)"),
    (
        "region",
        "x0,y0,z0:x1,y1,z1 half-open, in voxels of the level (default: the whole level)",
    ),
];

macro_rules! q {
    ($($extra:expr),* $(,)?) => {
        &[SEL[0], SEL[1], SEL[2], $($extra),*]
    };
}

/// Every route the server answers.
pub const ROUTES: &[Route] = &[
    Route {
        method: "get",
        path: "/api/openapi.json",
        summary: "This document",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/status",
        summary: "Server status: version, demo-data progress, pools, cache, limits",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/datasets",
        summary: "Every dataset with its metadata",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/datasets/{name}",
        summary: "Metadata of one dataset (dims, type, levels, statistics, histogram, provenance)",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "delete",
        path: "/api/datasets/{name}",
        summary: "Remove a dataset",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/datasets/{name}/region",
        summary: "Voxels of a region as little-endian binary, z,y,x order; X-Voltile-Dims (x,y,z), X-Voltile-Dtype, X-Voltile-Region, X-Voltile-Level, X-Voltile-T headers; gzip/zstd when accepted",
        query: q!(),
        body: None,
        response: "application/octet-stream",
    },
    Route {
        method: "get",
        path: "/api/datasets/{name}/histogram",
        summary: "1D histogram or 2D value × gradient-magnitude histogram, as JSON or a PNG picture",
        query: q!(
            ("kind", "1d (default) or 2d"),
            ("bins", "value bins, 1..=4096 (default 256)"),
            ("gbins", "gradient bins of a 2D histogram (default 256)"),
            ("vmin", "low end of the value range"),
            ("vmax", "high end of the value range"),
            ("format", "json (default) or png")
        ),
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/datasets/{name}/stats",
        summary: "Statistics (count, min, max, mean, std, percentiles) of a selection",
        query: q!(),
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/datasets/{name}/isosurface",
        summary: "Marching-cubes isosurface as binary glTF or PLY",
        query: q!(
            ("value", "iso level (required)"),
            ("format", "glb (default) or ply")
        ),
        body: None,
        response: "model/gltf-binary",
    },
    Route {
        method: "get",
        path: "/api/datasets/{name}/isopoints",
        summary: "Points on the isosurface as PLY or JSON",
        query: q!(
            ("value", "iso level (required)"),
            ("format", "ply (default) or json")
        ),
        body: None,
        response: "application/octet-stream",
    },
    Route {
        method: "get",
        path: "/api/jobs",
        summary: "Derived-dataset jobs, with state and progress",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "post",
        path: "/api/jobs",
        summary: "Start a derived-dataset job (202 with the job id)",
        query: &[],
        body: Some(
            "{\"op\": \"crop\"|\"resample\"|\"gradient\", \"source\", \"output\", \"level\"?, \"t\"?, \"region\"?, \"dims\"? (resample), \"overwrite\"?}",
        ),
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/jobs/{id}",
        summary: "State (queued, running, done, failed), phase (queued, starting, computing, finishing, done, failed), progress 0..1 (monotonic over all phases, 1 once done) and error of a job",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/tf",
        summary: "Names of the transfer-function presets and of the saved functions",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/tf/{name}",
        summary: "A saved transfer function, or a preset over a dataset's value range",
        query: &[
            ("dataset", "dataset whose value range a preset spans"),
            ("domain", "lo,hi value range of a preset (default 0,1)"),
        ],
        body: None,
        response: "application/json",
    },
    Route {
        method: "put",
        path: "/api/tf/{name}",
        summary: "Save a transfer function (validated) as <store>/tf/<name>.json",
        query: &[],
        body: Some("a transfer function (domain, gradient_max, points, widgets)"),
        response: "application/json",
    },
    Route {
        method: "delete",
        path: "/api/tf/{name}",
        summary: "Remove a saved transfer function",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/scenes",
        summary: "Scenes with their dataset, revision and attached clients",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "post",
        path: "/api/scenes",
        summary: "Create a scene (201): {\"dataset\"?, \"events\"?}",
        query: &[],
        body: Some("{\"dataset\": name, \"events\": [scene events]} (both optional)"),
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/api/scenes/{id}",
        summary: "The state and revision of a scene",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "delete",
        path: "/api/scenes/{id}",
        summary: "Remove a scene",
        query: &[],
        body: None,
        response: "application/json",
    },
    Route {
        method: "post",
        path: "/api/scenes/{id}/events",
        summary: "Apply one event or an array of events and broadcast the new state",
        query: &[],
        body: Some("a scene event {\"type\": ...} or an array of them"),
        response: "application/json",
    },
    Route {
        method: "get",
        path: "/ws/scene/{id}",
        summary: "WebSocket: attach to a scene. Client text messages: scene events, {\"type\":\"view\",width,height}, {\"type\":\"ping\"}. Server text messages: welcome, state, error, pong, lens-histogram; binary: frames (magic VTFR, u32 LE header length, JSON FrameHeader, JPEG/PNG)",
        query: &[],
        body: None,
        response: "application/octet-stream",
    },
];

/// Builds the document.
pub fn document() -> Value {
    let mut paths = Map::new();
    for r in ROUTES.iter().chain(crate::http::views::ROUTES) {
        let mut params: Vec<Value> = Vec::new();
        for seg in r.path.split('/') {
            if let Some(n) = seg.strip_prefix('{').and_then(|s| s.strip_suffix('}')) {
                params.push(json!({"name": n, "in": "path", "required": true, "schema": {"type": "string"}}));
            }
        }
        for (n, d) in r.query {
            params.push(json!({"name": n, "in": "query", "required": *n == "value", "description": d, "schema": {"type": "string"}}));
        }
        let mut op = json!({
            "summary": r.summary,
            "operationId": format!("{}{}", r.method, r.path.replace(['/', '{', '}', '.'], "_")),
            "parameters": params,
            "responses": {
                "200": {"description": "success", "content": {r.response: {}}},
                "4XX": {"description": "bad request; the body is {\"error\": \"...\"} naming the request and what was wrong",
                        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}},
            },
        });
        // The request guards (`crate::http::guard`) answer these before any handler.
        let refusal = |d: &str| json!({"description": d, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}});
        op["responses"]["401"] = refusal(
            "the server has an access token and the request carries none (header, query or cookie)",
        );
        op["responses"]["403"] = if r.method == "get" && !r.path.starts_with("/ws/") {
            refusal("unknown Host on a loopback server (see --allow-host)")
        } else {
            refusal(
                "unknown Host on a loopback server (see --allow-host), or a page of another origin (see --allow-origin); requests without Origin pass",
            )
        };
        if let Some(b) = r.body {
            op["requestBody"] =
                json!({"description": b, "required": true, "content": {"application/json": {}}});
            op["responses"]["415"] =
                refusal("the body was not sent with Content-Type: application/json");
        }
        let entry = paths
            .entry(r.path.to_string())
            .or_insert_with(|| Value::Object(Map::new()));
        if let Value::Object(m) = entry {
            m.insert(r.method.to_string(), op);
        }
    }
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "Voltile",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Roam large volume datasets: catalog, regions, analyses, derived datasets, transfer functions and shared scenes with streamed frames. When the server has an access token, every request needs `Authorization: Bearer <token>`, `?token=<token>` or the `voltile_token_<port>` cookie (a page URL opened with `?token=` sets it and redirects to the URL without the token). Request bodies must be sent as `application/json`. On a loopback bind only requests addressed to the server's own names are answered (`--allow-host` adds names), and state-changing requests and WebSockets from pages of other origins are refused (`--allow-origin` allows an origin).",
        },
        "paths": paths,
        "components": {
            "schemas": {"Error": {"type": "object", "properties": {"error": {"type": "string"}}, "required": ["error"]}},
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}, "query": {"type": "apiKey", "in": "query", "name": "token"}, "cookie": {"type": "apiKey", "in": "cookie", "name": "voltile_token_PORT"}},
        },
    })
}
