//! IF populations stepped on the global clock: the blocked step kernels of plain
//! ([`step_population`]), memory ([`step_memory`]) and signed ([`step_signed`]) neurons (burst
//! neurons: `snn::burst`).

use crate::nn::wide::host_wide;
use crate::snn::charge::charge_fire;
use crate::snn::events::{append_events, append_parts, BLOCK};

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
    append_parts(lists, on, off)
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

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::snn::charge::rest;

    /// A xorshift stream from `seed`.
    pub(in crate::snn) fn xorshift(mut r: u64) -> impl FnMut() -> u64 {
        move || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            r
        }
    }

    /// `n` thresholds `base + (i % period) step`, every `every`-th (at `at`) a silent channel.
    pub(in crate::snn) fn thresholds(
        n: usize,
        (every, at): (usize, usize),
        base: f32,
        step: f32,
        period: usize,
    ) -> Vec<f32> {
        (0..n)
            .map(|i| {
                if i % every == at {
                    f32::INFINITY
                } else {
                    base + (i % period) as f32 * step
                }
            })
            .collect()
    }

    /// Memory and signed neurons: the scalar rules of their docs, step by step, on random currents
    /// (silent channels never fire and stay finite).
    #[test]
    fn memory_and_signed_neurons_follow_their_rules() {
        let mut bits = xorshift(0x9e3779b97f4a7c15);
        let mut next = || (bits() % 4000) as f32 / 1000.0 - 2.0;
        let n = 700;
        let thr = thresholds(n, (7, 3), 0.3, 0.4, 5);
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
