//! The time-stepped engine's record of a frame, pinned: the shipped model tracking the OTB_Man
//! fixture frames gives, per tracked frame, the same box (bit for bit) and the same per-layer counts
//! (MACs, ACs, spikes per step, membrane updates, neurons) as pinned, for its own neurons (burst) on
//! the shipped T = 2 and on 4 and 8 steps, and for memory and plain IF neurons on the same weights.
//! The expected values were written by the engine of commit e7162a0 when the mixed-level T = 2
//! default (`spiketrack_nanoban_t2_mixed`) shipped; that engine gave the previous default's record
//! (`spiketrack_nanoban_t2`, pinned by commit 984291e) bit for bit:
//!
//! `SPIKETRACK_WRITE_FRAME_RECORD=1 cargo test -p spiketrack --test frame_record`
//!
//! (which writes `tests/fixtures/frame_record/record.json` natively and then checks against it).

mod common;

use common::with_frame;
use spiketrack::snn::NeuronModel;
use spiketrack::{BBox, Mode, ModelConfig, SiamRpn, Tracker};

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

const JSON: &str = include_str!("../../../models/default.json");
const WEIGHTS: &[u8] = include_bytes!("../../../models/default.safetensors");
const RECORD: &str = include_str!("fixtures/frame_record/record.json");

/// The runs pinned: `(label, T, neuron model, tracked frames)`.
const RUNS: [(&str, u32, Option<NeuronModel>, usize); 5] = [
    ("default_t2", 2, None, 2),
    ("default_t4", 4, None, 2),
    ("default_t8", 8, None, 2),
    ("memory_t16", 16, Some(NeuronModel::Memory), 2),
    ("if_t4", 4, Some(NeuronModel::If), 2),
];

/// One run's record: per tracked frame the box as `f64` bits, the score's bits and the energy report
/// (its joules as bits).
fn record(t: u32, neuron: Option<NeuronModel>, frames: usize) -> serde_json::Value {
    let mut c = ModelConfig::from_json(JSON).unwrap();
    if let Some(n) = neuron {
        c.snn.neuron = n;
    }
    let m = SiamRpn::load(c, WEIGHTS).unwrap();
    let mut tr = Tracker::new(m, Mode::snn(t)).unwrap();
    with_frame(0, |f| {
        tr.init(f, BBox::new(69.0, 48.0, 26.0, 39.0)).unwrap()
    });
    let rows: Vec<serde_json::Value> = (1..=frames)
        .map(|i| {
            let tk = with_frame(i, |f| tr.track(f).unwrap());
            let b = tk.bbox;
            let mut e = serde_json::to_value(&tk.energy).unwrap();
            e["joules"] = serde_json::json!(tk.energy.joules.to_bits());
            serde_json::json!({
                "box_bits": [b.x.to_bits(), b.y.to_bits(), b.w.to_bits(), b.h.to_bits()],
                "box": [b.x, b.y, b.w, b.h],
                "score_bits": tk.score.to_bits(),
                "energy": e,
            })
        })
        .collect();
    serde_json::Value::Array(rows)
}

fn all_records() -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for (label, t, neuron, frames) in RUNS {
        out.insert(label.into(), record(t, neuron, frames));
    }
    serde_json::Value::Object(out)
}

#[test]
fn a_tracked_frame_gives_the_pinned_boxes_and_counts() {
    let got = all_records();
    #[cfg(not(target_arch = "wasm32"))]
    if std::env::var_os("SPIKETRACK_WRITE_FRAME_RECORD").is_some() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/frame_record/record.json"
        );
        std::fs::write(path, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
        return;
    }
    let want: serde_json::Value = serde_json::from_str(RECORD).unwrap();
    for (label, ..) in RUNS {
        let (w, g) = (&want[label], &got[label]);
        assert!(w.is_array(), "{label}: not in the fixture");
        for (i, (wf, gf)) in w
            .as_array()
            .unwrap()
            .iter()
            .zip(g.as_array().unwrap())
            .enumerate()
        {
            assert_eq!(wf["box_bits"], gf["box_bits"], "{label} frame {i}: box");
            assert_eq!(
                wf["score_bits"], gf["score_bits"],
                "{label} frame {i}: score"
            );
            let (wl, gl) = (
                &wf["energy"]["ops"]["layers"],
                &gf["energy"]["ops"]["layers"],
            );
            for (a, b) in wl.as_array().unwrap().iter().zip(gl.as_array().unwrap()) {
                assert_eq!(a, b, "{label} frame {i}: layer {}", a["name"]);
            }
            // the decimal box is for the reader (parsing it back may round): its bits are compared
            assert_eq!(wf["energy"], gf["energy"], "{label} frame {i}");
        }
        assert_eq!(w.as_array().map(Vec::len), g.as_array().map(Vec::len));
    }
}
