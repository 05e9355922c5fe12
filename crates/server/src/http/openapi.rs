//! The OpenAPI 3.1 document of the HTTP API, served at `GET /api/openapi.json` and written by
//! hand from one typed route table: [`ROUTES`] here and `ROUTES` of [`crate::http::views`].
//! Each [`Route`] names its parameters with their types and bounds ([`Param`], [`Schema`]), its
//! request body (a schema of [`components`], which mirror the serde types the handlers parse:
//! scene events, transfer functions, jobs) and every response it can give ([`Resp`]), with
//! media types, body schemas and the links a client follows from a created scene or job.
//! The request guards' answers (401, 403, and 413 / 415 for routes with a body) are added to
//! every route by [`document`].
//!
//! The route tables are written one builder chain a route (`Route::get(path, summary)
//! .params(..).body(..).responds(..)`), one line per part however long: a table row reads
//! across, and rustfmt leaves chains with long string literals as they are written.

use serde_json::{Map, Value, json};

/// Where a parameter is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum In {
    Path,
    Query,
}

/// The type of a parameter, as the handler parses it.
#[derive(Debug, Clone, Copy)]
pub enum Schema {
    /// A whole number in `min..=max`.
    Int { min: u64, max: u64 },
    /// A finite number in `min..=max` (either end open when `None`).
    Num { min: Option<f64>, max: Option<f64> },
    /// A finite number above 0, at most `max` when given.
    Positive { max: Option<f64> },
    /// One of these words (matched without regard to case; the first is the default).
    Enum(&'static [&'static str]),
    /// `true` or `false`.
    Bool,
    /// A string matching a regular expression.
    Pattern(&'static str),
    /// A dataset or transfer-function name: 1..=128 of `[A-Za-z0-9._-]`, not starting with `.`
    /// or `-`, without `..` (`voltile_store::validate_name`).
    Name,
    /// Any string (scene ids).
    Str,
}

/// Any `u64`.
pub const U64: Schema = Schema::Int {
    min: 0,
    max: u64::MAX,
};
/// A finite number.
pub const NUM: Schema = Schema::Num {
    min: None,
    max: None,
};
/// What `str::trim` removes around each number of a list: Unicode white space.
macro_rules! ws {
    () => {
        r"[\t\n\x0b\x0c\r \x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000]*"
    };
}
/// A whole number that fits `u64` (at most 19 digits but leading zeros), trimmed.
macro_rules! uint_re {
    () => {
        concat!(ws!(), r"\+?0*[0-9]{1,19}", ws!())
    };
}
/// A whole number that fits `u32`, trimmed.
macro_rules! u32_re {
    () => {
        concat!(ws!(), r"\+?0*[0-9]{1,9}", ws!())
    };
}
/// A finite number as `f64::from_str` reads it (at most 200 digits before the point and a
/// two-digit exponent, so that it never overflows), trimmed.
macro_rules! num_re {
    () => {
        concat!(
            ws!(),
            r"[-+]?([0-9]{1,200}(\.[0-9]*)?|\.[0-9]+)([eE][-+]?0*[0-9]{1,2})?",
            ws!()
        )
    };
}

/// `x,y,z`: three whole numbers that fit `u64`, comma-separated.
macro_rules! uint3_re {
    () => {
        concat!(uint_re!(), ",", uint_re!(), ",", uint_re!())
    };
}

/// `x0,y0,z0:x1,y1,z1` (whole numbers; white space around each is ignored).
pub const REGION: Schema = Schema::Pattern(REGION_PATTERN);
const REGION_PATTERN: &str = concat!("^", uint3_re!(), ":", uint3_re!(), "$");
/// `x,y,z` of three whole numbers.
pub const UINT3: Schema = Schema::Pattern(concat!("^", uint3_re!(), "$"));
/// `x,y,W,H` of four whole numbers that fit `u32` (at most 9 digits but leading zeros).
pub const UINT4: Schema = Schema::Pattern(concat!(
    "^",
    u32_re!(),
    ",",
    u32_re!(),
    ",",
    u32_re!(),
    ",",
    u32_re!(),
    "$"
));
/// `x,y,z` of three finite numbers.
pub const VEC3: Schema =
    Schema::Pattern(concat!("^", num_re!(), ",", num_re!(), ",", num_re!(), "$"));
/// `lo,hi` of two finite numbers.
pub const PAIR: Schema = Schema::Pattern(concat!("^", num_re!(), ",", num_re!(), "$"));

/// A path or query parameter.
#[derive(Debug, Clone, Copy)]
pub struct Param {
    pub name: &'static str,
    pub location: In,
    pub schema: Schema,
    pub description: &'static str,
    pub required: bool,
}

impl Param {
    /// An optional query parameter.
    pub const fn query(name: &'static str, schema: Schema, description: &'static str) -> Param {
        Param {
            name,
            location: In::Query,
            schema,
            description,
            required: false,
        }
    }

    /// A path parameter (always required).
    pub const fn path(name: &'static str, schema: Schema, description: &'static str) -> Param {
        Param {
            name,
            location: In::Path,
            schema,
            description,
            required: true,
        }
    }

    /// The optional `format` query parameter: one of `choices`, the first the default.
    pub const fn format(choices: &'static [&'static str], description: &'static str) -> Param {
        Param::query("format", Schema::Enum(choices), description)
    }

    /// The same parameter, required.
    pub const fn required(self) -> Param {
        Param {
            required: true,
            ..self
        }
    }
}

/// A JSON request body: the name of its schema in [`components`].
#[derive(Debug, Clone, Copy)]
pub struct Body {
    pub schema: &'static str,
    pub description: &'static str,
    /// Whether an empty body is refused (an empty body of `POST /api/scenes` means `{}`).
    pub required: bool,
}

impl Body {
    /// A body that must be given.
    pub const fn json(schema: &'static str, description: &'static str) -> Body {
        Body {
            schema,
            description,
            required: true,
        }
    }

    /// A body that may be left empty.
    pub const fn optional_json(schema: &'static str, description: &'static str) -> Body {
        Body {
            schema,
            description,
            required: false,
        }
    }
}

/// A link from a response to another operation: `parameter` of `operation` is taken from the
/// response (`$response.body#/id`).
#[derive(Debug, Clone, Copy)]
pub struct Link {
    pub name: &'static str,
    pub operation: &'static str,
    pub parameter: &'static str,
    pub expression: &'static str,
}

impl Link {
    /// A link that passes the response's `id` as the `id` parameter of `operation`.
    pub const fn by_id(name: &'static str, operation: &'static str) -> Link {
        Link {
            name,
            operation,
            parameter: "id",
            expression: "$response.body#/id",
        }
    }
}

/// One response a route can give: status, what it means, its media types (each with the name
/// of a schema in [`components`], or `None` for binary data) and links.
#[derive(Debug, Clone, Copy)]
pub struct Resp {
    pub status: u16,
    pub description: &'static str,
    pub content: &'static [(&'static str, Option<&'static str>)],
    pub links: &'static [Link],
}

impl Resp {
    /// A 200 with these media types.
    pub const fn ok(
        description: &'static str,
        content: &'static [(&'static str, Option<&'static str>)],
    ) -> Resp {
        Resp {
            status: 200,
            description,
            content,
            links: &[],
        }
    }

    /// The same response with another status.
    pub const fn status(self, status: u16) -> Resp {
        Resp { status, ..self }
    }

    /// The same response with these links.
    pub const fn links(self, links: &'static [Link]) -> Resp {
        Resp { links, ..self }
    }

    /// An error answered with the [`Error`](components) body.
    pub const fn error(status: u16, description: &'static str) -> Resp {
        Resp {
            status,
            description,
            content: ERROR_BODY,
            links: &[],
        }
    }
}

const ERROR_BODY: &[(&str, Option<&str>)] = &[("application/json", Some("Error"))];

/// 400: a parameter that is missing, of the wrong type or out of its bounds.
pub const E400: Resp = Resp::error(
    400,
    "a malformed request: a parameter missing, not of its type or outside its bounds, or a body that is not the expected JSON",
);
/// 404 for a dataset.
pub const E404_DATASET: Resp = Resp::error(404, "no such dataset");
/// 404 for a scene.
pub const E404_SCENE: Resp = Resp::error(404, "no such scene");
/// 413: more than a configured limit.
pub const E413: Resp = Resp::error(
    413,
    "the request asks for more than a configured limit (max_region_voxels, max_image_pixels, max_upload_bytes)",
);
/// 422: well-formed but impossible for this dataset or scene.
pub const E422: Resp = Resp::error(
    422,
    "well-formed but impossible here: a level, time step, region, index or voxel the dataset does not have, an event the scene cannot take",
);
/// 429: every slot or the memory budget busy for longer than the queue timeout.
pub const E429: Resp = Resp::error(
    429,
    "every compute / render slot or the memory budget was busy for longer than the queue timeout; try again",
);

/// The answers of a route reading a selection of a dataset: `ok`, or a malformed request, no
/// such dataset, too large, impossible here, or busy.
const fn with_data_errors(ok: Resp) -> [Resp; 6] {
    [ok, E400, E404_DATASET, E413, E422, E429]
}

/// A 200 with one JSON body.
macro_rules! ok_json {
    ($schema:expr, $desc:expr) => {
        Resp::ok($desc, &[("application/json", Some($schema))])
    };
}
pub(crate) use ok_json;

/// A documented route: method, path (OpenAPI template syntax), summary, parameters (path and
/// query), JSON body (if any) and every response of the handler.
#[derive(Debug, Clone, Copy)]
pub struct Route {
    pub method: &'static str,
    pub path: &'static str,
    pub summary: &'static str,
    pub params: &'static [Param],
    pub body: Option<Body>,
    pub responses: &'static [Resp],
}

impl Route {
    const fn new(method: &'static str, path: &'static str, summary: &'static str) -> Route {
        Route {
            method,
            path,
            summary,
            params: &[],
            body: None,
            responses: &[],
        }
    }

    /// A `GET` route with no parameters, no body and no responses yet.
    pub const fn get(path: &'static str, summary: &'static str) -> Route {
        Route::new("get", path, summary)
    }

    /// A `POST` route.
    pub const fn post(path: &'static str, summary: &'static str) -> Route {
        Route::new("post", path, summary)
    }

    /// A `PUT` route.
    pub const fn put(path: &'static str, summary: &'static str) -> Route {
        Route::new("put", path, summary)
    }

    /// A `DELETE` route.
    pub const fn delete(path: &'static str, summary: &'static str) -> Route {
        Route::new("delete", path, summary)
    }

    /// The same route with these path and query parameters.
    pub const fn params(self, params: &'static [Param]) -> Route {
        Route { params, ..self }
    }

    /// The same route with this JSON body.
    pub const fn body(self, body: Body) -> Route {
        Route {
            body: Some(body),
            ..self
        }
    }

    /// The same route with these responses.
    pub const fn responds(self, responses: &'static [Resp]) -> Route {
        Route { responses, ..self }
    }

    /// The operation id: the method and the path's words, `get_api_scenes_id`.
    pub fn operation_id(&self) -> String {
        let mut id = self.method.to_string();
        for w in self
            .path
            .split(|c: char| !c.is_ascii_alphanumeric())
            .filter(|w| !w.is_empty())
        {
            id.push('_');
            id.push_str(w);
        }
        id
    }
}

const DATASET: Param = Param::path("name", Schema::Name, "dataset name");
const SCENE: Param = Param::path("id", Schema::Str, "scene id (from POST /api/scenes)");
const TF_NAME: Param = Param::path(
    "name",
    Schema::Name,
    "transfer-function name: a saved function or a preset (grayscale, hot, cool-warm, seismic, ct, ct-soft-tissue, ct-bone, ct-vessels)",
);
const T: Param = Param::query(
    "t",
    U64,
    "time step (default 0); one the dataset does not have is 422",
);
const REGION_Q: Param = Param::query(
    "region",
    REGION,
    "x0,y0,z0:x1,y1,z1 half-open, in voxels of the level (default: the whole level); max must exceed min on every axis, and a region outside the level is 422",
);
const LEVEL_READ: Param = Param::query(
    "level",
    Schema::Int {
        min: 0,
        max: usize::MAX as u64,
    },
    "resolution level (0 = full resolution, the default); one the dataset does not have is 422",
);
const FORMAT_ISO_VALUE: Param = Param::query("value", NUM, "iso level").required();
const BINS: Param = Param::query(
    "bins",
    Schema::Int { min: 1, max: 4096 },
    "value bins (default 256)",
);

/// The parameters of an isosurface route: dataset, selection, iso level and `format`.
const fn iso_params(format: Param) -> [Param; 6] {
    [DATASET, LEVEL_READ, T, REGION_Q, FORMAT_ISO_VALUE, format]
}

/// Links from a created scene to the operations on it.
const SCENE_LINKS: &[Link] = &[
    Link::by_id("GetScene", "get_api_scenes_id"),
    Link::by_id("PostEvents", "post_api_scenes_id_events"),
    Link::by_id("Frame", "get_api_scenes_id_frame"),
    Link::by_id("Slice", "get_api_scenes_id_slice"),
    Link::by_id("Oblique", "get_api_scenes_id_oblique"),
    Link::by_id("Probe", "get_api_scenes_id_probe"),
    Link::by_id("Histogram", "get_api_scenes_id_histogram"),
    Link::by_id("CachedSteps", "get_api_scenes_id_cached_steps"),
    Link::by_id("WebSocket", "get_ws_scene_id"),
    Link::by_id("DeleteScene", "delete_api_scenes_id"),
];

/// Every route the server answers, but the scene views of [`crate::http::views::ROUTES`].
pub const ROUTES: &[Route] = &[
    Route::get("/api/openapi.json", "This document")
        .responds(&[ok_json!("Any", "the OpenAPI 3.1 document")]),
    Route::get("/api/status", "Server status: version, demo-data progress, pools, cache, memory (the pool of --memory: what requests and each cache hold), limits")
        .responds(&[ok_json!("Status", "the status")]),
    Route::get("/api/datasets", "Every dataset with its metadata")
        .responds(&[ok_json!("DatasetList", "the catalog"), E429]),
    Route::get("/api/datasets/{name}", "Metadata of one dataset (dims, type, levels, statistics, histogram, provenance)")
        .params(&[DATASET])
        .responds(&[ok_json!("DatasetInfo", "the dataset's metadata"), E400, E404_DATASET]),
    Route::delete("/api/datasets/{name}", "Remove a dataset")
        .params(&[DATASET])
        .responds(&[ok_json!("Removed", "removed"), E400, E404_DATASET]),
    Route::get("/api/datasets/{name}/region", "Voxels of a region as little-endian binary, z,y,x order; X-Voltile-Dims (x,y,z), X-Voltile-Dtype, X-Voltile-Region, X-Voltile-Level, X-Voltile-T headers; zstd or gzip Content-Encoding when accepted")
        .params(&[DATASET, LEVEL_READ, T, REGION_Q])
        .responds(&with_data_errors(Resp::ok(
            "the voxels",
            &[("application/octet-stream", None)],
        ))),
    Route::get("/api/datasets/{name}/histogram", "1D histogram or 2D value × gradient-magnitude histogram of a selection, as JSON (voltile histogram) or a PNG picture")
        .params(&[
            DATASET,
            Param::query("level", Schema::Int { min: 0, max: usize::MAX as u64, }, "resolution level (default 0); one the dataset does not have is 422"),
            T,
            REGION_Q,
            Param::query("kind", Schema::Enum(&["1d", "2d"]), "1d (default) or 2d"),
            BINS,
            Param::query("gbins", Schema::Int { min: 1, max: 4096 }, "gradient bins of a 2D histogram (default 128)"),
            Param::query("vmin", NUM, "low end of the value range (with vmax, which must be larger)"),
            Param::query("vmax", NUM, "high end of the value range (with vmin)"),
            Param::query("log", Schema::Bool, "logarithmic counts (default false)"),
            Param::format(&["json", "png"], "json (default) or png"),
        ])
        .responds(&with_data_errors(Resp::ok(
            "the histogram",
            &[("application/json", Some("Histogram")), ("image/png", None)],
        ))),
    Route::get("/api/datasets/{name}/stats", "Statistics (count, min, max, mean, std, percentiles) of a selection: the JSON of voltile stats --json")
        .params(&[DATASET, LEVEL_READ, T, REGION_Q])
        .responds(&with_data_errors(ok_json!("Statistics", "the statistics"))),
    Route::get("/api/datasets/{name}/time-stats", "Count, min, max, mean and std of every time step (a plot over time): stored by the import at level 0, or computed at the level asked for (default without stored ones: the coarsest)")
        .params(&[DATASET, Param::query("level", Schema::Int { min: 0, max: usize::MAX as u64 }, "resolution level; unasked: the stored level-0 statistics when the import kept them, else the coarsest level; one the dataset does not have is 422")])
        .responds(&with_data_errors(ok_json!("TimeStatistics", "the statistics of each step"))),
    Route::get("/api/datasets/{name}/isosurface", "Marching-cubes isosurface as binary glTF or PLY; X-Voltile-Vertices, X-Voltile-Triangles (and X-Voltile-Empty when there is none) headers")
        .params(&iso_params(Param::format(&["glb", "ply"], "glb (default) or ply")))
        .responds(&with_data_errors(Resp::ok(
            "the mesh",
            &[("model/gltf-binary", None), ("application/octet-stream", None)],
        ))),
    Route::get("/api/datasets/{name}/isopoints", "Points on the isosurface as PLY or JSON")
        .params(&iso_params(Param::format(&["ply", "json"], "ply (default) or json")))
        .responds(&with_data_errors(Resp::ok(
            "the points",
            &[("application/octet-stream", None), ("application/json", Some("Isopoints"))],
        ))),
    Route::get("/api/jobs", "Derived-dataset jobs, with state and progress")
        .responds(&[ok_json!("JobList", "every job, oldest first")]),
    Route::post("/api/jobs", "Start a derived-dataset job: crop, resample or gradient of a selection into a new dataset")
        .body(Body::json("JobRequest", "the job"))
        .responds(&[ok_json!("Job", "the job, queued") .status(202) .links(&[Link::by_id("GetJob", "get_api_jobs_id")]), E400, Resp::error(404, "no such source dataset"), Resp::error(409, "the output dataset exists and overwrite is not set, or is being replaced by another job"), E413, E422, Resp::error(429, "max_jobs jobs are already queued or running")]),
    Route::get("/api/jobs/{id}", "State (queued, running, done, failed), phase (queued, starting, computing, finishing, done, failed), progress 0..1 (monotonic over all phases, 1 once done), error and downloads of a job")
        .params(&[Param::path("id", U64, "job id (from POST /api/jobs or POST /api/movies)")])
        .responds(&[ok_json!("Job", "the job"), E400, Resp::error(404, "no such job")]),
    Route::post("/api/movies", "Render a keyframed movie of a scene as a job (H.264 MP4 by ffmpeg, at full quality; a preview is at most 480 pixels wide, 12 fps, half a sample per voxel); the keyframes are a keyframe file's [[key]] entries (docs/movie.md)")
        .body(Body::json("MovieRequest", "the movie"))
        .responds(&[ok_json!("Job", "the movie job, queued") .status(202) .links(&[Link::by_id("GetMovieJob", "get_api_jobs_id")]), E400, Resp::error(404, "no such scene"), E413, Resp::error(422, "keyframes or settings that cannot be rendered (the message names the field), or no ffmpeg on the server"), Resp::error(429, "max_jobs jobs are already queued or running, or the memory budget is taken")]),
    Route::get("/api/jobs/{id}/{file}", "A finished job's file: a movie's movie.mp4 (byte ranges, ETag) or keys.toml (the keyframe file voltile movie renders again)")
        .params(&[Param::path("id", U64, "job id"), Param::path("file", Schema::Enum(&["movie.mp4", "keys.toml"]), "the file")])
        .responds(&[Resp::ok("the file", &[("video/mp4", None), ("application/toml", None)]), Resp::ok("a byte range of the file", &[("video/mp4", None), ("application/toml", None)]).status(206), Resp::ok("not modified (If-None-Match)", &[]).status(304), E400, Resp::error(404, "no such job, or the job offers no such file (not a movie, failed, or its files were removed to make room)"), Resp::error(409, "the job has not finished"), Resp::error(416, "the range is outside the file")]),
    Route::get("/api/tf", "Names of the transfer-function presets and of the saved functions")
        .responds(&[ok_json!("TfList", "the names")]),
    Route::get("/api/tf/{name}", "A saved transfer function, or a preset over a dataset's value range")
        .params(&[TF_NAME, Param::query("dataset", Schema::Name, "dataset whose value range a preset spans"), Param::query("domain", PAIR, "lo,hi value range of a preset, hi > lo (default 0,1)")])
        .responds(&[ok_json!("TransferFunction", "the transfer function"), E400, Resp::error(404, "no saved function and no preset of that name, or no such dataset"), Resp::error(422, "a domain with hi ≤ lo")]),
    Route::put("/api/tf/{name}", "Save a transfer function (validated) as <store>/tf/<name>.json")
        .params(&[TF_NAME])
        .body(Body::json("TransferFunction", "the transfer function"))
        .responds(&[ok_json!("Saved", "saved"), E400, Resp::error(422, "not a valid transfer function (domain, colours, widget ranges)")]),
    Route::delete("/api/tf/{name}", "Remove a saved transfer function")
        .params(&[TF_NAME])
        .responds(&[ok_json!("Removed", "removed"), E400, Resp::error(404, "no saved transfer function of that name")]),
    Route::get("/api/scenes", "Scenes with their dataset, revision and attached clients")
        .responds(&[ok_json!("SceneList", "the scenes")]),
    Route::post("/api/scenes", "Create a scene of a dataset (default: the first of the store), or a copy of another scene's current state (copy_of: an independent scene), with events applied to its first state")
        .body(Body::optional_json("NewSceneBody", "the dataset (or copy_of) and events, all optional; an empty body, or null, is {}"))
        .responds(&[ok_json!("SceneCreated", "the scene, created").status(201).links(SCENE_LINKS), E400, Resp::error(404, "no such dataset, or no scene to copy"), Resp::error(422, "an event the scene cannot take, or a store without datasets"), Resp::error(429, "max_scenes scenes exist and none can be evicted (each has clients)")]),
    Route::get("/api/scenes/{id}", "The state and revision of a scene, its attached clients, and the latest status of each wall master attached to it (`voltile wall --scene`: frame, revision, quality, and every rank's read, transfer, render, sync and present times)")
        .params(&[SCENE])
        .responds(&[ok_json!("Scene", "the scene"), E404_SCENE]),
    Route::get("/api/scenes/{id}/cached-steps", "The time steps whose volumes, at the levels the scene's frames show (its context level and, when shown, its lens), are in memory now: the viewer's playback timeline")
        .params(&[SCENE])
        .responds(&[ok_json!("CachedSteps", "the steps in memory, in order"), E404_SCENE]),
    Route::delete("/api/scenes/{id}", "Remove a scene")
        .params(&[SCENE])
        .responds(&[ok_json!("Removed", "removed"), E404_SCENE]),
    Route::post("/api/scenes/{id}/events", "Apply one event or an array of events in order (stopping at the first invalid one) and broadcast the new state")
        .params(&[SCENE])
        .body(Body::json("SceneEvents", "a scene event or an array of them"))
        .responds(&[ok_json!("Rev", "the scene's revision after the events"), E400, Resp::error(404, "no such scene, or (set-dataset) no such dataset"), Resp::error(422, "an event the scene cannot take")]),
    Route::get("/ws/scene/{id}", "WebSocket: attach to a scene. Client text messages: scene events, {\"type\":\"view\",width,height}, {\"type\":\"ping\"}. Server text messages: welcome, state, error, pong, lens-histogram; binary: frames (magic VTFR, u32 LE header length, JSON FrameHeader, JPEG/PNG)")
        .params(&[SCENE])
        .responds(&[Resp { status: 101, description: "switching to the WebSocket protocol", content: &[], links: &[], }, Resp::error(400, "not a WebSocket upgrade request"), E404_SCENE, Resp::error(426, "the connection cannot be upgraded"), Resp::error(429, "the scene has max_clients_per_scene clients")]),
];

/// Every route of the document.
pub fn all_routes() -> impl Iterator<Item = &'static Route> {
    ROUTES
        .iter()
        .chain(crate::http::views::ROUTES)
        .chain(crate::http::walls::ROUTES)
}

fn param_schema(s: Schema, examples: &[String]) -> Value {
    match s {
        Schema::Int { min, max } => json!({"type": "integer", "minimum": min, "maximum": max}),
        Schema::Num { min, max } => {
            let mut v = json!({"type": "number"});
            if let Some(m) = min {
                v["minimum"] = json!(m);
            }
            if let Some(m) = max {
                v["maximum"] = json!(m);
            }
            v
        }
        Schema::Positive { max } => {
            let mut v = json!({"type": "number", "exclusiveMinimum": 0});
            if let Some(m) = max {
                v["maximum"] = json!(m);
            }
            v
        }
        Schema::Enum(words) => json!({"type": "string", "enum": words}),
        Schema::Bool => json!({"type": "boolean"}),
        Schema::Pattern(p) => json!({"type": "string", "pattern": p}),
        Schema::Name => {
            let mut v = json!({"$ref": "#/components/schemas/Name"});
            if !examples.is_empty() {
                v = json!({"allOf": [v], "examples": examples});
            }
            v
        }
        Schema::Str => json!({"type": "string"}),
    }
}

fn error_response(description: &str) -> Value {
    json!({"description": description, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}})
}

/// Builds the document; `datasets` (the store's names now) are given as examples of dataset
/// names (path parameters, a job's source, a new scene's dataset).
pub fn document(datasets: &[String]) -> Value {
    let mut paths = Map::new();
    for r in all_routes() {
        let params: Vec<Value> = r
            .params
            .iter()
            .map(|p| {
                let examples = if matches!(p.schema, Schema::Name)
                    && (p.name == "dataset" || r.path.starts_with("/api/datasets/"))
                {
                    datasets
                } else {
                    &[]
                };
                let mut schema = param_schema(p.schema, examples);
                if p.location == In::Query && !p.required {
                    // `Params` reads `?x=` as `x` not given.
                    schema = json!({"anyOf": [schema, {"type": "string", "maxLength": 0}]});
                }
                json!({
                    "name": p.name,
                    "in": match p.location { In::Path => "path", In::Query => "query" },
                    "required": p.required,
                    "description": p.description,
                    "schema": schema,
                })
            })
            .collect();
        let mut responses = Map::new();
        for resp in r.responses {
            let mut content = Map::new();
            for (media, schema) in resp.content {
                content.insert(
                    media.to_string(),
                    match schema {
                        Some(s) => json!({"schema": {"$ref": format!("#/components/schemas/{s}")}}),
                        None => json!({"schema": {"type": "string", "format": "binary"}}),
                    },
                );
            }
            let mut v = json!({"description": resp.description});
            if !content.is_empty() {
                v["content"] = Value::Object(content);
            }
            if !resp.links.is_empty() {
                let links: Map<String, Value> = resp
                    .links
                    .iter()
                    .map(|l| {
                        (
                            l.name.to_string(),
                            json!({"operationId": l.operation, "parameters": {l.parameter: l.expression}}),
                        )
                    })
                    .collect();
                v["links"] = Value::Object(links);
            }
            responses.insert(resp.status.to_string(), v);
        }
        // The request guards (`crate::http::guard`) answer these before any handler.
        responses.insert(
            "401".into(),
            error_response(
                "the server has an access token and the request carries none (header, query or cookie)",
            ),
        );
        responses.insert(
            "403".into(),
            error_response(if r.method == "get" && !r.path.starts_with("/ws/") {
                "unknown Host on a loopback server (see --allow-host)"
            } else {
                "unknown Host on a loopback server (see --allow-host), or a page of another origin (see --allow-origin); requests without Origin pass"
            }),
        );
        let mut op = json!({
            "summary": r.summary,
            "operationId": r.operation_id(),
            "parameters": params,
        });
        if let Some(b) = r.body {
            op["requestBody"] = json!({
                "description": b.description,
                "required": b.required,
                "content": {"application/json": {"schema": {"$ref": format!("#/components/schemas/{}", b.schema)}}},
            });
            responses.insert(
                "413".into(),
                error_response(
                    "the body, or what it asks for, is larger than a configured limit (max_upload_bytes, max_region_voxels)",
                ),
            );
            responses.insert(
                "415".into(),
                error_response("the body was not sent with Content-Type: application/json"),
            );
        }
        op["responses"] = Value::Object(responses);
        let entry = paths
            .entry(r.path.to_string())
            .or_insert_with(|| Value::Object(Map::new()));
        if let Value::Object(m) = entry {
            m.insert(r.method.to_string(), op);
        }
    }
    let mut schemas = components();
    if !datasets.is_empty() {
        for (schema, field) in [("JobRequest", "source"), ("NewScene", "dataset")] {
            let name = json!({"allOf": [r("Name")], "examples": datasets});
            if schema == "NewScene" {
                schemas[schema]["oneOf"][0]["properties"][field] =
                    json!({"oneOf": [name, {"type": "null"}]});
            } else if let Some(variants) = schemas[schema]["oneOf"].as_array_mut() {
                for v in variants {
                    v["properties"][field] = name.clone();
                }
            }
        }
    }
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "Voltile",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Roam large volume datasets: catalog, regions, analyses, derived datasets, transfer functions and shared scenes with streamed frames. When the server has an access token, every request needs `Authorization: Bearer <token>`, `?token=<token>` or the `voltile_token_<port>` cookie (a page URL opened with `?token=` sets it and redirects to the URL without the token). Request bodies must be sent as `application/json`. On a loopback bind only requests addressed to the server's own names are answered (`--allow-host` adds names), and state-changing requests and WebSockets from pages of other origins are refused (`--allow-origin` allows an origin). Every error is answered with the JSON body `{\"error\": \"<METHOD> <path>: what was wrong\"}`. Outside this document, `GET /zarr/<name>.ome.zarr/<key>` serves every dataset read-only as the Zarr v3 / OME-Zarr store it is on disk (single byte ranges, entity tags, the same token), for zarr-python, napari or Neuroglancer.",
        },
        "paths": paths,
        "components": {
            "schemas": schemas,
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}, "query": {"type": "apiKey", "in": "query", "name": "token"}, "cookie": {"type": "apiKey", "in": "cookie", "name": "voltile_token_PORT"}},
        },
    })
}

/// A `$ref` to a schema of [`components`].
fn r(name: &str) -> Value {
    json!({"$ref": format!("#/components/schemas/{name}")})
}

/// An array of exactly `n` items of `item`.
fn tuple(item: Value, n: usize) -> Value {
    json!({"type": "array", "items": item, "minItems": n, "maxItems": n})
}

/// Fields `names`, all of type `schema`.
fn of_type<'a>(schema: &Value, names: &[&'a str]) -> Vec<(&'a str, Value)> {
    names.iter().map(|n| (*n, schema.clone())).collect()
}

/// An open object schema whose fields are all required.
fn record(required: &[(&str, Value)]) -> Value {
    object(required, &[], false)
}

/// An object with `required` and optional `optional` properties; `closed`: unknown fields are
/// refused (serde's `deny_unknown_fields`).
fn object(required: &[(&str, Value)], optional: &[(&str, Value)], closed: bool) -> Value {
    let mut props = Map::new();
    for (k, v) in required.iter().chain(optional) {
        props.insert(k.to_string(), v.clone());
    }
    let names: Vec<&str> = required.iter().map(|(k, _)| *k).collect();
    let mut o = json!({"type": "object", "properties": props, "required": names});
    if closed {
        o["additionalProperties"] = json!(false);
    }
    o
}

/// The tag of variant number `index` of an internally tagged enum without
/// `deny_unknown_fields` (`RenderMode`, `Projection`): its name, or, as serde reads such a
/// tag, its index.
fn tag(name: &str, index: usize) -> Value {
    json!({"enum": [name, index]})
}

/// A scene event `{"type": name, ...fields}` (events refuse unknown fields, and serde reads
/// their tag by name only).
fn event(name: &str, required: &[(&str, Value)], optional: &[(&str, Value)]) -> Value {
    let mut req = vec![("type", json!({"const": name}))];
    req.extend(required.iter().cloned());
    object(&req, optional, true)
}

/// The schemas of bodies and answers: request bodies mirror the serde types their handlers
/// parse (`voltile_protocol::SceneEvent`, `voltile_core::tf::TransferFunction`,
/// `crate::jobs::JobRequest`), answers what the handlers write.
pub fn components() -> Value {
    let u64_ = json!({"type": "integer", "minimum": 0, "maximum": u64::MAX});
    let uint = json!({"type": "integer", "minimum": 0, "maximum": usize::MAX as u64});
    let num = json!({"type": "number"});
    // A region, or null (serde reads a missing `Option` as `None` too).
    let region_or_null = json!({"oneOf": [r("Region"), {"type": "null"}]});
    // What serde_json writes for an f64 that may be NaN or infinite.
    let num_or_null = json!({"type": ["number", "null"]});
    let string = json!({"type": "string"});
    let boolean = json!({"type": "boolean"});
    let vec3 = tuple(num.clone(), 3);
    let xyz = |t: &Value| record(&[("x", t.clone()), ("y", t.clone()), ("z", t.clone())]);
    let region = record(&[
        ("min", tuple(u64_.clone(), 3)),
        ("max", tuple(u64_.clone(), 3)),
    ]);
    let projection = json!({"oneOf": [
        record(&[("kind", tag("perspective", 0)), ("fovy_degrees", num.clone())]),
        record(&[("kind", tag("orthographic", 1)), ("height", num.clone())]),
    ]});
    let camera = object(
        &[
            ("eye", vec3.clone()),
            ("target", vec3.clone()),
            ("up", vec3.clone()),
        ],
        &[
            ("projection", r("Projection")),
            ("near", num.clone()),
            ("far", num.clone()),
            ("mirror", json!({"type": "boolean"})),
        ],
        false,
    );
    let level_choice = json!({"oneOf": [
        // A unit variant of an adjacently tagged enum: its content absent or null.
        object(&[("kind", json!({"const": "auto"}))], &[("level", json!({"type": "null"}))], false),
        record(&[("kind", json!({"const": "fixed"})), ("level", uint.clone())]),
    ]});
    let unit = json!({"type": "number", "minimum": 0, "maximum": 1});
    let control_point = record(&[("value", num.clone()), ("rgba", tuple(unit.clone(), 4))]);
    let widget = object(
        &[
            ("value_range", tuple(num.clone(), 2)),
            ("gradient_range", tuple(num.clone(), 2)),
            ("color", tuple(unit.clone(), 3)),
            ("opacity", unit.clone()),
        ],
        &[(
            "profile",
            json!({"type": "string", "enum": ["constant", "ramp-up", "ramp-down", "tent"]}),
        )],
        false,
    );
    let tf = object(
        &[("domain", tuple(num.clone(), 2))],
        &[
            ("name", string.clone()),
            (
                "gradient_max",
                json!({"type": "number", "exclusiveMinimum": 0}),
            ),
            (
                "points",
                json!({"type": "array", "items": r("ControlPoint")}),
            ),
            ("widgets", json!({"type": "array", "items": r("Widget")})),
        ],
        false,
    );
    // The serde names (`ct-bone-skin`) and the short names `GET /api/tf` lists (`ct`).
    let mut presets: Vec<Value> = Vec::new();
    for p in voltile_core::tf::Preset::ALL {
        for name in [serde_json::to_value(p).unwrap_or_default(), json!(p.name())] {
            if !presets.contains(&name) {
                presets.push(name);
            }
        }
    }
    let preset = json!({"type": "string", "enum": presets});
    let preset_name =
        json!({"type": "string", "enum": voltile_core::tf::Preset::ALL.map(|p| p.name())});
    let clip_plane = record(&[("point", vec3.clone()), ("normal", vec3.clone())]);
    let slices = object(
        &[
            ("x", u64_.clone()),
            ("y", u64_.clone()),
            ("z", u64_.clone()),
        ],
        &[("show_in_3d", boolean.clone())],
        false,
    );
    let mode = json!({"oneOf": [
        record(&[("mode", tag("composite", 0))]),
        record(&[("mode", tag("mip", 1))]),
        record(&[("mode", tag("isosurface", 2)), ("value", num.clone())]),
    ]});
    let quality = record(&[
        ("adaptive", boolean.clone()),
        ("target_ms", num.clone()),
        ("image_scale", num.clone()),
        ("samples_per_voxel", num.clone()),
    ]);
    // Every field has a default (paused, complete frames, 5 steps/s, loop); unknown ones are refused.
    let playback = object(
        &[],
        &[
            ("playing", boolean.clone()),
            (
                "mode",
                json!({"type": "string", "enum": ["complete", "fixed-rate"]}),
            ),
            (
                "rate",
                json!({"type": "number", "exclusiveMinimum": 0, "maximum": voltile_protocol::MAX_PLAYBACK_RATE}),
            ),
            (
                "repeat",
                json!({"type": "string", "enum": ["once", "loop", "bounce"]}),
            ),
        ],
        // Closed, as serde's deny_unknown_fields reads it (schemathesis sent unknown fields).
        true,
    );
    // `SceneEvent`'s variants, set-dataset first.
    let events = vec![
        event("set-dataset", &[("dataset", r("Name"))], &[]),
        event("set-time", &[("t", u64_.clone())], &[]),
        event("set-playback", &[("playback", r("Playback"))], &[]),
        event("set-camera", &[("camera", r("Camera"))], &[]),
        event(
            "rotate",
            &[
                ("from", tuple(num.clone(), 2)),
                ("to", tuple(num.clone(), 2)),
            ],
            &[],
        ),
        event(
            "orbit",
            &[("dx_degrees", num.clone()), ("dy_degrees", num.clone())],
            &[],
        ),
        event(
            "pan",
            &[("dx", num.clone()), ("dy", num.clone())],
            &[("aspect", num.clone())],
        ),
        event("zoom", &[("factor", num.clone())], &[]),
        // (serde reads a missing `Option` as `None`: no lens)
        event("set-lens", &[], &[("region", region_or_null.clone())]),
        event("set-crop", &[], &[("region", region_or_null.clone())]),
        event(
            "move-lens",
            &[(
                "delta",
                tuple(
                    json!({"type": "integer", "minimum": i64::MIN, "maximum": i64::MAX}),
                    3,
                ),
            )],
            &[],
        ),
        event("resize-lens", &[("factor", num.clone())], &[]),
        event(
            "set-levels",
            &[("context", r("LevelChoice")), ("lens", r("LevelChoice"))],
            &[],
        ),
        event("set-tf", &[("tf", r("TransferFunction"))], &[]),
        event("set-preset", &[("preset", r("Preset"))], &[]),
        event(
            "set-clip-planes",
            &[("planes", json!({"type": "array", "items": r("ClipPlane")}))],
            &[("cut_face_opacity", json!({"type": ["number", "null"]}))],
        ),
        event("set-slices", &[("slices", r("SlicePositions"))], &[]),
        event("set-mode", &[("mode", r("RenderMode"))], &[]),
        event("set-shading", &[("enabled", boolean.clone())], &[]),
        event("set-quality", &[("quality", r("QualityChoice"))], &[]),
        event("reset-camera", &[], &[]),
        event(
            "set-histogram-follows-lens",
            &[("enabled", boolean.clone())],
            &[],
        ),
        event(
            "set-exaggeration",
            &[(
                "factors",
                tuple(
                    json!({"type": "number", "minimum": 0.01, "maximum": 100}),
                    3,
                ),
            )],
            &[],
        ),
    ];
    // A new scene's dataset is given as "dataset", not as an event.
    let new_scene_event = json!({"oneOf": events[1..]});
    let scene_event = json!({"oneOf": events});
    let scene_state = record(&[
        ("version", u64_.clone()),
        ("dataset", string.clone()),
        ("dims", r("Dims")),
        ("spacing", r("Spacing")),
        ("exaggeration", tuple(num.clone(), 3)),
        ("time_steps", u64_.clone()),
        ("t", u64_.clone()),
        ("camera", r("Camera")),
        ("lens", region_or_null.clone()),
        ("context_level", r("LevelChoice")),
        ("lens_level", r("LevelChoice")),
        ("tf", r("TransferFunction")),
        ("mode", r("RenderMode")),
        ("shading", boolean.clone()),
        (
            "clip_planes",
            json!({"type": "array", "items": r("ClipPlane")}),
        ),
        ("crop", region_or_null.clone()),
        ("cut_face_opacity", num.clone()),
        ("slices", r("SlicePositions")),
        ("quality", r("QualityChoice")),
        ("histogram_follows_lens", boolean.clone()),
        ("playback", r("Playback")),
    ]);
    // A resample needs the target dims; crop and gradient ignore them.
    let job_request = |ops: &[&str], dims: Option<Value>| {
        let mut required = vec![
            ("op", json!({"type": "string", "enum": ops})),
            ("source", r("Name")),
            ("output", r("Name")),
        ];
        let mut optional = vec![
            ("level", uint.clone()),
            ("t", json!({"oneOf": [u64_.clone(), {"type": "null"}]})),
            (
                "region",
                json!({"oneOf": [{"type": "string", "pattern": REGION_PATTERN}, {"type": "null"}]}),
            ),
            ("overwrite", boolean.clone()),
        ];
        match dims {
            Some(d) => required.push(("dims", d)),
            None => optional.push((
                "dims",
                json!({"oneOf": [tuple(u64_.clone(), 3), {"type": "null"}]}),
            )),
        }
        object(&required, &optional, true)
    };
    let job_request = json!({"oneOf": [
        job_request(&["crop", "gradient"], None),
        job_request(&["resample"], Some(tuple(json!({"type": "integer", "minimum": 1, "maximum": u64::MAX}), 3))),
    ]});
    let job = record(&[
        ("id", u64_.clone()),
        ("url", string.clone()),
        (
            "op",
            json!({"type": "string", "enum": ["crop", "resample", "gradient", "movie"]}),
        ),
        ("source", string.clone()),
        ("output", string.clone()),
        (
            "state",
            json!({"type": "string", "enum": ["queued", "running", "done", "failed"]}),
        ),
        (
            "progress",
            json!({"type": "number", "minimum": 0, "maximum": 1}),
        ),
        (
            "phase",
            json!({"type": "string", "enum": ["queued", "starting", "computing", "finishing", "done", "failed"]}),
        ),
        ("error", json!({"type": ["string", "null"]})),
        ("seconds", json!({"type": ["number", "null"]})),
    ]);
    let mut job = job;
    job["properties"]["downloads"] = json!({
        "type": "object",
        "description": "a finished job's files by name, each with its URL",
        "additionalProperties": string,
    });
    // The body of `POST /api/movies` (`crate::movies::MovieRequest`); each key is a keyframe
    // file's `[[key]]` table, checked field by field by the server (docs/movie.md).
    let movie_key = object(
        &[(
            "time",
            json!({"type": "number", "minimum": 0, "maximum": 86400}),
        )],
        &[
            ("scene", string.clone()),
            ("camera", r("Camera")),
            (
                "lens",
                json!({"oneOf": [r("Region"), {"type": "string", "enum": ["none"]}]}),
            ),
            (
                "tf",
                json!({"oneOf": [string.clone(), r("TransferFunction")]}),
            ),
            (
                "clip_planes",
                json!({"type": "array", "items": r("ClipPlane")}),
            ),
            (
                "cut_face_opacity",
                json!({"type": "number", "minimum": 0, "maximum": 1}),
            ),
            ("slices", r("SlicePositions")),
            (
                "mode",
                json!({"type": "string", "enum": ["composite", "mip", "isosurface"]}),
            ),
            ("isovalue", num.clone()),
            ("shading", boolean.clone()),
            ("step", u64_.clone()),
        ],
        true,
    );
    let side = json!({"type": "integer", "minimum": 2, "maximum": 8192});
    let movie_request = object(
        &[
            ("scene", string.clone()),
            (
                "keys",
                json!({"type": "array", "minItems": 1, "items": movie_key}),
            ),
        ],
        &[
            (
                "duration",
                json!({"type": ["number", "null"], "exclusiveMinimum": 0, "maximum": 86400}),
            ),
            ("width", side.clone()),
            ("height", side),
            (
                "fps",
                json!({"type": "number", "exclusiveMinimum": 0, "maximum": 1000}),
            ),
            ("preview", boolean.clone()),
            ("overlays", boolean.clone()),
        ],
        true,
    );
    // `voltile_core::Stats`, stored per level; the statistics document adds percentiles.
    let stats_fields = [
        of_type(&u64_, &["count", "non_finite"]),
        of_type(&num_or_null, &["min", "max", "mean", "std"]),
    ]
    .concat();
    let stats = record(&stats_fields);
    let dataset_info = record(&[
        ("name", string.clone()),
        ("dims", r("Dims")),
        ("spacing", r("Spacing")),
        ("voxel_type", string.clone()),
        ("bytes_per_sample", uint.clone()),
        ("time_steps", u64_.clone()),
        ("time_step_seconds", num_or_null.clone()),
        (
            "levels",
            json!({"type": "array", "minItems": 1, "items": record(&[("dims", r("Dims")), ("spacing", r("Spacing")), ("stats", r("Stats"))])}),
        ),
        ("stats", r("Stats")),
        ("histogram", json!({"type": "object"})),
        ("value_range", tuple(num_or_null.clone(), 2)),
        ("chunk", tuple(u64_.clone(), 3)),
        ("compression", string.clone()),
        (
            "shard_chunks",
            json!({"type": ["integer", "null"], "minimum": 0}),
        ),
        ("size_on_disk_bytes", u64_.clone()),
        ("source", string.clone()),
        ("created", string.clone()),
        ("space", r("Space")),
    ]);
    let status_fields = [
        vec![
            ("name", json!({"const": "voltile"})),
            ("version", string.clone()),
            ("uptime_seconds", num.clone()),
            (
                "memory_budget",
                record(&of_type(&u64_, &["bytes", "free_bytes"])),
            ),
            (
                "chunk_cache",
                record(&of_type(&u64_, &["hits", "misses", "bytes", "entries"])),
            ),
            ("limits", json!({"type": "object"})),
        ],
        of_type(
            &u64_,
            &[
                "protocol",
                "scenes",
                "jobs_active",
                "free_render_slots",
                "free_compute_slots",
                "free_light_slots",
            ],
        ),
    ]
    .concat();
    let status = object(&status_fields, &[("demo", json!({}))], false);
    // The selection of `voltile_ops::*_json` documents.
    let selection = [
        ("dataset", string.clone()),
        ("level", uint.clone()),
        ("time", u64_.clone()),
        ("region", string.clone()),
    ];
    let mut fields = selection.to_vec();
    fields.extend([
        ("kind", json!({"type": "string", "enum": ["1d", "2d"]})),
        ("log", boolean.clone()),
    ]);
    let histogram = record(&fields);
    let mut fields = selection.to_vec();
    fields.extend(stats_fields);
    fields.push((
        "percentiles",
        json!({"type": "object", "additionalProperties": num_or_null.clone()}),
    ));
    let statistics = record(&fields);
    let id_rev = |extra: &[(&str, Value)]| {
        let mut req = vec![("id", string.clone()), ("rev", u64_.clone())];
        req.extend(extra.iter().cloned());
        record(&req)
    };
    let schemas: Vec<(&str, Value)> = vec![
        ("Any", json!({})),
        ("Error", record(&[("error", string.clone())])),
        (
            "Name",
            json!({"type": "string", "minLength": 1, "maxLength": 128, "pattern": r"^[A-Za-z0-9_](\.?[A-Za-z0-9_-])*\.?$"}),
        ),
        ("Dims", xyz(&u64_)),
        (
            "Space",
            record(&[
                ("origin", vec3.clone()),
                ("directions", tuple(vec3.clone(), 3)),
                ("frame", json!({"enum": ["unspecified", "ras", "lps"]})),
                ("units", tuple(json!({"type": ["string", "null"]}), 3)),
            ]),
        ),
        ("Spacing", xyz(&num)),
        ("Region", region),
        ("Projection", projection),
        ("Camera", camera),
        ("LevelChoice", level_choice),
        ("ControlPoint", control_point),
        ("Widget", widget),
        ("TransferFunction", tf),
        ("Preset", preset),
        ("ClipPlane", clip_plane),
        ("SlicePositions", slices),
        ("RenderMode", mode),
        ("QualityChoice", quality),
        ("Playback", playback),
        ("SceneEvent", scene_event),
        (
            "SceneEvents",
            json!({"oneOf": [r("SceneEvent"), {"type": "array", "items": r("SceneEvent")}]}),
        ),
        ("SceneState", scene_state),
        ("NewSceneEvent", new_scene_event),
        (
            "NewSceneBody",
            json!({"oneOf": [r("NewScene"), {"type": "null"}]}),
        ),
        (
            "NewScene",
            // A scene of a dataset, or a copy of another scene ("share a copy"), never both.
            json!({"oneOf": [
                object(
                    &[],
                    &[
                        ("dataset", json!({"oneOf": [r("Name"), {"type": "null"}]})),
                        // `null` is no copy, as an absent field.
                        ("copy_of", json!({"type": "null"})),
                        ("events", json!({"type": "array", "items": r("NewSceneEvent")})),
                    ],
                    true,
                ),
                object(
                    &[("copy_of", json!({"type": "string", "description": "the id of the scene whose current state the new scene starts from"}))],
                    &[("events", json!({"type": "array", "items": r("NewSceneEvent")}))],
                    true,
                ),
            ]}),
        ),
        (
            "SceneCreated",
            id_rev(&[("ws", string.clone()), ("state", r("SceneState"))]),
        ),
        (
            "Scene",
            id_rev(&[
                ("clients", u64_.clone()),
                (
                    "walls",
                    json!({"type": "array", "items": record(&[
                        ("client", u64_.clone()),
                        ("age_s", json!({"type": "number", "description": "seconds since the status came"})),
                        ("status", r("WallStatus")),
                    ])}),
                ),
                ("state", r("SceneState")),
            ]),
        ),
        (
            "WallStatus",
            record(&[
                ("wall", string.clone()),
                ("frame", u64_.clone()),
                ("rev", u64_.clone()),
                (
                    "refined",
                    json!({"type": "boolean", "description": "rendered at the revision's full quality (else interactive)"}),
                ),
                ("image_scale", json!({"type": "number"})),
                ("samples_per_voxel", json!({"type": "number"})),
                (
                    "frame_ms",
                    json!({"type": "number", "description": "from the master's broadcast to every rank having presented"}),
                ),
                (
                    "slowest_frame_ms",
                    json!({"type": "number", "description": "the slowest rank's read + transfer + render + encode"}),
                ),
                ("event_to_present_ms", json!({"type": ["number", "null"]})),
                (
                    "ranks",
                    json!({"type": "array", "items": object(&[
                        ("rank", u64_.clone()),
                        ("read_ms", json!({"type": "number"})),
                        ("transfer_ms", json!({"type": "number"})),
                        ("render_ms", json!({"type": "number"})),
                        ("sync_ms", json!({"type": "number"})),
                        ("present_ms", json!({"type": "number"})),
                    ], &[("encode_ms", json!({"type": "number"}))], false)}),
                ),
            ]),
        ),
        (
            "SceneList",
            json!({"type": "array", "items": id_rev(&[("dataset", string.clone()), ("clients", u64_.clone())])}),
        ),
        ("Rev", record(&[("rev", u64_.clone())])),
        (
            "CachedSteps",
            record(&[
                ("rev", u64_.clone()),
                ("time_steps", u64_.clone()),
                ("cached", json!({"type": "array", "items": u64_.clone()})),
            ]),
        ),
        (
            "Wall",
            record(&[
                ("name", string.clone()),
                ("frame_width", u64_.clone()),
                ("frame_height", u64_.clone()),
                (
                    "stereo",
                    record(&[
                        ("eye_separation", num.clone()),
                        ("focal_distance", num.clone()),
                    ]),
                ),
                (
                    "tiles",
                    json!({"type": "array", "items": record(&[
                        ("id", string.clone()),
                        ("x", u64_.clone()),
                        ("y", u64_.clone()),
                        ("width", u64_.clone()),
                        ("height", u64_.clone()),
                        ("mode", json!({"type": "string", "enum": ["mono", "left", "right", "side-by-side", "top-bottom", "anaglyph"]})),
                        ("ranks", json!({"type": "array", "minItems": 1, "items": u64_.clone(), "description": "the MPI ranks of `voltile wall` that render the tile (the first presents it; several share it in strips of rows)"})),
                    ])}),
                ),
            ]),
        ),
        ("WallList", json!({"type": "array", "items": r("Wall")})),
        ("Removed", record(&[("removed", string.clone())])),
        ("Saved", record(&[("saved", string.clone())])),
        ("JobRequest", job_request),
        ("MovieRequest", movie_request),
        ("Job", job),
        ("JobList", json!({"type": "array", "items": r("Job")})),
        (
            "TfList",
            record(&[
                ("presets", json!({"type": "array", "items": preset_name})),
                ("saved", json!({"type": "array", "items": r("Name")})),
            ]),
        ),
        ("Stats", stats),
        ("DatasetInfo", dataset_info),
        (
            "DatasetList",
            json!({"type": "array", "items": r("DatasetInfo")}),
        ),
        ("Status", status),
        ("Histogram", histogram),
        ("Statistics", statistics),
        (
            "TimeStatistics",
            record(&[
                ("dataset", string.clone()),
                ("level", uint.clone()),
                ("time_steps", u64_.clone()),
                ("time_step_seconds", json!({"type": ["number", "null"]})),
                (
                    "steps",
                    json!({"type": "array", "items": record(&[
                        ("t", u64_.clone()),
                        ("count", u64_.clone()),
                        ("min", num.clone()),
                        ("max", num.clone()),
                        ("mean", num.clone()),
                        ("std", num.clone()),
                    ])}),
                ),
            ]),
        ),
        (
            "Isopoints",
            record(&[
                ("count", u64_.clone()),
                ("positions", json!({"type": "array", "items": vec3})),
                ("empty", json!({"type": ["string", "null"]})),
            ]),
        ),
        (
            "Probe",
            object(
                &[
                    ("dataset", string.clone()),
                    ("t", u64_.clone()),
                    ("hit", boolean.clone()),
                    ("rev", u64_.clone()),
                ],
                &[
                    ("voxel", tuple(u64_.clone(), 3)),
                    ("world", tuple(num.clone(), 3)),
                    ("value", num_or_null.clone()),
                    ("source", json!({"enum": ["voxel", "lens", "context"]})),
                    ("level", uint.clone()),
                ],
                false,
            ),
        ),
        (
            "SceneHistogram",
            json!({"type": "object", "required": ["kind", "rev", "selection", "total"], "properties": {"kind": {"const": "2d"}, "rev": u64_, "total": {"type": "number"}, "selection": {"type": "object"}}}),
        ),
    ];
    Value::Object(
        schemas
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The transfer-function name's description lists every preset (it had fallen behind
    /// when the CT presets came).
    #[test]
    fn the_tf_name_lists_every_preset() {
        for p in voltile_core::tf::Preset::ALL {
            let listed = TF_NAME
                .description
                .split(['(', ')', ','])
                .any(|w| w.trim() == p.name());
            assert!(
                listed,
                "{} is missing from {:?}",
                p.name(),
                TF_NAME.description
            );
        }
    }

    /// Every `{param}` of a path has its path parameter in the table, and no other.
    #[test]
    fn path_templates_and_path_parameters_agree() {
        for r in all_routes() {
            let in_path: Vec<&str> = r
                .path
                .split('/')
                .filter_map(|s| s.strip_prefix('{').and_then(|s| s.strip_suffix('}')))
                .collect();
            let declared: Vec<&str> = r
                .params
                .iter()
                .filter(|p| p.location == In::Path)
                .map(|p| p.name)
                .collect();
            assert_eq!(in_path, declared, "{} {}", r.method, r.path);
        }
    }

    /// Every `$ref` and link of the document names something that exists.
    #[test]
    fn references_and_links_resolve() {
        let doc = document(&["c".into()]);
        let schemas = doc["components"]["schemas"].as_object().unwrap().clone();
        let ops: Vec<String> = all_routes().map(|r| r.operation_id()).collect();
        fn walk(v: &Value, refs: &mut Vec<String>, links: &mut Vec<String>) {
            match v {
                Value::Object(m) => {
                    if let Some(Value::String(s)) = m.get("$ref") {
                        refs.push(s.clone());
                    }
                    if let Some(Value::String(s)) = m.get("operationId") {
                        links.push(s.clone());
                    }
                    m.values().for_each(|x| walk(x, refs, links));
                }
                Value::Array(a) => a.iter().for_each(|x| walk(x, refs, links)),
                _ => {}
            }
        }
        let (mut refs, mut linked) = (Vec::new(), Vec::new());
        walk(&doc, &mut refs, &mut linked);
        assert!(!refs.is_empty());
        for r in refs {
            let name = r.strip_prefix("#/components/schemas/").unwrap();
            assert!(schemas.contains_key(name), "{r}");
        }
        for l in linked {
            assert!(ops.contains(&l), "link to unknown operation {l}");
        }
        let ids: std::collections::HashSet<&String> = ops.iter().collect();
        assert_eq!(ids.len(), ops.len(), "operation ids are unique");
    }
}
