//! The server: the accept loop (connection cap, handshake and HTTP timeouts), admission of
//! websockets (origin, token), the websocket connections (authentication deadline, idle timeout
//! with pings, byte budgets, the ops, subscriptions) and the static files.
use crate::admission::{bearer_token, token_matches, Slot};
use crate::buffers::{Meter, Metered, Outbox};
use crate::hub::{
    Checked, ConfigError, Hub, CMD_VEL, ESTOP_SERVICE, ESTOP_TOPIC, ODOM, STATUS_SERVICE,
    STATUS_TOPIC,
};
use crate::msgs::{estop_request, EStopRequest, Twist};
use crate::origin::{origin_allowed, OriginPattern};
use crate::protocol::{self, normalise_type, Id, Incoming, Level, Op, Refused};
use crate::robot::Backend;
use crate::safety::{allowed, RateLimit};
use crate::secret::Secret;
use crate::web::{plain, serve_file, WebRoot};
use axum::body::Body;
use axum::extract::{ConnectInfo, Request, State};
use axum::http::{header, HeaderMap, Method, StatusCode};
use axum::response::Response;
use axum::routing::any;
use axum::Router;
use futures_util::{SinkExt, StreamExt};
use hyper_util::rt::{TokioIo, TokioTimer};
use serde_json::{json, Value};
use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, Role, WebSocketConfig};
use tokio_tungstenite::tungstenite::{self, Message};
use tokio_tungstenite::WebSocketStream;

/// A running gateway.
pub struct Server {
    /// The address it listens on (the real port when 0 was asked for).
    pub addr: SocketAddr,
    /// Its shared state.
    pub hub: Arc<Hub>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Server {
    /// Stops serving (open connections are dropped).
    pub fn shutdown(self) {
        drop(self);
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Why the gateway did not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The configuration is refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// It cannot listen.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// The kernel send buffer of each accepted socket (Linux doubles it): without it loopback
/// autotuning lets every client that does not read park up to 4 MB in the kernel.
pub const SOCKET_SEND_BUFFER: usize = 128 << 10;

/// File descriptors kept free of connections (listener, upstream link, logs, runtime).
const FD_RESERVE: u64 = 64;

/// The process's soft limit on open files, if known.
fn file_limit() -> Option<u64> {
    #[cfg(unix)]
    {
        let mut l = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit only writes the struct it is given.
        let r = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) };
        if r == 0 && l.rlim_cur != libc::RLIM_INFINITY {
            #[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every unix
            return Some(l.rlim_cur as u64);
        }
        None
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// What the handlers share.
struct App {
    hub: Arc<Hub>,
    origins: Vec<OriginPattern>,
    web: Option<WebRoot>,
}

/// Checks `config`, binds `config.bind`, starts the loops and serves. Must be called inside a
/// tokio runtime. The connection cap is lowered to fit the process's file limit.
pub async fn serve(
    mut config: crate::GatewayConfig,
    backend: Box<dyn Backend>,
) -> Result<Server, ServeError> {
    let Checked { origins, web } = config.check()?;
    if let Some(limit) = file_limit() {
        let fit = limit.saturating_sub(FD_RESERVE) as usize;
        if config.max_connections > fit {
            tracing::warn!(
                max_connections = config.max_connections,
                file_limit = limit,
                lowered_to = fit,
                "connection cap lowered to fit the open-file limit"
            );
            config.max_connections = fit;
            if config.reserved_connections >= fit {
                return Err(ConfigError::Value(format!(
                    "the open-file limit {limit} leaves room for only {fit} connections"
                ))
                .into());
            }
        }
    }
    let hub = Hub::new(config, backend);
    let listener = tokio::net::TcpListener::bind(hub.config.bind).await?;
    let addr = listener.local_addr()?;
    let app = Arc::new(App {
        hub: hub.clone(),
        origins,
        web,
    });
    let router = Router::new()
        .route("/", any(root))
        .fallback(files)
        .with_state(app);
    let mut tasks = hub.spawn_loops();
    tasks.push(tokio::spawn(accept_loop(listener, router, hub.clone())));
    tracing::info!(%addr, max_connections = hub.admission.max(), "gateway listening");
    Ok(Server { addr, hub, tasks })
}

async fn accept_loop(listener: tokio::net::TcpListener, router: Router, hub: Arc<Hub>) {
    loop {
        let (tcp, peer) = match listener.accept().await {
            Ok(c) => c,
            Err(e) => {
                if let Some(n) = crate::logs::due("accept") {
                    tracing::error!(error = %e, suppressed = n, "accept failed");
                }
                // out of descriptors or similar: do not spin
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let Some(slot) = hub.admission.admit() else {
            let _ = tcp.try_write(
                b"HTTP/1.1 503 Service Unavailable\r\ncontent-length: 0\r\nconnection: close\r\n\r\n",
            );
            if let Some(n) = crate::logs::due("refused") {
                tracing::warn!(%peer, suppressed = n, "connection refused: every slot is held by authenticated clients");
            }
            continue;
        };
        tokio::spawn(http_connection(
            tcp,
            peer,
            Arc::new(slot),
            router.clone(),
            hub.clone(),
        ));
    }
}

/// One TCP connection's HTTP phase: a single request (no keep-alive), its head within the
/// handshake timeout, the whole exchange within the HTTP timeout, unless evicted first. A
/// websocket upgrade hands the socket (and the slot) on.
async fn http_connection(
    tcp: tokio::net::TcpStream,
    peer: SocketAddr,
    slot: Arc<Slot>,
    router: Router,
    hub: Arc<Hub>,
) {
    let _ = tcp.set_nodelay(true);
    let _ = socket2::SockRef::from(&tcp).set_send_buffer_size(SOCKET_SEND_BUFFER);
    let s2 = slot.clone();
    let svc = hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
        req.extensions_mut().insert(ConnectInfo(peer));
        req.extensions_mut().insert(s2.clone());
        let mut r = router.clone();
        async move { tower::Service::call(&mut r, req).await }
    });
    let mut b = hyper::server::conn::http1::Builder::new();
    b.timer(TokioTimer::new())
        .header_read_timeout(hub.config.handshake_timeout)
        .keep_alive(false)
        .max_buf_size(16 << 10);
    let conn = b.serve_connection(TokioIo::new(tcp), svc).with_upgrades();
    tokio::select! {
        r = conn => if let Err(e) = r { tracing::debug!(%peer, error = %e, "http connection") },
        _ = slot.evicted() => tracing::debug!(%peer, "unauthenticated connection evicted"),
        _ = tokio::time::sleep(hub.config.http_timeout) => tracing::debug!(%peer, "http timeout"),
    }
}

async fn files(State(app): State<Arc<App>>, req: Request) -> Response {
    match &app.web {
        Some(w) => serve_file(w, req).await,
        None => plain(StatusCode::NOT_FOUND, "not found\n"),
    }
}

fn header_has_token(h: &HeaderMap, name: header::HeaderName, token: &str) -> bool {
    h.get_all(name).iter().any(|v| {
        v.to_str()
            .map(|s| s.split(',').any(|t| t.trim().eq_ignore_ascii_case(token)))
            .unwrap_or(false)
    })
}

/// `%XX` and `+` decoding of a query value.
fn form_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
                out.push(u8::from_str_radix(hex, 16).ok()?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// The token a handshake presents: `Ok(None)` none; `Err` an ambiguous or unreadable one
/// (several `token` parameters or `Authorization` headers, bad encoding), treated as wrong.
fn presented_token(req: &Request) -> Result<Option<String>, ()> {
    let mut found: Option<String> = None;
    for kv in req.uri().query().unwrap_or("").split('&') {
        if let Some(v) = kv.strip_prefix("token=") {
            if found.is_some() {
                return Err(());
            }
            found = Some(form_decode(v).ok_or(())?);
        }
    }
    if found.is_some() {
        return Ok(found);
    }
    let mut auth = req.headers().get_all(header::AUTHORIZATION).iter();
    match (auth.next(), auth.next()) {
        (None, _) => Ok(None),
        (Some(_), Some(_)) => Err(()),
        (Some(v), None) => {
            let s = v.to_str().map_err(|_| ())?;
            Ok(Some(bearer_token(s).ok_or(())?.to_string()))
        }
    }
}

fn refuse(status: StatusCode, msg: &'static str) -> Response {
    plain(status, msg)
}

async fn root(State(app): State<Arc<App>>, mut req: Request) -> Response {
    let hub = &app.hub;
    let h = req.headers();
    if !header_has_token(h, header::UPGRADE, "websocket") {
        if req.method() != Method::GET && req.method() != Method::HEAD {
            return refuse(StatusCode::METHOD_NOT_ALLOWED, "method not allowed\n");
        }
        if let Some(w) = &app.web {
            return serve_file(w, req).await;
        }
        return refuse(
            StatusCode::UPGRADE_REQUIRED,
            "rosbridge v2 websocket endpoint\n",
        );
    }
    let peer = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0);
    let slot = req.extensions().get::<Arc<Slot>>().cloned();
    let (Some(peer), Some(slot)) = (peer, slot) else {
        return refuse(StatusCode::INTERNAL_SERVER_ERROR, "no connection slot\n");
    };
    let key = {
        let mut k = h.get_all(header::SEC_WEBSOCKET_KEY).iter();
        match (k.next(), k.next()) {
            (Some(k), None) => k.as_bytes().to_vec(),
            _ => return refuse(StatusCode::BAD_REQUEST, "one Sec-WebSocket-Key expected\n"),
        }
    };
    if req.method() != Method::GET
        || !header_has_token(h, header::CONNECTION, "upgrade")
        || h.get(header::SEC_WEBSOCKET_VERSION).map(|v| v.as_bytes()) != Some(b"13")
    {
        return refuse(
            StatusCode::BAD_REQUEST,
            "not a websocket version 13 handshake\n",
        );
    }
    if let Err(why) = origin_allowed(
        &app.origins,
        h.get_all(header::ORIGIN).iter().map(|v| v.as_bytes()),
    ) {
        if let Some(n) = crate::logs::due("origin") {
            tracing::warn!(%peer, why, suppressed = n, "origin refused");
        }
        return refuse(StatusCode::FORBIDDEN, "origin not allowed\n");
    }
    let authed = match (&hub.config.token, presented_token(&req)) {
        (None, _) => true,
        (Some(_), Ok(None)) => false,
        (Some(t), presented) => {
            if !hub.auth_throttle.allowed(peer.ip()) {
                return refuse(
                    StatusCode::TOO_MANY_REQUESTS,
                    "too many failed token attempts from this address; retry later\n",
                );
            }
            match presented {
                Ok(Some(p)) if token_matches(&p, t.expose()) => {
                    hub.auth_throttle.succeeded(peer.ip());
                    true
                }
                _ => {
                    hub.auth_throttle.failed(peer.ip());
                    if let Some(n) = crate::logs::due("token") {
                        tracing::warn!(%peer, suppressed = n, "wrong token in the handshake");
                    }
                    return refuse(StatusCode::UNAUTHORIZED, "wrong token\n");
                }
            }
        }
    };
    let Some(on_upgrade) = req.extensions_mut().remove::<hyper::upgrade::OnUpgrade>() else {
        return refuse(
            StatusCode::INTERNAL_SERVER_ERROR,
            "cannot upgrade this connection\n",
        );
    };
    tokio::spawn(websocket(hub.clone(), slot, on_upgrade, authed, peer));
    let accept = tungstenite::handshake::derive_accept_key(&key);
    Response::builder()
        .status(StatusCode::SWITCHING_PROTOCOLS)
        .header(header::CONNECTION, "upgrade")
        .header(header::UPGRADE, "websocket")
        .header(header::SEC_WEBSOCKET_ACCEPT, accept)
        .body(Body::empty())
        .unwrap_or_else(|_| refuse(StatusCode::INTERNAL_SERVER_ERROR, "handshake\n"))
}

type Ws = WebSocketStream<Metered<TokioIo<hyper::upgrade::Upgraded>>>;

async fn websocket(
    hub: Arc<Hub>,
    slot: Arc<Slot>,
    on_upgrade: hyper::upgrade::OnUpgrade,
    authed: bool,
    peer: SocketAddr,
) {
    let upgraded = tokio::select! {
        r = on_upgrade => match r {
            Ok(u) => u,
            Err(e) => {
                tracing::debug!(%peer, error = %e, "upgrade failed");
                return;
            }
        },
        _ = slot.evicted() => return,
        _ = tokio::time::sleep(hub.config.handshake_timeout) => return,
    };
    let c = &hub.config;
    let meter = Meter::new(
        authed,
        c.max_preauth_bytes,
        hub.buffered_bytes.clone(),
        c.max_buffered_bytes,
    );
    let io = Metered::new(TokioIo::new(upgraded), meter.clone());
    let wsc = WebSocketConfig::default()
        .read_buffer_size(4096)
        .write_buffer_size(16 << 10)
        .max_write_buffer_size((16 << 10) + (1 << 20))
        .max_message_size(Some(c.max_message_bytes))
        .max_frame_size(Some(c.max_message_bytes));
    let ws: Ws = WebSocketStream::from_raw_socket(io, Role::Server, Some(wsc)).await;
    if authed && !slot.promote() {
        return;
    }
    connection(hub, slot, ws, meter, authed, peer).await;
}

/// A refusal notice's throttle: at most one per second per reason, with the count in between.
#[derive(Debug, Default)]
struct Notices {
    last: HashMap<&'static str, (Instant, u64)>,
}

impl Notices {
    /// `Some(suppressed since the last notice)` when a notice for `reason` is due.
    fn due(&mut self, reason: &'static str) -> Option<u64> {
        match self.last.get_mut(reason) {
            Some((t, n)) if t.elapsed() < Duration::from_secs(1) => {
                *n += 1;
                None
            }
            Some((t, n)) => {
                let k = *n;
                *t = Instant::now();
                *n = 0;
                Some(k)
            }
            None => {
                self.last.insert(reason, (Instant::now(), 0));
                Some(0)
            }
        }
    }
}

/// Per-connection state.
struct Conn {
    id: u64,
    hub: Arc<Hub>,
    out: Arc<Outbox>,
    level: Level,
    authed: bool,
    peer: SocketAddr,
    rate: RateLimit,
    dropped: u64,
    last_rate_warning: Option<Instant>,
    notices: Notices,
    subs: HashMap<String, tokio::task::JoinHandle<()>>,
    /// Set to close the connection with this code and reason after the current message.
    closing: Option<(CloseCode, &'static str)>,
}

fn secs(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64()
}

fn text(v: &Value) -> Message {
    Message::Text(v.to_string().into())
}

impl Conn {
    /// Data to the client (dropped if its queue is full: never wait on a slow client).
    fn send(&self, v: &Value) {
        let _ = self.out.push_data(text(v));
    }

    /// Safety answers and refusals, ahead of data.
    fn send_urgent(&self, v: &Value) {
        self.out.push_urgent(text(v));
    }

    fn status(&self, level: Level, msg: &str, id: &Id) {
        if self.level != Level::None && level >= self.level {
            self.send(&protocol::status(level, msg, id));
        }
    }

    /// A refusal that affects safety: at error level (the default level shows it), ahead of data,
    /// at most once a second per reason with the count of those not reported.
    fn refusal(&mut self, reason: &'static str, msg: &str, id: &Id) {
        if self.level == Level::None {
            return;
        }
        if let Some(n) = self.notices.due(reason) {
            let m = if n > 0 {
                format!("{msg} ({n} more refused since the last notice)")
            } else {
                msg.to_string()
            };
            self.send_urgent(&protocol::status(Level::Error, &m, id));
        }
    }

    fn topic_allowed(&self, topic: &str, id: &Id) -> bool {
        if allowed(&self.hub.config.allow_topics, topic) {
            true
        } else {
            self.status(Level::Error, &format!("topic `{topic}` is not allowed"), id);
            false
        }
    }

    fn authenticate(&mut self, parsed: &Result<Incoming, Refused>) {
        let (token, id) = match parsed {
            Ok(Incoming {
                op: Op::Auth { token },
                id,
            }) => (Some(token), id.clone()),
            Ok(Incoming { id, .. }) => (None, id.clone()),
            Err(r) => (None, r.id.clone()),
        };
        let ip = self.peer.ip();
        let expected = self
            .hub
            .config
            .token
            .as_ref()
            .map(Secret::expose)
            .unwrap_or("");
        let msg = match token {
            None => "authentication failed: a valid token is required before any op (send {\"op\": \"auth\", \"token\": ...} first)",
            Some(_) if !self.hub.auth_throttle.allowed(ip) => {
                "authentication refused: too many failed token attempts; retry later"
            }
            Some(t) if token_matches(t.expose(), expected) => {
                self.hub.auth_throttle.succeeded(ip);
                self.authed = true;
                self.status(Level::Info, "authenticated", &id);
                return;
            }
            Some(_) => {
                self.hub.auth_throttle.failed(ip);
                "authentication failed: wrong token"
            }
        };
        if let Some(n) = crate::logs::due("auth-op") {
            tracing::warn!(conn = self.id, peer = %self.peer, suppressed = n, "{msg}");
        }
        self.send_urgent(&protocol::status(Level::Error, msg, &id));
        self.closing = Some((CloseCode::Policy, "authentication failed"));
    }

    /// A message the gateway could not read: an error status, and, failing closed, an e-stop for one
    /// that mentions the e-stop and a stop for one that mentions `/cmd_vel` from the commander.
    fn refused(&mut self, r: Refused) {
        if r.mentions.estop {
            self.hub.engage_estop(Some(self.id));
            self.send_urgent(&protocol::status(
                Level::Error,
                &format!(
                    "{ESTOP_SERVICE}: {}: e-stop engaged as a precaution",
                    r.error
                ),
                &r.id,
            ));
            return;
        }
        if r.mentions.cmd_vel {
            self.hub.invalid_command(self.id);
        }
        self.status(Level::Error, &r.error.to_string(), &r.id);
    }

    fn handle(&mut self, text: &str, t0: Instant) {
        let parsed = protocol::parse(text);
        if !self.authed {
            self.authenticate(&parsed);
            return;
        }
        // the e-stop (topic or service, or a message naming it that cannot be read) is never
        // rate-limited
        let safety = matches!(&parsed, Ok(Incoming { op: Op::Publish { topic, .. }, .. }) if topic == ESTOP_TOPIC.0)
            || matches!(&parsed, Ok(Incoming { op: Op::CallService { service, .. }, .. }) if service == ESTOP_SERVICE)
            || matches!(&parsed, Err(r) if r.mentions.estop);
        if !safety && !self.rate.admit(secs(t0)) {
            self.dropped += 1;
            let due = self
                .last_rate_warning
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
            if due {
                self.last_rate_warning = Some(Instant::now());
                let (r, _) = self.hub.config.rate_limit;
                self.status(
                    Level::Error,
                    &format!(
                        "rate limit {r} msgs/s exceeded: {} messages dropped so far",
                        self.dropped
                    ),
                    &None,
                );
            }
            return;
        }
        let Incoming { op, id } = match parsed {
            Ok(i) => i,
            Err(r) => {
                self.refused(r);
                return;
            }
        };
        tracing::debug!(conn = self.id, op = ?op, "op");
        match op {
            Op::Auth { .. } => self.status(Level::Info, "already authenticated", &id),
            Op::Status => {}
            Op::SetLevel { level } => self.level = level,
            Op::Advertise { topic, ty } => {
                if !self.topic_allowed(&topic, &id) {
                    return;
                }
                match inbound_type(&topic) {
                    Some(want) if normalise_type(&ty) == want => {}
                    Some(want) => self.status(
                        Level::Error,
                        &format!("topic `{topic}` has type `{want}`, not `{ty}`"),
                        &id,
                    ),
                    None => self.status(
                        Level::Error,
                        &format!("topic `{topic}` cannot be published to this gateway"),
                        &id,
                    ),
                }
            }
            Op::Unadvertise { .. } => {}
            Op::Publish { topic, msg } => self.publish(&topic, &msg, &id),
            Op::Subscribe {
                topic,
                ty,
                throttle_rate_ms,
                queue_length,
            } => self.subscribe(topic, ty, throttle_rate_ms, queue_length, &id),
            Op::Unsubscribe { topic } => {
                if let Some(t) = self.subs.remove(&topic) {
                    t.abort();
                }
            }
            Op::CallService { service, args } => self.call_service(&service, &args, &id),
        }
    }

    fn publish(&mut self, topic: &str, msg: &Value, id: &Id) {
        if !self.topic_allowed(topic, id) {
            return;
        }
        if topic == CMD_VEL.0 {
            match Twist::from_json(msg) {
                Err(e) => {
                    // its intent is unknown: the robot does not keep moving on the last command
                    self.hub.invalid_command(self.id);
                    self.status(Level::Error, &format!("/cmd_vel dropped: {e}"), id)
                }
                Ok(t) => {
                    if let Err(e) = self.hub.command(self.id, t) {
                        self.refusal(e.reason(), &e.to_string(), id);
                    }
                }
            }
        } else if topic == ESTOP_TOPIC.0 {
            match estop_request(msg) {
                EStopRequest::Engage => self.hub.engage_estop(Some(self.id)),
                EStopRequest::Release => {
                    if self.hub.estop_engaged() {
                        self.refusal(
                            "estop_topic_release",
                            &format!(
                                "publishing false on {topic} does not release the e-stop: call the {ESTOP_SERVICE} service with {{\"data\": false}}"
                            ),
                            id,
                        );
                    }
                }
                EStopRequest::Unclear => {
                    self.hub.engage_estop(Some(self.id));
                    self.send_urgent(&protocol::status(
                        Level::Error,
                        &format!(
                            "{topic}: not a std_msgs/Bool {{\"data\": true|false}}: e-stop engaged as a precaution"
                        ),
                        id,
                    ));
                }
            }
        } else {
            self.status(
                Level::Error,
                &format!("publish to unknown topic `{topic}`: message dropped"),
                id,
            );
        }
    }

    fn subscribe(
        &mut self,
        topic: String,
        ty: Option<String>,
        throttle_ms: u64,
        queue: usize,
        id: &Id,
    ) {
        if !self.topic_allowed(&topic, id) {
            return;
        }
        let want = match topic.as_str() {
            t if t == ODOM.0 => ODOM.1,
            t if t == STATUS_TOPIC.0 => STATUS_TOPIC.1,
            _ => {
                self.status(
                    Level::Error,
                    &format!("no topic `{topic}` to subscribe to"),
                    id,
                );
                return;
            }
        };
        if let Some(t) = &ty {
            if normalise_type(t) != want {
                self.status(
                    Level::Error,
                    &format!("topic `{topic}` has type `{want}`, not `{t}`"),
                    id,
                );
                return;
            }
        }
        let Some(mut rx) = self.hub.subscribe(&topic) else {
            return;
        };
        let cap = self.hub.config.max_queue_length.max(1);
        if queue > cap {
            self.status(
                Level::Warning,
                &format!("queue_length {queue} capped at {cap}"),
                id,
            );
        }
        let queue = queue.clamp(1, cap);
        // what waits here (beyond the connection's queue) is bounded in bytes too
        let max_bytes = self.hub.config.max_queued_bytes / 4;
        let out = self.out.clone();
        let task = tokio::spawn(async move {
            let throttle = Duration::from_millis(throttle_ms);
            let mut last: Option<Instant> = None;
            let mut pending: VecDeque<Message> = VecDeque::new();
            let mut pending_bytes = 0usize;
            loop {
                let msg = match rx.recv().await {
                    Ok(m) => m,
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(_) => break,
                };
                if last.is_some_and(|t| t.elapsed() < throttle) {
                    continue;
                }
                last = Some(Instant::now());
                pending_bytes += msg.len();
                pending.push_back(Message::Text(msg));
                while pending.len() > queue || (pending_bytes > max_bytes && pending.len() > 1) {
                    if let Some(Message::Text(m)) = pending.pop_front() {
                        pending_bytes -= m.len();
                    }
                }
                while let Some(m) = pending.pop_front() {
                    let n = match &m {
                        Message::Text(t) => t.len(),
                        _ => 0,
                    };
                    match out.push_data(m) {
                        Ok(()) => pending_bytes -= n,
                        Err(m) => {
                            pending.push_front(m);
                            break;
                        }
                    }
                }
            }
        });
        if let Some(old) = self.subs.insert(topic, task) {
            old.abort();
        }
    }

    fn call_service(&mut self, service: &str, args: &Value, id: &Id) {
        if !self.topic_allowed(service, id) {
            self.send(&protocol::service_response(service, id, false, json!({})));
            return;
        }
        match service {
            s if s == ESTOP_SERVICE => {
                let (result, values) = match estop_request(args) {
                    EStopRequest::Release => match self.hub.release_estop(self.id) {
                        Ok(()) => (true, json!({"success": true, "message": "e-stop released"})),
                        Err(held) => {
                            let m = held.to_string();
                            self.send_urgent(&protocol::status(
                                Level::Error,
                                &format!("{service}: {m}"),
                                id,
                            ));
                            (true, json!({"success": false, "message": m}))
                        }
                    },
                    EStopRequest::Engage => {
                        self.hub.engage_estop(Some(self.id));
                        (true, json!({"success": true, "message": "e-stop engaged"}))
                    }
                    EStopRequest::Unclear => {
                        self.hub.engage_estop(Some(self.id));
                        let m = "request not understood (want {\"data\": true} or {\"data\": false}): e-stop engaged as a precaution";
                        self.send_urgent(&protocol::status(
                            Level::Error,
                            &format!("{service}: {m}"),
                            id,
                        ));
                        (false, json!({"success": false, "message": m}))
                    }
                };
                self.send_urgent(&protocol::service_response(service, id, result, values));
            }
            s if s == STATUS_SERVICE => {
                let v = self.hub.status_json().to_string();
                self.send(&protocol::service_response(
                    service,
                    id,
                    true,
                    json!({"success": true, "message": v}),
                ));
            }
            _ => {
                self.status(Level::Error, &format!("unknown service `{service}`"), id);
                self.send(&protocol::service_response(service, id, false, json!({})));
            }
        }
    }
}

fn inbound_type(topic: &str) -> Option<&'static str> {
    match topic {
        t if t == CMD_VEL.0 => Some(CMD_VEL.1),
        t if t == ESTOP_TOPIC.0 => Some(ESTOP_TOPIC.1),
        _ => None,
    }
}

fn close(code: CloseCode, reason: &'static str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: reason.into(),
    }))
}

async fn connection(
    hub: Arc<Hub>,
    slot: Arc<Slot>,
    ws: Ws,
    meter: Arc<Meter>,
    authed: bool,
    peer: SocketAddr,
) {
    let id = hub.connect();
    crate::log_limited!("connected", info, conn = id, %peer, authed, "connected");
    let (mut sink, mut stream) = ws.split();
    let out = Outbox::new(hub.config.max_queued_bytes, hub.queued_bytes.clone());
    let idle = hub.config.idle_timeout;
    let out_w = out.clone();
    let mut writer = tokio::spawn(async move {
        let mut ping = tokio::time::interval(idle / 3);
        ping.tick().await;
        loop {
            let m = tokio::select! {
                biased;
                m = out_w.pop() => match m {
                    Some(m) => m,
                    None => break,
                },
                _ = ping.tick() => Message::Ping(Vec::new().into()),
            };
            let close = matches!(m, Message::Close(_));
            // a client that does not read for this long is gone
            match tokio::time::timeout(idle, sink.send(m)).await {
                Ok(Ok(())) if !close => {}
                _ => break,
            }
        }
        let _ = tokio::time::timeout(Duration::from_secs(1), sink.close()).await;
    });
    let (rate, burst) = hub.config.rate_limit;
    let t0 = Instant::now();
    let mut c = Conn {
        id,
        hub: hub.clone(),
        out: out.clone(),
        // rosbridge's default: errors only; clients opt into warnings and info with set_level
        level: Level::Error,
        authed,
        peer,
        rate: RateLimit::new(rate, burst, 0.0),
        dropped: 0,
        last_rate_warning: None,
        notices: Notices::default(),
        subs: HashMap::new(),
        closing: None,
    };
    let auth_deadline = tokio::time::Instant::now() + hub.config.auth_timeout;
    let mut heard = tokio::time::Instant::now();
    let mut writer_done = false;
    loop {
        let deadline = if c.authed {
            heard + idle
        } else {
            auth_deadline
        };
        tokio::select! {
            m = stream.next() => {
                meter.message_done();
                heard = tokio::time::Instant::now();
                match m {
                    Some(Ok(Message::Text(t))) => {
                        let was = c.authed;
                        c.handle(t.as_str(), t0);
                        if c.authed && !was {
                            meter.authenticate();
                            if !slot.promote() {
                                c.closing = Some((CloseCode::Again, "connection evicted"));
                            }
                        }
                    }
                    Some(Ok(Message::Binary(_))) => {
                        if c.authed {
                            c.status(Level::Error, "binary frames are not supported", &None)
                        } else {
                            c.authenticate(&Err(Refused {
                                error: protocol::ProtocolError::NoOp,
                                id: None,
                                mentions: Default::default(),
                            }));
                        }
                    }
                    Some(Ok(Message::Close(_))) | None => break,
                    Some(Ok(_)) => {}
                    Some(Err(tungstenite::Error::Capacity(e))) => {
                        crate::log_limited!("too-big", warn, conn = id, error = %e, "message too big: closed");
                        c.closing = Some((CloseCode::Size, "message too big"));
                    }
                    Some(Err(tungstenite::Error::Io(e))) if matches!(e.kind(), std::io::ErrorKind::InvalidData | std::io::ErrorKind::OutOfMemory) => {
                        crate::log_limited!("byte-limit", warn, conn = id, error = %e, "inbound byte limit: closed");
                        let code = if c.authed { CloseCode::Size } else { CloseCode::Policy };
                        c.closing = Some((code, "byte limit reached"));
                    }
                    // RFC 6455 section 7.4.1: the peer learns why
                    Some(Err(tungstenite::Error::Protocol(e))) => {
                        crate::log_limited!("protocol-error", info, conn = id, error = %e, "websocket protocol error: closed");
                        c.closing = Some((CloseCode::Protocol, "protocol error"));
                    }
                    Some(Err(tungstenite::Error::Utf8(_))) => {
                        crate::log_limited!("protocol-error", info, conn = id, "text frame not UTF-8: closed");
                        c.closing = Some((CloseCode::Invalid, "text frame not UTF-8"));
                    }
                    Some(Err(e)) => {
                        crate::log_limited!("connection-error", info, conn = id, error = %e, "connection error");
                        break;
                    }
                }
            }
            _ = tokio::time::sleep_until(deadline) => {
                if c.authed {
                    crate::log_limited!("idle", info, conn = id, "idle timeout: closed");
                    c.closing = Some((CloseCode::Away, "idle timeout"));
                } else {
                    crate::log_limited!("auth-timeout", info, conn = id, %peer, "no authentication in time: closed");
                    c.send_urgent(&protocol::status(Level::Error, "authentication timeout: no valid token in time", &None));
                    c.closing = Some((CloseCode::Policy, "authentication timeout"));
                }
            }
            _ = slot.evicted() => {
                tracing::debug!(conn = id, "evicted");
                c.closing = Some((CloseCode::Again, "too many connections"));
            }
            _ = &mut writer => {
                writer_done = true;
                break;
            }
        }
        if let Some((code, reason)) = c.closing {
            out.close_with(close(code, reason));
            break;
        }
    }
    for (_, t) in c.subs.drain() {
        t.abort();
    }
    hub.disconnect(id);
    drop(c);
    out.close_with(close(CloseCode::Normal, ""));
    if !writer_done
        && tokio::time::timeout(Duration::from_secs(1), &mut writer)
            .await
            .is_err()
    {
        writer.abort();
    }
    drop(out);
    hub.closed.fetch_add(1, Ordering::AcqRel);
    crate::log_limited!("disconnected", info, conn = id, "disconnected");
}
