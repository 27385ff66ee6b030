//! Spike trains: a population's spikes over the `T` steps of the layerwise schedule
//! ([`SpikeTrain`], packed or in the closed form of a constant drive) and the ON/OFF pair of
//! populations on a signed value ([`OnOffPair`]).

use crate::error::{Error, Result};
use crate::nn::activation::small_int;
use crate::snn::neuron::{constant_count, constant_count_scaled, population_over_steps, WORD};
use ndarray::Array3;

/// When each neuron of a [`SpikeTrain`] fires.
#[derive(Debug, Clone, PartialEq)]
enum Timing {
    /// `words[i * wpn + t / 32] >> (t % 32) & 1` is 1 when neuron `i = (c * H + y) * W + x` fired
    /// at step `t` (`wpn = ceil(T / 32)` words per neuron).
    Packed(Vec<u32>),
    /// The population was driven by a constant current `current[i]`, membranes starting at
    /// `v_init * V_thr` (`thr[c]` per channel): its spike times follow in closed form
    /// ([`constant_count`]) and are produced when a consumer asks for them.
    Constant {
        current: Vec<f32>,
        v_init: f32,
        thr: Vec<f32>,
    },
}

/// A binary spike train over `T` steps of a `[C, H, W]` population.
///
/// Each neuron's spike count is kept; its spike times are either packed neuron-major into
/// `ceil(T / 32)` words (bit `t % 32` of word `t / 32` is step `t`) or, for a population driven by
/// a constant current, derived from that current on demand. Consumers that only need rates read
/// the counts; event-driven layers read the spikes step by step ([`SpikeTrain::fired`]).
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
    /// Spike times.
    timing: Timing,
    /// Spikes per neuron over all steps.
    counts: Vec<u32>,
    /// Value carried by one spike of each channel.
    pub scale: Vec<f32>,
}

impl SpikeTrain {
    /// An all-silent train.
    pub fn silent(t: usize, c: usize, h: usize, w: usize, scale: Vec<f32>) -> Self {
        let n = c * h * w;
        SpikeTrain {
            t,
            c,
            h,
            w,
            timing: Timing::Packed(vec![0; n * t.div_ceil(WORD)]),
            counts: vec![0; n],
            scale,
        }
    }

    /// The train of IF neurons driven for `t` steps by the constant current `current` (one
    /// threshold per channel, membranes starting at `v_init * V_thr`, `v_init` in `[0, 1]`), in
    /// closed form: each neuron fires [`constant_count`] times. Returns the train and its spike
    /// total.
    /// The current is kept (moved, not copied) to derive spike times on demand.
    pub fn constant_drive(
        t: usize,
        current: Array3<f32>,
        thresholds: &[f32],
        v_init: f32,
    ) -> Result<(SpikeTrain, u64)> {
        let (c, h, w) = current.dim();
        if thresholds.len() != c || !(0.0..=1.0).contains(&v_init) {
            return Err(Error::Shape {
                op: "fire",
                detail: format!(
                    "{} thresholds for {c} channels, v_init {v_init}",
                    thresholds.len()
                ),
            });
        }
        let hw = h * w;
        let n = c * hw;
        let current = if current.is_standard_layout() {
            // the logical elements are `raw[off..off + n]`: the whole buffer for the runner's currents
            let (raw, off) = current.into_raw_vec_and_offset();
            match off.unwrap_or(0) {
                0 if raw.len() == n => raw,
                o => raw[o..o + n].to_vec(),
            }
        } else {
            current.iter().copied().collect()
        };
        let mut counts = vec![0u32; n];
        let mut total = 0u64;
        for ((&thr, k), cur) in thresholds
            .iter()
            .zip(counts.chunks_mut(hw.max(1)))
            .zip(current.chunks(hw.max(1)))
        {
            if thr.is_nan() || thr <= 0.0 {
                continue; // a channel that never activated in calibration never fires
            }
            let (inv, tf) = (1.0 / thr, t as f32);
            let mut sum = 0u32;
            for (n, &i) in k.iter_mut().zip(cur) {
                *n = small_int(constant_count_scaled(i, inv, v_init, tf));
                sum += *n;
            }
            total += sum as u64;
        }
        let train = SpikeTrain {
            t,
            c,
            h,
            w,
            timing: Timing::Constant {
                current,
                v_init,
                thr: thresholds.to_vec(),
            },
            counts,
            scale: thresholds.to_vec(),
        };
        Ok((train, total))
    }

    /// The same spikes carrying the opposite values (`scale -> -scale`): the OFF population of an
    /// ON/OFF pair, whose neurons are driven by `-x` and whose spikes stand for `-V_thr`.
    pub fn inverted(mut self) -> SpikeTrain {
        for s in &mut self.scale {
            *s = -*s;
        }
        self
    }
    /// Words per neuron.
    #[inline]
    fn wpn(&self) -> usize {
        self.t.div_ceil(WORD)
    }
    /// Neurons in the population, `C H W`.
    pub fn neurons(&self) -> usize {
        self.counts.len()
    }
    /// Whether neuron `i` (flat `[C, H, W]` index) fired at step `t` (0-based).
    #[inline]
    pub fn fired(&self, t: usize, i: usize) -> bool {
        match &self.timing {
            Timing::Packed(words) => (words[i * self.wpn() + t / WORD] >> (t % WORD)) & 1 == 1,
            Timing::Constant {
                current,
                v_init,
                thr,
            } => {
                let thr = thr[i / (self.h * self.w).max(1)];
                constant_count(current[i], thr, *v_init, t + 1)
                    > constant_count(current[i], thr, *v_init, t)
            }
        }
    }
    /// Packs the spike times of a constant drive into words (a no-op for packed trains).
    fn materialise(&mut self) {
        if let Timing::Constant { .. } = self.timing {
            let wpn = self.wpn();
            let mut words = vec![0u32; self.counts.len() * wpn];
            for i in 0..self.counts.len() {
                for t in 0..self.t {
                    words[i * wpn + t / WORD] |= (self.fired(t, i) as u32) << (t % WORD);
                }
            }
            self.timing = Timing::Packed(words);
        }
    }
    /// Sets whether neuron `i` fires at step `t` (its count follows).
    pub fn set(&mut self, t: usize, i: usize, fire: bool) {
        if t >= self.t || i >= self.counts.len() {
            return;
        }
        self.materialise();
        let k = i * self.wpn() + t / WORD;
        let bit = 1u32 << (t % WORD);
        if let Timing::Packed(words) = &mut self.timing {
            if (words[k] & bit != 0) != fire {
                words[k] ^= bit;
                if fire {
                    self.counts[i] += 1;
                } else {
                    self.counts[i] -= 1;
                }
            }
        }
    }
    /// The spikes of step `t`, `[C, H, W]` flattened (1 where a neuron fired).
    pub fn step(&self, t: usize) -> Vec<u8> {
        (0..self.counts.len())
            .map(|i| self.fired(t, i) as u8)
            .collect()
    }
    /// Total number of spikes.
    pub fn count(&self) -> u64 {
        self.counts.iter().map(|&k| k as u64).sum()
    }
    /// Spikes per neuron over all steps, `[C, H, W]` flattened.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }
    /// Rate decoding: `scale[c] * (spikes / T)` per neuron.
    pub fn rate(&self) -> Array3<f32> {
        let hw = self.h * self.w;
        let inv_t = 1.0 / self.t.max(1) as f32;
        let mut v = Vec::with_capacity(self.counts.len());
        for (ch, k) in self.counts.chunks(hw.max(1)).enumerate() {
            let s = self.scale.get(ch).copied().unwrap_or(0.0);
            v.extend(k.iter().map(|&n| n as f32 * s * inv_t));
        }
        Array3::from_shape_vec((self.c, self.h, self.w), v)
            .unwrap_or_else(|_| Array3::zeros((0, 0, 0)))
    }
    /// The value of step `t` as a dense tensor (`scale[c]` where a spike is, else 0).
    pub fn dense_step(&self, t: usize) -> Array3<f32> {
        let hw = self.h * self.w;
        let v = (0..self.counts.len())
            .map(|i| {
                if self.fired(t, i) {
                    self.scale[i / hw]
                } else {
                    0.0
                }
            })
            .collect();
        Array3::from_shape_vec((self.c, self.h, self.w), v)
            .unwrap_or_else(|_| Array3::zeros((0, 0, 0)))
    }
    /// Keeps the window `[y0, y0 + hh) x [x0, x0 + ww)`: neurons outside it never transmit
    /// (the paper's synaptic inhibition for pysot's centre crop, Eq. 11).
    pub fn inhibit_outside(&self, y0: usize, x0: usize, hh: usize, ww: usize) -> SpikeTrain {
        // neuron `dst` of the window is neuron `src` of the population, row by row
        let rows = (0..self.c).flat_map(|c| {
            (0..hh).map(move |y| ((c * self.h + y0 + y) * self.w + x0, (c * hh + y) * ww))
        });
        let wpn = self.wpn();
        let timing = match &self.timing {
            Timing::Packed(words) => {
                let mut o = vec![0u32; self.c * hh * ww * wpn];
                for (src, dst) in rows.clone() {
                    o[dst * wpn..(dst + ww) * wpn]
                        .copy_from_slice(&words[src * wpn..(src + ww) * wpn]);
                }
                Timing::Packed(o)
            }
            Timing::Constant {
                current,
                v_init,
                thr,
            } => {
                let mut o = vec![0f32; self.c * hh * ww];
                for (src, dst) in rows.clone() {
                    o[dst..dst + ww].copy_from_slice(&current[src..src + ww]);
                }
                Timing::Constant {
                    current: o,
                    v_init: *v_init,
                    thr: thr.clone(),
                }
            }
        };
        let mut counts = vec![0u32; self.c * hh * ww];
        for (src, dst) in rows {
            counts[dst..dst + ww].copy_from_slice(&self.counts[src..src + ww]);
        }
        SpikeTrain {
            t: self.t,
            c: self.c,
            h: hh,
            w: ww,
            timing,
            counts,
            scale: self.scale.clone(),
        }
    }
}

/// An ON/OFF pair of IF populations on a signed value `x` (`Runner::fire_on_off`): `on` was driven
/// by `x`, `off` by `-x` and carries `-V_thr` per spike ([`SpikeTrain::inverted`]). Its value
/// `rate(on) + rate(off)` and the spikes per position (`on + off`, what a consumer's accumulations
/// scale with) are computed once, when the pair is made.
#[derive(Debug, Clone, PartialEq)]
pub struct OnOffPair {
    /// The population driven by `x`.
    pub on: SpikeTrain,
    /// The population driven by `-x`.
    pub off: SpikeTrain,
    value: Array3<f32>,
    counts: Vec<u32>,
}

impl OnOffPair {
    /// Pairs two trains of the same shape and length.
    pub fn new(on: SpikeTrain, off: SpikeTrain) -> Result<OnOffPair> {
        if (on.t, on.c, on.h, on.w) != (off.t, off.c, off.h, off.w)
            || on.scale.len() != on.c
            || off.scale.len() != off.c
        {
            return Err(Error::Shape {
                op: "on/off pair",
                detail: format!(
                    "ON {:?} vs OFF {:?}",
                    (on.t, on.c, on.h, on.w),
                    (off.t, off.c, off.h, off.w)
                ),
            });
        }
        let hw = (on.h * on.w).max(1);
        let inv_t = 1.0 / on.t.max(1) as f32;
        let n = on.counts.len();
        let (mut v, mut counts) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for (ch, (p, m)) in on.counts.chunks(hw).zip(off.counts.chunks(hw)).enumerate() {
            let (sp, sm) = (on.scale[ch] * inv_t, off.scale[ch] * inv_t);
            for (&a, &b) in p.iter().zip(m) {
                v.push(a as f32 * sp + b as f32 * sm);
                counts.push(a + b);
            }
        }
        let value = Array3::from_shape_vec((on.c, on.h, on.w), v).map_err(|e| Error::Shape {
            op: "on/off pair",
            detail: e.to_string(),
        })?;
        Ok(OnOffPair {
            on,
            off,
            value,
            counts,
        })
    }
    /// `rate(on) + rate(off)`.
    pub fn value(&self) -> &Array3<f32> {
        &self.value
    }
    /// Consumes the pair into its value.
    pub fn into_value(self) -> Array3<f32> {
        self.value
    }
    /// Spikes of both populations per position, `[C, H, W]` flattened.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }
    /// Both populations kept to a window ([`SpikeTrain::inhibit_outside`]).
    pub fn inhibit_outside(&self, y0: usize, x0: usize, hh: usize, ww: usize) -> Result<OnOffPair> {
        OnOffPair::new(
            self.on.inhibit_outside(y0, x0, hh, ww),
            self.off.inhibit_outside(y0, x0, hh, ww),
        )
    }
}

/// A population of IF neurons driven for `steps.len()` steps (the layerwise schedule): `steps[t]` is
/// the input current of step `t` (`[C, H, W]` flattened), `thresholds` one per channel, membranes
/// from `v_init * V_thr` ([`crate::snn::neuron::population_over_steps`]). Returns the train and its
/// total spike count.
pub(crate) fn integrate_and_fire(
    steps: &[&[f32]],
    (c, h, w): (usize, usize, usize),
    thresholds: &[f32],
    v_init: f32,
) -> Result<(SpikeTrain, u64)> {
    let (words, counts, total) = population_over_steps(steps, (c, h, w), thresholds, v_init)?;
    let mut train = SpikeTrain::silent(0, c, h, w, thresholds.to_vec());
    train.t = steps.len();
    train.timing = Timing::Packed(words);
    train.counts = counts;
    Ok((train, total))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The step-by-step IF neuron in `f64` (the exact-arithmetic stand-in): spike steps.
    fn if_f64(i: f64, thr: f64, v_init: f64, t: usize) -> Vec<bool> {
        let mut v = v_init * thr;
        (0..t)
            .map(|_| {
                v += i;
                let f = v >= thr;
                if f {
                    v -= thr;
                }
                f
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]
        /// The closed form gives the step-by-step neuron's spikes, step by step, wherever the exact
        /// value `v_init + t i / thr` is not within rounding of an integer; its counts are the sums of
        /// its steps; a window of it equals the window of its materialised bits.
        #[test]
        fn constant_drive_is_the_if_neuron(
            t in 1usize..70, v_init in 0.0f32..=1.0, thr in 0.01f32..8.0, seed in any::<u64>(),
        ) {
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; r };
            let cur = Array3::from_shape_fn((2, 3, 5), |_| {
                (next() % 3000) as f32 / 1000.0 * thr - 0.5 * thr
            });
            let (train, total) = SpikeTrain::constant_drive(t, cur.clone(), &[thr, 0.0], v_init).unwrap();
            prop_assert_eq!(total, train.count());
            for i in 0..30 {
                let i_c = cur.as_slice().unwrap()[i];
                let th = if i < 15 { thr } else { 0.0 };
                let steps: Vec<bool> = (0..t).map(|s| train.fired(s, i)).collect();
                prop_assert_eq!(steps.iter().filter(|&&f| f).count() as u32, train.counts()[i]);
                if th == 0.0 {
                    prop_assert_eq!(train.counts()[i], 0);
                    continue;
                }
                let exact = |k: usize| v_init as f64 + k as f64 * i_c as f64 / th as f64;
                let near_edge = (0..=t).any(|k| (exact(k) - exact(k).round()).abs() < 1e-4)
                    || (i_c as f64 / th as f64 - 1.0).abs() < 1e-4;
                if !near_edge {
                    prop_assert_eq!(&steps, &if_f64(i_c as f64, th as f64, v_init as f64, t));
                }
            }
            let mut packed = train.clone();
            packed.set(0, 0, train.fired(0, 0)); // materialises the bits, changes nothing
            prop_assert!(matches!(packed.timing, Timing::Packed(_)));
            let (a, b) = (train.inhibit_outside(1, 1, 2, 3), packed.inhibit_outside(1, 1, 2, 3));
            prop_assert_eq!(a.counts(), b.counts());
            for s in 0..t { prop_assert_eq!(a.step(s), b.step(s)); }
        }
    }

    /// On currents like a layer's, the closed form and the `f32` simulation disagree on almost no
    /// neuron, and at `T = L`, `v_init = 1/2` the closed-form rate is QCFS on almost all of them.
    #[test]
    fn closed_form_agrees_with_the_f32_simulation_and_qcfs() {
        let (c, h, w, t) = (4usize, 32usize, 32usize, 16usize);
        let mut r = 0x9e3779b97f4a7c15u64;
        let mut next = || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            r
        };
        let cur = Array3::from_shape_fn((c, h, w), |_| (next() % 100_000) as f32 / 40_000.0 - 0.5);
        let th = [0.7f32, 1.0, 1.3, 2.0];
        let (closed, _) = SpikeTrain::constant_drive(t, cur.clone(), &th, 0.5).unwrap();
        let slice = cur.as_slice().unwrap();
        let (sim, _) = integrate_and_fire(&vec![slice; t], (c, h, w), &th, 0.5).unwrap();
        let n = c * h * w;
        let differ = (0..n)
            .filter(|&i| closed.counts()[i] != sim.counts()[i])
            .count();
        assert!(differ * 1000 <= n, "{differ} of {n} counts differ");
        let rate = closed.rate();
        let off_qcfs = rate
            .indexed_iter()
            .filter(|&((k, y, x), &v)| v != crate::nn::qcfs(cur[[k, y, x]], th[k], t as u32))
            .count();
        assert!(off_qcfs * 1000 <= n, "{off_qcfs} of {n} rates off QCFS");
    }

    #[test]
    fn inhibition_keeps_only_the_window() {
        let mut tr = SpikeTrain::silent(1, 1, 4, 4, vec![1.0]);
        (0..16).for_each(|i| tr.set(0, i, true));
        let kept = tr.inhibit_outside(1, 1, 2, 2);
        assert_eq!((kept.h, kept.w, kept.count()), (2, 2, 4));
    }
}
