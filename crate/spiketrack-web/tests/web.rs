//! The bindings under wasm32-unknown-unknown (Node via wasm-bindgen-test-runner): the same boxes as
//! the core, errors as JS exceptions, views.
#![cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use spiketrack_web::WebSession;
use wasm_bindgen::JsValue;
use wasm_bindgen_test::wasm_bindgen_test as test;

const JSON: &str = include_str!("../../spiketrack/tests/fixtures/alex_fusion/model.json");
const WEIGHTS: &[u8] =
    include_bytes!("../../spiketrack/tests/fixtures/alex_fusion/model.safetensors");
const TRACK: &str = include_str!("../../spiketrack/tests/fixtures/alex_fusion/track.json");
const FRAMES: [&[u8]; 4] = [
    include_bytes!("../../spiketrack/tests/fixtures/frames/OTB_Man/0001.png"),
    include_bytes!("../../spiketrack/tests/fixtures/frames/OTB_Man/0002.png"),
    include_bytes!("../../spiketrack/tests/fixtures/frames/OTB_Man/0003.png"),
    include_bytes!("../../spiketrack/tests/fixtures/frames/OTB_Man/0004.png"),
];

fn rgba(i: usize) -> (Vec<u8>, u32, u32) {
    let img = image::load_from_memory(FRAMES[i]).unwrap().to_rgba8();
    let (w, h) = img.dimensions();
    (img.into_raw(), w, h)
}

fn get(v: &JsValue, k: &str) -> JsValue {
    js_sys::Reflect::get(v, &JsValue::from_str(k)).unwrap()
}

fn num(v: &JsValue, k: &str) -> f64 {
    get(v, k).as_f64().unwrap_or(f64::NAN)
}

fn bbox(v: &JsValue) -> Vec<f64> {
    let b = js_sys::Array::from(&get(v, "box"));
    b.iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn tracks_like_the_pytorch_reference_and_shows_views() {
    let track: Vec<&str> = TRACK.split("\"bbox\": [").skip(1).collect();
    let want: Vec<f64> = track[0]
        .split(']')
        .next()
        .unwrap()
        .split(',')
        .map(|v| v.trim().parse().unwrap())
        .collect();
    let mut t = WebSession::new(JSON, WEIGHTS, "ann", 0).unwrap();
    assert!(t.fusion());
    assert_eq!(t.phase(), "idle");
    let (f0, w, h) = rgba(0);
    let r = t.frame(&f0, w, h, 0.0).unwrap();
    assert_eq!(get(&r, "phase").as_string().unwrap(), "idle");
    assert!(get(&r, "box").is_null());
    t.select(70.0, 50.0, 26.0, 39.0).unwrap();
    let (f1, _, _) = rgba(1);
    let r = t.frame(&f1, w, h, 0.033).unwrap();
    assert_eq!(get(&r, "phase").as_string().unwrap(), "initialising");
    let (f2, _, _) = rgba(2);
    let r = t.frame(&f2, w, h, 0.067).unwrap();
    for (got, want) in bbox(&r).iter().zip(&want) {
        assert!((got - want).abs() <= 0.01, "{got} vs {want}");
    }
    assert!(num(&r, "macs") > 0.0 && num(&r, "energy_j") > 0.0 && num(&r, "score") > 0.0);
    assert!(num(&r, "ann_energy_j") > 0.0);
    let cmd = get(&r, "cmd");
    assert!(num(&cmd, "linear_x").is_finite() && num(&cmd, "angular_z").is_finite());
    assert!(num(&get(&r, "ms"), "network") >= 0.0);
    let motion = t.motion_map(40, 30);
    assert_eq!(motion.len(), 40 * 30);
    assert!(motion.iter().all(|&v| v == 0 || v == 128 || v == 255));
    assert!(motion.iter().any(|&v| v > 0), "the man moves");
    assert_eq!(
        t.motion_map(w + 10, 1).len(),
        w as usize,
        "clamped to the frame"
    );
    assert_eq!(
        t.mask_values().len(),
        (t.mask_size() * t.mask_size()) as usize
    );
    assert!(t.mask_values().iter().all(|&v| v > 0.0 && v < 2.0));
    assert!(
        t.firing_rates().is_empty() && t.firing_sites().is_empty(),
        "an ANN has no spikes"
    );
    let macs = num(&r, "macs");
    t.enable_fusion(false).unwrap();
    t.select(70.0, 50.0, 26.0, 39.0).unwrap();
    t.frame(&f1, w, h, 0.1).unwrap();
    assert!(num(&t.frame(&f2, w, h, 0.13).unwrap(), "macs") < macs);
}

#[test]
fn a_tracked_frame_reports_the_firing_rates_of_its_search_pass() {
    let mut t = WebSession::new(JSON, WEIGHTS, "snn", 4).unwrap();
    let (f0, w, h) = rgba(0);
    t.frame(&f0, w, h, 0.0).unwrap();
    t.select(70.0, 50.0, 26.0, 39.0).unwrap();
    let (f1, _, _) = rgba(1);
    t.frame(&f1, w, h, 0.033).unwrap();
    assert!(
        t.firing_rates().is_empty(),
        "the template's frame runs no search pass"
    );
    let (f2, _, _) = rgba(2);
    t.frame(&f2, w, h, 0.067).unwrap();
    let (sites, rates) = (t.firing_sites(), t.firing_rates());
    assert!(!rates.is_empty() && sites.len() == rates.len());
    assert!(sites.iter().any(|s| s.starts_with("backbone")), "{sites:?}");
    assert!(rates.iter().all(|r| r.is_finite() && *r >= 0.0) && rates.iter().any(|&r| r > 0.0));
    assert!(t.frame(&f2, w + 1, h, 0.1).is_err());
    assert!(t.firing_rates().is_empty(), "none after a failed frame");
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    assert!(WebSession::new("{", WEIGHTS, "ann", 0).is_err());
    assert!(WebSession::new(JSON, &WEIGHTS[..100], "ann", 0).is_err());
    assert!(WebSession::new(JSON, WEIGHTS, "fast", 0).is_err());
    let mut t = WebSession::new(JSON, WEIGHTS, "snn", 4).unwrap();
    let (f, w, h) = rgba(0);
    assert!(t.select(10.0, 10.0, 0.0, 5.0).is_err(), "zero-size box");
    t.select(1e6, 10.0, 5.0, 5.0).unwrap();
    assert!(t.frame(&f, w, h, 0.0).is_err(), "box outside the frame");
    assert_eq!(t.phase(), "idle");
    assert!(t.frame(&f[..100], w, h, 0.0).is_err(), "short buffer");
    t.select(70.0, 50.0, 26.0, 39.0).unwrap();
    t.frame(&f, w, h, 0.0).unwrap();
    assert!(t.frame(&f, w + 1, h, 0.1).is_err(), "wrong frame size");
    assert_eq!(t.phase(), "idle", "an error drops the target");
    assert!(t.frame(&f, w, h, 0.2).is_ok(), "still usable after errors");
    assert!(t.set_pursuit(190.0, 1.7, 1.5).is_err());
    assert!(t.wake(f64::NAN).is_err());
    assert!(t.tick(0.0).unwrap().is_null(), "not turning");
}

#[test]
fn a_wake_turns_with_odometry() {
    let mut t = WebSession::new(JSON, WEIGHTS, "ann", 0).unwrap();
    assert!(!t.wake(1.0).unwrap(), "not listening");
    t.listen();
    assert_eq!(t.phase(), "listening");
    t.odometry(0.0);
    assert!(t.wake(1.0).unwrap());
    assert_eq!(t.phase(), "turning");
    t.tick(0.0).unwrap();
    let c = t.tick(0.1).unwrap();
    assert!(num(&c, "angular_z") > 0.0);
    t.stop();
    assert_eq!(t.phase(), "idle");
}

#[test]
fn the_embedded_detector_finds_the_person_after_a_given_bearing() {
    let mut t = WebSession::new(JSON, WEIGHTS, "ann", 0).unwrap();
    assert!(!t.detector());
    assert!(t.use_detector("", &[], "fast", 0).is_err());
    assert!(t.use_detector("{", &[1, 2], "ann", 0).is_err());
    t.use_detector("", &[], "ann", 0).unwrap();
    assert!(t.detector());
    t.listen();
    // no odometry: no turn, the detector looks at once
    assert!(t.wake(0.0).unwrap());
    assert_eq!(t.phase(), "detecting");
    let (f0, w, h) = rgba(0);
    let r = t.frame(&f0, w, h, 0.0).unwrap();
    assert_eq!(get(&r, "phase").as_string().unwrap(), "initialising");
    let dets = js_sys::Array::from(&get(&r, "detections"));
    assert!(dets.length() >= 1);
    let d = dets.get(0);
    assert_eq!(get(&d, "class").as_string().unwrap(), "person");
    assert!(num(&d, "score") > 0.65);
    // the detection's box (the whole man) contains the ground truth's face box (70, 50, 26, 39)
    let b = bbox(&r);
    assert!(
        b[0] <= 70.0 && b[1] <= 50.0 && b[0] + b[2] >= 96.0 && b[1] + b[3] >= 89.0,
        "{b:?}"
    );
    let (f1, _, _) = rgba(1);
    let r = t.frame(&f1, w, h, 0.033).unwrap();
    assert!(num(&r, "score") > 0.0);
}
