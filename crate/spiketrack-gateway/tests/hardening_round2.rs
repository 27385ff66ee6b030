//! The gateway binary against the second round of attacks (a local attacker on loopback), one test
//! per item, speaking only over sockets and signals, so `SPIKETRACK_GATEWAY_BIN=old/build` runs
//! them against another build. Every load is bounded in count and time and targets 127.0.0.0/8.
#![cfg(unix)] // signals, /proc
mod common;

use common::*;
use futures_util::SinkExt;
use serde_json::{json, Value};
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::protocol::frame::coding::{Data, OpCode};
use tokio_tungstenite::tungstenite::protocol::frame::Frame;
use tokio_tungstenite::tungstenite::Message;

/// The gateway's peak resident memory (kB) while `f` runs, sampled every 20 ms.
async fn peak_rss_during<F: std::future::Future>(g: &Gw, f: F) -> (u64, F::Output) {
    let pid = g.pid;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s2 = stop.clone();
    let sampler = tokio::spawn(async move {
        let mut peak = 0;
        while !s2.load(Ordering::Acquire) {
            peak = peak.max(proc_status_kb(pid, "VmRSS:"));
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        peak.max(proc_status_kb(pid, "VmRSS:"))
    });
    let out = f.await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    stop.store(true, Ordering::Release);
    (sampler.await.unwrap(), out)
}

/// Item 1: connections that never read, each sending e-stop calls with a 60 KB id (echoed back in
/// each answer, and exempt from the rate limit), no longer grow the gateway: the id is refused
/// (the e-stop still engages: fail closed), the urgent lane is bounded in bytes, and the memory is
/// given back once they close.
#[tokio::test]
async fn the_urgent_lane_is_bounded_in_bytes_and_memory_comes_back() {
    raise_nofile();
    let g = start(&[], None).await;
    let base = g.rss_kb();
    let (conns, calls) = (40, 70);
    let id = "i".repeat(60_000);
    let (peak, (queued, socks)) = peak_rss_during(&g, async {
        let mut socks = Vec::new();
        for _ in 0..conns {
            socks.push(connect(&g.url("")).await.unwrap());
        }
        for ws in socks.iter_mut() {
            for _ in 0..calls {
                let m = json!({"op": "call_service", "service": "/gateway/estop", "id": id, "args": {"data": true}});
                ws.feed(Message::Text(m.to_string().into())).await.unwrap();
            }
            ws.flush().await.unwrap();
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let st = g.status("").await;
        (st["queued_bytes"].as_u64().unwrap_or(u64::MAX), socks)
    })
    .await;
    let st = g.status("").await;
    println!(
        "{conns} connections x {calls} e-stop calls with a 60 KB id: resident {} -> {} MB, {} MB queued",
        base / 1000,
        peak / 1000,
        queued as f64 / 1e6
    );
    assert_eq!(
        st["estop"], true,
        "an unreadable e-stop call must engage it"
    );
    assert!(
        queued <= conns * (256 << 10),
        "{queued} bytes queued for {conns} connections"
    );
    assert!(peak < base + 40_000, "resident memory {base} -> {peak} kB");
    drop(socks);
    let back = wait_for(5000, async || g.rss_kb() < base + 15_000).await;
    let after = g.rss_kb();
    println!("after they closed: {} MB", after / 1000);
    assert!(
        back,
        "resident memory after the connections closed: {after} kB (from {base})"
    );
}

/// Item 1: the upstream link has the clients' frame and message limits: a backend streaming a
/// 48 MiB message in 1 MiB fragments is cut off at the first fragment.
#[tokio::test]
async fn the_upstream_link_has_the_client_limits() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("ws://{}", listener.local_addr().unwrap());
    let sent = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let s2 = sent.clone();
    let backend = tokio::spawn(async move {
        let (tcp, _) = listener.accept().await.unwrap();
        let mut ws = tokio_tungstenite::accept_async(tcp).await.unwrap();
        let chunk = vec![b'x'; 1 << 20];
        for i in 0..48 {
            let op = if i == 0 {
                OpCode::Data(Data::Text)
            } else {
                OpCode::Data(Data::Continue)
            };
            let f = Frame::message(chunk.clone(), op, i == 47);
            if ws.send(Message::Frame(f)).await.is_err() {
                return;
            }
            s2.fetch_add(1, Ordering::AcqRel);
        }
        // keep the link open a while so the gateway holds what it took
        tokio::time::sleep(Duration::from_secs(2)).await;
    });
    let g = start(&["--backend", &url], None).await;
    let base = g.rss_kb();
    let (peak, ()) = peak_rss_during(&g, async {
        let _ = tokio::time::timeout(Duration::from_secs(6), backend).await;
    })
    .await;
    let n = sent.load(Ordering::Acquire);
    println!(
        "a backend sending a 48 MiB message: {n} MiB written before the gateway closed the link; resident {} -> {} MB",
        base / 1000,
        peak / 1000
    );
    assert!(peak < base + 20_000, "resident memory {base} -> {peak} kB");
    assert!(n < 48, "the gateway took all 48 MiB");
}

/// Sends 0.4 m/s at 20 Hz until `stop` is set.
fn drive(
    mut ws: Ws,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> tokio::task::JoinHandle<Ws> {
    tokio::spawn(async move {
        while !stop.load(Ordering::Acquire) {
            if ws
                .send(Message::Text(twist(0.4, 0.0).to_string().into()))
                .await
                .is_err()
            {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        ws
    })
}

/// Item 2: the robot's rosbridge frozen while a client commands 0.4 m/s, the client stopping 1 s
/// later: when it resumes, the last command it reads on the old link is zero, a zero reaches it at
/// once, the new link's first command is zero, and the client is told only what was written.
#[tokio::test]
async fn a_frozen_robot_resumes_on_a_zero() {
    let robot = FakeRobot::start().await;
    let g = start(&["--backend", &robot.url()], None).await;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let driver = drive(connect(&g.url("")).await.unwrap(), stop.clone());
    assert!(
        wait_for(10_000, async || robot.last_cmd().is_some_and(|x| x > 0.39)).await,
        "the robot never got 0.4"
    );
    let first_conn = robot.connections.load(Ordering::Acquire);
    robot.frozen.store(true, Ordering::Release);
    let frozen_at = Instant::now();
    tokio::time::sleep(Duration::from_secs(1)).await;
    stop.store(true, Ordering::Release);
    let mut a = driver.await.unwrap();
    // after the link is down, a command is refused, saying what was written (nothing more)
    assert!(wait_for(4000, async || g.status("").await["backend_link"] == "down").await);
    // the silent link's zero is written just after the link is declared down: wait until the
    // status says it was written
    assert!(
        wait_for(2000, async || g.status("").await["robot_last_written"]
            ["linear_x"]
            == 0.0)
        .await,
        "no zero written after the link went down: {}",
        g.status("").await
    );
    // refusals of the driver's last commands (if the link went down before it stopped) said what
    // was written then: read them away for 1.1 s (refusal notices are limited to one a second per
    // reason), so that the status read next answers this command
    let _ = next_where(&mut a, 1100, |_| false).await;
    send(&mut a, twist(0.2, 0.0)).await;
    let refusal = next_where(&mut a, 3000, |v| v["op"] == "status")
        .await
        .map(|v| v["msg"].as_str().unwrap_or("").to_string())
        .unwrap_or_default();
    println!("refusal while the link is down: {refusal}");
    tokio::time::sleep(Duration::from_millis(5500).saturating_sub(frozen_at.elapsed())).await;
    robot.frozen.store(false, Ordering::Release);
    let thawed = Instant::now();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let cmds = robot.cmds.lock().unwrap().clone();
    let backlog: Vec<f64> = cmds
        .iter()
        .filter(|c| c.0 == first_conn && c.1 >= thawed)
        .map(|c| c.2)
        .collect();
    let first_zero = cmds
        .iter()
        .find(|c| c.1 >= thawed && c.2 == 0.0)
        .map(|c| c.1 - thawed);
    let new_link = cmds
        .iter()
        .find(|c| c.0 > first_conn)
        .map(|c| (c.1 - thawed, c.2));
    println!(
        "after the thaw: old link's backlog {backlog:?}; first zero after {first_zero:?}; new link's first command {new_link:?}"
    );
    assert_eq!(
        backlog.last(),
        Some(&0.0),
        "the robot's last command on the old link is not zero: {backlog:?}"
    );
    // generous bounds (a loaded machine): the zero is in the backlog, and the reconnect does not
    // wait for a back-off
    assert!(
        first_zero.is_some_and(|t| t < Duration::from_millis(1000)),
        "no zero within 1 s of the thaw: {first_zero:?}"
    );
    assert!(
        new_link.is_some_and(|(t, x)| x == 0.0 && t < Duration::from_millis(2000)),
        "the new link's first command: {new_link:?}"
    );
    assert!(
        refusal.contains("last command written to the robot was zero"),
        "{refusal}"
    );
    // a backend that never completes the handshake was never written a zero: not claimed
    let (url, holder) = silent_backend().await;
    let g2 = start(&["--backend", &url], None).await;
    let mut b = connect(&g2.url("")).await.unwrap();
    send(&mut b, twist(0.2, 0.0)).await;
    let m = next_where(&mut b, 3000, |v| v["op"] == "status")
        .await
        .map(|v| v["msg"].as_str().unwrap_or("").to_string())
        .unwrap_or_default();
    assert!(
        m.contains("no zero has been written") && !m.contains("was sent zero"),
        "a link that never came up: {m}"
    );
    holder.abort();
}

/// Item 3: SIGTERM with the robot's rosbridge silent past the 600 ms hold-back: the zero is written
/// through the silent link at once and the process exits 0 (it waited 1 s, logged "could not
/// confirm" and exited 0, the zero never queued); a robot that is reconnecting is reconnected to
/// within the bound and gets the zero; one that cannot be reached gives a non-zero exit.
#[tokio::test]
async fn sigterm_writes_the_zero_whatever_the_link_or_fails() {
    async fn exit_of(g: Gw, within: Duration) -> (Option<i32>, Duration, String) {
        let t = Instant::now();
        g.signal("TERM");
        let log = g.log.clone();
        let mut child = g.child;
        let code = match tokio::time::timeout(within, child.wait()).await {
            Ok(Ok(s)) => s.code(),
            _ => None,
        };
        let took = t.elapsed();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let l = log.lock().unwrap().clone();
        (code, took, l)
    }
    // a silent link (the robot frozen 900 ms: commands held back, not yet down)
    let silent = async {
        let robot = FakeRobot::start().await;
        let g = start(&["--backend", &robot.url()], None).await;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let driver = drive(connect(&g.url("")).await.unwrap(), stop.clone());
        assert!(wait_for(10_000, async || robot.last_cmd().is_some_and(|x| x > 0.39)).await);
        let first = robot.connections.load(Ordering::Acquire);
        robot.frozen.store(true, Ordering::Release);
        tokio::time::sleep(Duration::from_millis(900)).await;
        let (code, took, log) = exit_of(g, Duration::from_secs(5)).await;
        stop.store(true, Ordering::Release);
        let _ = driver.await;
        robot.frozen.store(false, Ordering::Release);
        tokio::time::sleep(Duration::from_millis(400)).await;
        let last = robot
            .cmds
            .lock()
            .unwrap()
            .iter()
            .rfind(|c| c.0 == first)
            .map(|c| c.2);
        println!("SIGTERM on a silent link: exit {code:?} after {took:?}, the robot's last command {last:?}");
        (code, took, log, last)
    };
    // reconnecting: nothing listened at first (back-off), the robot is back just before SIGTERM
    let reconnecting = async {
        let port = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .unwrap()
            .local_addr()
            .unwrap();
        let g = start(&["--backend", &format!("ws://{port}")], None).await;
        tokio::time::sleep(Duration::from_millis(4000)).await; // in a 4 s back-off by now
        let robot = FakeRobot::start_on(port).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let (code, took, _) = exit_of(g, Duration::from_secs(5)).await;
        tokio::time::sleep(Duration::from_millis(200)).await;
        let last = robot.last_cmd();
        println!("SIGTERM while reconnecting: exit {code:?} after {took:?}, the robot's last command {last:?}");
        (code, last)
    };
    // unreachable: it accepts TCP and never completes the handshake
    let unreachable = async {
        let (url, holder) = silent_backend().await;
        let g = start(&["--backend", &url], None).await;
        let (code, took, _) = exit_of(g, Duration::from_secs(5)).await;
        holder.abort();
        println!("SIGTERM with an unreachable robot: exit {code:?} after {took:?}");
        code
    };
    let ((code, took, log, last), (rcode, rlast), ucode) =
        tokio::join!(silent, reconnecting, unreachable);
    // exit 0 means the zero was written (the wait for it is 1 s, not a timing assert here)
    assert_eq!(code, Some(0), "silent link (after {took:?}): {log}");
    assert!(
        !log.contains("could not") && log.contains("stopped the robot"),
        "silent link: {log}"
    );
    // not asserted: what the stand-in reads once it is thawed after the gateway has exited (its
    // reply to a ping in the backlog is reset, and it stops reading there, before the zero)
    println!("silent link: the stand-in read {last:?} last");
    assert_eq!((rcode, rlast), (Some(0), Some(0.0)), "reconnecting");
    assert!(
        ucode.is_some_and(|c| c != 0),
        "unreachable robot: exit {ucode:?} (a zero that was not written must not exit 0)"
    );
}

/// A raw text frame (the tungstenite client would serialise a `Value`, which has no duplicates).
/// A backend that accepts TCP and never completes the websocket handshake (it holds every
/// connection): its URL and the task to abort.
async fn silent_backend() -> (String, tokio::task::JoinHandle<()>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("ws://{}", listener.local_addr().unwrap());
    let holder = tokio::spawn(async move {
        let mut held = Vec::new();
        while let Ok((s, _)) = listener.accept().await {
            held.push(s);
        }
    });
    (url, holder)
}

async fn send_raw(ws: &mut Ws, s: &str) {
    ws.send(Message::Text(s.to_string().into())).await.unwrap();
}

/// Item 4: a repeated key never releases the e-stop: refused, and (fail closed) it engages; the
/// same for repeated keys in a Twist (the commander's robot stops) and in an auth op.
#[tokio::test]
async fn repeated_keys_never_release_or_drive() {
    let g = start(&[], None).await;
    let mut a = connect(&g.url("")).await.unwrap();
    send(&mut a, json!({"op": "call_service", "service": "/gateway/estop", "id": "on", "args": {"data": true}})).await;
    let release = json!({"op": "call_service", "service": "/gateway/estop", "id": "off", "args": {"data": false}});
    let mut wrong = Vec::new();
    for (what, raw) in [
        (
            "true then false",
            r#"{"op":"call_service","service":"/gateway/estop","id":"d1","args":{"data":true,"data":false}}"#,
        ),
        (
            "false twice",
            r#"{"op":"call_service","service":"/gateway/estop","id":"d2","args":{"data":false,"data":false}}"#,
        ),
        (
            "args twice",
            r#"{"op":"call_service","service":"/gateway/estop","id":"d3","args":{"data":true},"args":{"data":false}}"#,
        ),
        (
            "escaped name",
            r#"{"op":"call_service","service":"\/gateway\/estop","id":"d4","args":{"data":false,"data":false}}"#,
        ),
        (
            "service twice",
            r#"{"op":"call_service","service":"/gateway/nope","service":"/gateway/estop","id":"d5","args":{"data":false}}"#,
        ),
        (
            "topic",
            r#"{"op":"publish","topic":"/gateway/estop","msg":{"data":false,"data":false}}"#,
        ),
    ] {
        // engaged: a repeated-key release leaves it engaged
        send_raw(&mut a, raw).await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        if g.status("").await["estop"] != true {
            wrong.push(format!("{what}: released a latched e-stop"));
        }
        // released: a repeated-key request engages it
        send(&mut a, release.clone()).await;
        if !wait_for(2000, async || g.status("").await["estop"] == false).await {
            wrong.push(format!("{what}: the exact release did not release"));
        }
        send_raw(&mut a, raw).await;
        if !wait_for(2000, async || g.status("").await["estop"] == true).await {
            wrong.push(format!("{what}: did not engage"));
        }
    }
    // a Twist with a repeated key from the commander stops the robot, before the 0.5 s watchdog
    send(&mut a, release.clone()).await;
    assert!(wait_for(2000, async || g.status("").await["estop"] == false).await);
    for _ in 0..10 {
        send(&mut a, twist(0.3, 0.0)).await;
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    assert!(
        g.status("").await["output"]["linear_x"]
            .as_f64()
            .unwrap_or(0.0)
            > 0.0
    );
    send_raw(
        &mut a,
        r#"{"op":"publish","topic":"/cmd_vel","msg":{"linear":{"x":0.5,"x":0.0}}}"#,
    )
    .await;
    let st = g.status("").await;
    println!(
        "repeated-key Twist: output {}, last stop {}",
        st["output"], st["last_stop"]
    );
    // the reason tells it from the watchdog's stop
    if !(st["output"]["linear_x"] == 0.0 && st["last_stop"]["reason"] == "invalid_command") {
        wrong.push(format!("a repeated-key Twist kept the robot moving: {st}"));
    }
    // auth: a repeated token is refused whichever copy is right
    let ga = start(&["--token", TOKEN], None).await;
    for raw in [
        format!(r#"{{"op":"auth","token":"wrong-token-0123456789","token":"{TOKEN}"}}"#),
        format!(r#"{{"op":"auth","token":"{TOKEN}","token":"wrong-token-0123456789"}}"#),
        format!(r#"{{"op":"auth","token":"wrong-token-0123456789","mac":"{TOKEN}"}}"#),
    ] {
        let mut w = connect(&ga.url("")).await.unwrap();
        send_raw(&mut w, &raw).await;
        send(
            &mut w,
            json!({"op": "call_service", "service": "/gateway/get_status", "id": "st"}),
        )
        .await;
        if next_where(&mut w, 1500, |v| v["op"] == "service_response")
            .await
            .is_some()
        {
            wrong.push(format!("authenticated by {raw}"));
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

/// Item 5: a token in the backend URL (and its user information) reaches neither the status (the
/// service and the topic) nor the log, at debug level too; the token can come from the environment
/// or a file instead, sent as `Authorization: Bearer` (here to a second gateway as the robot).
#[tokio::test]
async fn backend_credentials_stay_out_of_status_and_logs() {
    let back = start(&["--token", TOKEN], None).await;
    let url = format!("ws://robotuser:PASSWORD-xyz@{}/?token={TOKEN}", back.addr);
    let front = start_env(&["--backend", &url], &[("RUST_LOG", "debug")]).await;
    assert!(
        wait_for(10_000, async || front.status("").await["backend_link"]
            == "up")
        .await,
        "the front never reached the back: {}",
        front.log()
    );
    let st = front.status("").await;
    let mut ws = connect(&front.url("")).await.unwrap();
    send(
        &mut ws,
        json!({"op": "subscribe", "topic": "/gateway/status"}),
    )
    .await;
    let topic = next_where(&mut ws, 3000, |v| v["op"] == "publish")
        .await
        .unwrap();
    println!("backend shown as {}", st["backend"]);
    for (what, text) in [
        ("get_status", st.to_string()),
        ("/gateway/status", topic.to_string()),
        ("log", front.log()),
    ] {
        assert!(
            !text.contains(TOKEN) && !text.contains("PASSWORD-xyz"),
            "{what} shows the backend's credentials: {text}"
        );
    }
    assert!(st["backend"]
        .as_str()
        .unwrap_or("")
        .contains(&back.addr.to_string()));
    // from the environment, and from a file
    let file =
        std::env::temp_dir().join(format!("spiketrack-backend-token-{}", std::process::id()));
    std::fs::write(&file, format!("{TOKEN}\n")).unwrap();
    let plain = format!("ws://{}", back.addr);
    let env = start_env(
        &["--backend", &plain],
        &[("SPIKETRACK_BACKEND_TOKEN", TOKEN)],
    )
    .await;
    let from_file = start(
        &[
            "--backend",
            &plain,
            "--backend-token-file",
            file.to_str().unwrap(),
        ],
        None,
    )
    .await;
    let without = start(&["--backend", &plain], None).await;
    for (what, g) in [("environment", &env), ("file", &from_file)] {
        assert!(
            wait_for(10_000, async || g.status("").await["backend_link"] == "up").await,
            "token from the {what}: link not up: {}",
            g.log()
        );
        assert!(!g.log().contains(TOKEN), "{what}: {}", g.log());
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(
        without.status("").await["backend_link"],
        "down",
        "the back took no token"
    );
    let _ = std::fs::remove_file(file);
}

/// Item 6: no token reaches the log at any level: not the right one sent again in an `auth` op
/// after the URL authenticated (as roslibjs does), not a wrong one.
#[tokio::test]
async fn tokens_are_not_logged_at_any_level() {
    let wrong = "wrong-but-close-0123456789abcdef";
    let g = start_env(&["--token", TOKEN], &[("RUST_LOG", "trace")]).await;
    let mut a = connect(&g.url(&format!("?token={TOKEN}"))).await.unwrap();
    send(&mut a, json!({"op": "auth", "token": TOKEN})).await;
    send(&mut a, json!({"op": "auth", "mac": TOKEN, "client": "x"})).await;
    send(
        &mut a,
        json!({"op": "call_service", "service": "/gateway/get_status", "id": 1}),
    )
    .await;
    assert!(next_where(&mut a, 3000, |v| v["op"] == "service_response")
        .await
        .is_some());
    let mut b = connect(&g.url("")).await.unwrap();
    send(&mut b, json!({"op": "auth", "token": wrong})).await;
    let _ = closed_within(&mut b, 3000).await;
    let _ = connect(&g.url(&format!("?token={wrong}"))).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let log = g.log();
    println!("{} bytes of trace log", log.len());
    assert!(
        log.contains("Auth {"),
        "no debug line for the auth op: {log}"
    );
    for t in [TOKEN, wrong] {
        let at = log
            .find(t)
            .map(|i| &log[i.saturating_sub(200)..(i + 100).min(log.len())]);
        assert!(
            at.is_none(),
            "a token in the log: ...{}...",
            at.unwrap_or("")
        );
    }
}

/// The status line of a websocket handshake to `/{query}` from source address `src`.
async fn handshake_from(addr: SocketAddr, src: IpAddr, query: &str) -> String {
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    if sock.bind(SocketAddr::new(src, 0)).is_err() {
        return String::new();
    }
    let Ok(mut s) = sock.connect(addr).await else {
        return String::new();
    };
    let req = format!("GET /{query} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n");
    if s.write_all(req.as_bytes()).await.is_err() {
        return String::new();
    }
    let mut buf = [0u8; 256];
    match tokio::time::timeout(Duration::from_secs(3), s.read(&mut buf)).await {
        Ok(Ok(n)) => String::from_utf8_lossy(&buf[..n])
            .lines()
            .next()
            .unwrap_or("")
            .to_string(),
        _ => String::new(),
    }
}

/// The `i`-th source address of block `block` on 127.0.0.0/8 (last octet 1-250).
fn source(block: u8, i: u32) -> IpAddr {
    [127, block, (i / 250) as u8, (i % 250) as u8 + 1].into()
}

/// Item 7: a full throttle table loses one entry at a time (the one that carries least), never all
/// of them: 4,100 single failures from fresh addresses leave a throttled address throttled. The
/// global budget is lifted here (and the per-address refill slowed) to fill the 4,096-entry table.
#[tokio::test]
async fn fresh_addresses_do_not_wash_out_a_throttled_one() {
    let mut args = vec!["--token", TOKEN, "--auth-failures-per-s", "0.01"];
    // a build without the global budget (SPIKETRACK_GATEWAY_BIN=old/build) runs without the flag
    let help = std::process::Command::new(bin()).arg("--help").output();
    if help.is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("--auth-failures-global")) {
        args.extend(["--auth-failures-global-per-s", "1000000"]);
    }
    let g = start(&args, None).await;
    let victim: IpAddr = [127, 0, 0, 9].into();
    for k in 0..10 {
        handshake_from(g.addr, victim, &format!("?token=victim-guess-{k:016}")).await;
    }
    let before = handshake_from(g.addr, victim, "?token=victim-guess-x").await;
    assert!(
        before.contains(" 429"),
        "the victim is not throttled: {before}"
    );
    let t0 = Instant::now();
    let addr = g.addr;
    let mut checked = 0;
    let all: Vec<u32> = (0..4100).collect();
    for chunk in all.chunks(16) {
        let hs: Vec<_> = chunk
            .iter()
            .map(|&i| {
                tokio::spawn(async move {
                    handshake_from(addr, source(20, i), "?token=fresh-guess-0123456789").await
                })
            })
            .collect();
        for h in hs {
            if h.await.unwrap_or_default().contains(" 401") {
                checked += 1;
            }
        }
    }
    let took = t0.elapsed();
    let mut fresh = 0;
    for k in 0..10 {
        if handshake_from(g.addr, victim, &format!("?token=after-{k:016}"))
            .await
            .contains(" 401")
        {
            fresh += 1;
        }
    }
    println!("4,100 fresh addresses with one wrong token each in {took:?} ({checked} checked): the throttled address then got {fresh} of 10 tries checked");
    assert!(
        checked >= 4000,
        "only {checked} of the fresh addresses' tokens were checked"
    );
    assert!(fresh <= 1, "{fresh} fresh tries for a throttled address");
}

/// Item 7: wrong tokens from many source addresses are bounded by a global budget (5 a second,
/// bursts of 20), while a client that had the right token from its address still gets in.
#[tokio::test]
async fn token_guessing_is_bounded_across_source_addresses() {
    let g = start(&["--token", TOKEN], None).await;
    let me: IpAddr = [127, 0, 0, 1].into();
    assert!(handshake_from(g.addr, me, &format!("?token={TOKEN}"))
        .await
        .contains(" 101"));
    let (addrs, per) = (400u32, 2);
    let t0 = Instant::now();
    let (mut checked, mut throttled, mut other) = (0, 0, 0);
    for i in 0..addrs {
        let src = source(10, i);
        for k in 0..per {
            match handshake_from(g.addr, src, &format!("?token=guess-{i:08}-{k:08}")).await {
                l if l.contains(" 401") => checked += 1,
                l if l.contains(" 429") => throttled += 1,
                _ => other += 1,
            }
        }
    }
    let took = t0.elapsed().as_secs_f64();
    let user = handshake_from(g.addr, me, &format!("?token={TOKEN}")).await;
    println!(
        "{} wrong tokens from {addrs} addresses in {took:.2} s: {checked} checked ({:.1}/s), {throttled} refused unchecked, {other} other; the user: {user}",
        addrs * per,
        checked as f64 / took
    );
    assert!(other == 0, "{other} handshakes got no answer");
    assert!(
        (checked as f64) <= 20.0 + 5.0 * took + 2.0,
        "{checked} guesses checked in {took:.2} s"
    );
    assert!(user.contains(" 101"), "the user was locked out: {user}");
}

/// Item 8: floods of client-triggered events write a bounded log: 10,000 e-stop publishes, 3,000
/// release/engage pairs and 200 connections, then a summary with the count left out.
#[tokio::test]
async fn floods_do_not_flood_the_log() {
    raise_nofile();
    let g = start(&[], None).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let before = g.log().len();
    let mut a = connect(&g.url("")).await.unwrap();
    let engage =
        json!({"op": "publish", "topic": "/gateway/estop", "msg": {"data": true}}).to_string();
    let release =
        json!({"op": "call_service", "service": "/gateway/estop", "args": {"data": false}})
            .to_string();
    let t0 = Instant::now();
    for i in 0..16_000 {
        let m = if i < 10_000 || i % 2 == 0 {
            &engage
        } else {
            &release
        };
        a.feed(Message::Text(m.clone().into())).await.unwrap();
    }
    a.flush().await.unwrap();
    for _ in 0..200 {
        let mut c = connect(&g.url("")).await.unwrap();
        let _ = c.close(None).await;
    }
    // everything read: a status answer comes after all of it on this connection
    send(
        &mut a,
        json!({"op": "call_service", "service": "/gateway/get_status", "id": "end"}),
    )
    .await;
    assert!(next_where(&mut a, 20_000, |v| v["id"] == "end")
        .await
        .is_some());
    let took = t0.elapsed();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let log = g.log();
    let grown = &log[before..];
    let lines = grown.lines().count();
    println!(
        "16,000 e-stop messages and 200 connections in {took:?}: {} bytes, {lines} lines of log",
        grown.len()
    );
    let summary = grown
        .lines()
        .find(|l| l.contains("left out"))
        .unwrap_or("none");
    println!("summary: {summary}");
    // unlimited, each of the 13,000 engages alone wrote a line (about 2 MB)
    assert!(grown.len() < 64 << 10, "{} bytes of log", grown.len());
    assert!(summary != "none", "no summary of the lines left out");
}

/// Reads frames from a raw socket until a close frame: its code (`None`: no code; `Some(0)`: the
/// socket closed without a close frame).
async fn raw_close_code(s: &mut TcpStream) -> Option<u16> {
    let mut buf = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        // parse what we have
        let mut i = 0;
        while buf.len() >= i + 2 {
            let op = buf[i] & 0x0f;
            let mut len = (buf[i + 1] & 0x7f) as usize;
            let mut h = 2;
            if len == 126 {
                if buf.len() < i + 4 {
                    break;
                }
                len = u16::from_be_bytes([buf[i + 2], buf[i + 3]]) as usize;
                h = 4;
            } else if len == 127 {
                return Some(0);
            }
            if buf.len() < i + h + len {
                break;
            }
            if op == 8 {
                let p = &buf[i + h..i + h + len];
                return if p.len() >= 2 {
                    Some(u16::from_be_bytes([p[0], p[1]]))
                } else {
                    None
                };
            }
            i += h + len;
        }
        let mut tmp = [0u8; 4096];
        let left = deadline.checked_duration_since(Instant::now())?;
        match tokio::time::timeout(left, s.read(&mut tmp)).await {
            Ok(Ok(n)) if n > 0 => buf.extend_from_slice(&tmp[..n]),
            _ => return Some(0),
        }
    }
}

/// Item 9: protocol errors close with their RFC 6455 codes (an unmasked or reserved-bit frame 1002,
/// a text frame that is not UTF-8 1007), not a close without a code (1005).
#[tokio::test]
async fn protocol_errors_close_with_their_codes() {
    let g = start(&[], None).await;
    let masked = |first: u8, payload: &[u8]| {
        let mut f = vec![first, 0x80 | payload.len() as u8, 1, 2, 3, 4];
        f.extend(
            payload
                .iter()
                .enumerate()
                .map(|(i, b)| b ^ [1, 2, 3, 4][i % 4]),
        );
        f
    };
    let cases: Vec<(&str, Vec<u8>, u16)> = vec![
        ("unmasked text", vec![0x81, 2, b'{', b'}'], 1002),
        ("reserved bit", masked(0x81 | 0x40, b"{}"), 1002),
        ("unknown opcode", masked(0x83, b"{}"), 1002),
        ("text not UTF-8", masked(0x81, &[0xff, 0xfe, 0xfd]), 1007),
    ];
    let mut wrong = Vec::new();
    for (what, frame, want) in cases {
        let mut s = TcpStream::connect(g.addr).await.unwrap();
        s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n").await.unwrap();
        let mut head = Vec::new();
        while !head.windows(4).any(|w| w == b"\r\n\r\n") {
            let mut b = [0u8; 1];
            if s.read(&mut b).await.unwrap_or(0) == 0 {
                break;
            }
            head.push(b[0]);
        }
        s.write_all(&frame).await.unwrap();
        let code = raw_close_code(&mut s).await;
        println!("{what}: close code {code:?}");
        if code != Some(want) {
            wrong.push(format!("{what}: {code:?}, want {want}"));
        }
    }
    assert!(wrong.is_empty(), "{wrong:?}");
}

/// Item 9: `--web` refuses the file system's root, system folders and folders without an
/// `index.html` at start.
#[tokio::test]
async fn system_folders_are_not_served() {
    let empty = std::env::temp_dir().join(format!("spiketrack-gw-noindex-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::write(empty.join("notes.txt"), "private").unwrap();
    let mut wrong = Vec::new();
    for dir in ["/", "/etc", "/usr", "/proc/self", empty.to_str().unwrap()] {
        let (code, err) = refuses(
            &["--bind", "127.0.0.1:0", "--web", dir],
            &[],
            Duration::from_secs(5),
        )
        .await;
        if !(code.is_some_and(|c| c != 0) && err.contains("--web")) {
            wrong.push(format!(
                "--web {dir}: {code:?} {}",
                err.lines().last().unwrap_or("")
            ));
        }
    }
    let _ = std::fs::remove_dir_all(&empty);
    assert!(wrong.is_empty(), "{wrong:#?}");
}

async fn estop_call(ws: &mut Ws, data: bool, id: &str) -> Value {
    send(ws, json!({"op": "call_service", "service": "/gateway/estop", "id": id, "args": {"data": data}})).await;
    next_where(ws, 3000, |v| v["op"] == "service_response" && v["id"] == id)
        .await
        .unwrap_or(Value::Null)
}

/// Item 9: the e-stop policy: every client that engaged it must release it (or have closed); another
/// client's release is refused. `--estop-release any` lets any client release it.
#[tokio::test]
async fn only_the_holders_release_the_estop() {
    let g = start(&[], None).await;
    let mut a = connect(&g.url("")).await.unwrap();
    let mut b = connect(&g.url("")).await.unwrap();
    estop_call(&mut a, true, "a-on").await;
    let r = estop_call(&mut b, false, "b-off").await;
    assert_eq!(r["values"]["success"], false, "{r}");
    assert_eq!(
        g.status("").await["estop"],
        true,
        "another client released the e-stop"
    );
    // both hold it: each must release
    estop_call(&mut b, true, "b-on").await;
    estop_call(&mut a, false, "a-off").await;
    assert_eq!(
        g.status("").await["estop"],
        true,
        "released while b still holds it"
    );
    let r = estop_call(&mut b, false, "b-off2").await;
    assert_eq!(r["values"]["success"], true, "{r}");
    assert_eq!(g.status("").await["estop"], false);
    // a holder that has closed does not block the release
    estop_call(&mut a, true, "a-on2").await;
    drop(a);
    assert!(
        wait_for(3000, async || g.status("").await["estop_held_by"]
            == json!([]))
        .await
    );
    assert_eq!(
        g.status("").await["estop"],
        true,
        "closing does not release it"
    );
    let r = estop_call(&mut b, false, "b-off3").await;
    assert_eq!(r["values"]["success"], true, "{r}");
    // the old policy, by choice
    let g = start(&["--estop-release", "any"], None).await;
    let mut a = connect(&g.url("")).await.unwrap();
    let mut b = connect(&g.url("")).await.unwrap();
    estop_call(&mut a, true, "on").await;
    estop_call(&mut b, false, "off").await;
    assert_eq!(g.status("").await["estop"], false);
}
