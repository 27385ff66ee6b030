//! The gateway's shared state and its loops: one commanding client at a time, the watchdog, the
//! latched e-stop, the safety limiter in front of the backend, and the outgoing topics.
use crate::admission::{check_token, Admission, AuthThrottle, TokenError};
use crate::msgs::{now_stamp, Twist};
use crate::origin::{OriginPattern, PatternError};
use crate::robot::Backend;
use crate::safety::{Limiter, Limits};
use crate::secret::Secret;
use crate::web::{WebRoot, WebRootError};
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
// tokio's clock (the system's, or a test's paused one: the closed loops run in lockstep with it)
use tokio::sync::broadcast;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Utf8Bytes;

/// Inbound topics (clients publish): name and type.
pub const CMD_VEL: (&str, &str) = ("/cmd_vel", "geometry_msgs/Twist");
/// E-stop topic: `std_msgs/Bool`, `true` engages (release with the service).
pub const ESTOP_TOPIC: (&str, &str) = ("/gateway/estop", "std_msgs/Bool");
/// Outbound topics (clients subscribe).
pub const ODOM: (&str, &str) = ("/odom", "nav_msgs/Odometry");
/// The gateway's state as JSON in a `std_msgs/String`.
pub const STATUS_TOPIC: (&str, &str) = ("/gateway/status", "std_msgs/String");
/// `std_srvs/SetBool`: `data: true` engages the e-stop, `false` releases it.
pub const ESTOP_SERVICE: &str = "/gateway/estop";
/// `std_srvs/Trigger`: the state as JSON in `message`.
pub const STATUS_SERVICE: &str = "/gateway/get_status";

/// Everything the gateway can be told; the defaults are the safe ones.
#[derive(Debug, Clone)]
pub struct GatewayConfig {
    /// Where to listen (default 127.0.0.1:9090, rosbridge's port, loopback only).
    pub bind: std::net::SocketAddr,
    /// Token every connection must present (query `?token=`, `Authorization: Bearer`, or a first
    /// `auth` op) before any other op; `None` = no authentication. At least
    /// [`crate::admission::MIN_TOKEN_LEN`] characters: an empty or short token is refused.
    pub token: Option<Secret>,
    /// Allowed browser origins: `scheme://host[:port]` or `scheme://host:*` (parsed and compared
    /// as scheme, host and port; see [`crate::origin`]). Requests without an `Origin` header
    /// (non-browser clients) pass; several `Origin` headers, or one that is not UTF-8 or not an
    /// origin, are refused.
    pub allow_origins: Vec<String>,
    /// Topics and services clients may use (globs).
    pub allow_topics: Vec<String>,
    /// Largest websocket message (and frame), bytes; larger ones close the connection with 1009.
    pub max_message_bytes: usize,
    /// Bytes a connection may send in all before it authenticates (its `auth` op fits easily).
    pub max_preauth_bytes: usize,
    /// Bytes of unfinished inbound messages all connections together may hold (beyond the first
    /// [`crate::buffers::FREE_INBOUND`] bytes of each); a read past it closes that connection.
    pub max_buffered_bytes: usize,
    /// Outgoing bytes queued per connection before data is dropped.
    pub max_queued_bytes: usize,
    /// Largest `queue_length` a subscription gets (larger requests are capped).
    pub max_queue_length: usize,
    /// Open connections at most (HTTP and websocket, counted at accept time; also kept below the
    /// process's file limit).
    pub max_connections: usize,
    /// Of those, slots only authenticated websockets may use: unauthenticated connections hold at
    /// most `max_connections - reserved_connections`, and the oldest is closed to make room.
    pub reserved_connections: usize,
    /// An HTTP request's head (also a websocket handshake) must arrive within this.
    pub handshake_timeout: Duration,
    /// A plain HTTP exchange (a static file) must complete within this.
    pub http_timeout: Duration,
    /// A websocket without a token in its handshake must authenticate within this.
    pub auth_timeout: Duration,
    /// A websocket that sends nothing for this long (not even a pong: the gateway pings at a
    /// third of it) is closed; also the longest a write to a client may block.
    pub idle_timeout: Duration,
    /// Failed token attempts per second per client address, and the burst; past it, attempts are
    /// refused without being checked.
    pub auth_failures: (f64, f64),
    /// Failed token attempts per second from all addresses together, and the burst: what bounds a
    /// guesser that has many source addresses (all of 127.0.0.0/8 on loopback). Addresses that
    /// presented the right token recently are exempt (see [`crate::admission::AuthThrottle`]).
    pub auth_failures_global: (f64, f64),
    /// Who may release a latched e-stop.
    pub estop_release: EStopRelease,
    /// Odometry older than this is not published.
    pub odom_timeout: Duration,
    /// Messages per second per connection (token bucket), and the burst.
    pub rate_limit: (f64, f64),
    /// No command for this long (or the commander gone) -> zero velocity.
    pub watchdog: Duration,
    /// Velocity and acceleration limits.
    pub limits: Limits,
    /// Control loop rate, Hz.
    pub control_hz: f64,
    /// Odometry publish rate, Hz.
    pub odom_hz: f64,
    /// Status publish rate, Hz (also on every change).
    pub status_hz: f64,
    /// Serve this folder over HTTP on the same port (the web shell): it must hold an `index.html`
    /// and be neither `/` nor a system folder.
    pub web_dir: Option<PathBuf>,
}

/// Why a configuration is refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The token is empty, short or unusable.
    #[error("--token: {0}")]
    Token(#[from] TokenError),
    /// An origin pattern does not parse.
    #[error("--allow-origin: {0}")]
    Origin(#[from] PatternError),
    /// The web folder is missing, not a folder, a system folder, or has no `index.html`.
    #[error(transparent)]
    Web(#[from] WebRootError),
    /// A limit out of range.
    #[error("{0}")]
    Value(String),
}

/// A configuration's checked, parsed parts.
#[derive(Debug, Clone)]
pub struct Checked {
    /// The origin allow-list.
    pub origins: Vec<OriginPattern>,
    /// The web folder.
    pub web: Option<WebRoot>,
}

impl GatewayConfig {
    /// Checks the token, the origin patterns, the web folder and the limits.
    pub fn check(&self) -> Result<Checked, ConfigError> {
        if let Some(t) = &self.token {
            check_token(t.expose())?;
        }
        let origins = self
            .allow_origins
            .iter()
            .map(|p| OriginPattern::parse(p))
            .collect::<Result<Vec<_>, _>>()?;
        let web = self.web_dir.as_deref().map(WebRoot::new).transpose()?;
        let bad = |what: &str| Err(ConfigError::Value(what.to_string()));
        if self.max_connections < 2 || self.reserved_connections >= self.max_connections {
            return bad("--max-connections must be at least 2 and above --reserved-connections");
        }
        if self.max_message_bytes < 1024 {
            return bad("--max-message-bytes must be at least 1024");
        }
        if self.max_queued_bytes < self.max_message_bytes.min(64 << 10) {
            return bad("--max-queued-bytes must hold at least one message (64 KiB)");
        }
        for (n, d) in [
            ("--handshake-timeout-ms", self.handshake_timeout),
            ("--http-timeout-ms", self.http_timeout),
            ("--auth-timeout-ms", self.auth_timeout),
            ("--idle-timeout-ms", self.idle_timeout),
            ("--odom-timeout-ms", self.odom_timeout),
        ] {
            if d.is_zero() {
                return Err(ConfigError::Value(format!("{n} must be above 0")));
            }
        }
        Ok(Checked { origins, web })
    }
}

impl Default for GatewayConfig {
    fn default() -> Self {
        GatewayConfig {
            bind: ([127, 0, 0, 1], 9090).into(),
            token: None,
            allow_origins: crate::origin::default_patterns(),
            allow_topics: vec!["/cmd_vel".into(), "/odom".into(), "/gateway/*".into()],
            max_message_bytes: 64 << 10,
            max_preauth_bytes: 16 << 10,
            max_buffered_bytes: 16 << 20,
            max_queued_bytes: 256 << 10,
            max_queue_length: 100,
            max_connections: 256,
            reserved_connections: 16,
            handshake_timeout: Duration::from_secs(5),
            http_timeout: Duration::from_secs(30),
            auth_timeout: Duration::from_secs(5),
            idle_timeout: Duration::from_secs(30),
            auth_failures: (1.0, 10.0),
            auth_failures_global: (5.0, 20.0),
            estop_release: EStopRelease::Owner,
            odom_timeout: Duration::from_millis(500),
            rate_limit: (200.0, 400.0),
            watchdog: Duration::from_millis(500),
            limits: Limits::default(),
            control_hz: 50.0,
            odom_hz: 20.0,
            status_hz: 2.0,
            web_dir: None,
        }
    }
}

/// Who may release a latched e-stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EStopRelease {
    /// Every connection that engaged it must release it (lockout, as each worker's own padlock):
    /// another client's release is refused while any of them is connected; once all of them have
    /// closed, any client may release it.
    #[default]
    Owner,
    /// Any authenticated client may release it.
    Any,
}

/// A release the e-stop policy refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the e-stop is held by connection(s) {0:?}: only they can release it (any client can once they have all closed)")]
pub struct EStopHeld(pub Vec<u64>);

/// Why a command was not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// The e-stop is latched.
    #[error("e-stop engaged: command ignored until it is released ({0} service)")]
    EStopped(&'static str),
    /// Another client commands the robot.
    #[error(
        "another client (connection {0}) is commanding the robot; this connection is read-only"
    )]
    Busy(u64),
    /// The robot is unreachable (a remote robot's link is down). Says what was last written to the
    /// robot, never more: `Some(seconds ago)` a zero, `None` no zero yet.
    #[error("the robot link is down: command ignored; {}", match .0 {
        Some(s) => format!("the last command written to the robot was zero ({s:.1} s ago)"),
        None => "no zero has been written to the robot yet: it is the first thing written when the link is back".to_string(),
    })]
    LinkDown(Option<f64>),
}

impl CommandError {
    /// A short stable name (refusal notices are rate-limited per reason).
    pub fn reason(&self) -> &'static str {
        match self {
            CommandError::EStopped(_) => "estop",
            CommandError::Busy(_) => "busy",
            CommandError::LinkDown(_) => "link_down",
        }
    }
}

/// Why the robot was last stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// No command within the watchdog period.
    Watchdog,
    /// The commanding client disconnected.
    Disconnect,
    /// The e-stop was engaged.
    EStop,
    /// The backend's link to the robot went down.
    LinkDown,
    /// The commanding client sent a `/cmd_vel` message the gateway refused (unreadable, repeated
    /// keys, not finite numbers): its intent is unknown, so the robot does not keep moving on the
    /// previous command.
    InvalidCommand,
}

struct State {
    backend: Box<dyn Backend>,
    limiter: Limiter,
    commander: Option<u64>,
    last_cmd: Option<(Instant, Twist)>,
    estop: bool,
    /// The connections that engaged the e-stop and are still connected ([`EStopRelease::Owner`]).
    estop_holders: BTreeSet<u64>,
    output: Twist,
    last_stop: Option<(StopReason, Instant)>,
    link_up: bool,
    connections: u64,
    commands: u64,
    rejected: u64,
}

/// The shared state.
pub struct Hub {
    /// The configuration it runs with.
    pub config: GatewayConfig,
    state: Mutex<State>,
    /// Outbound topics carry finished rosbridge `publish` frames, serialised once for all
    /// subscribers (cheap to clone: one buffer shared by all).
    odom: broadcast::Sender<Utf8Bytes>,
    status: broadcast::Sender<Utf8Bytes>,
    started: Instant,
    /// The connection cap.
    pub admission: Arc<Admission>,
    /// Failed token attempts per address.
    pub auth_throttle: AuthThrottle,
    /// Bytes of unfinished inbound messages charged to the shared budget, all connections.
    pub buffered_bytes: Arc<AtomicUsize>,
    /// Outgoing bytes queued, all connections.
    pub queued_bytes: Arc<AtomicUsize>,
    /// Connections closed since start (memory is given back after closes).
    pub closed: AtomicUsize,
}

impl Hub {
    /// A hub driving `backend` (its loops start with [`Hub::spawn_loops`]).
    pub fn new(config: GatewayConfig, backend: Box<dyn Backend>) -> Arc<Hub> {
        let limiter = Limiter::new(config.limits);
        let admission = Admission::new(config.max_connections, config.reserved_connections);
        let auth_throttle = AuthThrottle::new(config.auth_failures, config.auth_failures_global);
        Arc::new(Hub {
            admission,
            auth_throttle,
            buffered_bytes: Arc::new(AtomicUsize::new(0)),
            queued_bytes: Arc::new(AtomicUsize::new(0)),
            closed: AtomicUsize::new(0),
            config,
            state: Mutex::new(State {
                backend,
                limiter,
                commander: None,
                last_cmd: None,
                estop: false,
                estop_holders: BTreeSet::new(),
                output: Twist::default(),
                last_stop: None,
                link_up: true,
                connections: 0,
                commands: 0,
                rejected: 0,
            }),
            odom: broadcast::channel(64).0,
            status: broadcast::channel(16).0,
            started: Instant::now(),
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A poisoned lock only means a panic elsewhere; the state itself stays consistent.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A new connection's number.
    pub fn connect(&self) -> u64 {
        let mut s = self.lock();
        s.connections += 1;
        s.connections
    }

    /// A command from connection `conn` (already validated).
    pub fn command(&self, conn: u64, t: Twist) -> Result<(), CommandError> {
        let mut s = self.lock();
        if s.estop {
            s.rejected += 1;
            return Err(CommandError::EStopped(ESTOP_SERVICE));
        }
        if !s.link_up || !s.backend.link_up() {
            s.rejected += 1;
            let zero = s
                .backend
                .delivery()
                .and_then(|d| *d.borrow())
                .filter(|d| d.twist.is_zero())
                .map(|d| d.at.elapsed().as_secs_f64());
            return Err(CommandError::LinkDown(zero));
        }
        match s.commander {
            Some(c) if c != conn => {
                s.rejected += 1;
                return Err(CommandError::Busy(c));
            }
            _ => {}
        }
        if s.commander.is_none() {
            crate::log_limited!("commander", info, conn, "commander acquired");
        }
        s.commander = Some(conn);
        s.last_cmd = Some((Instant::now(), t));
        s.commands += 1;
        Ok(())
    }

    fn stop(&self, s: &mut State, reason: StopReason) {
        s.output = s.limiter.stop();
        s.backend.command(s.output, 0.0);
        s.last_cmd = None;
        s.commander = None;
        s.last_stop = Some((reason, Instant::now()));
        crate::log_limited!("robot-stopped", warn, reason = ?reason, "robot stopped");
        let _ = self.status.send(status_frame(&self.status_of(s)));
    }

    /// Connection `conn` is gone: if it was commanding, the robot stops now; it no longer holds the
    /// e-stop (which stays latched).
    pub fn disconnect(&self, conn: u64) {
        let mut s = self.lock();
        s.estop_holders.remove(&conn);
        if s.commander == Some(conn) {
            self.stop(&mut s, StopReason::Disconnect);
        }
    }

    /// The commanding client's `/cmd_vel` message was refused: if `conn` commands, the robot stops
    /// (its intent is unknown; it must not keep moving on the previous command).
    pub fn invalid_command(&self, conn: u64) {
        let mut s = self.lock();
        s.rejected += 1;
        if s.commander == Some(conn) {
            self.stop(&mut s, StopReason::InvalidCommand);
        }
    }

    /// Engages the e-stop (latched), on behalf of connection `by` if any (it then holds it).
    pub fn engage_estop(&self, by: Option<u64>) {
        let mut s = self.lock();
        if let Some(c) = by {
            s.estop_holders.insert(c);
        }
        if s.estop && s.output.is_zero() && s.commander.is_none() {
            return; // already stopped: no new stop, status or log line for a repeat
        }
        s.estop = true;
        self.stop(&mut s, StopReason::EStop);
    }

    /// Releases the e-stop for connection `by`, as [`GatewayConfig::estop_release`] allows. With
    /// [`EStopRelease::Owner`], `by` gives up its own hold, and the e-stop is released only when no
    /// other connected client holds it.
    pub fn release_estop(&self, by: u64) -> Result<(), EStopHeld> {
        let mut s = self.lock();
        if !s.estop {
            return Ok(());
        }
        if self.config.estop_release == EStopRelease::Owner {
            s.estop_holders.remove(&by);
            if !s.estop_holders.is_empty() {
                return Err(EStopHeld(s.estop_holders.iter().copied().collect()));
            }
        }
        s.estop = false;
        s.estop_holders.clear();
        crate::log_limited!("estop-released", warn, conn = by, "e-stop released");
        let _ = self.status.send(status_frame(&self.status_of(&s)));
        Ok(())
    }

    /// Whether the e-stop is engaged.
    pub fn estop_engaged(&self) -> bool {
        self.lock().estop
    }

    /// The velocity last sent to the backend.
    pub fn output(&self) -> Twist {
        self.lock().output
    }

    /// Why and when the robot was last stopped.
    pub fn last_stop(&self) -> Option<(StopReason, Instant)> {
        self.lock().last_stop
    }

    /// The backend's odometry, if current (not older than `odom_timeout`).
    pub fn odometry(&self) -> Option<crate::msgs::Odom> {
        let o = self.lock().backend.odometry()?;
        (now_stamp() - o.stamp <= self.config.odom_timeout.as_secs_f64()).then_some(o)
    }

    /// Whether the backend reaches the robot (as the control loop last saw it).
    pub fn link_up(&self) -> bool {
        self.lock().link_up
    }

    /// Engages the e-stop (a zero command) and, for a backend that sends asynchronously, waits at
    /// most `wait` until a zero has been written to the robot. Returns whether it was (always
    /// `true` for a backend that applies commands at once).
    pub async fn stop_for_shutdown(&self, wait: Duration) -> bool {
        // the backend stamps its deliveries with the system clock
        let since = std::time::Instant::now();
        self.engage_estop(None);
        let mut rx = {
            let mut s = self.lock();
            let out = s.limiter.stop();
            s.output = out;
            s.backend.command(out, 0.0);
            // written whatever the link's state (a held-back link, or one that reconnects first)
            s.backend.write_now();
            match s.backend.delivery() {
                Some(rx) => rx,
                None => return true,
            }
        };
        let sent = |d: &Option<crate::robot::Delivered>| {
            d.is_some_and(|d| d.at >= since && d.twist.is_zero())
        };
        let ok = matches!(
            tokio::time::timeout(wait, rx.wait_for(sent)).await,
            Ok(Ok(_))
        );
        ok
    }

    fn status_of(&self, s: &State) -> Value {
        let odom_age = s
            .backend
            .odometry()
            .map(|o| (now_stamp() - o.stamp).max(0.0));
        json!({
            "backend": s.backend.name(),
            "backend_link": if s.link_up { "up" } else { "down" },
            "odom_age_s": odom_age,
            "connections": self.admission.counts(),
            "queued_bytes": self.queued_bytes.load(Ordering::Acquire),
            "buffered_bytes": self.buffered_bytes.load(Ordering::Acquire),
            "estop": s.estop,
            "estop_held_by": s.estop_holders,
            "robot_last_written": s.backend.delivery().and_then(|d| *d.borrow()).map(|d| json!({
                "linear_x": d.twist.linear_x, "angular_z": d.twist.angular_z,
                "seconds_ago": d.at.elapsed().as_secs_f64()})),
            "commander": s.commander,
            "output": {"linear_x": s.output.linear_x, "angular_z": s.output.angular_z},
            "last_stop": s.last_stop.map(|(r, t)| json!({"reason": r, "seconds_ago": t.elapsed().as_secs_f64()})),
            "commands": s.commands,
            "rejected": s.rejected,
            "uptime_s": self.started.elapsed().as_secs_f64(),
        })
    }

    /// The state as JSON.
    pub fn status_json(&self) -> Value {
        let s = self.lock();
        self.status_of(&s)
    }

    /// Receivers of an outbound topic's `publish` frames (`None`: not an outbound topic).
    pub fn subscribe(&self, topic: &str) -> Option<broadcast::Receiver<Utf8Bytes>> {
        match topic {
            t if t == ODOM.0 => Some(self.odom.subscribe()),
            t if t == STATUS_TOPIC.0 => Some(self.status.subscribe()),
            _ => None,
        }
    }

    /// One control step: the link, the watchdog, then the limiter, then the backend.
    pub fn control_step(&self, dt: f64) {
        let mut s = self.lock();
        let up = s.backend.link_up();
        if up != s.link_up {
            s.link_up = up;
            if up {
                crate::log_limited!("link-up", info, backend = %s.backend.name(), "robot link up");
                let _ = self.status.send(status_frame(&self.status_of(&s)));
            } else {
                crate::log_limited!("link-down", error, backend = %s.backend.name(), "robot link down: stopped");
                self.stop(&mut s, StopReason::LinkDown);
                return;
            }
        }
        if !up {
            s.output = s.limiter.stop();
            let out = s.output;
            s.backend.command(out, dt);
            return;
        }
        let stale = s
            .last_cmd
            .is_some_and(|(t, _)| t.elapsed() > self.config.watchdog);
        if stale {
            self.stop(&mut s, StopReason::Watchdog);
            return;
        }
        let want = match (s.estop, s.last_cmd) {
            (false, Some((_, t))) => t,
            _ => Twist::default(),
        };
        s.output = s.limiter.step(want, dt);
        let out = s.output;
        s.backend.command(out, dt);
    }

    /// Starts the control, odometry and status loops on the current tokio runtime.
    pub fn spawn_loops(self: &Arc<Hub>) -> Vec<tokio::task::JoinHandle<()>> {
        let period = |hz: f64| Duration::from_secs_f64(1.0 / hz.max(0.1));
        let h = self.clone();
        let control = tokio::spawn(async move {
            let p = period(h.config.control_hz);
            let mut tick = tokio::time::interval(p);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut last = Instant::now();
            loop {
                tick.tick().await;
                let now = Instant::now();
                h.control_step((now - last).as_secs_f64().min(0.2));
                last = now;
            }
        });
        let h = self.clone();
        let odom = tokio::spawn(async move {
            let mut tick = tokio::time::interval(period(h.config.odom_hz));
            loop {
                tick.tick().await;
                // only current odometry, with the stamp of when it was measured or received:
                // never a frozen pose re-stamped as fresh
                if let Some(o) = h.odometry() {
                    let _ = h.odom.send(publish_frame(ODOM.0, o.to_json()));
                }
            }
        });
        let h = self.clone();
        let status = tokio::spawn(async move {
            let mut tick = tokio::time::interval(period(h.config.status_hz));
            loop {
                tick.tick().await;
                let _ = h.status.send(status_frame(&h.status_json()));
            }
        });
        let h = self.clone();
        let housekeeping = tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            let mut closed = 0;
            loop {
                tick.tick().await;
                crate::logs::summarise();
                // what closed connections freed goes back to the system, not only to the allocator
                let now = h.closed.load(Ordering::Acquire);
                if now != closed {
                    closed = now;
                    crate::buffers::return_free_memory();
                }
            }
        });
        vec![control, odom, status, housekeeping]
    }
}

/// A rosbridge `publish` of `msg` on `topic`, as the text every subscriber receives.
fn publish_frame(topic: &str, msg: Value) -> Utf8Bytes {
    crate::protocol::publish(topic, msg).to_string().into()
}

/// The status JSON as the `std_msgs/String` that `/gateway/status` subscribers get.
fn status_frame(v: &Value) -> Utf8Bytes {
    publish_frame(STATUS_TOPIC.0, json!({"data": v.to_string()}))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{SimLimits, SimRobot};

    fn hub() -> Arc<Hub> {
        Hub::new(
            GatewayConfig::default(),
            Box::new(SimRobot::new(SimLimits::default())),
        )
    }

    const GO: Twist = Twist {
        linear_x: 0.4,
        linear_y: 0.0,
        angular_z: 0.0,
    };

    #[test]
    fn one_commander_and_disconnect_stops() {
        let h = hub();
        let (a, b) = (h.connect(), h.connect());
        h.command(a, GO).unwrap();
        assert_eq!(h.command(b, GO), Err(CommandError::Busy(a)));
        for _ in 0..50 {
            h.control_step(0.02);
        }
        assert!((h.output().linear_x - 0.4).abs() < 1e-9);
        h.disconnect(b); // not the commander: nothing happens
        assert!(h.output().linear_x > 0.0);
        h.disconnect(a);
        assert!(h.output().is_zero());
        assert_eq!(h.last_stop().unwrap().0, StopReason::Disconnect);
        h.command(b, GO).unwrap(); // the next client may take over
    }

    /// A remote robot whose link and odometry age the test sets.
    struct Remote {
        up: Arc<std::sync::atomic::AtomicBool>,
        last: Arc<Mutex<Twist>>,
        odom_age: f64,
    }

    impl Backend for Remote {
        fn command(&mut self, cmd: Twist, _dt: f64) {
            *self.last.lock().unwrap() = cmd;
        }
        fn odometry(&self) -> Option<crate::msgs::Odom> {
            Some(crate::msgs::Odom {
                stamp: now_stamp() - self.odom_age,
                ..Default::default()
            })
        }
        fn name(&self) -> String {
            "remote".into()
        }
        fn link_up(&self) -> bool {
            self.up.load(std::sync::atomic::Ordering::Acquire)
        }
    }

    #[test]
    fn a_link_down_stops_and_refuses_until_it_is_back() {
        let up = Arc::new(std::sync::atomic::AtomicBool::new(true));
        let last = Arc::new(Mutex::new(Twist::default()));
        let h = Hub::new(
            GatewayConfig::default(),
            Box::new(Remote {
                up: up.clone(),
                last: last.clone(),
                odom_age: 0.0,
            }),
        );
        let a = h.connect();
        h.command(a, GO).unwrap();
        for _ in 0..50 {
            h.control_step(0.02);
        }
        assert!(last.lock().unwrap().linear_x > 0.3);
        up.store(false, std::sync::atomic::Ordering::Release);
        h.control_step(0.02);
        assert!(last.lock().unwrap().is_zero() && h.output().is_zero());
        assert_eq!(h.last_stop().unwrap().0, StopReason::LinkDown);
        assert_eq!(h.status_json()["backend_link"], "down");
        assert!(matches!(h.command(a, GO), Err(CommandError::LinkDown(_))));
        up.store(true, std::sync::atomic::Ordering::Release);
        h.control_step(0.02);
        assert!(last.lock().unwrap().is_zero(), "nothing resumes by itself");
        h.command(a, GO).unwrap();
        h.control_step(0.02);
        let v = last.lock().unwrap().linear_x;
        assert!(v > 0.0 && v < 0.05, "ramps up from zero: {v}");
    }

    #[test]
    fn stale_odometry_is_not_reported() {
        let mk = |age| {
            Hub::new(
                GatewayConfig::default(),
                Box::new(Remote {
                    up: Arc::new(std::sync::atomic::AtomicBool::new(true)),
                    last: Arc::new(Mutex::new(Twist::default())),
                    odom_age: age,
                }),
            )
        };
        assert!(mk(0.1).odometry().is_some());
        assert!(mk(0.6).odometry().is_none());
    }

    #[test]
    fn every_holder_must_release_the_estop_or_be_gone() {
        let h = hub();
        let (a, b, c) = (h.connect(), h.connect(), h.connect());
        h.engage_estop(Some(a));
        h.engage_estop(Some(b));
        assert_eq!(h.release_estop(c), Err(EStopHeld(vec![a, b])));
        assert_eq!(h.release_estop(a), Err(EStopHeld(vec![b])));
        assert!(h.estop_engaged());
        h.disconnect(b);
        assert!(h.estop_engaged(), "a holder leaving does not release it");
        h.release_estop(c).unwrap();
        assert!(!h.estop_engaged());
        let any = Hub::new(
            GatewayConfig {
                estop_release: EStopRelease::Any,
                ..GatewayConfig::default()
            },
            Box::new(SimRobot::new(SimLimits::default())),
        );
        any.engage_estop(Some(a));
        any.release_estop(b).unwrap();
        assert!(!any.estop_engaged());
    }

    #[test]
    fn estop_latches_until_released_and_watchdog_fires() {
        let h = hub();
        let a = h.connect();
        h.command(a, GO).unwrap();
        h.control_step(0.02);
        h.engage_estop(Some(a));
        assert!(h.output().is_zero());
        assert!(matches!(h.command(a, GO), Err(CommandError::EStopped(_))));
        h.control_step(0.02);
        assert!(h.output().is_zero());
        h.release_estop(a).unwrap();
        h.command(a, GO).unwrap();
        h.control_step(0.02);
        assert!(h.output().linear_x > 0.0);
        std::thread::sleep(Duration::from_millis(520));
        h.control_step(0.02);
        assert!(h.output().is_zero());
        assert_eq!(h.last_stop().unwrap().0, StopReason::Watchdog);
        assert_eq!(h.status_json()["commander"], Value::Null);
    }
}
