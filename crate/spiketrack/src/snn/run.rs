//! The runner: executes a network's layers in ANN or SNN mode and counts their operations.
//!
//! Networks are written once against this runner (`model::*`). In **ANN** mode every signal is an
//! analog tensor. In **SNN** mode the network runs on one of two schedules ([`Schedule`]):
//!
//! * **time-stepped** (the default; [`crate::snn::clock`] states the rules per step): the caller runs
//!   the network `T` times, once per step of a global clock ([`Runner::begin_step`]); every firing
//!   site is a population whose membranes persist across the steps, every conv on spikes accumulates
//!   the synapse columns of that step's spikes ([`crate::snn::synapse`]), and analog values exist only
//!   at the input (direct encoding), in per-step currents that no neuron follows, and at the readout
//!   ([`Runner::readout`]);
//! * **layerwise** (integrate-then-fire): each layer runs over all `T` steps before the next; a layer
//!   followed by ReLU/ReLU6/QCFS becomes IF neurons (`fire`) driven by a constant current (from an
//!   analog or rate-decoded input, counted in closed form) or one current per step (from spikes); a
//!   layer with no activation after it integrates its input over the `T` steps and hands on the
//!   rate-decoded value (`linear`); a layer whose neurons integrate their whole input train before
//!   they fire (`integrate`) is driven by the rate-decoded `b + W rate(x)`. At `T = L` and
//!   `v_init = 1/2` this schedule is the QCFS ANN evaluated with spike counts.
//!
//! Routing (channel concatenation, split and shuffle, nearest upsampling: [`Runner::route`]) moves
//! spikes unchanged on either schedule ([`crate::snn::route`]); average pooling is a fixed-weight
//! depthwise conv ([`crate::nn::pool::avg_pool_conv`]) that goes through [`Runner::conv`] like any
//! other synapse.
//!
//! On either schedule, operations on analog input are counted as MACs (dense), operations on spikes
//! as ACs (spikes x fan-out, counted exactly), and every IF neuron's membrane update (one add per
//! neuron per step) as a membrane update.

use crate::energy::{LayerOps, OpCounts};
use crate::error::{Error, Result};
use crate::nn::{self, Conv2d};
use crate::snn::calibrate::Probe;
use crate::snn::clock::{add_per_channel, scale_per_channel, Clock, Schedule};
use crate::snn::convert::{Calibration, Corrections, Thresholds};
use crate::snn::layer::{conv_acs, spike_conv};
use crate::snn::neuron::{step_memory, step_population, step_signed, NeuronModel};
use crate::snn::route::Route;
use crate::snn::signal::{last_step, slice, CLOSED_FORM_STEPS};
use crate::snn::step::spike_list;
use crate::snn::synapse::{accumulate, Layout, StepMap, StepSpikes};
use crate::snn::train::{integrate_and_fire, OnOffPair, SpikeTrain};
use ndarray::Array3;

pub use crate::snn::mode::{Act, Mode};
pub use crate::snn::signal::{Current, Signal};

/// ANN-side activation options of a converted model.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Quantisation {
    /// QCFS levels `L` when the model was trained with QCFS activations (ANN mode then applies
    /// `qcfs(x, theta, L)` with the shipped thresholds).
    pub qcfs_levels: Option<u32>,
}

/// Executes layers in one mode, accumulating per-layer operation counts.
pub struct Runner<'a> {
    mode: Mode,
    thresholds: &'a Thresholds,
    /// The time-stepped bias and potential corrections of the sites, when the model ships some.
    corrections: Option<&'a Corrections>,
    /// Initial membrane as a fraction of the threshold (0.5 = half-threshold initialisation).
    v_init: f32,
    quant: Quantisation,
    calibration: Option<&'a mut Calibration>,
    /// What bias calibration records at the firing sites, and its horizon.
    probe: Option<&'a mut Probe>,
    /// The pass's state on the global clock (time-stepped schedule).
    pub(crate) clock: Clock,
    /// The neurons of the firing sites on the clock.
    neuron: NeuronModel,
    /// Operation counts of every layer run so far.
    pub ops: OpCounts,
}

impl<'a> Runner<'a> {
    /// A runner for `mode` with SNN `thresholds` (ignored in ANN mode unless QCFS is on).
    pub fn new(
        mode: Mode,
        thresholds: &'a Thresholds,
        v_init: f32,
        quant: Quantisation,
    ) -> Result<Self> {
        mode.validate()?;
        Ok(Runner {
            mode,
            thresholds,
            corrections: None,
            v_init,
            quant,
            calibration: None,
            probe: None,
            clock: Clock::new(mode.clock_steps()),
            neuron: NeuronModel::If,
            ops: OpCounts::default(),
        })
    }

    /// Reads the readouts out from clock step `from` on (default 0: all steps; [`Clock::readout_from`]).
    pub fn with_readout_from(mut self, from: u32) -> Self {
        self.clock.readout_from = from as usize;
        self
    }

    /// Runs the firing sites as `neuron`s on the clock (default: plain IF).
    pub fn with_neuron(mut self, neuron: NeuronModel) -> Self {
        self.neuron = neuron;
        self
    }

    /// Applies the sites' time-stepped `corrections` (bias and potential calibration; the
    /// time-stepped schedule only).
    pub fn with_corrections(mut self, corrections: &'a Corrections) -> Self {
        self.corrections = (!corrections.is_empty()).then_some(corrections);
        self
    }

    /// Records every ANN activation into `cal` (ANN mode only).
    pub fn with_calibration(mut self, cal: &'a mut Calibration) -> Self {
        self.calibration = Some(cal);
        self
    }

    /// Records every firing site's output into `probe` (the ANN's clipped to the site's
    /// thresholds; on the clock the readout steps' spikes) and ends each step at its horizon
    /// (bias calibration, [`crate::snn::calibrate`]).
    pub fn with_probe(mut self, probe: &'a mut Probe) -> Self {
        self.probe = Some(probe);
        self
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether the network runs on the global clock (the caller runs it once per step).
    pub fn stepped(&self) -> bool {
        self.mode.schedule() == Some(Schedule::TimeStepped)
    }

    /// Steps the caller runs the network for: `T` on the clock, else 1.
    pub fn clock_steps(&self) -> usize {
        self.clock.steps.max(1)
    }

    /// Starts step `t` of the clock (0-based; the network then runs once for it).
    pub fn begin_step(&mut self, t: usize) {
        self.clock.t = t;
    }

    fn timesteps(&self) -> u32 {
        match self.mode {
            Mode::Ann => 1,
            Mode::Snn { timesteps, .. } => timesteps,
        }
    }

    fn entry(&mut self, name: &str) -> &mut LayerOps {
        let t = self.timesteps();
        if let Some(i) = self.ops.layers.iter().position(|l| l.name == name) {
            return &mut self.ops.layers[i];
        }
        self.ops.layers.push(LayerOps {
            name: name.to_string(),
            timesteps: t,
            ..Default::default()
        });
        let last = self.ops.layers.len() - 1;
        &mut self.ops.layers[last]
    }

    /// Records `macs` multiply-accumulates of an analog operation computed outside the runner (the
    /// channel attention of `model::ban`, which multiplies two analog signals).
    pub fn count_macs(&mut self, name: &str, macs: u64) {
        self.entry(name).macs += macs;
    }

    /// The current `conv` receives at the clock's present step from `x` (time-stepped): the input
    /// layer's constant current (computed at the first step), the event-driven accumulation of a
    /// step's spikes, or a dense conv of a handed-on current.
    fn conv_step(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<StepMap> {
        let (_, h, w) = x.dim();
        match x {
            Signal::Analog(a) => {
                let (cur, fresh) = self
                    .clock
                    .input(name, || Ok(StepMap::from_chw(&conv.forward(a)?)))?;
                if fresh {
                    self.entry(name).macs += conv.macs(h, w);
                }
                Ok(cur)
            }
            Signal::Step(s) => {
                let (cur, acs) = accumulate(conv, s)?;
                self.entry(name).acs += acs;
                Ok(cur)
            }
            Signal::Flow(f) => {
                let f = f.clone().into_layout(Layout::Chw);
                let (oh, ow) = conv.out_size(h, w)?;
                let data = conv.forward_slice(&f.data, h, w)?;
                self.entry(name).macs += conv.macs(h, w);
                Ok(StepMap {
                    c: conv.out_channels(),
                    h: oh,
                    w: ow,
                    layout: Layout::Chw,
                    data,
                })
            }
            _ => Err(Error::Shape {
                op: "conv",
                detail: "a layerwise spike train on the time-stepped clock".into(),
            }),
        }
    }

    /// The pre-activation current of `conv` applied to `x` (for a layer that `fire`s next).
    pub fn conv(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<Current> {
        if self.stepped() {
            return self.conv_step(name, x, conv).map(Current::Step);
        }
        let (_, h, w) = x.dim();
        match x {
            Signal::Analog(a) => {
                let y = conv.forward(a)?;
                self.entry(name).macs += conv.macs(h, w);
                Ok(Current::Constant(y))
            }
            Signal::Spikes(s) => {
                let (cur, acs) = spike_conv(conv, s)?;
                self.entry(name).acs += acs;
                Ok(Current::PerStep(cur))
            }
            Signal::OnOff(p) => {
                // b + W (on_t - off_t): the OFF train's pass without the bias
                let (mut cur, a1) = spike_conv(conv, &p.on)?;
                let (neg, a2) = spike_conv(&conv.without_bias(), &p.off)?;
                for (c, n) in cur.iter_mut().zip(&neg) {
                    *c += n;
                }
                self.entry(name).acs += a1 + a2;
                Ok(Current::PerStep(cur))
            }
            Signal::Step(_) | Signal::Flow(_) => Err(Error::Shape {
                op: "conv",
                detail: "a time-stepped signal outside the clock".into(),
            }),
        }
    }

    /// The input current of `conv` applied to `x` for neurons that integrate their whole input
    /// train before they fire (layerwise): a constant current, `b + conv(value(x))`. On spikes this
    /// is the event-driven accumulation of every input spike (its ACs are counted, as for
    /// [`Self::conv`]), divided by `T`; the neurons then fire from it in closed form, which removes
    /// the unevenness error of spike timing. On the clock this is [`Self::conv`]: the neurons
    /// integrate the step's current, as every population does.
    pub fn integrate(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<Current> {
        if self.stepped() {
            return self.conv(name, x, conv);
        }
        self.integrated(name, x, conv).map(Current::Constant)
    }

    /// `b + conv(value(x))`, counted as MACs on an analog input and as the ACs of the event-driven
    /// evaluation on spikes (`sum_t (b + W s_t) / T = b + W rate(s)`: one dense pass over the
    /// rates gives the same value).
    fn integrated(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<Array3<f32>> {
        let (_, h, w) = x.dim();
        let (y, e) = match x {
            Signal::Analog(a) => (conv.forward(a)?, (conv.macs(h, w), 0)),
            Signal::Spikes(s) => (
                conv.forward(&s.rate())?,
                (0, conv_acs(conv, s.counts(), h, w)),
            ),
            Signal::OnOff(p) => (
                conv.forward(p.value())?,
                (0, conv_acs(conv, p.counts(), h, w)),
            ),
            Signal::Step(_) | Signal::Flow(_) => {
                return Err(Error::Shape {
                    op: "conv",
                    detail: "a time-stepped signal outside the clock".into(),
                })
            }
        };
        let entry = self.entry(name);
        entry.macs += e.0;
        entry.acs += e.1;
        Ok(y)
    }

    /// `conv` applied to `x` with no activation after it: layerwise, the layer integrates over the
    /// steps and returns the rate-decoded value `b + conv(rate(x))`; on the clock it hands this
    /// step's current on ([`Signal::Flow`]).
    pub fn linear(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<Signal> {
        if self.stepped() {
            return self.conv_step(name, x, conv).map(Signal::Flow);
        }
        self.integrated(name, x, conv).map(Signal::Analog)
    }

    /// Applies `f(value, threshold)` to each channel of `y` with the site's thresholds (a channel
    /// whose threshold is not positive never activated in calibration: 0).
    fn per_channel(
        &self,
        site: &str,
        y: &mut Array3<f32>,
        f: impl Fn(f32, f32) -> f32,
    ) -> Result<()> {
        let th = self.thresholds.get(site)?;
        let (c, _, _) = y.dim();
        if th.len() != c {
            return Err(Error::Shape {
                op: "qcfs",
                detail: format!("{} thresholds for {c} channels at {site}", th.len()),
            });
        }
        for (mut plane, &t) in y.outer_iter_mut().zip(th) {
            plane.mapv_inplace(|v| if t > 0.0 { f(v, t) } else { 0.0 });
        }
        Ok(())
    }

    /// The site's thresholds, checked against `c` channels.
    fn site_thresholds(&self, site: &str, c: usize) -> Result<&'a [f32]> {
        let th = self.thresholds.get(site)?;
        if th.len() != c {
            return Err(Error::Shape {
                op: "fire",
                detail: format!("{} thresholds for {c} channels at {site}", th.len()),
            });
        }
        Ok(th)
    }

    /// `site`'s time-stepped corrections, checked against `cur`'s channels: `cur` scaled by its gain
    /// and its bias added (every step: `g_c I[t] + b_c`), and its potential (for the membranes'
    /// first step).
    fn correct(&self, site: &str, cur: &mut StepMap) -> Result<Option<&'a [f32]>> {
        let Some(k) = self.corrections else {
            return Ok(None);
        };
        let check = |v: &'a Vec<f32>| -> Result<&'a [f32]> {
            if v.len() != cur.c {
                return Err(Error::Shape {
                    op: "fire",
                    detail: format!("{} corrections for {} channels at {site}", v.len(), cur.c),
                });
            }
            Ok(v.as_slice())
        };
        let (c, hw, layout) = (cur.c, cur.h * cur.w, cur.layout);
        if let Some(g) = k.gain.get(site) {
            let g = check(g)?;
            scale_per_channel(layout, c, hw, &mut cur.data, g);
        }
        if let Some(b) = k.bias.get(site) {
            let b = check(b)?;
            add_per_channel(layout, c, hw, &mut cur.data, b);
        }
        k.potential.get(site).map(check).transpose()
    }

    /// The membrane updates of one step of a population of `n` neurons at `site` (one add per
    /// neuron), its size counted once per pass (`fresh`) and its spikes.
    fn count_step(&mut self, site: &str, n: usize, fresh: bool, spikes: u64) {
        let t = self.clock.t;
        let e = self.entry(site);
        if e.step_spikes.len() <= t {
            e.step_spikes.resize(t + 1, 0);
        }
        e.step_spikes[t] += spikes;
        e.spikes += spikes;
        e.membrane_updates += n as u64;
        if fresh {
            e.neurons += n as u64;
        }
    }

    /// A linear value `y` as it leaves `site` through an ON/OFF pair ([`Self::fire_on_off`]).
    pub fn pair(&mut self, site: &str, y: Signal) -> Result<Signal> {
        let current = match y {
            Signal::Flow(f) => Current::Step(f),
            other if self.stepped() => Current::Step(other.step_value()),
            other => Current::Constant(other.into_value()),
        };
        self.fire_on_off(site, current)
    }

    /// A linear value fired as an ON/OFF pair at `site` (one threshold per channel, shared by both
    /// populations). ANN: the identity, or with QCFS `q(x) - q(-x)` (`qcfs` with the site's
    /// thresholds on `x` and on `-x`). SNN: IF neurons driven by `x` (ON) and by `-x` (OFF), soft
    /// reset, fire at `>=`, membranes from `v_init * threshold`; layerwise, a constant current counts
    /// in closed form and at `T = L`, `v_init = 1/2` the pair's value is the ANN's exactly; on the
    /// clock both populations step with the present step's current.
    pub fn fire_on_off(&mut self, site: &str, current: Current) -> Result<Signal> {
        match self.mode {
            Mode::Ann => {
                let mut y = last_step(current)?;
                if let Some(levels) = self.quant.qcfs_levels {
                    self.per_channel(site, &mut y, |v, t| {
                        nn::qcfs(v, t, levels) - nn::qcfs(-v, t, levels)
                    })?;
                }
                if let Some(cal) = self.calibration.as_deref_mut() {
                    cal.record(site, &y.mapv(f32::abs));
                }
                if let Some(p) = self.probe.as_deref_mut() {
                    p.record_value(site, &y, self.thresholds.get(site).ok(), true);
                }
                let neurons = 2 * y.len() as u64;
                self.entry(site).neurons += neurons;
                Ok(Signal::Analog(y))
            }
            Mode::Snn {
                schedule: Schedule::TimeStepped,
                ..
            } => {
                let Current::Step(mut cur) = current else {
                    return Err(Error::Shape {
                        op: "fire",
                        detail: format!("a layerwise current at {site} on the clock"),
                    });
                };
                if let Some(p) = self.probe.as_deref() {
                    p.admit(site)?;
                }
                let (c, h, w) = cur.dim();
                let th = self.site_thresholds(site, c)?;
                let pot = self.correct(site, &mut cur)?;
                let n = cur.data.len();
                let (mut on, mut off) = (spike_list(), spike_list());
                if self.neuron == NeuronModel::Memory {
                    // one signed neuron per value
                    let (v, _, eff, fresh) = self.clock.memory(site, &cur, th, self.v_init, pot)?;
                    let spikes = step_signed(v, &cur.data, eff, &mut on, &mut off);
                    self.count_step(site, n, fresh, spikes);
                } else {
                    let (v_on, v_off, eff, fresh) =
                        self.clock.pair(site, &cur, th, self.v_init, pot)?;
                    let spikes = step_population(v_on, &cur.data, 1.0, eff, &mut on)
                        + step_population(v_off, &cur.data, -1.0, eff, &mut off);
                    self.count_step(site, 2 * n, fresh, spikes);
                }
                let spikes = StepSpikes {
                    c,
                    h,
                    w,
                    layout: cur.layout,
                    on,
                    off,
                    scale: th.to_vec(),
                };
                if let Some(p) = self.probe.as_deref_mut() {
                    p.record_spikes(site, &spikes, self.clock.in_readout());
                }
                Ok(Signal::Step(spikes))
            }
            Mode::Snn { .. } => {
                let negated = match &current {
                    Current::Constant(a) => Current::Constant(-a),
                    Current::PerStep(v) => Current::PerStep(v.iter().map(|a| -a).collect()),
                    Current::Step(_) => {
                        return Err(Error::Shape {
                            op: "fire",
                            detail: format!("a time-stepped current at {site} off the clock"),
                        })
                    }
                };
                let on = self.fire(site, current, Act::Relu)?;
                let off = self.fire(site, negated, Act::Relu)?;
                match (on, off) {
                    (Signal::Spikes(on), Signal::Spikes(off)) => {
                        Ok(Signal::OnOff(Box::new(OnOffPair::new(on, off.inverted())?)))
                    }
                    _ => Err(Error::Shape {
                        op: "fire",
                        detail: "ON/OFF pair without spikes".into(),
                    }),
                }
            }
        }
    }

    /// The activation at `site`: ReLU-family in the ANN, IF neurons with the site's thresholds in
    /// the SNN (soft reset, fire at `>=`, membrane starting at `v_init * threshold`).
    pub fn fire(&mut self, site: &str, current: Current, act: Act) -> Result<Signal> {
        match self.mode {
            Mode::Ann => {
                let mut y = last_step(current)?;
                if let Some(levels) = self.quant.qcfs_levels {
                    self.per_channel(site, &mut y, |v, t| nn::qcfs(v, t, levels))?;
                } else {
                    match act {
                        Act::Relu => nn::relu(&mut y),
                        Act::Relu6 => nn::relu6(&mut y),
                    }
                }
                if let Some(cal) = self.calibration.as_deref_mut() {
                    cal.record(site, &y);
                }
                if let Some(p) = self.probe.as_deref_mut() {
                    p.record_value(site, &y, self.thresholds.get(site).ok(), false);
                }
                let neurons = y.len() as u64;
                let e = self.entry(site);
                e.neurons += neurons;
                Ok(Signal::Analog(y))
            }
            Mode::Snn {
                schedule: Schedule::TimeStepped,
                ..
            } => {
                let Current::Step(mut cur) = current else {
                    return Err(Error::Shape {
                        op: "fire",
                        detail: format!("a layerwise current at {site} on the clock"),
                    });
                };
                if let Some(p) = self.probe.as_deref() {
                    p.admit(site)?;
                }
                let (c, h, w) = cur.dim();
                let th = self.site_thresholds(site, c)?;
                let pot = self.correct(site, &mut cur)?;
                let n = cur.data.len();
                let (mut on, mut off) = (spike_list(), spike_list());
                if self.neuron == NeuronModel::Memory {
                    let (v, cnt, eff, fresh) =
                        self.clock.memory(site, &cur, th, self.v_init, pot)?;
                    let spikes = step_memory(v, cnt, &cur.data, eff, &mut on, &mut off);
                    self.count_step(site, n, fresh, spikes);
                } else {
                    let (v, eff, fresh) =
                        self.clock.population(site, &cur, th, self.v_init, pot)?;
                    let spikes = step_population(v, &cur.data, 1.0, eff, &mut on);
                    self.count_step(site, n, fresh, spikes);
                }
                let spikes = StepSpikes {
                    c,
                    h,
                    w,
                    layout: cur.layout,
                    on,
                    off,
                    scale: th.to_vec(),
                };
                if let Some(p) = self.probe.as_deref_mut() {
                    p.record_spikes(site, &spikes, self.clock.in_readout());
                }
                Ok(Signal::Step(spikes))
            }
            Mode::Snn { timesteps, .. } => {
                let th = self.thresholds.get(site)?;
                let t = timesteps as usize;
                let dim = match &current {
                    Current::Constant(a) => a.dim(),
                    Current::PerStep(vs) => vs.first().map(|a| a.dim()).ok_or(Error::Shape {
                        op: "fire",
                        detail: "empty current".into(),
                    })?,
                    Current::Step(_) => {
                        return Err(Error::Shape {
                            op: "fire",
                            detail: format!("a time-stepped current at {site} off the clock"),
                        })
                    }
                };
                if th.len() != dim.0 {
                    return Err(Error::Shape {
                        op: "fire",
                        detail: format!("{} thresholds for {} channels at {site}", th.len(), dim.0),
                    });
                }
                let (train, spikes) = match current {
                    // a constant current (from an analog input): the count in closed form
                    Current::Constant(a) if t < CLOSED_FORM_STEPS => {
                        SpikeTrain::constant_drive(t, a, th, self.v_init)?
                    }
                    Current::Constant(a) => {
                        integrate_and_fire(&vec![slice(&a)?; t], dim, th, self.v_init)?
                    }
                    // one current per step (from spikes): step by step
                    Current::PerStep(vs) => {
                        if vs.len() != t {
                            return Err(Error::Shape {
                                op: "fire",
                                detail: format!("{} steps of current for T = {t}", vs.len()),
                            });
                        }
                        let steps = vs.iter().map(slice).collect::<Result<Vec<_>>>()?;
                        integrate_and_fire(&steps, dim, th, self.v_init)?
                    }
                    Current::Step(_) => unreachable_current(site)?,
                };
                let n = train.neurons() as u64;
                let e = self.entry(site);
                e.spikes += spikes;
                e.neurons += n;
                e.membrane_updates += n * t as u64;
                Ok(Signal::Spikes(train))
            }
        }
    }

    /// What reaches a readout at `site` (a non-firing integrator): ANN and layerwise, its value; on
    /// the clock, the mean over the steps so far of each step's value (at the last step: the mean
    /// over the pass, `b + W rate` for a prediction conv, `count V_thr / T` for spikes).
    pub fn readout(&mut self, site: &str, x: Signal) -> Result<Array3<f32>> {
        if !self.stepped() {
            return Ok(x.into_value());
        }
        let v = x.step_value();
        Ok(self.clock.readout(site, &v)?.to_chw())
    }

    /// The mean of `v` over the steps so far at `site` (on the clock; else `v` itself): the
    /// channel attention's causal gate input.
    pub fn running_mean(&mut self, site: &str, v: Vec<f32>) -> Result<Vec<f32>> {
        if !self.stepped() {
            return Ok(v);
        }
        self.clock.running_mean(site, &v)
    }

    /// pysot's centre crop; on spikes it is synaptic inhibition (neurons outside never transmit).
    pub fn centre_crop(&mut self, x: Signal, size: usize) -> Result<Signal> {
        let (_, h, w) = x.dim();
        let Some(l) = nn::shape::crop_window(h, w, size)? else {
            return Ok(x);
        };
        match x {
            Signal::Analog(a) => Ok(Signal::Analog(nn::centre_crop(&a, size)?)),
            Signal::Spikes(s) => Ok(Signal::Spikes(s.inhibit_outside(l, l, size, size))),
            Signal::OnOff(p) => Ok(Signal::OnOff(Box::new(
                p.inhibit_outside(l, l, size, size)?,
            ))),
            Signal::Step(s) => Ok(Signal::Step(s.inhibit_outside(l, l, size, size))),
            Signal::Flow(f) => Ok(Signal::Flow(StepMap::from_chw(&nn::centre_crop(
                &f.to_chw(),
                size,
            )?))),
        }
    }

    /// Routes `parts` through `route` ([`crate::snn::route`]): concatenation, channel selection or
    /// nearest upsampling. On spikes (either schedule) every spike arrives unchanged at each output
    /// neuron routed from its neuron, in the same step; no operation is counted.
    pub fn route(&mut self, parts: &[&Signal], route: &Route) -> Result<Signal> {
        route.signal(parts)
    }

    /// Channel concatenation of `parts` (`torch.cat(dim=1)`), see [`Runner::route`].
    pub fn concat(&mut self, parts: &[&Signal]) -> Result<Signal> {
        let sizes: Vec<usize> = parts.iter().map(|s| s.dim().0).collect();
        self.route(parts, &Route::concat(&sizes))
    }

    /// The channels `list` of `x`, in that order (a split, a shuffle), see [`Runner::route`].
    pub fn channels(
        &mut self,
        x: &Signal,
        list: impl IntoIterator<Item = usize>,
    ) -> Result<Signal> {
        self.route(&[x], &Route::select(list))
    }

    /// Nearest upsampling of `x` by `factor` (`nn.Upsample(mode='nearest')`), see [`Runner::route`].
    pub fn upsample(&mut self, x: &Signal, factor: usize) -> Result<Signal> {
        let c = x.dim().0;
        self.route(&[x], &Route::upsample(c, factor))
    }

    /// A residual add (MobileNetV2's `x + conv(x)` with linear bottleneck): layerwise, the sum of
    /// the analog values; on the clock, the synaptic sum of this step's current and the input's
    /// spikes (or current).
    pub fn add(&mut self, a: Signal, b: &Signal) -> Result<Signal> {
        if self.stepped() {
            let mut f = a.step_value();
            if f.dim() != b.dim() {
                return Err(Error::Shape {
                    op: "residual add",
                    detail: format!("{:?} + {:?}", f.dim(), b.dim()),
                });
            }
            match b {
                Signal::Step(s) => s.add_to(&mut f),
                other => f.add_assign(&other.step_value())?,
            }
            return Ok(Signal::Flow(f));
        }
        Ok(Signal::Analog(nn::add(&a.into_value(), &b.value())?))
    }
}

fn unreachable_current(site: &str) -> Result<(SpikeTrain, u64)> {
    Err(Error::Shape {
        op: "fire",
        detail: format!("a time-stepped current at {site} off the clock"),
    })
}
