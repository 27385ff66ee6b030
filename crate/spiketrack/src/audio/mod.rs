//! Listening: wake on speech, and where it came from, from a microphone array.
//!
//! Audio arrives as interleaved blocks (`&[i16]` or `&[f32]`, any length that is a whole number of
//! sample frames) with the stream's rate and channel count fixed at [`Listener::new`]; nothing here
//! reads a device, a file or a clock (time is the sample count). Per analysis frame (32 ms, every
//! 16 ms by default) the [`Listener`]:
//! 1. windows each channel (Hann), zero-pads it to `N = 2^ceil(log2(2 frame))` points and takes its
//!    spectrum (`realfft`);
//! 2. measures the speech band's level (`band_hz`, 300-3500 Hz: the formants and most of the
//!    consonants' energy below the 4-mic square's worst spatial aliasing; below 300 Hz fans and
//!    traffic dominate) as the band's mean square in dB re full scale, averaged over channels;
//! 3. runs the detector ([`vad`]) on that level, taken, once the noise field (5.) is learnt, on
//!    the power with the learnt noise's principal direction nulled from 1 kHz up
//!    ([`noise::NoiseField::nulled`], [`ListenConfig::noise_null_hz`]), with an onset that
//!    follows the noise level's spread;
//! 4. weights each bin by its estimated share of signal, `w_k = max(0, 1 - N_k / P_k)` (`P_k` the
//!    bin's power, `N_k` its noise power learnt while nothing is voiced), so noisy bins count less
//!    in the phase transform (an SNR-weighted GCC-PHAT; [`ListenConfig::snr_weighting`]);
//! 5. computes the steered response over the azimuth grid ([`srp_phat`], all pairs' GCC-PHAT);
//!    Before that, with [`ListenConfig::noise_field`], the bins where the frame looks like the
//!    learnt directional noise are masked ([`noise`]: the spatial covariance of the frames the
//!    detector calls noise, per bin) and the noise's learnt cross-power is subtracted from each
//!    pair's cross-spectrum ([`ListenConfig::noise_subtract`]);
//! 6. pools the responses over an event, each frame's weighted by the share of its power that is
//!    not an echo of the frame 16 ms before ([`ListenConfig::precedence`]: onsets carry the direct
//!    sound); a frame whose response at the event's direction is below a quarter of the pooled one
//!    does not keep the event going ([`ListenConfig::direction_gate`]); each event is a [`Piece`];
//! 7. joins the pieces split by pauses shorter than [`ListenConfig::utterance_gap_s`] into one
//!    utterance (never one from the learnt noise's direction with one from elsewhere:
//!    [`ListenConfig::split_at_noise`]) and reports one [`Wake`] for it, decided once the gap has passed ([`utterance`]),
//!    unless it is music (most of its power in a few lines: [`ListenConfig::tonal`]), comes from
//!    the learnt noise's place, or began before the noise field was learnt (its start-up window,
//!    the listener's first second: [`noise::STARTUP_FRAMES`]).
//!
//! Conventions: azimuth in degrees counter-clockwise from the array's +x axis ([`array`]); 2-mic
//! (linear) arrays report the front half-plane only; times are seconds from the first sample.
pub mod array;
pub mod gcc_phat;
pub mod noise;
pub mod pcm;
pub mod srp_phat;
pub mod utterance;
pub mod vad;
pub mod wake;

pub use array::MicArray;
pub use pcm::{parse_wav_header, wav_header, PcmSpec, SampleFormat, WavInfo};
pub use srp_phat::{AzimuthGrid, Srp, SrpConfig};
pub use utterance::Piece;
pub use vad::{Vad, VadConfig, VadState};
pub use wake::Wake;

use crate::error::{Error, Result};
use realfft::num_complex::Complex32;
use realfft::{RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// The listener's settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ListenConfig {
    /// Analysis frame, seconds (0.032: 512 samples at 16 kHz, a few pitch periods).
    pub frame_s: f64,
    /// Step between frames, seconds (0.016: half the frame).
    pub hop_s: f64,
    /// Speech band, Hz (300-3500; the upper edge is kept below 0.45 f_s).
    pub band_hz: (f64, f64),
    /// Weight bins by their estimated signal share (see the module doc; default on).
    pub snr_weighting: bool,
    /// Time constant of the per-bin noise estimate, seconds (1).
    pub noise_psd_s: f64,
    /// Fewest seconds of voiced frames (their count times the hop) an event must pool to wake
    /// (0.2): a guard for events merged over a gap ([`vad`]'s `merge_gap_s`), whose span counts
    /// the gap, against a few loud frames of babble stretched past the minimum duration; an event
    /// voiced throughout its 0.4 s minimum pools 25 frames (0.4 s). On the tuning set
    /// (`generate.py --rooms 5 --seed 2`) 0 and 0.2 gave the same wakes.
    pub min_voiced_s: f64,
    /// Direction gate: inside an event (after its first 5 voiced frames) a frame keeps the event
    /// going only if its steered response at the event's pooled direction is at least this share of
    /// the pooled response there (0.25; 0 = off), so other talkers and diffuse reverberation do not
    /// hold an event open. On the tuning set (`generate.py --rooms 5 --seed 2`) 0.25 shortened the
    /// 90th-percentile delay to the wake at 10 dB SNR from 128 to 119 ms without losing a wake;
    /// 0.5 cut it more at 20-30 dB but lost a tenth of the wakes at 10 dB.
    pub direction_gate: f32,
    /// Longest pause inside one utterance, seconds (0.6): pieces split by shorter pauses give one
    /// wake, decided this long after the last voiced frame ([`utterance`]).
    pub utterance_gap_s: f64,
    /// Seconds after a wake's decision during which new pieces are dropped (1.0: the robot turns).
    pub refractory_s: f64,
    /// Learn the noise's spatial covariance and mask the bins that look like it ([`noise`]).
    pub noise_field: bool,
    /// Time constant of the noise field, seconds (2).
    pub noise_field_s: f64,
    /// Run the detector on the band's power with the learnt noise's principal direction nulled
    /// ([`noise::NoiseField::nulled`]; needs `noise_field`; default on): a directional noise then
    /// does not raise the floor that speech from elsewhere must pass.
    pub noise_null: bool,
    /// Lowest frequency nulled, Hz (1000): below it the 4-mic square's steering vectors are
    /// nearly equal, so a null toward the noise takes the speech from elsewhere with it (on the
    /// tuning sets, RT60 0.5 s, nulling the whole band lowered the speech above the floor).
    pub noise_null_hz: f64,
    /// Subtract the learnt noise's cross-power from each pair's cross-spectrum before the phase
    /// transform (needs `noise_field`; default on): `G_ij,k = w_k D / max(|X_i X_j^*|, |D|)`,
    /// `D = X_i X_j^* - R_ij,k`, whose mean over an utterance's frames is nearly the talker's
    /// cross-spectrum alone (PHAT weighted by the frame's own magnitude), so a directional noise
    /// no longer pulls the pooled peak toward itself (on the tuning sets, seeds 2 and 3, 5 dB
    /// below the noise: first wakes within 15 degrees 58 and 61 % without, 75 and 69 % with).
    pub noise_subtract: bool,
    /// Pieces each too short to be speech wake together when their spans (first to last voiced
    /// frame) add up to this, seconds (0.3; 0 = never): at 5 dB below a directional noise "robot,
    /// come here" is heard as two or three short pieces (on the tuning sets, seeds 2 and 3, 0.3 s
    /// woke 3 % more of those utterances than 0.4 s; no wake in 16 minutes of each noise alone,
    /// seed 12).
    pub min_span_s: f64,
    /// Largest pooled noise share that still wakes (0.6); above it the utterance is taken for the
    /// directional noise itself.
    pub noise_reject: f32,
    /// Music is not speech: `(bandwidth in Hz of the strongest bins, largest pooled share of the
    /// power above the noise in them that wakes)`, (250, 0.86): a note and its harmonics put
    /// nearly all of it into a few lines, speech spreads it ([`wake::line_share`]; on the tuning
    /// sets, seeds 2 and 3, the speech pieces pooled at most 0.85 and the pieces of music-like
    /// notes alone at least 0.87; without this rule the notes alone woke 2-12 times in 4 minutes).
    pub tonal: (f64, f32),
    /// The learnt noise's direction: `(least contrast of its steered response (peak - mean),
    /// half-width in degrees)`, (0.08, 20: on the tuning sets directional noise gave 0.1-0.3, its direction within 7 degrees, and white noise up to 0.075); an utterance from within it is the noise source and does not wake
    /// ([`utterance`]).
    pub noise_direction: (f32, f64),
    /// Precedence (direct-path) weighting of the direction: `(delay_s, echo)`, (0.016, 0.7); a
    /// delay of 0 turns it off. In a reverberant room most of a sustained sound's power at the
    /// array is its own echoes, arriving from every wall, and the frames where the power has just
    /// risen carry mostly the direct sound (the precedence effect). A voiced frame's map is pooled
    /// with the weight `w_f keep_f`, `keep_f = max(0, 1 - echo P(t - delay) / P(t))`, `P` the
    /// band's power with the learnt directional noise nulled ([`noise::NoiseField::nulled`], so
    /// the noise's own swells do not count as onsets; the plain power before the field is
    /// learnt): a frame that only echoes what came `delay` before adds little, an onset its
    /// whole weight (the noise and line shares keep `w_f`). On the tuning sets (seeds 2 and 3,
    /// RT60 0.5 and 0.7 s, white noise, 60 utterances) (0.016, 0.7) lowered the median error
    /// from 3.5 to 2.5 degrees and the 90th percentile from 12.7 to 8.8; per bin instead of per
    /// frame it lost wakes under a directional noise 5 dB below the speech (a talk show's own
    /// onsets pulled the pooled peak to it).
    pub precedence: (f64, f32),
    /// A piece from the learnt noise's direction does not join an utterance from elsewhere, nor
    /// the other way round (default on; [`utterance`]).
    pub split_at_noise: bool,
    /// Direction search.
    pub srp: SrpConfig,
    /// Detector.
    pub vad: VadConfig,
}

impl Default for ListenConfig {
    fn default() -> Self {
        ListenConfig {
            frame_s: 0.032,
            hop_s: 0.016,
            band_hz: (300.0, 3500.0),
            snr_weighting: true,
            noise_psd_s: 1.0,
            direction_gate: 0.25,
            min_voiced_s: 0.2,
            utterance_gap_s: 0.6,
            refractory_s: 1.0,
            noise_field: true,
            noise_field_s: 2.0,
            noise_null: true,
            noise_null_hz: 1000.0,
            noise_subtract: true,
            min_span_s: 0.3,
            noise_reject: 0.6,
            tonal: (250.0, 0.86),
            noise_direction: (0.08, 20.0),
            precedence: (0.016, 0.7),
            split_at_noise: true,
            srp: SrpConfig::default(),
            vad: VadConfig::default(),
        }
    }
}

impl ListenConfig {
    /// Checks ranges: frame 4-256 ms, `0 < hop <= frame`, `50 <= lo < hi` Hz, a positive noise
    /// time constant, and the parts.
    pub fn validate(&self) -> Result<()> {
        let ok = (0.004..=0.256).contains(&self.frame_s)
            && self.hop_s > 0.0
            && self.hop_s <= self.frame_s
            && self.band_hz.0 >= 50.0
            && self.band_hz.1 > self.band_hz.0
            && self.band_hz.1.is_finite()
            && self.noise_psd_s.is_finite()
            && self.noise_psd_s > 0.0
            && (0.0..=1.0).contains(&self.direction_gate)
            && self.min_voiced_s.is_finite()
            && self.min_voiced_s >= 0.0
            && (0.0..=10.0).contains(&self.utterance_gap_s)
            && (0.0..=60.0).contains(&self.refractory_s)
            && self.noise_field_s.is_finite()
            && self.noise_field_s > 0.0
            && (0.0..=1.0).contains(&self.noise_reject)
            && self.noise_null_hz.is_finite()
            && self.noise_null_hz >= 0.0
            && (0.0..=10.0).contains(&self.min_span_s)
            && self.tonal.0.is_finite()
            && self.tonal.0 > 0.0
            && (0.0..=1.0).contains(&self.tonal.1)
            && (0.0..=1.0).contains(&self.noise_direction.0)
            && (0.0..=180.0).contains(&self.noise_direction.1)
            && (0.0..=1.0).contains(&self.precedence.0)
            && (0.0..=2.0).contains(&self.precedence.1);
        if !ok {
            return Err(Error::Config(format!(
                "listener settings out of range: frame {} s, hop {} s, band {:?} Hz, noise {} s, \
                 direction gate {}, min voiced {} s, utterance gap {} s, refractory {} s, \
                 noise field {} s, noise reject {}, noise null from {} Hz, min span {} s, \
                 tonal {:?}, noise direction {:?}, precedence {:?}",
                self.frame_s,
                self.hop_s,
                self.band_hz,
                self.noise_psd_s,
                self.direction_gate,
                self.min_voiced_s,
                self.utterance_gap_s,
                self.refractory_s,
                self.noise_field_s,
                self.noise_reject,
                self.noise_null_hz,
                self.min_span_s,
                self.tonal,
                self.noise_direction,
                self.precedence
            )));
        }
        self.srp.validate()?;
        self.vad.validate()
    }
}

/// One analysis frame, as reported.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FrameReport {
    /// End of the frame, seconds from the first sample.
    pub t_s: f64,
    /// Speech-band level the detector sees, dB re full scale (once the noise field is learnt,
    /// with the learnt noise nulled from 1 kHz up: [`ListenConfig::noise_null`]).
    pub level_db: f32,
    /// Noise floor, dB.
    pub floor_db: f32,
    /// Above the floor by the detector's offset.
    pub voiced: bool,
    /// Inside a (candidate) event.
    pub in_event: bool,
    /// This frame's direction (peak of its steered response), degrees.
    pub azimuth_deg: f64,
    /// Its steered response at the peak, `[-1, 1]`.
    pub coherence: f32,
}

/// What the listener heard in a block, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Heard {
    /// An analysis frame.
    Frame(FrameReport),
    /// A detector event (after the frame that ended it).
    Piece(Piece),
    /// A wake (after the frame that closed its utterance).
    Wake(Wake),
}

/// The streaming listener: its tables, buffers, detector and event state.
pub struct Listener {
    cfg: ListenConfig,
    array: MicArray,
    spec: PcmSpec,
    frame: usize,
    hop: usize,
    n_fft: usize,
    window: Vec<f32>,
    fft: Arc<dyn RealToComplex<f32>>,
    bins: std::ops::Range<usize>,
    level_scale: f64,
    pending: Vec<Vec<f32>>,
    scratch: Vec<f32>,
    fft_scratch: Vec<Complex32>,
    spectra: Vec<Vec<Complex32>>,
    power: Vec<f32>,
    nulled: Vec<f32>,
    /// Bins in the line share's top ([`ListenConfig::tonal`]).
    line_bins: usize,
    /// Bins of the band below [`ListenConfig::noise_null_hz`] (not nulled).
    null_from: usize,
    line_scratch: Vec<f32>,
    /// Whether the detector's floor was moved onto the nulled level.
    rebased: bool,
    noise: Option<Vec<f32>>,
    weights: Vec<f32>,
    /// The band's nulled power of the last frames (the precedence delay's, none when it is off),
    /// a ring indexed by the frame count ([`ListenConfig::precedence`]).
    past: Vec<f32>,
    srp: Srp,
    map: Vec<f32>,
    vad: Vad,
    pool: Pool,
    field: Option<NoiseField>,
    /// Frames the field learnt from the quiet frames near the floor (not the start-up window's
    /// others: [`noise::STARTUP_FRAMES`]).
    calm_learnt: u32,
    noise_map: Vec<f32>,
    coherent_from: usize,
    noise_at_start: Option<(f64, f32)>,
    group: Grouper,
    frames_done: u64,
    /// Sample frames taken so far (for [`Error::NonFiniteSample`]).
    samples_in: u64,
    converted: Vec<f32>,
}

use noise::NoiseField;

/// Below this share of its weight kept by the precedence weighting a frame's map does not take
/// part in the direction gate ([`ListenConfig::direction_gate`]): it is nearly all echo.
const MIN_KEEP: f32 = 0.1;

/// Time constant of the remembered noise direction's contrast, seconds.
const NOISE_MEMORY_S: f64 = 60.0;
use utterance::{Closed, GroupConfig, Grouper};
use wake::Pool;

impl std::fmt::Debug for Listener {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Listener")
            .field("array", &self.array.name)
            .field("spec", &self.spec)
            .field("frame", &self.frame)
            .field("hop", &self.hop)
            .field("n_fft", &self.n_fft)
            .finish_non_exhaustive()
    }
}

impl Listener {
    /// A listener for `array` on a stream of `spec` (its channels must be the array's microphones,
    /// in order).
    ///
    /// ```
    /// use spiketrack::audio::{Heard, ListenConfig, Listener, MicArray, PcmSpec};
    /// let a = MicArray::preset("stereo").unwrap();
    /// let mut l = Listener::new(a, PcmSpec { rate: 16000, channels: 2 }, ListenConfig::default()).unwrap();
    /// let heard = l.push_i16(&vec![0i16; 2 * 1600]).unwrap(); // 0.1 s of silence
    /// assert!(heard.iter().all(|h| matches!(h, Heard::Frame(_))));
    /// assert_eq!(heard.len(), 5); // 32 ms frames every 16 ms: the first ends at 32 ms
    /// assert!(l.push_i16(&[0i16; 3]).is_err()); // not a whole number of 2-channel frames
    /// ```
    pub fn new(array: MicArray, spec: PcmSpec, cfg: ListenConfig) -> Result<Listener> {
        cfg.validate()?;
        spec.validate()?;
        array.validate()?;
        if spec.channels != array.mics.len() {
            return Err(Error::ChannelMismatch {
                channels: spec.channels,
                mics: array.mics.len(),
                array: array.name.clone(),
            });
        }
        let rate = spec.rate as f64;
        let frame = ((cfg.frame_s * rate).round() as usize).max(16);
        let hop = ((cfg.hop_s * rate).round() as usize).clamp(1, frame);
        let n_fft = (2 * frame).next_power_of_two();
        let band = (cfg.band_hz.0, cfg.band_hz.1.min(0.45 * rate));
        let bins = gcc_phat::band_bins(spec.rate, n_fft, band);
        if bins.is_empty() {
            return Err(Error::Config(format!(
                "the band {:?} Hz holds no frequency bin at {} Hz",
                cfg.band_hz, spec.rate
            )));
        }
        // periodic Hann
        let window: Vec<f32> = (0..frame)
            .map(|n| {
                (0.5 - 0.5 * (2.0 * std::f64::consts::PI * n as f64 / frame as f64).cos()) as f32
            })
            .collect();
        let wsum: f64 = window.iter().map(|w| (*w as f64).powi(2)).sum();
        let fft = RealFftPlanner::<f32>::new().plan_fft_forward(n_fft);
        let srp = Srp::new(&array, spec.rate, n_fft, bins.clone(), &cfg.srp)?;
        let vad = Vad::new(cfg.vad.clone(), hop as f64 / rate, frame as f64 / rate)?;
        let grid_len = srp.grid().len;
        let hop_s = hop as f64 / rate;
        let frames_of = |s: f64| (s / hop_s).round().max(0.0) as u64;
        let group = Grouper::new(
            GroupConfig {
                gap: frames_of(cfg.utterance_gap_s),
                refractory: frames_of(cfg.refractory_s),
                max_frames: frames_of(cfg.vad.max_duration_s),
                min_voiced: (cfg.min_voiced_s / hop_s - 1e-9).ceil().max(0.0) as u32,
                noise_reject: cfg.noise_reject,
                min_span: frames_of(cfg.min_span_s),
                tonal_reject: cfg.tonal.1,
                noise_min: cfg.noise_direction.0,
                noise_width: cfg.noise_direction.1,
                need_noise: cfg.noise_field,
                split_at_noise: cfg.split_at_noise,
            },
            *srp.grid(),
        );
        let field = cfg
            .noise_field
            .then(|| NoiseField::new(spec.channels, bins.len()));
        let echo_frames = (cfg.precedence.0 / hop_s).round() as usize;
        Ok(Listener {
            level_scale: 2.0 / (n_fft as f64 * wsum),
            scratch: fft.make_input_vec(),
            fft_scratch: fft.make_scratch_vec(),
            spectra: vec![fft.make_output_vec(); spec.channels],
            pending: vec![Vec::with_capacity(4 * frame); spec.channels],
            power: vec![0.0; bins.len()],
            nulled: Vec::with_capacity(bins.len()),
            line_bins: ((cfg.tonal.0 * n_fft as f64 / rate).round() as usize).max(1),
            line_scratch: Vec::with_capacity(bins.len()),
            null_from: ((cfg.noise_null_hz * n_fft as f64 / rate).ceil() as usize)
                .saturating_sub(bins.start),
            rebased: false,
            weights: Vec::with_capacity(bins.len()),
            past: vec![f32::NAN; echo_frames],
            noise: None,
            map: vec![0.0; grid_len],
            pool: Pool::default(),
            field,
            calm_learnt: 0,
            noise_map: vec![0.0; grid_len],
            noise_at_start: None,
            coherent_from: ((1000.0 * n_fft as f64 / rate).ceil() as usize)
                .saturating_sub(bins.start),
            group,
            frames_done: 0,
            samples_in: 0,
            converted: Vec::new(),
            cfg,
            array,
            spec,
            frame,
            hop,
            n_fft,
            window,
            fft,
            bins,
            srp,
            vad,
        })
    }

    /// The array.
    pub fn array(&self) -> &MicArray {
        &self.array
    }

    /// The stream's rate and channels.
    pub fn spec(&self) -> PcmSpec {
        self.spec
    }

    /// Its settings.
    pub fn config(&self) -> &ListenConfig {
        &self.cfg
    }

    /// Samples per frame and per hop, and the transform size.
    pub fn sizes(&self) -> (usize, usize, usize) {
        (self.frame, self.hop, self.n_fft)
    }

    /// The azimuth grid of the steered responses.
    pub fn grid(&self) -> &AzimuthGrid {
        self.srp.grid()
    }

    /// Takes an interleaved block of 16-bit samples (`s / 32768`).
    pub fn push_i16(&mut self, block: &[i16]) -> Result<Vec<Heard>> {
        let mut v = std::mem::take(&mut self.converted);
        v.clear();
        v.extend(block.iter().map(|&s| s as f32 / 32768.0));
        let r = self.push_f32(&v);
        self.converted = v;
        r
    }

    /// Takes an interleaved block of float samples (full scale 1: beyond it they are clipped to
    /// `[-1, 1]`). A NaN or infinite sample refuses the whole block with
    /// [`Error::NonFiniteSample`] naming its sample frame (counted from the stream's start) and
    /// channel, before any of it is taken: a broken capture is an error, not silence.
    pub fn push_f32(&mut self, block: &[f32]) -> Result<Vec<Heard>> {
        let c = self.spec.channels;
        if block.len() % c != 0 {
            return Err(Error::Audio(format!(
                "a block of {} samples is not a whole number of {c}-channel frames",
                block.len()
            )));
        }
        if let Some(i) = block.iter().position(|s| !s.is_finite()) {
            return Err(Error::NonFiniteSample {
                frame: self.samples_in + (i / c) as u64,
                channel: i % c,
                value: block[i],
            });
        }
        self.samples_in += (block.len() / c) as u64;
        let mut heard = Vec::new();
        for chunk in block.chunks(self.hop * c) {
            for f in chunk.chunks_exact(c) {
                for (p, &s) in self.pending.iter_mut().zip(f) {
                    p.push(s.clamp(-1.0, 1.0));
                }
            }
            while self.pending[0].len() >= self.frame {
                self.analyse(&mut heard)?;
                for p in self.pending.iter_mut() {
                    p.drain(..self.hop);
                }
            }
        }
        Ok(heard)
    }

    fn analyse(&mut self, heard: &mut Vec<Heard>) -> Result<()> {
        let bins = self.bins.clone();
        self.power.iter_mut().for_each(|p| *p = 0.0);
        for (ch, spec) in self.pending.iter().zip(self.spectra.iter_mut()) {
            for ((s, x), w) in self.scratch.iter_mut().zip(ch).zip(&self.window) {
                *s = x * w;
            }
            self.scratch[self.frame..].iter_mut().for_each(|s| *s = 0.0);
            self.fft
                .process_with_scratch(&mut self.scratch, spec, &mut self.fft_scratch)
                .map_err(|e| Error::Audio(format!("FFT: {e}")))?;
            for (p, x) in self.power.iter_mut().zip(&spec[bins.clone()]) {
                *p += x.norm_sqr();
            }
        }
        let inv_c = 1.0 / self.spec.channels as f32;
        self.power.iter_mut().for_each(|p| *p *= inv_c);
        let band: f64 = self.power.iter().map(|&p| p as f64).sum();
        let raw_level = 10.0 * (band * self.level_scale + 1e-12).log10();
        // the detector's level: with the learnt directional noise nulled, once the field is learnt
        // (the floor is moved by the change the first time, so it need not fall to it at 3 dB/s)
        // and the precedence weighting's power: the band's with the learnt noise nulled in every
        // bin, so the noise's own rises do not pass for a talker's onsets (the plain power before
        // the field is learnt)
        let (level, direct) = match self
            .field
            .as_ref()
            .filter(|f| f.ready() && self.cfg.noise_null)
        {
            Some(field) => {
                field.nulled(&self.spectra, bins.clone(), &mut self.nulled);
                let direct: f32 = self.nulled.iter().sum();
                for (n, p) in self.nulled.iter_mut().zip(&self.power).take(self.null_from) {
                    *n = *p;
                }
                let s: f64 = self.nulled.iter().map(|&p| p as f64).sum();
                let l = 10.0 * (s * self.level_scale + 1e-12).log10();
                if !self.rebased {
                    self.vad.shift_floor(l - raw_level);
                    self.rebased = true;
                }
                (l, direct)
            }
            None => (raw_level, self.power.iter().sum()),
        };
        let hop_s = self.hop as f64 / self.spec.rate as f64;
        // the per-bin noise (learnt from frames the detector does not hear as voiced, below)
        let noise = self.noise.get_or_insert_with(|| self.power.clone());
        self.weights.clear();
        if self.cfg.snr_weighting {
            self.weights
                .extend(noise.iter().zip(&self.power).map(|(n, p)| {
                    if *p > 0.0 {
                        (1.0 - n / p).max(0.0)
                    } else {
                        0.0
                    }
                }));
            if self.weights.iter().sum::<f32>() < 1e-3 {
                // nothing above the noise anywhere: fall back to plain PHAT
                self.weights.clear();
            }
        }
        // the learnt directional noise out of the weights (its share of them pooled with the frame)
        let share = match &self.field {
            Some(field) => field.mask(&self.spectra, bins.clone(), &mut self.weights),
            None => 0.0,
        };
        // the share of the frame that is not an echo of `precedence.0` before
        let keep = precedence(
            direct,
            &mut self.past,
            self.frames_done,
            self.cfg.precedence.1,
        );
        if share > 0.0 && self.weights.iter().sum::<f32>() < 1e-3 {
            // everything looked like the noise: no direction from this frame
            self.map.iter_mut().for_each(|v| *v = 0.0);
        } else {
            match self
                .field
                .as_ref()
                .filter(|f| f.ready() && self.cfg.noise_subtract)
            {
                Some(field) => {
                    let (spectra, weights) = (&self.spectra, &self.weights);
                    let total = if weights.is_empty() {
                        bins.len() as f32
                    } else {
                        weights.iter().sum()
                    };
                    self.srp.map_with(
                        |i, j, g| match (spectra.get(i), spectra.get(j)) {
                            (Some(xi), Some(xj)) => {
                                g.clear();
                                for (n, k) in bins.clone().enumerate() {
                                    let a = xi.get(k).copied().unwrap_or_default();
                                    let b = xj.get(k).copied().unwrap_or_default();
                                    let c = a * b.conj();
                                    let w = weights.get(n).copied().unwrap_or(1.0);
                                    let d = c - field.cross(n, i, j);
                                    // where the noise estimate outweighs the frame, the
                                    // difference's own magnitude: no bin counts more than w_k
                                    let m = c.norm().max(d.norm());
                                    g.push(if m > 1e-20 {
                                        d * (w / m)
                                    } else {
                                        Complex32::new(0.0, 0.0)
                                    });
                                }
                                true
                            }
                            _ => false,
                        },
                        total,
                        &mut self.map,
                    );
                }
                None => self.srp.map(&self.spectra, &self.weights, &mut self.map),
            }
        }
        // a frame continues an event only if its sound comes from the event's direction (once a
        // few frames have set it): its response there is at least `direction_gate` of the pooled one
        // (a frame that is nearly all echo, `keep` under a tenth, says nothing either way)
        let consistent = match self.pool.best() {
            Some((i, v)) if self.pool.frames() >= 5 && keep >= MIN_KEEP => self
                .map
                .get(i)
                .is_none_or(|m| *m >= self.cfg.direction_gate * v),
            _ => true,
        };
        let step = self.vad.step_with(level, consistent);
        let quiet = !step.voiced && matches!(step.state, VadState::Idle | VadState::Warmup);
        // the noise is learnt outside events only: not in a merge gap (`Gap`), which is part of one
        if quiet {
            let a = (1.0 - (-hop_s / self.cfg.noise_psd_s).exp()) as f32;
            for (n, p) in noise.iter_mut().zip(&self.power) {
                *n += a * (p - *n);
            }
        }
        // the field from quiet frames within 3 dB of the floor (the rising edge of a word, not yet
        // voiced, would otherwise teach it the talker's direction), and from every frame until it
        // is learnt (noise::STARTUP_FRAMES: a talk show or music on from the first sample is
        // seldom that quiet)
        let calm = quiet && level < step.floor_db + 3.0;
        let calm_learnt = &mut self.calm_learnt;
        if let Some(field) = self
            .field
            .as_mut()
            .filter(|f| calm || !learnt(f, *calm_learnt))
        {
            let a = (1.0 - (-hop_s / self.cfg.noise_field_s).exp()) as f32;
            field.learn(&self.spectra, bins.clone(), a);
            *calm_learnt = calm_learnt.saturating_add(calm as u32);
            if learnt(field, *calm_learnt) {
                self.group.set_ready();
            }
            // the noise's own steered response, every 8 learnt frames
            if field.learnt() >= noise::DIRECTION_FRAMES && field.learnt() % 8 == 0 {
                let from = self.coherent_from;
                let total = field.directivity().len().saturating_sub(from).max(1) as f32;
                self.srp.map_with(
                    |i, j, g| field.coherence(i, j, from, g),
                    total,
                    &mut self.noise_map,
                );
                // remembered for about a minute (module `utterance`)
                let decay = (-8.0 * hop_s / NOISE_MEMORY_S).exp() as f32;
                self.group
                    .set_noise(self.srp.grid(), &self.noise_map, decay);
            }
        }
        let (azimuth_deg, coherence) = self.srp.grid().peak(&self.map).unwrap_or((0.0, 0.0));
        let f = self.frames_done;
        self.frames_done += 1;
        // a merged event's pool goes on over its gap, but the gap's frames are not pooled
        let in_event = matches!(step.state, VadState::Onset { .. } | VadState::Active { .. });
        match step.edge {
            vad::VadEdge::Candidate => {
                self.pool.clear();
                self.noise_at_start = self.group.noise();
            }
            vad::VadEdge::Dropped => self.pool.clear(),
            _ => {}
        }
        if in_event && step.voiced {
            let w = wake::frame_weight(level - step.floor_db, step.offset_db);
            self.pool.add_direct(&self.map, w, keep, share);
            let lines =
                wake::line_share(&self.power, noise, self.line_bins, &mut self.line_scratch);
            self.pool.add_lines(lines, w);
        }
        heard.push(Heard::Frame(FrameReport {
            t_s: self.t_end(f),
            level_db: level as f32,
            floor_db: step.floor_db as f32,
            voiced: step.voiced,
            in_event,
            azimuth_deg,
            coherence,
        }));
        if let vad::VadEdge::Ended { start, end, speech } = step.edge {
            // an event longer than the longest is a change of the noise, not a piece
            if self.vad.span_s(start, end) <= self.cfg.vad.max_duration_s {
                let noise = self.noise_at_start;
                let (closed, kept) = self.group.piece(start, end, &self.pool, speech, f, noise);
                if let Some(c) = closed {
                    self.report(&c, f, heard);
                }
                if let Some((az, conf)) = self.pool.peak(self.srp.grid()) {
                    heard.push(Heard::Piece(Piece {
                        azimuth_deg: az,
                        confidence: conf,
                        start_s: self.t_start(start),
                        end_s: self.t_end(end),
                        decided_s: self.t_end(f),
                        frames: self.pool.frames(),
                        speech,
                        noise_share: self.pool.noise_share(),
                        line_share: self.pool.line_share(),
                        refractory: !kept,
                        noise_azimuth_deg: noise.map(|n| n.0),
                        noise_contrast: noise.map_or(0.0, |n| n.1),
                    }));
                }
            }
            self.pool.clear();
        }
        let busy = match step.state {
            VadState::Onset { start, .. }
            | VadState::Active { start, .. }
            | VadState::Gap { start, .. } => Some(start),
            _ => None,
        };
        if let Some(c) = self.group.tick(f, busy) {
            self.report(&c, f, heard);
        }
        Ok(())
    }

    /// Start of frame `f`, seconds.
    fn t_start(&self, f: u64) -> f64 {
        f as f64 * self.hop as f64 / self.spec.rate as f64
    }

    /// End of frame `f`, seconds.
    fn t_end(&self, f: u64) -> f64 {
        (f as f64 * self.hop as f64 + self.frame as f64) / self.spec.rate as f64
    }

    fn report(&self, c: &Closed, now: u64, heard: &mut Vec<Heard>) {
        let grid = self.srp.grid();
        if let Some(w) = c.wake(grid, |f| self.t_start(f), |f| self.t_end(f), now) {
            heard.push(Heard::Wake(w));
        }
    }

    /// The end of the stream: closes the open utterance (its wake, if it wakes, is decided at the
    /// last frame analysed).
    pub fn finish(&mut self) -> Vec<Heard> {
        let mut heard = Vec::new();
        let now = self.frames_done.saturating_sub(1);
        if let Some(c) = self.group.close(now) {
            self.report(&c, now, &mut heard);
        }
        heard
    }
}

/// The precedence weighting of [`ListenConfig::precedence`]: the share of a frame of band power
/// `power` that is not an echo of the frame `ring.len()` frames before, `keep = max(0, 1 - echo
/// P(t - delay) / P(t))` in `[0, 1]`; `frame` indexes the ring, into which `power` is put for the
/// frame that many later. 1 while the ring is not yet full, or with an empty ring (off); 0 for a
/// frame with no power.
///
/// ```
/// # use spiketrack::audio::precedence;
/// let mut ring = vec![f32::NAN; 1];
/// assert_eq!(precedence(1.0, &mut ring, 0, 0.7), 1.0); // nothing before it yet
/// assert_eq!(precedence(4.0, &mut ring, 1, 0.5), 0.875); // an onset: 4 times the power
/// assert_eq!(precedence(2.0, &mut ring, 2, 0.5), 0.0); // a decay: all echo
/// assert_eq!(precedence(1.0, &mut [], 3, 0.5), 1.0); // off
/// ```
pub fn precedence(power: f32, ring: &mut [f32], frame: u64, echo: f32) -> f32 {
    if ring.is_empty() {
        return 1.0;
    }
    let slot = (frame % ring.len() as u64) as usize;
    let Some(past) = ring.get_mut(slot) else {
        return 1.0;
    };
    let keep = if !past.is_finite() {
        1.0
    } else if power > 0.0 && power.is_finite() {
        (1.0 - echo * *past / power).clamp(0.0, 1.0)
    } else {
        0.0
    };
    *past = if power.is_finite() { power } else { 0.0 };
    keep
}

/// Whether the field is learnt, which ends the start-up window ([`noise::STARTUP_FRAMES`]): it
/// is ready and learnt either [`noise::MIN_FRAMES`] quiet frames near the floor (a quiet room:
/// as soon as before) or the whole window (a room whose noise seldom falls that quiet).
fn learnt(field: &NoiseField, calm: u32) -> bool {
    field.ready() && (calm >= noise::MIN_FRAMES || field.learnt() >= noise::STARTUP_FRAMES)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A free-field plane wave of band-limited noise bursts from `azimuth_deg` plus independent
    /// white noise, interleaved: `on` = (start, end) seconds of each burst.
    pub(crate) fn scene(
        array: &MicArray,
        rate: u32,
        secs: f64,
        azimuth_deg: f64,
        on: &[(f64, f64)],
        snr_db: f64,
        seed: u64,
    ) -> Vec<f32> {
        let mut r = crate::motion::rng::SplitMix64::new(seed);
        let comps: Vec<(f64, f64)> = (0..60)
            .map(|_| {
                (
                    300.0 + 3000.0 * r.uniform(),
                    2.0 * std::f64::consts::PI * r.uniform(),
                )
            })
            .collect();
        let n = (secs * rate as f64) as usize;
        let t0 = azimuth_deg.to_radians();
        let delays: Vec<f64> = array
            .mics
            .iter()
            .map(|p| -(p[0] * t0.cos() + p[1] * t0.sin()) / 343.0)
            .collect();
        let sig_rms = (60.0f64 / 2.0).sqrt();
        let noise_sd = 0.05 * 10f64.powf(-snr_db / 20.0);
        let mut out = Vec::with_capacity(n * delays.len());
        for i in 0..n {
            for d in &delays {
                let t = i as f64 / rate as f64 - d;
                let g = on.iter().any(|&(a, b)| t >= a && t < b) as u8 as f64;
                let s: f64 = comps
                    .iter()
                    .map(|(f, p)| (2.0 * std::f64::consts::PI * f * t + p).sin())
                    .sum();
                out.push((0.05 * g * s / sig_rms + noise_sd * r.normal()) as f32);
            }
        }
        out
    }

    #[test]
    fn wakes_once_per_burst_in_the_right_direction() {
        for (name, az) in [
            ("respeaker4", 135.0),
            ("respeaker6", -60.0),
            ("stereo", 40.0),
        ] {
            let a = MicArray::preset(name).unwrap();
            let spec = PcmSpec {
                rate: 16000,
                channels: a.mics.len(),
            };
            let x = scene(
                &a,
                16000,
                5.5,
                az,
                &[(1.0, 1.8), (2.6, 2.7), (3.6, 4.2)],
                10.0,
                5,
            );
            let mut l = Listener::new(a, spec, ListenConfig::default()).unwrap();
            let mut wakes = Vec::new();
            // odd block sizes: the result must not depend on them
            for b in x.chunks(spec.channels * 999) {
                for h in l.push_f32(b).unwrap() {
                    if let Heard::Wake(w) = h {
                        wakes.push(w);
                    }
                }
            }
            // the 0.1 s burst is too short to be speech
            assert_eq!(wakes.len(), 2, "{name}: {wakes:?}");
            for (w, (s, e)) in wakes.iter().zip([(1.0, 1.8), (3.6, 4.2)]) {
                assert!(
                    array::wrap_deg(w.azimuth_deg - az).abs() < 3.0,
                    "{name}: {w:?}"
                );
                assert!(w.confidence > 0.5, "{w:?}");
                assert!(
                    (w.start_s - s).abs() < 0.05 && (w.end_s - e).abs() < 0.05,
                    "{w:?}"
                );
                // decided one utterance gap (0.6 s) and a frame after the end
                assert!(w.decided_s - e < 0.7 && w.decided_s - e > 0.55, "{w:?}");
                assert_eq!(w.pieces, 1);
            }
        }
    }

    #[test]
    fn an_event_wakes_only_with_enough_voiced_frames() {
        let a = MicArray::preset("respeaker4").unwrap();
        let spec = PcmSpec {
            rate: 16000,
            channels: 4,
        };
        // two bursts of 0.25 s, 0.15 s apart: each shorter than the 0.4 s minimum, merged into one
        // event of 0.65 s with about 0.5 s of voiced frames
        let x = scene(&a, 16000, 3.0, 60.0, &[(1.0, 1.25), (1.4, 1.65)], 20.0, 3);
        let wakes = |min_voiced_s: f64| {
            let cfg = ListenConfig {
                min_voiced_s,
                ..ListenConfig::default()
            };
            let mut l = Listener::new(a.clone(), spec, cfg).unwrap();
            l.push_f32(&x)
                .unwrap()
                .into_iter()
                .filter_map(|h| match h {
                    Heard::Wake(w) => Some(w),
                    _ => None,
                })
                .collect::<Vec<_>>()
        };
        let w = wakes(0.2);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            (w[0].start_s - 1.0).abs() < 0.05 && (w[0].end_s - 1.65).abs() < 0.05,
            "{w:?}"
        );
        assert!(
            array::wrap_deg(w[0].azimuth_deg - 60.0).abs() < 3.0,
            "{w:?}"
        );
        assert!(wakes(0.6).is_empty());
        let bad = ListenConfig {
            min_voiced_s: -0.1,
            ..ListenConfig::default()
        };
        assert!(Listener::new(a.clone(), spec, bad).is_err());
        for bad in [
            ListenConfig {
                tonal: (250.0, 1.5),
                ..ListenConfig::default()
            },
            ListenConfig {
                tonal: (f64::NAN, 0.8),
                ..ListenConfig::default()
            },
            ListenConfig {
                noise_null_hz: -1.0,
                ..ListenConfig::default()
            },
            ListenConfig {
                min_span_s: f64::INFINITY,
                ..ListenConfig::default()
            },
        ] {
            let e = Listener::new(a.clone(), spec, bad).unwrap_err();
            assert!(matches!(e, Error::Config(_)), "{e}");
        }
    }

    /// A test source: `(azimuth, rms, seed, sines, on)`.
    type Source<'a> = (f64, f64, u64, usize, &'a [(f64, f64)]);
    /// A source's tones `(f, phase)`, per-microphone delays, tone gain and on intervals.
    type Tones<'a> = (Vec<(f64, f64)>, Vec<f64>, f64, &'a [(f64, f64)]);

    /// Interleaved samples of plane waves: `(azimuth, rms, seed, sines, on)` each a sum of `sines`
    /// random tones in 300-3500 Hz switched on in the `on` intervals (empty: always), plus white
    /// sensor noise of standard deviation `sensor`.
    fn sources(array: &MicArray, secs: f64, srcs: &[Source], sensor: f64) -> Vec<f32> {
        let rate = 16000.0;
        let n = (secs * rate) as usize;
        let mut r = crate::motion::rng::SplitMix64::new(99);
        let tau = std::f64::consts::TAU;
        let parts: Vec<Tones> = srcs
            .iter()
            .map(|&(az, rms, seed, k, on)| {
                let mut q = crate::motion::rng::SplitMix64::new(seed);
                let comps = (0..k)
                    .map(|_| (300.0 + 3200.0 * q.uniform(), tau * q.uniform()))
                    .collect();
                let t0 = f64::to_radians(az);
                let d = array
                    .mics
                    .iter()
                    .map(|p| -(p[0] * t0.cos() + p[1] * t0.sin()) / 343.0)
                    .collect();
                (comps, d, rms / (k as f64 / 2.0).sqrt(), on)
            })
            .collect();
        let mut out = Vec::with_capacity(n * array.mics.len());
        for i in 0..n {
            for m in 0..array.mics.len() {
                let mut v = sensor * r.normal();
                for (comps, d, g, on) in &parts {
                    let t = i as f64 / rate - d[m];
                    if on.is_empty() || on.iter().any(|&(a, b)| t >= a && t < b) {
                        v += g * comps
                            .iter()
                            .map(|(f, p)| (tau * f * t + p).sin())
                            .sum::<f64>();
                    }
                }
                out.push(v as f32);
            }
        }
        out
    }

    fn wakes_of(x: &[f32], cfg: ListenConfig) -> Vec<Wake> {
        let a = MicArray::preset("respeaker4").unwrap();
        let spec = PcmSpec {
            rate: 16000,
            channels: 4,
        };
        let mut l = Listener::new(a, spec, cfg).unwrap();
        let mut h = l.push_f32(x).unwrap();
        h.extend(l.finish());
        h.into_iter()
            .filter_map(|h| match h {
                Heard::Wake(w) => Some(w),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn the_first_arrival_outweighs_a_later_sound_from_elsewhere() {
        // precedence: each word from 100 degrees, and from 100 ms into it until 100 ms after it
        // a sound from 200 degrees, 1.6 dB louder, with three times the word's tones (180
        // against 60): an echo's caricature, later and from elsewhere, and most of the
        // sustained frames' bins (pooled plainly it wins: the wake points at it)
        let a = MicArray::preset("respeaker4").unwrap();
        let words: &[(f64, f64)] = &[(2.0, 2.5), (2.8, 3.4)];
        let echo: &[(f64, f64)] = &[(2.1, 2.6), (2.9, 3.5)];
        let x = sources(
            &a,
            5.0,
            &[(100.0, 0.05, 1, 60, words), (200.0, 0.06, 4, 180, echo)],
            0.003,
        );
        let on = wakes_of(&x, ListenConfig::default());
        let off = wakes_of(
            &x,
            ListenConfig {
                precedence: (0.0, 0.7),
                ..ListenConfig::default()
            },
        );
        println!("precedence: {on:?}\nwithout: {off:?}");
        let err = |w: &Wake| array::wrap_deg(w.azimuth_deg - 100.0).abs();
        assert_eq!(on.len(), 1, "{on:?}");
        assert!(err(&on[0]) < 15.0, "{on:?}");
        assert!(off.iter().all(|w| err(w) > 45.0), "{off:?}");
    }

    #[test]
    fn a_directional_noise_is_learnt_and_taken_out() {
        let a = MicArray::preset("respeaker4").unwrap();
        let off = ListenConfig {
            noise_field: false,
            ..ListenConfig::default()
        };
        // a talker at 100 degrees (two words, 0.3 s apart) over a steady source at -20 degrees
        // 5 dB below it and sensor noise 25 dB below
        let words: &[(f64, f64)] = &[(2.0, 2.5), (2.8, 3.4)];
        let x = sources(
            &a,
            5.0,
            &[(100.0, 0.05, 1, 60, words), (-20.0, 0.028, 2, 300, &[])],
            0.003,
        );
        let on = wakes_of(&x, ListenConfig::default());
        let plain = wakes_of(&x, off.clone());
        println!("noise field: {on:?}\nwithout: {plain:?}");
        assert_eq!(on.len(), 1, "{on:?}");
        assert_eq!(on[0].pieces, 2);
        let err = |w: &Wake| array::wrap_deg(w.azimuth_deg - 100.0).abs();
        assert!(err(&on[0]) < 4.0, "{on:?}");
        assert!(
            plain.is_empty() || err(&on[0]) < err(&plain[0]),
            "{plain:?}"
        );
        // the source alone, getting louder by 11 dB for 0.8 s (a television's loud scene): with
        // the field it is the learnt noise and does not wake; without it, it wakes
        let loud: &[(f64, f64)] = &[(2.5, 3.3)];
        let y = sources(
            &a,
            5.0,
            &[(-20.0, 0.014, 2, 300, &[]), (-20.0, 0.05, 3, 60, loud)],
            0.003,
        );
        let on = wakes_of(&y, ListenConfig::default());
        let plain = wakes_of(&y, off);
        println!("noise alone: {on:?}\nwithout the field: {plain:?}");
        assert!(on.is_empty(), "{on:?}");
        assert_eq!(plain.len(), 1, "{plain:?}");
        assert!(array::wrap_deg(plain[0].azimuth_deg + 20.0).abs() < 5.0);
    }

    #[test]
    fn music_does_not_wake_and_a_quiet_talker_over_a_steady_noise_does() {
        let a = MicArray::preset("respeaker4").unwrap();
        // a note (4 partials) at 60 degrees for 0.9 s: nearly all its power in a few bins
        let note: &[(f64, f64)] = &[(2.0, 2.9)];
        let x = sources(&a, 4.0, &[(60.0, 0.05, 7, 4, note)], 0.003);
        assert!(wakes_of(&x, ListenConfig::default()).is_empty());
        let no_line_test = ListenConfig {
            tonal: (250.0, 1.0),
            ..ListenConfig::default()
        };
        assert_eq!(wakes_of(&x, no_line_test).len(), 1);
        // a talker-like source (60 partials) over a steady source from elsewhere, 8 dB above the
        // floor: heard with the adaptive onset (the fixed 9 dB onset of before misses it)
        let word: &[(f64, f64)] = &[(2.0, 2.8)];
        let y = sources(
            &a,
            4.0,
            &[(60.0, 0.03, 1, 60, word), (-90.0, 0.025, 2, 300, &[])],
            0.002,
        );
        let w = wakes_of(&y, ListenConfig::default());
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            array::wrap_deg(w[0].azimuth_deg - 60.0).abs() < 10.0,
            "{w:?}"
        );
        let fixed = ListenConfig {
            vad: VadConfig {
                spread_gain: 0.0,
                onset_db: 9.0,
                ..VadConfig::default()
            },
            ..ListenConfig::default()
        };
        assert!(wakes_of(&y, fixed).is_empty());
    }

    #[test]
    fn bad_streams_are_errors_not_panics() {
        let a = MicArray::preset("respeaker4").unwrap();
        let e = Listener::new(
            a.clone(),
            PcmSpec {
                rate: 16000,
                channels: 2,
            },
            ListenConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(
            e,
            Error::ChannelMismatch {
                channels: 2,
                mics: 4,
                ..
            }
        ));
        let spec = PcmSpec {
            rate: 44100,
            channels: 4,
        };
        let mut l = Listener::new(a, spec, ListenConfig::default()).unwrap();
        assert_eq!(l.sizes(), (1411, 706, 4096));
        assert!(l.push_f32(&[0.0; 5]).is_err());
        let junk: Vec<f32> = (0..4 * 44100)
            .map(|i| match i % 7 {
                0 => f32::MAX,
                1 => f32::MIN,
                2 => 1e30,
                _ => -1.0,
            })
            .collect();
        for h in l.push_f32(&junk).unwrap() {
            if let Heard::Frame(f) = h {
                assert!(f.azimuth_deg.is_finite());
            }
        }
        assert!(l.push_f32(&[]).unwrap().is_empty());
    }

    #[test]
    fn non_finite_samples_are_refused_by_position_and_nothing_is_taken() {
        let a = MicArray::preset("stereo").unwrap();
        let spec = PcmSpec {
            rate: 16000,
            channels: 2,
        };
        let mut l = Listener::new(a, spec, ListenConfig::default()).unwrap();
        l.push_f32(&[0.0; 2 * 1000]).unwrap();
        for (bad, channel) in [(f32::NAN, 1), (f32::INFINITY, 0), (f32::NEG_INFINITY, 1)] {
            let mut block = vec![0.0f32; 2 * 100];
            block[2 * 37 + channel] = bad;
            match l.push_f32(&block) {
                Err(Error::NonFiniteSample {
                    frame,
                    channel: c,
                    value,
                }) => {
                    assert_eq!((frame, c), (1037, channel));
                    assert_eq!(value.to_bits(), bad.to_bits());
                }
                other => panic!("{bad}: {other:?}"),
            }
        }
        // the refused blocks were not taken: the count goes on from 1000
        l.push_f32(&[0.0; 2 * 10]).unwrap();
        let mut block = vec![0.0f32; 2 * 5];
        block[0] = f32::NAN;
        let e = l.push_f32(&block).unwrap_err().to_string();
        assert_eq!(
            e,
            "audio sample frame 1010, channel 0 is NaN: samples must be finite"
        );
    }
}
