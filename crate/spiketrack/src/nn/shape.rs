//! Shape operations: residual add and pysot's centre crop.

use crate::error::{Error, Result};
use ndarray::{s, Array3};

/// Element-wise `a + b` of two tensors of equal shape.
pub fn add(a: &Array3<f32>, b: &Array3<f32>) -> Result<Array3<f32>> {
    if a.dim() != b.dim() {
        return Err(Error::Shape {
            op: "add",
            detail: format!("{:?} + {:?}", a.dim(), b.dim()),
        });
    }
    Ok(a + b)
}

/// pysot's `AdjustLayer` crop: when the map is narrower than 20, keep the centre `size x size`
/// (`l = (W - size) / 2`, `x[:, l:l+size, l:l+size]`); wider maps pass unchanged. Returns the kept
/// window's offset too, so spiking layers can apply it as synaptic inhibition.
///
/// ```
/// use ndarray::Array3;
/// use spiketrack::nn::centre_crop;
/// let x = Array3::<f32>::zeros((2, 15, 15));
/// assert_eq!(centre_crop(&x, 7).unwrap().dim(), (2, 7, 7));
/// assert_eq!(centre_crop(&Array3::<f32>::zeros((2, 31, 31)), 7).unwrap().dim(), (2, 31, 31));
/// ```
pub fn centre_crop(x: &Array3<f32>, size: usize) -> Result<Array3<f32>> {
    match crop_window(x.dim().1, x.dim().2, size)? {
        None => Ok(x.clone()),
        Some(l) => Ok(x.slice(s![.., l..l + size, l..l + size]).to_owned()),
    }
}

/// The crop's top-left offset `l` when pysot crops (width < 20), else `None`.
pub fn crop_window(h: usize, w: usize, size: usize) -> Result<Option<usize>> {
    if w >= 20 {
        return Ok(None);
    }
    if h < size || w < size {
        return Err(Error::Shape {
            op: "centre crop",
            detail: format!("{h}x{w} smaller than {size}"),
        });
    }
    Ok(Some((w - size) / 2))
}
