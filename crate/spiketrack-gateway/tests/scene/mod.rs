//! The closed-loop test's world: a room (checkered floor, striped walls of four hues) with a
//! banded cylindrical target, seen through a pinhole camera on the robot.
//!
//! Camera: at height `cam_h`, looking along the robot's heading, focal length
//! `f = (w / 2) / tan(hfov / 2)` pixels; pixel `(u, v)` sees the ray
//! `(cos th - l sin th, sin th + l cos th, up)` with `l = -(u + 0.5 - w/2) / f`,
//! `up = -(v + 0.5 - h/2) / f`. The target's box is its projection: centre
//! `u = w/2 - f left / fwd`, half width `f r / fwd`, top `h/2 - f (H - cam_h) / fwd`,
//! bottom `h/2 + f cam_h / fwd`.
#![allow(dead_code)]
use spiketrack::BBox;

/// The target's colour bands, bottom to top.
const BANDS: [[u8; 3]; 4] = [
    [220, 40, 40],
    [250, 210, 30],
    [30, 80, 220],
    [240, 240, 240],
];

/// Camera and target geometry.
#[derive(Debug, Clone, Copy)]
pub struct Scene {
    /// Image width, pixels.
    pub w: usize,
    /// Image height, pixels.
    pub h: usize,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Camera height above the floor, metres.
    pub cam_h: f64,
    /// Target radius, metres.
    pub target_r: f64,
    /// Target height, metres.
    pub target_h: f64,
}

impl Scene {
    /// Focal length in pixels.
    pub fn focal(&self) -> f64 {
        (self.w as f64 / 2.0) / (self.hfov_deg.to_radians() / 2.0).tan()
    }

    /// Renders the camera view (RGB, row-major) from robot pose `(x, y, theta)` with the target at `t`.
    pub fn render(&self, pose: (f64, f64, f64), t: (f64, f64)) -> Vec<u8> {
        let (w, h) = (self.w, self.h);
        let f = self.focal();
        let (ox, oy, th) = pose;
        let (c, s) = (th.cos(), th.sin());
        let mut px = Vec::with_capacity(w * h * 3);
        for v in 0..h {
            for u in 0..w {
                let left = -(u as f64 + 0.5 - w as f64 / 2.0) / f;
                let up = -(v as f64 + 0.5 - h as f64 / 2.0) / f;
                let (dx, dy, dz) = (c - left * s, s + left * c, up);
                let mut best = (f64::INFINITY, [40u8, 40, 60]);
                // floor: 0.5 m checker with a fine grain
                if dz < 0.0 {
                    let tt = -self.cam_h / dz;
                    let (x, y) = (ox + tt * dx, oy + tt * dy);
                    let k = ((x * 2.0).floor() + (y * 2.0).floor()) as i64 & 1;
                    let g = 90 + 70 * k as u8 + ((x * 37.0).sin() * 10.0) as u8;
                    best = (tt, [g, g, (g as f64 * 0.9) as u8]);
                }
                // walls of the room x in [-4, 10], y in [-6, 6]: vertical stripes, per-wall hue
                for (nx, ny, d, hue) in [
                    (1.0, 0.0, 10.0, [160u8, 120, 90]),
                    (-1.0, 0.0, 4.0, [90, 120, 160]),
                    (0.0, 1.0, 6.0, [120, 160, 100]),
                    (0.0, -1.0, 6.0, [160, 150, 110]),
                ] {
                    let den = nx * dx + ny * dy;
                    if den > 1e-9 {
                        let tt = (d - (nx * ox + ny * oy)) / den;
                        let (x, y, z) = (ox + tt * dx, oy + tt * dy, self.cam_h + tt * dz);
                        if tt > 0.0 && tt < best.0 && (0.0..3.0).contains(&z) {
                            let along = if nx != 0.0 { y } else { x };
                            let stripe = ((along * 3.0).floor() as i64 & 1) as f64;
                            let shade = 0.7 + 0.3 * stripe
                                - if (z * 4.0).fract() < 0.08 { 0.3 } else { 0.0 };
                            best = (tt, hue.map(|h| (h as f64 * shade) as u8));
                        }
                    }
                }
                // the target: a cylinder with coloured bands and a vertical stripe pattern
                let (ex, ey) = (ox - t.0, oy - t.1);
                let a = dx * dx + dy * dy;
                let b = 2.0 * (ex * dx + ey * dy);
                let cc = ex * ex + ey * ey - self.target_r * self.target_r;
                let disc = b * b - 4.0 * a * cc;
                if disc >= 0.0 {
                    let tt = (-b - disc.sqrt()) / (2.0 * a);
                    let z = self.cam_h + tt * dz;
                    if tt > 0.0 && tt < best.0 && (0.0..self.target_h).contains(&z) {
                        let ang = (oy + tt * dy - t.1).atan2(ox + tt * dx - t.0);
                        let band = (z / self.target_h * 4.0) as usize;
                        let col = BANDS[band.min(3)];
                        let dark = if (ang * 4.0).sin() > 0.0 { 1.0 } else { 0.55 };
                        best = (tt, col.map(|v| (v as f64 * dark) as u8));
                    }
                }
                px.extend_from_slice(&best.1);
            }
        }
        px
    }

    /// The target's box as the camera sees it (clipped to the image), or `None` when out of view:
    /// the tight box of its silhouette. Sides: the tangent rays at `phi +- asin(r / d)` around the
    /// centre's bearing `phi`, `u = w/2 - f tan(.)`; top and bottom: the rims' nearest points, at
    /// forward depth `fwd - r`.
    pub fn oracle(&self, pose: (f64, f64, f64), t: (f64, f64)) -> Option<BBox> {
        let f = self.focal();
        let (w, h) = (self.w as f64, self.h as f64);
        let (dx, dy) = (t.0 - pose.0, t.1 - pose.1);
        let fwd = dx * pose.2.cos() + dy * pose.2.sin();
        let left = -dx * pose.2.sin() + dy * pose.2.cos();
        let d = fwd.hypot(left);
        if fwd - self.target_r < 0.3 || d <= self.target_r {
            return None;
        }
        let (phi, alpha) = (left.atan2(fwd), (self.target_r / d).asin());
        if (phi.abs() + alpha) >= std::f64::consts::FRAC_PI_2 {
            return None;
        }
        let (u0, u1) = (
            w / 2.0 - f * (phi + alpha).tan(),
            w / 2.0 - f * (phi - alpha).tan(),
        );
        let near = fwd - self.target_r;
        let top = h / 2.0 - f * (self.target_h - self.cam_h) / near;
        let bottom = h / 2.0 + f * self.cam_h / near;
        let (x0, x1) = (u0.max(0.0), u1.min(w));
        let (y0, y1) = (top.max(0.0), bottom.min(h));
        (x1 - x0 > 1.0 && y1 - y0 > 1.0).then(|| BBox::new(x0, y0, x1 - x0, y1 - y0))
    }

    /// Distance from the robot to the target's surface (what the robot is to keep at 1.5 m).
    pub fn surface_distance(&self, pose: (f64, f64, f64), t: (f64, f64)) -> f64 {
        (t.0 - pose.0).hypot(t.1 - pose.1) - self.target_r
    }

    /// Whether a pixel has one of the target's colours (its four bands, lit or shaded).
    pub fn is_target_colour(px: [u8; 3]) -> bool {
        BANDS
            .iter()
            .any(|c| px == *c || px == c.map(|v| (v as f64 * 0.55) as u8))
    }
}
