//! `spiketrack`: the tracker on the command line, native and under WASI (wasm32-wasip1), from one
//! source. Under WASI, files are reached through the runtime's preopened folders.
mod bench;
mod calibrate;
mod detect;
mod eval;
mod heap;
mod listen;
mod model;
mod motion;
mod progress;
mod report;
mod results;
mod robot;
mod source;
mod threads;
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
    /// Threads of the tracker's kernels (natively; the same spikes and boxes for every count).
    /// Default: the available cores natively, 1 under WASI (which has no threads).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

/// `--mode`, `--timesteps` and `--schedule`: one definition for every subcommand that runs a
/// network (the tracker's or the detector's).
#[derive(clap::Args, Clone)]
pub struct ModeArgs {
    /// snn (integrate-and-fire neurons) or ann (the same network with ReLUs).
    #[arg(long, default_value = "snn")]
    pub mode: String,
    /// SNN simulation length T (default: the model's).
    #[arg(long)]
    pub timesteps: Option<u32>,
    /// SNN schedule: time_stepped (the global clock: every layer takes the spikes of the same step)
    /// or layerwise (integrate-then-fire: each layer waits for its whole input train; the QCFS ANN
    /// evaluated with spike counts). Default: the model's (time_stepped).
    #[arg(long)]
    pub schedule: Option<String>,
}

impl ModeArgs {
    /// `--mode` with `--schedule` folded in (`snn:layerwise`), as [`model::mode`] reads it.
    pub fn spec(&self) -> String {
        model::mode_spec(&self.mode, self.schedule.as_deref())
    }
}

#[derive(clap::Args, Clone)]
pub struct ModelArgs {
    /// Model: a .safetensors file with its .json beside it (default: the embedded model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[command(flatten)]
    pub mode: ModeArgs,
    #[command(flatten)]
    pub motion: model::MotionOpts,
}

/// Camera and target settings of the pursuit controller; unset ones keep
/// `spiketrack::control::PursuitConfig::default()` (the one home of the defaults).
#[derive(clap::Args, Clone)]
pub struct PursuitArgs {
    /// Camera horizontal field of view, degrees (default 60).
    #[arg(long)]
    hfov: Option<f64>,
    /// Assumed real height of the target, metres (default 1.7).
    #[arg(long)]
    target_height: Option<f64>,
    /// Stop distance of the pursuit controller, metres (default 1.5).
    #[arg(long)]
    stop_distance: Option<f64>,
}

impl PursuitArgs {
    /// The controller's settings: the defaults with the given values.
    pub fn config(&self) -> spiketrack::control::PursuitConfig {
        self.apply(spiketrack::control::PursuitConfig::default())
    }

    /// `base` with the given values.
    pub fn apply(
        &self,
        base: spiketrack::control::PursuitConfig,
    ) -> spiketrack::control::PursuitConfig {
        spiketrack::control::PursuitConfig {
            hfov_deg: self.hfov.unwrap_or(base.hfov_deg),
            target_height_m: self.target_height.unwrap_or(base.target_height_m),
            stop_distance_m: self.stop_distance.unwrap_or(base.stop_distance_m),
            ..base
        }
    }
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
        /// Initial box x,y,w,h (0-based, top-left; default: the ground-truth box of --init-frame).
        #[arg(long)]
        init: Option<String>,
        /// The frame (0-based) the initial box belongs to: the template is taken from it, frames
        /// before it only feed the motion source (1 = the paper's manual start: motion from frame
        /// 1, the box on frame 2, tracking from frame 3). OTB/VOT start on 0.
        #[arg(long, default_value_t = 0)]
        init_frame: usize,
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
        /// The frame clock: frame k is at t = k / fps seconds (the records' `t_s`; the intervals
        /// --events are split into).
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Save per-frame views (motion map, fusion mask) as PNGs in this folder.
        #[arg(long)]
        views: Option<PathBuf>,
        /// Save every frame as a PNG in this folder with the tracked box drawn (overlay_00000.png, ...).
        #[arg(long)]
        overlay: Option<PathBuf>,
        #[command(flatten)]
        pursuit: PursuitArgs,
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
    /// Fit the time-stepped schedule's bias calibration of a tracker model (one bias current per
    /// channel at every firing site, site by site against its ANN) on crop pairs of sequences with
    /// ground truth; writes a new model pair.
    Calibrate(calibrate::CalibrateArgs),
    /// The whole robot loop on an edge box: Y4M video, the array's audio, a rosbridge gateway;
    /// wake, turn, detect, track, follow, hold at the stop distance; zero when lost or on errors.
    Robot(robot::RobotArgs),
}

fn main() -> std::process::ExitCode {
    heap::keep_pages();
    let cli = Cli::parse();
    match threads::pool(cli.threads).and_then(|pool| threads::install(pool, || run(cli))) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            if let Some(s) = e.downcast_ref::<robot::signals::Signalled>() {
                // the robot loop's way out: its last zero went out (else the error says so)
                if e.chain().count() == 1 {
                    eprintln!("{e}: the robot was sent its last zero and the link closed");
                } else {
                    eprintln!("error: {e:#}");
                }
                return std::process::ExitCode::from(s.exit_code());
            }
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
            init_frame,
            output,
            json,
            events,
            event_order,
            fps,
            views,
            overlay,
            pursuit,
        } => track::run(track::TrackArgs {
            input,
            model: model.model,
            mode: model.mode.spec(),
            timesteps: model.mode.timesteps,
            motion: model.motion,
            init: init.as_deref().map(track::parse_box).transpose()?,
            init_frame,
            output,
            json,
            events: events
                .map(|p| track::EventInput::new(p, &event_order, fps))
                .transpose()?,
            views,
            overlay,
            pursuit: pursuit.config(),
            fps,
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
            protocol: results::Protocol::parse(&protocol)?,
            trackers: tracker,
            report,
            shard: shard.as_deref().map(eval::parse_shard).transpose()?,
            model: model.model,
            mode: model.mode.spec(),
            timesteps: model.mode.timesteps,
            motion: model.motion,
        })
        .map(|_| ()),
        Command::Bench(args) => bench::run(args),
        Command::Motion(args) => motion::run(args),
        Command::Events(args) => motion::events(args),
        Command::Listen(args) => listen::run(args),
        Command::Robot(args) => robot::run(args),
        Command::Detect(args) => detect::run(args),
        Command::Calibrate(args) => calibrate::run(args),
    }
}
