//! The rosbridge ops of an open connection: authentication, publish, subscribe, call_service,
//! set_level, with the rate limit, the allow-lists and the refusal notices.
use super::connection::Conn;
use crate::admission::token_matches;
use crate::hub::{CMD_VEL, ESTOP_SERVICE, ESTOP_TOPIC, ODOM, STATUS_SERVICE, STATUS_TOPIC};
use crate::msgs::{estop_request, EStopRequest, Twist};
use crate::protocol::{self, normalise_type, Id, Incoming, Level, Op, Refused};
use crate::safety::allowed;
use crate::secret::Secret;
use serde_json::{json, Value};
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::Message;

fn secs(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64()
}

fn text(v: &Value) -> Message {
    Message::Text(v.to_string().into())
}

impl Conn {
    /// Data to the client (dropped if its queue is full: never wait on a slow client).
    pub(super) fn send(&self, v: &Value) {
        let _ = self.out.push_data(text(v));
    }

    /// Safety answers and refusals, ahead of data.
    pub(super) fn send_urgent(&self, v: &Value) {
        self.out.push_urgent(text(v));
    }

    pub(super) fn status(&self, level: Level, msg: &str, id: &Id) {
        if self.level != Level::None && level >= self.level {
            self.send(&protocol::status(level, msg, id));
        }
    }

    /// A refusal that affects safety: at error level (the default level shows it), ahead of data,
    /// at most once a second per reason with the count of those not reported.
    fn refusal(&mut self, reason: &'static str, msg: &str, id: &Id) {
        if self.level == Level::None {
            return;
        }
        if let Some(n) = self.notices.due(reason) {
            let m = if n > 0 {
                format!("{msg} ({n} more refused since the last notice)")
            } else {
                msg.to_string()
            };
            self.send_urgent(&protocol::status(Level::Error, &m, id));
        }
    }

    fn topic_allowed(&self, topic: &str, id: &Id) -> bool {
        if allowed(&self.hub.config.allow_topics, topic) {
            true
        } else {
            self.status(Level::Error, &format!("topic `{topic}` is not allowed"), id);
            false
        }
    }

    pub(super) fn authenticate(&mut self, parsed: &Result<Incoming, Refused>) {
        let (token, id) = match parsed {
            Ok(Incoming {
                op: Op::Auth { token },
                id,
            }) => (Some(token), id.clone()),
            Ok(Incoming { id, .. }) => (None, id.clone()),
            Err(r) => (None, r.id.clone()),
        };
        let ip = self.peer.ip();
        let expected = self
            .hub
            .config
            .token
            .as_ref()
            .map(Secret::expose)
            .unwrap_or("");
        let msg = match token {
            None => "authentication failed: a valid token is required before any op (send {\"op\": \"auth\", \"token\": ...} first)",
            Some(_) if !self.hub.auth_throttle.allowed(ip) => {
                "authentication refused: too many failed token attempts; retry later"
            }
            Some(t) if token_matches(t.expose(), expected) => {
                self.hub.auth_throttle.succeeded(ip);
                self.authed = true;
                self.status(Level::Info, "authenticated", &id);
                return;
            }
            Some(_) => {
                self.hub.auth_throttle.failed(ip);
                "authentication failed: wrong token"
            }
        };
        if let Some(n) = crate::logs::due("auth-op") {
            tracing::warn!(conn = self.id, peer = %self.peer, suppressed = n, "{msg}");
        }
        self.send_urgent(&protocol::status(Level::Error, msg, &id));
        self.closing = Some((CloseCode::Policy, "authentication failed"));
    }

    /// A message the gateway could not read: an error status, and, failing closed, an e-stop for one
    /// that mentions the e-stop and a stop for one that mentions `/cmd_vel` from the commander.
    fn refused(&mut self, r: Refused) {
        if r.mentions.estop {
            self.hub.engage_estop(Some(self.id));
            self.send_urgent(&protocol::status(
                Level::Error,
                &format!(
                    "{ESTOP_SERVICE}: {}: e-stop engaged as a precaution",
                    r.error
                ),
                &r.id,
            ));
            return;
        }
        if r.mentions.cmd_vel {
            self.hub.invalid_command(self.id);
        }
        self.status(Level::Error, &r.error.to_string(), &r.id);
    }

    pub(super) fn handle(&mut self, text: &str, t0: Instant) {
        let parsed = protocol::parse(text);
        if !self.authed {
            self.authenticate(&parsed);
            return;
        }
        // the e-stop (topic or service, or a message naming it that cannot be read) is never
        // rate-limited
        let safety = matches!(&parsed, Ok(Incoming { op: Op::Publish { topic, .. }, .. }) if topic == ESTOP_TOPIC.0)
            || matches!(&parsed, Ok(Incoming { op: Op::CallService { service, .. }, .. }) if service == ESTOP_SERVICE)
            || matches!(&parsed, Err(r) if r.mentions.estop);
        if !safety && !self.rate.admit(secs(t0)) {
            self.dropped += 1;
            let due = self
                .last_rate_warning
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
            if due {
                self.last_rate_warning = Some(Instant::now());
                let (r, _) = self.hub.config.rate_limit;
                self.status(
                    Level::Error,
                    &format!(
                        "rate limit {r} msgs/s exceeded: {} messages dropped so far",
                        self.dropped
                    ),
                    &None,
                );
            }
            return;
        }
        let Incoming { op, id } = match parsed {
            Ok(i) => i,
            Err(r) => {
                self.refused(r);
                return;
            }
        };
        tracing::debug!(conn = self.id, op = ?op, "op");
        match op {
            Op::Auth { .. } => self.status(Level::Info, "already authenticated", &id),
            Op::Status => {}
            Op::SetLevel { level } => self.level = level,
            Op::Advertise { topic, ty } => {
                if !self.topic_allowed(&topic, &id) {
                    return;
                }
                match inbound_type(&topic) {
                    Some(want) if normalise_type(&ty) == want => {}
                    Some(want) => self.status(
                        Level::Error,
                        &format!("topic `{topic}` has type `{want}`, not `{ty}`"),
                        &id,
                    ),
                    None => self.status(
                        Level::Error,
                        &format!("topic `{topic}` cannot be published to this gateway"),
                        &id,
                    ),
                }
            }
            Op::Unadvertise { .. } => {}
            Op::Publish { topic, msg } => self.publish(&topic, &msg, &id),
            Op::Subscribe {
                topic,
                ty,
                throttle_rate_ms,
                queue_length,
            } => self.subscribe(topic, ty, throttle_rate_ms, queue_length, &id),
            Op::Unsubscribe { topic } => {
                if let Some(t) = self.subs.remove(&topic) {
                    t.abort();
                }
            }
            Op::CallService { service, args } => self.call_service(&service, &args, &id),
        }
    }

    fn publish(&mut self, topic: &str, msg: &Value, id: &Id) {
        if !self.topic_allowed(topic, id) {
            return;
        }
        if topic == CMD_VEL.0 {
            match Twist::from_json(msg) {
                Err(e) => {
                    // its intent is unknown: the robot does not keep moving on the last command
                    self.hub.invalid_command(self.id);
                    self.status(Level::Error, &format!("/cmd_vel dropped: {e}"), id)
                }
                Ok(t) => {
                    if let Err(e) = self.hub.command(self.id, t) {
                        self.refusal(e.reason(), &e.to_string(), id);
                    }
                }
            }
        } else if topic == ESTOP_TOPIC.0 {
            match estop_request(msg) {
                EStopRequest::Engage => self.hub.engage_estop(Some(self.id)),
                EStopRequest::Release => {
                    if self.hub.estop_engaged() {
                        self.refusal(
                            "estop_topic_release",
                            &format!(
                                "publishing false on {topic} does not release the e-stop: call the {ESTOP_SERVICE} service with {{\"data\": false}}"
                            ),
                            id,
                        );
                    }
                }
                EStopRequest::Unclear => {
                    self.hub.engage_estop(Some(self.id));
                    self.send_urgent(&protocol::status(
                        Level::Error,
                        &format!(
                            "{topic}: not a std_msgs/Bool {{\"data\": true|false}}: e-stop engaged as a precaution"
                        ),
                        id,
                    ));
                }
            }
        } else {
            self.status(
                Level::Error,
                &format!("publish to unknown topic `{topic}`: message dropped"),
                id,
            );
        }
    }

    fn subscribe(
        &mut self,
        topic: String,
        ty: Option<String>,
        throttle_ms: u64,
        queue: usize,
        id: &Id,
    ) {
        if !self.topic_allowed(&topic, id) {
            return;
        }
        let want = match topic.as_str() {
            t if t == ODOM.0 => ODOM.1,
            t if t == STATUS_TOPIC.0 => STATUS_TOPIC.1,
            _ => {
                self.status(
                    Level::Error,
                    &format!("no topic `{topic}` to subscribe to"),
                    id,
                );
                return;
            }
        };
        if let Some(t) = &ty {
            if normalise_type(t) != want {
                self.status(
                    Level::Error,
                    &format!("topic `{topic}` has type `{want}`, not `{t}`"),
                    id,
                );
                return;
            }
        }
        let Some(mut rx) = self.hub.subscribe(&topic) else {
            return;
        };
        let cap = self.hub.config.max_queue_length.max(1);
        if queue > cap {
            self.status(
                Level::Warning,
                &format!("queue_length {queue} capped at {cap}"),
                id,
            );
        }
        let queue = queue.clamp(1, cap);
        // what waits here (beyond the connection's queue) is bounded in bytes too
        let max_bytes = self.hub.config.max_queued_bytes / 4;
        let out = self.out.clone();
        let task = tokio::spawn(async move {
            let throttle = Duration::from_millis(throttle_ms);
            let mut last: Option<Instant> = None;
            let mut pending: VecDeque<Message> = VecDeque::new();
            let mut pending_bytes = 0usize;
            loop {
                let msg = match rx.recv().await {
                    Ok(m) => m,
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(_) => break,
                };
                if last.is_some_and(|t| t.elapsed() < throttle) {
                    continue;
                }
                last = Some(Instant::now());
                pending_bytes += msg.len();
                pending.push_back(Message::Text(msg));
                while pending.len() > queue || (pending_bytes > max_bytes && pending.len() > 1) {
                    if let Some(Message::Text(m)) = pending.pop_front() {
                        pending_bytes -= m.len();
                    }
                }
                while let Some(m) = pending.pop_front() {
                    let n = match &m {
                        Message::Text(t) => t.len(),
                        _ => 0,
                    };
                    match out.push_data(m) {
                        Ok(()) => pending_bytes -= n,
                        Err(m) => {
                            pending.push_front(m);
                            break;
                        }
                    }
                }
            }
        });
        if let Some(old) = self.subs.insert(topic, task) {
            old.abort();
        }
    }

    fn call_service(&mut self, service: &str, args: &Value, id: &Id) {
        if !self.topic_allowed(service, id) {
            self.send(&protocol::service_response(service, id, false, json!({})));
            return;
        }
        match service {
            s if s == ESTOP_SERVICE => {
                let (result, values) = match estop_request(args) {
                    EStopRequest::Release => match self.hub.release_estop(self.id) {
                        Ok(()) => (true, json!({"success": true, "message": "e-stop released"})),
                        Err(held) => {
                            let m = held.to_string();
                            self.send_urgent(&protocol::status(
                                Level::Error,
                                &format!("{service}: {m}"),
                                id,
                            ));
                            (true, json!({"success": false, "message": m}))
                        }
                    },
                    EStopRequest::Engage => {
                        self.hub.engage_estop(Some(self.id));
                        (true, json!({"success": true, "message": "e-stop engaged"}))
                    }
                    EStopRequest::Unclear => {
                        self.hub.engage_estop(Some(self.id));
                        let m = "request not understood (want {\"data\": true} or {\"data\": false}): e-stop engaged as a precaution";
                        self.send_urgent(&protocol::status(
                            Level::Error,
                            &format!("{service}: {m}"),
                            id,
                        ));
                        (false, json!({"success": false, "message": m}))
                    }
                };
                self.send_urgent(&protocol::service_response(service, id, result, values));
            }
            s if s == STATUS_SERVICE => {
                let v = self.hub.status_json().to_string();
                self.send(&protocol::service_response(
                    service,
                    id,
                    true,
                    json!({"success": true, "message": v}),
                ));
            }
            _ => {
                self.status(Level::Error, &format!("unknown service `{service}`"), id);
                self.send(&protocol::service_response(service, id, false, json!({})));
            }
        }
    }
}

fn inbound_type(topic: &str) -> Option<&'static str> {
    match topic {
        t if t == CMD_VEL.0 => Some(CMD_VEL.1),
        t if t == ESTOP_TOPIC.0 => Some(ESTOP_TOPIC.1),
        _ => None,
    }
}
