//! Typed, validated model configuration: architecture, tracker hyper-parameters, SNN conversion.
//! Read from the JSON beside the weights; pysot's published settings are named presets.

use crate::energy::EnergyModel;
use crate::error::{Error, Result};
use crate::limits::{
    self, MAX_ANCHORS, MAX_BLOCKS_PER_STAGE, MAX_CHANNELS, MAX_QCFS_LEVELS, MAX_SCORE_SIZE,
    MAX_TIMESTEPS, MAX_TOWER_CONVS,
};
use crate::model::fusion::FusionConfig;
use crate::motion::MotionConfig;
use crate::snn::Normalisation;

/// The backbone and its parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum BackboneConfig {
    /// pysot's `AlexNetLegacy` (`alexnetlegacy`): channels `[96, 256, 384, 384, 256] * width_mult`.
    AlexnetLegacy {
        /// Channel multiplier.
        #[serde(default = "one")]
        width_mult: f64,
    },
    /// pysot's atrous ResNet-50 (`resnet_atrous.resnet50`), stride 8, layers 3/4 dilated.
    Resnet50 {
        /// Which of `[conv1, layer1, layer2, layer3, layer4]` to output (pysot `used_layers`).
        used_layers: Vec<usize>,
        /// Bottlenecks per stage (pysot: `[3, 4, 6, 3]`; smaller for test models).
        #[serde(default = "r50_blocks")]
        blocks: [usize; 4],
        /// Stem width (pysot: 64); stage widths are `w, 2w, 4w, 8w` with expansion 4.
        #[serde(default = "r50_width")]
        base_width: usize,
    },
    /// pysot's dilated MobileNetV2 (`mobile_v2.mobilenetv2`).
    MobilenetV2 {
        /// Channel multiplier (pysot: 1.4).
        width_mult: f64,
        /// Which of `layer0..layer7` to output (pysot: `[3, 5, 7]`).
        used_layers: Vec<usize>,
    },
    /// MobileNetV3-small `features.0..8` in NanoTrack v2's layout with ReLU/QCFS and no SE
    /// (`mobilenet_v3.rs`): stride 16, 48 channels out. The default model's backbone.
    MobilenetV3Small {
        /// Each block's (linear) output fires as ON/OFF pairs of IF populations
        /// ([`crate::snn::Runner::fire_on_off`]), so every expansion conv takes spikes.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        on_off: bool,
    },
}

fn one() -> f64 {
    1.0
}
fn r50_blocks() -> [usize; 4] {
    [3, 4, 6, 3]
}
fn r50_width() -> usize {
    64
}
fn centre() -> usize {
    7
}

/// pysot's `AdjustAllLayer`: a 1x1 conv + BN per used feature, and the centre crop of template maps.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NeckConfig {
    /// Input channels per used feature.
    pub in_channels: Vec<usize>,
    /// Output channels per used feature.
    pub out_channels: Vec<usize>,
    /// Side of the kept centre of maps narrower than 20 (pysot: 7).
    #[serde(default = "centre")]
    pub center_size: usize,
    /// Whether maps narrower than 20 are cropped (pysot: yes). A stride-16 backbone's search map
    /// (16 wide at 255) is narrower than 20 too, so its neck sets this to false.
    #[serde(default = "yes")]
    pub crop: bool,
}

fn yes() -> bool {
    true
}

/// The RPN head.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum HeadConfig {
    /// One `DepthwiseRPN` (cls and loc `DepthwiseXCorr`s).
    DepthwiseRpn {
        /// Anchors per position.
        anchor_num: usize,
        /// Feature channels in.
        in_channels: usize,
        /// Hidden channels.
        out_channels: usize,
    },
    /// pysot's `MultiRPN`: one `DepthwiseRPN` per feature (`rpn2, rpn3, ...`), averaged.
    MultiRpn {
        /// Anchors per position.
        anchor_num: usize,
        /// Channels of each feature.
        in_channels: Vec<usize>,
        /// Softmax-weighted average with learned weights instead of a plain mean.
        weighted: bool,
    },
    /// NanoTrack v2's anchor-free head (`model::ban`): one box per score-map point, regressed as
    /// distances to its sides. The tracker reads only `anchor.stride` for it.
    PixelwiseBan {
        /// Channels of the backbone (or neck) feature.
        in_channels: usize,
        /// Template cells `hz wz` (64 for 8x8 template features): the correlation's channels.
        cells: usize,
        /// Tower width.
        hidden: usize,
        /// Tower blocks (dw3x3, pw1x1 + BN, ReLU6).
        num_convs: usize,
        /// ON/OFF pairs ([`crate::snn::Runner::fire_on_off`]) at the head's linear values: after
        /// `conv_kernel`, `conv_search` and each tower depthwise conv.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        on_off: bool,
    },
}

impl HeadConfig {
    /// Whether the head predicts one box per point (no anchors).
    pub fn anchor_free(&self) -> bool {
        matches!(self, HeadConfig::PixelwiseBan { .. })
    }

    /// Anchors per position (1 for an anchor-free head: one box per point).
    pub fn anchor_num(&self) -> usize {
        match self {
            HeadConfig::DepthwiseRpn { anchor_num, .. }
            | HeadConfig::MultiRpn { anchor_num, .. } => *anchor_num,
            HeadConfig::PixelwiseBan { .. } => 1,
        }
    }
}

/// The network.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    /// Backbone.
    pub backbone: BackboneConfig,
    /// Adjust layers (absent for AlexNet).
    #[serde(default)]
    pub neck: Option<NeckConfig>,
    /// RPN head.
    pub head: HeadConfig,
    /// The RGB-DVS fusion module in front of the backbone (absent: RGB only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fusion: Option<FusionConfig>,
}

/// pysot's anchor settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorConfig {
    /// Total stride of the score map in crop pixels (8).
    pub stride: usize,
    /// Aspect ratios h/w (`[0.33, 0.5, 1, 2, 3]`); empty for an anchor-free head.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ratios: Vec<f64>,
    /// Scales (`[8]`); empty for an anchor-free head.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scales: Vec<f64>,
}

/// pysot's `cfg.TRACK` hyper-parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// Scale/ratio change penalty `k`.
    pub penalty_k: f64,
    /// Weight of the cosine window.
    pub window_influence: f64,
    /// Size learning rate.
    pub lr: f64,
    /// Context around the target (0.5).
    #[serde(default = "half")]
    pub context_amount: f64,
    /// Template crop side (127).
    pub exemplar_size: usize,
    /// Search crop side (255, 287 for AlexNet).
    pub instance_size: usize,
    /// Extra score-map cells (8 for the stride-8 backbones with padding, 0 for AlexNet).
    pub base_size: usize,
    /// Anchors.
    pub anchor: AnchorConfig,
    /// Energy per operation.
    #[serde(default)]
    pub energy: EnergyModel,
}

fn half() -> f64 {
    0.5
}

impl TrackerConfig {
    /// `(instance - exemplar) / stride + 1 + base_size`.
    pub fn score_size(&self) -> usize {
        (self.instance_size.saturating_sub(self.exemplar_size)) / self.anchor.stride.max(1)
            + 1
            + self.base_size
    }
}

/// ANN-to-SNN conversion settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SnnConfig {
    /// Default simulation length `T`.
    pub timesteps: u32,
    /// How thresholds are calibrated when the weights ship none.
    #[serde(default)]
    pub normalisation: Normalisation,
    /// Initial membrane as a fraction of the threshold.
    #[serde(default = "half_f32")]
    pub v_init: f32,
    /// QCFS levels `L` when the model was trained with QCFS activations (thresholds then ship with it).
    #[serde(default)]
    pub qcfs_levels: Option<u32>,
    /// Firing sites with their own levels. In a QCFS model (the rest have `qcfs_levels`) the ANN
    /// quantises such a site at its levels, and burst neurons on the clock count up to them; in a
    /// model without QCFS activations (the rest have `burst_levels`) only the burst neurons do, the
    /// ANN stays float. (The layerwise schedule and one-event-a-step neurons fire up to `T`.)
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub site_levels: std::collections::BTreeMap<String, u32>,
    /// The levels `L` burst neurons count to in a model without QCFS activations (absent: `T`).
    /// A spike is then `theta T / L` and a pass ends at each site's count `clamp(floor(v_init +
    /// sum I / (theta T / L)), 0, L)`: the ANN quantised to `L` levels of its thresholds, the
    /// layerwise schedule's counts at `T = L`, on `T` steps. Other neurons ignore it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub burst_levels: Option<u32>,
    /// The schedule the SNN runs on by default (`time_stepped` unless the model says otherwise).
    #[serde(default)]
    pub schedule: crate::snn::Schedule,
    /// The firing sites' neurons on the time-stepped clock (`if` unless the model says `memory`).
    #[serde(default)]
    pub neuron: crate::snn::NeuronModel,
    /// The first step of the time-stepped clock the readouts average (0: all of them); a burn-in that
    /// leaves the network's first transient out of the head's outputs. Below `timesteps`.
    #[serde(default)]
    pub readout_from: u32,
}

impl SnnConfig {
    /// Checks that every site `site_levels` names is a firing site (one with thresholds), so that a
    /// misspelt site is an error and not a setting silently ignored.
    pub fn validate_site_names(&self, thresholds: &crate::snn::Thresholds) -> Result<()> {
        match self
            .site_levels
            .keys()
            .find(|s| !thresholds.0.contains_key(*s))
        {
            Some(site) => Err(Error::Config(format!(
                "snn.site_levels names {site}, which is not a firing site of the model"
            ))),
            None => Ok(()),
        }
    }

    /// A runner for `mode` with `thresholds` and these settings: `v_init`, the QCFS quantisation
    /// (`qcfs_levels`, `site_levels`), the neurons, the burst levels and the readouts' first step.
    /// The one place a model (the tracker, the detector) turns its SNN settings into a
    /// [`crate::snn::Runner`].
    pub fn runner<'a>(
        &'a self,
        mode: crate::snn::Mode,
        thresholds: &'a crate::snn::Thresholds,
    ) -> Result<crate::snn::Runner<'a>> {
        let quant = crate::snn::run::Quantisation {
            qcfs_levels: self.qcfs_levels,
        };
        Ok(
            crate::snn::Runner::new(mode, thresholds, self.v_init, quant)?
                .with_neuron(self.neuron)
                .with_readout_from(self.readout_from)
                .with_site_levels(&self.site_levels)
                .with_burst_levels(self.burst_levels),
        )
    }

    /// Checks the levels: `qcfs_levels`, `site_levels` (only with `qcfs_levels` or `burst_levels`) and
    /// `burst_levels` (only without: a QCFS model's burst neurons count to its QCFS levels), each in
    /// `1..=`[`MAX_QCFS_LEVELS`].
    pub fn validate_levels(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        // `what` names the limit; `field` the setting a 0 is reported at
        let check = |what: &'static str, field: &str, l: u32| -> Result<()> {
            if l == 0 {
                return bad(format!("{field} = 0 must be >= 1"));
            }
            limits::check_count(what, l as usize, MAX_QCFS_LEVELS as usize)
        };
        if let Some(l) = self.qcfs_levels {
            check("snn.qcfs_levels", "snn.qcfs_levels", l)?;
        }
        if !self.site_levels.is_empty() && self.qcfs_levels.is_none() && self.burst_levels.is_none()
        {
            return bad(
                "snn.site_levels needs snn.qcfs_levels (a QCFS model) or snn.burst_levels".into(),
            );
        }
        for (site, &l) in &self.site_levels {
            check("snn.site_levels", &format!("snn.site_levels.{site}"), l)?;
        }
        if let Some(l) = self.burst_levels {
            if self.qcfs_levels.is_some() {
                return bad(
                    "snn.burst_levels and snn.qcfs_levels: a QCFS model's burst neurons count to its QCFS levels"
                        .into(),
                );
            }
            check("snn.burst_levels", "snn.burst_levels", l)?;
        }
        Ok(())
    }
}

fn half_f32() -> f32 {
    0.5
}

impl Default for SnnConfig {
    fn default() -> Self {
        SnnConfig {
            timesteps: 64,
            normalisation: Normalisation::default(),
            v_init: 0.5,
            qcfs_levels: None,
            site_levels: Default::default(),
            burst_levels: None,
            schedule: crate::snn::Schedule::default(),
            neuron: crate::snn::NeuronModel::default(),
            readout_from: 0,
        }
    }
}

/// Everything the JSON beside a model's weights says.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Model name.
    pub name: String,
    /// Network.
    pub architecture: Architecture,
    /// Tracker hyper-parameters.
    pub tracker: TrackerConfig,
    /// Spiking conversion.
    #[serde(default)]
    pub snn: SnnConfig,
    /// The motion source feeding the fusion module (used only with `architecture.fusion`;
    /// absent: Algorithm 1 with the default thresholds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<MotionConfig>,
    /// Where the weights came from (free-form: data, teacher, licence, commit, script).
    #[serde(default)]
    pub provenance: serde_json::Value,
}

fn pysot_anchor() -> AnchorConfig {
    AnchorConfig {
        stride: 8,
        ratios: vec![0.33, 0.5, 1.0, 2.0, 3.0],
        scales: vec![8.0],
    }
}

fn track(
    penalty_k: f64,
    window_influence: f64,
    lr: f64,
    instance_size: usize,
    base_size: usize,
) -> TrackerConfig {
    TrackerConfig {
        penalty_k,
        window_influence,
        lr,
        context_amount: 0.5,
        exemplar_size: 127,
        instance_size,
        base_size,
        anchor: pysot_anchor(),
        energy: EnergyModel::FLOAT32,
    }
}

/// Names of the built-in presets.
pub const PRESETS: [&str; 5] = [
    "siamrpn_alex_dwxcorr",
    "siamrpn_r50_l234_dwxcorr",
    "siamrpn_r50_l234_dwxcorr_otb",
    "siamrpn_r50_l234_dwxcorr_paper",
    "siamrpn_mobilev2_l234_dwxcorr",
];

impl ModelConfig {
    /// pysot's published configuration `name` (`experiments/<name>/config.yaml`);
    /// `siamrpn_r50_l234_dwxcorr_paper` is the paper's Table I (r50 l234, unweighted MultiRPN, VOT hyper-parameters).
    ///
    /// ```
    /// use spiketrack::model::ModelConfig;
    /// let c = ModelConfig::preset("siamrpn_r50_l234_dwxcorr").unwrap();
    /// assert_eq!(c.tracker.score_size(), 25);
    /// assert_eq!(ModelConfig::preset("siamrpn_alex_dwxcorr").unwrap().tracker.score_size(), 21);
    /// assert!(ModelConfig::preset("nope").is_err());
    /// ```
    pub fn preset(name: &str) -> Result<ModelConfig> {
        let r50 = |weighted: bool| Architecture {
            backbone: BackboneConfig::Resnet50 {
                used_layers: vec![2, 3, 4],
                blocks: r50_blocks(),
                base_width: 64,
            },
            neck: Some(NeckConfig {
                in_channels: vec![512, 1024, 2048],
                out_channels: vec![256; 3],
                center_size: 7,
                crop: true,
            }),
            head: HeadConfig::MultiRpn {
                anchor_num: 5,
                in_channels: vec![256; 3],
                weighted,
            },
            fusion: None,
        };
        let (architecture, tracker) = match name {
            "siamrpn_alex_dwxcorr" => (
                Architecture {
                    backbone: BackboneConfig::AlexnetLegacy { width_mult: 1.0 },
                    neck: None,
                    head: HeadConfig::DepthwiseRpn {
                        anchor_num: 5,
                        in_channels: 256,
                        out_channels: 256,
                    },
                    fusion: None,
                },
                track(0.16, 0.40, 0.30, 287, 0),
            ),
            "siamrpn_r50_l234_dwxcorr" => (r50(true), track(0.05, 0.42, 0.38, 255, 8)),
            "siamrpn_r50_l234_dwxcorr_otb" => (r50(false), track(0.24, 0.5, 0.25, 255, 8)),
            "siamrpn_r50_l234_dwxcorr_paper" => (r50(false), track(0.05, 0.42, 0.38, 255, 8)),
            "siamrpn_mobilev2_l234_dwxcorr" => (
                Architecture {
                    backbone: BackboneConfig::MobilenetV2 {
                        width_mult: 1.4,
                        used_layers: vec![3, 5, 7],
                    },
                    neck: Some(NeckConfig {
                        in_channels: vec![44, 134, 448],
                        out_channels: vec![256; 3],
                        center_size: 7,
                        crop: true,
                    }),
                    head: HeadConfig::MultiRpn {
                        anchor_num: 5,
                        in_channels: vec![256; 3],
                        weighted: false,
                    },
                    fusion: None,
                },
                track(0.04, 0.4, 0.5, 255, 8),
            ),
            other => return Err(Error::UnknownArchitecture(other.to_string())),
        };
        let c = ModelConfig {
            name: name.to_string(),
            architecture,
            tracker,
            snn: SnnConfig::default(),
            motion: None,
            provenance: serde_json::json!({ "hyper_parameters": "pysot experiments config.yaml (STVIR/pysot)" }),
        };
        c.validate()?;
        Ok(c)
    }

    /// Parses and validates the JSON beside a model's weights.
    pub fn from_json(s: &str) -> Result<ModelConfig> {
        let c: ModelConfig = serde_json::from_str(s).map_err(|e| Error::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// Checks every count the architecture names against [`crate::limits`]: channels
    /// ([`MAX_CHANNELS`]), ResNet blocks per stage ([`MAX_BLOCKS_PER_STAGE`]), the neck's centre
    /// ([`MAX_SCORE_SIZE`]) and the number of used layers (the backbone's outputs), so an absurd
    /// JSON is refused by name before any size is computed from it.
    fn check_counts(&self) -> Result<()> {
        let ch = |what: &str, n: usize| limits::check_count(what, n, MAX_CHANNELS);
        let chs = |what: &str, v: &[usize]| v.iter().try_for_each(|&n| ch(what, n));
        match &self.architecture.backbone {
            BackboneConfig::Resnet50 {
                used_layers,
                blocks,
                base_width,
            } => {
                limits::check_count(
                    "architecture.backbone.used_layers (entries)",
                    used_layers.len(),
                    5,
                )?;
                for &b in blocks {
                    limits::check_count("architecture.backbone.blocks", b, MAX_BLOCKS_PER_STAGE)?;
                }
                // the widest stage is 8 base_width x 4 (expansion)
                ch(
                    "architecture.backbone.base_width x 32",
                    base_width.saturating_mul(32),
                )?;
            }
            BackboneConfig::MobilenetV2 { used_layers, .. } => {
                limits::check_count(
                    "architecture.backbone.used_layers (entries)",
                    used_layers.len(),
                    8,
                )?;
            }
            BackboneConfig::AlexnetLegacy { .. } | BackboneConfig::MobilenetV3Small { .. } => {}
        }
        if let Some(n) = &self.architecture.neck {
            chs("architecture.neck.in_channels", &n.in_channels)?;
            chs("architecture.neck.out_channels", &n.out_channels)?;
            limits::check_count(
                "architecture.neck.center_size",
                n.center_size,
                MAX_SCORE_SIZE,
            )?;
        }
        match &self.architecture.head {
            HeadConfig::DepthwiseRpn {
                in_channels,
                out_channels,
                ..
            } => {
                ch("architecture.head.in_channels", *in_channels)?;
                ch("architecture.head.out_channels", *out_channels)?;
            }
            HeadConfig::MultiRpn { in_channels, .. } => {
                chs("architecture.head.in_channels", in_channels)?;
            }
            HeadConfig::PixelwiseBan {
                in_channels,
                cells,
                hidden,
                ..
            } => {
                ch("architecture.head.in_channels", *in_channels)?;
                ch("architecture.head.cells", *cells)?;
                ch("architecture.head.hidden", *hidden)?;
            }
        }
        Ok(())
    }

    /// Checks the settings fit together.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        let t = &self.tracker;
        for (n, v) in [
            ("penalty_k", t.penalty_k),
            ("lr", t.lr),
            ("window_influence", t.window_influence),
            ("context_amount", t.context_amount),
        ] {
            if !v.is_finite() || v < 0.0 {
                return bad(format!("tracker.{n} = {v} must be finite and >= 0"));
            }
        }
        if t.window_influence > 1.0 || t.lr > 1.0 {
            return bad("tracker.window_influence and tracker.lr must be <= 1".into());
        }
        if t.exemplar_size == 0 || t.instance_size < t.exemplar_size || t.instance_size > 4096 {
            return bad(format!(
                "crop sizes exemplar {} / instance {} are invalid",
                t.exemplar_size, t.instance_size
            ));
        }
        if t.anchor.stride == 0 {
            return bad("anchor stride must be >= 1".into());
        }
        limits::check_count("tracker.anchor.stride", t.anchor.stride, t.instance_size)?;
        limits::check_count("tracker.base_size", t.base_size, MAX_SCORE_SIZE)?;
        limits::check_count(
            "tracker score map side ((instance - exemplar) / stride + 1 + base_size)",
            t.score_size(),
            MAX_SCORE_SIZE,
        )?;
        if self.architecture.head.anchor_free() {
            if !t.anchor.ratios.is_empty() || !t.anchor.scales.is_empty() {
                return bad(
                    "an anchor-free head takes only anchor.stride (no ratios, scales)".into(),
                );
            }
        } else {
            if t.anchor.ratios.is_empty() || t.anchor.scales.is_empty() {
                return bad("anchor ratios and scales must be non-empty".into());
            }
            if t.anchor
                .ratios
                .iter()
                .chain(&t.anchor.scales)
                .any(|v| !v.is_finite() || *v <= 0.0)
            {
                return bad("anchor ratios and scales must be positive".into());
            }
            let na = t.anchor.ratios.len() * t.anchor.scales.len();
            limits::check_count("anchors (ratios x scales)", na, MAX_ANCHORS)?;
            if self.architecture.head.anchor_num() != na {
                return bad(format!(
                    "head has {} anchors, the anchor config {na}",
                    self.architecture.head.anchor_num()
                ));
            }
        }
        if self.snn.timesteps == 0 {
            return Err(Error::ZeroTimesteps);
        }
        limits::check_count(
            "snn.timesteps",
            self.snn.timesteps as usize,
            MAX_TIMESTEPS as usize,
        )?;
        if self.snn.readout_from >= self.snn.timesteps.max(1) {
            return bad(format!(
                "snn.readout_from = {} must be below snn.timesteps = {}",
                self.snn.readout_from, self.snn.timesteps
            ));
        }
        self.snn.validate_levels()?;
        self.check_counts()?;
        if !(0.0..=1.0).contains(&self.snn.v_init) {
            return bad(format!(
                "snn.v_init = {} must be in [0, 1]",
                self.snn.v_init
            ));
        }
        if let Normalisation::Percentile { p, .. } = self.snn.normalisation {
            if !(p > 0.0 && p <= 100.0) {
                return bad(format!("percentile {p} must be in (0, 100]"));
            }
        }
        let used = match &self.architecture.backbone {
            BackboneConfig::AlexnetLegacy { width_mult } => {
                if !(*width_mult > 0.0 && *width_mult <= 8.0) {
                    return bad(format!("width_mult {width_mult}"));
                }
                1
            }
            BackboneConfig::Resnet50 {
                used_layers,
                blocks,
                base_width,
            } => {
                if used_layers.is_empty()
                    || used_layers.iter().any(|&l| l > 4)
                    || blocks.contains(&0)
                    || *base_width == 0
                {
                    return bad(format!("resnet50 used_layers {used_layers:?}, blocks {blocks:?}, base_width {base_width}"));
                }
                used_layers.len()
            }
            BackboneConfig::MobilenetV2 {
                width_mult,
                used_layers,
            } => {
                if used_layers.is_empty()
                    || used_layers.iter().any(|&l| l > 7)
                    || !(*width_mult > 0.0 && *width_mult <= 8.0)
                {
                    return bad(format!(
                        "mobilenet_v2 used_layers {used_layers:?}, width_mult {width_mult}"
                    ));
                }
                used_layers.len()
            }
            BackboneConfig::MobilenetV3Small { .. } => 1,
        };
        if let Some(n) = &self.architecture.neck {
            if n.in_channels.len() != used || n.out_channels.len() != used || n.center_size == 0 {
                return bad(format!(
                    "neck has {} / {} entries for {used} backbone outputs",
                    n.in_channels.len(),
                    n.out_channels.len()
                ));
            }
        }
        if let Some(f) = &self.architecture.fusion {
            if f.size != t.exemplar_size {
                return bad(format!(
                    "fusion.size {} must equal the exemplar size {}",
                    f.size, t.exemplar_size
                ));
            }
        }
        if let Some(m) = &self.motion {
            m.validate()?;
        }
        if let HeadConfig::PixelwiseBan { num_convs, .. } = &self.architecture.head {
            limits::check_count("architecture.head.num_convs", *num_convs, MAX_TOWER_CONVS)?;
        }
        let heads = match &self.architecture.head {
            HeadConfig::DepthwiseRpn { .. } | HeadConfig::PixelwiseBan { .. } => 1,
            HeadConfig::MultiRpn { in_channels, .. } => in_channels.len(),
        };
        if heads != used {
            return bad(format!(
                "head takes {heads} features, the backbone gives {used}"
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn over(c: &ModelConfig, what: &str) {
        match c.validate() {
            Err(Error::OverLimit { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{what}: {other:?}"),
        }
    }

    #[test]
    fn counts_are_bounded() {
        let base = ModelConfig::preset("siamrpn_alex_dwxcorr").unwrap();
        let mut c = base.clone();
        c.snn.timesteps = MAX_TIMESTEPS;
        assert!(c.validate().is_ok());
        c.snn.timesteps = 1_000_000_000;
        over(&c, "snn.timesteps");
        let mut c = base.clone();
        c.tracker.base_size = usize::MAX;
        over(&c, "tracker.base_size");
        let mut c = base.clone();
        c.tracker.anchor.stride = 1;
        c.tracker.instance_size = 4096;
        over(
            &c,
            "tracker score map side ((instance - exemplar) / stride + 1 + base_size)",
        );
        let mut c = base.clone();
        c.tracker.anchor.scales = vec![8.0; 20];
        over(&c, "anchors (ratios x scales)");
        let mut c = base;
        c.snn.qcfs_levels = Some(0);
        assert!(matches!(c.validate(), Err(Error::Config(m)) if m.contains("qcfs_levels")));
    }

    /// Per-site levels: only on a QCFS model or with burst levels, each at least 1 and at most the
    /// levels' bound.
    #[test]
    fn site_levels_are_checked() {
        let mut c = ModelConfig::preset("siamrpn_alex_dwxcorr").unwrap();
        c.snn.site_levels.insert("features.0".into(), 4);
        assert!(matches!(c.validate(), Err(Error::Config(m)) if m.contains("qcfs_levels")));
        c.snn.burst_levels = Some(16);
        assert!(c.validate().is_ok());
        c.snn.burst_levels = None;
        c.snn.qcfs_levels = Some(8);
        assert!(c.validate().is_ok());
        c.snn.site_levels.insert("features.3".into(), 0);
        assert!(matches!(c.validate(), Err(Error::Config(m)) if m.contains("features.3")));
        c.snn.site_levels.insert("features.3".into(), u32::MAX);
        over(&c, "snn.site_levels");
        // absent from the JSON when empty, and read back when not
        c.snn.site_levels.insert("features.3".into(), 2);
        let back: ModelConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.snn.site_levels, c.snn.site_levels);
        c.snn.site_levels.clear();
        assert!(!serde_json::to_string(&c).unwrap().contains("site_levels"));
    }

    /// Burst levels: only without QCFS levels, each at least 1 and at most the levels' bound;
    /// absent from the JSON when unset.
    #[test]
    fn burst_levels_are_checked() {
        let mut c = ModelConfig::preset("siamrpn_alex_dwxcorr").unwrap();
        assert!(!serde_json::to_string(&c).unwrap().contains("burst_levels"));
        c.snn.burst_levels = Some(32);
        assert!(c.validate().is_ok());
        let back: ModelConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.snn.burst_levels, Some(32));
        c.snn.burst_levels = Some(0);
        assert!(matches!(c.validate(), Err(Error::Config(m)) if m.contains("burst_levels")));
        c.snn.burst_levels = Some(u32::MAX);
        over(&c, "snn.burst_levels");
        c.snn.burst_levels = Some(8);
        c.snn.qcfs_levels = Some(8);
        assert!(matches!(c.validate(), Err(Error::Config(m)) if m.contains("burst_levels")));
    }

    #[test]
    fn every_count_field_is_bounded() {
        let alex = ModelConfig::preset("siamrpn_alex_dwxcorr").unwrap();
        let r50 = ModelConfig::preset("siamrpn_r50_l234_dwxcorr").unwrap();
        let mut c = alex.clone();
        c.snn.qcfs_levels = Some(MAX_QCFS_LEVELS);
        assert!(c.validate().is_ok());
        c.snn.qcfs_levels = Some(u32::MAX);
        over(&c, "snn.qcfs_levels");
        let mut c = alex.clone();
        c.tracker.anchor.stride = usize::MAX;
        over(&c, "tracker.anchor.stride");
        let mut c = alex.clone();
        if let HeadConfig::DepthwiseRpn { out_channels, .. } = &mut c.architecture.head {
            *out_channels = usize::MAX;
        }
        over(&c, "architecture.head.out_channels");
        let mut c = r50.clone();
        if let BackboneConfig::Resnet50 { blocks, .. } = &mut c.architecture.backbone {
            blocks[2] = usize::MAX;
        }
        over(&c, "architecture.backbone.blocks");
        let mut c = r50.clone();
        if let BackboneConfig::Resnet50 { base_width, .. } = &mut c.architecture.backbone {
            *base_width = usize::MAX;
        }
        over(&c, "architecture.backbone.base_width x 32");
        let mut c = r50.clone();
        if let BackboneConfig::Resnet50 { used_layers, .. } = &mut c.architecture.backbone {
            *used_layers = vec![4; 1000];
        }
        over(&c, "architecture.backbone.used_layers (entries)");
        let mut c = r50.clone();
        c.architecture.neck.as_mut().unwrap().in_channels[0] = 1 << 20;
        over(&c, "architecture.neck.in_channels");
        let mut c = r50.clone();
        c.architecture.neck.as_mut().unwrap().center_size = usize::MAX;
        over(&c, "architecture.neck.center_size");
        let mut c = r50;
        if let HeadConfig::MultiRpn { in_channels, .. } = &mut c.architecture.head {
            in_channels[1] = usize::MAX;
        }
        over(&c, "architecture.head.in_channels");
        let json = include_str!("../../../../models/default.json");
        for field in ["in_channels", "cells", "hidden"] {
            let mut c = ModelConfig::from_json(json).unwrap();
            if let HeadConfig::PixelwiseBan {
                in_channels,
                cells,
                hidden,
                ..
            } = &mut c.architecture.head
            {
                *match field {
                    "in_channels" => in_channels,
                    "cells" => cells,
                    _ => hidden,
                } = MAX_CHANNELS + 1;
            }
            over(&c, &format!("architecture.head.{field}"));
        }
        // the shipped model and every preset stay within the bounds
        assert!(ModelConfig::from_json(json).is_ok());
        for p in PRESETS {
            assert!(ModelConfig::preset(p).is_ok(), "{p}");
        }
    }

    #[test]
    fn tower_convs_are_bounded() {
        let json = include_str!("../../../../models/default.json");
        let mut c = ModelConfig::from_json(json).unwrap();
        if let HeadConfig::PixelwiseBan { num_convs, .. } = &mut c.architecture.head {
            *num_convs = MAX_TOWER_CONVS + 1;
        }
        over(&c, "architecture.head.num_convs");
    }
}
