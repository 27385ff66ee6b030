//! The ROS messages the gateway reads and writes, as rosbridge JSON.
use serde_json::{json, Value};

/// `geometry_msgs/Twist` restricted to what a ground robot uses, after validation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Twist {
    /// `linear.x`, m/s (REP 103: forward).
    pub linear_x: f64,
    /// `linear.y`, m/s (kept to report it; a differential drive ignores it).
    pub linear_y: f64,
    /// `angular.z`, rad/s (counter-clockwise).
    pub angular_z: f64,
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MsgError {
    /// A field that is present but not a finite number (NaN and infinity arrive as `null`).
    #[error("field `{0}` must be a finite number")]
    NotFinite(String),
    /// A message or sub-message that is not a JSON object.
    #[error("`{0}` must be an object")]
    NotObject(String),
    /// A field of the wrong JSON type.
    #[error("field `{0}` has the wrong type")]
    WrongType(String),
}

fn vec3(v: Option<&Value>, name: &str) -> Result<[f64; 3], MsgError> {
    let Some(v) = v else { return Ok([0.0; 3]) };
    let o = v
        .as_object()
        .ok_or_else(|| MsgError::NotObject(name.into()))?;
    let mut out = [0.0; 3];
    for (k, key) in ["x", "y", "z"].iter().enumerate() {
        if let Some(f) = o.get(*key) {
            let x = f
                .as_f64()
                .filter(|x| x.is_finite())
                .ok_or_else(|| MsgError::NotFinite(format!("{name}.{key}")))?;
            out[k] = x;
        }
    }
    Ok(out)
}

impl Twist {
    /// Reads a Twist: missing fields are 0 (as rosbridge fills defaults); NaN, infinity (`null` on
    /// the wire), strings and other non-numbers are errors.
    pub fn from_json(msg: &Value) -> Result<Twist, MsgError> {
        let o = msg
            .as_object()
            .ok_or_else(|| MsgError::NotObject("msg".into()))?;
        let l = vec3(o.get("linear"), "linear")?;
        let a = vec3(o.get("angular"), "angular")?;
        Ok(Twist {
            linear_x: l[0],
            linear_y: l[1],
            angular_z: a[2],
        })
    }

    /// The rosbridge JSON of this Twist.
    pub fn to_json(&self) -> Value {
        json!({"linear": {"x": self.linear_x, "y": self.linear_y, "z": 0.0},
               "angular": {"x": 0.0, "y": 0.0, "z": self.angular_z}})
    }

    /// Zero velocity.
    pub fn is_zero(&self) -> bool {
        self.linear_x == 0.0 && self.linear_y == 0.0 && self.angular_z == 0.0
    }
}

/// Planar odometry.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Odom {
    /// Seconds since the Unix epoch.
    pub stamp: f64,
    /// Position, metres (odom frame).
    pub x: f64,
    /// Position, metres.
    pub y: f64,
    /// Heading, radians (counter-clockwise from x).
    pub theta: f64,
    /// Forward speed, m/s.
    pub v: f64,
    /// Turning rate, rad/s.
    pub w: f64,
}

impl Odom {
    /// `nav_msgs/Odometry` as rosbridge JSON (header, pose, twist; covariances omitted).
    pub fn to_json(&self) -> Value {
        let sec = self.stamp.floor();
        json!({
            "header": {"stamp": {"sec": sec as i64, "nanosec": ((self.stamp - sec) * 1e9) as u64},
                        "frame_id": "odom"},
            "child_frame_id": "base_link",
            "pose": {"pose": {"position": {"x": self.x, "y": self.y, "z": 0.0},
                               "orientation": {"x": 0.0, "y": 0.0, "z": (self.theta / 2.0).sin(),
                                               "w": (self.theta / 2.0).cos()}}},
            "twist": {"twist": {"linear": {"x": self.v, "y": 0.0, "z": 0.0},
                                 "angular": {"x": 0.0, "y": 0.0, "z": self.w}}}
        })
    }

    /// Reads the fields [`Odom::to_json`] writes (also from a real robot's rosbridge).
    pub fn from_json(m: &Value) -> Option<Odom> {
        let p = &m["pose"]["pose"];
        let t = &m["twist"]["twist"];
        let (qz, qw) = (
            p["orientation"]["z"].as_f64()?,
            p["orientation"]["w"].as_f64()?,
        );
        let st = &m["header"]["stamp"];
        let stamp = st["sec"].as_f64().unwrap_or(0.0)
            + st["nanosec"]
                .as_f64()
                .or(st["nsec"].as_f64())
                .unwrap_or(0.0)
                * 1e-9;
        Some(Odom {
            stamp,
            x: p["position"]["x"].as_f64()?,
            y: p["position"]["y"].as_f64()?,
            theta: 2.0 * qz.atan2(qw),
            v: t["linear"]["x"].as_f64().unwrap_or(0.0),
            w: t["angular"]["z"].as_f64().unwrap_or(0.0),
        })
    }
}

/// What a request to the e-stop (the `/gateway/estop` topic's `std_msgs/Bool` or the service's
/// `std_srvs/SetBool`) asks for. Only the exact release form releases: anything that is neither it
/// nor an exact engage is [`EStopRequest::Unclear`], which the gateway treats as an engage (fail
/// closed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EStopRequest {
    /// `{"data": true}`, or rosbridge's positional form `[true]`.
    Engage,
    /// Exactly `{"data": false}`.
    Release,
    /// Anything else: missing, `{}`, `null`, `true`, `"true"`, `[false]`, extra fields, ...
    Unclear,
}

/// Reads an e-stop request (see [`EStopRequest`]).
pub fn estop_request(v: &Value) -> EStopRequest {
    match v {
        Value::Object(o) if o.len() == 1 => match o.get("data") {
            Some(Value::Bool(false)) => EStopRequest::Release,
            Some(Value::Bool(true)) => EStopRequest::Engage,
            _ => EStopRequest::Unclear,
        },
        Value::Array(a) if a.len() == 1 && a[0] == Value::Bool(true) => EStopRequest::Engage,
        _ => EStopRequest::Unclear,
    }
}

/// Seconds since the Unix epoch (for stamps).
pub fn now_stamp() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twist_defaults_and_rejections() {
        let t = Twist::from_json(&json!({"linear": {"x": 0.2}, "angular": {"z": -0.5}})).unwrap();
        assert_eq!(
            t,
            Twist {
                linear_x: 0.2,
                linear_y: 0.0,
                angular_z: -0.5
            }
        );
        assert_eq!(Twist::from_json(&json!({})).unwrap(), Twist::default());
        for bad in [
            json!({"linear": {"x": null}}),
            json!({"linear": {"x": "fast"}}),
            json!({"linear": 3}),
            json!([1, 2]),
            json!({"angular": {"z": f64::INFINITY}}),
        ] {
            assert!(Twist::from_json(&bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn only_the_exact_release_releases() {
        assert_eq!(
            estop_request(&json!({"data": false})),
            EStopRequest::Release
        );
        assert_eq!(estop_request(&json!({"data": true})), EStopRequest::Engage);
        assert_eq!(estop_request(&json!([true])), EStopRequest::Engage);
        for v in [
            json!({}),
            json!(null),
            json!(true),
            json!(false),
            json!("true"),
            json!("false"),
            json!([false]),
            json!([true, false]),
            json!({"data": "false"}),
            json!({"data": 0}),
            json!({"data": null}),
            json!({"data": false, "x": 1}),
            json!({"Data": false}),
        ] {
            assert_eq!(estop_request(&v), EStopRequest::Unclear, "{v}");
        }
    }

    #[test]
    fn odometry_round_trip() {
        let o = Odom {
            stamp: 12.25,
            x: 1.0,
            y: -2.0,
            theta: 0.7,
            v: 0.3,
            w: -0.1,
        };
        let back = Odom::from_json(&o.to_json()).unwrap();
        assert!((back.theta - 0.7).abs() < 1e-12 && back.x == 1.0 && back.v == 0.3);
        assert!((back.stamp - 12.25).abs() < 1e-6);
    }
}
