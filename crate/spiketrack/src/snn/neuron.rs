//! The integrate-and-fire neuron (the paper's Eqs. 1-2): the one home of its dynamics, for a single
//! neuron, a population stepped on the global clock, a population run over all `T` steps at once,
//! and the closed form of a constant drive.
//!
//! `V[t] = V[t-1] + I[t]`; a spike `s = 1` when `V[t] >= V_thr` (**fires at `>=`**, like
//! spikingjelly's heaviside); then reset by subtraction `V[t] -= s * V_thr` (soft reset, keeps the
//! residual, needed for conversion) or to zero (hard reset, for comparison). The membrane starts at
//! `V[-1] = v_init * V_thr` (`v_init = 1/2` is Bu et al.'s half-threshold initialisation). A channel
//! whose threshold is not positive (it never activated in calibration) never fires.
//!
//! Every path below charges and fires through [`charge_fire`], so the arithmetic per neuron and step
//! is the same `f32` sequence (`v + i`, compare, `v - thr`) whichever schedule runs it.

use crate::error::{Error, Result};
use crate::nn::activation::{at_least, at_most, floor_small, small_int};
use crate::nn::wide::host_wide;

/// How the membrane is reset after a spike.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reset {
    /// `V -= V_thr` (the conversion needs this one).
    Subtract,
    /// `V = 0`.
    ToZero,
}

/// Parameters of one IF neuron.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IfParams {
    /// Firing threshold `V_thr` (> 0).
    pub threshold: f32,
    /// Reset rule.
    pub reset: Reset,
}

/// One step of a soft-reset IF neuron: `v += i`, fire when `v >= thr`, then `v -= thr`. Branch-free,
/// so that a loop of it vectorises.
#[inline(always)]
pub fn charge_fire(v: &mut f32, i: f32, thr: f32) -> bool {
    *v += i;
    let f = *v >= thr;
    *v -= if f { thr } else { 0.0 };
    f
}

/// One timestep of an IF neuron: integrates `input` into `v`, fires at `v >= threshold`, resets.
/// Returns whether it fired.
///
/// ```
/// use spiketrack::snn::{if_step, IfParams, Reset};
/// let p = IfParams { threshold: 1.0, reset: Reset::Subtract };
/// let mut v = 0.5; // half-threshold start
/// assert!(!if_step(&p, &mut v, 0.4)); // 0.9 < 1
/// assert!(if_step(&p, &mut v, 0.1));  // exactly 1.0 fires (>=)
/// assert_eq!(v, 0.0);
/// ```
#[inline]
pub fn if_step(p: &IfParams, v: &mut f32, input: f32) -> bool {
    match p.reset {
        Reset::Subtract => charge_fire(v, input, p.threshold),
        Reset::ToZero => {
            *v += input;
            let fire = *v >= p.threshold;
            if fire {
                *v = 0.0;
            }
            fire
        }
    }
}

/// The threshold a population fires at: `thr`, or `+inf` (never) for a channel whose threshold is
/// not positive or not a number.
#[inline]
pub fn effective_threshold(thr: f32) -> f32 {
    if thr > 0.0 {
        thr
    } else {
        f32::INFINITY
    }
}

/// Membranes of a population at rest: `v_init * thr[i]` for neuron `i`'s threshold (from
/// [`effective_threshold`], one per neuron), 0 for a neuron that never fires.
pub fn rest(thr: &[f32], v_init: f32) -> Vec<f32> {
    thr.iter()
        .map(|&t| if t.is_finite() { v_init * t } else { 0.0 })
        .collect()
}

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

/// Which IF neuron a converted network's firing sites are, on the time-stepped clock. (The layerwise
/// schedule drives every population with a constant current and counts in closed form; for a
/// constant current a memory neuron never takes a spike back, and a signed neuron counts like an
/// ON/OFF pair but for exact ties, so it keeps plain IF neurons.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NeuronModel {
    /// The plain IF neuron ([`charge_fire`]); a signed value is an ON/OFF pair of them.
    #[default]
    If,
    /// IF neurons with memory (Wang et al., IJCAI 2022): a neuron whose membrane falls below 0
    /// emits a negative spike that takes back one it emitted before ([`step_memory`]); a signed value
    /// is one signed neuron with both thresholds ([`step_signed`]) in place of an ON/OFF pair. The
    /// net count then follows `floor(v_init + sum I / V_thr)` at every step (one event a step), so
    /// early over-firing is corrected.
    Memory,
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
/// indices appended to the event lists ([`append_events`]).
fn signed_blocks(
    v: &mut [f32],
    n: Option<&mut [i32]>,
    current: &[f32],
    thr: &[f32],
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    signed_wide(v, n, current, thr, on, off)
}

host_wide!(
    fn signed_wide(
        v: &mut [f32],
        n: Option<&mut [i32]>,
        current: &[f32],
        thr: &[f32],
        on: &mut Vec<u32>,
        off: &mut Vec<u32>,
    ) -> u64 = signed_body
);

#[inline(always)]
fn signed_body(
    v: &mut [f32],
    mut n: Option<&mut [i32]>,
    current: &[f32],
    thr: &[f32],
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
        append_events(&flags[..m], o, &mut bufs, on, off);
        o += m;
    }
    (on.len() + off.len() - before) as u64
}

/// Appends `base + j` to `on` for each flag `flags[j] = +1` and to `off` for each `-1`, in ascending
/// order, through the block buffers `bufs` (`flags.len() <= BLOCK`; flags past `BLOCK` are
/// ignored). Per 64 flags, a bit mask of each sign (a vector compare and a byte mask where the
/// host has one), then one store per set bit. (A converted network's neurons fire about once in
/// three steps, so nearly every word holds events, and a branch per event on its sign mispredicts.)
#[inline(always)]
fn append_events(
    flags: &[i8],
    base: usize,
    bufs: &mut [[u32; BLOCK]; 2],
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) {
    let (mut a, mut b) = (0usize, 0usize);
    for (k, word) in flags.chunks(64).take(BLOCK / 64).enumerate() {
        let (mut up, mut down) = match <&[i8; 64]>::try_from(word) {
            Ok(w) => sign_masks(w),
            Err(_) => {
                let mut w = [0i8; 64];
                w[..word.len()].copy_from_slice(word);
                sign_masks(&w)
            }
        };
        let o = base + 64 * k;
        // at most BLOCK events per list: the mask only lets the compiler drop the bounds check
        while up != 0 {
            bufs[0][a & (BLOCK - 1)] = (o + up.trailing_zeros() as usize) as u32;
            a += 1;
            up &= up - 1;
        }
        while down != 0 {
            bufs[1][b & (BLOCK - 1)] = (o + down.trailing_zeros() as usize) as u32;
            b += 1;
            down &= down - 1;
        }
    }
    on.extend_from_slice(&bufs[0][..a.min(BLOCK)]);
    off.extend_from_slice(&bufs[1][..b.min(BLOCK)]);
}

/// The masks of the flags `> 0` and `< 0` among 64 (bit `j` for flag `j`).
#[inline(always)]
fn sign_masks(w: &[i8; 64]) -> (u64, u64) {
    let (mut up, mut down) = (0u64, 0u64);
    for (j, &f) in w.iter().enumerate() {
        up |= ((f > 0) as u64) << j;
        down |= ((f < 0) as u64) << j;
    }
    (up, down)
}

/// Neurons charged per block of [`step_population`] and [`signed_blocks`] (a power of two:
/// [`append_events`]).
const BLOCK: usize = 256;

/// Bits per word of a neuron's packed spike history (layerwise schedule).
pub(crate) const WORD: usize = 32;

/// Neurons integrated side by side (two 4-lane vectors).
const LANES: usize = 8;

/// A population of IF neurons over all `steps.len()` steps at once (the layerwise schedule, CHW):
/// `steps[t]` is the input current of step `t` (`[C, H, W]` flattened; a constant current is the same
/// slice every step), `thresholds` one per channel, membranes from `v_init * V_thr`, each step through
/// [`charge_fire`]. Neuron-major: a block of [`LANES`] neurons keeps its membranes in registers for all
/// `T` steps and writes its packed spike words (`ceil(T / 32)` per neuron, bit `t % 32` of word
/// `t / 32`) and counts once. Returns `(words, counts, total spikes)`.
pub(crate) fn population_over_steps(
    steps: &[&[f32]],
    (c, h, w): (usize, usize, usize),
    thresholds: &[f32],
    v_init: f32,
) -> Result<(Vec<u32>, Vec<u32>, u64)> {
    let hw = h * w;
    let n = c * hw;
    if thresholds.len() != c {
        return Err(Error::Shape {
            op: "fire",
            detail: format!("{} thresholds for {c} channels", thresholds.len()),
        });
    }
    if let Some(bad) = steps.iter().find(|s| s.len() != n) {
        return Err(Error::Shape {
            op: "fire",
            detail: format!("a step's current has {} values for {n} neurons", bad.len()),
        });
    }
    let t = steps.len();
    let wpn = t.div_ceil(WORD);
    let mut counts = vec![0u32; n];
    let mut words = vec![0u32; n * wpn];
    let mut total = 0u64;
    for (ch, &thr) in thresholds.iter().enumerate() {
        if thr.is_nan() || thr <= 0.0 {
            continue;
        }
        let v0 = v_init * thr;
        let base = ch * hw;
        let mut i0 = 0;
        while i0 + LANES <= hw {
            let mut v = [v0; LANES];
            let mut word = [0u32; LANES];
            let mut cnt = [0u32; LANES];
            for (step, cur) in steps.iter().enumerate() {
                let cur: &[f32; LANES] = match cur[base + i0..base + i0 + LANES].try_into() {
                    Ok(a) => a,
                    Err(_) => continue, // unreachable: the slice has LANES values
                };
                let bit = (step % WORD) as u32;
                for j in 0..LANES {
                    let f = charge_fire(&mut v[j], cur[j], thr);
                    word[j] |= (f as u32) << bit;
                    cnt[j] += f as u32;
                }
                if step % WORD == WORD - 1 || step + 1 == t {
                    let k = step / WORD;
                    for (j, wd) in word.iter_mut().enumerate() {
                        words[(base + i0 + j) * wpn + k] = *wd;
                        *wd = 0;
                    }
                }
            }
            for (j, &k) in cnt.iter().enumerate() {
                counts[base + i0 + j] = k;
                total += k as u64;
            }
            i0 += LANES;
        }
        for i in base + i0..base + hw {
            let mut v = v0;
            for (step, cur) in steps.iter().enumerate() {
                let f = charge_fire(&mut v, cur[i], thr);
                words[i * wpn + step / WORD] |= (f as u32) << (step % WORD);
                counts[i] += f as u32;
            }
            total += counts[i] as u64;
        }
    }
    Ok((words, counts, total))
}

/// Currents within this fraction below the threshold fire every step ([`constant_count`]).
const RATIO_ONE: f32 = 1e-5;

/// Spikes in the first `t` steps of an IF neuron (soft reset, threshold `thr > 0`, membrane
/// starting at `v0 = v_init * thr` with `v_init` in `[0, 1]`) driven by the constant current `i`:
///
/// `n(t) = min(t, floor(v_init + t i / thr))` for `i >= 0`, and `0` for `i < 0`.
///
/// Proof for `0 <= i < thr`: the membrane after `t` steps is `v0 + t i - thr n(t)`, and soft reset
/// keeps it in `[0, thr)` after every step (it gains `i < thr`, and loses `thr` exactly when it
/// reaches `thr`; `v0 = thr` fires at once), so `n(t)` is the largest integer with
/// `thr n(t) <= v0 + t i`. For `i >= thr` the membrane reaches `thr` every step: `n(t) = t`. For
/// `i < 0` it only falls from `v0 <= thr`, below `thr` from the first step. At `t = L` and
/// `v_init = 1/2` this is QCFS's `clamp(floor(L i / thr + 1/2), 0, L)`.
///
/// The closed form is what the step-by-step simulation ([`charge_fire`]) computes in exact
/// arithmetic; in `f32` the two differ only where `v_init + t i / thr` lies within rounding of an
/// integer (the simulation accumulates `t` roundings, this form three). Currents within
/// `1e-5 thr` below `thr` count as `thr` (every step), which keeps `n(t) - n(t - 1)` in `{0, 1}`
/// under rounding and is exact whenever `v_init >= 1e-5 t`.
///
/// ```
/// use spiketrack::snn::neuron::constant_count;
/// assert_eq!(constant_count(0.3, 1.0, 0.5, 4), 1); // 0.5 + 1.2 = 1.7
/// assert_eq!(constant_count(0.3, 1.0, 0.5, 5), 2); // 0.5 + 1.5 = 2.0 fires at >=
/// assert_eq!(constant_count(2.0, 1.0, 0.5, 5), 5); // at most one spike a step
/// assert_eq!(constant_count(-1.0, 1.0, 0.5, 5), 0);
/// ```
#[inline]
pub fn constant_count(i: f32, thr: f32, v_init: f32, t: usize) -> u32 {
    if thr.is_nan() || thr <= 0.0 {
        return 0; // also NaN
    }
    small_int(constant_count_scaled(i, 1.0 / thr, v_init, t as f32))
}

/// [`constant_count`] with the reciprocal threshold `inv_thr = 1 / thr` in hand (`thr > 0`) and `t`
/// as a float (`t < 2^23`); the count as an integer-valued float in `0..=t`.
#[inline(always)]
pub(crate) fn constant_count_scaled(i: f32, inv_thr: f32, v_init: f32, t: f32) -> f32 {
    // Branch-free float operations only, so that a channel's loop vectorises. `at_least` first: a
    // NaN current gives `r -> 0`, then `i < 0` is false and the count is `floor(v_init)`, as
    // for a zero current.
    let r = i * inv_thr;
    let x = at_most(v_init + t * at_least(r, 0.0), t);
    let x = if r >= 1.0 - RATIO_ONE { t } else { x };
    let x = if i < 0.0 { 0.0 } else { x };
    floor_small(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn fires_at_equality_not_below() {
        let p = IfParams {
            threshold: 2.0,
            reset: Reset::Subtract,
        };
        let mut v = 0.0;
        assert!(!if_step(&p, &mut v, 1.999_999));
        let mut v = 0.0;
        assert!(if_step(&p, &mut v, 2.0));
    }

    #[test]
    fn soft_reset_keeps_residual_hard_reset_drops_it() {
        let soft = IfParams {
            threshold: 1.0,
            reset: Reset::Subtract,
        };
        let hard = IfParams {
            threshold: 1.0,
            reset: Reset::ToZero,
        };
        let (mut vs, mut vh) = (0.0, 0.0);
        assert!(if_step(&soft, &mut vs, 1.5));
        assert!(if_step(&hard, &mut vh, 1.5));
        assert_eq!((vs, vh), (0.5, 0.0));
        // Soft reset: rate over T steps of constant input a tends to a / threshold.
        let (mut v, mut n) = (0.0, 0);
        for _ in 0..1000 {
            n += if_step(&soft, &mut v, 0.37) as u32;
        }
        assert_eq!(n, 370);
    }

    #[test]
    fn at_most_one_spike_per_step_and_negative_input_never_fires() {
        let p = IfParams {
            threshold: 1.0,
            reset: Reset::Subtract,
        };
        let mut v = 0.0;
        assert!(if_step(&p, &mut v, 5.0));
        assert_eq!(v, 4.0); // the residual waits for later steps
        let mut v = 0.0;
        for _ in 0..10 {
            assert!(!if_step(&p, &mut v, -1.0));
        }
    }

    /// The step of a population, the over-all-steps population and the closed form are the same
    /// neuron: spikes step by step equal [`if_step`] on every neuron.
    fn plain(v0: f32, cur: &[f32], thr: f32) -> Vec<bool> {
        let p = IfParams {
            threshold: thr,
            reset: Reset::Subtract,
        };
        let mut v = v0;
        cur.iter().map(|&i| if_step(&p, &mut v, i)).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]
        #[test]
        fn every_population_path_is_the_scalar_neuron(
            t in 1usize..40, c in 1usize..5, hw in 1usize..12, v_init in 0.0f32..=1.0, seed in any::<u64>(),
        ) {
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let thr: Vec<f32> = (0..c).map(|k| if k == 2 { 0.0 } else { 0.2 + (next() % 300) as f32 / 100.0 }).collect();
            let n = c * hw;
            // per-step currents, HWC for the clock, CHW for the layerwise population
            let cur_hwc: Vec<Vec<f32>> = (0..t).map(|_| (0..n).map(|_| (next() % 4000) as f32 / 1000.0 - 1.5).collect()).collect();
            let chw = |s: &Vec<f32>| -> Vec<f32> { (0..n).map(|i| { let (ch, p) = (i / hw, i % hw); s[p * c + ch] }).collect() };
            let cur_chw: Vec<Vec<f32>> = cur_hwc.iter().map(chw).collect();
            let eff: Vec<f32> = thr.iter().map(|&x| effective_threshold(x)).collect();
            let eff_hwc: Vec<f32> = (0..n).map(|i| eff[i % c]).collect();
            let eff_chw: Vec<f32> = (0..n).map(|i| eff[i / hw]).collect();
            let (mut v, mut vc) = (rest(&eff_hwc, v_init), rest(&eff_chw, v_init));
            let mut stepped = vec![vec![false; n]; t];
            for (step, cur) in cur_hwc.iter().enumerate() {
                let mut fired = Vec::new();
                step_population(&mut v, cur, 1.0, &eff_hwc, &mut fired);
                prop_assert!(fired.windows(2).all(|w| w[0] < w[1]));
                for i in fired { stepped[step][i as usize] = true; }
                // the same population in [C, H, W] order fires the same neurons
                let mut fc = Vec::new();
                step_population(&mut vc, &cur_chw[step], 1.0, &eff_chw, &mut fc);
                let mut back: Vec<u32> = fc.iter().map(|&i| { let (ch, p) = (i as usize / hw, i as usize % hw); (p * c + ch) as u32 }).collect();
                back.sort_unstable();
                let mut here: Vec<u32> = (0..n as u32).filter(|&i| stepped[step][i as usize]).collect();
                here.sort_unstable();
                prop_assert_eq!(back, here);
            }
            let refs: Vec<&[f32]> = cur_chw.iter().map(|s| s.as_slice()).collect();
            let (words, counts, total) = population_over_steps(&refs, (c, hw, 1), &thr, v_init).unwrap();
            let wpn = t.div_ceil(WORD);
            prop_assert_eq!(total, counts.iter().map(|&k| k as u64).sum::<u64>());
            for i in 0..n {
                let (ch, p) = (i / hw, i % hw);
                let hwc = p * c + ch;
                let seq: Vec<f32> = cur_chw.iter().map(|s| s[i]).collect();
                let want = if thr[ch] > 0.0 { plain(v_init * thr[ch], &seq, thr[ch]) } else { vec![false; t] };
                for step in 0..t {
                    prop_assert_eq!(stepped[step][hwc], want[step]);
                    prop_assert_eq!((words[i * wpn + step / WORD] >> (step % WORD)) & 1 == 1, want[step]);
                }
                prop_assert_eq!(counts[i] as usize, want.iter().filter(|&&f| f).count());
            }
        }
    }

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

    proptest! {
        /// The event lists of a block of flags are the plain filter of its indices by sign.
        #[test]
        fn events_are_the_flags_filtered_by_sign(
            flags in proptest::collection::vec(-1i8..=1, 0..=BLOCK), base in 0usize..10_000,
        ) {
            let (mut on, mut off) = (vec![7], Vec::new());
            append_events(&flags, base, &mut [[0; BLOCK]; 2], &mut on, &mut off);
            let of = |s: i8| flags.iter().enumerate().filter(move |&(_, &f)| f == s).map(|(j, _)| (base + j) as u32);
            prop_assert_eq!(on, std::iter::once(7).chain(of(1)).collect::<Vec<_>>());
            prop_assert_eq!(off, of(-1).collect::<Vec<_>>());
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
