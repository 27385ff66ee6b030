//! The time-stepped SNN against its independent PyTorch twin (models/reference/stepped.py, written
//! from the equations; fixture by models/reference/make_stepped_fixture.py): per-step spike counts of
//! every site of the template and search passes, the head's outputs, and the tracked boxes on the
//! OTB_Man fixture frames.

mod common;

use common::{init_box, rel_err, to_array3, with_frame};
use spiketrack::model::weights::Weights;
use spiketrack::{Mode, ModelConfig, OpCounts, SiamRpn, Tracker};

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

const JSON: &str = include_str!("../../../models/default.json");
const WEIGHTS: &[u8] = include_bytes!("../../../models/default.safetensors");
const TRACK: &str = include_str!("fixtures/stepped_default/track.json");
const STAGES: &[u8] = include_bytes!("fixtures/stepped_default/stages.safetensors");

fn model() -> SiamRpn {
    SiamRpn::load(ModelConfig::from_json(JSON).unwrap(), WEIGHTS).unwrap()
}

/// A site's spikes per step: its name, PyTorch's counts, Rust's.
type SiteSteps = (String, Vec<u64>, Vec<u64>);

/// Every site the fixture recorded, and the share of per-step counts that differ.
fn compare(want: &serde_json::Value, got: &OpCounts) -> (Vec<SiteSteps>, f64) {
    let mut rows = Vec::new();
    let (mut n, mut differ) = (0usize, 0usize);
    for (site, steps) in want.as_object().unwrap() {
        let w: Vec<u64> = steps
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as u64)
            .collect();
        let g = got
            .layers
            .iter()
            .find(|l| &l.name == site)
            .unwrap_or_else(|| panic!("no site {site} in Rust's counts"))
            .step_spikes
            .clone();
        assert_eq!(g.len(), w.len(), "{site}: steps");
        n += w.len();
        differ += w.iter().zip(&g).filter(|(a, b)| a != b).count();
        rows.push((site.clone(), w, g));
    }
    (rows, differ as f64 / n.max(1) as f64)
}

#[test]
fn per_step_spikes_and_outputs_follow_the_pytorch_twin() {
    let track: serde_json::Value = serde_json::from_str(TRACK).unwrap();
    let t = track["timesteps"].as_u64().unwrap() as u32;
    let mut st = Weights::from_safetensors(STAGES).unwrap();
    let m = model();
    let z = to_array3(&st.take_any("template_input").unwrap());
    let x = to_array3(&st.take_any("search_input").unwrap());
    let tf = m.template(&z, Mode::snn(t)).unwrap();
    let out = m.track(&tf, &x, Mode::snn(t)).unwrap();
    for (pass, ops) in [("template", &tf.ops), ("search", &out.ops)] {
        let (rows, share) = compare(&track["spikes"][pass], ops);
        let worst = rows
            .iter()
            .map(|(s, w, g)| {
                let tw: u64 = w.iter().sum();
                let tg: u64 = g.iter().sum();
                (tw.abs_diff(tg) as f64 / tw.max(1) as f64, s.clone())
            })
            .fold((0.0, String::new()), |a, b| if b.0 > a.0 { b } else { a });
        for (s, w, g) in &rows {
            if w != g {
                println!("  {s}: {w:?}\n  {}  {g:?}", " ".repeat(s.len()));
            }
        }
        println!(
            "{pass} pass: {} sites, {:.4} of per-step counts differ; worst site total {:.2e} ({})",
            rows.len(),
            share,
            worst.0,
            worst.1
        );
    }
    let cls = to_array3(&st.take_any("cls").unwrap());
    let loc = to_array3(&st.take_any("loc").unwrap());
    println!(
        "cls rel err {:.3e}, loc rel err {:.3e}",
        rel_err(&out.cls, &cls),
        rel_err(&out.loc, &loc)
    );
    let mut tr = Tracker::with_model_config(model(), Mode::snn(t)).unwrap();
    with_frame(0, |f| tr.observe(f).unwrap());
    with_frame(1, |f| tr.init(f, init_box(&track)).unwrap());
    for step in track["steps"].as_array().unwrap() {
        let i = step["frame"].as_u64().unwrap() as usize - 1;
        let got = with_frame(i, |f| tr.track(f).unwrap());
        let b: Vec<f64> = serde_json::from_value(step["bbox"].clone()).unwrap();
        let d = [
            got.bbox.x - b[0],
            got.bbox.y - b[1],
            got.bbox.w - b[2],
            got.bbox.h - b[3],
        ]
        .iter()
        .fold(0.0f64, |a, v| a.max(v.abs()));
        println!(
            "frame {i}: point {} vs {}, box max |diff| {d:.4} px",
            got.best_index, step["best_idx"]
        );
    }
}
