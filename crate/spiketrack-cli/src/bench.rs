//! `spiketrack bench`: per-stage latency, op counts and energy of the tracker on frames of a real
//! sequence, for the ANN and the SNN, with warm-up, repetitions and medians. The same binary runs
//! natively and under WASI; `tests/bench/run.py` runs all runtimes and the peers in one go.
use crate::model;
use crate::source::{load_image, OwnedFrame, Sequence};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use spiketrack::session::{FrameRecord, Session, SessionConfig};
use spiketrack::snn::Schedule;
use spiketrack::Mode;
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Sequence folder with ground truth (default: $SPIKETRACK_DATA/sequences/OTB_Man, with
    /// SPIKETRACK_DATA defaulting to ../shared/data), or with `--init` any folder of images.
    sequence: Option<PathBuf>,
    /// Initial box `x,y,w,h` (default: the first ground-truth box).
    #[arg(long, value_parser = crate::track::parse_box)]
    init: Option<spiketrack::BBox>,
    /// Model (default: the embedded model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Frames of the sequence to track per repetition.
    #[arg(long, default_value_t = 20)]
    frames: usize,
    /// Tracked frames before measuring.
    #[arg(long, default_value_t = 5)]
    warmup: usize,
    /// Repetitions of the pass over the frames.
    #[arg(long, default_value_t = 3)]
    reps: usize,
    /// SNN simulation lengths to measure (default: the model's T); the ANN is always measured.
    #[arg(long, value_delimiter = ',')]
    timesteps: Vec<u32>,
    /// SNN schedules to measure at each T: time_stepped, layerwise (default: the model's).
    #[arg(long, value_delimiter = ',')]
    schedule: Vec<String>,
    /// Label of this runtime in the table (default: native or wasm32-wasip1).
    #[arg(long)]
    runtime: Option<String>,
    /// Also write the markdown table to this file.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Print JSON rows instead of markdown.
    #[arg(long)]
    json: bool,
    /// Also print, per mode, the search pass's per-layer counts (MACs, ACs, spikes per neuron and
    /// step, energy), averaged over the measured frames.
    #[arg(long)]
    layers: bool,
    #[command(flatten)]
    motion: model::MotionOpts,
}

/// One measured configuration; times are medians in milliseconds.
#[derive(Serialize)]
pub struct Row {
    runtime: String,
    /// The kernels' SIMD build on this host (`avx512`, `avx2`, `sse2`, `simd128`).
    simd: &'static str,
    /// Threads of the kernels (`--threads`).
    threads: usize,
    model: String,
    mode: String,
    frame_size: [usize; 2],
    template_ms: f64,
    crop_ms: f64,
    motion_ms: f64,
    fusion_ms: f64,
    backbone_ms: f64,
    head_ms: f64,
    decode_ms: f64,
    total_ms: f64,
    fps: f64,
    macs: u64,
    acs: u64,
    membrane_updates: u64,
    spikes: u64,
    energy_uj: f64,
    /// Synaptic ACs per second of frame time (`acs / total_ms`).
    acs_per_s: f64,
    /// Frame time per membrane update, ns (`total_ms / membrane_updates`).
    ns_per_update: f64,
    samples: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn default_sequence() -> PathBuf {
    let data = std::env::var("SPIKETRACK_DATA").unwrap_or_else(|_| "../shared/data".into());
    PathBuf::from(data).join("sequences").join("OTB_Man")
}

/// Most `--frames` (all are decoded and held in memory: 1000 640x480 frames take 920 MB), and most
/// `--reps` and `--warmup` (each repetition keeps every frame's measurements).
const MAX_FRAMES: usize = 1000;
const MAX_REPS: usize = 1000;

pub fn run(a: BenchArgs) -> Result<()> {
    if a.frames < 2 || a.reps == 0 {
        bail!("--frames must be at least 2 and --reps at least 1");
    }
    for (flag, n, limit) in [
        ("--frames", a.frames, MAX_FRAMES),
        ("--reps", a.reps, MAX_REPS),
        ("--warmup", a.warmup, MAX_REPS),
    ] {
        if n > limit {
            bail!("{flag} {n} exceeds the limit {limit}");
        }
    }
    for &t in &a.timesteps {
        model::check_timesteps(t)?;
    }
    let dir = a.sequence.clone().unwrap_or_else(default_sequence);
    let seq = Sequence::open(&dir)?;
    let init = match a.init {
        Some(b) => b,
        None => seq.gt()?[0].bbox(),
    };
    let frames: Vec<OwnedFrame> = seq
        .frames
        .iter()
        .take(a.frames)
        .map(|p| load_image(p))
        .collect::<Result<_>>()?;
    if frames.len() < 2 {
        bail!("{} has fewer than 2 frames", dir.display());
    }
    crate::track::check_init(&init, &frames[0], &seq.frames[0].display().to_string())?;
    let runtime = a.runtime.clone().unwrap_or_else(|| {
        if cfg!(target_os = "wasi") {
            "wasm32-wasip1"
        } else {
            "native"
        }
        .to_string()
    });
    let probe = model::load(a.model.as_deref())?;
    let mut modes = vec![Mode::Ann];
    let ts = if a.timesteps.is_empty() {
        vec![probe.config.snn.timesteps]
    } else {
        a.timesteps.clone()
    };
    let schedules = if a.schedule.is_empty() {
        vec![probe.config.snn.schedule]
    } else {
        a.schedule
            .iter()
            .map(|s| Schedule::parse(s).map_err(|e| anyhow::anyhow!("--schedule: {e}")))
            .collect::<Result<Vec<_>>>()?
    };
    for t in ts {
        model::check_timesteps(t)?;
        for &s in &schedules {
            modes.push(Mode::snn_on(t, s));
        }
    }
    drop(probe);
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect::<Result<_>>()?;
    let mut rows = Vec::new();
    let mut layer_table = String::new();
    for mode in modes {
        let mode_name = mode.label();
        let tr = model::build_with(model::load(a.model.as_deref())?, mode, &a.motion)?;
        let name = tr.model().config.name.clone();
        let energy_model = *tr.energy_model();
        let mut session = Session::new(tr, SessionConfig::default())?;
        let started = std::time::Instant::now();
        session.set_clock(std::sync::Arc::new(move || {
            started.elapsed().as_secs_f64() * 1e3
        }));
        // the template on frame 1, then the search frames: one rep
        let rep = |session: &mut Session, n: usize| -> Result<(f64, Vec<FrameRecord>)> {
            session.select(init)?;
            let r = session.frame(&views[0], 0.0).context("init")?;
            let out = (0..n)
                .map(|k| session.frame(&views[1 + k % (views.len() - 1)], (k + 1) as f64 / 30.0))
                .collect::<spiketrack::Result<Vec<_>>>()?;
            Ok((r.ms.total, out))
        };
        rep(&mut session, a.warmup)?;
        let (mut tmpl, mut samples): (Vec<f64>, Vec<FrameRecord>) = (Vec::new(), Vec::new());
        for _ in 0..a.reps {
            let (t, s) = rep(&mut session, views.len() - 1)?;
            tmpl.push(t);
            samples.extend(s);
        }
        if samples.is_empty() {
            bail!("no samples");
        }
        let m = |f: &dyn Fn(&FrameRecord) -> f64| median(samples.iter().map(f).collect());
        let total = m(&|t| t.ms.crop + t.ms.motion + t.ms.fusion + t.ms.network + t.ms.decode);
        if a.layers {
            layer_table.push_str(&layers_markdown(
                &format!("{name}, {mode_name}"),
                &samples,
                &energy_model,
            ));
        }
        let mean_u64 = |f: &dyn Fn(&FrameRecord) -> u64| {
            (samples.iter().map(|t| f(t) as f64).sum::<f64>() / samples.len() as f64).round() as u64
        };
        let (acs, updates) = (mean_u64(&|t| t.acs), mean_u64(&|t| t.membrane_updates));
        rows.push(Row {
            runtime: runtime.clone(),
            simd: spiketrack::nn::host_simd(),
            threads: spiketrack::par::threads(),
            model: name,
            mode: mode_name,
            frame_size: [frames[0].width, frames[0].height],
            template_ms: median(tmpl),
            crop_ms: m(&|t| t.ms.crop),
            motion_ms: m(&|t| t.ms.motion),
            fusion_ms: m(&|t| t.ms.fusion),
            backbone_ms: m(&|t| t.ms.backbone),
            head_ms: m(&|t| t.ms.head),
            decode_ms: m(&|t| t.ms.decode),
            total_ms: total,
            fps: 1e3 / total,
            macs: mean_u64(&|t| t.macs),
            acs,
            membrane_updates: updates,
            spikes: mean_u64(&|t| t.spikes),
            energy_uj: samples.iter().map(|t| t.energy_j).sum::<f64>() / samples.len() as f64 * 1e6,
            acs_per_s: acs as f64 / total * 1e3,
            ns_per_update: if updates > 0 {
                total * 1e6 / updates as f64
            } else {
                f64::NAN
            },
            samples: samples.len(),
        });
    }
    let out = if a.json {
        rows.iter()
            .map(|r| serde_json::to_string(r).map(|s| s + "\n"))
            .collect::<Result<String, _>>()?
    } else {
        markdown(&rows)
    };
    print!("{out}{layer_table}");
    std::io::stdout().flush()?;
    if let Some(p) = &a.output {
        std::fs::write(p, markdown(&rows))
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

/// Per-layer means over `samples` (the search pass of each frame) as a markdown table.
fn layers_markdown(
    title: &str,
    samples: &[FrameRecord],
    model: &spiketrack::EnergyModel,
) -> String {
    let n = samples.len().max(1) as f64;
    let mut s = format!(
        "\n{title}: per layer, mean per search frame (energy = 4.6 pJ x MACs + 0.9 pJ x (ACs + membrane updates), the model's constants)\n\n| layer | MACs | synaptic ACs | membrane updates | spikes / neuron / step | energy µJ |\n|---|---|---|---|---|---|\n"
    );
    let Some(first) = samples.first() else {
        return s;
    };
    for (i, l) in first.ops.layers.iter().enumerate() {
        let all = || samples.iter().filter_map(|t| t.ops.layers.get(i));
        let macs = all().map(|l| l.macs as f64).sum::<f64>() / n;
        let acs = all().map(|l| l.acs as f64).sum::<f64>() / n;
        let upd = all().map(|l| l.membrane_updates as f64).sum::<f64>() / n;
        let rate = all().map(|l| l.firing_rate()).sum::<f64>() / n;
        let uj = all().map(|l| model.layer_joules(l)).sum::<f64>() / n * 1e6;
        s += &format!(
            "| {} | {:.0} | {:.0} | {:.0} | {:.3} | {:.2} |\n",
            l.name, macs, acs, upd, rate, uj
        );
    }
    s
}

/// The rows as a markdown table (medians per frame; energy per search frame).
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| runtime | threads | model | mode | template ms | crop ms | motion ms | fusion ms | backbone ms | head ms | decode ms | frame ms | fps | MACs | ACs | membrane updates | energy µJ | ACs / s | ns / update |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {} | {} | {} | {:.1} | {:.3e} | {:.2} |\n",
            r.runtime, r.threads, r.model, r.mode, r.template_ms, r.crop_ms, r.motion_ms, r.fusion_ms, r.backbone_ms, r.head_ms, r.decode_ms, r.total_ms, r.fps, r.macs, r.acs, r.membrane_updates, r.energy_uj, r.acs_per_s, r.ns_per_update
        );
    }
    s
}
