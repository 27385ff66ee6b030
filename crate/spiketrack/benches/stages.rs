//! Per-stage latency of the tracker (a micro-benchmark, not a test): crop, network, decode, for
//! ANN and SNN modes, on the fixture models and a real frame. Native:
//! `cargo bench -p spiketrack --bench stages`; WASI (simd128): `bash tests/bench/stages.sh` (docs/benchmark.md).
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

const WARMUP: usize = 3;
const REPS: usize = 9;

fn main() {
    let img = image::load_from_memory(FRAME).expect("frame").to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let px = img.into_raw();
    let f = Frame::new(&px, w, h, PixelFormat::Rgb).expect("frame");
    let t0 = Instant::now();
    let clock = move || t0.elapsed().as_secs_f64() * 1e3;
    println!(
        "| model | mode | crop ms | network ms | decode ms | frame ms (min) | MACs | ACs | energy mJ |\n|---|---|---|---|---|---|---|---|---|"
    );
    for (name, json, bytes) in MODELS {
        for mode in [
            Mode::Ann,
            Mode::snn(8),
            Mode::snn_on(8, spiketrack::snn::Schedule::Layerwise),
        ] {
            let model =
                SiamRpn::load(ModelConfig::from_json(json).expect("cfg"), bytes).expect("model");
            let mut tr = Tracker::new(model, mode).expect("tracker");
            tr.set_clock(Box::new(clock));
            let b = BBox::new(69.0, 48.0, 26.0, 39.0);
            tr.calibrate(&f, b).expect("calibrate");
            tr.init(&f, b).expect("init");
            // The same frame each time: after the first step the box is stable, so each run does the
            // same work. Warm-up first (V8 and caches), then medians per stage.
            for _ in 0..WARMUP {
                tr.track(&f).expect("track");
            }
            let runs: Vec<_> = (0..REPS).map(|_| tr.track(&f).expect("track")).collect();
            let med = |g: &dyn Fn(&spiketrack::Track) -> f64| {
                let mut v: Vec<f64> = runs.iter().map(g).collect();
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let total = |t: &spiketrack::Track| {
                t.timings.crop_ms + t.timings.network_ms + t.timings.decode_ms
            };
            let min_total = runs.iter().map(total).fold(f64::INFINITY, f64::min);
            let last = &runs[runs.len() - 1];
            println!(
                "| {name} | {mode:?} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {:.3} |",
                med(&|t| t.timings.crop_ms),
                med(&|t| t.timings.network_ms),
                med(&|t| t.timings.decode_ms),
                min_total,
                last.energy.macs,
                last.energy.acs,
                last.energy.joules * 1e3,
            );
        }
    }
}
