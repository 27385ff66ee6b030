//! pysot's `AlexNetLegacy`: five convs with BN, max pools after the first two, no ReLU after conv5.
//!
//! `features = [conv11/2, BN, maxpool3/2, ReLU, conv5, BN, maxpool3/2, ReLU, conv3, BN, ReLU,
//! conv3, BN, ReLU, conv3, BN]` (state_dict indices 0, 4, 8, 11, 14 for the convs, +1 for the BNs).
//! The pools act on the layer's input current, before its neurons (pysot's order).

use crate::error::Result;
use crate::model::{Backbone, Weights};
use crate::nn::{Conv2d, Pool};
use crate::snn::{Act, Runner, Signal};

/// AlexNetLegacy with channels `[96, 256, 384, 384, 256] * width_mult`.
#[derive(Debug)]
pub struct AlexNetLegacy {
    convs: Vec<(String, Conv2d)>,
    out: usize,
}

const POOL: Pool = Pool {
    kernel: 3,
    stride: 2,
    padding: 0,
};

impl AlexNetLegacy {
    /// Loads `backbone.features.{0,4,8,11,14}` (+ BN at +1), folding the BNs.
    pub fn load(width_mult: f64, w: &mut Weights) -> Result<Self> {
        let ch: Vec<usize> = [3usize, 96, 256, 384, 384, 256]
            .iter()
            .map(|&c| {
                if c == 3 {
                    3
                } else {
                    (c as f64 * width_mult) as usize
                }
            })
            .collect();
        let spec = [(0, 11, 2), (4, 5, 1), (8, 3, 1), (11, 3, 1), (14, 3, 1)];
        let mut convs = Vec::new();
        for (i, &(idx, k, s)) in spec.iter().enumerate() {
            let name = format!("backbone.features.{idx}");
            let bn = format!("backbone.features.{}", idx + 1);
            convs.push((
                name.clone(),
                w.conv_bn(&name, &bn, ch[i], ch[i + 1], k, s, 0, 1, 1, true)?,
            ));
        }
        Ok(AlexNetLegacy { convs, out: ch[5] })
    }
}

impl Backbone for AlexNetLegacy {
    fn forward(&self, x: Signal, r: &mut Runner<'_>) -> Result<Vec<Signal>> {
        let mut x = x;
        for (i, (name, conv)) in self.convs.iter().enumerate() {
            if i == 4 {
                return Ok(vec![r.linear(name, &x, conv)?]);
            }
            let mut cur = r.conv(name, &x, conv)?;
            if i < 2 {
                cur = r.max_pool_current(name, cur, POOL)?;
            }
            x = r.fire(name, cur, Act::Relu)?;
        }
        Ok(vec![x])
    }
    fn out_channels(&self) -> Vec<usize> {
        vec![self.out]
    }
}
