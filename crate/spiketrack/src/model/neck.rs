//! pysot's `AdjustAllLayer`: per feature a 1x1 conv + BN (no activation), then the centre crop of
//! template maps (width < 20 -> centre `center_size`; skipped with `crop: false`, which the
//! stride-16 default model needs since its 16-wide search map is narrower than 20 too). The 1x1 conv commutes with the crop, so the
//! crop is applied first: in the SNN this is the paper's synaptic inhibition (neurons outside the
//! kept set never transmit, and the adjust layer spends nothing on them).

use crate::error::{Error, Result};
use crate::model::{NeckConfig, Weights};
use crate::nn::Conv2d;
use crate::snn::{Runner, Signal};

/// The adjust layers.
#[derive(Debug)]
pub struct Neck {
    layers: Vec<(String, Conv2d)>,
    center_size: usize,
    crop: bool,
}

impl Neck {
    /// Loads `neck.downsample.downsample.{0,1}` (one feature) or `neck.downsample{2,3,..}.downsample.{0,1}`.
    pub fn load(cfg: &NeckConfig, w: &mut Weights) -> Result<Self> {
        let n = cfg.in_channels.len();
        let mut layers = Vec::new();
        for i in 0..n {
            let p = if n == 1 {
                "neck.downsample".to_string()
            } else {
                format!("neck.downsample{}", i + 2)
            };
            let name = format!("{p}.downsample.0");
            let conv = w.conv_bn(
                &name,
                &format!("{p}.downsample.1"),
                cfg.in_channels[i],
                cfg.out_channels[i],
                1,
                1,
                0,
                1,
                1,
                false,
            )?;
            layers.push((name, conv));
        }
        Ok(Neck {
            layers,
            center_size: cfg.center_size,
            crop: cfg.crop,
        })
    }

    /// Adjusts each feature.
    pub fn forward(&self, feats: Vec<Signal>, r: &mut Runner<'_>) -> Result<Vec<Signal>> {
        if feats.len() != self.layers.len() {
            return Err(Error::Shape {
                op: "neck",
                detail: format!(
                    "{} features for {} adjust layers",
                    feats.len(),
                    self.layers.len()
                ),
            });
        }
        feats
            .into_iter()
            .zip(&self.layers)
            .map(|(f, (name, conv))| {
                let kept = if self.crop {
                    r.centre_crop(f, self.center_size)?
                } else {
                    f
                };
                r.linear(name, &kept, conv)
            })
            .collect()
    }
}
