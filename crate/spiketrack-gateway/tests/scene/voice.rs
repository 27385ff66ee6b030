//! What the robot's microphone array hears of a talker in the scene: a synthetic voice (a gliding
//! harmonic series at 110-190 Hz with formant-like amplitudes and 4 Hz syllable bursts, 1.2 s) at a
//! fixed place in the world, in a free-field far-field model at the robot's pose: each microphone
//! gets the voice delayed by `-p . u / c` (evaluated exactly, the voice being a sum of sines) plus
//! independent white noise at 15 dB SNR.
use spiketrack::audio::{Heard, ListenConfig, Listener, MicArray, PcmSpec, Wake};
use spiketrack::control::wrap_angle;

/// Sample rate, Hz.
pub const RATE: u32 = 16000;

/// The array's recording of the talker at world `(x, y)` from a robot at `pose`, `lead` seconds of
/// noise before the 1.2 s voice and 0.6 s after; returns interleaved samples and the end of speech.
pub fn hear(
    pose: (f64, f64, f64),
    talker: (f64, f64),
    array: &MicArray,
    lead: f64,
) -> (Vec<f32>, f64) {
    let az = wrap_angle((talker.1 - pose.1).atan2(talker.0 - pose.0) - pose.2);
    let delays: Vec<f64> = array
        .mics
        .iter()
        .map(|p| -(p[0] * az.cos() + p[1] * az.sin()) / 343.0)
        .collect();
    let voice = |t: f64| -> f64 {
        if !(0.0..1.2).contains(&t) {
            return 0.0;
        }
        let f0 = 110.0 + 80.0 * (t / 1.2);
        let syllables = (std::f64::consts::PI * 4.0 * t).sin().abs().powf(0.5);
        let mut s = 0.0;
        for k in 1..=30 {
            let f = f0 * k as f64;
            // formant-like peaks near 500, 1500 and 2500 Hz
            let a: f64 = [500.0f64, 1500.0, 2500.0]
                .iter()
                .map(|c| (-((f - c) / 300.0).powi(2)).exp())
                .sum::<f64>()
                + 0.05;
            // the phase of a glide is the integral of its frequency
            let phase = 2.0 * std::f64::consts::PI * k as f64 * (110.0 * t + 40.0 * t * t / 1.2);
            s += a * phase.sin();
        }
        0.05 * syllables * s
    };
    let secs = lead + 1.2 + 0.6;
    let n = (secs * RATE as f64) as usize;
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut gauss = move || {
        // sum of 12 uniforms: close enough to Gaussian for sensor noise
        let mut s = 0.0;
        for _ in 0..12 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            s += (rng >> 11) as f64 / (1u64 << 53) as f64;
        }
        s - 6.0
    };
    // voice power over its active part, for the SNR
    let p: f64 = (0..(1.2 * RATE as f64) as usize)
        .map(|i| voice(i as f64 / RATE as f64).powi(2))
        .sum::<f64>()
        / (1.2 * RATE as f64);
    let sd = (p / 10f64.powf(15.0 / 10.0)).sqrt();
    let mut out = Vec::with_capacity(n * delays.len());
    for i in 0..n {
        let t = i as f64 / RATE as f64 - lead;
        for d in &delays {
            out.push((voice(t - d) + sd * gauss()) as f32);
        }
    }
    (out, lead + 1.2)
}

/// The wakes a fresh listener hears in `samples` (interleaved, at [`RATE`]), fed in 16 ms blocks.
pub fn listen(array: &MicArray, samples: &[f32]) -> Vec<Wake> {
    let spec = PcmSpec {
        rate: RATE,
        channels: array.mics.len(),
    };
    let mut l = Listener::new(array.clone(), spec, ListenConfig::default()).unwrap();
    let mut wakes = Vec::new();
    // 16 ms blocks, as a sound card delivers them
    for b in samples.chunks(256 * spec.channels) {
        for h in l.push_f32(b).unwrap() {
            if let Heard::Wake(w) = h {
                wakes.push(w);
            }
        }
    }
    // the end of the clip closes the utterance
    for h in l.finish() {
        if let Heard::Wake(w) = h {
            wakes.push(w);
        }
    }
    wakes
}
