//! Subscribers that never read (issue item 6): 30 clients subscribe to `/odom` with a huge
//! `queue_length` and a tiny socket receive buffer, and never read, while odometry goes out at
//! 5 kHz (20 Hz in use: the rate only makes the growth fast enough to see in seconds). The gateway runs in this process (alone in this test binary) so its resident memory is
//! this process's. Written against the API the gateway had before the hardening too (so the same
//! file shows the growth there).
#![cfg(target_os = "linux")] // /proc/self/status
use futures_util::SinkExt;
use serde_json::json;
use spiketrack_gateway::robot::{SimLimits, SimRobot};
use spiketrack_gateway::{serve, GatewayConfig};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscribers_that_never_read_are_bounded() {
    let s = serve(
        GatewayConfig {
            bind: ([127, 0, 0, 1], 0).into(),
            odom_hz: 5000.0,
            ..GatewayConfig::default()
        },
        Box::new(SimRobot::new(SimLimits::default())),
    )
    .await
    .unwrap();
    let url = format!("ws://{}", s.addr);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let rss0 = rss_kb();
    let mut clients = Vec::new();
    for _ in 0..30 {
        let sock = tokio::net::TcpSocket::new_v4().unwrap();
        sock.set_recv_buffer_size(4096).unwrap();
        let tcp = sock.connect(s.addr).await.unwrap();
        let (mut ws, _) = tokio_tungstenite::client_async(url.as_str(), tcp)
            .await
            .unwrap();
        ws.send(Message::Text(
            json!({"op": "subscribe", "topic": "/odom", "queue_length": 1_000_000_000u64})
                .to_string()
                .into(),
        ))
        .await
        .unwrap();
        clients.push(ws);
    }
    let t0 = Instant::now();
    let mut peak = rss0;
    let mut trace = Vec::new();
    while t0.elapsed() < Duration::from_secs(6) {
        tokio::time::sleep(Duration::from_secs(1)).await;
        let r = rss_kb();
        peak = peak.max(r);
        trace.push(r / 1024);
    }
    let during = s.hub.status_json();
    drop(clients);
    // the gateway notices the closed sockets and frees their queues
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut after = s.hub.status_json();
    while Instant::now() < deadline && after["queued_bytes"] != 0 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        after = s.hub.status_json();
    }
    let rss_after = rss_kb();
    println!(
        "30 subscribers that never read, odometry at 5 kHz, 6 s: RSS {} MB -> peak {} MB (per second: {trace:?} MB), {} MB after they left; queued bytes {} while they were there, {} after",
        rss0 / 1024,
        peak / 1024,
        rss_after / 1024,
        during["queued_bytes"],
        after["queued_bytes"]
    );
    assert!(
        peak < rss0 + 40 * 1024,
        "memory grew from {rss0} kB to {peak} kB"
    );
    assert_eq!(after["queued_bytes"], 0, "queues not freed: {after}");
}
