//! The Siamese network: backbone + neck on the template once, on the search crop per frame, then the
//! RPN head. Runs in ANN or SNN mode through the same code.

use crate::energy::OpCounts;
use crate::error::{Error, Result};
use crate::model::fusion::Fusion;
use crate::model::head::{Head, HeadKernels};
use crate::model::neck::Neck;
use crate::model::{load_backbone, Backbone, ModelConfig, Weights};
use crate::snn::{
    calibrate_bias, BiasReport, Calibration, Corrections, Mode, Normalisation, Probe, Runner,
    Schedule, Signal, SiteMeans, Thresholds,
};
use ndarray::Array3;
use std::collections::HashSet;

/// A loaded SiamRPN model.
#[derive(Debug)]
pub struct SiamRpn {
    /// Its configuration.
    pub config: ModelConfig,
    fusion: Option<Fusion>,
    backbone: Box<dyn Backbone>,
    neck: Option<Neck>,
    head: Head,
    /// SNN thresholds (shipped with the weights, or calibrated).
    pub thresholds: Thresholds,
    /// The time-stepped schedule's bias and potential corrections (`snn.bias.*`, `snn.potential.*`;
    /// empty when the weights ship none).
    pub corrections: Corrections,
}

/// What the template branch leaves for the search branch: the head's template kernels.
#[derive(Debug, Clone)]
pub struct TemplateFeatures {
    kernels: HeadKernels,
    /// The mode the kernels were computed in.
    pub mode: Mode,
    /// Operations of the template pass (spent once, at init).
    pub ops: OpCounts,
}

/// The parts of a search pass, for the caller's stage timings ([`SiamRpn::track_with`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// Backbone and neck.
    Backbone,
    /// The head (correlation, towers, predictions).
    Head,
}

/// Raw network outputs of one search crop.
#[derive(Debug, Clone)]
pub struct HeadOutput {
    /// Classification map `[2A, S, S]` (channels `0..A` background, `A..2A` foreground; `A = 1`
    /// for an anchor-free head).
    pub cls: Array3<f32>,
    /// Regression map `[4A, S, S]`: `dx, dy, dw, dh` blocks of `A` channels for anchors, or the
    /// distances `l, t, r, b` to the box sides for an anchor-free head.
    pub loc: Array3<f32>,
    /// Operations of this pass.
    pub ops: OpCounts,
}

impl SiamRpn {
    /// Builds the model from its config and safetensors bytes. Every tensor the architecture needs
    /// must be present with the right shape; thresholds (`snn.threshold.*`) are optional.
    pub fn load(config: ModelConfig, safetensors: &[u8]) -> Result<Self> {
        config.validate()?;
        let mut w = Weights::from_safetensors(safetensors)?;
        Self::from_weights(config, &mut w)
    }

    /// Builds the model from already parsed weights (taking the tensors it uses).
    pub fn from_weights(config: ModelConfig, w: &mut Weights) -> Result<Self> {
        config.validate()?;
        let thresholds = w.take_thresholds();
        let corrections = w.take_corrections();
        corrections.validate(&thresholds)?;
        let fusion = config
            .architecture
            .fusion
            .as_ref()
            .map(|f| Fusion::load(f, w))
            .transpose()?;
        let backbone = load_backbone(&config.architecture.backbone, w)?;
        let neck = config
            .architecture
            .neck
            .as_ref()
            .map(|n| Neck::load(n, w))
            .transpose()?;
        if let Some(n) = &config.architecture.neck {
            if backbone.out_channels() != n.in_channels {
                return Err(Error::Config(format!(
                    "backbone gives {:?} channels, neck takes {:?}",
                    backbone.out_channels(),
                    n.in_channels
                )));
            }
        }
        let head = Head::load(&config.architecture.head, w)?;
        if config.snn.qcfs_levels.is_some() && thresholds.is_empty() {
            return Err(Error::Config(
                "a QCFS model must ship its thresholds (snn.threshold.*)".into(),
            ));
        }
        config.snn.validate_site_names(&thresholds)?;
        Ok(SiamRpn {
            config,
            fusion,
            backbone,
            neck,
            head,
            thresholds,
            corrections,
        })
    }

    /// The RGB-DVS fusion module, when the model has one.
    pub fn fusion(&self) -> Option<&Fusion> {
        self.fusion.as_ref()
    }

    /// A runner for this model's thresholds and conversion settings.
    pub fn runner(&self, mode: Mode) -> Result<Runner<'_>> {
        self.runner_with(mode, &self.corrections)
    }

    fn runner_with<'a>(&'a self, mode: Mode, corrections: &'a Corrections) -> Result<Runner<'a>> {
        if let Mode::Snn { .. } = mode {
            if self.thresholds.is_empty() {
                return Err(Error::MissingThreshold(
                    "(all sites: the model has no thresholds)".into(),
                ));
            }
        }
        Ok(self
            .config
            .snn
            .runner(mode, &self.thresholds)?
            .with_corrections(corrections))
    }

    /// Backbone and neck features of a crop.
    pub fn features(&self, crop: &Array3<f32>, r: &mut Runner<'_>) -> Result<Vec<Signal>> {
        if crop.dim().0 != 3 {
            return Err(Error::Shape {
                op: "input",
                detail: format!("crop has {} channels, expected 3", crop.dim().0),
            });
        }
        let f = self.backbone.forward(Signal::Analog(crop.clone()), r)?;
        match &self.neck {
            Some(n) => n.forward(f, r),
            None => Ok(f),
        }
    }

    /// Runs the template branch (once per target). On the time-stepped clock this is a pass of its
    /// own over the `T` steps; the head's template kernels are read out at its last step.
    pub fn template(&self, z: &Array3<f32>, mode: Mode) -> Result<TemplateFeatures> {
        let mut r = self.runner(mode)?;
        let kernels = self.template_pass(z, &mut r)?;
        Ok(TemplateFeatures {
            kernels,
            mode,
            ops: r.ops,
        })
    }

    /// The template pass on `r` (every step of its clock): the head's template kernels.
    fn template_pass(&self, z: &Array3<f32>, r: &mut Runner<'_>) -> Result<HeadKernels> {
        r.run_clock(|r| {
            let zf = self.features(z, r)?;
            self.head.kernels(&zf, r)
        })
    }

    /// The search pass on `r` (every step of its clock), calling `mark` as each part starts: the
    /// head's outputs at the last step.
    fn search_pass(
        &self,
        kernels: &HeadKernels,
        x: &Array3<f32>,
        r: &mut Runner<'_>,
        mut mark: impl FnMut(Part),
    ) -> Result<(Array3<f32>, Array3<f32>)> {
        r.run_clock(|r| {
            mark(Part::Backbone);
            let xf = self.features(x, r)?;
            mark(Part::Head);
            self.head.forward(kernels, &xf, r)
        })
    }

    /// Runs the search branch and the head (per frame).
    pub fn track(&self, t: &TemplateFeatures, x: &Array3<f32>, mode: Mode) -> Result<HeadOutput> {
        self.track_with(t, x, mode, |_| {})
    }

    /// [`SiamRpn::track`], calling `mark` as each part of the pass starts (on the time-stepped
    /// clock: at every step; the tracker times the two parts with it). The outputs are the head's
    /// readouts at the last step.
    pub fn track_with(
        &self,
        t: &TemplateFeatures,
        x: &Array3<f32>,
        mode: Mode,
        mark: impl FnMut(Part),
    ) -> Result<HeadOutput> {
        let mut r = self.runner(mode)?;
        let (cls, loc) = self.search_pass(&t.kernels, x, &mut r, mark)?;
        Ok(HeadOutput {
            cls,
            loc,
            ops: r.ops,
        })
    }

    /// Data-based normalisation: runs the ANN over calibration `(template, search)` crop pairs,
    /// records every activation site and returns the thresholds `norm` gives.
    pub fn calibrate(
        &self,
        pairs: &[(Array3<f32>, Array3<f32>)],
        norm: Normalisation,
    ) -> Result<Thresholds> {
        let mut cal = Calibration::new(norm);
        let empty = Thresholds::default();
        let th = if self.config.snn.qcfs_levels.is_some() {
            &self.thresholds
        } else {
            &empty
        };
        for (z, x) in pairs {
            let mut r = self
                .config
                .snn
                .runner(Mode::Ann, th)?
                .with_calibration(&mut cal);
            let zf = self.features(z, &mut r)?;
            let kernels = self.head.kernels(&zf, &mut r)?;
            let xf = self.features(x, &mut r)?;
            self.head.forward(&kernels, &xf, &mut r)?;
        }
        Ok(cal.thresholds(norm))
    }

    /// Bias calibration of the time-stepped schedule in `mode` on `(template, search)` crop pairs
    /// ([`crate::snn::calibrate`], Li et al. 2021): the ANN's outputs at every firing site, clipped to
    /// its thresholds (QCFS already is), are the targets; the template-only sites (those the search
    /// pass never reaches, e.g. the head's template-kernel layers) are fitted on the template pass
    /// and come first, every other site on the search pass, whose template kernels are recomputed
    /// with the current biases at every pass (so the backbone's biases, fitted on search crops, also
    /// drive the template pass). The fitted biases replace the model's (its potential corrections
    /// are kept); each site is corrected `iters` times.
    pub fn calibrate_bias(
        &mut self,
        pairs: &[(Array3<f32>, Array3<f32>)],
        mode: Mode,
        iters: usize,
        log: impl FnMut(&str),
    ) -> Result<BiasReport> {
        if mode.schedule() != Some(Schedule::TimeStepped) {
            return Err(Error::Config(format!(
                "bias calibration runs the time-stepped schedule, not {}",
                mode.label()
            )));
        }
        if pairs.is_empty() {
            return Err(Error::Config("bias calibration: no crop pairs".into()));
        }
        let none = Corrections::default();
        let (mut tz, mut tx) = (Probe::new(), Probe::new());
        for (z, x) in pairs {
            let kernels = self.template_pass(
                z,
                &mut self.runner_with(Mode::Ann, &none)?.with_probe(&mut tz),
            )?;
            let mut r = self.runner_with(Mode::Ann, &none)?.with_probe(&mut tx);
            self.search_pass(&kernels, x, &mut r, |_| {})?;
        }
        let searched: HashSet<String> = tx.means.order().iter().cloned().collect();
        let template_only = |s: &str| !searched.contains(s);
        let targets = SiteMeans::joined(&tz.means, &template_only, &tx.means);
        let mut fitted = Corrections {
            gain: self.corrections.gain.clone(),
            bias: Default::default(),
            potential: self.corrections.potential.clone(),
        };
        let measure = |c: &Corrections, horizon: Option<&[String]>| -> Result<SiteMeans> {
            let (mut pz, mut px) = (Probe::new(), horizon.map_or_else(Probe::new, Probe::up_to));
            for (z, x) in pairs {
                let kernels =
                    self.template_pass(z, &mut self.runner_with(mode, c)?.with_probe(&mut pz))?;
                let mut r = self.runner_with(mode, c)?.with_probe(&mut px);
                self.search_pass(&kernels, x, &mut r, |_| {})?;
            }
            Ok(SiteMeans::joined(&pz.means, &template_only, &px.means))
        };
        let report = calibrate_bias(&targets, &self.thresholds, &mut fitted, iters, measure, log)?;
        self.corrections = fitted;
        Ok(report)
    }
}
