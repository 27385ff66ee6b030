//! Batch normalisation (inference form) and its folding into the preceding convolution.
//!
//! `BN(y) = gamma (y - mu) / sqrt(var + eps) + beta`. Folded into `y = W x + b`:
//! `W' = W * gamma / sigma`, `b' = (b - mu) * gamma / sigma + beta`, `sigma = sqrt(var + eps)`.

use crate::error::{Error, Result};
use crate::nn::Conv2d;
use ndarray::{Array1, Axis};

/// BatchNorm2d statistics and affine parameters, per channel.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchNorm {
    /// Scale `gamma`.
    pub gamma: Array1<f32>,
    /// Shift `beta`.
    pub beta: Array1<f32>,
    /// Running mean `mu`.
    pub mean: Array1<f32>,
    /// Running variance `var`.
    pub var: Array1<f32>,
    /// `eps` (PyTorch's default is 1e-5).
    pub eps: f32,
}

impl BatchNorm {
    /// Folds this BN into `conv` (which must have as many output channels as the BN has).
    ///
    /// ```
    /// use ndarray::{arr1, Array3, Array4};
    /// use spiketrack::nn::{BatchNorm, Conv2d};
    /// let conv = Conv2d::new(Array4::from_elem((1, 1, 1, 1), 2.0), None, 1, 0, 1, 1).unwrap();
    /// let bn = BatchNorm { gamma: arr1(&[3.0]), beta: arr1(&[1.0]), mean: arr1(&[4.0]), var: arr1(&[1.0]), eps: 0.0 };
    /// let folded = bn.fold_into(conv).unwrap();
    /// // 3 * (2 * 5 - 4) / 1 + 1 = 19
    /// assert_eq!(folded.forward(&Array3::from_elem((1, 1, 1), 5.0)).unwrap()[[0, 0, 0]], 19.0);
    /// ```
    pub fn fold_into(&self, mut conv: Conv2d) -> Result<Conv2d> {
        let co = conv.out_channels();
        if [
            self.gamma.len(),
            self.beta.len(),
            self.mean.len(),
            self.var.len(),
        ]
        .iter()
        .any(|&n| n != co)
        {
            return Err(Error::Shape {
                op: "batch-norm fold",
                detail: format!("BN has {} channels, conv {co}", self.gamma.len()),
            });
        }
        let mut bias = conv.bias.take().unwrap_or_else(|| Array1::zeros(co));
        for (o, mut w) in conv.weight.axis_iter_mut(Axis(0)).enumerate() {
            let scale = self.gamma[o] / (self.var[o] + self.eps).sqrt();
            w.mapv_inplace(|v| v * scale);
            bias[o] = (bias[o] - self.mean[o]) * scale + self.beta[o];
        }
        conv.bias = Some(bias);
        Ok(conv)
    }
}
