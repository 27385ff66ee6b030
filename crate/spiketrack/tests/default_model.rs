//! The shipped default model (`models/default.{json,safetensors}`: the L = 8 network of
//! `models/pipeline.py default` on T = 2 steps, a distilled spiking backbone under NanoTrack v2's
//! head, burst neurons): it loads, fits the architecture budget, its Rust outputs follow the PyTorch twin on real
//! frames (fixtures by models/train/make_default_fixture.py), its layerwise SNN at T = L
//! tracks like its ANN, its time-stepped SNN (the default mode) ends its passes at the ANN's outputs
//! and holds OTB_Man above a floor, the previous default with its fusion tracks as without it, and
//! the motion model's fusion (models/fused/spiketrack_nanoban_motion_t4) is not the identity.

mod common;

use common::{hwc_to_chw, init_box, rel_err, to_array3, with_frame};
use spiketrack::model::weights::Weights;
use spiketrack::model::{BackboneConfig, HeadConfig};
use spiketrack::{BBox, Mode, ModelConfig, SiamRpn, Tracker};

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

const JSON: &str = include_str!("../../../models/default.json");
const WEIGHTS: &[u8] = include_bytes!("../../../models/default.safetensors");
const QCFS_TRACK: &str = include_str!("fixtures/default_model/qcfs/track.json");
const QCFS_STAGES: &[u8] = include_bytes!("fixtures/default_model/qcfs/stages.safetensors");
const RELU_TRACK: &str = include_str!("fixtures/default_model/relu/track.json");
const RELU_STAGES: &[u8] = include_bytes!("fixtures/default_model/relu/stages.safetensors");

fn config(qcfs: bool) -> ModelConfig {
    let mut c = ModelConfig::from_json(JSON).unwrap();
    if !qcfs {
        c.snn.qcfs_levels = None;
        c.snn.site_levels.clear();
    }
    c
}

fn model(qcfs: bool) -> SiamRpn {
    SiamRpn::load(config(qcfs), WEIGHTS).unwrap()
}

#[test]
fn shipped_model_is_the_compact_spiking_architecture() {
    let m = model(true);
    let c = &m.config;
    // ON/OFF pairs at the linear values: every conv but the stem and each tower's first depthwise
    // conv takes spikes
    assert_eq!(
        c.architecture.backbone,
        BackboneConfig::MobilenetV3Small { on_off: true }
    );
    assert!(matches!(
        c.architecture.head,
        HeadConfig::PixelwiseBan {
            in_channels: 48,
            cells: 64,
            on_off: true,
            ..
        }
    ));
    assert!(c.architecture.head.anchor_free());
    // RGB only: the fusion left the default (`fused_variant_tracks_as_without_its_fusion_on_the_clock`)
    assert!(c.architecture.fusion.is_none());
    // the shipped L and T (models/MODEL_CARD.md: L = 8 wherever it cost no validation AUC, and T =
    // 2 is the fewest steps whose time-stepped SNN is within 0.02 of its ANN on validation)
    assert_eq!(
        c.snn.qcfs_levels,
        Some(8),
        "QCFS at L = 8 but the sites below"
    );
    assert_eq!(c.snn.timesteps, 2);
    // the last box-regression tower site at 64 levels (its quantisation at 16 cost 0.05 AUC) and
    // the backbone's ReLU sites (the stem, each block's expansion and depthwise outputs) at 16 (at 8
    // they cost 0.03 validation AUC; models/pipeline.py DEFAULT_LOWER_SITE_LEVELS)
    let mut want: std::collections::BTreeMap<String, u32> =
        [("ban_head.bbox_pw_tower.21".to_string(), 64)].into();
    want.insert("backbone.features.0.0".into(), 16);
    want.insert("backbone.features.1.conv.0".into(), 16);
    for b in 2..=8 {
        for conv in [0, 3] {
            want.insert(format!("backbone.features.{b}.conv.{conv}"), 16);
        }
    }
    assert_eq!(c.snn.site_levels, want);
    assert_eq!(c.tracker.score_size(), 16);
    // every firing site ships its thresholds, and nothing else is left over
    let mut w = Weights::from_safetensors(WEIGHTS).unwrap();
    let m = SiamRpn::from_weights(c.clone(), &mut w).unwrap();
    assert_eq!(w.remaining().count(), 0, "unused tensors");
    // burst neurons, which end each pass with the ANN's counts: no time-stepped calibration
    assert_eq!(c.snn.neuron, spiketrack::snn::NeuronModel::Burst);
    assert!(m.corrections.bias.is_empty() && m.corrections.potential.is_empty());
    assert!(WEIGHTS.len() < 4 << 20, "a few MB");
}

/// Tracks the fixture frames as the fixture did (observe frame 1, init on 2, track 3..10) and
/// compares the first step's head outputs and every box with PyTorch's; returns the worst box IoU.
fn follow(qcfs: bool, track: &str, stages: &[u8], tolerance: f64, exact: bool) -> f64 {
    let track: serde_json::Value = serde_json::from_str(track).unwrap();
    let mut st = Weights::from_safetensors(stages).unwrap();
    let mut tr = Tracker::new(model(qcfs), Mode::Ann).unwrap();
    with_frame(0, |f| tr.observe(f).unwrap());
    with_frame(1, |f| tr.init(f, init_box(&track)).unwrap());
    let x = with_frame(2, |f| tr.search_crop(f).unwrap());
    assert_eq!(x, hwc_to_chw(&st.take_any("search_crop").unwrap()));
    let cls = to_array3(&st.take_any("cls").unwrap());
    let loc = to_array3(&st.take_any("loc").unwrap());
    let mut worst = 1.0f64;
    for (k, step) in track["steps"].as_array().unwrap().iter().enumerate() {
        let i = step["frame"].as_u64().unwrap() as usize - 1;
        let got = with_frame(i, |f| tr.track(f).unwrap());
        if k == 0 {
            let m = tr.model();
            let z = hwc_to_chw(&st.take_any("template_crop").unwrap());
            let tz = m.template(&z, Mode::Ann).unwrap();
            let out = m.track(&tz, &x, Mode::Ann).unwrap();
            for (name, got, want) in [("cls", &out.cls, &cls), ("loc", &out.loc, &loc)] {
                let e = rel_err(got, want);
                assert!(e <= tolerance, "{name}: relative error {e:e}");
            }
            // the budget: at most ~150 M operations per search frame
            let ops = got.energy.macs + got.energy.acs;
            assert!(ops <= 150_000_000, "{ops} operations per frame");
        }
        let b: Vec<f64> = serde_json::from_value(step["bbox"].clone()).unwrap();
        let iou = got.bbox.iou(&BBox::new(b[0], b[1], b[2], b[3]));
        let (got_i, want_i) = (got.best_index, step["best_idx"].as_u64().unwrap() as usize);
        if exact {
            assert_eq!(got_i, want_i, "step {k}");
        } else {
            // the same point of the S x S map or one of its 8 neighbours
            let s = tr.model().config.tracker.score_size();
            let (dy, dx) = (
                (got_i / s).abs_diff(want_i / s),
                (got_i % s).abs_diff(want_i % s),
            );
            assert!(dy <= 1 && dx <= 1, "step {k}: point {got_i} vs {want_i}");
        }
        worst = worst.min(iou);
    }
    worst
}

/// With ReLUs in place of QCFS the network is continuous: Rust and PyTorch agree to float rounding.
#[test]
fn shipped_weights_follow_pytorch_exactly_with_relus() {
    let worst = follow(false, RELU_TRACK, RELU_STAGES, 1e-4, true);
    assert!(worst > 0.9999, "box IoU {worst}");
}

/// With QCFS (as shipped) a pre-activation within float rounding of one of the L level edges can
/// round the other way in Rust than in PyTorch, and each such flip moves later layers by a level,
/// which can flip more: the outputs agree to a few percent. The scores saturate near 1 around the
/// target (softmax of logits ~10 apart), so such a flip can move the choice to a neighbouring point:
/// the chosen point is PyTorch's or one of its neighbours, and the boxes overlap.
#[test]
fn shipped_model_follows_pytorch_on_real_frames() {
    // measured: cls 0.126, loc 0.122 with the shipped tensors (their backbone's ReLU sites at 16
    // levels have twice the edges to flip at; the previous default: within 0.1)
    let worst = follow(true, QCFS_TRACK, QCFS_STAGES, 0.2, false);
    assert!(worst > 0.8, "box IoU {worst}");
}

/// The layerwise SNN at T = L gives QCFS's counts for constant currents (its neurons integrate their whole
/// input train before they fire, mobilenet_v3.rs and ban.rs), so it differs from the ANN only by the
/// same level flips of float rounding, which can move the choice to a neighbouring point (above):
/// boxes close frame by frame and on average, and far fewer MACs and less energy. (The layerwise
/// schedule fires every site over the same T steps, so this holds for the shipped tensors with
/// every site at the model's L, against that ANN; the shipped sites of their own levels count to
/// T there.)
#[test]
fn shipped_layerwise_snn_at_t_equal_l_tracks_like_its_ann() {
    let track: serde_json::Value = serde_json::from_str(QCFS_TRACK).unwrap();
    let uniform = || {
        let mut c = config(true);
        c.snn.site_levels.clear();
        SiamRpn::load(c, WEIGHTS).unwrap()
    };
    let m = uniform();
    let t = m.config.snn.qcfs_levels.unwrap_or(m.config.snn.timesteps);
    let mut ann = Tracker::new(uniform(), Mode::Ann).unwrap();
    let mut snn = Tracker::new(m, Mode::snn_on(t, spiketrack::snn::Schedule::Layerwise)).unwrap();
    for tr in [&mut ann, &mut snn] {
        with_frame(0, |f| tr.observe(f).unwrap());
        with_frame(1, |f| tr.init(f, init_box(&track)).unwrap());
    }
    let (mut ea, mut es) = (0.0, 0.0);
    let (mut ma, mut ms) = (0u64, 0u64);
    let mut ious = Vec::new();
    for i in 2..10 {
        let a = with_frame(i, |f| ann.track(f).unwrap());
        let s = with_frame(i, |f| snn.track(f).unwrap());
        let iou = a.bbox.iou(&s.bbox);
        ious.push(iou);
        assert!(iou > 0.75, "frame {}: {:?} vs {:?}", i + 1, a.bbox, s.bbox);
        ea += a.energy.joules;
        es += s.energy.joules;
        ma += a.energy.macs;
        ms += s.energy.macs;
        assert!(s.energy.acs > 0 && s.energy.spikes > 0);
    }
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    assert!(
        mean > 0.85,
        "mean IoU of SNN and ANN boxes {mean}: {ious:?}"
    );
    // the analog work left in the SNN: the stem, the channel attention and each tower's first
    // depthwise conv (about a tenth of the ANN's MACs: 7.5 M of 78.0 M on validation)
    assert!(ms * 4 < ma, "SNN MACs {ms} vs ANN MACs {ma}");
    assert!(es < 0.75 * ea, "SNN energy {es} J vs ANN {ea} J");
}

/// The shipped neurons' promise (`snn::neuron::step_burst`): on the clock at any `T` (bursts of up
/// to `L / T` spikes a step on average; the shipped `T = 2` of `L = 8`), a pass ends with the QCFS
/// ANN's counts wherever the sites between are linear in them, and the channel attention
/// in its ending form (`Runner::channel_gate`) ends at the ANN's gated value, so the time-stepped
/// head's outputs are the ANN's but for float rounding (a sum in another order can move a membrane
/// across a firing edge); memory neurons (one event a step), on the same weights, stay far off.
/// And the time-stepped frame costs less energy than the ANN's (the shipped energy ratio).
#[test]
fn shipped_time_stepped_snn_ends_its_passes_at_its_anns_outputs() {
    let mut st = Weights::from_safetensors(QCFS_STAGES).unwrap();
    let z = hwc_to_chw(&st.take_any("template_crop").unwrap());
    let x = hwc_to_chw(&st.take_any("search_crop").unwrap());
    let run = |neuron: Option<spiketrack::snn::NeuronModel>, mode: Mode| {
        let mut c = config(true);
        if let Some(n) = neuron {
            c.snn.neuron = n;
        }
        let m = SiamRpn::load(c, WEIGHTS).unwrap();
        let tz = m.template(&z, mode).unwrap();
        m.track(&tz, &x, mode).unwrap()
    };
    let (t, l) = (
        config(true).snn.timesteps,
        config(true).snn.qcfs_levels.unwrap_or(0),
    );
    let ann = run(None, Mode::Ann);
    let burst = run(None, Mode::snn(t));
    // memory neurons (one event a step) at T = L, where they have the steps to reach every level
    let memory = run(Some(spiketrack::snn::NeuronModel::Memory), Mode::snn(l));
    let err = |o: &spiketrack::model::siamrpn::HeadOutput| {
        (rel_err(&o.cls, &ann.cls), rel_err(&o.loc, &ann.loc))
    };
    let (bc, bl) = err(&burst);
    let (mc, ml) = err(&memory);
    println!("relative error to the ANN: burst neurons at T = {t} cls {bc:.3e} loc {bl:.3e}; memory neurons at T = {l} cls {mc:.3e} loc {ml:.3e}");
    // measured: memory at T = 8 0.84 / 0.39; burst at the shipped T = 2 6.4e-7 / 9.1e-6 on this
    // crop (the previous default's tensors: a level flip there, 0.10 / 0.14)
    assert!(bc < 0.3 && bl < 0.3, "burst: cls {bc}, loc {bl}");
    assert!(mc > 0.1 && ml > 0.1, "memory: cls {mc}, loc {ml}");
    // burst neurons of the shipped L levels on fewer or more steps than L (bursts of up to L / T
    // spikes a step, or fewer spikes than steps): the same ANN outputs, but where a neuron lies
    // within float rounding of a level edge (a different order of the same sum moves it across, and
    // the one level it flips spreads downstream, about 0.1-0.15 of the head's outputs here). With
    // these tensors that happens often: exact at 17 of the 40 (crop, T) pairs of this crop and the
    // crop with a little noise added (+-0.5 grey levels, 4 seeds), each crop at 2-6 of the 8 T,
    // every T of 2..=8 on some crop and T = 1 on none (measured). So: each run within a flip's size
    // of the ANN, at least 15 of the 40 exact, and 7 of the 8 T exact on some crop
    let noisy = |seed: u64, a: &ndarray::Array3<f32>| {
        let mut st = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        a.mapv(|v| {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            v + ((st % 1001) as f32 / 1000.0 - 0.5)
        })
    };
    // crop 0 is the fixture's, crops 1-4 it with noise; one pass of a model on a crop
    let crop = |seed: u64| {
        if seed == 0 {
            (z.clone(), x.clone())
        } else {
            (noisy(seed, &z), noisy(seed + 100, &x))
        }
    };
    let pass = |m: &SiamRpn, (zc, xc): &(ndarray::Array3<f32>, ndarray::Array3<f32>), mode| {
        m.track(&m.template(zc, mode).unwrap(), xc, mode).unwrap()
    };
    let m = model(true);
    let mut exact = Vec::new();
    for seed in 0u64..=4 {
        let c = crop(seed);
        let a = pass(&m, &c, Mode::Ann);
        for steps in 1..=8 {
            let o = pass(&m, &c, Mode::snn(steps));
            let (c, l) = (rel_err(&o.cls, &a.cls), rel_err(&o.loc, &a.loc));
            assert!(
                c < 0.3 && l < 0.3,
                "crop {seed}, T = {steps}: cls {c}, loc {l}"
            );
            if c < 1e-4 && l < 1e-4 {
                exact.push((seed, steps));
            }
        }
    }
    println!("burst neurons, L = {l} levels: the ANN's outputs to 1e-4 at (crop, T) = {exact:?}");
    assert!(exact.len() >= 15, "exact only at {exact:?}");
    let covered = (1..=8)
        .filter(|&steps| exact.iter().any(|&(_, t)| t == steps))
        .count();
    assert!(
        covered >= 7,
        "only {covered} of the 8 T exact on some crop: {exact:?}"
    );
    // sites with their own levels (the box branch at 4, the rest at 8): the ANN quantises them at
    // theirs and the burst neurons count up to them, so the pass still ends at that ANN's outputs
    // (the PyTorch twin gives the same boxes: models/MODEL_CARD.md), on fewer events
    let mixed = {
        let mut c = config(true);
        let probe = SiamRpn::load(c.clone(), WEIGHTS).unwrap();
        c.snn.site_levels = probe
            .thresholds
            .0
            .keys()
            .filter(|s| s.starts_with("ban_head.bbox") || s.starts_with("ban_head.corr_pw_reg"))
            .map(|s| (s.clone(), 4))
            .collect();
        assert_eq!(c.snn.site_levels.len(), 14);
        SiamRpn::load(c, WEIGHTS).unwrap()
    };
    let mz = |mode| mixed.template(&z, mode).unwrap();
    let (ma, ms) = (
        mixed.track(&mz(Mode::Ann), &x, Mode::Ann).unwrap(),
        mixed.track(&mz(Mode::snn(t)), &x, Mode::snn(t)).unwrap(),
    );
    println!(
        "the box branch at 4 levels: time-stepped T = {t} against its ANN cls {:.3e} loc {:.3e}; ACs {} against {}",
        rel_err(&ms.cls, &ma.cls),
        rel_err(&ms.loc, &ma.loc),
        ms.ops.acs(),
        burst.ops.acs()
    );
    // exact at the shipped T on some of the 5 crops (on this one a level flip, as above)
    let mixed_exact: Vec<u64> = (0u64..=4)
        .filter(|&seed| {
            let c = crop(seed);
            let (a, o) = (pass(&mixed, &c, Mode::Ann), pass(&mixed, &c, Mode::snn(t)));
            rel_err(&o.cls, &a.cls) < 1e-4 && rel_err(&o.loc, &a.loc) < 1e-4
        })
        .collect();
    println!("the box branch at 4 levels: exact at T = {t} on crops {mixed_exact:?}");
    assert!(!mixed_exact.is_empty(), "site levels: exact on no crop");
    assert!(
        rel_err(&ma.loc, &ann.loc) > 1e-3,
        "the box branch's levels change the ANN"
    );
    assert!(ms.ops.acs() < burst.ops.acs());
    // a site that is not one is an error at load
    let mut c = config(true);
    c.snn.site_levels.insert("ban_head.no_such_site".into(), 4);
    assert!(SiamRpn::load(c, WEIGHTS).is_err());
    let joules = |o: &spiketrack::model::siamrpn::HeadOutput| {
        spiketrack::energy::EnergyModel::FLOAT32.joules(&o.ops)
    };
    let (eb, ea) = (joules(&burst), joules(&ann));
    println!("energy per search pass: time-stepped {eb:.3e} J, ANN {ea:.3e} J");
    // measured: 1.86e-4 J at the shipped T = 2 against the ANN's 3.59e-4 (the previous default: 2.19e-4 at T = 4)
    assert!(eb < 0.7 * ea, "time-stepped {eb} J vs ANN {ea} J");
}

/// OTB_Man's ground truth for the fixture frames 1-10 (0-based x, y, w, h; `groundtruth_rect.txt`).
const OTB_MAN_GT: [[f64; 4]; 10] = [
    [69.0, 48.0, 26.0, 39.0],
    [70.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
    [71.0, 50.0, 26.0, 39.0],
];

/// Observes fixture frame 1, initialises on frame 2 from the ground truth and tracks frames 3-10:
/// the IoU of each box to the ground truth, their mean and the worst.
fn otb_man_ious(t: &mut Tracker) -> (Vec<f64>, f64, f64) {
    let gt = |i: usize| {
        BBox::new(
            OTB_MAN_GT[i][0],
            OTB_MAN_GT[i][1],
            OTB_MAN_GT[i][2],
            OTB_MAN_GT[i][3],
        )
    };
    with_frame(0, |f| t.observe(f).unwrap());
    with_frame(1, |f| t.init(f, gt(1)).unwrap());
    let ious: Vec<f64> = (2..10)
        .map(|i| with_frame(i, |f| t.track(f).unwrap()).bbox.iou(&gt(i)))
        .collect();
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    let worst = ious.iter().cloned().fold(1.0, f64::min);
    (ious, mean, worst)
}

/// The shipped model in its default mode (`Mode::snn(T)`: the time-stepped clock with the model's
/// burst neurons) on the fixture frames: the accuracy floor, mean and worst IoU to the ground truth
/// of frames 3-10 (tracking from the box on frame 2; the model's time-stepped accuracy floor).
#[test]
fn shipped_time_stepped_snn_holds_otb_man() {
    let m = model(true);
    let t = m.config.snn.timesteps;
    let neuron = m.config.snn.neuron;
    let mut snn = Tracker::new(m, Mode::snn(t)).unwrap();
    assert_eq!(snn.mode(), Mode::snn(t));
    let (ious, mean, worst) = otb_man_ious(&mut snn);
    println!("time-stepped T = {t}, {neuron:?} neurons: IoU to the ground truth {ious:.3?}, mean {mean:.3}");
    // measured: the T = 2 default's burst neurons 0.864 mean (0.817 worst); the T = 4 default before
    // it 0.864 (0.844), on T = 8 steps 0.866
    // (0.814); the previous default
    // (T = 16, memory neurons and a bias calibration) 0.815 (0.686), without the calibration 0.785
    // (0.708, the box drifting off slowly), with plain IF neurons 0.592 (0.493), which this floor
    // rejects
    assert!(
        mean > 0.8 && worst > 0.7,
        "IoU to the ground truth {ious:?}"
    );
}

/// The hybrid-trained alternative (`models/stepped/`: the shipped weights fine-tuned through the 16
/// steps of the clock, no fusion) loads and holds OTB_Man on the clock.
#[test]
fn hybrid_model_holds_otb_man_on_the_clock() {
    let json = include_str!("../../../models/stepped/spiketrack_nanoban_stepped.json");
    let weights = include_bytes!("../../../models/stepped/spiketrack_nanoban_stepped.safetensors");
    let m = SiamRpn::load(ModelConfig::from_json(json).unwrap(), weights).unwrap();
    assert!(m.config.architecture.fusion.is_none());
    let t = m.config.snn.timesteps;
    let mut snn = Tracker::new(m, Mode::snn(t)).unwrap();
    let (ious, mean, worst) = otb_man_ious(&mut snn);
    println!(
        "hybrid model, time-stepped T = {t}: IoU to the ground truth {ious:.3?}, mean {mean:.3}"
    );
    // measured: 0.861 mean, 0.794 worst (the default's memory-neuron conversion: 0.785 / 0.708)
    assert!(
        mean > 0.8 && worst > 0.7,
        "IoU to the ground truth {ious:?}"
    );
}

/// The previous default as it was until the fusion left it (`models/fused/`: the T = 16 memory-neuron
/// model plus the paper's RGB/motion fusion in front, Algorithm 1 at threshold 25): on the clock the
/// fusion changes no box (measured on all 1468 validation frames, MODEL_CARD.md), here on the OTB_Man
/// fixture frames against the same file with its fusion switched off, while each search frame costs
/// Algorithm 1 and the fusion's MACs more.
#[test]
fn fused_variant_tracks_as_without_its_fusion_on_the_clock() {
    let json = include_str!("../../../models/fused/spiketrack_nanoban_onoff_fusion.json");
    let weights =
        include_bytes!("../../../models/fused/spiketrack_nanoban_onoff_fusion.safetensors");
    let load = || SiamRpn::load(ModelConfig::from_json(json).unwrap(), weights).unwrap();
    let fused = load();
    assert!(fused.fusion().is_some());
    let t = fused.config.snn.timesteps;
    let mut with = Tracker::new(fused, Mode::snn(t)).unwrap();
    let mut without = Tracker::new(load(), Mode::snn(t)).unwrap();
    without.set_fusion(false).unwrap();
    assert!(with.fusion_enabled() && !without.fusion_enabled());
    let init = BBox::new(70.0, 50.0, 26.0, 39.0);
    for tr in [&mut with, &mut without] {
        with_frame(0, |f| tr.observe(f).unwrap());
        with_frame(1, |f| tr.init(f, init).unwrap());
    }
    for i in 2..10 {
        let a = with_frame(i, |f| with.track(f).unwrap());
        let b = with_frame(i, |f| without.track(f).unwrap());
        assert_eq!(a.bbox, b.bbox, "frame {}", i + 1);
        // Algorithm 1 and the fusion: about 11 M MACs per search frame
        assert!(
            a.energy.macs > b.energy.macs + 5_000_000,
            "frame {}: {} vs {} MACs",
            i + 1,
            a.energy.macs,
            b.energy.macs
        );
    }
}

/// The motion model's mask on a 40 x 40 ON square departs from 1 by 0.0875 at most (fusion_ref.py on
/// the shipped tensors; the earlier fusion's by 0.0 to float precision): the floor is well below.
const MOTION_MASK_SPREAD: f32 = 0.05;
/// On the fixture frames all 8 of its time-stepped boxes differ from the fusion-off run's (`spiketrack
/// track crate/spiketrack/tests/fixtures/frames/OTB_Man --model <it> --init 70,50,26,39 --init-frame 1`
/// with and without `--no-fusion`, by 0.4 to 3.2 px); the floor leaves room for two ties.
const MOTION_BOXES_MOVED: usize = 6;

/// The motion branch trained where motion matters (`models/fused/spiketrack_nanoban_motion_t4`:
/// `models/pipeline.py motion`, the fusion trained with the backbone's first blocks and the head on
/// hard-weighted, half-degraded pairs, burst neurons on T = 4): it loads with its fusion and holds
/// OTB_Man on the clock, and, unlike the earlier fusion above, it is not the identity: on the
/// fixture frames its boxes differ from the same file with the fusion switched off, and its mask
/// on a moving square departs from 1.
#[test]
fn motion_model_fusion_is_not_the_identity_on_the_clock() {
    let json = include_str!("../../../models/fused/spiketrack_nanoban_motion_t4.json");
    let weights = include_bytes!("../../../models/fused/spiketrack_nanoban_motion_t4.safetensors");
    let load = || SiamRpn::load(ModelConfig::from_json(json).unwrap(), weights).unwrap();
    let fused = load();
    let t = fused.config.snn.timesteps;
    assert_eq!(t, 4);
    let fusion = fused.fusion().expect("the motion model has a fusion");
    let n = fusion.size();
    // a 40 x 40 square of ON pixels in an empty map: the mask is not 1 everywhere
    let square = ndarray::Array2::from_shape_fn((n, n), |(y, x)| {
        if (40..80).contains(&y) && (40..80).contains(&x) {
            255.0
        } else {
            0.0
        }
    });
    let parts = fusion.mask(&square).unwrap();
    let spread = parts
        .mask
        .iter()
        .map(|&v| (v - 1.0).abs())
        .fold(0f32, f32::max);
    assert!(spread > MOTION_MASK_SPREAD, "mask within {spread} of 1");
    let mut with = Tracker::new(fused, Mode::snn(t)).unwrap();
    let mut without = Tracker::new(load(), Mode::snn(t)).unwrap();
    without.set_fusion(false).unwrap();
    let (ious, mean, worst) = otb_man_ious(&mut with);
    println!(
        "motion model, time-stepped T = {t}: IoU {ious:.3?}, mean {mean:.3}, worst {worst:.3}"
    );
    assert!(
        mean > 0.7 && worst > 0.5,
        "IoU to the ground truth {ious:?}"
    );
    let (_, mean_off, _) = otb_man_ious(&mut without);
    let (mut with, mut without) = (
        Tracker::new(load(), Mode::snn(t)).unwrap(),
        Tracker::new(load(), Mode::snn(t)).unwrap(),
    );
    without.set_fusion(false).unwrap();
    let init = BBox::new(70.0, 50.0, 26.0, 39.0);
    for tr in [&mut with, &mut without] {
        with_frame(0, |f| tr.observe(f).unwrap());
        with_frame(1, |f| tr.init(f, init).unwrap());
    }
    let mut moved = 0;
    for i in 2..10 {
        let a = with_frame(i, |f| with.track(f).unwrap());
        let b = with_frame(i, |f| without.track(f).unwrap());
        moved += usize::from(a.bbox != b.bbox);
        assert!(a.energy.macs > b.energy.macs + 5_000_000, "frame {}", i + 1);
    }
    println!(
        "fusion off: mean IoU {mean_off:.3}; boxes changed by the fusion on {moved} of 8 frames"
    );
    assert!(
        moved >= MOTION_BOXES_MOVED,
        "the fusion changed {moved} of 8 boxes"
    );
}
