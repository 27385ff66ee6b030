//! Embeds the default model (`models/default.json` + `models/default.safetensors`) when it exists,
//! so `spiketrack track` works with no `--model`; without it the CLI asks for `--model`.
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
}
