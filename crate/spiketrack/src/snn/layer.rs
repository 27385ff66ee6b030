//! Spike trains and the spiking versions of the layers.
//!
//! A spike of channel `c` carries the value `scale[c]` (the threshold of the neuron that emitted it:
//! threshold balancing, equivalent to the weight normalisation `W_hat = W lambda_pre / lambda`).
//! A convolution over spikes needs no multiplications: every spike at `(c, y, x)` adds the weight
//! slice `scale[c] * W[:, c, u, v]` to the outputs it reaches. The work is exactly the accumulate
//! operations (ACs) the energy model counts: `sum over spikes of (C_out / groups) * valid taps`.

use crate::error::{Error, Result};
use crate::nn::{Conv2d, Pool};
use ndarray::Array3;

/// A binary spike train over `T` steps of a `[C, H, W]` population.
#[derive(Debug, Clone, PartialEq)]
pub struct SpikeTrain {
    /// Timesteps.
    pub t: usize,
    /// Channels.
    pub c: usize,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// `bits[((t * C + c) * H + y) * W + x]` is 1 when that neuron fired at step `t`.
    pub bits: Vec<u8>,
    /// Value carried by one spike of each channel.
    pub scale: Vec<f32>,
}

impl SpikeTrain {
    /// An all-silent train.
    pub fn silent(t: usize, c: usize, h: usize, w: usize, scale: Vec<f32>) -> Self {
        SpikeTrain {
            t,
            c,
            h,
            w,
            bits: vec![0; t * c * h * w],
            scale,
        }
    }
    /// The spikes of step `t`, `[C, H, W]` flattened.
    pub fn step(&self, t: usize) -> &[u8] {
        let n = self.c * self.h * self.w;
        &self.bits[t * n..(t + 1) * n]
    }
    /// Total number of spikes.
    pub fn count(&self) -> u64 {
        self.bits.iter().map(|&b| b as u64).sum()
    }
    /// Spikes per neuron over all steps, `[C, H, W]`.
    pub fn counts(&self) -> Vec<u32> {
        let n = self.c * self.h * self.w;
        let mut k = vec![0u32; n];
        for t in 0..self.t {
            for (a, &b) in k.iter_mut().zip(self.step(t)) {
                *a += b as u32;
            }
        }
        k
    }
    /// Rate decoding: `scale[c] * (spikes / T)` per neuron.
    pub fn rate(&self) -> Array3<f32> {
        self.rate_of(&self.counts())
    }
    /// [`SpikeTrain::rate`] from this train's [`SpikeTrain::counts`], for a caller that needs both.
    pub(crate) fn rate_of(&self, k: &[u32]) -> Array3<f32> {
        let hw = self.h * self.w;
        let inv_t = 1.0 / self.t.max(1) as f32;
        let v = k
            .iter()
            .take(self.c * hw)
            .enumerate()
            .map(|(i, &n)| n as f32 * self.scale[i / hw] * inv_t)
            .collect();
        Array3::from_shape_vec((self.c, self.h, self.w), v)
            .unwrap_or_else(|_| Array3::zeros((0, 0, 0)))
    }
    /// The value of step `t` as a dense tensor (`scale[c]` where a spike is, else 0).
    pub fn dense_step(&self, t: usize) -> Array3<f32> {
        let hw = self.h * self.w;
        let v = self
            .step(t)
            .iter()
            .enumerate()
            .map(|(i, &b)| if b != 0 { self.scale[i / hw] } else { 0.0 })
            .collect();
        Array3::from_shape_vec((self.c, self.h, self.w), v)
            .unwrap_or_else(|_| Array3::zeros((0, 0, 0)))
    }
    /// Keeps the window `[y0, y0 + hh) x [x0, x0 + ww)`: neurons outside it never transmit
    /// (the paper's synaptic inhibition for pysot's centre crop, Eq. 11).
    pub fn inhibit_outside(&self, y0: usize, x0: usize, hh: usize, ww: usize) -> SpikeTrain {
        let mut out = SpikeTrain::silent(self.t, self.c, hh, ww, self.scale.clone());
        for t in 0..self.t {
            for c in 0..self.c {
                for y in 0..hh {
                    let src = ((t * self.c + c) * self.h + y0 + y) * self.w + x0;
                    let dst = ((t * self.c + c) * hh + y) * ww;
                    out.bits[dst..dst + ww].copy_from_slice(&self.bits[src..src + ww]);
                }
            }
        }
        out
    }
}

/// For input row `y`, the number of kernel taps that land on an output (used for exact AC counts).
fn valid_taps(n: usize, on: usize, s: usize, p: usize, k: usize, d: usize) -> Vec<u64> {
    (0..n)
        .map(|y| {
            (0..k)
                .filter(|&u| {
                    let t = y as i64 + p as i64 - (u * d) as i64;
                    t >= 0 && t % s as i64 == 0 && ((t / s as i64) as usize) < on
                })
                .count() as u64
        })
        .collect()
}

/// Exact accumulate count of a conv over per-neuron spike counts `counts` (`[C, H, W]` flattened):
/// `sum_{c,y,x} counts * taps_y(y) * taps_x(x) * C_out / groups`.
pub fn conv_acs(conv: &Conv2d, counts: &[u32], h: usize, w: usize) -> u64 {
    let Ok((oh, ow)) = conv.out_size(h, w) else {
        return 0;
    };
    let (co, _, kh, kw) = conv.weight.dim();
    let ty = valid_taps(h, oh, conv.stride, conv.padding, kh, conv.dilation);
    let tx = valid_taps(w, ow, conv.stride, conv.padding, kw, conv.dilation);
    let cog = (co / conv.groups) as u64;
    let mut acs = 0u64;
    for (i, &n) in counts.iter().enumerate() {
        if n != 0 {
            let y = (i / w) % h;
            let x = i % w;
            acs += n as u64 * ty[y] * tx[x] * cog;
        }
    }
    acs
}

/// Event-driven convolution of every step of `train`: returns the input current of each step,
/// `I[t] = b + conv(spikes[t] * scale)`, and the number of accumulates performed.
pub fn spike_conv(conv: &Conv2d, train: &SpikeTrain) -> Result<(Vec<Array3<f32>>, u64)> {
    let (h, w) = (train.h, train.w);
    if train.c != conv.in_channels() || train.scale.len() != train.c {
        return Err(Error::Shape {
            op: "spike conv",
            detail: format!(
                "{} channels into a layer of {}",
                train.c,
                conv.in_channels()
            ),
        });
    }
    let (oh, ow) = conv.out_size(h, w)?;
    let (co, cig, kh, kw) = conv.weight.dim();
    let cog = co / conv.groups;
    let (s, p, d) = (
        conv.stride as i64,
        conv.padding as i64,
        conv.dilation as i64,
    );
    // wt[c][u][v][o_local] = scale[c] * W[g*cog + o_local, c - g*cig, u, v]
    let mut wt = vec![0f32; train.c * kh * kw * cog];
    for c in 0..train.c {
        let g = c / cig;
        for u in 0..kh {
            for v in 0..kw {
                for o in 0..cog {
                    wt[((c * kh + u) * kw + v) * cog + o] =
                        train.scale[c] * conv.weight[[g * cog + o, c - g * cig, u, v]];
                }
            }
        }
    }
    let bias: Vec<f32> = (0..co)
        .map(|o| conv.bias.as_ref().map_or(0.0, |b| b[o]))
        .collect();
    let mut currents = Vec::with_capacity(train.t);
    let mut hwc = vec![0f32; oh * ow * co];
    for t in 0..train.t {
        for px in hwc.chunks_exact_mut(co) {
            px.copy_from_slice(&bias);
        }
        let bits = train.step(t);
        for c in 0..train.c {
            let g = c / cig;
            for y in 0..h {
                let row = &bits[(c * h + y) * w..(c * h + y + 1) * w];
                for (x, &b) in row.iter().enumerate() {
                    if b == 0 {
                        continue;
                    }
                    for u in 0..kh {
                        let ty = y as i64 + p - u as i64 * d;
                        if ty < 0 || ty % s != 0 || ty / s >= oh as i64 {
                            continue;
                        }
                        let oy = (ty / s) as usize;
                        for v in 0..kw {
                            let tx = x as i64 + p - v as i64 * d;
                            if tx < 0 || tx % s != 0 || tx / s >= ow as i64 {
                                continue;
                            }
                            let ox = (tx / s) as usize;
                            let src = &wt[((c * kh + u) * kw + v) * cog..][..cog];
                            let dst = &mut hwc[(oy * ow + ox) * co + g * cog..][..cog];
                            for (a, &b) in dst.iter_mut().zip(src) {
                                *a += b;
                            }
                        }
                    }
                }
            }
        }
        let mut chw = Array3::<f32>::zeros((co, oh, ow));
        if let Some(out) = chw.as_slice_mut() {
            for (i, px) in hwc.chunks_exact(co).enumerate() {
                for (o, &v) in px.iter().enumerate() {
                    out[o * oh * ow + i] = v;
                }
            }
        }
        currents.push(chw);
    }
    let acs = conv_acs(conv, &train.counts(), h, w);
    Ok((currents, acs))
}

/// Max pooling of a spike train gated by spike counts (Rueckauer et al. 2017): at each step the
/// window passes the spike of the neuron that has fired most so far (ties: first in the window), so
/// the output rate converges to the maximum input rate instead of the OR of the window.
pub fn spike_max_pool(train: &SpikeTrain, p: Pool) -> Result<SpikeTrain> {
    let (oh, ow) = p.out_size(train.h, train.w)?;
    let mut out = SpikeTrain::silent(train.t, train.c, oh, ow, train.scale.clone());
    let (h, w) = (train.h, train.w);
    let mut counts = vec![0u32; train.c * h * w];
    for t in 0..train.t {
        let bits = train.step(t);
        for (k, &b) in counts.iter_mut().zip(bits) {
            *k += b as u32;
        }
        for c in 0..train.c {
            for i in 0..oh {
                for j in 0..ow {
                    let (ys, xs) = p.window(h, w, i, j);
                    let mut best = (0u32, 0usize, false);
                    for y in ys {
                        for x in xs.clone() {
                            let idx = (c * h + y) * w + x;
                            if !best.2 || counts[idx] > best.0 {
                                best = (counts[idx], idx, true);
                            }
                        }
                    }
                    if best.2 {
                        out.bits[((t * train.c + c) * oh + i) * ow + j] = bits[best.1];
                    }
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, Array4};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(120))]
        /// The event-driven conv equals the dense conv of each step, and its AC count equals the
        /// number of (spike, valid tap, output channel) triples counted by brute force.
        #[test]
        #[allow(clippy::needless_range_loop)]
        fn spike_conv_matches_dense(
            cig in 1usize..3, cog in 1usize..4, groups in 1usize..3, k in 1usize..4, s in 1usize..3,
            p in 0usize..2, d in 1usize..3, h in 3usize..9, w in 3usize..9, t in 1usize..4, seed in any::<u64>(),
        ) {
            let (ci, co) = (cig * groups, cog * groups);
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let wt = Array4::from_shape_fn((co, cig, k, k), |_| (next() % 1000) as f32 / 500.0 - 1.0);
            let b = Array1::from_shape_fn(co, |_| (next() % 100) as f32 / 100.0);
            let conv = Conv2d::new(wt, Some(b), s, p, d, groups).unwrap();
            prop_assume!(conv.out_size(h, w).is_ok());
            let mut train = SpikeTrain::silent(t, ci, h, w, (0..ci).map(|c| 0.5 + c as f32).collect());
            for bit in train.bits.iter_mut() { *bit = (next() % 3 == 0) as u8; }
            let (cur, acs) = spike_conv(&conv, &train).unwrap();
            let (oh, ow) = conv.out_size(h, w).unwrap();
            let mut brute = 0u64;
            for step in 0..t {
                let dense = crate::nn::conv::reference::conv2d(&conv, &train.dense_step(step));
                for (a, b) in cur[step].iter().zip(dense.iter()) {
                    prop_assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()));
                }
                for c in 0..ci { for y in 0..h { for x in 0..w {
                    if train.bits[((step * ci + c) * h + y) * w + x] == 0 { continue; }
                    for u in 0..k { for v in 0..k {
                        let ty = y as i64 + p as i64 - (u * d) as i64;
                        let tx = x as i64 + p as i64 - (v * d) as i64;
                        if ty >= 0 && tx >= 0 && ty % s as i64 == 0 && tx % s as i64 == 0
                            && ((ty / s as i64) as usize) < oh && ((tx / s as i64) as usize) < ow {
                            brute += cog as u64;
                        }
                    }}
                }}}
            }
            prop_assert_eq!(acs, brute);
        }
    }

    #[test]
    fn gated_max_pool_follows_the_busiest_neuron() {
        // Two neurons in one window: A fires every step, B every other step. The OR would fire every
        // step too; make B fire on steps where A is silent to tell them apart.
        let mut tr = SpikeTrain::silent(6, 1, 2, 2, vec![1.0]);
        for t in 0..6 {
            tr.bits[t * 4] = (t % 3 != 2) as u8; // A at (0, 0): rate 2/3
            tr.bits[t * 4 + 1] = (t % 3 == 2) as u8; // B at (0, 1): rate 1/3, fires when A is silent
        }
        let out = spike_max_pool(
            &tr,
            Pool {
                kernel: 2,
                stride: 2,
                padding: 0,
            },
        )
        .unwrap();
        assert_eq!(out.count(), 4); // A's rate, not the OR's 6
    }

    #[test]
    fn inhibition_keeps_only_the_window() {
        let mut tr = SpikeTrain::silent(1, 1, 4, 4, vec![1.0]);
        tr.bits.iter_mut().for_each(|b| *b = 1);
        let kept = tr.inhibit_outside(1, 1, 2, 2);
        assert_eq!((kept.h, kept.w, kept.count()), (2, 2, 4));
    }
}
