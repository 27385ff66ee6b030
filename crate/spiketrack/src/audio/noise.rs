//! The noise field: the spatial covariance of the frames the detector calls noise, per frequency
//! bin, and a mask that takes a directional noise source out of the direction estimate.
//!
//! Learning: per bin `k` of the band, `R_k <- R_k + a (x_k x_k^H - R_k)` (an exponential mean, `a =
//! 1 - exp(-hop / tau)`) over the frames the detector hears as noise (and every frame of the
//! start-up window, [`STARTUP_FRAMES`]), with `x_k` the bin's spectra of
//! the `M` microphones. Every few learnt frames the principal eigenvector `u_k` of `R_k` (power
//! iteration from the previous one) and its share of the power, `d_k = lambda_1 / tr R_k` in
//! `[1 / M, 1]`, are refreshed: a single plane wave gives `d_k = 1` and `u_k` its steering vector,
//! spatially white noise `d_k` near `1 / M`.
//!
//! Masking: in a frame, the bin's share along the noise's direction is `rho_k = |u_k^H x_k|^2 /
//! |x_k|^2` (about `1 / M` for sound from elsewhere where the array resolves it, near 1 for the
//! noise itself). The bin keeps the weight `m_k = 1 - D_k (rho_k - 1 / M)^+ / (1 - 1 / M)`, with the
//! noise's directivity `D_k = ((d_k - 1 / M) / (1 - 1 / M) - knee)^+ / (1 - knee)` (`knee` 0.2: the
//! estimate's own spread for white noise over about 2 s of frames), so diffuse noise masks nothing
//! and a point source masks the bins where the frame looks like it. Below about 1 kHz the 4-mic
//! square cannot tell directions apart (all steering vectors are nearly equal), so those bins are
//! masked whenever the noise there is directional: the estimate then rests on the higher bins.
//!
//! The frame's masked share `1 - sum_k w_k m_k / sum_k w_k` (`w_k` the SNR weights) measures how much
//! of what it hears looks like the learnt noise; a wake whose pooled share exceeds
//! `ListenConfig::noise_reject` is taken for the noise source itself (a television's speech or
//! music) and not reported.
use realfft::num_complex::Complex32;

/// Learnt frames before the mask, the null and the noise's direction are used (0.51 s at the
/// default hop; 48 lost wakes on the tuning sets whose noise sounds from the first second).
pub const MIN_FRAMES: u32 = 32;
/// The start-up window: until the field is learnt, [`MIN_FRAMES`] of the frames the detector
/// hears as noise within 3 dB of its floor (a quiet room: as soon as without the window) or this
/// many frames of any kind (1.02 s at the default hop), it learns from every frame, then only from
/// those quiet ones; an utterance that began before it was learnt does not wake (the start-up
/// rule). A talk show or music on from the first sample keeps the level above that floor, so
/// learnt from quiet frames alone the field was often not learnt when a talker spoke 1-2 s in,
/// and the talker did not wake (seven of nine such misses on a fresh seed). On the tuning sets a
/// window of 32 frames pointed three first wakes at a talk show (it paused in the window); 48
/// and 64 pointed none and scored the same; 96 lost talkers who spoke early
/// (docs/audio_eval.md, fourth round). A talker heard in the window is learnt as noise: that
/// utterance does not wake, and the field forgets it over `ListenConfig::noise_field_s`.
pub const STARTUP_FRAMES: u32 = 64;
/// Learnt frames before the noise's direction is estimated (0.77 s): the steered response of
/// fewer frames of white noise can show a false peak (the stereo pair's fixture, 32 frames: a
/// contrast of 0.10, above the 0.08 that marks a direction).
pub const DIRECTION_FRAMES: u32 = 48;
/// Learnt frames between refreshes of the eigenvectors.
const REFRESH: u32 = 8;
/// Power iterations per refresh.
const ITERS: usize = 6;
/// Directivity below which a bin's noise counts as diffuse.
const KNEE: f32 = 0.2;

/// Per-bin spatial covariance of the noise, its principal direction and directivity.
#[derive(Debug, Clone)]
pub struct NoiseField {
    m: usize,
    bins: usize,
    /// `bins` Hermitian `m x m` matrices, row-major.
    cov: Vec<Complex32>,
    /// `bins` unit vectors of `m`.
    u: Vec<Complex32>,
    /// Per bin: the directivity `D_k` of the module doc, `[0, 1]`.
    dir: Vec<f32>,
    learnt: u32,
    since: u32,
    tmp: Vec<Complex32>,
}

impl NoiseField {
    /// An empty field for `mics` microphones and `bins` bins.
    pub fn new(mics: usize, bins: usize) -> NoiseField {
        let m = mics.max(1);
        let inv = 1.0 / (m as f32).sqrt();
        NoiseField {
            m,
            bins,
            cov: vec![Complex32::new(0.0, 0.0); bins * m * m],
            u: vec![Complex32::new(inv, 0.0); bins * m],
            dir: vec![0.0; bins],
            learnt: 0,
            since: 0,
            tmp: vec![Complex32::new(0.0, 0.0); m],
        }
    }

    /// Frames learnt so far.
    pub fn learnt(&self) -> u32 {
        self.learnt
    }

    /// Per bin: the directivity `D_k` (0 until [`MIN_FRAMES`] frames are learnt).
    pub fn directivity(&self) -> &[f32] {
        &self.dir
    }

    /// The principal direction of bin `k` (a unit vector over the microphones).
    pub fn principal(&self, k: usize) -> &[Complex32] {
        let m = self.m;
        self.u.get(k * m..(k + 1) * m).unwrap_or(&[])
    }

    /// Learns one noise frame: `spectra[c][band.start + k]` is microphone `c`'s bin `k`; `a` the
    /// step of the exponential mean (the first frame is taken whole).
    pub fn learn(&mut self, spectra: &[Vec<Complex32>], band: std::ops::Range<usize>, a: f32) {
        let m = self.m;
        if spectra.len() != m {
            return;
        }
        let a = if self.learnt == 0 { 1.0 } else { a };
        for (k, b) in band.enumerate().take(self.bins) {
            let r = &mut self.cov[k * m * m..(k + 1) * m * m];
            for i in 0..m {
                let xi = spectra[i].get(b).copied().unwrap_or_default();
                for j in i..m {
                    let xj = spectra[j].get(b).copied().unwrap_or_default();
                    let v = xi * xj.conj();
                    let e = &mut r[i * m + j];
                    *e += (v - *e) * a;
                    if j != i {
                        r[j * m + i] = e.conj();
                    }
                }
            }
        }
        self.learnt = self.learnt.saturating_add(1);
        self.since += 1;
        if self.learnt >= MIN_FRAMES && (self.since >= REFRESH || self.learnt == MIN_FRAMES) {
            self.refresh();
        }
    }

    /// Recomputes every bin's principal eigenvector (power iteration) and directivity.
    fn refresh(&mut self) {
        self.since = 0;
        let m = self.m;
        let floor = 1.0 / m as f32;
        for k in 0..self.bins {
            let r = &self.cov[k * m * m..(k + 1) * m * m];
            let trace: f32 = (0..m).map(|i| r[i * m + i].re).sum();
            if !(trace.is_finite() && trace > 0.0) {
                self.dir[k] = 0.0;
                continue;
            }
            let u = &mut self.u[k * m..(k + 1) * m];
            let mut lambda = 0.0f32;
            for _ in 0..ITERS {
                for (i, t) in self.tmp.iter_mut().enumerate() {
                    *t = (0..m).map(|j| r[i * m + j] * u[j]).sum();
                }
                let n = self.tmp.iter().map(|t| t.norm_sqr()).sum::<f32>().sqrt();
                if !(n.is_finite() && n > 0.0) {
                    break;
                }
                lambda = n;
                for (ui, t) in u.iter_mut().zip(&self.tmp) {
                    *ui = t / n;
                }
            }
            let d = ((lambda / trace).clamp(floor, 1.0) - floor) / (1.0 - floor).max(1e-6);
            self.dir[k] = ((d - KNEE) / (1.0 - KNEE)).clamp(0.0, 1.0);
        }
    }

    /// The coherence of microphones `i` and `j` in the band's bins from index `from` on, `R_ij /
    /// sqrt(R_ii R_jj)` (into `g`, 0 below `from`; `false` before [`MIN_FRAMES`] frames): its
    /// steered response peaks at a directional noise's azimuth with about the noise's coherent
    /// share of the power, and stays near 0 for diffuse noise. The listener starts at 1 kHz: below
    /// it every field is coherent across a small array, whatever its direction.
    pub fn coherence(&self, i: usize, j: usize, from: usize, g: &mut Vec<Complex32>) -> bool {
        let m = self.m;
        if self.learnt < MIN_FRAMES || i >= m || j >= m {
            return false;
        }
        g.clear();
        for k in 0..self.bins {
            let r = &self.cov[k * m * m..(k + 1) * m * m];
            let d = (r[i * m + i].re * r[j * m + j].re).sqrt();
            g.push(if k >= from && d > 0.0 && d.is_finite() {
                r[i * m + j] / d
            } else {
                Complex32::new(0.0, 0.0)
            });
        }
        true
    }

    /// Whether [`MIN_FRAMES`] frames are learnt (the mask, the null and the direction are used).
    pub fn ready(&self) -> bool {
        self.learnt >= MIN_FRAMES
    }

    /// The band's per-bin power with the learnt noise's principal direction nulled in proportion
    /// to its directivity (into `out`, one value per bin of `band`, the mean over microphones):
    /// `y_k = (I - D_k u_k u_k^H) x_k`, `|y_k|^2 = |x_k|^2 - D_k (2 - D_k) |u_k^H x_k|^2`, so a
    /// point source's bins lose its power while sound from elsewhere keeps what the array tells
    /// apart from it (diffuse noise, `D_k = 0`, is left alone). The detector's level is taken on
    /// it, so a directional noise does not raise the floor that speech from elsewhere must pass.
    /// Before the field is [`NoiseField::ready`] (or with a wrong microphone count) it is the plain
    /// power.
    ///
    /// ```
    /// use realfft::num_complex::Complex32 as C;
    /// use spiketrack::audio::noise::NoiseField;
    /// let mut f = NoiseField::new(2, 1);
    /// let wave = vec![vec![C::new(1.0, 0.0)], vec![C::new(0.0, 1.0)]]; // one bin, a plane wave
    /// for _ in 0..64 { f.learn(&wave, 0..1, 0.1); }
    /// let mut out = Vec::new();
    /// f.nulled(&wave, 0..1, &mut out);
    /// assert!(out[0] < 1e-6); // the learnt source is gone
    /// let other = vec![vec![C::new(1.0, 0.0)], vec![C::new(0.0, -1.0)]];
    /// f.nulled(&other, 0..1, &mut out);
    /// assert!((out[0] - 1.0).abs() < 1e-5); // orthogonal to it: kept whole
    /// ```
    pub fn nulled(
        &self,
        spectra: &[Vec<Complex32>],
        band: std::ops::Range<usize>,
        out: &mut Vec<f32>,
    ) {
        let m = self.m;
        out.clear();
        let ready = self.ready() && spectra.len() == m;
        let inv = 1.0 / spectra.len().max(1) as f32;
        for (k, b) in band.enumerate() {
            let energy: f32 = spectra
                .iter()
                .map(|c| c.get(b).copied().unwrap_or_default().norm_sqr())
                .sum();
            let dk = if ready {
                self.dir.get(k).copied().unwrap_or(0.0)
            } else {
                0.0
            };
            let mut p = energy;
            if dk > 0.0 {
                let u = &self.u[k * m..(k + 1) * m];
                let proj: Complex32 = spectra
                    .iter()
                    .zip(u)
                    .map(|(c, uc)| uc.conj() * c.get(b).copied().unwrap_or_default())
                    .sum();
                p = (energy - dk * (2.0 - dk) * proj.norm_sqr()).max(0.0);
            }
            out.push(p * inv);
        }
    }

    /// The learnt cross-power `R_ij` of microphones `i` and `j` in band bin `k` (0 before the
    /// field is [`NoiseField::ready`] or out of range).
    pub fn cross(&self, k: usize, i: usize, j: usize) -> Complex32 {
        let m = self.m;
        if !self.ready() || i >= m || j >= m || k >= self.bins {
            return Complex32::new(0.0, 0.0);
        }
        self.cov[k * m * m + i * m + j]
    }

    /// Multiplies `weights` (the band's, empty = all 1) by the mask `m_k` of the module doc for
    /// this frame's spectra and returns the masked share of the weight, `[0, 1]` (0 until the field
    /// is learnt).
    pub fn mask(
        &self,
        spectra: &[Vec<Complex32>],
        band: std::ops::Range<usize>,
        weights: &mut Vec<f32>,
    ) -> f32 {
        let m = self.m;
        if self.learnt < MIN_FRAMES || spectra.len() != m || m < 2 {
            return 0.0;
        }
        let nb = band.len().min(self.bins);
        if weights.is_empty() {
            weights.resize(nb, 1.0);
        }
        let floor = 1.0 / m as f32;
        let (mut before, mut after) = (0.0f32, 0.0f32);
        for (k, b) in band.enumerate().take(nb) {
            let Some(w) = weights.get_mut(k) else { break };
            before += *w;
            let dk = self.dir[k];
            if dk > 0.0 {
                let u = &self.u[k * m..(k + 1) * m];
                let (mut proj, mut energy) = (Complex32::new(0.0, 0.0), 0.0f32);
                for (c, uc) in spectra.iter().zip(u) {
                    let x = c.get(b).copied().unwrap_or_default();
                    proj += uc.conj() * x;
                    energy += x.norm_sqr();
                }
                if energy > 0.0 {
                    let rho = (proj.norm_sqr() / energy).clamp(0.0, 1.0);
                    let mk = 1.0 - dk * ((rho - floor).max(0.0) / (1.0 - floor));
                    *w *= mk.clamp(0.0, 1.0);
                }
            }
            after += *w;
        }
        if before > 0.0 {
            (1.0 - after / before).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::audio::gcc_phat::band_bins;
    use crate::audio::srp_phat::tests::plane_wave;
    use crate::audio::MicArray;

    fn white(m: usize, n: usize, seed: u64) -> Vec<Vec<Complex32>> {
        let mut r = crate::motion::rng::SplitMix64::new(seed);
        (0..m)
            .map(|_| {
                (0..n)
                    .map(|_| Complex32::new(r.normal() as f32, r.normal() as f32))
                    .collect()
            })
            .collect()
    }

    fn add(a: &mut [Vec<Complex32>], b: &[Vec<Complex32>], g: f32) {
        for (x, y) in a.iter_mut().zip(b) {
            for (p, q) in x.iter_mut().zip(y) {
                *p += q * g;
            }
        }
    }

    #[test]
    fn a_point_source_is_learnt_and_masked_and_white_noise_is_not() {
        let a = MicArray::preset("respeaker4").unwrap();
        let (rate, n) = (16000, 1024);
        let band = band_bins(rate, n, (300.0, 3500.0));
        let mut f = NoiseField::new(4, band.len());
        let mut diffuse = NoiseField::new(4, band.len());
        let alpha = 1.0 - (-0.016f32 / 2.0).exp();
        for s in 0..200 {
            // a source at 30 degrees (new random phases every frame) over weaker sensor noise
            let mut x = plane_wave(&a, rate, n, 30.0, s);
            add(&mut x, &white(4, n / 2 + 1, 1000 + s), 0.1);
            f.learn(&x, band.clone(), alpha);
            diffuse.learn(&white(4, n / 2 + 1, 5000 + s), band.clone(), alpha);
        }
        let high = band.len() / 2..band.len(); // above about 1.9 kHz
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!(
            mean(&f.directivity()[high.clone()]) > 0.9,
            "{:?}",
            f.directivity()
        );
        assert!(
            mean(diffuse.directivity()) < 0.1,
            "{:?}",
            diffuse.directivity()
        );
        // the principal vector is the source's steering vector (up to a phase)
        let probe = plane_wave(&a, rate, n, 30.0, 999);
        let k = band.len() - 10;
        let b = band.start + k;
        let e: f32 = probe.iter().map(|c| c[b].norm_sqr()).sum();
        let p: Complex32 = probe
            .iter()
            .zip(f.principal(k))
            .map(|(c, u)| u.conj() * c[b])
            .sum();
        assert!(p.norm_sqr() / e > 0.98, "{}", p.norm_sqr() / e);
        // the noise's own frames are masked; a talker at 150 degrees keeps most high bins
        let mut w = Vec::new();
        let share_noise = f.mask(&plane_wave(&a, rate, n, 30.0, 77), band.clone(), &mut w);
        let mut w2 = Vec::new();
        let share_talker = f.mask(&plane_wave(&a, rate, n, 150.0, 78), band.clone(), &mut w2);
        assert!(share_noise > 0.9, "{share_noise}");
        assert!(share_talker < 0.5, "{share_talker}");
        assert!(mean(&w2[high.clone()]) > 0.6, "{:?}", &w2[high]);
        // white noise learnt: almost nothing masked
        let mut w3 = Vec::new();
        let s = diffuse.mask(&plane_wave(&a, rate, n, 30.0, 79), band.clone(), &mut w3);
        assert!(s < 0.1, "{s}");
        // nothing learnt yet: no mask
        let empty = NoiseField::new(4, band.len());
        let mut w4 = vec![1.0; band.len()];
        assert_eq!(empty.mask(&probe, band.clone(), &mut w4), 0.0);
        assert!(w4.iter().all(|v| *v == 1.0));
        // non-finite or missing input: no panic, finite results
        let mut bad = probe.clone();
        bad[0][b] = Complex32::new(f32::NAN, 0.0);
        let mut w5 = Vec::new();
        let _ = f.mask(&bad[..3], band.clone(), &mut w5);
        let _ = f.mask(&bad, band, &mut w5);
    }
}
