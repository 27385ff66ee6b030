//! 2-D convolution with stride, zero padding, dilation and groups (incl. depthwise).
//!
//! `y[o, i, j] = b[o] + sum_{c in group(o), u, v} W[o, c, u, v] * x[c, i*s - p + u*d, j*s - p + v*d]`
//! with `x = 0` outside the input; `H_out = (H + 2p - d (k - 1) - 1) / s + 1`.

use crate::error::{Error, Result};
use crate::nn::gemm::gemm_acc;
use crate::nn::wide::host_wide;
use ndarray::{Array1, Array3, Array4};
use std::sync::OnceLock;

/// A convolution layer: weights `[C_out, C_in / groups, K_h, K_w]`, optional bias `[C_out]`.
#[derive(Debug, Clone)]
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
    /// The weights as synapse columns for event-driven accumulation (`snn::synapse`), scaled by the
    /// value each input channel's spike carries: built on first use and kept with that scale.
    pub(crate) columns: OnceLock<(Vec<f32>, Vec<f32>)>,
    /// Where its input neurons land (`snn::landing`), for the first two input sizes it meets.
    pub(crate) landing: [OnceLock<crate::snn::landing::Landing>; 2],
}

impl PartialEq for Conv2d {
    /// The layer's parameters (not its cached synapse columns).
    fn eq(&self, o: &Conv2d) -> bool {
        (
            &self.weight,
            &self.bias,
            self.stride,
            self.padding,
            self.dilation,
            self.groups,
        ) == (
            &o.weight, &o.bias, o.stride, o.padding, o.dilation, o.groups,
        )
    }
}

impl Conv2d {
    /// The same convolution with no bias.
    pub fn without_bias(&self) -> Conv2d {
        Conv2d {
            bias: None,
            columns: OnceLock::new(),
            landing: Default::default(),
            ..self.clone()
        }
    }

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
            columns: OnceLock::new(),
            landing: Default::default(),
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
        let out = self.forward_chw(xs, h, w, oh, ow)?;
        Array3::from_shape_vec((self.out_channels(), oh, ow), out).map_err(|e| Error::Shape {
            op: "conv2d",
            detail: e.to_string(),
        })
    }

    /// [`Conv2d::forward`] on a `[C_in, H, W]` slice: `[C_out, H_out, W_out]` flattened.
    pub(crate) fn forward_slice(&self, xs: &[f32], h: usize, w: usize) -> Result<Vec<f32>> {
        if xs.len() != self.in_channels() * h * w {
            return Err(Error::Shape {
                op: "conv2d",
                detail: format!(
                    "input of {} values for {} channels of {h}x{w}",
                    xs.len(),
                    self.in_channels()
                ),
            });
        }
        let (oh, ow) = self.out_size(h, w)?;
        self.forward_chw(xs, h, w, oh, ow)
    }

    fn forward_chw(
        &self,
        xs: &[f32],
        h: usize,
        w: usize,
        oh: usize,
        ow: usize,
    ) -> Result<Vec<f32>> {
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
        Ok(out)
    }

    /// Whether each output channel sees one input channel (`groups = C_in = C_out`).
    pub fn is_depthwise(&self) -> bool {
        self.weight.dim().1 == 1 && self.groups == self.out_channels()
    }
}

/// One channel of a square `K x K` depthwise conv added into its output plane `dst` (`ow` wide):
/// cell `(i, j)` reads `taps[u][v][i q + j]` (the phase grid's row pitch `q`) and adds
/// `0 + sum_u (w[u][0] x_u0 + w[u][1] x_u1 + ...)`, the sum of [`depthwise_body`]'s row passes in
/// their order, kept in a register.
#[inline(always)]
fn square_rows<const K: usize>(
    dst: &mut [f32],
    wc: &[f32],
    taps: [[&[f32]; K]; K],
    q: usize,
    ow: usize,
) {
    if wc.len() < K * K {
        return;
    }
    for (i, row) in dst.chunks_exact_mut(ow).enumerate() {
        let m0 = i * q;
        let Some(x) = cut(&taps, m0, ow) else {
            return;
        };
        // blocks of LANES cells (fixed-size arrays, so that the block vectorises), then the rest
        let mut j = 0;
        while j + LANES <= ow {
            let mut a = [0f32; LANES];
            for u in 0..K {
                let mut r = [0f32; LANES];
                for v in 0..K {
                    let wt = wc[u * K + v];
                    let Ok(xv) = <&[f32; LANES]>::try_from(&x[u][v][j..j + LANES]) else {
                        return;
                    };
                    if v == 0 {
                        for l in 0..LANES {
                            r[l] = wt * xv[l];
                        }
                    } else {
                        for l in 0..LANES {
                            r[l] += wt * xv[l];
                        }
                    }
                }
                for l in 0..LANES {
                    a[l] += r[l];
                }
            }
            for (y, a) in row[j..j + LANES].iter_mut().zip(a) {
                *y += a;
            }
            j += LANES;
        }
        for (jj, y) in row.iter_mut().enumerate().skip(j) {
            let mut a = 0.0f32;
            for u in 0..K {
                let mut r = wc[u * K] * x[u][0][jj];
                for v in 1..K {
                    r += wc[u * K + v] * x[u][v][jj];
                }
                a += r;
            }
            *y += a;
        }
    }
}

/// Cells per block of [`square_rows`].
const LANES: usize = 16;

/// Each tap's `n` inputs from `m0` on (`None` past a tap's end).
#[inline(always)]
fn cut<'a, const K: usize>(
    taps: &[[&'a [f32]; K]; K],
    m0: usize,
    n: usize,
) -> Option<[[&'a [f32]; K]; K]> {
    let mut out = [[&[][..]; K]; K];
    for (o, t) in out.iter_mut().zip(taps) {
        for (o, t) in o.iter_mut().zip(t) {
            *o = t.get(m0..m0 + n)?;
        }
    }
    Some(out)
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
/// GEMM per group, [`gemm_acc`](crate::nn::gemm).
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

/// Depthwise conv (one input channel per output channel) as whole-plane axpys.
///
/// Each channel's zero-padded input is split into its `s x s` stride phases
/// `P_ab[i, j] = x_pad[i s + a, j s + b]`, all with the same row pitch `Q = ceil((W + 2p) / s)`.
/// Tap `(u, v)` then reads phase `((u d) % s, (v d) % s)` shifted by `((u d) / s, (v d) / s)`, so
/// for every output `(i, j)` at flat index `i Q + j` the tap is one contiguous multiply-add over the
/// plane: `acc[m] += W[u, v] P[m + (u d / s) Q + v d / s]`. The columns `j >= W_out` of `acc` are
/// padding and are dropped. A kernel row's taps are summed before they reach `acc`
/// (`acc += sum_v W[u, v] P_v`), so `acc` is read and written once per kernel row.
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
    // channels in parts, one per thread (crate::par)
    let (_, _, kh, kw) = cv.weight.dim();
    let work = out.len() * kh * kw;
    crate::par::for_parts(out, oh * ow, work, |c0, part| {
        depthwise_wide(cv, xs, h, w, ws, (c0, part), oh, ow)
    })
}

host_wide!(
    #[allow(clippy::too_many_arguments)]
    fn depthwise_wide(
        cv: &Conv2d,
        xs: &[f32],
        h: usize,
        w: usize,
        ws: &[f32],
        out: (usize, &mut [f32]),
        oh: usize,
        ow: usize,
    ) = depthwise_body
);

/// Channels `c0 .. c0 + out.len() / (H_out W_out)` of [`depthwise_kernel`] into `out` (their planes).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn depthwise_body(
    cv: &Conv2d,
    xs: &[f32],
    h: usize,
    w: usize,
    ws: &[f32],
    (c0, out): (usize, &mut [f32]),
    oh: usize,
    ow: usize,
) {
    let (_, _, kh, kw) = cv.weight.dim();
    let (s, p, d) = (cv.stride, cv.padding, cv.dilation);
    if oh == 0 || ow == 0 {
        return;
    }
    let (ph, pw) = (h + 2 * p, w + 2 * p);
    let (rows, q) = (ph.div_ceil(s), pw.div_ceil(s));
    let plane_len = rows * q;
    // every phase of one channel, [s][s][rows][q]
    let mut phases = vec![0f32; s * s * plane_len];
    let len = (oh - 1) * q + ow;
    let mut acc = vec![0f32; len];
    // the input's column `ix` lands in phase `b` at column `j` (the same for every row)
    let cols: Vec<usize> = (0..w)
        .map(|ix| ((ix + p) % s) * plane_len + (ix + p) / s)
        .collect();
    // every channel writes the same cells of `phases`; the padding around them stays zero
    for (k, dst) in out.chunks_exact_mut(oh * ow).enumerate() {
        let c = c0 + k;
        let Some(src) = xs.get(c * h * w..(c + 1) * h * w) else {
            return;
        };
        for (iy, row) in src.chunks_exact(w).enumerate() {
            let py = iy + p;
            let base = (py % s) * s * plane_len + (py / s) * q;
            if s == 1 {
                phases[base + p..base + p + w].copy_from_slice(row);
            } else {
                for (&col, &v) in cols.iter().zip(row) {
                    phases[base + col] = v;
                }
            }
        }
        let wc = &ws[c * kh * kw..(c + 1) * kh * kw];
        // the tap `(u, v)`'s inputs for every output cell, on the padded phase grid (`len` cells)
        let tap = |u: usize, v: usize| {
            let (a, du) = ((u * d) % s, (u * d) / s);
            let (b, dv) = ((v * d) % s, (v * d) / s);
            let off = (a * s + b) * plane_len + du * q + dv;
            &phases[off..off + len]
        };
        if kh == 3 && kw == 3 && !cfg!(target_arch = "wasm32") {
            // 3x3 kernels natively: each output cell's sum in a register, row by row of the kernel
            // in the order of the loop below (`0 + row_0 + row_1 + row_2`, each row's taps left to
            // right): the same value without a pass over a buffer per kernel row, 10-12 % faster
            // (`benches/kernels.rs`); 5x5 kernels ran 5 % slower that way, and under V8 both ran
            // slower (simd128), so they keep the row passes
            square_rows::<3>(
                dst,
                wc,
                [0, 1, 2].map(|u| [0, 1, 2].map(|v| tap(u, v))),
                q,
                ow,
            );
            continue;
        }
        acc.fill(0.0);
        for u in 0..kh {
            let wr = &wc[u * kw..(u + 1) * kw];
            let tap = |v: usize| tap(u, v);
            match kw {
                3 => {
                    let (x0, x1, x2) = (tap(0), tap(1), tap(2));
                    for (m, y) in acc.iter_mut().enumerate() {
                        *y += wr[0] * x0[m] + wr[1] * x1[m] + wr[2] * x2[m];
                    }
                }
                5 => {
                    let (x0, x1, x2, x3, x4) = (tap(0), tap(1), tap(2), tap(3), tap(4));
                    for (m, y) in acc.iter_mut().enumerate() {
                        *y += wr[0] * x0[m]
                            + wr[1] * x1[m]
                            + wr[2] * x2[m]
                            + wr[3] * x3[m]
                            + wr[4] * x4[m];
                    }
                }
                _ => {
                    for (v, &wt) in wr.iter().enumerate() {
                        for (y, &x) in acc.iter_mut().zip(tap(v)) {
                            *y += wt * x;
                        }
                    }
                }
            }
        }
        for (i, row) in dst.chunks_exact_mut(ow).enumerate() {
            for (y, &a) in row.iter_mut().zip(&acc[i * q..i * q + ow]) {
                *y += a;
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
            cig in 1usize..4, cog in 1usize..6, groups in 1usize..4, k in 1usize..6,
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

    /// The depthwise kernel's 3x3 path (each cell's sum in a register, blocks of [`LANES`] cells;
    /// natively) and its row passes (5x5, and everything in wasm) give the bits of its definition
    /// in the row-pass order, `b + (0 + sum_u
    /// (w_u0 x_u0 + w_u1 x_u1 + ...))`, a padded tap reading 0, on planes wide enough for the
    /// blocks and their tails, with strides, padding and dilation.
    #[test]
    fn square_depthwise_sums_in_the_row_pass_order_bit_for_bit() {
        for (k, s, p, d, h, w) in [
            (3, 1, 1, 1, 37, 41),
            (3, 2, 1, 1, 40, 35),
            (5, 1, 2, 1, 33, 50),
            (5, 2, 2, 1, 36, 39),
            (3, 1, 2, 2, 20, 19),
            (5, 1, 0, 1, 21, 40),
        ] {
            let c = 3;
            let seed = (k * 100 + s * 10 + p) as u64;
            let wt = Array4::from_shape_vec((c, 1, k, k), lcg(seed, c * k * k)).unwrap();
            let b = Array1::from_vec(lcg(seed ^ 1, c));
            let cv = Conv2d::new(wt.clone(), Some(b.clone()), s, p, d, c).unwrap();
            let x = Array3::from_shape_vec((c, h, w), lcg(seed ^ 2, c * h * w)).unwrap();
            let got = cv.forward(&x).unwrap();
            let (oh, ow) = cv.out_size(h, w).unwrap();
            for ch in 0..c {
                for i in 0..oh {
                    for j in 0..ow {
                        let at = |u: usize, v: usize| {
                            let iy = (i * s + u * d) as i64 - p as i64;
                            let ix = (j * s + v * d) as i64 - p as i64;
                            let inside =
                                iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w;
                            if inside {
                                x[[ch, iy as usize, ix as usize]]
                            } else {
                                0.0
                            }
                        };
                        let mut a = 0.0f32;
                        for u in 0..k {
                            let mut r = wt[[ch, 0, u, 0]] * at(u, 0);
                            for v in 1..k {
                                r += wt[[ch, 0, u, v]] * at(u, v);
                            }
                            a += r;
                        }
                        let want = b[ch] + a;
                        assert_eq!(
                            got[[ch, i, j]].to_bits(),
                            want.to_bits(),
                            "k {k} s {s} p {p} d {d}: channel {ch} cell ({i}, {j})"
                        );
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
