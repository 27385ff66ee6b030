//! Burst neurons on the global clock ([`step_burst`]): IF neurons with memory that emit several
//! spikes in a step to catch up and take spikes back only at the last step, so that a pass ends
//! at QCFS's count of the summed current.

use crate::nn::activation::{at_least, at_most};
use crate::nn::wide::host_wide;
use crate::snn::events::{append_counts, append_events, BLOCK};

/// The step of a population on the clock: which step it is, of how many, the site's QCFS levels and
/// whether the value is signed (for [`step_burst`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BurstStep {
    /// The step, `0 .. steps`.
    pub t: usize,
    /// Steps in the pass, `T`.
    pub steps: usize,
    /// The site's levels `L`: at most `floor(L (t + 1) / T)` net spikes by step `t` (`L = T`: one a
    /// step on average; `L = 2 T`: two).
    pub levels: usize,
    /// A signed value (one neuron in place of an ON/OFF pair: net counts down to `-cap(t)`).
    pub signed: bool,
}

impl BurstStep {
    /// The step of a site whose levels are the steps (`L = T`).
    pub fn at(t: usize, steps: usize, signed: bool) -> BurstStep {
        BurstStep {
            t,
            steps,
            levels: steps,
            signed,
        }
    }

    /// The most net spikes by the end of this step, `cap(t) = floor(L (t + 1) / T)` (`L` at the
    /// last step).
    pub fn cap(&self) -> usize {
        if self.t + 1 >= self.steps {
            self.levels
        } else {
            self.levels * (self.t + 1) / self.steps.max(1)
        }
    }
}

/// One step of burst neurons: IF neurons that may emit several spikes in a step to catch up, and
/// take spikes back only at the last step. Neuron `i` charges with `current[i]`; with its net count
/// `n` (before the step) and `V = v_init thr + sum I - n thr`, its target is
/// `m = clamp(floor(V / thr) + n, lo, c)` with `c = cap(t) = floor(L (t + 1) / T)` (`lo = 0`, or
/// `-c` for a signed value): the net count `floor(v_init + sum I / thr)` that a neuron without a
/// step limit would have, at most `L / T` a step on average. It emits `k = m - n` events
/// (`V -= k thr`, `n += k`; `k` copies of its index in `on`, or `-k` in `off`), except that before
/// the last step it never moves `n` towards 0 (no spike is taken back early: `k` is dropped when it
/// has the other sign than a non-zero `n`).
///
/// After the last step `n = clamp(floor(v_init + sum I / thr), lo, L)`: QCFS's count at `L` levels
/// of the summed current (the site's `thr` is then `theta T / L`: [`crate::snn::Runner`] scales
/// it), so a network of them ends every pass with its ANN's counts wherever the sites between are
/// linear in the counts (convs, adds, routing), whatever the order in which the spikes arrived.
/// (With one event a step, [`step_memory`], a neuron whose input comes late cannot catch up.)
/// Silent channels (`thr = inf`) never fire. Returns the number of events (a burst of `k` counts
/// `k`: each is a spike that every synapse receives).
///
/// [`step_memory`]: crate::snn::neuron::step_memory
///
/// ```
/// use spiketrack::snn::neuron::{step_burst, BurstStep};
/// let (mut v, mut n, thr) = (vec![0.5], vec![0i32], vec![1.0]);
/// let (mut on, mut off) = (Vec::new(), Vec::new());
/// let s = |t| BurstStep::at(t, 3, false);
/// step_burst(&mut v, &mut n, &[0.0], &thr, s(0), &mut on, &mut off); // 0.5: nothing yet
/// step_burst(&mut v, &mut n, &[2.7], &thr, s(1), &mut on, &mut off); // 3.2: two to catch up
/// assert_eq!((on.clone(), n[0]), (vec![0, 0], 2));
/// step_burst(&mut v, &mut n, &[-1.6], &thr, s(2), &mut on, &mut off); // -0.4: takes one back
/// assert_eq!((off, n[0]), (vec![0], 1)); // floor(0.5 + 1.1) = 1
/// ```
pub fn step_burst(
    v: &mut [f32],
    n: &mut [i32],
    current: &[f32],
    thr: &[f32],
    step: BurstStep,
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    step_burst_counted(v, n, (current, thr), step, Some((on, off)), None)
}

/// [`step_burst`], with the step's events appended to the lists `(on, off)` when given and each
/// neuron's net events (its `k`: `+k` copies in `on`, `-k` in `off`) to `counts` when given (one
/// value per neuron, in order: a consumer may read the step's value from them without the lists,
/// `snn::depthwise`). Returns the number of events, `sum |k|`, either way.
pub fn step_burst_counted(
    v: &mut [f32],
    n: &mut [i32],
    (current, thr): (&[f32], &[f32]),
    step: BurstStep,
    mut lists: Option<(&mut Vec<u32>, &mut Vec<u32>)>,
    mut counts: Option<&mut Vec<i32>>,
) -> u64 {
    let len = v.len();
    if current.len() != len || thr.len() != len || n.len() != len {
        return 0;
    }
    let hi = step.cap() as f32;
    let bounds = (
        if step.signed { -hi } else { 0.0 },
        hi,
        step.t + 1 >= step.steps,
    );
    if let Some(k) = counts.as_deref_mut() {
        k.reserve(len);
    }
    // large populations in parts of whole blocks, one per thread, each part's lists and counts
    // appended in order: the same as one pass (as `signed_blocks`)
    let parts = crate::par::parts(len.div_ceil(BLOCK), 8 * len);
    if parts <= 1 {
        return burst_part(v, n, current, thr, bounds, 0, lists, counts);
    }
    let per = len.div_ceil(parts).div_ceil(BLOCK) * BLOCK;
    let items: Vec<_> = v
        .chunks_mut(per)
        .zip(n.chunks_mut(per))
        .zip(current.chunks(per).zip(thr.chunks(per)))
        .enumerate()
        .collect();
    let (listed, counted) = (lists.is_some(), counts.is_some());
    let outs = crate::par::map(items, |(k, ((v, n), (c, t)))| {
        let (mut a, mut b, mut ks) = (Vec::new(), Vec::new(), Vec::new());
        let part_lists = listed.then_some((&mut a, &mut b));
        let part_counts = counted.then_some(&mut ks);
        let events = burst_part(v, n, c, t, bounds, k * per, part_lists, part_counts);
        (a, b, ks, events)
    });
    let mut events = 0;
    for (a, b, ks, e) in outs {
        if let Some((on, off)) = lists.as_mut() {
            on.extend_from_slice(&a);
            off.extend_from_slice(&b);
        }
        if let Some(k) = counts.as_deref_mut() {
            k.extend_from_slice(&ks);
        }
        events += e;
    }
    events
}

host_wide!(
    /// [`step_burst_counted`] of neurons `base ..` (their indices in the lists count from `base`),
    /// block by block. Returns the number of events. (One wide function: the blocks' charge and
    /// their event lists, whose sign masks are vector compares where the host has them.)
    #[allow(clippy::too_many_arguments)]
    fn burst_part(
        v: &mut [f32],
        n: &mut [i32],
        current: &[f32],
        thr: &[f32],
        bounds: (f32, f32, bool),
        base: usize,
        lists: Option<(&mut Vec<u32>, &mut Vec<u32>)>,
        counts: Option<&mut Vec<i32>>,
    ) -> u64 = burst_part_body
);

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn burst_part_body(
    v: &mut [f32],
    n: &mut [i32],
    current: &[f32],
    thr: &[f32],
    bounds: (f32, f32, bool),
    base: usize,
    mut lists: Option<(&mut Vec<u32>, &mut Vec<u32>)>,
    mut counts: Option<&mut Vec<i32>>,
) -> u64 {
    let len = v.len();
    let mut events = 0u64;
    let (mut ks, mut flags) = ([0i32; BLOCK], [0i8; BLOCK]);
    let mut bufs = [[0u32; BLOCK]; 2];
    let mut o = 0usize;
    while o < len {
        let m = BLOCK.min(len - o);
        let bursts = burst_body(
            &mut v[o..o + m],
            &mut n[o..o + m],
            &current[o..o + m],
            &thr[o..o + m],
            bounds,
            (&mut ks[..m], &mut flags[..m]),
        );
        if let Some((on, off)) = lists.as_mut() {
            if !bursts {
                // no burst in the block (one event at most a neuron): the branch-free lists of the
                // flags
                append_events(&flags[..m], base + o, &mut bufs, on, off);
            } else {
                append_counts(&ks[..m], &flags[..m], base + o, on, off);
            }
        }
        if let Some(k) = counts.as_deref_mut() {
            k.extend_from_slice(&ks[..m]);
        }
        events += ks[..m].iter().map(|k| k.unsigned_abs() as u64).sum::<u64>();
        o += m;
    }
    events
}

/// [`step_burst`]'s charge and counts for one block (`ks`: each neuron's `k`; `flags`: its sign),
/// branch-free; returns whether some `|k| > 1`. The `f32` operations are the twin's
/// (`models/reference/stepped.py` `memory_burst_steps`): `V + I`, `floor(V / thr)`, the clamps,
/// `V - k thr`.
#[inline(always)]
fn burst_body(
    v: &mut [f32],
    n: &mut [i32],
    current: &[f32],
    thr: &[f32],
    (lo, hi, last): (f32, f32, bool),
    (ks, flags): (&mut [i32], &mut [i8]),
) -> bool {
    let mut bursts = false;
    for (((((vi, ni), &ci), &ti), ki), fi) in v
        .iter_mut()
        .zip(n.iter_mut())
        .zip(current)
        .zip(thr)
        .zip(ks.iter_mut())
        .zip(flags.iter_mut())
    {
        *vi += ci;
        let nf = *ni as f32;
        // k = floor(V / thr) = m - n, within the bounds; a NaN membrane (or inf / inf) fires
        // nothing. Selects, not branches, so that the block's loop vectorises.
        let q = (*vi / ti).floor();
        let q = if q.is_nan() { 0.0 } else { q };
        let k = at_most(at_least(q, lo - nf), hi - nf);
        let early = !last & (((nf > 0.0) & (k < 0.0)) | ((nf < 0.0) & (k > 0.0)));
        let k = if early { 0.0 } else { k };
        // (k = 0 leaves V alone: 0 x inf is NaN for a silent channel)
        *vi -= if k != 0.0 { k * ti } else { 0.0 };
        *fi = (k > 0.0) as i8 - (k < 0.0) as i8;
        bursts |= k.abs() > 1.0;
        let k = to_count(k);
        *ni += k;
        *ki = k;
    }
    bursts
}

/// A burst's `k` as an integer: `k` is integral and finite (a floor, not NaN, clamped between the
/// finite bounds `lo - n` and `hi - n`), so `|k| <= 2 L <= 2 MAX_QCFS_LEVELS` fits an i32 and
/// both conversions below give the same value. On x86 the saturating `as` kept the block's loop from
/// vectorising (3x the time a neuron), so it converts unchecked; wasm's vector conversion is the
/// saturating one (`i32x4.trunc_sat_f32x4_s`), so it keeps `as`.
#[inline(always)]
fn to_count(k: f32) -> i32 {
    #[cfg(not(target_arch = "wasm32"))]
    {
        // SAFETY: `k` is finite and within i32's range (above)
        unsafe { k.to_int_unchecked::<i32>() }
    }
    #[cfg(target_arch = "wasm32")]
    {
        k as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snn::charge::rest;
    use crate::snn::population::tests::{thresholds, xorshift};

    /// Burst neurons: the scalar rule of [`step_burst`] step by step (events with multiplicity, each
    /// neuron's `k` appended to the counts after what they held, the same step without the lists
    /// alike, |n| never falling before the last step, at most `cap(t)`), and after the last step QCFS's count
    /// at `L` levels of the summed current, `clamp(floor(v_init + sum I / thr), lo, L)` (in `f64`;
    /// only values within rounding of an integer may differ), for ReLU and signed sites, with `L = T`
    /// and with more (bursts of up to `L / T` a step) or fewer levels than steps.
    #[test]
    fn burst_neurons_end_at_the_qcfs_count_of_their_summed_current() {
        let mut next = xorshift(0x2545f4914f6cdd1d);
        let (n, v_init) = (600, 0.5f32);
        for (steps, levels) in [
            (1usize, 1usize),
            (2, 2),
            (4, 4),
            (7, 7),
            (16, 16),
            (4, 8),
            (2, 8),
            (8, 4),
            (3, 5),
        ] {
            for signed in [false, true] {
                let thr = thresholds(n, (11, 5), 0.25, 0.3, 7);
                let mut v = rest(&thr, v_init);
                let (mut cnt, mut sum) = (vec![0i32; n], vec![0f64; n]);
                let (mut v2, mut cnt2) = (v.clone(), cnt.clone());
                let (mut events, mut ties) = (0u64, 0usize);
                for t in 0..steps {
                    // bursty currents: mostly small, sometimes several thresholds at once
                    let cur: Vec<f32> = (0..n)
                        .map(|i| {
                            let x = (next() % 2000) as f32 / 1000.0 - 1.0;
                            let big = if next() % 5 == 0 { 3.0 } else { 0.6 };
                            x * big * thr[i].min(2.0)
                        })
                        .collect();
                    let step = BurstStep {
                        t,
                        steps,
                        levels,
                        signed,
                    };
                    let cap = if t + 1 == steps {
                        levels
                    } else {
                        levels * (t + 1) / steps
                    };
                    assert_eq!(step.cap(), cap);
                    let (mut on, mut off, mut ks) = (Vec::new(), Vec::new(), vec![5]);
                    // the same step handing on only its counts
                    let (mut v1, mut cnt1, mut ks1) = (v.clone(), cnt.clone(), Vec::new());
                    let e1 = step_burst_counted(
                        &mut v1,
                        &mut cnt1,
                        (&cur, &thr),
                        step,
                        None,
                        Some(&mut ks1),
                    );
                    let lists = Some((&mut on, &mut off));
                    let e = step_burst_counted(
                        &mut v,
                        &mut cnt,
                        (&cur, &thr),
                        step,
                        lists,
                        Some(&mut ks),
                    );
                    events += e;
                    assert_eq!((ks.len(), ks[0]), (n + 1, 5));
                    assert_eq!((e1, &ks1[..], &v1, &cnt1), (e, &ks[1..], &v, &cnt));
                    assert_eq!(e as usize, on.len() + off.len());
                    assert!(on.windows(2).all(|w| w[0] <= w[1]));
                    assert!(off.windows(2).all(|w| w[0] <= w[1]));
                    let hi = cap as f32;
                    let lo = if signed { -hi } else { 0.0 };
                    for i in 0..n {
                        sum[i] += cur[i] as f64;
                        let before = cnt2[i];
                        v2[i] += cur[i];
                        let q = (v2[i] / thr[i]).floor();
                        let q = if q.is_nan() { 0.0 } else { q };
                        let mut k = q.max(lo - before as f32).min(hi - before as f32) as i32;
                        if t + 1 < steps && ((before > 0 && k < 0) || (before < 0 && k > 0)) {
                            k = 0;
                        }
                        if k != 0 {
                            v2[i] -= k as f32 * thr[i];
                        }
                        cnt2[i] += k;
                        let ups = on.iter().filter(|&&j| j as usize == i).count() as i32;
                        let downs = off.iter().filter(|&&j| j as usize == i).count() as i32;
                        assert_eq!(ups - downs, k, "neuron {i} step {t}");
                        assert_eq!(ks[i + 1], k, "neuron {i} step {t}: its count");
                        assert!(ups == 0 || downs == 0);
                        assert!(cnt2[i].unsigned_abs() as usize <= cap);
                        if t + 1 < steps && before != 0 {
                            assert!(cnt2[i].abs() >= before.abs(), "taken back early");
                        }
                    }
                    assert_eq!(cnt, cnt2);
                    assert_eq!(v, v2);
                }
                let total: u64 = cnt.iter().map(|c| c.unsigned_abs() as u64).sum();
                assert!(events >= total);
                for i in 0..n {
                    if thr[i].is_infinite() {
                        assert_eq!(cnt[i], 0);
                        continue;
                    }
                    let x = v_init as f64 + sum[i] / thr[i] as f64;
                    let lo = if signed { -(levels as f64) } else { 0.0 };
                    let want = x.floor().clamp(lo, levels as f64) as i32;
                    if (x - x.round()).abs() < 1e-4 {
                        ties += 1;
                        assert!((cnt[i] - want).abs() <= 1);
                    } else {
                        assert_eq!(
                            cnt[i], want,
                            "neuron {i}, T = {steps}, L = {levels}, signed {signed}"
                        );
                    }
                }
                assert!(ties < n / 50, "{ties} ties");
            }
        }
    }
}
