//! SiamRPN networks: backbones (one file each), neck, heads (pysot's RPNs, NanoTrack's BAN), and the Siamese model.
//!
//! A new backbone is a new file implementing [`Backbone`] plus one [`BackboneConfig`] variant and
//! one arm in [`load_backbone`]; nothing else changes.

pub mod alexnet;
pub mod ban;
pub mod config;
pub mod fastestdet;
pub mod fusion;
pub mod head;
pub mod mobilenet_v2;
pub mod mobilenet_v3;
pub mod neck;
pub mod resnet;
pub mod rpn;
pub mod siamrpn;
pub mod weights;

pub use config::{
    AnchorConfig, Architecture, BackboneConfig, HeadConfig, ModelConfig, NeckConfig, SnnConfig,
    TrackerConfig,
};
pub use siamrpn::{HeadOutput, Part, SiamRpn, TemplateFeatures};
pub use weights::Weights;

use crate::error::Result;
use crate::snn::{Runner, Signal};

/// A feature extractor: a crop in, the used feature maps out.
pub trait Backbone: Send + Sync + std::fmt::Debug {
    /// Runs the backbone on `x` (`[3, H, W]`, BGR 0..255) and returns the used layers' outputs.
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Vec<Signal>>;
    /// Channels of each returned feature.
    fn out_channels(&self) -> Vec<usize>;
}

/// Builds the configured backbone from `weights` (taking its tensors).
pub fn load_backbone(cfg: &BackboneConfig, w: &mut Weights) -> Result<Box<dyn Backbone>> {
    Ok(match cfg {
        BackboneConfig::AlexnetLegacy { width_mult } => {
            Box::new(alexnet::AlexNetLegacy::load(*width_mult, w)?)
        }
        BackboneConfig::Resnet50 {
            used_layers,
            blocks,
            base_width,
        } => Box::new(resnet::ResNet50::load(
            used_layers,
            *blocks,
            *base_width,
            w,
        )?),
        BackboneConfig::MobilenetV2 {
            width_mult,
            used_layers,
        } => Box::new(mobilenet_v2::MobileNetV2::load(
            *width_mult,
            used_layers,
            w,
        )?),
        BackboneConfig::MobilenetV3Small { on_off } => {
            Box::new(mobilenet_v3::MobileNetV3Small::load(w, *on_off)?)
        }
    })
}
