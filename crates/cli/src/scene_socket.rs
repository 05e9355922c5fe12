//! The master's feed for `voltile wall --scene URL`: a blocking WebSocket client of a running
//! `voltile serve`'s scene (`GET /ws/scene/{id}`, the socket the browser viewer joins). It
//! attaches like a viewer without a view (so the server sends states, never frames), keeps the
//! newest revision the server broadcast, and hands it to the frame loop as a
//! [`voltile_cluster::SceneFeed`]. Transport only: `voltile-cluster` knows no HTTP.

use anyhow::{Context, Result, anyhow};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tungstenite::Message;
use voltile_cluster::{FeedPoll, SceneFeed};
use voltile_protocol::{PROTOCOL_VERSION, SceneState, ServerMessage};

/// Where a scene's WebSocket is: `host:port` and the request path (`/ws/scene/ID`, with the
/// access token when the URL has one).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneUrl {
    pub authority: String,
    pub path: String,
}

impl SceneUrl {
    /// Accepts the scene's WebSocket, `ws://host:port/ws/scene/ID`, or the viewer's page of
    /// the scene, `http://host:port/?scene=ID` (the address bar of a browser showing it); a
    /// `token=` in the query is passed on. TLS (`wss://`, `https://`) is not supported.
    pub fn parse(url: &str) -> Result<SceneUrl> {
        let bad = |why: &str| {
            anyhow!(
                "--scene {url:?}: {why} (expected ws://HOST:PORT/ws/scene/ID or http://HOST:PORT/?scene=ID)"
            )
        };
        let (scheme, rest) = url.split_once("://").ok_or_else(|| bad("no scheme"))?;
        match scheme {
            "ws" | "http" => {}
            "wss" | "https" => return Err(bad("TLS is not supported; use the plain address")),
            _ => return Err(bad("the scheme must be ws or http")),
        }
        let (authority, target) = match rest.find(['/', '?']) {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, "/"),
        };
        if authority.is_empty() || !authority.contains(':') {
            return Err(bad("give the server's host and port"));
        }
        let (path, query) = target.split_once('?').unwrap_or((target, ""));
        let param = |name: &str| {
            query
                .split('&')
                .filter_map(|kv| kv.split_once('='))
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.to_string())
        };
        let id = match path.strip_prefix("/ws/scene/") {
            Some(id) => id.to_string(),
            None if path == "/" || path == "/index.html" => {
                param("scene").ok_or_else(|| bad("the page address has no ?scene=ID"))?
            }
            None => return Err(bad("not a scene's address")),
        };
        if id.is_empty() || id.contains('/') {
            return Err(bad("no scene id"));
        }
        let mut path = format!("/ws/scene/{id}");
        if let Some(t) = param("token") {
            path += &format!("?token={t}");
        }
        Ok(SceneUrl {
            authority: authority.to_string(),
            path,
        })
    }

    /// The WebSocket address, without the token.
    pub fn display(&self) -> String {
        let path = self.path.split('?').next().unwrap_or(&self.path);
        format!("ws://{}{path}", self.authority)
    }
}

/// What the reader thread shares with the feed.
#[derive(Debug, Default)]
struct Slot {
    /// The newest revision received and not taken yet, and when it arrived.
    newest: Option<(u64, SceneState, Instant)>,
    /// The socket ended: `Ok` closed by the server, `Err` broken.
    end: Option<Result<(), String>>,
    /// The master's latest status not sent yet (JSON text); a newer one replaces it.
    status: Option<String>,
}

type Shared = Arc<(Mutex<Slot>, Condvar)>;

fn lock(s: &Mutex<Slot>) -> MutexGuard<'_, Slot> {
    s.lock().unwrap_or_else(|p| p.into_inner())
}

/// A scene's WebSocket, read on its own thread, which also sends the wall's latest status
/// (at most a second late: it sends between reads, which wake every second).
pub struct SceneSocket {
    shared: Shared,
    stop: Arc<AtomicBool>,
    url: String,
    /// The wall's name, for its status on the server.
    wall: String,
}

impl SceneSocket {
    /// Connects and waits for the server's welcome, each step within `timeout`; `wall`: the
    /// wall's name, as its status on the server gives it.
    pub fn connect(url: &SceneUrl, timeout: Duration, wall: String) -> Result<SceneSocket> {
        let shown = url.display();
        let fail = |what: String| anyhow!("cannot attach to the scene at {shown}: {what}");
        let addr = url
            .authority
            .to_socket_addrs()
            .map_err(|e| fail(format!("{}: {e}", url.authority)))?
            .next()
            .ok_or_else(|| fail(format!("{}: no address", url.authority)))?;
        let stream = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|e| fail(format!("connecting to {addr}: {e}")))?;
        stream
            .set_read_timeout(Some(timeout))
            .and_then(|()| stream.set_write_timeout(Some(timeout)))
            .and_then(|()| stream.set_nodelay(true))
            .map_err(|e| fail(e.to_string()))?;
        let request = format!("ws://{}{}", url.authority, url.path);
        let (mut ws, _) = tungstenite::client(request.as_str(), stream).map_err(|e| match e {
            tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r)) => {
                let body = r
                    .body()
                    .as_deref()
                    .map(String::from_utf8_lossy)
                    .unwrap_or_default();
                fail(format!(
                    "the server answered {}: {}",
                    r.status(),
                    body.trim()
                ))
            }
            tungstenite::HandshakeError::Failure(e) => fail(e.to_string()),
            tungstenite::HandshakeError::Interrupted(_) => {
                fail(format!("no answer within {:.1} s", timeout.as_secs_f64()))
            }
        })?;
        let welcome = ws.read().map_err(|e| fail(format!("no welcome: {e}")))?;
        let (rev, state) = match welcome {
            Message::Text(t) => match ServerMessage::from_json(t.as_str()) {
                Ok(ServerMessage::Welcome {
                    protocol,
                    rev,
                    state,
                    ..
                }) => {
                    if protocol != PROTOCOL_VERSION {
                        return Err(fail(format!(
                            "the server speaks protocol {protocol}, this wall {PROTOCOL_VERSION}"
                        )));
                    }
                    (rev, state)
                }
                Ok(other) => return Err(fail(format!("expected a welcome, got {other:?}"))),
                Err(e) => return Err(fail(e.to_string())),
            },
            other => return Err(fail(format!("expected a welcome, got {other:?}"))),
        };
        // From now on a read wakes up every second to see whether the wall has stopped.
        ws.get_ref()
            .set_read_timeout(Some(Duration::from_secs(1)))
            .map_err(|e| fail(e.to_string()))?;
        let shared: Shared = Arc::default();
        lock(&shared.0).newest = Some((rev, state, Instant::now()));
        let stop = Arc::new(AtomicBool::new(false));
        let (sh, st) = (shared.clone(), stop.clone());
        std::thread::Builder::new()
            .name("scene-socket".into())
            .spawn(move || read_loop(ws, sh, st))
            .context("starting the scene socket's thread")?;
        Ok(SceneSocket {
            shared,
            stop,
            url: shown,
            wall,
        })
    }
}

impl SceneSocket {
    /// The scene's WebSocket address (without the token).
    pub fn url(&self) -> &str {
        &self.url
    }
}

impl Drop for SceneSocket {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Reads the server's messages until the socket ends or the wall stops: every state replaces
/// the newest one not yet taken.
fn read_loop(mut ws: tungstenite::WebSocket<TcpStream>, shared: Shared, stop: Arc<AtomicBool>) {
    let end = loop {
        if stop.load(Ordering::Relaxed) {
            let _ = ws.close(None);
            let _ = ws.flush();
            return;
        }
        // The wall's latest status, if any. A send the server is slow to take stays queued in
        // the socket (sent with the next one); only a broken socket ends the feed.
        let status = lock(&shared.0).status.take();
        if let Some(text) = status {
            match ws.send(Message::Text(text.into())) {
                Ok(()) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => break Err(format!("sending the wall's status: {e}")),
            }
        }
        match ws.read() {
            Ok(Message::Text(t)) => {
                if let Ok(ServerMessage::State { rev, state, .. }) =
                    ServerMessage::from_json(t.as_str())
                {
                    let (m, cv) = &*shared;
                    let mut slot = lock(m);
                    if slot.newest.as_ref().is_none_or(|(r, _, _)| rev > *r) {
                        slot.newest = Some((rev, state, Instant::now()));
                    }
                    cv.notify_all();
                }
            }
            Ok(Message::Close(_)) => break Ok(()),
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(tungstenite::Error::ConnectionClosed) => break Ok(()),
            Err(e) => break Err(e.to_string()),
        }
    };
    let (m, cv) = &*shared;
    lock(m).end = Some(end);
    cv.notify_all();
}

impl SceneFeed for SceneSocket {
    fn report(&mut self, frame: &voltile_cluster::FrameLog) {
        let m =
            voltile_protocol::ClientMessage::WallStatus(Box::new(frame.wall_status(&self.wall)));
        lock(&self.shared.0).status = Some(m.to_json());
    }

    fn poll(&mut self, wait: Duration) -> Result<FeedPoll, String> {
        let deadline = Instant::now() + wait;
        let (m, cv) = &*self.shared;
        let mut slot = lock(m);
        loop {
            if let Some((rev, state, at)) = slot.newest.take() {
                return Ok(FeedPoll::Revision {
                    rev,
                    state: Box::new(state),
                    at,
                });
            }
            match &slot.end {
                Some(Ok(())) => {
                    voltile_cluster::log_line(&format!(
                        "wall: the server closed the scene's WebSocket ({}); the wall stops",
                        self.url
                    ));
                    return Ok(FeedPoll::End);
                }
                Some(Err(e)) => return Err(format!("the scene's WebSocket ({}): {e}", self.url)),
                None => {}
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(FeedPoll::Nothing);
            }
            slot = cv
                .wait_timeout(slot, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn both_forms_of_a_scene_address_name_its_websocket() {
        let ws = SceneUrl::parse("ws://127.0.0.1:8080/ws/scene/abc").unwrap();
        assert_eq!(ws.authority, "127.0.0.1:8080");
        assert_eq!(ws.path, "/ws/scene/abc");
        let page = SceneUrl::parse("http://127.0.0.1:8080/?scene=abc").unwrap();
        assert_eq!(page, ws);
        let token = SceneUrl::parse("http://h:1/?x=1&scene=s1&token=t0k").unwrap();
        assert_eq!(token.path, "/ws/scene/s1?token=t0k");
        assert_eq!(token.display(), "ws://h:1/ws/scene/s1");
        for bad in [
            "127.0.0.1:8080",
            "ftp://h:1/ws/scene/a",
            "wss://h:1/ws/scene/a",
            "http://h:1/",
            "http://h/?scene=a",
            "http://h:1/api/scenes/a",
            "ws://h:1/ws/scene/",
        ] {
            assert!(SceneUrl::parse(bad).is_err(), "{bad}");
        }
    }
}
