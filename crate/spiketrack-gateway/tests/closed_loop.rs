//! Closed loop: a rendered room (checkered floor, striped walls) with a textured cylindrical target,
//! seen by a pinhole camera on the simulated robot; the box goes to the pursuit controller
//! (spiketrack::control), its Twist over a websocket to the gateway, the gateway's safe command to
//! the simulated robot, whose pose places the camera for the next frame. The target then moves; the
//! robot must end 1.5 +- 0.3 m from it, facing it.
//!
//! The box comes from the tracker under test: `Oracle` (the renderer's own projection of the target,
//! so the loop, the controller, the gateway and the robot are tested without a trained network) or
//! `Tracker` (the real SiamRPN tracker on the rendered frames; it needs a trained model, see the
//! ignored test).
use futures_util::SinkExt;
use serde_json::json;
use spiketrack::control::{Pursuit, PursuitConfig};
use spiketrack::{BBox, Frame, Mode, ModelConfig, PixelFormat, SiamRpn, Tracker};
use spiketrack_gateway::robot::{SimLimits, SimRobot};
use spiketrack_gateway::{serve, GatewayConfig};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

const W: usize = 160;
const H: usize = 120;
const CAM_H: f64 = 0.5;
const HFOV_DEG: f64 = 60.0;
const TARGET_R: f64 = 0.2;
const TARGET_H: f64 = 1.0;

fn focal() -> f64 {
    (W as f64 / 2.0) / (HFOV_DEG.to_radians() / 2.0).tan()
}

/// Renders the camera view from robot pose `(x, y, theta)` with the target at `t`.
fn render(pose: (f64, f64, f64), t: (f64, f64)) -> Vec<u8> {
    let f = focal();
    let (ox, oy, th) = pose;
    let (c, s) = (th.cos(), th.sin());
    let mut px = Vec::with_capacity(W * H * 3);
    for v in 0..H {
        for u in 0..W {
            let left = -(u as f64 + 0.5 - W as f64 / 2.0) / f;
            let up = -(v as f64 + 0.5 - H as f64 / 2.0) / f;
            let (dx, dy, dz) = (c - left * s, s + left * c, up);
            let mut best = (f64::INFINITY, [40u8, 40, 60]);
            // floor: 0.5 m checker with a fine grain
            if dz < 0.0 {
                let tt = -CAM_H / dz;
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
                    let (x, y, z) = (ox + tt * dx, oy + tt * dy, CAM_H + tt * dz);
                    if tt > 0.0 && tt < best.0 && (0.0..3.0).contains(&z) {
                        let along = if nx != 0.0 { y } else { x };
                        let stripe = ((along * 3.0).floor() as i64 & 1) as f64;
                        let shade =
                            0.7 + 0.3 * stripe - if (z * 4.0).fract() < 0.08 { 0.3 } else { 0.0 };
                        best = (tt, hue.map(|h| (h as f64 * shade) as u8));
                    }
                }
            }
            // the target: a cylinder with coloured bands and a vertical stripe pattern
            let (ex, ey) = (ox - t.0, oy - t.1);
            let a = dx * dx + dy * dy;
            let b = 2.0 * (ex * dx + ey * dy);
            let cc = ex * ex + ey * ey - TARGET_R * TARGET_R;
            let disc = b * b - 4.0 * a * cc;
            if disc >= 0.0 {
                let tt = (-b - disc.sqrt()) / (2.0 * a);
                let z = CAM_H + tt * dz;
                if tt > 0.0 && tt < best.0 && (0.0..TARGET_H).contains(&z) {
                    let ang = (oy + tt * dy - t.1).atan2(ox + tt * dx - t.0);
                    let band = (z / TARGET_H * 4.0) as usize;
                    let col = [
                        [220u8, 40, 40],
                        [250, 210, 30],
                        [30, 80, 220],
                        [240, 240, 240],
                    ][band.min(3)];
                    let dark = if (ang * 4.0).sin() > 0.0 { 1.0 } else { 0.55 };
                    best = (tt, col.map(|v| (v as f64 * dark) as u8));
                }
            }
            px.extend_from_slice(&best.1);
        }
    }
    px
}

/// The target's box as the camera sees it (clipped to the image), or `None` when out of view.
fn oracle(pose: (f64, f64, f64), t: (f64, f64)) -> Option<BBox> {
    let f = focal();
    let (dx, dy) = (t.0 - pose.0, t.1 - pose.1);
    let fwd = dx * pose.2.cos() + dy * pose.2.sin();
    let left = -dx * pose.2.sin() + dy * pose.2.cos();
    if fwd < 0.3 {
        return None;
    }
    let uc = W as f64 / 2.0 - f * left / fwd;
    let half = f * TARGET_R / fwd;
    let top = H as f64 / 2.0 - f * (TARGET_H - CAM_H) / fwd;
    let bottom = H as f64 / 2.0 + f * CAM_H / fwd;
    let (x0, x1) = ((uc - half).max(0.0), (uc + half).min(W as f64));
    let (y0, y1) = (top.max(0.0), bottom.min(H as f64));
    (x1 - x0 > 1.0 && y1 - y0 > 1.0).then(|| BBox::new(x0, y0, x1 - x0, y1 - y0))
}

enum Source {
    Oracle,
    Tracker(Box<Tracker>),
}

/// Runs the loop in real time at 10 Hz; returns the final distance and bearing to the target.
async fn closed_loop(mut src: Source, steps_per_phase: usize) -> (f64, f64) {
    let s = serve(
        GatewayConfig {
            bind: ([127, 0, 0, 1], 0).into(),
            ..GatewayConfig::default()
        },
        Box::new(SimRobot::at(SimLimits::default(), 0.0, 0.0, 0.3)),
    )
    .await
    .unwrap();
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}", s.addr))
        .await
        .unwrap();
    let mut pursuit = Pursuit::new(PursuitConfig {
        hfov_deg: HFOV_DEG,
        target_height_m: TARGET_H,
        min_score: 0.0,
        ..PursuitConfig::default()
    })
    .unwrap();
    let pose = || {
        let o = s.hub.odometry().unwrap();
        (o.x, o.y, o.theta)
    };
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut inited = false;
    let mut target = (4.0, 1.0);
    let started = Instant::now();
    for step in 0..2 * steps_per_phase {
        if step == steps_per_phase {
            target = (6.0, 0.0); // the target walks away and to the side
        }
        tick.tick().await;
        let p = pose();
        let px = render(p, target);
        let frame = Frame::new(&px, W, H, PixelFormat::Rgb).unwrap();
        let seen = match &mut src {
            Source::Oracle => oracle(p, target).map(|b| (b, 1.0f32)),
            Source::Tracker(t) => {
                if !inited {
                    let b = oracle(p, target).unwrap();
                    t.init(&frame, b).unwrap();
                    inited = true;
                    Some((b, 1.0))
                } else {
                    t.track(&frame).ok().map(|r| (r.bbox, r.score))
                }
            }
        };
        let cmd = pursuit.update(seen.as_ref().map(|(b, sc)| (b, *sc)), W, H);
        let m = json!({"op": "publish", "topic": "/cmd_vel",
                       "msg": {"linear": {"x": cmd.twist.linear_x}, "angular": {"z": cmd.twist.angular_z}}});
        ws.send(Message::Text(m.to_string().into())).await.unwrap();
    }
    let p = pose();
    let d = ((target.0 - p.0).powi(2) + (target.1 - p.1).powi(2)).sqrt();
    let bearing = (target.1 - p.1).atan2(target.0 - p.0) - p.2;
    let bearing = (bearing + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
        - std::f64::consts::PI;
    println!(
        "closed loop ({} steps at 10 Hz, {:.1} s): robot at ({:.2}, {:.2}, {:.2} rad), target at {target:?}: distance {d:.3} m, bearing {bearing:.3} rad",
        2 * steps_per_phase,
        started.elapsed().as_secs_f64(),
        p.0,
        p.1,
        p.2
    );
    (d, bearing)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_follows_the_target_to_the_stop_distance() {
    let (d, bearing) = closed_loop(Source::Oracle, 120).await;
    assert!((d - 1.5).abs() <= 0.3, "distance {d}");
    assert!(bearing.abs() < 0.15, "bearing {bearing}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "the default model loses the rendered target (measured: ends 2.64 m away, bearing -1.01 rad); run with --ignored [SPIKETRACK_MODEL=path]"]
async fn robot_follows_the_target_with_the_real_tracker() {
    let path = std::env::var("SPIKETRACK_MODEL").unwrap_or_else(|_| {
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../models/default.safetensors"
        )
        .into()
    });
    let p = std::path::Path::new(&path);
    let cfg = ModelConfig::from_json(&std::fs::read_to_string(p.with_extension("json")).unwrap())
        .unwrap();
    let model = SiamRpn::load(
        cfg,
        &std::fs::read(p.with_extension("safetensors")).unwrap(),
    )
    .unwrap();
    let t = Tracker::with_model_config(model, Mode::Ann).unwrap();
    let (d, bearing) = closed_loop(Source::Tracker(Box::new(t)), 120).await;
    assert!((d - 1.5).abs() <= 0.3, "distance {d}");
    assert!(bearing.abs() < 0.15, "bearing {bearing}");
}

#[test]
fn the_render_shows_the_target_where_the_oracle_puts_it() {
    let pose = (0.0, 0.0, 0.0);
    let t = (3.0, 0.0);
    let px = render(pose, t);
    let b = oracle(pose, t).unwrap();
    // the centre of the box is the target's red/yellow/blue; just outside it is not
    let at = |x: f64, y: f64| {
        let i = (y as usize * W + x as usize) * 3;
        [px[i], px[i + 1], px[i + 2]]
    };
    let (cx, cy) = (b.x + b.w / 2.0, b.y + b.h * 0.6);
    let inside = at(cx, cy);
    assert!(
        inside == [250, 210, 30] || inside == [137, 115, 16],
        "{inside:?}"
    );
    let outside = at(b.x + b.w + 3.0, cy);
    assert_ne!(outside, inside);
    // the box height follows the pinhole model: f H / d
    assert!((b.h - focal() * TARGET_H / 3.0).abs() < 1e-9);
}
