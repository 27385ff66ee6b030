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

/// The shipped model with the fixture's neuron model and readout.
fn model(track: &serde_json::Value) -> SiamRpn {
    let mut c = ModelConfig::from_json(JSON).unwrap();
    c.snn.neuron = serde_json::from_value(track["neuron"].clone()).unwrap_or_default();
    c.snn.readout_from = track["readout_from"].as_u64().unwrap_or(0) as u32;
    SiamRpn::load(c, WEIGHTS).unwrap()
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

/// The first `(step, site)` whose count differs, in clock order: the earliest step, and within it the
/// earliest site in execution order (`order`: Rust's layers as they ran).
fn first_difference(rows: &[SiteSteps], order: &OpCounts) -> Option<(usize, String)> {
    let rank = |s: &str| {
        order
            .layers
            .iter()
            .position(|l| l.name == s)
            .unwrap_or(usize::MAX)
    };
    rows.iter()
        .filter_map(|(s, w, g)| {
            w.iter()
                .zip(g)
                .position(|(a, b)| a != b)
                .map(|t| (t, s.clone()))
        })
        .min_by_key(|(t, s)| (*t, rank(s)))
}

const STEM: &str = "backbone.features.0.0";

/// Rust's time-stepped network on exactly the fixture's inputs (the fused template and search crops)
/// gives PyTorch's spike counts step by step, site by site, until a neuron whose membrane lies
/// within float32 rounding of a firing edge (a stem neuron the fixture finds by running the stem in
/// float32 and float64, `stem_ties`, or one the twin had within `edge_tolerance` theta of an edge
/// at that site and step, `edges`) fires one step earlier or later; from there the difference
/// spreads, and the per-site totals, the head's outputs and the boxes stay close.
#[test]
fn per_step_spikes_and_outputs_follow_the_pytorch_twin() {
    let track: serde_json::Value = serde_json::from_str(TRACK).unwrap();
    let t = track["timesteps"].as_u64().unwrap() as u32;
    let mut st = Weights::from_safetensors(STAGES).unwrap();
    let m = model(&track);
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
        let first = first_difference(&rows, ops);
        println!(
            "{pass} pass: {} sites x {t} steps, {:.4} of the per-step counts differ, first at {first:?}; \
             worst site total off by {:.2e} ({}); float32 ties in the stem: {}",
            rows.len(),
            share,
            worst.0,
            worst.1,
            track["stem_ties"][pass]
        );
        assert!(rows.len() >= 20, "{pass}: every firing site recorded");
        if let Some((step, site)) = first {
            let tie = &track["stem_ties"][pass];
            let tie_step = tie["first_step"].as_u64().map(|s| s as usize);
            let at_stem_tie = site == STEM && tie_step.is_some_and(|k| step >= k);
            // or at a neuron the twin had within `edge_tolerance` theta of a firing edge at that
            // very site and step (float32 sums in another order flip such a spike)
            let near_edge = track["edges"][pass][&site][step]
                .as_u64()
                .is_some_and(|n| n > 0);
            assert!(
                at_stem_tie || near_edge,
                "{pass}: the first difference ({site}, step {step}) is neither at a stem tie ({tie}) \
                 nor at a membrane within {} theta of an edge",
                track["edge_tolerance"]
            );
        }
        assert!(worst.0 < 0.02, "{pass}: site totals within 2 %: {worst:?}");
    }
    let cls = to_array3(&st.take_any("cls").unwrap());
    let loc = to_array3(&st.take_any("loc").unwrap());
    let (ec, el) = (rel_err(&out.cls, &cls), rel_err(&out.loc, &loc));
    println!("head outputs: cls relative error {ec:.3e}, loc {el:.3e}");
    assert!(ec < 0.2 && el < 0.2, "cls {ec}, loc {el}");
    let mut tr = Tracker::new(model(&track), Mode::snn(t)).unwrap();
    with_frame(0, |f| tr.observe(f).unwrap());
    with_frame(1, |f| tr.init(f, init_box(&track)).unwrap());
    // until the two first pick different points of the score map the boxes agree to a fraction of
    // a pixel; after such a flip (two points within the tie cascade's error of each other) they
    // follow each other as two trackers of the same target
    let (mut worst, mut flipped, mut worst_iou) = (0.0f64, false, 1.0f64);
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
            "frame {}: point {} (PyTorch {}), box max |difference| {d:.4} px",
            i + 1,
            got.best_index,
            step["best_idx"]
        );
        flipped |= got.best_index as u64 != step["best_idx"].as_u64().unwrap_or(u64::MAX);
        if flipped {
            let theirs = spiketrack::BBox::new(b[0], b[1], b[2], b[3]);
            worst_iou = worst_iou.min(got.bbox.iou(&theirs));
        } else {
            worst = worst.max(d);
        }
    }
    println!(
        "before a point flip: box max |difference| {worst:.4} px; after: IoU >= {worst_iou:.3}"
    );
    // Burst neurons end each pass at the QCFS ANN's counts, and inherit its level flips: a
    // pre-activation within float rounding of a level edge that rounds the other way moves the
    // later layers by a level (as `default_model.rs` allows the ANN), so the boxes follow as the
    // ANN's do. Measured: the T = 2 burst default (L = 8, bursts of up to 4 spikes a step on
    // average): the template pass's counts all equal; in the first search pass a flip at step 1 in
    // block 3's output (`backbone.features.3.conv.7`, as the ANN's in default_model.rs) moves 42 %
    // of the later per-step counts, the boxes within 1.73 px before the point flips (frame 6), IoU
    // 0.799 after; the T = 4 default before it: every count and box equal (0.0000 px); its
    // weights on T = 8 steps 1.54 px (frame 4), IoU 0.790 after; memory neurons (T = 16): 0.46 px,
    // IoU 0.805.
    let before = if track["neuron"] == "burst" { 2.5 } else { 1.0 };
    assert!(
        worst < before,
        "boxes within {before} px of PyTorch's before a point flips: {worst}"
    );
    assert!(
        worst_iou > 0.7,
        "IoU to PyTorch's boxes after a flip: {worst_iou}"
    );
}
