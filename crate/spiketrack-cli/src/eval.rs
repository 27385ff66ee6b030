//! `spiketrack eval`: runs trackers over a dataset (or scores their existing result files) under
//! the OTB one-pass or the VOT supervised protocol, and writes result files, a markdown table, a
//! JSON summary and SVG plots.
use crate::model;
use crate::progress::Progress;
use crate::report;
use crate::results::{Protocol, SeqResult, TrackerResult};
use crate::source::{dataset, load_image, Sequence};
use anyhow::{anyhow, bail, Context, Result};
use spiketrack::eval::robot::RobotAccuracy;
use spiketrack::eval::vot::{self, Entry, Step, SupervisedConfig, Supervisor, VotScore};
use spiketrack::eval::{otb, text, vot_overlap, Region};
use spiketrack::BBox;
use spiketrack::{Session, SessionConfig};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Options of `eval`.
pub struct EvalArgs {
    pub dataset: PathBuf,
    pub protocol: Protocol,
    pub trackers: Vec<String>,
    pub report: PathBuf,
    pub shard: Option<(usize, usize)>,
    pub model: Option<PathBuf>,
    pub mode: String,
    pub timesteps: Option<u32>,
    pub motion: model::MotionOpts,
}

/// Parses `i/n` (1-based: `1/4` is the first of four shards).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || anyhow!("--shard `{s}` is not i/n with 1 <= i <= n");
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (i.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
    if i == 0 || n == 0 || i > n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Who produces the trajectories: our tracker, or result files already on disk.
enum Source {
    Ours {
        model: Option<PathBuf>,
        mode: String,
        timesteps: Option<u32>,
        motion: model::MotionOpts,
    },
    Files(PathBuf),
}

fn results_dir(report: &Path, p: Protocol, name: &str) -> PathBuf {
    report.join(p.name()).join(name)
}

/// Where a VOT result file is, in the layouts pysot and the VOT toolkit use.
fn vot_result_file(dir: &Path, seq: &str) -> Option<PathBuf> {
    let f = format!("{seq}_001.txt");
    [
        dir.join("baseline").join(seq).join(&f),
        dir.join(seq).join(&f),
        dir.join(&f),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

fn read_text(p: &Path) -> Result<String> {
    std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))
}

/// Runs `eval`.
pub fn run(args: EvalArgs) -> Result<Vec<TrackerResult>> {
    let mut seqs = dataset(&args.dataset)?;
    if let Some((i, n)) = args.shard {
        seqs = seqs
            .into_iter()
            .enumerate()
            .filter(|(k, _)| k % n == i - 1)
            .map(|(_, s)| s)
            .collect();
        if seqs.is_empty() {
            bail!("shard {i}/{n} holds no sequences");
        }
    }
    let specs = if args.trackers.is_empty() {
        vec!["spiketrack".to_string()]
    } else {
        args.trackers.clone()
    };
    // every spec is checked before any tracker runs
    let mut parsed = Vec::new();
    for spec in &specs {
        parsed.push(match spec.split_once('=') {
            Some((n, _)) if n.trim().is_empty() => {
                bail!("--tracker `{spec}`: the NAME before `=` is empty (expected NAME=RESULTS_DIR)")
            }
            Some((_, "")) => {
                bail!("--tracker `{spec}`: the RESULTS_DIR after `=` is empty (expected NAME=RESULTS_DIR)")
            }
            Some((n, d)) => (n.to_string(), Source::Files(PathBuf::from(d))),
            None if spec == "spiketrack" => (
                spec.clone(),
                Source::Ours {
                    model: args.model.clone(),
                    mode: args.mode.clone(),
                    timesteps: args.timesteps,
                    motion: args.motion.clone(),
                },
            ),
            None => bail!("--tracker `{spec}`: expected `spiketrack` or NAME=RESULTS_DIR"),
        });
    }
    let mut all = Vec::new();
    for (name, source) in &parsed {
        all.push(run_tracker(name, source, &seqs, &args)?);
    }
    let suffix = match args.shard {
        Some((i, n)) => format!("-shard-{i}-of-{n}"),
        None => String::new(),
    };
    let dir = args.report.join(args.protocol.name());
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let md = report::markdown(&all, args.protocol);
    let md_path = dir.join(format!("summary{suffix}.md"));
    std::fs::write(&md_path, &md).with_context(|| format!("cannot write {}", md_path.display()))?;
    let js_path = dir.join(format!("summary{suffix}.json"));
    std::fs::write(&js_path, serde_json::to_string_pretty(&all)?)
        .with_context(|| format!("cannot write {}", js_path.display()))?;
    report::plots(&all, args.protocol, &dir, &suffix)?;
    print!("{md}");
    eprintln!("report written to {}", dir.display());
    Ok(all)
}

fn run_tracker(
    name: &str,
    source: &Source,
    seqs: &[Sequence],
    args: &EvalArgs,
) -> Result<TrackerResult> {
    let mut tracker = match source {
        Source::Ours {
            model,
            mode,
            timesteps,
            motion,
        } => Some(Session::new(
            model::build(model.as_deref(), mode, *timesteps, motion)?,
            SessionConfig::default(),
        )?),
        Source::Files(d) if !d.is_dir() => bail!("results folder {} does not exist", d.display()),
        Source::Files(_) => None,
    };
    let out_dir = results_dir(&args.report, args.protocol, name);
    let total: usize = seqs.iter().map(|s| s.frames.len()).sum();
    let mut progress = Progress::new(name, total);
    let mut out = Vec::new();
    for (k, seq) in seqs.iter().enumerate() {
        progress.sequence(k + 1, seqs.len(), &seq.name);
        let r = match (source, tracker.as_mut()) {
            (Source::Files(d), _) => score_files(d, seq, args.protocol, &mut progress)?,
            (Source::Ours { .. }, Some(t)) => match args.protocol {
                Protocol::Otb => otb_run(t, seq, &out_dir, &mut progress)?,
                Protocol::Vot => vot_run(t, seq, &out_dir, &mut progress)?,
            },
            (Source::Ours { .. }, None) => bail!("internal: our tracker was not built"),
        };
        progress.done_sequence(&r);
        out.push(r);
    }
    progress.finish();
    summarise(name, out, args.protocol)
}

/// Scores the result files of one sequence found under `d`.
fn score_files(
    d: &Path,
    seq: &Sequence,
    p: Protocol,
    progress: &mut Progress,
) -> Result<SeqResult> {
    progress.advance(seq.frames.len());
    match p {
        Protocol::Otb => {
            let f = d.join(format!("{}.txt", seq.name));
            let boxes = text::parse_otb_results(&read_text(&f)?)
                .map_err(|e| anyhow!("{}: {e}", f.display()))?;
            otb_score(seq, boxes, f64::NAN).with_context(|| f.display().to_string())
        }
        Protocol::Vot => {
            let f = vot_result_file(d, &seq.name).ok_or_else(|| {
                anyhow!(
                    "no VOT result file {}_001.txt under {}",
                    seq.name,
                    d.display()
                )
            })?;
            let entries = text::parse_vot_results(&read_text(&f)?)
                .map_err(|e| anyhow!("{}: {e}", f.display()))?;
            vot_score(seq, entries, frame_size(seq)?, f64::NAN)
                .with_context(|| f.display().to_string())
        }
    }
}

fn summarise(name: &str, seqs: Vec<SeqResult>, p: Protocol) -> Result<TrackerResult> {
    let mut r = TrackerResult {
        name: name.to_string(),
        otb_mean: None,
        robot_total: None,
        vot_mean: None,
        eao: None,
        eao_complete: None,
        eao_curve: None,
        sequences: Vec::new(),
    };
    match p {
        Protocol::Otb => {
            let scores: Vec<_> = seqs.iter().filter_map(|s| s.otb.clone()).collect();
            r.otb_mean = Some(otb::mean(&scores)?);
            let robot: Vec<_> = seqs.iter().filter_map(|s| s.robot).collect();
            r.robot_total = Some(RobotAccuracy::total(&robot));
        }
        Protocol::Vot => {
            let scores: Vec<_> = seqs.iter().filter_map(|s| s.vot.clone()).collect();
            r.vot_mean = Some(VotScore::mean(&scores));
            let frags: Vec<_> = seqs.iter().flat_map(|s| s.fragments.clone()).collect();
            let curve = vot::eao_curve(&frags);
            let c = SupervisedConfig::default();
            let (e, complete) = vot::eao(&curve, c.eao_low, c.eao_high);
            r.eao = Some(e);
            r.eao_complete = Some(complete);
            r.eao_curve = Some(curve);
        }
    }
    r.sequences = seqs;
    Ok(r)
}

fn frame_size(seq: &Sequence) -> Result<(usize, usize)> {
    let p = &seq.frames[0];
    let (w, h) = image::image_dimensions(p)
        .with_context(|| format!("cannot read the size of {}", p.display()))?;
    Ok((w as usize, h as usize))
}

fn create(dir: &Path, file: &str) -> Result<std::io::LineWriter<std::fs::File>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let p = dir.join(file);
    Ok(std::io::LineWriter::new(
        std::fs::File::create(&p).with_context(|| format!("cannot create {}", p.display()))?,
    ))
}

/// One-pass evaluation: the session starts on frame 1's ground truth (no frame before it: an empty
/// motion map) and tracks every later frame.
fn otb_run(t: &mut Session, seq: &Sequence, out: &Path, pr: &mut Progress) -> Result<SeqResult> {
    let gt = seq.gt()?;
    let mut file = create(out, &format!("{}.txt", seq.name))?;
    let mut boxes = Vec::with_capacity(gt.len());
    let mut busy = 0.0;
    t.reset();
    for (i, path) in seq.frames.iter().enumerate() {
        let frame = load_image(path)?;
        let view = frame.view().with_context(|| path.display().to_string())?;
        let clock = std::time::Instant::now();
        if i == 0 {
            t.select(gt[0].bbox())?;
        }
        let r = t.frame(&view, i as f64 / 30.0).with_context(|| {
            if i == 0 {
                format!("{}: cannot start on {}", path.display(), gt[0].bbox())
            } else {
                path.display().to_string()
            }
        })?;
        let [x, y, w, h] = r
            .bbox
            .ok_or_else(|| anyhow!("{}: the session lost its box", path.display()))?;
        let b = BBox::new(x, y, w, h);
        busy += clock.elapsed().as_secs_f64();
        writeln!(file, "{}", text::otb_line(&b))?;
        boxes.push(b);
        pr.advance(1);
    }
    otb_score(seq, boxes, seq.frames.len() as f64 / busy)
}

fn otb_score(seq: &Sequence, boxes: Vec<BBox>, fps: f64) -> Result<SeqResult> {
    let gt: Vec<BBox> = seq.gt()?.iter().map(Region::bbox).collect();
    Ok(SeqResult {
        sequence: seq.name.clone(),
        frames: gt.len(),
        fps,
        otb: Some(otb::score_sequence(&boxes, &gt)?),
        robot: Some(RobotAccuracy::sequence(&boxes, &gt)?),
        vot: None,
        fragments: Vec::new(),
    })
}

/// VOT's supervised experiment: the session re-starts on the ground truth after each failure; the
/// frame before a re-start goes through the session idle, priming the motion source.
fn vot_run(t: &mut Session, seq: &Sequence, out: &Path, pr: &mut Progress) -> Result<SeqResult> {
    let gt = seq.gt()?;
    let bounds = frame_size(seq)?;
    let config = SupervisedConfig::default();
    let mut sup = Supervisor::new(gt.len(), config);
    let (mut busy, mut calls) = (0.0, 0usize);
    let mut last = 0;
    loop {
        let (i, init) = match sup.step() {
            Step::Done => break,
            Step::Init(i) => (i, true),
            Step::Track(i) => (i, false),
        };
        pr.advance(i + 1 - last);
        last = i + 1;
        let path = &seq.frames[i];
        let frame = load_image(path)?;
        let view = frame.view().with_context(|| path.display().to_string())?;
        let t_s = i as f64 / 30.0;
        if init {
            t.reset();
            if i > 0 && t.tracker().fusion_enabled() {
                let prev = load_image(&seq.frames[i - 1])?;
                t.frame(&prev.view()?, t_s - 1.0 / 30.0)
                    .with_context(|| seq.frames[i - 1].display().to_string())?;
            }
        }
        let clock = std::time::Instant::now();
        if init {
            let b = gt[i].bbox();
            t.select(b)?;
            t.frame(&view, t_s)
                .with_context(|| format!("{}: cannot start on {b}", path.display()))?;
            sup.initialised();
        } else {
            let [x, y, w, h] = t
                .frame(&view, t_s)
                .with_context(|| path.display().to_string())?
                .bbox
                .ok_or_else(|| anyhow!("{}: the session lost its box", path.display()))?;
            let r = Region::Rect(BBox::new(x, y, w, h));
            let o = vot_overlap(Some(&r), Some(&gt[i]), Some(bounds));
            sup.tracked(Some(r), o);
        }
        busy += clock.elapsed().as_secs_f64();
        calls += 1;
    }
    pr.advance(gt.len().saturating_sub(last));
    let entries = sup.into_entries();
    let dir = out.join("baseline").join(&seq.name);
    let mut f = create(&dir, &format!("{}_001.txt", seq.name))?;
    f.write_all(text::format_vot(&entries).as_bytes())?;
    vot_score(seq, entries, bounds, calls as f64 / busy)
}

/// Scores a VOT trajectory; `bounds` is the frame size the overlaps are clipped to.
fn vot_score(
    seq: &Sequence,
    entries: Vec<Entry>,
    bounds: (usize, usize),
    fps: f64,
) -> Result<SeqResult> {
    let gt = seq.gt()?;
    let ov = vot::overlaps(&entries, gt, Some(bounds))?;
    let config = SupervisedConfig::default();
    Ok(SeqResult {
        sequence: seq.name.clone(),
        frames: gt.len(),
        fps,
        otb: None,
        robot: None,
        vot: Some(VotScore::sequence(&entries, &ov, config.burnin)),
        fragments: vot::fragments(&entries, &ov),
    })
}
