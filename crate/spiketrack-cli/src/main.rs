//! `spiketrack`: the tracker on the command line, native and under WASI (wasm32-wasip1), from one
//! source. Under WASI, files are reached through the runtime's preopened folders.
mod bench;
mod detect;
mod eval;
mod listen;
mod model;
mod motion;
mod progress;
mod report;
mod source;
mod track;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "spiketrack",
    version,
    about = "Spike-based SiamRPN tracker: track, eval, bench, motion, events, listen, detect"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct ModelArgs {
    /// Model: a .safetensors file with its .json beside it (default: the embedded model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// snn (integrate-and-fire neurons) or ann (the same network with ReLUs).
    #[arg(long, default_value = "snn")]
    mode: String,
    /// SNN simulation length T (default: the model's).
    #[arg(long)]
    timesteps: Option<u32>,
    /// SNN schedule: time_stepped (the global clock: every layer takes the spikes of the same step)
    /// or layerwise (integrate-then-fire: each layer waits for its whole input train; the QCFS ANN
    /// evaluated with spike counts). Default: the model's (time_stepped).
    #[arg(long)]
    schedule: Option<String>,
    #[command(flatten)]
    motion: model::MotionOpts,
}

#[derive(Subcommand)]
enum Command {
    /// Track one target through a sequence folder (OTB or VOT layout), an image folder, or a Y4M
    /// stream on stdin (`-`).
    Track {
        /// Sequence folder, image folder, or `-` for Y4M on stdin.
        input: String,
        #[command(flatten)]
        model: ModelArgs,
        /// Initial box x,y,w,h (0-based, top-left; default: the first ground-truth box).
        #[arg(long)]
        init: Option<String>,
        /// Write one x,y,w,h line per frame (OTB result format; the first line is the init box).
        #[arg(long)]
        output: Option<PathBuf>,
        /// Print one JSON object per frame on stdout.
        #[arg(long)]
        json: bool,
        /// Event-camera input for a fusion model: a text event file (`t x y p` per line, seconds;
        /// the RPG/ESIM layout), accumulated per frame interval in place of the motion source.
        #[arg(long)]
        events: Option<PathBuf>,
        /// Column order of --events: txyp or xytp.
        #[arg(long, default_value = "txyp")]
        event_order: String,
        /// Frame rate that places frame k at t = k / fps seconds for --events.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Save per-frame views (motion map, fusion mask) as PNGs in this folder.
        #[arg(long)]
        views: Option<PathBuf>,
        /// Camera horizontal field of view (degrees) for the velocity command in --json.
        #[arg(long, default_value_t = 60.0)]
        hfov: f64,
        /// Assumed real height of the target (metres) for the distance in --json.
        #[arg(long, default_value_t = 1.7)]
        target_height: f64,
        /// Stop distance (metres) of the pursuit controller.
        #[arg(long, default_value_t = 1.5)]
        stop_distance: f64,
    },
    /// Evaluate on a dataset: OTB one-pass (success, precision) or VOT supervised (accuracy,
    /// robustness, EAO); writes result files, a markdown table and SVG plots.
    Eval {
        /// Folder of sequences (or one sequence folder).
        dataset: PathBuf,
        /// otb or vot.
        #[arg(long, default_value = "otb")]
        protocol: String,
        /// `spiketrack` (run ours) or NAME=RESULTS_DIR (score existing result files); repeatable.
        #[arg(long)]
        tracker: Vec<String>,
        /// Where results and reports go.
        #[arg(long, default_value = "report")]
        report: PathBuf,
        /// Only the i-th of n interleaved parts of the sequences (1-based), e.g. 2/4.
        #[arg(long)]
        shard: Option<String>,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Per-stage latency, op counts and energy of the tracker on a real sequence, ANN and SNN.
    Bench(bench::BenchArgs),
    /// Selectivity of the motion sources (Algorithm 1, DVS emulator) against ground-truth boxes.
    Motion(motion::MotionArgs),
    /// Emulate an event camera over a sequence (log-intensity DVS) and write the events as text.
    Events(motion::EventsArgs),
    /// Wake on speech from a microphone array (WAV file or raw PCM on stdin): each wake's direction
    /// (GCC-PHAT / SRP-PHAT), confidence and times.
    Listen(listen::ListenArgs),
    /// Detect objects (FastestDet, as an SNN or an ANN) in an image or a folder of images: boxes,
    /// scores, classes, energy and op counts per image.
    Detect(detect::DetectArgs),
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Track {
            input,
            model,
            init,
            output,
            json,
            events,
            event_order,
            fps,
            views,
            hfov,
            target_height,
            stop_distance,
        } => track::run(track::TrackArgs {
            input,
            model: model.model,
            mode: model::mode_spec(&model.mode, model.schedule.as_deref()),
            timesteps: model.timesteps,
            motion: model.motion,
            init: init.as_deref().map(track::parse_box).transpose()?,
            output,
            json,
            events: events
                .map(|p| track::EventInput::new(p, &event_order, fps))
                .transpose()?,
            views,
            pursuit: spiketrack::control::PursuitConfig {
                hfov_deg: hfov,
                target_height_m: target_height,
                stop_distance_m: stop_distance,
                ..Default::default()
            },
        }),
        Command::Eval {
            dataset,
            protocol,
            tracker,
            report,
            shard,
            model,
        } => eval::run(eval::EvalArgs {
            dataset,
            protocol: eval::Protocol::parse(&protocol)?,
            trackers: tracker,
            report,
            shard: shard.as_deref().map(eval::parse_shard).transpose()?,
            model: model.model,
            mode: model::mode_spec(&model.mode, model.schedule.as_deref()),
            timesteps: model.timesteps,
            motion: model.motion,
        })
        .map(|_| ()),
        Command::Bench(args) => bench::run(args),
        Command::Motion(args) => motion::run(args),
        Command::Events(args) => motion::events(args),
        Command::Listen(args) => listen::run(args),
        Command::Detect(args) => detect::run(args),
    }
}
