//! pysot's dilated MobileNetV2 (`mobile_v2.py`): stride 8, later stages dilated.
//!
//! `layer0 = conv3x3/2 (no padding) + BN + ReLU6`; `layer1..7` are inverted residuals
//! `[pw 1x1 + BN + ReLU6, dw 3x3 + BN + ReLU6, pw-linear 1x1 + BN]` (state_dict `conv.{0,1,3,4,6,7}`),
//! with `x + block(x)` when stride is 1 and channels match. Settings `(t, c, n, s, d)`:
//! `(1,16,1,1,1) (6,24,2,2,1) (6,32,3,2,1) (6,64,4,1,2) (6,96,3,1,2) (6,160,3,1,4) (6,320,1,1,4)`.
//! The linear bottleneck's output is analog in the SNN (rate-decoded), so each expansion conv is
//! counted as MACs.

use crate::error::{Error, Result};
use crate::model::{Backbone, Weights};
use crate::nn::Conv2d;
use crate::snn::{Act, Runner, Signal};

#[derive(Debug)]
struct InvertedResidual {
    name: String,
    expand: Conv2d,
    depthwise: Conv2d,
    project: Conv2d,
    residual: bool,
}

impl InvertedResidual {
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Signal> {
        let n = &self.name;
        let c = r.conv(&format!("{n}.conv.0"), &x, &self.expand)?;
        let s = r.fire(&format!("{n}.conv.0"), c, Act::Relu6)?;
        let c = r.conv(&format!("{n}.conv.3"), &s, &self.depthwise)?;
        let s = r.fire(&format!("{n}.conv.3"), c, Act::Relu6)?;
        let y = r.linear(&format!("{n}.conv.6"), &s, &self.project)?;
        if self.residual {
            r.add(y, &x)
        } else {
            Ok(y)
        }
    }
}

/// MobileNetV2 as pysot builds it.
#[derive(Debug)]
pub struct MobileNetV2 {
    layer0: Conv2d,
    layers: Vec<Vec<InvertedResidual>>,
    used_layers: Vec<usize>,
    channels: Vec<usize>,
}

impl MobileNetV2 {
    /// Loads `backbone.layer0.{0,1}` and `backbone.layer{1..7}.{j}.conv.*`.
    pub fn load(width_mult: f64, used_layers: &[usize], w: &mut Weights) -> Result<Self> {
        let settings = [
            (1, 16, 1, 1, 1),
            (6, 24, 2, 2, 1),
            (6, 32, 3, 2, 1),
            (6, 64, 4, 1, 2),
            (6, 96, 3, 1, 2),
            (6, 160, 3, 1, 4),
            (6, 320, 1, 1, 4),
        ];
        let mut input = (32.0 * width_mult) as usize;
        let layer0 = w.conv_bn(
            "backbone.layer0.0",
            "backbone.layer0.1",
            3,
            input,
            3,
            2,
            0,
            1,
            1,
            false,
        )?;
        let mut channels = vec![input];
        let mut layers = Vec::new();
        let mut last_dilation = 1;
        for (idx, &(t, c, n, s, d)) in settings.iter().enumerate() {
            let output = (c as f64 * width_mult) as usize;
            let mut blocks = Vec::new();
            for i in 0..n {
                let (stride, dil) = if i == 0 {
                    (
                        s,
                        if d == last_dilation {
                            d
                        } else {
                            (d / 2).max(1)
                        },
                    )
                } else {
                    (1, d)
                };
                let hidden = input * t;
                let pad = if dil > 1 { dil } else { 2 - stride };
                let name = format!("backbone.layer{}.{i}", idx + 1);
                let expand = w.conv_bn(
                    &format!("{name}.conv.0"),
                    &format!("{name}.conv.1"),
                    input,
                    hidden,
                    1,
                    1,
                    0,
                    1,
                    1,
                    false,
                )?;
                let depthwise = w.conv_bn(
                    &format!("{name}.conv.3"),
                    &format!("{name}.conv.4"),
                    hidden,
                    hidden,
                    3,
                    stride,
                    pad,
                    dil,
                    hidden,
                    false,
                )?;
                let project = w.conv_bn(
                    &format!("{name}.conv.6"),
                    &format!("{name}.conv.7"),
                    hidden,
                    output,
                    1,
                    1,
                    0,
                    1,
                    1,
                    false,
                )?;
                blocks.push(InvertedResidual {
                    name,
                    expand,
                    depthwise,
                    project,
                    residual: stride == 1 && input == output,
                });
                input = output;
            }
            last_dilation = d;
            channels.push(output);
            layers.push(blocks);
        }
        if used_layers.iter().any(|&l| l >= channels.len()) {
            return Err(Error::Config(format!(
                "mobilenet_v2 used_layers {used_layers:?}"
            )));
        }
        Ok(MobileNetV2 {
            layer0,
            layers,
            used_layers: used_layers.to_vec(),
            channels,
        })
    }
}

impl Backbone for MobileNetV2 {
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Vec<Signal>> {
        let c = r.conv("backbone.layer0.0", &x, &self.layer0)?;
        let mut x = r.fire("backbone.layer0.0", c, Act::Relu6)?;
        let mut outs = vec![x.clone()];
        let last = self.used_layers.iter().max().copied().unwrap_or(0);
        for (i, blocks) in self.layers.iter().enumerate() {
            if i + 1 > last {
                break;
            }
            for b in blocks {
                x = b.forward(x, r)?;
            }
            outs.push(x.clone());
        }
        self.used_layers
            .iter()
            .map(|&i| {
                outs.get(i)
                    .cloned()
                    .ok_or(Error::Config(format!("no backbone layer {i}")))
            })
            .collect()
    }
    fn out_channels(&self) -> Vec<usize> {
        self.used_layers.iter().map(|&i| self.channels[i]).collect()
    }
}
