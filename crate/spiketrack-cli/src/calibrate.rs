//! `spiketrack calibrate`: the time-stepped schedule's bias calibration of a tracker model (Li et
//! al. 2021; `spiketrack::snn::calibrate`) on `(template, search)` crop pairs of sequences with
//! ground truth, written as a new model pair with the fitted `snn.bias.*` tensors.
use crate::{model, source};
use anyhow::{anyhow, bail, Context, Result};
use spiketrack::model::weights::{Weights, BIAS_PREFIX, THRESHOLD_PREFIX};
use spiketrack::snn::Schedule;
use spiketrack::{Mode, Tracker};
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(clap::Args, Clone)]
pub struct CalibrateArgs {
    /// Sequence folders with ground truth, or dataset folders holding them (calibration data:
    /// never the sequences you report on).
    #[arg(required = true)]
    pub sequences: Vec<PathBuf>,
    /// Model: a .safetensors file with its .json beside it (default: the embedded model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// SNN simulation length T to calibrate for (default: the model's).
    #[arg(long)]
    pub timesteps: Option<u32>,
    /// Candidate search frames: every K-th frame of each sequence (from frame K), each paired with
    /// the template of its sequence's first frame at its ground-truth box.
    #[arg(long, default_value_t = 10)]
    pub every: usize,
    /// Pairs used, evenly spaced over all candidates in sequence order.
    #[arg(long, default_value_t = 16)]
    pub pairs: usize,
    /// Corrections per site (in consecutive passes, each with the upstream sites' latest biases).
    #[arg(long, default_value_t = 4)]
    pub iters: usize,
    /// Output: OUT.safetensors (the weights, other tensors unchanged) and OUT.json (the config,
    /// with the command in its provenance).
    #[arg(short, long)]
    pub out: PathBuf,
}

pub fn run(args: CalibrateArgs) -> Result<()> {
    if args.every == 0 || args.pairs == 0 {
        bail!("--every and --pairs must be at least 1");
    }
    let files = model::read(args.model.as_deref())?;
    let mut net = model::load(args.model.as_deref())?;
    if net.fusion().is_some() {
        bail!(
            "{}: a fusion model's crops are fused with motion; bias calibration takes RGB models",
            files.weights_name
        );
    }
    let t = args.timesteps.unwrap_or(net.config.snn.timesteps);
    model::check_timesteps(t)?;
    let mode = Mode::snn_on(t, Schedule::TimeStepped);
    let mut seqs = Vec::new();
    for dir in &args.sequences {
        seqs.extend(source::dataset(dir)?);
    }
    let mut candidates = Vec::new();
    for (s, seq) in seqs.iter().enumerate() {
        let n = seq.gt()?.len();
        candidates.extend((args.every..n).step_by(args.every).map(|k| (s, k)));
    }
    if candidates.is_empty() {
        bail!(
            "no calibration frames: every sequence is shorter than --every {}",
            args.every
        );
    }
    let n = args.pairs.min(candidates.len());
    let picked: Vec<(usize, usize)> = (0..n)
        .map(|i| candidates[i * candidates.len() / n])
        .collect();
    // crops as the tracker takes them (its crop sizes, context and padding), in ANN mode
    let cropper = Tracker::new(model::load(args.model.as_deref())?, Mode::Ann)?;
    let mut pairs = Vec::with_capacity(n);
    for &(s, k) in &picked {
        let seq = &seqs[s];
        let gt = seq.gt()?;
        let f0 = source::load_image(&seq.frames[0])?;
        let fk = source::load_image(&seq.frames[k])?;
        let (b0, bk) = (gt[0].bbox(), gt[k].bbox());
        let z = cropper.template_crop(&f0.view()?, &b0);
        let x = cropper.search_crop_for(&fk.view()?, &bk);
        pairs.push((z, x));
    }
    let t0 = std::time::Instant::now();
    // a model without thresholds (a converted preset) gets them from the same pairs first, as the
    // tracker's calibration stage would on the init frame (the model's normalisation); they are written with the biases
    let fresh_thresholds = net.thresholds.is_empty();
    if fresh_thresholds {
        // a channel that never activated on them stays silent (a shipped threshold must be > 0)
        net.thresholds = net
            .calibrate(&pairs, net.config.snn.normalisation)?
            .for_shipping();
    }
    let report = net.calibrate_bias(&pairs, mode, args.iters, |line| {
        eprintln!("calibrate: {line}")
    })?;
    // the weights: every tensor but the old biases (and, when fitted here, thresholds), then the
    // new ones
    let none = BTreeMap::new();
    let thresholds = if fresh_thresholds {
        &net.thresholds.0
    } else {
        &none
    };
    let weights = Weights::with_sites(
        &files.weights,
        &[
            (BIAS_PREFIX, &net.corrections.bias),
            (THRESHOLD_PREFIX, thresholds),
        ],
    )?;
    let mut cfg: serde_json::Value =
        serde_json::from_str(&files.json).map_err(|e| anyhow!("{}: {e}", files.json_name))?;
    let command = format!(
        "spiketrack calibrate {} --timesteps {t} --every {} --pairs {n} --iters {}",
        args.sequences
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" "),
        args.every,
        args.iters
    );
    let prov = cfg
        .as_object_mut()
        .ok_or_else(|| anyhow!("{}: not a JSON object", files.json_name))?
        .entry("provenance")
        .or_insert_with(|| serde_json::json!({}));
    if let Some(p) = prov.as_object_mut() {
        p.insert(
            "bias_calibration".into(),
            serde_json::json!({
                "command": command,
                "pairs": picked.iter().map(|&(s, k)| format!("{}:{k}", seqs[s].name)).collect::<Vec<_>>(),
                "report": report,
                "thresholds_from_the_same_pairs": fresh_thresholds,
            }),
        );
    }
    let (wp, jp) = (
        args.out.with_extension("safetensors"),
        args.out.with_extension("json"),
    );
    std::fs::write(&wp, weights).with_context(|| format!("cannot write {}", wp.display()))?;
    std::fs::write(&jp, serde_json::to_string_pretty(&cfg)? + "\n")
        .with_context(|| format!("cannot write {}", jp.display()))?;
    eprintln!(
        "bias-calibrated {} sites on {n} pairs ({}) in {} passes, {:.0} s: mean |channel error| {:.3e} -> {:.3e}; -> {}, {}",
        report.sites,
        mode.label(),
        report.passes,
        t0.elapsed().as_secs_f64(),
        report.error_before,
        report.error_after,
        wp.display(),
        jp.display()
    );
    Ok(())
}
