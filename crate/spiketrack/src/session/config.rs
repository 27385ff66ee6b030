//! The session's configuration: one typed value, validated once.
use crate::control::{PursuitConfig, TurnConfig};
use crate::error::{Error, Result};
use crate::select::SelectConfig;

/// The lost-target rule.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LostConfig {
    /// Frames in a row with a score below the pursuit's `min_score` before the target is lost (10).
    pub lost_frames: u32,
    /// Without a detector: frames in a row at or above `min_score` that bring tracking back (3).
    pub recover_frames: u32,
}

impl Default for LostConfig {
    fn default() -> Self {
        LostConfig {
            lost_frames: 10,
            recover_frames: 3,
        }
    }
}

/// Everything the session is configured with (one configuration; the tracker's own hyper-parameters
/// are the model's).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionConfig {
    /// Camera, target height, stop distance, gains; its `min_score` is the low-score threshold.
    pub pursuit: PursuitConfig,
    /// The turn toward a sound.
    pub turn: TurnConfig,
    /// Target selection from detections.
    pub select: SelectConfig,
    /// The lost-target rule.
    pub lost: LostConfig,
}

impl SessionConfig {
    /// Checks every part.
    pub fn validate(&self) -> Result<()> {
        self.pursuit.validate()?;
        self.turn.validate()?;
        self.select.validate()?;
        if self.lost.lost_frames == 0 || self.lost.recover_frames == 0 {
            return Err(Error::Config(format!(
                "lost-target settings must be at least 1 frame: {:?}",
                self.lost
            )));
        }
        Ok(())
    }
}
