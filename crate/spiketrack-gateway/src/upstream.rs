//! A real robot's rosbridge_server as the backend: the gateway connects as a client, advertises
//! `/cmd_vel`, publishes the safe command at a fixed rate, and reads `/odom` back.
//!
//! The link is watched: the gateway pings the robot's rosbridge every `ping_interval`; with
//! nothing received (pong, odometry, anything) for `suspect_after` it stops writing commands (a
//! frozen peer would otherwise find a backlog of them in its socket when it resumes), and after
//! `link_timeout` it declares the link down and reconnects at once (a frozen peer's kernel still
//! accepts, so the new handshake completes as soon as it resumes), holding the old socket open a
//! while ([`LINGER_FOR`]) rather than closing it, so that a peer that resumes reads up to the
//! zero. A handshake that does not complete within `handshake_timeout` is abandoned and retried at
//! once; a refused or closed connection is retried with back-off. While the link is down [`Backend::link_up`] is false
//! (the hub stops and refuses commands), odometry is not reported (none older than `odom_timeout`
//! ever is), and nothing is queued.
//!
//! Zeros: a stock rosbridge keeps the last command in force when its client goes, so the robot must
//! never be left reading a non-zero command last. The first publish on every connection is a zero
//! (written with the advertise, before anything else); when the link goes silent the only command
//! written is one zero (a frozen peer that resumes reads its backlog ending in zero, not stale
//! speeds; the backlog's first 600 ms of commands are written before the silence is noticed);
//! [`Backend::write_now`] (shutdown) writes the current command whatever the link's state,
//! reconnecting first if needed. [`Backend::delivery`] reports only what was written.
//!
//! The link has the clients' frame and message limits (`max_message_bytes`): a backend cannot make
//! the gateway buffer more than that. Its URL's credentials never reach a log or the status
//! ([`crate::secret::redact_url`]); a token can instead come in `token`, sent as
//! `Authorization: Bearer`.
use crate::msgs::{now_stamp, Odom, Twist};
use crate::robot::{Backend, Delivered};
use crate::secret::{redact_url, Secret};
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::{self, Message};

/// The upstream link's rates, timeouts, limits and credentials.
#[derive(Debug, Clone, PartialEq)]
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
    /// Largest message and frame read from the robot's rosbridge (default 64 KiB, as for clients);
    /// a larger one closes the link.
    pub max_message_bytes: usize,
    /// Sent as `Authorization: Bearer` in the handshake, if set.
    pub token: Option<Secret>,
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
            max_message_bytes: 64 << 10,
            token: None,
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
    /// The token cannot be sent in a header (control characters).
    #[error("the upstream token cannot be sent as an Authorization header")]
    BadToken,
}

impl LinkError {
    /// A liveness failure (the peer stopped answering, or its kernel accepted and nothing
    /// followed): reconnect at once, since a frozen peer that resumes completes a pending handshake
    /// at once. Other failures (refused, closed, protocol) are retried with back-off.
    fn liveness(&self) -> bool {
        matches!(
            self,
            LinkError::Silent(_) | LinkError::WriteTimeout(_) | LinkError::HandshakeTimeout(_)
        )
    }
}

/// The upstream backend: the latest command goes out through a watch channel.
pub struct Upstream {
    /// The URL with its credentials redacted (for the name, the status and logs).
    shown: String,
    config: UpstreamConfig,
    cmd: watch::Sender<Twist>,
    /// Bumped to have the current command written now, whatever the link's state.
    force: watch::Sender<u64>,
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

    /// Connects (and keeps reconnecting: at once after a liveness failure, else with 0.5 s to 5 s
    /// back-off) to `url`, e.g. `ws://robot:9090`. Must be called inside a tokio runtime.
    pub fn spawn_with(url: &str, config: UpstreamConfig) -> Upstream {
        let (cmd_tx, cmd_rx) = watch::channel(Twist::default());
        let (force_tx, force_rx) = watch::channel(0u64);
        let (odom_tx, odom_rx) = watch::channel(None);
        let (del_tx, del_rx) = watch::channel(None);
        let up = Arc::new(AtomicBool::new(false));
        let u = url.to_string();
        let shown = redact_url(url);
        let up2 = up.clone();
        let cfg = config.clone();
        let shown2 = shown.clone();
        let task = tokio::spawn(async move {
            let mut backoff = Duration::from_millis(500);
            let mut force = force_rx;
            let mut lingering = None;
            loop {
                let r = link(
                    &u,
                    &shown2,
                    cmd_rx.clone(),
                    &mut force,
                    &mut lingering,
                    &odom_tx,
                    &del_tx,
                    &up2,
                    &cfg,
                )
                .await;
                let was_up = up2.swap(false, Ordering::AcqRel);
                let _ = odom_tx.send(None);
                let e = match r {
                    Ok(()) => return, // the backend was dropped
                    Err(e) => e,
                };
                crate::log_limited!("upstream-down", error, url = %shown2, error = %e, "upstream rosbridge link down");
                if was_up {
                    backoff = Duration::from_millis(500);
                }
                if e.liveness() {
                    continue;
                }
                // a shutdown's request to write cuts the back-off short
                tokio::select! {
                    _ = tokio::time::sleep(backoff) => {}
                    r = force.changed() => if r.is_err() { return },
                }
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        });
        Upstream {
            shown,
            config,
            cmd: cmd_tx,
            force: force_tx,
            odom: odom_rx,
            up,
            delivered: del_rx,
            task,
        }
    }
}

/// A lingering link's task, ended when this is dropped.
struct Linger(tokio::task::JoinHandle<()>);

impl Drop for Linger {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// How long a link declared down for silence is held open (see [`linger`]).
pub const LINGER_FOR: Duration = Duration::from_secs(60);

/// Holds a link declared down for silence open instead of closing it, so that a frozen peer that
/// resumes reads its whole backlog, which ends in zero: closed, its replies to our pings would be
/// reset, and a peer whose pong fails stops reading (tungstenite does) before the zero. Once it
/// answers: one more zero, a moment to read what it still sends, then the close.
async fn linger<W, R>(mut tx: W, mut rx: R, zero: Message)
where
    W: futures_util::Sink<Message> + Unpin,
    R: futures_util::Stream<Item = Result<Message, tungstenite::Error>> + Unpin,
{
    let answered = matches!(
        tokio::time::timeout(LINGER_FOR, rx.next()).await,
        Ok(Some(Ok(_)))
    );
    if answered {
        let _ = tokio::time::timeout(Duration::from_secs(1), tx.send(zero)).await;
        let drain = async { while let Some(Ok(_)) = rx.next().await {} };
        let _ = tokio::time::timeout(Duration::from_secs(1), drain).await;
    }
    let _ = tokio::time::timeout(Duration::from_secs(1), tx.close()).await;
}

impl Drop for Upstream {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// One connection: handshake, the zero, then commands at `rate_hz` until it fails.
#[allow(clippy::too_many_arguments)] // the link's channels, each its own
async fn link(
    url: &str,
    shown: &str,
    mut cmd: watch::Receiver<Twist>,
    force: &mut watch::Receiver<u64>,
    lingering: &mut Option<Linger>,
    odom: &watch::Sender<Option<(Odom, Instant)>>,
    delivered: &watch::Sender<Option<Delivered>>,
    up: &AtomicBool,
    cfg: &UpstreamConfig,
) -> Result<(), LinkError> {
    let mut req = url.into_client_request()?;
    if let Some(t) = &cfg.token {
        let v = format!("Bearer {}", t.expose())
            .parse()
            .map_err(|_| LinkError::BadToken)?;
        req.headers_mut().insert("authorization", v);
    }
    let wsc = WebSocketConfig::default()
        .max_message_size(Some(cfg.max_message_bytes))
        .max_frame_size(Some(cfg.max_message_bytes));
    let (ws, _) = tokio::time::timeout(
        cfg.handshake_timeout,
        tokio_tungstenite::connect_async_with_config(req, Some(wsc), true),
    )
    .await
    .map_err(|_| LinkError::HandshakeTimeout(cfg.handshake_timeout))??;
    let (mut tx, mut rx) = ws.split();
    let write_timeout = cfg.link_timeout;
    let text = |v: serde_json::Value| Message::Text(v.to_string().into());
    let publish =
        |t: Twist| text(json!({"op": "publish", "topic": "/cmd_vel", "msg": t.to_json()}));
    // the first thing on every connection: the advertise and a zero, in one write
    let zero = Twist::default();
    let first = async {
        tx.feed(text(json!({"op": "advertise", "id": "spiketrack-gateway:advertise", "topic": "/cmd_vel", "type": "geometry_msgs/msg/Twist"}))).await?;
        tx.feed(publish(zero)).await?;
        tx.flush().await
    };
    match tokio::time::timeout(write_timeout, first).await {
        Ok(r) => r?,
        Err(_) => return Err(LinkError::WriteTimeout(write_timeout)),
    }
    let mut last_written = zero;
    let _ = delivered.send(Some(Delivered {
        at: Instant::now(),
        twist: zero,
    }));
    macro_rules! write {
        ($m:expr) => {
            match tokio::time::timeout(write_timeout, tx.send($m)).await {
                Ok(r) => r?,
                Err(_) => return Err(LinkError::WriteTimeout(write_timeout)),
            }
        };
    }
    write!(text(
        json!({"op": "subscribe", "id": "spiketrack-gateway:odom", "topic": "/odom", "type": "nav_msgs/msg/Odometry"})
    ));
    crate::log_limited!("upstream-up", info, url = %shown, "upstream rosbridge connected");
    up.store(true, Ordering::Release);
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.rate_hz.max(1.0)));
    let mut ping = tokio::time::interval(cfg.ping_interval);
    let mut heard = Instant::now();
    let mut held = false;
    loop {
        let mut forced = false;
        tokio::select! {
            _ = tick.tick() => {}
            r = cmd.changed() => if r.is_err() { return Ok(()) },
            r = force.changed() => { if r.is_err() { return Ok(()) } forced = true; }
            _ = ping.tick() => {
                if heard.elapsed() > cfg.link_timeout {
                    // held open, not closed: a frozen peer that resumes reads up to the zero
                    *lingering = Some(Linger(tokio::spawn(linger(tx, rx, publish(zero)))));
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
                    crate::log_limited!("upstream-answers", info, url = %shown, "upstream rosbridge answers again");
                }
                continue;
            }
        }
        let mut t = *cmd.borrow_and_update();
        if heard.elapsed() > cfg.suspect_after {
            // a frozen peer replays its backlog when it resumes: after silence the only command
            // written is zero, once (again only on request), so the backlog ends in zero
            if !held {
                held = true;
                crate::log_limited!(
                    "upstream-silent",
                    warn,
                    url = %shown,
                    silent_ms = heard.elapsed().as_millis() as u64,
                    "upstream rosbridge silent: commands held back, zero written"
                );
            }
            t = zero;
            if last_written.is_zero() && !forced {
                continue;
            }
        }
        write!(publish(t));
        last_written = t;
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
        format!("upstream {}", self.shown)
    }

    fn link_up(&self) -> bool {
        self.up.load(Ordering::Acquire)
    }

    fn delivery(&self) -> Option<watch::Receiver<Option<Delivered>>> {
        Some(self.delivered.clone())
    }

    fn write_now(&mut self) {
        self.force.send_modify(|n| *n = n.wrapping_add(1));
    }
}
