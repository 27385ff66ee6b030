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
//!
//! The runner's synapse methods (`conv`, `integrate`, `linear`) are in `snn::run_conv`, its firing
//! sites (`fire`, `fire_on_off`, `pair`) in `snn::run_fire`.

use crate::energy::{LayerOps, OpCounts};
use crate::error::{Error, Result};
use crate::nn;
use crate::snn::calibrate::Probe;
use crate::snn::clock::{Clock, Schedule};
use crate::snn::convert::{Calibration, Corrections, Thresholds};
use crate::snn::neuron::NeuronModel;
use crate::snn::route::Route;
use crate::snn::synapse::StepMap;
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
    pub(super) mode: Mode,
    pub(super) thresholds: &'a Thresholds,
    /// The time-stepped bias and potential corrections of the sites, when the model ships some.
    pub(super) corrections: Option<&'a Corrections>,
    /// Initial membrane as a fraction of the threshold (0.5 = half-threshold initialisation).
    pub(super) v_init: f32,
    pub(super) quant: Quantisation,
    /// Sites with their own levels (the rest have `quant.qcfs_levels`, else `burst_levels`).
    pub(super) site_levels: Option<&'a std::collections::BTreeMap<String, u32>>,
    /// The levels burst neurons count to at sites without QCFS levels (`None`: `T`).
    pub(super) burst_levels: Option<u32>,
    pub(super) calibration: Option<&'a mut Calibration>,
    /// What bias calibration records at the firing sites, and its horizon (the sites past it are
    /// silent).
    pub(super) probe: Option<&'a mut Probe>,
    /// The pass's state on the global clock (time-stepped schedule).
    pub(crate) clock: Clock,
    /// The neurons of the firing sites on the clock.
    pub(super) neuron: NeuronModel,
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
            site_levels: None,
            burst_levels: None,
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

    /// Gives the sites of `levels` their own QCFS levels (the ANN's quantisation and the burst
    /// neurons' counts there; [`crate::model::SnnConfig::site_levels`]).
    pub fn with_site_levels(mut self, levels: &'a std::collections::BTreeMap<String, u32>) -> Self {
        self.site_levels = (!levels.is_empty()).then_some(levels);
        self
    }

    /// Burst neurons count to `levels` at the sites without QCFS levels (`None`: to `T`;
    /// [`crate::model::SnnConfig::burst_levels`]).
    pub fn with_burst_levels(mut self, levels: Option<u32>) -> Self {
        self.burst_levels = levels;
        self
    }

    /// The QCFS levels of `site`: its own, else the model's (`None`: no QCFS).
    pub(super) fn levels_at(&self, site: &str) -> Option<u32> {
        self.quant.qcfs_levels.map(|l| {
            self.site_levels
                .and_then(|m| m.get(site).copied())
                .unwrap_or(l)
        })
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
    /// thresholds; on the clock the readout steps' spikes); on the clock the sites past its
    /// horizon are silent (bias calibration, [`crate::snn::calibrate`]).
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

    /// The one step loop of every network (the tracker's template and search passes, the
    /// detector, the calibration): `pass(self)` once per step of the clock (`T` time-stepped, else
    /// once), each after [`Runner::begin_step`], and the last step's result. A calibration
    /// probe's horizon ([`crate::snn::calibrate::Probe::up_to`]) does not stop a step: the sites
    /// past it are silent. The steps run in a [`crate::par::team`]: the pool's other threads wait
    /// for the kernels' parts by spinning.
    pub fn run_clock<T>(&mut self, mut pass: impl FnMut(&mut Self) -> Result<T>) -> Result<T> {
        crate::par::team(|| {
            self.begin_step(0);
            let mut out = pass(self)?;
            for t in 1..self.clock_steps() {
                self.begin_step(t);
                out = pass(self)?;
            }
            Ok(out)
        })
    }

    fn timesteps(&self) -> u32 {
        match self.mode {
            Mode::Ann => 1,
            Mode::Snn { timesteps, .. } => timesteps,
        }
    }

    pub(super) fn entry(&mut self, name: &str) -> &mut LayerOps {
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

    /// A channel gate on one step's current at `site` (on the clock): the gate `gate(m)` of the
    /// running mean `m` of the channel means, applied to the step's current, or with burst neurons in
    /// its ending form ([`crate::snn::clock::Clock::gated_change`], whose cumulative sum and
    /// difference are counted here as `2 C H W` more MACs). Returns the gated current.
    pub fn channel_gate(
        &mut self,
        site: &str,
        mut f: StepMap,
        gate: impl FnOnce(&[f32]) -> Result<Vec<f32>>,
    ) -> Result<StepMap> {
        let m = self.clock.running_mean(site, &f.channel_means())?;
        let g = gate(&m)?;
        if self.neuron == NeuronModel::Burst {
            self.count_macs(site, 2 * f.data.len() as u64);
            return self.clock.gated_change(site, &f, &g);
        }
        f.scale_channels(&g);
        Ok(f)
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
