//! Shared helpers of the integration tests: fixtures are embedded with `include_bytes!` so the same
//! tests run natively, under wasm32 (Node) and under WASI without file access.
#![allow(dead_code)]

use ndarray::Array3;
use spiketrack::model::weights::{Tensor, Weights};
use spiketrack::{BBox, Frame, ModelConfig, PixelFormat, SiamRpn};

pub struct Fixture {
    pub name: &'static str,
    pub model_json: &'static str,
    pub model: &'static [u8],
    pub stages: &'static [u8],
    pub track: &'static str,
}

macro_rules! fixture {
    ($n:literal) => {
        Fixture {
            name: $n,
            model_json: include_str!(concat!("../fixtures/", $n, "/model.json")),
            model: include_bytes!(concat!("../fixtures/", $n, "/model.safetensors")),
            stages: include_bytes!(concat!("../fixtures/", $n, "/stages.safetensors")),
            track: include_str!(concat!("../fixtures/", $n, "/track.json")),
        }
    };
}

pub fn fixtures() -> Vec<Fixture> {
    vec![
        fixture!("alex_tiny"),
        fixture!("r50_tiny"),
        fixture!("mobilev2_tiny"),
    ]
}

pub const FRAMES: [&[u8]; 10] = [
    include_bytes!("../fixtures/frames/OTB_Man/0001.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0002.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0003.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0004.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0005.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0006.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0007.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0008.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0009.png"),
    include_bytes!("../fixtures/frames/OTB_Man/0010.png"),
];

/// Decoded RGB frame `i` (0-based) of the fixture clip.
pub fn frame_rgb(i: usize) -> (Vec<u8>, usize, usize) {
    let img = image::load_from_memory(FRAMES[i]).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    (img.into_raw(), w as usize, h as usize)
}

pub fn with_frame<R>(i: usize, f: impl FnOnce(&Frame<'_>) -> R) -> R {
    let (px, w, h) = frame_rgb(i);
    let fr = Frame::new(&px, w, h, PixelFormat::Rgb).unwrap();
    f(&fr)
}

pub fn load(fx: &Fixture) -> SiamRpn {
    SiamRpn::load(ModelConfig::from_json(fx.model_json).unwrap(), fx.model).unwrap()
}

pub fn stages(fx: &Fixture) -> Weights {
    Weights::from_safetensors(fx.stages).unwrap()
}

pub fn to_array3(t: &Tensor) -> Array3<f32> {
    Array3::from_shape_vec((t.shape[0], t.shape[1], t.shape[2]), t.data.clone()).unwrap()
}

/// An HWC BGR u8 crop (as pysot's get_subwindow returns before the transpose) as CHW f32.
pub fn hwc_to_chw(t: &Tensor) -> Array3<f32> {
    let (h, w, c) = (t.shape[0], t.shape[1], t.shape[2]);
    Array3::from_shape_fn((c, h, w), |(k, y, x)| t.data[(y * w + x) * c + k])
}

pub fn init_box(track: &serde_json::Value) -> BBox {
    let b: Vec<f64> = serde_json::from_value(track["init_bbox"].clone()).unwrap();
    BBox::new(b[0], b[1], b[2], b[3])
}

/// max |a - b| / max |b|: the normwise relative error the parity tests bound (any dimension).
pub fn rel_err<D: ndarray::Dimension>(
    a: &ndarray::Array<f32, D>,
    b: &ndarray::Array<f32, D>,
) -> f64 {
    assert_eq!(a.shape(), b.shape());
    let scale = b.iter().fold(0f64, |m, v| m.max(v.abs() as f64)).max(1e-12);
    a.iter()
        .zip(b.iter())
        .fold(0f64, |m, (x, y)| m.max((x - y).abs() as f64))
        / scale
}

/// Checks one tracked frame against a `track.json` step: same anchor, box within 0.01 px, score
/// within 1e-4.
pub fn assert_step(name: &str, got: &spiketrack::Track, step: &serde_json::Value) {
    let frame = step["frame"].as_u64().unwrap();
    let want: Vec<f64> = serde_json::from_value(step["bbox"].clone()).unwrap();
    assert_eq!(
        got.best_index as u64,
        step["best_idx"].as_u64().unwrap(),
        "{name} frame {frame}"
    );
    let b = [got.bbox.x, got.bbox.y, got.bbox.w, got.bbox.h];
    for k in 0..4 {
        assert!(
            (b[k] - want[k]).abs() <= 0.01,
            "{name} frame {frame}: box {b:?} vs pysot {want:?}"
        );
    }
    assert!(
        (got.score as f64 - step["score"].as_f64().unwrap()).abs() < 1e-4,
        "{name} frame {frame} score"
    );
}

/// alex_tiny with a random fusion module (`models/reference/make_motion_fixtures.py`).
pub fn fusion_fixture() -> Fixture {
    fixture!("alex_fusion")
}

/// Algorithm 1 maps and DVS counts on the fixture frames (`make_motion_fixtures.py`).
pub const MOTION: &[u8] = include_bytes!("../fixtures/motion/motion.safetensors");

/// A 2-D tensor as `[H, W]`.
pub fn to_array2(t: &Tensor) -> ndarray::Array2<f32> {
    ndarray::Array2::from_shape_vec((t.shape[0], t.shape[1]), t.data.clone()).unwrap()
}
