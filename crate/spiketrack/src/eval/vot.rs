//! VOT's supervised (reset) experiment: the protocol, accuracy, robustness and EAO.
//!
//! Protocol ([`Supervisor`]): initialise on the ground truth (entry `1`), track; a frame whose
//! [`vot_overlap`] with the ground truth is `<= failure_overlap` (0) is a failure (`2`); tracking
//! restarts `skip_initialize` (5) frames later, the frames in between being unknown (`0`).
//!
//! * Accuracy: the mean overlap over frames that are neither unknown nor failures, leaving out the
//!   `burnin` (10) frames that start at each initialisation.
//! * Robustness: the number of failures (also given per 100 frames).
//! * EAO: a run is cut into fragments, from each initialisation to the next failure (failed
//!   fragments) and from the last initialisation to the end (a successful one). For lengths
//!   `L = 1, 2, ...` the expected average overlap is `Φ(L) = Σ_f m_f(L) φ_f(L) / Σ_f m_f(L)`, where
//!   `φ_f(L)` is the mean of fragment `f`'s overlaps over its frames `1..L` (frame 0, the
//!   initialisation, is left out; `φ_f(0)` is frame 0's overlap), failed fragments are padded with
//!   zeros and always counted (`m_f = 1`), and successful ones count only up to their length. EAO is
//!   the mean of `Φ` over `[low, high]` (VOT2017/18: `[100, 356]`); sequences shorter than `high`
//!   give an illustrative EAO only.
//!
//! These follow vot-toolkit 0.9's `vot.analysis.supervised` and are cross-checked against it.
use super::region::{vot_overlap, Region};
use crate::{Error, Result};
use serde::Serialize;

/// One frame of a VOT result file.
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    /// `1`: the tracker was (re)initialised on this frame.
    Init,
    /// `2`: the tracker failed on this frame.
    Failure,
    /// `0`: no result (frames skipped after a failure).
    Unknown,
    /// A tracked region.
    Region(Region),
}

impl Entry {
    /// The region, if this entry has one.
    pub fn region(&self) -> Option<&Region> {
        match self {
            Entry::Region(r) => Some(r),
            _ => None,
        }
    }
}

/// Settings of the supervised experiment (VOT2018's defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SupervisedConfig {
    /// Frames from a failure to the re-initialisation.
    pub skip_initialize: usize,
    /// A frame fails when its overlap is at most this.
    pub failure_overlap: f64,
    /// Frames after each initialisation left out of accuracy.
    pub burnin: usize,
    /// EAO interval, first length.
    pub eao_low: usize,
    /// EAO interval, last length (inclusive).
    pub eao_high: usize,
}

impl Default for SupervisedConfig {
    fn default() -> Self {
        SupervisedConfig {
            skip_initialize: 5,
            failure_overlap: 0.0,
            burnin: 10,
            eao_low: 100,
            eao_high: 356,
        }
    }
}

/// What the runner must do next in a supervised run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Initialise the tracker on the ground truth of this frame.
    Init(usize),
    /// Track this frame and report the result with [`Supervisor::tracked`].
    Track(usize),
    /// The sequence is finished.
    Done,
}

/// The supervised protocol as explicit state: the runner asks [`Supervisor::step`], does it, and
/// reports back.
///
/// ```
/// use spiketrack::eval::vot::{Entry, Step, Supervisor, SupervisedConfig};
/// let mut s = Supervisor::new(8, SupervisedConfig::default());
/// assert_eq!(s.step(), Step::Init(0));
/// s.initialised();
/// assert_eq!(s.step(), Step::Track(1));
/// s.tracked(None, 0.0); // overlap 0: a failure, restart 5 frames later
/// assert_eq!(s.step(), Step::Init(6));
/// s.initialised();
/// s.tracked(None, 0.0);
/// assert_eq!(s.step(), Step::Done);
/// let e = s.into_entries();
/// assert_eq!((&e[1], &e[2], &e[6], &e[7]), (&Entry::Failure, &Entry::Unknown, &Entry::Init, &Entry::Failure));
/// ```
#[derive(Debug, Clone)]
pub struct Supervisor {
    entries: Vec<Entry>,
    next: usize,
    tracking: bool,
    config: SupervisedConfig,
}

impl Supervisor {
    /// A run over `frames` frames.
    pub fn new(frames: usize, config: SupervisedConfig) -> Supervisor {
        Supervisor {
            entries: vec![Entry::Unknown; frames],
            next: 0,
            tracking: false,
            config,
        }
    }

    /// The next thing to do.
    pub fn step(&self) -> Step {
        if self.next >= self.entries.len() {
            Step::Done
        } else if self.tracking {
            Step::Track(self.next)
        } else {
            Step::Init(self.next)
        }
    }

    /// Records the initialisation asked for by [`Step::Init`].
    pub fn initialised(&mut self) {
        if let Some(e) = self.entries.get_mut(self.next) {
            *e = Entry::Init;
            self.next += 1;
            self.tracking = true;
        }
    }

    /// Records the result of [`Step::Track`]: `region` (None when the tracker gave none) and its
    /// [`vot_overlap`] with the ground truth. Returns whether the frame failed.
    pub fn tracked(&mut self, region: Option<Region>, overlap: f64) -> bool {
        let failed = region.is_none() || overlap <= self.config.failure_overlap;
        if let Some(e) = self.entries.get_mut(self.next) {
            match region.filter(|_| !failed) {
                Some(r) => {
                    *e = Entry::Region(r);
                    self.next += 1;
                }
                None => {
                    *e = Entry::Failure;
                    self.next += self.config.skip_initialize.max(1);
                    self.tracking = false;
                }
            }
        }
        failed
    }

    /// The trajectory so far (unvisited frames are [`Entry::Unknown`]).
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// The finished trajectory.
    pub fn into_entries(self) -> Vec<Entry> {
        self.entries
    }
}

/// Per-frame overlaps of a trajectory with the ground truth (special entries overlap as empty
/// regions), clipped to `bounds = (width, height)` when given.
pub fn overlaps(traj: &[Entry], gt: &[Region], bounds: Option<(usize, usize)>) -> Result<Vec<f64>> {
    if traj.len() != gt.len() {
        return Err(Error::Eval(format!(
            "trajectory has {} frames, ground truth {}",
            traj.len(),
            gt.len()
        )));
    }
    Ok(traj
        .iter()
        .zip(gt)
        .map(|(e, g)| vot_overlap(e.region(), Some(g), bounds))
        .collect())
}

/// Accuracy of one trajectory: the mean overlap and the number of frames it averages.
pub fn accuracy(traj: &[Entry], overlaps: &[f64], burnin: usize) -> (f64, usize) {
    let mut keep = vec![true; traj.len()];
    for (i, e) in traj.iter().enumerate() {
        match e {
            Entry::Unknown | Entry::Failure => keep[i] = false,
            Entry::Init => keep[i..(i + burnin).min(traj.len())].fill(false),
            Entry::Region(_) => {}
        }
    }
    let (sum, n) = keep
        .iter()
        .zip(overlaps)
        .filter(|(k, _)| **k)
        .fold((0.0, 0usize), |(s, n), (_, o)| (s + o, n + 1));
    if n == 0 {
        (0.0, 0)
    } else {
        (sum / n as f64, n)
    }
}

/// Number of failures in a trajectory.
pub fn failures(traj: &[Entry]) -> usize {
    traj.iter().filter(|e| **e == Entry::Failure).count()
}

/// An EAO fragment: overlaps from an initialisation on, and whether it ran to the end.
#[derive(Debug, Clone, PartialEq)]
pub struct Fragment {
    /// Overlaps from the initialisation frame (inclusive).
    pub overlaps: Vec<f64>,
    /// True when the fragment reached the end of the sequence without failing.
    pub success: bool,
}

/// Cuts a trajectory into EAO fragments.
pub fn fragments(traj: &[Entry], overlaps: &[f64]) -> Vec<Fragment> {
    let fails: Vec<usize> = (0..traj.len())
        .filter(|&i| traj[i] == Entry::Failure)
        .collect();
    let inits: Vec<usize> = (0..traj.len())
        .filter(|&i| traj[i] == Entry::Init)
        .collect();
    let slice = |a: usize, b: usize| overlaps[a.min(b)..b].to_vec();
    if fails.is_empty() {
        return vec![Fragment {
            overlaps: overlaps.to_vec(),
            success: true,
        }];
    }
    let mut out: Vec<Fragment> = fails
        .iter()
        .zip(&inits)
        .map(|(&f, &i)| Fragment {
            overlaps: slice(i, f),
            success: false,
        })
        .collect();
    if inits.len() > fails.len() {
        if let Some(&last) = inits.last() {
            out.push(Fragment {
                overlaps: slice(last, overlaps.len()),
                success: true,
            });
        }
    }
    out
}

/// The expected-average-overlap curve `Φ(L)` for `L = 0 .. max fragment length`.
pub fn eao_curve(frags: &[Fragment]) -> Vec<f64> {
    let len = frags.iter().map(|f| f.overlaps.len()).max().unwrap_or(0);
    let mut num = vec![0.0; len];
    let mut den = vec![0.0; len];
    for f in frags {
        let mut sum = 0.0;
        for l in 0..len {
            let o = f.overlaps.get(l).copied().unwrap_or(0.0);
            let phi = if l == 0 {
                o
            } else {
                sum += o;
                sum / l as f64
            };
            if !f.success || l < f.overlaps.len() {
                num[l] += phi;
                den[l] += 1.0;
            }
        }
    }
    num.iter().zip(&den).map(|(n, d)| n / d).collect()
}

/// EAO: the mean of `curve` over `[low, high]` (clipped to the curve), and whether the curve
/// covered the whole interval (otherwise the value is illustrative). NaN when `low` is past the
/// curve's end.
pub fn eao(curve: &[f64], low: usize, high: usize) -> (f64, bool) {
    let end = (high + 1).min(curve.len());
    let part = curve.get(low..end).unwrap_or(&[]);
    let v = if part.is_empty() {
        f64::NAN
    } else {
        part.iter().sum::<f64>() / part.len() as f64
    };
    (v, curve.len() > high)
}

/// Accuracy-robustness summary of one sequence or a set of them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VotScore {
    /// Mean overlap (see [`accuracy`]); over several sequences, weighted by their lengths.
    pub accuracy: f64,
    /// Failures (summed over sequences).
    pub failures: usize,
    /// Frames.
    pub frames: usize,
    /// Failures per 100 frames.
    pub failures_per_100: f64,
}

impl VotScore {
    /// Scores one trajectory.
    pub fn sequence(traj: &[Entry], overlaps: &[f64], burnin: usize) -> VotScore {
        let f = failures(traj);
        VotScore {
            accuracy: accuracy(traj, overlaps, burnin).0,
            failures: f,
            frames: traj.len(),
            failures_per_100: 100.0 * f as f64 / traj.len().max(1) as f64,
        }
    }

    /// Combines sequences as vot-toolkit's `AverageAccuracyRobustness` does: accuracy weighted by
    /// sequence length.
    pub fn mean(scores: &[VotScore]) -> VotScore {
        let frames: usize = scores.iter().map(|s| s.frames).sum();
        let failures: usize = scores.iter().map(|s| s.failures).sum();
        let acc = scores
            .iter()
            .map(|s| s.accuracy * s.frames as f64)
            .sum::<f64>()
            / frames.max(1) as f64;
        VotScore {
            accuracy: acc,
            failures,
            frames,
            failures_per_100: 100.0 * failures as f64 / frames.max(1) as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BBox;

    fn r() -> Entry {
        Entry::Region(Region::Rect(BBox::new(0.0, 0.0, 1.0, 1.0)))
    }

    #[test]
    fn accuracy_skips_burn_in_failures_and_unknowns() {
        let traj = [Entry::Init, r(), r(), Entry::Failure, Entry::Unknown, r()];
        let ov = [0.0, 0.9, 0.5, 0.0, 0.0, 0.7];
        assert_eq!(accuracy(&traj, &ov, 2), ((0.5 + 0.7) / 2.0, 2));
        assert_eq!(accuracy(&traj, &ov, 10), (0.0, 0));
    }

    #[test]
    fn fragments_and_curve_by_hand() {
        let traj = [
            Entry::Init,
            r(),
            Entry::Failure,
            Entry::Unknown,
            Entry::Init,
            r(),
            r(),
        ];
        let ov = [0.0, 0.8, 0.0, 0.0, 0.0, 0.6, 0.4];
        let f = fragments(&traj, &ov);
        assert_eq!(f.len(), 2);
        assert_eq!(
            (f[0].overlaps.clone(), f[0].success),
            (vec![0.0, 0.8], false)
        );
        assert_eq!(
            (f[1].overlaps.clone(), f[1].success),
            (vec![0.0, 0.6, 0.4], true)
        );
        let c = eao_curve(&f);
        // L=1: (0.8 + 0.6)/2; L=2: failed (0.8+0)/2 and successful (0.6+0.4)/2
        assert_eq!(c.len(), 3);
        assert!((c[1] - 0.7).abs() < 1e-12);
        assert!((c[2] - 0.45).abs() < 1e-12);
        assert_eq!(eao(&c, 1, 2), ((c[1] + c[2]) / 2.0, true));
        assert_eq!(eao(&c, 1, 3), ((c[1] + c[2]) / 2.0, false));
        assert!(eao(&c, 5, 9).0.is_nan());
    }

    #[test]
    fn supervisor_never_writes_past_the_end() {
        let mut s = Supervisor::new(3, SupervisedConfig::default());
        s.initialised();
        assert!(s.tracked(None, 0.0));
        assert_eq!(s.step(), Step::Done);
        s.initialised();
        s.tracked(None, 0.5);
        assert_eq!(s.into_entries().len(), 3);
    }
}
