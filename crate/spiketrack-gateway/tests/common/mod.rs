//! Helpers for the tests that run the gateway binary as a separate process (signals, file limits,
//! its memory and descriptors) and speak to it only over sockets, so they also run against another
//! build: `SPIKETRACK_GATEWAY_BIN=path/to/spiketrack-gateway cargo test --test ...`.
#![allow(dead_code)] // each test file uses a different subset

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::net::SocketAddr;
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::process::{Child, Command};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

/// A websocket client.
pub type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// A 16+ character token for the tests.
pub const TOKEN: &str = "test-token-0123456789abcdef";

/// The binary under test.
pub fn bin() -> String {
    std::env::var("SPIKETRACK_GATEWAY_BIN")
        .unwrap_or_else(|_| env!("CARGO_BIN_EXE_spiketrack-gateway").to_string())
}

/// Raises this process's open-file soft limit to its hard limit (the tests open many sockets).
pub fn raise_nofile() {
    #[cfg(unix)]
    unsafe {
        let mut l = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) == 0 {
            l.rlim_cur = l.rlim_max;
            libc::setrlimit(libc::RLIMIT_NOFILE, &l);
        }
    }
}

/// A running gateway process.
pub struct Gw {
    pub child: Child,
    pub addr: SocketAddr,
    pub pid: u32,
    /// Everything it wrote to stderr so far.
    pub log: Arc<Mutex<String>>,
}

fn command(args: &[&str], nofile: Option<u32>, env: &[(&str, &str)]) -> Command {
    let mut c = match nofile {
        Some(n) => {
            let mut c = Command::new("bash");
            c.arg("-c")
                .arg(format!("ulimit -n {n} && exec \"$0\" \"$@\""))
                .arg(bin());
            c
        }
        None => Command::new(bin()),
    };
    c.args(args)
        .env("RUST_LOG", "info")
        .env_remove("RUST_BACKTRACE")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .kill_on_drop(true);
    for (k, v) in env {
        c.env(k, v);
    }
    c
}

/// Starts the gateway on a free loopback port with `args`, optionally under an open-file limit;
/// resolves once it listens.
pub async fn start(args: &[&str], nofile: Option<u32>) -> Gw {
    start_full(args, nofile, &[]).await
}

/// [`start`] with environment variables (`RUST_LOG`, tokens), without an open-file limit.
pub async fn start_env(args: &[&str], env: &[(&str, &str)]) -> Gw {
    start_full(args, None, env).await
}

async fn start_full(args: &[&str], nofile: Option<u32>, env: &[(&str, &str)]) -> Gw {
    let mut full = vec!["--bind", "127.0.0.1:0"];
    full.extend_from_slice(args);
    let mut child = command(&full, nofile, env).spawn().expect("spawn gateway");
    let pid = child.id().expect("pid");
    let stderr = child.stderr.take().expect("stderr");
    let log = Arc::new(Mutex::new(String::new()));
    let (tx, rx) = tokio::sync::oneshot::channel();
    let l2 = log.clone();
    tokio::spawn(async move {
        let mut lines = BufReader::new(stderr).lines();
        let mut tx = Some(tx);
        while let Ok(Some(line)) = lines.next_line().await {
            if let Some(rest) = line.split("listening on ws://").nth(1) {
                if let (Some(tx), Ok(a)) = (tx.take(), rest.trim().parse::<SocketAddr>()) {
                    let _ = tx.send(a);
                }
            }
            let mut g = l2.lock().unwrap();
            g.push_str(&line);
            g.push('\n');
        }
    });
    let addr = tokio::time::timeout(Duration::from_secs(30), rx)
        .await
        .unwrap_or_else(|_| panic!("gateway did not start: {}", log.lock().unwrap()))
        .unwrap_or_else(|_| panic!("gateway exited: {}", log.lock().unwrap()));
    Gw {
        child,
        addr,
        pid,
        log,
    }
}

/// Runs the gateway with `args` and `env` expecting it to refuse to start: its exit status (None:
/// still running after `within`, then killed) and its stderr.
pub async fn refuses(
    args: &[&str],
    env: &[(&str, &str)],
    within: Duration,
) -> (Option<i32>, String) {
    let mut child = command(args, None, env).spawn().expect("spawn gateway");
    let mut err = child.stderr.take().expect("stderr");
    let r = tokio::time::timeout(within, child.wait()).await;
    let code = match r {
        Ok(Ok(s)) => Some(s.code().unwrap_or(-1)),
        _ => {
            let _ = child.kill().await;
            None
        }
    };
    let mut s = String::new();
    let _ = tokio::time::timeout(Duration::from_secs(2), err.read_to_string(&mut s)).await;
    (code, s)
}

impl Gw {
    pub fn url(&self, query: &str) -> String {
        format!("ws://{}/{query}", self.addr)
    }

    pub fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    /// Sends `sig` (e.g. "TERM") to the process.
    pub fn signal(&self, sig: &str) {
        let ok = std::process::Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.pid.to_string())
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(ok, "kill -{sig} {}", self.pid);
    }

    /// Resident memory, kB.
    pub fn rss_kb(&self) -> u64 {
        proc_status_kb(self.pid, "VmRSS:")
    }

    /// Open file descriptors.
    pub fn fds(&self) -> usize {
        std::fs::read_dir(format!("/proc/{}/fd", self.pid))
            .map(|d| d.count())
            .unwrap_or(0)
    }

    /// [`Gw::status`], `None` if no answer within 10 s (connection refused or stalled).
    pub async fn try_status(&self, query: &str) -> Option<Value> {
        let mut ws = connect(&self.url(query)).await.ok()?;
        send(
            &mut ws,
            json!({"op": "call_service", "service": "/gateway/get_status", "id": "st"}),
        )
        .await;
        let r = next_where(&mut ws, 10_000, |v| v["op"] == "service_response").await?;
        let _ = ws.close(None).await;
        serde_json::from_str(r["values"]["message"].as_str()?).ok()
    }

    /// The state from `/gateway/get_status` over a fresh connection (with the token if given).
    pub async fn status(&self, query: &str) -> Value {
        let mut ws = connect(&self.url(query)).await.expect("status connection");
        send(
            &mut ws,
            json!({"op": "call_service", "service": "/gateway/get_status", "id": "st"}),
        )
        .await;
        let r = next_where(&mut ws, 5000, |v| v["op"] == "service_response")
            .await
            .expect("status response");
        let _ = ws.close(None).await;
        serde_json::from_str(r["values"]["message"].as_str().unwrap()).unwrap()
    }
}

pub fn proc_status_kb(pid: u32, key: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

/// A websocket connection to `url`, `Err` if the handshake is refused.
pub async fn connect(url: &str) -> Result<Ws, tokio_tungstenite::tungstenite::Error> {
    let req = url.into_client_request()?;
    connect_req(req).await
}

/// A websocket connection with a prepared request (headers), within 10 s.
pub async fn connect_req(
    req: tokio_tungstenite::tungstenite::handshake::client::Request,
) -> Result<Ws, tokio_tungstenite::tungstenite::Error> {
    match tokio::time::timeout(
        Duration::from_secs(10),
        tokio_tungstenite::connect_async(req),
    )
    .await
    {
        Ok(r) => r.map(|(ws, _)| ws),
        Err(_) => Err(tokio_tungstenite::tungstenite::Error::Io(
            std::io::Error::new(std::io::ErrorKind::TimedOut, "handshake timed out"),
        )),
    }
}

pub async fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

/// The next JSON message within `ms` that `f` accepts.
pub async fn next_where(ws: &mut Ws, ms: u64, f: impl Fn(&Value) -> bool) -> Option<Value> {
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

/// Reads until the server closes (or `ms` pass): the close code, `Some(None)` for a close without
/// a frame, `None` if still open.
pub async fn closed_within(ws: &mut Ws, ms: u64) -> Option<Option<u16>> {
    let deadline = Instant::now() + Duration::from_millis(ms);
    loop {
        let left = deadline.checked_duration_since(Instant::now())?;
        match tokio::time::timeout(left, ws.next()).await {
            Ok(Some(Ok(Message::Close(f)))) => return Some(f.map(|f| u16::from(f.code))),
            Ok(Some(Ok(_))) => {}
            Ok(Some(Err(_))) | Ok(None) => return Some(None),
            Err(_) => return None,
        }
    }
}

pub fn twist(v: f64, w: f64) -> Value {
    json!({"op": "publish", "topic": "/cmd_vel", "msg": {"linear": {"x": v, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": w}}})
}

/// Polls `f` every 50 ms until it is true or `ms` pass.
pub async fn wait_for(ms: u64, mut f: impl AsyncFnMut() -> bool) -> bool {
    let deadline = Instant::now() + Duration::from_millis(ms);
    while Instant::now() < deadline {
        if f().await {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    f().await
}

/// A raw HTTP/1.1 request (`head` without the final blank line is sent as is): the response.
pub async fn http(addr: SocketAddr, request: &str) -> String {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(request.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut out)).await;
    String::from_utf8_lossy(&out).into_owned()
}

/// The status line of the answer to a websocket handshake to `/{query}` (empty if none in 3 s).
pub async fn handshake_status(addr: SocketAddr, query: &str) -> String {
    let Ok(mut s) = TcpStream::connect(addr).await else {
        return String::new();
    };
    let req = format!("GET /{query} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n");
    if s.write_all(req.as_bytes()).await.is_err() {
        return String::new();
    }
    let mut out = Vec::new();
    let mut buf = [0u8; 1024];
    let deadline = Instant::now() + Duration::from_secs(3);
    while !out.windows(2).any(|w| w == b"\r\n") {
        let Some(left) = deadline.checked_duration_since(Instant::now()) else {
            break;
        };
        match tokio::time::timeout(left, s.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => out.extend_from_slice(&buf[..n]),
            _ => break,
        }
    }
    String::from_utf8_lossy(&out)
        .lines()
        .next()
        .unwrap_or("")
        .to_string()
}

pub async fn get(addr: SocketAddr, path: &str) -> String {
    http(
        addr,
        &format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"),
    )
    .await
}

/// A stand-in for a robot's rosbridge_server: it records `/cmd_vel` publishes (per connection),
/// answers pings, publishes `/odom` at 20 Hz to a subscriber, and can be frozen (as by SIGSTOP:
/// it neither accepts, reads, answers nor publishes until thawed).
pub struct FakeRobot {
    pub addr: SocketAddr,
    /// (connection number, time read, linear.x) of every `/cmd_vel` publish.
    pub cmds: Arc<Mutex<Vec<(usize, Instant, f64)>>>,
    pub frozen: Arc<std::sync::atomic::AtomicBool>,
    pub connections: Arc<std::sync::atomic::AtomicUsize>,
}

impl FakeRobot {
    pub async fn start() -> FakeRobot {
        FakeRobot::start_on("127.0.0.1:0".parse().unwrap()).await
    }

    /// [`FakeRobot::start`] on a given address (a port the gateway already tries).
    pub async fn start_on(at: SocketAddr) -> FakeRobot {
        use std::sync::atomic::Ordering;
        let listener = tokio::net::TcpListener::bind(at).await.unwrap();
        let addr = listener.local_addr().unwrap();
        let cmds = Arc::new(Mutex::new(Vec::new()));
        let frozen = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let connections = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let (c2, f2, n2) = (cmds.clone(), frozen.clone(), connections.clone());
        tokio::spawn(async move {
            loop {
                while f2.load(Ordering::Acquire) {
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
                let Ok((tcp, _)) = listener.accept().await else {
                    continue;
                };
                let (cmds, frozen) = (c2.clone(), f2.clone());
                let n = n2.fetch_add(1, Ordering::AcqRel) + 1;
                tokio::spawn(async move {
                    // the kernel accepted it; a stopped process does not answer
                    while frozen.load(Ordering::Acquire) {
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                    let Ok(Ok(mut ws)) = tokio::time::timeout(
                        Duration::from_secs(5),
                        tokio_tungstenite::accept_async(tcp),
                    )
                    .await
                    else {
                        return;
                    };
                    let mut odom = false;
                    let mut tick = tokio::time::interval(Duration::from_millis(50));
                    loop {
                        if frozen.load(Ordering::Acquire) {
                            tokio::time::sleep(Duration::from_millis(5)).await;
                            // after a freeze this connection only reads (a write to a peer that
                            // has gone would end the reading before the backlog is counted)
                            odom = false;
                            continue;
                        }
                        tokio::select! {
                            m = ws.next() => match m {
                                Some(Ok(Message::Text(t))) => {
                                    let v: Value = serde_json::from_str(&t).unwrap_or(Value::Null);
                                    if v["op"] == "publish" && v["topic"] == "/cmd_vel" {
                                        let x = v["msg"]["linear"]["x"].as_f64().unwrap_or(f64::NAN);
                                        cmds.lock().unwrap().push((n, Instant::now(), x));
                                    } else if v["op"] == "subscribe" && v["topic"] == "/odom" {
                                        odom = true;
                                    }
                                }
                                Some(Ok(_)) => {}
                                _ => return,
                            },
                            _ = tick.tick(), if odom => {
                                let m = json!({"op": "publish", "topic": "/odom", "msg": {
                                    "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "odom"},
                                    "pose": {"pose": {"position": {"x": 1.0, "y": 0.0, "z": 0.0},
                                                      "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}},
                                    "twist": {"twist": {"linear": {"x": 0.4, "y": 0.0, "z": 0.0},
                                                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}}}});
                                if ws.send(Message::Text(m.to_string().into())).await.is_err() {
                                    // the other side is gone: keep reading what it sent
                                    odom = false;
                                }
                            }
                        }
                    }
                });
            }
        });
        FakeRobot {
            addr,
            cmds,
            frozen,
            connections,
        }
    }

    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    pub fn last_cmd(&self) -> Option<f64> {
        self.cmds.lock().unwrap().last().map(|c| c.2)
    }
}
