//! Loading a model: a `.safetensors` file and the `.json` beside it, or the embedded default.
use anyhow::{anyhow, bail, Context, Result};
use spiketrack::{Mode, ModelConfig, SiamRpn, Tracker};
use std::path::Path;

#[cfg(default_model)]
const DEFAULT: Option<(&str, &[u8])> = Some((
    include_str!("../../../models/default.json"),
    include_bytes!("../../../models/default.safetensors"),
));
#[cfg(not(default_model))]
const DEFAULT: Option<(&str, &[u8])> = None;

/// Reads the model at `path` (either file of the pair; the other is found by its extension).
pub fn load(path: Option<&Path>) -> Result<SiamRpn> {
    let (json, weights) = match path {
        Some(p) => {
            let json_path = p.with_extension("json");
            let weights_path = p.with_extension("safetensors");
            let json = std::fs::read_to_string(&json_path)
                .with_context(|| format!("cannot read the model config {}", json_path.display()))?;
            let weights = std::fs::read(&weights_path)
                .with_context(|| format!("cannot read the model weights {}", weights_path.display()))?;
            let cfg = ModelConfig::from_json(&json)
                .map_err(|e| anyhow!("{}: {e}", json_path.display()))?;
            return SiamRpn::load(cfg, &weights)
                .map_err(|e| anyhow!("{}: {e}", weights_path.display()));
        }
        None => DEFAULT.ok_or_else(|| {
            anyhow!("no default model is built into this binary (models/default.* was absent at build time); pass --model PATH")
        })?,
    };
    let cfg = ModelConfig::from_json(json).map_err(|e| anyhow!("embedded default model: {e}"))?;
    SiamRpn::load(cfg, weights).map_err(|e| anyhow!("embedded default model: {e}"))
}

/// The mode from the command line: `ann`, or `snn` with `timesteps` (default: the model's `T`).
pub fn mode(name: &str, timesteps: Option<u32>, model: &SiamRpn) -> Result<Mode> {
    match name {
        "ann" => Ok(Mode::Ann),
        "snn" => {
            let t = timesteps.unwrap_or(model.config.snn.timesteps);
            if t == 0 {
                bail!("--timesteps must be at least 1");
            }
            Ok(Mode::Snn { timesteps: t })
        }
        other => bail!("unknown --mode `{other}` (expected snn or ann)"),
    }
}

/// A tracker over `model` with its shipped hyper-parameters and a wall clock for stage timings.
pub fn tracker(model: SiamRpn, mode: Mode) -> Result<Tracker> {
    let mut t = Tracker::with_model_config(model, mode)?;
    let t0 = std::time::Instant::now();
    t.set_clock(Box::new(move || t0.elapsed().as_secs_f64() * 1e3));
    Ok(t)
}
