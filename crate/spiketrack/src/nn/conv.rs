//! 2-D convolution with stride, zero padding, dilation and groups (incl. depthwise).
//!
//! `y[o, i, j] = b[o] + sum_{c in group(o), u, v} W[o, c, u, v] * x[c, i*s - p + u*d, j*s - p + v*d]`
//! with `x = 0` outside the input; `H_out = (H + 2p - d (k - 1) - 1) / s + 1`.

use crate::error::{Error, Result};
use ndarray::{Array1, Array3, Array4};

/// A convolution layer: weights `[C_out, C_in / groups, K_h, K_w]`, optional bias `[C_out]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Conv2d {
    /// Weights `[C_out, C_in / groups, K_h, K_w]`.
    pub weight: Array4<f32>,
    /// Bias `[C_out]`, or none.
    pub bias: Option<Array1<f32>>,
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (both axes, both sides).
    pub padding: usize,
    /// Dilation (both axes).
    pub dilation: usize,
    /// Number of groups: `C_in / groups` input channels feed each output channel.
    pub groups: usize,
}

impl Conv2d {
    /// A validated convolution.
    ///
    /// ```
    /// use ndarray::{Array3, Array4};
    /// use spiketrack::nn::Conv2d;
    /// // A 1x1 conv that sums two channels.
    /// let conv = Conv2d::new(Array4::ones((1, 2, 1, 1)), None, 1, 0, 1, 1).unwrap();
    /// let x = Array3::from_shape_vec((2, 1, 2), vec![1.0, 2.0, 10.0, 20.0]).unwrap();
    /// assert_eq!(conv.forward(&x).unwrap().into_raw_vec_and_offset().0, vec![11.0, 22.0]);
    /// ```
    pub fn new(
        weight: Array4<f32>,
        bias: Option<Array1<f32>>,
        stride: usize,
        padding: usize,
        dilation: usize,
        groups: usize,
    ) -> Result<Self> {
        let (co, _, kh, kw) = weight.dim();
        let bad = |d: String| {
            Err(Error::Shape {
                op: "conv2d",
                detail: d,
            })
        };
        if stride == 0 || dilation == 0 || groups == 0 || kh == 0 || kw == 0 || co == 0 {
            return bad(format!("stride {stride}, dilation {dilation}, groups {groups}, kernel {kh}x{kw}, C_out {co}"));
        }
        if co % groups != 0 {
            return bad(format!("C_out {co} not divisible by groups {groups}"));
        }
        if let Some(b) = &bias {
            if b.len() != co {
                return bad(format!(
                    "bias has {} values for {co} output channels",
                    b.len()
                ));
            }
        }
        let weight = weight.as_standard_layout().into_owned();
        Ok(Conv2d {
            weight,
            bias,
            stride,
            padding,
            dilation,
            groups,
        })
    }

    /// Input channels expected.
    pub fn in_channels(&self) -> usize {
        self.weight.dim().1 * self.groups
    }
    /// Output channels produced.
    pub fn out_channels(&self) -> usize {
        self.weight.dim().0
    }
    /// Kernel size `(K_h, K_w)`.
    pub fn kernel(&self) -> (usize, usize) {
        let d = self.weight.dim();
        (d.2, d.3)
    }

    /// Output spatial size for an `h x w` input.
    pub fn out_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let (kh, kw) = self.kernel();
        let span_h = self.dilation * (kh - 1) + 1;
        let span_w = self.dilation * (kw - 1) + 1;
        let (ph, pw) = (h + 2 * self.padding, w + 2 * self.padding);
        if ph < span_h || pw < span_w {
            return Err(Error::Shape {
                op: "conv2d",
                detail: format!("input {h}x{w} smaller than kernel span {span_h}x{span_w}"),
            });
        }
        Ok((
            (ph - span_h) / self.stride + 1,
            (pw - span_w) / self.stride + 1,
        ))
    }

    /// Multiply-accumulates of one dense pass over an `h x w` input:
    /// `C_out * H_out * W_out * (C_in / groups) * K_h * K_w`.
    pub fn macs(&self, h: usize, w: usize) -> u64 {
        let (oh, ow) = self.out_size(h, w).unwrap_or((0, 0));
        let (co, cig, kh, kw) = self.weight.dim();
        (co * oh * ow * cig * kh * kw) as u64
    }

    /// Fan-out of one input element: how many multiply-accumulates it enters in a dense pass,
    /// `(C_out / groups) * K_h * K_w` (ignoring borders and stride; used for AC counts of interior spikes).
    pub fn fan_out(&self) -> u64 {
        let (co, _, kh, kw) = self.weight.dim();
        ((co / self.groups) * kh * kw) as u64
    }

    fn check_input(&self, x: &Array3<f32>) -> Result<(usize, usize, usize, usize)> {
        let (c, h, w) = x.dim();
        if c != self.in_channels() {
            return Err(Error::Shape {
                op: "conv2d",
                detail: format!(
                    "input has {c} channels, layer expects {}",
                    self.in_channels()
                ),
            });
        }
        let (oh, ow) = self.out_size(h, w)?;
        Ok((h, w, oh, ow))
    }

    /// The convolution of `x` (`[C_in, H, W]`) -> `[C_out, H_out, W_out]`.
    pub fn forward(&self, x: &Array3<f32>) -> Result<Array3<f32>> {
        let (h, w, oh, ow) = self.check_input(x)?;
        let x = x.as_standard_layout();
        let xs = x.as_slice().ok_or(Error::Shape {
            op: "conv2d",
            detail: "non-contiguous input".into(),
        })?;
        let co = self.out_channels();
        let mut out = vec![0f32; co * oh * ow];
        for (o, plane) in out.chunks_exact_mut(oh * ow).enumerate() {
            let b = self.bias.as_ref().map_or(0.0, |b| b[o]);
            plane.fill(b);
        }
        let cig = self.weight.dim().1;
        let depthwise = cig == 1 && self.groups == co;
        let ws = self.weight.as_slice().ok_or(Error::Shape {
            op: "conv2d",
            detail: "non-contiguous weight".into(),
        })?;
        if depthwise {
            depthwise_kernel(self, xs, h, w, ws, &mut out, oh, ow);
        } else {
            gemm_kernel(self, xs, h, w, ws, &mut out, oh, ow);
        }
        Array3::from_shape_vec((co, oh, ow), out).map_err(|e| Error::Shape {
            op: "conv2d",
            detail: e.to_string(),
        })
    }
}

/// For each kernel tap, the output positions `[lo, hi)` whose input index `o*s - p + t*d` is inside `0..n`.
#[inline]
fn valid_range(n: usize, on: usize, s: usize, p: usize, t: usize, d: usize) -> (usize, usize) {
    let off = t * d; // input index = o*s + off - p
    let lo = if off >= p { 0 } else { (p - off).div_ceil(s) };
    // o*s + off - p <= n - 1  <=>  o <= (n - 1 + p - off) / s
    let hi = if n + p > off {
        ((n - 1 + p - off) / s + 1).min(on)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// Grouped dense conv as im2col rows (1x1 stride-1 convs use the input itself) and a register-tiled
/// GEMM per group, [`gemm_acc`].
#[allow(clippy::too_many_arguments)]
fn gemm_kernel(
    cv: &Conv2d,
    xs: &[f32],
    h: usize,
    w: usize,
    ws: &[f32],
    out: &mut [f32],
    oh: usize,
    ow: usize,
) {
    let (co, cig, kh, kw) = cv.weight.dim();
    let cog = co / cv.groups;
    let (s, p, d) = (cv.stride, cv.padding, cv.dilation);
    let n = oh * ow;
    let k_len = cig * kh * kw;
    let pointwise = kh == 1 && kw == 1 && s == 1 && p == 0;
    let mut col = if pointwise {
        Vec::new()
    } else {
        vec![0f32; k_len * n]
    };
    for g in 0..cv.groups {
        let x_g = &xs[g * cig * h * w..(g + 1) * cig * h * w];
        let col_ref: &[f32] = if pointwise {
            x_g
        } else {
            col.fill(0.0);
            for c in 0..cig {
                for u in 0..kh {
                    let (ylo, yhi) = valid_range(h, oh, s, p, u, d);
                    for v in 0..kw {
                        let (xlo, xhi) = valid_range(w, ow, s, p, v, d);
                        if xlo >= xhi {
                            continue;
                        }
                        let row = &mut col[((c * kh + u) * kw + v) * n..][..n];
                        for oy in ylo..yhi {
                            let iy = oy * s + u * d - p;
                            let src = &x_g[c * h * w + iy * w..][..w];
                            let dst = &mut row[oy * ow..][..ow];
                            if s == 1 {
                                let ix0 = xlo + v * d - p;
                                dst[xlo..xhi].copy_from_slice(&src[ix0..ix0 + (xhi - xlo)]);
                            } else {
                                for ox in xlo..xhi {
                                    dst[ox] = src[ox * s + v * d - p];
                                }
                            }
                        }
                    }
                }
            }
            &col
        };
        let out_g = &mut out[g * cog * n..(g + 1) * cog * n];
        let w_g = &ws[g * cog * k_len..(g + 1) * cog * k_len];
        gemm_acc(out_g, w_g, col_ref, cog, k_len, n);
    }
}

/// Output channels per register tile of [`gemm_acc`].
const MR: usize = 4;
/// Output positions per register tile of [`gemm_acc`] (two 4-lane vectors per channel: SSE or simd128).
const NR: usize = 8;

/// `out[o, i] += sum_k w[o, k] * col[k, i]` (`out: [m, n]`, `w: [m, k]`, `col: [k, n]`, row-major).
///
/// Register-tiled: `MR x NR` accumulators stay in registers while `k` runs, fed by packed panels
/// (`NR` columns of `col` contiguous per `k`; `MR` weights contiguous per `k`), so each tile
/// reads `k (MR + NR)` floats for `k MR NR` multiply-adds instead of streaming the output rows once
/// per `k`. The fixed-size inner loops vectorise to 4-lane SSE natively and to wasm simd128.
fn gemm_acc(out: &mut [f32], w: &[f32], col: &[f32], m: usize, k: usize, n: usize) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    let mb = m.div_ceil(MR);
    // weights packed as [mb][k][MR], zero rows past m
    let mut wp = vec![0f32; mb * k * MR];
    for o in 0..m {
        let (b, r) = (o / MR, o % MR);
        for (kk, &v) in w[o * k..(o + 1) * k].iter().enumerate() {
            wp[(b * k + kk) * MR + r] = v;
        }
    }
    let mut cp = vec![0f32; k * NR];
    let mut i0 = 0;
    while i0 < n {
        let nr = NR.min(n - i0);
        // the column panel [k][NR], zero-padded past n
        for kk in 0..k {
            let src = &col[kk * n + i0..kk * n + i0 + nr];
            let dst = &mut cp[kk * NR..kk * NR + NR];
            dst[..nr].copy_from_slice(src);
            dst[nr..].fill(0.0);
        }
        for b in 0..mb {
            let mut acc = [[0f32; NR]; MR];
            let wb = &wp[b * k * MR..(b + 1) * k * MR];
            for (wk, ck) in wb.chunks_exact(MR).zip(cp.chunks_exact(NR)) {
                for r in 0..MR {
                    let wr = wk[r];
                    for j in 0..NR {
                        acc[r][j] += wr * ck[j];
                    }
                }
            }
            for (r, a) in acc.iter().enumerate() {
                let o = b * MR + r;
                if o >= m {
                    break;
                }
                for (y, v) in out[o * n + i0..o * n + i0 + nr].iter_mut().zip(a) {
                    *y += v;
                }
            }
        }
        i0 += NR;
    }
}

/// Depthwise conv (one input channel per output channel), direct loops over valid output ranges.
#[allow(clippy::too_many_arguments)]
fn depthwise_kernel(
    cv: &Conv2d,
    xs: &[f32],
    h: usize,
    w: usize,
    ws: &[f32],
    out: &mut [f32],
    oh: usize,
    ow: usize,
) {
    let (co, _, kh, kw) = cv.weight.dim();
    let (s, p, d) = (cv.stride, cv.padding, cv.dilation);
    for c in 0..co {
        let src = &xs[c * h * w..(c + 1) * h * w];
        let dst = &mut out[c * oh * ow..(c + 1) * oh * ow];
        for u in 0..kh {
            let (ylo, yhi) = valid_range(h, oh, s, p, u, d);
            for v in 0..kw {
                let (xlo, xhi) = valid_range(w, ow, s, p, v, d);
                if xlo >= xhi {
                    continue;
                }
                let wt = ws[(c * kh + u) * kw + v];
                for oy in ylo..yhi {
                    let iy = oy * s + u * d - p;
                    let srow = &src[iy * w..(iy + 1) * w];
                    let drow = &mut dst[oy * ow..(oy + 1) * ow];
                    if s == 1 {
                        let ix0 = xlo + v * d - p;
                        for (y, &xv) in drow[xlo..xhi].iter_mut().zip(&srow[ix0..ix0 + (xhi - xlo)])
                        {
                            *y += wt * xv;
                        }
                    } else {
                        for ox in xlo..xhi {
                            drow[ox] += wt * srow[ox * s + v * d - p];
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod reference {
    use super::*;
    /// The definition, literally: six nested loops.
    pub fn conv2d(cv: &Conv2d, x: &Array3<f32>) -> Array3<f32> {
        let (_, h, w) = x.dim();
        let (oh, ow) = cv.out_size(h, w).unwrap();
        let (co, cig, kh, kw) = cv.weight.dim();
        let cog = co / cv.groups;
        let mut y = Array3::zeros((co, oh, ow));
        for o in 0..co {
            let g = o / cog;
            for i in 0..oh {
                for j in 0..ow {
                    let mut acc = cv.bias.as_ref().map_or(0.0, |b| b[o]) as f64;
                    for c in 0..cig {
                        for u in 0..kh {
                            for v in 0..kw {
                                let iy =
                                    (i * cv.stride + u * cv.dilation) as i64 - cv.padding as i64;
                                let ix =
                                    (j * cv.stride + v * cv.dilation) as i64 - cv.padding as i64;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    acc += cv.weight[[o, c, u, v]] as f64
                                        * x[[g * cig + c, iy as usize, ix as usize]] as f64;
                                }
                            }
                        }
                    }
                    y[[o, i, j]] = acc as f32;
                }
            }
        }
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn lcg(seed: u64, n: usize) -> Vec<f32> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn fast_conv_matches_reference(
            cig in 1usize..4, cog in 1usize..6, groups in 1usize..4, k in 1usize..4,
            s in 1usize..4, p in 0usize..3, d in 1usize..3, h in 1usize..12, w in 1usize..12,
            bias in any::<bool>(), seed in any::<u64>(), dw in any::<bool>(),
        ) {
            let (cig, cog) = if dw { (1, 1) } else { (cig, cog) };
            let (ci, co) = (cig * groups, cog * groups);
            let wt = Array4::from_shape_vec((co, cig, k, k), lcg(seed, co * cig * k * k)).unwrap();
            let b = bias.then(|| Array1::from_vec(lcg(seed ^ 1, co)));
            let cv = Conv2d::new(wt, b, s, p, d, groups).unwrap();
            let x = Array3::from_shape_vec((ci, h, w), lcg(seed ^ 2, ci * h * w)).unwrap();
            match cv.out_size(h, w) {
                Err(_) => prop_assert!(cv.forward(&x).is_err()),
                Ok(_) => {
                    let fast = cv.forward(&x).unwrap();
                    let slow = reference::conv2d(&cv, &x);
                    prop_assert_eq!(fast.dim(), slow.dim());
                    for (a, b) in fast.iter().zip(slow.iter()) {
                        prop_assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{} vs {}", a, b);
                    }
                }
            }
        }
    }

    #[test]
    fn rejects_bad_shapes() {
        assert!(Conv2d::new(Array4::zeros((3, 1, 3, 3)), None, 1, 0, 1, 2).is_err());
        assert!(Conv2d::new(Array4::zeros((2, 1, 3, 3)), None, 0, 0, 1, 1).is_err());
        let cv = Conv2d::new(Array4::zeros((2, 1, 3, 3)), None, 1, 0, 1, 1).unwrap();
        assert!(cv.forward(&Array3::zeros((2, 5, 5))).is_err());
        assert!(cv.forward(&Array3::zeros((1, 2, 5))).is_err());
        assert_eq!(cv.macs(5, 5), 2 * 9 * 9);
    }
}
