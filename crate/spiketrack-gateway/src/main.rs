//! `spiketrack-gateway`: the rosbridge v2 compatible robot gateway.
use anyhow::{bail, Context, Result};
use clap::Parser;
use spiketrack_gateway::hub::EStopRelease;
use spiketrack_gateway::robot::{Backend, SimLimits, SimRobot};
use spiketrack_gateway::safety::Limits;
use spiketrack_gateway::secret::{redact_url, Secret};
use spiketrack_gateway::upstream::{Upstream, UpstreamConfig};
use spiketrack_gateway::GatewayConfig;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;
use tracing_subscriber::prelude::*;

#[derive(Parser)]
#[command(
    name = "spiketrack-gateway",
    version,
    about = "rosbridge v2 compatible robot gateway with velocity safety"
)]
struct Args {
    /// Address to listen on (loopback by default).
    #[arg(long, default_value = "127.0.0.1:9090")]
    bind: std::net::SocketAddr,
    /// `sim` (built-in simulated robot) or a real robot's rosbridge URL (`ws://robot:9090`). Its
    /// credentials (user information, query values) are redacted in logs and the status; prefer
    /// SPIKETRACK_BACKEND_TOKEN or --backend-token-file for a token.
    #[arg(long, default_value = "sim")]
    backend: String,
    /// A file holding the token for the robot's rosbridge (sent as `Authorization: Bearer`; one
    /// line, surrounding whitespace ignored). The variable SPIKETRACK_BACKEND_TOKEN does the same.
    #[arg(long)]
    backend_token_file: Option<PathBuf>,
    /// Token clients must present (`?token=`, `Authorization: Bearer`, or an `auth` op), at least
    /// 16 characters (an empty or short one is refused). Required when binding to a non-loopback
    /// address unless --insecure-no-auth. Prefer the environment variable: arguments are visible
    /// to every user of the machine.
    #[arg(long, env = "SPIKETRACK_GATEWAY_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Allow a non-loopback bind without a token.
    #[arg(long)]
    insecure_no_auth: bool,
    /// Allowed browser origins (repeatable): `scheme://host[:port]`, or `scheme://host:*` for any
    /// port (default: http and https on localhost, 127.0.0.1 and [::1], any port).
    #[arg(long)]
    allow_origin: Vec<String>,
    /// Allowed topics and services (globs, repeatable; default: /cmd_vel, /odom, /gateway/*).
    #[arg(long)]
    allow_topic: Vec<String>,
    /// Largest websocket message (and frame) in bytes; larger ones close with 1009.
    #[arg(long, default_value_t = 64 << 10)]
    max_message_bytes: usize,
    /// Bytes a connection may send in all before it authenticates.
    #[arg(long, default_value_t = 16 << 10)]
    max_preauth_bytes: usize,
    /// Bytes of unfinished inbound messages all connections together may hold.
    #[arg(long, default_value_t = 16 << 20)]
    max_buffered_bytes: usize,
    /// Outgoing bytes queued per connection before data is dropped.
    #[arg(long, default_value_t = 256 << 10)]
    max_queued_bytes: usize,
    /// Largest subscription queue_length (larger requests are capped).
    #[arg(long, default_value_t = 100)]
    max_queue_length: usize,
    /// Open connections at most (lowered to fit the open-file limit).
    #[arg(long, default_value_t = 256)]
    max_connections: usize,
    /// Connection slots only authenticated websockets may use.
    #[arg(long, default_value_t = 16)]
    reserved_connections: usize,
    /// An HTTP request head (also a websocket handshake) must arrive within this, ms.
    #[arg(long, default_value_t = 5000)]
    handshake_timeout_ms: u64,
    /// A plain HTTP exchange (a static file) must complete within this, ms.
    #[arg(long, default_value_t = 30000)]
    http_timeout_ms: u64,
    /// A websocket without a token in its handshake must authenticate within this, ms.
    #[arg(long, default_value_t = 5000)]
    auth_timeout_ms: u64,
    /// Close a websocket silent for this long (pings every third of it), ms.
    #[arg(long, default_value_t = 30000)]
    idle_timeout_ms: u64,
    /// Failed token attempts per second per client address (bursts of 10).
    #[arg(long, default_value_t = 1.0)]
    auth_failures_per_s: f64,
    /// Failed token attempts per second from all addresses together (bursts of four seconds' worth);
    /// addresses that presented the right token in the last hour are exempt.
    #[arg(long, default_value_t = 5.0)]
    auth_failures_global_per_s: f64,
    /// Who may release a latched e-stop: `owner` (every connection that engaged it, or anyone once
    /// they have all closed) or `any` authenticated client.
    #[arg(long, value_enum, default_value_t = Release::Owner)]
    estop_release: Release,
    /// Messages per second per connection.
    #[arg(long, default_value_t = 200.0)]
    rate_limit: f64,
    /// Zero velocity after this many milliseconds without a command.
    #[arg(long, default_value_t = 500)]
    watchdog_ms: u64,
    /// Velocity limits: m/s and rad/s.
    #[arg(long, default_value_t = 0.5)]
    max_linear: f64,
    #[arg(long, default_value_t = 1.0)]
    max_angular: f64,
    /// Acceleration limits: m/s^2 and rad/s^2.
    #[arg(long, default_value_t = 1.0)]
    max_linear_accel: f64,
    #[arg(long, default_value_t = 2.0)]
    max_angular_accel: f64,
    /// Odometry publish rate, Hz.
    #[arg(long, default_value_t = 20.0)]
    odom_hz: f64,
    /// Odometry older than this is not published, ms.
    #[arg(long, default_value_t = 500)]
    odom_timeout_ms: u64,
    /// Upstream: declare the robot's rosbridge down after this long without hearing from it
    /// (pings every 250 ms; commands are held back after 600 ms), ms.
    #[arg(long, default_value_t = 1500)]
    upstream_timeout_ms: u64,
    /// Upstream: connect plus websocket handshake at most, ms.
    #[arg(long, default_value_t = 3000)]
    upstream_handshake_timeout_ms: u64,
    /// On SIGINT, SIGTERM or SIGHUP: wait at most this long for the zero command to reach an
    /// upstream robot before exiting, ms.
    #[arg(long, default_value_t = 1000)]
    shutdown_timeout_ms: u64,
    /// Serve this folder over HTTP on the same port (the web shell): it must hold an index.html and
    /// be neither / nor a system folder (/etc, /usr, ...).
    #[arg(long)]
    web: Option<PathBuf>,
    /// Logs as JSON lines (default: human-readable).
    #[arg(long)]
    log_json: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Release {
    Owner,
    Any,
}

/// The upstream token: from --backend-token-file, else SPIKETRACK_BACKEND_TOKEN (never an argument:
/// arguments are visible to every user of the machine).
fn backend_token(file: Option<&std::path::Path>) -> Result<Option<Secret>> {
    let t = match file {
        Some(f) => Some(
            std::fs::read_to_string(f)
                .with_context(|| format!("--backend-token-file {}", f.display()))?
                .trim()
                .to_string(),
        ),
        None => std::env::var("SPIKETRACK_BACKEND_TOKEN").ok(),
    };
    match t {
        Some(t) if t.is_empty() => {
            bail!("the backend token is empty (--backend-token-file or SPIKETRACK_BACKEND_TOKEN)")
        }
        t => Ok(t.map(Secret::from)),
    }
}

/// Installs the SIGINT, SIGTERM and SIGHUP handlers now (systemd and docker stop with SIGTERM), so a
/// signal right after start is not fatal; the future resolves on the first, naming it.
fn stop_signals() -> Result<impl std::future::Future<Output = &'static str>> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut int = signal(SignalKind::interrupt()).context("SIGINT handler")?;
        let mut term = signal(SignalKind::terminate()).context("SIGTERM handler")?;
        let mut hup = signal(SignalKind::hangup()).context("SIGHUP handler")?;
        Ok(async move {
            tokio::select! {
                _ = int.recv() => "SIGINT",
                _ = term.recv() => "SIGTERM",
                _ = hup.recv() => "SIGHUP",
            }
        })
    }
    #[cfg(not(unix))]
    {
        Ok(async {
            let _ = tokio::signal::ctrl_c().await;
            "Ctrl-C"
        })
    }
}

#[tokio::main]
async fn main() -> Result<()> {
    let a = Args::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // never the lines that carry message contents (tokens), whatever RUST_LOG asks
    let safe = tracing_subscriber::filter::filter_fn(spiketrack_gateway::logs::secret_safe);
    if a.log_json {
        tracing_subscriber::fmt()
            .json()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .finish()
            .with(safe)
            .init();
    } else {
        tracing_subscriber::fmt()
            .with_ansi(std::io::stderr().is_terminal())
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .finish()
            .with(safe)
            .init();
    }
    if let Some(t) = &a.token {
        spiketrack_gateway::admission::check_token(t)
            .context("--token / SPIKETRACK_GATEWAY_TOKEN")?;
    }
    if !a.bind.ip().is_loopback() && a.token.is_none() && !a.insecure_no_auth {
        bail!(
            "refusing to listen on {} without --token (or pass --insecure-no-auth)",
            a.bind
        );
    }
    for (n, v) in [
        ("--max-linear", a.max_linear),
        ("--max-angular", a.max_angular),
        ("--max-linear-accel", a.max_linear_accel),
        ("--max-angular-accel", a.max_angular_accel),
        ("--rate-limit", a.rate_limit),
        ("--auth-failures-per-s", a.auth_failures_per_s),
        ("--auth-failures-global-per-s", a.auth_failures_global_per_s),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            bail!("{n} {v} must be a finite non-negative number");
        }
    }
    if !(a.odom_hz.is_finite() && a.odom_hz > 0.0) {
        bail!("--odom-hz {} must be a positive number", a.odom_hz);
    }
    let ms = Duration::from_millis;
    let mut cfg = GatewayConfig {
        bind: a.bind,
        token: a.token.map(Secret::from),
        max_message_bytes: a.max_message_bytes,
        max_preauth_bytes: a.max_preauth_bytes,
        max_buffered_bytes: a.max_buffered_bytes,
        max_queued_bytes: a.max_queued_bytes,
        max_queue_length: a.max_queue_length,
        max_connections: a.max_connections,
        reserved_connections: a.reserved_connections,
        handshake_timeout: ms(a.handshake_timeout_ms),
        http_timeout: ms(a.http_timeout_ms),
        auth_timeout: ms(a.auth_timeout_ms),
        idle_timeout: ms(a.idle_timeout_ms),
        auth_failures: (a.auth_failures_per_s, 10.0),
        auth_failures_global: (
            a.auth_failures_global_per_s,
            (4.0 * a.auth_failures_global_per_s).max(1.0),
        ),
        estop_release: match a.estop_release {
            Release::Owner => EStopRelease::Owner,
            Release::Any => EStopRelease::Any,
        },
        odom_timeout: ms(a.odom_timeout_ms),
        odom_hz: a.odom_hz,
        rate_limit: (a.rate_limit, (2.0 * a.rate_limit).max(1.0)),
        watchdog: ms(a.watchdog_ms),
        limits: Limits {
            max_linear: a.max_linear,
            max_angular: a.max_angular,
            max_linear_accel: a.max_linear_accel,
            max_angular_accel: a.max_angular_accel,
        },
        web_dir: a.web,
        ..GatewayConfig::default()
    };
    if !a.allow_origin.is_empty() {
        cfg.allow_origins = a.allow_origin;
    }
    if !a.allow_topic.is_empty() {
        cfg.allow_topics = a.allow_topic;
    }
    // refuse a bad configuration before connecting to a robot
    cfg.check()?;
    let upstream_token = backend_token(a.backend_token_file.as_deref())?;
    let backend: Box<dyn Backend> = match a.backend.as_str() {
        "sim" => Box::new(SimRobot::new(SimLimits::default())),
        url if url.starts_with("ws://") || url.starts_with("wss://") => {
            Box::new(Upstream::spawn_with(
                url,
                UpstreamConfig {
                    link_timeout: ms(a.upstream_timeout_ms),
                    suspect_after: ms(600).min(ms(a.upstream_timeout_ms) / 2),
                    handshake_timeout: ms(a.upstream_handshake_timeout_ms),
                    odom_timeout: ms(a.odom_timeout_ms),
                    max_message_bytes: a.max_message_bytes,
                    token: upstream_token,
                    ..UpstreamConfig::default()
                },
            ))
        }
        other => bail!(
            "--backend `{}`: expected sim or ws://host:port",
            redact_url(other)
        ),
    };
    let stop = stop_signals()?;
    let server = spiketrack_gateway::serve(cfg, backend)
        .await
        .with_context(|| format!("cannot serve on {}", a.bind))?;
    eprintln!("spiketrack-gateway listening on ws://{}", server.addr);
    let sig = stop.await;
    // stop the robot first, and for a remote robot make sure the zero went out
    let sent = server
        .hub
        .stop_for_shutdown(ms(a.shutdown_timeout_ms))
        .await;
    server.shutdown();
    if !sent {
        // the operator (systemd, docker) must learn that the robot may still be moving
        tracing::error!(
            signal = sig,
            timeout_ms = a.shutdown_timeout_ms,
            "could not write the zero command to the robot; exiting with an error"
        );
        bail!(
            "{sig}: the zero command could not be written to the robot within {} ms",
            a.shutdown_timeout_ms
        );
    }
    tracing::info!(signal = sig, "stopped the robot; exiting");
    Ok(())
}
