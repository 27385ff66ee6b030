//! The detector (FastestDet): parity with onnxruntime on the author's ONNX, preprocessing against
//! cv2's INTER_AREA, decoding, NMS, errors, and the SNN's op counts.
//!
//! Fixtures (`fixtures/fastestdet/`) come from `models/reference/make_fastestdet_fixture.py`:
//! `*_input.png` = cv2.resize(image, (352, 352), INTER_AREA) in BGR (written by cv2.imwrite, so
//! its decoded RGB planes are B, G, R swapped back), `outputs.safetensors` = onnxruntime 1.32's
//! output of `FastestDet.onnx` on that input / 255, and the `resize.*` cases of cv2 5.1.

use ndarray::{Array3, Axis};
use spiketrack::detect::{nms, resize::resize_area, Detection, Detector, DetectorConfig};
use spiketrack::model::weights::{Weights, THRESHOLD_PREFIX};
use spiketrack::snn::{NeuronModel, Schedule};
use spiketrack::{BBox, Error, Frame, Mode, PixelFormat};

const JSON: &str = include_str!("../../../models/detector/fastestdet.json");
const WEIGHTS: &[u8] = include_bytes!("../../../models/detector/fastestdet.safetensors");
const OUTPUTS: &[u8] = include_bytes!("fixtures/fastestdet/outputs.safetensors");
const SAMPLE_3: &[u8] = include_bytes!("fixtures/fastestdet/sample_3_input.png");
const MAN: &[u8] = include_bytes!("fixtures/fastestdet/otb_man_0001_input.png");
const MAN_SOURCE: &[u8] = include_bytes!("fixtures/fastestdet/otb_man_0001_source.png");

fn rgb(png: &[u8]) -> (Vec<u8>, usize, usize) {
    let img = image::load_from_memory(png).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    (img.into_raw(), w as usize, h as usize)
}

/// The network input of a fixture: its BGR planes / 255.
fn input(png: &[u8]) -> Array3<f32> {
    let (px, w, h) = rgb(png);
    Array3::from_shape_fn((3, h, w), |(c, y, x)| {
        px[(y * w + x) * 3 + 2 - c] as f32 / 255.0
    })
}

fn outputs() -> Weights {
    Weights::from_safetensors(OUTPUTS).unwrap()
}

fn detector(mode: Mode) -> Detector {
    Detector::from_json(JSON, WEIGHTS, mode).unwrap()
}

#[test]
fn ann_matches_onnxruntime() {
    let mut out = outputs();
    let mut det = detector(Mode::Ann);
    for (name, png) in [("sample_3", SAMPLE_3), ("otb_man_0001", MAN)] {
        let want = out.take(name, &[Some(85), Some(22), Some(22)]).unwrap();
        let (got, ops) = det.forward(&input(png)).unwrap();
        let err = got
            .iter()
            .zip(&want.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        eprintln!("{name}: max abs error {err:.2e}, {} MACs", ops.macs());
        assert!(err <= 1e-4, "{name}: max abs error {err}");
        assert_eq!((ops.acs(), ops.spikes(), ops.membrane_updates()), (0, 0, 0));
    }
}

#[test]
fn sample_3_gives_two_people_at_about_0_9() {
    let (px, w, h) = rgb(SAMPLE_3);
    // the fixture is the 352x352 input in BGR: a BGR frame of that size is its own input
    let bgr: Vec<u8> = px
        .chunks_exact(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect();
    let frame = Frame::new(&bgr, w, h, PixelFormat::Bgr).unwrap();
    let mut det = detector(Mode::Ann);
    let d = det.detect(&frame).unwrap();
    let person = det.class_index("person").unwrap();
    assert_eq!((person, det.class_name(0)), (0, Some("person")));
    let people: Vec<&Detection> = d.detections.iter().filter(|d| d.class == person).collect();
    assert!(people.len() >= 2, "{:?}", d.detections);
    for p in &people[..2] {
        assert!((p.score - 0.9).abs() < 0.02, "{p:?}");
    }
    assert!(people[0].bbox.iou(&people[1].bbox) < 0.1);
    assert!(d.detections.iter().all(|d| d.score > 0.65));
    assert_eq!((d.width, d.height), (352, 352));
}

#[test]
fn preprocessing_matches_cv2_inter_area() {
    let mut out = outputs();
    for i in 0.. {
        let Ok(src) = out.take_any(&format!("resize.{i}.src")) else {
            assert!(i >= 7);
            break;
        };
        let dst = out.take_any(&format!("resize.{i}.dst")).unwrap();
        let size = out.take_any(&format!("resize.{i}.size")).unwrap();
        let (sh, sw) = (src.shape[0], src.shape[1]);
        let (dw, dh) = (size.data[0] as usize, size.data[1] as usize);
        let s: Vec<u8> = src.data.iter().map(|&v| v as u8).collect();
        let got = resize_area(&s, sw, sh, dw, dh).unwrap();
        let worst = got
            .iter()
            .zip(&dst.data)
            .map(|(&a, &b)| (a as f32 - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst <= 1.0,
            "case {i}: {sw}x{sh} -> {dw}x{dh}: off by {worst}"
        );
    }
    // a real frame, through the detector's own preprocessing (RGB frame in, BGR / 255 out)
    let (px, w, h) = rgb(MAN_SOURCE);
    let det = detector(Mode::Ann);
    let x = det
        .preprocess(&Frame::new(&px, w, h, PixelFormat::Rgb).unwrap())
        .unwrap();
    let want = input(MAN);
    let worst = (&x - &want).iter().fold(0.0f32, |m, d| m.max(d.abs()));
    assert!(
        worst <= 1.0 / 255.0 + 1e-6,
        "OTB_Man frame 1: off by {}",
        worst * 255.0
    );
}

fn d(x: f64, score: f32, class: usize) -> Detection {
    Detection {
        bbox: BBox::new(x, 0.0, 10.0, 10.0),
        score,
        class,
    }
}

#[test]
fn nms_is_per_class_greedy_and_strict() {
    assert!(nms(Vec::new(), 0.45).is_empty());
    // IoU of boxes shifted by 10 / 3 px: 0.5 > 0.45 suppressed; at threshold 0.5 kept (strict >)
    let shift = 10.0 / 3.0;
    let pair = vec![d(0.0, 0.9, 0), d(shift, 0.8, 0)];
    assert_eq!(nms(pair.clone(), 0.45).len(), 1);
    assert_eq!(nms(pair, 0.5 + 1e-6).len(), 2);
    // another class is never suppressed; a suppressed box does not suppress others
    let kept = nms(
        vec![
            d(0.0, 0.9, 0),
            d(3.0, 0.8, 0),
            d(6.0, 0.7, 0),
            d(0.0, 0.95, 1),
        ],
        0.45,
    );
    let scores: Vec<f32> = kept.iter().map(|k| k.score).collect();
    assert_eq!(scores, vec![0.95, 0.9, 0.7]);
}

#[test]
fn bad_weights_and_inputs_are_typed_errors() {
    let cfg = DetectorConfig::from_json(JSON).unwrap();
    for cut in [0, 7, WEIGHTS.len() / 2, WEIGHTS.len() - 1] {
        let r = Detector::load(cfg.clone(), &WEIGHTS[..cut], Mode::Ann);
        assert!(
            matches!(r, Err(Error::CorruptWeights(_))),
            "cut at {cut}: {r:?}"
        );
    }
    // weights of another network
    let tiny = include_bytes!("fixtures/alex_tiny/model.safetensors");
    assert!(matches!(
        Detector::load(cfg.clone(), tiny, Mode::Ann),
        Err(Error::MissingTensor(_))
    ));
    // a class list that does not fit the head
    let mut few = cfg.clone();
    few.class_names.truncate(3);
    assert!(matches!(
        Detector::load(few, WEIGHTS, Mode::Ann),
        Err(Error::TensorShape { .. })
    ));
    let mut bad = cfg.clone();
    bad.input_size = 350;
    assert!(matches!(
        Detector::load(bad, WEIGHTS, Mode::Ann),
        Err(Error::Config(_))
    ));
    assert!(matches!(
        Detector::load(cfg.clone(), WEIGHTS, Mode::snn(0)),
        Err(Error::ZeroTimesteps)
    ));
    assert!(DetectorConfig::from_json("{}").is_err());
    let mut det = Detector::load(cfg, WEIGHTS, Mode::Ann).unwrap();
    assert!(matches!(
        det.forward(&Array3::zeros((3, 320, 352))),
        Err(Error::Shape { .. })
    ));
    assert!(matches!(
        det.forward(&Array3::zeros((1, 352, 352))),
        Err(Error::Shape { .. })
    ));
    assert!(matches!(
        Frame::new(&[0u8; 10], 2, 2, PixelFormat::Rgb),
        Err(Error::FrameSize { .. })
    ));
    // tiny and thin frames still detect (nothing, or something), without panicking
    for (w, h) in [(1, 1), (1, 500), (700, 2)] {
        let px = vec![128u8; w * h * 4];
        let f = Frame::new(&px, w, h, PixelFormat::Rgba).unwrap();
        let r = det.detect(&f).unwrap();
        assert_eq!((r.width, r.height), (w, h));
    }
}

#[test]
fn shipped_weights_fit_and_carry_thresholds() {
    let det = detector(Mode::snn(16));
    let th = det.thresholds();
    // every firing site of the SNN (68 with the ON/OFF pairs' sites) has one positive value per channel
    assert!(th.0.len() >= 60, "{} sites", th.0.len());
    assert!(th.0.values().flatten().all(|&t| t > 0.0 && t.is_finite()));
    assert_eq!(det.config().input_size, 352);
    assert_eq!(det.config().class_names.len(), 80);
    assert_eq!(
        det.config().snn_mode(),
        Mode::snn_on(4, Schedule::TimeStepped)
    );
    // burst neurons, no time-stepped corrections (they would move the passes off the ANN's counts)
    assert_eq!(det.config().snn.neuron, NeuronModel::Burst);
    assert!(det.corrections().is_empty());
}

/// On the clock: the first layer's MACs once, ACs from spikes, membrane updates = neurons x T, and
/// the people of sample_3 found. (Heavy: run with --release.)
#[test]
fn time_stepped_snn_runs_and_counts() {
    let t = 8;
    let mut det = detector(Mode::snn(t));
    let x = input(SAMPLE_3);
    let (map, ops) = det.forward(&x).unwrap();
    let mut ann = detector(Mode::Ann);
    let (want, aops) = ann.forward(&x).unwrap();
    assert!(ops.acs() > 0 && ops.spikes() > 0);
    let neurons: u64 = ops.layers.iter().map(|l| l.neurons).sum();
    assert_eq!(ops.membrane_updates(), neurons * t as u64);
    let stem = &ops.layers[0];
    assert_eq!(stem.name, "backbone.first_conv.0");
    assert_eq!(stem.macs, aops.layers[0].macs);
    for l in &ops.layers {
        if l.neurons > 0 {
            assert_eq!(l.step_spikes.len(), t as usize, "{}", l.name);
            assert_eq!(l.step_spikes.iter().sum::<u64>(), l.spikes, "{}", l.name);
        }
    }
    assert_eq!(map.dim(), want.dim());
    assert!(map.iter().all(|v| v.is_finite()));
}

#[test]
fn layerwise_snn_runs() {
    let mut det = detector(Mode::snn_on(4, Schedule::Layerwise));
    let (map, ops) = det.forward(&input(MAN)).unwrap();
    assert_eq!(map.dim(), (85, 22, 22));
    assert!(map.iter().all(|v| v.is_finite()));
    assert!(ops.acs() > 0 && ops.membrane_updates() > 0);
}

/// The detector's JSON with its SNN settings edited.
fn config_with(edit: impl FnOnce(&mut DetectorConfig)) -> DetectorConfig {
    let mut c = DetectorConfig::from_json(JSON).unwrap();
    edit(&mut c);
    c
}

/// Mean |objectness - the reference's| over the cells where the reference's objectness is above 0.3.
fn objectness_gap(map: &Array3<f32>, reference: &Array3<f32>) -> f32 {
    let (o, w) = (map.index_axis(Axis(0), 0), reference.index_axis(Axis(0), 0));
    let d: Vec<f32> = o
        .iter()
        .zip(w.iter())
        .filter(|(_, b)| **b > 0.3)
        .map(|(a, b)| (a - b).abs())
        .collect();
    assert!(!d.is_empty(), "the reference sees objects");
    d.iter().sum::<f32>() / d.len() as f32
}

/// The objectness gap of `cfg`'s SNN to the (float) ANN's ([`objectness_gap`]), and the pass's ACs.
fn objectness_error(cfg: DetectorConfig, weights: &[u8], x: &Array3<f32>) -> (f32, u64) {
    let (want, _) = detector(Mode::Ann).forward(x).unwrap();
    let mode = cfg.snn_mode();
    let (map, ops) = Detector::load(cfg, weights, mode)
        .unwrap()
        .forward(x)
        .unwrap();
    (objectness_gap(&map, &want), ops.acs())
}

/// Burst neurons of 64 levels at every site on T = 4 steps (thresholds at the calibration frames'
/// maxima) end each pass at the ANN quantised to 64 levels: the objectness is near the ANN's where
/// the ANN sees objects, on both fixture frames (which calibrated nothing), far nearer than memory
/// neurons on the same 4 steps, and nearer than at 32 levels; with the thresholds doubled (nothing
/// clipped) at 1024 levels it is the ANN's to about 0.01, so what is left is the levels and the
/// clip, not the conversion; the ACs follow the levels. The shipped file keeps 64 levels in the
/// stem and stage 2 and gives the later sites 24 (`snn.site_levels`): it stays within 0.05 of the
/// uniform 64 levels' objectness gap and costs at most 0.7x its ACs. (Heavy: run with --release.)
#[test]
fn shipped_burst_snn_ends_near_the_ann() {
    let shipped = DetectorConfig::from_json(JSON).unwrap();
    assert_eq!(shipped.snn.burst_levels, Some(64));
    assert_eq!(shipped.snn.site_levels.len(), 53);
    assert!(shipped.snn.site_levels.values().all(|&l| l == 24));
    let at = |l: u32| {
        config_with(|c| {
            c.snn.burst_levels = Some(l);
            c.snn.site_levels.clear();
        })
    };
    let cfg = at(64);
    let doubled = {
        let th = Weights::from_safetensors(WEIGHTS)
            .unwrap()
            .take_thresholds();
        let th = th.with_headroom(2.0).unwrap();
        Weights::with_sites(WEIGHTS, &[(THRESHOLD_PREFIX, &th.0)]).unwrap()
    };
    for (name, frame) in [("sample_3", SAMPLE_3), ("OTB_Man 1", MAN)] {
        let x = input(frame);
        let (uniform, acs) = objectness_error(cfg.clone(), WEIGHTS, &x);
        let (mixed, mixed_acs) = objectness_error(shipped.clone(), WEIGHTS, &x);
        let (coarse, _) = objectness_error(at(32), WEIGHTS, &x);
        let (fine, fine_acs) = objectness_error(at(1024), &doubled, &x);
        let memory = config_with(|c| c.snn.neuron = NeuronModel::Memory);
        let (memory, _) = objectness_error(memory, WEIGHTS, &x);
        println!(
            "{name}: mean |objectness - ANN's| where the ANN's > 0.3: {uniform:.4} at 64 levels, {mixed:.4} shipped (24 after stage 2), {coarse:.4} at 32 levels, {fine:.4} at 1024 (doubled thresholds), {memory:.4} memory neurons ({acs} / {mixed_acs} / {fine_acs} ACs)"
        );
        assert!(
            mixed < uniform + 0.05,
            "{name}: shipped {mixed} against {uniform}"
        );
        assert!(
            (mixed_acs as f64) < 0.7 * acs as f64,
            "{name}: {mixed_acs} against {acs} ACs"
        );
        assert!(uniform < 0.3 * memory, "{name}: {uniform} against {memory}");
        assert!(
            uniform < coarse,
            "{name}: {uniform} against {coarse} at 32 levels"
        );
        assert!(fine < 0.015, "{name}: {fine} at 1024 levels");
        assert!(fine_acs > 4 * acs, "{name}: {fine_acs} against {acs}");
    }
}

/// Per-site burst levels in a model without QCFS activations (`snn.site_levels` beside
/// `snn.burst_levels`): every site named at 64 levels, the rest at 16, is the SNN of 64 levels
/// everywhere bit for bit (each site's levels and its spike's value `theta T / L` come from the
/// map); the SPP's sites alone at 16 levels change its objectness and cost fewer ACs, the ANN
/// (float) stays as it was; a site that is not a firing site is a typed error. (Heavy: run with
/// --release.)
#[test]
fn per_site_burst_levels_set_each_site_and_leave_the_ann() {
    let x = input(SAMPLE_3);
    let sites: Vec<String> = Weights::from_safetensors(WEIGHTS)
        .unwrap()
        .take_thresholds()
        .0
        .keys()
        .cloned()
        .collect();
    let run = |cfg: DetectorConfig, mode: Mode| {
        Detector::load(cfg, WEIGHTS, mode)
            .unwrap()
            .forward(&x)
            .unwrap()
    };
    let uniform = config_with(|c| c.snn.site_levels.clear());
    let mode = uniform.snn_mode();
    let (want, want_ops) = run(uniform.clone(), mode);
    let named = config_with(|c| {
        c.snn.burst_levels = Some(16);
        c.snn.site_levels = sites.iter().map(|s| (s.clone(), 64)).collect();
    });
    let (got, got_ops) = run(named, mode);
    assert_eq!(
        got, want,
        "every site named at 64 levels is the uniform SNN"
    );
    assert_eq!(got_ops.acs(), want_ops.acs());
    let spp = config_with(|c| {
        c.snn.site_levels = sites
            .iter()
            .filter(|s| s.starts_with("SPP"))
            .map(|s| (s.clone(), 16))
            .collect();
    });
    assert_eq!(spp.snn.site_levels.len(), 8);
    let (coarse, coarse_ops) = run(spp.clone(), mode);
    let gap = objectness_gap(&coarse, &want);
    println!(
        "SPP at 16 levels: mean |objectness - the 64-level SNN's| {gap:.4}, {} against {} ACs",
        coarse_ops.acs(),
        want_ops.acs()
    );
    assert!(gap > 0.0 && coarse_ops.acs() < want_ops.acs());
    assert_eq!(run(spp, Mode::Ann).0, run(uniform, Mode::Ann).0);
    let typo = config_with(|c| {
        c.snn.site_levels.insert("SPP.no_such_site".into(), 16);
    });
    assert!(matches!(
        Detector::load(typo, WEIGHTS, mode),
        Err(Error::Config(m)) if m.contains("SPP.no_such_site")
    ));
}

/// A detector trained with QCFS activations (`snn.qcfs_levels`; here the shipped weights and
/// thresholds read as one, at 64 levels): its ANN quantises every firing site, and its
/// time-stepped burst neurons on T = 4 steps end each pass at that ANN's counts but for level
/// flips: the same sums taken in another order (events, not a dense GEMM) put now and then a
/// pre-activation on the other side of a level edge, and with 2.4 M neurons a pass that happens
/// every time and spreads (on sample_3 T = 1 moves the boxes by 2-4 px too), so the objectness is
/// the ANN's to about 0.01 where it sees objects, not to float rounding. It refuses to load
/// without thresholds or with `burst_levels` too. (Heavy: run with --release.)
#[test]
fn a_qcfs_detector_ends_its_passes_near_its_quantised_ann() {
    let qcfs = config_with(|c| {
        c.snn.qcfs_levels = Some(64);
        c.snn.burst_levels = None;
        c.snn.site_levels.clear();
    });
    let x = input(SAMPLE_3);
    let (float, _) = detector(Mode::Ann).forward(&x).unwrap();
    let (ann, _) = Detector::load(qcfs.clone(), WEIGHTS, Mode::Ann)
        .unwrap()
        .forward(&x)
        .unwrap();
    let (snn, ops) = Detector::load(qcfs.clone(), WEIGHTS, Mode::snn(4))
        .unwrap()
        .forward(&x)
        .unwrap();
    assert!(ops.spikes() > 0);
    // mean |objectness - the QCFS ANN's| where the QCFS ANN's > 0.3
    let (quantised, converted) = (objectness_gap(&float, &ann), objectness_gap(&snn, &ann));
    println!(
        "QCFS at 64 levels: mean |objectness - the QCFS ANN's| where it is > 0.3: {quantised:.4} the float ANN, {converted:.4} the T = 4 SNN"
    );
    assert!(ann != float, "the QCFS ANN quantises");
    assert!(converted < 0.02, "{converted}");
    // no thresholds, or two kinds of levels: typed errors
    let bare = Weights::with_sites(WEIGHTS, &[(THRESHOLD_PREFIX, &Default::default())]).unwrap();
    assert!(matches!(
        Detector::load(qcfs.clone(), &bare, Mode::Ann),
        Err(Error::MissingThreshold(_))
    ));
    let both = config_with(|c| c.snn.qcfs_levels = Some(64));
    assert!(matches!(
        Detector::load(both, WEIGHTS, Mode::Ann),
        Err(Error::Config(m)) if m.contains("burst_levels")
    ));
}
