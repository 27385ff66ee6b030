//! One websocket connection: its writer (pings, the idle timeout), the authentication deadline,
//! inbound frames and their byte budget, eviction, and the close with its code.
use crate::admission::Slot;
use crate::buffers::{Meter, Metered, Outbox};
use crate::hub::Hub;
use crate::protocol::{self, Level, Refused};
use crate::safety::RateLimit;
use futures_util::{SinkExt, StreamExt};
use hyper_util::rt::TokioIo;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::{self, Message};
use tokio_tungstenite::WebSocketStream;

pub(super) type Ws = WebSocketStream<Metered<TokioIo<hyper::upgrade::Upgraded>>>;

/// A refusal notice's throttle: at most one per second per reason, with the count in between.
#[derive(Debug, Default)]
pub(super) struct Notices {
    last: HashMap<&'static str, (Instant, u64)>,
}

impl Notices {
    /// `Some(suppressed since the last notice)` when a notice for `reason` is due.
    pub(super) fn due(&mut self, reason: &'static str) -> Option<u64> {
        match self.last.get_mut(reason) {
            Some((t, n)) if t.elapsed() < Duration::from_secs(1) => {
                *n += 1;
                None
            }
            Some((t, n)) => {
                let k = *n;
                *t = Instant::now();
                *n = 0;
                Some(k)
            }
            None => {
                self.last.insert(reason, (Instant::now(), 0));
                Some(0)
            }
        }
    }
}

/// Per-connection state.
pub(super) struct Conn {
    pub(super) id: u64,
    pub(super) hub: Arc<Hub>,
    pub(super) out: Arc<Outbox>,
    pub(super) level: Level,
    pub(super) authed: bool,
    pub(super) peer: SocketAddr,
    pub(super) rate: RateLimit,
    pub(super) dropped: u64,
    pub(super) last_rate_warning: Option<Instant>,
    pub(super) notices: Notices,
    pub(super) subs: HashMap<String, tokio::task::JoinHandle<()>>,
    /// Set to close the connection with this code and reason after the current message.
    pub(super) closing: Option<(CloseCode, &'static str)>,
}

fn close(code: CloseCode, reason: &'static str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: reason.into(),
    }))
}

pub(super) async fn connection(
    hub: Arc<Hub>,
    slot: Arc<Slot>,
    ws: Ws,
    meter: Arc<Meter>,
    authed: bool,
    peer: SocketAddr,
) {
    let id = hub.connect();
    crate::log_limited!("connected", info, conn = id, %peer, authed, "connected");
    let (mut sink, mut stream) = ws.split();
    let out = Outbox::new(hub.config.max_queued_bytes, hub.queued_bytes.clone());
    let idle = hub.config.idle_timeout;
    let out_w = out.clone();
    let mut writer = tokio::spawn(async move {
        let mut ping = tokio::time::interval(idle / 3);
        ping.tick().await;
        loop {
            let m = tokio::select! {
                biased;
                m = out_w.pop() => match m {
                    Some(m) => m,
                    None => break,
                },
                _ = ping.tick() => Message::Ping(Vec::new().into()),
            };
            let close = matches!(m, Message::Close(_));
            // a client that does not read for this long is gone
            match tokio::time::timeout(idle, sink.send(m)).await {
                Ok(Ok(())) if !close => {}
                _ => break,
            }
        }
        let _ = tokio::time::timeout(Duration::from_secs(1), sink.close()).await;
    });
    let (rate, burst) = hub.config.rate_limit;
    let t0 = Instant::now();
    let mut c = Conn {
        id,
        hub: hub.clone(),
        out: out.clone(),
        // rosbridge's default: errors only; clients opt into warnings and info with set_level
        level: Level::Error,
        authed,
        peer,
        rate: RateLimit::new(rate, burst, 0.0),
        dropped: 0,
        last_rate_warning: None,
        notices: Notices::default(),
        subs: HashMap::new(),
        closing: None,
    };
    let auth_deadline = tokio::time::Instant::now() + hub.config.auth_timeout;
    let mut heard = tokio::time::Instant::now();
    let mut writer_done = false;
    loop {
        let deadline = if c.authed {
            heard + idle
        } else {
            auth_deadline
        };
        tokio::select! {
            m = stream.next() => {
                meter.message_done();
                heard = tokio::time::Instant::now();
                match m {
                    Some(Ok(Message::Text(t))) => {
                        let was = c.authed;
                        c.handle(t.as_str(), t0);
                        if c.authed && !was {
                            meter.authenticate();
                            if !slot.promote() {
                                c.closing = Some((CloseCode::Again, "connection evicted"));
                            }
                        }
                    }
                    Some(Ok(Message::Binary(_))) => {
                        if c.authed {
                            c.status(Level::Error, "binary frames are not supported", &None)
                        } else {
                            c.authenticate(&Err(Refused {
                                error: protocol::ProtocolError::NoOp,
                                id: None,
                                mentions: Default::default(),
                            }));
                        }
                    }
                    Some(Ok(Message::Close(_))) | None => break,
                    Some(Ok(_)) => {}
                    Some(Err(tungstenite::Error::Capacity(e))) => {
                        crate::log_limited!("too-big", warn, conn = id, error = %e, "message too big: closed");
                        c.closing = Some((CloseCode::Size, "message too big"));
                    }
                    Some(Err(tungstenite::Error::Io(e))) if matches!(e.kind(), std::io::ErrorKind::InvalidData | std::io::ErrorKind::OutOfMemory) => {
                        crate::log_limited!("byte-limit", warn, conn = id, error = %e, "inbound byte limit: closed");
                        let code = if c.authed { CloseCode::Size } else { CloseCode::Policy };
                        c.closing = Some((code, "byte limit reached"));
                    }
                    // RFC 6455 section 7.4.1: the peer learns why
                    Some(Err(tungstenite::Error::Protocol(e))) => {
                        crate::log_limited!("protocol-error", info, conn = id, error = %e, "websocket protocol error: closed");
                        c.closing = Some((CloseCode::Protocol, "protocol error"));
                    }
                    Some(Err(tungstenite::Error::Utf8(_))) => {
                        crate::log_limited!("protocol-error", info, conn = id, "text frame not UTF-8: closed");
                        c.closing = Some((CloseCode::Invalid, "text frame not UTF-8"));
                    }
                    Some(Err(e)) => {
                        crate::log_limited!("connection-error", info, conn = id, error = %e, "connection error");
                        break;
                    }
                }
            }
            _ = tokio::time::sleep_until(deadline) => {
                if c.authed {
                    crate::log_limited!("idle", info, conn = id, "idle timeout: closed");
                    c.closing = Some((CloseCode::Away, "idle timeout"));
                } else {
                    crate::log_limited!("auth-timeout", info, conn = id, %peer, "no authentication in time: closed");
                    c.send_urgent(&protocol::status(Level::Error, "authentication timeout: no valid token in time", &None));
                    c.closing = Some((CloseCode::Policy, "authentication timeout"));
                }
            }
            _ = slot.evicted() => {
                tracing::debug!(conn = id, "evicted");
                c.closing = Some((CloseCode::Again, "too many connections"));
            }
            _ = &mut writer => {
                writer_done = true;
                break;
            }
        }
        if let Some((code, reason)) = c.closing {
            out.close_with(close(code, reason));
            break;
        }
    }
    for (_, t) in c.subs.drain() {
        t.abort();
    }
    hub.disconnect(id);
    drop(c);
    out.close_with(close(CloseCode::Normal, ""));
    if !writer_done
        && tokio::time::timeout(Duration::from_secs(1), &mut writer)
            .await
            .is_err()
    {
        writer.abort();
    }
    drop(out);
    hub.closed.fetch_add(1, Ordering::AcqRel);
    crate::log_limited!("disconnected", info, conn = id, "disconnected");
}
