//! `spiketrack robot` end to end: Y4M video of the fixture clip (OTB_Man, a person), the array's
//! audio (the committed pyroomacoustics clip), the rosbridge operations written as JSON lines
//! (natively, and under node:wasi and wasmtime when `SPIKETRACK_WASM` names the wasm32-wasip1
//! build), and natively a websocket to a rosbridge peer that integrates the commands into a yaw and
//! publishes it as /odom, so the robot turns toward the sound before it detects. The tracker runs
//! as the layerwise SNN and the detector as the ANN (the time-stepped SNN is too slow for a test).
mod common;

use common::{command, output, repo, runtimes, Runtime};
use std::path::{Path, PathBuf};
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("spiketrack-robot-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// The fixture clip's 10 frames, repeated to `n`, as 4:4:4 Y4M (BT.601, limited range).
fn y4m(n: usize) -> Vec<u8> {
    let dir = repo().join("crate/spiketrack/tests/fixtures/frames/OTB_Man");
    let frames: Vec<image::RgbImage> = (1..=10)
        .map(|i| {
            image::open(dir.join(format!("{i:04}.png")))
                .unwrap()
                .to_rgb8()
        })
        .collect();
    let (w, h) = frames[0].dimensions();
    let mut out = format!("YUV4MPEG2 W{w} H{h} F30:1 C444\n").into_bytes();
    for k in 0..n {
        // forwards then backwards: the person moves smoothly
        let i = if (k / 10) % 2 == 0 {
            k % 10
        } else {
            9 - k % 10
        };
        out.extend_from_slice(b"FRAME\n");
        let px: Vec<[f64; 3]> = frames[i]
            .pixels()
            .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
            .collect();
        // Y, Cb, Cr rows of the BT.601 limited-range matrix
        let planes = [
            (16.0, [65.481, 128.553, 24.966]),
            (128.0, [-37.797, -74.203, 112.0]),
            (128.0, [112.0, -93.786, -18.214]),
        ];
        for (off, m) in planes {
            out.extend(px.iter().map(|p| {
                let v = off + (m[0] * p[0] + m[1] * p[1] + m[2] * p[2]) / 255.0;
                v.round().clamp(0.0, 255.0) as u8
            }));
        }
    }
    out
}

fn run(rt: Runtime, args: &[&str], stdin: Option<&[u8]>) -> Output {
    let mut c = command(rt);
    c.arg("robot").args(args).args([
        "--mode",
        "snn",
        "--schedule",
        "layerwise",
        "--detector-mode",
        "ann",
    ]);
    output(c, stdin)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn lines(s: &str) -> Vec<serde_json::Value> {
    s.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn twists(ops: &[serde_json::Value]) -> Vec<(f64, f64)> {
    ops.iter()
        .filter(|o| o["op"] == "publish" && o["topic"] == "/cmd_vel")
        .map(|o| {
            (
                o["msg"]["linear"]["x"].as_f64().unwrap(),
                o["msg"]["angular"]["z"].as_f64().unwrap(),
            )
        })
        .collect()
}

fn phases(recs: &[serde_json::Value]) -> Vec<String> {
    let mut p: Vec<String> = Vec::new();
    for r in recs {
        let s = r["phase"].as_str().unwrap().to_string();
        if p.last() != Some(&s) {
            p.push(s);
        }
    }
    p
}

fn ops_file(p: &Path) -> Vec<serde_json::Value> {
    lines(&std::fs::read_to_string(p).unwrap())
}

#[test]
fn from_a_bearing_it_detects_tracks_and_follows_then_stops() {
    let video = tmp("clip30.y4m");
    std::fs::write(&video, y4m(30)).unwrap();
    let mut all = Vec::new();
    for rt in runtimes() {
        let ops = tmp(&format!("ops-{rt:?}.jsonl"));
        let o = run(
            rt,
            &[
                "--video",
                video.to_str().unwrap(),
                "--gateway",
                ops.to_str().unwrap(),
                "--bearing",
                "0",
                "--json",
            ],
            None,
        );
        assert!(o.status.success(), "{rt:?}: {}", text(&o.stderr));
        let recs = lines(&text(&o.stdout));
        assert_eq!(recs.len(), 30);
        assert_eq!(
            phases(&recs)[..2],
            ["initialising".to_string(), "tracking".to_string()],
            "{rt:?}"
        );
        let first = &recs[0];
        assert_eq!(first["detections"][0]["class"], "person");
        assert_eq!(first["selected"][1], "sound");
        // the record says which mode made the detections (the tracker's mode is `mode`)
        assert_eq!(first["detector_mode"], "ann");
        assert!(recs[1].get("detector_mode").is_none());
        let ops = ops_file(&ops);
        assert_eq!(ops[0]["op"], "advertise");
        assert_eq!(ops[0]["type"], "geometry_msgs/Twist");
        assert_eq!(ops[1]["op"], "subscribe");
        assert_eq!(ops[1]["topic"], "/odom");
        let tw = twists(&ops);
        // a zero first, one command per frame, a zero last
        assert_eq!(tw.len(), 1 + 30 + 1);
        assert_eq!((tw[0], tw[31]), ((0.0, 0.0), (0.0, 0.0)));
        // the person is far (a small box): the robot drives toward them
        assert!(tw[10].0 > 0.0, "{:?}", tw[10]);
        all.push(
            recs.iter()
                .flat_map(|r| {
                    r["box"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_f64().unwrap())
                        .collect::<Vec<_>>()
                })
                .collect::<Vec<_>>(),
        );
    }
    // native, node:wasi and wasmtime give the same boxes (to 0.01 px: the detector's decoding uses
    // exp / tanh / powf, whose last bits differ between the platforms' maths libraries)
    for w in all.windows(2) {
        let d = w[0]
            .iter()
            .zip(&w[1])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(d <= 0.01, "boxes differ by {d} px between runtimes");
    }
}

#[test]
fn a_wake_in_the_audio_starts_the_detection() {
    // the clip: "hello robot" 0.61-1.37 s from 87 degrees (to the left, out of view)
    let wav = repo().join("crate/spiketrack/tests/fixtures/audio/respeaker4_white.wav");
    let video = y4m(75);
    for rt in runtimes() {
        let ops = tmp(&format!("wake-{rt:?}.jsonl"));
        let o = run(
            rt,
            &[
                "--video",
                "-",
                "--audio",
                wav.to_str().unwrap(),
                "--array",
                "respeaker4",
                "--gateway",
                ops.to_str().unwrap(),
                "--json",
            ],
            Some(&video),
        );
        assert!(o.status.success(), "{rt:?}: {}", text(&o.stderr));
        assert!(text(&o.stderr).contains("wake "), "{}", text(&o.stderr));
        let recs = lines(&text(&o.stdout));
        let p = phases(&recs);
        // no odometry in this link: no turn; the detector looks at once
        assert_eq!(
            p[..3],
            [
                "listening".to_string(),
                "initialising".to_string(),
                "tracking".to_string()
            ],
            "{rt:?} {p:?}"
        );
        let k = recs
            .iter()
            .position(|r| r["phase"] == "initialising")
            .unwrap();
        let t = recs[k]["t_s"].as_f64().unwrap();
        assert!((1.37..1.8).contains(&t), "woke at {t} s");
        // the sound was out of view: the most confident person near the centre
        assert_eq!(recs[k]["selected"][1], "centre");
        assert!(twists(&ops_file(&ops))[..k + 1]
            .iter()
            .all(|t| *t == (0.0, 0.0)));
    }
}

#[test]
fn bad_input_stops_the_robot_and_names_the_problem() {
    let mut video = y4m(5);
    video.truncate(video.len() - 1000);
    for rt in runtimes() {
        let ops = tmp(&format!("bad-{rt:?}.jsonl"));
        let o = run(
            rt,
            &[
                "--video",
                "-",
                "--gateway",
                ops.to_str().unwrap(),
                "--bearing",
                "0",
            ],
            Some(&video),
        );
        assert!(!o.status.success());
        assert!(text(&o.stderr).contains("frame 5"), "{}", text(&o.stderr));
        let tw = twists(&ops_file(&ops));
        assert_eq!(tw.last(), Some(&(0.0, 0.0)));
        assert_eq!(tw.len(), 1 + 4 + 1);
        // nothing to start from; two ways in at once; a bad bearing
        let o = run(
            rt,
            &["--video", "-", "--gateway", ops.to_str().unwrap()],
            Some(&video),
        );
        assert!(text(&o.stderr).contains("nothing starts the session"));
        let o = run(
            rt,
            &[
                "--video",
                "-",
                "--gateway",
                "-",
                "--bearing",
                "0",
                "--init",
                "1,1,5,5",
            ],
            Some(&video),
        );
        assert!(text(&o.stderr).contains("give one"), "{}", text(&o.stderr));
    }
    if let Some(rt) = runtimes().into_iter().find(|r| *r != Runtime::Native) {
        let o = run(
            rt,
            &[
                "--video",
                "-",
                "--gateway",
                "ws://127.0.0.1:9",
                "--bearing",
                "0",
            ],
            Some(&video),
        );
        assert!(
            text(&o.stderr).contains("WASI has no sockets"),
            "{}",
            text(&o.stderr)
        );
    }
}

/// A rosbridge peer for one client: a robot that turns exactly as commanded (dt = 1 / 30 s per
/// command, the clip's frame clock) and answers every command with its /odom.
#[cfg(not(target_os = "wasi"))]
fn rosbridge_peer() -> (String, std::thread::JoinHandle<Vec<serde_json::Value>>) {
    let (url, _, h) = rosbridge_peer_watched();
    (url, h)
}

/// [`rosbridge_peer`], with what it has received so far in view while the robot runs.
#[cfg(not(target_os = "wasi"))]
#[allow(clippy::type_complexity)]
fn rosbridge_peer_watched() -> (
    String,
    std::sync::Arc<std::sync::Mutex<Vec<serde_json::Value>>>,
    std::thread::JoinHandle<Vec<serde_json::Value>>,
) {
    let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("ws://{}", server.local_addr().unwrap());
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let so_far = seen.clone();
    let h = std::thread::spawn(move || {
        let (s, _) = server.accept().unwrap();
        let mut ws = tungstenite::accept(s).unwrap();
        let (mut yaw, mut got) = (0.0f64, Vec::new());
        loop {
            let m = match ws.read() {
                Ok(tungstenite::Message::Text(t)) => t,
                Ok(tungstenite::Message::Close(_)) | Err(_) => break,
                Ok(_) => continue,
            };
            let v: serde_json::Value = serde_json::from_str(&m).unwrap();
            got.push(v.clone());
            so_far.lock().unwrap().push(v.clone());
            if v["op"] == "publish" && v["topic"] == "/cmd_vel" {
                yaw += v["msg"]["angular"]["z"].as_f64().unwrap() / 30.0;
                let odom = serde_json::json!({"op": "publish", "topic": "/odom", "msg": {"pose": {"pose": {
                    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": (yaw / 2.0).sin(), "w": (yaw / 2.0).cos()}}}}});
                if ws
                    .send(tungstenite::Message::Text(odom.to_string().into()))
                    .is_err()
                {
                    break;
                }
            }
        }
        got.push(serde_json::json!({"yaw": yaw}));
        got
    });
    (url, seen, h)
}

#[cfg(not(target_os = "wasi"))]
#[test]
fn over_a_websocket_the_robot_turns_to_the_bearing_with_odometry_first() {
    let (url, peer) = rosbridge_peer();
    let o = run(
        Runtime::Native,
        &[
            "--video",
            "-",
            "--gateway",
            &url,
            "--bearing",
            "40",
            "--json",
        ],
        Some(&y4m(150)),
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    let got = peer.join().unwrap();
    let recs = lines(&text(&o.stdout));
    let p = phases(&recs);
    // the wake is taken on frame 1 (odometry is in): turn, then detect, then track
    assert_eq!(p[0], "turning", "{p:?}");
    let i = p.iter().position(|x| x == "initialising").unwrap();
    assert_eq!(p[i - 1], "detecting", "{p:?}");
    assert!(p[i + 1] == "tracking" || p[i + 1] == "holding", "{p:?}");
    let turned = recs
        .iter()
        .filter_map(|r| r["turn"]["goal_rad"].as_f64())
        .next()
        .unwrap();
    assert!((turned - 40f64.to_radians()).abs() < 1e-9);
    let last_turn = recs.iter().rev().find(|r| r["turn"].is_object()).unwrap();
    assert!(last_turn["turn"]["error_rad"].as_f64().unwrap().abs() < 3f64.to_radians());
    let tw = twists(&got);
    assert_eq!(tw.last(), Some(&(0.0, 0.0)), "the last command is a zero");
    assert!(got
        .iter()
        .any(|v| v["op"] == "subscribe" && v["topic"] == "/odom"));
}

/// Runs the native binary to its end or to `limit` (then kills it: a hang), with `stdin` piped in;
/// returns the output, whether it was killed, and how long it ran.
fn run_bounded(
    args: &[&str],
    stdin: Option<&[u8]>,
    limit: std::time::Duration,
) -> (Output, bool, std::time::Duration) {
    use std::io::Read;
    let mut c = command(Runtime::Native);
    c.arg("robot").args(args).args([
        "--mode",
        "snn",
        "--schedule",
        "layerwise",
        "--detector-mode",
        "ann",
    ]);
    let t0 = std::time::Instant::now();
    let mut child = common::spawn(c, stdin);
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = r.read_to_end(&mut v);
            v
        })
    };
    let out = drain(Box::new(child.stdout.take().unwrap()));
    let err = drain(Box::new(child.stderr.take().unwrap()));
    let mut killed = false;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            killed = true;
            break child.wait().unwrap();
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let ran = t0.elapsed();
    let o = Output {
        status,
        stdout: out.join().unwrap(),
        stderr: err.join().unwrap(),
    };
    (o, killed, ran)
}

/// Issue item 10: a gateway that accepts the TCP connection and never answers the handshake. The
/// robot used to wait forever; now it gives up after --connect-timeout-ms (default 5 s) and exits 1.
#[cfg(not(target_os = "wasi"))]
#[test]
fn a_gateway_that_never_answers_the_handshake_is_an_error_within_the_connect_timeout() {
    let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("ws://{}", server.local_addr().unwrap());
    let (done, wait) = std::sync::mpsc::channel::<()>();
    let peer = std::thread::spawn(move || {
        // accept, then hold the socket without a byte until the test is over (at most 60 s)
        let (s, _) = server.accept().unwrap();
        let _ = wait.recv_timeout(std::time::Duration::from_secs(60));
        drop(s);
    });
    let (o, killed, ran) = run_bounded(
        &["--video", "-", "--gateway", &url, "--bearing", "0"],
        Some(&y4m(3)),
        std::time::Duration::from_secs(40),
    );
    let _ = done.send(());
    peer.join().unwrap();
    assert!(!killed, "still waiting after {ran:?}: no handshake timeout");
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("no websocket handshake within 5000 ms"),
        "{}",
        text(&o.stderr)
    );
    // the default bound, plus start-up: not much more
    assert!(ran < std::time::Duration::from_secs(20), "{ran:?}");
    // a short bound is a short wait (a listener that never accepts: the kernel completes the TCP
    // connection, nobody answers the handshake)
    let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("ws://{}", server.local_addr().unwrap());
    let (o, killed, ran) = run_bounded(
        &[
            "--video",
            "-",
            "--gateway",
            &url,
            "--bearing",
            "0",
            "--connect-timeout-ms",
            "300",
        ],
        Some(&y4m(3)),
        std::time::Duration::from_secs(40),
    );
    drop(server);
    assert!(!killed && o.status.code() == Some(1), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("no websocket handshake within 300 ms"),
        "{}",
        text(&o.stderr)
    );
    assert!(ran < std::time::Duration::from_secs(10), "{ran:?}");
    // a port where nobody listens is refused at once, naming the gateway
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("ws://127.0.0.1:{port}");
    let (o, killed, ran) = run_bounded(
        &["--video", "-", "--gateway", &url, "--bearing", "0"],
        Some(&y4m(3)),
        std::time::Duration::from_secs(40),
    );
    assert!(!killed && o.status.code() == Some(1), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains(&format!("cannot connect to {url}")),
        "{}",
        text(&o.stderr)
    );
    assert!(ran < std::time::Duration::from_secs(10), "{ran:?}");
}

/// Issue item 10: a gateway that completes the handshake and then never reads nor answers (hung,
/// or SIGSTOPped). The robot used to run the whole clip and exit 0; now the unanswered ping ends it
/// within --link-timeout-ms (default 2 s) with exit 1, and its last command is still a zero.
#[cfg(not(target_os = "wasi"))]
#[test]
fn a_gateway_that_stops_reading_ends_the_run_with_an_error_and_a_zero_last() {
    let server = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("ws://{}", server.local_addr().unwrap());
    let (done, wait) = std::sync::mpsc::channel::<()>();
    let peer = std::thread::spawn(move || {
        use std::io::Read;
        let (s, _) = server.accept().unwrap();
        let mut raw = tungstenite::accept(s).unwrap().into_inner();
        // silent until the robot is gone (at most 90 s), then read what it left in the socket, to
        // its end, without writing a byte (a pong to a closed peer could reset the connection and
        // lose what is still unread), and decode it offline
        let _ = wait.recv_timeout(std::time::Duration::from_secs(90));
        let mut bytes = Vec::new();
        let _ = raw.read_to_end(&mut bytes);
        let mut ws = tungstenite::WebSocket::from_raw_socket(
            Replay(std::io::Cursor::new(bytes)),
            tungstenite::protocol::Role::Server,
            None,
        );
        let mut got = Vec::new();
        while let Ok(m) = ws.read() {
            if let tungstenite::Message::Text(t) = m {
                got.push(serde_json::from_str::<serde_json::Value>(&t).unwrap());
            }
        }
        got
    });
    // paced at 30 fps, the clip lasts 10 s whatever the machine's speed: well past the 2 s bound
    let frames = 300;
    let (o, killed, ran) = run_bounded(
        &[
            "--video",
            "-",
            "--gateway",
            &url,
            "--bearing",
            "0",
            "--json",
            "--pace",
        ],
        Some(&y4m(frames)),
        std::time::Duration::from_secs(80),
    );
    let _ = done.send(());
    let got = peer.join().unwrap();
    assert!(!killed, "{ran:?}: {}", text(&o.stderr));
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("left a ping unanswered") && err.contains("--link-timeout-ms 2000"),
        "{err}"
    );
    let recs = lines(&text(&o.stdout));
    assert!(recs.len() < frames, "ran all {} frames", recs.len());
    // the bound plus a frame or two, not the clip's 10 s (start-up and model load on top)
    assert!(ran < std::time::Duration::from_secs(40), "{ran:?}");
    let tw = twists(&got);
    // the opening zero, one command per frame run, and the last zero
    assert!(
        tw.len() >= recs.len() + 2,
        "{} twists, {} records",
        tw.len(),
        recs.len()
    );
    assert_eq!(tw.last(), Some(&(0.0, 0.0)), "the last command is a zero");
}

/// The bytes a peer received, replayed to a websocket that decodes them (what it would write back
/// is dropped).
#[cfg(not(target_os = "wasi"))]
struct Replay(std::io::Cursor<Vec<u8>>);

#[cfg(not(target_os = "wasi"))]
impl std::io::Read for Replay {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.0.read(buf)
    }
}

#[cfg(not(target_os = "wasi"))]
impl std::io::Write for Replay {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Issue item 11: a Y4M header whose tag starts with a multi-byte character used to panic (exit
/// 101) before the final zero; now it is an error naming the tag, and the robot's last command is
/// a zero.
#[test]
fn a_damaged_y4m_header_is_an_error_and_the_robot_still_gets_its_zero() {
    let bad = b"YUV4MPEG2 W320 H240 \xc3\xa9x\n".to_vec();
    let video = tmp("damaged.y4m");
    std::fs::write(&video, &bad).unwrap();
    for rt in runtimes() {
        let ops = tmp(&format!("damaged-{rt:?}.jsonl"));
        let o = run(
            rt,
            &[
                "--video",
                video.to_str().unwrap(),
                "--gateway",
                ops.to_str().unwrap(),
                "--bearing",
                "0",
            ],
            None,
        );
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{rt:?}: {err}");
        assert!(err.contains("damaged.y4m"), "{err}");
        assert!(err.contains("`\u{e9}x` is not a tag"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        let tw = twists(&ops_file(&ops));
        assert_eq!(
            tw,
            [(0.0, 0.0), (0.0, 0.0)],
            "{rt:?}: a zero first and last"
        );
    }
}

/// Issue item 12: `--pace` with a header rate of F1:100000 used to sleep 1e5 s per frame; frame
/// rates outside 0.1-1000 fps (header or --fps) are now errors, before any frame, with a zero last.
#[test]
fn frame_rates_outside_the_bounds_are_errors_not_sleeps() {
    let good = y4m(3);
    let nl = good.iter().position(|&b| b == b'\n').unwrap();
    let header = String::from_utf8(good[..nl].to_vec()).unwrap();
    assert!(header.contains(" F30:1 "), "{header}");
    let mut slow = header.replace(" F30:1 ", " F1:100000 ").into_bytes();
    slow.extend_from_slice(&good[nl..]);
    let ops = tmp("slow.jsonl");
    let o_ops = ops.to_str().unwrap();
    let (o, killed, ran) = run_bounded(
        &[
            "--video",
            "-",
            "--gateway",
            o_ops,
            "--bearing",
            "0",
            "--pace",
        ],
        Some(&slow),
        std::time::Duration::from_secs(60),
    );
    assert!(!killed, "still sleeping after {ran:?}");
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the frame rate F1:100000 (fps) = 0.00001 is outside [0.1, 1000]"),
        "{err}"
    );
    assert_eq!(twists(&ops_file(&ops)).last(), Some(&(0.0, 0.0)));
    // --fps (for a header without a rate) is bounded alike
    for fps in ["0.01", "5000", "NaN"] {
        let o = run(
            Runtime::Native,
            &[
                "--video",
                "-",
                "--gateway",
                o_ops,
                "--bearing",
                "0",
                "--fps",
                fps,
            ],
            Some(&good),
        );
        assert_eq!(o.status.code(), Some(1), "{fps}");
        assert!(
            text(&o.stderr).contains("--fps = ") && text(&o.stderr).contains("[0.1, 1000]"),
            "{fps}: {}",
            text(&o.stderr)
        );
    }
}

/// Issue item 13: `--bearing 1e308` used to start a turn (wrapped to an arbitrary angle); angles
/// beyond a full turn, and frames smaller than the tracker takes, are errors.
#[test]
fn bearings_beyond_a_turn_and_tiny_videos_are_refused() {
    let video = y4m(3);
    let ops = tmp("bearing.jsonl");
    for b in ["1e308", "361", "-400", "inf"] {
        for rt in runtimes() {
            let o = run(
                rt,
                &[
                    "--video",
                    "-",
                    "--gateway",
                    ops.to_str().unwrap(),
                    "--bearing",
                    b,
                ],
                Some(&video),
            );
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{rt:?} {b}: {err}");
            assert!(
                err.contains("--bearing (degrees) = ") && err.contains("outside [-360, 360]"),
                "{rt:?} {b}: {err}"
            );
        }
    }
    // a negative bearing is a flag value (a turn to the right), and a full turn is in bounds
    for b in ["-90", "-360"] {
        let o = run(
            Runtime::Native,
            &[
                "--video",
                "-",
                "--gateway",
                ops.to_str().unwrap(),
                "--bearing",
                b,
            ],
            Some(&video),
        );
        assert!(o.status.success(), "{b}: {}", text(&o.stderr));
    }
    // a 1x1 video: nothing to track in it
    let mut tiny = b"YUV4MPEG2 W1 H1 F30:1 C444\n".to_vec();
    for _ in 0..3 {
        tiny.extend_from_slice(b"FRAME\n\x80\x80\x80");
    }
    let o = run(
        Runtime::Native,
        &[
            "--video",
            "-",
            "--gateway",
            ops.to_str().unwrap(),
            "--init",
            "0,0,1,1",
        ],
        Some(&tiny),
    );
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("frame is 1x1: the tracker needs at least 16x16"),
        "{err}"
    );
    assert_eq!(twists(&ops_file(&ops)).last(), Some(&(0.0, 0.0)));
}

/// `samples` (interleaved) as a 32-bit float WAV.
fn float_wav(samples: &[f32], channels: u16, rate: u32) -> Vec<u8> {
    let data = (samples.len() * 4) as u32;
    let mut v = Vec::new();
    v.extend_from_slice(b"RIFF");
    v.extend_from_slice(&(36 + data).to_le_bytes());
    v.extend_from_slice(b"WAVEfmt ");
    v.extend_from_slice(&16u32.to_le_bytes());
    v.extend_from_slice(&3u16.to_le_bytes()); // IEEE float
    v.extend_from_slice(&channels.to_le_bytes());
    v.extend_from_slice(&rate.to_le_bytes());
    v.extend_from_slice(&(rate * channels as u32 * 4).to_le_bytes());
    v.extend_from_slice(&(channels * 4).to_le_bytes());
    v.extend_from_slice(&32u16.to_le_bytes());
    v.extend_from_slice(b"data");
    v.extend_from_slice(&data.to_le_bytes());
    v.extend(samples.iter().flat_map(|s| s.to_le_bytes()));
    v
}

/// Issue item 13: a NaN or infinite audio sample used to be heard as silence (the robot ran on,
/// exit 0); it ends the run now with exit 1 naming the file, the sample frame and the channel, and
/// the robot's last command is a zero.
#[test]
fn a_non_finite_audio_sample_stops_the_robot_with_an_error() {
    let video = tmp("nan-audio.y4m");
    std::fs::write(&video, y4m(10)).unwrap();
    let bytes =
        std::fs::read(repo().join("crate/spiketrack/tests/fixtures/audio/respeaker4_white.wav"))
            .unwrap();
    let info = spiketrack::audio::parse_wav_header(&bytes).unwrap();
    let mut samples: Vec<f32> = bytes[info.data_offset..]
        .chunks_exact(2)
        .map(|b| i16::from_le_bytes([b[0], b[1]]) as f32 / 32768.0)
        .collect();
    // sample frame 1000 (62.5 ms: before the video's third frame), microphone 3
    samples[4 * 1000 + 2] = f32::NAN;
    let wav = tmp("nan-audio.wav");
    std::fs::write(&wav, float_wav(&samples, 4, 16000)).unwrap();
    for rt in runtimes() {
        let ops = tmp(&format!("nan-audio-{rt:?}.jsonl"));
        let o = run(
            rt,
            &[
                "--video",
                video.to_str().unwrap(),
                "--audio",
                wav.to_str().unwrap(),
                "--array",
                "respeaker4",
                "--gateway",
                ops.to_str().unwrap(),
            ],
            None,
        );
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{rt:?}: {err}");
        assert!(
            err.contains("nan-audio.wav: audio sample frame 1000, channel 2 is NaN"),
            "{rt:?}: {err}"
        );
        let tw = twists(&ops_file(&ops));
        assert!(tw.len() >= 2, "{rt:?}: {tw:?}");
        assert_eq!(tw.last(), Some(&(0.0, 0.0)), "{rt:?}");
    }
}

/// `robot` natively on `video` against the rosbridge at `url`, turning to bearing 0, the layerwise
/// tracker and the ANN detector (fast enough on a loaded machine), stderr piped.
#[cfg(unix)]
fn signal_run(video: &str, url: &str, extra: &[&str]) -> std::process::Command {
    use std::process::Stdio;
    let mut c = command(Runtime::Native);
    c.arg("robot")
        .args(["--video", video, "--gateway", url, "--bearing", "0"])
        .args(extra)
        .args([
            "--mode",
            "snn",
            "--schedule",
            "layerwise",
            "--detector-mode",
            "ann",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// The child's stderr, read to the end on a thread.
#[cfg(unix)]
fn stderr_of(child: &mut std::process::Child) -> std::thread::JoinHandle<String> {
    use std::io::Read;
    let mut stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    })
}

/// Sends `sig` (`-TERM`, `-INT`) to the child and waits for its exit (killed and failed after 60 s);
/// the status and the time from the signal to the exit.
#[cfg(unix)]
fn signal_and_wait(
    child: &mut std::process::Child,
    sig: &str,
) -> (std::process::ExitStatus, std::time::Duration) {
    use std::time::{Duration, Instant};
    let sent = Instant::now();
    let k = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(k.success(), "kill {sig}");
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            break (s, sent.elapsed());
        }
        if sent.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("still running 60 s after kill {sig}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// SIGTERM and SIGINT (`kill`, systemd, docker stop, Ctrl-C) used to kill the robot loop before
/// its last zero, so the robot kept its last command; now the loop stops at the signal, the drop
/// guard's zero is the last command the gateway gets, and the exit status is 128 + the signal's
/// number (143, 130).
#[cfg(unix)]
#[test]
fn a_stop_signal_ends_the_run_with_a_zero_last_and_128_plus_the_signal() {
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    // paced at 30 fps, 20 s of video at the least (longer on a slow machine): the signal comes first
    let video = tmp("signal.y4m");
    std::fs::write(&video, y4m(600)).unwrap();
    for (sig, name, code) in [("-TERM", "SIGTERM", 143), ("-INT", "SIGINT", 130)] {
        let (url, seen, peer) = rosbridge_peer_watched();
        let mut child = signal_run(video.to_str().unwrap(), &url, &["--pace"])
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        let err = stderr_of(&mut child);
        // until the robot drives: several non-zero commands received (start-up and model load on a
        // loaded machine: a generous bound)
        let t0 = Instant::now();
        let moving = |seen: &std::sync::Mutex<Vec<serde_json::Value>>| {
            twists(&seen.lock().unwrap())
                .iter()
                .filter(|t| **t != (0.0, 0.0))
                .count()
        };
        while moving(&seen) < 3 {
            if t0.elapsed() > Duration::from_secs(180) || child.try_wait().unwrap().is_some() {
                let _ = child.kill();
                let _ = child.wait();
                panic!("{name}: the robot never drove: {}", err.join().unwrap());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let (status, took) = signal_and_wait(&mut child, sig);
        let err = err.join().unwrap();
        let got = peer.join().unwrap();
        assert_eq!(status.code(), Some(code), "{name}: {status:?}: {err}");
        // a frame or two, the zero and the close: a few seconds even on a loaded machine
        assert!(took < Duration::from_secs(10), "{name}: {took:?}: {err}");
        assert!(
            err.contains(&format!("stopped by {name} (exit {code})")),
            "{name}: {err}"
        );
        let tw = twists(&got);
        assert!(tw.iter().any(|t| *t != (0.0, 0.0)), "{name}: {tw:?}");
        assert_eq!(
            tw.last(),
            Some(&(0.0, 0.0)),
            "{name}: the last command is a zero"
        );
    }
}

/// A stop signal while the loop waits for input (a `--video -` pipe that stalled: the read does not
/// return, the loop cannot look at the signal): the robot still gets its zero last, within a few
/// seconds, and the exit status is 143.
#[cfg(unix)]
#[test]
fn a_stop_signal_while_the_video_pipe_stalls_still_sends_the_zero() {
    use std::io::Write;
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    let (url, seen, peer) = rosbridge_peer_watched();
    let mut child = signal_run("-", &url, &[])
        .stdin(Stdio::piped())
        .spawn()
        .unwrap();
    // 20 frames, then the pipe stays open without another byte
    let mut input = child.stdin.take().unwrap();
    input.write_all(&y4m(20)).unwrap();
    input.flush().unwrap();
    let err = stderr_of(&mut child);
    let t0 = Instant::now();
    // the 20 frames' commands, the robot moving: it now waits for frame 21
    while twists(&seen.lock().unwrap()).len() < 1 + 20 {
        if t0.elapsed() > Duration::from_secs(180) || child.try_wait().unwrap().is_some() {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "the robot did not run its 20 frames: {}",
                err.join().unwrap()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(twists(&seen.lock().unwrap())
        .iter()
        .any(|t| *t != (0.0, 0.0)));
    let (status, took) = signal_and_wait(&mut child, "-TERM");
    drop(input);
    let err = err.join().unwrap();
    let got = peer.join().unwrap();
    assert_eq!(status.code(), Some(143), "{status:?}: {err}");
    assert!(took < Duration::from_secs(15), "{took:?}: {err}");
    assert!(err.contains("stopped by SIGTERM (exit 143)"), "{err}");
    assert_eq!(
        twists(&got).last(),
        Some(&(0.0, 0.0)),
        "the last command is a zero"
    );
}
