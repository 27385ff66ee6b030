//! `spiketrack robot`: the whole robot loop on an edge box, one `Session` (the core's per-frame
//! loop): a Y4M video stream (`ffmpeg -i rtsp://... -f yuv4mpegpipe -`), a microphone array's audio
//! (a WAV file, raw PCM or a WAV stream), and a rosbridge v2 gateway that drives the robot
//! (`/cmd_vel` out, `/odom` in). Wake, turn, detect, track, follow, hold at the stop distance,
//! resume beyond it; zero velocity when lost, at the end of the input, and on any error.
//!
//! Timing: frame `k` is at `k / fps` seconds (the Y4M header's rate, or `--fps`); before each frame
//! the audio up to that time is read and fed to the listener, so audio and video stay in step
//! whatever the read speed. `--pace` also holds each frame until its time on the wall clock
//! (recorded input driving a live robot). Under WASI there are no sockets: `--gateway -` or a file
//! path writes the rosbridge operations as JSON lines (pipe them to a websocket client, e.g.
//! `websocat ws://robot:9090`), and without odometry the session does not turn: the detector looks
//! for the speaker at the sound's bearing in view (the core's rule).
use crate::listen::{load_array, AudioStream, PcmArgs};
use crate::source::{Waiting, Y4m};
use anyhow::{anyhow, bail, Context, Result};
use serde_json::{json, Value};
use spiketrack::audio::{ListenConfig, Listener};
use spiketrack::control::Twist;
use spiketrack::session::{Session, SessionConfig};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct RobotArgs {
    /// Y4M video: a file, or `-` for stdin.
    #[arg(long)]
    video: String,
    /// The array's audio: a WAV file, or `-` for stdin (raw PCM, or a WAV stream). Without it the
    /// session starts from --bearing or --init.
    #[arg(long)]
    audio: Option<String>,
    /// The microphone array: a preset (stereo, respeaker4, respeaker6) or a JSON file.
    #[arg(long, default_value = "respeaker4")]
    array: String,
    #[command(flatten)]
    pcm: PcmArgs,
    /// Where the robot is: a rosbridge v2 websocket (`ws://HOST:9090`, native builds), or `-` /
    /// a file path for the rosbridge operations as JSON lines (no odometry).
    #[arg(long)]
    gateway: String,
    /// Token for the gateway (default: the environment variable SPIKETRACK_GATEWAY_TOKEN, which
    /// other users of the machine cannot see, unlike arguments).
    #[arg(long)]
    token: Option<String>,
    /// Start as if a wake came from this bearing (degrees, counter-clockwise from straight ahead)
    /// instead of listening for one.
    #[arg(long)]
    bearing: Option<f64>,
    /// Start from this box x,y,w,h on the second frame instead (the paper's manual mode: motion
    /// from frame 1, the template from frame 2, tracking from frame 3).
    #[arg(long)]
    init: Option<String>,
    /// Frame rate when the Y4M header gives none (default 30).
    #[arg(long)]
    fps: Option<f64>,
    /// Hold each frame until its time on the wall clock.
    #[arg(long)]
    pace: bool,
    /// Odometry older than this is not used, ms.
    #[arg(long, default_value_t = 500)]
    odom_timeout_ms: u64,
    /// One JSON record per frame on stdout (with `-` as --gateway: on stderr).
    #[arg(long)]
    json: bool,
    /// Session settings as JSON (`session::SessionConfig`: pursuit, turn, select, lost); unset
    /// fields keep their defaults; the --hfov, --target-height and --stop-distance flags win.
    #[arg(long)]
    config: Option<String>,
    /// The person detector: a .safetensors with its .json (default: the embedded FastestDet).
    #[arg(long)]
    detector: Option<PathBuf>,
    /// Detector mode: ann (default: the detector's SNN finds far fewer people today, person recall
    /// 0.281 against the ANN's 0.529 at its T = 32, models/detector/MODEL_CARD.md) or snn.
    #[arg(long, default_value = "ann")]
    detector_mode: String,
    /// Detector SNN length T (default: the detector's).
    #[arg(long)]
    detector_timesteps: Option<u32>,
    #[command(flatten)]
    pub model: crate::ModelArgs,
    #[command(flatten)]
    pub pursuit: crate::PursuitArgs,
}

/// Where the velocity commands go and the odometry comes from.
trait Link {
    /// Sends one rosbridge operation.
    fn send(&mut self, op: &Value) -> Result<()>;
    /// The latest odometry yaw (radians) received so far, and how old it is.
    fn yaw(&mut self) -> Result<Option<(f64, std::time::Duration)>>;
    /// Whether odometry can arrive at all.
    fn has_odometry(&self) -> bool;
    /// Ends the link cleanly (after the last zero).
    fn close(&mut self) {}
}

/// rosbridge operations as JSON lines (stdout or a file).
struct Lines(Box<dyn Write>);

impl Link for Lines {
    fn send(&mut self, op: &Value) -> Result<()> {
        writeln!(self.0, "{op}").context("cannot write the rosbridge operations")?;
        self.0.flush()?;
        Ok(())
    }
    fn yaw(&mut self) -> Result<Option<(f64, std::time::Duration)>> {
        Ok(None)
    }
    fn has_odometry(&self) -> bool {
        false
    }
}

#[cfg(not(target_os = "wasi"))]
mod ws {
    use super::Link;
    use anyhow::{anyhow, Context, Result};
    use serde_json::Value;
    use std::net::TcpStream;
    use std::time::{Duration, Instant};
    use tungstenite::{stream::MaybeTlsStream, Message, WebSocket};

    /// Yaw of a quaternion (REP 103: z up).
    pub fn yaw_of(q: &Value) -> Option<f64> {
        let g = |k: &str| q.get(k).and_then(Value::as_f64);
        let (x, y, z, w) = (g("x")?, g("y")?, g("z")?, g("w")?);
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        yaw.is_finite().then_some(yaw)
    }

    /// A rosbridge v2 websocket: publishes, and keeps the latest `/odom` yaw.
    pub struct Ws {
        sock: WebSocket<MaybeTlsStream<TcpStream>>,
        yaw: Option<(f64, Instant)>,
    }

    impl Ws {
        pub fn connect(url: &str, token: Option<&str>) -> Result<Ws> {
            let mut req = tungstenite::client::IntoClientRequest::into_client_request(url)
                .with_context(|| format!("--gateway {url}"))?;
            if let Some(t) = token {
                req.headers_mut().insert(
                    "Authorization",
                    format!("Bearer {t}")
                        .parse()
                        .map_err(|_| anyhow!("the token is not a valid header value"))?,
                );
            }
            let (sock, _) =
                tungstenite::connect(req).with_context(|| format!("cannot connect to {url}"))?;
            if let MaybeTlsStream::Plain(s) = sock.get_ref() {
                // reads must not wait: odometry is polled between frames
                s.set_nonblocking(true)?;
            }
            Ok(Ws { sock, yaw: None })
        }
    }

    fn would_block(e: &tungstenite::Error) -> bool {
        matches!(e, tungstenite::Error::Io(io) if io.kind() == std::io::ErrorKind::WouldBlock)
    }

    impl Link for Ws {
        fn send(&mut self, op: &Value) -> Result<()> {
            let m = Message::Text(op.to_string().into());
            match self.sock.send(m) {
                Ok(()) => Ok(()),
                Err(e) if would_block(&e) => {
                    // queued: flush until it is out (a stalled gateway errors out)
                    let until = Instant::now() + Duration::from_secs(2);
                    loop {
                        match self.sock.flush() {
                            Ok(()) => return Ok(()),
                            Err(e) if would_block(&e) && Instant::now() < until => {
                                std::thread::sleep(Duration::from_millis(1))
                            }
                            Err(e) => return Err(anyhow!("the gateway: {e}")),
                        }
                    }
                }
                Err(e) => Err(anyhow!("the gateway: {e}")),
            }
        }

        fn yaw(&mut self) -> Result<Option<(f64, Duration)>> {
            loop {
                match self.sock.read() {
                    Ok(Message::Text(t)) => {
                        let Ok(v) = serde_json::from_str::<Value>(&t) else {
                            continue;
                        };
                        if v["op"] == "publish" && v["topic"] == "/odom" {
                            if let Some(y) = yaw_of(&v["msg"]["pose"]["pose"]["orientation"]) {
                                self.yaw = Some((y, Instant::now()));
                            }
                        } else if v["op"] == "status" && v["level"] == "error" {
                            eprintln!("gateway: {}", v["msg"]);
                        }
                    }
                    Ok(Message::Close(_)) => return Err(anyhow!("the gateway closed the link")),
                    Ok(_) => {}
                    Err(e) if would_block(&e) => break,
                    Err(e) => return Err(anyhow!("the gateway: {e}")),
                }
            }
            Ok(self.yaw.map(|(y, at)| (y, at.elapsed())))
        }

        fn has_odometry(&self) -> bool {
            true
        }

        fn close(&mut self) {
            let _ = self.sock.close(None);
            let until = Instant::now() + Duration::from_millis(500);
            // until the peer answers the close (or a moment passes)
            while Instant::now() < until {
                match self.sock.read() {
                    Err(e) if would_block(&e) => std::thread::sleep(Duration::from_millis(2)),
                    Err(_) => break,
                    Ok(_) => {}
                }
            }
        }
    }
}

fn twist_op(t: Twist) -> Value {
    json!({"op": "publish", "topic": "/cmd_vel",
           "msg": {"linear": {"x": t.linear_x, "y": 0.0, "z": 0.0},
                   "angular": {"x": 0.0, "y": 0.0, "z": t.angular_z}}})
}

fn open_link(a: &RobotArgs) -> Result<Box<dyn Link>> {
    let g = a.gateway.as_str();
    let mut link: Box<dyn Link> = if g.starts_with("ws://") || g.starts_with("wss://") {
        #[cfg(not(target_os = "wasi"))]
        {
            let token = a
                .token
                .clone()
                .or_else(|| std::env::var("SPIKETRACK_GATEWAY_TOKEN").ok());
            Box::new(ws::Ws::connect(g, token.as_deref())?)
        }
        #[cfg(target_os = "wasi")]
        {
            bail!("--gateway {g}: WASI has no sockets; use --gateway - (JSON lines on stdout) or a file path")
        }
    } else if g == "-" {
        Box::new(Lines(Box::new(std::io::stdout())))
    } else {
        let f = std::fs::File::create(g).with_context(|| format!("cannot create {g}"))?;
        Box::new(Lines(Box::new(std::io::LineWriter::new(f))))
    };
    link.send(
        &json!({"op": "advertise", "id": "advertise:/cmd_vel:robot", "topic": "/cmd_vel",
                      "type": "geometry_msgs/Twist"}),
    )?;
    link.send(
        &json!({"op": "subscribe", "id": "subscribe:/odom:robot", "topic": "/odom",
                      "type": "nav_msgs/Odometry", "throttle_rate": 0}),
    )?;
    link.send(&twist_op(Twist::default()))?;
    Ok(link)
}

pub fn run(a: RobotArgs) -> Result<()> {
    let mut link = open_link(&a)?;
    let r = run_loop(&a, link.as_mut());
    // whatever happened, the robot stops
    let zero = link.send(&twist_op(Twist::default()));
    link.close();
    r.and(zero)
}

fn run_loop(a: &RobotArgs, link: &mut dyn Link) -> Result<()> {
    let mut cfg: SessionConfig = match &a.config {
        Some(j) => serde_json::from_str(j).context("--config")?,
        None => SessionConfig::default(),
    };
    cfg.pursuit = crate::PursuitArgs::apply(&a.pursuit, cfg.pursuit.clone());
    let m = &a.model;
    let tracker = crate::model::build(
        m.model.as_deref(),
        &crate::model::mode_spec(&m.mode, m.schedule.as_deref()),
        m.timesteps,
        &m.motion,
    )?;
    let detector = crate::detect::load(
        a.detector.as_deref(),
        &a.detector_mode,
        a.detector_timesteps,
        None,
    )?;
    let mut session = Session::new(tracker, cfg)?.with_detector(Box::new(detector))?;
    let mut audio = match &a.audio {
        Some(input) => {
            let array = load_array(&a.array)?;
            let s = AudioStream::open(input, false, &a.pcm, array.mics.len())?;
            let l = Listener::new(array, s.spec, ListenConfig::default())
                .with_context(|| format!("{}: --array {}", s.name(), a.array))?;
            session = session.with_listener(l);
            Some(s)
        }
        None => None,
    };
    let init = a.init.as_deref().map(crate::track::parse_box).transpose()?;
    match (a.bearing, &init, &audio) {
        (Some(_), Some(_), _) => bail!("--bearing and --init are two ways in: give one"),
        (None, None, None) => {
            bail!("nothing starts the session: give --audio (wake on speech), --bearing or --init")
        }
        _ => {}
    }
    if init.is_none() {
        session.listen();
    }
    let started = std::time::Instant::now();
    session.set_clock(std::sync::Arc::new(move || {
        started.elapsed().as_secs_f64() * 1e3
    }));
    let reader: Box<dyn std::io::BufRead> = if a.video == "-" {
        Box::new(std::io::BufReader::new(Waiting(std::io::stdin())))
    } else {
        let f =
            std::fs::File::open(&a.video).with_context(|| format!("{}: cannot open", a.video))?;
        Box::new(std::io::BufReader::new(f))
    };
    let mut video = Y4m::new(reader).with_context(|| a.video.clone())?;
    let fps = video.fps.or(a.fps).unwrap_or(30.0);
    if !(fps.is_finite() && fps > 0.0) {
        bail!("--fps {fps} must be positive");
    }
    if link.has_odometry() {
        // a turn needs the robot's yaw: give the gateway's /odom a moment to arrive
        let until = std::time::Instant::now() + std::time::Duration::from_secs(1);
        while link.yaw()?.is_none() && std::time::Instant::now() < until {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        if link.yaw()?.is_none() {
            eprintln!("warning: no /odom from the gateway within 1 s: the robot will not turn to sounds (the detector looks at the sound's bearing in view instead)");
        }
    }
    let records_to_stderr = a.gateway == "-";
    let odom_timeout = std::time::Duration::from_millis(a.odom_timeout_ms);
    let mut samples = Vec::new();
    let mut k = 0usize;
    let mut wakes = 0usize;
    let mut audio_ended = false;
    while let Some(frame) = video
        .next_frame()
        .with_context(|| format!("{} frame {}", a.video, k + 1))?
    {
        let t = k as f64 / fps;
        if a.pace {
            let ahead = t - started.elapsed().as_secs_f64();
            if ahead > 0.0 {
                std::thread::sleep(std::time::Duration::from_secs_f64(ahead));
            }
        }
        let yaw = link
            .yaw()?
            .filter(|(_, age)| *age <= odom_timeout)
            .map(|(y, _)| y);
        session.odometry(yaw);
        if let Some(s) = audio.as_mut() {
            // the audio up to this frame's time, in blocks
            let want = (t * s.spec.rate as f64).round() as u64;
            while s.frames < want {
                let n = s.read((want - s.frames).min(4096) as usize, &mut samples)?;
                let heard = if n > 0 {
                    session.audio_f32(&samples)?
                } else if !audio_ended {
                    // the end of the audio closes the open utterance
                    audio_ended = true;
                    session.audio_end()?
                } else {
                    Vec::new()
                };
                for w in heard {
                    wakes += 1;
                    eprintln!(
                        "wake {:.2}-{:.2} s at azimuth {:.1} deg (confidence {:.2}): {}",
                        w.start_s,
                        w.end_s,
                        w.azimuth_deg,
                        w.confidence,
                        session.phase().name()
                    );
                }
                if n == 0 {
                    break;
                }
            }
        }
        if k == 0 {
            if let Some(b) = a.bearing {
                session.wake(b.to_radians())?;
            }
        }
        if k == 1 {
            if let Some(b) = init {
                session.select(b)?;
            }
        }
        let view = frame.view()?;
        let rec = session
            .frame(&view, t)
            .with_context(|| format!("{} frame {}", a.video, k + 1))?;
        link.send(&twist_op(rec.cmd))?;
        if a.json {
            let line = serde_json::to_string(&rec)?;
            if records_to_stderr {
                eprintln!("{line}");
            } else {
                println!("{line}");
            }
        }
        k += 1;
    }
    if k == 0 {
        return Err(anyhow!("{}: no frames", a.video));
    }
    eprintln!(
        "{k} frames ({:.1} s of video) in {:.1} s, {wakes} wake(s), last phase {}",
        k as f64 / fps,
        started.elapsed().as_secs_f64(),
        session.phase().name()
    );
    Ok(())
}
