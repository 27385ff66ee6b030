//! pysot's `get_subwindow`: the square context crop around the target, resized to the network input.
//!
//! For a crop of side `sz` (an integer) centred at `pos`:
//! `c = (sz + 1) / 2`, `x_min = floor(pos.x - c + 0.5)`, `x_max = x_min + sz - 1` (same for y).
//! Pixels outside the frame take the frame's per-channel mean **truncated to u8** (pysot writes the
//! float mean into a `uint8` array). The `sz x sz` patch is resized to `model_sz` with OpenCV's
//! `cv2.resize` default (`INTER_LINEAR` on u8), reproduced bit-exactly here:
//!
//! * source coordinate `f = (d + 0.5) * s - 0.5` with `s = 1 / (model_sz / sz)` evaluated in f64 and
//!   rounded to f32; `i = floor(f)`, `a = f - i`; coefficients `round(2048 (1 - a))`, `round(2048 a)`;
//! * horizontally, `i < 0` clamps to `(0, a = 0)` and `i >= sz - 1` to `(sz - 1, a = 0)`;
//!   vertically the coefficients are *not* clamped, only the row indices are;
//! * rows are `S = p0 a0 + p1 a1` (integers, scale 2048), the output is
//!   `((S0 >> 4) b0 >> 16) + ((S1 >> 4) b1 >> 16) + 2 >> 2`, saturated to u8 (OpenCV's SIMD path);
//! * an exact 2x reduction becomes `INTER_AREA`: `(p00 + p01 + p10 + p11 + 2) >> 2`.
//!
//! The resize is only applied when `sz != model_sz`. The output is CHW float32 in **BGR** order, values
//! 0..255, as pysot feeds its networks. `tests/subwindow_cv2.rs` checks it byte-for-byte against
//! crops written by OpenCV 5.1 on real frames.

use crate::frame::{Frame, PixelFormat};
use ndarray::Array3;

/// Padding colour for pixels outside the frame: pysot's `channel_average` written into a u8 image
/// (truncation toward zero), BGR order.
pub fn pad_colour(mean_bgr: [f64; 3]) -> [u8; 3] {
    mean_bgr.map(|m| m.clamp(0.0, 255.0) as u8)
}

/// Round half to even, as Python's `round` on a float (pysot rounds crop sizes with it).
///
/// ```
/// use spiketrack::subwindow::round_half_even;
/// assert_eq!(round_half_even(2.5), 2.0);
/// assert_eq!(round_half_even(3.5), 4.0);
/// assert_eq!(round_half_even(-0.5), 0.0);
/// ```
pub fn round_half_even(x: f64) -> f64 {
    x.round_ties_even()
}

/// The geometry of one crop: its integer side `sz` and top-left corner in frame coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Left edge of the crop in the frame (may be negative).
    pub x_min: i64,
    /// Top edge of the crop in the frame (may be negative).
    pub y_min: i64,
    /// Side of the square crop in frame pixels (at least 1).
    pub sz: usize,
}

impl Window {
    /// pysot's window for centre `pos` and side `original_sz` (already rounded by the caller).
    pub fn new(pos: (f64, f64), original_sz: f64) -> Window {
        let sz = if original_sz.is_finite() && original_sz >= 1.0 {
            original_sz
        } else {
            1.0
        };
        let c = (sz + 1.0) / 2.0;
        let x_min = (pos.0 - c + 0.5).floor();
        let y_min = (pos.1 - c + 0.5).floor();
        let clampi = |v: f64| v.clamp(-(1i64 << 40) as f64, (1i64 << 40) as f64) as i64;
        Window {
            x_min: clampi(x_min),
            y_min: clampi(y_min),
            sz: sz.min((1u64 << 30) as f64) as usize,
        }
    }
}

/// Reads the crop's pixels (crop coordinates) as `C` channels, `pad` outside the frame.
struct Source<'a, const C: usize> {
    frame: &'a Frame<'a>,
    win: Window,
    pad: [u8; C],
}

impl<const C: usize> Source<'_, C> {
    /// Crop row `py` at crop columns `cols`, into `out` (cleared first): the first `C` channels of
    /// each frame pixel in BGR order, `pad` outside the frame.
    fn gather(&self, py: usize, cols: &[usize], out: &mut Vec<[u8; C]>) {
        out.clear();
        let (w, h) = (self.frame.width() as i64, self.frame.height() as i64);
        let y = self.win.y_min + py as i64;
        if y < 0 || y >= h {
            out.resize(cols.len(), self.pad);
            return;
        }
        let ch = self.frame.format().channels();
        let stride = self.frame.width() * ch;
        let row = &self.frame.data()[y as usize * stride..(y as usize + 1) * stride];
        // BGR channel k of a pixel is byte `order[k]` of it
        let order = match self.frame.format() {
            PixelFormat::Rgb | PixelFormat::Rgba => [2, 1, 0],
            PixelFormat::Bgr => [0, 1, 2],
            PixelFormat::Grey => [0, 0, 0],
        };
        out.extend(cols.iter().map(|&px| {
            let x = self.win.x_min + px as i64;
            if x < 0 || x >= w {
                self.pad
            } else {
                let p = &row[x as usize * ch..x as usize * ch + ch];
                std::array::from_fn(|k| p[order[k]])
            }
        }));
    }
}

/// The horizontal pass of the linear resize for a crop row, `p0 a0 + p1 a1` per output column,
/// remembering the last two rows it made (consecutive output rows mostly share source rows).
struct RowCache<const C: usize> {
    cols0: Vec<usize>,
    cols1: Vec<usize>,
    coeffs: Vec<(i32, i32)>,
    rows: [(Option<usize>, Vec<[i32; C]>); 2],
    p0: Vec<[u8; C]>,
    p1: Vec<[u8; C]>,
}

impl<const C: usize> RowCache<C> {
    fn new(xs: &[(i64, i32, i32)], last: i64) -> Self {
        RowCache {
            cols0: xs
                .iter()
                .map(|&(i, _, _)| i.clamp(0, last) as usize)
                .collect(),
            cols1: xs
                .iter()
                .map(|&(i, _, _)| (i + 1).clamp(0, last) as usize)
                .collect(),
            coeffs: xs.iter().map(|&(_, a0, a1)| (a0, a1)).collect(),
            rows: [(None, Vec::new()), (None, Vec::new())],
            p0: Vec::new(),
            p1: Vec::new(),
        }
    }

    /// Which of the two slots holds row `y` of `src`, computing it into the other slot if needed
    /// (`keep` is the slot not to evict).
    fn slot(&mut self, src: &Source<'_, C>, y: usize, keep: Option<usize>) -> usize {
        if let Some(k) = (0..2).find(|&k| self.rows[k].0 == Some(y)) {
            return k;
        }
        let k = match keep {
            Some(0) => 1,
            Some(_) => 0,
            None => (self.rows[0].0.is_some() && self.rows[1].0.is_none()) as usize,
        };
        src.gather(y, &self.cols0, &mut self.p0);
        src.gather(y, &self.cols1, &mut self.p1);
        let row = &mut self.rows[k].1;
        row.clear();
        row.extend(
            self.p0
                .iter()
                .zip(&self.p1)
                .zip(&self.coeffs)
                .map(|((p0, p1), &(a0, a1))| {
                    std::array::from_fn(|c| p0[c] as i32 * a0 + p1[c] as i32 * a1)
                }),
        );
        self.rows[k].0 = Some(y);
        k
    }
}

/// One axis of OpenCV's fixed-point linear interpolation: source index and coefficients per output.
fn linear_coeffs(src: usize, dst: usize, clamp: bool) -> Vec<(i64, i32, i32)> {
    let scale = 1.0 / (dst as f64 / src as f64);
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut i = f.floor() as i64;
            let mut a = f - i as f32;
            if clamp {
                if i < 0 {
                    i = 0;
                    a = 0.0;
                }
                if i >= src as i64 - 1 {
                    i = src as i64 - 1;
                    a = 0.0;
                }
            }
            let a0 = ((1.0f32 - a) * 2048.0).round_ties_even() as i32;
            let a1 = (a * 2048.0).round_ties_even() as i32;
            (i, a0, a1)
        })
        .collect()
}

/// The crop of `src` (side `src.win.sz`) resized to `model_sz` like `cv2.resize`, written pixel by
/// pixel through `put(dx, dy, value)`.
fn resize<const C: usize>(
    src: &Source<'_, C>,
    model_sz: usize,
    mut put: impl FnMut(usize, usize, [u8; C]),
) {
    let sz = src.win.sz;
    let mut buf = Vec::with_capacity(2 * model_sz);
    if sz == model_sz {
        let cols: Vec<usize> = (0..model_sz).collect();
        for dy in 0..model_sz {
            src.gather(dy, &cols, &mut buf);
            for (dx, &v) in buf.iter().enumerate() {
                put(dx, dy, v);
            }
        }
    } else if sz == 2 * model_sz {
        let cols: Vec<usize> = (0..sz).collect();
        let mut below = Vec::with_capacity(sz);
        for dy in 0..model_sz {
            src.gather(2 * dy, &cols, &mut buf);
            src.gather(2 * dy + 1, &cols, &mut below);
            for dx in 0..model_sz {
                let (a, b) = (buf[2 * dx], buf[2 * dx + 1]);
                let (c, d) = (below[2 * dx], below[2 * dx + 1]);
                let v = std::array::from_fn(|k| {
                    ((a[k] as u32 + b[k] as u32 + c[k] as u32 + d[k] as u32 + 2) >> 2) as u8
                });
                put(dx, dy, v);
            }
        }
    } else {
        let xs = linear_coeffs(sz, model_sz, true);
        let ys = linear_coeffs(sz, model_sz, false);
        let last = sz as i64 - 1;
        let mut cache = RowCache::<C>::new(&xs, last);
        for (dy, &(i, b0, b1)) in ys.iter().enumerate() {
            let k0 = cache.slot(src, i.clamp(0, last) as usize, None);
            let k1 = cache.slot(src, (i + 1).clamp(0, last) as usize, Some(k0));
            let (r0, r1) = (&cache.rows[k0].1, &cache.rows[k1].1);
            for (dx, (h0, h1)) in r0.iter().zip(r1).enumerate() {
                let v = std::array::from_fn(|k| {
                    let s = (((h0[k] >> 4) * b0) >> 16) + (((h1[k] >> 4) * b1) >> 16);
                    ((s + 2) >> 2).clamp(0, 255) as u8
                });
                put(dx, dy, v);
            }
        }
    }
}

/// pysot's `get_subwindow`: crop `win` out of `frame` (padding with `pad`), resize to
/// `model_sz x model_sz` like `cv2.resize`, return CHW f32 BGR.
pub fn get_subwindow(frame: &Frame<'_>, win: Window, model_sz: usize, pad: [u8; 3]) -> Array3<f32> {
    let src = Source { frame, win, pad };
    let mut out = Array3::<f32>::zeros((3, model_sz, model_sz));
    let plane = model_sz * model_sz;
    let buf = out.as_slice_mut().unwrap_or(&mut []);
    if buf.len() != 3 * plane {
        return out;
    }
    resize(&src, model_sz, |dx, dy, v| {
        let i = dy * model_sz + dx;
        buf[i] = v[0] as f32;
        buf[plane + i] = v[1] as f32;
        buf[2 * plane + i] = v[2] as f32;
    });
    out
}

/// [`get_subwindow`] of a one-plane map (a motion map as a grey frame): padded with 0 (no activity
/// outside the frame), same window and resize as the RGB crop (channel 0 of it), returned as
/// `model_sz x model_sz`.
pub fn get_subwindow_map(map: &Frame<'_>, win: Window, model_sz: usize) -> ndarray::Array2<f32> {
    let src = Source {
        frame: map,
        win,
        pad: [0],
    };
    let mut out = ndarray::Array2::<f32>::zeros((model_sz, model_sz));
    let buf = out.as_slice_mut().unwrap_or(&mut []);
    if buf.len() != model_sz * model_sz {
        return out;
    }
    resize(&src, model_sz, |dx, dy, v| {
        buf[dy * model_sz + dx] = v[0] as f32
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::PixelFormat;

    /// The resize written pixel by pixel (each output row recomputes both source rows).
    fn resize_reference(
        frame: &Frame<'_>,
        win: Window,
        model_sz: usize,
        pad: [u8; 3],
    ) -> Vec<[u8; 3]> {
        let px = |x: usize, y: usize| -> [u8; 3] {
            let (x, y) = (win.x_min + x as i64, win.y_min + y as i64);
            if x < 0 || y < 0 || x >= frame.width() as i64 || y >= frame.height() as i64 {
                pad
            } else {
                frame.bgr(x as usize, y as usize)
            }
        };
        let sz = win.sz;
        let mut out = Vec::new();
        for dy in 0..model_sz {
            for dx in 0..model_sz {
                out.push(if sz == model_sz {
                    px(dx, dy)
                } else if sz == 2 * model_sz {
                    let q = [
                        px(2 * dx, 2 * dy),
                        px(2 * dx + 1, 2 * dy),
                        px(2 * dx, 2 * dy + 1),
                        px(2 * dx + 1, 2 * dy + 1),
                    ];
                    std::array::from_fn(|k| {
                        ((q.iter().map(|p| p[k] as u32).sum::<u32>() + 2) >> 2) as u8
                    })
                } else {
                    let (xs, ys) = (
                        linear_coeffs(sz, model_sz, true),
                        linear_coeffs(sz, model_sz, false),
                    );
                    let last = sz as i64 - 1;
                    let (i, a0, a1) = xs[dx];
                    let (j, b0, b1) = ys[dy];
                    let h = |y: i64| -> [i32; 3] {
                        let y = y.clamp(0, last) as usize;
                        let (p0, p1) = (px(i as usize, y), px((i + 1).min(last) as usize, y));
                        std::array::from_fn(|k| p0[k] as i32 * a0 + p1[k] as i32 * a1)
                    };
                    let (h0, h1) = (h(j), h(j + 1));
                    std::array::from_fn(|k| {
                        let s = (((h0[k] >> 4) * b0) >> 16) + (((h1[k] >> 4) * b1) >> 16);
                        ((s + 2) >> 2).clamp(0, 255) as u8
                    })
                });
            }
        }
        out
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(150))]
        /// The row-cached resize equals the pixel-by-pixel one: every format, inside, across and
        /// outside the frame, shrinking, growing, 2x and 1x; the map crop is the RGB crop's channel 0.
        #[test]
        fn row_cached_resize_is_the_pixelwise_one(
            w in 1usize..40, h in 1usize..40, fmt in 0usize..4, x0 in -30i64..40, y0 in -30i64..40,
            sz in 1usize..60, model_sz in 1usize..30, two_x in proptest::prelude::any::<bool>(), seed in proptest::prelude::any::<u64>(),
        ) {
            let format = [PixelFormat::Rgb, PixelFormat::Rgba, PixelFormat::Bgr, PixelFormat::Grey][fmt];
            let mut r = seed | 1;
            let px: Vec<u8> = (0..w * h * format.channels()).map(|_| { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r as u8 }).collect();
            let f = Frame::new(&px, w, h, format).unwrap();
            let win = Window { x_min: x0, y_min: y0, sz: if two_x { 2 * model_sz } else { sz } };
            let pad = [11, 22, 33];
            let want = resize_reference(&f, win, model_sz, pad);
            let got = get_subwindow(&f, win, model_sz, pad);
            let plane = model_sz * model_sz;
            let g = got.as_slice().unwrap();
            for (i, v) in want.iter().enumerate() {
                proptest::prop_assert_eq!([g[i], g[plane + i], g[2 * plane + i]], v.map(|c| c as f32));
            }
            let want0 = resize_reference(&f, win, model_sz, [0, 0, 0]);
            let map = get_subwindow_map(&f, win, model_sz);
            for (a, v) in map.iter().zip(&want0) {
                proptest::prop_assert_eq!(*a, v[0] as f32);
            }
        }
    }

    #[test]
    fn half_even() {
        for (x, r) in [
            (0.5, 0.0),
            (1.5, 2.0),
            (2.5, 2.0),
            (140.5, 140.0),
            (141.5, 142.0),
            (2.4, 2.0),
            (2.6, 3.0),
        ] {
            assert_eq!(round_half_even(x), r, "{x}");
        }
    }

    #[test]
    fn window_matches_pysot_formula() {
        // sz = 4, pos = 10.2: c = 2.5, x_min = floor(10.2 - 2.5 + 0.5) = 8.
        let w = Window::new((10.2, 3.0), 4.0);
        assert_eq!((w.x_min, w.y_min, w.sz), (8, 1, 4));
    }

    #[test]
    fn padding_uses_truncated_mean_and_identity_copy() {
        let px: Vec<u8> = (0..4 * 4 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let f = Frame::new(&px, 4, 4, PixelFormat::Rgb).unwrap();
        let pad = pad_colour(f.channel_mean_bgr());
        let w = Window {
            x_min: -1,
            y_min: -1,
            sz: 3,
        };
        let c = get_subwindow(&f, w, 3, pad);
        // (0,0) of the crop is outside the frame -> pad; (1,1) is frame pixel (0,0): rgb 0,7,14 -> bgr.
        assert_eq!(
            [c[[0, 0, 0]], c[[1, 0, 0]], c[[2, 0, 0]]],
            pad.map(|v| v as f32)
        );
        assert_eq!([c[[0, 1, 1]], c[[1, 1, 1]], c[[2, 1, 1]]], [14.0, 7.0, 0.0]);
    }

    #[test]
    fn constant_image_stays_constant_through_resize() {
        let px = vec![77u8; 30 * 20 * 3];
        let f = Frame::new(&px, 30, 20, PixelFormat::Bgr).unwrap();
        for sz in [5, 13, 40, 254] {
            let c = get_subwindow(
                &f,
                Window {
                    x_min: 0,
                    y_min: 0,
                    sz,
                },
                127,
                [77; 3],
            );
            assert!(c.iter().all(|&v| v == 77.0), "sz {sz}");
        }
    }
}
