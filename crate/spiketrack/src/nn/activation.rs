//! Point-wise activations of the ANN, and the two-class softmax of the RPN's classification branch.

use crate::nn::wide::host_wide;
use ndarray::Array3;

/// `max(x, lo)` as one comparison and select: `f32::max`'s value for a non-NaN `lo` (a NaN `x`
/// gives `lo`). `f32::max` itself is a libm call per element in wasm (whose `f32.max` propagates
/// NaN, unlike Rust's), which also keeps the loop scalar; this lowers to `pmax` / `maxps`.
///
/// ```
/// use spiketrack::nn::activation::{at_least, at_most};
/// assert_eq!(at_least(-2.0, 0.0), 0.0);
/// assert_eq!(at_least(f32::NAN, 0.0), 0.0);
/// assert_eq!(at_most(7.0, 6.0), 6.0);
/// assert_eq!(at_most(f32::NAN, 6.0), 6.0);
/// ```
#[inline(always)]
pub fn at_least(x: f32, lo: f32) -> f32 {
    if x > lo {
        x
    } else {
        lo
    }
}

/// `min(x, hi)` as one comparison and select (see [`at_least`]; a NaN `x` gives `hi`).
#[inline(always)]
pub fn at_most(x: f32, hi: f32) -> f32 {
    if x < hi {
        x
    } else {
        hi
    }
}

/// `max(x, 0)`, in place.
pub fn relu(x: &mut Array3<f32>) {
    match x.as_slice_mut() {
        Some(xs) => clip_wide(xs, f32::INFINITY),
        None => x.mapv_inplace(|v| at_least(v, 0.0)),
    }
}

/// `min(max(x, 0), 6)`, in place (a NaN gives 0).
pub fn relu6(x: &mut Array3<f32>) {
    match x.as_slice_mut() {
        Some(xs) => clip_wide(xs, 6.0),
        None => x.mapv_inplace(|v| at_most(at_least(v, 0.0), 6.0)),
    }
}

host_wide!(
    /// `min(max(x, 0), hi)` of every value, in place (a NaN gives 0), at the host's width.
    fn clip_wide(xs: &mut [f32], hi: f32) = clip_body
);

#[inline(always)]
fn clip_body(xs: &mut [f32], hi: f32) {
    for v in xs {
        *v = at_most(at_least(*v, 0.0), hi);
    }
}

host_wide!(
    /// [`qcfs`] of every value of `xs` (one channel's plane) with threshold `theta`, in place, or
    /// with `signed` the ON/OFF pair's value `qcfs(x) - qcfs(-x)`; a threshold that is not positive
    /// (a channel that never activated in calibration) gives 0. The same operations per value as
    /// [`qcfs`], at the host's width.
    ///
    /// ```
    /// use spiketrack::nn::activation::qcfs_plane;
    /// let mut xs = [0.3, -0.3, 7.0];
    /// qcfs_plane(&mut xs, 1.0, 4, true);
    /// assert_eq!(xs, [0.25, -0.25, 1.0]);
    /// qcfs_plane(&mut xs, 0.0, 4, false);
    /// assert_eq!(xs, [0.0; 3]);
    /// ```
    pub fn qcfs_plane(xs: &mut [f32], theta: f32, levels: u32, signed: bool) = qcfs_plane_body
);

#[inline(always)]
fn qcfs_plane_body(xs: &mut [f32], theta: f32, levels: u32, signed: bool) {
    let live = theta > 0.0; // false for a NaN threshold too
    if !live {
        xs.fill(0.0);
    } else if signed {
        for v in xs {
            *v = qcfs(*v, theta, levels) - qcfs(-*v, theta, levels);
        }
    } else {
        for v in xs {
            *v = qcfs(*v, theta, levels);
        }
    }
}

/// QCFS (quantisation-clip-floor-shift, Bu et al. 2022) with `L` levels and threshold `theta`:
/// `theta * clamp(floor(x L / theta + 1/2) / L, 0, 1)`. With the IF neuron's membrane starting at
/// `theta / 2`, an SNN run for `T = L` steps reproduces it for constant input.
///
/// ```
/// use spiketrack::nn::qcfs;
/// assert_eq!(qcfs(0.3, 1.0, 4), 0.25);
/// assert_eq!(qcfs(0.4, 1.0, 4), 0.5);
/// assert_eq!(qcfs(7.0, 2.0, 4), 2.0);
/// assert_eq!(qcfs(-1.0, 2.0, 4), 0.0);
/// ```
#[inline(always)]
pub fn qcfs(x: f32, theta: f32, levels: u32) -> f32 {
    let l = levels as f32;
    // clamp(floor(y), 0, L) = floor(clamp(y, 0, L)) for an integer L: the same value as
    // `(floor(y) / L).clamp(0, 1)`, without a libm call per activation on targets whose baseline
    // has no rounding instruction (x86-64 before SSE4.1). `at_least` first: a NaN input gives 0.
    let y = at_most(at_least(x * l / theta + 0.5, 0.0), l);
    theta * (floor_small(y) / l)
}

/// `2^23`: from here on every `f32` is an integer.
const INT_EDGE: f32 = 8_388_608.0;

/// `floor(x)` for `0 <= x < 2^23`, from additions and a comparison only: `(x + 2^23) - 2^23` rounds
/// `x` to the nearest integer, one less when that is above `x`. Unlike `floor` (a libm call on
/// x86-64's baseline) or an integer cast (which saturates), it vectorises on SSE2 and simd128.
///
/// ```
/// use spiketrack::nn::activation::floor_small;
/// assert_eq!(floor_small(2.5), 2.0);
/// assert_eq!(floor_small(3.5), 3.0); // the rounding step gives 4 (ties to even)
/// assert_eq!(floor_small(3.0), 3.0);
/// assert_eq!(floor_small(0.99999994), 0.0);
/// ```
#[inline(always)]
pub fn floor_small(x: f32) -> f32 {
    let r = (x + INT_EDGE) - INT_EDGE;
    if r > x {
        r - 1.0
    } else {
        r
    }
}

/// The integer value of `x`, an integer-valued float in `[0, 2^23)` (from [`floor_small`]), by its
/// bits: `x + 2^23` has `x` in its mantissa.
///
/// ```
/// use spiketrack::nn::activation::small_int;
/// assert_eq!(small_int(0.0), 0);
/// assert_eq!(small_int(16.0), 16);
/// ```
#[inline(always)]
pub fn small_int(x: f32) -> u32 {
    (x + INT_EDGE).to_bits() - INT_EDGE.to_bits()
}

/// Softmax over a pair `(background, foreground)` returning the foreground probability,
/// `1 / (1 + exp(bg - fg))` (numerically stable for any magnitudes).
///
/// ```
/// use spiketrack::nn::softmax2;
/// assert!((softmax2(0.0, 0.0) - 0.5).abs() < 1e-7);
/// assert!((softmax2(-1000.0, 1000.0) - 1.0).abs() < 1e-7);
/// ```
pub fn softmax2(bg: f32, fg: f32) -> f32 {
    let m = bg.max(fg);
    let (eb, ef) = ((bg - m).exp(), (fg - m).exp());
    ef / (eb + ef)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition as PyTorch's QCFS writes it: `theta * clamp(floor(x L / theta + 1/2) / L, 0, 1)`.
    fn qcfs_floor(x: f32, theta: f32, levels: u32) -> f32 {
        let l = levels as f32;
        theta * ((x * l / theta + 0.5).floor() / l).clamp(0.0, 1.0)
    }

    /// The plane kernel at the host's width gives [`qcfs`]'s bits value by value (and the ON/OFF
    /// pair's `qcfs(x) - qcfs(-x)`), and 0 for a threshold that is not positive.
    #[test]
    fn qcfs_plane_is_qcfs_value_by_value() {
        let mut xs: Vec<f32> = (-3000..3000).map(|i| i as f32 * 0.00377).collect();
        xs.extend([f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, 1e30]);
        for levels in [1u32, 2, 8, 16, 64] {
            for theta in [0.37f32, 1.0, 6.0] {
                for signed in [false, true] {
                    let mut got = xs.clone();
                    qcfs_plane(&mut got, theta, levels, signed);
                    for (x, g) in xs.iter().zip(&got) {
                        let want = if signed {
                            qcfs(*x, theta, levels) - qcfs(-*x, theta, levels)
                        } else {
                            qcfs(*x, theta, levels)
                        };
                        assert_eq!(
                            g.to_bits(),
                            want.to_bits(),
                            "x {x} theta {theta} L {levels}"
                        );
                    }
                }
            }
        }
        for theta in [0.0f32, -1.0, f32::NAN] {
            let mut got = xs.clone();
            qcfs_plane(&mut got, theta, 8, false);
            assert!(got.iter().all(|v| v.to_bits() == 0));
        }
        let mut r = vec![-1.0f32, 0.5, 9.0, f32::NAN];
        clip_wide(&mut r, 6.0);
        assert_eq!(r, [0.0, 0.5, 6.0, 0.0]);
    }

    #[test]
    fn floor_small_is_floor() {
        let mut xs: Vec<f32> = (0..20_000).map(|i| i as f32 * 0.00731).collect();
        for k in 0..300u32 {
            let k = k as f32;
            xs.extend([k, k + 0.5, k.next_up(), k.next_down().max(0.0)]);
        }
        xs.extend([8_388_607.0, 8_388_607.5, 1e6 + 0.25]);
        for x in xs {
            assert_eq!(floor_small(x), x.floor(), "{x}");
            assert_eq!(small_int(floor_small(x)), x.floor() as u32, "{x}");
        }
    }

    #[test]
    fn qcfs_equals_its_floor_definition_bit_for_bit() {
        for levels in [1u32, 2, 4, 8, 16, 32, 255] {
            for theta in [0.01f32, 0.37, 1.0, 6.0, 123.4] {
                let edge = |k: i32| (k as f32 - 0.5) * theta / levels as f32;
                let mut xs: Vec<f32> = (-200..=1200).map(|i| i as f32 * theta / 500.0).collect();
                for k in -2..=levels as i32 + 2 {
                    let e = edge(k);
                    xs.extend([
                        e,
                        f32::from_bits(e.to_bits() + 1),
                        f32::from_bits(e.to_bits().wrapping_sub(1)),
                    ]);
                }
                xs.extend([0.0, -0.0, 1e30, -1e30, f32::INFINITY, f32::NEG_INFINITY]);
                for x in xs {
                    assert_eq!(
                        qcfs(x, theta, levels).to_bits(),
                        qcfs_floor(x, theta, levels).to_bits(),
                        "x {x} theta {theta} L {levels}"
                    );
                }
            }
        }
        assert_eq!(qcfs(f32::NAN, 1.0, 4), 0.0);
    }
}
