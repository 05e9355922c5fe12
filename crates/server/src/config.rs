//! Server configuration: where to listen, which store to serve, the limits every request is held
//! to, the access token and demo data.

use std::net::SocketAddr;
use std::path::PathBuf;

/// Limits on what one request may ask for. Every limit is answered with a clear 4xx
/// (413 too large, 422 unprocessable, 429 busy) naming the limit.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Most voxels one region read, histogram, statistics or isosurface may load.
    pub max_region_voxels: u64,
    /// Most pixels of one rendered view or picture.
    pub max_image_pixels: u64,
    /// Renders running at once over all scenes and clients.
    pub max_concurrent_renders: usize,
    /// Other CPU-heavy requests (region reads, histograms, isosurfaces, jobs) running at once.
    pub max_concurrent_compute: usize,
    /// Quick requests — the catalog, and regions of at most `light_region_bytes` — running at
    /// once. They have a pool of their own, so that they never queue behind the heavy
    /// analyses of the compute pool.
    pub max_concurrent_light: usize,
    /// Largest region read (uncompressed bytes) that counts as quick.
    pub light_region_bytes: u64,
    /// How long a heavy request may wait for a free slot before it is answered 429.
    pub queue_timeout_ms: u64,
    /// Largest request body (transfer functions, events, job descriptions).
    pub max_upload_bytes: usize,
    /// Most scenes held at once.
    pub max_scenes: usize,
    /// Most clients attached to one scene.
    pub max_clients_per_scene: usize,
    /// Jobs (derived datasets, movies) queued or running at once.
    pub max_jobs: usize,
    /// Frames of one movie job (9000: five minutes at 30 fps).
    pub max_movie_frames: u64,
    /// Finished movie jobs whose files are kept (older ones are removed).
    pub kept_movies: usize,
    /// Voxels the context volume of a scene view may hold when its level is `auto`.
    pub context_voxels: u64,
    /// Voxels the lens of a scene view may hold when its level is `auto`.
    pub lens_voxels: u64,
    /// A client that does not take a message within this time is disconnected.
    pub send_timeout_ms: u64,
    /// Idle time after the last change of a drag (a continuous event) before the final
    /// refinement is rendered. After a discrete event (a key press) it is rendered at once.
    pub refine_after_ms: u64,
    /// Latency budget of a roam step (key press → frame sent): after a discrete event, the
    /// first frame is rendered at full quality — and is then the final, lossless frame — when
    /// the adaptive controller predicts the time loading the volumes took plus the render and
    /// the PNG encode to fit; otherwise at the best quality predicted to fit (at least the
    /// interactive quality), and the full-quality frame follows. The default leaves about
    /// 10 ms of the 150 ms key → refined frame goal to the browser's decode and draw.
    pub roam_budget_ms: u64,
    /// The longest a frame waits for a lens that is not in memory (a store on a slow link):
    /// past it the frame shows the context alone, marked incomplete, and the complete frame
    /// follows once the lens has been read. `None` (the default): frames wait for their lens.
    pub lens_wait_ms: Option<u64>,
    /// Bytes every heavy request together may hold at once (region reads, histograms,
    /// statistics, isosurfaces): each reserves what it will hold before it reads; analyses of
    /// larger selections stream within their share (see `budget.rs`).
    pub memory_budget_bytes: u64,
    /// Bytes of render volumes (context levels and lenses) the frame service keeps cached.
    pub volume_cache_bytes: usize,
    /// Bytes of decoded chunks the store keeps cached. With the two above, this bounds the
    /// server's memory: about chunk cache + volume cache + memory budget + a small base.
    pub chunk_cache_bytes: u64,
    /// One pool of this many bytes lent between the chunk cache, the render volumes and the
    /// requests (`--memory`, [`Limits::with_memory`]; `voltile_core::memory`). The three budgets
    /// above are then the caches' floors (what requests never take from them) and the most one
    /// request may hold; `None`: three fixed budgets.
    pub memory_pool_bytes: Option<u64>,
    /// Uncompressed region responses larger than this are streamed in chunk-aligned z-slabs
    /// (reading overlaps sending; memory stays at a few slabs).
    pub stream_above_bytes: u64,
    /// How long a client may take to send a request's headers; also how long a kept-alive
    /// connection may sit idle between requests. Then the connection is closed (see
    /// [`crate::listener`]).
    pub header_read_timeout_ms: u64,
    /// A client that sends nothing while the server waits for its request body, or reads
    /// nothing while the server writes to it, for this long is disconnected.
    pub idle_timeout_ms: u64,
    /// Most connections open at once (WebSockets included). The server lowers it to stay below
    /// its file-descriptor limit; at the limit, the connection idle the longest (no request in
    /// progress) is closed to make room for a new one.
    pub max_connections: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_region_voxels: 1 << 27,
            max_image_pixels: 4096 * 4096,
            max_concurrent_renders: 2,
            max_concurrent_compute: 2,
            max_concurrent_light: 4,
            light_region_bytes: 1 << 20,
            queue_timeout_ms: 10_000,
            max_upload_bytes: 4 << 20,
            max_scenes: 256,
            max_clients_per_scene: 64,
            max_jobs: 16,
            max_movie_frames: 9000,
            kept_movies: 8,
            // The frame service's own budgets (`FrameLimits`, where they are explained).
            context_voxels: voltile_view::FrameLimits::default().context_voxels,
            lens_voxels: voltile_view::FrameLimits::default().lens_voxels,
            send_timeout_ms: 10_000,
            refine_after_ms: 150,
            roam_budget_ms: 140,
            lens_wait_ms: None,
            stream_above_bytes: 2 << 20,
            memory_budget_bytes: 1 << 30,
            volume_cache_bytes: 512 << 20,
            chunk_cache_bytes: 1 << 30,
            memory_pool_bytes: None,
            header_read_timeout_ms: 10_000,
            idle_timeout_ms: 30_000,
            max_connections: 4096,
        }
    }
}

impl Limits {
    /// These limits with the server's memory for data set to `total` bytes in all, one pool
    /// lent between decoded chunks (the chunk cache), render volumes (context levels and lenses
    /// kept for frames) and requests (frames, slices, analyses, which reserve before they
    /// allocate): either cache may grow into what the others leave, a request makes the caches
    /// give memory back before it is granted, and each cache keeps an eighth (its floor), so one
    /// request may hold up to three quarters. Without it the budgets are fixed: by default
    /// 1 GiB, 512 MiB and 1 GiB.
    pub fn with_memory(self, total: u64) -> Limits {
        let floor = total / 8;
        Limits {
            chunk_cache_bytes: floor,
            volume_cache_bytes: usize::try_from(floor).unwrap_or(usize::MAX),
            memory_budget_bytes: total - 2 * floor,
            memory_pool_bytes: Some(total),
            ..self
        }
    }
}

/// Demo datasets generated on first start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Demo {
    /// Never.
    Off,
    /// When the store holds no dataset.
    IfEmpty,
    /// Always (missing demo datasets are generated; existing ones kept).
    On,
}

/// Everything [`crate::serve`] needs.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub bind: SocketAddr,
    /// The store directory; with [`ServerConfig::store_url`], the directory of the server's
    /// own files only (saved scenes, transfer functions, movie jobs' files).
    pub store_root: PathBuf,
    /// Datasets read from a store that is not a directory (`Store::open_url`): a prefix in
    /// S3-compatible object storage (`s3://bucket/prefix`, the AWS variables) or another
    /// Voltile server's `/zarr/` export (`http://host:port`, read only, with
    /// [`ServerConfig::store_token`]). No demo data is generated into it, and this server's
    /// `/zarr/` does not re-export it.
    pub store_url: Option<String>,
    /// The access token of a `store_url` served over HTTP.
    pub store_token: Option<String>,
    pub limits: Limits,
    /// Access token required on every request (header `Authorization: Bearer <token>` or query
    /// `?token=`). When binding to a non-loopback address without one, a token is generated.
    pub token: Option<String>,
    pub demo: Demo,
    /// Edge of the largest demo dataset (the blobs cube); the others are smaller.
    pub demo_size: u64,
    /// Where the web viewer served at `/` comes from: `None`, the copy built into the binary;
    /// a folder, that folder (`--web-dir`, for live editing).
    pub web_root: Option<PathBuf>,
    /// Origins (`scheme://host[:port]`) whose pages may send state-changing requests and open
    /// WebSockets, besides the server's own origin (see [`crate::http::guard`]).
    pub allow_origins: Vec<String>,
    /// `Host` header values accepted besides the loopback names of the bound port (checked on
    /// a loopback bind, or whenever this list is not empty; see [`crate::http::guard`]).
    pub allow_hosts: Vec<String>,
    /// Walls whose tiles browsers may show (`wall.html?wall=NAME&tile=ID&scene=ID`), by name.
    pub walls: std::collections::BTreeMap<String, voltile_cluster::Wall>,
}

impl ServerConfig {
    /// Loopback on `bind`, default limits, no token, demo data if the store is empty, the
    /// built-in viewer.
    pub fn new(bind: SocketAddr, store_root: impl Into<PathBuf>) -> ServerConfig {
        ServerConfig {
            bind,
            store_root: store_root.into(),
            store_url: None,
            store_token: None,
            limits: Limits::default(),
            token: None,
            demo: Demo::IfEmpty,
            demo_size: 512,
            web_root: None,
            allow_origins: Vec::new(),
            allow_hosts: Vec::new(),
            walls: Default::default(),
        }
    }
}
