//! The gateway over real websockets: ops, safety, faults. Each test runs its own gateway on an
//! ephemeral port with the simulated robot.
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use spiketrack_gateway::hub::StopReason;
use spiketrack_gateway::robot::{SimLimits, SimRobot};
use spiketrack_gateway::{serve, GatewayConfig, Server};
use std::time::{Duration, Instant};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

async fn gateway(cfg: GatewayConfig) -> Server {
    let cfg = GatewayConfig {
        bind: ([127, 0, 0, 1], 0).into(),
        ..cfg
    };
    serve(cfg, Box::new(SimRobot::new(SimLimits::default())))
        .await
        .unwrap()
}

async fn connect(s: &Server, query: &str) -> Ws {
    tokio_tungstenite::connect_async(format!("ws://{}/{query}", s.addr))
        .await
        .unwrap()
        .0
}

async fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

/// The next JSON message within `ms`, skipping those `skip` rejects.
async fn next_where(ws: &mut Ws, ms: u64, f: impl Fn(&Value) -> bool) -> Option<Value> {
    let deadline = Instant::now() + Duration::from_millis(ms);
    loop {
        let left = deadline.checked_duration_since(Instant::now())?;
        match tokio::time::timeout(left, ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                if f(&v) {
                    return Some(v);
                }
            }
            Ok(Some(Ok(_))) => {}
            _ => return None,
        }
    }
}

/// The last `/odom` message that arrives within `ms` (earlier ones may sit in the socket buffer).
async fn latest_odom(ws: &mut Ws, ms: u64) -> Option<Value> {
    let mut last = None;
    let deadline = Instant::now() + Duration::from_millis(ms);
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match next_where(ws, left.as_millis() as u64, |v| v["topic"] == "/odom").await {
            Some(v) => last = Some(v),
            None => break,
        }
    }
    last
}

fn twist(v: f64, w: f64) -> Value {
    json!({"op": "publish", "topic": "/cmd_vel", "msg": {"linear": {"x": v, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": w}}})
}

fn is_status(v: &Value) -> bool {
    v["op"] == "status"
}

#[tokio::test]
async fn publish_drives_the_sim_and_odometry_flows() {
    let s = gateway(GatewayConfig::default()).await;
    let mut a = connect(&s, "").await;
    send(&mut a, json!({"op": "advertise", "id": "advertise:/cmd_vel:1", "topic": "/cmd_vel", "type": "geometry_msgs/msg/Twist"})).await;
    send(
        &mut a,
        json!({"op": "subscribe", "id": "sub:1", "topic": "/odom", "type": "nav_msgs/Odometry"}),
    )
    .await;
    for _ in 0..20 {
        send(&mut a, twist(0.4, 0.0)).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let odom = latest_odom(&mut a, 300).await.unwrap();
    let x = odom["msg"]["pose"]["pose"]["position"]["x"]
        .as_f64()
        .unwrap();
    assert!(x > 0.1, "moved {x} m");
    // the limit: 0.4 requested, <= 0.5 allowed, so 0.4 reached after the ramp
    assert!((s.hub.output().linear_x - 0.4).abs() < 1e-9);
    // above the limit: clamped to 0.5
    for _ in 0..20 {
        send(&mut a, twist(5.0, -9.0)).await;
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    let o = s.hub.output();
    assert_eq!((o.linear_x, o.angular_z), (0.5, -1.0));
}

#[tokio::test]
async fn watchdog_and_killed_client_stop_within_half_a_second() {
    let s = gateway(GatewayConfig::default()).await;
    // silence: the watchdog fires 0.5 s after the last command
    let mut a = connect(&s, "").await;
    send(&mut a, twist(0.3, 0.0)).await;
    let sent = Instant::now();
    while s.hub.output().is_zero() {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    while !s.hub.output().is_zero() {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let silent = sent.elapsed();
    assert_eq!(s.hub.last_stop().unwrap().0, StopReason::Watchdog);
    assert!(
        silent >= Duration::from_millis(500) && silent < Duration::from_millis(600),
        "{silent:?}"
    );
    // a publishing client killed mid-stream (TCP dropped, no close frame)
    for _ in 0..10 {
        send(&mut a, twist(0.3, 0.0)).await;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(!s.hub.output().is_zero());
    let killed = Instant::now();
    drop(a);
    while !s.hub.output().is_zero() {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let latency = killed.elapsed();
    assert_eq!(s.hub.last_stop().unwrap().0, StopReason::Disconnect);
    println!("watchdog: silence -> zero in {silent:?}; killed client -> zero in {latency:?}");
    assert!(latency < Duration::from_millis(500), "{latency:?}");
}

#[tokio::test]
async fn bad_messages_get_error_statuses_and_the_connection_lives() {
    let s = gateway(GatewayConfig::default()).await;
    let mut a = connect(&s, "").await;
    for (msg, needle) in [
        ("{not json".to_string(), "malformed JSON"),
        (json!({"op": "fly", "id": "q1"}).to_string(), "unknown op"),
        (
            json!({"op": "publish", "topic": 5}).to_string(),
            "field `topic`",
        ),
        (
            json!({"op": "publish", "topic": "/cmd_vel", "msg": {"linear": {"x": "fast"}}})
                .to_string(),
            "finite number",
        ),
        (
            json!({"op": "publish", "topic": "/cmd_vel", "msg": {"linear": {"x": null}}})
                .to_string(),
            "finite number",
        ),
        (
            json!({"op": "publish", "topic": "/nowhere", "msg": {}}).to_string(),
            "not allowed",
        ),
        (
            json!({"op": "advertise", "topic": "/cmd_vel", "type": "std_msgs/String"}).to_string(),
            "has type",
        ),
        (
            json!({"op": "subscribe", "topic": "/gateway/secret"}).to_string(),
            "no topic",
        ),
        (
            json!({"op": "call_service", "service": "/gateway/nope", "id": 9}).to_string(),
            "unknown service",
        ),
    ] {
        a.send(Message::Text(msg.clone().into())).await.unwrap();
        let st = next_where(&mut a, 1000, is_status)
            .await
            .unwrap_or_else(|| panic!("no status for {msg}"));
        assert_eq!(st["level"], "error", "{msg}: {st}");
        assert!(st["msg"].as_str().unwrap().contains(needle), "{msg}: {st}");
    }
    // ids are echoed
    send(&mut a, json!({"op": "fly", "id": "q2"})).await;
    let st = next_where(&mut a, 1000, is_status).await.unwrap();
    assert_eq!(st["id"], "q2");
    // nothing moved, and the connection still works
    assert!(s.hub.output().is_zero());
    send(&mut a, twist(0.2, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(s.hub.output().linear_x > 0.0);
    // set_level error silences warnings
    send(&mut a, json!({"op": "set_level", "level": "none"})).await;
    send(&mut a, json!({"op": "fly"})).await;
    assert!(next_where(&mut a, 300, is_status).await.is_none());
}

#[tokio::test]
async fn oversized_frame_closes_that_connection_only() {
    let s = gateway(GatewayConfig::default()).await;
    let mut big = connect(&s, "").await;
    let mut other = connect(&s, "").await;
    send(&mut other, json!({"op": "subscribe", "topic": "/odom"})).await;
    let payload = format!(
        "{{\"op\":\"publish\",\"topic\":\"/cmd_vel\",\"msg\":{{\"pad\":\"{}\"}}}}",
        "x".repeat(20 << 20)
    );
    let _ = big.send(Message::Text(payload.into())).await;
    // the server closes the oversized connection
    let closed = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            match big.next().await {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return true,
                Some(Ok(_)) => {}
            }
        }
    })
    .await
    .unwrap_or(false);
    assert!(closed, "20 MB frame did not close the connection");
    // the other client is still served
    assert!(next_where(&mut other, 1000, |v| v["topic"] == "/odom")
        .await
        .is_some());
}

#[tokio::test]
async fn a_flood_is_rate_limited_and_others_are_served() {
    let s = gateway(GatewayConfig::default()).await;
    let mut flood = connect(&s, "").await;
    let mut calm = connect(&s, "").await;
    send(&mut calm, json!({"op": "subscribe", "topic": "/odom"})).await;
    let t = Instant::now();
    for i in 0..1000 {
        send(
            &mut flood,
            json!({"op": "call_service", "service": "/gateway/get_status", "id": i}),
        )
        .await;
    }
    let took = t.elapsed();
    let (mut responses, mut limited) = (0, 0);
    while let Some(v) = next_where(&mut flood, 500, |_| true).await {
        if v["op"] == "service_response" {
            responses += 1;
        } else if is_status(&v) && v["msg"].as_str().unwrap_or("").contains("rate limit") {
            limited += 1;
        }
    }
    assert!(limited >= 1, "no rate-limit status");
    println!("1000 messages in {took:?}: {responses} answered");
    assert!((400..1000).contains(&responses), "{responses}");
    assert!(next_where(&mut calm, 1000, |v| v["topic"] == "/odom")
        .await
        .is_some());
}

#[tokio::test]
async fn one_commander_at_a_time() {
    let s = gateway(GatewayConfig::default()).await;
    let mut a = connect(&s, "").await;
    let mut b = connect(&s, "").await;
    send(&mut b, json!({"op": "set_level", "level": "warning"})).await;
    send(&mut a, twist(0.2, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    send(&mut b, twist(-0.2, 0.0)).await;
    let st = next_where(&mut b, 1000, is_status).await.unwrap();
    assert!(st["msg"].as_str().unwrap().contains("read-only"), "{st}");
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(s.hub.output().linear_x > 0.0);
    // when a leaves, b may command
    a.close(None).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    send(&mut b, twist(-0.2, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(s.hub.output().linear_x < 0.0);
}

#[tokio::test]
async fn estop_latches_until_the_service_releases_it() {
    let s = gateway(GatewayConfig::default()).await;
    let mut a = connect(&s, "").await;
    send(&mut a, json!({"op": "set_level", "level": "warning"})).await;
    send(&mut a, twist(0.3, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    send(
        &mut a,
        json!({"op": "publish", "topic": "/gateway/estop", "msg": {"data": true}}),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(s.hub.output().is_zero());
    send(&mut a, twist(0.3, 0.0)).await;
    let st = next_where(&mut a, 1000, is_status).await.unwrap();
    assert!(st["msg"].as_str().unwrap().contains("e-stop"), "{st}");
    // publishing false does not release it
    send(
        &mut a,
        json!({"op": "publish", "topic": "/gateway/estop", "msg": {"data": false}}),
    )
    .await;
    send(&mut a, twist(0.3, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(s.hub.output().is_zero());
    send(&mut a, json!({"op": "call_service", "service": "/gateway/estop", "id": "rel", "args": {"data": false}})).await;
    let r = next_where(&mut a, 1000, |v| v["op"] == "service_response")
        .await
        .unwrap();
    assert_eq!(
        (r["id"].clone(), r["result"].clone()),
        (json!("rel"), json!(true))
    );
    send(&mut a, twist(0.3, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(s.hub.output().linear_x > 0.0);
    // the status service reports it
    send(
        &mut a,
        json!({"op": "call_service", "service": "/gateway/get_status", "id": 3}),
    )
    .await;
    let r = next_where(&mut a, 1000, |v| v["op"] == "service_response")
        .await
        .unwrap();
    let st: Value = serde_json::from_str(r["values"]["message"].as_str().unwrap()).unwrap();
    assert_eq!(st["estop"], false);
    assert_eq!(st["backend"], "sim");
}

#[tokio::test]
async fn token_origin_and_topic_allow_lists() {
    let s = gateway(GatewayConfig {
        token: Some("s3cret-0123456789".into()),
        allow_topics: vec!["/cmd_vel".into(), "/gateway/*".into()],
        ..GatewayConfig::default()
    })
    .await;
    // no token: the first op is refused and the connection closed
    let mut a = connect(&s, "").await;
    send(&mut a, twist(0.3, 0.0)).await;
    let st = next_where(&mut a, 1000, is_status).await.unwrap();
    assert!(st["msg"]
        .as_str()
        .unwrap()
        .contains("authentication failed"));
    assert!(
        next_where(&mut a, 1000, |_| true).await.is_none(),
        "connection left open"
    );
    assert!(s.hub.output().is_zero());
    // a wrong token in an auth op: refused too
    let mut a = connect(&s, "").await;
    send(&mut a, json!({"op": "auth", "token": "guess"})).await;
    assert!(next_where(&mut a, 1000, is_status).await.unwrap()["msg"]
        .as_str()
        .unwrap()
        .contains("failed"));
    // the token in the query, or in an auth op
    let mut a = connect(&s, "?token=s3cret-0123456789").await;
    send(&mut a, twist(0.3, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(s.hub.output().linear_x > 0.0);
    drop(a);
    let mut b = connect(&s, "").await;
    send(&mut b, json!({"op": "auth", "token": "s3cret-0123456789"})).await;
    send(
        &mut b,
        json!({"op": "call_service", "service": "/gateway/get_status", "id": 1}),
    )
    .await;
    let r = next_where(&mut b, 1000, |v| v["op"] == "service_response")
        .await
        .unwrap();
    assert_eq!(r["result"], true, "authenticated by the auth op: {r}");
    // /odom is not on this gateway's allow-list
    send(&mut b, json!({"op": "subscribe", "topic": "/odom"})).await;
    assert!(next_where(&mut b, 1000, is_status).await.unwrap()["msg"]
        .as_str()
        .unwrap()
        .contains("not allowed"));
    // a browser origin that is not allowed is refused at the handshake
    let mut req = format!("ws://{}/?token=s3cret-0123456789", s.addr)
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("origin", "http://evil.example".parse().unwrap());
    assert!(tokio_tungstenite::connect_async(req).await.is_err());
    let mut req = format!("ws://{}/?token=s3cret-0123456789", s.addr)
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("origin", "http://localhost:8080".parse().unwrap());
    assert!(tokio_tungstenite::connect_async(req).await.is_ok());
}

#[tokio::test]
async fn throttle_rate_and_status_topic() {
    let s = gateway(GatewayConfig::default()).await;
    let mut a = connect(&s, "").await;
    send(
        &mut a,
        json!({"op": "subscribe", "topic": "/odom", "throttle_rate": 250}),
    )
    .await;
    send(
        &mut a,
        json!({"op": "subscribe", "topic": "/gateway/status", "type": "std_msgs/msg/String"}),
    )
    .await;
    let t = Instant::now();
    let (mut odom, mut status) = (0, 0);
    while t.elapsed() < Duration::from_secs(2) {
        match next_where(&mut a, 200, |v| v["op"] == "publish").await {
            Some(v) if v["topic"] == "/odom" => odom += 1,
            Some(v) => {
                status += 1;
                let st: Value = serde_json::from_str(v["msg"]["data"].as_str().unwrap()).unwrap();
                assert_eq!(st["estop"], false);
            }
            None => {}
        }
    }
    // 20 Hz odometry throttled to 4 Hz: about 8 in 2 s (not 40); status at 2 Hz: about 4
    assert!((6..=10).contains(&odom), "odom {odom}");
    assert!((3..=6).contains(&status), "status {status}");
}

#[tokio::test]
async fn upstream_backend_forwards_to_a_real_rosbridge() {
    // The "robot": a second gateway with the simulated robot, standing in for rosbridge_server.
    let robot = gateway(GatewayConfig::default()).await;
    let url = format!("ws://{}", robot.addr);
    let front = serve(
        GatewayConfig {
            bind: ([127, 0, 0, 1], 0).into(),
            ..GatewayConfig::default()
        },
        Box::new(spiketrack_gateway::upstream::Upstream::spawn(&url, 20.0)),
    )
    .await
    .unwrap();
    let mut a = connect(&front, "").await;
    send(&mut a, json!({"op": "subscribe", "topic": "/odom"})).await;
    for _ in 0..30 {
        send(&mut a, twist(0.4, 0.0)).await;
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    assert!(
        robot.hub.output().linear_x > 0.3,
        "robot output {:?}",
        robot.hub.output()
    );
    let o = latest_odom(&mut a, 300).await.unwrap();
    assert!(o["msg"]["pose"]["pose"]["position"]["x"].as_f64().unwrap() > 0.05);
    // the front gateway stops at once when its client goes; upstream that is a zero command, which
    // the robot side ramps down within its own deceleration limit (1 m/s^2: 0.4 s)
    drop(a);
    tokio::time::sleep(Duration::from_millis(700)).await;
    assert!(robot.hub.output().is_zero(), "{:?}", robot.hub.output());
}

/// A raw HTTP/1.1 GET (the gateway serves the web shell on its port).
async fn http_get(addr: std::net::SocketAddr, path: &str) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).await.unwrap();
    out
}

#[tokio::test]
async fn serves_the_web_folder_beside_the_websocket() {
    let dir = std::env::temp_dir().join(format!("spiketrack-gw-web-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("index.html"), "<title>spiketrack</title>").unwrap();
    std::fs::write(dir.join("app.js"), "console.log('hi')").unwrap();
    let s = gateway(GatewayConfig {
        web_dir: Some(dir.clone()),
        ..GatewayConfig::default()
    })
    .await;
    let r = http_get(s.addr, "/").await;
    assert!(
        r.starts_with("HTTP/1.1 200") && r.contains("<title>spiketrack</title>"),
        "{r}"
    );
    let r = http_get(s.addr, "/app.js").await;
    assert!(
        r.starts_with("HTTP/1.1 200") && r.contains("console.log"),
        "{r}"
    );
    assert!(http_get(s.addr, "/missing.js")
        .await
        .starts_with("HTTP/1.1 404"));
    // the websocket still answers on /
    let mut a = connect(&s, "").await;
    send(
        &mut a,
        json!({"op": "call_service", "service": "/gateway/get_status", "id": 1}),
    )
    .await;
    assert!(next_where(&mut a, 1000, |v| v["op"] == "service_response")
        .await
        .is_some());
    // without a web folder a plain GET says what the endpoint is
    let plain = gateway(GatewayConfig::default()).await;
    assert!(http_get(plain.addr, "/").await.starts_with("HTTP/1.1 426"));
    let _ = std::fs::remove_dir_all(dir);
}
