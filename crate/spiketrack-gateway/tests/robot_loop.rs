//! The whole robot loop of issue 15 in the rendered room: a person (a photograph cut out of OTB
//! Singer1 by its ground-truth box, `tests/fixtures/billboard_singer1.png`) stands on a 1.7 m
//! billboard 4 m behind the simulated robot and speaks (`scene::voice` at the robot's ReSpeaker
//! 4-mic array); ONE core `Session` (the shipped default tracker, a person detector and the
//! listener) hears the wake, turns through the gateway with the gateway's `/odom` yaw as feedback,
//! detects the person, takes the template, tracks and approaches, and must end 1.5 +- 0.3 m from the
//! billboard, facing it. The gateway (`serve` with `SimRobot`) is spoken to only over a websocket:
//! `/odom` subscribed, `/cmd_vel` published; the renderer takes the simulator's true pose.
//!
//! Rates, as on a robot: the loop runs at 20 Hz; audio goes in as it would arrive (16 ms blocks up
//! to the loop's clock), a frame is rendered and run through `Session::frame` every 100 ms (10 Hz;
//! one that comes due while a slow frame still runs is dropped), and `Session::tick` gives the turn
//! commands between frames. The loop runs in lockstep: on tokio's paused clock (`start_paused`),
//! which the loop and the gateway's control loop and watchdog read, a frame
//! takes no simulated time however long it takes here, so the result does not depend on the
//! machine's speed (the frame times printed are this machine's).
//!
//! The tracker: `models/default.*` in its own mode, the time-stepped SNN at its T. The detector: the shipped
//! FastestDet (`models/detector/fastestdet.*`) as an ANN: its SNNs find fewer persons (recall 0.512
//! layerwise and 0.421 time-stepped, bias-calibrated, at its T = 32, against the ANN's 0.529 on the
//! person sequences of models/detector/MODEL_CARD.md) and the time-stepped one takes seconds per
//! frame.
//! `ROBOT_LOOP_DETECTOR=layerwise` runs it as an SNN at its T on the layerwise schedule,
//! `ROBOT_LOOP_DETECTOR=projection` puts the renderer's own projection of the billboard in its
//! place as a `person` at 0.9 (the stand-in the test was written with, to tell the loop's faults
//! from the detector's).
//!
//! Camera: 240 x 320 (portrait) at 0.85 m, hfov 60 degrees. A 320 x 240 landscape frame at hfov 60
//! has a vertical field of view of 46.8 degrees: a 1.7 m person fits in it only from 1.96 m, so at
//! 1.5 m the box would be clipped to the image height and the distance read from it would stay at
//! 1.96 m (the robot would never stop). Portrait at hfov 60 gives 75 degrees vertically: the whole
//! person is in view down to 1.1 m.
//!
//! `LOOP_TRACE=1` prints every frame.
mod scene;

use futures_util::{SinkExt, StreamExt};
use scene::{voice, Billboard, Scene};
use serde_json::{json, Value};
use spiketrack::audio::{ListenConfig, Listener, MicArray, PcmSpec};
use spiketrack::control::{PursuitConfig, Twist};
use spiketrack::detect::{Detection, Detections};
use spiketrack::session::{Detect, PhaseName, Session, SessionConfig};
use spiketrack::snn::Schedule;
use spiketrack::{BBox, Frame, Mode, ModelConfig, PixelFormat, SiamRpn, Tracker};
use spiketrack_gateway::msgs::Odom;
use spiketrack_gateway::robot::{SimLimits, SimRobot};
use spiketrack_gateway::{serve, GatewayConfig};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
// the loop's clock: tokio's, paused (std's `Instant` measures this machine's compute times)
use tokio::time::Instant as SimInstant;
use tokio_tungstenite::tungstenite::Message;

const SCENE: Scene = Scene {
    w: 240,
    h: 320,
    hfov_deg: 60.0,
    cam_h: 0.85,
    target_r: 0.0,
    target_h: PERSON_H,
};

/// The person's height, metres (the billboard's and the pursuit's `target_height_m`).
const PERSON_H: f64 = 1.7;

/// The robot's start pose.
const START: (f64, f64, f64) = (4.0, 0.0, 0.3);

/// The loop gives up after this long (seconds of its clock).
const MAX_S: f64 = 45.0;

/// Holding this long ends the run, seconds.
const HOLD_S: f64 = 3.0;

/// Odometry older than this is none (the session then does not turn).
const ODOM_STALE: Duration = Duration::from_millis(300);

/// The stand-in detector: the renderer's box of the billboard (set by the loop for each frame it
/// renders) as a `person` at 0.9, nothing when the billboard is out of view.
struct Projection {
    seen: Arc<Mutex<Option<BBox>>>,
}

impl Detect for Projection {
    fn detect(&mut self, f: &Frame<'_>) -> spiketrack::Result<Detections> {
        let b = *self.seen.lock().unwrap();
        Ok(Detections {
            detections: b
                .map(|bbox| Detection {
                    bbox,
                    score: 0.9,
                    class: 0,
                })
                .into_iter()
                .collect(),
            width: f.width(),
            height: f.height(),
            ..Default::default()
        })
    }
    fn class_index(&self, name: &str) -> Option<usize> {
        (name == "person").then_some(0)
    }
    fn class_name(&self, c: usize) -> Option<&str> {
        (c == 0).then_some("person")
    }
    fn mode(&self) -> Mode {
        Mode::Ann
    }
}

/// The detector `ROBOT_LOOP_DETECTOR` names (`ann`, the default; `layerwise`; `projection`) and
/// its label.
fn detector(seen: &Arc<Mutex<Option<BBox>>>) -> (Box<dyn Detect>, String) {
    let which = std::env::var("ROBOT_LOOP_DETECTOR").unwrap_or_else(|_| "ann".into());
    if which == "projection" {
        let d = Projection { seen: seen.clone() };
        return (Box::new(d), "the renderer's projection (stand-in)".into());
    }
    let dir = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../models/detector/fastestdet"
    );
    let json = std::fs::read_to_string(format!("{dir}.json")).unwrap();
    let weights = std::fs::read(format!("{dir}.safetensors")).unwrap();
    let cfg = spiketrack::detect::DetectorConfig::from_json(&json).unwrap();
    let mode = match which.as_str() {
        "ann" => Mode::Ann,
        "layerwise" => Mode::snn_on(cfg.snn.timesteps, Schedule::Layerwise),
        other => panic!("ROBOT_LOOP_DETECTOR={other}: ann, layerwise or projection"),
    };
    let d = spiketrack::detect::Detector::load(cfg, &weights, mode).unwrap();
    (Box::new(d), format!("FastestDet, {mode:?}"))
}

fn tracker() -> Tracker {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../models/default.safetensors"
    );
    let p = std::path::Path::new(path);
    let cfg = ModelConfig::from_json(&std::fs::read_to_string(p.with_extension("json")).unwrap())
        .unwrap();
    let model = SiamRpn::load(cfg, &std::fs::read(p).unwrap()).unwrap();
    let mode = Mode::snn_on(model.config.snn.timesteps, model.config.snn.schedule);
    assert_eq!(mode.schedule(), Some(Schedule::TimeStepped));
    Tracker::new(model, mode).unwrap()
}

fn cmd_vel(t: Twist) -> Message {
    let m = json!({"op": "publish", "topic": "/cmd_vel",
                   "msg": {"linear": {"x": t.linear_x, "y": 0.0, "z": 0.0},
                           "angular": {"x": 0.0, "y": 0.0, "z": t.angular_z}}});
    Message::Text(m.to_string().into())
}

/// The phases in the order they began, with their start times.
#[derive(Default)]
struct Timeline(Vec<(PhaseName, f64)>);

impl Timeline {
    fn note(&mut self, p: PhaseName, t: f64) {
        if self.0.last().map(|l| l.0) != Some(p) {
            self.0.push((p, t));
        }
    }

    /// Seconds spent holding since the last phase change (0 unless holding now).
    fn holding_for(&self, now: f64) -> f64 {
        match self.0.last() {
            Some((PhaseName::Holding, t)) => now - t,
            _ => 0.0,
        }
    }
}

#[tokio::test(start_paused = true)]
async fn the_robot_hears_turns_detects_tracks_and_stops_before_the_person() {
    let wall = Instant::now();
    let s = serve(
        GatewayConfig {
            bind: ([127, 0, 0, 1], 0).into(),
            ..GatewayConfig::default()
        },
        Box::new(SimRobot::at(
            SimLimits::default(),
            START.0,
            START.1,
            START.2,
        )),
    )
    .await
    .unwrap();
    let truth = || {
        let o = s.hub.odometry().unwrap();
        (o.x, o.y, o.theta)
    };
    // the person: 4 m away at 160 degrees from the robot's heading, facing the robot
    let rel = 160f64.to_radians();
    let at = (
        START.0 + 4.0 * (START.2 + rel).cos(),
        START.1 + 4.0 * (START.2 + rel).sin(),
    );
    let person = Billboard::from_png(
        include_bytes!("fixtures/billboard_singer1.png"),
        at,
        (START.0, START.1),
        PERSON_H,
    );

    // the client: /odom in, /cmd_vel out
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{}", s.addr))
        .await
        .unwrap();
    let (mut tx, mut rx) = ws.split();
    tx.send(Message::Text(
        json!({"op": "subscribe", "topic": "/odom", "type": "nav_msgs/Odometry"})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let odom: Arc<Mutex<Option<(SimInstant, Odom)>>> = Arc::default();
    let o2 = odom.clone();
    tokio::spawn(async move {
        while let Some(Ok(m)) = rx.next().await {
            let Message::Text(t) = m else { continue };
            let v: Value = serde_json::from_str(&t).unwrap_or(Value::Null);
            if v["op"] == "publish" && v["topic"] == "/odom" {
                if let Some(o) = Odom::from_json(&v["msg"]) {
                    *o2.lock().unwrap() = Some((SimInstant::now(), o));
                }
            }
        }
    });
    let yaw = || {
        odom.lock()
            .unwrap()
            .filter(|(at, _)| at.elapsed() < ODOM_STALE)
            .map(|(_, o)| o.theta)
    };
    let t_odom = SimInstant::now();
    while yaw().is_none() {
        assert!(t_odom.elapsed() < Duration::from_secs(5), "no /odom");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    // the session: tracker, detector, listener
    let t_load = Instant::now();
    let array = MicArray::preset("respeaker4").unwrap();
    let spec = PcmSpec {
        rate: voice::RATE,
        channels: array.mics.len(),
    };
    let seen: Arc<Mutex<Option<BBox>>> = Arc::default();
    let cfg = SessionConfig {
        pursuit: PursuitConfig {
            hfov_deg: SCENE.hfov_deg,
            target_height_m: PERSON_H,
            ..PursuitConfig::default()
        },
        ..SessionConfig::default()
    };
    let (det, det_name) = detector(&seen);
    let mut session = Session::new(tracker(), cfg)
        .unwrap()
        .with_detector(det)
        .unwrap()
        .with_listener(Listener::new(array.clone(), spec, ListenConfig::default()).unwrap());
    // the session's clock times its stages only: this machine's
    let epoch = Instant::now();
    session.set_clock(Arc::new(move || epoch.elapsed().as_secs_f64() * 1e3));
    let load_s = t_load.elapsed().as_secs_f64();
    // what the array hears at the start pose (the robot stands still until the wake): 1 s of noise,
    // the 1.2 s utterance, 0.6 s of noise
    let (audio, speech_end) = voice::hear(truth(), person.at, &array, 1.0);
    let ch = spec.channels;

    let mut timeline = Timeline::default();
    let mut wakes = Vec::new();
    let mut fed = 0usize; // audio frames fed
    let mut audio_ended = false;
    let mut frame_ms: Vec<(PhaseName, f64)> = Vec::new();
    let mut last_box = None;
    // the frame the target was selected on: its detections, the choice and the renderer's box
    let mut chosen = None;
    let mut detect_ms = Vec::new();
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let started = SimInstant::now();
    session.listen();
    timeline.note(session.phase(), 0.0);
    // frames are due every 100 ms of the clock; one that comes due while a slow frame runs is
    // dropped, not run late (the frame rate printed is the one achieved)
    let mut next_frame = 0.0;
    let end_t = loop {
        tick.tick().await;
        let t = started.elapsed().as_secs_f64();
        session.odometry(yaw());
        // audio up to now, in 16 ms blocks
        let due = ((t * voice::RATE as f64) as usize).min(audio.len() / ch);
        while fed < due {
            let n = 256.min(due - fed);
            let w = session.audio_f32(&audio[fed * ch..(fed + n) * ch]).unwrap();
            fed += n;
            // the clip's end (0.6 s after the speech, within the utterance gap) closes it, as a
            // microphone's next silence would
            let w = if fed == audio.len() / ch && !audio_ended {
                audio_ended = true;
                [w, session.audio_end().unwrap()].concat()
            } else {
                w
            };
            if !w.is_empty() {
                wakes.extend(w);
                timeline.note(session.phase(), t);
            }
        }
        if t >= next_frame - 1e-3 {
            next_frame += 0.1;
            if next_frame < t {
                next_frame = t + 0.1;
            }
            let pose = truth();
            let px = SCENE.render_billboard(pose, &person);
            let frame = Frame::new(&px, SCENE.w, SCENE.h, PixelFormat::Rgb).unwrap();
            let oracle = SCENE.billboard_box(pose, &person);
            *seen.lock().unwrap() = oracle;
            let t0 = Instant::now();
            let r = session.frame(&frame, t);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            let rec = match r {
                Ok(rec) => rec,
                Err(e) => {
                    tx.send(cmd_vel(Twist::default())).await.unwrap();
                    panic!("frame at {t:.2} s: {e}");
                }
            };
            tx.send(cmd_vel(rec.cmd)).await.unwrap();
            timeline.note(rec.phase, t);
            frame_ms.push((rec.phase, ms));
            if rec.ms.detect > 0.0 {
                detect_ms.push(rec.ms.detect);
            }
            if rec.phase == PhaseName::Initialising && chosen.is_none() {
                chosen = Some((rec.detections.clone(), rec.selected, oracle));
            }
            last_box = rec.bbox;
            if std::env::var("LOOP_TRACE").is_ok() {
                eprintln!(
                    "t {t:.2} {:?} pose ({:.2},{:.2},{:.2}) box {:?} score {:?} oracle {:?} cmd ({:.2},{:.2}) target {:?} {ms:.0} ms",
                    rec.phase, pose.0, pose.1, pose.2, rec.bbox, rec.score, oracle,
                    rec.cmd.linear_x, rec.cmd.angular_z, rec.target
                );
            }
        } else if let Some(c) = session.tick(t) {
            tx.send(cmd_vel(c)).await.unwrap();
            timeline.note(session.phase(), t);
        }
        if timeline.holding_for(t) >= HOLD_S || t >= MAX_S {
            break t;
        }
    };

    // fail closed: the session stops, a zero goes out, and the gateway's output is zero
    session.stop();
    tx.send(cmd_vel(Twist::default())).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let out = s.hub.output();
    let rest = s.hub.odometry().unwrap();
    let p = (rest.x, rest.y, rest.theta);
    let (dist, bearing) = SCENE.billboard_range(p, &person);

    println!(
        "robot loop: tracker {:?}, detector {det_name}; session loaded in {load_s:.2} s; {} frames in {end_t:.2} s ({:.1} Hz)",
        session.tracker().mode(),
        frame_ms.len(),
        frame_ms.len() as f64 / end_t
    );
    for (i, (phase, t0)) in timeline.0.iter().enumerate() {
        let t1 = timeline.0.get(i + 1).map_or(end_t, |n| n.1);
        let ms: Vec<f64> = frame_ms
            .iter()
            .filter(|f| f.0 == *phase)
            .map(|f| f.1)
            .collect();
        let mean = match ms.len() {
            0 => String::new(),
            n => format!(", {:.0} ms per frame", ms.iter().sum::<f64>() / n as f64),
        };
        println!(
            "  {:<13} {t0:6.2} s -> {t1:6.2} s ({:5.2} s; {} frames{mean})",
            format!("{phase:?}").to_lowercase(),
            t1 - t0,
            ms.len()
        );
    }
    if let Some((d, sel, o)) = &chosen {
        println!("  selected {sel:?} of {d:?}; the renderer's box {o:?}");
    }
    println!("  detector runs {detect_ms:.0?} ms");
    for w in &wakes {
        println!(
            "  wake at {:.2} s ({:.0} ms after the end of speech), azimuth {:.1} deg, bearing {:.1} deg (true {:.1})",
            w.decided_s,
            (w.decided_s - speech_end) * 1e3,
            w.azimuth_deg,
            array.bearing_deg(w.azimuth_deg),
            rel.to_degrees()
        );
    }
    println!(
        "  end at {end_t:.2} s: robot at ({:.2}, {:.2}, {:.2} rad), person at ({:.2}, {:.2}): {dist:.3} m, bearing {bearing:.3} rad; last box {last_box:?}; gateway output ({}, {}), robot speed ({:.3}, {:.3}); wall {:.1} s",
        p.0,
        p.1,
        p.2,
        at.0,
        at.1,
        out.linear_x,
        out.angular_z,
        rest.v,
        rest.w,
        wall.elapsed().as_secs_f64()
    );

    assert_eq!(wakes.len(), 1, "{wakes:?}");
    // the phases in order: listening -> turning -> detecting -> initialising -> tracking / holding
    let order: Vec<PhaseName> = timeline
        .0
        .iter()
        .map(|(p, _)| match p {
            PhaseName::Holding => PhaseName::Tracking,
            p => *p,
        })
        .fold(Vec::new(), |mut v, p| {
            if v.last() != Some(&p) {
                v.push(p);
            }
            v
        });
    assert_eq!(
        order,
        [
            PhaseName::Listening,
            PhaseName::Turning,
            PhaseName::Detecting,
            PhaseName::Initialising,
            PhaseName::Tracking
        ],
        "{:?}",
        timeline.0
    );
    assert!(
        timeline.holding_for(end_t) >= HOLD_S,
        "not holding at the end: {:?}",
        timeline.0
    );
    assert!((dist - 1.5).abs() <= 0.3, "distance {dist}");
    assert!(bearing.abs() < 0.15, "bearing {bearing}");
    assert!(out.linear_x == 0.0 && out.angular_z == 0.0, "{out:?}");
    assert!(
        rest.v.abs() < 1e-9 && rest.w.abs() < 1e-9,
        "still moving: {rest:?}"
    );
}
