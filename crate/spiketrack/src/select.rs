//! Target selection: which detection becomes the tracked target.
//!
//! With the sound's bearing `b_s` known (after a wake and the turn toward it), the target is the
//! detection of the chosen class whose bearing `b_i` is closest to it, if `|b_i - b_s| <=
//! bearing_gate`; otherwise (no sound, or nobody near it) the most confident detection whose centre
//! lies in the central `centre_fraction` of the image width, and failing that the most confident
//! of all. Bearings are the pursuit controller's ([`crate::control::geometry`]): radians, positive
//! to the right of the optical axis. When re-detecting a lost target, the detection that overlaps
//! the last box most (IoU) wins if any overlaps it at all; else the rule above applies.

use crate::control::{geometry, PursuitConfig};
use crate::detect::Detection;
use crate::error::{Error, Result};
use crate::frame::BBox;

/// Settings of target selection.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SelectConfig {
    /// The class to follow, a detector class name (`person`).
    pub class: String,
    /// Detections below this score are not candidates (on top of the detector's own threshold).
    pub min_score: f32,
    /// Largest bearing difference to the sound for a detection to count as the speaker, degrees.
    pub bearing_gate_deg: f64,
    /// The central part of the image width where, without a sound bearing, the most confident
    /// detection is taken first (0.5: the middle half).
    pub centre_fraction: f64,
    /// Frames in a row without a candidate before the session gives up (back to listening).
    pub give_up_frames: u32,
}

impl Default for SelectConfig {
    fn default() -> Self {
        SelectConfig {
            class: "person".into(),
            min_score: 0.5,
            bearing_gate_deg: 15.0,
            centre_fraction: 0.5,
            give_up_frames: 30,
        }
    }
}

impl SelectConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let ok = !self.class.is_empty()
            && self.min_score.is_finite()
            && self.bearing_gate_deg.is_finite()
            && self.bearing_gate_deg >= 0.0
            && self.bearing_gate_deg <= crate::limits::MAX_ANGLE_DEG
            && self.centre_fraction.is_finite()
            && (0.0..=1.0).contains(&self.centre_fraction)
            && self.give_up_frames >= 1;
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "selection settings out of range: {self:?}"
            )))
        }
    }
}

/// Why a detection was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// Closest to the sound's bearing.
    Sound,
    /// Overlaps the lost target's last box most.
    LastBox,
    /// Most confident near the image centre.
    Centre,
    /// Most confident of all.
    Confidence,
}

/// The chosen detection: its index in the input and why.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Choice {
    /// Index into the detections given.
    pub index: usize,
    /// The rule that chose it.
    pub reason: Reason,
}

/// Chooses the target among `dets` (those of `class` with score `>= min_score`) in a `width x
/// height` image; `sound_bearing_rad` is where the sound came from in the camera's frame, `last`
/// the lost target's last box.
///
/// ```
/// use spiketrack::detect::Detection;
/// use spiketrack::select::{choose, Reason, SelectConfig};
/// use spiketrack::control::PursuitConfig;
/// use spiketrack::BBox;
/// let d = |x: f64, s: f32| Detection { bbox: BBox::new(x, 100.0, 40.0, 120.0), score: s, class: 0 };
/// let dets = [d(20.0, 0.9), d(300.0, 0.7), d(560.0, 0.8)];
/// let (cfg, cam) = (SelectConfig::default(), PursuitConfig::default());
/// // no sound: the most confident near the centre
/// assert_eq!(choose(&dets, 0, 640, 480, None, None, &cfg, &cam).unwrap().index, 1);
/// // the sound came from the right (positive bearing): the right-hand person
/// let c = choose(&dets, 0, 640, 480, Some(0.45), None, &cfg, &cam).unwrap();
/// assert_eq!((c.index, c.reason), (2, Reason::Sound));
/// ```
#[allow(clippy::too_many_arguments)]
pub fn choose(
    dets: &[Detection],
    class: usize,
    width: usize,
    height: usize,
    sound_bearing_rad: Option<f64>,
    last: Option<&BBox>,
    cfg: &SelectConfig,
    camera: &PursuitConfig,
) -> Option<Choice> {
    let cands: Vec<(usize, &Detection, f64)> = dets
        .iter()
        .enumerate()
        .filter(|(_, d)| d.class == class && d.score.is_finite() && d.score >= cfg.min_score)
        .filter_map(|(i, d)| {
            geometry(&d.bbox, width, height, camera)
                .ok()
                .filter(|g| g.bearing_rad.is_finite())
                .map(|g| (i, d, g.bearing_rad))
        })
        .collect();
    let most_confident = |it: &mut dyn Iterator<Item = &(usize, &Detection, f64)>| {
        it.max_by(|a, b| a.1.score.total_cmp(&b.1.score))
            .map(|c| c.0)
    };
    if let Some(l) = last {
        let best = cands
            .iter()
            .map(|c| (c.0, c.1.bbox.iou(l)))
            .filter(|(_, o)| *o > 0.0)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((index, _)) = best {
            return Some(Choice {
                index,
                reason: Reason::LastBox,
            });
        }
    }
    if let Some(bs) = sound_bearing_rad.filter(|b| b.is_finite()) {
        let gate = cfg.bearing_gate_deg.to_radians();
        let best = cands
            .iter()
            .map(|c| (c.0, (c.2 - bs).abs()))
            .filter(|(_, e)| *e <= gate)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((index, _)) = best {
            return Some(Choice {
                index,
                reason: Reason::Sound,
            });
        }
    }
    let half = cfg.centre_fraction * width as f64 / 2.0;
    let centre = width as f64 / 2.0;
    let central = most_confident(&mut cands.iter().filter(|c| {
        let cx = c.1.bbox.x + c.1.bbox.w / 2.0;
        (cx - centre).abs() <= half
    }));
    if let Some(index) = central {
        return Some(Choice {
            index,
            reason: Reason::Centre,
        });
    }
    most_confident(&mut cands.iter()).map(|index| Choice {
        index,
        reason: Reason::Confidence,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d(x: f64, s: f32, class: usize) -> Detection {
        Detection {
            bbox: BBox::new(x, 100.0, 40.0, 120.0),
            score: s,
            class,
        }
    }

    #[test]
    fn class_and_score_filter_candidates() {
        let (cfg, cam) = (SelectConfig::default(), PursuitConfig::default());
        let dets = [d(300.0, 0.99, 2), d(20.0, 0.4, 0)];
        assert_eq!(choose(&dets, 0, 640, 480, None, None, &cfg, &cam), None);
        let dets = [d(300.0, 0.99, 2), d(20.0, 0.6, 0)];
        let c = choose(&dets, 0, 640, 480, None, None, &cfg, &cam).unwrap();
        assert_eq!((c.index, c.reason), (1, Reason::Confidence));
    }

    #[test]
    fn sound_outside_the_gate_falls_back_to_the_centre() {
        let (cfg, cam) = (SelectConfig::default(), PursuitConfig::default());
        let dets = [d(300.0, 0.6, 0), d(500.0, 0.9, 0)];
        // the sound is far left: nobody within 15 degrees
        let c = choose(&dets, 0, 640, 480, Some(-0.5), None, &cfg, &cam).unwrap();
        assert_eq!((c.index, c.reason), (0, Reason::Centre));
    }

    #[test]
    fn the_last_box_wins_when_it_overlaps() {
        let (cfg, cam) = (SelectConfig::default(), PursuitConfig::default());
        let dets = [d(300.0, 0.9, 0), d(100.0, 0.6, 0)];
        let last = BBox::new(110.0, 110.0, 40.0, 100.0);
        let c = choose(&dets, 0, 640, 480, Some(0.0), Some(&last), &cfg, &cam).unwrap();
        assert_eq!((c.index, c.reason), (1, Reason::LastBox));
    }

    #[test]
    fn bad_settings_are_refused() {
        for c in [
            SelectConfig {
                class: String::new(),
                ..Default::default()
            },
            SelectConfig {
                centre_fraction: 2.0,
                ..Default::default()
            },
            SelectConfig {
                give_up_frames: 0,
                ..Default::default()
            },
            SelectConfig {
                bearing_gate_deg: f64::NAN,
                ..Default::default()
            },
        ] {
            assert!(c.validate().is_err(), "{c:?}");
        }
    }
}
