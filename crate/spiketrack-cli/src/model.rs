//! Loading a model: a `.safetensors` file and the `.json` beside it, or the embedded default.
use anyhow::{anyhow, bail, Context, Result};
use spiketrack::model::SnnConfig;
use spiketrack::motion::{DvsConfig, MfeConfig, MotionConfig};
use spiketrack::snn::Schedule;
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
    let f = read(path)?;
    let cfg = ModelConfig::from_json(&f.json).map_err(|e| anyhow!("{}: {e}", f.json_name))?;
    SiamRpn::load(cfg, &f.weights).map_err(|e| anyhow!("{}: {e}", f.weights_name))
}

/// A model's two files as read, with the names its messages give them.
pub struct ModelFiles {
    pub json: String,
    pub weights: Vec<u8>,
    pub json_name: String,
    pub weights_name: String,
}

/// The model pair at `path`, or the embedded default.
pub fn read(path: Option<&Path>) -> Result<ModelFiles> {
    match path {
        Some(p) => {
            let json_path = p.with_extension("json");
            let weights_path = p.with_extension("safetensors");
            let json = std::fs::read_to_string(&json_path)
                .with_context(|| format!("cannot read the model config {}", json_path.display()))?;
            let weights = std::fs::read(&weights_path).with_context(|| {
                format!("cannot read the model weights {}", weights_path.display())
            })?;
            Ok(ModelFiles {
                json,
                weights,
                json_name: json_path.display().to_string(),
                weights_name: weights_path.display().to_string(),
            })
        }
        None => {
            let (j, w) = DEFAULT.ok_or_else(|| {
                anyhow!("no default model is built into this binary (models/default.* was absent at build time); pass --model PATH")
            })?;
            Ok(ModelFiles {
                json: j.to_string(),
                weights: w.to_vec(),
                json_name: "embedded default model".into(),
                weights_name: "embedded default model".into(),
            })
        }
    }
}

/// The mode from the command line: `ann`, or `snn[:SCHEDULE]` with `timesteps` (default: the
/// model's `T`) on `SCHEDULE` (`time_stepped` or `layerwise`; default: the model's).
/// `snn` is the SNN settings whose `T` and schedule are the defaults (a tracker's or a detector's).
pub fn mode(name: &str, timesteps: Option<u32>, snn: &SnnConfig) -> Result<Mode> {
    let (kind, schedule) = match name.split_once(':') {
        Some((k, s)) => (
            k,
            Some(Schedule::parse(s).map_err(|e| anyhow!("--schedule: {e}"))?),
        ),
        None => (name, None),
    };
    match kind {
        "ann" => Ok(Mode::Ann),
        "snn" => {
            let t = timesteps.unwrap_or(snn.timesteps);
            check_timesteps(t)?;
            Ok(Mode::snn_on(t, schedule.unwrap_or(snn.schedule)))
        }
        other => bail!("unknown --mode `{other}` (expected snn or ann)"),
    }
}

/// `--mode` with `--schedule` folded in (`snn:layerwise`), as [`mode`] reads it.
pub fn mode_spec(mode: &str, schedule: Option<&str>) -> String {
    match schedule {
        Some(s) if mode == "snn" => format!("snn:{s}"),
        _ => mode.to_string(),
    }
}

/// A tracker over `model` with its shipped hyper-parameters and a wall clock for stage timings.
pub fn tracker(model: SiamRpn, mode: Mode) -> Result<Tracker> {
    let mut t = Tracker::new(model, mode)?;
    let t0 = std::time::Instant::now();
    t.set_clock(Box::new(move || t0.elapsed().as_secs_f64() * 1e3));
    Ok(t)
}

/// How motion and fusion run (for fusion models).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct MotionOpts {
    /// Motion source for a fusion model: `mfe[:THRESHOLD]` (Algorithm 1, symmetric thresholds in
    /// grey levels) or `dvs[:THRESHOLD]` (log-intensity emulator, threshold in log units); default:
    /// the model's.
    #[arg(long)]
    pub motion: Option<String>,
    /// Run a fusion model on RGB only (ablation).
    #[arg(long)]
    pub no_fusion: bool,
}

/// Parses `--motion`.
pub fn parse_motion(spec: &str) -> Result<MotionConfig> {
    let (kind, value) = match spec.split_once(':') {
        Some((k, v)) => (k, Some(v)),
        None => (spec, None),
    };
    let num = |v: &str| -> Result<f32> {
        v.parse::<f32>()
            .map_err(|_| anyhow!("--motion `{spec}`: `{v}` is not a number"))
    };
    let c = match (kind, value) {
        ("mfe", None) => MotionConfig::Mfe(MfeConfig::default()),
        ("mfe", Some(v)) => {
            let t = num(v)?;
            MotionConfig::Mfe(MfeConfig {
                threshold_pos: t,
                threshold_neg: -t,
            })
        }
        ("dvs", None) => MotionConfig::Dvs(DvsConfig::default()),
        ("dvs", Some(v)) => {
            let t = num(v)?;
            MotionConfig::Dvs(DvsConfig {
                threshold_on: t,
                threshold_off: t,
                ..DvsConfig::default()
            })
        }
        _ => bail!("--motion `{spec}`: expected mfe[:THRESHOLD] or dvs[:THRESHOLD]"),
    };
    c.validate()
        .map_err(|e| anyhow!("--motion `{spec}`: {e}"))?;
    Ok(c)
}

/// Loads the model, applies the motion options and builds the tracker.
pub fn build(
    path: Option<&Path>,
    mode: &str,
    timesteps: Option<u32>,
    motion: &MotionOpts,
) -> Result<Tracker> {
    let net = load(path)?;
    let m = self::mode(mode, timesteps, &net.config.snn)?;
    build_with(net, m, motion)
}

/// Checks a `--timesteps` value: at least 1 and at most [`spiketrack::limits::MAX_TIMESTEPS`] (the
/// bound a model's `snn.timesteps` has too), before anything is allocated for it.
pub fn check_timesteps(t: u32) -> Result<()> {
    if t == 0 {
        bail!("--timesteps must be at least 1");
    }
    spiketrack::limits::check_timesteps(t).map_err(|e| anyhow!("--timesteps {t}: {e}"))
}

/// Applies the motion options to a loaded model and builds its tracker in `mode`.
pub fn build_with(mut net: SiamRpn, m: Mode, motion: &MotionOpts) -> Result<Tracker> {
    if let Some(spec) = &motion.motion {
        if net.fusion().is_none() {
            bail!("--motion: model `{}` has no fusion module", net.config.name);
        }
        net.config.motion = Some(parse_motion(spec)?);
    }
    let mut t = tracker(net, m)?;
    if motion.no_fusion && t.fusion_enabled() {
        t.set_fusion(false)?;
    }
    Ok(t)
}
