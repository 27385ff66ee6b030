//! The gateway binary against the attacks and faults of the hardening issue, one test per item,
//! speaking only over sockets and signals (so `SPIKETRACK_GATEWAY_BIN=old/build` runs them against
//! another build). The file-descriptor and memory bounds are in `limits.rs` and `queues.rs`.
#![cfg(unix)] // signals, symlinks
mod common;

use common::*;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::Message;

/// Item 1: an empty or short token is refused at start (also from the environment).
#[tokio::test]
async fn empty_or_short_tokens_are_refused() {
    let within = Duration::from_secs(10);
    for (args, env) in [
        (vec!["--bind", "127.0.0.1:0", "--token", ""], vec![]),
        (vec!["--bind", "127.0.0.1:0", "--token", "short"], vec![]),
        (
            vec!["--bind", "127.0.0.1:0"],
            vec![("SPIKETRACK_GATEWAY_TOKEN", "")],
        ),
    ] {
        let (code, err) = refuses(&args, &env, within).await;
        assert!(
            code.is_some_and(|c| c != 0) && err.contains("token"),
            "{args:?} {env:?} started or said nothing: {code:?} {err}"
        );
    }
    // a good token works, and `?token=` (empty) does not authenticate
    let g = start(&["--token", TOKEN], None).await;
    match connect(&g.url("?token=")).await {
        Err(_) => {}
        Ok(mut ws) => {
            send(&mut ws, twist(0.3, 0.0)).await;
            assert!(
                closed_within(&mut ws, 3000).await.is_some(),
                "an empty token was accepted"
            );
        }
    }
    let st = g.status(&format!("?token={TOKEN}")).await;
    assert_eq!(st["output"]["linear_x"], 0.0);
}

async fn estop(ws: &mut Ws, args: Option<Value>, id: &str) -> Value {
    let mut m = json!({"op": "call_service", "service": "/gateway/estop", "id": id});
    if let Some(a) = args {
        m["args"] = a;
    }
    send(ws, m).await;
    next_where(ws, 5000, |v| v["op"] == "service_response" && v["id"] == id)
        .await
        .unwrap_or_else(|| panic!("no response to {id}"))
}

/// Item 2: only exactly `{"data": false}` releases the e-stop; malformed requests engage it.
#[tokio::test]
async fn only_an_exact_false_releases_the_estop() {
    let g = start(&[], None).await;
    let mut a = connect(&g.url("")).await.unwrap();
    let r = estop(&mut a, Some(json!({"data": true})), "on").await;
    assert_eq!(r["values"]["success"], true, "{r}");
    let malformed: Vec<(&str, Option<Value>)> = vec![
        ("no args", None),
        ("{}", Some(json!({}))),
        ("null", Some(Value::Null)),
        ("true", Some(json!(true))),
        ("\"true\"", Some(json!("true"))),
        ("[true]", Some(json!([true]))),
        ("[false]", Some(json!([false]))),
        ("{data: \"false\"}", Some(json!({"data": "false"}))),
        ("{data: false, x}", Some(json!({"data": false, "x": 1}))),
    ];
    for (what, args) in &malformed {
        let r = estop(&mut a, args.clone(), what).await;
        let msg = r["values"]["message"].as_str().unwrap_or("");
        assert!(!msg.contains("released"), "{what}: {r}");
        assert_eq!(
            g.status("").await["estop"],
            true,
            "{what} released the e-stop"
        );
    }
    let r = estop(&mut a, Some(json!({"data": false})), "off").await;
    assert_eq!(r["values"]["message"], "e-stop released", "{r}");
    assert_eq!(g.status("").await["estop"], false);
    // malformed calls engage it
    for (what, args) in &malformed {
        estop(&mut a, args.clone(), what).await;
        assert_eq!(g.status("").await["estop"], true, "{what} did not engage");
        estop(&mut a, Some(json!({"data": false})), "off").await;
    }
    // publishing anything but an exact false on the topic engages it
    for msg in [
        json!(true),
        json!({}),
        json!([true]),
        json!({"data": true}),
        json!("true"),
    ] {
        assert_eq!(g.status("").await["estop"], false);
        send(
            &mut a,
            json!({"op": "publish", "topic": "/gateway/estop", "msg": msg}),
        )
        .await;
        assert!(
            wait_for(3000, async || g.status("").await["estop"] == true).await,
            "publishing {msg} did not engage the e-stop"
        );
        estop(&mut a, Some(json!({"data": false})), "off").await;
    }
    // and an exact false on the topic never releases
    estop(&mut a, Some(json!({"data": true})), "on").await;
    send(
        &mut a,
        json!({"op": "publish", "topic": "/gateway/estop", "msg": {"data": false}}),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(g.status("").await["estop"], true);
}

/// Item 3: SIGTERM and SIGHUP (like SIGINT) send a zero Twist upstream before the process exits.
#[tokio::test]
async fn termination_signals_send_zero_upstream() {
    async fn one(sig: &'static str) -> Result<(), String> {
        let robot = FakeRobot::start().await;
        let g = start(&["--backend", &robot.url()], None).await;
        let mut a = connect(&g.url("")).await.unwrap();
        let driving = tokio::spawn(async move {
            loop {
                if a.send(Message::Text(twist(0.4, 0.0).to_string().into()))
                    .await
                    .is_err()
                {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        });
        if !wait_for(10_000, async || robot.last_cmd().is_some_and(|x| x > 0.39)).await {
            return Err(format!(
                "{sig}: the robot never got 0.4: {:?}",
                robot.last_cmd()
            ));
        }
        let t = Instant::now();
        g.signal(sig);
        let mut child = g.child;
        let exited = tokio::time::timeout(Duration::from_secs(5), child.wait()).await;
        let took = t.elapsed();
        // what the gateway wrote before exiting is in the fake's socket: let it read all of it
        tokio::time::sleep(Duration::from_millis(300)).await;
        driving.abort();
        let last = robot.last_cmd();
        println!("SIG{sig}: exited after {took:?}, the robot's last command {last:?}");
        match (exited.is_ok(), last) {
            (true, Some(0.0)) => Ok(()),
            (false, _) => Err(format!("SIG{sig}: the gateway did not exit")),
            (true, last) => Err(format!("SIG{sig}: the robot's last command is {last:?}")),
        }
    }
    let (t, h, i) = tokio::join!(one("TERM"), one("HUP"), one("INT"));
    let errs: Vec<String> = [t, h, i].into_iter().filter_map(Result::err).collect();
    assert!(errs.is_empty(), "{errs:?}");
}

/// Item 4: a frozen robot rosbridge: the link goes down (status, zero, logged), odometry stops
/// instead of being re-stamped, commands are not buffered for it, and after it resumes the
/// gateway reconnects and starts from zero.
/// `TRACE_FREEZE=1` prints every command the robot read (connection, time from the freeze, speed)
/// and the gateway's log.
#[tokio::test]
async fn a_frozen_robot_link_goes_down_and_nothing_stale_is_flushed() {
    use std::sync::atomic::Ordering;
    let robot = FakeRobot::start().await;
    let g = start(&["--backend", &robot.url()], None).await;
    let mut a = connect(&g.url("")).await.unwrap();
    send(&mut a, json!({"op": "subscribe", "topic": "/odom"})).await;
    let (mut tx, mut rx) = a.split();
    let odom_at = std::sync::Arc::new(std::sync::Mutex::new(Vec::<Instant>::new()));
    let o2 = odom_at.clone();
    let reader = tokio::spawn(async move {
        while let Some(Ok(m)) = rx.next().await {
            if let Message::Text(t) = m {
                if t.contains("\"/odom\"") {
                    o2.lock().unwrap().push(Instant::now());
                }
            }
        }
    });
    let driving = tokio::spawn(async move {
        loop {
            if tx
                .send(Message::Text(twist(0.4, 0.0).to_string().into()))
                .await
                .is_err()
            {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    assert!(
        wait_for(10_000, async || robot.last_cmd().is_some_and(|x| x > 0.39)).await,
        "the robot never got 0.4"
    );
    assert!(!odom_at.lock().unwrap().is_empty(), "no odometry relayed");
    let first_conn = robot.connections.load(Ordering::Acquire);
    robot.frozen.store(true, Ordering::Release);
    let frozen_at = Instant::now();
    let down = wait_for(4000, async || g.status("").await["backend_link"] == "down").await;
    let down_after = frozen_at.elapsed();
    let st = g.status("").await;
    // keep it frozen 4 s in all, as a stopped process would be
    tokio::time::sleep(Duration::from_secs(4).saturating_sub(frozen_at.elapsed())).await;
    let stale_odom = odom_at
        .lock()
        .unwrap()
        .iter()
        .filter(|t| **t > frozen_at + Duration::from_millis(1500))
        .count();
    robot.frozen.store(false, Ordering::Release);
    let thawed = Instant::now();
    // the backlog the frozen process finds in its socket when it resumes
    tokio::time::sleep(Duration::from_millis(500)).await;
    let backlog: Vec<f64> = robot
        .cmds
        .lock()
        .unwrap()
        .iter()
        .filter(|c| c.0 == first_conn && c.1 >= thawed)
        .map(|c| c.2)
        .collect();
    if std::env::var("TRACE_FREEZE").is_ok() {
        for c in robot.cmds.lock().unwrap().iter() {
            let t = if c.1 >= frozen_at {
                (c.1 - frozen_at).as_secs_f64()
            } else {
                -(frozen_at - c.1).as_secs_f64()
            };
            println!("conn {} at {t:+.3} s: {}", c.0, c.2);
        }
        println!("{}", g.log());
    }
    assert!(
        down,
        "the link was not reported down within 4 s of the freeze: {st}"
    );
    println!(
        "frozen robot: link down after {down_after:?}; {} commands in the backlog ({} non-zero); {stale_odom} /odom messages 1.5-4 s into the freeze",
        backlog.len(),
        backlog.iter().filter(|x| **x != 0.0).count()
    );
    assert_eq!(st["output"]["linear_x"], 0.0, "{st}");
    assert_eq!(st["last_stop"]["reason"], "link_down", "{st}");
    assert!(g.log().contains("link down"), "nothing logged: {}", g.log());
    assert_eq!(stale_odom, 0, "frozen odometry was published as current");
    assert!(
        backlog.len() <= 20,
        "{} buffered commands flushed to the robot when it resumed",
        backlog.len()
    );
    // it reconnects, and the first command on the new link is (near) zero
    assert!(
        wait_for(15_000, async || robot
            .cmds
            .lock()
            .unwrap()
            .iter()
            .any(|c| c.0 > first_conn))
        .await,
        "no reconnect after the robot resumed"
    );
    let first_new = robot
        .cmds
        .lock()
        .unwrap()
        .iter()
        .find(|c| c.0 > first_conn)
        .map(|c| c.2);
    assert!(
        first_new.is_some_and(|x| x.abs() < 0.05),
        "first command after the reconnect: {first_new:?}"
    );
    driving.abort();
    reader.abort();
}

/// Item 4: a backend that accepts TCP but never completes the websocket handshake is abandoned
/// and retried.
#[tokio::test]
async fn a_backend_that_never_completes_the_handshake_is_retried() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("ws://{}", listener.local_addr().unwrap());
    let accepts = std::sync::Arc::new(std::sync::Mutex::new(Vec::<Instant>::new()));
    let a2 = accepts.clone();
    let holder = tokio::spawn(async move {
        let mut held = Vec::new();
        while let Ok((s, _)) = listener.accept().await {
            a2.lock().unwrap().push(Instant::now());
            held.push(s); // never answers
        }
    });
    let g = start(&["--backend", &url], None).await;
    let t0 = Instant::now();
    let retried = wait_for(10_000, async || accepts.lock().unwrap().len() >= 2).await;
    let n = accepts.lock().unwrap().len();
    println!("stalled handshake: {n} attempts in {:?}", t0.elapsed());
    assert!(
        retried,
        "one attempt in 10 s: the stalled handshake was not abandoned"
    );
    let st = g.status("").await;
    assert_eq!(st["backend_link"], "down", "{st}");
    let mut a = connect(&g.url("")).await.unwrap();
    send(&mut a, twist(0.3, 0.0)).await;
    let refusal = next_where(&mut a, 3000, |v| v["op"] == "status").await;
    assert!(
        refusal
            .is_some_and(|r| r["level"] == "error" && r["msg"].as_str().unwrap().contains("link")),
        "a command while the link is down was not refused visibly"
    );
    holder.abort();
}

/// Item 5: a websocket that never authenticates, or authenticates wrongly and then stays silent,
/// is closed within the authentication deadline (5 s by default).
#[tokio::test]
async fn unauthenticated_websockets_are_closed_in_time() {
    let g = start(&["--token", TOKEN], None).await;
    let t0 = Instant::now();
    let mut silent = connect(&g.url("")).await.unwrap();
    let code = closed_within(&mut silent, 9000).await;
    let took = t0.elapsed();
    assert!(
        code.is_some(),
        "a silent unauthenticated websocket stayed open 9 s"
    );
    assert_eq!(code, Some(Some(1008)), "close code");
    assert!(took >= Duration::from_secs(4), "closed too early: {took:?}");
    // a wrong token in the URL: refused at the handshake, or closed in time
    if let Ok(mut w) = connect(&g.url("?token=wrong-token-0123456789")).await {
        assert!(
            closed_within(&mut w, 9000).await.is_some(),
            "a websocket with a wrong token stayed open"
        );
    }
    // the right token: served
    let st = g.status(&format!("?token={TOKEN}")).await;
    assert_eq!(st["estop"], false);
}

/// Item 5: a client that stops answering pings is closed after the idle timeout (here 2 s).
#[tokio::test]
async fn a_client_that_goes_silent_is_closed_after_the_idle_timeout() {
    let g = start(&["--idle-timeout-ms", "2000"], None).await;
    // a raw client: it completes the handshake, then never reads (so never answers a ping)
    let mut s = tokio::net::TcpStream::connect(g.addr).await.unwrap();
    s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n").await.unwrap();
    let mut buf = vec![0u8; 4096];
    let n = s.read(&mut buf).await.unwrap();
    assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 101"));
    let t0 = Instant::now();
    assert!(
        wait_for(8000, async || g.status("").await["connections"]["open"]
            == 1)
        .await,
        "the silent client is still there: {}",
        g.status("").await
    );
    let took = t0.elapsed();
    println!("silent client closed after {took:?}");
    assert!(took >= Duration::from_millis(1500), "{took:?}");
    // a client that answers pings stays
    let mut ok = connect(&g.url("")).await.unwrap();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(4) {
        let _ = tokio::time::timeout(Duration::from_millis(100), ok.next()).await;
    }
    send(
        &mut ok,
        json!({"op": "call_service", "service": "/gateway/get_status", "id": 1}),
    )
    .await;
    assert!(next_where(&mut ok, 3000, |v| v["op"] == "service_response")
        .await
        .is_some());
}

/// Item 7: the e-stop bypasses the rate limit, right after a burst on the same connection.
#[tokio::test]
async fn the_estop_is_not_rate_limited() {
    let g = start(&[], None).await;
    let mut a = connect(&g.url("")).await.unwrap();
    let mut engaged = 0;
    for round in 0..6 {
        for _ in 0..600 {
            a.feed(Message::Text(twist(0.2, 0.0).to_string().into()))
                .await
                .unwrap();
        }
        a.flush().await.unwrap();
        let id = format!("stop{round}");
        if round % 2 == 0 {
            send(
                &mut a,
                json!({"op": "publish", "topic": "/gateway/estop", "msg": {"data": true}}),
            )
            .await;
        } else {
            send(&mut a, json!({"op": "call_service", "service": "/gateway/estop", "id": id, "args": {"data": true}})).await;
            let r = next_where(&mut a, 5000, |v| {
                v["op"] == "service_response" && v["id"] == id
            })
            .await;
            assert!(r.is_some(), "round {round}: no e-stop response");
        }
        if wait_for(2000, async || g.status("").await["estop"] == true).await {
            engaged += 1;
        }
        // release (also after a burst, so also exempt)
        send(&mut a, json!({"op": "call_service", "service": "/gateway/estop", "id": "rel", "args": {"data": false}})).await;
        assert!(
            wait_for(3000, async || g.status("").await["estop"] == false).await,
            "round {round}: not released"
        );
    }
    assert_eq!(engaged, 6, "e-stop dropped after a burst");
}

/// Item 8: refusals that affect safety reach the client at the default level, at most once a
/// second per reason, with a count.
#[tokio::test]
async fn safety_refusals_reach_the_client() {
    let g = start(&[], None).await;
    let mut a = connect(&g.url("")).await.unwrap();
    let mut b = connect(&g.url("")).await.unwrap();
    async fn drive_and_count(cmd: &mut Ws, other: Option<&mut Ws>, needle: &str) -> Vec<String> {
        let mut other = other;
        let mut got = Vec::new();
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(3000) {
            if let Some(o) = other.as_deref_mut() {
                send(o, twist(0.2, 0.0)).await;
            }
            send(cmd, twist(-0.2, 0.0)).await;
            while let Some(v) = next_where(cmd, 50, |v| v["op"] == "status").await {
                let m = v["msg"].as_str().unwrap_or("").to_string();
                if m.contains(needle) {
                    assert_eq!(v["level"], "error", "{v}");
                    got.push(m);
                }
            }
        }
        got
    }
    // b is read-only while a commands
    send(&mut a, twist(0.2, 0.0)).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let busy = drive_and_count(&mut b, Some(&mut a), "another client").await;
    println!("busy refusals in 3 s: {busy:?}");
    assert!(
        (2..=5).contains(&busy.len()),
        "{} busy notices in 3 s",
        busy.len()
    );
    assert!(busy.iter().any(|m| m.contains("more refused")), "{busy:?}");
    // during a latched e-stop
    drop(b);
    send(
        &mut a,
        json!({"op": "publish", "topic": "/gateway/estop", "msg": {"data": true}}),
    )
    .await;
    let stopped = drive_and_count(&mut a, None, "e-stop").await;
    println!("e-stop refusals in 3 s: {stopped:?}");
    assert!(
        (2..=5).contains(&stopped.len()),
        "{} e-stop notices in 3 s",
        stopped.len()
    );
}

fn with_origins(
    url: &str,
    origins: &[&[u8]],
) -> tokio_tungstenite::tungstenite::handshake::client::Request {
    let mut req = url.into_client_request().unwrap();
    for o in origins {
        req.headers_mut()
            .append("origin", HeaderValue::from_bytes(o).unwrap());
    }
    req
}

/// Item 9: origins are parsed and compared by scheme, host and port.
#[tokio::test]
async fn origins_are_compared_as_parsed_values() {
    let g = start(&[], None).await;
    let url = g.url("");
    let cases: &[(&[&[u8]], bool)] = &[
        (&[b"http://localhost:80.evil.com"], false),
        (&[b"http://localhost:8080\xff"], false),
        (&[b"http://localhost:8080", b"http://evil.example"], false),
        (&[b"http://[::1]:8080"], true),
        (&[], true),
        (&[b"http://localhost:8080"], true),
        (&[b"https://127.0.0.1:5173"], true),
        (&[b"http://localhost"], true),
        (&[b"http://localhost.evil.com"], false),
        (&[b"http://evil.example"], false),
        (&[b"null"], false),
    ];
    let mut wrong = Vec::new();
    for (origins, ok) in cases {
        let r = connect_req(with_origins(&url, origins)).await;
        let shown: Vec<String> = origins
            .iter()
            .map(|o| String::from_utf8_lossy(o).into_owned())
            .collect();
        if r.is_ok() != *ok {
            wrong.push(format!(
                "{shown:?} {}",
                if *ok { "refused" } else { "accepted" }
            ));
        }
    }
    assert!(wrong.is_empty(), "origins decided wrongly: {wrong:?}");
    let g = start(&["--allow-origin", "http://ui.example:*"], None).await;
    assert!(
        connect_req(with_origins(&g.url(""), &[b"http://ui.example:1234"]))
            .await
            .is_ok()
    );
    assert!(
        connect_req(with_origins(&g.url(""), &[b"http://ui.example.evil:1234"]))
            .await
            .is_err()
    );
    // a pattern with any other wildcard is refused at start
    let (code, err) = refuses(
        &[
            "--bind",
            "127.0.0.1:0",
            "--allow-origin",
            "http://*.example",
        ],
        &[],
        Duration::from_secs(10),
    )
    .await;
    assert!(
        code.is_some_and(|c| c != 0),
        "started with a glob origin: {err}"
    );
}

fn header<'a>(resp: &'a str, name: &str) -> Option<&'a str> {
    let head = resp.split("\r\n\r\n").next()?;
    head.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.trim().eq_ignore_ascii_case(name).then(|| v.trim())
    })
}

/// Item 10: static files stay in their folder (no symlink escape, no dotfiles), carry security
/// headers, and a missing folder is refused at start.
#[tokio::test]
async fn static_files_stay_in_their_folder() {
    let dir = std::env::temp_dir().join(format!("spiketrack-gw-static-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join(".git")).unwrap();
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    std::fs::write(dir.join("index.html"), "<title>spiketrack</title>").unwrap();
    std::fs::write(dir.join("app.js"), "console.log('hi')").unwrap();
    std::fs::write(dir.join(".git/config"), "[core] secret").unwrap();
    std::fs::write(dir.join(".env"), "SECRET=1").unwrap();
    std::fs::write(dir.join("sub/.hidden"), "secret").unwrap();
    std::os::unix::fs::symlink("/etc", dir.join("linkdir")).unwrap();
    std::os::unix::fs::symlink("/etc/passwd", dir.join("passwd")).unwrap();
    std::os::unix::fs::symlink(dir.join("app.js"), dir.join("inside.js")).unwrap();
    let g = start(&["--web", dir.to_str().unwrap()], None).await;
    for path in [
        "/linkdir/passwd",
        "/passwd",
        "/.git/config",
        "/.env",
        "/sub/.hidden",
        "/%2e%2e/%2e%2e/etc/passwd",
        "/../../etc/passwd",
        "/sub/../.env",
        "/linkdir/",
    ] {
        let r = get(g.addr, path).await;
        assert!(
            r.starts_with("HTTP/1.1 404") && !r.contains("root:") && !r.contains("secret"),
            "{path}: {}",
            r.lines().next().unwrap_or("")
        );
    }
    let r = get(g.addr, "/inside.js").await;
    assert!(
        r.starts_with("HTTP/1.1 200"),
        "a symlink inside the folder: {r}"
    );
    for path in ["/", "/app.js", "/missing.js"] {
        let r = get(g.addr, path).await;
        assert_eq!(
            header(&r, "x-content-type-options"),
            Some("nosniff"),
            "{path}: {r}"
        );
        assert_eq!(header(&r, "referrer-policy"), Some("no-referrer"), "{path}");
        assert_eq!(header(&r, "x-frame-options"), Some("DENY"), "{path}");
        let csp = header(&r, "content-security-policy").unwrap_or("");
        for want in [
            "default-src 'none'",
            "script-src 'self' 'wasm-unsafe-eval'",
            "worker-src 'self'",
            "connect-src 'self' ws: wss:",
            "frame-ancestors 'none'",
        ] {
            assert!(csp.contains(want), "{path}: CSP {csp:?} lacks {want}");
        }
    }
    assert!(get(g.addr, "/").await.contains("<title>spiketrack</title>"));
    drop(g);
    let file = dir.join("app.js");
    for bad in ["/nonexistent/spiketrack-web", file.to_str().unwrap()] {
        let (code, err) = refuses(
            &["--bind", "127.0.0.1:0", "--web", bad],
            &[],
            Duration::from_secs(10),
        )
        .await;
        assert!(
            code.is_some_and(|c| c != 0) && err.contains("--web"),
            "--web {bad}: {code:?} {err}"
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// Item 11: `Bearer` in any case; wrong tokens are throttled per address; an oversized frame
/// closes with 1009.
#[tokio::test]
async fn bearer_throttling_and_close_codes() {
    let g = start(&["--token", TOKEN], None).await;
    let mut req = g.url("").into_client_request().unwrap();
    req.headers_mut().insert(
        "authorization",
        HeaderValue::from_str(&format!("bearer {TOKEN}")).unwrap(),
    );
    let mut ws = connect_req(req).await.expect("lower-case bearer refused");
    send(
        &mut ws,
        json!({"op": "call_service", "service": "/gateway/get_status", "id": 1}),
    )
    .await;
    assert!(
        next_where(&mut ws, 3000, |v| v["op"] == "service_response")
            .await
            .is_some(),
        "not authenticated by a lower-case bearer"
    );
    // 60 wrong tokens as fast as possible: most are refused without being checked
    let t0 = Instant::now();
    let (mut wrong, mut throttled, mut other) = (0, 0, 0);
    for i in 0..60 {
        match handshake_status(g.addr, &format!("?token=guess-{i:016}"))
            .await
            .as_str()
        {
            l if l.contains(" 401") => wrong += 1,
            l if l.contains(" 429") => throttled += 1,
            _ => other += 1,
        }
    }
    println!(
        "60 wrong tokens in {:?}: {wrong} checked (401), {throttled} throttled (429), {other} other",
        t0.elapsed()
    );
    assert!(
        throttled >= 40 && wrong <= 15,
        "{wrong} checked, {throttled} throttled, {other} other"
    );
    // an oversized frame: close code 1009 (the default limit is 64 KiB)
    let g = start(&[], None).await;
    let mut big = connect(&g.url("")).await.unwrap();
    let payload = format!(
        "{{\"op\":\"publish\",\"topic\":\"/cmd_vel\",\"msg\":{{\"pad\":\"{}\"}}}}",
        "x".repeat(2 << 20)
    );
    let _ = big.send(Message::Text(payload.into())).await;
    assert_eq!(closed_within(&mut big, 5000).await, Some(Some(1009)));
}
