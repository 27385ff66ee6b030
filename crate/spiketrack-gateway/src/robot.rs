//! Robot backends: where safe velocity commands go and where odometry comes from.
use crate::msgs::{now_stamp, Odom, Twist};

/// A robot the gateway drives.
pub trait Backend: Send {
    /// Applies `cmd` (already through the safety limits) for the next `dt` seconds.
    fn command(&mut self, cmd: Twist, dt: f64);
    /// The latest odometry, if the robot reports any that is current: its `stamp` is when the
    /// gateway got it (wall clock), and a backend returns `None` rather than odometry it has not
    /// heard for a while.
    fn odometry(&self) -> Option<Odom>;
    /// A short name for logs and status.
    fn name(&self) -> String;
    /// Whether commands reach the robot now (a remote robot's link can be down; the gateway then
    /// stops and refuses commands until it is back).
    fn link_up(&self) -> bool {
        true
    }
    /// For a backend that sends commands asynchronously: the last command written to the robot and
    /// when, so a shutdown can wait until a zero has gone out. `None`: commands take effect in
    /// [`Backend::command`] itself.
    fn delivery(&self) -> Option<tokio::sync::watch::Receiver<Option<Delivered>>> {
        None
    }
    /// For a backend that sends asynchronously: write the current command now, whatever the
    /// link's state (held back for silence, or reconnecting), as a shutdown must. Nothing to do for
    /// one whose commands take effect in [`Backend::command`].
    fn write_now(&mut self) {}
}

/// A command as written to a remote robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Delivered {
    /// When the write completed.
    pub at: std::time::Instant,
    /// What was written.
    pub twist: Twist,
}

/// The simulated robot's physical limits (Robotnik Summit-XL-like: 3 m/s top speed, skid-steer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimLimits {
    /// Top forward speed, m/s.
    pub max_linear: f64,
    /// Top turning rate, rad/s.
    pub max_angular: f64,
    /// Largest acceleration the motors give, m/s^2.
    pub linear_accel: f64,
    /// Largest angular acceleration, rad/s^2.
    pub angular_accel: f64,
}

impl Default for SimLimits {
    fn default() -> Self {
        SimLimits {
            max_linear: 3.0,
            max_angular: 3.0,
            linear_accel: 2.0,
            angular_accel: 4.0,
        }
    }
}

/// A differential-drive robot integrating its pose: `x += v cos(theta) dt`, `y += v sin(theta) dt`,
/// `theta += w dt`, with `v` and `w` following the command within the motors' limits.
#[derive(Debug, Clone)]
pub struct SimRobot {
    limits: SimLimits,
    state: Odom,
}

impl SimRobot {
    /// A robot at the origin, facing +x, at rest.
    pub fn new(limits: SimLimits) -> Self {
        SimRobot::at(limits, 0.0, 0.0, 0.0)
    }

    /// A robot at `(x, y, theta)`.
    pub fn at(limits: SimLimits, x: f64, y: f64, theta: f64) -> Self {
        SimRobot {
            limits,
            state: Odom {
                x,
                y,
                theta,
                stamp: now_stamp(),
                ..Odom::default()
            },
        }
    }
}

impl Backend for SimRobot {
    fn command(&mut self, cmd: Twist, dt: f64) {
        let l = &self.limits;
        let s = &mut self.state;
        let v = cmd.linear_x.clamp(-l.max_linear, l.max_linear);
        let w = cmd.angular_z.clamp(-l.max_angular, l.max_angular);
        s.v += (v - s.v).clamp(-l.linear_accel * dt, l.linear_accel * dt);
        s.w += (w - s.w).clamp(-l.angular_accel * dt, l.angular_accel * dt);
        // midpoint heading for the step
        let th = s.theta + 0.5 * s.w * dt;
        s.x += s.v * th.cos() * dt;
        s.y += s.v * th.sin() * dt;
        s.theta = (s.theta + s.w * dt + std::f64::consts::PI)
            .rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        s.stamp = now_stamp();
    }

    fn odometry(&self) -> Option<Odom> {
        Some(self.state)
    }

    fn name(&self) -> String {
        "sim".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_a_circle_and_respects_motor_limits() {
        let mut r = SimRobot::new(SimLimits::default());
        // v = 0.5, w = 0.5: after the ramp, a circle of radius 1 m
        let cmd = Twist {
            linear_x: 0.5,
            linear_y: 0.0,
            angular_z: 0.5,
        };
        r.command(cmd, 0.1);
        let o = r.odometry().unwrap();
        assert!(
            (o.v - 0.2).abs() < 1e-12 && (o.w - 0.4).abs() < 1e-12,
            "ramped: {o:?}"
        );
        for _ in 0..2000 {
            r.command(cmd, 0.01);
        }
        let o = r.odometry().unwrap();
        // the circle's centre is near (0, 1) (offset slightly by the ramp)
        let rad = (o.x.powi(2) + (o.y - 1.0).powi(2)).sqrt();
        assert!((rad - 1.0).abs() < 0.05, "radius {rad}");
        assert!(o.theta.abs() <= std::f64::consts::PI);
        let mut r = SimRobot::new(SimLimits::default());
        for _ in 0..100 {
            r.command(
                Twist {
                    linear_x: 10.0,
                    linear_y: 0.0,
                    angular_z: 0.0,
                },
                0.1,
            );
        }
        assert_eq!(r.odometry().unwrap().v, 3.0);
    }
}
