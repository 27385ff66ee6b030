//! The time-stepped schedule: the state of one pass of a spiking network on a global clock.
//!
//! For `t = 0 .. T-1` the network's layers run in order, each on the spikes its inputs emitted in
//! the same step `t` (as SpikingJelly's multi-step mode and neuromorphic chips run it; the PyTorch
//! twin is `models/reference/stepped.py`). Per step, in one place each:
//!
//! * **input** (direct encoding): the crop is analog and the same every step; the first layer's
//!   current `b + W x` is computed once and drives its neurons at every step (its MACs counted once);
//! * **IF population**: `V += I[t]`, fire at `V >= V_thr`, `V -= V_thr` ([`crate::snn::neuron`]);
//!   membranes persist across the steps of a pass and start at `v_init V_thr`; a spike carries
//!   `V_thr`;
//! * **calibrated site** (bias and potential calibration, [`crate::snn::Corrections`]): `I[t] + b_c`
//!   every step and membranes from `v_init V_thr + p_c` (an OFF population: driven by
//!   `-(I[t] + b_c)`, from `v_init V_thr - p_c`);
//! * **conv on spikes**: `I[t] = b + sum of the synapse columns of the step's spikes`
//!   ([`crate::snn::synapse::accumulate`]: ACs);
//! * **ON/OFF pair** on a linear value `y[t]`: two IF populations driven by `y[t]` and `-y[t]`; OFF
//!   spikes carry `-V_thr`;
//! * **residual add**: the synaptic sum, `I[t] = y[t] + value of the input's spikes at t`;
//! * **max pooling** of a current: each window forwards, at step `t`, the current of the neuron whose
//!   current summed over steps `0..=t` is largest (first in the window on ties; causal, and exact for
//!   a constant current);
//! * **routing** (channel concatenation, split, shuffle, nearest upsampling: `snn::route`): each
//!   spike of step `t` arrives unchanged, at step `t`, at every neuron routed from its neuron; no
//!   operation is counted (the next conv counts the fan-out of the routed map);
//! * **average pooling**: a depthwise conv with fixed weights `1 / k^2` (`nn::pool::avg_pool_conv`,
//!   PyTorch's `count_include_pad = True`), accumulated from the step's spikes like any conv;
//! * **centre crop**: synaptic inhibition, spikes outside the window never transmit;
//! * **a linear value with no pair** (pysot's adjust layers, AlexNet's conv5, the correlations, the
//!   channel attention): its per-step current is handed on as it is, and a conv on it counts MACs;
//! * **running mean** (the channel attention's gate): at step `t`, the mean over steps `0..=t`;
//!   with plain IF or memory neurons the gate of step `t` scales that step's input, with burst
//!   neurons the gate hands on the change of the gated cumulative input, `g[t] P[t] - g[t-1]
//!   P[t-1]` ([`Clock::gated_change`]), so a pass ends at the ANN's gated value as the burst
//!   neurons end at the ANN's counts;
//! * **readout**: the mean over the steps so far of what reaches it (the last prediction conv's
//!   current, or a population's spikes as `count V_thr / T`: the template's features in the head),
//!   from step `readout_from` on (`snn.readout_from`, default 0: a burn-in that leaves the network's
//!   first transient out of the readout; the network still runs all T steps).
//!
//! The template pass is a pass of its own (its own clock): its decoded features become the fixed
//! synaptic weights of the search pass's correlation.

use crate::error::{Error, Result};
use crate::snn::neuron::{effective_threshold, rest, NeuronState, StateShape};
use crate::snn::synapse::{Layout, StepMap};
use std::collections::HashMap;

/// How the spiking network is scheduled over its `T` steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The global clock: every layer integrates, at step `t`, the spikes its inputs emitted at `t`
    /// (this module). Latency on a neuromorphic chip: about `T` plus the depth in steps.
    #[default]
    TimeStepped,
    /// Integrate-then-fire, layer by layer: each stage waits for its whole input train and fires from
    /// its rate (a constant current), so at `T = L` and `v_init = 1/2` it is the QCFS ANN evaluated
    /// with spike counts. Latency: `T` steps per stage (`T x` the number of stages).
    Layerwise,
}

impl Schedule {
    /// Its name in flags and JSON (`time_stepped`, `layerwise`).
    pub fn name(self) -> &'static str {
        match self {
            Schedule::TimeStepped => "time_stepped",
            Schedule::Layerwise => "layerwise",
        }
    }

    /// Parses [`Schedule::name`] (also `stepped`).
    pub fn parse(s: &str) -> Result<Schedule> {
        match s {
            "time_stepped" | "time-stepped" | "stepped" => Ok(Schedule::TimeStepped),
            "layerwise" => Ok(Schedule::Layerwise),
            other => Err(Error::Config(format!(
                "schedule `{other}`: expected time_stepped or layerwise"
            ))),
        }
    }
}

/// A site's state across the steps of a pass: its neurons and each running value it keeps, one
/// typed slot per kind (a site may keep several: a pooling window's running sum beside its
/// constant input's pooled value).
#[derive(Debug, Clone, Default)]
struct SiteState {
    /// The site's neurons ([`Clock::neurons`]).
    neurons: Option<NeuronState>,
    /// The input layer's constant current, computed at the first step ([`Clock::input`]).
    input: Option<StepMap>,
    /// A value computed once per pass ([`Clock::once`]).
    once: Option<StepMap>,
    /// A readout's sum over the readout steps so far, `[C, H, W]` ([`Clock::readout`]).
    readout: Option<StepMap>,
    /// A vector's running sum ([`Clock::running_mean`]).
    mean: Option<Vec<f32>>,
    /// A map's running sum ([`Clock::running_sum`]).
    sum: Option<StepMap>,
    /// A channel gate's cumulative input `P[t]` and its gated value `g[t-1] P[t-1]` of the step
    /// before ([`Clock::gated_change`]).
    gated: Option<(StepMap, StepMap)>,
}

/// The state of one pass on the clock: the current step and each site's state, by site name.
#[derive(Debug, Clone, Default)]
pub struct Clock {
    /// The current step (0-based).
    pub t: usize,
    /// Steps in the pass.
    pub steps: usize,
    /// The first step the readouts average (earlier steps are left out; clamped to the last step).
    pub readout_from: usize,
    sites: HashMap<String, SiteState>,
}

impl Clock {
    /// A clock for `steps` steps, at step 0.
    pub fn new(steps: usize) -> Clock {
        Clock {
            t: 0,
            steps,
            readout_from: 0,
            sites: HashMap::new(),
        }
    }

    /// Whether this is the last step of the pass.
    pub fn last_step(&self) -> bool {
        self.t + 1 >= self.steps
    }

    /// The state of `site`, empty on its first use (the name is copied only then).
    fn site(&mut self, site: &str) -> Result<&mut SiteState> {
        if !self.sites.contains_key(site) {
            self.sites.insert(site.to_string(), SiteState::default());
        }
        self.sites.get_mut(site).ok_or_else(|| clash(site))
    }

    /// The neurons of firing site `site` (`n` neurons laid out like `like`), of `shape`, at rest on
    /// their first use: membranes at `v_init V_thr` plus the site's calibrated `potential` per
    /// channel when it has one ([`crate::snn::Corrections`]; an OFF population from
    /// `v_init V_thr - p_c`), net counts 0. The second value says whether they were created now. A
    /// site that changes its kind or size between steps is an error.
    pub(crate) fn neurons(
        &mut self,
        site: &str,
        shape: StateShape,
        like: &StepMap,
        thresholds: &[f32],
        v_init: f32,
        potential: Option<&[f32]>,
    ) -> Result<(&mut NeuronState, bool)> {
        let n = like.data.len();
        let slot = &mut self.site(site)?.neurons;
        let fresh = slot.is_none();
        let state = slot.get_or_insert_with(|| {
            let thr = per_neuron(like, thresholds);
            let at_rest = |sign| initial(like, &thr, v_init, potential, sign);
            NeuronState {
                shape,
                v: at_rest(1.0),
                v_off: if shape == StateShape::Pair {
                    at_rest(-1.0)
                } else {
                    Vec::new()
                },
                n: if shape == StateShape::Counted {
                    vec![0; n]
                } else {
                    Vec::new()
                },
                thr,
            }
        });
        if state.shape != shape || state.v.len() != n {
            return Err(clash(site));
        }
        Ok((state, fresh))
    }

    /// The input layer's constant current at `site`, computed by `make` on its first use. The second
    /// value says whether it was computed now (its MACs are counted once).
    pub(crate) fn input(
        &mut self,
        site: &str,
        make: impl FnOnce() -> Result<StepMap>,
    ) -> Result<(StepMap, bool)> {
        let slot = &mut self.site(site)?.input;
        if let Some(h) = slot {
            return Ok((h.clone(), false));
        }
        let h = make()?;
        *slot = Some(h.clone());
        Ok((h, true))
    }

    /// Whether `site`'s current is the input layer's (constant over the pass).
    pub(crate) fn is_input(&self, site: &str) -> bool {
        self.sites.get(site).is_some_and(|s| s.input.is_some())
    }

    /// A value of `site` computed once per pass by `make` (what a constant current gives every step).
    pub(crate) fn once(
        &mut self,
        site: &str,
        make: impl FnOnce() -> Result<StepMap>,
    ) -> Result<StepMap> {
        let slot = &mut self.site(site)?.once;
        if let Some(h) = slot {
            return Ok(h.clone());
        }
        let h = make()?;
        *slot = Some(h.clone());
        Ok(h)
    }

    /// Whether the present step counts towards the readouts (from [`Clock::readout_from`] on,
    /// clamped to the last step).
    pub(crate) fn in_readout(&self) -> bool {
        self.t >= self.readout_from.min(self.steps.saturating_sub(1))
    }

    /// Adds `value` to readout `site`'s sum and returns the mean over the steps so far, from
    /// [`Clock::readout_from`] on (before it: `value` itself, left out of the sum).
    pub(crate) fn readout(&mut self, site: &str, value: &StepMap) -> Result<StepMap> {
        let from = self.readout_from.min(self.steps.saturating_sub(1));
        if self.t < from {
            return Ok(value.clone());
        }
        let steps = (self.t + 1 - from) as f32;
        let s = self
            .site(site)?
            .readout
            .get_or_insert_with(|| StepMap::zeros(value.c, value.h, value.w, Layout::Chw));
        s.add_assign(value)?;
        let mut m = s.clone();
        m.data.iter_mut().for_each(|v| *v /= steps);
        Ok(m)
    }

    /// Adds `v` to the running sum of `site` and returns the mean over the steps so far.
    pub(crate) fn running_mean(&mut self, site: &str, v: &[f32]) -> Result<Vec<f32>> {
        let steps = (self.t + 1) as f32;
        let s = self
            .site(site)?
            .mean
            .get_or_insert_with(|| vec![0.0; v.len()]);
        if s.len() != v.len() {
            return Err(clash(site));
        }
        for (a, &b) in s.iter_mut().zip(v) {
            *a += b;
        }
        Ok(s.iter().map(|&a| a / steps).collect())
    }

    /// The step's output of a channel gate at `site` in its ending form (with burst neurons): with
    /// `P[t] = sum_{s<=t} p[s]` the cumulative input and `g[t]` the gate of step `t`, it hands on
    /// `g[t] P[t] - g[t-1] P[t-1]`, so that the outputs of a pass sum to `g[T-1] P[T-1]`: at the
    /// end of the pass the gate of the whole input times the whole input, the ANN's
    /// `gate(mean p) mean p` times `T` (a gate on each step's own input, `g[t] p[t]`, does not sum
    /// to it).
    pub(crate) fn gated_change(
        &mut self,
        site: &str,
        p: &StepMap,
        gate: &[f32],
    ) -> Result<StepMap> {
        let (total, prev) = self.site(site)?.gated.get_or_insert_with(|| {
            (
                StepMap::zeros(p.c, p.h, p.w, p.layout),
                StepMap::zeros(p.c, p.h, p.w, p.layout),
            )
        });
        if prev.dim() != p.dim() {
            return Err(clash(site));
        }
        total.add_assign(p)?;
        // `out` starts as g[t] P[t]; `prev` (g[t-1] P[t-1]) takes its value as `out` becomes the
        // difference
        let mut out = total.clone();
        out.scale_channels(gate);
        for (o, q) in out.data.iter_mut().zip(prev.data.iter_mut()) {
            let gated = *o;
            *o -= *q;
            *q = gated;
        }
        Ok(out)
    }

    /// Adds `v` to the running sum of `site` and returns the sum (for a pooling window's choice).
    pub(crate) fn running_sum(&mut self, site: &str, v: &StepMap) -> Result<StepMap> {
        let s = self
            .site(site)?
            .sum
            .get_or_insert_with(|| StepMap::zeros(v.c, v.h, v.w, v.layout));
        s.add_assign(v)?;
        Ok(s.clone())
    }
}

/// The threshold each neuron of a population shaped like `like` fires at ([`effective_threshold`]),
/// laid out as `like` (a channel's threshold repeated over its pixels).
fn per_neuron(like: &StepMap, thresholds: &[f32]) -> Vec<f32> {
    let eff: Vec<f32> = (0..like.c)
        .map(|c| effective_threshold(thresholds.get(c).copied().unwrap_or(0.0)))
        .collect();
    let hw = like.h * like.w;
    let mut out = Vec::with_capacity(like.data.len());
    match like.layout {
        Layout::Hwc => (0..hw).for_each(|_| out.extend_from_slice(&eff)),
        Layout::Chw => eff
            .iter()
            .for_each(|&t| out.extend(std::iter::repeat_n(t, hw))),
    }
    out
}

/// Membranes at rest ([`rest`]) for a population shaped like `like`, plus `sign` times the site's
/// per-channel `potential` (for neurons that can fire).
fn initial(
    like: &StepMap,
    thr: &[f32],
    v_init: f32,
    potential: Option<&[f32]>,
    sign: f32,
) -> Vec<f32> {
    let mut v = rest(thr, v_init);
    if let Some(p) = potential {
        let per: Vec<f32> = p.iter().map(|&x| sign * x).collect();
        add_per_channel(like.layout, like.c, like.h * like.w, &mut v, &per);
        for (m, &t) in v.iter_mut().zip(thr) {
            if !t.is_finite() {
                *m = 0.0;
            }
        }
    }
    v
}

/// Applies `op(value, per[c])` to every value of channel `c` of `data` (`c` channels of `hw` pixels
/// in `layout`).
#[inline]
fn per_channel(
    layout: Layout,
    c: usize,
    hw: usize,
    data: &mut [f32],
    per: &[f32],
    op: impl Fn(&mut f32, f32),
) {
    match layout {
        Layout::Hwc => data
            .chunks_exact_mut(c.max(1))
            .for_each(|px| px.iter_mut().zip(per).for_each(|(v, &k)| op(v, k))),
        Layout::Chw => data
            .chunks_exact_mut(hw.max(1))
            .zip(per)
            .for_each(|(plane, &k)| plane.iter_mut().for_each(|v| op(v, k))),
    }
}

/// Multiplies every value of channel `c` of `data` by `per[c]` (a per-channel gain).
pub(crate) fn scale_per_channel(
    layout: Layout,
    c: usize,
    hw: usize,
    data: &mut [f32],
    per: &[f32],
) {
    per_channel(layout, c, hw, data, per, |v, g| *v *= g)
}

/// Adds `per[c]` to every value of channel `c` of `data` (a per-channel bias).
pub(crate) fn add_per_channel(layout: Layout, c: usize, hw: usize, data: &mut [f32], per: &[f32]) {
    per_channel(layout, c, hw, data, per, |v, b| *v += b)
}

fn clash(site: &str) -> Error {
    Error::Shape {
        op: "clock",
        detail: format!("site `{site}` changed kind or size between steps"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A site's neurons are made at rest once (an ON/OFF pair's OFF population from
    /// `v_init V_thr - p`, counts only for neurons with memory) and kept across steps; a site that
    /// changes its kind or size is refused, not silently reset.
    #[test]
    fn neurons_rest_once_and_keep_their_kind() {
        let mut c = Clock::new(4);
        let like = StepMap::zeros(2, 1, 1, Layout::Hwc);
        let (s, fresh) = c
            .neurons(
                "a",
                StateShape::Pair,
                &like,
                &[2.0, 4.0],
                0.5,
                Some(&[0.25, 0.0]),
            )
            .unwrap();
        assert!(fresh);
        assert_eq!(
            (s.v.clone(), s.v_off.clone()),
            (vec![1.25, 2.0], vec![0.75, 2.0])
        );
        assert!(s.n.is_empty());
        s.v[0] = 9.0;
        let (s, fresh) = c
            .neurons("a", StateShape::Pair, &like, &[2.0, 4.0], 0.5, None)
            .unwrap();
        assert!(!fresh);
        assert_eq!(s.v[0], 9.0);
        assert!(c
            .neurons("a", StateShape::Counted, &like, &[2.0, 4.0], 0.5, None)
            .is_err());
        let wider = StepMap::zeros(3, 1, 1, Layout::Hwc);
        assert!(c
            .neurons("a", StateShape::Pair, &wider, &[2.0, 4.0, 1.0], 0.5, None)
            .is_err());
        let (s, _) = c
            .neurons("b", StateShape::Counted, &like, &[2.0, 4.0], 0.5, None)
            .unwrap();
        assert_eq!((s.n.clone(), s.v_off.len()), (vec![0, 0], 0));
    }

    /// The readout is the mean of the values from step `readout_from` on; before it, the value of
    /// the step itself (no sum kept).
    #[test]
    fn readout_averages_from_its_first_step() {
        for (from, want) in [(0, [1.0, 1.5, 2.0, 2.5]), (2, [1.0, 2.0, 3.0, 3.5])] {
            let mut c = Clock::new(4);
            c.readout_from = from;
            for (t, &w) in want.iter().enumerate() {
                c.t = t;
                let mut v = StepMap::zeros(1, 1, 2, Layout::Chw);
                v.data.iter_mut().for_each(|x| *x = (t + 1) as f32);
                let m = c.readout("r", &v).unwrap();
                assert_eq!(m.data, vec![w; 2], "readout_from {from}, step {t}");
            }
        }
        // a start past the last step reads the last step alone
        let mut c = Clock::new(2);
        c.readout_from = 9;
        c.t = 1;
        let v = StepMap::zeros(1, 1, 1, Layout::Chw);
        assert_eq!(c.readout("r", &v).unwrap().data, vec![0.0]);
    }
}
