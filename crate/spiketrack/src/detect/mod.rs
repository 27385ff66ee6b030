//! The spiking object detector: FastestDet ([`crate::model::fastestdet`]) on whole frames, as an ANN
//! or an SNN through the same runner as the tracker, with the author's preprocessing and decoding.
//!
//! * **Preprocessing** ([`Detector::preprocess`]): the frame in BGR order, resized to
//!   `input_size x input_size` with OpenCV's INTER_AREA ([`resize::resize_area`]), divided by 255,
//!   CHW.
//! * **Decoding** at each cell `(h, w)` of the `G x G` output map (`G = input_size / 16`; channels: 0
//!   objectness after a sigmoid, 1..4 box, 5.. class probabilities after a softmax): `score =
//!   obj^0.6 max(cls)^0.4`, kept when `score > score_threshold`; centre `((w + tanh(c1)) / G, (h +
//!   tanh(c2)) / G)`, size `(sigmoid(c3), sigmoid(c4))`, relative to the frame's width and height;
//!   boxes in frame pixels, `[x, y, w, h]` top-left (not clipped to the frame, as the author's code);
//!   then per-class [`nms`] at `nms_iou`.
//! * **SNN**: time-stepped by default (the network runs once per step of the clock, the head's
//!   outputs are read out from its accumulated currents), thresholds per site and channel shipped
//!   in the weights (`snn.threshold.<site>`, calibrated by [`Detector::calibrate`]). A model
//!   trained with QCFS activations (`snn.qcfs_levels = L`) quantises its ANN with them, and its
//!   burst neurons count to `L`; a model without counts to `snn.burst_levels` (else `T`), or to
//!   a site's own `snn.site_levels` (the shipped file: 64 levels to stage 2, 24 after).

pub mod resize;

use crate::energy::{Energy, EnergyModel, OpCounts};
use crate::error::{Error, Result};
use crate::frame::{BBox, Frame};
use crate::model::config::SnnConfig;
use crate::model::fastestdet::{sigmoid, FastestDet, LinearDw};
use crate::model::Weights;
use crate::snn::{
    calibrate_bias, BiasReport, Calibration, Corrections, Mode, Normalisation, Probe, Runner,
    Schedule, SiteMeans, Thresholds,
};
use ndarray::Array3;

/// One detected object.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Detection {
    /// The box in frame pixels, `[x, y, w, h]` top-left.
    pub bbox: BBox,
    /// `obj^0.6 max(cls)^0.4`, in `[0, 1]`.
    pub score: f32,
    /// Class index (into [`DetectorConfig::class_names`]; 0 = person for COCO).
    pub class: usize,
}

/// Everything the JSON beside the detector's weights says.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Model name.
    pub name: String,
    /// Side of the square network input (352; a multiple of 32).
    pub input_size: usize,
    /// Detections keep `score > score_threshold` (0.65, the author's example).
    pub score_threshold: f32,
    /// Per-class NMS suppresses boxes with IoU `> nms_iou` to a better one (0.45).
    pub nms_iou: f32,
    /// Class names, in the order of the head's class channels.
    pub class_names: Vec<String>,
    /// Energy per operation.
    #[serde(default)]
    pub energy: EnergyModel,
    /// Spiking conversion (the tracker's settings: timesteps, schedule, neuron, v_init, ...).
    #[serde(default)]
    pub snn: SnnConfig,
    /// How the SNN carries the ShuffleNet blocks' linear depthwise values (default: composed).
    #[serde(default)]
    pub linear_dw: LinearDw,
    /// How the shipped thresholds were calibrated (free-form: frames, normalisation).
    #[serde(default)]
    pub calibration: serde_json::Value,
    /// Where the weights came from (free-form).
    #[serde(default)]
    pub provenance: serde_json::Value,
}

impl DetectorConfig {
    /// Parses the JSON and checks it ([`DetectorConfig::validate`]).
    pub fn from_json(json: &str) -> Result<DetectorConfig> {
        let c: DetectorConfig =
            serde_json::from_str(json).map_err(|e| Error::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// Checks sizes, thresholds and the SNN settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.input_size == 0 || self.input_size % 32 != 0 || self.input_size > 2048 {
            return bad(format!(
                "input_size {}: a multiple of 32 up to 2048",
                self.input_size
            ));
        }
        if !(0.0..=1.0).contains(&self.score_threshold) || !(0.0..=1.0).contains(&self.nms_iou) {
            return bad(format!(
                "score_threshold {} and nms_iou {} must be in [0, 1]",
                self.score_threshold, self.nms_iou
            ));
        }
        if self.class_names.is_empty() || self.class_names.len() > 4096 {
            return bad(format!("{} class names", self.class_names.len()));
        }
        self.snn.validate_levels()?;
        if !(0.0..=1.0).contains(&self.snn.v_init) {
            return bad(format!("snn.v_init {} not in [0, 1]", self.snn.v_init));
        }
        Mode::snn(self.snn.timesteps).validate()
    }

    /// The SNN mode the config names (its timesteps and schedule).
    pub fn snn_mode(&self) -> Mode {
        Mode::snn_on(self.snn.timesteps, self.snn.schedule)
    }
}

/// The detections of one frame and what they cost.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Detections {
    /// Above the score threshold, after NMS, best first.
    pub detections: Vec<Detection>,
    /// Operations and energy of the frame's pass.
    pub energy: Energy,
    /// Frame width.
    pub width: usize,
    /// Frame height.
    pub height: usize,
}

/// A loaded detector in one mode.
#[derive(Debug)]
pub struct Detector {
    config: DetectorConfig,
    net: FastestDet,
    thresholds: Thresholds,
    corrections: Corrections,
    mode: Mode,
}

impl Detector {
    /// Builds the detector from its config and safetensors bytes (the author's `state_dict` keys,
    /// plus `snn.threshold.*` for the SNN and optionally the time-stepped corrections `snn.bias.*`,
    /// `snn.potential.*`). Missing or misshapen tensors, corrupt bytes, and an SNN
    /// mode without thresholds are errors.
    pub fn load(cfg: DetectorConfig, weights: &[u8], mode: Mode) -> Result<Detector> {
        cfg.validate()?;
        mode.validate()?;
        let mut w = Weights::from_safetensors(weights)?;
        let thresholds = w.take_thresholds();
        let corrections = w.take_corrections();
        corrections.validate(&thresholds)?;
        let net = FastestDet::load(&mut w, cfg.class_names.len(), cfg.linear_dw)?;
        if (mode != Mode::Ann || cfg.snn.qcfs_levels.is_some()) && thresholds.is_empty() {
            return Err(Error::MissingThreshold(
                "(all sites: the detector's weights have no thresholds)".into(),
            ));
        }
        if !thresholds.is_empty() {
            cfg.snn.validate_site_names(&thresholds)?;
        }
        Ok(Detector {
            config: cfg,
            net,
            thresholds,
            corrections,
            mode,
        })
    }

    /// [`Detector::load`] with the config as JSON.
    pub fn from_json(json: &str, weights: &[u8], mode: Mode) -> Result<Detector> {
        Detector::load(DetectorConfig::from_json(json)?, weights, mode)
    }

    /// The mode it runs in.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Its configuration.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// The SNN thresholds (empty when the weights shipped none).
    pub fn thresholds(&self) -> &Thresholds {
        &self.thresholds
    }

    /// Replaces the SNN thresholds (e.g. with [`Detector::calibrate`]'s).
    pub fn set_thresholds(&mut self, th: Thresholds) {
        self.thresholds = th;
    }

    /// The index of class `name`.
    pub fn class_index(&self, name: &str) -> Option<usize> {
        self.config.class_names.iter().position(|c| c == name)
    }

    /// The name of class `class`.
    pub fn class_name(&self, class: usize) -> Option<&str> {
        self.config.class_names.get(class).map(|s| s.as_str())
    }

    /// The network input of a frame: BGR, INTER_AREA to `input_size` square, / 255, `[3, S, S]`.
    pub fn preprocess(&self, frame: &Frame<'_>) -> Result<Array3<f32>> {
        preprocess(frame, self.config.input_size)
    }

    fn runner(&self) -> Result<Runner<'_>> {
        self.runner_with(self.mode, &self.corrections)
    }

    fn runner_with<'a>(&'a self, mode: Mode, corrections: &'a Corrections) -> Result<Runner<'a>> {
        Ok(self
            .config
            .snn
            .runner(mode, &self.thresholds)?
            .with_corrections(corrections))
    }

    /// Bias calibration of the time-stepped schedule on preprocessed `inputs`
    /// ([`crate::snn::calibrate`], Li et al. 2021): the ANN's outputs at every firing site, clipped
    /// to its thresholds, are the targets; the fitted biases replace the detector's (its potential
    /// corrections are kept); each site is corrected `iters` times. Needs the
    /// time-stepped schedule; the ANN and the layerwise schedule never read the biases.
    pub fn calibrate_bias(
        &mut self,
        inputs: &[Array3<f32>],
        iters: usize,
        log: impl FnMut(&str),
    ) -> Result<BiasReport> {
        if self.mode.schedule() != Some(Schedule::TimeStepped) {
            return Err(Error::Config(format!(
                "bias calibration runs the time-stepped schedule, not {}",
                self.mode.label()
            )));
        }
        if inputs.is_empty() {
            return Err(Error::Config("bias calibration: no inputs".into()));
        }
        let none = Corrections::default();
        let mut targets = Probe::new();
        for x in inputs {
            self.pass(
                x,
                &mut self.runner_with(Mode::Ann, &none)?.with_probe(&mut targets),
            )?;
        }
        let mut fitted = Corrections {
            gain: self.corrections.gain.clone(),
            bias: Default::default(),
            potential: self.corrections.potential.clone(),
        };
        let measure = |c: &Corrections, horizon: Option<&[String]>| -> Result<SiteMeans> {
            let mut probe = horizon.map_or_else(Probe::new, Probe::up_to);
            for x in inputs {
                self.pass(
                    x,
                    &mut self.runner_with(self.mode, c)?.with_probe(&mut probe),
                )?;
            }
            Ok(probe.means)
        };
        let report = calibrate_bias(
            &targets.means,
            &self.thresholds,
            &mut fitted,
            iters,
            measure,
            log,
        )?;
        self.corrections = fitted;
        Ok(report)
    }

    /// The time-stepped corrections it runs with (`snn.bias.*`, `snn.potential.*`).
    pub fn corrections(&self) -> &Corrections {
        &self.corrections
    }

    /// The raw `[5 + classes, S/16, S/16]` output map of a preprocessed input (`[3, S, S]`, BGR / 255):
    /// channel 0 after the sigmoid, 1..4 as they are, 5.. after the softmax (the author's ONNX output),
    /// and the pass's operation counts. On the clock: the readouts at the last step.
    pub fn forward(&mut self, input: &Array3<f32>) -> Result<(Array3<f32>, OpCounts)> {
        let s = self.config.input_size;
        if input.dim() != (3, s, s) {
            return Err(Error::Shape {
                op: "input",
                detail: format!("detector input {:?}, expected (3, {s}, {s})", input.dim()),
            });
        }
        let mut r = self.runner()?;
        let out = self.pass(input, &mut r)?;
        Ok((out, r.ops))
    }

    /// The network on `r` (every step of its clock): its output map at the last step.
    fn pass(&self, input: &Array3<f32>, r: &mut Runner<'_>) -> Result<Array3<f32>> {
        r.run_clock(|r| self.net.forward(input, r))
    }

    /// All classes above the config's score threshold, after NMS, boxes in frame pixels.
    pub fn detect(&mut self, frame: &Frame<'_>) -> Result<Detections> {
        let input = self.preprocess(frame)?;
        let (map, ops) = self.forward(&input)?;
        let dets = decode(
            &map,
            frame.width(),
            frame.height(),
            self.config.score_threshold,
        )?;
        Ok(Detections {
            detections: nms(dets, self.config.nms_iou),
            energy: Energy::from_ops(ops, &self.config.energy),
            width: frame.width(),
            height: frame.height(),
        })
    }

    /// Data-based normalisation: runs the ANN over preprocessed `inputs`, records every firing site
    /// (the tracker's [`Calibration`]) and returns the thresholds `norm` gives. A channel that never
    /// activated gets [`crate::snn::convert::SILENT_THRESHOLD`] ([`Thresholds::for_shipping`]).
    pub fn calibrate(&self, inputs: &[Array3<f32>], norm: Normalisation) -> Result<Thresholds> {
        let mut cal = Calibration::new(norm);
        let empty = Thresholds::default();
        // a QCFS model's ANN needs its thresholds (its activations are quantised with them)
        let th = if self.config.snn.qcfs_levels.is_some() {
            &self.thresholds
        } else {
            &empty
        };
        for x in inputs {
            let mut r = self
                .config
                .snn
                .runner(Mode::Ann, th)?
                .with_calibration(&mut cal);
            self.net.forward(x, &mut r)?;
        }
        Ok(cal.thresholds(norm).for_shipping())
    }
}

/// [`Detector::preprocess`] for a given input side.
pub fn preprocess(frame: &Frame<'_>, size: usize) -> Result<Array3<f32>> {
    let (w, h) = (frame.width(), frame.height());
    crate::limits::check_frame_size(w, h)?;
    let mut bgr = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            bgr.extend_from_slice(&frame.bgr(x, y));
        }
    }
    let r = resize::resize_area(&bgr, w, h, size, size)?;
    let plane = size * size;
    let mut out = Array3::<f32>::zeros((3, size, size));
    if let Some(o) = out.as_slice_mut() {
        for (i, px) in r.chunks_exact(3).enumerate() {
            for k in 0..3 {
                o[k * plane + i] = px[k] as f32 / 255.0;
            }
        }
    }
    Ok(out)
}

/// The author's decoding of one output map (module doc), before NMS, best first.
pub fn decode(
    map: &Array3<f32>,
    width: usize,
    height: usize,
    threshold: f32,
) -> Result<Vec<Detection>> {
    let (c, gh, gw) = map.dim();
    if c < 6 || gh == 0 || gw == 0 {
        return Err(Error::Shape {
            op: "decode",
            detail: format!("output map {:?}", map.dim()),
        });
    }
    let mut dets = Vec::new();
    for h in 0..gh {
        for w in 0..gw {
            let (mut best, mut class) = (f32::NEG_INFINITY, 0);
            for k in 5..c {
                if map[[k, h, w]] > best {
                    best = map[[k, h, w]];
                    class = k - 5;
                }
            }
            let score = map[[0, h, w]].max(0.0).powf(0.6) * best.max(0.0).powf(0.4);
            if score.is_nan() || score <= threshold {
                continue;
            }
            let cx = (w as f32 + map[[1, h, w]].tanh()) / gw as f32;
            let cy = (h as f32 + map[[2, h, w]].tanh()) / gh as f32;
            let (bw, bh) = (sigmoid(map[[3, h, w]]), sigmoid(map[[4, h, w]]));
            let (fw, fh) = (width as f64, height as f64);
            dets.push(Detection {
                bbox: BBox::new(
                    (cx - 0.5 * bw) as f64 * fw,
                    (cy - 0.5 * bh) as f64 * fh,
                    bw as f64 * fw,
                    bh as f64 * fh,
                ),
                score,
                class,
            });
        }
    }
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(dets)
}

/// Greedy non-maximum suppression per class: detections in order of decreasing score (ties keep
/// their order), each kept unless a kept detection of the same class overlaps it with IoU `> iou`
/// ([`BBox::iou`]). Returns the kept ones, best first.
///
/// ```
/// use spiketrack::{BBox, detect::{nms, Detection}};
/// let d = |x: f64, score: f32, class: usize| Detection { bbox: BBox::new(x, 0.0, 10.0, 10.0), score, class };
/// let kept = nms(vec![d(0.0, 0.8, 0), d(1.0, 0.9, 0), d(1.0, 0.7, 1), d(50.0, 0.6, 0)], 0.45);
/// assert_eq!(kept.iter().map(|k| k.score).collect::<Vec<_>>(), vec![0.9, 0.7, 0.6]);
/// ```
pub fn nms(mut dets: Vec<Detection>, iou: f32) -> Vec<Detection> {
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Detection> = Vec::new();
    for d in dets {
        if kept
            .iter()
            .all(|k| k.class != d.class || k.bbox.iou(&d.bbox) <= iou as f64)
        {
            kept.push(d);
        }
    }
    kept
}
