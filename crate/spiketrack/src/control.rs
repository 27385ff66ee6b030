//! The pursuit controller (the paper's robot behaviour): turn toward the tracked target, drive toward
//! it, stop at a set distance and resume when it moves further away.
//!
//! Geometry (pinhole camera, square pixels, principal point at the image centre): with image width
//! `W`, horizontal field of view `phi`, the focal length in pixels is `f = (W / 2) / tan(phi / 2)`.
//! For a box with centre `c_x = x + w / 2` and height `h`:
//! * bearing `b = atan((c_x - W / 2) / f)`, positive to the right of the optical axis;
//! * distance `d = H f / h` for a target of real height `H` (metres).
//!
//! Command (REP 103: `linear.x` forward m/s, `angular.z` counter-clockwise rad/s):
//! * `angular.z = -k_w sign(b) max(|b| - b_0, 0)`: a dead band `b_0` so a still target does not make
//!   the robot hunt;
//! * `linear.x = k_v (d - d_stop) max(cos b, 0)` while approaching, 0 while holding; the controller
//!   holds once `d <= d_stop` and approaches again only when `d > d_stop + margin` (hysteresis, so
//!   the robot does not creep back and forth at the stop distance);
//! * both clamped to their maxima and low-pass filtered, `u <- u + a (u* - u)`;
//! * zero at once (no filtering) when there is no target or its score is below `min_score`.

use crate::error::{Error, Result};
use crate::frame::BBox;

/// Controller settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PursuitConfig {
    /// Horizontal field of view of the camera, degrees.
    pub hfov_deg: f64,
    /// Assumed real height of the target, metres (1.7: a standing person).
    pub target_height_m: f64,
    /// Stop this far from the target, metres.
    pub stop_distance_m: f64,
    /// Resume approaching when the target is this much beyond the stop distance, metres.
    pub resume_margin_m: f64,
    /// Forward gain `k_v`, 1/s.
    pub k_linear: f64,
    /// Turning gain `k_w`, 1/s.
    pub k_angular: f64,
    /// Bearing dead band `b_0`, radians.
    pub bearing_deadband_rad: f64,
    /// Largest forward speed, m/s.
    pub max_linear: f64,
    /// Largest turning rate, rad/s.
    pub max_angular: f64,
    /// Low-pass factor `a` in `(0, 1]` per update (1 = no filtering).
    pub smoothing: f64,
    /// Below this tracker score the command is zero.
    pub min_score: f32,
}

impl Default for PursuitConfig {
    fn default() -> Self {
        PursuitConfig {
            hfov_deg: 60.0,
            target_height_m: 1.7,
            stop_distance_m: 1.5,
            resume_margin_m: 0.3,
            k_linear: 0.6,
            k_angular: 1.2,
            bearing_deadband_rad: 0.03,
            max_linear: 0.5,
            max_angular: 1.0,
            smoothing: 0.5,
            min_score: 0.3,
        }
    }
}

impl PursuitConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let ok = pos(self.hfov_deg)
            && self.hfov_deg < 180.0
            && pos(self.target_height_m)
            && nonneg(self.stop_distance_m)
            && nonneg(self.resume_margin_m)
            && nonneg(self.k_linear)
            && nonneg(self.k_angular)
            && nonneg(self.bearing_deadband_rad)
            && self.bearing_deadband_rad <= crate::limits::MAX_ANGLE_DEG.to_radians()
            && nonneg(self.max_linear)
            && nonneg(self.max_angular)
            && pos(self.smoothing)
            && self.smoothing <= 1.0
            && self.min_score.is_finite();
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "pursuit settings out of range: {self:?}"
            )))
        }
    }
}

/// A velocity command (the two fields of `geometry_msgs/Twist` a ground robot uses).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Twist {
    /// Forward speed, m/s.
    pub linear_x: f64,
    /// Counter-clockwise turning rate, rad/s.
    pub angular_z: f64,
}

/// Where the target is, seen from the camera.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TargetGeometry {
    /// Bearing, radians, positive to the right.
    pub bearing_rad: f64,
    /// Distance, metres.
    pub distance_m: f64,
}

/// Bearing and distance of `bbox` in a `width x height` image under `cfg`'s camera and target height.
pub fn geometry(
    bbox: &BBox,
    width: usize,
    height: usize,
    cfg: &PursuitConfig,
) -> Result<TargetGeometry> {
    bbox.validate(width, height)?;
    let w = width as f64;
    let f = (w / 2.0) / (cfg.hfov_deg.to_radians() / 2.0).tan();
    let cx = bbox.x + bbox.w / 2.0;
    Ok(TargetGeometry {
        bearing_rad: ((cx - w / 2.0) / f).atan(),
        distance_m: cfg.target_height_m * f / bbox.h,
    })
}

/// Approaching or holding at the stop distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Phase {
    /// Driving toward the target.
    Approach,
    /// Within the stop distance (plus the margin): turning only.
    Hold,
}

/// One controller output.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Command {
    /// The velocity to send.
    pub twist: Twist,
    /// The target geometry it came from (`None` without a usable target).
    pub target: Option<TargetGeometry>,
    /// The phase after this update.
    pub phase: Phase,
}

/// The controller's state.
#[derive(Debug, Clone)]
pub struct Pursuit {
    cfg: PursuitConfig,
    phase: Phase,
    out: Twist,
}

impl Pursuit {
    /// A controller at rest.
    pub fn new(cfg: PursuitConfig) -> Result<Pursuit> {
        cfg.validate()?;
        Ok(Pursuit {
            cfg,
            phase: Phase::Approach,
            out: Twist::default(),
        })
    }

    /// Its settings.
    pub fn config(&self) -> &PursuitConfig {
        &self.cfg
    }

    /// The next command from the tracker's box and score (`None`: no target). Never panics; a box
    /// that is empty, outside the image or not finite counts as no target.
    pub fn update(&mut self, target: Option<(&BBox, f32)>, width: usize, height: usize) -> Command {
        let geo = target
            .filter(|(_, s)| s.is_finite() && *s >= self.cfg.min_score)
            .and_then(|(b, _)| geometry(b, width, height, &self.cfg).ok())
            .filter(|g| g.distance_m.is_finite() && g.bearing_rad.is_finite());
        let Some(g) = geo else {
            self.out = Twist::default();
            return Command {
                twist: self.out,
                target: None,
                phase: self.phase,
            };
        };
        let c = &self.cfg;
        match self.phase {
            Phase::Approach if g.distance_m <= c.stop_distance_m => self.phase = Phase::Hold,
            Phase::Hold if g.distance_m > c.stop_distance_m + c.resume_margin_m => {
                self.phase = Phase::Approach
            }
            _ => {}
        }
        let b = g.bearing_rad;
        let turn = (b.abs() - c.bearing_deadband_rad).max(0.0);
        let w_star = (-c.k_angular * b.signum() * turn).clamp(-c.max_angular, c.max_angular);
        let v_star = match self.phase {
            Phase::Approach => (c.k_linear * (g.distance_m - c.stop_distance_m) * b.cos().max(0.0))
                .clamp(0.0, c.max_linear),
            Phase::Hold => 0.0,
        };
        let a = c.smoothing;
        self.out.linear_x += a * (v_star - self.out.linear_x);
        self.out.angular_z += a * (w_star - self.out.angular_z);
        if self.phase == Phase::Hold && self.out.linear_x.abs() < 1e-3 {
            self.out.linear_x = 0.0;
        }
        if turn == 0.0 && self.out.angular_z.abs() < 1e-3 {
            self.out.angular_z = 0.0;
        }
        Command {
            twist: self.out,
            target: Some(g),
            phase: self.phase,
        }
    }

    /// Forgets the motion (the next output starts from rest).
    pub fn stop(&mut self) {
        self.out = Twist::default();
        self.phase = Phase::Approach;
    }
}

// ---------------------------------------------------------------- turn to a bearing
//
// The phase before pursuit: the robot heard a wake word from `bearing` (counter-clockwise positive,
// REP 103) and turns in place to face it, with its odometry's yaw as feedback.

/// Settings of the turn-to-bearing phase ([`Turn`]).
///
/// The command is `w = sign(e) min(w_max, k_w |e|, sqrt(2 a_brake (|e| - tol / 2)))`, at least
/// `w_min` while outside the tolerance, with `e` the yaw still to go: the square-root term is the
/// speed from which the robot can stop at `a_brake` within the remaining angle, so it decelerates in
/// time whatever the gain; the change of `w` per update is limited to `a_max dt`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TurnConfig {
    /// Done when the yaw is within this of the goal, radians (3 degrees).
    pub tolerance_rad: f64,
    /// ... and has stayed there this long, seconds (0.3: the robot has stopped).
    pub settle_s: f64,
    /// Proportional gain `k_w`, 1/s (2).
    pub k_angular: f64,
    /// Largest turning rate `w_max`, rad/s (1: the gateway's default `--max-angular`).
    pub max_angular: f64,
    /// Smallest turning rate outside the tolerance `w_min`, rad/s (0.1: below it wheels stall).
    pub min_angular: f64,
    /// Largest change of rate `a_max`, rad/s^2 (2: the gateway's default angular acceleration).
    pub max_angular_accel: f64,
    /// Deceleration planned for braking `a_brake`, rad/s^2 (1: half of `a_max`, a margin for the
    /// command and odometry delays).
    pub brake_angular_accel: f64,
    /// Give up (zero, [`TurnStatus::TimedOut`]) after this long, seconds (10).
    pub timeout_s: f64,
}

impl Default for TurnConfig {
    fn default() -> Self {
        TurnConfig {
            tolerance_rad: 3f64.to_radians(),
            settle_s: 0.3,
            k_angular: 2.0,
            max_angular: 1.0,
            min_angular: 0.1,
            max_angular_accel: 2.0,
            brake_angular_accel: 1.0,
            timeout_s: 10.0,
        }
    }
}

impl TurnConfig {
    /// Checks ranges (positive rates and times, `w_min <= w_max`, tolerance below 90 degrees).
    pub fn validate(&self) -> Result<()> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let ok = pos(self.tolerance_rad)
            && self.tolerance_rad < std::f64::consts::FRAC_PI_2
            && self.settle_s.is_finite()
            && self.settle_s >= 0.0
            && pos(self.k_angular)
            && pos(self.max_angular)
            && self.min_angular.is_finite()
            && (0.0..=self.max_angular).contains(&self.min_angular)
            && pos(self.max_angular_accel)
            && pos(self.brake_angular_accel)
            && pos(self.timeout_s);
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "turn settings out of range: {self:?}"
            )))
        }
    }
}

/// Where a turn is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TurnStatus {
    /// Turning toward the goal.
    Turning,
    /// Inside the tolerance, waiting `settle_s` to be sure it stays.
    Settling,
    /// Facing the goal (the command is zero from now on).
    Done,
    /// Out of time (the command is zero from now on).
    TimedOut,
}

/// One update of a turn.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TurnCommand {
    /// The velocity to send (linear 0).
    pub twist: Twist,
    /// Yaw still to go, radians in `[-pi, pi)` (NaN without odometry).
    pub error_rad: f64,
    /// The status after this update.
    pub status: TurnStatus,
}

/// `a` wrapped to `[-pi, pi)`.
///
/// ```
/// use spiketrack::control::wrap_angle;
/// assert!((wrap_angle(3.0 * std::f64::consts::PI / 2.0) + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
/// ```
pub fn wrap_angle(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// A turn in place to a bearing, with odometry yaw as feedback; time is passed in (seconds, any
/// origin), so it runs the same in a test, the gateway's loop and the page.
///
/// ```
/// use spiketrack::control::{Turn, TurnConfig, TurnStatus};
/// // a robot that turns exactly as commanded, 20 updates a second
/// let mut yaw = 0.0;
/// let mut turn = Turn::new(TurnConfig::default(), yaw, 1.0).unwrap();
/// let mut t = 0.0;
/// while turn.status() != TurnStatus::Done && t < 20.0 {
///     let c = turn.update(Some(yaw), t);
///     yaw += c.twist.angular_z * 0.05;
///     t += 0.05;
/// }
/// assert!((yaw - 1.0).abs() < 3f64.to_radians(), "{yaw}");
/// ```
#[derive(Debug, Clone)]
pub struct Turn {
    cfg: TurnConfig,
    goal: f64,
    started: Option<f64>,
    last_t: Option<f64>,
    inside_since: Option<f64>,
    w: f64,
    status: TurnStatus,
}

impl Turn {
    /// A turn by `bearing_rad` (counter-clockwise positive) from the current odometry yaw.
    pub fn new(cfg: TurnConfig, yaw_rad: f64, bearing_rad: f64) -> Result<Turn> {
        cfg.validate()?;
        crate::limits::check_angle_rad("turn yaw", yaw_rad)?;
        crate::limits::check_angle_rad("turn bearing", bearing_rad)?;
        Ok(Turn {
            cfg,
            goal: wrap_angle(yaw_rad + bearing_rad),
            started: None,
            last_t: None,
            inside_since: None,
            w: 0.0,
            status: TurnStatus::Turning,
        })
    }

    /// The goal yaw, radians.
    pub fn goal(&self) -> f64 {
        self.goal
    }

    /// The status after the last update.
    pub fn status(&self) -> TurnStatus {
        self.status
    }

    /// Whether the turn is over (done or timed out).
    pub fn finished(&self) -> bool {
        matches!(self.status, TurnStatus::Done | TurnStatus::TimedOut)
    }

    /// The next command from the odometry yaw (`None`: no current odometry, the robot is held still)
    /// at time `t_s`. Never panics; a non-finite yaw or time counts as no odometry.
    pub fn update(&mut self, yaw_rad: Option<f64>, t_s: f64) -> TurnCommand {
        let zero = |s: &mut Turn, e: f64| {
            s.w = 0.0;
            TurnCommand {
                twist: Twist::default(),
                error_rad: e,
                status: s.status,
            }
        };
        if self.finished() || !t_s.is_finite() {
            return zero(self, f64::NAN);
        }
        let start = *self.started.get_or_insert(t_s);
        let dt = self.last_t.map_or(0.0, |l| (t_s - l).clamp(0.0, 0.5));
        self.last_t = Some(t_s);
        if t_s - start > self.cfg.timeout_s {
            self.status = TurnStatus::TimedOut;
            return zero(self, f64::NAN);
        }
        let Some(yaw) = yaw_rad.filter(|y| y.is_finite()) else {
            return zero(self, f64::NAN);
        };
        let c = &self.cfg;
        let e = wrap_angle(self.goal - yaw);
        if e.abs() <= c.tolerance_rad {
            let since = *self.inside_since.get_or_insert(t_s);
            self.status = if t_s - since >= c.settle_s {
                TurnStatus::Done
            } else {
                TurnStatus::Settling
            };
            return zero(self, e);
        }
        self.inside_since = None;
        self.status = TurnStatus::Turning;
        let brake = (2.0 * c.brake_angular_accel * (e.abs() - c.tolerance_rad / 2.0)).sqrt();
        let speed = c
            .max_angular
            .min(c.k_angular * e.abs())
            .min(brake)
            .max(c.min_angular);
        let target = e.signum() * speed;
        let step = c.max_angular_accel * dt;
        // speeding up is rate-limited; braking to the profile is immediate, as the gateway's stops
        let limited = if target.abs() < self.w.abs() && target * self.w >= 0.0 {
            target
        } else {
            self.w + (target - self.w).clamp(-step, step)
        };
        self.w = limited;
        TurnCommand {
            twist: Twist {
                linear_x: 0.0,
                angular_z: limited,
            },
            error_rad: e,
            status: self.status,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 640;
    const H: usize = 480;

    /// The box a pinhole camera at the origin facing `heading` sees of a target of height `ht` at
    /// `(x, y)` (world, metres, y to the left), standing on the floor with the camera at half its height.
    fn project(robot: (f64, f64, f64), target: (f64, f64), cfg: &PursuitConfig) -> Option<BBox> {
        let (rx, ry, th) = robot;
        let (dx, dy) = (target.0 - rx, target.1 - ry);
        let fwd = dx * th.cos() + dy * th.sin();
        let left = -dx * th.sin() + dy * th.cos();
        if fwd <= 0.1 {
            return None;
        }
        let f = (W as f64 / 2.0) / (cfg.hfov_deg.to_radians() / 2.0).tan();
        let u = W as f64 / 2.0 - f * left / fwd;
        let h = cfg.target_height_m * f / fwd;
        let w = 0.5 * f / fwd;
        let b = BBox::new(u - w / 2.0, H as f64 / 2.0 - h / 2.0, w, h);
        b.validate(W, H).ok().map(|_| b)
    }

    #[test]
    fn geometry_of_a_pinhole_camera() {
        let cfg = PursuitConfig::default();
        let f = 320.0 / 30f64.to_radians().tan();
        // centred box of height 200 px: bearing 0, distance 1.7 f / 200
        let g = geometry(&BBox::new(300.0, 100.0, 40.0, 200.0), W, H, &cfg).unwrap();
        assert!(g.bearing_rad.abs() < 1e-12);
        assert!((g.distance_m - 1.7 * f / 200.0).abs() < 1e-9);
        // a box centred at the right edge of the image is half the field of view to the right
        let g = geometry(&BBox::new(620.0, 100.0, 40.0, 100.0), W, H, &cfg).unwrap();
        assert!((g.bearing_rad - 30f64.to_radians()).abs() < 1e-9);
        // halving the box height doubles the distance
        let a = geometry(&BBox::new(0.0, 0.0, 10.0, 80.0), W, H, &cfg).unwrap();
        let b = geometry(&BBox::new(0.0, 0.0, 10.0, 40.0), W, H, &cfg).unwrap();
        assert!((b.distance_m / a.distance_m - 2.0).abs() < 1e-12);
        assert!(geometry(&BBox::new(0.0, 0.0, 0.0, 40.0), W, H, &cfg).is_err());
        assert!(geometry(&BBox::new(900.0, 0.0, 10.0, 40.0), W, H, &cfg).is_err());
    }

    #[test]
    fn signs_limits_and_low_scores() {
        let cfg = PursuitConfig {
            smoothing: 1.0,
            ..PursuitConfig::default()
        };
        let mut p = Pursuit::new(cfg.clone()).unwrap();
        // target to the right and far: turn clockwise (negative), drive forward at most max_linear
        let c = p.update(Some((&BBox::new(500.0, 200.0, 20.0, 40.0), 0.9)), W, H);
        assert!(c.twist.angular_z < 0.0 && c.twist.angular_z >= -cfg.max_angular);
        assert!(c.twist.linear_x > 0.0 && c.twist.linear_x <= cfg.max_linear);
        // to the left: counter-clockwise
        let c = p.update(Some((&BBox::new(100.0, 200.0, 20.0, 40.0), 0.9)), W, H);
        assert!(c.twist.angular_z > 0.0);
        // low score, no target, garbage box: zero at once
        for t in [
            Some((BBox::new(100.0, 200.0, 20.0, 40.0), 0.1)),
            None,
            Some((BBox::new(f64::NAN, 0.0, 1.0, 1.0), 0.9)),
            Some((BBox::new(100.0, 200.0, 20.0, 40.0), f32::NAN)),
        ] {
            p.update(Some((&BBox::new(500.0, 200.0, 20.0, 40.0), 0.9)), W, H);
            let c = p.update(t.as_ref().map(|(b, s)| (b, *s)), W, H);
            assert_eq!(c.twist, Twist::default(), "{t:?}");
            assert!(c.target.is_none());
        }
        assert!(Pursuit::new(PursuitConfig {
            smoothing: 0.0,
            ..cfg.clone()
        })
        .is_err());
        assert!(Pursuit::new(PursuitConfig {
            hfov_deg: 180.0,
            ..cfg
        })
        .is_err());
    }

    #[test]
    fn hysteresis_at_the_stop_distance_and_dead_band() {
        let cfg = PursuitConfig::default();
        let f = 320.0 / 30f64.to_radians().tan();
        let at = |d: f64| {
            let h = cfg.target_height_m * f / d;
            BBox::new(320.0 - 10.0, 240.0 - h / 2.0, 20.0, h)
        };
        let mut p = Pursuit::new(cfg.clone()).unwrap();
        assert_eq!(p.update(Some((&at(3.0), 0.9)), W, H).phase, Phase::Approach);
        assert_eq!(p.update(Some((&at(1.45), 0.9)), W, H).phase, Phase::Hold);
        // between the stop distance and the margin: still holding, the speed decays to exactly 0
        let mut last = Twist::default();
        for _ in 0..30 {
            last = p.update(Some((&at(1.7), 0.9)), W, H).twist;
        }
        assert_eq!(last, Twist::default());
        // beyond the margin: approach again
        let c = p.update(Some((&at(1.85), 0.9)), W, H);
        assert_eq!(c.phase, Phase::Approach);
        assert!(c.twist.linear_x > 0.0);
        // a still target slightly off-axis, inside the dead band: no turning at all
        let mut p = Pursuit::new(cfg.clone()).unwrap();
        let mut b = at(1.6);
        b.x += 5.0; // about 0.013 rad
        for _ in 0..20 {
            assert_eq!(p.update(Some((&b, 0.9)), W, H).twist.angular_z, 0.0);
        }
    }

    #[test]
    fn closed_loop_ends_at_the_stop_distance_facing_the_target() {
        // A unicycle robot at 10 Hz chasing a target that then moves away (staying in view); the box
        // comes from the pinhole projection. The robot must end 1.5 m (+- 0.1) from the target, facing it, without
        // the speed changing sign (no oscillation).
        let cfg = PursuitConfig::default();
        let mut p = Pursuit::new(cfg.clone()).unwrap();
        let mut robot = (0.0f64, 0.0f64, 0.0f64);
        let dt = 0.1;
        let mut sign_changes = 0;
        let mut last_w = 0.0f64;
        for (target, steps) in [((5.0, 1.5), 300), ((6.0, 1.2), 300)] {
            for _ in 0..steps {
                let b = project(robot, target, &cfg);
                let c = p.update(b.as_ref().map(|b| (b, 0.9)), W, H);
                assert!(c.twist.linear_x >= 0.0);
                if c.twist.angular_z * last_w < 0.0 {
                    sign_changes += 1;
                }
                if c.twist.angular_z != 0.0 {
                    last_w = c.twist.angular_z;
                }
                robot.2 += c.twist.angular_z * dt;
                robot.0 += c.twist.linear_x * robot.2.cos() * dt;
                robot.1 += c.twist.linear_x * robot.2.sin() * dt;
            }
            let d = ((target.0 - robot.0).powi(2) + (target.1 - robot.1).powi(2)).sqrt();
            let bearing = (target.1 - robot.1).atan2(target.0 - robot.0) - robot.2;
            assert!((d - 1.5).abs() <= 0.1, "distance {d}");
            assert!(bearing.abs() < 0.05, "bearing {bearing}");
        }
        assert!(
            sign_changes <= 2,
            "turning flipped sign {sign_changes} times"
        );
    }

    /// A robot whose turning rate follows the command within `accel` after `delay` updates, 50 Hz.
    fn turn_robot(
        bearing: f64,
        accel: f64,
        delay: usize,
        odom: bool,
    ) -> (f64, f64, TurnStatus, f64) {
        let mut yaw = 0.3f64;
        let mut w = 0.0f64;
        let mut turn = Turn::new(TurnConfig::default(), yaw, bearing).unwrap();
        let goal = wrap_angle(0.3 + bearing);
        let mut queue = std::collections::VecDeque::from(vec![0.0; delay]);
        let (dt, mut t, mut max_w) = (0.02, 0.0, 0.0f64);
        while !turn.finished() && t < 30.0 {
            let c = turn.update(odom.then_some(yaw), t);
            assert_eq!(c.twist.linear_x, 0.0);
            max_w = max_w.max(c.twist.angular_z.abs());
            queue.push_back(c.twist.angular_z);
            let cmd = queue.pop_front().unwrap();
            w += (cmd - w).clamp(-accel * dt, accel * dt);
            yaw = wrap_angle(yaw + w * dt);
            t += dt;
        }
        (wrap_angle(yaw - goal), t, turn.status(), max_w)
    }

    #[test]
    fn turns_to_the_bearing_within_tolerance() {
        for b in [-179.0f64, -120.0, -45.0, -5.0, 4.0, 30.0, 90.0, 180.0] {
            let (err, t, status, max_w) = turn_robot(b.to_radians(), 4.0, 3, true);
            assert_eq!(status, TurnStatus::Done, "{b}");
            assert!(err.abs() <= 3f64.to_radians(), "{b}: error {err}");
            assert!(max_w <= 1.0 + 1e-12);
            // at most about |b| / w_max plus the ramps and the settling time
            assert!(t < b.abs().to_radians() / 1.0 + 2.5, "{b}: {t} s");
        }
        // inside the tolerance already: done after settling, without moving
        let mut turn = Turn::new(TurnConfig::default(), 1.0, 0.01).unwrap();
        assert_eq!(turn.update(Some(1.0), 0.0).status, TurnStatus::Settling);
        assert_eq!(turn.update(Some(1.0), 0.31).status, TurnStatus::Done);
        assert_eq!(turn.update(Some(1.0), 0.4).twist, Twist::default());
    }

    #[test]
    fn turns_time_out_safely_without_odometry() {
        let (_, t, status, max_w) = turn_robot(2.0, 4.0, 0, false);
        assert_eq!(status, TurnStatus::TimedOut);
        assert!((10.0..10.1).contains(&t));
        assert_eq!(max_w, 0.0);
        // a robot that cannot turn (stalled): zero after the timeout, and from then on
        let mut turn = Turn::new(TurnConfig::default(), 0.0, 1.0).unwrap();
        for i in 0..600 {
            turn.update(Some(0.0), i as f64 * 0.02);
        }
        assert_eq!(turn.status(), TurnStatus::TimedOut);
        assert_eq!(turn.update(Some(0.0), 12.5).twist, Twist::default());
        assert_eq!(turn.update(Some(f64::NAN), 12.6).twist, Twist::default());
        assert!(Turn::new(TurnConfig::default(), f64::NAN, 1.0).is_err());
        assert!(Turn::new(
            TurnConfig {
                min_angular: 2.0,
                ..TurnConfig::default()
            },
            0.0,
            1.0
        )
        .is_err());
    }

    proptest::proptest! {
        /// Any bearing, robots with slower motors and longer command delays than the gateway's
        /// simulated one: the turn ends inside the tolerance.
        #[test]
        fn any_turn_ends_inside_the_tolerance(b in -std::f64::consts::PI..std::f64::consts::PI, accel in 2.0f64..8.0, delay in 0usize..6) {
            let (err, _, status, _) = turn_robot(b, accel, delay, true);
            proptest::prop_assert_eq!(status, TurnStatus::Done);
            proptest::prop_assert!(err.abs() <= 3f64.to_radians(), "error {}", err);
        }
    }
}
