//! Embeds the default model (`models/default.json` + `models/default.safetensors`) when it exists,
//! so `spiketrack track` works with no `--model`; without it the CLI asks for `--model`. The same
//! for the detector (`models/detector/fastestdet.*`, `spiketrack detect`, cfg `detector_model`).
use std::path::Path;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
    let (json, weights) = (root.join("default.json"), root.join("default.safetensors"));
    println!("cargo::rerun-if-changed={}", json.display());
    println!("cargo::rerun-if-changed={}", weights.display());
    println!("cargo::rustc-check-cfg=cfg(default_model)");
    if json.is_file() && weights.is_file() {
        println!("cargo::rustc-cfg=default_model");
    }
    let det = root.join("detector");
    let (json, weights) = (
        det.join("fastestdet.json"),
        det.join("fastestdet.safetensors"),
    );
    println!("cargo::rerun-if-changed={}", json.display());
    println!("cargo::rerun-if-changed={}", weights.display());
    println!("cargo::rustc-check-cfg=cfg(detector_model)");
    if json.is_file() && weights.is_file() {
        println!("cargo::rustc-cfg=detector_model");
    }
}
