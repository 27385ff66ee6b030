//! A depthwise conv of one step's spikes, in the spikes' own `[H, W, C]` layout: the step's value
//! map is the spikes added onto zeros (no transpose), and the conv runs vectorised over the
//! channels, bit for bit the dense `[C, H, W]` kernel of `nn::conv` (see [`depthwise_hwc`]).
//!
//! (An event-driven evaluation, a spike's `k x k` column scattered into the output planes, gives
//! the same bits but ran 1.5x slower than the dense kernel: a converted network's neurons fire
//! about once in three steps, so nearly every input row holds spikes.)

use crate::error::{Error, Result};
use crate::nn::wide::host_wide;
use crate::nn::Conv2d;
use crate::snn::landing::landing;
use crate::snn::step::for_each_split;
use crate::snn::step::{Layout, StepMap, StepSpikes};
use std::cell::RefCell;

thread_local! {
    /// Per-thread scratch: the step's value map and the transposed weights.
    static SCRATCH: RefCell<[Vec<f32>; 2]> = const { RefCell::new([Vec::new(), Vec::new()]) };
    /// Per-thread scratch of each part of the output: two rows of `C`.
    static ROWS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// The current of depthwise `conv` from one step's `[H, W, C]` spikes `s`: `b + W * value(s)`,
/// `[H_out, W_out, C]`, and its accumulates (each spike's landing taps, counted as the value map is
/// built: [`crate::snn::landing`]).
pub(crate) fn depthwise_hwc(conv: &Conv2d, s: &StepSpikes) -> Result<(StepMap, u64)> {
    let (c, h, w) = s.dim();
    let (oh, ow) = conv.out_size(h, w)?;
    let (co, _, kh, kw) = conv.weight.dim();
    let ws = conv.weight.as_slice();
    let bias = conv.bias.as_ref().map(|b| b.as_slice());
    let (Some(ws), Layout::Hwc, true) = (ws, s.layout, co == c) else {
        return Err(Error::Shape {
            op: "depthwise",
            detail: format!("{c} channels into a depthwise conv of {co}"),
        });
    };
    if bias.is_some_and(|b| b.is_none()) {
        return Err(Error::Shape {
            op: "depthwise",
            detail: "non-contiguous bias".into(),
        });
    }
    let bias = bias.flatten();
    let mut out = StepMap {
        c,
        h: oh,
        w: ow,
        layout: Layout::Hwc,
        data: vec![0f32; c * oh * ow],
    };
    SCRATCH.with(|cell| {
        let mut guard = cell.try_borrow_mut().map_err(|_| Error::Shape {
            op: "depthwise",
            detail: "re-entered".into(),
        })?;
        let [x, wt] = &mut *guard;
        let land = landing(conv, h, w);
        let mut acs = 0u64;
        match s.counts.as_deref().filter(|k| k.len() == c * h * w) {
            Some(counts) => {
                // every value is written from the counts: the last step's scratch needs no zeroing
                x.resize(c * h * w, 0.0);
                acs = counts_value(counts, &s.scale, Layout::Hwc, (c, h * w), &land, x)
            }
            None => {
                x.clear();
                x.resize(c * h * w, 0.0);
                for (list, sign) in [(&s.on, 1.0f32), (&s.off, -1.0)] {
                    for_each_split(list, Layout::Hwc, c, h * w, |i, p, ch| {
                        if let (Some(o), Some(&v)) = (x.get_mut(i), s.scale.get(ch)) {
                            *o += sign * v;
                            acs += land.taps(p);
                        }
                    });
                }
            }
        }
        wt.clear();
        wt.resize(kh * kw * c, 0.0);
        for (ch, taps) in ws.chunks_exact(kh * kw).enumerate() {
            for (t, &v) in taps.iter().enumerate() {
                wt[t * c + ch] = v;
            }
        }
        let (x, wt) = (&*x, &*wt);
        // output rows in parts, one per thread, each with its thread's two rows of scratch
        let work = oh * ow * c * kh * kw;
        crate::par::for_parts(&mut out.data, ow * c, work, |oy0, part| {
            let mut run = |rows: &mut Vec<f32>| {
                rows.clear();
                rows.resize(2 * c, 0.0);
                let (acc, row) = rows.split_at_mut(c);
                depthwise_hwc_wide(
                    x,
                    (c, h, w),
                    wt,
                    bias,
                    (kh, kw, conv.stride, conv.padding, conv.dilation),
                    (oy0, ow),
                    (acc, row),
                    part,
                )
            };
            ROWS.with(|cell| match cell.try_borrow_mut() {
                Ok(mut rows) => run(&mut rows),
                Err(_) => run(&mut Vec::new()), // unreachable: a part calls no other part
            })
        });
        Ok((out, acs))
    })
}

/// The value map of one step from its neurons' net events `counts` (in `layout`, `(c, hw)`) into
/// `x` (of the same length), as the lists add them onto zeros ([`Bursts`]), and the accumulates of
/// a conv with landing tables `land` and one output per tap (a depthwise conv): each neuron's
/// `|k|` spikes times its pixel's landing taps. Large maps in parts (pixels, or channel planes in
/// `[C, H, W]`), one per thread: each value is its own, and the accumulates an integer sum.
pub(crate) fn counts_value(
    counts: &[i32],
    scale: &[f32],
    layout: Layout,
    (c, hw): (usize, usize),
    land: &crate::snn::landing::Landing,
    x: &mut [f32],
) -> u64 {
    let bursts = Bursts::new(scale);
    let acs = std::sync::atomic::AtomicU64::new(0);
    let add = |n: u64| acs.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
    let (bursts, work) = (&bursts, 4 * x.len());
    match layout {
        Layout::Hwc => crate::par::for_parts(x, c, work, |p0, part| {
            let mut total = 0u64;
            let ks = counts.get(p0 * c..).unwrap_or_default();
            for (p, (xs, ks)) in part.chunks_exact_mut(c).zip(ks.chunks_exact(c)).enumerate() {
                let mut n = 0u64;
                for (ch, (xv, &k)) in xs.iter_mut().zip(ks).enumerate() {
                    *xv = bursts.value(ch, k);
                    n += k.unsigned_abs() as u64;
                }
                total += land.taps(p0 + p) * n;
            }
            add(total);
        }),
        Layout::Chw => crate::par::for_parts(x, hw, work, |ch0, part| {
            let mut total = 0u64;
            let ks = counts.get(ch0 * hw..).unwrap_or_default();
            for (ch, (xs, ks)) in part
                .chunks_exact_mut(hw)
                .zip(ks.chunks_exact(hw))
                .enumerate()
            {
                for (p, (xv, &k)) in xs.iter_mut().zip(ks).enumerate() {
                    *xv = bursts.value(ch0 + ch, k);
                    total += land.taps(p) * k.unsigned_abs() as u64;
                }
            }
            add(total);
        }),
    }
    acs.into_inner()
}

/// The value of a neuron's `k` events of one step onto 0, as the lists add them: `0 + s + ... + s`
/// for `k` ON spikes of scale `s`, `0 - s - ... - s` for `-k` OFF ones (`|k|` adds one after
/// another, not `k s`, which rounds differently from the fourth on), from a table per channel for
/// `|k| < ROW` (summed when it comes for a longer burst). So a burst neuron's value needs no pass
/// over its list copies.
struct Bursts {
    /// `[channel][sign][n]`: `ROW` values per channel and sign.
    table: Vec<f32>,
}

impl Bursts {
    /// Counts per channel and sign in the table (`0 .. ROW`).
    const ROW: usize = 17;

    fn new(scale: &[f32]) -> Bursts {
        let mut table = vec![0f32; scale.len() * 2 * Self::ROW];
        for (rows, &s) in table.chunks_exact_mut(2 * Self::ROW).zip(scale) {
            for (row, d) in rows.chunks_exact_mut(Self::ROW).zip([s, -s]) {
                let mut a = 0f32;
                for v in row.iter_mut().skip(1) {
                    a += d;
                    *v = a;
                }
            }
        }
        Bursts { table }
    }

    #[inline(always)]
    fn value(&self, ch: usize, k: i32) -> f32 {
        let (n, sign) = (k.unsigned_abs() as usize, (k < 0) as usize);
        let row = (2 * ch + sign) * Self::ROW;
        if n < Self::ROW {
            self.table.get(row + n).copied().unwrap_or(0.0)
        } else {
            let d = self.table.get(row + 1).copied().unwrap_or(0.0);
            (0..n).fold(0f32, |a, _| a + d)
        }
    }
}

host_wide!(
    #[allow(clippy::too_many_arguments)]
    fn depthwise_hwc_wide(
        x: &[f32],
        chw: (usize, usize, usize),
        wt: &[f32],
        bias: Option<&[f32]>,
        geometry: (usize, usize, usize, usize, usize),
        rows_from: (usize, usize),
        scratch: (&mut [f32], &mut [f32]),
        out: &mut [f32],
    ) = depthwise_hwc_body
);

/// `b + W * value` of a depthwise conv on a `[H, W, C]` value map `x`, in `[H_out, W_out, C]`,
/// vectorised over the channels: per output, `acc = sum_u r_u` from 0 (rows in order) with, for a
/// kernel 3 or 5 wide, `r_u = W[u,0] x_0 + W[u,1] x_1 + ...` left to right, else the taps added to
/// `acc` one at a time; then `b + acc`. These are the dense `[C, H, W]` kernel's operations per
/// output with the taps that fall in the zero padding left out (each adds `+-0`, which changes no
/// partial sum that is not itself zero, and `acc` is never `-0`), so the bits are the same.
/// `wt[(u kw + v) C + c] = W[c, 0, u, v]`; `acc` and `row` are scratch of `C` values each. `out`
/// holds the output rows `oy0 .. oy0 + out.len() / (W_out C)` (a part of the map: [`crate::par`]).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn depthwise_hwc_body(
    x: &[f32],
    (c, h, w): (usize, usize, usize),
    wt: &[f32],
    bias: Option<&[f32]>,
    (kh, kw, s, p, d): (usize, usize, usize, usize, usize),
    (oy0, ow): (usize, usize),
    (acc, row): (&mut [f32], &mut [f32]),
    out: &mut [f32],
) {
    if x.len() != c * h * w
        || ow * c == 0
        || out.len() % (ow * c) != 0
        || wt.len() != kh * kw * c
        || acc.len() != c
        || row.len() != c
    {
        return;
    }
    let grouped = kw == 3 || kw == 5;
    let at = |iy: usize, ix: usize| &x[(iy * w + ix) * c..(iy * w + ix + 1) * c];
    let tap = |u: usize, v: usize| &wt[(u * kw + v) * c..(u * kw + v + 1) * c];
    for (r, dst) in out.chunks_exact_mut(ow * c).enumerate() {
        let oy = oy0 + r;
        for ox in 0..ow {
            acc.fill(0.0);
            for u in 0..kh {
                let Some(iy) = (oy * s + u * d).checked_sub(p).filter(|&iy| iy < h) else {
                    continue;
                };
                // the taps of this row inside the input
                let valid = |v: usize| (ox * s + v * d).checked_sub(p).filter(|&ix| ix < w);
                let full = (0..kw).all(|v| valid(v).is_some());
                if grouped && full {
                    let ix = |v: usize| ox * s + v * d - p;
                    if kw == 3 {
                        let (a0, a1, a2) = (at(iy, ix(0)), at(iy, ix(1)), at(iy, ix(2)));
                        let (w0, w1, w2) = (tap(u, 0), tap(u, 1), tap(u, 2));
                        for k in 0..c {
                            acc[k] += w0[k] * a0[k] + w1[k] * a1[k] + w2[k] * a2[k];
                        }
                    } else {
                        let (a0, a1, a2, a3, a4) = (
                            at(iy, ix(0)),
                            at(iy, ix(1)),
                            at(iy, ix(2)),
                            at(iy, ix(3)),
                            at(iy, ix(4)),
                        );
                        let (w0, w1, w2, w3, w4) =
                            (tap(u, 0), tap(u, 1), tap(u, 2), tap(u, 3), tap(u, 4));
                        for k in 0..c {
                            acc[k] += w0[k] * a0[k]
                                + w1[k] * a1[k]
                                + w2[k] * a2[k]
                                + w3[k] * a3[k]
                                + w4[k] * a4[k];
                        }
                    }
                } else if grouped {
                    // a row cut by the padding: its valid taps summed left to right, then added
                    let mut taps = (0..kw).filter_map(|v| valid(v).map(|ix| (v, ix)));
                    let Some((v0, i0)) = taps.next() else {
                        continue;
                    };
                    let (a0, w0) = (at(iy, i0), tap(u, v0));
                    for k in 0..c {
                        row[k] = w0[k] * a0[k];
                    }
                    for (v, ix) in taps {
                        let (a, wv) = (at(iy, ix), tap(u, v));
                        for k in 0..c {
                            row[k] += wv[k] * a[k];
                        }
                    }
                    for k in 0..c {
                        acc[k] += row[k];
                    }
                } else {
                    for v in 0..kw {
                        let Some(ix) = valid(v) else {
                            continue;
                        };
                        let (a, wv) = (at(iy, ix), tap(u, v));
                        for k in 0..c {
                            acc[k] += wv[k] * a[k];
                        }
                    }
                }
            }
            let o = &mut dst[ox * c..(ox + 1) * c];
            match bias {
                Some(b) if b.len() == c => {
                    for k in 0..c {
                        o[k] = b[k] + acc[k];
                    }
                }
                _ => {
                    for k in 0..c {
                        o[k] = 0.0 + acc[k];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::depthwise_hwc;
    use crate::nn::Conv2d;
    use crate::snn::synapse::{Layout, StepSpikes};
    use ndarray::{Array1, Array4};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        /// The `[H, W, C]` depthwise conv of the spikes is the dense `[C, H, W]` conv of their value
        /// map bit for bit, for kernels 1 to 6 wide, any stride, padding and dilation, with indices
        /// that fire ON and OFF together and weights of either sign (and zeros).
        #[test]
        fn the_hwc_conv_is_the_dense_depthwise_conv_bit_for_bit(
            c in 1usize..11, k in 1usize..7, kh in 1usize..6, st in 1usize..4, p in 0usize..3,
            d in 1usize..3, h in 1usize..12, w in 1usize..12, bias in any::<bool>(), seed in any::<u64>(),
        ) {
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let wt = Array4::from_shape_fn((c, 1, kh, k), |_| match next() % 7 {
                0 => 0.0,
                _ => (next() % 2001) as f32 / 997.0 - 1.0,
            });
            let b = bias.then(|| Array1::from_shape_fn(c, |_| (next() % 200) as f32 / 77.0 - 1.0));
            let conv = Conv2d::new(wt, b, st, p, d, c).unwrap();
            prop_assume!(conv.out_size(h, w).is_ok());
            let n = (c * h * w) as u32;
            let sparse = next() % 3 + 1;
            let on: Vec<u32> = (0..n).filter(|_| next() % (3 * sparse) == 0).collect();
            let off: Vec<u32> = (0..n).filter(|_| next() % (4 * sparse) == 0).collect();
            let scale = (0..c).map(|_| (next() % 1000) as f32 / 311.0 + 0.01).collect();
            let s = StepSpikes { c, h, w, layout: Layout::Hwc, on, off, scale, counts: None };
            let (got, acs) = depthwise_hwc(&conv, &s).unwrap();
            prop_assert_eq!(acs, crate::snn::synapse::spike_acs(&conv, &s).unwrap());
            prop_assert_eq!(got.layout, Layout::Hwc);
            let dense = conv.forward_slice(&s.value(Layout::Chw).data, h, w).unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&got.into_layout(Layout::Chw).data), bits(&dense));
        }

        /// With a burst population's counts ([`StepSpikes::counts`]) the conv reads its value map
        /// from them and gives the bits and accumulates of the same step read from its lists
        /// (each neuron's `|k|` copies, ON for `k > 0`, OFF for `k < 0`), bursts longer than the
        /// table's row included, scales of any size and zero; in `[H, W, C]` with its lists beside
        /// the counts and in `[C, H, W]` with the counts alone.
        #[test]
        fn the_counts_give_the_bits_of_the_lists(
            c in 1usize..11, k in 1usize..6, st in 1usize..3, p in 0usize..3, h in 1usize..10,
            w in 1usize..10, seed in any::<u64>(),
        ) {
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let wt = Array4::from_shape_fn((c, 1, k, k), |_| (next() % 2001) as f32 / 997.0 - 1.0);
            let b = Array1::from_shape_fn(c, |_| (next() % 200) as f32 / 77.0 - 1.0);
            let conv = Conv2d::new(wt, Some(b), st, p, 1, c).unwrap();
            prop_assume!(conv.out_size(h, w).is_ok());
            let counts: Vec<i32> = (0..c * h * w)
                .map(|_| match next() % 9 {
                    0..=2 => 0,
                    3 => -((next() % 4) as i32) - 1,
                    4 => (next() % 40) as i32, // longer than a table row at times
                    _ => (next() % 8) as i32 + 1,
                })
                .collect();
            let (mut on, mut off) = (Vec::new(), Vec::new());
            for (i, &n) in counts.iter().enumerate() {
                let list = if n > 0 { &mut on } else { &mut off };
                list.extend(std::iter::repeat_n(i as u32, n.unsigned_abs() as usize));
            }
            let scale = (0..c)
                .map(|_| if next() % 5 == 0 { 0.0 } else { (next() % 100_000) as f32 / 3111.0 })
                .collect();
            let lists = StepSpikes { c, h, w, layout: Layout::Hwc, on, off, scale, counts: None };
            let mut counted = lists.clone();
            counted.counts = Some(counts);
            let (a, acs_a) = depthwise_hwc(&conv, &lists).unwrap();
            let (b, acs_b) = depthwise_hwc(&conv, &counted).unwrap();
            prop_assert_eq!(acs_a, acs_b);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&a.data), bits(&b.data));
            // the same step in [C, H, W] (the stem's layout), through the conv's dispatch, its
            // counts alone against its lists
            let hw = h * w;
            let chw = |i: usize| (i % c) * hw + i / c;
            let mut k_chw = vec![0i32; c * hw];
            for (i, &n) in counted.counts.as_deref().unwrap_or(&[]).iter().enumerate() {
                k_chw[chw(i)] = n;
            }
            let (mut on, mut off) = (Vec::new(), Vec::new());
            for (i, &n) in k_chw.iter().enumerate() {
                let list = if n > 0 { &mut on } else { &mut off };
                list.extend(std::iter::repeat_n(i as u32, n.unsigned_abs() as usize));
            }
            let scale = lists.scale.clone();
            let listed = StepSpikes { c, h, w, layout: Layout::Chw, on, off, scale, counts: None };
            let mut alone = listed.clone();
            (alone.on, alone.off, alone.counts) = (Vec::new(), Vec::new(), Some(k_chw));
            let (a, acs_a) = crate::snn::synapse::accumulate(&conv, &listed).unwrap();
            let (b, acs_b) = crate::snn::synapse::accumulate(&conv, &alone).unwrap();
            prop_assert_eq!(acs_a, acs_b);
            prop_assert_eq!(bits(&a.data), bits(&b.data));
        }
    }
}
