//! The [`Runner`]'s firing sites: a current fired as IF neurons (`fire`) or as an ON/OFF pair
//! (`fire_on_off`, `pair`) in ANN mode and on either schedule, with the site's thresholds and
//! corrections and its neurons, spikes and membrane updates counted.

use crate::error::{Error, Result};
use crate::nn;
use crate::nn::Conv2d;
use crate::snn::clock::{add_per_channel, scale_per_channel, Schedule};
use crate::snn::mode::{Act, Mode};
use crate::snn::neuron::{BurstStep, Neuron, NeuronModel};
use crate::snn::run::Runner;
use crate::snn::signal::{last_step, slice, Current, Signal, CLOSED_FORM_STEPS};
use crate::snn::step::{count_list, spike_list};
use crate::snn::synapse::{StepMap, StepSpikes};
use crate::snn::train::{integrate_and_fire, OnOffPair, SpikeTrain};
use ndarray::Array3;
use std::borrow::Cow;

/// A firing site's input at one step of the clock ([`Runner::step_input`]).
struct StepInput<'a> {
    /// The current, corrected.
    cur: StepMap,
    /// The site's per-channel thresholds on the clock (burst neurons at `L != T` levels: `theta T /
    /// L`).
    th: Cow<'a, [f32]>,
    /// Its potential correction, if any.
    pot: Option<&'a [f32]>,
    /// Whether the site's neurons step: `false` past a calibration probe's horizon, where the
    /// site is silent (no membrane, no spike) and what follows it computes on silence.
    live: bool,
}

impl<'a> Runner<'a> {
    /// QCFS at `levels` levels on each channel of `y` with the site's thresholds
    /// ([`nn::activation::qcfs_plane`]; `signed`: an ON/OFF pair's value; a channel whose
    /// threshold is not positive never activated in calibration: 0).
    fn qcfs_channels(
        &self,
        site: &str,
        y: &mut Array3<f32>,
        levels: u32,
        signed: bool,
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
            match plane.as_slice_mut() {
                Some(xs) => nn::activation::qcfs_plane(xs, t, levels, signed),
                None => plane.mapv_inplace(|v| {
                    let mut x = [v];
                    nn::activation::qcfs_plane(&mut x, t, levels, signed);
                    x[0]
                }),
            }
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

    /// What a firing site takes on the clock at one step: its current (an error for a layerwise
    /// one), with the site's thresholds and its current corrected ([`Runner::correct`]; the
    /// potential correction, if any, is returned); not live past a calibration probe's horizon.
    fn step_input(&mut self, site: &str, current: Current) -> Result<StepInput<'a>> {
        let Current::Step(mut cur) = current else {
            return Err(Error::Shape {
                op: "fire",
                detail: format!("a layerwise current at {site} on the clock"),
            });
        };
        let live = self.probe.as_deref().is_none_or(|p| p.admits(site));
        let theta = self.site_thresholds(site, cur.dim().0)?;
        let pot = if live {
            self.correct(site, &mut cur)?
        } else {
            None
        };
        let (levels, steps) = (self.burst_levels(site), self.clock.steps);
        // a burst site of L levels on T steps: a spike is theta T / L, so that a count n out of L
        // carries theta n / L over the pass (QCFS at L), at most L / T spikes a step on average
        let th = if levels == steps || steps == 0 {
            Cow::Borrowed(theta)
        } else {
            let k = steps as f32 / levels as f32;
            Cow::Owned(theta.iter().map(|&t| t * k).collect())
        };
        Ok(StepInput { cur, th, pot, live })
    }

    /// `integrate(dw_name, fire(site, current, act), dw)` for a site whose only consumer is the
    /// depthwise conv `dw` (a block's expansion, a stem that feeds a depthwise conv alone, a head
    /// tower's block before the last: [`Current::into_linear`] gives `linear`'s form). On
    /// the clock with burst neurons and no probe, the site's neurons hand on only their net events
    /// ([`StepSpikes::counts`]) and `dw` builds its value map from them: no event lists, and the
    /// same currents, ACs, spikes and membrane updates as the two calls.
    pub fn fire_depthwise(
        &mut self,
        site: &str,
        current: Current,
        act: Act,
        (dw_name, dw): (&str, &Conv2d),
    ) -> Result<Current> {
        let fused = self.stepped()
            && self.neuron == NeuronModel::Burst
            && self.probe.is_none()
            && dw.is_depthwise()
            && matches!(&current, Current::Step(_));
        if !fused {
            let s = self.fire(site, current, act)?;
            return self.integrate(dw_name, &s, dw);
        }
        let StepInput { cur, th, pot, live } = self.step_input(site, current)?;
        let counts = if live {
            self.step_site_counts(site, &cur, (&th, pot))?
        } else {
            None
        };
        let (c, h, w) = cur.dim();
        let s = match counts {
            Some(counts) => Signal::Step(StepSpikes {
                c,
                h,
                w,
                layout: cur.layout,
                on: Vec::new(),
                off: Vec::new(),
                scale: th.into_owned(),
                counts: Some(counts),
            }),
            // silent past a horizon (or not burst neurons): empty lists
            None => self.step_output(site, &cur, th, (Vec::new(), Vec::new(), None), live),
        };
        self.integrate(dw_name, &s, dw)
    }

    /// One step of a firing site on the clock (`signed`: a signed value): its neurons stepped on
    /// the corrected current, unless it is silent past a probe's horizon, and what they fired.
    fn step_fire(&mut self, site: &str, current: Current, signed: bool) -> Result<Signal> {
        let StepInput { cur, th, pot, live } = self.step_input(site, current)?;
        let (mut on, mut off) = (spike_list(), spike_list());
        let counts = if live {
            self.step_site(site, &cur, (&th, pot), signed, (&mut on, &mut off))?
        } else {
            None
        };
        Ok(self.step_output(site, &cur, th, (on, off, counts), live))
    }

    /// What a site fired at one step, `(on, off, counts)`: its [`StepSpikes`] in its current's
    /// layout, each spike carrying its channel's threshold, recorded by the probe (`live`: a site
    /// before its horizon).
    fn step_output(
        &mut self,
        site: &str,
        cur: &StepMap,
        th: Cow<'_, [f32]>,
        (on, off, counts): (Vec<u32>, Vec<u32>, Option<Vec<i32>>),
        live: bool,
    ) -> Signal {
        let (c, h, w) = cur.dim();
        let spikes = StepSpikes {
            c,
            h,
            w,
            layout: cur.layout,
            on,
            off,
            scale: th.into_owned(),
            counts,
        };
        if let Some(p) = self.probe.as_deref_mut().filter(|_| live) {
            p.record_spikes(site, &spikes, self.clock.in_readout());
        }
        Signal::Step(spikes)
    }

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

    /// The levels `L` of burst site `site` on the clock: its own (`site_levels`), else the QCFS
    /// levels, else the runner's burst levels (a model has one of the two), else the steps `T`
    /// (always `T` for other neurons).
    fn burst_levels(&self, site: &str) -> usize {
        match self.neuron {
            NeuronModel::Burst => self
                .site_levels
                .and_then(|m| m.get(site).copied())
                .or(self.quant.qcfs_levels)
                .or(self.burst_levels)
                .map_or(self.clock.steps, |l| l as usize),
            _ => self.clock.steps,
        }
    }

    /// One step of the neurons at `site` (`signed`: a signed value, an ON/OFF pair with plain IF
    /// neurons) on the step's current `cur`, with the site's thresholds and potential correction:
    /// its events appended to `spikes` (ON, OFF) and counted; for burst neurons also returned as
    /// each neuron's net events ([`StepSpikes::counts`]).
    fn step_site(
        &mut self,
        site: &str,
        cur: &StepMap,
        (th, pot): (&[f32], Option<&[f32]>),
        signed: bool,
        spikes: (&mut Vec<u32>, &mut Vec<u32>),
    ) -> Result<Option<Vec<i32>>> {
        let neuron = self.neuron.at(BurstStep {
            t: self.clock.t,
            steps: self.clock.steps,
            levels: self.burst_levels(site),
            signed,
        });
        let v_init = self.v_init;
        let (state, fresh) = self
            .clock
            .neurons(site, neuron.shape(), cur, th, v_init, pot)?;
        let mut counts = count_list();
        let (events, counted) = neuron.step_counted(state, &cur.data, spikes, &mut counts);
        self.count_step(site, neuron.populations() * cur.data.len(), fresh, events);
        Ok(counted.then_some(counts))
    }

    /// [`Self::step_site`] for neurons that hand on only their net events ([`StepSpikes::counts`],
    /// no lists: burst neurons); `None`, nothing stepped, for the other kinds.
    fn step_site_counts(
        &mut self,
        site: &str,
        cur: &StepMap,
        (th, pot): (&[f32], Option<&[f32]>),
    ) -> Result<Option<Vec<i32>>> {
        let neuron = self.neuron.at(BurstStep {
            t: self.clock.t,
            steps: self.clock.steps,
            levels: self.burst_levels(site),
            signed: false,
        });
        let v_init = self.v_init;
        let (state, fresh) = self
            .clock
            .neurons(site, neuron.shape(), cur, th, v_init, pot)?;
        let mut counts = count_list();
        let Some(events) = neuron.step_counts_only(state, &cur.data, &mut counts) else {
            return Ok(None);
        };
        self.count_step(site, neuron.populations() * cur.data.len(), fresh, events);
        Ok(Some(counts))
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
                if let Some(levels) = self.levels_at(site) {
                    self.qcfs_channels(site, &mut y, levels, true)?;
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
            } => self.step_fire(site, current, true),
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
                if let Some(levels) = self.levels_at(site) {
                    self.qcfs_channels(site, &mut y, levels, false)?;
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
            } => self.step_fire(site, current, false),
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
}

fn unreachable_current(site: &str) -> Result<(SpikeTrain, u64)> {
    Err(Error::Shape {
        op: "fire",
        detail: format!("a time-stepped current at {site} off the clock"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snn::convert::Thresholds;
    use crate::snn::run::Quantisation;
    use ndarray::{Array1, Array4};

    /// An analog input through a dense 3x3 conv (then, with `pointwise`, site `p` and a 1x1 conv
    /// of its spikes), site `s` and a depthwise 3x3 conv: the depthwise conv's current of every
    /// step (`[C, H, W]` from the dense conv, `[H, W, C]` from the 1x1) and every op count,
    /// through `fire` then `integrate` (`fused = false`) or through `fire_depthwise` (`fused`), in
    /// ANN mode, layerwise and on the clock with burst neurons (T = 2, L = 8: bursts).
    fn depthwise_after_a_site(
        mode: Mode,
        pointwise: bool,
        fused: bool,
    ) -> (Vec<Current>, Vec<crate::energy::LayerOps>) {
        let wave = |i: usize, k: f32| (i as f32 * k).sin() * 0.6;
        let stem = Conv2d::new(
            Array4::from_shape_fn((5, 3, 3, 3), |(o, i, y, x)| {
                wave(o * 27 + i * 9 + y * 3 + x, 1.7)
            }),
            Some(Array1::from(vec![0.2, -0.1, 0.3, 0.05, 0.1])),
            1,
            1,
            1,
            1,
        )
        .unwrap();
        let pw = Conv2d::new(
            Array4::from_shape_fn((5, 5, 1, 1), |(o, i, _, _)| wave(o * 5 + i, 2.9)),
            Some(Array1::from(vec![0.1, 0.2, -0.1, 0.3, 0.0])),
            1,
            0,
            1,
            1,
        )
        .unwrap();
        let dw = Conv2d::new(
            Array4::from_shape_fn((5, 1, 3, 3), |(o, _, y, x)| wave(o * 9 + y * 3 + x, 2.3)),
            Some(Array1::from(vec![0.0, 0.1, -0.2, 0.1, 0.05])),
            1,
            1,
            1,
            5,
        )
        .unwrap();
        assert!(dw.is_depthwise());
        let x = Array3::from_shape_fn((3, 9, 9), |(c, y, x)| wave(c * 81 + y * 9 + x, 0.9).abs());
        let th = Thresholds(
            [
                ("p", vec![0.9, 1.1, 0.7, 1.3, 1.0]),
                ("s", vec![0.8, 1.2, 0.6, 1.0, 0.9]),
            ]
            .map(|(k, v)| (k.to_string(), v))
            .into(),
        );
        let quant = Quantisation {
            qcfs_levels: Some(8),
        };
        let mut r = Runner::new(mode, &th, 0.5, quant)
            .unwrap()
            .with_neuron(NeuronModel::Burst);
        let mut steps = Vec::new();
        r.run_clock(|r| {
            let mut c = r.conv("stem", &Signal::Analog(x.clone()), &stem)?;
            if pointwise {
                let p = r.fire("p", c, Act::Relu)?;
                c = r.integrate("pw", &p, &pw)?;
            }
            let d = if fused {
                r.fire_depthwise("s", c, Act::Relu6, ("dw", &dw))?
            } else {
                let s = r.fire("s", c, Act::Relu6)?;
                r.integrate("dw", &s, &dw)?
            };
            steps.push(d);
            Ok(())
        })
        .unwrap();
        (steps, r.ops.layers)
    }

    #[test]
    fn fire_depthwise_is_fire_then_integrate() {
        for mode in [
            Mode::Ann,
            Mode::snn(2),
            Mode::snn_on(8, Schedule::Layerwise),
        ] {
            for pointwise in [false, true] {
                let (want, want_ops) = depthwise_after_a_site(mode, pointwise, false);
                let (got, got_ops) = depthwise_after_a_site(mode, pointwise, true);
                assert_eq!(got, want, "{mode:?}, pointwise {pointwise}: the currents");
                assert_eq!(
                    got_ops, want_ops,
                    "{mode:?}, pointwise {pointwise}: the counts"
                );
                let s = got_ops.iter().find(|l| l.name == "s").unwrap();
                if mode != Mode::Ann {
                    assert!(s.spikes > 0, "{mode:?}: the site fires");
                }
                // `linear`'s form of the same current
                for c in got {
                    match (c.clone().into_linear().unwrap(), c) {
                        (Signal::Flow(f), Current::Step(m)) => assert_eq!(f, m),
                        (Signal::Analog(a), Current::Constant(b)) => assert_eq!(a, b),
                        other => panic!("{other:?}"),
                    }
                }
            }
        }
        assert!(Current::PerStep(vec![]).into_linear().is_err());
    }
}
