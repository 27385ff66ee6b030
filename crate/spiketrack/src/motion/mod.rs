//! Motion: the pseudo event-camera signal the fusion module consumes.
//!
//! Three sources produce the same [`MotionMap`] (one byte per pixel, 255 where the pixel brightened,
//! i.e. an ON event or the paper's `F_pos`; a second plane for OFF / `F_neg`):
//! * [`mfe`]: the paper's Motion Feature Extractor (Algorithm 1), frame differencing on grey;
//! * [`dvs`]: a log-intensity DVS emulator with per-pixel memory (v2e/ESIM-like);
//! * [`events`]: a real event stream accumulated over each frame interval.
//!
//! Each keeps its state in a struct the caller owns; nothing is global. [`Motion`] picks one by
//! configuration ([`MotionConfig`]).

pub mod dvs;
pub mod events;
pub mod grey;
pub mod mfe;
pub mod rng;

use crate::energy::{LayerOps, OpCounts};
use crate::error::{Error, Result};
use crate::frame::{BBox, Frame, PixelFormat};

pub use dvs::{DvsConfig, DvsEmulator};
pub use events::{Event, EventAccumulator};
pub use mfe::{Mfe, MfeConfig};

/// A motion map: per pixel, 255 where the source saw a positive (brightening) change during the
/// frame interval, 0 elsewhere; `off` likewise for negative changes. Row-major, `width x height`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MotionMap {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Positive activity (`F_pos`, ON events): 0 or 255.
    pub on: Vec<u8>,
    /// Negative activity (`|F_neg|`, OFF events): 0 or 255.
    pub off: Vec<u8>,
}

impl MotionMap {
    /// An empty map (no activity anywhere).
    pub fn empty(width: usize, height: usize) -> MotionMap {
        MotionMap {
            width,
            height,
            on: vec![0; width * height],
            off: vec![0; width * height],
        }
    }

    /// The ON plane as a grey frame (what the fusion module crops; also a view for people).
    pub fn on_frame(&self) -> Result<Frame<'_>> {
        Frame::new(&self.on, self.width, self.height, PixelFormat::Grey)
    }

    /// A colour view for people, RGB: ON pixels white, OFF pixels red, the rest black.
    pub fn to_rgb(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(self.on.len() * 3);
        for (&on, &off) in self.on.iter().zip(&self.off) {
            if on > 0 {
                v.extend_from_slice(&[on, on, on]);
            } else {
                v.extend_from_slice(&[off, 0, 0]);
            }
        }
        v
    }

    /// A small grey view for people (the page's motion chart), one byte per cell of a `cols x rows`
    /// grid: 255 where any pixel of the cell had ON activity, 128 where only OFF, 0 elsewhere. Pixel
    /// `(x, y)` falls in cell `(x cols / width, y rows / height)` (rounded down); `cols` and `rows`
    /// are clamped to `1..=width` and `1..=height`. Returns the grid's size and its bytes, row-major
    /// (`(0, 0, [])` for a map of no pixels).
    ///
    /// ```
    /// use spiketrack::motion::MotionMap;
    /// let mut m = MotionMap::empty(4, 2);
    /// m.on[1] = 255; // (1, 0)
    /// m.off[7] = 255; // (3, 1)
    /// assert_eq!(m.thumbnail(2, 1), (2, 1, vec![255, 128]));
    /// assert_eq!(m.thumbnail(9, 9).0, 4);
    /// ```
    pub fn thumbnail(&self, cols: usize, rows: usize) -> (usize, usize, Vec<u8>) {
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 {
            return (0, 0, Vec::new());
        }
        let (cols, rows) = (cols.clamp(1, w), rows.clamp(1, h));
        let mut v = vec![0u8; cols * rows];
        let pixels = self.on.iter().zip(&self.off).take(w * h).enumerate();
        for (i, (&on, &off)) in pixels {
            let level = if on > 0 {
                255
            } else if off > 0 {
                128
            } else {
                continue;
            };
            let cell = (i / w) * rows / h * cols + (i % w) * cols / w;
            if let Some(c) = v.get_mut(cell) {
                *c = (*c).max(level);
            }
        }
        (cols, rows, v)
    }

    /// Fraction of pixels with ON activity.
    pub fn density(&self) -> f64 {
        let n = self.on.iter().filter(|&&v| v > 0).count();
        n as f64 / self.on.len().max(1) as f64
    }

    /// How the ON activity splits between the inside and the outside of `bbox` (clipped to the map).
    pub fn selectivity(&self, bbox: &BBox) -> Selectivity {
        let x0 = bbox.x.max(0.0).floor() as usize;
        let y0 = bbox.y.max(0.0).floor() as usize;
        let x1 = ((bbox.x + bbox.w).ceil().max(0.0) as usize).min(self.width);
        let y1 = ((bbox.y + bbox.h).ceil().max(0.0) as usize).min(self.height);
        let (mut on_in, mut n_in) = (0u64, 0u64);
        let total_on = self.on.iter().filter(|&&v| v > 0).count() as u64;
        for y in y0.min(y1)..y1 {
            let row = &self.on[y * self.width..(y + 1) * self.width];
            for &v in &row[x0.min(x1)..x1] {
                n_in += 1;
                on_in += (v > 0) as u64;
            }
        }
        let n_out = (self.width * self.height) as u64 - n_in;
        Selectivity {
            on_inside: on_in,
            on_outside: total_on - on_in,
            pixels_inside: n_in,
            pixels_outside: n_out,
        }
    }
}

/// Counts of ON pixels inside and outside a box ([`MotionMap::selectivity`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Selectivity {
    /// ON pixels inside the box.
    pub on_inside: u64,
    /// ON pixels outside the box.
    pub on_outside: u64,
    /// Pixels inside the box.
    pub pixels_inside: u64,
    /// Pixels outside the box.
    pub pixels_outside: u64,
}

impl Selectivity {
    /// Fraction of the box's pixels that are ON.
    pub fn inside_rate(&self) -> f64 {
        self.on_inside as f64 / self.pixels_inside.max(1) as f64
    }
    /// Fraction of the background's pixels that are ON (the false-alarm density).
    pub fn outside_rate(&self) -> f64 {
        self.on_outside as f64 / self.pixels_outside.max(1) as f64
    }
    /// Fraction of all ON pixels that fall inside the box.
    pub fn precision(&self) -> f64 {
        self.on_inside as f64 / (self.on_inside + self.on_outside).max(1) as f64
    }
    /// `inside_rate / outside_rate`: how many times denser the target fires than the background
    /// (infinite when the background is silent and the target is not).
    pub fn contrast(&self) -> f64 {
        let o = self.outside_rate();
        let i = self.inside_rate();
        if o == 0.0 {
            if i == 0.0 {
                0.0
            } else {
                f64::INFINITY
            }
        } else {
            i / o
        }
    }
    /// Adds another frame's counts.
    pub fn add(&mut self, o: &Selectivity) {
        self.on_inside += o.on_inside;
        self.on_outside += o.on_outside;
        self.pixels_inside += o.pixels_inside;
        self.pixels_outside += o.pixels_outside;
    }
}

/// Which source computes the motion map from RGB frames.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum MotionConfig {
    /// The paper's Algorithm 1.
    Mfe(MfeConfig),
    /// The log-intensity DVS emulator.
    Dvs(DvsConfig),
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig::Mfe(MfeConfig::default())
    }
}

impl MotionConfig {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<()> {
        match self {
            MotionConfig::Mfe(c) => c.validate(),
            MotionConfig::Dvs(c) => c.validate(),
        }
    }
}

/// A motion source over RGB frames, with its state.
#[derive(Debug, Clone)]
pub enum Motion {
    /// Algorithm 1.
    Mfe(Mfe),
    /// DVS emulator.
    Dvs(DvsEmulator),
}

impl Motion {
    /// A fresh source (no previous frame yet).
    pub fn new(config: &MotionConfig) -> Result<Motion> {
        Ok(match config {
            MotionConfig::Mfe(c) => Motion::Mfe(Mfe::new(*c)?),
            MotionConfig::Dvs(c) => Motion::Dvs(DvsEmulator::new(c.clone())?),
        })
    }

    /// Consumes `frame` and returns the motion since the previous one (an empty map for the first
    /// frame) and the analog operations spent.
    pub fn step(&mut self, frame: &Frame<'_>) -> Result<(MotionMap, OpCounts)> {
        match self {
            Motion::Mfe(m) => m.step(frame),
            Motion::Dvs(d) => d.step(frame).map(|(m, _, ops)| (m, ops)),
        }
    }

    /// Whether a previous frame is held (the next map can be non-empty).
    pub fn primed(&self) -> bool {
        match self {
            Motion::Mfe(m) => m.primed(),
            Motion::Dvs(d) => d.primed(),
        }
    }

    /// Forgets the previous frame.
    pub fn reset(&mut self) {
        match self {
            Motion::Mfe(m) => m.reset(),
            Motion::Dvs(d) => d.reset(),
        }
    }
}

/// Shared check of the frame size against the size the state was built on.
pub(crate) fn check_size(frame: &Frame<'_>, held: Option<(usize, usize)>) -> Result<()> {
    if let Some((w, h)) = held {
        if frame.width() != w || frame.height() != h {
            return Err(Error::FrameChanged {
                width: frame.width(),
                height: frame.height(),
                expected_width: w,
                expected_height: h,
            });
        }
    }
    Ok(())
}

/// One layer of analog operations (`macs` per frame) named `name`.
pub(crate) fn analog_ops(name: &str, macs: u64) -> OpCounts {
    OpCounts {
        layers: vec![LayerOps {
            name: name.to_string(),
            macs,
            timesteps: 1,
            ..LayerOps::default()
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selectivity_counts_inside_and_outside() {
        let mut m = MotionMap::empty(4, 4);
        m.on[5] = 255; // (1,1) inside
        m.on[0] = 255; // (0,0) outside
        m.on[15] = 255; // (3,3) outside
        let s = m.selectivity(&BBox::new(1.0, 1.0, 2.0, 2.0));
        assert_eq!(
            s,
            Selectivity {
                on_inside: 1,
                on_outside: 2,
                pixels_inside: 4,
                pixels_outside: 12
            }
        );
        assert_eq!(s.inside_rate(), 0.25);
        assert_eq!(s.contrast(), 0.25 / (2.0 / 12.0));
        assert!((s.precision() - 1.0 / 3.0).abs() < 1e-12);
        // A box hanging off the map is clipped; one fully outside has no pixels.
        let s = m.selectivity(&BBox::new(-5.0, -5.0, 6.0, 6.0));
        assert_eq!((s.on_inside, s.pixels_inside), (1, 1));
        let s = m.selectivity(&BBox::new(10.0, 10.0, 3.0, 3.0));
        assert_eq!((s.on_inside, s.pixels_inside, s.on_outside), (0, 0, 3));
        assert_eq!(m.density(), 3.0 / 16.0);
    }

    #[test]
    fn views_have_the_frame_size() {
        let mut m = MotionMap::empty(3, 2);
        m.on[1] = 255;
        m.off[2] = 255;
        assert_eq!(
            m.to_rgb(),
            [0, 0, 0, 255, 255, 255, 255, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
        );
        assert_eq!(m.on_frame().unwrap().width(), 3);
    }
}
