//! A real robot's rosbridge_server as the backend: the gateway connects as a client, advertises
//! `/cmd_vel`, publishes the safe command at a fixed rate, and reads `/odom` back. While the link is
//! down nothing is queued (no stale command is replayed on reconnect); after a reconnect the first
//! command sent is the current one, and zero whenever the gateway has stopped the robot.
use crate::msgs::{Odom, Twist};
use crate::robot::Backend;
use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use std::time::Duration;
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;

/// The upstream backend: the latest command goes out through a watch channel.
pub struct Upstream {
    url: String,
    cmd: watch::Sender<Twist>,
    odom: watch::Receiver<Option<Odom>>,
}

impl Upstream {
    /// Connects (and keeps reconnecting, 0.5 s to 5 s back-off) to `url`, e.g. `ws://robot:9090`;
    /// `rate_hz` is the publish rate of `/cmd_vel` upstream. Must be called inside a tokio runtime.
    pub fn spawn(url: &str, rate_hz: f64) -> Upstream {
        let (cmd_tx, cmd_rx) = watch::channel(Twist::default());
        let (odom_tx, odom_rx) = watch::channel(None);
        let u = url.to_string();
        tokio::spawn(async move {
            let mut backoff = Duration::from_millis(500);
            loop {
                match link(&u, cmd_rx.clone(), &odom_tx, rate_hz).await {
                    Ok(()) => backoff = Duration::from_millis(500),
                    Err(e) => tracing::warn!(url = %u, error = %e, "upstream rosbridge link down"),
                }
                let _ = odom_tx.send(None);
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        });
        Upstream {
            url: url.to_string(),
            cmd: cmd_tx,
            odom: odom_rx,
        }
    }
}

async fn link(
    url: &str,
    mut cmd: watch::Receiver<Twist>,
    odom: &watch::Sender<Option<Odom>>,
    rate_hz: f64,
) -> Result<(), tokio_tungstenite::tungstenite::Error> {
    let (ws, _) = tokio_tungstenite::connect_async(url).await?;
    tracing::info!(url, "upstream rosbridge connected");
    let (mut tx, mut rx) = ws.split();
    let text = |v: serde_json::Value| Message::Text(v.to_string().into());
    tx.send(text(json!({"op": "advertise", "id": "spiketrack-gateway:advertise", "topic": "/cmd_vel", "type": "geometry_msgs/msg/Twist"})))
        .await?;
    tx.send(text(json!({"op": "subscribe", "id": "spiketrack-gateway:odom", "topic": "/odom", "type": "nav_msgs/msg/Odometry"})))
        .await?;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz.max(1.0)));
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            r = cmd.changed() => if r.is_err() { return Ok(()) },
            m = rx.next() => match m {
                Some(Ok(Message::Text(t))) => {
                    if let Ok(v) = serde_json::from_str::<serde_json::Value>(&t) {
                        if v["op"] == "publish" && v["topic"] == "/odom" {
                            let _ = odom.send(Odom::from_json(&v["msg"]));
                        }
                    }
                    continue;
                }
                Some(Ok(Message::Close(_))) | None => return Ok(()),
                Some(Ok(_)) => continue,
                Some(Err(e)) => return Err(e),
            },
        }
        let t = *cmd.borrow_and_update();
        tx.send(text(
            json!({"op": "publish", "topic": "/cmd_vel", "msg": t.to_json()}),
        ))
        .await?;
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
        *self.odom.borrow()
    }

    fn name(&self) -> String {
        format!("upstream {}", self.url)
    }
}
