//! Wake events: one per sound event the detector ([`super::vad`]) takes as speech, with the
//! direction pooled over the event.
//!
//! Pooling: the steered responses of the event's voiced frames are averaged with weights,
//! `S_event(theta) = sum_f w_f S_f(theta) / sum_f w_f`; the wake's azimuth is the peak of `S_event`
//! (refined between grid points) and its confidence the peak's value, in `[0, 1]`: 1 when every
//! voiced frame saw one clean plane wave from that direction, near 0 for diffuse sound. A frame's
//! weight grows with its level above the floor, `w_f = min(1, (L_f - F - offset_db) / 10 dB) + 0.1`,
//! so the loud, early part of each syllable, where the direct sound dominates its echoes, counts most;
//! the map itself is pooled with `w_f keep_f` ([`Pool::add_direct`]), `keep_f` the frame's share of
//! power that is not an echo (the listener's precedence weighting), `S_event(theta) = sum_f w_f
//! keep_f S_f(theta) / sum_f w_f keep_f`, while the noise and line shares are pooled with `w_f`.
use super::srp_phat::AzimuthGrid;

/// A wake: a sound event taken as speech, where it came from and when.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Wake {
    /// Direction of the sound, degrees counter-clockwise from the array's +x axis, in `[-180, 180)`.
    pub azimuth_deg: f64,
    /// Pooled steered response at that azimuth, `[0, 1]`.
    pub confidence: f32,
    /// Start of the event's first frame, seconds from the start of the stream.
    pub start_s: f64,
    /// End of its last voiced frame, seconds.
    pub end_s: f64,
    /// When the listener decided (the end of the frame that closed the event): `decided_s - end_s`
    /// is the hangover plus the frame step, the delay a robot waits before turning.
    pub decided_s: f64,
    /// Voiced frames pooled.
    pub frames: u32,
    /// Pieces (detector events split by pauses) the utterance joined ([`super::utterance`]).
    pub pieces: u32,
    /// Pooled share of the band's weight the noise mask took ([`super::noise`]), `[0, 1]`.
    pub noise_share: f32,
}

/// The running pooled response of one event.
#[derive(Debug, Clone, Default)]
pub struct Pool {
    sum: Vec<f32>,
    weight: f32,
    /// The maps' own weight, `sum_f w_f keep_f` ([`Pool::add_direct`]).
    dir_weight: f32,
    frames: u32,
    noise: f32,
    lines: f32,
}

impl Pool {
    /// Forgets everything.
    pub fn clear(&mut self) {
        self.sum.iter_mut().for_each(|v| *v = 0.0);
        self.weight = 0.0;
        self.dir_weight = 0.0;
        self.frames = 0;
        self.noise = 0.0;
        self.lines = 0.0;
    }

    /// Adds a frame's map with weight `w` (ignored unless finite and positive).
    ///
    /// ```
    /// use spiketrack::audio::wake::Pool;
    /// use spiketrack::audio::srp_phat::AzimuthGrid;
    /// let g = AzimuthGrid { start_deg: 0.0, step_deg: 90.0, len: 4, circular: true };
    /// let mut p = Pool::default();
    /// p.add(&[0.0, 1.0, 0.0, 0.0], 1.0);
    /// p.add(&[0.0, 0.0, 0.8, 0.0], 3.0);
    /// let (az, conf) = p.peak(&g).unwrap();
    /// assert!(az > 90.0 && az < 180.0 && (conf - 0.6).abs() < 1e-6);
    /// ```
    pub fn add(&mut self, map: &[f32], w: f32) {
        self.add_masked(map, w, 0.0);
    }

    /// [`Pool::add`] for a frame whose noise mask took `share` of its weight (pooled with `w`).
    pub fn add_masked(&mut self, map: &[f32], w: f32, share: f32) {
        self.add_direct(map, w, 1.0, share);
    }

    /// [`Pool::add_masked`] for a frame whose map holds only `keep` (`[0, 1]`) of its weight (the
    /// precedence weighting kept that share of its bins' weight: the rest was echoes): the map is
    /// pooled with `w keep`, `S = sum_f w_f keep_f S_f / sum_f w_f keep_f`, while the frame counts
    /// with `w` for the noise and line shares.
    ///
    /// ```
    /// use spiketrack::audio::wake::Pool;
    /// use spiketrack::audio::srp_phat::AzimuthGrid;
    /// let g = AzimuthGrid { start_deg: 0.0, step_deg: 90.0, len: 4, circular: true };
    /// let mut p = Pool::default();
    /// p.add_direct(&[0.0, 1.0, 0.0, 0.0], 1.0, 1.0, 0.0); // an onset from 90 degrees
    /// p.add_direct(&[0.0, 0.0, 0.9, 0.0], 1.0, 0.2, 0.0); // its echo, mostly from 180
    /// assert!((p.peak(&g).unwrap().0 - 90.0).abs() < 45.0);
    /// assert_eq!(p.frames(), 2);
    /// ```
    pub fn add_direct(&mut self, map: &[f32], w: f32, keep: f32, share: f32) {
        if !(w.is_finite() && w > 0.0) {
            return;
        }
        let keep = if keep.is_finite() {
            keep.clamp(0.0, 1.0)
        } else {
            0.0
        };
        if self.sum.len() != map.len() {
            self.sum = vec![0.0; map.len()];
        }
        if keep > 0.0 {
            for (s, v) in self.sum.iter_mut().zip(map) {
                if v.is_finite() {
                    *s += w * keep * v;
                }
            }
        }
        self.weight += w;
        self.dir_weight += w * keep;
        self.frames += 1;
        if share.is_finite() {
            self.noise += w * share.clamp(0.0, 1.0);
        }
    }

    /// Adds a frame's line share (the share of its power above the noise in its strongest bins,
    /// [`line_share`]) with the weight `w` its map was pooled with.
    pub fn add_lines(&mut self, share: f32, w: f32) {
        if w.is_finite() && w > 0.0 && share.is_finite() {
            self.lines += w * share.clamp(0.0, 1.0);
        }
    }

    /// The pooled line share, `[0, 1]` (0 with nothing added).
    pub fn line_share(&self) -> f32 {
        if self.weight > 0.0 {
            (self.lines / self.weight).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    /// Adds another pool: `S = (sum_a + sum_b) / (W_a + W_b)`.
    pub fn absorb(&mut self, other: &Pool) {
        if other.weight <= 0.0 {
            return;
        }
        if self.sum.len() != other.sum.len() {
            if self.weight > 0.0 {
                return;
            }
            self.sum = vec![0.0; other.sum.len()];
        }
        for (s, v) in self.sum.iter_mut().zip(&other.sum) {
            *s += v;
        }
        self.weight += other.weight;
        self.dir_weight += other.dir_weight;
        self.frames += other.frames;
        self.noise += other.noise;
        self.lines += other.lines;
    }

    /// The pooled map's value at grid index `i`.
    pub fn value(&self, i: usize) -> Option<f32> {
        if self.dir_weight <= 0.0 {
            return None;
        }
        self.sum.get(i).map(|s| s / self.dir_weight)
    }

    /// The pooled noise share (weighted by the frames' weights), `[0, 1]`.
    pub fn noise_share(&self) -> f32 {
        if self.weight > 0.0 {
            (self.noise / self.weight).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    /// The pooled map's best grid index and its value; `None` with nothing added.
    pub fn best(&self) -> Option<(usize, f32)> {
        if self.dir_weight <= 0.0 {
            return None;
        }
        self.sum
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, v)| (i, v / self.dir_weight))
    }

    /// Frames added.
    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// The pooled peak `(azimuth, confidence)`; `None` with nothing added.
    pub fn peak(&self, grid: &AzimuthGrid) -> Option<(f64, f32)> {
        if self.dir_weight <= 0.0 {
            return None;
        }
        let mean: Vec<f32> = self.sum.iter().map(|s| s / self.dir_weight).collect();
        grid.peak(&mean).map(|(a, v)| (a, v.clamp(0.0, 1.0)))
    }
}

/// The share of a frame's power above the noise that lies in its `top` strongest bins:
/// `sum_{k in top} Q_k / sum_k Q_k`, `Q_k = max(0, P_k - N_k)` (`power` `P`, `noise` `N`, per bin;
/// `scratch` a reused buffer). Music's notes (a fundamental and a few harmonics) put nearly all of
/// it into a few lines; speech spreads it over many harmonics, formants and consonants (on the
/// tuning set, seed 2, 32 ms frames 6 dB or more above the noise, 16 of 206 bins: speech 0.6-0.9,
/// median 0.76; notes 0.84-0.98, median 0.94). 0 when nothing is above the noise.
///
/// ```
/// use spiketrack::audio::wake::line_share;
/// let mut s = Vec::new();
/// let tone = [0.0, 9.0, 1.0, 0.0, 0.0, 0.0];
/// assert!((line_share(&tone, &[0.0; 6], 1, &mut s) - 0.9).abs() < 1e-6);
/// assert_eq!(line_share(&[1.0; 6], &[1.0; 6], 1, &mut s), 0.0);
/// ```
pub fn line_share(power: &[f32], noise: &[f32], top: usize, scratch: &mut Vec<f32>) -> f32 {
    scratch.clear();
    scratch.extend(
        power
            .iter()
            .zip(noise)
            .map(|(p, n)| (p - n).max(0.0))
            .filter(|q| q.is_finite()),
    );
    let total: f32 = scratch.iter().sum();
    if !(total > 0.0 && total.is_finite()) || top == 0 {
        return 0.0;
    }
    let k = top.min(scratch.len());
    if k < scratch.len() {
        scratch.select_nth_unstable_by(k - 1, |a, b| b.total_cmp(a));
    }
    (scratch[..k].iter().sum::<f32>() / total).clamp(0.0, 1.0)
}

/// The weight of a frame `above_db` over the floor with the detector's `offset_db` (module doc).
///
/// ```
/// assert_eq!(spiketrack::audio::wake::frame_weight(25.0, 5.0), 1.1);
/// ```
pub fn frame_weight(above_db: f64, offset_db: f64) -> f32 {
    (((above_db - offset_db) / 10.0).clamp(0.0, 1.0) + 0.1) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The plain twin of [`line_share`]: a full sort.
    fn line_share_sorted(power: &[f32], noise: &[f32], top: usize) -> f32 {
        let mut q: Vec<f32> = power
            .iter()
            .zip(noise)
            .map(|(p, n)| (p - n).max(0.0))
            .collect();
        let total: f32 = q.iter().sum();
        if total <= 0.0 || top == 0 {
            return 0.0;
        }
        q.sort_by(|a, b| b.total_cmp(a));
        q.iter().take(top).sum::<f32>() / total
    }

    proptest! {
        #[test]
        fn line_share_agrees_with_a_full_sort(
            p in proptest::collection::vec(0.0f32..10.0, 1..300),
            n in 0.0f32..2.0,
            top in 0usize..40,
        ) {
            let noise = vec![n; p.len()];
            let mut s = Vec::new();
            let fast = line_share(&p, &noise, top, &mut s);
            let plain = line_share_sorted(&p, &noise, top);
            prop_assert!((fast - plain.min(1.0)).abs() < 1e-4, "{} {}", fast, plain);
        }
    }

    #[test]
    fn pooled_line_share_and_bad_input() {
        let mut p = Pool::default();
        p.add(&[0.5, 0.2], 1.0);
        p.add_lines(0.9, 1.0);
        p.add(&[0.5, 0.2], 3.0);
        p.add_lines(0.5, 3.0);
        assert!((p.line_share() - 0.6).abs() < 1e-6);
        p.add_lines(f32::NAN, 1.0);
        p.add_lines(0.5, f32::INFINITY);
        assert!((p.line_share() - 0.6).abs() < 1e-6);
        let mut q = Pool::default();
        q.absorb(&p);
        assert!((q.line_share() - 0.6).abs() < 1e-6);
        p.clear();
        assert_eq!(p.line_share(), 0.0);
        let mut s = Vec::new();
        assert_eq!(line_share(&[f32::NAN, 1.0], &[0.0, 0.0], 1, &mut s), 1.0);
        assert_eq!(line_share(&[], &[], 3, &mut s), 0.0);
    }
}
