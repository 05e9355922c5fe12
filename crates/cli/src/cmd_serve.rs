//! `voltile serve`: runs the HTTP + WebSocket service of `voltile-server` over a store and prints
//! the URL to open. Thin glue: parse the arguments into a `ServerConfig`, start a tokio runtime,
//! serve until interrupted.

use anyhow::{Context, Result, bail};
use std::net::SocketAddr;
use std::path::PathBuf;
use voltile_server::{Demo, Limits, Server, ServerConfig};

/// Serve the store over HTTP and WebSocket (API, scenes, streamed frames, the web viewer).
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on. Anything but loopback requires an access token (one is generated
    /// and printed when --token is not given).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// The dataset store (default: $VOLTILE_STORE, else the per-user data directory): a
    /// directory, or a store that is not one — a prefix in S3-compatible object storage,
    /// `s3://bucket/prefix` (the AWS_* variables), or another Voltile server's datasets,
    /// `http://host:port` (read only; that server's token from $VOLTILE_STORE_TOKEN) — with
    /// --state-dir for this server's own files.
    #[arg(long, env = "VOLTILE_STORE")]
    pub store: Option<PathBuf>,
    /// Where the server keeps its own files — saved scenes, transfer functions, movie jobs'
    /// files — when the store is not a directory (default: a folder named after the store's
    /// URL under the per-user data directory's voltile/state). With a store directory they
    /// live in it, and this is refused.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
    /// Generate the demo datasets (blobs, wave, seismic) if missing, even in a non-empty store.
    /// An empty store gets them anyway unless --no-demo.
    #[arg(long, conflicts_with = "no_demo")]
    pub demo: bool,
    /// Never generate demo datasets.
    #[arg(long)]
    pub no_demo: bool,
    /// Edge of the largest demo dataset, in voxels.
    #[arg(long, default_value_t = 512)]
    pub demo_size: u64,
    /// Access token required on every request and WebSocket.
    #[arg(long, env = "VOLTILE_TOKEN")]
    pub token: Option<String>,
    /// Serve the web viewer from this folder instead of the copy built into the binary (for
    /// live editing of `web/`).
    #[arg(long, value_name = "DIR")]
    pub web_dir: Option<PathBuf>,
    /// Most voxels one region read or analysis may load.
    #[arg(long, default_value_t = Limits::default().max_region_voxels)]
    pub max_region_voxels: u64,
    /// Most pixels of one rendered view.
    #[arg(long, default_value_t = Limits::default().max_image_pixels)]
    pub max_image_pixels: u64,
    /// Renders running at once (over all views).
    #[arg(long, default_value_t = Limits::default().max_concurrent_renders)]
    pub max_concurrent_renders: usize,
    /// Other CPU-heavy requests running at once.
    #[arg(long, default_value_t = Limits::default().max_concurrent_compute)]
    pub max_concurrent_compute: usize,
    /// Largest request body, in bytes.
    #[arg(long, default_value_t = Limits::default().max_upload_bytes)]
    pub max_upload_bytes: usize,
    /// How long a heavy request may wait for a slot before it is answered 429, in ms.
    #[arg(long, default_value_t = Limits::default().queue_timeout_ms)]
    pub queue_timeout_ms: u64,
    /// Idle time after the last change before the refined frame, in ms.
    #[arg(long, default_value_t = Limits::default().refine_after_ms)]
    pub refine_after_ms: u64,
    /// Latency budget of a roam step (key press → settled frame), in ms: after a key press the
    /// first frame gets the best quality predicted to fit it; when that is full quality, it is
    /// also the final frame of the step (one render per press).
    #[arg(long, default_value_t = Limits::default().roam_budget_ms)]
    pub roam_budget_ms: u64,
    /// On a slow store: the longest a frame waits for a lens not in memory, in ms; past it the
    /// context is shown alone (the frame says it is incomplete) and the lens follows once read.
    /// Unset: frames wait for their lens.
    #[arg(long)]
    pub lens_wait_ms: Option<u64>,
    /// Voxels of a view's context volume when its level is automatic.
    #[arg(long, default_value_t = Limits::default().context_voxels)]
    pub context_voxels: u64,
    /// Voxels of a view's lens when its level is automatic.
    #[arg(long, default_value_t = Limits::default().lens_voxels)]
    pub lens_voxels: u64,
    /// The server's memory for data in all, e.g. 8G: one pool lent between decoded chunks,
    /// render volumes and requests (instead of the three fixed budgets below). Either cache
    /// grows into what the others leave and keeps at least an eighth; a request makes the
    /// caches give memory back before it is granted, and may hold up to three quarters. The
    /// process needs a little more for itself. Sizes take a K, M, G or T suffix (powers of
    /// 1024).
    #[arg(long, value_parser = parse_size, conflicts_with_all = ["memory_budget", "chunk_cache", "volume_cache"])]
    pub memory: Option<u64>,
    /// Bytes all heavy requests together may hold at once (each reserves before it reads;
    /// analyses of larger selections stream within their share).
    #[arg(long, value_parser = parse_size, default_value_t = Limits::default().memory_budget_bytes)]
    pub memory_budget: u64,
    /// Bytes of decoded chunks the store keeps cached.
    #[arg(long, value_parser = parse_size, default_value_t = Limits::default().chunk_cache_bytes)]
    pub chunk_cache: u64,
    /// Bytes of render volumes (context levels, lenses) kept cached for frames.
    #[arg(long, value_parser = parse_size, default_value_t = Limits::default().volume_cache_bytes as u64)]
    pub volume_cache: u64,
    /// Another origin (`scheme://host[:port]`) whose pages may change things and open
    /// WebSockets; the server's own pages always may. Repeatable.
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    pub allow_origins: Vec<String>,
    /// Another `Host` header value to answer (a name this server is reached by, e.g. behind a
    /// proxy); without a port it also matches with the bound port. On a loopback bind, other
    /// names are refused (against DNS rebinding). Repeatable.
    #[arg(long = "allow-host", value_name = "HOST")]
    pub allow_hosts: Vec<String>,
    /// Time a client gets to send a request's headers, and that a kept-alive connection may
    /// stay idle, in ms.
    #[arg(long, default_value_t = Limits::default().header_read_timeout_ms)]
    pub header_read_timeout_ms: u64,
    /// A client that sends nothing of a request body, or reads nothing of a response, for this
    /// long is disconnected, in ms.
    #[arg(long, default_value_t = Limits::default().idle_timeout_ms)]
    pub idle_timeout_ms: u64,
    /// Most connections open at once, WebSockets included (lowered to stay below the
    /// open-file limit).
    #[arg(long, default_value_t = Limits::default().max_connections)]
    pub max_connections: usize,
    /// A wall file (as `voltile wall` reads, docs/wall.md) whose tiles browsers may show:
    /// `http://HOST:PORT/wall.html?wall=NAME&tile=ID&scene=ID`, NAME the file's name without
    /// `.toml`. Repeatable.
    #[arg(long = "wall", value_name = "FILE")]
    pub walls: Vec<PathBuf>,
}

/// The default state folder of a server over the store at `url`: the URL with every character
/// but letters, digits, `-` and `.` made `_` (`s3___scans_ct`), so that servers over different
/// stores never share scenes or movie files.
fn state_folder(url: &str) -> String {
    url.trim_end_matches('/')
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The least `--memory` accepted: below it the chunk cache and render volumes could not hold a
/// frame's coarse level.
const MIN_MEMORY: u64 = 64 << 20;

/// A size in bytes: a number with an optional K, M, G or T (powers of 1024; `KiB`, `MB` and
/// the like are read the same), e.g. `2G`, `512MiB`, `1073741824`.
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let digits = t.find(|c: char| !c.is_ascii_digit()).unwrap_or(t.len());
    let (num, unit) = t.split_at(digits);
    let n: u64 = num
        .parse()
        .map_err(|_| format!("{s:?} is not a size (a number with K, M, G or T, e.g. 2G)"))?;
    let shift = match unit.trim().to_ascii_uppercase().as_str() {
        "" | "B" => 0,
        "K" | "KB" | "KIB" => 10,
        "M" | "MB" | "MIB" => 20,
        "G" | "GB" | "GIB" => 30,
        "T" | "TB" | "TIB" => 40,
        _ => return Err(format!("{s:?}: the unit is K, M, G or T (e.g. 2G)")),
    };
    n.checked_mul(1 << shift)
        .ok_or_else(|| format!("{s:?} is too large"))
}

impl ServeArgs {
    /// The server configuration these arguments describe.
    pub fn config(&self) -> Result<ServerConfig> {
        let url = self
            .store
            .as_deref()
            .filter(|p| crate::commands::is_store_url(p))
            .map(|p| p.to_string_lossy().into_owned());
        let root = match (&self.store, &url) {
            (_, Some(url)) => match &self.state_dir {
                Some(d) => d.clone(),
                None => dirs::data_dir()
                    .map(|d| d.join("voltile").join("state").join(state_folder(url)))
                    .context(
                        "--store is a URL and no --state-dir given, and no per-user data directory",
                    )?,
            },
            (Some(_), None) if self.state_dir.is_some() => bail!(
                "--state-dir is for a store that is not a directory; a store directory keeps \
                 the server's files itself"
            ),
            (Some(p), None) => p.clone(),
            (None, None) => dirs::data_dir()
                .map(|d| d.join("voltile").join("store"))
                .context("no --store given, VOLTILE_STORE unset, and no per-user data directory")?,
        };
        let mut cfg = ServerConfig::new(self.bind, root);
        // (Not VOLTILE_TOKEN: that is this server's own token, `--token`.)
        cfg.store_token = url
            .as_ref()
            .and_then(|_| std::env::var("VOLTILE_STORE_TOKEN").ok())
            .filter(|t| !t.is_empty());
        cfg.store_url = url;
        cfg.limits = Limits {
            max_region_voxels: self.max_region_voxels,
            max_image_pixels: self.max_image_pixels,
            max_concurrent_renders: self.max_concurrent_renders,
            max_concurrent_compute: self.max_concurrent_compute,
            max_upload_bytes: self.max_upload_bytes,
            queue_timeout_ms: self.queue_timeout_ms,
            refine_after_ms: self.refine_after_ms,
            roam_budget_ms: self.roam_budget_ms,
            lens_wait_ms: self.lens_wait_ms,
            context_voxels: self.context_voxels,
            lens_voxels: self.lens_voxels,
            memory_budget_bytes: self.memory_budget,
            chunk_cache_bytes: self.chunk_cache,
            volume_cache_bytes: usize::try_from(self.volume_cache).unwrap_or(usize::MAX),
            header_read_timeout_ms: self.header_read_timeout_ms,
            idle_timeout_ms: self.idle_timeout_ms,
            max_connections: self.max_connections,
            ..Limits::default()
        };
        if let Some(total) = self.memory {
            if total < MIN_MEMORY {
                bail!(
                    "--memory {total}: the server needs at least {} MiB for data",
                    MIN_MEMORY >> 20
                );
            }
            cfg.limits = cfg.limits.with_memory(total);
        }
        cfg.token = self.token.clone().filter(|t| !t.is_empty());
        cfg.demo = match (self.demo, self.no_demo) {
            (true, _) => Demo::On,
            (_, true) => Demo::Off,
            _ => Demo::IfEmpty,
        };
        cfg.demo_size = self.demo_size;
        if let Some(w) = &self.web_dir
            && !w.is_dir()
        {
            bail!("--web-dir {}: not a folder", w.display());
        }
        cfg.web_root = self.web_dir.clone();
        cfg.allow_origins = self.allow_origins.clone();
        cfg.allow_hosts = self.allow_hosts.clone();
        for path in &self.walls {
            let wall = voltile_cluster::read_wall(path)?;
            let name = voltile_cluster::wall_name(path)
                .with_context(|| format!("--wall {}: no file name", path.display()))?;
            if let Some(other) = cfg.walls.get(&name) {
                bail!(
                    "--wall {}: another wall is named {name:?} ({}); walls are named by their \
                     file names",
                    path.display(),
                    other.source.display()
                );
            }
            cfg.walls.insert(name, wall);
        }
        Ok(cfg)
    }
}

/// Runs the server until the process is interrupted.
pub fn run(args: &ServeArgs) -> Result<()> {
    let cfg = args.config()?;
    let serving = match &cfg.store_url {
        Some(url) => format!(
            "{url} (its scenes and transfer functions in {})",
            cfg.store_root.display()
        ),
        None => cfg.store_root.display().to_string(),
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let server = Server::bind(cfg).await.context("starting the server")?;
        println!("Voltile is serving the store {serving}");
        println!("Open {}", server.url());
        if args.token.is_none()
            && let Some(t) = server.token()
        {
            println!("Access token (required off loopback): {t}");
        }
        let interrupted = async {
            let _ = tokio::signal::ctrl_c().await;
            println!("stopping (finishing requests in progress)");
        };
        server.run_until(interrupted).await.context("serving")?;
        println!("stopped");
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::parse_size;

    #[test]
    fn each_remote_store_has_its_own_state_folder() {
        use super::state_folder;
        assert_eq!(state_folder("s3://scans/ct/"), "s3___scans_ct");
        assert_eq!(state_folder("http://host:8080"), "http___host_8080");
        assert_ne!(state_folder("s3://a/b"), state_folder("s3://a/c"));
    }

    #[test]
    fn sizes_take_binary_suffixes_and_refuse_the_rest() {
        assert_eq!(parse_size("1073741824"), Ok(1 << 30));
        assert_eq!(parse_size("2G"), Ok(2 << 30));
        assert_eq!(parse_size("512MiB"), Ok(512 << 20));
        assert_eq!(parse_size("64 k"), Ok(64 << 10));
        assert_eq!(parse_size("1T"), Ok(1 << 40));
        for bad in ["", "G", "2X", "-1G", "1.5G", "99999999999T"] {
            assert!(parse_size(bad).is_err(), "{bad:?}");
        }
    }
}
