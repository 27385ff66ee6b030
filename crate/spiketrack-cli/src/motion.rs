//! `spiketrack motion`: how selective the motion sources are on real sequences. For every frame
//! after the first, the map's ON pixels (Algorithm 1's `F_pos`, or the emulator's ON events) are
//! counted inside and outside the ground-truth box of that frame; the counts are summed per
//! sequence. Reported: the fraction of box pixels that fire (inside), of background pixels that fire
//! (outside: false alarms), of ON pixels that fall in the box, and the contrast inside / outside.
use crate::model::parse_motion;
use crate::report::md_table;
use crate::source::{dataset, load_image};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use spiketrack::eval::Region;
use spiketrack::motion::{Motion, MotionConfig, Selectivity};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct MotionArgs {
    /// Folder of sequences with ground truth (or one sequence folder).
    dataset: PathBuf,
    /// Sources to compare, comma-separated (`mfe[:T]`, `dvs[:T]`), e.g. a threshold sweep
    /// `mfe:5,mfe:10,mfe:15`.
    #[arg(long, value_delimiter = ',', default_value = "mfe,dvs")]
    sources: Vec<String>,
    /// At most this many frames per sequence (from the first).
    #[arg(long, default_value_t = 150)]
    frames: usize,
    /// Also write the markdown report here.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Print JSON instead of markdown.
    #[arg(long)]
    json: bool,
}

/// The counts of one source on one sequence.
#[derive(Serialize, Clone)]
struct Cell {
    sequence: String,
    source: String,
    frames: usize,
    counts: Selectivity,
    inside: f64,
    outside: f64,
    precision: f64,
    contrast: f64,
}

impl Cell {
    fn new(sequence: &str, source: &str, frames: usize, c: Selectivity) -> Cell {
        Cell {
            sequence: sequence.to_string(),
            source: source.to_string(),
            frames,
            counts: c,
            inside: c.inside_rate(),
            outside: c.outside_rate(),
            precision: c.precision(),
            contrast: c.contrast(),
        }
    }
}

fn pct(v: f64) -> String {
    format!("{:.2}", 100.0 * v)
}

fn ratio(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.2}")
    } else {
        "inf".into()
    }
}

pub fn run(a: MotionArgs) -> Result<()> {
    if a.frames < 2 {
        bail!("--frames must be at least 2");
    }
    let configs: Vec<(String, MotionConfig)> = a
        .sources
        .iter()
        .map(|s| parse_motion(s).map(|c| (s.clone(), c)))
        .collect::<Result<_>>()?;
    let seqs = dataset(&a.dataset)?;
    let mut cells = Vec::new();
    for seq in &seqs {
        let gt = seq.gt()?;
        let n = seq.frames.len().min(a.frames).min(gt.len());
        let mut sources: Vec<Motion> = configs
            .iter()
            .map(|(_, c)| Motion::new(c))
            .collect::<spiketrack::Result<_>>()?;
        let mut sums = vec![Selectivity::default(); configs.len()];
        for (k, path) in seq.frames.iter().take(n).enumerate() {
            let img = load_image(path)?;
            let view = img.view().with_context(|| path.display().to_string())?;
            let bbox = Region::bbox(&gt[k]);
            for (src, sum) in sources.iter_mut().zip(sums.iter_mut()) {
                let (map, _) = src
                    .step(&view)
                    .with_context(|| path.display().to_string())?;
                if k > 0 {
                    sum.add(&map.selectivity(&bbox));
                }
            }
        }
        for ((name, _), s) in configs.iter().zip(&sums) {
            cells.push(Cell::new(&seq.name, name, n, *s));
        }
        eprintln!("{}: {n} frames", seq.name);
    }
    let md = markdown(&cells, &configs, seqs.len());
    if a.json {
        println!("{}", serde_json::to_string_pretty(&cells)?);
    } else {
        print!("{md}");
    }
    if let Some(p) = &a.output {
        std::fs::write(p, &md).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

/// Per-source means over sequences, then the per-sequence rows.
fn markdown(cells: &[Cell], configs: &[(String, MotionConfig)], n_seq: usize) -> String {
    let mut rows = Vec::new();
    for (name, _) in configs {
        let c: Vec<&Cell> = cells.iter().filter(|c| &c.source == name).collect();
        let mean =
            |f: &dyn Fn(&Cell) -> f64| c.iter().map(|c| f(c)).sum::<f64>() / c.len().max(1) as f64;
        let finite: Vec<f64> = c
            .iter()
            .map(|c| c.contrast)
            .filter(|v| v.is_finite())
            .collect();
        let mut sorted = finite.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
        rows.push(vec![
            name.clone(),
            pct(mean(&|c| c.inside)),
            pct(mean(&|c| c.outside)),
            pct(mean(&|c| c.precision)),
            ratio(median),
        ]);
    }
    let mut s = format!(
        "Mean over {n_seq} sequences (contrast: median over sequences)\n\n{}",
        md_table(
            &[
                "source",
                "box pixels ON %",
                "background pixels ON %",
                "ON pixels in box %",
                "contrast"
            ],
            &rows
        )
    );
    let rows: Vec<Vec<String>> = cells
        .iter()
        .map(|c| {
            vec![
                c.sequence.clone(),
                c.source.clone(),
                c.frames.to_string(),
                pct(c.inside),
                pct(c.outside),
                pct(c.precision),
                ratio(c.contrast),
            ]
        })
        .collect();
    s += "\nPer sequence\n\n";
    s += &md_table(
        &[
            "sequence",
            "source",
            "frames",
            "box ON %",
            "background ON %",
            "ON in box %",
            "contrast",
        ],
        &rows,
    );
    s
}

#[derive(clap::Args)]
pub struct EventsArgs {
    /// Sequence or image folder.
    input: PathBuf,
    /// Event file to write (`t x y p` per line, seconds, polarity 1/0).
    #[arg(long, short)]
    output: PathBuf,
    /// Frame rate: frame k is at t = k / fps.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Contrast threshold in log units (ON and OFF).
    #[arg(long, default_value_t = 0.2)]
    threshold: f32,
    /// Relative per-pixel threshold mismatch.
    #[arg(long, default_value_t = 0.03)]
    mismatch: f32,
    /// Shot-noise events per pixel per second (at most 100).
    #[arg(long, default_value_t = 0.0)]
    shot_noise_hz: f32,
    /// Leak events per pixel per second (at most 100).
    #[arg(long, default_value_t = 0.0)]
    leak_hz: f32,
    /// Seed of the mismatch and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// `spiketrack events`: runs the log-intensity emulator over a sequence and writes its events,
/// frame by frame as they are produced (at most [`spiketrack::limits::MAX_EVENTS_PER_FRAME`] of one
/// frame are held, and the rates are bounded by [`spiketrack::limits::MAX_EVENT_RATE_HZ`]).
pub fn events(a: EventsArgs) -> Result<()> {
    use spiketrack::limits::check_event_rate;
    use spiketrack::motion::dvs::quantise_ns;
    use spiketrack::motion::{DvsConfig, DvsEmulator};
    use std::io::Write;
    spiketrack::limits::check_fps("--fps", a.fps)?;
    check_event_rate("--leak-hz", a.leak_hz)?;
    check_event_rate("--shot-noise-hz", a.shot_noise_hz)?;
    let seq = crate::source::Sequence::open(&a.input)?;
    let mut emu = DvsEmulator::new(DvsConfig {
        threshold_on: a.threshold,
        threshold_off: a.threshold,
        mismatch_sigma: a.mismatch,
        shot_noise_rate_hz: a.shot_noise_hz,
        leak_rate_hz: a.leak_hz,
        frame_rate_hz: a.fps as f32,
        seed: a.seed,
        ..DvsConfig::default()
    })?;
    let file = std::fs::File::create(&a.output)
        .with_context(|| format!("cannot create {}", a.output.display()))?;
    let mut out = std::io::BufWriter::new(file);
    let (mut n, mut batch) = (0usize, Vec::new());
    for (k, path) in seq.frames.iter().enumerate() {
        let img = load_image(path)?;
        let view = img.view().with_context(|| path.display().to_string())?;
        let t1 = quantise_ns(k as f64 / a.fps);
        let t0 = quantise_ns((k as f64 - 1.0) / a.fps);
        batch.clear();
        emu.step_events(&view, t0, t1, &mut batch)
            .with_context(|| path.display().to_string())?;
        batch.sort_by(|p, q| p.t.total_cmp(&q.t));
        for e in &batch {
            writeln!(out, "{e}").with_context(|| format!("cannot write {}", a.output.display()))?;
        }
        n += batch.len();
    }
    out.flush()?;
    eprintln!(
        "{n} events from {} frames written to {}",
        seq.frames.len(),
        a.output.display()
    );
    Ok(())
}
