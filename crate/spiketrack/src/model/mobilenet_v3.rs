//! The default model's backbone: MobileNetV3-small's `features.0..8` in NanoTrack v2's layout, made
//! convertible to integrate-and-fire neurons (HardSwish -> ReLU/QCFS, SE gates removed).
//!
//! Stride 16: a 255 crop gives `48 x 16 x 16`, a 127 crop `48 x 8 x 8`.
//! `features.0 = conv3x3/2 (pad 1) 3->16 + BN + act`. Blocks `(k, exp, out, stride)`:
//! `(3,16,16,2) (3,72,24,2) (3,88,24,1) (5,96,40,2) (5,240,40,1) (5,240,40,1) (5,120,48,1) (5,144,48,1)`.
//! A block is `[expand 1x1 + BN + act] -> depthwise kxk/s (pad (k-1)/2) + BN + act -> project 1x1 + BN`
//! (state_dict `conv.{0,1,3,4,7,8}`; features.1 has no expansion: `conv.{0,1,4,5}`), plus its
//! input when the stride is 1 and the channels match. The projection is linear: rate-decoded in the
//! SNN, its operations counted as accumulations of the spikes it receives. With `on_off` the block's
//! output (residual included) fires as an ON/OFF pair at the projection's name
//! ([`Runner::fire_on_off`]), so the next block's expansion (and the head) take spikes too.
//! The Python twin (and the teacher it is distilled from) is `models/reference/mobilenet_v3.py`.

use crate::error::Result;
use crate::model::{Backbone, Weights};
use crate::nn::Conv2d;
use crate::snn::{Act, Current, Runner, Signal};

/// `(kernel, expansion, out channels, stride)` of features.1..8.
pub const BLOCKS: [(usize, usize, usize, usize); 8] = [
    (3, 16, 16, 2),
    (3, 72, 24, 2),
    (3, 88, 24, 1),
    (5, 96, 40, 2),
    (5, 240, 40, 1),
    (5, 240, 40, 1),
    (5, 120, 48, 1),
    (5, 144, 48, 1),
];

#[derive(Debug)]
struct Block {
    /// The expansion (absent in features.1) and the name of its firing site.
    expand: Option<(String, Conv2d)>,
    depthwise: (String, Conv2d),
    project: (String, Conv2d),
    residual: bool,
    /// Whether the output fires as an ON/OFF pair (at the projection's name).
    on_off: bool,
}

impl Block {
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Signal> {
        let (dn, dw) = &self.depthwise;
        let c = match &self.expand {
            Some((n, conv)) => {
                // the expansion's spikes reach only the depthwise conv
                let c = r.integrate(n, &x, conv)?;
                r.fire_depthwise(n, c, Act::Relu, (dn, dw))?
            }
            None => r.integrate(dn, &x, dw)?,
        };
        self.after_depthwise(c, self.residual.then_some(&x), r)
    }

    /// The block after its depthwise conv's current `c` (`residual`: the block's input, added to
    /// the projection when the block has a residual).
    fn after_depthwise(
        &self,
        c: Current,
        residual: Option<&Signal>,
        r: &mut Runner<'_>,
    ) -> Result<Signal> {
        // A depthwise neuron sums only k*k inputs of one channel, so the timing of its input spikes
        // decides its count (the unevenness error of rate conversion), and through eight such layers
        // the errors compound: at T = L the SNN lost the target where the QCFS ANN held it. The
        // depthwise neurons therefore integrate their whole input train before they fire
        // (`Runner::integrate`: a constant current, for which IF neurons give QCFS exactly); each
        // input spike still costs its k*k accumulations. The expansion does the same when its
        // input is an ON/OFF pair.
        let n = &self.depthwise.0;
        let s = r.fire(n, c, Act::Relu)?;
        let (n, conv) = &self.project;
        let y = r.linear(n, &s, conv)?;
        let y = match residual {
            Some(x) => r.add(y, x)?,
            None => y,
        };
        if self.on_off {
            r.pair(n, y)
        } else {
            Ok(y)
        }
    }
}

/// MobileNetV3-small features with ReLU-family activations.
#[derive(Debug)]
pub struct MobileNetV3Small {
    stem: Conv2d,
    blocks: Vec<Block>,
}

impl MobileNetV3Small {
    /// Loads `backbone.features.0.{0,1}` and `backbone.features.{1..8}.conv.*`; `on_off`: the
    /// blocks' outputs fire as ON/OFF pairs.
    pub fn load(w: &mut Weights, on_off: bool) -> Result<Self> {
        let stem = w.conv_bn(
            "backbone.features.0.0",
            "backbone.features.0.1",
            3,
            16,
            3,
            2,
            1,
            1,
            1,
            false,
        )?;
        let mut cin = 16;
        let mut blocks = Vec::new();
        for (i, &(k, exp, cout, s)) in BLOCKS.iter().enumerate() {
            let name = format!("backbone.features.{}", i + 1);
            let c = |j: usize| format!("{name}.conv.{j}");
            let (expand, d, p) = if exp == cin {
                (None, 0, 4)
            } else {
                let e = w.conv_bn(&c(0), &c(1), cin, exp, 1, 1, 0, 1, 1, false)?;
                (Some((c(0), e)), 3, 7)
            };
            let depthwise =
                w.conv_bn(&c(d), &c(d + 1), exp, exp, k, s, (k - 1) / 2, 1, exp, false)?;
            let project = w.conv_bn(&c(p), &c(p + 1), exp, cout, 1, 1, 0, 1, 1, false)?;
            blocks.push(Block {
                expand,
                depthwise: (c(d), depthwise),
                project: (c(p), project),
                residual: s == 1 && cin == cout,
                on_off,
            });
            cin = cout;
        }
        Ok(MobileNetV3Small { stem, blocks })
    }
}

impl Backbone for MobileNetV3Small {
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Vec<Signal>> {
        let n = "backbone.features.0.0";
        let c = r.conv(n, &x, &self.stem)?;
        let mut blocks = self.blocks.iter();
        let mut x = match blocks.next() {
            // features.1 (no expansion, no residual): the stem's spikes reach only its depthwise
            // conv
            Some(b) if b.expand.is_none() && !b.residual => {
                let (dn, dw) = &b.depthwise;
                let c = r.fire_depthwise(n, c, Act::Relu, (dn, dw))?;
                b.after_depthwise(c, None, r)?
            }
            Some(b) => b.forward(r.fire(n, c, Act::Relu)?, r)?,
            None => r.fire(n, c, Act::Relu)?,
        };
        for b in blocks {
            x = b.forward(x, r)?;
        }
        Ok(vec![x])
    }
    fn out_channels(&self) -> Vec<usize> {
        vec![BLOCKS[BLOCKS.len() - 1].2]
    }
}
