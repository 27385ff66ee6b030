//! Point-wise activations of the ANN, and the two-class softmax of the RPN's classification branch.

use ndarray::Array3;

/// `max(x, 0)`, in place.
pub fn relu(x: &mut Array3<f32>) {
    x.mapv_inplace(|v| v.max(0.0));
}

/// `min(max(x, 0), 6)`, in place.
pub fn relu6(x: &mut Array3<f32>) {
    x.mapv_inplace(|v| v.clamp(0.0, 6.0));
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
pub fn qcfs(x: f32, theta: f32, levels: u32) -> f32 {
    let l = levels as f32;
    theta * ((x * l / theta + 0.5).floor() / l).clamp(0.0, 1.0)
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
