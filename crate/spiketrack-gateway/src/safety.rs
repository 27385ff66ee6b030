//! Velocity safety and admission rules: limits, glob allow-lists, the per-connection rate limit.
use crate::msgs::Twist;

/// Velocity and acceleration limits the gateway enforces on every command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// |linear.x| at most, m/s.
    pub max_linear: f64,
    /// |angular.z| at most, rad/s.
    pub max_angular: f64,
    /// Change of linear.x at most, m/s^2 (speeding up or slowing down on command; stops bypass it).
    pub max_linear_accel: f64,
    /// Change of angular.z at most, rad/s^2.
    pub max_angular_accel: f64,
}

impl Default for Limits {
    /// Conservative defaults for a person-following robot indoors.
    fn default() -> Self {
        Limits {
            max_linear: 0.5,
            max_angular: 1.0,
            max_linear_accel: 1.0,
            max_angular_accel: 2.0,
        }
    }
}

/// Applies [`Limits`] over time: the output follows the request, clamped and rate-limited. A stop
/// (watchdog, e-stop, disconnect) is applied at once: zero is always reachable in one step.
#[derive(Debug, Clone, Default)]
pub struct Limiter {
    limits: Limits,
    out: Twist,
}

fn step_towards(cur: f64, want: f64, max_step: f64) -> f64 {
    cur + (want - cur).clamp(-max_step, max_step)
}

impl Limiter {
    /// A limiter at rest.
    pub fn new(limits: Limits) -> Self {
        Limiter {
            limits,
            out: Twist::default(),
        }
    }

    /// The next output toward `want` after `dt` seconds (a differential drive: `linear.y` is 0).
    pub fn step(&mut self, want: Twist, dt: f64) -> Twist {
        let l = &self.limits;
        let v = want.linear_x.clamp(-l.max_linear, l.max_linear);
        let w = want.angular_z.clamp(-l.max_angular, l.max_angular);
        self.out = Twist {
            linear_x: step_towards(self.out.linear_x, v, l.max_linear_accel * dt),
            linear_y: 0.0,
            angular_z: step_towards(self.out.angular_z, w, l.max_angular_accel * dt),
        };
        self.out
    }

    /// Zero at once.
    pub fn stop(&mut self) -> Twist {
        self.out = Twist::default();
        self.out
    }
}

/// Shell-style glob: `*` any run (also across `/`), `?` one character, everything else literal.
pub fn glob_match(pattern: &str, s: &str) -> bool {
    let (p, t): (Vec<char>, Vec<char>) = (pattern.chars().collect(), s.chars().collect());
    let (mut pi, mut ti, mut star, mut mark) = (0, 0, None, 0);
    while ti < t.len() {
        if pi < p.len() && (p[pi] == '?' || p[pi] == t[ti]) {
            pi += 1;
            ti += 1;
        } else if pi < p.len() && p[pi] == '*' {
            star = Some(pi);
            mark = ti;
            pi += 1;
        } else if let Some(sp) = star {
            pi = sp + 1;
            mark += 1;
            ti = mark;
        } else {
            return false;
        }
    }
    while pi < p.len() && p[pi] == '*' {
        pi += 1;
    }
    pi == p.len()
}

/// Whether any of `globs` matches `s`.
pub fn allowed(globs: &[String], s: &str) -> bool {
    globs.iter().any(|g| glob_match(g, s))
}

/// A token bucket: `rate` messages per second, bursts up to `burst`.
#[derive(Debug, Clone)]
pub struct RateLimit {
    rate: f64,
    burst: f64,
    tokens: f64,
    last: f64,
}

impl RateLimit {
    /// A full bucket at time `now` (seconds).
    pub fn new(rate: f64, burst: f64, now: f64) -> Self {
        RateLimit {
            rate,
            burst,
            tokens: burst,
            last: now,
        }
    }

    /// Whether one more message at `now` is admitted.
    pub fn admit(&mut self, now: f64) -> bool {
        self.tokens = (self.tokens + (now - self.last).max(0.0) * self.rate).min(self.burst);
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limiter_clamps_ramps_and_stops_at_once() {
        let mut l = Limiter::new(Limits::default());
        let want = Twist {
            linear_x: 3.0,
            linear_y: 1.0,
            angular_z: -9.0,
        };
        let o = l.step(want, 0.1);
        assert!(
            (o.linear_x - 0.1).abs() < 1e-12
                && (o.angular_z + 0.2).abs() < 1e-12
                && o.linear_y == 0.0
        );
        for _ in 0..20 {
            l.step(want, 0.1);
        }
        let o = l.step(want, 0.1);
        assert_eq!((o.linear_x, o.angular_z), (0.5, -1.0));
        assert_eq!(l.stop(), Twist::default());
    }

    #[test]
    fn globs() {
        assert!(glob_match("/gateway/*", "/gateway/status"));
        assert!(glob_match("*", "/anything/at/all"));
        assert!(glob_match("/cmd_vel", "/cmd_vel"));
        assert!(!glob_match("/cmd_vel", "/cmd_vel2"));
        assert!(glob_match("http://localhost:*", "http://localhost:8080"));
        assert!(glob_match("/od?m", "/odom"));
        assert!(!glob_match("/gateway/*", "/odom"));
        assert!(!allowed(&[], "/odom"));
    }

    #[test]
    fn rate_limit_admits_the_rate_and_the_burst() {
        let mut r = RateLimit::new(100.0, 10.0, 0.0);
        let burst = (0..50).filter(|_| r.admit(0.0)).count();
        assert_eq!(burst, 10);
        // one second at 1000 msgs/s: about 100 admitted
        let n = (0..1000).filter(|i| r.admit(*i as f64 / 1000.0)).count();
        assert!((95..=106).contains(&n), "{n}");
    }
}
