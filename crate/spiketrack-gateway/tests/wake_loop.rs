//! Closed loop of the wake issue: the simulated robot hears a talker behind it, turns to face it
//! through the gateway, and ends facing it within 5 degrees.
//!
//! The talker is the synthetic voice of `scene::voice` at a fixed place in the world; the robot
//! carries a ReSpeaker 4-mic square with its +x axis forward. The core's listener
//! (spiketrack::audio) turns it into a wake; the turn phase (spiketrack::control::Turn) drives the
//! robot over a websocket to the gateway at 20 Hz, reading the gateway's odometry yaw; the gateway's
//! limits (1 rad/s, 2 rad/s^2) apply. The phases are timed and printed.
mod scene;

use futures_util::SinkExt;
use scene::voice::{hear, listen, RATE};
use serde_json::json;
use spiketrack::audio::MicArray;
use spiketrack::control::{wrap_angle, Turn, TurnConfig, TurnStatus};
use spiketrack_gateway::robot::{SimLimits, SimRobot};
use spiketrack_gateway::{serve, GatewayConfig};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_robot_hears_a_talker_behind_it_and_turns_to_face_it() {
    let start_yaw = 0.3;
    let s = serve(
        GatewayConfig {
            bind: ([127, 0, 0, 1], 0).into(),
            ..GatewayConfig::default()
        },
        Box::new(SimRobot::at(SimLimits::default(), 0.0, 0.0, start_yaw)),
    )
    .await
    .unwrap();
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}", s.addr))
        .await
        .unwrap();
    let pose = || {
        let o = s.hub.odometry().unwrap();
        (o.x, o.y, o.theta)
    };
    // behind the robot and a little to its left: 2.5 m away, 160 degrees from its heading
    let rel = 160f64.to_radians();
    let talker = (2.5 * (start_yaw + rel).cos(), 2.5 * (start_yaw + rel).sin());
    let array = MicArray::preset("respeaker4").unwrap();

    // phase 1: listen
    let (audio, speech_end) = hear(pose(), talker, &array, 1.0);
    let t0 = Instant::now();
    let wakes = listen(&array, &audio);
    let listen_cpu = t0.elapsed();
    assert_eq!(wakes.len(), 1, "{wakes:?}");
    let w = wakes[0];
    let bearing = array.bearing_deg(w.azimuth_deg).to_radians();
    let heard_err = wrap_angle(bearing - rel).to_degrees();
    println!(
        "listen: {:.2} s of 4-channel audio in {:.1} ms; wake {:.0} ms after the end of speech, \
         azimuth {:.1} deg (true {:.1}, error {heard_err:.1}), confidence {:.2}",
        audio.len() as f64 / 4.0 / RATE as f64,
        listen_cpu.as_secs_f64() * 1e3,
        (w.decided_s - speech_end) * 1e3,
        w.azimuth_deg,
        rel.to_degrees(),
        w.confidence
    );
    assert!(heard_err.abs() < 5.0);

    // phase 2: turn, 20 Hz, odometry yaw as feedback, through the gateway's websocket
    let mut turn = Turn::new(TurnConfig::default(), pose().2, bearing).unwrap();
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    let t1 = Instant::now();
    while !turn.finished() && t1.elapsed() < Duration::from_secs(15) {
        tick.tick().await;
        let c = turn.update(Some(pose().2), t1.elapsed().as_secs_f64());
        let m = json!({"op": "publish", "topic": "/cmd_vel",
                       "msg": {"linear": {"x": c.twist.linear_x}, "angular": {"z": c.twist.angular_z}}});
        ws.send(Message::Text(m.to_string().into())).await.unwrap();
    }
    let turn_s = t1.elapsed().as_secs_f64();
    // the robot has stopped: a zero was sent and the gateway's output is zero
    let zero = json!({"op": "publish", "topic": "/cmd_vel", "msg": {"linear": {"x": 0.0}, "angular": {"z": 0.0}}});
    ws.send(Message::Text(zero.to_string().into()))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let p = pose();
    let facing = wrap_angle((talker.1 - p.1).atan2(talker.0 - p.0) - p.2).to_degrees();
    println!(
        "turn: {:?} after {turn_s:.2} s, yaw {:.1} -> {:.1} deg; the talker is now {facing:.1} deg off the heading",
        turn.status(),
        start_yaw.to_degrees(),
        p.2.to_degrees()
    );
    assert_eq!(turn.status(), TurnStatus::Done);
    assert!(facing.abs() < 5.0, "facing error {facing}");
    assert!(s.hub.output().angular_z.abs() < 1e-9);

    // phase 3 (check): listening again from the new pose, the talker is straight ahead
    let (audio, _) = hear(p, talker, &array, 1.0);
    let again = listen(&array, &audio);
    assert_eq!(again.len(), 1);
    let ahead = array.bearing_deg(again[0].azimuth_deg);
    println!("heard again from the new pose: bearing {ahead:.1} deg");
    assert!(ahead.abs() < 5.0);
}
