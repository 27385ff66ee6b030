//! The kernels split across threads (`spiketrack::par`, the `threads` feature) give the one-thread
//! result bit for bit: the shipped model tracking the OTB_Man fixture frames in pools of 1, 2 and 3
//! threads gives the same boxes, scores and op counts (spikes per layer and step included) for the
//! ANN, the time-stepped SNN at T = 4 and 16 and the layerwise SNN.
#![cfg(feature = "threads")]

mod common;

use common::with_frame;
use spiketrack::snn::Schedule;
use spiketrack::{BBox, Mode, ModelConfig, SiamRpn, Tracker};

const JSON: &str = include_str!("../../../models/default.json");
const WEIGHTS: &[u8] = include_bytes!("../../../models/default.safetensors");

/// Per tracked frame: the box and score as bits and the whole energy report (per-layer counts).
fn record(mode: Mode, frames: usize) -> Vec<serde_json::Value> {
    let m = SiamRpn::load(ModelConfig::from_json(JSON).unwrap(), WEIGHTS).unwrap();
    let mut tr = Tracker::new(m, mode).unwrap();
    with_frame(0, |f| {
        tr.init(f, BBox::new(69.0, 48.0, 26.0, 39.0)).unwrap()
    });
    (1..=frames)
        .map(|i| {
            let tk = with_frame(i, |f| tr.track(f).unwrap());
            let b = tk.bbox;
            serde_json::json!({
                "box_bits": [b.x.to_bits(), b.y.to_bits(), b.w.to_bits(), b.h.to_bits()],
                "score_bits": tk.score.to_bits(),
                "joules_bits": tk.energy.joules.to_bits(),
                "energy": serde_json::to_value(&tk.energy).unwrap(),
            })
        })
        .collect()
}

fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn every_thread_count_gives_the_one_thread_frames_bit_for_bit() {
    let modes = [
        (Mode::Ann, 3),
        (Mode::snn(4), 3),
        (Mode::snn(16), 2),
        (Mode::snn_on(16, Schedule::Layerwise), 2),
    ];
    for (mode, frames) in modes {
        let one = in_pool(1, || {
            assert_eq!(spiketrack::par::threads(), 1);
            record(mode, frames)
        });
        assert!(!one.is_empty());
        for n in [2, 3] {
            let many = in_pool(n, || {
                assert_eq!(spiketrack::par::threads(), n);
                record(mode, frames)
            });
            assert_eq!(one, many, "{} with {n} threads", mode.label());
        }
    }
}
