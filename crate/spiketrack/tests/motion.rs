//! Motion sources and the fusion module against the PyTorch/NumPy reference
//! (`models/reference/motion_ref.py` and `fusion_ref.py`, fixtures by `models/reference/make_motion_fixtures.py`), and the
//! fused tracker end to end, including event-stream input.

mod common;
use common::*;
use spiketrack::motion::events::{parse_text, to_text, ColumnOrder, EventAccumulator};
use spiketrack::motion::{dvs::quantise_ns, DvsConfig, DvsEmulator, Mfe, MfeConfig, MotionConfig};
use spiketrack::subwindow::get_subwindow_map;
use spiketrack::{Error, Mode, ModelConfig, SiamRpn, Tracker};

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

fn u8_plane(w: &mut spiketrack::model::Weights, name: &str) -> Vec<u8> {
    w.take_any(name)
        .unwrap()
        .data
        .iter()
        .map(|&v| v as u8)
        .collect()
}

#[test]
fn algorithm_1_matches_the_reference_on_real_frames() {
    let mut w = spiketrack::model::Weights::from_safetensors(MOTION).unwrap();
    let cfg = MfeConfig {
        threshold_pos: 15.0,
        threshold_neg: -15.0,
    };
    for a in [0usize, 1, 4] {
        let mut m = Mfe::new(cfg).unwrap();
        with_frame(a, |f| m.step(f).unwrap());
        let (map, ops) = with_frame(a + 1, |f| m.step(f).unwrap());
        assert_eq!(
            map.on,
            u8_plane(&mut w, &format!("mfe.{}.on", a + 1)),
            "pair {a}"
        );
        assert_eq!(
            map.off,
            u8_plane(&mut w, &format!("mfe.{}.off", a + 1)),
            "pair {a}"
        );
        assert_eq!(ops.macs(), 5 * (map.width * map.height) as u64);
    }
}

#[test]
fn dvs_emulator_matches_the_reference_on_real_frames() {
    let mut w = spiketrack::model::Weights::from_safetensors(MOTION).unwrap();
    let mut d = DvsEmulator::new(DvsConfig::default()).unwrap();
    for k in 0..3 {
        let (map, counts, _) = with_frame(k, |f| d.step(f).unwrap());
        if k == 0 {
            continue;
        }
        let on = u8_plane(&mut w, &format!("dvs.{}.on", k + 1));
        let off = u8_plane(&mut w, &format!("dvs.{}.off", k + 1));
        assert_eq!(counts.on, on, "frame {}", k + 1);
        assert_eq!(counts.off, off, "frame {}", k + 1);
        assert!(map.on.iter().zip(&on).all(|(&m, &c)| (m == 255) == (c > 0)));
    }
}

#[test]
fn fusion_stages_match_pytorch() {
    let fx = fusion_fixture();
    let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
    let mut st = stages(&fx);
    let mut tr = Tracker::new(load(&fx), Mode::Ann).unwrap();
    assert!(tr.fusion_enabled());
    let bbox = init_box(&track);
    with_frame(0, |f| tr.observe(f).unwrap());
    let zwin = tr.template_window(&bbox);
    with_frame(1, |f| tr.init(f, bbox).unwrap());
    let map = tr.views().motion.clone().unwrap();
    let zm = get_subwindow_map(&map.on_frame().unwrap(), zwin, 127);
    assert_eq!(zm, to_array2(&st.take_any("template_motion").unwrap()));
    let parts0 = tr.model().fusion().unwrap().mask(&zm).unwrap();
    let parts = parts0;
    for (name, got) in [
        ("template_attention", &parts.attention),
        ("template_reverse", &parts.reverse),
        ("template_mask", &parts.mask),
    ] {
        let e = rel_err(got, &to_array2(&st.take_any(name).unwrap()));
        assert!(e <= 1e-4, "{name}: relative error {e:e}");
    }
    let s = st.take_any("template_channel").unwrap().data;
    for (got, want) in parts.channel.iter().zip(&s) {
        assert!((got - want).abs() <= 1e-4 * want.abs().max(1.0));
    }
    let tm = tr.views().template_mask.clone().unwrap();
    assert!(rel_err(&tm, &parts.mask) == 0.0);
    // the first track step: search motion crop, mask, head outputs
    let xwin = tr.search_window().unwrap();
    let x = with_frame(2, |f| tr.search_crop(f).unwrap());
    assert_eq!(x, hwc_to_chw(&st.take_any("search_crop").unwrap()));
    let t = with_frame(2, |f| tr.track(f).unwrap());
    let map = tr.views().motion.clone().unwrap();
    let xm = get_subwindow_map(&map.on_frame().unwrap(), xwin, 287);
    assert_eq!(xm, to_array2(&st.take_any("search_motion").unwrap()));
    let sm = tr.views().search_mask.clone().unwrap();
    let e = rel_err(&sm, &to_array2(&st.take_any("search_mask").unwrap()));
    assert!(e <= 1e-4, "search mask: relative error {e:e}");
    let model = tr.model();
    let fusion = model.fusion().unwrap();
    let (xf, _, _) = fusion.apply(x, &xm).unwrap();
    let tz = model
        .template(
            &fusion
                .apply(hwc_to_chw(&st.take_any("template_crop").unwrap()), &zm)
                .unwrap()
                .0,
            Mode::Ann,
        )
        .unwrap();
    let out = model.track(&tz, &xf, Mode::Ann).unwrap();
    for (name, got) in [("cls", &out.cls), ("loc", &out.loc)] {
        let e = rel_err(got, &to_array3(&st.take_any(name).unwrap()));
        assert!(e <= 1e-4, "{name}: relative error {e:e}");
    }
    // the frame's energy names the motion and fusion work
    let names: Vec<&str> = t
        .energy
        .ops
        .layers
        .iter()
        .map(|l| l.name.as_str())
        .collect();
    assert_eq!(&names[..2], ["motion.mfe", "fusion"]);
    let fl = &t.energy.ops.layers[1];
    assert_eq!(fl.macs, fusion.mask_macs() + 3 * 287 * 287);
    assert_eq!(fusion.mask_macs(), 5 * 127u64.pow(3) + 10 * 127 * 127);
}

#[test]
fn fused_tracker_follows_pytorch_on_a_real_sequence() {
    let fx = fusion_fixture();
    let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
    let mut tr = Tracker::new(load(&fx), Mode::Ann).unwrap();
    with_frame(0, |f| tr.observe(f).unwrap());
    with_frame(1, |f| tr.init(f, init_box(&track)).unwrap());
    for step in track["steps"].as_array().unwrap() {
        let i = step["frame"].as_u64().unwrap() as usize - 1;
        let got = with_frame(i, |f| tr.track(f).unwrap());
        assert_step(fx.name, &got, step);
    }
}

#[test]
fn ablation_switch_and_bad_motion_inputs() {
    let fx = fusion_fixture();
    let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
    let run = |fusion: bool| {
        let mut tr = Tracker::new(load(&fx), Mode::Ann).unwrap();
        tr.set_fusion(fusion).unwrap();
        with_frame(0, |f| tr.observe(f).unwrap());
        with_frame(1, |f| tr.init(f, init_box(&track)).unwrap());
        (2..6)
            .map(|i| with_frame(i, |f| tr.track(f).unwrap()))
            .collect::<Vec<_>>()
    };
    let (on, off) = (run(true), run(false));
    assert!(on.iter().all(|t| t.energy.ops.layers[1].name == "fusion"));
    assert!(off.iter().all(|t| t
        .energy
        .ops
        .layers
        .iter()
        .all(|l| !l.name.starts_with("fusion") && !l.name.starts_with("motion"))));
    assert!(on[0].energy.macs > off[0].energy.macs);
    assert_ne!(
        on.iter().map(|t| t.bbox).collect::<Vec<_>>(),
        off.iter().map(|t| t.bbox).collect::<Vec<_>>(),
        "fusion changes what the backbone sees"
    );
    // a model without fusion cannot switch it on
    let plain = &fixtures()[0];
    let mut tr = Tracker::new(load(plain), Mode::Ann).unwrap();
    assert!(!tr.fusion_enabled());
    assert!(matches!(tr.set_fusion(true), Err(Error::Config(_))));
    // an external map of the wrong size, or one given while fusion is off, is refused
    let mut tr = Tracker::new(load(&fx), Mode::Ann).unwrap();
    let bad = spiketrack::motion::MotionMap::empty(10, 10);
    let e = with_frame(1, |f| tr.init_with_motion(f, init_box(&track), &bad));
    assert!(matches!(e, Err(Error::Shape { .. })), "{e:?}");
    tr.set_fusion(false).unwrap();
    let e = with_frame(1, |f| {
        let m = spiketrack::motion::MotionMap::empty(f.width(), f.height());
        tr.init_with_motion(f, init_box(&track), &m)
    });
    assert!(matches!(e, Err(Error::Config(_))));
}

#[test]
fn fused_snn_tracker_runs_and_counts_fusion_as_macs() {
    let fx = fusion_fixture();
    let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
    let mut tr = Tracker::new(load(&fx), Mode::snn(8)).unwrap();
    with_frame(0, |f| tr.observe(f).unwrap());
    assert!(tr.needs_calibration());
    with_frame(1, |f| {
        assert!(tr.calibrate(f, init_box(&track)).unwrap());
        tr.init(f, init_box(&track)).unwrap()
    });
    assert!(tr.calibrated_at_init());
    let t = with_frame(2, |f| tr.track(f).unwrap());
    let fl = t
        .energy
        .ops
        .layers
        .iter()
        .find(|l| l.name == "fusion")
        .unwrap();
    assert!(fl.macs > 0 && fl.acs == 0);
    assert!(t.energy.acs > 0);
}

/// A motion config written into the fusion model's JSON.
fn with_motion(fx: &Fixture, motion: MotionConfig) -> SiamRpn {
    let mut c = ModelConfig::from_json(fx.model_json).unwrap();
    c.motion = Some(motion);
    SiamRpn::load(c, fx.model).unwrap()
}

#[test]
fn event_stream_round_trip_tracks_like_the_emulator() {
    // Events from the log-intensity emulator on real frames, written in the `t x y p` text format,
    // read back and accumulated per frame interval, give the emulator's own maps; tracking on them
    // gives the boxes of the tracker that runs the emulator internally.
    let fps = 30.0;
    let cfg = DvsConfig {
        frame_rate_hz: fps as f32,
        shot_noise_rate_hz: 2.0,
        ..DvsConfig::default()
    };
    let mut emu = DvsEmulator::new(cfg.clone()).unwrap();
    let mut events = Vec::new();
    let mut maps = Vec::new();
    let times: Vec<f64> = (0..10).map(|k| quantise_ns(k as f64 / fps)).collect();
    for k in 0..10 {
        let t0 = if k == 0 { -1.0 } else { times[k - 1] };
        let (m, _, _) = with_frame(k, |f| {
            emu.step_events(f, t0, times[k], &mut events).unwrap()
        });
        maps.push(m);
    }
    assert!(events.len() > 1000, "{} events", events.len());
    events.sort_by(|a, b| a.t.total_cmp(&b.t));
    let text = to_text(&events);
    let back = parse_text(&text, ColumnOrder::Txyp).unwrap();
    assert_eq!(back.len(), events.len());
    let (w, h) = (maps[0].width, maps[0].height);
    let mut acc = EventAccumulator::new(w, h).unwrap();
    for k in 1..10 {
        let m = acc.map(&back, times[k - 1], times[k]);
        assert_eq!(m, maps[k], "frame {}", k + 1);
    }
    assert_eq!(acc.dropped, 0);

    let fx = fusion_fixture();
    let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
    let mut internal = Tracker::new(with_motion(&fx, MotionConfig::Dvs(cfg)), Mode::Ann).unwrap();
    let mut external = Tracker::new(load(&fx), Mode::Ann).unwrap();
    let mut acc = EventAccumulator::new(w, h).unwrap();
    with_frame(0, |f| internal.observe(f).unwrap());
    acc.map(&back, -1.0, times[0]);
    with_frame(1, |f| internal.init(f, init_box(&track)).unwrap());
    let m = acc.map(&back, times[0], times[1]);
    with_frame(1, |f| {
        external.init_with_motion(f, init_box(&track), &m).unwrap()
    });
    for k in 2..10 {
        let a = with_frame(k, |f| internal.track(f).unwrap());
        let m = acc.map(&back, times[k - 1], times[k]);
        let b = with_frame(k, |f| external.track_with_motion(f, &m).unwrap());
        assert_eq!(a.bbox, b.bbox, "frame {}", k + 1);
        assert_eq!(internal.views().motion, external.views().motion);
    }
    // the emulator's map differs from Algorithm 1's on the same frames (a different source)
    let mut mfe = Mfe::new(MfeConfig::default()).unwrap();
    with_frame(0, |f| mfe.step(f).unwrap());
    let (m1, _) = with_frame(1, |f| mfe.step(f).unwrap());
    assert_ne!(m1, maps[1]);
}

/// Real consecutive frames (JPEGs copied from ../shared/data) and their ground truth.
struct Clip {
    frames: &'static [&'static [u8]],
    gt: &'static str,
}

const BIKER: Clip = Clip {
    frames: &[
        include_bytes!("fixtures/frames/OTB_Biker/img/0001.jpg"),
        include_bytes!("fixtures/frames/OTB_Biker/img/0002.jpg"),
        include_bytes!("fixtures/frames/OTB_Biker/img/0003.jpg"),
        include_bytes!("fixtures/frames/OTB_Biker/img/0004.jpg"),
    ],
    gt: include_str!("fixtures/frames/OTB_Biker/groundtruth_rect.txt"),
};

const CROSSING: Clip = Clip {
    frames: &[
        include_bytes!("fixtures/frames/otb_Crossing/img/0001.jpg"),
        include_bytes!("fixtures/frames/otb_Crossing/img/0002.jpg"),
        include_bytes!("fixtures/frames/otb_Crossing/img/0003.jpg"),
        include_bytes!("fixtures/frames/otb_Crossing/img/0004.jpg"),
        include_bytes!("fixtures/frames/otb_Crossing/img/0005.jpg"),
        include_bytes!("fixtures/frames/otb_Crossing/img/0006.jpg"),
    ],
    gt: include_str!("fixtures/frames/otb_Crossing/groundtruth_rect.txt"),
};

/// ON pixels inside / outside the ground-truth box, summed over the clip's frame pairs.
fn selectivity(clip: &Clip, cfg: &MotionConfig) -> spiketrack::motion::Selectivity {
    let gt = spiketrack::eval::text::parse_groundtruth(clip.gt).unwrap();
    let mut m = spiketrack::motion::Motion::new(cfg).unwrap();
    let mut sum = spiketrack::motion::Selectivity::default();
    for (k, bytes) in clip.frames.iter().enumerate() {
        let img = image::load_from_memory(bytes).unwrap().to_rgb8();
        let (w, h) = img.dimensions();
        let f = spiketrack::Frame::new(
            img.as_raw(),
            w as usize,
            h as usize,
            spiketrack::PixelFormat::Rgb,
        )
        .unwrap();
        let (map, _) = m.step(&f).unwrap();
        if k > 0 {
            sum.add(&map.selectivity(&gt[k].bbox()));
        }
    }
    sum
}

#[test]
fn motion_lights_up_the_moving_target_and_not_the_static_background() {
    // OTB Biker, frames 1-4: a rider crossing a static scene. Measured (default thresholds):
    // Algorithm 1 fires on 13.5 % of the box and 0.20 % of the background (contrast 68),
    // the emulator on 21.1 % and 1.14 % (contrast 18.5).
    let mfe = selectivity(&BIKER, &MotionConfig::Mfe(MfeConfig::default()));
    let dvs = selectivity(&BIKER, &MotionConfig::Dvs(DvsConfig::default()));
    for (name, s) in [("mfe", mfe), ("dvs", dvs)] {
        assert!(s.inside_rate() > 0.10, "{name}: box {:.4}", s.inside_rate());
        assert!(
            s.outside_rate() < 0.015,
            "{name}: background {:.4}",
            s.outside_rate()
        );
        assert!(s.contrast() > 10.0, "{name}: contrast {:.2}", s.contrast());
    }
    // otb Crossing, frames 1-6: a dark pedestrian on a dim street. Frame differencing on linear grey
    // barely fires on her (0.4 % of the box); the log-intensity emulator does (6.6 %, contrast 11.8).
    let mfe = selectivity(&CROSSING, &MotionConfig::Mfe(MfeConfig::default()));
    let dvs = selectivity(&CROSSING, &MotionConfig::Dvs(DvsConfig::default()));
    assert!(mfe.inside_rate() < 0.01, "mfe box {:.4}", mfe.inside_rate());
    assert!(dvs.inside_rate() > 0.05 && dvs.contrast() > 8.0, "{dvs:?}");
}
