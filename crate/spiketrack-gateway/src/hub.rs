//! The gateway's shared state and its loops: one commanding client at a time, the watchdog, the
//! latched e-stop, the safety limiter in front of the backend, and the outgoing topics.
use crate::msgs::{now_stamp, Twist};
use crate::robot::Backend;
use crate::safety::{Limiter, Limits};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::sync::broadcast;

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
    /// `auth` op) before any other op; `None` = no authentication.
    pub token: Option<String>,
    /// Allowed `Origin` headers (globs); requests without an Origin (non-browser clients) pass.
    pub allow_origins: Vec<String>,
    /// Topics and services clients may use (globs).
    pub allow_topics: Vec<String>,
    /// Largest websocket message, bytes; larger ones close the connection.
    pub max_message_bytes: usize,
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
    /// Outgoing messages buffered per connection before they are dropped.
    pub outbox: usize,
    /// Serve this folder over HTTP on the same port (the web shell).
    pub web_dir: Option<PathBuf>,
}

impl Default for GatewayConfig {
    fn default() -> Self {
        GatewayConfig {
            bind: ([127, 0, 0, 1], 9090).into(),
            token: None,
            allow_origins: vec![
                "http://localhost".into(),
                "http://localhost:*".into(),
                "http://127.0.0.1".into(),
                "http://127.0.0.1:*".into(),
            ],
            allow_topics: vec!["/cmd_vel".into(), "/odom".into(), "/gateway/*".into()],
            max_message_bytes: 1 << 20,
            rate_limit: (200.0, 400.0),
            watchdog: Duration::from_millis(500),
            limits: Limits::default(),
            control_hz: 50.0,
            odom_hz: 20.0,
            status_hz: 2.0,
            outbox: 1024,
            web_dir: None,
        }
    }
}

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
}

struct State {
    backend: Box<dyn Backend>,
    limiter: Limiter,
    commander: Option<u64>,
    last_cmd: Option<(Instant, Twist)>,
    estop: bool,
    output: Twist,
    last_stop: Option<(StopReason, Instant)>,
    connections: u64,
    commands: u64,
    rejected: u64,
}

/// The shared state.
pub struct Hub {
    /// The configuration it runs with.
    pub config: GatewayConfig,
    state: Mutex<State>,
    /// Outbound topics carry finished rosbridge `publish` frames, serialised once for all subscribers.
    odom: broadcast::Sender<Arc<str>>,
    status: broadcast::Sender<Arc<str>>,
    started: Instant,
}

impl Hub {
    /// A hub driving `backend` (its loops start with [`Hub::spawn_loops`]).
    pub fn new(config: GatewayConfig, backend: Box<dyn Backend>) -> Arc<Hub> {
        let limiter = Limiter::new(config.limits);
        Arc::new(Hub {
            config,
            state: Mutex::new(State {
                backend,
                limiter,
                commander: None,
                last_cmd: None,
                estop: false,
                output: Twist::default(),
                last_stop: None,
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
        match s.commander {
            Some(c) if c != conn => {
                s.rejected += 1;
                return Err(CommandError::Busy(c));
            }
            _ => {}
        }
        if s.commander.is_none() {
            tracing::info!(conn, "commander acquired");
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
        tracing::warn!(reason = ?reason, "robot stopped");
        let _ = self.status.send(status_frame(&self.status_of(s)));
    }

    /// Connection `conn` is gone: if it was commanding, the robot stops now.
    pub fn disconnect(&self, conn: u64) {
        let mut s = self.lock();
        if s.commander == Some(conn) {
            self.stop(&mut s, StopReason::Disconnect);
        }
    }

    /// Engages (latched) or releases the e-stop.
    pub fn set_estop(&self, engaged: bool) {
        let mut s = self.lock();
        if engaged {
            s.estop = true;
            self.stop(&mut s, StopReason::EStop);
        } else if s.estop {
            s.estop = false;
            tracing::warn!("e-stop released");
            let _ = self.status.send(status_frame(&self.status_of(&s)));
        }
    }

    /// The velocity last sent to the backend.
    pub fn output(&self) -> Twist {
        self.lock().output
    }

    /// Why and when the robot was last stopped.
    pub fn last_stop(&self) -> Option<(StopReason, Instant)> {
        self.lock().last_stop
    }

    /// The backend's odometry.
    pub fn odometry(&self) -> Option<crate::msgs::Odom> {
        self.lock().backend.odometry()
    }

    fn status_of(&self, s: &State) -> Value {
        json!({
            "backend": s.backend.name(),
            "estop": s.estop,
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
    pub fn subscribe(&self, topic: &str) -> Option<broadcast::Receiver<Arc<str>>> {
        match topic {
            t if t == ODOM.0 => Some(self.odom.subscribe()),
            t if t == STATUS_TOPIC.0 => Some(self.status.subscribe()),
            _ => None,
        }
    }

    /// One control step: the watchdog, then the limiter, then the backend.
    pub fn control_step(&self, dt: f64) {
        let mut s = self.lock();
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
                if let Some(o) = h.odometry() {
                    let mut o = o;
                    o.stamp = now_stamp();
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
        vec![control, odom, status]
    }
}

/// A rosbridge `publish` of `msg` on `topic`, as the text every subscriber receives.
fn publish_frame(topic: &str, msg: Value) -> Arc<str> {
    crate::protocol::publish(topic, msg).to_string().into()
}

/// The status JSON as the `std_msgs/String` that `/gateway/status` subscribers get.
fn status_frame(v: &Value) -> Arc<str> {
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

    #[test]
    fn estop_latches_until_released_and_watchdog_fires() {
        let h = hub();
        let a = h.connect();
        h.command(a, GO).unwrap();
        h.control_step(0.02);
        h.set_estop(true);
        assert!(h.output().is_zero());
        assert!(matches!(h.command(a, GO), Err(CommandError::EStopped(_))));
        h.control_step(0.02);
        assert!(h.output().is_zero());
        h.set_estop(false);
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
