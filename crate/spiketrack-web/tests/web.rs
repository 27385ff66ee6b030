//! The bindings under wasm32-unknown-unknown (Node via wasm-bindgen-test-runner): the same boxes as
//! the core, errors as JS exceptions, views.
#![cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use spiketrack_web::WebTracker;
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
    let mut t = WebTracker::new(JSON, WEIGHTS, "ann", 0).unwrap();
    assert!(t.fusion());
    let (f0, w, h) = rgba(0);
    t.observe(&f0, w, h).unwrap();
    let (f1, _, _) = rgba(1);
    t.init(&f1, w, h, 70.0, 50.0, 26.0, 39.0).unwrap();
    let (f2, _, _) = rgba(2);
    let r = t.track(&f2, w, h).unwrap();
    for (got, want) in [r.x, r.y, r.w, r.h].iter().zip(&want) {
        assert!((got - want).abs() <= 0.01, "{got} vs {want}");
    }
    assert!(r.macs > 0.0 && r.energy_j > 0.0 && r.score > 0.0);
    assert!(r.linear_x.is_finite() && r.angular_z.is_finite());
    assert_eq!(t.motion_rgba().len(), (w * h * 4) as usize);
    assert_eq!(
        t.mask_rgba().len(),
        (t.mask_size() * t.mask_size() * 4) as usize
    );
    t.enable_fusion(false).unwrap();
    t.init(&f1, w, h, 70.0, 50.0, 26.0, 39.0).unwrap();
    assert!(t.track(&f2, w, h).unwrap().macs < r.macs);
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    assert!(WebTracker::new("{", WEIGHTS, "ann", 0).is_err());
    assert!(WebTracker::new(JSON, &WEIGHTS[..100], "ann", 0).is_err());
    assert!(WebTracker::new(JSON, WEIGHTS, "fast", 0).is_err());
    let mut t = WebTracker::new(JSON, WEIGHTS, "snn", 4).unwrap();
    let (f, w, h) = rgba(0);
    assert!(t.track(&f, w, h).is_err(), "track before init");
    assert!(
        t.init(&f, w, h, 10.0, 10.0, 0.0, 5.0).is_err(),
        "zero-size box"
    );
    assert!(
        t.init(&f, w, h, 1e6, 10.0, 5.0, 5.0).is_err(),
        "box outside the frame"
    );
    assert!(
        t.init(&f[..100], w, h, 10.0, 10.0, 5.0, 5.0).is_err(),
        "short buffer"
    );
    t.init(&f, w, h, 70.0, 50.0, 26.0, 39.0).unwrap();
    assert!(t.track(&f, w + 1, h).is_err(), "wrong frame size");
    assert!(t.track(&f, w, h).is_ok(), "still usable after errors");
    assert!(t.set_pursuit(190.0, 1.7, 1.5).is_err());
}
