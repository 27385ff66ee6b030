//! A real robot's rosbridge_server as the backend: the gateway connects as a client, advertises
//! `/cmd_vel`, publishes the safe command at a fixed rate, and reads `/odom` back.
//!
//! The link is watched: the gateway pings the robot's rosbridge every `ping_interval`; with
//! nothing received (pong, odometry, anything) for `suspect_after` it stops writing commands (a
//! frozen peer would otherwise find a backlog of them in its socket when it resumes), and after
//! `link_timeout` it declares the link down, closes it and reconnects. A handshake that does not
//! complete within `handshake_timeout` is abandoned and retried. While the link is down
//! [`Backend::link_up`] is false (the hub stops and refuses commands), odometry is not reported
//! (none older than `odom_timeout` ever is), and nothing is queued: after a reconnect the first
//! command sent is the current one, which is zero after the hub has stopped the robot.
use crate::msgs::{now_stamp, Odom, Twist};
use crate::robot::{Backend, Delivered};
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::{self, Message};

/// The upstream link's rates and timeouts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpstreamConfig {
    /// `/cmd_vel` publish rate upstream, Hz (default 20).
    pub rate_hz: f64,
    /// Websocket ping period (default 250 ms).
    pub ping_interval: Duration,
    /// Nothing received for this long: commands are held back, not written (default 600 ms).
    pub suspect_after: Duration,
    /// Nothing received for this long: the link is down (default 1.5 s).
    pub link_timeout: Duration,
    /// TCP connect plus websocket handshake at most (default 3 s).
    pub handshake_timeout: Duration,
    /// Odometry older than this is not reported (default 500 ms).
    pub odom_timeout: Duration,
}

impl Default for UpstreamConfig {
    fn default() -> Self {
        UpstreamConfig {
            rate_hz: 20.0,
            ping_interval: Duration::from_millis(250),
            suspect_after: Duration::from_millis(600),
            link_timeout: Duration::from_millis(1500),
            handshake_timeout: Duration::from_secs(3),
            odom_timeout: Duration::from_millis(500),
        }
    }
}

/// Why the link went down.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The websocket failed.
    #[error(transparent)]
    Ws(#[from] tungstenite::Error),
    /// The connect or handshake did not complete in time.
    #[error("no websocket handshake within {0:?}")]
    HandshakeTimeout(Duration),
    /// Nothing received (not even a pong) for too long.
    #[error("nothing received for {0:?} (robot rosbridge frozen or unreachable)")]
    Silent(Duration),
    /// A write did not complete in time.
    #[error("a write took longer than {0:?}")]
    WriteTimeout(Duration),
    /// The robot closed the link.
    #[error("closed by the robot")]
    Closed,
}

/// The upstream backend: the latest command goes out through a watch channel.
pub struct Upstream {
    url: String,
    config: UpstreamConfig,
    cmd: watch::Sender<Twist>,
    odom: watch::Receiver<Option<(Odom, Instant)>>,
    up: Arc<AtomicBool>,
    delivered: watch::Receiver<Option<Delivered>>,
    task: tokio::task::JoinHandle<()>,
}

impl Upstream {
    /// [`Upstream::spawn_with`] with the default timeouts and `rate_hz`.
    pub fn spawn(url: &str, rate_hz: f64) -> Upstream {
        Upstream::spawn_with(
            url,
            UpstreamConfig {
                rate_hz,
                ..UpstreamConfig::default()
            },
        )
    }

    /// Connects (and keeps reconnecting, 0.5 s to 5 s back-off) to `url`, e.g. `ws://robot:9090`.
    /// Must be called inside a tokio runtime.
    pub fn spawn_with(url: &str, config: UpstreamConfig) -> Upstream {
        let (cmd_tx, cmd_rx) = watch::channel(Twist::default());
        let (odom_tx, odom_rx) = watch::channel(None);
        let (del_tx, del_rx) = watch::channel(None);
        let up = Arc::new(AtomicBool::new(false));
        let u = url.to_string();
        let up2 = up.clone();
        let task = tokio::spawn(async move {
            let mut backoff = Duration::from_millis(500);
            loop {
                let r = link(&u, cmd_rx.clone(), &odom_tx, &del_tx, &up2, &config).await;
                let was_up = up2.swap(false, Ordering::AcqRel);
                let _ = odom_tx.send(None);
                match r {
                    Ok(()) => return, // the backend was dropped
                    Err(e) => tracing::error!(url = %u, error = %e, "upstream rosbridge link down"),
                }
                if was_up {
                    backoff = Duration::from_millis(500);
                }
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        });
        Upstream {
            url: url.to_string(),
            config,
            cmd: cmd_tx,
            odom: odom_rx,
            up,
            delivered: del_rx,
            task,
        }
    }
}

impl Drop for Upstream {
    fn drop(&mut self) {
        self.task.abort();
    }
}

async fn link(
    url: &str,
    mut cmd: watch::Receiver<Twist>,
    odom: &watch::Sender<Option<(Odom, Instant)>>,
    delivered: &watch::Sender<Option<Delivered>>,
    up: &AtomicBool,
    cfg: &UpstreamConfig,
) -> Result<(), LinkError> {
    let (ws, _) =
        tokio::time::timeout(cfg.handshake_timeout, tokio_tungstenite::connect_async(url))
            .await
            .map_err(|_| LinkError::HandshakeTimeout(cfg.handshake_timeout))??;
    let (mut tx, mut rx) = ws.split();
    let write_timeout = cfg.link_timeout;
    macro_rules! write {
        ($m:expr) => {
            match tokio::time::timeout(write_timeout, tx.send($m)).await {
                Ok(r) => r?,
                Err(_) => return Err(LinkError::WriteTimeout(write_timeout)),
            }
        };
    }
    let text = |v: serde_json::Value| Message::Text(v.to_string().into());
    write!(text(
        json!({"op": "advertise", "id": "spiketrack-gateway:advertise", "topic": "/cmd_vel", "type": "geometry_msgs/msg/Twist"})
    ));
    write!(text(
        json!({"op": "subscribe", "id": "spiketrack-gateway:odom", "topic": "/odom", "type": "nav_msgs/msg/Odometry"})
    ));
    tracing::info!(url, "upstream rosbridge connected");
    up.store(true, Ordering::Release);
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.rate_hz.max(1.0)));
    let mut ping = tokio::time::interval(cfg.ping_interval);
    let mut heard = Instant::now();
    let mut held = false;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            r = cmd.changed() => if r.is_err() { return Ok(()) },
            _ = ping.tick() => {
                if heard.elapsed() > cfg.link_timeout {
                    return Err(LinkError::Silent(cfg.link_timeout));
                }
                write!(Message::Ping(Vec::new().into()));
                continue;
            }
            m = rx.next() => {
                match m {
                    Some(Ok(Message::Text(t))) => {
                        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&t) {
                            if v["op"] == "publish" && v["topic"] == "/odom" {
                                if let Some(mut o) = Odom::from_json(&v["msg"]) {
                                    // the time it arrived here, on this machine's clock
                                    o.stamp = now_stamp();
                                    let _ = odom.send(Some((o, Instant::now())));
                                }
                            }
                        }
                    }
                    Some(Ok(Message::Close(_))) | None => return Err(LinkError::Closed),
                    Some(Ok(_)) => {}
                    Some(Err(e)) => return Err(e.into()),
                }
                heard = Instant::now();
                if held {
                    held = false;
                    tracing::info!(url, "upstream rosbridge answers again");
                }
                continue;
            }
        }
        if heard.elapsed() > cfg.suspect_after {
            // drop, don't queue: a frozen peer would replay a backlog when it resumes
            if !held {
                held = true;
                tracing::warn!(
                    url,
                    silent_ms = heard.elapsed().as_millis() as u64,
                    "upstream rosbridge silent: commands held back"
                );
            }
            continue;
        }
        let t = *cmd.borrow_and_update();
        write!(text(
            json!({"op": "publish", "topic": "/cmd_vel", "msg": t.to_json()})
        ));
        let _ = delivered.send(Some(Delivered {
            at: Instant::now(),
            twist: t,
        }));
    }
}

impl Backend for Upstream {
    fn command(&mut self, cmd: Twist, _dt: f64) {
        self.cmd.send_if_modified(|c| {
            let changed = *c != cmd;
            *c = cmd;
            changed
        });
    }

    fn odometry(&self) -> Option<Odom> {
        let b = self.odom.borrow();
        let (o, at) = (*b)?;
        (at.elapsed() <= self.config.odom_timeout).then_some(o)
    }

    fn name(&self) -> String {
        format!("upstream {}", self.url)
    }

    fn link_up(&self) -> bool {
        self.up.load(Ordering::Acquire)
    }

    fn delivery(&self) -> Option<watch::Receiver<Option<Delivered>>> {
        Some(self.delivered.clone())
    }
}
