//! Bounded load: 50 clients subscribed to /odom, one publishing /cmd_vel at 50 Hz, for
//! `SPIKETRACK_LOAD_SECONDS` (default 10; the 30 s run: `SPIKETRACK_LOAD_SECONDS=30`).
//! Reports odometry latency percentiles (stamp -> client receipt) and the process's resident
//! memory; fails on message loss, p99 over 50 ms, or memory growth. The stamp is the time of the
//! simulated robot's last control step (50 Hz), not of publishing (the gateway no longer re-stamps
//! odometry), so the latency includes the odometry's age: 0-20 ms, about 10 ms on average.
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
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

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fifty_subscribers_one_publisher_at_50_hz() {
    let secs: u64 = std::env::var("SPIKETRACK_LOAD_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let s = serve(
        GatewayConfig {
            bind: ([127, 0, 0, 1], 0).into(),
            ..GatewayConfig::default()
        },
        Box::new(SimRobot::new(SimLimits::default())),
    )
    .await
    .unwrap();
    let url = format!("ws://{}", s.addr);
    let run = Duration::from_secs(secs);
    let start = Instant::now();
    let mut subs = Vec::new();
    for _ in 0..50 {
        let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
        ws.send(Message::Text(
            json!({"op": "subscribe", "topic": "/odom"})
                .to_string()
                .into(),
        ))
        .await
        .unwrap();
        subs.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let end = start + run + Duration::from_millis(200);
            while let Ok(Some(Ok(m))) = tokio::time::timeout_at(end.into(), ws.next()).await {
                if let Message::Text(t) = m {
                    let v: Value = serde_json::from_str(&t).unwrap();
                    let st = &v["msg"]["header"]["stamp"];
                    let stamp =
                        st["sec"].as_f64().unwrap() + st["nanosec"].as_f64().unwrap() * 1e-9;
                    lat.push(now() - stamp);
                }
            }
            lat
        }));
    }
    let (mut publ, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    let mut rss_early = 0;
    let mut sent = 0u64;
    while start.elapsed() < run {
        tick.tick().await;
        let w = (start.elapsed().as_secs_f64()).sin() * 0.5;
        let m = json!({"op": "publish", "topic": "/cmd_vel", "msg": {"linear": {"x": 0.2}, "angular": {"z": w}}});
        publ.send(Message::Text(m.to_string().into()))
            .await
            .unwrap();
        sent += 1;
        if rss_early == 0 && start.elapsed() > run / 3 {
            rss_early = rss_kb();
        }
    }
    let rss_end = rss_kb();
    let mut all = Vec::new();
    let mut per_client = Vec::new();
    for t in subs {
        let l = t.await.unwrap();
        per_client.push(l.len());
        all.extend(l);
    }
    all.sort_by(f64::total_cmp);
    let q = |p: f64| all[((all.len() - 1) as f64 * p) as usize] * 1e3;
    let expected = (secs as f64 * 20.0) as usize; // odometry at 20 Hz
    let min = *per_client.iter().min().unwrap();
    println!(
        "load {secs} s: {sent} commands at 50 Hz, 50 subscribers, {} odometry messages (min {min} per client of ~{expected}); \
         latency p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms; RSS {} kB at {:.0} s -> {} kB at the end",
        all.len(),
        q(0.5),
        q(0.9),
        q(0.99),
        q(1.0),
        rss_early,
        run.as_secs_f64() / 3.0,
        rss_end
    );
    assert!(
        min as f64 >= expected as f64 * 0.9,
        "a subscriber lost messages: {min} of {expected}"
    );
    assert!(q(0.99) < 50.0, "p99 {:.2} ms", q(0.99));
    assert!(
        rss_end < rss_early + 8 * 1024,
        "memory grew from {rss_early} kB to {rss_end} kB"
    );
    assert!(
        s.hub.output().linear_x > 0.0,
        "the publisher commands the robot throughout"
    );
}
