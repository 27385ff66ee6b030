//! OTB one-pass evaluation (OPE): success and precision curves.
//!
//! For a sequence of `N` frames with predicted boxes `p_t` and ground truth `g_t`:
//! * success at threshold `θ` is `|{t : IoU(p_t, g_t) > θ}| / N` (strict), with
//!   `θ = i / 20, i = 0..=20`; its mean over the 21 thresholds is the AUC;
//! * precision at `d` pixels is `|{t : ‖c(p_t) − c(g_t)‖ ≤ d}| / N` for `d = 0..=50`, reported at 20 px;
//!   centres are pysot's `x + (w − 1) / 2`.
//!
//! IoU is the continuous one ([`BBox::iou`]); ground truth with `w ≤ 0` or `h ≤ 0` (or NaN) gives
//! IoU 0, so such frames fail every success threshold. All frames count, the first (init) frame
//! included, as in got10k's `ExperimentOTB` and pysot's toolkit; curves over several sequences are
//! the unweighted mean of the per-sequence curves. Cross-checked against got10k 0.1.3.
use crate::{BBox, Error, Result};
use serde::Serialize;

/// Number of IoU thresholds of the success curve (0, 0.05, ..., 1).
pub const SUCCESS_BINS: usize = 21;
/// Number of pixel thresholds of the precision curve (0, 1, ..., 50).
pub const PRECISION_BINS: usize = 51;

/// The `i`-th success threshold, computed as numpy's `linspace(0, 1, 21)` does.
pub fn success_threshold(i: usize) -> f64 {
    if i + 1 == SUCCESS_BINS {
        1.0
    } else {
        i as f64 * (1.0 / (SUCCESS_BINS - 1) as f64)
    }
}

/// Centre distance in pixels between two boxes.
///
/// ```
/// use spiketrack::{eval::otb::center_error, BBox};
/// assert_eq!(center_error(&BBox::new(0.0, 0.0, 4.0, 4.0), &BBox::new(3.0, 4.0, 4.0, 4.0)), 5.0);
/// ```
pub fn center_error(a: &BBox, b: &BBox) -> f64 {
    let (ax, ay) = a.center();
    let (bx, by) = b.center();
    ((ax - bx).powi(2) + (ay - by).powi(2)).sqrt()
}

/// One sequence's (or a mean over sequences') OPE curves and summary numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OtbScore {
    /// Success rate per IoU threshold ([`success_threshold`]).
    pub success: Vec<f64>,
    /// Precision per pixel threshold 0..=50.
    pub precision: Vec<f64>,
    /// Area under the success curve: the mean of `success`.
    pub auc: f64,
    /// Precision at 20 px.
    pub precision_20: f64,
    /// Success rate at IoU 0.5.
    pub success_50: f64,
    /// Frames scored.
    pub frames: usize,
}

impl OtbScore {
    fn from_curves(success: Vec<f64>, precision: Vec<f64>, frames: usize) -> OtbScore {
        let auc = success.iter().sum::<f64>() / success.len() as f64;
        OtbScore {
            auc,
            precision_20: precision[20],
            success_50: success[SUCCESS_BINS / 2],
            success,
            precision,
            frames,
        }
    }
}

/// Scores one sequence: `pred[t]` against `gt[t]` for every frame.
///
/// ```
/// use spiketrack::{eval::otb::score_sequence, BBox};
/// let gt = [BBox::new(0.0, 0.0, 10.0, 10.0); 2];
/// let pred = [gt[0], BBox::new(5.0, 0.0, 10.0, 10.0)];
/// let s = score_sequence(&pred, &gt).unwrap();
/// // IoU 1 and 1/3: both frames pass θ = 0.3, one passes θ = 0.35
/// assert_eq!((s.success[6], s.success[7]), (1.0, 0.5));
/// assert_eq!(s.precision[5], 1.0);
/// ```
pub fn score_sequence(pred: &[BBox], gt: &[BBox]) -> Result<OtbScore> {
    if pred.len() != gt.len() {
        return Err(Error::Eval(format!(
            "{} predicted boxes for {} ground-truth boxes",
            pred.len(),
            gt.len()
        )));
    }
    if gt.is_empty() {
        return Err(Error::Eval("no frames to score".into()));
    }
    let mut success = vec![0.0; SUCCESS_BINS];
    let mut precision = vec![0.0; PRECISION_BINS];
    for (p, g) in pred.iter().zip(gt) {
        let iou = p.iou(g);
        let ce = center_error(p, g);
        for (i, s) in success.iter_mut().enumerate() {
            if iou > success_threshold(i) {
                *s += 1.0;
            }
        }
        for (d, s) in precision.iter_mut().enumerate() {
            if ce <= d as f64 {
                *s += 1.0;
            }
        }
    }
    let n = gt.len() as f64;
    success.iter_mut().for_each(|s| *s /= n);
    precision.iter_mut().for_each(|s| *s /= n);
    Ok(OtbScore::from_curves(success, precision, gt.len()))
}

/// The mean of per-sequence scores (each sequence weighs the same).
pub fn mean(scores: &[OtbScore]) -> Result<OtbScore> {
    if scores.is_empty() {
        return Err(Error::Eval("no sequences to average".into()));
    }
    let n = scores.len() as f64;
    let avg = |f: &dyn Fn(&OtbScore) -> &Vec<f64>, len: usize| -> Vec<f64> {
        (0..len)
            .map(|i| scores.iter().map(|s| f(s)[i]).sum::<f64>() / n)
            .collect()
    };
    let success = avg(&|s| &s.success, SUCCESS_BINS);
    let precision = avg(&|s| &s.precision, PRECISION_BINS);
    let frames = scores.iter().map(|s| s.frames).sum();
    Ok(OtbScore::from_curves(success, precision, frames))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_track_scores_one_except_at_iou_one() {
        let gt = vec![BBox::new(1.0, 2.0, 30.0, 40.0); 5];
        let s = score_sequence(&gt, &gt).unwrap();
        assert!(s.success[..20].iter().all(|&v| v == 1.0));
        assert_eq!(s.success[20], 0.0, "IoU > 1 never holds");
        assert_eq!(s.auc, 20.0 / 21.0);
        assert_eq!(s.precision_20, 1.0);
    }

    #[test]
    fn invalid_ground_truth_fails_success() {
        let gt = [
            BBox::new(0.0, 0.0, 0.0, 10.0),
            BBox::new(f64::NAN, 0.0, 5.0, 5.0),
        ];
        let pred = [
            BBox::new(0.0, 0.0, 5.0, 10.0),
            BBox::new(0.0, 0.0, 5.0, 5.0),
        ];
        let s = score_sequence(&pred, &gt).unwrap();
        assert_eq!(s.success[0], 0.0);
        assert_eq!(s.precision[50], 0.5, "the NaN frame fails precision too");
    }

    #[test]
    fn length_mismatch_is_an_error() {
        let b = BBox::new(0.0, 0.0, 1.0, 1.0);
        assert!(matches!(score_sequence(&[b], &[b, b]), Err(Error::Eval(_))));
        assert!(matches!(mean(&[]), Err(Error::Eval(_))));
    }

    #[test]
    fn thresholds_match_numpy_linspace() {
        // numpy.linspace(0, 1, 21)[3] == 0.15000000000000002
        assert_eq!(success_threshold(3), 0.15000000000000002);
        assert_eq!(success_threshold(20), 1.0);
    }
}
