//! OpenCV's `cv2.resize(..., interpolation=INTER_AREA)` for 8-bit 3-channel images, written from its
//! definition (`modules/imgproc/src/resize.cpp`).
//!
//! With `s_x = W_src / W_dst`, `s_y = H_src / H_dst`:
//! * **shrinking on both axes** (`s_x >= 1` and `s_y >= 1`): each output pixel is the area average of
//!   the source over `[x s_x, (x + 1) s_x) x [y s_y, (y + 1) s_y)`, border pixels weighted by the
//!   fraction of them inside (`computeResizeAreaTab`: a fraction under 1e-3 is dropped; a cell is at
//!   most `W_src - x s_x` wide), in `f32`, rounded to nearest;
//! * **otherwise** (enlarging on either axis): bilinear interpolation with INTER_AREA's coefficients
//!   on both axes, `sx = floor(x s_x)`, `f = (x + 1) - (sx + 1) / s_x`, `f = 0` if `f <= 0`, else its
//!   fractional part; clamped at the borders; coefficients in 11-bit fixed point and the result
//!   rounded as OpenCV's scalar path does (its SIMD path may differ by one grey level).

use crate::error::{Error, Result};

/// `(source index, weight)` taps of each output pixel along one axis (area mode).
fn area_taps(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    // OpenCV's `scale_x = 1 / inv_scale_x`: products like `x scale` land on either side of an
    // integer as they do there
    let scale = 1.0 / (dst as f64 / src as f64);
    (0..dst)
        .map(|d| {
            let fs1 = d as f64 * scale;
            let fs2 = fs1 + scale;
            let cell = scale.min(src as f64 - fs1);
            let mut s1 = fs1.ceil() as usize;
            let s2 = (fs2.floor() as usize).min(src - 1);
            s1 = s1.min(s2);
            let mut taps = Vec::new();
            if s1 as f64 - fs1 > 1e-3 {
                taps.push((s1 - 1, ((s1 as f64 - fs1) / cell) as f32));
            }
            for s in s1..s2 {
                taps.push((s, (1.0 / cell) as f32));
            }
            if fs2 - s2 as f64 > 1e-3 {
                taps.push((s2, ((fs2 - s2 as f64).min(1.0).min(cell) / cell) as f32));
            }
            taps
        })
        .collect()
}

/// `(sx, alpha0, alpha1)` in 11-bit fixed point of each output pixel along one axis (linear mode
/// with INTER_AREA's coefficients).
fn linear_taps(src: usize, dst: usize) -> Vec<(usize, i32, i32)> {
    let inv = dst as f64 / src as f64;
    let scale = 1.0 / inv;
    (0..dst)
        .map(|d| {
            let mut sx = (d as f64 * scale).floor() as i64;
            let f = (d + 1) as f64 - (sx + 1) as f64 * inv;
            let mut f = if f <= 0.0 {
                0.0
            } else {
                (f - f.floor()) as f32
            };
            if sx < 0 {
                f = 0.0;
                sx = 0;
            }
            if sx + 1 >= src as i64 && sx >= src as i64 - 1 {
                f = 0.0;
                sx = src as i64 - 1;
            }
            let a0 = ((1.0 - f) * 2048.0).round() as i32;
            let a1 = (f * 2048.0).round() as i32;
            (sx.max(0) as usize, a0, a1)
        })
        .collect()
}

/// Resizes the interleaved 3-channel `src` (`sw x sh`) to `dw x dh` with INTER_AREA (module doc).
///
/// ```
/// use spiketrack::detect::resize::resize_area;
/// // a 2x2 block average
/// let src = [0u8, 0, 0, 10, 10, 10, 20, 20, 20, 30, 30, 30];
/// assert_eq!(resize_area(&src, 2, 2, 1, 1).unwrap(), vec![15, 15, 15]);
/// ```
pub fn resize_area(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Result<Vec<u8>> {
    if sw == 0 || sh == 0 || dw == 0 || dh == 0 {
        return Err(Error::EmptyFrame {
            width: sw.min(dw),
            height: sh.min(dh),
        });
    }
    if src.len() != sw * sh * 3 {
        return Err(Error::FrameSize {
            width: sw,
            height: sh,
            channels: 3,
            expected: sw * sh * 3,
            actual: src.len(),
        });
    }
    if sw == dw && sh == dh {
        return Ok(src.to_vec());
    }
    let mut out = vec![0u8; dw * dh * 3];
    if sw >= dw && sh >= dh {
        let (tx, ty) = (area_taps(sw, dw), area_taps(sh, dh));
        let mut row = vec![0f32; dw * 3];
        let mut acc = vec![0f32; dw * 3];
        for (y, ys) in ty.iter().enumerate() {
            acc.iter_mut().for_each(|v| *v = 0.0);
            for &(sy, wy) in ys {
                let line = &src[sy * sw * 3..(sy + 1) * sw * 3];
                for (x, xs) in tx.iter().enumerate() {
                    let mut s = [0f32; 3];
                    for &(sx, wx) in xs {
                        for (k, v) in s.iter_mut().enumerate() {
                            *v += line[sx * 3 + k] as f32 * wx;
                        }
                    }
                    row[x * 3..x * 3 + 3].copy_from_slice(&s);
                }
                for (a, &r) in acc.iter_mut().zip(&row) {
                    *a += r * wy;
                }
            }
            for (o, &a) in out[y * dw * 3..(y + 1) * dw * 3].iter_mut().zip(&acc) {
                *o = a.round_ties_even().clamp(0.0, 255.0) as u8;
            }
        }
        return Ok(out);
    }
    let (tx, ty) = (linear_taps(sw, dw), linear_taps(sh, dh));
    // horizontal pass of one source row: `a0 p[sx] + a1 p[sx + 1]` (scaled by 2048)
    let hrow = |sy: usize| -> Vec<i32> {
        let line = &src[sy * sw * 3..(sy + 1) * sw * 3];
        let mut r = vec![0i32; dw * 3];
        for (x, &(sx, a0, a1)) in tx.iter().enumerate() {
            let sx1 = (sx + 1).min(sw - 1);
            for k in 0..3 {
                r[x * 3 + k] = line[sx * 3 + k] as i32 * a0 + line[sx1 * 3 + k] as i32 * a1;
            }
        }
        r
    };
    for (y, &(sy, b0, b1)) in ty.iter().enumerate() {
        let (r0, r1) = (hrow(sy), hrow((sy + 1).min(sh - 1)));
        for (i, o) in out[y * dw * 3..(y + 1) * dw * 3].iter_mut().enumerate() {
            let v = (r0[i] as i64 * b0 as i64 + r1[i] as i64 * b1 as i64 + (1 << 21)) >> 22;
            *o = v.clamp(0, 255) as u8;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain definition of the area average: integrate the source over each output cell with
    /// exact overlaps (no 1e-3 rule), in f64.
    fn reference(src: &[u8], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f64> {
        let (sx, sy) = (sw as f64 / dw as f64, sh as f64 / dh as f64);
        let overlap = |a: f64, b: f64, i: usize| (b.min(i as f64 + 1.0) - a.max(i as f64)).max(0.0);
        let mut out = Vec::new();
        for y in 0..dh {
            for x in 0..dw {
                for k in 0..3 {
                    let (x0, x1, y0, y1) = (
                        x as f64 * sx,
                        (x + 1) as f64 * sx,
                        y as f64 * sy,
                        (y + 1) as f64 * sy,
                    );
                    let mut s = 0.0;
                    for j in 0..sh {
                        for i in 0..sw {
                            s += overlap(x0, x1, i)
                                * overlap(y0, y1, j)
                                * src[(j * sw + i) * 3 + k] as f64;
                        }
                    }
                    out.push(s / (sx * sy));
                }
            }
        }
        out
    }

    #[test]
    fn area_average_is_the_integral() {
        let (sw, sh, dw, dh) = (23, 17, 7, 5);
        let src: Vec<u8> = (0..sw * sh * 3).map(|i| ((i * 37) % 251) as u8).collect();
        let got = resize_area(&src, sw, sh, dw, dh).unwrap();
        for (g, r) in got.iter().zip(reference(&src, sw, sh, dw, dh)) {
            assert!((*g as f64 - r).abs() <= 0.5 + 1e-3, "{g} vs {r}");
        }
    }

    #[test]
    fn constant_images_stay_constant_and_bad_sizes_fail() {
        for (sw, sh, dw, dh) in [(10, 10, 3, 7), (3, 4, 20, 9), (40, 5, 7, 11)] {
            let src = vec![77u8; sw * sh * 3];
            assert!(resize_area(&src, sw, sh, dw, dh)
                .unwrap()
                .iter()
                .all(|&v| v == 77));
        }
        assert!(resize_area(&[0; 5], 2, 1, 1, 1).is_err());
        assert!(resize_area(&[], 0, 1, 1, 1).is_err());
    }
}
