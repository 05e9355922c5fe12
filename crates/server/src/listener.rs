//! The accept loop: the server's own connection handling (hyper's HTTP/1.1 server, with
//! upgrades for the WebSockets) in place of `axum::serve`, so that slow or idle clients cannot
//! exhaust it.
//!
//! - **Header-read timeout:** a client gets `header_read_timeout_ms` to send a request's
//!   headers; hyper starts that clock whenever it waits for a request head, so it also closes a
//!   kept-alive connection left idle between requests.
//! - **Stall timeout:** a request body that delivers nothing for `idle_timeout_ms`, or a client
//!   that reads nothing of a response (or of a WebSocket's frames) for as long, ends the
//!   request or the connection.
//! - **Connection limit:** at most `max_connections` sockets (WebSockets included), lowered to
//!   stay below the file-descriptor limit, whose soft value is raised to the hard one at
//!   start-up ([`raise_fd_limit`]). At the limit, the connection that has been idle the longest
//!   (no request in progress, not a WebSocket) is closed to admit the new one; so a flood of
//!   connections that never finish their headers cannot lock out a real client. When every
//!   connection is busy, the new one is closed.
//! - **Accept errors** (out of descriptors, buffers) are logged at most once a second and
//!   retried after 100 ms instead of spinning.
//! - **Graceful shutdown:** on the shutdown signal the loop stops accepting, in-flight requests
//!   finish (for up to [`DRAIN`]), idle connections close.

use crate::config::Limits;
use axum::Router;
use axum::body::{Body, Bytes, HttpBody};
use axum::http::{Request, StatusCode};
use hyper::body::{Frame, Incoming, SizeHint};
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::HashMap;
use std::convert::Infallible;
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore, watch};
use tower::ServiceExt;

/// Descriptors kept free of connections for the store's files, the runtime and logging.
const RESERVED_FDS: u64 = 64;

/// How long a graceful shutdown waits for in-flight requests.
pub const DRAIN: Duration = Duration::from_secs(10);

/// Back-off after an accept error such as EMFILE.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// The connection settings in force (from [`Limits`] and the descriptor limit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnLimits {
    pub header_read_timeout: Duration,
    pub idle_timeout: Duration,
    /// After lowering below the file-descriptor limit.
    pub max_connections: usize,
}

impl ConnLimits {
    /// The settings of `limits` under a soft descriptor limit of `fd_limit` (`None`: unlimited).
    pub fn new(limits: &Limits, fd_limit: Option<u64>) -> ConnLimits {
        let mut max = limits.max_connections.max(1);
        if let Some(n) = fd_limit {
            let room = n.saturating_sub(RESERVED_FDS).max(n / 2).max(1);
            max = max.min(usize::try_from(room).unwrap_or(usize::MAX));
        }
        ConnLimits {
            header_read_timeout: Duration::from_millis(limits.header_read_timeout_ms.max(1)),
            idle_timeout: Duration::from_millis(limits.idle_timeout_ms.max(1)),
            max_connections: max,
        }
    }
}

/// Raises the soft limit on open files to the hard limit; returns the soft limit then in force
/// (`None`: unlimited, or unknown on this platform).
pub fn raise_fd_limit() -> Option<u64> {
    #[cfg(unix)]
    {
        use rustix::process::{Resource, Rlimit, getrlimit, setrlimit};
        let l = getrlimit(Resource::Nofile);
        let soft = l.current?;
        // An unlimited hard limit: ask for a generous, finite soft one (Linux caps at nr_open).
        let want = l.maximum.unwrap_or(1 << 20);
        if want > soft {
            let new = Rlimit {
                current: Some(want),
                maximum: l.maximum,
            };
            match setrlimit(Resource::Nofile, new) {
                Ok(()) => return Some(want),
                Err(e) => tracing::debug!("cannot raise the open-file limit to {want}: {e}"),
            }
        }
        Some(soft)
    }
    #[cfg(not(unix))]
    None
}

/// Serves `app` on `listener` until `shutdown` completes, then drains (see the module note).
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: ConnLimits,
    shutdown: impl Future<Output = ()> + Send,
) {
    let shared = Arc::new(Shared {
        app,
        limits,
        slots: Arc::new(Semaphore::new(limits.max_connections)),
        conns: Mutex::new(HashMap::new()),
        next_id: AtomicU64::new(0),
        epoch: Instant::now(),
    });
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut shutdown = std::pin::pin!(shutdown);
    let mut accept_log = Every::default();
    let mut full_log = Every::default();
    loop {
        let accepted = tokio::select! {
            r = listener.accept() => r,
            () = &mut shutdown => break,
        };
        let (tcp, peer) = match accepted {
            Ok(a) => a,
            Err(e) if is_connection_error(&e) => continue,
            Err(e) => {
                if let Some(skipped) = accept_log.due() {
                    tracing::error!(
                        "accept error: {e} ({skipped} more since the last report); retrying \
                         in {} ms",
                        ACCEPT_BACKOFF.as_millis()
                    );
                }
                tokio::time::sleep(ACCEPT_BACKOFF).await;
                continue;
            }
        };
        let Some(permit) = shared.admit().await else {
            if let Some(skipped) = full_log.due() {
                tracing::warn!(
                    %peer,
                    "all {} connections are busy: closed a new connection ({skipped} more \
                     since the last report; see --max-connections)",
                    limits.max_connections
                );
            }
            continue;
        };
        let _ = tcp.set_nodelay(true);
        tokio::spawn(connection(shared.clone(), tcp, permit, stop_rx.clone()));
    }
    drop(listener);
    let _ = stop_tx.send(true);
    let deadline = Instant::now() + DRAIN;
    while shared.open() > 0 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn is_connection_error(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
    )
}

/// Rate limit of a repeated log line: at most one a second, counting the ones skipped.
#[derive(Default)]
struct Every {
    last: Option<Instant>,
    skipped: u64,
}

impl Every {
    fn due(&mut self) -> Option<u64> {
        let now = Instant::now();
        if self
            .last
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            self.skipped += 1;
            return None;
        }
        self.last = Some(now);
        Some(std::mem::take(&mut self.skipped))
    }
}

struct Shared {
    app: Router,
    limits: ConnLimits,
    /// One permit per open socket; the permit lives in the socket's [`Conn`], so it is
    /// returned when the socket closes, also after a WebSocket upgrade.
    slots: Arc<Semaphore>,
    /// The connections hyper serves (not upgraded ones, whose task has ended).
    conns: Mutex<HashMap<u64, Arc<Slot>>>,
    next_id: AtomicU64,
    epoch: Instant,
}

/// What the accept loop knows of one connection.
struct Slot {
    /// Requests in progress: from the head read until the response body is dropped.
    busy: AtomicUsize,
    /// Answered 101: a WebSocket now, never evicted.
    upgraded: AtomicBool,
    /// Milliseconds after [`Shared::epoch`] when it last became idle (or was accepted).
    idle_since_ms: AtomicU64,
    /// Wakes the connection's task to close it.
    evict: Notify,
}

impl Shared {
    fn now_ms(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX)
    }

    fn conns(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Arc<Slot>>> {
        self.conns.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn open(&self) -> usize {
        self.conns().len()
    }

    /// A permit for a new connection: a free one, else the one of the connection idle the
    /// longest, which is closed for it; `None` when every connection is busy.
    async fn admit(&self) -> Option<OwnedSemaphorePermit> {
        if let Ok(p) = self.slots.clone().try_acquire_owned() {
            return Some(p);
        }
        let victim = {
            let mut conns = self.conns();
            let id = conns
                .iter()
                .filter(|(_, s)| {
                    s.busy.load(Ordering::Acquire) == 0 && !s.upgraded.load(Ordering::Acquire)
                })
                .min_by_key(|(_, s)| s.idle_since_ms.load(Ordering::Relaxed))
                .map(|(id, _)| *id);
            id.and_then(|id| conns.remove(&id))
        };
        let victim = victim?;
        tracing::debug!("connection limit reached: closing the connection idle the longest");
        victim.evict.notify_one();
        tokio::time::timeout(Duration::from_secs(1), self.slots.clone().acquire_owned())
            .await
            .ok()?
            .ok()
    }
}

/// Serves one connection until it closes, is evicted, or the server shuts down.
async fn connection(
    shared: Arc<Shared>,
    tcp: TcpStream,
    permit: OwnedSemaphorePermit,
    mut stop: watch::Receiver<bool>,
) {
    let id = shared.next_id.fetch_add(1, Ordering::Relaxed);
    let slot = Arc::new(Slot {
        busy: AtomicUsize::new(0),
        upgraded: AtomicBool::new(false),
        idle_since_ms: AtomicU64::new(shared.now_ms()),
        evict: Notify::new(),
    });
    shared.conns().insert(id, slot.clone());
    let idle = shared.limits.idle_timeout;
    let io = TokioIo::new(Conn {
        tcp,
        write_stall: Stall::new(idle),
        _permit: permit,
    });
    let service = {
        let shared = shared.clone();
        let slot = slot.clone();
        hyper::service::service_fn(move |req: Request<Incoming>| {
            let busy = Busy::start(shared.clone(), slot.clone());
            let app = shared.app.clone();
            let slot = slot.clone();
            async move {
                let req = req.map(|b| {
                    Body::new(Guarded {
                        inner: b,
                        stall: Some(Stall::new(idle)),
                        _busy: None,
                    })
                });
                let resp = match app.oneshot(req).await {
                    Ok(r) => r,
                    Err(e) => match e {},
                };
                if resp.status() == StatusCode::SWITCHING_PROTOCOLS {
                    slot.upgraded.store(true, Ordering::Release);
                }
                Ok::<_, Infallible>(resp.map(|b| {
                    Body::new(Guarded {
                        inner: b,
                        stall: None,
                        _busy: Some(busy),
                    })
                }))
            }
        })
    };
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(shared.limits.header_read_timeout)
        .keep_alive(true);
    let conn = builder.serve_connection(io, service).with_upgrades();
    let mut conn = std::pin::pin!(conn);
    let mut draining = *stop.borrow();
    if draining {
        conn.as_mut().graceful_shutdown();
    }
    loop {
        tokio::select! {
            r = conn.as_mut() => {
                if let Err(e) = r {
                    tracing::debug!("connection closed: {e}");
                }
                break;
            }
            () = slot.evict.notified() => break,
            r = stop.changed(), if !draining => {
                draining = true;
                if r.is_ok() {
                    conn.as_mut().graceful_shutdown();
                }
            }
        }
    }
    shared.conns().remove(&id);
}

/// Counts a request as in progress while it lives (moved into the response body).
struct Busy {
    shared: Arc<Shared>,
    slot: Arc<Slot>,
}

impl Busy {
    fn start(shared: Arc<Shared>, slot: Arc<Slot>) -> Busy {
        slot.busy.fetch_add(1, Ordering::AcqRel);
        Busy { shared, slot }
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        self.slot
            .idle_since_ms
            .store(self.shared.now_ms(), Ordering::Relaxed);
        self.slot.busy.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A clock that runs while an operation stays pending and restarts on progress.
struct Stall {
    after: Duration,
    timer: Pin<Box<tokio::time::Sleep>>,
    armed: bool,
}

impl Stall {
    fn new(after: Duration) -> Stall {
        Stall {
            after,
            timer: Box::pin(tokio::time::sleep(after)),
            armed: false,
        }
    }

    /// On `Pending`: whether the operation has now been pending for `after` (registers `cx`
    /// for the deadline otherwise).
    fn expired(&mut self, cx: &mut Context<'_>) -> bool {
        if !self.armed {
            self.armed = true;
            self.timer
                .as_mut()
                .reset(tokio::time::Instant::now() + self.after);
        }
        self.timer.as_mut().poll(cx).is_ready()
    }

    fn progress(&mut self) {
        self.armed = false;
    }

    fn error(&self, what: &str) -> io::Error {
        io::Error::new(
            io::ErrorKind::TimedOut,
            format!("{what} for {} ms (idle_timeout_ms)", self.after.as_millis()),
        )
    }
}

/// A client socket: the permit of its connection slot, and a timeout on writes the client
/// does not take.
struct Conn {
    tcp: TcpStream,
    write_stall: Stall,
    _permit: OwnedSemaphorePermit,
}

impl Conn {
    fn guard_write<T>(
        &mut self,
        cx: &mut Context<'_>,
        r: Poll<io::Result<T>>,
    ) -> Poll<io::Result<T>> {
        match r {
            Poll::Pending if self.write_stall.expired(cx) => Poll::Ready(Err(self
                .write_stall
                .error("the client read nothing of the response"))),
            Poll::Pending => Poll::Pending,
            r => {
                self.write_stall.progress();
                r
            }
        }
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().tcp).poll_read(cx, buf)
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let me = self.get_mut();
        let r = Pin::new(&mut me.tcp).poll_write(cx, buf);
        me.guard_write(cx, r)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let me = self.get_mut();
        let r = Pin::new(&mut me.tcp).poll_write_vectored(cx, bufs);
        me.guard_write(cx, r)
    }

    fn is_write_vectored(&self) -> bool {
        self.tcp.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let me = self.get_mut();
        let r = Pin::new(&mut me.tcp).poll_flush(cx);
        me.guard_write(cx, r)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().tcp).poll_shutdown(cx)
    }
}

/// A body passed through with its guards: a request body fails when the client sends nothing
/// of it for the stall timeout (`stall`); a response body keeps its request counted as in
/// progress until it is sent (`busy`).
struct Guarded<B> {
    inner: B,
    stall: Option<Stall>,
    _busy: Option<Busy>,
}

impl<B> HttpBody for Guarded<B>
where
    B: HttpBody<Data = Bytes> + Unpin,
    B::Error: Into<axum::BoxError>,
{
    type Data = Bytes;
    type Error = axum::BoxError;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let me = self.get_mut();
        match Pin::new(&mut me.inner).poll_frame(cx) {
            Poll::Pending => {
                if let Some(stall) = me.stall.as_mut()
                    && stall.expired(cx)
                {
                    let e = stall.error("the client sent nothing of the request body");
                    return Poll::Ready(Some(Err(e.into())));
                }
                Poll::Pending
            }
            Poll::Ready(r) => {
                if let Some(stall) = &mut me.stall {
                    stall.progress();
                }
                Poll::Ready(r.map(|f| f.map_err(Into::into)))
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}
