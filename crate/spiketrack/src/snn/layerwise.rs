//! The layerwise schedule's IF population: all `T` steps at once, neuron-major, into packed spike
//! words and counts.

use crate::error::{Error, Result};
use crate::snn::charge::charge_fire;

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
