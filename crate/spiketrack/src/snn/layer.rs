//! Spike trains and the spiking versions of the layers.
//!
//! A spike of channel `c` carries the value `scale[c]` (the threshold of the neuron that emitted it:
//! threshold balancing, equivalent to the weight normalisation `W_hat = W lambda_pre / lambda`).
//! A convolution over spikes needs no multiplications: every spike at `(c, y, x)` adds the weight
//! slice `scale[c] * W[:, c, u, v]` to the outputs it reaches. The work is exactly the accumulate
//! operations (ACs) the energy model counts: `sum over spikes of (C_out / groups) * valid taps`.
//!
//! The spike trains themselves ([`SpikeTrain`], [`OnOffPair`]) live in [`crate::snn::train`] and are
//! re-exported here.

use crate::error::{Error, Result};
use crate::nn::{Conv2d, Pool};
use ndarray::Array3;

pub use crate::snn::train::{OnOffPair, SpikeTrain};

/// Exact accumulate count of a conv over per-neuron spike counts `counts` (`[C, H, W]` flattened):
/// `sum_{c,y,x} counts * taps_y(y) * taps_x(x) * C_out / groups` ([`crate::snn::landing`]).
pub fn conv_acs(conv: &Conv2d, counts: &[u32], h: usize, w: usize) -> u64 {
    if conv.out_size(h, w).is_err() {
        return 0;
    }
    let cog = conv.out_channels() / conv.groups;
    crate::snn::landing::landing(conv, h, w).acs_of_counts(counts, cog)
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
        for c in 0..train.c {
            let g = c / cig;
            for y in 0..h {
                for x in 0..w {
                    if !train.fired(t, (c * h + y) * w + x) {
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
    let acs = conv_acs(conv, train.counts(), h, w);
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
        for (k, &b) in counts.iter_mut().zip(&bits) {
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
                        out.set(t, (c * oh + i) * ow + j, bits[best.1] != 0);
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
            for step in 0..t { for i in 0..ci * h * w { train.set(step, i, next() % 3 == 0); } }
            let (cur, acs) = spike_conv(&conv, &train).unwrap();
            let (oh, ow) = conv.out_size(h, w).unwrap();
            let mut brute = 0u64;
            for step in 0..t {
                let dense = crate::nn::conv::reference::conv2d(&conv, &train.dense_step(step));
                for (a, b) in cur[step].iter().zip(dense.iter()) {
                    prop_assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()));
                }
                for c in 0..ci { for y in 0..h { for x in 0..w {
                    if !train.fired(step, (c * h + y) * w + x) { continue; }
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
            tr.set(t, 0, t % 3 != 2); // A at (0, 0): rate 2/3
            tr.set(t, 1, t % 3 == 2); // B at (0, 1): rate 1/3, fires when A is silent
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
}
