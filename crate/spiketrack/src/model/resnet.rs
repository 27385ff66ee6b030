//! pysot's atrous ResNet-50 (`resnet_atrous.py`): stride 8, layer3 dilation 2, layer4 dilation 4.
//!
//! Stem: conv 7x7/2 (no padding), BN, ReLU, maxpool 3/2 pad 1. Bottleneck: 1x1, 3x3 (stride or
//! dilation), 1x1 x4, each with BN; `ReLU(bn3 + residual)`. The first block of a stage with stride 2 or
//! dilation downsamples the residual with a 3x3 conv (padding 0 at stride 2, dilation/2 otherwise),
//! other stages with a 1x1. In the SNN the residual current joins conv3's current before the neurons.

use crate::error::{Error, Result};
use crate::model::{Backbone, Weights};
use crate::nn::{Conv2d, Pool};
use crate::snn::{Act, Runner, Signal};

#[derive(Debug)]
struct Bottleneck {
    name: String,
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    downsample: Option<Conv2d>,
}

impl Bottleneck {
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Signal> {
        let n = &self.name;
        let c1 = r.conv(&format!("{n}.conv1"), &x, &self.conv1)?;
        let s1 = r.fire(&format!("{n}.conv1"), c1, Act::Relu)?;
        let c2 = r.conv(&format!("{n}.conv2"), &s1, &self.conv2)?;
        let s2 = r.fire(&format!("{n}.conv2"), c2, Act::Relu)?;
        let c3 = r.conv(&format!("{n}.conv3"), &s2, &self.conv3)?;
        let cur = match &self.downsample {
            Some(ds) => c3.add_current(r.conv(&format!("{n}.downsample.0"), &x, ds)?)?,
            None => c3.add_signal(&x)?,
        };
        r.fire(&format!("{n}.conv3"), cur, Act::Relu)
    }
}

/// ResNet-50 with pysot's strides and dilations.
#[derive(Debug)]
pub struct ResNet50 {
    conv1: Conv2d,
    stages: Vec<Vec<Bottleneck>>,
    used_layers: Vec<usize>,
    channels: [usize; 5],
}

impl ResNet50 {
    /// Loads `backbone.conv1`, `backbone.bn1`, `backbone.layer{1..4}.{j}.*`.
    pub fn load(
        used_layers: &[usize],
        blocks: [usize; 4],
        base: usize,
        w: &mut Weights,
    ) -> Result<Self> {
        let conv1 = w.conv_bn(
            "backbone.conv1",
            "backbone.bn1",
            3,
            base,
            7,
            2,
            0,
            1,
            1,
            false,
        )?;
        let mut inplanes = base;
        let mut stages = Vec::new();
        let mut channels = [base, 0, 0, 0, 0];
        let settings = [(1usize, 1usize, 1usize), (2, 2, 1), (3, 1, 2), (4, 1, 4)];
        for (si, &(layer, stride, dilation)) in settings.iter().enumerate() {
            if layer >= 3 && !used_layers.contains(&layer) {
                channels[layer] = inplanes;
                stages.push(Vec::new());
                continue;
            }
            let planes = base << si;
            let mut stage = Vec::new();
            for j in 0..blocks[si] {
                let name = format!("backbone.layer{layer}.{j}");
                let first = j == 0;
                let needs_ds = first && (stride != 1 || inplanes != planes * 4);
                let downsample = if needs_ds {
                    let (k, pad, dd) = if stride == 1 && dilation == 1 {
                        (1, 0, 1)
                    } else if dilation > 1 {
                        (3, dilation / 2, dilation / 2)
                    } else {
                        (3, 0, 1)
                    };
                    Some(w.conv_bn(
                        &format!("{name}.downsample.0"),
                        &format!("{name}.downsample.1"),
                        inplanes,
                        planes * 4,
                        k,
                        stride,
                        pad,
                        dd,
                        1,
                        false,
                    )?)
                } else {
                    None
                };
                let (s, mut d) = if first {
                    (stride, dilation)
                } else {
                    (1, dilation)
                };
                let mut pad = 2 - s;
                if downsample.is_some() && d > 1 {
                    d /= 2;
                    pad = d;
                }
                if d > 1 {
                    pad = d;
                }
                let conv1 = w.conv_bn(
                    &format!("{name}.conv1"),
                    &format!("{name}.bn1"),
                    inplanes,
                    planes,
                    1,
                    1,
                    0,
                    1,
                    1,
                    false,
                )?;
                let conv2 = w.conv_bn(
                    &format!("{name}.conv2"),
                    &format!("{name}.bn2"),
                    planes,
                    planes,
                    3,
                    s,
                    pad,
                    d,
                    1,
                    false,
                )?;
                let conv3 = w.conv_bn(
                    &format!("{name}.conv3"),
                    &format!("{name}.bn3"),
                    planes,
                    planes * 4,
                    1,
                    1,
                    0,
                    1,
                    1,
                    false,
                )?;
                stage.push(Bottleneck {
                    name,
                    conv1,
                    conv2,
                    conv3,
                    downsample,
                });
                inplanes = planes * 4;
            }
            channels[layer] = inplanes;
            stages.push(stage);
        }
        if used_layers.iter().any(|&l| l > 4) {
            return Err(Error::Config(format!(
                "resnet50 used_layers {used_layers:?}"
            )));
        }
        Ok(ResNet50 {
            conv1,
            stages,
            used_layers: used_layers.to_vec(),
            channels,
        })
    }
}

impl Backbone for ResNet50 {
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Vec<Signal>> {
        let cur = r.conv("backbone.conv1", &x, &self.conv1)?;
        // maxpool(ReLU(y)) = ReLU(maxpool(y)): the stem pools its (constant) current, exactly.
        // The unpooled activation is only computed when layer 0 is an output.
        let x0 = if self.used_layers.contains(&0) {
            r.fire("backbone.conv1.unpooled", cur.clone(), Act::Relu)?
        } else {
            Signal::Analog(ndarray::Array3::zeros((0, 0, 0)))
        };
        let pooled = r.max_pool_current(
            "backbone.conv1",
            cur,
            Pool {
                kernel: 3,
                stride: 2,
                padding: 1,
            },
        )?;
        let mut x = r.fire("backbone.conv1", pooled, Act::Relu)?;
        let mut outs = vec![x0];
        for stage in &self.stages {
            for b in stage {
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
