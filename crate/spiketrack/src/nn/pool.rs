//! Max and average pooling (PyTorch semantics: implicit -inf / zero padding, floor mode).

use crate::error::{Error, Result};
use crate::nn::activation::at_least;
use ndarray::Array3;

/// Pooling window geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pool {
    /// Window side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Padding on each side.
    pub padding: usize,
}

impl Pool {
    /// Output size `(H + 2p - k) / s + 1`.
    pub fn out_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        if self.kernel == 0 || self.stride == 0 || 2 * self.padding > self.kernel {
            return Err(Error::Shape {
                op: "pool",
                detail: format!("{self:?}"),
            });
        }
        if h + 2 * self.padding < self.kernel || w + 2 * self.padding < self.kernel {
            return Err(Error::Shape {
                op: "pool",
                detail: format!("input {h}x{w} smaller than window {}", self.kernel),
            });
        }
        Ok((
            (h + 2 * self.padding - self.kernel) / self.stride + 1,
            (w + 2 * self.padding - self.kernel) / self.stride + 1,
        ))
    }

    /// Visits the input positions of window `(i, j)` (clipped to the input).
    #[inline]
    pub fn window(
        &self,
        h: usize,
        w: usize,
        i: usize,
        j: usize,
    ) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let y0 = (i * self.stride) as i64 - self.padding as i64;
        let x0 = (j * self.stride) as i64 - self.padding as i64;
        let ys = y0.max(0) as usize..((y0 + self.kernel as i64).min(h as i64)) as usize;
        let xs = x0.max(0) as usize..((x0 + self.kernel as i64).min(w as i64)) as usize;
        (ys, xs)
    }
}

/// Max pooling: `y[c, i, j] = max over the window` (padding never wins).
///
/// ```
/// use ndarray::Array3;
/// use spiketrack::nn::{max_pool, Pool};
/// let x = Array3::from_shape_vec((1, 2, 2), vec![1.0, 5.0, -2.0, 3.0]).unwrap();
/// let y = max_pool(&x, Pool { kernel: 2, stride: 2, padding: 0 }).unwrap();
/// assert_eq!(y[[0, 0, 0]], 5.0);
/// ```
pub fn max_pool(x: &Array3<f32>, p: Pool) -> Result<Array3<f32>> {
    let (c, h, w) = x.dim();
    let (oh, ow) = p.out_size(h, w)?;
    let x = x.as_standard_layout();
    let xs = x.as_slice().ok_or(Error::Shape {
        op: "pool",
        detail: "non-contiguous input".into(),
    })?;
    let mut out = Vec::with_capacity(c * oh * ow);
    for plane in xs.chunks_exact((h * w).max(1)).take(c) {
        for i in 0..oh {
            for j in 0..ow {
                // the window row by row, left to right; a NaN never wins (as f32::max)
                let (ys, cols) = p.window(h, w, i, j);
                let mut m = f32::NEG_INFINITY;
                for y in ys {
                    for &v in &plane[y * w + cols.start..y * w + cols.end] {
                        m = at_least(v, m);
                    }
                }
                out.push(m);
            }
        }
    }
    Array3::from_shape_vec((c, oh, ow), out).map_err(|e| Error::Shape {
        op: "pool",
        detail: e.to_string(),
    })
}

/// Average pooling with `count_include_pad = True` (PyTorch's default): the sum over the window
/// divided by `k^2`.
pub fn avg_pool(x: &Array3<f32>, p: Pool) -> Result<Array3<f32>> {
    let (c, h, w) = x.dim();
    let (oh, ow) = p.out_size(h, w)?;
    let area = (p.kernel * p.kernel) as f32;
    Ok(Array3::from_shape_fn((c, oh, ow), |(k, i, j)| {
        let (ys, xs) = p.window(h, w, i, j);
        let mut s = 0.0;
        for y in ys {
            for xx in xs.clone() {
                s += x[[k, y, xx]];
            }
        }
        s / area
    }))
}

/// Average pooling of `c` channels as the depthwise conv it is: weights `1 / k^2`, no bias, the
/// pool's stride and zero padding, so it equals [`avg_pool`] (`count_include_pad = True`) and runs
/// through the runner's synapses (event-driven on spikes).
///
/// ```
/// use ndarray::Array3;
/// use spiketrack::nn::{avg_pool, pool::avg_pool_conv, Pool};
/// let p = Pool { kernel: 3, stride: 2, padding: 1 };
/// let x = Array3::from_shape_fn((2, 4, 5), |(c, y, x)| (c * 20 + y * 5 + x) as f32);
/// let y = avg_pool_conv(2, p).unwrap().forward(&x).unwrap();
/// assert!((y - avg_pool(&x, p).unwrap()).iter().all(|d| d.abs() < 1e-5));
/// ```
pub fn avg_pool_conv(c: usize, p: Pool) -> Result<crate::nn::Conv2d> {
    let k = p.kernel;
    let w = ndarray::Array4::from_elem((c, 1, k, k), 1.0 / (k * k) as f32);
    crate::nn::Conv2d::new(w, None, p.stride, p.padding, 1, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Max pooling gives its definition's values (ndarray indexing, `f32::max` over the clipped
    /// window) bit for bit, NaN inputs included, for the windows of FastestDet and the trackers.
    #[test]
    fn max_pool_is_its_definition() {
        let mut r = 0x2545f4914f6cdd1du64;
        let mut next = move || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            r
        };
        for (k, s, pad, h, w) in [
            (3, 2, 1, 17, 22),
            (2, 2, 0, 8, 9),
            (5, 1, 2, 11, 7),
            (3, 1, 0, 5, 5),
        ] {
            let p = Pool {
                kernel: k,
                stride: s,
                padding: pad,
            };
            let x = Array3::from_shape_fn((3, h, w), |_| {
                let v = next();
                if v % 97 == 0 {
                    f32::NAN
                } else {
                    (v % 2001) as f32 / 100.0 - 10.0
                }
            });
            let got = max_pool(&x, p).unwrap();
            let (oh, ow) = p.out_size(h, w).unwrap();
            for ((c, i, j), g) in got.indexed_iter() {
                assert!(i < oh && j < ow);
                let (ys, xs) = p.window(h, w, i, j);
                let mut m = f32::NEG_INFINITY;
                for y in ys {
                    for xx in xs.clone() {
                        m = m.max(x[[c, y, xx]]);
                    }
                }
                assert_eq!(
                    g.to_bits(),
                    m.to_bits(),
                    "k {k} s {s} p {pad}: ({c}, {i}, {j})"
                );
            }
        }
    }
}
