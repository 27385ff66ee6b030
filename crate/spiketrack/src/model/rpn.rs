//! pysot's RPN heads: `DepthwiseXCorr`, `DepthwiseRPN` and `MultiRPN`.
//!
//! `DepthwiseXCorr(z, x) = head(xcorr_depthwise(conv_search(x), conv_kernel(z)))` with
//! `conv_* = conv3x3 (no bias) + BN + ReLU` and `head = conv1x1 + BN + ReLU + conv1x1 (bias)`.
//! The template side (`conv_kernel`) runs once at init; its (rate-decoded) output is the fixed
//! depthwise kernel that the search spikes accumulate through.

use crate::error::{Error, Result};
use crate::model::{HeadConfig, Weights};
use crate::nn::{xcorr::xcorr_kernel, Conv2d};
use crate::snn::{Act, Runner, Signal};
use ndarray::Array3;

/// One `DepthwiseXCorr` branch.
#[derive(Debug)]
pub struct DepthwiseXCorr {
    name: String,
    conv_kernel: Conv2d,
    conv_search: Conv2d,
    head0: Conv2d,
    head3: Conv2d,
}

impl DepthwiseXCorr {
    fn load(
        prefix: &str,
        c_in: usize,
        hidden: usize,
        c_out: usize,
        w: &mut Weights,
    ) -> Result<Self> {
        let p = prefix;
        Ok(DepthwiseXCorr {
            name: p.to_string(),
            conv_kernel: w.conv_bn(
                &format!("{p}.conv_kernel.0"),
                &format!("{p}.conv_kernel.1"),
                c_in,
                hidden,
                3,
                1,
                0,
                1,
                1,
                false,
            )?,
            conv_search: w.conv_bn(
                &format!("{p}.conv_search.0"),
                &format!("{p}.conv_search.1"),
                c_in,
                hidden,
                3,
                1,
                0,
                1,
                1,
                false,
            )?,
            head0: w.conv_bn(
                &format!("{p}.head.0"),
                &format!("{p}.head.1"),
                hidden,
                hidden,
                1,
                1,
                0,
                1,
                1,
                false,
            )?,
            head3: w.conv(&format!("{p}.head.3"), hidden, c_out, 1, 1, 0, 1, 1, true)?,
        })
    }

    /// The template kernel: `conv_kernel(z)`, rate-decoded (on the clock: its spikes read out over the
    /// pass), as a depthwise conv.
    fn kernel(&self, z: &Signal, r: &mut Runner<'_>) -> Result<Conv2d> {
        let n = format!("{}.conv_kernel.0", self.name);
        let c = r.conv(&n, z, &self.conv_kernel)?;
        let s = r.fire(&n, c, Act::Relu)?;
        xcorr_kernel(&r.readout(&n, s)?)
    }

    fn forward(&self, kernel: &Conv2d, x: &Signal, r: &mut Runner<'_>) -> Result<Array3<f32>> {
        let n = &self.name;
        let c = r.conv(&format!("{n}.conv_search.0"), x, &self.conv_search)?;
        let s = r.fire(&format!("{n}.conv_search.0"), c, Act::Relu)?;
        let f = r.linear(&format!("{n}.xcorr"), &s, kernel)?;
        let c = r.conv(&format!("{n}.head.0"), &f, &self.head0)?;
        let h = r.fire(&format!("{n}.head.0"), c, Act::Relu)?;
        let name = format!("{n}.head.3");
        let y = r.linear(&name, &h, &self.head3)?;
        r.readout(&name, y)
    }
}

/// A `DepthwiseRPN`: classification and regression branches.
#[derive(Debug)]
pub struct DepthwiseRpn {
    cls: DepthwiseXCorr,
    loc: DepthwiseXCorr,
}

/// Template kernels of one `DepthwiseRPN`.
#[derive(Debug, Clone)]
pub struct RpnKernels {
    cls: Conv2d,
    loc: Conv2d,
}

impl DepthwiseRpn {
    fn load(
        prefix: &str,
        anchors: usize,
        c_in: usize,
        hidden: usize,
        w: &mut Weights,
    ) -> Result<Self> {
        Ok(DepthwiseRpn {
            cls: DepthwiseXCorr::load(&format!("{prefix}.cls"), c_in, hidden, 2 * anchors, w)?,
            loc: DepthwiseXCorr::load(&format!("{prefix}.loc"), c_in, hidden, 4 * anchors, w)?,
        })
    }
}

/// The configured RPN head (one or several `DepthwiseRPN`s).
#[derive(Debug)]
pub struct RpnHead {
    rpns: Vec<DepthwiseRpn>,
    /// `softmax(cls_weight)`, `softmax(loc_weight)` for a weighted MultiRPN.
    weights: Option<(Vec<f32>, Vec<f32>)>,
}

fn softmax(v: &[f32]) -> Vec<f32> {
    let m = v.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = v.iter().map(|x| (x - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.iter().map(|x| x / s).collect()
}

impl RpnHead {
    /// Loads `rpn_head.*`.
    pub fn load(cfg: &HeadConfig, w: &mut Weights) -> Result<Self> {
        match cfg {
            HeadConfig::DepthwiseRpn {
                anchor_num,
                in_channels,
                out_channels,
            } => Ok(RpnHead {
                rpns: vec![DepthwiseRpn::load(
                    "rpn_head",
                    *anchor_num,
                    *in_channels,
                    *out_channels,
                    w,
                )?],
                weights: None,
            }),
            HeadConfig::MultiRpn {
                anchor_num,
                in_channels,
                weighted,
            } => {
                let rpns = in_channels
                    .iter()
                    .enumerate()
                    .map(|(i, &c)| {
                        DepthwiseRpn::load(&format!("rpn_head.rpn{}", i + 2), *anchor_num, c, c, w)
                    })
                    .collect::<Result<Vec<_>>>()?;
                let weights = if *weighted {
                    let n = Some(in_channels.len());
                    let cw = w.take("rpn_head.cls_weight", &[n])?.data;
                    let lw = w.take("rpn_head.loc_weight", &[n])?.data;
                    Some((softmax(&cw), softmax(&lw)))
                } else {
                    None
                };
                Ok(RpnHead { rpns, weights })
            }
            HeadConfig::PixelwiseBan { .. } => {
                Err(Error::Config("pixelwise_ban is not an RPN head".into()))
            }
        }
    }

    /// Template kernels for each RPN.
    pub fn kernels(&self, zf: &[Signal], r: &mut Runner<'_>) -> Result<Vec<RpnKernels>> {
        if zf.len() != self.rpns.len() {
            return Err(Error::Shape {
                op: "rpn",
                detail: format!(
                    "{} template features for {} RPNs",
                    zf.len(),
                    self.rpns.len()
                ),
            });
        }
        self.rpns
            .iter()
            .zip(zf)
            .map(|(rpn, z)| {
                Ok(RpnKernels {
                    cls: rpn.cls.kernel(z, r)?,
                    loc: rpn.loc.kernel(z, r)?,
                })
            })
            .collect()
    }

    /// `(cls, loc)` maps `[2A, S, S]`, `[4A, S, S]`: the (weighted) mean over the RPNs.
    pub fn forward(
        &self,
        kernels: &[RpnKernels],
        xf: &[Signal],
        r: &mut Runner<'_>,
    ) -> Result<(Array3<f32>, Array3<f32>)> {
        if xf.len() != self.rpns.len() || kernels.len() != self.rpns.len() {
            return Err(Error::Shape {
                op: "rpn",
                detail: format!("{} search features for {} RPNs", xf.len(), self.rpns.len()),
            });
        }
        let n = self.rpns.len();
        let mut cls: Option<Array3<f32>> = None;
        let mut loc: Option<Array3<f32>> = None;
        for (i, ((rpn, k), x)) in self.rpns.iter().zip(kernels).zip(xf).enumerate() {
            let c = rpn.cls.forward(&k.cls, x, r)?;
            let l = rpn.loc.forward(&k.loc, x, r)?;
            let (wc, wl) = match &self.weights {
                Some((cw, lw)) => (cw[i], lw[i]),
                None => (1.0, 1.0),
            };
            let add = |acc: Option<Array3<f32>>, v: Array3<f32>, wt: f32| -> Result<Array3<f32>> {
                let v = if self.weights.is_some() { v * wt } else { v };
                match acc {
                    None => Ok(v),
                    Some(a) if a.dim() == v.dim() => Ok(a + v),
                    Some(a) => Err(Error::Shape {
                        op: "multi-rpn",
                        detail: format!("{:?} vs {:?}", a.dim(), v.dim()),
                    }),
                }
            };
            cls = Some(add(cls, c, wc)?);
            loc = Some(add(loc, l, wl)?);
        }
        let (mut cls, mut loc) = (
            cls.ok_or(Error::Config("no RPN".into()))?,
            loc.ok_or(Error::Config("no RPN".into()))?,
        );
        if self.weights.is_none() && n > 1 {
            cls /= n as f32;
            loc /= n as f32;
        }
        Ok((cls, loc))
    }
}
