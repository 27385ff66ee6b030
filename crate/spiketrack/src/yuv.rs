//! Planar YUV to RGB, for camera streams (Y4M from `ffmpeg -f yuv4mpegpipe`).
//!
//! BT.601 with the range of the stream. Limited ("TV") range: `Y' = 255 (Y − 16) / 219`,
//! `Cb' = 255 (U − 128) / 224`, `Cr' = 255 (V − 128) / 224`; full range: `Y' = Y`, `Cb' = U − 128`,
//! `Cr' = V − 128`. Then `R = Y' + 1.402 Cr'`, `G = Y' − 0.344136 Cb' − 0.714136 Cr'`,
//! `B = Y' + 1.772 Cb'`, rounded and clamped to 0..=255. Subsampled chroma is taken from the
//! sample covering the pixel (nearest; chroma siting is ignored).
use crate::{Error, Result};

/// The range of the luma and chroma codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum YuvRange {
    /// Y in 16..=235, U/V in 16..=240 (ffmpeg's default for `yuv420p`).
    Limited,
    /// Y, U and V in 0..=255 (JPEG, `yuvj420p`).
    Full,
}

/// Chroma subsampling of a planar frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chroma {
    /// 4:2:0: U and V are `ceil(w/2) x ceil(h/2)`.
    C420,
    /// 4:2:2: U and V are `ceil(w/2) x h`.
    C422,
    /// 4:4:4: full-size U and V.
    C444,
    /// Luma only.
    Mono,
}

impl Chroma {
    /// Size of one chroma plane for a `w x h` frame.
    pub fn plane(self, w: usize, h: usize) -> (usize, usize) {
        match self {
            Chroma::C420 => (w.div_ceil(2), h.div_ceil(2)),
            Chroma::C422 => (w.div_ceil(2), h),
            Chroma::C444 => (w, h),
            Chroma::Mono => (0, 0),
        }
    }

    /// Bytes of one planar frame (Y then U then V).
    pub fn frame_len(self, w: usize, h: usize) -> usize {
        let (cw, ch) = self.plane(w, h);
        w * h + 2 * cw * ch
    }
}

fn clamp(v: f32) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

/// Converts one planar frame (`Y`, then `U`, then `V`) to packed RGB in `out` (resized to
/// `3 w h`). Errors when `data` is not exactly [`Chroma::frame_len`] bytes.
///
/// ```
/// use spiketrack::yuv::{planar_to_rgb, Chroma, YuvRange};
/// let mut rgb = Vec::new();
/// // 2x2 limited-range 4:2:0: black, white, and grey pixels; neutral chroma
/// planar_to_rgb(&[16, 235, 126, 126, 128, 128], 2, 2, Chroma::C420, YuvRange::Limited, &mut rgb).unwrap();
/// assert_eq!(&rgb[..6], &[0, 0, 0, 255, 255, 255]);
/// assert_eq!(rgb[6], 128);
/// ```
pub fn planar_to_rgb(
    data: &[u8],
    w: usize,
    h: usize,
    chroma: Chroma,
    range: YuvRange,
    out: &mut Vec<u8>,
) -> Result<()> {
    let need = chroma.frame_len(w, h);
    if data.len() != need {
        return Err(Error::FrameSize {
            expected: need,
            actual: data.len(),
            width: w,
            height: h,
            channels: 0,
        });
    }
    let (cw, ch) = chroma.plane(w, h);
    let (y, rest) = data.split_at(w * h);
    let (u, v) = rest.split_at(cw * ch);
    let (ys, yo, cs) = match range {
        YuvRange::Limited => (255.0 / 219.0, 16.0, 255.0 / 224.0),
        YuvRange::Full => (1.0, 0.0, 1.0),
    };
    out.clear();
    out.resize(3 * w * h, 0);
    for row in 0..h {
        let crow = match chroma {
            Chroma::C420 => row / 2,
            _ => row,
        };
        for col in 0..w {
            let l = (f32::from(y[row * w + col]) - yo) * ys;
            let (cb, cr) = if chroma == Chroma::Mono {
                (0.0, 0.0)
            } else {
                let ccol = if chroma == Chroma::C444 { col } else { col / 2 };
                let i = crow * cw + ccol;
                (
                    (f32::from(u[i]) - 128.0) * cs,
                    (f32::from(v[i]) - 128.0) * cs,
                )
            };
            let o = 3 * (row * w + col);
            out[o] = clamp(l + 1.402 * cr);
            out[o + 1] = clamp(l - 0.344_136 * cb - 0.714_136 * cr);
            out[o + 2] = clamp(l + 1.772 * cb);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_range_primaries() {
        // Full-range BT.601 red: Y=76, U=85, V=255 (JPEG's conversion of (255, 0, 0)).
        let mut rgb = Vec::new();
        planar_to_rgb(&[76, 85, 255], 1, 1, Chroma::C444, YuvRange::Full, &mut rgb).unwrap();
        assert!(rgb[0] >= 253 && rgb[1] <= 1 && rgb[2] <= 1, "{rgb:?}");
    }

    #[test]
    fn limited_range_round_trip_is_within_two_levels() {
        // RGB -> BT.601 limited-range YUV (ITU-R BT.601 integer-free form) -> RGB.
        let mut worst = 0i32;
        for r in (0..=255).step_by(15) {
            for g in (0..=255).step_by(15) {
                for b in (0..=255).step_by(15) {
                    let (rf, gf, bf) = (r as f64, g as f64, b as f64);
                    let y = 16.0 + (65.481 * rf + 128.553 * gf + 24.966 * bf) / 255.0;
                    let u = 128.0 + (-37.797 * rf - 74.203 * gf + 112.0 * bf) / 255.0;
                    let v = 128.0 + (112.0 * rf - 93.786 * gf - 18.214 * bf) / 255.0;
                    let px = [y.round() as u8, u.round() as u8, v.round() as u8];
                    let mut rgb = Vec::new();
                    planar_to_rgb(&px, 1, 1, Chroma::C444, YuvRange::Limited, &mut rgb).unwrap();
                    for (a, e) in rgb.iter().zip([r, g, b]) {
                        worst = worst.max((*a as i32 - e).abs());
                    }
                }
            }
        }
        assert!(worst <= 2, "worst channel error {worst}");
    }

    #[test]
    fn odd_sizes_and_wrong_lengths() {
        let mut rgb = Vec::new();
        let n = Chroma::C420.frame_len(3, 3);
        assert_eq!(n, 9 + 2 * 4);
        planar_to_rgb(
            &vec![128; n],
            3,
            3,
            Chroma::C420,
            YuvRange::Limited,
            &mut rgb,
        )
        .unwrap();
        assert_eq!(rgb.len(), 27);
        assert!(matches!(
            planar_to_rgb(
                &vec![0; n - 1],
                3,
                3,
                Chroma::C420,
                YuvRange::Limited,
                &mut rgb
            ),
            Err(Error::FrameSize { .. })
        ));
    }
}
