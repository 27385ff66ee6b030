//! `spiketrack-gateway`: the rosbridge v2 compatible robot gateway.
use anyhow::{bail, Context, Result};
use clap::Parser;
use spiketrack_gateway::robot::{Backend, SimLimits, SimRobot};
use spiketrack_gateway::safety::Limits;
use spiketrack_gateway::upstream::Upstream;
use spiketrack_gateway::GatewayConfig;
use std::path::PathBuf;
use std::time::Duration;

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
    /// `sim` (built-in simulated robot) or a real robot's rosbridge URL (`ws://robot:9090`).
    #[arg(long, default_value = "sim")]
    backend: String,
    /// Token clients must present (`?token=`, `Authorization: Bearer`, or an `auth` op). Required
    /// when binding to a non-loopback address unless --insecure-no-auth.
    #[arg(long, env = "SPIKETRACK_GATEWAY_TOKEN")]
    token: Option<String>,
    /// Allow a non-loopback bind without a token.
    #[arg(long)]
    insecure_no_auth: bool,
    /// Allowed browser origins (globs, repeatable; default: localhost and 127.0.0.1 on any port).
    #[arg(long)]
    allow_origin: Vec<String>,
    /// Allowed topics and services (globs, repeatable; default: /cmd_vel, /odom, /gateway/*).
    #[arg(long)]
    allow_topic: Vec<String>,
    /// Largest websocket message in bytes.
    #[arg(long, default_value_t = 1 << 20)]
    max_message_bytes: usize,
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
    /// Serve this folder over HTTP on the same port (the web shell).
    #[arg(long)]
    web: Option<PathBuf>,
    /// Logs as JSON lines (default: human-readable).
    #[arg(long)]
    log_json: bool,
}

#[tokio::main]
async fn main() -> Result<()> {
    let a = Args::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    if a.log_json {
        tracing_subscriber::fmt()
            .json()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .init();
    } else {
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .init();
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
    ] {
        if !(v.is_finite() && v >= 0.0) {
            bail!("{n} {v} must be a finite non-negative number");
        }
    }
    let mut cfg = GatewayConfig {
        bind: a.bind,
        token: a.token,
        max_message_bytes: a.max_message_bytes,
        rate_limit: (a.rate_limit, (2.0 * a.rate_limit).max(1.0)),
        watchdog: Duration::from_millis(a.watchdog_ms),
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
    let backend: Box<dyn Backend> = match a.backend.as_str() {
        "sim" => Box::new(SimRobot::new(SimLimits::default())),
        url if url.starts_with("ws://") || url.starts_with("wss://") => {
            Box::new(Upstream::spawn(url, 20.0))
        }
        other => bail!("--backend `{other}`: expected sim or ws://host:port"),
    };
    let server = spiketrack_gateway::serve(cfg, backend)
        .await
        .with_context(|| format!("cannot listen on {}", a.bind))?;
    eprintln!("spiketrack-gateway listening on ws://{}", server.addr);
    tokio::signal::ctrl_c()
        .await
        .context("waiting for Ctrl-C")?;
    server.hub.set_estop(true);
    server.shutdown();
    Ok(())
}
