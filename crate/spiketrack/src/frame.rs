//! Frames (borrowed pixel buffers) and the one box convention.
//!
//! **Box convention** (used everywhere in spiketrack): `[x, y, w, h]` in pixels, 0-based, `(x, y)` is the
//! top-left corner of the box. OTB ground truth is written 1-based in MATLAB terms; like pysot we read
//! it as 0-based. The *centre* of a box follows pysot: `cx = x + (w - 1) / 2`, `cy = y + (h - 1) / 2`
//! (pixel centres, so a 1-pixel box at x = 3 has centre 3).
//!
//! **Pixel convention**: frames are 8-bit, row-major, interleaved. Networks see crops in pysot's order:
//! CHW, float32, **BGR** channel order, values 0..255, no mean/std normalisation (see `subwindow`).

use crate::error::{Error, Result};
use std::fmt;

/// The layout of one pixel in a frame buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    /// 3 bytes per pixel: red, green, blue.
    Rgb,
    /// 4 bytes per pixel: red, green, blue, alpha (alpha is ignored), as in a canvas `ImageData`.
    Rgba,
    /// 3 bytes per pixel: blue, green, red (OpenCV's order).
    Bgr,
    /// 1 byte per pixel: luminance.
    Grey,
}

impl PixelFormat {
    /// Bytes per pixel.
    pub fn channels(self) -> usize {
        match self {
            PixelFormat::Rgb | PixelFormat::Bgr => 3,
            PixelFormat::Rgba => 4,
            PixelFormat::Grey => 1,
        }
    }
}

/// A validated, borrowed view of one video frame.
///
/// ```
/// use spiketrack::{Frame, PixelFormat};
/// let px = [10u8, 20, 30, 40, 50, 60];
/// let f = Frame::new(&px, 2, 1, PixelFormat::Rgb).unwrap();
/// assert_eq!(f.bgr(1, 0), [60, 50, 40]);
/// assert!(Frame::new(&px, 3, 1, PixelFormat::Rgb).is_err());
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    format: PixelFormat,
}

impl<'a> Frame<'a> {
    /// Wraps `data` (no copy) after checking that its length is `width * height * channels`.
    pub fn new(data: &'a [u8], width: usize, height: usize, format: PixelFormat) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::EmptyFrame { width, height });
        }
        let channels = format.channels();
        let expected = width
            .checked_mul(height)
            .and_then(|n| n.checked_mul(channels))
            .ok_or(Error::FrameSize {
                width,
                height,
                channels,
                expected: usize::MAX,
                actual: data.len(),
            })?;
        if data.len() != expected {
            return Err(Error::FrameSize {
                width,
                height,
                channels,
                expected,
                actual: data.len(),
            });
        }
        Ok(Frame {
            data,
            width,
            height,
            format,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Pixel layout.
    pub fn format(&self) -> PixelFormat {
        self.format
    }
    /// The raw buffer.
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// The pixel at `(x, y)` as `[b, g, r]`; a grey pixel is replicated. Caller keeps `x < width, y < height`.
    #[inline]
    pub fn bgr(&self, x: usize, y: usize) -> [u8; 3] {
        let c = self.format.channels();
        let i = (y * self.width + x) * c;
        let p = &self.data[i..i + c];
        match self.format {
            PixelFormat::Rgb | PixelFormat::Rgba => [p[2], p[1], p[0]],
            PixelFormat::Bgr => [p[0], p[1], p[2]],
            PixelFormat::Grey => [p[0], p[0], p[0]],
        }
    }

    /// Per-channel mean over the whole frame in BGR order (pysot's `np.mean(img, axis=(0, 1))`).
    pub fn channel_mean_bgr(&self) -> [f64; 3] {
        let mut s = [0u64; 3];
        let c = self.format.channels();
        for p in self.data.chunks_exact(c) {
            match self.format {
                PixelFormat::Rgb | PixelFormat::Rgba => {
                    s[0] += p[2] as u64;
                    s[1] += p[1] as u64;
                    s[2] += p[0] as u64;
                }
                PixelFormat::Bgr => {
                    s[0] += p[0] as u64;
                    s[1] += p[1] as u64;
                    s[2] += p[2] as u64;
                }
                PixelFormat::Grey => {
                    s[0] += p[0] as u64;
                    s[1] += p[0] as u64;
                    s[2] += p[0] as u64;
                }
            }
        }
        let n = (self.width * self.height) as f64;
        [s[0] as f64 / n, s[1] as f64 / n, s[2] as f64 / n]
    }
}

/// An axis-aligned box `[x, y, w, h]`: 0-based top-left corner and size, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BBox {
    /// Left edge (0-based).
    pub x: f64,
    /// Top edge (0-based).
    pub y: f64,
    /// Width.
    pub w: f64,
    /// Height.
    pub h: f64,
}

impl fmt::Display for BBox {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}, {}, {}, {}]", self.x, self.y, self.w, self.h)
    }
}

impl BBox {
    /// A box from its top-left corner and size.
    pub fn new(x: f64, y: f64, w: f64, h: f64) -> Self {
        BBox { x, y, w, h }
    }

    /// pysot's centre: `(x + (w - 1) / 2, y + (h - 1) / 2)`.
    ///
    /// ```
    /// use spiketrack::BBox;
    /// assert_eq!(BBox::new(3.0, 4.0, 1.0, 3.0).center(), (3.0, 5.0));
    /// ```
    pub fn center(&self) -> (f64, f64) {
        (self.x + (self.w - 1.0) / 2.0, self.y + (self.h - 1.0) / 2.0)
    }

    /// True when all four values are finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.w.is_finite() && self.h.is_finite()
    }

    /// Checks that the box has finite coordinates, positive area and overlaps a `width x height` frame.
    pub fn validate(&self, width: usize, height: usize) -> Result<()> {
        if !self.is_finite() || self.w <= 0.0 || self.h <= 0.0 {
            return Err(Error::EmptyBox(self.to_string()));
        }
        if self.x + self.w <= 0.0
            || self.y + self.h <= 0.0
            || self.x >= width as f64
            || self.y >= height as f64
        {
            return Err(Error::BoxOutsideFrame {
                bbox: self.to_string(),
                width,
                height,
            });
        }
        Ok(())
    }

    /// Intersection over union of two boxes (0 when either is empty or not finite).
    ///
    /// ```
    /// use spiketrack::BBox;
    /// let a = BBox::new(0.0, 0.0, 2.0, 2.0);
    /// assert_eq!(a.iou(&BBox::new(1.0, 0.0, 2.0, 2.0)), 1.0 / 3.0);
    /// ```
    pub fn iou(&self, o: &BBox) -> f64 {
        if !self.is_finite() || !o.is_finite() {
            return 0.0;
        }
        let iw = (self.x + self.w).min(o.x + o.w) - self.x.max(o.x);
        let ih = (self.y + self.h).min(o.y + o.h) - self.y.max(o.y);
        if iw <= 0.0 || ih <= 0.0 || self.w <= 0.0 || self.h <= 0.0 || o.w <= 0.0 || o.h <= 0.0 {
            return 0.0;
        }
        let inter = iw * ih;
        inter / (self.w * self.h + o.w * o.h - inter)
    }

    /// pysot's `get_axis_aligned_bbox` for a VOT polygon `[x1, y1, ..., x4, y4]`: an axis-aligned box
    /// with the polygon's centre and (approximately) its area.
    ///
    /// `s = sqrt(A_poly / A_bbox)`, `w = s (x_max - x_min) + 1`, `h = s (y_max - y_min) + 1`, where
    /// `A_poly = |p1 - p2| |p2 - p3|` and the centre is the mean of the vertices. The result is in this
    /// crate's convention (top-left corner), i.e. `x = cx - (w - 1) / 2`.
    pub fn from_vot_polygon(p: &[f64; 8]) -> BBox {
        let cx = (p[0] + p[2] + p[4] + p[6]) / 4.0;
        let cy = (p[1] + p[3] + p[5] + p[7]) / 4.0;
        let xs = [p[0], p[2], p[4], p[6]];
        let ys = [p[1], p[3], p[5], p[7]];
        let x1 = xs.iter().cloned().fold(f64::INFINITY, f64::min);
        let x2 = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let y1 = ys.iter().cloned().fold(f64::INFINITY, f64::min);
        let y2 = ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let a1 = ((p[0] - p[2]).powi(2) + (p[1] - p[3]).powi(2)).sqrt()
            * ((p[2] - p[4]).powi(2) + (p[3] - p[5]).powi(2)).sqrt();
        let a2 = (x2 - x1) * (y2 - y1);
        let s = if a2 > 0.0 { (a1 / a2).sqrt() } else { 1.0 };
        let w = s * (x2 - x1) + 1.0;
        let h = s * (y2 - y1) + 1.0;
        BBox {
            x: cx - (w - 1.0) / 2.0,
            y: cy - (h - 1.0) / 2.0,
            w,
            h,
        }
    }
}
