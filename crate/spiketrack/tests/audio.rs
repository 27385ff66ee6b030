//! The listener on recordings no one here wrote by hand: pyroomacoustics shoebox rooms with espeak-ng
//! speech and noise, written by `tests/audio/generate.py --fixtures crate/spiketrack/tests/fixtures/audio`
//! (its `meta.json` holds each clip's true azimuth, the speech interval at the array and
//! pyroomacoustics' own SRP-PHAT estimate on the same clip, `pra_srp_deg`). The clips are embedded,
//! so the same tests run natively, under WASI and in wasm32 under Node.
use proptest::prelude::*;
use spiketrack::audio::gcc_phat::gcc_phat;
use spiketrack::audio::{
    parse_wav_header, Heard, ListenConfig, Listener, MicArray, SampleFormat, Wake,
};
use spiketrack::Error;

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

const META: &str = include_str!("fixtures/audio/meta.json");
const CLIPS: [(&str, &[u8]); 4] = [
    (
        "respeaker4_white.wav",
        include_bytes!("fixtures/audio/respeaker4_white.wav"),
    ),
    (
        "respeaker4_babble.wav",
        include_bytes!("fixtures/audio/respeaker4_babble.wav"),
    ),
    (
        "respeaker6_fan.wav",
        include_bytes!("fixtures/audio/respeaker6_fan.wav"),
    ),
    (
        "stereo_white.wav",
        include_bytes!("fixtures/audio/stereo_white.wav"),
    ),
];

struct Clip {
    meta: serde_json::Value,
    array: MicArray,
    rate: u32,
    samples: Vec<f32>,
    pcm: Vec<i16>,
}

fn clips() -> Vec<Clip> {
    let meta: serde_json::Value = serde_json::from_str(META).unwrap();
    CLIPS
        .iter()
        .map(|(name, bytes)| {
            let m = meta["clips"]
                .as_array()
                .unwrap()
                .iter()
                .find(|c| c["file"] == *name)
                .unwrap()
                .clone();
            let w = parse_wav_header(bytes).unwrap();
            assert_eq!(w.format, SampleFormat::I16);
            let data = &bytes[w.data_offset..w.data_offset + w.data_len.unwrap() as usize];
            let mut samples = Vec::new();
            w.format.decode(data, &mut samples).unwrap();
            let pcm = data
                .chunks_exact(2)
                .map(|c| i16::from_le_bytes([c[0], c[1]]))
                .collect();
            let array = MicArray::preset(m["array"].as_str().unwrap()).unwrap();
            assert_eq!(w.spec.channels, array.mics.len());
            assert_eq!(w.spec.rate as u64, m["rate"].as_u64().unwrap());
            Clip {
                meta: m,
                array,
                rate: w.spec.rate,
                samples,
                pcm,
            }
        })
        .collect()
}

fn listen(c: &Clip, blocks: &[usize]) -> Vec<Heard> {
    let spec = spiketrack::audio::PcmSpec {
        rate: c.rate,
        channels: c.array.mics.len(),
    };
    let mut l = Listener::new(c.array.clone(), spec, ListenConfig::default()).unwrap();
    let mut out = Vec::new();
    let mut at = 0;
    let mut k = 0;
    while at < c.samples.len() {
        let left = (c.samples.len() - at) / spec.channels;
        let n = blocks[k % blocks.len()].min(left) * spec.channels;
        out.extend(l.push_f32(&c.samples[at..at + n]).unwrap());
        at += n;
        k += 1;
    }
    out.extend(l.finish());
    out
}

fn wakes(h: &[Heard]) -> Vec<Wake> {
    h.iter()
        .filter_map(|h| match h {
            Heard::Wake(w) => Some(*w),
            _ => None,
        })
        .collect()
}

fn err_deg(a: f64, b: f64) -> f64 {
    ((a - b + 180.0).rem_euclid(360.0) - 180.0).abs()
}

#[test]
fn each_clip_wakes_once_from_the_talkers_direction() {
    for c in clips() {
        let w = wakes(&listen(&c, &[1024]));
        let name = c.meta["file"].as_str().unwrap();
        assert_eq!(w.len(), 1, "{name}: {w:?}");
        let w = w[0];
        let mut truth = c.meta["azimuth_deg"].as_f64().unwrap();
        if c.array.linear_axis_deg().is_some() {
            truth = truth.abs(); // a linear array hears the front half-plane
        }
        let pra = c.meta["pra_srp_deg"].as_f64().unwrap();
        let (ours, theirs) = (err_deg(w.azimuth_deg, truth), err_deg(pra, truth));
        println!(
            "{name}: truth {truth:.1}, ours {:.1} (error {ours:.1}, confidence {:.2}), pyroomacoustics SRP {pra:.1} (error {theirs:.1})",
            w.azimuth_deg, w.confidence
        );
        assert!(ours <= 5.0, "{name}: {w:?} vs {truth}");
        assert!(ours <= theirs + 3.0, "{name}: ours {ours} pra {theirs}");
        let speech = c.meta["speech_s"].as_array().unwrap();
        let (s0, s1) = (speech[0].as_f64().unwrap(), speech[1].as_f64().unwrap());
        assert!((w.start_s - s0).abs() < 0.15, "{name}: start {w:?} vs {s0}");
        assert!(
            w.end_s > s1 - 0.2 && w.decided_s < s1 + 0.9,
            "{name}: {w:?} vs end {s1}"
        );
        assert!(w.confidence > 0.2 && w.confidence <= 1.0);
    }
}

#[test]
fn gcc_phat_of_the_opposite_pair_matches_the_geometry() {
    // over the speech interval, GCC-PHAT of the 4-mic square's opposite pairs (0, 2) and (1, 3)
    // gives the delays of a plane wave from the true azimuth: within a quarter sample for the pair
    // the talker is broadside to (87 degrees: pair 0-2), within one sample for the endfire pair,
    // whose correlation peak the talker's elevation (up to 0.5 m above the array) and the
    // reflections pull inward (measured 2.93 of 3.77 samples)
    let c = clips().into_iter().next().unwrap();
    let m = 4;
    let speech = c.meta["speech_s"].as_array().unwrap();
    let (s0, s1) = (
        (speech[0].as_f64().unwrap() * 16000.0) as usize,
        (speech[1].as_f64().unwrap() * 16000.0) as usize,
    );
    let ch = |k: usize| -> Vec<f32> { (s0..s1).map(|t| c.samples[t * m + k]).collect() };
    let truth = c.meta["azimuth_deg"].as_f64().unwrap();
    for (i, j, tol) in [(0, 2, 0.25), (1, 3, 1.0)] {
        let t = gcc_phat(&ch(i), &ch(j), 16000, 0.081 / 343.0, (300.0, 3500.0), 8).unwrap();
        let want = c.array.delay_s(i, j, truth, 343.0) * 16000.0;
        assert!(
            (t.lag_samples - want).abs() < tol,
            "pair {i}-{j}: {t:?} vs {want}"
        );
    }
}

#[test]
fn i16_and_f32_blocks_hear_the_same() {
    let c = &clips()[1];
    let spec = spiketrack::audio::PcmSpec {
        rate: c.rate,
        channels: 4,
    };
    let mut a = Listener::new(c.array.clone(), spec, ListenConfig::default()).unwrap();
    let mut b = Listener::new(c.array.clone(), spec, ListenConfig::default()).unwrap();
    let x = a.push_i16(&c.pcm).unwrap();
    let y = b.push_f32(&c.samples).unwrap();
    assert_eq!(x, y);
}

#[test]
fn streams_that_do_not_fit_the_array_are_errors() {
    let c = &clips()[0];
    let six = MicArray::preset("respeaker6").unwrap();
    let spec = spiketrack::audio::PcmSpec {
        rate: c.rate,
        channels: 4,
    };
    assert!(matches!(
        Listener::new(six, spec, ListenConfig::default()),
        Err(Error::ChannelMismatch {
            channels: 4,
            mics: 6,
            ..
        })
    ));
    let bytes = CLIPS[0].1;
    assert!(matches!(
        parse_wav_header(&bytes[..40]),
        Err(Error::Audio(m)) if m.contains("truncated")
    ));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(8))]
    /// The listener's output does not depend on how the stream is cut into blocks.
    #[test]
    fn any_block_sizes_give_the_same_frames_and_wakes(sizes in proptest::collection::vec(1usize..3000, 1..6)) {
        let c = &clips()[0];
        let whole = listen(c, &[1 << 24]);
        let cut = listen(c, &sizes);
        prop_assert_eq!(whole, cut);
    }
}
