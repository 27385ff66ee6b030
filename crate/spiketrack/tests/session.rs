//! The session's phases and the rules between them, on the fixture clip (OTB_Man) with the tiny
//! AlexNet tracker and a scripted detector: every phase change, the records' fields, and errors
//! that drop the target with a zero command.

mod common;
use common::*;
use spiketrack::control::{PursuitConfig, TurnConfig, Twist};
use spiketrack::detect::{Detection, Detections};
use spiketrack::select::Reason;
use spiketrack::session::{Detect, LostConfig, PhaseName, Session, SessionConfig};
use spiketrack::{BBox, Error, Frame, Mode, PixelFormat, Tracker};
use std::collections::VecDeque;

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

/// The man in the fixture clip (ground truth of frame 1).
const MAN: BBox = BBox {
    x: 69.0,
    y: 48.0,
    w: 26.0,
    h: 74.0,
};

/// A detector that returns a scripted list per call (class 0 = person, 1 = dog), then nothing.
struct Scripted {
    calls: VecDeque<Vec<Detection>>,
    seen: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl Detect for Scripted {
    fn detect(&mut self, f: &Frame<'_>) -> spiketrack::Result<Detections> {
        self.seen.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        Ok(Detections {
            detections: self.calls.pop_front().unwrap_or_default(),
            width: f.width(),
            height: f.height(),
            ..Default::default()
        })
    }
    fn class_index(&self, name: &str) -> Option<usize> {
        ["person", "dog"].iter().position(|n| *n == name)
    }
    fn class_name(&self, c: usize) -> Option<&str> {
        ["person", "dog"].get(c).copied()
    }
    fn mode(&self) -> Mode {
        Mode::Ann
    }
}

fn person(b: BBox, score: f32) -> Detection {
    Detection {
        bbox: b,
        score,
        class: 0,
    }
}

fn scripted(
    calls: Vec<Vec<Detection>>,
) -> (
    Box<Scripted>,
    std::sync::Arc<std::sync::atomic::AtomicUsize>,
) {
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    (
        Box::new(Scripted {
            calls: calls.into(),
            seen: seen.clone(),
        }),
        seen,
    )
}

fn session(cfg: SessionConfig) -> Session {
    let fx = &fixtures()[0];
    Session::new(Tracker::new(load(fx), Mode::Ann).unwrap(), cfg).unwrap()
}

fn run(s: &mut Session, i: usize) -> spiketrack::session::FrameRecord {
    with_frame(i % FRAMES.len(), |f| s.frame(f, i as f64 / 30.0)).unwrap()
}

fn zero(t: Twist) -> bool {
    t.linear_x == 0.0 && t.angular_z == 0.0
}

#[test]
fn manual_selection_initialises_on_the_next_frame_and_tracks_after() {
    let mut s = session(SessionConfig::default());
    let r = run(&mut s, 0);
    assert_eq!(r.phase, PhaseName::Idle);
    assert!(r.bbox.is_none() && r.score.is_none() && zero(r.cmd));
    s.select(MAN).unwrap();
    assert_eq!(s.phase(), PhaseName::Initialising);
    let r = run(&mut s, 1);
    assert_eq!(r.phase, PhaseName::Initialising);
    assert_eq!(r.bbox, Some([MAN.x, MAN.y, MAN.w, MAN.h]));
    assert!(r.score.is_none() && r.macs > 0 && r.energy_j > 0.0, "{r:?}");
    assert_eq!(r.frame, 1);
    for i in 2..6 {
        let r = run(&mut s, i);
        assert!(
            matches!(r.phase, PhaseName::Tracking | PhaseName::Holding),
            "{r:?}"
        );
        assert!(r.score.is_some() && r.bbox.is_some());
        // ANN: the ANN-equivalent energy is this frame's energy
        let a = r.ann_energy_j.unwrap();
        assert!((a - r.energy_j).abs() <= 1e-9 * a, "{a} {}", r.energy_j);
    }
    // the same boxes as the tracker called directly (init on frame 1, track from 2)
    let fx = &fixtures()[0];
    let mut t = Tracker::new(load(fx), Mode::Ann).unwrap();
    with_frame(0, |f| t.observe(f).map(|_| ())).unwrap();
    with_frame(1, |f| t.init(f, MAN)).unwrap();
    let mut s2 = session(SessionConfig::default());
    run(&mut s2, 0);
    s2.select(MAN).unwrap();
    run(&mut s2, 1);
    for i in 2..5 {
        let a = with_frame(i, |f| t.track(f)).unwrap();
        let b = run(&mut s2, i);
        assert_eq!(b.bbox, Some([a.bbox.x, a.bbox.y, a.bbox.w, a.bbox.h]));
        assert_eq!(b.score, Some(a.score));
    }
}

#[test]
fn low_scores_lose_the_target_and_good_ones_bring_it_back_without_a_detector() {
    let cfg = SessionConfig {
        pursuit: PursuitConfig {
            min_score: 2.0, // every score is low
            ..Default::default()
        },
        lost: LostConfig {
            lost_frames: 3,
            recover_frames: 2,
        },
        ..Default::default()
    };
    let mut s = session(cfg);
    s.select(MAN).unwrap();
    run(&mut s, 0);
    let phases: Vec<_> = (1..5).map(|i| run(&mut s, i)).collect();
    assert_eq!(
        phases.iter().map(|r| r.phase).collect::<Vec<_>>(),
        [
            PhaseName::Tracking,
            PhaseName::Tracking,
            PhaseName::Lost,
            PhaseName::Lost
        ]
    );
    assert!(phases.iter().all(|r| zero(r.cmd) && r.target.is_none()));
    // lost without a detector: the tracker keeps running (boxes and scores go on)
    assert!(phases[3].bbox.is_some() && phases[3].score.is_some());
    s.set_pursuit(PursuitConfig {
        min_score: -1.0, // every score is good
        ..Default::default()
    })
    .unwrap();
    assert_eq!(run(&mut s, 5).phase, PhaseName::Lost);
    let r = run(&mut s, 6);
    assert!(matches!(r.phase, PhaseName::Tracking | PhaseName::Holding));
}

#[test]
fn holding_at_the_stop_distance() {
    let mut s = session(SessionConfig {
        pursuit: PursuitConfig {
            stop_distance_m: 100.0,
            min_score: -1.0,
            ..Default::default()
        },
        ..Default::default()
    });
    s.select(MAN).unwrap();
    run(&mut s, 0);
    let r = run(&mut s, 1);
    assert_eq!(r.phase, PhaseName::Holding);
    assert_eq!(r.cmd.linear_x, 0.0);
    assert!(r.target.unwrap().distance_m < 100.0);
}

#[test]
fn wake_turn_detect_initialise_track() {
    let (det, seen) = scripted(vec![vec![], vec![person(MAN, 0.9)]]);
    let mut s = session(SessionConfig::default())
        .with_detector(det)
        .unwrap();
    // not listening: a wake is ignored
    assert!(!s.wake(1.0).unwrap());
    s.listen();
    assert_eq!(run(&mut s, 0).phase, PhaseName::Listening);
    let mut yaw = 0.3;
    s.odometry(Some(yaw));
    assert!(s.wake(0.5).unwrap());
    assert_eq!(s.phase(), PhaseName::Turning);
    // a robot that turns as commanded, odometry at 20 Hz
    let mut t = 0.0;
    while s.phase() == PhaseName::Turning && t < 20.0 {
        let w = s.tick(t).unwrap();
        assert_eq!(w.linear_x, 0.0);
        yaw += w.angular_z * 0.05;
        s.odometry(Some(yaw));
        t += 0.05;
    }
    assert!((yaw - 0.8).abs() < 3f64.to_radians(), "{yaw}");
    assert_eq!(s.phase(), PhaseName::Detecting);
    assert!(s.tick(t).is_none());
    let r = run(&mut s, 1);
    assert_eq!(r.phase, PhaseName::Detecting);
    assert!(r.detections.is_empty());
    let r = run(&mut s, 2);
    assert_eq!(r.phase, PhaseName::Initialising);
    assert_eq!(r.detections.len(), 1);
    assert_eq!(r.detections[0].class, "person");
    assert_eq!(r.detector_mode.as_deref(), Some("ann"));
    assert_eq!(r.selected.map(|x| x.0), Some(0));
    assert_eq!(r.bbox, Some([MAN.x, MAN.y, MAN.w, MAN.h]));
    assert_eq!(seen.load(std::sync::atomic::Ordering::SeqCst), 2);
    let r = run(&mut s, 3);
    assert!(matches!(r.phase, PhaseName::Tracking | PhaseName::Holding));
    // wakes are ignored while tracking
    assert!(!s.wake(-1.0).unwrap());
}

#[test]
fn turn_records_and_frames_during_the_turn() {
    let mut s = session(SessionConfig::default());
    s.listen();
    s.odometry(Some(0.0));
    s.wake(1.0).unwrap();
    let r = run(&mut s, 0);
    assert_eq!(r.phase, PhaseName::Turning);
    let tr = r.turn.unwrap();
    assert!((tr.goal_rad - 1.0).abs() < 1e-12);
    assert!((tr.error_rad - 1.0).abs() < 1e-12);
    // the first update starts from rest (rate limited)
    assert_eq!(r.cmd.angular_z, 0.0);
    let r = run(&mut s, 1);
    assert!(r.cmd.angular_z > 0.0, "{r:?}");
}

#[test]
fn without_odometry_the_sound_bearing_picks_the_speaker() {
    let left = BBox::new(10.0, 40.0, 30.0, 80.0);
    let right = BBox::new(300.0, 40.0, 30.0, 80.0);
    let (det, _) = scripted(vec![vec![person(right, 0.95), person(left, 0.6)]]);
    let mut s = session(SessionConfig::default())
        .with_detector(det)
        .unwrap();
    s.listen();
    run(&mut s, 0);
    // 25 degrees to the left (counter-clockwise), no odometry: no turn
    assert!(s.wake(25f64.to_radians()).unwrap());
    assert_eq!(s.phase(), PhaseName::Detecting);
    let r = run(&mut s, 1);
    assert_eq!(r.phase, PhaseName::Initialising);
    assert_eq!(r.selected, Some((1, Reason::Sound)));
    assert_eq!(r.bbox, Some([left.x, left.y, left.w, left.h]));
}

#[test]
fn nobody_found_goes_back_to_listening() {
    let (det, _) = scripted(vec![vec![Detection {
        bbox: MAN,
        score: 0.99,
        class: 1, // a dog
    }]]);
    let mut cfg = SessionConfig::default();
    cfg.select.give_up_frames = 3;
    let mut s = session(cfg).with_detector(det).unwrap();
    s.listen();
    s.wake(0.0).unwrap();
    let p: Vec<_> = (0..3).map(|i| run(&mut s, i).phase).collect();
    assert_eq!(
        p,
        [
            PhaseName::Detecting,
            PhaseName::Detecting,
            PhaseName::Listening
        ]
    );
}

#[test]
fn a_turn_that_times_out_goes_back_to_listening_with_zero() {
    let mut s = session(SessionConfig {
        turn: TurnConfig {
            timeout_s: 1.0,
            ..Default::default()
        },
        ..Default::default()
    });
    s.listen();
    s.odometry(Some(0.0));
    s.wake(2.0).unwrap();
    // the robot does not move; the tick that times out commands zero
    let ticks: Vec<_> = (0..40).map_while(|k| s.tick(k as f64 * 0.05)).collect();
    assert!(ticks.len() > 15 && ticks.len() < 30, "{}", ticks.len());
    assert_eq!(ticks.last(), Some(&Twist::default()));
    assert_eq!(s.phase(), PhaseName::Listening);
}

#[test]
fn lost_with_a_detector_redetects_then_gives_up() {
    // the frame is 241 x 193; the tiny tracker's box stays on the left
    let near = BBox::new(0.0, 0.0, 150.0, 193.0);
    let far = BBox::new(190.0, 40.0, 30.0, 80.0);
    let (det, _) = scripted(vec![
        vec![],
        vec![person(far, 0.99), person(near, 0.6)],
        vec![],
        vec![],
    ]);
    let mut cfg = SessionConfig {
        pursuit: PursuitConfig {
            min_score: 2.0,
            ..Default::default()
        },
        lost: LostConfig {
            lost_frames: 1,
            recover_frames: 1,
        },
        ..Default::default()
    };
    cfg.select.give_up_frames = 2;
    let mut s = session(cfg).with_detector(det).unwrap();
    s.listen();
    s.select(MAN).unwrap();
    run(&mut s, 0);
    let lost = run(&mut s, 1);
    assert_eq!(lost.phase, PhaseName::Lost);
    let last = lost.bbox.unwrap();
    assert!(last[0] + last[2] < 190.0, "{last:?}");
    // lost with a detector: no tracking, detection instead
    let r = run(&mut s, 2);
    assert_eq!(r.phase, PhaseName::Lost);
    assert!(r.bbox.is_none() && r.score.is_none() && zero(r.cmd));
    // the detection overlapping the last box wins over the more confident one
    let r = run(&mut s, 3);
    assert_eq!(r.phase, PhaseName::Initialising);
    assert_eq!(r.selected, Some((1, Reason::LastBox)));
    assert_eq!(run(&mut s, 4).phase, PhaseName::Lost);
    assert_eq!(run(&mut s, 5).phase, PhaseName::Lost);
    assert_eq!(run(&mut s, 6).phase, PhaseName::Listening);
}

#[test]
fn errors_drop_the_target_and_leave_a_zero_command() {
    let mut s = session(SessionConfig {
        pursuit: PursuitConfig {
            min_score: -1.0,
            ..Default::default()
        },
        ..Default::default()
    });
    s.select(MAN).unwrap();
    run(&mut s, 0);
    let r = run(&mut s, 1);
    assert!(!zero(r.cmd) || r.target.is_some());
    let small = vec![0u8; 32 * 24 * 3];
    let f = Frame::new(&small, 32, 24, PixelFormat::Rgb).unwrap();
    let e = s.frame(&f, 1.0).unwrap_err();
    assert!(matches!(e, Error::FrameChanged { .. }), "{e}");
    assert_eq!(s.phase(), PhaseName::Idle);
    // the smaller stream goes on idle (the motion source restarts on it)
    let r = s.frame(&f, 1.1).unwrap();
    assert_eq!(r.phase, PhaseName::Idle);
    assert!(zero(r.cmd));
    // a frame too small to detect or track in is refused in any phase (harden2 item 13)
    s.listen();
    for (w, h) in [(1, 1), (15, 40), (40, 15)] {
        let tiny = vec![0u8; w * h * 3];
        let f = Frame::new(&tiny, w, h, PixelFormat::Rgb).unwrap();
        let e = s.frame(&f, 1.2).unwrap_err();
        assert!(matches!(e, Error::FrameTooSmall { .. }), "{w}x{h}: {e}");
    }
    assert_eq!(s.frame(&f, 1.3).unwrap().phase, PhaseName::Listening);
    // bad boxes, bearings and settings are typed errors
    assert!(s.select(BBox::new(f64::NAN, 0.0, 1.0, 1.0)).is_err());
    assert!(s.select(BBox::new(0.0, 0.0, 0.0, 1.0)).is_err());
    assert!(s.wake(f64::INFINITY).is_err());
    // a bearing beyond a full turn is refused, not wrapped (harden2 item 13)
    for b in [1e308, 7.0, -7.0] {
        assert!(matches!(s.wake(b), Err(Error::OutOfRange { .. })), "{b}");
    }
    let mut bad = SessionConfig::default();
    bad.lost.lost_frames = 0;
    let fx = &fixtures()[0];
    assert!(Session::new(Tracker::new(load(fx), Mode::Ann).unwrap(), bad).is_err());
    let mut other = SessionConfig::default();
    other.select.class = "giraffe".into();
    let (det, _) = scripted(vec![]);
    assert!(session(other).with_detector(det).is_err());
    // no listener: audio is an error, not a panic
    assert!(s.audio_f32(&[0.0; 64]).is_err());
}

#[test]
fn records_serialise_with_the_documented_keys() {
    let mut s = session(SessionConfig::default());
    s.select(MAN).unwrap();
    run(&mut s, 0);
    let r = run(&mut s, 1);
    let v = serde_json::to_value(&r).unwrap();
    for k in [
        "frame",
        "t_s",
        "phase",
        "box",
        "score",
        "detections",
        "selected",
        "energy_j",
        "ann_energy_j",
        "macs",
        "acs",
        "spikes",
        "membrane_updates",
        "ms",
        "mode",
        "cmd",
        "target",
    ] {
        assert!(v.get(k).is_some(), "no `{k}` in {v}");
    }
    assert_eq!(v["mode"], "ann");
    assert!(v.get("timesteps").is_none() && v.get("turn").is_none());
    assert!(v["phase"] == "tracking" || v["phase"] == "holding");
    // SNN records say their schedule
    let fx = &fixtures()[0];
    let mut s = Session::new(
        Tracker::new(load(fx), Mode::snn(4)).unwrap(),
        SessionConfig::default(),
    )
    .unwrap();
    s.select(MAN).unwrap();
    run(&mut s, 0);
    let v = serde_json::to_value(run(&mut s, 1)).unwrap();
    assert_eq!(v["timesteps"], 4);
    assert_eq!(v["schedule"], "time_stepped");
    assert!(v["ann_energy_j"].as_f64().unwrap() > 0.0);
}

#[test]
fn a_spoken_wake_in_the_audio_starts_the_turn_toward_the_talker() {
    use spiketrack::audio::{parse_wav_header, ListenConfig, Listener, MicArray};
    // pyroomacoustics: "hello robot" from 87.3 degrees, 0.61-1.37 s (fixtures/audio/meta.json)
    let wav: &[u8] = include_bytes!("fixtures/audio/respeaker4_white.wav");
    let info = parse_wav_header(wav).unwrap();
    let mut samples = Vec::new();
    info.format
        .decode(&wav[info.data_offset..], &mut samples)
        .unwrap();
    let array = MicArray::preset("respeaker4").unwrap();
    let l = Listener::new(array, info.spec, ListenConfig::default()).unwrap();
    let mut s = session(SessionConfig::default()).with_listener(l);
    s.odometry(Some(0.0));
    // not armed: the wake is heard and reported, but nothing turns
    let block = 4 * 1600;
    let mut heard = Vec::new();
    for c in samples.chunks(block) {
        heard.extend(s.audio_f32(c).unwrap());
    }
    // the clip ends 0.4 s after the speech, within the utterance gap: its end decides the wake
    heard.extend(s.audio_end().unwrap());
    assert_eq!(heard.len(), 1, "{heard:?}");
    assert_eq!(s.phase(), PhaseName::Idle);
    // armed: the same audio turns the robot by the wake's bearing
    let l = Listener::new(
        MicArray::preset("respeaker4").unwrap(),
        info.spec,
        ListenConfig::default(),
    )
    .unwrap();
    let mut s = session(SessionConfig::default()).with_listener(l);
    s.odometry(Some(0.0));
    s.listen();
    for c in samples.chunks(block) {
        s.audio_f32(c).unwrap();
    }
    s.audio_end().unwrap();
    assert_eq!(s.phase(), PhaseName::Turning);
    let r = run(&mut s, 0);
    let goal = r.turn.unwrap().goal_rad.to_degrees();
    assert!((goal - 87.3).abs() < 10.0, "turning to {goal} degrees");
    // a bad block is an error, not a panic
    assert!(s.audio_f32(&[0.0; 3]).is_err());
}
