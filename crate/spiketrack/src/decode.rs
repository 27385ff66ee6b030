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

/// pysot's `change(r) = max(r, 1/r)`.
pub fn change(r: f64) -> f64 {
    r.max(1.0 / r)
}

/// pysot's `sz(w, h) = sqrt((w + p)(h + p))`, `p = (w + h) / 2`.
pub fn sz(w: f64, h: f64) -> f64 {
    let p = (w + h) * 0.5;
    ((w + p) * (h + p)).sqrt()
}
