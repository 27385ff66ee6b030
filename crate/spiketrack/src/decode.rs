//! Decoding the RPN maps (pysot's `_convert_score` and `_convert_bbox`).
//!
//! * score: `softmax(cls[a], cls[A + a])[1]` per anchor and position;
//! * box: `x = dx w_a + x_a`, `y = dy h_a + y_a`, `w = exp(dw) w_a`, `h = exp(dh) h_a`, where
//!   `dx, dy, dw, dh` are the channel blocks `loc[0..A], loc[A..2A], loc[2A..3A], loc[3A..4A]`.

use crate::anchors::Anchor;
use crate::error::{Error, Result};
use crate::nn::softmax2;
use ndarray::Array3;

/// Foreground probability per anchor (anchor-major), from `cls` `[2A, S, S]`.
pub fn scores(cls: &Array3<f32>, anchors: usize) -> Result<Vec<f32>> {
    let (c, h, w) = cls.dim();
    if c != 2 * anchors {
        return Err(Error::Shape {
            op: "decode",
            detail: format!("cls has {c} channels for {anchors} anchors"),
        });
    }
    let mut out = Vec::with_capacity(anchors * h * w);
    for a in 0..anchors {
        for y in 0..h {
            for x in 0..w {
                out.push(softmax2(cls[[a, y, x]], cls[[anchors + a, y, x]]));
            }
        }
    }
    Ok(out)
}

/// Decoded boxes `(cx, cy, w, h)` in search-crop pixels relative to the crop centre, anchor-major.
pub fn boxes(loc: &Array3<f32>, anchors: &[Anchor], n_anchors: usize) -> Result<Vec<[f32; 4]>> {
    let (c, h, w) = loc.dim();
    if c != 4 * n_anchors || anchors.len() != n_anchors * h * w {
        return Err(Error::Shape {
            op: "decode",
            detail: format!("loc {:?} for {} anchors", loc.dim(), anchors.len()),
        });
    }
    let mut out = Vec::with_capacity(anchors.len());
    for a in 0..n_anchors {
        for y in 0..h {
            for x in 0..w {
                let an = &anchors[(a * h + y) * w + x];
                let (dx, dy, dw, dh) = (
                    loc[[a, y, x]],
                    loc[[n_anchors + a, y, x]],
                    loc[[2 * n_anchors + a, y, x]],
                    loc[[3 * n_anchors + a, y, x]],
                );
                out.push([
                    dx * an.w + an.cx,
                    dy * an.h + an.cy,
                    dw.exp() * an.w,
                    dh.exp() * an.h,
                ]);
            }
        }
    }
    Ok(out)
}

/// Boxes of an anchor-free head (NanoTrack's `_convert_bbox`): the point of cell `(y, x)` of an
/// `S x S` map sits at `(ori + stride x, ori + stride y)` with `ori = -(S / 2) stride` (the crop
/// centre is 0), and `loc = (l, t, r, b)` are its distances to the box sides, so
/// `box = ((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1)` with `x1 = px - l`, `y1 = py - t`,
/// `x2 = px + r`, `y2 = py + b`. Same flattened order as the score map: `y * S + x`.
pub fn point_boxes(loc: &Array3<f32>, stride: usize) -> Result<Vec<[f32; 4]>> {
    let (c, h, w) = loc.dim();
    if c != 4 || h != w {
        return Err(Error::Shape {
            op: "decode",
            detail: format!(
                "loc {:?} of an anchor-free head (expected [4, S, S])",
                loc.dim()
            ),
        });
    }
    let ori = -((w / 2) as f32) * stride as f32;
    let mut out = Vec::with_capacity(h * w);
    for y in 0..h {
        for x in 0..w {
            let (px, py) = (ori + (stride * x) as f32, ori + (stride * y) as f32);
            let (x1, y1) = (px - loc[[0, y, x]], py - loc[[1, y, x]]);
            let (x2, y2) = (px + loc[[2, y, x]], py + loc[[3, y, x]]);
            out.push([(x1 + x2) / 2.0, (y1 + y2) / 2.0, x2 - x1, y2 - y1]);
        }
    }
    Ok(out)
}

/// pysot's `change(r) = max(r, 1/r)`.
pub fn change(r: f64) -> f64 {
    r.max(1.0 / r)
}

/// pysot's `sz(w, h) = sqrt((w + p)(h + p))`, `p = (w + h) / 2`.
pub fn sz(w: f64, h: f64) -> f64 {
    let p = (w + h) * 0.5;
    ((w + p) * (h + p)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_boxes_follow_nanotrack_convert_bbox() {
        // S = 4, stride 16: points at -32, -16, 0, 16 on each axis
        let mut loc = Array3::<f32>::zeros((4, 4, 4));
        // cell (y 1, x 3) = point (16, -16): l 10, t 20, r 30, b 40
        for (c, v) in [10.0, 20.0, 30.0, 40.0].into_iter().enumerate() {
            loc[[c, 1, 3]] = v;
        }
        let b = point_boxes(&loc, 16).unwrap();
        assert_eq!(b.len(), 16);
        // x1 = 6, x2 = 46, y1 = -36, y2 = 24
        assert_eq!(b[4 + 3], [26.0, -6.0, 40.0, 60.0]);
        assert_eq!(b[0], [-32.0, -32.0, 0.0, 0.0]);
        assert!(point_boxes(&Array3::zeros((20, 4, 4)), 16).is_err());
        assert!(point_boxes(&Array3::zeros((4, 4, 5)), 16).is_err());
    }
}
