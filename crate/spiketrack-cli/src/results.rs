//! What `eval` produces, apart from how it runs: the protocol and the per-sequence and per-tracker
//! results that `eval`, `progress` and `report` share (its own file, so none of them imports a
//! circle through `eval`).
use anyhow::{bail, Result};
use serde::Serialize;
use spiketrack::eval::otb;
use spiketrack::eval::robot::RobotAccuracy;
use spiketrack::eval::vot::{self, VotScore};

/// The benchmark protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    Otb,
    Vot,
}

impl Protocol {
    pub fn parse(s: &str) -> Result<Protocol> {
        match s {
            "otb" => Ok(Protocol::Otb),
            "vot" => Ok(Protocol::Vot),
            o => bail!("unknown --protocol `{o}` (expected otb or vot)"),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Otb => "otb",
            Protocol::Vot => "vot",
        }
    }
}

/// Per-sequence results of one tracker.
#[derive(Serialize, Clone)]
pub struct SeqResult {
    pub sequence: String,
    pub frames: usize,
    /// Tracker frames per second (tracking calls only; NaN for scored files).
    pub fps: f64,
    pub otb: Option<otb::OtbScore>,
    /// The paper's robot accuracy TP / (TP + FP + FN) (OTB protocol; `spiketrack::eval::robot`).
    pub robot: Option<RobotAccuracy>,
    pub vot: Option<VotScore>,
    /// EAO fragments of this sequence (VOT).
    #[serde(skip)]
    pub fragments: Vec<vot::Fragment>,
}

/// All results of one tracker.
#[derive(Serialize)]
pub struct TrackerResult {
    pub name: String,
    pub sequences: Vec<SeqResult>,
    pub otb_mean: Option<otb::OtbScore>,
    /// Robot accuracy over all frames of all sequences (counts summed).
    pub robot_total: Option<RobotAccuracy>,
    pub vot_mean: Option<VotScore>,
    pub eao: Option<f64>,
    /// False when the sequences are shorter than the EAO interval (the EAO is illustrative).
    pub eao_complete: Option<bool>,
    pub eao_curve: Option<Vec<f64>>,
}
