//! Closed loop: a rendered room (checkered floor, striped walls) with a textured cylindrical target,
//! seen by a pinhole camera on the simulated robot; the box goes to the pursuit controller
//! (spiketrack::control), its Twist over a websocket to the gateway, the gateway's safe command to
//! the simulated robot, whose pose places the camera for the next frame. The target then walks away
//! and to the side; the robot must end 1.5 +- 0.3 m from it (from its surface: a camera sees the
//! front of the target, so the box height gives the distance to the front), facing it.
//!
//! `LOOP_TRACE=1` prints every step (pose, box seen, the renderer's box).
//!
//! The command comes from `Oracle` (the renderer's own projection of the target through the pursuit
//! controller, so the loop, the controller, the gateway and the robot are tested without a trained
//! network) or `Session` (the core's one per-frame loop, `spiketrack::session::Session`, with the
//! real tracker on the rendered frames: the oracle box selected on the first frame, then
//! `Session::frame` per frame, its record's command sent; the shipped default model in its own
//! mode, the time-stepped SNN at its T, or `SPIKETRACK_MODEL=path.safetensors`). With the real
//! tracker the loop runs in lockstep: on tokio's paused clock (`start_paused`), which the gateway's
//! control loop and watchdog read, each 100 ms tick is 100 ms of the simulated robot's time however
//! long the frame takes here, so the result does not depend on the machine's speed.
mod scene;

use futures_util::SinkExt;
use scene::Scene;
use serde_json::json;
use spiketrack::control::{Pursuit, PursuitConfig, Twist};
use spiketrack::session::{Session, SessionConfig};
use spiketrack::snn::Schedule;
use spiketrack::{Frame, Mode, ModelConfig, PixelFormat, SiamRpn, Tracker};
use spiketrack_gateway::robot::{SimLimits, SimRobot};
use spiketrack_gateway::{serve, GatewayConfig};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

const SCENE: Scene = Scene {
    w: 160,
    h: 120,
    hfov_deg: 60.0,
    cam_h: 0.5,
    target_r: 0.2,
    target_h: 1.0,
};

enum Source {
    Oracle,
    Session(Box<Session>),
}

/// The scene's camera and target height; no score threshold (the lost-target rule does not apply).
fn pursuit_config() -> PursuitConfig {
    PursuitConfig {
        hfov_deg: SCENE.hfov_deg,
        target_height_m: SCENE.target_h,
        min_score: 0.0,
        ..PursuitConfig::default()
    }
}

/// Runs the loop in real time at 10 Hz; returns the final distance to the target's surface and the
/// bearing to its centre.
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
    let mut pursuit = Pursuit::new(pursuit_config()).unwrap();
    let pose = || {
        let o = s.hub.odometry().unwrap();
        (o.x, o.y, o.theta)
    };
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut inited = false;
    let (start, end) = ((4.0, 1.0), (6.0, 0.0));
    let mut target = start;
    let started = Instant::now();
    for step in 0..2 * steps_per_phase {
        if step >= steps_per_phase {
            // the target walks away and to the side at 0.4 m/s, then stands
            let len = f64::hypot(end.0 - start.0, end.1 - start.1);
            let f = ((step - steps_per_phase) as f64 * 0.1 * 0.4 / len).min(1.0);
            target = (
                start.0 + f * (end.0 - start.0),
                start.1 + f * (end.1 - start.1),
            );
        }
        tick.tick().await;
        let p = pose();
        let px = SCENE.render(p, target);
        let frame = Frame::new(&px, SCENE.w, SCENE.h, PixelFormat::Rgb).unwrap();
        // the box seen (`[x, y, w, h]`) and its score, for the trace, and the command
        let (seen, score, cmd) = match &mut src {
            Source::Oracle => {
                let seen = SCENE.oracle(p, target);
                let c = pursuit.update(seen.as_ref().map(|b| (b, 1.0)), SCENE.w, SCENE.h);
                (seen.map(|b| [b.x, b.y, b.w, b.h]), Some(1.0), c.twist)
            }
            Source::Session(session) => {
                if !inited {
                    // the template comes from this frame, tracking starts on the next
                    session.select(SCENE.oracle(p, target).unwrap()).unwrap();
                    inited = true;
                }
                match session.frame(&frame, step as f64 * 0.1) {
                    Ok(r) => (r.bbox, r.score, r.cmd),
                    Err(e) => {
                        // the session has dropped the target: zero from now on
                        eprintln!("step {step}: {e}");
                        (None, None, Twist::default())
                    }
                }
            }
        };
        if std::env::var("LOOP_TRACE").is_ok() {
            let o = SCENE.oracle(p, target);
            eprintln!(
                "step {step} pose ({:.2},{:.2},{:.2}) seen {:?} score {:?} oracle {:?}",
                p.0, p.1, p.2, seen, score, o
            );
        }
        let m = json!({"op": "publish", "topic": "/cmd_vel",
                       "msg": {"linear": {"x": cmd.linear_x}, "angular": {"z": cmd.angular_z}}});
        ws.send(Message::Text(m.to_string().into())).await.unwrap();
    }
    let p = pose();
    let d = SCENE.surface_distance(p, target);
    let bearing = (target.1 - p.1).atan2(target.0 - p.0) - p.2;
    let bearing = (bearing + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
        - std::f64::consts::PI;
    println!(
        "closed loop ({} steps at 10 Hz, {:.1} s): robot at ({:.2}, {:.2}, {:.2} rad), target at {target:?}: {d:.3} m from its surface, bearing {bearing:.3} rad",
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

#[tokio::test(start_paused = true)]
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
    // the shipped mode: the SNN at the model's T on the model's schedule (time-stepped)
    let mode = Mode::snn_on(model.config.snn.timesteps, model.config.snn.schedule);
    assert_eq!(mode.schedule(), Some(Schedule::TimeStepped));
    let t = Tracker::new(model, mode).unwrap();
    let session = Session::new(
        t,
        SessionConfig {
            pursuit: pursuit_config(),
            ..SessionConfig::default()
        },
    )
    .unwrap();
    let (d, bearing) = closed_loop(Source::Session(Box::new(session)), 120).await;
    assert!((d - 1.5).abs() <= 0.3, "distance {d}");
    assert!(bearing.abs() < 0.15, "bearing {bearing}");
}

#[test]
fn the_oracle_box_is_the_tight_box_of_the_rendered_target() {
    for (pose, t) in [
        ((0.0, 0.0, 0.0), (3.0, 0.0)),
        ((0.0, 0.0, 0.3), (4.0, 1.0)),
        ((1.0, 0.5, -0.2), (2.6, 0.0)),
        ((4.3, 0.45, -0.23), (6.0, 0.0)),
    ] {
        let px = SCENE.render(pose, t);
        let b = SCENE.oracle(pose, t).unwrap();
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for v in 0..SCENE.h {
            for u in 0..SCENE.w {
                let i = (v * SCENE.w + u) * 3;
                if Scene::is_target_colour([px[i], px[i + 1], px[i + 2]]) {
                    (x0, y0, x1, y1) = (x0.min(u), y0.min(v), x1.max(u + 1), y1.max(v + 1));
                }
            }
        }
        let drawn = spiketrack::BBox::new(x0 as f64, y0 as f64, (x1 - x0) as f64, (y1 - y0) as f64);
        // pixel centres sample the silhouette: the tight box is within a pixel of the projection
        for (a, o) in [
            (drawn.x, b.x),
            (drawn.y, b.y),
            (drawn.x + drawn.w, b.x + b.w),
            (drawn.y + drawn.h, b.y + b.h),
        ] {
            assert!(
                (a - o).abs() <= 1.0,
                "{pose:?} {t:?}: drawn {drawn:?} vs oracle {b:?}"
            );
        }
    }
}
