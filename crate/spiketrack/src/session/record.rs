//! What the session reports: the phase and the one per-frame record of every front end.
use crate::control::{TargetGeometry, TurnStatus, Twist};
use crate::energy::OpCounts;
use crate::select::Reason;

/// The session's phase, as reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PhaseName {
    /// No target, not listening.
    Idle,
    /// Waiting for a wake.
    Listening,
    /// Turning toward a sound.
    Turning,
    /// Looking for the target with the detector.
    Detecting,
    /// This frame gave the template.
    Initialising,
    /// Tracking and approaching.
    Tracking,
    /// Tracking, holding at the stop distance.
    Holding,
    /// The target is lost: zero command.
    Lost,
}

impl PhaseName {
    /// The name as records write it (`tracking`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            PhaseName::Idle => "idle",
            PhaseName::Listening => "listening",
            PhaseName::Turning => "turning",
            PhaseName::Detecting => "detecting",
            PhaseName::Initialising => "initialising",
            PhaseName::Tracking => "tracking",
            PhaseName::Holding => "holding",
            PhaseName::Lost => "lost",
        }
    }
}

/// A detection as reported.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DetectionRecord {
    /// `[x, y, w, h]`, pixels.
    #[serde(rename = "box")]
    pub bbox: [f64; 4],
    /// Detection score.
    pub score: f32,
    /// Class name.
    pub class: String,
}

/// Milliseconds per stage of a frame (zeros without a clock).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Stages {
    /// Cropping and resizing.
    pub crop: f64,
    /// Motion source.
    pub motion: f64,
    /// Fusion module.
    pub fusion: f64,
    /// Tracker network (`backbone + head`).
    pub network: f64,
    /// Tracker backbone and neck (search branch).
    pub backbone: f64,
    /// Tracker head (cross-correlation and the cls/loc convolutions).
    pub head: f64,
    /// Tracker decoding.
    pub decode: f64,
    /// Detector (preprocessing, network, decoding, NMS).
    pub detect: f64,
    /// The whole frame.
    pub total: f64,
}

/// The turn's state on a frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TurnRecord {
    /// Turning, settling, done or timed out.
    pub status: TurnStatus,
    /// Yaw still to go, radians (NaN without odometry).
    pub error_rad: f64,
    /// The goal yaw, radians.
    pub goal_rad: f64,
}

/// One frame's record: the one per-frame record of every front end (the CLI's JSON lines, the web
/// bindings' result object).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameRecord {
    /// 0-based index of the frame in this session.
    pub frame: u64,
    /// The caller's time of the frame, seconds.
    pub t_s: f64,
    /// The phase after this frame: `initialising` on the template's frame (also when a detection
    /// on it chose the target: a successful detection frame is never `detecting`), `lost` on the
    /// frame that lost the target, `detecting` on the frame whose turn ended (the detector runs
    /// from the next frame, so that record has no detections).
    pub phase: PhaseName,
    /// The target's box on this frame (the selected box when initialising), `[x, y, w, h]`.
    #[serde(rename = "box")]
    pub bbox: Option<[f64; 4]>,
    /// The tracker's score (tracked frames only).
    pub score: Option<f32>,
    /// The detector's detections on this frame (empty when it did not run).
    pub detections: Vec<DetectionRecord>,
    /// Which detection became the target and why.
    pub selected: Option<(usize, Reason)>,
    /// Joules of everything this frame ran (motion, fusion, template or search, detection).
    pub energy_j: f64,
    /// What this frame's tracker work would cost with the networks as ANNs (tracked frames).
    pub ann_energy_j: Option<f64>,
    /// Multiply-accumulates.
    pub macs: u64,
    /// Spike-driven accumulates.
    pub acs: u64,
    /// Spikes.
    pub spikes: u64,
    /// Membrane updates (one add per IF neuron per step; in `energy_j` at the AC price).
    pub membrane_updates: u64,
    /// Stage times.
    pub ms: Stages,
    /// Per-layer counts behind the totals (for `bench --layers`; not serialised per frame).
    #[serde(skip)]
    pub ops: OpCounts,
    /// `ann` or `snn`.
    pub mode: &'static str,
    /// SNN simulation length (absent for the ANN).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timesteps: Option<u32>,
    /// The SNN schedule that made this frame's numbers.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schedule: Option<&'static str>,
    /// The detector's mode when it ran on this frame (`ann`, `snn T=16 time_stepped`): its
    /// operations are in this frame's energy too. `mode`, `timesteps` and `schedule` are the
    /// tracker's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detector_mode: Option<String>,
    /// The velocity command (REP 103: m/s, rad/s).
    pub cmd: Twist,
    /// Bearing (rad, positive right) and distance (m) of the target, when usable.
    pub target: Option<TargetGeometry>,
    /// The turn, while turning.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub turn: Option<TurnRecord>,
}
