//! The closed-loop tests' world: a room (checkered floor, striped walls of four hues) with a banded
//! cylindrical target ([`Scene::render`]) or a photograph of a person on a vertical billboard
//! ([`Scene::render_billboard`]), seen through a pinhole camera on the robot; [`voice`] is what the
//! robot's microphone array hears of a talker in it.
//!
//! Camera: at height `cam_h`, looking along the robot's heading, focal length
//! `f = (w / 2) / tan(hfov / 2)` pixels; pixel `(u, v)` sees the ray
//! `(cos th - l sin th, sin th + l cos th, up)` with `l = -(u + 0.5 - w/2) / f`,
//! `up = -(v + 0.5 - h/2) / f`. The target's box is its projection: centre
//! `u = w/2 - f left / fwd`, half width `f r / fwd`, top `h/2 - f (H - cam_h) / fwd`,
//! bottom `h/2 + f cam_h / fwd`.
#![allow(dead_code)]
pub mod voice;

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
    /// The cylinder's radius, metres (unused with a billboard).
    pub target_r: f64,
    /// The cylinder's height, metres (unused with a billboard).
    pub target_h: f64,
}

impl Scene {
    /// Focal length in pixels.
    pub fn focal(&self) -> f64 {
        (self.w as f64 / 2.0) / (self.hfov_deg.to_radians() / 2.0).tan()
    }

    /// Renders the camera view (RGB, row-major) from robot pose `(x, y, theta)` with the cylinder at
    /// `t`.
    pub fn render(&self, pose: (f64, f64, f64), t: (f64, f64)) -> Vec<u8> {
        self.render_with(pose, |o, d| self.cylinder_hit(o, d, t))
    }

    /// Renders the camera view from `pose` with `b` in the room (no cylinder).
    pub fn render_billboard(&self, pose: (f64, f64, f64), b: &Billboard) -> Vec<u8> {
        self.render_with(pose, |o, d| b.hit(o, d))
    }

    /// The room from `pose`, with `target(origin, ray)` giving the nearest hit of what stands in it
    /// (ray length, colour), if any.
    fn render_with(
        &self,
        pose: (f64, f64, f64),
        target: impl Fn((f64, f64, f64), (f64, f64, f64)) -> Option<(f64, [u8; 3])>,
    ) -> Vec<u8> {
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
                if let Some(hit) = target((ox, oy, self.cam_h), (dx, dy, dz)) {
                    if hit.0 < best.0 {
                        best = hit;
                    }
                }
                px.extend_from_slice(&best.1);
            }
        }
        px
    }

    /// The cylinder at `t` (coloured bands, a vertical stripe pattern) on the ray `o + s d`.
    fn cylinder_hit(
        &self,
        o: (f64, f64, f64),
        d: (f64, f64, f64),
        t: (f64, f64),
    ) -> Option<(f64, [u8; 3])> {
        let (ex, ey) = (o.0 - t.0, o.1 - t.1);
        let a = d.0 * d.0 + d.1 * d.1;
        let b = 2.0 * (ex * d.0 + ey * d.1);
        let cc = ex * ex + ey * ey - self.target_r * self.target_r;
        let disc = b * b - 4.0 * a * cc;
        if disc < 0.0 {
            return None;
        }
        let tt = (-b - disc.sqrt()) / (2.0 * a);
        let z = o.2 + tt * d.2;
        if !(tt > 0.0 && (0.0..self.target_h).contains(&z)) {
            return None;
        }
        let ang = (o.1 + tt * d.1 - t.1).atan2(o.0 + tt * d.0 - t.0);
        let band = (z / self.target_h * 4.0) as usize;
        let col = BANDS[band.min(3)];
        let dark = if (ang * 4.0).sin() > 0.0 { 1.0 } else { 0.55 };
        Some((tt, col.map(|v| (v as f64 * dark) as u8)))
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

/// A photograph standing upright on the floor: a flat rectangle `width x height` metres whose face
/// looks toward world yaw `facing`, centred on `at`; the texture's left edge is on the left of a
/// viewer in front of it (its back shows the picture mirrored).
///
/// Its plane is `(p - at) . n = 0` with `n = (cos facing, sin facing)`; a point `p` at height `z`
/// on it shows texel `((1/2 - s / width) tex_w, (1 - z / height) tex_h)`, `s = (p - at) . l`,
/// `l = (n_y, -n_x)` (a front viewer's left), bilinearly interpolated.
#[derive(Debug, Clone)]
pub struct Billboard {
    /// The centre of its bottom edge, world metres.
    pub at: (f64, f64),
    /// The world yaw its face looks toward, radians.
    pub facing: f64,
    /// Width, metres.
    pub width: f64,
    /// Height, metres.
    pub height: f64,
    /// RGB texels, row-major, top row first.
    pub tex: Vec<u8>,
    /// Texture width, texels.
    pub tex_w: usize,
    /// Texture height, texels.
    pub tex_h: usize,
}

impl Billboard {
    /// The picture in `png` standing `height` metres tall (width by its aspect) at `at`, facing the
    /// point `toward`.
    pub fn from_png(png: &[u8], at: (f64, f64), toward: (f64, f64), height: f64) -> Billboard {
        let img = image::load_from_memory_with_format(png, image::ImageFormat::Png)
            .expect("billboard PNG")
            .to_rgb8();
        let (tex_w, tex_h) = (img.width() as usize, img.height() as usize);
        Billboard {
            at,
            facing: (toward.1 - at.1).atan2(toward.0 - at.0),
            width: height * tex_w as f64 / tex_h as f64,
            height,
            tex: img.into_raw(),
            tex_w,
            tex_h,
        }
    }

    fn normal(&self) -> (f64, f64) {
        (self.facing.cos(), self.facing.sin())
    }

    /// Its four corners (bottom left, bottom right, top right, top left as a front viewer sees them).
    pub fn corners(&self) -> [(f64, f64, f64); 4] {
        let (nx, ny) = self.normal();
        let (lx, ly) = (ny * self.width / 2.0, -nx * self.width / 2.0);
        let (x, y) = self.at;
        [
            (x + lx, y + ly, 0.0),
            (x - lx, y - ly, 0.0),
            (x - lx, y - ly, self.height),
            (x + lx, y + ly, self.height),
        ]
    }

    fn texel(&self, c: usize, r: usize) -> [f64; 3] {
        let i = (r.min(self.tex_h - 1) * self.tex_w + c.min(self.tex_w - 1)) * 3;
        [
            self.tex[i] as f64,
            self.tex[i + 1] as f64,
            self.tex[i + 2] as f64,
        ]
    }

    /// The nearest hit of the ray `o + s d` (length `s`, colour).
    fn hit(&self, o: (f64, f64, f64), d: (f64, f64, f64)) -> Option<(f64, [u8; 3])> {
        let (nx, ny) = self.normal();
        let den = d.0 * nx + d.1 * ny;
        if den.abs() < 1e-12 {
            return None;
        }
        let tt = ((self.at.0 - o.0) * nx + (self.at.1 - o.1) * ny) / den;
        if tt <= 0.0 {
            return None;
        }
        let (px, py, z) = (o.0 + tt * d.0, o.1 + tt * d.1, o.2 + tt * d.2);
        let s = (px - self.at.0) * ny - (py - self.at.1) * nx;
        let (u, v) = (0.5 - s / self.width, 1.0 - z / self.height);
        if !((0.0..1.0).contains(&u) && (0.0..1.0).contains(&v)) {
            return None;
        }
        // texel centres at integer + 1/2
        let (fc, fr) = (
            (u * self.tex_w as f64 - 0.5).max(0.0),
            (v * self.tex_h as f64 - 0.5).max(0.0),
        );
        let (c0, r0) = (fc as usize, fr as usize);
        let (ac, ar) = (fc - c0 as f64, fr - r0 as f64);
        let (p00, p01) = (self.texel(c0, r0), self.texel(c0 + 1, r0));
        let (p10, p11) = (self.texel(c0, r0 + 1), self.texel(c0 + 1, r0 + 1));
        let mut rgb = [0u8; 3];
        for k in 0..3 {
            let top = p00[k] + ac * (p01[k] - p00[k]);
            let bottom = p10[k] + ac * (p11[k] - p10[k]);
            rgb[k] = (top + ar * (bottom - top)).round().clamp(0.0, 255.0) as u8;
        }
        Some((tt, rgb))
    }
}

impl Scene {
    /// Camera coordinates `(forward, left, up)` of world point `p` from `pose`.
    fn camera_coords(&self, pose: (f64, f64, f64), p: (f64, f64, f64)) -> (f64, f64, f64) {
        let (dx, dy) = (p.0 - pose.0, p.1 - pose.1);
        let (c, s) = (pose.2.cos(), pose.2.sin());
        (dx * c + dy * s, -dx * s + dy * c, p.2 - self.cam_h)
    }

    /// The billboard's box as the camera sees it (clipped to the image), or `None` unless all of
    /// it is in front of the camera and some of it in view: a plane rectangle projects to a
    /// quadrilateral, so the tight box is the box of its projected corners
    /// (`u = w/2 - f left / fwd`, `v = h/2 - f up / fwd`).
    pub fn billboard_box(&self, pose: (f64, f64, f64), b: &Billboard) -> Option<BBox> {
        let f = self.focal();
        let (w, h) = (self.w as f64, self.h as f64);
        let (mut x0, mut y0, mut x1, mut y1) =
            (f64::INFINITY, f64::INFINITY, -f64::INFINITY, -f64::INFINITY);
        for p in b.corners() {
            let (fwd, left, up) = self.camera_coords(pose, p);
            if fwd < 0.1 {
                return None;
            }
            let (u, v) = (w / 2.0 - f * left / fwd, h / 2.0 - f * up / fwd);
            (x0, y0, x1, y1) = (x0.min(u), y0.min(v), x1.max(u), y1.max(v));
        }
        let (x0, y0, x1, y1) = (x0.max(0.0), y0.max(0.0), x1.min(w), y1.min(h));
        (x1 - x0 > 1.0 && y1 - y0 > 1.0).then(|| BBox::new(x0, y0, x1 - x0, y1 - y0))
    }

    /// Distance from the robot to the billboard's centre line and the bearing to it (radians,
    /// counter-clockwise from the heading).
    pub fn billboard_range(&self, pose: (f64, f64, f64), b: &Billboard) -> (f64, f64) {
        let (dx, dy) = (b.at.0 - pose.0, b.at.1 - pose.1);
        let bearing = dy.atan2(dx) - pose.2;
        let bearing = (bearing + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
            - std::f64::consts::PI;
        (dx.hypot(dy), bearing)
    }
}
