//! ANN-to-SNN conversion: data-based normalisation (Rueckauer et al. 2017) and QCFS thresholds.
//!
//! BN is folded into the convolutions at load time (`nn::BatchNorm::fold_into`). Normalisation then
//! sets each IF layer's threshold to `lambda`, the maximum (or the 99.9th percentile) of the ANN's
//! activation at that site over calibration crops, per channel or per layer. Spikes carry `lambda`
//! downstream, which is the same network as scaling `W_hat = W lambda_pre / lambda`, `b_hat = b / lambda`
//! with unit thresholds. For models trained with QCFS activations the thresholds are the learned
//! `theta` shipped with the weights, and the membrane starts at `theta / 2`.

use crate::error::{Error, Result};
use ndarray::Array3;
use std::collections::BTreeMap;

/// How `lambda` is taken from the calibration activations.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum Normalisation {
    /// `lambda = max` activation.
    Max {
        /// One lambda per channel (Spiking-YOLO's channel-wise normalisation) instead of per layer.
        #[serde(default = "yes")]
        channel_wise: bool,
    },
    /// `lambda = p`-th percentile of the activations (Rueckauer's robust normalisation, p = 99.9).
    Percentile {
        /// The percentile, in (0, 100].
        p: f32,
        /// Per channel instead of per layer.
        #[serde(default = "yes")]
        channel_wise: bool,
    },
}

fn yes() -> bool {
    true
}

impl Default for Normalisation {
    fn default() -> Self {
        Normalisation::Max { channel_wise: true }
    }
}

/// Per-site, per-channel firing thresholds of the SNN.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Thresholds(pub BTreeMap<String, Vec<f32>>);

impl Thresholds {
    /// The thresholds of `site`, one per channel.
    pub fn get(&self, site: &str) -> Result<&[f32]> {
        self.0
            .get(site)
            .map(|v| v.as_slice())
            .ok_or_else(|| Error::MissingThreshold(site.to_string()))
    }
    /// Whether no site has a threshold.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The thresholds as a model file ships them (`snn.threshold.*` must be > 0): a channel that
    /// never activated in calibration (threshold 0, or NaN) gets [`SILENT_THRESHOLD`] (it never
    /// fires).
    pub fn for_shipping(mut self) -> Thresholds {
        for t in self.0.values_mut().flatten() {
            if t.is_nan() || *t <= 0.0 {
                *t = SILENT_THRESHOLD;
            }
        }
        self
    }

    /// Every threshold times `k` (a silent channel's [`SILENT_THRESHOLD`] stays): headroom above
    /// the calibration's activations. With burst neurons of `L` levels a clip at `theta` biases
    /// every value above it, while the cost follows the quantum `theta / L` (a value `x` is `x L /
    /// theta` spikes), so `k theta` at `k L` levels removes the clip at the same spike count.
    pub fn with_headroom(mut self, k: f32) -> Result<Thresholds> {
        if !(k.is_finite() && k > 0.0) {
            return Err(Error::Config(format!(
                "threshold headroom {k}: expected a finite factor > 0"
            )));
        }
        for t in self.0.values_mut().flatten() {
            if *t < SILENT_THRESHOLD {
                *t *= k;
            }
        }
        Ok(self)
    }
}

/// The shipped threshold of a channel that never activated in calibration.
pub const SILENT_THRESHOLD: f32 = 1e6;

/// Per-site, per-channel corrections of the time-stepped schedule: gain, bias and potential
/// calibration (Li et al. 2021, "A Free Lunch From ANN"; fitted layer by layer by
/// `models/train/calibrate.py` so that each site's mean output over the readout steps matches the
/// QCFS ANN's).
///
/// At a site with a gain `g_c` and a bias `b_c`, every step's current is `g_c I[t] + b_c`. The bias
/// joins the constant part of the current (the bias of the conv the site follows); the gain scales
/// every synapse into the site (the conv's weights and bias, a residual's identity synapse), so on a
/// chip both fold into the synapses and cost no operation of their own (the engine multiplies the
/// step's current; it is not counted). Equivalently, the site fires at `theta_c / g_c` while its
/// spikes still carry `theta_c`. With a potential `p_c`, the membranes start at `v_init theta_c +
/// p_c` (an ON/OFF pair's OFF population at `v_init theta_c - p_c`, as it is driven by `-I[t]`).
/// Shipped as `snn.gain.<site>`, `snn.bias.<site>` and `snn.potential.<site>`, one value per
/// channel; the ANN and the layerwise schedule ignore them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Corrections {
    /// The gain of each corrected site's current (finite, > 0; absent = 1).
    pub gain: BTreeMap<String, Vec<f32>>,
    /// The per-step bias current of each corrected site.
    pub bias: BTreeMap<String, Vec<f32>>,
    /// The initial-membrane offset of each corrected site.
    pub potential: BTreeMap<String, Vec<f32>>,
}

impl Corrections {
    /// Whether no site is corrected.
    pub fn is_empty(&self) -> bool {
        self.gain.is_empty() && self.bias.is_empty() && self.potential.is_empty()
    }

    /// Checks that every corrected site has thresholds with as many channels, and that every gain is
    /// finite and positive (a gain of 0 would silence a channel, a negative one flip its sign).
    pub fn validate(&self, thresholds: &Thresholds) -> Result<()> {
        for (site, g) in &self.gain {
            if let Some(bad) = g.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
                return Err(Error::Config(format!(
                    "snn.gain.{site}: gain {bad} (gains must be finite and > 0)"
                )));
            }
        }
        for (kind, map) in [
            ("gain", &self.gain),
            ("bias", &self.bias),
            ("potential", &self.potential),
        ] {
            for (site, v) in map {
                let th = thresholds.0.get(site).ok_or_else(|| {
                    Error::Config(format!(
                        "snn.{kind}.{site}: the model has no threshold at that site"
                    ))
                })?;
                if th.len() != v.len() {
                    return Err(Error::Config(format!(
                        "snn.{kind}.{site}: {} values for {} channels",
                        v.len(),
                        th.len()
                    )));
                }
            }
        }
        Ok(())
    }
}

/// Records ANN activations per site during calibration runs.
#[derive(Debug, Clone, Default)]
pub struct Calibration {
    keep_values: bool,
    sites: BTreeMap<String, Vec<Vec<f32>>>,
    maxima: BTreeMap<String, Vec<f32>>,
}

impl Calibration {
    /// A recorder for `norm` (percentiles keep every value; max only the running maximum).
    pub fn new(norm: Normalisation) -> Self {
        Calibration {
            keep_values: matches!(norm, Normalisation::Percentile { .. }),
            ..Default::default()
        }
    }

    /// Records the post-activation tensor of `site`.
    pub fn record(&mut self, site: &str, x: &Array3<f32>) {
        let (c, h, w) = x.dim();
        let maxima = self
            .maxima
            .entry(site.to_string())
            .or_insert_with(|| vec![0.0; c]);
        let Some(data) = x.as_slice() else { return };
        for ch in 0..c.min(maxima.len()) {
            let plane = &data[ch * h * w..(ch + 1) * h * w];
            maxima[ch] = plane.iter().cloned().fold(maxima[ch], f32::max);
        }
        if self.keep_values {
            let vals = self
                .sites
                .entry(site.to_string())
                .or_insert_with(|| vec![Vec::new(); c]);
            for ch in 0..c.min(vals.len()) {
                vals[ch].extend_from_slice(&data[ch * h * w..(ch + 1) * h * w]);
            }
        }
    }

    /// The thresholds for `norm`: per channel the maximum, or the `p`-th percentile of its values
    /// (where that is 0, a channel active on under `100 - p` % of them, its maximum). A channel
    /// that never activated gets threshold 0, which the IF layer treats as "never fires" (it
    /// carries no information either way).
    pub fn thresholds(&self, norm: Normalisation) -> Thresholds {
        let mut out = BTreeMap::new();
        for (site, maxima) in &self.maxima {
            let (per_channel, channel_wise) = match norm {
                Normalisation::Max { channel_wise } => (maxima.clone(), channel_wise),
                Normalisation::Percentile { p, channel_wise } => {
                    let vals = self.sites.get(site).cloned().unwrap_or_default();
                    // a channel active on fewer than (100 - p) % of its values has a percentile of
                    // 0: it gets its maximum instead (the percentile clips outliers; it must not
                    // silence a channel the ANN uses)
                    if channel_wise {
                        let mut vals = vals.into_iter();
                        let th = maxima
                            .iter()
                            .map(|&m| match percentile(vals.next().unwrap_or_default(), p) {
                                l if l > 0.0 => l,
                                _ => m,
                            })
                            .collect();
                        (th, true)
                    } else {
                        let all: Vec<f32> = vals.into_iter().flatten().collect();
                        let l = match percentile(all, p) {
                            l if l > 0.0 => l,
                            _ => maxima.iter().cloned().fold(0.0, f32::max),
                        };
                        (vec![l; maxima.len()], true)
                    }
                }
            };
            let th = if channel_wise {
                per_channel
            } else {
                let l = per_channel.iter().cloned().fold(0.0, f32::max);
                vec![l; per_channel.len()]
            };
            out.insert(site.clone(), th);
        }
        Thresholds(out)
    }
}

/// The `p`-th percentile (linear interpolation between closest ranks, numpy's default).
///
/// ```
/// use spiketrack::snn::convert::percentile;
/// assert_eq!(percentile(vec![1.0, 2.0, 3.0, 4.0, 5.0], 50.0), 3.0);
/// assert_eq!(percentile(vec![0.0, 10.0], 99.9), 9.99);
/// ```
pub fn percentile(mut v: Vec<f32>, p: f32) -> f32 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let pos = (p.clamp(0.0, 100.0) as f64 / 100.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = (pos - lo as f64) as f32;
    v[lo] + (v[hi.min(v.len() - 1)] - v[lo]) * frac
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One site of three channels over 1000 positions: a rare channel (one value of 5.0, the rest
    /// 0), a dense one (1, 2, ..., 1000) and a silent one.
    fn calibration(norm: Normalisation) -> Calibration {
        let mut x = Array3::<f32>::zeros((3, 1, 1000));
        x[[0, 0, 10]] = 5.0;
        for i in 0..1000 {
            x[[1, 0, i]] = (i + 1) as f32;
        }
        let mut cal = Calibration::new(norm);
        cal.record("s", &x);
        cal
    }

    #[test]
    fn headroom_scales_every_threshold_but_a_silent_one() {
        let th = Thresholds(
            [("s".to_string(), vec![0.5, 2.0, 0.0])]
                .into_iter()
                .collect(),
        )
        .for_shipping()
        .with_headroom(2.0)
        .unwrap();
        assert_eq!(th.0["s"], vec![1.0, 4.0, SILENT_THRESHOLD]);
        for k in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            assert!(matches!(
                Thresholds::default().with_headroom(k),
                Err(Error::Config(_))
            ));
        }
    }

    #[test]
    fn a_percentile_of_zero_falls_back_to_the_channel_maximum() {
        let p = Normalisation::Percentile {
            p: 99.0,
            channel_wise: true,
        };
        let th = calibration(p).thresholds(p);
        let th = &th.0["s"];
        assert_eq!(th[0], 5.0, "the rare channel keeps its maximum");
        assert_eq!(
            th[1],
            percentile((1..=1000).map(|i| i as f32).collect(), 99.0)
        );
        assert!(th[1] < 1000.0);
        assert_eq!(th[2], 0.0, "a channel that never activated stays at 0");
        // layer-wise: the site's percentile is positive (the dense channel), so no fallback
        let l = Normalisation::Percentile {
            p: 99.0,
            channel_wise: false,
        };
        let th = calibration(l).thresholds(l);
        assert!(th.0["s"].iter().all(|&t| t > 0.0 && t < 1000.0));
    }
}
