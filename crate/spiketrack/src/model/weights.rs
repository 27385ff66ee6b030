//! Named tensors from safetensors bytes (no I/O: the caller reads the file), with shape checks.
//! Tensor names are PyTorch `state_dict` keys (pysot's for pysot architectures).

use crate::error::{Error, Result};
use crate::nn::{BatchNorm, Conv2d};
use crate::snn::{Corrections, Thresholds};
use ndarray::{Array1, Array4};
use std::collections::BTreeMap;

/// Prefix of the tensors holding SNN thresholds: `snn.threshold.<site>`, one value per channel.
pub const THRESHOLD_PREFIX: &str = "snn.threshold.";
/// Prefix of the time-stepped gain corrections: `snn.gain.<site>` ([`Corrections`]).
pub const GAIN_PREFIX: &str = "snn.gain.";
/// Prefix of the time-stepped bias corrections: `snn.bias.<site>` ([`Corrections`]).
pub const BIAS_PREFIX: &str = "snn.bias.";
/// Prefix of the time-stepped potential corrections: `snn.potential.<site>` ([`Corrections`]).
pub const POTENTIAL_PREFIX: &str = "snn.potential.";

/// A tensor: shape and row-major f32 data.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// All tensors of a weights file, taken by name while a network is built.
#[derive(Debug, Clone, Default)]
pub struct Weights {
    tensors: BTreeMap<String, Tensor>,
}

fn to_f32(name: &str, dtype: safetensors::Dtype, bytes: &[u8]) -> Result<Vec<f32>> {
    use safetensors::Dtype;
    let v: Vec<f32> = match dtype {
        Dtype::F32 => bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Dtype::F64 => bytes
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
            .collect(),
        Dtype::F16 => bytes
            .chunks_exact(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect(),
        Dtype::BF16 => bytes
            .chunks_exact(2)
            .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16))
            .collect(),
        Dtype::U8 => bytes.iter().map(|&b| b as f32).collect(),
        Dtype::I64 => bytes
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
            .collect(),
        other => {
            return Err(Error::TensorDtype {
                name: name.to_string(),
                dtype: format!("{other:?}"),
            })
        }
    };
    Ok(v)
}

fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, f) => {
            // subnormal: normalise
            let mut e = 127 - 15 + 1;
            let mut f = f;
            while f & 0x400 == 0 {
                f <<= 1;
                e -= 1;
            }
            sign | ((e as u32) << 23) | ((f & 0x3ff) << 13)
        }
        (0x1f, f) => sign | 0x7f80_0000 | (f << 13),
        (e, f) => sign | ((e + 127 - 15) << 23) | (f << 13),
    };
    f32::from_bits(bits)
}

impl Weights {
    /// Parses a safetensors buffer. Truncated or corrupt files, unsupported dtypes, NaN/inf values
    /// and SNN thresholds (`snn.threshold.*`) <= 0 are errors; `num_batches_tracked` counters (PyTorch BN bookkeeping) are skipped.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Weights> {
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| Error::CorruptWeights(e.to_string()))?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            if name.ends_with("num_batches_tracked") {
                continue;
            }
            let data = to_f32(&name, view.dtype(), view.data())?;
            let n: usize = view.shape().iter().product();
            if data.len() != n {
                return Err(Error::CorruptWeights(format!(
                    "tensor `{name}` holds {} values for shape {:?}",
                    data.len(),
                    view.shape()
                )));
            }
            if let Some(index) = data.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFiniteWeight { name, index });
            }
            if name.starts_with(THRESHOLD_PREFIX) {
                if let Some(index) = data.iter().position(|&v| v <= 0.0) {
                    let value = data[index];
                    return Err(Error::BadThreshold { name, index, value });
                }
            }
            tensors.insert(
                name,
                Tensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(Weights { tensors })
    }

    /// Serialises tensors (f32) to safetensors bytes.
    pub fn to_safetensors(tensors: &BTreeMap<String, Tensor>) -> Result<Vec<u8>> {
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
            .iter()
            .map(|(k, t)| {
                (
                    k.clone(),
                    t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                    t.shape.clone(),
                )
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(k, b, s)| {
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                    .map(|v| (k.clone(), v))
                    .map_err(|e| Error::CorruptWeights(e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        safetensors::serialize(views, None).map_err(|e| Error::CorruptWeights(e.to_string()))
    }

    /// `weights` (safetensors bytes) with every tensor under each `prefix` replaced by one
    /// `prefix<site>` vector per entry of its map (an empty map drops the prefix's tensors): how a
    /// calibration writes its thresholds or biases; every other tensor is kept as it is.
    pub fn with_sites(
        weights: &[u8],
        replace: &[(&str, &BTreeMap<String, Vec<f32>>)],
    ) -> Result<Vec<u8>> {
        let mut parsed = Weights::from_safetensors(weights)?;
        let mut tensors = std::mem::take(&mut parsed.tensors);
        tensors.retain(|name, _| !replace.iter().any(|(p, _)| name.starts_with(p)));
        for (prefix, sites) in replace {
            for (site, v) in sites.iter() {
                let t = Tensor {
                    shape: vec![v.len()],
                    data: v.clone(),
                };
                tensors.insert(format!("{prefix}{site}"), t);
            }
        }
        Weights::to_safetensors(&tensors)
    }

    /// Names of the tensors not taken yet.
    pub fn remaining(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(|s| s.as_str())
    }

    /// Whether a tensor named `name` exists.
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// Takes tensor `name`, checking its shape (`None` in `shape` = any size on that axis).
    pub fn take(&mut self, name: &str, shape: &[Option<usize>]) -> Result<Tensor> {
        let t = self
            .tensors
            .remove(name)
            .ok_or_else(|| Error::MissingTensor(name.to_string()))?;
        let ok = t.shape.len() == shape.len()
            && t.shape
                .iter()
                .zip(shape)
                .all(|(a, b)| b.is_none_or(|b| *a == b));
        if !ok {
            return Err(Error::TensorShape {
                name: name.to_string(),
                expected: shape.iter().map(|s| s.unwrap_or(0)).collect(),
                actual: t.shape,
            });
        }
        Ok(t)
    }

    fn vector(&mut self, name: &str, n: usize) -> Result<Array1<f32>> {
        Ok(Array1::from_vec(self.take(name, &[Some(n)])?.data))
    }

    /// A convolution `prefix.weight` (`[C_out, C_in / groups, k, k]`) and, if `bias`, `prefix.bias`.
    #[allow(clippy::too_many_arguments)]
    pub fn conv(
        &mut self,
        prefix: &str,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        padding: usize,
        dilation: usize,
        groups: usize,
        bias: bool,
    ) -> Result<Conv2d> {
        if groups == 0 || c_in % groups != 0 {
            return Err(Error::Config(format!(
                "{prefix}: {c_in} channels in {groups} groups"
            )));
        }
        let name = format!("{prefix}.weight");
        let t = self.take(&name, &[Some(c_out), Some(c_in / groups), Some(k), Some(k)])?;
        let w = Array4::from_shape_vec((c_out, c_in / groups, k, k), t.data)
            .map_err(|e| Error::CorruptWeights(e.to_string()))?;
        let b = if bias {
            Some(self.vector(&format!("{prefix}.bias"), c_out)?)
        } else {
            None
        };
        Conv2d::new(w, b, stride, padding, dilation, groups)
    }

    /// BatchNorm2d `prefix.{weight, bias, running_mean, running_var}` (eps 1e-5).
    pub fn batch_norm(&mut self, prefix: &str, c: usize) -> Result<BatchNorm> {
        Ok(BatchNorm {
            gamma: self.vector(&format!("{prefix}.weight"), c)?,
            beta: self.vector(&format!("{prefix}.bias"), c)?,
            mean: self.vector(&format!("{prefix}.running_mean"), c)?,
            var: self.vector(&format!("{prefix}.running_var"), c)?,
            eps: 1e-5,
        })
    }

    /// A conv (no bias) followed by BN, folded into one conv.
    #[allow(clippy::too_many_arguments)]
    pub fn conv_bn(
        &mut self,
        conv: &str,
        bn: &str,
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        padding: usize,
        dilation: usize,
        groups: usize,
        bias: bool,
    ) -> Result<Conv2d> {
        let c = self.conv(
            conv, c_in, c_out, k, stride, padding, dilation, groups, bias,
        )?;
        self.batch_norm(bn, c_out)?.fold_into(c)
    }

    /// Takes every `snn.threshold.*` tensor.
    pub fn take_thresholds(&mut self) -> Thresholds {
        Thresholds(self.take_prefixed(THRESHOLD_PREFIX))
    }

    /// Takes every `snn.gain.*`, `snn.bias.*` and `snn.potential.*` tensor (the time-stepped
    /// corrections).
    pub fn take_corrections(&mut self) -> Corrections {
        Corrections {
            gain: self.take_prefixed(GAIN_PREFIX),
            bias: self.take_prefixed(BIAS_PREFIX),
            potential: self.take_prefixed(POTENTIAL_PREFIX),
        }
    }

    /// Takes every tensor named `prefix<site>`, by site, flattened.
    fn take_prefixed(&mut self, prefix: &str) -> BTreeMap<String, Vec<f32>> {
        let names: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| k.starts_with(prefix))
            .cloned()
            .collect();
        let mut out = BTreeMap::new();
        for n in names {
            if let Some(t) = self.tensors.remove(&n) {
                out.insert(n[prefix.len()..].to_string(), t.data);
            }
        }
        out
    }

    /// Takes a tensor of any shape.
    pub fn take_any(&mut self, name: &str) -> Result<Tensor> {
        self.tensors
            .remove(name)
            .ok_or_else(|| Error::MissingTensor(name.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_decoding() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert!(f16_to_f32(0x7c00).is_infinite());
    }

    #[test]
    fn a_calibration_replaces_its_prefix_and_keeps_the_rest() {
        let t = |v: Vec<f32>| Tensor {
            shape: vec![v.len()],
            data: v,
        };
        let m: BTreeMap<String, Tensor> = [
            ("conv.weight", t(vec![1.0, 2.0])),
            ("snn.bias.a", t(vec![0.1])),
            ("snn.bias.old", t(vec![0.2])),
            ("snn.threshold.a", t(vec![3.0])),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let bytes = Weights::to_safetensors(&m).unwrap();
        let new: BTreeMap<String, Vec<f32>> =
            [("a".to_string(), vec![0.5]), ("b".to_string(), vec![0.6])].into();
        let out = Weights::with_sites(&bytes, &[(BIAS_PREFIX, &new)]).unwrap();
        let mut w = Weights::from_safetensors(&out).unwrap();
        let names: Vec<&str> = w.remaining().collect();
        assert_eq!(
            names,
            ["conv.weight", "snn.bias.a", "snn.bias.b", "snn.threshold.a"]
        );
        assert_eq!(w.take_any("snn.bias.a").unwrap().data, [0.5]);
        assert_eq!(w.take_any("conv.weight").unwrap().data, [1.0, 2.0]);
        let dropped = Weights::with_sites(&bytes, &[(BIAS_PREFIX, &BTreeMap::new())]).unwrap();
        assert_eq!(
            Weights::from_safetensors(&dropped)
                .unwrap()
                .remaining()
                .count(),
            2
        );
        assert!(Weights::with_sites(b"junk", &[]).is_err());
    }

    #[test]
    fn roundtrip_and_errors() {
        let mut m = BTreeMap::new();
        m.insert(
            "a.weight".to_string(),
            Tensor {
                shape: vec![2, 1, 1, 1],
                data: vec![1.0, 2.0],
            },
        );
        let bytes = Weights::to_safetensors(&m).unwrap();
        let mut w = Weights::from_safetensors(&bytes).unwrap();
        assert!(matches!(
            w.clone().take("a.weight", &[Some(3), None, None, None]),
            Err(Error::TensorShape { .. })
        ));
        assert!(matches!(w.take("b", &[]), Err(Error::MissingTensor(_))));
        assert!(w.conv("a", 1, 2, 1, 1, 0, 1, 1, false).is_ok());
        assert!(matches!(
            Weights::from_safetensors(&bytes[..bytes.len() - 1]),
            Err(Error::CorruptWeights(_))
        ));
        m.insert(
            "nan".into(),
            Tensor {
                shape: vec![1],
                data: vec![f32::NAN],
            },
        );
        let bytes = Weights::to_safetensors(&m).unwrap();
        assert!(matches!(
            Weights::from_safetensors(&bytes),
            Err(Error::NonFiniteWeight { .. })
        ));
        m.remove("nan");
        for bad in [0.0, -1.0] {
            m.insert(
                format!("{THRESHOLD_PREFIX}site"),
                Tensor {
                    shape: vec![2],
                    data: vec![1.0, bad],
                },
            );
            let bytes = Weights::to_safetensors(&m).unwrap();
            assert!(matches!(
                Weights::from_safetensors(&bytes),
                Err(Error::BadThreshold { index: 1, .. })
            ));
        }
    }
}
