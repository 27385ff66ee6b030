//! Synapses on the global clock: one step's spikes of a population, the per-step currents they
//! drive, and the event-driven accumulation between them.
//!
//! A spike of channel `c` at `(y, x)` adds its synapse column `scale[c] W[o, c, u, v]` (all output
//! channels `o` of its group, contiguous) to the output `(oy, ox)` of every tap `(u, v)` that lands
//! (`oy s = y + p - u d`): no multiplications, and the work is exactly the accumulates (ACs) the energy
//! model counts. The adds run over output channels several lanes at a time (SSE2 or AVX2 natively,
//! simd128 in wasm), so the currents of event-driven convs are `[H, W, C]` (channel fastest). A
//! depthwise conv has a single output channel per spike and tap, so it is evaluated as a dense conv
//! of the step's value map in the spikes' own layout (`snn::depthwise`); its ACs are still counted per spike and landing tap
//! (`snn::landing`), as an event-driven chip performs them. OFF spikes (the negative half of an
//! ON/OFF pair) subtract the column. (The value types live in `snn::step`.)

use crate::error::{Error, Result};
use crate::nn::wide::host_wide;
use crate::nn::Conv2d;
use crate::snn::depthwise::{counts_value, depthwise_hwc};
use crate::snn::landing::landing;
pub use crate::snn::step::{add_into, sub_into, Layout, StepMap, StepSpikes};
pub(crate) use crate::snn::step::{for_each_run, for_each_split, split};

/// The synapse columns of `conv` for input spikes carrying `scale[c]`: `cols[((c kh + u) kw + v) cog
/// + o] = scale[c] W[g cog + o, c - g cig, u, v]` (`cog = C_out / groups`, `g` the group of `c`).
fn build_columns(conv: &Conv2d, scale: &[f32]) -> Vec<f32> {
    let (co, cig, kh, kw) = conv.weight.dim();
    let cog = co / conv.groups;
    let cin = cig * conv.groups;
    let mut cols = vec![0f32; cin * kh * kw * cog];
    for c in 0..cin {
        let g = c / cig;
        let s = scale.get(c).copied().unwrap_or(0.0);
        for u in 0..kh {
            for v in 0..kw {
                let dst = &mut cols[((c * kh + u) * kw + v) * cog..][..cog];
                for (o, d) in dst.iter_mut().enumerate() {
                    *d = s * conv.weight[[g * cog + o, c - g * cig, u, v]];
                }
            }
        }
    }
    cols
}

/// `conv`'s synapse columns for `scale`: cached in the conv for the first scale it meets (a layer is
/// always fed by the same population), built afresh for another.
fn columns<'c>(conv: &'c Conv2d, scale: &[f32]) -> std::borrow::Cow<'c, [f32]> {
    let (key, cols) = conv
        .columns
        .get_or_init(|| (scale.to_vec(), build_columns(conv, scale)));
    if key.as_slice() == scale {
        std::borrow::Cow::Borrowed(cols.as_slice())
    } else {
        std::borrow::Cow::Owned(build_columns(conv, scale))
    }
}

/// Exact accumulates of `conv` on the step's spikes: `sum over spikes of landing taps x C_out /
/// groups` (what an event-driven evaluation performs; [`crate::snn::landing`]).
pub fn spike_acs(conv: &Conv2d, s: &StepSpikes) -> Result<u64> {
    conv.out_size(s.h, s.w)?;
    let (co, _, kh, kw) = conv.weight.dim();
    let cog = (co / conv.groups) as u64;
    if kh == 1 && kw == 1 && conv.stride == 1 && conv.padding == 0 {
        // every spike lands on exactly one output
        return Ok(s.count() * cog);
    }
    let land = landing(conv, s.h, s.w);
    let hw = s.h * s.w;
    let mut n = 0u64;
    for list in [&s.on, &s.off] {
        match s.layout {
            // a run of the list: one pixel's spikes
            Layout::Hwc => for_each_run(list, s.c, |p, run| n += land.taps(p) * run.len() as u64),
            // a run: one channel's spikes, at pixels `i - start`
            Layout::Chw => for_each_run(list, hw, |ch, run| {
                let start = ch * hw;
                for &i in run {
                    n += land.taps(i as usize - start);
                }
            }),
        }
    }
    Ok(n * cog)
}

/// The current `conv` receives from one step's spikes, `I = b + W * value` (`[H_out, W_out, C_out]`
/// for an event-driven conv, `[C_out, H_out, W_out]` for a depthwise one), and the accumulates an
/// event-driven evaluation performs ([`spike_acs`]).
///
/// ```
/// use ndarray::{Array1, Array4};
/// use spiketrack::nn::Conv2d;
/// use spiketrack::snn::synapse::{accumulate, Layout, StepSpikes};
/// // 1x1 conv, 2 channels in, 2 out: W = [[1, 2], [3, 4]], b = [0.5, 0.5]
/// let w = Array4::from_shape_vec((2, 2, 1, 1), vec![1.0, 2.0, 3.0, 4.0]).unwrap();
/// let conv = Conv2d::new(w, Some(Array1::from(vec![0.5, 0.5])), 1, 0, 1, 1).unwrap();
/// // one pixel; channel 1 fired ON (value 2.0)
/// let s = StepSpikes { c: 2, h: 1, w: 1, layout: Layout::Hwc, on: vec![1], off: vec![], scale: vec![1.0, 2.0], counts: None };
/// let (cur, acs) = accumulate(&conv, &s).unwrap();
/// assert_eq!((cur.data, acs), (vec![0.5 + 2.0 * 2.0, 0.5 + 2.0 * 4.0], 2));
/// ```
pub fn accumulate(conv: &Conv2d, s: &StepSpikes) -> Result<(StepMap, u64)> {
    if s.c != conv.in_channels() || s.scale.len() != s.c {
        return Err(Error::Shape {
            op: "spike conv",
            detail: format!(
                "{} channels ({} scales) into a layer of {}",
                s.c,
                s.scale.len(),
                conv.in_channels()
            ),
        });
    }
    let (oh, ow) = conv.out_size(s.h, s.w)?;
    let co = conv.out_channels();
    let counts_alone = s.on.is_empty()
        && s.off.is_empty()
        && s.counts
            .as_deref()
            .is_some_and(|k| k.iter().any(|&v| v != 0));
    let whole = s.counts.as_deref().filter(|k| k.len() == s.c * s.h * s.w);
    if counts_alone && !(conv.is_depthwise() && whole.is_some()) {
        // a step handed on by its counts alone (`Runner::fire_depthwise`): only a depthwise conv
        // reads them
        return Err(Error::Shape {
            op: "spike conv",
            detail: "a step handed on by its counts alone into a conv that reads event lists"
                .into(),
        });
    }
    if conv.is_depthwise() && s.layout == Layout::Hwc {
        // one output channel per tap: its accumulates are the spikes' landing taps
        return depthwise_hwc(conv, s);
    }
    if let (true, Some(counts), Layout::Chw) = (conv.is_depthwise(), whole, s.layout) {
        // the value map from the counts, as the lists add it ([`counts_value`])
        let mut x = vec![0f32; counts.len()];
        let land = landing(conv, s.h, s.w);
        let acs = counts_value(
            counts,
            &s.scale,
            Layout::Chw,
            (s.c, s.h * s.w),
            &land,
            &mut x,
        );
        let data = conv.forward_slice(&x, s.h, s.w)?;
        let map = StepMap {
            c: co,
            h: oh,
            w: ow,
            layout: Layout::Chw,
            data,
        };
        return Ok((map, acs));
    }
    let acs = spike_acs(conv, s)?;
    if conv.is_depthwise() {
        let data = conv.forward_slice(&s.value(Layout::Chw).data, s.h, s.w)?;
        return Ok((
            StepMap {
                c: co,
                h: oh,
                w: ow,
                layout: Layout::Chw,
                data,
            },
            acs,
        ));
    }
    let mut out = StepMap {
        c: co,
        h: oh,
        w: ow,
        layout: Layout::Hwc,
        data: Vec::with_capacity(oh * ow * co),
    };
    let bias: Vec<f32> = (0..co)
        .map(|o| conv.bias.as_ref().map_or(0.0, |b| b[o]))
        .collect();
    let (_, _, kh, kw) = conv.weight.dim();
    let pointwise = kh == 1 && kw == 1 && conv.stride == 1 && conv.padding == 0 && conv.groups == 1;
    if pointwise && s.layout == Layout::Hwc && oh * ow == s.h * s.w {
        out.data.resize(oh * ow * co, 0.0);
        let cols = columns(conv, &s.scale);
        let (c, cols) = (s.c.max(1) as u64, &*cols);
        // pixels in parts, one per thread (crate::par), each with its pixels' spikes
        let work = (s.on.len() + s.off.len()) * co;
        crate::par::for_parts(&mut out.data, co, work, |p0, part| {
            let (a, b) = (p0 as u64 * c, (p0 + part.len() / co.max(1)) as u64 * c);
            let spikes = (within(&s.on, a, b), within(&s.off, a, b));
            pointwise_wide(&bias, cols, (s.c, p0), spikes, part)
        });
        return Ok((out, acs));
    }
    // the bias in every pixel: one row, then doubling copies (not a copy call per pixel)
    let n = oh * ow * co;
    if n > 0 {
        out.data.extend_from_slice(&bias);
        while out.data.len() < n {
            out.data
                .extend_from_within(..out.data.len().min(n - out.data.len()));
        }
    }
    accumulate_into(conv, s, &mut out.data)?;
    Ok((out, acs))
}

/// The indices `a <= i < b` of an ascending list.
fn within(list: &[u32], a: u64, b: u64) -> &[u32] {
    let lo = list.partition_point(|&i| (i as u64) < a);
    let hi = list.partition_point(|&i| (i as u64) < b);
    &list[lo..hi.max(lo)]
}

host_wide!(
    fn pointwise_wide(
        bias: &[f32],
        cols: &[f32],
        at: (usize, usize),
        spikes: (&[u32], &[u32]),
        out: &mut [f32],
    ) = pointwise_body::<WIDE_TILE>, else pointwise_body::<TILE>
);

/// Output channels a pixel's sum keeps in registers while its spikes' columns are added (the
/// widest tile): 32, eight simd128 or SSE registers.
const TILE: usize = 32;

/// The widest tile in the AVX2 / AVX-512 builds: 64 channels, four AVX-512 registers (eight AVX2),
/// so that each spike's adds form four independent chains and the loop is bound by the adds'
/// throughput, not their latency (with 32 on AVX-512, two chains of 3-cycle adds). The kernel
/// benchmark's 1x1 convs of 72-240 output channels ran 1.14-1.33x faster (fastest of six
/// alternations), those of 24 and 40 channels as before.
#[cfg(target_arch = "x86_64")]
const WIDE_TILE: usize = 64;

/// A 1x1 conv (one group) of `[H, W, C]` spikes into `out` (`[H, W, C_out]`): per pixel `p` and
/// tile of output channels, `b`, plus the columns of `p`'s ON spikes in ascending channel, minus
/// those of its OFF spikes, kept in registers until the pixel's last spike (the same sums, in the
/// same order, as adding each spike's column into the buffer). `at = (C, p0)`: `out` holds the
/// pixels `p0 ..` (a part of the map: [`crate::par`]) and `spikes` the ON and OFF indices of
/// those pixels (ascending).
#[inline(always)]
fn pointwise_body<const WIDEST: usize>(
    bias: &[f32],
    cols: &[f32],
    (c, p0): (usize, usize),
    (mut on, mut off): (&[u32], &[u32]),
    out: &mut [f32],
) {
    let (c, co) = (c.max(1), bias.len());
    if co == 0 || out.len() % co != 0 || cols.len() != c * co {
        return;
    }
    for (p, dst) in out
        .chunks_exact_mut(co)
        .enumerate()
        .map(|(k, d)| (p0 + k, d))
    {
        let end = ((p + 1) * c) as u64;
        let n_on = on.iter().take_while(|&&i| (i as u64) < end).count();
        let n_off = off.iter().take_while(|&&i| (i as u64) < end).count();
        let (run_on, rest_on) = on.split_at(n_on);
        let (run_off, rest_off) = off.split_at(n_off);
        (on, off) = (rest_on, rest_off);
        let base = p * c;
        let mut o0 = 0;
        // tiles of WIDEST (64 or 32), 32, 16 and 8 channels in registers, then the rest a column
        // at a time
        while co - o0 >= WIDEST {
            tile::<WIDEST>(bias, cols, (c, co, base), (run_on, run_off), o0, dst);
            o0 += WIDEST;
        }
        if WIDEST > TILE && co - o0 >= TILE {
            tile::<TILE>(bias, cols, (c, co, base), (run_on, run_off), o0, dst);
            o0 += TILE;
        }
        if co - o0 >= 16 {
            tile::<16>(bias, cols, (c, co, base), (run_on, run_off), o0, dst);
            o0 += 16;
        }
        if co - o0 >= 8 {
            tile::<8>(bias, cols, (c, co, base), (run_on, run_off), o0, dst);
            o0 += 8;
        }
        if o0 < co {
            let d = &mut dst[o0..co];
            d.copy_from_slice(&bias[o0..co]);
            for &i in run_on {
                let ch = (i as usize).wrapping_sub(base).min(c - 1);
                add_into(d, &cols[ch * co + o0..(ch + 1) * co]);
            }
            for &i in run_off {
                let ch = (i as usize).wrapping_sub(base).min(c - 1);
                sub_into(d, &cols[ch * co + o0..(ch + 1) * co]);
            }
        }
    }
}

/// Output channels `o0 .. o0 + N` of one pixel: the bias plus its ON spikes' columns minus its OFF
/// spikes', in registers (`dst` and `bias` hold `C_out` values, `cols` `C x C_out`).
#[inline(always)]
fn tile<const N: usize>(
    bias: &[f32],
    cols: &[f32],
    (c, co, base): (usize, usize, usize),
    (run_on, run_off): (&[u32], &[u32]),
    o0: usize,
    dst: &mut [f32],
) {
    let mut acc = [0f32; N];
    acc.copy_from_slice(&bias[o0..o0 + N]);
    for &i in run_on {
        let ch = (i as usize).wrapping_sub(base).min(c - 1);
        if let Ok(col) = <&[f32; N]>::try_from(&cols[ch * co + o0..ch * co + o0 + N]) {
            for k in 0..N {
                acc[k] += col[k];
            }
        }
    }
    for &i in run_off {
        let ch = (i as usize).wrapping_sub(base).min(c - 1);
        if let Ok(col) = <&[f32; N]>::try_from(&cols[ch * co + o0..ch * co + o0 + N]) {
            for k in 0..N {
                acc[k] -= col[k];
            }
        }
    }
    dst[o0..o0 + N].copy_from_slice(&acc);
}

/// The event-driven accumulation of the step's spikes into an `[H_out, W_out, C_out]` buffer (no
/// bias).
fn accumulate_into(conv: &Conv2d, s: &StepSpikes, out: &mut [f32]) -> Result<()> {
    accumulate_wide(conv, s, out)
}

host_wide!(
    fn accumulate_wide(conv: &Conv2d, s: &StepSpikes, out: &mut [f32]) -> Result<()> =
        accumulate_body
);

#[inline(always)]
fn accumulate_body(conv: &Conv2d, s: &StepSpikes, out: &mut [f32]) -> Result<()> {
    let (oh, ow) = conv.out_size(s.h, s.w)?;
    let (co, cig, kh, kw) = conv.weight.dim();
    if out.len() != oh * ow * co {
        return Err(Error::Shape {
            op: "spike conv",
            detail: format!("output buffer of {} for {oh}x{ow}x{co}", out.len()),
        });
    }
    if s.on.is_empty() && s.off.is_empty() {
        return Ok(());
    }
    let cog = co / conv.groups;
    let cols = columns(conv, &s.scale);
    let (c, w, hw) = (s.c, s.w, s.h * s.w);
    let pointwise = kh == 1 && kw == 1 && conv.stride == 1 && conv.padding == 0 && conv.groups == 1;
    if pointwise {
        // the hot path: out[p] += cols[ch] for a spike of channel ch at pixel p
        for (list, sub) in [(&s.on, false), (&s.off, true)] {
            for_each_split(list, s.layout, c, hw, |_, p, ch| {
                let (Some(dst), Some(src)) = (
                    out.get_mut(p * co..(p + 1) * co),
                    cols.get(ch * co..(ch + 1) * co),
                ) else {
                    return; // unreachable: the population's own indices
                };
                if sub {
                    sub_into(dst, src);
                } else {
                    add_into(dst, src);
                }
            });
        }
        return Ok(());
    }
    let land = landing(conv, s.h, s.w);
    for (list, sub) in [(&s.on, false), (&s.off, true)] {
        for &i in list.iter() {
            let (p, ch) = split(s.layout, i as usize, c, hw);
            let (y, x) = (p / w, p % w);
            let g = ch / cig;
            for &(u, oy) in land.rows(y) {
                for &(v, ox) in land.cols(x) {
                    let (u, oy, v, ox) = (u as usize, oy as usize, v as usize, ox as usize);
                    let (a, b) = (
                        ((ch * kh + u) * kw + v) * cog,
                        (oy * ow + ox) * co + g * cog,
                    );
                    let (Some(src), Some(dst)) = (cols.get(a..a + cog), out.get_mut(b..b + cog))
                    else {
                        continue;
                    };
                    if sub {
                        sub_into(dst, src);
                    } else {
                        add_into(dst, src);
                    }
                }
            }
        }
    }
    Ok(())
}

/// The dense per-step baseline of [`accumulate`]: the step's value as a `[C, H, W]` tensor through the
/// conv's GEMM (`b + W * value`), `[C_out, H_out, W_out]` (what a clocked simulator without events
/// computes; `cargo bench --bench kernels` compares the two).
pub fn accumulate_dense(conv: &Conv2d, s: &StepSpikes) -> Result<StepMap> {
    Ok(StepMap::from_chw(
        &conv.forward(&s.value(Layout::Chw).to_chw())?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snn::step::join;
    use ndarray::Array3;
    use ndarray::{Array1, Array4};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(150))]
        /// The event-driven accumulation (and the depthwise path) equals the dense conv of the step's
        /// value (the plain twin), in either input layout, and its AC count the (spike, landing tap,
        /// output channel) triples counted by brute force.
        #[test]
        fn accumulate_is_the_dense_conv(
            cig in 1usize..4, cog in 1usize..6, groups in 1usize..4, k in 1usize..4, st in 1usize..3,
            p in 0usize..2, d in 1usize..3, h in 3usize..9, w in 3usize..9, chw in any::<bool>(),
            depthwise in any::<bool>(), seed in any::<u64>(),
        ) {
            let (cig, cog) = if depthwise { (1, 1) } else { (cig, cog) };
            let (ci, co) = (cig * groups, cog * groups);
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let wt = Array4::from_shape_fn((co, cig, k, k), |_| (next() % 1000) as f32 / 500.0 - 1.0);
            let b = Array1::from_shape_fn(co, |_| (next() % 100) as f32 / 100.0);
            let conv = Conv2d::new(wt, Some(b), st, p, d, groups).unwrap();
            prop_assume!(conv.out_size(h, w).is_ok());
            let n = ci * h * w;
            let (mut on, mut off) = (Vec::new(), Vec::new());
            for i in 0..n as u32 {
                match next() % 5 { 0 => on.push(i), 1 => off.push(i), _ => {} }
            }
            let layout = if chw { Layout::Chw } else { Layout::Hwc };
            let s = StepSpikes { c: ci, h, w, layout, on, off, scale: (0..ci).map(|c| 0.5 + c as f32).collect(), counts: None };
            let (cur, acs) = accumulate(&conv, &s).unwrap();
            let dense = crate::nn::conv::reference::conv2d(&conv, &s.value(Layout::Chw).to_chw());
            for (a, b) in cur.to_chw().iter().zip(dense.iter()) {
                prop_assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
            }
            let (oh, ow) = conv.out_size(h, w).unwrap();
            let mut brute = 0u64;
            for &i in s.on.iter().chain(&s.off) {
                let (pix, _) = split(layout, i as usize, ci, h * w);
                let (y, x) = (pix / w, pix % w);
                for u in 0..k { for v in 0..k {
                    let ty = y as i64 + p as i64 - (u * d) as i64;
                    let tx = x as i64 + p as i64 - (v * d) as i64;
                    if ty >= 0 && tx >= 0 && ty % st as i64 == 0 && tx % st as i64 == 0
                        && ((ty / st as i64) as usize) < oh && ((tx / st as i64) as usize) < ow {
                        brute += cog as u64;
                    }
                }}
            }
            prop_assert_eq!(acs, brute);
            let base = accumulate_dense(&conv, &s).unwrap();
            for (a, b) in cur.to_chw().iter().zip(base.to_chw().iter()) {
                prop_assert!((a - b).abs() < 1e-4 * (1.0 + b.abs()));
            }
        }
    }

    proptest! {
        /// The tiled `[C, H, W]` value of `[H, W, C]` spikes is the spikes added one at a time onto
        /// zeros (the plain twin), bit for bit, an index firing ON and OFF included.
        #[test]
        fn the_tiled_value_is_the_spikes_added_onto_zeros(
            c in 1usize..40, h in 1usize..9, w in 1usize..40, seed in any::<u64>(),
        ) {
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let n = (c * h * w) as u32;
            let on: Vec<u32> = (0..n).filter(|_| next() % 3 == 0).collect();
            let off: Vec<u32> = (0..n).filter(|_| next() % 4 == 0).collect();
            let scale = (0..c).map(|_| (next() % 1000) as f32 / 300.0).collect();
            let s = StepSpikes { c, h, w, layout: Layout::Hwc, on, off, scale, counts: None };
            let mut plain = StepMap::zeros(c, h, w, Layout::Chw);
            s.add_to(&mut plain);
            let tiled = s.value(Layout::Chw);
            prop_assert_eq!(tiled.layout, Layout::Chw);
            let bits = |m: &StepMap| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&tiled), bits(&plain));
        }
    }

    proptest! {
        /// A 1x1 conv of `[H, W, C]` spikes (each pixel's sum kept in registers, in tiles of 64, 32,
        /// 16 and 8 channels and the rest) gives the bits of the same spikes in `[C, H, W]` order
        /// added a column at a time.
        #[test]
        fn the_tiled_pointwise_conv_is_the_column_by_column_sum(
            c in 1usize..40, co in 1usize..150, h in 1usize..6, w in 1usize..6, seed in any::<u64>(),
        ) {
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let wt = Array4::from_shape_fn((co, c, 1, 1), |_| (next() % 2001) as f32 / 997.0 - 1.0);
            let b = Array1::from_shape_fn(co, |_| (next() % 100) as f32 / 37.0);
            let conv = Conv2d::new(wt, Some(b), 1, 0, 1, 1).unwrap();
            let n = (c * h * w) as u32;
            let on: Vec<u32> = (0..n).filter(|_| next() % 3 == 0).collect();
            let off: Vec<u32> = (0..n).filter(|_| next() % 4 == 0).collect();
            let scale: Vec<f32> = (0..c).map(|_| (next() % 1000) as f32 / 300.0).collect();
            let hwc = StepSpikes { c, h, w, layout: Layout::Hwc, on, off, scale, counts: None };
            let to_chw = |v: &[u32]| {
                let mut o: Vec<u32> = v
                    .iter()
                    .map(|&i| { let (p, ch) = split(Layout::Hwc, i as usize, c, h * w); join(Layout::Chw, p, ch, c, h * w) as u32 })
                    .collect();
                o.sort_unstable();
                o
            };
            let chw = StepSpikes { c, h, w, layout: Layout::Chw, on: to_chw(&hwc.on), off: to_chw(&hwc.off), scale: hwc.scale.clone(), counts: None };
            let (a, n1) = accumulate(&conv, &hwc).unwrap();
            let (b, n2) = accumulate(&conv, &chw).unwrap();
            let bits = |m: &StepMap| m.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&a), bits(&b));
            prop_assert_eq!(n1, n2);
        }
    }

    /// A step handed on by its counts alone goes only into a depthwise conv in `[H, W, C]` (which
    /// reads them); any other conv refuses it rather than reading its empty lists.
    #[test]
    fn counts_alone_reach_only_a_depthwise_conv() {
        let s = StepSpikes {
            c: 2,
            h: 1,
            w: 2,
            layout: Layout::Hwc,
            on: vec![],
            off: vec![],
            scale: vec![1.0, 2.0],
            counts: Some(vec![0, 2, 1, 0]),
        };
        let pw = Conv2d::new(Array4::from_elem((3, 2, 1, 1), 1.0), None, 1, 0, 1, 1).unwrap();
        assert!(accumulate(&pw, &s).is_err());
        let dw = Conv2d::new(Array4::from_elem((2, 1, 1, 1), 1.0), None, 1, 0, 1, 2).unwrap();
        let (cur, acs) = accumulate(&dw, &s).unwrap();
        // pixel 0: channel 1 twice (2 + 2); pixel 1: channel 0 once
        assert_eq!((cur.data, acs), (vec![0.0, 4.0, 1.0, 0.0], 3));
        let mut short = s.clone();
        short.counts = Some(vec![0, 2]);
        assert!(accumulate(&dw, &short).is_err());
    }

    #[test]
    fn a_cached_column_set_is_rebuilt_for_another_scale() {
        let w = Array4::from_shape_vec((1, 1, 1, 1), vec![2.0]).unwrap();
        let conv = Conv2d::new(w, None, 1, 0, 1, 1).unwrap();
        let s = |scale: f32| StepSpikes {
            c: 1,
            h: 1,
            w: 1,
            layout: Layout::Hwc,
            on: vec![0],
            off: vec![],
            scale: vec![scale],
            counts: None,
        };
        assert_eq!(accumulate(&conv, &s(1.0)).unwrap().0.data, vec![2.0]);
        assert_eq!(accumulate(&conv, &s(3.0)).unwrap().0.data, vec![6.0]);
        assert_eq!(accumulate(&conv, &s(1.0)).unwrap().0.data, vec![2.0]);
    }

    #[test]
    fn inhibition_keeps_and_reindexes_the_window() {
        for layout in [Layout::Hwc, Layout::Chw] {
            // 2 channels, 3x3, spikes everywhere; keep the centre 1x1
            let s = StepSpikes {
                c: 2,
                h: 3,
                w: 3,
                layout,
                on: (0..18).collect(),
                off: vec![join(layout, 4, 1, 2, 9) as u32],
                scale: vec![1.0, 2.0],
                counts: None,
            };
            let k = s.inhibit_outside(1, 1, 1, 1);
            assert_eq!((&k.on, &k.off, k.h, k.w), (&vec![0, 1], &vec![1], 1, 1));
        }
    }

    #[test]
    fn maps_add_and_convert_across_layouts() {
        let a = Array3::from_shape_fn((3, 2, 2), |(c, y, x)| (c * 4 + y * 2 + x) as f32);
        let mut m = StepMap::from_chw(&a).into_layout(Layout::Hwc);
        m.add_assign(&StepMap::from_chw(&a)).unwrap();
        assert_eq!(m.to_chw(), &a * 2.0);
        assert_eq!(m.channel(1), 1);
        assert_eq!(StepMap::from_chw(&a).channel_means(), vec![1.5, 5.5, 9.5]);
    }
}
