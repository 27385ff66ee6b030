//! The spiking network against its own ANN: convergence in T for max-normalised conversion,
//! near-identity at T = L for QCFS, and the energy bookkeeping of each layer kind.

mod common;
use common::*;
use ndarray::Array3;
use spiketrack::snn::Normalisation;
use spiketrack::{Mode, SiamRpn};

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
    let errs: Vec<f64> = [8u32, 32, 128]
        .iter()
        .map(|&t| cls_err(&model, &z, &x, Mode::Snn { timesteps: t }).0)
        .collect();
    println!("max-norm conversion, error of cls/loc vs ANN at T = 8, 32, 128: {errs:?}");
    assert!(
        errs[0] > errs[1] && errs[1] > errs[2],
        "error must fall with T: {errs:?}"
    );
    // Roughly 1/T: quadrupling T cuts the error by well over half.
    assert!(
        errs[1] < 0.6 * errs[0] && errs[2] < 0.6 * errs[1],
        "{errs:?}"
    );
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
    let mut snn = Runner::new(Mode::Snn { timesteps: levels }, &th, 0.5, q).unwrap();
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
    let (maxnorm, _) = cls_err(&model, &z, &x, Mode::Snn { timesteps: 8 });
    model.config.snn.qcfs_levels = Some(8);
    let (qcfs, _) = cls_err(&model, &z, &x, Mode::Snn { timesteps: 8 });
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
    let (_, snn) = cls_err(&model, &z, &x, Mode::Snn { timesteps: 4 });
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
}
