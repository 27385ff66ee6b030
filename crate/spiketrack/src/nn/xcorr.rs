//! pysot's depthwise cross-correlation (`xcorr_depthwise`).
//!
//! `y[c, i, j] = sum_{u, v} z[c, u, v] * x[c, i + u, j + v]`: the template features `z` act as one
//! `k x k` kernel per channel over the search features `x` (a depthwise conv without padding).

use crate::error::{Error, Result};
use crate::nn::Conv2d;
use ndarray::{Array3, Array4};

/// The template features as a depthwise convolution (built once per template).
pub fn xcorr_kernel(z: &Array3<f32>) -> Result<Conv2d> {
    let (c, kh, kw) = z.dim();
    let w = Array4::from_shape_vec((c, 1, kh, kw), z.iter().cloned().collect()).map_err(|e| {
        Error::Shape {
            op: "xcorr",
            detail: e.to_string(),
        }
    })?;
    Conv2d::new(w, None, 1, 0, 1, c)
}

/// Depthwise cross-correlation of search features `x` with template features `z`.
///
/// ```
/// use ndarray::Array3;
/// use spiketrack::nn::xcorr_depthwise;
/// let z = Array3::from_elem((1, 2, 2), 1.0);
/// let x = Array3::from_shape_vec((1, 2, 3), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
/// assert_eq!(xcorr_depthwise(&x, &z).unwrap().into_raw_vec_and_offset().0, vec![12.0, 16.0]);
/// ```
pub fn xcorr_depthwise(x: &Array3<f32>, z: &Array3<f32>) -> Result<Array3<f32>> {
    if x.dim().0 != z.dim().0 {
        return Err(Error::Shape {
            op: "xcorr",
            detail: format!("search {:?} vs template {:?}", x.dim(), z.dim()),
        });
    }
    xcorr_kernel(z)?.forward(x)
}
