//! Golden parity against the PyTorch/OpenCV reference (fixtures written by
//! `models/reference/make_fixtures.py`; pysot checkpoints converted by `models/convert_pysot.py`).

mod common;
use common::*;
use spiketrack::{Mode, Tracker};

#[cfg(all(target_arch = "wasm32", target_os = "unknown"))]
use wasm_bindgen_test::wasm_bindgen_test as test;

#[test]
fn crops_are_byte_identical_to_pysot_with_cv2() {
    for fx in fixtures() {
        let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
        let st = stages(&fx);
        let mut tr = Tracker::new(load(&fx), Mode::Ann).unwrap();
        let bbox = init_box(&track);
        let z = with_frame(0, |f| {
            tr.init(f, bbox).unwrap();
            tr.template_crop(f, &bbox)
        });
        let mut st = st;
        assert_eq!(
            z,
            hwc_to_chw(&st.take_any("template_crop").unwrap()),
            "{}: template crop",
            fx.name
        );
        let x = with_frame(1, |f| tr.search_crop(f).unwrap());
        assert_eq!(
            x,
            hwc_to_chw(&st.take_any("search_crop").unwrap()),
            "{}: search crop",
            fx.name
        );
    }
}

#[test]
fn ann_stages_match_pytorch() {
    for fx in fixtures() {
        let model = load(&fx);
        let mut st = stages(&fx);
        let z = hwc_to_chw(&st.take_any("template_crop").unwrap());
        let x = hwc_to_chw(&st.take_any("search_crop").unwrap());
        let mut r = model.runner(Mode::Ann).unwrap();
        let zf = model.features(&z, &mut r).unwrap();
        let xf = model.features(&x, &mut r).unwrap();
        for (name, feats) in [("zf", &zf), ("xf", &xf)] {
            for (i, f) in feats.iter().enumerate() {
                let want = to_array3(&st.take_any(&format!("{name}.{i}")).unwrap());
                let e = rel_err(&f.value(), &want);
                assert!(e <= 1e-4, "{}: {name}.{i} relative error {e:e}", fx.name);
            }
        }
        let t = model.template(&z, Mode::Ann).unwrap();
        let out = model.track(&t, &x, Mode::Ann).unwrap();
        for (name, got) in [("cls", &out.cls), ("loc", &out.loc)] {
            let want = to_array3(&st.take_any(name).unwrap());
            let e = rel_err(got, &want);
            assert!(e <= 1e-4, "{}: {name} relative error {e:e}", fx.name);
        }
    }
}

#[test]
fn converted_pysot_checkpoints_track_a_real_sequence_like_pysot() {
    for fx in fixtures() {
        let track: serde_json::Value = serde_json::from_str(fx.track).unwrap();
        let mut tr = Tracker::new(load(&fx), Mode::Ann).unwrap();
        with_frame(0, |f| tr.init(f, init_box(&track)).unwrap());
        for step in track["steps"].as_array().unwrap() {
            let i = step["frame"].as_u64().unwrap() as usize - 1;
            let got = with_frame(i, |f| tr.track(f).unwrap());
            assert_step(fx.name, &got, step);
        }
    }
}
