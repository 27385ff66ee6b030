//! Per-stage latency of the tracker (a micro-benchmark, not a test): crop, network, decode, for
//! ANN and SNN modes, on the fixture models and a real frame. Native:
//! `cargo bench -p spiketrack --bench stages`; WASI (simd128): see README.
use spiketrack::{BBox, Frame, Mode, ModelConfig, PixelFormat, SiamRpn, Tracker};
use std::time::Instant;

const FRAME: &[u8] = include_bytes!("../tests/fixtures/frames/OTB_Man/0001.png");
const MODELS: [(&str, &str, &[u8]); 2] = [
    (
        "alex_tiny",
        include_str!("../tests/fixtures/alex_tiny/model.json"),
        include_bytes!("../tests/fixtures/alex_tiny/model.safetensors"),
    ),
    (
        "r50_tiny",
        include_str!("../tests/fixtures/r50_tiny/model.json"),
        include_bytes!("../tests/fixtures/r50_tiny/model.safetensors"),
    ),
];

fn main() {
    let img = image::load_from_memory(FRAME).expect("frame").to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let px = img.into_raw();
    let f = Frame::new(&px, w, h, PixelFormat::Rgb).expect("frame");
    let t0 = Instant::now();
    let clock = move || t0.elapsed().as_secs_f64() * 1e3;
    println!("| model | mode | crop ms | network ms | decode ms | MACs | ACs |\n|---|---|---|---|---|---|---|");
    for (name, json, bytes) in MODELS {
        for mode in [Mode::Ann, Mode::Snn { timesteps: 8 }] {
            let model =
                SiamRpn::load(ModelConfig::from_json(json).expect("cfg"), bytes).expect("model");
            let mut tr = Tracker::with_model_config(model, mode).expect("tracker");
            tr.set_clock(Box::new(clock));
            tr.init(&f, BBox::new(69.0, 48.0, 26.0, 39.0))
                .expect("init");
            let mut runs: Vec<(f64, f64, f64, u64, u64)> = (0..7)
                .map(|_| {
                    let t = tr.track(&f).expect("track");
                    (
                        t.timings.crop_ms,
                        t.timings.network_ms,
                        t.timings.decode_ms,
                        t.energy.macs,
                        t.energy.acs,
                    )
                })
                .collect();
            runs.drain(..2); // warm-up
            runs.sort_by(|a, b| a.1.total_cmp(&b.1));
            let m = runs[runs.len() / 2];
            println!(
                "| {name} | {mode:?} | {:.2} | {:.2} | {:.2} | {} | {} |",
                m.0, m.1, m.2, m.3, m.4
            );
        }
    }
}
