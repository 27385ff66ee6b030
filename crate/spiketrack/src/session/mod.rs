//! The robot session: the one per-frame loop every front end calls (CLI `track`, `eval`, `bench`,
//! `robot`, the web bindings and their worker).
//!
//! It owns the tracker (and through it the motion source), the pursuit controller, the turn toward
//! a sound, an optional detector and an optional listener, and moves between phases:
//!
//! ```text
//!   idle --listen()--> listening --wake--> turning --done--> detecting --person--> initialising
//!    |                    ^                   | timed out        | give_up_frames       |
//!    |                    +-------------------+------------------+                      v
//!    +--select(box)--------------------------------------------------------------> initialising
//!                                                                                       |
//!   lost <--lost_frames low scores-- tracking <--> holding (at the stop distance) <-----+
//!    | re-detected (detector) or recover_frames good scores (no detector) --> tracking
//!    | give_up_frames without a person (detector) --> listening / idle
//! ```
//!
//! Rules, each defined here once:
//! * every frame goes through the motion source (idle, listening, turning and detecting frames are
//!   observed), so the frame a target is selected on always has the motion since the frame before:
//!   the paper's start, "the first two frames initialise motion and template". A box given by
//!   [`Session::select`] applies to the next frame: the template is taken from it (phase
//!   `initialising`) and tracking starts on the one after (the paper's manual mode: box on frame 2,
//!   tracking from frame 3). The very first frame of a stream has no motion before it: an OTB/VOT
//!   start on frame 1 gets an empty motion map, as the protocols require;
//! * a tracked frame whose score is below the pursuit's `min_score` commands zero; `lost_frames` of
//!   them in a row lose the target ([`LostConfig`]);
//! * lost, with a detector: the detector runs on every frame and the target is re-selected (the
//!   detection overlapping the last box first); without one, the tracker keeps running with a zero
//!   command until `recover_frames` good scores in a row;
//! * after a wake the robot turns toward the sound with odometry feedback ([`Turn`]); without
//!   odometry it does not turn and the detector looks for the speaker at the sound's bearing in the
//!   image; a turn that times out returns to listening;
//! * every phase but tracking and holding commands zero; any error drops the target (back to
//!   listening or idle) with a zero command, and is returned.
//!
//! Energy: each record carries everything spent on its frame (motion, fusion, template or search
//! pass, detection) under the tracker's energy model.

mod config;
mod record;

pub use config::{LostConfig, SessionConfig};
pub use record::{DetectionRecord, FrameRecord, PhaseName, Stages, TurnRecord};

use crate::audio::{Heard, Listener, Wake};
use crate::control::{
    wrap_angle, Phase as PursuitPhase, Pursuit, PursuitConfig, Turn, TurnStatus, Twist,
};
use crate::detect::{Detection, Detections};
use crate::energy::{Energy, OpCounts};
use crate::error::{Error, Result};
use crate::frame::{BBox, Frame};
use crate::motion::MotionMap;
use crate::select::choose;
use crate::snn::Mode;
use crate::tracker::Tracker;
use std::sync::Arc;

/// What the session needs of a detector ([`crate::detect::Detector`]; tests script one).
pub trait Detect: Send {
    /// The detections of `frame` and their cost.
    fn detect(&mut self, frame: &Frame<'_>) -> Result<Detections>;
    /// The index of a class name.
    fn class_index(&self, name: &str) -> Option<usize>;
    /// The name of a class index.
    fn class_name(&self, class: usize) -> Option<&str>;
    /// The mode it runs in (records say which made their detections and energy).
    fn mode(&self) -> Mode;
}

impl Detect for crate::detect::Detector {
    fn detect(&mut self, frame: &Frame<'_>) -> Result<Detections> {
        crate::detect::Detector::detect(self, frame)
    }
    fn class_index(&self, name: &str) -> Option<usize> {
        crate::detect::Detector::class_index(self, name)
    }
    fn class_name(&self, class: usize) -> Option<&str> {
        crate::detect::Detector::class_name(self, class)
    }
    fn mode(&self) -> Mode {
        crate::detect::Detector::mode(self)
    }
}

#[derive(Debug)]
enum State {
    Idle,
    Listening,
    Turning {
        turn: Turn,
    },
    /// `sound`: where the sound is in the camera's frame (radians, right positive).
    Detecting {
        misses: u32,
        sound: Option<f64>,
    },
    Tracking {
        low: u32,
    },
    Lost {
        good: u32,
        misses: u32,
        last: BBox,
    },
}

/// A shared source of wall-clock milliseconds (the core has no clock): the session's stage times
/// and, through [`Tracker::set_clock`], the tracker's ([`crate::tracker::TimeSource`]).
pub type SharedTimeSource = Arc<dyn Fn() -> f64 + Send + Sync>;

/// The robot session.
pub struct Session {
    cfg: SessionConfig,
    tracker: Tracker,
    pursuit: Pursuit,
    detector: Option<Box<dyn Detect>>,
    class: Option<usize>,
    listener: Option<Listener>,
    /// Armed for wakes: a lost or abandoned target goes back to listening, not idle.
    listening: bool,
    state: State,
    pending: Option<BBox>,
    /// The pursuit's phase after its last command (approach or hold).
    last_pursuit: PursuitPhase,
    yaw: Option<f64>,
    frames: u64,
    /// One search pass's op counts as an ANN (the records' `ann_energy_j`).
    ann_search: OpCounts,
    clock: Option<SharedTimeSource>,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Session")
            .field("tracker", &self.tracker)
            .field("state", &self.state)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

fn arr(b: &BBox) -> [f64; 4] {
    [b.x, b.y, b.w, b.h]
}

impl Session {
    /// A session over `tracker` (idle, at rest).
    pub fn new(tracker: Tracker, cfg: SessionConfig) -> Result<Session> {
        cfg.validate()?;
        let ann_search = tracker.ann_search_ops()?;
        Ok(Session {
            pursuit: Pursuit::new(cfg.pursuit.clone())?,
            cfg,
            tracker,
            detector: None,
            class: None,
            listener: None,
            listening: false,
            state: State::Idle,
            pending: None,
            last_pursuit: PursuitPhase::Approach,
            yaw: None,
            frames: 0,
            ann_search,
            clock: None,
        })
    }

    /// Adds the detector that finds targets after a wake and re-detects lost ones; the configured
    /// class must be one of its classes.
    pub fn with_detector(mut self, d: Box<dyn Detect>) -> Result<Session> {
        self.set_detector(d)?;
        Ok(self)
    }

    /// [`Session::with_detector`] in place (replaces any detector; on an error the old one stays).
    pub fn set_detector(&mut self, d: Box<dyn Detect>) -> Result<()> {
        let c = d.class_index(&self.cfg.select.class).ok_or_else(|| {
            Error::Config(format!(
                "the detector has no class `{}`",
                self.cfg.select.class
            ))
        })?;
        self.class = Some(c);
        self.detector = Some(d);
        Ok(())
    }

    /// Adds a listener whose wakes ([`Session::audio_f32`], [`Session::audio_i16`]) start turns.
    pub fn with_listener(mut self, l: Listener) -> Session {
        self.listener = Some(l);
        self
    }

    /// Sets the clock for stage times (milliseconds, any origin), shared with the tracker.
    pub fn set_clock(&mut self, clock: SharedTimeSource) {
        let c = clock.clone();
        self.tracker.set_clock(Box::new(move || c()));
        self.clock = Some(clock);
    }

    /// The tracker.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// The tracker, to change its settings (fusion on/off); forgets the target.
    pub fn tracker_mut(&mut self) -> &mut Tracker {
        self.drop_target();
        &mut self.tracker
    }

    /// The configuration.
    pub fn config(&self) -> &SessionConfig {
        &self.cfg
    }

    /// Replaces the pursuit settings (camera, target height, stop distance); the robot starts from
    /// rest.
    pub fn set_pursuit(&mut self, p: PursuitConfig) -> Result<()> {
        self.pursuit = Pursuit::new(p.clone())?;
        self.cfg.pursuit = p;
        Ok(())
    }

    /// The listener, if any.
    pub fn listener(&self) -> Option<&Listener> {
        self.listener.as_ref()
    }

    /// Whether a detector is attached.
    pub fn has_detector(&self) -> bool {
        self.detector.is_some()
    }

    /// The current phase.
    pub fn phase(&self) -> PhaseName {
        match &self.state {
            _ if self.pending.is_some() => PhaseName::Initialising,
            State::Idle => PhaseName::Idle,
            State::Listening => PhaseName::Listening,
            State::Turning { .. } => PhaseName::Turning,
            State::Detecting { .. } => PhaseName::Detecting,
            State::Tracking { .. } if self.holding() => PhaseName::Holding,
            State::Tracking { .. } => PhaseName::Tracking,
            State::Lost { .. } => PhaseName::Lost,
        }
    }

    fn holding(&self) -> bool {
        self.last_pursuit == PursuitPhase::Hold
    }

    /// The mode's label for records.
    fn mode_fields(&self) -> (&'static str, Option<u32>, Option<&'static str>) {
        match self.tracker.mode() {
            Mode::Ann => ("ann", None, None),
            Mode::Snn {
                timesteps,
                schedule,
            } => ("snn", Some(timesteps), Some(schedule.name())),
        }
    }

    fn now(&self) -> f64 {
        self.clock.as_ref().map_or(0.0, |c| c())
    }

    fn rest_state(&self) -> State {
        if self.listening {
            State::Listening
        } else {
            State::Idle
        }
    }

    fn drop_target(&mut self) {
        self.tracker.reset();
        self.pursuit.stop();
        self.last_pursuit = PursuitPhase::Approach;
        self.pending = None;
        self.state = self.rest_state();
    }

    /// The box for the next frame (manual selection, or a protocol's ground truth): its template is
    /// taken from the next frame, tracking starts on the one after.
    pub fn select(&mut self, bbox: BBox) -> Result<()> {
        let finite = [bbox.x, bbox.y, bbox.w, bbox.h]
            .iter()
            .all(|v| v.is_finite());
        if !(finite && bbox.w > 0.0 && bbox.h > 0.0) {
            return Err(Error::EmptyBox(bbox.to_string()));
        }
        self.drop_target();
        self.pending = Some(bbox);
        Ok(())
    }

    /// Arms the session for wakes: listening from now on (drops any target).
    pub fn listen(&mut self) {
        self.listening = true;
        self.drop_target();
    }

    /// Back to idle: no target, not listening, zero command.
    pub fn stop(&mut self) {
        self.listening = false;
        self.drop_target();
    }

    /// Forgets the target (the motion source keeps its last frame): the rest phase (listening when
    /// armed, else idle).
    pub fn reset(&mut self) {
        self.drop_target();
    }

    /// The latest odometry yaw (radians, counter-clockwise; `None`: none or stale). A yaw that is
    /// not finite or beyond a full turn (`±2π`, [`crate::limits::check_angle_rad`]) counts as none.
    pub fn odometry(&mut self, yaw_rad: Option<f64>) {
        self.yaw = yaw_rad.filter(|&y| crate::limits::check_angle_rad("yaw", y).is_ok());
    }

    /// A sound to turn to, `bearing_rad` counter-clockwise from straight ahead (a wake from a
    /// listener elsewhere, or a given bearing). Taken only while listening; returns whether it was.
    pub fn wake(&mut self, bearing_rad: f64) -> Result<bool> {
        crate::limits::check_angle_rad("wake bearing", bearing_rad)?;
        if !matches!(self.state, State::Listening) || self.pending.is_some() {
            return Ok(false);
        }
        self.state = match self.yaw {
            Some(yaw) => State::Turning {
                turn: Turn::new(self.cfg.turn.clone(), yaw, bearing_rad)?,
            },
            // no odometry: no turn; look for the speaker where the sound is in the image
            None => State::Detecting {
                misses: 0,
                sound: Some(-wrap_angle(bearing_rad)),
            },
        };
        Ok(true)
    }

    fn heard(&mut self, heard: Vec<Heard>) -> Result<Vec<Wake>> {
        let mut wakes = Vec::new();
        for h in heard {
            if let Heard::Wake(w) = h {
                if let Some(l) = &self.listener {
                    let b = l.array().bearing_deg(w.azimuth_deg).to_radians();
                    self.wake(b)?;
                }
                wakes.push(w);
            }
        }
        Ok(wakes)
    }

    /// The session's listener (an error without one).
    fn listener_mut(&mut self) -> Result<&mut Listener> {
        self.listener
            .as_mut()
            .ok_or_else(|| Error::Config("this session has no listener".into()))
    }

    /// Feeds interleaved float samples (full scale 1) to the listener; its wakes start turns while
    /// listening. Errors without a listener.
    pub fn audio_f32(&mut self, block: &[f32]) -> Result<Vec<Wake>> {
        let l = self.listener_mut()?;
        let h = l.push_f32(block)?;
        self.heard(h)
    }

    /// The end of the audio stream: the listener closes its open utterance, whose wake (if it
    /// wakes) starts a turn while listening. Errors without a listener.
    pub fn audio_end(&mut self) -> Result<Vec<Wake>> {
        let l = self.listener_mut()?;
        let h = l.finish();
        self.heard(h)
    }

    /// [`Session::audio_f32`] for 16-bit samples.
    pub fn audio_i16(&mut self, block: &[i16]) -> Result<Vec<Wake>> {
        let l = self.listener_mut()?;
        let h = l.push_i16(block)?;
        self.heard(h)
    }

    /// The turn command between frames (odometry arrives faster than frames): `Some` while turning.
    pub fn tick(&mut self, t_s: f64) -> Option<Twist> {
        let State::Turning { turn } = &mut self.state else {
            return None;
        };
        let c = turn.update(self.yaw, t_s);
        let status = turn.status();
        self.after_turn(status, c.error_rad);
        Some(c.twist)
    }

    fn after_turn(&mut self, status: TurnStatus, error_rad: f64) {
        match status {
            TurnStatus::Done => {
                self.state = State::Detecting {
                    misses: 0,
                    // the sound, seen from the camera: what is still to turn, right positive
                    sound: Some(-error_rad).filter(|b| b.is_finite()),
                };
            }
            TurnStatus::TimedOut => self.state = self.rest_state(),
            _ => {}
        }
    }

    /// Runs one frame at time `t_s` (seconds): observes, turns, detects, initialises or tracks as
    /// the phase says, and returns its record (with the velocity command to send). A frame below
    /// [`crate::limits::MIN_FRAME_SIDE`] a side is refused in every phase
    /// ([`Error::FrameTooSmall`]; the target is dropped, as on any error): nothing in it can be
    /// detected, tracked or followed.
    pub fn frame(&mut self, frame: &Frame<'_>, t_s: f64) -> Result<FrameRecord> {
        self.frame_with_motion(frame, None, t_s)
    }

    /// [`Session::frame`] with the motion map from outside (an event camera's, for a fusion model)
    /// in place of the tracker's motion source.
    pub fn frame_with_motion(
        &mut self,
        frame: &Frame<'_>,
        map: Option<&MotionMap>,
        t_s: f64,
    ) -> Result<FrameRecord> {
        let r = self.frame_inner(frame, map, t_s);
        self.frames += 1;
        if r.is_err() {
            self.drop_target();
        }
        r
    }

    fn frame_inner(
        &mut self,
        frame: &Frame<'_>,
        map: Option<&MotionMap>,
        t_s: f64,
    ) -> Result<FrameRecord> {
        crate::limits::check_frame_min(frame.width(), frame.height())?;
        let t0 = self.now();
        let (mode, timesteps, schedule) = self.mode_fields();
        let mut rec = FrameRecord {
            frame: self.frames,
            t_s,
            phase: self.phase(),
            bbox: None,
            score: None,
            detections: Vec::new(),
            selected: None,
            energy_j: 0.0,
            ann_energy_j: None,
            macs: 0,
            acs: 0,
            spikes: 0,
            membrane_updates: 0,
            ms: Stages::default(),
            ops: OpCounts::default(),
            mode,
            timesteps,
            schedule,
            detector_mode: None,
            cmd: Twist::default(),
            target: None,
            turn: None,
        };
        if let Some(b) = self.pending.take() {
            return self.initialise(frame, map, b, Vec::new(), rec, t0);
        }
        let (w, h) = (frame.width(), frame.height());
        let state = std::mem::replace(&mut self.state, State::Idle);
        let (sound, last, misses) = match state {
            State::Tracking { .. } => {
                self.state = state;
                return self.track(frame, map, rec, t0);
            }
            State::Lost { .. } if self.detector.is_none() => {
                self.state = state;
                return self.track(frame, map, rec, t0);
            }
            State::Idle | State::Listening => {
                self.state = state;
                let ops = self.observe(frame, map)?;
                rec.ms.motion = self.now() - t0;
                self.finish(&mut rec, ops, t0);
                return Ok(rec);
            }
            State::Turning { mut turn } => {
                let ops = self.observe(frame, map)?;
                rec.ms.motion = self.now() - t0;
                let c = turn.update(self.yaw, t_s);
                rec.cmd = c.twist;
                rec.turn = Some(TurnRecord {
                    status: c.status,
                    error_rad: c.error_rad,
                    goal_rad: turn.goal(),
                });
                let status = turn.status();
                self.state = State::Turning { turn };
                self.after_turn(status, c.error_rad);
                self.finish(&mut rec, ops, t0);
                return Ok(rec);
            }
            State::Detecting { misses, sound } => (sound, None, misses),
            State::Lost { last, misses, .. } => (None, Some(last), misses),
        };
        // detecting (after a wake) or re-detecting (lost, with a detector)
        let td = self.now();
        let mut ops = OpCounts::default();
        let d = self.run_detector(frame, &mut rec, &mut ops)?;
        rec.ms.detect = self.now() - td;
        let pick = self.class.and_then(|c| {
            choose(
                &d,
                c,
                w,
                h,
                sound,
                last.as_ref(),
                &self.cfg.select,
                &self.cfg.pursuit,
            )
        });
        if let Some(p) = pick {
            rec.selected = Some((p.index, p.reason));
            return self.initialise(frame, map, d[p.index].bbox, ops.layers, rec, t0);
        }
        let t1 = self.now();
        ops.merge(self.observe(frame, map)?);
        rec.ms.motion = self.now() - t1;
        let misses = misses + 1;
        self.state = if misses >= self.cfg.select.give_up_frames {
            self.tracker.reset();
            self.rest_state()
        } else {
            match last {
                Some(last) => State::Lost {
                    good: 0,
                    misses,
                    last,
                },
                None => State::Detecting { misses, sound },
            }
        };
        self.finish(&mut rec, ops, t0);
        Ok(rec)
    }

    /// Feeds the motion source (nothing to do with an outside map).
    fn observe(&mut self, frame: &Frame<'_>, map: Option<&MotionMap>) -> Result<OpCounts> {
        match map {
            Some(_) => Ok(OpCounts::default()),
            None => self.tracker.observe(frame),
        }
    }

    fn run_detector(
        &mut self,
        frame: &Frame<'_>,
        rec: &mut FrameRecord,
        ops: &mut OpCounts,
    ) -> Result<Vec<Detection>> {
        let Some(det) = self.detector.as_mut() else {
            return Ok(Vec::new());
        };
        let d = det.detect(frame)?;
        rec.detector_mode = Some(det.mode().label());
        rec.detections = d
            .detections
            .iter()
            .map(|x| DetectionRecord {
                bbox: arr(&x.bbox),
                score: x.score,
                class: det.class_name(x.class).unwrap_or("?").to_string(),
            })
            .collect();
        ops.merge(d.energy.ops);
        Ok(d.detections)
    }

    /// Takes the template for `b` from `frame` (the motion source steps to it) after `before`'s
    /// operations (a detection pass) on the same frame.
    fn initialise(
        &mut self,
        frame: &Frame<'_>,
        map: Option<&MotionMap>,
        b: BBox,
        before: Vec<crate::energy::LayerOps>,
        mut rec: FrameRecord,
        t0: f64,
    ) -> Result<FrameRecord> {
        let t1 = self.now();
        // load -> calibrate -> run: a model without SNN thresholds gets them from this frame
        match map {
            Some(m) => {
                self.tracker.calibrate_with_motion(frame, b, m)?;
                self.tracker.init_with_motion(frame, b, m)?
            }
            None => {
                self.tracker.calibrate(frame, b)?;
                self.tracker.init(frame, b)?
            }
        }
        rec.ms.network = self.now() - t1;
        rec.phase = PhaseName::Initialising;
        rec.bbox = Some(arr(&b));
        let mut ops = OpCounts { layers: before };
        ops.merge(self.tracker.template_ops().cloned().unwrap_or_default());
        self.start_tracking();
        self.finish(&mut rec, ops, t0);
        Ok(rec)
    }

    fn start_tracking(&mut self) {
        self.pursuit.stop();
        self.last_pursuit = PursuitPhase::Approach;
        self.state = State::Tracking { low: 0 };
    }

    fn track(
        &mut self,
        frame: &Frame<'_>,
        map: Option<&MotionMap>,
        mut rec: FrameRecord,
        t0: f64,
    ) -> Result<FrameRecord> {
        let t = match map {
            Some(m) => self.tracker.track_with_motion(frame, m)?,
            None => self.tracker.track(frame)?,
        };
        let (w, h) = (frame.width(), frame.height());
        let good = t.score.is_finite() && t.score >= self.cfg.pursuit.min_score;
        let c = self.pursuit.update(Some((&t.bbox, t.score)), w, h);
        self.last_pursuit = c.phase;
        let lost_after = self.cfg.lost.lost_frames;
        let recover = self.cfg.lost.recover_frames;
        self.state = match std::mem::replace(&mut self.state, State::Idle) {
            State::Tracking { low } if !good && low + 1 >= lost_after => State::Lost {
                good: 0,
                misses: 0,
                last: t.bbox,
            },
            State::Tracking { low } => State::Tracking {
                low: if good { 0 } else { low + 1 },
            },
            State::Lost { good: g, .. } if good && g + 1 >= recover => State::Tracking { low: 0 },
            State::Lost {
                good: g, misses, ..
            } => State::Lost {
                good: if good { g + 1 } else { 0 },
                misses,
                last: t.bbox,
            },
            other => other,
        };
        let lost = matches!(self.state, State::Lost { .. });
        if lost {
            self.pursuit.stop();
        } else {
            rec.cmd = c.twist;
            rec.target = c.target;
        }
        rec.phase = self.phase();
        rec.bbox = Some(arr(&t.bbox));
        rec.score = Some(t.score);
        rec.ms = Stages {
            crop: t.timings.crop_ms,
            motion: t.timings.motion_ms,
            fusion: t.timings.fusion_ms,
            network: t.timings.network_ms,
            backbone: t.timings.backbone_ms,
            head: t.timings.head_ms,
            decode: t.timings.decode_ms,
            detect: 0.0,
            total: 0.0,
        };
        rec.ann_energy_j = Some(crate::energy::ann_equivalent_joules(
            &t.energy.ops,
            &self.ann_search,
            self.tracker.energy_model(),
        ));
        self.finish(&mut rec, t.energy.ops, t0);
        Ok(rec)
    }

    fn finish(&self, rec: &mut FrameRecord, ops: OpCounts, t0: f64) {
        let e = Energy::from_ops(ops, self.tracker.energy_model());
        rec.ops = e.ops;
        rec.energy_j = e.joules;
        rec.macs = e.macs;
        rec.acs = e.acs;
        rec.spikes = e.spikes;
        rec.membrane_updates = e.membrane_updates;
        rec.ms.total = self.now() - t0;
        if rec.phase != PhaseName::Initialising {
            rec.phase = self.phase();
        }
    }
}
