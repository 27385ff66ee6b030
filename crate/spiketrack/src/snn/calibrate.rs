//! Bias calibration of the time-stepped schedule in the engine (Li et al. 2021, "A Free Lunch From
//! ANN", the light pipeline), for any converted network the engine runs: the tracker presets, the
//! default and the detector. (`models/train/calibrate.py` does the same on the PyTorch twin of the
//! default tracker, whose layer-major passes correct a site inside one pass.)
//!
//! At each firing site `s`, with `a_ann` the ANN's output clipped to what the neurons can emit
//! (`[0, theta_c]`; a signed site `[-theta_c, theta_c]`) and `theta_c s_t` the value of the step's
//! spikes (a take-back or an OFF spike `-theta_c`), the per-channel error over the calibration
//! inputs, positions and readout steps
//!
//! ```text
//! e_c = E_{n,y,x}[ a_ann(c) ] - E_{n,y,x,t >= readout_from}[ theta_c s_t(c) ]
//! ```
//!
//! is added to the site's per-step bias current (`snn.bias.<site>`: `T b_c` more charge moves the
//! count by `T b_c / theta_c`, the mean output by about `b_c`), clamped to `|b_c| <= theta_c` (a
//! larger bias fires or takes back every step whatever the input).
//!
//! The engine runs time-major (every site once per step), so a site cannot be corrected inside a
//! pass. Pass `k` runs the clock up to the `k`-th site in the order the clock reaches them (a
//! horizon: every later site is silent, [`Probe`]) and corrects the last `iters` sites it
//! reached, each for the `iters` passes after it is first reached: a site is first corrected on the
//! spikes of already corrected upstream sites, as in Li et al.'s layer by layer order, then again
//! as its upstream neighbours settle (the neurons clip, so one correction under-shoots). Correcting
//! every reached site in every pass instead (Jacobi over the whole prefix) diverges on the detector
//! (mean |e_c| 0.036 -> 0.100 at T = 4, against 0.0042 with `iters = 4`): simultaneous corrections of
//! a chain of sites add up downstream. Cost: `S + iters - 1` passes up to a horizon (the sites past
//! it neither step nor fire, and the synapses they feed receive no events) and two whole passes
//! (before, after).

use crate::error::{Error, Result};
use crate::snn::convert::{Corrections, Thresholds};
use crate::snn::synapse::{split, StepSpikes};
use ndarray::Array3;
use std::collections::{BTreeMap, HashSet};

/// Per-channel sums of each firing site's output over a set of passes, and the order in which the
/// sites first fired.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SiteMeans {
    order: Vec<String>,
    sums: BTreeMap<String, (Vec<f64>, u64)>,
}

impl SiteMeans {
    /// The sites in the order they first fired.
    pub fn order(&self) -> &[String] {
        &self.order
    }

    /// The per-channel mean at `site` (`None` if it never fired or has no values).
    pub fn mean(&self, site: &str) -> Option<Vec<f32>> {
        let (s, n) = self.sums.get(site)?;
        (*n > 0).then(|| s.iter().map(|v| (v / *n as f64) as f32).collect())
    }

    /// The sites of `first` that `take` selects, then every site of `second` it does not (each in
    /// its own order): one pass's means made of two passes (the tracker's template and search).
    pub fn joined(first: &SiteMeans, take: &dyn Fn(&str) -> bool, second: &SiteMeans) -> SiteMeans {
        let mut out = SiteMeans::default();
        let picked = first.order.iter().filter(|s| take(s)).map(|s| (s, first));
        let rest = second
            .order
            .iter()
            .filter(|s| !take(s))
            .map(|s| (s, second));
        for (site, from) in picked.chain(rest) {
            if let Some(v) = from.sums.get(site) {
                out.order.push(site.clone());
                out.sums.insert(site.clone(), v.clone());
            }
        }
        out
    }

    fn entry(&mut self, site: &str, c: usize) -> Option<&mut (Vec<f64>, u64)> {
        if !self.sums.contains_key(site) {
            self.order.push(site.to_string());
            self.sums.insert(site.to_string(), (vec![0.0; c], 0));
        }
        self.sums.get_mut(site).filter(|(s, _)| s.len() == c)
    }

    /// Marks `site` as reached (its first-fire position) without values.
    fn reach(&mut self, site: &str, c: usize) {
        let _ = self.entry(site, c);
    }

    /// Adds a `[C, H, W]` value, each entry clamped to `[lo_c, theta_c]` (`lo_c = 0` or `-theta_c`).
    fn add_value(&mut self, site: &str, y: &Array3<f32>, clip: Option<(&[f32], bool)>) {
        let (c, h, w) = y.dim();
        let Some((sums, n)) = self.entry(site, c) else {
            return;
        };
        for (ch, plane) in y.outer_iter().enumerate() {
            let s: f64 = match clip {
                Some((th, signed)) if th.len() == c && th[ch] > 0.0 => {
                    let t = th[ch];
                    let lo = if signed { -t } else { 0.0 };
                    plane.iter().map(|&v| v.clamp(lo, t) as f64).sum()
                }
                _ => plane.iter().map(|&v| v as f64).sum(),
            };
            sums[ch] += s;
        }
        *n += (h * w) as u64;
    }

    /// Adds one step's spikes: `scale_c` per ON spike, `-scale_c` per OFF spike (or take-back).
    fn add_spikes(&mut self, site: &str, s: &StepSpikes) {
        let (c, h, w) = s.dim();
        let hw = h * w;
        let Some((sums, n)) = self.entry(site, c) else {
            return;
        };
        if s.scale.len() != c {
            return;
        }
        let mut net = vec![0i64; c];
        for &i in &s.on {
            net[split(s.layout, i as usize, c, hw).1] += 1;
        }
        for &i in &s.off {
            net[split(s.layout, i as usize, c, hw).1] -= 1;
        }
        for ((sum, k), &th) in sums.iter_mut().zip(&net).zip(&s.scale) {
            *sum += *k as f64 * th as f64;
        }
        *n += hw as u64;
    }
}

/// What a [`crate::snn::Runner`] records for calibration at its firing sites, and how far a
/// time-stepped pass is live: past its horizon a site is silent (its neurons do not step and fire
/// nothing, so it records nothing and what follows computes on silence). The sites before it see
/// the spikes of a whole pass: the graph is feed-forward within a step.
#[derive(Debug, Clone, Default)]
pub struct Probe {
    /// The sites' outputs (the ANN's, clipped; on the clock, the spikes of the readout steps).
    pub means: SiteMeans,
    horizon: Option<HashSet<String>>,
}

impl Probe {
    /// A probe that lets every site run.
    pub fn new() -> Probe {
        Probe::default()
    }

    /// A probe for a pass whose sites not in `sites` are silent.
    pub fn up_to(sites: &[String]) -> Probe {
        Probe {
            means: SiteMeans::default(),
            horizon: Some(sites.iter().cloned().collect()),
        }
    }

    /// Whether `site` lies within the horizon (its neurons step).
    pub(crate) fn admits(&self, site: &str) -> bool {
        self.horizon.as_ref().is_none_or(|h| h.contains(site))
    }

    /// Records an ANN value at `site`, clipped to the site's thresholds when it has them.
    pub(crate) fn record_value(
        &mut self,
        site: &str,
        y: &Array3<f32>,
        th: Option<&[f32]>,
        signed: bool,
    ) {
        self.means.add_value(site, y, th.map(|t| (t, signed)));
    }

    /// Records a step's spikes at `site` (`in_readout`: the step counts towards the readout).
    pub(crate) fn record_spikes(&mut self, site: &str, s: &StepSpikes, in_readout: bool) {
        if in_readout {
            self.means.add_spikes(site, s);
        } else {
            self.means.reach(site, s.c);
        }
    }
}

/// How [`calibrate_bias`] went: the mean over sites of the mean absolute per-channel error, before
/// and after, over the calibration inputs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BiasReport {
    /// Sites calibrated.
    pub sites: usize,
    /// Passes over the inputs (whole or up to a horizon).
    pub passes: usize,
    /// Mean |e_c| before (the corrections it started from).
    pub error_before: f32,
    /// Mean |e_c| after.
    pub error_after: f32,
    /// The site with the largest mean |e_c| after, and that error.
    pub worst_after: Option<(String, f32)>,
}

/// Mean over channels of `|want - got|` at `site`.
fn site_error(targets: &SiteMeans, got: &SiteMeans, site: &str) -> Option<f32> {
    let (w, g) = (targets.mean(site)?, got.mean(site)?);
    (w.len() == g.len() && !w.is_empty())
        .then(|| w.iter().zip(&g).map(|(a, b)| (a - b).abs()).sum::<f32>() / w.len() as f32)
}

fn mean_error(
    targets: &SiteMeans,
    got: &SiteMeans,
    sites: &[String],
) -> (f32, Option<(String, f32)>) {
    let errs: Vec<(String, f32)> = sites
        .iter()
        .filter_map(|s| site_error(targets, got, s).map(|e| (s.clone(), e)))
        .collect();
    let mean = errs.iter().map(|e| e.1).sum::<f32>() / errs.len().max(1) as f32;
    let worst = errs.into_iter().max_by(|a, b| a.1.total_cmp(&b.1));
    (mean, worst)
}

/// Bias calibration (module docs): `targets` holds the ANN's clipped outputs on the calibration
/// inputs and `thresholds` the sites' thresholds (the clamp); the sites with both are calibrated,
/// in the order the clock reaches them in a first whole pass. `measure(corrections, horizon)`
/// runs the time-stepped network over the same inputs with `corrections`, every step ending at
/// the first site not in `horizon` (`None`: whole passes), and returns the spikes' means. `corrections.bias` is updated in place (its
/// potentials are kept); each site is corrected `iters` times.
pub fn calibrate_bias(
    targets: &SiteMeans,
    thresholds: &Thresholds,
    corrections: &mut Corrections,
    iters: usize,
    mut measure: impl FnMut(&Corrections, Option<&[String]>) -> Result<SiteMeans>,
    mut log: impl FnMut(&str),
) -> Result<BiasReport> {
    let before = measure(corrections, None)?;
    let sites: Vec<String> = before
        .order()
        .iter()
        .filter(|s| targets.mean(s).is_some() && thresholds.0.contains_key(*s))
        .cloned()
        .collect();
    if sites.is_empty() {
        return Err(Error::Config(
            "bias calibration: no firing site has both an ANN target and thresholds".into(),
        ));
    }
    let (error_before, _) = mean_error(targets, &before, &sites);
    log(&format!(
        "{} sites; mean |channel error| before {error_before:.3e}",
        sites.len()
    ));
    // a horizon holds every site the clock reaches before the last one to correct
    let reached = before.order();
    let upto = |site: &String| reached.iter().position(|r| r == site).map_or(0, |i| i + 1);
    let mut passes = 1;
    let n = sites.len();
    let iters = iters.max(1);
    for k in 0..n + iters - 1 {
        let last = k.min(n - 1);
        let got = measure(corrections, Some(&reached[..upto(&sites[last])]))?;
        passes += 1;
        for site in &sites[(k + 1).saturating_sub(iters)..=last] {
            let (Some(want), Some(now)) = (targets.mean(site), got.mean(site)) else {
                continue;
            };
            let th = thresholds.get(site)?;
            if want.len() != th.len() || now.len() != th.len() {
                return Err(Error::Shape {
                    op: "calibrate",
                    detail: format!(
                        "{site}: {} targets, {} outputs, {} thresholds",
                        want.len(),
                        now.len(),
                        th.len()
                    ),
                });
            }
            let b = corrections
                .bias
                .entry(site.clone())
                .or_insert_with(|| vec![0.0; th.len()]);
            for (((b, w), g), &t) in b.iter_mut().zip(&want).zip(&now).zip(th) {
                let lim = if t.is_finite() && t > 0.0 { t } else { 0.0 };
                *b = (*b + (w - g)).clamp(-lim, lim);
            }
        }
        if (k + 1) % 8 == 0 || k + 1 == n {
            log(&format!("pass {passes}: sites 1..={} reached", last + 1));
        }
    }
    let after = measure(corrections, None)?;
    passes += 1;
    let (error_after, worst_after) = mean_error(targets, &after, &sites);
    log(&format!(
        "mean |channel error| after {error_after:.3e} ({passes} passes)"
    ));
    Ok(BiasReport {
        sites: sites.len(),
        passes,
        error_before,
        error_after,
        worst_after,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Conv2d;
    use crate::snn::run::Quantisation;
    use crate::snn::synapse::Layout;
    use crate::snn::{Act, Current, Mode, NeuronModel, Runner, Signal};
    use ndarray::{Array1, Array4};

    #[test]
    fn spikes_and_values_average_per_channel() {
        let mut m = SiteMeans::default();
        // [H, W, C] = [1, 2, 2]: index = pixel * 2 + channel
        let s = StepSpikes {
            c: 2,
            h: 1,
            w: 2,
            layout: Layout::Hwc,
            on: vec![0, 2, 3],
            off: vec![1],
            scale: vec![0.5, 2.0],
            counts: None,
        };
        m.add_spikes("a", &s);
        m.add_spikes(
            "a",
            &StepSpikes {
                on: vec![],
                off: vec![],
                scale: s.scale.clone(),
                counts: None,
                ..s
            },
        );
        // channel 0: two ON spikes of 0.5 over 2 pixels x 2 steps; channel 1: one ON, one OFF
        assert_eq!(m.mean("a"), Some(vec![0.25, 0.0]));
        let y = Array3::from_shape_vec((2, 1, 2), vec![3.0, -1.0, -3.0, 0.5]).unwrap();
        m.add_value("b", &y, Some((&[1.0, 1.0], false)));
        m.add_value("c", &y, Some((&[1.0, 1.0], true)));
        m.add_value("d", &y, None);
        assert_eq!(m.mean("b"), Some(vec![0.5, 0.25]));
        assert_eq!(m.mean("c"), Some(vec![0.0, -0.25]));
        assert_eq!(m.mean("d"), Some(vec![1.0, -1.25]));
        assert_eq!(m.order(), ["a", "b", "c", "d"]);
        assert_eq!(m.mean("e"), None);
    }

    #[test]
    fn sites_past_a_horizon_are_silent_and_record_nothing() {
        let th = Thresholds(
            [("a", vec![1.0]), ("b", vec![1.0])]
                .map(|(k, v)| (k.to_string(), v))
                .into(),
        );
        let cur = || {
            Current::Step(crate::snn::StepMap {
                c: 1,
                h: 1,
                w: 1,
                layout: Layout::Chw,
                data: vec![0.6],
            })
        };
        let events = |s: Signal| match s {
            Signal::Step(s) => s.on.len() + s.off.len(),
            _ => usize::MAX,
        };
        for (horizon, b_fires) in [(Some(vec!["a".to_string()]), 0), (None, 1)] {
            let mut p = horizon.as_deref().map_or_else(Probe::new, Probe::up_to);
            let mut r = Runner::new(Mode::snn(4), &th, 0.5, Quantisation::default())
                .unwrap()
                .with_probe(&mut p);
            r.begin_step(0);
            // 0.5 + 0.6 crosses the threshold: one spike at `a`, and at `b` only within the horizon
            assert_eq!(events(r.fire("a", cur(), Act::Relu).unwrap()), 1);
            assert_eq!(events(r.fire("b", cur(), Act::Relu).unwrap()), b_fires);
            // only the sites that stepped are counted and recorded
            let stepped: &[&str] = if b_fires == 0 { &["a"] } else { &["a", "b"] };
            let ops: Vec<&str> = r.ops.layers.iter().map(|l| l.name.as_str()).collect();
            assert_eq!(ops, stepped);
            drop(r);
            assert_eq!(p.means.order(), stepped);
        }
    }

    /// Two spiking convs in a chain (`x -> conv1 -> a -> conv2 -> b`) on an analog input.
    fn chain() -> (Conv2d, Conv2d, Array3<f32>, Thresholds) {
        let wave = |i: usize, k: f32| (i as f32 * k).sin() * 0.6;
        let w1 = Array4::from_shape_fn((4, 3, 3, 3), |(o, i, y, x)| {
            wave(o * 27 + i * 9 + y * 3 + x, 1.7)
        });
        let w2 = Array4::from_shape_fn((3, 4, 3, 3), |(o, i, y, x)| {
            wave(o * 36 + i * 9 + y * 3 + x, 2.3)
        });
        let c1 = Conv2d::new(
            w1,
            Some(Array1::from(vec![0.1, -0.2, 0.3, 0.0])),
            1,
            1,
            1,
            1,
        )
        .unwrap();
        let c2 = Conv2d::new(w2, Some(Array1::from(vec![0.2, 0.1, -0.1])), 1, 1, 1, 1).unwrap();
        let x = Array3::from_shape_fn((3, 8, 8), |(c, y, x)| wave(c * 64 + y * 8 + x, 0.9).abs());
        let th = Thresholds(
            [("a", vec![1.5, 1.0, 2.0, 1.2]), ("b", vec![1.0, 1.5, 0.8])]
                .map(|(k, v)| (k.to_string(), v))
                .into(),
        );
        (c1, c2, x, th)
    }

    fn run_chain(mode: Mode, corr: &Corrections, probe: &mut Probe) -> Result<()> {
        let (c1, c2, x, th) = chain();
        let mut r = Runner::new(mode, &th, 0.5, Quantisation::default())?
            .with_neuron(NeuronModel::Memory)
            .with_corrections(corr)
            .with_probe(probe);
        r.run_clock(|r| {
            let i1 = r.conv("conv1", &Signal::Analog(x.clone()), &c1)?;
            let a = r.fire("a", i1, Act::Relu)?;
            let i2 = r.conv("conv2", &a, &c2)?;
            r.fire("b", i2, Act::Relu)
        })?;
        Ok(())
    }

    #[test]
    fn calibration_cancels_the_mean_error_of_each_site() {
        let (.., th) = chain();
        let none = Corrections::default();
        let mut targets = Probe::new();
        run_chain(Mode::Ann, &none, &mut targets).unwrap();
        let mut corr = Corrections::default();
        let mut horizons = Vec::new();
        let report = calibrate_bias(
            &targets.means,
            &th,
            &mut corr,
            2,
            |c, h| {
                horizons.push(h.map(|h| h.len()));
                let mut p = h.map_or_else(Probe::new, Probe::up_to);
                run_chain(Mode::snn(4), c, &mut p)?;
                Ok(p.means)
            },
            |_| {},
        )
        .unwrap();
        // a whole pass, the horizons 1, 2, 2 (the last site's second correction), a whole pass
        assert_eq!(horizons, [None, Some(1), Some(2), Some(2), None]);
        assert_eq!((report.sites, report.passes), (2, 5));
        assert!(
            report.error_before > 0.02 && report.error_after < 0.3 * report.error_before,
            "{report:?}"
        );
        for (site, b) in &corr.bias {
            let t = th.get(site).unwrap();
            assert!(b.iter().zip(t).all(|(b, t)| b.abs() <= *t), "{site}: {b:?}");
            assert!(b.iter().any(|b| *b != 0.0), "{site}: {b:?}");
        }
        // nothing to calibrate is an error
        assert!(calibrate_bias(
            &SiteMeans::default(),
            &th,
            &mut corr,
            2,
            |_, _| Ok(SiteMeans::default()),
            |_| {}
        )
        .is_err());
        println!("{report:?}");
    }
}
