//! Utterances: the detector's events (pieces) joined across the pauses of a spoken phrase, one wake
//! each.
//!
//! Rules (frames are the listener's hops; the defaults are in `ListenConfig`):
//! * a piece joins the open utterance when it starts at most `gap` after the utterance's last
//!   voiced frame (`utterance_gap_s`, 0.6 s: the pause at a comma or between the words of a command
//!   is 0.2-0.5 s; a new command after a longer silence is a new utterance) and comes from its
//!   direction: the piece's pooled response at the utterance's pooled peak `i*` is at least half its
//!   own peak, `S_piece(i*) >= 0.5 max S_piece` (another talker starts a new utterance), and (with
//!   `split_at_noise`) both or neither come from the learnt noise's direction (below): the
//!   4-mic square's beam is so broad that a talker who speaks right after the television's words
//!   passes the first test, and pooled with them was refused as the noise;
//! * the utterance closes `gap` after its last voiced frame, unless a piece that started within the
//!   gap is still going (then when that piece ends and no other follows), or when it would pass
//!   `max_frames` (the detector's longest event);
//! * its direction pools every piece's responses, `S = sum_p sum_f w_f S_f / sum_p sum_f w_f`;
//! * it wakes when one of its pieces was speech by itself (the detector's minimum duration) or
//!   it joined several pieces whose spans add up to `min_span` (first to last voiced frame), it
//!   pooled `min_voiced` frames, its pooled noise share is at most `noise_reject`, its pooled line
//!   share (the share of its power above the noise in its strongest bins: music's notes) at most
//!   `tonal_reject`, it does not come
//!   from the learnt noise's direction (with a noise field whose steered response `N` peaks at
//!   `theta_n` with `N(theta_n) - mean N >= noise_min`, an utterance whose pooled peak is within `noise_width` degrees of
//!   `theta_n` is the noise source itself: a television's speech or music; a talker that close to
//!   the source is not heard), and it started `refractory` or more
//!   after the previous wake was decided (the robot is turning), and (with a noise field,
//!   `need_noise`) it began once the noise field was learnt: a television already talking when
//!   the listener starts is not taken for a talker. (The direction is the one known when the
//!   utterance began, not at its close: the field may have learnt the talker's reverberant tail
//!   in between.)
//!
//! Latency: the wake is decided `gap` plus one hop after the last voiced frame (0.62 s by default,
//! against 0.11 s for a wake per piece): the price of knowing that no further word follows.
use super::srp_phat::AzimuthGrid;
use super::wake::{Pool, Wake};

/// Half the piece's own peak: the direction test of the module doc.
const SAME_DIRECTION: f32 = 0.5;

/// One detector event, as reported (`--json --pieces`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Piece {
    /// The piece's own pooled direction, degrees.
    pub azimuth_deg: f64,
    /// Its pooled response there, `[0, 1]`.
    pub confidence: f32,
    /// Start of its first frame, seconds.
    pub start_s: f64,
    /// End of its last voiced frame, seconds.
    pub end_s: f64,
    /// When it ended (one hangover after `end_s`), seconds.
    pub decided_s: f64,
    /// Voiced frames pooled.
    pub frames: u32,
    /// Long enough to be speech by itself.
    pub speech: bool,
    /// Its pooled noise share.
    pub noise_share: f32,
    /// Its pooled line share ([`super::wake::line_share`]).
    pub line_share: f32,
    /// It started within the refractory time after a wake and was dropped.
    pub refractory: bool,
    /// The learnt noise's direction when it started ([`Grouper::noise`]), degrees.
    pub noise_azimuth_deg: Option<f64>,
    /// The contrast (peak minus mean) of the noise field's steered response.
    pub noise_contrast: f32,
}

/// The grouping's settings in frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroupConfig {
    /// Longest pause inside an utterance, frames.
    pub gap: u64,
    /// Frames after a wake's decision during which new pieces are dropped.
    pub refractory: u64,
    /// Longest utterance, frames.
    pub max_frames: u64,
    /// Fewest voiced frames pooled to wake.
    pub min_voiced: u32,
    /// Largest pooled noise share that wakes.
    pub noise_reject: f32,
    /// Pieces none of which is speech by itself wake when their spans add up to this many frames
    /// (0 = never).
    pub min_span: u64,
    /// Largest pooled line share that wakes (above it: music, not speech).
    pub tonal_reject: f32,
    /// Least contrast (peak minus mean) of the noise field's steered response for its direction
    /// to count.
    pub noise_min: f32,
    /// Half-width of the noise's direction, degrees.
    pub noise_width: f64,
    /// An utterance that began before the noise field was learnt ([`Grouper::set_ready`]) does
    /// not wake: the listener does not yet know which sound is the room's.
    pub need_noise: bool,
    /// A piece from the learnt noise's direction does not join an utterance from elsewhere, nor
    /// the other way round ([`Grouper::at_noise`] with the noise known when the piece began).
    pub split_at_noise: bool,
}

/// A closed utterance.
#[derive(Debug, Clone)]
pub struct Closed {
    /// First frame.
    pub start: u64,
    /// Last voiced frame.
    pub end: u64,
    /// The pooled responses.
    pub pool: Pool,
    /// Pieces joined.
    pub pieces: u32,
    /// Whether one piece was speech by itself.
    pub speech: bool,
    /// Whether it wakes (the rules of the module doc).
    pub wakes: bool,
}

#[derive(Debug, Clone)]
struct Open {
    /// The learnt noise's direction and contrast when the utterance began (not after it: the
    /// speech's reverberant tail may leak into the field).
    noise: Option<(f64, f32)>,
    start: u64,
    end: u64,
    pool: Pool,
    pieces: u32,
    speech: bool,
    /// The noise field was learnt when it began.
    ready: bool,
    /// Frames of its pieces' spans (first to last voiced frame), summed.
    span: u64,
}

/// The open utterance and the refractory time.
#[derive(Debug, Clone)]
pub struct Grouper {
    cfg: GroupConfig,
    grid: AzimuthGrid,
    open: Option<Open>,
    /// The refractory frames `[from, until)` after the last wake's decision.
    quiet: Option<(u64, u64)>,
    /// The noise field's steered response and its peak.
    noise: Option<(f64, f32)>,
    /// The contrast the remembered direction had when it was learnt.
    noise_peak: f32,
    /// The noise field is learnt ([`Grouper::set_ready`]).
    ready: bool,
}

impl Grouper {
    /// A grouper with these settings.
    pub fn new(cfg: GroupConfig, grid: AzimuthGrid) -> Grouper {
        Grouper {
            cfg,
            grid,
            open: None,
            quiet: None,
            noise: None,
            noise_peak: 0.0,
            ready: false,
        }
    }

    /// The learnt noise's steered response over `grid`: its peak is the noise's direction, and
    /// the peak's height above the map's mean its contrast (a low-frequency or diffuse field is
    /// coherent in every direction alike, so its map is high but flat). The direction is
    /// remembered: a new estimate with less contrast than the remembered one times `decay` (`<=
    /// 1`, the forgetting since the last call) only lowers the remembered contrast by `decay`, so
    /// a television whose pauses are all the field hears between its loud parts stays known; and
    /// every utterance refused as coming from it restores the contrast it was learnt with
    /// ([`Grouper::close`]), so a source that keeps sounding from there stays the noise however
    /// long it plays (a talk show heard only in its pauses was forgotten after about 3 minutes).
    pub fn set_noise(&mut self, grid: &AzimuthGrid, map: &[f32], decay: f32) {
        let finite = map.iter().filter(|v| v.is_finite());
        let (sum, n) = finite.fold((0.0f32, 0usize), |(s, n), v| (s + v, n + 1));
        let mean = if n > 0 { sum / n as f32 } else { 0.0 };
        let new = grid.peak(map).map(|(az, v)| (az, v - mean));
        self.noise = match (self.noise, new) {
            (Some((az, c)), Some((_, cn))) if cn < c * decay => Some((az, c * decay)),
            (old, None) => old,
            (_, new) => {
                self.noise_peak = new.map_or(0.0, |n| n.1);
                new
            }
        };
    }

    /// The noise field is learnt (its mask and null are in use): from now on utterances may wake
    /// (with `need_noise`).
    pub fn set_ready(&mut self) {
        self.ready = true;
    }

    /// The learnt noise's direction and contrast, if any.
    pub fn noise(&self) -> Option<(f64, f32)> {
        self.noise
    }

    /// Whether a pool's direction is that of the noise `noise` (module doc).
    pub fn at_noise(&self, noise: Option<(f64, f32)>, pool: &Pool) -> bool {
        match (noise, pool.peak(&self.grid)) {
            (Some((az, peak)), Some((a, _))) => {
                peak >= self.cfg.noise_min
                    && super::array::wrap_deg(a - az).abs() <= self.cfg.noise_width
            }
            _ => false,
        }
    }

    /// Whether a piece starting at frame `start` falls in the refractory time of the last wake
    /// (it started at or after the wake's decision and less than `refractory` later).
    pub fn refractory(&self, start: u64) -> bool {
        self.quiet.is_some_and(|(a, b)| start >= a && start < b)
    }

    /// Takes a piece (frames `start..=end`, its pool, `speech` by itself) that ended at frame
    /// `now`, with the noise's direction and contrast when it started ([`Grouper::noise`] then);
    /// returns the utterance it closed, if any (the open one, when the piece does not join it). A
    /// piece in the refractory time is dropped (`false` in the tuple).
    pub fn piece(
        &mut self,
        start: u64,
        end: u64,
        pool: &Pool,
        speech: bool,
        now: u64,
        noise: Option<(f64, f32)>,
    ) -> (Option<Closed>, bool) {
        if self.refractory(start) {
            return (None, false);
        }
        // the learnt noise source and a talker elsewhere are two utterances, however broad the
        // array's beam (a piece that follows the television's words within the gap would
        // otherwise be pooled with them and refused as the noise)
        let joins = self.open.as_ref().is_some_and(|o| {
            start <= o.end + self.cfg.gap
                && end.saturating_sub(o.start) <= self.cfg.max_frames
                && same_direction(&o.pool, pool)
                && (!self.cfg.split_at_noise
                    || self.at_noise(noise, &o.pool) == self.at_noise(noise, pool))
        });
        let mut closed = None;
        if joins {
            if let Some(o) = self.open.as_mut() {
                o.end = o.end.max(end);
                o.pool.absorb(pool);
                o.pieces += 1;
                o.speech |= speech;
                o.span += end.saturating_sub(start) + 1;
            }
        } else {
            closed = self.close(now);
            if self.refractory(start) {
                return (closed, false);
            }
            let mut p = Pool::default();
            p.absorb(pool);
            self.open = Some(Open {
                noise,
                start,
                end,
                pool: p,
                pieces: 1,
                speech,
                span: end.saturating_sub(start) + 1,
                ready: self.ready,
            });
        }
        (closed, true)
    }

    /// Called every frame `now`, with the start of the detector's event in progress (if any):
    /// closes the open utterance once `gap` has passed since its last voiced frame and no piece
    /// that started within the gap is going on.
    pub fn tick(&mut self, now: u64, busy_since: Option<u64>) -> Option<Closed> {
        let o = self.open.as_ref()?;
        let deadline = o.end + self.cfg.gap;
        let pending = busy_since.is_some_and(|s| s <= deadline);
        if now >= deadline && !pending {
            self.close(now)
        } else {
            None
        }
    }

    /// Closes the open utterance now (end of stream, or the rules above).
    pub fn close(&mut self, now: u64) -> Option<Closed> {
        let o = self.open.take()?;
        let c = &self.cfg;
        let speech = o.speech || (c.min_span > 0 && o.pieces > 1 && o.span >= c.min_span);
        let noise = o.noise;
        let wakes = speech
            && o.pool.frames() >= c.min_voiced
            && o.pool.noise_share() <= c.noise_reject
            && o.pool.line_share() <= c.tonal_reject
            && o.pool.best().is_some()
            && !self.at_noise(noise, &o.pool)
            && (!c.need_noise || o.ready);
        if self.at_noise(noise, &o.pool) {
            // the noise source sounding again: it stays remembered at full strength
            if let (Some((az, cur)), Some((a, _))) = (self.noise, o.pool.peak(&self.grid)) {
                if super::array::wrap_deg(a - az).abs() <= c.noise_width {
                    self.noise = Some((az, cur.max(self.noise_peak)));
                }
            }
        }
        if wakes {
            self.quiet = Some((now, now + c.refractory));
        }
        Some(Closed {
            start: o.start,
            end: o.end,
            pool: o.pool,
            pieces: o.pieces,
            speech,
            wakes,
        })
    }
}

/// The piece's response at the utterance's pooled peak is at least half its own peak.
fn same_direction(utterance: &Pool, piece: &Pool) -> bool {
    match (utterance.best(), piece.best()) {
        (Some((i, _)), Some((_, own))) => piece
            .value(i)
            .is_some_and(|v| own <= 0.0 || v >= SAME_DIRECTION * own),
        _ => true,
    }
}

impl Closed {
    /// The wake of a closed utterance that wakes, with times from frame indices (`t0(f)` the
    /// start of frame `f`, `t1(f)` its end) and `now` the frame that decided it.
    pub fn wake(
        &self,
        grid: &AzimuthGrid,
        t0: impl Fn(u64) -> f64,
        t1: impl Fn(u64) -> f64,
        now: u64,
    ) -> Option<Wake> {
        if !self.wakes {
            return None;
        }
        let (az, conf) = self.pool.peak(grid)?;
        Some(Wake {
            azimuth_deg: az,
            confidence: conf,
            start_s: t0(self.start),
            end_s: t1(self.end),
            decided_s: t1(now),
            frames: self.pool.frames(),
            pieces: self.pieces,
            noise_share: self.pool.noise_share(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: AzimuthGrid = AzimuthGrid {
        start_deg: 0.0,
        step_deg: 10.0,
        len: 36,
        circular: true,
    };

    /// A pool of `frames` frames peaking at `deg` (a cosine lobe), each with noise share `noise`.
    fn pool(deg: f64, frames: u32, noise: f32) -> Pool {
        let map: Vec<f32> = (0..36)
            .map(|i| (0.8 * ((i as f64 * 10.0 - deg).to_radians().cos()).max(0.0)) as f32)
            .collect();
        let mut p = Pool::default();
        for _ in 0..frames {
            p.add_masked(&map, 1.0, noise);
        }
        p
    }

    fn cfg() -> GroupConfig {
        GroupConfig {
            gap: 37,
            refractory: 16,
            max_frames: 500,
            min_voiced: 12,
            noise_reject: 0.6,
            min_span: 0,
            tonal_reject: 0.9,
            noise_min: 0.2,
            noise_width: 30.0,
            need_noise: false,
            split_at_noise: true,
        }
    }

    /// Runs pieces `(start, end, deg, speech)` (each reported 6 frames after its end) through a
    /// grouper up to frame `until`; the closed utterances with the frame that closed them.
    fn run(pieces: &[(u64, u64, f64, bool)], until: u64, c: GroupConfig) -> Vec<(u64, Closed)> {
        let mut g = Grouper::new(c, GRID);
        let mut out = Vec::new();
        for now in 0..until {
            let busy = pieces
                .iter()
                .find(|p| p.0 <= now && now < p.1 + 6)
                .map(|p| p.0);
            for &(s, e, deg, sp) in pieces.iter().filter(|p| p.1 + 6 == now) {
                let (closed, _) = g.piece(s, e, &pool(deg, (e - s) as u32 / 2, 0.0), sp, now, None);
                out.extend(closed.map(|c| (now, c)));
            }
            out.extend(g.tick(now, busy).map(|c| (now, c)));
        }
        out
    }

    #[test]
    fn pieces_split_by_short_pauses_are_one_utterance() {
        // "robot," (0.4 s) + 0.35 s pause + "follow me please" (0.8 s): one wake, decided a gap
        // after the last voiced frame, pooling both pieces
        let u = run(
            &[(100, 125, 40.0, true), (147, 197, 50.0, true)],
            400,
            cfg(),
        );
        assert_eq!(u.len(), 1, "{u:?}");
        let (at, c) = &u[0];
        assert_eq!(
            (*at, c.start, c.end, c.pieces, c.wakes),
            (197 + 37, 100, 197, 2, true)
        );
        let w = c.wake(&GRID, |f| f as f64, |f| f as f64, *at).unwrap();
        // pooled between the two pieces' directions, nearer the longer one
        assert!(w.azimuth_deg > 42.0 && w.azimuth_deg < 50.0, "{w:?}");
        assert_eq!(w.pieces, 2);
        // a short first piece (not speech by itself) joins a speech piece
        let u = run(
            &[(100, 110, 40.0, false), (130, 180, 40.0, true)],
            400,
            cfg(),
        );
        assert_eq!(u.len(), 1);
        assert!(u[0].1.wakes);
        // the same pieces 0.8 s apart (past the gap): two utterances, the short one does not wake
        let u = run(
            &[(100, 110, 40.0, false), (160, 210, 40.0, true)],
            400,
            cfg(),
        );
        assert_eq!(u.len(), 2, "{u:?}");
        assert_eq!((u[0].1.wakes, u[1].1.wakes), (false, true));
        assert_eq!(u[0].0, 110 + 37);
        // a second talker 180 degrees away right after: not joined
        let u = run(
            &[(100, 140, 40.0, true), (150, 190, 220.0, true)],
            400,
            cfg(),
        );
        assert_eq!(u.len(), 2, "{u:?}");
        // a piece still going at the deadline holds the utterance open until it ends
        let mut g = Grouper::new(cfg(), GRID);
        g.piece(100, 130, &pool(40.0, 15, 0.0), true, 136, g.noise());
        assert!(g.tick(167, Some(160)).is_none()); // the deadline, a piece since 160 going on
        let (c, _) = g.piece(160, 200, &pool(40.0, 20, 0.0), true, 206, g.noise());
        assert!(c.is_none());
        assert!(g.tick(236, None).is_none());
        assert_eq!(g.tick(237, None).map(|c| c.pieces), Some(2));
    }

    #[test]
    fn refractory_noise_and_voicing_rules() {
        // two utterances 1.0 s apart (past the gap): with a refractory time of 2 s the second one,
        // starting 0.4 s after the first wake's decision, is dropped; with 0.25 s it wakes
        let two = [(100, 150, 40.0, true), (212, 262, 40.0, true)];
        let u = run(&two, 500, cfg());
        assert_eq!(u.iter().filter(|c| c.1.wakes).count(), 2);
        let long = GroupConfig {
            refractory: 125,
            ..cfg()
        };
        let u = run(&two, 500, long);
        assert_eq!(u.len(), 1, "{u:?}");
        // an utterance whose pooled noise share is above the limit does not wake
        let mut g = Grouper::new(cfg(), GRID);
        g.piece(100, 150, &pool(40.0, 25, 0.8), true, 156, g.noise());
        let c = g.close(200).unwrap();
        assert!(!c.wakes);
        assert!(c.wake(&GRID, |f| f as f64, |f| f as f64, 200).is_none());
        // nor one with too few voiced frames, nor one without a speech piece
        g.piece(300, 350, &pool(40.0, 5, 0.0), true, 356, g.noise());
        assert!(!g.close(400).unwrap().wakes);
        g.piece(500, 520, &pool(40.0, 20, 0.0), false, 526, g.noise());
        assert!(!g.close(600).unwrap().wakes);
        // an utterance that would pass the longest duration is cut
        let c = GroupConfig {
            max_frames: 100,
            ..cfg()
        };
        let u = run(&[(100, 160, 40.0, true), (180, 240, 40.0, true)], 400, c);
        assert_eq!(u.len(), 2, "{u:?}");
        assert!(Grouper::new(cfg(), GRID).close(10).is_none());
        // a learnt noise at 220 degrees: an utterance from there does not wake, one from 40 does
        let mut g = Grouper::new(cfg(), GRID);
        let noise: Vec<f32> = (0..36)
            .map(|i| (0.5 * ((i as f64 * 10.0 - 220.0).to_radians().cos()).max(0.0)) as f32)
            .collect();
        g.set_noise(&GRID, &noise, 1.0);
        g.piece(100, 150, &pool(225.0, 25, 0.0), true, 156, g.noise());
        assert!(!g.close(200).unwrap().wakes);
        g.piece(300, 350, &pool(40.0, 25, 0.0), true, 356, g.noise());
        assert!(g.close(400).unwrap().wakes);
        // a weak (diffuse) noise field marks no direction
        let weak: Vec<f32> = noise.iter().map(|v| v * 0.2).collect();
        // remembered: a weaker estimate only lowers the remembered contrast by the decay
        let (_, c0) = g.noise().unwrap();
        g.set_noise(&GRID, &weak, 0.9);
        let (az, c) = g.noise().unwrap();
        assert!(
            super::super::array::wrap_deg(az - 220.0).abs() < 1e-6 && (c - 0.9 * c0).abs() < 1e-6,
            "{az} {c} {c0}"
        );
        let mut g = Grouper::new(cfg(), GRID);
        g.set_noise(&GRID, &weak, 1.0);
        g.piece(500, 550, &pool(225.0, 25, 0.0), true, 556, g.noise());
        assert!(g.close(600).unwrap().wakes);
    }

    #[test]
    fn short_pieces_music_start_up_and_a_persistent_noise() {
        // two pieces of 15 frames, each too short to be speech, 0.3 s apart from one place: with
        // `min_span` 25 frames they wake together; one alone does not; without the rule neither
        let c = GroupConfig {
            min_span: 25,
            ..cfg()
        };
        let two = [(100, 114, 40.0, false), (133, 147, 45.0, false)];
        let u = run(&two, 400, c);
        assert_eq!(u.len(), 1, "{u:?}");
        assert!(u[0].1.wakes && u[0].1.speech && u[0].1.pieces == 2);
        assert!(!run(&two[..1], 400, c)[0].1.wakes);
        assert!(!run(&two, 400, cfg())[0].1.wakes);
        // music: a pooled line share above `tonal_reject` does not wake
        let mut g = Grouper::new(cfg(), GRID);
        let mut notes = pool(40.0, 25, 0.0);
        notes.add_lines(0.95, 25.0);
        g.piece(100, 150, &notes, true, 156, None);
        assert!(!g.close(200).unwrap().wakes);
        // start-up: with `need_noise`, an utterance that began before the field was learnt does
        // not wake, even when the field is learnt by its close
        let c = GroupConfig {
            need_noise: true,
            ..cfg()
        };
        let noise: Vec<f32> = (0..36)
            .map(|i| (0.5 * ((i as f64 * 10.0 - 220.0).to_radians().cos()).max(0.0)) as f32)
            .collect();
        let mut g = Grouper::new(c, GRID);
        g.piece(100, 150, &pool(40.0, 25, 0.0), true, 156, g.noise());
        g.set_ready();
        assert!(!g.close(200).unwrap().wakes);
        g.set_noise(&GRID, &noise, 1.0);
        g.piece(300, 350, &pool(225.0, 25, 0.0), true, 356, g.noise());
        assert!(!g.close(400).unwrap().wakes, "the noise source itself");
        g.piece(500, 550, &pool(40.0, 25, 0.0), true, 556, g.noise());
        assert!(g.close(600).unwrap().wakes);
        // a source that keeps sounding from the learnt place is remembered at full strength
        let (_, c0) = g.noise().unwrap();
        let weak: Vec<f32> = noise.iter().map(|v| v * 0.2).collect();
        for _ in 0..2 {
            g.set_noise(&GRID, &weak, 0.8);
        }
        let (_, faded) = g.noise().unwrap();
        assert!(faded < 0.7 * c0, "{faded} {c0}");
        g.piece(1000, 1050, &pool(215.0, 25, 0.0), true, 1056, g.noise());
        assert!(!g.close(1100).unwrap().wakes);
        let (az, back) = g.noise().unwrap();
        let at = super::super::array::wrap_deg(az - 220.0).abs();
        assert!((back - c0).abs() < 1e-6 && at < 1e-6, "{az} {back}");
    }

    #[test]
    fn the_noise_source_and_a_talker_are_two_utterances() {
        // the learnt noise at 0 degrees; its piece, then 0.3 s later a talker at 50 degrees whose
        // broad lobe still gives more than half its peak at 0 degrees (so `same_direction` holds)
        let noise: Vec<f32> = (0..36)
            .map(|i| (0.5 * ((i as f64 * 10.0).to_radians().cos()).max(0.0)) as f32)
            .collect();
        let heard = |c: GroupConfig| {
            let mut g = Grouper::new(c, GRID);
            g.set_noise(&GRID, &noise, 1.0);
            let mut out = Vec::new();
            let n = g.noise();
            out.extend(g.piece(100, 150, &pool(0.0, 25, 0.0), true, 156, n).0);
            out.extend(g.piece(170, 220, &pool(50.0, 25, 0.0), true, 226, n).0);
            out.extend(g.close(300));
            out
        };
        assert!(same_direction(&pool(0.0, 25, 0.0), &pool(50.0, 25, 0.0)));
        let split = heard(cfg());
        assert_eq!(split.len(), 2, "{split:?}");
        assert!(!split[0].wakes, "the noise source itself");
        assert!(split[1].wakes && split[1].pieces == 1, "{split:?}");
        // without the rule the talker is pooled with the noise's piece and nothing wakes
        let joined = heard(GroupConfig {
            split_at_noise: false,
            ..cfg()
        });
        assert_eq!(joined.len(), 1, "{joined:?}");
        assert!(!joined[0].wakes && joined[0].pieces == 2);
    }
}
