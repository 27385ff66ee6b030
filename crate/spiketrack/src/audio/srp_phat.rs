//! SRP-PHAT: the steered response power over a grid of azimuths, all microphone pairs combined.
//!
//! For a candidate azimuth `theta` each pair `(i, j)` expects the delay `tau_ij(theta)`
//! ([`MicArray::delay_s`]); the steered response is the sum of the pairs' GCC-PHAT correlations at
//! those delays, normalised by the number of pairs and the band's total weight,
//! `S(theta) = sum_ij R_ij(tau_ij(theta)) / (P sum_k w_k)`, so `S` is 1 for a single plane wave with
//! no noise and near 0 for diffuse noise. The direction is the grid's best azimuth refined by a
//! parabola through it and its neighbours.
//!
//! Grid: 360 / `grid_step_deg` azimuths around the circle for a planar array; for a linear array
//! (every microphone on one line, e.g. `stereo`) only the half-plane from the line's direction
//! counter-clockwise to its opposite (`[0, 180]` degrees for `stereo`: the front), since a source and
//! its mirror image across the line give the same delays.
//!
//! Fast path: each pair's `R` is sampled on a lag grid of `1 / U` sample ([`LagGrid`]) and read at
//! `tau_ij(theta)` by linear interpolation from precomputed positions. The plain twin (tests)
//! evaluates `sum_k Re(G_k exp(i w_k tau))` at the exact delays.
use super::array::MicArray;
use super::gcc_phat::{phat_into, LagGrid};
use crate::error::{Error, Result};
use realfft::num_complex::Complex32;

/// Settings of the direction search.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SrpConfig {
    /// Speed of sound, m/s (343: dry air at 20 degrees C).
    pub speed_of_sound: f64,
    /// Azimuth grid step, degrees (1; the peak is refined between grid points).
    pub grid_step_deg: f64,
    /// Lag grid points per second, `U f_s` (128000: 1/8 sample at 16 kHz, where one sample is 15
    /// degrees near broadside for the 4-mic square; rounded up to a whole `U` per sample).
    pub lag_resolution_hz: f64,
}

impl Default for SrpConfig {
    fn default() -> Self {
        SrpConfig {
            speed_of_sound: 343.0,
            grid_step_deg: 1.0,
            lag_resolution_hz: 128_000.0,
        }
    }
}

impl SrpConfig {
    /// Checks ranges (speed 100..=2000 m/s, step 0.1..=30 degrees, resolution up to 64 points per
    /// sample).
    pub fn validate(&self) -> Result<()> {
        let ok = (100.0..=2000.0).contains(&self.speed_of_sound)
            && (0.1..=30.0).contains(&self.grid_step_deg)
            && self.lag_resolution_hz.is_finite()
            && self.lag_resolution_hz > 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "SRP settings out of range: {self:?}"
            )))
        }
    }
}

/// The azimuths searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AzimuthGrid {
    /// First azimuth, degrees.
    pub start_deg: f64,
    /// Step, degrees.
    pub step_deg: f64,
    /// Number of points.
    pub len: usize,
    /// Whether the last point's neighbour is the first (a full circle).
    pub circular: bool,
}

impl AzimuthGrid {
    /// The grid for `array` (see the module doc).
    pub fn for_array(array: &MicArray, step_deg: f64) -> AzimuthGrid {
        match array.linear_axis_deg() {
            Some(axis) => AzimuthGrid {
                start_deg: axis,
                step_deg,
                len: (180.0 / step_deg).round() as usize + 1,
                circular: false,
            },
            None => AzimuthGrid {
                start_deg: 0.0,
                step_deg,
                len: ((360.0 / step_deg).round() as usize).max(1),
                circular: true,
            },
        }
    }

    /// The azimuth of point `i`, degrees.
    pub fn azimuth(&self, i: usize) -> f64 {
        self.start_deg + self.step_deg * i as f64
    }

    /// The highest point of `map` refined by a parabola, as `(azimuth in [-180, 180), value)`;
    /// `None` for an empty or non-finite map.
    ///
    /// ```
    /// use spiketrack::audio::srp_phat::AzimuthGrid;
    /// let g = AzimuthGrid { start_deg: 0.0, step_deg: 10.0, len: 36, circular: true };
    /// let mut m = vec![0.0f32; 36];
    /// m[35] = 1.0;
    /// m[0] = 1.0; // a peak between 350 and 0 degrees
    /// let (az, _) = g.peak(&m).unwrap();
    /// assert!((az + 5.0).abs() < 1e-9, "{az}");
    /// ```
    pub fn peak(&self, map: &[f32]) -> Option<(f64, f32)> {
        let n = map.len().min(self.len);
        let mut best: Option<usize> = None;
        for (i, v) in map[..n].iter().enumerate() {
            if v.is_finite() && best.is_none_or(|b| *v > map[b]) {
                best = Some(i);
            }
        }
        let b = best?;
        let at = |i: isize| -> Option<f64> {
            let j = if self.circular {
                i.rem_euclid(n as isize) as usize
            } else if i < 0 || i >= n as isize {
                return None;
            } else {
                i as usize
            };
            Some(map[j] as f64).filter(|v| v.is_finite())
        };
        let bi = b as isize;
        let off = match (at(bi - 1), at(bi + 1)) {
            (Some(a), Some(c)) if n >= 3 => super::gcc_phat::parabolic_offset(a, map[b] as f64, c),
            _ => 0.0,
        };
        Some((
            super::array::wrap_deg(self.azimuth(b) + off * self.step_deg),
            map[b],
        ))
    }
}

/// The SRP-PHAT evaluator for one array, rate and transform size (its tables and scratch buffers).
#[derive(Debug, Clone)]
pub struct Srp {
    pairs: Vec<(usize, usize)>,
    grid: AzimuthGrid,
    lags: LagGrid,
    pair_lags: Vec<usize>,
    /// Per pair, per azimuth: the lag-grid row below `tau_ij(theta)` and the fraction above it.
    row: Vec<u32>,
    frac: Vec<f32>,
    curves: Vec<f32>,
    g: Vec<Complex32>,
}

impl Srp {
    /// Tables for `array` at `rate`, spectra of `n_fft` points, the band `bins`.
    pub fn new(
        array: &MicArray,
        rate: u32,
        n_fft: usize,
        bins: std::ops::Range<usize>,
        cfg: &SrpConfig,
    ) -> Result<Srp> {
        cfg.validate()?;
        array.validate()?;
        let upsample = ((cfg.lag_resolution_hz / rate as f64).ceil() as usize).clamp(1, 64);
        let c = cfg.speed_of_sound;
        let pairs = array.pairs();
        let u = (rate as f64) * upsample as f64;
        // one grid point of margin beyond the largest delay keeps every interpolation inside
        let pair_lags: Vec<usize> = pairs
            .iter()
            .map(|&(i, j)| (array.distance(i, j) / c * u).ceil() as usize + 1)
            .collect();
        let max_lag = pair_lags.iter().copied().max().unwrap_or(1);
        let grid = AzimuthGrid::for_array(array, cfg.grid_step_deg);
        let (mut row, mut frac) = (Vec::new(), Vec::new());
        for &(i, j) in &pairs {
            for a in 0..grid.len {
                let x = array.delay_s(i, j, grid.azimuth(a), c) * u + max_lag as f64;
                let r = x.floor().clamp(0.0, (2 * max_lag - 1) as f64);
                row.push(r as u32);
                frac.push((x - r) as f32);
            }
        }
        Ok(Srp {
            curves: vec![0.0; pairs.len() * (2 * max_lag + 1)],
            lags: LagGrid::new(n_fft, bins, upsample, max_lag),
            pairs,
            grid,
            pair_lags,
            row,
            frac,
            g: Vec::new(),
        })
    }

    /// The azimuths of [`Srp::map`]'s entries.
    pub fn grid(&self) -> &AzimuthGrid {
        &self.grid
    }

    /// The steered response `S(theta)` for every grid azimuth into `out` (length [`AzimuthGrid::len`])
    /// from the channels' spectra (full `n_fft / 2 + 1` bins each, channel order = microphone order)
    /// and per-bin weights over the band (empty: all 1).
    pub fn map(&mut self, spectra: &[Vec<Complex32>], weights: &[f32], out: &mut [f32]) {
        let total: f32 = if weights.is_empty() {
            self.lags.bins.len() as f32
        } else {
            weights.iter().sum()
        };
        let bins = self.lags.bins.clone();
        self.map_with(
            |i, j, g| match (spectra.get(i), spectra.get(j)) {
                (Some(xi), Some(xj)) => {
                    phat_into(xi, xj, bins.clone(), weights, g);
                    true
                }
                _ => false,
            },
            total,
            out,
        );
    }

    /// The steered response of given cross-spectra: `fill(i, j, g)` writes pair `(i, j)`'s band
    /// (`G_k`, one per band bin; `false` to skip the pair), normalised by the pairs and `total`
    /// (the band's weight): `S(theta) = sum_ij R_ij(tau_ij(theta)) / (P total)`.
    pub fn map_with(
        &mut self,
        mut fill: impl FnMut(usize, usize, &mut Vec<Complex32>) -> bool,
        total: f32,
        out: &mut [f32],
    ) {
        let width = 2 * self.lags.max_lag + 1;
        let norm = 1.0 / (self.pairs.len() as f32 * total.max(1e-6));
        out.iter_mut().for_each(|v| *v = 0.0);
        for (p, &(i, j)) in self.pairs.iter().enumerate() {
            self.g.clear();
            if !fill(i, j, &mut self.g) {
                continue;
            }
            self.g
                .resize(self.lags.bins.len(), Complex32::new(0.0, 0.0));
            let curve = &mut self.curves[p * width..(p + 1) * width];
            self.lags.correlate(&self.g, self.pair_lags[p], curve);
            let n = self.grid.len;
            let (rows, fracs) = (
                &self.row[p * n..(p + 1) * n],
                &self.frac[p * n..(p + 1) * n],
            );
            for ((o, &r), &f) in out.iter_mut().zip(rows).zip(fracs) {
                let r = r as usize;
                let (a, b) = (curve[r], curve[r + 1]);
                *o += a + f * (b - a);
            }
        }
        out.iter_mut().for_each(|v| *v *= norm);
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::audio::gcc_phat::band_bins;
    use proptest::prelude::*;

    /// The plain twin: `S(theta)` at the exact delays, `sum_ij sum_k Re(G_ij,k exp(i w_k tau_ij))`,
    /// normalised like [`Srp::map`].
    pub fn srp_exact(
        array: &MicArray,
        rate: u32,
        n_fft: usize,
        bins: std::ops::Range<usize>,
        spectra: &[Vec<Complex32>],
        azimuth_deg: f64,
        c: f64,
    ) -> f64 {
        let mut s = 0.0;
        let pairs = array.pairs();
        for &(i, j) in &pairs {
            let g = crate::audio::gcc_phat::phat(&spectra[i], &spectra[j], bins.clone(), &[]);
            let tau = array.delay_s(i, j, azimuth_deg, c) * rate as f64;
            for (n, k) in bins.clone().enumerate() {
                let w = 2.0 * std::f64::consts::PI * k as f64 / n_fft as f64 * tau;
                s += g[n].re as f64 * w.cos() - g[n].im as f64 * w.sin();
            }
        }
        s / (pairs.len() * bins.len()) as f64
    }

    /// Spectra of a plane wave from `azimuth_deg` carrying random phases, `X_m,k = A_k exp(-i w_k t_m)`.
    pub fn plane_wave(
        array: &MicArray,
        rate: u32,
        n_fft: usize,
        azimuth_deg: f64,
        seed: u64,
    ) -> Vec<Vec<Complex32>> {
        let mut r = crate::motion::rng::SplitMix64::new(seed);
        let amp: Vec<(f64, f64)> = (0..=n_fft / 2)
            .map(|_| (0.1 + r.uniform(), 2.0 * std::f64::consts::PI * r.uniform()))
            .collect();
        let t = azimuth_deg.to_radians();
        array
            .mics
            .iter()
            .map(|p| {
                let delay = -(p[0] * t.cos() + p[1] * t.sin()) / 343.0 * rate as f64;
                amp.iter()
                    .enumerate()
                    .map(|(k, &(a, ph))| {
                        let w = 2.0 * std::f64::consts::PI * k as f64 / n_fft as f64;
                        let q = ph - w * delay;
                        Complex32::new((a * q.cos()) as f32, (a * q.sin()) as f32)
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn a_plane_wave_peaks_at_its_azimuth() {
        for name in ["respeaker4", "respeaker6"] {
            let a = MicArray::preset(name).unwrap();
            for (rate, n) in [(16000, 1024), (48000, 4096)] {
                let bins = band_bins(rate, n, (300.0, 3500.0));
                let mut srp = Srp::new(&a, rate, n, bins, &SrpConfig::default()).unwrap();
                let mut map = vec![0.0; srp.grid().len];
                for az in [-179.5, -90.0, -33.3, 0.0, 12.7, 90.0, 151.0] {
                    srp.map(&plane_wave(&a, rate, n, az, 1), &[], &mut map);
                    let (got, v) = srp.grid().peak(&map).unwrap();
                    let err = crate::audio::array::wrap_deg(got - az).abs();
                    assert!(err < 1.0, "{name} {rate}: {az} -> {got}");
                    assert!(v > 0.98, "{v}");
                }
            }
        }
        // the stereo pair: only the front half-plane; a source behind is mirrored to the front
        let a = MicArray::preset("stereo").unwrap();
        let bins = band_bins(16000, 1024, (300.0, 3500.0));
        let mut srp = Srp::new(&a, 16000, 1024, bins, &SrpConfig::default()).unwrap();
        assert_eq!(srp.grid().len, 181);
        let mut map = vec![0.0; 181];
        for (az, want) in [(30.0, 30.0), (90.0, 90.0), (150.0, 150.0), (-60.0, 60.0)] {
            srp.map(&plane_wave(&a, 16000, 1024, az, 2), &[], &mut map);
            let (got, _) = srp.grid().peak(&map).unwrap();
            assert!((got - want).abs() < 1.5, "{az} -> {got}");
        }
    }

    proptest! {
        /// The interpolated lag-grid SRP agrees with the exact steered sums on every grid azimuth.
        #[test]
        fn srp_on_the_lag_grid_equals_the_exact_sum(seed in 0u64..500, src in -180.0f64..180.0, six in any::<bool>()) {
            let a = MicArray::preset(if six { "respeaker6" } else { "respeaker4" }).unwrap();
            let (rate, n) = (16000, 512);
            let bins = band_bins(rate, n, (300.0, 3500.0));
            let cfg = SrpConfig { grid_step_deg: 7.0, ..SrpConfig::default() };
            let mut srp = Srp::new(&a, rate, n, bins.clone(), &cfg).unwrap();
            let mut spectra = plane_wave(&a, rate, n, src, seed);
            // add independent noise so the map is not a clean peak
            let mut r = crate::motion::rng::SplitMix64::new(seed + 1);
            for s in spectra.iter_mut() { for v in s.iter_mut() { *v += Complex32::new(r.normal() as f32, r.normal() as f32); } }
            let mut map = vec![0.0; srp.grid().len];
            srp.map(&spectra, &[], &mut map);
            for (i, &v) in map.iter().enumerate() {
                let want = srp_exact(&a, rate, n, bins.clone(), &spectra, srp.grid().azimuth(i), 343.0);
                prop_assert!((v as f64 - want).abs() < 0.01, "az {}: {} vs {}", srp.grid().azimuth(i), v, want);
            }
        }
    }
}
