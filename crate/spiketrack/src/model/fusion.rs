//! The RGB-DVS fusion module (Qu et al., Sec. III-B): a mask from the motion map multiplies the RGB
//! crop before the backbone's first IF layer.
//!
//! For a motion crop `D` (`N x N`, `N = 127`, values 0..255; a search crop is first resampled to
//! `N` with PyTorch's `nearest`) and `d = D / 255`:
//! * **branch 1, attention** (rows as tokens, embedding dimension `N`):
//!   `Q = d W_q^T + b_q`, `K = d W_k^T + b_k`, `V = d W_v^T + b_v`,
//!   `a = LayerNorm(softmax(Q K^T / sqrt(N)) V)` (over each row, `eps = 1e-5`, affine);
//! * **branch 2, reverse attention** (the background probability, PraNet's `1 - sigmoid`):
//!   `r = 1 - sigmoid(alpha d + beta)` (a 1x1 conv with one channel);
//! * **channel attention** on `c = [a, r]` (2 channels): `s = ReLU(W avg(c) + b) + ReLU(W max(c) + b)`
//!   with one shared 1x1 conv `W` (2 -> 2), average and max pooled over the map (CBAM's form);
//! * **mask**: `x_DVS = sigmoid(s_0 a) + sigmoid(s_1 r)`, in `(0, 2)`;
//! * **output**: `x_fea = x_DVS * x_RGB` per pixel and channel (the mask resampled back to the crop
//!   side with `nearest` for search crops).
//!
//! Choices where the paper is silent, kept identical in `models/reference/fusion_ref.py`: the reverse
//! branch acts on the motion map itself (not on branch 1), with a learned scale and offset; the
//! channel weights enter through a sigmoid of `s_k c_k` so that `W = 0, b = 0` gives a mask of
//! exactly 1: an untrained fusion is the identity, so training can start from an RGB tracker.
//!
//! Weights (`fusion.` prefix, PyTorch names): `attention.{query,key,value}.{weight [N, N], bias [N]}`,
//! `norm.{weight, bias} [N]`, `reverse.{weight [1, 1, 1, 1], bias [1]}`,
//! `channel.{weight [2, 2, 1, 1], bias [2]}`.
//!
//! Cost (MACs): `3 N^3` (projections) `+ 2 N^3` (scores and `A V`) `+ 10 N^2` (scaling, softmax
//! normalisation, layer norm 2, reverse 1, pooling 2, channel weighting 2, sum 1), plus 3 per pixel
//! of the RGB crop for `x_fea`.

use crate::energy::{LayerOps, OpCounts};
use crate::error::{Error, Result};
use crate::model::weights::Weights;
use crate::nn::activation::at_least;
use crate::nn::gemm::{matmul, transpose};
use ndarray::{Array2, Array3};

/// Fusion settings in the model config.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionConfig {
    /// Side `N` of the attention map (the paper: 127, the template size).
    pub size: usize,
}

/// The loaded module.
#[derive(Debug, Clone)]
pub struct Fusion {
    n: usize,
    wq_t: Vec<f32>,
    bq: Vec<f32>,
    wk_t: Vec<f32>,
    bk: Vec<f32>,
    wv_t: Vec<f32>,
    bv: Vec<f32>,
    ln_w: Vec<f32>,
    ln_b: Vec<f32>,
    rev: (f32, f32),
    ch_w: [f32; 4],
    ch_b: [f32; 2],
}

/// What the mask computation leaves besides the mask (for tests and views).
#[derive(Debug, Clone)]
pub struct MaskParts {
    /// Branch 1 after layer norm.
    pub attention: Array2<f32>,
    /// Branch 2.
    pub reverse: Array2<f32>,
    /// Channel-attention weights `s`.
    pub channel: [f32; 2],
    /// `x_DVS`.
    pub mask: Array2<f32>,
}

/// PyTorch's `nearest` source index (`F.interpolate(mode='nearest')`): `out == in` copies,
/// `out == 2 in` halves, otherwise `min(floor(i * (in / out as f32)), in - 1)`.
pub fn nearest_index(i: usize, input: usize, output: usize) -> usize {
    if output == input {
        i
    } else if output == 2 * input {
        i >> 1
    } else {
        let scale = input as f32 / output as f32;
        ((i as f32 * scale).floor() as usize).min(input.saturating_sub(1))
    }
}

/// Resamples a square map to `out x out` with [`nearest_index`].
pub fn resize_nearest(a: &Array2<f32>, out: usize) -> Array2<f32> {
    let (h, w) = a.dim();
    let ys: Vec<usize> = (0..out).map(|i| nearest_index(i, h, out)).collect();
    let xs: Vec<usize> = (0..out).map(|i| nearest_index(i, w, out)).collect();
    Array2::from_shape_fn((out, out), |(y, x)| a[[ys[y], xs[x]]])
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl Fusion {
    /// Loads `fusion.*` from `w`.
    pub fn load(cfg: &FusionConfig, w: &mut Weights) -> Result<Fusion> {
        let n = cfg.size;
        if n == 0 {
            return Err(Error::Config("fusion.size must be positive".into()));
        }
        let mut t = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let s: Vec<Option<usize>> = shape.iter().map(|&v| Some(v)).collect();
            Ok(w.take(&format!("fusion.{name}"), &s)?.data)
        };
        let wq = t("attention.query.weight", &[n, n])?;
        let bq = t("attention.query.bias", &[n])?;
        let wk = t("attention.key.weight", &[n, n])?;
        let bk = t("attention.key.bias", &[n])?;
        let wv = t("attention.value.weight", &[n, n])?;
        let bv = t("attention.value.bias", &[n])?;
        let ln_w = t("norm.weight", &[n])?;
        let ln_b = t("norm.bias", &[n])?;
        let rw = t("reverse.weight", &[1, 1, 1, 1])?;
        let rb = t("reverse.bias", &[1])?;
        let cw = t("channel.weight", &[2, 2, 1, 1])?;
        let cb = t("channel.bias", &[2])?;
        Ok(Fusion {
            n,
            wq_t: transpose(&wq, n, n),
            bq,
            wk_t: transpose(&wk, n, n),
            bk,
            wv_t: transpose(&wv, n, n),
            bv,
            ln_w,
            ln_b,
            rev: (rw[0], rb[0]),
            ch_w: [cw[0], cw[1], cw[2], cw[3]],
            ch_b: [cb[0], cb[1]],
        })
    }

    /// Side of the attention map.
    pub fn size(&self) -> usize {
        self.n
    }

    /// MACs of one mask.
    pub fn mask_macs(&self) -> u64 {
        let n = self.n as u64;
        5 * n * n * n + 10 * n * n
    }

    /// The mask `x_DVS` of a motion crop already at `N x N` (values 0..255).
    pub fn mask(&self, motion: &Array2<f32>) -> Result<MaskParts> {
        let n = self.n;
        if motion.dim() != (n, n) {
            return Err(Error::Shape {
                op: "fusion",
                detail: format!(
                    "motion crop is {:?}, the fusion map is {n}x{n}",
                    motion.dim()
                ),
            });
        }
        let d: Vec<f32> = motion.iter().map(|&v| v / 255.0).collect();
        // nn.Linear: x W^T + b, with W^T stored at load
        let q = matmul(&d, &self.wq_t, n, n, n, Some(&self.bq));
        let k = matmul(&d, &self.wk_t, n, n, n, Some(&self.bk));
        let v = matmul(&d, &self.wv_t, n, n, n, Some(&self.bv));
        let mut s = matmul(&q, &transpose(&k, n, n), n, n, n, None);
        let scale = 1.0 / (n as f32).sqrt();
        for row in s.chunks_exact_mut(n) {
            let mut mx = f32::NEG_INFINITY;
            for x in row.iter_mut() {
                *x *= scale;
                mx = at_least(*x, mx);
            }
            let mut sum = 0f32;
            for x in row.iter_mut() {
                *x = (*x - mx).exp();
                sum += *x;
            }
            for x in row.iter_mut() {
                *x /= sum;
            }
        }
        let mut o = matmul(&s, &v, n, n, n, None);
        for row in o.chunks_exact_mut(n) {
            let mean = row.iter().sum::<f32>() / n as f32;
            let var = row.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n as f32;
            let inv = 1.0 / (var + 1e-5).sqrt();
            for (j, x) in row.iter_mut().enumerate() {
                *x = (*x - mean) * inv * self.ln_w[j] + self.ln_b[j];
            }
        }
        let r: Vec<f32> = d
            .iter()
            .map(|&x| 1.0 - sigmoid(self.rev.0 * x + self.rev.1))
            .collect();
        let stats = |c: &[f32]| {
            let avg = c.iter().sum::<f32>() / c.len() as f32;
            let mx = c.iter().fold(f32::NEG_INFINITY, |m, &x| at_least(x, m));
            (avg, mx)
        };
        let (a_avg, a_max) = stats(&o);
        let (r_avg, r_max) = stats(&r);
        let w = &self.ch_w;
        let fc = |x0: f32, x1: f32, o: usize| {
            at_least(w[2 * o] * x0 + w[2 * o + 1] * x1 + self.ch_b[o], 0.0)
        };
        let ch = [
            fc(a_avg, r_avg, 0) + fc(a_max, r_max, 0),
            fc(a_avg, r_avg, 1) + fc(a_max, r_max, 1),
        ];
        let mask: Vec<f32> = o
            .iter()
            .zip(&r)
            .map(|(&a, &b)| sigmoid(ch[0] * a) + sigmoid(ch[1] * b))
            .collect();
        let shape = (n, n);
        let arr = |v: Vec<f32>| {
            Array2::from_shape_vec(shape, v).map_err(|e| Error::Shape {
                op: "fusion",
                detail: e.to_string(),
            })
        };
        Ok(MaskParts {
            attention: arr(o)?,
            reverse: arr(r)?,
            channel: ch,
            mask: arr(mask)?,
        })
    }

    /// Fuses an RGB crop (`[3, S, S]`, taken and scaled in place) with the motion crop of the same
    /// window (`S x S`, 0..255): returns `x_fea`, the mask at `N x N`, and the operations.
    pub fn apply(
        &self,
        rgb: Array3<f32>,
        motion: &Array2<f32>,
    ) -> Result<(Array3<f32>, Array2<f32>, OpCounts)> {
        let (c, h, w) = rgb.dim();
        if motion.dim() != (h, w) || h != w {
            return Err(Error::Shape {
                op: "fusion",
                detail: format!(
                    "RGB crop {:?} and motion crop {:?} differ",
                    rgb.dim(),
                    motion.dim()
                ),
            });
        }
        let parts = if h == self.n {
            self.mask(motion)?
        } else {
            self.mask(&resize_nearest(motion, self.n))?
        };
        let resized;
        let full = if h == self.n {
            &parts.mask
        } else {
            resized = resize_nearest(&parts.mask, h);
            &resized
        };
        let mut out = rgb;
        for mut plane in out.outer_iter_mut() {
            plane.zip_mut_with(full, |x, &m| *x *= m);
        }
        let ops = OpCounts {
            layers: vec![LayerOps {
                name: "fusion".into(),
                macs: self.mask_macs() + (c * h * w) as u64,
                timesteps: 1,
                ..LayerOps::default()
            }],
        };
        Ok((out, parts.mask, ops))
    }
}

/// A mask in `(0, 2)` as grey bytes (`255 m / 2`), for people.
pub fn mask_to_grey(mask: &Array2<f32>) -> Vec<u8> {
    mask.iter()
        .map(|&m| (m * 127.5).round().clamp(0.0, 255.0) as u8)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::Tensor;
    use std::collections::BTreeMap;

    /// A module of side `n` with every tensor from `f(name, index)`.
    pub(crate) fn module(n: usize, f: impl Fn(&str, usize) -> f32) -> Fusion {
        let mut t = BTreeMap::new();
        let mut put = |name: &str, shape: Vec<usize>| {
            let len = shape.iter().product();
            let data = (0..len).map(|i| f(name, i)).collect();
            t.insert(format!("fusion.{name}"), Tensor { shape, data });
        };
        for p in ["query", "key", "value"] {
            put(&format!("attention.{p}.weight"), vec![n, n]);
            put(&format!("attention.{p}.bias"), vec![n]);
        }
        put("norm.weight", vec![n]);
        put("norm.bias", vec![n]);
        put("reverse.weight", vec![1, 1, 1, 1]);
        put("reverse.bias", vec![1]);
        put("channel.weight", vec![2, 2, 1, 1]);
        put("channel.bias", vec![2]);
        let bytes = Weights::to_safetensors(&t).unwrap();
        let mut w = Weights::from_safetensors(&bytes).unwrap();
        Fusion::load(&FusionConfig { size: n }, &mut w).unwrap()
    }

    #[test]
    fn nearest_matches_pytorch_rules() {
        // 255 -> 127: floor(i * 2.00787...) ; 127 -> 255: floor(i * 0.498...)
        assert_eq!(nearest_index(0, 255, 127), 0);
        assert_eq!(nearest_index(1, 255, 127), 2);
        assert_eq!(nearest_index(126, 255, 127), 252);
        assert_eq!(nearest_index(254, 127, 255), 126);
        assert_eq!(nearest_index(5, 4, 8), 2);
        assert_eq!(nearest_index(3, 4, 4), 3);
        let a = Array2::from_shape_fn((3, 3), |(y, x)| (y * 3 + x) as f32);
        let b = resize_nearest(&a, 6);
        assert_eq!(b[[5, 5]], 8.0);
        assert_eq!(b[[2, 3]], 4.0);
    }

    #[test]
    fn zero_channel_weights_make_the_identity() {
        let f = module(9, |name, i| {
            if name.starts_with("channel") {
                0.0
            } else {
                ((i * 37 % 11) as f32 - 5.0) * 0.1
            }
        });
        let motion = Array2::from_shape_fn(
            (17, 17),
            |(y, x)| if (x + y) % 3 == 0 { 255.0 } else { 0.0 },
        );
        let rgb = Array3::from_shape_fn((3, 17, 17), |(c, y, x)| (c * 50 + y + x) as f32);
        let (out, mask, ops) = f.apply(rgb.clone(), &motion).unwrap();
        assert!(mask.iter().all(|&m| m == 1.0));
        assert_eq!(out, rgb);
        assert_eq!(ops.macs(), f.mask_macs() + 3 * 17 * 17);
    }

    #[test]
    fn branches_follow_their_formulas() {
        let n = 5;
        let f = module(n, |name, i| match name {
            "reverse.weight" => 2.0,
            "reverse.bias" => -1.0,
            "channel.weight" => [1.0, 0.5, -1.0, 2.0][i],
            "channel.bias" => [0.1, 0.2][i],
            "norm.weight" => 1.0,
            "norm.bias" => 0.0,
            _ => ((i * 13 % 7) as f32 - 3.0) * 0.2,
        });
        let motion = Array2::from_shape_fn((n, n), |(y, x)| if x == y { 255.0 } else { 0.0 });
        let p = f.mask(&motion).unwrap();
        // reverse: 1 - sigmoid(2 d - 1)
        assert!((p.reverse[[0, 0]] - (1.0 - sigmoid(1.0))).abs() < 1e-6);
        assert!((p.reverse[[0, 1]] - (1.0 - sigmoid(-1.0))).abs() < 1e-6);
        // layer norm with unit affine: each row has mean 0 and variance ~1
        for row in p.attention.rows() {
            let m: f32 = row.iter().sum::<f32>() / n as f32;
            let v: f32 = row.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / n as f32;
            assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-3, "{m} {v}");
        }
        // channel attention from the pooled statistics
        let avg = |a: &Array2<f32>| a.iter().sum::<f32>() / a.len() as f32;
        let max = |a: &Array2<f32>| a.iter().cloned().fold(f32::MIN, f32::max);
        let (aa, am, ra, rm) = (
            avg(&p.attention),
            max(&p.attention),
            avg(&p.reverse),
            max(&p.reverse),
        );
        let s0 = (aa + 0.5 * ra + 0.1).max(0.0) + (am + 0.5 * rm + 0.1).max(0.0);
        let s1 = (-aa + 2.0 * ra + 0.2).max(0.0) + (-am + 2.0 * rm + 0.2).max(0.0);
        assert!((p.channel[0] - s0).abs() < 1e-5 && (p.channel[1] - s1).abs() < 1e-5);
        let want = sigmoid(s0 * p.attention[[2, 3]]) + sigmoid(s1 * p.reverse[[2, 3]]);
        assert!((p.mask[[2, 3]] - want).abs() < 1e-6);
        assert!(p.mask.iter().all(|&m| m > 0.0 && m < 2.0));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
        /// For any weights and any motion crop the mask lies in `(0, 2)`, and `x_fea` is the RGB
        /// crop scaled pixel-wise by the (resampled) mask.
        #[test]
        fn mask_is_bounded_and_scales_rgb(seed in 0u64..10_000, side in 6usize..20, scale in 0.01f32..3.0) {
            let mut r = crate::motion::rng::SplitMix64::new(seed);
            let vals: Vec<f32> = (0..4000).map(|_| (r.normal() as f32) * scale).collect();
            let f = module(5, |name, i| vals[(name.len() * 131 + i) % vals.len()]);
            let motion = Array2::from_shape_fn((side, side), |_| if r.uniform() < 0.3 { 255.0 } else { (r.uniform() * 255.0) as f32 });
            let rgb = Array3::from_shape_fn((3, side, side), |_| (r.uniform() * 255.0) as f32);
            let (out, mask, _) = f.apply(rgb.clone(), &motion).unwrap();
            proptest::prop_assert!(mask.iter().all(|&m| (0.0..=2.0).contains(&m)));
            let full = resize_nearest(&mask, side);
            for c in 0..3 {
                for y in 0..side {
                    for x in 0..side {
                        proptest::prop_assert_eq!(out[[c, y, x]], rgb[[c, y, x]] * full[[y, x]]);
                    }
                }
            }
        }
    }

    #[test]
    fn bad_shapes_are_errors() {
        let f = module(4, |_, _| 0.1);
        assert!(f.mask(&Array2::zeros((3, 4))).is_err());
        assert!(f
            .apply(Array3::zeros((3, 8, 8)), &Array2::zeros((7, 8)))
            .is_err());
        let mut w = Weights::default();
        assert!(matches!(
            Fusion::load(&FusionConfig { size: 4 }, &mut w),
            Err(Error::MissingTensor(_))
        ));
    }
}
