//! The values that flow between the layers of a network run by [`crate::snn::Runner`]: a
//! [`Signal`] (analog, spike trains, one step's spikes or current) and the [`Current`] into a layer
//! of neurons.

use crate::error::{Error, Result};
use crate::nn;
use crate::snn::synapse::{Layout, StepMap, StepSpikes};
use crate::snn::train::{OnOffPair, SpikeTrain};
use ndarray::Array3;

/// A signal between layers.
#[derive(Debug, Clone, PartialEq)]
pub enum Signal {
    /// An analog tensor, constant over the timesteps (all of the ANN; rate-decoded values in the
    /// layerwise SNN; the network's input on the time-stepped clock).
    Analog(Array3<f32>),
    /// A spike train over all `T` steps (layerwise).
    Spikes(SpikeTrain),
    /// An ON/OFF pair on a signed value over all `T` steps (layerwise): `on` fired by `x`, `off` by
    /// `-x` (its spikes carry `-V_thr`: [`SpikeTrain::inverted`]); the value is `rate(on) + rate(off)`.
    OnOff(Box<OnOffPair>),
    /// One step's spikes of a population or an ON/OFF pair (time-stepped).
    Step(StepSpikes),
    /// One step's analog current handed on by a layer that no neuron follows (time-stepped).
    Flow(StepMap),
}

impl Signal {
    /// `(C, H, W)`.
    pub fn dim(&self) -> (usize, usize, usize) {
        match self {
            Signal::Analog(a) => a.dim(),
            Signal::Spikes(s) => (s.c, s.h, s.w),
            Signal::OnOff(p) => (p.on.c, p.on.h, p.on.w),
            Signal::Step(s) => s.dim(),
            Signal::Flow(f) => f.dim(),
        }
    }
    /// The analog value: itself, the rate-decoded spike train(s), or this step's value.
    pub fn value(&self) -> Array3<f32> {
        match self {
            Signal::Analog(a) => a.clone(),
            Signal::Spikes(s) => s.rate(),
            Signal::OnOff(p) => p.value().clone(),
            Signal::Step(s) => s.value(Layout::Chw).to_chw(),
            Signal::Flow(f) => f.to_chw(),
        }
    }
    /// Consumes the signal into its analog value.
    pub fn into_value(self) -> Array3<f32> {
        match self {
            Signal::Analog(a) => a,
            Signal::Spikes(s) => s.rate(),
            Signal::OnOff(p) => p.into_value(),
            other => other.value(),
        }
    }
    /// This step's value (time-stepped signals, in their own layout; an analog one as it is).
    pub(crate) fn step_value(&self) -> StepMap {
        match self {
            Signal::Step(s) => s.value(s.layout),
            Signal::Flow(f) => f.clone(),
            other => StepMap::from_chw(&other.value()),
        }
    }
    /// The spike trains it carries (none for an analog signal).
    fn trains(&self) -> Vec<&SpikeTrain> {
        match self {
            Signal::Spikes(s) => vec![s],
            Signal::OnOff(p) => vec![&p.on, &p.off],
            _ => Vec::new(),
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
    /// One current per step (from spikes, layerwise).
    PerStep(Vec<Array3<f32>>),
    /// The current of the clock's present step (time-stepped), `[H, W, C]`.
    Step(StepMap),
}

impl Current {
    /// The current as the value that a conv with no activation after it hands on, as
    /// [`crate::snn::Runner::linear`] of the same conv and input returns it: the clock's step as
    /// a [`Signal::Flow`], a constant (layerwise or ANN: `b + conv(value(x))`) as its value. A
    /// current per step (a layerwise `conv` on spikes) has no such value: an error.
    pub fn into_linear(self) -> Result<Signal> {
        match self {
            Current::Step(m) => Ok(Signal::Flow(m)),
            Current::Constant(a) => Ok(Signal::Analog(a)),
            Current::PerStep(_) => Err(Error::Shape {
                op: "linear",
                detail: "a current per step is not a linear value".into(),
            }),
        }
    }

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
            (Current::Step(mut a), Current::Step(b)) => {
                a.add_assign(&b)?;
                Current::Step(a)
            }
            _ => {
                return Err(Error::Shape {
                    op: "current add",
                    detail: "a time-stepped current and a layerwise one".into(),
                })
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
            (Current::Step(mut a), s) => {
                check(a.dim(), s.dim())?;
                match s {
                    Signal::Step(sp) => sp.add_to(&mut a),
                    other => a.add_assign(&other.step_value())?,
                }
                Ok(Current::Step(a))
            }
            (_, Signal::Step(_) | Signal::Flow(_)) => Err(Error::Shape {
                op: "residual add",
                detail: "a layerwise current and a time-stepped signal".into(),
            }),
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
pub(crate) fn last_step(current: Current) -> Result<Array3<f32>> {
    match current {
        Current::Constant(a) => Ok(a),
        Current::PerStep(mut v) => v.pop().ok_or(Error::Shape {
            op: "fire",
            detail: "empty current".into(),
        }),
        Current::Step(h) => Ok(h.to_chw()),
    }
}

/// Simulation lengths below which constant currents use the closed form
/// ([`crate::snn::neuron::constant_count`], exact in `f32` below `2^23` steps).
pub(crate) const CLOSED_FORM_STEPS: usize = 1 << 23;

/// The values of a current tensor (the runner only makes standard-layout ones).
pub(crate) fn slice(a: &Array3<f32>) -> Result<&[f32]> {
    a.as_slice().ok_or(Error::Shape {
        op: "fire",
        detail: "non-contiguous current".into(),
    })
}
