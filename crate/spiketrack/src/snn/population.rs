//! IF populations stepped on the global clock: the blocked step kernels of plain
//! ([`step_population`]), memory ([`step_memory`]), signed ([`step_signed`]) and burst
//! ([`step_burst`]) neurons.

use crate::nn::activation::{at_least, at_most};
use crate::nn::wide::host_wide;
use crate::snn::charge::charge_fire;
use crate::snn::events::{append_counts, append_events, BLOCK};

/// One step of a population on the global clock: neuron `i` charges with `sign * current[i]` and
/// fires through [`charge_fire`] at `thr[i]` (its channel's threshold from [`effective_threshold`],
/// one per neuron); the indices of the neurons that fired are appended to `fired` in ascending
/// order. Returns the number of spikes. The membranes are charged in blocks (a loop that vectorises)
/// with a spike flag per neuron; then only the words of flags that hold a spike are scanned.
///
/// ```
/// use spiketrack::snn::neuron::step_population;
/// // four neurons with thresholds 1, 2, 1, 2, membranes at half threshold
/// let (mut v, mut fired) = (vec![0.5, 1.0, 0.5, 1.0], Vec::new());
/// let n = step_population(&mut v, &[0.5, 0.5, 0.3, 1.0], 1.0, &[1.0, 2.0, 1.0, 2.0], &mut fired);
/// assert_eq!((n, fired), (2, vec![0, 3])); // 0.5 + 0.5 >= 1 and 1 + 1 >= 2 fire
/// assert_eq!(v, vec![0.0, 1.5, 0.8, 0.0]);
/// ```
///
/// [`effective_threshold`]: crate::snn::neuron::effective_threshold
pub fn step_population(
    v: &mut [f32],
    current: &[f32],
    sign: f32,
    thr: &[f32],
    fired: &mut Vec<u32>,
) -> u64 {
    population_wide(v, current, sign, thr, fired)
}

host_wide!(
    fn population_wide(
        v: &mut [f32],
        current: &[f32],
        sign: f32,
        thr: &[f32],
        fired: &mut Vec<u32>,
    ) -> u64 = population_body
);

#[inline(always)]
fn population_body(
    v: &mut [f32],
    current: &[f32],
    sign: f32,
    thr: &[f32],
    fired: &mut Vec<u32>,
) -> u64 {
    let n = v.len();
    if n != current.len() || n != thr.len() {
        return 0;
    }
    let before = fired.len();
    let mut flags = [0u8; BLOCK];
    let mut off = 0usize;
    while off < n {
        let len = BLOCK.min(n - off);
        let (vb, cb, tb) = (
            &mut v[off..off + len],
            &current[off..off + len],
            &thr[off..off + len],
        );
        for (((vj, &cj), &tj), fj) in vb.iter_mut().zip(cb).zip(tb).zip(flags.iter_mut()) {
            *fj = charge_fire(vj, sign * cj, tj) as u8;
        }
        for (k, word) in flags[..len].chunks(8).enumerate() {
            let mut bits = 0u64;
            for (b, &f) in word.iter().enumerate() {
                bits |= (f as u64) << (8 * b);
            }
            while bits != 0 {
                let j = k * 8 + bits.trailing_zeros() as usize / 8;
                fired.push((off + j) as u32);
                bits &= bits - 1;
            }
        }
        off += len;
    }
    (fired.len() - before) as u64
}

/// One step of IF neurons with memory: neuron `i` charges with `current[i]`; it fires `+1` at
/// `v >= thr[i]` (`v -= thr`), or `-1` when `v < 0` and its net count `n[i] > 0` (`v += thr`: it takes
/// back an earlier spike); `n` counts the net spikes. Indices of `+1` go to `on`, of `-1` to `off`.
/// Returns the number of events.
///
/// ```
/// use spiketrack::snn::neuron::step_memory;
/// let (mut v, mut n, thr) = (vec![0.5], vec![0i32], vec![1.0]);
/// let (mut on, mut off) = (Vec::new(), Vec::new());
/// step_memory(&mut v, &mut n, &[0.6], &thr, &mut on, &mut off); // 1.1 fires
/// step_memory(&mut v, &mut n, &[-0.5], &thr, &mut on, &mut off); // -0.4 takes it back
/// assert_eq!((on, off, n[0]), (vec![0], vec![0], 0));
/// assert!((v[0] - 0.6).abs() < 1e-6);
/// ```
pub fn step_memory(
    v: &mut [f32],
    n: &mut [i32],
    current: &[f32],
    thr: &[f32],
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    signed_blocks(v, Some(n), current, thr, on, off)
}

/// One step of signed IF neurons (a signed value, in place of an ON/OFF pair): neuron `i` charges
/// with `current[i]`; it fires `+1` at `v >= thr[i]` (`v -= thr`) or `-1` at `v < 0` (`v += thr`; a
/// silent channel, `thr = inf`, never fires). From `v = v_init thr` its net count is
/// `floor(v_init + sum I / thr)` of either sign (one event a step). Indices of `+1` go to `on`, of
/// `-1` to `off`; returns the number of events.
pub fn step_signed(
    v: &mut [f32],
    current: &[f32],
    thr: &[f32],
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    signed_blocks(v, None, current, thr, on, off)
}

/// The two-sided step of [`step_memory`] (with net counts `n`) and [`step_signed`] (without), in
/// blocks: a branch-free charge with an event flag per neuron (`+1`, `-1` or 0), then the flags'
/// indices appended to the event lists ([`append_events`]). Large populations are stepped in
/// parts of whole blocks, one per thread ([`crate::par`]), each part's lists appended in order:
/// the same lists as one pass.
fn signed_blocks(
    v: &mut [f32],
    n: Option<&mut [i32]>,
    current: &[f32],
    thr: &[f32],
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    let len = v.len();
    if current.len() != len || thr.len() != len || n.as_ref().is_some_and(|n| n.len() != len) {
        return 0;
    }
    let parts = crate::par::parts(len.div_ceil(BLOCK), 8 * len);
    if parts <= 1 {
        return signed_wide(v, n, current, thr, 0, on, off);
    }
    let per = len.div_ceil(parts).div_ceil(BLOCK) * BLOCK;
    let counts: Vec<Option<&mut [i32]>> = match n {
        Some(n) => n.chunks_mut(per).map(Some).collect(),
        None => (0..len.div_ceil(per)).map(|_| None).collect(),
    };
    let items: Vec<_> = v
        .chunks_mut(per)
        .zip(counts)
        .zip(current.chunks(per).zip(thr.chunks(per)))
        .enumerate()
        .collect();
    let lists = crate::par::map(items, |(k, ((v, n), (c, t)))| {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        signed_wide(v, n, c, t, k * per, &mut a, &mut b);
        (a, b)
    });
    let before = on.len() + off.len();
    for (a, b) in lists {
        on.extend_from_slice(&a);
        off.extend_from_slice(&b);
    }
    (on.len() + off.len() - before) as u64
}

host_wide!(
    fn signed_wide(
        v: &mut [f32],
        n: Option<&mut [i32]>,
        current: &[f32],
        thr: &[f32],
        base: usize,
        on: &mut Vec<u32>,
        off: &mut Vec<u32>,
    ) -> u64 = signed_body
);

/// [`signed_blocks`] of neurons `base ..` (their indices in the lists count from `base`).
#[inline(always)]
fn signed_body(
    v: &mut [f32],
    mut n: Option<&mut [i32]>,
    current: &[f32],
    thr: &[f32],
    base: usize,
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    let len = v.len();
    if current.len() != len || thr.len() != len || n.as_ref().is_some_and(|n| n.len() != len) {
        return 0;
    }
    let before = on.len() + off.len();
    // room for a busy step's events at once (a converted network's neurons fire about once in three
    // steps), sparing most of the copies of a list grown by doubling
    on.reserve(len / 2);
    off.reserve(len / 4);
    let mut flags = [0i8; BLOCK];
    let mut bufs = [[0u32; BLOCK]; 2];
    let mut o = 0usize;
    while o < len {
        let m = BLOCK.min(len - o);
        let (vb, cb, tb) = (&mut v[o..o + m], &current[o..o + m], &thr[o..o + m]);
        match n.as_deref_mut() {
            Some(nb) => {
                let nb = &mut nb[o..o + m];
                for ((((vi, &ci), &ti), ni), fi) in vb
                    .iter_mut()
                    .zip(cb)
                    .zip(tb)
                    .zip(nb.iter_mut())
                    .zip(flags.iter_mut())
                {
                    *vi += ci;
                    let up = *vi >= ti;
                    let down = !up & (*vi < 0.0) & (*ni > 0);
                    *vi -= if up {
                        ti
                    } else if down {
                        -ti
                    } else {
                        0.0
                    };
                    let s = up as i32 - down as i32;
                    *ni += s;
                    *fi = s as i8;
                }
            }
            None => {
                for (((vi, &ci), &ti), fi) in vb.iter_mut().zip(cb).zip(tb).zip(flags.iter_mut()) {
                    *vi += ci;
                    let up = *vi >= ti;
                    let down = !up & (*vi < 0.0) & (ti < f32::INFINITY);
                    *vi -= if up {
                        ti
                    } else if down {
                        -ti
                    } else {
                        0.0
                    };
                    *fi = (up as i32 - down as i32) as i8;
                }
            }
        }
        append_events(&flags[..m], base + o, &mut bufs, on, off);
        o += m;
    }
    (on.len() + off.len() - before) as u64
}

/// The step of a population on the clock: which step it is, of how many, and whether the value is
/// signed (for [`step_burst`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BurstStep {
    /// The step, `0 .. steps`.
    pub t: usize,
    /// Steps in the pass, `T`.
    pub steps: usize,
    /// A signed value (one neuron in place of an ON/OFF pair: net counts down to `-(t + 1)`).
    pub signed: bool,
}

/// One step of burst neurons: IF neurons that may emit several spikes in a step to catch up, and
/// take spikes back only at the last step. Neuron `i` charges with `current[i]`; with its net count
/// `n` (before the step) and `V = v_init thr + sum I - n thr`, its target is
/// `m = clamp(floor(V / thr) + n, lo, t + 1)` (`lo = 0`, or `-(t + 1)` for a signed value): the net
/// count `floor(v_init + sum I / thr)` that a neuron without a step limit would have, at most one a
/// step on average. It emits `k = m - n` events (`V -= k thr`, `n += k`; `k` copies of its index in
/// `on`, or `-k` in `off`), except that before the last step it never moves `n` towards 0 (no
/// spike is taken back early: `k` is dropped when it has the other sign than a non-zero `n`).
///
/// After the last step `n = clamp(floor(v_init + sum I / thr), lo, T)`: QCFS's count at `L = T` of
/// the summed current, so a network of them ends every pass with its ANN's counts wherever the
/// sites between are linear in the counts (convs, adds, routing), whatever the order in which the
/// spikes arrived. (With one event a step, [`step_memory`], a neuron whose input comes late cannot
/// catch up.) Silent channels (`thr = inf`) never fire. Returns the number of events (a burst of
/// `k` counts `k`: each is a spike that every synapse receives).
///
/// ```
/// use spiketrack::snn::neuron::{step_burst, BurstStep};
/// let (mut v, mut n, thr) = (vec![0.5], vec![0i32], vec![1.0]);
/// let (mut on, mut off) = (Vec::new(), Vec::new());
/// let s = |t| BurstStep { t, steps: 3, signed: false };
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
    let len = v.len();
    if current.len() != len || thr.len() != len || n.len() != len {
        return 0;
    }
    let hi = (step.t + 1) as f32;
    let bounds = (if step.signed { -hi } else { 0.0 }, hi, step.t + 1 >= step.steps);
    // large populations in parts of whole blocks, one per thread, each part's lists appended in
    // order: the same lists as one pass (as `signed_blocks`)
    let parts = crate::par::parts(len.div_ceil(BLOCK), 8 * len);
    if parts <= 1 {
        return burst_part(v, n, current, thr, bounds, 0, on, off);
    }
    let per = len.div_ceil(parts).div_ceil(BLOCK) * BLOCK;
    let items: Vec<_> = v
        .chunks_mut(per)
        .zip(n.chunks_mut(per))
        .zip(current.chunks(per).zip(thr.chunks(per)))
        .enumerate()
        .collect();
    let lists = crate::par::map(items, |(k, ((v, n), (c, t)))| {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        burst_part(v, n, c, t, bounds, k * per, &mut a, &mut b);
        (a, b)
    });
    let before = on.len() + off.len();
    for (a, b) in lists {
        on.extend_from_slice(&a);
        off.extend_from_slice(&b);
    }
    (on.len() + off.len() - before) as u64
}

/// [`step_burst`] of neurons `base ..` (their indices in the lists count from `base`), block by
/// block. Returns the number of events.
#[allow(clippy::too_many_arguments)]
fn burst_part(
    v: &mut [f32],
    n: &mut [i32],
    current: &[f32],
    thr: &[f32],
    bounds: (f32, f32, bool),
    base: usize,
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    let len = v.len();
    let before = on.len() + off.len();
    let (mut ks, mut flags) = ([0i32; BLOCK], [0i8; BLOCK]);
    let mut bufs = [[0u32; BLOCK]; 2];
    let mut o = 0usize;
    while o < len {
        let m = BLOCK.min(len - o);
        let bursts = burst_block(
            &mut v[o..o + m],
            &mut n[o..o + m],
            &current[o..o + m],
            &thr[o..o + m],
            bounds,
            (&mut ks[..m], &mut flags[..m]),
        );
        if !bursts {
            // one event at most per neuron (most blocks): the branch-free lists of the flags
            append_events(&flags[..m], base + o, &mut bufs, on, off);
        } else {
            append_counts(&ks[..m], &flags[..m], base + o, on, off);
        }
        o += m;
    }
    (on.len() + off.len() - before) as u64
}

host_wide!(
    fn burst_block(
        v: &mut [f32],
        n: &mut [i32],
        current: &[f32],
        thr: &[f32],
        bounds: (f32, f32, bool),
        out: (&mut [i32], &mut [i8]),
    ) -> bool = burst_body
);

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
/// finite bounds `lo - n` and `hi - n`), so `|k| <= 2 (t + 1) <= 2 MAX_TIMESTEPS` fits an i32 and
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

    /// Memory and signed neurons: the scalar rules of their docs, step by step, on random currents
    /// (silent channels never fire and stay finite).
    #[test]
    fn memory_and_signed_neurons_follow_their_rules() {
        let mut r = 0x9e3779b97f4a7c15u64;
        let mut next = || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            (r % 4000) as f32 / 1000.0 - 2.0
        };
        let n = 700;
        let thr: Vec<f32> = (0..n)
            .map(|i| {
                if i % 7 == 3 {
                    f32::INFINITY
                } else {
                    0.3 + (i % 5) as f32 * 0.4
                }
            })
            .collect();
        let (mut vm, mut cm, mut vs) = (vec![0.2f32; n], vec![0i32; n], vec![0.2f32; n]);
        let (mut vm2, mut cm2, mut vs2) = (vm.clone(), cm.clone(), vs.clone());
        for _ in 0..30 {
            let cur: Vec<f32> = (0..n).map(|_| next()).collect();
            let (mut on, mut off, mut son, mut soff) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            step_memory(&mut vm, &mut cm, &cur, &thr, &mut on, &mut off);
            step_signed(&mut vs, &cur, &thr, &mut son, &mut soff);
            for i in 0..n {
                let t = thr[i];
                vm2[i] += cur[i];
                let e = if vm2[i] >= t {
                    vm2[i] -= t;
                    cm2[i] += 1;
                    1
                } else if vm2[i] < 0.0 && cm2[i] > 0 {
                    vm2[i] += t;
                    cm2[i] -= 1;
                    -1
                } else {
                    0
                };
                assert_eq!(e == 1, on.contains(&(i as u32)));
                assert_eq!(e == -1, off.contains(&(i as u32)));
                vs2[i] += cur[i];
                let e = if vs2[i] >= t {
                    vs2[i] -= t;
                    1
                } else if vs2[i] < 0.0 && t.is_finite() {
                    vs2[i] += t;
                    -1
                } else {
                    0
                };
                assert_eq!(e == 1, son.contains(&(i as u32)));
                assert_eq!(e == -1, soff.contains(&(i as u32)));
            }
            assert_eq!((&vm, &cm, &vs), (&vm2, &cm2, &vs2));
            assert!(vm.iter().chain(&vs).all(|v| v.is_finite()));
        }
    }

    /// Burst neurons: the scalar rule of [`step_burst`] step by step (events with multiplicity, |n|
    /// never falling before the last step, at most `t + 1`), and after the last step QCFS's count at
    /// `L = T` of the summed current, `clamp(floor(v_init + sum I / thr), lo, T)` (in `f64`; only
    /// values within rounding of an integer may differ), for ReLU and signed sites.
    #[test]
    fn burst_neurons_end_at_the_qcfs_count_of_their_summed_current() {
        let mut r = 0x2545f4914f6cdd1du64;
        let mut next = move || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            r
        };
        let (n, v_init) = (600, 0.5f32);
        for steps in [1usize, 2, 4, 7, 16] {
            for signed in [false, true] {
                let thr: Vec<f32> = (0..n)
                    .map(|i| {
                        if i % 11 == 5 {
                            f32::INFINITY
                        } else {
                            0.25 + (i % 7) as f32 * 0.3
                        }
                    })
                    .collect();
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
                    let step = BurstStep { t, steps, signed };
                    let (mut on, mut off) = (Vec::new(), Vec::new());
                    events += step_burst(&mut v, &mut cnt, &cur, &thr, step, &mut on, &mut off);
                    assert!(on.windows(2).all(|w| w[0] <= w[1]));
                    assert!(off.windows(2).all(|w| w[0] <= w[1]));
                    let hi = (t + 1) as f32;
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
                        assert!(ups == 0 || downs == 0);
                        assert!(cnt2[i].unsigned_abs() as usize <= t + 1);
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
                    let lo = if signed { -(steps as f64) } else { 0.0 };
                    let want = x.floor().clamp(lo, steps as f64) as i32;
                    if (x - x.round()).abs() < 1e-4 {
                        ties += 1;
                        assert!((cnt[i] - want).abs() <= 1);
                    } else {
                        assert_eq!(cnt[i], want, "neuron {i}, T = {steps}, signed {signed}");
                    }
                }
                assert!(ties < n / 50, "{ties} ties");
            }
        }
    }

    #[test]
    fn a_pair_fires_on_for_positive_and_off_for_negative() {
        let thr = [1.0f32, 1.0];
        let (mut a, mut b) = (rest(&thr, 0.5), rest(&thr, 0.5));
        let (mut on, mut off) = (Vec::new(), Vec::new());
        let cur = [0.6, -0.6];
        step_population(&mut a, &cur, 1.0, &thr, &mut on);
        step_population(&mut b, &cur, -1.0, &thr, &mut off);
        assert_eq!((on, off), (vec![0], vec![1]));
    }
}
