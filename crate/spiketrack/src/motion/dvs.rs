//! A log-intensity DVS emulator (after v2e and ESIM; see docs/motion.md).
//!
//! Per pixel, with grey level `Y` (OpenCV luma, 0..255):
//! * intensity is `L = lin_log(Y)`: `Y ln(c) / c` for `Y <= c` and `ln Y` above (v2e's linear-log
//!   curve, `c = lin_log_cutoff`, default 20 DN), so dark pixels do not explode the log;
//! * each pixel memorises a reference `R` (initialised to the first frame's `L`); with
//!   `D = L - R`, it emits `n = floor(D / theta_on)` ON events when `D >= theta_on` and moves
//!   `R += n theta_on` (likewise OFF with `theta_off`): several events per frame where the change
//!   spans several thresholds, and slow drifts fire once they have accumulated a threshold;
//! * thresholds carry a fixed per-pixel mismatch, `theta (1 + sigma N(0, 1))`, clamped to
//!   `min_threshold`, drawn once from the seed (v2e: `sigma = 0.03`);
//! * optional leak (`R -= leak_rate theta_on dt` per frame, so static pixels fire ON at about
//!   `leak_rate` Hz) and shot noise (an event of random polarity with probability `rate dt` per
//!   pixel and frame; it does not move the reference);
//! * events get ESIM's timestamps: the `k`-th crossing of a pixel whose `L` went linearly from
//!   `L_prev` to `L` over `(t0, t1]` is at `t0 + (R + k theta - L_prev) / (L - L_prev) (t1 - t0)`,
//!   quantised to whole nanoseconds (as event datasets store them) and kept in `(t0, t1]`.
//!
//! Left out (frame-rate input cannot show them): the photoreceptor low-pass (v2e: 300 Hz, above the
//! Nyquist rate of 30 fps video) and the refractory period (0.5 ms, shorter than a frame).
//!
//! Cost (MACs per pixel): 3 for the grey conversion, 1 for `D`, 1 per emitted event for the
//! reference update; `lin_log` is a 256-entry table.

use super::events::Event;
use super::rng::SplitMix64;
use super::{analog_ops, check_size, grey, MotionMap};
use crate::energy::OpCounts;
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::limits::{self, MAX_EVENTS_PER_FRAME};

/// Emulator parameters (defaults: v2e's threshold and mismatch; no leak, no shot noise). The 0.2
/// threshold is also what the measurement behind [`super::mfe::DEFAULT_THRESHOLD`] picks for the
/// emulator (median contrast 2.94, the highest of 0.1..0.4, with 21.9 % of the box firing).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DvsConfig {
    /// ON threshold in log units (v2e: 0.2).
    pub threshold_on: f32,
    /// OFF threshold in log units (v2e: 0.2).
    pub threshold_off: f32,
    /// Relative per-pixel threshold mismatch (v2e: 0.03; 0 = identical pixels).
    pub mismatch_sigma: f32,
    /// Smallest threshold after mismatch.
    pub min_threshold: f32,
    /// Grey level below which intensity is linear (v2e: 20).
    pub lin_log_cutoff: f32,
    /// Leak events per second per pixel (0 = off).
    pub leak_rate_hz: f32,
    /// Shot-noise events per second per pixel (0 = off).
    pub shot_noise_rate_hz: f32,
    /// Frame rate of the input (seconds per frame = 1 / rate), for leak, noise and timestamps.
    pub frame_rate_hz: f32,
    /// Seed of the mismatch and noise.
    pub seed: u64,
}

impl Default for DvsConfig {
    fn default() -> Self {
        DvsConfig {
            threshold_on: 0.2,
            threshold_off: 0.2,
            mismatch_sigma: 0.03,
            min_threshold: 0.01,
            lin_log_cutoff: 20.0,
            leak_rate_hz: 0.0,
            shot_noise_rate_hz: 0.0,
            frame_rate_hz: 30.0,
            seed: 0,
        }
    }
}

impl DvsConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let pos = |v: f32| v.is_finite() && v > 0.0;
        let nonneg = |v: f32| v.is_finite() && v >= 0.0;
        if !pos(self.threshold_on)
            || !pos(self.threshold_off)
            || !pos(self.min_threshold)
            || !pos(self.lin_log_cutoff)
            || !pos(self.frame_rate_hz)
            || !nonneg(self.mismatch_sigma)
            || !nonneg(self.leak_rate_hz)
            || !nonneg(self.shot_noise_rate_hz)
        {
            return Err(Error::Config(format!(
                "dvs parameters out of range (thresholds, cutoff and frame rate > 0; sigma and rates >= 0): {self:?}"
            )));
        }
        limits::check_event_rate("dvs leak_rate_hz", self.leak_rate_hz)?;
        limits::check_event_rate("dvs shot_noise_rate_hz", self.shot_noise_rate_hz)?;
        Ok(())
    }
}

/// v2e's linear-log intensity of grey level `y` with cutoff `c`.
pub fn lin_log(y: f64, c: f64) -> f64 {
    if y <= c {
        y * c.ln() / c
    } else {
        y.ln()
    }
}

/// `t` rounded to whole nanoseconds: `round(t 1e9) / 1e9` (the same `f64` a 9-decimal text
/// timestamp parses back to, so written and re-read streams split into frames identically).
pub fn quantise_ns(t: f64) -> f64 {
    (t * 1e9).round() / 1e9
}

/// Events of one frame interval, per pixel (saturating at 255).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EventCounts {
    /// ON events per pixel.
    pub on: Vec<u8>,
    /// OFF events per pixel.
    pub off: Vec<u8>,
}

impl EventCounts {
    /// Total ON and OFF events.
    pub fn totals(&self) -> (u64, u64) {
        let s = |v: &[u8]| v.iter().map(|&c| c as u64).sum();
        (s(&self.on), s(&self.off))
    }
}

#[derive(Debug, Clone)]
struct PixelState {
    width: usize,
    height: usize,
    reference: Vec<f32>,
    last: Vec<f32>,
    theta_on: Vec<f32>,
    theta_off: Vec<f32>,
}

/// The emulator's state: per-pixel reference, last intensity and thresholds, and the noise source.
#[derive(Debug, Clone)]
pub struct DvsEmulator {
    config: DvsConfig,
    lut: Vec<f32>,
    state: Option<PixelState>,
    rng: SplitMix64,
}

impl DvsEmulator {
    /// A fresh emulator.
    pub fn new(config: DvsConfig) -> Result<DvsEmulator> {
        config.validate()?;
        let c = config.lin_log_cutoff as f64;
        let lut = (0..256).map(|i| lin_log(i as f64, c) as f32).collect();
        let rng = SplitMix64::new(config.seed);
        Ok(DvsEmulator {
            config,
            lut,
            state: None,
            rng,
        })
    }

    /// Its parameters.
    pub fn config(&self) -> &DvsConfig {
        &self.config
    }

    /// Whether a first frame has set the references.
    pub fn primed(&self) -> bool {
        self.state.is_some()
    }

    /// Forgets the references (and restarts the noise source from the seed).
    pub fn reset(&mut self) {
        self.state = None;
        self.rng = SplitMix64::new(self.config.seed);
    }

    /// One frame: the motion map (ON where at least one ON event), the per-pixel counts and the ops.
    pub fn step(&mut self, frame: &Frame<'_>) -> Result<(MotionMap, EventCounts, OpCounts)> {
        self.step_inner(frame, None)
    }

    /// [`DvsEmulator::step`], also appending the events with ESIM timestamps in `(t0, t1]`
    /// (seconds, whole nanoseconds; see [`quantise_ns`]) to `sink`, in pixel order then time order.
    /// At most [`MAX_EVENTS_PER_FRAME`] events are appended per call: a frame with more is an
    /// [`Error::OverLimit`] giving its count (the emulator has still taken the frame).
    pub fn step_events(
        &mut self,
        frame: &Frame<'_>,
        t0: f64,
        t1: f64,
        sink: &mut Vec<Event>,
    ) -> Result<(MotionMap, EventCounts, OpCounts)> {
        self.step_inner(frame, Some((t0, t1, sink)))
    }

    // One pass over parallel per-pixel arrays: indexing reads clearer than a five-way zip.
    #[allow(clippy::needless_range_loop)]
    fn step_inner(
        &mut self,
        frame: &Frame<'_>,
        mut sink: Option<(f64, f64, &mut Vec<Event>)>,
    ) -> Result<(MotionMap, EventCounts, OpCounts)> {
        check_size(frame, self.state.as_ref().map(|s| (s.width, s.height)))?;
        let (w, h) = (frame.width(), frame.height());
        let n = w * h;
        let y = grey::luma(frame);
        let l: Vec<f32> = y.iter().map(|&v| self.lut[v as usize]).collect();
        let mut map = MotionMap::empty(w, h);
        let mut counts = EventCounts {
            on: vec![0; n],
            off: vec![0; n],
        };
        let base = grey::luma_macs(frame);
        let Some(st) = self.state.as_mut() else {
            let c = &self.config;
            let mut draw = |theta: f32| {
                if c.mismatch_sigma > 0.0 {
                    ((theta as f64) * (1.0 + c.mismatch_sigma as f64 * self.rng.normal())) as f32
                } else {
                    theta
                }
                .max(c.min_threshold)
            };
            let mut theta_on = Vec::with_capacity(n);
            let mut theta_off = Vec::with_capacity(n);
            for _ in 0..n {
                theta_on.push(draw(c.threshold_on));
                theta_off.push(draw(c.threshold_off));
            }
            self.state = Some(PixelState {
                width: w,
                height: h,
                reference: l.clone(),
                last: l,
                theta_on,
                theta_off,
            });
            return Ok((map, counts, analog_ops("motion.dvs", base)));
        };
        let dt = 1.0 / self.config.frame_rate_hz;
        let leak = self.config.leak_rate_hz * dt;
        let p_shot = (self.config.shot_noise_rate_hz * dt) as f64;
        let mut events = 0u64;
        // events of this frame for the sink, collected while within the bound
        let (mut sunk, cap) = (0u64, MAX_EVENTS_PER_FRAME as u64);
        for i in 0..n {
            let (ton, toff) = (st.theta_on[i], st.theta_off[i]);
            if leak > 0.0 {
                st.reference[i] -= leak * ton;
            }
            let r0 = st.reference[i];
            let d = l[i] - r0;
            let (mut non, mut noff) = (0u32, 0u32);
            if d >= ton {
                non = (d / ton).floor() as u32;
                st.reference[i] = r0 + non as f32 * ton;
            } else if d <= -toff {
                noff = (-d / toff).floor() as u32;
                st.reference[i] = r0 - noff as f32 * toff;
            }
            sunk += non as u64 + noff as u64;
            if let Some((t0, t1, out)) = sink.as_mut().filter(|_| sunk <= cap) {
                let (lp, lc) = (st.last[i] as f64, l[i] as f64);
                let (x, y) = ((i % w) as u16, (i / w) as u16);
                let (q0, q1) = (quantise_ns(*t0), quantise_ns(*t1));
                let at = |level: f64| -> f64 {
                    let t = if (lc - lp).abs() > 1e-12 {
                        *t0 + (level - lp) / (lc - lp) * (*t1 - *t0)
                    } else {
                        *t1
                    };
                    let q = quantise_ns(t);
                    if q <= q0 {
                        quantise_ns(q0 + 1e-9)
                    } else {
                        q.min(q1)
                    }
                };
                for k in 1..=non {
                    let t = at(r0 as f64 + k as f64 * ton as f64);
                    out.push(Event { t, x, y, on: true });
                }
                for k in 1..=noff {
                    let t = at(r0 as f64 - k as f64 * toff as f64);
                    out.push(Event { t, x, y, on: false });
                }
            }
            if p_shot > 0.0 && self.rng.uniform() < p_shot {
                let on = self.rng.uniform() < 0.5;
                // drawn with or without a sink, so `step` and `step_events` stay on one stream
                let frac = 1.0 - self.rng.uniform();
                if on {
                    non = non.saturating_add(1);
                } else {
                    noff = noff.saturating_add(1);
                }
                sunk += 1;
                if let Some((t0, t1, out)) = sink.as_mut().filter(|_| sunk <= cap) {
                    let t = quantise_ns(*t0 + frac * (*t1 - *t0))
                        .max(quantise_ns(quantise_ns(*t0) + 1e-9))
                        .min(quantise_ns(*t1));
                    let (x, y) = ((i % w) as u16, (i / w) as u16);
                    out.push(Event { t, x, y, on });
                }
            }
            st.last[i] = l[i];
            events += non as u64 + noff as u64;
            counts.on[i] = non.min(255) as u8;
            counts.off[i] = noff.min(255) as u8;
            if non > 0 {
                map.on[i] = 255;
            }
            if noff > 0 {
                map.off[i] = 255;
            }
        }
        if sink.is_some() && sunk > cap {
            return Err(Error::OverLimit {
                what: "DVS events in one frame interval".into(),
                value: sunk as f64,
                limit: cap as f64,
            });
        }
        let macs = base + n as u64 + events;
        Ok((map, counts, analog_ops("motion.dvs", macs)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::PixelFormat;

    fn exact() -> DvsConfig {
        DvsConfig {
            mismatch_sigma: 0.0,
            ..DvsConfig::default()
        }
    }

    fn grey(px: &[u8]) -> Frame<'_> {
        Frame::new(px, px.len(), 1, PixelFormat::Grey).unwrap()
    }

    #[test]
    fn lin_log_is_continuous_and_log_above_the_cutoff() {
        let c = 20.0;
        assert!((lin_log(20.0, c) - 20f64.ln()).abs() < 1e-12);
        assert_eq!(lin_log(0.0, c), 0.0);
        assert!((lin_log(200.0, c) - 200f64.ln()).abs() < 1e-12);
        assert!((lin_log(10.0, c) - 10.0 * 20f64.ln() / 20.0).abs() < 1e-12);
    }

    #[test]
    fn several_events_per_threshold_span_and_memory() {
        let mut d = DvsEmulator::new(exact()).unwrap();
        let (m, c, _) = d.step(&grey(&[100, 100, 100, 100])).unwrap();
        assert_eq!((m, c.totals()), (MotionMap::empty(4, 1), (0, 0)));
        // ln(200/100) = 0.693 -> 3 ON events (3 x 0.2 = 0.6 <= 0.693 < 0.8);
        // ln(50/100) = -0.693 -> 3 OFF; ln(110/100) = 0.095 -> none; unchanged -> none.
        let (m, c, ops) = d.step(&grey(&[200, 50, 110, 100])).unwrap();
        assert_eq!(c.on, [3, 0, 0, 0]);
        assert_eq!(c.off, [0, 3, 0, 0]);
        assert_eq!(m.on, [255, 0, 0, 0]);
        assert_eq!(m.off, [0, 255, 0, 0]);
        assert_eq!(ops.macs(), 4 + 6); // grey input; 1 per pixel + 1 per event
                                       // slow drift: 110 -> 121 is another +0.095: together 0.191 < 0.2, still nothing;
                                       // 121 -> 123 makes 0.207 since the reference: one event now (per-pixel memory).
        let (_, c, _) = d.step(&grey(&[200, 50, 121, 100])).unwrap();
        assert_eq!(c.on[2], 0);
        let (_, c, _) = d.step(&grey(&[200, 50, 123, 100])).unwrap();
        assert_eq!(c.on[2], 1);
        // back at 200 after the reference moved 0.6: 0.093 left, nothing new for pixel 0.
        assert_eq!(c.on[0], 0);
    }

    #[test]
    fn log_response_does_not_over_fire_in_bright_areas() {
        // The same +20 DN fires in the dark (ln(60/40) = 0.405: 2 events) but not in the bright
        // (ln(220/200) = 0.095): unlike frame differencing.
        let mut d = DvsEmulator::new(exact()).unwrap();
        d.step(&grey(&[40, 200])).unwrap();
        let (_, c, _) = d.step(&grey(&[60, 220])).unwrap();
        assert_eq!(c.on, [2, 0]);
    }

    #[test]
    fn timestamps_interpolate_the_crossings() {
        let mut d = DvsEmulator::new(exact()).unwrap();
        let mut ev = Vec::new();
        d.step_events(&grey(&[100]), 0.0, 0.0, &mut ev).unwrap();
        d.step_events(&grey(&[200]), 1.0, 2.0, &mut ev).unwrap();
        assert_eq!(ev.len(), 3);
        let span = 2f64.ln();
        for (k, e) in ev.iter().enumerate() {
            let want = 1.0 + 0.2 * (k + 1) as f64 / span;
            assert!((e.t - want).abs() < 1e-5, "{} vs {want}", e.t);
            assert!(e.on && e.x == 0 && e.y == 0);
        }
    }

    #[test]
    fn mismatch_leak_and_noise_are_seeded() {
        let cfg = DvsConfig {
            leak_rate_hz: 3.0,
            shot_noise_rate_hz: 3.0,
            ..DvsConfig::default()
        };
        let px = vec![128u8; 64 * 64];
        let f = Frame::new(&px, 64, 64, PixelFormat::Grey).unwrap();
        let run = |cfg: &DvsConfig| {
            let mut d = DvsEmulator::new(cfg.clone()).unwrap();
            let mut tot = (0, 0);
            for _ in 0..31 {
                let (_, c, _) = d.step(&f).unwrap();
                let t = c.totals();
                tot = (tot.0 + t.0, tot.1 + t.1);
            }
            tot
        };
        let a = run(&cfg);
        assert_eq!(a, run(&cfg), "same seed, same events");
        assert_ne!(
            a,
            run(&DvsConfig {
                seed: 1,
                ..cfg.clone()
            })
        );
        // 1 s of a static scene: leak gives about 3 ON per pixel (4096 pixels) and shot noise about
        // 1.5 of each polarity.
        let px_n = 4096.0;
        let on = a.0 as f64 / px_n;
        let off = a.1 as f64 / px_n;
        assert!((on - 4.5).abs() < 0.6, "on {on}");
        assert!((off - 1.5).abs() < 0.2, "off {off}");
        // without leak and noise a static scene is silent
        let quiet = DvsConfig::default();
        assert_eq!(run(&quiet), (0, 0));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// Without noise and leak, after every frame each pixel's reference lies within one
        /// threshold of its intensity, and the events account for the reference's whole motion.
        #[test]
        fn reference_tracks_intensity_within_a_threshold(
            frames in proptest::collection::vec(proptest::collection::vec(0u8..=255, 6), 2..8),
            sigma in 0.0f32..0.2, seed in 0u64..1000,
        ) {
            let cfg = DvsConfig { mismatch_sigma: sigma, seed, ..DvsConfig::default() };
            let mut d = DvsEmulator::new(cfg).unwrap();
            let mut net = [0f64; 6];
            for px in &frames {
                let f = Frame::new(px, 6, 1, PixelFormat::Grey).unwrap();
                let (m, c, _) = d.step(&f).unwrap();
                let st = d.state.as_ref().unwrap();
                for i in 0..6 {
                    let l = d.lut[px[i] as usize];
                    proptest::prop_assert!(l - st.reference[i] < st.theta_on[i] * 1.0001);
                    proptest::prop_assert!(st.reference[i] - l < st.theta_off[i] * 1.0001);
                    proptest::prop_assert!(!(c.on[i] > 0 && c.off[i] > 0));
                    proptest::prop_assert_eq!(m.on[i] == 255, c.on[i] > 0);
                    net[i] += c.on[i] as f64 * st.theta_on[i] as f64 - c.off[i] as f64 * st.theta_off[i] as f64;
                }
            }
            let st = d.state.as_ref().unwrap();
            for i in 0..6 {
                let moved = st.reference[i] as f64 - d.lut[frames[0][i] as usize] as f64;
                proptest::prop_assert!((moved - net[i]).abs() < 1e-4, "{} vs {}", moved, net[i]);
            }
        }
    }

    #[test]
    fn bad_parameters_and_sizes() {
        for c in [
            DvsConfig {
                threshold_on: 0.0,
                ..exact()
            },
            DvsConfig {
                frame_rate_hz: f32::NAN,
                ..exact()
            },
            DvsConfig {
                leak_rate_hz: -1.0,
                ..exact()
            },
        ] {
            assert!(DvsEmulator::new(c).is_err());
        }
        let mut d = DvsEmulator::new(exact()).unwrap();
        d.step(&grey(&[1, 2])).unwrap();
        assert!(matches!(
            d.step(&grey(&[1, 2, 3])),
            Err(Error::FrameChanged { .. })
        ));
        assert!(d.primed());
        d.reset();
        assert!(!d.primed());
    }

    #[test]
    fn rates_and_events_per_frame_are_bounded() {
        for c in [
            DvsConfig {
                leak_rate_hz: 1e4,
                ..exact()
            },
            DvsConfig {
                shot_noise_rate_hz: 101.0,
                ..exact()
            },
        ] {
            assert!(matches!(
                DvsEmulator::new(c),
                Err(Error::OverLimit { limit, .. }) if limit == 100.0
            ));
        }
        // 100 Hz of leak at a frame rate that makes a third of the bound per pixel and frame: four
        // pixels are over it, the frame is refused and the sink holds at most the bound
        let mut d = DvsEmulator::new(DvsConfig {
            leak_rate_hz: 100.0,
            frame_rate_hz: 100.0 / (MAX_EVENTS_PER_FRAME as f32 / 3.0),
            ..exact()
        })
        .unwrap();
        let mut ev = Vec::new();
        d.step_events(&grey(&[9, 9, 9, 9]), 0.0, 0.0, &mut ev)
            .unwrap();
        let e = d.step_events(&grey(&[9, 9, 9, 9]), 0.0, 1.0, &mut ev);
        match e {
            Err(Error::OverLimit { value, .. }) => assert!(value > MAX_EVENTS_PER_FRAME as f64),
            other => panic!("{other:?}"),
        }
        assert!(ev.len() <= MAX_EVENTS_PER_FRAME);
    }
}
