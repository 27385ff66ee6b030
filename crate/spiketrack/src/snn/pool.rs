//! Max pooling in a network run by [`Runner`]: of analog values and spike trains, and of a layer's
//! input current before its neurons fire (on the clock, causal: each window forwards the current of
//! the neuron whose current summed over the steps so far is largest).

use crate::error::{Error, Result};
use crate::nn::{self, Pool};
use crate::snn::layer::spike_max_pool;
use crate::snn::run::Runner;
use crate::snn::signal::{Current, Signal};
use crate::snn::synapse::{Layout, StepMap};
use ndarray::Array3;

impl Runner<'_> {
    /// Max pooling: dense in the ANN; spike-count-gated on spike trains.
    pub fn max_pool(&mut self, x: Signal, p: Pool) -> Result<Signal> {
        match x {
            Signal::Analog(a) => Ok(Signal::Analog(nn::max_pool(&a, p)?)),
            Signal::Spikes(s) => Ok(Signal::Spikes(spike_max_pool(&s, p)?)),
            _ => Err(Error::Shape {
                op: "pool",
                detail: "max pooling of an ON/OFF pair or a time-stepped signal".into(),
            }),
        }
    }

    /// Max pooling of a layer's input current at `site`, before its neurons fire (`maxpool(ReLU(y)) =
    /// ReLU(maxpool(y))`, so this is pysot's own order conv, BN, maxpool, ReLU). A constant current is
    /// pooled exactly. For per-step currents each window forwards the current of the neuron whose
    /// current summed over the steps is largest: layerwise over all `T` steps (the whole input is at
    /// hand), on the clock over the steps so far (causal); the pooled rate converges to the ANN's
    /// maximum. (Pooling spikes after the neurons, gated by spike counts, loses spikes when neighbours
    /// fire at similar rates: see `snn::layer::spike_max_pool`.)
    pub fn max_pool_current(&mut self, site: &str, cur: Current, p: Pool) -> Result<Current> {
        match cur {
            Current::Constant(a) => Ok(Current::Constant(nn::max_pool(&a, p)?)),
            Current::Step(a) => {
                if self.clock.is_input(site) {
                    // the input layer's current is the same every step: so is its pooling
                    let pooled = self.clock.once(site, || {
                        pool_by_largest(&a.clone().into_layout(Layout::Chw), None, p)
                    })?;
                    return Ok(Current::Step(pooled));
                }
                let a = a.into_layout(Layout::Chw);
                let total = self.clock.running_sum(site, &a)?;
                Ok(Current::Step(pool_by_largest(&a, Some(&total), p)?))
            }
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
}

/// Max pooling of a `[C, H, W]` current `a` on the clock: each window forwards the value of `a` at the
/// neuron where `by` (the current summed over the steps so far; `a` itself when `None`) is largest,
/// the first in the window on ties.
fn pool_by_largest(a: &StepMap, by: Option<&StepMap>, p: Pool) -> Result<StepMap> {
    let by = by.unwrap_or(a);
    let (c, h, w) = a.dim();
    let (oh, ow) = p.out_size(h, w)?;
    if by.dim() != a.dim() || a.layout != Layout::Chw || by.layout != Layout::Chw {
        return Err(Error::Shape {
            op: "pool",
            detail: format!("{:?} pooled by {:?}", a.dim(), by.dim()),
        });
    }
    let mut out = StepMap::zeros(c, oh, ow, Layout::Chw);
    for (k, (plane, key)) in a
        .data
        .chunks_exact(h * w)
        .zip(by.data.chunks_exact(h * w))
        .enumerate()
    {
        let dst = &mut out.data[k * oh * ow..(k + 1) * oh * ow];
        for i in 0..oh {
            for j in 0..ow {
                let (ys, xs) = p.window(h, w, i, j);
                let mut best = (f32::NEG_INFINITY, usize::MAX);
                for y in ys {
                    let row = &key[y * w..(y + 1) * w];
                    for x in xs.clone() {
                        if best.1 == usize::MAX || row[x] > best.0 {
                            best = (row[x], y * w + x);
                        }
                    }
                }
                if let Some(&v) = plane.get(best.1) {
                    dst[i * ow + j] = v;
                }
            }
        }
    }
    Ok(out)
}
