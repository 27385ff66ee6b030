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
//!
//! The scalar neuron and the closed form are here; the charge step is in `snn::charge`, the
//! population kernels in `snn::population` (on the clock, with their spike lists from
//! `snn::events`) and `snn::layerwise` (all steps at once), re-exported from this module.

use crate::nn::activation::{at_least, at_most, floor_small, small_int};

pub use crate::snn::burst::{step_burst, step_burst_counted, BurstStep};
pub use crate::snn::charge::{charge_fire, effective_threshold, rest};
pub(crate) use crate::snn::layerwise::{population_over_steps, WORD};
pub use crate::snn::population::{step_memory, step_population, step_signed};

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
    /// Burst neurons ([`step_burst`]): IF neurons with memory that may emit several spikes in a step
    /// to catch up with their input (burst spikes, Li and Zeng, IJCAI 2022) and take spikes back only
    /// at the last step; a signed value is one such neuron with both signs. After the last step of a
    /// pass a neuron's net count is QCFS's at `L = T` of its summed current, so the time-stepped
    /// network ends with its ANN's counts wherever the sites between are linear in them.
    Burst,
}

impl NeuronModel {
    /// The neuron of a firing site of this model on the clock at `step` (its `t`, `T`, levels and
    /// sign: `step.signed` for a signed value, an ON/OFF pair with plain IF neurons).
    pub fn at(self, step: BurstStep) -> SiteNeuron {
        match (self, step.signed) {
            (NeuronModel::If, false) => SiteNeuron::If(If),
            (NeuronModel::If, true) => SiteNeuron::Pair(IfPair),
            (NeuronModel::Memory, signed) => SiteNeuron::Memory(Memory { signed }),
            (NeuronModel::Burst, _) => SiteNeuron::Burst(Burst(step)),
        }
    }
}

/// What a population keeps between the steps of a pass ([`NeuronState`]'s fields in use).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateShape {
    /// Membranes.
    Membranes,
    /// The membranes of an ON/OFF pair's two populations.
    Pair,
    /// Membranes and net counts (neurons with memory).
    Counted,
}

/// A population's state on the clock, explicit: its membranes `v` (the ON population of a pair),
/// the OFF population's `v_off`, the net counts `n` of neurons with memory, and the threshold each
/// neuron fires at (`[H, W, C]` or `[C, H, W]` like its current; the fields its
/// [`StateShape`] does not use are empty).
#[derive(Debug, Clone, PartialEq)]
pub struct NeuronState {
    /// Which fields are in use.
    pub shape: StateShape,
    /// Membranes.
    pub v: Vec<f32>,
    /// The OFF population's membranes (a pair).
    pub v_off: Vec<f32>,
    /// Net counts (neurons with memory).
    pub n: Vec<i32>,
    /// The threshold each neuron fires at.
    pub thr: Vec<f32>,
}

/// A neuron kind on the global clock: one step of a whole population, `V += I`, fire, reset, with
/// its state passed in and out explicitly (as spikingjelly's `BaseNode.single_step_forward` and
/// norse's `lif_feed_forward_step(input, state, p)`). Events are appended to `on` and `off` (the
/// population's neuron indices, ascending; an OFF event carries `-V_thr`) and counted in the
/// return value. A new kind is a type implementing this, a [`NeuronModel`] and a [`SiteNeuron`]
/// arm.
pub trait Neuron {
    /// The state the kind keeps.
    fn shape(&self) -> StateShape;
    /// Populations per value, the membrane updates per value and step (2 for an ON/OFF pair).
    fn populations(&self) -> usize {
        match self.shape() {
            StateShape::Pair => 2,
            _ => 1,
        }
    }
    /// One step of every neuron of `state`, charged with `current` (as long as `state.v`; another
    /// length fires nothing).
    fn step(
        &self,
        state: &mut NeuronState,
        current: &[f32],
        on: &mut Vec<u32>,
        off: &mut Vec<u32>,
    ) -> u64;
    /// [`Neuron::step`], with each neuron's net events of the step appended to `counts` where the
    /// kind knows them as numbers (burst neurons; the others leave `counts` alone): the events
    /// and whether `counts` was filled.
    fn step_counted(
        &self,
        state: &mut NeuronState,
        current: &[f32],
        (on, off): (&mut Vec<u32>, &mut Vec<u32>),
        counts: &mut Vec<i32>,
    ) -> (u64, bool) {
        let _ = counts;
        (self.step(state, current, on, off), false)
    }
    /// One step that hands on only each neuron's net events, appended to `counts`, and no lists,
    /// where the kind knows its events as numbers (burst neurons; `None`, the state untouched,
    /// for the others): the number of events.
    fn step_counts_only(
        &self,
        state: &mut NeuronState,
        current: &[f32],
        counts: &mut Vec<i32>,
    ) -> Option<u64> {
        let _ = (state, current, counts);
        None
    }
}

/// Plain IF neurons of a ReLU site ([`step_population`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct If;

impl Neuron for If {
    fn shape(&self) -> StateShape {
        StateShape::Membranes
    }
    fn step(&self, s: &mut NeuronState, cur: &[f32], on: &mut Vec<u32>, _: &mut Vec<u32>) -> u64 {
        step_population(&mut s.v, cur, 1.0, &s.thr, on)
    }
}

/// An ON/OFF pair of IF populations on a signed value, driven by `I` and `-I`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IfPair;

impl Neuron for IfPair {
    fn shape(&self) -> StateShape {
        StateShape::Pair
    }
    fn step(&self, s: &mut NeuronState, cur: &[f32], on: &mut Vec<u32>, off: &mut Vec<u32>) -> u64 {
        step_population(&mut s.v, cur, 1.0, &s.thr, on)
            + step_population(&mut s.v_off, cur, -1.0, &s.thr, off)
    }
}

/// IF neurons with memory ([`step_memory`]); `signed`: one neuron per signed value with both
/// thresholds ([`step_signed`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Memory {
    /// A signed value.
    pub signed: bool,
}

impl Neuron for Memory {
    fn shape(&self) -> StateShape {
        StateShape::Counted
    }
    fn step(&self, s: &mut NeuronState, cur: &[f32], on: &mut Vec<u32>, off: &mut Vec<u32>) -> u64 {
        if self.signed {
            step_signed(&mut s.v, cur, &s.thr, on, off)
        } else {
            step_memory(&mut s.v, &mut s.n, cur, &s.thr, on, off)
        }
    }
}

/// Burst neurons at one step of the clock ([`step_burst`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Burst(pub BurstStep);

impl Neuron for Burst {
    fn shape(&self) -> StateShape {
        StateShape::Counted
    }
    fn step(&self, s: &mut NeuronState, cur: &[f32], on: &mut Vec<u32>, off: &mut Vec<u32>) -> u64 {
        step_burst(&mut s.v, &mut s.n, cur, &s.thr, self.0, on, off)
    }
    fn step_counted(
        &self,
        s: &mut NeuronState,
        cur: &[f32],
        lists: (&mut Vec<u32>, &mut Vec<u32>),
        counts: &mut Vec<i32>,
    ) -> (u64, bool) {
        let k = step_burst_counted(
            &mut s.v,
            &mut s.n,
            (cur, &s.thr),
            self.0,
            Some(lists),
            Some(counts),
        );
        (k, true)
    }
    fn step_counts_only(
        &self,
        s: &mut NeuronState,
        cur: &[f32],
        counts: &mut Vec<i32>,
    ) -> Option<u64> {
        Some(step_burst_counted(
            &mut s.v,
            &mut s.n,
            (cur, &s.thr),
            self.0,
            None,
            Some(counts),
        ))
    }
}

/// The neuron of one firing site at one step ([`NeuronModel::at`]): each kind of this module.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SiteNeuron {
    /// [`If`].
    If(If),
    /// [`IfPair`].
    Pair(IfPair),
    /// [`Memory`].
    Memory(Memory),
    /// [`Burst`].
    Burst(Burst),
}

impl SiteNeuron {
    fn kind(&self) -> &dyn Neuron {
        match self {
            SiteNeuron::If(k) => k,
            SiteNeuron::Pair(k) => k,
            SiteNeuron::Memory(k) => k,
            SiteNeuron::Burst(k) => k,
        }
    }
}

impl Neuron for SiteNeuron {
    fn shape(&self) -> StateShape {
        self.kind().shape()
    }
    fn step(&self, s: &mut NeuronState, cur: &[f32], on: &mut Vec<u32>, off: &mut Vec<u32>) -> u64 {
        self.kind().step(s, cur, on, off)
    }
    fn step_counted(
        &self,
        s: &mut NeuronState,
        cur: &[f32],
        lists: (&mut Vec<u32>, &mut Vec<u32>),
        counts: &mut Vec<i32>,
    ) -> (u64, bool) {
        self.kind().step_counted(s, cur, lists, counts)
    }
    fn step_counts_only(
        &self,
        s: &mut NeuronState,
        cur: &[f32],
        counts: &mut Vec<i32>,
    ) -> Option<u64> {
        self.kind().step_counts_only(s, cur, counts)
    }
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
}
