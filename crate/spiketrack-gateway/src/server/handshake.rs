//! The websocket handshake's admission: the upgrade's headers, the origin, the token (with the
//! failed-attempt throttle), then the upgrade that hands the socket to [`super::connection`].
use super::connection::{connection, Ws};
use super::App;
use crate::admission::{bearer_token, token_matches, Slot};
use crate::buffers::{Meter, Metered};
use crate::hub::Hub;
use crate::origin::origin_allowed;
use crate::web::{plain, serve_file};
use axum::body::Body;
use axum::extract::{ConnectInfo, Request, State};
use axum::http::{header, HeaderMap, Method, StatusCode};
use axum::response::Response;
use hyper_util::rt::TokioIo;
use std::net::SocketAddr;
use std::sync::Arc;
use tokio_tungstenite::tungstenite;
use tokio_tungstenite::tungstenite::protocol::{Role, WebSocketConfig};
use tokio_tungstenite::WebSocketStream;

fn header_has_token(h: &HeaderMap, name: header::HeaderName, token: &str) -> bool {
    h.get_all(name).iter().any(|v| {
        v.to_str()
            .map(|s| s.split(',').any(|t| t.trim().eq_ignore_ascii_case(token)))
            .unwrap_or(false)
    })
}

/// `%XX` and `+` decoding of a query value.
fn form_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
                out.push(u8::from_str_radix(hex, 16).ok()?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// The token a handshake presents: `Ok(None)` none; `Err` an ambiguous or unreadable one
/// (several `token` parameters or `Authorization` headers, bad encoding), treated as wrong.
fn presented_token(req: &Request) -> Result<Option<String>, ()> {
    let mut found: Option<String> = None;
    for kv in req.uri().query().unwrap_or("").split('&') {
        if let Some(v) = kv.strip_prefix("token=") {
            if found.is_some() {
                return Err(());
            }
            found = Some(form_decode(v).ok_or(())?);
        }
    }
    if found.is_some() {
        return Ok(found);
    }
    let mut auth = req.headers().get_all(header::AUTHORIZATION).iter();
    match (auth.next(), auth.next()) {
        (None, _) => Ok(None),
        (Some(_), Some(_)) => Err(()),
        (Some(v), None) => {
            let s = v.to_str().map_err(|_| ())?;
            Ok(Some(bearer_token(s).ok_or(())?.to_string()))
        }
    }
}

fn refuse(status: StatusCode, msg: &'static str) -> Response {
    plain(status, msg)
}

pub(super) async fn root(State(app): State<Arc<App>>, mut req: Request) -> Response {
    let hub = &app.hub;
    let h = req.headers();
    if !header_has_token(h, header::UPGRADE, "websocket") {
        if req.method() != Method::GET && req.method() != Method::HEAD {
            return refuse(StatusCode::METHOD_NOT_ALLOWED, "method not allowed\n");
        }
        if let Some(w) = &app.web {
            return serve_file(w, req).await;
        }
        return refuse(
            StatusCode::UPGRADE_REQUIRED,
            "rosbridge v2 websocket endpoint\n",
        );
    }
    let peer = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0);
    let slot = req.extensions().get::<Arc<Slot>>().cloned();
    let (Some(peer), Some(slot)) = (peer, slot) else {
        return refuse(StatusCode::INTERNAL_SERVER_ERROR, "no connection slot\n");
    };
    let key = {
        let mut k = h.get_all(header::SEC_WEBSOCKET_KEY).iter();
        match (k.next(), k.next()) {
            (Some(k), None) => k.as_bytes().to_vec(),
            _ => return refuse(StatusCode::BAD_REQUEST, "one Sec-WebSocket-Key expected\n"),
        }
    };
    if req.method() != Method::GET
        || !header_has_token(h, header::CONNECTION, "upgrade")
        || h.get(header::SEC_WEBSOCKET_VERSION).map(|v| v.as_bytes()) != Some(b"13")
    {
        return refuse(
            StatusCode::BAD_REQUEST,
            "not a websocket version 13 handshake\n",
        );
    }
    if let Err(why) = origin_allowed(
        &app.origins,
        h.get_all(header::ORIGIN).iter().map(|v| v.as_bytes()),
    ) {
        if let Some(n) = crate::logs::due("origin") {
            tracing::warn!(%peer, why, suppressed = n, "origin refused");
        }
        return refuse(StatusCode::FORBIDDEN, "origin not allowed\n");
    }
    let authed = match (&hub.config.token, presented_token(&req)) {
        (None, _) => true,
        (Some(_), Ok(None)) => false,
        (Some(t), presented) => {
            if !hub.auth_throttle.allowed(peer.ip()) {
                return refuse(
                    StatusCode::TOO_MANY_REQUESTS,
                    "too many failed token attempts from this address; retry later\n",
                );
            }
            match presented {
                Ok(Some(p)) if token_matches(&p, t.expose()) => {
                    hub.auth_throttle.succeeded(peer.ip());
                    true
                }
                _ => {
                    hub.auth_throttle.failed(peer.ip());
                    if let Some(n) = crate::logs::due("token") {
                        tracing::warn!(%peer, suppressed = n, "wrong token in the handshake");
                    }
                    return refuse(StatusCode::UNAUTHORIZED, "wrong token\n");
                }
            }
        }
    };
    let Some(on_upgrade) = req.extensions_mut().remove::<hyper::upgrade::OnUpgrade>() else {
        return refuse(
            StatusCode::INTERNAL_SERVER_ERROR,
            "cannot upgrade this connection\n",
        );
    };
    tokio::spawn(websocket(hub.clone(), slot, on_upgrade, authed, peer));
    let accept = tungstenite::handshake::derive_accept_key(&key);
    Response::builder()
        .status(StatusCode::SWITCHING_PROTOCOLS)
        .header(header::CONNECTION, "upgrade")
        .header(header::UPGRADE, "websocket")
        .header(header::SEC_WEBSOCKET_ACCEPT, accept)
        .body(Body::empty())
        .unwrap_or_else(|_| refuse(StatusCode::INTERNAL_SERVER_ERROR, "handshake\n"))
}

async fn websocket(
    hub: Arc<Hub>,
    slot: Arc<Slot>,
    on_upgrade: hyper::upgrade::OnUpgrade,
    authed: bool,
    peer: SocketAddr,
) {
    let upgraded = tokio::select! {
        r = on_upgrade => match r {
            Ok(u) => u,
            Err(e) => {
                tracing::debug!(%peer, error = %e, "upgrade failed");
                return;
            }
        },
        _ = slot.evicted() => return,
        _ = tokio::time::sleep(hub.config.handshake_timeout) => return,
    };
    let c = &hub.config;
    let meter = Meter::new(
        authed,
        c.max_preauth_bytes,
        hub.buffered_bytes.clone(),
        c.max_buffered_bytes,
    );
    let io = Metered::new(TokioIo::new(upgraded), meter.clone());
    let wsc = WebSocketConfig::default()
        .read_buffer_size(4096)
        .write_buffer_size(16 << 10)
        .max_write_buffer_size((16 << 10) + (1 << 20))
        .max_message_size(Some(c.max_message_bytes))
        .max_frame_size(Some(c.max_message_bytes));
    let ws: Ws = WebSocketStream::from_raw_socket(io, Role::Server, Some(wsc)).await;
    if authed && !slot.promote() {
        return;
    }
    connection(hub, slot, ws, meter, authed, peer).await;
}
