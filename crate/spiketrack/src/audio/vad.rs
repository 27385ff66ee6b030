//! Voice-activity detection on the band level of each frame, with an adaptive noise floor.
//!
//! Per frame the detector gets the level `L` (dB) of the speech band and keeps a noise floor `F`,
//! a running quantile of the level outside sound events: each frame `F` moves toward `L` by at most
//! `floor_up_db_s x hop` when `L > F` and `floor_down_db_s x hop` when `L < F` (and by `L - F` if
//! that is less). At equilibrium `P(L < F) up = P(L > F) down`, so `F` sits at the
//! `up / (up + down)` quantile of the noise's level: with the defaults (3 and 3 dB/s) its median. A
//! median, not a minimum, because babble (other talkers) swings by several dB from frame to frame: a
//! floor at its troughs would hear every crest as voice. The floor is frozen during an event.
//!
//! Rules, with the defaults of [`VadConfig`] and why:
//! * **warm-up** (`warmup_s` 0.25 s): the first frames only set the floor, to the median of their
//!   levels (a stream may start with a few frames of digital silence or with a burst); no event
//!   starts.
//! * **onset**: a frame at `L >= F + onset` starts a candidate; it becomes an event when `onset_s`
//!   (48 ms, 3 hops) of consecutive frames are that loud, else it is dropped (clicks, knocks). The
//!   onset follows the noise: `onset = clamp(spread_gain S, onset_min_db, onset_db)` (10 S within
//!   4.5-7.5 dB), with `S` the mean depth of the level below the floor, `E[F - L | L < F]`, an
//!   exponential mean over the frames below the floor (time constant 0.5 s when it grows, 4 s when
//!   it shrinks: a noise turning unsteady raises the onset at once), set at the end of the warm-up
//!   from its frames. Speech only adds power, so the frames below the floor are the noise's own:
//!   a steady noise (white, a band-limited hiss: `S` 0.2-0.5 dB on the tuning sets) lets a talker
//!   5 dB above it be heard (a directional noise 5 dB below the speech raises the floor to it:
//!   a fixed 9 dB onset heard a quarter of those utterances); music and babble (`S` 1-7 dB) keep
//!   the cap, whose 7.5 dB (from 9) woke 89 and 81 % of the utterances 5 dB over such noise on
//!   the tuning sets (seeds 2, 3) against 78 and 75 %, with no wake in 16 minutes of each noise
//!   alone (seed 12); 6.5 dB let the noise wake twice.
//! * **voiced** while `L >= F + offset` (`offset = offset_db onset / onset_db`, 5 dB at the cap:
//!   hysteresis below the onset, so the quieter ends of words stay in the event).
//! * **hangover** (`hangover_s` 96 ms): the event ends once that long has passed without a voiced
//!   frame; it bridges the short gaps inside words and between words said together, and is the
//!   main part of the delay from the end of speech to the wake (the goal is 150 ms).
//! * **minimum duration** (`min_duration_s` 0.4 s from the first to the last voiced frame): shorter
//!   events are not taken as speech (a door, a cough, the crest of distant babble: at 0.3 s one
//!   noise-only recording of four-talker babble woke once in 3 minutes); "hello robot" is 0.6 s.
//! * **merging** (`merge_gap_s` 0.35 s): an event that ends shorter than the minimum is held that
//!   long after its last voiced frame; an onset within it (`onset_s` of consecutive onset-level
//!   frames, as for a new event) continues the event (a comma or a pause between words splits a
//!   command into pieces shorter than the minimum: at RT60 0.2 s, 10 dB SNR a quarter of the
//!   utterances woke on no piece before this rule), if the onset comes from the event's direction
//!   (the listener's `consistent`; else the piece is dropped: two crests of babble from two talkers
//!   are not one event). A merged event spans `start` to its new last voiced frame, gap included,
//!   for the minimum duration; the listener also asks for `min_voiced_s` of voiced frames in it. The
//!   wake of a merged event comes, as any other, one hangover after its last voiced frame.
//! * **maximum duration** (`max_duration_s` 8 s): longer "events" are a change of the noise itself
//!   (a fan switched on); they are dropped and the floor restarts at the current level.
use crate::error::{Error, Result};

/// Detector thresholds and time constants (see the module doc for each default's reason).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VadConfig {
    /// dB above the floor that start an event.
    pub onset_db: f64,
    /// dB above the floor that keep a frame voiced (below `onset_db`).
    pub offset_db: f64,
    /// Seconds of consecutive onset-level frames that confirm an event.
    pub onset_s: f64,
    /// Seconds without a voiced frame that end an event.
    pub hangover_s: f64,
    /// Shortest event (first to last voiced frame), seconds.
    pub min_duration_s: f64,
    /// Seconds after the last voiced frame of an event too short to count within which a new onset
    /// continues it (the pieces of "robot, look at me" around its comma are one event).
    pub merge_gap_s: f64,
    /// Longest event, seconds; longer ones are dropped.
    pub max_duration_s: f64,
    /// Fastest rise of the floor, dB per second.
    pub floor_up_db_s: f64,
    /// Fastest fall of the floor, dB per second.
    pub floor_down_db_s: f64,
    /// Seconds at the start during which only the floor is learnt.
    pub warmup_s: f64,
    /// Adaptive thresholds: the onset is `clamp(spread_gain x S, onset_min_db, onset_db)` with `S`
    /// the noise level's spread below the floor (module doc), the offset scaled with it (0 = the
    /// fixed `onset_db` and `offset_db`).
    pub spread_gain: f64,
    /// Lowest onset, dB (with `spread_gain`).
    pub onset_min_db: f64,
    /// Time constants of the spread `S` when it rises and when it falls, seconds.
    pub spread_s: (f64, f64),
}

impl Default for VadConfig {
    fn default() -> Self {
        VadConfig {
            onset_db: 7.5,
            offset_db: 5.0,
            onset_s: 0.048,
            hangover_s: 0.096,
            min_duration_s: 0.4,
            merge_gap_s: 0.35,
            max_duration_s: 8.0,
            floor_up_db_s: 3.0,
            floor_down_db_s: 3.0,
            warmup_s: 0.25,
            spread_gain: 10.0,
            onset_min_db: 4.5,
            spread_s: (0.5, 4.0),
        }
    }
}

impl VadConfig {
    /// Checks `0 <= offset_db <= onset_db`, non-negative finite times and positive floor rates.
    pub fn validate(&self) -> Result<()> {
        let t = |v: f64| v.is_finite() && v >= 0.0;
        let ok = self.offset_db.is_finite()
            && self.onset_db.is_finite()
            && 0.0 <= self.offset_db
            && self.offset_db <= self.onset_db
            && t(self.onset_s)
            && t(self.hangover_s)
            && t(self.min_duration_s)
            && t(self.merge_gap_s)
            && t(self.warmup_s)
            && t(self.spread_gain)
            && self.onset_min_db.is_finite()
            && 0.0 < self.onset_min_db
            && self.onset_min_db <= self.onset_db
            && self.spread_s.0.is_finite()
            && self.spread_s.0 > 0.0
            && self.spread_s.1.is_finite()
            && self.spread_s.1 > 0.0
            && self.max_duration_s.is_finite()
            && self.max_duration_s > self.min_duration_s
            && self.floor_up_db_s.is_finite()
            && self.floor_up_db_s > 0.0
            && self.floor_down_db_s.is_finite()
            && self.floor_down_db_s > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "VAD settings out of range: {self:?}"
            )))
        }
    }
}

/// Where the detector is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VadState {
    /// Learning the floor.
    Warmup,
    /// No event.
    Idle,
    /// A candidate since frame `start`, `count` onset-level frames so far.
    Onset {
        /// First frame.
        start: u64,
        /// Consecutive loud frames.
        count: u32,
    },
    /// An event since frame `start`, last voiced at frame `last`.
    Active {
        /// First frame.
        start: u64,
        /// Last voiced frame.
        last: u64,
    },
    /// An event from `start` to `last` ended shorter than the minimum duration; a new onset within
    /// `merge_gap_s` of `last` continues it.
    Gap {
        /// First frame.
        start: u64,
        /// Last voiced frame.
        last: u64,
        /// Consecutive onset-level frames from the event's direction so far.
        count: u32,
    },
}

/// What a frame did to the event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VadEdge {
    /// Nothing changed.
    None,
    /// A candidate starts at this frame.
    Candidate,
    /// The candidate was dropped (too short an onset).
    Dropped,
    /// The candidate became an event.
    Confirmed,
    /// An event from frame `start` to its last voiced frame `end` is over; `speech` when it lasted at
    /// least the minimum duration and at most the maximum.
    Ended {
        /// First frame.
        start: u64,
        /// Last voiced frame.
        end: u64,
        /// Whether it counts as speech.
        speech: bool,
    },
}

/// One frame's decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VadStep {
    /// `L >= F + offset_db` (and past the warm-up).
    pub voiced: bool,
    /// The floor after this frame, dB.
    pub floor_db: f64,
    /// The state after this frame.
    pub state: VadState,
    /// The offset (dB above the floor that keeps a frame voiced) in force for this frame.
    pub offset_db: f64,
    /// The transition, if any.
    pub edge: VadEdge,
}

/// The detector's state: floor, frame count, event.
#[derive(Debug, Clone)]
pub struct Vad {
    cfg: VadConfig,
    hop_s: f64,
    frame_s: f64,
    floor: Option<f64>,
    frame: u64,
    state: VadState,
    warm: Vec<f64>,
    /// The spread `S` of the level below the floor, dB.
    spread: Option<f64>,
}

impl Vad {
    /// A detector for frames `frame_s` long every `hop_s` seconds.
    pub fn new(cfg: VadConfig, hop_s: f64, frame_s: f64) -> Result<Vad> {
        cfg.validate()?;
        if !(hop_s.is_finite() && hop_s > 0.0 && frame_s >= hop_s) {
            return Err(Error::Config(format!(
                "VAD: hop {hop_s} s and frame {frame_s} s"
            )));
        }
        Ok(Vad {
            cfg,
            hop_s,
            frame_s,
            floor: None,
            frame: 0,
            state: VadState::Warmup,
            warm: Vec::new(),
            spread: None,
        })
    }

    /// Its settings.
    pub fn config(&self) -> &VadConfig {
        &self.cfg
    }

    fn frames(&self, s: f64) -> u64 {
        (s / self.hop_s).round() as u64
    }

    /// Seconds from the start of frame `start` to the end of frame `end`.
    pub fn span_s(&self, start: u64, end: u64) -> f64 {
        (end.saturating_sub(start)) as f64 * self.hop_s + self.frame_s
    }

    /// The onset and offset in force, dB above the floor: fixed, or from the spread (module doc).
    pub fn thresholds(&self) -> (f64, f64) {
        let c = &self.cfg;
        match self.spread {
            Some(s) if c.spread_gain > 0.0 => {
                let on = (c.spread_gain * s).clamp(c.onset_min_db, c.onset_db);
                (on, c.offset_db * on / c.onset_db)
            }
            _ => (c.onset_db, c.offset_db),
        }
    }

    /// Moves the floor (and the warm-up's levels) by `db`: the listener's level changed its
    /// definition (the noise null came on), not the room. A non-finite `db` is ignored.
    ///
    /// ```
    /// use spiketrack::audio::vad::{Vad, VadConfig};
    /// let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
    /// for _ in 0..30 { v.step(-40.0); }
    /// v.shift_floor(-8.0);
    /// assert!((v.step(-48.0).floor_db + 48.0).abs() < 1e-9);
    /// ```
    pub fn shift_floor(&mut self, db: f64) {
        if !db.is_finite() {
            return;
        }
        if let Some(f) = self.floor.as_mut() {
            *f += db;
        }
        self.warm.iter_mut().for_each(|l| *l += db);
    }

    /// Takes the next frame's band level in dB. A non-finite level counts as silence (-200 dB).
    ///
    /// ```
    /// use spiketrack::audio::vad::{Vad, VadConfig, VadEdge};
    /// let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
    /// let levels = [-60.0; 30].into_iter().chain([-30.0; 40]).chain([-60.0; 20]);
    /// let edges: Vec<_> = levels.map(|l| v.step(l).edge).filter(|e| *e != VadEdge::None).collect();
    /// assert_eq!(edges[..2], [VadEdge::Candidate, VadEdge::Confirmed]);
    /// assert_eq!(edges[2], VadEdge::Ended { start: 30, end: 69, speech: true });
    /// ```
    pub fn step(&mut self, level_db: f64) -> VadStep {
        self.step_with(level_db, true)
    }

    /// [`Vad::step`] with a veto on continuing an event: a frame that is loud enough but not
    /// `consistent` (the listener: its sound does not come from the event's direction) does not
    /// count as voiced inside an event, so the hangover runs out on other talkers and on diffuse
    /// reverberation.
    pub fn step_with(&mut self, level_db: f64, consistent: bool) -> VadStep {
        let l = if level_db.is_finite() {
            level_db
        } else {
            -200.0
        };
        let f = self.frame;
        self.frame += 1;
        let c = self.cfg.clone();
        let floor = *self.floor.get_or_insert(l);
        let mut edge = VadEdge::None;
        let (onset_db, offset_db) = self.thresholds();
        let loud = l >= floor + onset_db;
        let voiced = l >= floor + offset_db;
        if self.state != VadState::Warmup && l < floor {
            // the spread below the floor: speech only adds power, so it is the noise's own
            let (up, down) = c.spread_s;
            let s = self.spread.get_or_insert(floor - l);
            let tau = if floor - l > *s { up } else { down };
            *s += (1.0 - (-self.hop_s / tau).exp()) * (floor - l - *s);
        }
        let learn = |vad: &mut Vad| {
            let up = vad.cfg.floor_up_db_s * vad.hop_s;
            let down = vad.cfg.floor_down_db_s * vad.hop_s;
            vad.floor = Some(floor + (l - floor).clamp(-down, up));
        };
        match self.state {
            VadState::Warmup => {
                self.warm.push(l);
                let mut w = self.warm.clone();
                w.sort_by(f64::total_cmp);
                let med = w[w.len() / 2];
                self.floor = Some(med);
                let below: Vec<f64> = w.iter().filter(|v| **v < med).map(|v| med - v).collect();
                if !below.is_empty() {
                    self.spread = Some(below.iter().sum::<f64>() / below.len() as f64);
                }
                if (f + 1) as f64 * self.hop_s >= c.warmup_s {
                    self.state = VadState::Idle;
                }
            }
            VadState::Idle => {
                if loud {
                    self.state = VadState::Onset { start: f, count: 1 };
                    edge = VadEdge::Candidate;
                    if self.frames(c.onset_s) <= 1 {
                        self.state = VadState::Active { start: f, last: f };
                        edge = VadEdge::Confirmed;
                    }
                } else {
                    learn(self);
                }
            }
            VadState::Onset { start, count } => {
                if loud {
                    let count = count + 1;
                    if count as u64 >= self.frames(c.onset_s) {
                        self.state = VadState::Active { start, last: f };
                        edge = VadEdge::Confirmed;
                    } else {
                        self.state = VadState::Onset { start, count };
                    }
                } else {
                    self.state = VadState::Idle;
                    edge = VadEdge::Dropped;
                }
            }
            VadState::Active { start, last } => {
                let last = if voiced && consistent { f } else { last };
                if self.span_s(start, f) > c.max_duration_s {
                    // not speech: the noise changed; start the floor again from here
                    self.state = VadState::Idle;
                    self.floor = Some(l);
                    edge = VadEdge::Ended {
                        start,
                        end: last,
                        speech: false,
                    };
                } else if (f - last) as f64 * self.hop_s >= c.hangover_s - 1e-9 {
                    if self.span_s(start, last) >= c.min_duration_s {
                        self.state = VadState::Idle;
                        edge = VadEdge::Ended {
                            start,
                            end: last,
                            speech: true,
                        };
                    } else {
                        self.state = VadState::Gap {
                            start,
                            last,
                            count: 0,
                        };
                    }
                } else {
                    self.state = VadState::Active { start, last };
                }
            }
            VadState::Gap { start, last, count } => {
                let count = if loud && consistent { count + 1 } else { 0 };
                if count > 0 && count as u64 >= self.frames(c.onset_s) {
                    self.state = VadState::Active { start, last: f };
                } else if (loud && !consistent)
                    || (count == 0 && (f - last) as f64 * self.hop_s >= c.merge_gap_s - 1e-9)
                {
                    // too long a gap, or another talker: the short event is over
                    self.state = VadState::Idle;
                    edge = VadEdge::Ended {
                        start,
                        end: last,
                        speech: false,
                    };
                } else {
                    self.state = VadState::Gap { start, last, count };
                }
            }
        }
        VadStep {
            offset_db,
            voiced: voiced && self.state != VadState::Warmup && f as f64 * self.hop_s >= c.warmup_s,
            floor_db: self.floor.unwrap_or(l),
            state: self.state,
            edge,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(levels: &[f64]) -> Vec<VadEdge> {
        let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
        levels
            .iter()
            .map(|&l| v.step(l).edge)
            .filter(|e| *e != VadEdge::None)
            .collect()
    }

    fn seq(parts: &[(f64, usize)]) -> Vec<f64> {
        parts
            .iter()
            .flat_map(|&(l, n)| std::iter::repeat_n(l, n))
            .collect()
    }

    #[test]
    fn the_onset_follows_the_noise_levels_spread() {
        let mut r = crate::motion::rng::SplitMix64::new(4);
        // a steady noise (its 32 ms level within about 0.5 dB): a word 6.5 dB above it is heard
        let steady: Vec<f64> = (0..200).map(|_| -40.0 + 0.4 * r.normal()).collect();
        let word = [-33.5; 40];
        let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
        steady.iter().for_each(|l| {
            v.step(*l);
        });
        let (on, off) = v.thresholds();
        assert!((4.5..6.5).contains(&on), "{on}");
        assert!((off - 5.0 * on / 7.5).abs() < 1e-9);
        let edges: Vec<_> = word.iter().map(|l| v.step(*l).edge).collect();
        assert!(edges.contains(&VadEdge::Confirmed), "{edges:?}");
        // a swinging noise (babble: +-5 dB from frame to frame): the onset is the cap, 7.5 dB,
        // and the same word is not heard
        let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
        for i in 0..400 {
            v.step(-40.0 + 5.0 * r.normal().clamp(-1.0, 1.0) * (i % 2) as f64);
        }
        assert_eq!(v.thresholds(), (7.5, 5.0));
        let edges: Vec<_> = word.iter().map(|l| v.step(*l).edge).collect();
        assert!(!edges.contains(&VadEdge::Confirmed), "{edges:?}");
        // off: the fixed thresholds
        let fixed = VadConfig {
            spread_gain: 0.0,
            ..VadConfig::default()
        };
        let mut v = Vad::new(fixed, 0.016, 0.032).unwrap();
        steady.iter().for_each(|l| {
            v.step(*l);
        });
        assert_eq!(v.thresholds(), (7.5, 5.0));
        // the lowest onset above the cap is refused
        let bad = VadConfig {
            onset_min_db: 8.0,
            ..VadConfig::default()
        };
        assert!(Vad::new(bad, 0.016, 0.032).is_err());
    }

    #[test]
    fn onset_minimum_duration_and_hangover() {
        // 2 loud frames: the onset needs 3, the candidate is dropped
        assert_eq!(
            run(&seq(&[(-60.0, 30), (-40.0, 2), (-60.0, 30)])),
            [VadEdge::Candidate, VadEdge::Dropped]
        );
        // 10 loud frames (0.176 s): an event, but shorter than 0.4 s: not speech
        let e = run(&seq(&[(-60.0, 30), (-40.0, 10), (-60.0, 30)]));
        assert_eq!(
            e[2],
            VadEdge::Ended {
                start: 30,
                end: 39,
                speech: false
            }
        );
        // a gap of 5 quiet frames (80 ms < 96 ms hangover) is bridged; the event ends 6 frames
        // (96 ms) after its last voiced frame
        let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
        let levels = seq(&[
            (-60.0, 30),
            (-40.0, 15),
            (-60.0, 5),
            (-40.0, 15),
            (-60.0, 30),
        ]);
        let ends: Vec<(usize, VadEdge)> = levels
            .iter()
            .enumerate()
            .map(|(i, &l)| (i, v.step(l).edge))
            .filter(|(_, e)| matches!(e, VadEdge::Ended { .. }))
            .collect();
        assert_eq!(
            ends,
            [(
                70,
                VadEdge::Ended {
                    start: 30,
                    end: 64,
                    speech: true
                }
            )]
        );
        // frames between offset and onset keep the event going but do not start one
        assert!(run(&seq(&[(-60.0, 30), (-53.0, 50)])).is_empty());
    }

    /// The `Ended` edges of a run, with the frame each came at; `other` marks the frames whose
    /// sound does not come from the event's direction.
    fn ends(levels: &[f64], other: &[usize]) -> Vec<(usize, VadEdge)> {
        let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
        levels
            .iter()
            .enumerate()
            .map(|(i, &l)| (i, v.step_with(l, !other.contains(&i)).edge))
            .filter(|(_, e)| matches!(e, VadEdge::Ended { .. }))
            .collect()
    }

    #[test]
    fn short_pieces_within_the_merge_gap_are_one_event() {
        let ended = |start, end, speech| VadEdge::Ended { start, end, speech };
        // two pieces of 15 frames (0.256 s each, shorter than 0.4 s) 10 frames (0.16 s) apart: one
        // event from the first piece's start to the second's end, ended one hangover (6 frames) on
        let two = |gap| {
            seq(&[
                (-60.0, 30),
                (-40.0, 15),
                (-60.0, gap),
                (-40.0, 15),
                (-60.0, 40),
            ])
        };
        assert_eq!(ends(&two(10), &[]), [(75, ended(30, 69, true))]);
        // 30 frames (0.48 s) apart: past the 0.35 s gap (22 frames after the last voiced frame 44)
        // the first piece is over, and the second is as short
        assert_eq!(
            ends(&two(30), &[]),
            [(66, ended(30, 44, false)), (111, ended(75, 89, false))]
        );
        // the second piece from another direction: the first ends at its onset
        let other: Vec<usize> = (55..70).collect();
        assert_eq!(ends(&two(10), &other)[0], (55, ended(30, 44, false)));
        // a 2-frame click in the gap is no onset (3 frames): it neither merges nor keeps the gap open
        let click = seq(&[
            (-60.0, 30),
            (-40.0, 15),
            (-60.0, 7),
            (-40.0, 2),
            (-60.0, 40),
        ]);
        assert_eq!(ends(&click, &[]), [(66, ended(30, 44, false))]);
        assert!(Vad::new(
            VadConfig {
                merge_gap_s: -1.0,
                ..VadConfig::default()
            },
            0.016,
            0.032
        )
        .is_err());
    }

    #[test]
    fn the_floor_adapts_and_long_events_are_dropped() {
        let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
        for _ in 0..50 {
            v.step(-50.0);
        }
        // a slow rise of the room noise by 8 dB over 10 s is followed without an event
        let mut edges = 0;
        for i in 0..625 {
            let s = v.step(-50.0 + 8.0 * i as f64 / 625.0);
            edges += (s.edge != VadEdge::None) as usize;
        }
        assert_eq!(edges, 0);
        let s = v.step(-42.0);
        assert!((s.floor_db + 42.0).abs() < 0.1, "{}", s.floor_db);
        // a fall of 20 dB: followed at 3 dB/s
        for _ in 0..420 {
            v.step(-62.0);
        }
        assert!(v.step(-62.0).floor_db < -61.9);
        // the floor sits at the median of a level alternating around it
        for i in 0..1000 {
            v.step(if i % 4 == 0 {
                -50.0
            } else {
                -64.0 + (i % 3) as f64
            });
        }
        let f = v.step(-63.0).floor_db;
        assert!((-63.5..=-62.5).contains(&f), "{f}");
        for _ in 0..300 {
            v.step(-70.0);
        }
        // a fan switched on (a step of 20 dB that stays): dropped after 8 s, floor restarts there
        let mut last = None;
        for _ in 0..600 {
            if let VadEdge::Ended { speech, .. } = v.step(-50.0).edge {
                last = Some(speech);
            }
        }
        assert_eq!(last, Some(false));
        assert!(v.step(-50.0).floor_db > -50.5);
        // nothing starts during the warm-up, however loud; its floor is the median of its levels
        let mut v = Vad::new(VadConfig::default(), 0.016, 0.032).unwrap();
        assert!((0..15).all(|i| v.step(if i > 3 { -40.0 } else { -80.0 }).edge == VadEdge::None));
        assert_eq!(v.step(-40.0).floor_db, -40.0);
        assert!(v.step(f64::NAN).floor_db.is_finite());
        assert!(Vad::new(
            VadConfig {
                offset_db: 10.0,
                ..VadConfig::default()
            },
            0.016,
            0.032
        )
        .is_err());
    }
}
