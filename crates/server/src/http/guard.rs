//! Request guards: the checks every request passes before it reaches a handler, in one
//! middleware ([`check`]) over one set of rules ([`Guard`]), in this order:
//!
//! 1. **Host** (DNS rebinding): on a loopback bind, or whenever `--allow-host` is given, the
//!    `Host` header must name this server — the bound address, `localhost`, `127.0.0.1` or
//!    `[::1]` with the bound port — or an `--allow-host` value. A page of `evil.example` whose
//!    name was re-pointed at 127.0.0.1 sends `Host: evil.example:PORT` and is refused.
//! 2. **Origin** (cross-origin writes): every state-changing request (not GET/HEAD/OPTIONS) and
//!    every WebSocket upgrade that carries an `Origin` must come from this server's own origin
//!    (the Origin's host:port equals the Host header) or an `--allow-origin` value.
//!    `Origin: null` (a `file://` page, a sandboxed frame) is refused unless `--allow-origin
//!    null` says otherwise; a request without
//!    `Origin` (curl, scripts) is not a browser's cross-origin request and passes.
//! 3. **Access token**, when the server has one: `Authorization: Bearer <token>` (the scheme in
//!    any case, RFC 9110), `?token=<token>` or the `voltile_token_<port>` cookie (named by the
//!    port, since browsers share cookies between the ports of a host: two servers on one
//!    machine keep their own tokens). A page URL (a GET
//!    outside `/api`, `/ws` and `/zarr`) with a valid `?token=` is answered with the cookie (HttpOnly,
//!    SameSite=Strict) and a 303 to the same URL without the token, so that the page's own
//!    scripts, styles, API calls and WebSocket are authorised by the cookie. Tokens are compared
//!    in constant time.
//! 4. **JSON bodies**: a POST/PUT/PATCH under `/api` with a body must say
//!    `Content-Type: application/json` (parameters such as `; charset=utf-8` allowed). Without
//!    this, a page of any origin could send a JSON-looking `text/plain` body (a "simple"
//!    request, which the browser sends without asking the server first).
//!
//! Every refusal is JSON `{"error": "..."}` naming the request and what to do: 403 for Host and
//! Origin, 401 for the token, 415 for the content type.

use crate::config::ServerConfig;
use crate::error::ServerError;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::SocketAddr;
use std::sync::Arc;

/// Name of the cookie that carries the access token of a browser page of the server on `port`.
pub fn token_cookie(port: u16) -> String {
    format!("voltile_token_{port}")
}

/// The rules of [`check`]: cheap to clone, built once per server.
#[derive(Debug, Clone)]
pub struct Guard(Arc<Rules>);

#[derive(Debug)]
struct Rules {
    token: Option<String>,
    /// [`token_cookie`] of this server's port.
    cookie: String,
    /// Accepted `Host` values, lowercase; `None`: any.
    hosts: Option<Vec<String>>,
    /// Accepted foreign origins, lowercase, without a trailing `/`.
    origins: Vec<String>,
}

impl Guard {
    /// Whether `origin` (an `Origin` header's value) is one of the `--allow-origin` values: a
    /// foreign page that may read this server (the CORS headers of `/zarr/`).
    pub fn allows_origin(&self, origin: &str) -> bool {
        let o = origin.trim().trim_end_matches('/').to_ascii_lowercase();
        self.0.origins.contains(&o)
    }

    /// The name of this server's token cookie ([`token_cookie`]).
    pub fn cookie_name(&self) -> &str {
        &self.0.cookie
    }

    /// The rules for a server bound to `local` (the real port, after binding) with access
    /// `token` (the effective one).
    pub fn new(cfg: &ServerConfig, local: SocketAddr, token: Option<String>) -> Guard {
        let port = local.port();
        let hosts = (local.ip().is_loopback() || !cfg.allow_hosts.is_empty()).then(|| {
            let mut names = vec![
                local.to_string(),
                format!("localhost:{port}"),
                format!("127.0.0.1:{port}"),
                format!("[::1]:{port}"),
            ];
            if port == 80 {
                names.extend(["localhost", "127.0.0.1", "[::1]"].map(String::from));
            }
            for h in &cfg.allow_hosts {
                let h = h.trim().to_ascii_lowercase();
                if split_port(&h).1.is_none() {
                    names.push(format!("{h}:{port}"));
                }
                names.push(h);
            }
            names
        });
        let origins = cfg
            .allow_origins
            .iter()
            .map(|o| o.trim().trim_end_matches('/').to_ascii_lowercase())
            .collect();
        Guard(Arc::new(Rules {
            token,
            cookie: token_cookie(port),
            hosts,
            origins,
        }))
    }
}

/// The middleware: applies the rules of the module note to every request.
pub async fn check(State(g): State<Guard>, req: Request, next: Next) -> Response {
    let what = format!("{} {}", req.method(), req.uri().path());
    if let Err(msg) = g.check_host(&req) {
        return ServerError::Forbidden(format!("{what}: {msg}")).into_response();
    }
    if let Err(msg) = g.check_origin(&req) {
        return ServerError::Forbidden(format!("{what}: {msg}")).into_response();
    }
    match g.credential(&req) {
        Credential::Valid => {}
        Credential::PageToken(token) => return exchange(&req, token, &g.0.cookie),
        Credential::Missing => return unauthorized(&what),
    }
    if let Err(msg) = check_json_body(&req) {
        return ServerError::UnsupportedMediaType(format!("{what}: {msg}")).into_response();
    }
    next.run(req).await
}

fn unauthorized(what: &str) -> Response {
    let mut r = ServerError::Unauthorized(format!(
        "{what}: this server requires its access token: open the page once as \
             '/?token=<token>' (a cookie then keeps it), or send the header \
             'Authorization: Bearer <token>' or the query '?token=<token>'"
    ))
    .into_response();
    r.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    r
}

/// The `Host` of a request: the header, else the authority of an absolute-form target.
fn host_of(req: &Request) -> Option<String> {
    match req.headers().get(header::HOST) {
        Some(h) => h.to_str().ok().map(|s| s.trim().to_ascii_lowercase()),
        None => req
            .uri()
            .authority()
            .map(|a| a.as_str().to_ascii_lowercase()),
    }
}

/// Splits `host[:port]` (IPv6 literals in brackets) into name and port.
fn split_port(authority: &str) -> (&str, Option<&str>) {
    let after_name = if authority.starts_with('[') {
        authority.find(']').map_or(authority.len(), |i| i + 1)
    } else {
        0
    };
    match authority[after_name..].rfind(':') {
        Some(i) => {
            let i = after_name + i;
            (&authority[..i], Some(&authority[i + 1..]))
        }
        None => (authority, None),
    }
}

/// `host:port` with the scheme's default port filled in.
fn with_port(authority: &str, default_port: &str) -> String {
    match split_port(authority) {
        (name, Some(port)) => format!("{name}:{port}"),
        (name, None) => format!("{name}:{default_port}"),
    }
}

fn is_upgrade(headers: &HeaderMap) -> bool {
    headers.contains_key(header::UPGRADE)
}

impl Guard {
    fn check_host(&self, req: &Request) -> Result<(), String> {
        let Some(allowed) = &self.0.hosts else {
            return Ok(());
        };
        let Some(host) = host_of(req) else {
            return Err(
                "the request has no Host header; this server answers requests \
                 addressed to it by name (e.g. Host: localhost:PORT)"
                    .into(),
            );
        };
        if allowed.contains(&host) {
            return Ok(());
        }
        Err(format!(
            "refused the Host '{host}': this server only answers requests addressed to {} \
             (a page of another name pointed at this address is refused, against DNS \
             rebinding); if '{host}' is really this server, start it with --allow-host {host}",
            allowed.first().map(String::as_str).unwrap_or("it"),
        ))
    }

    fn check_origin(&self, req: &Request) -> Result<(), String> {
        let safe = matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
        if safe && !is_upgrade(req.headers()) {
            return Ok(());
        }
        let Some(origin) = req.headers().get(header::ORIGIN) else {
            return Ok(());
        };
        let origin = origin
            .to_str()
            .unwrap_or("")
            .trim()
            .trim_end_matches('/')
            .to_ascii_lowercase();
        // Chromium's WebSockets name a file:// page's origin `file://`; its fetches, `null`.
        let origin = if origin.starts_with("file:") {
            "null".to_string()
        } else {
            origin
        };
        if self.0.origins.contains(&origin) {
            return Ok(());
        }
        if origin == "null" {
            return Err(
                "refused a request from a page without an origin ('Origin: null', \
                 e.g. a file:// page or a sandboxed frame): open the viewer from this server"
                    .into(),
            );
        }
        if let Some((scheme, authority)) = origin.split_once("://")
            && let Some(host) = host_of(req)
        {
            let default_port = if scheme == "https" { "443" } else { "80" };
            if matches!(scheme, "http" | "https")
                && with_port(authority, default_port) == with_port(&host, default_port)
            {
                return Ok(());
            }
        }
        Err(format!(
            "refused a cross-origin request from a page of '{origin}': this server only \
             accepts changes and WebSockets from its own pages; to allow that origin, start \
             it with --allow-origin {origin}"
        ))
    }

    fn credential<'r>(&self, req: &'r Request) -> Credential<'r> {
        let Some(token) = self.0.token.as_deref() else {
            return Credential::Valid;
        };
        let token = token.as_bytes();
        if bearer(req.headers()).is_some_and(|t| same_secret(t.as_bytes(), token))
            || cookies(req.headers(), &self.0.cookie)
                .any(|c| percent_decode(c).is_some_and(|c| same_secret(&c, token)))
        {
            // A valid cookie or header: a page URL that also carries `?token=` is still
            // cleaned up below, so that the token does not stay in the address bar.
            if let Some(q) = query_token(req)
                && is_page(req)
                && percent_decode(q).is_some_and(|q| same_secret(&q, token))
            {
                return Credential::PageToken(q);
            }
            return Credential::Valid;
        }
        match query_token(req) {
            Some(q) if percent_decode(q).is_some_and(|q| same_secret(&q, token)) => {
                if is_page(req) {
                    Credential::PageToken(q)
                } else {
                    Credential::Valid
                }
            }
            _ => Credential::Missing,
        }
    }
}

enum Credential<'r> {
    Valid,
    /// A valid `?token=` (as sent, percent-encoded) on a page URL: exchange it for a cookie.
    PageToken(&'r str),
    Missing,
}

/// The credentials of `Authorization: Bearer <t>`, the scheme in any case (RFC 9110 §11.1).
fn bearer(headers: &HeaderMap) -> Option<&str> {
    let v = headers.get(header::AUTHORIZATION)?.to_str().ok()?;
    let (scheme, t) = v.trim().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| t.trim())
}

/// The values of cookie `name` over every `Cookie` header.
fn cookies<'h>(headers: &'h HeaderMap, name: &'h str) -> impl Iterator<Item = &'h str> + 'h {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(move |kv| {
            let (k, v) = kv.trim().split_once('=')?;
            (k.trim() == name).then(|| v.trim().trim_matches('"'))
        })
}

fn query_token(req: &Request) -> Option<&str> {
    req.uri()
        .query()?
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == "token")
        .map(|(_, v)| v)
}

/// A page of the viewer (where a browser can take a cookie and follow a redirect), not an API
/// call or a WebSocket.
fn is_page(req: &Request) -> bool {
    let p = req.uri().path();
    matches!(*req.method(), Method::GET | Method::HEAD)
        && !is_upgrade(req.headers())
        && p != "/api"
        && !p.starts_with("/api/")
        && !p.starts_with("/ws/")
        && p != "/zarr"
        && !p.starts_with("/zarr/")
}

/// The 303 of a page URL with a valid `?token=`: the token as an HttpOnly, SameSite=Strict
/// cookie, and the same URL without it.
fn exchange(req: &Request, token: &str, cookie_name: &str) -> Response {
    let rest: Vec<&str> = req
        .uri()
        .query()
        .unwrap_or("")
        .split('&')
        .filter(|kv| !kv.is_empty() && !kv.starts_with("token=") && *kv != "token")
        .collect();
    let mut location = req.uri().path().to_string();
    if !rest.is_empty() {
        location.push('?');
        location.push_str(&rest.join("&"));
    }
    // The token is re-encoded so that the cookie value holds only cookie-safe characters.
    let value = percent_decode(token).map_or_else(String::new, |t| percent_encode(&t));
    let cookie = format!("{cookie_name}={value}; HttpOnly; SameSite=Strict; Path=/");
    let (Ok(location), Ok(cookie)) = (
        HeaderValue::from_str(&location),
        HeaderValue::from_str(&cookie),
    ) else {
        return ServerError::BadRequest(format!("GET {}: malformed page URL", req.uri().path()))
            .into_response();
    };
    let mut r = StatusCode::SEE_OTHER.into_response();
    let h = r.headers_mut();
    h.insert(header::LOCATION, location);
    h.insert(header::SET_COOKIE, cookie);
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    r
}

/// `POST`/`PUT`/`PATCH` bodies under `/api` must be declared JSON.
fn check_json_body(req: &Request) -> Result<(), String> {
    let p = req.uri().path();
    if !matches!(*req.method(), Method::POST | Method::PUT | Method::PATCH)
        || !(p == "/api" || p.starts_with("/api/"))
    {
        return Ok(());
    }
    let h = req.headers();
    let length = h
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    let has_body = length.is_some_and(|n| n > 0) || h.contains_key(header::TRANSFER_ENCODING);
    if !has_body {
        return Ok(());
    }
    let ct = h
        .get(header::CONTENT_TYPE)
        .map(|v| v.to_str().unwrap_or("?"));
    let essence = ct.map(|c| c.split(';').next().unwrap_or("").trim());
    if essence.is_some_and(|e| e.eq_ignore_ascii_case("application/json")) {
        return Ok(());
    }
    Err(format!(
        "the request body must be JSON sent with 'Content-Type: application/json' ({})",
        match ct {
            Some(c) => format!("got '{c}'"),
            None => "no Content-Type given".into(),
        }
    ))
}

/// Equality of a presented secret with the token, in time independent of where they differ
/// (the length is not secret).
fn same_secret(given: &[u8], token: &[u8]) -> bool {
    if given.len() != token.len() {
        return false;
    }
    let diff = given.iter().zip(token).fold(0u8, |d, (a, b)| d | (a ^ b));
    std::hint::black_box(diff) == 0
}

/// Decodes `%XX` escapes (`None` when one is malformed).
fn percent_decode(s: &str) -> Option<Vec<u8>> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    Some(out)
}

/// `%XX`-escapes every byte but the unreserved characters of RFC 3986.
fn percent_encode(b: &[u8]) -> String {
    let mut s = String::with_capacity(b.len());
    for &c in b {
        if c.is_ascii_alphanumeric() || matches!(c, b'-' | b'.' | b'_' | b'~') {
            s.push(char::from(c));
        } else {
            s.push_str(&format!("%{c:02X}"));
        }
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn split_port_handles_names_and_ipv6_literals() {
        assert_eq!(split_port("localhost:8080"), ("localhost", Some("8080")));
        assert_eq!(split_port("example.org"), ("example.org", None));
        assert_eq!(split_port("[::1]:9"), ("[::1]", Some("9")));
        assert_eq!(split_port("[::1]"), ("[::1]", None));
        assert_eq!(with_port("example.org", "80"), "example.org:80");
    }

    #[test]
    fn same_secret_is_plain_equality() {
        assert!(same_secret(b"sesame", b"sesame"));
        assert!(!same_secret(b"sesamf", b"sesame"));
        assert!(!same_secret(b"sesam", b"sesame"));
        assert!(!same_secret(b"", b"sesame"));
    }

    #[test]
    fn percent_round_trip() {
        let raw = b"a b;c=d%\"\xff";
        let enc = percent_encode(raw);
        assert!(
            enc.bytes()
                .all(|c| c.is_ascii_alphanumeric() || b"-._~%".contains(&c))
        );
        assert_eq!(percent_decode(&enc).unwrap(), raw);
        assert_eq!(percent_decode("%zz"), None);
        assert_eq!(percent_decode("%4"), None);
    }
}
