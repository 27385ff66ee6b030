//! Embeds the default model (`models/default.json` + `models/default.safetensors`) when it exists,
//! so `spiketrack track` works with no `--model`; without it the CLI asks for `--model`. The same
//! for the detector (`models/detector/fastestdet.*`, `spiketrack detect`, cfg `detector_model`).
use std::path::Path;

fn main() {
    // read when the script runs, not baked in by env!(): cargo shares one compiled build script
    // between checkouts at different paths that share a target dir (tests/readme/run.sh's clone),
    // and a baked path would look for the models in the other checkout
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let root = Path::new(&manifest).join("../../models");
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
