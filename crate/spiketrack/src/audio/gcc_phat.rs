//! GCC-PHAT: the generalised cross-correlation with the phase transform, per microphone pair.
//!
//! For spectra `X_i`, `X_j` of two channels, the PHAT-weighted cross-spectrum keeps only the phase,
//! `G_k = w_k X_i,k conj(X_j,k) / |X_i,k conj(X_j,k)|`, over the speech band's bins (`w_k` in `[0, 1]`
//! an optional per-bin weight, 1 for plain PHAT), and the correlation at a lag of `tau` samples is
//! `R(tau) = sum_k Re(G_k exp(2 pi i k tau / N))`. A source that reaches microphone `i` `d` samples
//! after microphone `j` makes every term 1 at `tau = d`: `R` peaks at the time difference of
//! arrival. Only lags the geometry allows, `|tau| <= |p_i - p_j| / c`, are searched, and the peak is
//! refined between grid points by a parabola through it and its neighbours.
//!
//! Two ways to evaluate `R`, equal up to rounding:
//! * [`gcc_phat`]: the textbook one, an inverse real FFT of `G` zero-padded `U`-fold (`realfft`),
//!   which samples `R` every `1 / U` sample over all lags;
//! * [`LagGrid::correlate`]: the same samples, but only at the few lags within the physical maximum
//!   (a handful of samples for a 10 cm array), as direct sums over the band's bins with tabulated
//!   `cos` and `sin`: for a 4-mic array at 16 kHz about 40x fewer operations than the FFT.
use crate::error::{Error, Result};
use realfft::num_complex::Complex32;
use realfft::RealFftPlanner;

/// The bins `k` with `lo <= k f_s / N <= hi`, never the DC or Nyquist bin.
///
/// ```
/// use spiketrack::audio::gcc_phat::band_bins;
/// assert_eq!(band_bins(16000, 1024, (300.0, 3500.0)), 20..225);
/// ```
pub fn band_bins(rate: u32, n_fft: usize, band_hz: (f64, f64)) -> std::ops::Range<usize> {
    let bin = rate as f64 / n_fft as f64;
    let lo = ((band_hz.0 / bin).ceil().max(1.0) as usize).min(n_fft / 2);
    let hi = (((band_hz.1 / bin).floor() as usize) + 1).min(n_fft / 2);
    lo..hi.max(lo)
}

/// The PHAT-weighted cross-spectrum of two spectra over `bins`:
/// `G_k = w_k C_k / max(|C_k|, eps)` with `C_k = X_i,k conj(X_j,k)` and `w_k = weights[k - bins.start]`
/// (1 when `weights` is empty). Bins where both channels are silent give 0.
///
/// ```
/// use spiketrack::audio::gcc_phat::phat;
/// use realfft::num_complex::Complex32 as C;
/// let g = phat(&[C::new(0.0, 0.0), C::new(2.0, 0.0)], &[C::new(1.0, 0.0), C::new(0.0, 3.0)], 1..2, &[]);
/// assert!((g[0] - C::new(0.0, -1.0)).norm() < 1e-6);
/// ```
pub fn phat(
    xi: &[Complex32],
    xj: &[Complex32],
    bins: std::ops::Range<usize>,
    weights: &[f32],
) -> Vec<Complex32> {
    let mut g = Vec::with_capacity(bins.len());
    phat_into(xi, xj, bins, weights, &mut g);
    g
}

/// [`phat`] into a reused buffer.
pub fn phat_into(
    xi: &[Complex32],
    xj: &[Complex32],
    bins: std::ops::Range<usize>,
    weights: &[f32],
    g: &mut Vec<Complex32>,
) {
    g.clear();
    for (n, k) in bins.enumerate() {
        let (a, b) = (xi.get(k).copied(), xj.get(k).copied());
        let c = match (a, b) {
            (Some(a), Some(b)) => a * b.conj(),
            _ => Complex32::new(0.0, 0.0),
        };
        let m = c.norm();
        let w = weights.get(n).copied().unwrap_or(1.0);
        g.push(if m > 1e-20 {
            c * (w / m)
        } else {
            Complex32::new(0.0, 0.0)
        });
    }
}

/// A time difference of arrival.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tdoa {
    /// How much later the sound reaches the first channel than the second, seconds.
    pub delay_s: f64,
    /// The same in samples (fractional).
    pub lag_samples: f64,
    /// The correlation at the peak divided by the number of bins: 1 for a pure delay, about
    /// `1 / sqrt(bins)` for noise.
    pub peak: f32,
}

/// The vertex of the parabola through `(-1, a)`, `(0, b)`, `(1, c)`, clamped to `[-0.5, 0.5]`: the
/// sub-sample offset of a peak at the middle point, `(a - c) / (2 (a - 2b + c))`.
///
/// ```
/// use spiketrack::audio::gcc_phat::parabolic_offset;
/// // samples of -(x - 0.25)^2 at -1, 0, 1
/// assert!((parabolic_offset(-1.5625, -0.0625, -0.5625) - 0.25).abs() < 1e-12);
/// ```
pub fn parabolic_offset(a: f64, b: f64, c: f64) -> f64 {
    let d = a - 2.0 * b + c;
    if d < 0.0 {
        (0.5 * (a - c) / d).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// GCC-PHAT of two equally long blocks (the textbook evaluation): zero-padded FFTs of size
/// `N = 2^ceil(log2(2 len))`, PHAT over `band_hz`, an inverse FFT `U = upsample` times longer, the
/// highest correlation within `|tau| <= max_delay_s`, refined by [`parabolic_offset`].
///
/// ```
/// use spiketrack::audio::gcc_phat::gcc_phat;
/// // a click reaching channel 0 three samples after channel 1
/// let mut a = vec![0.0f32; 64];
/// let mut b = vec![0.0f32; 64];
/// a[20] = 1.0;
/// b[17] = 1.0;
/// let t = gcc_phat(&a, &b, 16000, 5.0 / 16000.0, (100.0, 7900.0), 4).unwrap();
/// assert!((t.lag_samples - 3.0).abs() < 0.05, "{t:?}");
/// ```
pub fn gcc_phat(
    xi: &[f32],
    xj: &[f32],
    rate: u32,
    max_delay_s: f64,
    band_hz: (f64, f64),
    upsample: usize,
) -> Result<Tdoa> {
    if xi.len() != xj.len() || xi.is_empty() {
        return Err(Error::Audio(format!(
            "GCC-PHAT needs two non-empty blocks of one length (got {} and {})",
            xi.len(),
            xj.len()
        )));
    }
    if !((1..=64).contains(&upsample) && max_delay_s.is_finite() && max_delay_s >= 0.0) {
        return Err(Error::Audio(format!(
            "GCC-PHAT: upsample {upsample} (1..=64), max delay {max_delay_s} s"
        )));
    }
    let n = (2 * xi.len()).next_power_of_two();
    let bins = band_bins(rate, n, band_hz);
    let mut planner = RealFftPlanner::<f32>::new();
    let fwd = planner.plan_fft_forward(n);
    let spectrum = |x: &[f32]| -> Result<Vec<Complex32>> {
        let mut buf = vec![0.0f32; n];
        buf[..x.len()].copy_from_slice(x);
        let mut out = fwd.make_output_vec();
        fwd.process(&mut buf, &mut out)
            .map_err(|e| Error::Audio(format!("FFT: {e}")))?;
        Ok(out)
    };
    let (si, sj) = (spectrum(xi)?, spectrum(xj)?);
    let g = phat(&si, &sj, bins.clone(), &[]);
    let curve = upsampled_correlation(&g, bins.start, n, upsample)?;
    let m = curve.len();
    let max_lag = ((max_delay_s * rate as f64 * upsample as f64).ceil() as usize).min(m / 2 - 1);
    // lag l (in 1/U samples) sits at index l mod m
    let at = |l: isize| curve[l.rem_euclid(m as isize) as usize] as f64;
    let mut best = 0isize;
    for l in -(max_lag as isize)..=max_lag as isize {
        if at(l) > at(best) {
            best = l;
        }
    }
    let off = if best.unsigned_abs() < max_lag {
        parabolic_offset(at(best - 1), at(best), at(best + 1))
    } else {
        0.0
    };
    let lag = (best as f64 + off) / upsample as f64;
    Ok(Tdoa {
        delay_s: lag / rate as f64,
        lag_samples: lag,
        peak: (at(best) / bins.len().max(1) as f64) as f32,
    })
}

/// `R(l / U)` for every `l` in `0..N U` (lag `l` and `l - N U` are the same), from a cross-spectrum
/// `g` whose first element is bin `first` of an `N`-point transform: an inverse real FFT of size
/// `N U` of `g` zero-padded (the plain evaluation [`LagGrid::correlate`] is checked against).
pub fn upsampled_correlation(
    g: &[Complex32],
    first: usize,
    n_fft: usize,
    upsample: usize,
) -> Result<Vec<f32>> {
    let m = n_fft * upsample;
    let mut planner = RealFftPlanner::<f32>::new();
    let inv = planner.plan_fft_inverse(m);
    let mut spec = inv.make_input_vec();
    for (k, v) in g.iter().enumerate() {
        if let Some(s) = spec.get_mut(first + k) {
            if first + k > 0 && first + k < m / 2 {
                *s = *v;
            }
        }
    }
    let mut out = inv.make_output_vec();
    inv.process(&mut spec, &mut out)
        .map_err(|e| Error::Audio(format!("inverse FFT: {e}")))?;
    // the inverse transform sums each interior bin and its conjugate: 2 Re(...)
    out.iter_mut().for_each(|v| *v *= 0.5);
    Ok(out)
}

/// `R(tau)` at the lags `tau = l / U` samples, `|l| <= max_lag`, tabulated over one band of one
/// transform size: `R(l / U) = sum_k Re(G_k) cos(w_k l / U) - Im(G_k) sin(w_k l / U)`, `w_k = 2 pi k / N`.
#[derive(Debug, Clone)]
pub struct LagGrid {
    /// Grid points per sample.
    pub upsample: usize,
    /// Largest `|l|`.
    pub max_lag: usize,
    /// The band's bins.
    pub bins: std::ops::Range<usize>,
    /// `cos` and `sin` by lag (`l + max_lag`), then bin.
    cos: Vec<f32>,
    sin: Vec<f32>,
}

impl LagGrid {
    /// Tables for lags up to `max_lag / upsample` samples over `bins` of an `n_fft`-point transform.
    pub fn new(
        n_fft: usize,
        bins: std::ops::Range<usize>,
        upsample: usize,
        max_lag: usize,
    ) -> LagGrid {
        let k = bins.len();
        let rows = 2 * max_lag + 1;
        let (mut cos, mut sin) = (Vec::with_capacity(rows * k), Vec::with_capacity(rows * k));
        for r in 0..rows {
            for b in bins.clone() {
                // reduce the phase to one turn in exact integer arithmetic before the f64 multiply
                let turns =
                    (b as i64 * (r as i64 - max_lag as i64)).rem_euclid((n_fft * upsample) as i64);
                let ph = 2.0 * std::f64::consts::PI * turns as f64 / (n_fft * upsample) as f64;
                cos.push(ph.cos() as f32);
                sin.push(ph.sin() as f32);
            }
        }
        LagGrid {
            upsample,
            max_lag,
            bins,
            cos,
            sin,
        }
    }

    /// Writes `R(l / U)` for `|l| <= lags` (`lags <= max_lag`) into `out[max_lag + l]`; the rest of
    /// `out` (length `2 max_lag + 1`) is left as it is.
    pub fn correlate(&self, g: &[Complex32], lags: usize, out: &mut [f32]) {
        let k = self.bins.len().min(g.len());
        let lags = lags.min(self.max_lag);
        for r in self.max_lag - lags..=self.max_lag + lags {
            let (c, s) = (
                &self.cos[r * self.bins.len()..],
                &self.sin[r * self.bins.len()..],
            );
            // four partial sums: independent adds the compiler can keep in SIMD lanes
            let mut acc = [0.0f32; 4];
            let mut q = 0;
            while q + 4 <= k {
                for u in 0..4 {
                    acc[u] += g[q + u].re * c[q + u] - g[q + u].im * s[q + u];
                }
                q += 4;
            }
            let mut tail = 0.0f32;
            while q < k {
                tail += g[q].re * c[q] - g[q].im * s[q];
                q += 1;
            }
            if let Some(o) = out.get_mut(r) {
                *o = (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn delayed_noise(n: usize, delay: f64, seed: u64) -> (Vec<f32>, Vec<f32>) {
        // band-limited noise as a sum of random sines; channel 0 lags channel 1 by `delay` samples
        let mut r = crate::motion::rng::SplitMix64::new(seed);
        let comps: Vec<(f64, f64)> = (0..40)
            .map(|_| {
                (
                    0.02 + 0.4 * r.uniform(),
                    2.0 * std::f64::consts::PI * r.uniform(),
                )
            })
            .collect();
        let sig = |t: f64| -> f32 {
            comps
                .iter()
                .map(|(f, p)| (2.0 * std::f64::consts::PI * f * t + p).sin())
                .sum::<f64>() as f32
        };
        let a = (0..n).map(|t| sig(t as f64 - delay)).collect();
        let b = (0..n).map(|t| sig(t as f64)).collect();
        (a, b)
    }

    #[test]
    fn finds_fractional_delays_within_the_physical_maximum() {
        for d in [-3.7, -1.25, 0.0, 0.4, 2.5, 3.75] {
            let (a, b) = delayed_noise(512, d, 7);
            let t = gcc_phat(&a, &b, 16000, 4.0 / 16000.0, (200.0, 7000.0), 8).unwrap();
            assert!((t.lag_samples - d).abs() < 0.1, "{d}: {t:?}");
            assert!(t.peak > 0.5);
        }
        // a delay beyond the allowed maximum is not found: the search stops at the bound
        let (a, b) = delayed_noise(512, 9.0, 3);
        let t = gcc_phat(&a, &b, 16000, 4.0 / 16000.0, (200.0, 7000.0), 8).unwrap();
        assert!(t.lag_samples.abs() <= 4.0 + 1e-9);
        assert!(gcc_phat(&a, &b[..10], 16000, 1e-3, (200.0, 7000.0), 8).is_err());
        assert!(gcc_phat(&a, &b, 16000, 1e-3, (200.0, 7000.0), 0).is_err());
    }

    proptest! {
        /// The tabulated direct sums equal the zero-padded inverse FFT at every grid lag.
        #[test]
        fn lag_grid_equals_the_upsampled_ifft(
            seed in 0u64..1000, lo in 1usize..40, width in 1usize..200, up in 1usize..9, lags in 0usize..40,
        ) {
            let n = 512;
            let hi = (lo + width).min(n / 2 - 1);
            let bins = lo..hi;
            let mut r = crate::motion::rng::SplitMix64::new(seed);
            let g: Vec<Complex32> = bins.clone().map(|_| {
                let p = 2.0 * std::f64::consts::PI * r.uniform();
                Complex32::new(p.cos() as f32, p.sin() as f32) * (r.uniform() as f32)
            }).collect();
            let grid = LagGrid::new(n, bins.clone(), up, lags);
            let mut fast = vec![f32::NAN; 2 * lags + 1];
            grid.correlate(&g, lags, &mut fast);
            let plain = upsampled_correlation(&g, bins.start, n, up).unwrap();
            let m = plain.len() as isize;
            for l in -(lags as isize)..=lags as isize {
                let want = plain[l.rem_euclid(m) as usize];
                let got = fast[(l + lags as isize) as usize];
                prop_assert!((want - got).abs() <= 1e-4 * (1.0 + bins.len() as f32), "lag {}: {} vs {}", l, got, want);
            }
        }
    }
}
