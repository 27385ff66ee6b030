//! The paper's robot metric: `Accuracy = TP / (TP + FP + FN)` over the frames of a sequence.
//!
//! Per frame, with the target *present* when its ground-truth box is finite with `w > 0` and
//! `h > 0`, and the tracker *reporting* when its box is finite with `w > 0` and `h > 0`:
//! * TP: present, reported, and `IoU >= 0.5`;
//! * FP: reported, and either absent or `IoU < 0.5` (a box on the wrong place);
//! * FN: present and not reported;
//! * absent and not reported is a true negative and counts in none of the three.
//!
//! A wrong box counts once, as FP (the tracker followed something else), so on a sequence where the
//! target is always present and a box always reported, the accuracy is the fraction of frames with
//! `IoU >= 0.5` (OTB's success at 0.5 counts `IoU > 0.5`, strictly). Every frame counts, the
//! first included, as in OTB's one-pass evaluation.
use crate::{BBox, Error, Result};
use serde::Serialize;

/// IoU at or above which a reported box is a true positive.
pub const IOU_THRESHOLD: f64 = 0.5;

/// The counts and accuracy of one sequence, or their sums over several.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RobotAccuracy {
    /// True positives.
    pub tp: u64,
    /// False positives.
    pub fp: u64,
    /// False negatives.
    pub fn_: u64,
    /// `TP / (TP + FP + FN)` (NaN when all three are 0).
    pub accuracy: f64,
}

fn valid(b: &BBox) -> bool {
    [b.x, b.y, b.w, b.h].iter().all(|v| v.is_finite()) && b.w > 0.0 && b.h > 0.0
}

impl RobotAccuracy {
    fn from_counts(tp: u64, fp: u64, fn_: u64) -> Self {
        let n = tp + fp + fn_;
        RobotAccuracy {
            tp,
            fp,
            fn_,
            accuracy: if n == 0 {
                f64::NAN
            } else {
                tp as f64 / n as f64
            },
        }
    }

    /// Scores `pred` against `gt` frame by frame (the same length).
    ///
    /// ```
    /// use spiketrack::eval::robot::RobotAccuracy;
    /// use spiketrack::BBox;
    /// let gt = [BBox::new(0.0, 0.0, 10.0, 10.0), BBox::new(0.0, 0.0, 10.0, 10.0), BBox::new(f64::NAN, 0.0, 0.0, 0.0)];
    /// let pred = [BBox::new(1.0, 0.0, 10.0, 10.0), BBox::new(0.0, 0.0, 0.0, 0.0), BBox::new(5.0, 5.0, 4.0, 4.0)];
    /// let a = RobotAccuracy::sequence(&pred, &gt).unwrap();
    /// // a hit, a miss (no box) and a box on an absent target
    /// assert_eq!((a.tp, a.fp, a.fn_), (1, 1, 1));
    /// assert!((a.accuracy - 1.0 / 3.0).abs() < 1e-12);
    /// ```
    pub fn sequence(pred: &[BBox], gt: &[BBox]) -> Result<Self> {
        if pred.len() != gt.len() {
            return Err(Error::Eval(format!(
                "{} predicted boxes for {} ground-truth frames",
                pred.len(),
                gt.len()
            )));
        }
        let (mut tp, mut fp, mut fn_) = (0, 0, 0);
        for (p, g) in pred.iter().zip(gt) {
            match (valid(p), valid(g)) {
                (true, true) if p.iou(g) >= IOU_THRESHOLD => tp += 1,
                (true, _) => fp += 1,
                (false, true) => fn_ += 1,
                (false, false) => {}
            }
        }
        Ok(Self::from_counts(tp, fp, fn_))
    }

    /// The counts of several sequences summed (the accuracy of all their frames together).
    pub fn total(all: &[RobotAccuracy]) -> Self {
        let s = |f: fn(&RobotAccuracy) -> u64| all.iter().map(f).sum();
        Self::from_counts(s(|a| a.tp), s(|a| a.fp), s(|a| a.fn_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_exactly_one_half_is_a_hit_and_lengths_must_match() {
        let g = BBox::new(0.0, 0.0, 10.0, 10.0);
        // IoU = 50 / (100 + 100 - 50) = 1/3: below
        let off = BBox::new(5.0, 0.0, 10.0, 10.0);
        // IoU = 50 / 100 = 0.5: a hit
        let half = BBox::new(0.0, 0.0, 5.0, 10.0);
        let a = RobotAccuracy::sequence(&[off, half], &[g, g]).unwrap();
        assert_eq!((a.tp, a.fp, a.fn_), (1, 1, 0));
        assert!(RobotAccuracy::sequence(&[g], &[g, g]).is_err());
        let t = RobotAccuracy::total(&[a, a]);
        assert_eq!((t.tp, t.fp), (2, 2));
        assert!(RobotAccuracy::total(&[]).accuracy.is_nan());
    }
}
