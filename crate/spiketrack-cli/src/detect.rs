//! `spiketrack detect`: the spiking FastestDet on images (one line per image); `--calibrate`,
//! which writes the detector's weights with SNN thresholds calibrated on the given images, and
//! `--calibrate-bias`, which writes them with the time-stepped schedule's bias calibration.
use crate::source;
use anyhow::{anyhow, bail, Context, Result};
use ndarray::Array3;
use serde::Serialize;
use spiketrack::detect::{Detector, DetectorConfig};
use spiketrack::model::fastestdet::LinearDw;
use spiketrack::model::weights::{Weights, BIAS_PREFIX, THRESHOLD_PREFIX};
use spiketrack::snn::Normalisation;
use spiketrack::Mode;
use std::path::{Path, PathBuf};

#[cfg(detector_model)]
const SHIPPED: Option<(&str, &[u8])> = Some((
    include_str!("../../../models/detector/fastestdet.json"),
    include_bytes!("../../../models/detector/fastestdet.safetensors"),
));
#[cfg(not(detector_model))]
const SHIPPED: Option<(&str, &[u8])> = None;

#[derive(clap::Args, Clone)]
pub struct DetectArgs {
    /// An image, or a folder of images (every .jpg/.jpeg/.png/.bmp in it, by name).
    pub input: PathBuf,
    /// Detector: a .safetensors file with its .json beside it (default: the embedded
    /// models/detector/fastestdet).
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[command(flatten)]
    pub mode: crate::ModeArgs,
    /// Only detections of this class (a name of the model's class list, e.g. person).
    #[arg(long)]
    pub class: Option<String>,
    /// One JSON object per image on stdout.
    #[arg(long)]
    pub json: bool,
    /// Instead of detecting: calibrate SNN thresholds on the input images (the ANN's activations,
    /// the model's normalisation) and write the weights with them to this .safetensors file.
    #[arg(long)]
    pub calibrate: Option<PathBuf>,
    /// With --calibrate: the percentile of each channel's activations (default: the model's
    /// normalisation).
    #[arg(long)]
    pub percentile: Option<f32>,
    /// With --calibrate: multiply the thresholds by this factor (headroom above the calibration
    /// images' activations, for burst neurons at `snn.burst_levels`; silent channels stay silent).
    #[arg(long, default_value_t = 1.0)]
    pub headroom: f32,
    /// Instead of detecting: fit the time-stepped schedule's bias calibration (Li et al. 2021, one
    /// bias current per channel at every firing site, site by site against the ANN's outputs) on
    /// the input images at the model's T (or --timesteps), and write the weights with these
    /// `snn.bias.*` tensors (in place of any it had) to this .safetensors file.
    #[arg(long)]
    pub calibrate_bias: Option<PathBuf>,
    /// With --calibrate-bias: corrections per site (in consecutive passes, each with the upstream
    /// sites' latest biases).
    #[arg(long, default_value_t = 4)]
    pub iters: usize,
}

/// The model's JSON and weights bytes.
fn read_model(path: Option<&Path>) -> Result<(String, Vec<u8>, String)> {
    match path {
        Some(p) => {
            let (jp, wp) = (p.with_extension("json"), p.with_extension("safetensors"));
            let json = std::fs::read_to_string(&jp)
                .with_context(|| format!("cannot read the detector config {}", jp.display()))?;
            let w = std::fs::read(&wp)
                .with_context(|| format!("cannot read the detector weights {}", wp.display()))?;
            Ok((json, w, wp.display().to_string()))
        }
        None => {
            let (j, w) = SHIPPED.ok_or_else(|| {
                anyhow!("no detector is built into this binary (models/detector/fastestdet.* was absent at build time); pass --model PATH")
            })?;
            Ok((j.to_string(), w.to_vec(), "embedded detector".into()))
        }
    }
}

fn mode(args: &DetectArgs, cfg: &DetectorConfig) -> Result<Mode> {
    crate::model::mode(&args.mode.spec(), args.mode.timesteps, &cfg.snn)
}

/// The detector for another command (`robot`): the model at `path` (default: the embedded one) in
/// mode `name` (`ann` or `snn`, with the model's T and schedule unless given).
pub fn load(
    path: Option<&Path>,
    name: &str,
    timesteps: Option<u32>,
    schedule: Option<&str>,
) -> Result<Detector> {
    let (json, weights, wname) = read_model(path)?;
    let cfg = DetectorConfig::from_json(&json).map_err(|e| anyhow!("{wname}: {e}"))?;
    let spec = crate::model::mode_spec(name, schedule);
    let m = crate::model::mode(&spec, timesteps, &cfg.snn)?;
    Detector::load(cfg, &weights, m).map_err(|e| anyhow!("{wname}: {e}"))
}

#[derive(Serialize)]
struct Det<'a> {
    #[serde(rename = "box")]
    bbox: [f64; 4],
    score: f32,
    class: &'a str,
}

#[derive(Serialize)]
struct Line<'a> {
    image: String,
    width: usize,
    height: usize,
    detections: Vec<Det<'a>>,
    energy_j: f64,
    macs: u64,
    acs: u64,
    spikes: u64,
    membrane_updates: u64,
    ms: f64,
    mode: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    timesteps: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    schedule: Option<&'static str>,
}

pub fn run(args: DetectArgs) -> Result<()> {
    let (json, weights, wname) = read_model(args.model.as_deref())?;
    let mut cfg = DetectorConfig::from_json(&json).map_err(|e| anyhow!("{wname}: {e}"))?;
    let images = if args.input.is_dir() {
        let v = source::images_in(&args.input)?;
        if v.is_empty() {
            bail!("no images in {}", args.input.display());
        }
        v
    } else {
        vec![args.input.clone()]
    };
    if args.calibrate.is_none() && args.headroom != 1.0 {
        bail!("--headroom scales the thresholds --calibrate writes; give --calibrate OUT");
    }
    if let Some(out) = &args.calibrate {
        // every site the SNN may use (the ON/OFF pairs' too) is recorded
        cfg.linear_dw = LinearDw::OnOff;
        return calibrate(&args, cfg, &weights, &images, out);
    }
    if let Some(out) = &args.calibrate_bias {
        return calibrate_bias(&args, cfg, &weights, &images, out);
    }
    let m = mode(&args, &cfg)?;
    let class =
        match &args.class {
            Some(name) => Some(cfg.class_names.iter().position(|c| c == name).ok_or_else(
                || {
                    anyhow!(
                        "--class `{name}`: not a class of the model (e.g. {})",
                        cfg.class_names[0]
                    )
                },
            )?),
            None => None,
        };
    let mut det = Detector::load(cfg, &weights, m).map_err(|e| anyhow!("{wname}: {e}"))?;
    for path in &images {
        let img = source::load_image(path)?;
        let t0 = std::time::Instant::now();
        let out = det
            .detect(&img.view()?)
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let dets: Vec<Det<'_>> = out
            .detections
            .iter()
            .filter(|d| class.is_none_or(|c| d.class == c))
            .map(|d| Det {
                bbox: [d.bbox.x, d.bbox.y, d.bbox.w, d.bbox.h],
                score: d.score,
                class: det.class_name(d.class).unwrap_or("?"),
            })
            .collect();
        let e = &out.energy;
        if args.json {
            let line = Line {
                image: path.display().to_string(),
                width: out.width,
                height: out.height,
                detections: dets,
                energy_j: e.joules,
                macs: e.macs,
                acs: e.acs,
                spikes: e.spikes,
                membrane_updates: e.membrane_updates,
                ms,
                mode: if m == Mode::Ann { "ann" } else { "snn" },
                timesteps: match m {
                    Mode::Snn { timesteps, .. } => Some(timesteps),
                    Mode::Ann => None,
                },
                schedule: m.schedule().map(|s| s.name()),
            };
            println!("{}", serde_json::to_string(&line)?);
        } else {
            let list: Vec<String> = dets
                .iter()
                .map(|d| {
                    format!(
                        "{} {:.2} [{:.0}, {:.0}, {:.0}, {:.0}]",
                        d.class, d.score, d.bbox[0], d.bbox[1], d.bbox[2], d.bbox[3]
                    )
                })
                .collect();
            println!(
                "{} ({}x{}, {}): {} detection(s){}{}; {:.3} mJ, {:.1} ms",
                path.display(),
                out.width,
                out.height,
                m.label(),
                dets.len(),
                if list.is_empty() { "" } else { ": " },
                list.join(", "),
                e.joules * 1e3,
                ms
            );
        }
    }
    Ok(())
}

/// The detector's input tensors of `images` (each loaded and preprocessed): what both
/// calibrations fit on.
fn inputs(det: &Detector, images: &[PathBuf]) -> Result<Vec<Array3<f32>>> {
    let mut out = Vec::with_capacity(images.len());
    for p in images {
        let img = source::load_image(p)?;
        out.push(det.preprocess(&img.view()?)?);
    }
    Ok(out)
}

fn calibrate(
    args: &DetectArgs,
    cfg: DetectorConfig,
    weights: &[u8],
    images: &[PathBuf],
    out: &Path,
) -> Result<()> {
    let norm = match args.percentile {
        Some(p) if p > 0.0 && p <= 100.0 => Normalisation::Percentile {
            p,
            channel_wise: true,
        },
        Some(p) => bail!("--percentile {p}: expected (0, 100]"),
        None => cfg.snn.normalisation,
    };
    let det = Detector::load(cfg, weights, Mode::Ann)?;
    let inputs = inputs(&det, images)?;
    let th = det.calibrate(&inputs, norm)?.with_headroom(args.headroom)?;
    // the weights as they are, minus old thresholds, plus the new ones
    let bytes = Weights::with_sites(weights, &[(THRESHOLD_PREFIX, &th.0)])?;
    std::fs::write(out, bytes).with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!(
        "calibrated {} sites on {} images ({norm:?}, headroom {}) -> {}",
        th.0.len(),
        inputs.len(),
        args.headroom,
        out.display()
    );
    Ok(())
}

/// `--calibrate-bias`: the detector in the requested time-stepped mode, its biases fitted on
/// `images`, written with the other tensors unchanged.
fn calibrate_bias(
    args: &DetectArgs,
    cfg: DetectorConfig,
    weights: &[u8],
    images: &[PathBuf],
    out: &Path,
) -> Result<()> {
    let m = mode(args, &cfg)?;
    let mut det = Detector::load(cfg, weights, m)?;
    let inputs = inputs(&det, images)?;
    let t0 = std::time::Instant::now();
    let report = det.calibrate_bias(&inputs, args.iters, |line| {
        eprintln!("calibrate-bias: {line}")
    })?;
    let bytes = Weights::with_sites(weights, &[(BIAS_PREFIX, &det.corrections().bias)])?;
    std::fs::write(out, bytes).with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!(
        "bias-calibrated {} sites on {} images ({}) in {} passes, {:.0} s: mean |channel error| {:.3e} -> {:.3e}; -> {}",
        report.sites,
        inputs.len(),
        m.label(),
        report.passes,
        t0.elapsed().as_secs_f64(),
        report.error_before,
        report.error_after,
        out.display()
    );
    Ok(())
}
