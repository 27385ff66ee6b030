//! The paper's Motion Feature Extractor (Algorithm 1), as written.
//!
//! With `Grey(t)` from [`super::grey::luma`]:
//! ```text
//! G     = Grey(t+1) - Grey(t)                      (signed, -255..255)
//! G_pos = 255 where G > threshold_pos, else 0
//! G_neg = -255 where G < threshold_neg, else 0
//! F     = G_pos + G_neg - G
//! F_pos = 255 where F > threshold_pos, else 0
//! F_neg = -255 where F < threshold_neg, else 0
//! ```
//! What it does to one pixel (thresholds `p >= 0`, `n <= 0`):
//! * `G > p` (brightened): `F = 255 - G`, so `F_pos` fires when `p < G < 255 - p`; a jump to
//!   (nearly) full white does not fire;
//! * `G < n` (darkened): `F = -255 - G`, so `F_neg` fires when `-255 - n < G < n`;
//! * `n <= G <= p` (still): `F = -G`, which fires `F_pos` only when `-G > p`, i.e. `G < -p`: with
//!   `n >= -p` (the symmetric default) a still pixel never fires.
//!
//! So `F_pos` marks brightening pixels and `F_neg` darkening ones, each with a dead zone at the
//! extremes. The paper feeds only `F_pos` forward; [`MotionMap::on`] holds it, `off` holds `|F_neg|`.
//!
//! Cost (analog work, counted as MACs): 3 per pixel for the grey conversion of the new frame (the
//! previous grey frame is kept), 1 for `G` and 1 for `F`; the four comparisons are not counted.

use super::{analog_ops, check_size, grey, MotionMap};
use crate::energy::OpCounts;
use crate::error::{Error, Result};
use crate::frame::Frame;

/// Algorithm 1's thresholds, in grey levels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MfeConfig {
    /// `threshold_pos` (>= 0).
    pub threshold_pos: f32,
    /// `threshold_neg` (<= 0).
    pub threshold_neg: f32,
}

/// Default threshold magnitude (grey levels). Measured on the 23 sequences of ../shared/data (first
/// 150 frames each; `spiketrack motion`, docs/motion.md): the highest median target/background
/// contrast of `F_pos` among the thresholds that still light up at least 15 % of the target's
/// pixels on average (10: 2.29, 15: 2.55, 20: 2.63, 25: 2.71 with 15.3 % of the box; 30 drops to
/// 13.1 %).
pub const DEFAULT_THRESHOLD: f32 = 25.0;

impl Default for MfeConfig {
    fn default() -> Self {
        MfeConfig {
            threshold_pos: DEFAULT_THRESHOLD,
            threshold_neg: -DEFAULT_THRESHOLD,
        }
    }
}

impl MfeConfig {
    /// Checks `threshold_pos >= 0 >= threshold_neg`, both finite.
    pub fn validate(&self) -> Result<()> {
        let pos_ok = self.threshold_pos.is_finite() && self.threshold_pos >= 0.0;
        let neg_ok = self.threshold_neg.is_finite() && self.threshold_neg <= 0.0;
        if !(pos_ok && neg_ok) {
            return Err(Error::Config(format!(
                "mfe thresholds must be finite with threshold_pos >= 0 >= threshold_neg (got {} / {})",
                self.threshold_pos, self.threshold_neg
            )));
        }
        Ok(())
    }
}

/// Analog MACs per pixel of one step (grey conversion of a colour frame, `G`, `F`).
pub const MACS_PER_PIXEL: u64 = grey::MACS_PER_PIXEL + 2;

/// Algorithm 1 over a stream of frames: keeps the previous grey frame.
#[derive(Debug, Clone)]
pub struct Mfe {
    config: MfeConfig,
    prev: Option<(Vec<u8>, usize, usize)>,
}

/// `F_pos` and `F_neg` of one pixel from its signed difference `g` (Algorithm 1's per-pixel rule),
/// as `(on, off)` bytes: `on = 255` iff `F_pos = 255`, `off = 255` iff `F_neg = -255`.
#[inline]
pub fn pixel(g: i32, c: &MfeConfig) -> (u8, u8) {
    let gf = g as f32;
    let g_pos = if gf > c.threshold_pos { 255 } else { 0 };
    let g_neg = if gf < c.threshold_neg { -255 } else { 0 };
    let f = (g_pos + g_neg - g) as f32;
    (
        if f > c.threshold_pos { 255 } else { 0 },
        if f < c.threshold_neg { 255 } else { 0 },
    )
}

impl Mfe {
    /// A fresh extractor.
    pub fn new(config: MfeConfig) -> Result<Mfe> {
        config.validate()?;
        Ok(Mfe { config, prev: None })
    }

    /// Its thresholds.
    pub fn config(&self) -> &MfeConfig {
        &self.config
    }

    /// Whether a previous frame is held.
    pub fn primed(&self) -> bool {
        self.prev.is_some()
    }

    /// Forgets the previous frame.
    pub fn reset(&mut self) {
        self.prev = None;
    }

    /// Algorithm 1 between the previous frame and `frame` (which becomes the previous one). The first
    /// frame gives an empty map. A frame of another size is an error and changes nothing.
    pub fn step(&mut self, frame: &Frame<'_>) -> Result<(MotionMap, OpCounts)> {
        check_size(frame, self.prev.as_ref().map(|p| (p.1, p.2)))?;
        let (w, h) = (frame.width(), frame.height());
        let cur = grey::luma(frame);
        let mut map = MotionMap::empty(w, h);
        if let Some((prev, _, _)) = &self.prev {
            for (i, (&a, &b)) in prev.iter().zip(&cur).enumerate() {
                let (on, off) = pixel(b as i32 - a as i32, &self.config);
                map.on[i] = on;
                map.off[i] = off;
            }
        }
        let macs = grey::luma_macs(frame) + 2 * (w * h) as u64;
        self.prev = Some((cur, w, h));
        Ok((map, analog_ops("motion.mfe", macs)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::PixelFormat;

    fn cfg(p: f32, n: f32) -> MfeConfig {
        MfeConfig {
            threshold_pos: p,
            threshold_neg: n,
        }
    }

    #[test]
    fn every_branch_of_algorithm_1() {
        let c = cfg(20.0, -20.0);
        // still pixel: G = 0 -> F = 0 -> nothing
        assert_eq!(pixel(0, &c), (0, 0));
        // small changes inside the dead band: F = -G in [-20, 20] -> nothing
        assert_eq!(pixel(20, &c), (0, 0));
        assert_eq!(pixel(-20, &c), (0, 0));
        // just above threshold_pos: G_pos = 255, F = 255 - 21 = 234 > 20 -> F_pos
        assert_eq!(pixel(21, &c), (255, 0));
        // brightening to near white: F = 255 - 235 = 20, not > 20 -> nothing (the dead zone)
        assert_eq!(pixel(234, &c), (255, 0));
        assert_eq!(pixel(235, &c), (0, 0));
        assert_eq!(pixel(255, &c), (0, 0));
        // just below threshold_neg: G_neg = -255, F = -255 + 21 = -234 < -20 -> F_neg
        assert_eq!(pixel(-21, &c), (0, 255));
        assert_eq!(pixel(-234, &c), (0, 255));
        assert_eq!(pixel(-235, &c), (0, 0));
        // asymmetric thresholds: with n = -5 > -p a moderate darkening G = -10 gives G_neg and F_neg;
        // with n = -30, G = -25 is still, F = 25 > p = 20 -> F_pos fires on a darkening pixel.
        assert_eq!(pixel(-10, &cfg(20.0, -5.0)), (0, 255));
        assert_eq!(pixel(-25, &cfg(20.0, -30.0)), (255, 0));
        // zero thresholds: any brightening fires, any darkening fires
        assert_eq!(pixel(1, &cfg(0.0, 0.0)), (255, 0));
        assert_eq!(pixel(-1, &cfg(0.0, 0.0)), (0, 255));
        assert_eq!(pixel(0, &cfg(0.0, 0.0)), (0, 0));
    }

    #[test]
    fn frames_state_and_cost() {
        let mut m = Mfe::new(cfg(10.0, -10.0)).unwrap();
        let a = [100u8, 100, 100, 100];
        let b = [150u8, 50, 105, 100];
        let fa = Frame::new(&a, 4, 1, PixelFormat::Grey).unwrap();
        let fb = Frame::new(&b, 4, 1, PixelFormat::Grey).unwrap();
        let (first, ops) = m.step(&fa).unwrap();
        assert_eq!(first, MotionMap::empty(4, 1));
        assert_eq!(ops.macs(), 8); // grey input: no conversion, 2 per pixel
        assert!(m.primed());
        let (map, _) = m.step(&fb).unwrap();
        assert_eq!(map.on, [255, 0, 0, 0]);
        assert_eq!(map.off, [0, 255, 0, 0]);
        // the previous frame is now b: the same frame again is still
        let (map, _) = m.step(&fb).unwrap();
        assert_eq!(map, MotionMap::empty(4, 1));
        // a frame of another size is refused and the state kept
        let c = [0u8; 2];
        let fc = Frame::new(&c, 2, 1, PixelFormat::Grey).unwrap();
        assert!(matches!(m.step(&fc), Err(Error::FrameChanged { .. })));
        let (map, _) = m.step(&fa).unwrap();
        assert_eq!(map.off, [255, 0, 0, 0]);
        m.reset();
        assert!(!m.primed());
        let rgb = [0u8; 12];
        let (_, ops) = m
            .step(&Frame::new(&rgb, 4, 1, PixelFormat::Rgb).unwrap())
            .unwrap();
        assert_eq!(ops.macs(), 4 * MACS_PER_PIXEL);
    }

    proptest::proptest! {
        /// With symmetric thresholds `t`, `F_pos` fires exactly for `t < G < 255 - t`, `F_neg`
        /// exactly for `t - 255 < G < -t`, never both.
        #[test]
        fn symmetric_thresholds_select_brightening_and_darkening(g in -255i32..=255, t in 0u8..=128) {
            let t = t as f32;
            let (on, off) = pixel(g, &cfg(t, -t));
            let gf = g as f32;
            proptest::prop_assert_eq!(on == 255, gf > t && gf < 255.0 - t);
            proptest::prop_assert_eq!(off == 255, gf < -t && gf > t - 255.0);
            proptest::prop_assert!(!(on == 255 && off == 255));
        }
    }

    #[test]
    fn bad_thresholds_are_refused() {
        for c in [
            cfg(-1.0, -1.0),
            cfg(1.0, 1.0),
            cfg(f32::NAN, 0.0),
            cfg(1.0, f32::NEG_INFINITY),
        ] {
            assert!(Mfe::new(c).is_err(), "{c:?}");
        }
    }
}
