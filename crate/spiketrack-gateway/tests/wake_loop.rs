//! Closed loop of the wake issue: the simulated robot hears a talker behind it, turns to face it
//! through the gateway, and ends facing it within 5 degrees.
//!
//! The talker is a synthetic voice (a gliding harmonic series at 110-190 Hz with formant-like
//! amplitudes and 4 Hz syllable bursts, 1.2 s) at a fixed place in the world; the robot carries a
//! ReSpeaker 4-mic square with its +x axis forward. The array signal is a free-field far-field model
//! at the robot's pose: each microphone gets the voice delayed by `-p . u / c` (evaluated exactly,
//! the voice being a sum of sines) plus independent white noise at 15 dB SNR. The core's listener
//! (spiketrack::audio) turns it into a wake; the turn phase (spiketrack::control::Turn) drives the
//! robot over a websocket to the gateway at 20 Hz, reading the gateway's odometry yaw; the gateway's
//! limits (1 rad/s, 2 rad/s^2) apply. The phases are timed and printed.
use futures_util::SinkExt;
use serde_json::json;
use spiketrack::audio::{Heard, ListenConfig, Listener, MicArray, PcmSpec, Wake};
use spiketrack::control::{wrap_angle, Turn, TurnConfig, TurnStatus};
use spiketrack_gateway::robot::{SimLimits, SimRobot};
use spiketrack_gateway::{serve, GatewayConfig};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

const RATE: u32 = 16000;

/// The array's recording of the talker at world `(x, y)` from a robot at `pose`, `lead` seconds of
/// noise before the 1.2 s voice and 0.6 s after; returns interleaved samples and the end of speech.
fn hear(pose: (f64, f64, f64), talker: (f64, f64), array: &MicArray, lead: f64) -> (Vec<f32>, f64) {
    let az = wrap_angle((talker.1 - pose.1).atan2(talker.0 - pose.0) - pose.2);
    let delays: Vec<f64> = array
        .mics
        .iter()
        .map(|p| -(p[0] * az.cos() + p[1] * az.sin()) / 343.0)
        .collect();
    let voice = |t: f64| -> f64 {
        if !(0.0..1.2).contains(&t) {
            return 0.0;
        }
        let f0 = 110.0 + 80.0 * (t / 1.2);
        let syllables = (std::f64::consts::PI * 4.0 * t).sin().abs().powf(0.5);
        let mut s = 0.0;
        for k in 1..=30 {
            let f = f0 * k as f64;
            // formant-like peaks near 500, 1500 and 2500 Hz
            let a: f64 = [500.0f64, 1500.0, 2500.0]
                .iter()
                .map(|c| (-((f - c) / 300.0).powi(2)).exp())
                .sum::<f64>()
                + 0.05;
            // the phase of a glide is the integral of its frequency
            let phase = 2.0 * std::f64::consts::PI * k as f64 * (110.0 * t + 40.0 * t * t / 1.2);
            s += a * phase.sin();
        }
        0.05 * syllables * s
    };
    let secs = lead + 1.2 + 0.6;
    let n = (secs * RATE as f64) as usize;
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut gauss = move || {
        // sum of 12 uniforms: close enough to Gaussian for sensor noise
        let mut s = 0.0;
        for _ in 0..12 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            s += (rng >> 11) as f64 / (1u64 << 53) as f64;
        }
        s - 6.0
    };
    // voice power over its active part, for the SNR
    let p: f64 = (0..(1.2 * RATE as f64) as usize)
        .map(|i| voice(i as f64 / RATE as f64).powi(2))
        .sum::<f64>()
        / (1.2 * RATE as f64);
    let sd = (p / 10f64.powf(15.0 / 10.0)).sqrt();
    let mut out = Vec::with_capacity(n * delays.len());
    for i in 0..n {
        let t = i as f64 / RATE as f64 - lead;
        for d in &delays {
            out.push((voice(t - d) + sd * gauss()) as f32);
        }
    }
    (out, lead + 1.2)
}

fn listen(array: &MicArray, samples: &[f32]) -> Vec<Wake> {
    let spec = PcmSpec {
        rate: RATE,
        channels: array.mics.len(),
    };
    let mut l = Listener::new(array.clone(), spec, ListenConfig::default()).unwrap();
    let mut wakes = Vec::new();
    // 16 ms blocks, as a sound card delivers them
    for b in samples.chunks(256 * spec.channels) {
        for h in l.push_f32(b).unwrap() {
            if let Heard::Wake(w) = h {
                wakes.push(w);
            }
        }
    }
    wakes
}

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
