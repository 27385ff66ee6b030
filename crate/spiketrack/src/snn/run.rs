//! The runner: executes a network's layers in ANN or SNN mode and counts their operations.
//!
//! Networks are written once against this runner (`model::*`). In **ANN** mode every signal is an
//! analog tensor. In **SNN** mode (layer-by-layer over all `T` steps, which gives the same spikes as
//! step-by-step simulation of a feed-forward net):
//! * a layer followed by ReLU/ReLU6/QCFS becomes IF neurons (`fire`): its input current is either
//!   constant (computed once from an analog input: the image, or a rate-decoded value) or one current
//!   per step (from spikes, by event-driven accumulation);
//! * a layer with no activation after it (pysot's adjust layers, the last head conv, AlexNet's conv5,
//!   MobileNetV2's linear bottlenecks, the xcorr) integrates its input over the `T` steps and hands on
//!   the rate-decoded analog value (`linear`);
//! * a linear value can instead fire as an ON/OFF pair (`fire_on_off`): two IF populations, one
//!   driven by `x` and one by `-x`, whose spikes carry `+V_thr` and `-V_thr`;
//! * a layer whose neurons integrate their whole input train before they fire (`integrate`: the
//!   depthwise layers, and every conv fed by ON/OFF pairs) is driven by a constant current, the
//!   rate-decoded `b + W rate(x)`; each input spike still costs its fan-out in accumulations;
//! * operations on analog input are counted as MACs (dense, once), operations on spikes as ACs
//!   (spikes x fan-out, counted exactly).

use crate::energy::{LayerOps, OpCounts};
use crate::error::{Error, Result};
use crate::nn::{self, Conv2d, Pool};
use crate::snn::convert::{Calibration, Thresholds};
use crate::snn::layer::{
    conv_acs, integrate_and_fire, spike_conv, spike_max_pool, OnOffPair, SpikeTrain,
};
use ndarray::Array3;

/// How the network is executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum Mode {
    /// The analog network.
    Ann,
    /// The converted spiking network, run for `timesteps` steps.
    Snn {
        /// Simulation length `T` (>= 1).
        timesteps: u32,
    },
}

impl Mode {
    /// Checks `T >= 1`.
    pub fn validate(&self) -> Result<()> {
        match self {
            Mode::Snn { timesteps: 0 } => Err(Error::ZeroTimesteps),
            _ => Ok(()),
        }
    }
}

/// The ANN activation at a firing site.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// `max(x, 0)`.
    Relu,
    /// `min(max(x, 0), 6)`.
    Relu6,
}

/// A signal between layers.
#[derive(Debug, Clone, PartialEq)]
pub enum Signal {
    /// An analog tensor, constant over the timesteps (all of the ANN; rate-decoded values in the SNN).
    Analog(Array3<f32>),
    /// A spike train.
    Spikes(SpikeTrain),
    /// An ON/OFF pair on a signed value: `on` fired by `x`, `off` by `-x` (its spikes carry
    /// `-V_thr`: [`SpikeTrain::inverted`]); the value is `rate(on) + rate(off)`.
    OnOff(Box<OnOffPair>),
}

impl Signal {
    /// `(C, H, W)`.
    pub fn dim(&self) -> (usize, usize, usize) {
        match self {
            Signal::Analog(a) => a.dim(),
            Signal::Spikes(s) => (s.c, s.h, s.w),
            Signal::OnOff(p) => (p.on.c, p.on.h, p.on.w),
        }
    }
    /// The analog value: itself, or the rate-decoded spike train(s).
    pub fn value(&self) -> Array3<f32> {
        match self {
            Signal::Analog(a) => a.clone(),
            Signal::Spikes(s) => s.rate(),
            Signal::OnOff(p) => p.value().clone(),
        }
    }
    /// Consumes the signal into its analog value.
    pub fn into_value(self) -> Array3<f32> {
        match self {
            Signal::Analog(a) => a,
            Signal::Spikes(s) => s.rate(),
            Signal::OnOff(p) => p.into_value(),
        }
    }
    /// The spike trains it carries (none for an analog signal).
    fn trains(&self) -> Vec<&SpikeTrain> {
        match self {
            Signal::Analog(_) => Vec::new(),
            Signal::Spikes(s) => vec![s],
            Signal::OnOff(p) => vec![&p.on, &p.off],
        }
    }
    /// The value of step `t` (`None` for an analog signal, the same at every step).
    fn dense_step(&self, t: usize) -> Option<Array3<f32>> {
        let mut trains = self.trains().into_iter();
        let first = trains.next()?.dense_step(t);
        Some(trains.fold(first, |acc, s| acc + s.dense_step(t)))
    }
}

/// Input current into a layer of neurons.
#[derive(Debug, Clone, PartialEq)]
pub enum Current {
    /// The same current every step (from an analog input).
    Constant(Array3<f32>),
    /// One current per step (from spikes).
    PerStep(Vec<Array3<f32>>),
}

impl Current {
    /// `self + other`, step by step.
    pub fn add_current(self, other: Current) -> Result<Current> {
        Ok(match (self, other) {
            (Current::Constant(a), Current::Constant(b)) => Current::Constant(nn::add(&a, &b)?),
            (Current::Constant(a), Current::PerStep(v))
            | (Current::PerStep(v), Current::Constant(a)) => {
                Current::PerStep(v.iter().map(|b| nn::add(&a, b)).collect::<Result<_>>()?)
            }
            (Current::PerStep(a), Current::PerStep(b)) => {
                if a.len() != b.len() {
                    return Err(Error::Shape {
                        op: "current add",
                        detail: format!("{} vs {} steps", a.len(), b.len()),
                    });
                }
                Current::PerStep(
                    a.iter()
                        .zip(&b)
                        .map(|(x, y)| nn::add(x, y))
                        .collect::<Result<_>>()?,
                )
            }
        })
    }

    /// `self + other` where `other` is a signal (a residual connection): spikes add their values
    /// step by step, analog signals add to every step.
    pub fn add_signal(self, other: &Signal) -> Result<Current> {
        let check = |a: (usize, usize, usize), b: (usize, usize, usize)| {
            if a != b {
                Err(Error::Shape {
                    op: "residual add",
                    detail: format!("{a:?} + {b:?}"),
                })
            } else {
                Ok(())
            }
        };
        match (self, other) {
            (Current::Constant(a), Signal::Analog(b)) => Ok(Current::Constant(nn::add(&a, b)?)),
            (Current::PerStep(v), Signal::Analog(b)) => v
                .iter()
                .map(|a| nn::add(a, b))
                .collect::<Result<Vec<_>>>()
                .map(Current::PerStep),
            (Current::Constant(a), spikes) => {
                check(a.dim(), spikes.dim())?;
                let t = spikes.trains().first().map_or(0, |s| s.t);
                Ok(Current::PerStep(
                    (0..t)
                        .map(|t| spikes.dense_step(t).map_or_else(|| a.clone(), |d| &a + &d))
                        .collect(),
                ))
            }
            (Current::PerStep(v), spikes) => {
                if let Some(a) = v.first() {
                    check(a.dim(), spikes.dim())?;
                }
                Ok(Current::PerStep(
                    v.into_iter()
                        .enumerate()
                        .map(|(t, a)| spikes.dense_step(t).map_or_else(|| a.clone(), |d| &a + &d))
                        .collect(),
                ))
            }
        }
    }
}

/// The ANN's value of a current: the constant, or the last step.
fn last_step(current: Current) -> Result<Array3<f32>> {
    match current {
        Current::Constant(a) => Ok(a),
        Current::PerStep(mut v) => v.pop().ok_or(Error::Shape {
            op: "fire",
            detail: "empty current".into(),
        }),
    }
}

/// Simulation lengths below which constant currents use the closed form
/// ([`crate::snn::layer::constant_count`], exact in `f32` below `2^23` steps).
const CLOSED_FORM_STEPS: usize = 1 << 23;

/// The values of a current tensor (the runner only makes standard-layout ones).
fn slice(a: &Array3<f32>) -> Result<&[f32]> {
    a.as_slice().ok_or(Error::Shape {
        op: "fire",
        detail: "non-contiguous current".into(),
    })
}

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
    /// Initial membrane as a fraction of the threshold (0.5 = half-threshold initialisation).
    v_init: f32,
    quant: Quantisation,
    calibration: Option<&'a mut Calibration>,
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
            v_init,
            quant,
            calibration: None,
            ops: OpCounts::default(),
        })
    }

    /// Records every ANN activation into `cal` (ANN mode only).
    pub fn with_calibration(mut self, cal: &'a mut Calibration) -> Self {
        self.calibration = Some(cal);
        self
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    fn timesteps(&self) -> u32 {
        match self.mode {
            Mode::Ann => 1,
            Mode::Snn { timesteps } => timesteps,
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

    /// The pre-activation current of `conv` applied to `x` (for a layer that `fire`s next).
    pub fn conv(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<Current> {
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
        }
    }

    /// The input current of `conv` applied to `x` for neurons that integrate their whole input
    /// train before they fire: a constant current, `b + conv(value(x))`. On spikes this is the
    /// event-driven accumulation of every input spike (its ACs are counted, as for [`Self::conv`]),
    /// divided by `T`; the neurons then fire from it in closed form, which removes the unevenness
    /// error of spike timing (see `model::mobilenet_v3`).
    pub fn integrate(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<Current> {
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
        };
        let entry = self.entry(name);
        entry.macs += e.0;
        entry.acs += e.1;
        Ok(y)
    }

    /// `conv` applied to `x` with no activation after it: in SNN mode the layer integrates over the
    /// steps and returns the rate-decoded value `b + conv(rate(x))`.
    pub fn linear(&mut self, name: &str, x: &Signal, conv: &Conv2d) -> Result<Signal> {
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

    /// A linear value fired as an ON/OFF pair at `site` (one threshold per channel, shared by both
    /// populations). ANN: the identity, or with QCFS `q(x) - q(-x)` (`qcfs` with the site's
    /// thresholds on `x` and on `-x`). SNN: IF neurons driven by `x` (ON) and by `-x` (OFF), soft
    /// reset, fire at `>=`, membranes from `v_init * threshold`; for a constant current each neuron
    /// counts in closed form and at `T = L`, `v_init = 1/2` the pair's value is the ANN's exactly.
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
                let neurons = 2 * y.len() as u64;
                self.entry(site).neurons += neurons;
                Ok(Signal::Analog(y))
            }
            Mode::Snn { .. } => {
                let negated = match &current {
                    Current::Constant(a) => Current::Constant(-a),
                    Current::PerStep(v) => Current::PerStep(v.iter().map(|a| -a).collect()),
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
                let neurons = y.len() as u64;
                let e = self.entry(site);
                e.neurons += neurons;
                Ok(Signal::Analog(y))
            }
            Mode::Snn { timesteps } => {
                let th = self.thresholds.get(site)?;
                let t = timesteps as usize;
                let dim = match &current {
                    Current::Constant(a) => a.dim(),
                    Current::PerStep(vs) => vs.first().map(|a| a.dim()).ok_or(Error::Shape {
                        op: "fire",
                        detail: "empty current".into(),
                    })?,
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
                };
                let e = self.entry(site);
                e.spikes += spikes;
                e.neurons += train.neurons() as u64;
                Ok(Signal::Spikes(train))
            }
        }
    }

    /// Max pooling: dense in the ANN; spike-count-gated on spike trains.
    pub fn max_pool(&mut self, x: Signal, p: Pool) -> Result<Signal> {
        match x {
            Signal::Analog(a) => Ok(Signal::Analog(nn::max_pool(&a, p)?)),
            Signal::Spikes(s) => Ok(Signal::Spikes(spike_max_pool(&s, p)?)),
            Signal::OnOff { .. } => Err(Error::Shape {
                op: "pool",
                detail: "max pooling of an ON/OFF pair".into(),
            }),
        }
    }

    /// Max pooling of a layer's input current, before its neurons fire (`maxpool(ReLU(y)) =
    /// ReLU(maxpool(y))`, so this is pysot's own order conv, BN, maxpool, ReLU). A constant current is
    /// pooled exactly; for per-step currents each window forwards the neuron whose current integrated
    /// over the `T` steps is largest (the layer-by-layer schedule has the whole input at hand), so the
    /// pooled rate converges to the ANN's maximum. (Pooling spikes after the neurons, gated by spike
    /// counts, loses spikes when neighbours fire at similar rates: see `snn::layer::spike_max_pool`.)
    pub fn max_pool_current(&mut self, cur: Current, p: Pool) -> Result<Current> {
        match cur {
            Current::Constant(a) => Ok(Current::Constant(nn::max_pool(&a, p)?)),
            Current::PerStep(v) => {
                let first = v.first().ok_or(Error::Shape {
                    op: "pool",
                    detail: "empty current".into(),
                })?;
                let (c, h, w) = first.dim();
                let (oh, ow) = p.out_size(h, w)?;
                let mut total = Array3::<f32>::zeros((c, h, w));
                for a in &v {
                    total += a;
                }
                let mut winner = vec![(0usize, 0usize); c * oh * ow];
                for k in 0..c {
                    for i in 0..oh {
                        for j in 0..ow {
                            let (ys, xs) = p.window(h, w, i, j);
                            let mut best = (f32::NEG_INFINITY, (ys.start, xs.start));
                            for y in ys {
                                for x in xs.clone() {
                                    if total[[k, y, x]] > best.0 {
                                        best = (total[[k, y, x]], (y, x));
                                    }
                                }
                            }
                            winner[(k * oh + i) * ow + j] = best.1;
                        }
                    }
                }
                Ok(Current::PerStep(
                    v.iter()
                        .map(|a| {
                            Array3::from_shape_fn((c, oh, ow), |(k, i, j)| {
                                let (y, x) = winner[(k * oh + i) * ow + j];
                                a[[k, y, x]]
                            })
                        })
                        .collect(),
                ))
            }
        }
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
        }
    }

    /// Adds a residual analog pair (MobileNetV2's `x + conv(x)` with linear bottleneck).
    pub fn add(&mut self, a: Signal, b: &Signal) -> Result<Signal> {
        Ok(Signal::Analog(nn::add(&a.into_value(), &b.value())?))
    }
}
