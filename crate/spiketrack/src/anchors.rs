//! pysot's anchors (`pysot/utils/anchor.py` and `SiamRPNTracker.generate_anchor`).
//!
//! For each ratio `r` and scale `s`: `ws = floor(sqrt(stride^2 / r))`, `hs = floor(ws r)`, anchor
//! `(w, h) = (ws s, hs s)`. Centres sit on the score grid relative to the crop centre:
//! `ori = -(S / 2) * stride`, `c = ori + stride * i`. Flattened order is anchor-major:
//! `index = a * S * S + y * S + x`.

use crate::model::AnchorConfig;

/// One anchor: centre and size in search-crop pixels relative to the crop centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Centre x.
    pub cx: f32,
    /// Centre y.
    pub cy: f32,
    /// Width.
    pub w: f32,
    /// Height.
    pub h: f32,
}

/// The anchor shapes `(w, h)` for `cfg`, in ratio-major order.
///
/// ```
/// use spiketrack::anchors::anchor_shapes;
/// use spiketrack::model::AnchorConfig;
/// let cfg = AnchorConfig { stride: 8, ratios: vec![0.33, 0.5, 1.0, 2.0, 3.0], scales: vec![8.0] };
/// assert_eq!(anchor_shapes(&cfg), vec![(104.0, 32.0), (88.0, 40.0), (64.0, 64.0), (40.0, 80.0), (32.0, 96.0)]);
/// ```
pub fn anchor_shapes(cfg: &AnchorConfig) -> Vec<(f32, f32)> {
    let size = (cfg.stride * cfg.stride) as f64;
    let mut out = Vec::new();
    for &r in &cfg.ratios {
        let ws = (size / r).sqrt().floor();
        let hs = (ws * r).floor();
        for &s in &cfg.scales {
            out.push(((ws * s) as f32, (hs * s) as f32));
        }
    }
    out
}

/// All anchors of an `S x S` score map, anchor-major.
pub fn generate(cfg: &AnchorConfig, score_size: usize) -> Vec<Anchor> {
    let ori = -((score_size / 2) as f32) * cfg.stride as f32;
    let mut out = Vec::with_capacity(anchor_shapes(cfg).len() * score_size * score_size);
    for (w, h) in anchor_shapes(cfg) {
        for y in 0..score_size {
            for x in 0..score_size {
                out.push(Anchor {
                    cx: ori + (cfg.stride * x) as f32,
                    cy: ori + (cfg.stride * y) as f32,
                    w,
                    h,
                });
            }
        }
    }
    out
}

/// `outer(hanning(S), hanning(S))` tiled over the anchors (numpy's `hanning`:
/// `0.5 - 0.5 cos(2 pi n / (S - 1))`).
pub fn cosine_window(score_size: usize, anchors: usize) -> Vec<f64> {
    let han: Vec<f64> = if score_size == 1 {
        vec![1.0]
    } else {
        (0..score_size)
            .map(|n| {
                0.5 - 0.5 * (2.0 * std::f64::consts::PI * n as f64 / (score_size - 1) as f64).cos()
            })
            .collect()
    };
    let mut w = Vec::with_capacity(anchors * score_size * score_size);
    for _ in 0..anchors {
        for y in 0..score_size {
            for x in 0..score_size {
                w.push(han[y] * han[x]);
            }
        }
    }
    w
}
