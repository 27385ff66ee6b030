//! The spiking network against its own ANN: convergence in T for max-normalised conversion,
//! near-identity at T = L for QCFS, and the energy bookkeeping of each layer kind.

mod common;
use common::*;
use ndarray::Array3;
use spiketrack::snn::{Normalisation, Schedule};
use spiketrack::{Mode, SiamRpn};

const LAYERWISE: Schedule = Schedule::Layerwise;

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

fn crops(fx: &Fixture) -> (Array3<f32>, Array3<f32>) {
    let mut st = stages(fx);
    (
        hwc_to_chw(&st.take_any("template_crop").unwrap()),
        hwc_to_chw(&st.take_any("search_crop").unwrap()),
    )
}

/// The fixture model with max-normalised, channel-wise thresholds calibrated on its own crops.
fn calibrated(fx: &Fixture) -> (SiamRpn, Array3<f32>, Array3<f32>) {
    let mut model = load(fx);
    let (z, x) = crops(fx);
    model.thresholds = model
        .calibrate(
            &[(z.clone(), x.clone())],
            Normalisation::Max { channel_wise: true },
        )
        .unwrap();
    (model, z, x)
}

fn cls_err(
    model: &SiamRpn,
    z: &Array3<f32>,
    x: &Array3<f32>,
    mode: Mode,
) -> (f64, spiketrack::OpCounts) {
    let ta = model.template(z, Mode::Ann).unwrap();
    let ann = model.track(&ta, x, Mode::Ann).unwrap();
    let ts = model.template(z, mode).unwrap();
    let snn = model.track(&ts, x, mode).unwrap();
    (
        rel_err(&snn.cls, &ann.cls).max(rel_err(&snn.loc, &ann.loc)),
        snn.ops,
    )
}

#[test]
fn max_normalised_snn_converges_to_the_ann_as_t_grows() {
    let fx = &fixtures()[0]; // alex_tiny
    let (model, z, x) = calibrated(fx);
    for schedule in [Schedule::TimeStepped, LAYERWISE] {
        let errs: Vec<f64> = [8u32, 32, 128]
            .iter()
            .map(|&t| cls_err(&model, &z, &x, Mode::snn_on(t, schedule)).0)
            .collect();
        println!(
            "max-norm conversion, {}: error of cls/loc vs ANN at T = 8, 32, 128: {errs:?}",
            schedule.name()
        );
        assert!(
            errs[0] > errs[1] && errs[1] > errs[2],
            "{schedule:?}: error must fall with T: {errs:?}"
        );
        // Layerwise, roughly 1/T: quadrupling T cuts the error by well over half. On the clock
        // the deep layers also wait for their inputs' first spikes (latency), so the error falls
        // more slowly, and hardly at all from 8 to 32 (measured here: 0.700, 0.675, 0.484; an
        // earlier build gave 0.73, 0.66, 0.48): the bound is on the whole range.
        if schedule == LAYERWISE {
            assert!(
                errs[1] < 0.6 * errs[0] && errs[2] < 0.6 * errs[1],
                "{schedule:?}: {errs:?}"
            );
        } else {
            assert!(errs[2] < 0.8 * errs[0], "{schedule:?}: {errs:?}");
        }
    }
}

#[test]
fn qcfs_layer_is_lossless_at_t_equal_l() {
    // One QCFS site with L levels fed a constant current: the IF neuron (membrane starting at
    // theta / 2, soft reset, fire at >=) emits exactly L * qcfs(x) / theta spikes in T = L steps.
    use spiketrack::nn::qcfs;
    use spiketrack::snn::run::Quantisation;
    use spiketrack::snn::{Act, Current, Runner, Thresholds};
    let levels = 8u32;
    let theta = 2.5f32;
    let xs: Vec<f32> = (0..400).map(|i| -1.0 + i as f32 * 0.0123).collect();
    let cur = Array3::from_shape_vec((1, 1, xs.len()), xs.clone()).unwrap();
    let th = Thresholds([("site".to_string(), vec![theta])].into_iter().collect());
    let q = Quantisation {
        qcfs_levels: Some(levels),
    };
    let mut ann = Runner::new(Mode::Ann, &th, 0.5, q).unwrap();
    let a = ann
        .fire("site", Current::Constant(cur.clone()), Act::Relu)
        .unwrap()
        .into_value();
    let mut snn = Runner::new(Mode::snn_on(levels, LAYERWISE), &th, 0.5, q).unwrap();
    let s = snn
        .fire("site", Current::Constant(cur), Act::Relu)
        .unwrap()
        .into_value();
    for (i, x) in xs.iter().enumerate() {
        assert!((a[[0, 0, i]] - qcfs(*x, theta, levels)).abs() < 1e-6);
        assert!(
            (s[[0, 0, i]] - a[[0, 0, i]]).abs() < 1e-5,
            "x = {x}: snn {} vs qcfs {}",
            s[[0, 0, i]],
            a[[0, 0, i]]
        );
    }
}

#[test]
fn qcfs_network_at_t_equal_l_is_closer_to_its_ann_than_max_norm() {
    let fx = &fixtures()[0];
    let (mut model, z, x) = calibrated(fx);
    let (maxnorm, _) = cls_err(&model, &z, &x, Mode::snn_on(8, LAYERWISE));
    model.config.snn.qcfs_levels = Some(8);
    let (qcfs, _) = cls_err(&model, &z, &x, Mode::snn_on(8, LAYERWISE));
    println!("T = 8: max-norm SNN error {maxnorm:.4}, QCFS(L = 8) SNN error vs its ANN {qcfs:.4}");
    // With untrained thetas later layers see time-varying input, so the network is not lossless;
    // a QCFS-trained model (the model issue) is what makes T = L near-identical end to end.
    assert!(qcfs < maxnorm, "{qcfs} vs {maxnorm}");
}

#[test]
fn energy_counts_macs_on_analog_input_and_acs_on_spikes() {
    let fx = &fixtures()[1]; // r50_tiny
    let (model, z, x) = calibrated(fx);
    let t = model.template(&z, Mode::Ann).unwrap();
    let ann = model.track(&t, &x, Mode::Ann).unwrap().ops;
    for schedule in [Schedule::TimeStepped, LAYERWISE] {
        let (_, snn) = cls_err(&model, &z, &x, Mode::snn_on(4, schedule));
        let layer = |ops: &spiketrack::OpCounts, n: &str| {
            ops.layers.iter().find(|l| l.name == n).cloned().unwrap()
        };
        // The first layer sees the image: MACs in both modes, the same count.
        let c1 = layer(&snn, "backbone.conv1");
        assert_eq!(c1.macs, layer(&ann, "backbone.conv1").macs);
        assert_eq!(c1.acs, 0);
        assert!(c1.spikes > 0 && c1.firing_rate() > 0.0 && c1.firing_rate() <= 1.0);
        // 255 -> 125 with a 7x7 stride-2 conv from 3 to 8 channels.
        assert_eq!(c1.macs, 8 * 125 * 125 * 3 * 49);
        // A spike-fed conv: ACs only; in the ANN: MACs only.
        let l1 = layer(&snn, "backbone.layer1.0.conv1");
        assert!(l1.acs > 0 && l1.macs == 0);
        assert!(layer(&ann, "backbone.layer1.0.conv1").acs == 0);
        // The adjust layers feed on spikes; the head's conv_search on their analog (rate-decoded) output.
        assert!(layer(&snn, "neck.downsample2.downsample.0").acs > 0);
        assert!(layer(&snn, "rpn_head.rpn2.cls.conv_search.0").macs > 0);
        assert!(snn.acs() > 0 && ann.acs() == 0 && ann.macs() > snn.macs());
        // every IF neuron updates its membrane once per step, in either schedule; the ANN has none
        assert_eq!(c1.membrane_updates, c1.neurons * 4, "{schedule:?}");
        assert_eq!(ann.membrane_updates(), 0);
    }
}

/// Spike counts of an IF neuron simulated step by step in f64 (soft reset, fire at `>=`, membrane
/// from `v_init * theta`) under the constant current `i`.
fn if_count_f64(i: f64, theta: f64, v_init: f64, t: u32) -> u32 {
    let (mut v, mut n) = (v_init * theta, 0);
    for _ in 0..t {
        v += i;
        if v >= theta {
            v -= theta;
            n += 1;
        }
    }
    n
}

#[test]
fn on_off_pair_is_lossless_at_t_equal_l_and_counts_both_populations() {
    // An ON/OFF pair on a signed value x: the ON neuron is driven by x, the OFF neuron by -x. At
    // T = L with membranes from theta / 2 its value is sign(x) theta min(L, floor(|x| L / theta +
    // 1/2)) / L: the ANN's signed QCFS, written out here, and the step-by-step f64 simulation.
    use spiketrack::nn::Conv2d;
    use spiketrack::snn::run::Quantisation;
    use spiketrack::snn::{Current, Runner, Signal, Thresholds};
    let levels = 8u32;
    let (t0, t1) = (2.5f32, 0.7f32);
    let xs: Vec<f32> = (0..300).map(|i| -3.1 + i as f32 * 0.0207).collect();
    let n = xs.len();
    let mut v = xs.clone();
    v.extend(xs.iter().map(|x| x * 0.3));
    let cur = Array3::from_shape_vec((2, 1, n), v).unwrap();
    let th = Thresholds([("site".to_string(), vec![t0, t1])].into_iter().collect());
    let q = Quantisation {
        qcfs_levels: Some(levels),
    };
    let mut ann = Runner::new(Mode::Ann, &th, 0.5, q).unwrap();
    let a = ann
        .fire_on_off("site", Current::Constant(cur.clone()))
        .unwrap()
        .into_value();
    let mut snn = Runner::new(Mode::snn_on(levels, LAYERWISE), &th, 0.5, q).unwrap();
    let pair = snn
        .fire_on_off("site", Current::Constant(cur.clone()))
        .unwrap();
    let Signal::OnOff(p) = &pair else {
        panic!("an ON/OFF pair in the SNN")
    };
    let (on, off) = (&p.on, &p.off);
    let s = pair.value();
    let mut spikes = 0u64;
    for c in 0..2 {
        let theta = [t0, t1][c];
        for (i, &x) in cur.index_axis(ndarray::Axis(0), c).iter().enumerate() {
            let k = ((x.abs() * levels as f32 / theta + 0.5).floor()).min(levels as f32);
            let want = x.signum() * theta * k / levels as f32;
            assert!((a[[c, 0, i]] - want).abs() < 1e-5, "ANN at x = {x}");
            assert!((s[[c, 0, i]] - want).abs() < 1e-5, "SNN at x = {x}");
            let (p, m) = (
                if_count_f64(x as f64, theta as f64, 0.5, levels),
                if_count_f64(-x as f64, theta as f64, 0.5, levels),
            );
            assert_eq!(on.counts()[c * n + i], p, "ON count at x = {x}");
            assert_eq!(off.counts()[c * n + i], m, "OFF count at x = {x}");
            assert!(p == 0 || m == 0, "a constant current drives one side only");
            spikes += (p + m) as u64;
        }
    }
    let site = snn.ops.layers.iter().find(|l| l.name == "site").unwrap();
    assert_eq!(site.spikes, spikes);
    assert_eq!(
        site.neurons,
        4 * n as u64,
        "two populations of 2 x n neurons"
    );
    // a 1x1 conv fed by the pair: one AC per spike of either sign and output channel, no MACs,
    // and the value of the pair's rates
    let conv = Conv2d::new(
        ndarray::Array4::from_shape_fn((3, 2, 1, 1), |(o, c, _, _)| (o + 2 * c) as f32 - 1.5),
        None,
        1,
        0,
        1,
        1,
    )
    .unwrap();
    let y = snn.linear("next", &pair, &conv).unwrap().into_value();
    let next = snn.ops.layers.iter().find(|l| l.name == "next").unwrap();
    assert_eq!((next.macs, next.acs), (0, 3 * spikes));
    assert_eq!(y, conv.forward(&s).unwrap());
    // the same conv, event-driven step by step, sums to the same value
    let steps = match snn.conv("steps", &pair, &conv).unwrap() {
        Current::PerStep(v) => v,
        _ => panic!("per-step current from spikes"),
    };
    let mean: Array3<f32> =
        steps.iter().fold(Array3::zeros(y.dim()), |acc, x| acc + x) / levels as f32;
    assert!(mean.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-4));
    // without QCFS levels the ANN pair is the identity
    let mut plain = Runner::new(Mode::Ann, &th, 0.5, Quantisation::default()).unwrap();
    let id = plain
        .fire_on_off("site", Current::Constant(cur.clone()))
        .unwrap()
        .into_value();
    assert_eq!(id, cur);
}

/// Every pysot fixture architecture (AlexNet with its max pooling, ResNet-50 l234 with the centre
/// crop's synaptic inhibition and a weighted MultiRPN, MobileNetV2 with its linear bottlenecks) runs
/// on the time-stepped clock and tracks the fixture frames, thresholds calibrated on the init frame as
/// a model without shipped thresholds is; the boxes are compared with the same model's ANN over 4
/// frames. (Random weights: the agreement says how far conversion alone takes a network nobody
/// trained for it. Measured over 8 frames at T = 32: alex_tiny 0.21, r50_tiny 0.37, mobilev2_tiny
/// 0.78 mean IoU; the pysot models' linear values have no ON/OFF pairs, so the convs after them run
/// densely on per-step currents, T x their ANN MACs.)
#[test]
fn every_pysot_fixture_runs_on_the_clock() {
    use spiketrack::Tracker;
    for fx in fixtures() {
        let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
        let mut ann = Tracker::new(load(&fx), Mode::Ann).unwrap();
        let mut snn = Tracker::new(load(&fx), Mode::snn(16)).unwrap();
        let mut ious = Vec::new();
        for tr in [&mut ann, &mut snn] {
            with_frame(1, |f| {
                tr.calibrate(f, init_box(&track)).unwrap();
                tr.init(f, init_box(&track)).unwrap()
            });
        }
        let mut macs = 0;
        for i in 2..6 {
            let a = with_frame(i, |f| ann.track(f).unwrap());
            let s = with_frame(i, |f| snn.track(f).unwrap());
            assert!(s.bbox.w.is_finite() && s.bbox.h.is_finite(), "{}", fx.name);
            assert!(
                s.energy.acs > 0 && s.energy.membrane_updates > 0,
                "{}",
                fx.name
            );
            macs = s.energy.macs.max(macs);
            ious.push(a.bbox.iou(&s.bbox));
        }
        let mean = ious.iter().sum::<f64>() / ious.len() as f64;
        println!(
            "{}: time-stepped T = 16, mean IoU to its own ANN's boxes {mean:.3} ({ious:.2?}); {macs} MACs per frame",
            fx.name
        );
        assert!(
            snn.calibrated_at_init(),
            "{}: thresholds from the init frame",
            fx.name
        );
    }
}

#[test]
fn time_stepped_corrections_scale_and_shift_the_current_and_the_initial_membrane() {
    // Gain, bias and potential calibration (snn::Corrections): on the clock, a site with gain g_c,
    // bias b_c and potential p_c = k theta_c fires exactly as the uncorrected site fed g_c I[t] +
    // b_c with membranes from (v_init + k) theta_c, for plain IF, memory and signed (ON/OFF)
    // neurons; the layerwise schedule ignores them.
    use spiketrack::snn::run::Quantisation;
    use spiketrack::snn::{
        Act, Corrections, Current, Layout, NeuronModel, Runner, Signal, StepMap, Thresholds,
    };
    let (t_steps, n) = (16usize, 40usize);
    let theta = vec![1.0f32, 0.5];
    let th = Thresholds([("site".to_string(), theta.clone())].into_iter().collect());
    let bias = vec![0.125f32, -0.0625];
    let gain = vec![1.25f32, 0.75];
    let k = 0.25f32;
    let mut corr = Corrections::default();
    corr.gain.insert("site".into(), gain.clone());
    corr.bias.insert("site".into(), bias.clone());
    corr.potential
        .insert("site".into(), theta.iter().map(|t| k * t).collect());
    let current = |t: usize, shifted: bool| {
        let data = (0..2 * n)
            .map(|i| {
                let x = ((i * 7 + t * 3) % 23) as f32 / 23.0 - 0.45;
                if shifted {
                    x * gain[i / n] + bias[i / n]
                } else {
                    x
                }
            })
            .collect();
        StepMap {
            c: 2,
            h: 1,
            w: n,
            layout: Layout::Chw,
            data,
        }
    };
    let q = Quantisation::default();
    let mode = Mode::snn(t_steps as u32);
    for (neuron, signed) in [
        (NeuronModel::If, false),
        (NeuronModel::Memory, false),
        (NeuronModel::Memory, true),
    ] {
        let mut a = Runner::new(mode, &th, 0.5, q)
            .unwrap()
            .with_neuron(neuron)
            .with_corrections(&corr);
        let mut b = Runner::new(mode, &th, 0.5 + k, q)
            .unwrap()
            .with_neuron(neuron);
        let mut fired = 0usize;
        for t in 0..t_steps {
            a.begin_step(t);
            b.begin_step(t);
            let (sa, sb) = if signed {
                (
                    a.fire_on_off("site", Current::Step(current(t, false))),
                    b.fire_on_off("site", Current::Step(current(t, true))),
                )
            } else {
                (
                    a.fire("site", Current::Step(current(t, false)), Act::Relu),
                    b.fire("site", Current::Step(current(t, true)), Act::Relu),
                )
            };
            let (Signal::Step(sa), Signal::Step(sb)) = (sa.unwrap(), sb.unwrap()) else {
                panic!("spikes on the clock")
            };
            assert_eq!((&sa.on, &sa.off), (&sb.on, &sb.off), "{neuron:?} step {t}");
            fired += sa.on.len() + sa.off.len();
        }
        assert!(fired > 0, "{neuron:?}: the test drives spikes");
    }
    // the corrections change the clock's spikes, and the layerwise schedule ignores them
    let constant = Array3::from_shape_fn((2, 1, n), |(c, _, i)| {
        (i as f32) / n as f32 - 0.3 * c as f32
    });
    let lw = Mode::snn_on(t_steps as u32, LAYERWISE);
    let with = Runner::new(lw, &th, 0.5, q)
        .unwrap()
        .with_corrections(&corr)
        .fire("site", Current::Constant(constant.clone()), Act::Relu)
        .unwrap()
        .into_value();
    let without = Runner::new(lw, &th, 0.5, q)
        .unwrap()
        .fire("site", Current::Constant(constant), Act::Relu)
        .unwrap()
        .into_value();
    assert_eq!(with, without);
}

#[test]
fn corrections_must_name_a_site_with_as_many_channels() {
    use spiketrack::snn::{Corrections, Thresholds};
    let th = Thresholds([("site".to_string(), vec![1.0, 2.0])].into_iter().collect());
    let mut ok = Corrections::default();
    ok.bias.insert("site".into(), vec![0.1, -0.1]);
    assert!(ok.validate(&th).is_ok());
    let mut unknown = Corrections::default();
    unknown.potential.insert("other".into(), vec![0.1, 0.1]);
    let e = unknown.validate(&th).unwrap_err().to_string();
    assert!(e.contains("snn.potential.other"), "{e}");
    let mut short = Corrections::default();
    short.bias.insert("site".into(), vec![0.1]);
    let e = short.validate(&th).unwrap_err().to_string();
    assert!(e.contains("1 values for 2 channels"), "{e}");
    let mut short = Corrections::default();
    short.gain.insert("site".into(), vec![1.1]);
    let e = short.validate(&th).unwrap_err().to_string();
    assert!(e.contains("snn.gain.site: 1 values for 2 channels"), "{e}");
    // a gain must be finite and positive: 0 would silence a channel, a negative one flip its sign
    for bad in [0.0f32, -1.0, f32::NAN, f32::INFINITY] {
        let mut g = Corrections::default();
        g.gain.insert("site".into(), vec![1.0, bad]);
        let e = g.validate(&th).unwrap_err().to_string();
        assert!(
            e.contains("snn.gain.site") && e.contains("> 0"),
            "{bad}: {e}"
        );
    }
    let mut g = ok.clone();
    g.gain.insert("site".into(), vec![0.9, 1.2]);
    assert!(g.validate(&th).is_ok());
}

#[test]
fn a_model_file_with_a_bad_gain_fails_to_load() {
    // snn.gain.<site> tensors are read at load: a gain that is not finite and positive, one for a
    // site the model does not have or with the wrong channel count, is an error naming the tensor;
    // a valid one loads
    use spiketrack::model::weights::{Weights, GAIN_PREFIX};
    use std::collections::BTreeMap;
    const JSON: &str = include_str!("../../../models/default.json");
    const WEIGHTS: &[u8] = include_bytes!("../../../models/default.safetensors");
    let site = "backbone.features.0.0";
    let cfg = || spiketrack::ModelConfig::from_json(JSON).unwrap();
    let with_gain = |site: &str, v: Vec<f32>| {
        let gains: BTreeMap<String, Vec<f32>> = [(site.to_string(), v)].into_iter().collect();
        Weights::with_sites(WEIGHTS, &[(GAIN_PREFIX, &gains)]).unwrap()
    };
    let c = {
        let mut w = Weights::from_safetensors(WEIGHTS).unwrap();
        w.take_thresholds().0[site].len()
    };
    let mut bad = vec![1.0f32; c];
    bad[c - 1] = f32::NAN;
    for (name, gains) in [
        (site, bad),
        (site, vec![0.0; c]),
        (site, vec![1.0; c - 1]),
        ("no.such.site", vec![1.0; c]),
    ] {
        // (a non-finite value is already refused by the safetensors reader, naming the tensor)
        let e = SiamRpn::load(cfg(), &with_gain(name, gains)).unwrap_err();
        assert!(e.to_string().contains("snn.gain."), "{e}");
    }
    assert!(SiamRpn::load(cfg(), &with_gain(site, vec![1.1; c])).is_ok());
}

#[test]
fn bias_calibration_brings_the_clock_closer_to_its_ann() {
    // every fixture preset (random weights, max-normalised thresholds) on its own crop pair, on the
    // clock with memory neurons; the layerwise schedule never reads the biases. Natively all three
    // (alex 4 s, r50 20 s, mobilev2 38 s here); under wasm alex alone.
    let all = fixtures();
    let presets = if cfg!(target_arch = "wasm32") {
        &all[..1]
    } else {
        &all[..]
    };
    for fx in presets {
        let (mut model, z, x) = calibrated(fx);
        model.config.snn.neuron = spiketrack::snn::NeuronModel::Memory;
        let mode = Mode::snn_on(8, Schedule::TimeStepped);
        let layerwise = Mode::snn_on(8, LAYERWISE);
        let (before, _) = cls_err(&model, &z, &x, mode);
        let (lw_before, _) = cls_err(&model, &z, &x, layerwise);
        let report = model
            .calibrate_bias(&[(z.clone(), x.clone())], mode, 4, |_| {})
            .unwrap();
        let (after, _) = cls_err(&model, &z, &x, mode);
        let (lw_after, _) = cls_err(&model, &z, &x, layerwise);
        println!(
            "{}: {} sites, mean |channel error| {:.4} -> {:.4}; cls/loc error vs ANN {before:.4} -> {after:.4}",
            fx.name, report.sites, report.error_before, report.error_after
        );
        assert!(
            report.sites > 0 && !model.corrections.bias.is_empty(),
            "{}",
            fx.name
        );
        assert!(
            report.error_after < 0.5 * report.error_before,
            "{}: {report:?}",
            fx.name
        );
        assert!(after < before, "{}: {before} -> {after}", fx.name);
        assert_eq!(lw_before, lw_after, "{}", fx.name);
    }
}
