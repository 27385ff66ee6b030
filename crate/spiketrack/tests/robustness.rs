//! Bad input gets a typed error, never a panic: property tests over the model loader and the
//! frame/box entry points, and presets kept in sync with models/presets/*.json.

mod common;
use common::*;
use proptest::prelude::*;
#[cfg(not(target_arch = "wasm32"))]
use spiketrack::model::config::PRESETS;
use spiketrack::{BBox, Error, Frame, Mode, ModelConfig, PixelFormat, SiamRpn, Tracker};

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// Truncated, bit-flipped or spliced weight files load or fail with an error; never panic.
    #[test]
    fn corrupt_weights_never_panic(cut in 0usize..4000, flips in proptest::collection::vec((0usize..40_000, any::<u8>()), 0..6)) {
        let fx = &fixtures()[0];
        let mut bytes = fx.model.to_vec();
        for (i, b) in flips { if let Some(x) = bytes.get_mut(i % fx.model.len()) { *x ^= b; } }
        bytes.truncate(bytes.len().saturating_sub(cut));
        let cfg = ModelConfig::from_json(fx.model_json).unwrap();
        let _ = SiamRpn::load(cfg, &bytes);
    }

    /// Any frame buffer and box: init/track return Ok or a typed error.
    #[test]
    fn frames_and_boxes_never_panic(w in 0usize..40, h in 0usize..40, extra in 0usize..3, fmt in 0usize..4,
                                    bx in -100.0f64..100.0, by in -100.0f64..100.0, bw in -5.0f64..200.0, bh in -5.0f64..200.0) {
        let format = [PixelFormat::Rgb, PixelFormat::Rgba, PixelFormat::Bgr, PixelFormat::Grey][fmt];
        let data = vec![128u8; w * h * format.channels() + extra];
        match Frame::new(&data, w, h, format) {
            Err(e) => { let ok = matches!(e, Error::FrameSize { .. } | Error::EmptyFrame { .. }); prop_assert!(ok, "{:?}", e) }
            Ok(f) => {
                let fx = &fixtures()[0];
                let mut tr = Tracker::new(load(fx), Mode::Ann).unwrap();
                if tr.init(&f, BBox::new(bx, by, bw, bh)).is_ok() {
                    prop_assert!(tr.track(&f).is_ok());
                }
            }
        }
    }
}

#[test]
fn named_errors_for_bad_inputs() {
    let fx = &fixtures()[0];
    let cfg = || ModelConfig::from_json(fx.model_json).unwrap();
    assert!(matches!(
        SiamRpn::load(cfg(), &fx.model[..100]),
        Err(Error::CorruptWeights(_))
    ));
    assert!(matches!(
        SiamRpn::load(cfg(), fx.stages),
        Err(Error::MissingTensor(_))
    ));
    let mut wrong = cfg();
    wrong.architecture.backbone =
        spiketrack::model::BackboneConfig::AlexnetLegacy { width_mult: 0.25 };
    assert!(matches!(
        SiamRpn::load(wrong, fx.model),
        Err(Error::TensorShape { .. })
    ));
    assert!(matches!(
        ModelConfig::from_json("{\"name\": 1}"),
        Err(Error::Config(_))
    ));
    assert!(matches!(
        ModelConfig::preset("siamrpn_vgg"),
        Err(Error::UnknownArchitecture(_))
    ));
    // an anchor-free head takes the stride only; an anchor head needs its ratios and scales
    let mut ban = cfg();
    ban.architecture.head = spiketrack::model::HeadConfig::PixelwiseBan {
        in_channels: 48,
        cells: 64,
        hidden: 96,
        num_convs: 6,
        on_off: false,
    };
    assert!(matches!(ban.validate(), Err(Error::Config(m)) if m.contains("anchor-free")));
    ban.tracker.anchor.ratios.clear();
    ban.tracker.anchor.scales.clear();
    ban.validate().unwrap();
    assert!(matches!(
        SiamRpn::load(ban, fx.model),
        Err(Error::MissingTensor(_))
    ));
    let mut no_anchors = cfg();
    no_anchors.tracker.anchor.ratios.clear();
    assert!(matches!(no_anchors.validate(), Err(Error::Config(_))));
    let model = load(fx);
    assert!(matches!(
        Tracker::new(model, Mode::snn(0)),
        Err(Error::ZeroTimesteps)
    ));
    let mut tr = Tracker::new(load(fx), Mode::Ann).unwrap();
    let px = vec![0u8; 50 * 40 * 3];
    let f = Frame::new(&px, 50, 40, PixelFormat::Rgb).unwrap();
    assert!(matches!(tr.track(&f), Err(Error::NotInitialised)));
    assert!(matches!(
        tr.init(&f, BBox::new(1.0, 1.0, 0.0, 5.0)),
        Err(Error::EmptyBox(_))
    ));
    assert!(matches!(
        tr.init(&f, BBox::new(f64::NAN, 1.0, 3.0, 5.0)),
        Err(Error::EmptyBox(_))
    ));
    assert!(matches!(
        tr.init(&f, BBox::new(60.0, 1.0, 3.0, 5.0)),
        Err(Error::BoxOutsideFrame { .. })
    ));
    tr.init(&f, BBox::new(10.0, 10.0, 8.0, 8.0)).unwrap();
    let px2 = vec![0u8; 51 * 40 * 3];
    let f2 = Frame::new(&px2, 51, 40, PixelFormat::Rgb).unwrap();
    assert!(matches!(tr.track(&f2), Err(Error::FrameChanged { .. })));
    // SNN mode on a model without thresholds: init refuses until the calibration stage has run on
    // the init frame, then tracks.
    let mut snn = Tracker::new(load(fx), Mode::snn(4)).unwrap();
    let b = BBox::new(69.0, 48.0, 26.0, 39.0);
    with_frame(0, |f| {
        assert!(matches!(snn.init(f, b), Err(Error::MissingThreshold(_))));
        assert!(snn.calibrate(f, b).unwrap());
        snn.init(f, b).unwrap()
    });
    assert!(snn.calibrated_at_init());
    let t = with_frame(1, |f| snn.track(f).unwrap());
    assert!(t.energy.acs > 0 && t.energy.joules > 0.0);
}

/// models/presets/<name>.json (what convert_pysot.py --preset reads) must equal the Rust presets.
/// `REGENERATE=1 cargo test -p spiketrack --test robustness presets` rewrites them.
#[cfg(not(target_arch = "wasm32"))]
#[test]
fn presets_json_match_the_rust_presets() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/presets");
    for name in PRESETS {
        let want =
            serde_json::to_string_pretty(&ModelConfig::preset(name).unwrap()).unwrap() + "\n";
        let path = dir.join(format!("{name}.json"));
        if std::env::var_os("REGENERATE").is_some() {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, &want).unwrap();
        }
        let got = std::fs::read_to_string(&path).unwrap_or_default();
        assert_eq!(
            got,
            want,
            "{} is stale: rerun with REGENERATE=1",
            path.display()
        );
    }
}
