//! The server: the accept loop (connection cap, handshake and HTTP timeouts) and the static files;
//! the websocket handshake's admission (origin, token) is in `handshake.rs`, the websocket
//! connections (authentication deadline, idle timeout with pings, byte budgets, subscriptions) in
//! `connection.rs`, the ops they handle in `ops.rs`.
mod connection;
mod handshake;
mod ops;

use crate::admission::Slot;
use crate::hub::{Checked, ConfigError, Hub};
use crate::origin::OriginPattern;
use crate::robot::Backend;
use crate::web::{plain, serve_file, WebRoot};
use axum::extract::{ConnectInfo, Request, State};
use axum::http::StatusCode;
use axum::response::Response;
use axum::routing::any;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

/// A running gateway.
pub struct Server {
    /// The address it listens on (the real port when 0 was asked for).
    pub addr: SocketAddr,
    /// Its shared state.
    pub hub: Arc<Hub>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Server {
    /// Stops serving (open connections are dropped).
    pub fn shutdown(self) {
        drop(self);
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Why the gateway did not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The configuration is refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// It cannot listen.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// The kernel send buffer of each accepted socket (Linux doubles it): without it loopback
/// autotuning lets every client that does not read park up to 4 MB in the kernel.
pub const SOCKET_SEND_BUFFER: usize = 128 << 10;

/// File descriptors kept free of connections (listener, upstream link, logs, runtime).
const FD_RESERVE: u64 = 64;

/// The process's soft limit on open files, if known.
fn file_limit() -> Option<u64> {
    #[cfg(unix)]
    {
        let mut l = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit only writes the struct it is given.
        let r = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) };
        if r == 0 && l.rlim_cur != libc::RLIM_INFINITY {
            #[allow(clippy::unnecessary_cast)] // rlim_t is not u64 on every unix
            return Some(l.rlim_cur as u64);
        }
        None
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// What the handlers share.
struct App {
    hub: Arc<Hub>,
    origins: Vec<OriginPattern>,
    web: Option<WebRoot>,
}

/// Checks `config`, binds `config.bind`, starts the loops and serves. Must be called inside a
/// tokio runtime. The connection cap is lowered to fit the process's file limit.
pub async fn serve(
    mut config: crate::GatewayConfig,
    backend: Box<dyn Backend>,
) -> Result<Server, ServeError> {
    let Checked { origins, web } = config.check()?;
    if let Some(limit) = file_limit() {
        let fit = limit.saturating_sub(FD_RESERVE) as usize;
        if config.max_connections > fit {
            tracing::warn!(
                max_connections = config.max_connections,
                file_limit = limit,
                lowered_to = fit,
                "connection cap lowered to fit the open-file limit"
            );
            config.max_connections = fit;
            if config.reserved_connections >= fit {
                return Err(ConfigError::Value(format!(
                    "the open-file limit {limit} leaves room for only {fit} connections"
                ))
                .into());
            }
        }
    }
    let hub = Hub::new(config, backend);
    let listener = tokio::net::TcpListener::bind(hub.config.bind).await?;
    let addr = listener.local_addr()?;
    let app = Arc::new(App {
        hub: hub.clone(),
        origins,
        web,
    });
    let router = Router::new()
        .route("/", any(handshake::root))
        .fallback(files)
        .with_state(app);
    let mut tasks = hub.spawn_loops();
    tasks.push(tokio::spawn(accept_loop(listener, router, hub.clone())));
    tracing::info!(%addr, max_connections = hub.admission.max(), "gateway listening");
    Ok(Server { addr, hub, tasks })
}

async fn accept_loop(listener: tokio::net::TcpListener, router: Router, hub: Arc<Hub>) {
    loop {
        let (tcp, peer) = match listener.accept().await {
            Ok(c) => c,
            Err(e) => {
                if let Some(n) = crate::logs::due("accept") {
                    tracing::error!(error = %e, suppressed = n, "accept failed");
                }
                // out of descriptors or similar: do not spin
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let Some(slot) = hub.admission.admit() else {
            let _ = tcp.try_write(
                b"HTTP/1.1 503 Service Unavailable\r\ncontent-length: 0\r\nconnection: close\r\n\r\n",
            );
            if let Some(n) = crate::logs::due("refused") {
                tracing::warn!(%peer, suppressed = n, "connection refused: every slot is held by authenticated clients");
            }
            continue;
        };
        tokio::spawn(http_connection(
            tcp,
            peer,
            Arc::new(slot),
            router.clone(),
            hub.clone(),
        ));
    }
}

/// One TCP connection's HTTP phase: a single request (no keep-alive), its head within the
/// handshake timeout, the whole exchange within the HTTP timeout, unless evicted first. A
/// websocket upgrade hands the socket (and the slot) on.
async fn http_connection(
    tcp: tokio::net::TcpStream,
    peer: SocketAddr,
    slot: Arc<Slot>,
    router: Router,
    hub: Arc<Hub>,
) {
    let _ = tcp.set_nodelay(true);
    let _ = socket2::SockRef::from(&tcp).set_send_buffer_size(SOCKET_SEND_BUFFER);
    let s2 = slot.clone();
    let svc = hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
        req.extensions_mut().insert(ConnectInfo(peer));
        req.extensions_mut().insert(s2.clone());
        let mut r = router.clone();
        async move { tower::Service::call(&mut r, req).await }
    });
    let mut b = hyper::server::conn::http1::Builder::new();
    b.timer(TokioTimer::new())
        .header_read_timeout(hub.config.handshake_timeout)
        .keep_alive(false)
        .max_buf_size(16 << 10);
    let conn = b.serve_connection(TokioIo::new(tcp), svc).with_upgrades();
    tokio::select! {
        r = conn => if let Err(e) = r { tracing::debug!(%peer, error = %e, "http connection") },
        _ = slot.evicted() => tracing::debug!(%peer, "unauthenticated connection evicted"),
        _ = tokio::time::sleep(hub.config.http_timeout) => tracing::debug!(%peer, "http timeout"),
    }
}

async fn files(State(app): State<Arc<App>>, req: Request) -> Response {
    match &app.web {
        Some(w) => serve_file(w, req).await,
        None => plain(StatusCode::NOT_FOUND, "not found\n"),
    }
}
