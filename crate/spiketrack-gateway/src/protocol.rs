//! rosbridge v2 ops (RobotWebTools/rosbridge_suite, ROSBRIDGE_PROTOCOL.md): parsing with one typed
//! error per problem, and the messages the gateway sends.
//!
//! Parsing is strict where a lenient reading could be read two ways: an object with a repeated key
//! is refused (serde keeps the last, a proxy or a log may keep the first, so
//! `{"data": true, "data": false}` would be a release to one and an engage to the other), and every
//! string the gateway may echo back (`id`, `op`, topic, service, type, level) is bounded by
//! [`MAX_FIELD_BYTES`], so no answer is much larger than its template.
use crate::secret::Secret;
use serde::de::{DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{json, Map, Value};
use std::fmt;

/// A message id as the client sent it (string or number), echoed back.
pub type Id = Option<Value>;

/// The longest `id`, `op`, topic, service, type or level string accepted (they are echoed back in
/// answers; roslibjs's ids are like `call_service:/gateway/estop:12`).
pub const MAX_FIELD_BYTES: usize = 256;

/// One incoming op.
#[derive(Debug, Clone, PartialEq)]
pub enum Op {
    /// Authentication: `{"op": "auth", "token": ...}` (or rosbridge v1's `mac` field).
    Auth { token: Secret },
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
    /// An object with the same key twice (at any depth).
    #[error("the key `{0}` appears twice in one object: refused (a reader keeping the first and one keeping the last would disagree)")]
    DuplicateKey(String),
    /// An `id` or `op` longer than [`MAX_FIELD_BYTES`].
    #[error("`{0}` is longer than {MAX_FIELD_BYTES} bytes")]
    TooLong(&'static str),
}

/// Which safety-relevant names a message mentions anywhere as a string value (after JSON
/// unescaping, so `"\/gateway\/estop"` counts): a refused message that mentions the e-stop engages
/// it, one that mentions `/cmd_vel` stops the robot if its sender commands it (fail closed).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Mentions {
    /// `/gateway/estop` (the e-stop topic and service).
    pub estop: bool,
    /// `/cmd_vel`.
    pub cmd_vel: bool,
}

/// A message the gateway refuses: why, its id if readable, what it mentions.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    /// Why.
    pub error: ProtocolError,
    /// The id, if it could be read (and is within bounds).
    pub id: Id,
    /// The safety-relevant names it mentions.
    pub mentions: Mentions,
}

/// What the strict reader found besides the value.
#[derive(Default)]
struct Scan {
    duplicate: Option<String>,
    mentions: Mentions,
}

/// Reads a JSON value like `serde_json::Value` does, but records repeated keys (keeping the first)
/// and the safety-relevant names instead of silently keeping the last.
struct Strict<'a>(&'a mut Scan);

impl<'de> DeserializeSeed<'de> for Strict<'_> {
    type Value = Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Strict<'_> {
    type Value = Value;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E: serde::de::Error>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Value, E> {
        self.visit_string(v.to_string())
    }
    fn visit_string<E: serde::de::Error>(self, v: String) -> Result<Value, E> {
        match v.as_str() {
            n if n == crate::hub::ESTOP_SERVICE || n == crate::hub::ESTOP_TOPIC.0 => {
                self.0.mentions.estop = true
            }
            n if n == crate::hub::CMD_VEL.0 => self.0.mentions.cmd_vel = true,
            _ => {}
        }
        Ok(Value::String(v))
    }
    fn visit_unit<E: serde::de::Error>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_none<E: serde::de::Error>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut v = Vec::new();
        while let Some(x) = seq.next_element_seed(Strict(&mut *self.0))? {
            v.push(x);
        }
        Ok(Value::Array(v))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut m = Map::new();
        while let Some(k) = map.next_key::<String>()? {
            let v = map.next_value_seed(Strict(&mut *self.0))?;
            if m.contains_key(&k) {
                if self.0.duplicate.is_none() {
                    self.0.duplicate = Some(k.chars().take(MAX_FIELD_BYTES / 4).collect());
                }
            } else {
                m.insert(k, v);
            }
        }
        Ok(Value::Object(m))
    }
}

/// Parses `s` strictly (see the module docs): the value, or why not, with what it mentions.
fn strict_value(s: &str) -> (Result<Value, ProtocolError>, Mentions) {
    let mut scan = Scan::default();
    let mut de = serde_json::Deserializer::from_str(s);
    let r = Strict(&mut scan)
        .deserialize(&mut de)
        .and_then(|v| de.end().map(|()| v));
    let mut mentions = scan.mentions;
    // unreadable JSON may still be meant for the e-stop
    mentions.estop |= s.contains(crate::hub::ESTOP_SERVICE);
    mentions.cmd_vel |= s.contains(crate::hub::CMD_VEL.0);
    let r = match (r, scan.duplicate) {
        (Err(e), _) => Err(ProtocolError::Json(e.to_string())),
        (Ok(_), Some(k)) => Err(ProtocolError::DuplicateKey(k)),
        (Ok(v), None) => Ok(v),
    };
    (r, mentions)
}

fn text(o: &Map<String, Value>, op: &str, field: &'static str) -> Result<String, ProtocolError> {
    let t = o
        .get(field)
        .and_then(Value::as_str)
        .ok_or(ProtocolError::Field {
            op: op.into(),
            field,
            want: "string",
        })?;
    if t.len() > MAX_FIELD_BYTES {
        return Err(ProtocolError::Value {
            op: op.into(),
            detail: format!("field `{field}` is longer than {MAX_FIELD_BYTES} bytes"),
        });
    }
    Ok(t.to_string())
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

/// Parses one text frame. A refusal carries the id (if readable) so the status can echo it, and what
/// the message mentions.
pub fn parse(s: &str) -> Result<Incoming, Refused> {
    let (v, mentions) = strict_value(s);
    let refused = |error, id| Refused {
        error,
        id,
        mentions,
    };
    let v = v.map_err(|e| refused(e, None))?;
    let o = v
        .as_object()
        .ok_or_else(|| refused(ProtocolError::NoOp, None))?;
    let id = match o.get("id") {
        Some(Value::String(i)) if i.len() > MAX_FIELD_BYTES => {
            return Err(refused(ProtocolError::TooLong("id"), None))
        }
        i => i.filter(|i| i.is_string() || i.is_number()).cloned(),
    };
    let op = o
        .get("op")
        .and_then(Value::as_str)
        .ok_or_else(|| refused(ProtocolError::NoOp, id.clone()))?;
    if op.len() > MAX_FIELD_BYTES {
        return Err(refused(ProtocolError::TooLong("op"), id));
    }
    let r = (|| {
        Ok(match op {
            "auth" => {
                // a token and a `mac` that differ could each be read as the one meant
                if let (Some(t), Some(m)) = (o.get("token"), o.get("mac")) {
                    if t != m {
                        return Err(ProtocolError::Value {
                            op: op.into(),
                            detail: "both `token` and `mac` given, and they differ".into(),
                        });
                    }
                }
                Op::Auth {
                    token: o
                        .get("token")
                        .or_else(|| o.get("mac"))
                        .and_then(Value::as_str)
                        .map(Secret::from)
                        .ok_or(ProtocolError::Field {
                            op: op.into(),
                            field: "token",
                            want: "string",
                        })?,
                }
            }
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
        .map_err(|e| refused(e, id))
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
        assert!(parse(r#"{"op":"auth","mac":"a","token":"b"}"#).is_err());
    }

    fn err(s: &str) -> (ProtocolError, Id) {
        match parse(s) {
            Err(r) => (r.error, r.id),
            Ok(i) => panic!("{s} parsed: {i:?}"),
        }
    }

    #[test]
    fn every_problem_has_its_error_and_keeps_the_id() {
        assert!(matches!(err("{not json"), (ProtocolError::Json(_), None)));
        assert!(matches!(err("[1,2]"), (ProtocolError::NoOp, None)));
        assert!(matches!(
            err(r#"{"op":5,"id":"x"}"#),
            (ProtocolError::NoOp, Some(_))
        ));
        match err(r#"{"op":"fly","id":"q"}"#) {
            (ProtocolError::UnknownOp(o), id) => {
                assert_eq!((o.as_str(), id), ("fly", Some(json!("q"))))
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            err(r#"{"op":"publish","topic":3}"#),
            (ProtocolError::Field { field: "topic", .. }, _)
        ));
        assert!(matches!(
            err(r#"{"op":"subscribe","topic":"/odom","throttle_rate":-5}"#),
            (
                ProtocolError::Field {
                    field: "throttle_rate",
                    ..
                },
                _
            )
        ));
        assert!(matches!(
            err(r#"{"op":"set_level","level":"loud"}"#),
            (ProtocolError::Value { .. }, _)
        ));
    }

    #[test]
    fn repeated_keys_are_refused_at_any_depth_and_say_what_they_mention() {
        for s in [
            r#"{"op":"call_service","service":"/gateway/estop","args":{"data":true,"data":false}}"#,
            r#"{"op":"call_service","service":"\/gateway\/estop","args":{"data":false},"args":{"data":false}}"#,
            r#"{"op":"call_service","op":"publish","service":"/gateway/estop","args":{"data":false}}"#,
        ] {
            let r = parse(s).unwrap_err();
            assert!(matches!(r.error, ProtocolError::DuplicateKey(_)), "{s}");
            assert!(r.mentions.estop && !r.mentions.cmd_vel, "{s}");
        }
        let r = parse(r#"{"op":"publish","topic":"/cmd_vel","msg":{"linear":{"x":0.4,"x":0}}}"#)
            .unwrap_err();
        assert_eq!(r.error, ProtocolError::DuplicateKey("x".into()));
        assert!(r.mentions.cmd_vel && !r.mentions.estop);
        let r = parse(r#"{"op":"auth","token":"a","token":"b"}"#).unwrap_err();
        assert_eq!(r.error, ProtocolError::DuplicateKey("token".into()));
        // unreadable JSON naming the e-stop still counts as meant for it
        assert!(
            parse(r#"{"op":"call_service","service":"/gateway/estop","#)
                .unwrap_err()
                .mentions
                .estop
        );
        // the same keys in different objects are fine
        assert!(parse(
            r#"{"op":"publish","topic":"/cmd_vel","msg":{"linear":{"x":1},"angular":{"x":0}}}"#
        )
        .is_ok());
    }

    #[test]
    fn echoed_strings_are_bounded() {
        let long = "i".repeat(MAX_FIELD_BYTES + 1);
        let ok = "i".repeat(MAX_FIELD_BYTES);
        let r = parse(
            &json!({"op": "call_service", "service": "/gateway/estop", "id": long}).to_string(),
        )
        .unwrap_err();
        assert_eq!((r.error, r.id), (ProtocolError::TooLong("id"), None));
        assert!(r.mentions.estop);
        assert!(parse(&json!({"op": "status", "id": ok}).to_string()).is_ok());
        assert_eq!(
            err(&json!({"op": long}).to_string()).0,
            ProtocolError::TooLong("op")
        );
        for field in ["topic", "type"] {
            let mut m =
                json!({"op": "advertise", "topic": "/cmd_vel", "type": "geometry_msgs/Twist"});
            m[field] = json!(long);
            let (e, _) = err(&m.to_string());
            assert!(matches!(e, ProtocolError::Value { .. }), "{field}: {e:?}");
            assert!(e.to_string().len() < 2 * MAX_FIELD_BYTES, "{field}: {e}");
        }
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
