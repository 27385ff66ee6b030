//! The [`Runner`]'s synapses: the current a conv delivers from its input signal to the layer after
//! it (`conv`, `integrate`, `linear`), on either schedule, with its MACs or ACs counted.

use crate::error::{Error, Result};
use crate::nn::Conv2d;
use crate::snn::layer::{conv_acs, spike_conv};
use crate::snn::run::Runner;
use crate::snn::signal::{Current, Signal};
use crate::snn::synapse::{accumulate, Layout, StepMap};
use ndarray::Array3;

impl Runner<'_> {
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
}
