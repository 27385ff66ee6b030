//! rosbridge v2 ops (RobotWebTools/rosbridge_suite, ROSBRIDGE_PROTOCOL.md): parsing with one typed
//! error per problem, and the messages the gateway sends.
use serde_json::{json, Map, Value};

/// A message id as the client sent it (string or number), echoed back.
pub type Id = Option<Value>;

/// One incoming op.
#[derive(Debug, Clone, PartialEq)]
pub enum Op {
    /// Authentication: `{"op": "auth", "token": ...}` (or rosbridge v1's `mac` field).
    Auth { token: String },
    /// `advertise {topic, type}`.
    Advertise { topic: String, ty: String },
    /// `unadvertise {topic}`.
    Unadvertise { topic: String },
    /// `publish {topic, msg}`.
    Publish { topic: String, msg: Value },
    /// `subscribe {topic, type?, throttle_rate?, queue_length?}`.
    Subscribe {
        topic: String,
        ty: Option<String>,
        throttle_rate_ms: u64,
        queue_length: usize,
    },
    /// `unsubscribe {topic}`.
    Unsubscribe { topic: String },
    /// `call_service {service, args?}`.
    CallService { service: String, args: Value },
    /// `set_level {level}`.
    SetLevel { level: Level },
    /// `status` from a client (ignored).
    Status,
}

/// A parsed op with its id.
#[derive(Debug, Clone, PartialEq)]
pub struct Incoming {
    /// The op.
    pub op: Op,
    /// The client's id, if any.
    pub id: Id,
}

/// Status levels, in increasing severity; `None` silences everything.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Informational.
    Info,
    /// Something was adjusted or ignored.
    Warning,
    /// A message was refused.
    Error,
    /// No status messages.
    None,
}

impl Level {
    /// rosbridge's name.
    pub fn name(self) -> &'static str {
        match self {
            Level::Info => "info",
            Level::Warning => "warning",
            Level::Error => "error",
            Level::None => "none",
        }
    }
}

/// Why an incoming message was refused (sent back as an error status).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// Not JSON.
    #[error("malformed JSON: {0}")]
    Json(String),
    /// JSON but not an object with a string `op`.
    #[error("a message must be a JSON object with a string `op`")]
    NoOp,
    /// An op this gateway does not implement.
    #[error("unknown op `{0}`")]
    UnknownOp(String),
    /// A required field is missing or of the wrong type.
    #[error("op `{op}`: field `{field}` is missing or not a {want}")]
    Field {
        op: String,
        field: &'static str,
        want: &'static str,
    },
    /// A field with a value outside its range.
    #[error("op `{op}`: {detail}")]
    Value { op: String, detail: String },
}

fn text(o: &Map<String, Value>, op: &str, field: &'static str) -> Result<String, ProtocolError> {
    o.get(field)
        .and_then(Value::as_str)
        .map(str::to_string)
        .ok_or(ProtocolError::Field {
            op: op.into(),
            field,
            want: "string",
        })
}

fn opt_uint(o: &Map<String, Value>, op: &str, field: &'static str) -> Result<u64, ProtocolError> {
    match o.get(field) {
        None | Some(Value::Null) => Ok(0),
        Some(v) => v
            .as_u64()
            .or_else(|| {
                v.as_f64()
                    .filter(|f| *f >= 0.0 && f.fract() == 0.0)
                    .map(|f| f as u64)
            })
            .ok_or(ProtocolError::Field {
                op: op.into(),
                field,
                want: "non-negative integer",
            }),
    }
}

/// Parses one text frame. The id (if readable) is returned with the error so the status can echo it.
pub fn parse(s: &str) -> Result<Incoming, (ProtocolError, Id)> {
    let v: Value =
        serde_json::from_str(s).map_err(|e| (ProtocolError::Json(e.to_string()), None))?;
    let o = v.as_object().ok_or((ProtocolError::NoOp, None))?;
    let id = o
        .get("id")
        .filter(|i| i.is_string() || i.is_number())
        .cloned();
    let op = o
        .get("op")
        .and_then(Value::as_str)
        .ok_or((ProtocolError::NoOp, id.clone()))?;
    let r = (|| {
        Ok(match op {
            "auth" => Op::Auth {
                token: o
                    .get("token")
                    .or_else(|| o.get("mac"))
                    .and_then(Value::as_str)
                    .map(str::to_string)
                    .ok_or(ProtocolError::Field {
                        op: op.into(),
                        field: "token",
                        want: "string",
                    })?,
            },
            "advertise" => Op::Advertise {
                topic: text(o, op, "topic")?,
                ty: text(o, op, "type")?,
            },
            "unadvertise" => Op::Unadvertise {
                topic: text(o, op, "topic")?,
            },
            "publish" => Op::Publish {
                topic: text(o, op, "topic")?,
                msg: o.get("msg").cloned().unwrap_or_else(|| json!({})),
            },
            "subscribe" => Op::Subscribe {
                topic: text(o, op, "topic")?,
                ty: match o.get("type") {
                    None | Some(Value::Null) => None,
                    Some(Value::String(s)) => Some(s.clone()),
                    Some(_) => {
                        return Err(ProtocolError::Field {
                            op: op.into(),
                            field: "type",
                            want: "string",
                        })
                    }
                },
                throttle_rate_ms: opt_uint(o, op, "throttle_rate")?,
                queue_length: opt_uint(o, op, "queue_length")? as usize,
            },
            "unsubscribe" => Op::Unsubscribe {
                topic: text(o, op, "topic")?,
            },
            "call_service" => Op::CallService {
                service: text(o, op, "service")?,
                args: o.get("args").cloned().unwrap_or_else(|| json!({})),
            },
            "set_level" => Op::SetLevel {
                level: match text(o, op, "level")?.as_str() {
                    "info" => Level::Info,
                    "warning" => Level::Warning,
                    "error" => Level::Error,
                    "none" => Level::None,
                    l => {
                        return Err(ProtocolError::Value {
                            op: op.into(),
                            detail: format!("level `{l}` is not info, warning, error or none"),
                        })
                    }
                },
            },
            "status" => Op::Status,
            other => return Err(ProtocolError::UnknownOp(other.into())),
        })
    })();
    r.map(|op| Incoming { op, id: id.clone() })
        .map_err(|e| (e, id))
}

/// `pkg/Name` and `pkg/msg/Name` (or `pkg/srv/Name`) name the same type: the short form.
pub fn normalise_type(t: &str) -> String {
    let parts: Vec<&str> = t.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg" | "srv", name] => format!("{pkg}/{name}"),
        _ => t.to_string(),
    }
}

/// A `status` message.
pub fn status(level: Level, msg: &str, id: &Id) -> Value {
    let mut v = json!({"op": "status", "level": level.name(), "msg": msg});
    if let Some(i) = id {
        v["id"] = i.clone();
    }
    v
}

/// A `publish` to a subscriber.
pub fn publish(topic: &str, msg: Value) -> Value {
    json!({"op": "publish", "topic": topic, "msg": msg})
}

/// A `service_response`.
pub fn service_response(service: &str, id: &Id, result: bool, values: Value) -> Value {
    let mut v =
        json!({"op": "service_response", "service": service, "result": result, "values": values});
    if let Some(i) = id {
        v["id"] = i.clone();
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_ops_roslibjs_sends() {
        let a = parse(r#"{"op":"advertise","id":"advertise:/cmd_vel:1","topic":"/cmd_vel","type":"geometry_msgs/Twist"}"#).unwrap();
        assert_eq!(a.id, Some(json!("advertise:/cmd_vel:1")));
        assert_eq!(
            a.op,
            Op::Advertise {
                topic: "/cmd_vel".into(),
                ty: "geometry_msgs/Twist".into()
            }
        );
        let s = parse(r#"{"op":"subscribe","id":7,"topic":"/odom","type":"nav_msgs/msg/Odometry","throttle_rate":100,"queue_length":2}"#).unwrap();
        assert_eq!(
            s.op,
            Op::Subscribe {
                topic: "/odom".into(),
                ty: Some("nav_msgs/msg/Odometry".into()),
                throttle_rate_ms: 100,
                queue_length: 2
            }
        );
        assert!(matches!(
            parse(r#"{"op":"publish","topic":"/cmd_vel"}"#).unwrap().op,
            Op::Publish { .. }
        ));
        assert_eq!(
            parse(r#"{"op":"set_level","level":"error"}"#).unwrap().op,
            Op::SetLevel {
                level: Level::Error
            }
        );
        assert_eq!(
            parse(r#"{"op":"auth","mac":"s3cret"}"#).unwrap().op,
            Op::Auth {
                token: "s3cret".into()
            }
        );
    }

    #[test]
    fn every_problem_has_its_error_and_keeps_the_id() {
        assert!(matches!(
            parse("{not json"),
            Err((ProtocolError::Json(_), None))
        ));
        assert!(matches!(parse("[1,2]"), Err((ProtocolError::NoOp, None))));
        assert!(matches!(
            parse(r#"{"op":5,"id":"x"}"#),
            Err((ProtocolError::NoOp, Some(_)))
        ));
        match parse(r#"{"op":"fly","id":"q"}"#) {
            Err((ProtocolError::UnknownOp(o), id)) => {
                assert_eq!((o.as_str(), id), ("fly", Some(json!("q"))))
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            parse(r#"{"op":"publish","topic":3}"#),
            Err((ProtocolError::Field { field: "topic", .. }, _))
        ));
        assert!(matches!(
            parse(r#"{"op":"subscribe","topic":"/odom","throttle_rate":-5}"#),
            Err((
                ProtocolError::Field {
                    field: "throttle_rate",
                    ..
                },
                _
            ))
        ));
        assert!(matches!(
            parse(r#"{"op":"set_level","level":"loud"}"#),
            Err((ProtocolError::Value { .. }, _))
        ));
    }

    #[test]
    fn type_names_with_and_without_msg() {
        assert_eq!(
            normalise_type("geometry_msgs/msg/Twist"),
            "geometry_msgs/Twist"
        );
        assert_eq!(normalise_type("geometry_msgs/Twist"), "geometry_msgs/Twist");
        assert_eq!(normalise_type("std_srvs/srv/SetBool"), "std_srvs/SetBool");
    }
}
