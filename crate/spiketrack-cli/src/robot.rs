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
use crate::listen::{finite_prefix, load_array, AudioStream, PcmArgs};
use crate::source::{Waiting, Y4m};
use anyhow::{anyhow, bail, Context, Result};
use serde_json::{json, Value};
use spiketrack::audio::{ListenConfig, Listener};
use spiketrack::control::Twist;
use spiketrack::{Session, SessionConfig};
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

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
    /// instead of listening for one; within +-360 (negative: to the right, `--bearing -30`).
    #[arg(long, allow_negative_numbers = true)]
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
    /// Longest wait for the gateway's TCP connection and websocket handshake together, ms.
    #[arg(long, default_value_t = 5000)]
    connect_timeout_ms: u64,
    /// The link is dead (the robot stops, the exit status is 1) when the gateway leaves a websocket
    /// ping unanswered this long, or a command cannot be written for this long, ms.
    #[arg(long, default_value_t = 2000)]
    link_timeout_ms: u64,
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
    /// Detector mode: ann (default: the detector's SNN, T = 4, finds about as many people, person
    /// recall 0.512 against the ANN's 0.529, but spends 1.17x the ANN's energy and misses people in
    /// dark frames, models/detector/MODEL_CARD.md) or snn.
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

/// The stop signals (SIGINT, SIGTERM, SIGHUP: Ctrl-C, `kill`, systemd, docker stop). Their
/// handlers only record the first one that came (one atomic operation: async-signal-safe); the
/// loop looks at it every frame and in its waits, stops the robot through its normal way out (the
/// drop guard's zero last, the link closed) and the process exits with 128 + the signal's number.
/// A later signal changes nothing, so it cannot cut the zero short. WASI has no signals.
pub mod signals {
    use std::sync::atomic::{AtomicI32, Ordering};

    /// The first stop signal caught, 0 while none.
    static CAUGHT: AtomicI32 = AtomicI32::new(0);

    /// Installs the handlers (natively, on Unix; elsewhere there is nothing to catch).
    pub fn install() -> anyhow::Result<()> {
        #[cfg(unix)]
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            // SAFETY: the action is a single lock-free atomic compare-exchange: no allocation, no
            // lock, no I/O, so it is async-signal-safe
            unsafe {
                signal_hook_registry::register(sig, move || {
                    let _ = CAUGHT.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
                })
            }
            .map_err(|e| anyhow::anyhow!("cannot install the {} handler: {e}", name(sig)))?;
        }
        Ok(())
    }

    /// The stop signal caught so far.
    pub fn caught() -> Option<Signalled> {
        match CAUGHT.load(Ordering::SeqCst) {
            0 => None,
            sig => Some(Signalled(sig)),
        }
    }

    /// The stop signal caught so far, as the error that ends the run.
    pub fn check() -> anyhow::Result<()> {
        caught().map_or(Ok(()), |s| Err(s.into()))
    }

    #[cfg(unix)]
    fn name(sig: i32) -> String {
        match sig {
            libc::SIGINT => "SIGINT".into(),
            libc::SIGTERM => "SIGTERM".into(),
            libc::SIGHUP => "SIGHUP".into(),
            n => format!("signal {n}"),
        }
    }

    #[cfg(not(unix))]
    fn name(sig: i32) -> String {
        format!("signal {sig}")
    }

    /// The run was ended by a stop signal: the exit status is 128 + its number.
    #[derive(Debug)]
    pub struct Signalled(pub i32);

    impl Signalled {
        pub fn exit_code(&self) -> u8 {
            (128 + self.0).clamp(0, 255) as u8
        }
    }

    impl std::fmt::Display for Signalled {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "stopped by {} (exit {})", name(self.0), self.exit_code())
        }
    }

    impl std::error::Error for Signalled {}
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
struct Lines(Box<dyn Write + Send>);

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
    use anyhow::{anyhow, bail, Context, Result};
    use serde_json::Value;
    use std::net::{TcpStream, ToSocketAddrs};
    use std::time::{Duration, Instant};
    use tungstenite::{HandshakeError, Message, WebSocket};

    /// Yaw of a quaternion (REP 103: z up).
    pub fn yaw_of(q: &Value) -> Option<f64> {
        let g = |k: &str| q.get(k).and_then(Value::as_f64);
        let (x, y, z, w) = (g("x")?, g("y")?, g("z")?, g("w")?);
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        yaw.is_finite().then_some(yaw)
    }

    /// A rosbridge v2 websocket: publishes, keeps the latest `/odom` yaw, and watches that the
    /// gateway is alive: a ping every quarter of the link timeout, and the link is dead when one
    /// stays unanswered for the whole timeout (a gateway that stopped reading, or was stopped).
    pub struct Ws {
        sock: WebSocket<TcpStream>,
        yaw: Option<(f64, Instant)>,
        timeout: Duration,
        /// When the last ping went out, and whether its pong is still awaited.
        pinged: Instant,
        awaiting: bool,
    }

    fn timed_out(e: &std::io::Error) -> bool {
        matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        )
    }

    impl Ws {
        /// Connects within `connect` (TCP connection and websocket handshake together; a gateway
        /// that accepts and never answers is an error, not a hang); `timeout` is the link's
        /// liveness bound afterwards.
        pub fn connect(
            url: &str,
            token: Option<&str>,
            connect: Duration,
            timeout: Duration,
        ) -> Result<Ws> {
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
            let uri = req.uri().clone();
            if uri.scheme_str() != Some("ws") {
                bail!("--gateway {url}: this build has no TLS: use ws:// (e.g. through an ssh tunnel)");
            }
            let host = uri
                .host()
                .ok_or_else(|| anyhow!("--gateway {url}: no host"))?
                .trim_start_matches('[')
                .trim_end_matches(']');
            let port = uri.port_u16().unwrap_or(80);
            let ms = connect.as_millis();
            let deadline = Instant::now() + connect;
            let left = || {
                deadline
                    .checked_duration_since(Instant::now())
                    .filter(|d| !d.is_zero())
            };
            let mut last = None;
            let mut stream = None;
            for addr in (host, port)
                .to_socket_addrs()
                .with_context(|| format!("--gateway {url}: cannot resolve {host}"))?
            {
                let Some(d) = left() else { break };
                super::signals::check()?;
                match TcpStream::connect_timeout(&addr, d) {
                    Ok(s) => {
                        stream = Some(s);
                        break;
                    }
                    Err(e) => last = Some(e),
                }
            }
            let stream = match (stream, last) {
                (Some(s), _) => s,
                (None, Some(e)) if !timed_out(&e) => {
                    return Err(e).with_context(|| format!("cannot connect to {url}"))
                }
                _ => bail!("cannot connect to {url}: no TCP connection within {ms} ms (--connect-timeout-ms)"),
            };
            super::signals::check()?;
            stream.set_nodelay(true)?;
            let handshake_timeout = || {
                anyhow!("cannot connect to {url}: no websocket handshake within {ms} ms (--connect-timeout-ms)")
            };
            // in steps of at most 50 ms, so that a stop signal is seen while the handshake waits
            let bound = |s: &TcpStream| -> Result<()> {
                super::signals::check()?;
                let d = left().ok_or_else(handshake_timeout)?;
                let d = d.min(Duration::from_millis(50));
                s.set_read_timeout(Some(d))?;
                s.set_write_timeout(Some(d))?;
                Ok(())
            };
            bound(&stream)?;
            // a read that times out interrupts the handshake; it goes on while time is left
            let mut step = tungstenite::client(req, stream);
            let sock = loop {
                match step {
                    Ok((sock, _)) => break sock,
                    Err(HandshakeError::Interrupted(mid)) => {
                        bound(mid.get_ref().get_ref())?;
                        step = mid.handshake();
                    }
                    Err(HandshakeError::Failure(tungstenite::Error::Io(e))) if timed_out(&e) => {
                        return Err(handshake_timeout())
                    }
                    Err(HandshakeError::Failure(e)) => {
                        return Err(anyhow!("cannot connect to {url}: {e}"))
                    }
                }
            };
            let s = sock.get_ref();
            s.set_read_timeout(None)?;
            s.set_write_timeout(None)?;
            // reads must not wait: odometry is polled between frames
            s.set_nonblocking(true)?;
            Ok(Ws {
                sock,
                yaw: None,
                timeout,
                pinged: Instant::now(),
                awaiting: false,
            })
        }

        /// The link's liveness, after everything that has arrived was read: a ping unanswered for
        /// the timeout is a dead link; otherwise a new ping when a quarter of it has passed.
        fn alive(&mut self) -> Result<()> {
            let since = self.pinged.elapsed();
            if self.awaiting {
                if since > self.timeout {
                    bail!(
                        "the gateway left a ping unanswered for {} ms (--link-timeout-ms {}): the link is dead",
                        since.as_millis(),
                        self.timeout.as_millis()
                    );
                }
            } else if since >= self.timeout / 4 {
                match self.sock.send(Message::Ping(Vec::new().into())) {
                    Ok(()) => {}
                    Err(e) if would_block(&e) => {} // queued: goes out with the next write
                    Err(e) => return Err(anyhow!("the gateway: {e}")),
                }
                self.pinged = Instant::now();
                self.awaiting = true;
            }
            Ok(())
        }

        /// Flushes what is queued within the link timeout (a gateway that stopped reading errors).
        fn flush(&mut self) -> Result<()> {
            let until = Instant::now() + self.timeout;
            loop {
                match self.sock.flush() {
                    Ok(()) => return Ok(()),
                    Err(e) if would_block(&e) && Instant::now() < until => {
                        std::thread::sleep(Duration::from_millis(1))
                    }
                    Err(e) if would_block(&e) => bail!(
                        "the gateway took no data for {} ms (--link-timeout-ms): the link is dead",
                        self.timeout.as_millis()
                    ),
                    Err(e) => return Err(anyhow!("the gateway: {e}")),
                }
            }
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
                // queued: flush until it is out
                Err(e) if would_block(&e) => self.flush(),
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
                    Ok(Message::Pong(_)) => self.awaiting = false,
                    Ok(Message::Close(_)) => return Err(anyhow!("the gateway closed the link")),
                    Ok(_) => {}
                    Err(e) if would_block(&e) => break,
                    Err(e) => return Err(anyhow!("the gateway: {e}")),
                }
            }
            self.alive()?;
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

fn open_link(a: &RobotArgs) -> Result<Box<dyn Link + Send>> {
    let g = a.gateway.as_str();
    let mut link: Box<dyn Link + Send> = if g.starts_with("ws://") || g.starts_with("wss://") {
        #[cfg(not(target_os = "wasi"))]
        {
            let token = a
                .token
                .clone()
                .or_else(|| std::env::var("SPIKETRACK_GATEWAY_TOKEN").ok());
            let ms = std::time::Duration::from_millis;
            Box::new(ws::Ws::connect(
                g,
                token.as_deref(),
                ms(a.connect_timeout_ms),
                ms(a.link_timeout_ms),
            )?)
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
    check_args(&a)?;
    signals::install()?;
    let link = Shared(Arc::new(Mutex::new(open_link(&a)?)));
    watch_signals(link.clone());
    guarded(link, |link| run_loop(&a, link))
}

/// How long the loop has to stop after a signal before [`watch_signals`] stops the robot itself.
#[cfg(unix)]
const STUCK: std::time::Duration = std::time::Duration::from_secs(3);

/// The fallback for a loop that cannot look at the signal flag: a read of the video or the audio
/// that blocks (a stalled `--video -` pipe; the handlers restart interrupted reads). When the loop
/// has not ended [`STUCK`] after a signal, this thread sends the zero itself, holding the link so
/// that nothing can follow it, closes the link and exits with the signal's status.
fn watch_signals(link: Shared) {
    #[cfg(unix)]
    std::thread::spawn(move || {
        let caught = loop {
            if let Some(s) = signals::caught() {
                break s;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        std::thread::sleep(STUCK);
        let mut l = link.lock();
        let zero = l.send(&twist_op(Twist::default()));
        l.close();
        match zero {
            Ok(()) => eprintln!(
                "{caught}: the loop was waiting for input; the robot was sent its last zero and the link closed"
            ),
            Err(z) => eprintln!("error: the last zero could not be written: {z:#}: {caught}"),
        }
        std::process::exit(caught.exit_code().into());
    });
    #[cfg(not(unix))]
    let _ = link;
}

/// What can be checked before the link opens: the numbers of the flags.
fn check_args(a: &RobotArgs) -> Result<()> {
    use spiketrack::limits;
    if let Some(b) = a.bearing {
        limits::check_angle_deg("--bearing (degrees)", b)?;
    }
    if let Some(f) = a.fps {
        limits::check_fps("--fps", f)?;
    }
    for (flag, ms) in [
        ("--connect-timeout-ms", a.connect_timeout_ms),
        ("--link-timeout-ms", a.link_timeout_ms),
    ] {
        if !(1..=3_600_000).contains(&ms) {
            bail!("{flag} {ms}: 1 ms to one hour");
        }
    }
    Ok(())
}

/// The link, shared with the panic hook of [`guarded`].
#[derive(Clone)]
struct Shared(Arc<Mutex<Box<dyn Link + Send>>>);

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Box<dyn Link + Send>> {
        // a panic while it was held (the hook sent what it could): the link itself is still usable
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl Link for Shared {
    fn send(&mut self, op: &Value) -> Result<()> {
        self.lock().send(op)
    }
    fn yaw(&mut self) -> Result<Option<(f64, std::time::Duration)>> {
        self.lock().yaw()
    }
    fn has_odometry(&self) -> bool {
        self.lock().has_odometry()
    }
    fn close(&mut self) {
        self.lock().close()
    }
}

/// The robot's last zero, and the link's close, when this is dropped or [`Stop::now`] is called
/// (whichever comes first): so a `?`, an error, a clean end and an unwinding panic all leave the
/// robot stopped.
struct Stop(Option<Shared>);

impl Stop {
    /// Sends the zero and closes the link now; the zero's error when it could not be written.
    fn now(&mut self) -> Result<()> {
        let Some(mut link) = self.0.take() else {
            return Ok(());
        };
        let zero = link.send(&twist_op(Twist::default()));
        link.close();
        zero
    }
}

impl Drop for Stop {
    fn drop(&mut self) {
        let _ = self.now();
    }
}

/// Runs `body` on the link so that the robot gets a zero last on every way out. A drop guard
/// ([`Stop`]) sends it when `body` returns (an error or not; the zero's own error is returned when
/// `body` succeeded) and, natively, when a panic unwinds out of `body`, the panic becoming an
/// error (exit 1). The panic hook also sends one before anything unwinds, which is the zero where
/// panics abort (wasm32). A panic inside a link call (the link locked) leaves the hook nothing to
/// send on; the guard still sends its zero as the panic unwinds.
fn guarded(link: Shared, body: impl FnOnce(&mut dyn Link) -> Result<()>) -> Result<()> {
    type Hook = dyn Fn(&std::panic::PanicHookInfo<'_>) + Send + Sync;
    let before: Arc<Hook> = Arc::from(std::panic::take_hook());
    let (hook_link, hook_before) = (link.clone(), before.clone());
    std::panic::set_hook(Box::new(move |info| {
        if let Ok(mut l) = hook_link.0.try_lock() {
            let _ = l.send(&twist_op(Twist::default()));
        }
        hook_before(info);
    }));
    let mut inner = link;
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut stop = Stop(Some(inner.clone()));
        let r = body(&mut inner);
        // whatever happened, the robot stops (on a panic: in `stop`'s drop, as it unwinds)
        let zero = stop.now();
        match (r, zero) {
            // the run's error first; the zero's after it (a signal's exit status is kept)
            (Err(e), Err(z)) => {
                Err(e.context(format!("the last zero could not be written: {z:#}")))
            }
            (r, zero) => r.and(zero),
        }
    }));
    std::panic::set_hook(Box::new(move |info| before(info)));
    r.unwrap_or_else(|p| {
        let what = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(anyhow!(
            "internal error (a panic, the robot was stopped): {what}"
        ))
    })
}

/// Waits until `t_s` seconds after `started` (--pace), reading the link meanwhile so that its
/// liveness is watched while the frame waits (a slow frame rate is no blind spot), and ends at a
/// stop signal.
fn pace(link: &mut dyn Link, started: std::time::Instant, t_s: f64) -> Result<()> {
    loop {
        signals::check()?;
        let ahead = t_s - started.elapsed().as_secs_f64();
        if !(ahead.is_finite() && ahead > 0.0) {
            return Ok(());
        }
        std::thread::sleep(std::time::Duration::from_secs_f64(ahead.min(0.05)));
        link.yaw()?;
    }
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
        &m.mode.spec(),
        m.mode.timesteps,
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
    // the header's rate is checked by the reader, --fps by check_args
    let fps = video.fps.or(a.fps).unwrap_or(30.0);
    if link.has_odometry() {
        // a turn needs the robot's yaw: give the gateway's /odom a moment to arrive
        let until = std::time::Instant::now() + std::time::Duration::from_secs(1);
        while link.yaw()?.is_none() && std::time::Instant::now() < until {
            signals::check()?;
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
        // a stop signal ends the run here (the guard's zero is the last command)
        signals::check()?;
        let t = k as f64 / fps;
        if a.pace {
            pace(link, started, t)?;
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
                // the frames before a NaN or infinite sample are heard (and their wakes printed)
                // before its error
                let mut refused = None;
                let heard = if n > 0 {
                    let (good, bad) = finite_prefix(&samples, s.spec.channels);
                    let mut heard = Vec::new();
                    for part in [good, bad].into_iter().filter(|p| !p.is_empty()) {
                        match session.audio_f32(part) {
                            Ok(h) => heard.extend(h),
                            Err(e) => {
                                refused =
                                    Some(anyhow::Error::from(e).context(s.name().to_string()));
                                break;
                            }
                        }
                    }
                    heard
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
                if let Some(e) = refused {
                    return Err(e);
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
    // a signal that came while the last frame was read (Ctrl-C also ends an ffmpeg upstream)
    signals::check()?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A link that records what it is sent.
    struct Record(Arc<Mutex<Vec<Value>>>);

    impl Link for Record {
        fn send(&mut self, op: &Value) -> Result<()> {
            self.0.lock().unwrap().push(op.clone());
            Ok(())
        }
        fn yaw(&mut self) -> Result<Option<(f64, std::time::Duration)>> {
            Ok(None)
        }
        fn has_odometry(&self) -> bool {
            false
        }
    }

    fn zero() -> Value {
        twist_op(Twist::default())
    }

    fn go() -> Value {
        twist_op(Twist {
            linear_x: 0.5,
            angular_z: 0.2,
        })
    }

    fn recorded() -> (Shared, Arc<Mutex<Vec<Value>>>) {
        let ops = Arc::new(Mutex::new(Vec::new()));
        let link: Box<dyn Link + Send> = Box::new(Record(ops.clone()));
        (Shared(Arc::new(Mutex::new(link))), ops)
    }

    /// The panic hook is the process's: these tests take turns.
    static SERIAL: Mutex<()> = Mutex::new(());

    #[test]
    fn a_panic_in_the_loop_sends_a_zero_from_the_hook_and_again_after_it() {
        let _turn = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        let (link, ops) = recorded();
        /// Marks when unwinding reaches the loop's frame.
        struct Unwound(Arc<Mutex<Vec<Value>>>);
        impl Drop for Unwound {
            fn drop(&mut self) {
                self.0.lock().unwrap().push(json!("unwound"));
            }
        }
        let mark = ops.clone();
        let r = guarded(link, move |l| {
            let _u = Unwound(mark);
            l.send(&go())?;
            panic!("a bug in the loop");
        });
        let e = r.unwrap_err().to_string();
        assert!(e.contains("a panic, the robot was stopped"), "{e}");
        assert!(e.contains("a bug in the loop"), "{e}");
        // the hook's zero comes before the stack unwinds (so also where panics abort), and the
        // drop guard's as it unwinds past `body`
        assert_eq!(
            *ops.lock().unwrap(),
            [go(), zero(), json!("unwound"), zero()]
        );
    }

    /// A link whose `send` panics on a `"boom"` operation (after recording it).
    struct Boom(Arc<Mutex<Vec<Value>>>);

    impl Link for Boom {
        fn send(&mut self, op: &Value) -> Result<()> {
            self.0.lock().unwrap().push(op.clone());
            if op == &json!("boom") {
                panic!("a bug in the link");
            }
            Ok(())
        }
        fn yaw(&mut self) -> Result<Option<(f64, std::time::Duration)>> {
            Ok(None)
        }
        fn has_odometry(&self) -> bool {
            false
        }
    }

    #[test]
    fn a_panic_inside_a_link_call_still_gets_the_drop_guards_zero() {
        let _turn = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        let ops = Arc::new(Mutex::new(Vec::new()));
        let link: Box<dyn Link + Send> = Box::new(Boom(ops.clone()));
        let r = guarded(Shared(Arc::new(Mutex::new(link))), |l| {
            l.send(&go())?;
            l.send(&json!("boom"))
        });
        let e = r.unwrap_err().to_string();
        assert!(e.contains("a bug in the link"), "{e}");
        // the hook found the link locked (the panic was inside it): only the guard's zero
        assert_eq!(*ops.lock().unwrap(), [go(), json!("boom"), zero()]);
    }

    #[test]
    fn errors_and_clean_ends_get_a_zero_last_and_keep_the_error() {
        let _turn = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        for fail in [false, true] {
            let (link, ops) = recorded();
            let r = guarded(link, |l| {
                l.send(&go())?;
                if fail {
                    bail!("frame 3: truncated");
                }
                Ok(())
            });
            assert_eq!(r.is_err(), fail);
            if fail {
                assert_eq!(r.unwrap_err().to_string(), "frame 3: truncated");
            }
            assert_eq!(*ops.lock().unwrap(), [go(), zero()]);
        }
    }
}
