//! The websocket server: admission (origin, token, size), the ops, subscriptions.
use crate::hub::{Hub, CMD_VEL, ESTOP_SERVICE, ESTOP_TOPIC, ODOM, STATUS_SERVICE, STATUS_TOPIC};
use crate::msgs::{bool_data, Twist};
use crate::protocol::{self, normalise_type, Id, Incoming, Level, Op};
use crate::robot::Backend;
use crate::safety::{allowed, RateLimit};
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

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

/// Binds `hub.config.bind`, starts the loops and serves. Must be called inside a tokio runtime.
pub async fn serve(
    config: crate::GatewayConfig,
    backend: Box<dyn Backend>,
) -> std::io::Result<Server> {
    let hub = Hub::new(config, backend);
    let listener = tokio::net::TcpListener::bind(hub.config.bind).await?;
    let addr = listener.local_addr()?;
    let mut app = Router::new().route("/", get(root)).with_state(hub.clone());
    if let Some(dir) = &hub.config.web_dir {
        app = app.fallback_service(tower_http::services::ServeDir::new(dir));
    }
    let mut tasks = hub.spawn_loops();
    tasks.push(tokio::spawn(async move {
        let svc = app.into_make_service_with_connect_info::<SocketAddr>();
        if let Err(e) = axum::serve(listener, svc).await {
            tracing::error!(error = %e, "server stopped");
        }
    }));
    tracing::info!(%addr, "gateway listening");
    Ok(Server { addr, hub, tasks })
}

fn token_of(headers: &HeaderMap, query: &HashMap<String, String>) -> Option<String> {
    query.get("token").cloned().or_else(|| {
        headers
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::to_string)
    })
}

async fn root(
    State(hub): State<Arc<Hub>>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
    headers: HeaderMap,
    Query(query): Query<HashMap<String, String>>,
    axum::extract::ConnectInfo(peer): axum::extract::ConnectInfo<SocketAddr>,
) -> Response {
    let ws = match ws {
        Ok(ws) => ws,
        Err(_) => {
            if let Some(dir) = &hub.config.web_dir {
                if let Ok(html) = tokio::fs::read(dir.join("index.html")).await {
                    return ([("content-type", "text/html; charset=utf-8")], html).into_response();
                }
            }
            return (
                StatusCode::UPGRADE_REQUIRED,
                "rosbridge v2 websocket endpoint\n",
            )
                .into_response();
        }
    };
    if let Some(origin) = headers.get("origin").and_then(|o| o.to_str().ok()) {
        if !allowed(&hub.config.allow_origins, origin) {
            tracing::warn!(%peer, origin, "origin refused");
            return (StatusCode::FORBIDDEN, "origin not allowed\n").into_response();
        }
    }
    let authed = match &hub.config.token {
        None => true,
        Some(t) => token_of(&headers, &query).as_deref() == Some(t.as_str()),
    };
    let max = hub.config.max_message_bytes;
    ws.max_message_size(max)
        .max_frame_size(max)
        .on_upgrade(move |socket| connection(hub, socket, authed, peer))
}

/// Per-connection state.
struct Conn {
    id: u64,
    hub: Arc<Hub>,
    out: mpsc::Sender<Message>,
    level: Level,
    authed: bool,
    rate: RateLimit,
    dropped: u64,
    last_rate_warning: Option<Instant>,
    subs: HashMap<String, tokio::task::JoinHandle<()>>,
    closing: bool,
}

fn secs(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64()
}

impl Conn {
    fn send(&self, v: &Value) {
        // Never wait on a slow client: a full outbox drops the message.
        let _ = self.out.try_send(Message::Text(v.to_string().into()));
    }

    fn status(&self, level: Level, msg: &str, id: &Id) {
        if self.level != Level::None && level >= self.level {
            self.send(&protocol::status(level, msg, id));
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

    fn handle(&mut self, text: &str, t0: Instant) {
        if !self.rate.admit(secs(t0)) {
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
        let Incoming { op, id } = match protocol::parse(text) {
            Ok(i) => i,
            Err((e, id)) => {
                if !self.authed {
                    self.status(
                        Level::Error,
                        "authenticate first: {\"op\": \"auth\", \"token\": ...}",
                        &id,
                    );
                    self.closing = true;
                    return;
                }
                self.status(Level::Error, &e.to_string(), &id);
                return;
            }
        };
        if !self.authed {
            match &op {
                Op::Auth { token } if Some(token) == self.hub.config.token.as_ref() => {
                    self.authed = true;
                    self.status(Level::Info, "authenticated", &id);
                }
                _ => {
                    tracing::warn!(conn = self.id, "unauthenticated op refused");
                    self.status(
                        Level::Error,
                        "authentication failed: a valid token is required before any op",
                        &id,
                    );
                    self.closing = true;
                }
            }
            return;
        }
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
                Err(e) => self.status(Level::Error, &format!("/cmd_vel dropped: {e}"), id),
                Ok(t) => {
                    if let Err(e) = self.hub.command(self.id, t) {
                        self.status(Level::Warning, &e.to_string(), id);
                    }
                }
            }
        } else if topic == ESTOP_TOPIC.0 {
            match bool_data(msg) {
                Ok(true) => self.hub.set_estop(true),
                Ok(false) => self.status(
                    Level::Warning,
                    &format!("the e-stop is released only by the {ESTOP_SERVICE} service"),
                    id,
                ),
                Err(e) => self.status(Level::Error, &format!("{topic} dropped: {e}"), id),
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
        let out = self.out.clone();
        let task = tokio::spawn(async move {
            let throttle = Duration::from_millis(throttle_ms);
            let mut last: Option<Instant> = None;
            let mut pending: VecDeque<Message> = VecDeque::new();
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
                pending.push_back(Message::Text((*msg).into()));
                while pending.len() > queue.max(1) {
                    pending.pop_front();
                }
                while let Some(m) = pending.pop_front() {
                    match out.try_send(m) {
                        Ok(()) => {}
                        Err(mpsc::error::TrySendError::Full(m)) => {
                            pending.push_front(m);
                            break;
                        }
                        Err(mpsc::error::TrySendError::Closed(_)) => return,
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
            s if s == ESTOP_SERVICE => match bool_data(args) {
                Ok(on) => {
                    self.hub.set_estop(on);
                    let m = if on {
                        "e-stop engaged"
                    } else {
                        "e-stop released"
                    };
                    self.send(&protocol::service_response(
                        service,
                        id,
                        true,
                        json!({"success": true, "message": m}),
                    ));
                }
                Err(e) => {
                    self.status(Level::Error, &format!("{service}: {e}"), id);
                    self.send(&protocol::service_response(service, id, false, json!({})));
                }
            },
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

async fn connection(hub: Arc<Hub>, socket: WebSocket, authed: bool, peer: SocketAddr) {
    let id = hub.connect();
    tracing::info!(conn = id, %peer, authed, "connected");
    let (mut sink, mut stream) = socket.split();
    let (out, mut out_rx) = mpsc::channel::<Message>(hub.config.outbox.max(1));
    let writer = tokio::spawn(async move {
        while let Some(m) = out_rx.recv().await {
            let close = matches!(m, Message::Close(_));
            if sink.send(m).await.is_err() || close {
                break;
            }
        }
        let _ = sink.close().await;
    });
    let (rate, burst) = hub.config.rate_limit;
    let t0 = Instant::now();
    let mut c = Conn {
        id,
        hub: hub.clone(),
        out,
        // rosbridge's default: errors only; clients opt into warnings and info with set_level
        level: Level::Error,
        authed,
        rate: RateLimit::new(rate, burst, 0.0),
        dropped: 0,
        last_rate_warning: None,
        subs: HashMap::new(),
        closing: false,
    };
    while let Some(m) = stream.next().await {
        match m {
            Ok(Message::Text(t)) => c.handle(t.as_str(), t0),
            Ok(Message::Binary(_)) => {
                c.status(Level::Error, "binary frames are not supported", &None)
            }
            Ok(Message::Close(_)) => break,
            Ok(_) => {}
            Err(e) => {
                tracing::warn!(conn = id, error = %e, "connection error (oversized or broken frame)");
                break;
            }
        }
        if c.closing {
            let _ = c.out.send(Message::Close(None)).await;
            break;
        }
    }
    for (_, t) in c.subs.drain() {
        t.abort();
    }
    hub.disconnect(id);
    drop(c);
    let _ = tokio::time::timeout(Duration::from_secs(1), writer).await;
    tracing::info!(conn = id, "disconnected");
}
