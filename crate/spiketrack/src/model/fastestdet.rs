//! FastestDet (dog-qiuqiu/FastestDet, BSD-3-Clause): a ShuffleNetV2 backbone, an SPP neck and an
//! anchor-free head, written against the runner so that it runs as an ANN and as an SNN.
//!
//! Weights are the author's `state_dict` keys, BN folded at load ([`Weights::conv_bn`]):
//! * `backbone.first_conv.{0,1}`: conv 3x3/2 3->24 + BN + ReLU, then max-pool 3x3/2 (pad 1); the
//!   pooling acts on the current before the neurons ([`Runner::max_pool_current`]);
//! * `backbone.stage{2,3,4}.{i}`: ShuffleNetV2 blocks, repeats `[4, 8, 4]`, channels `[48, 96, 192]`.
//!   `branch_main = [1x1 + BN + ReLU (.0, .1), dw 3x3/s + BN (.3, .4), 1x1 + BN + ReLU (.5, .6)]`;
//!   a stride-2 block also has `branch_proj = [dw 3x3/2 + BN (.0, .1), 1x1 + BN + ReLU (.2, .3)]`
//!   and outputs `cat(proj(x), main(x))`; a stride-1 block outputs `cat(x[even], main(x[odd]))` (the
//!   author's channel shuffle: a fixed routing, [`Runner::channels`]);
//! * the three stage outputs (strides 8, 16, 32) at stride 16: `avg_pool2d(3, 2, 1)` of stage 2 (a
//!   depthwise conv with weights 1/9, [`crate::nn::pool::avg_pool_conv`], whose neurons at the site
//!   `avg_pool` carry it on as spikes: the average of ReLU outputs is never negative, so the ReLU
//!   there is the identity and the ANN is unchanged), stage 3, nearest x2 of stage 4; concatenated
//!   (336 channels);
//! * `SPP`: `x = Conv1x1.conv1x1 (1x1 336->96 + BN + ReLU)`, branches `S1, S2, S3` of 1, 2, 3
//!   depthwise 5x5 + BN + ReLU, `relu(x + output(cat(S1, S2, S3)))` with `output` 1x1 288->96 + BN
//!   (the add is the synaptic sum of the conv's current and `x`'s spikes, [`Current::add_signal`]);
//! * `detect_head`: `conv1x1.conv1x1` (1x1 + BN + ReLU), then `{obj,reg,cls}_layers.conv5x5` =
//!   depthwise 5x5 + BN + ReLU (.0, .1), 1x1 + BN (.3, .4) with 1, 4 and 80 outputs: linear, read
//!   out like the tracker's head ([`Runner::readout`]); the sigmoid (objectness) and the softmax
//!   (classes) are analog, after the readout.
//!
//! The depthwise convs of the ShuffleNet blocks have no activation: their linear value feeds the
//! next 1x1 conv. [`LinearDw`] says how the SNN carries it: as the per-step current it is (MACs),
//! as an ON/OFF pair (spikes), or composed with the 1x1 conv into one conv on the spikes that feed
//! the depthwise conv (`W[o, c, u, v] = W_pw[o, c] W_dw[c, u, v]`, bias `W_pw b_dw + b_pw`: the same
//! linear map, so no extra neurons and no extra error; ACs). The ANN always runs the author's graph.
//! The Python twin is `models/reference/fastestdet.py`.

use crate::error::{Error, Result};
use crate::model::Weights;
use crate::nn::pool::avg_pool_conv;
use crate::nn::{Conv2d, Pool};
use crate::snn::{Act, Mode, Runner, Signal};
use ndarray::{Array1, Array3, Array4};

/// Stage repeats of the backbone.
pub const REPEATS: [usize; 3] = [4, 8, 4];
/// Output channels of the stem and the three stages.
pub const CHANNELS: [usize; 4] = [24, 48, 96, 192];
/// Channels of the SPP and the head.
pub const NECK: usize = 96;
/// Output channels of the head: objectness, 4 box values, the classes.
pub fn out_channels(classes: usize) -> usize {
    5 + classes
}

/// How the SNN carries the linear value of a ShuffleNet block's depthwise conv to the 1x1 conv
/// after it (the ANN runs the two convs as they are).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearDw {
    /// One conv on the spikes feeding the depthwise conv: the composition of the two (exact).
    #[default]
    Composed,
    /// The depthwise conv's per-step current, handed on as it is (the 1x1 conv counts MACs).
    Current,
    /// An ON/OFF pair (a signed neuron with `neuron = memory`) at the depthwise conv's site.
    OnOff,
}

/// A depthwise conv with no activation followed by a 1x1 conv that fires.
#[derive(Debug)]
struct DwPw {
    dw_name: String,
    dw: Conv2d,
    pw_name: String,
    pw: Conv2d,
    composed: Conv2d,
}

impl DwPw {
    fn new(dw_name: String, dw: Conv2d, pw_name: String, pw: Conv2d) -> Result<DwPw> {
        let composed = compose(&dw, &pw)?;
        Ok(DwPw {
            dw_name,
            dw,
            pw_name,
            pw,
            composed,
        })
    }

    fn forward(&self, x: &Signal, r: &mut Runner<'_>, linear: LinearDw) -> Result<Signal> {
        let c = if r.mode() != Mode::Ann && linear == LinearDw::Composed {
            r.integrate(&self.pw_name, x, &self.composed)?
        } else {
            let d = r.linear(&self.dw_name, x, &self.dw)?;
            let d = if linear == LinearDw::OnOff {
                r.pair(&self.dw_name, d)?
            } else {
                d
            };
            r.integrate(&self.pw_name, &d, &self.pw)?
        };
        r.fire(&self.pw_name, c, Act::Relu)
    }
}

/// `pw . dw` as one conv: `W[o, c, u, v] = W_pw[o, c] W_dw[c, u, v]`, `b = W_pw b_dw + b_pw`, with
/// the depthwise conv's stride and padding (its zero padding is of the input, so the bias of the
/// depthwise conv is added at every position, as the composition needs).
fn compose(dw: &Conv2d, pw: &Conv2d) -> Result<Conv2d> {
    let (c, one, k, _) = dw.weight.dim();
    let (o, cin, ph, pwk) = pw.weight.dim();
    if one != 1 || dw.groups != c || cin != c || ph != 1 || pwk != 1 || pw.groups != 1 {
        return Err(Error::Shape {
            op: "compose",
            detail: format!("dw {:?} then pw {:?}", dw.weight.dim(), pw.weight.dim()),
        });
    }
    let w = Array4::from_shape_fn((o, c, k, k), |(oo, cc, u, v)| {
        pw.weight[[oo, cc, 0, 0]] * dw.weight[[cc, 0, u, v]]
    });
    let b = Array1::from_shape_fn(o, |oo| {
        let db = dw.bias.as_ref().map_or(0.0, |b| {
            (0..c).map(|cc| pw.weight[[oo, cc, 0, 0]] * b[cc]).sum()
        });
        db + pw.bias.as_ref().map_or(0.0, |b| b[oo])
    });
    Conv2d::new(w, Some(b), dw.stride, dw.padding, dw.dilation, 1)
}

/// A conv that fires (`name` is its weights' prefix and its site).
#[derive(Debug)]
struct Fire {
    name: String,
    conv: Conv2d,
}

impl Fire {
    fn load(w: &mut Weights, name: &str, bn: &str, io: (usize, usize), k: usize) -> Result<Fire> {
        let groups = if k == 1 { 1 } else { io.0 };
        let conv = w.conv_bn(name, bn, io.0, io.1, k, 1, k / 2, 1, groups, false)?;
        Ok(Fire {
            name: name.to_string(),
            conv,
        })
    }

    fn forward(&self, x: &Signal, r: &mut Runner<'_>) -> Result<Signal> {
        let c = r.integrate(&self.name, x, &self.conv)?;
        r.fire(&self.name, c, Act::Relu)
    }
}

#[derive(Debug)]
struct Block {
    /// Stride 2: the projection branch; stride 1: none (the even channels pass).
    proj: Option<DwPw>,
    expand: Fire,
    main: DwPw,
}

impl Block {
    fn load(w: &mut Weights, name: &str, inp: usize, oup: usize, stride: usize) -> Result<Block> {
        let mid = oup / 2;
        let m = |i: usize| format!("{name}.branch_main.{i}");
        let expand = Fire {
            name: m(0),
            conv: w.conv_bn(&m(0), &m(1), inp, mid, 1, 1, 0, 1, 1, false)?,
        };
        let dw = w.conv_bn(&m(3), &m(4), mid, mid, 3, stride, 1, 1, mid, false)?;
        let pw = w.conv_bn(&m(5), &m(6), mid, oup - inp, 1, 1, 0, 1, 1, false)?;
        let main = DwPw::new(m(3), dw, m(5), pw)?;
        let proj = if stride == 2 {
            let p = |i: usize| format!("{name}.branch_proj.{i}");
            let dw = w.conv_bn(&p(0), &p(1), inp, inp, 3, 2, 1, 1, inp, false)?;
            let pw = w.conv_bn(&p(2), &p(3), inp, inp, 1, 1, 0, 1, 1, false)?;
            Some(DwPw::new(p(0), dw, p(2), pw)?)
        } else {
            None
        };
        Ok(Block { proj, expand, main })
    }

    fn forward(&self, x: Signal, r: &mut Runner<'_>, linear: LinearDw) -> Result<Signal> {
        let c = x.dim().0;
        let (pass, input) = match &self.proj {
            Some(p) => (p.forward(&x, r, linear)?, x),
            None => (
                r.channels(&x, (0..c).step_by(2))?,
                r.channels(&x, (1..c).step_by(2))?,
            ),
        };
        let e = self.expand.forward(&input, r)?;
        let m = self.main.forward(&e, r, linear)?;
        r.concat(&[&pass, &m])
    }
}

/// FastestDet with `classes` classes (80 for COCO).
#[derive(Debug)]
pub struct FastestDet {
    stem: Conv2d,
    stages: Vec<Vec<Block>>,
    avg_pool: Conv2d,
    spp_in: Fire,
    spp: Vec<Vec<Fire>>,
    spp_out: Conv2d,
    head_in: Fire,
    /// `(depthwise 5x5 that fires, the 1x1 prediction conv and its name)` of obj, reg, cls.
    heads: Vec<(Fire, String, Conv2d)>,
    classes: usize,
    linear: LinearDw,
}

/// The `avg_pool` site: the neurons after the stride-8 features' average pooling.
pub const AVG_POOL_SITE: &str = "avg_pool";

impl FastestDet {
    /// Loads the author's `state_dict` keys (BN folded) for `classes` classes.
    pub fn load(w: &mut Weights, classes: usize, linear: LinearDw) -> Result<FastestDet> {
        let stem = w.conv_bn(
            "backbone.first_conv.0",
            "backbone.first_conv.1",
            3,
            CHANNELS[0],
            3,
            2,
            1,
            1,
            1,
            false,
        )?;
        let mut cin = CHANNELS[0];
        let mut stages = Vec::new();
        for (s, (&n, &cout)) in REPEATS.iter().zip(&CHANNELS[1..]).enumerate() {
            let mut blocks = Vec::new();
            for i in 0..n {
                let name = format!("backbone.stage{}.{i}", s + 2);
                let (inp, stride) = if i == 0 { (cin, 2) } else { (cin / 2, 1) };
                blocks.push(Block::load(w, &name, inp, cout, stride)?);
                cin = cout;
            }
            stages.push(blocks);
        }
        let cat = CHANNELS[1] + CHANNELS[2] + CHANNELS[3];
        let spp_in = Fire::load(
            w,
            "SPP.Conv1x1.conv1x1.0",
            "SPP.Conv1x1.conv1x1.1",
            (cat, NECK),
            1,
        )?;
        let mut spp = Vec::new();
        for (b, depth) in [(1, 1), (2, 2), (3, 3)] {
            let mut convs = Vec::new();
            for j in 0..depth {
                let n = format!("SPP.S{b}.{}", 3 * j);
                let bn = format!("SPP.S{b}.{}", 3 * j + 1);
                convs.push(Fire::load(w, &n, &bn, (NECK, NECK), 5)?);
            }
            spp.push(convs);
        }
        let spp_out = w.conv_bn(
            "SPP.output.0",
            "SPP.output.1",
            3 * NECK,
            NECK,
            1,
            1,
            0,
            1,
            1,
            false,
        )?;
        let head_in = Fire::load(
            w,
            "detect_head.conv1x1.conv1x1.0",
            "detect_head.conv1x1.conv1x1.1",
            (NECK, NECK),
            1,
        )?;
        let mut heads = Vec::new();
        for (b, out) in [("obj", 1), ("reg", 4), ("cls", classes)] {
            let p = |i: usize| format!("detect_head.{b}_layers.conv5x5.{i}");
            let dw = Fire::load(w, &p(0), &p(1), (NECK, NECK), 5)?;
            let pred = w.conv_bn(&p(3), &p(4), NECK, out, 1, 1, 0, 1, 1, false)?;
            heads.push((dw, p(3), pred));
        }
        Ok(FastestDet {
            stem,
            stages,
            avg_pool: avg_pool_conv(
                CHANNELS[1],
                Pool {
                    kernel: 3,
                    stride: 2,
                    padding: 1,
                },
            )?,
            spp_in,
            spp,
            spp_out,
            head_in,
            heads,
            classes,
            linear,
        })
    }

    /// Classes the head predicts.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// One pass (one step of the clock when time-stepped) on `x` (`[3, H, W]`, BGR / 255, `H` and `W`
    /// multiples of 32): the `[5 + classes, H / 16, W / 16]` map with the sigmoid on channel 0 and
    /// the softmax over channels `5..`, from the head's readouts.
    pub fn forward(&self, x: &Array3<f32>, r: &mut Runner<'_>) -> Result<Array3<f32>> {
        let (c, h, w) = x.dim();
        if c != 3 || h % 32 != 0 || w % 32 != 0 || h == 0 || w == 0 {
            return Err(Error::Shape {
                op: "input",
                detail: format!(
                    "FastestDet takes [3, H, W] with H, W multiples of 32, got {:?}",
                    x.dim()
                ),
            });
        }
        let site = "backbone.first_conv.0";
        let cur = r.conv(site, &Signal::Analog(x.clone()), &self.stem)?;
        let pool = Pool {
            kernel: 3,
            stride: 2,
            padding: 1,
        };
        let cur = r.max_pool_current(site, cur, pool)?;
        let mut y = r.fire(site, cur, Act::Relu)?;
        let mut outs = Vec::new();
        for blocks in &self.stages {
            for b in blocks {
                y = b.forward(y, r, self.linear)?;
            }
            outs.push(y.clone());
        }
        let [p1, p2, p3]: [Signal; 3] = outs.try_into().map_err(|_| Error::Shape {
            op: "fastestdet",
            detail: "three stages".into(),
        })?;
        let cur = r.integrate(AVG_POOL_SITE, &p1, &self.avg_pool)?;
        let p1 = r.fire(AVG_POOL_SITE, cur, Act::Relu)?;
        let p3 = r.upsample(&p3, 2)?;
        let p = r.concat(&[&p1, &p2, &p3])?;

        let x = self.spp_in.forward(&p, r)?;
        let mut branches = Vec::new();
        for convs in &self.spp {
            let mut s = x.clone();
            for f in convs {
                s = f.forward(&s, r)?;
            }
            branches.push(s);
        }
        let refs: Vec<&Signal> = branches.iter().collect();
        let cat = r.concat(&refs)?;
        let cur = r
            .integrate("SPP.output.0", &cat, &self.spp_out)?
            .add_signal(&x)?;
        let y = r.fire("SPP.output.0", cur, Act::Relu)?;

        let y = self.head_in.forward(&y, r)?;
        let mut maps = Vec::new();
        for (dw, name, pred) in &self.heads {
            let s = dw.forward(&y, r)?;
            let out = r.linear(name, &s, pred)?;
            maps.push(r.readout(name, out)?);
        }
        let [obj, reg, cls]: [Array3<f32>; 3] = maps.try_into().map_err(|_| Error::Shape {
            op: "fastestdet",
            detail: "three heads".into(),
        })?;
        let (_, gh, gw) = obj.dim();
        let mut out = Array3::<f32>::zeros((out_channels(self.classes), gh, gw));
        for i in 0..gh {
            for j in 0..gw {
                out[[0, i, j]] = sigmoid(obj[[0, i, j]]);
                for k in 0..4 {
                    out[[1 + k, i, j]] = reg[[k, i, j]];
                }
                let m = (0..self.classes).fold(f32::NEG_INFINITY, |m, k| m.max(cls[[k, i, j]]));
                let mut sum = 0.0;
                for k in 0..self.classes {
                    let e = (cls[[k, i, j]] - m).exp();
                    out[[5 + k, i, j]] = e;
                    sum += e;
                }
                for k in 0..self.classes {
                    out[[5 + k, i, j]] /= sum;
                }
            }
        }
        Ok(out)
    }
}

/// `1 / (1 + e^-x)`.
///
/// ```
/// assert_eq!(spiketrack::model::fastestdet::sigmoid(0.0), 0.5);
/// ```
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The composed conv is the depthwise conv followed by the 1x1 conv, padding and stride included.
    #[test]
    fn composition_is_exact() {
        let dw = Conv2d::new(
            Array4::from_shape_fn((3, 1, 3, 3), |(c, _, u, v)| {
                (c + u * 3 + v) as f32 * 0.1 - 0.4
            }),
            Some(Array1::from_vec(vec![0.5, -1.0, 0.25])),
            2,
            1,
            1,
            3,
        )
        .unwrap();
        let pw = Conv2d::new(
            Array4::from_shape_fn((4, 3, 1, 1), |(o, c, _, _)| (o as f32 - c as f32) * 0.3),
            Some(Array1::from_vec(vec![0.1, 0.2, 0.3, 0.4])),
            1,
            0,
            1,
            1,
        )
        .unwrap();
        let x = Array3::from_shape_fn((3, 7, 6), |(c, y, x)| ((c * 7 + y * 3 + x) % 5) as f32);
        let two = pw.forward(&dw.forward(&x).unwrap()).unwrap();
        let one = compose(&dw, &pw).unwrap().forward(&x).unwrap();
        assert!((two - one).iter().all(|d| d.abs() < 1e-5));
    }
}
